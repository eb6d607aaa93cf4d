//! CompoNet (Malagón, Ceberio & Lozano, "Self-Composing Policies for Scalable Continual Reinforcement
//! Learning", ICML 2024), the strongest published method on the Atari mode sequences, for PPO and SAC: a
//! new module per task whose output head attends over the earlier, held modules' outputs and whose input
//! head feeds what it read to its internal policy ([`fame_trainers::componet`] has the module; PPO: each
//! module with its own encoder and critic, over the modules' probabilities; SAC: the actor's modules over
//! their means, the critics and temperature fresh per task as every method's). Task position k trains a
//! CompoNet of k + 1 modules, its last one fresh, with a fresh optimiser, as every method here.
//!
//! Checkpoints and per-task policies are ProgressiveNet's (`super::progressivenet`): a fast checkpoint is
//! the whole network (`columns` and `composition = componet` in its card), the policy of task index i at
//! checkpoint k is the network of modules `0..=p`, p the last position <= k that trained i, exactly the
//! network at the end of position p. Parameters and compute grow with every task, as the paper states.

use std::collections::BTreeMap;

use fame_storage::{Manifest, RunDir};
use fame_trainers::componet::Composition;
use fame_trainers::warmup::Decision;
use fame_trainers::{LearnerSettings, Policy, PpoConfig, SacConfig};

use super::progressivenet::{column_policies, grow_from_previous};
use crate::config::RunConfig;
use crate::task::{ContinualMethod, TaskRun};
use crate::{PipelineError, Result};

pub(crate) struct CompoNet;

impl ContinualMethod for CompoNet {
    fn learners(&self) -> Option<(&'static [&'static str], &'static str)> {
        Some((&["ppo", "sac"], "its modules are PPO networks or SAC actors"))
    }

    /// The learner's PPO network or SAC actor as a CompoNet of one module per task so far.
    fn settings(&self, _cfg: &RunConfig, settings: LearnerSettings, position: u16, _tasks: usize) -> Result<LearnerSettings> {
        let modules = position as usize + 1;
        match settings {
            LearnerSettings::Ppo(c) => Ok(LearnerSettings::Ppo(PpoConfig { columns: modules, composition: Composition::CompoNet, ..c })),
            LearnerSettings::Sac(c) => Ok(LearnerSettings::Sac(SacConfig { columns: modules, composition: Composition::CompoNet, ..c })),
            other => Err(PipelineError::Config(format!("method = componet runs PPO or SAC; learner.algo is {}", other.name()))),
        }
    }

    /// The previous task's modules, held, and this learner's fresh last module.
    fn start_task(&self, task: &mut TaskRun<'_>) -> Result<Option<Decision>> {
        grow_from_previous(task)
    }

    fn policies_by_task(&self, dir: &RunDir, manifest: &Manifest, k: u16, step: Option<u64>, policy: &dyn Policy) -> Result<BTreeMap<u16, Box<dyn Policy>>> {
        column_policies(dir, manifest, k, step, policy)
    }

    fn has_models_by_task(&self) -> bool {
        true
    }
}
