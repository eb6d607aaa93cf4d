//! The PPO update's Nature CNN written out: the forward and backward passes of a
//! [`PolicyNet`](crate::ppo::PolicyNet) of CNN columns (one, a progressive network's or a CompoNet's) with
//! the CNN as explicit matrix products (the `gemm` kernels candle itself calls) into buffers kept between
//! minibatches, reading the parameters straight from the candle variables' storage, as [`crate::dqn::grad`]
//! does for DQN and [`crate::sac::grad`] for SAC.
//!
//! Why not candle's autograd: it allocates every activation and gradient afresh at each minibatch, sums
//! gradients into its store element by element and copies the transposed weights; written out, one
//! minibatch is seven products forward and twelve backward (conv1's two a chunk of frames at a time), conv1's
//! cells made twice (for the forward pass and for its weight gradient), two im2col and two col2im passes.
//!
//! Layouts (row-major; activations NHWC, so no transposes between layers):
//!
//! ```text
//! s1 (n*G, C*4*4)   the bytes / 255 as cells of 4x4 pixels (`conv::space_to_depth_u8`), G = (OH1+1)*(OW1+1)
//! t1 (n*G, 32) = s1[0..] W1'_0^T + s1[OW1+1..] W1'_1^T, each s1 read as rows of two cells, then without
//!                the grid's last row and column:
//! a1 (n*P1, 32) = relu(t1 + b1)           -> im2col 4x4/2 -> x2 (n*P2, 4*4*32), columns (ky, kx, c)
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
//! (c, ky, kx), permuted once per minibatch (small); their gradients are permuted back. conv1's 8x8 kernel of
//! stride 4 is 2x2 cells: the patch of output `(oy, ox)` is the cells `(oy + qy, ox + qx)`, so for each kernel
//! row of cells `qy` the rows of `s1` from cell `qy * (OW1 + 1)` on, read two cells at a time, are that row's
//! patches on the grid of cells (whose last row and column hold no output and are dropped): conv1 is two
//! products over `s1` as it lies, its weight `W1'` cut into the two rows of cells `(qy, F, qx, C, ry, rx)`,
//! and its patches (four times the cells' bytes) are never made. It gets no input gradient (nothing needs
//! it), and its cells are made [`CONV1_CHUNK`] frames at a time, in the forward pass and again for its weight
//! gradient, never whole.
//!
//! A progressive network (Rusu et al. 2016) runs its columns in order, each as above plus its adapters from
//! the earlier columns: one more product per earlier column into conv2, conv3 and fc (over that column's
//! patches `x2`, `x3` and its `flat`, already made by its own pass) and, with adapters into the heads, into
//! the logits and values (over its `hid`). The earlier columns are held: only the last one is
//! back-propagated, each adapter's weight gradient one more product over the same held activations.
//!
//! A CompoNet runs each module's CNN as the plain one, then its module over its `hid`
//! ([`crate::componet_grad`]): the held modules' probabilities stack into `Phi` for the later ones; the last
//! module's backward gives the gradient of its `hid`, which goes down its own CNN as the heads' does. The held
//! modules reach the last one only through `Phi`, which their frozen parameters fix for each observation.
//!
//! The same holds for a progressive network's held columns: what the last column reads of them (conv1's and
//! conv2's outputs, whose patches its adapters take, the flattened conv3 and the features) is fixed for each
//! observation. So what the last column reads of the held ones is made once for the whole rollout (a
//! progressive network's 86 KB per held column and frame at 84x84, 89 MB for a rollout of 1,024 frames):
//! by acting's pass, which runs the held columns anyway ([`CnnUpdate::inferred_held`]), or by the optimiser
//! at the update ([`CnnUpdate::held_outputs`]) where acting's are missing or their parameters changed since.
//! Each minibatch gets its rows, so that it runs the training column alone (a progressive network's remakes
//! the patches of its rows).
//!
//! Two update threads split the minibatch into halves, each with its own forward and backward into its own
//! buffers; the halves' gradients are summed in a fixed order, so one thread and two give the same result.
//! The tests at the end of this file and in `trainers/tests/ppo_maths.rs` hold all of it to candle's autograd
//! on the same network.

