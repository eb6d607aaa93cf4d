//! Observation and action spaces as plain JSON-able data. The schema metadata of every table carries them, so
//! a reader can rebuild the spaces (shape, dtype, bounds) without fame.

use serde::{Deserialize, Serialize};

/// Element type of a box space.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Dtype {
    Bool,
    U8,
    F32,
}

/// A gymnasium-style space. The bounds of a box are kept as the environment wrote them (a number, one number
/// per element, or the strings `"inf"` and `"-inf"`, JSON having no infinite numbers): storage only needs the
/// shape and the dtype, and passes the bounds on to readers untouched.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "lowercase")]
pub enum Space {
    Discrete { n: u64 },
    Box {
        shape: Vec<usize>,
        dtype: Dtype,
        #[serde(default)]
        low: serde_json::Value,
        #[serde(default)]
        high: serde_json::Value,
    },
}

/// The most scalar elements one value of a space may have (2^24: an ALE frame stack has 28,224, a MinAtar
/// observation 700): a bound that keeps every row width, buffer size and column width in range, so a file
/// or a bag whose recorded spaces are damaged is refused instead of sizing buffers from them.
pub const MAX_SPACE_ELEMENTS: usize = 1 << 24;

impl Space {
    /// Checks that the space can be stored: every dimension > 0, at most [`MAX_SPACE_ELEMENTS`] elements
    /// (computed without overflow), at least one action.
    pub fn check(&self) -> Result<(), String> {
        match self {
            Space::Discrete { n } if *n == 0 || *n > i64::MAX as u64 => Err(format!("a discrete space of {n} actions")),
            Space::Discrete { .. } => Ok(()),
            Space::Box { shape, .. } => {
                let elements = shape.iter().try_fold(1usize, |acc, &d| if d == 0 { None } else { acc.checked_mul(d) });
                match elements {
                    Some(e) if e <= MAX_SPACE_ELEMENTS => Ok(()),
                    _ => Err(format!("a box of shape {shape:?}: every dimension must be > 0 and the product at most {MAX_SPACE_ELEMENTS}")),
                }
            }
        }
    }

    /// Number of scalar elements of one value of the space (1 for discrete).
    pub fn len(&self) -> usize {
        match self {
            Space::Discrete { .. } => 1,
            Space::Box { shape, .. } => shape.iter().product(),
        }
    }

    /// How a value of this space is stored in a column.
    pub fn storage(&self) -> ValueStorage {
        match self {
            Space::Discrete { .. } => ValueStorage::Discrete,
            Space::Box { dtype: Dtype::Bool | Dtype::U8, .. } => ValueStorage::Bytes(self.len()),
            Space::Box { dtype: Dtype::F32, .. } => ValueStorage::Floats(self.len()),
        }
    }
}

/// The physical column layout of a space: bool planes and u8 frames as one fixed-size byte string per row
/// (C order of the shape, one byte per element), float vectors as fixed-size lists of f32, discrete values as
/// i64.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ValueStorage {
    Discrete,
    Bytes(usize),
    Floats(usize),
}

/// The spaces of a run: one observation space and one action space shared by all its tasks (the paper's
/// settings pad MinAtar observations to a common 10x10x7 and use the full action set).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Spaces {
    pub observation: Space,
    pub action: Space,
}

impl Spaces {
    /// Both spaces checked ([`Space::check`]), the error naming which.
    pub fn check(&self) -> Result<(), String> {
        self.observation.check().map_err(|e| format!("observation space: {e}"))?;
        self.action.check().map_err(|e| format!("action space: {e}"))
    }
}

/// A borrowed observation or continuous action value, as it goes into or comes out of a column.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Value<'a> {
    Bytes(&'a [u8]),
    Floats(&'a [f32]),
}

/// A borrowed action.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Action<'a> {
    Discrete(i64),
    Continuous(&'a [f32]),
}
