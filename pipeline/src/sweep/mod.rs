//! `fame sweep SWEEP.toml`: a grid of runs (methods x sequences x seeds x any config field) as one job, on
//! Ray. A sweep file names a base config, a grid over its fields and what one cell needs:
//!
//! ```toml
//! name = "minatar-demo-table"
//! base = "../minatar-demo.toml"          # relative to the sweep file
//! [grid]                                 # dotted paths into the config; cells are the product
//! method = ["fame", "reset"]
//! seed = [0, 1, 2]
//! "learner.lr" = [0.001, 0.0003]
//! [resources]
//! cpus = 1                               # per cell (Ray's num_cpus): cells at once = the cluster's CPUs / cpus
//! threads = 1                            # a cell's learner threads
//! retries = 2                            # Ray retries of a failed cell, each resuming its run
//! ```
//!
//! Each cell is one `fame run` of the base config with the cell's values into `DIR/<cell>/`, named by its
//! values in the grid's key order (`method=fame,seed=0`; a list value by its index in the grid), so every
//! command that works on a run works on a cell. The sweep directory holds `sweep.json` (the manifest: the
//! grid, the base config's hash, and every cell's values, config hash, status, node, time, error and
//! versions), `configs/<cell>.toml` (each cell's config as `fame run` reads it), the cells' runs and the
//! sweep's lock. Only this process writes the manifest (atomically, after every event); each cell's run is
//! written by its own `fame run`, under its own lock.
//!
//! Running the same sweep again continues it: complete cells are skipped, others resume from their last
//! complete task (`fame run --resume`). A changed grid or base config is refused. Ray is driven through the
//! project's Python (`sweep_ray.py`, a subprocess that prints one JSON event per line), not Ray's job API:
//! the driver is then the sweep's single writer and needs no dashboard or port of its own.

use std::collections::BTreeMap;
use std::io::{BufRead, BufReader, Write};
use std::path::{Path, PathBuf};
use std::process::Stdio;
use std::time::Instant;

use fame_storage::{Manifest, RunDir, Status, WriteLock};
use serde::{Deserialize, Serialize};

use crate::stages::checkpoints::config_hash;
use crate::config::RunConfig;
use crate::{PipelineError, Result};

/// The sweep manifest's file name in a sweep directory.
pub const SWEEP_MANIFEST: &str = "sweep.json";

/// A sweep file as written.
#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct SweepFile {
    #[serde(default)]
    name: Option<String>,
    base: PathBuf,
    grid: BTreeMap<String, Vec<toml::Value>>,
    #[serde(default)]
    resources: Resources,
}

/// What one cell needs, and how it is retried.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Resources {
    /// CPUs a cell takes (Ray's `num_cpus`); the cells run at once are the cluster's CPUs over this.
    pub cpus: f64,
    /// GPUs a cell takes (Ray's `num_gpus`, fractions allowed).
    pub gpus: f64,
    /// Threads of a cell's learner: its update threads and candle's thread pools.
    pub threads: usize,
    /// Ray's retries of a cell whose run fails or whose worker dies, each resuming the run.
    pub retries: u32,
}

impl Default for Resources {
    fn default() -> Self {
        Resources { cpus: 1.0, gpus: 0.0, threads: 1, retries: 2 }
    }
}

/// One run of the grid.
#[derive(Clone, Debug)]
pub struct Cell {
    pub name: String,
    /// The grid's value of every key for this cell.
    pub values: BTreeMap<String, serde_json::Value>,
    pub config: RunConfig,
    /// The config as `fame run` reads it (`configs/<name>.toml`).
    pub toml: String,
}

/// A sweep file read and expanded into its cells, each config checked.
#[derive(Clone, Debug)]
pub struct Sweep {
    pub name: String,
    pub base: PathBuf,
    base_hash: String,
    pub grid: BTreeMap<String, Vec<serde_json::Value>>,
    pub resources: Resources,
    pub cells: Vec<Cell>,
}

