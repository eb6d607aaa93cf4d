//! The rows of the paper's MinAtar table are the methods the paper compared (docs/FIDELITY.md): LargeBuffer
//! and MultiHead start every task fresh, FAME's meta-won start is the previous fast learner, PT-DQN's
//! transient network starts fresh at every task; every earlier reading stays a named option, and a run
//! made before definitions 2 reads as what it was.

mod common;

use std::collections::BTreeMap;

use common::{fame, json, outcome, text};
use fame_storage::{Checkpoints, Learner, Manifest, RunDir};

/// Two short MinAtar tasks; the learner's learning rate set, so that LargeBuffer trains at it too.
const CONFIG: &str = r#"
seed = 3
sequence = ["minatar/breakout?obs=shared7", "minatar/space_invaders?obs=shared7"]
steps_per_task = 1200

[learner]
preset = "minatar"
learning_starts = 200
epsilon = 0.1
lr = 0.001
replay_capacity = 5000

[warmup]
steps = 150
bc_steps = 400

[meta]
last_n = 500
epochs = 3

[eval]
episodes = 3
episode_cap = 60
"#;

fn run(dir: &std::path::Path, name: &str, config: &str, method: &str) -> RunDir {
    let path = dir.join(format!("{name}.toml"));
    std::fs::write(&path, config).unwrap();
    let out = dir.join(name);
    let r = fame(&["run", path.to_str().unwrap(), "--method", method, "--out", out.to_str().unwrap()]);
    assert!(r.status.success(), "{name}: {}", text(&r));
    RunDir::new(out)
}

/// The tensors of a checkpoint (at a task's end, or its intermediate one after `step` steps).
fn tensors(run: &RunDir, role: Learner, k: u16, step: Option<u64>) -> BTreeMap<String, Vec<u8>> {
    Checkpoints::new(run).get_at(role, k, step).unwrap().unwrap().load().unwrap().into_iter().map(|t| (t.name, t.data)).collect()
}

/// LargeBuffer (the authors' `DQN_large_buffer.py`): a fresh network and Adam at every task and a replay
/// of one whole task; with a replay that never fills it is Reset step for step. The earlier reading
/// (previous weights, every task's transitions) is an option and is not.
#[test]
fn largebuffer_and_multihead_start_every_task_fresh() {
    let dir = tempfile::tempdir().unwrap();
    let reset = outcome(&run(dir.path(), "reset", CONFIG, "reset"));
    let large = run(dir.path(), "largebuffer", CONFIG, "largebuffer");
    let m = Manifest::load(&large).unwrap();
    assert_eq!(m.definitions, fame_storage::DEFINITIONS);
    assert_eq!(m.config["largebuffer"], serde_json::json!({ "start": "fresh", "replay": "one-task", "lr": 0.001 }));
    let o = outcome(&large);
    assert_eq!(o.steps, reset.steps, "LargeBuffer's task 1 acts as Reset's: the seed's fresh learner");
    assert_eq!(o.checkpoints, reset.checkpoints);
    let old = CONFIG.to_string() + "\n[largebuffer]\nstart = \"previous\"\nreplay = \"all-tasks\"\n";
    assert_ne!(outcome(&run(dir.path(), "largebuffer-old", &old, "largebuffer")).steps, reset.steps);

    // MultiHead (the authors' `DQN_multi_task.py`): the whole network re-created at every task; the
    // checkpoint holds its own task's head alone.
    let multi = run(dir.path(), "multihead", CONFIG, "multihead");
    assert_eq!(outcome(&multi).steps, reset.steps, "MultiHead's task 1 starts as Reset's");
    let t1 = tensors(&multi, Learner::Fast, 1, None);
    assert!(t1.contains_key("heads.1.weight") && !t1.contains_key("heads.0.weight"), "{:?}", t1.keys());
    let old = CONFIG.to_string() + "\n[multihead]\nstart = \"previous\"\n";
    let carried = run(dir.path(), "multihead-old", &old, "multihead");
    assert!(tensors(&carried, Learner::Fast, 1, None).contains_key("heads.0.weight"));
    assert_ne!(outcome(&carried).steps, reset.steps);
}

