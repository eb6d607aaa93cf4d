//! `fame dataset export`: a run as a Hugging Face dataset directory that `datasets.load_dataset` opens, a
//! Minari dataset and a LeRobot v3 dataset, each with the run's every value, kept to a phase or some tasks,
//! and written like every fame output (never into a run, never over what fame did not write); the Minari
//! import back; checkpoints' model cards.

mod common;

use common::{fame, python, text, tiny_run};

/// Loads the export at `dir` with Hugging Face `datasets` (offline, a cache of its own) and compares every
/// column of every split of both tables with the run's own Parquet parts read by pyarrow (byte observations
/// as numbers), keeping the rows of `phase` (or all). Prints the splits it checked.
const CHECK: &str = r#"
import glob, os, sys
import datasets, pyarrow as pa, pyarrow.compute as pc, pyarrow.parquet as pq
run, out, phase = sys.argv[1], sys.argv[2], sys.argv[3]
checked = []
for table in ["steps", "episodes"]:
    loaded = datasets.load_dataset(out, table)
    for split, ds in sorted(loaded.items()):
        k = int(split.split("_")[1])
        t = pa.concat_tables([pq.read_table(p) for p in sorted(glob.glob(f"{run}/{table}/task={k:02}/*.parquet"))])
        if phase != "all":
            t = t.filter(pc.equal(t.column("phase"), phase))
        assert ds.num_rows == t.num_rows > 0, (table, split, ds.num_rows, t.num_rows)
        assert ds.column_names == t.column_names, (ds.column_names, t.column_names)
        for name in t.column_names:
            want = t.column(name).to_pylist()
            got = ds[name]
            if want and isinstance(want[0], bytes):
                want = [list(v) for v in want]
            assert got == want, (table, split, name)
        checked.append(f"{table}/{split}")
print("checked", " ".join(checked))
"#;

fn check(run: &std::path::Path, out: &std::path::Path, phase: &str, cache: &std::path::Path) -> String {
    run_offline(&python(), &["-c", CHECK, run.to_str().unwrap(), out.to_str().unwrap(), phase], cache)
}

/// Runs `python ARGS` with the Hugging Face libraries offline and their cache under `cache`; asserts it
/// succeeded and returns what it printed.
fn run_offline(python: &str, args: &[&str], cache: &std::path::Path) -> String {
    let r = std::process::Command::new(python)
        .args(args)
        .env("HF_HOME", cache)
        .env("HF_DATASETS_OFFLINE", "1")
        .env("HF_HUB_OFFLINE", "1")
        .output()
        .expect("the Python runs");
    assert!(r.status.success(), "{}", text(&r));
    String::from_utf8_lossy(&r.stdout).into_owned()
}

