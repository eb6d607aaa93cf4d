//! The few dense-algebra pieces the written-out backward passes share ([`crate::dqn::grad`] for DQN,
//! [`crate::sac::grad`] for SAC): a strided matrix view, one-thread `gemm` products into given buffers, the
//! elementwise loops around them, and a two-way join on scoped threads.
//!
//! The elementwise loops carry `#[multiversion(targets = "simd")]`: each is compiled for x86-64-v4 (AVX-512),
//! v3 (AVX2) and v2 beside the baseline (SSE2), and the best the machine has is chosen when it runs, as
//! `gemm` chooses its kernels; the crate itself is built for the baseline, so that one binary runs on every
//! x86-64. Each version gives the same bits: Rust never fuses a multiply and an add, and none of these loops
//! reorders a sum.

use multiversion::multiversion;

use candle_core::backend::BackendStorage;
use candle_core::{bail, CpuStorage, Layout, Result, Storage, StorageRef, Var};

/// Read locks on variables' storages, held while a written-out pass reads the parameters as slices (drop them
/// before an optimiser writes the parameters).
pub(crate) struct VarsRead<'a> {
    guards: Vec<(StorageRef<'a>, &'a Layout)>,
}

impl<'a> VarsRead<'a> {
    pub(crate) fn of(vars: impl IntoIterator<Item = &'a Var>) -> Self {
        VarsRead { guards: vars.into_iter().map(|v| v.as_tensor().storage_and_layout()).collect() }
    }

    /// How many variables it reads.
    pub(crate) fn len(&self) -> usize {
        self.guards.len()
    }

    /// The contiguous `f32` values of the `i`-th variable.
    pub(crate) fn slice(&self, i: usize) -> Result<&[f32]> {
        let (storage, layout) = &self.guards[i];
        let Storage::Cpu(cpu) = &**storage else { bail!("parameter {i} is not on the CPU") };
        cpu_f32(cpu, layout)
    }
}

/// The contiguous `f32` values a CPU storage holds under `layout`.
pub(crate) fn cpu_f32<'s>(storage: &'s CpuStorage, layout: &Layout) -> Result<&'s [f32]> {
    let CpuStorage::F32(data) = storage else { bail!("expected f32 values, got {:?}", storage.dtype()) };
    let Some((start, end)) = layout.contiguous_offsets() else { bail!("expected contiguous values") };
    Ok(&data[start..end])
}

/// [`cpu_f32`], writable (for in-place ops).
pub(crate) fn cpu_f32_mut<'s>(storage: &'s mut CpuStorage, layout: &Layout) -> Result<&'s mut [f32]> {
    let dtype = storage.dtype();
    let CpuStorage::F32(data) = storage else { bail!("expected f32 values, got {dtype:?}") };
    let Some((start, end)) = layout.contiguous_offsets() else { bail!("expected contiguous values") };
    Ok(&mut data[start..end])
}

/// A matrix view of a slice: `rows x cols` with element `(i, j)` at `i * rs + j * cs`.
pub(crate) struct View<'a, T = f32> {
    data: &'a [T],
    rows: usize,
    cols: usize,
    rs: usize,
    cs: usize,
}

impl<T> Clone for View<'_, T> {
    fn clone(&self) -> Self {
        *self
    }
}

impl<T> Copy for View<'_, T> {}

impl<'a, T> View<'a, T> {
    /// The first `rows * cols` values of `data`, row-major.
    pub(crate) fn rows(data: &'a [T], rows: usize, cols: usize) -> Self {
        assert!(data.len() >= rows * cols, "matrix view: {} values for {rows}x{cols}", data.len());
        View { data, rows, cols, rs: cols, cs: 1 }
    }

    /// `rows x cols` from the start of `data`, row `i` from `i * rs` on: rows may overlap (`rs < cols`), as
    /// a convolution's patches do in its input.
    pub(crate) fn strided(data: &'a [T], rows: usize, cols: usize, rs: usize) -> Self {
        assert!(rows == 0 || cols == 0 || data.len() >= (rows - 1) * rs + cols, "matrix view: {} values for {rows}x{cols} at a row stride of {rs}", data.len());
        View { data, rows, cols, rs, cs: 1 }
    }

    /// The transpose (no copy).
    pub(crate) fn t(self) -> Self {
        View { data: self.data, rows: self.cols, cols: self.rows, rs: self.cs, cs: self.rs }
    }
}

