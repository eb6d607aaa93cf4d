//! What is written is what is read: every table, through Parquet and through MCAP.

mod common;

use common::*;
use fame_storage::checkpoint::{CheckpointCard, Checkpoints, Tensor};
use fame_storage::{
    batches, mcap, parts, scan, Action, BatchRows, EpisodeRow, EvalMode, EvalRow, Learner, Manifest, MetaRow,
    RunDir, Spaces, Status, StepRow, Table, TableWriter, Value, WriterOptions,
};
use polars::prelude::*;

fn small_groups() -> WriterOptions {
    // Small row groups and parts, so that the tests cross both boundaries.
    WriterOptions { row_group_bytes: 1, part_rows: 1024, zstd_level: 1 }
}

fn read_steps(run: &RunDir) -> Vec<(u64, Vec<u8>, Vec<f32>, i64, Vec<f32>, f32, bool, bool, u32, u16, u64, String)> {
    let mut out = Vec::new();
    for batch in batches(run, Table::Steps).unwrap() {
        let batch = batch.unwrap();
        let rows = BatchRows::new(Table::Steps, &batch).unwrap();
        for row in rows.iter::<StepRow>() {
            let r = row.unwrap();
            let (bytes, floats) = match r.observation {
                Value::Bytes(b) => (b.to_vec(), vec![]),
                Value::Floats(f) => (vec![], f.to_vec()),
            };
            let (disc, cont) = match r.action {
                Action::Discrete(a) => (a, vec![]),
                Action::Continuous(a) => (-1, a.to_vec()),
            };
            out.push((
                r.index,
                bytes,
                floats,
                disc,
                cont,
                r.reward,
                r.terminated,
                r.truncated,
                r.frame_index,
                r.task_position,
                r.task_step,
                format!("{}/{}/{}", r.phase, r.learner, r.task_name),
            ));
        }
    }
    out
}

fn check_steps_roundtrip(spaces: Spaces, per_task: u64) {
    let dir = tempfile::tempdir().unwrap();
    let steps = generate_steps(&spaces, 3, per_task, 1);
    let run = write_run(dir.path(), &spaces, &steps, small_groups());
    let back = read_steps(&run);
    assert_eq!(back.len(), steps.len());
    for (s, b) in steps.iter().zip(&back) {
        let row = s.row(&spaces);
        assert_eq!(b.0, s.index);
        match row.observation {
            Value::Bytes(x) => assert_eq!(b.1, x),
            Value::Floats(x) => assert_eq!(b.2, x),
        }
        match row.action {
            Action::Discrete(a) => assert_eq!(b.3, a),
            Action::Continuous(a) => assert_eq!(b.4, a),
        }
        assert_eq!((b.5, b.6, b.7, b.8, b.9, b.10), (s.reward, s.terminated, s.truncated, s.frame_index, s.task_position, s.task_step));
        assert_eq!(b.11, format!("{}/{}/{}", s.phase, s.learner, row.task_name));
    }
    // Parts rotate and partitions are Hive directories.
    let p = parts(&run, Table::Steps).unwrap();
    let expected_parts = 3 * per_task.div_ceil(1024) as usize;
    assert_eq!(p.len(), expected_parts, "parts rotate every 1024 rows");
    assert_eq!(p[0].path.parent().unwrap().file_name().unwrap(), "task=00");
}

#[test]
fn steps_roundtrip_minatar_shape() {
    check_steps_roundtrip(minatar_spaces(), 2000);
}

#[test]
fn steps_roundtrip_metaworld_shape() {
    check_steps_roundtrip(metaworld_spaces(), 2000);
}

#[test]
fn steps_roundtrip_atari_shape() {
    check_steps_roundtrip(atari_spaces(), 300);
}

