//! `fame dataset export`: a run as the datasets other tools load.
//!
//! `--format hf`: a run's `steps` and `episodes` as a Hugging Face dataset directory,
//! which `datasets.load_dataset(DIR, "steps", split="task_00")` opens with no code of fame's: the Parquet
//! parts under `data/<table>/task_NN/` (one split per task position; the partition values are real
//! columns of every row), and a dataset card, `README.md`, whose YAML `configs` name the files of each
//! split, with a table of the features and how the run was produced (method, sequence, seed, fame's
//! version and the crates and packages behind it).
//!
//! `--format minari`: a Minari dataset under `out` (the `MINARI_DATASETS_PATH` root), written by Minari
//! itself through the project's Python (`minari_export.py`, one task's steps in memory at a time): one
//! Minari episode per stored episode, T+1 observations with the final one, the reset seed, and the task and
//! phase in the episode's `options`; `minari.load_dataset(id)` opens it.
//!
//! The way back, a Minari dataset as a run, is `crate::datasets::minari_import`.
//!
//! The Hugging Face export streams a batch at a time (bounded memory whatever the run's size), can keep one phase
//! (`train` or `warmup`) and some tasks, and writes nothing into the run: it is built in a hidden sibling
//! of `out` and put in place whole (`fame_storage::guard::OutputDir`: `out` must be new, empty or an earlier
//! export).

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::time::Instant;

use fame_storage::guard::OutputDir;
use fame_storage::{Manifest, Phase, RunDir, Table};
use serde::Serialize;

use crate::progress::Progress;
use crate::{PipelineError, Result};

/// What `fame dataset export` keeps of a run.
#[derive(Clone, Debug, Default)]
pub struct ExportOptions {
    /// Only these task positions (all when `None`).
    pub tasks: Option<Vec<u16>>,
    /// Only the rows of this phase (all when `None`).
    pub phase: Option<Phase>,
}

/// What an export wrote.
#[derive(Clone, Debug, Serialize)]
pub struct DatasetSummary {
    pub out: PathBuf,
    /// Rows per table and split.
    pub rows: BTreeMap<String, BTreeMap<String, u64>>,
    pub files: usize,
    pub bytes: u64,
    pub seconds: f64,
}

/// The tables a dataset holds, as configs of the card.
const TABLES: [Table; 2] = [Table::Steps, Table::Episodes];

/// The split of task position k.
fn split_name(k: u16) -> String {
    format!("task_{k:02}")
}

/// Exports `run` as a Hugging Face dataset directory at `out`.
pub fn export_hf(run: &RunDir, out: &Path, opts: &ExportOptions) -> Result<DatasetSummary> {
    let timer = Instant::now();
    let manifest = Manifest::load(run)?;
    check_target(run, out, &manifest, opts)?;
    let wanted = |k: u16| opts.tasks.as_ref().is_none_or(|t| t.contains(&k));
    let output = OutputDir::claim(out, "dataset export", &[], true)?;
    let staged = output.staged().to_path_buf();
    let mut rows: BTreeMap<String, BTreeMap<String, u64>> = BTreeMap::new();
    let total = fame_storage::reader::stats(run, Table::Steps)?.rows;
    let mut progress = Progress::new(true);
    progress.begin_run(0);
    for table in TABLES {
        for part in fame_storage::parts(run, table)? {
            let k = part.partition.ok_or_else(|| PipelineError::Invalid(format!("{}: a part outside a task partition", part.path.display())))?;
            if !wanted(k) {
                continue;
            }
            let split = split_name(k);
            let dir = staged.join("data").join(table.name()).join(&split);
            std::fs::create_dir_all(&dir).map_err(|source| PipelineError::Io { path: dir.clone(), source })?;
            let dest = dir.join(part.path.file_name().expect("a part file"));
            let copy = fame_storage::writer::CopyOptions { phase: opts.phase, bytes_as_lists: true };
            let n = fame_storage::writer::copy_part(&part.path, table, &dest, copy)?;
            if table == Table::Steps {
                let done = rows.get(table.name()).map_or(0, |r| r.values().sum::<u64>()) + n;
                progress.update(done, total, |_| format!("Hugging Face export: {done} steps"));
            }
            if n > 0 {
                *rows.entry(table.name().into()).or_default().entry(split).or_default() += n;
            } else {
                // No rows of this part kept: no file, and no empty split directory (removed only if empty).
                let _ = std::fs::remove_dir(&dir);
            }
        }
    }
    progress.finish(&format!("Hugging Face export: {} steps", rows.get(Table::Steps.name()).map_or(0, |r| r.values().sum::<u64>())));
    if rows.is_empty() {
        return Err(PipelineError::Invalid(format!("{}: no rows to export with these --tasks and --phase", run.root().display())));
    }
    let card = dataset_card(&manifest, &rows, opts);
    let readme = staged.join("README.md");
    fame_storage::atomic::write_file(&readme, card.as_bytes())?;
    let (files, bytes) = files_and_bytes(&staged)?;
    let dir = output.commit()?;
    Ok(DatasetSummary { out: dir, rows, files, bytes, seconds: timer.elapsed().as_secs_f64() })
}

