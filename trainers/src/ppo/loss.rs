//! PPO's maths, each function on hand-checkable inputs: GAE, advantage normalisation, the clipped surrogate
//! and value losses (as candle tensors, and written out with their gradients for the written-out update),
//! and PyTorch's gradient-norm clip.

use candle_core::backprop::GradStore;
use candle_core::{DType, Result, Tensor, Var, D};

use super::config::PpoConfig;

// ---------------------------------------------------------------------------------------------------
// Plain-data maths.

/// Generalised advantage estimation over a `(T, N)` rollout stored time-major (index `t * N + e`), with
/// CleanRL's flags: `dones[t * N + e]` is true when observation `t` of env `e` is the first of a new episode
/// (the step before it ended one), `last_dones[e]` the same for the observation after the rollout, whose
/// value is `last_values[e]`. Writes the advantages into `out`; the returns are `out + values`.
///
/// ```text
/// nonterminal_t = 1 - (t == T-1 ? last_dones : dones[t+1]);  next_v = (t == T-1 ? last_values : values[t+1])
/// delta_t = r_t + gamma next_v nonterminal_t - v_t;   A_t = delta_t + gamma lambda nonterminal_t A_{t+1}
/// ```
#[allow(clippy::too_many_arguments)] // plain data in
pub fn gae_into(
    rewards: &[f32],
    values: &[f32],
    dones: &[bool],
    last_values: &[f32],
    last_dones: &[bool],
    gamma: f32,
    lambda: f32,
    out: &mut [f32],
) {
    let n = last_values.len();
    assert!(n > 0 && last_dones.len() == n, "gae: last_values and last_dones need one value per env");
    let len = rewards.len();
    assert!(len.is_multiple_of(n) && values.len() == len && dones.len() == len && out.len() == len, "gae: lengths differ");
    let t_len = len / n;
    for e in 0..n {
        let mut last = 0f32;
        for t in (0..t_len).rev() {
            let i = t * n + e;
            let (next_nonterminal, next_value) = if t + 1 == t_len {
                (1.0 - last_dones[e] as u8 as f32, last_values[e])
            } else {
                (1.0 - dones[i + n] as u8 as f32, values[i + n])
            };
            let delta = rewards[i] + gamma * next_value * next_nonterminal - values[i];
            last = delta + gamma * lambda * next_nonterminal * last;
            out[i] = last;
        }
    }
}

/// [`gae_into`] into a new vector of advantages.
pub fn gae(rewards: &[f32], values: &[f32], dones: &[bool], last_values: &[f32], last_dones: &[bool], gamma: f32, lambda: f32) -> Vec<f32> {
    let mut out = vec![0.0; rewards.len()];
    gae_into(rewards, values, dones, last_values, last_dones, gamma, lambda, &mut out);
    out
}

/// `(x - mean) / (std + 1e-8)` in place, with PyTorch's unbiased std (0 for fewer than 2 values).
pub fn normalize_advantages(x: &mut [f32]) {
    let n = x.len();
    if n == 0 {
        return;
    }
    let mean = x.iter().map(|&v| v as f64).sum::<f64>() / n as f64;
    let var = if n > 1 { x.iter().map(|&v| (v as f64 - mean).powi(2)).sum::<f64>() / (n - 1) as f64 } else { 0.0 };
    let d = var.sqrt() + 1e-8;
    for v in x.iter_mut() {
        *v = ((*v as f64 - mean) / d) as f32;
    }
}

/// Log-softmax of one row into `out` (f64 accumulation).
pub(super) fn log_softmax_row(row: &[f32], out: &mut [f64]) {
    let m = row.iter().fold(f32::NEG_INFINITY, |a, &b| a.max(b)) as f64;
    let lse = m + row.iter().map(|&v| (v as f64 - m).exp()).sum::<f64>().ln();
    for (o, &v) in out.iter_mut().zip(row) {
        *o = v as f64 - lse;
    }
}

// ---------------------------------------------------------------------------------------------------
// Tensor maths (differentiable; tests call them on hand-made inputs).

/// Log-probabilities `(n, A)` of categorical logits `(n, A)`.
pub fn log_softmax(logits: &Tensor) -> Result<Tensor> {
    candle_nn::ops::log_softmax(logits, D::Minus1)
}

/// Entropy `(n,)` of the categoricals with these logits: `-sum_a p_a log p_a`.
pub fn categorical_entropy(logits: &Tensor) -> Result<Tensor> {
    let lp = log_softmax(logits)?;
    (lp.exp()? * &lp)?.sum(1)?.neg()
}

/// The clipped surrogate loss `mean max(-A r, -A clip(r, 1 - c, 1 + c))` of ratios `r` and advantages `A`,
/// both `(n,)`.
pub fn clipped_surrogate_loss(ratio: &Tensor, advantages: &Tensor, clip: f32) -> Result<Tensor> {
    let a = advantages.neg()?;
    let unclipped = (&a * ratio)?;
    let clipped = (&a * ratio.clamp(1.0 - clip as f64, 1.0 + clip as f64)?)?;
    unclipped.maximum(&clipped)?.mean_all()
}

