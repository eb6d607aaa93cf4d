//! Bounded fuzzing of the run directory's readers: whatever bytes a part file, `manifest.json`, `card.json`
//! or `model.safetensors` holds, every reader answers `Ok` or a typed error, never a panic.
//!
//! Each property mutates valid files written by the crate itself (bit flips, bytes and integers set,
//! truncation, inserted, deleted, overwritten and repeated ranges; structural mutations of the JSON
//! documents) or starts from random bytes, and drives the readers a job would call on it. The number of
//! cases per property is fixed and the generator seeded, so a run is reproducible and bounded (a few seconds
//! in release); `fuzz_support` documents the knobs (more cases, another seed, list every panic in one run).

mod common;
mod fuzz_parts;
mod fuzz_support;

use std::fs;
use std::path::Path;
use std::sync::Arc;

use arrow_array::RecordBatch;
use arrow_schema::Schema;
use parquet::arrow::arrow_writer::ArrowWriterOptions;
use parquet::arrow::ArrowWriter;
use parquet::basic::Compression;
use parquet::file::metadata::KeyValue;
use parquet::file::properties::WriterProperties;
use proptest::prelude::*;
use proptest::sample::Index;

use fame_storage::checkpoint::{CheckpointCard, Checkpoints, Tensor, TensorDtype, CARD, WEIGHTS};
use fame_storage::schema::{META_FORMAT, META_SPACES, META_TABLE};
use fame_storage::{
    reader, BatchRows, Checkpoint, Dtype, EpisodeRow, EvalRow, Learner, Manifest, MetaRow, Row, RunDir, Space, Spaces,
    Status, StepRow, StorageError, Table, ValueStorage,
};
use fuzz_parts::*;
use fuzz_support::json::{self, JsonOp};
use fuzz_support::{describe_mutations, mutated, mutations, replace_file, Mutation};

// ---------------------------------------------------------------------------------------------------------
// Driving the readers.

/// Decodes every row of a batch as the table's row type, and as plain fields.
fn decode_rows<'a, R: Row<'a> + std::fmt::Debug>(rows: &BatchRows<'a>) -> bool {
    let mut all_ok = true;
    for i in 0..rows.len() {
        match rows.get::<R>(i) {
            Ok(r) => {
                std::hint::black_box(&r);
            }
            Err(e) => {
                std::hint::black_box(e);
                all_ok = false;
            }
        }
        std::hint::black_box(rows.fields(i));
    }
    all_ok
}

fn decode(table: Table, rows: &BatchRows<'_>) -> bool {
    match table {
        Table::Steps => decode_rows::<StepRow>(rows),
        Table::Episodes => decode_rows::<EpisodeRow>(rows),
        Table::Evals => decode_rows::<EvalRow>(rows),
        Table::MetaBuffer => decode_rows::<MetaRow>(rows),
    }
}

/// Every reader of a part: `open_part` and its batches (with the file's schema put back, viewed and decoded
/// row by row), then the run-level `parts`, `stats`, `table_spaces` and `batches`. The outcome names how
/// far the file got.
fn exercise_part(run: &RunDir, path: &Path, table: Table, batch_rows: Option<usize>) -> &'static str {
    let mut outcome = "open: error";
    let opened = reader::open_part(path, table, batch_rows);
    if let Err(e) = &opened {
        outcome = match e {
            StorageError::Parquet { .. } => "open: Parquet error",
            StorageError::Schema { .. } => "open: Schema error",
            StorageError::Corrupt { .. } => "open: Corrupt error",
            StorageError::Arrow { .. } => "open: Arrow error",
            _ => "open: other error",
        };
    }
    if let Ok(open) = opened {
        outcome = "decoded";
        std::hint::black_box((open.spaces.observation.len(), open.spaces.action.storage()));
        let schema = open.schema.clone();
        for batch in open.reader.take(100_000) {
            let Ok(batch) = batch else {
                outcome = "batch: error";
                break;
            };
            let Ok(batch) = batch.with_schema(schema.clone()) else {
                outcome = "with_schema: error";
                break;
            };
            match BatchRows::new(table, &batch) {
                Ok(rows) => {
                    if !decode(table, &rows) {
                        outcome = "row: error";
                    }
                }
                Err(_) => {
                    outcome = "BatchRows: error";
                    break;
                }
            }
        }
    }
    let _ = std::hint::black_box(reader::parts(run, table));
    let _ = std::hint::black_box(reader::stats(run, table));
    let _ = std::hint::black_box(reader::table_spaces(run, table));
    if let Ok(all) = reader::batches(run, table) {
        for batch in all.take(100_000) {
            if let Ok(batch) = batch {
                if let Ok(rows) = BatchRows::new(table, &batch) {
                    std::hint::black_box(rows.len());
                }
            }
        }
    }
    outcome
}