#[test]
fn a_run_exports_as_a_hugging_face_dataset_with_every_value() {
    let dir = tempfile::tempdir().unwrap();
    let run = tiny_run(dir.path());
    let cache = dir.path().join("hf-cache");
    let s = |p: &std::path::Path| p.to_str().unwrap().to_string();

    // Everything: both tasks, both phases; every value as the run holds it.
    let all = dir.path().join("all");
    let r = fame(&["dataset", "export", &s(&run), "--format", "hf", "--out", &s(&all)]);
    assert!(r.status.success() && text(&r).contains("steps: task_00 900, task_01 900"), "{}", text(&r));
    let checked = check(&run, &all, "all", &cache);
    assert!(checked.contains("steps/task_00 steps/task_01 episodes/task_00 episodes/task_01"), "{checked}");
    let card = std::fs::read_to_string(all.join("README.md")).unwrap();
    for want in ["config_name: steps", "split: task_01", "path: data/steps/task_01/*.parquet", "`fame` method", "minatar/freeway", "| `observation` |"] {
        assert!(card.contains(want), "the card lacks {want:?}:\n{card}");
    }

    // The training phase of the second task alone (its warm-up steps left out).
    let train = dir.path().join("train");
    let r = fame(&["dataset", "export", &s(&run), "--format", "hf", "--out", &s(&train), "--tasks", "1", "--phase", "train"]);
    assert!(r.status.success() && text(&r).contains("steps: task_01 720"), "{}", text(&r));
    assert!(!train.join("data/steps/task_00").exists());
    assert!(check(&run, &train, "train", &cache).contains("steps/task_01 episodes/task_01"));

    // Again into its own export: replaced whole. Into a directory of other files, or into the run: refused.
    let r = fame(&["dataset", "export", &s(&run), "--format", "hf", "--out", &s(&train), "--tasks", "0"]);
    assert!(r.status.success(), "{}", text(&r));
    assert!(train.join("data/steps/task_00").exists() && !train.join("data/steps/task_01").exists());
    let foreign = dir.path().join("foreign");
    std::fs::create_dir(&foreign).unwrap();
    std::fs::write(foreign.join("notes.txt"), "mine").unwrap();
    let r = fame(&["dataset", "export", &s(&run), "--format", "hf", "--out", &s(&foreign)]);
    assert!(!r.status.success() && std::fs::read_to_string(foreign.join("notes.txt")).unwrap() == "mine", "{}", text(&r));
    for inside in [run.join("hf"), run.join("new").join("hf")] {
        let r = fame(&["dataset", "export", &s(&run), "--format", "hf", "--out", &s(&inside)]);
        assert!(!r.status.success() && text(&r).contains("outside the run") && !inside.exists(), "{}", text(&r));
        assert!(text(&r).ends_with("fame-error: refused\n"), "{}", text(&r));
    }
    assert!(!run.join("new").exists(), "nothing written into the run");
    let r = fame(&["dataset", "export", &s(&run), "--format", "hf", "--out", &s(&dir.path().join("x")), "--tasks", "7"]);
    assert!(!r.status.success() && text(&r).contains("--tasks 7"), "{}", text(&r));
}

/// Loads the Minari dataset `id` under `root` with minari and compares every episode with the run's own
/// steps and episodes (pyarrow): observations (the final one included), actions, rewards, terminations,
/// truncations, the reset seed and the task in the episode's options.
const CHECK_MINARI: &str = r#"
import glob, os, sys
import numpy as np, pyarrow as pa, pyarrow.parquet as pq
run, root, id = sys.argv[1], sys.argv[2], sys.argv[3]
os.environ["MINARI_DATASETS_PATH"] = root
import minari
d = minari.load_dataset(id)
read = lambda t: pa.concat_tables([pq.read_table(p) for p in sorted(glob.glob(f"{run}/{t}/*/*.parquet"))])
steps, eps = read("steps").to_pylist(), read("episodes").to_pylist()
assert d.total_episodes == len(eps) and d.total_steps == len(steps), (d.total_episodes, len(eps), d.total_steps, len(steps))
by_episode = {}
for r in steps:
    by_episode.setdefault(r["episode_index"], []).append(r)
finals = {e["episode_index"]: e for e in eps}
meta = {m["id"]: m for m in d.storage.get_episode_metadata(d.episode_indices)}
for e in d.iterate_episodes():
    o = meta[e.id]["options"]
    rows = sorted(by_episode[o["fame_episode_index"]], key=lambda r: r["frame_index"])
    ep = finals[o["fame_episode_index"]]
    assert o["task_position"] == ep["task_position"] and meta[e.id].get("seed") == ep["reset_seed"], (o, ep)
    assert o["phase"] == ep["phase"] and o["learner"] == ep["learner"], (o, ep)
    obs = [np.frombuffer(r["observation"], dtype=np.uint8) for r in rows] + [np.frombuffer(ep["final_observation"], dtype=np.uint8)]
    assert np.array_equal(e.observations.reshape(len(obs), -1), np.stack(obs)), e.id
    assert e.actions.tolist() == [r["action"] for r in rows], e.id
    assert e.rewards.tolist() == [r["reward"] for r in rows], e.id
    assert e.terminations.tolist() == [r["terminated"] for r in rows] and e.truncations.tolist() == [r["truncated"] for r in rows], e.id