/// `dst (m x n, row-major) = a (m x k) . b (k x n)`, or `dst += ...` when `accumulate`. One thread; `f32`
/// for the learners, `f64` for [`orthonormalise`].
pub(crate) fn matmul<T: Copy + From<f32> + 'static>(dst: &mut [T], a: View<'_, T>, b: View<'_, T>, accumulate: bool) {
    let (m, k, n) = (a.rows, a.cols, b.cols);
    assert_eq!(b.rows, k, "matmul: inner dimensions {k} and {}", b.rows);
    assert!(dst.len() >= m * n, "matmul: destination of {} values for {m}x{n}", dst.len());
    if m == 0 || n == 0 {
        return;
    }
    if k == 0 {
        if !accumulate {
            dst[..m * n].fill(T::from(0.0));
        }
        return;
    }
    for v in [&a, &b] {
        assert!((v.rows - 1) * v.rs + (v.cols - 1) * v.cs < v.data.len(), "matmul: view past its slice");
    }
    // SAFETY: the asserts above keep every element the strides address inside its slice; `dst` is a unique
    // borrow that does not alias the shared `a` and `b`.
    unsafe {
        gemm::gemm(
            m,
            n,
            k,
            dst.as_mut_ptr(),
            1,
            n as isize,
            accumulate,
            a.data.as_ptr(),
            a.cs as isize,
            a.rs as isize,
            b.data.as_ptr(),
            b.cs as isize,
            b.rs as isize,
            T::from(1.0),
            T::from(1.0),
            false,
            false,
            false,
            gemm::Parallelism::None,
        )
    }
}

/// `dst (n, outputs) = x (n, inputs) W^T`, or `dst += ...` when `accumulate`, for a weight `w` stored
/// `(outputs, inputs)` as PyTorch stores it. On a few rows (acting on the environments' observations) it runs
/// as `dst^T = W x^T`, so that `gemm` reads the weight as it lies: `x W^T` would copy all of it into its packed
/// layout at every call.
pub(crate) fn matmul_wt(dst: &mut [f32], x: View<'_, f32>, w: View<'_, f32>, accumulate: bool) {
    const FEW: usize = 4096;
    let (n, outputs) = (x.rows, w.rows);
    if !(2..16).contains(&n) || n * outputs > FEW {
        return matmul(dst, x, w.t(), accumulate);
    }
    let mut t = [0f32; FEW];
    matmul(&mut t, w, x.t(), false);
    for (i, row) in dst[..n * outputs].chunks_exact_mut(outputs).enumerate() {
        for (o, d) in row.iter_mut().enumerate() {
            *d = if accumulate { *d + t[o * n + i] } else { t[o * n + i] };
        }
    }
}

/// Orthonormalises, in order, the `n` vectors of length `len` stored one after another in `a` (the rows of an
/// `(n, len)` matrix, `n <= len`), as Gram-Schmidt does: each vector loses its components along those before
/// it and is normalised, so the result is the Q factor (R's diagonal positive) of the matrix whose columns
/// they are. Done as block classical Gram-Schmidt run twice against the blocks before (two `gemm` products a
/// pass) and modified Gram-Schmidt run twice within each block (BCGS2): the scalar column-by-column loop took
/// a second for the Nature CNN's 512x3136 weight. Panics on a (numerically) dependent vector.
pub(crate) fn orthonormalise(a: &mut [f64], n: usize, len: usize) {
    const BLOCK: usize = 32;
    assert!(n <= len && a.len() >= n * len, "orthonormalise: {n} vectors of {len} in {} values", a.len());
    let mut r = vec![0f64; BLOCK * n];
    for j0 in (0..n).step_by(BLOCK) {
        let b = BLOCK.min(n - j0);
        let (done, rest) = a.split_at_mut(j0 * len);
        let block = &mut rest[..b * len];
        if j0 > 0 {
            for _pass in 0..2 {
                // R (b, j0) = V Q^T, then V -= R Q.
                matmul(&mut r, View::rows(block, b, len), View::rows(done, j0, len).t(), false);
                r[..b * j0].iter_mut().for_each(|x| *x = -*x);
                matmul(block, View::rows(&r, b, j0), View::rows(done, j0, len), true);
            }
        }
        for j in 0..b {
            let (before, rest) = block.split_at_mut(j * len);
            let v = &mut rest[..len];
            for _pass in 0..2 {
                for q in before.chunks_exact(len) {
                    let d = dot(q, v);
                    v.iter_mut().zip(q).for_each(|(y, x)| *y -= d * x);
                }
            }
            let norm = dot(v, v).sqrt();
            assert!(norm > 1e-12, "orthonormalise: vector {} depends on those before it", j0 + j);
            v.iter_mut().for_each(|x| *x /= norm);
        }
    }
}

