//! `fame metrics`: the paper's numbers from a run directory alone (the `evals` table and the training
//! episodes), through the plain-data metrics of `fame-evaluators`.
//!
//! - Average performance (paper section 4): the mean over tasks of the final learner's evaluation return;
//!   the learner is the meta learner for FAME (it is what FAME deploys) and the fast learner otherwise.
//! - Forgetting: `F = 1/K sum_i p_i(iT) - p_i(KT)` over the positions i, of the same learner (the paper's
//!   formula: a re-encountered task counts at each of its positions; `--forgetting last|first` measures
//!   each distinct task once, from its last or first occurrence).
//! - Forward transfer (with `--reference RUN`, a Reset run of the same sequence and seed): the normalised
//!   area between the training curves (`FtOptions::paper` by default: best-value normalisation and the ratio
//!   formula; `fame-code` and `continual-world` as options),
//!   the curves being the mean training-episode return in `CURVE_BINS` equal windows of each task. A window
//!   where neither curve rises above zero has no defined FT and is reported as such.
//! - Scores: the evaluation return (default), or the success rate (`Score::Success`, Meta-World: an
//!   episode succeeds if the task was solved at some step; the training curves then use the training
//!   episodes' success too), as the paper's Meta-World tables and Continual World report.
//! - Over several runs of one method (seeds, sequences): mean with standard error, IQM and stratified
//!   bootstrap confidence intervals (rliable), per method; with several methods, forgetting normalised by
//!   the standard deviation across methods per game (the paper's MinAtar tables), runs of different
//!   sequences pooled by game.

use std::collections::BTreeMap;

use fame_evaluators::aggregate::{aggregate_ci, mean_se, BootstrapOptions, MeanSe, ScoreMatrix, Statistic};
use fame_evaluators::metrics::{
    average_performance, forgetting, forward_transfer, forward_transfer_window, ForgettingOptions, FtOptions, Occurrence, PerfMatrix, Sequence, TaskSlot,
};
use fame_storage::{BatchRows, EpisodeRow, Learner as Role, Manifest, Phase, RunDir, Table};
use serde::Serialize;

use crate::io::for_each_batch;
use crate::{PipelineError, Result};

/// What the metrics are computed on.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Score {
    /// The episode return.
    #[default]
    Return,
    /// 1 if the episode solved the task at some step, else 0 (tasks that define success).
    Success,
}

impl Score {
    pub fn parse(name: &str) -> Result<Score> {
        match name {
            "return" => Ok(Score::Return),
            "success" => Ok(Score::Success),
            other => Err(PipelineError::Config(format!("score `{other}`: use return or success"))),
        }
    }

    /// The score of one episode; None for success where the task defines none.
    fn of(self, episode_return: f64, success: Option<bool>) -> Option<f64> {
        match self {
            Score::Return => Some(episode_return),
            Score::Success => success.map(|s| if s { 1.0 } else { 0.0 }),
        }
    }
}

/// Mean scores `(role, checkpoint task, eval task) -> mean` of the checkpoints at the tasks' ends.
pub(crate) fn eval_scores(run: &RunDir, score: Score) -> Result<BTreeMap<(String, u16, u16), f64>> {
    Ok(eval_means(run, score)?.into_iter().filter(|((_, _, step, _), _)| step.is_none()).map(|((r, k, _, i), v)| ((r, k, i), v)).collect())
}

/// A checkpoint's evaluations: (role, checkpoint task, checkpoint step (None: at the task's end), eval task).
pub(crate) type EvalKey = (String, u16, Option<u64>, u16);

/// Mean scores of every checkpoint, the intermediate ones too, from the `evals` table. An episode without
/// a success value makes `Score::Success` an error naming the run.
pub(crate) fn eval_means(run: &RunDir, score: Score) -> Result<BTreeMap<EvalKey, f64>> {
    let mut sums: BTreeMap<EvalKey, (f64, u32)> = BTreeMap::new();
    let mut missing = false;
    for_each_batch(run, Table::Evals, None, |rows: &BatchRows<'_>| {
        for r in rows.iter::<fame_storage::EvalRow>() {
            let r = r?;
            match score.of(r.episode_return, r.success) {
                Some(v) => {
                    let key = (r.checkpoint_role.as_str().to_string(), r.checkpoint_task_position, r.checkpoint_step, r.eval_task_position);
                    let e = sums.entry(key).or_default();
                    e.0 += v;
                    e.1 += 1;
                }
                None => missing = true,
            }
        }
        Ok(())
    })?;
    if missing {
        return Err(PipelineError::Invalid(format!(
            "{}: its tasks define no success (evaluation episodes without a success value): use the return score",
            run.root().display()
        )));
    }
    Ok(sums.into_iter().map(|(k, (s, n))| (k, s / n as f64)).collect())
}

