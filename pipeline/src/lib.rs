//! The jobs of fame, each reading and writing only a run directory: today the rollout that plays an
//! environment into the `steps` and `episodes` tables; the continual loop and the batch stages (curate,
//! integrate, export, evaluate, metrics, report) come here too. It joins the environments (`fame-envs`) to the
//! store (`fame-storage`), converting between their plain data at the boundary.

pub mod rollout;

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
    #[error("{0}")]
    Invalid(String),
}

pub type Result<T, E = PipelineError> = std::result::Result<T, E>;

/// An environment's space as the store records it (the two crates share the JSON form, not the type).
pub fn storage_space(space: &fame_envs::Space) -> Result<fame_storage::Space> {
    let json = serde_json::to_value(space).expect("spaces serialise");
    serde_json::from_value(json).map_err(|e| PipelineError::Invalid(format!("space {space} cannot be stored: {e}")))
}
