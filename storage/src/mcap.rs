//! A run's steps and episodes as a rosbag2 bag: one MCAP file (`ros2` profile, CDR-encoded messages with
//! `ros2msg` schemas, zstd chunks) and its `metadata.yaml`. Foxglove, the Python `mcap` reader and `rosbags`
//! open it; [`read`] turns it back into the same rows.
//!
//! Every table column becomes one message field, in column order: integers and floats keep their width,
//! strings are `string`, observations `uint8[]` (bytes) or `float32[]`, discrete actions `int64`. A nullable
//! column becomes two fields, `bool <name>_valid` then the value. The column `return` is the field
//! `episode_return` (a keyword in Python). Message time is a nominal 100 Hz clock over `steps.index`:
//! a step is logged at `index * 10 ms`, an episode at the time of its last step.

use std::borrow::Cow;
use std::collections::{BTreeMap, HashMap};
use std::fs::File;
use std::io::BufWriter;
use std::path::{Path, PathBuf};

use arrow_array::cast::AsArray;
use arrow_array::types::{UInt32Type, UInt64Type};
use arrow_array::RecordBatch;

use crate::atomic;
use crate::error::{IoContext, Result, StorageError};
use crate::guard::{self, OutputDir};
use crate::layout::RunDir;
use crate::reader;
use crate::rows::{BatchRows, FieldValue, RowBuffer};
use crate::schema::{Column, ColumnKind, Table, META_SPACES, META_TABLE};
use crate::spaces::{Spaces, ValueStorage};

pub const BAG_FILE: &str = "run.mcap";
pub const STEP_PERIOD_NS: u64 = 10_000_000;

fn topic(table: Table) -> &'static str {
    match table {
        Table::Steps => "/fame/steps",
        Table::Episodes => "/fame/episodes",
        Table::Evals => "/fame/evals",
        Table::MetaBuffer => "/fame/meta_buffer",
    }
}

fn message_type(table: Table) -> &'static str {
    match table {
        Table::Steps => "fame_msgs/msg/Step",
        Table::Episodes => "fame_msgs/msg/Episode",
        Table::Evals => "fame_msgs/msg/Eval",
        Table::MetaBuffer => "fame_msgs/msg/MetaSample",
    }
}

fn field_name(column: &Column) -> &'static str {
    match column.name {
        "return" => "episode_return",
        name => name,
    }
}

/// The `ros2msg` definition of a table's message for these spaces.
pub fn message_definition(table: Table, spaces: &Spaces) -> String {
    let mut out = String::new();
    for c in table.columns() {
        let ty = match c.kind {
            ColumnKind::U16 => "uint16",
            ColumnKind::U32 => "uint32",
            ColumnKind::U64 => "uint64",
            ColumnKind::F32 => "float32",
            ColumnKind::F64 => "float64",
            ColumnKind::Bool => "bool",
            ColumnKind::Utf8 => "string",
            ColumnKind::Observation | ColumnKind::Action => {
                let space = if c.kind == ColumnKind::Observation { &spaces.observation } else { &spaces.action };
                match space.storage() {
                    ValueStorage::Discrete => "int64",
                    ValueStorage::Bytes(_) => "uint8[]",
                    ValueStorage::Floats(_) => "float32[]",
                }
            }
        };
        if c.nullable {
            out.push_str(&format!("bool {}_valid\n", field_name(c)));
        }
        out.push_str(&format!("{ty} {}\n", field_name(c)));
    }
    out
}

/// Little-endian CDR with its 4-byte encapsulation header; alignment counts from after the header.
struct CdrWriter {
    buf: Vec<u8>,
}

