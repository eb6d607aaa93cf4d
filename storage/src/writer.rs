//! The Parquet writer of a table partition: bounded memory (a row group is encoded and flushed as soon as it
//! fills), parts rotated at a row budget, each part written under a temporary name and renamed only once
//! complete.

use std::fs::{self, File};
use std::io::BufWriter;
use std::path::{Path, PathBuf};

use arrow_array::RecordBatch;
use parquet::arrow::ArrowWriter;
use parquet::basic::{Compression, ZstdLevel};
use parquet::file::properties::{EnabledStatistics, WriterProperties};
use parquet::schema::types::ColumnPath;

use crate::atomic;
use crate::error::{parquet_write, IoContext, Result, StorageError};
use crate::layout::{is_temporary, part_file_name, part_number};
use crate::rows::{Row, RowBuffer};
use crate::schema::{ColumnKind, Table};
use crate::spaces::Spaces;

/// Sizes and compression of a writer.
#[derive(Clone, Debug)]
pub struct WriterOptions {
    /// Target uncompressed size of a row group; the row count follows from the row width.
    pub row_group_bytes: usize,
    /// A part is finished (renamed to its final name) once it holds at least this many rows.
    pub part_rows: usize,
    pub zstd_level: i32,
}

impl Default for WriterOptions {
    fn default() -> Self {
        WriterOptions { row_group_bytes: 32 << 20, part_rows: 1 << 20, zstd_level: 1 }
    }
}

struct OpenPart {
    tmp: PathBuf,
    path: PathBuf,
    writer: ArrowWriter<BufWriter<File>>,
    rows: usize,
}

/// Where a writer puts its parts.
enum Target {
    /// Numbered parts in a partition directory.
    Parts(PathBuf),
    /// One file, whatever its size (`fame rollout --out FILE.parquet`).
    File(PathBuf),
}

/// Writes the rows of one table partition (for example `steps/task=03`) as numbered parts.
pub struct TableWriter {
    table: Table,
    target: Target,
    options: WriterOptions,
    properties: WriterProperties,
    buffer: RowBuffer,
    group_rows: usize,
    part: Option<OpenPart>,
    next_part: u32,
    finished: Vec<PathBuf>,
}

impl TableWriter {
    /// Opens a partition directory for writing. Finished parts already there are kept and numbering continues
    /// after them; leftover temporary files of an interrupted writer are removed (they were never complete).
    pub fn create(dir: impl Into<PathBuf>, table: Table, spaces: &Spaces, options: WriterOptions) -> Result<Self> {
        let dir = dir.into();
        fs::create_dir_all(&dir).at(&dir)?;
        let mut next_part = 0;
        for entry in fs::read_dir(&dir).at(&dir)? {
            let entry = entry.at(&dir)?;
            let name = entry.file_name().to_string_lossy().into_owned();
            if is_temporary(&name) {
                fs::remove_file(entry.path()).at(entry.path())?;
            } else if let Some(n) = part_number(&name) {
                next_part = next_part.max(n + 1);
            }
        }
        Self::new(Target::Parts(dir), next_part, table, spaces, options)
    }

    /// A writer of one Parquet file at `path` (written under a temporary name, renamed by `finish`).
    pub fn create_file(path: impl Into<PathBuf>, table: Table, spaces: &Spaces, options: WriterOptions) -> Result<Self> {
        let path = path.into();
        if let Some(parent) = path.parent().filter(|p| !p.as_os_str().is_empty()) {
            fs::create_dir_all(parent).at(parent)?;
        }
        Self::new(Target::File(path), 0, table, spaces, options)
    }

    fn new(target: Target, next_part: u32, table: Table, spaces: &Spaces, options: WriterOptions) -> Result<Self> {
        spaces.check().map_err(|detail| StorageError::Row { table: table.name().into(), detail })?;
        let group_rows = group_rows(table, spaces, &options);
        let properties = properties(table, spaces, &options, group_rows)?;
        Ok(TableWriter {
            table,
            buffer: RowBuffer::new(table, spaces, group_rows),
            target,
            options,
            properties,
            group_rows,
            part: None,
            next_part,
            finished: Vec::new(),
        })
    }

    /// The partition directory, or the file, being written.
    pub fn path(&self) -> &Path {
        match &self.target {
            Target::Parts(p) | Target::File(p) => p,
        }
    }

    /// Appends one row; encodes and flushes a row group when the buffer is full.
    pub fn push<'a, R: Row<'a>>(&mut self, row: &R) -> Result<()> {
        self.buffer.push(row)?;
        if self.buffer.len() >= self.group_rows {
            self.flush_group()?;
        }
        Ok(())
    }

    /// Appends a whole batch of the table's schema (what batch jobs produce).
    pub fn write_batch(&mut self, batch: &RecordBatch) -> Result<()> {
        if batch.schema_ref().fields() != self.buffer.schema().fields() {
            return Err(StorageError::Row {
                table: self.table.name().into(),
                detail: "batch schema differs from the table's".into(),
            });
        }
        self.flush_group()?;
        self.write(batch)
    }

