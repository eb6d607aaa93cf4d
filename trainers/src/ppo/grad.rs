//! The PPO update's Nature CNN written out: the forward and backward passes of a one-column
//! [`PolicyNet`](crate::ppo::PolicyNet) with the CNN as explicit matrix products (the `gemm` kernels candle
//! itself calls) into buffers kept between minibatches, reading the parameters straight from the candle
//! variables' storage, as [`crate::dqn::grad`] does for DQN and [`crate::sac::grad`] for SAC.
//!
//! Why not candle's autograd: it allocates every activation and gradient afresh at each minibatch, sums
//! gradients into its store element by element and copies the transposed weights; written out, one
//! minibatch is six products forward and eleven backward (conv1's a chunk of frames at a time), conv1's
//! patches made twice (for the forward pass and for its weight gradient), two more im2col and two col2im
//! passes.
//!
//! Layouts (row-major; activations NHWC, so no transposes between layers):
//!
//! ```text
//! x1 (n*P1, C*8*8)  patches of the bytes / 255, columns (c, ky, kx): conv1's weight (32, C, 8, 8) as it is
//! a1 (n*P1, 32) = relu(x1 W1^T + b1)      -> im2col 4x4/2 -> x2 (n*P2, 4*4*32), columns (ky, kx, c)
//! a2 (n*P2, 64) = relu(x2 W2'^T + b2)     -> im2col 3x3/1 -> x3 (n*P3, 3*3*64)
//! t3 (64, n*P3) = W3' x3^T                 (transposed, so that the flatten below is a copy of rows)
//! flat (n, 64*P3) = relu(t3 + b3) in PyTorch's NCHW order (f * P3 + p)
//! hid (n, 512) = relu(flat Wfc^T + bfc); logits = hid Wa^T + ba; values = hid Wc^T + bc
//! ```
//!
//! `W'` is a convolution weight with its columns in the patches' order (ky, kx, c) where PyTorch has
//! (c, ky, kx), permuted once per minibatch (small: conv2's and conv3's); their gradients are permuted back.
//! The first convolution gets no input gradient (nothing needs it), and its patches `x1` are made and used
//! [`CONV1_CHUNK`] frames at a time, in the forward pass and again for its weight gradient, never whole.
//!
//! Two update threads split the minibatch into halves, each with its own forward and backward into its own
//! buffers; the halves' gradients are summed in a fixed order, so one thread and two give the same result.
//! The tests at the end of this file and in `trainers/tests/ppo_maths.rs` hold all of it to candle's autograd
//! on the same network.

use crate::linalg::{column_sums, join, matmul, relu_mask, Dense, VarsRead, View};
use crate::conv::{bytes_to_unit, col2im_nhwc, im2col_chw_f32, im2col_nhwc, nature_sizes, NATURE_CONVS, NATURE_HIDDEN};

/// Frames whose conv1 patches are made and multiplied at a time. 8 Atari frames' patches are 3.3 MB, still in
/// the cache when the product reads them; a half-minibatch's whole (128 frames, 52 MB) streamed from memory at
/// each of its two products and ran them at 40-65 GFLOP/s instead of 75-95 (one core of an AMD EPYC, AVX2:
/// forward 13.0-13.9 ms against 16 x 0.56, weight gradient 18.9-20.6 ms against 16 x 0.66-0.70; `bench/
/// gemm_kernels -- ppo-chunks`). conv2's products gain a tenth from chunks, less than making its patches
/// again would cost, so they stay whole.
const CONV1_CHUNK: usize = 8;

/// `(first frame, frames)` of each chunk of `n` frames.
fn conv1_chunks(n: usize) -> impl Iterator<Item = (usize, usize)> {
    (0..n).step_by(CONV1_CHUNK).map(move |start| (start, CONV1_CHUNK.min(n - start)))
}

