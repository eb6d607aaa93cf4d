//! `fame integrate`: trains the chain of meta learners task by task from the stored meta buffers and
//! fast-learner checkpoints, with no environment. The meta learner after task k starts from the one after
//! task k-1 and is fitted to the buffer after task k: a Q-network for DQN runs (`fame_trainers::fame::meta`:
//! kl, q-l2, q-l2-all), a Gaussian actor for SAC runs (`fame_trainers::fame::meta_policy`: kl, wd), a
//! categorical policy network for PPO runs (kl). Run into a variant
//! (`variants/<name>/`), it writes only there and reads the run's files: swapping the divergence of a
//! finished run is one command.

use candle_core::Device;
use fame_envs::ObsRef;
use fame_storage::{Learner, Manifest, RunDir, Table};
use fame_trainers::fame::meta::{greedy_actions, integrate, q_at, IntegrationReport, MetaBatchSource, QDivergence};
use fame_trainers::fame::meta_policy::{integrate_actor, integrate_categorical, CategoricalMetaSource, PolicyDivergence, PolicyMetaSource};
use fame_trainers::ppo::PolicyNet;
use fame_trainers::rng::Rng;
use fame_trainers::sac::Actor;
use fame_trainers::{NetSpec, Policy, QNet};
use serde::Serialize;

use crate::stages::checkpoints::{require, save_policy};
use crate::config::{parse_categorical_divergence, parse_policy_divergence, Divergence, MetaActions, MetaConfig};
use crate::stages::curate::{read_meta_buffer, MetaBuffer};
use crate::stages::policy::{ActionBatch, ObsBuf};
use crate::io::write_json;
use crate::{PipelineError, Result};

/// The integration of one task, as recorded in `integration/after_task=NN.json`.
#[derive(Clone, Debug, Serialize)]
pub struct IntegrationRecord {
    pub after_task: u16,
    pub divergence: Divergence,
    pub actions: MetaActions,
    /// Whose meta buffer it was fitted to: `run` (the run's own) or `variant` (the variant's, `fame curate --variant`).
    pub buffer_from: String,
    #[serde(flatten)]
    pub report: IntegrationReport,
}

/// What one integration reads and where it writes: the run, the target (the run or a variant), the task,
/// the settings and the meta buffer.
#[derive(Clone, Copy)]
struct Integration<'a> {
    source: &'a RunDir,
    target: &'a RunDir,
    manifest: &'a Manifest,
    k: u16,
    meta: &'a MetaConfig,
    buf: &'a MetaBuffer,
}

/// Seeds of the integration after task k: fixed by the run's seed and k.
pub fn integration_seed(run_seed: u64, k: u16) -> u64 {
    Rng::new(run_seed ^ 0x1A7E_0000_0000_0000 ^ k as u64).next_u64()
}

/// Integrates the meta learner after task `k` into `target` (the run itself or a variant of `source`).
/// The kind of meta learner follows the run's fast checkpoints.
pub fn integrate_task(source: &RunDir, target: &RunDir, manifest: &Manifest, k: u16, meta: &MetaConfig) -> Result<IntegrationRecord> {
    // The variant's own buffer if it curated one, else the run's.
    let own = target != source && target.partition_dir(Table::MetaBuffer, k).exists();
    let buffer_dir = if own { target } else { source };
    // The meta learner is of the fast learner's network family: a Q-network, an actor or a categorical
    // policy (meta integration is per family, so this match is its registry).
    let fast_k = fast_network(source, manifest, k, meta)?;
    // Refused before the buffer is read, which a PT-DQN run has none of.
    if let NetSpec::PtQNet(_) = fast_k.spec() {
        return Err(not_integrable(source));
    }
    let buf = read_meta_buffer(buffer_dir, k)?;
    let job = Integration { source, target, manifest, k, meta, buf: &buf };
    let (divergence, report) = match fast_k.spec() {
        NetSpec::QNet(_) => {
            let div = meta.divergence()?;
            (Divergence::Q(div), integrate_q(&job, div, concrete(fast_k)?)?)
        }
        NetSpec::PtQNet(_) => return Err(not_integrable(source)),
        NetSpec::SacAgent(_) | NetSpec::SacActor(_) => {
            let div = parse_policy_divergence(meta.divergence)?;
            (Divergence::Policy(div), integrate_gaussian(&job, div, concrete(fast_k)?)?)
        }
        NetSpec::PpoNatureCnn { .. } | NetSpec::PpoMlp { .. } => {
            let div = parse_categorical_divergence(meta.divergence)?;
            (Divergence::Policy(div), integrate_categorical_task(&job, concrete(fast_k)?)?)
        }
    };
    let record = IntegrationRecord { after_task: k, divergence, actions: meta.actions, buffer_from: if own { "variant" } else { "run" }.into(), report };
    let path = target.integration_record(k);
    write_json(&path, &record)?;
    Ok(record)
}