fn fuzz_part(table: Table, cases: u32) {
    let seeds = part_seeds(table);
    let s = scratch(table);
    // The seeds themselves read back whole.
    for seed in seeds {
        replace_file(&s.part, &seed.bytes);
        assert_eq!(exercise_part(&s.run, &s.part, table, None), "decoded", "{}", seed.name);
    }
    fuzz_support::run(
        &format!("{} part", table.name()),
        cases,
        part_input(),
        |input| {
            let (bytes, batch_rows) = part_bytes(seeds, input);
            replace_file(&s.part, &bytes);
            Ok(exercise_part(&s.run, &s.part, table, batch_rows))
        },
        |input| describe_part(seeds, input),
    );
}

/// Cases of each table's part property (about 1 ms each in release).
const PART_CASES: u32 = 2000;

#[test]
fn steps_part() {
    fuzz_part(Table::Steps, PART_CASES);
}

#[test]
fn episodes_part() {
    fuzz_part(Table::Episodes, PART_CASES);
}

#[test]
fn evals_part() {
    fuzz_part(Table::Evals, PART_CASES);
}

#[test]
fn meta_buffer_part() {
    fuzz_part(Table::MetaBuffer, PART_CASES);
}

// ---------------------------------------------------------------------------------------------------------
// Property: a part whose metadata is mutated while its data stays valid: the embedded Arrow schema
// (`ARROW:schema`, a base64 IPC message) and the fame keys.

#[derive(Clone, Debug)]
struct MetaInput {
    table: Index,
    seed: Index,
    /// Mutations of the decoded IPC bytes of `ARROW:schema` (none: left as written).
    ipc: Vec<Mutation>,
    /// Whether the fame keys are also written as plain key-value metadata (they then take precedence over
    /// the copies inside the IPC schema).
    fame_keys: bool,
    /// Mutations of the text of one fame key (0 table, 1 format version, 2 spaces).
    key: Option<(u8, Vec<Mutation>)>,
}

fn meta_input() -> impl Strategy<Value = MetaInput> {
    (
        any::<Index>(),
        any::<Index>(),
        proptest::collection::vec(fuzz_support::mutation(), 0..4),
        any::<bool>(),
        proptest::option::of((0u8..3, mutations(3))),
    )
        .prop_map(|(table, seed, ipc, fame_keys, key)| MetaInput { table, seed, ipc, fame_keys, key })
}

struct MetaSeed {
    name: String,
    table: Table,
    schema: Arc<Schema>,
    batches: Vec<RecordBatch>,
    ipc: Vec<u8>,
}

fn meta_seeds() -> Vec<MetaSeed> {
    let dir = tempfile::tempdir().unwrap();
    let mut out = Vec::new();
    for table in Table::ALL {
        for (label, spaces) in [("tiny-u8", tiny_bytes_spaces()), ("tiny-f32", tiny_floats_spaces())] {
            let path = write_rows(&dir.path().join(format!("{}-{label}", table.name())), table, &spaces, 5).pop().unwrap();
            let file = fs::File::open(&path).unwrap();
            let builder = parquet::arrow::arrow_reader::ParquetRecordBatchReaderBuilder::try_new(file).unwrap();
            let kv = builder.metadata().file_metadata().key_value_metadata().cloned().unwrap_or_default();
            let encoded = kv.iter().find(|k| k.key == "ARROW:schema").and_then(|k| k.value.clone()).expect("ARROW:schema");
            let ipc = fuzz_support::base64_decode(&encoded).unwrap();
            assert_eq!(fuzz_support::base64_encode(&ipc), encoded, "base64 round trip");
            let (schema, batches) = read_batches(&path, table);
            out.push(MetaSeed { name: format!("{}/{label}/5 rows", table.name()), table, schema, batches, ipc });
        }
    }
    out
}

