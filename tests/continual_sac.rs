//! End to end, policy-based FAME (paper section 3.2): `fame run` with SAC on two Meta-World tasks through
//! the gymnasium bridge, FAME-WD integration of the meta actor; then FAME-KL offline as a variant, the
//! export of every SAC checkpoint to ONNX and its evaluation through ONNX Runtime, equal to the loop's.

mod common;

use std::collections::BTreeMap;

use common::{eval_rows, fame, json, text};
use fame_storage::{Checkpoints, Learner, Manifest, RunDir, Status};

const CONFIG: &str = include_str!("fixtures/sac-tiny.toml");

#[test]
fn sac_fame_wd_runs_and_kl_is_one_offline_command() {
    let dir = tempfile::tempdir().unwrap();
    let config = dir.path().join("sac.toml");
    std::fs::write(&config, CONFIG).unwrap();
    let out = dir.path().join("run");
    let r = fame(&["run", config.to_str().unwrap(), "--out", out.to_str().unwrap()]);
    assert!(r.status.success(), "{}", text(&r));
    let run = RunDir::new(&out);
    let m = Manifest::load(&run).unwrap();
    assert_eq!((m.status, m.sequence.len()), (Status::Complete, 2));

    // The fast checkpoint holds the whole agent, the meta checkpoint the actor alone.
    let ckpts = Checkpoints::new(&run);
    let fast = ckpts.get(Learner::Fast, 1).unwrap().unwrap();
    let meta = ckpts.get(Learner::Meta, 1).unwrap().unwrap();
    assert_eq!((fast.card.learner.as_str(), fast.card.network["kind"].as_str()), ("sac", Some("sac")));
    assert_eq!(meta.card.network["kind"].as_str(), Some("sac-actor"));
    let names = |c: &fame_storage::Checkpoint| c.load().unwrap().into_iter().map(|t| t.name).collect::<Vec<_>>();
    assert!(names(&fast).iter().any(|n| n.starts_with("q1.")) && names(&fast).contains(&"log_alpha".to_string()));
    assert!(names(&meta).iter().all(|n| n.starts_with("actor.")), "{:?}", names(&meta));

    // The warm-up of task 1 played the meta actor and a fresh agent (SAC's candidates in the authors'
    // code), one 200-step episode each, and decided; the previous fast agent did not play.
    let w = json(out.join("warmup/task=01.json"));
    for (c, n) in [("fast", 0), ("meta", 1), ("reset", 1)] {
        assert_eq!(w["returns"][c].as_array().map(|a| a.len()), Some(n), "{c}: {w}");
    }
    assert!(w["decision"]["choice"] != "fast" && w["decision"]["reason"].as_str().unwrap().contains("not a candidate"), "{w}");
    assert_eq!(m.config["warmup"]["candidates"], "meta-fresh");
    // WD integration: targets from teachers, both tasks in the buffer after task 1.
    let i = json(out.join("integration/after_task=01.json"));
    assert_eq!(i["divergence"]["divergence"], "wd", "{i}");
    assert_eq!(i["tasks"], 2);
    assert!(i["loss_after"].as_f64().unwrap() < i["loss_before"].as_f64().unwrap(), "{i}");
    let evals = eval_rows(&run);
    assert_eq!(evals.len(), 2 * 2 * 2 * 2, "fast and meta x 2 checkpoints x 2 tasks x 2 episodes");

    // FAME-KL from the same stored buffers and checkpoints, into a variant; the run is untouched.
    let meta_before = std::fs::read(meta.dir.join("model.safetensors")).unwrap();
    let r = fame(&["integrate", out.to_str().unwrap(), "--divergence", "kl", "--variant", "kl"]);
    assert!(r.status.success(), "{}", text(&r));
    let kl = json(out.join("variants/kl/integration/after_task=01.json"));
    assert_eq!(kl["divergence"]["divergence"], "kl", "{kl}");
    assert_eq!(eval_rows(&run.variant("kl")).len(), 2 * 2 * 2, "the variant's two meta actors evaluated");
    assert_eq!(std::fs::read(meta.dir.join("model.safetensors")).unwrap(), meta_before);
    // Q-value regression needs a Q-network meta learner.
    let r = fame(&["integrate", out.to_str().unwrap(), "--divergence", "q-l2", "--variant", "q"]);
    assert!(!r.status.success() && text(&r).contains("use kl or wd"), "{}", text(&r));

    // Every SAC checkpoint exports to ONNX, and ONNX Runtime plays them as candle did in the loop.
    let r = fame(&["export", out.to_str().unwrap()]);
    assert!(r.status.success() && text(&r).contains("4 checkpoints exported"), "{}", text(&r));
    let r = fame(&["eval", out.to_str().unwrap()]);
    assert!(r.status.success(), "{}", text(&r));
    let again = eval_rows(&run);
    let before = evals;
    assert_eq!(again.len(), before.len());
    for (a, b) in again.iter().zip(&before) {
        assert_eq!((&a.0, a.1, a.2, a.3, a.5), (&b.0, b.1, b.2, b.3, b.5), "same episodes");
        // float32 graph vs candle: tiny differences in actions may move the return a little.
        assert!((a.4 - b.4).abs() <= 1e-3 * b.4.abs().max(1.0), "{a:?} vs {b:?}");
    }
}

