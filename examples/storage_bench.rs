//! Storage benchmark: steps per second written and read, and bytes per step, for MinAtar-shaped and
//! Meta-World-shaped rows, beside pyarrow writing and reading the same rows on the same machine.
//!
//! `cargo run --release --example storage_bench -- [ROWS]` (default 500000); needs `scripts/setup.sh`.

use std::path::Path;
use std::process::Command;
use std::time::Instant;

use fame_storage::{
    batches, reader, Action, Dtype, Learner, Phase, RunDir, Space, Spaces, StepRow, Table, TableWriter, Value,
    WriterOptions,
};

/// Deterministic data with the texture of the real thing: a few objects moving on 10x10 planes (MinAtar),
/// a smooth random walk of 39 floats (Meta-World).
struct Data {
    spaces: Spaces,
    obs_bytes: Vec<u8>,
    obs_floats: Vec<f32>,
    actions: Vec<f32>,
}

fn splitmix(state: &mut u64) -> u64 {
    *state = state.wrapping_add(0x9E37_79B9_7F4A_7C15);
    let mut z = *state;
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

fn minatar(rows: usize) -> Data {
    let mut rng = 1u64;
    let mut objects: Vec<(usize, usize, usize)> = (0..6).map(|c| (c % 7, c, 9 - c)).collect();
    let mut obs = vec![0u8; rows * 700];
    for r in 0..rows {
        for o in objects.iter_mut() {
            let m = splitmix(&mut rng) % 5;
            match m {
                0 if o.1 > 0 => o.1 -= 1,
                1 if o.1 < 9 => o.1 += 1,
                2 if o.2 > 0 => o.2 -= 1,
                3 if o.2 < 9 => o.2 += 1,
                _ => {}
            }
            obs[r * 700 + (o.1 * 10 + o.2) * 7 + o.0] = 1;
        }
        for x in 0..10 {
            obs[r * 700 + (9 * 10 + x) * 7 + 6] = 1; // a static row, like a paddle lane or a road
        }
    }
    Data {
        spaces: Spaces {
            observation: Space::Box { shape: vec![10, 10, 7], dtype: Dtype::Bool, low: 0.into(), high: 1.into() },
            action: Space::Discrete { n: 6 },
        },
        obs_bytes: obs,
        obs_floats: vec![],
        actions: vec![],
    }
}

fn metaworld(rows: usize) -> Data {
    let mut rng = 2u64;
    let mut state = [0f32; 39];
    let mut obs = Vec::with_capacity(rows * 39);
    let mut actions = Vec::with_capacity(rows * 4);
    for _ in 0..rows {
        for (i, s) in state.iter_mut().enumerate() {
            if i < 18 {
                *s += ((splitmix(&mut rng) >> 40) as f32 / (1u64 << 24) as f32 - 0.5) * 0.01;
            }
        }
        obs.extend_from_slice(&state);
        for _ in 0..4 {
            actions.push((splitmix(&mut rng) >> 40) as f32 / (1u64 << 23) as f32 - 1.0);
        }
    }
    Data {
        spaces: Spaces {
            observation: Space::Box { shape: vec![39], dtype: Dtype::F32, low: "-inf".into(), high: "inf".into() },
            action: Space::Box { shape: vec![4], dtype: Dtype::F32, low: (-1).into(), high: 1.into() },
        },
        obs_bytes: vec![],
        obs_floats: obs,
        actions,
    }
}

fn row<'a>(d: &'a Data, i: usize) -> StepRow<'a> {
    let (observation, action) = match d.spaces.action {
        Space::Discrete { .. } => (Value::Bytes(&d.obs_bytes[i * 700..(i + 1) * 700]), Action::Discrete((i % 6) as i64)),
        _ => (Value::Floats(&d.obs_floats[i * 39..(i + 1) * 39]), Action::Continuous(&d.actions[i * 4..(i + 1) * 4])),
    };
    StepRow {
        index: i as u64,
        episode_index: (i / 200) as u64,
        frame_index: (i % 200) as u32,
        task_index: 0,
        task_position: 0,
        task_name: "bench/task",
        task_step: i as u64,
        phase: if i % 200 < 10 { Phase::Warmup } else { Phase::Train },
        learner: Learner::Fast,
        seed: 0,
        observation,
        action,
        reward: (i % 7 == 0) as u8 as f32,
        terminated: i % 200 == 199,
        truncated: false,
    }
}

fn main() -> anyhow::Result<()> {
    let rows: usize = std::env::args().nth(1).map(|a| a.parse()).transpose()?.unwrap_or(500_000);
    let python = Path::new(env!("CARGO_MANIFEST_DIR")).join(".venv/bin/python");
    anyhow::ensure!(python.exists(), "{} is missing: run scripts/setup.sh", python.display());
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("bench/pyarrow_storage.py");
    println!("{}", fame_envs::machine::Machine::this().line());
    println!("{rows} rows per shape; one thread writing; zstd level 1; default row groups\n");
    println!(
        "| shape | fame write steps/s | fame read steps/s | fame bytes/step | pyarrow write steps/s | pyarrow read steps/s | pyarrow bytes/step | write ratio | read ratio |"
    );
    println!("| --- | --- | --- | --- | --- | --- | --- | --- | --- |");
    for (name, data) in [("MinAtar 10x10x7 bool", minatar(rows)), ("Meta-World 39 f32", metaworld(rows))] {
        let dir = tempfile::tempdir()?;
        let run = RunDir::new(dir.path());
        let t = Instant::now();
        let mut w = TableWriter::create(run.partition_dir(Table::Steps, 0), Table::Steps, &data.spaces, WriterOptions::default())?;
        for i in 0..rows {
            w.push(&row(&data, i))?;
        }
        w.finish()?;
        let write = rows as f64 / t.elapsed().as_secs_f64();

        let t = Instant::now();
        let mut n = 0usize;
        for b in batches(&run, Table::Steps)? {
            n += b?.num_rows();
        }
        anyhow::ensure!(n == rows, "read {n} rows of {rows}");
        let read = rows as f64 / t.elapsed().as_secs_f64();
        let bytes = reader::stats(&run, Table::Steps)?.bytes as f64 / rows as f64;

        let out = Command::new(&python).arg(&script).arg(run.partition_dir(Table::Steps, 0)).output()?;
        anyhow::ensure!(out.status.success(), "pyarrow benchmark failed: {}", String::from_utf8_lossy(&out.stderr));
        let py: serde_json::Value = serde_json::from_slice(&out.stdout)?;
        let (pw, pr, pb) = (py["write_steps_per_s"].as_f64().unwrap(), py["read_steps_per_s"].as_f64().unwrap(), py["bytes_per_step"].as_f64().unwrap());
        println!(
            "| {name} | {write:.0} | {read:.0} | {bytes:.1} | {pw:.0} | {pr:.0} | {pb:.1} | {:.2} | {:.2} |",
            write / pw,
            read / pr
        );
    }
    Ok(())
}
