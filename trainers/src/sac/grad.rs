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
//!
//! A progressive actor (ProgressiveNet's, of several columns) is the same passes with its held columns
//! forward only: each held column's `fc1` activations `h1^(j)`, and `fc2`'s pre-activation gains
//! `sum_j U_j h1^(j)`; the backward adds each lateral's gradient `dU_j = d_pre2^T h1^(j)` and sends nothing
//! into the held columns, which do not train.
//!
//! A CompoNet actor's mean is its last module's output ([`crate::componet_grad`]) over the held modules'
//! means, computed forward only in order (module 0 a plain actor's `fc1`, `fc2`, `fc_mean`); its log-std is
//! `fc_logstd` over its own `fc1`, `fc2` as the plain actor's. The held modules' means depend on their frozen
//! parameters and the observation alone, so [`crate::Sac`] keeps them for each replay slot (made when the slot
//! is first sampled, for one fingerprint of those parameters, [`held_fingerprint`]) and hands the passes them.

use crate::componet_grad::{ModuleDense, ModuleTape};
use crate::linalg::{fingerprint, grow, matmul, relu_mask, Dense, View};

/// A critic's three layers, in order.
pub(crate) type CriticLayers<'a> = [Dense<'a>; 3];

/// An actor's layers: its own four (the trunk `fc1`, `fc2` and the heads `fc_mean`, `fc_logstd`) and, for a
/// progressive actor, each held column's `fc1` with the lateral (no bias) from its activations into `fc2`.
pub(crate) struct ActorLayers<'a> {
    pub own: [Dense<'a>; 4],
    pub held: Vec<(Dense<'a>, Dense<'a>)>,
    pub compo: Option<CompoLayers<'a>>,
}

