//! Update-only speed of the DQN learner (not part of the test run): fills the replay buffer with random
//! 0/1 observations and times `Dqn::update` (sample a batch, target forward, online forward, loss,
//! backward, Adam), with a target copy every `target_update_every` updates, as `bench/dqn_torch/dqn_torch.py
//! update N` does for PyTorch.
//!
//! `cargo run --release -p fame-trainers --example dqn_update_bench -- [UPDATES] [PRESET] [FILL] [DENSITY] [THREADS]`
//! (defaults 500, paper, 10000, 0.1, and the learner's default update threads: 2 on two cores or more). Prints ms per update and the achieved GFLOP/s of the network maths.

use std::time::Instant;

use fame_trainers::rng::Rng;
use fame_trainers::{Dqn, DqnConfig};

fn main() {
    fame_trainers::init_threads();
    let machine = fame_envs::machine::Machine::this();
    println!("{}", machine.line());
    let args: Vec<String> = std::env::args().skip(1).collect();
    let updates: u64 = args.first().map(|s| s.parse().expect("UPDATES")).unwrap_or(500);
    let preset = args.get(1).map(String::as_str).unwrap_or("paper");
    let fill: usize = args.get(2).map(|s| s.parse().expect("FILL")).unwrap_or(10_000);
    let density: f64 = args.get(3).map(|s| s.parse().expect("DENSITY")).unwrap_or(0.1);
    let threads: Option<usize> = args.get(4).map(|s| s.parse().expect("THREADS"));
    let cfg = DqnConfig::preset(preset).unwrap_or_else(|e| panic!("{e}"));
    let (obs_shape, actions) = ([10, 10, 7], 6);
    let mut dqn = Dqn::new(cfg.clone(), obs_shape, actions, 0).unwrap();
    if let Some(t) = threads {
        dqn.set_update_threads(t);
    }
    let mut rng = Rng::new(7);
    let ol = 700;
    let (mut o, mut o2) = (vec![0u8; ol], vec![0u8; ol]);
    for _ in 0..fill {
        o.iter_mut().for_each(|x| *x = (rng.uniform() < density) as u8);
        o2.iter_mut().for_each(|x| *x = (rng.uniform() < density) as u8);
        let a = rng.below(actions as u64) as usize;
        dqn.remember(&o, a, (rng.uniform() < 0.05) as u8 as f32, &o2, rng.uniform() < 0.01);
    }
    for _ in 0..20 {
        dqn.update().unwrap();
    }
    let start = Instant::now();
    for i in 1..=updates {
        dqn.update().unwrap();
        if i % cfg.target_update_every == 0 {
            dqn.sync_target().unwrap();
        }
    }
    let secs = start.elapsed().as_secs_f64();
    let ms = secs * 1e3 / updates as f64;
    // Multiply-adds of one forward pass on one observation: conv (P x F x C*9), hidden (F*P x H), head (H x A).
    let n = dqn.net_config();
    let macs = (n.positions() * n.conv_channels * n.patch_len() + n.flat() * n.hidden + n.hidden * n.actions) as f64;
    let fwd = 2.0 * macs * cfg.batch_size as f64; // FLOPs of one batch forward
    // Target forward + online forward + backward (~2x forward: input and weight gradients; the conv input
    // gradient is not needed but counted in the 2x convention).
    let flops = fwd + fwd + 2.0 * fwd;
    let (gflops, threads) = (flops / (ms * 1e-3) / 1e9, dqn.update_threads());
    // The kernels' ceiling here: large squares, and the update's own products (a half batch on each thread:
    // the conv's patches, the hidden layer, the head).
    use fame_trainers::ceiling::{Ceiling, Shape};
    let half = cfg.batch_size.div_ceil(threads);
    let shapes = [
        Shape { m: half * n.positions(), k: n.patch_len(), n: n.conv_channels },
        Shape { m: half, k: n.flat(), n: n.hidden },
        Shape { m: half, k: n.hidden, n: n.actions },
    ];
    println!(
        "fame update: preset {preset}, batch {}, {updates} updates in {secs:.2} s: {ms:.3} ms/update, {gflops:.2} GFLOP/s \
         ({:.1} MFLOP/update), update threads {threads} ({}; {}; {})",
        cfg.batch_size,
        flops / 1e6,
        Ceiling::square(threads).share(gflops),
        Ceiling::measure(&shapes, threads, 0.5).share(gflops),
        machine.share_of_peak(gflops, threads)
    );
}
