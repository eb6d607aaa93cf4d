//! Per-run continual-RL metrics (paper section 4): average performance, forgetting and forward transfer,
//! per sequence position, per distinct task, per game and overall.
//!
//! Inputs are plain data: a [`Sequence`] (which task and game sits at each position), a [`PerfMatrix`]
//! `p[j][i]` = performance on the task at position `i` after training on position `j`, and training curves
//! per position. The pipeline builds them from the `evals` table and the episode curves. See README.md for the
//! exact definitions and option names.

use serde::Serialize;

use crate::error::{check_finite, empty, invalid, MetricsError, Result};

/// The task at one position of a sequence: `task` is the distinct-task key (a task met twice has one key and
/// two positions, like storage's `task_index`), `game` the group it is reported under (MinAtar game, ALE
/// environment, "metaworld").
#[derive(Clone, Debug, PartialEq, Eq, Serialize)]
pub struct TaskSlot {
    pub task: String,
    pub game: String,
}

impl TaskSlot {
    pub fn new(task: impl Into<String>, game: impl Into<String>) -> Self {
        TaskSlot {
            task: task.into(),
            game: game.into(),
        }
    }
}

/// The tasks of a sequence in order, at least one.
#[derive(Clone, Debug, PartialEq, Eq, Serialize)]
pub struct Sequence {
    slots: Vec<TaskSlot>,
}

impl Sequence {
    pub fn new(slots: Vec<TaskSlot>) -> Result<Self> {
        if slots.is_empty() {
            return Err(empty("task sequence"));
        }
        Ok(Sequence { slots })
    }

    pub fn len(&self) -> usize {
        self.slots.len()
    }

    pub fn is_empty(&self) -> bool {
        self.slots.is_empty()
    }

    pub fn slots(&self) -> &[TaskSlot] {
        &self.slots
    }

    /// Positions where `task` occurs, in order.
    pub fn positions_of(&self, task: &str) -> Vec<usize> {
        self.slots
            .iter()
            .enumerate()
            .filter(|(_, s)| s.task == task)
            .map(|(i, _)| i)
            .collect()
    }

    fn check_len(&self, what: &str, found: usize) -> Result<()> {
        if found != self.len() {
            return Err(MetricsError::CountMismatch {
                what: format!("{what} (one per task position of the sequence)"),
                expected: self.len(),
                found,
            });
        }
        Ok(())
    }
}

/// Square performance matrix `p[j][i]`: performance on the task at position `i` after training on position
/// `j` (both 0-based). `None` where that pair was not evaluated (e.g. Meta-World evaluates meta learner `k`
/// only on tasks `0..=k`).
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct PerfMatrix {
    rows: Vec<Vec<Option<f64>>>,
}

impl PerfMatrix {
    /// Checks the matrix is non-empty, square and finite where present.
    pub fn new(rows: Vec<Vec<Option<f64>>>) -> Result<Self> {
        if rows.is_empty() {
            return Err(empty("performance matrix"));
        }
        let k = rows.len();
        for (j, row) in rows.iter().enumerate() {
            if row.len() != k {
                return Err(MetricsError::Ragged {
                    what: "performance matrix (must be square: positions x positions)".into(),
                    row: j,
                    expected: k,
                    found: row.len(),
                });
            }
            for (i, v) in row.iter().enumerate() {
                if let Some(v) = v {
                    check_finite("performance matrix", || format!("[{j}][{i}]"), *v)?;
                }
            }
        }
        Ok(PerfMatrix { rows })
    }

    /// A fully evaluated matrix.
    pub fn from_full(rows: Vec<Vec<f64>>) -> Result<Self> {
        Self::new(
            rows.into_iter()
                .map(|r| r.into_iter().map(Some).collect())
                .collect(),
        )
    }

    pub fn len(&self) -> usize {
        self.rows.len()
    }

    pub fn is_empty(&self) -> bool {
        self.rows.is_empty()
    }

