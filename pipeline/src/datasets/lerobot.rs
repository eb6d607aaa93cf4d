//! `fame dataset export --format lerobot`: a run as a LeRobot v3 dataset, which
//! `LeRobotDataset(repo_id, root=DIR)` opens with no code of fame's (LeRobot's format, codebase v3.0).
//!
//! - `data/chunk-CCC/file-FFF.parquet`: one row per stored step (a frame), an episode's frames together and
//!   in order, a new file when the current one passes `data_files_size_in_mb`, a new chunk every
//!   `chunks_size` files, as LeRobot rolls its own. Columns: `observation.state` (the observation in its
//!   space's shape and dtype), `action`, `next.reward`, `next.done` (terminated or truncated),
//!   `next.terminated`, `next.truncated`, the run's own `fame.index` and `fame.task_position`, and LeRobot's
//!   `timestamp` (frame_index / fps), `frame_index`, `episode_index`, `index` and `task_index`.
//! - `meta/info.json` (features with dtype, shape and names, fps, totals, paths), `meta/tasks.parquet` (the
//!   run's distinct tasks, their environment ids as LeRobot's task strings, indexed as in the run),
//!   `meta/episodes/chunk-000/file-000.parquet` (per episode: where its frames lie, its task, and the run's
//!   episode facts as `fame/...` columns), `meta/stats.json` (min, max, mean, std and count of every feature
//!   over the exported frames), and a `README.md` card whose YAML lets `datasets.load_dataset(DIR)` read the
//!   frames too.
//!
//! LeRobot numbers episodes and frames from 0 in the dataset; the run's own numbers travel beside them. A
//! LeRobot frame has no next observation: an episode's final observation is left out (Minari keeps it).
//! Steps are read a batch at a time and an episode is written when its last step has been read, so memory
//! holds the episodes in progress (one per environment of a vectorised learner), whatever the run's size.

use std::collections::{BTreeMap, HashMap};
use std::fs::File;
use std::io::BufWriter;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::Instant;

use arrow_array::builder::{BooleanBuilder, Float64Builder, ListBuilder, StringBuilder, UInt64Builder};
use arrow_array::{ArrayRef, BooleanArray, FixedSizeListArray, Float32Array, Int64Array, ListArray, RecordBatch, UInt8Array};
use arrow_buffer::OffsetBuffer;
use arrow_schema::{DataType, Field, Schema, SchemaRef};
use fame_storage::guard::OutputDir;
use fame_storage::spaces::{Dtype, Space};
use fame_storage::{Action, BatchRows, EpisodeRow, Manifest, RunDir, StepRow, Table, Value};
use parquet::arrow::ArrowWriter;
use parquet::basic::{Compression, ZstdLevel};
use parquet::file::properties::WriterProperties;
use serde_json::json;

use crate::datasets::hf::{DatasetSummary, ExportOptions};
use crate::io::write_json;
use crate::progress::Progress;
use crate::{PipelineError, Result};

/// LeRobot's codebase version of the layout written here.
pub const CODEBASE_VERSION: &str = "v3.0";
const DATA_PATH: &str = "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet";
const EPISODES_FILE: &str = "meta/episodes/chunk-000/file-000.parquet";

/// LeRobot's own settings of a dataset.
#[derive(Clone, Debug)]
pub struct LeRobotSettings {
    /// Frames per second: `timestamp` is `frame_index / fps` (1, the default, makes it the step number;
    /// an environment without a clock, as MinAtar, has no truer value).
    pub fps: u32,
    /// A data file is closed at the first episode boundary past this size (LeRobot's default 100).
    pub data_files_size_in_mb: f64,
    /// Files per chunk directory (LeRobot's default 1000).
    pub chunks_size: u32,
}

impl Default for LeRobotSettings {
    fn default() -> Self {
        LeRobotSettings { fps: 1, data_files_size_in_mb: 100.0, chunks_size: 1000 }
    }
}

/// How a space's values become a LeRobot feature: its dtype and shape, and the Arrow type `datasets`
/// stores it as (a scalar `Value`, a fixed-length `Sequence` for one axis, nested lists for `Array2D`..).
#[derive(Clone, Debug)]
struct Feature {
    dtype: &'static str,
    shape: Vec<usize>,
}