#[test]
fn average_baseline_runs_on_sac_and_the_methods_check_their_learner() {
    let dir = tempfile::tempdir().unwrap();
    let config = dir.path().join("sac.toml");
    std::fs::write(&config, CONFIG.replace("steps_per_task = 1200", "steps_per_task = 600").replace("steps = 200\n", "steps = 100\n")).unwrap();
    let out = dir.path().join("avg");
    let r = fame(&["run", config.to_str().unwrap(), "--method", "average", "--out", out.to_str().unwrap()]);
    assert!(r.status.success(), "{}", text(&r));
    let run = RunDir::new(&out);
    let m = Manifest::load(&run).unwrap();
    assert_eq!((m.method.as_str(), m.status), ("average", Status::Complete));
    assert_eq!(Checkpoints::new(&run).list().unwrap().len(), 2, "fast checkpoints only");
    assert!(!out.join("warmup").exists() && !out.join("meta_buffer").exists());
    assert_eq!(eval_rows(&run).len(), 2 * 2 * 2);
    let r = fame(&["run", config.to_str().unwrap(), "--method", "multihead", "--out", dir.path().join("mh").to_str().unwrap()]);
    assert!(!r.status.success() && text(&r).contains("multihead runs DQN only"), "{}", text(&r));
}

/// PackNet (the paper's Meta-World baseline), CompoNet and ProgressiveNet over SAC: PackNet keeps the
/// actor's and the critics' output layers per task and owns and holds the other weights; CompoNet adds an
/// actor module per task over the held ones, ProgressiveNet an actor column with laterals from them. Either way the actor of task 0 after task 1 plays task 0's evaluation episodes
/// exactly as at the end of task 0 (zero forgetting, measured), in the loop and through ONNX Runtime alike.
#[test]
fn sac_packnet_componet_and_progressivenet_hold_the_first_tasks_actor() {
    let dir = tempfile::tempdir().unwrap();
    let config = dir.path().join("sac.toml");
    std::fs::write(&config, CONFIG.replace("steps_per_task = 1200", "steps_per_task = 600")).unwrap();
    for method in ["packnet", "componet", "progressivenet"] {
        let out = dir.path().join(method);
        let r = fame(&["run", config.to_str().unwrap(), "--method", method, "--out", out.to_str().unwrap()]);
        assert!(r.status.success(), "{method}: {}", text(&r));
        let run = RunDir::new(&out);
        let tensors = |k: u16| -> BTreeMap<String, Vec<u8>> {
            Checkpoints::new(&run).get(Learner::Fast, k).unwrap().unwrap().load().unwrap().into_iter().map(|t| (t.name, t.data)).collect()
        };
        let (first, second) = (tensors(0), tensors(1));
        if method == "packnet" {
            // The actor alone is packed (the authors' Meta-World PackNet): its heads kept per task, its
            // weights owned; the critics are each task's own.
            for head in ["actor.fc_mean.weight", "actor.fc_logstd.bias"] {
                assert!(second.contains_key(&format!("packnet.head.0.{head}")) && second.contains_key(&format!("packnet.head.1.{head}")), "{head}");
            }
            assert!(second.contains_key("packnet.owner.actor.fc1.weight") && !second.keys().any(|n| n.starts_with("packnet.owner.q") || n.starts_with("packnet.head.0.q")));
        } else {
            let card = Checkpoints::new(&run).get(Learner::Fast, 1).unwrap().unwrap().card;
            // ProgressiveNet's laterals go into the trunk alone (the actor's fc2), as its card says.
            let composition = Some(if method == "componet" { "componet" } else { "progressive-trunk" });
            assert_eq!((card.network["kind"].as_str(), card.network["columns"].as_u64(), card.network["composition"].as_str()), (Some("sac"), Some(2), composition), "{}", card.network);
            // Task 0's actor, held under its module's names; the critics are task 1's own.
            for (name, data) in first.iter().filter(|(n, _)| n.starts_with("actor.")) {
                assert_eq!(&second[&name.replacen("actor.", "actor.col0.", 1)], data, "{name} of task 0's module changed");
            }
            let own = if method == "componet" { ["actor.att_in.value.weight", "actor.policy_fc2.bias"] } else { ["actor.lateral0.fc2.weight", "actor.fc2.bias"] };
            assert!(own.iter().all(|n| second.contains_key(*n)), "{own:?}");
            assert_ne!(first["q1.fc3.weight"], second["q1.fc3.weight"]);
        }
        let evals = eval_rows(&run);
        let rows = |ckpt: u16, task: u16| -> Vec<(u32, f64, u32)> { evals.iter().filter(|r| r.1 == ckpt && r.2 == task).map(|r| (r.3, r.4, r.5)).collect() };
        assert_eq!(rows(1, 0), rows(0, 0), "{method}: reach after button-press");
        let r = fame(&["eval", out.to_str().unwrap()]);
        assert!(r.status.success(), "{method}: {}", text(&r));
        assert!(Checkpoints::new(&run).dir(Learner::Fast, 1).join("model-task=00.onnx").exists());
        let again = eval_rows(&run);
        assert_eq!(again.len(), evals.len());
        for (a, b) in again.iter().zip(&evals) {
            // float32 graph vs candle: tiny differences in actions may move the return a little.
            assert!((a.0 == b.0 && a.1 == b.1 && a.2 == b.2 && a.5 == b.5) && (a.4 - b.4).abs() <= 1e-3 * b.4.abs().max(1.0), "{method}: {a:?} vs {b:?}");
        }
        let ort = |ckpt: u16| -> Vec<f64> { again.iter().filter(|r| r.1 == ckpt && r.2 == 0).map(|r| r.4).collect() };
        assert_eq!(ort(1), ort(0), "{method}: task 0's ONNX model after task 1 plays as task 0's own checkpoint");
    }
}

