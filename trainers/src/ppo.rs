//! PPO (clipped surrogate, Schulman et al. 2017) for discrete actions, as the FAME paper's Atari fast
//! learner uses it: CleanRL's `ppo_atari.py` (which CompoNet's and the paper's code adapt; settings in
//! `fame-official-code.md`, "Atari (ALE v5 modes), PPO"), and CleanRL's `ppo.py` for vector observations.
//!
//! Networks (parameters in PyTorch's layout: convolutions `(out, in, kh, kw)`, linear `(out, in)`;
//! orthogonal weights with gain sqrt(2), actor head 0.01, critic head 1; zero biases):
//!
//! ```text
//! Nature CNN (u8 images (C, H, W), e.g. ALE's (4, 84, 84)):
//!   x / 255 -> conv1 32 8x8/4 -> ReLU -> conv2 64 4x4/2 -> ReLU -> conv3 64 3x3/1 -> ReLU
//!           -> flatten (NCHW order, 3136 on 84x84) -> fc 512 -> ReLU -> actor (A) = logits
//!                                                                  -> critic (1) = value
//! MLP (f32 vectors): actor  obs -> [Linear -> tanh] x k -> actor (A)     separate networks, as
//!                    critic obs -> [Linear -> tanh] x k -> critic (1)    CleanRL's ppo.py
//! ```
//!
//! One update on a rollout of `n_envs x n_steps` steps (CleanRL's order):
//!
//! ```text
//! lr = lr0 (1 - u / U)                    u updates done so far in the schedule, U = total updates
//! A = GAE(gamma, lambda), R = A + V_old   (see [`gae`])
//! for epoch in 1..=E: shuffle; for each minibatch:
//!   A_mb <- (A_mb - mean) / (std + 1e-8)  (per minibatch, unbiased std, when `norm_adv`)
//!   r = exp(log pi(a|s) - log pi_old(a|s))
//!   L_pi = mean max(-A r, -A clip(r, 1 - c, 1 + c))
//!   L_v  = 0.5 mean max((V - R)^2, (V_old + clip(V - V_old, -c_v, c_v) - R)^2)
//!   L    = L_pi - ent_coef mean H(pi) + vf_coef L_v
//!   gradients scaled to global norm <= max_grad_norm (PyTorch's clip_grad_norm_), one Adam step
//! ```
//!
//! The convolutions run as matrix products over image patches: the first layer's patches are built straight
//! from the observation bytes (no gradient needed), the others through a patch op with its own backward
//! (NHWC activations, so no transposes between layers). candle's own `conv2d` backward would also compute a
//! full transposed convolution for the input images; [`PolicyNet::forward_reference`] is the plain
//! `conv2d` path the tests compare against.
//!
//! Randomness comes from [`crate::rng::Rng`] only (weights, action sampling, minibatch shuffles), so a seed
//! fixes a run (candle single-threaded, [`crate::init_threads`]).

use std::cell::RefCell;

use candle_core::backprop::GradStore;
use candle_core::{bail, CpuStorage, CustomOp1, DType, Device, Layout, Result, Shape, Tensor, Var, D};
use fame_envs::{ActionBatch, Dtype, Env, ObsRef, Space};

use crate::adam::{Adam, AdamParams};
pub use crate::componet::Composition;
use crate::componet::{stack, ModuleLayers, Widths};
use crate::learner::{self, Bc, Learner, NetSpec, Policy, Transitions};
use crate::linalg::VarsRead;
use crate::nets::{load_params, NamedParam};
use crate::ppo_grad::{cnn_params, CnnDims, CnnUpdate};
use crate::rng::Rng;
use crate::sac::orthogonal;

/// The network family of a PPO learner.
#[derive(Clone, Debug, PartialEq)]
pub enum PpoNetwork {
    /// The Nature DQN CNN with a shared trunk, for u8 image observations `(C, H, W)` (divided by 255 inside).
    NatureCnn,
    /// Separate actor and critic MLPs with tanh after every hidden layer, for f32 vector observations.
    Mlp { hidden: Vec<usize> },
}

/// Settings of a PPO learner.
#[derive(Clone, Debug, PartialEq)]
pub struct PpoConfig {
    pub network: PpoNetwork,
    pub learning_rate: f64,
    /// Anneal the learning rate linearly to 0 over [`PpoConfig::total_updates`].
    pub anneal_lr: bool,
    pub adam_eps: f64,
    pub n_envs: usize,
    pub n_steps: usize,
    pub n_minibatches: usize,
    pub update_epochs: usize,
    /// Policy ratio clip `c`.
    pub clip_coef: f32,
    /// Value clip `c_v` (CleanRL's `clip_vloss` uses `clip_coef`); `None`: unclipped `0.5 (V - R)^2`.
    pub value_clip: Option<f32>,
    pub ent_coef: f32,
    pub vf_coef: f32,
    pub max_grad_norm: f64,
    pub gamma: f32,
    pub gae_lambda: f32,
    /// Normalise advantages per minibatch.
    pub norm_adv: bool,
    /// Environment steps of the whole run (all envs together): fixes the annealing horizon.
    pub total_steps: u64,
    /// Columns of a progressive network ([`PolicyNet::progressive`]; the ProgressiveNet baseline's task
    /// position + 1) or modules of a CompoNet, else 1.
    pub columns: usize,
    /// How the columns compose: ProgressiveNet's laterals (one column: the plain network) or CompoNet's
    /// modules.
    pub composition: Composition,
    /// With optimiser masks (PackNet's held weights): clip the gradient norm over every gradient and mask
    /// after, so the held weights' gradients count in the norm, as CompoNet's Atari PackNet
    /// (`clip_grad_norm_` then the mask); `false`: mask first, the norm over what trains.
    pub clip_before_masks: bool,
}

impl PpoConfig {
    /// The FAME paper's Atari PPO (CleanRL `ppo_atari.py`): Nature CNN, lr 2.5e-4 annealed to 0, Adam eps
    /// 1e-5, 8 envs x 128 steps, 4 minibatches, 4 epochs, clip 0.1 (value too), entropy 0.01, value coef
    /// 0.5, grad norm 0.5, gamma 0.99, lambda 0.95, 1M steps per task.
    pub fn paper() -> Self {
        PpoConfig {
            network: PpoNetwork::NatureCnn,
            learning_rate: 2.5e-4,
            anneal_lr: true,
            adam_eps: 1e-5,
            n_envs: 8,
            n_steps: 128,
            n_minibatches: 4,
            update_epochs: 4,
            clip_coef: 0.1,
            value_clip: Some(0.1),
            ent_coef: 0.01,
            vf_coef: 0.5,
            max_grad_norm: 0.5,
            gamma: 0.99,
            gae_lambda: 0.95,
            norm_adv: true,
            total_steps: 1_000_000,
            columns: 1,
            composition: Composition::Progressive,
            clip_before_masks: false,
        }
    }

    /// CleanRL's `ppo.py` CartPole settings: 2x64 tanh MLPs, lr 2.5e-4 annealed, 4 envs x 128 steps, clip
    /// 0.2 (value too), entropy 0.01, 4 minibatches, 4 epochs, 500k steps; the rest as [`PpoConfig::paper`].
    pub fn cartpole() -> Self {
        PpoConfig {
            network: PpoNetwork::Mlp { hidden: vec![64, 64] },
            n_envs: 4,
            clip_coef: 0.2,
            value_clip: Some(0.2),
            total_steps: 500_000,
            ..Self::paper()
        }
    }

    /// A preset by name: `paper` or `cartpole`.
    pub fn preset(name: &str) -> std::result::Result<Self, String> {
        match name {
            "paper" => Ok(Self::paper()),
            "cartpole" => Ok(Self::cartpole()),
            other => Err(format!("unknown PPO preset `{other}`: use paper or cartpole")),
        }
    }

    pub fn batch_size(&self) -> usize {
        self.n_envs * self.n_steps
    }

    pub fn minibatch_size(&self) -> usize {
        self.batch_size() / self.n_minibatches
    }

    /// Updates of the whole run, `total_steps / batch_size` (at least 1).
    pub fn total_updates(&self) -> u64 {
        (self.total_steps / self.batch_size() as u64).max(1)
    }

    fn validate(&self) -> std::result::Result<(), String> {
        if self.n_envs == 0 || self.n_steps == 0 || self.n_minibatches == 0 || self.update_epochs == 0 {
            return Err("PpoConfig: n_envs, n_steps, n_minibatches and update_epochs must be > 0".into());
        }
        if !self.batch_size().is_multiple_of(self.n_minibatches) {
            return Err(format!(
                "PpoConfig: batch n_envs * n_steps = {} is not a multiple of n_minibatches = {}",
                self.batch_size(),
                self.n_minibatches
            ));
        }
        if let PpoNetwork::Mlp { hidden } = &self.network {
            if hidden.is_empty() || hidden.contains(&0) {
                return Err(format!("PpoConfig: MLP hidden sizes {hidden:?} must be non-empty and > 0"));
            }
        }
        Ok(())
    }
}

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

/// Index of the largest value, the lowest on ties.
fn argmax(row: &[f32]) -> usize {
    let mut best = 0;
    for (i, &v) in row.iter().enumerate() {
        if v > row[best] {
            best = i;
        }
    }
    best
}

/// Log-softmax of one row into `out` (f64 accumulation).
fn log_softmax_row(row: &[f32], out: &mut [f64]) {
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
/// `d_values (n,)` (overwritten): what the written-out update ([`crate::ppo_grad`]) back-propagates. At a tie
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

// ---------------------------------------------------------------------------------------------------
// Convolution as patches.

/// Patches of `n` CHW byte images divided by 255: rows `(b, oy, ox)`, columns `c * k * k + ky * k + kx`
/// (the order of a `(F, C, k, k)` weight flattened). Allocation-free.
#[allow(clippy::too_many_arguments)]
pub fn im2col_chw_u8(obs: &[u8], n: usize, c: usize, h: usize, w: usize, k: usize, s: usize, out: &mut [f32]) {
    im2col_chw(obs, (n, c, h, w), k, s, out, bytes_to_unit)
}

/// [`im2col_chw_u8`] of images already divided by 255 ([`bytes_to_unit`]): the same values, each pixel
/// converted once rather than once per patch it falls in.
pub(crate) fn im2col_chw_f32(frames: &[f32], (n, c, h, w): (usize, usize, usize, usize), k: usize, s: usize, out: &mut [f32]) {
    // Fixed-size rows for the Nature CNN's 8-wide kernel: a slice copy of a run-time length is a memcpy call.
    im2col_chw(frames, (n, c, h, w), k, s, out, |src, dst| match (<&[f32; 8]>::try_from(src), <&mut [f32; 8]>::try_from(&mut *dst)) {
        (Ok(src), Ok(dst)) => *dst = *src,
        _ => dst.copy_from_slice(src),
    })
}

/// The patches of CHW images, each kernel row of `k` values written by `row(src, dst)`.
fn im2col_chw<T>(src: &[T], (n, c, h, w): (usize, usize, usize, usize), k: usize, s: usize, out: &mut [f32], row: impl Fn(&[T], &mut [f32])) {
    let (oh, ow) = ((h - k) / s + 1, (w - k) / s + 1);
    assert_eq!(src.len(), n * c * h * w, "im2col: image values");
    let kk = c * k * k;
    assert_eq!(out.len(), n * oh * ow * kk, "im2col: output length");
    for (b, img) in src.chunks_exact(c * h * w).enumerate().take(n) {
        for oy in 0..oh {
            for ox in 0..ow {
                let patch = &mut out[((b * oh + oy) * ow + ox) * kk..][..kk];
                for ch in 0..c {
                    for ky in 0..k {
                        row(&img[(ch * h + oy * s + ky) * w + ox * s..][..k], &mut patch[(ch * k + ky) * k..][..k]);
                    }
                }
            }
        }
    }
}

/// `dst = src / 255`; the Nature CNN's 8-wide kernel rows as fixed-size arrays (unrolled and vectorised).
#[inline(always)]
pub(crate) fn bytes_to_unit(src: &[u8], dst: &mut [f32]) {
    match (<&[u8; 8]>::try_from(src), <&mut [f32; 8]>::try_from(&mut *dst)) {
        (Ok(src), Ok(dst)) => {
            for j in 0..8 {
                dst[j] = src[j] as f32 / 255.0;
            }
        }
        _ => {
            for (d, &v) in dst.iter_mut().zip(src) {
                *d = v as f32 / 255.0;
            }
        }
    }
}

/// Patches of `n` NHWC images `src (n, H, W, C)` for a `k x k` kernel of stride `s` into `out (n * OH * OW,
/// k * k * C)`, columns in `(ky, kx, c)` order (each kernel row one contiguous copy). Allocation-free.
pub(crate) fn im2col_nhwc(src: &[f32], (n, h, w, c): (usize, usize, usize, usize), k: usize, s: usize, out: &mut [f32]) {
    let (oh, ow) = ((h - k) / s + 1, (w - k) / s + 1);
    let (kc, kk) = (k * c, k * k * c);
    assert_eq!(src.len(), n * h * w * c, "im2col: input length");
    assert!(out.len() >= n * oh * ow * kk, "im2col: output length");
    for b in 0..n {
        for oy in 0..oh {
            for ox in 0..ow {
                let row = &mut out[((b * oh + oy) * ow + ox) * kk..][..kk];
                for ky in 0..k {
                    let base = ((b * h + oy * s + ky) * w + ox * s) * c;
                    row[ky * kc..(ky + 1) * kc].copy_from_slice(&src[base..base + kc]);
                }
            }
        }
    }
}

/// The adjoint of [`im2col_nhwc`]: sums patch gradients `src (n * OH * OW, k * k * C)` into `out (n, H, W,
/// C)`, which it overwrites. Allocation-free.
pub(crate) fn col2im_nhwc(src: &[f32], (n, h, w, c): (usize, usize, usize, usize), k: usize, s: usize, out: &mut [f32]) {
    let (oh, ow) = ((h - k) / s + 1, (w - k) / s + 1);
    let (kc, kk) = (k * c, k * k * c);
    assert!(src.len() >= n * oh * ow * kk, "col2im: input length");
    let out = &mut out[..n * h * w * c];
    out.fill(0.0);
    for b in 0..n {
        for oy in 0..oh {
            for ox in 0..ow {
                let row = &src[((b * oh + oy) * ow + ox) * kk..][..kk];
                for ky in 0..k {
                    let base = ((b * h + oy * s + ky) * w + ox * s) * c;
                    for (d, &g) in out[base..base + kc].iter_mut().zip(&row[ky * kc..(ky + 1) * kc]) {
                        *d += g;
                    }
                }
            }
        }
    }
}

/// Patches of an NHWC f32 tensor `(n, H, W, C)` into `(n * OH * OW, k * k * C)`, columns in `(ky, kx, c)`
/// order (so each kernel row is one contiguous copy); backward: [`Col2ImNhwc`].
struct Im2ColNhwc {
    k: usize,
    s: usize,
}

/// Sums patch gradients `(n * OH * OW, k * k * C)` back into `(n, H, W, C)`.
struct Col2ImNhwc {
    k: usize,
    s: usize,
    dims: (usize, usize, usize, usize),
}

impl CustomOp1 for Im2ColNhwc {
    fn name(&self) -> &'static str {
        "fame-im2col-nhwc"
    }

    fn cpu_fwd(&self, storage: &CpuStorage, layout: &Layout) -> Result<(CpuStorage, Shape)> {
        let (n, h, w, c) = layout.shape().dims4()?;
        let CpuStorage::F32(data) = storage else { bail!("fame-im2col: f32 only") };
        let Some((o0, o1)) = layout.contiguous_offsets() else { bail!("fame-im2col: contiguous input only") };
        let (k, s) = (self.k, self.s);
        let (oh, ow) = ((h - k) / s + 1, (w - k) / s + 1);
        let kk = k * k * c;
        let mut out = vec![0f32; n * oh * ow * kk];
        im2col_nhwc(&data[o0..o1], (n, h, w, c), k, s, &mut out);
        Ok((CpuStorage::F32(out), Shape::from((n * oh * ow, kk))))
    }

    fn bwd(&self, arg: &Tensor, _res: &Tensor, grad_res: &Tensor) -> Result<Option<Tensor>> {
        let op = Col2ImNhwc { k: self.k, s: self.s, dims: arg.dims4()? };
        Ok(Some(grad_res.contiguous()?.apply_op1(op)?))
    }
}

