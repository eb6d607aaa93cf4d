//! What the binary's integration tests share: running `fame` and reading its output and tables.
#![allow(dead_code)]

use std::process::{Command, Output};

use fame_storage::{batches, BatchRows, Checkpoints, EvalRow, Manifest, RunDir, StepRow, Table};

/// Runs the `fame` binary built for these tests.
pub fn fame(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_fame")).args(args).output().expect("the fame binary runs")
}

/// A JSON file of a run directory (a warm-up or integration record).
pub fn json(path: std::path::PathBuf) -> serde_json::Value {
    serde_json::from_str(&std::fs::read_to_string(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()))).unwrap()
}

/// The project's Python (`$FAME_PYTHON`, else the repository's `.venv`), for checks with outside readers.
pub fn python() -> String {
    std::env::var("FAME_PYTHON").unwrap_or_else(|_| concat!(env!("CARGO_MANIFEST_DIR"), "/.venv/bin/python").into())
}

/// `fame run` of [`TINY_TWO_TASKS`] into `dir/run`; returns the run.
pub fn tiny_run(dir: &std::path::Path) -> std::path::PathBuf {
    let config = dir.join("tiny.toml");
    std::fs::write(&config, TINY_TWO_TASKS).unwrap();
    let run = dir.join("run");
    let r = fame(&["run", config.to_str().unwrap(), "--out", run.to_str().unwrap()]);
    assert!(r.status.success(), "{}", text(&r));
    run
}

/// Stdout and stderr together.
pub fn text(out: &Output) -> String {
    format!("{}{}", String::from_utf8_lossy(&out.stdout), String::from_utf8_lossy(&out.stderr))
}

/// Every `evals` row as (role, checkpoint task, eval task, episode, return, length), sorted: the rows of
/// two evaluations compare as sets, whatever order their parts were written in.
pub fn eval_rows(run: &RunDir) -> Vec<(String, u16, u16, u32, f64, u32)> {
    let mut evals = Vec::new();
    for b in batches(run, Table::Evals).unwrap() {
        let b = b.unwrap();
        for r in BatchRows::new(Table::Evals, &b).unwrap().iter::<EvalRow>() {
            let r = r.unwrap();
            evals.push((r.checkpoint_role.to_string(), r.checkpoint_task_position, r.eval_task_position, r.episode, r.episode_return, r.length));
        }
    }
    evals.sort_by(|a, b| a.partial_cmp(b).unwrap());
    evals
}

/// Everything a discrete-action run's outcome consists of, without timestamps: steps, evaluations,
/// checkpoint tensors, warm-up decisions.
#[derive(Debug, PartialEq)]
pub struct Outcome {
    pub steps: Vec<(u64, u64, u16, String, String, i64, f32, bool, bool, u64)>,
    pub evals: Vec<(String, u16, u16, u32, f64, u32)>,
    pub checkpoints: Vec<(String, u16, Vec<(String, Vec<u8>)>)>,
    pub warmup: Vec<String>,
}

pub fn outcome(run: &RunDir) -> Outcome {
    let mut steps = Vec::new();
    for b in batches(run, Table::Steps).unwrap() {
        let b = b.unwrap();
        for r in BatchRows::new(Table::Steps, &b).unwrap().iter::<StepRow>() {
            let r = r.unwrap();
            let fame_storage::Action::Discrete(a) = r.action else { panic!("discrete") };
            let fame_storage::Value::Bytes(obs) = r.observation else { panic!("bytes") };
            let obs_sum: u64 = obs.iter().map(|&x| x as u64).sum();
            steps.push((r.index, r.episode_index, r.task_position, r.phase.to_string(), r.learner.to_string(), a, r.reward, r.terminated, r.truncated, obs_sum));
        }
    }
    let evals = eval_rows(run);
    let checkpoints = Checkpoints::new(run)
        .list()
        .unwrap()
        .into_iter()
        .map(|c| (c.card.role.clone(), c.card.task_position, c.load().unwrap().into_iter().map(|t| (t.name, t.data)).collect()))
        .collect();
    let warmup = (1..=Manifest::load(run).unwrap().sequence.len())
        .filter(|k| run.root().join(format!("warmup/task={k:02}.json")).exists())
        .map(|k| json(run.root().join(format!("warmup/task={k:02}.json")))["decision"].to_string())
        .collect();
    Outcome { steps, evals, checkpoints, warmup }
}

/// Starts `fame run CONFIG --out OUT` and kills it as soon as `OUT/marker` exists (a file the run writes
/// partway: an interrupted run for `--resume` to continue). Fails if the run ends first or takes 5 minutes.
pub fn run_killed_at(config: &std::path::Path, out: &std::path::Path, marker: &str) {
    let mut child = Command::new(env!("CARGO_BIN_EXE_fame"))
        .args(["run", config.to_str().unwrap(), "--out", out.to_str().unwrap()])
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::null())
        .spawn()
        .unwrap();
    let path = out.join(marker);
    let t = std::time::Instant::now();
    while !path.exists() {
        assert!(child.try_wait().unwrap().is_none(), "the run ended before {} appeared", path.display());
        assert!(t.elapsed() < std::time::Duration::from_secs(300), "{} did not appear in 5 minutes", path.display());
        std::thread::sleep(std::time::Duration::from_millis(10));
    }
    child.kill().unwrap();
    child.wait().unwrap();
}

/// Starts `fame ARGS` in the background, its output discarded.
pub fn spawn(args: &[&str]) -> std::process::Child {
    Command::new(env!("CARGO_BIN_EXE_fame"))
        .args(args)
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::null())
        .spawn()
        .expect("the fame binary runs")
}

/// Starts `fame ARGS` and kills it (SIGKILL) as soon as `marker` exists. Returns whether it was killed
/// (false: the job finished before the marker appeared, which a fast job on a tiny run may do).
pub fn spawn_killed_at(args: &[&str], marker: &std::path::Path) -> bool {
    let mut child = spawn(args);
    let t = std::time::Instant::now();
    while !marker.exists() {
        if child.try_wait().unwrap().is_some() {
            return false;
        }
        assert!(t.elapsed() < std::time::Duration::from_secs(300), "{} did not appear in 5 minutes", marker.display());
        std::thread::sleep(std::time::Duration::from_millis(2));
    }
    child.kill().unwrap();
    child.wait().unwrap();
    true
}

/// A two-task FAME run on native MinAtar that finishes in a few seconds (tests/data_safety.rs, tests/kill_matrix.rs).
pub const TINY_TWO_TASKS: &str = r#"
seed = 5
sequence = ["minatar/breakout?obs=shared7", "minatar/freeway?obs=shared7"]
steps_per_task = 900

[learner]
preset = "minatar"
learning_starts = 200
epsilon = 0.1

[warmup]
steps = 60
bc_steps = 100

[meta]
last_n = 300
epochs = 1

[eval]
episodes = 1
episode_cap = 30
"#;

/// Copies a directory tree (a run, for a test that changes its copy).
pub fn copy_tree(from: &std::path::Path, to: &std::path::Path) {
    std::fs::create_dir_all(to).unwrap();
    for e in std::fs::read_dir(from).unwrap() {
        let e = e.unwrap();
        if e.file_type().unwrap().is_dir() {
            copy_tree(&e.path(), &to.join(e.file_name()));
        } else {
            std::fs::copy(e.path(), to.join(e.file_name())).unwrap();
        }
    }
}
