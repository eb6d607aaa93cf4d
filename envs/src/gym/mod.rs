//! The gymnasium bridge: environments of the project's Python environment, embedded through pyo3.
//!
//! - `gym/<gymnasium id>?key=value&...`: `gymnasium.make(id, key=value, ...)`, any registered id;
//! - `metaworld/<task>`: a Meta-World 3.x goal-hidden single task ([`metaworld`]);
//! - `ale/<Game>?mode=M`: an Atari game of ALE with the standard preprocessing ([`ale`]).
//!
//! Spaces are mapped to [`Space`]: `Discrete(n, start)` to `Discrete { n }` (the bridge adds `start`),
//! `Box` of `bool` and `uint8` to those dtypes, every other `Box` (float64, float32, integers) to `f32`
//! with its observations converted to `f32`. A `Discrete` observation is one `f32` holding the index.
//! The Python interpreter is embedded once per process ([`python`]); every call takes the GIL for the
//! time of the call only.

pub mod ale;
mod buffer;
pub mod metaworld;
pub mod python;

use pyo3::intern;
use pyo3::prelude::*;
use pyo3::types::{PyDict, PyTuple};

use crate::{ActionRef, Bound as Limit, Dtype, Env, EnvError, ObsRef, Space, Step};
use buffer::{Elem, View};
use python::python_error;

/// The observation buffer of a bridged environment.
pub(crate) enum ObsBuf {
    U8(Box<[u8]>),
    F32(Box<[f32]>),
}

impl ObsBuf {
    fn for_space(space: &Space) -> ObsBuf {
        match space {
            Space::Discrete { .. } => ObsBuf::F32(vec![0.0; 1].into()),
            Space::Box { shape, dtype, .. } => {
                let n = shape.iter().product();
                match dtype {
                    Dtype::Bool | Dtype::U8 => ObsBuf::U8(vec![0; n].into()),
                    Dtype::F32 => ObsBuf::F32(vec![0.0; n].into()),
                }
            }
        }
    }

    pub(crate) fn as_ref(&self) -> ObsRef<'_> {
        match self {
            ObsBuf::U8(b) => ObsRef::U8(b),
            ObsBuf::F32(b) => ObsRef::F32(b),
        }
    }

    /// Copies a Python observation (an array, or an integer for a discrete space) into the buffer.
    fn fill(&mut self, obs: &Bound<'_, PyAny>) -> PyResult<()> {
        let view = match View::get(obs, false) {
            Ok(view) => view,
            Err(_)
                if obs.hasattr(intern!(obs.py(), "__index__"))?
                    || obs.is_instance_of::<pyo3::types::PyFloat>() =>
            {
                let value: f64 = obs.extract()?;
                match self {
                    ObsBuf::F32(b) if b.len() == 1 => b[0] = value as f32,
                    ObsBuf::U8(b) if b.len() == 1 => b[0] = value as u8,
                    _ => {
                        return Err(pyo3::exceptions::PyValueError::new_err(format!(
                            "a scalar observation {value} for a space of {} elements",
                            self.len()
                        )))
                    }
                }
                return Ok(());
            }
            Err(_) => {
                // Not contiguous, or not an array: let numpy make it one (once).
                let array = obs
                    .py()
                    .import(intern!(obs.py(), "numpy"))?
                    .call_method1(intern!(obs.py(), "ascontiguousarray"), (obs,))?;
                return self.fill_from(&View::get(&array, false)?);
            }
        };
        self.fill_from(&view)
    }

    fn fill_from(&mut self, view: &View<'_>) -> PyResult<()> {
        let elem = view.elem().ok_or_else(|| {
            pyo3::exceptions::PyTypeError::new_err(format!(
                "observation of element format `{}`, which fame cannot read",
                view.format()
            ))
        })?;
        if view.len() != self.len() {
            return Err(pyo3::exceptions::PyValueError::new_err(format!(
                "observation of {} elements, but the observation space has {}",
                view.len(),
                self.len()
            )));
        }
        match self {
            ObsBuf::U8(b) => {
                if !matches!(elem, Elem::U8 | Elem::Bool) {
                    return Err(pyo3::exceptions::PyTypeError::new_err(format!(
                        "observation of element type {elem:?} for a byte space"
                    )));
                }
                view.read_u8(elem, b)
            }
            ObsBuf::F32(b) => view.read_f32(elem, b),
        }
        Ok(())
    }

    fn len(&self) -> usize {
        match self {
            ObsBuf::U8(b) => b.len(),
            ObsBuf::F32(b) => b.len(),
        }
    }
}

