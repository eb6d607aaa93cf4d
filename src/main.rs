//! `fame`: the command-line program over the run directory (see README.md).

use std::path::PathBuf;

use anyhow::{Context, Result};
use clap::{Parser, Subcommand};
use fame_pipeline::config::{Algo, EvalConfig, LearnerConfig, RunConfig};
use fame_pipeline::continual::{self, RunOptions};
use fame_pipeline::jobs;
use fame_pipeline::rollout::{read_actions, rollout, Actions};
use fame_storage::{Checkpoints, Manifest, RunDir, Table};

#[derive(Parser)]
#[command(name = "fame", version, about = "FAME continual reinforcement learning: collection, storage, evaluation")]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Play an environment for N steps and write every step in the storage schema.
    Rollout {
        /// Environment id, e.g. `minatar/breakout` or `minatar/freeway?sticky=0&obs=shared7`.
        #[arg(long)]
        env: String,
        #[arg(long, default_value_t = 0)]
        seed: u64,
        #[arg(long)]
        steps: u64,
        /// Actions to play, one integer or comma-separated vector per line; uniformly random otherwise.
        #[arg(long)]
        actions: Option<PathBuf>,
        /// A run directory (manifest, steps, episodes), or one `.parquet` file of steps.
        #[arg(long)]
        out: PathBuf,
    },
    /// Run a continual-learning config (TOML, see configs/) into a run directory, task by task.
    Run {
        config: PathBuf,
        /// The run directory; default `runs/<config name>-<time>`.
        #[arg(long)]
        out: Option<PathBuf>,
        /// Continue a stopped run in `--out` from its last complete task.
        #[arg(long, requires = "out")]
        resume: bool,
        /// Also write the summary as JSON to this file.
        #[arg(long)]
        summary_json: Option<PathBuf>,
        /// Override the config's method (one line per method of `fame_pipeline::METHODS`).
        #[arg(long, help = fame_pipeline::method_help())]
        method: Option<String>,
        /// Override the config's seed.
        #[arg(long)]
        seed: Option<u64>,
    },
    /// Run a grid of configs (a sweep file: a base config, a grid over its fields, the resources of a cell)
    /// on Ray: each cell one `fame run` into `OUT/<cell>/`. Again on the same OUT it continues: complete
    /// cells are skipped, the others resume.
    Sweep {
        sweep: PathBuf,
        /// The sweep directory; default `runs/<sweep file name>`.
        #[arg(long)]
        out: Option<PathBuf>,
        /// A Ray cluster to join (`HOST:PORT`, `auto`; default `$RAY_ADDRESS`); none: Ray on this machine.
        #[arg(long)]
        address: Option<String>,
        /// CPUs of the local Ray instance (default: all of this machine's; at least 1).
        #[arg(long, conflicts_with = "address")]
        cpus: Option<std::num::NonZeroUsize>,
        /// Accept cells made by different versions of fame or of the environments' Python packages.
        #[arg(long)]
        mixed_versions: bool,
    },
    /// Train one learner on one task into a run directory (steps, episodes, checkpoint, evaluation): a
    /// one-task run of the Reset method, so every other command works on it. PPO steps its preset's
    /// environments side by side (cartpole 4, paper 8) and stores every step of each; its steps interleave
    /// (index = vector step x environments + environment, storage/README.md).
    Train {
        #[arg(long)]
        env: String,
        /// dqn (MinAtar), sac (Meta-World) or ppo (ALE with preset paper; vector observations, e.g.
        /// gym/CartPole-v1, with preset cartpole).
        #[arg(long, default_value = "dqn")]
        algo: Algo,
        /// dqn: paper, paper-meta-lr or minatar; sac: paper; ppo: paper (Nature CNN, 8 envs x 128 steps) or
        /// cartpole (2x64 tanh MLPs, 4 envs x 128 steps).
        #[arg(long, default_value = "paper")]
        preset: String,
        /// Environment steps in all (for ppo: all environments together, a multiple of their number).
        #[arg(long)]
        steps: u64,
        /// The learner trains on the reward times this (the paper divides Meta-World rewards by 500).
        #[arg(long)]
        reward_scale: Option<f32>,
        /// Evaluation episodes of the checkpoint (default 10).
        #[arg(long)]
        eval_episodes: Option<u32>,
        /// Evaluation episodes are cut at this many steps (default 300, the paper's MinAtar cap; for ppo
        /// 27000, so that the environment's own limit ends them: CartPole's 500 steps, ALE's 108k frames).
        #[arg(long)]
        eval_cap: Option<u32>,
        /// Evaluate a PPO policy by sampling its actions from the logits instead of taking the argmax.
        #[arg(long)]
        eval_sample: bool,
        #[arg(long, default_value_t = 0)]
        seed: u64,
        #[arg(long)]
        out: PathBuf,
    },
    /// Build the meta buffers of a run from its stored steps (into a variant with --variant).
    Curate {
        run: PathBuf,
        #[arg(long)]
        last_n: Option<u64>,
        #[arg(long)]
        capacity: Option<u64>,
        /// balanced or fifo.
        #[arg(long)]
        policy: Option<String>,
        #[arg(long)]
        variant: Option<String>,
    },
    /// Train the chain of meta learners from the stored meta buffers and fast checkpoints, then evaluate
    /// them; with --variant into variants/NAME, leaving the run's own files untouched.
    Integrate {
        run: PathBuf,
        /// kl, q-l2 or q-l2-all (wd applies to SAC).
        #[arg(long)]
        divergence: String,
        #[arg(long)]
        variant: Option<String>,
        /// behaviour (stored actions) or greedy (relabelled by each task's fast learner).
        #[arg(long)]
        actions: Option<String>,
        #[arg(long)]
        epochs: Option<usize>,
    },
    /// Export every checkpoint of a run (or of a variant) as ONNX: `model.onnx` beside `model.safetensors`.
    Export {
        run: PathBuf,
        #[arg(long)]
        variant: Option<String>,
        /// Also write a model card, checkpoints/README.md: what each file is, its inputs and outputs, the
        /// task it was taken at and its evaluation scores.
        #[arg(long)]
        card: bool,
    },
    /// Evaluate the checkpoints of a run (or of a variant) through ONNX Runtime on every task, with the
    /// run's evaluation settings and seeds, and rewrite its `evals` table (exporting missing models first).
    Eval {
        run: PathBuf,
        #[arg(long)]
        variant: Option<String>,
        /// Episodes per checkpoint and task; the run's `eval.episodes` by default.
        #[arg(long)]
        episodes: Option<u32>,
        /// Roles to evaluate, comma-separated (fast, meta); all by default. Rows of other roles are kept.
        #[arg(long, value_delimiter = ',')]
        learners: Vec<String>,
        /// Sample the actions of PPO policies from their logits instead of taking the argmax.
        #[arg(long)]
        sample: bool,
    },
    /// The continual-RL metrics of runs (average performance, forgetting, forward transfer against a
    /// Reset run) and, over several runs, per-method aggregates (mean +- SE, IQM with bootstrap CI).
    Metrics {
        #[arg(required = true)]
        runs: Vec<PathBuf>,
        /// Metrics of this variant of every run (its meta learners).
        #[arg(long)]
        variant: Option<String>,
        /// A Reset run of the same sequence and budget, for forward transfer (a sweep directory's cells are
        /// paired with its own Reset cells instead).
        #[arg(long)]
        reference: Option<PathBuf>,
        /// table, json or csv.
        #[arg(long, default_value = "table")]
        format: String,
        /// Forward-transfer definition: paper, fame-code or continual-world.
        #[arg(long, default_value = "paper")]
        ft: String,
        /// The score: return, or success (the success rate, for tasks that define success: Meta-World).
        #[arg(long, default_value = "return")]
        score: String,
        /// Whose evaluations: fast or meta (default: the meta learner where a run has one, FAME's and
        /// PT-DQN's permanent network, else the fast learner).
        #[arg(long)]
        learner: Option<String>,
        /// The curves forward transfer comes from: training (the training episodes' returns) or eval (the
        /// fast learner's evaluations at its checkpoints within each task, `eval.checkpoint_every`). The
        /// JSON names both.
        #[arg(long, default_value = "training")]
        curves: String,
        /// Forgetting's units: position (the paper's F = 1/K sum_i p_i(iT) - p_i(KT), every task position),
        /// last or first (each distinct task once, from its last or first occurrence).
        #[arg(long, default_value = "position")]
        forgetting: String,
        /// Where forgetting's p_i(iT) comes from: evaluation (the learner's evaluation at the end of task i,
        /// the paper's) or training (the training curve's last window of task i, the authors' MinAtar code).
        #[arg(long, default_value = "evaluation")]
        forgetting_from: String,
        /// Also write each run's metrics as its `metrics.json` (under the run's write lock). Without it the
        /// runs are only read, so metrics work on a read-only run.
        #[arg(long)]
        save: bool,
    },
    /// The paper's tables (report.md) and figures (PNG and SVG, their numbers in figures.json): per method
    /// with 95% bootstrap bands, training curves, average performance after each task and at every checkpoint,
    /// p_i(t) per task, warm-up choices by kind of arriving task, and rliable's interval estimates,
    /// probability of improvement and performance profiles.
    Report {
        #[arg(required = true)]
        runs: Vec<PathBuf>,
        /// A Reset run of the same sequence and budget, for forward transfer.
        #[arg(long)]
        reference: Option<PathBuf>,
        /// The score of the tables and the evaluation figures: return, or success (Meta-World).
        #[arg(long, default_value = "return")]
        score: String,
        /// One line per run in the curve figures (coloured by method) instead of each method's line and band.
        #[arg(long)]
        per_run: bool,
        /// A method's line over its runs: mean (the paper's figures) or iqm.
        #[arg(long, default_value = "mean")]
        curve_statistic: String,
        #[arg(long)]
        out: PathBuf,
    },
    /// Print the documented columns of the run directory's tables (Markdown).
    Schema {
        /// One table (steps, episodes, evals, meta_buffer); all when omitted.
        table: Option<String>,
    },
    /// List the named task sequences, or the environment ids of one.
    Sequences { name: Option<String> },
    /// Summarise a run directory: manifest, tables, checkpoints.
    Inspect { run: PathBuf },
    /// Check every file of a run, variant, sweep or export against its recorded SHA-256 (`.fame.sha256` in
    /// each directory) and its format: names every bad file and how to repair it, and fails if there is one.
    /// Reads only.
    Verify { path: PathBuf },
    /// Write the run's steps and episodes as a rosbag2 bag (MCAP + metadata.yaml), by default RUN/mcap.
    Mcap {
        run: PathBuf,
        #[arg(long)]
        out: Option<PathBuf>,
    },
    /// Share a run as a dataset other tools load: `dataset export RUN --format hf --out DIR`
    #[command(subcommand)]
    Dataset(DatasetCommand),
}

