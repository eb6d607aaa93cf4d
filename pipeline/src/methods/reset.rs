//! Reset: a fresh learner and optimiser at every task (the lower bound of transfer, and the reference of
//! forward transfer).

use fame_trainers::fame::warmup::Decision;

use crate::continual::task::{ContinualMethod, TaskRun};
use crate::Result;

pub(crate) struct Reset;

impl ContinualMethod for Reset {
    fn start_task(&self, _task: &mut TaskRun<'_>) -> Result<Option<Decision>> {
        Ok(None)
    }
}