impl Feature {
    fn of(space: &Space) -> Feature {
        match space {
            Space::Discrete { .. } => Feature { dtype: "int64", shape: vec![1] },
            Space::Box { shape, dtype, .. } => Feature {
                dtype: match dtype {
                    Dtype::Bool => "bool",
                    Dtype::U8 => "uint8",
                    Dtype::F32 => "float32",
                },
                shape: if shape.is_empty() { vec![1] } else { shape.clone() },
            },
        }
    }

    fn scalar(dtype: &'static str) -> Feature {
        Feature { dtype, shape: vec![1] }
    }

    fn len(&self) -> usize {
        self.shape.iter().product()
    }

    fn leaf(&self) -> DataType {
        match self.dtype {
            "bool" => DataType::Boolean,
            "uint8" => DataType::UInt8,
            "float32" => DataType::Float32,
            _ => DataType::Int64,
        }
    }

    fn data_type(&self) -> DataType {
        let item = |t: DataType| Arc::new(Field::new("item", t, true));
        match self.shape.as_slice() {
            [1] => self.leaf(),
            [n] => DataType::FixedSizeList(item(self.leaf()), *n as i32),
            dims => dims.iter().rev().fold(self.leaf(), |t, _| DataType::List(item(t))),
        }
    }

    /// `rows` values given flat (C order) as the column of this feature.
    fn column(&self, flat: ArrayRef, rows: usize) -> ArrayRef {
        let item = |t: &DataType| Arc::new(Field::new("item", t.clone(), true));
        match self.shape.as_slice() {
            [1] => flat,
            [n] => Arc::new(FixedSizeListArray::new(item(flat.data_type()), *n as i32, flat, None)),
            dims => {
                let mut array = flat;
                let mut lists = rows * self.len();
                for &d in dims.iter().rev() {
                    lists /= d;
                    let offsets = OffsetBuffer::from_lengths(std::iter::repeat_n(d, lists));
                    array = Arc::new(ListArray::new(item(array.data_type()), offsets, array, None));
                }
                array
            }
        }
    }

    fn json(&self, names: Option<serde_json::Value>) -> serde_json::Value {
        json!({"dtype": self.dtype, "shape": self.shape, "names": names})
    }
}

/// The frames of one episode, gathered as its steps are read.
#[derive(Default)]
struct Frames {
    bytes: Vec<u8>,
    floats: Vec<f32>,
    discrete: Vec<i64>,
    actions: Vec<f32>,
    rewards: Vec<f32>,
    terminated: Vec<bool>,
    truncated: Vec<bool>,
    frame_index: Vec<i64>,
    fame_index: Vec<i64>,
}

impl Frames {
    fn push(&mut self, step: &StepRow) {
        match step.observation {
            Value::Bytes(b) => self.bytes.extend_from_slice(b),
            Value::Floats(f) => self.floats.extend_from_slice(f),
        }
        match step.action {
            Action::Discrete(a) => self.discrete.push(a),
            Action::Continuous(a) => self.actions.extend_from_slice(a),
        }
        self.rewards.push(step.reward);
        self.terminated.push(step.terminated);
        self.truncated.push(step.truncated);
        self.frame_index.push(step.frame_index as i64);
        self.fame_index.push(step.index as i64);
    }

    fn len(&self) -> usize {
        self.rewards.len()
    }
}

/// What the run's `episodes` table says of an episode kept for the export.
struct EpisodeFacts {
    length: usize,
    task_index: u16,
    task_position: u16,
    phase: &'static str,
    learner: &'static str,
    reset_seed: Option<u64>,
    episode_return: f64,
    success: Option<bool>,
    terminated: bool,
    truncated: bool,
}

/// An episode as written: its facts and where its frames lie.
struct Written {
    fame_episode: u64,
    facts: EpisodeFacts,
    chunk: u32,
    file: u32,
    from: u64,
}

/// Elementwise running sums of a feature for `meta/stats.json`.
struct Moments {
    min: Vec<f64>,
    max: Vec<f64>,
    sum: Vec<f64>,
    sum_sq: Vec<f64>,
    count: u64,
}

impl Moments {
    fn new(n: usize) -> Self {
        Moments { min: vec![f64::INFINITY; n], max: vec![f64::NEG_INFINITY; n], sum: vec![0.0; n], sum_sq: vec![0.0; n], count: 0 }
    }

