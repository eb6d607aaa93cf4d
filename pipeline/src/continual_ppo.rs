//! A task of the continual loop for PPO (the paper's Atari modes): `n_envs` environments stepped side by
//! side, as [`fame_trainers::Ppo`] collects rollouts of `n_envs x n_steps` steps (CleanRL's order). The
//! loop around it is [`crate::continual`]'s (resume, manifests, summaries); `fame train --algo ppo` is a
//! one-task run of it with method reset.
//!
//! Task k runs in blocks, each a whole number of vector steps on all environments:
//!
//! 1. FAME, from the second task on: the warm-up candidates (the previous fast policy, the meta policy when
//!    there is one, the fresh learner's policy), each played greedily (or, `warmup.sample`, sampling its
//!    policy) for `warmup.steps` steps (all environments together; episodes cut at
//!    `warmup.episode_cap`), phase `warmup`. The steps count
//!    against the task's budget; PPO learns on-policy, so they train nothing. Decided by the configured
//!    rule, recorded in `warmup/task=NN.json`. Meta wins: the fresh learner is trained with the BC term
//!    `lambda * KL(pi_meta || pi)` on every minibatch of its first `bc_steps` steps ([`PpoBc`]); fast wins:
//!    it continues from the previous fast checkpoint (policy and value network, fresh Adam); reset: the
//!    fresh learner. Finetune always continues, Reset never does.
//! 2. Training for the rest of the budget, phase `train`, with the learning rate annealed over it. A last
//!    partial rollout is played and stored but not trained on (CleanRL drops it).
//! 3. The fast checkpoint (card learner `ppo`), then curation, integration (the categorical KL of
//!    [`fame_trainers::meta_policy::integrate_categorical`]) and evaluation, as for every learner.
//!
//! The steps table (storage/README.md, *Vectorised runs*): within a block, vector step `t` of environment
//! `e` has `task_step = block start + t * n_envs + e` (and `index` the run's offset plus that), so the next
//! step of an episode is the row `index + n_envs`. Each block starts a new episode in every environment
//! (environment `e` from reset seed `s + e`) and its last vector step ends them all (truncated unless
//! terminal), so every step belongs to a stored episode; episodes are numbered in the order they start,
//! environments in order at the same step, and written as they end. The manifest's config holds the
//! resolved `learner.n_envs`.
//!
//! Every random draw comes from the run's seed and the task position (candle single-threaded), so a task
//! replayed by `--resume` equals the one that was interrupted.

use std::collections::VecDeque;

use fame_envs::{ActionRef, Env, ObsRef};
use fame_storage::{EpisodeRow, Learner, Manifest, Phase, RunDir, Spaces, StepRow, Table, TableWriter, TaskEntry, Value, WriterOptions};
use fame_trainers::ppo::{PolicyNet, PpoBc};
use fame_trainers::rng::Rng;
use fame_trainers::warmup::Choice;
use fame_trainers::Ppo;

use crate::checkpoints::{load_policy, missing, save_ppo, Policy};
use crate::config::{Method, RunConfig, WarmupConfig};
use crate::evaluate::sample_rows;
use crate::continual::{decide_and_record, integrate_and_evaluate, reset_seed, task_seed};
use crate::policy::{ActionBatch, BatchPolicy, GreedyCategorical, ObsBuf};
use crate::progress::Progress;
use crate::{PipelineError, Result};

fn learn(e: candle_core::Error) -> PipelineError {
    PipelineError::Learner(e.to_string())
}

/// One environment's episode in progress.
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
struct VecRecorder<'a> {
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
    /// The environments' current observations, and those the last vector step acted on.
    obs: ObsBuf,
    acted: ObsBuf,
    obs_len: usize,
    /// The training rewards of the last vector step, times the reward scale, and which environments
    /// start an episode at the current observation.
    rewards: Vec<f32>,
    starts: Vec<bool>,
    /// The last 20 training returns.
    recent: VecDeque<f64>,
}

