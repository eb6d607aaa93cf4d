//! The figures of a report as plain data (`fame_plot` charts), built from the same [`RunMetrics`] as the
//! report's tables: one line per method (its mean, or IQM, over runs) with a 95% bootstrap band, one colour
//! per method in every figure, and rliable's interval estimates, probability of improvement and
//! performance profiles from the evaluators' aggregates.

use std::collections::BTreeMap;

use fame_evaluators::aggregate::{
    aggregate_ci, linspace, performance_profile_ci, probability_of_improvement_ci, stratified_bootstrap_ci, BootstrapOptions,
    Interval, ProfileCompare, ScoreMatrix, Statistic,
};
use fame_plot::{BarChart, Estimate, IntervalChart, IntervalRow, LineChart, Series, Span};
use fame_storage::{Manifest, RunDir};

use crate::metrics::{game_of, training_curves, RunMetrics, Score, CURVE_BINS};
use crate::{PipelineError, Result};

/// The statistic of a method's line over its runs.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum CurveStatistic {
    /// The mean over runs (the paper's figures).
    #[default]
    Mean,
    /// The interquartile mean over runs (rliable's robust choice).
    Iqm,
}

impl CurveStatistic {
    pub fn parse(name: &str) -> Result<CurveStatistic> {
        match name {
            "mean" => Ok(CurveStatistic::Mean),
            "iqm" => Ok(CurveStatistic::Iqm),
            other => Err(PipelineError::Config(format!("curve statistic `{other}`: use mean or iqm"))),
        }
    }

    fn statistic(self) -> Statistic {
        match self {
            CurveStatistic::Mean => Statistic::Mean,
            CurveStatistic::Iqm => Statistic::Iqm,
        }
    }

    pub fn name(self) -> &'static str {
        match self {
            CurveStatistic::Mean => "mean",
            CurveStatistic::Iqm => "IQM",
        }
    }
}

/// What a report's figures show.
#[derive(Clone, Copy, Debug, Default)]
pub struct FigureOptions {
    pub score: Score,
    /// One line per run (in its method's colour) instead of each method's line with its band.
    pub per_run: bool,
    pub statistic: CurveStatistic,
}

/// One figure: its file name, the chart, and a caption saying what its lines and bands are.
pub enum Chart {
    Line(LineChart),
    Bar(BarChart),
    Interval(IntervalChart),
}

pub struct Figure {
    pub name: String,
    pub chart: Chart,
    pub caption: String,
}

/// The runs of one method, in the order of the report's per-method table (sorted by name), each method
/// with its own colour.
pub struct Method<'a> {
    pub name: &'a str,
    pub colour: usize,
    pub runs: Vec<usize>,
}

impl Method<'_> {
    /// The method's name with its run count (`fame (5 runs)`), as every figure names it.
    fn label(&self) -> String {
        format!("{} ({})", self.name, runs_note(self.runs.len()))
    }
}

fn methods(metrics: &[RunMetrics]) -> Vec<Method<'_>> {
    let mut by: BTreeMap<&str, Vec<usize>> = BTreeMap::new();
    for (i, m) in metrics.iter().enumerate() {
        by.entry(m.method.as_str()).or_default().push(i);
    }
    by.into_iter().enumerate().map(|(colour, (name, runs))| Method { name, colour, runs }).collect()
}

/// rliable's P(X > Y) of one method over a later one, on the final evaluation.
pub struct Improvement<'a> {
    pub x: &'a Method<'a>,
    pub y: &'a Method<'a>,
    pub ci: Interval,
}

/// The report's methods and their final scores, computed once for the tables and the figures: per method
/// whose runs all have the same number of tasks, its runs x tasks score matrix.
pub struct Scores<'a> {
    pub methods: Vec<Method<'a>>,
    /// (index into `methods`, its score matrix).
    pub matrices: Vec<(usize, ScoreMatrix)>,
}

