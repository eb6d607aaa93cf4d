//! `fame sweep` on a local Ray instance: a 2 x 2 sweep equals its four runs made by hand with `fame run`,
//! bit for bit; a sweep killed midway and started again runs no complete cell twice and ends with the same
//! results; a cell whose Ray worker dies is retried and resumes its run; `fame metrics` reads a sweep
//! directory with each cell paired with its Reset cell.

mod common;

use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use common::{fame, outcome, text, TINY_TWO_TASKS};
use fame_storage::RunDir;

const SWEEP: &str = "name = \"t\"\nbase = \"base.toml\"\n[grid]\nmethod = [\"fame\", \"reset\"]\nseed = [5, 6]\n";

/// A sweep file over the tiny two-task run in `dir`.
fn sweep_file(dir: &Path, grid: &str) -> PathBuf {
    std::fs::write(dir.join("base.toml"), TINY_TWO_TASKS).unwrap();
    let path = dir.join("sweep.toml");
    std::fs::write(&path, grid).unwrap();
    path
}

fn manifest(out: &Path) -> serde_json::Value {
    common::json(out.join("sweep.json"))
}

fn statuses(out: &Path) -> Vec<String> {
    match std::fs::read_to_string(out.join("sweep.json")) {
        Ok(text) => serde_json::from_str::<serde_json::Value>(&text).map_or(Vec::new(), |m| {
            m["cells"].as_array().unwrap().iter().map(|c| c["status"].as_str().unwrap().to_string()).collect()
        }),
        Err(_) => Vec::new(),
    }
}

fn wait_for(what: &str, limit: Duration, mut done: impl FnMut() -> bool) {
    let t = Instant::now();
    while !done() {
        assert!(t.elapsed() < limit, "{what} did not happen in {limit:?}");
        std::thread::sleep(Duration::from_millis(20));
    }
}

/// The pids (with their parents) of the processes whose command line holds `needle`.
fn processes_with(needle: &str) -> Vec<(u32, u32)> {
    let mut out = Vec::new();
    for e in std::fs::read_dir("/proc").unwrap().flatten() {
        let Ok(pid) = e.file_name().to_string_lossy().parse::<u32>() else { continue };
        let Ok(cmd) = std::fs::read(e.path().join("cmdline")) else { continue };
        if !String::from_utf8_lossy(&cmd).contains(needle) {
            continue;
        }
        let stat = std::fs::read_to_string(e.path().join("stat")).unwrap_or_default();
        // `pid (comm) state ppid ...`: the fields after the last ')'.
        let ppid = stat.rsplit(')').next().and_then(|rest| rest.split_whitespace().nth(1)).and_then(|p| p.parse().ok()).unwrap_or(0);
        out.push((pid, ppid));
    }
    out
}

/// The `fame run` processes of cells below `out`.
fn cell_runs(out: &Path) -> Vec<(u32, u32)> {
    processes_with(&format!("{}/", out.display())).into_iter().filter(|&(pid, _)| {
        std::fs::read(format!("/proc/{pid}/cmdline")).is_ok_and(|c| c.split(|&b| b == 0).nth(1) == Some(b"run"))
    }).collect()
}

fn kill(pid: u32) {
    Command::new("kill").args(["-9", &pid.to_string()]).status().unwrap();
}

/// Each cell's run equals `fame run` of the cell's config by hand.
fn assert_cells_equal_runs_by_hand(out: &Path, hand: &Path) {
    for cell in manifest(out)["cells"].as_array().unwrap() {
        let name = cell["name"].as_str().unwrap();
        assert_eq!(cell["status"], "complete", "{name}");
        let by_hand = hand.join(name);
        let config = out.join("configs").join(format!("{name}.toml"));
        let r = fame(&["run", config.to_str().unwrap(), "--out", by_hand.to_str().unwrap()]);
        assert!(r.status.success(), "{}", text(&r));
        assert!(outcome(&RunDir::new(out.join(name))) == outcome(&RunDir::new(&by_hand)), "cell {name} differs from its run by hand");
    }
}

