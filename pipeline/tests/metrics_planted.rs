//! `fame metrics` on planted run directories whose answers are worked by hand: a sequence A, B, A (task A
//! re-encountered), a meta learner's evaluation matrix, and training curves of the run and of a Reset
//! reference for forward transfer.

use std::collections::BTreeMap;

use fame_pipeline::metrics::{
    aggregate, forgetting_occurrence, ft_options, ForgettingFrom, run_metrics, run_metrics_with, training_curves, MetricsOptions, Score, CURVE_BINS,
};
use fame_storage::{
    Dtype, EpisodeRow, EvalMode, EvalRow, Learner, Manifest, Phase, RunDir, Space, Spaces, Table, TableWriter, Value,
    WriterOptions,
};

const STEPS: u64 = 100;
const TASKS: [&str; 3] = ["minatar/breakout?obs=shared7", "minatar/freeway?obs=shared7", "minatar/breakout?obs=shared7"];

fn spaces() -> Spaces {
    Spaces { observation: Space::Box { shape: vec![2], dtype: Dtype::U8, low: 0.into(), high: 1.into() }, action: Space::Discrete { n: 3 } }
}

/// A run: manifest, evaluations `p[j][i]` (two episodes each, returns p - 1 and p + 1, successful when the
/// return is at least 4), and per task one training episode ending in each of the 20 windows with the given
/// return (successful when it is at least 3).
fn planted(dir: &std::path::Path, method: &str, seed: u64, p: &[[f64; 3]; 3], curve: [f64; 3]) -> RunDir {
    planted_on(dir, method, seed, TASKS, p, curve)
}

/// [`planted`] on another sequence of three tasks, the first and the last the same task.
fn planted_on(dir: &std::path::Path, method: &str, seed: u64, tasks: [&str; 3], p: &[[f64; 3]; 3], curve: [f64; 3]) -> RunDir {
    assert_eq!(tasks[0], tasks[2]);
    let run = RunDir::new(dir);
    let tasks_of = tasks;
    let tasks = tasks_of.iter().enumerate().map(|(i, t)| ((i % 2) as u16, t.to_string(), STEPS)).collect();
    let mut m = Manifest::new("planted", method, seed, spaces(), tasks);
    for t in m.sequence.iter_mut() {
        t.status = fame_storage::Status::Complete;
    }
    m.save(&run).unwrap();
    let mut evals = TableWriter::create(run.table_dir(Table::Evals), Table::Evals, &spaces(), WriterOptions::default()).unwrap();
    let role = if method == "fame" { Learner::Meta } else { Learner::Fast };
    for (j, row) in p.iter().enumerate() {
        for (i, &v) in row.iter().enumerate() {
            for (e, r) in [v - 1.0, v + 1.0].into_iter().enumerate() {
                evals
                    .push(&EvalRow {
                        checkpoint_role: role,
                        checkpoint_task_position: j as u16,
                        eval_task_position: i as u16,
                        eval_task_index: (i % 2) as u16,
                        eval_task_name: tasks_of[i],
                        episode: e as u32,
                        mode: EvalMode::Greedy,
                        seed,
                        episode_return: r,
                        length: 10,
                        success: Some(r >= 4.0),
                        checkpoint_step: None,
                    })
                    .unwrap();
            }
        }
    }
    evals.finish().unwrap();
    for k in 0..3u16 {
        let mut w = TableWriter::create(run.partition_dir(Table::Episodes, k), Table::Episodes, &spaces(), WriterOptions::default()).unwrap();
        for b in 0..CURVE_BINS as u64 {
            let len = (STEPS / CURVE_BINS as u64) as u32;
            w.push(&EpisodeRow {
                episode_index: k as u64 * 100 + b,
                task_index: k % 2,
                task_position: k,
                task_name: tasks_of[k as usize],
                phase: Phase::Train,
                learner: Learner::Fast,
                seed,
                reset_seed: None,
                start_index: k as u64 * STEPS + b * len as u64,
                length: len,
                episode_return: curve[k as usize],
                success: Some(curve[k as usize] >= 3.0),
                terminated: true,
                truncated: false,
                final_observation: Value::Bytes(&[0, 1]),
            })
            .unwrap();
        }
        w.finish().unwrap();
    }
    run
}

const P: [[f64; 3]; 3] = [[4.0, 0.0, 4.0], [3.0, 6.0, 3.0], [5.0, 2.0, 5.0]];

