//! Adaptive meta warm-up: which learner starts a new task (paper section 3.1.2, equation 7).
//!
//! Three candidates are evaluated in the new task: the preceding fast learner (finetune), the preceding
//! meta learner, and a fresh learner (reset). The one-vs-all test asks whether the meta learner is better
//! than the best of the other two (`H0: V_meta <= max(V_fast, V_reset)`); when that cannot be said, the fast
//! learner is kept only if it beats the fresh one, else the learner is reset. The composite null is
//! rejected only when meta beats each of the others (an intersection-union test), so its p-value is the
//! largest of the two pairwise one-sided p-values.
//!
//! Rules: [`Rule::Ranking`] compares empirical means (the paper's default, p-values still reported);
//! [`Rule::Welch`] a one-sided Welch t-test; [`Rule::Bootstrap`] a one-sided bootstrap test of the mean
//! difference. A candidate with no finished episode cannot be chosen (its mean is undefined; the paper's
//! code scores it -1000). Ties go to the more conservative choice: reset before fast before meta.

use serde::{Deserialize, Serialize};

use crate::rng::Rng;

/// The candidates of the warm-up.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Choice {
    /// Keep training the preceding fast learner (finetune).
    Fast,
    /// Warm up from the meta learner (BC regularisation for value-based learners, actor copy for
    /// policy-based ones).
    Meta,
    /// A fresh learner and optimiser.
    Reset,
}

impl Choice {
    pub fn as_str(self) -> &'static str {
        match self {
            Choice::Fast => "fast",
            Choice::Meta => "meta",
            Choice::Reset => "reset",
        }
    }
}

/// How the returns of the candidates are compared.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(tag = "rule", rename_all = "lowercase")]
pub enum Rule {
    /// Empirical means.
    Ranking,
    /// One-sided Welch t-test at level `alpha`.
    Welch { alpha: f64 },
    /// One-sided bootstrap test of the mean difference at level `alpha`, `resamples` resamples.
    Bootstrap { alpha: f64, resamples: usize, seed: u64 },
}

/// What the warm-up decided, and why: recorded in the run directory.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Decision {
    pub choice: Choice,
    pub rule: Rule,
    /// Mean return of each candidate (None: no finished episode, or not a candidate).
    pub mean_fast: Option<f64>,
    pub mean_meta: Option<f64>,
    pub mean_reset: Option<f64>,
    pub episodes_fast: usize,
    pub episodes_meta: usize,
    pub episodes_reset: usize,
    /// p-value of the one-vs-all test against `H0: V_meta <= max(V_fast, V_reset)`.
    pub p_meta: Option<f64>,
    /// p-value of the one-sided test against `H0: V_fast <= V_reset`.
    pub p_fast: Option<f64>,
    pub reason: String,
}

fn mean(x: &[f64]) -> Option<f64> {
    (!x.is_empty()).then(|| x.iter().sum::<f64>() / x.len() as f64)
}

fn variance(x: &[f64]) -> f64 {
    let m = mean(x).unwrap_or(0.0);
    x.iter().map(|v| (v - m).powi(2)).sum::<f64>() / (x.len() as f64 - 1.0)
}

/// One-sided Welch t-test of `H0: mean(a) <= mean(b)`; the p-value. Needs 2 values on each side (else 1).
/// With zero variance on both sides the difference of means is exact: p is 0 when `a` is larger, else 1.
pub fn welch_p(a: &[f64], b: &[f64]) -> f64 {
    if a.len() < 2 || b.len() < 2 {
        return 1.0;
    }
    let (na, nb) = (a.len() as f64, b.len() as f64);
    let (va, vb) = (variance(a) / na, variance(b) / nb);
    let diff = mean(a).unwrap() - mean(b).unwrap();
    let se2 = va + vb;
    if se2 == 0.0 {
        return if diff > 0.0 { 0.0 } else { 1.0 };
    }
    let t = diff / se2.sqrt();
    let df = se2 * se2 / (va * va / (na - 1.0) + vb * vb / (nb - 1.0));
    1.0 - student_t_cdf(t, df)
}

/// One-sided bootstrap test of `H0: mean(a) <= mean(b)`: the share of resamples (each side resampled with
/// replacement) whose mean difference is not positive. Needs 1 value on each side (else 1).
pub fn bootstrap_p(a: &[f64], b: &[f64], resamples: usize, seed: u64) -> f64 {
    if a.is_empty() || b.is_empty() || resamples == 0 {
        return 1.0;
    }
    let mut rng = Rng::new(seed);
    let resampled_mean = |x: &[f64], rng: &mut Rng| {
        (0..x.len()).map(|_| x[rng.below(x.len() as u64) as usize]).sum::<f64>() / x.len() as f64
    };
    let not_better = (0..resamples).filter(|_| resampled_mean(a, &mut rng) - resampled_mean(b, &mut rng) <= 0.0).count();
    not_better as f64 / resamples as f64
}