    /// `p[after][eval]`, if evaluated (and in range).
    pub fn get(&self, after: usize, eval: usize) -> Option<f64> {
        self.rows
            .get(after)
            .and_then(|r| r.get(eval))
            .copied()
            .flatten()
    }

    fn need(&self, after: usize, eval: usize) -> Result<f64> {
        self.get(after, eval).ok_or(MetricsError::MissingEntry {
            after_position: after,
            eval_position: eval,
        })
    }
}

/// One value of a metric: for a position (`position` = that position) or for a distinct task (`position` =
/// the position it was measured from, see [`Occurrence`]).
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Unit {
    pub position: usize,
    pub task: String,
    pub game: String,
    pub value: f64,
}

/// Mean of the units of one task or game.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Group {
    pub key: String,
    pub value: f64,
    pub count: usize,
}

/// A metric per unit, per distinct task, per game (groups in order of first appearance) and overall (mean of
/// the units).
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Breakdown {
    pub units: Vec<Unit>,
    pub per_task: Vec<Group>,
    pub per_game: Vec<Group>,
    pub overall: f64,
}

fn group_by(units: &[Unit], key: impl Fn(&Unit) -> &str) -> Vec<Group> {
    let mut groups: Vec<(String, f64, usize)> = Vec::new();
    for u in units {
        let k = key(u);
        match groups.iter_mut().find(|g| g.0 == k) {
            Some(g) => {
                g.1 += u.value;
                g.2 += 1;
            }
            None => groups.push((k.to_string(), u.value, 1)),
        }
    }
    groups
        .into_iter()
        .map(|(key, sum, count)| Group {
            key,
            value: sum / count as f64,
            count,
        })
        .collect()
}

impl Breakdown {
    /// Builds the groups and the overall mean from units (at least one).
    pub fn from_units(units: Vec<Unit>) -> Result<Self> {
        if units.is_empty() {
            return Err(empty("metric units"));
        }
        let overall = units.iter().map(|u| u.value).sum::<f64>() / units.len() as f64;
        let per_task = group_by(&units, |u| &u.task);
        let per_game = group_by(&units, |u| &u.game);
        Ok(Breakdown {
            units,
            per_task,
            per_game,
            overall,
        })
    }

    /// The value of a task's group.
    pub fn task(&self, task: &str) -> Option<f64> {
        self.per_task
            .iter()
            .find(|g| g.key == task)
            .map(|g| g.value)
    }

    /// The value of a game's group.
    pub fn game(&self, game: &str) -> Option<f64> {
        self.per_game
            .iter()
            .find(|g| g.key == game)
            .map(|g| g.value)
    }
}

fn unit(seq: &Sequence, position: usize, value: f64) -> Unit {
    let s = &seq.slots[position];
    Unit {
        position,
        task: s.task.clone(),
        game: s.game.clone(),
        value,
    }
}

fn check_matrix(seq: &Sequence, p: &PerfMatrix) -> Result<()> {
    seq.check_len("performance matrix size", p.len())
}

// ---------------------------------------------------------------------------------------------------------
// Average performance
// ---------------------------------------------------------------------------------------------------------

/// Which tasks the average performance after position `j` is taken over.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize)]
pub enum AvgOver {
    /// All `K` positions: the paper's `P_K(t) = 1/K sum_i p_i(t)` (default).
    #[default]
    AllTasks,
    /// Positions `0..=j` only: the "average performance over past tasks" curve (Meta-World figure).
    SeenTasks,
}

/// Average performance after the last task (paper section 4): units are the positions, value `p[K-1][i]`;
/// overall = `1/K sum_i p[K-1][i]`. For FAME pass the meta learner's matrix.
pub fn average_performance(seq: &Sequence, p: &PerfMatrix) -> Result<Breakdown> {
    average_performance_after(seq, p, seq.len() - 1, AvgOver::AllTasks)
}

