//! Update-only speed of PPO with the paper's Atari settings (not part of the test run): fills each rollout
//! (8 environments x 128 steps) with random (4, 84, 84) byte frames, actions sampled by the policy and random
//! rewards, and times `Ppo::update` (GAE, then 4 epochs x 4 minibatches of 256 through the Nature CNN, Adam,
//! gradient clipping), as `bench/ppo_torch/ppo_torch.py UPDATES` does for PyTorch (CleanRL's update).
//!
//! `cargo run --release -p fame-trainers --example ppo_update_bench -- [UPDATES] [COLUMNS] [--threads 1|2]
//! [--componet] [--autograd]` (defaults 3 and 1; COLUMNS > 1: a ProgressiveNet network of that many columns,
//! the last one training, or with `--componet` a CompoNet of that many modules; `--threads`: the update's
//! threads, default `FAME_UPDATE_THREADS` or 2 on two cores; `--autograd`: candle's autograd instead of the
//! written-out update, for comparison).

use std::time::Instant;

use fame_envs::ObsRef;
use fame_trainers::columns::Composition;
use fame_trainers::rng::Rng;
use fame_trainers::{Ppo, PpoConfig};

fn main() {
    fame_trainers::init_threads();
    let machine = fame_envs::machine::Machine::this();
    println!("{}", machine.line());
    let args: Vec<String> = std::env::args().skip(1).collect();
    let autograd = args.iter().any(|a| a == "--autograd");
    let threads: Option<usize> = args.iter().position(|a| a == "--threads").map(|i| args.get(i + 1).and_then(|s| s.parse().ok()).expect("--threads 1|2"));
    let positional: Vec<&String> = args.iter().enumerate().filter(|(i, a)| !a.starts_with("--") && (*i == 0 || args[i - 1] != "--threads")).map(|(_, a)| a).collect();
    let updates: usize = positional.first().map(|s| s.parse().expect("UPDATES")).unwrap_or(3);
    let columns: usize = positional.get(1).map(|s| s.parse().expect("COLUMNS")).unwrap_or(1);
    let composition = if args.iter().any(|a| a == "--componet") { Composition::CompoNet } else { Composition::Progressive };
    let cfg = PpoConfig { columns, composition, ..PpoConfig::paper() };
    let (n, frame) = (cfg.n_envs, 4 * 84 * 84);
    let built = Instant::now();
    let mut ppo = Ppo::new(cfg.clone(), &[4, 84, 84], 3, 0).unwrap();
    println!("network built (drawing the initial weights): {:.2} s", built.elapsed().as_secs_f64());
    ppo.set_autograd(autograd);
    if let Some(t) = threads {
        ppo.set_update_threads(t);
    }
    let path = if autograd { "candle autograd".to_string() } else { format!("written out, {} update threads", ppo.update_threads()) };
    println!("network: {columns} column(s), {composition:?}");
    let mut rng = Rng::new(1);
    let mut obs = vec![0u8; n * frame];
    let starts = vec![false; n];
    let (mut total, mut acting) = (0.0, 0.0);
    for u in 0..=updates {
        for _ in 0..cfg.n_steps {
            obs.iter_mut().for_each(|x| *x = (rng.below(256)) as u8);
            let t = Instant::now();
            let act = ppo.act(ObsRef::U8(&obs), n).unwrap();
            if u > 0 {
                acting += t.elapsed().as_secs_f64();
            }
            let rewards: Vec<f32> = (0..n).map(|_| (rng.uniform() < 0.05) as u8 as f32).collect();
            ppo.store(ObsRef::U8(&obs), &starts, &act, &rewards).unwrap();
        }
        let t = Instant::now();
        ppo.update(ObsRef::U8(&obs), &starts).unwrap();
        let s = t.elapsed().as_secs_f64();
        if u > 0 {
            total += s; // the first update is a warm-up
        }
    }
    let per = total / updates as f64;
    println!("acting (the policy's forward pass on {n} observations and sampling): {:.2} ms per step", 1e3 * acting / (updates * cfg.n_steps) as f64);
    // Nature CNN forward on (4, 84, 84): 9.34M multiply-adds; backward counted as 2x forward; 4 epochs x 1,024 samples.
    let gflop = 2.0 * 9.34e6 * 3.0 * 4.0 * 1024.0 / 1e9;
    if columns > 1 {
        // Each column's forward and the laterals cost more than one network: no FLOP count is claimed.
        println!(
            "fame PPO update ({path}), {composition:?} of {columns} columns ({} parameters, {} training): {per:.2} s per update",
            ppo.net().parameter_count(),
            ppo.net().vars().iter().map(|v| v.elem_count()).sum::<usize>()
        );
        return;
    }
    let threads = if autograd { 1 } else { ppo.update_threads() };
    // The kernels' ceiling here: large squares, and the update's own products on a half minibatch of 128
    // frames per thread (conv1 in chunks of 8 frames, conv2, conv3, fc).
    use fame_trainers::ceiling::{Ceiling, Shape};
    let shapes = [Shape { m: 8 * 400, k: 256, n: 32 }, Shape { m: 128 * 81, k: 512, n: 64 }, Shape { m: 128 * 49, k: 576, n: 64 }, Shape { m: 128, k: 3136, n: 512 }];
    println!(
        "fame PPO update ({path}; Nature CNN, 8x128 steps, 4 epochs x 4 minibatches, {} parameters): {per:.2} s per update, {:.1} GFLOP/s ({gflop:.0} GFLOP; {}; {}; {})",
        ppo.net().parameter_count(),
        gflop / per,
        Ceiling::square(threads).share(gflop / per),
        Ceiling::measure(&shapes, threads, 0.5).share(gflop / per),
        machine.share_of_peak(gflop / per, threads)
    );
}
