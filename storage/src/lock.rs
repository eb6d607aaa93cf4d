//! One writer at a time: an advisory OS file lock (`flock`) that every command writing a run, a variant or
//! an output directory holds for as long as it writes. The operating system releases it when the process
//! ends, however it ends, so a `kill -9` never leaves a stale lock behind. Readers take no lock.
//!
//! Where the locks live:
//! - a run: `RUN/.fame.lock`, taken exclusively by the jobs that write the run's own files (`fame run`,
//!   `fame curate RUN`, `fame integrate RUN`, `fame export RUN`, `fame eval RUN`, `fame mcap RUN`,
//!   `fame metrics RUN --save`);
//! - a variant: `RUN/variants/.NAME.lock`, taken exclusively, and the run's lock taken *shared*, so several
//!   variants of one run may be written at once but the run itself does not change under any of them;
//! - a sweep: `DIR/.fame-sweep.lock`, taken exclusively by `fame sweep` (its cells' runs have their own);
//! - any other output (`fame report --out DIR`, `fame mcap --out DIR`, `fame rollout --out FILE`): a hidden
//!   sibling `.NAME.lock`, since the output itself is replaced whole when complete; it is removed when the
//!   writer is done, so nothing is left beside the output.
//!
//! The exclusive holder writes its pid, command line and start time into the lock file, so a second writer
//! is told who holds it. A run's, variant's and sweep's lock files stay (inside what they guard). An
//! output's is removed by its holder while still locked; a writer that opened it just before then finds
//! the path no longer names the file it locked and takes the new one, so two writers never hold two files
//! of one path. A killed writer leaves its output lock file, which the next writer takes and removes.

use std::fs::{File, OpenOptions, TryLockError};
use std::io::{Read, Seek, SeekFrom, Write};
use std::path::{Path, PathBuf};

use crate::error::{IoContext, Result, StorageError};
use crate::layout::RunDir;

/// The lock file of a run directory.
pub const RUN_LOCK: &str = ".fame.lock";

/// The lock file of a sweep directory.
pub const SWEEP_LOCK: &str = ".fame-sweep.lock";

/// A held lock; dropping it (or the process ending) releases it.
#[derive(Debug)]
pub struct WriteLock {
    _files: Vec<File>,
    /// An output lock's file, removed at release (while still held).
    remove: Option<PathBuf>,
}

impl Drop for WriteLock {
    fn drop(&mut self) {
        // Before the files close: the lock is still held while its path goes.
        if let Some(path) = &self.remove {
            let _ = std::fs::remove_file(path);
        }
    }
}

/// How a lock file is held.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Mode {
    Exclusive,
    Shared,
}

impl WriteLock {
    /// The exclusive lock of a run: for jobs that write the run's own files.
    pub fn run(run: &RunDir) -> Result<WriteLock> {
        std::fs::create_dir_all(run.root()).at(run.root())?;
        let file = take(&run.root().join(RUN_LOCK), Mode::Exclusive, || holder_of_run(run))?;
        Ok(WriteLock { _files: vec![file], remove: None })
    }

    /// The lock of a variant `run/variants/name`: exclusive on the variant, shared on the run.
    pub fn variant(run: &RunDir, name: &str) -> Result<WriteLock> {
        let variants = run.root().join("variants");
        std::fs::create_dir_all(&variants).at(&variants)?;
        let shared = take(&run.root().join(RUN_LOCK), Mode::Shared, || holder(&run.root().join(RUN_LOCK)))?;
        let own = sibling_lock_path(run.variant(name).root());
        let exclusive = take(&own, Mode::Exclusive, || holder(&own))?;
        Ok(WriteLock { _files: vec![shared, exclusive], remove: None })
    }

    /// The exclusive lock of a sweep directory (`fame sweep`): `DIR/.fame-sweep.lock`. Each cell's run has
    /// its own lock, taken by its `fame run`.
    pub fn sweep(dir: &Path) -> Result<WriteLock> {
        std::fs::create_dir_all(dir).at(dir)?;
        let lock = dir.join(SWEEP_LOCK);
        let file = take(&lock, Mode::Exclusive, || holder(&lock))?;
        Ok(WriteLock { _files: vec![file], remove: None })
    }

    /// The exclusive lock of an output outside any run (a directory or a file replaced whole): the hidden
    /// sibling `.NAME.lock`.
    pub fn output(path: &Path) -> Result<WriteLock> {
        let lock = sibling_lock_path(path);
        if let Some(parent) = lock.parent().filter(|p| !p.as_os_str().is_empty()) {
            std::fs::create_dir_all(parent).at(parent)?;
        }
        // The path may have been removed by the holder that just finished: take the file it names now.
        for _ in 0..100 {
            let file = take(&lock, Mode::Exclusive, || holder(&lock))?;
            if names(&lock, &file) {
                return Ok(WriteLock { _files: vec![file], remove: Some(lock) });
            }
        }
        Err(StorageError::Locked { path: lock.clone(), holder: "writers that keep replacing its lock file".into() })
    }
}

