//! `fame report`: the paper's tables side by side for several runs (methods as rows) and its figures, each
//! as `NAME.svg` and `NAME.png`, with the numbers behind every figure in `figures.json`: training curves
//! and average performance (after each task, over the tasks met so far and over all; at every checkpoint)
//! per method with bootstrap bands, `p_i(t)` per task where runs have intermediate checkpoints, the
//! warm-up choice by kind of arriving task, and rliable's interval estimates, probability of improvement
//! and performance profiles. Everything comes from the run directories (and their `metrics`), so a report
//! can be rebuilt at any time. `report.md` shows the PNGs, which every Markdown viewer displays, and links
//! the SVGs for vector editors and papers.

mod figures;

use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use fame_plot::Figure as _;
use fame_storage::guard::OutputDir;
use fame_storage::{Manifest, RunDir};

pub use figures::{method_line, CurveStatistic, FigureOptions};

use crate::metrics::{aggregate, run_metrics_with, MetricsOptions, RunMetrics, Score};
use crate::{PipelineError, Result};

fn write(path: PathBuf, bytes: impl AsRef<[u8]>) -> Result<PathBuf> {
    std::fs::write(&path, bytes).map_err(|source| PipelineError::Io { path: path.clone(), source })?;
    Ok(path)
}

fn plot_error(e: fame_plot::PlotError) -> PipelineError {
    PipelineError::Invalid(e.to_string())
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
    report_pairs(&pairs, out, &FigureOptions { score, ..Default::default() })
}

/// [`report_scored`] of runs each with its own forward-transfer reference (a sweep's cells with their Reset
/// cells: `crate::sweep::runs_and_references`), with the figures' options.
pub fn report_pairs(pairs: &[(RunDir, Option<RunDir>)], out: &Path, opts: &FigureOptions) -> Result<Vec<PathBuf>> {
    let output = OutputDir::claim(out, "report", &LEGACY_FILES, true)?;
    let staged = output.staged().to_path_buf();
    let files = write_report(pairs, &staged, opts)?;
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

fn write_report(pairs: &[(RunDir, Option<RunDir>)], out: &Path, opts: &FigureOptions) -> Result<Vec<PathBuf>> {
    let score = opts.score;
    let metrics: Vec<RunMetrics> = pairs
        .iter()
        .map(|(r, reference)| run_metrics_with(r, None, reference.as_ref(), &MetricsOptions { score, ..Default::default() }))
        .collect::<Result<_>>()?;
    let runs: Vec<RunDir> = pairs.iter().map(|(r, _)| r.clone()).collect();
    let manifests: Vec<Manifest> = runs.iter().map(Manifest::load).collect::<std::result::Result<_, _>>()?;

    // Tables.
    let mut md = format!("# fame report\n\nScore: {}.\n\n## Per run\n\n", figures::score_name(score));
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

    let mut files = Vec::new();
    let mut figures_md = String::from("\n## Figures\n");
    let mut data = serde_json::Map::new();
    let scores = figures::Scores::new(&metrics)?;
    let improvements = scores.improvements()?;
    for f in figures::figures(&runs, &manifests, &metrics, &scores, &improvements, opts)? {
        let (title, svg, png, value) = match &f.chart {
            figures::Chart::Line(c) => (c.title.clone(), c.to_svg(), c.to_png(), serde_json::to_value(c)),
            figures::Chart::Bar(c) => (c.title.clone(), c.to_svg(), c.to_png(), serde_json::to_value(c)),
            figures::Chart::Interval(c) => (c.title.clone(), c.to_svg(), c.to_png(), serde_json::to_value(c)),
        };
        let name = &f.name;
        files.push(write(out.join(format!("{name}.svg")), svg.map_err(plot_error)?)?);
        files.push(write(out.join(format!("{name}.png")), png.map_err(plot_error)?)?);
        let value = value.map_err(|e| PipelineError::Invalid(format!("figure {name}: {e}")))?;
        data.insert(name.clone(), serde_json::json!({ "caption": f.caption, "chart": value }));
        let _ = write!(figures_md, "\n### {title}\n\n![{title}]({name}.png)\n\n{} [SVG]({name}.svg)\n", f.caption);
    }
    let json = serde_json::to_string_pretty(&serde_json::json!({ "figures": data })).map_err(|e| PipelineError::Invalid(e.to_string()))?;
    files.push(write(out.join("figures.json"), json)?);

    // Probability of improvement between every two methods on the same tasks (rliable's P(X > Y)).
    if !improvements.is_empty() {
        md += "\n## Probability of improvement\n\nP(X > Y) on the final evaluation, per task over pairs of runs, averaged over \
               tasks, with a 95% stratified bootstrap interval (2,000 resamples).\n\n| X | Y | P(X > Y) [95% CI] |\n| --- | --- | --- |\n";
        for p in &improvements {
            let ci = p.ci;
            md += &format!("| {} | {} | {:.2} [{:.2}, {:.2}] |\n", p.x.name, p.y.name, ci.point, ci.lower, ci.upper);
        }
    }

    md += &figures_md;
    files.insert(0, write(out.join("report.md"), &md)?);
    Ok(files)
}
