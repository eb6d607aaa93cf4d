//! End to end: `fame run` on a tiny native-MinAtar sequence, killed mid-task and resumed, equals the same run
//! never stopped; `fame integrate` with another divergence writes a variant and leaves the run untouched;
//! bad configs fail with a message naming the file and the field.

mod common;

use common::{eval_rows, fame, outcome, text};
use fame_storage::{Checkpoints, Learner, Manifest, RunDir, Status};

const CONFIG: &str = r#"
name = "tiny"
seed = 3
sequence = ["minatar/breakout?obs=shared7", "minatar/space_invaders?obs=shared7", "minatar/freeway?obs=shared7"]
steps_per_task = 2500

[learner]
preset = "minatar"
learning_starts = 200
epsilon = 0.1
lr = 0.001

[warmup]
steps = 150
bc_steps = 400

[meta]
last_n = 500
epochs = 3

[eval]
episodes = 3
episode_cap = 60
"#;


#[test]
fn a_killed_run_resumes_to_the_same_result_and_variants_leave_the_run_alone() {
    let dir = tempfile::tempdir().unwrap();
    let config = dir.path().join("tiny.toml");
    std::fs::write(&config, CONFIG).unwrap();
    let whole = dir.path().join("whole");
    let out = fame(&["run", config.to_str().unwrap(), "--out", whole.to_str().unwrap()]);
    assert!(out.status.success(), "{}", text(&out));
    let summary = text(&out);
    assert!(summary.contains("meta@end") && summary.contains("average performance"), "{summary}");

    // The same run, killed while task 1 trains, then resumed.
    let stopped = dir.path().join("stopped");
    common::run_killed_at(&config, &stopped, "warmup/task=01.json");
    let m = Manifest::load(&RunDir::new(&stopped)).unwrap();
    assert_eq!(m.sequence[0].status, Status::Complete);
    assert_ne!(m.sequence[1].status, Status::Complete, "killed before task 1 finished");
    // A second start without --resume refuses to overwrite.
    let again = fame(&["run", config.to_str().unwrap(), "--out", stopped.to_str().unwrap()]);
    assert!(!again.status.success() && text(&again).contains("--resume"), "{}", text(&again));
    let resumed = fame(&["run", config.to_str().unwrap(), "--out", stopped.to_str().unwrap(), "--resume"]);
    assert!(resumed.status.success(), "{}", text(&resumed));
    let (a, b) = (outcome(&RunDir::new(&whole)), outcome(&RunDir::new(&stopped)));
    assert_eq!(a.steps.len(), 3 * 2500);
    assert_eq!(a.checkpoints.len(), 6, "fast and meta after each of 3 tasks");
    assert_eq!(a.evals.len(), 6 * 3 * 3, "6 checkpoints x 3 tasks x 3 episodes");
    assert!(a.steps == b.steps, "steps differ after resume");
    assert!(a.evals == b.evals, "evaluations differ after resume");
    assert!(a.checkpoints == b.checkpoints, "checkpoints differ after resume");
    assert_eq!(a.warmup, b.warmup);
    // Warm-up steps are labelled by candidate and count against the budget.
    let warm: Vec<_> = a.steps.iter().filter(|s| s.2 == 1 && s.3 == "warmup").collect();
    assert_eq!(warm.len(), 3 * 150, "three candidates x 150 steps in task 1");
    for l in ["fast", "meta", "fresh"] {
        assert_eq!(warm.iter().filter(|s| s.4 == l).count(), 150, "{l}");
    }

    // Another divergence, offline, into a variant.
    let run = RunDir::new(&whole);
    let meta_before = std::fs::read(Checkpoints::new(&run).dir(Learner::Meta, 2).join("model.safetensors")).unwrap();
    let evals_before = a.evals.clone();
    let out = fame(&["integrate", whole.to_str().unwrap(), "--divergence", "q-l2", "--variant", "ql2"]);
    assert!(out.status.success(), "{}", text(&out));
    assert!(text(&out).contains("after task 2"), "{}", text(&out));
    let variant = run.variant("ql2");
    assert_eq!(Checkpoints::new(&variant).list().unwrap().len(), 3, "three meta learners in the variant");
    let v = eval_rows(&variant);
    assert_eq!(v.len(), 3 * 3 * 3);
    assert!(v.iter().all(|e| e.0 == "meta"));
    assert_eq!(std::fs::read(Checkpoints::new(&run).dir(Learner::Meta, 2).join("model.safetensors")).unwrap(), meta_before);
    assert_eq!(outcome(&run).evals, evals_before, "the run's own evaluations are untouched");
    // Integrating in place over existing meta learners is refused.
    let out = fame(&["integrate", whole.to_str().unwrap(), "--divergence", "kl"]);
    assert!(!out.status.success() && text(&out).contains("--variant"), "{}", text(&out));
    // WD is for Gaussian policies.
    let out = fame(&["integrate", whole.to_str().unwrap(), "--divergence", "wd", "--variant", "wd"]);
    assert!(!out.status.success() && text(&out).contains("SAC"), "{}", text(&out));
    // A curated variant with a smaller N is used by its integration.
    let out = fame(&["curate", whole.to_str().unwrap(), "--last-n", "100", "--variant", "n100"]);
    assert!(out.status.success(), "{}", text(&out));
    assert!(text(&out).contains("after task 2: 300 samples"), "{}", text(&out));
    let out = fame(&["integrate", whole.to_str().unwrap(), "--divergence", "kl", "--variant", "n100"]);
    assert!(out.status.success(), "{}", text(&out));
    assert!(text(&out).contains("300 samples from 3 tasks"), "{}", text(&out));
}