/// The fast learner's network of task k: its checkpoint, or, in a run imported from a dataset (which has
/// none), a fresh network of the configured learner for the task's environment. That one only gives the
/// meta learner its family and shape, so the integrations that need the fast learner as a teacher (Q-value
/// regression, greedy actions, the Wasserstein distance) are refused there.
fn fast_network(source: &RunDir, manifest: &Manifest, k: u16, meta: &MetaConfig) -> Result<Box<dyn Policy>> {
    if let Some(policy) = crate::stages::checkpoints::load_policy(source, Learner::Fast, k)? {
        return Ok(policy);
    }
    if meta.divergence != crate::config::DivergenceName::Kl || meta.actions != MetaActions::Behaviour {
        return Err(PipelineError::Config(format!(
            "{}: no fast checkpoint of task {k} (a run imported from a dataset?): only the behaviour KL integration \
             (--divergence kl --actions behaviour) learns from the stored actions alone",
            source.root().display()
        )));
    }
    let cfg = crate::config::RunConfig::from_manifest(source, manifest)?;
    let env = fame_envs::make(&manifest.sequence[k as usize].name)?;
    let learner = cfg.learner.kind()?.build(env.as_ref(), integration_seed(manifest.seed, k)).map_err(PipelineError::Config)?;
    let (spec, params) = learner.checkpoint().map_err(PipelineError::Learner)?;
    fame_trainers::load_policy(&spec, &params).map_err(PipelineError::Learner)
}

fn not_integrable(run: &RunDir) -> PipelineError {
    PipelineError::Config(format!("{}: a PT-DQN run; its meta checkpoints are its permanent networks, not a FAME meta learner to integrate", run.root().display()))
}

/// The network a policy of the given spec is.
fn concrete<T: 'static>(policy: Box<dyn Policy>) -> Result<T> {
    let spec = policy.spec();
    policy.into_any().downcast::<T>().map(|t| *t).map_err(|_| PipelineError::Invalid(format!("a policy of {spec:?} is not the network its spec names")))
}

fn learn(e: candle_core::Error) -> PipelineError {
    PipelineError::Learner(e.to_string())
}

/// The index range of source task `t`'s samples (a buffer holds each task's samples together).
fn range_of(tasks: &[u16], t: u16) -> std::ops::Range<usize> {
    let start = tasks.iter().position(|&x| x == t).unwrap();
    let end = tasks.iter().rposition(|&x| x == t).unwrap() + 1;
    start..end
}

/// The buffer's source tasks in order.
fn source_tasks(tasks: &[u16]) -> Vec<u16> {
    let mut v = tasks.to_vec();
    v.dedup();
    v
}

