//! The configuration of a continual run (`fame run CONFIG`, TOML). Every field has the paper's MinAtar
//! value as its default (the authors' code, github.com/datake/FAME; docs/FIDELITY.md), so a config names only what it changes;
//! unknown fields are errors, so a typo never silently falls back to a default. The resolved config, every
//! default filled in, is stored in the run's manifest. This file holds the types; [`validate`] reads and
//! checks a config as a whole (its learner, its method, their ranges).


use serde::{Deserialize, Serialize};

use fame_trainers::fame::meta::{IntegrateConfig, QDivergence};
use fame_trainers::fame::warmup::Rule;
use fame_trainers::fame::meta_policy::PolicyDivergence;
use fame_trainers::{DqnConfig, Epsilon, LearnerSettings, PpoConfig, PpoNetwork, SacConfig};

pub use crate::stages::curate::CapacityPolicy;
pub use fame_trainers::Algo;
use crate::{PipelineError, Result};

mod definitions;
mod validate;

pub use definitions::{
    as_made, Carry, FinetuneSection, LargeBufferSection, LargeReplay, LateralsInto, MultiHeadSection, ProgressiveNetSection, Start, LARGEBUFFER_LR,
};

/// A method's name, as configs, manifests and `fame run --method` give it. Which methods there are, and
/// what each runs with, is the table in `crate::methods` (`METHODS`); a config's name is checked against it
/// with the rest of the config.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(transparent)]
pub struct MethodName(String);

impl MethodName {
    pub fn new(name: impl Into<String>) -> MethodName {
        MethodName(name.into())
    }

    pub fn as_str(&self) -> &str {
        &self.0
    }
}

impl std::fmt::Display for MethodName {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(&self.0)
    }
}

/// The tasks: a named sequence (`fame sequences`) or a list of environment ids.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(untagged)]
pub enum SequenceSpec {
    Named(String),
    Ids(Vec<String>),
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RunConfig {
    #[serde(default)]
    pub name: Option<String>,
    #[serde(default)]
    pub seed: u64,
    #[serde(default = "default_method")]
    pub method: MethodName,
    pub sequence: SequenceSpec,
    /// Only the first this many tasks of the sequence.
    #[serde(default)]
    pub tasks: Option<usize>,
    /// Environment steps per task (warm-up steps included).
    #[serde(default = "default_steps")]
    pub steps_per_task: u64,
    #[serde(default)]
    pub learner: LearnerConfig,
    #[serde(default)]
    pub warmup: WarmupConfig,
    #[serde(default)]
    pub meta: MetaConfig,
    #[serde(default)]
    pub eval: EvalConfig,
    /// PT-DQN's own settings (`method = "ptdqn"`; a PT-DQN run stores them resolved).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub ptdqn: Option<PtDqnSection>,
    /// PackNet's own settings (`method = "packnet"`; a PackNet run stores them resolved).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub packnet: Option<PackNetSection>,
    /// LargeBuffer's (`method = "largebuffer"`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub largebuffer: Option<LargeBufferSection>,
    /// MultiHead's (`method = "multihead"`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub multihead: Option<MultiHeadSection>,
    /// Finetune's (`method = "finetune"`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub finetune: Option<FinetuneSection>,
    /// ProgressiveNet's (`method = "progressivenet"`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub progressivenet: Option<ProgressiveNetSection>,
}

/// PackNet's settings beyond the learner's.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PackNetSection {
    /// The share of each weight tensor a task keeps at its pruning; by default 1 / the number of tasks,
    /// the paper's equal shares (a run stores the value it used).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub share: Option<f64>,
    /// The share of a task's training steps after its pruning, retraining the kept weights (the last fifth,
    /// as CompoNet's PackNet runs).
    pub retrain_fraction: f64,
    /// SAC: `fresh` (default) packs the actor alone and starts the critics and the temperature fresh at
    /// every task, as the authors' Meta-World PackNet (CompoNet's `run_sac.py`, one process per task);
    /// `owned` packs the critics' hidden weights too and carries them (fame before definitions 2).
    pub critics: PackNetCritics,
    /// `restore` (default): the free weights the pruning zeroed are stored with their values from before
    /// it, and the next task trains from them, as CompoNet's PackNet (`set_view(None)` at save); `zero`:
    /// they stay 0 (the PackNet paper, fame before definitions 2).
    pub free_weights: FreeWeights,
    /// PPO: `after-clip` (default) masks the gradients after the gradient-norm clip, so the held weights'
    /// gradients count in the norm, as CompoNet's Atari code; `before-clip`: the norm over what trains.
    pub masks: MaskOrder,
}

/// What PackNet's checkpoint holds of the free weights its pruning zeroed.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum FreeWeights {
    Restore,
    Zero,
}

/// Whether PackNet's masks apply to PPO's gradients after or before the gradient-norm clip.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum MaskOrder {
    AfterClip,
    BeforeClip,
}

/// What PackNet over SAC does with the critics.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum PackNetCritics {
    Fresh,
    Owned,
}

impl Default for PackNetSection {
    fn default() -> Self {
        PackNetSection { share: None, retrain_fraction: 0.2, critics: PackNetCritics::Fresh, free_weights: FreeWeights::Restore, masks: MaskOrder::AfterClip }
    }
}

