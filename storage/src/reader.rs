//! Readers of a run directory's tables: record-batch streams over the finished parts (each file's schema
//! checked against the table's), and polars LazyFrames with predicate and projection pushdown.

use std::fs::{self, File};
use std::path::{Path, PathBuf};

use arrow_array::RecordBatch;
use arrow_schema::SchemaRef;
use parquet::arrow::arrow_reader::{ParquetRecordBatchReader, ParquetRecordBatchReaderBuilder};
use polars::prelude::{LazyFrame, PlRefPath, ScanArgsParquet};

use crate::error::{IoContext, Result, StorageError};
use crate::layout::{part_number, partition_value, RunDir};
use crate::schema::{check_schema_version, Table, FORMAT_VERSION};
use crate::spaces::Spaces;

/// A finished part file of a table, with the partition it belongs to.
#[derive(Clone, Debug, PartialEq, Eq, PartialOrd, Ord)]
pub struct Part {
    pub partition: Option<u16>,
    pub number: u32,
    pub path: PathBuf,
}

/// The finished parts of a table, ordered by partition and part number, each checked against the run (see
/// [`check_parts`]). Temporary files of unfinished parts are not listed. A table that was never written has
/// no parts.
pub fn parts(run: &RunDir, table: Table) -> Result<Vec<Part>> {
    let out = list_parts(run, table)?;
    check_parts(run, table, &out)?;
    Ok(out)
}

/// The finished part files of a table, unchecked.
fn list_parts(run: &RunDir, table: Table) -> Result<Vec<Part>> {
    let dir = run.table_dir(table);
    if !dir.exists() {
        return Ok(Vec::new());
    }
    let mut out = Vec::new();
    match table.partition_key() {
        Some(key) => {
            for entry in fs::read_dir(&dir).at(&dir)? {
                let entry = entry.at(&dir)?;
                let name = entry.file_name().to_string_lossy().into_owned();
                if let Some(value) = partition_value(&name, key) {
                    parts_in(&entry.path(), Some(value), &mut out)?;
                }
            }
        }
        None => parts_in(&dir, None, &mut out)?,
    }
    out.sort();
    Ok(out)
}

/// The column whose values identify a table's rows (global step index, episode index, source step index),
/// so that two parts holding the same rows can be told apart.
fn row_key(table: Table) -> Option<&'static str> {
    match table {
        Table::Steps => Some("index"),
        Table::Episodes => Some("episode_index"),
        Table::MetaBuffer => Some("source_index"),
        Table::Evals => None,
    }
}

/// Checks the parts of a table: each matches its digest (`crate::digest`), and from their footers, each has
/// the table's schema;
/// all record the same spaces, the run's own when the directory has a manifest; and no two hold the same
/// rows (their ranges of the row key overlap: a copied or duplicated part), which would otherwise be read
/// as data twice. Every error names the file.
pub fn check_parts(run: &RunDir, table: Table, parts: &[Part]) -> Result<()> {
    if parts.is_empty() {
        return Ok(());
    }
    let expected = if run.manifest_path().exists() { Some(crate::manifest::Manifest::load(run)?.spaces) } else { None };
    let mut first: Option<(&Path, Spaces)> = None;
    // (partition scope, min, max, path) of each part's row keys.
    let mut ranges: Vec<(Option<u16>, u64, u64, &Path)> = Vec::new();
    for part in parts {
        let path = part.path.as_path();
        crate::digest::check(path)?;
        let file = File::open(path).at(path)?;
        let builder = guarded(path, || ParquetRecordBatchReaderBuilder::try_new(file))?
            .map_err(|source| StorageError::Parquet { path: path.to_path_buf(), source })?;
        let (spaces, _) = check_schema_version(table, builder.schema())
            .map_err(|detail| StorageError::Schema { path: path.to_path_buf(), table: table.name().into(), detail })?;
        let mismatch = |other: &Spaces, whose: String| StorageError::Schema {
            path: path.to_path_buf(),
            table: table.name().into(),
            detail: format!(
                "its spaces ({}) are not {whose} ({}): a part of another run? move it out of this one",
                serde_json::to_string(&spaces).unwrap_or_default(),
                serde_json::to_string(other).unwrap_or_default()
            ),
        };
        if let Some(m) = &expected {
            if &spaces != m {
                return Err(mismatch(m, "the run's".into()));
            }
        }
        match &first {
            Some((p, s)) if s != &spaces => return Err(mismatch(s, format!("those of {}", p.display()))),
            Some(_) => {}
            None => first = Some((path, spaces)),
        }
        if let Some(key) = row_key(table) {
            if let Some((lo, hi)) = key_range(builder.metadata(), key) {
                // Steps and episodes number their rows across the whole run; a meta buffer within its partition.
                let scope = if table == Table::MetaBuffer { part.partition } else { None };
                ranges.push((scope, lo, hi, path));
            }
        }
    }
    ranges.sort();
    for w in ranges.windows(2) {
        let ((sa, _, hi_a, pa), (sb, lo_b, _, pb)) = (w[0], w[1]);
        if sa == sb && lo_b <= hi_a {
            return Err(StorageError::Schema {
                path: pb.to_path_buf(),
                table: table.name().into(),
                detail: format!(
                    "holds rows of {} {lo_b}..={hi_a} that {} holds too: a copied or duplicated part; remove the one this \
                     run did not write",
                    row_key(table).unwrap_or("key"),
                    pa.display()
                ),
            });
        }
    }
    Ok(())
}