#[test]
fn largebuffer_and_finetune_baselines_run_on_the_same_pipeline() {
    let dir = tempfile::tempdir().unwrap();
    let config = dir.path().join("tiny.toml");
    // MultiHead with its trunk and heads carried from task to task (`start = "previous"`; the default
    // re-creates the network at every task: tests/fidelity.rs).
    let text_cfg = CONFIG.replace("steps_per_task = 2500", "steps_per_task = 1200\ntasks = 2").replace("lr = 0.001", "lr = 0.001\nreplay_capacity = 5000")
        + "\n[multihead]\nstart = \"previous\"\n";
    std::fs::write(&config, text_cfg).unwrap();
    for method in ["largebuffer", "finetune", "multihead"] {
        let out = dir.path().join(method);
        let r = fame(&["run", config.to_str().unwrap(), "--method", method, "--out", out.to_str().unwrap()]);
        assert!(r.status.success(), "{method}: {}", text(&r));
        let run = RunDir::new(&out);
        let o = outcome(&run);
        assert_eq!(o.steps.len(), 2 * 1200, "{method}: no warm-up steps, the whole budget trains");
        assert!(o.steps.iter().all(|s| s.3 == "train" && s.4 == "fast"));
        assert_eq!(o.checkpoints.len(), 2, "{method}: fast checkpoints only");
        assert_eq!(Manifest::load(&run).unwrap().method, method);
        assert!(!run.root().join("meta_buffer").exists());
    }
    // MultiHead: the trunk carries over, each task keeps its own head; task 0's head is not trained on task 1.
    let run = RunDir::new(dir.path().join("multihead"));
    let tensors = |k: u16| -> std::collections::BTreeMap<String, Vec<u8>> {
        Checkpoints::new(&run).get(Learner::Fast, k).unwrap().unwrap().load().unwrap().into_iter().map(|t| (t.name, t.data)).collect()
    };
    let (t0, t1) = (tensors(0), tensors(1));
    assert!(t0.contains_key("heads.0.weight") && !t0.contains_key("heads.1.weight"));
    assert_eq!(t0["heads.0.weight"], t0["head.weight"]);
    assert_eq!(t1["heads.0.weight"], t0["head.weight"], "head 0 untouched while task 1 trains");
    assert_eq!(t1["heads.1.weight"], t1["head.weight"]);
    assert_ne!(t1["heads.1.weight"], t0["head.weight"]);
    assert_ne!(t1["fc.weight"], t0["fc.weight"], "the shared trunk trains on");
    // Through ONNX Runtime each task plays with its own head (`model-task=NN.onnx`), as in the loop.
    let before = eval_rows(&run);
    let r = fame(&["eval", run.root().to_str().unwrap()]);
    assert!(r.status.success(), "{}", text(&r));
    assert!(Checkpoints::new(&run).dir(Learner::Fast, 1).join("model-task=00.onnx").exists());
    let after = eval_rows(&run);
    assert_eq!(before, after, "ort evaluation of the MultiHead checkpoints equals the loop's");
    let r = fame(&["run", config.to_str().unwrap(), "--method", "average"]);
    assert!(!r.status.success() && text(&r).contains("average runs SAC only"), "{}", text(&r));
}