impl CdrWriter {
    fn new() -> Self {
        CdrWriter { buf: vec![0x00, 0x01, 0x00, 0x00] }
    }
    fn align(&mut self, n: usize) {
        while !(self.buf.len() - 4).is_multiple_of(n) {
            self.buf.push(0);
        }
    }
    fn put<const N: usize>(&mut self, bytes: [u8; N]) {
        self.align(N);
        self.buf.extend_from_slice(&bytes);
    }
    fn field(&mut self, column: &Column, value: &FieldValue<'_>) {
        match value {
            FieldValue::U16(v) => self.put(v.to_le_bytes()),
            FieldValue::U32(v) => self.put(v.to_le_bytes()),
            FieldValue::U64(v) => {
                if column.nullable {
                    self.buf.push(v.is_some() as u8);
                }
                self.put(v.unwrap_or(0).to_le_bytes())
            }
            FieldValue::F32(v) => self.put(v.to_le_bytes()),
            FieldValue::F64(v) => self.put(v.to_le_bytes()),
            FieldValue::Bool(v) => {
                if column.nullable {
                    self.buf.push(v.is_some() as u8);
                }
                self.buf.push(v.unwrap_or(false) as u8)
            }
            FieldValue::Str(s) => {
                self.put((s.len() as u32 + 1).to_le_bytes());
                self.buf.extend_from_slice(s.as_bytes());
                self.buf.push(0);
            }
            FieldValue::Discrete(v) => self.put(v.to_le_bytes()),
            FieldValue::Bytes(b) => {
                self.put((b.len() as u32).to_le_bytes());
                self.buf.extend_from_slice(b);
            }
            FieldValue::Floats(f) => {
                self.put((f.len() as u32).to_le_bytes());
                for v in f.iter() {
                    self.buf.extend_from_slice(&v.to_le_bytes());
                }
            }
        }
    }
}

struct CdrReader<'a> {
    data: &'a [u8],
    pos: usize,
}

impl<'a> CdrReader<'a> {
    fn new(data: &'a [u8]) -> Result<Self, String> {
        match data {
            [0x00, 0x01, _, _, ..] => Ok(CdrReader { data, pos: 4 }),
            _ => Err("message is not little-endian CDR".into()),
        }
    }
    fn take(&mut self, n: usize, align: usize) -> Result<&'a [u8], String> {
        while !(self.pos - 4).is_multiple_of(align) {
            self.pos += 1;
        }
        let end = self.pos + n;
        let bytes = self.data.get(self.pos..end).ok_or("message ends early")?;
        self.pos = end;
        Ok(bytes)
    }
    fn get<const N: usize>(&mut self) -> Result<[u8; N], String> {
        Ok(self.take(N, N)?.try_into().unwrap())
    }
    fn flag(&mut self) -> Result<bool, String> {
        Ok(self.take(1, 1)?[0] != 0)
    }
    fn len(&mut self) -> Result<usize, String> {
        Ok(u32::from_le_bytes(self.get()?) as usize)
    }
    fn field(&mut self, column: &Column, storage: ValueStorage) -> Result<FieldValue<'a>, String> {
        let valid = if column.nullable && matches!(column.kind, ColumnKind::U64 | ColumnKind::Bool) {
            self.flag()?
        } else {
            true
        };
        Ok(match column.kind {
            ColumnKind::U16 => FieldValue::U16(u16::from_le_bytes(self.get()?)),
            ColumnKind::U32 => FieldValue::U32(u32::from_le_bytes(self.get()?)),
            ColumnKind::U64 => FieldValue::U64(Some(u64::from_le_bytes(self.get()?)).filter(|_| valid)),
            ColumnKind::F32 => FieldValue::F32(f32::from_le_bytes(self.get()?)),
            ColumnKind::F64 => FieldValue::F64(f64::from_le_bytes(self.get()?)),
            ColumnKind::Bool => FieldValue::Bool(Some(self.flag()?).filter(|_| valid)),
            ColumnKind::Utf8 => {
                let n = self.len()?;
                let bytes = self.take(n, 1)?;
                let text = bytes.strip_suffix(&[0]).ok_or("string without terminator")?;
                FieldValue::Str(Cow::Borrowed(std::str::from_utf8(text).map_err(|e| e.to_string())?))
            }
            ColumnKind::Observation | ColumnKind::Action => match storage {
                ValueStorage::Discrete => FieldValue::Discrete(i64::from_le_bytes(self.get()?)),
                ValueStorage::Bytes(_) => {
                    let n = self.len()?;
                    FieldValue::Bytes(Cow::Borrowed(self.take(n, 1)?))
                }
                ValueStorage::Floats(_) => {
                    let n = self.len()?;
                    let bytes = self.take(4 * n, 4)?;
                    let values = bytes.chunks_exact(4).map(|b| f32::from_le_bytes(b.try_into().unwrap()));
                    FieldValue::Floats(Cow::Owned(values.collect()))
                }
            },
        })
    }
}

fn storage_of(column: &Column, spaces: &Spaces) -> ValueStorage {
    match column.kind {
        ColumnKind::Action => spaces.action.storage(),
        _ => spaces.observation.storage(),
    }
}

/// What was written into a bag.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct BagSummary {
    pub path: PathBuf,
    pub steps: u64,
    pub episodes: u64,
    pub start_ns: u64,
    pub end_ns: u64,
}

