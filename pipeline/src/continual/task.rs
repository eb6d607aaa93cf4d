//! One task of the continual loop, for every learner and every method: the learner's `n_envs`
//! environments stepped side by side (DQN and SAC are the case `n_envs = 1`, PPO steps its preset's), one
//! recorder of steps and episodes, and the task's parts in order:
//!
//! 1. the method starts the task (`crate::methods`): a fresh learner, the previous fast learner continued,
//!    a MultiHead head swapped in, or FAME's warm-up, whose candidates [`TaskRun::play_candidate`] plays;
//! 2. training for the rest of the budget, phase `train`;
//! 3. the method stores the fast checkpoint and ends the task (FAME: curation and integration, the batch
//!    jobs `fame curate` and `fame integrate` run);
//! 4. the task's checkpoints are evaluated on every task of the sequence.
//!
//! The steps table (storage/README.md, *Vectorised runs*): within a block (a warm-up candidate, or the
//! training), vector step `t` of environment `e` has `task_step = block start + t * n_envs + e` (and
//! `index` the run's offset plus that), so the next step of an episode is the row `index + n_envs`. Each
//! block starts a new episode in every environment (environment `e` from reset seed `s + e`) and its last
//! vector step ends them all (truncated unless terminal), so every step belongs to a stored episode;
//! episodes are numbered in the order they start, environments in order at the same step, and written as
//! they end.
//!
//! Every random draw comes from the run's seed and the task position (candle single-threaded), so a task
//! replayed by `--resume` equals the one that was interrupted.

use std::collections::{BTreeMap, VecDeque};
use std::time::{Duration, Instant};

use fame_envs::{ActionBatch, Env, ObsBuf, ObsRef};
use fame_storage::Learner as Role;
use fame_storage::{Checkpoints, EpisodeRow, Manifest, Phase, RunDir, Spaces, StepRow, Table, TableWriter, TaskEntry, Value, WriterOptions};
use fame_trainers::rng::Rng;
use fame_trainers::fame::warmup::Decision;
use fame_trainers::{Learner, LearnerSettings, Policy, Transitions};

use crate::stages::checkpoints::{StoredFast, policy_of, require_params, require_policy, save_at, with_fresh};
use crate::config::RunConfig;
use crate::stages::evaluate::{evaluate_checkpoints, reset_seed, sample_rows, Evaluated};
use crate::stages::integrate::IntegrationRecord;
use crate::stages::policy::Greedy;
use crate::progress::Progress;
use crate::{PipelineError, Result};

/// What a method's config-level hooks read beside the config: the shape of the run. A hook that needs more
/// of it gets a field here, not a parameter in every method.
#[derive(Clone, Copy, Debug)]
pub(crate) struct Plan {
    /// Environments the learner (`cfg.learner.algo`) steps side by side.
    pub n_envs: usize,
    /// Tasks in the run.
    pub tasks: usize,
}


/// A continual-learning method: what it does at the start and end of every task of the loop. Its name,
/// learners and config section are its row of [`crate::methods::METHODS`].
pub(crate) trait ContinualMethod: Sync {
    /// The config as a run of it stores it in its manifest: the method's own section (PT-DQN's,
    /// PackNet's) filled in with its defaults, every other method's left out.
    fn resolve(&self, cfg: &mut RunConfig, _plan: Plan) {
        cfg.clear_method_sections();
    }

    /// Settings it needs beyond the learner's (checked with the config).
    fn check(&self, _cfg: &RunConfig, _plan: Plan) -> std::result::Result<(), String> {
        Ok(())
    }

    /// The learner's settings for task position `position` of a run of `cfg`, from the configured
    /// learner's (LargeBuffer: a replay for every task; PT-DQN: its own learner over the DQN settings;
    /// PackNet: the learner as the task's PackNet).
    fn settings(&self, _cfg: &RunConfig, _plan: Plan, _position: u16, settings: LearnerSettings) -> Result<LearnerSettings> {
        Ok(settings)
    }

    /// The large buffers it holds beyond the learner's, each `(what and its setting, bytes)`, sized with
    /// the learner's before the run starts (FAME: the meta buffer of its last integration).
    fn buffers(&self, _cfg: &RunConfig, _plan: Plan, _spaces: &fame_storage::Spaces) -> Vec<(String, u128)> {
        Vec::new()
    }

