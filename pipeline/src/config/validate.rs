//! Reading a config as a whole: TOML or a manifest's stored config in, a checked [`RunConfig`] out. Beyond
//! each field's own type, a config is held to its learner (its settings and their ranges) and to its method
//! (the learners it runs with, its own settings: `crate::methods::check`).

use std::path::Path;

use fame_trainers::{Epsilon, LearnerSettings, PpoNetwork, PtDqnConfig};

use super::{EvalConfig, LearnerConfig, MetaConfig, MethodName, RunConfig, SequenceSpec, WarmupConfig, MAX_BATCH, MAX_BUFFER, MAX_TASK_STEPS, MAX_WIDTH};
use crate::continual::task::Plan;
use crate::{PipelineError, Result};

impl RunConfig {
    /// Parses a TOML config; `origin` names it in errors.
    pub fn parse(text: &str, origin: &str) -> Result<RunConfig> {
        Self::parse_with(text, origin, None, None)
    }

    /// [`RunConfig::parse`] with `fame run`'s `--method` and `--seed` in place of the text's, checked as a
    /// whole after them (a warm-up that only FAME plays is not held against `--method packnet`).
    pub fn parse_with(text: &str, origin: &str, method: Option<&str>, seed: Option<u64>) -> Result<RunConfig> {
        let mut cfg: RunConfig =
            toml::from_str(text).map_err(|e| PipelineError::Config(format!("{origin}: {}", e.to_string().trim_end())))?;
        if let Some(m) = method {
            crate::methods::of(m).map_err(|e| PipelineError::Config(format!("--method {m}: {e}")))?;
            cfg.method = MethodName::new(m);
        }
        if let Some(s) = seed {
            cfg.seed = s;
        }
        cfg.validate().map_err(|e| PipelineError::Config(format!("{origin}: {e}")))?;
        Ok(cfg)
    }

    /// `fame train`: one task, `env`, trained by the Reset method with `learner` for `steps` steps and
    /// evaluated with `eval`; every other setting the default.
    pub fn one_task(env: &str, seed: u64, steps: u64, learner: LearnerConfig, eval: EvalConfig) -> Result<RunConfig> {
        let cfg = RunConfig {
            name: None,
            seed,
            method: MethodName::new("reset"),
            sequence: SequenceSpec::Ids(vec![env.to_string()]),
            tasks: None,
            steps_per_task: steps,
            learner,
            warmup: WarmupConfig::default(),
            meta: MetaConfig::default(),
            eval,
            ptdqn: None,
            packnet: None,
            largebuffer: None,
            multihead: None,
            finetune: None,
            progressivenet: None,
        };
        cfg.validate().map_err(PipelineError::Config)?;
        Ok(cfg)
    }

    /// Leaves out every method's own section (`[ptdqn]`, `[packnet]`, `[largebuffer]`, ...).
    pub fn clear_method_sections(&mut self) {
        self.ptdqn = None;
        self.packnet = None;
        self.largebuffer = None;
        self.multihead = None;
        self.finetune = None;
        self.progressivenet = None;
    }

    /// The resolved config a run stored in its manifest.
    /// Checked as a config read from a file is, and against the manifest's own method and sequence.
    pub fn from_manifest(run: &fame_storage::RunDir, manifest: &fame_storage::Manifest) -> Result<RunConfig> {
        let bad = |detail: String| PipelineError::Invalid(format!("{}: {detail}", run.manifest_path().display()));
        let names: Vec<String> = manifest.sequence.iter().map(|t| t.name.clone()).collect();
        let cfg: RunConfig = serde_json::from_value(super::as_made(manifest.config.clone(), manifest.definitions, &names))
            .map_err(|e| bad(format!("the manifest's config is not a `fame run` config: {e}")))?;
        cfg.validate().map_err(|e| bad(format!("the manifest's config: {e}")))?;
        if manifest.method != cfg.method.as_str() {
            return Err(bad(format!(
                "method `{}` is not the method of its config (`{}`); fame knows {}",
                manifest.method,
                cfg.method.as_str(),
                crate::methods::names("and")
            )));
        }
        let ids = cfg.task_ids().map_err(|e| bad(format!("the manifest's config: {e}")))?;
        if !ids.iter().eq(manifest.sequence.iter().map(|t| &t.name)) {
            return Err(bad(format!("its sequence ({} tasks) is not the one its config names ({} tasks)", manifest.sequence.len(), ids.len())));
        }
        Ok(cfg)
    }