    fn flush_group(&mut self) -> Result<()> {
        if self.buffer.is_empty() {
            return Ok(());
        }
        let batch = self.buffer.finish();
        self.write(&batch)
    }

    fn write(&mut self, batch: &RecordBatch) -> Result<()> {
        if self.part.is_none() {
            self.open_part()?;
        }
        let part = self.part.as_mut().expect("opened above");
        part.writer.write(batch).map_err(parquet_write(&part.tmp))?;
        part.writer.flush().map_err(parquet_write(&part.tmp))?;
        part.rows += batch.num_rows();
        if part.rows >= self.options.part_rows && matches!(self.target, Target::Parts(_)) {
            self.finish_part()?;
        }
        Ok(())
    }

    fn open_part(&mut self) -> Result<()> {
        let path = match &self.target {
            Target::Parts(dir) => {
                self.next_part += 1;
                dir.join(part_file_name(self.next_part - 1))
            }
            Target::File(path) => path.clone(),
        };
        let tmp = match self.target {
            Target::Parts(_) => atomic::temporary_path(&path),
            // A lone file has no directory lock: its temporary name is this process's own.
            Target::File(_) => atomic::temporary_path(&path).with_extension(format!("tmp-{}", std::process::id())),
        };
        let file = File::create(&tmp).at(&tmp)?;
        let writer = ArrowWriter::try_new(
            BufWriter::with_capacity(1 << 20, file),
            self.buffer.schema().clone(),
            Some(self.properties.clone()),
        )
        .map_err(parquet_write(&tmp))?;
        self.part = Some(OpenPart { tmp, path, writer, rows: 0 });
        Ok(())
    }

    /// Finishes the current part, if any: writes the footer, syncs, renames it to its final name.
    pub fn finish_part(&mut self) -> Result<()> {
        self.flush_group()?;
        let Some(part) = self.part.take() else { return Ok(()) };
        let OpenPart { tmp, path, writer, .. } = part;
        let file = writer
            .into_inner()
            .map_err(parquet_write(&tmp))?
            .into_inner()
            .map_err(|e| e.into_error()).at(&tmp)?;
        file.sync_all().at(&tmp)?;
        match self.target {
            Target::Parts(_) => atomic::commit(&tmp, &path)?,
            // Never over a file that appeared meanwhile.
            Target::File(_) => atomic::commit_new(&tmp, &path)?,
        }
        self.finished.push(path);
        Ok(())
    }

    /// Finishes everything written and returns the finished parts of this writer. A writer dropped without
    /// `finish` leaves its last part as an unfinished temporary file, exactly as a crash would.
    pub fn finish(mut self) -> Result<Vec<PathBuf>> {
        self.finish_part()?;
        Ok(std::mem::take(&mut self.finished))
    }
}

/// The rows of one row group: about `row_group_bytes` of raw values (so a group of Atari frames stays tens of
/// megabytes, not a million rows), between 1,024 and 2^20 rows.
fn group_rows(table: Table, spaces: &Spaces, options: &WriterOptions) -> usize {
    (options.row_group_bytes / table.row_width(spaces)).clamp(1024, 1 << 20)
}

fn properties(table: Table, spaces: &Spaces, options: &WriterOptions, group_rows: usize) -> Result<WriterProperties> {
    let level = ZstdLevel::try_new(options.zstd_level).map_err(|e| StorageError::Row {
        table: table.name().into(),
        detail: format!("zstd level {}: {e}", options.zstd_level),
    })?;
    let mut builder = WriterProperties::builder()
        .set_compression(Compression::ZSTD(level))
        .set_max_row_group_row_count(Some(group_rows))
        .set_created_by(format!("fame {}", env!("CARGO_PKG_VERSION")));
    // Min/max statistics of observation blobs are useless for pruning and cost time and space.
    for c in table.columns() {
        let leaf = match (c.kind, c.kind.data_type(spaces)) {
            (ColumnKind::Observation | ColumnKind::Action, arrow_schema::DataType::FixedSizeList(..)) => {
                ColumnPath::new(vec![c.name.to_string(), "list".into(), "item".into()])
            }
            (ColumnKind::Observation | ColumnKind::Action, _) => ColumnPath::from(c.name),
            _ => continue,
        };
        builder = builder.set_column_statistics_enabled(leaf.clone(), EnabledStatistics::None);
        builder = builder.set_column_dictionary_enabled(leaf, false);
    }
    Ok(builder.build())
}