/// `x . y` with eight partial sums (so that it vectorises; a single running sum cannot be reordered).
fn dot(x: &[f64], y: &[f64]) -> f64 {
    let (xs, ys) = (x.chunks_exact(8), y.chunks_exact(8));
    let tail: f64 = xs.remainder().iter().zip(ys.remainder()).map(|(a, b)| a * b).sum();
    let mut acc = [0f64; 8];
    for (a, b) in xs.zip(ys) {
        for k in 0..8 {
            acc[k] += a[k] * b[k];
        }
    }
    acc.iter().sum::<f64>() + tail
}

/// Runs `a` and `b`, side by side on a scoped thread when `parallel` (they are then joined before returning;
/// a panic in either is resumed here). Blocking, not spinning: two updates oversubscribing two cores only
/// take turns.
pub(crate) fn join(parallel: bool, a: impl FnOnce() + Send, b: impl FnOnce()) {
    if parallel {
        std::thread::scope(|s| {
            let handle = s.spawn(a);
            b();
            if let Err(panic) = handle.join() {
                std::panic::resume_unwind(panic);
            }
        });
    } else {
        a();
        b();
    }
}

/// `dst (cols, rows) = map(src (rows, cols))^T`, both row-major, through 8x8 tiles (whole runs read and written
/// where a plain loop would stride one of the two by a row per element).
#[multiversion(targets = "simd")]
pub(crate) fn transpose_map(src: &[f32], rows: usize, cols: usize, dst: &mut [f32], map: impl Fn(f32) -> f32) {
    const T: usize = 8;
    assert!(src.len() >= rows * cols && dst.len() >= rows * cols, "transpose: {rows}x{cols} past a slice");
    let (whole_rows, whole_cols) = (rows / T * T, cols / T * T);
    for i0 in (0..whole_rows).step_by(T) {
        for j0 in (0..whole_cols).step_by(T) {
            let mut tile = [[0f32; T]; T];
            for (di, row) in tile.iter_mut().enumerate() {
                row.copy_from_slice(&src[(i0 + di) * cols + j0..][..T]);
            }
            for dj in 0..T {
                let out = &mut dst[(j0 + dj) * rows + i0..][..T];
                for (di, o) in out.iter_mut().enumerate() {
                    *o = map(tile[di][dj]);
                }
            }
        }
    }
    // The edges the tiles leave: the last columns of the tiled rows, then the last rows.
    for i in 0..rows {
        for j in if i < whole_rows { whole_cols..cols } else { 0..cols } {
            dst[j * rows + i] = map(src[i * cols + j]);
        }
    }
}

#[multiversion(targets = "simd")]
pub(crate) fn column_sums(m: &[f32], rows: usize, cols: usize, out: &mut [f32]) {
    out.fill(0.0);
    for row in m[..rows * cols].chunks_exact(cols) {
        for (o, &x) in out.iter_mut().zip(row) {
            *o += x;
        }
    }
}

/// `a . b` summed in 16 lanes, then the lanes and the tail in order: one running sum would not vectorise
/// (Rust keeps a sum's order), this does, in the same order in every version.
#[multiversion(targets = "simd")]
pub(crate) fn dot_product(a: &[f32], b: &[f32]) -> f32 {
    const LANES: usize = 16;
    let n = a.len().min(b.len());
    let (mut lanes, split) = ([0f32; LANES], n - n % LANES);
    for (x, y) in a[..split].chunks_exact(LANES).zip(b[..split].chunks_exact(LANES)) {
        for l in 0..LANES {
            lanes[l] += x[l] * y[l];
        }
    }
    let tail: f32 = a[split..n].iter().zip(&b[split..n]).map(|(x, y)| x * y).sum();
    lanes.iter().sum::<f32>() + tail
}

/// A fingerprint of the values of `slices` (every value bit for bit, and each slice's length): what a cache
/// of outputs made from them is valid for. FNV-1a in four interleaved lanes (one multiply chain would be
/// latency-bound), then folded.
pub(crate) fn fingerprint<'a>(slices: impl IntoIterator<Item = &'a [f32]>) -> u64 {
    let mut lanes = [0xcbf2_9ce4_8422_2325u64; 4];
    let mut mix = |lane: usize, v: f32| lanes[lane] = (lanes[lane] ^ u64::from(v.to_bits())).wrapping_mul(0x0000_0100_0000_01b3);
    for values in slices {
        let mut quads = values.chunks_exact(4);
        for q in &mut quads {
            (0..4).for_each(|lane| mix(lane, q[lane]));
        }
        quads.remainder().iter().for_each(|&v| mix(0, v));
        (0..4).for_each(|lane| mix(lane, f32::from_bits(values.len() as u32)));
    }
    lanes.iter().fold(0u64, |h, &l| (h ^ l).wrapping_mul(0x0000_0100_0000_01b3))
}