fn mcap_error(path: &Path) -> impl Fn(mcap::McapError) -> StorageError + '_ {
    move |e| StorageError::writing(path, e, |e| StorageError::Mcap { path: path.to_path_buf(), detail: e.to_string() })
}

/// Writes the run's steps and episodes (from its Parquet store) as a rosbag2 bag in `out_dir` (by default
/// the run's `mcap/`). Episodes are interleaved at the time of their last step. The bag is built in a hidden
/// staging directory and put in place whole when complete (`guard::OutputDir`): a directory that is not a
/// bag this command wrote is refused, never removed. Into the run it holds the run's write lock; into
/// another directory, that directory's lock.
pub fn export(run: &RunDir, out_dir: Option<&Path>) -> Result<BagSummary> {
    let into_run = out_dir.is_none();
    let _lock = if into_run { Some(guard::lock_run(run)?) } else { None };
    let out_dir = out_dir.map(Path::to_path_buf).unwrap_or_else(|| run.mcap_dir());
    let spaces = reader::table_spaces(run, Table::Steps)?.ok_or_else(|| StorageError::Mcap {
        path: run.table_dir(Table::Steps),
        detail: "the run has no steps to export".into(),
    })?;
    let output = OutputDir::claim(&out_dir, "mcap", &[BAG_FILE, "metadata.yaml"], !into_run)?;
    let tmp_dir = output.staged().to_path_buf();
    let file_path = tmp_dir.join(BAG_FILE);
    let err = mcap_error(&file_path);
    let file = File::create(&file_path).at(&file_path)?;
    let mut writer = mcap::WriteOptions::new()
        .profile("ros2")
        .library(format!("fame {}", env!("CARGO_PKG_VERSION")))
        .compression(Some(mcap::Compression::Zstd))
        .chunk_size(Some(4 << 20))
        .create(BufWriter::new(file))
        .map_err(&err)?;

    let mut channel = |table: Table| -> Result<u16> {
        let schema =
            writer.add_schema(message_type(table), "ros2msg", message_definition(table, &spaces).as_bytes());
        let schema = schema.map_err(&err)?;
        let metadata = BTreeMap::from([
            ("offered_qos_profiles".to_string(), String::new()),
            (META_TABLE.to_string(), table.name().to_string()),
            (META_SPACES.to_string(), serde_json::to_string(&spaces).expect("spaces serialise")),
        ]);
        writer.add_channel(schema, topic(table), "cdr", &metadata).map_err(&err)
    };
    let step_channel = channel(Table::Steps)?;
    let episode_channel = channel(Table::Episodes)?;

    // Episodes are few: hold them, ordered by the index of their last step, and interleave.
    let mut episodes: Vec<(u64, Vec<u8>)> = Vec::new();
    for batch in reader::batches(run, Table::Episodes)? {
        let batch = batch?;
        let rows = view(&batch, Table::Episodes, run)?;
        // The schema is checked by `view`: these columns are there with these types.
        let start = batch.column_by_name("start_index").expect("checked").as_primitive::<UInt64Type>();
        let length = batch.column_by_name("length").expect("checked").as_primitive::<UInt32Type>();
        for i in 0..rows.len() {
            let last = start.value(i) + (length.value(i) as u64).max(1) - 1;
            episodes.push((last, encode(Table::Episodes, &rows.fields(i))));
        }
    }
    episodes.sort_by_key(|(last, _)| *last);
    let mut pending = episodes.into_iter().peekable();

    let mut summary = BagSummary { path: out_dir.join(BAG_FILE), steps: 0, episodes: 0, start_ns: u64::MAX, end_ns: 0 };
    let mut write = |writer: &mut mcap::Writer<_>, channel_id: u16, sequence: u64, time: u64, data: &[u8]| {
        summary.start_ns = summary.start_ns.min(time);
        summary.end_ns = summary.end_ns.max(time);
        let header = mcap::records::MessageHeader { channel_id, sequence: sequence as u32, log_time: time, publish_time: time };
        writer.write_to_known_channel(&header, data).map_err(&err)
    };
    let (mut steps, mut episodes_written) = (0u64, 0u64);
    for batch in reader::batches(run, Table::Steps)? {
        let batch = batch?;
        let rows = view(&batch, Table::Steps, run)?;
        let index_column = batch.column_by_name("index").expect("checked").as_primitive::<UInt64Type>();
        for i in 0..rows.len() {
            let index = index_column.value(i);
            write(&mut writer, step_channel, steps, index * STEP_PERIOD_NS, &encode(Table::Steps, &rows.fields(i)))?;
            steps += 1;
            while pending.peek().is_some_and(|(last, _)| *last <= index) {
                let (last, data) = pending.next().unwrap();
                write(&mut writer, episode_channel, episodes_written, last * STEP_PERIOD_NS, &data)?;
                episodes_written += 1;
            }
        }
    }
    for (last, data) in pending {
        write(&mut writer, episode_channel, episodes_written, last * STEP_PERIOD_NS, &data)?;
        episodes_written += 1;
    }
    writer.finish().map_err(&err)?;
    let file = writer.into_inner().into_inner().map_err(|e| e.into_error()).at(&file_path)?;
    file.sync_all().at(&file_path)?;
    drop(file);
    crate::digest::record_file(&file_path)?;

    summary.steps = steps;
    summary.episodes = episodes_written;
    if summary.start_ns == u64::MAX {
        summary.start_ns = 0;
    }
    let yaml = metadata_yaml(&summary);
    atomic::write_file(&tmp_dir.join("metadata.yaml"), yaml.as_bytes())?;
    output.commit()?;
    Ok(summary)
}

