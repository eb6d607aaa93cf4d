//! PackNet (Mallya & Lazebnik 2018), the paper's baseline on the Atari modes and Meta-World: one network
//! whose weights are owned task by task, pruned and held ([`fame_trainers::baselines::packnet`] has the algorithm),
//! with one output head per task, for DQN, SAC and PPO. The previous task's network and owners go on to
//! the next task, whose optimiser is fresh, as every method's here. Over SAC PackNet packs the actor alone
//! and the critics start fresh at every task (`packnet.critics`, the authors' Meta-World code; `owned`
//! packs and carries them as the rest of the network). As CompoNet's code, the free weights the pruning
//! zeroed are stored with their values from before it (`packnet.free_weights`), and PPO's masks apply
//! after the gradient-norm clip (`packnet.masks`).
//!
//! A fast checkpoint holds the network with the current task's head (so it loads as a plain policy of its
//! learner), the owners (`packnet.owner.<weight>`) and the head of every task position so far
//! (`packnet.head.<position>.<parameter>`). The policy of task index i at checkpoint k is the network of
//! the last position p <= k that trained i ([`fame_trainers::baselines::packnet::task_view`]) with p's head: what
//! PackNet plays with the task identity known. A task not met yet plays the checkpoint as it is.

use std::collections::BTreeMap;

use fame_storage::{Learner as Role, RunDir};
use fame_trainers::baselines::packnet::{stored_owners, task_view, Owners, PackNetConfig, STORED_PREFIX};
use fame_trainers::fame::warmup::Decision;
use fame_trainers::{LearnerSettings, NamedParam, NetSpec, Policy};

use crate::stages::checkpoints::{card_spec, load_params_at, missing, save_at, with_fresh};
use crate::config::{FreeWeights, MaskOrder, PackNetSection, RunConfig};
use crate::continual::task::{ContinualMethod, Plan, TaskContext, TaskRun};
use crate::stages::checkpoints::StoredFast;
use crate::{PipelineError, Result};

pub(crate) struct PackNet;

impl ContinualMethod for PackNet {
    fn resolve(&self, cfg: &mut RunConfig, plan: Plan) {
        let own = cfg.packnet.take().unwrap_or_default();
        cfg.clear_method_sections();
        cfg.packnet = Some(PackNetSection { share: Some(own.share_for(plan.tasks)), ..own });
    }

    fn check(&self, cfg: &RunConfig, plan: Plan) -> std::result::Result<(), String> {
        let s = cfg.packnet.clone().unwrap_or_default();
        if !(s.retrain_fraction > 0.0 && s.retrain_fraction < 1.0) {
            return Err(format!("packnet.retrain_fraction = {}: in (0, 1)", s.retrain_fraction));
        }
        if let Some(share) = s.share {
            if !(share > 0.0 && share <= 1.0) {
                return Err(format!("packnet.share = {share}: in (0, 1]"));
            }
            let tasks = plan.tasks;
            if share * tasks as f64 > 1.0 + 1e-9 {
                return Err(format!("packnet.share = {share} for {tasks} tasks is more than the whole network: the last tasks would find no free weights"));
            }
        }
        Ok(())
    }

    fn settings(&self, cfg: &RunConfig, plan: Plan, position: u16, settings: LearnerSettings) -> Result<LearnerSettings> {
        let s = cfg.packnet.clone().unwrap_or_default();
        let scope = s.scope_for(cfg.learner.algo).map(String::from);
        let settings = match settings {
            LearnerSettings::Ppo(ppo) => LearnerSettings::Ppo(fame_trainers::PpoConfig { clip_before_masks: s.masks == MaskOrder::AfterClip, ..ppo }),
            other => other,
        };
        let restore_free = s.free_weights == FreeWeights::Restore;
        Ok(LearnerSettings::PackNet(Box::new(settings), PackNetConfig { position, share: s.share_for(plan.tasks), retrain_fraction: s.retrain_fraction, scope, restore_free }))
    }

    /// The previous task's network and owners, with the head last trained on this task's index or, for
    /// an index met for the first time, this learner's fresh head; what PackNet does not pack (SAC's
    /// critics and temperature with `critics = "fresh"`) this learner's fresh values.
    fn start_task(&self, task: &mut TaskRun<'_>) -> Result<Option<Decision>> {
        let (ctx, k) = (task.ctx, task.ctx.k);
        let learn = PipelineError::Learner;
        let scope = scope(ctx.cfg);
        let (spec, fresh) = task.learner.checkpoint().map_err(learn)?;
        let stored = Stored::load(ctx.run, k - 1, None)?;
        let head = match ctx.manifest.last_positions(k - 1).get(&ctx.entry().task_index) {
            Some(&p) => stored.head(p)?.to_vec(),
            None => fresh.iter().filter(|p| is_head(&spec, scope, &p.name)).cloned().collect(),
        };
        let mut params = with_head(&stored.params, &head);
        let at = |e: String| PipelineError::Invalid(format!("task {k}: the fast checkpoint of task {}: {e}", k - 1));
        if let Some(scope) = scope {
            with_fresh(&mut params, &fresh, |name| !name.starts_with(scope) && !name.starts_with(STORED_PREFIX)).map_err(at)?;
        }
        task.learner.continue_from(&params).map_err(at)?;
        Ok(None)
    }