/// Grows a buffer kept between passes to at least `len` values (never shrinks it: a batch may be smaller).
pub(crate) fn grow(v: &mut Vec<f32>, len: usize) {
    if v.len() < len {
        v.resize(len, 0.0);
    }
}

/// Zeroes the gradient where the ReLU's output was 0.
#[multiversion(targets = "simd")]
pub(crate) fn relu_mask(grad: &mut [f32], out: &[f32]) {
    // A select, not a conditional store, so that it vectorises.
    for (g, &y) in grad.iter_mut().zip(out) {
        *g = if y > 0.0 { *g } else { 0.0 };
    }
}

/// `y = max(y, 0)`.
#[multiversion(targets = "simd")]
pub(crate) fn relu(y: &mut [f32]) {
    y.iter_mut().for_each(|v| *v = v.max(0.0));
}

/// `y += b` row by row (rows of `b.len()` values), then the ReLU when `relu`.
#[multiversion(targets = "simd")]
pub(crate) fn add_bias_in_place(y: &mut [f32], b: &[f32], relu: bool) {
    for row in y.chunks_exact_mut(b.len()) {
        for (v, &b) in row.iter_mut().zip(b) {
            *v = if relu { (*v + b).max(0.0) } else { *v + b };
        }
    }
}

/// Two update threads where the machine has two cores or more (no update's result depends on it), unless
/// `FAME_UPDATE_THREADS` says 1 or 2 (`fame sweep` sets it per cell). Any other value is said once on
/// stderr and the default taken.
pub(crate) fn default_update_threads() -> usize {
    let default = || std::thread::available_parallelism().map_or(1, |n| n.get().min(2));
    match std::env::var("FAME_UPDATE_THREADS") {
        Err(_) => default(),
        Ok(v) => match v.trim().parse::<usize>() {
            Ok(n @ (1 | 2)) => n,
            _ => {
                static SAID: std::sync::Once = std::sync::Once::new();
                SAID.call_once(|| eprintln!("warning: FAME_UPDATE_THREADS={v:?} is not 1 or 2; using {} update threads", default()));
                default()
            }
        },
    }
}

/// A dense layer's parameters as slices: the weight `(outputs, inputs)` row-major (PyTorch's layout) and the bias.
#[derive(Clone, Copy)]
pub(crate) struct Dense<'a> {
    pub w: &'a [f32],
    pub b: &'a [f32],
    pub inputs: usize,
    pub outputs: usize,
}