/// Windows per task of the training curves behind forward transfer.
pub const CURVE_BINS: usize = 20;

/// The metrics of one run (or variant).
#[derive(Clone, Debug, Serialize)]
pub struct RunMetrics {
    pub run: String,
    pub method: String,
    pub seed: u64,
    /// Which learner's evaluations the numbers are of (`meta` or `fast`).
    pub learner: String,
    /// The evaluation score the numbers are of (return or success rate).
    pub score: Score,
    pub tasks: Vec<String>,
    /// Per task: final evaluation return, forgetting, forward transfer (None: undefined or no reference).
    pub average_performance: f64,
    pub performance: Vec<f64>,
    pub forgetting: f64,
    /// Forgetting's units ([`MetricsOptions::forgetting`]) and their values in order: one per position by
    /// default, one per distinct task otherwise; and where `p_i(iT)` came from.
    pub forgetting_units: Occurrence,
    pub forgetting_from: ForgettingFrom,
    pub forgetting_per_task: Vec<f64>,
    /// Per position, its unit's forgetting (None: the task is measured at another of its positions).
    pub forgetting_per_position: Vec<Option<f64>>,
    /// Per game (the environment id without its options), the mean of its units: what the paper's
    /// normalised forgetting divides by the spread across methods.
    pub forgetting_per_game: BTreeMap<String, f64>,
    /// The headline forward transfer: from the curves `forward_transfer_curves` names.
    pub forward_transfer: Option<f64>,
    pub forward_transfer_per_task: Vec<Option<f64>>,
    pub forward_transfer_curves: Curves,
    /// Forward transfer from the training episodes' curves, and from the fast learner's evaluation curves
    /// (intermediate checkpoints, `eval.checkpoint_every`; None without them), whichever is the headline.
    pub forward_transfer_training: Option<f64>,
    pub forward_transfer_training_per_task: Vec<Option<f64>>,
    pub forward_transfer_eval: Option<f64>,
    pub forward_transfer_eval_per_task: Vec<Option<f64>>,
    /// `p[j][i]`: mean evaluation return on task i of the learner after task j.
    pub matrix: Vec<Vec<Option<f64>>>,
    /// The learner's average performance at each of its checkpoints, over all tasks and over the tasks
    /// met so far (the paper's curves of average performance after each task).
    pub performance_curve: Vec<CurvePoint>,
}

pub(crate) fn game_of(id: &str) -> String {
    id.split('?').next().unwrap_or(id).to_string()
}

/// The training curve of every task position: mean return of the training episodes ending in each of
/// `bins` equal windows of the task's steps (a window without an episode end carries the previous value).
pub fn training_curves(run: &RunDir, manifest: &Manifest, bins: usize) -> Result<Vec<Vec<f64>>> {
    training_curves_of(run, manifest, bins, Score::Return)
}

/// [`training_curves`] of a chosen score (episodes without a success value are left out of success curves).
pub fn training_curves_of(run: &RunDir, manifest: &Manifest, bins: usize, score: Score) -> Result<Vec<Vec<f64>>> {
    let starts: Vec<u64> = manifest.sequence.iter().scan(0u64, |s, t| { let here = *s; *s += t.steps; Some(here) }).collect();
    // A vectorised run (PPO) interleaves its environments' steps: an episode's rows are
    // `n_envs` apart (storage/README.md, "Vectorised runs").
    let stride = manifest.config["learner"]["n_envs"].as_u64().unwrap_or(1).max(1);
    let mut sums = vec![vec![(0.0f64, 0u32); bins]; manifest.sequence.len()];
    for_each_batch(run, Table::Episodes, None, |rows: &BatchRows<'_>| {
        for r in rows.iter::<EpisodeRow>() {
            let r = r?;
            if r.phase != Phase::Train {
                continue;
            }
            let k = r.task_position as usize;
            let Some(task) = manifest.sequence.get(k) else { continue };
            let Some(value) = score.of(r.episode_return, r.success) else { continue };
            let last = r.start_index + (r.length as u64).saturating_sub(1) * stride;
            let end = (last + 1).saturating_sub(starts[k]);
            let bin = ((end.saturating_sub(1) * bins as u64) / task.steps.max(1)).min(bins as u64 - 1) as usize;
            sums[k][bin].0 += value;
            sums[k][bin].1 += 1;
        }
        Ok(())
    })?;
    Ok(sums
        .into_iter()
        .map(|task| {
            let mut last = 0.0;
            task.into_iter()
                .map(|(s, n)| {
                    if n > 0 {
                        last = s / n as f64;
                    }
                    last
                })
                .collect()
        })
        .collect())
}