print("minari episodes", d.total_episodes, "steps", d.total_steps)
"#;

#[test]
fn a_run_exports_as_a_minari_dataset_that_minari_loads() {
    let dir = tempfile::tempdir().unwrap();
    let run = tiny_run(dir.path());
    let root = dir.path().join("minari");
    let r = fame(&["dataset", "export", run.to_str().unwrap(), "--format", "minari", "--out", root.to_str().unwrap()]);
    assert!(r.status.success() && text(&r).contains("fame/run-v0: episodes"), "{}", text(&r));
    let r = std::process::Command::new(python())
        .args(["-c", CHECK_MINARI, run.to_str().unwrap(), root.to_str().unwrap(), "fame/run-v0"])
        .output()
        .expect("the project's Python runs");
    assert!(r.status.success() && text(&r).contains("minari episodes"), "{}", text(&r));
    // Its own export is replaced whole (here by the warm-up episodes alone: task 0 has none); a bad data format
    // is refused before anything is written.
    let r = fame(&["dataset", "export", run.to_str().unwrap(), "--format", "minari", "--out", root.to_str().unwrap(), "--phase", "warmup"]);
    assert!(r.status.success() && text(&r).contains("steps 180"), "{}", text(&r));
    let r = fame(&["dataset", "export", run.to_str().unwrap(), "--format", "minari", "--out", dir.path().join("m2").to_str().unwrap(), "--data-format", "csv"]);
    assert!(!r.status.success() && text(&r).contains("--data-format csv") && !dir.path().join("m2").exists(), "{}", text(&r));
}

/// Runs tests/fixtures/check_lerobot.py on the LeRobot export `out` of `run` (its `files` checks with the
/// project's Python; and LeRobot's own `LeRobotDataset` with the Python FAME_LEROBOT_PYTHON names, where it is
/// set: scripts/test-lerobot.sh makes one). Returns what it printed.
fn check_lerobot(run: &std::path::Path, out: &std::path::Path, phase: &str, tasks: &str, cache: &std::path::Path) -> String {
    let script = concat!(env!("CARGO_MANIFEST_DIR"), "/tests/fixtures/check_lerobot.py");
    let lerobot = std::env::var("FAME_LEROBOT_PYTHON").ok();
    let (python, mode) = lerobot.map_or((python(), "files"), |p| (p, "lerobot"));
    let said = run_offline(&python, &[script, run.to_str().unwrap(), out.to_str().unwrap(), phase, tasks, mode], cache);
    match mode {
        "files" => eprintln!("{said}(LeRobotDataset itself not run: set FAME_LEROBOT_PYTHON, or scripts/test-lerobot.sh)"),
        _ => eprint!("{said}"),
    }
    said
}