impl CustomOp1 for Col2ImNhwc {
    fn name(&self) -> &'static str {
        "fame-col2im-nhwc"
    }

    fn cpu_fwd(&self, storage: &CpuStorage, layout: &Layout) -> Result<(CpuStorage, Shape)> {
        let (n, h, w, c) = self.dims;
        let CpuStorage::F32(data) = storage else { bail!("fame-col2im: f32 only") };
        let Some((o0, o1)) = layout.contiguous_offsets() else { bail!("fame-col2im: contiguous input only") };
        let src = &data[o0..o1];
        let (k, s) = (self.k, self.s);
        let (oh, ow) = ((h - k) / s + 1, (w - k) / s + 1);
        let kk = k * k * c;
        if src.len() != n * oh * ow * kk {
            bail!("fame-col2im: {} values for {n}x{oh}x{ow} patches of {kk}", src.len());
        }
        let mut out = vec![0f32; n * h * w * c];
        col2im_nhwc(src, (n, h, w, c), k, s, &mut out);
        Ok((CpuStorage::F32(out), Shape::from((n, h, w, c))))
    }
}

/// `patches @ W^T` for constant `patches (rows, K)` and the weight `W (F, K)` as the op's argument, so the
/// backward computes only `grad_W = grad^T @ patches` (candle's matmul would also form the patches'
/// gradient, as large as the patches).
struct ConstPatchesMatmul {
    patches: Tensor,
}

impl CustomOp1 for ConstPatchesMatmul {
    fn name(&self) -> &'static str {
        "fame-const-patches-matmul"
    }

    fn cpu_fwd(&self, storage: &CpuStorage, layout: &Layout) -> Result<(CpuStorage, Shape)> {
        let (f, k) = layout.shape().dims2()?;
        let CpuStorage::F32(data) = storage else { bail!("fame-const-matmul: f32 only") };
        let Some((o0, o1)) = layout.contiguous_offsets() else { bail!("fame-const-matmul: contiguous weight only") };
        let w = Tensor::from_slice(&data[o0..o1], (f, k), &Device::Cpu)?;
        let out = self.patches.matmul(&w.t()?)?;
        let shape = out.shape().clone();
        Ok((CpuStorage::F32(out.flatten_all()?.to_vec1()?), shape))
    }

    fn bwd(&self, _arg: &Tensor, _res: &Tensor, grad_res: &Tensor) -> Result<Option<Tensor>> {
        Ok(Some(grad_res.t()?.matmul(&self.patches)?))
    }
}

// ---------------------------------------------------------------------------------------------------
// Networks.

/// A layer: a weight in PyTorch's layout and, but for a progressive network's lateral adapters, a bias.
#[derive(Debug)]
pub(crate) struct Layer {
    pub(crate) name: String,
    pub(crate) shape: Vec<usize>, // weight shape
    w: Var,
    b: Option<Var>,
}

/// Where a fresh layer's weights come from: drawn from a generator, or zeros for a network whose parameters
/// are loaded next ([`PolicyNet::from_parameters`]: no orthogonalisation of the Nature CNN's 512 x 3136 fc,
/// ~1.5 s, per column only to overwrite it).
pub(crate) enum Init<'a> {
    Draw(&'a mut Rng),
    Zeros,
}

impl Init<'_> {
    fn orthogonal(&mut self, rows: usize, cols: usize, gain: f64) -> Vec<f32> {
        match self {
            Init::Draw(rng) => orthogonal(rows, cols, gain, rng),
            Init::Zeros => vec![0.0; rows * cols],
        }
    }

    /// `n` values uniform in +-`bound`.
    fn uniform(&mut self, n: usize, bound: f64) -> Vec<f32> {
        match self {
            Init::Draw(rng) => (0..n).map(|_| ((rng.uniform() * 2.0 - 1.0) * bound) as f32).collect(),
            Init::Zeros => vec![0.0; n],
        }
    }
}

impl Layer {
    /// A weight of `shape` (`(out, in)` or `(out, in, k, k)`), orthogonal over `(out, prod(rest))`, and a
    /// zero bias.
    pub(crate) fn new(name: &str, shape: &[usize], gain: f64, init: &mut Init, dev: &Device) -> Result<Self> {
        let mut l = Self::lateral(name, shape, gain, init, dev)?;
        l.b = Some(Var::from_tensor(&Tensor::zeros(shape[0], DType::F32, dev)?)?);
        Ok(l)
    }

    /// The same weight without a bias (a lateral adapter).
    pub(crate) fn lateral(name: &str, shape: &[usize], gain: f64, init: &mut Init, dev: &Device) -> Result<Self> {
        let fan: usize = shape[1..].iter().product();
        let w = init.orthogonal(shape[0], fan, gain);
        Ok(Layer { name: name.to_string(), shape: shape.to_vec(), w: Var::from_tensor(&Tensor::from_vec(w, shape, dev)?)?, b: None })
    }

    /// PyTorch's default `nn.Linear` initialisation: weight and bias uniform in +-1/sqrt(fan_in).
    pub(crate) fn torch_default(name: &str, shape: &[usize], init: &mut Init, dev: &Device) -> Result<Self> {
        let fan: usize = shape[1..].iter().product();
        let bound = 1.0 / (fan as f64).sqrt();
        let w = Tensor::from_vec(init.uniform(shape.iter().product(), bound), shape, dev)?;
        let b = Tensor::from_vec(init.uniform(shape[0], bound), shape[0], dev)?;
        Ok(Layer { name: name.to_string(), shape: shape.to_vec(), w: Var::from_tensor(&w)?, b: Some(Var::from_tensor(&b)?) })
    }

    /// `x + b` (`x` unchanged without a bias).
    fn add_bias(&self, x: Tensor) -> Result<Tensor> {
        match &self.b {
            Some(b) => x.broadcast_add(b.as_tensor()),
            None => Ok(x),
        }
    }

    pub(crate) fn linear(&self, x: &Tensor) -> Result<Tensor> {
        self.add_bias(x.matmul(&self.w.as_tensor().t()?)?)
    }

    /// The weight as `(F, C * k * k)`.
    fn w2(&self) -> Result<Tensor> {
        self.w.as_tensor().reshape((self.shape[0], self.shape[1..].iter().product::<usize>()))
    }

    /// A convolution weight `(F, C, k, k)` as `(F, k * k * C)`, the column order of [`Im2ColNhwc`].
    fn w2_hwc(&self) -> Result<Tensor> {
        let f = self.shape[0];
        self.w.as_tensor().permute((0, 2, 3, 1))?.contiguous()?.reshape((f, self.shape[1..].iter().product::<usize>()))
    }

    pub(crate) fn shapes(&self) -> Vec<(String, Vec<usize>)> {
        let mut s = vec![(format!("{}.weight", self.name), self.shape.clone())];
        if self.b.is_some() {
            s.push((format!("{}.bias", self.name), vec![self.shape[0]]));
        }
        s
    }

    pub(crate) fn vars(&self) -> Vec<&Var> {
        std::iter::once(&self.w).chain(&self.b).collect()
    }
}

/// The Nature CNN's convolutions: (out channels, kernel, stride).
pub const NATURE_CONVS: [(usize, usize, usize); 3] = [(32, 8, 4), (64, 4, 2), (64, 3, 1)];
/// Width of the Nature CNN's hidden layer.
pub const NATURE_HIDDEN: usize = 512;

/// Spatial sizes after each Nature convolution of an `h x w` image (`None` if the image is too small).
pub fn nature_sizes(h: usize, w: usize) -> Option<[(usize, usize); 3]> {
    let mut out = [(0, 0); 3];
    let (mut h, mut w) = (h, w);
    for (i, &(_, k, s)) in NATURE_CONVS.iter().enumerate() {
        if h < k || w < k {
            return None;
        }
        h = (h - k) / s + 1;
        w = (w - k) / s + 1;
        out[i] = (h, w);
    }
    Some(out)
}

/// One column of the network: the whole PPO network of one task. A progressive network (Rusu et al. 2016,
/// [`PolicyNet::progressive`]) has one per task, each with lateral adapters from the earlier columns; a
/// CompoNet ([`crate::componet`]) one module per task, each a column with its module's layers.
#[derive(Debug)]
struct Column {
    /// CNN: conv1, conv2, conv3, fc; MLP: the actor's hidden layers.
    trunk: Vec<Layer>,
    /// MLP only: the critic's hidden layers.
    critic_trunk: Vec<Layer>,
    actor: Layer,
    critic: Layer,
    /// `laterals[j]`: the adapters from column j, one into every trunk layer but the first and, as
    /// `composition` says, into the heads.
    laterals: Vec<Laterals>,
    /// A CompoNet module's internal policy and attention heads (its `actor` is the internal policy's output).
    module: Option<ModuleLayers>,
}

/// A column's lateral adapters from one earlier column (weights without bias): `trunk[i]` reads that
/// column's input of trunk layer i + 1 and adds into this column's (for the CNN's conv2 and conv3 a
/// convolution of the layer's kernel and stride over its activations, for fc its flattened conv3); `heads`
/// read its features ([`Composition::Progressive`]; none with [`Composition::ProgressiveTrunk`]).
#[derive(Debug)]
struct Laterals {
    trunk: Vec<Layer>,
    critic_trunk: Vec<Layer>,
    heads: Option<HeadLaterals>,
}

/// The adapters from an earlier column's features into the actor and critic heads.
#[derive(Debug)]
struct HeadLaterals {
    actor: Layer,
    critic: Layer,
}

