//! A SAC learner's settings, with the paper's preset.

use crate::columns::Composition;

/// Settings of a SAC learner.
#[derive(Clone, Debug, PartialEq)]
pub struct SacConfig {
    /// Width of both hidden layers of the actor and of each critic.
    pub hidden: usize,
    pub batch_size: usize,
    pub replay_capacity: usize,
    /// Behaviour actions are uniform random while the replay buffer holds fewer transitions than this
    /// (so they start again after [`Sac::clear_replay`]); updates start once it holds
    /// `max(batch_size, learning_starts)`.
    pub learning_starts: usize,
    /// One update every this many environment steps (once updates have started).
    pub update_every: u64,
    pub gamma: f32,
    /// Polyak coefficient of the target critics: `target <- tau online + (1 - tau) target` per update.
    pub tau: f32,
    pub actor_lr: f64,
    pub critic_lr: f64,
    pub alpha_lr: f64,
    pub initial_alpha: f64,
    /// Whether the temperature is learned (else it stays `initial_alpha`).
    pub learn_alpha: bool,
    /// Target entropy; `None` is `-|A|`.
    pub target_entropy: Option<f64>,
    pub log_std_min: f32,
    pub log_std_max: f32,
    /// Gain of the orthogonal weight initialisation (PyTorch's `orthogonal_(w, gain)`).
    pub init_gain: f64,
    pub adam_beta1: f64,
    pub adam_beta2: f64,
    pub adam_eps: f64,
    /// Columns of the actor ([`Actor`]; ProgressiveNet's or CompoNet's task position + 1), else 1.
    pub columns: usize,
    /// How the actor's columns compose: ProgressiveNet's laterals or CompoNet's modules.
    pub composition: Composition,
}

impl SacConfig {
    /// The FAME paper's SAC on Meta-World: 2x256 ReLU actor and twin critics, orthogonal init (gain 1)
    /// with zero biases, log-std in [-5, 2], Adam lr 1e-4 for actor, critics and temperature (PyTorch's
    /// Adam defaults otherwise), initial alpha 0.1 learned towards entropy `-|A|`, gamma 0.99, tau 0.005,
    /// batch 256, one update per step, 10,000 random steps first, replay 1,000,000.
    pub fn paper() -> Self {
        SacConfig {
            hidden: 256,
            batch_size: 256,
            replay_capacity: 1_000_000,
            learning_starts: 10_000,
            update_every: 1,
            gamma: 0.99,
            tau: 0.005,
            actor_lr: 1e-4,
            critic_lr: 1e-4,
            alpha_lr: 1e-4,
            initial_alpha: 0.1,
            learn_alpha: true,
            target_entropy: None,
            log_std_min: -5.0,
            log_std_max: 2.0,
            init_gain: 1.0,
            adam_beta1: 0.9,
            adam_beta2: 0.999,
            adam_eps: 1e-8,
            columns: 1,
            composition: Composition::Progressive,
        }
    }

    /// A preset by name: `paper`.
    pub fn preset(name: &str) -> std::result::Result<Self, String> {
        match name {
            "paper" => Ok(Self::paper()),
            other => Err(format!("unknown SAC preset `{other}`: use paper")),
        }
    }

    /// An upper bound on the f32 values the learner's networks hold for `obs` observation and `act` action
    /// values: every actor column (with ProgressiveNet's laterals or CompoNet's module layers) and the twin
    /// critics, each with Adam's two moments and the gradients of the update's two halves, and the critics'
    /// targets. What a run sizes against the machine's memory before it builds one: `hidden` is a config's
    /// to set.
    pub fn network_values(&self, obs: usize, act: usize) -> u128 {
        let (h, o, a, m) = (self.hidden as u128, obs as u128, act as u128, self.columns.max(1) as u128);
        let column = h * (o + 1) + h * (h + 1) + 2 * a * (h + 1);
        let composing = match self.composition {
            // Module k > 0: two internal-policy layers over `[x, obs]`, two queries over the observation, and
            // keys and a value over actions.
            Composition::CompoNet => (m - 1) * ((h + o) * h + h * h + 2 * h + 2 * h * (o + 1) + 3 * (a + 1) * h),
            // Column k: a lateral from each earlier column's `fc1` into its `fc2`.
            Composition::Progressive | Composition::ProgressiveTrunk => m * (m - 1) / 2 * h * h,
        };
        5 * (m * column + composing) + (2 * 5 + 2) * self.critic_values(obs, act)
    }

    /// The f32 values of one critic for `obs` observation and `act` action values.
    pub fn critic_values(&self, obs: usize, act: usize) -> u128 {
        let (h, o, a) = (self.hidden as u128, obs as u128, act as u128);
        h * (o + a + 1) + h * (h + 1) + h + 1
    }
}