/// Average performance of the policy at the end of position `after` (`P_K(t)` at `t = (after+1) T`).
pub fn average_performance_after(
    seq: &Sequence,
    p: &PerfMatrix,
    after: usize,
    over: AvgOver,
) -> Result<Breakdown> {
    check_matrix(seq, p)?;
    if after >= seq.len() {
        return Err(invalid(
            "after",
            after,
            format!("the sequence has {} positions", seq.len()),
        ));
    }
    let end = match over {
        AvgOver::AllTasks => seq.len(),
        AvgOver::SeenTasks => after + 1,
    };
    let units = (0..end)
        .map(|i| Ok(unit(seq, i, p.need(after, i)?)))
        .collect::<Result<Vec<_>>>()?;
    Breakdown::from_units(units)
}

/// Average performance at the end of every position: the "average performance over time" curve.
pub fn average_performance_curve(
    seq: &Sequence,
    p: &PerfMatrix,
    over: AvgOver,
) -> Result<Vec<f64>> {
    (0..seq.len())
        .map(|j| average_performance_after(seq, p, j, over).map(|b| b.overall))
        .collect()
}

// ---------------------------------------------------------------------------------------------------------
// Forgetting
// ---------------------------------------------------------------------------------------------------------

/// How forgetting treats a task met at several positions.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize)]
pub enum Occurrence {
    /// One unit per position, the paper's formula (section 4): `F = 1/K sum_i F_i`, `F_i = p_i(iT) -
    /// p_i(KT)` for every position `i`, a re-encountered task counting once per position (default; the
    /// authors' MinAtar code too).
    #[default]
    EachPosition,
    /// One unit per distinct task, measured from the end of its last occurrence: what the agent knew last
    /// about the task versus what it keeps at the end. A task whose last occurrence is the final position
    /// has forgetting 0, as the paper's `F_K`.
    Last,
    /// One unit per distinct task, measured from the end of its first occurrence.
    First,
}

/// Options of [`forgetting`].
#[derive(Clone, Debug, Default, PartialEq, Serialize)]
pub struct ForgettingOptions {
    pub occurrence: Occurrence,
    /// Per position, the value to use as "performance at the end of the task" instead of the diagonal
    /// `p[i][i]`. The FAME code uses the training-curve value (EMA of returns) at the end of task `i`.
    pub end_of_task: Option<Vec<f64>>,
}

/// Forgetting `F_i = p_i(end of task i) - p_i(end of the sequence)`, with `p_i(end of task i)` = `p[o][o]`
/// (or `end_of_task[o]`) and `p_i(end)` = `p[K-1][o]`, where `o` is the reference position of the unit
/// (see [`Occurrence`]). Overall = mean over units.
pub fn forgetting(seq: &Sequence, p: &PerfMatrix, opts: &ForgettingOptions) -> Result<Breakdown> {
    check_matrix(seq, p)?;
    if let Some(end) = &opts.end_of_task {
        seq.check_len("end_of_task values", end.len())?;
        for (i, v) in end.iter().enumerate() {
            check_finite("end_of_task values", || i.to_string(), *v)?;
        }
    }
    let last = seq.len() - 1;
    let references: Vec<usize> = match opts.occurrence {
        Occurrence::EachPosition => (0..seq.len()).collect(),
        Occurrence::First | Occurrence::Last => {
            let mut seen: Vec<&str> = Vec::new();
            let mut refs = Vec::new();
            for s in &seq.slots {
                if seen.contains(&s.task.as_str()) {
                    continue;
                }
                seen.push(&s.task);
                let pos = seq.positions_of(&s.task);
                refs.push(if opts.occurrence == Occurrence::First {
                    pos[0]
                } else {
                    pos[pos.len() - 1]
                });
            }
            refs
        }
    };
    let units = references
        .into_iter()
        .map(|o| {
            let at_end_of_task = match &opts.end_of_task {
                Some(end) => end[o],
                None => p.need(o, o)?,
            };
            Ok(unit(seq, o, at_end_of_task - p.need(last, o)?))
        })
        .collect::<Result<Vec<_>>>()?;
    Breakdown::from_units(units)
}

