//! `fame train --algo ppo`: PPO on one task with `n_envs` environments stepped side by side, into a complete
//! run directory (a one-task run of the Reset method, as `fame train` is for DQN and SAC), so every other
//! command works on it: `fame inspect`, `fame export`, `fame eval`, `fame metrics`, `fame report`, Python's
//! `fame.open_run`.
//!
//! PPO does not fit the continual loop's one-environment stepping ([`crate::continual`]): it collects
//! rollouts of `n_envs x n_steps` steps and updates on each ([`fame_trainers::Ppo`], CleanRL's order). The
//! run directory is the same contract:
//!
//! - `manifest.json`: method `reset`, one task, the resolved config ([`RunConfig`] with `learner.algo = "ppo"`
//!   and `learner.n_envs` filled in, so the manifest says how the steps interleave);
//! - `steps/task=00`: every step of every environment, phase `train`, learner `fast`. Vector step `t` of
//!   environment `e` has `index = task_step = t * n_envs + e` (time-major: all environments' step `t`, then
//!   step `t + 1`); each environment plays its own episodes, each with its own `episode_index` (numbered in
//!   the order the episodes start, environments in order at the same step), so the next step of an episode
//!   is the row `index + n_envs`, not `index + 1` (storage/README.md, *Vectorised runs*);
//! - `episodes/task=00`: one row per finished episode, written as episodes end (so not in `episode_index`
//!   order); the budget's last vector step ends every environment's episode (truncated unless terminal), so
//!   every step belongs to a stored episode;
//! - `checkpoints/fast/task=00`: the policy and value network at the end (card learner `ppo`, network
//!   `ppo-nature-cnn` or `ppo-mlp`, [`crate::checkpoints::ppo_spec`]);
//! - `evals`: that checkpoint on its task with the run's eval settings, greedy over the logits
//!   ([`crate::policy::GreedyCategorical`]), through the loop's own [`crate::continual::evaluate_checkpoints`].
//!
//! Environment `e` starts from reset seed `s + e` (`s` from the run's seed, as the loop seeds a task) and
//! continues its own stream after each episode; every random draw of the learner comes from the same seed,
//! so a seed fixes a run (candle single-threaded). A budget that is not a multiple of the rollout batch
//! ends with a partial rollout that is played and stored but not trained on (CleanRL drops it); the budget
//! must be a multiple of `n_envs`.

use std::collections::VecDeque;
use std::path::PathBuf;
use std::time::Instant;

use fame_envs::{ActionRef, Env, ObsRef};
use fame_storage::manifest::Status;
use fame_storage::{EpisodeRow, Learner, Manifest, Phase, RunDir, Spaces, StepRow, Table, TableWriter, Value, WriterOptions};
use fame_trainers::rng::Rng;
use fame_trainers::Ppo;

use crate::checkpoints::{require_policy, save_ppo};
use crate::config::{Method, RunConfig};
use crate::continual::{evaluate_checkpoints, Evaluated, RunSummary, TaskSummary};
use crate::policy::ObsBuf;
use crate::progress::Progress;
use crate::{storage_space, PipelineError, Result};

/// How `fame train --algo ppo` runs.
#[derive(Clone, Debug)]
pub struct TrainOptions {
    pub out: PathBuf,
    /// Draw progress lines on a terminal.
    pub progress: bool,
}

/// The seed of everything random in task k (the same mixing as the continual loop's).
fn task_seed(run_seed: u64, k: u16) -> u64 {
    Rng::new(run_seed.wrapping_mul(0x9E37_79B9).wrapping_add(k as u64 + 1)).next_u64()
}

/// An environment reset seed from a mixed value: its top 31 bits (some environments take 32-bit seeds),
/// with room to add environment numbers.
fn reset_seed(mixed: u64) -> u64 {
    mixed >> 33
}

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