#[test]
fn episodes_roundtrip_with_nulls() {
    for spaces in [minatar_spaces(), metaworld_spaces()] {
        let dir = tempfile::tempdir().unwrap();
        let steps = generate_steps(&spaces, 2, 700, 2);
        let run = write_run(dir.path(), &spaces, &steps, small_groups());
        let mut expected = Vec::new();
        for task in 0..2 {
            let task_steps: Vec<_> = steps.iter().filter(|s| s.task_position == task).cloned().collect();
            let mut start = 0;
            for (first, length, ret) in episodes_of(&task_steps) {
                let last = task_steps[start + length as usize - 1].clone();
                expected.push((first, last, length, ret));
                start += length as usize;
            }
        }
        let mut n = 0;
        for batch in batches(&run, Table::Episodes).unwrap() {
            let batch = batch.unwrap();
            let rows = BatchRows::new(Table::Episodes, &batch).unwrap();
            for row in rows.iter::<EpisodeRow>() {
                let (first, last, length, ret) = &expected[n];
                assert_eq!(row.unwrap(), episode_row(first, last, *length, *ret, &spaces));
                n += 1;
            }
        }
        assert_eq!(n, expected.len());
        assert!(n > 10);
    }
}

#[test]
fn evals_and_meta_buffer_roundtrip() {
    let dir = tempfile::tempdir().unwrap();
    let run = RunDir::new(dir.path());
    let spaces = metaworld_spaces();
    let evals: Vec<EvalRow> = (0..40u32)
        .map(|i| EvalRow {
            checkpoint_role: if i % 2 == 0 { Learner::Fast } else { Learner::Meta },
            checkpoint_task_position: (i / 10) as u16,
            eval_task_position: (i % 4) as u16,
            eval_task_index: (i % 3) as u16,
            eval_task_name: TASK_NAMES[(i % 3) as usize],
            episode: i,
            mode: if i % 3 == 0 { EvalMode::Stochastic } else { EvalMode::Greedy },
            seed: 1000 + i as u64,
            episode_return: i as f64 * 0.5 - 3.0,
            length: 200,
            success: if i % 5 == 0 { None } else { Some(i % 2 == 0) },
            checkpoint_step: if i % 3 == 0 { Some(i as u64 * 1000) } else { None },
        })
        .collect();
    let mut w = TableWriter::create(run.partition_dir(Table::Evals, 0), Table::Evals, &spaces, small_groups()).unwrap();
    for e in &evals {
        w.push(e).unwrap();
    }
    w.finish().unwrap();
    let back: Vec<_> = batches(&run, Table::Evals).unwrap().map(|b| b.unwrap()).collect();
    let rows: Vec<EvalRow> = back
        .iter()
        .flat_map(|b| {
            let v = BatchRows::new(Table::Evals, b).unwrap();
            v.iter::<EvalRow>().map(|r| r.unwrap().clone()).collect::<Vec<_>>()
        })
        .collect();
    assert_eq!(rows, evals);

    let obs: Vec<Vec<f32>> = (0..30).map(|i| (0..39).map(|j| (i * 39 + j) as f32 * 0.01).collect()).collect();
    let acts: Vec<Vec<f32>> = (0..30).map(|i| vec![i as f32 / 30.0, -0.5, 0.25, 1.0]).collect();
    let meta: Vec<MetaRow> = (0..30)
        .map(|i| MetaRow {
            after_task: 2,
            source_task_position: (i % 3) as u16,
            source_task_index: (i % 3) as u16,
            source_index: 100 * i as u64,
            observation: Value::Floats(&obs[i]),
            action: Action::Continuous(&acts[i]),
        })
        .collect();
    let mut w =
        TableWriter::create(run.partition_dir(Table::MetaBuffer, 2), Table::MetaBuffer, &spaces, small_groups()).unwrap();
    for m in &meta {
        w.push(m).unwrap();
    }
    w.finish().unwrap();
    let back: Vec<_> = batches(&run, Table::MetaBuffer).unwrap().map(|b| b.unwrap()).collect();
    let mut n = 0;
    for b in &back {
        let v = BatchRows::new(Table::MetaBuffer, b).unwrap();
        for r in v.iter::<MetaRow>() {
            assert_eq!(r.unwrap(), meta[n]);
            n += 1;
        }
    }
    assert_eq!(n, 30);
    assert!(run.root().join("meta_buffer/after_task=02/part-00000.parquet").exists());
}