impl<'a> Scores<'a> {
    pub fn new(metrics: &'a [RunMetrics]) -> Result<Scores<'a>> {
        let methods = methods(metrics);
        let matrices = methods
            .iter()
            .enumerate()
            .filter(|(_, m)| m.runs.iter().all(|&r| metrics[r].performance.len() == metrics[m.runs[0]].performance.len()))
            .map(|(i, m)| Ok((i, ScoreMatrix::new(&m.runs.iter().map(|&r| metrics[r].performance.clone()).collect::<Vec<_>>()).map_err(bad)?)))
            .collect::<Result<_>>()?;
        Ok(Scores { methods, matrices })
    }

    /// P(X > Y) with its 95% stratified bootstrap interval for every two methods on the same tasks, X before
    /// Y in the methods' order.
    pub fn improvements(&self) -> Result<Vec<Improvement<'_>>> {
        let m = &self.matrices;
        (0..m.len())
            .flat_map(|i| (i + 1..m.len()).map(move |j| (i, j)))
            .filter(|&(i, j)| m[i].1.tasks() == m[j].1.tasks())
            .map(|(i, j)| {
                let ci = probability_of_improvement_ci(&m[i].1, &m[j].1, BootstrapOptions::default()).map_err(bad)?;
                Ok(Improvement { x: &self.methods[m[i].0], y: &self.methods[m[j].0], ci })
            })
            .collect()
    }
}

fn runs_note(n: usize) -> String {
    if n == 1 {
        "1 run".into()
    } else {
        format!("{n} runs")
    }
}

fn bad(e: fame_evaluators::MetricsError) -> PipelineError {
    PipelineError::Invalid(e.to_string())
}

fn estimate(i: Interval) -> Estimate {
    Estimate { point: i.point, lower: i.lower, upper: i.upper }
}

/// A line's points and, per point, its band's (lower, upper).
pub type Line = (Vec<(f64, f64)>, Vec<(f64, f64)>);

/// A method's line over its runs' curves: at each x where some run has a point, the statistic of those
/// runs' values and its 95% percentile bootstrap interval (2,000 resamples of the runs; the value itself
/// where only one run has the point).
pub fn method_line(curves: &[Vec<(f64, f64)>], statistic: CurveStatistic) -> Result<Line> {
    let mut all: Vec<(f64, f64)> = curves.iter().flatten().copied().filter(|p| p.0.is_finite() && p.1.is_finite()).collect();
    all.sort_by(|a, b| a.0.total_cmp(&b.0));
    let (mut points, mut band) = (Vec::new(), Vec::new());
    for group in all.chunk_by(|a, b| a.0 == b.0) {
        let values: Vec<f64> = group.iter().map(|p| p.1).collect();
        let m = ScoreMatrix::single_task(&values).map_err(bad)?;
        let ci = if values.len() > 1 {
            let s = statistic.statistic();
            stratified_bootstrap_ci(&m, |x| s.apply(x), BootstrapOptions::default()).map_err(bad)?
        } else {
            Interval { point: values[0], lower: values[0], upper: values[0] }
        };
        points.push((group[0].0, ci.point));
        band.push((ci.lower, ci.upper));
    }
    Ok((points, band))
}

/// The series of a curve figure: per method its line with a band ([`method_line`]), or with `per_run`
/// every run's own line in its method's colour (the legend naming each method once).
fn curve_series(methods: &[Method], curve: impl Fn(usize) -> Vec<(f64, f64)>, opts: &FigureOptions) -> Result<Vec<Series>> {
    let mut out = Vec::new();
    for m in methods {
        let name = m.label();
        if opts.per_run {
            for (n, &r) in m.runs.iter().enumerate() {
                let mut s = Series::new(name.clone(), m.colour, curve(r));
                s.legend = n == 0;
                out.push(s);
            }
        } else {
            let curves: Vec<Vec<(f64, f64)>> = m.runs.iter().map(|&r| curve(r)).collect();
            let (points, band) = method_line(&curves, opts.statistic)?;
            let s = Series::new(name, m.colour, points);
            out.push(if m.runs.len() > 1 { s.band(band) } else { s });
        }
    }
    Ok(out)
}

/// The caption of a curve figure's lines and bands.
fn curve_caption(opts: &FigureOptions) -> String {
    if opts.per_run {
        "One line per run, coloured by method.".into()
    } else {
        format!(
            "Lines: the {} over a method's runs; bands: its 95% percentile bootstrap interval over runs (2,000 resamples).",
            opts.statistic.name()
        )
    }
}

