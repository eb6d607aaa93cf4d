//! Valid part files of every table to start the part properties from, the inputs those properties draw
//! (mutated seeds, crossovers, random bytes), and scratch run directories to read them in. Shared by
//! `fuzz_readers.rs` and `fuzz_scan.rs`.
#![allow(dead_code)]

use std::fs;
use std::path::{Path, PathBuf};
use std::sync::{Arc, OnceLock};

use arrow_array::RecordBatch;
use arrow_schema::Schema;
use parquet::arrow::arrow_writer::ArrowWriterOptions;
use parquet::arrow::ArrowWriter;
use parquet::basic::Compression;
use parquet::file::metadata::KeyValue;
use parquet::file::properties::{EnabledStatistics, WriterProperties};
use proptest::prelude::*;
use proptest::sample::Index;

use fame_storage::schema::{META_FORMAT, META_SPACES, META_TABLE};
use fame_storage::{
    reader, Action, Dtype, EpisodeRow, EvalMode, EvalRow, Learner, MetaRow, Phase, RunDir, Space, Spaces, StepRow, Table,
    TableWriter, Value, ValueStorage, WriterOptions,
};

use crate::fuzz_support::{self, describe_mutations, mutated, mutations, Mutation};

// ---------------------------------------------------------------------------------------------------------
// Valid parts to start from.

pub fn tiny_bytes_spaces() -> Spaces {
    Spaces {
        observation: Space::Box { shape: vec![3], dtype: Dtype::U8, low: 0.into(), high: 255.into() },
        action: Space::Discrete { n: 4 },
    }
}

pub fn tiny_floats_spaces() -> Spaces {
    Spaces {
        observation: Space::Box { shape: vec![2], dtype: Dtype::F32, low: "-inf".into(), high: "inf".into() },
        action: Space::Box { shape: vec![2], dtype: Dtype::F32, low: (-1).into(), high: 1.into() },
    }
}

/// A valid file to mutate.
pub struct Seed {
    pub name: String,
    pub bytes: Vec<u8>,
}

/// Writes `n` rows of `table` into the partition directory `dir` with the crate's writer.
pub fn write_rows(dir: &Path, table: Table, spaces: &Spaces, n: usize) -> Vec<PathBuf> {
    let obs_bytes: Vec<Vec<u8>> =
        (0..n).map(|i| (0..spaces.observation.len()).map(|j| ((i * 31 + j * 7) % 256) as u8).collect()).collect();
    let obs_floats: Vec<Vec<f32>> =
        (0..n).map(|i| (0..spaces.observation.len()).map(|j| i as f32 * 0.5 - j as f32).collect()).collect();
    let act_floats: Vec<Vec<f32>> =
        (0..n).map(|i| (0..spaces.action.len()).map(|j| (i as f32 - j as f32) * 0.25).collect()).collect();
    let value = |i: usize| match spaces.observation.storage() {
        ValueStorage::Bytes(_) => Value::Bytes(&obs_bytes[i]),
        ValueStorage::Floats(_) => Value::Floats(&obs_floats[i]),
        ValueStorage::Discrete => unreachable!("seeds have box observations"),
    };
    let action = |i: usize| match spaces.action.storage() {
        ValueStorage::Discrete => Action::Discrete((i % 4) as i64),
        ValueStorage::Floats(_) => Action::Continuous(&act_floats[i]),
        ValueStorage::Bytes(_) => unreachable!("seeds have discrete or float actions"),
    };
    let mut w = TableWriter::create(dir, table, spaces, WriterOptions::default()).unwrap();
    for i in 0..n {
        let u = i as u64;
        match table {
            Table::Steps => w
                .push(&StepRow {
                    index: u,
                    episode_index: u / 4,
                    frame_index: (i % 4) as u32,
                    task_index: 0,
                    task_position: 0,
                    task_name: "minatar/breakout",
                    task_step: u,
                    phase: if i < 2 { Phase::Warmup } else { Phase::Train },
                    learner: if i < 2 { Learner::Meta } else { Learner::Fast },
                    seed: 7,
                    observation: value(i),
                    action: action(i),
                    reward: i as f32 - 1.0,
                    terminated: i % 4 == 3,
                    truncated: false,
                })
                .unwrap(),
            Table::Episodes => w
                .push(&EpisodeRow {
                    episode_index: u,
                    task_index: 0,
                    task_position: 0,
                    task_name: "minatar/breakout",
                    phase: Phase::Train,
                    learner: Learner::Fast,
                    seed: 7,
                    reset_seed: (i % 2 == 0).then_some(u * 11),
                    start_index: 4 * u,
                    length: 4,
                    episode_return: 1.5 - u as f64,
                    success: [None, Some(true), Some(false)][i % 3],
                    terminated: true,
                    truncated: false,
                    final_observation: value(i),
                })
                .unwrap(),
            Table::Evals => w
                .push(&EvalRow {
                    checkpoint_role: if i % 2 == 0 { Learner::Fast } else { Learner::Meta },
                    checkpoint_task_position: 0,
                    eval_task_position: (i % 2) as u16,
                    eval_task_index: (i % 2) as u16,
                    eval_task_name: "minatar/freeway",
                    episode: i as u32,
                    mode: if i % 3 == 0 { EvalMode::Stochastic } else { EvalMode::Greedy },
                    seed: 1000 + u,
                    episode_return: -(i as f64),
                    length: 200,
                    success: [None, Some(true)][i % 2],
                    checkpoint_step: [None, Some(7)][i % 2],
                })
                .unwrap(),
            Table::MetaBuffer => w
                .push(&MetaRow {
                    after_task: 0,
                    source_task_position: 0,
                    source_task_index: 0,
                    source_index: 10 * u,
                    observation: value(i),
                    action: action(i),
                })
                .unwrap(),
        }
    }
    w.finish().unwrap()
}

