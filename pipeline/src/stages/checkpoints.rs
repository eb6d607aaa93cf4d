//! Checkpoints in the run directory: the trainers' plain parameters to the store's tensors and back, and
//! the network's [`NetSpec`] as the card's `network`, so a checkpoint rebuilds its network alone
//! ([`fame_trainers::load_policy`]). A DQN checkpoint is a Q-network (`minatar-qnet`); a SAC fast
//! checkpoint holds the whole agent (actor, critics, temperature: `sac`), a SAC meta checkpoint the actor
//! only (`sac-actor`), and both load as the actor; a PPO checkpoint holds the policy and value network
//! (`ppo-nature-cnn` or `ppo-mlp`).

use fame_storage::{CheckpointCard, Checkpoints, Learner, Manifest, RunDir, Tensor};
use fame_trainers::{NamedParam, NetSpec, Policy};

use crate::{PipelineError, Result};

/// Stores parameters of a network of `spec` as the checkpoint `role`/`task=k` of `dir` (a run or a variant
/// of the run whose manifest is given), with its card: the learner and the network from `spec`.
pub fn save(dir: &RunDir, manifest: &Manifest, role: Learner, k: u16, spec: &NetSpec, params: &[NamedParam]) -> Result<()> {
    save_at(dir, manifest, role, k, None, spec, params)
}

/// [`save`] of the checkpoint at the end of task k (`step` None) or of an intermediate one within it.
pub fn save_at(dir: &RunDir, manifest: &Manifest, role: Learner, k: u16, step: Option<u64>, spec: &NetSpec, params: &[NamedParam]) -> Result<()> {
    let card = CheckpointCard {
        learner: spec.algo().into(),
        role: role.as_str().into(),
        network: serde_json::to_value(spec).expect("a network spec serialises"),
        task_position: k,
        step,
        task_name: manifest.sequence[k as usize].name.clone(),
        sequence: manifest.sequence.iter().map(|t| t.name.clone()).collect(),
        config_hash: config_hash(&manifest.config),
        created: fame_storage::manifest::now(),
    };
    let tensors: Vec<Tensor> = params.iter().map(|p| Tensor::f32(&p.name, &p.shape, &p.data)).collect();
    Checkpoints::new(dir).save(&card, &tensors)?;
    Ok(())
}

/// Stores a policy (a meta learner) as the checkpoint `role`/`task=k` of `dir`.
pub fn save_policy(dir: &RunDir, manifest: &Manifest, role: Learner, k: u16, policy: &dyn Policy) -> Result<()> {
    save(dir, manifest, role, k, &policy.spec(), &policy.parameters().map_err(PipelineError::Learner)?)
}

/// The network a checkpoint's card describes.
pub fn card_spec(card: &CheckpointCard) -> std::result::Result<NetSpec, String> {
    let kind = card.network.get("kind").and_then(|v| v.as_str());
    if !kind.is_some_and(|k| NetSpec::KINDS.contains(&k)) {
        return Err(format!("card.network.kind is {kind:?}: not a network fame knows ({})", NetSpec::KINDS.join(", ")));
    }
    serde_json::from_value(card.network.clone()).map_err(|e| format!("card.network: {e}"))
}

/// The checkpoint `role`/`task=NN` of `dir`, its card read and its tensors loaded as plain parameters.
pub(crate) fn load_params(dir: &RunDir, role: Learner, task: u16) -> Result<Option<(fame_storage::Checkpoint, Vec<NamedParam>)>> {
    load_params_at(dir, role, task, None)
}

/// [`load_params`] of the checkpoint at the end of a task (`step` None) or of an intermediate one.
pub(crate) fn load_params_at(dir: &RunDir, role: Learner, task: u16, step: Option<u64>) -> Result<Option<(fame_storage::Checkpoint, Vec<NamedParam>)>> {
    let Some(ckpt) = Checkpoints::new(dir).get_at(role, task, step)? else { return Ok(None) };
    Ok(Some(params_of(ckpt)?))
}

/// A stored checkpoint's tensors as plain parameters.
pub(crate) fn params_of(ckpt: fame_storage::Checkpoint) -> Result<(fame_storage::Checkpoint, Vec<NamedParam>)> {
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
    Ok((ckpt, params))
}

/// The parameters of a checkpoint that must exist.
pub(crate) fn require_params(dir: &RunDir, role: Learner, task: u16) -> Result<Vec<NamedParam>> {
    Ok(load_params(dir, role, task)?.ok_or_else(|| missing(dir, role, task))?.1)
}

/// `params` with `own`'s values (a fresh learner's) for the parameters `fresh` names: the parts a method
/// starts anew at a task (PT-DQN's transient network, PPO Finetune's heads, a MultiHead head met for the
/// first time, PackNet's unpacked SAC critics). A name `own` lacks is an error naming it.
pub(crate) fn with_fresh(params: &mut [NamedParam], own: &[NamedParam], fresh: impl Fn(&str) -> bool) -> std::result::Result<(), String> {
    for p in params.iter_mut().filter(|p| fresh(&p.name)) {
        *p = own.iter().find(|o| o.name == p.name).cloned().ok_or_else(|| format!("`{}` is not a parameter of the learner", p.name))?;
    }
    Ok(())
}

/// Loads the checkpoint `role`/`task=NN` of `dir` as a policy, if it exists. A checkpoint whose card
/// names no known network, or whose tensors do not fit it, is an error naming it.
pub fn load_policy(dir: &RunDir, role: Learner, task: u16) -> Result<Option<Box<dyn Policy>>> {
    Checkpoints::new(dir).get(role, task)?.map(policy_of).transpose()
}

/// A stored checkpoint as a policy.
pub fn policy_of(ckpt: fame_storage::Checkpoint) -> Result<Box<dyn Policy>> {
    let (ckpt, params) = params_of(ckpt)?;
    let bad = |detail: String| PipelineError::Invalid(format!("checkpoint {}: {detail}", ckpt.dir.display()));
    let spec = card_spec(&ckpt.card).map_err(bad)?;
    fame_trainers::load_policy(&spec, &params).map_err(bad)
}

pub(crate) fn missing(dir: &RunDir, role: Learner, task: u16) -> PipelineError {
    PipelineError::Invalid(format!("{}: no {role} checkpoint for task {task}", Checkpoints::new(dir).dir(role, task).display()))
}

/// Loads a policy checkpoint that must exist.
pub fn require_policy(dir: &RunDir, role: Learner, task: u16) -> Result<Box<dyn Policy>> {
    load_policy(dir, role, task)?.ok_or_else(|| missing(dir, role, task))
}

/// Loads a checkpoint that must exist and be the network `T` (`wanted` names it: "a Q-network").
pub fn require<T: Policy>(dir: &RunDir, role: Learner, task: u16, wanted: &str) -> Result<T> {
    let policy = require_policy(dir, role, task)?;
    let algo = policy.spec().algo();
    policy.into_any().downcast::<T>().map(|t| *t).map_err(|_| {
        PipelineError::Invalid(format!("{}: a {algo} checkpoint, not {wanted}", Checkpoints::new(dir).dir(role, task).display()))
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

/// A stored fast checkpoint of a run, as a method's per-task policies read it (`ContinualMethod::policies_by_task`): task position
/// `k`, at its end (`step` None) or the intermediate one after `step` of its steps.
pub(crate) struct StoredFast<'a> {
    pub run: &'a RunDir,
    pub manifest: &'a Manifest,
    pub k: u16,
    pub step: Option<u64>,
}