impl PackNetSection {
    /// The share of each weight tensor a task keeps in a run of `tasks` tasks: the configured one, else
    /// equal shares.
    pub fn share_for(&self, tasks: usize) -> f64 {
        self.share.unwrap_or(1.0 / tasks.max(1) as f64)
    }

    /// The parameters PackNet packs for learner `algo` ([`fame_trainers::baselines::packnet::PackNetConfig::scope`]):
    /// SAC's actor alone when its critics are fresh, else the whole network.
    pub fn scope_for(&self, algo: Algo) -> Option<&'static str> {
        (algo == Algo::Sac && self.critics == PackNetCritics::Fresh).then_some("actor.")
    }
}

/// PT-DQN's settings beyond the learner's, the paper's MinAtar values by default. The transient network
/// trains with the learner's settings; its learning rate is `learner.lr` where the config sets it, else
/// PT-DQN's 1e-4.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PtDqnSection {
    /// SGD learning rate of the permanent network's distillation.
    pub permanent_lr: f64,
    /// Factor on the transient network's parameters after each consolidation.
    pub decay: f32,
    /// Environment steps between consolidations, and the stored transitions each distils on.
    pub consolidate_every: u64,
    /// P's distillation loss: `taken-action` (the mean squared error over the minibatch at the stored
    /// actions, both public codes) or `all-actions` (half the sum over the minibatch and every action).
    pub distillation: DistillationName,
    /// A fresh transient network (and its Adam) at every task, the permanent one going on: FAME's
    /// `PT_DQN_half.py` (`--reset 1`, the code of the paper's table); `false`: both go on, as Anand &
    /// Precup's own code.
    pub reset_transient: bool,
}

/// [`fame_trainers::Distillation`] by its name in configs.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum DistillationName {
    TakenAction,
    AllActions,
}

impl Default for PtDqnSection {
    fn default() -> Self {
        let c = fame_trainers::PtDqnConfig::new(DqnConfig::paper());
        PtDqnSection {
            permanent_lr: c.permanent_lr,
            decay: c.decay,
            consolidate_every: c.consolidate_every,
            distillation: DistillationName::TakenAction,
            reset_transient: true,
        }
    }
}

impl PtDqnSection {
    /// The PT-DQN learner over the DQN settings `dqn` (`lr_set`: whether the config set `learner.lr`).
    pub fn learner(&self, dqn: DqnConfig, lr_set: bool) -> fame_trainers::PtDqnConfig {
        let lr = dqn.lr;
        let mut c = fame_trainers::PtDqnConfig::new(dqn);
        if lr_set {
            c.transient.lr = lr;
        }
        let distillation = match self.distillation {
            DistillationName::TakenAction => fame_trainers::Distillation::TakenAction,
            DistillationName::AllActions => fame_trainers::Distillation::AllActions,
        };
        fame_trainers::PtDqnConfig { permanent_lr: self.permanent_lr, decay: self.decay, consolidate_every: self.consolidate_every, distillation, ..c }
    }
}

fn default_method() -> MethodName {
    MethodName::new("fame")
}
fn default_steps() -> u64 {
    500_000
}

/// The fast learner: a DQN preset (`paper`, `paper-meta-lr`, `minatar`), a SAC preset (`paper`) or a PPO
/// preset (`paper`, `cartpole`), and overrides of its fields.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LearnerConfig {
    #[serde(default = "default_algo")]
    pub algo: Algo,
    #[serde(default = "default_preset")]
    pub preset: String,
    pub lr: Option<f64>,
    pub batch_size: Option<usize>,
    pub replay_capacity: Option<usize>,
    pub learning_starts: Option<usize>,
    pub update_every: Option<u64>,
    pub target_update_every: Option<u64>,
    pub gamma: Option<f32>,
    /// A constant exploration rate (DQN).
    pub epsilon: Option<f64>,
    /// Width of the hidden layers (SAC; PPO's MLP, every hidden layer).
    pub hidden: Option<usize>,
    /// The reward the learner trains on is the environment's times this (the paper divides Meta-World
    /// rewards by 500 for SAC); the stored steps keep the environment's reward.
    pub reward_scale: Option<f32>,
    /// Environments stepped side by side (PPO; the preset's by default). A PPO run stores the resolved
    /// value, so its manifest says how its steps interleave (storage/README.md).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub n_envs: Option<usize>,
}

fn default_algo() -> Algo {
    Algo::Dqn
}
fn default_preset() -> String {
    "paper".into()
}

impl Default for LearnerConfig {
    fn default() -> Self {
        LearnerConfig {
            algo: default_algo(),
            preset: default_preset(),
            lr: None,
            batch_size: None,
            replay_capacity: None,
            learning_starts: None,
            update_every: None,
            target_update_every: None,
            gamma: None,
            epsilon: None,
            hidden: None,
            reward_scale: None,
            n_envs: None,
        }
    }
}

/// `target = value` where the config sets the value.
fn set<T>(target: &mut T, value: Option<T>) {
    if let Some(v) = value {
        *target = v;
    }
}

impl LearnerConfig {
    /// The learner's settings: `dqn` (MinAtar), `sac` (Meta-World) or `ppo` (the ALE modes).
    pub fn kind(&self) -> Result<LearnerSettings> {
        match self.algo {
            Algo::Dqn => self.dqn().map(LearnerSettings::Dqn),
            Algo::Sac => self.sac().map(LearnerSettings::Sac),
            Algo::Ppo => self.ppo().map(LearnerSettings::Ppo),
        }
    }

