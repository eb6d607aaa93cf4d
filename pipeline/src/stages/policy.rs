//! Policies as the loop and the evaluators play them: batches of observations in, one action per
//! observation out, whatever the learner (a Q-network's greedy action on byte observations, a SAC
//! actor's deterministic action on float observations, a PPO policy's most likely action, an ONNX model).

pub use fame_envs::{ActionBatch, ObsBuf};
use fame_envs::ObsRef;
use fame_trainers::Policy;

use crate::{PipelineError, Result};

/// A policy over batches: `n` observations concatenated in `obs`, their actions written to `out`.
pub trait BatchPolicy {
    fn actions(&mut self, obs: ObsRef<'_>, n: usize, out: &mut ActionBatch) -> Result<()>;

    /// The logits of a categorical policy (`n * A` values row-major), for sampled evaluation; `None` for
    /// policies that have none (Q-networks, Gaussian actors).
    fn logits(&mut self, _obs: ObsRef<'_>, _n: usize) -> Result<Option<Vec<f32>>> {
        Ok(None)
    }
}

/// A stored policy played greedily (Q-network, PPO policy) or deterministically (actor).
pub struct Greedy<'a>(pub &'a dyn Policy);

impl BatchPolicy for Greedy<'_> {
    fn actions(&mut self, obs: ObsRef<'_>, n: usize, out: &mut ActionBatch) -> Result<()> {
        self.0.actions(obs, n, out).map_err(PipelineError::Learner)
    }

    fn logits(&mut self, obs: ObsRef<'_>, n: usize) -> Result<Option<Vec<f32>>> {
        self.0.logits(obs, n).map_err(PipelineError::Learner)
    }
}
