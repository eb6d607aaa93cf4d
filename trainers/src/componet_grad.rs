//! A CompoNet module ([`crate::componet`]) written out for an update: the forward pass of its output from its
//! encoding `h` `(n, input)` and the earlier modules' outputs `Phi` `(n, k, A)`, as `gemm` products into
//! buffers kept between updates, and the backward pass into its parameter gradients (the internal
//! policy's, the attention heads' and the output layer's), and the encoding's gradient where the encoding
//! trains (PPO's: its column's CNN; SAC's is the observation). The earlier modules are held, so `Phi` is a
//! constant here and only the module's own output row `v` of `Phi'` carries a gradient.
//!
//! An attention's backward, scores `s_r = q . k_r / sqrt(d)` and weights `w = softmax(s)`:
//!
//! ```text
//! d s_r = w_r (d w_r - sum_r' w_r' d w_r'),   d q = sum_r d s_r k_r / sqrt(d),   d k_r = d s_r q / sqrt(d)
//! ```
//!
//! The attention's per-sample loops are compiled for each x86-64 level as [`crate::linalg`]'s elementwise
//! loops are, their dot products in [`dot_product`]'s fixed lanes.

use crate::componet::positional_encoding;
use multiversion::multiversion;

use crate::linalg::{dot_product, grow, relu_mask, Dense};

/// A module's layers as slices: its internal policy (ReLU after each), its attention heads (`out_query`,
/// `out_key`, `in_query`, `in_key`, `in_value`; none for the first module) and its output layer.
pub(crate) struct ModuleDense<'a> {
    pub policy: Vec<Dense<'a>>,
    pub heads: Option<[Dense<'a>; 5]>,
    pub output: Dense<'a>,
}

/// A module's activations over a batch, and the scratch of its backward pass.
#[derive(Default)]
pub(crate) struct ModuleTape {
    /// The positional encoding of `pe_rows` rows of A.
    pe: Vec<f32>,
    pe_rows: (usize, usize),
    q_out: Vec<f32>,
    xe_out: Vec<f32>,
    keys_out: Vec<f32>,
    w_out: Vec<f32>,
    v: Vec<f32>,
    phi_v: Vec<f32>,
    q_in: Vec<f32>,
    xe_in: Vec<f32>,
    keys_in: Vec<f32>,
    w_in: Vec<f32>,
    values: Vec<f32>,
    xh: Vec<f32>,
    acts: Vec<Vec<f32>>,
    /// The module's output `(n, A)`.
    pub out: Vec<f32>,
    d_acts: Vec<Vec<f32>>,
    d_xh: Vec<f32>,
    d_w: Vec<f32>,
    d_values: Vec<f32>,
    d_keys: Vec<f32>,
    d_q: Vec<f32>,
    d_v: Vec<f32>,
    row_d: Vec<f32>,
    row_a: Vec<f32>,
}

/// `w = softmax_r(q . keys_r / sqrt(d))` per sample: `q` `(n, d)`, `keys` `(n * r, d)`, `w` `(n, r)`.
#[multiversion(targets = "simd")]
fn attend(q: &[f32], keys: &[f32], n: usize, r: usize, d: usize, w: &mut [f32]) {
    let scale = (d as f64).sqrt() as f32;
    for i in 0..n {
        let qi = &q[i * d..(i + 1) * d];
        let wi = &mut w[i * r..(i + 1) * r];
        for (j, wj) in wi.iter_mut().enumerate() {
            let k = &keys[(i * r + j) * d..(i * r + j + 1) * d];
            *wj = dot_product(qi, k) / scale;
        }
        let max = wi.iter().copied().fold(f32::NEG_INFINITY, f32::max);
        let mut sum = 0.0;
        for wj in wi.iter_mut() {
            *wj = (*wj - max).exp();
            sum += *wj;
        }
        wi.iter_mut().for_each(|wj| *wj /= sum);
    }
}