fn integrate_q(job: &Integration<'_>, div: QDivergence, fast_k: QNet) -> Result<IntegrationReport> {
    let Integration { source, target, manifest, k, meta, buf } = *job;
    let cfg = *fast_k.config();
    let (ObsBuf::U8(obs), ActionBatch::Discrete(stored)) = (&buf.obs, &buf.actions) else {
        return Err(PipelineError::Invalid(format!("meta buffer after task {k}: a Q-network meta learner needs byte observations and discrete actions")));
    };
    if buf.obs_len != cfg.obs_len() {
        return Err(PipelineError::Invalid(format!(
            "meta buffer after task {k}: observations of {} bytes, the network takes {}",
            buf.obs_len,
            cfg.obs_len()
        )));
    }
    let n = stored.len();
    let ol = buf.obs_len;
    let mut actions: Vec<u32> = stored.iter().map(|&a| a as u32).collect();
    let tasks = source_tasks(&buf.tasks);
    if meta.actions == MetaActions::Greedy {
        // Relabel every task's states with its own fast learner's greedy actions.
        for &t in &tasks {
            let r = range_of(&buf.tasks, t);
            let net = if t == k { None } else { Some(require::<QNet>(source, Learner::Fast, t, "a Q-network")?) };
            let net = net.as_ref().unwrap_or(&fast_k);
            actions[r.clone()].copy_from_slice(&greedy_actions(net, &obs[r.start * ol..r.end * ol], r.len()).map_err(learn)?);
        }
    }
    let previous = if k > 0 { Some(require::<QNet>(target, Learner::Meta, k - 1, "a Q-network")?) } else { None };
    // The teacher of each sample: the previous meta learner on earlier tasks' states, Q_k on task k's.
    let teacher = |t: u16| if t == k { &fast_k } else { previous.as_ref().unwrap_or(&fast_k) };
    let targets = match div {
        QDivergence::QL2 => {
            let mut y = vec![0f32; n];
            for &t in &tasks {
                let r = range_of(&buf.tasks, t);
                y[r.clone()].copy_from_slice(&q_at(teacher(t), &obs[r.start * ol..r.end * ol], &actions[r]).map_err(learn)?);
            }
            Some(y)
        }
        QDivergence::QL2All => {
            let a = cfg.actions;
            let mut y = vec![0f32; n * a];
            for &t in &tasks {
                let r = range_of(&buf.tasks, t);
                y[r.start * a..r.end * a].copy_from_slice(&teacher(t).q_values(&obs[r.start * ol..r.end * ol], r.len()).map_err(learn)?);
            }
            Some(y)
        }
        QDivergence::Kl { .. } => None,
    };
    let net = match &previous {
        Some(p) => p.duplicate().map_err(learn)?,
        None => QNet::new(cfg, &mut Rng::new(integration_seed(manifest.seed, k) ^ 0x17), &Device::Cpu).map_err(learn)?,
    };
    let data = MetaBatchSource { obs, actions: &actions, tasks: &buf.tasks, targets: targets.as_deref() };
    let report = integrate(&net, &data, div, &meta.integrate(integration_seed(manifest.seed, k))).map_err(PipelineError::Learner)?;
    save_policy(target, manifest, Learner::Meta, k, &net)?;
    Ok(report)
}

fn integrate_gaussian(job: &Integration<'_>, div: PolicyDivergence, fast_k: Actor) -> Result<IntegrationReport> {
    let Integration { source, target, manifest, k, meta, buf } = *job;
    let spec = fast_k.spec();
    let (ObsBuf::F32(obs), ActionBatch::Continuous { values: stored, .. }) = (&buf.obs, &buf.actions) else {
        return Err(PipelineError::Invalid(format!("meta buffer after task {k}: a SAC meta actor needs float observations and box actions")));
    };
    if buf.obs_len != spec.obs_dim || stored.len() != buf.tasks.len() * spec.act_dim {
        return Err(PipelineError::Invalid(format!(
            "meta buffer after task {k}: observations of {} values and {} action values per sample; the actor takes {} and gives {}",
            buf.obs_len,
            stored.len() / buf.tasks.len().max(1),
            spec.obs_dim,
            spec.act_dim
        )));
    }
    let (ol, ad) = (buf.obs_len, spec.act_dim);
    let tasks = source_tasks(&buf.tasks);
    let mut actions = stored.clone();
    if meta.actions == MetaActions::Greedy {
        // Relabel every task's states with its own fast actor's deterministic actions.
        for &t in &tasks {
            let r = range_of(&buf.tasks, t);
            let own = if t == k { None } else { Some(require::<Actor>(source, Learner::Fast, t, "a SAC actor")?) };
            let actor = own.as_ref().unwrap_or(&fast_k);
            actions[r.start * ad..r.end * ad].copy_from_slice(&actor.deterministic_actions(&obs[r.start * ol..r.end * ol], r.len()).map_err(learn)?);
        }
    }
    let previous = if k > 0 { Some(require::<Actor>(target, Learner::Meta, k - 1, "a SAC actor")?) } else { None };
    let targets = match div {
        PolicyDivergence::Wd => {
            // The previous meta actor's (mean, std) on earlier tasks' states, the fast actor's on task k's.
            let (mut means, mut stds) = (vec![0f32; actions.len()], vec![0f32; actions.len()]);
            for &t in &tasks {
                let r = range_of(&buf.tasks, t);
                let teacher = if t == k { &fast_k } else { previous.as_ref().unwrap_or(&fast_k) };
                let (m, s) = teacher.mean_std(&obs[r.start * ol..r.end * ol], r.len()).map_err(learn)?;
                means[r.start * ad..r.end * ad].copy_from_slice(&m);
                stds[r.start * ad..r.end * ad].copy_from_slice(&s);
            }
            Some((means, stds))
        }
        PolicyDivergence::Kl => None,
    };
    let actor = match &previous {
        Some(p) => Actor::from_parameters(&spec, &p.named_parameters().map_err(learn)?).map_err(PipelineError::Learner)?,
        None => Actor::fresh(&spec, 1.0, integration_seed(manifest.seed, k) ^ 0x17).map_err(learn)?,
    };
    let data = PolicyMetaSource { obs, actions: &actions, tasks: &buf.tasks, targets: targets.as_ref().map(|(m, s)| (m.as_slice(), s.as_slice())) };
    let report = integrate_actor(&actor, &data, div, &meta.integrate(integration_seed(manifest.seed, k))).map_err(PipelineError::Learner)?;
    save_policy(target, manifest, Learner::Meta, k, &actor)?;
    Ok(report)
}