/// The CDF of Student's t distribution with `df` degrees of freedom (through the regularised incomplete
/// beta function: `P(T <= t) = 1 - I_x(df/2, 1/2) / 2` for `t > 0`, `x = df / (df + t^2)`).
pub fn student_t_cdf(t: f64, df: f64) -> f64 {
    let x = df / (df + t * t);
    let tail = 0.5 * incomplete_beta(0.5 * df, 0.5, x);
    if t > 0.0 {
        1.0 - tail
    } else {
        tail
    }
}

/// The regularised incomplete beta function `I_x(a, b)` by its continued fraction (modified Lentz),
/// using the symmetry `I_x(a, b) = 1 - I_{1-x}(b, a)` where the fraction converges slowly.
pub fn incomplete_beta(a: f64, b: f64, x: f64) -> f64 {
    if x <= 0.0 {
        return 0.0;
    }
    if x >= 1.0 {
        return 1.0;
    }
    let ln_front = ln_gamma(a + b) - ln_gamma(a) - ln_gamma(b) + a * x.ln() + b * (1.0 - x).ln();
    if x < (a + 1.0) / (a + b + 2.0) {
        ln_front.exp() * beta_fraction(a, b, x) / a
    } else {
        1.0 - ln_front.exp() * beta_fraction(b, a, 1.0 - x) / b
    }
}

fn beta_fraction(a: f64, b: f64, x: f64) -> f64 {
    const TINY: f64 = 1e-300;
    let mut c = 1.0;
    let mut d = 1.0 - (a + b) * x / (a + 1.0);
    d = if d.abs() < TINY { TINY } else { d };
    d = 1.0 / d;
    let mut h = d;
    for m in 1..300 {
        let m = m as f64;
        for numerator in [
            m * (b - m) * x / ((a + 2.0 * m - 1.0) * (a + 2.0 * m)),
            -(a + m) * (a + b + m) * x / ((a + 2.0 * m) * (a + 2.0 * m + 1.0)),
        ] {
            d = 1.0 + numerator * d;
            d = if d.abs() < TINY { TINY } else { d };
            c = 1.0 + numerator / c;
            c = if c.abs() < TINY { TINY } else { c };
            d = 1.0 / d;
            h *= d * c;
        }
        if (d * c - 1.0).abs() < 1e-15 {
            break;
        }
    }
    h
}

/// `ln Gamma(x)` for `x > 0` (Lanczos, g = 7, 9 terms; about 15 digits).
pub fn ln_gamma(x: f64) -> f64 {
    const G: [f64; 9] = [
        0.999_999_999_999_809_9,
        676.520_368_121_885_1,
        -1_259.139_216_722_402_8,
        771.323_428_777_653_1,
        -176.615_029_162_140_6,
        12.507_343_278_686_905,
        -0.138_571_095_265_720_12,
        9.984_369_578_019_572e-6,
        1.505_632_735_149_311_6e-7,
    ];
    if x < 0.5 {
        // Reflection.
        let pi = std::f64::consts::PI;
        return (pi / (pi * x).sin()).ln() - ln_gamma(1.0 - x);
    }
    let x = x - 1.0;
    let mut sum = G[0];
    for (i, g) in G.iter().enumerate().skip(1) {
        sum += g / (x + i as f64);
    }
    let t = x + 7.5;
    0.5 * (2.0 * std::f64::consts::PI).ln() + (x + 0.5) * t.ln() - t + sum.ln()
}

/// The one-sided p-value of `H0: mean(a) <= mean(b)` under a rule (`Ranking` reports Welch's).
fn p_value(rule: Rule, a: &[f64], b: &[f64]) -> f64 {
    match rule {
        Rule::Ranking | Rule::Welch { .. } => welch_p(a, b),
        Rule::Bootstrap { resamples, seed, .. } => bootstrap_p(a, b, resamples, seed),
    }
}

/// Whether `a` beats `b` under the rule.
fn beats(rule: Rule, a: &[f64], b: &[f64]) -> bool {
    let (Some(ma), Some(mb)) = (mean(a), mean(b)) else {
        // A candidate with no finished episode never wins, and loses to any that has one.
        return !a.is_empty() && b.is_empty();
    };
    match rule {
        Rule::Ranking => ma > mb,
        Rule::Welch { alpha } | Rule::Bootstrap { alpha, .. } => ma > mb && p_value(rule, a, b) < alpha,
    }
}

