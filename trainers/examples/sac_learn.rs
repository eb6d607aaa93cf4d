//! Learning check for SAC on a continuous-control environment (not part of the test run).
//!
//! `cargo run --release -p fame-trainers --example sac_learn -- ENV STEPS SEED [LEARNING_STARTS]`
//! e.g. `-- gym/Pendulum-v1 15000 0 1000` or `-- metaworld/reach 3000 0`. Uses the paper preset
//! ([`SacConfig::paper`]) with `learning_starts` overridden when given. The learner's actions in `[-1, 1]`
//! are mapped linearly to the environment's action bounds. On `metaworld/*` ids the training reward is
//! divided by 500 (the paper's setting); printed returns are always the environment's own. Every window
//! (1,000 steps up to 20,000 steps, else STEPS/20) it prints the episodes finished in it, their mean
//! return and success rate (success at any step; Meta-World only), the mean losses and temperature, and the
//! throughput (environment steps per second, updates included). The Python bridge needs `FAME_PYTHON`
//! (e.g. the project's `.venv/bin/python`).

use std::time::Instant;

use fame_envs::{ActionRef, Bound, Env, ObsRef, Space};
use fame_trainers::{Sac, SacConfig};

fn obs_f32(env: &dyn Env, out: &mut Vec<f32>) {
    out.clear();
    match env.observation() {
        ObsRef::F32(x) => out.extend_from_slice(x),
        ObsRef::U8(x) => out.extend(x.iter().map(|&b| b as f32)),
    }
}

fn bound(b: &Bound, i: usize) -> f32 {
    match b {
        Bound::Scalar(x) => *x,
        Bound::PerElement(v) => v[i],
    }
}

fn main() {
    fame_trainers::init_threads();
    let args: Vec<String> = std::env::args().skip(1).collect();
    let id = args.first().map(String::as_str).unwrap_or("gym/Pendulum-v1").to_string();
    let steps: u64 = args.get(1).map(|s| s.parse().expect("STEPS")).unwrap_or(15_000);
    let seed: u64 = args.get(2).map(|s| s.parse().expect("SEED")).unwrap_or(0);
    let mut cfg = SacConfig::paper();
    if let Some(ls) = args.get(3) {
        cfg.learning_starts = ls.parse().expect("LEARNING_STARTS");
    }
    let mut env = fame_envs::make(&id).unwrap_or_else(|e| panic!("{e}"));
    env.reset(Some(seed)).unwrap();
    let (low, high): (Vec<f32>, Vec<f32>) = match env.action_space() {
        Space::Box { shape, low, high, .. } => (0..shape[0]).map(|i| (bound(low, i), bound(high, i))).unzip(),
        other => panic!("SAC needs a box action space, `{id}` has {other:?}"),
    };
    assert!(low.iter().chain(&high).all(|x| x.is_finite()), "action bounds must be finite");
    let reward_scale = if id.starts_with("metaworld/") { 1.0 / 500.0 } else { 1.0 };
    let mut sac = Sac::for_env(cfg.clone(), env.as_ref(), seed).unwrap();
    println!(
        "env {id} (obs {}, actions {}, bounds {low:?}..{high:?}), {steps} steps, seed {seed}, reward scale {reward_scale}, {cfg:?}, RAYON_NUM_THREADS={:?} CANDLE_NUM_THREADS={:?}",
        sac.obs_dim(),
        sac.act_dim(),
        std::env::var("RAYON_NUM_THREADS").ok(),
        std::env::var("CANDLE_NUM_THREADS").ok()
    );
    let window = if steps <= 20_000 { 1_000 } else { steps / 20 };
    let (mut o, mut next) = (Vec::new(), Vec::new());
    let mut env_action = vec![0f32; low.len()];
    let (mut ret, mut succ) = (0.0f64, false);
    let (mut win_rets, mut win_succ, mut n_success) = (Vec::new(), 0usize, 0usize);
    let (mut lc, mut la, mut lal, mut n_l) = (0.0f64, 0.0f64, 0.0f64, 0u64);
    let start = Instant::now();
    let mut win_start = Instant::now();
    println!(
        "{:>8} {:>6} {:>11} {:>8} {:>11} {:>11} {:>8} {:>8}",
        "step", "eps", "mean_return", "success", "critic", "actor", "alpha", "steps/s"
    );
    obs_f32(env.as_ref(), &mut o);
    for t in 1..=steps {
        let a = sac.behaviour_action(&o).unwrap();
        for i in 0..a.len() {
            env_action[i] = low[i] + 0.5 * (a[i] + 1.0) * (high[i] - low[i]);
        }
        let s = env.step(ActionRef::Continuous(&env_action)).unwrap();
        obs_f32(env.as_ref(), &mut next);
        if let Some(l) = sac.observe(&o, &a, (s.reward * reward_scale) as f32, &next, s.terminated).unwrap() {
            lc += l.critic as f64;
            la += l.actor as f64;
            lal += l.alpha as f64;
            n_l += 1;
        }
        ret += s.reward;
        succ |= s.success == Some(true);
        if s.terminated || s.truncated {
            win_rets.push(ret);
            win_succ += succ as usize;
            n_success += succ as usize;
            ret = 0.0;
            succ = false;
            env.reset(None).unwrap();
            obs_f32(env.as_ref(), &mut o);
        } else {
            std::mem::swap(&mut o, &mut next);
        }
        if t % window == 0 {
            let n = win_rets.len();
            let m = if n == 0 { f64::NAN } else { win_rets.iter().sum::<f64>() / n as f64 };
            let sr = if n == 0 { f64::NAN } else { win_succ as f64 / n as f64 };
            let sps = window as f64 / win_start.elapsed().as_secs_f64();
            let avg = |x: f64| if n_l > 0 { x / n_l as f64 } else { f64::NAN };
            println!(
                "{t:>8} {n:>6} {m:>11.2} {sr:>8.2} {:>11.5} {:>11.5} {:>8.4} {sps:>8.1}",
                avg(lc),
                avg(la),
                avg(lal)
            );
            win_rets.clear();
            win_succ = 0;
            (lc, la, lal, n_l) = (0.0, 0.0, 0.0, 0);
            win_start = Instant::now();
        }
    }
    let secs = start.elapsed().as_secs_f64();
    println!(
        "trained {steps} steps in {secs:.1} s: {:.1} env steps/s including {} updates; {n_success} successful episodes",
        steps as f64 / secs,
        sac.updates()
    );
}