/// The Minari dataset id of a run: `fame/<run id>-v0`, the run id in the letters Minari's ids take.
pub fn minari_id(manifest: &Manifest) -> String {
    let name: String = manifest.run_id.chars().map(|c| if c.is_ascii_alphanumeric() || c == '_' { c } else { '_' }).collect();
    format!("fame/{name}-v0")
}

/// Exports `run` as the Minari dataset `dataset_id` (default [`minari_id`]) under `out`, in Minari's
/// `parquet` or `arrow` data format.
pub fn export_minari(run: &RunDir, out: &Path, dataset_id: Option<&str>, data_format: &str, opts: &ExportOptions) -> Result<DatasetSummary> {
    let timer = Instant::now();
    let manifest = Manifest::load(run)?;
    check_target(run, out, &manifest, opts)?;
    if !matches!(data_format, "parquet" | "arrow") {
        return Err(PipelineError::Config(format!("--data-format {data_format}: use parquet or arrow (Minari 0.5.3 and later)")));
    }
    let id = dataset_id.map_or_else(|| minari_id(&manifest), str::to_string);
    let output = OutputDir::claim(out, "dataset export", &[], true)?;
    // Absolute: Minari resolves a relative MINARI_DATASETS_PATH against its own paths, not the working directory.
    let staged = std::path::absolute(output.staged()).map_err(|source| PipelineError::Io { path: output.staged().to_path_buf(), source })?;
    std::fs::create_dir_all(&staged).map_err(|source| PipelineError::Io { path: staged.clone(), source })?;
    let tasks = opts.tasks.as_ref().map_or("all".to_string(), |t| t.iter().map(|k| k.to_string()).collect::<Vec<_>>().join(","));
    let phase = opts.phase.map_or("all", |p| p.as_str());
    let python = fame_envs::gym::python::python_path();
    let arg = |p: &Path| p.to_string_lossy().into_owned();
    let io = |source| PipelineError::Io { path: python.clone(), source };
    let mut child = fame_envs::child_command(&python)
        .args(["-c", MINARI_EXPORT, &arg(run.root()), &arg(&staged), &id, data_format, &tasks, phase])
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .map_err(io)?;
    // Stderr read beside stdout, so that neither pipe fills while the other is read.
    let mut err_pipe = child.stderr.take().expect("piped");
    let err_reader = std::thread::spawn(move || {
        let mut text = String::new();
        let _ = std::io::Read::read_to_string(&mut err_pipe, &mut text);
        text
    });
    #[derive(serde::Deserialize)]
    struct Handed {
        progress: Written,
    }
    let total = fame_storage::reader::stats(run, Table::Steps)?.rows;
    let mut progress = Progress::new(true);
    progress.begin_run(0);
    let mut stdout = String::new();
    for line in std::io::BufRead::lines(std::io::BufReader::new(child.stdout.take().expect("piped"))) {
        let line = line.map_err(io)?;
        match serde_json::from_str::<Handed>(&line) {
            Ok(h) => progress.update(h.progress.steps, total, |_| format!("Minari export: {} episodes, {} steps", h.progress.episodes, h.progress.steps)),
            Err(_) => stdout += &format!("{line}\n"),
        }
    }
    let status = child.wait().map_err(io)?;
    let stderr = err_reader.join().unwrap_or_default();
    if !status.success() {
        let last = stderr.lines().rev().find(|l| !l.trim().is_empty()).unwrap_or("").trim();
        let hint = if stderr.contains("No module named 'minari'") { " (install the project's environment: scripts/setup.sh)" } else { "" };
        return Err(PipelineError::Invalid(format!("the Minari export ({}) failed: {last}{hint}", python.display())));
    }
    let written: Written = stdout
        .lines()
        .rev()
        .find_map(|l| serde_json::from_str(l).ok())
        .ok_or_else(|| PipelineError::Invalid(format!("the Minari export printed no summary: {stdout}")))?;
    progress.finish(&format!("Minari export: {} episodes, {} steps", written.episodes, written.steps));
    if written.episodes == 0 {
        return Err(PipelineError::Invalid(format!("{}: no episodes to export with these --tasks and --phase", run.root().display())));
    }
    let (files, bytes) = files_and_bytes(&staged)?;
    let dir = output.commit()?;
    let rows = BTreeMap::from([(id.clone(), BTreeMap::from([("episodes".to_string(), written.episodes), ("steps".to_string(), written.steps)]))]);
    Ok(DatasetSummary { out: dir, rows, files, bytes, seconds: timer.elapsed().as_secs_f64() })
}

