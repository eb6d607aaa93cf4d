//! Aggregate statistics over runs (seeds x sequences), in the manner of rliable (Agarwal et al. 2021,
//! google-research/rliable): mean with standard error, IQM, optimality gap, stratified bootstrap confidence
//! intervals, probability of improvement and performance profiles.
//!
//! The input of a method is a [`ScoreMatrix`] of runs x tasks (a "task" is whatever the scores are
//! stratified by: a task, a game, or a single column for one headline number per run).

use serde::Serialize;

use crate::error::{check_finite, empty, invalid, MetricsError, Result};

/// Scores of one method: `runs` rows x `tasks` columns, all finite, at least one of each.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct ScoreMatrix {
    runs: usize,
    tasks: usize,
    /// Row-major: `data[r * tasks + t]`.
    data: Vec<f64>,
}

impl ScoreMatrix {
    /// From rows (one per run), each with one score per task.
    pub fn new(rows: &[Vec<f64>]) -> Result<Self> {
        if rows.is_empty() {
            return Err(empty("score matrix (no runs)"));
        }
        let tasks = rows[0].len();
        if tasks == 0 {
            return Err(empty("score matrix (no tasks)"));
        }
        let mut data = Vec::with_capacity(rows.len() * tasks);
        for (r, row) in rows.iter().enumerate() {
            if row.len() != tasks {
                return Err(MetricsError::Ragged {
                    what: "score matrix (runs x tasks)".into(),
                    row: r,
                    expected: tasks,
                    found: row.len(),
                });
            }
            for (t, v) in row.iter().enumerate() {
                check_finite("score matrix", || format!("run {r}, task {t}"), *v)?;
            }
            data.extend_from_slice(row);
        }
        Ok(ScoreMatrix {
            runs: rows.len(),
            tasks,
            data,
        })
    }

    /// One task: each value is one run's score.
    pub fn single_task(values: &[f64]) -> Result<Self> {
        Self::new(&values.iter().map(|&v| vec![v]).collect::<Vec<_>>())
    }

    pub fn runs(&self) -> usize {
        self.runs
    }

    pub fn tasks(&self) -> usize {
        self.tasks
    }

    pub fn get(&self, run: usize, task: usize) -> f64 {
        self.data[run * self.tasks + task]
    }

    /// All scores, run-major.
    pub fn values(&self) -> &[f64] {
        &self.data
    }

    /// The scores of one task over runs.
    pub fn column(&self, task: usize) -> Vec<f64> {
        (0..self.runs).map(|r| self.get(r, task)).collect()
    }
}

/// A mean with its standard error `sd / sqrt(n)` (sample standard deviation, ddof 1); `se` is `None` for a
/// single value.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct MeanSe {
    pub mean: f64,
    pub se: Option<f64>,
    pub n: usize,
}

/// Mean and standard error of values (e.g. one headline metric per run).
pub fn mean_se(values: &[f64]) -> Result<MeanSe> {
    if values.is_empty() {
        return Err(empty("values"));
    }
    for (i, v) in values.iter().enumerate() {
        check_finite("values", || i.to_string(), *v)?;
    }
    let n = values.len();
    let mean = values.iter().sum::<f64>() / n as f64;
    let se = (n > 1).then(|| {
        let var = values.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / (n - 1) as f64;
        (var / n as f64).sqrt()
    });
    Ok(MeanSe { mean, se, n })
}

/// Mean over all runs x tasks (rliable `aggregate_mean`: mean over tasks of per-task means, the same thing
/// for a full matrix).
pub fn mean(m: &ScoreMatrix) -> f64 {
    m.data.iter().sum::<f64>() / m.data.len() as f64
}

fn sorted(values: &[f64]) -> Vec<f64> {
    let mut v = values.to_vec();
    v.sort_by(f64::total_cmp);
    v
}

/// Median over all runs x tasks.
pub fn median(m: &ScoreMatrix) -> f64 {
    percentile_sorted(&sorted(&m.data), 0.5)
}

