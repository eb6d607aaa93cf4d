//! A PPO learner's settings: its network family and the hyperparameters, with the paper's and CleanRL's
//! CartPole presets.

use crate::columns::Composition;

/// The network family of a PPO learner.
#[derive(Clone, Debug, PartialEq)]
pub enum PpoNetwork {
    /// The Nature DQN CNN with a shared trunk, for u8 image observations `(C, H, W)` (divided by 255 inside).
    NatureCnn,
    /// Separate actor and critic MLPs with tanh after every hidden layer, for f32 vector observations.
    Mlp { hidden: Vec<usize> },
}

/// Settings of a PPO learner.
#[derive(Clone, Debug, PartialEq)]
pub struct PpoConfig {
    pub network: PpoNetwork,
    pub learning_rate: f64,
    /// Anneal the learning rate linearly to 0 over [`PpoConfig::total_updates`].
    pub anneal_lr: bool,
    pub adam_eps: f64,
    pub n_envs: usize,
    pub n_steps: usize,
    pub n_minibatches: usize,
    pub update_epochs: usize,
    /// Policy ratio clip `c`.
    pub clip_coef: f32,
    /// Value clip `c_v` (CleanRL's `clip_vloss` uses `clip_coef`); `None`: unclipped `0.5 (V - R)^2`.
    pub value_clip: Option<f32>,
    pub ent_coef: f32,
    pub vf_coef: f32,
    pub max_grad_norm: f64,
    pub gamma: f32,
    pub gae_lambda: f32,
    /// Normalise advantages per minibatch.
    pub norm_adv: bool,
    /// Environment steps of the whole run (all envs together): fixes the annealing horizon.
    pub total_steps: u64,
    /// Columns of a progressive network ([`PolicyNet::progressive`]; the ProgressiveNet baseline's task
    /// position + 1) or modules of a CompoNet, else 1.
    pub columns: usize,
    /// How the columns compose: ProgressiveNet's laterals (one column: the plain network) or CompoNet's
    /// modules.
    pub composition: Composition,
    /// With optimiser masks (PackNet's held weights): clip the gradient norm over every gradient and mask
    /// after, so the held weights' gradients count in the norm, as CompoNet's Atari PackNet
    /// (`clip_grad_norm_` then the mask); `false`: mask first, the norm over what trains.
    pub clip_before_masks: bool,
}

impl PpoConfig {
    /// An upper bound on the f32 values the learner's networks hold for `obs` observation values and `act`
    /// actions, for the MLP (the Nature CNN's widths are fixed, and its frames the environment's): every
    /// column's actor and critic trunks and heads, with a progressive network's laterals, each with Adam's
    /// two moments and two gradients (the update's halves). None for the CNN.
    pub fn network_values(&self, obs: usize, act: usize) -> Option<u128> {
        let PpoNetwork::Mlp { hidden } = &self.network else { return None };
        let mut column: u128 = 0;
        let mut inputs = obs as u128;
        for &width in hidden {
            column += 2 * (width as u128) * (inputs + 1);
            inputs = width as u128;
        }
        column += (act as u128 + 1) * (inputs + 1);
        let (m, d, a) = (self.columns.max(1) as u128, inputs, act as u128);
        let composing = match self.composition {
            // Every module's internal policy; module k > 0's over `[x, h]`, two queries, and keys and a value
            // over actions.
            Composition::CompoNet => m * d * (d + 1) + (m - 1) * (4 * d * (d + 2) + 3 * (a + 1) * d),
            // Column k's laterals from each earlier column are bounded by a column each.
            Composition::Progressive | Composition::ProgressiveTrunk => m * (m - 1) / 2 * column,
        };
        Some(5 * (m * column + composing))
    }

    /// The FAME paper's Atari PPO (CleanRL `ppo_atari.py`): Nature CNN, lr 2.5e-4 annealed to 0, Adam eps
    /// 1e-5, 8 envs x 128 steps, 4 minibatches, 4 epochs, clip 0.1 (value too), entropy 0.01, value coef
    /// 0.5, grad norm 0.5, gamma 0.99, lambda 0.95, 1M steps per task.
    pub fn paper() -> Self {
        PpoConfig {
            network: PpoNetwork::NatureCnn,
            learning_rate: 2.5e-4,
            anneal_lr: true,
            adam_eps: 1e-5,
            n_envs: 8,
            n_steps: 128,
            n_minibatches: 4,
            update_epochs: 4,
            clip_coef: 0.1,
            value_clip: Some(0.1),
            ent_coef: 0.01,
            vf_coef: 0.5,
            max_grad_norm: 0.5,
            gamma: 0.99,
            gae_lambda: 0.95,
            norm_adv: true,
            total_steps: 1_000_000,
            columns: 1,
            composition: Composition::Progressive,
            clip_before_masks: false,
        }
    }

    /// CleanRL's `ppo.py` CartPole settings: 2x64 tanh MLPs, lr 2.5e-4 annealed, 4 envs x 128 steps, clip
    /// 0.2 (value too), entropy 0.01, 4 minibatches, 4 epochs, 500k steps; the rest as [`PpoConfig::paper`].
    pub fn cartpole() -> Self {
        PpoConfig {
            network: PpoNetwork::Mlp { hidden: vec![64, 64] },
            n_envs: 4,
            clip_coef: 0.2,
            value_clip: Some(0.2),
            total_steps: 500_000,
            ..Self::paper()
        }
    }

    /// A preset by name: `paper` or `cartpole`.
    pub fn preset(name: &str) -> std::result::Result<Self, String> {
        match name {
            "paper" => Ok(Self::paper()),
            "cartpole" => Ok(Self::cartpole()),
            other => Err(format!("unknown PPO preset `{other}`: use paper or cartpole")),
        }
    }

    pub fn batch_size(&self) -> usize {
        self.n_envs * self.n_steps
    }

    pub fn minibatch_size(&self) -> usize {
        self.batch_size() / self.n_minibatches
    }

    /// Updates of the whole run, `total_steps / batch_size` (at least 1).
    pub fn total_updates(&self) -> u64 {
        (self.total_steps / self.batch_size() as u64).max(1)
    }

    pub(crate) fn validate(&self) -> std::result::Result<(), String> {
        if self.n_envs == 0 || self.n_steps == 0 || self.n_minibatches == 0 || self.update_epochs == 0 {
            return Err("PpoConfig: n_envs, n_steps, n_minibatches and update_epochs must be > 0".into());
        }
        if !self.batch_size().is_multiple_of(self.n_minibatches) {
            return Err(format!(
                "PpoConfig: batch n_envs * n_steps = {} is not a multiple of n_minibatches = {}",
                self.batch_size(),
                self.n_minibatches
            ));
        }
        if let PpoNetwork::Mlp { hidden } = &self.network {
            if hidden.is_empty() || hidden.contains(&0) {
                return Err(format!("PpoConfig: MLP hidden sizes {hidden:?} must be non-empty and > 0"));
            }
        }
        Ok(())
    }
}
