//! A CompoNet module ([`crate::componet`]) written out for an update: the forward pass of its output from its
//! encoding `h` `(n, input)` and the earlier modules' outputs `Phi` `(n, k, A)`, as `gemm` products into
//! buffers kept between updates, and the backward pass into its parameter gradients (the internal
//! policy's, the attention heads' and the output layer's), and the encoding's gradient where the encoding
//! trains (PPO's: its column's CNN; SAC's is the observation). The earlier modules are held, so `Phi` is a
//! constant here and only the module's own output row `v` of `Phi'` carries a gradient.
//!
//! Neither head makes its keys or values (`n r d` values each, for `r` rows): a score is
//! `q . (Wk x_r + bk) = qk . x_r + c` with `qk = Wk^T q` (A values) and `c = q . bk`, and the input head's
//! output is `sum_r u_r (Wv Phi'_r + bv) = Wv y + bv` with `y = sum_r u_r Phi'_r`, as the weights sum to one.
//! The same function as the paper's (and [`crate::componet`]'s) in other sums; a head then costs products
//! of `n` rows whatever the number of modules. Its backward, scores `s_r = (qk . x_r + c) / sqrt(d)` and
//! weights `w = softmax(s)`:
//!
//! ```text
//! d s_r = w_r (d w_r - sum_r' w_r' d w_r'),   g_r = d s_r / sqrt(d)
//! d qk = sum_r g_r x_r,   d c = sum_r g_r,   d x_r = g_r qk
//! d Wk = q^T d qk,   d bk = q^T d c,   d q = d qk Wk^T + d c bk
//! ```
//!
//! The attention's per-sample loops are compiled for each x86-64 level as [`crate::linalg`]'s elementwise
//! loops are; a query's product with its key bias (`d` values) takes [`dot_product`]'s fixed lanes, the
//! scores' products over `A` values are too short to gain from them.

use crate::componet::positional_encoding;
use multiversion::multiversion;

use crate::linalg::{dot_product, grow, matmul, matmul_wt, relu_mask, Dense, View};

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
    /// Each head's query `(n, d)`, its key projection's weight over it `qk` `(n, A)` and bias over it `c`
    /// `(n,)` ([`query_keys`]), its rows plus their encoding `xe` `(n * r, A)` and its weights `(n, r)`.
    q_out: Vec<f32>,
    qk_out: Vec<f32>,
    c_out: Vec<f32>,
    xe_out: Vec<f32>,
    w_out: Vec<f32>,
    /// The output head's `v` `(n, A)`, and `Phi' = [Phi; v]` `(n * r, A)`.
    v: Vec<f32>,
    phi_v: Vec<f32>,
    q_in: Vec<f32>,
    qk_in: Vec<f32>,
    c_in: Vec<f32>,
    xe_in: Vec<f32>,
    w_in: Vec<f32>,
    /// The input head's weighted rows `y = sum_r u_r Phi'_r` `(n, A)`, its output `x = value'(y)` `(n, d)`,
    /// and `[x, h]`.
    y: Vec<f32>,
    x: Vec<f32>,
    xh: Vec<f32>,
    acts: Vec<Vec<f32>>,
    /// The module's output `(n, A)`.
    pub out: Vec<f32>,
    d_acts: Vec<Vec<f32>>,
    d_xh: Vec<f32>,
    d_x: Vec<f32>,
    d_y: Vec<f32>,
    d_w: Vec<f32>,
    d_qk: Vec<f32>,
    d_c: Vec<f32>,
    d_q: Vec<f32>,
    d_v: Vec<f32>,
}

/// A head's query `q` `(n, d)` through its key projection (`Wk` `(d, A)`, `bk`): `qk = q Wk` `(n, A)` and
/// `c = q . bk` `(n,)`, so that its score of a row `x` is `q . (Wk x + bk) = qk . x + c`, the keys never made.
fn query_keys(key: &Dense<'_>, q: &[f32], n: usize, qk: &mut [f32], c: &mut [f32]) {
    let d = key.outputs;
    // q Wk is the product a gradient through the layer takes.
    key.input_grad(n, q, qk, false);
    for (c, q) in c[..n].iter_mut().zip(q.chunks_exact(d)) {
        *c = dot_product(q, key.b);
    }
}

