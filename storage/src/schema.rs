//! The Arrow schemas of the run directory's tables. Each table is a list of documented columns; the
//! observation and action columns take their physical type from the run's spaces (see [`ValueStorage`]).

use std::collections::HashMap;
use std::sync::Arc;

use arrow_schema::{DataType, Field, Schema, SchemaRef};

use crate::spaces::{Space, Spaces, ValueStorage};

/// Version of the table layout written into every file's metadata (`fame:format_version`). Version 2
/// added `evals.checkpoint_step`; the reader still opens version 1 parts, the columns they lack read as
/// null ([`Column::since`]).
pub const FORMAT_VERSION: u32 = 2;
/// The oldest layout the reader opens.
pub const OLDEST_FORMAT_VERSION: u32 = 1;
/// Schema metadata keys.
pub const META_TABLE: &str = "fame:table";
pub const META_FORMAT: &str = "fame:format_version";
pub const META_SPACES: &str = "fame:spaces";

/// The tables of a run directory.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum Table {
    Steps,
    Episodes,
    Evals,
    MetaBuffer,
}

impl Table {
    pub const ALL: [Table; 4] = [Table::Steps, Table::Episodes, Table::Evals, Table::MetaBuffer];

    /// Directory name under the run directory, also the `fame:table` metadata value.
    pub fn name(self) -> &'static str {
        match self {
            Table::Steps => "steps",
            Table::Episodes => "episodes",
            Table::Evals => "evals",
            Table::MetaBuffer => "meta_buffer",
        }
    }

    pub fn from_name(name: &str) -> Option<Table> {
        Table::ALL.into_iter().find(|t| t.name() == name)
    }

    /// The Hive partition key of the table, if it is partitioned.
    pub fn partition_key(self) -> Option<&'static str> {
        match self {
            Table::Steps | Table::Episodes => Some("task"),
            Table::MetaBuffer => Some("after_task"),
            Table::Evals => None,
        }
    }

    /// The documented columns of the table, in order.
    pub fn columns(self) -> &'static [Column] {
        match self {
            Table::Steps => STEPS,
            Table::Episodes => EPISODES,
            Table::Evals => EVALS,
            Table::MetaBuffer => META_BUFFER,
        }
    }

    /// Rough uncompressed width of a row in bytes, for sizing row groups and read batches.
    pub fn row_width(self, spaces: &Spaces) -> usize {
        let value = |storage: ValueStorage| match storage {
            ValueStorage::Discrete => 8,
            ValueStorage::Bytes(n) => n,
            ValueStorage::Floats(n) => 4 * n,
        };
        self.columns()
            .iter()
            .map(|c| match c.kind {
                ColumnKind::Observation => value(spaces.observation.storage()),
                ColumnKind::Action => value(spaces.action.storage()),
                ColumnKind::Utf8 => 16,
                _ => 8,
            })
            .sum()
    }

    /// The table's Arrow schema for a run with these spaces, with the spaces in its metadata.
    pub fn schema(self, spaces: &Spaces) -> SchemaRef {
        let fields: Vec<Field> = self
            .columns()
            .iter()
            .map(|c| Field::new(c.name, c.kind.data_type(spaces), c.nullable))
            .collect();
        let metadata = HashMap::from([
            (META_TABLE.to_string(), self.name().to_string()),
            (META_FORMAT.to_string(), FORMAT_VERSION.to_string()),
            (META_SPACES.to_string(), serde_json::to_string(spaces).expect("spaces serialise")),
        ]);
        Arc::new(Schema::new_with_metadata(fields, metadata))
    }
}

/// What a column holds.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ColumnKind {
    U16,
    U32,
    U64,
    F32,
    F64,
    Bool,
    Utf8,
    /// A value of the observation space.
    Observation,
    /// A value of the action space.
    Action,
}

impl ColumnKind {
    pub fn data_type(self, spaces: &Spaces) -> DataType {
        match self {
            ColumnKind::U16 => DataType::UInt16,
            ColumnKind::U32 => DataType::UInt32,
            ColumnKind::U64 => DataType::UInt64,
            ColumnKind::F32 => DataType::Float32,
            ColumnKind::F64 => DataType::Float64,
            ColumnKind::Bool => DataType::Boolean,
            ColumnKind::Utf8 => DataType::Utf8,
            ColumnKind::Observation => value_type(&spaces.observation),
            ColumnKind::Action => value_type(&spaces.action),
        }
    }
}

