//! Policy evaluation on a task: E episodes played in lockstep, one batched forward pass per step for all
//! episodes still running, so evaluating is not the slow part. Episodes are cut at a cap (the paper's 300
//! steps on MinAtar). Each episode's environment is reset with its own seed, so an evaluation is fixed
//! by its seed whatever the policy.

use fame_envs::{ActionRef, Env, ObsRef};
use fame_storage::{EvalMode, EvalRow, Learner, TaskEntry};

use crate::{PipelineError, Result};

/// A policy over batches of byte observations: writes one discrete action per observation.
pub trait BatchPolicy {
    fn actions(&mut self, obs: &[u8], n: usize, out: &mut [usize]) -> Result<()>;
}

/// The greedy policy of a Q-network in candle.
pub struct GreedyQ<'a>(pub &'a fame_trainers::QNet);

impl BatchPolicy for GreedyQ<'_> {
    fn actions(&mut self, obs: &[u8], n: usize, out: &mut [usize]) -> Result<()> {
        let greedy = fame_trainers::meta::greedy_actions(self.0, obs, n).map_err(|e| PipelineError::Learner(e.to_string()))?;
        for (o, a) in out.iter_mut().zip(greedy) {
            *o = a as usize;
        }
        Ok(())
    }
}

/// How an evaluation with exploration rate `epsilon` chose its actions.
pub fn eval_mode(epsilon: f64) -> EvalMode {
    if epsilon > 0.0 {
        EvalMode::Stochastic
    } else {
        EvalMode::Greedy
    }
}

/// One finished evaluation episode.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct EpisodeResult {
    pub episode_return: f64,
    pub length: u32,
    pub success: Option<bool>,
}

/// Plays `episodes` episodes of `env_id` (each reset with `seed + i`) with `policy`, taking a uniformly
/// random action with probability `epsilon`, cutting episodes at `cap` steps.
pub fn evaluate(
    env_id: &str,
    policy: &mut dyn BatchPolicy,
    episodes: u32,
    cap: u32,
    epsilon: f64,
    seed: u64,
) -> Result<Vec<EpisodeResult>> {
    let n = episodes as usize;
    let mut envs: Vec<Box<dyn Env>> = (0..n).map(|_| fame_envs::make(env_id)).collect::<std::result::Result<_, _>>()?;
    let actions_n = match envs[0].action_space() {
        fame_envs::Space::Discrete { n } => *n as usize,
        other => return Err(PipelineError::Invalid(format!("evaluation needs discrete actions; `{env_id}` has {other:?}"))),
    };
    for (i, env) in envs.iter_mut().enumerate() {
        env.reset(Some(seed.wrapping_add(i as u64)))?;
    }
    let obs_len = match envs[0].observation() {
        ObsRef::U8(o) => o.len(),
        ObsRef::F32(_) => return Err(PipelineError::Invalid(format!("evaluation needs byte observations; `{env_id}` gives floats"))),
    };
    let mut rng = fame_trainers::rng::Rng::new(seed ^ 0xE7A1_0000_0000_0001);
    let mut results: Vec<Option<EpisodeResult>> = vec![None; n];
    let mut returns = vec![0.0f64; n];
    let mut success: Vec<Option<bool>> = vec![None; n];
    let mut running: Vec<usize> = (0..n).collect();
    let mut batch = Vec::with_capacity(n * obs_len);
    let mut acts = vec![0usize; n];
    let mut length = 0u32;
    while !running.is_empty() {
        batch.clear();
        for &i in &running {
            match envs[i].observation() {
                ObsRef::U8(o) => batch.extend_from_slice(o),
                ObsRef::F32(_) => unreachable!("checked above"),
            }
        }
        policy.actions(&batch, running.len(), &mut acts[..running.len()])?;
        length += 1;
        let mut still = Vec::with_capacity(running.len());
        for (k, &i) in running.iter().enumerate() {
            let a = if epsilon > 0.0 && rng.uniform() < epsilon { rng.below(actions_n as u64) as usize } else { acts[k] };
            let step = envs[i].step(ActionRef::Discrete(a as i64))?;
            returns[i] += step.reward;
            if let Some(s) = step.success {
                success[i] = Some(success[i].unwrap_or(false) || s);
            }
            if step.terminated || step.truncated || length >= cap {
                results[i] = Some(EpisodeResult { episode_return: returns[i], length, success: success[i] });
            } else {
                still.push(i);
            }
        }
        running = still;
    }
    Ok(results.into_iter().map(|r| r.expect("every episode finished")).collect())
}

/// One row of the `evals` table, owned.
#[derive(Clone, Debug, PartialEq)]
pub struct EvalRecord {
    pub checkpoint_role: Learner,
    pub checkpoint_task_position: u16,
    pub eval_task_position: u16,
    pub eval_task_index: u16,
    pub eval_task_name: String,
    pub episode: u32,
    pub mode: EvalMode,
    pub seed: u64,
    pub episode_return: f64,
    pub length: u32,
    pub success: Option<bool>,
}

impl EvalRecord {
    /// The rows of one evaluation: checkpoint `role` after task `checkpoint_task`, on `task`, one per episode.
    pub(crate) fn episodes<'a>(
        role: Learner,
        checkpoint_task: u16,
        task: &'a TaskEntry,
        mode: EvalMode,
        seed: u64,
        results: &'a [EpisodeResult],
    ) -> impl Iterator<Item = EvalRecord> + 'a {
        results.iter().enumerate().map(move |(i, r)| EvalRecord {
            checkpoint_role: role,
            checkpoint_task_position: checkpoint_task,
            eval_task_position: task.position,
            eval_task_index: task.task_index,
            eval_task_name: task.name.clone(),
            episode: i as u32,
            mode,
            seed,
            episode_return: r.episode_return,
            length: r.length,
            success: r.success,
        })
    }

    pub(crate) fn from_row(r: &EvalRow<'_>) -> Self {
        EvalRecord {
            checkpoint_role: r.checkpoint_role,
            checkpoint_task_position: r.checkpoint_task_position,
            eval_task_position: r.eval_task_position,
            eval_task_index: r.eval_task_index,
            eval_task_name: r.eval_task_name.to_string(),
            episode: r.episode,
            mode: r.mode,
            seed: r.seed,
            episode_return: r.episode_return,
            length: r.length,
            success: r.success,
        }
    }

    pub(crate) fn row(&self) -> EvalRow<'_> {
        EvalRow {
            checkpoint_role: self.checkpoint_role,
            checkpoint_task_position: self.checkpoint_task_position,
            eval_task_position: self.eval_task_position,
            eval_task_index: self.eval_task_index,
            eval_task_name: &self.eval_task_name,
            episode: self.episode,
            mode: self.mode,
            seed: self.seed,
            episode_return: self.episode_return,
            length: self.length,
            success: self.success,
        }
    }

    /// The order `fame eval` writes rows in: role (as `Learner::ALL`), checkpoint task, eval task, episode.
    pub fn key(&self) -> (usize, u16, u16, u32) {
        let role = Learner::ALL.iter().position(|l| *l == self.checkpoint_role).unwrap_or(usize::MAX);
        (role, self.checkpoint_task_position, self.eval_task_position, self.episode)
    }
}
