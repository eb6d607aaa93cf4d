//! Nothing lost, ever: one test per way a command used to destroy or mix data that was not its own (issue
//! 15's numbered cases), each asserting the refusal, its message, and that the data is untouched. All
//! share one tiny finished FAME run (two MinAtar tasks), copied for every test that changes it.

mod common;

use std::path::{Path, PathBuf};
use std::sync::OnceLock;

use common::{copy_tree, eval_rows, fame, text};
use fame_storage::{Checkpoints, Learner, Manifest, RunDir};

use common::TINY_TWO_TASKS as CONFIG;

/// The shared finished run and the config it was made from (made once per test binary).
fn base() -> &'static (tempfile::TempDir, PathBuf, PathBuf) {
    static BASE: OnceLock<(tempfile::TempDir, PathBuf, PathBuf)> = OnceLock::new();
    BASE.get_or_init(|| {
        let dir = tempfile::tempdir().unwrap();
        let config = dir.path().join("tiny.toml");
        std::fs::write(&config, CONFIG).unwrap();
        let run = dir.path().join("run");
        let out = fame(&["run", s(&config), "--out", s(&run)]);
        assert!(out.status.success(), "{}", text(&out));
        (dir, config, run)
    })
}

fn s(p: &Path) -> &str {
    p.to_str().unwrap()
}

/// A private copy of the shared run in `into`.
fn copy_run(into: &Path) -> PathBuf {
    let to = into.join("run");
    copy_tree(&base().2, &to);
    to
}


/// Every file below `dir` with its bytes.
fn snapshot(dir: &Path) -> Vec<(PathBuf, Vec<u8>)> {
    let mut out = Vec::new();
    let mut stack = vec![dir.to_path_buf()];
    while let Some(d) = stack.pop() {
        for e in std::fs::read_dir(&d).unwrap() {
            let e = e.unwrap();
            if e.file_type().unwrap().is_dir() {
                stack.push(e.path());
            } else if e.file_name() != ".fame.lock" {
                out.push((e.path().strip_prefix(dir).unwrap().to_path_buf(), std::fs::read(e.path()).unwrap()));
            }
        }
    }
    out.sort();
    out
}

fn fails_with(args: &[&str], want: &str) -> String {
    let out = fame(args);
    let t = text(&out);
    assert!(!out.status.success(), "{args:?} succeeded: {t}");
    assert!(t.contains(want), "{args:?}: expected `{want}` in: {t}");
    assert!(!t.contains("panicked"), "{args:?} panicked: {t}");
    t
}

#[test]
fn case_1_mcap_out_never_removes_what_it_did_not_write() {
    let dir = tempfile::tempdir().unwrap();
    let run = copy_run(dir.path());
    let other = dir.path().join("other");
    copy_tree(&run, &other);
    let before = snapshot(dir.path());
    // The run itself, its parent folder, another run: all refused, nothing touched.
    fails_with(&["mcap", s(&run), "--out", s(&run)], "fame run directory");
    fails_with(&["mcap", s(&run), "--out", s(dir.path())], "did not write here");
    fails_with(&["mcap", s(&run), "--out", s(&other)], "fame run directory");
    assert_eq!(snapshot(dir.path()), before);
    // A new directory, then the same again: the command replaces its own output.
    let bag = dir.path().join("bag");
    for _ in 0..2 {
        let out = fame(&["mcap", s(&run), "--out", s(&bag)]);
        assert!(out.status.success(), "{}", text(&out));
    }
    assert!(bag.join("run.mcap").exists() && bag.join("metadata.yaml").exists());
    // A file a user put into it makes it no longer the command's own.
    std::fs::write(bag.join("notes.txt"), "mine").unwrap();
    fails_with(&["mcap", s(&run), "--out", s(&bag)], "notes.txt");
    assert_eq!(std::fs::read_to_string(bag.join("notes.txt")).unwrap(), "mine");
    // Into the run (its own mcap/), twice.
    for _ in 0..2 {
        let out = fame(&["mcap", s(&run)]);
        assert!(out.status.success(), "{}", text(&out));
    }
    assert!(run.join("mcap/run.mcap").exists() && run.join("manifest.json").exists());
}

