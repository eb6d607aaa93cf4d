//! Learning check for PPO (not part of the test run).
//!
//! `cargo run --release -p fame-trainers --example ppo_learn -- --env ID --preset P --steps N --seed S`
//! e.g. `--env gym/CartPole-v1 --preset cartpole --steps 200000 --seed 1` or
//! `--env 'ale/Freeway?mode=0' --preset paper --steps 2048`. Steps `n_envs` environments made with
//! `fame_envs::make` (each reset with `seed + i`, auto-reset at episode ends; a truncation counts as an
//! episode end, as in CleanRL), anneals the learning rate over `--steps`, and prints per update the
//! environment steps, steps/s (updates included), the mean return of the last 20 finished episodes (the
//! environment's rewards: clipped for `ale/*` ids unless `clip_rewards=false`) and the update's statistics.
//! At the end: the greedy policy and a uniform random policy, 10 episodes each (`--eval-episodes`), on a
//! fresh environment (`--eval-env ID`, default the training id; e.g.
//! `'ale/Freeway?mode=0&clip_rewards=false&episodic_life=false'` for the raw game score). The gymnasium bridge needs `FAME_PYTHON` (e.g. the project's `.venv/bin/python`).

use std::collections::VecDeque;
use std::time::Instant;

use fame_envs::{ActionRef, Env, ObsRef};
use fame_trainers::rng::Rng;
use fame_trainers::{Ppo, PpoConfig};

/// The observations of all environments, concatenated.
enum ObsBuf {
    U8(Vec<u8>),
    F32(Vec<f32>),
}

impl ObsBuf {
    fn write(&mut self, i: usize, env: &dyn Env) {
        match (self, env.observation()) {
            (ObsBuf::U8(b), ObsRef::U8(x)) => b[i * x.len()..(i + 1) * x.len()].copy_from_slice(x),
            (ObsBuf::F32(b), ObsRef::F32(x)) => b[i * x.len()..(i + 1) * x.len()].copy_from_slice(x),
            _ => panic!("observation dtype changed"),
        }
    }
    fn as_ref(&self) -> ObsRef<'_> {
        match self {
            ObsBuf::U8(b) => ObsRef::U8(b),
            ObsBuf::F32(b) => ObsRef::F32(b),
        }
    }
    fn like(env: &dyn Env, n: usize) -> Self {
        match env.observation() {
            ObsRef::U8(x) => ObsBuf::U8(vec![0; n * x.len()]),
            ObsRef::F32(x) => ObsBuf::F32(vec![0.0; n * x.len()]),
        }
    }
}

