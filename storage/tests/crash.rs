//! A writer process killed in the middle of a part leaves every earlier part intact and readable, and no
//! partial file under a finished name. The test kills a real process: this test binary re-run as a writer.

mod common;

use std::process::Command;
use std::time::{Duration, Instant};

use common::*;
use fame_storage::{batches, parts, BatchRows, RunDir, StepRow, Table, TableWriter, WriterOptions};

const CHILD_ENV: &str = "FAME_CRASH_WRITER_DIR";

/// The writer process: writes steps forever into the directory it is given, in small parts.
#[test]
#[ignore = "run by crash_leaves_finished_parts_intact as a child process"]
fn crash_writer_child() {
    let Ok(dir) = std::env::var(CHILD_ENV) else { return };
    let spaces = minatar_spaces();
    let steps = generate_steps(&spaces, 1, 5000, 9);
    let options = WriterOptions { row_group_bytes: 1, part_rows: 3072, zstd_level: 1 };
    let mut w = TableWriter::create(RunDir::new(&dir).partition_dir(Table::Steps, 0), Table::Steps, &spaces, options).unwrap();
    for round in 0u64.. {
        for s in &steps {
            let mut s = s.clone();
            s.index += round * 5000;
            w.push(&s.row(&spaces)).unwrap();
        }
    }
}

#[test]
fn crash_leaves_finished_parts_intact() {
    let dir = tempfile::tempdir().unwrap();
    let run = RunDir::new(dir.path());
    let mut child = Command::new(std::env::current_exe().unwrap())
        .args(["crash_writer_child", "--exact", "--ignored", "--nocapture"])
        .env(CHILD_ENV, dir.path())
        .spawn()
        .unwrap();
    // Wait for a few finished parts and an open one, then kill the writer mid-part.
    let start = Instant::now();
    loop {
        let finished = parts(&run, Table::Steps).unwrap().len();
        let tmp = std::fs::read_dir(run.partition_dir(Table::Steps, 0))
            .map(|d| d.filter_map(|e| e.ok()).any(|e| e.file_name().to_string_lossy().ends_with(".parquet.tmp")))
            .unwrap_or(false);
        if finished >= 3 && tmp {
            break;
        }
        assert!(start.elapsed() < Duration::from_secs(60), "the writer did not produce parts in time");
        std::thread::sleep(Duration::from_millis(5));
    }
    child.kill().unwrap(); // SIGKILL: no destructor, no footer.
    child.wait().unwrap();

    let finished = parts(&run, Table::Steps).unwrap();
    assert!(finished.len() >= 3);
    let names: Vec<String> = std::fs::read_dir(run.partition_dir(Table::Steps, 0))
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    assert!(names.iter().any(|n| n.starts_with(".part-") && n.ends_with(".parquet.tmp")), "{names:?}");
    // Every finished part reads completely, with consecutive indices from 0.
    let mut next = 0u64;
    for batch in batches(&run, Table::Steps).unwrap() {
        let batch = batch.unwrap();
        let rows = BatchRows::new(Table::Steps, &batch).unwrap();
        for r in rows.iter::<StepRow>() {
            assert_eq!(r.unwrap().index, next);
            next += 1;
        }
    }
    assert_eq!(next, 3072 * finished.len() as u64);
    // A new writer resumes the partition after the finished parts and clears the partial one.
    let w = TableWriter::create(run.partition_dir(Table::Steps, 0), Table::Steps, &minatar_spaces(), WriterOptions::default()).unwrap();
    drop(w);
    let names: Vec<String> = std::fs::read_dir(run.partition_dir(Table::Steps, 0))
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    assert!(!names.iter().any(|n| n.ends_with(".tmp")), "{names:?}");
}