/// Trimmed mean as `scipy.stats.trim_mean`: sort, drop `floor(proportion * n)` values at each end, mean of
/// the rest. `proportion` in `[0, 0.5)`.
pub fn trimmed_mean(values: &[f64], proportion: f64) -> Result<f64> {
    if values.is_empty() {
        return Err(empty("values"));
    }
    if !(0.0..0.5).contains(&proportion) {
        return Err(invalid("proportion", proportion, "must be in [0, 0.5)"));
    }
    let s = sorted(values);
    let cut = (proportion * s.len() as f64).floor() as usize;
    let kept = &s[cut..s.len() - cut];
    Ok(kept.iter().sum::<f64>() / kept.len() as f64)
}

/// Interquartile mean: the 25% trimmed mean over all runs x tasks (rliable `aggregate_iqm`).
pub fn iqm(m: &ScoreMatrix) -> f64 {
    // The matrix is non-empty and 0.25 is in range, so this cannot fail.
    trimmed_mean(&m.data, 0.25).unwrap_or(f64::NAN)
}

/// Optimality gap: mean over runs x tasks of `gamma - min(score, gamma)` (rliable `aggregate_optimality_gap`,
/// `gamma` = 1 for normalised scores).
pub fn optimality_gap(m: &ScoreMatrix, gamma: f64) -> f64 {
    m.data.iter().map(|&s| gamma - s.min(gamma)).sum::<f64>() / m.data.len() as f64
}

/// The aggregate statistics with a name, for [`aggregate_ci`].
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub enum Statistic {
    Mean,
    Median,
    Iqm,
    /// With its threshold `gamma`.
    OptimalityGap(f64),
}

impl Statistic {
    pub fn apply(self, m: &ScoreMatrix) -> f64 {
        match self {
            Statistic::Mean => mean(m),
            Statistic::Median => median(m),
            Statistic::Iqm => iqm(m),
            Statistic::OptimalityGap(g) => optimality_gap(m, g),
        }
    }
}

/// Linear-interpolation percentile of sorted values (numpy's default): rank `q (n - 1)`.
fn percentile_sorted(s: &[f64], q: f64) -> f64 {
    let rank = q * (s.len() - 1) as f64;
    let lo = rank.floor() as usize;
    let hi = rank.ceil() as usize;
    s[lo] + (s[hi] - s[lo]) * (rank - lo as f64)
}

/// SplitMix64 (Steele, Lea, Flood 2014): a small deterministic generator for the bootstrap.
#[derive(Clone, Debug)]
pub struct SplitMix64 {
    state: u64,
}

impl SplitMix64 {
    pub fn new(seed: u64) -> Self {
        SplitMix64 { state: seed }
    }

    pub fn next_u64(&mut self) -> u64 {
        self.state = self.state.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.state;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }

    /// Uniform in `0..n` (`n` > 0), by multiply-shift.
    pub fn below(&mut self, n: usize) -> usize {
        ((self.next_u64() as u128 * n as u128) >> 64) as usize
    }
}

/// Options of the stratified bootstrap.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct BootstrapOptions {
    /// Number of bootstrap resamples (default 2000, as rliable).
    pub reps: usize,
    /// Confidence level of the percentile interval (default 0.95).
    pub confidence: f64,
    /// Seed of the resampling; the same seed gives the same interval.
    pub seed: u64,
}

impl Default for BootstrapOptions {
    fn default() -> Self {
        BootstrapOptions {
            reps: 2000,
            confidence: 0.95,
            seed: 0,
        }
    }
}

impl BootstrapOptions {
    fn check(&self) -> Result<()> {
        if self.reps == 0 {
            return Err(invalid(
                "reps",
                self.reps,
                "needs at least one bootstrap resample",
            ));
        }
        if !(self.confidence > 0.0 && self.confidence < 1.0) {
            return Err(invalid("confidence", self.confidence, "must be in (0, 1)"));
        }
        Ok(())
    }
}