/// FAME's start after the warm-up, read off the intermediate checkpoint taken as training starts (the
/// learner the warm-up chose, before any update): the previous fast learner when fast or meta wins (the
/// appendix and the authors' code; BC towards the meta policy on top when meta wins), the fresh learner
/// when reset wins. Seeds are tried until a task was won by the meta learner.
#[test]
fn fames_meta_won_start_is_the_previous_fast_learner() {
    let dir = tempfile::tempdir().unwrap();
    // Three tasks: the warm-up at task 2 plays a meta learner integrated from two tasks.
    let config = CONFIG
        .replace("sequence = [", "sequence = [\"minatar/freeway?obs=shared7\", ")
        .replace("[eval]\n", "[eval]\ncheckpoint_every = 300\n");
    let mut met_meta = false;
    for seed in 0..8 {
        let r = run(dir.path(), &format!("fame-{seed}"), &config.replace("seed = 3", &format!("seed = {seed}")), "fame");
        for k in 1..3u16 {
            let choice = json(r.root().join(format!("warmup/task={k:02}.json")))["decision"]["choice"].as_str().unwrap().to_string();
            let start = tensors(&r, Learner::Fast, k, Some(300));
            let previous = tensors(&r, Learner::Fast, k - 1, None);
            match choice.as_str() {
                "fast" | "meta" => assert_eq!(start, previous, "seed {seed}, task {k}: {choice} won, the previous fast learner goes on"),
                _ => assert_ne!(start, previous, "seed {seed}, task {k}: reset won"),
            }
            met_meta |= choice == "meta";
        }
        if met_meta {
            break;
        }
    }
    assert!(met_meta, "no seed of 0..8 had the meta learner win a warm-up");
}

/// PT-DQN (FAME's `PT_DQN_half.py`, `--reset 1`): the permanent network goes on, the transient one starts
/// fresh at every task; `reset_transient = false` (Anand & Precup's code) carries both. Read off the
/// checkpoint after 100 steps of task 1, before T's first update and P's first consolidation.
#[test]
fn ptdqn_starts_the_transient_network_fresh() {
    let dir = tempfile::tempdir().unwrap();
    let config = CONFIG.replace("[eval]\n", "[eval]\ncheckpoint_every = 100\n") + "\n[ptdqn]\nconsolidate_every = 500\n";
    let part = |t: &BTreeMap<String, Vec<u8>>, prefix: &str| -> Vec<Vec<u8>> { t.iter().filter(|(n, _)| n.starts_with(prefix)).map(|(_, v)| v.clone()).collect() };
    for reset_transient in [true, false] {
        let cfg = config.clone() + &format!("reset_transient = {reset_transient}\n");
        let r = run(dir.path(), &format!("pt-{reset_transient}"), &cfg, "ptdqn");
        assert_eq!(Manifest::load(&r).unwrap().config["ptdqn"]["distillation"], "taken-action");
        let (end0, start1) = (tensors(&r, Learner::Fast, 0, None), tensors(&r, Learner::Fast, 1, Some(100)));
        assert_eq!(part(&start1, "permanent."), part(&end0, "permanent."), "P goes on");
        assert_eq!(part(&start1, "transient.") == part(&end0, "transient."), !reset_transient, "reset_transient = {reset_transient}");
    }
}

/// A run made before definitions 2 (its manifest names none) is read as what it was: its metrics load, and
/// `--resume` with today's defaults says which definitions it was made with.
#[test]
fn a_run_of_the_first_definitions_reads_as_it_was_made() {
    let dir = tempfile::tempdir().unwrap();
    let r = run(dir.path(), "multihead", CONFIG, "multihead");
    // Make it look as an older fame wrote it: no `definitions`, none of the options it did not have.
    let path = r.manifest_path();
    let mut m: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&path).unwrap()).unwrap();
    m.as_object_mut().unwrap().remove("definitions");
    m["config"].as_object_mut().unwrap().remove("multihead");
    for option in ["meta_start", "bc_scale", "candidates"] {
        m["config"]["warmup"].as_object_mut().unwrap().remove(option);
    }
    std::fs::write(&path, serde_json::to_string_pretty(&m).unwrap()).unwrap();
    assert_eq!(Manifest::load(&r).unwrap().definitions, 1);
    let metrics = fame(&["metrics", r.root().to_str().unwrap()]);
    assert!(metrics.status.success(), "{}", text(&metrics));
    let config = dir.path().join("multihead.toml");
    let resumed = fame(&["run", config.to_str().unwrap(), "--method", "multihead", "--out", r.root().to_str().unwrap(), "--resume"]);
    assert!(!resumed.status.success() && text(&resumed).contains("method definitions 1"), "{}", text(&resumed));
    // With the old readings named, it resumes (a complete run: nothing left to do).
    let legacy = CONFIG.replace("[warmup]\n", "[warmup]\nmeta_start = \"fresh\"\nbc_scale = \"lambda\"\ncandidates = \"all\"\n") + "\n[multihead]\nstart = \"previous\"\n";
    std::fs::write(&config, legacy).unwrap();
    let resumed = fame(&["run", config.to_str().unwrap(), "--method", "multihead", "--out", r.root().to_str().unwrap(), "--resume"]);
    assert!(resumed.status.success(), "{}", text(&resumed));
}