/// Forward-transfer definitions by name: `paper` (default), `fame-code`, `continual-world`.
pub fn ft_options(name: &str) -> Result<FtOptions> {
    match name {
        "paper" => Ok(FtOptions::paper()),
        "fame-code" => Ok(FtOptions::fame_code()),
        "continual-world" => Ok(FtOptions::continual_world()),
        other => Err(PipelineError::Config(format!("forward-transfer definition `{other}`: use paper, fame-code or continual-world"))),
    }
}

/// The metrics of `dir` (a run, or a variant of `run`), with forward transfer against `reference`
/// ([`FtOptions::paper`]).
pub fn run_metrics(run: &RunDir, variant: Option<&str>, reference: Option<&RunDir>) -> Result<RunMetrics> {
    run_metrics_with(run, variant, reference, &MetricsOptions::default())
}

/// How [`run_metrics_with`] computes: the forward-transfer definition, the score, and whose evaluations
/// (`None`: the meta learner where the run has one, else the fast learner).
#[derive(Clone, Copy, Debug)]
pub struct MetricsOptions {
    pub ft: FtOptions,
    pub score: Score,
    pub learner: Option<Role>,
    /// The curves the headline forward transfer comes from (both are reported).
    pub curves: Curves,
    /// Forgetting's units: every position (the paper's `F = 1/K sum_i p_i(iT) - p_i(KT)`, default), or
    /// each distinct task from its last or first occurrence.
    pub forgetting: Occurrence,
    /// Where `p_i(iT)` of forgetting comes from: the learner's evaluation at the end of task i (the
    /// paper's definition, default) or the training curve's last window there (the authors' MinAtar code).
    pub forgetting_from: ForgettingFrom,
}

impl Default for MetricsOptions {
    fn default() -> Self {
        MetricsOptions {
            ft: FtOptions::paper(),
            score: Score::Return,
            learner: None,
            curves: Curves::Training,
            forgetting: Occurrence::EachPosition,
            forgetting_from: ForgettingFrom::Evaluation,
        }
    }
}

/// The source of forgetting's `p_i(iT)` ([`MetricsOptions::forgetting_from`]).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum ForgettingFrom {
    #[default]
    Evaluation,
    /// The mean training-episode score in the last of the task's `CURVE_BINS` windows (the authors' code
    /// reads its smoothed training curve at the task's end); `p_i(KT)` stays the final evaluation.
    Training,
}

impl ForgettingFrom {
    /// `evaluation` or `training` (`fame metrics --forgetting-from`).
    pub fn parse(name: &str) -> Result<Self> {
        match name {
            "evaluation" => Ok(ForgettingFrom::Evaluation),
            "training" => Ok(ForgettingFrom::Training),
            other => Err(PipelineError::Config(format!("--forgetting-from {other}: use evaluation (the paper's) or training (the authors' MinAtar code)"))),
        }
    }
}

/// Forgetting's units by name (`fame metrics --forgetting`): `position` (default), `last`, `first`.
pub fn forgetting_occurrence(name: &str) -> Result<Occurrence> {
    match name {
        "position" => Ok(Occurrence::EachPosition),
        "last" => Ok(Occurrence::Last),
        "first" => Ok(Occurrence::First),
        other => Err(PipelineError::Config(format!("--forgetting {other}: use position (the paper's, per task position), last or first (per distinct task)"))),
    }
}

/// The curves forward transfer is computed from.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Curves {
    /// The training episodes' scores in `CURVE_BINS` windows of each task (exploring, BC-shaped).
    #[default]
    Training,
    /// The fast learner's evaluations `p_i(t)` at its checkpoints within task i (`eval.checkpoint_every`)
    /// and at its end, as Continual World computes it.
    Eval,
}

impl Curves {
    pub fn parse(name: &str) -> Result<Curves> {
        match name {
            "training" => Ok(Curves::Training),
            "eval" => Ok(Curves::Eval),
            other => Err(PipelineError::Config(format!("curves `{other}`: use training or eval"))),
        }
    }
}

