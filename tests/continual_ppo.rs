//! End to end, FAME over PPO (the paper's Atari-mode setting, here on CartPole for speed): `fame run` with
//! vectorised environments, the warm-up candidates played as blocks of vector steps, the categorical meta
//! policy integrated under KL after every task; a run killed during task 1 and resumed equals the
//! unstopped one; the same integration offline as a variant reproduces the loop's meta policies; every
//! checkpoint plays through ONNX Runtime as in the loop.

mod common;

use std::collections::BTreeMap;

use common::{eval_rows, fame, json, text};
use fame_storage::{batches, BatchRows, Checkpoints, Learner, Manifest, Phase, RunDir, Status, StepRow, Table};

const CONFIG: &str = include_str!("fixtures/ppo-tiny.toml");

/// Steps as (index, task, task step, episode, phase, learner, action, observation sum, reward).
type Step = (u64, u16, u64, u64, Phase, Learner, i64, f64, f32);

fn steps(run: &RunDir) -> Vec<Step> {
    let mut out = Vec::new();
    for b in batches(run, Table::Steps).unwrap() {
        let b = b.unwrap();
        for r in BatchRows::new(Table::Steps, &b).unwrap().iter::<StepRow>() {
            let r = r.unwrap();
            let (fame_storage::Action::Discrete(a), fame_storage::Value::Floats(o)) = (r.action, r.observation) else { panic!("CartPole") };
            out.push((r.index, r.task_position, r.task_step, r.episode_index, r.phase, r.learner, a, o.iter().map(|&x| x as f64).sum(), r.reward));
        }
    }
    out
}

fn checkpoints(run: &RunDir) -> Vec<(String, u16, Vec<(String, Vec<u8>)>)> {
    Checkpoints::new(run)
        .list()
        .unwrap()
        .into_iter()
        .map(|c| (c.card.role.clone(), c.card.task_position, c.load().unwrap().into_iter().map(|t| (t.name, t.data)).collect()))
        .collect()
}