impl Column {
    /// Fresh column `k` whose parameter names start with `prefix` (`""` for the network's last column,
    /// `col{k}.` for an earlier one): with laterals from the `k` earlier columns (progressive), or as
    /// CompoNet's module k.
    fn new(
        network: &PpoNetwork,
        obs_shape: &[usize],
        actions: usize,
        prefix: &str,
        k: usize,
        composition: Composition,
        init: &mut Init,
        dev: &Device,
    ) -> std::result::Result<Self, String> {
        let earlier = if composition.has_laterals() { k } else { 0 };
        let e = |e: candle_core::Error| e.to_string();
        let sqrt2 = std::f64::consts::SQRT_2;
        // (name, weight shape, gain) of the trunks' layers, then the features' width.
        let (trunk, critic_trunk, feat): (Vec<(String, Vec<usize>)>, Vec<(String, Vec<usize>)>, usize) = match network {
            PpoNetwork::NatureCnn => {
                let [c, h, w] = obs_shape else {
                    return Err(format!("Nature CNN needs image observations (C, H, W), got shape {obs_shape:?}"));
                };
                let sizes = nature_sizes(*h, *w).ok_or_else(|| format!("Nature CNN: image {h}x{w} is too small (needs at least 36x36)"))?;
                let mut layers = Vec::new();
                let mut cin = *c;
                for (i, &(f, k, _)) in NATURE_CONVS.iter().enumerate() {
                    layers.push((format!("conv{}", i + 1), vec![f, cin, k, k]));
                    cin = f;
                }
                layers.push(("fc".into(), vec![NATURE_HIDDEN, cin * sizes[2].0 * sizes[2].1]));
                (layers, Vec::new(), NATURE_HIDDEN)
            }
            PpoNetwork::Mlp { hidden } => {
                let [d] = obs_shape else { return Err(format!("the MLP needs vector observations (d,), got shape {obs_shape:?}")) };
                let make = |prefix: &str| {
                    let ins = std::iter::once(*d).chain(hidden.iter().copied());
                    hidden.iter().zip(ins).enumerate().map(|(i, (&hd, inp))| (format!("{prefix}_fc{}", i + 1), vec![hd, inp])).collect::<Vec<_>>()
                };
                (make("actor"), make("critic"), *hidden.last().unwrap())
            }
        };
        let layers = |spec: &[(String, Vec<usize>)], init: &mut Init| -> std::result::Result<Vec<Layer>, String> {
            spec.iter().map(|(n, s)| Layer::new(&format!("{prefix}{n}"), s, sqrt2, init, dev).map_err(e)).collect()
        };
        let trunk_layers = layers(&trunk, init)?;
        let critic_layers = layers(&critic_trunk, init)?;
        let actor = Layer::new(&format!("{prefix}actor"), &[actions, feat], 0.01, init, dev).map_err(e)?;
        let critic = Layer::new(&format!("{prefix}critic"), &[1, feat], 1.0, init, dev).map_err(e)?;
        // Each adapter as the layer it adds into: its input width, its gain.
        let mut laterals = Vec::with_capacity(earlier);
        for j in 0..earlier {
            let lat = |spec: &[(String, Vec<usize>)], init: &mut Init| -> std::result::Result<Vec<Layer>, String> {
                spec[spec.len().min(1)..].iter().map(|(n, s)| Layer::lateral(&format!("{prefix}lateral{j}.{n}"), s, sqrt2, init, dev).map_err(e)).collect()
            };
            let (t, c) = (lat(&trunk, init)?, lat(&critic_trunk, init)?);
            let heads = if composition.head_laterals() {
                let actor = Layer::lateral(&format!("{prefix}lateral{j}.actor"), &[actions, feat], 0.01, init, dev).map_err(e)?;
                let critic = Layer::lateral(&format!("{prefix}lateral{j}.critic"), &[1, feat], 1.0, init, dev).map_err(e)?;
                Some(HeadLaterals { actor, critic })
            } else {
                None
            };
            laterals.push(Laterals { trunk: t, critic_trunk: c, heads });
        }
        let module = match composition {
            Composition::Progressive | Composition::ProgressiveTrunk => None,
            Composition::CompoNet => {
                let widths = Widths { input: feat, d: feat, a: actions, hidden_layers: 1 };
                Some(ModuleLayers::new(prefix, k, widths, sqrt2, init, dev).map_err(e)?)
            }
        };
        Ok(Column { trunk: trunk_layers, critic_trunk: critic_layers, actor, critic, laterals, module })
    }

    /// Its layers, a CompoNet module's, then its laterals' (the order of the parameters).
    fn layers<'a>(&'a self) -> impl Iterator<Item = &'a Layer> {
        let own = self.trunk.iter().chain(&self.critic_trunk).chain([&self.actor, &self.critic]);
        let module = self.module.iter().flat_map(|m| m.layers());
        let heads = |l: &'a Laterals| l.heads.iter().flat_map(|h| [&h.actor, &h.critic]);
        own.chain(module).chain(self.laterals.iter().flat_map(move |l| l.trunk.iter().chain(&l.critic_trunk).chain(heads(l))))
    }
}

/// What a column's forward pass leaves for the laterals of later columns: the input of every trunk layer
/// but the first (CNN: conv2's and conv3's patches, fc's flattened conv3), and the features the heads read.
struct ColumnActs {
    trunk_in: Vec<Tensor>,
    critic_in: Vec<Tensor>,
    features: Tensor,
    critic_features: Tensor,
}

impl ColumnActs {
    /// The same values cut from the graph: an earlier column is held, so nothing flows back into it.
    fn detach(self) -> ColumnActs {
        let d = |v: Vec<Tensor>| v.into_iter().map(|t| t.detach()).collect();
        ColumnActs { trunk_in: d(self.trunk_in), critic_in: d(self.critic_in), features: self.features.detach(), critic_features: self.critic_features.detach() }
    }
}

/// The policy and value network of a PPO learner; a progressive network when it has several columns.
#[derive(Debug)]
pub struct PolicyNet {
    network: PpoNetwork,
    obs_shape: Vec<usize>,
    actions: usize,
    /// One column per task of a progressive network or CompoNet (else one); the last is the one that
    /// trains, the earlier ones are held.
    columns: Vec<Column>,
    composition: Composition,
}

impl PolicyNet {
    /// A fresh network for observations of `obs_shape` (`[C, H, W]` for the CNN, `[d]` for the MLP) and
    /// `actions` discrete actions.
    pub fn new(network: &PpoNetwork, obs_shape: &[usize], actions: usize, rng: &mut Rng, dev: &Device) -> std::result::Result<Self, String> {
        Self::progressive(network, obs_shape, actions, 1, rng, dev)
    }

    /// A progressive network (Rusu et al., "Progressive Neural Networks", 2016) of `columns` columns, each
    /// the network of [`PolicyNet::new`], column k with lateral adapters from columns 0..k into each of its
    /// layers but each trunk's first:
    ///
    /// ```text
    /// h_i^(k) = f(W_i^(k) h_{i-1}^(k) + b_i^(k) + sum_{j<k} U_i^(k:j) h_{i-1}^(j))      (heads: f = identity)
    /// ```
    ///
    /// The last column trains ([`PolicyNet::vars`]); the earlier ones are held, their activations cut from
    /// the graph. Parameters of column k < last are named `col{k}.<name>`, its adapters from column j
    /// `col{k}.lateral{j}.<layer>.weight`; the last column's are the plain network's names and
    /// `lateral{j}.<layer>.weight`. Adapters start as the layer they add into (orthogonal, the layer's gain).
    /// One column is exactly [`PolicyNet::new`]'s network (the same draws).
    pub fn progressive(network: &PpoNetwork, obs_shape: &[usize], actions: usize, columns: usize, rng: &mut Rng, dev: &Device) -> std::result::Result<Self, String> {
        Self::composed(network, obs_shape, actions, columns, Composition::Progressive, rng, dev)
    }

    /// A network of `columns` columns composed as `composition`: [`PolicyNet::progressive`], or a CompoNet
    /// of that many modules ([`crate::componet`]), module k drawn after modules `0..k`.
    pub fn composed(
        network: &PpoNetwork,
        obs_shape: &[usize],
        actions: usize,
        columns: usize,
        composition: Composition,
        rng: &mut Rng,
        dev: &Device,
    ) -> std::result::Result<Self, String> {
        Self::build(network, obs_shape, actions, columns, composition, &mut Init::Draw(rng), dev)
    }

    fn build(
        network: &PpoNetwork,
        obs_shape: &[usize],
        actions: usize,
        columns: usize,
        composition: Composition,
        init: &mut Init,
        dev: &Device,
    ) -> std::result::Result<Self, String> {
        if actions == 0 {
            return Err("PPO network: zero actions".into());
        }
        if columns == 0 {
            return Err("PPO network: zero columns".into());
        }
        let cols = (0..columns)
            .map(|k| Column::new(network, obs_shape, actions, &column_prefix(k, columns), k, composition, init, dev))
            .collect::<std::result::Result<Vec<_>, String>>()?;
        Ok(PolicyNet { network: network.clone(), obs_shape: obs_shape.to_vec(), actions, columns: cols, composition })
    }

    /// A fresh network of this one's shape (weights drawn from `rng`).
    pub fn like(&self, rng: &mut Rng) -> std::result::Result<Self, String> {
        Self::composed(&self.network, &self.obs_shape, self.actions, self.columns.len(), self.composition, rng, self.current().actor.w.device())
    }

    /// Whether it is the plain network: one column, no CompoNet module.
    pub fn is_plain(&self) -> bool {
        self.columns.len() == 1 && self.composition.has_laterals()
    }

    pub fn composition(&self) -> Composition {
        self.composition
    }

    fn current(&self) -> &Column {
        self.columns.last().expect("a network has a column")
    }

    /// What the network is, as its checkpoint card records it.
    pub fn net_spec(&self) -> NetSpec {
        let (obs_shape, actions, columns, composition) = (self.obs_shape.clone(), self.actions, self.columns.len(), self.composition);
        match &self.network {
            PpoNetwork::NatureCnn => NetSpec::PpoNatureCnn { obs_shape, hidden: NATURE_HIDDEN, actions, columns, composition },
            PpoNetwork::Mlp { hidden } => NetSpec::PpoMlp { activation: "tanh".into(), obs_shape, hidden: hidden.clone(), actions, columns, composition },
        }
    }

    /// A network of the given shape with the given parameters (names of [`PolicyNet::parameter_shapes`]).
    pub fn from_parameters(
        network: &PpoNetwork,
        obs_shape: &[usize],
        actions: usize,
        (columns, composition): (usize, Composition),
        params: &[NamedParam],
    ) -> std::result::Result<Self, String> {
        let net = PolicyNet::build(network, obs_shape, actions, columns, composition, &mut Init::Zeros, &Device::Cpu)?;
        net.load_named_parameters(params)?;
        Ok(net)
    }

    pub fn network(&self) -> &PpoNetwork {
        &self.network
    }
    pub fn obs_shape(&self) -> &[usize] {
        &self.obs_shape
    }
    pub fn obs_len(&self) -> usize {
        self.obs_shape.iter().product()
    }
    pub fn actions(&self) -> usize {
        self.actions
    }
    /// Width of the features the heads read: the Nature CNN's hidden layer, the MLP's last.
    pub fn feature_width(&self) -> usize {
        match &self.network {
            PpoNetwork::NatureCnn => NATURE_HIDDEN,
            PpoNetwork::Mlp { hidden } => *hidden.last().expect("validated: the MLP has hidden layers"),
        }
    }

    /// Columns: 1, or a progressive network's or CompoNet's tasks so far.
    pub fn columns(&self) -> usize {
        self.columns.len()
    }

    /// Every layer: the last column's (with its laterals) first, then the earlier columns' in order.
    fn layers(&self) -> impl Iterator<Item = &Layer> {
        let (last, earlier) = self.columns.split_last().expect("a network has a column");
        last.layers().chain(earlier.iter().flat_map(|c| c.layers()))
    }

    /// The variables that train, for an optimiser: the last column's and its laterals' (in the order of
    /// [`PolicyNet::named_parameters`], whose first they are).
    pub fn vars(&self) -> Vec<Var> {
        self.current().layers().flat_map(|l| l.vars()).cloned().collect()
    }

    /// Names and shapes of the parameters: CNN `conv1..3`, `fc`, `actor`, `critic`; MLP `actor_fc1..`,
    /// `critic_fc1..`, `actor`, `critic`; each `.weight` then `.bias` (see [`PolicyNet::progressive`] for
    /// the laterals and earlier columns).
    pub fn parameter_shapes(&self) -> Vec<(String, Vec<usize>)> {
        self.layers().flat_map(|l| l.shapes()).collect()
    }

    pub fn parameter_count(&self) -> usize {
        self.parameter_shapes().iter().map(|(_, s)| s.iter().product::<usize>()).sum()
    }