#[test]
fn case_2_run_into_a_directory_without_manifest_deletes_nothing() {
    let dir = tempfile::tempdir().unwrap();
    let run = copy_run(dir.path());
    std::fs::remove_file(run.join("manifest.json")).unwrap();
    let before = snapshot(&run);
    fails_with(&["run", s(&base().1), "--out", s(&run)], "holds no fame run");
    assert_eq!(snapshot(&run), before, "every file is still there");
    // --resume of it says the manifest is missing.
    fails_with(&["run", s(&base().1), "--out", s(&run), "--resume"], "manifest is missing");
    assert_eq!(snapshot(&run), before);
    // An empty directory is fine.
    let empty = dir.path().join("empty");
    std::fs::create_dir(&empty).unwrap();
    let cfg = dir.path().join("one.toml");
    std::fs::write(&cfg, CONFIG.replace("steps_per_task = 900", "steps_per_task = 300\ntasks = 1")).unwrap();
    let out = fame(&["run", s(&cfg), "--out", s(&empty)]);
    assert!(out.status.success(), "{}", text(&out));
}

#[test]
fn case_3_rollout_never_overwrites_a_file() {
    let dir = tempfile::tempdir().unwrap();
    let run = copy_run(dir.path());
    let part = run.join("steps/task=00/part-00000.parquet");
    let before = std::fs::read(&part).unwrap();
    fails_with(&["rollout", "--env", "minatar/breakout", "--steps", "10", "--out", s(&part)], "exists already");
    assert_eq!(std::fs::read(&part).unwrap(), before);
    fails_with(&["rollout", "--env", "minatar/breakout", "--steps", "10", "--out", s(&run)], "already holds a run");
    let fresh = dir.path().join("fresh.parquet");
    let out = fame(&["rollout", "--env", "minatar/breakout", "--steps", "10", "--out", s(&fresh)]);
    assert!(out.status.success(), "{}", text(&out));
}

#[test]
fn case_4_metrics_variant_names_stay_inside_the_run() {
    let dir = tempfile::tempdir().unwrap();
    let run = copy_run(dir.path());
    let outside = dir.path().join("x");
    for v in [s(&outside).to_string(), "../../x".to_string(), "..".to_string(), ".hidden".to_string()] {
        fails_with(&["metrics", s(&run), "--variant", &v], "plain directory name");
    }
    assert!(!outside.exists() && !dir.path().join("x").join("metrics.json").exists());
    // Case 14: a variant that does not exist says so.
    fails_with(&["metrics", s(&run), "--variant", "nope"], "no such variant of the run");
}