/// The paper's MinAtar normalisation: `values[m][t]` is method `m`'s forgetting on task (or game) `t`; each
/// column is divided by the standard deviation of that column across methods (`ddof` = 0 population, 1
/// sample). Needs at least `ddof + 1` methods and a non-zero spread in every column.
pub fn normalise_by_method_std(values: &[Vec<f64>], ddof: usize) -> Result<Vec<Vec<f64>>> {
    let m = values.len();
    if m == 0 {
        return Err(empty("methods' forgetting values"));
    }
    if m <= ddof {
        return Err(invalid(
            "ddof",
            ddof,
            format!("needs more than {ddof} methods, got {m}"),
        ));
    }
    let t = values[0].len();
    if t == 0 {
        return Err(empty("forgetting values of method 0"));
    }
    for (r, row) in values.iter().enumerate() {
        if row.len() != t {
            return Err(MetricsError::Ragged {
                what: "methods' forgetting values".into(),
                row: r,
                expected: t,
                found: row.len(),
            });
        }
        for (c, v) in row.iter().enumerate() {
            check_finite("methods' forgetting values", || format!("[{r}][{c}]"), *v)?;
        }
    }
    let mut out = values.to_vec();
    for c in 0..t {
        let mean = values.iter().map(|r| r[c]).sum::<f64>() / m as f64;
        let var = values.iter().map(|r| (r[c] - mean).powi(2)).sum::<f64>() / (m - ddof) as f64;
        let sd = var.sqrt();
        if sd <= 0.0 {
            return Err(MetricsError::Undefined {
                what: format!("std-normalised forgetting of column {c}"),
                reason: "all methods have the same forgetting, the standard deviation is 0".into(),
            });
        }
        for row in out.iter_mut() {
            row[c] /= sd;
        }
    }
    Ok(out)
}

// ---------------------------------------------------------------------------------------------------------
// Forward transfer
// ---------------------------------------------------------------------------------------------------------

/// How the two curves of a task window are normalised before the areas are taken (jointly: the same map for
/// the method's and the reference's curve, so their difference keeps its sign and relative size).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize)]
pub enum CurveNorm {
    /// No normalisation: curves already in [0, 1] (success rates; Continual World).
    None,
    /// Divide both curves by the best (largest) value either reaches in the window (paper, pixel-based tasks;
    /// FAME code). Needs that best value to be > 0.
    #[default]
    BestValue,
    /// Map `[min, max]` over both curves to `[0, 1]`; two constant, equal curves give FT 0.
    MinMax,
}

/// Which formula turns the two areas into a forward transfer.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize)]
pub enum FtFormula {
    /// `(AUC - AUC_b) / (1 - AUC_b)` (paper eq. in section 4; Continual World). Default.
    #[default]
    Ratio,
    /// `AUC - AUC_b`: the normalised area between the curves (the FAME code).
    AreaDifference,
}

/// Options of forward transfer.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize)]
pub struct FtOptions {
    pub formula: FtFormula,
    pub norm: CurveNorm,
}

impl FtOptions {
    /// The paper: normalise by the best value, then the ratio formula (default).
    pub fn paper() -> Self {
        FtOptions {
            formula: FtFormula::Ratio,
            norm: CurveNorm::BestValue,
        }
    }
    /// Continual World: success-rate curves as they are, the ratio formula.
    pub fn continual_world() -> Self {
        FtOptions {
            formula: FtFormula::Ratio,
            norm: CurveNorm::None,
        }
    }
    /// The FAME code: normalise by the best value, area between the curves.
    pub fn fame_code() -> Self {
        FtOptions {
            formula: FtFormula::AreaDifference,
            norm: CurveNorm::BestValue,
        }
    }
}

/// Normalised area under a curve sampled at equally spaced points of the task window: the mean of the
/// samples (`1/Delta * integral`, rectangle rule, as Continual World averages its evaluations).
pub fn auc(curve: &[f64]) -> Result<f64> {
    if curve.is_empty() {
        return Err(empty("training curve"));
    }
    for (i, v) in curve.iter().enumerate() {
        check_finite("training curve", || i.to_string(), *v)?;
    }
    Ok(curve.iter().sum::<f64>() / curve.len() as f64)
}