/// Trains PPO on the run's one task into `opts.out` (which must not hold a run yet).
pub fn train(cfg: &RunConfig, opts: &TrainOptions) -> Result<RunSummary> {
    fame_trainers::init_threads();
    let timer = Instant::now();
    let mut ppo_cfg = cfg.learner.ppo()?;
    if cfg.method != Method::Reset {
        return Err(PipelineError::Config(format!(
            "method = {}: PPO trains one task with method = reset; it is not in the continual loop yet",
            cfg.method.as_str()
        )));
    }
    let ids = cfg.task_ids().map_err(PipelineError::Config)?;
    let [id] = ids.as_slice() else {
        return Err(PipelineError::Config(format!("PPO trains one task; the sequence has {}", ids.len())));
    };
    let n = ppo_cfg.n_envs;
    let budget = cfg.steps_per_task;
    if budget == 0 || !budget.is_multiple_of(n as u64) {
        return Err(PipelineError::Config(format!(
            "steps = {budget}: PPO steps {n} environments side by side, so the budget must be a positive multiple of {n} \
             (one rollout is {} steps)",
            ppo_cfg.batch_size()
        )));
    }
    ppo_cfg.total_steps = budget;
    let reward_scale = cfg.learner.reward_scale();
    let run = RunDir::new(&opts.out);
    if run.manifest_path().exists() {
        return Err(PipelineError::Invalid(format!(
            "{} already holds a run: choose a new directory (a PPO run does not resume)",
            opts.out.display()
        )));
    }

    // The environments, each from its own reset seed, and the learner for their spaces.
    let seed = task_seed(cfg.seed, 0);
    let first_seed = reset_seed(seed);
    // The learner first: a preset that cannot take the task fails before the other environments are made.
    let mut envs: Vec<Box<dyn Env>> = vec![fame_envs::make(id)?];
    let mut ppo = Ppo::for_env(ppo_cfg.clone(), envs[0].as_ref(), seed).map_err(PipelineError::Config)?;
    for _ in 1..n {
        envs.push(fame_envs::make(id)?);
    }
    let spaces = Spaces { observation: storage_space(envs[0].observation_space())?, action: storage_space(envs[0].action_space())? };
    for (e, env) in envs.iter_mut().enumerate() {
        env.reset(Some(first_seed + e as u64))?;
    }

    // The manifest: the resolved config with the environment count filled in.
    let mut resolved_cfg = cfg.clone();
    resolved_cfg.learner.n_envs = Some(n);
    let name = opts.out.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_else(|| "run".into());
    let mut manifest = Manifest::new(&name, Method::Reset.as_str(), cfg.seed, spaces.clone(), vec![(0, id.clone(), budget)]);
    manifest.config = serde_json::to_value(&resolved_cfg).expect("a config serialises");
    manifest.versions.insert("candle".into(), "0.11".into());
    manifest.status = Status::Running;
    manifest.sequence[0].status = Status::Running;
    manifest.save(&run)?;
    let entry = manifest.sequence[0].clone();

    let options = WriterOptions::default();
    let mut steps_w = TableWriter::create(run.partition_dir(Table::Steps, 0), Table::Steps, &spaces, options.clone())?;
    let mut episodes_w = TableWriter::create(run.partition_dir(Table::Episodes, 0), Table::Episodes, &spaces, options)?;

    let mut states: Vec<EpisodeState> = (0..n)
        .map(|e| EpisodeState {
            episode_index: e as u64,
            frame: 0,
            start_index: e as u64,
            ret: 0.0,
            reset_seed: Some(first_seed + e as u64),
            success: None,
        })
        .collect();
    let mut next_episode = n as u64;
    let mut obs = ObsBuf::like(envs[0].observation());
    let gather = |obs: &mut ObsBuf, envs: &[Box<dyn Env>]| {
        obs.clear();
        for env in envs {
            obs.extend(env.observation());
        }
    };
    gather(&mut obs, &envs);
    let obs_len: usize = match envs[0].observation() {
        ObsRef::U8(o) => o.len(),
        ObsRef::F32(o) => o.len(),
    };
    let mut starts = vec![true; n];
    let mut next_starts = vec![false; n];
    let mut rewards = vec![0f32; n];
    let mut recent: VecDeque<f64> = VecDeque::with_capacity(21);
    let mut episodes_done = 0u64;
    let mut last_stats: Option<fame_trainers::PpoStats> = None;
    let vector_steps = budget / n as u64;
    let label = format!("task 1/1 {id} (PPO, {n} envs)");
    // Seconds in the policy's forward passes, the environments, the writers and the updates.
    let (mut t_act, mut t_env, mut t_store, mut t_update) = (0f64, 0f64, 0f64, 0f64);
    let setup_seconds = timer.elapsed().as_secs_f64();
    let mut progress = Progress::new(opts.progress);
    progress.begin_run(0);
    progress.restart();

    for t in 0..vector_steps {
        let t0 = Instant::now();
        let act = ppo.act(obs.as_ref(), n).map_err(learn)?;
        t_act += t0.elapsed().as_secs_f64();
        let last = t + 1 == vector_steps;
        for (e, env) in envs.iter_mut().enumerate() {
            let index = t * n as u64 + e as u64;
            let action = act.actions[e] as i64;
            let t0 = Instant::now();
            let step = env.step(ActionRef::Discrete(action))?;
            let t1 = Instant::now();
            t_env += (t1 - t0).as_secs_f64();
            let st = &mut states[e];
            st.ret += step.reward;
            if let Some(ok) = step.success {
                st.success = Some(st.success.unwrap_or(false) || ok);
            }
            rewards[e] = step.reward as f32 * reward_scale;
            let truncated = step.truncated || (last && !step.terminated);
            let observation = match obs.as_ref() {
                ObsRef::U8(o) => Value::Bytes(&o[e * obs_len..(e + 1) * obs_len]),
                ObsRef::F32(o) => Value::Floats(&o[e * obs_len..(e + 1) * obs_len]),
            };
            steps_w.push(&StepRow {
                index,
                episode_index: st.episode_index,
                frame_index: st.frame,
                task_index: entry.task_index,
                task_position: 0,
                task_name: &entry.name,
                task_step: index,
                phase: Phase::Train,
                learner: Learner::Fast,
                seed: cfg.seed,
                observation,
                action: fame_storage::Action::Discrete(action),
                reward: step.reward as f32,
                terminated: step.terminated,
                truncated,
            })?;
            st.frame += 1;
            next_starts[e] = false;
            t_store += t1.elapsed().as_secs_f64();
            if step.terminated || truncated {
                let final_observation = match env.observation() {
                    ObsRef::U8(o) => Value::Bytes(o),
                    ObsRef::F32(o) => Value::Floats(o),
                };
                episodes_w.push(&EpisodeRow {
                    episode_index: st.episode_index,
                    task_index: entry.task_index,
                    task_position: 0,
                    task_name: &entry.name,
                    phase: Phase::Train,
                    learner: Learner::Fast,
                    seed: cfg.seed,
                    reset_seed: st.reset_seed,
                    start_index: st.start_index,
                    length: st.frame,
                    episode_return: st.ret,
                    success: st.success,
                    terminated: step.terminated,
                    truncated,
                    final_observation,
                })?;
                episodes_done += 1;
                if recent.len() == 20 {
                    recent.pop_front();
                }
                recent.push_back(st.ret);
                if !last {
                    env.reset(None)?;
                    *st = EpisodeState {
                        episode_index: next_episode,
                        frame: 0,
                        start_index: index + n as u64,
                        ret: 0.0,
                        reset_seed: None,
                        success: None,
                    };
                    next_episode += 1;
                    next_starts[e] = true;
                }
            }
        }
        ppo.store(obs.as_ref(), &starts, &act, &rewards).map_err(PipelineError::Learner)?;
        gather(&mut obs, &envs);
        std::mem::swap(&mut starts, &mut next_starts);
        if ppo.rollout().is_full() {
            let t0 = Instant::now();
            last_stats = Some(ppo.update(obs.as_ref(), &starts).map_err(learn)?);
            t_update += t0.elapsed().as_secs_f64();
        }
        let done = (t + 1) * n as u64;
        progress.update(done, budget, |secs| {
            let mean = if recent.is_empty() { "-".into() } else { format!("{:.2}", recent.iter().sum::<f64>() / recent.len() as f64) };
            let upd = last_stats.as_ref().map_or(String::new(), |s| format!(", entropy {:.3}, kl {:.4}", s.entropy, s.approx_kl));
            format!("{label}: {done}/{budget} steps, {:.0} steps/s, return (last 20) {mean}, {} updates{upd}", done as f64 / secs, ppo.updates())
        });
    }
    steps_w.finish()?;
    episodes_w.finish()?;
    let train_seconds = timer.elapsed().as_secs_f64();

    // The checkpoint, then its evaluation on the task (from the stored checkpoint, as the loop does).
    save_ppo(&run, &manifest, Learner::Fast, 0, ppo.net())?;
    let policy = require_policy(&run, Learner::Fast, 0)?;
    let scores = evaluate_checkpoints(&run, &manifest, &spaces, 0, &[Evaluated::new(Learner::Fast, policy)], &cfg.eval, cfg.seed)?;
    let own = scores.iter().find(|s| s.0 == Learner::Fast && s.1 == 0).map(|s| s.2);

    manifest.sequence[0].status = Status::Complete;
    manifest.sequence[0].steps_done = budget;
    manifest.set_artifact("steps/task=00", Status::Complete, Some(budget));
    manifest.status = Status::Complete;
    manifest.save(&run)?;

    let mean = if recent.is_empty() { "-".into() } else { format!("{:.2}", recent.iter().sum::<f64>() / recent.len() as f64) };
    progress.finish(&format!(
        "{label}: {budget} steps in {train_seconds:.1} s ({:.0} steps/s; set-up {setup_seconds:.1} s, policy {t_act:.1} s, environments \
         {t_env:.1} s, steps table {t_store:.1} s, {} updates {t_update:.1} s), {episodes_done} episodes, return (last 20) {mean}; \
         eval on own task: fast {}",
        budget as f64 / train_seconds,
        ppo.updates(),
        own.map_or("-".into(), |v| format!("{v:.2}"))
    ));
    Ok(RunSummary {
        run: run.root().to_path_buf(),
        method: manifest.method.clone(),
        tasks: vec![TaskSummary { position: 0, name: entry.name.clone(), warmup: None, fast_on_own_task: own, meta_on_own_task: None }],
        final_fast: vec![own],
        final_meta: vec![None],
        seconds: timer.elapsed().as_secs_f64(),
    })
}
