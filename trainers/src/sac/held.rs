//! A CompoNet actor's held modules' means `Phi` `(k, A)` of each replay slot's observation and next
//! observation. They depend on the held modules' frozen parameters and the observation alone, so
//! [`crate::Sac`] makes them once per slot rather than at every update: when a batch first samples the slot
//! (a batch's misses in one pass), kept for one fingerprint of the held parameters (any load of them empties
//! the cache, [`held_fingerprint`]), dropped when the replay writes the slot again ([`HeldMeans::forget`]).
//! Memory: `8 k A` bytes a slot, zeroed pages touched only as slots are first sampled.

use crate::linalg::grow;
use crate::replay::ContinuousReplay;

use super::grad::{held_fingerprint, ActorTape, CompoLayers};

#[derive(Default)]
pub(crate) struct HeldMeans {
    fingerprint: Option<u64>,
    /// Values a slot holds for one observation: `k * A`.
    row: usize,
    obs: Vec<f32>,
    next: Vec<f32>,
    valid: Vec<bool>,
    /// The last batch's rows of them, of its observations and of its next observations.
    pub obs_b: Vec<f32>,
    pub next_b: Vec<f32>,
}

impl HeldMeans {
    /// Values per sample in [`HeldMeans::obs_b`] and [`HeldMeans::next_b`].
    pub(crate) fn row(&self) -> usize {
        self.row
    }

    /// Drops slot `i`'s entry (the replay writes it again).
    pub(crate) fn forget(&mut self, i: usize) {
        if let Some(v) = self.valid.get_mut(i) {
            *v = false;
        }
    }

    /// Whether any slot holds an entry.
    #[cfg(test)]
    pub(crate) fn holds_any(&self) -> bool {
        self.valid.iter().any(|&v| v)
    }

    /// The means of the replay slots `idx` into [`HeldMeans::obs_b`] and [`HeldMeans::next_b`], made with
    /// `tape` for the slots not held yet, under the held modules `c` of an actor with `act_dim` actions.
    pub(crate) fn gather(&mut self, c: &CompoLayers<'_>, act_dim: usize, replay: &ContinuousReplay, idx: &[usize], tape: &mut ActorTape) {
        let (row, capacity, od) = ((1 + c.held.len()) * act_dim, replay.capacity(), replay.obs_len());
        let fingerprint = held_fingerprint(c);
        if self.fingerprint != Some(fingerprint) || self.row != row || self.valid.len() != capacity {
            (self.fingerprint, self.row) = (Some(fingerprint), row);
            (self.obs, self.next, self.valid) = (vec![0.0; capacity * row], vec![0.0; capacity * row], vec![false; capacity]);
        }
        let mut missing: Vec<usize> = idx.iter().copied().filter(|&i| !self.valid[i]).collect();
        missing.sort_unstable();
        missing.dedup();
        if !missing.is_empty() {
            let m = missing.len();
            // The slots' observations, then their next observations, in one pass.
            let mut obs = Vec::with_capacity(2 * m * od);
            missing.iter().for_each(|&i| obs.extend_from_slice(replay.obs(i)));
            missing.iter().for_each(|&i| obs.extend_from_slice(replay.next_obs(i)));
            let mut phi = vec![0f32; 2 * m * row];
            tape.held_phi(c, &obs, 2 * m, &mut phi);
            for (j, &i) in missing.iter().enumerate() {
                self.obs[i * row..(i + 1) * row].copy_from_slice(&phi[j * row..(j + 1) * row]);
                self.next[i * row..(i + 1) * row].copy_from_slice(&phi[(m + j) * row..(m + j + 1) * row]);
                self.valid[i] = true;
            }
        }
        let b = idx.len();
        grow(&mut self.obs_b, b * row);
        grow(&mut self.next_b, b * row);
        for (k, &i) in idx.iter().enumerate() {
            self.obs_b[k * row..(k + 1) * row].copy_from_slice(&self.obs[i * row..(i + 1) * row]);
            self.next_b[k * row..(k + 1) * row].copy_from_slice(&self.next[i * row..(i + 1) * row]);
        }
    }
}
