//! The mechanisms that keep writers from losing data: the write locks, the whole-directory replacement and
//! its recovery, and the output directories a command may replace.

use fame_storage::atomic::{fresh_staging, recover_replace, replace_dir, staging_path};
use fame_storage::guard::{check_no_links, OutputDir};
use fame_storage::{RunDir, StorageError, WriteLock};

#[test]
fn a_second_writer_is_refused_and_told_the_holder() {
    let dir = tempfile::tempdir().unwrap();
    let run = RunDir::new(dir.path().join("run"));
    let held = WriteLock::run(&run).unwrap();
    match WriteLock::run(&run) {
        Err(StorageError::Locked { holder, .. }) => assert!(holder.contains(&format!("pid {}", std::process::id())), "{holder}"),
        other => panic!("expected Locked, got {other:?}"),
    }
    // Variants need the run's lock shared: refused while the run is written.
    assert!(matches!(WriteLock::variant(&run, "a"), Err(StorageError::Locked { .. })));
    drop(held);
    // Two variants side by side; the run itself waits for both, and is told which.
    let a = WriteLock::variant(&run, "a").unwrap();
    let b = WriteLock::variant(&run, "b").unwrap();
    assert!(matches!(WriteLock::variant(&run, "a"), Err(StorageError::Locked { .. })));
    match WriteLock::run(&run) {
        Err(StorageError::Locked { holder, .. }) => assert!(holder.contains("variant a") && holder.contains("variant b"), "{holder}"),
        other => panic!("expected Locked, got {other:?}"),
    }
    drop((a, b));
    WriteLock::run(&run).unwrap();
}

#[test]
fn a_directory_is_replaced_whole_and_an_interrupted_replacement_recovers() {
    let dir = tempfile::tempdir().unwrap();
    let target = dir.path().join("evals");
    std::fs::create_dir(&target).unwrap();
    std::fs::write(target.join("old"), "old").unwrap();
    let staged = fresh_staging(&target).unwrap();
    std::fs::write(staged.join("new"), "new").unwrap();
    replace_dir(&staged, &target).unwrap();
    assert!(target.join("new").exists() && !target.join("old").exists() && !staged.exists());

    // Killed between the two renames of the fallback: the old directory is put back.
    let parked = dir.path().join(".evals.old");
    std::fs::rename(&target, &parked).unwrap();
    std::fs::create_dir(staging_path(&target)).unwrap();
    recover_replace(&target).unwrap();
    assert!(target.join("new").exists() && !parked.exists() && !staging_path(&target).exists());
    // Killed after it: the parked old one goes.
    std::fs::create_dir(&parked).unwrap();
    recover_replace(&target).unwrap();
    assert!(target.join("new").exists() && !parked.exists());
}

#[test]
fn an_output_directory_is_replaced_only_when_it_is_the_commands_own() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("report");
    for _ in 0..2 {
        let o = OutputDir::claim(&out, "report", &[], true).unwrap();
        std::fs::write(o.staged().join("report.md"), "# r").unwrap();
        o.commit().unwrap();
    }
    assert!(out.join("report.md").exists() && out.join(".fame-output.json").exists());
    // Another command's output, a user's file, a run: refused, and nothing removed.
    assert!(matches!(OutputDir::claim(&out, "mcap", &[], true), Err(StorageError::NotOwned { .. })));
    std::fs::write(out.join("mine.txt"), "x").unwrap();
    let e = OutputDir::claim(&out, "report", &[], true).err().unwrap().to_string();
    assert!(e.contains("mine.txt"), "{e}");
    assert!(out.join("mine.txt").exists() && out.join("report.md").exists());
    let run = dir.path().join("run");
    std::fs::create_dir(&run).unwrap();
    std::fs::write(run.join("manifest.json"), "{}").unwrap();
    assert!(OutputDir::claim(&run, "report", &[], true).err().unwrap().to_string().contains("fame run directory"));
    // A legacy output (no record) whose files are all the command's is replaceable.
    let legacy = dir.path().join("bag");
    std::fs::create_dir(&legacy).unwrap();
    std::fs::write(legacy.join("run.mcap"), "x").unwrap();
    OutputDir::claim(&legacy, "mcap", &["run.mcap", "metadata.yaml"], true).unwrap();
}

#[test]
fn links_inside_what_a_job_writes_are_found() {
    let dir = tempfile::tempdir().unwrap();
    std::fs::create_dir_all(dir.path().join("a/b")).unwrap();
    check_no_links(dir.path(), &[]).unwrap();
    std::os::unix::fs::symlink("/tmp", dir.path().join("a/b/out")).unwrap();
    assert!(matches!(check_no_links(dir.path(), &[]), Err(StorageError::Symlink { .. })));
    assert!(check_no_links(dir.path(), &["a"]).is_ok(), "skipped entries are not walked");
}
