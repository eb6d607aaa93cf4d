//! `fame run`: the continual loop over a task sequence (the paper's Algorithm 1), for learners stepped one
//! environment at a time (DQN, SAC); PPO tasks step their environments side by side in
//! [`crate::continual_ppo`], inside the same loop.
//!
//! For every task k: (1) for FAME, the adaptive meta warm-up plays the preceding fast learner, the meta
//! learner and a fresh learner greedily for `warmup.steps` steps each (episodes cut at `episode_cap`), the
//! steps counting against the task's budget and going into the new replay buffer, and decides by the
//! configured rule; (2) the fast learner trains for the rest of the budget (with the BC term for the first
//! `bc_steps` steps when meta won); (3) its checkpoint is stored; (4) for FAME, the meta buffer is curated
//! and the meta learner integrated by the same batch jobs `fame curate` and `fame integrate` run; (5) the
//! task's checkpoints are evaluated on every task of the sequence. Every step, episode, decision and
//! evaluation is written to the run directory.
//!
//! Resumable: a task's state at its start is fully stored (the previous checkpoints and meta buffer; a
//! fresh Adam and replay buffer per task; random streams seeded by the run's seed and the task position),
//! so `--resume` removes what an interrupted task left and replays it from its start, and the finished run
//! equals one that was never stopped.

use std::path::{Path, PathBuf};
use std::time::Instant;

use fame_envs::{ActionRef, Env, ObsRef};
use fame_storage::manifest::Status;
use fame_storage::{
    BatchRows, EpisodeRow, EvalRow, Learner, Manifest, Phase, RunDir, Spaces, StepRow, Table, TableWriter, Value,
    WriterOptions,
};
use fame_trainers::rng::Rng;
use fame_trainers::warmup::{decide, Choice, Decision};
use serde::Serialize;

use crate::checkpoints::{config_hash, load_policy, require_policy, Policy};
use crate::config::{LearnerKind, Method, RunConfig};
use crate::curate::{curate_task, CapacityPolicy, CurateOptions};
use crate::evaluate::{eval_mode, evaluate, BatchPolicy, EvalRecord};
use crate::fast::Fast;
use crate::integrate::{integrate_task, write_json};
use crate::policy::{Greedy, ObsBuf};
use crate::progress::Progress;
use crate::{for_each_batch, storage_space, PipelineError, Result};

/// How `fame run` runs.
#[derive(Clone, Debug)]
pub struct RunOptions {
    pub out: PathBuf,
    /// Continue a stopped run in `out` (its config must be the same).
    pub resume: bool,
    /// Draw progress lines on a terminal.
    pub progress: bool,
    /// How a stopped run in `out` is continued, for the message when `out` already holds one (`fame train`
    /// has no `--resume`).
    pub resume_hint: &'static str,
}

impl RunOptions {
    /// `fame run --out OUT [--resume]`.
    pub fn new(out: impl Into<PathBuf>, resume: bool, progress: bool) -> Self {
        RunOptions { out: out.into(), resume, progress, resume_hint: "pass --resume to continue it, or choose a new directory" }
    }
}

/// The one-screen summary of a run.
#[derive(Clone, Debug, Serialize)]
pub struct RunSummary {
    pub run: PathBuf,
    pub method: String,
    pub tasks: Vec<TaskSummary>,
    /// `final_fast[j]`: mean evaluation return on task j of the last fast learner; `final_meta` the same
    /// for the last meta learner (FAME).
    pub final_fast: Vec<Option<f64>>,
    pub final_meta: Vec<Option<f64>>,
    pub seconds: f64,
}

#[derive(Clone, Debug, Serialize)]
pub struct TaskSummary {
    pub position: u16,
    pub name: String,
    pub warmup: Option<Choice>,
    /// Mean evaluation return on its own task of the fast learner at the end of the task.
    pub fast_on_own_task: Option<f64>,
    pub meta_on_own_task: Option<f64>,
}

/// The seed of everything random in task k (exploration, replay, fresh weights, environment).
pub(crate) fn task_seed(run_seed: u64, k: u16) -> u64 {
    Rng::new(run_seed.wrapping_mul(0x9E37_79B9).wrapping_add(k as u64 + 1)).next_u64()
}

