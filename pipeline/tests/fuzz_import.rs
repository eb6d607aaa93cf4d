//! Bounded fuzzing of `fame dataset import` (issue 29: the harness extended to imported datasets). The
//! import's input is the interchange chunks its Python half writes from a Minari dataset (`info.json`,
//! `steps-00000.parquet`, `episodes-00000.parquet`); `import_chunks` is the Rust half over them. Valid chunks
//! of two spaces (float observations with discrete actions; byte observations with continuous actions) are
//! mutated by value (out of bounds, NaN, nulls, episode ids, end flags, task positions, phases, learners),
//! by row (steps and episodes dropped or repeated), by column (dropped, of another type), bytewise in the
//! Parquet files, and structurally in `info.json`.
//!
//! The property: the import answers every input with `Ok` or an error naming the file (never a panic), and
//! it accepts exactly the inputs an independent statement of the rules accepts: every value in its space,
//! no nulls, an episode's steps together and in the episodes' order, ended on its last step and only there,
//! a task position the dataset lists, a phase and learner fame knows. The chunks as the oracle sees them are
//! decoded back from the mutated files, so a byte mutation that still decodes is judged on what it decodes to.
//! `storage/tests/fuzz_support` documents the knobs (`FAME_FUZZ_CASES`, `FAME_FUZZ_SEED`, ...).

#[path = "../../storage/tests/fuzz_support/mod.rs"]
mod fuzz_support;

use std::path::Path;
use std::sync::Arc;

use arrow_array::cast::AsArray;
use arrow_array::types::{Float32Type, Int64Type, UInt16Type, UInt64Type};
use arrow_array::{Array, ArrayRef, BooleanArray, FixedSizeBinaryArray, FixedSizeListArray, Float32Array, Int32Array, Int64Array, RecordBatch, StringArray, UInt16Array, UInt64Array};
use arrow_schema::{DataType, Field};
use proptest::prelude::*;
use proptest::sample::Index;

use fuzz_support::json::{self, JsonOp};
use fuzz_support::{mutated, mutations, Mutation};

const TARGET: &str = "dataset import";
/// Observation values per step, continuous action values, discrete actions.
const OBS: usize = 3;
const ACT: usize = 2;
const ACTIONS: i64 = 3;
const TASKS: [&str; 2] = ["minatar/breakout", "minatar/freeway"];

/// The two spaces of the seeds.
#[derive(Clone, Copy, Debug, PartialEq)]
enum Kind {
    /// Observations f32 in [-1, 1], actions `0..3`.
    FloatsDiscrete,
    /// Observations u8 in [0, 200], actions f32 in [-1, 1]^2.
    BytesContinuous,
}

impl Kind {
    fn info(self) -> serde_json::Value {
        let spaces = match self {
            Kind::FloatsDiscrete => serde_json::json!({
                "observation": {"kind": "box", "shape": [OBS], "dtype": "f32", "low": -1, "high": 1},
                "action": {"kind": "discrete", "n": ACTIONS},
            }),
            Kind::BytesContinuous => serde_json::json!({
                "observation": {"kind": "box", "shape": [OBS], "dtype": "u8", "low": 0, "high": 200},
                "action": {"kind": "box", "shape": [ACT], "dtype": "f32", "low": -1, "high": 1},
            }),
        };
        let tasks: Vec<_> = TASKS.iter().enumerate().map(|(i, t)| serde_json::json!({"name": t, "task_index": i})).collect();
        serde_json::json!({"spaces": spaces, "tasks": tasks, "dataset_id": "fuzz/import-v0", "env_id": "none"})
    }

    fn action_width(self) -> usize {
        match self {
            Kind::FloatsDiscrete => 1,
            Kind::BytesContinuous => ACT,
        }
    }

    fn observation_ok(self, x: f64) -> bool {
        match self {
            Kind::FloatsDiscrete => (-1.0..=1.0).contains(&x),
            Kind::BytesContinuous => (0.0..=200.0).contains(&x),
        }
    }