#[derive(Subcommand)]
enum DatasetCommand {
    /// Write the run's steps and episodes as a dataset: `hf`, a Hugging Face dataset directory (Parquet per
    /// task split and a dataset card, README.md) that `datasets.load_dataset(DIR, "steps", split="task_00")`
    /// opens; `minari`, a Minari dataset under DIR (MINARI_DATASETS_PATH=DIR, then
    /// `minari.load_dataset("fame/<run>-v0")`); `lerobot`, a LeRobot v3 dataset at DIR
    /// (`LeRobotDataset("fame/<run>", root=DIR)`).
    Export {
        run: PathBuf,
        /// The format: hf (Hugging Face datasets), minari or lerobot.
        #[arg(long, value_enum)]
        format: DatasetFormat,
        /// Minari: the dataset id (default fame/<run id>-v0).
        #[arg(long)]
        dataset_id: Option<String>,
        /// Minari: its data format, parquet or arrow.
        #[arg(long, default_value = "parquet")]
        data_format: String,
        /// A new or empty directory, or an earlier export (replaced whole).
        #[arg(long)]
        out: PathBuf,
        /// Only these task positions, e.g. 0,2.
        #[arg(long, value_delimiter = ',')]
        tasks: Option<Vec<u16>>,
        /// Only the steps and episodes of one phase: train, warmup, or all.
        #[arg(long, default_value = "all")]
        phase: String,
        /// LeRobot: frames per second (`timestamp` = frame_index / fps; 1 makes it the step number).
        #[arg(long, default_value_t = 1)]
        fps: u32,
        /// LeRobot: a data file ends at the first episode boundary past this many MB.
        #[arg(long, default_value_t = 100.0)]
        file_mb: f64,
        /// LeRobot: data files per chunk directory.
        #[arg(long, default_value_t = 1000)]
        chunk_size: u32,
    },
    /// Read a Minari dataset (one `dataset export --format minari` wrote, or anyone's) as a run directory of
    /// steps and episodes, for `fame curate` and `fame integrate` (the behaviour KL integration: the meta
    /// learner is distilled from the stored actions; no fast checkpoints come with the data).
    Import {
        /// The format: minari.
        #[arg(value_enum)]
        format: ImportFormat,
        /// The dataset id, e.g. fame/run-v0.
        dataset_id: String,
        /// The MINARI_DATASETS_PATH root the dataset lies under (default: Minari's own).
        #[arg(long)]
        datasets_path: Option<PathBuf>,
        /// A run config: the learner whose network the meta learner takes, the meta and evaluation settings
        /// and the seed (its sequence is replaced by the dataset's tasks).
        #[arg(long)]
        config: PathBuf,
        /// A new or empty directory, or an earlier import (replaced whole).
        #[arg(long)]
        out: PathBuf,
    },
}