/// The seed of the evaluation episodes on task j (the same for every checkpoint, so they compare on the
/// same starts; episode i adds i).
pub(crate) fn eval_seed(run_seed: u64, j: u16) -> u64 {
    reset_seed(Rng::new(run_seed ^ 0xE7A1_5EED_0000_0000 ^ j as u64).next_u64())
}

/// An environment reset seed from a mixed 64-bit value: its top 31 bits, since some environments take
/// only 32-bit seeds (Meta-World seeds numpy's legacy generator, ALE an int), with room to add episode
/// numbers.
pub(crate) fn reset_seed(mixed: u64) -> u64 {
    mixed >> 33
}

/// Runs (or resumes) a continual run.
pub fn run(cfg: &RunConfig, opts: &RunOptions) -> Result<RunSummary> {
    fame_trainers::init_threads();
    let timer = Instant::now();
    // Checked again here: a command line may have changed the config after it was loaded (`--method`).
    cfg.validate().map_err(PipelineError::Config)?;
    let ids = cfg.task_ids().map_err(PipelineError::Config)?;
    // PPO runs store the resolved environment count, so their manifests say how the steps interleave.
    let mut resolved_cfg = cfg.clone();
    let ppo = match cfg.learner.kind()? {
        LearnerKind::Ppo(p) => Some(p),
        _ => None,
    };
    if let Some(p) = &ppo {
        resolved_cfg.learner.n_envs = Some(p.n_envs);
    }
    let resolved = serde_json::to_value(&resolved_cfg).expect("a config serialises");
    let run = RunDir::new(&opts.out);

    // One observation and action space for all tasks (the paper's networks need it).
    let first = fame_envs::make(&ids[0])?;
    for id in &ids[1..] {
        let env = fame_envs::make(id)?;
        if env.observation_space() != first.observation_space() || env.action_space() != first.action_space() {
            return Err(PipelineError::Config(format!(
                "task `{id}` has observation {} and actions {}, task `{}` has {} and {}: all tasks of a run share \
                 one space (for MinAtar use `obs=shared7`, as the named sequences do)",
                env.observation_space(),
                env.action_space(),
                ids[0],
                first.observation_space(),
                first.action_space()
            )));
        }
    }
    if let Some(p) = &ppo {
        // A network that cannot take the task fails before anything is written.
        fame_trainers::Ppo::for_env(p.clone(), first.as_ref(), 0).map_err(PipelineError::Config)?;
    }
    let spaces = Spaces { observation: storage_space(first.observation_space())?, action: storage_space(first.action_space())? };
    // One writer per run, for the whole run (released when the process ends, however it ends); a new run
    // only into a new or empty directory.
    let _lock = if opts.resume {
        if !run.manifest_path().exists() {
            return Err(fame_storage::StorageError::ManifestMissing { path: run.manifest_path() }.into());
        }
        fame_storage::guard::lock_run(&run)?
    } else {
        // An empty directory: nothing in it to be a link.
        fame_storage::guard::new_run(&run, opts.resume_hint)?
    };
    let mut manifest = if opts.resume {
        let m = Manifest::load(&run)?;
        if config_hash(&m.config) != config_hash(&resolved) {
            return Err(PipelineError::Config(format!(
                "{}: the run was started with another config; resume it with the config in its manifest, or start a new run",
                run.manifest_path().display()
            )));
        }
        m
    } else {
        let mut distinct: Vec<&String> = Vec::new();
        let tasks = ids
            .iter()
            .map(|id| {
                let index = distinct.iter().position(|d| *d == id).unwrap_or_else(|| {
                    distinct.push(id);
                    distinct.len() - 1
                });
                (index as u16, id.clone(), cfg.steps_per_task)
            })
            .collect();
        let name = opts.out.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_else(|| "run".into());
        let mut m = Manifest::new(&name, cfg.method.as_str(), cfg.seed, spaces.clone(), tasks);
        m.config = resolved;
        m.versions = crate::versions::of_run(&ids)?;
        m.save(&run)?;
        m
    };
    manifest.status = Status::Running;
    let start = manifest.sequence.iter().position(|t| t.status != Status::Complete).unwrap_or(ids.len()) as u16;
    clean_from(&run, start)?;
    manifest.save(&run)?;

    let mut progress = Progress::new(opts.progress);
    progress.begin_run(manifest.sequence[..start as usize].iter().map(|t| t.steps).sum());
    for k in start..ids.len() as u16 {
        manifest.sequence[k as usize].status = Status::Running;
        manifest.save(&run)?;
        let steps = if ppo.is_some() {
            crate::continual_ppo::run_task(cfg, &run, &manifest, &spaces, k, &mut progress)?
        } else {
            run_task(cfg, &run, &manifest, &spaces, k, &mut progress)?
        };
        let t = &mut manifest.sequence[k as usize];
        t.status = Status::Complete;
        t.steps_done = steps;
        manifest.set_artifact(&format!("steps/task={k:02}"), Status::Complete, Some(steps));
        manifest.save(&run)?;
    }
    manifest.status = Status::Complete;
    manifest.save(&run)?;
    summarise(&run, &manifest, timer.elapsed().as_secs_f64())
}