    pub fn named_parameters(&self) -> Result<Vec<NamedParam>> {
        let mut out = Vec::new();
        for l in self.layers() {
            for ((name, shape), var) in l.shapes().into_iter().zip(l.vars()) {
                out.push(NamedParam { name, shape, data: var.as_tensor().flatten_all()?.to_vec1()? });
            }
        }
        Ok(out)
    }

    /// Every variable, in the order of [`PolicyNet::named_parameters`].
    fn all_vars(&self) -> Vec<&Var> {
        self.layers().flat_map(|l| l.vars()).collect()
    }

    /// Loads every parameter of this network from `params` (all names required with their shapes; checked
    /// before anything changes).
    pub fn load_named_parameters(&self, params: &[NamedParam]) -> std::result::Result<(), String> {
        let targets = self.parameter_shapes().into_iter().zip(self.all_vars()).map(|((name, shape), var)| (name, shape, var)).collect();
        load_params(targets, params)
    }

    /// Copies every parameter of `other` (same shapes).
    pub fn copy_from(&self, other: &PolicyNet) -> Result<()> {
        assert_eq!(self.parameter_shapes(), other.parameter_shapes(), "copy_from: different networks");
        for (d, s) in self.all_vars().iter().zip(other.all_vars()) {
            d.set(&s.as_tensor().copy()?)?;
        }
        Ok(())
    }

    fn check_obs(&self, obs: ObsRef<'_>, n: usize) -> Result<()> {
        let len = n * self.obs_len();
        match (obs, &self.network) {
            (ObsRef::U8(x), PpoNetwork::NatureCnn) if x.len() == len => Ok(()),
            (ObsRef::F32(x), PpoNetwork::Mlp { .. }) if x.len() == len => Ok(()),
            (ObsRef::U8(x), PpoNetwork::NatureCnn) => {
                bail!("PPO network: {} observation bytes for {n} observations of {:?}", x.len(), self.obs_shape)
            }
            (ObsRef::F32(x), PpoNetwork::Mlp { .. }) => {
                bail!("PPO network: {} observation values for {n} observations of {:?}", x.len(), self.obs_shape)
            }
            (ObsRef::U8(_), _) => bail!("PPO network: u8 observations need the Nature CNN"),
            (ObsRef::F32(_), _) => bail!("PPO network: f32 observations need the MLP"),
        }
    }

    /// `(logits (n, A), values (n,))` of `n` observations; differentiable in the parameters. `scratch`
    /// holds the first layer's patches (CNN). The columns run in order, each reading the earlier ones'
    /// activations through its laterals; only the last one's heads are computed.
    fn forward_with(&self, obs: ObsRef<'_>, n: usize, scratch: &mut Vec<f32>) -> Result<(Tensor, Tensor)> {
        self.check_obs(obs, n)?;
        let dev = self.current().actor.w.device();
        let input = match obs {
            ObsRef::U8(x) => {
                let [c, h, w] = self.obs_shape[..] else { unreachable!() };
                let (_, k1, s1) = NATURE_CONVS[0];
                let sizes = nature_sizes(h, w).expect("checked at construction");
                let rows = n * sizes[0].0 * sizes[0].1;
                scratch.resize(rows * c * k1 * k1, 0.0);
                im2col_chw_u8(x, n, c, h, w, k1, s1, scratch);
                Tensor::from_slice(scratch.as_slice(), (rows, c * k1 * k1), dev)?
            }
            ObsRef::F32(x) => Tensor::from_slice(x, (n, self.obs_len()), dev)?,
        };
        if self.composition == Composition::CompoNet {
            return self.componet_forward(&input, n);
        }
        let mut earlier: Vec<ColumnActs> = Vec::with_capacity(self.columns.len() - 1);
        for col in &self.columns[..self.columns.len() - 1] {
            earlier.push(self.column_forward(col, &input, n, &earlier)?.detach());
        }
        let last = self.column_forward(self.current(), &input, n, &earlier)?;
        let head = |layer: &Layer, features: &Tensor, pick: fn(&HeadLaterals) -> &Layer, read: fn(&ColumnActs) -> &Tensor| -> Result<Tensor> {
            let mut z = layer.linear(features)?;
            for (lat, acts) in self.current().laterals.iter().zip(&earlier) {
                if let Some(h) = &lat.heads {
                    z = (z + read(acts).matmul(&pick(h).w.as_tensor().t()?)?)?;
                }
            }
            Ok(z)
        };
        let logits = head(&self.current().actor, &last.features, |l| &l.actor, |a| &a.features)?;
        let values = head(&self.current().critic, &last.critic_features, |l| &l.critic, |a| &a.critic_features)?;
        Ok((logits, values.squeeze(1)?))
    }

    /// A CompoNet's `(logits, values)`: the modules in order, each held one's probabilities stacked for
    /// the later ones (cut from the graph), the last module's logits and its critic's values.
    fn componet_forward(&self, input: &Tensor, n: usize) -> Result<(Tensor, Tensor)> {
        let mut phi: Option<Tensor> = None;
        let (last, earlier) = self.columns.split_last().expect("a network has a column");
        let logits = |col: &Column, acts: &ColumnActs, phi: Option<&Tensor>| {
            col.module.as_ref().expect("a CompoNet column is a module").output(&|x| col.actor.linear(x), &acts.features, phi)
        };
        for col in earlier {
            let acts = self.column_forward(col, input, n, &[])?;
            let probs = candle_nn::ops::softmax(&logits(col, &acts, phi.as_ref())?, D::Minus1)?;
            phi = Some(stack(phi, &probs)?);
        }
        let acts = self.column_forward(last, input, n, &[])?;
        let values = last.critic.linear(&acts.critic_features)?.squeeze(1)?;
        Ok((logits(last, &acts, phi.as_ref())?, values))
    }

    /// One column's trunks on `input` (the first layer's patches, or the observation vectors), with the
    /// laterals from the `earlier` columns' activations.
    fn column_forward(&self, col: &Column, input: &Tensor, n: usize, earlier: &[ColumnActs]) -> Result<ColumnActs> {
        // z + the laterals into trunk layer i (i >= 1) from every earlier column's input of that layer.
        let lateral = |mut z: Tensor, i: usize, critic: bool, hwc: bool| -> Result<Tensor> {
            for (lat, acts) in col.laterals.iter().zip(earlier) {
                let (u, x) = if critic { (&lat.critic_trunk[i - 1], &acts.critic_in[i - 1]) } else { (&lat.trunk[i - 1], &acts.trunk_in[i - 1]) };
                let w = if hwc { u.w2_hwc()? } else { u.w.as_tensor().clone() };
                z = (z + x.matmul(&w.t()?)?)?;
            }
            Ok(z)
        };
        match self.network {
            PpoNetwork::NatureCnn => {
                let [_, h, w] = self.obs_shape[..] else { unreachable!() };
                let sizes = nature_sizes(h, w).expect("checked at construction");
                let l1 = &col.trunk[0];
                let mut a = l1.add_bias(l1.w2()?.apply_op1(ConstPatchesMatmul { patches: input.clone() })?)?.relu()?;
                let mut trunk_in = Vec::with_capacity(3);
                for (i, l) in col.trunk[1..3].iter().enumerate() {
                    let (f_prev, _, _) = NATURE_CONVS[i];
                    let (hh, ww) = sizes[i];
                    let (_, k, s) = NATURE_CONVS[i + 1];
                    let p = a.reshape((n, hh, ww, f_prev))?.apply_op1(Im2ColNhwc { k, s })?;
                    let z = l.add_bias(p.matmul(&l.w2_hwc()?.t()?)?)?;
                    a = lateral(z, i + 1, false, true)?.relu()?;
                    trunk_in.push(p);
                }
                // (n * P, F) NHWC -> (n, F * P) in PyTorch's NCHW flatten order.
                let (f3, p3) = (NATURE_CONVS[2].0, sizes[2].0 * sizes[2].1);
                let flat = a.reshape((n, p3, f3))?.transpose(1, 2)?.contiguous()?.reshape((n, f3 * p3))?;
                let hid = lateral(col.trunk[3].linear(&flat)?, 3, false, false)?.relu()?;
                trunk_in.push(flat);
                Ok(ColumnActs { trunk_in, critic_in: Vec::new(), features: hid.clone(), critic_features: hid })
            }
            PpoNetwork::Mlp { .. } => {
                let run = |layers: &[Layer], critic: bool| -> Result<(Vec<Tensor>, Tensor)> {
                    let mut a = input.clone();
                    let mut ins = Vec::new();
                    for (i, l) in layers.iter().enumerate() {
                        let z = l.linear(&a)?;
                        let z = if i == 0 { z } else { lateral(z, i, critic, false)? };
                        if i > 0 {
                            ins.push(a);
                        }
                        a = z.tanh()?;
                    }
                    Ok((ins, a))
                };
                let (trunk_in, features) = run(&col.trunk, false)?;
                let (critic_in, critic_features) = run(&col.critic_trunk, true)?;
                Ok(ColumnActs { trunk_in, critic_in, features, critic_features })
            }
        }
    }

    /// `(logits (n, A), values (n,))` of `n` observations (differentiable in the parameters).
    pub fn forward(&self, obs: ObsRef<'_>, n: usize) -> Result<(Tensor, Tensor)> {
        self.forward_with(obs, n, &mut Vec::new())
    }

    /// The same as [`PolicyNet::forward`] through candle's `conv2d` on the NCHW float tensor (CNN of one
    /// column; the MLP path is the same): the reference the patch path is tested against.
    pub fn forward_reference(&self, obs: ObsRef<'_>, n: usize) -> Result<(Tensor, Tensor)> {
        let ObsRef::U8(x) = obs else { return self.forward(obs, n) };
        if !self.is_plain() {
            bail!("PPO network: the conv2d reference is of the plain network");
        }
        self.check_obs(obs, n)?;
        let col = self.current();
        let dev = col.actor.w.device();
        let [c, h, w] = self.obs_shape[..] else { unreachable!() };
        let mut a = (Tensor::from_slice(x, (n, c, h, w), dev)?.to_dtype(DType::F32)? / 255.0)?;
        for (l, &(f, _, s)) in col.trunk[..3].iter().zip(&NATURE_CONVS) {
            let b = l.b.as_ref().expect("a trunk layer has a bias");
            a = a.conv2d(l.w.as_tensor(), 0, s, 1, 1)?.broadcast_add(&b.as_tensor().reshape((1, f, 1, 1))?)?.relu()?;
        }
        let hid = col.trunk[3].linear(&a.flatten_from(1)?)?.relu()?;
        Ok((col.actor.linear(&hid)?, col.critic.linear(&hid)?.squeeze(1)?))
    }
}

/// The name prefix of column `k` of a network of `columns` columns (the last one's names are plain).
pub fn column_prefix(k: usize, columns: usize) -> String {
    if k + 1 == columns {
        String::new()
    } else {
        format!("col{k}.")
    }
}

/// The earlier column a parameter of a progressive network is of (`col{k}.*`); `None`: the last column's
/// (plain names and `lateral{j}.*`).
fn earlier_column(name: &str) -> Option<usize> {
    name.strip_prefix("col")?.split_once('.')?.0.parse().ok()
}

/// The parameters of a network of `stored_columns + 1` columns that goes on from a stored one of
/// `stored_columns` (ProgressiveNet's and CompoNet's next task): the stored network's columns, its last one
/// now named as column `stored_columns - 1` (held from now on), and the last column of `fresh` (a fresh
/// network of the new size) with its adapters from all of them.
pub fn grow_columns(stored: &[NamedParam], fresh: &[NamedParam], stored_columns: usize) -> Vec<NamedParam> {
    grow_columns_in("", stored, fresh, stored_columns)
}

/// [`grow_columns`] for columns whose names are under `scope` (`""` for a PPO network, `actor.` for a SAC
/// agent's CompoNet actor); the names outside it (a SAC agent's critics and temperature) are the new
/// task's, from `fresh`.
pub fn grow_columns_in(scope: &str, stored: &[NamedParam], fresh: &[NamedParam], stored_columns: usize) -> Vec<NamedParam> {
    let prefix = column_prefix(stored_columns - 1, stored_columns + 1);
    let held = stored.iter().filter_map(|p| {
        let rest = p.name.strip_prefix(scope)?;
        Some(match earlier_column(rest) {
            None => NamedParam { name: format!("{scope}{prefix}{rest}"), ..p.clone() },
            Some(_) => p.clone(),
        })
    });
    let new = fresh.iter().filter(|p| p.name.strip_prefix(scope).is_none_or(|rest| earlier_column(rest).is_none()));
    held.chain(new.cloned()).collect()
}

/// The parameters of the network made of columns `0..=p` of a progressive network of `columns` columns
/// (the network of the task that column `p` learnt): column `p`'s under the plain names.
pub fn column_view(params: &[NamedParam], columns: usize, p: usize) -> Vec<NamedParam> {
    column_view_in("", params, columns, p)
}

