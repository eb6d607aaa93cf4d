use std::path::PathBuf;

/// Everything that can go wrong reading or writing a run directory. Every variant names the file.
#[derive(Debug, thiserror::Error)]
pub enum StorageError {
    #[error("{}: {source}", path.display())]
    Io { path: PathBuf, source: std::io::Error },

    #[error("{}: not a readable Parquet file ({source}); it may be truncated or still being written", path.display())]
    Parquet { path: PathBuf, source: parquet::errors::ParquetError },

    #[error("{}: {source}", path.display())]
    Arrow { path: PathBuf, source: arrow_schema::ArrowError },

    #[error("{}: schema does not match the `{table}` table: {detail}", path.display())]
    Schema { path: PathBuf, table: String, detail: String },

    #[error("{}: manifest is missing; is this a fame run directory?", path.display())]
    ManifestMissing { path: PathBuf },

    #[error("{}: manifest is malformed: {detail}", path.display())]
    ManifestInvalid { path: PathBuf, detail: String },

    #[error("{}: {detail}", path.display())]
    Mcap { path: PathBuf, detail: String },

    #[error("{}: checkpoint is invalid: {detail}", path.display())]
    Checkpoint { path: PathBuf, detail: String },

    #[error("{}: {source}", path.display())]
    Polars { path: PathBuf, source: polars::error::PolarsError },

    /// Another process holds the write lock (`crate::lock`).
    #[error("{}: another fame job is writing here ({holder}); wait for it to finish (readers need no lock)", path.display())]
    Locked { path: PathBuf, holder: String },

    /// A file whose bytes the decoders cannot make sense of (they gave up without an error of their own).
    #[error("{}: malformed file ({detail}); it may be damaged or not what its name says", path.display())]
    Corrupt { path: PathBuf, detail: String },

    /// A symbolic link where fame would write: it never writes through a link out of a run.
    #[error("{} is a symbolic link: fame does not write through links (it could reach files outside the run); replace it with a real directory or file", path.display())]
    Symlink { path: PathBuf },

    /// A path a command would delete or replace that it did not write.
    #[error("{}: {detail}", path.display())]
    NotOwned { path: PathBuf, detail: String },

    /// A variant name that is not a plain directory name, or a variant that does not exist.
    #[error("variant `{name}`: {detail}")]
    Variant { name: String, detail: String },

    /// A row handed to a writer does not fit the table's schema (wrong observation width, say).
    #[error("row does not fit the `{table}` table: {detail}")]
    Row { table: String, detail: String },
}

pub type Result<T, E = StorageError> = std::result::Result<T, E>;

/// Attaches a path to `std::io` errors.
pub(crate) trait IoContext<T> {
    fn at(self, path: impl Into<PathBuf>) -> Result<T>;
}

impl<T> IoContext<T> for std::io::Result<T> {
    fn at(self, path: impl Into<PathBuf>) -> Result<T> {
        self.map_err(|source| StorageError::Io { path: path.into(), source })
    }
}