#[test]
fn ppo_fame_runs_resumes_and_integrates_offline() {
    let dir = tempfile::tempdir().unwrap();
    let config = dir.path().join("ppo.toml");
    std::fs::write(&config, CONFIG).unwrap();
    let out = dir.path().join("run");
    let r = fame(&["run", config.to_str().unwrap(), "--out", out.to_str().unwrap()]);
    assert!(r.status.success(), "{}", text(&r));
    assert!(text(&r).contains("(PPO, 4 envs)") && text(&r).contains("meta@end"), "{}", text(&r));
    let run = RunDir::new(&out);
    let m = Manifest::load(&run).unwrap();
    assert_eq!((m.status, m.method.as_str(), m.sequence.len()), (Status::Complete, "fame", 3));
    assert_eq!(m.config["learner"]["n_envs"], 4, "the manifest says how the steps interleave");

    // Every task: 2048 steps; from task 1 on, three warm-up blocks of 256 (previous fast, meta, fresh),
    // then training; every block a whole number of vector steps, index = offset + task step.
    let all = steps(&run);
    assert_eq!(all.len(), 3 * 2048);
    for (i, s) in all.iter().enumerate() {
        assert_eq!((s.0, s.1 as u64, s.2), (i as u64, i as u64 / 2048, i as u64 % 2048), "{s:?}");
        let block = if s.1 == 0 { 3 } else { (s.2 / 256).min(3) };
        let want = [(Phase::Warmup, Learner::Fast), (Phase::Warmup, Learner::Meta), (Phase::Warmup, Learner::Fresh), (Phase::Train, Learner::Fast)][block as usize];
        assert_eq!((s.4, s.5), want, "{s:?}");
    }
    // An episode is one environment's: its rows are 4 apart and in one block.
    let mut episodes: BTreeMap<u64, Vec<&Step>> = BTreeMap::new();
    all.iter().for_each(|s| episodes.entry(s.3).or_default().push(s));
    for (ep, rows) in &episodes {
        assert!(rows.windows(2).all(|w| w[1].0 == w[0].0 + 4 && (w[1].4, w[1].5) == (w[0].4, w[0].5)), "episode {ep}");
    }

    // The warm-up of tasks 1 and 2 played every candidate and decided; the meta policy after each task
    // is a PPO network fitted by KL to the buffer of the tasks so far.
    for k in 1..3 {
        let w = json(out.join(format!("warmup/task={k:02}.json")));
        for c in ["fast", "meta", "reset"] {
            assert!(w["returns"][c].as_array().is_some_and(|a| !a.is_empty()), "task {k} {c}: {w}");
        }
        assert!(w["decision"]["choice"].is_string(), "{w}");
    }
    for k in 0..3 {
        let i = json(out.join(format!("integration/after_task={k:02}.json")));
        assert_eq!((i["divergence"]["divergence"].as_str(), i["tasks"].as_u64()), (Some("kl"), Some(k + 1)), "{i}");
        assert!(i["loss_after"].as_f64().unwrap() < i["loss_before"].as_f64().unwrap(), "{i}");
        let meta = Checkpoints::new(&run).get(Learner::Meta, k as u16).unwrap().unwrap();
        assert_eq!((meta.card.learner.as_str(), meta.card.network["kind"].as_str()), ("ppo", Some("ppo-mlp")));
    }
    let evals = eval_rows(&run);
    assert_eq!(evals.len(), 2 * 3 * 3 * 3, "fast and meta x 3 checkpoints x 3 tasks x 3 episodes");

    // Killed during task 1 and resumed: the same steps, evaluations and checkpoints.
    let stopped = dir.path().join("stopped");
    common::run_killed_at(&config, &stopped, "warmup/task=01.json");
    assert_ne!(Manifest::load(&RunDir::new(&stopped)).unwrap().sequence[1].status, Status::Complete);
    let r = fame(&["run", config.to_str().unwrap(), "--out", stopped.to_str().unwrap(), "--resume"]);
    assert!(r.status.success(), "{}", text(&r));
    let resumed = RunDir::new(&stopped);
    assert!(steps(&resumed) == all, "steps differ after resume");
    assert!(eval_rows(&resumed) == evals, "evaluations differ after resume");
    assert!(checkpoints(&resumed) == checkpoints(&run), "checkpoints differ after resume");

    // The same integration offline, into a variant, gives the loop's meta policies; other divergences
    // are refused with the reason.
    let r = fame(&["integrate", out.to_str().unwrap(), "--divergence", "kl", "--variant", "again"]);
    assert!(r.status.success(), "{}", text(&r));
    let metas = |run: &RunDir| checkpoints(run).into_iter().filter(|c| c.0 == "meta").collect::<Vec<_>>();
    assert!(metas(&run.variant("again")) == metas(&run), "offline integration equals the loop's");
    for (div, why) in [("wd", "categorical"), ("q-l2", "logits, not Q-values")] {
        let r = fame(&["integrate", out.to_str().unwrap(), "--divergence", div, "--variant", div]);
        assert!(!r.status.success() && text(&r).contains(why), "{div}: {}", text(&r));
    }

    // Every checkpoint exports to ONNX and plays through ONNX Runtime as candle did in the loop.
    let r = fame(&["export", out.to_str().unwrap()]);
    assert!(r.status.success() && text(&r).contains("6 checkpoints exported"), "{}", text(&r));
    let r = fame(&["eval", out.to_str().unwrap()]);
    assert!(r.status.success(), "{}", text(&r));
    assert_eq!(eval_rows(&run), evals, "ONNX Runtime plays the PPO policies as candle did");
}