/// Removes everything task positions `from..` left (an interrupted task, before it is replayed).
fn clean_from(run: &RunDir, from: u16) -> Result<()> {
    let remove_dir = |p: PathBuf| -> Result<()> {
        if p.exists() {
            std::fs::remove_dir_all(&p).map_err(|source| PipelineError::Io { path: p, source })?;
        }
        Ok(())
    };
    let remove_file = |p: PathBuf| -> Result<()> {
        if p.exists() {
            std::fs::remove_file(&p).map_err(|source| PipelineError::Io { path: p, source })?;
        }
        Ok(())
    };
    let later = |dir: &Path, key: &str| -> Vec<PathBuf> {
        std::fs::read_dir(dir)
            .into_iter()
            .flatten()
            .flatten()
            .filter(|e| {
                let name = e.file_name().to_string_lossy().into_owned();
                let stem = name.trim_start_matches('.').trim_end_matches(".tmp").trim_end_matches(".json").to_string();
                fame_storage::layout::partition_value(&stem, key).is_some_and(|v| v >= from) || name.ends_with(".tmp")
            })
            .map(|e| e.path())
            .collect()
    };
    for table in [Table::Steps, Table::Episodes, Table::MetaBuffer] {
        for p in later(&run.table_dir(table), table.partition_key().unwrap()) {
            remove_dir(p)?;
        }
    }
    for role in [Learner::Fast, Learner::Meta] {
        for p in later(&run.checkpoints_dir().join(role.as_str()), "task") {
            remove_dir(p)?;
        }
    }
    for p in later(&run.root().join(fame_storage::layout::WARMUP_DIR), "task") {
        remove_file(p)?;
    }
    for p in later(&run.root().join(fame_storage::layout::INTEGRATION_DIR), "after_task") {
        remove_file(p)?;
    }
    // Evaluation parts hold the evaluations of one task's checkpoints each.
    for part in fame_storage::parts(run, Table::Evals)? {
        let mut stale = false;
        let mut open = fame_storage::reader::open_part(&part.path, Table::Evals, Some(1))?;
        if let Some(batch) = open.reader.next() {
            let batch = batch.map_err(|e| PipelineError::Invalid(format!("{}: {e}", part.path.display())))?;
            let batch = batch.with_schema(open.schema.clone()).map_err(|e| PipelineError::Invalid(e.to_string()))?;
            let rows = BatchRows::new(Table::Evals, &batch).map_err(PipelineError::Invalid)?;
            let row: EvalRow = rows.get(0).map_err(PipelineError::Invalid)?;
            stale = row.checkpoint_task_position >= from;
        }
        if stale {
            remove_file(part.path)?;
        }
    }
    Ok(())
}