#[test]
fn case_5_one_writer_per_run() {
    let dir = tempfile::tempdir().unwrap();
    let run = copy_run(dir.path());
    // Another process (this test) holds the run's lock: every writer is refused and named the holder.
    let lock = std::fs::OpenOptions::new().read(true).write(true).create(true).truncate(false).open(run.join(".fame.lock")).unwrap();
    lock.try_lock().unwrap();
    std::fs::write(run.join(".fame.lock"), "pid 4242 since now: fame run x\n").unwrap();
    let before = snapshot(&run);
    fails_with(&["run", s(&base().1), "--out", s(&run), "--resume"], "pid 4242");
    fails_with(&["integrate", s(&run), "--divergence", "q-l2", "--variant", "mix"], "pid 4242");
    fails_with(&["eval", s(&run)], "pid 4242");
    fails_with(&["export", s(&run)], "pid 4242");
    fails_with(&["metrics", s(&run), "--save"], "another fame job is writing");
    // Saved over several runs, one busy: all or none (it wrote the runs before the busy one).
    let free = dir.path().join("free");
    copy_tree(&run, &free);
    std::fs::remove_file(free.join(".fame.lock")).unwrap();
    let _ = std::fs::remove_file(free.join("metrics.json"));
    let t = fails_with(&["metrics", s(&free), s(&run), "--save"], "another fame job is writing");
    assert!(t.contains("before any file was written") && !free.join("metrics.json").exists(), "{t}");
    assert!(t.ends_with("fame-error: refused\n"), "the kind of what stopped it: {t}");
    // Reading takes no lock: plain `fame metrics` reads on beside the writer.
    let read = fame(&["metrics", s(&run)]);
    assert!(read.status.success(), "{}", text(&read));
    assert_eq!(snapshot(&run), before);
    drop(lock);
    // A variant being written: a second writer of the same variant is refused; the run itself may not
    // change meanwhile, but another variant may be written.
    let v = std::fs::OpenOptions::new().read(true).write(true).create(true).truncate(false).open(run.join("variants/.mix.lock")).unwrap();
    v.try_lock().unwrap();
    std::fs::write(run.join("variants/.mix.lock"), "pid 777 since now: fame integrate\n").unwrap();
    let shared = std::fs::File::open(run.join(".fame.lock")).unwrap();
    shared.try_lock_shared().unwrap();
    fails_with(&["integrate", s(&run), "--divergence", "kl", "--variant", "mix"], "pid 777");
    fails_with(&["export", s(&run)], "another fame job is writing");
    let out = fame(&["integrate", s(&run), "--divergence", "q-l2", "--variant", "other"]);
    assert!(out.status.success(), "{}", text(&out));
    drop((v, shared));
    // Locks die with their process: nothing is left to clear after a kill.
    let out = fame(&["integrate", s(&run), "--divergence", "kl", "--variant", "mix"]);
    assert!(out.status.success(), "{}", text(&out));
}

#[test]
fn case_6_a_killed_curate_leaves_no_partial_variant() {
    let dir = tempfile::tempdir().unwrap();
    let run = copy_run(dir.path());
    // A variant left by an earlier fame's killed curate (buffers, no curate.json) is refused, not used.
    copy_tree(&run.join("meta_buffer/after_task=00"), &run.join("variants/v/meta_buffer/after_task=00"));
    fails_with(&["integrate", s(&run), "--divergence", "kl", "--variant", "v"], "curate");
    // Curate into it now builds it whole and replaces it.
    let out = fame(&["curate", s(&run), "--last-n", "100", "--variant", "v"]);
    assert!(out.status.success(), "{}", text(&out));
    assert!(run.join("variants/v/curate.json").exists() && run.join("variants/v/meta_buffer/after_task=01").exists());
    let out = fame(&["integrate", s(&run), "--divergence", "kl", "--variant", "v"]);
    assert!(out.status.success() && text(&out).contains("200 samples from 2 tasks"), "{}", text(&out));
}

#[test]
fn case_7_a_killed_integrate_into_the_run_is_repaired_by_running_it_again() {
    let dir = tempfile::tempdir().unwrap();
    let cfg = dir.path().join("reset.toml");
    std::fs::write(&cfg, CONFIG.replace("seed = 5", "seed = 5\nmethod = \"reset\"")).unwrap();
    let run = dir.path().join("reset");
    let out = fame(&["run", s(&cfg), "--out", s(&run)]);
    assert!(out.status.success(), "{}", text(&out));
    let out = fame(&["curate", s(&run)]);
    assert!(out.status.success(), "{}", text(&out));
    let clean = dir.path().join("clean");
    copy_tree(&run, &clean);
    let out = fame(&["integrate", s(&clean), "--divergence", "kl"]);
    assert!(out.status.success(), "{}", text(&out));

    // Killed while it integrates: the run is as it was (the work was staged).
    let killed = common::spawn_killed_at(&["integrate", s(&run), "--divergence", "kl"], &run.join(".integrate.new/checkpoints/meta/task=00/card.json"));
    assert!(Checkpoints::new(&RunDir::new(&run)).get(Learner::Meta, 0).unwrap().is_none() || !killed);
    // Killed in the instant it moves its files in: the manifest lists them, the next run removes them.
    let mut m = Manifest::load(&RunDir::new(&clean)).unwrap();
    let half = dir.path().join("half");
    copy_tree(&clean, &half);
    m.artifacts.get_mut("integration").unwrap().status = fame_storage::Status::Running;
    m.save(&RunDir::new(&half)).unwrap();
    for target in [&run, &half] {
        let out = fame(&["integrate", s(target), "--divergence", "kl"]);
        assert!(out.status.success(), "{}", text(&out));
        let a = eval_rows(&RunDir::new(target));
        let b = eval_rows(&RunDir::new(&clean));
        assert_eq!(a, b, "{}: the same evaluations as an uninterrupted integration", target.display());
        let out = fame(&["metrics", s(target)]);
        assert!(out.status.success(), "{}", text(&out));
    }
}

