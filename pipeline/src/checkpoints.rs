//! Checkpoints in the run directory: the trainers' plain parameters to the store's tensors and back, and
//! the network's shape in the checkpoint card, so a checkpoint rebuilds its network alone. A DQN
//! checkpoint is a Q-network (`minatar-qnet`); a SAC fast checkpoint holds the whole agent (actor, critics,
//! temperature: `sac`), a SAC meta checkpoint the actor only (`sac-actor`). Both SAC kinds load as the
//! policy, [`Policy::Gaussian`]. A PPO checkpoint holds the policy and value network (`ppo-nature-cnn` or
//! `ppo-mlp`) and loads as [`Policy::Categorical`], played greedily over its logits.

use candle_core::Device;
use fame_storage::{CheckpointCard, Checkpoints, Learner, Manifest, RunDir, Tensor};
use fame_trainers::sac::{Actor, ActorSpec};
use fame_trainers::ppo::{PolicyNet, NATURE_HIDDEN};
use fame_trainers::{NamedParam, PpoNetwork, QNet, QNetConfig};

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
    save(dir, manifest, "dqn", role, k, qnet_spec(cfg), params)
}

/// The card's `network` entry of a SAC checkpoint: `sac` (the whole agent) or `sac-actor`.
fn sac_spec(kind: &str, spec: &ActorSpec) -> serde_json::Value {
    let mut v = serde_json::to_value(spec).expect("a spec serialises");
    v["kind"] = kind.into();
    v
}

/// Stores a SAC fast learner: every parameter of the agent (`fame_trainers::Sac::parameters`).
pub fn save_sac_agent(dir: &RunDir, manifest: &Manifest, k: u16, sac: &fame_trainers::Sac) -> Result<()> {
    let params = sac.parameters().map_err(|e| PipelineError::Learner(e.to_string()))?;
    save(dir, manifest, "sac", Learner::Fast, k, sac_spec("sac", &sac.actor().spec()), &params)
}

/// Stores a SAC actor alone (the meta learner).
pub fn save_actor(dir: &RunDir, manifest: &Manifest, role: Learner, k: u16, actor: &Actor) -> Result<()> {
    let params = actor.named_parameters().map_err(|e| PipelineError::Learner(e.to_string()))?;
    save(dir, manifest, "sac", role, k, sac_spec("sac-actor", &actor.spec()), &params)
}

/// The card's `network` entry of a PPO policy: `ppo-nature-cnn` (`obs_shape` `[C, H, W]`, `hidden` 512) or
/// `ppo-mlp` (`obs_shape` `[d]`, `hidden` the widths of the actor's and the critic's tanh layers), with
/// `actions`: enough to rebuild the network ([`ppo_network`]).
pub fn ppo_spec(net: &PolicyNet) -> serde_json::Value {
    match net.network() {
        PpoNetwork::NatureCnn => serde_json::json!({
            "kind": "ppo-nature-cnn", "obs_shape": net.obs_shape(), "hidden": NATURE_HIDDEN, "actions": net.actions(),
        }),
        PpoNetwork::Mlp { hidden } => serde_json::json!({
            "kind": "ppo-mlp", "activation": "tanh", "obs_shape": net.obs_shape(), "hidden": hidden, "actions": net.actions(),
        }),
    }
}