    /// The start of task k > 0: how the fresh learner takes over what came before. Returns the warm-up's
    /// decision when the method plays one.
    fn start_task(&self, task: &mut TaskRun<'_>) -> Result<Option<Decision>>;

    /// Stores the learner as the fast checkpoint of the task: at its end (`step` None), or an
    /// intermediate one after `step` of its steps (`eval.checkpoint_every`).
    fn save(&self, ctx: &TaskContext<'_>, learner: &dyn Learner, step: Option<u64>) -> Result<()> {
        let (spec, params) = learner.checkpoint().map_err(PipelineError::Learner)?;
        save_at(ctx.run, ctx.manifest, Role::Fast, ctx.k, step, &spec, &params)
    }

    /// After the fast checkpoint is stored (FAME: curation and integration of the meta learner).
    fn end_task(&self, _ctx: &TaskContext<'_>) -> Result<Option<IntegrationRecord>> {
        Ok(None)
    }

    /// Whether it has a meta learner, whose checkpoints are evaluated beside the fast learner's.
    fn has_meta(&self) -> bool {
        false
    }

    /// The policy of fast checkpoint k (at its end, or the intermediate one at `step`) for each task index
    /// it holds one for (MultiHead's heads, PackNet's tasks, ProgressiveNet's columns), which plays that
    /// task instead of `policy`; exported as `model-task=NN.onnx`.
    fn policies_by_task(&self, _stored: &StoredFast<'_>, _policy: &dyn Policy) -> Result<BTreeMap<u16, Box<dyn Policy>>> {
        Ok(BTreeMap::new())
    }

    /// Whether fast checkpoints have models by task beside `model.onnx` ([`ContinualMethod::policies_by_task`]).
    fn has_models_by_task(&self) -> bool {
        false
    }
}

/// What every part of task k reads: the run, its config and manifest, and the method.
pub(crate) struct TaskContext<'a> {
    pub cfg: &'a RunConfig,
    pub plan: Plan,
    pub run: &'a RunDir,
    pub manifest: &'a Manifest,
    pub spaces: &'a Spaces,
    pub k: u16,
    pub method: &'static dyn ContinualMethod,
}

impl TaskContext<'_> {
    pub fn entry(&self) -> &TaskEntry {
        &self.manifest.sequence[self.k as usize]
    }

    /// The seed of everything random in the task.
    pub fn seed(&self) -> u64 {
        task_seed(self.cfg.seed, self.k)
    }

    /// Checks that a stored policy has the learner's network (a run's checkpoints all share one; a
    /// progressive network's grow a column per task).
    pub fn check_fits(&self, learner: &dyn Learner, policy: &dyn Policy, what: &str) -> Result<()> {
        if policy.spec().with_columns(1) == learner.policy_spec().with_columns(1) {
            return Ok(());
        }
        Err(PipelineError::Invalid(format!(
            "{what}: the stored {} network is not the configured {} learner's ({:?})",
            policy.spec().algo(),
            self.cfg.learner.algo,
            learner.policy_spec()
        )))
    }
}

/// The seed of everything random in task k (exploration, replay, fresh weights, environment).
pub(crate) fn task_seed(run_seed: u64, k: u16) -> u64 {
    Rng::new(run_seed.wrapping_mul(0x9E37_79B9).wrapping_add(k as u64 + 1)).next_u64()
}

