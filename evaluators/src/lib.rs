//! The continual-RL numbers of fame over plain data, and the runtime that plays exported policies: no
//! run directory, no environment (the pipeline reads the `evals` table and plays the episodes).
//!
//! - [`metrics`] turns a run's performance matrix (`p[j][i]`, performance on the task at position `i` after
//!   training on position `j`) and its training curves into average performance, forward transfer (against
//!   the Reset run of the same sequence and seed) and forgetting, per position, per task, per game and
//!   overall, with the Continual World definitions and the FAME code's variants as options;
//! - [`aggregate`] gives rliable's statistics over runs (seeds x sequences): mean with standard error, IQM,
//!   optimality gap, stratified bootstrap confidence intervals, probability of improvement and
//!   performance profiles;
//! - [`onnx_runtime`] runs exported policies (`model.onnx`) through ONNX Runtime (`ort`, the library of the
//!   `onnxruntime` wheel loaded at run time): locating and checking the library, loading a policy with its
//!   metadata, running batches of uint8 or float observations.
//!
//! README.md states every definition. It depends on no other crate of the workspace.

pub mod aggregate;
pub mod error;
pub mod metrics;
pub mod onnx_runtime;

pub use aggregate::{
    aggregate_ci, iqm, linspace, mean, mean_se, median, optimality_gap, performance_profile,
    probability_of_improvement, probability_of_improvement_ci, stratified_bootstrap_ci,
    trimmed_mean, BootstrapOptions, Interval, MeanSe, ProfileCompare, ScoreMatrix, SplitMix64,
    Statistic,
};
pub use error::{MetricsError, OnnxError, Result, ONNX_RUNTIME_FIX};
pub use metrics::{
    auc, average_performance, average_performance_after, average_performance_curve, ema,
    forgetting, forward_transfer, forward_transfer_window, normalise_by_method_std, AvgOver,
    Breakdown, CurveNorm, ForgettingOptions, FtFormula, FtOptions, Group, Occurrence, PerfMatrix,
    Sequence, TaskSlot, Unit,
};
pub use onnx_runtime::{
    check_runtime_library, init_runtime, locate_runtime, parse_library_version, InputKind, OnnxPolicy,
    OutputData, PolicyOutput, PolicyOutputs, Runtime, RuntimeLibrary, RuntimeSearch, MIN_RUNTIME_VERSION,
};