/// Parameters of the one-column CNN, in [`PolicyNet`](crate::ppo::PolicyNet)'s order: conv1, conv2, conv3,
/// fc, actor, critic, each weight then bias.
pub(crate) const CNN_PARAMS: usize = 12;

/// The parameters' values as slices, in that order, from read locks on the network's variables.
pub(crate) fn cnn_params<'a>(read: &'a VarsRead<'_>) -> candle_core::Result<Vec<&'a [f32]>> {
    (0..CNN_PARAMS).map(|i| read.slice(i)).collect()
}

/// The sizes of the Nature CNN for one observation shape.
#[derive(Clone, Copy, Debug, PartialEq)]
pub(crate) struct CnnDims {
    c: usize,
    h: usize,
    w: usize,
    sizes: [(usize, usize); 3],
    actions: usize,
}

impl CnnDims {
    /// `None` unless `obs_shape` is `(C, H, W)` large enough for the CNN.
    pub(crate) fn new(obs_shape: &[usize], actions: usize) -> Option<Self> {
        let [c, h, w] = *obs_shape else { return None };
        Some(CnnDims { c, h, w, sizes: nature_sizes(h, w)?, actions })
    }

    /// Output positions of convolution `i`.
    fn positions(&self, i: usize) -> usize {
        self.sizes[i].0 * self.sizes[i].1
    }

    /// Channels into convolution `i`.
    fn channels_in(&self, i: usize) -> usize {
        if i == 0 {
            self.c
        } else {
            NATURE_CONVS[i - 1].0
        }
    }

    /// Patch length of convolution `i`.
    fn patch(&self, i: usize) -> usize {
        let k = NATURE_CONVS[i].1;
        k * k * self.channels_in(i)
    }

    /// Activation length of convolution `i`'s output per sample.
    fn out_len(&self, i: usize) -> usize {
        self.positions(i) * NATURE_CONVS[i].0
    }

    fn flat(&self) -> usize {
        self.out_len(2)
    }

    fn obs_len(&self) -> usize {
        self.c * self.h * self.w
    }

    /// Element counts of the parameters.
    fn param_lens(&self) -> [usize; CNN_PARAMS] {
        let f = |i: usize| NATURE_CONVS[i].0;
        let (hid, a) = (NATURE_HIDDEN, self.actions);
        [f(0) * self.patch(0), f(0), f(1) * self.patch(1), f(1), f(2) * self.patch(2), f(2), hid * self.flat(), hid, a * hid, a, hid, 1]
    }

    /// The weights stored permuted: their index among the parameters and PyTorch's `(outer, a, b)` view of
    /// them (`(F, C, k * k)`); the layer reads `(outer, b, a)`.
    fn permuted(&self) -> [(usize, usize, usize, usize); 2] {
        let k = |i: usize| NATURE_CONVS[i].1 * NATURE_CONVS[i].1;
        [(2, NATURE_CONVS[1].0, self.channels_in(1), k(1)), (4, NATURE_CONVS[2].0, self.channels_in(2), k(2))]
    }
}

/// `dst (outer, b, a) = src (outer, a, b)` with the inner two axes swapped.
fn swap_inner(src: &[f32], (outer, a, b): (usize, usize, usize), dst: &mut [f32]) {
    assert_eq!(src.len(), outer * a * b, "swap_inner: source length");
    for (s, d) in src.chunks_exact(a * b).zip(dst.chunks_exact_mut(a * b)) {
        for i in 0..a {
            for j in 0..b {
                d[j * a + i] = s[i * b + j];
            }
        }
    }
}

/// The six layers as dense layers over the current parameters (conv2 and conv3 with permuted weights).
struct Layers<'a> {
    conv: [Dense<'a>; 3],
    fc: Dense<'a>,
    actor: Dense<'a>,
    critic: Dense<'a>,
}

