//! `fame._native`: the native part of the Python package `fame`, where Python users meet fame's
//! environments in the flow: the same `fame_envs::make(id)` environments that the trainers step during
//! online collection and whose steps the pipeline records into a run directory, stepped from Python.
//!
//! This module is deliberately thin. [`NativeEnv`] owns a `Box<dyn fame_envs::Env>`: native MinAtar, or an
//! environment of the gymnasium bridge (`metaworld/...`, `ale/...`, `gym/...`), which runs in the
//! interpreter that imported this module, with its packages (fame-envs is built with `gymnasium` and
//! without `embed`). It moves plain values across: an integer or a float vector action in; a reward, two
//! flags and the task's success out; the observation (0/1 or 0..255 bytes, or f32 values) copied into a
//! buffer the caller owns (a NumPy array the pure-Python wrapper `fame.envs.FameEnv` preallocates and
//! attaches once), so a step of a native game makes no Rust allocation and no Python allocation beyond its
//! result tuple. Spaces leave as their JSON form (`{"kind":"discrete","n":6}`, ...) for the Python side to
//! turn into gymnasium spaces.
//!
//! Errors of fame-envs become Python exceptions carrying the Rust message: `ValueError` for a bad id, option,
//! action or seed, `ImportError` for a bridged id whose Python package is missing, `RuntimeError` for
//! stepping an episode that its time limit ended (and anything else).

use std::sync::Mutex;

use fame_envs::{ActionRef, Env, EnvError, ObsRef};
use pyo3::buffer::PyUntypedBuffer;
use pyo3::exceptions::{PyImportError, PyRuntimeError, PyValueError};
use pyo3::prelude::*;
use pyo3::types::PyBytes;

fn to_py(error: EnvError) -> PyErr {
    let message = error.to_string();
    match error {
        EnvError::UnknownId { .. }
        | EnvError::UnknownTask { .. }
        | EnvError::NeedsBridge { .. }
        | EnvError::BadOption { .. }
        | EnvError::BadAction { .. }
        | EnvError::UnknownSequence { .. }
        | EnvError::BadSequence { .. } => PyValueError::new_err(message),
        EnvError::MissingPackage { .. } => PyImportError::new_err(message),
        _ => PyRuntimeError::new_err(message),
    }
}

/// A fame environment built from an id, e.g. `minatar/breakout?sticky=0.1&max_steps=300`.
///
/// Made environments are already reset, as by `reset(0)`. Observations are the values of the observation
/// space in C order: one byte each (MinAtar's 0/1 planes, ALE's grey frames) or one f32 each.
#[pyclass(module = "fame._native", name = "NativeEnv")]
struct NativeEnv {
    /// Behind a mutex only because a pyclass must be `Sync`: stepping takes `&mut self` and reaches the
    /// environment through `Mutex::get_mut`, without locking.
    env: Mutex<Box<dyn Env>>,
    id: String,
    observation_space: String,
    action_space: String,
    max_episode_steps: Option<u64>,
    /// Values of an observation, and the bytes of one value (1, or 4 for f32).
    obs_len: usize,
    item_size: usize,
    /// Values of a continuous action; None for a discrete action space.
    action_len: Option<usize>,
    /// The caller's buffer that `step`/`reset` fill, if one is attached.
    out: Option<PyUntypedBuffer>,
}

/// The current observation's values as bytes (f32 values in the machine's byte order, as NumPy's).
fn obs_of(env: &dyn Env) -> &[u8] {
    match env.observation() {
        ObsRef::U8(obs) => obs,
        ObsRef::F32(obs) => {
            // SAFETY: an f32 slice viewed as its bytes: same memory, every byte pattern a valid u8.
            unsafe { std::slice::from_raw_parts(obs.as_ptr().cast::<u8>(), std::mem::size_of_val(obs)) }
        }
    }
}

fn check_buffer(buffer: &PyUntypedBuffer, obs_len: usize, item_size: usize) -> PyResult<()> {
    if buffer.readonly() {
        return Err(PyValueError::new_err("the observation buffer is read-only"));
    }
    let kind = if item_size == 1 { "one-byte items (bool or uint8)" } else { "float32 items" };
    if !buffer.is_c_contiguous() || buffer.item_size() != item_size || buffer.len_bytes() != obs_len * item_size {
        return Err(PyValueError::new_err(format!(
            "the observation buffer must be a C-contiguous buffer of {obs_len} {kind}, \
             got {} bytes of {}-byte items{}",
            buffer.len_bytes(),
            buffer.item_size(),
            if buffer.is_c_contiguous() { "" } else { ", not C-contiguous" }
        )));
    }
    Ok(())
}

/// Copies `obs` into a buffer that [`check_buffer`] accepted for `obs.len()` bytes.
fn write(obs: &[u8], buffer: &PyUntypedBuffer) {
    debug_assert_eq!(obs.len(), buffer.len_bytes());
    // SAFETY: `check_buffer` made sure the buffer is writable, C-contiguous and `obs.len()` bytes long; the
    // exporter keeps its memory alive and unmoved while the view is held; the GIL (held here, as this runs
    // inside a pymethod) serialises access from Python.
    unsafe {
        std::ptr::copy_nonoverlapping(obs.as_ptr(), buffer.buf_ptr().cast::<u8>(), obs.len());
    }
}

impl NativeEnv {
    fn env_mut(&mut self) -> &mut Box<dyn Env> {
        self.env
            .get_mut()
            .unwrap_or_else(|poisoned| poisoned.into_inner())
    }

    fn fill(&mut self) {
        let out = self.out.take();
        if let Some(out) = &out {
            write(obs_of(self.env_mut().as_ref()), out);
        }
        self.out = out;
    }
}

