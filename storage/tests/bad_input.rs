//! Bad input gives an error naming the file and the fault, never a panic, and never touches finished data.

mod common;

use std::fs;

use common::*;
use fame_storage::checkpoint::Checkpoints;
use fame_storage::{batches, Action, Manifest, RunDir, StepRow, StorageError, Table, TableWriter, Value, WriterOptions};

/// The first error of reading a table: from listing its parts (their footers are checked against the run
/// there) or from a batch.
fn collect_err(run: &RunDir, table: Table) -> StorageError {
    let all = match batches(run, table) {
        Ok(b) => b,
        Err(e) => return e,
    };
    for b in all {
        if let Err(e) = b {
            return e;
        }
    }
    panic!("reading {table:?} should have failed");
}

#[test]
fn truncated_parquet_names_the_file() {
    let dir = tempfile::tempdir().unwrap();
    let spaces = minatar_spaces();
    let run = write_run(dir.path(), &spaces, &generate_steps(&spaces, 1, 500, 1), WriterOptions::default());
    let part = run.partition_dir(Table::Steps, 0).join("part-00000.parquet");
    let bytes = fs::read(&part).unwrap();
    fs::write(&part, &bytes[..bytes.len() / 2]).unwrap();
    // Its digest no longer matches the directory's ledger.
    let err = collect_err(&run, Table::Steps);
    let msg = err.to_string();
    assert!(matches!(err, StorageError::Digest { .. }), "{msg}");
    assert!(msg.contains("steps/task=00/part-00000.parquet") && msg.contains("changed since fame wrote it"), "{msg}");
    // Without a ledger (a run written before digests), the Parquet reader names it.
    fs::remove_file(run.partition_dir(Table::Steps, 0).join(fame_storage::digest::LEDGER)).unwrap();
    let err = collect_err(&run, Table::Steps);
    let msg = err.to_string();
    assert!(matches!(err, StorageError::Parquet { .. }), "{msg}");
    assert!(msg.contains("steps/task=00/part-00000.parquet"), "{msg}");
    assert!(msg.contains("truncated"), "{msg}");
}

#[test]
fn wrong_schema_names_the_file_and_the_column() {
    let dir = tempfile::tempdir().unwrap();
    let spaces = minatar_spaces();
    let run = write_run(dir.path(), &spaces, &generate_steps(&spaces, 1, 300, 1), WriterOptions::default());
    // An episodes part put where steps belong.
    let episodes = run.partition_dir(Table::Episodes, 0).join("part-00000.parquet");
    let steps_dir = run.partition_dir(Table::Steps, 0);
    fs::copy(&episodes, steps_dir.join("part-00001.parquet")).unwrap();
    let msg = collect_err(&run, Table::Steps).to_string();
    assert!(msg.contains("part-00001.parquet") && msg.contains("`episodes` table"), "{msg}");

    // A file with a column of the wrong type, written by someone else.
    fs::remove_file(steps_dir.join("part-00001.parquet")).unwrap();
    let schema = Table::Steps.schema(&spaces);
    let mut fields: Vec<arrow_schema::Field> = schema.fields().iter().map(|f| f.as_ref().clone()).collect();
    fields[12] = arrow_schema::Field::new("reward", arrow_schema::DataType::Float64, false);
    let bad = std::sync::Arc::new(arrow_schema::Schema::new_with_metadata(fields, schema.metadata().clone()));
    let file = fs::File::create(steps_dir.join("part-00002.parquet")).unwrap();
    let w = parquet::arrow::ArrowWriter::try_new(file, bad, None).unwrap();
    w.close().unwrap();
    let msg = collect_err(&run, Table::Steps).to_string();
    assert!(msg.contains("part-00002.parquet") && msg.contains("column `reward`: expected Float32, found Float64"), "{msg}");
}