#[test]
fn a_run_exports_as_a_lerobot_dataset_with_every_value() {
    let dir = tempfile::tempdir().unwrap();
    let run = tiny_run(dir.path());
    let cache = dir.path().join("hf-cache");
    let s = |p: &std::path::Path| p.to_str().unwrap().to_string();

    // Every step, in data files small enough to roll over files and chunk directories.
    let all = dir.path().join("lerobot");
    let r = fame(&["dataset", "export", &s(&run), "--format", "lerobot", "--out", &s(&all), "--file-mb", "0.02", "--chunk-size", "2"]);
    assert!(r.status.success() && text(&r).contains("lerobot: episodes 71, frames 1800"), "{}", text(&r));
    assert!(all.join("data/chunk-001/file-001.parquet").exists(), "rolled into a second chunk");
    assert!(check_lerobot(&run, &all, "all", "all", &cache).contains("71 episodes, 1800 frames"));
    let card = std::fs::read_to_string(all.join("README.md")).unwrap();
    for want in ["data_files: data/*/*.parquet", "LeRobotDataset(", "| `next.reward` | float32 | [1] |", "minatar/freeway"] {
        assert!(card.contains(want), "the card lacks {want:?}:\n{card}");
    }

    // One task's training phase, timestamps at 15 frames a second, replacing the export whole.
    let r = fame(&["dataset", "export", &s(&run), "--format", "lerobot", "--out", &s(&all), "--tasks", "1", "--phase", "train", "--fps", "15"]);
    assert!(r.status.success() && text(&r).contains("frames 720"), "{}", text(&r));
    assert!(!all.join("data/chunk-001").exists());
    assert!(check_lerobot(&run, &all, "train", "1", &cache).contains("720 frames"));
    let r = fame(&["dataset", "export", &s(&run), "--format", "lerobot", "--out", &s(&dir.path().join("bad")), "--fps", "0"]);
    assert!(!r.status.success() && text(&r).contains("must be positive") && !dir.path().join("bad").exists(), "{}", text(&r));

    // PPO's four CartPole environments interleave their episodes' steps in the run; each LeRobot episode
    // holds its own frames together, in order.
    let config = dir.path().join("cartpole.toml");
    std::fs::write(
        &config,
        "seed = 3\nmethod = \"reset\"\nsequence = [\"gym/CartPole-v1\", \"gym/CartPole-v0\"]\nsteps_per_task = 1024\n\
         [learner]\nalgo = \"ppo\"\npreset = \"cartpole\"\n[eval]\nepisodes = 1\nepisode_cap = 50\n",
    )
    .unwrap();
    let cartpole = dir.path().join("cartpole");
    let r = fame(&["run", &s(&config), "--out", &s(&cartpole)]);
    assert!(r.status.success(), "{}", text(&r));
    let out = dir.path().join("cartpole-lerobot");
    let r = fame(&["dataset", "export", &s(&cartpole), "--format", "lerobot", "--out", &s(&out)]);
    assert!(r.status.success() && text(&r).contains("frames 2048"), "{}", text(&r));
    assert!(check_lerobot(&cartpole, &out, "all", "all", &cache).contains("2048 frames"));
}

#[test]
fn checkpoints_travel_with_a_model_card() {
    let dir = tempfile::tempdir().unwrap();
    let run = tiny_run(dir.path());
    let r = fame(&["export", run.to_str().unwrap(), "--card"]);
    assert!(r.status.success() && text(&r).contains("model card"), "{}", text(&r));
    let card = std::fs::read_to_string(run.join("checkpoints/README.md")).unwrap();
    // Every checkpoint, its files, its ONNX input and outputs and its scores on both tasks, as the evals hold them.
    for want in [
        "## `fast/task=00`: the fast learner after task 0",
        "## `meta/task=01`: the meta learner after task 1",
        "`model.onnx`",
        "`model.safetensors`",
        "ONNX input `observation`: uint8 [batch, 10, 10, 7]",
        "ONNX output `greedy_action`",
        "mean evaluation return on tasks 0..2:",
        "minatar/freeway",
    ] {
        assert!(card.contains(want), "the model card lacks {want:?}:\n{card}");
    }
    let means = common::eval_rows(&fame_storage::RunDir::new(&run));
    let fast0: Vec<f64> = means.iter().filter(|e| e.0 == "fast" && e.1 == 0 && e.2 == 0).map(|e| e.4).collect();
    let mean = fast0.iter().sum::<f64>() / fast0.len() as f64;
    assert!(card.contains(&format!("tasks 0..2: {mean:.2}, ")), "fast/task=00's own-task mean {mean:.2}:\n{card}");
    // Its own card is replaced; a README.md someone else wrote is not.
    let r = fame(&["export", run.to_str().unwrap(), "--card"]);
    assert!(r.status.success(), "{}", text(&r));
    std::fs::write(run.join("checkpoints/README.md"), "my notes").unwrap();
    let r = fame(&["export", run.to_str().unwrap(), "--card"]);
    assert!(!r.status.success() && text(&r).contains("did not write"), "{}", text(&r));
    assert_eq!(std::fs::read_to_string(run.join("checkpoints/README.md")).unwrap(), "my notes");
}

