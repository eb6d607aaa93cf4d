//! `fame dataset import minari`: a Minari dataset (one fame exported, or anyone's) as a run directory of
//! steps and episodes, so `fame curate` and `fame integrate` distil a meta learner from data fame did not
//! collect. Minari itself reads the dataset (`minari_import.py`, through the project's Python) into plain
//! Parquet chunks; this side writes them as the run's tables, one chunk at a time (bounded memory).
//!
//! The run: the config given (`--config`: the learner, meta and evaluation settings and the seed) with the
//! dataset's tasks as its sequence; every task complete with the steps the dataset holds; no checkpoints
//! (`fame integrate` then builds the meta learner from the configured learner's network, and takes its
//! teacher from the stored actions: the `behaviour` KL integration). A task is the episodes'
//! `options.task_position` and `task_name` (fame's exports carry them), else the one task `gym/<env id>` of
//! the dataset's environment. Episodes without a phase or learner in their options are `train` and `fast`.

use std::path::{Path, PathBuf};
use std::time::Instant;

use arrow_array::cast::AsArray;
use arrow_array::types::{Float32Type, Int64Type, UInt16Type, UInt64Type};
use arrow_array::{Array, RecordBatch};
use fame_storage::guard::OutputDir;
use fame_storage::{Action, EpisodeRow, Learner, Manifest, Phase, RunDir, Spaces, Status, StepRow, Table, TableWriter, Value, WriterOptions};
use serde::Deserialize;

use crate::config::{RunConfig, SequenceSpec};
use crate::{PipelineError, Result};

/// What an import wrote.
#[derive(Clone, Debug, serde::Serialize)]
pub struct ImportSummary {
    pub out: PathBuf,
    pub tasks: Vec<String>,
    pub episodes: u64,
    pub steps: u64,
    pub seconds: f64,
}

/// `info.json` of the interchange files.
#[derive(Deserialize)]
struct Info {
    spaces: Spaces,
    tasks: Vec<InfoTask>,
}

#[derive(Deserialize)]
struct InfoTask {
    name: String,
    task_index: u16,
}

/// The script that reads a Minari dataset (run with the project's Python).
const MINARI_IMPORT: &str = include_str!("minari_import.py");

/// Imports the Minari dataset `dataset_id` (under `datasets_path`, the `MINARI_DATASETS_PATH` root; Minari's
/// default when None) as a run at `out` (new or empty), configured by `config`.
pub fn import_minari(dataset_id: &str, datasets_path: Option<&Path>, out: &Path, config: &Path) -> Result<ImportSummary> {
    let timer = Instant::now();
    let cfg = RunConfig::load(config)?;
    let output = OutputDir::claim(out, "dataset import", &[], true)?;
    // Absolute: Minari resolves a relative MINARI_DATASETS_PATH against its own paths, not the working directory.
    let staged = std::path::absolute(output.staged()).map_err(|source| PipelineError::Io { path: output.staged().to_path_buf(), source })?;
    let chunks = staged.join(".minari-import");
    std::fs::create_dir_all(&chunks).map_err(|source| PipelineError::Io { path: chunks.clone(), source })?;
    let python = fame_envs::gym::python::python_path();
    let root = match datasets_path {
        Some(p) => std::path::absolute(p).map_err(|source| PipelineError::Io { path: p.to_path_buf(), source })?.to_string_lossy().into_owned(),
        None => "-".to_string(),
    };
    let result = fame_envs::child_command(&python)
        .args(["-c", MINARI_IMPORT, dataset_id, &root, &chunks.to_string_lossy()])
        .output()
        .map_err(|source| PipelineError::Io { path: python.clone(), source })?;
    if !result.status.success() {
        let stderr = String::from_utf8_lossy(&result.stderr);
        let last = stderr.lines().rev().find(|l| !l.trim().is_empty()).unwrap_or("").trim();
        return Err(PipelineError::Invalid(format!("reading the Minari dataset `{dataset_id}` ({}) failed: {last}", python.display())));
    }
    let (tasks, episodes, steps) = write_run(&RunDir::new(&staged), out, &chunks, cfg, config, dataset_id)?;
    std::fs::remove_dir_all(&chunks).map_err(|source| PipelineError::Io { path: chunks.clone(), source })?;
    let dir = output.commit()?;
    Ok(ImportSummary { out: dir, tasks, episodes, steps, seconds: timer.elapsed().as_secs_f64() })
}