    fn action_ok(self, x: f64) -> bool {
        match self {
            Kind::FloatsDiscrete => x >= 0.0 && x < ACTIONS as f64,
            Kind::BytesContinuous => (-1.0..=1.0).contains(&x),
        }
    }
}

/// A chunk's columns as plain values (None: a null), observations and actions flattened by row.
#[derive(Clone, Debug, PartialEq)]
struct Chunk {
    episode: Vec<Option<u64>>,
    observation: Vec<Option<f64>>,
    action: Vec<Option<f64>>,
    reward: Vec<Option<f32>>,
    terminated: Vec<Option<bool>>,
    truncated: Vec<Option<bool>>,
    ep_id: Vec<Option<u64>>,
    position: Vec<Option<u16>>,
    phase: Vec<Option<String>>,
    learner: Vec<Option<String>>,
    reset_seed: Vec<Option<u64>>,
    final_observation: Vec<Option<f64>>,
}

impl Chunk {
    /// Four episodes of 3, 1, 4 and 2 steps over both tasks, every value valid.
    fn seed(kind: Kind) -> Chunk {
        let lengths = [3usize, 1, 4, 2];
        let mut c = Chunk {
            episode: vec![],
            observation: vec![],
            action: vec![],
            reward: vec![],
            terminated: vec![],
            truncated: vec![],
            ep_id: vec![],
            position: vec![],
            phase: vec![],
            learner: vec![],
            reset_seed: vec![],
            final_observation: vec![],
        };
        let mut t = 0usize;
        for (e, &len) in lengths.iter().enumerate() {
            for i in 0..len {
                c.episode.push(Some(10 + e as u64));
                let obs = |j: usize| match kind {
                    Kind::FloatsDiscrete => ((t * 7 + j * 3) % 9) as f64 / 4.0 - 1.0,
                    Kind::BytesContinuous => ((t * 37 + j * 11) % 201) as f64,
                };
                c.observation.extend((0..OBS).map(|j| Some(obs(j))));
                match kind {
                    Kind::FloatsDiscrete => c.action.push(Some((t % 3) as f64)),
                    Kind::BytesContinuous => c.action.extend((0..ACT).map(|j| Some(((t + j) % 5) as f64 / 2.0 - 1.0))),
                }
                c.reward.push(Some(t as f32 * 0.5 - 1.0));
                let last = i + 1 == len;
                c.terminated.push(Some(last && e % 2 == 0));
                c.truncated.push(Some(last && e % 2 == 1));
                t += 1;
            }
            c.ep_id.push(Some(10 + e as u64));
            c.position.push(Some((e % 2) as u16));
            c.phase.push(Some(if e == 1 { "warmup" } else { "train" }.into()));
            c.learner.push(Some(["fast", "meta", "fresh", "random"][e].into()));
            c.reset_seed.push(if e == 3 { None } else { Some(e as u64 * 1000) });
            c.final_observation.extend((0..OBS).map(|j| Some(if kind == Kind::FloatsDiscrete { 0.25 * j as f64 } else { 3.0 * j as f64 })));
        }
        c
    }

    fn steps(&self) -> usize {
        self.episode.len()
    }

