//! Convolutions as matrix products over image patches, for PPO's Nature CNN: the patches of byte images
//! (the first layer's, which needs no gradient) and of NHWC activations, their adjoint, candle ops with
//! the backward each needs and no more, and the Nature CNN's shapes. The written-out update
//! (`crate::ppo::grad`) and candle's path through [`crate::ppo::PolicyNet`] share them.

use candle_core::{bail, CpuStorage, CustomOp1, Device, Layout, Result, Shape, Tensor};
use multiversion::multiversion;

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

/// Patches of `n` CHW byte images divided by 255: rows `(b, oy, ox)`, columns `c * k * k + ky * k + kx`
/// (the order of a `(F, C, k, k)` weight flattened). Allocation-free.
#[allow(clippy::too_many_arguments)]
pub fn im2col_chw_u8(obs: &[u8], n: usize, c: usize, h: usize, w: usize, k: usize, s: usize, out: &mut [f32]) {
    im2col_chw(obs, (n, c, h, w), k, s, out, bytes_to_unit)
}

/// `n` CHW byte images divided by 255 as cells of `s x s` pixels (space-to-depth), for a convolution whose
/// kernel is two cells wide (`2s`, stride `s`): cell `(Y, X)` of a `(gh, gw)` grid holds the pixels
/// `(c, Y*s + ry, X*s + rx)` in `(c, ry, rx)` order, into `out (n * gh * gw, c * s * s)`; pixels past the grid
/// are left out. An output position's patch is then the cells `(oy + qy, ox + qx)` for `qy, qx` in `0..2`,
/// each row of two of them one run of `out`: the patches are rows of `out` read at a stride of one cell, never
/// made (`crate::ppo::grad`'s conv1). Allocation-free.
#[multiversion(targets = "simd")]
pub(crate) fn space_to_depth_u8(obs: &[u8], (n, c, h, w): (usize, usize, usize, usize), s: usize, (gh, gw): (usize, usize), out: &mut [f32]) {
    let cl = c * s * s;
    assert_eq!(obs.len(), n * c * h * w, "space to depth: image values");
    assert!(gh * s <= h && gw * s <= w, "space to depth: a {gh}x{gw} grid of {s}x{s} cells past a {h}x{w} image");
    assert!(out.len() >= n * gh * gw * cl, "space to depth: output length");
    // Each image row converted 16 values at a time (vectorised) where the cells are 4 wide, then cut into its
    // cells' runs; the rest a cell at a time.
    const V: usize = 16;
    let mut unit = [0f32; V];
    for (b, ch) in (0..n).flat_map(|b| (0..c).map(move |ch| (b, ch))) {
        for y in 0..gh * s {
            let src = &obs[((b * c + ch) * h + y) * w..][..gw * s];
            let out = &mut out[((b * gh + y / s) * gw * c + ch) * s * s + y % s * s..];
            let mut x = 0;
            if s == 4 {
                for run in src.chunks_exact(V) {
                    for (u, &v) in unit.iter_mut().zip(run) {
                        *u = v as f32 / 255.0;
                    }
                    for (q, cell) in unit.chunks_exact(4).enumerate() {
                        out[(x + q) * cl..][..4].copy_from_slice(cell);
                    }
                    x += V / 4;
                }
            }
            for run in src[x * s..].chunks_exact(s) {
                bytes_to_unit(run, &mut out[x * cl..][..s]);
                x += 1;
            }
        }
    }
}

/// The patches of CHW images, each kernel row of `k` values written by `row(src, dst)`.
#[multiversion(targets = "simd")]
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

/// `dst = src / 255`; the Nature CNN's 8-wide kernel rows and 4-wide cell rows as fixed-size arrays (unrolled
/// and vectorised).
#[inline(always)]
pub(crate) fn bytes_to_unit(src: &[u8], dst: &mut [f32]) {
    #[inline(always)]
    fn fixed<const N: usize>(src: &[u8; N], dst: &mut [f32; N]) {
        for j in 0..N {
            dst[j] = src[j] as f32 / 255.0;
        }
    }
    if let (Ok(src), Ok(dst)) = (<&[u8; 8]>::try_from(src), <&mut [f32; 8]>::try_from(&mut *dst)) {
        return fixed(src, dst);
    }
    if let (Ok(src), Ok(dst)) = (<&[u8; 4]>::try_from(src), <&mut [f32; 4]>::try_from(&mut *dst)) {
        return fixed(src, dst);
    }
    for (d, &v) in dst.iter_mut().zip(src) {
        *d = v as f32 / 255.0;
    }
}

/// Patches of `n` NHWC images `src (n, H, W, C)` for a `k x k` kernel of stride `s` into `out (n * OH * OW,
/// k * k * C)`, columns in `(ky, kx, c)` order (each kernel row one contiguous copy). Allocation-free.
#[multiversion(targets = "simd")]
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
#[multiversion(targets = "simd")]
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
pub(crate) struct Im2ColNhwc {
    pub(crate) k: usize,
    pub(crate) s: usize,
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
pub(crate) struct ConstPatchesMatmul {
    pub(crate) patches: Tensor,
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