/// How actions are handed to Python.
enum ActionKind {
    Discrete {
        n: u64,
        start: i64,
    },
    /// A numpy array of the action space's dtype, filled and copied for every step (the copy is what
    /// the environment receives, so it may keep it).
    Box {
        array: Py<PyAny>,
        len: usize,
        f64: bool,
    },
}

impl ActionKind {
    fn to_python<'py>(
        &self,
        py: Python<'py>,
        id: &str,
        space: &Space,
        action: ActionRef<'_>,
    ) -> Result<Bound<'py, PyAny>, EnvError> {
        let bad = || EnvError::BadAction {
            id: id.into(),
            action: format!("{action:?}"),
            space: Box::new(space.clone()),
        };
        match (self, action) {
            (ActionKind::Discrete { n, start }, ActionRef::Discrete(a)) => {
                if a < 0 || a as u64 >= *n {
                    return Err(bad());
                }
                Ok((a + start).into_pyobject(py).unwrap().into_any())
            }
            (ActionKind::Box { array, len, f64 }, ActionRef::Continuous(v)) => {
                if v.len() != *len {
                    return Err(bad());
                }
                let array = array.bind(py);
                {
                    let mut view = View::get(array, true).map_err(|e| python_error(py, id, e))?;
                    let bytes = view.bytes_mut();
                    if *f64 {
                        for (c, &x) in bytes.chunks_exact_mut(8).zip(v) {
                            c.copy_from_slice(&f64::from(x).to_ne_bytes());
                        }
                    } else {
                        for (c, &x) in bytes.chunks_exact_mut(4).zip(v) {
                            c.copy_from_slice(&x.to_ne_bytes());
                        }
                    }
                }
                array
                    .call_method0(intern!(py, "copy"))
                    .map_err(|e| python_error(py, id, e))
            }
            _ => Err(bad()),
        }
    }
}

