//! `fame integrate`: trains the chain of meta learners task by task from the stored meta buffers and
//! fast-learner checkpoints, with no environment. The meta learner after task k starts from the one after
//! task k-1 and is fitted to the buffer after task k (`fame_trainers::meta`). Run into a variant
//! (`variants/<name>/`), it writes only there and reads the run's files: swapping the divergence of a
//! finished run is one command.

use candle_core::Device;
use fame_storage::{Learner, Manifest, RunDir, Table};
use fame_trainers::meta::{greedy_actions, integrate, q_at, IntegrationReport, MetaBatchSource, QDivergence};
use fame_trainers::rng::Rng;
use fame_trainers::QNet;
use serde::Serialize;

use crate::checkpoints::{require_qnet, save_qnet};
use crate::config::{MetaActions, MetaConfig};
use crate::curate::read_meta_buffer;
use crate::{PipelineError, Result};

/// The integration of one task, as recorded in `integration/after_task=NN.json`.
#[derive(Clone, Debug, Serialize)]
pub struct IntegrationRecord {
    pub after_task: u16,
    pub divergence: QDivergence,
    pub actions: MetaActions,
    pub buffer_from: String,
    #[serde(flatten)]
    pub report: IntegrationReport,
}

/// Seeds of the integration after task k: fixed by the run's seed and k.
pub fn integration_seed(run_seed: u64, k: u16) -> u64 {
    Rng::new(run_seed ^ 0x1A7E_0000_0000_0000 ^ k as u64).next_u64()
}

/// Integrates the meta learner after task `k` into `target` (the run itself or a variant of `source`).
pub fn integrate_task(source: &RunDir, target: &RunDir, manifest: &Manifest, k: u16, meta: &MetaConfig) -> Result<IntegrationRecord> {
    let div = meta.divergence()?;
    let fast_k = require_qnet(source, Learner::Fast, k)?;
    let cfg = *fast_k.config();
    // The variant's own buffer if it curated one, else the run's.
    let buffer_dir = if target.partition_dir(Table::MetaBuffer, k).exists() { target } else { source };
    let buf = read_meta_buffer(buffer_dir, k)?;
    if buf.obs_len != cfg.obs_len() {
        return Err(PipelineError::Invalid(format!(
            "meta buffer after task {k}: observations of {} bytes, the network takes {}",
            buf.obs_len,
            cfg.obs_len()
        )));
    }
    let err = |e: candle_core::Error| PipelineError::Learner(e.to_string());
    let n = buf.actions.len();
    let range_of = |t: u16| {
        let start = buf.tasks.iter().position(|&x| x == t).unwrap();
        let end = buf.tasks.iter().rposition(|&x| x == t).unwrap() + 1;
        start..end
    };
    let mut source_tasks: Vec<u16> = buf.tasks.clone();
    source_tasks.dedup();
    let mut actions = buf.actions.clone();
    if meta.actions == MetaActions::Greedy {
        // Relabel every task's states with its own fast learner's greedy actions.
        for &t in &source_tasks {
            let r = range_of(t);
            let net = if t == k { None } else { Some(require_qnet(source, Learner::Fast, t)?) };
            let net = net.as_ref().unwrap_or(&fast_k);
            let obs = &buf.obs[r.start * buf.obs_len..r.end * buf.obs_len];
            actions[r.clone()].copy_from_slice(&greedy_actions(net, obs, r.len()).map_err(err)?);
        }
    }
    let previous = if k > 0 { Some(require_qnet(target, Learner::Meta, k - 1)?) } else { None };
    let targets = match div {
        QDivergence::QL2 => {
            // y = Q_{k-1}^M(s, a) on earlier tasks' states, Q_k(s, a) on task k's.
            let mut y = vec![0f32; n];
            for &t in &source_tasks {
                let r = range_of(t);
                let net = if t == k { &fast_k } else { previous.as_ref().unwrap_or(&fast_k) };
                let obs = &buf.obs[r.start * buf.obs_len..r.end * buf.obs_len];
                y[r.clone()].copy_from_slice(&q_at(net, obs, &actions[r]).map_err(err)?);
            }
            Some(y)
        }
        QDivergence::QL2All => {
            // Every action's value: the previous meta learner's on earlier tasks' states, Q_k's on task k's.
            let a = cfg.actions;
            let mut y = vec![0f32; n * a];
            for &t in &source_tasks {
                let r = range_of(t);
                let net = if t == k { &fast_k } else { previous.as_ref().unwrap_or(&fast_k) };
                let obs = &buf.obs[r.start * buf.obs_len..r.end * buf.obs_len];
                y[r.start * a..r.end * a].copy_from_slice(&net.q_values(obs, r.len()).map_err(err)?);
            }
            Some(y)
        }
        QDivergence::Kl { .. } => None,
    };
    let net = match &previous {
        Some(p) => {
            let net = QNet::new(cfg, &mut Rng::new(0), &Device::Cpu).map_err(err)?;
            net.copy_from(p).map_err(err)?;
            net
        }
        None => QNet::new(cfg, &mut Rng::new(integration_seed(manifest.seed, k) ^ 0x17), &Device::Cpu).map_err(err)?,
    };
    let data = MetaBatchSource { obs: &buf.obs, actions: &actions, tasks: &buf.tasks, targets: targets.as_deref() };
    let report = integrate(&net, &data, div, &meta.integrate(integration_seed(manifest.seed, k))).map_err(PipelineError::Learner)?;
    save_qnet(target, manifest, Learner::Meta, k, &cfg, &net.named_parameters().map_err(err)?)?;
    let record = IntegrationRecord {
        after_task: k,
        divergence: div,
        actions: meta.actions,
        buffer_from: buffer_dir.root().display().to_string(),
        report,
    };
    let path = target.root().join("integration").join(format!("after_task={k:02}.json"));
    write_json(&path, &record)?;
    Ok(record)
}

/// Writes a JSON file atomically (temporary name, then rename).
pub(crate) fn write_json(path: &std::path::Path, value: &impl Serialize) -> Result<()> {
    let dir = path.parent().expect("a file in a directory");
    std::fs::create_dir_all(dir).map_err(|source| PipelineError::Io { path: dir.into(), source })?;
    let tmp = dir.join(format!(".{}.tmp", path.file_name().unwrap().to_string_lossy()));
    let text = serde_json::to_string_pretty(value).expect("serialises");
    std::fs::write(&tmp, text).map_err(|source| PipelineError::Io { path: tmp.clone(), source })?;
    std::fs::rename(&tmp, path).map_err(|source| PipelineError::Io { path: path.into(), source })
}