/// An observation as a stored value.
fn value(obs: ObsRef<'_>) -> Value<'_> {
    match obs {
        ObsRef::U8(o) => Value::Bytes(o),
        ObsRef::F32(o) => Value::Floats(o),
    }
}

/// An action as a stored value.
fn stored_action(a: ActionRef<'_>) -> fame_storage::Action<'_> {
    match a {
        ActionRef::Discrete(a) => fame_storage::Action::Discrete(a),
        ActionRef::Continuous(v) => fame_storage::Action::Continuous(v),
    }
}

/// Writes steps and episodes of one task, keeping the indices.
struct Recorder<'a> {
    steps: TableWriter,
    episodes: TableWriter,
    task_name: &'a str,
    task_index: u16,
    position: u16,
    seed: u64,
    index: u64,
    task_step: u64,
    episode_index: u64,
    frame: u32,
    episode_start: u64,
    ret: f64,
    /// Whether the episode has been solved at any step so far (tasks that define success).
    success: Option<bool>,
    reset_seed: Option<u64>,
    /// The observation the last step acted on.
    obs: ObsBuf,
    /// Returns of the training episodes of this task, in order.
    train_returns: Vec<f64>,
}

impl Recorder<'_> {
    /// Steps the environment with `action`, writes the step (and the episode when it ends, by the
    /// environment or by `cap`), and returns the step with the finished episode's return. After an
    /// episode's end the environment still shows its final observation (the true next state of the last
    /// transition, which a truncated transition bootstraps from); call [`Recorder::begin_episode`] next.
    /// The observation acted on stays in `self.obs`.
    fn step(&mut self, env: &mut dyn Env, action: ActionRef<'_>, phase: Phase, learner: Learner, cap: Option<u32>, last: bool) -> Result<(fame_envs::Step, Option<f64>)> {
        self.obs.set(env.observation());
        let step = env.step(action)?;
        self.ret += step.reward;
        if let Some(s) = step.success {
            self.success = Some(self.success.unwrap_or(false) || s);
        }
        let capped = cap.is_some_and(|c| self.frame + 1 >= c);
        let truncated = step.truncated || ((capped || last) && !step.terminated);
        self.steps.push(&StepRow {
            index: self.index,
            episode_index: self.episode_index,
            frame_index: self.frame,
            task_index: self.task_index,
            task_position: self.position,
            task_name: self.task_name,
            task_step: self.task_step,
            phase,
            learner,
            seed: self.seed,
            observation: value(self.obs.as_ref()),
            action: stored_action(action),
            reward: step.reward as f32,
            terminated: step.terminated,
            truncated,
        })?;
        self.index += 1;
        self.task_step += 1;
        self.frame += 1;
        let mut finished = None;
        if step.terminated || truncated {
            self.episodes.push(&EpisodeRow {
                episode_index: self.episode_index,
                task_index: self.task_index,
                task_position: self.position,
                task_name: self.task_name,
                phase,
                learner,
                seed: self.seed,
                reset_seed: self.reset_seed,
                start_index: self.episode_start,
                length: self.frame,
                episode_return: self.ret,
                success: self.success,
                terminated: step.terminated,
                truncated,
                final_observation: value(env.observation()),
            })?;
            finished = Some(self.ret);
            if phase == Phase::Train {
                self.train_returns.push(self.ret);
            }
        }
        Ok((step, finished))
    }

    fn begin_episode(&mut self, env: &mut dyn Env, seed: Option<u64>) -> Result<()> {
        if self.frame > 0 {
            self.episode_index += 1;
        }
        env.reset(seed)?;
        self.frame = 0;
        self.ret = 0.0;
        self.success = None;
        self.episode_start = self.index;
        self.reset_seed = seed;
        Ok(())
    }
}

/// Plays `steps` steps with a greedy (deterministic) policy, a warm-up candidate, storing every
/// transition in the learner's replay buffer. Returns the finished episodes' returns.
#[allow(clippy::too_many_arguments)]
fn play_candidate(
    rec: &mut Recorder<'_>,
    env: &mut dyn Env,
    policy: &mut dyn BatchPolicy,
    fast: &mut Fast,
    steps: u64,
    cap: u32,
    learner: Learner,
    seed: u64,
) -> Result<Vec<f64>> {
    rec.begin_episode(env, Some(seed))?;
    let mut returns = Vec::new();
    let mut act = crate::policy::ActionBatch::Discrete(Vec::new());
    for i in 0..steps {
        policy.actions(env.observation(), 1, &mut act)?;
        // The candidate's last step closes its episode as truncated: not a return unless it also ended
        // the episode (terminated, or reached the cap).
        let last = i + 1 == steps;
        let (step, finished) = rec.step(env, act.get(0), Phase::Warmup, learner, Some(cap), last)?;
        fast.remember(rec.obs.as_ref(), act.get(0), step.reward, env.observation(), step.terminated)?;
        match finished {
            Some(r) if !last || step.terminated || rec.frame >= cap => returns.push(r),
            _ => {}
        }
        if finished.is_some() && !last {
            rec.begin_episode(env, None)?;
        }
    }
    Ok(returns)
}

