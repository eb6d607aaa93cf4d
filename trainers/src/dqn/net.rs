//! The MinAtar Q-networks: one 3x3 convolution (stride 1, no padding) with ReLU, a flattened hidden
//! layer with ReLU, and a linear head with one output per action.
//!
//! Parameters are kept in PyTorch's layout (convolution weight `(F, C, 3, 3)`, linear weights
//! `(out, in)`, the hidden layer's input in the NCHW flatten order `f * P + p`), so checkpoints read like
//! those of the reference PyTorch network. The forward pass does the convolution as one matrix product
//! over image patches (`im2col`) built straight from the observation bytes: the inputs never need a
//! gradient, so this avoids candle's convolution kernels and their backward pass, and it is checked
//! against candle's own `conv2d` on the NCHW float tensor (`tests` below).

use candle_core::{bail, CpuStorage, CustomOp1, DType, Device, Layout, Result, Shape, Tensor, Var};

use crate::params::{load_params, NamedParam};
use crate::rng::Rng;

/// Shape of a MinAtar Q-network.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct QNetConfig {
    /// Observation height, width and channels (HWC, as the environment gives it).
    pub height: usize,
    pub width: usize,
    pub channels: usize,
    /// Output channels of the 3x3 convolution.
    pub conv_channels: usize,
    /// Width of the hidden linear layer.
    pub hidden: usize,
    /// Number of actions (outputs).
    pub actions: usize,
}

impl QNetConfig {
    /// The FAME paper's network: Conv2d(C->32, 3x3, stride 1), ReLU, flatten (8*8*32 = 2048 on 10x10),
    /// Linear(2048->256), ReLU, Linear(256->A).
    pub fn paper(height: usize, width: usize, channels: usize, actions: usize) -> Self {
        QNetConfig { height, width, channels, conv_channels: 32, hidden: 256, actions }
    }

    /// The original MinAtar DQN network (Young & Tian 2019): 16 channels, 128 hidden units.
    pub fn minatar(height: usize, width: usize, channels: usize, actions: usize) -> Self {
        QNetConfig { height, width, channels, conv_channels: 16, hidden: 128, actions }
    }

    /// Output positions of the convolution, `(H - 2) * (W - 2)`.
    pub fn positions(&self) -> usize {
        (self.height - 2) * (self.width - 2)
    }

    /// Values of one patch, `C * 3 * 3`.
    pub fn patch_len(&self) -> usize {
        self.channels * 9
    }

    /// Bytes of one observation, `H * W * C`.
    pub fn obs_len(&self) -> usize {
        self.height * self.width * self.channels
    }

    /// Flattened width after the convolution, `F * P`.
    pub fn flat(&self) -> usize {
        self.conv_channels * self.positions()
    }

    /// Names and shapes of the parameters, in the order of [`QNet::named_parameters`].
    pub fn parameter_shapes(&self) -> Vec<(&'static str, Vec<usize>)> {
        vec![
            ("conv.weight", vec![self.conv_channels, self.channels, 3, 3]),
            ("conv.bias", vec![self.conv_channels]),
            ("fc.weight", vec![self.hidden, self.flat()]),
            ("fc.bias", vec![self.hidden]),
            ("head.weight", vec![self.actions, self.hidden]),
            ("head.bias", vec![self.actions]),
        ]
    }
}

/// Writes the im2col patches of `n` HWC observations (`obs.len() == n * H * W * C`, values used as
/// they are: 0/1 bytes become 0.0/1.0) into `out` (`n * P` rows of `9 * C` values in the observation's own
/// order, `ky * 3 * C + kx * C + c`: a patch is three runs of `3 * C` contiguous bytes; the convolution
/// weight `(F, C, 3, 3)` is read in this order through [`conv_weight_hwc`]). Allocation-free.
pub fn im2col_hwc(cfg: &QNetConfig, obs: &[u8], n: usize, out: &mut [f32]) {
    let (h, w, c) = (cfg.height, cfg.width, cfg.channels);
    let (oh, ow) = (h - 2, w - 2);
    let obs_len = cfg.obs_len();
    let (row, run) = (cfg.patch_len(), 3 * c);
    assert_eq!(obs.len(), n * obs_len, "im2col: observation bytes");
    assert_eq!(out.len(), n * oh * ow * row, "im2col: output length");
    for (o, patches) in obs.chunks_exact(obs_len).zip(out.chunks_exact_mut(oh * ow * row)) {
        for (pos, r) in patches.chunks_exact_mut(row).enumerate() {
            let (oy, ox) = (pos / ow, pos % ow);
            for (ky, dst) in r.chunks_exact_mut(run).enumerate() {
                let src = &o[((oy + ky) * w + ox) * c..][..run];
                dst.iter_mut().zip(src).for_each(|(d, &s)| *d = f32::from(s));
            }
        }
    }
}

