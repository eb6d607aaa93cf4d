//! `fame run`: the continual loop over a task sequence (the paper's Algorithm 1). This file only sequences
//! the tasks: it checks the config and the tasks' spaces, takes the run's write lock, starts or resumes
//! the manifest, removes what an interrupted task left and runs each remaining task through the task
//! driver (`crate::continual::task`), which calls the method (`crate::methods`) and the learner
//! (`fame_trainers::Learner`). Every step, episode, decision and evaluation is written to the run directory.
//!
//! Resumable: a task's state at its start is fully stored (the previous checkpoints and meta buffer; a
//! fresh Adam and replay buffer per task; random streams seeded by the run's seed and the task position),
//! so `--resume` removes what an interrupted task left and replays it from its start, and the finished run
//! equals one that was never stopped.

pub mod memory;
pub(crate) mod task;

use std::path::{Path, PathBuf};
use std::time::Instant;

use fame_storage::manifest::Status;
use fame_storage::{BatchRows, EvalRow, Learner, Manifest, RunDir, Spaces, Table};
use fame_trainers::fame::warmup::Choice;
use serde::Serialize;

use crate::stages::checkpoints::config_hash;
use crate::config::RunConfig;
use crate::progress::Progress;
use crate::continual::task::{fmt, run_task, TaskContext};
use crate::{storage_space, PipelineError, Result};

/// How `fame run` runs.
#[derive(Clone, Debug)]
pub struct RunOptions {
    pub out: PathBuf,
    /// Continue a stopped run in `out` (its config must be the same).
    pub resume: bool,
    /// Draw progress lines on a terminal.
    pub progress: bool,
    /// How a stopped run in `out` is continued, for the message when `out` already holds one (`fame train`
    /// has no `--resume`).
    pub resume_hint: &'static str,
}

impl RunOptions {
    /// `fame run --out OUT [--resume]`.
    pub fn new(out: impl Into<PathBuf>, resume: bool, progress: bool) -> Self {
        RunOptions { out: out.into(), resume, progress, resume_hint: "pass --resume to continue it, or choose a new directory" }
    }
}

/// The one-screen summary of a run.
#[derive(Clone, Debug, Serialize)]
pub struct RunSummary {
    pub run: PathBuf,
    pub method: String,
    pub tasks: Vec<TaskSummary>,
    /// `final_fast[j]`: mean evaluation return on task j of the last fast learner; `final_meta` the same
    /// for the last meta learner (FAME).
    pub final_fast: Vec<Option<f64>>,
    pub final_meta: Vec<Option<f64>>,
    pub seconds: f64,
}

#[derive(Clone, Debug, Serialize)]
pub struct TaskSummary {
    pub position: u16,
    pub name: String,
    pub warmup: Option<Choice>,
    /// Mean evaluation return on its own task of the fast learner at the end of the task.
    pub fast_on_own_task: Option<f64>,
    pub meta_on_own_task: Option<f64>,
}