#[derive(Clone, Copy, clap::ValueEnum)]
enum ImportFormat {
    Minari,
}

#[derive(Clone, Copy, clap::ValueEnum)]
enum DatasetFormat {
    Hf,
    Minari,
    Lerobot,
}

fn main() {
    restore_sigpipe();
    if let Err(e) = run(Cli::parse()) {
        eprintln!("error: {}", message(&e));
        eprintln!("fame-error: {}", error_kind(&e));
        std::process::exit(1);
    }
}

/// Output piped into a reader that stops early (`fame inspect RUN | head`) ends the program quietly, as for
/// other command-line tools, instead of a panic on the failed write: Rust ignores SIGPIPE by default.
fn restore_sigpipe() {
    #[cfg(target_os = "linux")]
    {
        extern "C" {
            fn signal(signum: i32, handler: usize) -> usize;
        }
        const SIGPIPE: i32 = 13;
        const SIG_DFL: usize = 0;
        // SAFETY: called first thing in main, before any thread exists; SIG_DFL is a valid disposition.
        unsafe {
            signal(SIGPIPE, SIG_DFL);
        }
    }
}

/// What a failure was, printed as the last line of stderr, `fame-error: KIND` (README.md, "Errors"): `config`
/// a bad setting or argument, `not-found` no such run, variant or file, `refused` refused to protect data
/// (another job writes there, a link, a directory fame did not write), `damaged` a file that is not what it
/// should be, `failed` anything else. Scripts and the Python package tell them apart without reading the
/// message; the exit status of every failure stays 1 (clap's usage errors: 2).
fn error_kind(e: &anyhow::Error) -> &'static str {
    use fame_pipeline::PipelineError as P;
    use fame_storage::StorageError as S;
    // A full disk is never damage, whichever library's words carry it.
    if e.chain().any(fame_storage::error::is_disk_full) {
        return "failed";
    }
    let storage = |s: &S| match s {
        S::ManifestMissing { .. } => "not-found",
        S::Variant { detail, .. } if detail.starts_with("no such variant") => "not-found",
        S::Variant { .. } => "config",
        S::Io { source, .. } if source.kind() == std::io::ErrorKind::NotFound => "not-found",
        S::Locked { .. } | S::Symlink { .. } | S::NotOwned { .. } => "refused",
        S::Parquet { .. } | S::Arrow { .. } | S::Schema { .. } | S::ManifestInvalid { .. } | S::Mcap { .. } | S::Checkpoint { .. } | S::Corrupt { .. } | S::Digest { .. } | S::Damaged { .. } => {
            "damaged"
        }
        _ => "failed",
    };
    for cause in e.chain() {
        // `PipelineError::Partial` holds what stopped it boxed.
        if let Some(p) = cause.downcast_ref::<P>().or_else(|| cause.downcast_ref::<Box<P>>().map(|b| b.as_ref())) {
            return match p {
                // What stopped it is its source, next in the chain.
                P::Partial { .. } => continue,
                P::Config(_) => "config",
                P::Storage(s) => storage(s),
                P::Io { source, .. } if source.kind() == std::io::ErrorKind::NotFound => "not-found",
                _ => "failed",
            };
        }
        if let Some(s) = cause.downcast_ref::<S>() {
            return storage(s);
        }
    }
    "failed"
}