/// `out[i] = sum_r w[i, r] x[i, r]`: `w` `(n, r)`, `x` `(n * r, width)`, `out` `(n, width)`.
#[multiversion(targets = "simd")]
fn weighted_rows(w: &[f32], x: &[f32], n: usize, r: usize, width: usize, out: &mut [f32]) {
    for i in 0..n {
        let o = &mut out[i * width..(i + 1) * width];
        o.fill(0.0);
        for j in 0..r {
            let wj = w[i * r + j];
            o.iter_mut().zip(&x[(i * r + j) * width..(i * r + j + 1) * width]).for_each(|(o, x)| *o += wj * x);
        }
    }
}

/// The backward of [`attend`] given `d_w` (overwritten with `d s`): `d_q` `(n, d)` and `d_keys` `(n * r, d)`.
#[multiversion(targets = "simd")]
fn attend_backward(q: &[f32], keys: &[f32], w: &[f32], d_w: &mut [f32], n: usize, r: usize, d: usize, d_q: &mut [f32], d_keys: &mut [f32]) {
    let scale = (d as f64).sqrt() as f32;
    for i in 0..n {
        let (wi, dwi) = (&w[i * r..(i + 1) * r], &mut d_w[i * r..(i + 1) * r]);
        let dot: f32 = wi.iter().zip(dwi.iter()).map(|(a, b)| a * b).sum();
        dwi.iter_mut().zip(wi).for_each(|(g, w)| *g = w * (*g - dot) / scale);
        let dq = &mut d_q[i * d..(i + 1) * d];
        dq.fill(0.0);
        let qi = &q[i * d..(i + 1) * d];
        for (j, &g) in dwi.iter().enumerate() {
            let row = (i * r + j) * d..(i * r + j + 1) * d;
            dq.iter_mut().zip(&keys[row.clone()]).for_each(|(o, k)| *o += g * k);
            d_keys[row].iter_mut().zip(qi).for_each(|(o, q)| *o = g * q);
        }
    }
}

/// Row `j` of each sample's `r` rows of `x` `(n * r, width)` into `out` `(n, width)`.
fn rows_at(x: &[f32], n: usize, r: usize, j: usize, width: usize, out: &mut [f32]) {
    for i in 0..n {
        out[i * width..(i + 1) * width].copy_from_slice(&x[(i * r + j) * width..(i * r + j + 1) * width]);
    }
}