/// PackNet on the same pipeline, over DQN, on breakout, space_invaders and breakout again: each task owns
/// a third of every weight tensor, the tensors of a checkpoint are the network, the owners and one head per
/// task position; what the loop's evaluation measures of task i after later tasks equals what it measured
/// at the end of task i (zero forgetting, measured: the same episodes, return for return), until the task
/// comes back and trains again; ONNX Runtime plays every task's model as the loop does; a killed run
/// resumes to the same result.
#[test]
fn packnet_holds_each_tasks_network_and_resumes() {
    let dir = tempfile::tempdir().unwrap();
    let config = dir.path().join("packnet.toml");
    let text_cfg = CONFIG
        .replace("steps_per_task = 2500", "steps_per_task = 1000\nmethod = \"packnet\"")
        .replace("\"minatar/freeway?obs=shared7\"", "\"minatar/breakout?obs=shared7\"")
        + "\n[packnet]\nretrain_fraction = 0.3\n";
    std::fs::write(&config, text_cfg).unwrap();
    let whole = dir.path().join("whole");
    let r = fame(&["run", config.to_str().unwrap(), "--out", whole.to_str().unwrap()]);
    assert!(r.status.success(), "{}", text(&r));
    assert!(text(&r).contains("PackNet kept 33.3% of the weights for this task"), "{}", text(&r));
    let run = RunDir::new(&whole);
    let m = Manifest::load(&run).unwrap();
    assert_eq!(
        m.config["packnet"],
        serde_json::json!({"critics": "fresh", "free_weights": "restore", "masks": "after-clip", "retrain_fraction": 0.3, "share": 1.0 / 3.0})
    );
    assert_eq!(m.sequence.iter().map(|t| t.task_index).collect::<Vec<_>>(), [0, 1, 0]);
    let o = outcome(&run);
    assert_eq!(o.steps.len(), 3 * 1000, "no warm-up: the whole budget trains");
    assert_eq!(o.checkpoints.len(), 3, "fast checkpoints only");
    let tensors = |k: u16| -> std::collections::BTreeMap<String, Vec<f32>> {
        let ckpt = Checkpoints::new(&run).get(Learner::Fast, k).unwrap().unwrap();
        ckpt.load().unwrap().into_iter().map(|t| (t.name.clone(), t.to_f32().unwrap())).collect()
    };
    let last = tensors(2);
    let mut names: Vec<&str> = last.keys().map(String::as_str).collect();
    names.sort();
    let heads = |p: u16| [format!("packnet.head.{p}.head.bias"), format!("packnet.head.{p}.head.weight")];
    let mut want: Vec<String> = ["conv.bias", "conv.weight", "fc.bias", "fc.weight", "head.bias", "head.weight"].map(String::from).to_vec();
    want.extend((0..3).flat_map(heads));
    want.extend(["packnet.owner.conv.weight", "packnet.owner.fc.weight"].map(String::from));
    want.sort();
    assert_eq!(names, want);
    for w in ["conv.weight", "fc.weight"] {
        let owners = &last[&format!("packnet.owner.{w}")];
        let third = (owners.len() as f64 / 3.0).round() as usize;
        let own = |task: f32| owners.iter().filter(|&&o| o == task).count();
        // A third each, as far as the weights go: the last task keeps what is left.
        assert_eq!([own(1.0), own(2.0), own(3.0)], [third, third, (owners.len() - 2 * third).min(third)], "{w}");
    }
    assert_eq!(last["packnet.head.2.head.weight"], last["head.weight"], "the checkpoint plays its own task's head");
    assert_eq!(tensors(1)["packnet.head.0.head.weight"], tensors(0)["head.weight"], "head 0 held while task 1 trains");

    // Zero forgetting, measured: each checkpoint plays an earlier task's episodes exactly as that task's own
    // checkpoint did, until the task trains again (breakout at position 2).
    let rows = |ckpt: u16, task: u16| -> Vec<(u32, f64, u32)> {
        o.evals.iter().filter(|r| r.0 == "fast" && r.1 == ckpt && r.2 == task).map(|r| (r.3, r.4, r.5)).collect()
    };
    assert_eq!(rows(1, 0), rows(0, 0), "breakout after space_invaders");
    assert_eq!(rows(2, 1), rows(1, 1), "space_invaders after breakout again");
    // Through ONNX Runtime each task plays its own model (`model-task=NN.onnx`), as in the loop.
    let r = fame(&["eval", whole.to_str().unwrap()]);
    assert!(r.status.success(), "{}", text(&r));
    for task in ["model-task=00.onnx", "model-task=01.onnx"] {
        assert!(Checkpoints::new(&run).dir(Learner::Fast, 2).join(task).exists(), "{task}");
    }
    assert_eq!(eval_rows(&run), o.evals, "ort evaluation of every task's PackNet model equals the loop's");
    let r = fame(&["integrate", whole.to_str().unwrap(), "--divergence", "kl", "--variant", "kl"]);
    assert!(!r.status.success(), "{}", text(&r));

    let stopped = dir.path().join("stopped");
    common::run_killed_at(&config, &stopped, "checkpoints/fast/task=01");
    let resumed = fame(&["run", config.to_str().unwrap(), "--out", stopped.to_str().unwrap(), "--resume"]);
    assert!(resumed.status.success(), "{}", text(&resumed));
    assert_eq!(outcome(&RunDir::new(&stopped)), o, "a resumed PackNet run differs");
}