    /// The config as a run stores it in its manifest: PPO's environment count filled in (so the manifest
    /// says how the steps interleave), and the method's own section resolved (PT-DQN's `[ptdqn]`, PackNet's
    /// `[packnet]`; left out for every other method, whose results they do not change).
    pub fn resolved(&self) -> Result<RunConfig> {
        let mut cfg = self.clone();
        let settings = self.learner.kind()?;
        if settings.n_envs() > 1 {
            cfg.learner.n_envs = Some(settings.n_envs());
        }
        cfg.warmup.bc_scale = Some(self.warmup.bc_scale_for(self.learner.algo));
        cfg.warmup.candidates = Some(self.warmup.candidates_for(self.learner.algo));
        let method = crate::methods::of(self.method.as_str()).map_err(PipelineError::Config)?;
        method.run.resolve(&mut cfg, self.plan()?);
        Ok(cfg)
    }

    /// The shape of the run, as the methods' hooks read it ([`Plan`]).
    pub(crate) fn plan(&self) -> Result<Plan> {
        let tasks = self.task_ids().map_err(PipelineError::Config)?.len();
        Ok(Plan { n_envs: self.learner.kind()?.n_envs(), tasks })
    }

    pub fn load(path: &Path) -> Result<RunConfig> {
        Self::load_with(path, None, None)
    }

    /// [`RunConfig::load`] with `fame run`'s `--method` and `--seed` ([`RunConfig::parse_with`]).
    pub fn load_with(path: &Path, method: Option<&str>, seed: Option<u64>) -> Result<RunConfig> {
        let text = std::fs::read_to_string(path).map_err(|source| PipelineError::Io { path: path.into(), source })?;
        Self::parse_with(&text, &path.display().to_string(), method, seed)
    }

    pub(crate) fn validate(&self) -> std::result::Result<(), String> {
        let inner = |e: PipelineError| match e {
            PipelineError::Config(m) => m,
            other => other.to_string(),
        };
        let kind = self.learner.kind().map_err(inner)?;
        self.meta.divergence_for(&kind).map_err(inner)?;
        self.meta.check().map_err(inner)?;
        let n = kind.n_envs() as u64;
        if !self.steps_per_task.is_multiple_of(n) {
            return Err(format!(
                "steps_per_task = {}: {} steps {n} environments side by side, so a task's steps must be multiples of {n}",
                self.steps_per_task,
                self.learner.algo.as_str().to_uppercase()
            ));
        }
        if (self.eval.sample || self.warmup.sample) && !matches!(kind, LearnerSettings::Ppo(_)) {
            return Err("eval.sample / warmup.sample: sampling draws from a categorical policy's logits (PPO); use eval.epsilon for DQN".into());
        }
        if self.warmup.bc_scale == Some(super::BcScale::VfCoef) && !matches!(kind, LearnerSettings::Ppo(_)) {
            return Err("warmup.bc_scale = \"vf-coef\" weights the BC term by PPO's value coefficient; use \"lambda\" for other learners".into());
        }
        if !(self.learner.reward_scale() > 0.0 && self.learner.reward_scale().is_finite()) {
            return Err(format!("learner.reward_scale = {}: must be a positive number", self.learner.reward_scale()));
        }
        if self.steps_per_task == 0 {
            return Err("steps_per_task must be > 0".into());
        }
        if self.steps_per_task > MAX_TASK_STEPS {
            return Err(format!(
                "steps_per_task = {}: at most {MAX_TASK_STEPS} (2^32 - 1) steps per task, as an episode's frames are counted in 32 bits (far beyond any published budget)",
                self.steps_per_task
            ));
        }
        crate::methods::check(self, self.plan().map_err(inner)?)?;
        check_ranges(self, &kind)?;
        if self.eval.episodes == 0 || self.eval.episode_cap == 0 {
            return Err("eval.episodes and eval.episode_cap must be > 0".into());
        }
        if let Some(every) = self.eval.checkpoint_every {
            if every == 0 || every >= self.steps_per_task {
                return Err(format!(
                    "eval.checkpoint_every = {every}: must be > 0 and below steps_per_task ({}), or left out for checkpoints at the tasks' ends only",
                    self.steps_per_task
                ));
            }
            // Bounded so that a typo cannot fill the disk with checkpoints.
            if self.steps_per_task / every > MAX_CHECKPOINTS_PER_TASK {
                return Err(format!(
                    "eval.checkpoint_every = {every}: {} checkpoints per task, more than {MAX_CHECKPOINTS_PER_TASK}; take them less often",
                    self.steps_per_task / every
                ));
            }
        }
        self.task_ids().map(|_| ())
    }
}