/// One point of a run's evaluation curves: a checkpoint of the learner and the mean of its evaluations,
/// the paper's average performance `P(t)` at the time it was taken.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct CurvePoint {
    pub task_position: u16,
    /// Steps into the task: an intermediate checkpoint's step, or the task's budget at its end.
    pub task_step: u64,
    /// Steps into the run: the earlier tasks' budgets plus `task_step`.
    pub run_step: u64,
    /// Mean of `p_i(t)` over every task of the sequence (the paper's "average performance after each task").
    pub all_tasks: f64,
    /// Mean of `p_i(t)` over the tasks met so far, positions `0..=task_position` ("over past tasks").
    pub seen_tasks: f64,
    /// `p_i(t)` of every task position i: the checkpoint's score on each task.
    pub per_task: Vec<f64>,
}

/// The checkpoints of `role` in the run's order, each with its scores on every task: (task position,
/// task step, scores by eval position). A checkpoint not evaluated on every task is left out.
fn checkpoint_rows(means: &BTreeMap<EvalKey, f64>, manifest: &Manifest, role: &str) -> Vec<(u16, u64, Vec<f64>)> {
    let k = manifest.sequence.len();
    let mut at: BTreeMap<(u16, u64), Vec<Option<f64>>> = BTreeMap::new();
    for ((r, task, step, eval), v) in means {
        let (Some(entry), true) = (manifest.sequence.get(*task as usize), r == role) else { continue };
        let slot = at.entry((*task, step.unwrap_or(entry.steps))).or_insert_with(|| vec![None; k]);
        if let Some(s) = slot.get_mut(*eval as usize) {
            *s = Some(*v);
        }
    }
    at.into_iter().filter_map(|((task, step), scores)| Some((task, step, scores.into_iter().collect::<Option<Vec<f64>>>()?))).collect()
}

/// The average-performance curves of `role`: one point per checkpoint (intermediate ones included).
pub(crate) fn performance_curve(means: &BTreeMap<EvalKey, f64>, manifest: &Manifest, role: &str) -> Vec<CurvePoint> {
    let starts: Vec<u64> = manifest.sequence.iter().scan(0u64, |s, t| { let here = *s; *s += t.steps; Some(here) }).collect();
    let mean = |v: &[f64]| v.iter().sum::<f64>() / v.len().max(1) as f64;
    checkpoint_rows(means, manifest, role)
        .into_iter()
        .map(|(task, step, scores)| CurvePoint {
            task_position: task,
            task_step: step,
            run_step: starts[task as usize] + step,
            all_tasks: mean(&scores),
            seen_tasks: mean(&scores[..=task as usize]),
            per_task: scores,
        })
        .collect()
}

/// The evaluation curve of the fast learner on task i within task i: (task step, `p_i`) at each of its
/// checkpoints there, the one at the task's end last. One point only when the run stored no
/// intermediate checkpoints.
fn own_task_curves(means: &BTreeMap<EvalKey, f64>, manifest: &Manifest) -> Vec<Vec<(u64, f64)>> {
    let mut curves = vec![Vec::new(); manifest.sequence.len()];
    for (task, step, scores) in checkpoint_rows(means, manifest, Role::Fast.as_str()) {
        curves[task as usize].push((step, scores[task as usize]));
    }
    curves
}

/// Forward transfer per task from the evaluation curves of the run and of its reference, which must have
/// taken their checkpoints at the same steps. None for a task whose curve has fewer than two points (no
/// intermediate checkpoints) or where FT is undefined.
fn eval_curve_ft(mine: &[Vec<(u64, f64)>], theirs: &[Vec<(u64, f64)>], run: &RunDir, reference: &RunDir, ft: FtOptions) -> Result<Vec<Option<f64>>> {
    mine.iter()
        .zip(theirs)
        .enumerate()
        .map(|(i, (a, b))| {
            if a.len() < 2 && b.len() < 2 {
                return Ok(None);
            }
            let steps = |c: &[(u64, f64)]| c.iter().map(|p| p.0).collect::<Vec<_>>();
            if steps(a) != steps(b) {
                return Err(PipelineError::Invalid(format!(
                    "task {i}: {} has checkpoints at steps {:?} and the reference {} at {:?}: evaluation-curve forward transfer \
                     compares curves sampled alike (the same eval.checkpoint_every)",
                    run.root().display(),
                    steps(a),
                    reference.root().display(),
                    steps(b)
                )));
            }
            let values = |c: &[(u64, f64)]| c.iter().map(|p| p.1).collect::<Vec<_>>();
            Ok(forward_transfer_window(&values(a), &values(b), ft).ok())
        })
        .collect()
}

/// The learner of a name (`fast`, `meta`), for `fame metrics --learner`.
pub fn parse_learner(name: &str) -> Result<Role> {
    match name {
        "fast" => Ok(Role::Fast),
        "meta" => Ok(Role::Meta),
        other => Err(PipelineError::Config(format!("learner `{other}`: use fast or meta"))),
    }
}

