//! `fame eval`: the evaluation of a run's checkpoints through ONNX Runtime, from their exported
//! `model.onnx` (written first where missing, `crate::stages::export`), on every task of the sequence with the
//! run's evaluation settings and the same episode seeds as the evaluation inside the loop, so that its
//! rows replace the loop's (candle) rows one for one. The new `evals` table is written in a hidden sibling
//! and put in place of the old one whole (`fame_storage::atomic::replace_dir`), under the directory's write
//! lock: a failure or a kill leaves the old table as it was.

use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
use std::sync::Mutex;
use std::time::Instant;

use fame_evaluators::OnnxPolicy;
use fame_storage::{BatchRows, Checkpoint, Checkpoints, EvalRow, Learner, Manifest, RunDir, Table, TableWriter, WriterOptions};
use fame_trainers::export::{GREEDY_ACTION, PPO_LOGITS, SAC_ACTION};

use crate::config::RunConfig;
use crate::stages::evaluate::eval_seed;
pub use crate::stages::evaluate::EvalRecord;
use crate::stages::evaluate::{eval_mode, evaluate, ActionBatch, BatchPolicy};
use crate::stages::export::{card_role, check_model, export_checkpoint, export_missing, head_model_path, model_path, run_manifest, run_method};
use crate::target::Target;
use crate::io::for_each_batch;
use crate::{PipelineError, Result};

/// Checkpoints evaluated at once (each ONNX Runtime session runs on one thread).
pub const EVAL_THREADS: usize = 2;

/// The greedy policy of an exported checkpoint: a Q-network's `greedy_action` output (ArgMax of
/// `q_values`, lowest index on ties, as [`crate::stages::policy::Greedy`] plays a Q-network), a PPO policy's `greedy_action`
/// (ArgMax of `logits`, as a candle PPO policy; uint8 images or float vectors in) or a
/// SAC actor's deterministic `action` output (`tanh(mean)`, as a candle actor).
pub struct OrtGreedy {
    policy: OnnxPolicy,
    /// The model gives continuous actions (`SAC_ACTION`) rather than a greedy index.
    continuous: bool,
}

impl OrtGreedy {
    /// Loads an exported model; it must have the int64 `greedy_action` output of
    /// `fame_trainers::export::qnet_onnx` or `ppo_policy_onnx` (observations as the environment gives them),
    /// or the float input and `action` output of `sac_actor_onnx`.
    pub fn load(path: impl AsRef<Path>) -> Result<Self> {
        let policy = OnnxPolicy::load(path)?;
        let has = |name: &str| policy.output_names().iter().any(|n| n == name);
        let continuous = !has(GREEDY_ACTION) && has(SAC_ACTION);
        if !has(GREEDY_ACTION) && !continuous {
            return Err(PipelineError::Invalid(format!(
                "ONNX model {} has neither `{GREEDY_ACTION}` nor `{SAC_ACTION}` among its outputs {:?}: it is not a fame policy export",
                policy.path().display(),
                policy.output_names()
            )));
        }
        Ok(OrtGreedy { policy, continuous })
    }

    pub fn policy(&self) -> &OnnxPolicy {
        &self.policy
    }
}

impl OrtGreedy {
    fn run(&mut self, obs: fame_envs::ObsRef<'_>, n: usize) -> Result<fame_evaluators::PolicyOutputs> {
        Ok(match obs {
            fame_envs::ObsRef::U8(o) => self.policy.run_u8(o, n)?,
            fame_envs::ObsRef::F32(o) => self.policy.run_f32(o, n)?,
        })
    }
}

impl BatchPolicy for OrtGreedy {
    fn logits(&mut self, obs: fame_envs::ObsRef<'_>, n: usize) -> Result<Option<Vec<f32>>> {
        if !self.policy.output_names().iter().any(|o| o == PPO_LOGITS) {
            return Ok(None);
        }
        let outputs = self.run(obs, n)?;
        let logits = outputs.f32(PPO_LOGITS).ok_or_else(|| {
            PipelineError::Invalid(format!("ONNX model {}: output `{PPO_LOGITS}` is not float", self.policy.path().display()))
        })?;
        Ok(Some(logits.to_vec()))
    }

    fn actions(&mut self, obs: fame_envs::ObsRef<'_>, n: usize, out: &mut ActionBatch) -> Result<()> {
        let outputs = self.run(obs, n)?;
        let path = self.policy.path();
        let bad = |detail: String| PipelineError::Invalid(format!("ONNX model {}: {detail}", path.display()));
        if self.continuous {
            let values = outputs.f32(SAC_ACTION).ok_or_else(|| bad(format!("output `{SAC_ACTION}` is not float")))?;
            if n == 0 || values.len() % n != 0 {
                return Err(bad(format!("`{SAC_ACTION}` has {} values for a batch of {n}", values.len())));
            }
            *out = ActionBatch::Continuous { dim: values.len() / n, values: values.to_vec() };
            return Ok(());
        }
        let actions = outputs.i64(GREEDY_ACTION).ok_or_else(|| bad(format!("output `{GREEDY_ACTION}` is not int64")))?;
        if actions.len() != n {
            return Err(bad(format!("`{GREEDY_ACTION}` has {} values for a batch of {n}", actions.len())));
        }
        let actions = actions.iter().map(|&a| usize::try_from(a).map_err(|_| bad(format!("negative action {a}")))).collect::<Result<Vec<_>>>()?;
        *out = ActionBatch::Discrete(actions);
        Ok(())
    }
}