/// Steps (index, episode, phase, learner, action and observation sums, reward), evaluations and checkpoint
/// tensors of a run: what a resumed run must reproduce.
fn outcome(run: &RunDir) -> (Vec<(u64, u64, String, String, f64, f64, f32)>, Vec<(String, u16, u16, u32, f64, u32)>, Vec<Vec<(String, Vec<u8>)>>) {
    let mut steps = Vec::new();
    for b in fame_storage::batches(run, fame_storage::Table::Steps).unwrap() {
        let b = b.unwrap();
        for r in fame_storage::BatchRows::new(fame_storage::Table::Steps, &b).unwrap().iter::<fame_storage::StepRow>() {
            let r = r.unwrap();
            let (fame_storage::Action::Continuous(a), fame_storage::Value::Floats(o)) = (r.action, r.observation) else { panic!("floats") };
            let sum = |v: &[f32]| v.iter().map(|&x| x as f64).sum::<f64>();
            steps.push((r.index, r.episode_index, r.phase.to_string(), r.learner.to_string(), sum(a), sum(o), r.reward));
        }
    }
    let evals = eval_rows(run);
    let ckpts = Checkpoints::new(run).list().unwrap().into_iter().map(|c| c.load().unwrap().into_iter().map(|t| (t.name, t.data)).collect()).collect();
    (steps, evals, ckpts)
}

