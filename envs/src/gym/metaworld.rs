//! Meta-World 3.x goal-hidden single tasks, as the FAME paper uses them.
//!
//! `metaworld/<task>` builds `metaworld.ALL_V3_ENVIRONMENTS_GOAL_HIDDEN['<task>-v3-goal-hidden'](seed=g)`:
//! the construction seed `g` fixes the goal and the initial object positions for good (Meta-World draws
//! them once, from numpy's global generator seeded with `g`, and freezes them); the goal part of the
//! observation is zero. Nothing else in an episode is random, so an episode is determined by the goal
//! and the actions.
//!
//! Seeds: `reset(Some(s))` gives the goal of seed `s` (a new instance when the goal seed changes, as if
//! made with `seed=s`), unless the id fixes the goal with `goal_seed=g`, in which case every reset keeps
//! goal `g` and reset seeds change nothing. `reset(None)` starts the next episode with the same goal.
//! A made environment has been reset with `Some(0)`: goal seed 0 (or `goal_seed`). Seeds must be below
//! 2^32 (numpy's legacy seeding).
//!
//! Episodes are cut at 200 steps (`max_steps`, at most the task's own 500); `success` is
//! `info['success']`. Observations are the 39 float64 values converted to `f32`; actions are 4 values
//! in [-1, 1].

use std::sync::{Mutex, TryLockError};

use pyo3::prelude::*;
use pyo3::types::PyDict;

use super::python::{self, python_error};
use super::{GymEnv, Reseed, Seeding};
use crate::{Env, EnvError};

/// The 50 tasks of Meta-World 3.x, without their version suffix.
pub const TASKS: [&str; 50] = [
    "assembly",
    "basketball",
    "bin-picking",
    "box-close",
    "button-press-topdown",
    "button-press-topdown-wall",
    "button-press",
    "button-press-wall",
    "coffee-button",
    "coffee-pull",
    "coffee-push",
    "dial-turn",
    "disassemble",
    "door-close",
    "door-lock",
    "door-open",
    "door-unlock",
    "hand-insert",
    "drawer-close",
    "drawer-open",
    "faucet-open",
    "faucet-close",
    "hammer",
    "handle-press-side",
    "handle-press",
    "handle-pull-side",
    "handle-pull",
    "lever-pull",
    "pick-place-wall",
    "pick-out-of-hole",
    "pick-place",
    "plate-slide",
    "plate-slide-side",
    "plate-slide-back",
    "plate-slide-back-side",
    "peg-insert-side",
    "peg-unplug-side",
    "soccer",
    "stick-push",
    "stick-pull",
    "push",
    "push-wall",
    "push-back",
    "reach",
    "reach-wall",
    "shelf-place",
    "sweep-into",
    "sweep",
    "window-open",
    "window-close",
];

/// The `-v2` tasks the FAME paper names (its three sequences and CW10) and the Meta-World 3.x tasks that
/// replace them. metaworld 3.x ships only `-v3` tasks; each `-v2` task of the paper has a `-v3` twin of
/// the same name (the v3 release reworked rewards and fixed bugs; the tasks are the same).
pub const PAPER_V2_TO_V3: [(&str, &str); 24] = [
    ("button-press-v2", "button-press-v3"),
    ("coffee-button-v2", "coffee-button-v3"),
    ("coffee-push-v2", "coffee-push-v3"),
    ("door-close-v2", "door-close-v3"),
    ("door-lock-v2", "door-lock-v3"),
    ("faucet-close-v2", "faucet-close-v3"),
    ("hammer-v2", "hammer-v3"),
    ("handle-press-side-v2", "handle-press-side-v3"),
    ("handle-pull-side-v2", "handle-pull-side-v3"),
    ("peg-unplug-side-v2", "peg-unplug-side-v3"),
    ("plate-slide-back-side-v2", "plate-slide-back-side-v3"),
    ("plate-slide-back-v2", "plate-slide-back-v3"),
    ("plate-slide-side-v2", "plate-slide-side-v3"),
    ("push-back-v2", "push-back-v3"),
    ("push-v2", "push-v3"),
    ("push-wall-v2", "push-wall-v3"),
    ("reach-v2", "reach-v3"),
    ("reach-wall-v2", "reach-wall-v3"),
    ("shelf-place-v2", "shelf-place-v3"),
    ("soccer-v2", "soccer-v3"),
    ("stick-pull-v2", "stick-pull-v3"),
    ("sweep-into-v2", "sweep-into-v3"),
    ("window-close-v2", "window-close-v3"),
    ("window-open-v2", "window-open-v3"),
];

/// The episode length of the paper (`TimeLimit(200)`).
pub const DEFAULT_MAX_STEPS: u64 = 200;
/// Meta-World's own limit (`max_path_length`); stepping past it raises in Python.
pub const TASK_MAX_STEPS: u64 = 500;

/// The task a name stands for: `button-press`, `button-press-v2` (the paper's name, mapped through
/// [`PAPER_V2_TO_V3`] or, for other tasks, to the `-v3` twin) or `button-press-v3`. Returns the name
/// without suffix.
pub fn task(name: &str) -> Option<&'static str> {
    if let Some((_, v3)) = PAPER_V2_TO_V3.iter().find(|(v2, _)| *v2 == name) {
        return v3.strip_suffix("-v3");
    }
    let base = name
        .strip_suffix("-v3")
        .or_else(|| name.strip_suffix("-v2"))
        .unwrap_or(name);
    TASKS.iter().copied().find(|t| *t == base)
}