/// The PPO network a card describes: (network, observation shape, actions).
pub fn ppo_network(card: &CheckpointCard) -> std::result::Result<(PpoNetwork, Vec<usize>, usize), String> {
    let n = &card.network;
    let sizes = |k: &str| -> std::result::Result<Vec<usize>, String> {
        n.get(k)
            .and_then(|v| v.as_array())
            .and_then(|a| a.iter().map(|x| x.as_u64().map(|x| x as usize)).collect::<Option<Vec<_>>>())
            .ok_or_else(|| format!("card.network.{k} is missing or not a list of sizes"))
    };
    let obs_shape = sizes("obs_shape")?;
    let actions = n.get("actions").and_then(|v| v.as_u64()).ok_or("card.network.actions is missing")? as usize;
    let network = match n.get("kind").and_then(|v| v.as_str()) {
        Some("ppo-nature-cnn") => {
            if n.get("hidden").and_then(|v| v.as_u64()) != Some(NATURE_HIDDEN as u64) {
                return Err(format!("card.network.hidden is {:?}: the Nature CNN has {NATURE_HIDDEN}", n.get("hidden")));
            }
            PpoNetwork::NatureCnn
        }
        Some("ppo-mlp") => {
            if n.get("activation").and_then(|v| v.as_str()) != Some("tanh") {
                return Err(format!("card.network.activation is {:?}: PPO's MLP uses tanh", n.get("activation")));
            }
            PpoNetwork::Mlp { hidden: sizes("hidden")? }
        }
        other => return Err(format!("card.network.kind is {other:?}, not ppo-nature-cnn or ppo-mlp")),
    };
    Ok((network, obs_shape, actions))
}

/// Stores a PPO learner's policy and value network as the checkpoint `role`/`task=k` of `dir`.
pub fn save_ppo(dir: &RunDir, manifest: &Manifest, role: Learner, k: u16, net: &PolicyNet) -> Result<()> {
    let params = net.named_parameters().map_err(|e| PipelineError::Learner(e.to_string()))?;
    save(dir, manifest, "ppo", role, k, ppo_spec(net), &params)
}

