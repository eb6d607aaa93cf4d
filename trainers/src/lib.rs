//! The learners of fame: everything that turns observations into weights, with no storage and no run
//! directory. The pipeline drives every algorithm through two interfaces ([`learner`]): a [`Learner`] in
//! training and a [`Policy`] as stored networks act, with [`NetSpec`] the shape a checkpoint card records.
//!
//! Its layers, from the bottom (the primitives import nothing above them; the interfaces name the
//! Q-network's config for its card, and the registry every algorithm, as the one list of them):
//!
//! - primitives, named by no algorithm: [`params`] (parameters as plain data, one loader), [`layer`]
//!   (layers and their initialisation), `conv` (patches), [`columns`] (a column-per-task network's
//!   composition and names), `maths`, `linalg`, [`adam`], [`replay`], [`rng`], [`ceiling`] (the measured
//!   rate of the `gemm` kernel the updates run on, for the benches), and [`export`] (the names and metadata
//!   keys every ONNX graph shares, over `fame-onnx`);
//! - the interfaces ([`learner`]) and the one list of learners ([`registry`]);
//! - the fast learners, one folder each with the algorithm read top to bottom in its `mod.rs` and its
//!   network, gradients and ONNX graph beside it: DQN for MinAtar ([`dqn`]), SAC for Meta-World ([`sac`]),
//!   PPO for the ALE Atari modes and vector observations ([`ppo`]); the column-per-task networks of
//!   ProgressiveNet (in `ppo::net` and `sac::net`) and CompoNet's modules ([`componet`], and
//!   `componet_grad`: a module's passes written out for SAC's update);
//! - the baselines' own learners ([`baselines`]: PT-DQN over DQN, PackNet over any of the three);
//! - FAME's meta learning ([`fame`]): integration under KL, Wasserstein or Q-value L2, and the warm-up's
//!   decision rules (the BC terms of the warm-up are in each learner's loss).
//!
//! No file imports a file that imports it, and no primitive imports a layer above it
//! (`scripts/module-graph.py`, run by `scripts/test.sh`).
//!
//! It depends on `fame-envs` (observations, spaces) and `fame-onnx` only.
//!
//! Threading: candle's CPU pools read `RAYON_NUM_THREADS` / `CANDLE_NUM_THREADS` once, at their first
//! use. For these small networks a single thread is 3-5x faster than candle's default pools on this
//! project's 2-core machines, so [`init_threads`] (called by every learner's constructor) sets both to
//! `1` when they are not set. Set them yourself before the first candle call to choose otherwise.
//!
//! Memory: candle allocates a fresh buffer for every tensor op (megabytes for the paper network's
//! 2048x256 layer and its Adam moments). With glibc's default thresholds those buffers are mmapped or
//! trimmed back to the system and page-faulted in again at every update: measured, that was 44% of a
//! DQN update's time (9.1 s system time of 21.0 s for 600 steps). [`init_threads`] therefore also raises
//! glibc's mmap and trim thresholds (`mallopt`, on Linux with glibc only; the `MALLOC_*_` environment
//! variables, if set, are overridden).

// Primitives: plain maths, parameters and layers, named by no algorithm.
pub mod adam;
pub mod ceiling;
pub mod columns;
pub(crate) mod conv;
pub mod export;
pub mod layer;
pub(crate) mod linalg;
pub(crate) mod maths;
pub mod params;
pub mod replay;
pub mod rng;

// The interfaces and the one list of learners.
pub mod learner;
pub mod registry;

// Networks shared by algorithms, then the algorithms, each in its folder with its network, gradients and
// ONNX graph.
pub mod componet;
pub(crate) mod componet_grad;
pub mod dqn;
pub mod ppo;
pub mod sac;

// The baselines' own learners and FAME's meta learning.
pub mod baselines;
pub mod fame;

pub use learner::{Bc, Learner, NetSpec, Policy, TrainMasks, Transitions};
pub use registry::{load_policy, Algo, LearnerSettings};
pub use dqn::{BcRegulariser, Dqn, DqnConfig, Epsilon, NetPreset, TdLoss, Transition};
pub use dqn::net::{QNet, QNetConfig};
pub use params::NamedParam;
pub use baselines::packnet::{PackNet, PackNetConfig};
pub use baselines::ptdqn::{Consolidation, Distillation, PtDqn, PtDqnConfig, PtQNet};
pub use ppo::{Act, Ppo, PpoBc, PpoLearner, PpoConfig, PpoNetwork, PpoStats, Rollout};
pub use replay::{ContinuousReplay, Replay, ReplayBuffer};
pub use sac::{Sac, SacConfig, SacLosses, SacTransition};

/// Sets `RAYON_NUM_THREADS=1` and `CANDLE_NUM_THREADS=1` for the variables that are unset, once per
/// process. Call it at the start of `main` (before other threads exist) to be safe; learners call it
/// too, so a program that does nothing gets single-threaded candle.
pub fn init_threads() {
    static ONCE: std::sync::Once = std::sync::Once::new();
    ONCE.call_once(|| {
        tune_malloc();
        for var in ["RAYON_NUM_THREADS", "CANDLE_NUM_THREADS"] {
            if std::env::var_os(var).is_none() {
                std::env::set_var(var, "1");
            }
        }
    });
}

/// Keeps large freed blocks in the heap (glibc: `M_MMAP_THRESHOLD` 32 MiB, its maximum, `M_TRIM_THRESHOLD` 1 GiB,
/// `M_TOP_PAD` 64 MiB), so that candle's per-op buffers are reused instead of page-faulted in anew.
fn tune_malloc() {
    #[cfg(all(target_os = "linux", target_env = "gnu"))]
    {
        extern "C" {
            fn mallopt(param: i32, value: i32) -> i32;
        }
        const M_TRIM_THRESHOLD: i32 = -1;
        const M_TOP_PAD: i32 = -2;
        const M_MMAP_THRESHOLD: i32 = -3;
        // SAFETY: mallopt only changes allocator parameters; it is safe to call at any time.
        unsafe {
            mallopt(M_MMAP_THRESHOLD, 32 << 20); // glibc refuses more than 32 MiB on 64-bit
            mallopt(M_TRIM_THRESHOLD, 1 << 30);
            mallopt(M_TOP_PAD, 64 << 20);
        }
    }
}