/// Maps a gymnasium space to a [`Space`]; for action spaces also says how actions are passed.
fn map_space(
    py: Python<'_>,
    id: &str,
    which: &'static str,
    space: &Bound<'_, PyAny>,
) -> Result<(Space, Option<ActionKind>), EnvError> {
    let err = |e: PyErr| python_error(py, id, e);
    let unsupported = || EnvError::UnsupportedSpace {
        id: id.into(),
        which,
        space: space
            .str()
            .map(|s| s.to_string())
            .unwrap_or_else(|_| "?".into()),
    };
    let kind: String = space
        .get_type()
        .name()
        .map_err(err)?
        .extract()
        .map_err(err)?;
    match kind.as_str() {
        "Discrete" => {
            let n: u64 = space.getattr("n").map_err(err)?.extract().map_err(err)?;
            let start: i64 = space
                .getattr("start")
                .map_err(err)?
                .extract()
                .map_err(err)?;
            Ok((
                Space::Discrete { n },
                Some(ActionKind::Discrete { n, start }),
            ))
        }
        "Box" => {
            let shape: Vec<usize> = space
                .getattr("shape")
                .map_err(err)?
                .extract()
                .map_err(err)?;
            let dtype: String = space
                .getattr("dtype")
                .and_then(|d| d.getattr("name"))
                .and_then(|n| n.extract())
                .map_err(err)?;
            let dtype = match dtype.as_str() {
                "bool" => Dtype::Bool,
                "uint8" => Dtype::U8,
                "float32" | "float64" | "float16" | "int8" | "int16" | "int32" | "int64"
                | "uint16" | "uint32" | "uint64" => Dtype::F32,
                _ => return Err(unsupported()),
            };
            let limit = |name: &str| -> Result<Limit, EnvError> {
                let values: Vec<f64> = space
                    .getattr(name)
                    .and_then(|a| a.call_method1("astype", ("float64",)))
                    .and_then(|a| a.call_method0("ravel"))
                    .and_then(|a| a.call_method0("tolist"))
                    .and_then(|l| l.extract())
                    .map_err(err)?;
                let values: Vec<f32> = values.into_iter().map(|v| v as f32).collect();
                Ok(match values.first() {
                    Some(&first)
                        if values
                            .iter()
                            .all(|&v| v == first || (v.is_nan() && first.is_nan())) =>
                    {
                        Limit::Scalar(first)
                    }
                    None => Limit::Scalar(0.0),
                    _ => Limit::PerElement(values),
                })
            };
            let (low, high) = (limit("low")?, limit("high")?);
            let action = if which == "action" {
                if !matches!(dtype, Dtype::F32) || shape.len() != 1 {
                    return Err(unsupported());
                }
                let np_dtype: String = space
                    .getattr("dtype")
                    .and_then(|d| d.getattr("name"))
                    .and_then(|n| n.extract())
                    .map_err(err)?;
                let f64 = match np_dtype.as_str() {
                    "float32" => false,
                    "float64" => true,
                    _ => return Err(unsupported()),
                };
                let array = py
                    .import("numpy")
                    .and_then(|np| np.call_method1("zeros", (shape[0], np_dtype.as_str())))
                    .map_err(err)?;
                Some(ActionKind::Box {
                    array: array.unbind(),
                    len: shape[0],
                    f64,
                })
            } else {
                None
            };
            Ok((
                Space::Box {
                    shape,
                    dtype,
                    low,
                    high,
                },
                action,
            ))
        }
        _ => Err(unsupported()),
    }
}

/// How `reset(Some(seed))` reaches the Python environment.
pub(crate) enum Seeding {
    /// `env.reset(seed=seed)`.
    Gymnasium,
    /// The seed fixes the environment at construction (Meta-World's goal): a new seed may need a new
    /// instance.
    Construction(Box<dyn Reseed>),
}

/// An environment family whose construction takes the seed ([`Seeding::Construction`]; Meta-World's
/// `metaworld::Goal`).
pub(crate) trait Reseed: Send {
    /// For `reset(Some(seed))`: a new instance when the seed changes what construction fixed, else `None`.
    fn reseed<'py>(&mut self, py: Python<'py>, id: &str, seed: u64) -> Result<Option<Bound<'py, PyAny>>, EnvError>;
    /// The episode length an instance states (`None`: none).
    fn max_episode_steps(&self, env: &Bound<'_, PyAny>) -> Option<u64>;
}

/// A gymnasium-style Python environment (`reset() -> (obs, info)`, `step(a) -> (obs, reward,
/// terminated, truncated, info)`).
pub(crate) struct GymEnv {
    id: String,
    env: Py<PyAny>,
    step_fn: Py<PyAny>,
    reset_fn: Py<PyAny>,
    observation_space: Space,
    action_space: Space,
    action: ActionKind,
    obs: ObsBuf,
    max_episode_steps: Option<u64>,
    seeding: Seeding,
}

