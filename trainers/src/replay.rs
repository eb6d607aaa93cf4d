//! Preallocated replay buffers: [`ReplayBuffer`] for DQN (byte observations, one discrete action) and
//! [`ContinuousReplay`] for SAC (f32 observations and action vectors), both a [`Replay`].
//!
//! Every slot holds `(obs, action, reward, next_obs, terminated)`; DQN's observations are stored as the
//! environment's bytes (MinAtar's 0/1 planes), not as floats: 2 * H * W * C bytes plus 9 bytes per
//! transition (1.4 KB for 10x10x7; 100,000 transitions are 141 MB). All memory is allocated by `new`;
//! `push` and `sample_indices` allocate nothing. When full, the oldest transition is overwritten.

use crate::rng::Rng;

/// A ring of transitions with observations of `O` and actions of `A` (`act_len` values each).
#[derive(Clone, Debug)]
pub struct Replay<O, A> {
    capacity: usize,
    obs_len: usize,
    act_len: usize,
    obs: Vec<O>,
    next_obs: Vec<O>,
    actions: Vec<A>,
    rewards: Vec<f32>,
    terminated: Vec<u8>,
    len: usize,
    pos: usize,
    rng: Rng,
}

/// DQN's buffer: byte observations, one `u32` action per transition.
pub type ReplayBuffer = Replay<u8, u32>;

/// SAC's buffer: `f32` observations and action vectors.
pub type ContinuousReplay = Replay<f32, f32>;

impl<O: Copy + Default, A: Copy + Default> Replay<O, A> {
    /// A buffer of `capacity` transitions of `obs_len`-value observations and `act_len`-value actions;
    /// `seed` fixes the sampling.
    pub fn new(capacity: usize, obs_len: usize, act_len: usize, seed: u64) -> Self {
        assert!(capacity > 0 && obs_len > 0 && act_len > 0, "replay buffer: capacity and lengths must be > 0");
        Replay {
            capacity,
            obs_len,
            act_len,
            obs: vec![O::default(); capacity * obs_len],
            next_obs: vec![O::default(); capacity * obs_len],
            actions: vec![A::default(); capacity * act_len],
            rewards: vec![0.0; capacity],
            terminated: vec![0; capacity],
            len: 0,
            pos: 0,
            rng: Rng::new(seed),
        }
    }

    /// The bytes [`Replay::new`] allocates for these sizes (as a wide number: a mistyped capacity must be
    /// sized before anything is allocated, not wrap).
    pub fn bytes_for(capacity: usize, obs_len: usize, act_len: usize) -> u128 {
        let per = 2 * obs_len as u128 * size_of::<O>() as u128 + act_len as u128 * size_of::<A>() as u128 + 4 + 1;
        capacity as u128 * per
    }

    pub fn capacity(&self) -> usize {
        self.capacity
    }
    pub fn len(&self) -> usize {
        self.len
    }
    pub fn is_empty(&self) -> bool {
        self.len == 0
    }
    pub fn obs_len(&self) -> usize {
        self.obs_len
    }

    /// The slot the next [`Replay::push`] writes (overwriting the oldest transition once full).
    pub fn next_index(&self) -> usize {
        self.pos
    }

    /// Stores one transition (overwriting the oldest when full). `terminated` is the environment's
    /// `terminated` only: a time-limit truncation is stored as not terminated, so that it bootstraps.
    pub fn push(&mut self, obs: &[O], action: &[A], reward: f32, next_obs: &[O], terminated: bool) {
        let (ol, al, i) = (self.obs_len, self.act_len, self.pos);
        assert_eq!(obs.len(), ol, "replay push: observation length");
        assert_eq!(next_obs.len(), ol, "replay push: next observation length");
        assert_eq!(action.len(), al, "replay push: action length");
        self.obs[i * ol..(i + 1) * ol].copy_from_slice(obs);
        self.next_obs[i * ol..(i + 1) * ol].copy_from_slice(next_obs);
        self.actions[i * al..(i + 1) * al].copy_from_slice(action);
        self.rewards[i] = reward;
        self.terminated[i] = terminated as u8;
        self.pos = (self.pos + 1) % self.capacity;
        self.len = (self.len + 1).min(self.capacity);
    }

