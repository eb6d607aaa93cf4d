//! Q-network checkpoints in the run directory: the trainers' plain parameters to the store's tensors and
//! back, and the network's shape in the checkpoint card, so a checkpoint rebuilds its network alone.

use candle_core::Device;
use fame_storage::{CheckpointCard, Checkpoints, Learner, Manifest, RunDir, Tensor};
use fame_trainers::{NamedParam, QNet, QNetConfig};

use crate::{PipelineError, Result};

/// The card's `network` entry for a Q-network.
pub fn qnet_spec(cfg: &QNetConfig) -> serde_json::Value {
    serde_json::json!({
        "kind": "minatar-qnet",
        "height": cfg.height, "width": cfg.width, "channels": cfg.channels,
        "conv_channels": cfg.conv_channels, "hidden": cfg.hidden, "actions": cfg.actions,
    })
}

/// The Q-network shape a card describes.
pub fn qnet_config(card: &CheckpointCard) -> std::result::Result<QNetConfig, String> {
    let n = &card.network;
    let get = |k: &str| n.get(k).and_then(|v| v.as_u64()).map(|v| v as usize).ok_or_else(|| format!("card.network.{k} is missing"));
    if n.get("kind").and_then(|v| v.as_str()) != Some("minatar-qnet") {
        return Err(format!("card.network.kind is {:?}, not minatar-qnet", n.get("kind")));
    }
    Ok(QNetConfig {
        height: get("height")?,
        width: get("width")?,
        channels: get("channels")?,
        conv_channels: get("conv_channels")?,
        hidden: get("hidden")?,
        actions: get("actions")?,
    })
}

/// Stores a DQN Q-network's parameters as the checkpoint `role`/`task=k` of `dir` (a run or a variant of
/// the run whose manifest is given), with its card.
pub fn save_qnet(dir: &RunDir, manifest: &Manifest, role: Learner, k: u16, cfg: &QNetConfig, params: &[NamedParam]) -> Result<()> {
    let card = CheckpointCard {
        learner: "dqn".into(),
        role: role.as_str().into(),
        network: qnet_spec(cfg),
        task_position: k,
        task_name: manifest.sequence[k as usize].name.clone(),
        sequence: manifest.sequence.iter().map(|t| t.name.clone()).collect(),
        config_hash: config_hash(&manifest.config),
        created: fame_storage::manifest::now(),
    };
    let tensors: Vec<Tensor> = params.iter().map(|p| Tensor::f32(&p.name, &p.shape, &p.data)).collect();
    Checkpoints::new(dir).save(&card, &tensors)?;
    Ok(())
}

/// Loads the checkpoint `role`/`task=NN` of `dir` as a network, if it exists. A checkpoint that does not
/// describe or fit a Q-network is an error naming it.
pub fn load_qnet(dir: &RunDir, role: Learner, task: u16) -> Result<Option<QNet>> {
    let Some(ckpt) = Checkpoints::new(dir).get(role, task)? else { return Ok(None) };
    let bad = |detail: String| PipelineError::Invalid(format!("checkpoint {}: {detail}", ckpt.dir.display()));
    let cfg = qnet_config(&ckpt.card).map_err(bad)?;
    let params = ckpt
        .load()?
        .into_iter()
        .map(|t| {
            let data = t.to_f32().ok_or_else(|| bad(format!("tensor `{}` is not f32", t.name)))?;
            Ok(NamedParam { name: t.name, shape: t.shape, data })
        })
        .collect::<Result<Vec<_>>>()?;
    QNet::from_parameters(cfg, &params, &Device::Cpu).map(Some).map_err(bad)
}

/// Loads a checkpoint that must exist.
pub fn require_qnet(dir: &RunDir, role: Learner, task: u16) -> Result<QNet> {
    load_qnet(dir, role, task)?.ok_or_else(|| {
        PipelineError::Invalid(format!(
            "{}: no {role} checkpoint for task {task}",
            Checkpoints::new(dir).dir(role, task).display()
        ))
    })
}

/// A stable 64-bit FNV-1a hash of a config's JSON, in hex: cards and resumes compare configs by it.
pub fn config_hash(config: &serde_json::Value) -> String {
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    for b in config.to_string().bytes() {
        h ^= b as u64;
        h = h.wrapping_mul(0x0100_0000_01b3);
    }
    format!("{h:016x}")
}