fn meta_file(seed: &MetaSeed, input: &MetaInput) -> Vec<u8> {
    let ipc = mutated(&seed.ipc, &input.ipc);
    let mut kv = vec![KeyValue::new("ARROW:schema".to_string(), fuzz_support::base64_encode(&ipc))];
    let mut fame = [
        (META_TABLE, seed.schema.metadata()[META_TABLE].clone()),
        (META_FORMAT, seed.schema.metadata()[META_FORMAT].clone()),
        (META_SPACES, seed.schema.metadata()[META_SPACES].clone()),
    ];
    if let Some((k, ms)) = &input.key {
        let v = &mut fame[*k as usize].1;
        *v = String::from_utf8_lossy(&mutated(v.as_bytes(), ms)).into_owned();
    }
    if input.fame_keys || input.key.is_some() {
        kv.extend(fame.iter().map(|(k, v)| KeyValue::new(k.to_string(), v.clone())));
    }
    let props = WriterProperties::builder()
        .set_compression(Compression::UNCOMPRESSED)
        .set_max_row_group_row_count(Some(2))
        .set_key_value_metadata(Some(kv))
        .build();
    let options = ArrowWriterOptions::new().with_properties(props).with_skip_arrow_metadata(true);
    let mut out = Vec::new();
    let mut w = ArrowWriter::try_new_with_options(&mut out, seed.schema.clone(), options).unwrap();
    for b in &seed.batches {
        w.write(b).unwrap();
    }
    w.close().unwrap();
    out
}

#[test]
fn part_metadata() {
    let seeds = meta_seeds();
    let scratches: Vec<Scratch> = Table::ALL.iter().map(|&t| scratch(t)).collect();
    let pick = |input: &MetaInput| {
        let of_table: Vec<&MetaSeed> = {
            let t = Table::ALL[input.table.index(4)];
            seeds.iter().filter(|s| s.table == t).collect()
        };
        of_table[input.seed.index(of_table.len())]
    };
    fuzz_support::run(
        "part metadata",
        1000,
        meta_input(),
        |input| {
            let seed = pick(input);
            let s = &scratches[Table::ALL.iter().position(|t| *t == seed.table).unwrap()];
            replace_file(&s.part, &meta_file(seed, input));
            Ok(exercise_part(&s.run, &s.part, seed.table, None))
        },
        |input| {
            let seed = pick(input);
            let key = input.key.as_ref().map(|(k, ms)| {
                let (name, v) = [
                    (META_TABLE, &seed.schema.metadata()[META_TABLE]),
                    (META_FORMAT, &seed.schema.metadata()[META_FORMAT]),
                    (META_SPACES, &seed.schema.metadata()[META_SPACES]),
                ][*k as usize];
                format!("; key `{name}` = {:?}", String::from_utf8_lossy(&mutated(v.as_bytes(), ms)))
            });
            format!(
                "seed `{}` rewritten uncompressed with its ARROW:schema ({} IPC bytes) mutated: [{}]; fame keys as plain metadata: {}{}",
                seed.name,
                seed.ipc.len(),
                describe_mutations(&seed.ipc, &input.ipc),
                input.fame_keys || input.key.is_some(),
                key.unwrap_or_default()
            )
        },
    );
}

// ---------------------------------------------------------------------------------------------------------
// Property: parts whose recorded spaces are odd but consistent with their columns (discrete observations,
// byte-valued actions, empty and huge shapes), written through the crate's generic row buffer.

#[derive(Clone, Debug)]
enum SpaceChoice {
    Discrete(u64),
    Box(Vec<usize>, Dtype),
}

fn space_choice() -> impl Strategy<Value = SpaceChoice> {
    let dim = prop_oneof![4 => 0usize..5, 1 => Just(0usize), 1 => Just(1usize << 32), 1 => Just(usize::MAX), 1 => Just(1usize << 63)];
    prop_oneof![
        1 => prop_oneof![Just(0u64), Just(1), Just(6), Just(u64::MAX)].prop_map(SpaceChoice::Discrete),
        3 => (proptest::collection::vec(dim, 0..4), prop_oneof![Just(Dtype::Bool), Just(Dtype::U8), Just(Dtype::F32)])
            .prop_map(|(s, d)| SpaceChoice::Box(s, d)),
    ]
}

impl SpaceChoice {
    fn space(&self) -> Space {
        match self {
            SpaceChoice::Discrete(n) => Space::Discrete { n: *n },
            SpaceChoice::Box(shape, dtype) => Space::Box { shape: shape.clone(), dtype: *dtype, low: 0.into(), high: 1.into() },
        }
    }
}

#[derive(Clone, Debug)]
struct OddInput {
    table: Index,
    observation: SpaceChoice,
    action: SpaceChoice,
    rows: usize,
    /// Label columns hold these instead of valid labels (when given).
    label: Option<String>,
    nulls: bool,
    /// The file records an observation shape of `[w + 2^32]` instead of the real one of width `w`: the same
    /// column type once the width is cast to i32.
    alias: bool,
}