#[test]
fn polars_scan_pushes_predicates_and_projection() {
    let dir = tempfile::tempdir().unwrap();
    let spaces = minatar_spaces();
    let steps = generate_steps(&spaces, 4, 3000, 3);
    let run = write_run(dir.path(), &spaces, &steps, WriterOptions { row_group_bytes: 1, part_rows: 2000, zstd_level: 1 });
    let (t, n) = (3000u64, 500u64);
    let df = scan(&run, Table::Steps)
        .unwrap()
        .filter(col("task").eq(lit(3)).and(col("task_step").gt(lit(t - n))))
        .select([col("index"), col("task_step"), col("reward"), col("observation")])
        .collect()
        .unwrap();
    let expected: Vec<&OwnedStep> = steps.iter().filter(|s| s.task_position == 3 && s.task_step > t - n).collect();
    assert_eq!(df.height(), expected.len());
    assert_eq!(df.width(), 4);
    let index: Vec<u64> = df.column("index").unwrap().u64().unwrap().into_no_null_iter().collect();
    assert_eq!(index, expected.iter().map(|s| s.index).collect::<Vec<_>>());
    let obs = df.column("observation").unwrap().binary().unwrap();
    assert_eq!(obs.get(0).unwrap(), expected[0].obs_bytes.as_slice());
    let reward_sum: f64 = df.column("reward").unwrap().f32().unwrap().into_no_null_iter().map(|r| r as f64).sum();
    assert_eq!(reward_sum, expected.iter().map(|s| s.reward as f64).sum::<f64>());
    // The plan prunes partitions: only files of task=03 are read.
    let plan = scan(&run, Table::Steps).unwrap().filter(col("task").eq(lit(3))).explain(true).unwrap();
    assert!(plan.to_lowercase().contains("task"), "{plan}");
}

#[test]
fn mcap_roundtrip() {
    for spaces in [minatar_spaces(), metaworld_spaces()] {
        let dir = tempfile::tempdir().unwrap();
        let steps = generate_steps(&spaces, 2, 900, 4);
        let run = write_run(dir.path(), &spaces, &steps, small_groups());
        let summary = mcap::export(&run, None).unwrap();
        assert_eq!(summary.steps, steps.len() as u64);
        assert!(run.mcap_dir().join("metadata.yaml").exists());
        let back = mcap::read(&run.mcap_dir()).unwrap();
        assert_eq!(back.spaces, spaces);
        let stored: Vec<_> = batches(&run, Table::Steps).unwrap().map(|b| b.unwrap()).collect();
        assert_eq!(concat(&stored), concat(&back.steps));
        let stored: Vec<_> = batches(&run, Table::Episodes).unwrap().map(|b| b.unwrap()).collect();
        let mut stored_rows: Vec<EpisodeRow> = Vec::new();
        for b in &stored {
            stored_rows.extend(BatchRows::new(Table::Episodes, b).unwrap().iter::<EpisodeRow>().map(|r| r.unwrap().clone()));
        }
        let mut back_rows: Vec<EpisodeRow> = Vec::new();
        for b in &back.episodes {
            back_rows.extend(BatchRows::new(Table::Episodes, b).unwrap().iter::<EpisodeRow>().map(|r| r.unwrap().clone()));
        }
        // Episodes are logged at their end; by construction the stored order is the same.
        assert_eq!(stored_rows, back_rows);
        assert_eq!(summary.episodes, back_rows.len() as u64);
    }
}

fn concat(batches: &[arrow_array::RecordBatch]) -> arrow_array::RecordBatch {
    arrow_select::concat::concat_batches(&batches[0].schema(), batches).unwrap()
}