impl<'a> Layers<'a> {
    fn new(d: &CnnDims, p: &[&'a [f32]], permuted: &'a [Vec<f32>; 2]) -> Self {
        let conv = |i: usize, w: &'a [f32]| Dense { w, b: p[2 * i + 1], inputs: d.patch(i), outputs: NATURE_CONVS[i].0 };
        Layers {
            conv: [conv(0, p[0]), conv(1, &permuted[0]), conv(2, &permuted[1])],
            fc: Dense { w: p[6], b: p[7], inputs: d.flat(), outputs: NATURE_HIDDEN },
            actor: Dense { w: p[8], b: p[9], inputs: NATURE_HIDDEN, outputs: d.actions },
            critic: Dense { w: p[10], b: p[11], inputs: NATURE_HIDDEN, outputs: 1 },
        }
    }
}

/// One thread's share of a minibatch: activations, backward scratch and gradients (conv2's and conv3's in
/// the permuted layout).
struct Half {
    frames: Vec<f32>, // one chunk of frames divided by 255
    x: [Vec<f32>; 3], // patches into each convolution (conv1's: of one chunk of frames)
    a: [Vec<f32>; 3], // each convolution's output after bias and ReLU (conv3's: flat, NCHW)
    t3: Vec<f32>,     // conv3 before its bias, transposed (64, n*P3)
    d_t3: Vec<f32>,
    hid: Vec<f32>,
    logits: Vec<f32>,
    values: Vec<f32>,
    d_hid: Vec<f32>,
    d_a: [Vec<f32>; 3],
    d_x: [Vec<f32>; 3], // d_x[0] unused: the first convolution needs no input gradient
    grads: [Vec<f32>; CNN_PARAMS],
}

impl Half {
    fn new(d: &CnnDims, rows: usize) -> Self {
        let x = |i: usize, rows: usize| vec![0f32; rows * d.positions(i) * d.patch(i)];
        let a = |i: usize| vec![0f32; rows * d.out_len(i)];
        Half {
            frames: vec![0.0; rows.min(CONV1_CHUNK) * d.obs_len()],
            x: [x(0, rows.min(CONV1_CHUNK)), x(1, rows), x(2, rows)],
            a: [a(0), a(1), a(2)],
            t3: a(2),
            d_t3: a(2),
            hid: vec![0.0; rows * NATURE_HIDDEN],
            logits: vec![0.0; rows * d.actions],
            values: vec![0.0; rows],
            d_hid: vec![0.0; rows * NATURE_HIDDEN],
            d_a: [a(0), a(1), a(2)],
            d_x: [Vec::new(), x(1, rows), x(2, rows)],
            grads: d.param_lens().map(|n| vec![0.0; n]),
        }
    }

    /// Forward pass over `n` observations' bytes.
    fn forward(&mut self, d: &CnnDims, l: &Layers<'_>, obs: &[u8], n: usize) {
        let rows1 = d.positions(0);
        for chunk in conv1_chunks(n) {
            let x = conv1_patches(d, obs, chunk, &mut self.frames, &mut self.x[0]);
            l.conv[0].forward(x, chunk.1 * rows1, &mut self.a[0][chunk.0 * d.out_len(0)..], true);
        }
        for (i, &(_, k, s)) in NATURE_CONVS.iter().enumerate().skip(1) {
            let (h, w) = d.sizes[i - 1];
            im2col_nhwc(&self.a[i - 1][..n * d.out_len(i - 1)], (n, h, w, d.channels_in(i)), k, s, &mut self.x[i]);
            if i < 2 {
                l.conv[i].forward(&self.x[i], n * d.positions(i), &mut self.a[i], true);
            }
        }
        // conv3 transposed, then (F, n, P) -> (n, F, P) with bias and ReLU: the NCHW flatten.
        let (c3, f3, p3) = (&l.conv[2], NATURE_CONVS[2].0, d.positions(2));
        matmul(&mut self.t3, View::rows(c3.w, f3, c3.inputs), View::rows(&self.x[2], n * p3, c3.inputs).t(), false);
        for (f, &bias) in c3.b.iter().enumerate() {
            for (b, row) in self.t3[f * n * p3..(f + 1) * n * p3].chunks_exact(p3).enumerate() {
                for (dst, &v) in self.a[2][b * f3 * p3 + f * p3..][..p3].iter_mut().zip(row) {
                    *dst = (v + bias).max(0.0);
                }
            }
        }
        l.fc.forward(&self.a[2], n, &mut self.hid, true);
        l.actor.forward(&self.hid, n, &mut self.logits, false);
        l.critic.forward(&self.hid, n, &mut self.values, false);
    }