fn odd_input() -> impl Strategy<Value = OddInput> {
    (
        any::<Index>(),
        space_choice(),
        space_choice(),
        0usize..5,
        proptest::option::of(prop_oneof![Just(String::new()), Just("Fast".to_string()), "[a-z]{0,6}"]),
        any::<bool>(),
        proptest::bool::weighted(0.2),
    )
        .prop_map(|(table, observation, action, rows, label, nulls, alias)| OddInput { table, observation, action, rows, label, nulls, alias })
}

/// One row of a table, column by column, for these spaces (None: the spaces cannot be stored, e.g. a box of
/// a billion elements).
fn odd_fields(table: Table, spaces: &Spaces, input: &OddInput, i: usize) -> Option<Vec<fame_storage::FieldValue<'static>>> {
    use fame_storage::schema::ColumnKind;
    use fame_storage::FieldValue;
    use std::borrow::Cow;
    let labels = ["fast", "warmup", "greedy", "meta", "train", "stochastic"];
    let mut out = Vec::new();
    for c in table.columns() {
        let value = |storage: ValueStorage| -> Option<FieldValue<'static>> {
            Some(match storage {
                ValueStorage::Discrete => FieldValue::Discrete(i as i64 - 1),
                ValueStorage::Bytes(w) if w <= 4096 => FieldValue::Bytes(Cow::Owned(vec![i as u8; w])),
                ValueStorage::Floats(w) if w <= 4096 => FieldValue::Floats(Cow::Owned(vec![i as f32; w])),
                _ => return None,
            })
        };
        out.push(match c.kind {
            ColumnKind::U16 => FieldValue::U16(i as u16),
            ColumnKind::U32 => FieldValue::U32(i as u32),
            ColumnKind::U64 => FieldValue::U64(if c.nullable && input.nulls { None } else { Some(i as u64) }),
            ColumnKind::F32 => FieldValue::F32(f32::NAN),
            ColumnKind::F64 => FieldValue::F64(f64::INFINITY),
            ColumnKind::Bool => FieldValue::Bool(if c.nullable && input.nulls { None } else { Some(i % 2 == 0) }),
            ColumnKind::Utf8 => FieldValue::Str(Cow::Owned(match &input.label {
                Some(l) => l.clone(),
                None if c.name.ends_with("name") => "minatar/breakout".to_string(),
                None => labels
                    .iter()
                    .find(|l| match c.name {
                        "phase" => ["warmup", "train"].contains(l),
                        "mode" => ["greedy", "stochastic"].contains(l),
                        _ => ["fast", "meta"].contains(l),
                    })
                    .unwrap()
                    .to_string(),
            })),
            ColumnKind::Observation => value(spaces.observation.storage())?,
            ColumnKind::Action => value(spaces.action.storage())?,
        });
    }
    Some(out)
}