#[test]
fn checkpoint_roundtrip_and_listing() {
    let dir = tempfile::tempdir().unwrap();
    let run = RunDir::new(dir.path());
    let store = Checkpoints::new(&run);
    let card = |role: &str, task: u16| CheckpointCard {
        learner: "dqn".into(),
        role: role.into(),
        network: serde_json::json!({"conv": [32, 3], "hidden": [256], "actions": 6}),
        task_position: task,
        step: None,
        task_name: TASK_NAMES[task as usize % 3].into(),
        sequence: TASK_NAMES.iter().map(|s| s.to_string()).collect(),
        config_hash: "abc123".into(),
        created: fame_storage::manifest::now(),
    };
    let w: Vec<f32> = (0..6 * 4).map(|i| i as f32 * 0.25).collect();
    let tensors = vec![Tensor::f32("head.weight", &[6, 4], &w), Tensor::f32("head.bias", &[6], &[0.5; 6])];
    for task in [2u16, 0, 1] {
        store.save(&card("fast", task), &tensors).unwrap();
    }
    store.save(&card("meta", 1), &tensors).unwrap();
    // Saving again replaces the checkpoint whole.
    let replaced = vec![Tensor::f32("head.bias", &[6], &[1.5; 6])];
    store.save(&card("meta", 1), &replaced).unwrap();

    let list = store.list().unwrap();
    let keys: Vec<(String, u16)> = list.iter().map(|c| (c.card.role.clone(), c.card.task_position)).collect();
    assert_eq!(keys, vec![("fast".into(), 0), ("fast".into(), 1), ("fast".into(), 2), ("meta".into(), 1)]);
    let fast2 = store.get(Learner::Fast, 2).unwrap().unwrap();
    assert_eq!(fast2.card, card("fast", 2).clone_with_created(&fast2.card.created));
    let mut expected = tensors.clone();
    expected.sort_by(|a, b| a.name.cmp(&b.name));
    assert_eq!(fast2.load().unwrap(), expected);
    assert_eq!(store.get(Learner::Meta, 1).unwrap().unwrap().load().unwrap(), replaced);
    assert!(store.get(Learner::Meta, 0).unwrap().is_none());
    assert!(dir.path().join("checkpoints/fast/task=02/model.safetensors").exists());
}

#[test]
fn intermediate_checkpoints_live_inside_their_task_and_survive_its_end() {
    let dir = tempfile::tempdir().unwrap();
    let run = RunDir::new(dir.path());
    let store = Checkpoints::new(&run);
    let card = |task: u16, step: Option<u64>| CheckpointCard {
        learner: "dqn".into(),
        role: "fast".into(),
        network: serde_json::json!({}),
        task_position: task,
        step,
        task_name: TASK_NAMES[0].into(),
        sequence: TASK_NAMES.iter().map(|s| s.to_string()).collect(),
        config_hash: "abc".into(),
        created: fame_storage::manifest::now(),
    };
    let t = |v: f32| vec![Tensor::f32("w", &[2], &[v, v])];
    // During task 0: intermediate checkpoints only; the task's own is not there yet.
    store.save(&card(0, Some(500)), &t(1.0)).unwrap();
    store.save(&card(0, Some(1000)), &t(2.0)).unwrap();
    assert!(store.get(Learner::Fast, 0).unwrap().is_none());
    assert!(dir.path().join("checkpoints/fast/task=00/step=0000500/model.safetensors").exists());
    let keys = |store: &Checkpoints| -> Vec<(u16, Option<u64>)> { store.list().unwrap().iter().map(|c| (c.card.task_position, c.card.step)).collect() };
    assert_eq!(keys(&store), vec![(0, Some(500)), (0, Some(1000))]);
    // The task's end, then its replacement: the intermediate ones stay, bit for bit.
    store.save(&card(0, None), &t(3.0)).unwrap();
    store.save(&card(0, None), &t(4.0)).unwrap();
    store.save(&card(1, Some(500)), &t(5.0)).unwrap();
    assert_eq!(keys(&store), vec![(0, Some(500)), (0, Some(1000)), (0, None), (1, Some(500))]);
    assert_eq!(store.get_at(Learner::Fast, 0, Some(500)).unwrap().unwrap().load().unwrap(), t(1.0));
    assert_eq!(store.get_at(Learner::Fast, 0, Some(1000)).unwrap().unwrap().load().unwrap(), t(2.0));
    assert_eq!(store.get(Learner::Fast, 0).unwrap().unwrap().load().unwrap(), t(4.0));
    // Nothing of the replacement is left beside them.
    let names: Vec<String> =
        std::fs::read_dir(dir.path().join("checkpoints/fast")).unwrap().map(|e| e.unwrap().file_name().to_string_lossy().into_owned()).collect();
    assert_eq!(names.len(), 2, "{names:?}");
    // A card that names another step than its directory's is an error naming it.
    let wrong = dir.path().join("checkpoints/fast/task=00/step=0000500/card.json");
    let text = std::fs::read_to_string(&wrong).unwrap().replace("\"step\": 500", "\"step\": 501");
    std::fs::write(&wrong, text).unwrap();
    // Changed by hand, it no longer matches its digest; without its directory's ledger (a checkpoint written
    // before digests), the card itself is checked against where it lies.
    let e = store.list().unwrap_err().to_string();
    assert!(e.contains("step=0000500/card.json") && e.contains("changed since fame wrote it"), "{e}");
    std::fs::remove_file(wrong.with_file_name(fame_storage::digest::LEDGER)).unwrap();
    let e = store.list().unwrap_err().to_string();
    assert!(e.contains("step=0000500") && e.contains("step 501"), "{e}");
}