/// The Arrow type that stores one value of a space.
pub fn value_type(space: &Space) -> DataType {
    match space.storage() {
        ValueStorage::Discrete => DataType::Int64,
        ValueStorage::Bytes(n) => DataType::FixedSizeBinary(n as i32),
        ValueStorage::Floats(n) => {
            DataType::FixedSizeList(Arc::new(Field::new("item", DataType::Float32, false)), n as i32)
        }
    }
}

/// One documented column.
#[derive(Clone, Copy, Debug)]
pub struct Column {
    pub name: &'static str,
    pub kind: ColumnKind,
    pub nullable: bool,
    pub doc: &'static str,
    /// The format version that added it: a later column is nullable and comes after the older ones, so
    /// a part of an older version is the newer layout without its last columns.
    pub since: u32,
}

const fn col(name: &'static str, kind: ColumnKind, doc: &'static str) -> Column {
    Column { name, kind, nullable: false, doc, since: 1 }
}

const fn nullable(name: &'static str, kind: ColumnKind, doc: &'static str) -> Column {
    Column { name, kind, nullable: true, doc, since: 1 }
}

const fn added(since: u32, name: &'static str, kind: ColumnKind, doc: &'static str) -> Column {
    Column { name, kind, nullable: true, doc, since }
}

use ColumnKind::*;

const TASK_INDEX_DOC: &str = "index of the task in the manifest's list of distinct tasks";
const TASK_POSITION_DOC: &str = "position of the task in the sequence, from 0 (the `task` partition)";

pub const STEPS: &[Column] = &[
    col("index", U64, "global index of the step in the run, from 0, over all tasks and phases"),
    col("episode_index", U64, "global index of the episode in the run, from 0"),
    col("frame_index", U32, "index of the step within its episode, from 0"),
    col("task_index", U16, TASK_INDEX_DOC),
    col("task_position", U16, TASK_POSITION_DOC),
    col("task_name", Utf8, "the task's environment id, e.g. `minatar/breakout`"),
    col("task_step", U64, "index of the step within the task's budget, from 0 (warm-up steps count)"),
    col("phase", Utf8, "`warmup` (adaptive meta warm-up evaluation) or `train`"),
    col("learner", Utf8, "who chose the action: `fast`, `meta`, `fresh` (a new learner) or `random`"),
    col("seed", U64, "the run's seed"),
    col("observation", Observation, "the observation the action was chosen from"),
    col("action", Action, "the action the learner chose (a sticky-action environment may repeat its previous one instead)"),
    col("reward", F32, "the reward as the environment returned it (ALE ids clip it unless `clip_rewards=false`)"),
    col("terminated", Bool, "the episode ended in a terminal state of the MDP"),
    col("truncated", Bool, "the episode was cut by a time limit or budget (not terminal)"),
];

pub const EPISODES: &[Column] = &[
    col("episode_index", U64, "global index of the episode in the run (as in `steps`)"),
    col("task_index", U16, TASK_INDEX_DOC),
    col("task_position", U16, TASK_POSITION_DOC),
    col("task_name", Utf8, "the task's environment id"),
    col("phase", Utf8, "`warmup` or `train`"),
    col("learner", Utf8, "`fast`, `meta`, `fresh` or `random`"),
    col("seed", U64, "the run's seed"),
    nullable("reset_seed", U64, "seed passed to the environment's reset; null when it continued its stream"),
    col("start_index", U64, "`steps.index` of the episode's first step"),
    col("length", U32, "number of steps"),
    col("return", F64, "undiscounted sum of rewards"),
    nullable("success", Bool, "whether the task was solved at some step of the episode (Meta-World); null where the task defines none"),
    col("terminated", Bool, "the episode ended in a terminal state"),
    col("truncated", Bool, "the episode was cut (time limit or end of the task's budget)"),
    col("final_observation", Observation, "the observation after the last step"),
];

pub const EVALS: &[Column] = &[
    col("checkpoint_role", Utf8, "`fast` or `meta`: which learner's checkpoint was evaluated"),
    col("checkpoint_task_position", U16, "the checkpoint was taken in this task position: at its end, or at `checkpoint_step`"),
    col("eval_task_position", U16, "position in the sequence of the task it was evaluated on"),
    col("eval_task_index", U16, TASK_INDEX_DOC),
    col("eval_task_name", Utf8, "environment id of the evaluated task"),
    col("episode", U32, "evaluation episode number, from 0"),
    col("mode", Utf8, "`greedy` (deterministic) or `stochastic` actions"),
    col("seed", U64, "seed of the evaluation episode's reset"),
    col("return", F64, "undiscounted return of the episode"),
    col("length", U32, "number of steps"),
    nullable("success", Bool, "whether the task was solved at some step of the episode; null where the task defines none"),
    added(
        2,
        "checkpoint_step",
        U64,
        "an intermediate checkpoint (`eval.checkpoint_every`): taken after this many of the task's steps; null for the checkpoint at the task's end",
    ),
];

