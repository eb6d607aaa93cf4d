//! `manifest.json`: the resolved configuration of a run and the status of every task and artifact, rewritten
//! atomically after every change so that a reader (or `--resume`) always sees a consistent state.

use std::collections::BTreeMap;
use std::time::SystemTime;

use serde::{Deserialize, Serialize};

use crate::atomic;
use crate::error::{Result, StorageError};
use crate::layout::RunDir;
use crate::spaces::Spaces;

pub const MANIFEST_VERSION: u32 = 1;

/// The definitions of the methods and settings a run made now uses ([`Manifest::definitions`]):
/// docs/FIDELITY.md says what each revision changed.
pub const DEFINITIONS: u32 = 3;

/// The most tasks a run's sequence may have: task positions and indices are stored as 16-bit numbers
/// (`u16`, the partition directories and every table's `task_position`).
pub const MAX_TASKS: usize = u16::MAX as usize;

/// The definitions of a run whose manifest names none: one made before revision 2.
fn first_definitions() -> u32 {
    1
}

/// Progress of a task or an artifact.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Status {
    Pending,
    Running,
    Complete,
    Failed,
}

/// One task of the sequence.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct TaskEntry {
    /// Position in the sequence, from 0 (the `task` partition of `steps` and `episodes`).
    pub position: u16,
    /// Index among the run's distinct tasks (a task met twice has one index).
    pub task_index: u16,
    /// Environment id, e.g. `minatar/breakout`.
    pub name: String,
    /// Environment steps budgeted for the task.
    pub steps: u64,
    pub status: Status,
    /// Environment steps finished so far.
    #[serde(default)]
    pub steps_done: u64,
}

/// A file or directory the run produced, keyed in [`Manifest::artifacts`] by its path in the run directory.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Artifact {
    pub status: Status,
    /// Rows, for tables.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub rows: Option<u64>,
    pub updated: String,
    /// The files and directories (paths in the run) a job outside the loop is writing or wrote: a job killed
    /// while it was `running` is repaired by removing exactly these.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub files: Vec<String>,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Manifest {
    pub format_version: u32,
    pub run_id: String,
    pub created: String,
    pub updated: String,
    /// The method, e.g. `fame`, `reset`, `finetune`.
    pub method: String,
    pub seed: u64,
    pub spaces: Spaces,
    pub sequence: Vec<TaskEntry>,
    pub status: Status,
    /// The resolved configuration, as the program read it with every default filled in.
    pub config: serde_json::Value,
    /// Versions of fame and of what it ran against (crates, Python packages).
    pub versions: BTreeMap<String, String>,
    /// Which definitions of the methods (what LargeBuffer, MultiHead, FAME's meta start, PT-DQN's loss
    /// are) the run was made with: [`DEFINITIONS`] for a new run, 1 for a manifest written before the
    /// field existed. A reader of the config fills in what that revision meant for every option the
    /// stored config does not name (`fame_pipeline::config`), so an old run is read as what it was.
    #[serde(default = "first_definitions")]
    pub definitions: u32,
    #[serde(default)]
    pub artifacts: BTreeMap<String, Artifact>,
}

/// The current time as RFC 3339 (UTC, seconds).
pub fn now() -> String {
    humantime::format_rfc3339_seconds(SystemTime::now()).to_string()
}

impl Manifest {
    /// For every task index met at positions `0..=k`, the last position that trained it: the task whose
    /// network plays that index at checkpoint k (a network of a head, mask or column per task).
    pub fn last_positions(&self, k: u16) -> BTreeMap<u16, u16> {
        self.sequence[..=k as usize].iter().map(|t| (t.task_index, t.position)).collect()
    }