/// Puts every stored transition of tasks `0..k` into the learner's replay buffer, in the order they were
/// taken: the steps table holds them all (the next observation is the next row's, or the episode's final
/// observation at its end), so a LargeBuffer run needs no state beyond its run directory.
fn refill_replay(run: &RunDir, k: u16, fast: &mut fame_trainers::Dqn) -> Result<()> {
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
                    fast.remember(&o, pa, pr, next, term);
                }
                pending = Some((obs.to_vec(), a as usize, r.reward, r.terminated, r.terminated || r.truncated, r.episode_index));
            }
            Ok(())
        })?;
        if let Some((o, pa, pr, term, _, ep)) = pending.take() {
            let next = finals.get(&ep).ok_or_else(|| PipelineError::Invalid(format!("task {j}: episode {ep} has no final observation")))?;
            fast.remember(&o, pa, pr, next, term);
        }
    }
    Ok(())
}

/// Runs task k from its start; returns the environment steps taken.
fn run_task(cfg: &RunConfig, run: &RunDir, manifest: &Manifest, spaces: &Spaces, k: u16, progress: &mut Progress) -> Result<u64> {
    let entry = &manifest.sequence[k as usize];
    let seed = task_seed(cfg.seed, k);
    let mut env = fame_envs::make(&entry.name)?;
    let large = cfg.method == Method::LargeBuffer;
    let mut fast = Fast::new(cfg, env.as_ref(), seed, if large { manifest.sequence.len() } else { 1 })?;
    if large {
        let dqn = fast.dqn_mut().ok_or_else(|| PipelineError::Config("method = largebuffer runs DQN only".into()))?;
        refill_replay(run, k, dqn)?;
    }
    let previous_fast = if k > 0 { Some(require_policy(run, Learner::Fast, k - 1)?) } else { None };
    let previous_meta = if k > 0 && cfg.method == Method::Fame { load_policy(run, Learner::Meta, k - 1)? } else { None };
    if let Some(p) = &previous_fast {
        fast.check_fits(p, &format!("task {k}: the fast checkpoint of task {}", k - 1))?;
    }
    if let Some(p) = &previous_meta {
        fast.check_fits(p, &format!("task {k}: the meta checkpoint of task {}", k - 1))?;
    }

    let options = WriterOptions::default();
    let episodes_before = fame_storage::reader::stats(run, Table::Episodes)?.rows;
    let mut rec = Recorder {
        steps: TableWriter::create(run.partition_dir(Table::Steps, k), Table::Steps, spaces, options.clone())?,
        episodes: TableWriter::create(run.partition_dir(Table::Episodes, k), Table::Episodes, spaces, options)?,
        task_name: &entry.name,
        task_index: entry.task_index,
        position: k,
        seed: cfg.seed,
        index: manifest.sequence[..k as usize].iter().map(|t| t.steps).sum(),
        task_step: 0,
        episode_index: episodes_before,
        frame: 0,
        episode_start: 0,
        ret: 0.0,
        success: None,
        reset_seed: None,
        obs: ObsBuf::like(env.observation()),
        train_returns: Vec::new(),
    };
    let label = format!("task {}/{} {}", k + 1, manifest.sequence.len(), entry.name);

    // (1) The start of the task: the warm-up decision.
    let mut decision: Option<Decision> = None;
    let choice = match (cfg.method, &previous_fast) {
        (_, None) | (Method::Reset | Method::Average, _) => Choice::Reset,
        (Method::Finetune | Method::LargeBuffer | Method::MultiHead, Some(_)) => Choice::Fast,
        (Method::Fame, Some(prev)) => {
            let w = &cfg.warmup;
            let fresh = fast.policy()?;
            let s = reset_seed(seed ^ 0xA5A5);
            let fast_returns = play_candidate(&mut rec, env.as_mut(), &mut Greedy(prev), &mut fast, w.steps, w.episode_cap, Learner::Fast, s)?;
            let meta_returns = match &previous_meta {
                Some(m) => Some(play_candidate(&mut rec, env.as_mut(), &mut Greedy(m), &mut fast, w.steps, w.episode_cap, Learner::Meta, s + 1)?),
                None => None,
            };
            let reset_returns = play_candidate(&mut rec, env.as_mut(), &mut Greedy(&fresh), &mut fast, w.steps, w.episode_cap, Learner::Fresh, s + 2)?;
            let d = decide_and_record(cfg, run, k, &entry.name, seed, fast_returns, meta_returns, reset_returns)?;
            let c = d.choice;
            decision = Some(d);
            c
        }
    };
    if cfg.method == Method::MultiHead && k > 0 {
        fast.adopt_multihead(run, k, entry.task_index)?;
    } else if cfg.method == Method::Average {
        fast.average_over_earlier_critics(run, k)?;
    } else {
        fast.adopt(choice, run, k, previous_meta, cfg)?;
    }

    // (2) Training for the rest of the budget.
    let train_steps = entry.steps - rec.task_step;
    let run_total: u64 = manifest.sequence.iter().map(|t| t.steps).sum();
    let run_before: u64 = manifest.sequence[..k as usize].iter().map(|t| t.steps).sum();
    rec.begin_episode(env.as_mut(), Some(reset_seed(seed)))?;
    progress.restart();
    for t in 0..train_steps {
        let action = fast.behaviour(env.observation())?;
        let last = t + 1 == train_steps;
        let (step, finished) = rec.step(env.as_mut(), action.as_ref(), Phase::Train, Learner::Fast, None, last)?;
        fast.observe(rec.obs.as_ref(), action.as_ref(), step.reward, env.observation(), step.terminated)?;
        if finished.is_some() && !last {
            rec.begin_episode(env.as_mut(), None)?;
        }
        progress.update(run_before + rec.task_step, run_total, |secs| {
            let recent = &rec.train_returns[rec.train_returns.len().saturating_sub(20)..];
            let mean = if recent.is_empty() { "-".into() } else { format!("{:.2}", recent.iter().sum::<f64>() / recent.len() as f64) };
            format!("{label}: {}/{} steps, {:.0} steps/s, return (last 20) {mean}", t + 1, train_steps, (t + 1) as f64 / secs)
        });
    }
    rec.steps.finish()?;
    rec.episodes.finish()?;

    // (3) The fast learner's checkpoint.
    if cfg.method == Method::MultiHead {
        fast.save_multihead(run, manifest, k, entry.task_index)?;
    } else {
        fast.save(run, manifest, k)?;
    }

    integrate_and_evaluate(cfg, run, manifest, spaces, k, decision.as_ref(), &label, "", progress)?;
    Ok(entry.steps)
}