/// Whether `path` still names the open `file` (the same inode; on other systems, that it exists).
fn names(path: &Path, file: &File) -> bool {
    #[cfg(unix)]
    {
        use std::os::unix::fs::MetadataExt;
        matches!((std::fs::metadata(path), file.metadata()), (Ok(a), Ok(b)) if a.ino() == b.ino() && a.dev() == b.dev())
    }
    #[cfg(not(unix))]
    {
        let _ = file;
        path.exists()
    }
}

/// `.NAME.lock` beside `path` (for a variant, `RUN/variants/.NAME.lock`).
pub fn sibling_lock_path(path: &Path) -> PathBuf {
    crate::layout::hidden_sibling(path, "lock")
}

/// Opens (creating) and locks `path` without waiting; `who` describes the holder when it is taken.
fn take(path: &Path, mode: Mode, who: impl FnOnce() -> String) -> Result<File> {
    // Not truncated on open: the file holds the current holder's record until this process owns it.
    let mut file = OpenOptions::new().read(true).write(true).create(true).truncate(false).open(path).at(path)?;
    let taken = match mode {
        Mode::Exclusive => file.try_lock(),
        Mode::Shared => file.try_lock_shared(),
    };
    match taken {
        Ok(()) => {}
        Err(TryLockError::WouldBlock) => {
            return Err(StorageError::Locked { path: path.to_path_buf(), holder: who() });
        }
        Err(TryLockError::Error(e)) => return Err(StorageError::Io { path: path.to_path_buf(), source: e }),
    }
    if mode == Mode::Exclusive {
        let args: Vec<String> = std::env::args().collect();
        let record = format!("pid {} since {}: {}\n", std::process::id(), crate::manifest::now(), args.join(" "));
        file.set_len(0).at(path)?;
        file.seek(SeekFrom::Start(0)).at(path)?;
        file.write_all(record.as_bytes()).at(path)?;
        file.flush().at(path)?;
    }
    Ok(file)
}

/// The holder's record in a lock file.
fn holder(path: &Path) -> String {
    let mut text = String::new();
    let _ = File::open(path).and_then(|mut f| f.read_to_string(&mut text));
    match text.trim() {
        "" => "another process".into(),
        t => t.to_string(),
    }
}

/// Who keeps a run's lock from being taken exclusively: its exclusive holder, or the writers of its variants
/// (each of which holds the run's lock shared and its own exclusively).
fn holder_of_run(run: &RunDir) -> String {
    let lock = run.root().join(RUN_LOCK);
    let shared_only = File::open(&lock).is_ok_and(|f| {
        let ok = f.try_lock_shared().is_ok();
        let _ = f.unlock();
        ok
    });
    if !shared_only {
        return holder(&lock);
    }
    let mut writers = Vec::new();
    for entry in std::fs::read_dir(run.root().join("variants")).into_iter().flatten().flatten() {
        let name = entry.file_name().to_string_lossy().into_owned();
        if name.starts_with('.') && name.ends_with(".lock") {
            let held = File::open(entry.path()).is_ok_and(|f| {
                let free = f.try_lock_shared().is_ok();
                let _ = f.unlock();
                !free
            });
            if held {
                writers.push(format!("variant {}: {}", &name[1..name.len() - 5], holder(&entry.path())));
            }
        }
    }
    if writers.is_empty() {
        "a job writing a variant of this run".into()
    } else {
        writers.join("; ")
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// An output's lock refuses a second writer while held and leaves nothing beside the output once
    /// released; a lock file a killed writer left is taken and removed by the next.
    #[test]
    fn an_output_lock_is_exclusive_and_leaves_no_file() {
        let dir = tempfile::tempdir().unwrap();
        let out = dir.path().join("report");
        let lock_file = sibling_lock_path(&out);
        let held = WriteLock::output(&out).unwrap();
        assert!(lock_file.exists());
        let err = WriteLock::output(&out).unwrap_err().to_string();
        assert!(err.contains(&std::process::id().to_string()), "names the holder: {err}");
        drop(held);
        assert!(!lock_file.exists(), "the lock file is removed at release");
        std::fs::write(&lock_file, "pid 4242 since then: fame report (killed)\n").unwrap();
        drop(WriteLock::output(&out).unwrap());
        assert!(!lock_file.exists());
        // A writer that opened the file before its holder removed it locks the removed file, sees that the
        // path no longer names it, and takes the path's own.
        let stale = OpenOptions::new().read(true).write(true).create(true).truncate(false).open(&lock_file).unwrap();
        std::fs::remove_file(&lock_file).unwrap();
        std::fs::write(&lock_file, "").unwrap();
        assert!(!names(&lock_file, &stale));
        let again = WriteLock::output(&out).unwrap();
        assert!(stale.try_lock().is_ok(), "the stale file is not the one held");
        drop(again);
        assert!(!lock_file.exists());
    }
}