#[test]
fn case_8_a_card_that_names_another_checkpoint_is_refused() {
    let dir = tempfile::tempdir().unwrap();
    let run = copy_run(dir.path());
    let card = run.join("checkpoints/fast/task=01/card.json");
    let text_before = std::fs::read_to_string(&card).unwrap();
    std::fs::write(&card, text_before.replace("\"role\": \"fast\"", "\"role\": \"meta\"")).unwrap();
    // Edited by hand, it no longer matches its digest (issue 29, class 3).
    fails_with(&["export", s(&run)], "card.json: changed since fame wrote it");
    // Another checkpoint's files, ledger and all, match their digests: the card says whose they are.
    for f in ["card.json", "model.safetensors", ".fame.sha256"] {
        std::fs::copy(run.join("checkpoints/fast/task=00").join(f), run.join("checkpoints/fast/task=01").join(f)).unwrap();
    }
    fails_with(&["export", s(&run)], "lies in fast/task=01");
    fails_with(&["eval", s(&run)], "lies in fast/task=01");
}

#[test]
fn case_9_parts_of_another_space_or_duplicated_are_refused() {
    let dir = tempfile::tempdir().unwrap();
    let run = copy_run(dir.path());
    let part = run.join("steps/task=00/part-00000.parquet");
    std::fs::copy(&part, run.join("steps/task=00/part-00001.parquet")).unwrap();
    fails_with(&["curate", s(&run), "--variant", "c"], "duplicated part");
    fails_with(&["mcap", s(&run)], "duplicated part");
    std::fs::remove_file(run.join("steps/task=00/part-00001.parquet")).unwrap();
    // A part of another observation space (breakout's own 4 channels, not the shared 7).
    let foreign = dir.path().join("foreign.parquet");
    let out = fame(&["rollout", "--env", "minatar/breakout", "--steps", "10", "--out", s(&foreign)]);
    assert!(out.status.success(), "{}", text(&out));
    std::fs::copy(&foreign, run.join("steps/task=01/part-00001.parquet")).unwrap();
    fails_with(&["mcap", s(&run)], "part-00001.parquet");
    fails_with(&["curate", s(&run), "--variant", "c"], "are not the run's");
}

#[test]
fn case_11_manifests_are_checked_before_a_job_acts_on_them() {
    let dir = tempfile::tempdir().unwrap();
    let run = copy_run(dir.path());
    let path = run.join("manifest.json");
    let good = std::fs::read_to_string(&path).unwrap();
    let evals_before = snapshot(&run.join("evals"));
    let mut v: serde_json::Value = serde_json::from_str(&good).unwrap();
    v["sequence"] = serde_json::json!([]);
    std::fs::write(&path, serde_json::to_string(&v).unwrap()).unwrap();
    fails_with(&["eval", s(&run)], "sequence is empty");
    let mut v: serde_json::Value = serde_json::from_str(&good).unwrap();
    v["method"] = serde_json::json!("packnot");
    std::fs::write(&path, serde_json::to_string(&v).unwrap()).unwrap();
    fails_with(&["eval", s(&run)], "packnot");
    assert_eq!(snapshot(&run.join("evals")), evals_before);
}

