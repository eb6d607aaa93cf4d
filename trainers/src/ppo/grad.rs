//! The PPO update's Nature CNN written out: the forward and backward passes of a
//! [`PolicyNet`](crate::ppo::PolicyNet) of CNN columns (one, a progressive network's or a CompoNet's) with
//! the CNN as explicit matrix products (the `gemm` kernels candle itself calls) into buffers kept between
//! minibatches, reading the parameters straight from the candle variables' storage, as [`crate::dqn::grad`]
//! does for DQN and [`crate::sac::grad`] for SAC.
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
//! a3 (n*P3, 64) = relu(x3 W3'^T + b3)     -> each sample's (P3, 64) transposed -> flat (n, 64*P3)
//! flat             in PyTorch's NCHW order (f * P3 + p)
//! hid (n, 512) = relu(flat Wfc^T + bfc); logits = hid Wa^T + ba; values = hid Wc^T + bc
//! ```
//!
//! Every convolution's product is `x W^T` with the patches as the left operand, which `gemm` reads as they lie
//! (it packs only the small weight): conv3 as `W3' x3^T`, whose flatten would be a copy of rows, made `gemm`
//! pack all of `x3` and ran at 103-123 GFLOP/s against 177-214 on one AVX-512 core of an AMD EPYC Zen 5, and at
//! 74-85 against 88-102 on its AVX2 kernels (128 frames; `bench/gemm_kernels -- ppo-layouts`).
//!
//! `W'` is a convolution weight with its columns in the patches' order (ky, kx, c) where PyTorch has
//! (c, ky, kx), permuted once per minibatch (small: conv2's and conv3's); their gradients are permuted back.
//! The first convolution gets no input gradient (nothing needs it), and its patches `x1` are made and used
//! [`CONV1_CHUNK`] frames at a time, in the forward pass and again for its weight gradient, never whole.
//!
//! A progressive network (Rusu et al. 2016) runs its columns in order, each as above plus its adapters from
//! the earlier columns: one more product per earlier column into conv2, conv3 and fc (over that column's
//! patches `x2`, `x3` and its `flat`, already made by its own pass) and, with adapters into the heads, into
//! the logits and values (over its `hid`). The earlier columns are held: only the last one is
//! back-propagated, each adapter's weight gradient one more product over the same held activations.
//!
//! A CompoNet runs each module's CNN as the plain one, then its module over its `hid`
//! ([`crate::componet_grad`]): the held modules' probabilities stack into `Phi` for the later ones; the last
//! module's backward gives the gradient of its `hid`, which goes down its own CNN as the heads' does.
//!
//! Two update threads split the minibatch into halves, each with its own forward and backward into its own
//! buffers; the halves' gradients are summed in a fixed order, so one thread and two give the same result.
//! The tests at the end of this file and in `trainers/tests/ppo_maths.rs` hold all of it to candle's autograd
//! on the same network.

use crate::columns::Composition;
use crate::componet_grad::{ModuleDense, ModuleTape};
use crate::linalg::{column_sums, grow, join, matmul, matmul_wt, relu_mask, transpose_map, Dense, VarsRead, View};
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

/// Parameters of one column's own layers, in [`PolicyNet`](crate::ppo::PolicyNet)'s order: conv1, conv2,
/// conv3, fc, actor, critic, each weight then bias. A progressive network's column k has its adapters from
/// columns 0..k after them, a CompoNet's module k its module's layers ([`CnnDims::column_params`]).
pub(crate) const CNN_PARAMS: usize = 12;

/// Every parameter's values as slices, in [`PolicyNet`](crate::ppo::PolicyNet)'s order (the training
/// column's first, then the held columns' in order), from read locks on the network's variables.
pub(crate) fn cnn_params<'a>(read: &'a VarsRead<'_>) -> candle_core::Result<Vec<&'a [f32]>> {
    (0..read.len()).map(|i| read.slice(i)).collect()
}

/// The sizes of the Nature CNN for one observation shape, and its columns: a progressive network's or a
/// CompoNet's modules.
#[derive(Clone, Copy, Debug, PartialEq)]
pub(crate) struct CnnDims {
    c: usize,
    h: usize,
    w: usize,
    sizes: [(usize, usize); 3],
    actions: usize,
    /// Columns (1: the plain network, or CompoNet's first module); the last one trains.
    columns: usize,
    composition: Composition,
}