/// [`column_view`] for columns whose names are under `scope` (as [`grow_columns_in`]); the names outside it
/// are kept.
pub fn column_view_in(scope: &str, params: &[NamedParam], columns: usize, p: usize) -> Vec<NamedParam> {
    let own = column_prefix(p, columns);
    params
        .iter()
        .filter_map(|q| {
            let Some(rest) = q.name.strip_prefix(scope) else { return Some(q.clone()) };
            match earlier_column(rest).unwrap_or(columns - 1).cmp(&p) {
                std::cmp::Ordering::Less => Some(q.clone()),
                std::cmp::Ordering::Equal => Some(NamedParam { name: format!("{scope}{}", &rest[own.len()..]), ..q.clone() }),
                std::cmp::Ordering::Greater => None,
            }
        })
        .collect()
}

// ---------------------------------------------------------------------------------------------------
// Rollout storage.

/// `n_steps x n_envs` steps, time-major (index `t * n_envs + e`), observations in their own dtype (u8 images
/// stay bytes). All memory is allocated by `new`.
#[derive(Clone, Debug)]
pub struct Rollout {
    n_envs: usize,
    n_steps: usize,
    obs_len: usize,
    obs_u8: Vec<u8>,
    obs_f32: Vec<f32>,
    actions: Vec<u32>,
    log_probs: Vec<f32>,
    values: Vec<f32>,
    rewards: Vec<f32>,
    starts: Vec<bool>,
    advantages: Vec<f32>,
    returns: Vec<f32>,
    steps: usize,
    finished: bool,
}

impl Rollout {
    pub fn new(n_envs: usize, n_steps: usize, obs_len: usize, images: bool) -> Self {
        let len = n_envs * n_steps;
        Rollout {
            n_envs,
            n_steps,
            obs_len,
            obs_u8: if images { vec![0; len * obs_len] } else { Vec::new() },
            obs_f32: if images { Vec::new() } else { vec![0.0; len * obs_len] },
            actions: vec![0; len],
            log_probs: vec![0.0; len],
            values: vec![0.0; len],
            rewards: vec![0.0; len],
            starts: vec![false; len],
            advantages: vec![0.0; len],
            returns: vec![0.0; len],
            steps: 0,
            finished: false,
        }
    }
    /// The bytes [`Rollout::new`] allocates for these sizes.
    pub fn bytes_for(n_envs: usize, n_steps: usize, obs_len: usize, images: bool) -> u128 {
        let obs = if images { 1 } else { 4 };
        // Observations, then actions, log-probabilities, values, rewards, advantages, returns and starts.
        n_envs as u128 * n_steps as u128 * (obs_len as u128 * obs + 6 * 4 + 1)
    }

    /// Time steps stored so far (each of `n_envs` environments).
    pub fn steps(&self) -> usize {
        self.steps
    }
    pub fn is_full(&self) -> bool {
        self.steps == self.n_steps
    }
    /// Whether advantages and returns have been computed ([`Ppo::finish_rollout`]).
    pub fn is_finished(&self) -> bool {
        self.finished
    }
    pub fn actions(&self) -> &[u32] {
        &self.actions[..self.steps * self.n_envs]
    }
    pub fn log_probs(&self) -> &[f32] {
        &self.log_probs[..self.steps * self.n_envs]
    }
    pub fn values(&self) -> &[f32] {
        &self.values[..self.steps * self.n_envs]
    }
    pub fn rewards(&self) -> &[f32] {
        &self.rewards[..self.steps * self.n_envs]
    }
    /// Whether each stored observation is the first of an episode.
    pub fn starts(&self) -> &[bool] {
        &self.starts[..self.steps * self.n_envs]
    }
    pub fn advantages(&self) -> &[f32] {
        &self.advantages
    }
    pub fn returns(&self) -> &[f32] {
        &self.returns
    }
    /// Bytes of observation memory.
    pub fn obs_bytes(&self) -> usize {
        self.obs_u8.len() + 4 * self.obs_f32.len()
    }
    pub fn clear(&mut self) {
        self.steps = 0;
        self.finished = false;
    }
}

// ---------------------------------------------------------------------------------------------------
// The learner.

/// Means over the minibatches of one update.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct PpoStats {
    pub loss: f32,
    pub policy_loss: f32,
    pub value_loss: f32,
    pub entropy: f32,
    pub approx_kl: f32,
    pub clip_frac: f32,
    /// Global gradient norm before clipping.
    pub grad_norm: f32,
    pub learning_rate: f64,
    /// `1 - Var(R - V_old) / Var(R)` over the rollout.
    pub explained_variance: f32,
    /// Mean BC term over the minibatches when the meta warm-up's regulariser applied.
    pub bc_kl: Option<f32>,
}

/// Sampled actions with their log-probabilities and values, one per observation.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Act {
    pub actions: Vec<usize>,
    pub log_probs: Vec<f32>,
    pub values: Vec<f32>,
}

/// The written-out CNN's buffers in `slot` for `net` and at least `n` samples (made at the first use, remade
/// when the network's shape or a larger batch asks for it).
fn cnn_buffers<'a>(slot: &'a mut Option<Box<CnnUpdate>>, net: &PolicyNet, n: usize) -> &'a mut CnnUpdate {
    let dims = CnnDims::new(net.obs_shape(), net.actions()).expect("a Nature CNN's observation shape");
    if slot.as_ref().is_none_or(|c| *c.dims() != dims || c.capacity() < n) {
        *slot = Some(Box::new(CnnUpdate::new(dims, n)));
    }
    slot.as_mut().expect("made above")
}

/// What one minibatch step reports: its loss, the gradient norm before clipping, the BC term.
struct MinibatchStep {
    loss: LossValues,
    grad_norm: f64,
    bc_kl: Option<f32>,
}

/// The behaviour-cloning term of the meta warm-up for PPO (paper section 3.1.2, with the policy's logits in
/// place of `Q / tau`): while set, every minibatch loss adds `lambda * mean_s KL(pi_meta(.|s) || pi(.|s))`
/// on its states, for the updates whose rollout starts before the learner's `until_env_step`-th stored
/// step ([`Ppo::env_steps`]). The teacher (the meta learner) is fixed.
pub struct PpoBc {
    pub teacher: PolicyNet,
    pub lambda: f32,
    pub until_env_step: u64,
}

/// A PPO learner: network, Adam, rollout storage, generator and the learning-rate schedule.
pub struct Ppo {
    cfg: PpoConfig,
    device: Device,
    net: PolicyNet,
    opt: Adam,
    rng: Rng,
    rollout: Rollout,
    bc: Option<PpoBc>,
    /// Environment steps stored into rollouts so far (all environments).
    env_steps: u64,
    /// Updates done in the current learning-rate schedule, and in total.
    schedule_updates: u64,
    updates: u64,
    total_updates: u64,
    /// Update threads of the written-out CNN update (1 or 2; the result is the same).
    update_threads: usize,
    /// Whether minibatches go through candle's autograd even where the written-out CNN update applies.
    autograd: bool,
    /// The written-out CNN update's buffers, made at the first update that uses them.
    cnn: Option<Box<CnnUpdate>>,
    // Scratch.
    patches: RefCell<Vec<f32>>,
    lp_row: Vec<f64>,
    idx: Vec<usize>,
    mb_u8: Vec<u8>,
    mb_f32: Vec<f32>,
    mb_actions: Vec<u32>,
    mb_lp: Vec<f32>,
    mb_adv: Vec<f32>,
    mb_ret: Vec<f32>,
    mb_val: Vec<f32>,
}

impl Ppo {
    /// A learner for observations of `obs_shape` and `actions` discrete actions. `seed` fixes the initial
    /// weights, the sampled actions and the minibatch shuffles.
    pub fn new(cfg: PpoConfig, obs_shape: &[usize], actions: usize, seed: u64) -> std::result::Result<Self, String> {
        crate::init_threads();
        cfg.validate()?;
        let device = Device::Cpu;
        let mut seeds = Rng::new(seed);
        let net = PolicyNet::composed(&cfg.network, obs_shape, actions, cfg.columns, cfg.composition, &mut Rng::new(seeds.next_u64()), &device)?;
        let rng = Rng::new(seeds.next_u64());
        let opt = Self::make_adam(&cfg, &net).map_err(|e| e.to_string())?;
        let images = matches!(cfg.network, PpoNetwork::NatureCnn);
        let rollout = Rollout::new(cfg.n_envs, cfg.n_steps, net.obs_len(), images);
        let (b, mb, ol) = (cfg.batch_size(), cfg.minibatch_size(), net.obs_len());
        Ok(Ppo {
            total_updates: cfg.total_updates(),
            idx: (0..b).collect(),
            mb_u8: if images { vec![0; mb * ol] } else { Vec::new() },
            mb_f32: if images { Vec::new() } else { vec![0.0; mb * ol] },
            mb_actions: vec![0; mb],
            mb_lp: vec![0.0; mb],
            mb_adv: vec![0.0; mb],
            mb_ret: vec![0.0; mb],
            mb_val: vec![0.0; mb],
            lp_row: vec![0.0; actions],
            patches: RefCell::new(Vec::new()),
            update_threads: crate::linalg::default_update_threads(),
            autograd: false,
            cnn: None,
            cfg,
            device,
            net,
            opt,
            rng,
            rollout,
            bc: None,
            env_steps: 0,
            schedule_updates: 0,
            updates: 0,
        })
    }

    /// A learner for `env`: a `(C, H, W)` u8 image space needs the Nature CNN, a 1-D f32 box the MLP; the
    /// action space must be discrete.
    pub fn for_env(cfg: PpoConfig, env: &dyn Env, seed: u64) -> std::result::Result<Self, String> {
        let actions = match env.action_space() {
            Space::Discrete { n } if *n > 0 => *n as usize,
            other => return Err(format!("PPO needs a discrete action space; `{}` has {other}", env.id())),
        };
        let shape = match (env.observation_space(), &cfg.network) {
            (Space::Box { shape, dtype: Dtype::U8, .. }, PpoNetwork::NatureCnn) if shape.len() == 3 => shape.clone(),
            (Space::Box { shape, dtype: Dtype::F32, .. }, PpoNetwork::Mlp { .. }) if shape.len() == 1 => shape.clone(),
            (other, PpoNetwork::NatureCnn) => {
                return Err(format!("the Nature CNN needs u8 image observations (C, H, W); `{}` has {other}: use an MLP preset (e.g. cartpole)", env.id()))
            }
            (other, PpoNetwork::Mlp { .. }) => {
                return Err(format!("the MLP needs 1-D f32 observations; `{}` has {other}: use the Nature CNN (preset paper) for images", env.id()))
            }
        };
        Self::new(cfg, &shape, actions, seed)
    }

    fn make_adam(cfg: &PpoConfig, net: &PolicyNet) -> Result<Adam> {
        Adam::new(net.vars(), AdamParams { lr: cfg.learning_rate, eps: cfg.adam_eps, ..AdamParams::default() })
    }

    pub fn config(&self) -> &PpoConfig {
        &self.cfg
    }
    pub fn net(&self) -> &PolicyNet {
        &self.net
    }
    pub fn rollout(&self) -> &Rollout {
        &self.rollout
    }
    pub fn actions(&self) -> usize {
        self.net.actions
    }
    pub fn obs_shape(&self) -> &[usize] {
        &self.net.obs_shape
    }
    /// Environment steps stored into rollouts so far (all environments together).
    pub fn env_steps(&self) -> u64 {
        self.env_steps
    }

    /// Sets (or clears) the behaviour-cloning term; the teacher must have this learner's network.
    pub fn set_bc(&mut self, bc: Option<PpoBc>) -> std::result::Result<(), String> {
        if let Some(b) = &bc {
            if b.teacher.parameter_shapes() != self.net.parameter_shapes() {
                return Err("PPO BC teacher: its network differs from the learner's".into());
            }
        }
        self.bc = bc;
        Ok(())
    }

    /// Whether the BC term applies to the update of the rollout now stored.
    fn bc_active(&self) -> bool {
        let start = self.env_steps - (self.rollout.steps * self.cfg.n_envs) as u64;
        self.bc.as_ref().is_some_and(|b| start < b.until_env_step)
    }

    /// Updates made in total.
    pub fn updates(&self) -> u64 {
        self.updates
    }
    pub fn learning_rate(&self) -> f64 {
        self.opt.learning_rate()
    }

    /// Restarts the learning-rate schedule: the next update uses the full rate, annealed over
    /// `total_steps / batch` updates (a new task).
    pub fn restart_schedule(&mut self, total_steps: u64) {
        self.cfg.total_steps = total_steps;
        self.total_updates = self.cfg.total_updates();
        self.schedule_updates = 0;
    }

    /// `(logits (n * A) row-major, values (n))` of `n` observations.
    pub fn logits_values(&self, obs: ObsRef<'_>, n: usize) -> Result<(Vec<f32>, Vec<f32>)> {
        let (l, v) = self.net.forward_with(obs, n, &mut self.patches.borrow_mut())?;
        Ok((l.flatten_all()?.to_vec1()?, v.to_vec1()?))
    }

