//! Environments for fame: the part of the flow that the trainers step during online collection and whose
//! steps the pipeline records into the run directory.
//!
//! Everything crosses the boundary as plain data: spaces are a serialisable [`Space`], observations are
//! borrowed slices ([`ObsRef`]), actions are integers or slices ([`ActionRef`]), and a step is a small
//! [`Step`] value. An [`Env`] keeps its observation in a buffer it owns, so a training loop that calls
//! [`Env::step`] and reads [`Env::observation`] allocates nothing per step.
//!
//! Environments are named by ids such as `minatar/breakout?sticky=0.1&actions=minimal`,
//! `metaworld/button-press`, `ale/SpaceInvaders?mode=3` or `gym/CartPole-v1`; [`make`] builds one, and
//! every id takes `max_steps=N` ([`TimeLimit`]). The native MinAtar games ([`minatar`]) reproduce the
//! Python `minatar` 1.0.15 package step for step; Meta-World, ALE and any gymnasium environment run in
//! the project's Python environment through the gymnasium bridge ([`gym`], feature `gymnasium`, on by
//! default). [`sequences`] names the paper's task sequences. ([`machine`] describes the CPU every
//! benchmark ran on.)

mod batch;
mod child;
mod error;
pub mod machine;
#[cfg(feature = "gymnasium")]
pub mod gym;
pub mod minatar;
mod registry;
pub mod sequences;
mod space;
mod time_limit;

pub use batch::{ActionBatch, ObsBuf};
pub use child::child_command;
pub use error::EnvError;
pub use registry::{make, MINATAR_IDS};
pub use sequences::{check_id, parse_sequence, sequence, sequence_names};
pub use space::{Bound, Dtype, Space};
pub use time_limit::TimeLimit;

/// The current observation, borrowed from the environment, flattened in C order of the observation
/// space's shape. Boolean observations are bytes holding 0 or 1.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum ObsRef<'a> {
    U8(&'a [u8]),
    F32(&'a [f32]),
}

impl<'a> ObsRef<'a> {
    /// The number of elements.
    pub fn len(self) -> usize {
        match self {
            ObsRef::U8(o) => o.len(),
            ObsRef::F32(o) => o.len(),
        }
    }

    pub fn is_empty(self) -> bool {
        self.len() == 0
    }

    /// The `i`-th of `n` equal observations of a batch.
    pub fn row(self, i: usize, n: usize) -> ObsRef<'a> {
        let l = self.len() / n;
        match self {
            ObsRef::U8(o) => ObsRef::U8(&o[i * l..(i + 1) * l]),
            ObsRef::F32(o) => ObsRef::F32(&o[i * l..(i + 1) * l]),
        }
    }
}

/// An action: an index into a discrete action space, or a vector for a box action space.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum ActionRef<'a> {
    Discrete(i64),
    Continuous(&'a [f32]),
}

/// What one step produced.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Step {
    pub reward: f64,
    /// The episode ended by the rules of the task (gymnasium's `terminated`).
    pub terminated: bool,
    /// The episode was cut short by a time limit (gymnasium's `truncated`).
    pub truncated: bool,
    /// Whether the task counts as solved at this step, for tasks that define success.
    pub success: Option<bool>,
}

/// An environment that a training loop steps.
///
/// A freshly made environment is already reset, as by `reset(Some(0))`, so its first observation is
/// defined and a run is reproducible even when the caller never seeds it.
pub trait Env: Send {
    /// The canonical id: passing it to [`make`] builds an identical environment.
    fn id(&self) -> &str;
    fn observation_space(&self) -> &Space;
    fn action_space(&self) -> &Space;
    /// The time limit after which the environment itself truncates an episode, if it has one.
    fn max_episode_steps(&self) -> Option<u64>;
    /// Starts a new episode. `Some(seed)` restarts the random stream from that seed; `None` continues it.
    fn reset(&mut self, seed: Option<u64>) -> Result<(), EnvError>;
    /// The observation after the last reset or step.
    fn observation(&self) -> ObsRef<'_>;
    fn step(&mut self, action: ActionRef<'_>) -> Result<Step, EnvError>;
}

/// A boxed environment is an environment, so wrappers such as [`TimeLimit`] take `Box<dyn Env>`.
impl<E: Env + ?Sized> Env for Box<E> {
    fn id(&self) -> &str {
        (**self).id()
    }
    fn observation_space(&self) -> &Space {
        (**self).observation_space()
    }
    fn action_space(&self) -> &Space {
        (**self).action_space()
    }
    fn max_episode_steps(&self) -> Option<u64> {
        (**self).max_episode_steps()
    }
    fn reset(&mut self, seed: Option<u64>) -> Result<(), EnvError> {
        (**self).reset(seed)
    }
    fn observation(&self) -> ObsRef<'_> {
        (**self).observation()
    }
    fn step(&mut self, action: ActionRef<'_>) -> Result<Step, EnvError> {
        (**self).step(action)
    }
}
