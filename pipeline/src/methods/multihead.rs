//! The MultiHead baseline of the paper's MinAtar table (DQN "with multi-heads that knows the task
//! identity"): one output head per distinct task (`task_index`: per game, as the authors' `envs_to_id`),
//! over a shared trunk (convolution and hidden layer); the head of the task on is trained and chosen by
//! the known task identity when the learner acts or is evaluated.
//!
//! `multihead.start` (docs/FIDELITY.md): `fresh` (default) re-creates the whole network at every task, as
//! the authors' `DQN_multi_task.py` (`--reset 1`) and the appendix's reset of every learner but Finetune's;
//! the heads of earlier tasks start again with it, so a checkpoint holds the head of its own task only and
//! plays every other task with it. `previous` carries the trunk and every head from task to task (fame
//! before definitions 2): a task met again continues its stored head, one met for the first time a fresh
//! head.
//!
//! A fast checkpoint holds the network with the current task's head as `head.*` (so it loads as a plain
//! Q-network) and every head so far as `heads.<task_index>.{weight,bias}`. Evaluated on a task whose head
//! it has, a checkpoint plays with that head; on a task it has not met yet, with its current head.

use std::collections::BTreeMap;

use fame_storage::{Learner, RunDir};
use fame_trainers::fame::warmup::Decision;
use fame_trainers::{NamedParam, Policy};

use crate::stages::checkpoints::{load_params_at, missing, require_params, save_at, with_fresh};
use crate::config::{RunConfig, Start};
use crate::continual::task::{ContinualMethod, Plan, TaskContext, TaskRun};
use crate::stages::checkpoints::StoredFast;
use crate::{PipelineError, Result};

pub(crate) struct MultiHead;

fn start(cfg: &RunConfig) -> Start {
    cfg.multihead.clone().unwrap_or_default().start
}

impl ContinualMethod for MultiHead {
    fn resolve(&self, cfg: &mut RunConfig, _plan: Plan) {
        let own = cfg.multihead.take().unwrap_or_default();
        cfg.clear_method_sections();
        cfg.multihead = Some(own);
    }

    /// `fresh`: the fresh network. `previous`: the previous task's trunk, and the stored head of this
    /// task's index or, for a task met for the first time, this learner's fresh head.
    fn start_task(&self, task: &mut TaskRun<'_>) -> Result<Option<Decision>> {
        if start(task.ctx.cfg) == Start::Fresh {
            return Ok(None);
        }
        let (run, k, index) = (task.ctx.run, task.ctx.k, task.ctx.entry().task_index);
        let learn = PipelineError::Learner;
        let fresh = task.learner.checkpoint().map_err(learn)?.1;
        let heads = stored_heads(run, k - 1, None)?;
        let mut params = with_head(&require_params(run, Learner::Fast, k - 1)?, &heads, index);
        if !heads.contains_key(&index) {
            with_fresh(&mut params, &fresh, |name| name.starts_with("head.")).map_err(learn)?;
        }
        task.learner.continue_from(&params).map_err(learn)?;
        Ok(None)
    }

    /// The network trained on this task's index, with every head so far (`previous`) or its own alone
    /// (`fresh`: the others were re-created with the network).
    fn save(&self, ctx: &TaskContext<'_>, learner: &dyn fame_trainers::Learner, step: Option<u64>) -> Result<()> {
        let (spec, params) = learner.checkpoint().map_err(PipelineError::Learner)?;
        let carried = ctx.k > 0 && start(ctx.cfg) == Start::Previous;
        let heads = if carried { stored_heads(ctx.run, ctx.k - 1, None)? } else { Default::default() };
        save_at(ctx.run, ctx.manifest, Learner::Fast, ctx.k, step, &spec, &checkpoint_params(params, heads, ctx.entry().task_index))
    }

    fn policies_by_task(&self, stored: &StoredFast<'_>, policy: &dyn Policy) -> Result<BTreeMap<u16, Box<dyn Policy>>> {
        policies_by_task(stored.run, stored.k, stored.step, policy)
    }

    fn has_models_by_task(&self) -> bool {
        true
    }
}

/// The stored heads: task index -> `[weight, bias]` named as the network's `head.weight`, `head.bias`.
type Heads = BTreeMap<u16, [NamedParam; 2]>;

fn stored_name(task: u16, field: &str) -> String {
    format!("heads.{task}.{field}")
}

