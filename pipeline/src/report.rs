//! `fame report`: the paper's tables side by side for several runs (methods as rows) and its pictures as SVG:
//! training curves, average performance after each task, warm-up choices, and the performance profile of
//! the final evaluation scores. Everything comes from the run directories (and their `metrics`), so a
//! report can be rebuilt at any time; the SVG is written by hand (no plotting dependency) and opens in any
//! browser or vector editor.

use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use fame_evaluators::aggregate::{linspace, performance_profile, ProfileCompare, ScoreMatrix};
use fame_storage::{Manifest, RunDir};

use crate::metrics::{aggregate, run_metrics, training_curves, RunMetrics, CURVE_BINS};
use crate::{PipelineError, Result};

const COLOURS: [&str; 8] = ["#1f77b4", "#d62728", "#2ca02c", "#ff7f0e", "#9467bd", "#8c564b", "#e377c2", "#17becf"];

/// One line of a chart.
pub struct Series {
    pub label: String,
    pub points: Vec<(f64, f64)>,
}

/// A line chart as SVG: axes with ticks, one polyline per series, a legend, optional vertical markers.
pub fn line_chart(title: &str, x_label: &str, y_label: &str, series: &[Series], markers: &[f64]) -> String {
    let (w, h, left, right, top, bottom) = (720.0, 420.0, 70.0, 180.0, 40.0, 50.0);
    let all = series.iter().flat_map(|s| s.points.iter());
    let (mut x0, mut x1, mut y0, mut y1) = (f64::INFINITY, f64::NEG_INFINITY, f64::INFINITY, f64::NEG_INFINITY);
    for &(x, y) in all {
        x0 = x0.min(x);
        x1 = x1.max(x);
        y0 = y0.min(y);
        y1 = y1.max(y);
    }
    if !x0.is_finite() {
        (x0, x1, y0, y1) = (0.0, 1.0, 0.0, 1.0);
    }
    if x1 <= x0 {
        x1 = x0 + 1.0;
    }
    if y1 <= y0 {
        y1 = y0 + 1.0;
    }
    let pad = 0.05 * (y1 - y0);
    let (y0, y1) = (y0 - pad, y1 + pad);
    let px = |x: f64| left + (x - x0) / (x1 - x0) * (w - left - right);
    let py = |y: f64| h - bottom - (y - y0) / (y1 - y0) * (h - top - bottom);
    let mut s = String::new();
    let _ = write!(
        s,
        r#"<svg xmlns="http://www.w3.org/2000/svg" width="{w}" height="{h}" viewBox="0 0 {w} {h}" font-family="sans-serif" font-size="12">
<rect width="100%" height="100%" fill="white"/>
<text x="{}" y="22" font-size="15" text-anchor="middle">{}</text>
"#,
        (left + w - right) / 2.0,
        escape(title)
    );
    let _ = writeln!(s, r#"<line x1="{left}" y1="{}" x2="{}" y2="{}" stroke="black"/>"#, h - bottom, w - right, h - bottom);
    let _ = writeln!(s, r#"<line x1="{left}" y1="{top}" x2="{left}" y2="{}" stroke="black"/>"#, h - bottom);
    for i in 0..=5 {
        let (xv, yv) = (x0 + (x1 - x0) * i as f64 / 5.0, y0 + (y1 - y0) * i as f64 / 5.0);
        let _ = writeln!(s, r#"<text x="{:.1}" y="{}" text-anchor="middle">{}</text>"#, px(xv), h - bottom + 16.0, tick(xv));
        let _ = writeln!(s, r#"<text x="{}" y="{:.1}" text-anchor="end">{}</text>"#, left - 6.0, py(yv) + 4.0, tick(yv));
        let _ = writeln!(s, r##"<line x1="{left}" y1="{:.1}" x2="{}" y2="{:.1}" stroke="#eee"/>"##, py(yv), w - right, py(yv));
    }
    for &m in markers {
        let _ = writeln!(s, r##"<line x1="{:.1}" y1="{top}" x2="{:.1}" y2="{}" stroke="#999" stroke-dasharray="4 3"/>"##, px(m), px(m), h - bottom);
    }
    let _ = writeln!(s, r#"<text x="{}" y="{}" text-anchor="middle">{}</text>"#, (left + w - right) / 2.0, h - 12.0, escape(x_label));
    let _ = writeln!(s, r#"<text x="16" y="{}" text-anchor="middle" transform="rotate(-90 16 {})">{}</text>"#, h / 2.0, h / 2.0, escape(y_label));
    for (i, se) in series.iter().enumerate() {
        let c = COLOURS[i % COLOURS.len()];
        let pts: Vec<String> = se.points.iter().map(|&(x, y)| format!("{:.1},{:.1}", px(x), py(y))).collect();
        let _ = writeln!(s, r#"<polyline fill="none" stroke="{c}" stroke-width="2" points="{}"/>"#, pts.join(" "));
        if se.points.len() <= 12 {
            for &(x, y) in &se.points {
                let _ = writeln!(s, r#"<circle cx="{:.1}" cy="{:.1}" r="3" fill="{c}"/>"#, px(x), py(y));
            }
        }
        let ly = top + 10.0 + 18.0 * i as f64;
        let _ = writeln!(s, r#"<line x1="{}" y1="{ly}" x2="{}" y2="{ly}" stroke="{c}" stroke-width="3"/>"#, w - right + 10.0, w - right + 30.0);
        let _ = writeln!(s, r#"<text x="{}" y="{}">{}</text>"#, w - right + 35.0, ly + 4.0, escape(&se.label));
    }
    s.push_str("</svg>\n");
    s
}

/// A grouped bar chart as SVG: one group per category, one bar per series.
pub fn bar_chart(title: &str, y_label: &str, categories: &[String], series: &[(String, Vec<f64>)]) -> String {
    let (w, h, left, right, top, bottom) = (720.0, 380.0, 70.0, 180.0, 40.0, 50.0);
    let ymax = series.iter().flat_map(|s| s.1.iter()).copied().fold(0.0f64, f64::max).max(1e-9);
    let gw = (w - left - right) / categories.len().max(1) as f64;
    let bw = gw * 0.8 / series.len().max(1) as f64;
    let py = |y: f64| h - bottom - y / ymax * (h - top - bottom);
    let mut s = format!(
        r#"<svg xmlns="http://www.w3.org/2000/svg" width="{w}" height="{h}" viewBox="0 0 {w} {h}" font-family="sans-serif" font-size="12">
<rect width="100%" height="100%" fill="white"/>
<text x="{}" y="22" font-size="15" text-anchor="middle">{}</text>
<line x1="{left}" y1="{}" x2="{}" y2="{}" stroke="black"/>
<text x="16" y="{}" text-anchor="middle" transform="rotate(-90 16 {})">{}</text>
"#,
        (left + w - right) / 2.0,
        escape(title),
        h - bottom,
        w - right,
        h - bottom,
        h / 2.0,
        h / 2.0,
        escape(y_label)
    );
    for i in 0..=4 {
        let v = ymax * i as f64 / 4.0;
        let _ = writeln!(s, r#"<text x="{}" y="{:.1}" text-anchor="end">{}</text>"#, left - 6.0, py(v) + 4.0, tick(v));
    }
    for (c, cat) in categories.iter().enumerate() {
        let gx = left + gw * c as f64 + gw * 0.1;
        for (i, (_, values)) in series.iter().enumerate() {
            let v = values.get(c).copied().unwrap_or(0.0);
            let _ = writeln!(
                s,
                r#"<rect x="{:.1}" y="{:.1}" width="{:.1}" height="{:.1}" fill="{}"/>"#,
                gx + bw * i as f64,
                py(v),
                bw,
                h - bottom - py(v),
                COLOURS[i % COLOURS.len()]
            );
        }
        let _ = writeln!(s, r#"<text x="{:.1}" y="{}" text-anchor="middle">{}</text>"#, gx + gw * 0.4, h - bottom + 16.0, escape(cat));
    }
    for (i, (label, _)) in series.iter().enumerate() {
        let ly = top + 10.0 + 18.0 * i as f64;
        let _ = writeln!(s, r#"<rect x="{}" y="{}" width="20" height="10" fill="{}"/>"#, w - right + 10.0, ly - 5.0, COLOURS[i % COLOURS.len()]);
        let _ = writeln!(s, r#"<text x="{}" y="{}">{}</text>"#, w - right + 35.0, ly + 4.0, escape(label));
    }
    s.push_str("</svg>\n");
    s
}

fn tick(v: f64) -> String {
    if v.abs() >= 10_000.0 {
        format!("{:.0}k", v / 1000.0)
    } else if v.abs() >= 100.0 || v == v.trunc() {
        format!("{v:.0}")
    } else {
        format!("{v:.2}")
    }
}

fn escape(s: &str) -> String {
    s.replace('&', "&amp;").replace('<', "&lt;").replace('>', "&gt;")
}

fn write(path: PathBuf, text: &str) -> Result<PathBuf> {
    std::fs::write(&path, text).map_err(|source| PipelineError::Io { path: path.clone(), source })?;
    Ok(path)
}

/// Writes the report of `runs` into `out`: `report.md` (tables) and the SVG figures. Returns the files.
pub fn report(runs: &[RunDir], reference: Option<&RunDir>, out: &Path) -> Result<Vec<PathBuf>> {
    std::fs::create_dir_all(out).map_err(|source| PipelineError::Io { path: out.into(), source })?;
    let metrics: Vec<RunMetrics> = runs.iter().map(|r| run_metrics(r, None, reference)).collect::<Result<_>>()?;
    let label = |m: &RunMetrics| format!("{} s{}", m.method, m.seed);
    let mut files = Vec::new();

    // Tables.
    let mut md = String::from("# fame report\n\n## Per run\n\n| run | method | seed | learner | average performance | forgetting | forward transfer |\n| --- | --- | --- | --- | --- | --- | --- |\n");
    for m in &metrics {
        let ft = m.forward_transfer.map_or("-".into(), |v| format!("{v:.3}"));
        let _ = writeln!(md, "| {} | {} | {} | {} | {:.3} | {:.3} | {ft} |", m.run, m.method, m.seed, m.learner, m.average_performance, m.forgetting);
    }
    if metrics.len() > 1 && metrics.iter().all(|m| m.tasks.len() == metrics[0].tasks.len()) {
        md += "\n## Per method (over runs)\n\n| method | runs | average performance mean (SE) | IQM [95% CI] | forgetting mean (SE) | forgetting / sd across methods |\n| --- | --- | --- | --- | --- | --- |\n";
        for a in aggregate(&metrics)? {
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
    files.push(write(out.join("report.md"), &md)?);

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
        curves.push(Series { label: label(m), points });
    }
    files.push(write(out.join("learning_curves.svg"), &line_chart("Training return of the fast learner", "environment steps", "mean episode return", &curves, &markers))?);

    // Average performance after each task.
    let ap: Vec<Series> = metrics
        .iter()
        .map(|m| Series {
            label: label(m),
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
    files.push(write(out.join("average_performance.svg"), &line_chart("Average performance over all tasks after each task", "tasks trained", "mean evaluation return", &ap, &[]))?);

    // Warm-up choices.
    let choices = ["fast", "meta", "reset"];
    let counts: Vec<(String, Vec<f64>)> = runs
        .iter()
        .zip(&metrics)
        .map(|(run, m)| {
            let mut c = [0.0; 3];
            for k in 0..m.tasks.len() {
                let path = run.root().join("warmup").join(format!("task={k:02}.json"));
                if let Ok(text) = std::fs::read_to_string(&path) {
                    let v: serde_json::Value = serde_json::from_str(&text).unwrap_or_default();
                    if let Some(i) = choices.iter().position(|c| v["decision"]["choice"] == *c) {
                        c[i] += 1.0;
                    }
                }
            }
            let total: f64 = c.iter().sum();
            (label(m), c.iter().map(|x| if total > 0.0 { x / total } else { 0.0 }).collect())
        })
        .collect();
    let cats: Vec<String> = choices.iter().map(|s| s.to_string()).collect();
    files.push(write(out.join("warmup_choices.svg"), &bar_chart("Adaptive meta warm-up: share of task switches", "share", &cats, &counts))?);

    // Performance profile of the final scores, per method.
    let mut by: std::collections::BTreeMap<String, Vec<Vec<f64>>> = Default::default();
    for m in &metrics {
        by.entry(m.method.clone()).or_default().push(m.performance.clone());
    }
    let hi = metrics.iter().flat_map(|m| m.performance.iter()).copied().fold(0.0f64, f64::max);
    let taus = linspace(0.0, hi.max(1e-9), 50);
    let profiles = by
        .into_iter()
        .filter(|(_, rows)| rows.iter().all(|r| r.len() == rows[0].len()))
        .map(|(method, rows)| {
            let bad = |e: fame_evaluators::MetricsError| PipelineError::Invalid(e.to_string());
            let m = ScoreMatrix::new(&rows).map_err(bad)?;
            let p = performance_profile(&m, &taus, ProfileCompare::Greater).map_err(bad)?;
            Ok(Series { label: method, points: taus.iter().copied().zip(p).collect() })
        })
        .collect::<Result<Vec<_>>>()?;
    files.push(write(out.join("performance_profile.svg"), &line_chart("Performance profile of the final evaluation", "return threshold tau", "share of run x task scores > tau", &profiles, &[]))?);
    Ok(files)
}