pub const META_BUFFER: &[Column] = &[
    col("after_task", U16, "the meta buffer as it stood after this task position (the partition)"),
    col("source_task_position", U16, "task position the sample was collected in"),
    col("source_task_index", U16, TASK_INDEX_DOC),
    col("source_index", U64, "`steps.index` of the sample"),
    col("observation", Observation, "the state"),
    col("action", Action, "the behaviour action taken in it"),
];

/// Checks that `found` is the schema of `table` for the spaces recorded in its own metadata, in the
/// current format version; returns those spaces. The error says which column or key differs.
pub fn check_schema(table: Table, found: &Schema) -> Result<Spaces, String> {
    match check_schema_version(table, found)? {
        (spaces, FORMAT_VERSION) => Ok(spaces),
        (_, v) => Err(format!("format version {v}, not {FORMAT_VERSION}: read it through `fame_storage::reader`, which upgrades older parts")),
    }
}

/// [`check_schema`] for any format version the reader opens: the spaces and the part's version, whose
/// layout is the table's columns of that version ([`Column::since`]).
pub fn check_schema_version(table: Table, found: &Schema) -> Result<(Spaces, u32), String> {
    let meta = found.metadata();
    match meta.get(META_TABLE) {
        Some(name) if name == table.name() => {}
        Some(name) => return Err(format!("file holds the `{name}` table")),
        None => return Err(format!("no `{META_TABLE}` metadata: not written by fame")),
    }
    let version = match meta.get(META_FORMAT).map(|v| v.parse::<u32>()) {
        Some(Ok(v)) if (OLDEST_FORMAT_VERSION..=FORMAT_VERSION).contains(&v) => v,
        Some(Ok(v)) => return Err(format!("format version {v}, this fame reads {OLDEST_FORMAT_VERSION} to {FORMAT_VERSION}")),
        _ => return Err(format!("missing or bad `{META_FORMAT}` metadata")),
    };
    let spaces: Spaces = meta
        .get(META_SPACES)
        .ok_or_else(|| format!("no `{META_SPACES}` metadata"))
        .and_then(|s| serde_json::from_str(s).map_err(|e| format!("bad `{META_SPACES}` metadata: {e}")))?;
    spaces.check().map_err(|e| format!("`{META_SPACES}` metadata: {e}"))?;
    let expected = table.schema(&spaces);
    let width = table.columns().iter().filter(|c| c.since <= version).count();
    if found.fields().len() != width {
        let names: Vec<&str> = found.fields().iter().map(|f| f.name().as_str()).collect();
        return Err(format!("expected {width} columns, found {}: {}", names.len(), names.join(", ")));
    }
    for (e, f) in expected.fields().iter().zip(found.fields()) {
        if e.name() != f.name() {
            return Err(format!("expected column `{}`, found `{}`", e.name(), f.name()));
        }
        if e.data_type() != f.data_type() {
            return Err(format!("column `{}`: expected {}, found {}", e.name(), e.data_type(), f.data_type()));
        }
        if e.is_nullable() != f.is_nullable() {
            return Err(format!("column `{}`: nullability differs", e.name()));
        }
    }
    Ok((spaces, version))
}

/// The columns of a table as a Markdown table (for `storage/README.md` and `fame schema`).
pub fn markdown(table: Table) -> String {
    let mut out = String::from("| column | type | null | meaning |\n| --- | --- | --- | --- |\n");
    for c in table.columns() {
        let ty = match c.kind {
            U16 => "uint16",
            U32 => "uint32",
            U64 => "uint64",
            F32 => "float32",
            F64 => "float64",
            Bool => "bool",
            Utf8 => "utf8",
            Observation => "observation space",
            Action => "action space",
        };
        let null = if c.nullable { "yes" } else { "no" };
        out.push_str(&format!("| `{}` | {} | {} | {} |\n", c.name, ty, null, c.doc));
    }
    out
}