    /// Back-propagates `d_logits (n, A)` and `d_values (n,)` through the last forward pass (of `obs`),
    /// overwriting every gradient.
    fn backward(&mut self, d: &CnnDims, l: &Layers<'_>, obs: &[u8], n: usize, d_logits: &[f32], d_values: &[f32]) {
        let hn = n * NATURE_HIDDEN;
        let (w, b) = weight_and_bias(&mut self.grads, 4);
        l.actor.param_grads(&self.hid, n, d_logits, w, b);
        let (w, b) = weight_and_bias(&mut self.grads, 5);
        l.critic.param_grads(&self.hid, n, d_values, w, b);
        l.actor.input_grad(n, d_logits, &mut self.d_hid, false);
        l.critic.input_grad(n, d_values, &mut self.d_hid, true);
        relu_mask(&mut self.d_hid[..hn], &self.hid[..hn]);
        let (w, b) = weight_and_bias(&mut self.grads, 3);
        l.fc.param_grads(&self.a[2], n, &self.d_hid, w, b);
        l.fc.input_grad(n, &self.d_hid, &mut self.d_a[2], false);
        // conv3: the flat gradient back to the transposed layout; dW3' = dT3 x3, dx3 = dT3^T W3'.
        let (c3, f3, p3) = (&l.conv[2], NATURE_CONVS[2].0, d.positions(2));
        relu_mask(&mut self.d_a[2][..n * f3 * p3], &self.a[2][..n * f3 * p3]);
        let (dw3, db3) = weight_and_bias(&mut self.grads, 2);
        for (f, db) in db3.iter_mut().enumerate() {
            let dst = &mut self.d_t3[f * n * p3..(f + 1) * n * p3];
            for (b, chunk) in dst.chunks_exact_mut(p3).enumerate() {
                chunk.copy_from_slice(&self.d_a[2][b * f3 * p3 + f * p3..][..p3]);
            }
            *db = dst.iter().sum();
        }
        matmul(dw3, View::rows(&self.d_t3, f3, n * p3), View::rows(&self.x[2], n * p3, c3.inputs), false);
        matmul(&mut self.d_x[2], View::rows(&self.d_t3, f3, n * p3).t(), View::rows(c3.w, f3, c3.inputs), false);
        self.patch_grads_back(d, n, 2);
        // conv2: through its ReLU, dW2' = dA2^T x2, dx2 = dA2 W2', back through its patches to conv1's output.
        let (rows2, len2) = (n * d.positions(1), n * d.out_len(1));
        relu_mask(&mut self.d_a[1][..len2], &self.a[1][..len2]);
        let (w, b) = weight_and_bias(&mut self.grads, 1);
        l.conv[1].param_grads(&self.x[1], rows2, &self.d_a[1], w, b);
        l.conv[1].input_grad(rows2, &self.d_a[1], &mut self.d_x[1], false);
        self.patch_grads_back(d, n, 1);
        // conv1: through its ReLU, dW1 = dA1^T x1 summed over the chunks, their patches made again (zero for no
        // frames: a minibatch of one leaves the second half empty); no input gradient.
        let ((f1, k1), (rows1, len1)) = ((NATURE_CONVS[0].0, d.patch(0)), (n * d.positions(0), n * d.out_len(0)));
        relu_mask(&mut self.d_a[0][..len1], &self.a[0][..len1]);
        self.grads[0].fill(0.0);
        for chunk in conv1_chunks(n) {
            let x = conv1_patches(d, obs, chunk, &mut self.frames, &mut self.x[0]);
            let d_a = &self.d_a[0][chunk.0 * d.out_len(0)..][..chunk.1 * d.out_len(0)];
            matmul(&mut self.grads[0], View::rows(d_a, chunk.1 * d.positions(0), f1).t(), View::rows(x, chunk.1 * d.positions(0), k1), true);
        }
        column_sums(&self.d_a[0][..len1], rows1, f1, &mut self.grads[1]);
    }