#[test]
fn part_odd_spaces() {
    let scratches: Vec<Scratch> = Table::ALL.iter().map(|&t| scratch(t)).collect();
    fuzz_support::run(
        "part with odd spaces",
        1000,
        odd_input(),
        |input| {
            let k = input.table.index(4);
            let table = Table::ALL[k];
            let s = &scratches[k];
            let spaces = Spaces { observation: input.observation.space(), action: input.action.space() };
            // Spaces of more than a few thousand elements per value are not written (the buffer would be sized
            // from them); the alias below reaches the readers with huge shapes instead.
            let storable = |sp: &Space| match sp.storage() {
                ValueStorage::Bytes(w) | ValueStorage::Floats(w) => w <= 4096,
                ValueStorage::Discrete => true,
            };
            if !storable(&spaces.observation) || !storable(&spaces.action) {
                return Ok("unstorable");
            }
            // Writing is not under test: a buffer or a writer that refuses (or panics on) the spaces skips the
            // case, and says so.
            let written = fuzz_support::catch(|| -> Result<Vec<u8>, String> {
                let mut buffer = fame_storage::RowBuffer::new(table, &spaces, input.rows);
                for i in 0..input.rows {
                    let fields = odd_fields(table, &spaces, input, i).ok_or("unstorable")?;
                    buffer.push_fields(&fields).map_err(|e| e.to_string())?;
                }
                let mut batch = buffer.finish();
                if input.alias {
                    if let Space::Box { dtype, low, high, .. } = &spaces.observation {
                        let w = spaces.observation.len();
                        let recorded = Spaces {
                            observation: Space::Box { shape: vec![w + (1usize << 32)], dtype: *dtype, low: low.clone(), high: high.clone() },
                            action: spaces.action.clone(),
                        };
                        let mut md = batch.schema().metadata().clone();
                        md.insert(META_SPACES.to_string(), serde_json::to_string(&recorded).unwrap());
                        let schema = Arc::new(Schema::new_with_metadata(batch.schema().fields().clone(), md));
                        batch = RecordBatch::try_new(schema, batch.columns().to_vec()).map_err(|e| e.to_string())?;
                    }
                }
                let mut out = Vec::new();
                let mut w = ArrowWriter::try_new(&mut out, batch.schema(), None).map_err(|e| e.to_string())?;
                w.write(&batch).map_err(|e| e.to_string())?;
                w.close().map_err(|e| e.to_string())?;
                Ok(out)
            });
            let bytes = match written.value {
                Ok(Ok(b)) => b,
                Ok(Err(_)) => return Ok("not writable"),
                Err(p) => {
                    fuzz_support::note("part with odd spaces", format!("the WRITER side panicked (RowBuffer/ArrowWriter; not a reader): {} at {}", p.message, p.location), || format!("{input:?}"));
                    return Ok("writer panicked");
                }
            };
            replace_file(&s.part, &bytes);
            let outcome = exercise_part(&s.run, &s.part, table, None);
            if let Ok(open) = reader::open_part(&s.part, table, None) {
                // A file whose recorded shape does not match its column width is accepted (the width is
                // the product of the shape, wrapped or cast to i32).
                let width = |sp: &Space| -> Option<u128> {
                    match sp {
                        Space::Box { shape, .. } => Some(shape.iter().map(|&d| d as u128).try_fold(1u128, |a, d| a.checked_mul(d)).unwrap_or(u128::MAX)),
                        _ => None,
                    }
                };
                for (what, sp) in [("observation", &open.spaces.observation), ("action", &open.spaces.action)] {
                    if let Some(w) = width(sp) {
                        if w > i32::MAX as u128 {
                            fuzz_support::note(
                                "part with odd spaces",
                                format!("a part recording an {what} shape whose product exceeds i32::MAX (or usize) opens without error: the column width is the product wrapped/cast to i32"),
                                || format!("{:?}", open.spaces),
                            );
                        }
                    }
                }
            }
            Ok(outcome)
        },
        |input| format!("{input:?}"),
    );
}

// ---------------------------------------------------------------------------------------------------------
// Property: manifest.json.

fn manifest_seeds() -> Vec<String> {
    let dir = tempfile::tempdir().unwrap();
    let mut out = Vec::new();
    let mut add = |m: &mut Manifest| {
        let run = RunDir::new(dir.path().join(format!("m{}", out.len())));
        m.save(&run).unwrap();
        Manifest::load(&run).unwrap();
        out.push(fs::read_to_string(run.manifest_path()).unwrap());
    };
    let tasks: Vec<(u16, String, u64)> = common::TASK_NAMES.iter().enumerate().map(|(i, n)| (i as u16, n.to_string(), 1000)).collect();
    let mut m = Manifest::new("run-1", "fame", 3, common::minatar_spaces(), tasks);
    m.config = serde_json::json!({"seed": 3, "steps_per_task": 1000, "learner": {"lr": 0.001}, "meta": {"tau": 1.0}});
    m.sequence[0].status = Status::Complete;
    m.sequence[0].steps_done = 1000;
    m.sequence[1].status = Status::Running;
    m.sequence[1].steps_done = 10;
    m.status = Status::Running;
    m.set_artifact("steps/task=00", Status::Complete, Some(1000));
    m.set_artifact("mcap", Status::Failed, None);
    add(&mut m);
    let mut m = Manifest::new("mw", "average", u64::MAX, common::metaworld_spaces(), vec![(0, "metaworld/reach".into(), 1200)]);
    add(&mut m);
    let mut m = Manifest::new("atari", "reset", 0, common::atari_spaces(), vec![(0, "ale/Freeway?mode=0".into(), 80_000), (0, "ale/Freeway?mode=0".into(), 80_000)]);
    add(&mut m);
    out
}

#[derive(Clone, Debug)]
enum ManifestInput {
    Bytes { seed: Index, mutations: Vec<Mutation> },
    Json { seed: Index, ops: Vec<JsonOp>, pretty: bool },
    Lines { seed: Index, ops: Vec<fuzz_support::LineOp> },
    Random(Vec<u8>),
}

