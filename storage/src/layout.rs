//! Where everything lives in a run directory.

use std::path::{Path, PathBuf};

use crate::schema::Table;

pub const MANIFEST: &str = "manifest.json";
/// The directories of the warm-up and integration records.
pub const WARMUP_DIR: &str = "warmup";
pub const INTEGRATION_DIR: &str = "integration";

/// A run directory (or a variant directory under `variants/`, which has the same shape for what it holds).
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct RunDir {
    root: PathBuf,
}

impl RunDir {
    pub fn new(root: impl Into<PathBuf>) -> Self {
        RunDir { root: root.into() }
    }

    pub fn root(&self) -> &Path {
        &self.root
    }

    pub fn manifest_path(&self) -> PathBuf {
        self.root.join(MANIFEST)
    }

    pub fn table_dir(&self, table: Table) -> PathBuf {
        self.root.join(table.name())
    }

    /// The directory of one Hive partition, e.g. `steps/task=03`; the table's own directory when it is not
    /// partitioned.
    pub fn partition_dir(&self, table: Table, value: u16) -> PathBuf {
        match table.partition_key() {
            Some(key) => self.table_dir(table).join(format!("{key}={value:02}")),
            None => self.table_dir(table),
        }
    }

    pub fn checkpoints_dir(&self) -> PathBuf {
        self.root.join("checkpoints")
    }

    /// The rosbag2 bag (an MCAP file and `metadata.yaml`) of the run.
    pub fn mcap_dir(&self) -> PathBuf {
        self.root.join("mcap")
    }

    pub fn metrics_path(&self) -> PathBuf {
        self.root.join("metrics.json")
    }

    /// `warmup/task=NN.json`: the adaptive warm-up at the start of task k (candidates' returns, rule, choice).
    pub fn warmup_record(&self, k: u16) -> PathBuf {
        self.root.join(WARMUP_DIR).join(format!("task={k:02}.json"))
    }

    /// `integration/after_task=NN.json`: the meta integration after task k.
    pub fn integration_record(&self, k: u16) -> PathBuf {
        self.root.join(INTEGRATION_DIR).join(format!("after_task={k:02}.json"))
    }

    /// `variant.json` of a variant: the integration that made its meta learners.
    pub fn variant_record(&self) -> PathBuf {
        self.root.join("variant.json")
    }

    /// `curate.json` of a variant: the options its own meta buffers were curated with.
    pub fn curate_record(&self) -> PathBuf {
        self.root.join("curate.json")
    }

    /// An offline reprocessing of this run (another divergence, another N), kept apart from its files.
    pub fn variant(&self, name: &str) -> RunDir {
        RunDir::new(self.root.join("variants").join(name))
    }
}

/// Parses the value of a Hive partition directory name such as `task=03`.
pub fn partition_value(dir_name: &str, key: &str) -> Option<u16> {
    dir_name.strip_prefix(key)?.strip_prefix('=')?.parse().ok()
}

/// `part-00003.parquet` for part 3.
pub fn part_file_name(part: u32) -> String {
    format!("part-{part:05}.parquet")
}

/// The part number of a finished part file name.
pub fn part_number(file_name: &str) -> Option<u32> {
    file_name.strip_prefix("part-")?.strip_suffix(".parquet")?.parse().ok()
}

/// The name a part is written under until it is complete: hidden (pyarrow, DuckDB and polars globs skip it)
/// and without the `.parquet` suffix, so no reader mistakes it for a finished file.
pub fn temporary_name(final_name: &str) -> String {
    format!(".{final_name}.tmp")
}

/// Whether a name is one of fame's temporary names: `.NAME.tmp`, or a writer's own `.NAME.tmp-PID[-N]`
/// (a lone file, an ONNX model). Only a writer holding the directory's lock removes them.
pub fn is_temporary(file_name: &str) -> bool {
    file_name.starts_with('.') && (file_name.ends_with(".tmp") || file_name.contains(".tmp-"))
}

/// The hidden sibling `.NAME.SUFFIX` of a path (a temporary file, a staging directory, a lock).
pub fn hidden_sibling(path: &Path, suffix: &str) -> PathBuf {
    let name = path.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default();
    path.with_file_name(format!(".{name}.{suffix}"))
}