#[test]
fn a_sweep_killed_midway_continues_and_equals_its_runs_by_hand() {
    let dir = tempfile::tempdir().unwrap();
    let sweep = sweep_file(dir.path(), SWEEP);
    let out = dir.path().join("out");
    let args = ["sweep", sweep.to_str().unwrap(), "--out", out.to_str().unwrap(), "--cpus", "2"];
    // Killed as soon as one cell is complete.
    let mut child = common::spawn(&args);
    wait_for("a complete cell", Duration::from_secs(300), || statuses(&out).iter().any(|s| s == "complete"));
    child.kill().unwrap();
    child.wait().unwrap();
    // The driver, Ray and the cells' runs go with it.
    wait_for("the end of the killed sweep's runs", Duration::from_secs(60), || cell_runs(&out).is_empty());
    // Complete are the cells whose runs say so (a run may have ended after the sweep's last record).
    let first: Vec<String> = manifest(&out)["cells"]
        .as_array()
        .unwrap()
        .iter()
        .map(|c| c["name"].as_str().unwrap().to_string())
        .filter(|n| out.join(n).join("manifest.json").exists() && common::json(out.join(n).join("manifest.json"))["status"] == "complete")
        .collect();
    assert!(!first.is_empty());
    let stamp = |name: &str| std::fs::metadata(out.join(name).join("manifest.json")).unwrap().modified().unwrap();
    let before: Vec<_> = first.iter().map(|n| stamp(n)).collect();

    let r = fame(&args);
    assert!(r.status.success(), "{}", text(&r));
    assert!(text(&r).contains(&format!("4 of 4 cells complete ({} already before)", first.len())), "{}", text(&r));
    assert_eq!(first.iter().map(|n| stamp(n)).collect::<Vec<_>>(), before, "a complete cell ran again");
    let m = manifest(&out);
    assert_eq!(m["cells"].as_array().unwrap().len(), 4);
    for cell in m["cells"].as_array().unwrap() {
        assert!(cell["versions"]["fame"].is_string() && cell["config_hash"].is_string(), "{cell}");
    }
    assert!(out.join("method=reset,seed=6/manifest.json").exists() && out.join("configs/method=fame,seed=5.toml").exists());
    assert_cells_equal_runs_by_hand(&out, &dir.path().join("hand"));

    // Again: nothing to do. A changed grid is refused.
    let r = fame(&args);
    assert!(r.status.success() && text(&r).contains("(4 already before)"), "{}", text(&r));
    std::fs::write(&sweep, SWEEP.replace("[5, 6]", "[5, 7]")).unwrap();
    let r = fame(&args);
    assert!(!r.status.success() && text(&r).contains("another grid or base config"), "{}", text(&r));

    // The metrics of the sweep: every cell, FAME's against the Reset cell of its seed.
    let r = fame(&["metrics", out.to_str().unwrap(), "--format", "json"]);
    assert!(r.status.success(), "{}", text(&r));
    let json: serde_json::Value = serde_json::from_slice(&r.stdout).unwrap();
    let runs = json["runs"].as_array().unwrap();
    assert_eq!(runs.len(), 4);
    for run in runs {
        let paired = run["forward_transfer_per_task"].as_array().unwrap().iter().any(|v| !v.is_null());
        assert_eq!(paired, run["method"] == "fame", "{}: FT only against its Reset cell", run["run"]);
    }
    assert_eq!(json["methods"].as_array().unwrap().len(), 2);
    // `--learner meta`: the Reset cells have none, so they are left out and said to be.
    let r = fame(&["metrics", out.to_str().unwrap(), "--format", "json", "--learner", "meta"]);
    assert!(r.status.success() && text(&r).contains("left out 2 runs without a meta learner"), "{}", text(&r));
    let json: serde_json::Value = serde_json::from_slice(&r.stdout).unwrap();
    assert!(json["runs"].as_array().unwrap().iter().all(|r| r["method"] == "fame" && r["learner"] == "meta"), "{json}");
    let report = dir.path().join("report");
    let r = fame(&["report", out.to_str().unwrap(), "--out", report.to_str().unwrap()]);
    assert!(r.status.success(), "{}", text(&r));
    let md = std::fs::read_to_string(report.join("report.md")).unwrap();
    assert!(md.contains("method=fame,seed=5 | fame | 5 | meta |") && md.contains("## Per method"), "{md}");
    // Every figure of the sweep is drawn, one line per method over its two seeds, FAME's warm-ups among them.
    let figures: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(report.join("figures.json")).unwrap()).unwrap();
    for name in [
        "learning_curves",
        "average_performance",
        "average_performance_all_tasks",
        "past_tasks_performance",
        "warmup_choices",
        "interval_estimates",
        "probability_of_improvement",
        "performance_profile",
    ] {
        assert!(report.join(format!("{name}.png")).exists() && report.join(format!("{name}.svg")).exists(), "{name}");
        assert!(figures["figures"][name]["chart"].is_object(), "{name} in figures.json");
    }
    let lines: Vec<&str> = figures["figures"]["learning_curves"]["chart"]["series"].as_array().unwrap().iter().map(|s| s["name"].as_str().unwrap()).collect();
    assert_eq!(lines, ["fame (2 runs)", "reset (2 runs)"]);
}