#[test]
fn missing_and_malformed_manifest() {
    let dir = tempfile::tempdir().unwrap();
    let run = RunDir::new(dir.path());
    let msg = Manifest::load(&run).unwrap_err().to_string();
    assert!(msg.contains("manifest.json") && msg.contains("missing"), "{msg}");

    fs::write(run.manifest_path(), "{\"format_version\": 1, \"run_id\": ").unwrap();
    let msg = Manifest::load(&run).unwrap_err().to_string();
    assert!(msg.contains("manifest.json") && msg.contains("malformed") && msg.contains("line 1"), "{msg}");

    let tasks = vec![(0, "minatar/breakout".to_string(), 10)];
    let mut m = Manifest::new("r", "fame", 0, minatar_spaces(), tasks);
    m.save(&run).unwrap();
    let text = fs::read_to_string(run.manifest_path()).unwrap().replace("\"seed\": 0", "\"seed\": \"zero\"");
    fs::write(run.manifest_path(), text).unwrap();
    let msg = Manifest::load(&run).unwrap_err().to_string();
    assert!(msg.contains("malformed") && msg.contains("invalid type"), "{msg}");
}

#[test]
fn a_row_that_does_not_fit_is_refused_whole() {
    let dir = tempfile::tempdir().unwrap();
    let spaces = minatar_spaces();
    let steps = generate_steps(&spaces, 1, 10, 1);
    let mut w = TableWriter::create(dir.path().join("steps/task=00"), Table::Steps, &spaces, WriterOptions::default()).unwrap();
    w.push(&steps[0].row(&spaces)).unwrap();
    let mut bad = steps[1].row(&spaces);
    let short = vec![0u8; 10];
    bad.observation = Value::Bytes(&short);
    let msg = w.push(&bad).unwrap_err().to_string();
    assert!(msg.contains("700 bytes per row") && msg.contains("got 10 bytes"), "{msg}");
    let mut bad = steps[1].row(&spaces);
    let cont = [0.5f32; 4];
    bad.action = Action::Continuous(&cont);
    assert!(w.push(&bad).unwrap_err().to_string().contains("continuous action"));
    w.push(&steps[1].row(&spaces)).unwrap();
    w.finish().unwrap();
    let run = RunDir::new(dir.path());
    let n: usize = batches(&run, Table::Steps).unwrap().map(|b| b.unwrap().num_rows()).sum();
    assert_eq!(n, 2);
    let _: Option<StepRow> = None;
}

#[test]
fn corrupt_checkpoint_names_the_file() {
    let dir = tempfile::tempdir().unwrap();
    let run = RunDir::new(dir.path());
    let ckpt = run.checkpoints_dir().join("fast/task=00");
    fs::create_dir_all(&ckpt).unwrap();
    fs::write(ckpt.join("card.json"), "{not json").unwrap();
    let msg = Checkpoints::new(&run).list().unwrap_err().to_string();
    assert!(msg.contains("fast/task=00/card.json"), "{msg}");
}

#[test]
fn reopening_a_partition_keeps_finished_parts() {
    let dir = tempfile::tempdir().unwrap();
    let spaces = minatar_spaces();
    let steps = generate_steps(&spaces, 1, 100, 1);
    let part_dir = dir.path().join("steps/task=00");
    let mut w = TableWriter::create(&part_dir, Table::Steps, &spaces, WriterOptions::default()).unwrap();
    for s in &steps[..50] {
        w.push(&s.row(&spaces)).unwrap();
    }
    w.finish().unwrap();
    // An interrupted writer's leftover.
    fs::write(part_dir.join(".part-00001.parquet.tmp"), b"partial").unwrap();
    let mut w = TableWriter::create(&part_dir, Table::Steps, &spaces, WriterOptions::default()).unwrap();
    for s in &steps[50..] {
        w.push(&s.row(&spaces)).unwrap();
    }
    let written = w.finish().unwrap();
    assert_eq!(written, vec![part_dir.join("part-00001.parquet")]);
    let run = RunDir::new(dir.path());
    let n: usize = batches(&run, Table::Steps).unwrap().map(|b| b.unwrap().num_rows()).sum();
    assert_eq!(n, 100);
}