/// PT-DQN on the same pipeline: the fast checkpoint holds both networks, the meta checkpoint the permanent
/// one alone (the same tensors), the permanent network changes only by consolidation and goes on to the next
/// task, ONNX Runtime's evaluation of both equals the loop's, and a killed run resumes to the same result.
#[test]
fn pt_dqn_stores_both_functions_and_resumes() {
    let dir = tempfile::tempdir().unwrap();
    let config = dir.path().join("pt.toml");
    let text_cfg = CONFIG.replace("steps_per_task = 2500", "steps_per_task = 1200\ntasks = 2\nmethod = \"ptdqn\"")
        + "\n[ptdqn]\nconsolidate_every = 500\npermanent_lr = 0.001\n";
    std::fs::write(&config, text_cfg).unwrap();
    let whole = dir.path().join("whole");
    let r = fame(&["run", config.to_str().unwrap(), "--out", whole.to_str().unwrap()]);
    assert!(r.status.success(), "{}", text(&r));
    assert!(text(&r).contains("2 consolidations, the last on 500 states"), "{}", text(&r));
    let run = RunDir::new(&whole);
    let m = Manifest::load(&run).unwrap();
    assert_eq!(
        m.config["ptdqn"],
        serde_json::json!({"consolidate_every": 500, "decay": 0.75, "distillation": "taken-action", "permanent_lr": 0.001, "reset_transient": true})
    );
    let o = outcome(&run);
    assert_eq!(o.steps.len(), 2 * 1200, "no warm-up: the whole budget trains");
    assert_eq!(o.checkpoints.len(), 4, "fast (P + T) and meta (P) after each task");
    let tensors = |role: Learner, k: u16| -> std::collections::BTreeMap<String, Vec<u8>> {
        Checkpoints::new(&run).get(role, k).unwrap().unwrap().load().unwrap().into_iter().map(|t| (t.name, t.data)).collect()
    };
    for k in 0..2 {
        let (fast, meta) = (tensors(Learner::Fast, k), tensors(Learner::Meta, k));
        assert_eq!(fast.len(), 12);
        assert_eq!(meta.len(), 6);
        for (name, data) in &meta {
            assert_eq!(&fast[&format!("permanent.{name}")], data, "task {k}: the meta checkpoint is the permanent network");
        }
        let card = Checkpoints::new(&run).get(Learner::Fast, k).unwrap().unwrap().card;
        assert_eq!((card.learner.as_str(), card.network["kind"].as_str()), ("ptdqn", Some("minatar-pt-qnet")));
        assert_eq!((card.network["conv_channels"].as_u64(), card.network["hidden"].as_u64()), (Some(8), Some(64)), "half the minatar preset");
    }
    assert_ne!(tensors(Learner::Meta, 1), tensors(Learner::Meta, 0), "P consolidates on task 1 too");
    // Both functions are evaluated on every task, in the loop and through ONNX Runtime alike.
    let before = eval_rows(&run);
    assert_eq!(before.len(), 4 * 2 * 3);
    let r = fame(&["eval", whole.to_str().unwrap()]);
    assert!(r.status.success(), "{}", text(&r));
    let after = eval_rows(&run);
    assert_eq!(before, after, "ort evaluation of P + T and of P equals the loop's");
    let fast = fame(&["metrics", whole.to_str().unwrap(), "--learner", "fast", "--format", "json"]);
    assert!(fast.status.success() && text(&fast).contains("\"learner\": \"fast\""), "{}", text(&fast));
    let r = fame(&["integrate", whole.to_str().unwrap(), "--divergence", "kl", "--variant", "kl"]);
    assert!(!r.status.success() && text(&r).contains("PT-DQN"), "{}", text(&r));

    let stopped = dir.path().join("stopped");
    common::run_killed_at(&config, &stopped, "checkpoints/meta/task=00");
    let resumed = fame(&["run", config.to_str().unwrap(), "--out", stopped.to_str().unwrap(), "--resume"]);
    assert!(resumed.status.success(), "{}", text(&resumed));
    let b = outcome(&RunDir::new(&stopped));
    assert!(o.steps == b.steps && o.evals == b.evals && o.checkpoints == b.checkpoints, "a resumed PT-DQN run differs");
}