/// Writes `metrics.json` of each run (or of its variant) atomically under its write lock (the rename
/// replaces a link at that name, never writes through it), all or none where it can: every run is locked
/// first, so a run that is busy, read-only or missing refuses the whole save before any file changes. A
/// failure after that (a full disk) names the files already written.
pub fn save_metrics(runs: &[(&RunDir, &RunMetrics)], variant: Option<&str>) -> Result<Vec<std::path::PathBuf>> {
    let partial = |written: &[std::path::PathBuf], e: PipelineError| PipelineError::Partial { written: written.to_vec(), source: Box::new(e) };
    // A run named twice (by any path) is written once: its lock is taken once.
    let mut seen = std::collections::BTreeSet::new();
    let runs: Vec<_> = runs.iter().filter(|(run, _)| seen.insert(std::fs::canonicalize(run.root()).unwrap_or_else(|_| run.root().to_path_buf()))).collect();
    let targets = runs.iter().map(|(run, _)| crate::target::Target::existing(run, variant)).collect::<Result<Vec<_>>>().map_err(|e| partial(&[], e))?;
    let mut written = Vec::with_capacity(runs.len());
    for (target, (_, metrics)) in targets.iter().zip(&runs) {
        let path = target.dir.metrics_path();
        crate::io::write_json(&path, metrics).map_err(|e| partial(&written, e))?;
        written.push(path);
    }
    Ok(written)
}

/// Whether `run` (or its variant) has evaluations of the `role` learner (a Reset run has no meta learner).
pub fn has_learner(run: &RunDir, variant: Option<&str>, role: Role) -> Result<bool> {
    let dir = match variant {
        Some(v) => fame_storage::guard::existing_variant(run, v)?,
        None => run.clone(),
    };
    Ok(eval_scores(&dir, Score::Return)?.keys().any(|k| k.0 == role.as_str()))
}

