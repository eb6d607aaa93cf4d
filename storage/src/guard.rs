//! What a command may touch. The rule of the whole program (DESIGN.md, "Data safety"): a command deletes or
//! replaces only files it created in this invocation or that the run's layout names as its own; never a
//! directory it did not create; never through a symbolic link. This module holds the checks that make it so:
//! no link inside what a job writes, variant names that stay inside the run, and output directories that a
//! command replaces whole only when it wrote them (a record of its files, `.fame-output.json`, says so).

use std::collections::BTreeSet;
use std::fs;
use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use crate::atomic;
use crate::error::{IoContext, Result, StorageError};
use crate::layout::{RunDir, MANIFEST};
use crate::lock::WriteLock;

/// The record an output directory carries of the command that wrote it and its files.
pub const OUTPUT_RECORD: &str = ".fame-output.json";

/// Fails on the first symbolic link at `root` or below it (not following links). `skip` names entries of
/// `root` whose contents are not checked (they are checked by the jobs that write them).
pub fn check_no_links(root: &Path, skip: &[&str]) -> Result<()> {
    let mut stack = vec![(root.to_path_buf(), true)];
    while let Some((dir, top)) = stack.pop() {
        let entries = match fs::read_dir(&dir) {
            Ok(e) => e,
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => continue,
            Err(source) => return Err(StorageError::Io { path: dir, source }),
        };
        for entry in entries {
            let entry = entry.at(&dir)?;
            let kind = entry.file_type().at(entry.path())?;
            if kind.is_symlink() {
                return Err(StorageError::Symlink { path: entry.path() });
            }
            let name = entry.file_name();
            if kind.is_dir() && !(top && skip.iter().any(|s| name == *s)) {
                stack.push((entry.path(), false));
            }
        }
    }
    Ok(())
}

/// Fails if `path` itself is a symbolic link.
pub fn check_not_link(path: &Path) -> Result<()> {
    match fs::symlink_metadata(path) {
        Ok(m) if m.file_type().is_symlink() => Err(StorageError::Symlink { path: path.to_path_buf() }),
        _ => Ok(()),
    }
}

/// A variant name is one plain directory name (no separators, not hidden, not `..`).
pub fn check_variant_name(name: &str) -> Result<()> {
    let bad = name.is_empty()
        || name.contains(['/', '\\', '\0'])
        || name.starts_with('.')
        || name.len() > 200
        || Path::new(name).is_absolute();
    if bad {
        return Err(StorageError::Variant {
            name: name.into(),
            detail: "use a plain directory name (letters, digits, `-`, `_`; no `/`, no leading `.`): a variant lives \
                     in RUN/variants/NAME"
                .into(),
        });
    }
    Ok(())
}

/// The variant directory `run/variants/name` after checking its name.
pub fn variant(run: &RunDir, name: &str) -> Result<RunDir> {
    check_variant_name(name)?;
    Ok(run.variant(name))
}

/// A variant that must already exist (for the jobs that read or rewrite one: export, eval, metrics).
pub fn existing_variant(run: &RunDir, name: &str) -> Result<RunDir> {
    let dir = variant(run, name)?;
    check_not_link(&run.root().join("variants"))?;
    check_not_link(dir.root())?;
    if !dir.root().is_dir() {
        let mut known: Vec<String> = fs::read_dir(run.root().join("variants"))
            .into_iter()
            .flatten()
            .flatten()
            .map(|e| e.file_name().to_string_lossy().into_owned())
            .filter(|n| !n.starts_with('.'))
            .collect();
        known.sort();
        let detail = if known.is_empty() {
            format!("no such variant of the run {} (it has none)", run.root().display())
        } else {
            format!("no such variant of the run {} (its variants: {})", run.root().display(), known.join(", "))
        };
        return Err(StorageError::Variant { name: name.into(), detail });
    }
    Ok(dir)
}

/// Takes a run's write lock for a job that writes the run's own files, and checks that nothing in the run
/// (but inside its variants, which their own jobs check) is a symbolic link.
pub fn lock_run(run: &RunDir) -> Result<WriteLock> {
    let lock = WriteLock::run(run)?;
    check_no_links(run.root(), &["variants"])?;
    Ok(lock)
}