/// The batches of a valid part, with the file's schema (and so the fame metadata).
pub fn read_batches(path: &Path, table: Table) -> (Arc<Schema>, Vec<RecordBatch>) {
    let open = reader::open_part(path, table, None).unwrap();
    let schema = open.schema.clone();
    let batches = open.reader.map(|b| b.unwrap().with_schema(schema.clone()).unwrap()).collect();
    (schema, batches)
}

/// An uncompressed rewrite with tiny row groups and pages, dictionaries and page statistics: byte
/// mutations reach the page decoders directly instead of failing zstd.
pub fn rewrite_uncompressed(schema: &Arc<Schema>, batches: &[RecordBatch]) -> Vec<u8> {
    let props = WriterProperties::builder()
        .set_compression(Compression::UNCOMPRESSED)
        .set_max_row_group_row_count(Some(4))
        .set_data_page_row_count_limit(2)
        .set_write_batch_size(2)
        .set_dictionary_enabled(true)
        .set_statistics_enabled(EnabledStatistics::Page)
        .build();
    let mut out = Vec::new();
    let mut w = ArrowWriter::try_new(&mut out, schema.clone(), Some(props)).unwrap();
    for b in batches {
        w.write(b).unwrap();
    }
    w.close().unwrap();
    out
}

/// An uncompressed rewrite without the embedded Arrow schema (`ARROW:schema`), the fame keys as plain
/// key-value metadata: a small footer of Thrift structures alone, for mutations to land in. (Only for
/// byte observations and discrete actions, whose Arrow types the Parquet schema gives back by itself.)
pub fn rewrite_bare(schema: &Arc<Schema>, batches: &[RecordBatch]) -> Vec<u8> {
    let kv = [META_TABLE, META_FORMAT, META_SPACES].iter().map(|k| KeyValue::new(k.to_string(), schema.metadata()[*k].clone())).collect();
    let props = WriterProperties::builder()
        .set_compression(Compression::UNCOMPRESSED)
        .set_max_row_group_row_count(Some(3))
        .set_data_page_row_count_limit(2)
        .set_write_batch_size(2)
        .set_key_value_metadata(Some(kv))
        .build();
    let options = ArrowWriterOptions::new().with_properties(props).with_skip_arrow_metadata(true);
    let mut out = Vec::new();
    let mut w = ArrowWriter::try_new_with_options(&mut out, schema.clone(), options).unwrap();
    for b in batches {
        w.write(b).unwrap();
    }
    w.close().unwrap();
    out
}

/// The valid parts of a table the properties start from: two spaces layouts (bytes and floats), one and
/// nine rows, as the crate writes them (zstd) and rewritten uncompressed with small pages (with and without
/// the embedded Arrow schema); a MinAtar-shaped part; and parts with no rows.
pub fn part_seeds(table: Table) -> &'static [Seed] {
    static SEEDS: OnceLock<Vec<(Table, Vec<Seed>)>> = OnceLock::new();
    let all = SEEDS.get_or_init(|| {
        Table::ALL
            .iter()
            .map(|&t| {
                let dir = tempfile::tempdir().unwrap();
                let mut seeds = Vec::new();
                let variants = [
                    ("tiny-u8", tiny_bytes_spaces(), vec![1, 9]),
                    ("tiny-f32", tiny_floats_spaces(), vec![1, 9]),
                    ("minatar", crate::common::minatar_spaces(), vec![2]),
                ];
                for (k, (label, spaces, counts)) in variants.into_iter().enumerate() {
                    for n in counts {
                        let part_dir = dir.path().join(format!("{label}-{n}"));
                        let path = write_rows(&part_dir, t, &spaces, n).pop().unwrap();
                        let bytes = fs::read(&path).unwrap();
                        let (schema, batches) = read_batches(&path, t);
                        seeds.push(Seed { name: format!("{}/{label}/{n} rows/zstd", t.name()), bytes });
                        if k < 2 {
                            seeds.push(Seed {
                                name: format!("{}/{label}/{n} rows/uncompressed, 2-row pages", t.name()),
                                bytes: rewrite_uncompressed(&schema, &batches),
                            });
                        }
                        if k == 0 {
                            seeds.push(Seed {
                                name: format!("{}/{label}/{n} rows/uncompressed, no ARROW:schema", t.name()),
                                bytes: rewrite_bare(&schema, &batches),
                            });
                        }
                        if n == 1 && k < 2 {
                            seeds.push(Seed { name: format!("{}/{label}/0 rows", t.name()), bytes: rewrite_uncompressed(&schema, &[]) });
                        }
                    }
                }
                (t, seeds)
            })
            .collect()
    });
    &all.iter().find(|(t, _)| *t == table).unwrap().1
}


