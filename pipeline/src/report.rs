//! `fame report`: the paper's tables side by side for several runs (methods as rows) and its pictures, each
//! as `NAME.svg` and `NAME.png` side by side: training curves, average performance after each task and over
//! the tasks met so far at every checkpoint (`eval.checkpoint_every`'s intermediate ones included), warm-up
//! choices, and the performance profile of the final evaluation scores. Everything comes from the run
//! directories (and their `metrics`), so a report can be rebuilt at any time. The pictures are drawn by
//! `fame-plot` (no dependencies; SVG and PNG from one layout); `report.md` shows the PNGs, which every
//! Markdown viewer displays, and links the SVGs for vector editors and papers.

use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use fame_evaluators::aggregate::{linspace, performance_profile, probability_of_improvement_ci, BootstrapOptions, ProfileCompare, ScoreMatrix};
use fame_plot::{BarChart, LineChart, Series};
use fame_storage::guard::OutputDir;
use fame_storage::{Manifest, RunDir};

use crate::metrics::{aggregate, run_metrics_with, training_curves, MetricsOptions, RunMetrics, Score, CURVE_BINS};
use crate::{PipelineError, Result};

fn write(path: PathBuf, bytes: impl AsRef<[u8]>) -> Result<PathBuf> {
    std::fs::write(&path, bytes).map_err(|source| PipelineError::Io { path: path.clone(), source })?;
    Ok(path)
}

/// The figures written so far: files, and the Markdown that shows them.
struct Figures<'a> {
    out: &'a Path,
    files: Vec<PathBuf>,
    md: String,
}

impl Figures<'_> {
    /// Writes `name.svg` and `name.png` and adds them to the Markdown under `title`.
    fn add(&mut self, name: &str, title: &str, svg: String, png: Vec<u8>) -> Result<()> {
        self.files.push(write(self.out.join(format!("{name}.svg")), svg)?);
        self.files.push(write(self.out.join(format!("{name}.png")), png)?);
        let _ = write!(self.md, "\n### {title}\n\n![{title}]({name}.png)\n\n[SVG]({name}.svg)\n");
        Ok(())
    }

    fn line(&mut self, name: &str, chart: LineChart) -> Result<()> {
        let title = chart.title.clone();
        self.add(name, &title, chart.to_svg(), chart.to_png())
    }
}

/// Writes the report of `runs` into `out`: `report.md` (tables, then the figures) and the figures as SVG and
/// PNG. Returns the files, `report.md` first.
pub fn report(runs: &[RunDir], reference: Option<&RunDir>, out: &Path) -> Result<Vec<PathBuf>> {
    report_scored(runs, reference, out, Score::Return)
}

/// [`report`] with the tables and the performance profile on a chosen score (return or success rate;
/// the training curves stay returns).
///
/// The report is built in a hidden sibling of `out` and put in place whole when complete; `out` must be new,
/// empty, or an earlier report (`fame_storage::guard::OutputDir`). The returned paths are the final ones.
pub fn report_scored(runs: &[RunDir], reference: Option<&RunDir>, out: &Path, score: Score) -> Result<Vec<PathBuf>> {
    let pairs: Vec<(RunDir, Option<RunDir>)> = runs.iter().map(|r| (r.clone(), reference.cloned())).collect();
    report_pairs(&pairs, out, score)
}

/// [`report_scored`] of runs each with its own forward-transfer reference (a sweep's cells with their Reset
/// cells: `crate::sweep::runs_and_references`).
pub fn report_pairs(pairs: &[(RunDir, Option<RunDir>)], out: &Path, score: Score) -> Result<Vec<PathBuf>> {
    let output = OutputDir::claim(out, "report", &LEGACY_FILES, true)?;
    let staged = output.staged().to_path_buf();
    let files = write_report(pairs, &staged, score)?;
    let dir = output.commit()?;
    Ok(files.iter().map(|f| dir.join(f.file_name().expect("a file"))).collect())
}

/// What a report held before reports recorded their files.
const LEGACY_FILES: [&str; 9] = [
    "report.md",
    "learning_curves.svg",
    "learning_curves.png",
    "average_performance.svg",
    "average_performance.png",
    "warmup_choices.svg",
    "warmup_choices.png",
    "performance_profile.svg",
    "performance_profile.png",
];