/// A point estimate with a percentile bootstrap confidence interval.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct Interval {
    pub point: f64,
    pub lower: f64,
    pub upper: f64,
}

/// Stratified resample: for every task independently, `runs` runs drawn with replacement (rliable's
/// `StratifiedBootstrap`).
fn resample(m: &ScoreMatrix, rng: &mut SplitMix64, out: &mut ScoreMatrix) {
    for t in 0..m.tasks {
        for r in 0..m.runs {
            let src = rng.below(m.runs);
            out.data[r * m.tasks + t] = m.data[src * m.tasks + t];
        }
    }
}

fn percentile_interval(point: f64, mut samples: Vec<f64>, confidence: f64) -> Interval {
    samples.sort_by(f64::total_cmp);
    let alpha = 1.0 - confidence;
    Interval {
        point,
        lower: percentile_sorted(&samples, alpha / 2.0),
        upper: percentile_sorted(&samples, 1.0 - alpha / 2.0),
    }
}

/// Stratified bootstrap percentile confidence interval of any statistic of a score matrix.
pub fn stratified_bootstrap_ci<F: Fn(&ScoreMatrix) -> f64>(
    m: &ScoreMatrix,
    statistic: F,
    opts: BootstrapOptions,
) -> Result<Interval> {
    opts.check()?;
    let mut rng = SplitMix64::new(opts.seed);
    let mut buf = m.clone();
    let samples = (0..opts.reps)
        .map(|_| {
            resample(m, &mut rng, &mut buf);
            statistic(&buf)
        })
        .collect();
    Ok(percentile_interval(statistic(m), samples, opts.confidence))
}

/// Stratified bootstrap confidence interval of a named aggregate.
pub fn aggregate_ci(
    m: &ScoreMatrix,
    statistic: Statistic,
    opts: BootstrapOptions,
) -> Result<Interval> {
    stratified_bootstrap_ci(m, |s| statistic.apply(s), opts)
}

fn check_same_tasks(x: &ScoreMatrix, y: &ScoreMatrix) -> Result<()> {
    if x.tasks != y.tasks {
        return Err(MetricsError::CountMismatch {
            what: "tasks of the second method's score matrix (must match the first's)".into(),
            expected: x.tasks,
            found: y.tasks,
        });
    }
    Ok(())
}

/// Probability of improvement `P(X > Y)`: per task the Mann-Whitney U statistic over `n_x n_y` pairs of runs
/// (`x > y` counts 1, a tie 1/2), averaged over tasks. Run counts may differ; task counts must match.
pub fn probability_of_improvement(x: &ScoreMatrix, y: &ScoreMatrix) -> Result<f64> {
    check_same_tasks(x, y)?;
    let mut total = 0.0;
    for t in 0..x.tasks {
        let mut u = 0.0;
        for rx in 0..x.runs {
            let a = x.get(rx, t);
            for ry in 0..y.runs {
                let b = y.get(ry, t);
                u += if a > b {
                    1.0
                } else if a == b {
                    0.5
                } else {
                    0.0
                };
            }
        }
        total += u / (x.runs * y.runs) as f64;
    }
    Ok(total / x.tasks as f64)
}

/// Probability of improvement with a stratified bootstrap interval: both methods' runs are resampled within
/// each task, independently (rliable's two-method `StratifiedIndependentBootstrap`).
pub fn probability_of_improvement_ci(
    x: &ScoreMatrix,
    y: &ScoreMatrix,
    opts: BootstrapOptions,
) -> Result<Interval> {
    opts.check()?;
    let point = probability_of_improvement(x, y)?;
    let mut rng = SplitMix64::new(opts.seed);
    let (mut bx, mut by) = (x.clone(), y.clone());
    let mut samples = Vec::with_capacity(opts.reps);
    for _ in 0..opts.reps {
        resample(x, &mut rng, &mut bx);
        resample(y, &mut rng, &mut by);
        samples.push(probability_of_improvement(&bx, &by)?);
    }
    Ok(percentile_interval(point, samples, opts.confidence))
}

