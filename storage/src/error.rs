use std::path::{Path, PathBuf};

/// Everything that can go wrong reading or writing a run directory. Every variant names the file.
#[derive(Debug, thiserror::Error)]
pub enum StorageError {
    #[error("{}: {source}", path.display())]
    Io { path: PathBuf, source: std::io::Error },

    /// A write the file system refused for want of space (ENOSPC, or EDQUOT: a quota), whichever library
    /// was writing: nothing is wrong with the run, and what was complete before is kept.
    #[error("{}: the disk is full (no space left on device{}); free space there and run the command again: what was complete is kept", path.display(), free_text(path))]
    DiskFull { path: PathBuf },

    #[error("{}: not a readable Parquet file ({source}); it may be truncated or still being written", path.display())]
    Parquet { path: PathBuf, source: parquet::errors::ParquetError },

    /// A Parquet writer's failure (not a full disk: that is [`StorageError::DiskFull`]).
    #[error("{}: writing Parquet failed: {source}", path.display())]
    ParquetWrite { path: PathBuf, source: parquet::errors::ParquetError },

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

    /// A file whose contents are not those fame recorded when it wrote it (`crate::digest`).
    #[error("{}: changed since fame wrote it (its SHA-256 is {found}, the directory's .fame.sha256 records {recorded}): damaged, or replaced by another file; `fame verify` lists what can be repaired", path.display())]
    Digest { path: PathBuf, recorded: String, found: String },

    /// Files below a directory that are damaged, each named before (`fame verify`).
    #[error("{}: {count} bad files (listed above)", path.display())]
    Damaged { path: PathBuf, count: usize },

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

/// Whether an error, or any error it came from, is a full disk: ENOSPC, or EDQUOT (a quota). Libraries name
/// it in their own words ("I/O error from writing, or reading a compression stream", "External: ..."), so
/// the chain of sources is searched for the operating system's error.
pub fn is_disk_full(error: &(dyn std::error::Error + 'static)) -> bool {
    let mut cause = Some(error);
    while let Some(e) = cause {
        if let Some(io) = e.downcast_ref::<std::io::Error>() {
            if io.kind() == std::io::ErrorKind::StorageFull || matches!(io.raw_os_error(), Some(libc::ENOSPC | libc::EDQUOT)) {
                return true;
            }
        }
        cause = e.source();
    }
    false
}

impl StorageError {
    /// The error of a write to `path`: [`StorageError::DiskFull`] when `source` is a full disk, `other(source)`
    /// otherwise. Every writer's error goes through here, so a full disk is never reported as damage.
    pub(crate) fn writing<E: std::error::Error + 'static>(path: &Path, source: E, other: impl FnOnce(E) -> StorageError) -> StorageError {
        if is_disk_full(&source) {
            StorageError::DiskFull { path: path.to_path_buf() }
        } else {
            other(source)
        }
    }
}

/// The error of a Parquet writer writing `path`.
pub fn parquet_write(path: &Path) -> impl Fn(parquet::errors::ParquetError) -> StorageError + '_ {
    move |source| StorageError::writing(path, source, |source| StorageError::ParquetWrite { path: path.to_path_buf(), source })
}

/// ", N MiB free" on the file system holding `path` (or its nearest existing parent), when it can be read.
fn free_text(path: &Path) -> String {
    let Some(dir) = path.ancestors().find(|p| p.is_dir()) else { return String::new() };
    let Ok(c) = std::ffi::CString::new(dir.as_os_str().as_encoded_bytes()) else { return String::new() };
    let mut stat: libc::statvfs = unsafe { std::mem::zeroed() };
    // SAFETY: `c` is a valid NUL-terminated path and `stat` a writable statvfs.
    if unsafe { libc::statvfs(c.as_ptr(), &mut stat) } != 0 {
        return String::new();
    }
    let free = stat.f_bavail as u64 * stat.f_frsize as u64;
    let size = if free < 1 << 20 { format!("{} KiB", free >> 10) } else { format!("{:.1} MiB", free as f64 / (1 << 20) as f64) };
    format!(", {size} free on {}", dir.display())
}

/// Attaches a path to `std::io` errors.
pub(crate) trait IoContext<T> {
    fn at(self, path: impl Into<PathBuf>) -> Result<T>;
}

impl<T> IoContext<T> for std::io::Result<T> {
    fn at(self, path: impl Into<PathBuf>) -> Result<T> {
        self.map_err(|source| {
            let path = path.into();
            StorageError::writing(&path.clone(), source, |source| StorageError::Io { path, source })
        })
    }
}