/// Forward transfer of one task window: `method` and `reference` (Reset, or single-task training from
/// scratch for Continual World) are the two training curves on the same task, seed and position, sampled
/// at the same points.
pub fn forward_transfer_window(method: &[f64], reference: &[f64], opts: FtOptions) -> Result<f64> {
    let a = auc(method)?;
    let b = auc(reference)?;
    if method.len() != reference.len() {
        return Err(MetricsError::CountMismatch {
            what: "reference curve samples (must match the method's curve)".into(),
            expected: method.len(),
            found: reference.len(),
        });
    }
    let (a, b) = match opts.norm {
        CurveNorm::None => (a, b),
        CurveNorm::BestValue => {
            let best = method
                .iter()
                .chain(reference)
                .copied()
                .fold(f64::NEG_INFINITY, f64::max);
            if best <= 0.0 {
                return Err(MetricsError::Undefined {
                    what: "best-value normalisation of the curves".into(),
                    reason: format!(
                        "the best value of the window is {best}, not > 0 (use CurveNorm::MinMax)"
                    ),
                });
            }
            (a / best, b / best)
        }
        CurveNorm::MinMax => {
            let lo = method
                .iter()
                .chain(reference)
                .copied()
                .fold(f64::INFINITY, f64::min);
            let hi = method
                .iter()
                .chain(reference)
                .copied()
                .fold(f64::NEG_INFINITY, f64::max);
            if hi == lo {
                (0.0, 0.0)
            } else {
                ((a - lo) / (hi - lo), (b - lo) / (hi - lo))
            }
        }
    };
    match opts.formula {
        FtFormula::AreaDifference => Ok(a - b),
        FtFormula::Ratio => {
            if b >= 1.0 {
                return Err(MetricsError::Undefined {
                    what: "forward transfer (AUC - AUC_b) / (1 - AUC_b)".into(),
                    reason: format!("the reference's normalised AUC is {b} >= 1"),
                });
            }
            Ok((a - b) / (1.0 - b))
        }
    }
}

/// Forward transfer per position (each occurrence of a task has its own training window):
/// `method_curves[i]` and `reference_curves[i]` are the training curves of position `i`. Overall =
/// `1/K sum_i FTr_i`.
pub fn forward_transfer(
    seq: &Sequence,
    method_curves: &[Vec<f64>],
    reference_curves: &[Vec<f64>],
    opts: FtOptions,
) -> Result<Breakdown> {
    seq.check_len("method training curves", method_curves.len())?;
    seq.check_len("reference (Reset) training curves", reference_curves.len())?;
    let units = (0..seq.len())
        .map(|i| {
            forward_transfer_window(&method_curves[i], &reference_curves[i], opts)
                .map(|v| unit(seq, i, v))
                .map_err(|e| match e {
                    MetricsError::Empty { what } => MetricsError::Empty {
                        what: format!("{what} of position {i}"),
                    },
                    MetricsError::CountMismatch {
                        what,
                        expected,
                        found,
                    } => MetricsError::CountMismatch {
                        what: format!("{what}, position {i}"),
                        expected,
                        found,
                    },
                    MetricsError::Undefined { what, reason } => MetricsError::Undefined {
                        what: format!("{what}, position {i}"),
                        reason,
                    },
                    MetricsError::NonFinite { what, index, value } => MetricsError::NonFinite {
                        what: format!("{what} of position {i}"),
                        index,
                        value,
                    },
                    other => other,
                })
        })
        .collect::<Result<Vec<_>>>()?;
    Breakdown::from_units(units)
}

