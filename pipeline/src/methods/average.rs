//! Average, the paper's Meta-World baseline: a fresh SAC learner per task whose TD targets also average
//! the critics of the fast checkpoints of every earlier task ([`fame_trainers::Sac::set_past_critics`]).

use fame_storage::Learner;
use fame_trainers::fame::warmup::Decision;
use fame_trainers::Sac;

use crate::stages::checkpoints::require_params;
use crate::continual::task::{ContinualMethod, TaskRun};
use crate::{PipelineError, Result};

pub(crate) struct Average;

impl ContinualMethod for Average {
    /// At the last task, every earlier task's critic pair, held beside the learner, and the stored agents
    /// they are read from (bounded by two pairs each).
    fn buffers(&self, cfg: &crate::config::RunConfig, plan: crate::continual::task::Plan, spaces: &fame_storage::Spaces) -> Vec<(String, u128)> {
        let Ok(fame_trainers::LearnerSettings::Sac(c)) = cfg.learner.kind() else { return Vec::new() };
        let critic = c.critic_values(spaces.observation.len(), spaces.action_outputs());
        vec![("the earlier tasks' critics (Average; learner.hidden)".into(), 4 * 2 * 2 * (plan.tasks as u128).saturating_sub(1) * critic)]
    }

    fn start_task(&self, task: &mut TaskRun<'_>) -> Result<Option<Decision>> {
        let (run, k) = (task.ctx.run, task.ctx.k);
        let agents = (0..k).map(|j| require_params(run, Learner::Fast, j)).collect::<Result<Vec<_>>>()?;
        let sac = task.learner.as_any_mut().downcast_mut::<Sac>().ok_or_else(|| PipelineError::Config("method = average runs SAC only".into()))?;
        sac.set_past_critics(&agents).map_err(PipelineError::Invalid)?;
        Ok(None)
    }
}