impl Sweep {
    /// Reads a sweep file and its base config, and builds every cell's config (an error names the file, the
    /// cell and the field).
    pub fn load(path: &Path) -> Result<Sweep> {
        let origin = path.display().to_string();
        let read = |p: &Path| std::fs::read_to_string(p).map_err(|source| PipelineError::Io { path: p.into(), source });
        let file: SweepFile = toml::from_str(&read(path)?).map_err(|e| PipelineError::Config(format!("{origin}: {}", e.to_string().trim_end())))?;
        let base = path.parent().unwrap_or(Path::new(".")).join(&file.base);
        let base_text = read(&base)?;
        let base_cfg = RunConfig::parse(&base_text, &base.display().to_string())?;
        let base_table: toml::Table = toml::from_str(&base_text).map_err(|e| PipelineError::Config(format!("{}: {e}", base.display())))?;
        let bad = |detail: String| PipelineError::Config(format!("{origin}: {detail}"));
        if file.grid.is_empty() {
            return Err(bad("the grid names no field: a sweep needs at least one `[grid]` entry".into()));
        }
        if let Some((key, _)) = file.grid.iter().find(|(_, v)| v.is_empty()) {
            return Err(bad(format!("grid.{key} lists no value")));
        }
        let r = &file.resources;
        if !(r.cpus.is_finite() && r.cpus > 0.0) || !(r.gpus.is_finite() && r.gpus >= 0.0) || r.threads == 0 || r.threads > 2 {
            return Err(bad(format!("resources: cpus ({}) must be > 0, gpus ({}) >= 0, threads ({}) 1 or 2", r.cpus, r.gpus, r.threads)));
        }
        let grid: BTreeMap<String, Vec<serde_json::Value>> = file
            .grid
            .iter()
            .map(|(k, vs)| Ok((k.clone(), vs.iter().map(|v| serde_json::to_value(v).map_err(|e| bad(format!("grid.{k}: {e}")))).collect::<Result<Vec<_>>>()?)))
            .collect::<Result<_>>()?;
        let mut cells = Vec::new();
        for choice in product(&file.grid) {
            let mut table = base_table.clone();
            let mut values = BTreeMap::new();
            let mut label = Vec::new();
            for (key, index) in &choice {
                let value = &file.grid[key][*index];
                set_path(&mut table, key, value.clone()).map_err(|e| bad(format!("grid.{key}: {e}")))?;
                values.insert(key.clone(), grid[key][*index].clone());
                label.push(cell_label(key, value, *index));
            }
            let name = label.join(",");
            let toml = toml::to_string(&table).map_err(|e| bad(format!("cell {name}: {e}")))?;
            if name.len() > 200 {
                return Err(bad(format!("cell {name}: a name of {} bytes (at most 200: a directory's name); fewer or shorter grid values", name.len())));
            }
            let config = RunConfig::parse(&toml, &format!("{origin}, cell {name}"))?;
            cells.push(Cell { name, values, config, toml });
        }
        let mut names: Vec<&str> = cells.iter().map(|c| c.name.as_str()).collect();
        names.sort_unstable();
        if let Some(w) = names.windows(2).find(|w| w[0] == w[1]) {
            return Err(bad(format!("two cells are named {}: their values differ only in characters a directory name cannot hold", w[0])));
        }
        let name = file.name.unwrap_or_else(|| path.file_stem().map_or("sweep".into(), |s| s.to_string_lossy().into_owned()));
        let base_hash = resolved_hash(&base_cfg)?;
        Ok(Sweep { name, base, base_hash, grid, resources: file.resources, cells })
    }
}

/// The hash of a config as a run stores it (sections of other methods do not count).
fn resolved_hash(cfg: &RunConfig) -> Result<String> {
    Ok(config_hash(&serde_json::to_value(cfg.resolved()?).expect("a config serialises")))
}

/// Every choice of one value index per grid key, keys in order, the last key varying fastest.
fn product(grid: &BTreeMap<String, Vec<toml::Value>>) -> Vec<Vec<(String, usize)>> {
    let mut out: Vec<Vec<(String, usize)>> = vec![Vec::new()];
    for (key, values) in grid {
        out = out.into_iter().flat_map(|prefix| (0..values.len()).map(move |i| [prefix.clone(), vec![(key.clone(), i)]].concat())).collect();
    }
    out
}

/// Sets the dotted `path` of a TOML table (making the tables on the way).
fn set_path(table: &mut toml::Table, path: &str, value: toml::Value) -> std::result::Result<(), String> {
    let parts: Vec<&str> = path.split('.').collect();
    if parts.iter().any(|p| p.is_empty()) {
        return Err(format!("`{path}` is not a dotted path of config fields"));
    }
    let (last, tables) = parts.split_last().expect("split gives one part");
    let mut here = table;
    for part in tables {
        let next = here.entry(part.to_string()).or_insert_with(|| toml::Value::Table(toml::Table::new()));
        here = next.as_table_mut().ok_or_else(|| format!("`{part}` is a value of the base config, not a section"))?;
    }
    here.insert(last.to_string(), value);
    Ok(())
}