impl Dense<'_> {
    /// `y (n, outputs) = x (n, inputs) W^T + b`, then the ReLU when `relu`.
    pub(crate) fn forward(&self, x: &[f32], n: usize, y: &mut [f32], relu: bool) {
        matmul_wt(y, View::rows(x, n, self.inputs), View::rows(self.w, self.outputs, self.inputs), false);
        add_bias_in_place(&mut y[..n * self.outputs], self.b, relu);
    }

    /// The parameter gradients from `dy = dL/dy (n, outputs)` and the layer's input `x`: `dW = dy^T x`,
    /// `db` the column sums of `dy`.
    pub(crate) fn param_grads(&self, x: &[f32], n: usize, dy: &[f32], dw: &mut [f32], db: &mut [f32]) {
        matmul(dw, View::rows(dy, n, self.outputs).t(), View::rows(x, n, self.inputs), false);
        column_sums(dy, n, self.outputs, db);
    }

    /// The input gradient `dx = dy W (n, inputs)`, added to `dx` when `accumulate`.
    pub(crate) fn input_grad(&self, n: usize, dy: &[f32], dx: &mut [f32], accumulate: bool) {
        matmul(dx, View::rows(dy, n, self.outputs), View::rows(self.w, self.outputs, self.inputs), accumulate);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Both ways of a dense layer's forward pass (the weight read as it lies for a few rows, packed by
    /// `gemm` for more) against the sums written out, with the bias and the ReLU, and `matmul_wt`'s
    /// accumulation.
    #[test]
    fn dense_forward_equals_the_sums_for_few_rows_and_many() {
        let mut rng = crate::rng::Rng::new(9);
        let (inputs, outputs) = (37, 29);
        let w: Vec<f32> = (0..outputs * inputs).map(|_| rng.uniform() as f32 - 0.5).collect();
        let b: Vec<f32> = (0..outputs).map(|_| rng.uniform() as f32 - 0.5).collect();
        let layer = Dense { w: &w, b: &b, inputs, outputs };
        for n in [1, 2, 8, 15, 16, 40] {
            let x: Vec<f32> = (0..n * inputs).map(|_| rng.uniform() as f32 - 0.5).collect();
            for relu in [false, true] {
                let mut y = vec![f32::NAN; n * outputs];
                layer.forward(&x, n, &mut y, relu);
                for i in 0..n {
                    for o in 0..outputs {
                        let sum = b[o] + (0..inputs).map(|k| x[i * inputs + k] * w[o * inputs + k]).sum::<f32>();
                        let want = if relu { sum.max(0.0) } else { sum };
                        assert!((y[i * outputs + o] - want).abs() <= 1e-5, "n {n}, relu {relu}, y[{i}, {o}] = {} vs {want}", y[i * outputs + o]);
                    }
                }
            }
            // `matmul_wt` adding to what is there, as the adapters' products do.
            let mut y = vec![1.0f32; n * outputs];
            matmul_wt(&mut y, View::rows(&x, n, inputs), View::rows(&w, outputs, inputs), true);
            for i in 0..n {
                for o in 0..outputs {
                    let want = 1.0 + (0..inputs).map(|k| x[i * inputs + k] * w[o * inputs + k]).sum::<f32>();
                    assert!((y[i * outputs + o] - want).abs() <= 1e-5, "n {n}, accumulated y[{i}, {o}] = {} vs {want}", y[i * outputs + o]);
                }
            }
        }
    }

    #[test]
    fn transpose_map_covers_tiles_and_edges() {
        for (rows, cols) in [(8, 8), (16, 24), (13, 9), (3, 20), (64, 64), (1, 1)] {
            let src: Vec<f32> = (0..rows * cols).map(|i| i as f32).collect();
            let mut dst = vec![f32::NAN; rows * cols];
            transpose_map(&src, rows, cols, &mut dst, |v| 2.0 * v);
            for i in 0..rows {
                for j in 0..cols {
                    assert_eq!(dst[j * rows + i], 2.0 * src[i * cols + j], "{rows}x{cols} at ({i}, {j})");
                }
            }
        }
    }

    #[test]
    fn orthonormalise_gives_gram_schmidts_vectors() {
        // Against plain modified Gram-Schmidt, vector by vector: 70 vectors are two blocks and a part-block.
        let (n, len) = (70, 90);
        let mut rng = crate::rng::Rng::new(5);
        let a: Vec<f64> = (0..n * len).map(|_| rng.normal()).collect();
        let mut want = a.clone();
        for j in 0..n {
            let (before, rest) = want.split_at_mut(j * len);
            let v = &mut rest[..len];
            for q in before.chunks_exact(len) {
                let d: f64 = q.iter().zip(v.iter()).map(|(x, y)| x * y).sum();
                v.iter_mut().zip(q).for_each(|(y, x)| *y -= d * x);
            }
            let norm = v.iter().map(|x| x * x).sum::<f64>().sqrt();
            v.iter_mut().for_each(|x| *x /= norm);
        }
        let mut got = a;
        orthonormalise(&mut got, n, len);
        let err = got.iter().zip(&want).fold(0f64, |m, (g, w)| m.max((g - w).abs()));
        assert!(err < 1e-10, "largest difference from modified Gram-Schmidt: {err}");
    }

    #[test]
    fn matmul_views_transpose_and_accumulate() {
        // a = [[1, 2, 3], [4, 5, 6]], b = a^T: a a^T = [[14, 32], [32, 77]].
        let a = [1.0f32, 2.0, 3.0, 4.0, 5.0, 6.0];
        let mut dst = [1.0f32; 4];
        matmul(&mut dst, View::rows(&a, 2, 3), View::rows(&a, 2, 3).t(), false);
        assert_eq!(dst, [14.0, 32.0, 32.0, 77.0]);
        matmul(&mut dst, View::rows(&a, 2, 3), View::rows(&a, 2, 3).t(), true);
        assert_eq!(dst, [28.0, 64.0, 64.0, 154.0]);
        // a^T a (3x3), first row [17, 22, 27].
        let mut dst = [0.0f32; 9];
        matmul(&mut dst, View::rows(&a, 2, 3).t(), View::rows(&a, 2, 3), false);
        assert_eq!(dst[..3], [17.0, 22.0, 27.0]);
    }
}