/// The import's second half alone: a run at `out` (new or empty) from interchange chunks already written
/// into `chunks` (`minari_import.py`'s `info.json`, `steps-NNNNN.parquet` and `episodes-NNNNN.parquet`,
/// read and left as they are), `dataset_id` recorded as their source. Every value is checked as
/// [`import_minari`] checks it: what the import fuzz target drives.
pub fn import_chunks(chunks: &Path, out: &Path, config: &Path, dataset_id: &str) -> Result<ImportSummary> {
    let timer = Instant::now();
    let cfg = RunConfig::load(config)?;
    let output = OutputDir::claim(out, "dataset import", &[], true)?;
    let (tasks, episodes, steps) = write_run(&RunDir::new(output.staged()), out, chunks, cfg, config, dataset_id)?;
    let dir = output.commit()?;
    Ok(ImportSummary { out: dir, tasks, episodes, steps, seconds: timer.elapsed().as_secs_f64() })
}

/// Writes the run of the chunks in `chunks` into `run` (the staged `out`, whose name it takes): its tables
/// and its manifest, the config `cfg` (loaded from `config`) with the dataset's tasks as its sequence.
/// Returns the tasks, episodes and steps.
fn write_run(run: &RunDir, out: &Path, chunks: &Path, mut cfg: RunConfig, config: &Path, dataset_id: &str) -> Result<(Vec<String>, u64, u64)> {
    let info_path = chunks.join("info.json");
    let text = std::fs::read_to_string(&info_path).map_err(|source| PipelineError::Io { path: info_path.clone(), source })?;
    let info: Info = serde_json::from_str(&text).map_err(|e| PipelineError::Invalid(format!("{}: {e}", info_path.display())))?;
    info.spaces.check().map_err(|e| PipelineError::Invalid(format!("{}: the dataset's {e}", info_path.display())))?;

    // The config with the dataset's tasks as its sequence; each task id as the config resolves it.
    let names: Vec<String> = info.tasks.iter().map(|t| t.name.clone()).collect();
    cfg.sequence = SequenceSpec::Ids(names.clone());
    cfg.tasks = None;
    let ids = cfg.task_ids().map_err(|e| PipelineError::Config(format!("{}: the dataset's tasks: {e}", config.display())))?;
    if ids != names {
        return Err(PipelineError::Config(format!("the dataset's tasks {names:?} resolve to {ids:?} under {}: name them as fame does", config.display())));
    }

    let (steps_per_task, episodes) = write_tables(run, chunks, &info, cfg.seed)?;
    let steps: u64 = steps_per_task.iter().sum();
    if steps == 0 {
        return Err(PipelineError::Invalid(format!("the Minari dataset `{dataset_id}` holds no steps")));
    }
    // Each task's own count is in the manifest; the config records the largest, rounded up to a whole number
    // of the learner's vector steps so that it validates as a run's config.
    let n_envs = cfg.learner.kind()?.n_envs() as u64;
    cfg.steps_per_task = steps_per_task.iter().max().expect("a task").div_ceil(n_envs) * n_envs;
    let resolved = cfg.resolved()?;
    resolved.validate().map_err(|e| PipelineError::Config(format!("{}: {e}", config.display())))?;
    let tasks = info.tasks.iter().zip(&steps_per_task).map(|(t, &s)| (t.task_index, t.name.clone(), s)).collect();
    let name = out.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_else(|| "imported".into());
    let mut manifest = Manifest::new(&name, cfg.method.as_str(), cfg.seed, info.spaces.clone(), tasks);
    manifest.config = serde_json::to_value(&resolved).expect("a config serialises");
    manifest.versions.insert("minari-dataset".into(), dataset_id.into());
    for t in manifest.sequence.iter_mut() {
        t.status = Status::Complete;
        t.steps_done = t.steps;
    }
    manifest.status = Status::Complete;
    manifest.save(run)?;
    Ok((names, episodes, steps))
}