/// One grid coordinate of a cell's name, `key=value`, the value as a directory name takes it: strings and
/// numbers as written (characters other than letters, digits, `.`, `_` and `-` as `-`), lists and tables by
/// their index in the grid. A cell's name is its coordinates joined by `,` (`Sweep::load`, and
/// `SweepManifest::check` holds a stored name to its values).
fn cell_label(key: &str, value: &toml::Value, index: usize) -> String {
    let text = match value {
        toml::Value::String(s) => s.clone(),
        toml::Value::Array(_) | toml::Value::Table(_) => index.to_string(),
        other => other.to_string(),
    };
    let label: String = text.chars().map(|c| if c.is_ascii_alphanumeric() || matches!(c, '.' | '_' | '-') { c } else { '-' }).collect();
    format!("{key}={label}")
}

/// Where a cell stands.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum CellStatus {
    Waiting,
    Running,
    Complete,
    Failed,
}

/// A cell in the sweep manifest.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct CellRecord {
    pub name: String,
    pub values: BTreeMap<String, serde_json::Value>,
    pub config_hash: String,
    pub status: CellStatus,
    /// The node its last attempt ran on, its seconds and when it ended (this invocation's run of it).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub node: Option<String>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub seconds: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub finished: Option<String>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub error: Option<String>,
    /// What produced its run (its manifest's `versions`), once complete.
    #[serde(default, skip_serializing_if = "BTreeMap::is_empty")]
    pub versions: BTreeMap<String, String>,
}

/// `sweep.json`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct SweepManifest {
    pub name: String,
    pub base: String,
    /// The hash of the base config, resolved (every default filled).
    pub base_hash: String,
    pub grid: BTreeMap<String, Vec<serde_json::Value>>,
    pub resources: Resources,
    pub cells: Vec<CellRecord>,
    pub created: String,
    pub updated: String,
}

impl SweepManifest {
    /// The manifest of the sweep in `dir`, if there is one.
    pub fn load(dir: &Path) -> Result<Option<SweepManifest>> {
        let path = dir.join(SWEEP_MANIFEST);
        let text = match std::fs::read_to_string(&path) {
            Ok(t) => t,
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(None),
            Err(source) => return Err(PipelineError::Io { path, source }),
        };
        let manifest: SweepManifest =
            serde_json::from_str(&text).map_err(|e| PipelineError::Invalid(format!("{}: not a sweep manifest: {e}", path.display())))?;
        manifest.check(&path)?;
        Ok(Some(manifest))
    }

    /// What a hand edit can break and a reader would follow: every cell is one plain directory name inside
    /// the sweep (never `../x`), named once, its values a point of the grid.
    fn check(&self, path: &Path) -> Result<()> {
        let bad = |detail: String| {
            PipelineError::Invalid(format!(
                "{}: {detail}; the file was changed by hand: restore it, or run the sweep into a new --out",
                path.display()
            ))
        };
        let mut names = std::collections::BTreeSet::new();
        for c in &self.cells {
            if fame_storage::guard::check_variant_name(&c.name).is_err() {
                return Err(bad(format!("cell `{}` is not a plain directory name", c.name)));
            }
            if !names.insert(c.name.as_str()) {
                return Err(bad(format!("two cells are named `{}`", c.name)));
            }
            let on_grid = c.values.keys().eq(self.grid.keys()) && c.values.iter().all(|(k, v)| self.grid[k].contains(v));
            if !on_grid {
                return Err(bad(format!("cell `{}` has values {} that are not a point of the grid", c.name, serde_json::json!(c.values))));
            }
            // A cell's name is its values' (`Sweep::load`): values swapped to another point of the grid would
            // read one cell's run as another's.
            let labels: Option<Vec<String>> = c
                .values
                .iter()
                .map(|(k, v)| {
                    let index = self.grid[k].iter().position(|g| g == v)?;
                    Some(cell_label(k, &toml::Value::try_from(v).ok()?, index))
                })
                .collect();
            let named = labels.map(|l| l.join(","));
            if named.as_deref() != Some(c.name.as_str()) {
                return Err(bad(format!(
                    "cell `{}` has values {}, which name the cell `{}`",
                    c.name,
                    serde_json::json!(c.values),
                    named.unwrap_or_default()
                )));
            }
        }
        Ok(())
    }

    fn save(&mut self, dir: &Path) -> Result<()> {
        self.updated = fame_storage::manifest::now();
        crate::io::write_json(&dir.join(SWEEP_MANIFEST), self)
    }
}