fn manifest_input() -> impl Strategy<Value = ManifestInput> {
    prop_oneof![
        3 => (any::<Index>(), mutations(4)).prop_map(|(seed, mutations)| ManifestInput::Bytes { seed, mutations }),
        5 => (any::<Index>(), proptest::collection::vec(json::op(), 1..4), any::<bool>()).prop_map(|(seed, ops, pretty)| ManifestInput::Json { seed, ops, pretty }),
        1 => (any::<Index>(), proptest::collection::vec(fuzz_support::line_op(), 1..3)).prop_map(|(seed, ops)| ManifestInput::Lines { seed, ops }),
        1 => proptest::collection::vec(any::<u8>(), 0..300).prop_map(ManifestInput::Random),
    ]
}

fn manifest_text(seeds: &[String], input: &ManifestInput) -> Vec<u8> {
    match input {
        ManifestInput::Bytes { seed, mutations } => mutated(seeds[seed.index(seeds.len())].as_bytes(), mutations),
        ManifestInput::Json { seed, ops, pretty } => {
            let doc: serde_json::Value = serde_json::from_str(&seeds[seed.index(seeds.len())]).unwrap();
            json::apply_ops(&doc, ops, *pretty).into_bytes()
        }
        ManifestInput::Lines { seed, ops } => {
            let mut t = seeds[seed.index(seeds.len())].clone();
            for op in ops {
                t = fuzz_support::apply_line_op(&t, op);
            }
            t.into_bytes()
        }
        ManifestInput::Random(b) => b.clone(),
    }
}

#[test]
fn manifest() {
    let seeds = manifest_seeds();
    let dir = tempfile::tempdir().unwrap();
    let run = RunDir::new(dir.path().join("run"));
    let again = RunDir::new(dir.path().join("again"));
    fs::create_dir_all(run.root()).unwrap();
    fuzz_support::run(
        "manifest.json",
        2000,
        manifest_input(),
        |input| {
            replace_file(&run.manifest_path(), &manifest_text(&seeds, input));
            let Ok(mut m) = Manifest::load(&run) else { return Ok("load: error") };
            // What a job does with a loaded manifest: its spaces give the tables' schemas; it is saved back.
            for t in Table::ALL {
                std::hint::black_box((t.schema(&m.spaces), t.row_width(&m.spaces)));
            }
            let before = m.clone();
            m.save(&again).map_err(|e| format!("a loaded manifest does not save: {e}"))?;
            match Manifest::load(&again) {
                Ok(back) if Manifest { updated: before.updated.clone(), ..back.clone() } == before => Ok("loaded"),
                Ok(_) => {
                    fuzz_support::note("manifest.json", "a loaded manifest saved and loaded again differs", || String::from_utf8_lossy(&manifest_text(&seeds, input)).into_owned());
                    Ok("loaded (round trip differs)")
                }
                Err(e) => {
                    fuzz_support::note("manifest.json", format!("a loaded manifest, saved, does not load again: {e}"), || String::from_utf8_lossy(&manifest_text(&seeds, input)).into_owned());
                    Ok("loaded (does not reload)")
                }
            }
        },
        |input| format!("{input:?}\n    text: {:?}", String::from_utf8_lossy(&manifest_text(&seeds, input))),
    );
}

// ---------------------------------------------------------------------------------------------------------
// Property: a checkpoint's card.json and model.safetensors.

struct CheckpointSeed {
    role: Learner,
    position: u16,
    card: Vec<u8>,
    weights: Vec<u8>,
}