use crate::columns::Composition;
use crate::componet_grad::{ModuleDense, ModuleTape};
use crate::linalg::{add_bias_in_place, column_sums, fingerprint, grow, join, matmul, matmul_wt, relu, relu_mask, transpose_map, Dense, VarsRead, View};
use crate::conv::{col2im_nhwc, im2col_nhwc, nature_sizes, space_to_depth_u8, NATURE_CONVS, NATURE_HIDDEN};

/// Frames whose conv1 input is made and multiplied at a time. 8 Atari frames' cells are 0.9 MB, still in the
/// cache when the products read them. (Measured on the patches that came before the cells, 3.3 MB a chunk: a
/// half-minibatch's whole, 128 frames, 52 MB, streamed from memory at each of its products and ran them at
/// 40-65 GFLOP/s instead of 75-95 on one core of an AMD EPYC, AVX2; `bench/gemm_kernels -- ppo-chunks`.)
/// conv2's products gain a tenth from chunks, less than making its patches again would cost, so they stay
/// whole.
const CONV1_CHUNK: usize = 8;

// conv1's kernel is two cells of its stride wide, which its products over cells rely on.
const _: () = assert!(NATURE_CONVS[0].1 == 2 * NATURE_CONVS[0].2, "conv1's kernel is twice its stride");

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

    /// conv1's grid of cells `(OH1 + 1, OW1 + 1)`: every output position's patch is 2x2 of its cells.
    fn cell_grid(&self) -> (usize, usize) {
        let (oh, ow) = self.sizes[0];
        (oh + 1, ow + 1)
    }

    /// Cells in one frame's grid.
    fn cells(&self) -> usize {
        let (gh, gw) = self.cell_grid();
        gh * gw
    }

    /// Values in a cell: `C * s * s` for conv1's stride `s`.
    fn cell_len(&self) -> usize {
        let s = NATURE_CONVS[0].2;
        self.c * s * s
    }

    pub(crate) fn obs_len(&self) -> usize {
        self.c * self.h * self.w
    }

    /// Values per sample of what the last column reads of the held ones, which their frozen parameters fix
    /// for each observation ([`CnnUpdate::held_outputs`]): a CompoNet's held modules' probabilities (`k * A`
    /// for `k` held modules), a progressive network's held columns' activations that the adapters read
    /// ([`CnnDims::held_acts_len`] each); 0 for one column.
    pub(crate) fn held_len(&self) -> usize {
        let k = self.columns - 1;
        if self.composition == Composition::CompoNet { k * self.actions } else { k * self.held_acts_len() }
    }

    /// A held column's activations per sample that a later column's adapters read: conv1's and conv2's
    /// outputs (whose patches conv2's and conv3's adapters take), the flattened conv3 and, where the heads
    /// take adapters, fc's features.
    fn held_acts_len(&self) -> usize {
        self.out_len(0) + self.out_len(1) + self.flat() + if self.composition.head_laterals() { NATURE_HIDDEN } else { 0 }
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

    /// Column `k`'s weights stored permuted (conv1's, conv2's and conv3's, then its adapters' into conv2 and
    /// conv3 from each earlier column): their index among the column's parameters and their layout.
    fn permuted(&self, k: usize) -> Vec<(usize, Permutation)> {
        let view = |index: usize, i: usize| (index, Permutation::SwapInner(NATURE_CONVS[i].0, self.channels_in(i), NATURE_CONVS[i].1 * NATURE_CONVS[i].1));
        let (f, _, s) = NATURE_CONVS[0];
        let mut out = vec![(0, Permutation::Cells { f, c: self.c, s }), view(2, 1), view(4, 2)];
        for j in 0..k * usize::from(self.composition.has_laterals()) {
            let base = CNN_PARAMS + j * self.lateral_params();
            out.extend([view(base, 1), view(base + 1, 2)]);
        }
        out
    }
}

/// How a weight is stored for the product that reads it, permuted from PyTorch's layout.
#[derive(Clone, Copy, Debug)]
enum Permutation {
    /// `(outer, a, b)` read as `(outer, b, a)`: conv2's and conv3's `(F, C, k * k)` in the patches' column
    /// order `(F, k * k, C)`.
    SwapInner(usize, usize, usize),
    /// conv1's `(F, C, 2s, 2s)` as its two rows of cells `(qy, F, qx, C, ry, rx)` (`ky = qy * s + ry`, `kx =
    /// qx * s + rx`).
    Cells { f: usize, c: usize, s: usize },
}