#[test]
fn bad_configs_name_the_file_and_the_field() {
    let dir = tempfile::tempdir().unwrap();
    let config = dir.path().join("bad.toml");
    std::fs::write(&config, "sequence = [\"minatar/breakout\", \"minatar/seaquest\"]\nsteps_per_task = 5000\n[warmup]\nsteps = 10\n").unwrap();
    let out = fame(&["run", config.to_str().unwrap(), "--out", dir.path().join("r").to_str().unwrap()]);
    assert!(!out.status.success());
    assert!(text(&out).contains("share") && text(&out).contains("obs=shared7"), "{}", text(&out));
    std::fs::write(&config, "sequence = \"minatar-1\"\n[meta]\nepochz = 3\n").unwrap();
    let out = fame(&["run", config.to_str().unwrap()]);
    assert!(!out.status.success());
    assert!(text(&out).contains("bad.toml") && text(&out).contains("epochz"), "{}", text(&out));
    let out = fame(&["run", dir.path().join("missing.toml").to_str().unwrap()]);
    assert!(!out.status.success() && text(&out).contains("missing.toml"), "{}", text(&out));
}

#[test]
fn train_is_a_one_task_run() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("t");
    let r = fame(&["train", "--env", "minatar/breakout?obs=shared7", "--preset", "minatar", "--steps", "2000", "--seed", "4", "--out", out.to_str().unwrap()]);
    assert!(r.status.success(), "{}", text(&r));
    let run = RunDir::new(&out);
    let m = Manifest::load(&run).unwrap();
    assert_eq!((m.method.as_str(), m.seed, m.sequence.len(), m.status), ("reset", 4, 1, Status::Complete));
    assert_eq!(Checkpoints::new(&run).list().unwrap().len(), 1);
    assert_eq!(eval_rows(&run).len(), 10, "the fast learner evaluated on its task");
    let r = fame(&["train", "--env", "minatar/breakout", "--algo", "sac", "--steps", "10", "--out", dir.path().join("s").to_str().unwrap()]);
    assert!(!r.status.success() && text(&r).contains("SAC needs a 1-D f32 box observation") && !text(&r).contains("config config"), "{}", text(&r));
    // PPO trains through `fame train` (tests/train_ppo.rs), but the Nature CNN of preset paper takes ALE's
    // u8 (C, H, W) frames, not MinAtar's boolean planes.
    let r = fame(&["train", "--env", "minatar/breakout", "--algo", "ppo", "--preset", "paper", "--steps", "16", "--out", dir.path().join("p").to_str().unwrap()]);
    assert!(!r.status.success() && text(&r).contains("Nature CNN needs u8 image observations") && !text(&r).contains("config config"), "{}", text(&r));
    assert!(!dir.path().join("p").join("manifest.json").exists(), "nothing is written for a learner that cannot take the task");
}