/// Runs (or resumes) a continual run.
pub fn run(cfg: &RunConfig, opts: &RunOptions) -> Result<RunSummary> {
    fame_trainers::init_threads();
    let timer = Instant::now();
    // Checked again here: a command line may have changed the config after it was loaded (`--method`).
    cfg.validate().map_err(PipelineError::Config)?;
    let ids = cfg.task_ids().map_err(PipelineError::Config)?;
    let settings = cfg.learner.kind()?;
    let method = crate::methods::of(cfg.method.as_str()).map_err(PipelineError::Config)?.run;
    let plan = cfg.plan()?;
    let resolved = serde_json::to_value(cfg.resolved()?).expect("a config serialises");
    let run = RunDir::new(&opts.out);

    // One observation and action space for all tasks (the paper's networks need it).
    let first = fame_envs::make(&ids[0])?;
    for id in &ids[1..] {
        let env = fame_envs::make(id)?;
        if env.observation_space() != first.observation_space() || env.action_space() != first.action_space() {
            return Err(PipelineError::Config(format!(
                "task `{id}` has observation {} and actions {}, task `{}` has {} and {}: all tasks of a run share \
                 one space (for MinAtar use `obs=shared7`, as the named sequences do)",
                env.observation_space(),
                env.action_space(),
                ids[0],
                first.observation_space(),
                first.action_space()
            )));
        }
    }
    let spaces = Spaces { observation: storage_space(first.observation_space())?, action: storage_space(first.action_space())? };
    // The learner's buffers are sized against the machine's memory before any is allocated: a capacity it
    // cannot hold is refused with its bytes, not an abort on the allocation. The last task's settings are
    // the largest (LargeBuffer's replay of every task grows with them).
    let last = method.settings(cfg, plan, ids.len() as u16 - 1, settings.clone())?;
    let method_buffers = method.buffers(cfg, plan, &spaces);
    crate::continual::memory::check_buffers(&last, &method_buffers, &spaces, crate::continual::memory::available_bytes())?;
    // A network that cannot take the task fails before anything is written.
    method.settings(cfg, plan, 0, settings)?.build(first.as_ref(), 0).map_err(PipelineError::Config)?;
    // One writer per run, for the whole run (released when the process ends, however it ends); a new run
    // only into a new or empty directory.
    let _lock = if opts.resume {
        if !run.manifest_path().exists() {
            return Err(fame_storage::StorageError::ManifestMissing { path: run.manifest_path() }.into());
        }
        fame_storage::guard::lock_run(&run)?
    } else {
        // An empty directory: nothing in it to be a link.
        fame_storage::guard::new_run(&run, opts.resume_hint)?
    };
    let mut manifest = if opts.resume {
        let m = Manifest::load(&run)?;
        // Compared as resolved now: a config an older fame stored in other words (`ql2`, `t-test`) is the same.
        let stored = RunConfig::from_manifest(&run, &m)?;
        if config_hash(&serde_json::to_value(&stored).expect("a config serialises")) != config_hash(&resolved) {
            let definitions = if m.definitions == fame_storage::DEFINITIONS {
                String::new()
            } else {
                format!(
                    " (it was made with fame's method definitions {}, where this fame's are {}: docs/FIDELITY.md names the options that \
                     resume it as it was made)",
                    m.definitions,
                    fame_storage::DEFINITIONS
                )
            };
            return Err(PipelineError::Config(format!(
                "{}: the run was started with another config{definitions}; resume it with the config in its manifest, or start a new run",
                run.manifest_path().display()
            )));
        }
        m
    } else {
        let mut distinct: Vec<&String> = Vec::new();
        let tasks = ids
            .iter()
            .map(|id| {
                let index = distinct.iter().position(|d| *d == id).unwrap_or_else(|| {
                    distinct.push(id);
                    distinct.len() - 1
                });
                (index as u16, id.clone(), cfg.steps_per_task)
            })
            .collect();
        let name = opts.out.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_else(|| "run".into());
        let mut m = Manifest::new(&name, cfg.method.as_str(), cfg.seed, spaces.clone(), tasks);
        m.config = resolved;
        m.versions = crate::versions::of_run(&ids)?;
        m.save(&run)?;
        m
    };
    manifest.status = Status::Running;
    let start = manifest.sequence.iter().position(|t| t.status != Status::Complete).unwrap_or(ids.len()) as u16;
    clean_from(&run, start)?;
    manifest.save(&run)?;

    let mut progress = Progress::new(opts.progress);
    progress.begin_run(manifest.sequence[..start as usize].iter().map(|t| t.steps).sum());
    for k in start..ids.len() as u16 {
        manifest.sequence[k as usize].status = Status::Running;
        manifest.save(&run)?;
        let ctx = TaskContext { cfg, plan, run: &run, manifest: &manifest, spaces: &spaces, k, method };
        let steps = run_task(&ctx, &mut progress)?;
        let t = &mut manifest.sequence[k as usize];
        t.status = Status::Complete;
        t.steps_done = steps;
        manifest.set_artifact(&format!("steps/task={k:02}"), Status::Complete, Some(steps));
        manifest.save(&run)?;
    }
    manifest.status = Status::Complete;
    manifest.save(&run)?;
    summarise(&run, &manifest, timer.elapsed().as_secs_f64())
}