/// The tasks of the runs as spans of environment steps, named by task where every run has the same
/// sequence (else by position).
fn task_spans(manifests: &[Manifest]) -> Vec<Span> {
    let Some(first) = manifests.first() else { return Vec::new() };
    let same = manifests.iter().all(|m| m.sequence.iter().map(|t| (&t.name, t.steps)).eq(first.sequence.iter().map(|t| (&t.name, t.steps))));
    let mut start = 0.0;
    first
        .sequence
        .iter()
        .enumerate()
        .map(|(i, t)| {
            let from = start;
            start += t.steps as f64;
            let label = if same { game_of(&t.name) } else { format!("task {i}") };
            Span { from, to: start, label, short: i.to_string() }
        })
        .collect()
}

/// The score a figure or table shows, by name.
pub fn score_name(score: Score) -> &'static str {
    match score {
        Score::Return => "evaluation return",
        Score::Success => "success rate",
    }
}

/// Every figure of a report of `runs` (with their metrics and manifests, in the same order; `scores` and
/// `improvements` of those metrics).
pub fn figures(
    runs: &[RunDir],
    manifests: &[Manifest],
    metrics: &[RunMetrics],
    scores: &Scores,
    improvements: &[Improvement],
    opts: &FigureOptions,
) -> Result<Vec<Figure>> {
    let methods = &scores.methods;
    let spans = task_spans(manifests);
    let score = score_name(opts.score);
    let mut out = Vec::new();

    // Training curves over the whole run.
    let mut curves = Vec::with_capacity(runs.len());
    for (run, manifest) in runs.iter().zip(manifests) {
        let c = training_curves(run, manifest, CURVE_BINS)?;
        let mut points = Vec::new();
        let mut start = 0.0;
        for (task, curve) in manifest.sequence.iter().zip(&c) {
            for (b, v) in curve.iter().enumerate() {
                points.push((start + (b as f64 + 0.5) / CURVE_BINS as f64 * task.steps as f64, *v));
            }
            start += task.steps as f64;
        }
        curves.push(points);
    }
    let mut chart = LineChart::new("Training return of the fast learner", "environment steps", "mean training-episode return");
    chart.series = curve_series(methods, |r| curves[r].clone(), opts)?;
    chart.spans = spans.clone();
    let caption = format!("{} Each point: the episodes ending in one twentieth of a task.", curve_caption(opts));
    out.push(Figure { name: "learning_curves".into(), chart: Chart::Line(chart), caption });

    // The paper's Figure 3 (left): average performance over the tasks met so far at the end of each task.
    let after_each = |r: usize, seen_only: bool| -> Vec<(f64, f64)> {
        metrics[r]
            .matrix
            .iter()
            .enumerate()
            .filter_map(|(j, row)| {
                let row = if seen_only { &row[..=j] } else { &row[..] };
                let v: Vec<f64> = row.iter().flatten().copied().collect();
                (v.len() == row.len()).then(|| ((j + 1) as f64, v.iter().sum::<f64>() / v.len() as f64))
            })
            .collect()
    };
    for (name, seen_only, title) in [
        ("average_performance", true, "Average performance over the tasks met so far, at the end of each task"),
        ("average_performance_all_tasks", false, "Average performance over all tasks, at the end of each task"),
    ] {
        let mut chart = LineChart::new(title, "tasks trained", format!("mean {score}"));
        chart.x_integer = true;
        chart.series = curve_series(methods, |r| after_each(r, seen_only), opts)?;
        out.push(Figure { name: name.into(), chart: Chart::Line(chart), caption: curve_caption(opts) });
    }

    // The same over environment steps, at every checkpoint (`eval.checkpoint_every`'s intermediate ones too).
    let mut chart = LineChart::new("Average performance over the tasks met so far, at every checkpoint", "environment steps", format!("mean {score}"));
    chart.series = curve_series(methods, |r| metrics[r].performance_curve.iter().map(|p| (p.run_step as f64, p.seen_tasks)).collect(), opts)?;
    chart.spans = spans.clone();
    out.push(Figure { name: "past_tasks_performance".into(), chart: Chart::Line(chart), caption: curve_caption(opts) });

    // p_i(t) per method, where its runs stored intermediate checkpoints.
    for m in methods {
        let tasks = metrics[m.runs[0]].tasks.len();
        if !m.runs.iter().all(|&r| metrics[r].performance_curve.len() > tasks && metrics[r].tasks.len() == tasks) {
            continue;
        }
        let mut chart = LineChart::new(format!("{}: performance on each task over training", m.name), "environment steps", score.to_string());
        for i in 0..tasks {
            let curves: Vec<Vec<(f64, f64)>> = m
                .runs
                .iter()
                .map(|&r| metrics[r].performance_curve.iter().filter_map(|p| Some((p.run_step as f64, *p.per_task.get(i)?))).collect())
                .collect();
            let (points, band) = method_line(&curves, opts.statistic)?;
            let s = Series::new(format!("p_{i}: {}", game_of(&metrics[m.runs[0]].tasks[i])), i, points);
            chart.series.push(if m.runs.len() > 1 { s.band(band) } else { s });
        }
        chart.spans = spans.clone();
        let caption = format!(
            "The {} learner's score on each task i at each of its checkpoints, {} over {}; colours are tasks here.",
            metrics[m.runs[0]].learner,
            opts.statistic.name(),
            runs_note(m.runs.len())
        );
        out.push(Figure { name: format!("task_performance_{}", file_safe(m.name)), chart: Chart::Line(chart), caption });
    }

    if let Some(f) = warmup_figure(runs, manifests, methods) {
        out.push(f);
    }
    out.extend(aggregate_figures(scores, improvements, opts)?);
    Ok(out)
}

