//! SAC's maths, each function on hand-checkable inputs: the squashed Gaussian's log-probability (in f64 as
//! the reference, and as candle tensors), the bounded log-std, the TD targets and the Polyak average.

use candle_core::{Result, Tensor};

/// `0.5 * ln(2 pi)`.
const HALF_LN_2PI: f64 = 0.918_938_533_204_672_7;

/// `softplus(x) = ln(1 + e^x)`, computed as `max(x, 0) + ln(1 + e^-|x|)`.
pub fn softplus(x: f64) -> f64 {
    x.max(0.0) + (-x.abs()).exp().ln_1p()
}

/// `log(1 - tanh(u)^2)` in the stable form `2 (ln 2 - u - softplus(-2u))`.
pub fn tanh_log_det_jacobian(u: f64) -> f64 {
    2.0 * (std::f64::consts::LN_2 - u - softplus(-2.0 * u))
}

/// `log pi(tanh(u))` of the tanh-squashed diagonal Gaussian `N(mean, exp(log_std)^2)` at the pre-tanh
/// point `u`: `sum_i [log N(u_i; mean_i, sigma_i) - log(1 - tanh(u_i)^2)]`.
pub fn squashed_gaussian_log_prob_f64(mean: &[f64], log_std: &[f64], u: &[f64]) -> f64 {
    assert!(mean.len() == log_std.len() && mean.len() == u.len(), "log-prob: lengths differ");
    let mut s = 0.0;
    for i in 0..u.len() {
        let z = (u[i] - mean[i]) / log_std[i].exp();
        s += -0.5 * z * z - log_std[i] - HALF_LN_2PI - tanh_log_det_jacobian(u[i]);
    }
    s
}

/// The bounded log-std of a raw output `x`: `min + 0.5 (max - min) (tanh(x) + 1)`.
pub fn bounded_log_std(x: f64, min: f64, max: f64) -> f64 {
    min + 0.5 * (max - min) * (x.tanh() + 1.0)
}

/// SAC TD targets `y_i = r_i + gamma (1 - terminated_i) (min(q1_i, q2_i) - alpha * next_log_prob_i)`,
/// where `q1`, `q2` are the target critics at `(s'_i, a'_i)` and `next_log_prob_i = log pi(a'_i|s'_i)`.
/// Writes `out[..n]`.
#[allow(clippy::too_many_arguments)] // plain data in, like `dqn::td_targets`
pub fn sac_td_targets(
    rewards: &[f32],
    terminated: &[bool],
    next_q1: &[f32],
    next_q2: &[f32],
    next_log_prob: &[f32],
    alpha: f32,
    gamma: f32,
    out: &mut [f32],
) {
    let n = rewards.len();
    assert!(terminated.len() == n && next_q1.len() == n && next_q2.len() == n && next_log_prob.len() == n, "sac_td_targets: lengths differ");
    for i in 0..n {
        let v = next_q1[i].min(next_q2[i]) - alpha * next_log_prob[i];
        out[i] = rewards[i] + if terminated[i] { 0.0 } else { gamma * v };
    }
}

/// `target <- tau * online + (1 - tau) * target`, elementwise in f32.
pub fn polyak_update(target: &mut [f32], online: &[f32], tau: f32) {
    assert_eq!(target.len(), online.len(), "polyak_update: lengths differ");
    for (t, &o) in target.iter_mut().zip(online) {
        *t = tau * o + (1.0 - tau) * *t;
    }
}

fn softplus_t(x: &Tensor) -> Result<Tensor> {
    x.relu()? + (x.abs()?.neg()?.exp()? + 1.0)?.log()?
}

/// `log pi` rows `(n,)` of the squashed Gaussian for `(n, A)` tensors `mean`, `log_std` and pre-tanh `u`
/// (the tensor form of [`squashed_gaussian_log_prob_f64`]; differentiable).
pub fn squashed_gaussian_log_prob(mean: &Tensor, log_std: &Tensor, u: &Tensor) -> Result<Tensor> {
    let z = ((u - mean)? / log_std.exp()?)?;
    let log_n = ((z.sqr()? * -0.5)? - log_std)?.affine(1.0, -HALF_LN_2PI)?;
    // log(1 - tanh(u)^2) = 2 (ln 2 - u - softplus(-2u))
    let log_det = ((u.neg()? - softplus_t(&(u * -2.0)?)?)? + std::f64::consts::LN_2)?.affine(2.0, 0.0)?;
    (log_n - log_det)?.sum(1)
}

/// The bounded log-std tensor of raw outputs `x`: `min + 0.5 (max - min) (tanh(x) + 1)`.
pub fn bounded_log_std_t(x: &Tensor, min: f32, max: f32) -> Result<Tensor> {
    let half = 0.5 * (max as f64 - min as f64);
    x.tanh()?.affine(half, min as f64 + half)
}