/// [`run_metrics`] with a chosen forward-transfer definition, score (return or success rate) and learner.
pub fn run_metrics_with(run: &RunDir, variant: Option<&str>, reference: Option<&RunDir>, opts: &MetricsOptions) -> Result<RunMetrics> {
    let MetricsOptions { ft, score, learner, curves, forgetting: occurrence, forgetting_from } = *opts;
    let manifest = Manifest::load(run)?;
    let dir = match variant {
        Some(v) => fame_storage::guard::existing_variant(run, v)?,
        None => run.clone(),
    };
    let all_means = eval_means(&dir, score)?;
    let means: BTreeMap<(String, u16, u16), f64> =
        all_means.iter().filter(|((_, _, step, _), _)| step.is_none()).map(|((r, k, _, i), v)| ((r.clone(), *k, *i), *v)).collect();
    let learner = match learner {
        Some(role) if !means.keys().any(|k| k.0 == role.as_str()) => {
            return Err(PipelineError::Invalid(format!("{}: no evaluations of a {role} learner", dir.root().display())))
        }
        Some(role) => role.as_str(),
        None if means.keys().any(|k| k.0 == "meta") => "meta",
        None => "fast",
    };
    let k = manifest.sequence.len();
    let matrix: Vec<Vec<Option<f64>>> =
        (0..k).map(|j| (0..k).map(|i| means.get(&(learner.to_string(), j as u16, i as u16)).copied()).collect()).collect();
    let seq = Sequence::new(manifest.sequence.iter().map(|t| TaskSlot::new(t.name.clone(), game_of(&t.name))).collect())
        .map_err(|e| PipelineError::Invalid(e.to_string()))?;
    let incomplete = |e: fame_evaluators::MetricsError| {
        PipelineError::Invalid(format!("{}: {e} (is every task of the run complete and evaluated?)", dir.root().display()))
    };
    let p = PerfMatrix::new(matrix.clone()).map_err(incomplete)?;
    let ap = average_performance(&seq, &p).map_err(incomplete)?;
    // The run's training curves, read once for whichever of forgetting and forward transfer needs them.
    let mine = if forgetting_from == ForgettingFrom::Training || reference.is_some() { Some(training_curves_of(run, &manifest, CURVE_BINS, score)?) } else { None };
    let end_of_task = match (forgetting_from, &mine) {
        (ForgettingFrom::Training, Some(curves)) => Some(curves.iter().map(|c| c[CURVE_BINS - 1]).collect()),
        _ => None,
    };
    let f = forgetting(&seq, &p, &ForgettingOptions { occurrence, end_of_task }).map_err(incomplete)?;
    let mut forgetting_per_position = vec![None; k];
    for u in &f.units {
        forgetting_per_position[u.position] = Some(u.value);
    }
    let mut ft_per_task = vec![None; k];
    let mut ft_eval_per_task = vec![None; k];
    if let Some(reference) = reference {
        let ref_manifest = Manifest::load(reference)?;
        let same = ref_manifest.sequence.iter().map(|t| (&t.name, t.steps)).eq(manifest.sequence.iter().map(|t| (&t.name, t.steps)));
        if !same {
            return Err(PipelineError::Invalid(format!(
                "reference {} runs another sequence or budget than {}",
                reference.root().display(),
                run.root().display()
            )));
        }
        let mine = mine.as_ref().expect("read with a reference");
        let theirs = training_curves_of(reference, &ref_manifest, CURVE_BINS, score)?;
        for i in 0..k {
            let one = Sequence::new(vec![seq.slots()[i].clone()]).expect("one slot");
            ft_per_task[i] = forward_transfer(&one, &mine[i..=i], &theirs[i..=i], ft).ok().map(|b| b.overall);
        }
        let theirs_eval = own_task_curves(&eval_means(reference, score)?, &ref_manifest);
        ft_eval_per_task = eval_curve_ft(&own_task_curves(&all_means, &manifest), &theirs_eval, run, reference, ft)?;
    }
    let mean_defined = |per_task: &[Option<f64>]| {
        let defined: Vec<f64> = per_task.iter().flatten().copied().collect();
        (!defined.is_empty()).then(|| defined.iter().sum::<f64>() / defined.len() as f64)
    };
    let (ft_training, ft_eval) = (mean_defined(&ft_per_task), mean_defined(&ft_eval_per_task));
    if curves == Curves::Eval && reference.is_some() && ft_eval_per_task.iter().all(Option::is_none) {
        return Err(PipelineError::Invalid(format!(
            "{}: no evaluation-curve forward transfer: the run and its reference need intermediate checkpoints (eval.checkpoint_every) \
             with a defined FT on some task",
            dir.root().display()
        )));
    }
    Ok(RunMetrics {
        run: dir.root().display().to_string(),
        method: match variant {
            Some(v) => format!("{}/{v}", manifest.method),
            None => manifest.method.clone(),
        },
        seed: manifest.seed,
        learner: learner.into(),
        score,
        tasks: manifest.sequence.iter().map(|t| t.name.clone()).collect(),
        average_performance: ap.overall,
        performance: ap.units.iter().map(|u| u.value).collect(),
        forgetting: f.overall,
        forgetting_units: occurrence,
        forgetting_from,
        forgetting_per_task: f.units.iter().map(|u| u.value).collect(),
        forgetting_per_position,
        forgetting_per_game: f.per_game.iter().map(|g| (g.key.clone(), g.value)).collect(),
        forward_transfer: if curves == Curves::Eval { ft_eval } else { ft_training },
        forward_transfer_per_task: if curves == Curves::Eval { ft_eval_per_task.clone() } else { ft_per_task.clone() },
        forward_transfer_curves: curves,
        forward_transfer_training: ft_training,
        forward_transfer_training_per_task: ft_per_task,
        forward_transfer_eval: ft_eval,
        forward_transfer_eval_per_task: ft_eval_per_task,
        matrix,
        performance_curve: performance_curve(&all_means, &manifest, learner),
    })
}

/// One method's aggregate over its runs.
#[derive(Clone, Debug, Serialize)]
pub struct MethodAggregate {
    pub method: String,
    pub runs: usize,
    pub average_performance: Summary,
    /// Per game (the environment id without its options, as the paper's table columns): the mean over runs
    /// of each run's mean final performance on that game's tasks, with its standard error.
    pub per_game: BTreeMap<String, MeanSe>,
    /// Mean (SE) over the runs that have a forward transfer (a reference).
    pub forward_transfer: Option<MeanSe>,
    pub forgetting: Summary,
    /// The paper's MinAtar normalisation (appendix, "Metric Calculation": "calculate the metric scores for
    /// each environment and then normalize them by their standard deviation across all methods in each
    /// environment"): per game, this method's forgetting (the mean over its runs of each run's mean over
    /// the game's units) divided by the population standard deviation of that game's value across the
    /// methods compared, then averaged over the games. Runs of different sequences pool by game; games
    /// some method never met, and games where all methods forget the same, are left out. None with a
    /// single method.
    pub normalised_forgetting: Option<f64>,
}

/// Mean with standard error, IQM with a 95% stratified bootstrap interval (strata: tasks).
#[derive(Clone, Debug, Serialize)]
pub struct Summary {
    pub mean: f64,
    pub se: Option<f64>,
    pub iqm: f64,
    pub iqm_lower: f64,
    pub iqm_upper: f64,
}