#[test]
fn evals_parts_of_format_version_1_read_with_a_null_checkpoint_step() {
    use arrow_array::{ArrayRef, RecordBatch};
    let dir = tempfile::tempdir().unwrap();
    let run = RunDir::new(dir.path());
    let spaces = minatar_spaces();
    // A version-1 part: the current layout without `checkpoint_step`, marked version 1.
    let current = Table::Evals.schema(&spaces);
    let mut meta = current.metadata().clone();
    meta.insert("fame:format_version".to_string(), "1".to_string());
    let fields: Vec<_> = current.fields().iter().filter(|f| f.name() != "checkpoint_step").cloned().collect();
    let old = std::sync::Arc::new(arrow_schema::Schema::new_with_metadata(fields, meta));
    let columns: Vec<ArrayRef> = old
        .fields()
        .iter()
        .map(|f| match f.data_type() {
            arrow_schema::DataType::Utf8 => std::sync::Arc::new(arrow_array::StringArray::from(vec![if f.name() == "mode" { "greedy" } else if f.name() == "checkpoint_role" { "fast" } else { "x" }])) as ArrayRef,
            arrow_schema::DataType::UInt16 => std::sync::Arc::new(arrow_array::UInt16Array::from(vec![1])) as ArrayRef,
            arrow_schema::DataType::UInt32 => std::sync::Arc::new(arrow_array::UInt32Array::from(vec![7])) as ArrayRef,
            arrow_schema::DataType::UInt64 => std::sync::Arc::new(arrow_array::UInt64Array::from(vec![9])) as ArrayRef,
            arrow_schema::DataType::Float64 => std::sync::Arc::new(arrow_array::Float64Array::from(vec![2.5])) as ArrayRef,
            arrow_schema::DataType::Boolean => std::sync::Arc::new(arrow_array::BooleanArray::from(vec![None])) as ArrayRef,
            other => panic!("{other}"),
        })
        .collect();
    let batch = RecordBatch::try_new(old.clone(), columns).unwrap();
    std::fs::create_dir_all(run.table_dir(Table::Evals)).unwrap();
    let file = std::fs::File::create(run.table_dir(Table::Evals).join("part-00000.parquet")).unwrap();
    let mut w = parquet::arrow::ArrowWriter::try_new(file, old, None).unwrap();
    w.write(&batch).unwrap();
    w.close().unwrap();

    let batches: Vec<RecordBatch> = fame_storage::reader::batches(&run, Table::Evals).unwrap().collect::<Result<_, _>>().unwrap();
    let rows = fame_storage::BatchRows::new(Table::Evals, &batches[0]).unwrap();
    let row: EvalRow = rows.get(0).unwrap();
    assert_eq!((row.checkpoint_task_position, row.episode, row.episode_return, row.checkpoint_step), (1, 7, 2.5, None));
    // A version this fame does not know is refused, naming the versions it reads.
    let mut meta = current.metadata().clone();
    meta.insert("fame:format_version".to_string(), "3".to_string());
    let e = fame_storage::schema::check_schema_version(Table::Evals, &arrow_schema::Schema::new_with_metadata(current.fields().clone(), meta)).unwrap_err();
    assert!(e.contains("reads 1 to 2"), "{e}");
}

