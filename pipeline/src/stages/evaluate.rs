//! Policy evaluation on a task: E episodes played in lockstep, one batched forward pass per step for all
//! episodes still running, so evaluating is not the slow part. Episodes are cut at a cap (the paper's 300
//! steps on MinAtar). Each episode's environment is reset with its own seed, so an evaluation is fixed
//! by its seed whatever the policy. [`evaluate_checkpoints`] plays a task's checkpoints on every task of the
//! sequence and writes their `evals` part (the loop after each task, `fame integrate` for new meta learners).

use std::collections::BTreeMap;

use fame_envs::{Env, Space};

use fame_storage::{EvalMode, EvalRow, Learner, Manifest, RunDir, Spaces, Table, TableWriter, TaskEntry, WriterOptions};
use fame_trainers::rng::Rng;
use fame_trainers::Policy;

pub use crate::stages::policy::{ActionBatch, BatchPolicy, Greedy};
use crate::config::EvalConfig;
use crate::stages::policy::ObsBuf;
use crate::{PipelineError, Result};

/// The seed of the evaluation episodes on task j (the same for every checkpoint, so they compare on the
/// same starts; episode i adds i).
pub fn eval_seed(run_seed: u64, j: u16) -> u64 {
    reset_seed(Rng::new(run_seed ^ 0xE7A1_5EED_0000_0000 ^ j as u64).next_u64())
}

/// An environment reset seed from a mixed 64-bit value: its top 31 bits, since some environments take
/// only 32-bit seeds (Meta-World seeds numpy's legacy generator, ALE an int), with room to add episode
/// numbers.
pub fn reset_seed(mixed: u64) -> u64 {
    mixed >> 33
}