/// A method's name in a file name: letters, digits, `-` and `_`; anything else `_`.
fn file_safe(name: &str) -> String {
    name.chars().map(|c| if c.is_ascii_alphanumeric() || c == '-' || c == '_' { c } else { '_' }).collect()
}

/// The paper's Figure 3 (right): the warm-up choice by kind of arriving task, a task whose game the run had
/// met before or a new one, pooled over the runs of each method that records warm-ups. None without any.
fn warmup_figure(runs: &[RunDir], manifests: &[Manifest], methods: &[Method]) -> Option<Figure> {
    const CHOICES: [&str; 3] = ["meta", "fast", "reset"];
    let mut categories = Vec::new();
    let mut shares: Vec<Vec<f64>> = vec![Vec::new(); CHOICES.len()];
    for m in methods {
        // [new, met before] x choice counts.
        let mut counts = [[0usize; 3]; 2];
        for &r in &m.runs {
            let sequence = &manifests[r].sequence;
            for (k, task) in sequence.iter().enumerate().skip(1) {
                let Some((choice, _)) = crate::records::warmup_choice(&runs[r], k as u16) else { continue };
                let Some(c) = CHOICES.iter().position(|c| *c == choice.as_str()) else { continue };
                let game = crate::metrics::game_of(&task.name);
                let met = sequence[..k].iter().any(|t| crate::metrics::game_of(&t.name) == game);
                counts[usize::from(met)][c] += 1;
            }
        }
        if counts.iter().flatten().sum::<usize>() == 0 {
            continue;
        }
        let prefix = if methods.len() > 1 { format!("{}: ", m.name) } else { String::new() };
        for (kind, row) in ["new game", "game met before"].iter().zip(&counts) {
            let n: usize = row.iter().sum();
            if n == 0 {
                continue;
            }
            categories.push(format!("{prefix}{kind} (n = {n})"));
            for (c, share) in shares.iter_mut().enumerate() {
                share.push(row[c] as f64 / n as f64);
            }
        }
    }
    if categories.is_empty() {
        return None;
    }
    let mut chart = BarChart::new("Adaptive meta warm-up: the choice by kind of arriving task", "arriving task", "share of task switches", categories);
    chart.y_range = Some((0.0, 1.0));
    for (c, values) in CHOICES.iter().zip(shares) {
        chart = chart.series(*c, values);
    }
    let caption = "Per kind of arriving task (its game met earlier in the run, or not), the share of task switches whose warm-up chose \
                   each start, over the runs of each method; n counts the switches."
        .to_string();
    Some(Figure { name: "warmup_choices".into(), chart: Chart::Bar(chart), caption })
}