fn view<'a>(batch: &'a RecordBatch, table: Table, run: &RunDir) -> Result<BatchRows<'a>> {
    BatchRows::new(table, batch).map_err(|detail| StorageError::Schema {
        path: run.table_dir(table),
        table: table.name().into(),
        detail,
    })
}

fn encode(table: Table, fields: &[FieldValue<'_>]) -> Vec<u8> {
    let mut cdr = CdrWriter::new();
    for (column, value) in table.columns().iter().zip(fields) {
        cdr.field(column, value);
    }
    cdr.buf
}

/// The rosbag2 `metadata.yaml` of a bag of steps and episodes.
fn metadata_yaml(s: &BagSummary) -> String {
    let duration = s.end_ns.saturating_sub(s.start_ns);
    let topics: String = [(Table::Steps, s.steps), (Table::Episodes, s.episodes)]
        .iter()
        .map(|(table, count)| {
            format!(
                "    - topic_metadata:\n        name: {}\n        type: {}\n        serialization_format: cdr\n        offered_qos_profiles: \"\"\n        type_description_hash: \"\"\n      message_count: {count}\n",
                topic(*table),
                message_type(*table)
            )
        })
        .collect();
    format!(
        "rosbag2_bagfile_information:\n  version: 8\n  storage_identifier: mcap\n  duration:\n    nanoseconds: {duration}\n  starting_time:\n    nanoseconds_since_epoch: {start}\n  message_count: {total}\n  topics_with_message_count:\n{topics}  compression_format: \"\"\n  compression_mode: \"\"\n  relative_file_paths:\n    - {BAG_FILE}\n  files:\n    - path: {BAG_FILE}\n      starting_time:\n        nanoseconds_since_epoch: {start}\n      duration:\n        nanoseconds: {duration}\n      message_count: {total}\n  custom_data: {{}}\n  ros_distro: \"\"\n",
        start = s.start_ns,
        total = s.steps + s.episodes,
    )
}

/// The largest chunk a bag may ask to be decompressed into (fame writes 4 MiB chunks).
const MAX_CHUNK_BYTES: u64 = 1 << 30;

/// Calls `f(channel, sequence, data)` for every message of an MCAP file, in file order, with every size
/// read from the file bounded before anything is allocated from it: the `mcap` crate's message stream
/// reserves a chunk's declared size before checking it, so a damaged bag could ask for petabytes and end
/// the process. Records are read raw (chunks not opened by the crate); a chunk is decompressed here into at
/// most its declared size (itself at most [`MAX_CHUNK_BYTES`]) and its records read from that buffer.
fn for_each_message(bytes: &[u8], path: &Path, mut f: impl FnMut(&mcap::records::Channel, u32, &[u8]) -> Result<()>) -> Result<()> {
    use mcap::records::Record;
    let bad = |detail: String| StorageError::Mcap { path: path.to_path_buf(), detail };
    let mut channels: HashMap<u16, mcap::records::Channel> = HashMap::new();
    let mut on_record = |record: Record<'_>, channels: &mut HashMap<u16, mcap::records::Channel>| -> Result<()> {
        match record {
            Record::Channel(c) => {
                channels.insert(c.id, c);
            }
            Record::Message { header, data } => {
                let channel = channels
                    .get(&header.channel_id)
                    .ok_or_else(|| bad(format!("message {} names channel {}, which is not defined before it", header.sequence, header.channel_id)))?;
                f(channel, header.sequence, &data)?;
            }
            _ => {}
        }
        Ok(())
    };
    let reader = mcap::read::LinearReader::new(bytes).map_err(|e| bad(e.to_string()))?;
    for record in reader {
        match record.map_err(|e| bad(e.to_string()))? {
            Record::Chunk { header, data } => {
                if header.uncompressed_size > MAX_CHUNK_BYTES {
                    return Err(bad(format!("a chunk declares {} uncompressed bytes, more than a bag of fame holds", header.uncompressed_size)));
                }
                let size = header.uncompressed_size as usize;
                let inner: Cow<'_, [u8]> = match header.compression.as_str() {
                    "" => data,
                    "zstd" => Cow::Owned(zstd::bulk::decompress(&data, size).map_err(|e| bad(format!("a zstd chunk does not decompress: {e}")))?),
                    other => return Err(bad(format!("chunks compressed with `{other}` are not read (fame writes zstd)"))),
                };
                if inner.len() != size {
                    return Err(bad(format!("a chunk holds {} bytes but declares {size}", inner.len())));
                }
                for record in mcap::read::LinearReader::sans_magic(&inner) {
                    on_record(record.map_err(|e| bad(e.to_string()))?, &mut channels)?;
                }
            }
            other => on_record(other, &mut channels)?,
        }
    }
    Ok(())
}