/// How `fame sweep` runs.
#[derive(Clone, Debug, Default)]
pub struct SweepOptions {
    pub out: PathBuf,
    /// A Ray cluster to join (`HOST:PORT`, or `auto`); `None`: a local Ray instance on this machine.
    pub address: Option<String>,
    /// CPUs of the local instance (default: the machine's).
    pub local_cpus: Option<usize>,
    /// Accept complete cells made by different versions (fame, crates, Python packages).
    pub mixed_versions: bool,
    /// The `fame` binary every cell runs (default: this process's).
    pub fame: Option<PathBuf>,
}

/// What a sweep did.
#[derive(Clone, Debug)]
pub struct SweepSummary {
    pub out: PathBuf,
    pub cells: usize,
    /// Cells found complete before this invocation ran anything.
    pub skipped: usize,
    pub complete: usize,
    /// Cells that failed after their retries, with the error.
    pub failed: Vec<(String, String)>,
    /// Per node, the versions of fame and of the Python packages its complete cells were made with.
    pub nodes: BTreeMap<String, BTreeMap<String, String>>,
    pub seconds: f64,
}

/// Runs (or continues) a sweep into `opts.out`.
pub fn run_sweep(sweep: &Sweep, opts: &SweepOptions) -> Result<SweepSummary> {
    let timer = Instant::now();
    let out = opts.out.as_path();
    fame_storage::guard::check_not_link(out)?;
    check_sweep_dir(out)?;
    let _lock = WriteLock::sweep(out)?;
    let records: Vec<CellRecord> = sweep
        .cells
        .iter()
        .map(|c| {
            Ok(CellRecord {
                name: c.name.clone(),
                values: c.values.clone(),
                config_hash: resolved_hash(&c.config)?,
                status: CellStatus::Waiting,
                node: None,
                seconds: None,
                finished: None,
                error: None,
                versions: BTreeMap::new(),
            })
        })
        .collect::<Result<_>>()?;
    let mut manifest = match SweepManifest::load(out)? {
        Some(m) => {
            let same = m.grid == sweep.grid && m.base_hash == sweep.base_hash && m.cells.iter().map(|c| (&c.name, &c.config_hash)).eq(records.iter().map(|c| (&c.name, &c.config_hash)));
            if !same {
                return Err(PipelineError::Config(format!(
                    "{}: the sweep there was made from another grid or base config ({}); continue it with the same sweep file, or choose a new --out",
                    out.join(SWEEP_MANIFEST).display(),
                    m.base
                )));
            }
            SweepManifest { resources: sweep.resources.clone(), ..m }
        }
        None => {
            let now = fame_storage::manifest::now();
            SweepManifest {
                name: sweep.name.clone(),
                base: sweep.base.display().to_string(),
                base_hash: sweep.base_hash.clone(),
                grid: sweep.grid.clone(),
                resources: sweep.resources.clone(),
                cells: records,
                created: now.clone(),
                updated: now,
            }
        }
    };
    for cell in &sweep.cells {
        let path = out.join("configs").join(format!("{}.toml", cell.name));
        std::fs::create_dir_all(path.parent().expect("configs/")).map_err(|source| PipelineError::Io { path: out.join("configs"), source })?;
        fame_storage::atomic::write_file(&path, cell.toml.as_bytes())?;
    }
    // A cell is complete when its run says so; every other cell runs (again), resuming what it has.
    let mut skipped = 0;
    for rec in &mut manifest.cells {
        if let Some(versions) = complete_run(&out.join(&rec.name))? {
            rec.status = CellStatus::Complete;
            rec.versions = versions;
            rec.error = None;
            skipped += 1;
        } else {
            rec.status = CellStatus::Waiting;
        }
    }
    manifest.save(out)?;
    if !opts.mixed_versions {
        check_versions(&manifest)?;
    }
    let pending: Vec<String> = manifest.cells.iter().filter(|c| c.status == CellStatus::Waiting).map(|c| c.name.clone()).collect();
    if !pending.is_empty() {
        drive(out, &mut manifest, &pending, opts)?;
    }
    manifest.save(out)?;
    if !opts.mixed_versions {
        check_versions(&manifest)?;
    }
    let failed = manifest.cells.iter().filter(|c| c.status == CellStatus::Failed).map(|c| (c.name.clone(), c.error.clone().unwrap_or_default())).collect();
    let complete = manifest.cells.iter().filter(|c| c.status == CellStatus::Complete).count();
    let nodes = versions_by_node(&manifest);
    Ok(SweepSummary { out: out.to_path_buf(), cells: manifest.cells.len(), skipped, complete, failed, nodes, seconds: timer.elapsed().as_secs_f64() })
}

