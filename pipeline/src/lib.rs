//! The jobs of fame, each reading and writing only a run directory: the rollout that plays an environment
//! into the `steps` and `episodes` tables; the continual loop (`fame run`: [`continual`] sequences the
//! tasks, `task` drives one for every learner, `methods` holds one file per continual-learning method);
//! and the batch stages it calls, which also run on their own over a finished run (curate, integrate,
//! export, eval, metrics, report). It joins the environments (`fame-envs`), the learners (`fame-trainers`)
//! and the store (`fame-storage`), converting between their plain data at the boundary.

pub mod checkpoints;
pub mod config;
pub mod continual;
pub mod curate;
pub mod dataset;
pub mod dataset_import;
pub mod dataset_lerobot;
pub mod evaluate;
pub mod export;
pub mod integrate;
pub mod jobs;
mod methods;
pub use methods::{help as method_help, MethodRow, METHODS};
pub mod memory;
pub mod metrics;
pub mod ort_eval;
pub mod policy;
mod progress;
pub mod report;
pub mod rollout;
pub mod sweep;
mod target;
mod task;
pub mod versions;

use std::path::PathBuf;

use fame_storage::{BatchRows, RunDir, Table};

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
}

pub type Result<T, E = PipelineError> = std::result::Result<T, E>;

/// An environment's space as the store records it (the two crates share the JSON form, not the type).
pub fn storage_space(space: &fame_envs::Space) -> Result<fame_storage::Space> {
    let json = serde_json::to_value(space).expect("spaces serialise");
    serde_json::from_value(json).map_err(|e| PipelineError::Invalid(format!("space {space} cannot be stored: {e}")))
}

/// Calls `f` on every record batch of a table (one partition, or all), in order. A row that does not
/// decode fails with the file's path.
pub(crate) fn for_each_batch(
    run: &RunDir,
    table: Table,
    partition: Option<u16>,
    mut f: impl FnMut(&BatchRows<'_>) -> std::result::Result<(), String>,
) -> Result<()> {
    for part in fame_storage::parts(run, table)? {
        if partition.is_some() && part.partition != partition {
            continue;
        }
        let open = fame_storage::reader::open_part(&part.path, table, None)?;
        for batch in open.reader {
            let bad = |detail: String| PipelineError::Invalid(format!("{}: {detail}", part.path.display()));
            let batch = batch.map_err(|e| bad(e.to_string()))?;
            let batch = batch.with_schema(open.schema.clone()).map_err(|e| bad(e.to_string()))?;
            let rows = BatchRows::new(table, &batch).map_err(bad)?;
            f(&rows).map_err(bad)?;
        }
    }
    Ok(())
}
