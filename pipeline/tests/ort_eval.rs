//! ONNX export of a run's checkpoints and their evaluation through ONNX Runtime: the `evals` rows equal
//! the loop's (candle) rows, episode for episode.

use fame_pipeline::config::RunConfig;
use fame_pipeline::continual::{self, RunOptions};
use fame_pipeline::stages::export::{export_run, MODEL_ONNX};
use fame_pipeline::stages::ort_eval::{eval_run, read_evals, EvalRecord};
use fame_storage::{Checkpoints, Learner, RunDir};

const TOML: &str = r#"
sequence = ["minatar/breakout?obs=shared7", "minatar/space_invaders?obs=shared7"]
steps_per_task = 1500
[learner]
preset = "minatar"
learning_starts = 200
epsilon = 0.1
[warmup]
steps = 100
bc_steps = 200
[meta]
last_n = 300
epochs = 2
[eval]
episodes = 3
episode_cap = 50
"#;

fn tiny_run(out: &std::path::Path) -> RunDir {
    let cfg = RunConfig::parse(TOML, "test").unwrap();
    continual::run(&cfg, &RunOptions::new(out, false, false)).unwrap();
    RunDir::new(out)
}

fn show(r: &EvalRecord) -> String {
    format!(
        "{} after {} on {} ep {}: return {} length {}",
        r.checkpoint_role, r.checkpoint_task_position, r.eval_task_position, r.episode, r.episode_return, r.length
    )
}

#[test]
fn ort_evaluation_equals_the_loops_candle_evaluation() {
    let tmp = tempfile::tempdir().unwrap();
    let run = tiny_run(&tmp.path().join("run"));
    let candle = read_evals(&run).unwrap();
    // fast and meta after each of the 2 tasks, on 2 tasks, 3 episodes.
    assert_eq!(candle.len(), 2 * 2 * 2 * 3);

    let written = export_run(&run, None).unwrap();
    let ckpts = Checkpoints::new(&run).list().unwrap();
    assert_eq!(ckpts.len(), 4);
    assert_eq!(written.len(), 4);
    let manifest = fame_storage::Manifest::load(&run).unwrap();
    for c in &ckpts {
        let model = c.dir.join(MODEL_ONNX);
        assert!(model.is_file(), "{} missing", model.display());
        assert!(written.contains(&model));
        let policy = fame_evaluators::OnnxPolicy::load(&model).unwrap();
        let meta = policy.metadata();
        assert_eq!(meta["fame:role"], c.card.role);
        assert_eq!(meta["fame:task_position"], c.card.task_position.to_string());
        assert_eq!(meta["fame:task_name"], c.card.task_name);
        assert_eq!(serde_json::from_str::<Vec<String>>(&meta["fame:sequence"]).unwrap(), c.card.sequence);
        assert_eq!(meta["fame:run_id"], "run");
        assert_eq!(meta["fame:observation_space"], serde_json::to_string(&manifest.spaces.observation).unwrap());
        assert_eq!(meta["fame:action_space"], serde_json::to_string(&manifest.spaces.action).unwrap());
        assert_eq!(meta["fame:learner"], "dqn");
    }

    let report = eval_run(&run, None, None, &[], false).unwrap();
    assert!(report.exported.is_empty(), "all were exported already: {:?}", report.exported);
    assert_eq!(report.checkpoints.len(), 4);
    assert_eq!(report.rows, candle.len());
    assert_eq!(report.kept_rows, 0);
    let ort = read_evals(&run).unwrap();
    assert_eq!(ort.len(), candle.len());
    let differ: Vec<String> = candle
        .iter()
        .zip(&ort)
        .filter(|(a, b)| a != b)
        .map(|(a, b)| format!("candle {} / ort {}", show(a), show(b)))
        .collect();
    assert!(differ.is_empty(), "{} of {} rows differ:\n{}", differ.len(), candle.len(), differ.join("\n"));
    // No leftover of the swap.
    for name in [".evals.new", ".evals.old"] {
        assert!(!run.root().join(name).exists(), "{name} left behind");
    }

    // One role again: the other role's rows stay as they are; a missing export is redone first.
    std::fs::remove_file(ckpts[0].dir.join(MODEL_ONNX)).unwrap();
    let report = eval_run(&run, None, Some(2), &[Learner::Fast], false).unwrap();
    assert_eq!(report.exported, vec![ckpts[0].dir.join(MODEL_ONNX)]);
    assert_eq!(report.checkpoints.len(), 2);
    assert_eq!(report.rows, 2 * 2 * 2);
    assert_eq!(report.kept_rows, 2 * 2 * 3);
    let again = read_evals(&run).unwrap();
    let meta_rows = |rows: &[EvalRecord]| rows.iter().filter(|r| r.checkpoint_role == Learner::Meta).cloned().collect::<Vec<_>>();
    assert_eq!(meta_rows(&again), meta_rows(&candle));
    let fast_again: Vec<_> = again.iter().filter(|r| r.checkpoint_role == Learner::Fast).cloned().collect();
    let fast_first_two: Vec<_> = candle.iter().filter(|r| r.checkpoint_role == Learner::Fast && r.episode < 2).cloned().collect();
    assert_eq!(fast_again, fast_first_two);
}

#[test]
fn a_corrupt_model_is_an_error_naming_the_file_and_leaves_the_table() {
    let tmp = tempfile::tempdir().unwrap();
    let run = tiny_run(&tmp.path().join("run"));
    let before = read_evals(&run).unwrap();
    export_run(&run, None).unwrap();
    let ckpts = Checkpoints::new(&run).list().unwrap();
    let bad = ckpts[1].dir.join(MODEL_ONNX);
    std::fs::write(&bad, b"this is not an ONNX model").unwrap();
    let err = eval_run(&run, None, None, &[], false).unwrap_err().to_string();
    assert!(err.contains(&bad.display().to_string()), "{err}");
    assert_eq!(read_evals(&run).unwrap(), before);
    for name in [".evals.new", ".evals.old"] {
        assert!(!run.root().join(name).exists(), "{name} left behind");
    }

    // A variant (meta checkpoints only): its own evals, the same through ONNX Runtime as through candle.
    std::fs::remove_file(&bad).unwrap();
    fame_pipeline::jobs::integrate(&run, Some("ql2"), "q-l2", None, Some(1)).unwrap();
    let variant = run.variant("ql2");
    let candle = read_evals(&variant).unwrap();
    assert_eq!(candle.len(), 2 * 2 * 3);
    let written = export_run(&run, Some("ql2")).unwrap();
    assert_eq!(written.len(), 2);
    assert!(written.iter().all(|p| p.starts_with(variant.root().join("checkpoints").join("meta"))), "{written:?}");
    let report = eval_run(&run, Some("ql2"), None, &[], false).unwrap();
    assert_eq!(report.target, variant.root());
    assert_eq!(read_evals(&variant).unwrap(), candle);
    assert_eq!(read_evals(&run).unwrap(), before, "the run's own table is untouched");

    // A variant that does not exist is refused by name.
    let err = export_run(&run, Some("nope")).unwrap_err().to_string();
    assert!(err.contains("nope"), "{err}");
}
