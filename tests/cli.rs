//! End-to-end tests of the `fame` program: rollouts into a run directory and into one file, MCAP export,
//! inspection, and clear errors for bad input.

use std::path::Path;
mod common;

use common::{fame, text};
use fame_storage::{batches, BatchRows, EpisodeRow, Manifest, RunDir, Status, StepRow, Table, Value};

fn steps_of(run: &RunDir) -> Vec<(u64, u64, u32, Vec<u8>, i64, f32, bool, bool)> {
    let mut out = Vec::new();
    for b in batches(run, Table::Steps).unwrap() {
        let b = b.unwrap();
        for r in BatchRows::new(Table::Steps, &b).unwrap().iter::<StepRow>() {
            let r = r.unwrap();
            let Value::Bytes(obs) = r.observation else { panic!("MinAtar observations are bytes") };
            let fame_storage::Action::Discrete(a) = r.action else { panic!("discrete actions") };
            out.push((r.index, r.episode_index, r.frame_index, obs.to_vec(), a, r.reward, r.terminated, r.truncated));
        }
    }
    out
}

#[test]
fn rollout_writes_a_complete_run_directory() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("run");
    let o = fame(&["rollout", "--env", "minatar/breakout", "--seed", "3", "--steps", "3000", "--out", out.to_str().unwrap()]);
    assert!(o.status.success(), "{}", text(&o));
    let run = RunDir::new(&out);
    let m = Manifest::load(&run).unwrap();
    assert_eq!(m.status, Status::Complete);
    assert_eq!(m.sequence[0].steps_done, 3000);
    let steps = steps_of(&run);
    assert_eq!(steps.len(), 3000);
    // Consistent indices: frames restart after every episode end, the last step closes an episode.
    for w in steps.windows(2) {
        let (a, b) = (&w[0], &w[1]);
        assert_eq!(b.0, a.0 + 1);
        if a.6 || a.7 {
            assert_eq!((b.1, b.2), (a.1 + 1, 0));
        } else {
            assert_eq!((b.1, b.2), (a.1, a.2 + 1));
        }
    }
    assert!(steps.last().unwrap().6 || steps.last().unwrap().7);
    assert!(steps.iter().all(|s| s.3.len() == 400 && s.3.iter().all(|&v| v <= 1)));
    // Episodes add up to the steps.
    let mut lengths = 0u64;
    let mut returns = 0.0;
    for b in batches(&run, Table::Episodes).unwrap() {
        let b = b.unwrap();
        for e in BatchRows::new(Table::Episodes, &b).unwrap().iter::<EpisodeRow>() {
            let e = e.unwrap();
            lengths += e.length as u64;
            returns += e.episode_return;
        }
    }
    assert_eq!(lengths, 3000);
    assert_eq!(returns, steps.iter().map(|s| s.5 as f64).sum::<f64>());

    // The same seed gives the same run.
    let again = dir.path().join("again");
    assert!(fame(&["rollout", "--env", "minatar/breakout", "--seed", "3", "--steps", "3000", "--out", again.to_str().unwrap()]).status.success());
    assert_eq!(steps_of(&RunDir::new(&again)), steps);

    let o = fame(&["mcap", out.to_str().unwrap()]);
    assert!(o.status.success() && text(&o).contains("3000 steps"), "{}", text(&o));
    let bag = fame_storage::mcap::read(&run.mcap_dir()).unwrap();
    assert_eq!(bag.steps.iter().map(|b| b.num_rows()).sum::<usize>(), 3000);

    let o = fame(&["inspect", out.to_str().unwrap()]);
    assert!(o.status.success(), "{}", text(&o));
    assert!(text(&o).contains("steps") && text(&o).contains("3000 rows"), "{}", text(&o));

    // A run directory is never overwritten.
    let o = fame(&["rollout", "--env", "minatar/breakout", "--steps", "10", "--out", out.to_str().unwrap()]);
    assert!(!o.status.success() && text(&o).contains("already holds a run"), "{}", text(&o));
}