    /// Sums convolution `i`'s patch gradients `d_x[i]` back into the gradient of its input, `d_a[i - 1]`.
    fn patch_grads_back(&mut self, d: &CnnDims, n: usize, i: usize) {
        let ((_, k, s), (h, w)) = (NATURE_CONVS[i], d.sizes[i - 1]);
        col2im_nhwc(&self.d_x[i][..n * d.positions(i) * d.patch(i)], (n, h, w, d.channels_in(i)), k, s, &mut self.d_a[i - 1]);
    }
}

/// conv1's patches of the `m` frames from `start` of `obs`, written into the start of `x` (the frames
/// divided by 255 into `frames` on the way: each pixel is in four patches).
fn conv1_patches<'x>(d: &CnnDims, obs: &[u8], (start, m): (usize, usize), frames: &mut [f32], x: &'x mut [f32]) -> &'x [f32] {
    let ((_, k1, s1), ol) = (NATURE_CONVS[0], d.obs_len());
    let (frames, x) = (&mut frames[..m * ol], &mut x[..m * d.positions(0) * d.patch(0)]);
    bytes_to_unit(&obs[start * ol..(start + m) * ol], frames);
    im2col_chw_f32(frames, (m, d.c, d.h, d.w), k1, s1, x);
    x
}

/// Layer `layer`'s weight and bias gradients (layers: conv1, conv2, conv3, fc, actor, critic).
fn weight_and_bias(g: &mut [Vec<f32>; CNN_PARAMS], layer: usize) -> (&mut [f32], &mut [f32]) {
    let (w, b) = g[2 * layer..2 * layer + 2].split_at_mut(1);
    (&mut w[0], &mut b[0])
}

/// The written-out forward and backward passes of the CNN over minibatches of at most a fixed size.
pub(crate) struct CnnUpdate {
    dims: CnnDims,
    halves: [Half; 2],
    /// conv2's and conv3's weights in the patches' column order (see [`CnnDims::permuted`]).
    permuted: [Vec<f32>; 2],
    logits: Vec<f32>,
    values: Vec<f32>,
    d_logits: Vec<f32>,
    d_values: Vec<f32>,
    /// The gradients of the last backward pass, in the parameters' order and PyTorch's layout.
    grads: [Vec<f32>; CNN_PARAMS],
}

impl CnnUpdate {
    pub(crate) fn new(dims: CnnDims, capacity: usize) -> Self {
        let half = capacity.div_ceil(2);
        let lens = dims.param_lens();
        CnnUpdate {
            halves: [Half::new(&dims, half), Half::new(&dims, half)],
            permuted: dims.permuted().map(|(i, ..)| vec![0.0; lens[i]]),
            logits: vec![0.0; capacity * dims.actions],
            values: vec![0.0; capacity],
            d_logits: vec![0.0; capacity * dims.actions],
            d_values: vec![0.0; capacity],
            grads: lens.map(|n| vec![0.0; n]),
            dims,
        }
    }

    pub(crate) fn dims(&self) -> &CnnDims {
        &self.dims
    }

    /// The most samples one pass takes.
    pub(crate) fn capacity(&self) -> usize {
        self.values.len()
    }

    fn split(&self, n: usize) -> (usize, usize) {
        let capacity = self.capacity();
        assert!(n <= capacity, "CNN update: {n} samples, buffers for {capacity}");
        let first = n.div_ceil(2);
        (first, n - first)
    }