impl ModuleTape {
    /// The module's output into [`ModuleTape::out`], from `h` `(n, input)` and `phi` `(n, k, A)` (with k;
    /// `None` for the first module), as [`crate::componet::ModuleLayers::output`] computes it.
    pub(crate) fn forward(&mut self, m: &ModuleDense<'_>, h: &[f32], n: usize, phi: Option<(&[f32], usize)>) {
        let (input, a) = (m.policy[0].inputs - m.heads.as_ref().map_or(0, |hd| hd[0].outputs), m.output.outputs);
        grow(&mut self.out, n * a);
        self.acts.resize_with(m.policy.len(), Vec::new);
        let mut x: &[f32] = h;
        if let (Some(heads), Some((phi, k))) = (&m.heads, phi) {
            let d = heads[0].outputs;
            let r = k + 1;
            if self.pe_rows != (r, a) {
                (self.pe, self.pe_rows) = (positional_encoding(r, a), (r, a));
            }
            for (v, len) in [(&mut self.q_out, n * d), (&mut self.q_in, n * d), (&mut self.v, n * a), (&mut self.w_out, n * k), (&mut self.w_in, n * r)] {
                grow(v, len);
            }
            for (v, len) in [(&mut self.xe_out, n * k * a), (&mut self.keys_out, n * k * d), (&mut self.phi_v, n * r * a), (&mut self.xe_in, n * r * a)] {
                grow(v, len);
            }
            for (v, len) in [(&mut self.keys_in, n * r * d), (&mut self.values, n * r * d), (&mut self.xh, n * (d + input))] {
                grow(v, len);
            }
            // Output head: v = sum_r softmax(q . key(Phi_r + E_r)) Phi_r.
            heads[0].forward(h, n, &mut self.q_out, false);
            for i in 0..n {
                for j in 0..k {
                    for c in 0..a {
                        self.xe_out[(i * k + j) * a + c] = phi[(i * k + j) * a + c] + self.pe[j * a + c];
                    }
                }
            }
            heads[1].forward(&self.xe_out, n * k, &mut self.keys_out, false);
            attend(&self.q_out, &self.keys_out, n, k, d, &mut self.w_out);
            weighted_rows(&self.w_out, phi, n, k, a, &mut self.v);
            // Input head over Phi' = [Phi; v]: x = sum_r softmax(q' . key'(Phi'_r + E_r)) value'(Phi'_r).
            for i in 0..n {
                self.phi_v[i * r * a..(i * r + k) * a].copy_from_slice(&phi[i * k * a..(i + 1) * k * a]);
                self.phi_v[(i * r + k) * a..(i + 1) * r * a].copy_from_slice(&self.v[i * a..(i + 1) * a]);
            }
            for (xe, (p, e)) in self.xe_in[..n * r * a].iter_mut().zip(self.phi_v.iter().zip(self.pe.iter().cycle())) {
                *xe = p + e;
            }
            heads[2].forward(h, n, &mut self.q_in, false);
            heads[3].forward(&self.xe_in, n * r, &mut self.keys_in, false);
            attend(&self.q_in, &self.keys_in, n, r, d, &mut self.w_in);
            heads[4].forward(&self.phi_v, n * r, &mut self.values, false);
            // [x, h], the internal policy's input.
            let w = d + input;
            grow(&mut self.d_q, n * d);
            weighted_rows(&self.w_in, &self.values, n, r, d, &mut self.d_q);
            for i in 0..n {
                self.xh[i * w..i * w + d].copy_from_slice(&self.d_q[i * d..(i + 1) * d]);
                self.xh[i * w + d..(i + 1) * w].copy_from_slice(&h[i * input..(i + 1) * input]);
            }
            x = &self.xh;
        }
        for (l, layer) in m.policy.iter().enumerate() {
            grow(&mut self.acts[l], n * layer.outputs);
            let (before, rest) = self.acts.split_at_mut(l);
            let input = if l == 0 { x } else { &before[l - 1] };
            layer.forward(input, n, &mut rest[0], true);
        }
        m.output.forward(self.acts.last().expect("an internal policy layer"), n, &mut self.out, false);
        if m.heads.is_some() && phi.is_some() {
            self.out[..n * a].iter_mut().zip(&self.v).for_each(|(o, v)| *o += v);
        }
    }