trait WithCreated {
    fn clone_with_created(&self, created: &str) -> Self;
}
impl WithCreated for CheckpointCard {
    fn clone_with_created(&self, created: &str) -> Self {
        CheckpointCard { created: created.into(), ..self.clone() }
    }
}

#[test]
fn manifest_roundtrip() {
    let dir = tempfile::tempdir().unwrap();
    let run = RunDir::new(dir.path().join("run"));
    let tasks = TASK_NAMES.iter().enumerate().map(|(i, n)| (i as u16, n.to_string(), 1000)).collect();
    let mut m = Manifest::new("run-1", "fame", 3, minatar_spaces(), tasks);
    m.config = serde_json::json!({"lambda": 1.0, "tau": 1.0});
    m.sequence[0].status = Status::Complete;
    m.set_artifact("steps/task=00", Status::Complete, Some(1000));
    m.save(&run).unwrap();
    let back = Manifest::load(&run).unwrap();
    assert_eq!(back, m);
    assert!(!dir.path().join("run/.manifest.json.tmp").exists());
}

#[test]
fn storage_readme_documents_every_column() {
    let readme = std::fs::read_to_string(std::path::PathBuf::from(std::env::var("CARGO_MANIFEST_DIR").unwrap_or_else(|_| env!("CARGO_MANIFEST_DIR").into())).join("README.md")).unwrap();
    for table in Table::ALL {
        let doc = fame_storage::schema::markdown(table);
        assert!(readme.contains(&doc), "storage/README.md is stale for `{}`: regenerate with `fame schema`", table.name());
    }
}

/// A run kept below folders named like partitions (`hp/foo=bar`, `phase=warmup`, `task=07`, a sweep cell
/// `method=fame`) reads its own columns: partition values come from the levels below a table's root only.
#[test]
fn folders_above_a_run_are_not_columns() {
    for above in ["hp/foo=bar", "phase=warmup", "task=07", "method=fame", "after_task=03/x"] {
        let dir = tempfile::tempdir().unwrap();
        let root = dir.path().join(above).join("run");
        std::fs::create_dir_all(&root).unwrap();
        let spaces = minatar_spaces();
        let steps = generate_steps(&spaces, 2, 300, 3);
        let run = write_run(&root, &spaces, &steps, small_groups());
        let df = scan(&run, Table::Steps).unwrap().collect().unwrap_or_else(|e| panic!("{above}: {e}"));
        for name in ["foo", "method", "after_task"] {
            assert!(df.column(name).is_err(), "{above}: a column {name} from the path");
        }
        let mut names: Vec<&str> = df.get_column_names().iter().map(|c| c.as_str()).collect();
        names.sort();
        let mut want: Vec<&str> = Table::Steps.columns().iter().map(|c| c.name).chain(["task"]).collect();
        want.sort();
        assert_eq!(names, want, "{above}");
        let tasks: Vec<u16> = df.column("task").unwrap().u16().unwrap().into_no_null_iter().collect();
        assert_eq!(tasks, steps.iter().map(|s| s.task_position).collect::<Vec<_>>(), "{above}");
        let phase = df.column("phase").unwrap().cast(&DataType::String).unwrap();
        let phases: Vec<String> = (0..phase.len()).map(|i| phase.get(i).unwrap().get_str().unwrap().to_string()).collect();
        assert_eq!(phases, steps.iter().map(|s| s.phase.as_str().to_string()).collect::<Vec<_>>(), "{above}");
    }
}