    /// The factor applied to rewards before the learner sees them.
    pub fn reward_scale(&self) -> f32 {
        self.reward_scale.unwrap_or(1.0)
    }

    /// Checks that the config is for `algo` and sets none of the `fields` that are not its settings.
    fn refuse(&self, algo: Algo, fields: &[(&str, bool)]) -> Result<()> {
        if self.algo != algo {
            return Err(PipelineError::Config(format!("learner.algo = `{}`, not `{algo}`", self.algo)));
        }
        match fields.iter().find(|(_, set)| *set) {
            Some((name, _)) => Err(PipelineError::Config(format!("learner.{name} is not a setting of `{algo}`"))),
            None => Ok(()),
        }
    }

    /// PPO's settings: the preset (`paper`: Nature CNN for ALE; `cartpole`: MLP) with `lr`, `gamma`,
    /// `hidden` (MLP widths) and `n_envs` applied; `total_steps` is the preset's (a run sets its budget).
    pub fn ppo(&self) -> Result<PpoConfig> {
        self.refuse(
            Algo::Ppo,
            &[
                ("batch_size", self.batch_size.is_some()),
                ("replay_capacity", self.replay_capacity.is_some()),
                ("learning_starts", self.learning_starts.is_some()),
                ("update_every", self.update_every.is_some()),
                ("target_update_every", self.target_update_every.is_some()),
                ("epsilon", self.epsilon.is_some()),
            ],
        )?;
        let mut c = PpoConfig::preset(&self.preset).map_err(|e| PipelineError::Config(format!("learner.preset: {e}")))?;
        set(&mut c.learning_rate, self.lr);
        set(&mut c.gamma, self.gamma);
        set(&mut c.n_envs, self.n_envs);
        if let Some(v) = self.hidden {
            match &mut c.network {
                PpoNetwork::Mlp { hidden } => hidden.iter_mut().for_each(|h| *h = v),
                PpoNetwork::NatureCnn => {
                    return Err(PipelineError::Config(format!("learner.hidden: preset `{}` is the Nature CNN, whose widths are fixed", self.preset)))
                }
            }
        }
        if c.n_envs == 0 || c.learning_rate <= 0.0 || !c.batch_size().is_multiple_of(c.n_minibatches) || matches!(&c.network, PpoNetwork::Mlp { hidden } if hidden.contains(&0)) {
            return Err(PipelineError::Config(format!(
                "learner: n_envs ({}) and hidden must be > 0, lr ({}) positive, and n_envs x {} rollout steps a multiple of the {} minibatches",
                c.n_envs, c.learning_rate, c.n_steps, c.n_minibatches
            )));
        }
        Ok(c)
    }

    pub fn sac(&self) -> Result<SacConfig> {
        self.refuse(
            Algo::Sac,
            &[("target_update_every", self.target_update_every.is_some()), ("epsilon", self.epsilon.is_some()), ("n_envs", self.n_envs.is_some())],
        )?;
        let mut c = SacConfig::preset(&self.preset).map_err(|e| PipelineError::Config(format!("learner.preset: {e}")))?;
        if let Some(v) = self.lr {
            (c.actor_lr, c.critic_lr, c.alpha_lr) = (v, v, v);
        }
        set(&mut c.batch_size, self.batch_size);
        set(&mut c.replay_capacity, self.replay_capacity);
        set(&mut c.learning_starts, self.learning_starts);
        set(&mut c.update_every, self.update_every);
        set(&mut c.gamma, self.gamma);
        set(&mut c.hidden, self.hidden);
        if c.batch_size == 0 || c.update_every == 0 || c.hidden == 0 || c.replay_capacity < c.batch_size {
            return Err(PipelineError::Config(format!(
                "learner: batch_size ({}), update_every ({}) and hidden ({}) must be > 0 and replay_capacity ({}) at least batch_size",
                c.batch_size, c.update_every, c.hidden, c.replay_capacity
            )));
        }
        Ok(c)
    }

    pub fn dqn(&self) -> Result<DqnConfig> {
        self.refuse(Algo::Dqn, &[("hidden", self.hidden.is_some()), ("n_envs", self.n_envs.is_some())])?;
        let mut c = DqnConfig::preset(&self.preset).map_err(|e| PipelineError::Config(format!("learner.preset: {e}")))?;
        set(&mut c.lr, self.lr);
        set(&mut c.batch_size, self.batch_size);
        set(&mut c.replay_capacity, self.replay_capacity);
        set(&mut c.learning_starts, self.learning_starts);
        set(&mut c.update_every, self.update_every);
        set(&mut c.target_update_every, self.target_update_every);
        set(&mut c.gamma, self.gamma);
        if let Some(v) = self.epsilon {
            c.epsilon = Epsilon::Constant(v);
        }
        if c.batch_size == 0 || c.update_every == 0 || c.target_update_every == 0 || c.replay_capacity < c.batch_size {
            return Err(PipelineError::Config(format!(
                "learner: batch_size ({}), update_every ({}) and target_update_every ({}) must be > 0 and replay_capacity ({}) at least batch_size",
                c.batch_size, c.update_every, c.target_update_every, c.replay_capacity
            )));
        }
        Ok(c)
    }
}