/// Runs task k from its start; returns the environment steps taken.
pub(crate) fn run_task(ctx: &TaskContext<'_>, progress: &mut Progress) -> Result<u64> {
    let mut task = TaskRun::new(ctx)?;
    let label = task.label.clone();
    let decision = if ctx.k > 0 { ctx.method.start_task(&mut task)? } else { None };
    let (detail, learner) = task.train(progress)?;
    ctx.method.save(ctx, learner.as_ref(), None)?;
    let integration = ctx.method.end_task(ctx)?;

    let mut roles = vec![Role::Fast];
    if ctx.method.has_meta() {
        roles.push(Role::Meta);
    }
    // The task's checkpoints of those roles: its intermediate ones, then those at its end.
    let mut learners = Vec::new();
    for ckpt in Checkpoints::new(ctx.run).list()? {
        let Some(role) = Role::parse(&ckpt.card.role).filter(|r| roles.contains(r)) else { continue };
        if ckpt.card.task_position != ctx.k {
            continue;
        }
        let step = ckpt.card.step;
        let policy = policy_of(ckpt)?;
        let by_task =
            if role == Role::Fast { ctx.method.policies_by_task(&StoredFast { run: ctx.run, manifest: ctx.manifest, k: ctx.k, step }, policy.as_ref())? } else { Default::default() };
        learners.push(Evaluated { role, step, policy, by_task });
    }
    let scores = evaluate_checkpoints(ctx.run, ctx.manifest, ctx.spaces, ctx.k, &learners, &ctx.cfg.eval, ctx.cfg.seed)?;
    let own = |role: Role| scores.iter().find(|s| s.0 == role && s.1 == ctx.k).map(|s| s.2);
    let chose = decision.as_ref().map_or(String::new(), |d| format!(", warm-up {} ({})", d.choice.as_str(), d.reason));
    let integrated = integration.map_or(String::new(), |r| format!(", meta loss {:.3} -> {:.3}", r.report.loss_before, r.report.loss_after));
    let run_total: u64 = ctx.manifest.sequence.iter().map(|t| t.steps).sum();
    let run_done: u64 = ctx.manifest.sequence[..=ctx.k as usize].iter().map(|t| t.steps).sum();
    progress.finish(&format!(
        "{label}: {} steps{detail} ({:.0}% of the run){chose}{integrated}; eval on own task: fast {}{}",
        ctx.entry().steps,
        100.0 * run_done as f64 / run_total as f64,
        fmt(own(Role::Fast)),
        if ctx.method.has_meta() { format!(", meta {}", fmt(own(Role::Meta))) } else { String::new() }
    ));
    Ok(ctx.entry().steps)
}

pub(crate) fn fmt(v: Option<f64>) -> String {
    v.map_or("-".into(), |v| format!("{v:.2}"))
}

/// A task in progress: its environments, its learner and its recorder.
pub(crate) struct TaskRun<'a> {
    pub ctx: &'a TaskContext<'a>,
    pub envs: Vec<Box<dyn Env>>,
    pub learner: Box<dyn Learner>,
    /// The fast learner of the previous task (k > 0), checked against the learner.
    pub previous_fast: Option<Box<dyn Policy>>,
    rec: Recorder<'a>,
    label: String,
}

impl<'a> TaskRun<'a> {
    fn new(ctx: &'a TaskContext<'a>) -> Result<Self> {
        let entry = ctx.entry();
        let settings = ctx.method.settings(ctx.cfg, ctx.plan, ctx.k, ctx.cfg.learner.kind()?)?;
        let n = settings.n_envs();
        // The learner first: a preset that cannot take the task fails before the other environments are made.
        let mut envs: Vec<Box<dyn Env>> = vec![fame_envs::make(&entry.name)?];
        let learner = settings.build(envs[0].as_ref(), ctx.seed()).map_err(PipelineError::Config)?;
        for _ in 1..n {
            envs.push(fame_envs::make(&entry.name)?);
        }
        let previous_fast = if ctx.k > 0 {
            let p = require_policy(ctx.run, Role::Fast, ctx.k - 1)?;
            ctx.check_fits(learner.as_ref(), p.as_ref(), &format!("task {}: the fast checkpoint of task {}", ctx.k, ctx.k - 1))?;
            Some(p)
        } else {
            None
        };
        let options = WriterOptions::default();
        let (run, k) = (ctx.run, ctx.k);
        let rec = Recorder {
            steps: TableWriter::create(run.partition_dir(Table::Steps, k), Table::Steps, ctx.spaces, options.clone())?,
            episodes: TableWriter::create(run.partition_dir(Table::Episodes, k), Table::Episodes, ctx.spaces, options)?,
            entry,
            position: k,
            seed: ctx.cfg.seed,
            base: ctx.manifest.sequence[..k as usize].iter().map(|t| t.steps).sum(),
            task_step: 0,
            next_episode: fame_storage::reader::stats(run, Table::Episodes)?.rows,
            states: vec![EpisodeState::default(); n],
            obs: ObsBuf::like(envs[0].observation()),
            acted: ObsBuf::like(envs[0].observation()),
            next: ObsBuf::like(envs[0].observation()),
            rewards: vec![0.0; n],
            terminated: vec![false; n],
            starts: vec![true; n],
            reward_scale: ctx.cfg.learner.reward_scale(),
            recent: VecDeque::with_capacity(21),
            returns: Vec::new(),
            storage: Duration::ZERO,
        };
        let envs_note = if n > 1 { format!(" ({}, {n} envs)", settings.name().to_uppercase()) } else { String::new() };
        let label = format!("task {}/{} {}{envs_note}", k + 1, ctx.manifest.sequence.len(), entry.name);
        Ok(TaskRun { ctx, envs, learner, previous_fast, rec, label })
    }

