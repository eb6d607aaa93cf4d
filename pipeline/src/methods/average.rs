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
    fn start_task(&self, task: &mut TaskRun<'_>) -> Result<Option<Decision>> {
        let (run, k) = (task.ctx.run, task.ctx.k);
        let agents = (0..k).map(|j| require_params(run, Learner::Fast, j)).collect::<Result<Vec<_>>>()?;
        let sac = task.learner.as_any_mut().downcast_mut::<Sac>().ok_or_else(|| PipelineError::Config("method = average runs SAC only".into()))?;
        sac.set_past_critics(&agents).map_err(PipelineError::Invalid)?;
        Ok(None)
    }
}