/// Adaptive meta warm-up (paper section 3.1.2): `steps` evaluation steps per candidate with episodes cut at
/// `episode_cap`, the decision `rule`, and the BC term (`lambda`, `tau`) for the first `bc_steps` steps.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct WarmupConfig {
    pub steps: u64,
    pub episode_cap: u32,
    pub rule: RuleName,
    pub alpha: f64,
    pub bc_steps: u64,
    pub lambda: f32,
    pub tau: f32,
    /// PPO: play the candidates by sampling their categorical policies rather than by their argmax (as
    /// `eval.sample`).
    #[serde(default, skip_serializing_if = "std::ops::Not::not")]
    pub sample: bool,
    /// Which learner trains with the BC term when the meta learner wins (DQN and PPO; SAC copies the
    /// meta actor into the fresh agent whatever this says).
    pub meta_start: MetaStart,
    /// The BC term's weight as a factor on `lambda`; by default `lambda` for DQN and `vf-coef` for PPO,
    /// as the authors' code of each table (a run stores the value it used).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub bc_scale: Option<BcScale>,
    /// The candidates the warm-up plays; by default `all` for DQN and PPO and `meta-fresh` for SAC, as the
    /// authors' code of each table (a run stores the value it used).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub candidates: Option<Candidates>,
}

/// Which learners the warm-up plays.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Candidates {
    /// The preceding fast learner, the meta learner and a fresh learner: the paper's three (section 3.1.2,
    /// and its Meta-World setup "among a random policy, the preceding fast policy, and the meta policy").
    All,
    /// The meta learner and a fresh learner only: the authors' Meta-World code
    /// (`initial_agent_collect(..., [agent, meta_agent], ...)`), where the fast learner never continues.
    MetaFresh,
}

impl Candidates {
    /// How many candidates play.
    pub fn count(self) -> u64 {
        match self {
            Candidates::All => 3,
            Candidates::MetaFresh => 2,
        }
    }
}

/// The learner the BC term regularises when the meta learner wins the warm-up.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum MetaStart {
    /// The preceding fast learner goes on, with BC towards the meta policy: the appendix's "initialization
    /// from the preceding fast learner with ... an additional behavior cloning regularization term", and
    /// the authors' MinAtar and Atari code (the meta branch keeps `Fast_Learner`).
    PreviousFast,
    /// The fresh learner, with BC towards the meta policy (fame before definitions 2).
    Fresh,
}

/// How the BC term's `lambda` is weighted in the learner's loss.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum BcScale {
    /// `lambda * KL`, as the paper writes the loss (and the authors' MinAtar code).
    Lambda,
    /// PPO: `vf_coef * lambda * KL`, as the authors' Atari code, which adds the term inside the value loss
    /// before it is multiplied by `vf_coef` (0.5: an effective weight of 0.5 lambda).
    VfCoef,
}

impl Default for WarmupConfig {
    fn default() -> Self {
        WarmupConfig {
            steps: 600,
            episode_cap: 300,
            rule: RuleName::Ranking,
            alpha: 0.05,
            bc_steps: 50_000,
            lambda: 1.0,
            tau: 1.0,
            sample: false,
            meta_start: MetaStart::PreviousFast,
            bc_scale: None,
            candidates: None,
        }
    }
}

/// The warm-up's decision rule by its name in configs (`t-test` is another name of `welch`).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum RuleName {
    /// Empirical means.
    Ranking,
    /// One-sided Welch t-tests at level `alpha`.
    #[serde(alias = "t-test")]
    Welch,
    /// One-sided bootstrap tests at level `alpha`.
    Bootstrap,
}

impl WarmupConfig {
    /// The BC term's factor on `lambda` for learner `algo` ([`BcScale`]).
    pub fn bc_scale_for(&self, algo: Algo) -> BcScale {
        self.bc_scale.unwrap_or(if algo == Algo::Ppo { BcScale::VfCoef } else { BcScale::Lambda })
    }

    /// The candidates the warm-up of learner `algo` plays ([`Candidates`]).
    pub fn candidates_for(&self, algo: Algo) -> Candidates {
        self.candidates.unwrap_or(if algo == Algo::Sac { Candidates::MetaFresh } else { Candidates::All })
    }

    /// The decision rule, its tests at level `alpha`, a bootstrap's resamples drawn from `seed`.
    pub fn rule(&self, seed: u64) -> Rule {
        match self.rule {
            RuleName::Ranking => Rule::Ranking,
            RuleName::Welch => Rule::Welch { alpha: self.alpha },
            RuleName::Bootstrap => Rule::Bootstrap { alpha: self.alpha, resamples: 2000, seed },
        }
    }
}

/// Which actions the meta learner is fitted to.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum MetaActions {
    /// The actions the fast learner took (with its exploration): the paper's code.
    Behaviour,
    /// The fast learner's greedy actions at the stored states, relabelled from its checkpoint: the
    /// paper's `pi^{Q_i}`.
    Greedy,
}