/// What produced the complete cells, per node they ran on: fame, its commit and the Python packages (the
/// locked crates are fame's own). A cell found complete from an earlier invocation keeps its node.
fn versions_by_node(manifest: &SweepManifest) -> BTreeMap<String, BTreeMap<String, String>> {
    let mut out: BTreeMap<String, BTreeMap<String, String>> = BTreeMap::new();
    for c in manifest.cells.iter().filter(|c| c.status == CellStatus::Complete) {
        let shown = c.versions.iter().filter(|(k, _)| k.starts_with("fame") || k.starts_with("python:"));
        out.entry(c.node.clone().unwrap_or_else(|| "?".into())).or_default().extend(shown.map(|(k, v)| (k.clone(), v.clone())));
    }
    out
}

/// A sweep goes into a new or empty directory, or one that holds a sweep (whose lock file alone may be there).
fn check_sweep_dir(out: &Path) -> Result<()> {
    if out.join(SWEEP_MANIFEST).exists() {
        return Ok(());
    }
    let foreign = fame_storage::guard::entries_except(out, &[fame_storage::lock::SWEEP_LOCK])?;
    if foreign.is_empty() {
        return Ok(());
    }
    Err(PipelineError::Storage(fame_storage::StorageError::NotOwned {
        path: out.into(),
        detail: format!("is not empty ({}) and holds no sweep ({SWEEP_MANIFEST}): a sweep goes into a new or empty directory", foreign.join(", ")),
    }))
}

/// The versions of the run in `dir` when it is complete.
fn complete_run(dir: &Path) -> Result<Option<BTreeMap<String, String>>> {
    let run = RunDir::new(dir);
    if !run.manifest_path().exists() {
        return Ok(None);
    }
    let m = Manifest::load(&run)?;
    Ok((m.status == Status::Complete).then_some(m.versions))
}

/// Complete cells made by different versions are refused (numbers from different Meta-World or ALE
/// versions do not compare), naming the cells and what differs. Only what both cells record is compared: a
/// run of native environments records no Python packages.
fn check_versions(manifest: &SweepManifest) -> Result<()> {
    let complete: Vec<&CellRecord> = manifest.cells.iter().filter(|c| c.status == CellStatus::Complete && !c.versions.is_empty()).collect();
    let Some(first) = complete.first() else { return Ok(()) };
    let differs: Vec<String> = complete
        .iter()
        .filter_map(|c| {
            let keys: Vec<String> = c
                .versions
                .iter()
                .filter_map(|(k, v)| first.versions.get(k).filter(|f| *f != v).map(|f| format!("{k} {v} vs {f}")))
                .collect();
            (!keys.is_empty()).then(|| format!("{} (node {}: {})", c.name, c.node.as_deref().unwrap_or("?"), keys.join(", ")))
        })
        .collect();
    if differs.is_empty() {
        return Ok(());
    }
    Err(PipelineError::Invalid(format!(
        "cells of the sweep were made by other versions than {}'s: {}; rerun with --mixed-versions to accept them",
        first.name,
        differs.join("; ")
    )))
}

/// One line of the driver.
#[derive(Deserialize)]
#[serde(tag = "event", rename_all = "lowercase")]
enum Event {
    Cluster { cpus: f64, nodes: Vec<serde_json::Value> },
    Done { cell: String, node: String, seconds: f64 },
    Failed { cell: String, error: String },
    End,
}