#[test]
fn a_killed_sac_run_resumes_to_the_same_result() {
    let dir = tempfile::tempdir().unwrap();
    let config = dir.path().join("sac.toml");
    std::fs::write(&config, CONFIG.replace("steps_per_task = 1200", "steps_per_task = 900")).unwrap();
    let whole = dir.path().join("whole");
    let r = fame(&["run", config.to_str().unwrap(), "--out", whole.to_str().unwrap()]);
    assert!(r.status.success(), "{}", text(&r));
    let stopped = dir.path().join("stopped");
    common::run_killed_at(&config, &stopped, "warmup/task=01.json");
    assert_ne!(Manifest::load(&RunDir::new(&stopped)).unwrap().sequence[1].status, Status::Complete);
    let r = fame(&["run", config.to_str().unwrap(), "--out", stopped.to_str().unwrap(), "--resume"]);
    assert!(r.status.success(), "{}", text(&r));
    let (a, b) = (outcome(&RunDir::new(&whole)), outcome(&RunDir::new(&stopped)));
    assert_eq!(a.0.len(), 2 * 900);
    assert!(a.0 == b.0, "steps differ after resume");
    assert!(a.1 == b.1, "evaluations differ after resume");
    assert!(a.2 == b.2, "checkpoints differ after resume");
}

/// PackNet over SAC builds fresh critics at every task, as the authors' Meta-World code (one process per
/// task): after 100 steps of task 1, before the first update (`learning_starts` 200), its critics and
/// temperature are a Reset run's (the seed's fresh agent) and its actor is task 0's; `critics = "owned"`
/// (fame before definitions 2) carries the critics instead.
#[test]
fn sac_packnet_starts_the_critics_fresh() {
    let dir = tempfile::tempdir().unwrap();
    let config = dir.path().join("sac.toml");
    std::fs::write(&config, CONFIG.replace("steps_per_task = 1200", "steps_per_task = 600").replace("[eval]\n", "[eval]\ncheckpoint_every = 100\n")).unwrap();
    let owned = dir.path().join("owned.toml");
    std::fs::write(&owned, std::fs::read_to_string(&config).unwrap() + "\n[packnet]\ncritics = \"owned\"\n").unwrap();
    let tensors = |out: &std::path::Path, k: u16, step: Option<u64>| -> BTreeMap<String, Vec<u8>> {
        Checkpoints::new(&RunDir::new(out)).get_at(Learner::Fast, k, step).unwrap().unwrap().load().unwrap().into_iter().map(|t| (t.name, t.data)).collect()
    };
    let mut outs = BTreeMap::new();
    for (name, cfg, method) in [("packnet", &config, "packnet"), ("reset", &config, "reset"), ("owned", &owned, "packnet")] {
        let out = dir.path().join(name);
        let r = fame(&["run", cfg.to_str().unwrap(), "--method", method, "--out", out.to_str().unwrap()]);
        assert!(r.status.success(), "{name}: {}", text(&r));
        outs.insert(name, out);
    }
    let part = |t: &BTreeMap<String, Vec<u8>>, critic: bool| -> Vec<(String, Vec<u8>)> {
        t.iter().filter(|(n, _)| !n.starts_with("packnet.") && n.starts_with("actor.") != critic).map(|(n, v)| (n.clone(), v.clone())).collect()
    };
    let (packnet, reset) = (tensors(&outs["packnet"], 1, Some(100)), tensors(&outs["reset"], 1, Some(100)));
    assert_eq!(part(&packnet, true), part(&reset, true), "PackNet's critics and temperature at task 1 are the fresh agent's");
    assert_ne!(part(&packnet, false), part(&reset, false), "its actor is task 0's");
    let (owned1, owned0) = (tensors(&outs["owned"], 1, Some(100)), tensors(&outs["owned"], 0, None));
    // The critics' hidden layers (their output layers are per-task heads there).
    let q = |t: &BTreeMap<String, Vec<u8>>| t.iter().filter(|(n, _)| n.starts_with("q1.fc1") || n.starts_with("q1.fc2")).map(|(_, v)| v.clone()).collect::<Vec<_>>();
    assert_eq!(q(&owned1), q(&owned0), "critics = \"owned\" carries them");
}