impl VecRecorder<'_> {
    fn gather(&mut self, envs: &[Box<dyn Env>]) {
        std::mem::swap(&mut self.obs, &mut self.acted);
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
                frame: 0,
                start_index: self.base + self.task_step + e as u64,
                ret: 0.0,
                reset_seed: Some(seed + e as u64),
                success: None,
            };
            self.next_episode += 1;
        }
        self.starts.iter_mut().for_each(|s| *s = true);
        self.gather(envs);
        Ok(())
    }

    /// Steps every environment with its action and writes the steps as `learner`'s (and the episodes
    /// that end, by the environment, by `cap`, or at the block's `last` step). Pushes onto `returns` the
    /// return of every episode that ended by the environment or the cap. Afterwards `self.acted` holds the
    /// observations acted on and `self.obs` the new ones (an ended episode's environment already reset).
    #[allow(clippy::too_many_arguments)]
    fn step(
        &mut self,
        envs: &mut [Box<dyn Env>],
        actions: &[usize],
        phase: Phase,
        learner: Learner,
        cap: Option<u32>,
        last: bool,
        reward_scale: f32,
        returns: &mut Vec<f64>,
    ) -> Result<()> {
        let (n, ol) = (envs.len(), self.obs_len);
        for (e, env) in envs.iter_mut().enumerate() {
            let index = self.base + self.task_step + e as u64;
            let action = actions[e] as i64;
            let step = env.step(ActionRef::Discrete(action))?;
            let st = &mut self.states[e];
            st.ret += step.reward;
            if let Some(ok) = step.success {
                st.success = Some(st.success.unwrap_or(false) || ok);
            }
            self.rewards[e] = step.reward as f32 * reward_scale;
            let capped = cap.is_some_and(|c| st.frame + 1 >= c);
            let truncated = step.truncated || ((capped || last) && !step.terminated);
            let observation = match self.obs.as_ref() {
                ObsRef::U8(o) => Value::Bytes(&o[e * ol..(e + 1) * ol]),
                ObsRef::F32(o) => Value::Floats(&o[e * ol..(e + 1) * ol]),
            };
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
                observation,
                action: fame_storage::Action::Discrete(action),
                reward: step.reward as f32,
                terminated: step.terminated,
                truncated,
            })?;
            st.frame += 1;
            self.starts[e] = false;
            if step.terminated || truncated {
                let final_observation = match env.observation() {
                    ObsRef::U8(o) => Value::Bytes(o),
                    ObsRef::F32(o) => Value::Floats(o),
                };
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
                    final_observation,
                })?;
                // The block's end cuts an episode short: not a return unless it ended on its own.
                if !last || step.terminated || capped || step.truncated {
                    returns.push(st.ret);
                }
                if phase == Phase::Train {
                    if self.recent.len() == 20 {
                        self.recent.pop_front();
                    }
                    self.recent.push_back(st.ret);
                }
                if !last {
                    env.reset(None)?;
                    *st = EpisodeState {
                        episode_index: self.next_episode,
                        frame: 0,
                        start_index: index + n as u64,
                        ret: 0.0,
                        reset_seed: None,
                        success: None,
                    };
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

/// Plays a warm-up candidate on every environment for `warmup.steps` steps (a multiple of the environment
/// count), greedily or (`warmup.sample`) sampling its policy; returns the returns of its episodes that
/// ended on their own or at the cap.
fn play_candidate(rec: &mut VecRecorder<'_>, envs: &mut [Box<dyn Env>], net: &PolicyNet, w: &WarmupConfig, learner: Learner, seed: u64) -> Result<Vec<f64>> {
    let n = envs.len();
    rec.begin(envs, seed)?;
    let mut returns = Vec::new();
    let mut act = ActionBatch::Discrete(Vec::new());
    let mut rng = Rng::new(seed ^ 0x5A3F_0000_0000_0000);
    let vector_steps = w.steps / n as u64;
    let cap = w.episode_cap;
    for t in 0..vector_steps {
        let mut policy = GreedyCategorical(net);
        let actions = if w.sample {
            let logits = policy.logits(rec.obs.as_ref(), n)?.expect("a categorical policy has logits");
            sample_rows(&logits, n, &mut rng)
        } else {
            policy.actions(rec.obs.as_ref(), n, &mut act)?;
            let ActionBatch::Discrete(actions) = &act else { unreachable!("a categorical policy gives discrete actions") };
            actions.clone()
        };
        rec.step(envs, &actions, Phase::Warmup, learner, Some(cap), t + 1 == vector_steps, 1.0, &mut returns)?;
    }
    Ok(returns)
}

/// A stored PPO policy of a run, checked against the learner's network.
fn stored_net(run: &RunDir, role: Learner, k: u16, ppo: &Ppo, what: &str) -> Result<Option<PolicyNet>> {
    match load_policy(run, role, k)? {
        None => Ok(None),
        Some(Policy::Categorical(net)) if net.parameter_shapes() == ppo.net().parameter_shapes() => Ok(Some(net)),
        Some(other) => Err(PipelineError::Invalid(format!(
            "{what}: the stored {} network is not the configured PPO learner's ({:?}, {} actions)",
            other.learner(),
            ppo.net().network(),
            ppo.actions()
        ))),
    }
}

/// A copy of a network (the warm-up's fresh candidate).
fn copy_net(net: &PolicyNet) -> Result<PolicyNet> {
    let copy = PolicyNet::new(net.network(), net.obs_shape(), net.actions(), &mut Rng::new(0), &candle_core::Device::Cpu).map_err(PipelineError::Learner)?;
    copy.copy_from(net).map_err(learn)?;
    Ok(copy)
}

/// Runs task k of a PPO run from its start; returns the environment steps taken.
pub(crate) fn run_task(cfg: &RunConfig, run: &RunDir, manifest: &Manifest, spaces: &Spaces, k: u16, progress: &mut Progress) -> Result<u64> {
    let entry = &manifest.sequence[k as usize];
    let seed = task_seed(cfg.seed, k);
    let ppo_cfg = cfg.learner.ppo()?;
    let n = ppo_cfg.n_envs;
    // The learner first: a preset that cannot take the task fails before the other environments are made.
    let mut envs: Vec<Box<dyn Env>> = vec![fame_envs::make(&entry.name)?];
    let mut ppo = Ppo::for_env(ppo_cfg, envs[0].as_ref(), seed).map_err(PipelineError::Config)?;
    for _ in 1..n {
        envs.push(fame_envs::make(&entry.name)?);
    }
    let fame = cfg.method == Method::Fame;
    let previous_fast = if k > 0 {
        let what = format!("task {k}: the fast checkpoint of task {}", k - 1);
        Some(stored_net(run, Learner::Fast, k - 1, &ppo, &what)?.ok_or_else(|| missing(run, Learner::Fast, k - 1))?)
    } else {
        None
    };
    let previous_meta = if k > 0 && fame { stored_net(run, Learner::Meta, k - 1, &ppo, &format!("task {k}: the meta checkpoint of task {}", k - 1))? } else { None };

    let options = WriterOptions::default();
    let mut rec = VecRecorder {
        steps: TableWriter::create(run.partition_dir(Table::Steps, k), Table::Steps, spaces, options.clone())?,
        episodes: TableWriter::create(run.partition_dir(Table::Episodes, k), Table::Episodes, spaces, options)?,
        entry,
        position: k,
        seed: cfg.seed,
        base: manifest.sequence[..k as usize].iter().map(|t| t.steps).sum(),
        task_step: 0,
        next_episode: fame_storage::reader::stats(run, Table::Episodes)?.rows,
        states: (0..n).map(|_| EpisodeState { episode_index: 0, frame: 0, start_index: 0, ret: 0.0, reset_seed: None, success: None }).collect(),
        obs: ObsBuf::like(envs[0].observation()),
        acted: ObsBuf::like(envs[0].observation()),
        obs_len: ppo.net().obs_len(),
        rewards: vec![0.0; n],
        starts: vec![true; n],
        recent: VecDeque::with_capacity(21),
    };
    let label = format!("task {}/{} {} (PPO, {n} envs)", k + 1, manifest.sequence.len(), entry.name);

    // (1) The warm-up decision.
    let mut decision = None;
    let choice = match (cfg.method, &previous_fast) {
        (_, None) | (Method::Reset, _) => Choice::Reset,
        (Method::Fame, Some(prev)) => {
            let w = &cfg.warmup;
            let fresh = copy_net(ppo.net())?;
            let s = reset_seed(seed ^ 0xA5A5);
            let stride = n as u64;
            let fast_returns = play_candidate(&mut rec, &mut envs, prev, w, Learner::Fast, s)?;
            let meta_returns = match &previous_meta {
                Some(m) => Some(play_candidate(&mut rec, &mut envs, m, w, Learner::Meta, s + stride)?),
                None => None,
            };
            let reset_returns = play_candidate(&mut rec, &mut envs, &fresh, w, Learner::Fresh, s + 2 * stride)?;
            let d = decide_and_record(cfg, run, k, &entry.name, seed, fast_returns, meta_returns, reset_returns)?;
            let c = d.choice;
            decision = Some(d);
            c
        }
        (_, Some(_)) => Choice::Fast,
    };
    match choice {
        Choice::Reset => {}
        Choice::Fast => {
            let prev = previous_fast.as_ref().expect("fast chosen after a first task");
            ppo.load_parameters(&prev.named_parameters().map_err(learn)?).map_err(PipelineError::Learner)?;
        }
        Choice::Meta => {
            let teacher = previous_meta.ok_or_else(|| PipelineError::Invalid(format!("task {k}: meta won without a meta policy")))?;
            ppo.set_bc(Some(PpoBc { teacher, lambda: cfg.warmup.lambda, until_env_step: cfg.warmup.bc_steps })).map_err(PipelineError::Learner)?;
        }
    }

    // (2) Training for the rest of the budget.
    let train_steps = entry.steps - rec.task_step;
    ppo.restart_schedule(train_steps);
    let vector_steps = train_steps / n as u64;
    let reward_scale = cfg.learner.reward_scale();
    let run_total: u64 = manifest.sequence.iter().map(|t| t.steps).sum();
    let mut last_stats: Option<fame_trainers::PpoStats> = None;
    // The BC term's mean KL at its first and last update (meta won the warm-up).
    let mut bc_kl: Option<(f32, f32)> = None;
    let mut returns = Vec::new();
    rec.begin(&mut envs, reset_seed(seed))?;
    progress.restart();
    let timer = std::time::Instant::now();
    let mut starts = rec.starts.clone();
    for t in 0..vector_steps {
        let act = ppo.act(rec.obs.as_ref(), n).map_err(learn)?;
        rec.step(&mut envs, &act.actions, Phase::Train, Learner::Fast, None, t + 1 == vector_steps, reward_scale, &mut returns)?;
        ppo.store(rec.acted.as_ref(), &starts, &act, &rec.rewards).map_err(PipelineError::Learner)?;
        starts.copy_from_slice(&rec.starts);
        if ppo.rollout().is_full() {
            let stats = ppo.update(rec.obs.as_ref(), &starts).map_err(learn)?;
            if let Some(kl) = stats.bc_kl {
                bc_kl.get_or_insert((kl, kl)).1 = kl;
            }
            last_stats = Some(stats);
        }
        let done = (t + 1) * n as u64;
        progress.update(rec.base + rec.task_step, run_total, |secs| {
            let upd = last_stats.as_ref().map_or(String::new(), |s| {
                let bc = s.bc_kl.map_or(String::new(), |kl| format!(", BC {kl:.3}"));
                format!(", entropy {:.3}, kl {:.4}{bc}", s.entropy, s.approx_kl)
            });
            format!(
                "{label}: {done}/{train_steps} steps, {:.0} steps/s, return (last 20) {}, {} updates{upd}",
                done as f64 / secs,
                rec.recent_mean(),
                ppo.updates()
            )
        });
    }
    let seconds = timer.elapsed().as_secs_f64();
    let recent = rec.recent_mean();
    rec.steps.finish()?;
    rec.episodes.finish()?;

    // (3) The fast checkpoint, then the shared end of a task.
    save_ppo(run, manifest, Learner::Fast, k, ppo.net())?;
    let bc = bc_kl.map_or(String::new(), |(a, b)| format!(", BC towards meta for {} steps: KL {a:.3} -> {b:.3}", cfg.warmup.bc_steps));
    let detail = format!(
        " ({:.0} training steps/s, {} updates, {} training episodes, return (last 20) {recent}{bc})",
        train_steps as f64 / seconds.max(1e-9),
        ppo.updates(),
        returns.len(),
    );
    integrate_and_evaluate(cfg, run, manifest, spaces, k, decision.as_ref(), &label, &detail, progress)?;
    Ok(entry.steps)
}