    /// Back-propagates `d_out` `(n, A)` from the last [`ModuleTape::forward`] on the same `h` and `phi`:
    /// the output layer's gradients into `output`, the internal policy's and then the heads' (weight, bias
    /// each, in [`crate::componet::ModuleLayers::layers`]'s order) into `module`, and the gradient of `h`
    /// `(n, input)` into `d_h` where given (overwritten).
    #[allow(clippy::too_many_arguments)]
    pub(crate) fn backward(
        &mut self,
        m: &ModuleDense<'_>,
        h: &[f32],
        n: usize,
        phi: Option<(&[f32], usize)>,
        d_out: &[f32],
        output: [&mut Vec<f32>; 2],
        module: &mut [Vec<f32>],
        mut d_h: Option<&mut [f32]>,
    ) {
        let a = m.output.outputs;
        let layers = m.policy.len();
        self.d_acts.resize_with(layers, Vec::new);
        let [ow, ob] = output;
        m.output.param_grads(&self.acts[layers - 1], n, d_out, ow, ob);
        for (l, layer) in m.policy.iter().enumerate() {
            grow(&mut self.d_acts[l], n * layer.outputs);
        }
        m.output.input_grad(n, d_out, &mut self.d_acts[layers - 1], false);
        let heads = m.heads.as_ref().zip(phi);
        let (policy_grads, head_grads) = module.split_at_mut(2 * layers);
        for l in (0..layers).rev() {
            relu_mask(&mut self.d_acts[l][..n * m.policy[l].outputs], &self.acts[l][..n * m.policy[l].outputs]);
            let [pw, pb] = &mut policy_grads[2 * l..2 * l + 2] else { unreachable!("two gradients a layer") };
            let (before, rest) = self.d_acts.split_at_mut(l);
            let input: &[f32] = if l > 0 { &self.acts[l - 1] } else if heads.is_some() { &self.xh } else { h };
            m.policy[l].param_grads(input, n, &rest[0], pw, pb);
            if l > 0 {
                m.policy[l].input_grad(n, &rest[0], &mut before[l - 1], false);
            } else if heads.is_some() {
                grow(&mut self.d_xh, n * m.policy[0].inputs);
                m.policy[0].input_grad(n, &rest[0], &mut self.d_xh, false);
            } else if let Some(d_h) = d_h.as_deref_mut() {
                m.policy[0].input_grad(n, &rest[0], d_h, false);
            }
        }
        let Some((heads, (phi, k))) = heads else { return };
        let (d, r) = (heads[0].outputs, k + 1);
        let w = m.policy[0].inputs;
        // h reaches the internal policy as the last columns of [x, h], and both heads' queries (below).
        if let Some(d_h) = d_h.as_deref_mut() {
            let input = w - d;
            for i in 0..n {
                d_h[i * input..(i + 1) * input].copy_from_slice(&self.d_xh[i * w + d..(i + 1) * w]);
            }
        }
        for (v, len) in [(&mut self.d_w, n * r), (&mut self.d_values, n * r * d), (&mut self.d_keys, n * r * d), (&mut self.d_q, n * d), (&mut self.row_d, n * d), (&mut self.row_a, n * a)] {
            grow(v, len);
        }
        // v reaches the output directly.
        self.d_v.clear();
        self.d_v.extend_from_slice(&d_out[..n * a]);
        // x = sum_r w_in[r] values[r], with d x the first d columns of d [x, h].
        for i in 0..n {
            let dx = &self.d_xh[i * w..i * w + d];
            for j in 0..r {
                let row = (i * r + j) * d..(i * r + j + 1) * d;
                self.d_w[i * r + j] = dot_product(dx, &self.values[row.clone()]);
                let wj = self.w_in[i * r + j];
                self.d_values[row].iter_mut().zip(dx).for_each(|(o, g)| *o = wj * g);
            }
        }
        let [oqw, oqb, okw, okb, iqw, iqb, ikw, ikb, ivw, ivb] = head_grads else { panic!("five heads, two gradients each") };
        heads[4].param_grads(&self.phi_v, n * r, &self.d_values, ivw, ivb);
        // Phi'_k = v: back through the value projection of its row.
        rows_at(&self.d_values, n, r, k, d, &mut self.row_d);
        heads[4].input_grad(n, &self.row_d, &mut self.row_a, false);
        self.d_v.iter_mut().zip(&self.row_a).for_each(|(g, x)| *g += x);
        attend_backward(&self.q_in, &self.keys_in, &self.w_in, &mut self.d_w, n, r, d, &mut self.d_q, &mut self.d_keys);
        heads[2].param_grads(h, n, &self.d_q, iqw, iqb);
        if let Some(d_h) = d_h.as_deref_mut() {
            heads[2].input_grad(n, &self.d_q, d_h, true);
        }
        heads[3].param_grads(&self.xe_in, n * r, &self.d_keys, ikw, ikb);
        // ... and through the key of its row.
        rows_at(&self.d_keys, n, r, k, d, &mut self.row_d);
        heads[3].input_grad(n, &self.row_d, &mut self.row_a, false);
        self.d_v.iter_mut().zip(&self.row_a).for_each(|(g, x)| *g += x);
        // v = sum_r w_out[r] Phi_r, Phi held.
        for i in 0..n {
            let dv = &self.d_v[i * a..(i + 1) * a];
            for j in 0..k {
                self.d_w[i * k + j] = dv.iter().zip(&phi[(i * k + j) * a..(i * k + j + 1) * a]).map(|(a, b)| a * b).sum();
            }
        }
        attend_backward(&self.q_out, &self.keys_out, &self.w_out, &mut self.d_w, n, k, d, &mut self.d_q, &mut self.d_keys);
        heads[0].param_grads(h, n, &self.d_q, oqw, oqb);
        if let Some(d_h) = d_h {
            heads[0].input_grad(n, &self.d_q, d_h, true);
        }
        heads[1].param_grads(&self.xe_out, n * k, &self.d_keys, okw, okb);
    }
}