/// What the Minari script handed to Minari (its progress lines and its last line).
#[derive(serde::Deserialize)]
struct Written {
    episodes: u64,
    steps: u64,
}

/// The script that writes a Minari dataset (run with the project's Python).
const MINARI_EXPORT: &str = include_str!("minari_export.py");

/// The files below `dir` (a staged export) and their bytes.
pub(crate) fn files_and_bytes(dir: &Path) -> Result<(usize, u64)> {
    let files = fame_storage::guard::files_below(dir)?;
    let bytes = files.iter().map(|f| dir.join(f).metadata().map(|m| m.len()).unwrap_or(0)).sum();
    Ok((files.len(), bytes))
}

/// An export goes outside the run, and names tasks the run has.
pub(crate) fn check_target(run: &RunDir, out: &Path, manifest: &Manifest, opts: &ExportOptions) -> Result<()> {
    let root = run.root().canonicalize().map_err(|source| PipelineError::Io { path: run.root().to_path_buf(), source })?;
    // The nearest part of `out` that exists, resolved: `out` and the directories above it may not exist yet.
    let absolute = if out.is_absolute() { out.to_path_buf() } else { std::env::current_dir().map(|d| d.join(out)).unwrap_or_else(|_| out.to_path_buf()) };
    let existing = absolute.ancestors().find(|a| a.exists()).and_then(|a| a.canonicalize().ok());
    if existing.is_none_or(|e| e.starts_with(&root)) {
        return Err(fame_storage::StorageError::NotOwned {
            path: out.to_path_buf(),
            detail: format!("a dataset export goes outside the run {} (it writes nothing into a run)", root.display()),
        }
        .into());
    }
    if let Some(tasks) = &opts.tasks {
        if let Some(bad) = tasks.iter().find(|&&k| k as usize >= manifest.sequence.len()) {
            return Err(PipelineError::Config(format!("--tasks {bad}: the run has tasks 0..{}", manifest.sequence.len())));
        }
    }
    Ok(())
}

/// A value as a YAML scalar (JSON strings are YAML strings).
fn yaml(s: &str) -> String {
    serde_json::to_string(s).expect("a string serialises")
}