/// Writes the steps and episodes of every chunk into `run`'s tables (a part per task and chunk); returns
/// the steps of each task and the episodes written.
fn write_tables(run: &RunDir, chunks: &Path, info: &Info, seed: u64) -> Result<(Vec<u64>, u64)> {
    let spaces = &info.spaces;
    // The spaces' bounds, parsed once for every value of the import.
    let (observation_check, action_check) = (spaces.observation.value_check(), spaces.action.value_check());
    let mut steps_per_task = vec![0u64; info.tasks.len()];
    let (mut index, mut episode_index) = (0u64, 0u64);
    for c in 0.. {
        let steps_path = chunks.join(format!("steps-{c:05}.parquet"));
        if !steps_path.exists() {
            break;
        }
        let episodes_path = chunks.join(format!("episodes-{c:05}.parquet"));
        let (steps, episodes) = (read(&steps_path)?, read(&episodes_path)?);
        let bad = |what: &str| PipelineError::Invalid(format!("{}: {what}", steps_path.display()));
        // A column's faults name its own file. A null is no value (arrow reads a slot's stale bytes through
        // it): refused in every column but the optional `reset_seed`.
        let col = |batch: &RecordBatch, path: &Path, name: &str| {
            let c = batch.column_by_name(name).cloned().ok_or_else(|| PipelineError::Invalid(format!("{}: no `{name}` column", path.display())))?;
            let nulls = c.logical_null_count() + c.as_fixed_size_list_opt().map_or(0, |l| l.values().logical_null_count());
            if nulls > 0 && name != "reset_seed" {
                return Err(PipelineError::Invalid(format!("{}: the `{name}` column has {nulls} nulls, where every row needs a value", path.display())));
            }
            Ok(c)
        };
        let typed = |path: &Path, name: &str, what: &str| PipelineError::Invalid(format!("{}: the `{name}` column is not {what}", path.display()));
        let (step_episode, rewards) = (col(&steps, &steps_path, "episode")?, col(&steps, &steps_path, "reward")?);
        let step_episode = step_episode.as_primitive_opt::<UInt64Type>().ok_or_else(|| typed(&steps_path, "episode", "uint64"))?;
        let rewards = rewards.as_primitive_opt::<Float32Type>().ok_or_else(|| typed(&steps_path, "reward", "float32"))?;
        let (terminated, truncated) = (col(&steps, &steps_path, "terminated")?, col(&steps, &steps_path, "truncated")?);
        let terminated = terminated.as_boolean_opt().ok_or_else(|| typed(&steps_path, "terminated", "bool"))?;
        let truncated = truncated.as_boolean_opt().ok_or_else(|| typed(&steps_path, "truncated", "bool"))?;
        let obs = col(&steps, &steps_path, "observation")?;
        let act = col(&steps, &steps_path, "action")?;
        let (ep_id, position) = (col(&episodes, &episodes_path, "episode")?, col(&episodes, &episodes_path, "task_position")?);
        let ep_id = ep_id.as_primitive_opt::<UInt64Type>().ok_or_else(|| typed(&episodes_path, "episode", "uint64"))?;
        let position = position.as_primitive_opt::<UInt16Type>().ok_or_else(|| typed(&episodes_path, "task_position", "uint16"))?;
        let (phase, learner) = (col(&episodes, &episodes_path, "phase")?, col(&episodes, &episodes_path, "learner")?);
        let phase = phase.as_string_opt::<i32>().ok_or_else(|| typed(&episodes_path, "phase", "a string"))?;
        let learner = learner.as_string_opt::<i32>().ok_or_else(|| typed(&episodes_path, "learner", "a string"))?;
        let reset_seed = col(&episodes, &episodes_path, "reset_seed")?;
        let reset_seed = reset_seed.as_primitive_opt::<UInt64Type>().ok_or_else(|| typed(&episodes_path, "reset_seed", "uint64"))?;
        let finals = col(&episodes, &episodes_path, "final_observation")?;
        // One writer per task met in this chunk, each a part of its partition.
        let mut writers: Vec<Option<(TableWriter, TableWriter)>> = (0..info.tasks.len()).map(|_| None).collect();
        let mut row = 0usize;
        for e in 0..episodes.num_rows() {
            let k = position.value(e) as usize;
            let task = info.tasks.get(k).ok_or_else(|| bad("an episode of a task position the dataset does not list"))?;
            let phase_e = Phase::parse(phase.value(e)).ok_or_else(|| bad(&format!("phase `{}`", phase.value(e))))?;
            let learner_e = Learner::parse(learner.value(e)).ok_or_else(|| bad(&format!("learner `{}`", learner.value(e))))?;
            if writers[k].is_none() {
                let options = WriterOptions::default();
                let s = TableWriter::create(run.partition_dir(Table::Steps, k as u16), Table::Steps, spaces, options.clone())?;
                let ep = TableWriter::create(run.partition_dir(Table::Episodes, k as u16), Table::Episodes, spaces, options)?;
                writers[k] = Some((s, ep));
            }
            let (step_writer, episode_writer) = writers[k].as_mut().expect("made above");
            let start = row;
            let mut ret = 0.0f64;
            // Every value is held to the dataset's spaces and every episode to its structure, and a bad one
            // is refused naming its episode, step and field: the damage would otherwise show only at
            // `fame integrate`.
            let at = |step: Option<usize>, field: &str, why: String| {
                let step = step.map_or(String::new(), |s| format!(", step {s}"));
                bad(&format!("episode {} (task position {k}){step}, {field}: {why}", ep_id.value(e)))
            };
            while row < steps.num_rows() && step_episode.value(row) == ep_id.value(e) {
                let i = row - start;
                // Frame indices and episode lengths are stored in 32 bits.
                let Some(frame_index) = u32::try_from(i).ok().filter(|&f| f < u32::MAX) else {
                    return Err(at(Some(i), "steps", format!("more than {} steps in one episode: fame stores an episode's frames in 32 bits", u32::MAX)));
                };
                let (observation, action_i) = (value(obs.as_ref(), row).map_err(|d| bad(&d))?, action(act.as_ref(), row).map_err(|d| bad(&d))?);
                observation_check.check(observation).map_err(|w| at(Some(i), "observation", w))?;
                spaces.action.check_action_with(&action_check, action_i).map_err(|w| at(Some(i), "action", w))?;
                if !rewards.value(row).is_finite() {
                    return Err(at(Some(i), "reward", format!("{} is not a finite number", rewards.value(row))));
                }
                let last = row + 1 == steps.num_rows() || step_episode.value(row + 1) != ep_id.value(e);
                if !last && (terminated.value(row) || truncated.value(row)) {
                    return Err(at(Some(i), "terminated/truncated", "the episode ends here but has more steps".into()));
                }
                if last && !(terminated.value(row) || truncated.value(row)) {
                    return Err(at(Some(i), "terminated/truncated", "the episode's last step is neither terminated nor truncated".into()));
                }
                ret += rewards.value(row) as f64;
                step_writer.push(&StepRow {
                    index,
                    episode_index,
                    frame_index,
                    task_index: task.task_index,
                    task_position: k as u16,
                    task_name: &task.name,
                    task_step: steps_per_task[k],
                    phase: phase_e,
                    learner: learner_e,
                    seed,
                    observation,
                    action: action_i,
                    reward: rewards.value(row),
                    terminated: terminated.value(row),
                    truncated: truncated.value(row),
                })?;
                index += 1;
                steps_per_task[k] += 1;
                row += 1;
            }
            let length = u32::try_from(row - start).expect("each frame index was checked to be below 2^32 - 1");
            if length == 0 {
                return Err(at(None, "steps", "no steps".into()));
            }
            let final_observation = value(finals.as_ref(), e).map_err(|d| bad(&d))?;
            observation_check.check(final_observation).map_err(|w| at(None, "final observation", w))?;
            episode_writer.push(&EpisodeRow {
                episode_index,
                task_index: task.task_index,
                task_position: k as u16,
                task_name: &task.name,
                phase: phase_e,
                learner: learner_e,
                seed,
                reset_seed: reset_seed.is_valid(e).then(|| reset_seed.value(e)),
                start_index: index - length as u64,
                length,
                episode_return: ret,
                success: None,
                terminated: terminated.value(row - 1),
                truncated: truncated.value(row - 1),
                final_observation,
            })?;
            episode_index += 1;
        }
        if row != steps.num_rows() {
            return Err(bad("steps of an episode the chunk's episodes do not list"));
        }
        for (s, e) in writers.into_iter().flatten() {
            s.finish()?;
            e.finish()?;
        }
    }
    Ok((steps_per_task, episode_index))
}

