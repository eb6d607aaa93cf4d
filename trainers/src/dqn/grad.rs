//! The DQN update's network maths written out: the forward and backward passes of a [`QNet`] as explicit
//! matrix products (the `gemm` crate, the kernels candle itself calls) into buffers allocated once, reading
//! the parameters straight from the candle variables' storage.
//!
//! Why not candle's autograd: for this fixed three-layer network it allocates every activation and every
//! gradient afresh at each update, sums gradients into its store element by element (~15% of a paper-network
//! update in `perf`), and needs a transposed copy for the NCHW flatten. Written out, one update is nine
//! matrix products and a few elementwise loops; [`Dqn`](crate::Dqn) uses it for every gradient step, and the
//! tests below check it against candle's autograd on the same network.
//!
//! Layouts (all row-major): im2col patches `X (n*P, K)`, `K = 9*C` ([`crate::dqn::net::im2col_hwc`]); the
//! flattened convolution output in PyTorch's NCHW order (`f * P + p`), transposed for the forward pass
//! (`flat_t (F*P, n)`) and as rows for the backward pass (`flat (n, F*P)`); hidden transposed `(H, n)`;
//! Q-values `(n, A)`. Parameters in [`QNetConfig::parameter_shapes`] order and layout.
//!
//! Why the hidden layer runs transposed: `hidden_t = W . flat_t` reads the `(H, F*P)` weight as it lies, where
//! `flat . W^T` makes `gemm` repack the whole 2 MB weight at every pass (on an AMD EPYC with AVX2,
//! 64x2048x256: median 0.91 ms against 1.48 ms, `bench/gemm_kernels -- layouts`).

use candle_core::Result;

use crate::linalg::{column_sums, join, matmul, relu_mask, transpose_map, Dense, VarsRead, View};
use crate::dqn::net::{conv_weight_hwc, QNet, QNetConfig};

/// A network's parameters as slices, in [`QNetConfig::parameter_shapes`] order and layout.
#[derive(Clone, Copy)]
pub struct QParams<'a> {
    pub conv_w: &'a [f32],
    pub conv_b: &'a [f32],
    pub fc_w: &'a [f32],
    pub fc_b: &'a [f32],
    pub head_w: &'a [f32],
    pub head_b: &'a [f32],
}

impl QParams<'_> {
    /// The hidden and head layers as dense layers.
    fn dense(&self, cfg: &QNetConfig) -> (Dense<'_>, Dense<'_>) {
        (
            Dense { w: self.fc_w, b: self.fc_b, inputs: cfg.flat(), outputs: cfg.hidden },
            Dense { w: self.head_w, b: self.head_b, inputs: cfg.hidden, outputs: cfg.actions },
        )
    }
}

/// Read locks on a [`QNet`]'s parameter storages, held while the update reads them (they must be dropped
/// before the optimiser writes the parameters).
pub struct ParamsRead<'a>(VarsRead<'a>);

impl<'a> ParamsRead<'a> {
    pub fn of(net: &'a QNet) -> Self {
        ParamsRead(VarsRead::of(net.vars()))
    }

    pub fn params(&self) -> Result<QParams<'_>> {
        let s = |i| self.0.slice(i);
        Ok(QParams { conv_w: s(0)?, conv_b: s(1)?, fc_w: s(2)?, fc_b: s(3)?, head_w: s(4)?, head_b: s(5)? })
    }
}

/// The activations of one forward pass over at most `capacity` samples (kept for the backward pass).
pub struct Activations {
    conv_w: Vec<f32>,   // (F, 9*C): the convolution weight in the patches' column order
    conv_t: Vec<f32>,   // (F, n*P): the convolution before its bias, one gemm over all patches
    flat_t: Vec<f32>,   // (F*P, n) after bias and ReLU
    hidden_t: Vec<f32>, // (H, n) after bias and ReLU
    q: Vec<f32>,        // (n, A)
}

impl Activations {
    pub fn new(cfg: &QNetConfig, capacity: usize) -> Self {
        Activations {
            conv_w: vec![0.0; cfg.conv_channels * cfg.patch_len()],
            conv_t: vec![0.0; capacity * cfg.flat()],
            flat_t: vec![0.0; capacity * cfg.flat()],
            hidden_t: vec![0.0; capacity * cfg.hidden],
            q: vec![0.0; capacity * cfg.actions],
        }
    }

    fn capacity(&self, cfg: &QNetConfig) -> usize {
        self.q.len() / cfg.actions
    }

    /// The Q-values `(n, A)` of the last forward pass over `n` samples.
    pub fn q(&self, cfg: &QNetConfig, n: usize) -> &[f32] {
        &self.q[..n * cfg.actions]
    }
}