/// Every row of a table of a run as text (the rows' Debug form), in storage order: two tables compare value
/// for value.
macro_rules! rows_of {
    ($run:expr, $table:expr, $row:ty) => {{
        let mut out = Vec::new();
        for b in fame_storage::batches($run, $table).unwrap() {
            let b = b.unwrap();
            for r in fame_storage::BatchRows::new($table, &b).unwrap().iter::<$row>() {
                out.push(format!("{:?}", r.unwrap()));
            }
        }
        out
    }};
}

/// `fame dataset import minari`: the run's Minari export read back is the run's steps and episodes, value for
/// value; `fame curate` and `fame integrate` over it (no fast checkpoints: the behaviour KL integration) give
/// the meta buffers and the meta learners the run made itself, tensor for tensor.
#[test]
fn a_minari_export_imports_back_and_integrates_to_the_same_meta_learner() {
    use fame_storage::{Checkpoints, EpisodeRow, Learner, MetaRow, RunDir, StepRow, Table};
    let dir = tempfile::tempdir().unwrap();
    let run = tiny_run(dir.path());
    let root = dir.path().join("minari");
    let r = fame(&["dataset", "export", run.to_str().unwrap(), "--format", "minari", "--out", root.to_str().unwrap()]);
    assert!(r.status.success(), "{}", text(&r));
    let imported = dir.path().join("imported");
    let config = dir.path().join("tiny.toml");
    let args = ["dataset", "import", "minari", "fame/run-v0", "--datasets-path", root.to_str().unwrap(), "--config", config.to_str().unwrap()];
    let r = fame(&[&args[..], &["--out", imported.to_str().unwrap()]].concat());
    assert!(r.status.success() && text(&r).contains("2 tasks"), "{}", text(&r));
    let (a, b) = (RunDir::new(&run), RunDir::new(&imported));
    let steps = rows_of!(&a, Table::Steps, StepRow);
    assert!(!steps.is_empty());
    assert_eq!(rows_of!(&b, Table::Steps, StepRow), steps, "the imported steps");
    assert_eq!(rows_of!(&b, Table::Episodes, EpisodeRow), rows_of!(&a, Table::Episodes, EpisodeRow), "the imported episodes");

    let r = fame(&["curate", imported.to_str().unwrap()]);
    assert!(r.status.success(), "{}", text(&r));
    assert_eq!(rows_of!(&b, Table::MetaBuffer, MetaRow), rows_of!(&a, Table::MetaBuffer, MetaRow), "the curated meta buffers");
    let r = fame(&["integrate", imported.to_str().unwrap(), "--divergence", "kl"]);
    assert!(r.status.success(), "{}", text(&r));
    for k in 0..2 {
        let load = |run: &RunDir| Checkpoints::new(run).get(Learner::Meta, k).unwrap().unwrap().load().unwrap();
        assert_eq!(load(&b), load(&a), "the meta learner after task {k}");
    }
    // An integration that needs the fast learner as a teacher has none to take in an imported run.
    let r = fame(&["integrate", imported.to_str().unwrap(), "--divergence", "q-l2", "--variant", "ql2"]);
    assert!(!r.status.success() && text(&r).contains("behaviour KL"), "{}", text(&r));
    // Into a directory that is not new or empty, nothing is written.
    let r = fame(&[&args[..], &["--out", run.to_str().unwrap()]].concat());
    assert!(!r.status.success(), "{}", text(&r));
    // Relative paths, as typed in a shell, both ways; and many small step batches, hand-overs and chunks
    // (an episode's steps split across batches), which must give the same steps.
    let here = |args: &[&str]| {
        std::process::Command::new(env!("CARGO_BIN_EXE_fame"))
            .current_dir(dir.path())
            .env("FAME_MINARI_FLUSH_STEPS", "37")
            .env("FAME_MINARI_CHUNK_STEPS", "150")
            .args(args)
            .output()
            .unwrap()
    };
    let r = here(&["dataset", "export", "run", "--format", "minari", "--out", "rel", "--dataset-id", "fame/rel-v0"]);
    assert!(r.status.success(), "{}", text(&r));
    let r = here(&["dataset", "import", "minari", "fame/rel-v0", "--datasets-path", "rel", "--config", "tiny.toml", "--out", "rel-run"]);
    assert!(r.status.success(), "{}", text(&r));
    assert_eq!(rows_of!(&RunDir::new(dir.path().join("rel-run")), Table::Steps, StepRow), steps);
    // An earlier import is replaced whole, as `--out` says; once something else has written into it (a
    // curated meta buffer), it is refused, naming what is not the import's.
    let r = here(&["dataset", "import", "minari", "fame/rel-v0", "--datasets-path", "rel", "--config", "tiny.toml", "--out", "rel-run"]);
    assert!(r.status.success(), "{}", text(&r));
    assert_eq!(rows_of!(&RunDir::new(dir.path().join("rel-run")), Table::Steps, StepRow), steps);
    let r = here(&["curate", "rel-run"]);
    assert!(r.status.success(), "{}", text(&r));
    let r = here(&["dataset", "import", "minari", "fame/rel-v0", "--datasets-path", "rel", "--config", "tiny.toml", "--out", "rel-run"]);
    assert!(!r.status.success() && text(&r).contains("did not write here"), "{}", text(&r));
    // A run that `fame run` made is never an import's output.
    assert!(text(&fame(&[&args[..], &["--out", run.to_str().unwrap()]].concat())).contains("is a fame run directory"));
}