/// How an evaluation with these settings chose its actions.
pub fn eval_mode(e: &EvalConfig) -> EvalMode {
    if e.epsilon > 0.0 || e.sample {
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

/// Plays `episodes` episodes of `env_id` (each reset with `seed + i`) with `policy`, cutting them at
/// `e.episode_cap` steps: its greedy actions, or (`e.sample`) actions sampled from its categorical
/// logits; then, with probability `e.epsilon`, a uniformly random action instead (for a box action
/// space, uniform within its bounds). The random draws come from `seed`.
pub fn evaluate(env_id: &str, policy: &mut dyn BatchPolicy, episodes: u32, e: &EvalConfig, seed: u64) -> Result<Vec<EpisodeResult>> {
    let (cap, epsilon) = (e.episode_cap, e.epsilon);
    let n = episodes as usize;
    let mut envs: Vec<Box<dyn Env>> = (0..n).map(|_| fame_envs::make(env_id)).collect::<std::result::Result<_, _>>()?;
    let space = envs[0].action_space().clone();
    for (i, env) in envs.iter_mut().enumerate() {
        env.reset(Some(seed.wrapping_add(i as u64)))?;
    }
    let mut rng = fame_trainers::rng::Rng::new(seed ^ 0xE7A1_0000_0000_0001);
    let mut results: Vec<Option<EpisodeResult>> = vec![None; n];
    let mut returns = vec![0.0f64; n];
    let mut success: Vec<Option<bool>> = vec![None; n];
    let mut running: Vec<usize> = (0..n).collect();
    let mut batch = ObsBuf::like(envs[0].observation());
    let mut acts = ActionBatch::Discrete(Vec::new());
    let mut random = Vec::new();
    let mut length = 0u32;
    while !running.is_empty() {
        batch.clear();
        for &i in &running {
            batch.extend(envs[i].observation());
        }
        if e.sample {
            let logits = policy.logits(batch.as_ref(), running.len())?.ok_or_else(|| {
                PipelineError::Config("eval.sample: sampled evaluation needs a categorical policy (PPO); this one has no logits".into())
            })?;
            acts = ActionBatch::Discrete(sample_rows(&logits, running.len(), &mut rng));
        } else {
            policy.actions(batch.as_ref(), running.len(), &mut acts)?;
        }
        length += 1;
        let mut still = Vec::with_capacity(running.len());
        for (k, &i) in running.iter().enumerate() {
            let action = if epsilon > 0.0 && rng.uniform() < epsilon { random_action(&space, &mut rng, &mut random) } else { acts.get(k) };
            let step = envs[i].step(action)?;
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

/// One action per row of `n` rows of logits, drawn from their softmax with one uniform draw each.
pub(crate) fn sample_rows(logits: &[f32], n: usize, rng: &mut fame_trainers::rng::Rng) -> Vec<usize> {
    let a = logits.len() / n.max(1);
    logits
        .chunks_exact(a)
        .map(|row| {
            let max = row.iter().fold(f32::NEG_INFINITY, |m, &x| m.max(x)) as f64;
            let weights: Vec<f64> = row.iter().map(|&x| (x as f64 - max).exp()).collect();
            let mut u = rng.uniform() * weights.iter().sum::<f64>();
            for (i, w) in weights.iter().enumerate() {
                if u < *w {
                    return i;
                }
                u -= w;
            }
            a - 1 // rounding: the last action takes the rest
        })
        .collect()
}

/// A uniformly random action of `space` (its values written into `buf` for a box).
pub(crate) fn random_action<'a>(space: &Space, rng: &mut fame_trainers::rng::Rng, buf: &'a mut Vec<f32>) -> fame_envs::ActionRef<'a> {
    match space {
        Space::Discrete { n } => fame_envs::ActionRef::Discrete(rng.below(*n) as i64),
        Space::Box { shape, low, high, .. } => {
            let dim: usize = shape.iter().product();
            buf.clear();
            for i in 0..dim {
                let (lo, hi) = (bound(low, i, -1.0), bound(high, i, 1.0));
                buf.push((lo + rng.uniform() * (hi - lo)) as f32);
            }
            fame_envs::ActionRef::Continuous(buf)
        }
    }
}

fn bound(b: &fame_envs::Bound, i: usize, default: f64) -> f64 {
    let v = match b {
        fame_envs::Bound::Scalar(v) => *v as f64,
        fame_envs::Bound::PerElement(v) => v.get(i).map_or(default, |&x| x as f64),
    };
    if v.is_finite() {
        v
    } else {
        default
    }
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
    /// An intermediate checkpoint's step within its task; None for the checkpoint at the task's end.
    pub checkpoint_step: Option<u64>,
}

impl EvalRecord {
    /// The rows of one evaluation: checkpoint `role` of task `checkpoint_task` (at its end, or at
    /// `checkpoint_step`), on `task`, one per episode.
    pub(crate) fn episodes<'a>(
        role: Learner,
        checkpoint_task: u16,
        checkpoint_step: Option<u64>,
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
            checkpoint_step,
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
            checkpoint_step: r.checkpoint_step,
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
            checkpoint_step: self.checkpoint_step,
        }
    }

    /// The order `fame eval` writes rows in: role (as `Learner::ALL`), checkpoint task, checkpoint step
    /// (the task's end last), eval task, episode.
    pub fn key(&self) -> (usize, u16, u64, u16, u32) {
        let role = Learner::ALL.iter().position(|l| *l == self.checkpoint_role).unwrap_or(usize::MAX);
        (role, self.checkpoint_task_position, self.checkpoint_step.unwrap_or(u64::MAX), self.eval_task_position, self.episode)
    }
}

/// A checkpoint to evaluate: its role, its step (an intermediate checkpoint) and its policy, and
/// (MultiHead, PackNet, ProgressiveNet) the policy of each task index it holds one for, which plays that
/// task instead.
pub(crate) struct Evaluated {
    pub role: Learner,
    pub step: Option<u64>,
    pub policy: Box<dyn Policy>,
    pub by_task: BTreeMap<u16, Box<dyn Policy>>,
}

impl Evaluated {
    pub(crate) fn new(role: Learner, policy: Box<dyn Policy>) -> Self {
        Evaluated { role, step: None, policy, by_task: Default::default() }
    }

    fn for_task(&self, task_index: u16) -> &dyn Policy {
        self.by_task.get(&task_index).unwrap_or(&self.policy).as_ref()
    }
}

/// Threads of the in-loop evaluation.
const EVAL_WORKERS: usize = 2;

/// Evaluates the given checkpoints of task k on every task of the sequence, writing the `evals` rows (one
/// part for task k). Returns (role, eval task, mean return) of the checkpoints at the task's end.
pub(crate) fn evaluate_checkpoints(
    run: &RunDir,
    manifest: &Manifest,
    spaces: &Spaces,
    k: u16,
    learners: &[Evaluated],
    e: &crate::config::EvalConfig,
    run_seed: u64,
) -> Result<Vec<(Learner, u16, f64)>> {
    // Every (checkpoint, task) pair is independent: two workers (this project's machines have 2 cores,
    // candle runs single-threaded), results written in a fixed order.
    let jobs: Vec<(&Evaluated, &dyn Policy, &TaskEntry)> =
        learners.iter().flat_map(|l| manifest.sequence.iter().map(move |t| (l, l.for_task(t.task_index), t))).collect();
    let next = std::sync::atomic::AtomicUsize::new(0);
    let results: Vec<std::sync::Mutex<Option<Result<Vec<crate::stages::evaluate::EpisodeResult>>>>> =
        jobs.iter().map(|_| std::sync::Mutex::new(None)).collect();
    std::thread::scope(|scope| {
        for _ in 0..EVAL_WORKERS.min(jobs.len()) {
            scope.spawn(|| loop {
                let i = next.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
                let Some((_, policy, task)) = jobs.get(i) else { break };
                let r = evaluate(&task.name, &mut Greedy(*policy), e.episodes, e, eval_seed(run_seed, task.position));
                *results[i].lock().unwrap() = Some(r);
            });
        }
    });
    let mut writer = TableWriter::create(run.table_dir(Table::Evals), Table::Evals, spaces, WriterOptions::default())?;
    let mut out = Vec::new();
    let mode = eval_mode(e);
    for ((l, _, task), slot) in jobs.iter().zip(results) {
        let results = slot.into_inner().unwrap().expect("every job ran")?;
        let seed = eval_seed(run_seed, task.position);
        for r in EvalRecord::episodes(l.role, k, l.step, task, mode, seed, &results) {
            writer.push(&r.row())?;
        }
        if l.step.is_none() {
            let mean = results.iter().map(|r| r.episode_return).sum::<f64>() / results.len() as f64;
            out.push((l.role, task.position, mean));
        }
    }
    writer.finish()?;
    Ok(out)
}