#[test]
fn average_performance_forgetting_and_forward_transfer_by_hand() {
    let dir = tempfile::tempdir().unwrap();
    let fame = planted(&dir.path().join("fame"), "fame", 0, &P, [3.0, 2.0, 4.0]);
    let reset = planted(&dir.path().join("reset"), "reset", 0, &[[1.0; 3]; 3], [2.0, 2.0, 1.0]);

    let m = run_metrics(&fame, None, Some(&reset)).unwrap();
    assert_eq!(m.learner, "meta");
    // AP = mean of the last row: (5 + 2 + 5) / 3.
    assert!((m.average_performance - 4.0).abs() < 1e-12, "{m:?}");
    assert_eq!(m.performance, vec![5.0, 2.0, 5.0]);
    // Forgetting, the paper's F = 1/K sum_i p_i(iT) - p_i(KT) over the positions: breakout at 0: 4 - 5 = -1,
    // freeway at 1: 6 - 2 = 4, breakout at 2: 5 - 5 = 0; mean 1. Per game: breakout -0.5, freeway 4.
    assert_eq!(m.forgetting_per_task, vec![-1.0, 4.0, 0.0]);
    assert_eq!(m.forgetting_per_position, vec![Some(-1.0), Some(4.0), Some(0.0)]);
    assert!((m.forgetting - 1.0).abs() < 1e-12);
    assert_eq!(m.forgetting_per_game.values().copied().collect::<Vec<_>>(), vec![-0.5, 4.0]);
    // One unit per distinct task, from its last occurrence (an option): breakout (position 2) 5 - 5 = 0,
    // freeway (position 1) 6 - 2 = 4; mean 2.
    let opts = MetricsOptions { forgetting: forgetting_occurrence("last").unwrap(), ..Default::default() };
    let last = run_metrics_with(&fame, None, Some(&reset), &opts).unwrap();
    assert_eq!(last.forgetting_per_task, vec![0.0, 4.0]);
    assert_eq!(last.forgetting_per_position, vec![None, Some(4.0), Some(0.0)]);
    assert!((last.forgetting - 2.0).abs() < 1e-12);
    // p_i(iT) from the training curves' last windows (the authors' MinAtar code): curves 3, 2, 4 against
    // the final evaluations 5, 2, 5: [-2, 0, -1], mean -1.
    let opts = MetricsOptions { forgetting_from: ForgettingFrom::parse("training").unwrap(), ..Default::default() };
    let training = run_metrics_with(&fame, None, None, &opts).unwrap();
    assert_eq!(training.forgetting_per_task, vec![-2.0, 0.0, -1.0]);
    assert!((training.forgetting + 1.0).abs() < 1e-12);
    // FT per window, constant curves, best-value normalisation and (AUC - AUC_b) / (1 - AUC_b):
    // task 0: 3 vs 2 -> a = 1, b = 2/3, FT = 1; task 2: 4 vs 1 -> a = 1, b = 1/4, FT = 1; task 1: equal
    // curves -> b = 1, the ratio is undefined and reported as such, not as a number.
    assert_eq!(m.forward_transfer_per_task[1], None);
    for i in [0, 2] {
        assert!((m.forward_transfer_per_task[i].unwrap() - 1.0).abs() < 1e-9, "{:?}", m.forward_transfer_per_task);
    }
    assert!((m.forward_transfer.unwrap() - 1.0).abs() < 1e-9);
    assert_eq!(m.matrix[1][1], Some(6.0));

    // The curves themselves: one value per window.
    let curves = training_curves(&fame, &Manifest::load(&fame).unwrap(), CURVE_BINS).unwrap();
    assert_eq!(curves[2], vec![4.0; CURVE_BINS]);

    // Without a reference there is no FT; a Reset run is measured on its fast learner.
    let r = run_metrics(&reset, None, None).unwrap();
    assert_eq!((r.learner.as_str(), r.average_performance, r.forward_transfer), ("fast", 1.0, None));

    // Forgetting normalised by the spread across methods per game (the paper's MinAtar tables): FAME
    // breakout -0.5, freeway 4; Reset 0 and 0. Breakout's sd (population) is 0.25, freeway's 2: FAME
    // (-0.5 / 0.25 + 4 / 2) / 2 = 0, Reset 0.
    let both = aggregate(&[m.clone(), r.clone()]).unwrap();
    let norm: Vec<(String, Option<f64>)> = both.iter().map(|a| (a.method.clone(), a.normalised_forgetting)).collect();
    assert_eq!(norm, vec![("fame".to_string(), Some(0.0)), ("reset".to_string(), Some(0.0))]);

    // Two seeds of one method: mean of the per-run means with its standard error.
    let fame2 = planted(&dir.path().join("fame2"), "fame", 1, &[[4.0, 0.0, 4.0], [3.0, 6.0, 3.0], [7.0, 4.0, 7.0]], [3.0, 2.0, 4.0]);
    let m2 = run_metrics(&fame2, None, None).unwrap();
    let agg = aggregate(&[m.clone(), m2]).unwrap();
    assert_eq!(agg.len(), 1);
    assert_eq!(agg[0].runs, 2);
    // Per-run AP 4 and 6: mean 5, SE = sd / sqrt(2) = sqrt(2) / sqrt(2) = 1.
    assert!((agg[0].average_performance.mean - 5.0).abs() < 1e-12);
    assert!((agg[0].average_performance.se.unwrap() - 1.0).abs() < 1e-12);
}