fn summary(rows: &[Vec<f64>]) -> Result<Summary> {
    let bad = |e: fame_evaluators::MetricsError| PipelineError::Invalid(e.to_string());
    let m = ScoreMatrix::new(rows).map_err(bad)?;
    let per_run: Vec<f64> = rows.iter().map(|r| r.iter().sum::<f64>() / r.len() as f64).collect();
    let ms = mean_se(&per_run).map_err(bad)?;
    let ci = aggregate_ci(&m, Statistic::Iqm, BootstrapOptions::default()).map_err(bad)?;
    Ok(Summary { mean: ms.mean, se: ms.se, iqm: ci.point, iqm_lower: ci.lower, iqm_upper: ci.upper })
}

/// Aggregates per method over runs of the same number of tasks.
pub fn aggregate(metrics: &[RunMetrics]) -> Result<Vec<MethodAggregate>> {
    let mut by: BTreeMap<&str, Vec<&RunMetrics>> = BTreeMap::new();
    for m in metrics {
        by.entry(m.method.as_str()).or_default().push(m);
    }
    let mut out = by
        .iter()
        .map(|(method, runs)| {
            let ap: Vec<Vec<f64>> = runs.iter().map(|r| r.performance.clone()).collect();
            let f: Vec<Vec<f64>> = runs.iter().map(|r| r.forgetting_per_task.clone()).collect();
            let mut games: BTreeMap<String, Vec<f64>> = BTreeMap::new();
            for r in runs {
                let mut mine: BTreeMap<String, Vec<f64>> = BTreeMap::new();
                for (t, p) in r.tasks.iter().zip(&r.performance) {
                    mine.entry(game_of(t)).or_default().push(*p);
                }
                for (g, ps) in mine {
                    games.entry(g).or_default().push(ps.iter().sum::<f64>() / ps.len() as f64);
                }
            }
            let bad = |e: fame_evaluators::MetricsError| PipelineError::Invalid(e.to_string());
            let per_game = games.into_iter().map(|(g, v)| Ok((g, mean_se(&v).map_err(bad)?))).collect::<Result<_>>()?;
            let fts: Vec<f64> = runs.iter().filter_map(|r| r.forward_transfer).collect();
            let forward_transfer = if fts.is_empty() { None } else { Some(mean_se(&fts).map_err(bad)?) };
            Ok(MethodAggregate {
                method: method.to_string(),
                runs: runs.len(),
                average_performance: summary(&ap)?,
                per_game,
                forward_transfer,
                forgetting: summary(&f)?,
                normalised_forgetting: None,
            })
        })
        .collect::<Result<Vec<_>>>()?;
    // Per method, per game: the mean over its runs of each run's forgetting on that game.
    let per_game: Vec<BTreeMap<&str, f64>> = by
        .values()
        .map(|runs| {
            let mut sums: BTreeMap<&str, (f64, usize)> = BTreeMap::new();
            for r in runs {
                for (g, v) in &r.forgetting_per_game {
                    let e = sums.entry(g.as_str()).or_default();
                    e.0 += v;
                    e.1 += 1;
                }
            }
            sums.into_iter().map(|(g, (s, n))| (g, s / n as f64)).collect()
        })
        .collect();
    if per_game.len() >= 2 {
        let games: Vec<(&str, f64)> = per_game[0]
            .keys()
            .filter(|g| per_game.iter().all(|m| m.contains_key(*g)))
            .filter_map(|&g| {
                let col: Vec<f64> = per_game.iter().map(|m| m[g]).collect();
                let mean = col.iter().sum::<f64>() / col.len() as f64;
                let sd = (col.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / col.len() as f64).sqrt();
                (sd > 0.0).then_some((g, sd))
            })
            .collect();
        if !games.is_empty() {
            for (agg, row) in out.iter_mut().zip(&per_game) {
                agg.normalised_forgetting = Some(games.iter().map(|&(g, sd)| row[g] / sd).sum::<f64>() / games.len() as f64);
            }
        }
    }
    Ok(out)
}

fn opt(v: Option<f64>) -> String {
    v.map_or("-".into(), |v| format!("{v:.3}"))
}