/// The smallest and largest value of an unsigned integer column over a file's row groups, from the footer's
/// statistics (None when a row group has none).
fn key_range(meta: &parquet::file::metadata::ParquetMetaData, column: &str) -> Option<(u64, u64)> {
    let schema = meta.file_metadata().schema_descr();
    let c = (0..schema.num_columns()).find(|&i| schema.column(i).path().string() == column)?;
    let mut range: Option<(u64, u64)> = None;
    for rg in meta.row_groups() {
        if rg.num_rows() == 0 {
            continue;
        }
        let (lo, hi) = match rg.column(c).statistics()? {
            parquet::file::statistics::Statistics::Int64(s) => (*s.min_opt()? as u64, *s.max_opt()? as u64),
            parquet::file::statistics::Statistics::Int32(s) => (*s.min_opt()? as u32 as u64, *s.max_opt()? as u32 as u64),
            _ => return None,
        };
        range = Some(match range {
            Some((a, b)) => (a.min(lo), b.max(hi)),
            None => (lo, hi),
        });
    }
    range
}

/// Runs a decoder over bytes from outside: a panic in it (a malformed file the decoder did not expect)
/// becomes an error naming the file instead of ending the program.
pub fn guarded<T>(path: &Path, f: impl FnOnce() -> T) -> Result<T> {
    std::panic::catch_unwind(std::panic::AssertUnwindSafe(f))
        .map_err(|p| StorageError::Corrupt { path: path.to_path_buf(), detail: panic_message(p.as_ref()) })
}

/// The message a panic carried (empty when it carried another type).
fn panic_message(p: &(dyn std::any::Any + Send)) -> String {
    p.downcast_ref::<&str>().map(|s| s.to_string()).or_else(|| p.downcast_ref::<String>().cloned()).unwrap_or_default()
}

fn parts_in(dir: &Path, partition: Option<u16>, out: &mut Vec<Part>) -> Result<()> {
    for entry in fs::read_dir(dir).at(dir)? {
        let entry = entry.at(dir)?;
        if let Some(number) = part_number(&entry.file_name().to_string_lossy()) {
            out.push(Part { partition, number, path: entry.path() });
        }
    }
    Ok(())
}

/// An open part file: its checked schema (with the fame metadata), its spaces and its batches.
pub struct OpenPart {
    pub schema: SchemaRef,
    pub spaces: Spaces,
    pub reader: PartReader,
}

/// The batches of one part, in the current layout. A decoder panic on malformed bytes ends the stream with
/// an error naming the file instead of ending the program.
pub struct PartReader {
    inner: ParquetRecordBatchReader,
    path: PathBuf,
    failed: bool,
    /// An older part's batches gain the columns added since, null, in this schema.
    upgrade: Option<SchemaRef>,
}

impl Iterator for PartReader {
    type Item = std::result::Result<RecordBatch, arrow_schema::ArrowError>;