#[test]
fn incomplete_runs_and_mismatched_references_are_errors() {
    let dir = tempfile::tempdir().unwrap();
    let fame = planted(&dir.path().join("fame"), "fame", 0, &P, [3.0, 2.0, 4.0]);
    // A reference of another budget.
    let other = planted(&dir.path().join("other"), "reset", 0, &P, [1.0, 1.0, 1.0]);
    let mut om = Manifest::load(&other).unwrap();
    om.sequence[0].steps = 50;
    om.save(&other).unwrap();
    let e = run_metrics(&fame, None, Some(&other)).unwrap_err().to_string();
    assert!(e.contains("another sequence or budget"), "{e}");
    // A run whose evaluations are missing.
    let empty = RunDir::new(dir.path().join("empty"));
    Manifest::new("e", "fame", 0, spaces(), vec![(0, TASKS[0].into(), STEPS)]).save(&empty).unwrap();
    let e = run_metrics(&empty, None, None).unwrap_err().to_string();
    assert!(e.contains("evaluated"), "{e}");
}

#[test]
fn report_writes_the_tables_and_figures() {
    let dir = tempfile::tempdir().unwrap();
    let fame = planted(&dir.path().join("fame"), "fame", 0, &P, [3.0, 2.0, 4.0]);
    let fame2 = planted(&dir.path().join("fame2"), "fame", 1, &P, [3.0, 2.5, 4.0]);
    let reset = planted(&dir.path().join("reset"), "reset", 0, &[[1.0; 3]; 3], [2.0, 2.0, 1.0]);
    let out = dir.path().join("report");
    let files = fame_pipeline::report::report(&[fame, fame2, reset.clone()], Some(&reset), &out).unwrap();
    assert_eq!(files.len(), 1 + 7 * 2 + 1, "report.md, each figure as SVG and PNG, figures.json: {files:?}");
    assert_eq!(files[0], out.join("report.md"));
    let md = std::fs::read_to_string(out.join("report.md")).unwrap();
    // Per-run rows (AP 4 and forgetting 1 for the FAME runs, 1 for Reset) and the per-method table.
    assert!(md.contains("| fame | 0 | meta | 4.000 | 1.000 | 1.000 |"), "{md}");
    assert!(md.contains("| reset | 0 | fast | 1.000 |"), "{md}");
    assert!(md.contains("| fame | 2 | 4.000 (0.000) |"), "{md}");
    assert!(md.contains("| 1 minatar/freeway?obs=shared7 | 3.00 | 6.00 | 3.00 |"), "{md}");
    // FAME's meta learner beats Reset on every task in both runs: P(FAME > Reset) = 1.
    assert!(md.contains("## Probability of improvement") && md.contains("| fame | reset | 1.00 [1.00, 1.00] |"), "{md}");
    for f in files.iter().filter(|f| f.extension().is_some_and(|e| e == "svg")) {
        let svg = std::fs::read_to_string(f).unwrap();
        assert!(svg.starts_with("<svg ") && svg.contains("xmlns=\"http://www.w3.org/2000/svg\"") && svg.trim_end().ends_with("</svg>"), "{}", f.display());
        assert!(!svg.contains("NaN") && !svg.contains("inf"), "{}: {svg}", f.display());
    }
    // No run here recorded a warm-up or an intermediate checkpoint: no warm-up figure, no p_i(t).
    let names = [
        "learning_curves",
        "average_performance",
        "average_performance_all_tasks",
        "past_tasks_performance",
        "interval_estimates",
        "probability_of_improvement",
        "performance_profile",
    ];
    for name in names {
        assert!(files.contains(&out.join(format!("{name}.svg"))) && files.contains(&out.join(format!("{name}.png"))), "{name}");
        let png = std::fs::read(out.join(format!("{name}.png"))).unwrap();
        assert!(png.starts_with(b"\x89PNG\r\n\x1a\n") && png.ends_with(b"IEND\xaeB`\x82"), "{name}.png");
        assert!(md.contains(&format!("]({name}.png)")) && md.contains(&format!("]({name}.svg)")), "{md}");
    }
    let figures: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(out.join("figures.json")).unwrap()).unwrap();
    let series = |name: &str| figures["figures"][name]["chart"]["series"].as_array().unwrap().clone();
    let names_of = |name: &str| series(name).iter().map(|s| s["name"].as_str().unwrap().to_string()).collect::<Vec<_>>();
    assert_eq!(names_of("learning_curves"), ["fame (2 runs)", "reset (1 run)"], "one line per method");
    assert_eq!(names_of("performance_profile"), ["fame (2 runs)", "reset (1 run)"]);
    assert!(series("learning_curves")[0]["band"].is_array() && series("learning_curves")[1]["band"].is_null(), "a band over two runs, none over one");
    // On the success rate: FAME's last row succeeds on tasks 0 and 2 (rate 2/3), Reset never.
    let out = dir.path().join("report-success");
    let runs = [planted(&dir.path().join("f"), "fame", 0, &P, [3.0, 2.0, 4.0]), reset.clone()];
    fame_pipeline::report::report_scored(&runs, Some(&reset), &out, Score::Success).unwrap();
    let md = std::fs::read_to_string(out.join("report.md")).unwrap();
    assert!(md.contains("Score: success rate.") && md.contains("| fame | 0 | meta | 0.667 |") && md.contains("| reset | 0 | fast | 0.000 |"), "{md}");
}