/// Mean return over `episodes` episodes of `policy` on a fresh `id` environment seeded `seed`.
fn evaluate(id: &str, episodes: usize, seed: u64, policy: &mut dyn FnMut(ObsRef<'_>) -> usize) -> (f64, f64) {
    let mut env = fame_envs::make(id).unwrap_or_else(|e| panic!("{e}"));
    let mut rets = Vec::new();
    for ep in 0..episodes {
        env.reset(Some(seed + ep as u64)).unwrap();
        let mut ret = 0.0;
        loop {
            let a = policy(env.observation());
            let s = env.step(ActionRef::Discrete(a as i64)).unwrap();
            ret += s.reward;
            if s.terminated || s.truncated {
                break;
            }
        }
        rets.push(ret);
    }
    let m = rets.iter().sum::<f64>() / rets.len() as f64;
    let sd = (rets.iter().map(|r| (r - m).powi(2)).sum::<f64>() / rets.len() as f64).sqrt();
    (m, sd)
}

fn main() {
    fame_trainers::init_threads();
    let mut id = "gym/CartPole-v1".to_string();
    let mut preset = "cartpole".to_string();
    let mut steps: u64 = 200_000;
    let mut seed: u64 = 1;
    let mut eval_episodes = 10usize;
    let mut eval_id: Option<String> = None;
    let mut args = std::env::args().skip(1);
    while let Some(a) = args.next() {
        let mut v = || args.next().unwrap_or_else(|| panic!("{a} needs a value"));
        match a.as_str() {
            "--env" => id = v(),
            "--preset" => preset = v(),
            "--steps" => steps = v().parse().expect("--steps N"),
            "--seed" => seed = v().parse().expect("--seed S"),
            "--eval-episodes" => eval_episodes = v().parse().expect("--eval-episodes N"),
            "--eval-env" => eval_id = Some(v()),
            other => panic!("unknown argument {other}: use --env ID --preset P --steps N --seed S [--eval-episodes N] [--eval-env ID]"),
        }
    }
    let mut cfg = PpoConfig::preset(&preset).unwrap_or_else(|e| panic!("{e}"));
    cfg.total_steps = steps;
    let n = cfg.n_envs;
    let mut envs: Vec<Box<dyn Env>> = (0..n).map(|_| fame_envs::make(&id).unwrap_or_else(|e| panic!("{e}"))).collect();
    for (i, e) in envs.iter_mut().enumerate() {
        e.reset(Some(seed + i as u64)).unwrap();
    }
    let mut ppo = Ppo::for_env(cfg.clone(), envs[0].as_ref(), seed).unwrap_or_else(|e| panic!("{e}"));
    println!(
        "env {id}: obs {:?}, {} actions; preset {preset}, {steps} steps, seed {seed}; {} parameters; {cfg:?}",
        ppo.obs_shape(),
        ppo.actions(),
        ppo.net().parameter_count()
    );
    let mut obs = ObsBuf::like(envs[0].as_ref(), n);
    for (i, e) in envs.iter().enumerate() {
        obs.write(i, e.as_ref());
    }
    let mut starts = vec![true; n];
    let mut rewards = vec![0f32; n];
    let mut ep_ret = vec![0f64; n];
    let mut recent: VecDeque<f64> = VecDeque::new();
    let mut episodes = 0usize;
    let updates = (steps / cfg.batch_size() as u64).max(1);
    let log_every = (updates / 40).max(1);
    let start = Instant::now();
    let (mut t_act, mut t_env, mut t_upd) = (0f64, 0f64, 0f64);
    println!("{:>9} {:>8} {:>9} {:>6} {:>9} {:>9} {:>8} {:>7} {:>7} {:>9}", "step", "steps/s", "return20", "eps", "pg_loss", "v_loss", "entropy", "kl", "clipfr", "lr");
    for u in 1..=updates {
        for _ in 0..cfg.n_steps {
            let t0 = Instant::now();
            let act = ppo.act(obs.as_ref(), n).unwrap();
            let t1 = Instant::now();
            let mut next_starts = vec![false; n];
            for (i, e) in envs.iter_mut().enumerate() {
                let s = e.step(ActionRef::Discrete(act.actions[i] as i64)).unwrap();
                rewards[i] = s.reward as f32;
                ep_ret[i] += s.reward;
                if s.terminated || s.truncated {
                    recent.push_back(ep_ret[i]);
                    if recent.len() > 20 {
                        recent.pop_front();
                    }
                    episodes += 1;
                    ep_ret[i] = 0.0;
                    e.reset(None).unwrap();
                    next_starts[i] = true;
                }
            }
            t_env += t1.elapsed().as_secs_f64();
            t_act += (t1 - t0).as_secs_f64();
            ppo.store(obs.as_ref(), &starts, &act, &rewards).unwrap();
            for (i, e) in envs.iter().enumerate() {
                obs.write(i, e.as_ref());
            }
            starts = next_starts;
        }
        let t0 = Instant::now();
        let s = ppo.update(obs.as_ref(), &starts).unwrap();
        t_upd += t0.elapsed().as_secs_f64();
        if u % log_every == 0 || u == updates {
            let done = u * cfg.batch_size() as u64;
            let m = if recent.is_empty() { f64::NAN } else { recent.iter().sum::<f64>() / recent.len() as f64 };
            println!(
                "{done:>9} {:>8.0} {m:>9.2} {episodes:>6} {:>9.4} {:>9.4} {:>8.4} {:>7.4} {:>7.3} {:>9.2e}",
                done as f64 / start.elapsed().as_secs_f64(),
                s.policy_loss,
                s.value_loss,
                s.entropy,
                s.approx_kl,
                s.clip_frac,
                s.learning_rate
            );
        }
    }
    let secs = start.elapsed().as_secs_f64();
    let done = updates * cfg.batch_size() as u64;
    println!(
        "trained {done} steps ({updates} updates) in {secs:.1} s: {:.0} steps/s; time in act {t_act:.1} s, env steps {t_env:.1} s, updates {t_upd:.1} s ({:.3} s per update)",
        done as f64 / secs,
        t_upd / updates as f64
    );
    let eval_seed = 1_000_000 + seed;
    let eval_id = eval_id.unwrap_or_else(|| id.clone());
    let (gm, gs) = evaluate(&eval_id, eval_episodes, eval_seed, &mut |o| ppo.greedy_actions(o, 1).unwrap()[0]);
    let mut rng = Rng::new(seed ^ 0xDEAD_BEEF);
    let k = ppo.actions() as u64;
    let (rm, rs) = evaluate(&eval_id, eval_episodes, eval_seed, &mut |_| rng.below(k) as usize);
    println!("evaluation on {eval_id} over {eval_episodes} episodes: greedy {gm:.2} +- {gs:.2}, random {rm:.2} +- {rs:.2}");
}