    /// Whether fame's import rules accept this chunk of `kind`: the oracle, stated apart from the import.
    fn valid(&self, kind: Kind) -> bool {
        let (n, episodes) = (self.steps(), self.ep_id.len());
        let lengths_agree = self.observation.len() == n * OBS
            && self.action.len() == n * kind.action_width()
            && [self.reward.len(), self.terminated.len(), self.truncated.len()].iter().all(|&l| l == n)
            && [self.position.len(), self.phase.len(), self.learner.len(), self.reset_seed.len()].iter().all(|&l| l == episodes)
            && self.final_observation.len() == episodes * OBS;
        if !lengths_agree || n == 0 {
            return false;
        }
        let values = self.observation.iter().chain(&self.final_observation).all(|x| x.is_some_and(|x| kind.observation_ok(x)))
            && self.action.iter().all(|x| x.is_some_and(|x| kind.action_ok(x)))
            && self.reward.iter().all(|r| r.is_some_and(f32::is_finite))
            && self.episode.iter().chain(&self.ep_id).all(Option::is_some)
            && self.terminated.iter().chain(&self.truncated).all(Option::is_some)
            && self.position.iter().all(|p| p.is_some_and(|p| (p as usize) < TASKS.len()))
            && self.phase.iter().all(|p| p.as_deref().is_some_and(|p| ["warmup", "train"].contains(&p)))
            && self.learner.iter().all(|l| l.as_deref().is_some_and(|l| ["fast", "meta", "fresh", "random"].contains(&l)));
        if !values {
            return false;
        }
        // The steps in runs of one episode id each, one run per episode in the episodes' order.
        let mut runs: Vec<(u64, usize, usize)> = Vec::new();
        for (i, e) in self.episode.iter().enumerate() {
            match runs.last_mut() {
                Some((id, _, end)) if Some(*id) == *e => *end = i + 1,
                _ => runs.push((e.unwrap(), i, i + 1)),
            }
        }
        runs.len() == episodes
            && runs.iter().zip(&self.ep_id).all(|((id, start, end), e)| {
                let ends = |i: usize| self.terminated[i].unwrap() || self.truncated[i].unwrap();
                Some(*id) == *e && (*start..end - 1).all(|i| !ends(i)) && ends(end - 1)
            })
    }

    fn batches(&self, kind: Kind, schema: &[ColumnOp]) -> (RecordBatch, RecordBatch) {
        let floats = |v: &[Option<f64>], width: usize| -> ArrayRef {
            let values = Float32Array::from(v.iter().map(|x| x.map(|x| x as f32)).collect::<Vec<_>>());
            let rows = v.len() / width;
            Arc::new(FixedSizeListArray::new(Arc::new(Field::new("item", DataType::Float32, true)), width as i32, Arc::new(values.slice(0, rows * width)), None))
        };
        let bytes = |v: &[Option<f64>]| -> ArrayRef {
            let rows: Vec<Option<Vec<u8>>> = v.chunks_exact(OBS).map(|r| r.iter().map(|x| x.map(|x| x as u8)).collect()).collect();
            Arc::new(FixedSizeBinaryArray::try_from_sparse_iter_with_size(rows.into_iter(), OBS as i32).unwrap())
        };
        let (observation, final_observation, action): (ArrayRef, ArrayRef, ArrayRef) = match kind {
            Kind::FloatsDiscrete => (
                floats(&self.observation, OBS),
                floats(&self.final_observation, OBS),
                Arc::new(Int64Array::from(self.action.iter().map(|a| a.map(|a| a as i64)).collect::<Vec<_>>())),
            ),
            Kind::BytesContinuous => (bytes(&self.observation), bytes(&self.final_observation), floats(&self.action, ACT)),
        };
        let mut steps: Vec<(&str, ArrayRef)> = vec![
            ("episode", Arc::new(UInt64Array::from(self.episode.clone()))),
            ("observation", observation),
            ("action", action),
            ("reward", Arc::new(Float32Array::from(self.reward.clone()))),
            ("terminated", Arc::new(BooleanArray::from(self.terminated.clone()))),
            ("truncated", Arc::new(BooleanArray::from(self.truncated.clone()))),
        ];
        let mut episodes: Vec<(&str, ArrayRef)> = vec![
            ("episode", Arc::new(UInt64Array::from(self.ep_id.clone()))),
            ("task_position", Arc::new(UInt16Array::from(self.position.clone()))),
            ("phase", Arc::new(StringArray::from(self.phase.clone()))),
            ("learner", Arc::new(StringArray::from(self.learner.clone()))),
            ("reset_seed", Arc::new(UInt64Array::from(self.reset_seed.clone()))),
            ("final_observation", final_observation),
        ];
        for op in schema {
            let (table, i) = match op {
                ColumnOp::Drop(true, i) | ColumnOp::Retype(true, i) => (&mut steps, i),
                ColumnOp::Drop(false, i) | ColumnOp::Retype(false, i) => (&mut episodes, i),
            };
            if table.is_empty() {
                continue;
            }
            let at = i.index(table.len());
            match op {
                ColumnOp::Drop(..) => {
                    table.remove(at);
                }
                ColumnOp::Retype(..) => {
                    let rows = table[at].1.len();
                    table[at].1 = Arc::new(Int32Array::from((0..rows as i32).collect::<Vec<_>>()));
                }
            }
        }
        let batch = |cols: Vec<(&str, ArrayRef)>| RecordBatch::try_from_iter(cols).unwrap();
        (batch(steps), batch(episodes))
    }