    /// Continues from the fast checkpoint of the previous task (Finetune, FAME when fast or meta wins).
    pub fn continue_previous(&mut self) -> Result<()> {
        self.continue_previous_but(|_| false)
    }

    /// Continues from the fast checkpoint of the previous task but for the parameters `fresh` names, which
    /// keep this task's fresh learner's values (PT-DQN's transient network, PPO Finetune's heads).
    pub fn continue_previous_but(&mut self, fresh: impl Fn(&str) -> bool) -> Result<()> {
        let k = self.ctx.k;
        let mut params = require_params(self.ctx.run, Role::Fast, k - 1)?;
        let at = |e: String| PipelineError::Invalid(format!("task {k}: the fast checkpoint of task {}: {e}", k - 1));
        if params.iter().any(|p| fresh(&p.name)) {
            let own = self.learner.checkpoint().map_err(PipelineError::Learner)?.1;
            with_fresh(&mut params, &own, fresh).map_err(at)?;
        }
        self.learner.continue_from(&params).map_err(at)
    }

    /// Plays a warm-up candidate on every environment for `warmup.steps` steps (a multiple of the
    /// environment count), greedily or (`warmup.sample`) sampling its policy, from reset seeds `seed + e`;
    /// the learner keeps the transitions if it learns off-policy. Returns the returns of its episodes that
    /// ended on their own or at the cap.
    pub fn play_candidate(&mut self, policy: &dyn Policy, role: Role, seed: u64) -> Result<Vec<f64>> {
        let w = &self.ctx.cfg.warmup;
        let n = self.envs.len();
        self.rec.begin(&mut self.envs, seed)?;
        let mut rng = Rng::new(seed ^ 0x5A3F_0000_0000_0000);
        let mut actions = ActionBatch::Discrete(Vec::new());
        let mut greedy = Greedy(policy);
        let before = self.rec.returns.len();
        let vector_steps = w.steps / n as u64;
        for t in 0..vector_steps {
            if w.sample {
                let logits = crate::stages::policy::BatchPolicy::logits(&mut greedy, self.rec.obs.as_ref(), n)?
                    .ok_or_else(|| PipelineError::Config("warmup.sample: sampling needs a categorical policy (PPO)".into()))?;
                actions = ActionBatch::Discrete(sample_rows(&logits, n, &mut rng));
            } else {
                crate::stages::policy::BatchPolicy::actions(&mut greedy, self.rec.obs.as_ref(), n, &mut actions)?;
            }
            self.rec.step(&mut self.envs, &actions, Phase::Warmup, role, Some(w.episode_cap), t + 1 == vector_steps)?;
            self.learner.remember(&self.rec.transitions(&actions)).map_err(PipelineError::Learner)?;
        }
        Ok(self.rec.returns.split_off(before))
    }

    /// Stores the intermediate checkpoints due (`eval.checkpoint_every`): one for each multiple of it below the
    /// task's budget that the task's steps have reached, named by that multiple, so that runs with and
    /// without a warm-up (or with any number of environments) take them at the same steps. `next` is the
    /// next multiple due; the checkpoint at the task's end is stored after the training.
    fn checkpoints_due(&self, next: &mut u64) -> Result<()> {
        let Some(every) = self.ctx.cfg.eval.checkpoint_every else { return Ok(()) };
        while *next <= self.rec.task_step && *next < self.ctx.entry().steps {
            self.ctx.method.save(self.ctx, self.learner.as_ref(), Some(*next))?;
            *next += every;
        }
        Ok(())
    }