/// A fresh run directory for a property, and where its one part goes.
pub struct Scratch {
    _dir: tempfile::TempDir,
    pub run: RunDir,
    pub part: PathBuf,
}

pub fn scratch(table: Table) -> Scratch {
    let dir = tempfile::tempdir().unwrap();
    let run = RunDir::new(dir.path().join("run"));
    let part_dir = run.partition_dir(table, 0);
    fs::create_dir_all(&part_dir).unwrap();
    let part = part_dir.join("part-00000.parquet");
    Scratch { _dir: dir, run, part }
}

// ---------------------------------------------------------------------------------------------------------
// Property: mutated and random part files.

#[derive(Clone, Debug)]
pub enum PartInput {
    Mutated { seed: Index, batch_rows: Option<usize>, mutations: Vec<Mutation> },
    /// The start of one seed and the end of another (of the same table), then mutations.
    Crossover { a: Index, b: Index, cut: Index, mutations: Vec<Mutation> },
    /// Random bytes, bare or between Parquet's magic and a footer length that fits.
    Random { bytes: Vec<u8>, framed: bool },
}

pub fn part_input() -> impl Strategy<Value = PartInput> {
    prop_oneof![
        12 => (any::<Index>(), prop_oneof![Just(None), Just(Some(1usize)), Just(Some(3))], mutations(5))
            .prop_map(|(seed, batch_rows, mutations)| PartInput::Mutated { seed, batch_rows, mutations }),
        2 => (any::<Index>(), any::<Index>(), any::<Index>(), proptest::collection::vec(fuzz_support::mutation(), 0..3))
            .prop_map(|(a, b, cut, mutations)| PartInput::Crossover { a, b, cut, mutations }),
        1 => (proptest::collection::vec(any::<u8>(), 0..700), any::<bool>()).prop_map(|(bytes, framed)| PartInput::Random { bytes, framed }),
    ]
}

pub fn part_bytes(seeds: &[Seed], input: &PartInput) -> (Vec<u8>, Option<usize>) {
    match input {
        PartInput::Mutated { seed, batch_rows, mutations } => (mutated(&seeds[seed.index(seeds.len())].bytes, mutations), *batch_rows),
        PartInput::Crossover { a, b, cut, mutations } => {
            let (a, b) = (&seeds[a.index(seeds.len())].bytes, &seeds[b.index(seeds.len())].bytes);
            let k = cut.index(a.len().min(b.len()));
            let mut bytes = a[..k].to_vec();
            bytes.extend_from_slice(&b[k..]);
            (mutated(&bytes, mutations), None)
        }
        PartInput::Random { bytes, framed } => {
            if *framed {
                let mut out = b"PAR1".to_vec();
                out.extend_from_slice(bytes);
                out.extend_from_slice(&(bytes.len() as u32).to_le_bytes());
                out.extend_from_slice(b"PAR1");
                (out, None)
            } else {
                (bytes.clone(), None)
            }
        }
    }
}

pub fn describe_part(seeds: &[Seed], input: &PartInput) -> String {
    match input {
        PartInput::Mutated { seed, batch_rows, mutations } => {
            let s = &seeds[seed.index(seeds.len())];
            format!(
                "seed `{}` ({} bytes), batch_rows {batch_rows:?}: {}",
                s.name,
                s.bytes.len(),
                describe_mutations(&s.bytes, mutations)
            )
        }
        PartInput::Crossover { a, b, cut, mutations } => {
            let (sa, sb) = (&seeds[a.index(seeds.len())], &seeds[b.index(seeds.len())]);
            let k = cut.index(sa.bytes.len().min(sb.bytes.len()));
            let mut bytes = sa.bytes[..k].to_vec();
            bytes.extend_from_slice(&sb.bytes[k..]);
            format!("the first {k} bytes of `{}` then the rest of `{}`; {}", sa.name, sb.name, describe_mutations(&bytes, mutations))
        }
        PartInput::Random { bytes, framed } => format!("random bytes (framed by PAR1 and a footer length: {framed}): {bytes:02x?}"),
    }
}

