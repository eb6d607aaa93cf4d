//! SAC's networks written out for the update: the forward and backward passes of the critics
//! (`concat(obs, action) -> H -> H -> 1`, ReLU) and the actor (`obs -> H -> H`, ReLU, then the mean and raw
//! log-std heads) as `gemm` products into buffers kept between updates, and the squashed Gaussian's
//! reparameterised sample, log-probability and their gradients in closed form. [`crate::Sac`]'s update runs
//! on them; its tests hold the result to candle's autograd of the same losses ([`crate::Sac::losses_on`]).
//!
//! The actor loss's gradient, per action dimension `j` of a sample (`u = mean + std * eps`, `a = tanh(u)`,
//! `log_std = min + (max - min) (tanh(raw) + 1) / 2`, `L = mean(alpha log pi - min(Q1, Q2))`):
//!
//! ```text
//! d log pi / d mean_j    = 2 a_j                       (the Gaussian term is -eps^2 / 2, constant)
//! d log pi / d log_std_j = -1 + 2 a_j std_j eps_j
//! dL / d mean_j    = v_j,   v_j = dL/da_j (1 - a_j^2) + (alpha / n) 2 a_j
//! dL / d log_std_j = v_j std_j eps_j - alpha / n
//! dL / d raw_j     = dL / d log_std_j * (max - min) / 2 * (1 - tanh(raw_j)^2)
//! ```
//!
//! with `dL/da` back through the critic that gave the minimum (half to each on a tie, as candle's `minimum`).

use crate::linalg::{relu_mask, Dense};

/// A critic's three layers, in order.
pub(crate) type CriticLayers<'a> = [Dense<'a>; 3];

/// An actor's four layers: the trunk `fc1`, `fc2` and the heads `fc_mean`, `fc_logstd`.
pub(crate) type ActorLayers<'a> = [Dense<'a>; 4];

fn grow(v: &mut Vec<f32>, len: usize) {
    if v.len() < len {
        v.resize(len, 0.0);
    }
}

/// A critic's activations over a batch, and the scratch of its backward pass.
#[derive(Default)]
pub(crate) struct CriticTape {
    h1: Vec<f32>,
    h2: Vec<f32>,
    pub q: Vec<f32>,
    d_h1: Vec<f32>,
    d_h2: Vec<f32>,
}

impl CriticTape {
    /// `Q (n,)` of `x = concat(obs, action) (n, obs + act)`.
    pub(crate) fn forward(&mut self, c: &CriticLayers<'_>, x: &[f32], n: usize) {
        let h = c[0].outputs;
        grow(&mut self.h1, n * h);
        grow(&mut self.h2, n * h);
        grow(&mut self.q, n);
        c[0].forward(x, n, &mut self.h1, true);
        c[1].forward(&self.h1, n, &mut self.h2, true);
        c[2].forward(&self.h2, n, &mut self.q, false);
    }

    /// Back-propagates `d_q (n,)` from the last [`CriticTape::forward`] on `x`: the six parameter gradients
    /// into `grads` (when given) and the input gradient into `d_x` (when given).
    pub(crate) fn backward(&mut self, c: &CriticLayers<'_>, x: &[f32], n: usize, d_q: &[f32], grads: Option<&mut [Vec<f32>]>, d_x: Option<&mut [f32]>) {
        let h = c[0].outputs;
        grow(&mut self.d_h1, n * h);
        grow(&mut self.d_h2, n * h);
        c[2].input_grad(n, d_q, &mut self.d_h2, false);
        relu_mask(&mut self.d_h2[..n * h], &self.h2[..n * h]);
        c[1].input_grad(n, &self.d_h2, &mut self.d_h1, false);
        relu_mask(&mut self.d_h1[..n * h], &self.h1[..n * h]);
        if let Some(g) = grads {
            let [w1, b1, w2, b2, w3, b3] = g else { panic!("a critic has six parameters") };
            c[2].param_grads(&self.h2, n, d_q, w3, b3);
            c[1].param_grads(&self.h1, n, &self.d_h2, w2, b2);
            c[0].param_grads(x, n, &self.d_h1, w1, b1);
        }
        if let Some(d_x) = d_x {
            c[0].input_grad(n, &self.d_h1, d_x, false);
        }
    }
}

/// The actor's activations over a batch, its reparameterised sample, and the scratch of its backward pass.
#[derive(Default)]
pub(crate) struct ActorTape {
    h1: Vec<f32>,
    h2: Vec<f32>,
    mean: Vec<f32>,
    raw: Vec<f32>,
    std: Vec<f32>,
    /// The squashed actions `tanh(u)` `(n, A)`.
    pub action: Vec<f32>,
    /// `log pi(action | obs)` per sample.
    pub log_prob: Vec<f32>,
    d_mean: Vec<f32>,
    d_raw: Vec<f32>,
    d_h1: Vec<f32>,
    d_h2: Vec<f32>,
}