/// Takes the write lock of the variant `name` of `run` (which must exist when `must_exist`: the jobs that
/// rewrite one), checking its name and that no link lies on the way or inside it.
pub fn lock_variant(run: &RunDir, name: &str, must_exist: bool) -> Result<(RunDir, WriteLock)> {
    let dir = if must_exist { existing_variant(run, name)? } else { variant(run, name)? };
    check_not_link(&run.root().join("variants"))?;
    let lock = WriteLock::variant(run, name)?;
    check_not_link(dir.root())?;
    check_no_links(dir.root(), &[])?;
    Ok((dir, lock))
}

/// Claims a directory for a new run and takes its write lock: it must not exist, or be empty but for the
/// run's lock file; a directory that holds a run is refused with `resume_hint`, any other non-empty one
/// because fame does not mix a run with files it did not write (or delete them).
pub fn new_run(run: &RunDir, resume_hint: &str) -> Result<WriteLock> {
    // Checked before the lock file is made (not to leave one in a stranger's directory) and again under it.
    check_new_run(run, resume_hint)?;
    let lock = WriteLock::run(run)?;
    check_new_run(run, resume_hint)?;
    Ok(lock)
}

fn check_new_run(run: &RunDir, resume_hint: &str) -> Result<()> {
    let dir = run.root();
    if run.manifest_path().exists() {
        return Err(StorageError::NotOwned { path: dir.to_path_buf(), detail: format!("already holds a run: {resume_hint}") });
    }
    let mut found = entries_except(dir, &[crate::lock::RUN_LOCK])?;
    if found.is_empty() {
        return Ok(());
    }
    let more = found.len() > 5;
    found.truncate(5);
    Err(StorageError::NotOwned {
        path: dir.to_path_buf(),
        detail: format!(
            "is not empty ({}{}) and holds no fame run (no {MANIFEST}): a new run goes into a new or empty directory, \
             and fame neither mixes a run with files it did not write nor deletes them",
            found.join(", "),
            if more { ", ..." } else { "" }
        ),
    })
}

/// The names of the entries of `dir` but `own` (its writer's lock file), sorted; none when `dir` does not
/// exist. What a writer that takes only a new or empty directory finds there that is not its own.
pub fn entries_except(dir: &Path, own: &[&str]) -> Result<Vec<String>> {
    let mut found: Vec<String> = match fs::read_dir(dir) {
        Ok(entries) => entries.flatten().map(|e| e.file_name().to_string_lossy().into_owned()).filter(|n| !own.contains(&n.as_str())).collect(),
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(Vec::new()),
        Err(source) => return Err(StorageError::Io { path: dir.to_path_buf(), source }),
    };
    found.sort();
    Ok(found)
}

/// Every file below `dir`, as paths relative to it, sorted; a symbolic link below it is an error.
pub fn files_below(dir: &Path) -> Result<BTreeSet<String>> {
    let mut out = BTreeSet::new();
    let mut stack = vec![dir.to_path_buf()];
    while let Some(d) = stack.pop() {
        for entry in fs::read_dir(&d).at(&d)? {
            let entry = entry.at(&d)?;
            let kind = entry.file_type().at(entry.path())?;
            if kind.is_symlink() {
                return Err(StorageError::Symlink { path: entry.path() });
            }
            if kind.is_dir() {
                stack.push(entry.path());
            } else {
                let rel = entry.path().strip_prefix(dir).expect("below dir").to_string_lossy().into_owned();
                out.insert(rel);
            }
        }
    }
    Ok(out)
}

#[derive(Serialize, Deserialize)]
struct OutputRecord {
    command: String,
    files: Vec<String>,
    created: String,
}

/// An output directory that a command writes whole (a report, a bag, a dataset export): the command builds
/// it in a hidden staging sibling and, once complete, puts it in place of the old one in one exchange. It
/// may replace only a directory that is absent, empty, or written earlier by the same command (its
/// `.fame-output.json` lists every file in it); anything else is refused before any work is done.
pub struct OutputDir {
    dir: PathBuf,
    staged: PathBuf,
    command: &'static str,
    legacy: &'static [&'static str],
    _lock: Option<WriteLock>,
}