/// The most intermediate checkpoints a task may store (`eval.checkpoint_every`).
pub const MAX_CHECKPOINTS_PER_TASK: u64 = 1_000;

/// Every rate, probability and scale of the resolved config is a finite number in its range: a NaN or a
/// negative learning rate would train broken checkpoints and exit 0.
fn check_ranges(cfg: &RunConfig, kind: &LearnerSettings) -> std::result::Result<(), String> {
    let positive = |v: f64| v.is_finite() && v > 0.0;
    // A learning rate of Adam or SGD above 1 is a typo, not a setting.
    let rate = |v: f64| positive(v) && v <= 1.0;
    const RATE: &str = "a positive number at most 1";
    let unit = |v: f64| v.is_finite() && (0.0..=1.0).contains(&v);
    let mut checks: Vec<(&str, f64, bool, &str)> = Vec::new();
    let mut add = |name: &'static str, v: f64, ok: bool, range: &'static str| checks.push((name, v, ok, range));
    // A method's wrapper of the configured learner is checked as that learner (configs name the latter).
    if let LearnerSettings::PackNet(inner, _) = kind {
        return check_ranges(cfg, inner);
    }
    match kind {
        LearnerSettings::PackNet(..) => {}
        LearnerSettings::Dqn(c) | LearnerSettings::PtDqn(PtDqnConfig { transient: c, .. }) => {
            add("learner.lr", c.lr, rate(c.lr), RATE);
            add("learner.gamma", c.gamma as f64, unit(c.gamma as f64), "in [0, 1]");
            match c.epsilon {
                Epsilon::Constant(e) => add("learner.epsilon", e, unit(e), "in [0, 1]"),
                Epsilon::Linear { start, end, .. } => {
                    add("learner.epsilon (start)", start, unit(start), "in [0, 1]");
                    add("learner.epsilon (end)", end, unit(end), "in [0, 1]");
                }
            }
        }
        LearnerSettings::Sac(c) => {
            for lr in [c.actor_lr, c.critic_lr, c.alpha_lr] {
                add("learner.lr", lr, rate(lr), RATE);
            }
            add("learner.gamma", c.gamma as f64, unit(c.gamma as f64), "in [0, 1]");
        }
        LearnerSettings::Ppo(c) => {
            add("learner.lr", c.learning_rate, rate(c.learning_rate), RATE);
            add("learner.gamma", c.gamma as f64, unit(c.gamma as f64), "in [0, 1]");
        }
    }
    let (w, m, e) = (&cfg.warmup, &cfg.meta, &cfg.eval);
    add("warmup.alpha", w.alpha, w.alpha.is_finite() && w.alpha > 0.0 && w.alpha < 1.0, "in (0, 1)");
    add("warmup.lambda", w.lambda as f64, w.lambda.is_finite() && (0.0..=1e6).contains(&w.lambda), "in [0, 1e6]");
    add("warmup.tau", w.tau as f64, positive(w.tau as f64), "a positive number");
    add("warmup.episode_cap", w.episode_cap as f64, w.episode_cap > 0, "> 0");
    add("meta.tau", m.tau as f64, positive(m.tau as f64), "a positive number");
    add("meta.lr_decay", m.lr_decay, m.lr_decay.is_finite() && m.lr_decay > 0.0 && m.lr_decay <= 1.0, "in (0, 1]");
    add("eval.epsilon", e.epsilon, unit(e.epsilon), "in [0, 1]");
    add("meta.lr", m.lr, rate(m.lr), RATE);
    let scale = cfg.learner.reward_scale() as f64;
    add("learner.reward_scale", scale, (1e-9..=1e6).contains(&scale), "in [1e-9, 1e6]");
    if let Some((name, v, _, range)) = checks.into_iter().find(|c| !c.2) {
        return Err(format!("{name} = {v}: must be {range}"));
    }
    // Counts: bounded so that no buffer is sized and no schedule is set beyond what any run can use.
    let steps = MAX_TASK_STEPS;
    let mut counts: Vec<(&str, u64, u64)> = vec![
        ("warmup.steps", w.steps, steps),
        ("warmup.bc_steps", w.bc_steps, steps),
        ("meta.last_n", m.last_n, steps),
        ("meta.capacity", m.capacity, MAX_BUFFER),
        ("meta.epochs", m.epochs as u64, 1_000_000),
        ("meta.batch_size", m.batch_size as u64, MAX_BATCH),
        ("meta.batches_per_epoch", m.batches_per_epoch.unwrap_or(1) as u64, MAX_BUFFER),
        ("meta.decay_every", m.decay_every as u64, 1_000_000),
        ("eval.episodes", e.episodes as u64, 1_000_000),
        ("eval.episode_cap", e.episode_cap as u64, 100_000_000),
        ("warmup.episode_cap", w.episode_cap as u64, 100_000_000),
    ];
    match kind {
        LearnerSettings::PackNet(..) => {}
        LearnerSettings::Dqn(c) | LearnerSettings::PtDqn(PtDqnConfig { transient: c, .. }) => counts.extend([
            ("learner.batch_size", c.batch_size as u64, MAX_BATCH),
            ("learner.replay_capacity", c.replay_capacity as u64, MAX_BUFFER),
            ("learner.learning_starts", c.learning_starts as u64, steps),
            ("learner.update_every", c.update_every, steps),
            ("learner.target_update_every", c.target_update_every, steps),
        ]),
        LearnerSettings::Sac(c) => counts.extend([
            ("learner.batch_size", c.batch_size as u64, MAX_BATCH),
            ("learner.replay_capacity", c.replay_capacity as u64, MAX_BUFFER),
            ("learner.learning_starts", c.learning_starts as u64, steps),
            ("learner.update_every", c.update_every, steps),
            ("learner.hidden", c.hidden as u64, MAX_WIDTH),
        ]),
        LearnerSettings::Ppo(c) => {
            counts.push(("learner.n_envs", c.n_envs as u64, 4096));
            if let PpoNetwork::Mlp { hidden } = &c.network {
                counts.push(("learner.hidden", hidden.iter().copied().max().unwrap_or(0) as u64, MAX_WIDTH));
            }
        }
    }
    if let Some((name, v, max)) = counts.into_iter().find(|(_, v, max)| v > max) {
        return Err(format!("{name} = {v}: at most {max}"));
    }
    if let Some(name) = &cfg.name {
        if name.trim().is_empty() || name.chars().any(|c| c.is_control()) || name.len() > 200 {
            return Err(format!("name = {name:?}: a label of 1 to 200 printable characters"));
        }
    }
    Ok(())
}