fn checkpoint_seeds() -> Vec<CheckpointSeed> {
    let dir = tempfile::tempdir().unwrap();
    let run = RunDir::new(dir.path());
    let store = Checkpoints::new(&run);
    let card = |role: &str, task: u16| CheckpointCard {
        learner: "dqn".into(),
        role: role.into(),
        network: serde_json::json!({"conv": [16, 3], "hidden": [128], "actions": 6}),
        task_position: task,
        step: None,
        task_name: common::TASK_NAMES[task as usize % 3].into(),
        sequence: common::TASK_NAMES.iter().map(|s| s.to_string()).collect(),
        config_hash: "abc123".into(),
        created: fame_storage::manifest::now(),
    };
    let w: Vec<f32> = (0..6).map(|i| i as f32 * 0.25).collect();
    let many = vec![
        Tensor::f32("head.weight", &[2, 3], &w),
        Tensor::f32("head.bias", &[2], &[0.5, -0.5]),
        Tensor { name: "steps".into(), dtype: TensorDtype::I64, shape: vec![1], data: 7i64.to_le_bytes().to_vec() },
        Tensor { name: "scale".into(), dtype: TensorDtype::F64, shape: vec![], data: 2.0f64.to_le_bytes().to_vec() },
        Tensor { name: "mask".into(), dtype: TensorDtype::U8, shape: vec![4], data: vec![1, 0, 1, 1] },
        Tensor { name: "empty".into(), dtype: TensorDtype::F32, shape: vec![0, 3], data: vec![] },
    ];
    let one = vec![Tensor::f32("w", &[3], &[1.0, 2.0, 3.0])];
    let mut out = Vec::new();
    for (role, position, tensors) in [(Learner::Fast, 0u16, &many), (Learner::Meta, 1, &one)] {
        let c = store.save(&card(role.as_str(), position), tensors).unwrap();
        assert_eq!(c.load().unwrap().len(), tensors.len());
        out.push(CheckpointSeed { role, position, card: fs::read(c.dir.join(CARD)).unwrap(), weights: fs::read(c.weights_path()).unwrap() });
    }
    out
}

#[derive(Clone, Debug)]
enum WeightsEdit {
    None,
    Bytes(Vec<Mutation>),
    /// The 8-byte header length set (the rest unchanged).
    HeaderLen(u64),
    /// The JSON header mutated; `fix_len`: the length prefix rewritten to match, `pad`: spaces appended to
    /// the header.
    Header { ops: Vec<JsonOp>, fix_len: bool, pad: u8 },
    /// The header's text mutated bytewise (length fixed).
    HeaderBytes(Vec<Mutation>),
    /// The data after the header cut to this share of its length or extended.
    Data { keep: Index, extra: u8 },
    Random(Vec<u8>),
    Missing,
}

#[derive(Clone, Debug)]
enum CardEdit {
    None,
    Bytes(Vec<Mutation>),
    Json(Vec<JsonOp>),
    Missing,
}

#[derive(Clone, Debug)]
struct CheckpointInput {
    seed: Index,
    card: CardEdit,
    weights: WeightsEdit,
}

fn checkpoint_input() -> impl Strategy<Value = CheckpointInput> {
    let weights = prop_oneof![
        1 => Just(WeightsEdit::None),
        4 => mutations(4).prop_map(WeightsEdit::Bytes),
        3 => fuzz_support::interesting_u64().prop_map(WeightsEdit::HeaderLen),
        6 => (proptest::collection::vec(json::op(), 1..4), any::<bool>(), prop_oneof![Just(0u8), any::<u8>()])
            .prop_map(|(ops, fix_len, pad)| WeightsEdit::Header { ops, fix_len: fix_len || pad > 0, pad }),
        2 => mutations(3).prop_map(WeightsEdit::HeaderBytes),
        1 => (any::<Index>(), prop_oneof![Just(0u8), any::<u8>()]).prop_map(|(keep, extra)| WeightsEdit::Data { keep, extra }),
        1 => proptest::collection::vec(any::<u8>(), 0..200).prop_map(WeightsEdit::Random),
        1 => Just(WeightsEdit::Missing),
    ];
    let card = prop_oneof![
        6 => Just(CardEdit::None),
        2 => mutations(3).prop_map(CardEdit::Bytes),
        2 => proptest::collection::vec(json::op(), 1..3).prop_map(CardEdit::Json),
        1 => Just(CardEdit::Missing),
    ];
    (any::<Index>(), card, weights).prop_map(|(seed, card, weights)| CheckpointInput { seed, card, weights })
}

/// The header length, the header text and the data of a safetensors file.
fn split_safetensors(bytes: &[u8]) -> (u64, &[u8], &[u8]) {
    let n = u64::from_le_bytes(bytes[..8].try_into().unwrap());
    (n, &bytes[8..8 + n as usize], &bytes[8 + n as usize..])
}

fn join_safetensors(header: &[u8], pad: u8, data: &[u8]) -> Vec<u8> {
    let mut out = ((header.len() + pad as usize) as u64).to_le_bytes().to_vec();
    out.extend_from_slice(header);
    out.extend(std::iter::repeat_n(b' ', pad as usize));
    out.extend_from_slice(data);
    out
}