impl Permutation {
    /// `dst` = the weight `src` (PyTorch's layout) in this layout.
    fn apply(self, src: &[f32], dst: &mut [f32]) {
        match self {
            Permutation::SwapInner(outer, a, b) => swap_inner(src, (outer, a, b), dst),
            Permutation::Cells { f, c, s } => cell_pairs((f, c, s), |from, to| dst[to] = src[from]),
        }
    }

    /// `dst` = a gradient `src` in this layout back in PyTorch's.
    fn undo(self, src: &[f32], dst: &mut [f32]) {
        match self {
            Permutation::SwapInner(outer, a, b) => swap_inner(src, (outer, b, a), dst),
            Permutation::Cells { f, c, s } => cell_pairs((f, c, s), |from, to| dst[from] = src[to]),
        }
    }
}

/// Calls `pair(PyTorch's index, the cells' index)` for every value of conv1's weight `(F, C, 2s, 2s)` (see
/// [`Permutation::Cells`]).
fn cell_pairs((f, c, s): (usize, usize, usize), mut pair: impl FnMut(usize, usize)) {
    let k = 2 * s;
    for (fi, ch, ky, kx) in (0..f).flat_map(|fi| (0..c).flat_map(move |ch| (0..k).flat_map(move |ky| (0..k).map(move |kx| (fi, ch, ky, kx))))) {
        let ((qy, ry), (qx, rx)) = ((ky / s, ky % s), (kx / s, kx % s));
        pair(((fi * c + ch) * k + ky) * k + kx, (((qy * f + fi) * 2 + qx) * c + ch) * s * s + ry * s + rx);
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

/// A column's adapters from one earlier column: into conv2 and conv3 (permuted), fc, and the actor and critic.
struct Lateral<'a> {
    conv: [&'a [f32]; 2],
    fc: &'a [f32],
    heads: Option<[&'a [f32]; 2]>,
}

/// One column's six layers as dense layers over the current parameters (the convolutions' weights permuted,
/// conv1's in its rows of cells), and its adapters from each earlier column or its CompoNet module (whose output layer is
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
                Lateral { conv: [&permuted[3 + 2 * j], &permuted[4 + 2 * j]], fc: p[base + 2], heads }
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
            conv: [conv(0, &permuted[0]), conv(1, &permuted[1]), conv(2, &permuted[2])],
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
    x: [Vec<f32>; 3], // patches into conv2 and conv3 (x[0] unused: conv1 reads its cells, made a chunk at a time)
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
    /// activations (`scratch`: a chunk of frames' conv1 cells and conv1's output on their grid).
    fn forward(&mut self, d: &CnnDims, l: &Layers<'_>, obs: &[u8], n: usize, earlier: &[Acts], scratch: (&mut [f32], &mut [f32])) {
        let (cells, t1) = scratch;
        let (f1, (oh, ow), gw) = (NATURE_CONVS[0].0, d.sizes[0], d.cell_grid().1);
        for chunk in conv1_chunks(n) {
            let t1 = conv1_on_cells(d, l.conv[0].w, obs, chunk, cells, t1);
            // The grid's outputs less its last row and column, with the bias and ReLU.
            let a1 = &mut self.a[0][chunk.0 * d.out_len(0)..][..chunk.1 * d.out_len(0)];
            for (row, dst) in a1.chunks_exact_mut(ow * f1).enumerate() {
                let (frame, oy) = (row / oh, row % oh);
                dst.copy_from_slice(&t1[(frame * d.cells() + oy * gw) * f1..][..ow * f1]);
                add_bias_in_place(dst, l.conv[0].b, true);
            }
        }
        let plain = l.laterals.is_empty();
        for (i, &(f, ..)) in NATURE_CONVS.iter().enumerate().skip(1) {
            // conv2 and conv3, each plus its adapters over the earlier columns' patches, then the ReLU.
            self.patches(d, n, i);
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
        add_bias_in_place(&mut self.hid[..n * hid], l.fc.b, true);
    }

    /// Convolution `i`'s patches `x[i]` of the `n` samples' outputs of the one before it.
    fn patches(&mut self, d: &CnnDims, n: usize, i: usize) {
        let ((_, k, s), (h, w)) = (NATURE_CONVS[i], d.sizes[i - 1]);
        im2col_nhwc(&self.a[i - 1][..n * d.out_len(i - 1)], (n, h, w, d.channels_in(i)), k, s, &mut self.x[i]);
    }

    /// This column's activations that a later column's adapters read ([`CnnDims::held_acts_len`]), each
    /// with its length per sample.
    fn held_fields(&mut self, d: &CnnDims) -> [(&mut Vec<f32>, usize); 4] {
        let hid = if d.composition.head_laterals() { NATURE_HIDDEN } else { 0 };
        let [a1, a2, _] = &mut self.a;
        [(a1, d.out_len(0)), (a2, d.out_len(1)), (&mut self.flat, d.flat()), (&mut self.hid, hid)]
    }

    /// Those activations of sample `i`, one after another, into `out`.
    fn held_row(&mut self, d: &CnnDims, i: usize, out: &mut [f32]) {
        let mut at = 0;
        for (v, len) in self.held_fields(d) {
            out[at..at + len].copy_from_slice(&v[i * len..(i + 1) * len]);
            at += len;
        }
    }

    /// The reverse of [`Acts::held_row`]: `row` into sample `i`'s activations.
    fn set_held_row(&mut self, d: &CnnDims, i: usize, row: &[f32]) {
        let mut at = 0;
        for (v, len) in self.held_fields(d) {
            v[i * len..(i + 1) * len].copy_from_slice(&row[at..at + len]);
            at += len;
        }
    }
}

/// One thread's share of a minibatch: every column's activations, the heads' outputs, the backward scratch
/// and the training column's gradients (the convolutions', and their adapters', in their permuted layouts).
struct Half {
    cells: Vec<f32>, // conv1's input cells of one chunk of frames, and a cell row past them (never read but in rows dropped)
    t1: Vec<f32>,    // conv1's output on the chunk's grid of cells before its bias (backward: its gradient there)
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
            cells: vec![0.0; (rows.min(CONV1_CHUNK) * d.cells() + d.cell_grid().1 + 1) * d.cell_len()],
            t1: vec![0.0; rows.min(CONV1_CHUNK) * d.cells() * NATURE_CONVS[0].0],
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
    /// their adapters from the earlier columns' features). What the last column reads of the held ones
    /// ([`CnnDims::held_len`] a sample: a CompoNet's Phi, a progressive network's held activations) may be
    /// given as `held`: the held columns are then not run.
    fn forward(&mut self, d: &CnnDims, layers: &[Layers<'_>], obs: &[u8], n: usize, held: Option<&[f32]>) {
        let last = d.columns - 1;
        match held {
            None => self.held_forward(d, layers, obs, n),
            Some(held) => self.set_held(d, n, held),
        }
        let (earlier, rest) = self.cols.split_at_mut(last);
        rest[0].forward(d, &layers[last], obs, n, earlier, (&mut self.cells, &mut self.t1));
        if d.composition == Composition::CompoNet {
            return self.last_module_forward(d, layers, n);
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

    /// The held columns over `n` observations' bytes, in order, and a CompoNet's held modules over their
    /// features (their `Phi`).
    fn held_forward(&mut self, d: &CnnDims, layers: &[Layers<'_>], obs: &[u8], n: usize) {
        for (k, l) in layers.iter().enumerate().take(d.columns - 1) {
            let (earlier, rest) = self.cols.split_at_mut(k);
            rest[0].forward(d, l, obs, n, earlier, (&mut self.cells, &mut self.t1));
        }
        if d.composition == Composition::CompoNet {
            self.held_modules_forward(d, layers, n);
        }
    }

    /// What the last column reads of the held ones ([`CnnDims::held_len`]), of the last
    /// [`Half::held_forward`]'s `n` samples, into `out` `(n, held_len)`.
    fn held_values(&mut self, d: &CnnDims, n: usize, out: &mut [f32]) {
        let row = d.held_len();
        if d.composition == Composition::CompoNet {
            return out[..n * row].copy_from_slice(&self.phi[..n * row]);
        }
        let len = d.held_acts_len();
        for (i, out) in out[..n * row].chunks_exact_mut(row).enumerate() {
            for (e, out) in self.cols[..d.columns - 1].iter_mut().zip(out.chunks_exact_mut(len)) {
                e.held_row(d, i, out);
            }
        }
    }

    /// The held columns as [`Half::held_values`] gave them, for `n` samples (`held` `(n, held_len)`): a
    /// CompoNet's `Phi`, or a progressive network's held activations and the patches its adapters take.
    fn set_held(&mut self, d: &CnnDims, n: usize, held: &[f32]) {
        let row = d.held_len();
        assert!(row > 0 && held.len() >= n * row, "CNN update: held columns' outputs for {} of {n} samples", held.len() / row.max(1));
        if d.composition == Composition::CompoNet {
            grow(&mut self.phi, n * row);
            return self.phi[..n * row].copy_from_slice(&held[..n * row]);
        }
        let len = d.held_acts_len();
        for (i, held) in held[..n * row].chunks_exact(row).enumerate() {
            for (e, values) in self.cols[..d.columns - 1].iter_mut().zip(held.chunks_exact(len)) {
                e.set_held_row(d, i, values);
            }
        }
        for e in &mut self.cols[..d.columns - 1] {
            e.patches(d, n, 1);
            e.patches(d, n, 2);
        }
    }

    /// A CompoNet's held modules over their columns' features, in order, each one's probabilities stacked
    /// into `Phi` `(n, k, A)` for the later ones.
    fn held_modules_forward(&mut self, d: &CnnDims, layers: &[Layers<'_>], n: usize) {
        let (last, a) = (d.columns - 1, d.actions);
        grow(&mut self.phi, n * last * a);
        grow(&mut self.phi_j, n * last * a);
        for (k, l) in layers.iter().enumerate().take(last) {
            let m = l.module.as_ref().expect("a CompoNet column is a module");
            let tape = &mut self.tapes[k];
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
    }

    /// A CompoNet's logits and values: the last module over its column's features and the held modules'
    /// `Phi`, and its critic's values.
    fn last_module_forward(&mut self, d: &CnnDims, layers: &[Layers<'_>], n: usize) {
        let (last, a) = (d.columns - 1, d.actions);
        let m = layers[last].module.as_ref().expect("a CompoNet column is a module");
        let phi = (last > 0).then(|| (&self.phi[..n * last * a], last));
        self.tapes[last].forward(m, &self.cols[last].hid, n, phi);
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
        // conv1: through its ReLU, dW1' = dT1^T s1 for each row of cells, summed over the chunks, their cells
        // made again and the gradient spread onto their grid (zero on its last row and column, so that the
        // cells there add nothing); zero for no frames (a minibatch of one leaves the second half empty). No
        // input gradient.
        let ((f1, (oh, ow)), (rows1, len1)) = ((NATURE_CONVS[0].0, d.sizes[0]), (n * d.positions(0), n * d.out_len(0)));
        let (gw, g, cl) = (d.cell_grid().1, d.cells(), d.cell_len());
        relu_mask(&mut self.d_a[0][..len1], &last.a[0][..len1]);
        self.grads[0].fill(0.0);
        for chunk in conv1_chunks(n) {
            let rows = chunk.1 * g;
            conv1_cells(d, obs, chunk, &mut self.cells);
            let d_a = &self.d_a[0][chunk.0 * d.out_len(0)..][..chunk.1 * d.out_len(0)];
            for frame in 0..chunk.1 {
                let grid = &mut self.t1[frame * g * f1..][..g * f1];
                for oy in 0..oh {
                    grid[oy * gw * f1..][..ow * f1].copy_from_slice(&d_a[(frame * oh + oy) * ow * f1..][..ow * f1]);
                    grid[(oy * gw + ow) * f1..][..f1].fill(0.0);
                }
                grid[oh * gw * f1..].fill(0.0);
            }
            let d_t1 = View::rows(&self.t1, rows, f1).t();
            for (qy, dw) in self.grads[0].chunks_exact_mut(f1 * 2 * cl).enumerate() {
                matmul(dw, d_t1, View::strided(&self.cells[qy * gw * cl..], rows, 2 * cl, cl), true);
            }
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

/// conv1 over the `m` frames from `start` of `obs` on their grid of cells, before its bias: the frames' cells
/// into `cells`, and `t1 (m * G, F)`, the sum over conv1's two rows of cells `qy` of the cells from the `qy`-th
/// row on, read two at a time, by that row's weight (`w`: [`Permutation::Cells`]).
fn conv1_on_cells<'t>(d: &CnnDims, w: &[f32], obs: &[u8], chunk: (usize, usize), cells: &mut [f32], t1: &'t mut [f32]) -> &'t [f32] {
    let (f1, gw, cl) = (NATURE_CONVS[0].0, d.cell_grid().1, d.cell_len());
    let rows = chunk.1 * d.cells();
    conv1_cells(d, obs, chunk, cells);
    for (qy, w) in w.chunks_exact(f1 * 2 * cl).enumerate() {
        matmul(t1, View::strided(&cells[qy * gw * cl..], rows, 2 * cl, cl), View::rows(w, f1, 2 * cl).t(), qy > 0);
    }
    &t1[..rows * f1]
}

/// conv1's input cells of the `m` frames from `start` of `obs` into `cells` ([`space_to_depth_u8`]).
fn conv1_cells(d: &CnnDims, obs: &[u8], (start, m): (usize, usize), cells: &mut [f32]) {
    let ol = d.obs_len();
    space_to_depth_u8(&obs[start * ol..(start + m) * ol], (m, d.c, d.h, d.w), NATURE_CONVS[0].2, d.cell_grid(), cells);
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
    /// Each column's convolution weights (and their adapters') in the layouts their products read (see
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
                dims.permuted(k).iter().map(|&(i, _)| vec![0.0; lens[i]]).collect()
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

    /// Every column's convolution weights (and adapters) of `p` into the layouts their products read.
    fn permute_weights(&mut self, p: &[&[f32]]) {
        for (k, (column, dst)) in per_column(&self.dims, p).into_iter().zip(&mut self.permuted).enumerate() {
            for (&(i, layout), dst) in self.dims.permuted(k).iter().zip(dst) {
                layout.apply(column[i], dst);
            }
        }
    }

    /// Forward pass of `n` observations (`obs`: their bytes) under the parameters `p` (every parameter, in
    /// the network's order); the halves side by side when `parallel`. The held columns' outputs of the same
    /// observations ([`CnnUpdate::held_outputs`]) may be given as `held`, `(n, held_len)`: they are then
    /// not run.
    pub(crate) fn forward(&mut self, p: &[&[f32]], obs: &[u8], n: usize, parallel: bool, held: Option<&[f32]>) {
        assert_eq!(obs.len(), n * self.dims.obs_len(), "CNN update: observation bytes");
        let (n0, n1) = self.split(n);
        self.permute_weights(p);
        let d = &self.dims;
        let layers = layers(d, p, &self.permuted);
        let [h0, h1] = &mut self.halves;
        let (obs0, obs1) = obs.split_at(n0 * d.obs_len());
        let row = d.held_len();
        let (held0, held1) = match held {
            Some(held) => {
                assert!(held.len() >= n * row, "CNN update: held columns' outputs for {} of {n} samples", held.len() / row.max(1));
                let (a, b) = held.split_at(n0 * row);
                (Some(a), Some(b))
            }
            None => (None, None),
        };
        join(parallel, || h0.forward(d, &layers, obs0, n0, held0), || h1.forward(d, &layers, obs1, n1, held1));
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
            return self.forward(p, obs, n, false, None);
        }
        assert_eq!(obs.len(), n * self.dims.obs_len(), "CNN update: observation bytes");
        self.permute_weights(p);
        let d = &self.dims;
        let layers = layers(d, p, &self.permuted);
        let h = &mut self.halves[0];
        h.forward(d, &layers, obs, n, None);
        self.logits[..n * d.actions].copy_from_slice(&h.logits[..n * d.actions]);
        self.values[..n].copy_from_slice(&h.values[..n]);
    }

    /// What the last column reads of the held ones ([`CnnDims::held_len`]: a CompoNet's held modules'
    /// probabilities `Phi`, a progressive network's held activations) for `n` observations under `p`, into
    /// `out` `(n, held_len)`, a half's capacity at a time, the chunks shared out between the halves when
    /// `parallel` (each chunk the same computation either way, so one thread and two give the same values).
    /// They depend on the held columns alone, which no update changes, so an update computes them once for
    /// its rollout ([`crate::Ppo`]'s optimiser) instead of at every minibatch of every epoch.
    pub(crate) fn held_outputs(&mut self, p: &[&[f32]], obs: &[u8], n: usize, out: &mut [f32], parallel: bool) {
        assert!(self.dims.held_len() > 0, "CNN update: held columns' outputs of a network of one column");
        let (ol, row) = (self.dims.obs_len(), self.dims.held_len());
        assert_eq!(obs.len(), n * ol, "CNN update: observation bytes");
        assert!(out.len() >= n * row, "CNN update: {} values for {n} samples' held outputs", out.len());
        self.permute_weights(p);
        let d = &self.dims;
        let layers = layers(d, p, &self.permuted);
        let [h0, h1] = &mut self.halves;
        let chunk = h0.values.len();
        let (mut even, mut odd) = (Vec::new(), Vec::new());
        for (i, (dst, obs)) in out[..n * row].chunks_mut(chunk * row).zip(obs.chunks(chunk * ol)).enumerate() {
            if i % 2 == 0 { even.push((dst, obs)) } else { odd.push((dst, obs)) }
        }
        let held = |h: &mut Half, chunks: Vec<(&mut [f32], &[u8])>| {
            for (dst, obs) in chunks {
                let m = obs.len() / ol;
                h.held_forward(d, &layers, obs, m);
                h.held_values(d, m, dst);
            }
        };
        if parallel {
            join(true, || held(h0, even), || held(h1, odd));
        } else {
            even.append(&mut odd);
            held(h0, even);
        }
    }

    /// The held columns' values that the last [`CnnUpdate::infer`] of `n` observations read, as
    /// [`CnnUpdate::held_outputs`] gives them (`n * held_len` values into `out`), so that acting can hand
    /// them to the update; false, and `out` untouched, where that pass ran its two halves (more observations
    /// than a half takes).
    pub(crate) fn inferred_held(&mut self, n: usize, out: &mut [f32]) -> bool {
        if self.dims.held_len() == 0 || n > self.halves[0].values.len() {
            return false;
        }
        self.halves[0].held_values(&self.dims, n, out);
        true
    }

    /// A fingerprint of the held columns' parameters in `p` (every value, bit for bit): what their values
    /// ([`CnnUpdate::held_outputs`], [`CnnUpdate::inferred_held`]) are valid for.
    pub(crate) fn held_fingerprint(&self, p: &[&[f32]]) -> u64 {
        let columns = per_column(&self.dims, p);
        fingerprint(columns[..self.dims.columns - 1].iter().flat_map(|c| c.iter().copied()))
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
                Some(&(_, layout)) => layout.undo(&h0.grads[i], dst),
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

    /// conv1 over each chunk's cells (its weight in rows of cells) against the sums over its patches, on an
    /// image whose sides are no multiple of the stride (pixels past the grid of cells) and on one whose are;
    /// and the weight's layout undone gives it back.
    #[test]
    fn conv1_on_cells_equals_the_sums_over_the_patches() {
        for (shape, n) in [([3usize, 45, 50], 11usize), ([4, 44, 52], 9)] {
            let d = CnnDims::composed(&shape, 3, 1, Composition::Progressive).unwrap();
            let mut rng = Rng::new(4);
            let obs: Vec<u8> = (0..n * d.obs_len()).map(|_| rng.below(256) as u8).collect();
            let ((f1, k1, s1), k) = (NATURE_CONVS[0], d.patch(0));
            let w: Vec<f32> = (0..f1 * k).map(|_| rng.normal() as f32).collect();
            let mut patches = vec![0f32; n * d.positions(0) * k];
            crate::conv::im2col_chw_u8(&obs, n, shape[0], shape[1], shape[2], k1, s1, &mut patches);
            let layout = Permutation::Cells { f: f1, c: shape[0], s: s1 };
            let (mut in_cells, mut back) = (vec![0f32; w.len()], vec![0f32; w.len()]);
            layout.apply(&w, &mut in_cells);
            layout.undo(&in_cells, &mut back);
            assert_eq!(back, w, "the cells' layout undone");
            let mut cells = vec![0f32; (CONV1_CHUNK * d.cells() + d.cell_grid().1 + 1) * d.cell_len()];
            let mut t1 = vec![0f32; CONV1_CHUNK * d.cells() * f1];
            let ((oh, ow), gw) = (d.sizes[0], d.cell_grid().1);
            for chunk in conv1_chunks(n) {
                let got = conv1_on_cells(&d, &in_cells, &obs, chunk, &mut cells, &mut t1);
                for (frame, oy, ox) in (0..chunk.1).flat_map(|b| (0..oh).flat_map(move |oy| (0..ow).map(move |ox| (b, oy, ox)))) {
                    let patch = &patches[(((chunk.0 + frame) * oh + oy) * ow + ox) * k..][..k];
                    for (f, w) in w.chunks_exact(k).enumerate() {
                        let want: f32 = patch.iter().zip(w).map(|(x, w)| x * w).sum();
                        let got = got[(frame * d.cells() + oy * gw + ox) * f1 + f];
                        assert!((got - want).abs() < 1e-4 * (1.0 + want.abs()), "{shape:?} frame {} ({oy}, {ox}) filter {f}: {got} vs {want}", chunk.0 + frame);
                    }
                }
            }
        }
    }

    /// The written-out forward, loss gradient and backward against candle's autograd through its own
    /// `conv2d` ([`PolicyNet::forward_reference`]) on the same minibatch: logits, values, the loss's parts
    /// and every parameter's gradient; and two threads give the very same gradients as one.
    #[test]
    fn written_out_cnn_update_equals_candles_conv2d_autograd() {
        written_out_update_equals_autograd([4, 44, 52], 1, Composition::Progressive);
        // Sides no multiple of conv1's stride: pixels past its grid of cells, which no output reads.
        written_out_update_equals_autograd([4, 46, 54], 1, Composition::Progressive);
    }

    /// The same for progressive networks of three columns (the last training, the earlier ones held), with
    /// adapters into the heads and without, against candle's autograd through the patch path.
    #[test]
    fn written_out_progressive_cnn_update_equals_candles_autograd() {
        written_out_update_equals_autograd([4, 44, 52], 3, Composition::Progressive);
        written_out_update_equals_autograd([4, 44, 52], 3, Composition::ProgressiveTrunk);
    }

    /// The same for a CompoNet of three modules, and of its first module alone.
    #[test]
    fn written_out_componet_cnn_update_equals_candles_autograd() {
        written_out_update_equals_autograd([4, 44, 52], 3, Composition::CompoNet);
        written_out_update_equals_autograd([4, 44, 52], 1, Composition::CompoNet);
    }

    fn written_out_update_equals_autograd(shape: [usize; 3], columns: usize, composition: Composition) {
        let dev = Device::Cpu;
        // A non-square image, an odd minibatch (halves of 11 and 10, each more than one chunk of conv1's
        // frames) and 5 actions: a mixed-up size shows. Then a minibatch of one through the same buffers (its
        // second half empty: no gradient of the first may be left in it).
        let a = 5usize;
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
            // The held columns' outputs made once for the rollout, as the optimiser does.
            let held = (dims.held_len() > 0).then(|| {
                let mut held = vec![0f32; n * dims.held_len()];
                cnn.held_outputs(&p, &obs, n, &mut held, false);
                let mut on_two = vec![0f32; held.len()];
                cnn.held_outputs(&p, &obs, n, &mut on_two, true);
                assert_eq!(held, on_two, "two threads change the held columns' outputs");
                held
            });
            let mut grads_by_threads = Vec::new();
            for (parallel, held) in [(false, None), (true, None), (false, held.as_deref())] {
                cnn.forward(&p, &obs, n, parallel, held);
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
            if held.is_some() {
                for (i, (got, want)) in grads_by_threads[2].iter().zip(&grads_by_threads[0]).enumerate() {
                    close(got, want, 1e-5, &format!("gradient {i} over the held columns' outputs made beforehand"));
                }
            }
            assert_eq!(grads_by_threads[0].len(), vars.len(), "a gradient for each trained parameter");
            for ((name, _), (var, got)) in net.parameter_shapes().iter().zip(vars.iter().zip(&grads_by_threads[0])) {
                let want: Vec<f32> = store.get(var.as_tensor()).unwrap().flatten_all().unwrap().to_vec1().unwrap();
                close(got, &want, 1e-4, name);
            }
        }
    }
}
