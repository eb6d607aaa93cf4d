//! PPO's rollout storage: `n_steps x n_envs` steps, time-major, observations in their own dtype.

/// `n_steps x n_envs` steps, time-major (index `t * n_envs + e`), observations in their own dtype (u8 images
/// stay bytes). All memory is allocated by `new`.
#[derive(Clone, Debug)]
pub struct Rollout {
    pub(super) n_envs: usize,
    pub(super) n_steps: usize,
    pub(super) obs_len: usize,
    pub(super) obs_u8: Vec<u8>,
    pub(super) obs_f32: Vec<f32>,
    pub(super) actions: Vec<u32>,
    pub(super) log_probs: Vec<f32>,
    pub(super) values: Vec<f32>,
    pub(super) rewards: Vec<f32>,
    pub(super) starts: Vec<bool>,
    pub(super) advantages: Vec<f32>,
    pub(super) returns: Vec<f32>,
    pub(super) steps: usize,
    pub(super) finished: bool,
}

impl Rollout {
    pub fn new(n_envs: usize, n_steps: usize, obs_len: usize, images: bool) -> Self {
        let len = n_envs * n_steps;
        Rollout {
            n_envs,
            n_steps,
            obs_len,
            obs_u8: if images { vec![0; len * obs_len] } else { Vec::new() },
            obs_f32: if images { Vec::new() } else { vec![0.0; len * obs_len] },
            actions: vec![0; len],
            log_probs: vec![0.0; len],
            values: vec![0.0; len],
            rewards: vec![0.0; len],
            starts: vec![false; len],
            advantages: vec![0.0; len],
            returns: vec![0.0; len],
            steps: 0,
            finished: false,
        }
    }
    /// The bytes [`Rollout::new`] allocates for these sizes.
    pub fn bytes_for(n_envs: usize, n_steps: usize, obs_len: usize, images: bool) -> u128 {
        let obs = if images { 1 } else { 4 };
        // Observations, then actions, log-probabilities, values, rewards, advantages, returns and starts.
        n_envs as u128 * n_steps as u128 * (obs_len as u128 * obs + 6 * 4 + 1)
    }

    /// Time steps stored so far (each of `n_envs` environments).
    pub fn steps(&self) -> usize {
        self.steps
    }
    pub fn is_full(&self) -> bool {
        self.steps == self.n_steps
    }
    /// Whether advantages and returns have been computed ([`Ppo::finish_rollout`]).
    pub fn is_finished(&self) -> bool {
        self.finished
    }
    pub fn actions(&self) -> &[u32] {
        &self.actions[..self.steps * self.n_envs]
    }
    pub fn log_probs(&self) -> &[f32] {
        &self.log_probs[..self.steps * self.n_envs]
    }
    pub fn values(&self) -> &[f32] {
        &self.values[..self.steps * self.n_envs]
    }
    pub fn rewards(&self) -> &[f32] {
        &self.rewards[..self.steps * self.n_envs]
    }
    /// Whether each stored observation is the first of an episode.
    pub fn starts(&self) -> &[bool] {
        &self.starts[..self.steps * self.n_envs]
    }
    pub fn advantages(&self) -> &[f32] {
        &self.advantages
    }
    pub fn returns(&self) -> &[f32] {
        &self.returns
    }
    /// Bytes of observation memory.
    pub fn obs_bytes(&self) -> usize {
        self.obs_u8.len() + 4 * self.obs_f32.len()
    }
    pub fn clear(&mut self) {
        self.steps = 0;
        self.finished = false;
    }
}