/// Which comparison a performance profile counts.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize)]
pub enum ProfileCompare {
    /// `score > tau` (rliable; default).
    #[default]
    Greater,
    /// `score >= tau` (the paper's Meta-World figure: "greater than or equal to").
    GreaterOrEqual,
}

/// Run-score performance profile: for each `tau`, the fraction of run x task scores above it.
pub fn performance_profile(
    m: &ScoreMatrix,
    taus: &[f64],
    compare: ProfileCompare,
) -> Result<Vec<f64>> {
    if taus.is_empty() {
        return Err(empty("tau grid"));
    }
    for (i, t) in taus.iter().enumerate() {
        if t.is_nan() {
            return Err(MetricsError::NonFinite {
                what: "tau grid".into(),
                index: i.to_string(),
                value: *t,
            });
        }
    }
    let n = m.data.len() as f64;
    Ok(taus
        .iter()
        .map(|&tau| {
            let c = m
                .data
                .iter()
                .filter(|&&s| match compare {
                    ProfileCompare::Greater => s > tau,
                    ProfileCompare::GreaterOrEqual => s >= tau,
                })
                .count();
            c as f64 / n
        })
        .collect())
}

/// A performance profile with a stratified bootstrap band (rliable's `create_performance_profile` with
/// `reps`): per `tau`, the point of [`performance_profile`] and the percentile interval over resamples of the
/// runs within each task, every `tau` from the same resamples.
pub fn performance_profile_ci(
    m: &ScoreMatrix,
    taus: &[f64],
    compare: ProfileCompare,
    opts: BootstrapOptions,
) -> Result<Vec<Interval>> {
    opts.check()?;
    let point = performance_profile(m, taus, compare)?;
    let mut rng = SplitMix64::new(opts.seed);
    let mut buf = m.clone();
    let mut samples = vec![Vec::with_capacity(opts.reps); taus.len()];
    for _ in 0..opts.reps {
        resample(m, &mut rng, &mut buf);
        for (s, v) in samples.iter_mut().zip(performance_profile(&buf, taus, compare)?) {
            s.push(v);
        }
    }
    Ok(point
        .into_iter()
        .zip(samples)
        .map(|(p, s)| percentile_interval(p, s, opts.confidence))
        .collect())
}