impl OutputDir {
    /// Claims `dir` for `command`. `legacy` names the files an earlier fame wrote there without a record (so
    /// its old outputs can still be replaced). `lock`: take the sibling lock (outputs outside a run; inside a
    /// run the caller holds the run's lock).
    pub fn claim(dir: &Path, command: &'static str, legacy: &'static [&'static str], lock: bool) -> Result<OutputDir> {
        let mut out = OutputDir { dir: dir.to_path_buf(), staged: atomic::staging_path(dir), command, legacy, _lock: None };
        // Checked before anything is created beside it, and again once it is locked.
        out.check_replaceable()?;
        if lock {
            out._lock = Some(WriteLock::output(dir)?);
        }
        atomic::recover_replace(dir)?;
        out.check_replaceable()?;
        fs::create_dir_all(&out.staged).at(&out.staged)?;
        Ok(out)
    }

    /// Where the new contents are written.
    pub fn staged(&self) -> &Path {
        &self.staged
    }

    /// The final directory.
    pub fn dir(&self) -> &Path {
        &self.dir
    }

    fn check_replaceable(&self) -> Result<()> {
        let dir = &self.dir;
        check_not_link(dir)?;
        let meta = match fs::metadata(dir) {
            Ok(m) => m,
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(()),
            Err(source) => return Err(StorageError::Io { path: dir.clone(), source }),
        };
        let refuse = |detail: String| Err(StorageError::NotOwned { path: dir.clone(), detail });
        if !meta.is_dir() {
            return refuse(format!("is a file, not a directory `fame {}` wrote: choose another output directory", self.command));
        }
        let found = files_below(dir)?;
        if found.is_empty() {
            return Ok(());
        }
        let record = match fs::read_to_string(dir.join(OUTPUT_RECORD)) {
            Ok(text) => match serde_json::from_str::<OutputRecord>(&text) {
                Ok(r) => Some(r),
                Err(e) => return refuse(format!("{OUTPUT_RECORD} is unreadable ({e}); remove the directory yourself or choose another")),
            },
            Err(_) => None,
        };
        // A run directory only as this command's own output (`fame dataset import`'s run), never a run that
        // `fame run` made.
        if dir.join(MANIFEST).exists() && record.as_ref().is_none_or(|r| r.command != self.command) {
            return refuse(format!("is a fame run directory; `fame {}` writes its output into a new or empty directory", self.command));
        }
        let owned: BTreeSet<String> = match record {
            // The record and the ledger beside it are written after the files are listed.
            Some(r) if r.command == self.command => r.files.into_iter().chain([OUTPUT_RECORD.to_string(), crate::digest::LEDGER.to_string()]).collect(),
            Some(r) => return refuse(format!("was written by `fame {}`, not `fame {}`: choose another output directory", r.command, self.command)),
            None => self.legacy.iter().map(|s| s.to_string()).collect(),
        };
        let foreign: Vec<&String> = found.iter().filter(|f| !owned.contains(*f)).collect();
        if foreign.is_empty() {
            return Ok(());
        }
        let shown: Vec<&str> = foreign.iter().take(5).map(|s| s.as_str()).collect();
        refuse(format!(
            "is not empty and holds {} file{} that `fame {}` did not write here ({}{}); fame replaces only its own \
             outputs: choose a new or empty directory",
            foreign.len(),
            if foreign.len() == 1 { "" } else { "s" },
            self.command,
            shown.join(", "),
            if foreign.len() > shown.len() { ", ..." } else { "" }
        ))
    }

    /// Records the staged files and puts the staged directory in place of the old one (checked again: it
    /// may have changed while the command worked).
    pub fn commit(self) -> Result<PathBuf> {
        let files: Vec<String> = files_below(&self.staged)?.into_iter().filter(|f| f != OUTPUT_RECORD).collect();
        let record = OutputRecord { command: self.command.into(), files, created: crate::manifest::now() };
        let text = serde_json::to_string_pretty(&record).expect("a record serialises");
        atomic::write_file(&self.staged.join(OUTPUT_RECORD), text.as_bytes())?;
        self.check_replaceable()?;
        atomic::replace_dir(&self.staged, &self.dir)?;
        Ok(self.dir.clone())
    }
}
