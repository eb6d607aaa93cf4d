//! The per-step cost of the gymnasium bridge beside stepping the same environment from Python directly,
//! measured in the same run.
//!
//! `cargo run --release -p fame-envs --example bridge_bench [-- SECONDS [ROUNDS]]` (default 3 s, 2 rounds;
//! the best round of each side is reported, which keeps the figures stable on a shared machine).
//!
//! | bridge id | Python side (`envs/bench/bridge_bench.py`) |
//! | --- | --- |
//! | `gym/CartPole-v1` | `gymnasium.make("CartPole-v1")`, `env.step(a)` |
//! | `metaworld/reach` | `ALL_V3_ENVIRONMENTS_GOAL_HIDDEN["reach-v3-goal-hidden"](seed=0)`, `env.step(a)`, `info["success"]`, reset every 200 steps |
//! | `ale/Freeway` | the same pipeline in Python (`envs/bench/ale_reference.py`), and the bare emulator calls |
//!
//! Both sides play uniformly random actions drawn in advance and reset an episode that ends. A bridge
//! step includes converting the observation into the environment's buffer (f32 or bytes).

use std::hint::black_box;
use std::path::Path;
use std::process::{Command, ExitCode};
use std::time::{Duration, Instant};

use fame_envs::gym::python::python_path;
use fame_envs::{make, ActionRef, Space};

const CHUNK: usize = 500;

/// Microseconds per step of the bridged environment `id`, over at least `budget`.
fn bridge_us(id: &str, budget: Duration) -> Result<f64, String> {
    let mut env = make(id).map_err(|e| e.to_string())?;
    let mut state = 0x2545_F491_4F6C_DD1D_u64;
    let mut next = || {
        state ^= state << 13;
        state ^= state >> 7;
        state ^= state << 17;
        state
    };
    let (discrete, continuous): (Vec<i64>, Vec<[f32; 4]>) = match env.action_space() {
        Space::Discrete { n } => ((0..CHUNK).map(|_| (next() % n) as i64).collect(), vec![]),
        Space::Box { .. } => (
            vec![],
            (0..CHUNK)
                .map(|_| std::array::from_fn(|_| (next() % 2001) as f32 / 1000.0 - 1.0))
                .collect(),
        ),
    };
    let mut steps = 0usize;
    let start = Instant::now();
    while start.elapsed() < budget {
        for i in 0..CHUNK {
            let action = if discrete.is_empty() {
                ActionRef::Continuous(&continuous[i])
            } else {
                ActionRef::Discrete(discrete[i])
            };
            let step = env.step(action).map_err(|e| e.to_string())?;
            black_box(env.observation());
            if step.terminated || step.truncated {
                env.reset(None).map_err(|e| e.to_string())?;
            }
        }
        steps += CHUNK;
    }
    Ok(start.elapsed().as_secs_f64() * 1e6 / steps as f64)
}

/// Microseconds per step on the Python side (and of the bare emulator, for ALE).
fn python_us(name: &str, budget: Duration) -> Result<(f64, Option<f64>), String> {
    let python = python_path();
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("bench/bridge_bench.py");
    let out = Command::new(&python)
        .arg(&script)
        .arg(name)
        .arg(budget.as_secs_f64().to_string())
        .output()
        .map_err(|e| format!("cannot run {}: {e}; run scripts/setup.sh", python.display()))?;
    if !out.status.success() {
        return Err(format!(
            "{} {name} failed: {}",
            script.display(),
            String::from_utf8_lossy(&out.stderr)
        ));
    }
    let row: serde_json::Value = serde_json::from_slice(&out.stdout)
        .map_err(|e| format!("bad output from {}: {e}", script.display()))?;
    let us =
        |v: &serde_json::Value| v["seconds"].as_f64().unwrap() * 1e6 / v["steps"].as_f64().unwrap();
    Ok((us(&row), row.get("emulator").map(us)))
}

fn main() -> ExitCode {
    println!("{}", fame_envs::machine::Machine::this().line());
    let mut args = std::env::args().skip(1);
    let seconds: f64 = args.next().and_then(|s| s.parse().ok()).unwrap_or(3.0);
    let rounds: usize = args.next().and_then(|s| s.parse().ok()).unwrap_or(2);
    let budget = Duration::from_secs_f64(seconds);
    let cases = [
        ("gym/CartPole-v1", "cartpole"),
        ("metaworld/reach", "metaworld-reach"),
        ("ale/Freeway", "ale-freeway"),
    ];
    println!("gymnasium bridge vs Python, microseconds per step (best of {rounds} rounds of {seconds} s)");
    println!(
        "{:<18} {:>12} {:>12} {:>10} {:>12} {:>12}",
        "env", "bridge us", "python us", "py/bridge", "bridge st/s", "python st/s"
    );
    let mut failed = false;
    for (id, name) in cases {
        let mut bridge = f64::INFINITY;
        let mut python = f64::INFINITY;
        let mut emulator: Option<f64> = None;
        for _ in 0..rounds {
            match bridge_us(id, budget) {
                Ok(us) => bridge = bridge.min(us),
                Err(e) => {
                    eprintln!("{id}: {e}");
                    failed = true;
                }
            }
            match python_us(name, budget) {
                Ok((us, emu)) => {
                    python = python.min(us);
                    if let Some(e) = emu {
                        emulator = Some(emulator.map_or(e, |m: f64| m.min(e)));
                    }
                }
                Err(e) => {
                    eprintln!("{name}: {e}");
                    failed = true;
                }
            }
        }
        println!(
            "{id:<18} {bridge:>12.1} {python:>12.1} {:>9.2}x {:>12.0} {:>12.0}",
            python / bridge,
            1e6 / bridge,
            1e6 / python
        );
        if let Some(e) = emulator {
            println!(
                "{:<18} {:>12} {e:>12.1}   (Python, emulator calls only)",
                "", ""
            );
        }
    }
    if failed {
        ExitCode::FAILURE
    } else {
        ExitCode::SUCCESS
    }
}