    /// Forgets every transition (the memory stays allocated). The sampling stream goes on.
    pub fn clear(&mut self) {
        self.len = 0;
        self.pos = 0;
    }

    /// Fills `out` with slot indices drawn uniformly with replacement from the stored transitions.
    pub fn sample_indices(&mut self, out: &mut [usize]) {
        assert!(self.len > 0, "replay sample: the buffer is empty");
        self.rng.fill_below(self.len, out);
    }

    pub fn obs(&self, i: usize) -> &[O] {
        &self.obs[i * self.obs_len..(i + 1) * self.obs_len]
    }
    pub fn next_obs(&self, i: usize) -> &[O] {
        &self.next_obs[i * self.obs_len..(i + 1) * self.obs_len]
    }
    pub fn action(&self, i: usize) -> &[A] {
        &self.actions[i * self.act_len..(i + 1) * self.act_len]
    }
    pub fn reward(&self, i: usize) -> f32 {
        self.rewards[i]
    }
    pub fn terminated(&self, i: usize) -> bool {
        self.terminated[i] != 0
    }

    /// Slot of the `k`-th most recent transition (0 = newest); `k < len`.
    pub fn recent(&self, k: usize) -> usize {
        assert!(k < self.len);
        (self.pos + self.capacity - 1 - k) % self.capacity
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn wraparound_overwrites_the_oldest() {
        let mut rb = ReplayBuffer::new(3, 2, 1, 0);
        for t in 0..5u8 {
            rb.push(&[t, t], &[t as u32], t as f32, &[t + 1, t + 1], t == 4);
        }
        assert_eq!(rb.len(), 3);
        // Slots: 0 <- t=3, 1 <- t=4, 2 <- t=2.
        assert_eq!(rb.obs(0), &[3, 3]);
        assert_eq!(rb.obs(1), &[4, 4]);
        assert_eq!(rb.obs(2), &[2, 2]);
        assert_eq!(rb.next_obs(1), &[5, 5]);
        assert_eq!((rb.action(1), rb.reward(1), rb.terminated(1)), (&[4u32][..], 4.0, true));
        assert!(!rb.terminated(0));
        assert_eq!(rb.recent(0), 1);
        assert_eq!(rb.recent(2), 2);
        let mut idx = [0usize; 300];
        rb.sample_indices(&mut idx);
        let mut seen = [false; 3];
        for &i in &idx {
            seen[i] = true;
        }
        assert_eq!(seen, [true; 3]);
        rb.clear();
        assert!(rb.is_empty());
    }

    #[test]
    fn sampling_is_fixed_by_the_seed_and_only_from_filled_slots() {
        let fill = |seed| {
            let mut rb = ReplayBuffer::new(100, 1, 1, seed);
            for t in 0..10u8 {
                rb.push(&[t], &[0], 0.0, &[t], false);
            }
            let mut idx = [0usize; 64];
            rb.sample_indices(&mut idx);
            idx
        };
        let (a, b, c) = (fill(5), fill(5), fill(6));
        assert_eq!(a, b);
        assert_ne!(a, c);
        assert!(a.iter().all(|&i| i < 10));
    }

    #[test]
    fn vector_actions_round_trip() {
        let mut rb = ContinuousReplay::new(2, 3, 2, 0);
        rb.push(&[0.5, 1.0, 1.5], &[-0.25, 0.75], 2.0, &[1.0, 2.0, 3.0], false);
        assert_eq!((rb.obs(0), rb.action(0), rb.next_obs(0)), (&[0.5, 1.0, 1.5][..], &[-0.25, 0.75][..], &[1.0, 2.0, 3.0][..]));
    }
}