    /// Adds a column's values, rows after rows (C order within a row).
    fn add_column(&mut self, column: &ArrayRef) {
        use arrow_array::cast::AsArray;
        use arrow_array::types::{Float32Type, Int64Type, UInt8Type};
        let mut leaf: &dyn arrow_array::Array = column.as_ref();
        loop {
            match leaf.data_type() {
                DataType::List(_) => leaf = leaf.as_list::<i32>().values().as_ref(),
                DataType::FixedSizeList(..) => leaf = leaf.as_fixed_size_list().values().as_ref(),
                _ => break,
            }
        }
        match leaf.data_type() {
            DataType::Boolean => self.add(leaf.as_boolean().iter().map(|v| f64::from(u8::from(v == Some(true))))),
            DataType::UInt8 => self.add(leaf.as_primitive::<UInt8Type>().values().iter().map(|&v| f64::from(v))),
            DataType::Float32 => self.add(leaf.as_primitive::<Float32Type>().values().iter().map(|&v| f64::from(v))),
            _ => self.add(leaf.as_primitive::<Int64Type>().values().iter().map(|&v| v as f64)),
        }
    }

    fn add(&mut self, values: impl Iterator<Item = f64>) {
        let n = self.sum.len();
        let (mut j, mut seen) = (0, 0u64);
        for v in values {
            self.min[j] = self.min[j].min(v);
            self.max[j] = self.max[j].max(v);
            self.sum[j] += v;
            self.sum_sq[j] += v * v;
            j += 1;
            if j == n {
                (j, seen) = (0, seen + 1);
            }
        }
        self.count += seen;
    }

    fn json(&self, feature: &Feature) -> serde_json::Value {
        let n = self.count.max(1) as f64;
        let mean: Vec<f64> = self.sum.iter().map(|s| s / n).collect();
        let std: Vec<f64> = self.sum_sq.iter().zip(&mean).map(|(q, m)| (q / n - m * m).max(0.0).sqrt()).collect();
        let shaped = |v: &[f64]| shaped(v, &feature.shape);
        json!({"min": shaped(&self.min), "max": shaped(&self.max), "mean": shaped(&mean), "std": shaped(&std), "count": [self.count]})
    }
}

/// A flat C-order vector as nested JSON lists of `shape`.
fn shaped(v: &[f64], shape: &[usize]) -> serde_json::Value {
    match shape {
        [] | [_] => json!(v),
        [d, rest @ ..] => {
            let step = v.len() / d;
            serde_json::Value::Array(v.chunks(step).map(|c| shaped(c, rest)).collect())
        }
    }
}

/// The data files, rolled as LeRobot rolls them, and the statistics of what went into them.
struct DataFiles {
    root: PathBuf,
    schema: SchemaRef,
    props: WriterProperties,
    settings: LeRobotSettings,
    observation: Feature,
    action: Feature,
    writer: Option<ArrowWriter<BufWriter<File>>>,
    chunk: u32,
    file: u32,
    frames: u64,
    episodes: Vec<Written>,
    stats: BTreeMap<&'static str, Moments>,
}

impl DataFiles {
    fn path(&self) -> PathBuf {
        self.root.join(format!("data/chunk-{:03}/file-{:03}.parquet", self.chunk, self.file))
    }