    fn next(&mut self) -> Option<Self::Item> {
        if self.failed {
            return None;
        }
        let inner = &mut self.inner;
        match guarded(&self.path, || inner.next()) {
            Ok(Some(Ok(batch))) if self.upgrade.is_some() => Some(upgraded(batch, self.upgrade.as_ref().unwrap())),
            Ok(item) => item,
            Err(e) => {
                self.failed = true;
                Some(Err(arrow_schema::ArrowError::ExternalError(Box::new(e))))
            }
        }
    }
}

/// Opens one part file of `table` and checks its schema. Batches have `batch_rows` rows, or by default about
/// 8 MiB uncompressed.
pub fn open_part(path: &Path, table: Table, batch_rows: Option<usize>) -> Result<OpenPart> {
    let file = File::open(path).at(path)?;
    let parquet = |source| StorageError::Parquet { path: path.to_path_buf(), source };
    let builder = guarded(path, || ParquetRecordBatchReaderBuilder::try_new(file))?.map_err(parquet)?;
    let (spaces, version) = check_schema_version(table, builder.schema()).map_err(|detail| StorageError::Schema {
        path: path.to_path_buf(),
        table: table.name().into(),
        detail,
    })?;
    // A part of an older version reads as the current layout, the columns added since null.
    let (schema, missing) = if version == FORMAT_VERSION {
        (builder.schema().clone(), 0)
    } else {
        (table.schema(&spaces), table.columns().iter().filter(|c| c.since > version).count())
    };
    let rows = batch_rows.unwrap_or_else(|| (BATCH_BYTES / table.row_width(&spaces)).clamp(1024, 65_536));
    let inner = guarded(path, || builder.with_batch_size(rows).build())?.map_err(parquet)?;
    let upgrade = (missing > 0).then(|| schema.clone());
    Ok(OpenPart { schema, spaces, reader: PartReader { inner, path: path.to_path_buf(), failed: false, upgrade } })
}

/// A batch of an older part with the later columns of `schema` appended, all null.
fn upgraded(batch: RecordBatch, schema: &SchemaRef) -> std::result::Result<RecordBatch, arrow_schema::ArrowError> {
    let mut columns = batch.columns().to_vec();
    for field in &schema.fields()[columns.len()..] {
        columns.push(arrow_array::new_null_array(field.data_type(), batch.num_rows()));
    }
    RecordBatch::try_new(schema.clone(), columns)
}

/// A stream of the record batches of a table, part after part. Each item names its file when it fails.
pub struct TableBatches {
    table: Table,
    parts: std::vec::IntoIter<Part>,
    current: Option<(PathBuf, OpenPart)>,
}

/// Read batches hold about this many uncompressed bytes (at least 1,024 rows, at most 65,536).
const BATCH_BYTES: usize = 8 << 20;

impl Iterator for TableBatches {
    type Item = Result<RecordBatch>;

    fn next(&mut self) -> Option<Self::Item> {
        loop {
            if let Some((path, part)) = &mut self.current {
                match part.reader.next() {
                    // The reader's batches lose the schema metadata; give them the file's schema back.
                    Some(Ok(batch)) => {
                        return Some(
                            batch
                                .with_schema(part.schema.clone())
                                .map_err(|source| StorageError::Arrow { path: path.clone(), source }),
                        )
                    }
                    Some(Err(source)) => {
                        let path = path.clone();
                        self.current = None;
                        return Some(Err(StorageError::Arrow { path, source }));
                    }
                    None => self.current = None,
                }
            }
            let part = self.parts.next()?;
            match open_part(&part.path, self.table, None) {
                Ok(open) => self.current = Some((part.path, open)),
                Err(e) => return Some(Err(e)),
            }
        }
    }
}

/// All batches of a table, in partition and part order.
pub fn batches(run: &RunDir, table: Table) -> Result<TableBatches> {
    Ok(TableBatches { table, parts: parts(run, table)?.into_iter(), current: None })
}

/// The spaces recorded in a table's first part (None when the table is empty).
pub fn table_spaces(run: &RunDir, table: Table) -> Result<Option<Spaces>> {
    match parts(run, table)?.first() {
        Some(p) => Ok(Some(open_part(&p.path, table, Some(1))?.spaces)),
        None => Ok(None),
    }
}

