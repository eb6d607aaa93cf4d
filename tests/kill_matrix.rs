//! The kill -9 matrix: every job that writes a run, killed at a point inside its work (a file it writes
//! partway appears) and run again, ends equal to the same job never stopped: `fame run` during warm-up,
//! integration and evaluation (training is in `tests/continual_run.rs`), and `fame curate`, `fame integrate`,
//! `fame export`, `fame eval` and `fame mcap` over a finished run. A job that finishes before its marker
//! appears (possible on a tiny run) is still compared; the test prints how many were really killed.

mod common;

use std::path::{Path, PathBuf};

use common::{copy_tree, eval_rows, fame, spawn_killed_at, text};
use fame_storage::{batches, BatchRows, Checkpoints, RunDir, StepRow, Table};

use common::TINY_TWO_TASKS as CONFIG;

fn s(p: &Path) -> &str {
    p.to_str().unwrap()
}

fn ok(args: &[&str]) {
    let out = fame(args);
    assert!(out.status.success(), "{args:?}: {}", text(&out));
}


/// `fame verify` finds every file of `run` as fame wrote it, whenever the job writing it was killed (issue
/// 29, class 3): a killed writer leaves its old files or its new ones, each matching its ledger.
fn verified(run: &Path) {
    let out = fame(&["verify", s(run)]);
    assert!(out.status.success(), "fame verify {}: {}", run.display(), text(&out));
}

/// Files below `dir` with their bytes, hidden ones (locks, records with times) left out; `skip` drops more
/// by name (files that hold times, such as records).
fn files(dir: &Path, skip: &[&str]) -> Vec<(PathBuf, Vec<u8>)> {
    let mut out = Vec::new();
    let mut stack = vec![dir.to_path_buf()];
    while let Some(d) = stack.pop() {
        for e in std::fs::read_dir(&d).unwrap() {
            let e = e.unwrap();
            let name = e.file_name().to_string_lossy().into_owned();
            if name.starts_with('.') || skip.contains(&name.as_str()) {
                continue;
            }
            if e.file_type().unwrap().is_dir() {
                stack.push(e.path());
            } else {
                out.push((e.path().strip_prefix(dir).unwrap().to_path_buf(), std::fs::read(e.path()).unwrap()));
            }
        }
    }
    out.sort();
    out
}

/// A run's outcome without times: steps, sorted evaluations, checkpoint tensors.
fn outcome(run: &Path) -> (Vec<(u64, String, i64, f32)>, Vec<(String, u16, u16, u32, f64, u32)>, Vec<(String, u16, Vec<(String, Vec<u8>)>)>) {
    let run = RunDir::new(run);
    let mut steps = Vec::new();
    for b in batches(&run, Table::Steps).unwrap() {
        let b = b.unwrap();
        for r in BatchRows::new(Table::Steps, &b).unwrap().iter::<StepRow>() {
            let r = r.unwrap();
            let fame_storage::Action::Discrete(a) = r.action else { panic!("discrete") };
            steps.push((r.index, r.learner.to_string(), a, r.reward));
        }
    }
    let evals = eval_rows(&run);
    let ckpts = Checkpoints::new(&run)
        .list()
        .unwrap()
        .into_iter()
        .map(|c| (c.card.role.clone(), c.card.task_position, c.load().unwrap().into_iter().map(|t| (t.name, t.data)).collect()))
        .collect();
    (steps, evals, ckpts)
}

#[test]
fn every_job_killed_and_run_again_equals_the_job_never_stopped() {
    let dir = tempfile::tempdir().unwrap();
    let config = dir.path().join("tiny.toml");
    std::fs::write(&config, CONFIG).unwrap();
    let whole = dir.path().join("whole");
    ok(&["run", s(&config), "--out", s(&whole)]);
    let mut killed = Vec::new();

    // `fame run`, killed at the start of task 1's warm-up, during the integration after task 1, and during
    // the evaluation after task 1; each resumed (task 1 of the shared tiny config).
    for (name, marker) in [
        ("warm-up", "evals/part-00000.parquet"),
        ("integration", "meta_buffer/after_task=01"),
        ("evaluation", "checkpoints/meta/task=01/card.json"),
    ] {
        let out = dir.path().join(format!("run-{name}"));
        if spawn_killed_at(&["run", s(&config), "--out", s(&out)], &out.join(marker)) {
            killed.push(name);
        }
        verified(&out);
        ok(&["run", s(&config), "--out", s(&out), "--resume"]);
        verified(&out);
        assert!(outcome(&whole) == outcome(&out), "run killed during {name}, resumed, differs from the whole run");
    }

    // The batch jobs over the finished run, each on a copy: clean, and killed then run again.
    type Job = (&'static str, Vec<&'static str>, &'static str, &'static str);
    let jobs: Vec<Job> = vec![
        ("curate", vec!["curate", "RUN", "--last-n", "200", "--variant", "v"], "variants/.v.new/meta_buffer", "variants/v"),
        ("integrate", vec!["integrate", "RUN", "--divergence", "q-l2", "--variant", "v"], "variants/.v.new/checkpoints/meta/task=00/card.json", "variants/v"),
        ("export", vec!["export", "RUN"], "checkpoints/fast/task=00/model.onnx", "checkpoints"),
        ("eval", vec!["eval", "RUN"], ".evals.new", "evals"),
        ("mcap", vec!["mcap", "RUN"], ".mcap.new", "mcap"),
    ];
    for (name, args, marker, result) in jobs {
        let clean = dir.path().join(format!("{name}-clean"));
        let again = dir.path().join(format!("{name}-killed"));
        copy_tree(&whole, &clean);
        copy_tree(&whole, &again);
        let with = |run: &Path| args.iter().map(|a| if *a == "RUN" { s(run).to_string() } else { a.to_string() }).collect::<Vec<_>>();
        let clean_args = with(&clean);
        ok(&clean_args.iter().map(String::as_str).collect::<Vec<_>>());
        let again_args = with(&again);
        let again_args: Vec<&str> = again_args.iter().map(String::as_str).collect();
        if spawn_killed_at(&again_args, &again.join(marker)) {
            killed.push(name);
        }
        verified(&again);
        ok(&again_args);
        verified(&again);
        // Records with times (variant.json, integration records, card times of re-saved checkpoints) aside,
        // the results are the same bytes; evaluations and checkpoints are compared as values too.
        // Checkpoint cards and integration records hold times: the variant's checkpoints are compared as
        // tensors (outcome) instead.
        let skip = ["variant.json", "curate.json", "metadata.yaml", "integration", "card.json", "model.safetensors"];
        assert!(files(&clean.join(result), &skip) == files(&again.join(result), &skip), "{name}: killed and run again differs from the clean job");
        assert!(outcome(&clean) == outcome(&again), "{name}: the run differs");
        if clean.join("variants/v").exists() {
            assert!(outcome(&clean.join("variants/v")) == outcome(&again.join("variants/v")), "{name}: the variant differs");
        }
        assert!(!again.join(".evals.new").exists() && !again.join("variants/.v.new").exists() && !again.join(".mcap.new").exists());
    }
    eprintln!("kill matrix: killed during {} of 8 jobs: {killed:?}", killed.len());
}