    fn parquet(&self) -> impl Fn(parquet::errors::ParquetError) -> PipelineError + '_ {
        let path = self.path();
        move |source| fame_storage::error::parquet_write(&path)(source).into()
    }

    /// Writes one whole episode's frames as episode `episodes.len()` of the dataset.
    fn write(&mut self, fame_episode: u64, facts: EpisodeFacts, f: Frames) -> Result<()> {
        let limit = (self.settings.data_files_size_in_mb * 1024.0 * 1024.0) as usize;
        if let Some(w) = &self.writer {
            if w.bytes_written() + w.in_progress_size() >= limit {
                self.writer.take().expect("open").close().map_err(self.parquet())?;
                if self.file + 1 == self.settings.chunks_size {
                    (self.chunk, self.file) = (self.chunk + 1, 0);
                } else {
                    self.file += 1;
                }
            }
        }
        if self.writer.is_none() {
            let path = self.path();
            let dir = path.parent().expect("a data file has a directory");
            std::fs::create_dir_all(dir).map_err(|source| PipelineError::Io { path: dir.to_path_buf(), source })?;
            let file = File::create(&path).map_err(|source| PipelineError::Io { path: path.clone(), source })?;
            self.writer = Some(ArrowWriter::try_new(BufWriter::new(file), self.schema.clone(), Some(self.props.clone())).map_err(self.parquet())?);
        }
        let n = f.len();
        let episode = self.episodes.len() as i64;
        let observation: ArrayRef = match self.observation.dtype {
            "bool" => Arc::new(BooleanArray::from_iter(f.bytes.iter().map(|&b| Some(b != 0)))),
            "uint8" => Arc::new(UInt8Array::from(f.bytes)),
            _ => Arc::new(Float32Array::from(f.floats)),
        };
        let action: ArrayRef = match self.action.dtype {
            "int64" => Arc::new(Int64Array::from(f.discrete)),
            _ => Arc::new(Float32Array::from(f.actions)),
        };
        let done: Vec<bool> = f.terminated.iter().zip(&f.truncated).map(|(a, b)| *a || *b).collect();
        let fps = f64::from(self.settings.fps);
        let timestamp: Vec<f32> = f.frame_index.iter().map(|&i| (i as f64 / fps) as f32).collect();
        let index: Vec<i64> = (0..n as i64).map(|i| self.frames as i64 + i).collect();
        let columns: Vec<(&'static str, ArrayRef)> = vec![
            ("observation.state", self.observation.column(observation, n)),
            ("action", self.action.column(action, n)),
            ("next.reward", Arc::new(Float32Array::from(f.rewards))),
            ("next.done", Arc::new(BooleanArray::from(done))),
            ("next.terminated", Arc::new(BooleanArray::from(f.terminated))),
            ("next.truncated", Arc::new(BooleanArray::from(f.truncated))),
            ("fame.index", Arc::new(Int64Array::from(f.fame_index))),
            ("fame.task_position", Arc::new(Int64Array::from(vec![i64::from(facts.task_position); n]))),
            ("timestamp", Arc::new(Float32Array::from(timestamp))),
            ("frame_index", Arc::new(Int64Array::from(f.frame_index))),
            ("episode_index", Arc::new(Int64Array::from(vec![episode; n]))),
            ("index", Arc::new(Int64Array::from(index))),
            ("task_index", Arc::new(Int64Array::from(vec![i64::from(facts.task_index); n]))),
        ];
        assert!(columns.iter().map(|(name, _)| *name).eq(self.schema.fields().iter().map(|f| f.name().as_str())), "the frame columns in the features' order");
        for (name, column) in &columns {
            self.stats.get_mut(name).expect("a moment per feature").add_column(column);
        }
        let batch = RecordBatch::try_new(self.schema.clone(), columns.into_iter().map(|(_, c)| c).collect())
            .map_err(|e| PipelineError::Invalid(format!("the LeRobot frames of episode {fame_episode}: {e}")))?;
        // A row group's rows at a time: the writer computes the levels of a whole batch at once.
        let group = self.props.max_row_group_row_count().unwrap_or(n).max(1);
        let path = self.path();
        let writer = self.writer.as_mut().expect("opened above");
        for start in (0..n).step_by(group) {
            writer.write(&batch.slice(start, group.min(n - start))).map_err(fame_storage::error::parquet_write(&path))?;
        }
        self.episodes.push(Written { fame_episode, facts, chunk: self.chunk, file: self.file, from: self.frames });
        self.frames += n as u64;
        Ok(())
    }

    fn finish(mut self) -> Result<Self> {
        if let Some(w) = self.writer.take() {
            w.close().map_err(self.parquet())?;
        }
        Ok(self)
    }
}

/// The features in column order: the RL features, the run's own numbers, then LeRobot's five.
fn features(observation: &Feature, action: &Feature) -> Vec<(&'static str, Feature)> {
    vec![
        ("observation.state", observation.clone()),
        ("action", action.clone()),
        ("next.reward", Feature::scalar("float32")),
        ("next.done", Feature::scalar("bool")),
        ("next.terminated", Feature::scalar("bool")),
        ("next.truncated", Feature::scalar("bool")),
        ("fame.index", Feature::scalar("int64")),
        ("fame.task_position", Feature::scalar("int64")),
        ("timestamp", Feature::scalar("float32")),
        ("frame_index", Feature::scalar("int64")),
        ("episode_index", Feature::scalar("int64")),
        ("index", Feature::scalar("int64")),
        ("task_index", Feature::scalar("int64")),
    ]
}