#[test]
fn a_cell_whose_worker_dies_is_retried_and_resumes() {
    let dir = tempfile::tempdir().unwrap();
    let sweep = sweep_file(dir.path(), "name = \"w\"\nbase = \"base.toml\"\n[grid]\nseed = [5]\nsteps_per_task = [3000]\n[resources]\nretries = 1\n");
    let out = dir.path().join("out");
    let child = Command::new(env!("CARGO_BIN_EXE_fame"))
        .args(["sweep", sweep.to_str().unwrap(), "--out", out.to_str().unwrap(), "--cpus", "1"])
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    // While task 1 trains, the Ray worker running the cell is killed (its `fame run` dies with it).
    let cell = out.join("seed=5,steps_per_task=3000");
    wait_for("task 1 of the cell", Duration::from_secs(300), || cell.join("warmup/task=01.json").exists());
    let runs = cell_runs(&out);
    assert_eq!(runs.len(), 1, "{runs:?}");
    kill(runs[0].1);
    let r = child.wait_with_output().unwrap();
    assert!(r.status.success(), "{}", text(&r));
    let m = fame_storage::Manifest::load(&RunDir::new(&cell)).unwrap();
    assert_eq!(m.status, fame_storage::Status::Complete);
    assert_cells_equal_runs_by_hand(&out, &dir.path().join("hand"));
}

/// A cluster of two Ray nodes on this machine (`ray start --head`, then `ray start --address`) runs the
/// sweep across both; the second node killed while it runs a cell loses nothing: the cell is retried on the
/// head node and resumes.
#[test]
fn a_sweep_runs_on_a_two_node_cluster_and_survives_the_loss_of_a_node() {
    let dir = tempfile::tempdir().unwrap();
    let sweep = sweep_file(dir.path(), "name = \"c\"\nbase = \"base.toml\"\n[grid]\nmethod = [\"fame\", \"reset\"]\nsteps_per_task = [3000]\n");
    let out = dir.path().join("out");
    let ray = Path::new(&common::python()).with_file_name("ray");
    // Its own temporary directory, so the test finds (and stops) its cluster's processes alone.
    let temp = format!("/tmp/fame-ray-{}", std::process::id());
    let port = (6400 + std::process::id() % 1000).to_string();
    let address = format!("127.0.0.1:{port}");
    struct Stop(String);
    impl Drop for Stop {
        fn drop(&mut self) {
            for (pid, _) in processes_with(&self.0) {
                kill(pid);
            }
            std::fs::remove_dir_all(&self.0).ok();
        }
    }
    let _stop = Stop(temp.clone());
    let start = |args: &[&str]| {
        let r = Command::new(&ray).arg("start").args(args).args(["--num-cpus", "1", "--disable-usage-stats", "--temp-dir", &temp]).output().unwrap();
        assert!(r.status.success(), "ray start {args:?}: {}", text(&r));
    };
    start(&["--head", "--port", &port, "--node-ip-address", "127.0.0.1", "--include-dashboard", "false"]);
    start(&["--address", &address, "--node-ip-address", "127.0.0.1"]);
    let child = Command::new(env!("CARGO_BIN_EXE_fame"))
        .args(["sweep", sweep.to_str().unwrap(), "--out", out.to_str().unwrap(), "--address", &address])
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    // Both cells run at once, one per node; then the node that is not the head goes.
    wait_for("a cell on each node", Duration::from_secs(300), || cell_runs(&out).len() == 2);
    let raylets: Vec<u32> = processes_with(&temp).into_iter().map(|p| p.0).filter(|pid| {
        std::fs::read(format!("/proc/{pid}/cmdline")).is_ok_and(|c| {
            let c = String::from_utf8_lossy(&c).into_owned();
            c.contains("raylet") && c.contains("--static_resource_list") && !c.contains("__internal_head__")
        })
    }).collect();
    assert_eq!(raylets.len(), 1, "the second node's raylet");
    kill(raylets[0]);
    let r = child.wait_with_output().unwrap();
    assert!(r.status.success(), "{}", text(&r));
    assert!(text(&r).contains("2 node(s)"), "{}", text(&r));
    assert_cells_equal_runs_by_hand(&out, &dir.path().join("hand"));
}
