use std::fmt;

use serde::{Deserialize, Deserializer, Serialize, Serializer};

/// An observation or action space.
///
/// Its JSON form is plain, for the storage crate's schema metadata and for readers in other languages:
/// `{"kind":"discrete","n":6}` and `{"kind":"box","shape":[10,10,4],"dtype":"bool","low":0,"high":1}`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum Space {
    /// The integers `0..n`.
    Discrete { n: u64 },
    /// An array of `shape` (C order) with elements of `dtype` between `low` and `high`.
    Box {
        shape: Vec<usize>,
        dtype: Dtype,
        low: Bound,
        high: Bound,
    },
}

/// The element type of a [`Space::Box`].
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Dtype {
    Bool,
    U8,
    F32,
}

/// A lower or upper limit of a [`Space::Box`]: one value for every element, or one value per element.
///
/// In JSON a limit is a number or an array of numbers; infinite limits (common in gymnasium spaces) are
/// written as the strings `"inf"` and `"-inf"`, since JSON has no number for them.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(from = "JsonBound", into = "JsonBound")]
pub enum Bound {
    Scalar(f32),
    PerElement(Vec<f32>),
}

impl fmt::Display for Space {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Space::Discrete { n } => write!(f, "Discrete({n})"),
            Space::Box {
                shape,
                dtype,
                low,
                high,
            } => {
                write!(f, "Box(shape {shape:?}, {dtype:?}, low {low}, high {high})")
            }
        }
    }
}

impl fmt::Display for Bound {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Bound::Scalar(v) => write!(f, "{v}"),
            Bound::PerElement(v) => write!(f, "{v:?}"),
        }
    }
}

#[derive(Serialize, Deserialize)]
#[serde(untagged)]
enum JsonBound {
    Scalar(JsonF32),
    PerElement(Vec<JsonF32>),
}

impl From<JsonBound> for Bound {
    fn from(b: JsonBound) -> Self {
        match b {
            JsonBound::Scalar(v) => Bound::Scalar(v.0),
            JsonBound::PerElement(v) => Bound::PerElement(v.into_iter().map(|v| v.0).collect()),
        }
    }
}

impl From<Bound> for JsonBound {
    fn from(b: Bound) -> Self {
        match b {
            Bound::Scalar(v) => JsonBound::Scalar(JsonF32(v)),
            Bound::PerElement(v) => JsonBound::PerElement(v.into_iter().map(JsonF32).collect()),
        }
    }
}

/// An `f32` written as an integer when it is one (so `0` rather than `0.0`), as a number otherwise,
/// and as a string when it is not finite.
struct JsonF32(f32);

/// Integers up to 2^24 are exact in `f32`, so writing them without a fraction loses nothing.
const EXACT_INTEGER_LIMIT: f32 = 16_777_216.0;

impl Serialize for JsonF32 {
    fn serialize<S: Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        let v = self.0;
        if !v.is_finite() {
            s.serialize_str(&v.to_string())
        } else if v.fract() == 0.0 && v.abs() <= EXACT_INTEGER_LIMIT {
            s.serialize_i64(v as i64)
        } else {
            s.serialize_f32(v)
        }
    }
}

impl<'de> Deserialize<'de> for JsonF32 {
    fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        struct Visitor;
        impl serde::de::Visitor<'_> for Visitor {
            type Value = JsonF32;
            fn expecting(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
                f.write_str("a number, or \"inf\", \"-inf\" or \"NaN\"")
            }
            fn visit_i64<E>(self, v: i64) -> Result<JsonF32, E> {
                Ok(JsonF32(v as f32))
            }
            fn visit_u64<E>(self, v: u64) -> Result<JsonF32, E> {
                Ok(JsonF32(v as f32))
            }
            fn visit_f64<E>(self, v: f64) -> Result<JsonF32, E> {
                Ok(JsonF32(v as f32))
            }
            fn visit_str<E: serde::de::Error>(self, v: &str) -> Result<JsonF32, E> {
                v.parse()
                    .map(JsonF32)
                    .map_err(|_| E::invalid_value(serde::de::Unexpected::Str(v), &self))
            }
        }
        d.deserialize_any(Visitor)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn json_shape_is_plain() {
        let discrete = Space::Discrete { n: 6 };
        assert_eq!(
            serde_json::to_string(&discrete).unwrap(),
            r#"{"kind":"discrete","n":6}"#
        );
        let planes = Space::Box {
            shape: vec![10, 10, 4],
            dtype: Dtype::Bool,
            low: Bound::Scalar(0.0),
            high: Bound::Scalar(1.0),
        };
        assert_eq!(
            serde_json::to_string(&planes).unwrap(),
            r#"{"kind":"box","shape":[10,10,4],"dtype":"bool","low":0,"high":1}"#
        );
    }

    #[test]
    fn json_round_trips_fractions_and_infinite_limits() {
        let space = Space::Box {
            shape: vec![3],
            dtype: Dtype::F32,
            low: Bound::PerElement(vec![-0.5, f32::NEG_INFINITY, 0.0]),
            high: Bound::PerElement(vec![0.25, f32::INFINITY, 1e30]),
        };
        let json = serde_json::to_string(&space).unwrap();
        assert_eq!(
            json,
            r#"{"kind":"box","shape":[3],"dtype":"f32","low":[-0.5,"-inf",0],"high":[0.25,"inf",1e+30]}"#
        );
        assert_eq!(serde_json::from_str::<Space>(&json).unwrap(), space);
        let parsed: Space =
            serde_json::from_str(r#"{"kind":"box","shape":[2],"dtype":"u8","low":0.0,"high":255}"#)
                .unwrap();
        assert_eq!(
            parsed,
            Space::Box {
                shape: vec![2],
                dtype: Dtype::U8,
                low: Bound::Scalar(0.0),
                high: Bound::Scalar(255.0)
            }
        );
    }

    #[test]
    fn display_names_the_space() {
        assert_eq!(Space::Discrete { n: 3 }.to_string(), "Discrete(3)");
        let planes = Space::Box {
            shape: vec![10, 10, 7],
            dtype: Dtype::Bool,
            low: Bound::Scalar(0.0),
            high: Bound::Scalar(1.0),
        };
        assert_eq!(
            planes.to_string(),
            "Box(shape [10, 10, 7], Bool, low 0, high 1)"
        );
    }
}
