//! `fame train --algo ppo`: PPO on CartPole with its preset's 4 environments side by side writes a complete
//! run directory (manifest, every step of every environment, episodes, a PPO checkpoint, its evaluation),
//! and the other commands work on it: `fame inspect`, `fame export` + `fame eval` (ONNX Runtime gives the
//! same returns as the run's candle evaluation), `fame metrics`, `fame mcap`, and an offline meta
//! integration of its stored data into a variant.

mod common;

use std::collections::BTreeMap;

use common::{eval_rows, fame, text};
use fame_storage::{batches, BatchRows, Checkpoints, EpisodeRow, Learner, Manifest, Phase, RunDir, Status, StepRow, Table};

/// Episode index -> its steps' (index, frame index, terminated, truncated), in order.
type Episodes = BTreeMap<u64, Vec<(u64, u32, bool, bool)>>;

#[test]
fn ppo_cartpole_writes_a_complete_run() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("ppo");
    let r = fame(&[
        "train", "--env", "gym/CartPole-v1", "--algo", "ppo", "--preset", "cartpole", "--steps", "4096", "--seed", "0", "--out",
        out.to_str().unwrap(),
    ]);
    assert!(r.status.success(), "{}", text(&r));
    assert!(text(&r).contains("steps/s") && text(&r).contains("fast@own"), "{}", text(&r));
    let run = RunDir::new(&out);

    // The manifest: a one-task Reset run, complete, with the resolved config (4 environments).
    let m = Manifest::load(&run).unwrap();
    assert_eq!((m.method.as_str(), m.seed, m.sequence.len(), m.status), ("reset", 0, 1, Status::Complete));
    assert_eq!((m.sequence[0].name.as_str(), m.sequence[0].status, m.sequence[0].steps_done), ("gym/CartPole-v1", Status::Complete, 4096));
    assert_eq!(m.config["learner"]["algo"], "ppo");
    assert_eq!(m.config["learner"]["preset"], "cartpole");
    assert_eq!(m.config["learner"]["n_envs"], 4);
    assert_eq!(m.config["steps_per_task"], 4096);
    let cfg = fame_pipeline::config::RunConfig::from_manifest(&run, &m).unwrap();
    assert_eq!(cfg.learner.ppo().unwrap().n_envs, 4);

    // Every step of every environment: index is global and time-major, task_step equals it, and each
    // episode's rows are one environment's (index + 4 apart), frames 0.. in order.
    let n_envs = 4u64;
    let mut steps: Episodes = BTreeMap::new();
    let mut count = 0u64;
    for b in batches(&run, Table::Steps).unwrap() {
        let b = b.unwrap();
        for s in BatchRows::new(Table::Steps, &b).unwrap().iter::<StepRow>() {
            let s = s.unwrap();
            assert_eq!((s.index, s.task_step), (count, count));
            assert_eq!((s.phase, s.learner, s.task_position, s.seed), (Phase::Train, Learner::Fast, 0, 0));
            steps.entry(s.episode_index).or_default().push((s.index, s.frame_index, s.terminated, s.truncated));
            count += 1;
        }
    }
    assert_eq!(count, 4096);
    for (ep, rows) in &steps {
        for (i, w) in rows.iter().enumerate() {
            assert_eq!(w.1 as usize, i, "episode {ep}: frame indices in order");
            assert_eq!(w.0 % n_envs, rows[0].0 % n_envs, "episode {ep}: one environment's steps");
            if i > 0 {
                assert_eq!(w.0, rows[i - 1].0 + n_envs, "episode {ep}: the next step is index + n_envs");
            }
            let ends = w.2 || w.3;
            assert_eq!(ends, i + 1 == rows.len(), "episode {ep}: only its last step ends it");
        }
    }
    // The first vector step starts episodes 0..4, one per environment; the last ends every episode.
    for e in 0..n_envs {
        assert_eq!(steps[&e][0].0, e);
    }
    let last_rows: Vec<_> = steps.values().filter_map(|r| r.last()).filter(|w| w.0 >= 4096 - n_envs).collect();
    assert_eq!(last_rows.len(), 4, "every environment's episode ends at the end of the budget");

    // Episodes: one row per episode of the steps, its length its rows, its start its first row.
    let mut episodes = 0;
    let mut seeded = 0;
    for b in batches(&run, Table::Episodes).unwrap() {
        let b = b.unwrap();
        for e in BatchRows::new(Table::Episodes, &b).unwrap().iter::<EpisodeRow>() {
            let e = e.unwrap();
            let rows = steps.get(&e.episode_index).unwrap_or_else(|| panic!("episode {} has no steps", e.episode_index));
            assert_eq!(e.length as usize, rows.len(), "episode {}: length = its rows", e.episode_index);
            assert_eq!(e.start_index, rows[0].0, "episode {}", e.episode_index);
            let last = rows.last().unwrap();
            assert_eq!((e.terminated, e.truncated), (last.2, last.3), "episode {}", e.episode_index);
            assert_eq!((e.phase, e.learner), (Phase::Train, Learner::Fast));
            seeded += e.reset_seed.is_some() as usize;
            episodes += 1;
        }
    }
    assert_eq!(episodes, steps.len(), "every episode of the steps is stored once");
    assert_eq!(seeded, 4, "each environment's first episode has its reset seed");

    // The checkpoint: learner ppo, a network spec that rebuilds the policy.
    let ckpts = Checkpoints::new(&run).list().unwrap();
    assert_eq!(ckpts.len(), 1);
    let card = &ckpts[0].card;
    assert_eq!((card.learner.as_str(), card.role.as_str(), card.task_position), ("ppo", "fast", 0));
    assert_eq!(card.network["kind"], "ppo-mlp");
    assert_eq!(card.network["obs_shape"], serde_json::json!([4]));
    assert_eq!(card.network["hidden"], serde_json::json!([64, 64]));
    assert_eq!(card.network["actions"], 2);
    let policy = fame_pipeline::stages::checkpoints::require_policy(&run, Learner::Fast, 0).unwrap();
    assert_eq!(policy.spec().algo(), "ppo");

    // The evaluation of the checkpoint on its task: the run's 10 episodes.
    let before = eval_rows(&run);
    assert_eq!(before.len(), 10, "{before:?}");
    assert!(before.iter().all(|e| e.0 == "fast" && e.1 == 0 && e.2 == 0));
    assert!(before.iter().all(|e| e.4 > 0.0 && e.4 <= 500.0));

    let r = fame(&["inspect", out.to_str().unwrap()]);
    assert!(r.status.success() && text(&r).contains("checkpoint fast task 0 (ppo)") && text(&r).contains("4096 rows"), "{}", text(&r));

    // ONNX export and evaluation through ONNX Runtime: the same episodes and returns.
    let r = fame(&["export", out.to_str().unwrap()]);
    assert!(r.status.success() && text(&r).contains("1 checkpoints exported"), "{}", text(&r));
    let r = fame(&["eval", out.to_str().unwrap()]);
    assert!(r.status.success(), "{}", text(&r));
    let again = eval_rows(&run);
    assert_eq!(again, before, "ONNX Runtime plays the PPO policy as candle did");

    let r = fame(&["metrics", out.to_str().unwrap(), "--format", "json"]);
    assert!(r.status.success() && text(&r).contains("average_performance"), "{}", text(&r));
    let r = fame(&["mcap", out.to_str().unwrap()]);
    assert!(r.status.success() && text(&r).contains("4096 steps"), "{}", text(&r));
    // A Reset run's stored data still feeds an offline meta integration (a distilled PPO policy), into a
    // variant: curate, then integrate.
    let r = fame(&["integrate", out.to_str().unwrap(), "--divergence", "kl", "--variant", "kl"]);
    assert!(!r.status.success() && text(&r).contains("run `fame curate` first"), "{}", text(&r));
    let r = fame(&["curate", out.to_str().unwrap(), "--variant", "kl"]);
    assert!(r.status.success() && text(&r).contains("4096 samples"), "{}", text(&r));
    let r = fame(&["integrate", out.to_str().unwrap(), "--divergence", "kl", "--variant", "kl"]);
    assert!(r.status.success() && text(&r).contains("mean evaluation return"), "{}", text(&r));
    let meta = Checkpoints::new(&run.variant("kl")).get(Learner::Meta, 0).unwrap().unwrap();
    assert_eq!(meta.card.learner, "ppo");

    // Python: `fame.open_run` reads the run (where the package is installed: scripts/test.sh installs it
    // after the cargo tests, so a fresh machine's first run checks it only with polars).
    let python = common::python();
    let has_fame = std::process::Command::new(&python).args(["-c", "import fame"]).output().is_ok_and(|o| o.status.success());
    let script = if has_fame {
        "import sys, fame\nr = fame.open_run(sys.argv[1])\nsteps, eps = r.steps().collect(), r.episodes().collect()\n\
         assert steps.height == 4096 and eps['length'].sum() == 4096, (steps.height, eps['length'].sum())\n\
         assert r.manifest['config']['learner']['n_envs'] == 4\nassert [c['card']['learner'] for c in r.checkpoints()] == ['ppo']\n\
         assert r.evals().collect().height == 10\nprint('open_run ok')\n"
    } else {
        "import sys, polars as pl\nsteps = pl.scan_parquet(sys.argv[1] + '/steps/**/*.parquet', hive_partitioning=True).collect()\n\
         eps = pl.scan_parquet(sys.argv[1] + '/episodes/**/*.parquet', hive_partitioning=True).collect()\n\
         assert steps.height == 4096 and eps['length'].sum() == 4096\nprint('polars ok (fame not installed)')\n"
    };
    let py = std::process::Command::new(&python).args(["-c", script, out.to_str().unwrap()]).output().expect("the project's Python runs");
    assert!(py.status.success(), "{}", text(&py));

    // A budget that is not a multiple of the environments is refused before anything is written.
    let bad = dir.path().join("bad");
    let r = fame(&["train", "--env", "gym/CartPole-v1", "--algo", "ppo", "--preset", "cartpole", "--steps", "1001", "--out", bad.to_str().unwrap()]);
    assert!(!r.status.success() && text(&r).contains("multiples of 4"), "{}", text(&r));
    assert!(!bad.join("manifest.json").exists());
    // Sampled evaluation is for categorical (PPO) policies.
    let r = fame(&["train", "--env", "minatar/breakout", "--eval-sample", "--steps", "10", "--out", bad.to_str().unwrap()]);
    assert!(!r.status.success() && text(&r).contains("eval.sample"), "{}", text(&r));
    // An existing run is not overwritten.
    let r = fame(&["train", "--env", "gym/CartPole-v1", "--algo", "ppo", "--preset", "cartpole", "--steps", "512", "--out", out.to_str().unwrap()]);
    assert!(!r.status.success() && text(&r).contains("already holds a run"), "{}", text(&r));
    // A truncated checkpoint is named by `fame inspect`, which then fails, instead of being listed as normal.
    let weights = Checkpoints::new(&run).list().unwrap()[0].weights_path();
    let bytes = std::fs::read(&weights).unwrap();
    std::fs::write(&weights, &bytes[..bytes.len() / 2]).unwrap();
    let r = fame(&["inspect", out.to_str().unwrap()]);
    assert!(!r.status.success() && text(&r).contains("DAMAGED") && text(&r).contains("1 damaged checkpoint"), "{}", text(&r));
}

#[test]
fn ppo_runs_are_fixed_by_their_seed() {
    let dir = tempfile::tempdir().unwrap();
    let run = |name: &str| {
        let out = dir.path().join(name);
        let r = fame(&["train", "--env", "gym/CartPole-v1", "--algo", "ppo", "--preset", "cartpole", "--steps", "1024", "--seed", "5", "--out", out.to_str().unwrap()]);
        assert!(r.status.success(), "{}", text(&r));
        let run = RunDir::new(&out);
        let ckpt = Checkpoints::new(&run).list().unwrap().remove(0);
        (eval_rows(&run), ckpt.load().unwrap().into_iter().map(|t| (t.name, t.data)).collect::<Vec<_>>())
    };
    assert!(run("a") == run("b"), "the same seed gives the same weights and evaluations");
}
