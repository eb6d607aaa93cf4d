//! Finetune: the previous task's fast learner keeps training (its weights; a fresh optimiser and replay
//! buffer per task, as every method's).

use fame_trainers::warmup::Decision;

use crate::task::{ContinualMethod, TaskRun};
use crate::Result;

pub(crate) struct Finetune;

impl ContinualMethod for Finetune {
    fn start_task(&self, task: &mut TaskRun<'_>) -> Result<Option<Decision>> {
        task.continue_previous()?;
        Ok(None)
    }
}