/// Someone else's data: a Minari dataset of random CartPole play made with Minari alone (no fame) imports
/// as the one task `gym/CartPole-v1`, its episodes' returns and lengths those of the dataset, and a PPO
/// config's meta learner is curated and integrated from it.
#[test]
fn a_foreign_minari_dataset_imports_and_integrates() {
    use fame_storage::{Checkpoints, EpisodeRow, Learner, Manifest, RunDir, Table};
    let dir = tempfile::tempdir().unwrap();
    let root = dir.path().join("minari");
    let make = r#"
import os, sys, json
os.environ["MINARI_DATASETS_PATH"] = sys.argv[1]
import gymnasium as gym, minari, numpy as np
from minari.data_collector.episode_buffer import EpisodeBuffer
env = gym.make("CartPole-v1")
env.action_space.seed(0)
buffers, episodes = [], []
for i in range(20):
    obs, _ = env.reset(seed=i)
    o, a, r, te, tr = [obs], [], [], [], []
    while not (te and (te[-1] or tr[-1])):
        act = env.action_space.sample()
        obs, rew, t, u, _ = env.step(act)
        o.append(obs); a.append(act); r.append(float(rew)); te.append(t); tr.append(u)
    buffers.append(EpisodeBuffer(id=i, seed=i, observations=np.array(o), actions=np.array(a), rewards=r, terminations=te, truncations=tr))
    episodes.append([len(r), sum(r)])
minari.create_dataset_from_buffers("cartpole/random-v0", buffers, env=env, algorithm_name="random", data_format="arrow")
print(json.dumps(episodes))
"#;
    let r = std::process::Command::new(python()).args(["-c", make, root.to_str().unwrap()]).output().unwrap();
    assert!(r.status.success(), "{}", text(&r));
    let made: Vec<(u32, f64)> = serde_json::from_str(String::from_utf8_lossy(&r.stdout).lines().last().unwrap()).unwrap();
    let config = dir.path().join("cartpole.toml");
    std::fs::write(
        &config,
        "sequence = [\"gym/CartPole-v1\"]\nsteps_per_task = 10000\n[learner]\nalgo = \"ppo\"\npreset = \"cartpole\"\n\
         [warmup]\nsteps = 40\nbc_steps = 0\n[meta]\nlast_n = 200\nepochs = 2\n[eval]\nepisodes = 2\nepisode_cap = 100\n",
    )
    .unwrap();
    let out = dir.path().join("imported");
    let r = fame(&["dataset", "import", "minari", "cartpole/random-v0", "--datasets-path", root.to_str().unwrap(), "--config", config.to_str().unwrap(), "--out", out.to_str().unwrap()]);
    assert!(r.status.success() && text(&r).contains("1 tasks (gym/CartPole-v1), 20 episodes"), "{}", text(&r));
    let run = RunDir::new(&out);
    let m = Manifest::load(&run).unwrap();
    assert_eq!(m.sequence[0].steps, made.iter().map(|e| e.0 as u64).sum::<u64>());
    let mut got = Vec::new();
    for b in fame_storage::batches(&run, Table::Episodes).unwrap() {
        let b = b.unwrap();
        for e in fame_storage::BatchRows::new(Table::Episodes, &b).unwrap().iter::<EpisodeRow>() {
            let e = e.unwrap();
            got.push((e.length, e.episode_return));
        }
    }
    assert_eq!(got, made);
    for job in [&["curate", out.to_str().unwrap()][..], &["integrate", out.to_str().unwrap(), "--divergence", "kl"][..]] {
        let r = fame(job);
        assert!(r.status.success(), "{job:?}: {}", text(&r));
    }
    assert!(Checkpoints::new(&run).get(Learner::Meta, 0).unwrap().is_some());
}

