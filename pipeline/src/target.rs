//! Where a batch job writes, and the lock it holds while it does: the run itself (its write lock) or one of
//! its variants (the variant's lock, the run's shared), after checking that nothing on the way is a symbolic
//! link (`fame_storage::lock`, `fame_storage::guard`; DESIGN.md, "Data safety").

use std::path::Path;

use fame_storage::{guard, RunDir, WriteLock};

use crate::Result;

/// A run or a variant, locked for writing for as long as this value lives.
pub struct Target {
    pub dir: RunDir,
    _lock: WriteLock,
}

impl Target {
    /// The run, or its variant `name` (created by the job if it does not exist).
    pub fn lock(run: &RunDir, variant: Option<&str>) -> Result<Target> {
        Self::open(run, variant, false)
    }

    /// The run, or its variant `name`, which must exist (export, eval, metrics).
    pub fn existing(run: &RunDir, variant: Option<&str>) -> Result<Target> {
        Self::open(run, variant, true)
    }

    fn open(run: &RunDir, variant: Option<&str>, must_exist: bool) -> Result<Target> {
        let (dir, lock) = match variant {
            None => (run.clone(), guard::lock_run(run)?),
            Some(name) => guard::lock_variant(run, name, must_exist)?,
        };
        Ok(Target { dir, _lock: lock })
    }

    pub fn is_variant(&self, run: &RunDir) -> bool {
        self.dir != *run
    }
}

/// Removes the temporary files a killed writer left in `dir` (names of fame's own temporary pattern: a
/// hidden `.NAME.tmp` or `.NAME.tmp-PID-N`). Only called under the directory's write lock, so no live
/// writer owns them.
pub(crate) fn remove_stale_temporaries(dir: &Path) -> Result<()> {
    for entry in std::fs::read_dir(dir).into_iter().flatten().flatten() {
        let ours = fame_storage::layout::is_temporary(&entry.file_name().to_string_lossy());
        if ours && entry.file_type().is_ok_and(|t| t.is_file()) {
            std::fs::remove_file(entry.path()).map_err(|source| crate::PipelineError::Io { path: entry.path(), source })?;
        }
    }
    Ok(())
}