/// Runs the pending cells through the Ray driver, updating the manifest as each ends.
fn drive(out: &Path, manifest: &mut SweepManifest, pending: &[String], opts: &SweepOptions) -> Result<()> {
    let fame = match &opts.fame {
        Some(p) => p.clone(),
        None => std::env::current_exe().map_err(|source| PipelineError::Io { path: "fame".into(), source })?,
    };
    let python = fame_envs::gym::python::python_path();
    let abs = |p: &Path| std::path::absolute(p).unwrap_or_else(|_| p.to_path_buf()).to_string_lossy().into_owned();
    // A bare interpreter name (`FAME_PYTHON=python3`) is looked up on each node's PATH, as here.
    let python_for_cells = if python.components().count() > 1 { abs(&python) } else { python.to_string_lossy().into_owned() };
    let threads = manifest.resources.threads.to_string();
    let mut env = BTreeMap::from([
        ("FAME_UPDATE_THREADS".to_string(), threads.clone()),
        ("CANDLE_NUM_THREADS".to_string(), threads.clone()),
        ("RAYON_NUM_THREADS".to_string(), threads),
        ("FAME_PYTHON".to_string(), python_for_cells),
    ]);
    if let Ok(ort) = std::env::var("ORT_DYLIB_PATH") {
        env.insert("ORT_DYLIB_PATH".into(), ort);
    }
    let cells: Vec<serde_json::Value> = pending
        .iter()
        .map(|name| serde_json::json!({"name": name, "config": abs(&out.join("configs").join(format!("{name}.toml"))), "out": abs(&out.join(name))}))
        .collect();
    let spec = serde_json::json!({
        "address": opts.address,
        "local_cpus": opts.local_cpus,
        "fame": abs(&fame),
        "cpus": manifest.resources.cpus,
        "gpus": manifest.resources.gpus,
        "retries": manifest.resources.retries,
        "env": env,
        "sweep": abs(out),
        "created": manifest.created,
        "cells": cells,
    });
    let child = fame_envs::child_command(&python)
        .args(["-c", SWEEP_RAY])
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .map_err(|source| PipelineError::Io { path: python.clone(), source })?;
    // Killed on every way out of here but its own end (the driver's Ray then stops its workers' runs).
    let mut driver = Driver(child);
    let child = &mut driver.0;
    child.stdin.take().expect("piped").write_all(spec.to_string().as_bytes()).map_err(|source| PipelineError::Io { path: python.clone(), source })?;
    let stderr = child.stderr.take().expect("piped");
    let errors = std::thread::spawn(move || std::io::read_to_string(stderr).unwrap_or_default());
    let mut progress = SweepProgress { seconds: 0.0, done_here: 0, slots: 1 };
    for rec in manifest.cells.iter_mut().filter(|c| c.status == CellStatus::Waiting) {
        rec.status = CellStatus::Running;
    }
    let mut ended = false;
    for line in BufReader::new(child.stdout.take().expect("piped")).lines() {
        let line = line.map_err(|source| PipelineError::Io { path: python.clone(), source })?;
        let Ok(event) = serde_json::from_str::<Event>(&line) else { continue };
        match event {
            Event::Cluster { cpus, nodes } => {
                progress.slots = ((cpus / manifest.resources.cpus).floor() as usize).max(1);
                eprintln!("sweep {}: {} cells to run on Ray, {} node(s), {cpus} CPUs ({} cells at once)", manifest.name, pending.len(), nodes.len(), progress.slots);
            }
            Event::Done { cell, node, seconds } => {
                // Complete only if this node sees the run complete: a cluster without a shared file system
                // would leave the runs on other nodes' disks.
                let versions = complete_run(&out.join(&cell))?;
                let rec = record(manifest, &cell)?;
                (rec.node, rec.seconds, rec.finished) = (Some(node), Some(seconds), Some(fame_storage::manifest::now()));
                if let Some(versions) = versions {
                    (rec.status, rec.error, rec.versions) = (CellStatus::Complete, None, versions);
                    progress.done_here += 1;
                    progress.seconds += seconds;
                } else {
                    (rec.status, rec.error) = (CellStatus::Failed, Some(format!("its run ended on {}, but {} holds no complete run: is the sweep directory on a file system every node shares?", rec.node.as_deref().unwrap_or("?"), out.join(&cell).display())));
                }
            }
            Event::Failed { cell, error } => {
                let rec = record(manifest, &cell)?;
                (rec.status, rec.finished, rec.error) = (CellStatus::Failed, Some(fame_storage::manifest::now()), Some(error));
            }
            Event::End => {
                ended = true;
                continue;
            }
        }
        manifest.save(out)?;
        eprintln!("{}", progress.line(manifest));
    }
    let status = child.wait().map_err(|source| PipelineError::Io { path: python.clone(), source })?;
    let stderr = errors.join().unwrap_or_default();
    if status.success() && ended {
        // A cell the driver never reported on is failed, not left running.
        for rec in manifest.cells.iter_mut().filter(|c| c.status == CellStatus::Running) {
            (rec.status, rec.error) = (CellStatus::Failed, Some("the Ray driver ended without a report of this cell".into()));
        }
    }
    if !status.success() || !ended {
        // Cells the driver did not report on are waiting again (their runs resume next time).
        for rec in manifest.cells.iter_mut().filter(|c| c.status == CellStatus::Running) {
            rec.status = CellStatus::Waiting;
        }
        manifest.save(out)?;
        let last = stderr.lines().rev().find(|l| !l.trim().is_empty()).unwrap_or("(no message)").trim();
        return Err(PipelineError::Invalid(format!("the Ray driver ({}) stopped ({status}): {last}", python.display())));
    }
    Ok(())
}

/// The driver's process, killed when dropped before it ended.
struct Driver(std::process::Child);

impl Drop for Driver {
    fn drop(&mut self) {
        if self.0.try_wait().ok().flatten().is_none() {
            let _ = self.0.kill();
            let _ = self.0.wait();
        }
    }
}