/// The names LeRobot shows for a feature's axes: the observation's by their layout where it has one.
fn axis_names(name: &str, feature: &Feature) -> Option<serde_json::Value> {
    match (name, feature.shape.len()) {
        ("observation.state", 3) => Some(json!(["height", "width", "channels"])),
        _ => None,
    }
}

/// Exports `run` as a LeRobot v3 dataset directory at `out`.
pub fn export_lerobot(run: &RunDir, out: &Path, opts: &ExportOptions, settings: &LeRobotSettings) -> Result<DatasetSummary> {
    let timer = Instant::now();
    let manifest = Manifest::load(run)?;
    crate::datasets::hf::check_target(run, out, &manifest, opts)?;
    let size = settings.data_files_size_in_mb;
    if settings.fps == 0 || settings.chunks_size == 0 || !size.is_finite() || size <= 0.0 {
        return Err(PipelineError::Config(format!("LeRobot settings {settings:?}: fps, chunks_size and data_files_size_in_mb must be positive")));
    }
    if matches!(manifest.spaces.observation, Space::Discrete { .. }) {
        return Err(PipelineError::Invalid("a discrete observation space: fame stores none".into()));
    }
    let observation = Feature::of(&manifest.spaces.observation);
    let action = Feature::of(&manifest.spaces.action);
    if observation.shape.len() > 5 {
        return Err(PipelineError::Invalid(format!("observations of shape {:?}: LeRobot's features have at most 5 axes", observation.shape)));
    }
    let all = features(&observation, &action);
    let schema = Arc::new(Schema::new(all.iter().map(|(name, f)| Field::new(*name, f.data_type(), false)).collect::<Vec<_>>()));
    let output = OutputDir::claim(out, "dataset export", &[], true)?;
    let staged = output.staged().to_path_buf();
    // Row groups of about 8 MiB of values, whatever an observation's size: the writer holds a group with
    // its nested lists' levels (two per value) until it is flushed.
    let width = Table::Steps.row_width(&manifest.spaces).max(1);
    let props = WriterProperties::builder()
        .set_compression(Compression::ZSTD(ZstdLevel::default()))
        .set_max_row_group_row_count(Some(((8 << 20) / width).max(1)))
        .set_created_by(format!("fame {}", env!("CARGO_PKG_VERSION")))
        .build();
    let stats = all.iter().map(|(name, f)| (*name, Moments::new(f.len()))).collect();
    let mut data = DataFiles {
        root: staged.clone(),
        schema,
        props,
        settings: settings.clone(),
        observation: observation.clone(),
        action: action.clone(),
        writer: None,
        chunk: 0,
        file: 0,
        frames: 0,
        episodes: Vec::new(),
        stats,
    };
    let total = fame_storage::reader::stats(run, Table::Steps)?.rows;
    let mut progress = Progress::new(true);
    progress.begin_run(0);
    let (mut read, mut unfinished) = (0u64, 0u64);
    let wanted = |k: u16| opts.tasks.as_ref().is_none_or(|t| t.contains(&k));
    let steps = fame_storage::parts(run, Table::Steps)?;
    for task in manifest.sequence.iter().filter(|t| wanted(t.position)) {
        let mut facts = episode_facts(run, task.position, opts)?;
        let mut in_progress: HashMap<u64, Frames> = HashMap::new();
        for part in steps.iter().filter(|p| p.partition == Some(task.position)) {
            let open = fame_storage::reader::open_part(&part.path, Table::Steps, None)?;
            for batch in open.reader {
                let bad = |detail: String| PipelineError::Invalid(format!("{}: {detail}", part.path.display()));
                let batch = batch.and_then(|b| b.with_schema(open.schema.clone())).map_err(|e| bad(e.to_string()))?;
                let rows = BatchRows::new(Table::Steps, &batch).map_err(bad)?;
                for step in rows.iter::<StepRow>() {
                    let step = step.map_err(bad)?;
                    read += 1;
                    if opts.phase.is_some_and(|p| p != step.phase) {
                        continue;
                    }
                    let Some(f) = facts.get(&step.episode_index) else {
                        unfinished += 1;
                        continue;
                    };
                    let frames = in_progress.entry(step.episode_index).or_default();
                    frames.push(&step);
                    if frames.len() == f.length {
                        let frames = in_progress.remove(&step.episode_index).expect("just pushed");
                        let f = facts.remove(&step.episode_index).expect("looked up above");
                        data.write(step.episode_index, f, frames)?;
                    }
                }
                progress.update(read, total, |_| format!("LeRobot export: {} episodes, {} frames", data.episodes.len(), data.frames));
            }
        }
        unfinished += in_progress.values().map(|f| f.len() as u64).sum::<u64>();
    }
    progress.finish(&format!("LeRobot export: {} episodes, {} frames of {read} steps read", data.episodes.len(), data.frames));
    let data = data.finish()?;
    if data.episodes.is_empty() {
        return Err(PipelineError::Invalid(format!("{}: no whole episodes to export with these --tasks and --phase", run.root().display())));
    }
    write_tasks(&staged, &manifest)?;
    write_episodes(&staged, &data, &manifest)?;
    let stats: serde_json::Map<String, serde_json::Value> =
        all.iter().map(|(name, f)| (name.to_string(), data.stats[name].json(f))).collect();
    write_json(&staged.join("meta/stats.json"), &serde_json::Value::Object(stats))?;
    let info = json!({
        "codebase_version": CODEBASE_VERSION,
        "robot_type": manifest.sequence.first().and_then(|t| t.name.split('/').next()),
        "total_episodes": data.episodes.len(),
        "total_frames": data.frames,
        "total_tasks": distinct_tasks(&manifest).len(),
        "chunks_size": settings.chunks_size,
        "data_files_size_in_mb": settings.data_files_size_in_mb,
        "video_files_size_in_mb": 200,
        "fps": settings.fps,
        "splits": {"train": format!("0:{}", data.episodes.len())},
        "data_path": DATA_PATH,
        "video_path": null,
        "features": all.iter().map(|(name, f)| (name.to_string(), f.json(axis_names(name, f)))).collect::<serde_json::Map<_, _>>(),
    });
    write_json(&staged.join("meta/info.json"), &info)?;
    let card = card(&manifest, &info, &all, opts, unfinished);
    fame_storage::atomic::write_file(&staged.join("README.md"), card.as_bytes())?;
    let (files, bytes) = crate::datasets::hf::files_and_bytes(&staged)?;
    let dir = output.commit()?;
    let counts = BTreeMap::from([("episodes".to_string(), data.episodes.len() as u64), ("frames".to_string(), data.frames)]);
    Ok(DatasetSummary { out: dir, rows: BTreeMap::from([("lerobot".to_string(), counts)]), files, bytes, seconds: timer.elapsed().as_secs_f64() })
}

