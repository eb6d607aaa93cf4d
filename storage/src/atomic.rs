//! Atomic finalisation: a file is written under a temporary name, synced, and renamed when complete, so a
//! crash never leaves a partial file under a finished name.

use std::fs::{self, File};
use std::io::Write;
use std::path::Path;

use crate::error::{IoContext, Result};
use crate::layout::temporary_name;

/// Writes `bytes` to `path` atomically (replacing any previous file only once the new one is complete).
pub fn write_file(path: &Path, bytes: &[u8]) -> Result<()> {
    let tmp = temporary_path(path);
    {
        let mut f = File::create(&tmp).at(&tmp)?;
        f.write_all(bytes).at(&tmp)?;
        f.sync_all().at(&tmp)?;
    }
    commit(&tmp, path)
}

/// The temporary sibling of a final path.
pub fn temporary_path(path: &Path) -> std::path::PathBuf {
    let name = path.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default();
    path.with_file_name(temporary_name(&name))
}

/// Renames a complete temporary file or directory to its final name and syncs the parent directory.
pub fn commit(tmp: &Path, path: &Path) -> Result<()> {
    fs::rename(tmp, path).at(path)?;
    if let Some(parent) = path.parent() {
        // Syncing the directory makes the rename itself durable; not every platform allows it.
        if let Ok(dir) = File::open(parent) {
            let _ = dir.sync_all();
        }
    }
    Ok(())
}