/// The options of `metaworld/<task>`.
#[derive(Clone, Debug, PartialEq)]
pub struct MetaWorldConfig {
    /// Fixes the goal whatever the reset seeds; `None`: the goal follows `reset(Some(seed))`.
    pub goal_seed: Option<u64>,
}

const OPTIONS_HELP: &str =
    "valid options are goal_seed=<integer below 2^32> and max_steps=<1..500> \
                            (default 200)";

/// The goal of a Meta-World environment: which seed made the current instance, and how to make another.
pub(crate) struct Goal {
    class: Py<PyAny>,
    current: u64,
    fixed: Option<u64>,
}

impl Reseed for Goal {
    /// A new instance when the goal seed changes.
    fn reseed<'py>(&mut self, py: Python<'py>, id: &str, seed: u64) -> Result<Option<Bound<'py, PyAny>>, EnvError> {
        let wanted = self.fixed.unwrap_or(seed);
        if wanted == self.current {
            return Ok(None);
        }
        let env = construct(py, id, self.class.bind(py), wanted)?;
        self.current = wanted;
        Ok(Some(env))
    }

    /// Meta-World states its episode length as `max_path_length`.
    fn max_episode_steps(&self, env: &Bound<'_, PyAny>) -> Option<u64> {
        env.getattr("max_path_length").and_then(|m| m.extract::<u64>()).ok()
    }
}

fn check_seed(id: &str, option: &str, seed: u64) -> Result<(), EnvError> {
    if seed > u64::from(u32::MAX) {
        return Err(EnvError::BadOption {
            id: id.into(),
            option: option.into(),
            reason: "Meta-World seeds numpy's legacy generator, which takes seeds below 2^32"
                .into(),
        });
    }
    Ok(())
}

/// Held while a Meta-World environment is constructed: construction seeds numpy's *global* generator,
/// draws the goal from it and restores it, and MuJoCo releases the GIL while it loads the model, so two
/// constructions on two threads would draw each other's numbers (another goal than the seed's).
static CONSTRUCTING: Mutex<()> = Mutex::new(());

fn construct<'py>(
    py: Python<'py>,
    id: &str,
    class: &Bound<'py, PyAny>,
    seed: u64,
) -> Result<Bound<'py, PyAny>, EnvError> {
    check_seed(id, &format!("seed {seed}"), seed)?;
    let kwargs = PyDict::new(py);
    kwargs
        .set_item("seed", seed)
        .map_err(|e| python_error(py, id, e))?;
    // Wait for the lock without the GIL, so the thread holding it can take the GIL back.
    let _guard = loop {
        match CONSTRUCTING.try_lock() {
            Ok(guard) => break guard,
            Err(TryLockError::Poisoned(p)) => break p.into_inner(),
            Err(TryLockError::WouldBlock) => {
                py.detach(|| std::thread::sleep(std::time::Duration::from_millis(1)))
            }
        }
    };
    class
        .call((), Some(&kwargs))
        .map_err(|e| python_error(py, id, e))
}

/// Parses the options of `metaworld/<task>?...` (without `max_steps`, which the registry handles).
pub(crate) fn parse_config(id: &str, query: &str) -> Result<MetaWorldConfig, EnvError> {
    let mut config = MetaWorldConfig { goal_seed: None };
    for (key, value) in super::parse_pairs(id, query)? {
        let option = format!("{key}={value}");
        match key {
            "goal_seed" => {
                let seed = value.parse::<u64>().map_err(|_| EnvError::BadOption {
                    id: id.into(),
                    option: option.clone(),
                    reason: "goal_seed must be a non-negative integer".into(),
                })?;
                check_seed(id, &option, seed)?;
                config.goal_seed = Some(seed);
            }
            _ => {
                return Err(EnvError::BadOption {
                    id: id.into(),
                    option,
                    reason: format!("unknown option; {OPTIONS_HELP}"),
                })
            }
        }
    }
    Ok(config)
}

/// The task of `metaworld/<name>`, or an error listing the valid names.
pub(crate) fn resolve_task(id: &str, name: &str) -> Result<&'static str, EnvError> {
    task(name).ok_or_else(|| EnvError::UnknownTask {
        id: id.into(),
        task: name.into(),
        valid: TASKS
            .iter()
            .map(|t| format!("{t} (or {t}-v2, {t}-v3)"))
            .collect(),
    })
}

/// The canonical id of a task with these options (without `max_steps`).
pub(crate) fn canonical_id(task: &str, config: &MetaWorldConfig) -> String {
    match config.goal_seed {
        Some(g) => format!("metaworld/{task}?goal_seed={g}"),
        None => format!("metaworld/{task}"),
    }
}

/// Builds the bridged environment, reset as by `reset(Some(0))`; the registry adds the time limit.
pub(crate) fn make_metaworld(
    id: &str,
    task: &'static str,
    config: &MetaWorldConfig,
) -> Result<Box<dyn Env>, EnvError> {
    let canonical = canonical_id(task, config);
    python::ensure_started()?;
    python::attach(|py| {
        let module = python::import(py, id, "metaworld")?;
        let err = |e: PyErr| python_error(py, id, e);
        let key = format!("{task}-v3-goal-hidden");
        let class = module
            .getattr("ALL_V3_ENVIRONMENTS_GOAL_HIDDEN")
            .and_then(|d| d.get_item(&key))
            .map_err(err)?;
        let seed = config.goal_seed.unwrap_or(0);
        let env = construct(py, id, &class, seed)?;
        let goal = Goal {
            class: class.unbind(),
            current: seed,
            fixed: config.goal_seed,
        };
        Ok(Box::new(GymEnv::new(py, canonical, env, Seeding::Construction(Box::new(goal)))?) as Box<dyn Env>)
    })
}