    /// conv2's and conv3's weights of `p` into the patches' column order.
    fn permute_weights(&mut self, p: &[&[f32]]) {
        for (&(i, outer, a, b), dst) in self.dims.permuted().iter().zip(&mut self.permuted) {
            swap_inner(p[i], (outer, a, b), dst);
        }
    }

    /// Forward pass of `n` observations (`obs`: their bytes) under the parameters `p` (the network's order);
    /// the halves side by side when `parallel`.
    pub(crate) fn forward(&mut self, p: &[&[f32]], obs: &[u8], n: usize, parallel: bool) {
        assert_eq!(p.len(), CNN_PARAMS, "CNN update: parameters");
        assert_eq!(obs.len(), n * self.dims.obs_len(), "CNN update: observation bytes");
        let (n0, n1) = self.split(n);
        self.permute_weights(p);
        let (d, l) = (&self.dims, Layers::new(&self.dims, p, &self.permuted));
        let [h0, h1] = &mut self.halves;
        let (obs0, obs1) = obs.split_at(n0 * d.obs_len());
        join(parallel, || h0.forward(d, &l, obs0, n0), || h1.forward(d, &l, obs1, n1));
        let a = d.actions;
        for (h, (rows, at)) in self.halves.iter().zip([(n0, 0), (n1, n0)]) {
            self.logits[at * a..(at + rows) * a].copy_from_slice(&h.logits[..rows * a]);
            self.values[at..at + rows].copy_from_slice(&h.values[..rows]);
        }
    }

    /// A forward pass that no backward pass follows (acting): the whole batch in one pass on one thread
    /// where it fits, so that the fc layer's weight is read once, not once per half, and the result does
    /// not depend on the update threads. (Not bit-identical to [`CnnUpdate::forward`]'s halves: `gemm`
    /// takes other paths for products of one or two rows.)
    pub(crate) fn infer(&mut self, p: &[&[f32]], obs: &[u8], n: usize) {
        if n > self.halves[0].values.len() {
            return self.forward(p, obs, n, false);
        }
        assert_eq!(obs.len(), n * self.dims.obs_len(), "CNN update: observation bytes");
        self.permute_weights(p);
        let (d, l) = (&self.dims, Layers::new(&self.dims, p, &self.permuted));
        let h = &mut self.halves[0];
        h.forward(d, &l, obs, n);
        self.logits[..n * d.actions].copy_from_slice(&h.logits[..n * d.actions]);
        self.values[..n].copy_from_slice(&h.values[..n]);
    }

    /// The last forward pass's `(logits, values)` and the buffers for their gradients `(d_logits,
    /// d_values)`, each of `n` samples.
    pub(crate) fn outputs_and_grads(&mut self, n: usize) -> (&[f32], &[f32], &mut [f32], &mut [f32]) {
        let a = self.dims.actions;
        (&self.logits[..n * a], &self.values[..n], &mut self.d_logits[..n * a], &mut self.d_values[..n])
    }

    /// Back-propagates the gradients in [`CnnUpdate::outputs_and_grads`] through the last forward pass of
    /// `n` samples (`obs`, the same bytes) under the same parameters `p`, overwriting [`CnnUpdate::grads`].
    pub(crate) fn backward(&mut self, p: &[&[f32]], obs: &[u8], n: usize, parallel: bool) {
        let (n0, n1) = self.split(n);
        let (d, l) = (&self.dims, Layers::new(&self.dims, p, &self.permuted));
        let a = d.actions;
        let [h0, h1] = &mut self.halves;
        let (dl0, dl1) = self.d_logits[..n * a].split_at(n0 * a);
        let (dv0, dv1) = self.d_values[..n].split_at(n0);
        let (obs0, obs1) = obs[..n * d.obs_len()].split_at(n0 * d.obs_len());
        join(parallel, || h0.backward(d, &l, obs0, n0, dl0, dv0), || h1.backward(d, &l, obs1, n1, dl1, dv1));
        let permuted = d.permuted();
        for (i, dst) in self.grads.iter_mut().enumerate() {
            for (x, &y) in h0.grads[i].iter_mut().zip(&h1.grads[i]) {
                *x += y;
            }
            match permuted.iter().find(|q| q.0 == i) {
                // The layer's (outer, b, a) gradient back to the parameter's (outer, a, b).
                Some(&(_, outer, a, b)) => swap_inner(&h0.grads[i], (outer, b, a), dst),
                None => dst.copy_from_slice(&h0.grads[i]),
            }
        }
    }