/// Exponential moving average of a series (`s_0 = x_0`, `s_t = w s_{t-1} + (1 - w) x_t`): the FAME code's
/// training curve of episode returns with `w = 0.99`.
pub fn ema(values: &[f64], weight: f64) -> Result<Vec<f64>> {
    if !(0.0..1.0).contains(&weight) {
        return Err(invalid("weight", weight, "must be in [0, 1)"));
    }
    let mut out = Vec::with_capacity(values.len());
    let mut s = 0.0;
    for (i, &x) in values.iter().enumerate() {
        check_finite("series", || i.to_string(), x)?;
        s = if i == 0 {
            x
        } else {
            weight * s + (1.0 - weight) * x
        };
        out.push(s);
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn close(a: f64, b: f64) -> bool {
        (a - b).abs() < 1e-12
    }

    /// Sequence A, B, A (task A re-encountered at position 2), games: A and B are different games.
    fn aba() -> Sequence {
        Sequence::new(vec![
            TaskSlot::new("A", "gA"),
            TaskSlot::new("B", "gB"),
            TaskSlot::new("A", "gA"),
        ])
        .unwrap()
    }

    /// p[j][i]; rows = after training on position j.
    fn aba_matrix() -> PerfMatrix {
        PerfMatrix::from_full(vec![
            vec![10.0, 1.0, 10.0], // after A
            vec![4.0, 8.0, 4.0],   // after B: A dropped to 4
            vec![9.0, 5.0, 9.0],   // after A again
        ])
        .unwrap()
    }

    #[test]
    fn average_performance_by_hand() {
        // Final row [9, 5, 9]: overall (9+5+9)/3 = 23/3; task A = (9+9)/2 = 9; task B = 5;
        // game gA = 9, gB = 5.
        let b = average_performance(&aba(), &aba_matrix()).unwrap();
        assert!(close(b.overall, 23.0 / 3.0));
        assert_eq!(b.task("A"), Some(9.0));
        assert_eq!(b.task("B"), Some(5.0));
        assert_eq!(b.game("gB"), Some(5.0));
        assert_eq!(b.units.len(), 3);
        // After position 1 over all tasks: (4+8+4)/3 = 16/3; over seen tasks: (4+8)/2 = 6.
        assert!(close(
            average_performance_after(&aba(), &aba_matrix(), 1, AvgOver::AllTasks)
                .unwrap()
                .overall,
            16.0 / 3.0
        ));
        assert!(close(
            average_performance_after(&aba(), &aba_matrix(), 1, AvgOver::SeenTasks)
                .unwrap()
                .overall,
            6.0
        ));
        // Curve over seen tasks: after 0: 10; after 1: 6; after 2: 23/3.
        let c = average_performance_curve(&aba(), &aba_matrix(), AvgOver::SeenTasks).unwrap();
        assert!(close(c[0], 10.0) && close(c[1], 6.0) && close(c[2], 23.0 / 3.0));
    }

    #[test]
    fn forgetting_with_reencountered_task() {
        let (s, p) = (aba(), aba_matrix());
        // Last occurrence: A last at position 2: p[2][2] - p[2][2] = 9 - 9 = 0;
        // B at position 1: p[1][1] - p[2][1] = 8 - 5 = 3. Units in first-appearance order [A: 0, B: 3],
        // overall 1.5.
        let last = forgetting(&s, &p, &ForgettingOptions { occurrence: Occurrence::Last, end_of_task: None }).unwrap();
        assert_eq!(last.units.len(), 2);
        assert_eq!(last.task("A"), Some(0.0));
        assert_eq!(last.units[0].position, 2);
        assert_eq!(last.task("B"), Some(3.0));
        assert!(close(last.overall, 1.5));
        // First occurrence: A from position 0: p[0][0] - p[2][0] = 10 - 9 = 1; B = 3; overall 2.
        let first = forgetting(
            &s,
            &p,
            &ForgettingOptions {
                occurrence: Occurrence::First,
                end_of_task: None,
            },
        )
        .unwrap();
        assert_eq!(first.task("A"), Some(1.0));
        assert!(close(first.overall, 2.0));
        // Each position (the paper's formula, default): [10-9, 8-5, 9-9] = [1, 3, 0], overall 4/3; task A =
        // (1+0)/2 = 0.5.
        let each = forgetting(&s, &p, &ForgettingOptions::default()).unwrap();
        assert_eq!(each.units.iter().map(|u| u.value).collect::<Vec<_>>(), [1.0, 3.0, 0.0]);
        assert!(close(each.overall, 4.0 / 3.0));
        assert_eq!(each.task("A"), Some(0.5));
        // End-of-task values from the training curve (FAME code), last occurrence:
        // A: 12 - p[2][2] = 12 - 9 = 3; B: 7 - p[2][1] = 7 - 5 = 2; overall 2.5.
        let code = forgetting(
            &s,
            &p,
            &ForgettingOptions {
                occurrence: Occurrence::Last,
                end_of_task: Some(vec![11.0, 7.0, 12.0]),
            },
        )
        .unwrap();
        assert_eq!(code.task("A"), Some(3.0));
        assert_eq!(code.task("B"), Some(2.0));
        assert!(close(code.overall, 2.5));
    }

    #[test]
    fn forgetting_std_normalisation() {
        // Two tasks, three methods. Column 0: [1, 2, 3]: mean 2, sample var (1+0+1)/2 = 1, sd 1 -> unchanged.
        // Column 1: [0, 4, 8]: mean 4, sample var (16+0+16)/2 = 16, sd 4 -> [0, 1, 2].
        let v = vec![vec![1.0, 0.0], vec![2.0, 4.0], vec![3.0, 8.0]];
        let n = normalise_by_method_std(&v, 1).unwrap();
        assert_eq!(n, vec![vec![1.0, 0.0], vec![2.0, 1.0], vec![3.0, 2.0]]);
        // Population sd of column 1: sqrt(32/3).
        let n0 = normalise_by_method_std(&v, 0).unwrap();
        assert!(close(n0[2][1], 8.0 / (32.0f64 / 3.0).sqrt()));
        assert!(matches!(
            normalise_by_method_std(&[vec![1.0], vec![1.0]], 1),
            Err(MetricsError::Undefined { .. })
        ));
        assert!(matches!(
            normalise_by_method_std(&[vec![1.0]], 1),
            Err(MetricsError::InvalidOption { .. })
        ));
    }

    #[test]
    fn forward_transfer_against_reset() {
        // Method [2, 6, 8, 8], Reset [0, 2, 4, 8]; best value in the window = 8.
        // Normalised: method [0.25, 0.75, 1, 1] -> AUC 3/4; Reset [0, 0.25, 0.5, 1] -> AUC_b 1.75/4 = 0.4375.
        // Paper ratio: (0.75 - 0.4375) / (1 - 0.4375) = 0.3125 / 0.5625 = 5/9.
        // FAME code area difference: 0.3125.
        let m = [2.0, 6.0, 8.0, 8.0];
        let r = [0.0, 2.0, 4.0, 8.0];
        assert!(close(
            forward_transfer_window(&m, &r, FtOptions::paper()).unwrap(),
            5.0 / 9.0
        ));
        assert!(close(
            forward_transfer_window(&m, &r, FtOptions::fame_code()).unwrap(),
            0.3125
        ));
        // Min-max with the same curves: min 0, max 8, the same as best value here: 5/9.
        let mm = FtOptions {
            formula: FtFormula::Ratio,
            norm: CurveNorm::MinMax,
        };
        assert!(close(
            forward_transfer_window(&m, &r, mm).unwrap(),
            5.0 / 9.0
        ));
        // Negative transfer, swapped: (0.4375 - 0.75) / (1 - 0.75) = -1.25.
        assert!(close(
            forward_transfer_window(&r, &m, FtOptions::paper()).unwrap(),
            -1.25
        ));
    }

    #[test]
    fn forward_transfer_continual_world() {
        // Success rates: method [0.2, 0.6, 1.0] AUC 0.6; from-scratch [0.0, 0.2, 0.4] AUC 0.2.
        // FT = (0.6 - 0.2) / (1 - 0.2) = 0.5.
        let m = [0.2, 0.6, 1.0];
        let b = [0.0, 0.2, 0.4];
        assert!(close(
            forward_transfer_window(&m, &b, FtOptions::continual_world()).unwrap(),
            0.5
        ));
        // A reference at 1 throughout: undefined, not a panic or an infinity.
        assert!(matches!(
            forward_transfer_window(&m, &[1.0, 1.0, 1.0], FtOptions::continual_world()),
            Err(MetricsError::Undefined { .. })
        ));
    }

    #[test]
    fn forward_transfer_per_position_and_game() {
        // Sequence A, B, A. Position FTs (paper): pos 0 as above 5/9; pos 1 method = reset -> 0;
        // pos 2 method [4, 4] reset [0, 4]: best 4, AUC 1, AUC_b 0.5 -> (1 - .5)/(1 - .5) = 1.
        // Overall (5/9 + 0 + 1)/3 = 14/27; task A = (5/9 + 1)/2 = 7/9.
        let s = aba();
        let m = vec![vec![2.0, 6.0, 8.0, 8.0], vec![1.0, 3.0], vec![4.0, 4.0]];
        let r = vec![vec![0.0, 2.0, 4.0, 8.0], vec![1.0, 3.0], vec![0.0, 4.0]];
        let b = forward_transfer(&s, &m, &r, FtOptions::paper()).unwrap();
        assert!(close(b.overall, 14.0 / 27.0));
        assert!(close(b.task("A").unwrap(), 7.0 / 9.0));
        assert!(close(b.game("gB").unwrap(), 0.0));
        // A curve of the wrong length is named with its position.
        let bad = vec![vec![2.0, 6.0, 8.0, 8.0], vec![1.0], vec![4.0, 4.0]];
        let e = forward_transfer(&s, &bad, &r, FtOptions::paper()).unwrap_err();
        assert!(e.to_string().contains("position 1"), "{e}");
    }

    #[test]
    fn bad_input_is_an_error() {
        assert!(matches!(
            Sequence::new(vec![]),
            Err(MetricsError::Empty { .. })
        ));
        let ragged = PerfMatrix::from_full(vec![vec![1.0, 2.0], vec![1.0]]);
        assert!(matches!(
            ragged,
            Err(MetricsError::Ragged {
                row: 1,
                expected: 2,
                found: 1,
                ..
            })
        ));
        assert!(matches!(
            PerfMatrix::from_full(vec![vec![f64::NAN]]),
            Err(MetricsError::NonFinite { .. })
        ));
        let p2 = PerfMatrix::from_full(vec![vec![1.0, 2.0], vec![1.0, 2.0]]).unwrap();
        assert!(matches!(
            average_performance(&aba(), &p2),
            Err(MetricsError::CountMismatch {
                expected: 3,
                found: 2,
                ..
            })
        ));
        let missing = PerfMatrix::new(vec![vec![Some(1.0), None], vec![Some(1.0), None]]).unwrap();
        let s2 = Sequence::new(vec![TaskSlot::new("A", "g"), TaskSlot::new("B", "g")]).unwrap();
        assert_eq!(
            average_performance(&s2, &missing).unwrap_err(),
            MetricsError::MissingEntry {
                after_position: 1,
                eval_position: 1
            }
        );
        assert!(forward_transfer(
            &s2,
            &[vec![1.0]],
            &[vec![1.0], vec![1.0]],
            FtOptions::paper()
        )
        .is_err());
        assert!(matches!(
            forward_transfer_window(&[0.0], &[0.0], FtOptions::paper()),
            Err(MetricsError::Undefined { .. })
        ));
        assert!(matches!(
            forward_transfer_window(&[], &[], FtOptions::paper()),
            Err(MetricsError::Empty { .. })
        ));
    }

    #[test]
    fn ema_by_hand() {
        // w = 0.5: [2, 0.5*2 + 0.5*4 = 3, 0.5*3 + 0.5*0 = 1.5].
        assert_eq!(ema(&[2.0, 4.0, 0.0], 0.5).unwrap(), vec![2.0, 3.0, 1.5]);
        assert!(ema(&[1.0], 1.0).is_err());
    }
}