#[test]
fn case_12_no_write_goes_through_a_symbolic_link() {
    let dir = tempfile::tempdir().unwrap();
    let run = copy_run(dir.path());
    let outside = dir.path().join("outside.json");
    std::fs::write(&outside, "keep").unwrap();
    std::os::unix::fs::symlink(&outside, run.join("metrics.json")).unwrap();
    fails_with(&["metrics", s(&run), "--save"], "symbolic link");
    assert_eq!(std::fs::read_to_string(&outside).unwrap(), "keep");
    std::fs::remove_file(run.join("metrics.json")).unwrap();
    let elsewhere = dir.path().join("elsewhere");
    std::fs::create_dir_all(elsewhere.join("checkpoints/meta/task=00")).unwrap();
    std::fs::write(elsewhere.join("checkpoints/meta/task=00/keep.txt"), "keep").unwrap();
    std::fs::create_dir_all(run.join("variants")).unwrap();
    std::os::unix::fs::symlink(&elsewhere, run.join("variants/v")).unwrap();
    fails_with(&["integrate", s(&run), "--divergence", "q-l2", "--variant", "v"], "symbolic link");
    assert_eq!(std::fs::read_to_string(elsewhere.join("checkpoints/meta/task=00/keep.txt")).unwrap(), "keep");
}

#[test]
fn case_13_export_removes_the_temporaries_a_killed_export_left() {
    let dir = tempfile::tempdir().unwrap();
    let run = copy_run(dir.path());
    let stale = run.join("checkpoints/fast/task=00/.model.onnx.tmp-99999-0");
    std::fs::write(&stale, "half a model").unwrap();
    let out = fame(&["export", s(&run)]);
    assert!(out.status.success(), "{}", text(&out));
    assert!(!stale.exists());
}

#[test]
fn case_14_messages_say_what_to_do() {
    let dir = tempfile::tempdir().unwrap();
    let run = copy_run(dir.path());
    let t = fails_with(&["train", "--env", "minatar/breakout", "--steps", "100", "--out", s(&run)], "choose a new --out");
    assert!(!t.contains("--resume"), "{t}");
    fails_with(&["rollout", "--env", "minatar/breakout", "--steps", "0", "--out", s(&dir.path().join("r"))], "--steps 0");
    assert!(!dir.path().join("r").exists());
}

/// Issue 29, class 8: the commands that only read a run work on a read-only one (here a read-only bind
/// mount in a mount namespace of its own, `unshare -m`), writing nothing into it: `fame metrics` (which
/// took the run's write lock to write metrics.json; `--save` asks for that file), `fame inspect`,
/// `fame report --out` and `fame dataset export --out` elsewhere. Skipped, saying so, where the machine
/// allows no mount namespace.
#[cfg(target_os = "linux")]
#[test]
fn commands_that_only_read_work_on_a_read_only_run() {
    let dir = tempfile::tempdir().unwrap();
    let run = copy_run(dir.path());
    let ro = dir.path().join("ro");
    std::fs::create_dir(&ro).unwrap();
    let fame_bin = env!("CARGO_BIN_EXE_fame");
    let d = s(dir.path());
    let script = format!(
        "mount --bind -o ro '{run}' '{ro}' || exit 77
         touch '{ro}/probe' 2>/dev/null && exit 78
         set -e
         '{fame_bin}' metrics '{ro}' > '{d}/metrics.txt'
         '{fame_bin}' inspect '{ro}' > '{d}/inspect.txt'
         '{fame_bin}' report '{ro}' --out '{d}/report' > /dev/null
         '{fame_bin}' dataset export '{ro}' --format hf --out '{d}/hf' > /dev/null
         ! '{fame_bin}' metrics '{ro}' --save 2> '{d}/save.txt'",
        run = s(&run),
        ro = s(&ro),
    );
    let listing = |root: &Path| {
        let mut files = Vec::new();
        let mut stack = vec![root.to_path_buf()];
        while let Some(d) = stack.pop() {
            for e in std::fs::read_dir(&d).unwrap().flatten() {
                let m = e.metadata().unwrap();
                if m.is_dir() {
                    stack.push(e.path());
                }
                files.push((e.path(), m.len(), m.modified().unwrap()));
            }
        }
        files.sort();
        files
    };
    let before = listing(&run);
    let Some(out) = in_mount_namespace(&script, "a read-only bind mount") else { return };
    assert!(out.status.success(), "a reading command failed on the read-only run: {}", text(&out));
    let metrics = std::fs::read_to_string(dir.path().join("metrics.txt")).unwrap();
    assert!(metrics.contains("avg perf") && metrics.contains("minatar/breakout"), "{metrics}");
    assert!(dir.path().join("report/report.md").exists() && dir.path().join("hf/README.md").exists());
    // Asked to write, it says where and why.
    let save = std::fs::read_to_string(dir.path().join("save.txt")).unwrap();
    assert!(save.contains("Read-only file system"), "{save}");
    // Nothing was written into the run itself.
    assert_eq!(listing(&run), before, "the read-only run changed");
}