/// Every `evals` row with its checkpoint's step, sorted.
fn eval_rows_with_steps(run: &RunDir) -> Vec<(String, u16, Option<u64>, u16, u32, f64)> {
    let mut rows = Vec::new();
    for b in fame_storage::batches(run, fame_storage::Table::Evals).unwrap() {
        let b = b.unwrap();
        for r in fame_storage::BatchRows::new(fame_storage::Table::Evals, &b).unwrap().iter::<fame_storage::EvalRow>() {
            let r = r.unwrap();
            rows.push((r.checkpoint_role.to_string(), r.checkpoint_task_position, r.checkpoint_step, r.eval_task_position, r.episode, r.episode_return));
        }
    }
    rows.sort_by(|a, b| a.partial_cmp(b).unwrap());
    rows
}

/// `eval.checkpoint_every`: intermediate fast checkpoints within each task, evaluated on every task by the
/// loop and by ONNX Runtime alike, exported, the evaluation curves and their forward transfer from them,
/// and a run killed between two of them resumes to the same result.
#[test]
fn intermediate_checkpoints_give_evaluation_curves() {
    let dir = tempfile::tempdir().unwrap();
    let config = dir.path().join("every.toml");
    let cfg = CONFIG.replace("steps_per_task = 2500", "steps_per_task = 1000\ntasks = 2").replace("episode_cap = 60", "episode_cap = 60\ncheckpoint_every = 400");
    std::fs::write(&config, &cfg).unwrap();
    let whole = dir.path().join("whole");
    let r = fame(&["run", config.to_str().unwrap(), "--out", whole.to_str().unwrap()]);
    assert!(r.status.success(), "{}", text(&r));
    let run = RunDir::new(&whole);
    let listed: Vec<(String, u16, Option<u64>)> =
        Checkpoints::new(&run).list().unwrap().iter().map(|c| (c.card.role.clone(), c.card.task_position, c.card.step)).collect();
    let f = |k: u16, s: Option<u64>| ("fast".to_string(), k, s);
    let m = |k: u16| ("meta".to_string(), k, None);
    // Steps 400 and 800 of each task (warm-up included): the meta learner changes only at a task's end.
    assert_eq!(listed, vec![f(0, Some(400)), f(0, Some(800)), f(0, None), f(1, Some(400)), f(1, Some(800)), f(1, None), m(0), m(1)]);
    assert!(whole.join("checkpoints/fast/task=01/step=0000800/model.safetensors").exists());
    let rows = eval_rows_with_steps(&run);
    assert_eq!(rows.len(), 8 * 2 * 3, "8 checkpoints x 2 tasks x 3 episodes");
    assert_eq!(rows.iter().filter(|r| r.2 == Some(400)).count(), 2 * 2 * 3);

    // Through ONNX Runtime: every checkpoint exported, intermediate ones included, and evaluated as in the loop.
    let r = fame(&["eval", whole.to_str().unwrap()]);
    assert!(r.status.success(), "{}", text(&r));
    assert!(whole.join("checkpoints/fast/task=00/step=0000400/model.onnx").exists());
    assert_eq!(eval_rows_with_steps(&run), rows, "ONNX Runtime's evaluation of every checkpoint equals the loop's");

    // The curves: the fast learner's average performance at each of its 6 checkpoints, and forward transfer
    // from its evaluation curves against a Reset run sampled alike, beside the training-curve one.
    let reset_cfg = dir.path().join("reset.toml");
    std::fs::write(&reset_cfg, cfg.replace("name = \"tiny\"", "name = \"tiny\"\nmethod = \"reset\"")).unwrap();
    let reset = dir.path().join("reset");
    let r = fame(&["run", reset_cfg.to_str().unwrap(), "--out", reset.to_str().unwrap()]);
    assert!(r.status.success(), "{}", text(&r));
    let args = ["metrics", whole.to_str().unwrap(), "--reference", reset.to_str().unwrap(), "--learner", "fast", "--curves", "eval", "--format", "json"];
    let r = fame(&args);
    assert!(r.status.success(), "{}", text(&r));
    let json: serde_json::Value = serde_json::from_slice(&r.stdout).unwrap();
    let m = &json["runs"][0];
    assert_eq!(m["forward_transfer_curves"], "eval");
    assert_eq!(m["forward_transfer"], m["forward_transfer_eval"]);
    assert_eq!(m["forward_transfer_eval_per_task"].as_array().unwrap().len(), 2);
    let steps: Vec<u64> = m["performance_curve"].as_array().unwrap().iter().map(|p| p["run_step"].as_u64().unwrap()).collect();
    assert_eq!(steps, vec![400, 800, 1000, 1400, 1800, 2000]);
    // The curve's point at task 0's end is the mean of the fast learner's end-of-task row.
    let p00 = |eval: u16| rows.iter().filter(|r| r.0 == "fast" && r.1 == 0 && r.2.is_none() && r.3 == eval).map(|r| r.5).sum::<f64>() / 3.0;
    let want = (p00(0) + p00(1)) / 2.0;
    assert!((m["performance_curve"][2]["all_tasks"].as_f64().unwrap() - want).abs() < 1e-9);
    assert!((m["performance_curve"][2]["seen_tasks"].as_f64().unwrap() - p00(0)).abs() < 1e-9);

    // Killed after task 1's first intermediate checkpoint, resumed: the same checkpoints and evaluations.
    let stopped = dir.path().join("stopped");
    common::run_killed_at(&config, &stopped, "checkpoints/fast/task=01/step=0000400");
    let resumed = fame(&["run", config.to_str().unwrap(), "--out", stopped.to_str().unwrap(), "--resume"]);
    assert!(resumed.status.success(), "{}", text(&resumed));
    let stopped = RunDir::new(&stopped);
    assert_eq!(eval_rows_with_steps(&stopped).len(), rows.len());
    let (a, b) = (outcome(&run), outcome(&stopped));
    assert!(a.steps == b.steps && a.checkpoints == b.checkpoints, "a resumed run with intermediate checkpoints differs");
}