impl GymEnv {
    /// Wraps a constructed Python environment and resets it as by `reset(Some(0))`.
    fn new(
        py: Python<'_>,
        id: String,
        env: Bound<'_, PyAny>,
        seeding: Seeding,
    ) -> Result<GymEnv, EnvError> {
        let err = |e: PyErr| python_error(py, &id, e);
        let (observation_space, _) = map_space(
            py,
            &id,
            "observation",
            &env.getattr("observation_space").map_err(err)?,
        )?;
        let (action_space, action) = map_space(
            py,
            &id,
            "action",
            &env.getattr("action_space").map_err(err)?,
        )?;
        let max_episode_steps = match &seeding {
            Seeding::Construction(family) => family.max_episode_steps(&env),
            Seeding::Gymnasium => env
                .getattr("spec")
                .ok()
                .filter(|s| !s.is_none())
                .and_then(|s| s.getattr("max_episode_steps").ok())
                .and_then(|m| m.extract::<Option<u64>>().ok())
                .flatten(),
        };
        let mut gym = GymEnv {
            step_fn: env.getattr("step").map_err(err)?.unbind(),
            reset_fn: env.getattr("reset").map_err(err)?.unbind(),
            env: env.unbind(),
            obs: ObsBuf::for_space(&observation_space),
            observation_space,
            action_space,
            action: action.expect("an action space maps to an action kind"),
            max_episode_steps,
            seeding,
            id,
        };
        gym.reset_with(py, Some(0))?;
        Ok(gym)
    }

    fn reset_with(&mut self, py: Python<'_>, seed: Option<u64>) -> Result<(), EnvError> {
        let id = &self.id;
        let err = |e: PyErr| python_error(py, id, e);
        let out = match (&mut self.seeding, seed) {
            (Seeding::Gymnasium, Some(seed)) => {
                let kwargs = PyDict::new(py);
                kwargs.set_item("seed", seed).map_err(err)?;
                self.reset_fn.call(py, (), Some(&kwargs)).map_err(err)?
            }
            (Seeding::Construction(goal), Some(seed)) => {
                if let Some(env) = goal.reseed(py, id, seed)? {
                    self.step_fn = env.getattr("step").map_err(err)?.unbind();
                    self.reset_fn = env.getattr("reset").map_err(err)?.unbind();
                    self.env = env.unbind();
                }
                self.reset_fn.call0(py).map_err(err)?
            }
            (_, None) => self.reset_fn.call0(py).map_err(err)?,
        };
        let out = out.bind(py);
        let obs = out
            .cast::<PyTuple>()
            .map_err(|e| err(e.into()))
            .and_then(|t| t.get_item(0).map_err(err))?;
        self.obs.fill(&obs).map_err(err)
    }
}

impl Env for GymEnv {
    fn id(&self) -> &str {
        &self.id
    }

    fn observation_space(&self) -> &Space {
        &self.observation_space
    }

    fn action_space(&self) -> &Space {
        &self.action_space
    }

    fn max_episode_steps(&self) -> Option<u64> {
        self.max_episode_steps
    }

    fn reset(&mut self, seed: Option<u64>) -> Result<(), EnvError> {
        python::attach(|py| self.reset_with(py, seed))
    }

    fn observation(&self) -> ObsRef<'_> {
        self.obs.as_ref()
    }

    fn step(&mut self, action: ActionRef<'_>) -> Result<Step, EnvError> {
        python::attach(|py| {
            let id = &self.id;
            let err = |e: PyErr| python_error(py, id, e);
            let action = self.action.to_python(py, id, &self.action_space, action)?;
            let out = self.step_fn.bind(py).call1((action,)).map_err(err)?;
            let out = out.cast::<PyTuple>().map_err(|e| err(e.into()))?;
            if out.len() != 5 {
                return Err(EnvError::Python {
                    id: id.clone(),
                    message: format!(
                        "step returned {} values, not the 5 of gymnasium's API",
                        out.len()
                    ),
                });
            }
            let get = |i| out.get_item(i).map_err(err);
            let reward: f64 = get(1)?.extract().map_err(err)?;
            let terminated = get(2)?.is_truthy().map_err(err)?;
            let truncated = get(3)?.is_truthy().map_err(err)?;
            let info = get(4)?;
            let success = match info.cast::<PyDict>() {
                Ok(info) => match info.get_item(intern!(py, "success")).map_err(err)? {
                    Some(s) => Some(s.is_truthy().map_err(err)?),
                    None => None,
                },
                Err(_) => None,
            };
            self.obs.fill(&get(0)?).map_err(err)?;
            Ok(Step {
                reward,
                terminated,
                truncated,
                success,
            })
        })
    }
}

