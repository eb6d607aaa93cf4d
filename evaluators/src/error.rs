//! Errors of the metrics and aggregate statistics ([`MetricsError`]) and of the ONNX Runtime policy runner
//! ([`OnnxError`]): every bad input is reported, none panics.

/// What is wrong with the data handed to a metric or an aggregate.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum MetricsError {
    /// Nothing to compute on: no tasks, no runs, no curve samples, ...
    #[error("{what} is empty")]
    Empty { what: String },
    /// A row of a matrix has another length than the first row (or than the required one).
    #[error("{what}: row {row} has {found} entries, expected {expected}")]
    Ragged {
        what: String,
        row: usize,
        expected: usize,
        found: usize,
    },
    /// Two inputs that must describe the same tasks (or positions) have different counts.
    #[error("{what}: expected {expected}, found {found}")]
    CountMismatch {
        what: String,
        expected: usize,
        found: usize,
    },
    /// A performance-matrix entry the metric needs was not evaluated.
    #[error("performance matrix has no value for task position {eval_position} after training on position {after_position}")]
    MissingEntry {
        after_position: usize,
        eval_position: usize,
    },
    /// A value is NaN or infinite.
    #[error("{what}: value at {index} is not finite ({value})")]
    NonFinite {
        what: String,
        index: String,
        value: f64,
    },
    /// An option is out of its range.
    #[error("option {name} = {value} is invalid: {reason}")]
    InvalidOption {
        name: String,
        value: String,
        reason: String,
    },
    /// A quantity a metric divides by is zero (or has the wrong sign), so the metric is undefined.
    #[error("{what} is undefined: {reason}")]
    Undefined { what: String, reason: String },
}

pub type Result<T> = std::result::Result<T, MetricsError>;

pub(crate) fn empty(what: impl Into<String>) -> MetricsError {
    MetricsError::Empty { what: what.into() }
}

pub(crate) fn check_finite(what: &str, index: impl FnOnce() -> String, value: f64) -> Result<()> {
    if value.is_finite() {
        Ok(())
    } else {
        Err(MetricsError::NonFinite {
            what: what.to_string(),
            index: index(),
            value,
        })
    }
}

pub(crate) fn invalid(name: &str, value: impl ToString, reason: impl Into<String>) -> MetricsError {
    MetricsError::InvalidOption {
        name: name.to_string(),
        value: value.to_string(),
        reason: reason.into(),
    }
}

/// How to get an ONNX Runtime library that `ort` (api 31) accepts; every [`OnnxError`] about the library ends
/// with it.
pub const ONNX_RUNTIME_FIX: &str = "ort 2.0.0-rc.15 (api 31) needs onnxruntime >= 1.31: run `bash scripts/setup.sh`, \
or `pip install onnxruntime==1.31.1` into the interpreter named by FAME_PYTHON, or set ORT_DYLIB_PATH to a \
libonnxruntime.so.1.31 (or newer) file";

/// What went wrong finding ONNX Runtime, loading an exported policy or running it. Clone and PartialEq so the
/// process-wide initialisation can hand the same error to every caller.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum OnnxError {
    /// No `libonnxruntime.so*` in any of the places searched.
    #[error("no ONNX Runtime library (libonnxruntime.so*) found; searched: {}. {}", searched.join("; "), ONNX_RUNTIME_FIX)]
    RuntimeNotFound { searched: Vec<String> },
    /// The library found is older than the api `ort` was built for.
    #[error("ONNX Runtime library {path} is version {version}, too old. {}", ONNX_RUNTIME_FIX)]
    RuntimeTooOld { path: String, version: String },
    /// The library exists but could not be loaded or initialised.
    #[error("cannot load ONNX Runtime library {path}: {reason}. {}", ONNX_RUNTIME_FIX)]
    RuntimeLoad { path: String, reason: String },
    /// The model file does not exist.
    #[error("ONNX model {path} does not exist")]
    ModelMissing { path: String },
    /// ONNX Runtime refused the model file (not ONNX, corrupt, unsupported operator, ...).
    #[error("cannot load ONNX model {path}: {reason}")]
    ModelLoad { path: String, reason: String },
    /// The model loaded but its inputs or outputs are not those of a policy this runner supports.
    #[error("ONNX model {path} is not supported: {reason}")]
    Unsupported { path: String, reason: String },
    /// `run_u8` on a float model or `run_f32` on a uint8 model.
    #[error("ONNX model {path} takes {expected} observations (input {input}), not {found}")]
    InputType {
        path: String,
        input: String,
        expected: String,
        found: String,
    },
    /// The observation buffer does not hold `batch` observations of the model's input shape.
    #[error("ONNX model {path}: input {input} has shape {shape}; a batch of {batch} needs {expected} values, got {found}")]
    ObservationLength {
        path: String,
        input: String,
        shape: String,
        batch: usize,
        expected: usize,
        found: usize,
    },
    /// ONNX Runtime failed while running the model, or an output could not be read.
    #[error("running ONNX model {path} failed: {reason}")]
    Run { path: String, reason: String },
}
