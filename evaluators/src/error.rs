//! Errors of the metrics and aggregate statistics: every bad input is reported, none panics.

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
