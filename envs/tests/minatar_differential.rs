//! Native MinAtar against the Python `minatar` 1.0.15 package, step for step.
//!
//! `minatar_oracle.py` (next to this file) plays the reference trajectories in the project's Python
//! environment and writes every reset and step; each test replays the same actions natively and compares
//! observation, reward and terminal at every record, reporting the first difference. The interpreter is
//! `$FAME_PYTHON` if set, else `<workspace>/.venv/bin/python` (made by `scripts/setup.sh`).

use std::path::PathBuf;
use std::process::Command;
use std::thread;

use fame_envs::minatar::MinAtarGame;
use fame_envs::{make, ActionRef, ObsRef};

const LARGE_SEEDS: [u64; 2] = [123_456_789, 4_294_967_295];

/// One run of the oracle: one game, several seeds, the same options for all.
struct Job {
    game: MinAtarGame,
    seeds: Vec<u64>,
    steps: usize,
    sticky: f64,
    ramping: bool,
    minimal_actions: bool,
    /// "random", or "guided" (a heuristic that reaches rarer situations; full action set only).
    policy: &'static str,
    /// Acts made after a terminal before resetting (the reference answers them with reward 0).
    after_terminal: usize,
}

impl Job {
    fn native_id(&self) -> String {
        let actions = if self.minimal_actions {
            "minimal"
        } else {
            "full"
        };
        format!(
            "minatar/{}?sticky={}&ramping={}&actions={actions}",
            self.game.name(),
            self.sticky,
            self.ramping
        )
    }

    fn describe(&self) -> String {
        format!(
            "{} (policy {}, {} acts past terminals)",
            self.native_id(),
            self.policy,
            self.after_terminal
        )
    }

    fn oracle_json(&self) -> String {
        let seeds: Vec<String> = self.seeds.iter().map(u64::to_string).collect();
        format!(
            r#"{{"game":"{}","seeds":[{}],"steps":{},"sticky":{},"ramping":{},"actions":"{}","policy":"{}","after_terminal":{}}}"#,
            self.game.name(),
            seeds.join(","),
            self.steps,
            self.sticky,
            self.ramping,
            if self.minimal_actions {
                "minimal"
            } else {
                "full"
            },
            self.policy,
            self.after_terminal
        )
    }
}

fn python() -> PathBuf {
    if let Some(python) = std::env::var_os("FAME_PYTHON") {
        return python.into();
    }
    let manifest = std::path::PathBuf::from(std::env::var("CARGO_MANIFEST_DIR").unwrap_or_else(|_| env!("CARGO_MANIFEST_DIR").into()));
    let workspace = manifest.parent().expect("envs/ sits in the workspace");
    let python = workspace.join(".venv/bin/python");
    assert!(
        python.exists(),
        "the MinAtar differential test needs the project's Python environment, and {} is missing: \
         run scripts/setup.sh (or point FAME_PYTHON at a python with numpy and minatar==1.0.15)",
        python.display()
    );
    python
}

fn run_oracle(job: &Job) -> Vec<u8> {
    let script = std::path::PathBuf::from(std::env::var("CARGO_MANIFEST_DIR").unwrap_or_else(|_| env!("CARGO_MANIFEST_DIR").into())).join("tests/minatar_oracle.py");
    let python = python();
    let output = Command::new(&python)
        .arg(&script)
        .arg(job.oracle_json())
        .output()
        .unwrap_or_else(|e| {
            panic!(
                "cannot run {}: {e}; run scripts/setup.sh or set FAME_PYTHON",
                python.display()
            )
        });
    assert!(
        output.status.success(),
        "the oracle failed for {} ({}): {}",
        job.describe(),
        output.status,
        String::from_utf8_lossy(&output.stderr)
    );
    output.stdout
}

/// One record of the oracle's trace (see minatar_oracle.py).
struct Record<'a> {
    kind: u8,
    action: u8,
    reward: i16,
    terminal: bool,
    /// numpy.packbits of the observation: most significant bit first.
    packed_obs: &'a [u8],
}

impl<'a> Record<'a> {
    fn parse(bytes: &'a [u8]) -> Record<'a> {
        Record {
            kind: bytes[0],
            action: bytes[1],
            reward: i16::from_le_bytes([bytes[2], bytes[3]]),
            terminal: bytes[4] != 0,
            packed_obs: &bytes[5..],
        }
    }

    fn obs_bit(&self, i: usize) -> u8 {
        (self.packed_obs[i / 8] >> (7 - i % 8)) & 1
    }
}

/// Where in a job a record sits, for messages.
struct Position {
    seed: u64,
    act: usize,
    episode: usize,
    frame: usize,
}

impl std::fmt::Display for Position {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "seed {}, act {} (episode {}, frame {})",
            self.seed, self.act, self.episode, self.frame
        )
    }
}

fn compare_obs(
    job: &Job,
    at: &Position,
    what: &str,
    native: ObsRef<'_>,
    record: &Record<'_>,
) -> Result<(), String> {
    let ObsRef::U8(native) = native else {
        return Err(format!("{}: observation is not bytes", job.describe()));
    };
    let channels = job.game.channels();
    let differing: Vec<String> = (0..100 * channels)
        .filter(|&i| native[i] != record.obs_bit(i))
        .map(|i| {
            let (cell, c) = (i / channels, i % channels);
            format!(
                "(row {}, column {}, channel {c}): python {}, native {}",
                cell / 10,
                cell % 10,
                record.obs_bit(i),
                native[i]
            )
        })
        .collect();
    if differing.is_empty() {
        return Ok(());
    }
    Err(format!(
        "{}, {at}: observation after {what} differs in {} cells: {}",
        job.describe(),
        differing.len(),
        differing
            .iter()
            .take(8)
            .cloned()
            .collect::<Vec<_>>()
            .join("; ")
    ))
}