/// The facts of task position `k`'s episodes of the kept phase, by the run's episode index.
fn episode_facts(run: &RunDir, k: u16, opts: &ExportOptions) -> Result<HashMap<u64, EpisodeFacts>> {
    let mut facts = HashMap::new();
    crate::io::for_each_batch(run, Table::Episodes, Some(k), |rows| {
        for e in rows.iter::<EpisodeRow>() {
            let e = e?;
            if opts.phase.is_some_and(|p| p != e.phase) {
                continue;
            }
            facts.insert(
                e.episode_index,
                EpisodeFacts {
                    length: e.length as usize,
                    task_index: e.task_index,
                    task_position: e.task_position,
                    phase: e.phase.as_str(),
                    learner: e.learner.as_str(),
                    reset_seed: e.reset_seed,
                    episode_return: e.episode_return,
                    success: e.success,
                    terminated: e.terminated,
                    truncated: e.truncated,
                },
            );
        }
        Ok(())
    })?;
    Ok(facts)
}

/// The run's distinct tasks, by task index: their environment ids.
fn distinct_tasks(manifest: &Manifest) -> BTreeMap<u16, &str> {
    manifest.sequence.iter().map(|t| (t.task_index, t.name.as_str())).collect()
}

/// Writes `batch` as the single row group file `path`.
fn write_parquet(path: &Path, batch: &RecordBatch) -> Result<()> {
    let dir = path.parent().expect("a meta file has a directory");
    std::fs::create_dir_all(dir).map_err(|source| PipelineError::Io { path: dir.to_path_buf(), source })?;
    let parquet = |source| PipelineError::from(fame_storage::error::parquet_write(path)(source));
    let file = File::create(path).map_err(|source| PipelineError::Io { path: path.to_path_buf(), source })?;
    let mut w = ArrowWriter::try_new(BufWriter::new(file), batch.schema(), None).map_err(parquet)?;
    w.write(batch).map_err(parquet)?;
    w.close().map_err(parquet)?;
    Ok(())
}