#[test]
fn success_rate_metrics_by_hand() {
    let dir = tempfile::tempdir().unwrap();
    let fame = planted(&dir.path().join("fame"), "fame", 0, &P, [3.0, 2.0, 4.0]);
    let reset = planted(&dir.path().join("reset"), "reset", 0, &[[1.0; 3]; 3], [2.0, 2.0, 1.0]);
    let opts = MetricsOptions { ft: ft_options("paper").unwrap(), score: Score::Success, learner: None, ..Default::default() };
    let m = run_metrics_with(&fame, None, Some(&reset), &opts).unwrap();
    // Last row [5, 2, 5]: episodes (4, 6), (1, 3), (4, 6) succeed at >= 4: rates 1, 0, 1.
    assert_eq!(m.performance, vec![1.0, 0.0, 1.0]);
    assert!((m.average_performance - 2.0 / 3.0).abs() < 1e-12);
    // Success rates (returns p - 1 and p + 1, success at >= 4): row 0 [0.5, 0, 0.5], row 1 [0.5, 1, 0.5],
    // row 2 [1, 0, 1]. Per position: breakout 0.5 - 1, freeway 1 - 0, breakout 1 - 1.
    assert_eq!(m.forgetting_per_task, vec![-0.5, 1.0, 0.0]);
    // Training success: FAME's curves 1, 0, 1 (returns 3, 2, 4 against the threshold 3), Reset's all 0:
    // FT 1 on tasks 0 and 2, undefined on task 1 where neither succeeds.
    assert_eq!(m.forward_transfer_per_task, vec![Some(1.0), None, Some(1.0)]);
    assert_eq!(serde_json::to_value(m.score).unwrap(), "success");
    // Returns stay the default.
    assert_eq!(run_metrics(&fame, None, None).unwrap().performance, vec![5.0, 2.0, 5.0]);
    assert!(Score::parse("rate").unwrap_err().to_string().contains("return or success"));
}