/// Replays the oracle's trajectory natively; returns the number of acts compared or the first mismatch.
fn replay(job: &Job, trace: &[u8]) -> Result<usize, String> {
    let record_len = 5 + (100 * job.game.channels()).div_ceil(8);
    if !trace.len().is_multiple_of(record_len) {
        return Err(format!(
            "{}: the trace is {} bytes, not whole records of {record_len}",
            job.describe(),
            trace.len()
        ));
    }
    let mut records = trace.chunks_exact(record_len).map(Record::parse);
    let mut next = |at: &Position, kind: u8| -> Result<Record<'_>, String> {
        let record = records
            .next()
            .ok_or_else(|| format!("{}, {at}: the trace ends early", job.describe()))?;
        if record.kind != kind {
            return Err(format!(
                "{}, {at}: expected a record of kind {kind}, found {}",
                job.describe(),
                record.kind
            ));
        }
        Ok(record)
    };
    let mut env = make(&job.native_id()).map_err(|e| e.to_string())?;
    let mut acts = 0;
    for &seed in &job.seeds {
        let mut at = Position {
            seed,
            act: 0,
            episode: 0,
            frame: 0,
        };
        env.reset(Some(seed)).map_err(|e| e.to_string())?;
        compare_obs(
            job,
            &at,
            "the seeded reset",
            env.observation(),
            &next(&at, 0)?,
        )?;
        let mut after = 0;
        for act in 0..job.steps {
            at.act = act;
            let record = next(&at, 1)?;
            let step = env
                .step(ActionRef::Discrete(i64::from(record.action)))
                .map_err(|e| e.to_string())?;
            if step.reward != f64::from(record.reward)
                || step.terminated != record.terminal
                || step.truncated
            {
                return Err(format!(
                    "{}, {at}, action {}: python gives reward {} terminal {}, native reward {} terminated {} truncated {}",
                    job.describe(),
                    record.action,
                    record.reward,
                    record.terminal,
                    step.reward,
                    step.terminated,
                    step.truncated
                ));
            }
            compare_obs(
                job,
                &at,
                &format!("action {}", record.action),
                env.observation(),
                &record,
            )?;
            at.frame += 1;
            acts += 1;
            if step.terminated {
                if after == job.after_terminal {
                    env.reset(None).map_err(|e| e.to_string())?;
                    at.episode += 1;
                    at.frame = 0;
                    compare_obs(job, &at, "the reset", env.observation(), &next(&at, 0)?)?;
                    after = 0;
                } else {
                    after += 1;
                }
            }
        }
    }
    match records.next() {
        Some(_) => Err(format!(
            "{}: the trace has more records than the native replay used",
            job.describe()
        )),
        None => Ok(acts),
    }
}

/// Runs one job per game, two at a time, and fails with every game's first mismatch.
fn check_all_games(job: impl Fn(MinAtarGame) -> Job) {
    let jobs: Vec<Job> = MinAtarGame::ALL.into_iter().map(job).collect();
    let failures: Vec<String> = jobs
        .chunks(2)
        .flat_map(|pair| {
            thread::scope(|s| {
                let running: Vec<_> = pair
                    .iter()
                    .map(|job| s.spawn(|| replay(job, &run_oracle(job))))
                    .collect();
                running
                    .into_iter()
                    .map(|h| h.join().expect("a replay thread panicked"))
                    .collect::<Vec<_>>()
            })
        })
        .zip(&jobs)
        .filter_map(|(result, job)| match result {
            Ok(acts) => {
                assert!(acts >= job.seeds.len() * job.steps);
                None
            }
            Err(mismatch) => Some(mismatch),
        })
        .collect();
    assert!(
        failures.is_empty(),
        "native MinAtar differs from the Python package:\n{}",
        failures.join("\n")
    );
}

#[test]
fn random_play_with_default_options_matches_python() {
    check_all_games(|game| Job {
        game,
        seeds: (0..10).chain(LARGE_SEEDS).collect(),
        steps: 6000,
        sticky: 0.1,
        ramping: true,
        minimal_actions: false,
        policy: "random",
        after_terminal: 0,
    });
}

#[test]
fn guided_play_with_default_options_matches_python() {
    check_all_games(|game| Job {
        game,
        seeds: (100..110).collect(),
        steps: 5000,
        sticky: 0.1,
        ramping: true,
        minimal_actions: false,
        policy: "guided",
        after_terminal: 0,
    });
}

#[test]
fn guided_play_without_ramping_matches_python() {
    check_all_games(|game| Job {
        game,
        seeds: (200..210).collect(),
        steps: 5000,
        sticky: 0.1,
        ramping: false,
        minimal_actions: false,
        policy: "guided",
        after_terminal: 0,
    });
}

/// Sticky probability 0 still draws a number per act; acts past a terminal draw too; seeds of 2^32 and
/// more stand for numpy's array seeds; minimal action sets map to the full set as the package's do.
#[test]
fn minimal_actions_no_sticky_acts_past_terminal_and_wide_seeds_match_python() {
    check_all_games(|game| Job {
        game,
        seeds: (0..10).map(|i| (1 << 32) + i * 1_000_000_007).collect(),
        steps: 5000,
        sticky: 0.0,
        ramping: true,
        minimal_actions: true,
        policy: "random",
        after_terminal: 2,
    });
}
