//! The run directory of fame, the contract every stage reads and writes: Arrow schemas of the `steps`,
//! `episodes`, `evals` and `meta_buffer` tables, Hive-partitioned Parquet writers and readers (record-batch
//! streams and polars LazyFrames), MCAP export and import (rosbag2), the checkpoint store and the manifest.
//! Every file it commits is recorded with its SHA-256 in its directory's `.fame.sha256` (`digest`), and the
//! readers check what they read against it. It knows nothing of learning or environments: collection writes
//! into it, every batch job reads from it. `storage/README.md` documents every file and column.

pub mod atomic;
pub mod checkpoint;
pub mod digest;
mod durable;
pub mod error;
pub mod guard;
pub mod layout;
pub mod lock;
pub mod manifest;
pub mod mcap;
pub mod reader;
pub mod rows;
pub mod schema;
pub mod spaces;
pub mod writer;

pub use checkpoint::{Checkpoint, CheckpointCard, Checkpoints, Tensor, TensorDtype};
pub use error::{Result, StorageError};
pub use layout::RunDir;
pub use lock::WriteLock;
pub use manifest::{Manifest, Status, TaskEntry, DEFINITIONS};
pub use reader::{batches, parts, scan};
pub use rows::{BatchRows, EpisodeRow, EvalMode, EvalRow, FieldValue, Learner, MetaRow, Phase, Row, RowBuffer, StepRow};
pub use schema::Table;
pub use spaces::{Action, Dtype, Space, Spaces, Value, ValueCheck, ValueStorage};
pub use writer::{TableWriter, WriterOptions};
