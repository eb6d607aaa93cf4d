//! Plain I/O over a run directory that every stage and job shares: reading a table batch by batch, and
//! writing a JSON file atomically.

use fame_storage::{BatchRows, RunDir, Table};
use serde::Serialize;

use crate::{PipelineError, Result};

/// Calls `f` on every record batch of a table (one partition, or all), in order. A row that does not
/// decode fails with the file's path.
pub(crate) fn for_each_batch(
    run: &RunDir,
    table: Table,
    partition: Option<u16>,
    mut f: impl FnMut(&BatchRows<'_>) -> std::result::Result<(), String>,
) -> Result<()> {
    for part in fame_storage::parts(run, table)? {
        if partition.is_some() && part.partition != partition {
            continue;
        }
        let open = fame_storage::reader::open_part(&part.path, table, None)?;
        for batch in open.reader {
            let bad = |detail: String| PipelineError::Invalid(format!("{}: {detail}", part.path.display()));
            let batch = batch.map_err(|e| bad(e.to_string()))?;
            let batch = batch.with_schema(open.schema.clone()).map_err(|e| bad(e.to_string()))?;
            let rows = BatchRows::new(table, &batch).map_err(bad)?;
            f(&rows).map_err(bad)?;
        }
    }
    Ok(())
}

/// Writes a JSON file atomically (temporary name, then rename).
pub(crate) fn write_json(path: &std::path::Path, value: &impl Serialize) -> Result<()> {
    let dir = path.parent().expect("a file in a directory");
    std::fs::create_dir_all(dir).map_err(|source| PipelineError::Io { path: dir.into(), source })?;
    let text = serde_json::to_string_pretty(value).expect("serialises");
    Ok(fame_storage::atomic::write_file(path, text.as_bytes())?)
}