    /// The chunk a pair of Parquet files holds for `kind`, decoded on its own (not by the import's code);
    /// None where a file does not decode, or lacks a column of the type `kind` stores it as.
    fn decode(steps: &Path, episodes: &Path, kind: Kind) -> Option<Chunk> {
        let read = |path: &Path| -> Option<RecordBatch> {
            let file = std::fs::File::open(path).ok()?;
            let reader = parquet::arrow::arrow_reader::ParquetRecordBatchReaderBuilder::try_new(file).ok()?.build().ok()?;
            let batches: Vec<RecordBatch> = reader.collect::<Result<_, _>>().ok()?;
            let schema = batches.first()?.schema();
            arrow_select::concat::concat_batches(&schema, &batches).ok()
        };
        let (s, e) = (read(steps)?, read(episodes)?);
        let u64s = |b: &RecordBatch, name: &str| Some(b.column_by_name(name)?.as_primitive_opt::<UInt64Type>()?.iter().collect::<Vec<_>>());
        let bools = |b: &RecordBatch, name: &str| Some(b.column_by_name(name)?.as_boolean_opt()?.iter().collect::<Vec<_>>());
        let strings = |b: &RecordBatch, name: &str| Some(b.column_by_name(name)?.as_string_opt::<i32>()?.iter().map(|s| s.map(String::from)).collect::<Vec<_>>());
        // A list's values by element, a null row as nulls.
        let list = |b: &RecordBatch, name: &str, width: usize| -> Option<Vec<Option<f64>>> {
            let l = b.column_by_name(name)?.as_fixed_size_list_opt()?;
            if l.value_length() as usize != width {
                return None;
            }
            let values = l.values().as_primitive_opt::<Float32Type>()?;
            let at = |i: usize| l.value_offset_at(i / width) + i % width;
            Some((0..l.len() * width).map(|i| (l.is_valid(i / width) && values.is_valid(at(i))).then(|| values.value(at(i)) as f64)).collect())
        };
        let binary = |b: &RecordBatch, name: &str| -> Option<Vec<Option<f64>>> {
            let a = b.column_by_name(name)?.as_fixed_size_binary_opt()?;
            if a.value_length() as usize != OBS {
                return None;
            }
            Some((0..a.len() * OBS).map(|i| a.is_valid(i / OBS).then(|| a.value(i / OBS)[i % OBS] as f64)).collect())
        };
        let (observation, final_observation, action) = match kind {
            Kind::FloatsDiscrete => (
                list(&s, "observation", OBS)?,
                list(&e, "final_observation", OBS)?,
                s.column_by_name("action")?.as_primitive_opt::<Int64Type>()?.iter().map(|a| a.map(|a| a as f64)).collect(),
            ),
            Kind::BytesContinuous => (binary(&s, "observation")?, binary(&e, "final_observation")?, list(&s, "action", ACT)?),
        };
        Some(Chunk {
            episode: u64s(&s, "episode")?,
            observation,
            action,
            reward: s.column_by_name("reward")?.as_primitive_opt::<Float32Type>()?.iter().collect(),
            terminated: bools(&s, "terminated")?,
            truncated: bools(&s, "truncated")?,
            ep_id: u64s(&e, "episode")?,
            position: e.column_by_name("task_position")?.as_primitive_opt::<UInt16Type>()?.iter().collect(),
            phase: strings(&e, "phase")?,
            learner: strings(&e, "learner")?,
            reset_seed: u64s(&e, "reset_seed")?,
            final_observation,
        })
    }
}

/// A column of the steps (`true`) or episodes table, dropped or stored as int32.
#[derive(Clone, Debug)]
enum ColumnOp {
    Drop(bool, Index),
    Retype(bool, Index),
}