/// Issue 29, class 6: an imported dataset is held to its spaces and its episodes' structure, and a bad value
/// is refused naming the episode, the step and the field (Minari itself stores them without a word; the
/// damage showed only at `fame integrate`, or never).
#[test]
fn a_minari_import_refuses_values_outside_the_space_naming_episode_step_and_field() {
    let dir = tempfile::tempdir().unwrap();
    let root = dir.path().join("minari");
    let make = r#"
import os, sys
os.environ["MINARI_DATASETS_PATH"] = sys.argv[1]
import gymnasium as gym, minari, numpy as np
from minari.data_collector.episode_buffer import EpisodeBuffer
env = gym.make("CartPole-v1")
for case in ["action", "reward", "observation", "ends"]:
    buffers = []
    for i in range(3):
        obs, _ = env.reset(seed=i)
        o, a, r, te, tr = [obs], [], [], [], []
        while not (te and (te[-1] or tr[-1])):
            obs, rew, t, u, _ = env.step(0)
            o.append(obs); a.append(0); r.append(float(rew)); te.append(t); tr.append(u)
        if i == 1:
            if case == "action": a[2] = 5
            if case == "reward": r[2] = float("nan")
            if case == "observation": o[2] = np.array([100.0, 0, 0, 0], dtype=np.float32)
            if case == "ends": te[2] = True
        buffers.append(EpisodeBuffer(id=i, seed=i, observations=np.array(o), actions=np.array(a), rewards=r, terminations=te, truncations=tr))
    minari.create_dataset_from_buffers(f"cartpole/bad-{case}-v0", buffers, env=env, algorithm_name="random", data_format="arrow")
"#;
    let r = std::process::Command::new(python()).args(["-c", make, root.to_str().unwrap()]).output().unwrap();
    assert!(r.status.success(), "{}", text(&r));
    let config = dir.path().join("cartpole.toml");
    std::fs::write(&config, "sequence = [\"gym/CartPole-v1\"]\nsteps_per_task = 10000\n[learner]\nalgo = \"ppo\"\npreset = \"cartpole\"\n[warmup]\nsteps = 4\nbc_steps = 0\n[meta]\nlast_n = 10\n").unwrap();
    for (case, want) in [
        ("action", "episode 1 (task position 0), step 2, action: action 5 is outside 0..2"),
        ("reward", "episode 1 (task position 0), step 2, reward: NaN is not a finite number"),
        ("observation", "episode 1 (task position 0), step 2, observation: element 0 is 100"),
        ("ends", "episode 1 (task position 0), step 2, terminated/truncated: the episode ends here but has more steps"),
    ] {
        let out = dir.path().join(format!("imported-{case}"));
        let id = format!("cartpole/bad-{case}-v0");
        let args = ["dataset", "import", "minari", &id, "--datasets-path", root.to_str().unwrap(), "--config", config.to_str().unwrap(), "--out", out.to_str().unwrap()];
        let r = fame(&args);
        assert!(!r.status.success() && text(&r).contains(want), "{case}: {}", text(&r));
        assert!(!out.join("manifest.json").exists(), "{case}: nothing imported");
    }
}