/// The choice of the warm-up at the start of task k and its reason, from its record (None when the task had
/// no warm-up, or its record does not say).
pub fn warmup_choice(run: &RunDir, k: u16) -> Option<(Choice, String)> {
    #[derive(serde::Deserialize)]
    struct Record {
        decision: Chosen,
    }
    #[derive(serde::Deserialize)]
    struct Chosen {
        choice: Choice,
        #[serde(default)]
        reason: String,
    }
    let text = std::fs::read_to_string(run.warmup_record(k)).ok()?;
    let r: Record = serde_json::from_str(&text).ok()?;
    Some((r.decision.choice, r.decision.reason))
}

/// The adaptive meta warm-up's decision at the start of task k from the candidates' returns, recorded in
/// `warmup/task=NN.json` with the returns behind it.
#[allow(clippy::too_many_arguments)]
pub(crate) fn decide_and_record(
    cfg: &RunConfig,
    run: &RunDir,
    k: u16,
    name: &str,
    seed: u64,
    fast: Vec<f64>,
    meta: Option<Vec<f64>>,
    reset: Vec<f64>,
) -> Result<Decision> {
    let w = &cfg.warmup;
    let d = decide(w.rule(seed)?, &fast, meta.as_deref(), &reset);
    let record = serde_json::json!({
        "task_position": k, "task_name": name, "decision": d,
        "returns": { "fast": fast, "meta": meta, "reset": reset },
        "steps_per_candidate": w.steps, "episode_cap": w.episode_cap, "sampled": w.sample,
    });
    write_json(&run.warmup_record(k), &record)?;
    Ok(d)
}