/// Adds the fast learner's evaluations at an intermediate checkpoint (step 50 of each task's 100) and at
/// each task's end: on its own task `curves[j] = [p at 50, p at the end]`, 0 on the others.
fn plant_fast_curves(run: &RunDir, curves: [[f64; 2]; 3]) {
    let mut evals = TableWriter::create(run.table_dir(Table::Evals), Table::Evals, &spaces(), WriterOptions::default()).unwrap();
    for (j, curve) in curves.iter().enumerate() {
        for (step, own) in [(Some(50), curve[0]), (None, curve[1])] {
            for (i, task) in TASKS.iter().enumerate() {
                let v = if i == j { own } else { 0.0 };
                for (e, r) in [v - 1.0, v + 1.0].into_iter().enumerate() {
                    let row = EvalRow {
                        checkpoint_role: Learner::Fast,
                        checkpoint_task_position: j as u16,
                        eval_task_position: i as u16,
                        eval_task_index: (i % 2) as u16,
                        eval_task_name: task,
                        episode: e as u32,
                        mode: EvalMode::Greedy,
                        seed: 0,
                        episode_return: r,
                        length: 10,
                        success: Some(r >= 4.0),
                        checkpoint_step: step,
                    };
                    evals.push(&row).unwrap();
                }
            }
        }
    }
    evals.finish().unwrap();
}

#[test]
fn evaluation_curve_forward_transfer_and_performance_curves_by_hand() {
    let dir = tempfile::tempdir().unwrap();
    let fame = planted(&dir.path().join("fame"), "fame", 0, &P, [3.0, 2.0, 4.0]);
    let reset = planted(&dir.path().join("reset"), "fame", 0, &[[1.0; 3]; 3], [2.0, 2.0, 1.0]);
    plant_fast_curves(&fame, [[2.0, 4.0], [0.0, 6.0], [5.0, 5.0]]);
    plant_fast_curves(&reset, [[1.0, 2.0], [3.0, 3.0], [5.0, 5.0]]);
    let eval = MetricsOptions { curves: fame_pipeline::metrics::Curves::Eval, ..Default::default() };
    let m = run_metrics_with(&fame, None, Some(&reset), &eval).unwrap();
    // Best-value normalisation and (AUC - AUC_b) / (1 - AUC_b) over the points at steps 50 and 100:
    // task 0: [2, 4] vs [1, 2], best 4: a = 0.75, b = 0.375, FT = 0.375 / 0.625 = 0.6;
    // task 1: [0, 6] vs [3, 3], best 6: a = b = 0.5, FT = 0;
    // task 2: [5, 5] vs [5, 5]: b = 1, undefined.
    let ft = m.forward_transfer_eval_per_task.clone();
    assert!((ft[0].unwrap() - 0.6).abs() < 1e-12 && ft[1] == Some(0.0) && ft[2].is_none(), "{ft:?}");
    assert!((m.forward_transfer_eval.unwrap() - 0.3).abs() < 1e-12);
    assert_eq!((m.forward_transfer, m.forward_transfer_per_task.clone()), (m.forward_transfer_eval, ft));
    // The training-curve FT is still there, named (as in the test above: 1 on tasks 0 and 2).
    assert!((m.forward_transfer_training.unwrap() - 1.0).abs() < 1e-9);
    let json = serde_json::to_value(&m).unwrap();
    assert_eq!(json["forward_transfer_curves"], "eval");
    // The intermediate checkpoints leave the end-of-task numbers alone: the meta learner's matrix P.
    assert_eq!(m.performance, vec![5.0, 2.0, 5.0]);
    // The meta learner's curve has a point per task end: P(t) over all tasks and over those met so far.
    let points: Vec<(u16, u64, u64, f64, f64)> =
        m.performance_curve.iter().map(|p| (p.task_position, p.task_step, p.run_step, p.all_tasks, p.seen_tasks)).collect();
    assert_eq!(points, vec![(0, 100, 100, 8.0 / 3.0, 4.0), (1, 100, 200, 4.0, 4.5), (2, 100, 300, 4.0, 4.0)]);
    // The fast learner's has the intermediate points too.
    let fast = run_metrics_with(&fame, None, None, &MetricsOptions { learner: Some(Learner::Fast), ..Default::default() }).unwrap();
    let steps: Vec<u64> = fast.performance_curve.iter().map(|p| p.run_step).collect();
    assert_eq!(steps, vec![50, 100, 150, 200, 250, 300]);
    assert!((fast.performance_curve[2].seen_tasks - 0.0).abs() < 1e-12 && (fast.performance_curve[3].seen_tasks - 3.0).abs() < 1e-12);
    // A reference whose checkpoints lie elsewhere cannot be compared: an error naming both.
    let other = planted(&dir.path().join("other"), "reset", 0, &[[1.0; 3]; 3], [2.0, 2.0, 1.0]);
    let e = run_metrics_with(&fame, None, Some(&other), &eval).unwrap_err().to_string();
    assert!(e.contains("same eval.checkpoint_every") && e.contains("other"), "{e}");
    // Without intermediate checkpoints on either side, `--curves eval` says what is missing.
    let plain = planted(&dir.path().join("plain"), "fame", 0, &P, [3.0, 2.0, 4.0]);
    let e = run_metrics_with(&plain, None, Some(&other), &eval).unwrap_err().to_string();
    assert!(e.contains("eval.checkpoint_every"), "{e}");
    // In a report, a run with intermediate checkpoints gets its p_i(t) figure: each task's line is that
    // task's score at every checkpoint of the metrics' performance curve.
    let r = planted(&dir.path().join("r"), "reset", 0, &[[1.0; 3]; 3], [2.0, 2.0, 1.0]);
    plant_fast_curves(&r, [[1.0, 2.0], [3.0, 3.0], [5.0, 5.0]]);
    let out = dir.path().join("report");
    let files = fame_pipeline::report::report(&[r.clone()], None, &out).unwrap();
    assert!(files.contains(&out.join("task_performance_reset.png")), "{files:?}");
    let figures: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(out.join("figures.json")).unwrap()).unwrap();
    let chart = &figures["figures"]["task_performance_reset"]["chart"];
    let m = run_metrics(&r, None, None).unwrap();
    assert_eq!(m.performance_curve.len(), 6);
    for i in 0..3 {
        let want: Vec<serde_json::Value> = m.performance_curve.iter().map(|p| serde_json::json!([p.run_step as f64, p.per_task[i]])).collect();
        assert_eq!(chart["series"][i]["points"].as_array().unwrap(), &want, "task {i}");
        assert!(chart["series"][i]["name"].as_str().unwrap().starts_with(&format!("p_{i}: minatar/")));
    }
    assert_eq!(chart["spans"].as_array().unwrap().len(), 3);
}