/// A keyword argument of `gym/<id>?key=value`, as Python receives it.
#[derive(Clone, Debug, PartialEq)]
pub(crate) enum KwValue {
    None,
    Bool(bool),
    Int(i64),
    Float(f64),
    Str(String),
}

impl KwValue {
    /// `true`/`false` (or `True`/`False`) are booleans, `none`/`None` is None, then integers, then
    /// floats; anything else is a string.
    pub(crate) fn parse(text: &str) -> KwValue {
        match text {
            "true" | "True" => KwValue::Bool(true),
            "false" | "False" => KwValue::Bool(false),
            "none" | "None" => KwValue::None,
            _ => {
                if let Ok(i) = text.parse::<i64>() {
                    KwValue::Int(i)
                } else if let Ok(f) = text.parse::<f64>() {
                    KwValue::Float(f)
                } else {
                    KwValue::Str(text.to_string())
                }
            }
        }
    }

    fn to_python<'py>(&self, py: Python<'py>) -> Bound<'py, PyAny> {
        match self {
            KwValue::None => py.None().into_bound(py),
            KwValue::Bool(b) => b.into_pyobject(py).unwrap().to_owned().into_any(),
            KwValue::Int(i) => i.into_pyobject(py).unwrap().into_any(),
            KwValue::Float(f) => f.into_pyobject(py).unwrap().into_any(),
            KwValue::Str(s) => s.into_pyobject(py).unwrap().into_any(),
        }
    }
}

/// Splits `key=value&key=value` into pairs, refusing malformed or repeated keys.
pub(crate) fn parse_pairs<'q>(
    id: &str,
    query: &'q str,
) -> Result<Vec<(&'q str, &'q str)>, EnvError> {
    let mut pairs: Vec<(&str, &str)> = Vec::new();
    for pair in query.split('&').filter(|p| !p.is_empty()) {
        let bad = |reason: &str| EnvError::BadOption {
            id: id.into(),
            option: pair.into(),
            reason: reason.into(),
        };
        let (key, value) = pair
            .split_once('=')
            .ok_or_else(|| bad("expected key=value"))?;
        if key.is_empty() {
            return Err(bad("expected key=value"));
        }
        if pairs.iter().any(|(k, _)| *k == key) {
            return Err(bad(&format!("`{key}` is given twice")));
        }
        pairs.push((key, value));
    }
    Ok(pairs)
}

/// `gym/<gymnasium id>?key=value&...`: `gymnasium.make(id, **kwargs)`.
pub(crate) fn make_gym(id: &str, name: &str, query: &str) -> Result<Box<dyn Env>, EnvError> {
    if name.is_empty() {
        return Err(EnvError::UnknownId {
            id: id.into(),
            valid: vec!["gym/<any gymnasium id>".into()],
        });
    }
    let kwargs: Vec<(String, KwValue)> = parse_pairs(id, query)?
        .into_iter()
        .map(|(k, v)| (k.to_string(), KwValue::parse(v)))
        .collect();
    let mut canonical = format!("gym/{name}");
    for (i, (k, v)) in kwargs.iter().enumerate() {
        let v = match v {
            KwValue::None => "None".to_string(),
            KwValue::Bool(b) => b.to_string(),
            KwValue::Int(i) => i.to_string(),
            KwValue::Float(f) => format!("{f:?}"),
            KwValue::Str(s) => s.clone(),
        };
        canonical.push(if i == 0 { '?' } else { '&' });
        canonical.push_str(&format!("{k}={v}"));
    }
    python::ensure_started()?;
    python::attach(|py| {
        let gym = python::import(py, &canonical, "gymnasium")?;
        let err = |e: PyErr| python_error(py, &canonical, e);
        let dict = PyDict::new(py);
        for (k, v) in &kwargs {
            dict.set_item(k, v.to_python(py)).map_err(err)?;
        }
        let env = gym.call_method("make", (name,), Some(&dict)).map_err(err)?;
        Ok(Box::new(GymEnv::new(py, canonical.clone(), env, Seeding::Gymnasium)?) as Box<dyn Env>)
    })
}