/// The processes whose parent is `pid` (from /proc, Linux).
fn children_of(pid: u32) -> Vec<u32> {
    let mut out = Vec::new();
    for entry in std::fs::read_dir("/proc").unwrap().flatten() {
        let Ok(child) = entry.file_name().to_string_lossy().parse::<u32>() else { continue };
        let Ok(stat) = std::fs::read_to_string(entry.path().join("stat")) else { continue };
        // `pid (comm) state ppid ...`; comm may hold spaces, so read after its closing parenthesis.
        let fields: Vec<&str> = stat[stat.rfind(')').unwrap() + 2..].split(' ').collect();
        if fields[1].parse::<u32>().ok() == Some(pid) {
            out.push(child);
        }
    }
    out
}

/// Whether process `pid` still runs (a zombie has ended).
fn alive(pid: u32) -> bool {
    std::fs::read_to_string(format!("/proc/{pid}/stat")).is_ok_and(|s| !s[s.rfind(')').unwrap() + 2..].starts_with('Z'))
}

/// A `kill -9` of `fame dataset export --format minari` leaves no writer behind: its Python child (the
/// Minari writer) dies with it, and the next export into the same place succeeds over what it left.
#[cfg(target_os = "linux")]
#[test]
fn a_killed_minari_export_leaves_no_writer_and_the_next_export_succeeds() {
    let dir = tempfile::tempdir().unwrap();
    let run = tiny_run(dir.path());
    let root = dir.path().join("minari");
    let args = ["dataset", "export", run.to_str().unwrap(), "--format", "minari", "--out", root.to_str().unwrap()];
    let mut export = common::spawn(&args);
    let t = std::time::Instant::now();
    let writer = loop {
        if let Some(&pid) = children_of(export.id()).first() {
            break pid;
        }
        assert!(export.try_wait().unwrap().is_none(), "the export ended before its writer was seen");
        assert!(t.elapsed().as_secs() < 60, "no Python writer in a minute");
        std::thread::sleep(std::time::Duration::from_millis(5));
    };
    // Stopped first, so that it cannot die of its own next write into the closed pipe: only the kernel's
    // death signal ends it (a stopped process still takes SIGKILL).
    let signal = |sig: &str| std::process::Command::new("kill").args([sig, &writer.to_string()]).status().unwrap();
    assert!(signal("-STOP").success());
    export.kill().unwrap();
    export.wait().unwrap();
    let t = std::time::Instant::now();
    while alive(writer) {
        if t.elapsed().as_secs() >= 10 {
            signal("-KILL");
            panic!("the Minari writer {writer} outlived fame by 10 s");
        }
        std::thread::sleep(std::time::Duration::from_millis(20));
    }
    let r = fame(&args);
    assert!(r.status.success() && text(&r).contains("fame/run-v0: episodes"), "{}", text(&r));
}