#[test]
fn the_table_names_both_forward_transfers_when_a_run_has_evaluation_curves() {
    let dir = tempfile::tempdir().unwrap();
    let fame = planted(&dir.path().join("fame"), "fame", 0, &P, [3.0, 2.0, 4.0]);
    let reset = planted(&dir.path().join("reset"), "fame", 0, &[[1.0; 3]; 3], [2.0, 2.0, 1.0]);
    let plain = fame_pipeline::metrics::table(&[run_metrics(&fame, None, Some(&reset)).unwrap()], &[]);
    assert!(plain.lines().next().unwrap().ends_with("FT") && !plain.contains("FT eval"), "{plain}");
    plant_fast_curves(&fame, [[2.0, 4.0], [0.0, 6.0], [5.0, 5.0]]);
    plant_fast_curves(&reset, [[1.0, 2.0], [3.0, 3.0], [5.0, 5.0]]);
    let m = run_metrics(&fame, None, Some(&reset)).unwrap();
    let t = fame_pipeline::metrics::table(&[m], &[]);
    assert!(t.lines().next().unwrap().ends_with("FT train    FT eval"), "{t}");
    // Run row: training FT 1.000, evaluation FT 0.300 (the hand-worked values above); task 0: 1.000 and 0.600.
    assert!(t.lines().nth(1).unwrap().ends_with("1.000      0.300"), "{t}");
    assert!(t.lines().nth(2).unwrap().ends_with("1.000      0.600"), "{t}");
}