/// Runs `script` with `sh` in a mount namespace of its own (`unshare -m`): None, having said why, where the
/// machine allows none or the script's mount fails (it exits 77 or 78 then).
#[cfg(target_os = "linux")]
fn in_mount_namespace(script: &str, what: &str) -> Option<std::process::Output> {
    let Ok(out) = std::process::Command::new("unshare").args(["-m", "sh", "-c", script]).output() else {
        eprintln!("skipped: no `unshare` on this machine");
        return None;
    };
    if matches!(out.status.code(), Some(77) | Some(78)) || String::from_utf8_lossy(&out.stderr).contains("unshare failed") {
        eprintln!("skipped: this machine allows no {what} in a mount namespace ({})", text(&out));
        return None;
    }
    Some(out)
}

/// Issue 29, class 7: a full disk is named as one (kind `failed`, the path, the space left), never as a
/// damaged file, whichever library was writing: the MCAP writer (which said "I/O error from writing, or
/// reading a compression stream", kind `damaged`), the Parquet writer of a dataset export ("not a readable
/// Parquet file ... may be truncated", `damaged`) and a run's own files. The disk is a 64 KiB tmpfs in a
/// mount namespace of the test's own; skipped, saying so, where the machine allows none.
#[cfg(target_os = "linux")]
#[test]
fn a_full_disk_is_named_as_a_full_disk() {
    let dir = tempfile::tempdir().unwrap();
    let run = copy_run(dir.path());
    let full = dir.path().join("full");
    std::fs::create_dir(&full).unwrap();
    let fame_bin = env!("CARGO_BIN_EXE_fame");
    let (d, f) = (s(dir.path()), s(&full));
    let script = format!(
        "mount -t tmpfs -o size=64k tmpfs '{f}' || exit 77
         '{fame_bin}' mcap '{run}' --out '{f}/bag' 2> '{d}/mcap.txt'
         '{fame_bin}' dataset export '{run}' --format hf --out '{f}/hf' 2> '{d}/export.txt'
         '{fame_bin}' rollout --env minatar/breakout --steps 40000 --out '{f}/r' 2> '{d}/rollout.txt'
         exit 0",
        run = s(&run),
    );
    let Some(out) = in_mount_namespace(&script, "tmpfs mount") else { return };
    assert!(out.status.success(), "{}", text(&out));
    for job in ["mcap", "export", "rollout"] {
        let said = std::fs::read_to_string(dir.path().join(format!("{job}.txt"))).unwrap();
        assert!(said.contains("the disk is full (no space left on device") && said.contains(" free on "), "{job}: {said}");
        assert!(said.trim_end().ends_with("fame-error: failed"), "{job}: {said}");
        assert!(!said.contains("damaged") && !said.contains("truncated") && !said.contains("compression stream"), "{job}: {said}");
    }
}

/// Every file below `dir` named `name`.
fn every(dir: &Path, name: &str) -> Vec<PathBuf> {
    let mut out = Vec::new();
    let mut stack = vec![dir.to_path_buf()];
    while let Some(d) = stack.pop() {
        for e in std::fs::read_dir(&d).unwrap().flatten() {
            if e.file_type().unwrap().is_dir() {
                stack.push(e.path());
            } else if e.file_name() == name {
                out.push(e.path());
            }
        }
    }
    out
}