impl CnnDims {
    /// A network of `columns` columns composed as `composition`; `None` for no columns, or unless
    /// `obs_shape` is `(C, H, W)` large enough for the CNN.
    pub(crate) fn composed(obs_shape: &[usize], actions: usize, columns: usize, composition: Composition) -> Option<Self> {
        let [c, h, w] = *obs_shape else { return None };
        if columns == 0 {
            return None;
        }
        Some(CnnDims { c, h, w, sizes: nature_sizes(h, w)?, actions, columns, composition })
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

    /// Parameters of a column's adapters from one earlier column (weights without bias): into conv2, conv3
    /// and fc, then into the actor and critic where the heads take them (none in a CompoNet).
    fn lateral_params(&self) -> usize {
        match self.composition {
            Composition::CompoNet => 0,
            c => 3 + 2 * usize::from(c.head_laterals()),
        }
    }

    /// Parameters of column `k`: its own layers, then its adapters from columns `0..k` in order, or a
    /// CompoNet module's internal policy (weight, bias) and, but for the first module, its five attention
    /// projections (weight, bias each).
    fn column_params(&self, k: usize) -> usize {
        CNN_PARAMS + k * self.lateral_params() + self.module_lens(k).len()
    }

    /// Element counts of CompoNet module `k`'s parameters ([`ModuleLayers::layers`](crate::componet::
    /// ModuleLayers)' order): `policy_fc` over `[x, h]` (the first module's over `h`), then `att_out.query`,
    /// `att_out.key`, `att_in.query`, `att_in.key`, `att_in.value`; none but in a CompoNet.
    fn module_lens(&self, k: usize) -> Vec<usize> {
        if self.composition != Composition::CompoNet {
            return Vec::new();
        }
        let (d, a) = (NATURE_HIDDEN, self.actions);
        let mut lens = vec![d * (d + if k > 0 { d } else { 0 }), d];
        if k > 0 {
            lens.extend([d * d, d, d * a, d, d * d, d, d * a, d, d * a, d]);
        }
        lens
    }

    /// Every parameter of the network.
    pub(crate) fn param_count(&self) -> usize {
        (0..self.columns).map(|k| self.column_params(k)).sum()
    }

    /// Element counts of column `k`'s parameters (of the last column: the gradients').
    fn param_lens(&self, k: usize) -> Vec<usize> {
        let f = |i: usize| NATURE_CONVS[i].0;
        let (hid, a) = (NATURE_HIDDEN, self.actions);
        let mut lens = vec![f(0) * self.patch(0), f(0), f(1) * self.patch(1), f(1), f(2) * self.patch(2), f(2), hid * self.flat(), hid, a * hid, a, hid, 1];
        for _ in 0..k * usize::from(self.composition.has_laterals()) {
            lens.extend([f(1) * self.patch(1), f(2) * self.patch(2), hid * self.flat()]);
            if self.composition.head_laterals() {
                lens.extend([a * hid, hid]);
            }
        }
        lens.extend(self.module_lens(k));
        lens
    }

    /// Column `k`'s weights stored permuted (conv2's and conv3's, then its adapters' into them from each
    /// earlier column): their index among the column's parameters and PyTorch's `(outer, a, b)` view of them
    /// (`(F, C, k * k)`); the layer reads `(outer, b, a)`.
    fn permuted(&self, k: usize) -> Vec<(usize, usize, usize, usize)> {
        let view = |index: usize, i: usize| (index, NATURE_CONVS[i].0, self.channels_in(i), NATURE_CONVS[i].1 * NATURE_CONVS[i].1);
        let mut out = vec![view(2, 1), view(4, 2)];
        for j in 0..k * usize::from(self.composition.has_laterals()) {
            let base = CNN_PARAMS + j * self.lateral_params();
            out.extend([view(base, 1), view(base + 1, 2)]);
        }
        out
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

fn relu(v: &mut [f32]) {
    v.iter_mut().for_each(|x| *x = x.max(0.0));
}

/// A column's adapters from one earlier column: into conv2 and conv3 (permuted), fc, and the actor and critic.
struct Lateral<'a> {
    conv: [&'a [f32]; 2],
    fc: &'a [f32],
    heads: Option<[&'a [f32]; 2]>,
}

/// One column's six layers as dense layers over the current parameters (conv2 and conv3 with permuted
/// weights), and its adapters from each earlier column or its CompoNet module (whose output layer is
/// `actor`).
struct Layers<'a> {
    conv: [Dense<'a>; 3],
    fc: Dense<'a>,
    actor: Dense<'a>,
    critic: Dense<'a>,
    laterals: Vec<Lateral<'a>>,
    module: Option<ModuleDense<'a>>,
}

impl<'a> Layers<'a> {
    /// Column `k`'s layers from its parameters `p` ([`CnnDims::column_params`]) and its permuted weights (in
    /// [`CnnDims::permuted`]'s order).
    fn new(d: &CnnDims, k: usize, p: &[&'a [f32]], permuted: &'a [Vec<f32>]) -> Self {
        let conv = |i: usize, w: &'a [f32]| Dense { w, b: p[2 * i + 1], inputs: d.patch(i), outputs: NATURE_CONVS[i].0 };
        let laterals = (0..k * usize::from(d.composition.has_laterals()))
            .map(|j| {
                let base = CNN_PARAMS + j * d.lateral_params();
                let heads = d.composition.head_laterals().then(|| [p[base + 3], p[base + 4]]);
                Lateral { conv: [&permuted[2 + 2 * j], &permuted[3 + 2 * j]], fc: p[base + 2], heads }
            })
            .collect();
        let (hid, a) = (NATURE_HIDDEN, d.actions);
        let actor = Dense { w: p[8], b: p[9], inputs: hid, outputs: a };
        let module = (d.composition == Composition::CompoNet).then(|| {
            let dense = |i: usize, inputs: usize| Dense { w: p[i], b: p[i + 1], inputs, outputs: hid };
            let m = CNN_PARAMS;
            let heads = (k > 0).then(|| [dense(m + 2, hid), dense(m + 4, a), dense(m + 6, hid), dense(m + 8, a), dense(m + 10, a)]);
            ModuleDense { policy: vec![dense(m, hid + if k > 0 { hid } else { 0 })], heads, output: actor }
        });
        Layers {
            conv: [conv(0, p[0]), conv(1, &permuted[0]), conv(2, &permuted[1])],
            fc: Dense { w: p[6], b: p[7], inputs: d.flat(), outputs: hid },
            actor,
            critic: Dense { w: p[10], b: p[11], inputs: hid, outputs: 1 },
            laterals,
            module,
        }
    }
}

/// One column's activations over a thread's share of a minibatch.
struct Acts {
    x: [Vec<f32>; 3], // patches into conv2 and conv3 (x[0] unused: conv1's are made a chunk at a time)
    a: [Vec<f32>; 3], // each convolution's output after bias and ReLU, (n*P, F)
    flat: Vec<f32>,   // conv3's output flattened in PyTorch's NCHW order, (n, F*P3)
    hid_t: Vec<f32>,  // fc before its bias, transposed (512, n)
    hid: Vec<f32>,
}

impl Acts {
    fn new(d: &CnnDims, rows: usize) -> Self {
        let x = |i: usize| vec![0f32; rows * d.positions(i) * d.patch(i)];
        let a = |i: usize| vec![0f32; rows * d.out_len(i)];
        Acts { x: [Vec::new(), x(1), x(2)], a: [a(0), a(1), a(2)], flat: a(2), hid_t: vec![0.0; rows * NATURE_HIDDEN], hid: vec![0.0; rows * NATURE_HIDDEN] }
    }

    /// The trunk of column `l` over `n` observations' bytes, its adapters reading the `earlier` columns'
    /// activations (`scratch`: a chunk of frames divided by 255, and its conv1 patches).
    fn forward(&mut self, d: &CnnDims, l: &Layers<'_>, obs: &[u8], n: usize, earlier: &[Acts], scratch: (&mut [f32], &mut [f32])) {
        let (frames, x1) = scratch;
        let rows1 = d.positions(0);
        for chunk in conv1_chunks(n) {
            let x = conv1_patches(d, obs, chunk, frames, x1);
            l.conv[0].forward(x, chunk.1 * rows1, &mut self.a[0][chunk.0 * d.out_len(0)..], true);
        }
        let plain = l.laterals.is_empty();
        for (i, &(f, k, s)) in NATURE_CONVS.iter().enumerate().skip(1) {
            // conv2 and conv3, each plus its adapters over the earlier columns' patches, then the ReLU.
            let (h, w) = d.sizes[i - 1];
            im2col_nhwc(&self.a[i - 1][..n * d.out_len(i - 1)], (n, h, w, d.channels_in(i)), k, s, &mut self.x[i]);
            let rows = n * d.positions(i);
            l.conv[i].forward(&self.x[i], rows, &mut self.a[i], plain);
            for (lat, e) in l.laterals.iter().zip(earlier) {
                matmul_wt(&mut self.a[i], View::rows(&e.x[i], rows, d.patch(i)), View::rows(lat.conv[i - 1], f, d.patch(i)), true);
            }
            if !plain {
                relu(&mut self.a[i][..rows * f]);
            }
        }
        // The NCHW flatten: each sample's (P, F) to (F, P).
        let (f3, p3) = (NATURE_CONVS[2].0, d.positions(2));
        for (a3, flat) in self.a[2][..n * f3 * p3].chunks_exact(f3 * p3).zip(self.flat.chunks_exact_mut(f3 * p3)) {
            transpose_map(a3, p3, f3, flat, |v| v);
        }
        // fc (and its adapters) transposed, hid^T = Wfc flat^T, so that `gemm` packs the samples' 1.6 MB
        // rather than the weight's 6.4 MB (`ppo-layouts`, 128 samples: 2.0-2.4 ms against 2.7-3.1 on AVX-512,
        // 4.0-4.4 against 4.2-4.6 on AVX2), then back with the bias and ReLU.
        let (hid, flat) = (NATURE_HIDDEN, d.flat());
        matmul(&mut self.hid_t, View::rows(l.fc.w, hid, flat), View::rows(&self.flat, n, flat).t(), false);
        for (lat, e) in l.laterals.iter().zip(earlier) {
            matmul(&mut self.hid_t, View::rows(lat.fc, hid, flat), View::rows(&e.flat, n, flat).t(), true);
        }
        transpose_map(&self.hid_t, hid, n, &mut self.hid, |v| v);
        for row in self.hid[..n * hid].chunks_exact_mut(hid) {
            for (v, &b) in row.iter_mut().zip(l.fc.b) {
                *v = (*v + b).max(0.0);
            }
        }
    }
}

/// One thread's share of a minibatch: every column's activations, the heads' outputs, the backward scratch
/// and the training column's gradients (conv2's and conv3's, and their adapters', in the permuted layout).
struct Half {
    frames: Vec<f32>, // one chunk of frames divided by 255
    x1: Vec<f32>,     // conv1's patches of one chunk of frames
    /// Each column's activations; the last one trains.
    cols: Vec<Acts>,
    /// CompoNet: each module's tape, the held modules' probabilities `Phi` `(n, k, A)` and a contiguous
    /// copy of Phi's first rows.
    tapes: Vec<ModuleTape>,
    phi: Vec<f32>,
    phi_j: Vec<f32>,
    logits: Vec<f32>,
    values: Vec<f32>,
    d_flat: Vec<f32>,
    d_hid: Vec<f32>,
    d_a: [Vec<f32>; 3],
    d_x: [Vec<f32>; 3], // d_x[0] unused: the first convolution needs no input gradient
    grads: Vec<Vec<f32>>,
}

impl Half {
    fn new(d: &CnnDims, rows: usize) -> Self {
        let x = |i: usize, rows: usize| vec![0f32; rows * d.positions(i) * d.patch(i)];
        let a = |i: usize| vec![0f32; rows * d.out_len(i)];
        Half {
            frames: vec![0.0; rows.min(CONV1_CHUNK) * d.obs_len()],
            x1: x(0, rows.min(CONV1_CHUNK)),
            cols: (0..d.columns).map(|_| Acts::new(d, rows)).collect(),
            tapes: if d.composition == Composition::CompoNet { (0..d.columns).map(|_| ModuleTape::default()).collect() } else { Vec::new() },
            phi: Vec::new(),
            phi_j: Vec::new(),
            logits: vec![0.0; rows * d.actions],
            values: vec![0.0; rows],
            d_flat: a(2),
            d_hid: vec![0.0; rows * NATURE_HIDDEN],
            d_a: [a(0), a(1), a(2)],
            d_x: [Vec::new(), x(1, rows), x(2, rows)],
            grads: d.param_lens(d.columns - 1).into_iter().map(|n| vec![0.0; n]).collect(),
        }
    }

    /// Forward pass over `n` observations' bytes: the columns in order, then the last one's heads (and
    /// their adapters from the earlier columns' features).
    fn forward(&mut self, d: &CnnDims, layers: &[Layers<'_>], obs: &[u8], n: usize) {
        for (k, l) in layers.iter().enumerate() {
            let (earlier, rest) = self.cols.split_at_mut(k);
            rest[0].forward(d, l, obs, n, earlier, (&mut self.frames, &mut self.x1));
        }
        if d.composition == Composition::CompoNet {
            return self.modules_forward(d, layers, n);
        }
        let (l, (earlier, last)) = (&layers[d.columns - 1], self.cols.split_at(d.columns - 1));
        l.actor.forward(&last[0].hid, n, &mut self.logits, false);
        l.critic.forward(&last[0].hid, n, &mut self.values, false);
        for (lat, e) in l.laterals.iter().zip(earlier) {
            if let Some([actor, critic]) = lat.heads {
                let hid = View::rows(&e.hid, n, NATURE_HIDDEN);
                matmul_wt(&mut self.logits, hid, View::rows(actor, d.actions, NATURE_HIDDEN), true);
                matmul_wt(&mut self.values, hid, View::rows(critic, 1, NATURE_HIDDEN), true);
            }
        }
    }

    /// A CompoNet's logits and values over the columns' features: the modules in order, each held one's
    /// probabilities stacked into `Phi` for the later ones, the last module's logits and its critic's values.
    fn modules_forward(&mut self, d: &CnnDims, layers: &[Layers<'_>], n: usize) {
        let (last, a) = (d.columns - 1, d.actions);
        grow(&mut self.phi, n * last * a);
        grow(&mut self.phi_j, n * last * a);
        for (k, l) in layers.iter().enumerate() {
            let m = l.module.as_ref().expect("a CompoNet column is a module");
            let tape = &mut self.tapes[k];
            if k == last {
                let phi = (k > 0).then(|| (&self.phi[..n * k * a], k));
                tape.forward(m, &self.cols[k].hid, n, phi);
                break;
            }
            if k > 0 {
                for i in 0..n {
                    self.phi_j[i * k * a..(i + 1) * k * a].copy_from_slice(&self.phi[i * last * a..(i * last + k) * a]);
                }
            }
            tape.forward(m, &self.cols[k].hid, n, (k > 0).then(|| (&self.phi_j[..n * k * a], k)));
            for i in 0..n {
                softmax_row(&tape.out[i * a..(i + 1) * a], &mut self.phi[(i * last + k) * a..(i * last + k + 1) * a]);
            }
        }
        self.logits[..n * a].copy_from_slice(&self.tapes[last].out[..n * a]);
        layers[last].critic.forward(&self.cols[last].hid, n, &mut self.values, false);
    }

    /// Back-propagates `d_logits (n, A)` and `d_values (n,)` through the last forward pass (of `obs`) into
    /// the last column, overwriting every gradient; the held columns get none.
    fn backward(&mut self, d: &CnnDims, layers: &[Layers<'_>], obs: &[u8], n: usize, d_logits: &[f32], d_values: &[f32]) {
        let hn = n * NATURE_HIDDEN;
        let (l, (earlier, last)) = (&layers[d.columns - 1], self.cols.split_at(d.columns - 1));
        // The earlier columns the last one has adapters from (all of a progressive network's; none of a
        // CompoNet's, whose held modules reach the last one only through Phi).
        let (earlier, last) = (&earlier[..l.laterals.len()], &last[0]);
        // The adapters' gradients from column j, by layer: `lateral(j, 0..5)` are conv2's, conv3's, fc's, the
        // actor's and the critic's.
        let lateral = |j: usize, layer: usize| CNN_PARAMS + j * d.lateral_params() + layer;
        match &l.module {
            None => {
                let (w, b) = weight_and_bias(&mut self.grads, 4);
                l.actor.param_grads(&last.hid, n, d_logits, w, b);
                for (j, e) in earlier.iter().enumerate().filter(|_| d.composition.head_laterals()) {
                    let hid = View::rows(&e.hid, n, NATURE_HIDDEN);
                    matmul(&mut self.grads[lateral(j, 3)], View::rows(d_logits, n, d.actions).t(), hid, false);
                    matmul(&mut self.grads[lateral(j, 4)], View::rows(d_values, n, 1).t(), hid, false);
                }
                l.actor.input_grad(n, d_logits, &mut self.d_hid, false);
            }
            // The logits are the last module's (its output layer `actor`), over its column's features and the
            // held modules' probabilities.
            Some(m) => {
                let k = d.columns - 1;
                let (own, module) = self.grads.split_at_mut(CNN_PARAMS);
                let [w, b] = &mut own[8..10] else { unreachable!("a layer has two parameters") };
                let phi = (k > 0).then(|| (&self.phi[..n * k * d.actions], k));
                self.tapes[k].backward(m, &last.hid, n, phi, d_logits, [w, b], module, Some(&mut self.d_hid));
            }
        }
        let (w, b) = weight_and_bias(&mut self.grads, 5);
        l.critic.param_grads(&last.hid, n, d_values, w, b);
        l.critic.input_grad(n, d_values, &mut self.d_hid, true);
        relu_mask(&mut self.d_hid[..hn], &last.hid[..hn]);
        let (w, b) = weight_and_bias(&mut self.grads, 3);
        l.fc.param_grads(&last.flat, n, &self.d_hid, w, b);
        for (j, e) in earlier.iter().enumerate() {
            matmul(&mut self.grads[lateral(j, 2)], View::rows(&self.d_hid, n, NATURE_HIDDEN).t(), View::rows(&e.flat, n, d.flat()), false);
        }
        l.fc.input_grad(n, &self.d_hid, &mut self.d_flat, false);
        // The flatten undone: each sample's (F, P) gradient back to conv3's (P, F).
        let (f3, p3) = (NATURE_CONVS[2].0, d.positions(2));
        for (d_flat, d_a3) in self.d_flat[..n * f3 * p3].chunks_exact(f3 * p3).zip(self.d_a[2].chunks_exact_mut(f3 * p3)) {
            transpose_map(d_flat, f3, p3, d_a3, |v| v);
        }
        // conv3, then conv2: through the ReLU, dW' = dA^T x (an adapter's: over its column's x), dx = dA W',
        // back through the patches into the previous convolution's output.
        for i in [2, 1] {
            let (rows, len, f) = (n * d.positions(i), n * d.out_len(i), NATURE_CONVS[i].0);
            relu_mask(&mut self.d_a[i][..len], &last.a[i][..len]);
            let (w, b) = weight_and_bias(&mut self.grads, i);
            l.conv[i].param_grads(&last.x[i], rows, &self.d_a[i], w, b);
            for (j, e) in earlier.iter().enumerate() {
                let d_a = View::rows(&self.d_a[i], rows, f).t();
                matmul(&mut self.grads[lateral(j, i - 1)], d_a, View::rows(&e.x[i], rows, d.patch(i)), false);
            }
            l.conv[i].input_grad(rows, &self.d_a[i], &mut self.d_x[i], false);
            patch_grads_back(d, n, i, &self.d_x, &mut self.d_a);
        }
        // conv1: through its ReLU, dW1 = dA1^T x1 summed over the chunks, their patches made again (zero for no
        // frames: a minibatch of one leaves the second half empty); no input gradient.
        let ((f1, k1), (rows1, len1)) = ((NATURE_CONVS[0].0, d.patch(0)), (n * d.positions(0), n * d.out_len(0)));
        relu_mask(&mut self.d_a[0][..len1], &last.a[0][..len1]);
        self.grads[0].fill(0.0);
        for chunk in conv1_chunks(n) {
            let x = conv1_patches(d, obs, chunk, &mut self.frames, &mut self.x1);
            let d_a = &self.d_a[0][chunk.0 * d.out_len(0)..][..chunk.1 * d.out_len(0)];
            matmul(&mut self.grads[0], View::rows(d_a, chunk.1 * d.positions(0), f1).t(), View::rows(x, chunk.1 * d.positions(0), k1), true);
        }
        column_sums(&self.d_a[0][..len1], rows1, f1, &mut self.grads[1]);
    }
}

/// `out = softmax(z)` of one row.
fn softmax_row(z: &[f32], out: &mut [f32]) {
    let max = z.iter().copied().fold(f32::NEG_INFINITY, f32::max);
    let mut sum = 0.0;
    for (o, &v) in out.iter_mut().zip(z) {
        *o = (v - max).exp();
        sum += *o;
    }
    out.iter_mut().for_each(|o| *o /= sum);
}

/// Sums convolution `i`'s patch gradients `d_x[i]` back into the gradient of its input, `d_a[i - 1]`.
fn patch_grads_back(d: &CnnDims, n: usize, i: usize, d_x: &[Vec<f32>; 3], d_a: &mut [Vec<f32>; 3]) {
    let ((_, k, s), (h, w)) = (NATURE_CONVS[i], d.sizes[i - 1]);
    col2im_nhwc(&d_x[i][..n * d.positions(i) * d.patch(i)], (n, h, w, d.channels_in(i)), k, s, &mut d_a[i - 1]);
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
fn weight_and_bias(g: &mut [Vec<f32>], layer: usize) -> (&mut [f32], &mut [f32]) {
    let (w, b) = g[2 * layer..2 * layer + 2].split_at_mut(1);
    (&mut w[0], &mut b[0])
}

/// `p`, every parameter in [`PolicyNet`](crate::ppo::PolicyNet)'s order (the last column's, then columns
/// 0, 1, ...), cut into each column's, indexed by column.
fn per_column<'p, 'a>(d: &CnnDims, p: &'p [&'a [f32]]) -> Vec<&'p [&'a [f32]]> {
    assert_eq!(p.len(), d.param_count(), "CNN update: parameters");
    let last = d.columns - 1;
    let (trained, mut rest) = p.split_at(d.column_params(last));
    let mut out = Vec::with_capacity(d.columns);
    for k in 0..last {
        let (column, after) = rest.split_at(d.column_params(k));
        out.push(column);
        rest = after;
    }
    out.push(trained);
    out
}

/// The written-out forward and backward passes of the CNN, or of a progressive network's or CompoNet's CNN
/// columns, over minibatches of at most a fixed size.
pub(crate) struct CnnUpdate {
    dims: CnnDims,
    halves: [Half; 2],
    /// Each column's conv2 and conv3 weights (and their adapters') in the patches' column order (see
    /// [`CnnDims::permuted`]).
    permuted: Vec<Vec<Vec<f32>>>,
    logits: Vec<f32>,
    values: Vec<f32>,
    d_logits: Vec<f32>,
    d_values: Vec<f32>,
    /// The gradients of the last backward pass, of the last column's parameters in their order and PyTorch's
    /// layout.
    grads: Vec<Vec<f32>>,
}

impl CnnUpdate {
    pub(crate) fn new(dims: CnnDims, capacity: usize) -> Self {
        let half = capacity.div_ceil(2);
        let permuted = (0..dims.columns)
            .map(|k| {
                let lens = dims.param_lens(k);
                dims.permuted(k).iter().map(|&(i, ..)| vec![0.0; lens[i]]).collect()
            })
            .collect();
        CnnUpdate {
            halves: [Half::new(&dims, half), Half::new(&dims, half)],
            permuted,
            logits: vec![0.0; capacity * dims.actions],
            values: vec![0.0; capacity],
            d_logits: vec![0.0; capacity * dims.actions],
            d_values: vec![0.0; capacity],
            grads: dims.param_lens(dims.columns - 1).into_iter().map(|n| vec![0.0; n]).collect(),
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

    /// Every column's conv2 and conv3 weights (and adapters) of `p` into the patches' column order.
    fn permute_weights(&mut self, p: &[&[f32]]) {
        for (k, (column, dst)) in per_column(&self.dims, p).into_iter().zip(&mut self.permuted).enumerate() {
            for (&(i, outer, a, b), dst) in self.dims.permuted(k).iter().zip(dst) {
                swap_inner(column[i], (outer, a, b), dst);
            }
        }
    }

    /// Forward pass of `n` observations (`obs`: their bytes) under the parameters `p` (every parameter, in
    /// the network's order); the halves side by side when `parallel`.
    pub(crate) fn forward(&mut self, p: &[&[f32]], obs: &[u8], n: usize, parallel: bool) {
        assert_eq!(obs.len(), n * self.dims.obs_len(), "CNN update: observation bytes");
        let (n0, n1) = self.split(n);
        self.permute_weights(p);
        let d = &self.dims;
        let layers = layers(d, p, &self.permuted);
        let [h0, h1] = &mut self.halves;
        let (obs0, obs1) = obs.split_at(n0 * d.obs_len());
        join(parallel, || h0.forward(d, &layers, obs0, n0), || h1.forward(d, &layers, obs1, n1));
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
        let d = &self.dims;
        let layers = layers(d, p, &self.permuted);
        let h = &mut self.halves[0];
        h.forward(d, &layers, obs, n);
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
        let d = &self.dims;
        let layers = layers(d, p, &self.permuted);
        let a = d.actions;
        let [h0, h1] = &mut self.halves;
        let (dl0, dl1) = self.d_logits[..n * a].split_at(n0 * a);
        let (dv0, dv1) = self.d_values[..n].split_at(n0);
        let (obs0, obs1) = obs[..n * d.obs_len()].split_at(n0 * d.obs_len());
        join(parallel, || h0.backward(d, &layers, obs0, n0, dl0, dv0), || h1.backward(d, &layers, obs1, n1, dl1, dv1));
        let permuted = d.permuted(d.columns - 1);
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

    /// The gradients of the last backward pass, of the last column's parameters in their order and
    /// PyTorch's layout (writable, for clipping).
    pub(crate) fn grads_mut(&mut self) -> &mut [Vec<f32>] {
        &mut self.grads
    }
}

/// Every column's layers over the parameters `p` (the network's order) and the permuted weights.
fn layers<'a>(d: &CnnDims, p: &[&'a [f32]], permuted: &'a [Vec<Vec<f32>>]) -> Vec<Layers<'a>> {
    per_column(d, p).into_iter().zip(permuted).enumerate().map(|(k, (column, permuted))| Layers::new(d, k, column, permuted)).collect()
}

#[cfg(test)]
mod tests {
    use candle_core::{Device, Tensor};

    use super::*;
    use crate::columns::Composition;
    use crate::ppo::{ppo_loss, ppo_loss_and_grad, LossCoefs, PolicyNet, PpoNetwork};
    use crate::rng::Rng;
    use fame_envs::ObsRef;

    fn close(got: &[f32], want: &[f32], tol: f32, what: &str) {
        assert_eq!(got.len(), want.len(), "{what}: lengths");
        let scale = want.iter().fold(0f32, |m, x| m.max(x.abs()));
        if scale == 0.0 {
            // Zero in candle: an attention key's bias (it shifts every score of a row alike, which the softmax
            // does not see), or a head whose loss term is clipped for every sample of a minibatch of one.
            assert!(got.iter().all(|g| g.abs() < 1e-6), "{what}: {got:?} for candle's zeros");
            return;
        }
        // Gradients far below the others' (a CompoNet's attention queries at initialisation, ~1e-9) are
        // mostly the round-off of the softmax's cancellations: held to 1e-6 of scale at least.
        let scale = scale.max(1e-6);
        for (i, (g, w)) in got.iter().zip(want).enumerate() {
            assert!((g - w).abs() <= tol * scale, "{what}[{i}]: {g} vs candle {w} (scale {scale})");
        }
    }

    #[test]
    fn conv1_patches_of_a_chunk_equal_the_patches_of_the_bytes() {
        let (shape, n) = ([4usize, 44, 52], 11usize);
        let d = CnnDims::composed(&shape, 3, 1, Composition::Progressive).unwrap();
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
        written_out_update_equals_autograd(1, Composition::Progressive);
    }

    /// The same for progressive networks of three columns (the last training, the earlier ones held), with
    /// adapters into the heads and without, against candle's autograd through the patch path.
    #[test]
    fn written_out_progressive_cnn_update_equals_candles_autograd() {
        written_out_update_equals_autograd(3, Composition::Progressive);
        written_out_update_equals_autograd(3, Composition::ProgressiveTrunk);
    }

    /// The same for a CompoNet of three modules, and of its first module alone.
    #[test]
    fn written_out_componet_cnn_update_equals_candles_autograd() {
        written_out_update_equals_autograd(3, Composition::CompoNet);
        written_out_update_equals_autograd(1, Composition::CompoNet);
    }

    fn written_out_update_equals_autograd(columns: usize, composition: Composition) {
        let dev = Device::Cpu;
        // A non-square image, an odd minibatch (halves of 11 and 10, each more than one chunk of conv1's
        // frames) and 5 actions: a mixed-up size shows. Then a minibatch of one through the same buffers (its
        // second half empty: no gradient of the first may be left in it).
        let (shape, a) = ([4usize, 44, 52], 5usize);
        let mut rng = Rng::new(21);
        let net = PolicyNet::composed(&PpoNetwork::NatureCnn, &shape, a, columns, composition, &mut rng, &dev).unwrap();
        let dims = CnnDims::composed(&shape, a, columns, composition).unwrap();
        let mut cnn = CnnUpdate::new(dims, 2 * CONV1_CHUNK + 7);
        for n in [2 * CONV1_CHUNK + 5, 1] {
            let obs: Vec<u8> = (0..n * shape.iter().product::<usize>()).map(|_| rng.below(256) as u8).collect();
            let actions: Vec<u32> = (0..n).map(|_| rng.below(a as u64) as u32).collect();
            let (logits_ref, values_ref) = if net.is_plain() { net.forward_reference(ObsRef::U8(&obs), n) } else { net.forward(ObsRef::U8(&obs), n) }.unwrap();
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
            let read = VarsRead::of(net.all_vars());
            let p = cnn_params(&read).unwrap();
            assert_eq!(p.len(), dims.param_count());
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
                grads_by_threads.push(cnn.grads_mut().to_vec());
            }
            assert_eq!(grads_by_threads[0], grads_by_threads[1], "two threads change the gradients");
            assert_eq!(grads_by_threads[0].len(), vars.len(), "a gradient for each trained parameter");
            for ((name, _), (var, got)) in net.parameter_shapes().iter().zip(vars.iter().zip(&grads_by_threads[0])) {
                let want: Vec<f32> = store.get(var.as_tensor()).unwrap().flatten_all().unwrap().to_vec1().unwrap();
                close(got, &want, 1e-4, name);
            }
        }
    }
}