/// `meta/tasks.parquet`: LeRobot reads it with pandas, the task string as the index (named `task`) and a
/// `task_index` column, so the file carries pandas' own schema metadata saying so.
fn write_tasks(root: &Path, manifest: &Manifest) -> Result<()> {
    let tasks = distinct_tasks(manifest);
    let pandas = json!({
        "index_columns": ["task"],
        "column_indexes": [{"name": null, "field_name": null, "pandas_type": "unicode", "numpy_type": "object", "metadata": {"encoding": "UTF-8"}}],
        "columns": [
            {"name": "task_index", "field_name": "task_index", "pandas_type": "int64", "numpy_type": "int64", "metadata": null},
            {"name": "task", "field_name": "task", "pandas_type": "unicode", "numpy_type": "object", "metadata": null},
        ],
        "creator": {"library": "fame", "version": env!("CARGO_PKG_VERSION")},
        "pandas_version": "2.2.3",
    });
    let schema = Schema::new(vec![Field::new("task_index", DataType::Int64, true), Field::new("task", DataType::Utf8, true)])
        .with_metadata(HashMap::from([("pandas".to_string(), pandas.to_string())]));
    let batch = RecordBatch::try_new(
        Arc::new(schema),
        vec![
            Arc::new(Int64Array::from_iter_values(tasks.keys().map(|&k| i64::from(k)))),
            Arc::new(arrow_array::StringArray::from_iter_values(tasks.values())),
        ],
    )
    .expect("two columns of the same length");
    write_parquet(&root.join("meta/tasks.parquet"), &batch)
}

/// `meta/episodes/chunk-000/file-000.parquet`: one row per episode, where its frames lie and its task (as
/// LeRobot's writer records them), then the run's own facts of it.
fn write_episodes(root: &Path, data: &DataFiles, manifest: &Manifest) -> Result<()> {
    let tasks = distinct_tasks(manifest);
    let n = data.episodes.len();
    let int = |f: &dyn Fn(usize, &Written) -> i64| -> ArrayRef { Arc::new(Int64Array::from_iter_values(data.episodes.iter().enumerate().map(|(i, w)| f(i, w)))) };
    let mut task_lists = ListBuilder::new(StringBuilder::new());
    let (mut reset_seed, mut episode_return, mut success) = (UInt64Builder::new(), Float64Builder::new(), BooleanBuilder::new());
    let (mut phase, mut learner) = (StringBuilder::new(), StringBuilder::new());
    for w in &data.episodes {
        task_lists.values().append_value(tasks[&w.facts.task_index]);
        task_lists.append(true);
        reset_seed.append_option(w.facts.reset_seed);
        episode_return.append_value(w.facts.episode_return);
        success.append_option(w.facts.success);
        phase.append_value(w.facts.phase);
        learner.append_value(w.facts.learner);
    }
    let bools = |f: &dyn Fn(&Written) -> bool| -> ArrayRef { Arc::new(BooleanArray::from_iter(data.episodes.iter().map(|w| Some(f(w))))) };
    let columns: Vec<(&str, ArrayRef)> = vec![
        ("episode_index", int(&|i, _| i as i64)),
        ("tasks", Arc::new(task_lists.finish())),
        ("length", int(&|_, w| w.facts.length as i64)),
        ("data/chunk_index", int(&|_, w| i64::from(w.chunk))),
        ("data/file_index", int(&|_, w| i64::from(w.file))),
        ("dataset_from_index", int(&|_, w| w.from as i64)),
        ("dataset_to_index", int(&|_, w| (w.from + w.facts.length as u64) as i64)),
        ("meta/episodes/chunk_index", int(&|_, _| 0)),
        ("meta/episodes/file_index", int(&|_, _| 0)),
        ("fame/episode_index", int(&|_, w| w.fame_episode as i64)),
        ("fame/task_position", int(&|_, w| i64::from(w.facts.task_position))),
        ("fame/phase", Arc::new(phase.finish())),
        ("fame/learner", Arc::new(learner.finish())),
        ("fame/reset_seed", Arc::new(reset_seed.finish())),
        ("fame/return", Arc::new(episode_return.finish())),
        ("fame/success", Arc::new(success.finish())),
        ("fame/terminated", bools(&|w| w.facts.terminated)),
        ("fame/truncated", bools(&|w| w.facts.truncated)),
    ];
    debug_assert!(columns.iter().all(|(_, c)| c.len() == n));
    let batch = RecordBatch::try_from_iter(columns).expect("columns of one length");
    write_parquet(&root.join(EPISODES_FILE), &batch)
}