    /// The gradients of the last backward pass, in the parameters' order and PyTorch's layout (writable,
    /// for clipping).
    pub(crate) fn grads_mut(&mut self) -> &mut [Vec<f32>; CNN_PARAMS] {
        &mut self.grads
    }
}

#[cfg(test)]
mod tests {
    use candle_core::{Device, Tensor};

    use super::*;
    use crate::ppo::{ppo_loss, ppo_loss_and_grad, LossCoefs, PolicyNet, PpoNetwork};
    use crate::rng::Rng;
    use fame_envs::ObsRef;

    fn close(got: &[f32], want: &[f32], tol: f32, what: &str) {
        assert_eq!(got.len(), want.len(), "{what}: lengths");
        let scale = want.iter().fold(0f32, |m, x| m.max(x.abs()));
        assert!(scale > 0.0, "{what}: all zero");
        for (i, (g, w)) in got.iter().zip(want).enumerate() {
            assert!((g - w).abs() <= tol * scale, "{what}[{i}]: {g} vs candle {w} (scale {scale})");
        }
    }

    #[test]
    fn conv1_patches_of_a_chunk_equal_the_patches_of_the_bytes() {
        let (shape, n) = ([4usize, 44, 52], 11usize);
        let d = CnnDims::new(&shape, 3).unwrap();
        let mut rng = Rng::new(4);
        let obs: Vec<u8> = (0..n * d.obs_len()).map(|_| rng.below(256) as u8).collect();
        let (_, k1, s1) = NATURE_CONVS[0];
        let mut want = vec![0f32; n * d.positions(0) * d.patch(0)];
        crate::conv::im2col_chw_u8(&obs, n, 4, 44, 52, k1, s1, &mut want);
        let (mut frames, mut x) = (vec![0f32; CONV1_CHUNK * d.obs_len()], vec![0f32; CONV1_CHUNK * d.positions(0) * d.patch(0)]);
        for chunk in conv1_chunks(n) {
            let got = conv1_patches(&d, &obs, chunk, &mut frames, &mut x);
            assert_eq!(got, &want[chunk.0 * d.positions(0) * d.patch(0)..][..got.len()], "chunk {chunk:?}");
        }
    }