/// Meta buffer curation and integration.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct MetaConfig {
    /// The last this many training steps of each task go into the meta buffer (N).
    pub last_n: u64,
    pub capacity: u64,
    /// `balanced` (each task keeps an equal share when over capacity) or `fifo` (oldest dropped first).
    pub capacity_policy: CapacityPolicy,
    /// `kl`, `q-l2`, `q-l2-all` (`wd` needs a Gaussian policy: SAC).
    pub divergence: DivergenceName,
    pub actions: MetaActions,
    pub tau: f32,
    pub epochs: usize,
    pub batch_size: usize,
    pub batches_per_epoch: Option<usize>,
    pub lr: f64,
    pub lr_decay: f64,
    pub decay_every: usize,
}

impl Default for MetaConfig {
    fn default() -> Self {
        MetaConfig {
            last_n: 12_000,
            capacity: 100_000,
            capacity_policy: CapacityPolicy::Balanced,
            divergence: DivergenceName::Kl,
            actions: MetaActions::Behaviour,
            tau: 1.0,
            epochs: 200,
            batch_size: 64,
            batches_per_epoch: None,
            lr: 1e-3,
            lr_decay: 0.95,
            decay_every: 2,
        }
    }
}

impl MetaConfig {
    /// The divergence for a Q-network meta learner (DQN).
    pub fn divergence(&self) -> Result<QDivergence> {
        parse_divergence(self.divergence, self.tau)
    }

    /// Sizes and rates that would make curation or integration a silent no-op are errors.
    pub fn check(&self) -> Result<()> {
        let bad = [
            ("last_n", self.last_n == 0),
            ("capacity", self.capacity == 0),
            ("epochs", self.epochs == 0),
            ("batch_size", self.batch_size == 0),
            ("decay_every", self.decay_every == 0),
            ("batches_per_epoch", self.batches_per_epoch == Some(0)),
            ("lr", !(self.lr > 0.0 && self.lr.is_finite())),
        ];
        match bad.iter().find(|(_, b)| *b) {
            Some((name, _)) => Err(PipelineError::Config(format!("meta.{name} must be > 0 (it would curate or train nothing)"))),
            None => Ok(()),
        }
    }

    /// The divergence for a meta learner of the given kind.
    pub fn divergence_for(&self, kind: &LearnerSettings) -> Result<Divergence> {
        match kind {
            LearnerSettings::Dqn(_) | LearnerSettings::PtDqn(_) => self.divergence().map(Divergence::Q),
            LearnerSettings::Sac(_) => parse_policy_divergence(self.divergence).map(Divergence::Policy),
            LearnerSettings::Ppo(_) => parse_categorical_divergence(self.divergence).map(Divergence::Policy),
            LearnerSettings::PackNet(inner, _) => self.divergence_for(inner),
        }
    }

    pub fn integrate(&self, seed: u64) -> IntegrateConfig {
        IntegrateConfig {
            epochs: self.epochs,
            batch_size: self.batch_size,
            batches_per_epoch: self.batches_per_epoch,
            lr: self.lr,
            lr_decay: self.lr_decay,
            decay_every: self.decay_every,
            seed,
        }
    }
}

/// The divergence of a meta integration: of Q-networks (DQN) or of Gaussian actors (SAC).
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
#[serde(untagged)]
pub enum Divergence {
    Q(QDivergence),
    Policy(PolicyDivergence),
}

/// The divergence of a meta integration by its name in configs and on the command line (`ql2` is an old
/// spelling of `q-l2`).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub enum DivergenceName {
    #[serde(rename = "kl")]
    Kl,
    #[serde(rename = "q-l2", alias = "ql2")]
    QL2,
    #[serde(rename = "q-l2-all")]
    QL2All,
    #[serde(rename = "wd")]
    Wd,
}

impl DivergenceName {
    /// A divergence by name (`fame integrate --divergence`).
    pub fn parse(name: &str) -> Result<DivergenceName> {
        serde_json::from_value(serde_json::Value::String(name.to_string()))
            .map_err(|_| PipelineError::Config(format!("unknown divergence `{name}`: use kl, q-l2 or q-l2-all (DQN), kl or wd (SAC), kl (PPO)")))
    }

    pub fn as_str(self) -> &'static str {
        match self {
            DivergenceName::Kl => "kl",
            DivergenceName::QL2 => "q-l2",
            DivergenceName::QL2All => "q-l2-all",
            DivergenceName::Wd => "wd",
        }
    }
}

/// The divergence of a Gaussian meta actor (SAC).
pub fn parse_policy_divergence(name: DivergenceName) -> Result<PolicyDivergence> {
    match name {
        DivergenceName::Kl => Ok(PolicyDivergence::Kl),
        DivergenceName::Wd => Ok(PolicyDivergence::Wd),
        DivergenceName::QL2 | DivergenceName::QL2All => Err(PipelineError::Config(format!(
            "divergence `{}` regresses Q-values of a Q-network meta learner (DQN); a SAC meta learner is an actor: use kl or wd",
            name.as_str()
        ))),
    }
}

/// The divergence of a categorical meta policy (PPO): the forward KL only, the NLL of the stored actions
/// under the policy's softmax (Proposition 1 with the logits as `Q / tau`).
pub fn parse_categorical_divergence(name: DivergenceName) -> Result<PolicyDivergence> {
    match name {
        DivergenceName::Kl => Ok(PolicyDivergence::Kl),
        DivergenceName::Wd => Err(PipelineError::Config(
            "divergence `wd` is the closed-form W2 between Gaussian policies (SAC); a PPO meta learner is categorical: use kl".into(),
        )),
        DivergenceName::QL2 | DivergenceName::QL2All => Err(PipelineError::Config(format!(
            "divergence `{}` regresses Q-values of a Q-network meta learner (DQN); a PPO meta learner has logits, not Q-values: use kl",
            name.as_str()
        ))),
    }
}