/// A polars LazyFrame over a table's finished parts, with the partition column (`task` or `after_task`,
/// UInt16) added. Filters on the partition column skip whole partitions; filters on other columns use the
/// row-group statistics; only the selected columns are read.
///
/// The partition value comes from the part's own directory below the table (`Part::partition`), never from
/// polars' Hive parsing of the whole path: a run kept under `hp/phase=warmup/` or a sweep cell named
/// `method=fame` must not gain, or overwrite, a column from a folder above the table. Each partition is
/// scanned alone with Hive parsing off and the partitions joined diagonally (a part of an older format
/// version lacks the columns added since: null there).
pub fn scan(run: &RunDir, table: Table) -> Result<LazyFrame> {
    use polars::prelude::{concat, lit, DataType, UnionArgs};
    let parts = parts(run, table)?;
    let dir = run.table_dir(table);
    if parts.is_empty() {
        return Err(StorageError::Schema {
            path: dir,
            table: table.name().into(),
            detail: "the table has no finished parts".into(),
        });
    }
    let polars = |source| StorageError::Polars { path: dir.clone(), source };
    let mut frames = Vec::new();
    for group in parts.chunk_by(|a, b| a.partition == b.partition) {
        let mut args = ScanArgsParquet::default();
        args.hive_options.enabled = Some(false);
        args.allow_missing_columns = true;
        let paths: Vec<PlRefPath> = group.iter().map(|p| PlRefPath::from(p.path.to_string_lossy().as_ref())).collect();
        let frame = LazyFrame::scan_parquet_files(paths.into_iter().collect(), args).map_err(polars)?;
        frames.push(match (table.partition_key(), group[0].partition) {
            (Some(key), Some(value)) => frame.with_column(lit(value as u32).cast(DataType::UInt16).alias(key)),
            _ => frame,
        });
    }
    if frames.len() == 1 {
        return Ok(frames.pop().expect("one frame"));
    }
    concat(frames, UnionArgs { diagonal: true, ..Default::default() }).map_err(polars)
}

/// Size of a table on disk.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct TableStats {
    pub parts: usize,
    pub rows: u64,
    pub bytes: u64,
}

/// Parts, rows (from the footers, without reading data) and bytes of a table.
pub fn stats(run: &RunDir, table: Table) -> Result<TableStats> {
    let mut s = TableStats::default();
    for p in parts(run, table)? {
        let file = File::open(&p.path).at(&p.path)?;
        s.bytes += file.metadata().at(&p.path)?.len();
        let meta = guarded(&p.path, || ParquetRecordBatchReaderBuilder::try_new(file))?
            .map_err(|source| StorageError::Parquet { path: p.path.clone(), source })?;
        s.rows += meta.metadata().file_metadata().num_rows() as u64;
        s.parts += 1;
    }
    Ok(s)
}

/// After a query over a whole table failed (polars names only the table's directory): reads every part in
/// full and returns the first error, which names its file; None when every part reads.
pub fn first_unreadable(run: &RunDir, table: Table) -> Option<StorageError> {
    let parts = match parts(run, table) {
        Ok(p) => p,
        Err(e) => return Some(e),
    };
    for part in parts {
        let open = match open_part(&part.path, table, None) {
            Ok(o) => o,
            Err(e) => return Some(e),
        };
        for batch in open.reader {
            if let Err(source) = batch {
                return Some(StorageError::Arrow { path: part.path, source });
            }
        }
    }
    None
}

/// Runs a query over a table's [`scan`]: polars' decoders panic on some malformed parts (on its worker
/// threads, the panic resurfacing here), so the query is guarded and a panic or a failure becomes an error
/// naming the failing part where one is found by reading every part ([`first_unreadable`]), else the table.
pub fn collect(run: &RunDir, table: Table, query: LazyFrame) -> Result<polars::prelude::DataFrame> {
    let dir = run.table_dir(table);
    match guarded(&dir, || query.collect()) {
        Ok(Ok(df)) => Ok(df),
        Ok(Err(source)) => Err(first_unreadable(run, table).unwrap_or(StorageError::Polars { path: dir, source })),
        Err(panicked) => Err(first_unreadable(run, table).unwrap_or(panicked)),
    }
}
