//! pyarrow, polars, DuckDB, the Python `mcap` reader and `rosbags` read what fame wrote, with the documented
//! types and values (`outside_readers.py` does the reading). Fails, saying how to fix it, without the
//! project's Python environment.

mod common;

use std::process::Command;

use common::*;
use fame_storage::{mcap, Action, Spaces, Value, WriterOptions};

fn check_with_python(spaces: Spaces) {
    let dir = tempfile::tempdir().unwrap();
    let steps = generate_steps(&spaces, 3, 700, 5);
    let run = write_run(dir.path(), &spaces, &steps, WriterOptions { row_group_bytes: 1, part_rows: 1024, zstd_level: 3 });
    mcap::export(&run, None).unwrap();
    let episodes = episodes_of_tasks(&steps);
    let first = steps[0].row(&spaces);
    let (obs_kind, first_obs) = match first.observation {
        Value::Bytes(b) => ("bytes", serde_json::json!(b)),
        Value::Floats(f) => ("floats", serde_json::json!(f)),
    };
    let _ = matches!(first.action, Action::Discrete(_));
    let expected = serde_json::json!({
        "steps": steps.len(),
        "tasks": 3,
        "reward_sum": steps.iter().map(|s| s.reward as f64).sum::<f64>(),
        "obs_shape": match &spaces.observation { fame_storage::Space::Box { shape, .. } => shape.clone(), _ => vec![] },
        "obs_kind": obs_kind,
        "first_obs": first_obs,
        "first_task_name": first.task_name,
        "episodes": episodes.len(),
        "return_sum": episodes.iter().map(|e| e.2).sum::<f64>(),
        "lengths": episodes.iter().map(|e| e.1).collect::<Vec<_>>(),
        "task1_from_100": steps.iter().filter(|s| s.task_position == 1 && s.task_step >= 100).count(),
    });
    std::fs::write(dir.path().join("expected.json"), expected.to_string()).unwrap();
    let script = std::path::PathBuf::from(std::env::var("CARGO_MANIFEST_DIR").unwrap_or_else(|_| env!("CARGO_MANIFEST_DIR").into())).join("tests/outside_readers.py");
    let out = Command::new(python()).arg(&script).arg(dir.path()).output().unwrap();
    let text = format!("{}{}", String::from_utf8_lossy(&out.stdout), String::from_utf8_lossy(&out.stderr));
    assert!(out.status.success(), "{text}");
    assert!(text.contains("outside readers agree"), "{text}");
}

fn episodes_of_tasks(steps: &[OwnedStep]) -> Vec<(OwnedStep, u32, f64)> {
    let tasks = steps.iter().map(|s| s.task_position).max().unwrap() + 1;
    (0..tasks)
        .flat_map(|t| episodes_of(&steps.iter().filter(|s| s.task_position == t).cloned().collect::<Vec<_>>()))
        .collect()
}

#[test]
fn outside_readers_read_minatar_shaped_runs() {
    check_with_python(minatar_spaces());
}

#[test]
fn outside_readers_read_metaworld_shaped_runs() {
    check_with_python(metaworld_spaces());
}