    /// Trains for the rest of the task's budget; returns the detail of the task's closing line and the
    /// trained learner.
    fn train(mut self, progress: &mut Progress) -> Result<(String, Box<dyn Learner>)> {
        let ctx = self.ctx;
        let n = self.envs.len();
        let train_steps = ctx.entry().steps - self.rec.task_step;
        self.learner.begin_training(train_steps);
        let vector_steps = train_steps / n as u64;
        let run_total: u64 = ctx.manifest.sequence.iter().map(|t| t.steps).sum();
        let before = self.rec.returns.len();
        // The multiples of `checkpoint_every` a warm-up passed are taken as training starts: the learner it chose.
        let mut next_checkpoint = ctx.cfg.eval.checkpoint_every.unwrap_or(u64::MAX);
        self.checkpoints_due(&mut next_checkpoint)?;
        self.rec.begin(&mut self.envs, reset_seed(ctx.seed()))?;
        progress.restart();
        let timer = Instant::now();
        self.rec.storage = Duration::ZERO;
        for t in 0..vector_steps {
            let actions = self.learner.act(self.rec.obs.as_ref(), n).map_err(PipelineError::Learner)?;
            self.rec.step(&mut self.envs, &actions, Phase::Train, Role::Fast, None, t + 1 == vector_steps)?;
            let step = self.rec.transitions(&actions);
            self.learner.observe(&step, self.rec.obs.as_ref(), &self.rec.starts).map_err(PipelineError::Learner)?;
            self.checkpoints_due(&mut next_checkpoint)?;
            let done = (t + 1) * n as u64;
            let (rec, learner, label) = (&self.rec, &self.learner, &self.label);
            progress.update(rec.base + rec.task_step, run_total, |secs| {
                format!("{label}: {done}/{train_steps} steps, {:.0} steps/s, return (last 20) {}{}", done as f64 / secs, rec.recent_mean(), learner.status())
            });
        }
        let (episodes, recent) = (self.rec.returns.len() - before, self.rec.recent_mean());
        let written = Instant::now();
        self.rec.steps.finish()?;
        self.rec.episodes.finish()?;
        let storage = self.rec.storage + written.elapsed();
        let seconds = timer.elapsed().as_secs_f64();
        // The share of the training time spent writing the steps and episodes, the last parts' flush included.
        let share = 100.0 * storage.as_secs_f64() / seconds.max(1e-9);
        let detail = format!(
            " ({:.0} training steps/s, {share:.1}% of it writing the steps, {episodes} training episodes, return (last 20) {recent}{})",
            train_steps as f64 / seconds.max(1e-9),
            self.learner.summary()
        );
        Ok((detail, self.learner))
    }
}

/// One environment's episode in progress.
#[derive(Clone, Default)]
struct EpisodeState {
    episode_index: u64,
    frame: u32,
    start_index: u64,
    ret: f64,
    reset_seed: Option<u64>,
    /// Whether the episode has been solved at any step so far (tasks that define success).
    success: Option<bool>,
}

/// Writes the steps and episodes of one task's vector steps.
struct Recorder<'a> {
    steps: TableWriter,
    episodes: TableWriter,
    entry: &'a TaskEntry,
    position: u16,
    seed: u64,
    /// The run index of the task's first step.
    base: u64,
    task_step: u64,
    next_episode: u64,
    states: Vec<EpisodeState>,
    /// The environments' current observations, those the last vector step acted on, and the true next
    /// observations of that step (an ended episode's final one, before the reset).
    obs: ObsBuf,
    acted: ObsBuf,
    next: ObsBuf,
    /// The last vector step's rewards times the reward scale, which of its transitions terminated, and
    /// which environments start an episode at the current observation.
    rewards: Vec<f32>,
    terminated: Vec<bool>,
    starts: Vec<bool>,
    reward_scale: f32,
    /// The last 20 training returns.
    recent: VecDeque<f64>,
    /// The returns of the episodes that ended by the environment or at a cap (not cut by a block's end).
    returns: Vec<f64>,
    /// Time spent writing steps and episodes (encoding and compressing the Parquet parts included).
    storage: Duration,
}

