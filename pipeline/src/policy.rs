//! Policies as the loop and the evaluators play them: batches of observations in, one action per
//! observation out, whatever the learner (a Q-network's greedy action on byte observations, a SAC
//! actor's deterministic action on float observations, a PPO policy's most likely action, an ONNX model).

use fame_envs::{ActionRef, ObsRef};
use fame_trainers::sac::Actor;

use crate::checkpoints::Policy;
use crate::{PipelineError, Result};

/// An owned observation (or batch of them), in the element type the environment gives.
#[derive(Clone, Debug, PartialEq)]
pub enum ObsBuf {
    U8(Vec<u8>),
    F32(Vec<f32>),
}

impl ObsBuf {
    /// An empty buffer of the same element type as `like`.
    pub fn like(like: ObsRef<'_>) -> Self {
        match like {
            ObsRef::U8(_) => ObsBuf::U8(Vec::new()),
            ObsRef::F32(_) => ObsBuf::F32(Vec::new()),
        }
    }

    pub fn clear(&mut self) {
        match self {
            ObsBuf::U8(v) => v.clear(),
            ObsBuf::F32(v) => v.clear(),
        }
    }

    /// Appends `obs` (of this buffer's element type).
    pub fn extend(&mut self, obs: ObsRef<'_>) {
        match (self, obs) {
            (ObsBuf::U8(v), ObsRef::U8(o)) => v.extend_from_slice(o),
            (ObsBuf::F32(v), ObsRef::F32(o)) => v.extend_from_slice(o),
            (buf, o) => {
                // One environment never changes its observation type; a mixed batch is a bug here.
                unreachable!("observation of another type: {:?} into {:?}", std::mem::discriminant(&o), std::mem::discriminant(buf))
            }
        }
    }

    /// Replaces the contents with `obs`, switching element type if needed.
    pub fn set(&mut self, obs: ObsRef<'_>) {
        if std::mem::discriminant(&ObsBuf::like(obs)) != std::mem::discriminant(self) {
            *self = ObsBuf::like(obs);
        }
        self.clear();
        self.extend(obs);
    }

    pub fn as_ref(&self) -> ObsRef<'_> {
        match self {
            ObsBuf::U8(v) => ObsRef::U8(v),
            ObsBuf::F32(v) => ObsRef::F32(v),
        }
    }
}

/// The actions of a batch: one index per observation, or `dim` values per observation.
#[derive(Clone, Debug, PartialEq)]
pub enum ActionBatch {
    Discrete(Vec<usize>),
    Continuous { dim: usize, values: Vec<f32> },
}

impl ActionBatch {
    pub fn get(&self, i: usize) -> ActionRef<'_> {
        match self {
            ActionBatch::Discrete(a) => ActionRef::Discrete(a[i] as i64),
            ActionBatch::Continuous { dim, values } => ActionRef::Continuous(&values[i * dim..(i + 1) * dim]),
        }
    }
}

/// A policy over batches: `n` observations concatenated in `obs`, their actions written to `out`.
pub trait BatchPolicy {
    fn actions(&mut self, obs: ObsRef<'_>, n: usize, out: &mut ActionBatch) -> Result<()>;

    /// The logits of a categorical policy (`n * A` values row-major), for sampled evaluation; `None` for
    /// policies that have none (Q-networks, Gaussian actors).
    fn logits(&mut self, _obs: ObsRef<'_>, _n: usize) -> Result<Option<Vec<f32>>> {
        Ok(None)
    }
}

fn learner_err(e: candle_core::Error) -> PipelineError {
    PipelineError::Learner(e.to_string())
}

/// The greedy policy of a Q-network in candle (byte observations).
pub struct GreedyQ<'a>(pub &'a fame_trainers::QNet);

impl BatchPolicy for GreedyQ<'_> {
    fn actions(&mut self, obs: ObsRef<'_>, n: usize, out: &mut ActionBatch) -> Result<()> {
        let ObsRef::U8(obs) = obs else {
            return Err(PipelineError::Invalid("a Q-network policy takes byte observations; the task gives floats".into()));
        };
        let greedy = fame_trainers::meta::greedy_actions(self.0, obs, n).map_err(learner_err)?;
        *out = ActionBatch::Discrete(greedy.into_iter().map(|a| a as usize).collect());
        Ok(())
    }
}

/// The deterministic policy `tanh(mean)` of a SAC actor in candle (float observations).
pub struct DeterministicActor<'a>(pub &'a Actor);

impl BatchPolicy for DeterministicActor<'_> {
    fn actions(&mut self, obs: ObsRef<'_>, n: usize, out: &mut ActionBatch) -> Result<()> {
        let ObsRef::F32(obs) = obs else {
            return Err(PipelineError::Invalid("a SAC actor takes float observations; the task gives bytes".into()));
        };
        let values = self.0.deterministic_actions(obs, n).map_err(learner_err)?;
        *out = ActionBatch::Continuous { dim: self.0.spec().act_dim, values };
        Ok(())
    }
}

/// The greedy policy of a PPO network in candle: the argmax of its logits, lowest index on ties (as the
/// ONNX export's `greedy_action`). Byte observations for the Nature CNN, floats for the MLP.
pub struct GreedyCategorical<'a>(pub &'a fame_trainers::ppo::PolicyNet);

impl BatchPolicy for GreedyCategorical<'_> {
    fn logits(&mut self, obs: ObsRef<'_>, n: usize) -> Result<Option<Vec<f32>>> {
        let (logits, _) = self.0.forward(obs, n).map_err(learner_err)?;
        logits.flatten_all().and_then(|l| l.to_vec1()).map(Some).map_err(learner_err)
    }

    fn actions(&mut self, obs: ObsRef<'_>, n: usize, out: &mut ActionBatch) -> Result<()> {
        let logits = self.logits(obs, n)?.expect("a categorical policy has logits");
        let a = self.0.actions();
        let greedy = logits
            .chunks_exact(a)
            .map(|row| row.iter().enumerate().fold(0, |best, (i, &v)| if v > row[best] { i } else { best }))
            .collect();
        *out = ActionBatch::Discrete(greedy);
        Ok(())
    }
}

/// A stored policy played greedily (Q-network, PPO policy) or deterministically (actor).
pub struct Greedy<'a>(pub &'a Policy);

impl BatchPolicy for Greedy<'_> {
    fn actions(&mut self, obs: ObsRef<'_>, n: usize, out: &mut ActionBatch) -> Result<()> {
        match self.0 {
            Policy::Q(q) => GreedyQ(q).actions(obs, n, out),
            Policy::Gaussian(a) => DeterministicActor(a).actions(obs, n, out),
            Policy::Categorical(p) => GreedyCategorical(p).actions(obs, n, out),
        }
    }

    fn logits(&mut self, obs: ObsRef<'_>, n: usize) -> Result<Option<Vec<f32>>> {
        match self.0 {
            Policy::Categorical(p) => GreedyCategorical(p).logits(obs, n),
            _ => Ok(None),
        }
    }
}