/// The dataset card: LeRobot's YAML (so `datasets.load_dataset(DIR)` reads the frames), then what it holds.
fn card(manifest: &Manifest, info: &serde_json::Value, features: &[(&str, Feature)], opts: &ExportOptions, unfinished: u64) -> String {
    let mut s = String::from("---\nlicense: other\ntask_categories:\n- robotics\n- reinforcement-learning\ntags:\n- LeRobot\n- fame\n- continual-learning\n");
    s += "configs:\n- config_name: default\n  data_files: data/*/*.parquet\n---\n\n";
    let name = manifest.config.get("name").and_then(|v| v.as_str()).unwrap_or(&manifest.run_id);
    s += &format!("# {name}: a fame continual-RL run as a LeRobot dataset\n\n");
    let phase = opts.phase.map_or("every phase (warm-up and training)".to_string(), |p| format!("the `{}` phase only", p.as_str()));
    s += &format!(
        "The `{}` method on a sequence of {} tasks, seed {}: {} episodes ({} frames) of {phase}, from the run `{}`, \
         exported by `fame dataset export --format lerobot` (fame {}). LeRobot dataset format {CODEBASE_VERSION}: \
         `LeRobotDataset(\"fame/{}\", root=\"path/to/this/directory\")` opens it.\n\n",
        manifest.method,
        manifest.sequence.len(),
        manifest.seed,
        info["total_episodes"],
        info["total_frames"],
        manifest.run_id,
        manifest.versions.get("fame").map_or("?", |v| v.as_str()),
        manifest.run_id,
    );
    s += "Tasks (`meta/tasks.parquet`, LeRobot's task strings are the environment ids):\n\n| task_index | environment | positions in the sequence |\n| ---: | --- | --- |\n";
    for (k, env) in distinct_tasks(manifest) {
        let positions: Vec<String> = manifest.sequence.iter().filter(|t| t.task_index == k).map(|t| t.position.to_string()).collect();
        s += &format!("| {k} | `{env}` | {} |\n", positions.join(", "));
    }
    s += "\n## Features\n\n| feature | dtype | shape | meaning |\n| --- | --- | --- | --- |\n";
    for (name, f) in features {
        let meaning = match *name {
            "observation.state" => "the observation the action was chosen from, in its space's shape (C order)",
            "action" => "the action taken",
            "next.reward" => "the reward of the step",
            "next.done" => "the episode ended with this step (terminated or truncated)",
            "next.terminated" => "it ended in a terminal state of the MDP",
            "next.truncated" => "it was cut by a time limit or the task's budget",
            "fame.index" => "the step's `index` in the run's `steps` table",
            "fame.task_position" => "the task's position in the sequence",
            "timestamp" => "frame_index / fps",
            "frame_index" => "the step within its episode, from 0",
            "episode_index" => "the episode in this dataset, from 0",
            "index" => "the frame in this dataset, from 0",
            _ => "the task (`meta/tasks.parquet`)",
        };
        s += &format!("| `{name}` | {} | {:?} | {meaning} |\n", f.dtype, f.shape);
    }
    s += &format!(
        "\nSpaces: observation `{}`, action `{}`. An episode's final observation (after its last step) is not a \
         LeRobot frame and is not here; the run's Minari export keeps it. `meta/episodes` holds per episode the \
         run's `fame/episode_index`, `fame/task_position`, `fame/phase`, `fame/learner`, `fame/reset_seed`, \
         `fame/return`, `fame/success`, `fame/terminated` and `fame/truncated`. `meta/stats.json` holds min, max, \
         mean, std and count of every feature over these frames (no quantiles, no per-episode stats).\n",
        serde_json::to_string(&manifest.spaces.observation).unwrap_or_default(),
        serde_json::to_string(&manifest.spaces.action).unwrap_or_default(),
    );
    if unfinished > 0 {
        s += &format!("\n{unfinished} steps of episodes the run has not finished (no row in its `episodes`) are left out.\n");
    }
    s += &format!("\n## How it was produced\n\n- method `{}`, seed {}, run id `{}`\n- config: `{}`\n- versions:", manifest.method, manifest.seed, manifest.run_id, manifest.config);
    for (k, v) in &manifest.versions {
        s += &format!(" {k} {v};");
    }
    s += "\n";
    s
}
