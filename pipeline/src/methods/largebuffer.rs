//! LargeBuffer, the paper's MinAtar baseline "DQN with a large buffer": by default (definitions 2) the
//! authors' `DQN_large_buffer.py`: a fresh network and Adam at every task, as the appendix resets every
//! learner but Finetune's, and a replay that holds one whole task (`steps_per_task` transitions, emptied at
//! the switch, as every method's here), trained at `largebuffer.lr` (their run script's 1e-4). The other
//! readings (`[largebuffer]`, docs/FIDELITY.md): `start = "previous"` continues the previous weights, and
//! `replay = "all-tasks"` keeps every earlier task's transitions, `learner.replay_capacity` per task,
//! refilled at the start of each task from the run's own `steps` table (so a run needs no state beyond its
//! directory): Anand & Precup's LargeBuffer, and fame's before definitions 2 with both.

use fame_storage::{BatchRows, EpisodeRow, StepRow, Table, Value};
use fame_trainers::fame::warmup::Decision;
use fame_trainers::{LearnerSettings, Transitions};

use crate::config::{LargeBufferSection, LargeReplay, RunConfig, Start};
use crate::continual::task::{ContinualMethod, Plan, TaskRun};
use crate::io::for_each_batch;
use crate::{PipelineError, Result};

pub(crate) struct LargeBuffer;

fn section(cfg: &RunConfig) -> LargeBufferSection {
    cfg.largebuffer.clone().unwrap_or_default()
}

impl ContinualMethod for LargeBuffer {
    fn resolve(&self, cfg: &mut RunConfig, _plan: Plan) {
        let own = section(cfg);
        let lr = own.lr_for(cfg.learner.lr);
        cfg.clear_method_sections();
        cfg.largebuffer = Some(LargeBufferSection { lr: Some(lr), ..own });
    }

    fn check(&self, cfg: &RunConfig, _plan: Plan) -> std::result::Result<(), String> {
        match section(cfg).lr {
            Some(lr) if !(lr.is_finite() && lr > 0.0) => Err(format!("largebuffer.lr = {lr}: a positive number")),
            _ => Ok(()),
        }
    }

    fn settings(&self, cfg: &RunConfig, plan: Plan, _position: u16, settings: LearnerSettings) -> Result<LearnerSettings> {
        let own = section(cfg);
        let LearnerSettings::Dqn(mut dqn) = settings else {
            return Err(PipelineError::Config(format!("method = largebuffer runs DQN only; learner.algo is {}", settings.name())));
        };
        dqn.lr = own.lr_for(cfg.learner.lr);
        match own.replay {
            LargeReplay::OneTask => {
                dqn.replay_capacity = usize::try_from(cfg.steps_per_task).map_err(|_| PipelineError::Config("steps_per_task is too large for a replay".into()))?
            }
            LargeReplay::AllTasks => dqn.replay_capacity *= plan.tasks,
        }
        Ok(LearnerSettings::Dqn(dqn))
    }

    fn start_task(&self, task: &mut TaskRun<'_>) -> Result<Option<Decision>> {
        let own = section(task.ctx.cfg);
        if own.replay == LargeReplay::AllTasks {
            refill_replay(task)?;
        }
        if own.start == Start::Previous {
            task.continue_previous()?;
        }
        Ok(None)
    }
}

/// Puts every stored transition of tasks `0..k` into the learner's replay buffer, in the order they were
/// taken: the steps table holds them all (the next observation is the next row's, or the episode's final
/// observation at its end).
fn refill_replay(task: &mut TaskRun<'_>) -> Result<()> {
    let (run, k) = (task.ctx.run, task.ctx.k);
    let scale = task.ctx.cfg.learner.reward_scale();
    let learner = &mut task.learner;
    let mut finals: std::collections::HashMap<u64, Vec<u8>> = Default::default();
    for j in 0..k {
        for_each_batch(run, Table::Episodes, Some(j), |rows: &BatchRows<'_>| {
            for r in rows.iter::<EpisodeRow>() {
                let r = r?;
                if let Value::Bytes(o) = r.final_observation {
                    finals.insert(r.episode_index, o.to_vec());
                }
            }
            Ok(())
        })?;
    }
    let mut remember = |o: &[u8], a: usize, r: f32, next: &[u8], terminated: bool| -> std::result::Result<(), String> {
        let actions = fame_envs::ActionBatch::Discrete(vec![a]);
        let step = Transitions {
            obs: fame_envs::ObsRef::U8(o),
            actions: &actions,
            rewards: &[r * scale],
            next_obs: fame_envs::ObsRef::U8(next),
            terminated: &[terminated],
        };
        learner.remember(&step)
    };
    // (obs, action, reward, terminated, ends the episode, episode index) of the row waiting for its next.
    let mut pending: Option<(Vec<u8>, usize, f32, bool, bool, u64)> = None;
    for j in 0..k {
        for_each_batch(run, Table::Steps, Some(j), |rows: &BatchRows<'_>| {
            for r in rows.iter::<StepRow>() {
                let r = r?;
                let (Value::Bytes(obs), fame_storage::Action::Discrete(a)) = (r.observation, r.action) else {
                    return Err("a LargeBuffer run needs byte observations and discrete actions".into());
                };
                if let Some((o, pa, pr, term, ends, ep)) = pending.take() {
                    let next = if ends { finals.get(&ep).ok_or(format!("episode {ep} has no final observation"))?.as_slice() } else { obs };
                    remember(&o, pa, pr, next, term)?;
                }
                pending = Some((obs.to_vec(), a as usize, r.reward, r.terminated, r.terminated || r.truncated, r.episode_index));
            }
            Ok(())
        })?;
        if let Some((o, pa, pr, term, _, ep)) = pending.take() {
            let next = finals.get(&ep).ok_or_else(|| PipelineError::Invalid(format!("task {j}: episode {ep} has no final observation")))?;
            remember(&o, pa, pr, next, term).map_err(PipelineError::Learner)?;
        }
    }
    Ok(())
}
