//! Owned batches crossing the boundary between environments and learners: the observations of `n`
//! environments side by side, and one action per observation.

use crate::{ActionRef, ObsRef};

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