#[pymethods]
impl NativeEnv {
    #[new]
    fn new(id: &str) -> PyResult<Self> {
        let env = fame_envs::make(id).map_err(to_py)?;
        let (obs_len, item_size) = match env.observation() {
            ObsRef::U8(o) => (o.len(), 1),
            ObsRef::F32(o) => (o.len(), 4),
        };
        let action_len = match env.action_space() {
            fame_envs::Space::Discrete { .. } => None,
            fame_envs::Space::Box { shape, .. } => Some(shape.iter().product()),
        };
        Ok(NativeEnv {
            obs_len,
            item_size,
            action_len,
            id: env.id().to_string(),
            observation_space: serde_json::to_string(env.observation_space())
                .expect("spaces serialise"),
            action_space: serde_json::to_string(env.action_space()).expect("spaces serialise"),
            max_episode_steps: env.max_episode_steps(),
            env: Mutex::new(env),
            out: None,
        })
    }

    /// The canonical id: `NativeEnv(env.id)` builds the same environment.
    #[getter]
    fn id(&self) -> &str {
        &self.id
    }

    /// The observation space as JSON, e.g. `{"kind":"box","shape":[10,10,4],"dtype":"bool","low":0,"high":1}`.
    #[getter]
    fn observation_space(&self) -> &str {
        &self.observation_space
    }

    /// The action space as JSON, e.g. `{"kind":"discrete","n":6}`.
    #[getter]
    fn action_space(&self) -> &str {
        &self.action_space
    }

    /// The time limit the environment applies itself (`max_steps=N` of the id), or None.
    #[getter]
    fn max_episode_steps(&self) -> Option<u64> {
        self.max_episode_steps
    }

    /// The number of values of an observation.
    #[getter]
    fn obs_len(&self) -> usize {
        self.obs_len
    }

    /// Attaches a writable C-contiguous buffer of `obs_len` values of the observation's dtype (a NumPy bool
    /// or uint8 array, or float32): every `reset` and `step` then copies the observation into it. The
    /// current observation is written at once. `None` detaches.
    #[pyo3(signature = (buffer))]
    fn attach(&mut self, py: Python<'_>, buffer: Option<&Bound<'_, PyAny>>) -> PyResult<()> {
        let new = match buffer {
            Some(b) => {
                let view = PyUntypedBuffer::get(b)?;
                check_buffer(&view, self.obs_len, self.item_size)?;
                Some(view)
            }
            None => None,
        };
        if let Some(old) = std::mem::replace(&mut self.out, new) {
            old.release(py);
        }
        self.fill();
        Ok(())
    }

    /// Starts an episode: an integer seed restarts the random stream (as MinAtar's `seed(s); reset()`),
    /// None continues it.
    #[pyo3(signature = (seed=None))]
    fn reset(&mut self, seed: Option<u64>) -> PyResult<()> {
        self.env_mut().reset(seed).map_err(to_py)?;
        self.fill();
        Ok(())
    }

    /// One step with an integer action (a discrete action space) or a sequence of floats (a box):
    /// `(reward, terminated, truncated, success)`, `success` None where the task defines none; the
    /// observation goes to the attached buffer, if any.
    fn step(&mut self, action: &Bound<'_, PyAny>) -> PyResult<(f64, bool, bool, Option<bool>)> {
        let step = match self.action_len {
            None => {
                let a: i64 = action.extract().map_err(|_| PyValueError::new_err(format!("{}: a discrete action is an integer, got {action}", self.id)))?;
                self.env_mut().step(ActionRef::Discrete(a))
            }
            Some(n) => {
                let a: Vec<f32> = action.extract().map_err(|_| PyValueError::new_err(format!("{}: a continuous action is a sequence of {n} floats, got {action}", self.id)))?;
                self.env_mut().step(ActionRef::Continuous(&a))
            }
        }
        .map_err(to_py)?;
        self.fill();
        Ok((step.reward, step.terminated, step.truncated, step.success))
    }

    /// The current observation's values as a new `bytes` object (f32 values in the machine's byte order).
    fn observation<'py>(&mut self, py: Python<'py>) -> Bound<'py, PyBytes> {
        PyBytes::new(py, obs_of(self.env_mut().as_ref()))
    }

    /// Copies the current observation into a writable buffer of `obs_len` one-byte items.
    fn observation_into(&mut self, buffer: &Bound<'_, PyAny>) -> PyResult<()> {
        let view = PyUntypedBuffer::get(buffer)?;
        check_buffer(&view, self.obs_len, self.item_size)?;
        write(obs_of(self.env_mut().as_ref()), &view);
        Ok(())
    }

    fn __repr__(&self) -> String {
        format!("NativeEnv({:?})", self.id)
    }
}

/// The canonical form of an id, checking it without building the environment.
#[pyfunction]
fn check_id(id: &str) -> PyResult<String> {
    fame_envs::check_id(id).map_err(to_py)
}

/// The environment ids of a named task sequence of the paper.
#[pyfunction]
fn sequence(name: &str) -> PyResult<Vec<String>> {
    fame_envs::sequence(name).map_err(to_py)
}

/// The names of the paper's task sequences.
#[pyfunction]
fn sequence_names() -> Vec<&'static str> {
    fame_envs::sequence_names()
}

#[pymodule]
fn _native(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_class::<NativeEnv>()?;
    m.add_function(wrap_pyfunction!(check_id, m)?)?;
    m.add_function(wrap_pyfunction!(sequence, m)?)?;
    m.add_function(wrap_pyfunction!(sequence_names, m)?)?;
    m.add("MINATAR_IDS", fame_envs::MINATAR_IDS.to_vec())?;
    Ok(())
}