/// The end of task k once its fast checkpoint is stored: (4) for FAME, the meta buffer is curated and the
/// meta learner integrated by the batch jobs; (5) the task's checkpoints are evaluated on every task; then
/// the task's closing progress line (`detail` goes after its step count).
#[allow(clippy::too_many_arguments)]
pub(crate) fn integrate_and_evaluate(
    cfg: &RunConfig,
    run: &RunDir,
    manifest: &Manifest,
    spaces: &Spaces,
    k: u16,
    decision: Option<&Decision>,
    label: &str,
    detail: &str,
    progress: &mut Progress,
) -> Result<()> {
    let mut integration = None;
    if cfg.method == Method::Fame {
        let m = &cfg.meta;
        let curate = CurateOptions { last_n: m.last_n, capacity: m.capacity, policy: CapacityPolicy::parse(&m.capacity_policy)? };
        curate_task(run, run, k, &curate)?;
        integration = Some(integrate_task(run, run, manifest, k, m)?);
    }

    let mut learners = vec![Evaluated::new(Learner::Fast, require_policy(run, Learner::Fast, k)?)];
    if cfg.method == Method::MultiHead {
        if let Policy::Q(net) = &learners[0].policy {
            learners[0].by_task = crate::multihead::policies_by_task(run, k, net)?;
        }
    }
    if cfg.method == Method::Fame {
        learners.push(Evaluated::new(Learner::Meta, require_policy(run, Learner::Meta, k)?));
    }
    let scores = evaluate_checkpoints(run, manifest, spaces, k, &learners, &cfg.eval, cfg.seed)?;
    let own = |role: Learner| scores.iter().find(|s| s.0 == role && s.1 == k).map(|s| s.2);
    let chose = decision.map_or(String::new(), |d| format!(", warm-up {} ({})", d.choice.as_str(), d.reason));
    let integrated = integration.map_or(String::new(), |r| format!(", meta loss {:.3} -> {:.3}", r.report.loss_before, r.report.loss_after));
    let run_total: u64 = manifest.sequence.iter().map(|t| t.steps).sum();
    let run_done: u64 = manifest.sequence[..=k as usize].iter().map(|t| t.steps).sum();
    progress.finish(&format!(
        "{label}: {} steps{detail} ({:.0}% of the run){chose}{integrated}; eval on own task: fast {}{}",
        manifest.sequence[k as usize].steps,
        100.0 * run_done as f64 / run_total as f64,
        fmt(own(Learner::Fast)),
        if cfg.method == Method::Fame { format!(", meta {}", fmt(own(Learner::Meta))) } else { String::new() }
    ));
    Ok(())
}

pub(crate) fn fmt(v: Option<f64>) -> String {
    v.map_or("-".into(), |v| format!("{v:.2}"))
}

/// A checkpoint to evaluate: its role and policy, and (MultiHead) the policy of each task index it has a
/// head for, which plays that task instead.
pub(crate) struct Evaluated {
    pub role: Learner,
    pub policy: Policy,
    pub by_task: std::collections::BTreeMap<u16, Policy>,
}

impl Evaluated {
    pub(crate) fn new(role: Learner, policy: Policy) -> Self {
        Evaluated { role, policy, by_task: Default::default() }
    }

    fn for_task(&self, task_index: u16) -> &Policy {
        self.by_task.get(&task_index).unwrap_or(&self.policy)
    }
}