#[derive(Clone, Debug)]
enum ValueOp {
    Observation(Index, Option<f64>),
    Final(Index, Option<f64>),
    Action(Index, Option<f64>),
    Reward(Index, Option<f32>),
    Terminated(Index),
    Truncated(Index),
    NullEnd(Index),
    Episode(Index, Option<u64>),
    EpisodeId(Index, Option<u64>),
    Position(Index, Option<u16>),
    Phase(Index, Option<String>),
    Learner(Index, Option<String>),
    ResetSeed(Index, Option<u64>),
    DropStep(Index),
    RepeatStep(Index),
    DropEpisode(Index),
}

fn value_op() -> impl Strategy<Value = ValueOp> {
    let x = prop_oneof![
        3 => prop::sample::select(vec![-1.0, 1.0, 0.0, 0.5, 2.0, 200.0]).prop_map(Some),
        3 => prop::sample::select(vec![-1.0001, 1.0001, -2.0, 3.0, 201.0, 255.0, f64::NAN, f64::INFINITY, f64::NEG_INFINITY, -0.5]).prop_map(Some),
        1 => Just(None),
    ];
    let reward = prop_oneof![3 => prop::sample::select(vec![0.0f32, -3.5, 1e30, f32::NAN, f32::INFINITY, f32::NEG_INFINITY]).prop_map(Some), 1 => Just(None)];
    let small = prop_oneof![4 => (8u64..16).prop_map(Some), 1 => Just(Some(u64::MAX)), 1 => Just(None)];
    let word = prop_oneof![
        4 => prop::sample::select(vec!["train", "warmup", "fast", "meta", "fresh", "random", "", "Train", "eval", "fast "]).prop_map(|s| Some(s.to_string())),
        1 => Just(None),
    ];
    prop_oneof![
        3 => (any::<Index>(), x.clone()).prop_map(|(i, v)| ValueOp::Observation(i, v)),
        1 => (any::<Index>(), x.clone()).prop_map(|(i, v)| ValueOp::Final(i, v)),
        2 => (any::<Index>(), x).prop_map(|(i, v)| ValueOp::Action(i, v)),
        2 => (any::<Index>(), reward).prop_map(|(i, v)| ValueOp::Reward(i, v)),
        2 => any::<Index>().prop_map(ValueOp::Terminated),
        2 => any::<Index>().prop_map(ValueOp::Truncated),
        1 => any::<Index>().prop_map(ValueOp::NullEnd),
        2 => (any::<Index>(), small.clone()).prop_map(|(i, v)| ValueOp::Episode(i, v)),
        2 => (any::<Index>(), small.clone()).prop_map(|(i, v)| ValueOp::EpisodeId(i, v)),
        2 => (any::<Index>(), prop_oneof![4 => (0u16..4).prop_map(Some), 1 => Just(Some(u16::MAX)), 1 => Just(None)]).prop_map(|(i, v)| ValueOp::Position(i, v)),
        1 => (any::<Index>(), word.clone()).prop_map(|(i, v)| ValueOp::Phase(i, v)),
        1 => (any::<Index>(), word).prop_map(|(i, v)| ValueOp::Learner(i, v)),
        1 => (any::<Index>(), small).prop_map(|(i, v)| ValueOp::ResetSeed(i, v)),
        1 => any::<Index>().prop_map(ValueOp::DropStep),
        1 => any::<Index>().prop_map(ValueOp::RepeatStep),
        1 => any::<Index>().prop_map(ValueOp::DropEpisode),
    ]
}