/// Table 1's normalised forgetting from one `fame metrics` over FAME, Reset and Finetune runs of two
/// sequences (breakout, freeway, breakout and freeway, space_invaders, freeway), worked by hand: per run
/// and position `F_i = p[i][i] - p[2][i]`, per run the mean over each game's positions, per method the
/// mean over its runs that met the game, then per game divided by the population standard deviation across
/// the three methods, and the mean over the games.
#[test]
fn normalised_forgetting_pools_sequences_by_game() {
    const Y: [&str; 3] = ["minatar/freeway?obs=shared7", "minatar/space_invaders?obs=shared7", "minatar/freeway?obs=shared7"];
    let dir = tempfile::tempdir().unwrap();
    let c = [1.0; 3];
    let runs = [
        // Sequence B, F, B.  FAME: F = [4-5, 6-2, 5-5] = [-1, 4, 0] -> breakout -0.5, freeway 4.
        planted(&dir.path().join("fame-x"), "fame", 0, &P, c),
        // Reset: constant -> 0 everywhere.
        planted(&dir.path().join("reset-x"), "reset", 0, &[[1.0; 3]; 3], c),
        // Finetune: F = [6-2, 4-1, 3-3] = [4, 3, 0] -> breakout 2, freeway 3.
        planted(&dir.path().join("finetune-x"), "finetune", 0, &[[6.0, 0.0, 0.0], [1.0, 4.0, 0.0], [2.0, 1.0, 3.0]], c),
        // Sequence F, S, F.  FAME: F = [2-2, 3-1, 2-2] = [0, 2, 0] -> freeway 0, space_invaders 2.
        planted_on(&dir.path().join("fame-y"), "fame", 1, Y, &[[2.0, 0.0, 2.0], [1.0, 3.0, 1.0], [2.0, 1.0, 2.0]], c),
        // Reset: F = [3-1, 5-0, 4-4] = [2, 5, 0] -> freeway 1, space_invaders 5.
        planted_on(&dir.path().join("reset-y"), "reset", 1, Y, &[[3.0, 0.0, 0.0], [0.0, 5.0, 0.0], [1.0, 0.0, 4.0]], c),
        // Finetune: constant -> 0.
        planted_on(&dir.path().join("finetune-y"), "finetune", 1, Y, &[[2.0; 3]; 3], c),
    ];
    let metrics: Vec<_> = runs.iter().map(|r| run_metrics(r, None, None).unwrap()).collect();
    let agg = aggregate(&metrics).unwrap();
    // Per method and game (breakout, freeway, space_invaders), the means over the runs that met it.
    let fame = [-0.5, (4.0 + 0.0) / 2.0, 2.0];
    let reset = [0.0, (0.0 + 1.0) / 2.0, 5.0];
    let finetune = [2.0, (3.0 + 0.0) / 2.0, 0.0];
    let sd = |g: usize| {
        let col = [fame[g], reset[g], finetune[g]];
        let mean = col.iter().sum::<f64>() / 3.0;
        (col.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / 3.0).sqrt()
    };
    let normalised = |row: [f64; 3]| (0..3).map(|g| row[g] / sd(g)).sum::<f64>() / 3.0;
    let got: BTreeMap<&str, f64> = agg.iter().map(|a| (a.method.as_str(), a.normalised_forgetting.unwrap())).collect();
    for (method, row) in [("fame", fame), ("reset", reset), ("finetune", finetune)] {
        assert!((got[method] - normalised(row)).abs() < 1e-12, "{method}: {} vs {}", got[method], normalised(row));
    }
    // FAME's by the numbers: sd breakout sqrt(3.5 / 3), freeway sqrt(3.5 / 9), space_invaders sqrt(38 / 9).
    let by_hand = (-0.5 / (3.5f64 / 3.0).sqrt() + 2.0 / (3.5f64 / 9.0).sqrt() + 2.0 / (38.0f64 / 9.0).sqrt()) / 3.0;
    assert!((got["fame"] - by_hand).abs() < 1e-12);
    assert_eq!(agg.iter().map(|a| a.runs).collect::<Vec<_>>(), [2, 2, 2]);
}