/// The convolution weight `(F, C, 3, 3)` (PyTorch's layout, the checkpoints') as `(F, 3, 3, C)`, the column
/// order of [`im2col_hwc`]'s patches; with `inverse`, a weight (or its gradient) in patch order back.
pub fn conv_weight_hwc(cfg: &QNetConfig, w: &[f32], out: &mut [f32], inverse: bool) {
    let c = cfg.channels;
    assert!(w.len() == cfg.conv_channels * c * 9 && out.len() == w.len(), "conv weight: {} values", w.len());
    for (src, dst) in w.chunks_exact(9 * c).zip(out.chunks_exact_mut(9 * c)) {
        for ch in 0..c {
            for k in 0..9 {
                let (chw, hwc) = (ch * 9 + k, k * c + ch);
                if inverse {
                    dst[chw] = src[hwc];
                } else {
                    dst[hwc] = src[chw];
                }
            }
        }
    }
}

/// HWC bytes of `n` observations to the NCHW float tensor `(n, C, H, W)` a convolution takes.
pub fn obs_to_nchw(cfg: &QNetConfig, obs: &[u8], n: usize, device: &Device) -> Result<Tensor> {
    let hwc = Tensor::from_slice(obs, (n, cfg.height, cfg.width, cfg.channels), device)?;
    hwc.to_dtype(DType::F32)?.permute((0, 3, 1, 2))?.contiguous()
}

/// `(B, X, Y) -> (B, Y, X)` into a new contiguous `f32` tensor; its gradient is the same swap. candle's
/// `transpose(1, 2)?.contiguous()` computes the same values, but its backward sums the transposed gradient
/// into the gradient store element by element over strided memory (measured ~1 ms of a paper-network
/// update for the 64x2048 activation); this one hands back a contiguous gradient.
struct SwapLast2;

impl CustomOp1 for SwapLast2 {
    fn name(&self) -> &'static str {
        "fame-swap-last-2"
    }

    fn cpu_fwd(&self, storage: &CpuStorage, layout: &Layout) -> Result<(CpuStorage, Shape)> {
        let (b, x, y) = layout.shape().dims3()?;
        let CpuStorage::F32(data) = storage else { bail!("fame-swap-last-2: f32 only") };
        let Some((o0, o1)) = layout.contiguous_offsets() else { bail!("fame-swap-last-2: contiguous input only") };
        let src = &data[o0..o1];
        let mut out = vec![0f32; b * x * y];
        for (s, d) in src.chunks_exact(x * y).zip(out.chunks_exact_mut(x * y)) {
            for i in 0..x {
                let row = &s[i * y..(i + 1) * y];
                for (j, &v) in row.iter().enumerate() {
                    d[j * x + i] = v;
                }
            }
        }
        Ok((CpuStorage::F32(out), Shape::from((b, y, x))))
    }

    fn bwd(&self, _arg: &Tensor, _res: &Tensor, grad_res: &Tensor) -> Result<Option<Tensor>> {
        Ok(Some(grad_res.contiguous()?.apply_op1(SwapLast2)?))
    }
}

/// A Q-network whose parameters are candle variables.
#[derive(Debug)]
pub struct QNet {
    cfg: QNetConfig,
    vars: Vec<Var>, // in the order of QNetConfig::parameter_shapes
}

impl QNet {
    /// A fresh network: weights Kaiming-normal (fan-in, ReLU gain: std = sqrt(2 / fan_in), PyTorch's
    /// `kaiming_normal_` defaults), biases uniform in +-1/sqrt(fan_in) (PyTorch's default bias init).
    pub fn new(cfg: QNetConfig, rng: &mut Rng, device: &Device) -> Result<Self> {
        let mut vars = Vec::new();
        let shapes = cfg.parameter_shapes();
        for pair in shapes.chunks(2) {
            let (wshape, bshape) = (&pair[0].1, &pair[1].1);
            let fan_in: usize = wshape[1..].iter().product();
            let std = (2.0 / fan_in as f64).sqrt();
            let bound = 1.0 / (fan_in as f64).sqrt();
            let n: usize = wshape.iter().product();
            let w: Vec<f32> = (0..n).map(|_| (rng.normal() * std) as f32).collect();
            let b: Vec<f32> =
                (0..bshape[0]).map(|_| ((rng.uniform() * 2.0 - 1.0) * bound) as f32).collect();
            vars.push(Var::from_tensor(&Tensor::from_vec(w, wshape.as_slice(), device)?)?);
            vars.push(Var::from_tensor(&Tensor::from_vec(b, bshape.as_slice(), device)?)?);
        }
        Ok(QNet { cfg, vars })
    }