/// Every row of the `evals` table of `dir` (the run or a variant), in [`EvalRecord::key`] order.
pub fn read_evals(dir: &RunDir) -> Result<Vec<EvalRecord>> {
    let mut out = Vec::new();
    for_each_batch(dir, Table::Evals, None, |rows: &BatchRows<'_>| {
        for r in rows.iter::<EvalRow>() {
            out.push(EvalRecord::from_row(&r?));
        }
        Ok(())
    })?;
    out.sort_by_key(EvalRecord::key);
    Ok(out)
}

/// What `fame eval` did for one checkpoint.
#[derive(Clone, Debug)]
pub struct CheckpointEval {
    pub role: Learner,
    pub task_position: u16,
    /// An intermediate checkpoint's step within its task; None at the task's end.
    pub step: Option<u64>,
    pub model: PathBuf,
    /// Mean return on every task of the sequence: (eval task position, mean).
    pub means: Vec<(u16, f64)>,
    pub seconds: f64,
}

/// What `fame eval` did.
#[derive(Clone, Debug)]
pub struct EvalReport {
    /// The run or variant directory whose `evals` table was rewritten.
    pub target: PathBuf,
    /// The `model.onnx` files that were missing and exported first.
    pub exported: Vec<PathBuf>,
    /// The checkpoints evaluated, ordered by role and task.
    pub checkpoints: Vec<CheckpointEval>,
    /// Episodes per checkpoint and task.
    pub episodes: u32,
    /// Rows written by this evaluation.
    pub rows: usize,
    /// Rows of other roles kept from the earlier table.
    pub kept_rows: usize,
    pub seconds: f64,
}

impl EvalReport {
    /// The per-checkpoint table of mean returns (one column per eval task).
    pub fn table(&self, manifest_tasks: &[(u16, String)]) -> String {
        let mut s = format!("{:<6} {:>5} {:>9}", "role", "task", "step");
        for (p, _) in manifest_tasks {
            s += &format!(" {:>9}", format!("task {p}"));
        }
        s += &format!(" {:>9} {:>8}\n", "mean", "seconds");
        for c in &self.checkpoints {
            s += &format!("{:<6} {:>5} {:>9}", c.role.as_str(), c.task_position, c.step.map_or("end".into(), |s| s.to_string()));
            for (p, _) in manifest_tasks {
                match c.means.iter().find(|(t, _)| t == p) {
                    Some((_, m)) => s += &format!(" {m:>9.3}"),
                    None => s += &format!(" {:>9}", "-"),
                }
            }
            let avg = c.means.iter().map(|m| m.1).sum::<f64>() / c.means.len().max(1) as f64;
            s += &format!(" {avg:>9.3} {:>8.1}\n", c.seconds);
        }
        for (p, name) in manifest_tasks {
            s += &format!("task {p}: {name}\n");
        }
        s
    }
}


/// One checkpoint's report and rows.
type Evaluated = (CheckpointEval, Vec<EvalRecord>);

/// Evaluates one checkpoint from its `model.onnx` on every task; its rows in key order.
fn eval_checkpoint(
    ckpt: &Checkpoint,
    manifest: &Manifest,
    cfg: &RunConfig,
    episodes: u32,
) -> Result<Evaluated> {
    let timer = Instant::now();
    let role = card_role(ckpt)?;
    let path = model_path(ckpt);
    let mut policy = OrtGreedy::load(&path)?;
    check_model(ckpt, &path, policy.policy().metadata())?;
    // MultiHead: a task whose head the checkpoint has plays with it (`model-task=NN.onnx`).
    let mut heads: std::collections::BTreeMap<u16, OrtGreedy> = Default::default();
    let e = &cfg.eval;
    let mode = eval_mode(e);
    let mut rows = Vec::new();
    let mut means = Vec::new();
    for task in &manifest.sequence {
        let seed = eval_seed(cfg.seed, task.position);
        let head = head_model_path(ckpt, task.task_index);
        if head.exists() && !heads.contains_key(&task.task_index) {
            let model = OrtGreedy::load(&head)?;
            check_model(ckpt, &head, model.policy().metadata())?;
            heads.insert(task.task_index, model);
        }
        let player = match heads.get_mut(&task.task_index) {
            Some(h) => h,
            None => &mut policy,
        };
        let results = evaluate(&task.name, player, episodes, e, seed)?;
        rows.extend(EvalRecord::episodes(role, ckpt.card.task_position, ckpt.card.step, task, mode, seed, &results));
        means.push((task.position, results.iter().map(|r| r.episode_return).sum::<f64>() / results.len().max(1) as f64));
    }
    let report =
        CheckpointEval { role, task_position: ckpt.card.task_position, step: ckpt.card.step, model: path, means, seconds: timer.elapsed().as_secs_f64() };
    Ok((report, rows))
}