impl ValueOp {
    fn apply(&self, c: &mut Chunk, kind: Kind) {
        let (n, episodes, aw) = (c.steps(), c.ep_id.len(), kind.action_width());
        if n == 0 || episodes == 0 {
            return;
        }
        match self.clone() {
            ValueOp::Observation(i, v) => c.observation[i.index(n * OBS)] = v,
            ValueOp::Final(i, v) => c.final_observation[i.index(episodes * OBS)] = v,
            // A discrete action is an integer: its fraction is cut as the column stores it.
            ValueOp::Action(i, v) => c.action[i.index(n * aw)] = if kind == Kind::FloatsDiscrete { v.filter(|x| x.is_finite()).map(f64::trunc) } else { v },
            ValueOp::Reward(i, v) => c.reward[i.index(n)] = v,
            ValueOp::Terminated(i) => c.terminated[i.index(n)] = c.terminated[i.index(n)].map(|b| !b),
            ValueOp::Truncated(i) => c.truncated[i.index(n)] = c.truncated[i.index(n)].map(|b| !b),
            ValueOp::NullEnd(i) => c.terminated[i.index(n)] = None,
            ValueOp::Episode(i, v) => c.episode[i.index(n)] = v,
            ValueOp::EpisodeId(i, v) => c.ep_id[i.index(episodes)] = v,
            ValueOp::Position(i, v) => c.position[i.index(episodes)] = v,
            ValueOp::Phase(i, v) => c.phase[i.index(episodes)] = v,
            ValueOp::Learner(i, v) => c.learner[i.index(episodes)] = v,
            ValueOp::ResetSeed(i, v) => c.reset_seed[i.index(episodes)] = v,
            ValueOp::DropStep(i) | ValueOp::RepeatStep(i) => {
                let s = i.index(n);
                let repeat = matches!(self, ValueOp::RepeatStep(_));
                fn edit<T: Clone>(v: &mut Vec<T>, at: usize, width: usize, repeat: bool) {
                    let row: Vec<T> = v[at * width..(at + 1) * width].to_vec();
                    if repeat {
                        v.splice(at * width..at * width, row);
                    } else {
                        v.drain(at * width..(at + 1) * width);
                    }
                }
                edit(&mut c.episode, s, 1, repeat);
                edit(&mut c.observation, s, OBS, repeat);
                edit(&mut c.action, s, aw, repeat);
                edit(&mut c.reward, s, 1, repeat);
                edit(&mut c.terminated, s, 1, repeat);
                edit(&mut c.truncated, s, 1, repeat);
            }
            ValueOp::DropEpisode(i) => {
                let e = i.index(episodes);
                c.ep_id.remove(e);
                c.position.remove(e);
                c.phase.remove(e);
                c.learner.remove(e);
                c.reset_seed.remove(e);
                c.final_observation.drain(e * OBS..(e + 1) * OBS);
            }
        }
    }
}

#[derive(Clone, Debug)]
enum Input {
    Values(Vec<ValueOp>),
    Columns(Vec<ColumnOp>),
    /// Byte mutations of the steps (`true`) or episodes file.
    Bytes(bool, Vec<Mutation>),
    Info(Vec<JsonOp>),
}

fn input() -> impl Strategy<Value = (bool, Input)> {
    let column = prop_oneof![
        (any::<bool>(), any::<Index>()).prop_map(|(t, i)| ColumnOp::Drop(t, i)),
        (any::<bool>(), any::<Index>()).prop_map(|(t, i)| ColumnOp::Retype(t, i)),
    ];
    let input = prop_oneof![
        8 => proptest::collection::vec(value_op(), 0..4).prop_map(Input::Values),
        1 => proptest::collection::vec(column, 1..3).prop_map(Input::Columns),
        3 => (any::<bool>(), mutations(3)).prop_map(|(t, m)| Input::Bytes(t, m)),
        2 => proptest::collection::vec(json::op(), 1..3).prop_map(Input::Info),
    ];
    (any::<bool>(), input)
}

fn kind_of(bytes: bool) -> Kind {
    if bytes {
        Kind::BytesContinuous
    } else {
        Kind::FloatsDiscrete
    }
}

fn write_parquet(path: &Path, batch: &RecordBatch) {
    let mut buf = Vec::new();
    let mut w = parquet::arrow::ArrowWriter::try_new(&mut buf, batch.schema(), None).unwrap();
    w.write(batch).unwrap();
    w.close().unwrap();
    std::fs::write(path, buf).unwrap();
}

