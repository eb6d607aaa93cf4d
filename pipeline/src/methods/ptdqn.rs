//! PT-DQN (Anand & Precup, NeurIPS 2023), the paper's MinAtar baseline: `Q = P + T`, a permanent and a
//! transient network of half the learner's size ([`fame_trainers::baselines::ptdqn`] has the algorithm). The
//! permanent network goes on from task to task; the transient one starts fresh at every task
//! (`ptdqn.reset_transient`, FAME's `PT_DQN_half.py` with its default `--reset 1`) or goes on too (Anand &
//! Precup's code). The replay and the transient network's optimiser are fresh at every task, as every
//! method's here.
//!
//! A task's fast checkpoint holds both networks (`minatar-pt-qnet`), and its meta checkpoint the permanent
//! network alone (a plain `minatar-qnet`): the paper's comparison reports the permanent function, the part
//! that is meant to keep what was learnt, and the evaluation scores both.

use fame_storage::Learner as Role;
use fame_trainers::fame::warmup::Decision;
use fame_trainers::{LearnerSettings, NetSpec, Policy, PtQNet};

use crate::stages::checkpoints::save_at;
use crate::config::RunConfig;
use crate::continual::task::{ContinualMethod, Plan, TaskContext, TaskRun};
use crate::{PipelineError, Result};

pub(crate) struct PtDqn;

impl ContinualMethod for PtDqn {
    fn resolve(&self, cfg: &mut RunConfig, _plan: Plan) {
        let own = cfg.ptdqn.take().unwrap_or_default();
        cfg.clear_method_sections();
        cfg.ptdqn = Some(own);
    }

    fn check(&self, cfg: &RunConfig, _plan: Plan) -> std::result::Result<(), String> {
        let s = cfg.ptdqn.clone().unwrap_or_default();
        if !(s.permanent_lr.is_finite() && s.permanent_lr > 0.0 && s.permanent_lr <= 1.0) {
            return Err(format!("ptdqn.permanent_lr = {}: a positive number at most 1", s.permanent_lr));
        }
        if !(s.decay.is_finite() && s.decay > 0.0 && s.decay <= 1.0) {
            return Err(format!("ptdqn.decay = {}: in (0, 1]", s.decay));
        }
        if s.consolidate_every == 0 {
            return Err("ptdqn.consolidate_every must be > 0".into());
        }
        Ok(())
    }

    fn settings(&self, cfg: &RunConfig, _plan: Plan, _position: u16, settings: LearnerSettings) -> Result<LearnerSettings> {
        match settings {
            LearnerSettings::Dqn(dqn) => Ok(LearnerSettings::PtDqn(cfg.ptdqn.clone().unwrap_or_default().learner(dqn, cfg.learner.lr.is_some()))),
            other => Err(PipelineError::Config(format!("method = ptdqn runs DQN only; learner.algo is {}", other.name()))),
        }
    }

    fn start_task(&self, task: &mut TaskRun<'_>) -> Result<Option<Decision>> {
        let reset_transient = task.ctx.cfg.ptdqn.clone().unwrap_or_default().reset_transient;
        task.continue_previous_but(|name| reset_transient && name.starts_with("transient."))?;
        Ok(None)
    }

    /// Both networks as the fast checkpoint, the permanent one alone as the meta checkpoint.
    fn save(&self, ctx: &TaskContext<'_>, learner: &dyn fame_trainers::Learner, step: Option<u64>) -> Result<()> {
        let (spec, params) = learner.checkpoint().map_err(PipelineError::Learner)?;
        save_at(ctx.run, ctx.manifest, Role::Fast, ctx.k, step, &spec, &params)?;
        let NetSpec::PtQNet(cfg) = spec else { return Err(PipelineError::Learner(format!("PT-DQN's learner gave a {spec:?} checkpoint"))) };
        let nets = PtQNet::from_parameters(cfg, &params).map_err(PipelineError::Learner)?;
        save_at(ctx.run, ctx.manifest, Role::Meta, ctx.k, step, &nets.permanent.spec(), &nets.permanent.parameters().map_err(PipelineError::Learner)?)
    }

    fn has_meta(&self) -> bool {
        true
    }
}