fn integrate_categorical_task(job: &Integration<'_>, fast_k: PolicyNet) -> Result<IntegrationReport> {
    let Integration { source, target, manifest, k, meta, buf } = *job;
    let ActionBatch::Discrete(stored) = &buf.actions else {
        return Err(PipelineError::Invalid(format!("meta buffer after task {k}: a PPO meta policy needs discrete actions")));
    };
    if buf.obs_len != fast_k.obs_len() {
        return Err(PipelineError::Invalid(format!(
            "meta buffer after task {k}: observations of {} values, the network takes {:?}",
            buf.obs_len,
            fast_k.obs_shape()
        )));
    }
    let ol = buf.obs_len;
    let mut actions: Vec<u32> = stored.iter().map(|&a| a as u32).collect();
    if meta.actions == MetaActions::Greedy {
        // Relabel every task's states with its own fast policy's greedy actions.
        for t in source_tasks(&buf.tasks) {
            let r = range_of(&buf.tasks, t);
            let own = if t == k { None } else { Some(require::<PolicyNet>(source, Learner::Fast, t, "a PPO policy")?) };
            let net = own.as_ref().unwrap_or(&fast_k);
            let obs = match buf.obs.as_ref() {
                ObsRef::U8(o) => ObsRef::U8(&o[r.start * ol..r.end * ol]),
                ObsRef::F32(o) => ObsRef::F32(&o[r.start * ol..r.end * ol]),
            };
            let mut greedy = ActionBatch::Discrete(Vec::new());
            Policy::actions(net, obs, r.len(), &mut greedy).map_err(PipelineError::Learner)?;
            let ActionBatch::Discrete(g) = greedy else { unreachable!("a categorical policy gives discrete actions") };
            actions[r].iter_mut().zip(g).for_each(|(a, g)| *a = g as u32);
        }
    }
    let net = match k {
        0 => PolicyNet::new(fast_k.network(), fast_k.obs_shape(), fast_k.actions(), &mut Rng::new(integration_seed(manifest.seed, k) ^ 0x17), &Device::Cpu)
            .map_err(PipelineError::Learner)?,
        _ => {
            let previous = require::<PolicyNet>(target, Learner::Meta, k - 1, "a PPO policy")?;
            if previous.parameter_shapes() != fast_k.parameter_shapes() {
                return Err(PipelineError::Invalid(format!("meta checkpoint of task {}: not the fast learner's network", k - 1)));
            }
            previous
        }
    };
    let data = CategoricalMetaSource { obs: buf.obs.as_ref(), actions: &actions, tasks: &buf.tasks };
    let report = integrate_categorical(&net, &data, &meta.integrate(integration_seed(manifest.seed, k))).map_err(PipelineError::Learner)?;
    save_policy(target, manifest, Learner::Meta, k, &net)?;
    Ok(report)
}