/// The value loss: `0.5 mean max((V - R)^2, (V_old + clip(V - V_old, -c, c) - R)^2)` with `clip = Some(c)`,
/// `0.5 mean (V - R)^2` without; all `(n,)`.
pub fn clipped_value_loss(values: &Tensor, old_values: &Tensor, returns: &Tensor, clip: Option<f32>) -> Result<Tensor> {
    let unclipped = (values - returns)?.sqr()?;
    let l = match clip {
        Some(c) => {
            let v = (old_values + (values - old_values)?.clamp(-c as f64, c as f64)?)?;
            unclipped.maximum(&(v - returns)?.sqr()?)?
        }
        None => unclipped,
    };
    l.mean_all()? * 0.5
}

/// The coefficients of [`ppo_loss`].
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct LossCoefs {
    pub clip_coef: f32,
    pub value_clip: Option<f32>,
    pub ent_coef: f32,
    pub vf_coef: f32,
}

impl LossCoefs {
    pub fn from_config(cfg: &PpoConfig) -> Self {
        LossCoefs { clip_coef: cfg.clip_coef, value_clip: cfg.value_clip, ent_coef: cfg.ent_coef, vf_coef: cfg.vf_coef }
    }
}

/// The PPO loss of one minibatch and its parts (scalars; `total` is differentiable).
#[derive(Clone, Debug)]
pub struct PpoLoss {
    pub total: Tensor,
    pub policy: Tensor,
    pub value: Tensor,
    pub entropy: Tensor,
    /// `mean((r - 1) - log r)` (CleanRL's `approx_kl`), not differentiated.
    pub approx_kl: f32,
    /// Share of ratios with `|r - 1| > clip_coef`.
    pub clip_frac: f32,
    /// The meta warm-up's BC term `mean_s KL(pi_meta || pi)` when it applies (its weight is in `total`).
    pub bc_kl: Option<f32>,
}

/// The PPO loss `L_pi - ent_coef H + vf_coef L_v` of new `logits (n, A)` and `values (n,)` for the taken
/// `actions (n,)` (u32), given the rollout's `old_log_probs`, `advantages` (already normalised if wanted),
/// `returns` and `old_values` (all `(n,)`).
#[allow(clippy::too_many_arguments)]
pub fn ppo_loss(
    logits: &Tensor,
    values: &Tensor,
    actions: &Tensor,
    old_log_probs: &Tensor,
    advantages: &Tensor,
    returns: &Tensor,
    old_values: &Tensor,
    coefs: &LossCoefs,
) -> Result<PpoLoss> {
    let lp = log_softmax(logits)?;
    let new_lp = lp.gather(&actions.unsqueeze(1)?, 1)?.squeeze(1)?;
    let entropy = (lp.exp()? * &lp)?.sum(1)?.neg()?.mean_all()?;
    let log_ratio = (new_lp - old_log_probs)?;
    let ratio = log_ratio.exp()?;
    let policy = clipped_surrogate_loss(&ratio, advantages, coefs.clip_coef)?;
    let value = clipped_value_loss(values, old_values, returns, coefs.value_clip)?;
    let total = ((&policy - (&entropy * coefs.ent_coef as f64)?)? + (&value * coefs.vf_coef as f64)?)?;
    let (lr, r): (Vec<f32>, Vec<f32>) = (log_ratio.detach().to_vec1()?, ratio.detach().to_vec1()?);
    let n = r.len().max(1) as f64;
    let approx_kl = (lr.iter().zip(&r).map(|(&l, &r)| (r as f64 - 1.0) - l as f64).sum::<f64>() / n) as f32;
    let clip_frac = (r.iter().filter(|&&r| (r - 1.0).abs() > coefs.clip_coef).count() as f64 / n) as f32;
    Ok(PpoLoss { total, policy, value, entropy, approx_kl, clip_frac, bc_kl: None })
}

/// The values of [`ppo_loss`] (f64 sums, as f32).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct LossValues {
    pub total: f32,
    pub policy: f32,
    pub value: f32,
    pub entropy: f32,
    pub approx_kl: f32,
    pub clip_frac: f32,
}