/// The heads stored with the fast checkpoint of task position k (at its end, or at `step`; empty for a
/// checkpoint without heads).
fn stored_heads(run: &RunDir, k: u16, step: Option<u64>) -> Result<Heads> {
    let (ckpt, params) = load_params_at(run, Learner::Fast, k, step)?.ok_or_else(|| missing(run, Learner::Fast, k))?;
    let mut heads: BTreeMap<u16, [Option<NamedParam>; 2]> = BTreeMap::new();
    for p in params {
        let Some(rest) = p.name.strip_prefix("heads.") else { continue };
        let bad = || PipelineError::Invalid(format!("checkpoint {}: tensor `{}` is not a head", ckpt.dir.display(), p.name));
        let (task, field) = rest.split_once('.').ok_or_else(bad)?;
        let task: u16 = task.parse().map_err(|_| bad())?;
        let slot = match field {
            "weight" => 0,
            "bias" => 1,
            _ => return Err(bad()),
        };
        heads.entry(task).or_default()[slot] = Some(NamedParam { name: format!("head.{field}"), ..p });
    }
    heads
        .into_iter()
        .map(|(task, [w, b])| match (w, b) {
            (Some(w), Some(b)) => Ok((task, [w, b])),
            _ => Err(PipelineError::Invalid(format!("checkpoint {}: head {task} lacks its weight or bias", ckpt.dir.display()))),
        })
        .collect()
}

/// `params` (a Q-network's) with the head of `task` from `heads`, if there is one.
fn with_head(params: &[NamedParam], heads: &Heads, task: u16) -> Vec<NamedParam> {
    let mut out: Vec<NamedParam> = params.iter().filter(|p| !p.name.starts_with("heads.")).cloned().collect();
    if let Some(head) = heads.get(&task) {
        for h in head {
            if let Some(p) = out.iter_mut().find(|p| p.name == h.name) {
                *p = h.clone();
            }
        }
    }
    out
}

/// The checkpoint tensors of a network trained on `task`: its parameters, and every head (its own as
/// `task`'s).
fn checkpoint_params(params: Vec<NamedParam>, mut heads: Heads, task: u16) -> Vec<NamedParam> {
    let own = |field: &str| params.iter().find(|p| p.name == format!("head.{field}")).cloned().expect("a Q-network has a head");
    heads.insert(task, [own("weight"), own("bias")]);
    let mut out = params;
    for (t, [w, b]) in heads {
        out.push(NamedParam { name: stored_name(t, "weight"), ..w });
        out.push(NamedParam { name: stored_name(t, "bias"), ..b });
    }
    out
}

/// The policy of fast checkpoint k for every task index it has a head for.
fn policies_by_task(run: &RunDir, k: u16, step: Option<u64>, policy: &dyn Policy) -> Result<BTreeMap<u16, Box<dyn Policy>>> {
    let heads = stored_heads(run, k, step)?;
    let params = policy.parameters().map_err(PipelineError::Learner)?;
    let spec = policy.spec();
    heads
        .keys()
        .map(|&t| Ok((t, fame_trainers::load_policy(&spec, &with_head(&params, &heads, t)).map_err(PipelineError::Learner)?)))
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn p(name: &str, v: f32) -> NamedParam {
        NamedParam { name: name.into(), shape: vec![1], data: vec![v] }
    }

    #[test]
    fn heads_are_stored_beside_the_network_and_swapped_by_task() {
        let net = vec![p("fc.weight", 1.0), p("head.weight", 2.0), p("head.bias", 3.0)];
        let stored = checkpoint_params(net.clone(), Heads::new(), 4);
        let names: Vec<&str> = stored.iter().map(|p| p.name.as_str()).collect();
        assert_eq!(names, ["fc.weight", "head.weight", "head.bias", "heads.4.weight", "heads.4.bias"]);
        // A later task 7 keeps head 4 and adds its own.
        let mut heads = Heads::new();
        heads.insert(4, [p("head.weight", 2.0), p("head.bias", 3.0)]);
        let later = vec![p("fc.weight", 5.0), p("head.weight", 6.0), p("head.bias", 7.0)];
        let stored = checkpoint_params(later.clone(), heads.clone(), 7);
        assert_eq!(stored.len(), 3 + 4);
        // Task 4's network: the shared trunk (fc 5.0) with head 4; an unknown task keeps the current head.
        let four = with_head(&later, &heads, 4);
        assert_eq!(four.iter().map(|p| p.data[0]).collect::<Vec<_>>(), [5.0, 2.0, 3.0]);
        assert_eq!(with_head(&stored, &heads, 9).iter().map(|p| p.data[0]).collect::<Vec<_>>(), [5.0, 6.0, 7.0]);
    }
}
