//! Atomic finalisation: a file is written under a temporary name, synced, and renamed when complete, so a
//! crash never leaves a partial file under a finished name; a directory is replaced whole by building its
//! successor in a hidden sibling and exchanging the two.

use std::fs;
use std::path::{Path, PathBuf};

use crate::digest;
use crate::durable::{rename_synced, sync_parent, write_synced};
use crate::error::{IoContext, Result};
use crate::layout::hidden_sibling;

/// Writes `bytes` to `path` atomically (replacing any previous file only once the new one is complete), and
/// records its digest in the directory's ledger ([`crate::digest`]).
pub fn write_file(path: &Path, bytes: &[u8]) -> Result<()> {
    let tmp = temporary_path(path);
    write_synced(&tmp, bytes)?;
    commit_digest(&tmp, path, &digest::sha256(bytes))
}

/// The temporary sibling of a final path.
pub fn temporary_path(path: &Path) -> PathBuf {
    hidden_sibling(path, "tmp")
}

/// Renames a complete temporary file or directory to its final name and syncs the parent directory. A file
/// is recorded in its directory's ledger ([`crate::digest`]); a directory carries its own ledgers.
pub fn commit(tmp: &Path, path: &Path) -> Result<()> {
    if fs::symlink_metadata(tmp).at(tmp)?.is_file() {
        return commit_digest(tmp, path, &digest::sha256_file(tmp)?);
    }
    rename_synced(tmp, path)
}

/// Commits the file `tmp`, whose contents have the SHA-256 `sha256`, as `path`: a file it replaces stays
/// valid in the ledger until the rename has happened, so a writer killed at any moment leaves a file that
/// matches its ledger.
fn commit_digest(tmp: &Path, path: &Path, sha256: &str) -> Result<()> {
    digest::expect(path, sha256)?;
    rename_synced(tmp, path)?;
    digest::record(path, sha256)
}

/// The hidden sibling a whole-directory replacement of `dir` is built in: `.NAME.new`.
pub fn staging_path(dir: &Path) -> PathBuf {
    hidden_sibling(dir, "new")
}

/// Where the fallback of [`replace_dir`] parks the old directory for an instant: `.NAME.old`.
fn parked_path(dir: &Path) -> PathBuf {
    hidden_sibling(dir, "old")
}

/// A fresh, empty staging directory for `dir` (what an interrupted replacement left there is removed:
/// never complete, it is this job's own).
pub fn fresh_staging(dir: &Path) -> Result<PathBuf> {
    recover_replace(dir)?;
    let staged = staging_path(dir);
    fs::create_dir_all(&staged).at(&staged)?;
    Ok(staged)
}

/// Replaces the directory `dir` whole with `staged` (its complete successor, built by the caller at
/// [`staging_path`]), so a reader sees the old directory or the new one, never a mixture. On Linux the two
/// are exchanged in one `renameat2(RENAME_EXCHANGE)`; elsewhere (or where the file system refuses it) by two
/// renames that [`recover_replace`] finishes or undoes after a crash. The old directory is then removed.
pub fn replace_dir(staged: &Path, dir: &Path) -> Result<()> {
    if !dir.exists() {
        return commit(staged, dir);
    }
    if exchange(staged, dir).is_ok() {
        sync_parent(dir);
        // `staged` now holds the old directory.
        return fs::remove_dir_all(staged).at(staged);
    }
    let parked = parked_path(dir);
    fs::rename(dir, &parked).at(dir)?;
    fs::rename(staged, dir).at(dir)?;
    sync_parent(dir);
    fs::remove_dir_all(&parked).at(&parked)
}

/// Clears what an interrupted [`replace_dir`] of `dir` left: a staging directory goes (it was either never
/// complete, or it holds the old directory after an exchange); a parked old directory is put back when `dir`
/// is missing (the crash fell between the two renames) and removed otherwise.
pub fn recover_replace(dir: &Path) -> Result<()> {
    let parked = parked_path(dir);
    if parked.exists() {
        if dir.exists() {
            fs::remove_dir_all(&parked).at(&parked)?;
        } else {
            fs::rename(&parked, dir).at(dir)?;
        }
    }
    let staged = staging_path(dir);
    if staged.exists() {
        fs::remove_dir_all(&staged).at(&staged)?;
    }
    Ok(())
}

/// Renames `tmp` to `path` only if `path` does not exist (an error naming `path` otherwise), atomically:
/// two writers can never both think they created it.
pub fn commit_new(tmp: &Path, path: &Path) -> Result<()> {
    // A hard link fails if the name exists; the temporary name then goes.
    match fs::hard_link(tmp, path) {
        Ok(()) => {
            fs::remove_file(tmp).at(tmp)?;
            sync_parent(path);
            Ok(())
        }
        Err(e) if e.kind() == std::io::ErrorKind::AlreadyExists => {
            let _ = fs::remove_file(tmp);
            Err(crate::error::StorageError::NotOwned {
                path: path.to_path_buf(),
                detail: "exists already; fame does not replace a file it did not write: choose a new path".into(),
            })
        }
        Err(e) => Err(crate::error::StorageError::Io { path: path.to_path_buf(), source: e }),
    }
}

/// Exchanges two paths atomically (Linux `renameat2` with `RENAME_EXCHANGE`).
#[cfg(target_os = "linux")]
fn exchange(a: &Path, b: &Path) -> std::io::Result<()> {
    use std::ffi::CString;
    use std::os::unix::ffi::OsStrExt;
    let a = CString::new(a.as_os_str().as_bytes())?;
    let b = CString::new(b.as_os_str().as_bytes())?;
    const RENAME_EXCHANGE: libc::c_uint = 2;
    // SAFETY: both paths are valid NUL-terminated strings for the duration of the call; the raw syscall is
    // used so that an older glibc without the `renameat2` wrapper still works.
    let r = unsafe { libc::syscall(libc::SYS_renameat2, libc::AT_FDCWD, a.as_ptr(), libc::AT_FDCWD, b.as_ptr(), RENAME_EXCHANGE) };
    if r == 0 {
        Ok(())
    } else {
        Err(std::io::Error::last_os_error())
    }
}

#[cfg(not(target_os = "linux"))]
fn exchange(_: &Path, _: &Path) -> std::io::Result<()> {
    Err(std::io::Error::new(std::io::ErrorKind::Unsupported, "no atomic exchange on this platform"))
}