/// The divergence of a Q-network meta learner (DQN).
pub fn parse_divergence(name: DivergenceName, tau: f32) -> Result<QDivergence> {
    match name {
        DivergenceName::Kl => Ok(QDivergence::Kl { tau }),
        DivergenceName::QL2 => Ok(QDivergence::QL2),
        DivergenceName::QL2All => Ok(QDivergence::QL2All),
        DivergenceName::Wd => Err(PipelineError::Config(
            "divergence `wd` is the closed-form W2 between Gaussian policies (Proposition 2): it applies to SAC \
             meta learners, not to DQN's softmax policies; use `kl` or `q-l2`"
                .into(),
        )),
    }
}

/// Evaluation of every checkpoint on every task at the end of each task.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct EvalConfig {
    /// Also store (and evaluate at the task's end) a fast checkpoint each time a task's steps reach a
    /// multiple of this, `checkpoints/fast/task=NN/step=SSSSSSS/` (a multiple a warm-up passes is taken as
    /// training starts): the points of the evaluation curves `p_i(t)` within each task (`fame metrics
    /// --curves eval`). Off when absent.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub checkpoint_every: Option<u64>,
    pub episodes: u32,
    pub episode_cap: u32,
    /// Exploration rate during evaluation (0: greedy).
    pub epsilon: f64,
    /// Sample the actions from a categorical policy (PPO) instead of taking its argmax: a PPO policy
    /// early in training is often greedily one action everywhere, which every episode then plays alike.
    #[serde(default, skip_serializing_if = "std::ops::Not::not")]
    pub sample: bool,
}

impl Default for EvalConfig {
    fn default() -> Self {
        EvalConfig { checkpoint_every: None, episodes: 10, episode_cap: 300, epsilon: 0.0, sample: false }
    }
}

/// The most environment steps a task may have: 2^32 - 1, since an episode's frame index and length are
/// stored in 32 bits and no episode outlives its task (the bound also keeps every step index and sum in
/// range; the paper's budgets are 10^6).
pub const MAX_TASK_STEPS: u64 = u32::MAX as u64;

/// The most samples a replay or meta buffer may hold (10^9; the paper's are 10^5 to 10^6).
pub(crate) const MAX_BUFFER: u64 = 1_000_000_000;

/// The largest minibatch (2^20; the paper's are 64 to 256).
pub(crate) const MAX_BATCH: u64 = 1 << 20;

/// The widest hidden layer (2^16; the paper's are 256 to 512).
pub(crate) const MAX_WIDTH: u64 = 1 << 16;