/// The numbers behind the figures are the numbers of the tables: each method's line is the mean over its
/// runs of what `fame metrics` gives per run, and the interval estimates are the aggregates' own.
#[test]
fn report_figures_are_the_numbers_of_the_tables() {
    let dir = tempfile::tempdir().unwrap();
    let ps = [P, P.map(|r| r.map(|v| v + 1.0)), [[4.0, 0.0, 4.0], [3.0, 6.0, 3.0], [6.0, 2.0, 4.0]]];
    let mut runs: Vec<RunDir> = ps.iter().enumerate().map(|(s, p)| planted(&dir.path().join(format!("fame{s}")), "fame", s as u64, p, [3.0, 2.0, 4.0])).collect();
    let reset = planted(&dir.path().join("reset0"), "reset", 0, &[[1.0; 3]; 3], [2.0, 2.0, 1.0]);
    runs.push(reset.clone());
    runs.push(planted(&dir.path().join("reset1"), "reset", 1, &[[2.0, 1.0, 1.0]; 3], [2.0, 2.0, 1.0]));
    let out = dir.path().join("report");
    fame_pipeline::report::report(&runs, Some(&reset), &out).unwrap();
    let figures: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(out.join("figures.json")).unwrap()).unwrap();
    let metrics: Vec<_> = runs.iter().map(|r| run_metrics(r, None, Some(&reset)).unwrap()).collect();
    let methods = aggregate(&metrics).unwrap();
    let close = |a: f64, b: f64| (a - b).abs() < 1e-9;

    // Figure 3 (left): after task j, the mean over FAME's runs of each run's mean over tasks 0..=j.
    let fame_line = &figures["figures"]["average_performance"]["chart"]["series"][0];
    assert_eq!(fame_line["name"], "fame (3 runs)");
    for j in 0..3 {
        let want = metrics[..3].iter().map(|m| m.matrix[j][..=j].iter().map(|v| v.unwrap()).sum::<f64>() / (j + 1) as f64).sum::<f64>() / 3.0;
        let point = &fame_line["points"][j];
        assert_eq!(point[0], (j + 1) as f64);
        assert!(close(point[1].as_f64().unwrap(), want), "after task {j}: {point} against {want}");
        let band = &fame_line["band"][j];
        assert!(band[0].as_f64().unwrap() <= want + 1e-9 && want <= band[1].as_f64().unwrap() + 1e-9, "{band}");
    }
    // The last point of the all-tasks line is the per-method mean of the table's average performance.
    let all = &figures["figures"]["average_performance_all_tasks"]["chart"]["series"][0]["points"][2][1];
    assert!(close(all.as_f64().unwrap(), methods[0].average_performance.mean), "{all}");

    // rliable's interval estimates: the IQM row is the per-method table's IQM and interval, exactly.
    let rows = figures["figures"]["interval_estimates"]["chart"]["rows"].as_array().unwrap();
    let panels = figures["figures"]["interval_estimates"]["chart"]["panels"].as_array().unwrap();
    assert_eq!(panels[1], "IQM");
    for (row, a) in rows.iter().zip(&methods) {
        assert_eq!(row["name"], format!("{} ({} runs)", a.method, a.runs));
        let iqm = &row["estimates"][1];
        let p = &a.average_performance;
        assert_eq!((iqm["point"].as_f64(), iqm["lower"].as_f64(), iqm["upper"].as_f64()), (Some(p.iqm), Some(p.iqm_lower), Some(p.iqm_upper)));
        assert!(close(row["estimates"][2]["point"].as_f64().unwrap(), p.mean), "the mean panel");
    }
    // Probability of improvement: the figure's row is the table's row.
    let md = std::fs::read_to_string(out.join("report.md")).unwrap();
    let poi = &figures["figures"]["probability_of_improvement"]["chart"]["rows"][0];
    assert_eq!(poi["name"], "fame > reset");
    let e = &poi["estimates"][0];
    let row = format!("| fame | reset | {:.2} [{:.2}, {:.2}] |", e["point"].as_f64().unwrap(), e["lower"].as_f64().unwrap(), e["upper"].as_f64().unwrap());
    assert!(md.contains(&row), "{row} in {md}");
    // The performance profile at tau = 0: the share of FAME's final scores above 0 (all nine).
    let profile = &figures["figures"]["performance_profile"]["chart"];
    assert_eq!(profile["steps"], true);
    let at0 = &profile["series"][0]["points"][0];
    let share = metrics[..3].iter().flat_map(|m| m.performance.iter()).filter(|v| **v > 0.0).count() as f64 / 9.0;
    assert_eq!((at0[0].as_f64(), at0[1].as_f64()), (Some(0.0), Some(share)));

    // Per-run lines on request: every run, in its method's colour, the legend naming each method once.
    let out = dir.path().join("report-runs");
    let pairs: Vec<_> = runs.iter().map(|r| (r.clone(), Some(reset.clone()))).collect();
    let opts = fame_pipeline::report::FigureOptions { per_run: true, ..Default::default() };
    fame_pipeline::report::report_pairs(&pairs, &out, &opts).unwrap();
    let figures: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(out.join("figures.json")).unwrap()).unwrap();
    let lines = figures["figures"]["learning_curves"]["chart"]["series"].as_array().unwrap().clone();
    assert_eq!(lines.len(), 5);
    assert_eq!(lines.iter().filter(|s| s["legend"] == true).count(), 2);
    assert_eq!(lines.iter().map(|s| s["colour"].as_u64().unwrap()).collect::<Vec<_>>(), [0, 0, 0, 1, 1]);
}