/// The error with its causes, each once: the library errors already end with their source's text (they
/// name the file and what happened), so a cause the message ends with is not repeated.
fn message(e: &anyhow::Error) -> String {
    let mut text = e.to_string();
    for cause in e.chain().skip(1) {
        let c = cause.to_string();
        if !text.ends_with(&c) {
            text = format!("{text}: {c}");
        }
    }
    if e.chain().any(fame_storage::error::is_disk_full) && !text.contains("the disk is full") {
        text.push_str(" (the disk is full; free space there and run the command again: what was complete is kept)");
    }
    text
}

fn run(cli: Cli) -> Result<()> {
    match cli.command {
        Command::Rollout { env, seed, steps, actions, out } => {
            let actions = match actions {
                Some(path) => Actions::Listed(read_actions(&path)?),
                None => Actions::Random,
            };
            let s = rollout(&env, seed, steps, &actions, &out)
                .with_context(|| format!("rollout of `{env}` into {}", out.display()))?;
            let mean = s.mean_return.map_or("-".to_string(), |r| format!("{r:.3}"));
            println!(
                "{}: {} steps, {} episodes, mean return {mean}, {:.0} steps/s",
                s.out.display(),
                s.steps,
                s.episodes,
                s.steps_per_second
            );
        }
        Command::Run { config, out, resume, summary_json, method, seed } => {
            let cfg = RunConfig::load_with(&config, method.as_deref(), seed)?;
            let out = out.unwrap_or_else(|| {
                let stem = config.file_stem().map(|s| s.to_string_lossy().into_owned()).unwrap_or_else(|| "run".into());
                let stamp = humantime::format_rfc3339_seconds(std::time::SystemTime::now()).to_string().replace(':', "");
                PathBuf::from("runs").join(format!("{stem}-{stamp}"))
            });
            let summary = continual::run(&cfg, &RunOptions::new(out.clone(), resume, true))
            .with_context(|| format!("running {} into {}", config.display(), out.display()))?;
            print!("{}", summary.table());
            if let Some(path) = summary_json {
                std::fs::write(&path, serde_json::to_string_pretty(&summary)?).with_context(|| format!("writing {}", path.display()))?;
            }
        }
        Command::Train { env, algo, preset, steps, reward_scale, eval_episodes, eval_cap, eval_sample, seed, out } => {
            let learner = LearnerConfig { algo, preset, reward_scale, ..LearnerConfig::default() };
            let mut eval = EvalConfig { sample: eval_sample, ..EvalConfig::default() };
            eval.episodes = eval_episodes.unwrap_or(eval.episodes);
            // ALE's own limit of 108,000 frames (27,000 steps at frame skip 4) for PPO's Atari games.
            eval.episode_cap = eval_cap.unwrap_or(if algo == Algo::Ppo { 27_000 } else { eval.episode_cap });
            let cfg = RunConfig::one_task(&env, seed, steps, learner, eval).context("fame train")?;
            let opts = RunOptions {
                resume_hint: "fame train starts a new run and does not resume one: choose a new --out directory",
                ..RunOptions::new(out.clone(), false, true)
            };
            let summary = continual::run(&cfg, &opts)
            .with_context(|| format!("training {algo} on `{env}` into {}", out.display()))?;
            print!("{}", summary.table());
        }
        Command::Curate { run, last_n, capacity, policy, variant } => {
            let s = jobs::curate(&RunDir::new(&run), variant.as_deref(), last_n, capacity, policy.as_deref())
                .with_context(|| format!("curating {}", run.display()))?;
            for r in &s.reports {
                println!("meta buffer after task {}: {} samples {:?}", r.after_task, r.total, r.per_task);
            }
            if s.dropped_meta {
                println!("{}: its meta learners were fitted to the old buffers and are gone; run fame integrate --variant again", s.target.display());
            }
        }
        Command::Integrate { run, divergence, variant, actions, epochs } => {
            let dir = RunDir::new(&run);
            let s = jobs::integrate(&dir, variant.as_deref(), &divergence, actions.as_deref(), epochs)
                .with_context(|| format!("integrating {}", run.display()))?;
            print!("{s}");
        }
        Command::Export { run, variant, card } => {
            let files = fame_pipeline::stages::export::export_run(&RunDir::new(&run), variant.as_deref())
                .with_context(|| format!("exporting the checkpoints of {} to ONNX", run.display()))?;
            for f in &files {
                println!("{}", f.display());
            }
            println!("{} checkpoints exported", files.len());
            if card {
                let path = fame_pipeline::stages::export::write_model_card(&RunDir::new(&run), variant.as_deref())
                    .with_context(|| format!("writing the model card of {}", run.display()))?;
                println!("model card {}", path.display());
            }
        }
        Command::Eval { run, variant, episodes, learners, sample } => {
            let roles = learners
                .iter()
                .map(|l| {
                    fame_storage::Learner::parse(l.trim())
                        .with_context(|| format!("--learners {l}: expected fast, meta, fresh or random"))
                })
                .collect::<Result<Vec<_>>>()?;
            let dir = RunDir::new(&run);
            let report = fame_pipeline::stages::ort_eval::eval_run(&dir, variant.as_deref(), episodes, &roles, sample)
                .with_context(|| format!("evaluating {} through ONNX Runtime", run.display()))?;
            for f in &report.exported {
                println!("exported {}", f.display());
            }
            let tasks: Vec<(u16, String)> = Manifest::load(&dir)?.sequence.iter().map(|t| (t.position, t.name.clone())).collect();
            println!(
                "{}: {} checkpoints x {} tasks x {} episodes, {} rows written ({} of other roles kept), {:.1} s",
                report.target.join("evals").display(),
                report.checkpoints.len(),
                tasks.len(),
                report.episodes,
                report.rows,
                report.kept_rows,
                report.seconds
            );
            println!("mean evaluation return (ONNX Runtime), per checkpoint (role, after task) and evaluated task:");
            print!("{}", report.table(&tasks));
        }
        Command::Sweep { sweep, out, address, cpus, mixed_versions } => {
            let s = fame_pipeline::sweep::Sweep::load(&sweep)?;
            let out = out.unwrap_or_else(|| PathBuf::from("runs").join(sweep.file_stem().map_or("sweep".into(), |s| s.to_string_lossy().into_owned())));
            let address = address.or_else(|| std::env::var("RAY_ADDRESS").ok().filter(|a| !a.is_empty()));
            let opts = fame_pipeline::sweep::SweepOptions { out: out.clone(), address, local_cpus: cpus.map(|n| n.get()), mixed_versions, fame: None };
            let summary = fame_pipeline::sweep::run_sweep(&s, &opts).with_context(|| format!("sweep {} into {}", sweep.display(), out.display()))?;
            println!(
                "sweep {} ({}): {} of {} cells complete ({} already before), {} failed, {:.0} s",
                s.name,
                summary.out.display(),
                summary.complete,
                summary.cells,
                summary.skipped,
                summary.failed.len(),
                summary.seconds
            );
            for (node, versions) in &summary.nodes {
                println!("  {node}: {}", versions.iter().map(|(k, v)| format!("{k} {v}")).collect::<Vec<_>>().join(", "));
            }
            for (cell, error) in &summary.failed {
                println!("  failed: {cell}: {error}");
            }
            if !summary.failed.is_empty() {
                anyhow::bail!("{} cells of the sweep failed after their retries (the others are complete); run the same command again to retry them", summary.failed.len());
            }
        }
        Command::Metrics { runs, variant, reference, format, ft, score, learner, curves, forgetting, forgetting_from, save } => {
            let reference = reference.map(RunDir::new);
            let opts = fame_pipeline::metrics::MetricsOptions {
                ft: fame_pipeline::metrics::ft_options(&ft)?,
                score: fame_pipeline::metrics::Score::parse(&score)?,
                learner: learner.as_deref().map(fame_pipeline::metrics::parse_learner).transpose()?,
                curves: fame_pipeline::metrics::Curves::parse(&curves)?,
                forgetting: fame_pipeline::metrics::forgetting_occurrence(&forgetting)?,
                forgetting_from: fame_pipeline::metrics::ForgettingFrom::parse(&forgetting_from)?,
            };
            // A sweep directory stands for its complete cells, each against the Reset cell of its other values.
            let mut pairs = fame_pipeline::sweep::runs_and_references(&runs, reference.as_ref())?;
            // `--learner meta` over many runs (a sweep): the runs without that learner are left out, and said.
            if let (Some(role), true) = (opts.learner, pairs.len() > 1) {
                let mut without = Vec::new();
                let mut kept = Vec::new();
                for (r, reference) in pairs {
                    if fame_pipeline::metrics::has_learner(&r, variant.as_deref(), role)? {
                        kept.push((r, reference));
                    } else {
                        without.push(r.root().display().to_string());
                    }
                }
                anyhow::ensure!(!kept.is_empty(), "none of the {} runs has a {role} learner", without.len());
                if !without.is_empty() {
                    eprintln!("left out {} runs without a {role} learner: {}", without.len(), without.join(", "));
                }
                pairs = kept;
            }
            let metrics = pairs
                .iter()
                .map(|(r, reference)| {
                    fame_pipeline::metrics::run_metrics_with(r, variant.as_deref(), reference.as_ref(), &opts)
                        .with_context(|| format!("metrics of {}", r.root().display()))
                })
                .collect::<Result<Vec<_>>>()?;
            let aggregates = if metrics.len() > 1 { fame_pipeline::metrics::aggregate(&metrics)? } else { Vec::new() };
            match format.as_str() {
                "table" => print!("{}", fame_pipeline::metrics::table(&metrics, &aggregates)),
                "json" => println!("{}", serde_json::to_string_pretty(&serde_json::json!({ "runs": metrics, "methods": aggregates }))?),
                "csv" => print!("{}", fame_pipeline::metrics::csv(&metrics)),
                other => anyhow::bail!("--format {other}: use table, json or csv"),
            }
            if save {
                let runs: Vec<_> = pairs.iter().map(|(r, _)| r).zip(&metrics).collect();
                fame_pipeline::metrics::save_metrics(&runs, variant.as_deref()).context("metrics --save")?;
            }
        }
        Command::Report { runs, reference, out, score, per_run, curve_statistic } => {
            let pairs = fame_pipeline::sweep::runs_and_references(&runs, reference.map(RunDir::new).as_ref())?;
            let opts = fame_pipeline::report::FigureOptions {
                score: fame_pipeline::metrics::Score::parse(&score)?,
                per_run,
                statistic: fame_pipeline::report::CurveStatistic::parse(&curve_statistic)?,
            };
            let files = fame_pipeline::report::report_pairs(&pairs, &out, &opts)
                .with_context(|| format!("report into {}", out.display()))?;
            for f in files {
                println!("{}", f.display());
            }
        }
        Command::Schema { table } => {
            let tables = match table {
                Some(name) => vec![Table::from_name(&name).with_context(|| {
                    format!("unknown table `{name}`: expected steps, episodes, evals or meta_buffer")
                })?],
                None => Table::ALL.to_vec(),
            };
            for t in tables {
                println!("### `{}`\n\n{}", t.name(), fame_storage::schema::markdown(t));
            }
        }
        Command::Sequences { name: Some(name) } => {
            for id in fame_envs::sequence(&name)? {
                println!("{id}");
            }
        }
        Command::Sequences { name: None } => {
            for s in fame_envs::sequences::SEQUENCES.iter() {
                println!("{:<20} {:>2} tasks  {}", s.name, s.ids().len(), s.description);
            }
        }
        Command::Inspect { run } => inspect(&RunDir::new(run))?,
        Command::Verify { path } => {
            let report = fame_pipeline::verify::verify(&path)?;
            print!("{}", report.text());
            if !report.bad.is_empty() {
                return Err(fame_storage::StorageError::Damaged { path, count: report.bad.len() }.into());
            }
        }
        Command::Dataset(DatasetCommand::Export { run, format, dataset_id, data_format, out, tasks, phase, fps, file_mb, chunk_size }) => {
            let phase = match phase.as_str() {
                "all" => None,
                p => Some(fame_storage::Phase::parse(p).ok_or_else(|| fame_pipeline::PipelineError::Config(format!("--phase {p}: use train, warmup or all")))?),
            };
            let opts = fame_pipeline::datasets::hf::ExportOptions { tasks, phase };
            let dir = RunDir::new(&run);
            let s = match format {
                DatasetFormat::Hf => fame_pipeline::datasets::hf::export_hf(&dir, &out, &opts),
                DatasetFormat::Minari => fame_pipeline::datasets::hf::export_minari(&dir, &out, dataset_id.as_deref(), &data_format, &opts),
                DatasetFormat::Lerobot => {
                    let settings = fame_pipeline::datasets::lerobot::LeRobotSettings { fps, data_files_size_in_mb: file_mb, chunks_size: chunk_size };
                    fame_pipeline::datasets::lerobot::export_lerobot(&dir, &out, &opts, &settings)
                }
            }
            .with_context(|| format!("exporting {} as a dataset", run.display()))?;
            for (table, splits) in &s.rows {
                let listed: Vec<String> = splits.iter().map(|(split, n)| format!("{split} {n}")).collect();
                println!("{table}: {}", listed.join(", "));
            }
            println!("{}: {} files, {:.1} MB, {:.1} s", s.out.display(), s.files, s.bytes as f64 / 1e6, s.seconds);
        }
        Command::Dataset(DatasetCommand::Import { format: ImportFormat::Minari, dataset_id, datasets_path, config, out }) => {
            let s = fame_pipeline::datasets::minari_import::import_minari(&dataset_id, datasets_path.as_deref(), &out, &config)
                .with_context(|| format!("importing the Minari dataset {dataset_id}"))?;
            println!("{}: {} tasks ({}), {} episodes, {} steps, {:.1} s", s.out.display(), s.tasks.len(), s.tasks.join(", "), s.episodes, s.steps, s.seconds);
        }
        Command::Mcap { run, out } => {
            let dir = RunDir::new(&run);
            let s = fame_storage::mcap::export(&dir, out.as_deref())
                .with_context(|| format!("exporting {} to MCAP", run.display()))?;
            println!("{}: {} steps, {} episodes", s.path.display(), s.steps, s.episodes);
        }
    }
    Ok(())
}