#[test]
fn rollout_plays_an_actions_file_into_one_parquet_file() {
    let dir = tempfile::tempdir().unwrap();
    let actions = dir.path().join("actions.txt");
    std::fs::write(&actions, "0\n1\n2\n1\n0\n".repeat(40)).unwrap();
    let file = dir.path().join("steps.parquet");
    let o = fame(&[
        "rollout", "--env", "minatar/freeway", "--steps", "200", "--actions", actions.to_str().unwrap(), "--out",
        file.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", text(&o));
    let (_, reader) = {
        let p = fame_storage::reader::open_part(&file, Table::Steps, None).unwrap();
        (p.spaces, p.reader)
    };
    let mut played = Vec::new();
    for b in reader {
        let b = b.unwrap();
        let col = b.column_by_name("action").unwrap();
        let a = col.as_any().downcast_ref::<arrow_array::Int64Array>().unwrap();
        played.extend(a.values().iter().copied());
    }
    let expected: Vec<i64> = [0, 1, 2, 1, 0].repeat(40);
    assert_eq!(played, expected);
}

#[test]
fn rollout_of_a_metaworld_task_through_the_bridge() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("mw");
    let o = fame(&["rollout", "--env", "metaworld/reach", "--seed", "1", "--steps", "400", "--out", out.to_str().unwrap()]);
    assert!(o.status.success(), "{}", text(&o));
    let run = RunDir::new(&out);
    let mut episodes = Vec::new();
    for b in batches(&run, Table::Episodes).unwrap() {
        let b = b.unwrap();
        for e in BatchRows::new(Table::Episodes, &b).unwrap().iter::<EpisodeRow>() {
            let e = e.unwrap();
            let Value::Floats(f) = e.final_observation else { panic!("Meta-World observations are floats") };
            assert_eq!(f.len(), 39);
            episodes.push((e.length, e.truncated, e.success.is_some()));
        }
    }
    // 200-step episodes, truncated, with success defined.
    assert_eq!(episodes, vec![(200, true, true), (200, true, true)]);
}

#[test]
fn bad_input_gives_clear_errors() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("x");
    let o = fame(&["rollout", "--env", "minatar/pong", "--steps", "10", "--out", out.to_str().unwrap()]);
    assert_eq!(o.status.code(), Some(1));
    assert!(text(&o).contains("unknown environment id `minatar/pong`") && !text(&o).contains("panicked"), "{}", text(&o));

    let actions = dir.path().join("bad.txt");
    std::fs::write(&actions, "1\n2\nleft\n").unwrap();
    let o = fame(&["rollout", "--env", "minatar/breakout", "--steps", "3", "--actions", actions.to_str().unwrap(), "--out", out.to_str().unwrap()]);
    assert_eq!(o.status.code(), Some(1));
    assert!(text(&o).contains("bad.txt:3") && text(&o).contains("`left` is not an action"), "{}", text(&o));

    let o = fame(&["inspect", dir.path().to_str().unwrap()]);
    assert_eq!(o.status.code(), Some(1));
    assert!(text(&o).contains("manifest.json") && text(&o).contains("missing"), "{}", text(&o));
    assert!(!Path::new(&out).join("manifest.json").exists());

    // A replay the machine cannot hold is refused with its bytes before anything is allocated or written
    // (it aborted the process: "memory allocation of ... bytes failed").
    let config = dir.path().join("huge.toml");
    std::fs::write(&config, "sequence = [\"minatar/breakout\"]\nsteps_per_task = 10000\n[learner]\nreplay_capacity = 1000000000\n").unwrap();
    let huge = dir.path().join("huge");
    let o = fame(&["run", config.to_str().unwrap(), "--out", huge.to_str().unwrap()]);
    assert_eq!(o.status.code(), Some(1), "{}", text(&o));
    assert!(text(&o).contains("learner.replay_capacity") && text(&o).contains("bytes available"), "{}", text(&o));
    assert!(!huge.join("manifest.json").exists());

    // A local Ray of no CPUs would run nothing, forever.
    let o = fame(&["sweep", "none.toml", "--cpus", "0"]);
    assert_eq!(o.status.code(), Some(2));
    assert!(text(&o).contains("--cpus") && text(&o).contains("zero"), "{}", text(&o));
}

#[test]
fn sequences_lists_the_papers_sequences() {
    let o = fame(&["sequences"]);
    assert!(o.status.success(), "{}", text(&o));
    for name in ["minatar-1", "minatar-10", "metaworld-3", "cw10", "ale-spaceinvaders", "ale-freeway"] {
        assert!(text(&o).contains(name), "{}", text(&o));
    }
    let o = fame(&["sequences", "ale-freeway"]);
    let ids: Vec<String> = String::from_utf8_lossy(&o.stdout).lines().map(String::from).collect();
    assert_eq!(ids.len(), 7);
    assert!(ids[3].starts_with("ale/Freeway") && ids[3].contains("mode=3"), "{ids:?}");
    let o = fame(&["sequences", "nope"]);
    assert_eq!(o.status.code(), Some(1));
    assert!(text(&o).contains("nope") && text(&o).contains("cw10"), "{}", text(&o));
}

/// A failure's last line says what it was (README.md, "Errors"), so scripts and the Python package need not
/// read the message: `fame-error: config` a bad setting, `not-found` nothing there, `refused` refused to
/// protect data, `damaged` a damaged file; the exit status stays 1.
#[test]
fn failures_say_what_they_were_on_their_last_line() {
    let dir = tempfile::tempdir().unwrap();
    let kind = |args: &[&str]| {
        let r = fame(args);
        assert_eq!(r.status.code(), Some(1), "{}", text(&r));
        let err = String::from_utf8_lossy(&r.stderr).into_owned();
        let last = err.lines().last().unwrap_or("").to_string();
        (last, err)
    };
    let s = |p: &Path| p.to_str().unwrap().to_string();
    let bad = dir.path().join("bad.toml");
    std::fs::write(&bad, "sequence = [\"minatar/breakout\"]\n[learner]\nlr = -1.0\n").unwrap();
    let (k, t) = kind(&["run", &s(&bad), "--out", &s(&dir.path().join("never"))]);
    assert!(k == "fame-error: config" && t.contains("learner.lr"), "{t}");
    let (k, t) = kind(&["metrics", &s(&dir.path().join("nowhere"))]);
    assert!(k == "fame-error: not-found" && t.contains("manifest is missing"), "{t}");

    let run = dir.path().join("run");
    let r = fame(&["rollout", "--env", "minatar/breakout", "--steps", "50", "--out", &s(&run)]);
    assert!(r.status.success(), "{}", text(&r));
    let (k, t) = kind(&["metrics", &s(&run), "--variant", "nope"]);
    assert!(k == "fame-error: not-found" && t.contains("no such variant"), "{t}");
    {
        let _held = fame_storage::WriteLock::run(&RunDir::new(&run)).unwrap();
        let (k, t) = kind(&["mcap", &s(&run)]);
        assert!(k == "fame-error: refused" && t.contains("another fame job is writing here"), "{t}");
    }
    std::fs::write(run.join("manifest.json"), "{ not json").unwrap();
    let (k, t) = kind(&["inspect", &s(&run)]);
    assert!(k == "fame-error: damaged" && t.contains("manifest is malformed"), "{t}");
}