#[test]
fn imported_chunks_mutated_are_refused_by_the_rules_and_never_panic() {
    let dir = tempfile::tempdir().unwrap();
    let config = dir.path().join("import.toml");
    // Settings that validate for the few steps of an imported chunk.
    let settings = "method = \"finetune\"\nsequence = [\"minatar/breakout\"]\nsteps_per_task = 1000\n\n[learner]\npreset = \"minatar\"\nlearning_starts = 1\nbatch_size = 1\ntarget_update_every = 1\n";
    std::fs::write(&config, settings).unwrap();
    // Each seed's chunks import as they are.
    for kind in [Kind::FloatsDiscrete, Kind::BytesContinuous] {
        assert!(Chunk::seed(kind).valid(kind), "the oracle refuses the {kind:?} seed");
    }
    let case = std::cell::Cell::new(0u64);
    fuzz_support::run(
        TARGET,
        1200,
        input(),
        |(bytes_kind, input)| {
            let kind = kind_of(*bytes_kind);
            case.set(case.get() + 1);
            let chunks = dir.path().join(format!("chunks-{}", case.get()));
            std::fs::create_dir(&chunks).unwrap();
            let (steps_path, episodes_path, info_path) = (chunks.join("steps-00000.parquet"), chunks.join("episodes-00000.parquet"), chunks.join("info.json"));
            let mut chunk = Chunk::seed(kind);
            let info = kind.info();
            let mut info_text = serde_json::to_string(&info).unwrap();
            let mut columns: &[ColumnOp] = &[];
            match input {
                Input::Values(ops) => ops.iter().for_each(|op| op.apply(&mut chunk, kind)),
                Input::Columns(ops) => columns = ops,
                Input::Info(ops) => info_text = json::apply_ops(&info, ops, false),
                Input::Bytes(..) => {}
            }
            let (steps, episodes) = chunk.batches(kind, columns);
            write_parquet(&steps_path, &steps);
            write_parquet(&episodes_path, &episodes);
            if let Input::Bytes(in_steps, ms) = input {
                let path = if *in_steps { &steps_path } else { &episodes_path };
                let mutated_bytes = mutated(&std::fs::read(path).unwrap(), ms);
                std::fs::write(path, mutated_bytes).unwrap();
            }
            std::fs::write(&info_path, &info_text).unwrap();
            // What the oracle judges: the files as they decode, under the seed's info (an edited info.json is
            // held to no panic and a named refusal only).
            let same_info = serde_json::from_str::<serde_json::Value>(&info_text).is_ok_and(|v| v["spaces"] == info["spaces"] && v["tasks"] == info["tasks"]);
            let expected = Chunk::decode(&steps_path, &episodes_path, kind).map(|c| (c.valid(kind), c));
            let out = dir.path().join(format!("run-{}", case.get()));
            let result = fame_pipeline::datasets::minari_import::import_chunks(&chunks, &out, &config, "fuzz/import-v0");
            let outcome = match (&result, &expected) {
                (Ok(summary), Some((true, c))) => {
                    if summary.steps != c.steps() as u64 || summary.episodes != c.ep_id.len() as u64 {
                        return Err(format!("imported {} steps and {} episodes of {} and {}", summary.steps, summary.episodes, c.steps(), c.ep_id.len()));
                    }
                    Ok("imported")
                }
                (Ok(_), _) if !same_info => Ok("imported under an edited info.json"),
                (Ok(_), Some((false, c))) => Err(format!("imported chunks the rules refuse: {c:?}")),
                (Ok(_), None) => Err("imported files that do not decode".into()),
                (Err(e), _) => {
                    let e = e.to_string();
                    let named = [".parquet", "info.json", "holds no steps", "the dataset's tasks"].iter().any(|w| e.contains(w));
                    if !named {
                        Err(format!("a refusal that names no file: {e}"))
                    } else if same_info && matches!(expected, Some((true, _))) {
                        Err(format!("refused chunks the rules accept: {e}"))
                    } else {
                        Ok("refused")
                    }
                }
            };
            let _ = std::fs::remove_dir_all(&chunks);
            let _ = std::fs::remove_dir_all(&out);
            outcome
        },
        |(bytes_kind, input)| format!("{:?}: {input:?}", kind_of(*bytes_kind)),
    );
}