    /// The network trained on this task, its owners and every task's head (its own as position k's).
    fn save(&self, ctx: &TaskContext<'_>, learner: &dyn fame_trainers::Learner, step: Option<u64>) -> Result<()> {
        let (spec, mut params) = learner.checkpoint().map_err(PipelineError::Learner)?;
        let owners = stored_owners(&spec, &params).map_err(PipelineError::Learner)?;
        if step.is_none() && !owners.values().flatten().any(|&o| o == ctx.k + 1) {
            return Err(PipelineError::Learner(format!("PackNet: task {} ended before its pruning (too few training steps)", ctx.k)));
        }
        let mut heads = if ctx.k > 0 { Stored::load(ctx.run, ctx.k - 1, None)?.heads } else { BTreeMap::new() };
        heads.insert(ctx.k, params.iter().filter(|p| is_head(&spec, scope(ctx.cfg), &p.name)).cloned().collect());
        for (position, head) in heads {
            params.extend(head.into_iter().map(|p| NamedParam { name: stored_head_name(position, &p.name), ..p }));
        }
        save_at(ctx.run, ctx.manifest, Role::Fast, ctx.k, step, &spec, &params)
    }

    fn policies_by_task(&self, stored: &StoredFast<'_>, policy: &dyn Policy) -> Result<BTreeMap<u16, Box<dyn Policy>>> {
        let spec = policy.spec();
        let (k, step) = (stored.k, stored.step);
        let manifest = stored.manifest;
        let stored = Stored::load(stored.run, k, step)?;
        let mut by_task = BTreeMap::new();
        for (index, p) in manifest.last_positions(k) {
            let head = with_head(&stored.params, stored.head(p)?);
            // Within task k (an intermediate checkpoint) its own network is the one training: the weights
            // no task owns yet are still its own (before its pruning).
            let params = if step.is_some() && p == k { task_view(&head, &Owners::new(), p) } else { task_view(&head, &stored.owners, p) };
            by_task.insert(index, fame_trainers::load_policy(&spec, &params).map_err(PipelineError::Learner)?);
        }
        Ok(by_task)
    }

    fn has_models_by_task(&self) -> bool {
        true
    }
}

/// What a PackNet fast checkpoint holds: its tensors, the owners and the heads by task position.
struct Stored {
    params: Vec<NamedParam>,
    owners: Owners,
    heads: BTreeMap<u16, Vec<NamedParam>>,
    dir: std::path::PathBuf,
}

impl Stored {
    /// The fast checkpoint of position k (at its end, or at `step`).
    fn load(run: &RunDir, k: u16, step: Option<u64>) -> Result<Stored> {
        let (ckpt, params) = load_params_at(run, Role::Fast, k, step)?.ok_or_else(|| missing(run, Role::Fast, k))?;
        let bad = |detail: String| PipelineError::Invalid(format!("checkpoint {}: {detail}", ckpt.dir.display()));
        let spec = card_spec(&ckpt.card).map_err(bad)?;
        let owners = stored_owners(&spec, &params).map_err(bad)?;
        let mut heads: BTreeMap<u16, Vec<NamedParam>> = BTreeMap::new();
        let prefix = format!("{STORED_PREFIX}head.");
        for p in params.iter() {
            let Some(rest) = p.name.strip_prefix(&prefix) else { continue };
            let (position, name) = rest.split_once('.').ok_or_else(|| bad(format!("tensor `{}` is not a head", p.name)))?;
            let position: u16 = position.parse().map_err(|_| bad(format!("tensor `{}`: no task position", p.name)))?;
            heads.entry(position).or_default().push(NamedParam { name: name.to_string(), ..p.clone() });
        }
        let params = params.into_iter().filter(|p| !p.name.starts_with(&prefix)).collect();
        Ok(Stored { params, owners, heads, dir: ckpt.dir })
    }

    /// The head of task position p.
    fn head(&self, p: u16) -> Result<&[NamedParam]> {
        self.heads.get(&p).map(Vec::as_slice).ok_or_else(|| PipelineError::Invalid(format!("checkpoint {}: no head of task position {p}", self.dir.display())))
    }
}

fn is_head(spec: &NetSpec, scope: Option<&str>, name: &str) -> bool {
    fame_trainers::baselines::packnet::part(spec, scope, name) == fame_trainers::baselines::packnet::Part::Head
}

/// The parameters the run's PackNet packs ([`PackNetSection::scope_for`]).
fn scope(cfg: &RunConfig) -> Option<&'static str> {
    cfg.packnet.clone().unwrap_or_default().scope_for(cfg.learner.algo)
}

fn stored_head_name(position: u16, name: &str) -> String {
    format!("{STORED_PREFIX}head.{position}.{name}")
}

/// `params` with the head tensors of `head` in place of theirs.
fn with_head(params: &[NamedParam], head: &[NamedParam]) -> Vec<NamedParam> {
    params.iter().map(|p| head.iter().find(|h| h.name == p.name).unwrap_or(p).clone()).collect()
}