/// Issue 29, class 3: bytes that change after fame wrote them are found. A flipped bit in a steps part was
/// read back as other actions with no error anywhere; now every reader refuses the part naming it, and
/// `fame verify` names it and says it cannot be made again. A model.onnx copied over another checkpoint's
/// was evaluated as that checkpoint; now `fame eval` refuses it (by the directory's ledger, and without one
/// by the checkpoint digest the model carries), and `fame verify` says to export it again. A run without
/// ledgers (written before them) verifies by structure and says so.
#[test]
fn bytes_changed_after_fame_wrote_them_are_refused_and_named() {
    let dir = tempfile::tempdir().unwrap();
    let run = copy_run(dir.path());
    assert!(fame(&["export", s(&run)]).status.success());
    let clean = fame(&["verify", s(&run)]);
    assert!(clean.status.success(), "{}", text(&clean));
    let said = String::from_utf8_lossy(&clean.stdout).into_owned();
    assert!(said.contains(" 0 have none") && said.contains(", 0 bad"), "{said}");
    let ledger = std::fs::read_to_string(run.join("steps/task=00/.fame.sha256")).unwrap();
    assert!(ledger.lines().any(|l| l.ends_with("  part-00000.parquet") && l.len() == 64 + 2 + 18), "{ledger}");

    // One flipped bit in the middle of a steps part.
    let part = run.join("steps/task=00/part-00000.parquet");
    let mut bytes = std::fs::read(&part).unwrap();
    let middle = bytes.len() / 2;
    bytes[middle] ^= 0x10;
    std::fs::write(&part, &bytes).unwrap();
    let export = fails_with(&["dataset", "export", s(&run), "--format", "hf", "--out", s(&dir.path().join("hf"))], "changed since fame wrote it");
    assert!(export.contains("part-00000.parquet") && export.trim_end().ends_with("fame-error: damaged"), "{export}");
    let verify = fame(&["verify", s(&run)]);
    assert!(!verify.status.success());
    let said = text(&verify);
    assert!(said.contains("BAD ") && said.contains("steps/task=00/part-00000.parquet") && said.contains("cannot make it again"), "{said}");
    assert!(said.trim_end().ends_with("fame-error: damaged"), "{said}");
    bytes[middle] ^= 0x10;
    std::fs::write(&part, &bytes).unwrap();

    // A model copied over another checkpoint's.
    let (a, b) = (run.join("checkpoints/fast/task=00/model.onnx"), run.join("checkpoints/fast/task=01/model.onnx"));
    std::fs::copy(&a, &b).unwrap();
    let eval = fails_with(&["eval", s(&run)], "changed since fame wrote it");
    assert!(eval.contains("task=01/model.onnx"), "{eval}");
    let verify = text(&fame(&["verify", s(&run)]));
    assert!(verify.contains("task=01/model.onnx") && verify.contains("fame export"), "{verify}");
    // Without the directory's ledger (a run from before digests), the model's own record of its weights.
    std::fs::remove_file(run.join("checkpoints/fast/task=01/.fame.sha256")).unwrap();
    fails_with(&["eval", s(&run)], "exported from other weights");
    let verify = text(&fame(&["verify", s(&run)]));
    assert!(verify.contains("task=01/model.onnx: exported from other weights"), "{verify}");
    // Exported again, it evaluates.
    assert!(fame(&["export", s(&run)]).status.success());
    let eval = fame(&["eval", s(&run)]);
    assert!(eval.status.success(), "{}", text(&eval));

    // No ledgers at all: verified by structure, and said so.
    for l in every(&run, ".fame.sha256") {
        std::fs::remove_file(l).unwrap();
    }
    let old = fame(&["verify", s(&run)]);
    assert!(old.status.success(), "{}", text(&old));
    let said = String::from_utf8_lossy(&old.stdout).into_owned();
    assert!(said.contains(" 0 match their digests") && !said.contains(" 0 have none") && said.contains(", 0 bad"), "{said}");
}