    pub fn config(&self) -> &QNetConfig {
        &self.cfg
    }

    /// The variables, for an optimiser.
    pub fn vars(&self) -> &[Var] {
        &self.vars
    }

    /// Q-values `(n, A)` from im2col patches `(n * P, C * 9)` (see [`im2col_hwc`]).
    pub fn forward_patches(&self, patches: &Tensor) -> Result<Tensor> {
        let cfg = &self.cfg;
        let rows = patches.dim(0)?;
        let n = rows / cfg.positions();
        let p = cfg.positions();
        let f = cfg.conv_channels;
        let (hid, a) = (cfg.hidden, cfg.actions);
        // Every layer runs transposed (features x batch): `conv^T = W_conv patches^T` (F, n*P), `h^T = W_fc
        // flat^T`, `q^T = W_head h^T`. Each weight is then a matmul's plain left operand, so its gradient
        // (`grad_out^T @ input`) comes out of candle's backward contiguous in the weight's own layout, and the
        // biases broadcast along rows. With `x W^T` the 2048x256 weight's gradient came back through a
        // transpose and was summed into the gradient store element by element over strided memory (~2.3 ms
        // of a 12 ms paper-network update).
        // (F, C, 3, 3) -> (F, 3, 3, C): the patches' column order (see `im2col_hwc`).
        let wconv = self.vars[0].as_tensor().permute((0, 2, 3, 1))?.contiguous()?.reshape((f, cfg.patch_len()))?;
        let conv_t = wconv
            .matmul(&patches.t()?)?
            .broadcast_add(&self.vars[1].as_tensor().reshape((f, 1))?)?
            .relu()?;
        // (F, n*P) -> (F, n, P) -> (F, P, n) -> (F*P, n): the transposed NCHW flatten (row f * P + p).
        let flat_t = conv_t.reshape((f, n, p))?.apply_op1(SwapLast2)?.reshape((f * p, n))?;
        let hidden_t = self.vars[2]
            .as_tensor()
            .matmul(&flat_t)?
            .broadcast_add(&self.vars[3].as_tensor().reshape((hid, 1))?)?
            .relu()?;
        let q_t = self.vars[4].as_tensor().matmul(&hidden_t)?.broadcast_add(&self.vars[5].as_tensor().reshape((a, 1))?)?;
        q_t.t()?.contiguous()
    }

    /// Q-values `(n, A)` from the NCHW float tensor `(n, C, H, W)`, through candle's `conv2d`; the
    /// reference path the im2col forward is checked against.
    pub fn forward_nchw(&self, x: &Tensor) -> Result<Tensor> {
        let n = x.dim(0)?;
        let conv = x.conv2d(self.vars[0].as_tensor(), 0, 1, 1, 1)?;
        let b = self.vars[1].as_tensor().reshape((1, self.cfg.conv_channels, 1, 1))?;
        let conv = conv.broadcast_add(&b)?.relu()?.reshape((n, self.cfg.flat()))?;
        let hidden =
            conv.matmul(&self.vars[2].as_tensor().t()?)?.broadcast_add(self.vars[3].as_tensor())?.relu()?;
        hidden.matmul(&self.vars[4].as_tensor().t()?)?.broadcast_add(self.vars[5].as_tensor())
    }

    /// Q-values `(n, A)` of `n` HWC byte observations, row-major, in chunks of at most 1,024 (so memory
    /// stays bounded for whole buffers).
    pub fn q_values(&self, obs: &[u8], n: usize) -> Result<Vec<f32>> {
        let cfg = &self.cfg;
        assert_eq!(obs.len(), n * cfg.obs_len(), "q_values: observation bytes");
        let mut out = Vec::with_capacity(n * cfg.actions);
        let mut patches = Vec::new();
        for start in (0..n).step_by(1024) {
            let m = (n - start).min(1024);
            patches.resize(m * cfg.positions() * cfg.patch_len(), 0.0);
            im2col_hwc(cfg, &obs[start * cfg.obs_len()..(start + m) * cfg.obs_len()], m, &mut patches);
            let t = Tensor::from_slice(&patches, (m * cfg.positions(), cfg.patch_len()), self.vars[0].device())?;
            out.extend(self.forward_patches(&t)?.flatten_all()?.to_vec1::<f32>()?);
        }
        Ok(out)
    }

    /// A network of shape `cfg` holding `params` (as [`QNet::named_parameters`] gives them).
    pub fn from_parameters(cfg: QNetConfig, params: &[NamedParam], device: &Device) -> std::result::Result<Self, String> {
        let net = QNet::new(cfg, &mut Rng::new(0), device).map_err(|e| e.to_string())?;
        net.load_named_parameters(params)?;
        Ok(net)
    }

