//! The jobs of fame, each reading and writing only a run directory. It joins the environments
//! (`fame-envs`), the learners (`fame-trainers`) and the store (`fame-storage`), converting between their
//! plain data at the boundary. Its groups, each a folder or a file:
//!
//! - the loop (`fame run`): [`continual`] sequences the tasks and its `task` drives one for every learner;
//!   `methods` holds one file per continual-learning method and [`METHODS`], the one table of them;
//! - [`config`]: a run's configuration, read and checked as a whole;
//! - [`stages`]: evaluation, curation, integration, checkpoints, policies, the ONNX export and its ONNX
//!   Runtime evaluation, which the loop calls per task and which also run over a finished run;
//! - the batch jobs over stored runs ([`jobs`]) and what they compute ([`metrics`], [`report`]);
//! - data in and out: [`rollout`], [`datasets`] (Hugging Face, Minari, LeRobot), [`sweep`] (grids of runs
//!   on Ray);
//! - plain helpers: table and JSON I/O (`io`), the stored JSON records ([`records`]), where a job writes
//!   (`target`), progress, [`versions`].
//!
//! The jobs, stages, datasets and sweeps never import the loop (`scripts/module-graph.py`); export and
//! ONNX evaluation read a run's method from the table (`methods::of`), for the policies it keeps per task.

// The loop: the tasks in sequence, one task driven for every learner, and the methods that plug into it.
pub mod continual;
mod methods;
pub use methods::{help as method_help, MethodRow, METHODS};

// The configuration of a run, read and checked as a whole.
pub mod config;

// The per-task stages, which the loop calls and which also run as batch jobs over a finished run.
pub mod stages;

// The batch jobs over stored runs, and what they compute: metrics and the paper's report.
pub mod jobs;
pub mod metrics;
pub mod report;
pub mod verify;

// Moving data in and out: a rollout into the tables, datasets other tools load, sweeps of many runs.
pub mod datasets;
pub mod rollout;
pub mod sweep;

// Plain helpers: table and JSON I/O, the stored records, where a job writes, progress, versions.
mod io;
pub mod records;
mod progress;
mod target;
pub mod versions;

use std::path::PathBuf;


/// Why a job failed.
#[derive(Debug, thiserror::Error)]
pub enum PipelineError {
    #[error(transparent)]
    Env(#[from] fame_envs::EnvError),
    #[error(transparent)]
    Storage(#[from] fame_storage::StorageError),
    #[error("{}:{line}: {detail}", path.display())]
    Actions { path: PathBuf, line: usize, detail: String },
    #[error("{}: {source}", path.display())]
    Io { path: PathBuf, source: std::io::Error },
    /// A configuration that cannot run (the message names the file and the field).
    #[error("config {0}")]
    Config(String),
    /// The learner failed (candle) or refused its input.
    #[error("learner: {0}")]
    Learner(String),
    /// ONNX Runtime could not be loaded, or refused or failed on a model (the message names the file).
    #[error(transparent)]
    Onnx(#[from] fame_evaluators::OnnxError),
    #[error("{0}")]
    Invalid(String),
    /// A job that writes several files stopped part-way: the files it had written, and why it stopped.
    #[error("{}", partial_message(written))]
    Partial { written: Vec<PathBuf>, #[source] source: Box<PipelineError> },
}

fn partial_message(written: &[PathBuf]) -> String {
    match written {
        [] => "stopped before any file was written".into(),
        _ => format!("stopped after writing {}", written.iter().map(|p| p.display().to_string()).collect::<Vec<_>>().join(", ")),
    }
}

pub type Result<T, E = PipelineError> = std::result::Result<T, E>;

/// An environment's space as the store records it (the two crates share the JSON form, not the type).
pub fn storage_space(space: &fame_envs::Space) -> Result<fame_storage::Space> {
    let json = serde_json::to_value(space).expect("spaces serialise");
    serde_json::from_value(json).map_err(|e| PipelineError::Invalid(format!("space {space} cannot be stored: {e}")))
}