/// Decides the warm-up from the episode returns of each candidate in the new task. `fast` is None when the
/// previous fast learner is not a candidate (the authors' Meta-World warm-up plays meta and fresh only),
/// `meta` None before a meta learner exists (the first task switch of a run whose meta learner starts after
/// task 1); a candidate that did not play can neither win nor be beaten.
pub fn decide(rule: Rule, fast: Option<&[f64]>, meta: Option<&[f64]>, reset: &[f64]) -> Decision {
    let none: &[f64] = &[];
    let (f, m) = (fast.unwrap_or(none), meta.unwrap_or(none));
    let p_meta = meta.map(|m| fast.map_or(0.0, |f| p_value(rule, m, f)).max(p_value(rule, m, reset)));
    let p_fast = fast.map(|f| p_value(rule, f, reset));
    let meta_wins = meta.is_some() && fast.is_none_or(|f| beats(rule, m, f)) && beats(rule, m, reset);
    let (choice, reason) = match (meta_wins, fast) {
        (true, Some(_)) => (Choice::Meta, "meta beats both fast and reset".to_string()),
        (true, None) => (Choice::Meta, "meta beats reset".to_string()),
        (false, Some(f)) if beats(rule, f, reset) => {
            (Choice::Fast, if meta.is_some() { "meta does not beat both; fast beats reset" } else { "fast beats reset (no meta learner)" }.to_string())
        }
        (false, Some(_)) => (Choice::Reset, "neither meta nor fast beats reset".to_string()),
        (false, None) => (Choice::Reset, "meta does not beat reset".to_string()),
    };
    let enough = |x: &[f64]| match rule {
        Rule::Welch { .. } => x.len() >= 2,
        _ => !x.is_empty(),
    };
    let short: Vec<&str> = fast
        .map(|f| ("fast", f))
        .into_iter()
        .chain([("reset", reset)])
        .chain(meta.map(|m| ("meta", m)))
        .filter(|(_, x)| !enough(x))
        .map(|(n, _)| n)
        .collect();
    let reason = if short.is_empty() { reason } else { format!("{reason} (too few finished episodes: {})", short.join(", ")) };
    let reason = if fast.is_none() { format!("{reason}; the previous fast learner is not a candidate") } else { reason };
    Decision {
        choice,
        rule,
        mean_fast: mean(f),
        mean_meta: meta.and_then(mean),
        mean_reset: mean(reset),
        episodes_fast: f.len(),
        episodes_meta: m.len(),
        episodes_reset: reset.len(),
        p_meta,
        p_fast,
        reason,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn close(a: f64, b: f64, tol: f64) -> bool {
        (a - b).abs() <= tol
    }

    #[test]
    fn special_functions_match_known_values() {
        // ln Gamma(5) = ln 24, ln Gamma(0.5) = ln sqrt(pi).
        assert!(close(ln_gamma(5.0), 24f64.ln(), 1e-12));
        assert!(close(ln_gamma(0.5), std::f64::consts::PI.sqrt().ln(), 1e-12));
        // I_x(1, 1) = x; I_x(2, 1) = x^2.
        assert!(close(incomplete_beta(1.0, 1.0, 0.3), 0.3, 1e-12));
        assert!(close(incomplete_beta(2.0, 1.0, 0.3), 0.09, 1e-12));
        // Student t: df = 1 is Cauchy, CDF(1) = 0.75; df = 2: CDF(t) = 1/2 + t / (2 sqrt(2 + t^2)).
        assert!(close(student_t_cdf(1.0, 1.0), 0.75, 1e-10));
        assert!(close(student_t_cdf(-1.0, 1.0), 0.25, 1e-10));
        let t: f64 = 1.5;
        assert!(close(student_t_cdf(t, 2.0), 0.5 + t / (2.0 * (2.0 + t * t).sqrt()), 1e-10));
        // Tables: t_{0.95, 10} = 1.812461.
        assert!(close(student_t_cdf(1.812_461, 10.0), 0.95, 1e-6));
    }

    #[test]
    fn welch_p_hand_computed() {
        // a: mean 3, var 1 (n 3); b: mean 1, var 1 (n 3): t = 2 / sqrt(2/3) = 2.449490, df = 4.
        let a = [2.0, 3.0, 4.0];
        let b = [0.0, 1.0, 2.0];
        let t = 2.0 / (2.0f64 / 3.0).sqrt();
        let want = 1.0 - student_t_cdf(t, 4.0);
        assert!(close(welch_p(&a, &b), want, 1e-12));
        // scipy.stats.ttest_ind(a, b, equal_var=False, alternative="greater").pvalue = 0.035241
        assert!(close(welch_p(&a, &b), 0.035_241, 1e-5), "{}", welch_p(&a, &b));
        assert!(close(welch_p(&b, &a), 1.0 - 0.035_241, 1e-5));
        assert_eq!(welch_p(&[1.0], &b), 1.0, "one value is too few");
        assert_eq!(welch_p(&[2.0, 2.0], &[1.0, 1.0]), 0.0, "exact difference");
    }

    #[test]
    fn clear_winner_is_chosen_by_every_rule() {
        let meta = [10.0, 11.0, 9.5, 10.5, 10.2, 9.8];
        let fast = [2.0, 3.0, 2.5, 1.5, 2.2, 2.8];
        let reset = [0.0, 0.5, 0.2, 0.1, 0.3, 0.4];
        for rule in [Rule::Ranking, Rule::Welch { alpha: 0.05 }, Rule::Bootstrap { alpha: 0.05, resamples: 2000, seed: 1 }] {
            let d = decide(rule, Some(&fast), Some(&meta), &reset);
            assert_eq!(d.choice, Choice::Meta, "{rule:?}: {d:?}");
            assert!(d.p_meta.unwrap() < 0.01, "{d:?}");
            // Without meta, fast beats reset.
            assert_eq!(decide(rule, Some(&fast), None, &reset).choice, Choice::Fast);
            // Fast the best.
            assert_eq!(decide(rule, Some(&meta), Some(&fast), &reset).choice, Choice::Fast);
            // Reset the best.
            assert_eq!(decide(rule, Some(&reset), Some(&fast), &meta).choice, Choice::Reset);
        }
    }

    #[test]
    fn ties_and_noise_are_conservative() {
        // Exact tie: nobody beats anybody; reset.
        let x = [1.0, 2.0, 3.0];
        let d = decide(Rule::Ranking, Some(&x), Some(&x), &x);
        assert_eq!(d.choice, Choice::Reset, "{d:?}");
        // Meta slightly ahead in the mean but within the noise: ranking takes it, the tests do not.
        let meta = [0.0, 5.0, 1.0, 4.0];
        let fast = [1.0, 3.0, 2.0, 3.5];
        let reset = [0.0, 0.0, 1.0, 0.0];
        assert_eq!(decide(Rule::Ranking, Some(&fast), Some(&meta), &reset).choice, Choice::Meta);
        let welch = decide(Rule::Welch { alpha: 0.05 }, Some(&fast), Some(&meta), &reset);
        assert_eq!(welch.choice, Choice::Fast, "{welch:?}");
        assert!(welch.p_meta.unwrap() > 0.05 && welch.p_fast.unwrap() < 0.05, "{welch:?}");
        let boot = decide(Rule::Bootstrap { alpha: 0.05, resamples: 4000, seed: 3 }, Some(&fast), Some(&meta), &reset);
        assert_eq!(boot.choice, Choice::Fast, "{boot:?}");
    }

    #[test]
    fn too_few_episodes() {
        // Meta finished no episode: it cannot win, whatever the others did.
        let d = decide(Rule::Ranking, Some(&[-5.0]), Some(&[]), &[-9.0]);
        assert_eq!(d.choice, Choice::Fast, "{d:?}");
        assert_eq!(d.mean_meta, None);
        assert!(d.reason.contains("too few finished episodes: meta"), "{}", d.reason);
        // One episode each: the t-test cannot reject, so reset even though fast's one return is higher.
        let d = decide(Rule::Welch { alpha: 0.05 }, Some(&[5.0]), Some(&[4.0]), &[1.0]);
        assert_eq!(d.choice, Choice::Reset, "{d:?}");
        assert!(d.reason.contains("fast, reset, meta"), "{}", d.reason);
        // Nobody finished: reset.
        assert_eq!(decide(Rule::Ranking, Some(&[]), Some(&[]), &[]).choice, Choice::Reset);
        // Only reset finished: reset.
        assert_eq!(decide(Rule::Ranking, Some(&[]), Some(&[]), &[0.0]).choice, Choice::Reset);
    }

    /// Without the previous fast learner among the candidates (SAC's warm-up in the authors' code) meta
    /// faces reset alone, and the fast learner is neither chosen nor short of episodes.
    #[test]
    fn meta_against_reset_alone() {
        let (meta, reset) = ([3.0, 4.0, 5.0], [1.0, 2.0, 3.0]);
        let d = decide(Rule::Ranking, None, Some(&meta), &reset);
        assert_eq!((d.choice, d.mean_fast, d.episodes_fast, d.p_fast), (Choice::Meta, None, 0, None));
        assert_eq!(d.p_meta, Some(welch_p(&meta, &reset)));
        assert_eq!(d.reason, "meta beats reset; the previous fast learner is not a candidate");
        let d = decide(Rule::Ranking, None, Some(&reset), &meta);
        assert_eq!(d.choice, Choice::Reset);
        assert!(!d.reason.contains("too few") && d.reason.starts_with("meta does not beat reset"), "{}", d.reason);
        assert_eq!(decide(Rule::Ranking, None, None, &reset).choice, Choice::Reset);
    }
}
