//! Axes with nice ticks ([`Axis::nice`], [`Axis::integer`]) and their coordinate for plotters ([`Ticked`]),
//! so that every figure shows the ticks chosen here, not plotters' own.

use plotters::coord::ranged1d::{KeyPointHint, NoDefaultFormatting, Ranged, ValueFormatter};
use serde::Serialize;

/// One axis of a chart: the range it shows and its ticks, every one a multiple of a "nice" step (1, 2
/// or 5 times a power of ten) inside that range, with labels formatted alike (see [`Axis::nice`]).
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Axis {
    /// The ends of the axis (data values); the data lies between them.
    pub lo: f64,
    pub hi: f64,
    /// The distance between ticks.
    pub step: f64,
    /// The tick values, increasing, all in `lo..=hi`.
    pub ticks: Vec<f64>,
    /// A label per tick: the same number of decimals on all of them (those of the step), and thousands
    /// as `k` (millions as `M`) only where every label is a whole thousand (million) and the largest is
    /// at least 10 000 (1 000 000).
    pub labels: Vec<String>,
}

/// How far past the (padded) data an end of an [`Axis`] may move to reach a whole step, as a share of
/// the padded range: a little, so `100..12 000` shows `0..12k`, but not so far that the data shrinks.
const SNAP: f64 = 0.1;

impl Axis {
    /// A nice axis for data in `[lo, hi]`, padded by `pad` times its width on each side: the step is
    /// the one of 1, 2 or 5 times a power of ten that puts closest to 5 ticks on the axis, 4 to 7 (8,
    /// or else 3, for the few ranges where no such step gives 4 to 7). Each end moves out to the next
    /// whole step when that is near (at most a tenth of the range further, and not past 7 ticks), so
    /// the axis often ends on a labelled tick; otherwise it stays at the padded data and the ticks lie
    /// inside. A range of zero width (`[3, 3]`) is widened to one unit of its magnitude each side
    /// (`[2, 4]`, `[-1, 1]` around 0); non-finite ends give `[0, 1]`.
    pub fn nice(lo: f64, hi: f64, pad: f64) -> Axis {
        let (mut lo, mut hi) = if lo.is_finite() && hi.is_finite() { (lo.min(hi), lo.max(hi)) } else { (0.0, 1.0) };
        let mut pad = if pad.is_finite() { pad.max(0.0) } else { 0.0 };
        if hi - lo <= 1e-12 * lo.abs().max(hi.abs()) {
            let v = (lo + hi) / 2.0;
            let unit = if v == 0.0 { 1.0 } else { 10f64.powi(v.abs().log10().floor() as i32) };
            (lo, hi, pad) = (v - unit, v + unit, 0.0);
        }
        let span = hi - lo;
        let (plo, phi) = (lo - pad * span, hi + pad * span);
        let pspan = phi - plo;
        let top = pspan.log10().floor() as i32;
        let mut best: Option<(f64, Axis, i32)> = None;
        // The range is 1 to 10 times 10^top: steps of 10^(top-1) to 5 * 10^top cover 4 to 7 ticks.
        for exp in top - 1..=top {
            for mult in [1i64, 2, 5] {
                let axis = Axis::with_step(plo, phi, mult, exp);
                let n = axis.ticks.len() as f64;
                // Outside 4..=7 (where no step fits): 8 ticks rather than 3, 3 rather than 9.
                let score = if n < 4.0 { 10.0 * (4.0 - n) } else if n > 7.0 { 5.0 * (n - 7.0) } else { 0.0 } + (n - 5.0).abs();
                if !matches!(&best, Some((b, _, _)) if *b <= score) {
                    best = Some((score, axis, exp));
                }
            }
        }
        let (_, mut axis, exp) = best.expect("candidate steps");
        axis.labels = labels(&axis.ticks, exp);
        axis
    }