/// Evaluates the given checkpoints of task k on every task of the sequence, writing the `evals` rows (one
/// part for task k). Returns (role, eval task, mean return).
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
    let jobs: Vec<(&Learner, &Policy, &fame_storage::TaskEntry)> =
        learners.iter().flat_map(|e| manifest.sequence.iter().map(move |t| (&e.role, e.for_task(t.task_index), t))).collect();
    let next = std::sync::atomic::AtomicUsize::new(0);
    let results: Vec<std::sync::Mutex<Option<Result<Vec<crate::evaluate::EpisodeResult>>>>> =
        jobs.iter().map(|_| std::sync::Mutex::new(None)).collect();
    std::thread::scope(|scope| {
        for _ in 0..EVAL_WORKERS.min(jobs.len()) {
            scope.spawn(|| loop {
                let i = next.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
                let Some((_, net, task)) = jobs.get(i) else { break };
                let r = evaluate(&task.name, &mut Greedy(net), e.episodes, e, eval_seed(run_seed, task.position));
                *results[i].lock().unwrap() = Some(r);
            });
        }
    });
    let mut writer = TableWriter::create(run.table_dir(Table::Evals), Table::Evals, spaces, WriterOptions::default())?;
    let mut out = Vec::new();
    let mode = eval_mode(e);
    for ((&role, _, task), slot) in jobs.iter().zip(results) {
        let results = slot.into_inner().unwrap().expect("every job ran")?;
        let seed = eval_seed(run_seed, task.position);
        for r in EvalRecord::episodes(role, k, task, mode, seed, &results) {
            writer.push(&r.row())?;
        }
        let mean = results.iter().map(|r| r.episode_return).sum::<f64>() / results.len() as f64;
        out.push((role, task.position, mean));
    }
    writer.finish()?;
    Ok(out)
}

/// Threads of the in-loop evaluation.
const EVAL_WORKERS: usize = 2;

/// Mean evaluation returns `(role, checkpoint task, eval task) -> mean` from the `evals` table.
pub fn eval_means(run: &RunDir) -> Result<std::collections::BTreeMap<(String, u16, u16), f64>> {
    crate::metrics::eval_scores(run, crate::metrics::Score::Return)
}

fn summarise(run: &RunDir, manifest: &Manifest, seconds: f64) -> Result<RunSummary> {
    let means = eval_means(run)?;
    let last = manifest.sequence.len() as u16 - 1;
    let get = |role: &str, after: u16, on: u16| means.get(&(role.to_string(), after, on)).copied();
    let tasks = manifest
        .sequence
        .iter()
        .map(|t| {
            let warmup = warmup_choice(run, t.position).map(|(c, _)| c);
            TaskSummary {
                position: t.position,
                name: t.name.clone(),
                warmup,
                fast_on_own_task: get("fast", t.position, t.position),
                meta_on_own_task: get("meta", t.position, t.position),
            }
        })
        .collect();
    Ok(RunSummary {
        run: run.root().to_path_buf(),
        method: manifest.method.clone(),
        tasks,
        final_fast: manifest.sequence.iter().map(|t| get("fast", last, t.position)).collect(),
        final_meta: manifest.sequence.iter().map(|t| get("meta", last, t.position)).collect(),
        seconds,
    })
}

impl RunSummary {
    /// The summary as a text table: per task, the learners at the end of their own task and at the end of
    /// the run, and the averages (the meta learner's retention shows in the last columns).
    pub fn table(&self) -> String {
        let mut s = format!("run {} ({}), {:.0} s\n", self.run.display(), self.method, self.seconds);
        s += &format!("{:<4} {:<36} {:<7} {:>12} {:>12} {:>12} {:>12}\n", "task", "env", "warm-up", "fast@own", "meta@own", "fast@end", "meta@end");
        for (i, t) in self.tasks.iter().enumerate() {
            s += &format!(
                "{:<4} {:<36} {:<7} {:>12} {:>12} {:>12} {:>12}\n",
                t.position,
                t.name,
                t.warmup.map_or("-", |c| c.as_str()),
                fmt(t.fast_on_own_task),
                fmt(t.meta_on_own_task),
                fmt(self.final_fast[i]),
                fmt(self.final_meta[i])
            );
        }
        let avg = |v: &[Option<f64>]| {
            let x: Vec<f64> = v.iter().flatten().copied().collect();
            (x.len() == v.len() && !x.is_empty()).then(|| x.iter().sum::<f64>() / x.len() as f64)
        };
        s += &format!(
            "average performance at the end (mean over tasks): fast {}, meta {}\n",
            fmt(avg(&self.final_fast)),
            fmt(avg(&self.final_meta))
        );
        s
    }
}