/// `fame eval`: evaluates through ONNX Runtime every checkpoint of the chosen `roles` (all when empty) of
/// the run, or of `run.variant(name)`, on every task of the sequence, `episodes` episodes each (the run's
/// `eval.episodes` by default) with the run's cap, epsilon and evaluation seeds, and rewrites that
/// directory's `evals` table with the new rows; rows of roles not evaluated are kept. `sample` samples
/// the actions of categorical (PPO) policies whatever the run's `eval.sample` (its rows are marked
/// stochastic).
pub fn eval_run(run: &RunDir, variant: Option<&str>, episodes: Option<u32>, roles: &[Learner], sample: bool) -> Result<EvalReport> {
    let timer = Instant::now();
    let manifest = run_manifest(run)?;
    let mut cfg = RunConfig::from_manifest(run, &manifest)?;
    cfg.eval.sample |= sample;
    let target = Target::existing(run, variant)?;
    let dir = target.dir.clone();
    let episodes = episodes.unwrap_or(cfg.eval.episodes);
    if episodes == 0 {
        return Err(PipelineError::Config("--episodes 0: evaluate at least one episode".into()));
    }
    fame_storage::atomic::recover_replace(&dir.table_dir(Table::Evals))?;

    let all = Checkpoints::new(&dir).list()?;
    let mut chosen = Vec::new();
    for c in all {
        let role = card_role(&c)?;
        if roles.is_empty() || roles.contains(&role) {
            chosen.push(c);
        }
    }
    if chosen.is_empty() {
        let which = if roles.is_empty() { "any".to_string() } else { roles.iter().map(|r| r.as_str()).collect::<Vec<_>>().join(",") };
        return Err(PipelineError::Invalid(format!("{}: no {which} checkpoints to evaluate", dir.checkpoints_dir().display())));
    }
    let mut exported = Vec::new();
    if variant.is_none() && run_method(&manifest)?.run.has_models_by_task() {
        // Its per-task models must match the checkpoints: export the fast ones again (cheap).
        for c in chosen.iter().filter(|c| c.card.role == Learner::Fast.as_str()) {
            exported.push(export_checkpoint(&dir, &manifest, c)?);
        }
    }
    exported.extend(export_missing(&dir, &manifest, &chosen)?);
    fame_evaluators::init_runtime()?;

    // The checkpoints, spread over the threads as they free up.
    let next = AtomicUsize::new(0);
    let failed = AtomicBool::new(false);
    let results: Mutex<Vec<Option<Evaluated>>> = Mutex::new(vec![None; chosen.len()]);
    let threads = EVAL_THREADS.min(chosen.len());
    std::thread::scope(|s| -> Result<()> {
        let handles: Vec<_> = (0..threads)
            .map(|_| {
                s.spawn(|| -> Result<()> {
                    loop {
                        let i = next.fetch_add(1, Ordering::SeqCst);
                        if i >= chosen.len() || failed.load(Ordering::SeqCst) {
                            return Ok(());
                        }
                        match eval_checkpoint(&chosen[i], &manifest, &cfg, episodes) {
                            Ok(r) => results.lock().expect("no thread panics holding it")[i] = Some(r),
                            Err(e) => {
                                failed.store(true, Ordering::SeqCst);
                                return Err(e);
                            }
                        }
                    }
                })
            })
            .collect();
        let mut first = Ok(());
        for h in handles {
            let r = h.join().unwrap_or_else(|p| std::panic::resume_unwind(p));
            if first.is_ok() {
                first = r;
            }
        }
        first
    })?;
    let mut checkpoints = Vec::new();
    let mut new_rows = Vec::new();
    for r in results.into_inner().expect("threads finished") {
        let (c, rows) = r.expect("every checkpoint was evaluated");
        checkpoints.push(c);
        new_rows.extend(rows);
    }

    // Rows of the roles not evaluated now stay.
    let mut kept: Vec<EvalRecord> = if roles.is_empty() {
        Vec::new()
    } else {
        read_evals(&dir)?.into_iter().filter(|r| !roles.contains(&r.checkpoint_role)).collect()
    };
    let kept_rows = kept.len();
    kept.extend(new_rows);
    let mut rows = kept;
    rows.sort_by_key(EvalRecord::key);

    // The new table in a hidden sibling, then put in place of the old one whole.
    let evals = dir.table_dir(Table::Evals);
    let new = fame_storage::atomic::fresh_staging(&evals)?;
    let mut writer = TableWriter::create(&new, Table::Evals, &manifest.spaces, WriterOptions::default())?;
    for r in &rows {
        writer.push(&r.row())?;
    }
    writer.finish()?;
    fame_storage::atomic::replace_dir(&new, &evals)?;

    Ok(EvalReport {
        target: dir.root().to_path_buf(),
        exported,
        checkpoints,
        episodes,
        rows: rows.len() - kept_rows,
        kept_rows,
        seconds: timer.elapsed().as_secs_f64(),
    })
}