/// `n` evenly spaced values from `lo` to `hi` inclusive (`numpy.linspace`), for a tau grid.
pub fn linspace(lo: f64, hi: f64, n: usize) -> Vec<f64> {
    match n {
        0 => vec![],
        1 => vec![lo],
        _ => (0..n)
            .map(|i| lo + (hi - lo) * i as f64 / (n - 1) as f64)
            .collect(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn close(a: f64, b: f64) -> bool {
        (a - b).abs() < 1e-12
    }

    #[test]
    fn mean_and_standard_error_by_hand() {
        // [2, 4, 6, 8]: mean 5; sample var (9+1+1+9)/3 = 20/3; se = sqrt(20/3 / 4) = sqrt(5/3).
        let m = mean_se(&[2.0, 4.0, 6.0, 8.0]).unwrap();
        assert!(close(m.mean, 5.0));
        assert!(close(m.se.unwrap(), (5.0f64 / 3.0).sqrt()));
        assert_eq!(mean_se(&[3.0]).unwrap().se, None);
        assert!(mean_se(&[]).is_err());
    }

    #[test]
    fn iqm_by_definition() {
        // 2 runs x 4 tasks = 8 scores {1, 2, 3, 4, 5, 6, 7, 100}: cut floor(0.25*8) = 2 from each end ->
        // {3, 4, 5, 6}, IQM 4.5. Mean (28 + 100)/8 = 16; median (4+5)/2 = 4.5.
        let m = ScoreMatrix::new(&[vec![7.0, 1.0, 100.0, 3.0], vec![2.0, 6.0, 4.0, 5.0]]).unwrap();
        assert!(close(iqm(&m), 4.5));
        assert!(close(mean(&m), 16.0));
        assert!(close(median(&m), 4.5));
        // 5 scores {1..5}: floor(1.25) = 1 cut each end -> {2, 3, 4}, mean 3 (scipy.stats.trim_mean).
        assert!(close(
            trimmed_mean(&[5.0, 1.0, 4.0, 2.0, 3.0], 0.25).unwrap(),
            3.0
        ));
        // 3 scores: floor(0.75) = 0, nothing cut: plain mean.
        assert!(close(trimmed_mean(&[0.0, 0.0, 9.0], 0.25).unwrap(), 3.0));
        assert!(trimmed_mean(&[1.0], 0.5).is_err());
    }

    #[test]
    fn optimality_gap_by_hand() {
        // gamma 1: [0.5, 1.2, 0.0, 0.9] -> gaps [0.5, 0, 1, 0.1], mean 0.4.
        let m = ScoreMatrix::new(&[vec![0.5, 1.2], vec![0.0, 0.9]]).unwrap();
        assert!(close(optimality_gap(&m, 1.0), 0.4));
    }

    #[test]
    fn probability_of_improvement_with_ties() {
        // Task 0: X {1, 2, 3}, Y {2, 2}. Pairs: 1 vs 2,2 -> 0,0; 2 vs 2,2 -> ties 0.5,0.5; 3 vs 2,2 -> 1,1.
        // U = 3, P = 3/6 = 0.5. Task 1: X {5, 5, 5}, Y {0, 5}: per x, beats 0 (1) and ties 5 (0.5) ->
        // U = 4.5, P = 4.5/6 = 0.75. Average (0.5 + 0.75)/2 = 0.625; P(Y > X) = 1 - 0.625 = 0.375 (U_xy + U_yx = n_x n_y).
        let x = ScoreMatrix::new(&[vec![1.0, 5.0], vec![2.0, 5.0], vec![3.0, 5.0]]).unwrap();
        let y = ScoreMatrix::new(&[vec![2.0, 0.0], vec![2.0, 5.0]]).unwrap();
        assert!(close(probability_of_improvement(&x, &y).unwrap(), 0.625));
        assert!(close(probability_of_improvement(&y, &x).unwrap(), 0.375));
        assert!(close(probability_of_improvement(&x, &x).unwrap(), 0.5));
        let ci = probability_of_improvement_ci(
            &x,
            &y,
            BootstrapOptions {
                reps: 500,
                ..Default::default()
            },
        )
        .unwrap();
        assert!(ci.lower <= ci.point && ci.point <= ci.upper, "{ci:?}");
        assert!(ci.lower >= 0.0 && ci.upper <= 1.0);
        let one_task = ScoreMatrix::single_task(&[1.0]).unwrap();
        assert!(matches!(
            probability_of_improvement(&x, &one_task),
            Err(MetricsError::CountMismatch {
                expected: 2,
                found: 1,
                ..
            })
        ));
    }

    #[test]
    fn performance_profile_by_hand() {
        // Scores {0, 0.2, 0.5, 0.5, 1.0, 1.0} (3 runs x 2 tasks). tau 0: > -> 5/6, >= -> 6/6;
        // tau 0.5: > -> 2/6, >= -> 4/6; tau 1: > -> 0, >= -> 2/6.
        let m = ScoreMatrix::new(&[vec![0.0, 1.0], vec![0.2, 0.5], vec![0.5, 1.0]]).unwrap();
        let taus = linspace(0.0, 1.0, 3);
        assert_eq!(taus, vec![0.0, 0.5, 1.0]);
        let g = performance_profile(&m, &taus, ProfileCompare::Greater).unwrap();
        let ge = performance_profile(&m, &taus, ProfileCompare::GreaterOrEqual).unwrap();
        for (a, b) in g.iter().zip([5.0 / 6.0, 2.0 / 6.0, 0.0]) {
            assert!(close(*a, b), "{g:?}");
        }
        for (a, b) in ge.iter().zip([1.0, 4.0 / 6.0, 2.0 / 6.0]) {
            assert!(close(*a, b), "{ge:?}");
        }
        assert!(performance_profile(&m, &[], ProfileCompare::Greater).is_err());
    }

    /// Pseudo-random scores in [0, 1) from a seed.
    fn scores(runs: usize, tasks: usize, seed: u64) -> ScoreMatrix {
        let mut rng = SplitMix64::new(seed);
        let rows: Vec<Vec<f64>> = (0..runs)
            .map(|_| {
                (0..tasks)
                    .map(|_| (rng.next_u64() >> 11) as f64 / (1u64 << 53) as f64)
                    .collect()
            })
            .collect();
        ScoreMatrix::new(&rows).unwrap()
    }

    #[test]
    fn profile_band_holds_the_profile_and_is_one_run_wide_where_runs_agree() {
        let m = scores(5, 3, 7);
        let taus = linspace(0.0, 1.0, 11);
        let band = performance_profile_ci(&m, &taus, ProfileCompare::Greater, BootstrapOptions::default()).unwrap();
        let point = performance_profile(&m, &taus, ProfileCompare::Greater).unwrap();
        for (b, p) in band.iter().zip(&point) {
            assert_eq!(b.point, *p);
            assert!(b.lower <= b.point + 1e-12 && b.point <= b.upper + 1e-12 && b.lower >= 0.0 && b.upper <= 1.0, "{b:?}");
        }
        assert_eq!(band, performance_profile_ci(&m, &taus, ProfileCompare::Greater, BootstrapOptions::default()).unwrap());
        // Every run the same: no resample changes the profile.
        let same = ScoreMatrix::new(&[vec![0.2, 0.8], vec![0.2, 0.8]]).unwrap();
        for b in performance_profile_ci(&same, &taus, ProfileCompare::Greater, BootstrapOptions::default()).unwrap() {
            assert_eq!((b.lower, b.upper), (b.point, b.point));
        }
    }

    #[test]
    fn bootstrap_ci_contains_point_shrinks_and_is_deterministic() {
        let opts = BootstrapOptions::default();
        let small = scores(5, 3, 1);
        let large = scores(80, 3, 2);
        for stat in [
            Statistic::Mean,
            Statistic::Iqm,
            Statistic::Median,
            Statistic::OptimalityGap(1.0),
        ] {
            let a = aggregate_ci(&small, stat, opts).unwrap();
            let b = aggregate_ci(&large, stat, opts).unwrap();
            assert!(a.lower <= a.point && a.point <= a.upper, "{stat:?} {a:?}");
            assert!(b.lower <= b.point && b.point <= b.upper, "{stat:?} {b:?}");
            assert!(
                b.upper - b.lower < 0.6 * (a.upper - a.lower),
                "{stat:?}: {a:?} vs {b:?}"
            );
            assert_eq!(a, aggregate_ci(&small, stat, opts).unwrap());
        }
        let other_seed = aggregate_ci(
            &small,
            Statistic::Mean,
            BootstrapOptions { seed: 7, ..opts },
        )
        .unwrap();
        assert_ne!(
            other_seed,
            aggregate_ci(&small, Statistic::Mean, opts).unwrap()
        );
        // Uniform [0, 1) mean: with 240 scores the 95% interval is about +-1.96 * 0.289 / sqrt(240) = +-0.037.
        let b = aggregate_ci(&large, Statistic::Mean, opts).unwrap();
        assert!(
            (b.upper - b.lower) > 0.04 && (b.upper - b.lower) < 0.11,
            "{b:?}"
        );
        // A higher confidence gives a wider interval.
        let wide = aggregate_ci(
            &small,
            Statistic::Mean,
            BootstrapOptions {
                confidence: 0.99,
                ..opts
            },
        )
        .unwrap();
        let base = aggregate_ci(&small, Statistic::Mean, opts).unwrap();
        assert!(wide.upper - wide.lower >= base.upper - base.lower);
    }

    #[test]
    fn bootstrap_is_stratified_by_task() {
        // Task 0 always 0, task 1 always 1 across runs: a stratified resample keeps one of each per run, so
        // every resampled mean is exactly 0.5 (an unstratified one would vary).
        let m = ScoreMatrix::new(&[vec![0.0, 1.0], vec![0.0, 1.0], vec![0.0, 1.0]]).unwrap();
        let ci = aggregate_ci(
            &m,
            Statistic::Mean,
            BootstrapOptions {
                reps: 200,
                ..Default::default()
            },
        )
        .unwrap();
        assert_eq!(
            ci,
            Interval {
                point: 0.5,
                lower: 0.5,
                upper: 0.5
            }
        );
    }

    #[test]
    fn bad_options_and_input_are_errors() {
        let m = scores(3, 2, 0);
        assert!(aggregate_ci(
            &m,
            Statistic::Mean,
            BootstrapOptions {
                reps: 0,
                ..Default::default()
            }
        )
        .is_err());
        assert!(aggregate_ci(
            &m,
            Statistic::Mean,
            BootstrapOptions {
                confidence: 1.0,
                ..Default::default()
            }
        )
        .is_err());
        assert!(matches!(
            ScoreMatrix::new(&[]),
            Err(MetricsError::Empty { .. })
        ));
        assert!(matches!(
            ScoreMatrix::new(&[vec![]]),
            Err(MetricsError::Empty { .. })
        ));
        assert!(matches!(
            ScoreMatrix::new(&[vec![1.0, 2.0], vec![1.0]]),
            Err(MetricsError::Ragged { row: 1, .. })
        ));
        assert!(matches!(
            ScoreMatrix::new(&[vec![f64::INFINITY]]),
            Err(MetricsError::NonFinite { .. })
        ));
    }

    #[test]
    fn bootstrap_matches_numpy() {
        // Cross-check: the same SplitMix64 resampling written in Python, with numpy's mean, a sorted-slice
        // trim_mean and np.percentile(samples, [5, 95]) (script in README.md, "Cross-check"): seed 42,
        // 1000 reps, 90%.
        let x = ScoreMatrix::new(&[
            vec![0.1, 0.9, 0.3],
            vec![0.4, 0.2, 0.8],
            vec![0.7, 0.6, 0.05],
            vec![0.35, 0.55, 0.95],
        ])
        .unwrap();
        let opts = BootstrapOptions {
            reps: 1000,
            confidence: 0.90,
            seed: 42,
        };
        let m = aggregate_ci(&x, Statistic::Mean, opts).unwrap();
        let i = aggregate_ci(&x, Statistic::Iqm, opts).unwrap();
        let near = |a: f64, b: f64| (a - b).abs() < 1e-12;
        assert!(
            near(m.point, 0.49166666666666664)
                && near(m.lower, 0.35833333333333334)
                && near(m.upper, 0.6208333333333333),
            "{m:?}"
        );
        assert!(
            near(i.point, 0.4833333333333332)
                && near(i.lower, 0.3)
                && near(i.upper, 0.6749999999999999),
            "{i:?}"
        );
    }

    #[test]
    fn splitmix_reference_values() {
        // First outputs of SplitMix64 seeded with 0 (reference implementation by Vigna).
        let mut r = SplitMix64::new(0);
        assert_eq!(r.next_u64(), 0xE220_A839_7B1D_CDAF);
        assert_eq!(r.next_u64(), 0x6E78_9E6A_A1B9_65F4);
        let mut r = SplitMix64::new(3);
        assert!((0..1000).all(|_| r.below(7) < 7));
    }
}