/// [`ppo_loss`] on plain data, with the gradients of its total written into `d_logits (n, A)` and
/// `d_values (n,)` (overwritten): what the written-out update ([`crate::ppo::grad`]) back-propagates. At a tie
/// of the two branches of a `max` each gets half the gradient, as candle's autograd gives it.
#[allow(clippy::too_many_arguments)]
pub fn ppo_loss_and_grad(
    logits: &[f32],
    values: &[f32],
    actions: &[u32],
    old_log_probs: &[f32],
    advantages: &[f32],
    returns: &[f32],
    old_values: &[f32],
    coefs: &LossCoefs,
    d_logits: &mut [f32],
    d_values: &mut [f32],
) -> LossValues {
    let n = actions.len();
    let a = logits.len() / n.max(1);
    assert_eq!(logits.len(), n * a, "ppo loss: logits for {n} samples");
    // The gradient of max(x, y) given those of x and y.
    let pick = |x: f64, y: f64, gx: f64, gy: f64| if x > y { gx } else if x < y { gy } else { 0.5 * (gx + gy) };
    let inv = 1.0 / n.max(1) as f64;
    let (c, ent_coef, vf_coef) = (coefs.clip_coef as f64, coefs.ent_coef as f64, coefs.vf_coef as f64);
    let mut lp = vec![0f64; a];
    let (mut policy, mut entropy, mut value, mut kl, mut clipped) = (0f64, 0f64, 0f64, 0f64, 0usize);
    for i in 0..n {
        log_softmax_row(&logits[i * a..(i + 1) * a], &mut lp);
        let h: f64 = -lp.iter().map(|&l| l.exp() * l).sum::<f64>();
        let act = actions[i] as usize;
        let log_ratio = lp[act] - old_log_probs[i] as f64;
        let r = log_ratio.exp();
        let adv = advantages[i] as f64;
        let (unclipped, clip) = (-adv * r, -adv * r.clamp(1.0 - c, 1.0 + c));
        let inside = r > 1.0 - c && r < 1.0 + c;
        let d_r = pick(unclipped, clip, -adv, if inside { -adv } else { 0.0 }) * inv;
        policy += unclipped.max(clip);
        entropy += h;
        kl += (r - 1.0) - log_ratio;
        clipped += ((r - 1.0).abs() > c) as usize;
        // d r / d z_j = r (1[j = a] - p_j); d H_i / d z_j = -p_j (log p_j + H_i).
        for (j, (d, &l)) in d_logits[i * a..(i + 1) * a].iter_mut().zip(&lp).enumerate() {
            let p = l.exp();
            let onehot = if j == act { 1.0 } else { 0.0 };
            *d = (d_r * r * (onehot - p) + ent_coef * inv * p * (l + h)) as f32;
        }
        let (v, ret) = (values[i] as f64, returns[i] as f64);
        let unclipped = (v - ret).powi(2);
        let (l, g) = match coefs.value_clip {
            Some(cv) => {
                let (cv, old) = (cv as f64, old_values[i] as f64);
                let v_clip = old + (v - old).clamp(-cv, cv);
                let clip = (v_clip - ret).powi(2);
                let inside = (v - old).abs() < cv;
                (unclipped.max(clip), pick(unclipped, clip, v - ret, if inside { v_clip - ret } else { 0.0 }))
            }
            None => (unclipped, v - ret),
        };
        value += l;
        d_values[i] = (vf_coef * g * inv) as f32;
    }
    let (policy, entropy, value) = (policy * inv, entropy * inv, 0.5 * value * inv);
    LossValues {
        total: (policy - ent_coef * entropy + vf_coef * value) as f32,
        policy: policy as f32,
        value: value as f32,
        entropy: entropy as f32,
        approx_kl: (kl * inv) as f32,
        clip_frac: (clipped as f64 * inv) as f32,
    }
}

/// Scales the gradients of `vars` in `grads` so that their global L2 norm is at most `max_norm`, as
/// PyTorch's `clip_grad_norm_` (factor `max_norm / (norm + 1e-6)` when below 1). Returns the norm before.
pub fn clip_grad_norm(grads: &mut GradStore, vars: &[Var], max_norm: f64) -> Result<f64> {
    let mut sq = 0f64;
    for v in vars {
        if let Some(g) = grads.get(v.as_tensor()) {
            sq += g.sqr()?.sum_all()?.to_dtype(DType::F64)?.to_scalar::<f64>()?;
        }
    }
    let norm = sq.sqrt();
    if let Some(coef) = clip_factor(norm, max_norm) {
        for v in vars {
            if let Some(g) = grads.remove(v.as_tensor()) {
                grads.insert(v.as_tensor(), (g * coef)?);
            }
        }
    }
    Ok(norm)
}

/// [`clip_grad_norm`] for gradient slices (the written-out update's). Returns the norm before.
pub fn clip_grad_norm_slices<G: AsMut<[f32]>>(grads: &mut [G], max_norm: f64) -> f64 {
    let norm = grads.iter_mut().flat_map(|g| g.as_mut().iter()).map(|&x| x as f64 * x as f64).sum::<f64>().sqrt();
    if let Some(coef) = clip_factor(norm, max_norm) {
        grads.iter_mut().flat_map(|g| g.as_mut().iter_mut()).for_each(|x| *x *= coef as f32);
    }
    norm
}

/// PyTorch's `clip_grad_norm_` factor `max_norm / (norm + 1e-6)`, where it is below 1.
fn clip_factor(norm: f64, max_norm: f64) -> Option<f64> {
    let coef = max_norm / (norm + 1e-6);
    (coef < 1.0).then_some(coef)
}