#[test]
fn ppo_finetune_and_reset_run_and_other_methods_are_refused() {
    let dir = tempfile::tempdir().unwrap();
    let config = dir.path().join("ppo.toml");
    std::fs::write(&config, CONFIG.replace("steps_per_task = 2048", "steps_per_task = 1024")).unwrap();
    for method in ["finetune", "reset"] {
        let out = dir.path().join(method);
        let r = fame(&["run", config.to_str().unwrap(), "--method", method, "--out", out.to_str().unwrap()]);
        assert!(r.status.success(), "{method}: {}", text(&r));
        let run = RunDir::new(&out);
        assert!(!out.join("warmup").exists() && !out.join("integration").exists(), "{method}");
        assert!(steps(&run).iter().all(|s| s.4 == Phase::Train), "{method}: no warm-up steps");
        assert_eq!(eval_rows(&run).len(), 3 * 3 * 3, "{method}: fast x 3 checkpoints x 3 tasks x 3 episodes");
    }
    // Finetune's task 1 starts from task 0's network: its first actions are those of the stored policy's
    // distribution, unlike Reset's fresh one, so the two runs' task-1 steps differ while task 0 is equal.
    let (f, r) = (steps(&RunDir::new(dir.path().join("finetune"))), steps(&RunDir::new(dir.path().join("reset"))));
    assert!(f[..1024] == r[..1024], "task 0 is the same learner in both");
    assert!(f[1024..] != r[1024..], "finetune continues from task 0's learner");
    // Finetune over PPO carries the encoder and starts the actor and critic heads fresh (the authors'
    // Atari fine-tune; `finetune.carry`): read off the checkpoints after 256 steps of task 1, before its
    // first update (a rollout is 4 x 128 steps).
    let early = dir.path().join("early.toml");
    std::fs::write(&early, CONFIG.replace("steps_per_task = 2048", "steps_per_task = 1024
tasks = 2").replace("[eval]
", "[eval]
checkpoint_every = 256
")).unwrap();
    let at = |name: &str, k: u16, step: Option<u64>| -> BTreeMap<String, Vec<u8>> {
        let run = RunDir::new(dir.path().join(name));
        Checkpoints::new(&run).get_at(Learner::Fast, k, step).unwrap().unwrap().load().unwrap().into_iter().map(|t| (t.name, t.data)).collect()
    };
    for method in ["finetune", "reset"] {
        let out = dir.path().join(format!("early-{method}"));
        let r = fame(&["run", early.to_str().unwrap(), "--method", method, "--out", out.to_str().unwrap()]);
        assert!(r.status.success(), "{method}: {}", text(&r));
    }
    assert_eq!(Manifest::load(&RunDir::new(dir.path().join("early-finetune"))).unwrap().config["finetune"]["carry"], "encoder");
    let (start, end0, fresh) = (at("early-finetune", 1, Some(256)), at("early-finetune", 0, None), at("early-reset", 1, Some(256)));
    for (name, data) in &start {
        let head = name.starts_with("actor.") || name.starts_with("critic.");
        assert_eq!(data, if head { &fresh[name] } else { &end0[name] }, "{name}: {}", if head { "a fresh head" } else { "task 0's encoder" });
    }
    // Sampled evaluation (`eval.sample`): the loop's candle evaluation and ONNX Runtime's draw the same
    // actions for the same seeds, and they are not the greedy ones.
    let sampled_cfg = dir.path().join("sampled.toml");
    std::fs::write(&sampled_cfg, CONFIG.replace("steps_per_task = 2048", "steps_per_task = 1024").replace("[eval]\n", "[eval]\nsample = true\n")).unwrap();
    let sampled = dir.path().join("sampled");
    let r = fame(&["run", sampled_cfg.to_str().unwrap(), "--method", "reset", "--out", sampled.to_str().unwrap()]);
    assert!(r.status.success(), "{}", text(&r));
    let in_loop = eval_rows(&RunDir::new(&sampled));
    assert!(checkpoints(&RunDir::new(&sampled)) == checkpoints(&RunDir::new(dir.path().join("reset"))), "the same learners");
    assert!(in_loop != eval_rows(&RunDir::new(dir.path().join("reset"))), "sampled episodes differ from greedy ones");
    let r = fame(&["eval", sampled.to_str().unwrap()]);
    assert!(r.status.success(), "{}", text(&r));
    assert_eq!(eval_rows(&RunDir::new(&sampled)), in_loop, "ONNX Runtime samples as candle did");
    // `fame eval --sample` on the greedy run: its rows become the sampled ones.
    let r = fame(&["eval", dir.path().join("reset").to_str().unwrap(), "--sample"]);
    assert!(r.status.success(), "{}", text(&r));
    assert_eq!(eval_rows(&RunDir::new(dir.path().join("reset"))), in_loop);

    // Warm-up candidates that sample their policies (`warmup.sample`).
    let warm_cfg = dir.path().join("warm.toml");
    std::fs::write(&warm_cfg, CONFIG.replace("steps_per_task = 2048", "steps_per_task = 1024").replace("[warmup]\n", "[warmup]\nsample = true\n")).unwrap();
    let warm = dir.path().join("warm");
    let r = fame(&["run", warm_cfg.to_str().unwrap(), "--out", warm.to_str().unwrap()]);
    assert!(r.status.success(), "{}", text(&r));
    let w = json(warm.join("warmup/task=01.json"));
    assert_eq!(w["sampled"], true, "{w}");
    assert!(["fast", "meta", "reset"].iter().all(|c| w["returns"][c].as_array().is_some_and(|a| !a.is_empty())), "{w}");

    // Meta wins task 2's warm-up for this seed (found by trying seeds): the fresh learner trains with the BC
    // term towards the meta policy.
    let config2 = dir.path().join("ppo-2048.toml");
    std::fs::write(&config2, CONFIG).unwrap();
    let out = dir.path().join("meta-wins");
    let r = fame(&["run", config2.to_str().unwrap(), "--seed", "4", "--out", out.to_str().unwrap()]);
    // The BC term weighs lambda x vf_coef (0.5), as the authors' code adds it inside the value loss.
    assert!(r.status.success() && text(&r).contains("warm-up meta") && text(&r).contains("BC towards meta for 512 steps at weight 0.5"), "{}", text(&r));
    assert_eq!(json(out.join("warmup/task=02.json"))["decision"]["choice"], "meta");
    for method in ["multihead", "largebuffer", "average"] {
        let r = fame(&["run", config.to_str().unwrap(), "--method", method, "--out", dir.path().join(method).to_str().unwrap()]);
        assert!(!r.status.success() && text(&r).contains("PPO runs fame, reset, finetune, packnet, progressivenet or componet"), "{method}: {}", text(&r));
    }
}

#[test]
fn ppo_fame_on_two_freeway_modes_with_the_nature_cnn() {
    // The paper's network on ALE image observations, at a tiny budget: 2 environments, warm-up blocks of
    // 64 vector steps, a meta policy integrated on stored frames, exported and played through ONNX Runtime.
    let dir = tempfile::tempdir().unwrap();
    let config = dir.path().join("ale.toml");
    std::fs::write(
        &config,
        "seed = 0\nsequence = [\"ale/Freeway?mode=0\", \"ale/Freeway?mode=1\"]\nsteps_per_task = 1024\n\
         [learner]\nalgo = \"ppo\"\npreset = \"paper\"\nn_envs = 2\n\
         [warmup]\nsteps = 128\nepisode_cap = 32\n\
         [meta]\nlast_n = 128\nepochs = 2\nlr = 0.00025\n\
         [eval]\nepisodes = 1\nepisode_cap = 100\n",
    )
    .unwrap();
    let out = dir.path().join("run");
    let r = fame(&["run", config.to_str().unwrap(), "--out", out.to_str().unwrap()]);
    assert!(r.status.success(), "{}", text(&r));
    let run = RunDir::new(&out);
    let w = json(out.join("warmup/task=01.json"));
    assert!(["fast", "meta", "reset"].iter().all(|c| w["returns"][c].as_array().is_some_and(|a| a.len() == 4)), "two capped episodes per environment: {w}");
    let meta = Checkpoints::new(&run).get(Learner::Meta, 1).unwrap().unwrap();
    assert_eq!(meta.card.network["kind"].as_str(), Some("ppo-nature-cnn"));
    assert_eq!(json(out.join("integration/after_task=01.json"))["tasks"], 2);
    let evals = eval_rows(&run);
    assert_eq!(evals.len(), 2 * 2 * 2);
    let r = fame(&["export", out.to_str().unwrap()]);
    assert!(r.status.success() && text(&r).contains("4 checkpoints exported"), "{}", text(&r));
    let r = fame(&["eval", out.to_str().unwrap()]);
    assert!(r.status.success(), "{}", text(&r));
    assert_eq!(eval_rows(&run), evals, "ONNX Runtime plays the CNN policies as candle did");

    // ProgressiveNet on the same two modes: the second task's network is two Nature CNN columns, the first
    // held, and the per-task models play through ONNX Runtime as candle's columns did.
    let out = dir.path().join("progressivenet");
    let r = fame(&["run", config.to_str().unwrap(), "--method", "progressivenet", "--out", out.to_str().unwrap()]);
    assert!(r.status.success(), "{}", text(&r));
    let run = RunDir::new(&out);
    let card = Checkpoints::new(&run).get(Learner::Fast, 1).unwrap().unwrap().card;
    assert_eq!((card.network["kind"].as_str(), card.network["columns"].as_u64()), (Some("ppo-nature-cnn"), Some(2)));
    let evals = eval_rows(&run);
    let rows = |ckpt: u16| -> Vec<(u32, f64, u32)> { evals.iter().filter(|r| r.1 == ckpt && r.2 == 0).map(|r| (r.3, r.4, r.5)).collect() };
    assert_eq!(rows(1), rows(0), "mode 0's column plays as at the end of mode 0");
    let r = fame(&["eval", out.to_str().unwrap()]);
    assert!(r.status.success(), "{}", text(&r));
    assert!(Checkpoints::new(&run).dir(Learner::Fast, 1).join("model-task=00.onnx").exists());
    assert_eq!(eval_rows(&run), evals, "ONNX Runtime plays both columns as candle did");
}

/// PackNet, ProgressiveNet and CompoNet over PPO (CartPole-v1, CartPole-v0, CartPole-v1: two task
/// identities): PackNet keeps the actor and critic heads per task position and owns the other weights;
/// ProgressiveNet grows a column per task (laterals into the trunk alone) and CompoNet a module, the earlier ones held bit for bit. Each
/// checkpoint plays an earlier task's evaluation episodes exactly as that task's own checkpoint did until
/// the task trains again (zero forgetting, measured), in the loop and through ONNX Runtime alike.
#[test]
fn ppo_packnet_progressivenet_and_componet_hold_each_tasks_network() {
    let dir = tempfile::tempdir().unwrap();
    for method in ["packnet", "progressivenet", "componet"] {
        let config = dir.path().join(format!("{method}.toml"));
        let cfg = format!(
            "seed = 2\nmethod = \"{method}\"\nsequence = [\"gym/CartPole-v1\", \"gym/CartPole-v0\", \"gym/CartPole-v1\"]\n\
             steps_per_task = 2048\n[learner]\nalgo = \"ppo\"\npreset = \"cartpole\"\n[eval]\nepisodes = 3\nepisode_cap = 200\n"
        );
        std::fs::write(&config, cfg).unwrap();
        let out = dir.path().join(method);
        let r = fame(&["run", config.to_str().unwrap(), "--out", out.to_str().unwrap()]);
        assert!(r.status.success(), "{method}: {}", text(&r));
        let run = RunDir::new(&out);
        let ckpts = checkpoints(&run);
        let tensors = |k: usize| -> BTreeMap<String, Vec<u8>> { ckpts[k].2.iter().cloned().collect() };
        if method == "packnet" {
            let last = tensors(2);
            for p in 0..3 {
                for name in ["actor.weight", "actor.bias", "critic.weight", "critic.bias"] {
                    assert!(last.contains_key(&format!("packnet.head.{p}.{name}")), "head {p}: {name}");
                }
            }
            for w in ["actor_fc1.weight", "actor_fc2.weight", "critic_fc1.weight", "critic_fc2.weight"] {
                assert!(last.contains_key(&format!("packnet.owner.{w}")), "{w} has owners");
            }
        } else {
            for k in 0..3u16 {
                let card = Checkpoints::new(&run).get(Learner::Fast, k).unwrap().unwrap().card;
                assert_eq!(card.network["columns"].as_u64().unwrap_or(1), k as u64 + 1, "a column per task so far");
                let composition = if method == "componet" { "componet" } else { "progressive-trunk" };
                assert_eq!(card.network["composition"].as_str(), Some(composition), "{}", card.network);
            }
            // Task 0's column, held through tasks 1 and 2 under its new name.
            let (t0, t2) = (tensors(0), tensors(2));
            for (name, data) in &t0 {
                assert_eq!(&t2[&format!("col0.{name}")], data, "{name} of task 0's column changed");
            }
            assert_eq!(tensors(1)["actor.weight"], t2["col1.actor.weight"]);
            if method == "progressivenet" {
                // Laterals into the trunk alone (the authors' Atari ProgressiveNet), none into the heads.
                assert!(t2.contains_key("lateral1.actor_fc2.weight") && t2.contains_key("col1.lateral0.critic_fc2.weight"));
                assert!(!t2.keys().any(|n| n.ends_with("lateral0.actor.weight") || n.ends_with("lateral1.critic.weight")), "{:?}", t2.keys());
            } else {
                assert!(t2.contains_key("att_in.value.weight") && t2.contains_key("col1.att_out.query.weight") && !t2.contains_key("col0.att_out.query.weight"));
                assert!(!t2.keys().any(|n| n.contains("lateral")));
            }
        }
        let evals = eval_rows(&run);
        let rows = |ckpt: u16, task: u16| -> Vec<(u32, f64, u32)> { evals.iter().filter(|r| r.1 == ckpt && r.2 == task).map(|r| (r.3, r.4, r.5)).collect() };
        assert_eq!(rows(1, 0), rows(0, 0), "{method}: CartPole-v1 after CartPole-v0");
        assert_eq!(rows(2, 1), rows(1, 1), "{method}: CartPole-v0 after CartPole-v1 again");
        let r = fame(&["eval", out.to_str().unwrap()]);
        assert!(r.status.success(), "{method}: {}", text(&r));
        assert!(Checkpoints::new(&run).dir(Learner::Fast, 2).join("model-task=01.onnx").exists());
        assert_eq!(eval_rows(&run), evals, "{method}: ort evaluation of every task's model equals the loop's");
    }
}