/// Forward pass over the im2col patches of `n` observations (`patches.len() >= n * P * K`).
pub fn forward(cfg: &QNetConfig, p: &QParams<'_>, patches: &[f32], n: usize, act: &mut Activations) {
    assert!(n <= act.capacity(cfg), "forward: {n} samples, activations for {}", act.capacity(cfg));
    let (f, pos, k, hid, a) = (cfg.conv_channels, cfg.positions(), cfg.patch_len(), cfg.hidden, cfg.actions);
    let fp = f * pos;
    let x = View::rows(patches, n * pos, k);
    conv_weight_hwc(cfg, p.conv_w, &mut act.conv_w, false);
    matmul(&mut act.conv_t, View::rows(&act.conv_w, f, k), x.t(), false);
    // (F, n, P) -> (F, P, n) with bias and ReLU: the NCHW flatten, transposed.
    for (c, &bias) in p.conv_b.iter().enumerate() {
        let block = c * n * pos..(c + 1) * n * pos;
        transpose_map(&act.conv_t[block.clone()], n, pos, &mut act.flat_t[block], |v| (v + bias).max(0.0));
    }
    // hidden_t (H, n) = W (H, F*P) . flat_t, then bias and ReLU per row; Q = hidden_t^T . W_head^T + b.
    matmul(&mut act.hidden_t, View::rows(p.fc_w, hid, fp), View::rows(&act.flat_t, fp, n), false);
    for (row, &bias) in act.hidden_t[..hid * n].chunks_exact_mut(n).zip(p.fc_b) {
        row.iter_mut().for_each(|v| *v = (*v + bias).max(0.0));
    }
    matmul(&mut act.q, View::rows(&act.hidden_t, hid, n).t(), View::rows(p.head_w, a, hid).t(), false);
    for row in act.q[..n * a].chunks_exact_mut(a) {
        row.iter_mut().zip(p.head_b).for_each(|(v, &b)| *v += b);
    }
}

/// Parameter gradients (in [`QNetConfig::parameter_shapes`] order and layout) and the backward pass's scratch.
pub struct Gradients {
    pub conv_w: Vec<f32>,
    pub conv_b: Vec<f32>,
    pub fc_w: Vec<f32>,
    pub fc_b: Vec<f32>,
    pub head_w: Vec<f32>,
    pub head_b: Vec<f32>,
    conv_w_hwc: Vec<f32>, // (F, 9*C): the convolution's weight gradient in the patches' column order
    flat: Vec<f32>,       // (n, F*P): the forward's flat_t as rows, for the hidden layer's weight gradient
    d_hidden: Vec<f32>,   // (n, H)
    d_flat: Vec<f32>,     // (n, F*P)
    d_conv_t: Vec<f32>,   // (F, n*P)
}

impl Gradients {
    pub fn new(cfg: &QNetConfig, capacity: usize) -> Self {
        let sizes: Vec<usize> = cfg.parameter_shapes().iter().map(|(_, s)| s.iter().product()).collect();
        Gradients {
            conv_w: vec![0.0; sizes[0]],
            conv_b: vec![0.0; sizes[1]],
            fc_w: vec![0.0; sizes[2]],
            fc_b: vec![0.0; sizes[3]],
            head_w: vec![0.0; sizes[4]],
            head_b: vec![0.0; sizes[5]],
            conv_w_hwc: vec![0.0; sizes[0]],
            flat: vec![0.0; capacity * cfg.flat()],
            d_hidden: vec![0.0; capacity * cfg.hidden],
            d_flat: vec![0.0; capacity * cfg.flat()],
            d_conv_t: vec![0.0; capacity * cfg.flat()],
        }
    }

    /// The six gradients, in parameter order (for [`crate::adam::Adam::step_slices`]).
    pub fn as_slices(&self) -> [&[f32]; 6] {
        [&self.conv_w, &self.conv_b, &self.fc_w, &self.fc_b, &self.head_w, &self.head_b]
    }
}

