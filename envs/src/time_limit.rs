//! A time limit for any [`Env`]: the id option `max_steps=N`.

use crate::{ActionRef, Env, EnvError, ObsRef, Space, Step};

/// Cuts episodes at `max_steps` steps: the step that reaches the limit returns `truncated: true` (also
/// when it terminates), as gymnasium's `TimeLimit` does. Stepping again before a reset is an
/// [`EnvError::EpisodeOver`] and leaves the inner environment untouched (Meta-World, for one, must not be
/// stepped past its own limit). Resetting restarts the count. No allocation per step.
///
/// [`max_episode_steps`](Env::max_episode_steps) reports the smaller of `max_steps` and the inner
/// environment's own limit.
pub struct TimeLimit<E: Env> {
    env: E,
    max_steps: u64,
    elapsed: u64,
    id: String,
}

impl<E: Env> TimeLimit<E> {
    /// Wraps `env`; the id becomes the inner id with `max_steps=N` appended (`?` or `&`), which
    /// [`crate::make`] parses back. `max_steps` must be at least 1.
    pub fn new(env: E, max_steps: u64) -> Result<TimeLimit<E>, EnvError> {
        let id = with_option(env.id(), &format!("max_steps={max_steps}"));
        TimeLimit::with_id(env, max_steps, id)
    }

    /// Wraps `env` under the given canonical id (for ids whose default already includes the limit).
    pub(crate) fn with_id(env: E, max_steps: u64, id: String) -> Result<TimeLimit<E>, EnvError> {
        if max_steps == 0 {
            return Err(EnvError::BadOption {
                id,
                option: "max_steps=0".into(),
                reason: "max_steps must be a positive integer".into(),
            });
        }
        Ok(TimeLimit {
            env,
            max_steps,
            elapsed: 0,
            id,
        })
    }

    pub fn max_steps(&self) -> u64 {
        self.max_steps
    }

    /// Steps since the last reset.
    pub fn elapsed(&self) -> u64 {
        self.elapsed
    }

    pub fn inner(&self) -> &E {
        &self.env
    }

    pub fn into_inner(self) -> E {
        self.env
    }
}

/// `id` with `option` appended after `?` or `&`.
pub(crate) fn with_option(id: &str, option: &str) -> String {
    let sep = if id.contains('?') { '&' } else { '?' };
    format!("{id}{sep}{option}")
}

impl<E: Env> Env for TimeLimit<E> {
    fn id(&self) -> &str {
        &self.id
    }

    fn observation_space(&self) -> &Space {
        self.env.observation_space()
    }

    fn action_space(&self) -> &Space {
        self.env.action_space()
    }

    fn max_episode_steps(&self) -> Option<u64> {
        Some(match self.env.max_episode_steps() {
            Some(inner) => inner.min(self.max_steps),
            None => self.max_steps,
        })
    }

    fn reset(&mut self, seed: Option<u64>) -> Result<(), EnvError> {
        self.env.reset(seed)?;
        self.elapsed = 0;
        Ok(())
    }

    fn observation(&self) -> ObsRef<'_> {
        self.env.observation()
    }

    fn step(&mut self, action: ActionRef<'_>) -> Result<Step, EnvError> {
        if self.elapsed >= self.max_steps {
            return Err(EnvError::EpisodeOver {
                id: self.id.clone(),
                max_steps: self.max_steps,
            });
        }
        let mut step = self.env.step(action)?;
        self.elapsed += 1;
        if self.elapsed >= self.max_steps {
            step.truncated = true;
        }
        Ok(step)
    }
}