/// A CompoNet actor's modules: the first (held; a plain actor's `fc1`, `fc2`, `fc_mean`), the held ones
/// after it, and the last (training; its output layer the actor's own `fc_mean`).
pub(crate) struct CompoLayers<'a> {
    pub first: [Dense<'a>; 3],
    pub held: Vec<ModuleDense<'a>>,
    pub last: ModuleDense<'a>,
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
    /// The held columns' `fc1` activations, one `(n, H)` block each.
    held_h1: Vec<f32>,
    /// CompoNet: the held modules' means `Phi` `(n, k, A)`, the first module's trunk, a contiguous copy of
    /// Phi's first rows, the held modules' and the last module's tapes.
    phi: Vec<f32>,
    first_h1: Vec<f32>,
    first_h2: Vec<f32>,
    phi_j: Vec<f32>,
    modules: Vec<ModuleTape>,
    last: ModuleTape,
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
    /// A CompoNet actor's held modules' means `Phi (n, k, A)` of the same observations may be given as `held`
    /// ([`ActorTape::held_phi`]): they are then not computed again.
    #[allow(clippy::too_many_arguments)]
    pub(crate) fn forward(&mut self, layers: &ActorLayers<'_>, obs: &[f32], n: usize, eps: &[f32], log_std_min: f32, log_std_max: f32, held: Option<&[f32]>) {
        let l = &layers.own;
        let (h, a) = (l[0].outputs, l[2].outputs);
        for v in [&mut self.h1, &mut self.h2] {
            grow(v, n * h);
        }
        grow(&mut self.held_h1, layers.held.len() * n * h);
        for v in [&mut self.mean, &mut self.raw, &mut self.std, &mut self.action] {
            grow(v, n * a);
        }
        grow(&mut self.log_prob, n);
        l[0].forward(obs, n, &mut self.h1, true);
        l[1].forward(&self.h1, n, &mut self.h2, layers.held.is_empty());
        if !layers.held.is_empty() {
            // fc2's pre-activation plus each held column's lateral, in the columns' order, then the ReLU.
            for (j, (fc1, lateral)) in layers.held.iter().enumerate() {
                let h1 = &mut self.held_h1[j * n * h..(j + 1) * n * h];
                fc1.forward(obs, n, h1, true);
                matmul(&mut self.h2, View::rows(h1, n, h), View::rows(lateral.w, h, h).t(), true);
            }
            self.h2[..n * h].iter_mut().for_each(|v| *v = v.max(0.0));
        }
        match &layers.compo {
            None => l[2].forward(&self.h2, n, &mut self.mean, false),
            Some(c) => self.compo_mean(c, obs, n, h, a, held),
        }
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

    /// Back-propagates the actor loss into the parameter gradients (the eight of its own layers, then each
    /// lateral's or a CompoNet module's internal policy and heads): `d_action = dL/da (n, A)` from the critics and `d_log_prob = dL/d log pi`, the same for
    /// every sample (`alpha / n`).
    #[allow(clippy::too_many_arguments)]
    pub(crate) fn backward(
        &mut self,
        layers: &ActorLayers<'_>,
        obs: &[f32],
        n: usize,
        eps: &[f32],
        d_action: &[f32],
        d_log_prob: f32,
        log_std_min: f32,
        log_std_max: f32,
        grads: &mut [Vec<f32>],
    ) {
        let l = &layers.own;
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
        let (own, laterals) = grads.split_at_mut(8);
        let [w1, b1, w2, b2, wm, bm, ws, bs] = own else { panic!("the actor has eight parameters of its own") };
        l[3].param_grads(&self.h2, n, &self.d_raw, ws, bs);
        match &layers.compo {
            None => {
                l[2].param_grads(&self.h2, n, &self.d_mean, wm, bm);
                l[2].input_grad(n, &self.d_mean, &mut self.d_h2, false);
                l[3].input_grad(n, &self.d_raw, &mut self.d_h2, true);
            }
            // The mean is the last module's (its output layer `fc_mean`); the trunk serves the log-std alone.
            Some(c) => {
                let k = 1 + c.held.len();
                self.last.backward(&c.last, obs, n, Some((&self.phi[..n * k * a], k)), &self.d_mean, [wm, bm], laterals, None);
                l[3].input_grad(n, &self.d_raw, &mut self.d_h2, false);
            }
        }
        relu_mask(&mut self.d_h2[..n * h], &self.h2[..n * h]);
        l[1].param_grads(&self.h1, n, &self.d_h2, w2, b2);
        for (j, ((_, lateral), d_u)) in layers.held.iter().zip(laterals.iter_mut()).enumerate() {
            lateral.param_grads(&self.held_h1[j * n * h..(j + 1) * n * h], n, &self.d_h2, d_u, &mut []);
        }
        l[1].input_grad(n, &self.d_h2, &mut self.d_h1, false);
        relu_mask(&mut self.d_h1[..n * h], &self.h1[..n * h]);
        l[0].param_grads(obs, n, &self.d_h1, w1, b1);
    }
}

impl ActorTape {
    /// A CompoNet actor's mean into `mean`: the held modules' means in order (each over the ones before it),
    /// or `held`, then the last module's over all of them.
    fn compo_mean(&mut self, c: &CompoLayers<'_>, obs: &[f32], n: usize, h: usize, a: usize, held: Option<&[f32]>) {
        let k = 1 + c.held.len();
        grow(&mut self.phi, n * k * a);
        match held {
            Some(phi) => self.phi[..n * k * a].copy_from_slice(&phi[..n * k * a]),
            None => self.held_means(c, obs, n, h, a),
        }
        self.last.forward(&c.last, obs, n, Some((&self.phi[..n * k * a], k)));
        self.mean[..n * a].copy_from_slice(&self.last.out[..n * a]);
    }

    /// A CompoNet actor's held modules' means `Phi (n, k, A)` of `obs` into `out`. They depend on the held
    /// modules alone, which no update changes, so [`crate::Sac`] keeps them for each replay transition.
    pub(crate) fn held_phi(&mut self, c: &CompoLayers<'_>, obs: &[f32], n: usize, out: &mut [f32]) {
        let (h, a, k) = (c.first[0].outputs, c.first[2].outputs, 1 + c.held.len());
        grow(&mut self.phi, n * k * a);
        self.held_means(c, obs, n, h, a);
        out[..n * k * a].copy_from_slice(&self.phi[..n * k * a]);
    }

    /// The held modules' means in order into `phi`, each over the ones before it.
    fn held_means(&mut self, c: &CompoLayers<'_>, obs: &[f32], n: usize, h: usize, a: usize) {
        let k = 1 + c.held.len();
        grow(&mut self.mean, n * a);
        grow(&mut self.first_h1, n * h);
        grow(&mut self.first_h2, n * h);
        grow(&mut self.phi_j, n * k * a);
        self.modules.resize_with(c.held.len(), ModuleTape::default);
        // Row `j` of Phi from a module's output `(n, A)`.
        let put = |phi: &mut [f32], j: usize, out: &[f32]| {
            for i in 0..n {
                phi[(i * k + j) * a..(i * k + j + 1) * a].copy_from_slice(&out[i * a..(i + 1) * a]);
            }
        };
        c.first[0].forward(obs, n, &mut self.first_h1, true);
        c.first[1].forward(&self.first_h1, n, &mut self.first_h2, true);
        c.first[2].forward(&self.first_h2, n, &mut self.mean, false);
        put(&mut self.phi, 0, &self.mean);
        for (j, (m, tape)) in c.held.iter().zip(self.modules.iter_mut()).enumerate() {
            let rows = j + 1;
            for i in 0..n {
                self.phi_j[i * rows * a..(i + 1) * rows * a].copy_from_slice(&self.phi[i * k * a..(i * k + rows) * a]);
            }
            tape.forward(m, obs, n, Some((&self.phi_j[..n * rows * a], rows)));
            put(&mut self.phi, rows, &tape.out);
        }
    }
}

/// A fingerprint of a CompoNet actor's held modules' parameters (every weight and bias, bit for bit): what a
/// cache of their outputs is valid for.
pub(crate) fn held_fingerprint(c: &CompoLayers<'_>) -> u64 {
    let dense = c.first.iter().chain(c.held.iter().flat_map(|m| m.policy.iter().chain(m.heads.iter().flatten()).chain([&m.output])));
    fingerprint(dense.flat_map(|d| [d.w, d.b]))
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