impl ActorTape {
    /// The actor's pass on `obs (n, obs_dim)` and the sample `tanh(mean + std * eps)` with its log-probability,
    /// written as [`crate::sac::squashed_gaussian_log_prob`] computes it (in `f32`).
    pub(crate) fn forward(&mut self, l: &ActorLayers<'_>, obs: &[f32], n: usize, eps: &[f32], log_std_min: f32, log_std_max: f32) {
        let (h, a) = (l[0].outputs, l[2].outputs);
        for v in [&mut self.h1, &mut self.h2] {
            grow(v, n * h);
        }
        for v in [&mut self.mean, &mut self.raw, &mut self.std, &mut self.action] {
            grow(v, n * a);
        }
        grow(&mut self.log_prob, n);
        l[0].forward(obs, n, &mut self.h1, true);
        l[1].forward(&self.h1, n, &mut self.h2, true);
        l[2].forward(&self.h2, n, &mut self.mean, false);
        l[3].forward(&self.h2, n, &mut self.raw, false);
        let half = 0.5 * (log_std_max - log_std_min);
        let half_ln_2pi = 0.5 * (2.0 * std::f32::consts::PI).ln();
        for i in 0..n {
            let mut lp = 0.0f32;
            for j in i * a..(i + 1) * a {
                let log_std = self.raw[j].tanh() * half + (log_std_min + half);
                let std = log_std.exp();
                let u = self.mean[j] + std * eps[j];
                let z = (u - self.mean[j]) / std;
                let log_det = 2.0 * (std::f32::consts::LN_2 - u - softplus(-2.0 * u));
                lp += (-0.5 * z * z - log_std - half_ln_2pi) - log_det;
                self.std[j] = std;
                self.action[j] = u.tanh();
            }
            self.log_prob[i] = lp;
        }
    }

    /// Back-propagates the actor loss into the eight parameter gradients: `d_action = dL/da (n, A)` from
    /// the critics and `d_log_prob = dL/d log pi`, the same for every sample (`alpha / n`).
    #[allow(clippy::too_many_arguments)]
    pub(crate) fn backward(
        &mut self,
        l: &ActorLayers<'_>,
        obs: &[f32],
        n: usize,
        eps: &[f32],
        d_action: &[f32],
        d_log_prob: f32,
        log_std_min: f32,
        log_std_max: f32,
        grads: &mut [Vec<f32>],
    ) {
        let (h, a) = (l[0].outputs, l[2].outputs);
        for v in [&mut self.d_mean, &mut self.d_raw] {
            grow(v, n * a);
        }
        for v in [&mut self.d_h1, &mut self.d_h2] {
            grow(v, n * h);
        }
        let half = 0.5 * (log_std_max - log_std_min);
        for j in 0..n * a {
            let act = self.action[j];
            let v = d_action[j] * (1.0 - act * act) + d_log_prob * 2.0 * act;
            let d_log_std = v * self.std[j] * eps[j] - d_log_prob;
            let t = self.raw[j].tanh();
            self.d_mean[j] = v;
            self.d_raw[j] = d_log_std * half * (1.0 - t * t);
        }
        let [w1, b1, w2, b2, wm, bm, ws, bs] = grads else { panic!("the actor has eight parameters") };
        l[2].param_grads(&self.h2, n, &self.d_mean, wm, bm);
        l[3].param_grads(&self.h2, n, &self.d_raw, ws, bs);
        l[2].input_grad(n, &self.d_mean, &mut self.d_h2, false);
        l[3].input_grad(n, &self.d_raw, &mut self.d_h2, true);
        relu_mask(&mut self.d_h2[..n * h], &self.h2[..n * h]);
        l[1].param_grads(&self.h1, n, &self.d_h2, w2, b2);
        l[1].input_grad(n, &self.d_h2, &mut self.d_h1, false);
        relu_mask(&mut self.d_h1[..n * h], &self.h1[..n * h]);
        l[0].param_grads(obs, n, &self.d_h1, w1, b1);
    }
}

fn softplus(x: f32) -> f32 {
    x.max(0.0) + (-x.abs()).exp().ln_1p()
}

/// `concat(obs, action)` rows into `out` (`n` rows of `obs_dim + act_dim`).
pub(crate) fn concat_rows(obs: &[f32], obs_dim: usize, action: &[f32], act_dim: usize, n: usize, out: &mut Vec<f32>) {
    let w = obs_dim + act_dim;
    grow(out, n * w);
    for i in 0..n {
        out[i * w..i * w + obs_dim].copy_from_slice(&obs[i * obs_dim..(i + 1) * obs_dim]);
        out[i * w + obs_dim..(i + 1) * w].copy_from_slice(&action[i * act_dim..(i + 1) * act_dim]);
    }
}

/// Everything the written-out update keeps between updates (grown to the largest batch seen).
#[derive(Default)]
pub(crate) struct SacTapes {
    pub actor: ActorTape,
    pub c1: CriticTape,
    pub c2: CriticTape,
    /// `concat(obs, action)` of the batch, of `(obs, a ~ pi)` for the actor loss, and of `(next obs, a')`.
    pub x: Vec<f32>,
    pub xa: Vec<f32>,
    pub next_x: Vec<f32>,
    /// `min(Q1', Q2')` at `(s', a')`, averaged with earlier tasks' critics for the Average baseline.
    pub next_v: Vec<f32>,
    pub d_q1: Vec<f32>,
    pub d_q2: Vec<f32>,
    pub d_x1: Vec<f32>,
    pub d_x2: Vec<f32>,
    pub d_action: Vec<f32>,
    /// Gradients of `q1.*` then `q2.*` (the critic optimiser's order), and of `actor.*`.
    pub critic_grads: Vec<Vec<f32>>,
    pub actor_grads: Vec<Vec<f32>>,
}

impl SacTapes {
    /// Sizes `d_q*` to `n` and `d_x*`, `d_action` to the batch's rows.
    pub(crate) fn grow_batch(&mut self, n: usize, obs_dim: usize, act_dim: usize) {
        for v in [&mut self.next_v, &mut self.d_q1, &mut self.d_q2] {
            grow(v, n);
        }
        for v in [&mut self.d_x1, &mut self.d_x2] {
            grow(v, n * (obs_dim + act_dim));
        }
        grow(&mut self.d_action, n * act_dim);
    }
}