impl Recorder<'_> {
    fn gather(&mut self, envs: &[Box<dyn Env>]) {
        self.obs.clear();
        for env in envs {
            self.obs.extend(env.observation());
        }
    }

    /// Starts a new episode in every environment, environment `e` from reset seed `seed + e`.
    fn begin(&mut self, envs: &mut [Box<dyn Env>], seed: u64) -> Result<()> {
        for (e, env) in envs.iter_mut().enumerate() {
            env.reset(Some(seed + e as u64))?;
            self.states[e] = EpisodeState {
                episode_index: self.next_episode,
                start_index: self.base + self.task_step + e as u64,
                reset_seed: Some(seed + e as u64),
                ..EpisodeState::default()
            };
            self.next_episode += 1;
        }
        self.starts.iter_mut().for_each(|s| *s = true);
        self.gather(envs);
        Ok(())
    }

    /// The last vector step as the learner sees it.
    fn transitions<'b>(&'b self, actions: &'b ActionBatch) -> Transitions<'b> {
        Transitions { obs: self.acted.as_ref(), actions, rewards: &self.rewards, next_obs: self.next.as_ref(), terminated: &self.terminated }
    }

    /// Steps every environment with its action and writes the steps as `learner`'s (and the episodes
    /// that end, by the environment, by `cap`, or at the block's `last` step). Afterwards `acted` holds the
    /// observations acted on, `next` the true next ones and `obs` the current ones (an ended episode's
    /// environment already reset, unless `last`).
    fn step(&mut self, envs: &mut [Box<dyn Env>], actions: &ActionBatch, phase: Phase, learner: Role, cap: Option<u32>, last: bool) -> Result<()> {
        let n = envs.len();
        std::mem::swap(&mut self.obs, &mut self.acted);
        self.next.clear();
        for (e, env) in envs.iter_mut().enumerate() {
            let index = self.base + self.task_step + e as u64;
            let action = actions.get(e);
            let step = env.step(action)?;
            let st = &mut self.states[e];
            st.ret += step.reward;
            if let Some(ok) = step.success {
                st.success = Some(st.success.unwrap_or(false) || ok);
            }
            self.rewards[e] = step.reward as f32 * self.reward_scale;
            self.terminated[e] = step.terminated;
            let capped = cap.is_some_and(|c| st.frame + 1 >= c);
            let truncated = step.truncated || ((capped || last) && !step.terminated);
            let written = Instant::now();
            self.steps.push(&StepRow {
                index,
                episode_index: st.episode_index,
                frame_index: st.frame,
                task_index: self.entry.task_index,
                task_position: self.position,
                task_name: &self.entry.name,
                task_step: self.task_step + e as u64,
                phase,
                learner,
                seed: self.seed,
                observation: value(self.acted.as_ref().row(e, n)),
                action: stored_action(action),
                reward: step.reward as f32,
                terminated: step.terminated,
                truncated,
            })?;
            self.storage += written.elapsed();
            st.frame += 1;
            self.starts[e] = false;
            self.next.extend(env.observation());
            if step.terminated || truncated {
                let written = Instant::now();
                self.episodes.push(&EpisodeRow {
                    episode_index: st.episode_index,
                    task_index: self.entry.task_index,
                    task_position: self.position,
                    task_name: &self.entry.name,
                    phase,
                    learner,
                    seed: self.seed,
                    reset_seed: st.reset_seed,
                    start_index: st.start_index,
                    length: st.frame,
                    episode_return: st.ret,
                    success: st.success,
                    terminated: step.terminated,
                    truncated,
                    final_observation: value(env.observation()),
                })?;
                self.storage += written.elapsed();
                // The block's end cuts an episode short: not a return unless it ended on its own.
                if !last || step.terminated || capped || step.truncated {
                    self.returns.push(st.ret);
                }
                if phase == Phase::Train {
                    if self.recent.len() == 20 {
                        self.recent.pop_front();
                    }
                    self.recent.push_back(st.ret);
                }
                if !last {
                    env.reset(None)?;
                    *st = EpisodeState { episode_index: self.next_episode, start_index: index + n as u64, ..EpisodeState::default() };
                    self.next_episode += 1;
                    self.starts[e] = true;
                }
            }
        }
        self.task_step += n as u64;
        self.gather(envs);
        Ok(())
    }

    fn recent_mean(&self) -> String {
        if self.recent.is_empty() {
            "-".into()
        } else {
            format!("{:.2}", self.recent.iter().sum::<f64>() / self.recent.len() as f64)
        }
    }
}

/// An observation as a stored value.
fn value(obs: ObsRef<'_>) -> Value<'_> {
    match obs {
        ObsRef::U8(o) => Value::Bytes(o),
        ObsRef::F32(o) => Value::Floats(o),
    }
}

/// An action as a stored value.
fn stored_action(a: fame_envs::ActionRef<'_>) -> fame_storage::Action<'_> {
    match a {
        fame_envs::ActionRef::Discrete(a) => fame_storage::Action::Discrete(a),
        fame_envs::ActionRef::Continuous(v) => fame_storage::Action::Continuous(v),
    }
}