    /// The written-out forward, loss gradient and backward against candle's autograd through its own
    /// `conv2d` ([`PolicyNet::forward_reference`]) on the same minibatch: logits, values, the loss's parts
    /// and every parameter's gradient; and two threads give the very same gradients as one.
    #[test]
    fn written_out_cnn_update_equals_candles_conv2d_autograd() {
        let dev = Device::Cpu;
        // A non-square image, an odd minibatch (halves of 11 and 10, each more than one chunk of conv1's
        // frames) and 5 actions: a mixed-up size shows. Then a minibatch of one through the same buffers (its
        // second half empty: no gradient of the first may be left in it).
        let (shape, a) = ([4usize, 44, 52], 5usize);
        let mut rng = Rng::new(21);
        let net = PolicyNet::new(&PpoNetwork::NatureCnn, &shape, a, &mut rng, &dev).unwrap();
        let mut cnn = CnnUpdate::new(CnnDims::new(&shape, a).unwrap(), 2 * CONV1_CHUNK + 7);
        for n in [2 * CONV1_CHUNK + 5, 1] {
            let obs: Vec<u8> = (0..n * shape.iter().product::<usize>()).map(|_| rng.below(256) as u8).collect();
            let actions: Vec<u32> = (0..n).map(|_| rng.below(a as u64) as u32).collect();
            let (logits_ref, values_ref) = net.forward_reference(ObsRef::U8(&obs), n).unwrap();
            let lp_now: Vec<f32> = crate::ppo::log_softmax(&logits_ref).unwrap().to_vec2::<f32>().unwrap().iter().zip(&actions).map(|(r, &x)| r[x as usize]).collect();
            // Old log-probs off by up to +-0.4, so that some ratios leave the clip range; old values likewise.
            let old_lp: Vec<f32> = lp_now.iter().map(|l| l + (rng.uniform() as f32 - 0.5) * 0.8).collect();
            let adv: Vec<f32> = (0..n).map(|_| rng.normal() as f32).collect();
            let ret: Vec<f32> = (0..n).map(|_| rng.normal() as f32).collect();
            let values_now = values_ref.to_vec1::<f32>().unwrap();
            let old_v: Vec<f32> = values_now.iter().map(|v| v + (rng.uniform() as f32 - 0.5) * 0.6).collect();
            let coefs = LossCoefs { clip_coef: 0.1, value_clip: Some(0.1), ent_coef: 0.01, vf_coef: 0.5 };

            let t = |x: &[f32]| Tensor::from_slice(x, x.len(), &dev).unwrap();
            let l = ppo_loss(&logits_ref, &values_ref, &Tensor::from_slice(&actions, n, &dev).unwrap(), &t(&old_lp), &t(&adv), &t(&ret), &t(&old_v), &coefs).unwrap();
            assert!(n == 1 || (l.clip_frac > 0.0 && l.clip_frac < 1.0), "the case should clip some ratios, not all: {}", l.clip_frac);
            let store = l.total.backward().unwrap();

            let vars = net.vars();
            let read = VarsRead::of(&vars);
            let p = cnn_params(&read).unwrap();
            // Acting's one-pass forward gives the same values, but for rounding.
            cnn.infer(&p, &obs, n);
            let one_pass = cnn.outputs_and_grads(n).0.to_vec();
            let mut grads_by_threads = Vec::new();
            for parallel in [false, true] {
                cnn.forward(&p, &obs, n, parallel);
                let (logits, values, d_logits, d_values) = cnn.outputs_and_grads(n);
                close(&one_pass, logits, 1e-5, "one-pass logits");
                close(logits, &logits_ref.flatten_all().unwrap().to_vec1::<f32>().unwrap(), 1e-5, "logits");
                close(values, &values_now, 1e-5, "values");
                let v = ppo_loss_and_grad(logits, values, &actions, &old_lp, &adv, &ret, &old_v, &coefs, d_logits, d_values);
                let s = |x: &Tensor| x.to_scalar::<f32>().unwrap();
                close(&[v.total, v.policy, v.value, v.entropy], &[s(&l.total), s(&l.policy), s(&l.value), s(&l.entropy)], 1e-5, "loss");
                assert_eq!(v.clip_frac, l.clip_frac);
                assert!((v.approx_kl - l.approx_kl).abs() < 1e-5, "approx kl {} vs {}", v.approx_kl, l.approx_kl);
                cnn.backward(&p, &obs, n, parallel);
                grads_by_threads.push(cnn.grads_mut().clone());
            }
            assert_eq!(grads_by_threads[0], grads_by_threads[1], "two threads change the gradients");
            for ((name, _), (var, got)) in net.parameter_shapes().iter().zip(vars.iter().zip(&grads_by_threads[0])) {
                let want: Vec<f32> = store.get(var.as_tensor()).unwrap().flatten_all().unwrap().to_vec1().unwrap();
                close(got, &want, 1e-4, name);
            }
        }
    }
}