/// The dataset card: the YAML header `datasets` reads (configs, splits, files), then what the data is.
fn dataset_card(manifest: &Manifest, rows: &BTreeMap<String, BTreeMap<String, u64>>, opts: &ExportOptions) -> String {
    let mut s = String::from("---\n");
    s += &format!("pretty_name: {}\n", yaml(&format!("fame run {}", manifest.run_id)));
    s += "tags:\n- reinforcement-learning\n- continual-learning\n- fame\nconfigs:\n";
    for (i, table) in TABLES.iter().enumerate() {
        let Some(splits) = rows.get(table.name()) else { continue };
        s += &format!("- config_name: {}\n", table.name());
        if i == 0 {
            s += "  default: true\n";
        }
        s += "  data_files:\n";
        for split in splits.keys() {
            s += &format!("  - split: {split}\n    path: data/{}/{split}/*.parquet\n", table.name());
        }
    }
    s += "---\n\n";
    let name = manifest.config.get("name").and_then(|v| v.as_str()).unwrap_or(&manifest.run_id);
    s += &format!("# {name}: a fame continual-RL run\n\n");
    let phase = opts.phase.map_or("every phase (warm-up and training)".to_string(), |p| format!("the `{}` phase only", p.as_str()));
    s += &format!(
        "The `{}` method on a sequence of {} tasks, seed {}: every environment step and episode of {phase}, as the run \
         directory `{}` stored them. Exported by `fame dataset export` (fame {}{}).\n\n",
        manifest.method,
        manifest.sequence.len(),
        manifest.seed,
        manifest.run_id,
        manifest.versions.get("fame").map_or("?", |v| v.as_str()),
        manifest.versions.get("fame_git_commit").map_or(String::new(), |c| format!(", commit {c}")),
    );
    s += "| split | task | environment | steps | episodes |\n| --- | --- | --- | ---: | ---: |\n";
    for t in &manifest.sequence {
        let split = split_name(t.position);
        let count = |table: Table| rows.get(table.name()).and_then(|r| r.get(&split)).copied();
        let (Some(steps), episodes) = (count(Table::Steps), count(Table::Episodes)) else { continue };
        s += &format!("| `{split}` | {} (index {}) | `{}` | {steps} | {} |\n", t.position, t.task_index, t.name, episodes.unwrap_or(0));
    }
    s += "\n## Loading\n\n```python\nfrom datasets import load_dataset\n\n";
    s += "steps = load_dataset(\"path/to/this/directory\", \"steps\", split=\"task_00\")\n";
    s += "episodes = load_dataset(\"path/to/this/directory\", \"episodes\", split=\"task_00\")\n```\n\n";
    s += "The files are plain Parquet: pyarrow, polars and DuckDB read `data/<table>/<split>/*.parquet` as they are. \
          Observations are flattened in C order of the observation space (below); byte observations are lists of \
          uint8 here (fixed-size binary in the run, which `datasets` has no type for). `index` orders the steps of \
          the whole run, `episode_index` and `frame_index` place a step in its episode.\n\n";
    s += &format!(
        "Observation space: `{}`. Action space: `{}`.\n\n",
        serde_json::to_string(&manifest.spaces.observation).unwrap_or_default(),
        serde_json::to_string(&manifest.spaces.action).unwrap_or_default()
    );
    s += "## Features\n\n";
    for table in TABLES {
        if rows.contains_key(table.name()) {
            s += &format!("### `{}`\n\n{}\n", table.name(), fame_storage::schema::markdown(table));
        }
    }
    s += "## How it was produced\n\n";
    s += &format!("- method: `{}`; seed: {}; run id: `{}`\n", manifest.method, manifest.seed, manifest.run_id);
    s += &format!("- sequence: {}\n", manifest.sequence.iter().map(|t| format!("`{}`", t.name)).collect::<Vec<_>>().join(", "));
    s += &format!("- config (resolved, as the run's manifest holds it): `{}`\n", manifest.config);
    s += "- versions:";
    for (k, v) in &manifest.versions {
        s += &format!(" {k} {v};");
    }
    s += "\n";
    s
}