fn checkpoint_files(seed: &CheckpointSeed, input: &CheckpointInput) -> (Option<Vec<u8>>, Option<Vec<u8>>) {
    let card = match &input.card {
        CardEdit::None => Some(seed.card.clone()),
        CardEdit::Bytes(ms) => Some(mutated(&seed.card, ms)),
        CardEdit::Json(ops) => Some(json::apply_ops(&serde_json::from_slice(&seed.card).unwrap(), ops, true).into_bytes()),
        CardEdit::Missing => None,
    };
    let (_, header, data) = split_safetensors(&seed.weights);
    let weights = match &input.weights {
        WeightsEdit::None => Some(seed.weights.clone()),
        WeightsEdit::Bytes(ms) => Some(mutated(&seed.weights, ms)),
        WeightsEdit::HeaderLen(n) => {
            let mut b = seed.weights.clone();
            b[..8].copy_from_slice(&n.to_le_bytes());
            Some(b)
        }
        WeightsEdit::Header { ops, fix_len, pad } => {
            let text = json::apply_ops(&serde_json::from_slice(header).unwrap(), ops, false);
            if *fix_len {
                Some(join_safetensors(text.as_bytes(), *pad, data))
            } else {
                let mut b = seed.weights[..8].to_vec();
                b.extend_from_slice(text.as_bytes());
                b.extend_from_slice(data);
                Some(b)
            }
        }
        WeightsEdit::HeaderBytes(ms) => Some(join_safetensors(&mutated(header, ms), 0, data)),
        WeightsEdit::Data { keep, extra } => {
            let mut b = seed.weights[..8 + header.len()].to_vec();
            b.extend_from_slice(&data[..keep.index(data.len() + 1)]);
            b.extend(std::iter::repeat_n(0xAB, *extra as usize));
            Some(b)
        }
        WeightsEdit::Random(r) => Some(r.clone()),
        WeightsEdit::Missing => None,
    };
    (card, weights)
}

#[test]
fn checkpoint() {
    let seeds = checkpoint_seeds();
    let dir = tempfile::tempdir().unwrap();
    let run = RunDir::new(dir.path().join("run"));
    let store = Checkpoints::new(&run);
    fuzz_support::run(
        "checkpoint",
        2000,
        checkpoint_input(),
        |input| {
            let seed = &seeds[input.seed.index(seeds.len())];
            let _ = fs::remove_dir_all(run.checkpoints_dir());
            let ckpt_dir = store.dir(seed.role, seed.position);
            fs::create_dir_all(&ckpt_dir).unwrap();
            let (card, weights) = checkpoint_files(seed, input);
            if let Some(c) = &card {
                fs::write(ckpt_dir.join(CARD), c).unwrap();
            }
            if let Some(w) = &weights {
                fs::write(ckpt_dir.join(WEIGHTS), w).unwrap();
            }
            let load = |c: &Checkpoint| match c.load() {
                Ok(tensors) => {
                    for t in &tensors {
                        std::hint::black_box(t.to_f32());
                    }
                    true
                }
                Err(_) => false,
            };
            let mut outcome = "list: error";
            if let Ok(list) = store.list() {
                outcome = "listed";
                for c in &list {
                    outcome = if load(c) { "loaded" } else { "load: error" };
                }
            }
            for role in Learner::ALL {
                for position in [0, 1, 2] {
                    if let Ok(Some(c)) = store.get(*role, position) {
                        load(&c);
                    }
                }
            }
            // The weights alone, as a loader that already has a card would read them.
            let bare = Checkpoint {
                dir: ckpt_dir.clone(),
                card: serde_json::from_slice(&seed.card).unwrap(),
            };
            let weights_ok = load(&bare);
            Ok(match (outcome, weights_ok) {
                ("loaded", _) => "card and weights loaded",
                (_, true) => "weights loaded",
                (o, false) => o,
            })
        },
        |input| {
            let seed = &seeds[input.seed.index(seeds.len())];
            let (card, weights) = checkpoint_files(seed, input);
            let head = |b: &Option<Vec<u8>>| match b {
                Some(b) => format!("{:?}", String::from_utf8_lossy(&b[..b.len().min(600)])),
                None => "<missing>".into(),
            };
            let detail = match &input.weights {
                WeightsEdit::Bytes(ms) => format!(" [{}]", describe_mutations(&seed.weights, ms)),
                _ => String::new(),
            };
            format!("{input:?}{detail}\n    card.json: {}\n    model.safetensors (first 600 bytes): {}", head(&card), head(&weights))
        },
    );
}