    /// The policy's logits, `n * A` values row-major.
    pub fn logits(&self, obs: ObsRef<'_>, n: usize) -> Result<Vec<f32>> {
        Ok(self.logits_values(obs, n)?.0)
    }

    /// The greedy actions (argmax of the logits, lowest index on ties).
    pub fn greedy_actions(&self, obs: ObsRef<'_>, n: usize) -> Result<Vec<usize>> {
        let a = self.net.actions;
        Ok(self.logits(obs, n)?.chunks_exact(a).map(argmax).collect())
    }

    /// Actions sampled from the policy's categoricals, with their log-probabilities and the values.
    pub fn act(&mut self, obs: ObsRef<'_>, n: usize) -> Result<Act> {
        let (logits, values) = match obs {
            // The written-out forward where the update is written out (faster than candle's on the
            // environments' few observations; one thread, so that no result depends on the threads).
            ObsRef::U8(bytes) if self.written_out() => {
                self.net.check_obs(obs, n)?;
                let vars = self.net.vars();
                let cnn = cnn_buffers(&mut self.cnn, &self.net, self.cfg.minibatch_size().max(n));
                let read = VarsRead::of(&vars);
                let p = cnn_params(&read)?;
                cnn.infer(&p, bytes, n);
                let (logits, values, _, _) = cnn.outputs_and_grads(n);
                (logits.to_vec(), values.to_vec())
            }
            _ => self.logits_values(obs, n)?,
        };
        let mut out = Act { actions: Vec::with_capacity(n), log_probs: Vec::with_capacity(n), values };
        for row in logits.chunks_exact(self.net.actions) {
            log_softmax_row(row, &mut self.lp_row);
            let u = self.rng.uniform();
            let mut acc = 0.0;
            let mut a = self.lp_row.len() - 1; // rounding: the last action takes the rest
            for (i, &lp) in self.lp_row.iter().enumerate() {
                acc += lp.exp();
                if u < acc {
                    a = i;
                    break;
                }
            }
            out.actions.push(a);
            out.log_probs.push(self.lp_row[a] as f32);
        }
        Ok(out)
    }

    /// Stores one time step of all `n_envs` environments: the observations the actions were taken in,
    /// whether each is the first of an episode, what [`Ppo::act`] gave and the rewards received.
    pub fn store(&mut self, obs: ObsRef<'_>, starts: &[bool], act: &Act, rewards: &[f32]) -> std::result::Result<(), String> {
        let r = &mut self.rollout;
        let (n, ol) = (r.n_envs, r.obs_len);
        if r.is_full() {
            return Err(format!("PPO rollout is full ({} steps): update first", r.n_steps));
        }
        if starts.len() != n || rewards.len() != n || act.actions.len() != n || act.log_probs.len() != n || act.values.len() != n {
            return Err(format!("PPO store: need {n} starts, rewards, actions, log-probs and values"));
        }
        let at = r.steps * n;
        match obs {
            ObsRef::U8(x) if !r.obs_u8.is_empty() && x.len() == n * ol => r.obs_u8[at * ol..(at + n) * ol].copy_from_slice(x),
            ObsRef::F32(x) if !r.obs_f32.is_empty() && x.len() == n * ol => r.obs_f32[at * ol..(at + n) * ol].copy_from_slice(x),
            _ => return Err(format!("PPO store: need {n} observations of {ol} values of the network's dtype")),
        }
        for e in 0..n {
            r.actions[at + e] = act.actions[e] as u32;
            r.log_probs[at + e] = act.log_probs[e];
            r.values[at + e] = act.values[e];
            r.rewards[at + e] = rewards[e];
            r.starts[at + e] = starts[e];
        }
        r.steps += 1;
        r.finished = false;
        self.env_steps += n as u64;
        Ok(())
    }

    /// Computes advantages and returns of the full rollout, bootstrapping from the observations after it.
    pub fn finish_rollout(&mut self, last_obs: ObsRef<'_>, last_starts: &[bool]) -> Result<()> {
        if !self.rollout.is_full() {
            bail!("PPO rollout holds {} of {} steps", self.rollout.steps, self.rollout.n_steps);
        }
        let (_, last_values) = self.logits_values(last_obs, self.cfg.n_envs)?;
        if last_starts.len() != self.cfg.n_envs {
            bail!("PPO: need {} last starts", self.cfg.n_envs);
        }
        let r = &mut self.rollout;
        gae_into(&r.rewards, &r.values, &r.starts, &last_values, last_starts, self.cfg.gamma, self.cfg.gae_lambda, &mut r.advantages);
        for ((ret, &a), &v) in r.returns.iter_mut().zip(&r.advantages).zip(&r.values) {
            *ret = a + v;
        }
        r.finished = true;
        Ok(())
    }

    /// One PPO update of the full rollout and then clears it ([`Ppo::finish_rollout`] + [`Ppo::optimise`]).
    pub fn update(&mut self, last_obs: ObsRef<'_>, last_starts: &[bool]) -> Result<PpoStats> {
        self.finish_rollout(last_obs, last_starts)?;
        let s = self.optimise()?;
        self.rollout.clear();
        Ok(s)
    }

    /// Fills the minibatch scratch with the rollout's rows `idx[start..start + m]`.
    fn gather(&mut self, start: usize, m: usize) {
        let r = &self.rollout;
        let ol = r.obs_len;
        for (k, &i) in self.idx[start..start + m].iter().enumerate() {
            if r.obs_u8.is_empty() {
                self.mb_f32[k * ol..(k + 1) * ol].copy_from_slice(&r.obs_f32[i * ol..(i + 1) * ol]);
            } else {
                self.mb_u8[k * ol..(k + 1) * ol].copy_from_slice(&r.obs_u8[i * ol..(i + 1) * ol]);
            }
            self.mb_actions[k] = r.actions[i];
            self.mb_lp[k] = r.log_probs[i];
            self.mb_adv[k] = r.advantages[i];
            self.mb_ret[k] = r.returns[i];
            self.mb_val[k] = r.values[i];
        }
        if self.cfg.norm_adv {
            normalize_advantages(&mut self.mb_adv[..m]);
        }
    }

    /// The loss of the first `m` scratch rows.
    fn scratch_loss(&self, m: usize) -> Result<PpoLoss> {
        let ol = self.net.obs_len();
        let obs = if self.mb_u8.is_empty() { ObsRef::F32(&self.mb_f32[..m * ol]) } else { ObsRef::U8(&self.mb_u8[..m * ol]) };
        let (logits, values) = self.net.forward_with(obs, m, &mut self.patches.borrow_mut())?;
        let t = |x: &[f32]| Tensor::from_slice(&x[..m], m, &self.device);
        let actions = Tensor::from_slice(&self.mb_actions[..m], m, &self.device)?;
        let mut l = ppo_loss(&logits, &values, &actions, &t(&self.mb_lp)?, &t(&self.mb_adv)?, &t(&self.mb_ret)?, &t(&self.mb_val)?, &LossCoefs::from_config(&self.cfg))?;
        if let Some(bc) = self.bc.as_ref().filter(|_| self.bc_active()) {
            let (teacher, _) = bc.teacher.forward_with(obs, m, &mut Vec::new())?;
            let kl = crate::dqn::softmax_kl(&teacher.detach(), &logits, 1.0)?;
            l.total = (l.total + (&kl * bc.lambda as f64)?)?;
            l.bc_kl = Some(kl.to_scalar::<f32>()?);
        }
        Ok(l)
    }

    /// Whether minibatches take the written-out CNN update ([`crate::ppo_grad`]): the Nature CNN of one
    /// column (PackNet's masks included), unless [`Ppo::set_autograd`] asked for candle's autograd.
    fn written_out(&self) -> bool {
        !self.autograd && matches!(self.cfg.network, PpoNetwork::NatureCnn) && self.net.is_plain()
    }

    /// One minibatch step on the first `m` scratch rows through candle's autograd.
    fn autograd_step(&mut self, m: usize, vars: &[Var]) -> Result<MinibatchStep> {
        let l = self.scratch_loss(m)?;
        let mut grads = l.total.backward()?;
        // Adam multiplies every gradient by its mask too: masking first only keeps the held weights out of
        // the norm.
        if self.opt.has_masks() && !self.cfg.clip_before_masks {
            self.opt.mask_gradients(&mut grads)?;
        }
        let grad_norm = clip_grad_norm(&mut grads, vars, self.cfg.max_grad_norm)?;
        self.opt.step(&grads)?;
        let loss = LossValues {
            total: l.total.to_scalar()?,
            policy: l.policy.to_scalar()?,
            value: l.value.to_scalar()?,
            entropy: l.entropy.to_scalar()?,
            approx_kl: l.approx_kl,
            clip_frac: l.clip_frac,
        };
        Ok(MinibatchStep { loss, grad_norm, bc_kl: l.bc_kl })
    }

    /// The same step through the written-out CNN forward and backward passes ([`crate::ppo_grad`]), the
    /// loss's gradient from [`ppo_loss_and_grad`] (and the BC term's from [`crate::dqn::softmax_kl_and_grad`]).
    fn written_out_step(&mut self, m: usize) -> Result<MinibatchStep> {
        let ol = self.net.obs_len();
        let obs = &self.mb_u8[..m * ol];
        let teacher = match self.bc.as_ref().filter(|_| self.bc_active()) {
            Some(bc) => Some((bc.teacher.forward_with(ObsRef::U8(obs), m, &mut self.patches.borrow_mut())?.0.flatten_all()?.to_vec1::<f32>()?, bc.lambda)),
            None => None,
        };
        let vars = self.net.vars();
        let cnn = cnn_buffers(&mut self.cnn, &self.net, self.cfg.minibatch_size().max(m));
        let parallel = self.update_threads > 1;
        let (mut loss, bc_kl) = {
            let read = VarsRead::of(&vars);
            let p = cnn_params(&read)?;
            cnn.forward(&p, obs, m, parallel);
            let (logits, values, d_logits, d_values) = cnn.outputs_and_grads(m);
            let coefs = LossCoefs::from_config(&self.cfg);
            let (lp, adv, ret, val) = (&self.mb_lp[..m], &self.mb_adv[..m], &self.mb_ret[..m], &self.mb_val[..m]);
            let loss = ppo_loss_and_grad(logits, values, &self.mb_actions[..m], lp, adv, ret, val, &coefs, d_logits, d_values);
            let bc_kl = teacher.map(|(t, lambda)| (crate::dqn::softmax_kl_and_grad(&t, logits, self.net.actions(), 1.0, lambda, d_logits), lambda));
            cnn.backward(&p, obs, m, parallel);
            (loss, bc_kl)
        };
        if let Some((kl, lambda)) = bc_kl {
            loss.total += lambda * kl;
        }
        // PackNet's masks, PyTorch's clip_grad_norm_ over what trains (or over everything, masks after:
        // `clip_before_masks`; Adam applies them), then Adam (the read locks are dropped).
        let grads = cnn.grads_mut();
        if !self.cfg.clip_before_masks {
            self.opt.mask_slices(&mut grads[..])?;
        }
        let grad_norm = clip_grad_norm_slices(&mut grads[..], self.cfg.max_grad_norm);
        self.opt.set_parallel(self.update_threads > 1);
        self.opt.step_slices(&grads[..])?;
        Ok(MinibatchStep { loss, grad_norm, bc_kl: bc_kl.map(|(kl, _)| kl) })
    }

    /// Minibatches through candle's autograd (`true`) or, where it applies, the written-out CNN update
    /// (`false`, the default): the reference the written-out update is tested against, and slower.
    pub fn set_autograd(&mut self, on: bool) {
        self.autograd = on;
    }

    /// Threads of the written-out CNN update (clamped to 1..=2; the result does not depend on it).
    pub fn set_update_threads(&mut self, threads: usize) {
        self.update_threads = threads.clamp(1, 2);
    }

    pub fn update_threads(&self) -> usize {
        self.update_threads
    }