/// The methods that keep a policy per task (PackNet's owners, MultiHead's heads) store it in their
/// intermediate checkpoints too: ONNX Runtime's evaluation of every per-task model of every checkpoint,
/// intermediate ones included (PackNet's before and after its pruning), equals the loop's.
#[test]
fn per_task_policies_of_intermediate_checkpoints_play_through_onnx_runtime() {
    let dir = tempfile::tempdir().unwrap();
    for method in ["packnet", "multihead"] {
        let config = dir.path().join(format!("{method}.toml"));
        let cfg = CONFIG
            .replace("steps_per_task = 2500", &format!("steps_per_task = 600\ntasks = 2\nmethod = \"{method}\""))
            .replace("episode_cap = 60", "episode_cap = 60\ncheckpoint_every = 200")
            + "\n[packnet]\nretrain_fraction = 0.4\n";
        // MultiHead with its heads carried (`start = "previous"`), so task 1's checkpoints hold task 0's head.
        let cfg = if method == "packnet" { cfg } else { cfg.replace("\n[packnet]\nretrain_fraction = 0.4\n", "\n[multihead]\nstart = \"previous\"\n") };
        std::fs::write(&config, cfg).unwrap();
        let out = dir.path().join(method);
        let r = fame(&["run", config.to_str().unwrap(), "--out", out.to_str().unwrap()]);
        assert!(r.status.success(), "{method}: {}", text(&r));
        let run = RunDir::new(&out);
        let loop_rows = eval_rows_with_steps(&run);
        // 2 tasks x (2 intermediate + 1 end) fast checkpoints x 2 eval tasks x 3 episodes.
        assert_eq!(loop_rows.len(), 2 * 3 * 2 * 3, "{method}");
        let r = fame(&["eval", out.to_str().unwrap()]);
        assert!(r.status.success(), "{method}: {}", text(&r));
        assert!(out.join("checkpoints/fast/task=01/step=0000200/model-task=00.onnx").exists(), "{method}");
        assert_eq!(eval_rows_with_steps(&run), loop_rows, "{method}: ONNX Runtime's evaluation differs from the loop's");
        // Task 0's network (PackNet: its owned weights; MultiHead: its head) plays within task 1 as at its end.
        let on_task_0 = |k: u16, step: Option<u64>| -> Vec<(u32, f64)> {
            loop_rows.iter().filter(|r| r.1 == k && r.2 == step && r.3 == 0).map(|r| (r.4, r.5)).collect()
        };
        if method == "packnet" {
            for step in [Some(200), Some(400), None] {
                assert_eq!(on_task_0(1, step), on_task_0(0, None), "packnet: task 0 at task 1's {step:?}");
            }
        }
    }
}