fn record<'a>(manifest: &'a mut SweepManifest, cell: &str) -> Result<&'a mut CellRecord> {
    manifest.cells.iter_mut().find(|c| c.name == cell).ok_or_else(|| PipelineError::Invalid(format!("the Ray driver reported an unknown cell `{cell}`")))
}

/// The one-line progress of a sweep.
struct SweepProgress {
    /// Cells complete in this invocation and their seconds (their mean estimates the rest).
    seconds: f64,
    done_here: usize,
    /// Cells the cluster runs at once.
    slots: usize,
}

impl SweepProgress {
    fn line(&self, manifest: &SweepManifest) -> String {
        let count = |s: CellStatus| manifest.cells.iter().filter(|c| c.status == s).count();
        let (done, running, failed, waiting) = (count(CellStatus::Complete), count(CellStatus::Running), count(CellStatus::Failed), count(CellStatus::Waiting));
        let running_now = running.min(self.slots);
        let left = if self.done_here > 0 {
            let per_cell = self.seconds / self.done_here as f64;
            format!(", ~{} left", crate::progress::duration(per_cell * (running + waiting) as f64 / self.slots as f64))
        } else {
            String::new()
        };
        format!("sweep {}: {done} done, {running_now} running, {failed} failed, {} waiting{left}", manifest.name, waiting + running - running_now)
    }
}

/// The Ray driver (run with the project's Python).
const SWEEP_RAY: &str = include_str!("sweep_ray.py");

/// The complete cells of the sweep in `dir`, each with its forward-transfer reference: the Reset cell whose
/// other grid values are the same (none where the grid has no `method` or no `reset` among its values).
pub fn cells_with_references(dir: &Path) -> Result<Vec<(RunDir, Option<RunDir>)>> {
    let manifest = SweepManifest::load(dir)?.ok_or_else(|| PipelineError::Invalid(format!("{}: no {SWEEP_MANIFEST}: not a sweep directory", dir.display())))?;
    let complete: Vec<&CellRecord> = manifest.cells.iter().filter(|c| c.status == CellStatus::Complete).collect();
    if complete.is_empty() {
        return Err(PipelineError::Invalid(format!("{}: no cell of the sweep is complete", dir.display())));
    }
    let reset = serde_json::Value::String("reset".into());
    Ok(complete
        .iter()
        .map(|c| {
            let reference = c.values.get("method").filter(|m| **m != reset).and_then(|_| {
                complete.iter().find(|r| r.values.get("method") == Some(&reset) && r.values.iter().all(|(k, v)| k == "method" || c.values.get(k) == Some(v)))
            });
            (RunDir::new(dir.join(&c.name)), reference.map(|r| RunDir::new(dir.join(&r.name))))
        })
        .collect())
}

/// Whether `dir` holds a sweep.
pub fn is_sweep(dir: &Path) -> bool {
    dir.join(SWEEP_MANIFEST).is_file()
}