impl RunConfig {
    /// The environment ids of the run's tasks, normalised.
    pub fn task_ids(&self) -> std::result::Result<Vec<String>, String> {
        let mut ids = match &self.sequence {
            SequenceSpec::Named(name) => fame_envs::sequence(name).map_err(|e| format!("sequence: {e}"))?,
            SequenceSpec::Ids(ids) => fame_envs::parse_sequence(ids).map_err(|e| format!("sequence: {e}"))?,
        };
        if let Some(n) = self.tasks {
            if n == 0 || n > ids.len() {
                return Err(format!("tasks = {n}: the sequence has {} tasks", ids.len()));
            }
            ids.truncate(n);
        }
        if ids.len() > fame_storage::manifest::MAX_TASKS {
            return Err(format!(
                "sequence: {} tasks, at most {}: task positions are stored as 16-bit numbers",
                ids.len(),
                fame_storage::manifest::MAX_TASKS
            ));
        }
        // A Meta-World task's goal is hidden from the observation, so it must stay the same for the whole
        // run (training, warm-up, evaluation), fixed by the run's seed as in the paper: without
        // `goal_seed`, every reset seed would draw another goal.
        for id in ids.iter_mut() {
            if id.starts_with("metaworld/") && !id.contains("goal_seed=") {
                let sep = if id.contains('?') { '&' } else { '?' };
                let with_goal = format!("{id}{sep}goal_seed={}", self.seed % (1 << 32));
                *id = fame_envs::check_id(&with_goal).map_err(|e| format!("sequence: {e}"))?;
            }
        }
        Ok(ids)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn defaults_are_the_papers_minatar_setting() {
        let c = RunConfig::parse("sequence = \"minatar-1\"", "t.toml").unwrap();
        assert_eq!(c.method.as_str(), "fame");
        assert_eq!(c.steps_per_task, 500_000);
        assert_eq!(c.task_ids().unwrap().len(), 7);
        assert_eq!((c.meta.last_n, c.meta.capacity, c.warmup.steps, c.warmup.bc_steps), (12_000, 100_000, 600, 50_000));
        assert_eq!(c.learner.dqn().unwrap(), DqnConfig::paper());
        assert_eq!(c.meta.divergence().unwrap(), QDivergence::Kl { tau: 1.0 });
    }

    #[test]
    fn bad_configs_say_what_and_where() {
        let e = RunConfig::parse("sequence = \"minatar-1\"\nsteps_per_tsk = 5", "demo.toml").unwrap_err().to_string();
        assert!(e.contains("demo.toml") && e.contains("steps_per_tsk"), "{e}");
        let e = RunConfig::parse("sequence = \"minatar-99\"", "demo.toml").unwrap_err().to_string();
        assert!(e.contains("minatar-99"), "{e}");
        let e = RunConfig::parse("sequence = [\"minatar/breakout\"]\n[meta]\ndivergence = \"wd\"", "x.toml").unwrap_err().to_string();
        assert!(e.contains("SAC"), "{e}");
        let e = RunConfig::parse("sequence = [\"minatar/breakout\"]\nsteps_per_task = 1000\n[warmup]\nsteps = 400", "x.toml")
            .unwrap_err()
            .to_string();
        assert!(e.contains("no training steps"), "{e}");
        let e = RunConfig::parse("sequence = [\"minatar/breakout\"]\n[learner]\npreset = \"big\"", "x.toml").unwrap_err().to_string();
        assert!(e.contains("learner.preset") && e.contains("big"), "{e}");
        let e = RunConfig::parse("sequence = [\"minatar/breakout\"]\ntasks = 3", "x.toml").unwrap_err().to_string();
        assert!(e.contains("tasks = 3"), "{e}");
        let e = RunConfig::parse("sequence = [\"minatar/breakout\"\n", "x.toml").unwrap_err().to_string();
        assert!(e.contains("x.toml") && e.contains("line"), "{e}");
    }

    #[test]
    fn out_of_range_settings_are_refused_with_the_field() {
        let base = "sequence = [\"minatar/breakout\"]\nsteps_per_task = 10000\n";
        for (extra, want) in [
            ("[learner]\nlr = nan", "learner.lr = NaN"),
            ("[learner]\nlr = -1.0", "learner.lr = -1"),
            ("[learner]\nlr = inf", "learner.lr = inf"),
            ("[learner]\nepsilon = 2.0", "learner.epsilon = 2"),
            ("[learner]\ngamma = 1.5", "learner.gamma"),
            ("[eval]\nepsilon = -0.1", "eval.epsilon"),
            ("[warmup]\nalpha = 1.0", "warmup.alpha"),
            ("[warmup]\nlambda = nan", "warmup.lambda"),
            ("[meta]\nlr_decay = 0.0", "meta.lr_decay"),
            ("[meta]\ntau = 0.0", "meta.tau"),
            ("[learner]\nlr = 1e308", "at most 1"),
            ("[learner]\nreward_scale = 1e300", "learner.reward_scale"),
            ("[learner]\nreplay_capacity = 9223372036854775807", "learner.replay_capacity"),
            ("[learner]\nupdate_every = 9223372036854775807", "learner.update_every"),
            ("[warmup]\nbc_steps = 9223372036854775807", "warmup.bc_steps"),
            ("[meta]\nepochs = 9223372036854775807", "meta.epochs"),
            ("[eval]\nepisodes = 4294967295", "eval.episodes"),
            // 3 x this wraps around u64 to a small number.
            ("[warmup]\nsteps = 6148914691236517206", "leaves no training steps"),
        ] {
            let e = RunConfig::parse(&format!("{base}{extra}"), "r.toml").unwrap_err().to_string();
            assert!(e.contains("r.toml") && e.contains(want), "{extra}: {e}");
        }
        let e = RunConfig::parse("sequence = [\"minatar/breakout\"]\nsteps_per_task = 1000000000000000000", "r.toml").unwrap_err().to_string();
        assert!(e.contains("steps_per_task") && e.contains("at most"), "{e}");
        // One step more than an episode's 32-bit frame count holds (it wrapped silently in a long episode).
        let e = RunConfig::parse("sequence = [\"minatar/breakout\"]\nsteps_per_task = 4294967296", "r.toml").unwrap_err().to_string();
        assert!(e.contains("steps_per_task = 4294967296") && e.contains("32 bits"), "{e}");
        assert!(RunConfig::parse("sequence = [\"minatar/breakout\"]\nsteps_per_task = 4294967295", "r.toml").is_ok());
        // A sequence longer than 16-bit positions hold: 65,536 tasks wrapped to 0 and ran nothing.
        for n in [65_536usize, 65_537] {
            let ids = vec!["\"minatar/breakout\""; n].join(", ");
            let e = RunConfig::parse(&format!("sequence = [{ids}]\nsteps_per_task = 10000"), "r.toml").unwrap_err().to_string();
            assert!(e.contains("r.toml") && e.contains(&format!("{n} tasks, at most 65535")), "{e}");
        }
        let e = RunConfig::parse("name = \"\"\nsequence = [\"minatar/breakout\"]", "r.toml").unwrap_err().to_string();
        assert!(e.contains("name"), "{e}");
        let sac = "sequence = [\"metaworld/reach-v2\"]\nsteps_per_task = 10000\n[learner]\nalgo = \"sac\"\nlr = -0.5";
        assert!(RunConfig::parse(sac, "s.toml").unwrap_err().to_string().contains("learner.lr"));
    }

    #[test]
    fn every_preset_in_configs_parses() {
        let dir = std::path::PathBuf::from(std::env::var("CARGO_MANIFEST_DIR").unwrap_or_else(|_| env!("CARGO_MANIFEST_DIR").into())).join("../configs");
        let mut n = 0;
        for entry in std::fs::read_dir(&dir).unwrap() {
            let path = entry.unwrap().path();
            if path.extension().is_some_and(|e| e == "toml") {
                RunConfig::load(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
                n += 1;
            }
        }
        assert!(n >= 2, "configs/ holds the presets");
        let paper = RunConfig::load(&dir.join("minatar-paper.toml")).unwrap();
        let defaults = RunConfig::parse("sequence = \"minatar-1\"", "defaults").unwrap();
        // Beyond the defaults, the paper preset takes intermediate checkpoints for the evaluation curves.
        assert_eq!(paper.eval.checkpoint_every, Some(50_000));
        let eval = EvalConfig { checkpoint_every: None, ..paper.eval.clone() };
        assert_eq!((paper.learner.dqn().unwrap(), &paper.warmup, &paper.meta, &eval), (defaults.learner.dqn().unwrap(), &defaults.warmup, &defaults.meta, &defaults.eval), "the paper preset spells out the defaults");
    }

    #[test]
    fn metaworld_goals_are_fixed_by_the_run_seed() {
        let c = RunConfig::parse("seed = 7\nsequence = [\"metaworld/reach-v2\", \"metaworld/door-close?goal_seed=3\", \"minatar/breakout\"]\n[learner]\nalgo = \"sac\"", "x.toml").unwrap();
        let ids = c.task_ids().unwrap();
        assert_eq!(ids[0], "metaworld/reach?goal_seed=7");
        assert_eq!(ids[1], "metaworld/door-close?goal_seed=3", "an explicit goal is kept");
        assert_eq!(ids[2], "minatar/breakout");
    }

    #[test]
    fn ppo_configs_and_what_they_refuse() {
        let c = RunConfig::parse(
            "method = \"reset\"\nsequence = [\"gym/CartPole-v1\"]\n[learner]\nalgo = \"ppo\"\npreset = \"cartpole\"\nn_envs = 8\nhidden = 32\nlr = 0.001",
            "p.toml",
        )
        .unwrap();
        let p = c.learner.ppo().unwrap();
        assert_eq!((p.n_envs, p.network.clone(), p.learning_rate), (8, PpoNetwork::Mlp { hidden: vec![32, 32] }, 0.001));
        assert_eq!(c.learner.kind().unwrap(), LearnerSettings::Ppo(p));
        let ppo = |extra: &str| RunConfig::parse(&format!("sequence = \"ale-freeway\"\n{extra}\n[learner]\nalgo = \"ppo\"\n"), "p.toml");
        let fame = ppo("steps_per_task = 1000000\n[warmup]\nsteps = 9600").unwrap();
        assert_eq!(fame.meta.divergence_for(&fame.learner.kind().unwrap()).unwrap(), Divergence::Policy(PolicyDivergence::Kl));
        for (extra, want) in [
            ("method = \"multihead\"", "PPO runs fame, reset, finetune, packnet, progressivenet or componet"),
            ("steps_per_task = 1001", "multiples of 8"),
            ("[warmup]\nsteps = 1203", "multiples of 8"),
            ("[meta]\ndivergence = \"wd\"", "use kl"),
            ("[meta]\ndivergence = \"q-l2\"", "use kl"),
            ("[eval]\nsample = 1", "invalid type"),
        ] {
            let e = ppo(extra).unwrap_err().to_string();
            assert!(e.contains("p.toml") && e.contains(want), "{extra}: {e}");
        }
        let e = RunConfig::parse("method = \"reset\"\nsequence = [\"gym/CartPole-v1\"]\n[learner]\nalgo = \"ppo\"\nepsilon = 0.1", "p.toml")
            .unwrap_err()
            .to_string();
        assert!(e.contains("learner.epsilon is not a setting of `ppo`"), "{e}");
        let e = RunConfig::parse("method = \"reset\"\nsequence = [\"gym/CartPole-v1\"]\n[learner]\nalgo = \"ppo\"\nhidden = 8", "p.toml")
            .unwrap_err()
            .to_string();
        assert!(e.contains("Nature CNN"), "{e}");
        let e = RunConfig::parse("sequence = [\"minatar/breakout\"]\n[eval]\nsample = true", "d.toml").unwrap_err().to_string();
        assert!(e.contains("eval.sample") && e.contains("PPO"), "{e}");
        let e = RunConfig::parse("sequence = [\"minatar/breakout\"]\n[learner]\nn_envs = 4", "d.toml").unwrap_err().to_string();
        assert!(e.contains("learner.n_envs is not a setting of `dqn`"), "{e}");
        // Other runs' stored configs do not change: no `n_envs` key unless set.
        let d = RunConfig::parse("sequence = [\"minatar/breakout\"]", "d.toml").unwrap();
        assert!(serde_json::to_value(&d).unwrap()["learner"].get("n_envs").is_none());
    }

    #[test]
    fn overrides_apply() {
        let c = RunConfig::parse(
            "sequence = [\"minatar/breakout\", \"minatar/freeway\"]\n[learner]\npreset = \"minatar\"\nlr = 0.001\nupdate_every = 4\nepsilon = 0.05",
            "x.toml",
        )
        .unwrap();
        let d = c.learner.dqn().unwrap();
        assert_eq!((d.lr, d.update_every, d.epsilon), (0.001, 4, Epsilon::Constant(0.05)));
        assert_eq!(c.task_ids().unwrap(), vec!["minatar/breakout", "minatar/freeway"]);
    }
}