/// The tables read back from a bag of ours.
#[derive(Debug)]
pub struct BagTables {
    pub spaces: Spaces,
    pub steps: Vec<RecordBatch>,
    pub episodes: Vec<RecordBatch>,
}

/// Reads an MCAP file written by [`export`] (the file, or its bag directory) back into steps and episodes
/// batches of the tables' schemas, in the order the messages were logged.
pub fn read(path: &Path) -> Result<BagTables> {
    let path = if path.is_dir() { path.join(BAG_FILE) } else { path.to_path_buf() };
    let bytes = crate::digest::read_checked(&path)?;
    let bad = |detail: String| StorageError::Mcap { path: path.clone(), detail };
    let mut spaces: Option<Spaces> = None;
    let mut buffers: Vec<(Table, RowBuffer)> = Vec::new();
    let (mut steps, mut episodes): (Vec<RecordBatch>, Vec<RecordBatch>) = (Vec::new(), Vec::new());
    let mut keep = |table: Table, batch: RecordBatch| match table {
        Table::Steps => steps.push(batch),
        Table::Episodes => episodes.push(batch),
        _ => {}
    };
    const BATCH: usize = 8192;
    for_each_message(&bytes, &path, |channel, sequence, data| {
        let meta = &channel.metadata;
        let Some(table) = meta.get(META_TABLE).and_then(|t| Table::from_name(t)) else {
            return Err(bad(format!("channel `{}` was not written by fame (no `{META_TABLE}` metadata)", channel.topic)));
        };
        if channel.message_encoding != "cdr" {
            return Err(bad(format!("channel `{}` is not CDR-encoded", channel.topic)));
        }
        let channel_spaces: Spaces = meta
            .get(META_SPACES)
            .and_then(|s| serde_json::from_str(s).ok())
            .ok_or_else(|| bad(format!("channel `{}` has no readable `{META_SPACES}` metadata", channel.topic)))?;
        channel_spaces.check().map_err(|e| bad(format!("channel `{}`: `{META_SPACES}`: {e}", channel.topic)))?;
        let spaces = spaces.get_or_insert_with(|| channel_spaces.clone());
        if *spaces != channel_spaces {
            return Err(bad("channels disagree on the spaces".into()));
        }
        let slot = match buffers.iter().position(|(t, _)| *t == table) {
            Some(i) => i,
            None => {
                buffers.push((table, RowBuffer::new(table, spaces, BATCH)));
                buffers.len() - 1
            }
        };
        let mut cdr = CdrReader::new(data).map_err(&bad)?;
        let fields = table
            .columns()
            .iter()
            .map(|c| cdr.field(c, storage_of(c, spaces)))
            .collect::<Result<Vec<_>, String>>()
            .map_err(|e| bad(format!("message {sequence} on `{}`: {e}", channel.topic)))?;
        let buffer = &mut buffers[slot].1;
        buffer.push_fields(&fields)?;
        if buffer.len() >= BATCH {
            keep(table, buffer.finish());
        }
        Ok(())
    })?;
    for (table, mut buffer) in buffers {
        if !buffer.is_empty() {
            keep(table, buffer.finish());
        }
    }
    let spaces = spaces.ok_or_else(|| bad("the file holds no fame messages".into()))?;
    Ok(BagTables { spaces, steps, episodes })
}