/// A text table: one row per run, then one per method.
pub fn table(metrics: &[RunMetrics], aggregates: &[MethodAggregate]) -> String {
    // With evaluation curves in some run, forward transfer from both kinds of curves, named.
    let both = metrics.iter().any(|m| m.forward_transfer_eval.is_some());
    let fts = |training: Option<f64>, eval: Option<f64>, headline: Option<f64>| {
        if both {
            format!("{:>10} {:>10}", opt(training), opt(eval))
        } else {
            format!("{:>10}", opt(headline))
        }
    };
    let header = if both { format!("{:>10} {:>10}", "FT train", "FT eval") } else { format!("{:>10}", "FT") };
    // The first column as wide as its longest entry (a sweep cell's path, a task id with its options).
    let w = metrics.iter().flat_map(|m| std::iter::once(m.run.chars().count()).chain(m.tasks.iter().map(|t| t.chars().count() + 4))).fold(40, usize::max);
    let mut s = format!("{:<w$} {:<16} {:>6} {:>10} {:>10} {header}\n", "run", "method", "seed", "avg perf", "forgetting");
    for m in metrics {
        s += &format!(
            "{:<w$} {:<16} {:>6} {:>10.3} {:>10.3} {}\n",
            m.run,
            m.method,
            m.seed,
            m.average_performance,
            m.forgetting,
            fts(m.forward_transfer_training, m.forward_transfer_eval, m.forward_transfer)
        );
        let tw = w - 4;
        for (i, t) in m.tasks.iter().enumerate() {
            s += &format!(
                "    {:<tw$} {:<16} {:>6} {:>10.3} {:>10.3} {}\n",
                t,
                "",
                i,
                m.performance[i],
                m.forgetting_per_position[i].unwrap_or(f64::NAN),
                fts(m.forward_transfer_training_per_task[i], m.forward_transfer_eval_per_task[i], m.forward_transfer_per_task[i])
            );
        }
    }
    if !aggregates.is_empty() {
        s += &format!(
            "\n{:<16} {:>4} {:>22} {:>26} {:>22} {:>12}\n",
            "method", "runs", "avg perf mean (SE)", "avg perf IQM [95% CI]", "forgetting mean (SE)", "F / sd"
        );
        for a in aggregates {
            let p = &a.average_performance;
            let f = &a.forgetting;
            s += &format!(
                "{:<16} {:>4} {:>14.3} ({:>6}) {:>10.3} [{:.3}, {:.3}] {:>14.3} ({:>6}) {:>12}\n",
                a.method,
                a.runs,
                p.mean,
                opt(p.se),
                p.iqm,
                p.iqm_lower,
                p.iqm_upper,
                f.mean,
                opt(f.se),
                opt(a.normalised_forgetting)
            );
        }
        s += "\n";
        s += &paper_table(aggregates);
    }
    s
}

/// The paper's table (Markdown): per method, the average performance of each game, forward transfer and
/// normalised forgetting, each as mean (SE) over the runs.
pub fn paper_table(aggregates: &[MethodAggregate]) -> String {
    let games: Vec<&String> = aggregates.iter().flat_map(|a| a.per_game.keys()).collect::<std::collections::BTreeSet<_>>().into_iter().collect();
    let cell = |v: Option<&MeanSe>| v.map_or("-".into(), |v| format!("{:.2} ± {}", v.mean, v.se.map_or("-".into(), |se| format!("{se:.2}"))));
    let mut s = String::from("| method | runs |");
    for g in &games {
        s += &format!(" {g} |");
    }
    s += " FT | forgetting / sd |\n| --- | ---: |";
    s += &" ---: |".repeat(games.len() + 2);
    s.push('\n');
    for a in aggregates {
        s += &format!("| {} | {} |", a.method, a.runs);
        for g in &games {
            s += &format!(" {} |", cell(a.per_game.get(*g)));
        }
        s += &format!(" {} | {} |\n", cell(a.forward_transfer.as_ref()), opt(a.normalised_forgetting));
    }
    s
}

/// CSV: one row per run and task; `forward_transfer` is the headline (as `--curves` chose), beside both kinds.
pub fn csv(metrics: &[RunMetrics]) -> String {
    let mut s = String::from("run,method,seed,learner,position,task,performance,forgetting,forward_transfer,forward_transfer_training,forward_transfer_eval\n");
    let cell = |v: Option<f64>| v.map_or(String::new(), |v| v.to_string());
    for m in metrics {
        for (i, t) in m.tasks.iter().enumerate() {
            s += &format!(
                "{},{},{},{},{i},{t},{},{},{},{},{}\n",
                m.run,
                m.method,
                m.seed,
                m.learner,
                m.performance[i],
                cell(m.forgetting_per_position[i]),
                cell(m.forward_transfer_per_task[i]),
                cell(m.forward_transfer_training_per_task[i]),
                cell(m.forward_transfer_eval_per_task[i])
            );
        }
    }
    s
}