    /// A fresh manifest of a run about to start: every task pending.
    pub fn new(run_id: &str, method: &str, seed: u64, spaces: Spaces, tasks: Vec<(u16, String, u64)>) -> Self {
        let t = now();
        let sequence = tasks
            .into_iter()
            .enumerate()
            .map(|(i, (task_index, name, steps))| TaskEntry {
                position: i as u16,
                task_index,
                name,
                steps,
                status: Status::Pending,
                steps_done: 0,
            })
            .collect();
        Manifest {
            format_version: MANIFEST_VERSION,
            run_id: run_id.into(),
            created: t.clone(),
            updated: t,
            method: method.into(),
            seed,
            spaces,
            sequence,
            status: Status::Pending,
            config: serde_json::Value::Null,
            versions: BTreeMap::from([("fame".to_string(), env!("CARGO_PKG_VERSION").to_string())]),
            definitions: DEFINITIONS,
            artifacts: BTreeMap::new(),
        }
    }

    /// Reads and checks a run's manifest. A missing or malformed file is an error naming it and the fault.
    pub fn load(run: &RunDir) -> Result<Manifest> {
        let path = run.manifest_path();
        let text = match std::fs::read_to_string(&path) {
            Ok(t) => t,
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => {
                return Err(StorageError::ManifestMissing { path })
            }
            Err(source) => return Err(StorageError::Io { path, source }),
        };
        let invalid = |detail: String| StorageError::ManifestInvalid { path: path.clone(), detail };
        let manifest: Manifest = serde_json::from_str(&text).map_err(|e| invalid(e.to_string()))?;
        if manifest.format_version != MANIFEST_VERSION {
            return Err(invalid(format!(
                "format_version {} is not {MANIFEST_VERSION}, the version this fame reads",
                manifest.format_version
            )));
        }
        manifest.spaces.check().map_err(|e| invalid(format!("spaces: {e}")))?;
        if manifest.sequence.is_empty() {
            return Err(invalid("the sequence is empty: a run has at least one task".into()));
        }
        if manifest.sequence.len() > MAX_TASKS {
            return Err(invalid(format!("{} tasks: at most {MAX_TASKS} (positions are 16-bit)", manifest.sequence.len())));
        }
        if manifest.method.trim().is_empty() {
            return Err(invalid("no method".into()));
        }
        let distinct = manifest.sequence.len();
        for (i, task) in manifest.sequence.iter().enumerate() {
            if task.position as usize != i {
                return Err(invalid(format!("sequence[{i}] has position {}, expected {i}", task.position)));
            }
            if task.task_index as usize >= distinct {
                return Err(invalid(format!("sequence[{i}] has task_index {}, but the run has {distinct} tasks", task.task_index)));
            }
            if task.name.trim().is_empty() {
                return Err(invalid(format!("sequence[{i}] has no environment id")));
            }
            if task.steps == 0 || task.steps_done > task.steps {
                return Err(invalid(format!(
                    "sequence[{i}] has {} of {} steps done: a task has a positive budget and never more steps done",
                    task.steps_done, task.steps
                )));
            }
        }
        Ok(manifest)
    }

    /// Writes the manifest atomically (stamping `updated`).
    pub fn save(&mut self, run: &RunDir) -> Result<()> {
        self.updated = now();
        std::fs::create_dir_all(run.root())
            .map_err(|source| StorageError::Io { path: run.root().to_path_buf(), source })?;
        let text = serde_json::to_string_pretty(self).expect("a manifest serialises");
        atomic::write_file(&run.manifest_path(), text.as_bytes())
    }

    /// Records the status of an artifact (a path relative to the run directory).
    pub fn set_artifact(&mut self, key: &str, status: Status, rows: Option<u64>) {
        self.artifacts.insert(key.to_string(), Artifact { status, rows, updated: now(), files: Vec::new() });
    }

    /// Records the status of an artifact made of the given files (paths relative to the run directory).
    pub fn set_artifact_files(&mut self, key: &str, status: Status, files: Vec<String>) {
        self.artifacts.insert(key.to_string(), Artifact { status, rows: None, updated: now(), files });
    }
}