fn save(dir: &RunDir, manifest: &Manifest, learner: &str, role: Learner, k: u16, network: serde_json::Value, params: &[NamedParam]) -> Result<()> {
    let card = CheckpointCard {
        learner: learner.into(),
        role: role.as_str().into(),
        network,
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

/// A stored learner's policy: a Q-network (greedy over Q), a squashed-Gaussian actor, or a PPO policy
/// network (categorical over its logits; greedy: the argmax).
pub enum Policy {
    Q(QNet),
    Gaussian(Actor),
    Categorical(PolicyNet),
}

impl Policy {
    /// The card's `learner` for this kind of policy.
    pub fn learner(&self) -> &'static str {
        match self {
            Policy::Q(_) => "dqn",
            Policy::Gaussian(_) => "sac",
            Policy::Categorical(_) => "ppo",
        }
    }
}

/// The checkpoint `role`/`task=NN` of `dir`, its card read and its tensors loaded as plain parameters.
pub(crate) fn load_params(dir: &RunDir, role: Learner, task: u16) -> Result<Option<(fame_storage::Checkpoint, Vec<NamedParam>)>> {
    let Some(ckpt) = Checkpoints::new(dir).get(role, task)? else { return Ok(None) };
    let params = ckpt
        .load()?
        .into_iter()
        .map(|t| {
            let data = t
                .to_f32()
                .ok_or_else(|| PipelineError::Invalid(format!("checkpoint {}: tensor `{}` is not f32", ckpt.dir.display(), t.name)))?;
            Ok(NamedParam { name: t.name, shape: t.shape, data })
        })
        .collect::<Result<Vec<_>>>()?;
    Ok(Some((ckpt, params)))
}

/// Loads the checkpoint `role`/`task=NN` of `dir` as a policy, if it exists. A checkpoint whose card
/// names no known network, or whose tensors do not fit it, is an error naming it.
pub fn load_policy(dir: &RunDir, role: Learner, task: u16) -> Result<Option<Policy>> {
    let Some((ckpt, params)) = load_params(dir, role, task)? else { return Ok(None) };
    let bad = |detail: String| PipelineError::Invalid(format!("checkpoint {}: {detail}", ckpt.dir.display()));
    match ckpt.card.network.get("kind").and_then(|v| v.as_str()) {
        Some("minatar-qnet") => {
            let cfg = qnet_config(&ckpt.card).map_err(bad)?;
            QNet::from_parameters(cfg, &params, &Device::Cpu).map(|q| Some(Policy::Q(q))).map_err(bad)
        }
        Some("sac" | "sac-actor") => {
            let spec: ActorSpec = serde_json::from_value(ckpt.card.network.clone()).map_err(|e| bad(format!("card.network: {e}")))?;
            Actor::from_parameters(&spec, &params).map(|a| Some(Policy::Gaussian(a))).map_err(bad)
        }
        Some("ppo-nature-cnn" | "ppo-mlp") => {
            let (network, shape, actions) = ppo_network(&ckpt.card).map_err(bad)?;
            let net = PolicyNet::new(&network, &shape, actions, &mut fame_trainers::rng::Rng::new(0), &Device::Cpu).map_err(bad)?;
            net.load_named_parameters(&params).map_err(bad)?;
            Ok(Some(Policy::Categorical(net)))
        }
        other => Err(bad(format!(
            "card.network.kind is {other:?}: not a network fame knows (minatar-qnet, sac, sac-actor, ppo-nature-cnn, ppo-mlp)"
        ))),
    }
}

pub(crate) fn missing(dir: &RunDir, role: Learner, task: u16) -> PipelineError {
    PipelineError::Invalid(format!("{}: no {role} checkpoint for task {task}", Checkpoints::new(dir).dir(role, task).display()))
}

/// The error for a checkpoint of another kind than the caller needs (`wanted`, e.g. "a SAC actor").
fn wrong_kind(dir: &RunDir, role: Learner, task: u16, found: &Policy, wanted: &str) -> PipelineError {
    PipelineError::Invalid(format!("{}: a {} checkpoint, not {wanted}", Checkpoints::new(dir).dir(role, task).display(), found.learner()))
}

/// Loads a policy checkpoint that must exist.
pub fn require_policy(dir: &RunDir, role: Learner, task: u16) -> Result<Policy> {
    load_policy(dir, role, task)?.ok_or_else(|| missing(dir, role, task))
}

/// Loads the checkpoint `role`/`task=NN` of `dir` as a Q-network, if it exists.
pub fn load_qnet(dir: &RunDir, role: Learner, task: u16) -> Result<Option<QNet>> {
    match load_policy(dir, role, task)? {
        None => Ok(None),
        Some(Policy::Q(q)) => Ok(Some(q)),
        Some(other) => Err(wrong_kind(dir, role, task, &other, "a Q-network")),
    }
}

/// Loads a Q-network checkpoint that must exist.
pub fn require_qnet(dir: &RunDir, role: Learner, task: u16) -> Result<QNet> {
    load_qnet(dir, role, task)?.ok_or_else(|| missing(dir, role, task))
}

/// Loads a SAC actor checkpoint (fast or meta) that must exist.
pub fn require_actor(dir: &RunDir, role: Learner, task: u16) -> Result<Actor> {
    match require_policy(dir, role, task)? {
        Policy::Gaussian(a) => Ok(a),
        other => Err(wrong_kind(dir, role, task, &other, "a SAC actor")),
    }
}

/// Loads a PPO policy checkpoint (fast or meta) that must exist.
pub fn require_categorical(dir: &RunDir, role: Learner, task: u16) -> Result<PolicyNet> {
    match require_policy(dir, role, task)? {
        Policy::Categorical(net) => Ok(net),
        other => Err(wrong_kind(dir, role, task, &other, "a PPO policy")),
    }
}

/// Loads a SAC fast checkpoint's whole agent into `sac` (the Finetune path: actor, critics, temperature).
pub fn load_sac_agent(dir: &RunDir, task: u16, sac: &mut fame_trainers::Sac) -> Result<()> {
    let (ckpt, params) = load_params(dir, Learner::Fast, task)?.ok_or_else(|| missing(dir, Learner::Fast, task))?;
    sac.load_parameters(&params).map_err(|e| PipelineError::Invalid(format!("checkpoint {}: {e}", ckpt.dir.display())))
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
