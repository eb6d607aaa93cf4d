//! Evaluation of stored checkpoints and the metrics of continual RL.
//!
//! Built: the metrics half of issue 6. [`metrics`] turns a run's performance matrix (`p[j][i]`, performance on
//! the task at position `i` after training on position `j`, built from the `evals` table) and its training
//! curves into average performance, forward transfer (against the Reset run of the same sequence and seed)
//! and forgetting, per position, per task, per game and overall, with the Continual World definitions and
//! the FAME code's variants as options. [`aggregate`] gives rliable's statistics over runs (seeds x
//! sequences): mean with standard error, IQM, optimality gap, stratified bootstrap confidence intervals,
//! probability of improvement and performance profiles. Both take plain data (DESIGN.md): the pipeline
//! converts `fame-storage` rows into these inputs. README.md states every definition.
//!
//! [`onnx_runtime`] runs exported policies (`model.onnx`) through ONNX Runtime (`ort`, the library of the
//! `onnxruntime` wheel loaded at run time): locating and checking the library, loading a policy with its
//! metadata, running batches of uint8 or float observations.
//!
//! Not built yet: running the policies on every task of a sequence and writing the `evals` table (it will
//! depend on `fame-envs` and `fame-storage` again).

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
