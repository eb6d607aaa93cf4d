//! The two steps every durable write here takes, below [`crate::atomic`] and [`crate::digest`], which both
//! use them: a file written whole and synced under a temporary name, and a rename made durable by syncing
//! its directory.

use std::fs::{self, File};
use std::io::Write;
use std::path::Path;

use crate::error::{IoContext, Result};

/// Writes `bytes` to `tmp` and syncs it.
pub(crate) fn write_synced(tmp: &Path, bytes: &[u8]) -> Result<()> {
    let mut f = File::create(tmp).at(tmp)?;
    f.write_all(bytes).at(tmp)?;
    f.sync_all().at(tmp)
}

/// Renames `tmp` to `path` and syncs the directory.
pub(crate) fn rename_synced(tmp: &Path, path: &Path) -> Result<()> {
    fs::rename(tmp, path).at(path)?;
    sync_parent(path);
    Ok(())
}

/// Syncing the directory makes a rename itself durable; not every platform allows it.
pub(crate) fn sync_parent(path: &Path) {
    if let Some(parent) = path.parent() {
        if let Ok(dir) = File::open(parent) {
            let _ = dir.sync_all();
        }
    }
}
