//! Learning check for DQN on native MinAtar (not part of the test run).
//!
//! `cargo run --release -p fame-trainers --example dqn_learn -- GAME STEPS SEED [PRESET] [EVAL_EPISODES]`
//! e.g. `-- breakout 100000 0 paper`. Trains on `minatar/GAME?obs=shared7` (the paper's tasks), prints the
//! mean return of the episodes finished in each window of STEPS/20 steps with the throughput (environment
//! steps per second, updates included), then evaluates the greedy policy and a uniform random policy
//! for EVAL_EPISODES (default 30) episodes each on `minatar/GAME?obs=shared7&max_steps=300` (the paper's
//! evaluation cap), seeds 1,000,000 + i.

use std::time::Instant;

use fame_envs::{ActionRef, Env, ObsRef};
use fame_trainers::rng::Rng;
use fame_trainers::{Dqn, DqnConfig};

fn obs_bytes(env: &dyn Env, out: &mut [u8]) {
    match env.observation() {
        ObsRef::U8(b) => out.copy_from_slice(b),
        ObsRef::F32(_) => panic!("MinAtar gives byte observations"),
    }
}

fn evaluate(game: &str, episodes: u64, mut act: impl FnMut(&[u8]) -> usize) -> (f64, f64) {
    let mut env = fame_envs::make(&format!("minatar/{game}?obs=shared7&max_steps=300")).unwrap();
    let mut o = vec![0u8; 700];
    let mut rets = Vec::new();
    for e in 0..episodes {
        env.reset(Some(1_000_000 + e)).unwrap();
        let mut ret = 0.0;
        loop {
            obs_bytes(env.as_ref(), &mut o);
            let s = env.step(ActionRef::Discrete(act(&o) as i64)).unwrap();
            ret += s.reward;
            if s.terminated || s.truncated {
                break;
            }
        }
        rets.push(ret);
    }
    let m = rets.iter().sum::<f64>() / rets.len() as f64;
    let sd = (rets.iter().map(|r| (r - m).powi(2)).sum::<f64>() / (rets.len().max(2) - 1) as f64).sqrt();
    (m, sd / (rets.len() as f64).sqrt())
}

fn main() {
    fame_trainers::init_threads();
    let args: Vec<String> = std::env::args().skip(1).collect();
    let game = args.first().map(String::as_str).unwrap_or("breakout").to_string();
    let steps: u64 = args.get(1).map(|s| s.parse().expect("STEPS")).unwrap_or(100_000);
    let seed: u64 = args.get(2).map(|s| s.parse().expect("SEED")).unwrap_or(0);
    let preset = args.get(3).map(String::as_str).unwrap_or("paper");
    let eval_episodes: u64 = args.get(4).map(|s| s.parse().expect("EVAL_EPISODES")).unwrap_or(30);
    let cfg = DqnConfig::preset(preset).unwrap_or_else(|e| panic!("{e}"));
    let id = format!("minatar/{game}?obs=shared7");
    let mut env = fame_envs::make(&id).unwrap();
    env.reset(Some(seed)).unwrap();
    let mut dqn = Dqn::for_env(cfg.clone(), env.as_ref(), seed).unwrap();
    println!(
        "env {id}, preset {preset} ({:?}), {steps} steps, seed {seed}, RAYON_NUM_THREADS={:?} CANDLE_NUM_THREADS={:?}",
        cfg,
        std::env::var("RAYON_NUM_THREADS").ok(),
        std::env::var("CANDLE_NUM_THREADS").ok()
    );
    let window = (steps / 20).max(1);
    let mut o = vec![0u8; 700];
    let mut next = vec![0u8; 700];
    let (mut ret, mut win_rets, mut all_rets) = (0.0f64, Vec::new(), Vec::new());
    let mut loss_sum = 0.0f64;
    let mut loss_n = 0u64;
    let start = Instant::now();
    let mut win_start = Instant::now();
    println!("{:>9} {:>9} {:>12} {:>10} {:>10} {:>8}", "step", "episodes", "mean_return", "mean_loss", "steps/s", "epsilon");
    for t in 1..=steps {
        obs_bytes(env.as_ref(), &mut o);
        let a = dqn.behaviour_action(&o).unwrap();
        let s = env.step(ActionRef::Discrete(a as i64)).unwrap();
        obs_bytes(env.as_ref(), &mut next);
        if let Some(l) = dqn.observe(&o, a, s.reward as f32, &next, s.terminated).unwrap() {
            loss_sum += l as f64;
            loss_n += 1;
        }
        ret += s.reward;
        if s.terminated || s.truncated {
            win_rets.push(ret);
            all_rets.push(ret);
            ret = 0.0;
            env.reset(None).unwrap();
        }
        if t % window == 0 {
            let m = if win_rets.is_empty() { f64::NAN } else { win_rets.iter().sum::<f64>() / win_rets.len() as f64 };
            let sps = window as f64 / win_start.elapsed().as_secs_f64();
            println!(
                "{t:>9} {:>9} {m:>12.3} {:>10.5} {sps:>10.0} {:>8.3}",
                win_rets.len(),
                if loss_n > 0 { loss_sum / loss_n as f64 } else { f64::NAN },
                dqn.epsilon()
            );
            win_rets.clear();
            loss_sum = 0.0;
            loss_n = 0;
            win_start = Instant::now();
        }
    }
    let secs = start.elapsed().as_secs_f64();
    println!(
        "trained {steps} steps in {secs:.1} s: {:.0} env steps/s including {} updates; {} episodes",
        steps as f64 / secs,
        dqn.updates(),
        all_rets.len()
    );
    let (gm, gse) = evaluate(&game, eval_episodes, |o| dqn.greedy_action(o).unwrap());
    let mut rng = Rng::new(12345);
    let (rm, rse) = evaluate(&game, eval_episodes, |_| rng.below(6) as usize);
    println!("evaluation, {eval_episodes} episodes capped at 300 steps: greedy {gm:.3} +- {gse:.3} (s.e.), random {rm:.3} +- {rse:.3}");
}