/// Removes everything task positions `from..` left (an interrupted task, before it is replayed).
fn clean_from(run: &RunDir, from: u16) -> Result<()> {
    let remove_dir = |p: PathBuf| -> Result<()> {
        if p.exists() {
            std::fs::remove_dir_all(&p).map_err(|source| PipelineError::Io { path: p, source })?;
        }
        Ok(())
    };
    let remove_file = |p: PathBuf| -> Result<()> {
        if p.exists() {
            fame_storage::digest::remove_file(&p)?;
        }
        Ok(())
    };
    let later = |dir: &Path, key: &str| -> Vec<PathBuf> {
        std::fs::read_dir(dir)
            .into_iter()
            .flatten()
            .flatten()
            .filter(|e| {
                let name = e.file_name().to_string_lossy().into_owned();
                let stem = name.trim_start_matches('.').trim_end_matches(".tmp").trim_end_matches(".json").to_string();
                fame_storage::layout::partition_value(&stem, key).is_some_and(|v| v >= from) || name.ends_with(".tmp")
            })
            .map(|e| e.path())
            .collect()
    };
    for table in [Table::Steps, Table::Episodes, Table::MetaBuffer] {
        for p in later(&run.table_dir(table), table.partition_key().unwrap()) {
            remove_dir(p)?;
        }
    }
    for role in [Learner::Fast, Learner::Meta] {
        for p in later(&run.checkpoints_dir().join(role.as_str()), "task") {
            remove_dir(p)?;
        }
    }
    for p in later(&run.root().join(fame_storage::layout::WARMUP_DIR), "task") {
        remove_file(p)?;
    }
    for p in later(&run.root().join(fame_storage::layout::INTEGRATION_DIR), "after_task") {
        remove_file(p)?;
    }
    // Evaluation parts hold the evaluations of one task's checkpoints each.
    for part in fame_storage::parts(run, Table::Evals)? {
        let mut stale = false;
        let mut open = fame_storage::reader::open_part(&part.path, Table::Evals, Some(1))?;
        if let Some(batch) = open.reader.next() {
            let batch = batch.map_err(|e| PipelineError::Invalid(format!("{}: {e}", part.path.display())))?;
            let batch = batch.with_schema(open.schema.clone()).map_err(|e| PipelineError::Invalid(e.to_string()))?;
            let rows = BatchRows::new(Table::Evals, &batch).map_err(PipelineError::Invalid)?;
            let row: EvalRow = rows.get(0).map_err(PipelineError::Invalid)?;
            stale = row.checkpoint_task_position >= from;
        }
        if stale {
            remove_file(part.path)?;
        }
    }
    Ok(())
}


fn summarise(run: &RunDir, manifest: &Manifest, seconds: f64) -> Result<RunSummary> {
    let means = crate::metrics::eval_scores(run, crate::metrics::Score::Return)?;
    let last = manifest.sequence.len() as u16 - 1;
    let get = |role: &str, after: u16, on: u16| means.get(&(role.to_string(), after, on)).copied();
    let tasks = manifest
        .sequence
        .iter()
        .map(|t| {
            let warmup = crate::records::warmup_choice(run, t.position).map(|(c, _)| c);
            TaskSummary {
                position: t.position,
                name: t.name.clone(),
                warmup,
                fast_on_own_task: get("fast", t.position, t.position),
                meta_on_own_task: get("meta", t.position, t.position),
            }
        })
        .collect();
    Ok(RunSummary {
        run: run.root().to_path_buf(),
        method: manifest.method.clone(),
        tasks,
        final_fast: manifest.sequence.iter().map(|t| get("fast", last, t.position)).collect(),
        final_meta: manifest.sequence.iter().map(|t| get("meta", last, t.position)).collect(),
        seconds,
    })
}

impl RunSummary {
    /// The summary as a text table: per task, the learners at the end of their own task and at the end of
    /// the run, and the averages (the meta learner's retention shows in the last columns).
    pub fn table(&self) -> String {
        let mut s = format!("run {} ({}), {:.0} s\n", self.run.display(), self.method, self.seconds);
        s += &format!("{:<4} {:<36} {:<7} {:>12} {:>12} {:>12} {:>12}\n", "task", "env", "warm-up", "fast@own", "meta@own", "fast@end", "meta@end");
        for (i, t) in self.tasks.iter().enumerate() {
            s += &format!(
                "{:<4} {:<36} {:<7} {:>12} {:>12} {:>12} {:>12}\n",
                t.position,
                t.name,
                t.warmup.map_or("-", |c| c.as_str()),
                fmt(t.fast_on_own_task),
                fmt(t.meta_on_own_task),
                fmt(self.final_fast[i]),
                fmt(self.final_meta[i])
            );
        }
        let avg = |v: &[Option<f64>]| {
            let x: Vec<f64> = v.iter().flatten().copied().collect();
            (x.len() == v.len() && !x.is_empty()).then(|| x.iter().sum::<f64>() / x.len() as f64)
        };
        s += &format!(
            "average performance at the end (mean over tasks): fast {}, meta {}\n",
            fmt(avg(&self.final_fast)),
            fmt(avg(&self.final_meta))
        );
        s
    }
}