/// From the scores' gradients through [`query_keys`] (`d_qk` `(n, A)`, `d_c` `(n,)`): the key projection's
/// weight and bias gradients, `q^T d_qk` `(d, A)` and `q^T d_c`, and the query's `d_q = d_qk Wk^T + d_c bk`
/// `(n, d)` (overwritten).
#[allow(clippy::too_many_arguments)]
fn query_keys_backward(key: &Dense<'_>, q: &[f32], n: usize, d_qk: &[f32], d_c: &[f32], dw: &mut [f32], db: &mut [f32], d_q: &mut [f32]) {
    let (d, a) = (key.outputs, key.inputs);
    let q_t = View::rows(q, n, d).t();
    matmul(dw, q_t, View::rows(d_qk, n, a), false);
    matmul(db, q_t, View::rows(d_c, n, 1), false);
    matmul_wt(d_q, View::rows(d_qk, n, a), View::rows(key.w, d, a), false);
    for (dq, &g) in d_q[..n * d].chunks_exact_mut(d).zip(&d_c[..n]) {
        dq.iter_mut().zip(key.b).for_each(|(o, b)| *o += g * b);
    }
}

/// `w = softmax_r((qk . xe_r + c) / sqrt(d))` per sample: `qk` `(n, A)`, `c` `(n,)`, `xe` `(n * r, A)`, `w`
/// `(n, r)`.
#[multiversion(targets = "simd")]
#[allow(clippy::too_many_arguments)]
fn attend(qk: &[f32], c: &[f32], xe: &[f32], n: usize, r: usize, a: usize, d: usize, w: &mut [f32]) {
    let scale = (d as f64).sqrt() as f32;
    for i in 0..n {
        let qi = &qk[i * a..(i + 1) * a];
        let wi = &mut w[i * r..(i + 1) * r];
        for (j, wj) in wi.iter_mut().enumerate() {
            let x = &xe[(i * r + j) * a..(i * r + j + 1) * a];
            *wj = (qi.iter().zip(x).map(|(q, x)| q * x).sum::<f32>() + c[i]) / scale;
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

/// The backward of [`attend`] given `d_w`, overwritten with the scores' gradients over the scale `g_r = d s_r
/// / sqrt(d)`: `d_qk = sum_r g_r xe_r` `(n, A)` and `d_c = sum_r g_r` `(n,)` (zero but for rounding, as a
/// softmax ignores what all its scores share; a row's own gradient is `g_r qk`).
#[multiversion(targets = "simd")]
#[allow(clippy::too_many_arguments)]
fn attend_backward(xe: &[f32], w: &[f32], d_w: &mut [f32], n: usize, r: usize, a: usize, d: usize, d_qk: &mut [f32], d_c: &mut [f32]) {
    let scale = (d as f64).sqrt() as f32;
    for i in 0..n {
        let (wi, dwi) = (&w[i * r..(i + 1) * r], &mut d_w[i * r..(i + 1) * r]);
        let dot: f32 = wi.iter().zip(dwi.iter()).map(|(a, b)| a * b).sum();
        dwi.iter_mut().zip(wi).for_each(|(g, w)| *g = w * (*g - dot) / scale);
        let dq = &mut d_qk[i * a..(i + 1) * a];
        dq.fill(0.0);
        for (j, &g) in dwi.iter().enumerate() {
            dq.iter_mut().zip(&xe[(i * r + j) * a..(i * r + j + 1) * a]).for_each(|(o, x)| *o += g * x);
        }
        d_c[i] = dwi.iter().sum();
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
            for (v, len) in [(&mut self.q_out, n * d), (&mut self.q_in, n * d), (&mut self.x, n * d), (&mut self.xh, n * (d + input))] {
                grow(v, len);
            }
            for (v, len) in [(&mut self.qk_out, n * a), (&mut self.qk_in, n * a), (&mut self.v, n * a), (&mut self.y, n * a), (&mut self.c_out, n), (&mut self.c_in, n)] {
                grow(v, len);
            }
            for (v, len) in [(&mut self.w_out, n * k), (&mut self.w_in, n * r), (&mut self.xe_out, n * k * a), (&mut self.phi_v, n * r * a), (&mut self.xe_in, n * r * a)] {
                grow(v, len);
            }
            // Output head: v = sum_r softmax(q . key(Phi_r + E_r)) Phi_r, each score qk . (Phi_r + E_r) + c.
            heads[0].forward(h, n, &mut self.q_out, false);
            query_keys(&heads[1], &self.q_out, n, &mut self.qk_out, &mut self.c_out);
            for i in 0..n {
                for j in 0..k {
                    for c in 0..a {
                        self.xe_out[(i * k + j) * a + c] = phi[(i * k + j) * a + c] + self.pe[j * a + c];
                    }
                }
            }
            attend(&self.qk_out, &self.c_out, &self.xe_out, n, k, a, d, &mut self.w_out);
            weighted_rows(&self.w_out, phi, n, k, a, &mut self.v);
            // Input head over Phi' = [Phi; v]: x = sum_r softmax(q' . key'(Phi'_r + E_r)) value'(Phi'_r), which is
            // value'(y) for y = sum_r u_r Phi'_r, as the weights u sum to 1.
            for i in 0..n {
                self.phi_v[i * r * a..(i * r + k) * a].copy_from_slice(&phi[i * k * a..(i + 1) * k * a]);
                self.phi_v[(i * r + k) * a..(i + 1) * r * a].copy_from_slice(&self.v[i * a..(i + 1) * a]);
            }
            for (xe, (p, e)) in self.xe_in[..n * r * a].iter_mut().zip(self.phi_v.iter().zip(self.pe.iter().cycle())) {
                *xe = p + e;
            }
            heads[2].forward(h, n, &mut self.q_in, false);
            query_keys(&heads[3], &self.q_in, n, &mut self.qk_in, &mut self.c_in);
            attend(&self.qk_in, &self.c_in, &self.xe_in, n, r, a, d, &mut self.w_in);
            weighted_rows(&self.w_in, &self.phi_v, n, r, a, &mut self.y);
            heads[4].forward(&self.y, n, &mut self.x, false);
            // [x, h], the internal policy's input.
            let w = d + input;
            for i in 0..n {
                self.xh[i * w..i * w + d].copy_from_slice(&self.x[i * d..(i + 1) * d]);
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
        for (v, len) in [(&mut self.d_x, n * d), (&mut self.d_q, n * d), (&mut self.d_y, n * a), (&mut self.d_qk, n * a), (&mut self.d_w, n * r), (&mut self.d_c, n)] {
            grow(v, len);
        }
        // v reaches the output directly.
        self.d_v.clear();
        self.d_v.extend_from_slice(&d_out[..n * a]);
        // x = value'(y), d x the first d columns of d [x, h].
        for i in 0..n {
            self.d_x[i * d..(i + 1) * d].copy_from_slice(&self.d_xh[i * w..i * w + d]);
        }
        let [oqw, oqb, okw, okb, iqw, iqb, ikw, ikb, ivw, ivb] = head_grads else { panic!("five heads, two gradients each") };
        heads[4].param_grads(&self.y, n, &self.d_x, ivw, ivb);
        heads[4].input_grad(n, &self.d_x, &mut self.d_y, false);
        // y = sum_r u_r Phi'_r: d u_r = d y . Phi'_r (the value bias's d x . bv, the same for every row, no
        // softmax sees), and v = Phi'_k gets u_k d y.
        for i in 0..n {
            let dy = &self.d_y[i * a..(i + 1) * a];
            for j in 0..r {
                self.d_w[i * r + j] = dy.iter().zip(&self.phi_v[(i * r + j) * a..(i * r + j + 1) * a]).map(|(g, p)| g * p).sum();
            }
            let u = self.w_in[i * r + k];
            self.d_v[i * a..(i + 1) * a].iter_mut().zip(dy).for_each(|(o, g)| *o += u * g);
        }
        attend_backward(&self.xe_in, &self.w_in, &mut self.d_w, n, r, a, d, &mut self.d_qk, &mut self.d_c);
        // ... and v through its own row's score: d (Phi'_k + E_k) = g_k qk.
        for i in 0..n {
            let g = self.d_w[i * r + k];
            self.d_v[i * a..(i + 1) * a].iter_mut().zip(&self.qk_in[i * a..(i + 1) * a]).for_each(|(o, q)| *o += g * q);
        }
        query_keys_backward(&heads[3], &self.q_in, n, &self.d_qk, &self.d_c, ikw, ikb, &mut self.d_q);
        heads[2].param_grads(h, n, &self.d_q, iqw, iqb);
        if let Some(d_h) = d_h.as_deref_mut() {
            heads[2].input_grad(n, &self.d_q, d_h, true);
        }
        // v = sum_r w_out[r] Phi_r, Phi held.
        for i in 0..n {
            let dv = &self.d_v[i * a..(i + 1) * a];
            for j in 0..k {
                self.d_w[i * k + j] = dv.iter().zip(&phi[(i * k + j) * a..(i * k + j + 1) * a]).map(|(a, b)| a * b).sum();
            }
        }
        attend_backward(&self.xe_out, &self.w_out, &mut self.d_w, n, k, a, d, &mut self.d_qk, &mut self.d_c);
        query_keys_backward(&heads[1], &self.q_out, n, &self.d_qk, &self.d_c, okw, okb, &mut self.d_q);
        heads[0].param_grads(h, n, &self.d_q, oqw, oqb);
        if let Some(d_h) = d_h {
            heads[0].input_grad(n, &self.d_q, d_h, true);
        }
    }
}