/// The runs of `paths` each with its forward-transfer reference: a sweep directory stands for its complete
/// cells, each against its Reset cell ([`cells_with_references`]); a run against `reference`.
pub fn runs_and_references(paths: &[PathBuf], reference: Option<&RunDir>) -> Result<Vec<(RunDir, Option<RunDir>)>> {
    let mut pairs = Vec::new();
    for p in paths {
        if is_sweep(p) {
            pairs.extend(cells_with_references(p)?);
        } else {
            pairs.push((RunDir::new(p), reference.cloned()));
        }
    }
    Ok(pairs)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sweep_in(dir: &Path, grid: &str) -> Result<Sweep> {
        std::fs::write(dir.join("base.toml"), "sequence = [\"minatar/breakout?obs=shared7\"]\nsteps_per_task = 3000\n[learner]\npreset = \"minatar\"\n").unwrap();
        std::fs::write(dir.join("s.toml"), format!("base = \"base.toml\"\n[grid]\n{grid}")).unwrap();
        Sweep::load(&dir.join("s.toml"))
    }

    /// A `sweep.json` whose cells were edited by hand (a cell named `../x`, values off the grid or swapped to
    /// another point of it, a name twice)
    /// is refused when read, naming the cell: `fame metrics` and `fame report` would follow the name.
    #[test]
    fn a_hand_edited_sweep_manifest_is_refused() {
        let dir = tempfile::tempdir().unwrap();
        let cell = |name: &str, seed: i64| CellRecord {
            name: name.into(),
            values: BTreeMap::from([("seed".to_string(), serde_json::json!(seed))]),
            config_hash: "h".into(),
            status: CellStatus::Complete,
            node: None,
            seconds: None,
            finished: None,
            error: None,
            versions: BTreeMap::new(),
        };
        let manifest = |cells: Vec<CellRecord>| SweepManifest {
            name: "s".into(),
            base: "base.toml".into(),
            base_hash: "b".into(),
            grid: BTreeMap::from([("seed".to_string(), vec![serde_json::json!(0), serde_json::json!(1)])]),
            resources: Resources::default(),
            cells,
            created: "t".into(),
            updated: "t".into(),
        };
        let write = |m: &SweepManifest| std::fs::write(dir.path().join(SWEEP_MANIFEST), serde_json::to_string(m).unwrap()).unwrap();
        write(&manifest(vec![cell("seed=0", 0), cell("seed=1", 1)]));
        assert_eq!(SweepManifest::load(dir.path()).unwrap().unwrap().cells.len(), 2);
        for (cells, want) in [
            (vec![cell("../x", 0)], "cell `../x` is not a plain directory name"),
            (vec![cell("/etc", 0)], "cell `/etc` is not a plain directory name"),
            (vec![cell("seed=0", 0), cell("seed=0", 1)], "two cells are named `seed=0`"),
            (vec![cell("seed=7", 7)], "cell `seed=7` has values {\"seed\":7} that are not a point of the grid"),
            (vec![cell("seed=0", 1), cell("seed=1", 0)], "cell `seed=0` has values {\"seed\":1}, which name the cell `seed=1`"),
        ] {
            write(&manifest(cells));
            let e = SweepManifest::load(dir.path()).unwrap_err().to_string();
            assert!(e.contains(want) && e.contains("sweep.json") && e.contains("changed by hand"), "{e}");
        }
    }

    /// Every sweep file the repository ships loads, each of its cells a valid config.
    #[test]
    fn every_sweep_in_configs_loads() {
        let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../configs/sweeps");
        let mut n = 0;
        for e in std::fs::read_dir(&dir).unwrap() {
            let path = e.unwrap().path();
            if path.extension().is_some_and(|x| x == "toml") {
                let s = Sweep::load(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
                assert!(!s.cells.is_empty(), "{}", path.display());
                n += 1;
            }
        }
        assert!(n >= 7, "configs/sweeps holds the sweeps");
        let table = Sweep::load(&dir.join("minatar-paper-table.toml")).unwrap();
        assert_eq!(table.cells.len(), 6 * 10 * 3);
    }

    #[test]
    fn cells_are_the_product_named_by_their_values() {
        let dir = tempfile::tempdir().unwrap();
        let s = sweep_in(dir.path(), "method = [\"fame\", \"reset\"]\nseed = [0, 1]\n\"learner.lr\" = [0.001]\nsequence = [[\"minatar/freeway?obs=shared7\"], \"minatar-1\"]\n").unwrap();
        let names: Vec<&str> = s.cells.iter().map(|c| c.name.as_str()).collect();
        assert_eq!(names.len(), 8);
        assert_eq!(names[0], "learner.lr=0.001,method=fame,seed=0,sequence=0");
        assert_eq!(names[1], "learner.lr=0.001,method=fame,seed=0,sequence=minatar-1");
        assert_eq!(names[7], "learner.lr=0.001,method=reset,seed=1,sequence=minatar-1");
        let c = &s.cells[2];
        assert_eq!((c.config.method.as_str(), c.config.seed, c.config.learner.lr, c.config.steps_per_task), ("fame", 1, Some(0.001), 3000));
        assert_eq!(c.values["seed"], serde_json::json!(1));
        // A cell's config reads back as the same config.
        assert_eq!(RunConfig::parse(&c.toml, "cell").unwrap(), c.config);
    }

    #[test]
    fn a_bad_grid_names_the_field_and_the_cell() {
        let dir = tempfile::tempdir().unwrap();
        let e = sweep_in(dir.path(), "\"learner.lrr\" = [0.1]\n").unwrap_err().to_string();
        assert!(e.contains("cell learner.lrr=0.1") && e.contains("lrr"), "{e}");
        let e = sweep_in(dir.path(), "seed = []\n").unwrap_err().to_string();
        assert!(e.contains("grid.seed lists no value"), "{e}");
        let e = sweep_in(dir.path(), "\"steps_per_task.x\" = [1]\n").unwrap_err().to_string();
        assert!(e.contains("grid.steps_per_task.x") && e.contains("not a section"), "{e}");
        let e = sweep_in(dir.path(), "method = [\"ptdqn\", \"nope\"]\n").unwrap_err().to_string();
        assert!(e.contains("cell method=nope"), "{e}");
    }
}
