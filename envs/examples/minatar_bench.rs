//! Native MinAtar steps per second beside the Python package's, measured in the same run.
//!
//! `cargo run --release -p fame-envs --example minatar_bench [-- SECONDS_PER_GAME]` (default 2).
//! Both sides play every game with the default options (sticky actions 0.1, ramping on) and uniformly
//! random actions drawn in advance; a step is one `step` (native, which renders the observation) or
//! `act(a)` plus `state()` (Python), and an episode that ends is reset. The Python side is
//! `envs/bench/minatar_bench.py`, run with `$FAME_PYTHON` or else `<workspace>/.venv/bin/python`.

use std::hint::black_box;
use std::path::{Path, PathBuf};
use std::process::{Command, ExitCode};
use std::time::{Duration, Instant};

use fame_envs::{make, ActionRef, ObsRef, MINATAR_IDS};

const CHUNK: usize = 10_000;

/// Steps per second of the native game `id`, over at least `budget`.
fn native_rate(id: &str, budget: Duration) -> f64 {
    let mut env = make(id).expect("the MinAtar ids are valid");
    let mut state = 0x2545_F491_4F6C_DD1D_u64;
    let actions: Vec<i64> = (0..CHUNK)
        .map(|_| {
            state ^= state << 13;
            state ^= state >> 7;
            state ^= state << 17;
            (state % 6) as i64
        })
        .collect();
    let mut steps = 0;
    let start = Instant::now();
    while start.elapsed() < budget {
        for &a in &actions {
            let step = env.step(ActionRef::Discrete(a)).expect("valid action");
            if step.terminated {
                env.reset(None).expect("reset");
            }
            let ObsRef::U8(obs) = env.observation() else {
                unreachable!("MinAtar observations are bytes")
            };
            black_box(obs);
        }
        steps += CHUNK;
    }
    steps as f64 / start.elapsed().as_secs_f64()
}

fn python() -> PathBuf {
    std::env::var_os("FAME_PYTHON")
        .map(PathBuf::from)
        .unwrap_or_else(|| Path::new(env!("CARGO_MANIFEST_DIR")).join("../.venv/bin/python"))
}

/// Steps per second of each game in the Python package, in the order of `MINATAR_IDS`.
fn python_rates(budget: Duration) -> Result<Vec<f64>, String> {
    let python = python();
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("bench/minatar_bench.py");
    let output = Command::new(&python)
        .arg(&script)
        .arg(budget.as_secs_f64().to_string())
        .output()
        .map_err(|e| {
            format!(
                "cannot run {}: {e}; run scripts/setup.sh or set FAME_PYTHON",
                python.display()
            )
        })?;
    if !output.status.success() {
        return Err(format!(
            "{} failed ({}): {}",
            script.display(),
            output.status,
            String::from_utf8_lossy(&output.stderr)
        ));
    }
    let mut rates = Vec::new();
    for line in String::from_utf8_lossy(&output.stdout).lines() {
        let row: serde_json::Value = serde_json::from_str(line)
            .map_err(|e| format!("bad line from the Python side `{line}`: {e}"))?;
        let steps = row["steps"]
            .as_f64()
            .ok_or(format!("no steps in `{line}`"))?;
        let seconds = row["seconds"]
            .as_f64()
            .ok_or(format!("no seconds in `{line}`"))?;
        rates.push(steps / seconds);
    }
    if rates.len() != MINATAR_IDS.len() {
        return Err(format!(
            "the Python side reported {} games, not {}",
            rates.len(),
            MINATAR_IDS.len()
        ));
    }
    Ok(rates)
}

fn main() -> ExitCode {
    let seconds: f64 = match std::env::args().nth(1).map(|s| s.parse()) {
        None => 2.0,
        Some(Ok(s)) if s > 0.0 => s,
        Some(_) => {
            eprintln!("usage: minatar_bench [SECONDS_PER_GAME]");
            return ExitCode::FAILURE;
        }
    };
    println!("{}", fame_envs::machine::Machine::this().line());
    let budget = Duration::from_secs_f64(seconds);
    let native: Vec<f64> = MINATAR_IDS
        .iter()
        .map(|id| native_rate(id, budget))
        .collect();
    let python = python_rates(budget);
    println!(
        "MinAtar, random actions, default options; steps per second (one core each, same machine)"
    );
    println!(
        "{:<24} {:>16} {:>16} {:>8}",
        "game", "native", "python", "ratio"
    );
    for (i, id) in MINATAR_IDS.iter().enumerate() {
        match &python {
            Ok(py) => println!(
                "{id:<24} {:>16.0} {:>16.0} {:>7.0}x",
                native[i],
                py[i],
                native[i] / py[i]
            ),
            Err(_) => println!("{id:<24} {:>16.0} {:>16} {:>8}", native[i], "-", "-"),
        }
    }
    match python {
        Ok(_) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("the Python side could not be measured: {e}");
            ExitCode::FAILURE
        }
    }
}