    /// The axis over `[lo, hi]` with step `mult * 10^exp`, its ends moved to whole steps when near
    /// (without labels).
    fn with_step(lo: f64, hi: f64, mult: i64, exp: i32) -> Axis {
        let span = hi - lo;
        // Multiples as `i * mult` units of 10^exp, divided rather than multiplied for negative powers
        // so that 0.1-steps come out as the decimals they are.
        let scale = 10f64.powi(exp.abs());
        let value = |i: i64| if exp < 0 { (i * mult) as f64 / scale } else { (i * mult) as f64 * scale };
        let step = value(1);
        let tol = 1e-9;
        let (below, above) = ((lo / step + tol).floor() as i64, (hi / step - tol).ceil() as i64);
        let (first, last) = ((lo / step - tol).ceil() as i64, (hi / step + tol).floor() as i64);
        let (gap_lo, gap_hi) = (lo - value(below), value(above) - hi);
        // Snap the nearer end first, and neither if that makes more than 7 ticks.
        let (mut a, mut b, mut n) = (lo, hi, last - first + 1);
        for lower in if gap_lo <= gap_hi { [true, false] } else { [false, true] } {
            let (gap, new) = if lower { (gap_lo, value(below)) } else { (gap_hi, value(above)) };
            if gap <= SNAP * span && (gap <= tol * step || n < 7) {
                if lower {
                    a = new.min(lo);
                    n += i64::from(below < first);
                } else {
                    b = new.max(hi);
                    n += i64::from(above > last);
                }
            }
        }
        let ticks: Vec<f64> = ((a / step - tol).ceil() as i64..=(b / step + tol).floor() as i64).map(value).collect();
        Axis { lo: a, hi: b, step, ticks, labels: Vec::new() }
    }
}

/// Tick labels of one axis whose step is a whole number of `10^exp`: `-exp` decimals when `exp < 0`;
/// whole thousands (millions) as `k` (`M`) when all of them are and the largest is 10 000 (1 000 000) or
/// more; otherwise plain integers.
fn labels(ticks: &[f64], exp: i32) -> Vec<String> {
    let decimals = (-exp).max(0) as usize;
    let largest = ticks.iter().fold(0.0f64, |m, v| m.max(v.abs()));
    let whole = |unit: f64| exp >= 0 && ticks.iter().all(|v| v % unit == 0.0);
    let (unit, suffix) = if whole(1e6) && largest >= 1e6 {
        (1e6, "M")
    } else if whole(1e3) && largest >= 1e4 {
        (1e3, "k")
    } else {
        (1.0, "")
    };
    ticks
        .iter()
        .map(|&v| {
            let s = format!("{:.*}", decimals, v / unit);
            if s.bytes().all(|c| matches!(c, b'-' | b'0' | b'.')) {
                s.trim_start_matches('-').to_string() // zero: no "-0", no "0k"
            } else {
                s + suffix
            }
        })
        .collect()
}

impl Axis {
    /// An axis of a count (tasks trained, task positions): the [`Axis::nice`] axis, but with whole-number
    /// ticks only (a step of at least 1) labelled as integers.
    pub fn integer(lo: f64, hi: f64, pad: f64) -> Axis {
        let mut axis = Axis::nice(lo, hi, pad);
        if axis.step < 1.0 {
            axis.step = 1.0;
            axis.ticks = ((axis.lo - 1e-9).ceil() as i64..=(axis.hi + 1e-9).floor() as i64).map(|v| v as f64).collect();
            axis.labels = axis.ticks.iter().map(|v| format!("{v:.0}")).collect();
        }
        axis
    }

    /// An axis of `n` categories (rows or groups) at `0..n`, from -0.5 to n - 0.5, without ticks.
    pub fn categories(n: usize) -> Axis {
        Axis { lo: -0.5, hi: n.max(1) as f64 - 0.5, step: 1.0, ticks: Vec::new(), labels: Vec::new() }
    }
}

/// An [`Axis`] as a plotters coordinate: it maps linearly over `lo..hi`, gives its ticks as the mesh's key
/// points (and no light lines between them) and formats each tick with its label.
#[derive(Clone, Debug)]
pub struct Ticked(pub Axis);

impl Ranged for Ticked {
    type FormatOption = NoDefaultFormatting;
    type ValueType = f64;

    fn map(&self, value: &f64, limit: (i32, i32)) -> i32 {
        let a = &self.0;
        let share = (value - a.lo) / (a.hi - a.lo);
        limit.0 + (share * (limit.1 - limit.0) as f64).round() as i32
    }

    fn key_points<H: KeyPointHint>(&self, hint: H) -> Vec<f64> {
        if hint.weight().allow_light_points() {
            Vec::new()
        } else {
            self.0.ticks.clone()
        }
    }

    fn range(&self) -> std::ops::Range<f64> {
        self.0.lo..self.0.hi
    }
}

impl ValueFormatter<f64> for Ticked {
    fn format_ext(&self, value: &f64) -> String {
        let a = &self.0;
        a.ticks.iter().position(|t| t == value).map_or_else(|| format!("{value}"), |i| a.labels[i].clone())
    }
}