    /// `update_epochs` passes of shuffled minibatches over the finished rollout, with the annealed learning
    /// rate, one Adam step per minibatch after global grad-norm clipping. Keeps the rollout.
    pub fn optimise(&mut self) -> Result<PpoStats> {
        if !self.rollout.finished {
            bail!("PPO: finish the rollout (advantages) before optimising");
        }
        let lr = if self.cfg.anneal_lr {
            let frac = 1.0 - (self.schedule_updates.min(self.total_updates) as f64) / self.total_updates as f64;
            frac * self.cfg.learning_rate
        } else {
            self.cfg.learning_rate
        };
        self.opt.set_learning_rate(lr);
        let (b, mb) = (self.cfg.batch_size(), self.cfg.minibatch_size());
        let vars = self.net.vars();
        let mut sums = [0f64; 7];
        let mut bc_sum: Option<f64> = None;
        let mut count = 0usize;
        for _ in 0..self.cfg.update_epochs {
            for i in (1..b).rev() {
                let j = self.rng.below(i as u64 + 1) as usize;
                self.idx.swap(i, j);
            }
            for start in (0..b).step_by(mb) {
                self.gather(start, mb);
                let s = if self.written_out() { self.written_out_step(mb)? } else { self.autograd_step(mb, &vars)? };
                for (sum, v) in sums.iter_mut().zip([s.loss.total, s.loss.policy, s.loss.value, s.loss.entropy, s.loss.approx_kl, s.loss.clip_frac]) {
                    *sum += v as f64;
                }
                sums[6] += s.grad_norm;
                if let Some(kl) = s.bc_kl {
                    *bc_sum.get_or_insert(0.0) += kl as f64;
                }
                count += 1;
            }
        }
        self.schedule_updates += 1;
        self.updates += 1;
        let m = |i: usize| (sums[i] / count as f64) as f32;
        Ok(PpoStats {
            loss: m(0),
            policy_loss: m(1),
            value_loss: m(2),
            entropy: m(3),
            approx_kl: m(4),
            clip_frac: m(5),
            grad_norm: m(6),
            learning_rate: lr,
            explained_variance: explained_variance(&self.rollout.values, &self.rollout.returns),
            bc_kl: bc_sum.map(|s| (s / count as f64) as f32),
        })
    }

    /// The loss over the whole finished rollout under the current network (advantages normalised over
    /// the whole batch when `norm_adv`), without any step: what [`Ppo::optimise`] lowers. One forward over
    /// the whole rollout (for the paper's CNN and batch, about 0.5 GB of first-layer patches).
    pub fn rollout_loss(&mut self) -> Result<PpoLoss> {
        if !self.rollout.finished {
            bail!("PPO: finish the rollout before computing its loss");
        }
        let b = self.cfg.batch_size();
        let saved: Vec<usize> = self.idx.clone();
        self.idx.iter_mut().enumerate().for_each(|(i, x)| *x = i);
        let mb = self.cfg.minibatch_size();
        // The scratch holds one minibatch: grow it for the whole batch.
        let ol = self.net.obs_len();
        if self.mb_u8.is_empty() {
            self.mb_f32.resize(b * ol, 0.0);
        } else {
            self.mb_u8.resize(b * ol, 0);
        }
        for v in [&mut self.mb_lp, &mut self.mb_adv, &mut self.mb_ret, &mut self.mb_val] {
            v.resize(b, 0.0);
        }
        self.mb_actions.resize(b, 0);
        self.gather(0, b);
        let l = self.scratch_loss(b);
        self.idx = saved;
        for v in [&mut self.mb_lp, &mut self.mb_adv, &mut self.mb_ret, &mut self.mb_val] {
            v.truncate(mb);
        }
        self.mb_actions.truncate(mb);
        self.mb_u8.truncate(mb * ol);
        self.mb_f32.truncate(mb * ol);
        l
    }

    /// The parameters as plain data ([`PolicyNet::parameter_shapes`] names).
    pub fn parameters(&self) -> Result<Vec<NamedParam>> {
        self.net.named_parameters()
    }

    /// Loads every parameter (names and shapes of [`Ppo::parameters`]); the optimiser's moments, the
    /// rollout and the counters are kept ([`Ppo::reset_optimizer`]).
    pub fn load_parameters(&mut self, params: &[NamedParam]) -> std::result::Result<(), String> {
        self.net.load_named_parameters(params)
    }

    /// A fresh Adam (zero moments, step 0) on the current values.
    pub fn reset_optimizer(&mut self) -> Result<()> {
        self.opt = Self::make_adam(&self.cfg, &self.net)?;
        Ok(())
    }

    /// Fresh weights (those [`Ppo::new`] draws with `seed`) and a fresh Adam. The rollout, the generator,
    /// the counters and the learning-rate schedule are kept.
    pub fn reinitialize(&mut self, seed: u64) -> std::result::Result<(), String> {
        let mut seeds = Rng::new(seed);
        self.net = self.net.like(&mut Rng::new(seeds.next_u64()))?;
        self.reset_optimizer().map_err(|e| e.to_string())
    }
}

/// `1 - Var(returns - values) / Var(returns)` (NaN when the returns do not vary).
pub fn explained_variance(values: &[f32], returns: &[f32]) -> f32 {
    let n = values.len() as f64;
    let var = |x: &mut dyn Iterator<Item = f64>| {
        let v: Vec<f64> = x.collect();
        let m = v.iter().sum::<f64>() / n;
        v.iter().map(|x| (x - m).powi(2)).sum::<f64>() / n
    };
    let vr = var(&mut returns.iter().map(|&x| x as f64));
    if vr == 0.0 {
        return f32::NAN;
    }
    let vd = var(&mut returns.iter().zip(values).map(|(&r, &v)| (r - v) as f64));
    (1.0 - vd / vr) as f32
}

impl Policy for PolicyNet {
    fn spec(&self) -> NetSpec {
        self.net_spec()
    }

    /// The argmax of the logits, lowest index on ties (as the ONNX export's `greedy_action`).
    fn actions(&self, obs: ObsRef<'_>, n: usize, out: &mut ActionBatch) -> std::result::Result<(), String> {
        let logits = self.logits(obs, n)?.expect("a categorical policy has logits");
        *out = ActionBatch::Discrete(logits.chunks_exact(self.actions).map(argmax).collect());
        Ok(())
    }

    fn logits(&self, obs: ObsRef<'_>, n: usize) -> std::result::Result<Option<Vec<f32>>, String> {
        let (logits, _) = self.forward(obs, n).map_err(learner::err)?;
        logits.flatten_all().and_then(|l| l.to_vec1()).map(Some).map_err(learner::err)
    }

    fn parameters(&self) -> std::result::Result<Vec<NamedParam>, String> {
        self.named_parameters().map_err(learner::err)
    }

    fn onnx(&self, metadata: &[(String, String)]) -> std::result::Result<fame_onnx::Model, crate::export::ExportError> {
        ppo_policy_onnx(self, metadata)
    }

    fn into_any(self: Box<Self>) -> Box<dyn std::any::Any> {
        self
    }
}

/// [`Ppo`] as the pipeline drives it: the last [`Ppo::act`] and which observations begin an episode are
/// kept between acting and storing, an update runs when the rollout is full, and its statistics (and the
/// BC term's KL at the first and last update) are kept for the progress lines.
pub struct PpoLearner {
    ppo: Ppo,
    act: Act,
    starts: Vec<bool>,
    stats: Option<PpoStats>,
    bc_kl: Option<(f32, f32)>,
}

impl PpoLearner {
    pub fn new(ppo: Ppo) -> Self {
        let n = ppo.cfg.n_envs;
        PpoLearner { ppo, act: Act::default(), starts: vec![true; n], stats: None, bc_kl: None }
    }

}

impl Learner for PpoLearner {
    fn n_envs(&self) -> usize {
        self.ppo.cfg.n_envs
    }

    fn policy_spec(&self) -> NetSpec {
        self.ppo.net.net_spec()
    }

    fn policy(&self) -> std::result::Result<Box<dyn Policy>, String> {
        let net = &self.ppo.net;
        let copy = net.like(&mut Rng::new(0))?;
        copy.copy_from(net).map_err(learner::err)?;
        Ok(Box::new(copy))
    }

    fn act(&mut self, obs: ObsRef<'_>, n: usize) -> std::result::Result<ActionBatch, String> {
        self.act = self.ppo.act(obs, n).map_err(learner::err)?;
        Ok(ActionBatch::Discrete(self.act.actions.clone()))
    }

    fn observe(&mut self, step: &Transitions<'_>, now: ObsRef<'_>, starts: &[bool]) -> std::result::Result<(), String> {
        self.ppo.store(step.obs, &self.starts, &self.act, step.rewards)?;
        self.starts.copy_from_slice(starts);
        if self.ppo.rollout().is_full() {
            let stats = self.ppo.update(now, starts).map_err(learner::err)?;
            if let Some(kl) = stats.bc_kl {
                self.bc_kl.get_or_insert((kl, kl)).1 = kl;
            }
            self.stats = Some(stats);
        }
        Ok(())
    }

    /// PPO learns on-policy: the warm-up candidates' steps train nothing.
    fn remember(&mut self, _step: &Transitions<'_>) -> std::result::Result<(), String> {
        Ok(())
    }

    fn begin_training(&mut self, steps: u64) {
        self.ppo.restart_schedule(steps);
        self.starts.iter_mut().for_each(|s| *s = true);
    }

    fn continue_from(&mut self, params: &[NamedParam]) -> std::result::Result<(), String> {
        self.ppo.load_parameters(params)
    }

    fn set_train_masks(&mut self, masks: &learner::TrainMasks) -> std::result::Result<(), String> {
        let names = self.ppo.net.parameter_shapes().into_iter().map(|(n, _)| n).collect();
        learner::set_train_masks(&mut [(&mut self.ppo.opt, names)], masks)
    }

    fn start_from_meta(&mut self, meta: Box<dyn Policy>, bc: Bc) -> std::result::Result<(), String> {
        let teacher = *meta.into_any().downcast::<PolicyNet>().map_err(|_| "the meta policy is not a PPO policy".to_string())?;
        self.ppo.set_bc(Some(PpoBc { teacher, lambda: bc.lambda, until_env_step: bc.steps }))
    }

    fn checkpoint(&self) -> std::result::Result<(NetSpec, Vec<NamedParam>), String> {
        Ok((self.ppo.net.net_spec(), self.ppo.parameters().map_err(learner::err)?))
    }

    fn status(&self) -> String {
        let upd = self.stats.as_ref().map_or(String::new(), |s| {
            let bc = s.bc_kl.map_or(String::new(), |kl| format!(", BC {kl:.3}"));
            format!(", entropy {:.3}, kl {:.4}{bc}", s.entropy, s.approx_kl)
        });
        format!(", {} updates{upd}", self.ppo.updates())
    }

    fn summary(&self) -> String {
        let bc = self.bc_kl.map_or(String::new(), |(a, b)| {
            let (steps, weight) = self.ppo.bc.as_ref().map_or((0, 0.0), |b| (b.until_env_step, b.lambda));
            format!(", BC towards meta for {steps} steps at weight {weight}: KL {a:.3} -> {b:.3}")
        });
        format!(", {} updates{bc}", self.ppo.updates())
    }

    fn as_any_mut(&mut self) -> &mut dyn std::any::Any {
        self
    }
}

/// The policy's ONNX graph (the names and metadata keys every policy export shares: [`crate::export`]).
mod onnx_graph {
    use fame_onnx::{Attribute, Dim, ElemType, Graph, Model, Node, Tensor, ValueInfo};

    use super::{Composition, PolicyNet, PpoNetwork, NATURE_CONVS, NATURE_HIDDEN};
    use crate::export::{merged, ExportError, BATCH, GREEDY_ACTION, OBSERVATION, PPO_LOGITS, PPO_VALUE};

    /// The value of `fame:network` for a PPO network: its kind, observation shape, actions (and MLP widths).
    pub fn ppo_network_json(net: &PolicyNet) -> String {
        let shape = net.obs_shape().iter().map(|d| d.to_string()).collect::<Vec<_>>().join(",");
        let plain = match net.network() {
            PpoNetwork::NatureCnn => {
                format!("{{\"kind\":\"nature-cnn\",\"obs_shape\":[{shape}],\"hidden\":{},\"actions\":{}}}", NATURE_HIDDEN, net.actions())
            }
            PpoNetwork::Mlp { hidden } => {
                let h = hidden.iter().map(|d| d.to_string()).collect::<Vec<_>>().join(",");
                format!("{{\"kind\":\"mlp\",\"activation\":\"tanh\",\"obs_shape\":[{shape}],\"hidden\":[{h}],\"actions\":{}}}", net.actions())
            }
        };
        // A CompoNet says so, with its modules, and a trunk-only progressive network with its columns (an
        // every-layer one's columns are in the initializers' names).
        match net.composition() {
            Composition::Progressive => plain,
            Composition::ProgressiveTrunk if net.columns() == 1 => plain,
            Composition::ProgressiveTrunk => format!("{},\"composition\":\"progressive-trunk\",\"columns\":{}}}", &plain[..plain.len() - 1], net.columns()),
            Composition::CompoNet => format!("{},\"composition\":\"componet\",\"modules\":{}}}", &plain[..plain.len() - 1], net.columns()),
        }
    }