/// How [`copy_part`] copies.
#[derive(Clone, Copy, Debug, Default)]
pub struct CopyOptions {
    /// Only the rows of this phase.
    pub phase: Option<crate::rows::Phase>,
    /// Byte observations as fixed-size lists of uint8 instead of fixed-size binary (Hugging Face `datasets`
    /// has no type for the latter; a list of `n` bytes reads as an array of `n` numbers).
    pub bytes_as_lists: bool,
}

/// Copies the finished part `src` of `table` to `dest` (a dataset export outside the run), a batch at a
/// time, with the store's Parquet settings and its schema metadata. Returns the rows written; a copy with no
/// rows writes no file.
pub fn copy_part(src: &Path, table: Table, dest: &Path, opts: CopyOptions) -> Result<u64> {
    let phase = opts.phase;
    let open = crate::reader::open_part(src, table, None)?;
    let parquet = parquet_write(dest);
    let schema = if opts.bytes_as_lists { bytes_as_lists_schema(&open.schema) } else { open.schema.clone() };
    let options = WriterOptions::default();
    let props = properties(table, &open.spaces, &options, group_rows(table, &open.spaces, &options))?;
    let mut writer: Option<ArrowWriter<BufWriter<File>>> = None;
    let mut rows = 0u64;
    for batch in open.reader {
        let bad = |e: arrow_schema::ArrowError| StorageError::Row { table: table.name().into(), detail: format!("{}: {e}", src.display()) };
        let batch = batch.and_then(|b| b.with_schema(open.schema.clone())).map_err(bad)?;
        let batch = match phase {
            None => batch,
            Some(p) => {
                let column = batch.column_by_name("phase").and_then(|c| c.as_any().downcast_ref::<arrow_array::StringArray>()).ok_or_else(|| {
                    StorageError::Row { table: table.name().into(), detail: format!("{}: no utf8 column `phase`", src.display()) }
                })?;
                let keep: arrow_array::BooleanArray = column.iter().map(|v| Some(v == Some(p.as_str()))).collect();
                arrow_select::filter::filter_record_batch(&batch, &keep).map_err(bad)?
            }
        };
        if batch.num_rows() == 0 {
            continue;
        }
        let batch = if opts.bytes_as_lists { bytes_as_lists(&batch, &schema).map_err(bad)? } else { batch };
        if writer.is_none() {
            let file = BufWriter::new(File::create(dest).at(dest)?);
            writer = Some(ArrowWriter::try_new(file, schema.clone(), Some(props.clone())).map_err(&parquet)?);
        }
        writer.as_mut().expect("created above").write(&batch).map_err(&parquet)?;
        rows += batch.num_rows() as u64;
    }
    if let Some(w) = writer {
        w.close().map_err(&parquet)?;
    }
    Ok(rows)
}

/// `schema` with every fixed-size binary column a fixed-size list of uint8 of the same width.
fn bytes_as_lists_schema(schema: &arrow_schema::SchemaRef) -> arrow_schema::SchemaRef {
    use arrow_schema::{DataType, Field};
    let fields: Vec<Field> = schema
        .fields()
        .iter()
        .map(|f| match f.data_type() {
            DataType::FixedSizeBinary(n) => {
                let item = std::sync::Arc::new(Field::new("item", DataType::UInt8, false));
                Field::new(f.name(), DataType::FixedSizeList(item, *n), f.is_nullable()).with_metadata(f.metadata().clone())
            }
            _ => f.as_ref().clone(),
        })
        .collect();
    std::sync::Arc::new(arrow_schema::Schema::new_with_metadata(fields, schema.metadata().clone()))
}

/// `batch` with its fixed-size binary columns as the fixed-size uint8 lists of `schema`.
fn bytes_as_lists(batch: &RecordBatch, schema: &arrow_schema::SchemaRef) -> std::result::Result<RecordBatch, arrow_schema::ArrowError> {
    use arrow_array::{Array, ArrayRef, FixedSizeBinaryArray, FixedSizeListArray, UInt8Array};
    let columns: Vec<ArrayRef> = batch
        .columns()
        .iter()
        .zip(schema.fields())
        .map(|(c, f)| match (c.as_any().downcast_ref::<FixedSizeBinaryArray>(), f.data_type()) {
            (Some(bin), arrow_schema::DataType::FixedSizeList(item, n)) => {
                let width = *n as usize;
                let mut bytes = Vec::with_capacity(bin.len() * width);
                for i in 0..bin.len() {
                    if bin.is_valid(i) {
                        bytes.extend_from_slice(bin.value(i));
                    } else {
                        bytes.resize(bytes.len() + width, 0);
                    }
                }
                let values = std::sync::Arc::new(UInt8Array::from(bytes));
                Ok(std::sync::Arc::new(FixedSizeListArray::try_new(item.clone(), *n, values, bin.nulls().cloned())?) as ArrayRef)
            }
            _ => Ok(c.clone()),
        })
        .collect::<std::result::Result<_, arrow_schema::ArrowError>>()?;
    RecordBatch::try_new(schema.clone(), columns)
}