fn inspect(run: &RunDir) -> Result<()> {
    let m = Manifest::load(run)?;
    println!("run {} ({}), method {}, seed {}, status {:?}", m.run_id, run.root().display(), m.method, m.seed, m.status);
    println!("spaces: {}", serde_json::to_string(&m.spaces)?);
    for t in &m.sequence {
        println!("  task {:>2} {:<28} {:?} {}/{} steps", t.position, t.name, t.status, t.steps_done, t.steps);
    }
    for table in Table::ALL {
        let s = fame_storage::reader::stats(run, table)?;
        if s.parts > 0 {
            println!("{:<12} {:>10} rows {:>4} parts {:>10.1} MB", table.name(), s.rows, s.parts, s.bytes as f64 / 1e6);
        }
        let recorded: u64 = m.sequence.iter().map(|t| t.steps_done).sum();
        if table == Table::Steps && m.status == fame_storage::Status::Complete && s.rows != recorded {
            println!("warning: the steps table holds {} rows but the manifest records {recorded} steps done", s.rows);
        }
    }
    // Each checkpoint's weights are read whole: a truncated or damaged one is named, not listed as normal.
    let mut damaged = Vec::new();
    for c in Checkpoints::new(run).list()? {
        let onnx = if c.dir.join("model.onnx").exists() { ", model.onnx" } else { "" };
        let at = c.card.step.map_or(String::new(), |s| format!(" step {s}"));
        let state = match c.load() {
            Ok(_) => String::new(),
            Err(e) => {
                damaged.push(c.dir.display().to_string());
                format!(": DAMAGED, {e}")
            }
        };
        println!("checkpoint {} task {}{at} ({}{onnx}){state}", c.card.role, c.card.task_position, c.card.learner);
    }
    for t in &m.sequence {
        if let Some((choice, reason)) = fame_pipeline::records::warmup_choice(run, t.position) {
            println!("warm-up task {}: {} ({reason})", t.position, choice.as_str());
        }
    }
    let variants = run.root().join("variants");
    if let Ok(entries) = std::fs::read_dir(&variants) {
        let mut names: Vec<String> = entries.flatten().map(|e| e.file_name().to_string_lossy().into_owned()).filter(|n| !n.starts_with('.')).collect();
        names.sort();
        for name in names {
            let about = std::fs::read_to_string(run.variant(&name).variant_record())
                .ok()
                .and_then(|t| serde_json::from_str::<jobs::VariantRecord>(&t).ok())
                .map_or("curated only".to_string(), |v| {
                    format!("divergence {:?}, actions {}", v.divergence, serde_json::to_value(v.actions).unwrap_or_default())
                });
            println!("variant {name}: {about}");
        }
    }
    if !damaged.is_empty() {
        let detail = format!("{} damaged checkpoint(s): {}", damaged.len(), damaged.join(", "));
        return Err(fame_storage::StorageError::Checkpoint { path: run.root().to_path_buf(), detail }.into());
    }
    Ok(())
}