/// Back-propagates `d_q = dL/dQ (n, A)` through the network whose forward pass over `patches` left `act`,
/// overwriting every gradient in `g` (the patches need none). With `parallel`, the hidden layer's two large
/// products (weight gradient and input gradient) run side by side on two threads; the results are the same.
#[allow(clippy::too_many_arguments)]
pub fn backward(
    cfg: &QNetConfig,
    p: &QParams<'_>,
    patches: &[f32],
    n: usize,
    act: &Activations,
    d_q: &[f32],
    g: &mut Gradients,
    parallel: bool,
) {
    let (f, pos, k, hid, a) = (cfg.conv_channels, cfg.positions(), cfg.patch_len(), cfg.hidden, cfg.actions);
    let fp = f * pos;
    let (fc, head) = p.dense(cfg);
    // Head (its input, hidden, is stored transposed), then the hidden layer (its weight and input gradients
    // side by side), each through its ReLU.
    matmul(&mut g.head_w, View::rows(d_q, n, a).t(), View::rows(&act.hidden_t, hid, n).t(), false);
    column_sums(d_q, n, a, &mut g.head_b);
    head.input_grad(n, d_q, &mut g.d_hidden, false);
    for (b, row) in g.d_hidden[..n * hid].chunks_exact_mut(hid).enumerate() {
        for (j, d) in row.iter_mut().enumerate() {
            *d = if act.hidden_t[j * n + b] > 0.0 { *d } else { 0.0 };
        }
    }
    // flat (n, F*P) again from the convolution, as rows: contiguous runs, cheaper than transposing flat_t.
    for (c, &bias) in p.conv_b.iter().enumerate() {
        for (b, run) in act.conv_t[c * n * pos..(c + 1) * n * pos].chunks_exact(pos).enumerate() {
            let dst = &mut g.flat[b * fp + c * pos..][..pos];
            dst.iter_mut().zip(run).for_each(|(d, &v)| *d = (v + bias).max(0.0));
        }
    }
    let (d_hidden, fc_w, fc_b, d_flat, flat) = (&g.d_hidden, &mut g.fc_w, &mut g.fc_b, &mut g.d_flat, &g.flat);
    join(
        parallel,
        || fc.param_grads(flat, n, d_hidden, fc_w, fc_b),
        || {
            fc.input_grad(n, d_hidden, d_flat, false);
            relu_mask(&mut d_flat[..n * fp], &flat[..n * fp]);
        },
    );
    // Convolution: back to the (F, n*P) layout of the forward product, dW = dconv^T-layout . X, db = sums per channel.
    for c in 0..f {
        let dst = &mut g.d_conv_t[c * n * pos..(c + 1) * n * pos];
        for (b, chunk) in dst.chunks_exact_mut(pos).enumerate() {
            chunk.copy_from_slice(&g.d_flat[b * fp + c * pos..][..pos]);
        }
        g.conv_b[c] = dst.iter().sum();
    }
    matmul(&mut g.conv_w_hwc, View::rows(&g.d_conv_t, f, n * pos), View::rows(patches, n * pos, k), false);
    conv_weight_hwc(cfg, &g.conv_w_hwc, &mut g.conv_w, true);
}

#[cfg(test)]
mod tests {
    use candle_core::{Device, Tensor};

    use super::*;
    use crate::dqn::net::im2col_hwc;
    use crate::rng::Rng;

    fn close(got: &[f32], want: &[f32], what: &str) {
        assert_eq!(got.len(), want.len(), "{what}: lengths");
        let scale = want.iter().fold(0f32, |m, x| m.max(x.abs())).max(1e-3);
        for (i, (g, w)) in got.iter().zip(want).enumerate() {
            assert!((g - w).abs() <= 2e-5 * scale + 1e-6, "{what}[{i}]: {g} vs candle {w} (scale {scale})");
        }
    }

    #[test]
    fn forward_and_backward_equal_candles_autograd() {
        let dev = Device::Cpu;
        for (cfg, n) in [(QNetConfig::paper(10, 10, 7, 6), 9), (QNetConfig::minatar(10, 10, 4, 3), 5)] {
            let mut rng = Rng::new(11);
            let net = QNet::new(cfg, &mut rng, &dev).unwrap();
            let obs: Vec<u8> = (0..n * cfg.obs_len()).map(|_| (rng.uniform() < 0.3) as u8).collect();
            let mut patches = vec![0f32; n * cfg.positions() * cfg.patch_len()];
            im2col_hwc(&cfg, &obs, n, &mut patches);
            let d_q: Vec<f32> = (0..n * cfg.actions).map(|_| rng.normal() as f32).collect();

            // candle: L = sum(Q * dQ), so dL/dQ = dQ.
            let pt = Tensor::from_slice(&patches, (n * cfg.positions(), cfg.patch_len()), &dev).unwrap();
            let q = net.forward_patches(&pt).unwrap();
            let loss = (&q * Tensor::from_slice(&d_q, (n, cfg.actions), &dev).unwrap()).unwrap().sum_all().unwrap();
            let store = loss.backward().unwrap();

            let mut act = Activations::new(&cfg, n + 3); // capacity above n: only the first n rows count
            let mut g = Gradients::new(&cfg, n + 3);
            let read = ParamsRead::of(&net);
            let p = read.params().unwrap();
            forward(&cfg, &p, &patches, n, &mut act);
            close(act.q(&cfg, n), &q.flatten_all().unwrap().to_vec1::<f32>().unwrap(), "Q");
            backward(&cfg, &p, &patches, n, &act, &d_q, &mut g, false);
            let single = g.as_slices().map(<[f32]>::to_vec);
            backward(&cfg, &p, &patches, n, &act, &d_q, &mut g, true);
            assert_eq!(single, g.as_slices().map(<[f32]>::to_vec), "two threads change the gradients");
            for ((name, _), (var, got)) in cfg.parameter_shapes().iter().zip(net.vars().iter().zip(g.as_slices())) {
                let want: Vec<f32> = store.get(var.as_tensor()).unwrap().flatten_all().unwrap().to_vec1().unwrap();
                close(got, &want, name);
            }
        }
    }
}
