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

    /// Whether its values are stored as bytes (a box of bools or u8: MinAtar planes, ALE frames).
    pub fn is_bytes(&self) -> bool {
        matches!(self, Space::Box { dtype: Dtype::Bool | Dtype::U8, .. })
    }

    /// Number of scalar elements of one value of the space (1 for discrete).
    pub fn len(&self) -> usize {
        match self {
            Space::Discrete { .. } => 1,
            Space::Box { shape, .. } => shape.iter().product(),
        }
    }

    /// Checks that `value` is one of this space's ([`ValueCheck`]; build one with [`Space::value_check`] to
    /// check many values against the same space).
    pub fn check_value(&self, value: Value<'_>) -> Result<(), String> {
        self.value_check().check(value)
    }

    /// The bounds and element type a value of this box is held to, parsed once.
    pub fn value_check(&self) -> ValueCheck {
        match self {
            Space::Discrete { .. } => ValueCheck { dtype: None, n: 0, low: None, high: None },
            Space::Box { dtype, low, high, .. } => {
                let n = self.len();
                // Stored values of an f32 box are f32: so are its bounds (0.1 is not an f32).
                let round = |b: Vec<f64>| if *dtype == Dtype::F32 { b.into_iter().map(|x| x as f32 as f64).collect() } else { b };
                ValueCheck { dtype: Some(*dtype), n, low: bounds(low, n).map(round), high: bounds(high, n).map(round) }
            }
        }
    }

    /// Checks that `action` is one of this space's: a discrete action in `0..n`, a continuous one as
    /// [`Space::check_value`] checks a box's values.
    pub fn check_action(&self, action: Action<'_>) -> Result<(), String> {
        self.check_action_with(&self.value_check(), action)
    }

    /// [`Space::check_action`] with this space's [`Space::value_check`] parsed once.
    pub fn check_action_with(&self, check: &ValueCheck, action: Action<'_>) -> Result<(), String> {
        match (self, action) {
            (Space::Discrete { n }, Action::Discrete(a)) if a >= 0 && (a as u64) < *n => Ok(()),
            (Space::Discrete { n }, Action::Discrete(a)) => Err(format!("action {a} is outside 0..{n}")),
            (Space::Box { .. }, Action::Continuous(v)) => check.check(Value::Floats(v)),
            (Space::Discrete { n }, Action::Continuous(_)) => Err(format!("a continuous action, where the space is {n} discrete actions")),
            (Space::Box { .. }, Action::Discrete(a)) => Err(format!("the discrete action {a}, where the space is a box")),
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

/// What a value of a box is held to: its number of elements, each within the bounds (where the box has
/// them; an element bounded by NaN is not), a float not NaN, a bool 0 or 1.
#[derive(Clone, Debug)]
pub struct ValueCheck {
    dtype: Option<Dtype>,
    n: usize,
    low: Option<Vec<f64>>,
    high: Option<Vec<f64>>,
}

impl ValueCheck {
    /// The error says which element and why.
    pub fn check(&self, value: Value<'_>) -> Result<(), String> {
        let Some(dtype) = self.dtype else { return Err("a discrete space has no observation values".into()) };
        let n = self.n;
        let within = |i: usize, x: f64| -> Result<(), String> {
            let (lo, hi) = (self.low.as_ref().map_or(f64::NEG_INFINITY, |b| b[i]), self.high.as_ref().map_or(f64::INFINITY, |b| b[i]));
            // A NaN bound compares false both ways: that element is unbounded on that side.
            if x.is_nan() || x < lo || x > hi {
                return Err(format!("element {i} is {x}, outside [{lo}, {hi}]"));
            }
            Ok(())
        };
        match (dtype, value) {
            (Dtype::Bool | Dtype::U8, Value::Bytes(b)) if b.len() == n => {
                for (i, &x) in b.iter().enumerate() {
                    if dtype == Dtype::Bool && x > 1 {
                        return Err(format!("element {i} is {x}, not a bool (0 or 1)"));
                    }
                    within(i, x as f64)?;
                }
                Ok(())
            }
            (Dtype::F32, Value::Floats(f)) if f.len() == n => f.iter().enumerate().try_for_each(|(i, &x)| within(i, x as f64)),
            (_, Value::Bytes(b)) => Err(format!("{} bytes, where the space is {n} {dtype:?} values", b.len())),
            (_, Value::Floats(f)) => Err(format!("{} floats, where the space is {n} {dtype:?} values", f.len())),
        }
    }
}

/// A box bound as one number per element (`n` of them), from its stored form: a number for all, a list (nested
/// lists flattened in C order), `"inf"` / `"-inf"` / `"NaN"`; `None` where it is absent, or does not
/// describe `n` elements (the check then holds the values to their count and type alone).
fn bounds(stored: &serde_json::Value, n: usize) -> Option<Vec<f64>> {
    fn number(v: &serde_json::Value) -> Option<f64> {
        match v {
            serde_json::Value::Number(x) => x.as_f64(),
            // "inf", "-inf", "+inf", "infinity", "NaN": as fame_envs and numpy write them.
            serde_json::Value::String(s) => s.parse::<f64>().ok(),
            _ => None,
        }
    }
    fn flatten(v: &serde_json::Value, out: &mut Vec<f64>) -> Option<()> {
        match v {
            serde_json::Value::Array(items) => items.iter().try_for_each(|x| flatten(x, out)),
            other => number(other).map(|x| out.push(x)),
        }
    }
    match stored {
        serde_json::Value::Null => None,
        serde_json::Value::Array(_) => {
            let mut out = Vec::with_capacity(n);
            flatten(stored, &mut out)?;
            (out.len() == n).then_some(out)
        }
        other => number(other).map(|x| vec![x; n]),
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

    /// The values a network puts out for an action: one per discrete action, else the action's values.
    pub fn action_outputs(&self) -> usize {
        match self.action {
            Space::Discrete { n } => usize::try_from(n).unwrap_or(usize::MAX),
            ref a => a.len(),
        }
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

#[cfg(test)]
mod tests {
    use super::{Action, Dtype, Space, Value};

    /// Values and actions are held to their space: counts, bounds (a number, a list, `inf`, none), bools,
    /// NaN, discrete ranges, the kind of action.
    #[test]
    fn values_and_actions_outside_their_space_are_named() {
        let b = |dtype, low: serde_json::Value, high: serde_json::Value| Space::Box { shape: vec![3], dtype, low, high };
        let unit = b(Dtype::F32, 0.0.into(), 1.0.into());
        assert!(unit.check_value(Value::Floats(&[0.0, 0.5, 1.0])).is_ok());
        assert!(unit.check_value(Value::Floats(&[0.0, 1.5, 1.0])).unwrap_err().contains("element 1 is 1.5"));
        assert!(unit.check_value(Value::Floats(&[0.0, f32::NAN, 1.0])).unwrap_err().contains("element 1 is NaN"));
        assert!(unit.check_value(Value::Floats(&[0.0, 1.0])).unwrap_err().contains("2 floats"));
        let mixed = b(Dtype::F32, serde_json::json!([-1, "-inf", 0]), serde_json::Value::Null);
        assert!(mixed.check_value(Value::Floats(&[-1.0, -1e30, 5.0])).is_ok());
        assert!(mixed.check_value(Value::Floats(&[-1.0, 0.0, -0.1])).unwrap_err().contains("element 2"));
        let planes = b(Dtype::Bool, 0.0.into(), 1.0.into());
        assert!(planes.check_value(Value::Bytes(&[0, 1, 1])).is_ok());
        assert!(planes.check_value(Value::Bytes(&[0, 2, 1])).unwrap_err().contains("not a bool"));
        let six = Space::Discrete { n: 6 };
        assert!(six.check_action(Action::Discrete(5)).is_ok());
        assert!(six.check_action(Action::Discrete(6)).unwrap_err().contains("outside 0..6"));
        assert!(six.check_action(Action::Discrete(-1)).is_err());
        assert!(six.check_action(Action::Continuous(&[0.0])).is_err());
        assert!(unit.check_action(Action::Continuous(&[0.0, 0.2, 2.0])).unwrap_err().contains("element 2 is 2"));
        // An f32 box's bounds are f32, as its values: 0.1f32 is above the f64 0.1 yet within the box.
        let tenth = b(Dtype::F32, serde_json::Value::Null, 0.1.into());
        assert!(tenth.check_value(Value::Floats(&[0.1, 0.0, -5.0])).is_ok());
        // Bounds as fame_envs and numpy write them; a NaN bound leaves its element unbounded.
        let named = b(Dtype::F32, serde_json::json!(["-inf", "NaN", -1]), serde_json::json!(["+inf", "infinity", 1]));
        assert!(named.check_value(Value::Floats(&[-1e30, 1e30, 0.5])).is_ok());
        assert!(named.check_value(Value::Floats(&[0.0, 0.0, 1.5])).unwrap_err().contains("element 2"));
    }
}