    /// An independent copy: new variables holding this network's values.
    pub fn duplicate(&self) -> Result<QNet> {
        let copy = QNet::new(self.cfg, &mut Rng::new(0), self.vars[0].device())?;
        copy.copy_from(self)?;
        Ok(copy)
    }

    /// Copies every parameter of `other` into this network (same configuration).
    pub fn copy_from(&self, other: &QNet) -> Result<()> {
        assert_eq!(self.cfg, other.cfg, "copy_from: different network shapes");
        for (dst, src) in self.vars.iter().zip(other.vars.iter()) {
            dst.set(&src.as_tensor().copy()?)?;
        }
        Ok(())
    }

    /// The parameters as plain data, in the order of [`QNetConfig::parameter_shapes`].
    pub fn named_parameters(&self) -> Result<Vec<NamedParam>> {
        self.cfg
            .parameter_shapes()
            .into_iter()
            .zip(self.vars.iter())
            .map(|((name, shape), var)| {
                Ok(NamedParam { name: name.to_string(), shape, data: var.as_tensor().flatten_all()?.to_vec1()? })
            })
            .collect()
    }

    /// Loads parameters from plain data: every name of this network must be present with its shape, all
    /// checked before any changes ([`load_params`]).
    pub fn load_named_parameters(&self, params: &[NamedParam]) -> std::result::Result<(), String> {
        let targets = self.cfg.parameter_shapes().into_iter().zip(self.vars.iter()).map(|((name, shape), var)| (name.to_string(), shape, var)).collect();
        load_params(targets, params).map_err(|e| format!("{e} (network {:?})", self.cfg))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn random_obs(rng: &mut Rng, n: usize, cfg: &QNetConfig) -> Vec<u8> {
        (0..n * cfg.obs_len()).map(|_| (rng.uniform() < 0.3) as u8).collect()
    }

    #[test]
    fn im2col_forward_equals_candle_conv2d_on_nchw() {
        let dev = Device::Cpu;
        for cfg in [QNetConfig::paper(10, 10, 7, 6), QNetConfig::minatar(10, 10, 4, 3)] {
            let mut rng = Rng::new(1);
            let net = QNet::new(cfg, &mut rng, &dev).unwrap();
            let n = 5;
            let obs = random_obs(&mut rng, n, &cfg);
            let mut patches = vec![0f32; n * cfg.positions() * cfg.patch_len()];
            im2col_hwc(&cfg, &obs, n, &mut patches);
            let pt = Tensor::from_slice(&patches, (n * cfg.positions(), cfg.patch_len()), &dev).unwrap();
            let a: Vec<Vec<f32>> = net.forward_patches(&pt).unwrap().to_vec2().unwrap();
            let x = obs_to_nchw(&cfg, &obs, n, &dev).unwrap();
            let b: Vec<Vec<f32>> = net.forward_nchw(&x).unwrap().to_vec2().unwrap();
            assert_eq!(a.len(), n);
            assert_eq!(a[0].len(), cfg.actions);
            for (ra, rb) in a.iter().zip(b.iter()) {
                for (x, y) in ra.iter().zip(rb.iter()) {
                    assert!((x - y).abs() < 1e-4 * (1.0 + y.abs()), "{x} vs {y}");
                }
            }
        }
    }

    #[test]
    fn nchw_conversion_places_hwc_bytes() {
        let cfg = QNetConfig::paper(10, 10, 3, 2);
        let mut obs = vec![0u8; cfg.obs_len()];
        obs[(4 * 10 + 7) * 3 + 2] = 1; // y=4, x=7, c=2
        let x = obs_to_nchw(&cfg, &obs, 1, &Device::Cpu).unwrap();
        let v: Vec<f32> = x.flatten_all().unwrap().to_vec1().unwrap();
        assert_eq!(v.iter().sum::<f32>(), 1.0);
        assert_eq!(v[(2 * 10 + 4) * 10 + 7], 1.0);
    }

    #[test]
    fn init_statistics_are_kaiming_normal() {
        let cfg = QNetConfig::paper(10, 10, 7, 6);
        let net = QNet::new(cfg, &mut Rng::new(3), &Device::Cpu).unwrap();
        let p = net.named_parameters().unwrap();
        let fc = &p[2];
        assert_eq!(fc.name, "fc.weight");
        let n = fc.data.len() as f64;
        let var = fc.data.iter().map(|&x| (x as f64).powi(2)).sum::<f64>() / n;
        let want = 2.0 / 2048.0;
        assert!((var / want - 1.0).abs() < 0.02, "fc.weight variance {var}, Kaiming {want}");
        let bound = 1.0 / (2048f32).sqrt();
        assert!(p[3].data.iter().all(|b| b.abs() <= bound));
    }
}