/// The rliable figures of the final evaluation scores (runs x tasks per method): interval estimates, the
/// probability of improvement between methods, and performance profiles with bands.
fn aggregate_figures(scores: &Scores, improvements: &[Improvement], opts: &FigureOptions) -> Result<Vec<Figure>> {
    let score = score_name(opts.score);
    let matrices: Vec<(&Method, &ScoreMatrix)> = scores.matrices.iter().map(|(i, m)| (&scores.methods[*i], m)).collect();
    let mut out = Vec::new();
    if matrices.is_empty() {
        return Ok(out);
    }
    let boot = BootstrapOptions::default();
    let best = matrices.iter().flat_map(|(_, m)| m.values().iter().copied()).fold(f64::NEG_INFINITY, f64::max);
    // The optimality gap needs a target: 1 for success rates; for returns, the best final score any run
    // reached (so the gap reads "how far below the best seen").
    let gamma = if opts.score == Score::Success { 1.0 } else { best };
    let stats = [Statistic::Median, Statistic::Iqm, Statistic::Mean, Statistic::OptimalityGap(gamma)];
    let panels = vec!["median".into(), "IQM".into(), "mean".into(), format!("optimality gap (γ = {})", trim(gamma))];
    let mut chart = IntervalChart::new("Aggregate final performance, 95% stratified bootstrap intervals", panels, score);
    for (m, matrix) in &matrices {
        let estimates = stats
            .iter()
            .map(|s| aggregate_ci(matrix, *s, boot).map(|i| Some(estimate(i))).map_err(bad))
            .collect::<Result<_>>()?;
        chart.rows.push(IntervalRow { name: m.label(), colour: m.colour, estimates });
    }
    let caption = "Over each method's runs x tasks of the final evaluation: the median, interquartile mean, mean and optimality gap \
                   (mean shortfall below γ), each with a 95% stratified bootstrap interval (2,000 resamples, strata: tasks), as rliable."
        .to_string();
    out.push(Figure { name: "interval_estimates".into(), chart: Chart::Interval(chart), caption });

    if !improvements.is_empty() {
        let mut chart = IntervalChart::new("Probability of improvement, 95% stratified bootstrap intervals", vec!["P(X > Y)".into()], "probability");
        chart.x_range = Some((0.0, 1.0));
        chart.reference = Some(0.5);
        for p in improvements {
            let name = format!("{} > {}", p.x.name, p.y.name);
            chart.rows.push(IntervalRow { name, colour: p.x.colour, estimates: vec![Some(estimate(p.ci))] });
        }
        let caption = "P(X > Y): per task, the share of pairs of runs where X's final score beats Y's (ties half), averaged over tasks, \
                       with a 95% stratified bootstrap interval (2,000 resamples); 0.5 (dashed) is no difference."
            .to_string();
        out.push(Figure { name: "probability_of_improvement".into(), chart: Chart::Interval(chart), caption });
    }

    let hi = if best.is_finite() && best > 0.0 { best } else { 1.0 };
    let taus = linspace(0.0, hi, 101);
    let mut chart = LineChart::new("Performance profile of the final evaluation", format!("{score} threshold τ"), format!("share of runs × tasks with {score} > τ"));
    chart.steps = true;
    chart.y_range = Some((0.0, 1.0));
    for (m, matrix) in &matrices {
        let ci = performance_profile_ci(matrix, &taus, ProfileCompare::Greater, boot).map_err(bad)?;
        let s = Series::new(m.label(), m.colour, taus.iter().zip(&ci).map(|(t, i)| (*t, i.point)).collect());
        chart.series.push(if m.runs.len() > 1 { s.band(ci.iter().map(|i| (i.lower, i.upper)).collect()) } else { s });
    }
    let caption = "The share of a method's run x task final scores above each threshold τ (a step at each τ of the grid of 101), with a 95% \
                   stratified bootstrap band (2,000 resamples), as rliable's performance profiles."
        .to_string();
    out.push(Figure { name: "performance_profile".into(), chart: Chart::Line(chart), caption });
    Ok(out)
}

/// A number as short as it reads: up to three decimals, trailing zeros dropped.
fn trim(v: f64) -> String {
    let s = format!("{v:.3}");
    s.trim_end_matches('0').trim_end_matches('.').to_string()
}