fn read(path: &Path) -> Result<RecordBatch> {
    let file = std::fs::File::open(path).map_err(|source| PipelineError::Io { path: path.to_path_buf(), source })?;
    let bad = |e: String| PipelineError::Invalid(format!("{}: {e}", path.display()));
    let reader = parquet::arrow::arrow_reader::ParquetRecordBatchReaderBuilder::try_new(file).map_err(|e| bad(e.to_string()))?.build().map_err(|e| bad(e.to_string()))?;
    let batches: Vec<RecordBatch> = reader.collect::<std::result::Result<_, _>>().map_err(|e| bad(e.to_string()))?;
    let schema = batches.first().map(|b| b.schema()).ok_or_else(|| bad("no rows".into()))?;
    arrow_select::concat::concat_batches(&schema, &batches).map_err(|e| bad(e.to_string()))
}

/// Row `i` of an observation column: fixed-size bytes or a fixed-size list of float32.
fn value(a: &dyn Array, i: usize) -> std::result::Result<Value<'_>, String> {
    if let Some(b) = a.as_fixed_size_binary_opt() {
        return Ok(Value::Bytes(b.value(i)));
    }
    floats(a, i).map(Value::Floats)
}

/// Row `i` of an action column: int64 (discrete) or a fixed-size list of float32.
fn action(a: &dyn Array, i: usize) -> std::result::Result<Action<'_>, String> {
    if let Some(d) = a.as_primitive_opt::<Int64Type>() {
        return Ok(Action::Discrete(d.value(i)));
    }
    floats(a, i).map(Action::Continuous)
}

fn floats(a: &dyn Array, i: usize) -> std::result::Result<&[f32], String> {
    let list = a.as_fixed_size_list_opt().ok_or_else(|| format!("a column of {}, not bytes, int64 or float32 lists", a.data_type()))?;
    let width = list.value_length() as usize;
    let values = list.values().as_primitive_opt::<Float32Type>().ok_or("a list column of another type than float32")?.values();
    let start = list.value_offset_at(i);
    Ok(&values[start..start + width])
}