    /// ONNX graph of a PPO policy (`crate::ppo`), with the same conventions as [`crate::nets::qnet_onnx`] (observation as the
    /// environment gives it, symbolic batch axis, initializers named as the checkpoint, [`crate::export::METADATA_KEYS`] then
    /// the caller's pairs):
    ///
    /// ```text
    /// Nature CNN: observation uint8 [batch, C, H, W] -> Cast(float) -> Div(255)
    ///   -> Conv(conv1, 8x8/4) -> Relu -> Conv(conv2, 4x4/2) -> Relu -> Conv(conv3, 3x3/1) -> Relu
    ///   -> Flatten(axis 1) -> Gemm(fc) -> Relu -> Gemm(actor)                 -> logits float [batch, A]
    ///                                          -> Gemm(critic) -> Squeeze(1)  -> value float [batch]
    /// MLP: observation float [batch, d] -> [Gemm -> Tanh] x k -> Gemm(actor)  -> logits
    ///                                   -> [Gemm -> Tanh] x k -> Gemm(critic) -> Squeeze(1) -> value
    /// logits -> ArgMax(axis 1, keepdims 0) -> greedy_action int64 [batch]   (lowest index on ties)
    /// ```
    pub fn ppo_policy_onnx(net: &PolicyNet, metadata: &[(String, String)]) -> Result<Model, ExportError> {
        let a = net.actions();
        let images = matches!(net.network(), PpoNetwork::NatureCnn);
        let shape = net.obs_shape().to_vec();
        let pairs = merged(
            vec![
                ("fame:learner".into(), "ppo".into()),
                ("fame:network".into(), ppo_network_json(net)),
                ("fame:input".into(), OBSERVATION.into()),
                ("fame:observation_shape".into(), format!("[{}]", shape.iter().map(|d| d.to_string()).collect::<Vec<_>>().join(","))),
                ("fame:observation_dtype".into(), if images { "uint8" } else { "float32" }.into()),
                ("fame:actions".into(), a.to_string()),
                (
                    "fame:outputs".into(),
                    format!(
                        "{{\"{PPO_LOGITS}\":\"float32 [batch, {a}]: logits of the categorical policy\",\
                         \"{PPO_VALUE}\":\"float32 [batch]: the critic's state value\",\
                         \"{GREEDY_ACTION}\":\"int64 [batch]: argmax over actions of {PPO_LOGITS}, lowest index on ties\"}}"
                    ),
                ),
            ],
            metadata,
        )?;
        let mut g = Graph::new("fame_ppo_policy");
        g.doc_string = format!("PPO policy and value: {}", ppo_network_json(net));
        for p in net.named_parameters()? {
            g.initializers.push(Tensor::float(&p.name, &p.shape, p.data)?);
        }
        g.initializers.push(Tensor::int64("squeeze_axes", &[1], vec![1])?);
        let batch = || Dim::symbolic(BATCH);
        let fixed = |n: usize| Dim::Fixed(n as u64);
        let mut dims = vec![batch()];
        dims.extend(shape.iter().map(|&d| fixed(d)));
        let gemm = |layer: &str, x: &str, out: &str| {
            Node::new("Gemm", layer, &[x, &format!("{layer}.weight"), &format!("{layer}.bias")], &[out]).with_attr(Attribute::int("transB", 1))
        };
        // A progressive network's lateral adapter (no bias): a Gemm, or a convolution of the layer's kernel.
        let lateral_gemm = |weight: &str, x: &str, out: &str| Node::new("Gemm", out, &[x, weight], &[out]).with_attr(Attribute::int("transB", 1));
        let conv = |name: &str, inputs: &[&str], out: &str, k: usize, s: usize| {
            Node::new("Conv", name, inputs, &[out])
                .with_attr(Attribute::ints("kernel_shape", &[k as i64, k as i64]))
                .with_attr(Attribute::ints("strides", &[s as i64, s as i64]))
                .with_attr(Attribute::ints("pads", &[0, 0, 0, 0]))
                .with_attr(Attribute::ints("dilations", &[1, 1]))
                .with_attr(Attribute::int("group", 1))
        };
        // `own` plus the `laterals` outputs, into `out` (no Sum node without laterals: a one-column graph is
        // the plain network's, node for node).
        let sum = |nodes: &mut Vec<Node>, own: String, laterals: Vec<String>, out: &str| {
            if laterals.is_empty() {
                own
            } else {
                let inputs: Vec<&str> = std::iter::once(own.as_str()).chain(laterals.iter().map(String::as_str)).collect();
                nodes.push(Node::new("Sum", out, &inputs, &[out]));
                out.to_string()
            }
        };
        let columns = net.columns();
        let compo = net.composition() == Composition::CompoNet;
        let pre = |k: usize| super::column_prefix(k, columns);
        let mut nodes = Vec::new();
        // Per column: the names of its trunk activations (`acts[k][i]`: the input of trunk layer i + 1), its
        // features and its critic's.
        let mut acts: Vec<Vec<String>> = Vec::new();
        let mut critic_acts: Vec<Vec<String>> = Vec::new();
        let mut feats: Vec<(String, String)> = Vec::new();
        if images {
            g.inputs.push(
                ValueInfo::new(OBSERVATION, ElemType::Uint8, dims)
                    .with_doc_string("observations as the environment gives them: CHW bytes (ALE: 4 stacked 84x84 grey frames)"),
            );
            g.initializers.push(Tensor::float("pixel_scale", &[], vec![255.0])?);
            nodes.push(Node::new("Cast", "cast", &[OBSERVATION], &["obs_f32"]).with_attr(Attribute::int("to", ElemType::Float.code())));
            nodes.push(Node::new("Div", "scale", &["obs_f32", "pixel_scale"], &["x0"]));
            for k in 0..columns {
                let p = pre(k);
                let lateral_cols = if compo { 0 } else { k };
                let mut x = "x0".to_string();
                let mut mine = Vec::new();
                for (i, &(_, kk, s)) in NATURE_CONVS.iter().enumerate() {
                    let l = format!("{p}conv{}", i + 1);
                    let y = format!("{p}c{}", i + 1);
                    nodes.push(conv(&l, &[&x, &format!("{l}.weight"), &format!("{l}.bias")], &y, kk, s));
                    let mut lats = Vec::new();
                    if i > 0 {
                        for (j, earlier) in acts.iter().take(lateral_cols).enumerate() {
                            let out = format!("{p}lateral{j}.conv{}_out", i + 1);
                            nodes.push(conv(&out, &[&earlier[i - 1], &format!("{p}lateral{j}.conv{}.weight", i + 1)], &out, kk, s));
                            lats.push(out);
                        }
                    }
                    let z = sum(&mut nodes, y, lats, &format!("{p}s{}", i + 1));
                    let a = format!("{p}x{}", i + 1);
                    nodes.push(Node::new("Relu", &format!("{l}_relu"), &[&z], &[&a]));
                    if i > 0 {
                        mine.push(x.clone());
                    }
                    x = a;
                }
                let flat = format!("{p}flat");
                nodes.push(Node::new("Flatten", &format!("{p}flatten"), &[&x], &[&flat]).with_attr(Attribute::int("axis", 1)));
                nodes.push(gemm(&format!("{p}fc"), &flat, &format!("{p}fc_out")));
                let lats: Vec<String> = acts
                    .iter()
                    .take(lateral_cols)
                    .enumerate()
                    .map(|(j, _)| {
                        let out = format!("{p}lateral{j}.fc_out");
                        nodes.push(lateral_gemm(&format!("{p}lateral{j}.fc.weight"), &format!("{}flat", pre(j)), &out));
                        out
                    })
                    .collect();
                let z = sum(&mut nodes, format!("{p}fc_out"), lats, &format!("{p}fc_sum"));
                let hidden = format!("{p}hidden");
                nodes.push(Node::new("Relu", &format!("{p}fc_relu"), &[&z], &[&hidden]));
                // Later columns' laterals convolve conv2's and conv3's inputs (`mine`) and read fc's as `flat`.
                acts.push(mine);
                critic_acts.push(Vec::new());
                feats.push((hidden.clone(), hidden));
            }
        } else {
            g.inputs.push(ValueInfo::new(OBSERVATION, ElemType::Float, dims).with_doc_string("observation vectors as the environment gives them"));
            let PpoNetwork::Mlp { hidden } = net.network() else { unreachable!() };
            for k in 0..columns {
                let p = pre(k);
                let lateral_cols = if compo { 0 } else { k };
                let mut last = [OBSERVATION.to_string(), OBSERVATION.to_string()];
                let mut ins: [Vec<String>; 2] = [Vec::new(), Vec::new()];
                for (side, prefix) in ["actor", "critic"].iter().enumerate() {
                    for i in 1..=hidden.len() {
                        let l = format!("{p}{prefix}_fc{i}");
                        nodes.push(gemm(&l, &last[side].clone(), &format!("{l}_out")));
                        let mut lats = Vec::new();
                        if i > 1 {
                            let earlier = if side == 0 { &acts } else { &critic_acts };
                            for (j, e) in earlier.iter().take(lateral_cols).enumerate() {
                                let out = format!("{p}lateral{j}.{prefix}_fc{i}_out");
                                nodes.push(lateral_gemm(&format!("{p}lateral{j}.{prefix}_fc{i}.weight"), &e[i - 2], &out));
                                lats.push(out);
                            }
                            ins[side].push(last[side].clone());
                        }
                        let z = sum(&mut nodes, format!("{l}_out"), lats, &format!("{l}_sum"));
                        nodes.push(Node::new("Tanh", &format!("{l}_tanh"), &[&z], &[&format!("{l}_act")]));
                        last[side] = format!("{l}_act");
                    }
                }
                let [a_ins, c_ins] = ins;
                acts.push(a_ins);
                critic_acts.push(c_ins);
                let [f, cf] = last;
                feats.push((f, cf));
            }
        }
        let (features, critic_features) = feats.last().cloned().expect("a network has a column");
        // The features the heads' laterals read (none for a CompoNet or a trunk-only progressive network).
        let earlier = if net.composition().head_laterals() { &feats[..columns - 1] } else { &feats[..0] };
        if compo {
            // CompoNet: every module's logits in order, each held module's probabilities stacked as the
            // later ones' Phi [batch, k, A]; the last module's logits are the policy's.
            let mut consts = Vec::new();
            let mut phi: Option<String> = None;
            for (k, (h, _)) in feats.iter().enumerate() {
                let p = pre(k);
                let module = net.columns[k].module.as_ref().expect("a CompoNet column is a module");
                let last = k + 1 == columns;
                let out = if last { PPO_LOGITS.to_string() } else { format!("{p}logits") };
                let read = phi.as_deref().map(|phi| (phi, k));
                crate::componet::onnx_output(&mut nodes, &mut consts, &p, module, &format!("{p}actor"), (h, read), "squeeze_axes", &out);
                if !last {
                    let probs = format!("{p}probs");
                    nodes.push(Node::new("Softmax", &probs, &[&out], &[&probs]).with_attr(Attribute::int("axis", 1)));
                    phi = Some(crate::componet::onnx_stack(&mut nodes, phi, &probs, k, "squeeze_axes"));
                }
            }
            for (name, dims, data) in consts {
                g.initializers.push(Tensor::float(&name, &dims, data)?);
            }
        }
        // The heads of the last column, with its laterals from every earlier column's features where it has
        // them (else each head's Gemm writes its output itself, as the plain network's graph does); a
        // CompoNet's critic alone.
        for (head, input, out) in [("actor", &features, PPO_LOGITS), ("critic", &critic_features, "value_2d")] {
            if compo && head == "actor" {
                continue;
            }
            if earlier.is_empty() {
                nodes.push(gemm(head, input, out));
                continue;
            }
            let own = format!("{head}_out");
            nodes.push(gemm(head, input, &own));
            let mut inputs = vec![own];
            for (j, (f, cf)) in earlier.iter().enumerate() {
                let lat = format!("lateral{j}.{head}_out");
                nodes.push(lateral_gemm(&format!("lateral{j}.{head}.weight"), if head == "actor" { f } else { cf }, &lat));
                inputs.push(lat);
            }
            nodes.push(Node::new("Sum", &format!("{head}_sum"), &inputs.iter().map(String::as_str).collect::<Vec<_>>(), &[out]));
        }
        nodes.push(Node::new("Squeeze", "value_squeeze", &["value_2d", "squeeze_axes"], &[PPO_VALUE]));
        nodes.push(
            Node::new("ArgMax", "greedy", &[PPO_LOGITS], &[GREEDY_ACTION])
                .with_attr(Attribute::int("axis", 1))
                .with_attr(Attribute::int("keepdims", 0))
                .with_attr(Attribute::int("select_last_index", 0)),
        );
        g.nodes = nodes;
        g.outputs.push(ValueInfo::new(PPO_LOGITS, ElemType::Float, vec![batch(), fixed(a)]).with_doc_string("logits of the categorical policy"));
        g.outputs.push(ValueInfo::new(PPO_VALUE, ElemType::Float, vec![batch()]).with_doc_string("the critic's state value"));
        g.outputs.push(
            ValueInfo::new(GREEDY_ACTION, ElemType::Int64, vec![batch()]).with_doc_string("argmax over actions of logits, lowest index on ties"),
        );
        let mut model = Model::new(g).with_doc_string("fame PPO policy (fame-trainers, fame-onnx)");
        model.metadata = pairs;
        Ok(model)
    }
}
pub use onnx_graph::{ppo_network_json, ppo_policy_onnx};