fn write_report(pairs: &[(RunDir, Option<RunDir>)], out: &Path, score: Score) -> Result<Vec<PathBuf>> {
    let metrics: Vec<RunMetrics> = pairs
        .iter()
        .map(|(r, reference)| run_metrics_with(r, None, reference.as_ref(), &MetricsOptions { score, ..Default::default() }))
        .collect::<Result<_>>()?;
    let runs: Vec<RunDir> = pairs.iter().map(|(r, _)| r.clone()).collect();
    let label = |m: &RunMetrics| format!("{} s{}", m.method, m.seed);
    let mut figures = Figures { out, files: Vec::new(), md: String::from("\n## Figures\n") };

    // Tables.
    let mut md = format!("# fame report\n\nScore: {}.\n\n## Per run\n\n", if score == Score::Success { "success rate" } else { "evaluation return" });
    md += "| run | method | seed | learner | average performance | forgetting | forward transfer |\n| --- | --- | --- | --- | --- | --- | --- |\n";
    for m in &metrics {
        let ft = m.forward_transfer.map_or("-".into(), |v| format!("{v:.3}"));
        let _ = writeln!(md, "| {} | {} | {} | {} | {:.3} | {:.3} | {ft} |", m.run, m.method, m.seed, m.learner, m.average_performance, m.forgetting);
    }
    let comparable = metrics.len() > 1 && metrics.iter().all(|m| m.tasks.len() == metrics[0].tasks.len());
    let aggregates = if comparable { aggregate(&metrics)? } else { Vec::new() };
    if comparable {
        md += "\n## Per method (over runs)\n\n| method | runs | average performance mean (SE) | IQM [95% CI] | forgetting mean (SE) | forgetting / sd across methods |\n| --- | --- | --- | --- | --- | --- |\n";
        for a in &aggregates {
            let se = |v: Option<f64>| v.map_or("-".into(), |v| format!("{v:.3}"));
            let p = &a.average_performance;
            let _ = writeln!(
                md,
                "| {} | {} | {:.3} ({}) | {:.3} [{:.3}, {:.3}] | {:.3} ({}) | {} |",
                a.method, a.runs, p.mean, se(p.se), p.iqm, p.iqm_lower, p.iqm_upper, a.forgetting.mean, se(a.forgetting.se),
                se(a.normalised_forgetting)
            );
        }
    }
    if comparable {
        md += "\n## The paper's table: per game, forward transfer and forgetting, mean ± SE over runs\n\n";
        md += &crate::metrics::paper_table(&aggregates);
    }
    for m in &metrics {
        let _ = write!(md, "\n## {} ({}): evaluation return of the {} learner after each task (rows) on each task (columns)\n\n| after \\ on |", m.run, m.method, m.learner);
        for i in 0..m.tasks.len() {
            let _ = write!(md, " {i} |");
        }
        md += "\n| --- |";
        md += &" --- |".repeat(m.tasks.len());
        md.push('\n');
        for (j, row) in m.matrix.iter().enumerate() {
            let _ = write!(md, "| {j} {} |", m.tasks[j]);
            for v in row {
                let _ = write!(md, " {} |", v.map_or("-".into(), |v| format!("{v:.2}")));
            }
            md.push('\n');
        }
    }

    // Training curves over the whole run, one series per run.
    let mut curves = Vec::new();
    let mut markers = Vec::new();
    for (run, m) in runs.iter().zip(&metrics) {
        let manifest = Manifest::load(run)?;
        let c = training_curves(run, &manifest, CURVE_BINS)?;
        let mut points = Vec::new();
        let mut start = 0.0;
        for (task, curve) in manifest.sequence.iter().zip(&c) {
            for (b, v) in curve.iter().enumerate() {
                points.push((start + (b as f64 + 0.5) / CURVE_BINS as f64 * task.steps as f64, *v));
            }
            start += task.steps as f64;
            if markers.len() < manifest.sequence.len() - 1 {
                markers.push(start);
            }
        }
        curves.push(Series::new(label(m), points));
    }
    let mut chart = LineChart::new("Training return of the fast learner", "environment steps", "mean episode return").markers(markers.clone());
    chart.series = curves;
    figures.line("learning_curves", chart)?;

    // Average performance after each task.
    let ap: Vec<Series> = metrics
        .iter()
        .map(|m| Series {
            name: label(m),
            points: m
                .matrix
                .iter()
                .enumerate()
                .filter_map(|(j, row)| {
                    let v: Vec<f64> = row.iter().flatten().copied().collect();
                    (v.len() == row.len()).then(|| ((j + 1) as f64, v.iter().sum::<f64>() / v.len() as f64))
                })
                .collect(),
        })
        .collect();
    let mut chart = LineChart::new("Average performance over all tasks after each task", "tasks trained", "mean evaluation return");
    chart.series = ap;
    figures.line("average_performance", chart)?;

    // Average performance over the tasks met so far, at every checkpoint of the learner (the intermediate
    // ones of `eval.checkpoint_every` too): the paper's "average performance in past tasks" over time.
    let seen: Vec<Series> = metrics
        .iter()
        .map(|m| Series::new(label(m), m.performance_curve.iter().map(|p| (p.run_step as f64, p.seen_tasks)).collect()))
        .collect();
    let mut chart = LineChart::new("Average performance over the tasks met so far", "environment steps", "mean evaluation return").markers(markers);
    chart.series = seen;
    figures.line("past_tasks_performance", chart)?;

    // Warm-up choices.
    let choices = ["fast", "meta", "reset"];
    let counts: Vec<(String, Vec<f64>)> = runs
        .iter()
        .zip(&metrics)
        .map(|(run, m)| {
            let mut c = [0.0; 3];
            for k in 0..m.tasks.len() {
                if let Some((choice, _)) = crate::continual::warmup_choice(run, k as u16) {
                    if let Some(i) = choices.iter().position(|c| *c == choice.as_str()) {
                        c[i] += 1.0;
                    }
                }
            }
            let total: f64 = c.iter().sum();
            (label(m), c.iter().map(|x| if total > 0.0 { x / total } else { 0.0 }).collect())
        })
        .collect();
    let cats: Vec<String> = choices.iter().map(|s| s.to_string()).collect();
    let chart = counts.into_iter().fold(BarChart::new("Adaptive meta warm-up: share of task switches", "share", cats), |c, (name, values)| c.series(name, values));
    figures.add("warmup_choices", &chart.title, chart.to_svg(), chart.to_png())?;

    // Performance profile of the final scores, per method.
    let mut by: std::collections::BTreeMap<String, Vec<Vec<f64>>> = Default::default();
    for m in &metrics {
        by.entry(m.method.clone()).or_default().push(m.performance.clone());
    }
    let hi = metrics.iter().flat_map(|m| m.performance.iter()).copied().fold(0.0f64, f64::max);
    let taus = linspace(0.0, hi.max(1e-9), 50);
    let bad = |e: fame_evaluators::MetricsError| PipelineError::Invalid(e.to_string());
    let matrices = by
        .into_iter()
        .filter(|(_, rows)| rows.iter().all(|r| r.len() == rows[0].len()))
        .map(|(method, rows)| Ok((method, ScoreMatrix::new(&rows).map_err(bad)?)))
        .collect::<Result<Vec<_>>>()?;
    let profiles = matrices
        .iter()
        .map(|(method, m)| {
            let p = performance_profile(m, &taus, ProfileCompare::Greater).map_err(bad)?;
            Ok(Series::new(method.clone(), taus.iter().copied().zip(p).collect()))
        })
        .collect::<Result<Vec<_>>>()?;
    let mut chart = LineChart::new("Performance profile of the final evaluation", "return threshold tau", "share of run x task scores > tau");
    chart.series = profiles;
    figures.line("performance_profile", chart)?;

    // Probability of improvement between every two methods on the same tasks (rliable's P(X > Y)).
    let pairs: Vec<(&(String, ScoreMatrix), &(String, ScoreMatrix))> = matrices
        .iter()
        .enumerate()
        .flat_map(|(i, a)| matrices[i + 1..].iter().map(move |b| (a, b)))
        .filter(|(a, b)| a.1.tasks() == b.1.tasks())
        .collect();
    if !pairs.is_empty() {
        md += "\n## Probability of improvement\n\nP(X > Y) on the final evaluation, per task over pairs of runs, averaged over \
               tasks, with a 95% stratified bootstrap interval (2,000 resamples).\n\n| X | Y | P(X > Y) [95% CI] |\n| --- | --- | --- |\n";
        for ((x, mx), (y, my)) in pairs {
            let ci = probability_of_improvement_ci(mx, my, BootstrapOptions::default()).map_err(bad)?;
            md += &format!("| {x} | {y} | {:.2} [{:.2}, {:.2}] |\n", ci.point, ci.lower, ci.upper);
        }
    }

    md += &figures.md;
    let mut files = vec![write(out.join("report.md"), &md)?];
    files.extend(figures.files);
    Ok(files)
}
