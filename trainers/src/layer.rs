//! The layers fame's PPO and SAC networks and CompoNet's modules are built of (the DQN Q-network keeps its
//! six tensors in a fixed order instead, the layout its written-out update reads by position): a weight in PyTorch's layout
//! with a bias (or none, for a progressive network's lateral adapters), drawn orthogonal as PyTorch's
//! `orthogonal_` or as `nn.Linear`'s default, or zeros for a network whose parameters are loaded next.

use candle_core::{DType, Device, Result, Tensor, Var};

use crate::rng::Rng;

/// An orthogonal `(rows, cols)` matrix (row-major) times `gain`, as PyTorch's `orthogonal_` draws it: a
/// standard-normal `(max, min)` matrix from `rng`, its Q factor with R's diagonal positive (here: Gram-Schmidt
/// on its columns in f64, [`crate::linalg::orthonormalise`]), transposed when `rows < cols`. Rows are
/// orthonormal when `rows <= cols` (`W W^T = gain^2 I`), columns when `rows >= cols`.
pub fn orthogonal(rows: usize, cols: usize, gain: f64, rng: &mut Rng) -> Vec<f32> {
    assert!(rows > 0 && cols > 0, "orthogonal: empty matrix");
    let (big, small) = (rows.max(cols), rows.min(cols));
    // `small` vectors of length `big` (the columns of the (big, small) matrix).
    let mut a = vec![0f64; big * small];
    for r in 0..big {
        for c in 0..small {
            a[c * big + r] = rng.normal();
        }
    }
    crate::linalg::orthonormalise(&mut a, small, big);
    let mut w = vec![0f32; rows * cols];
    for r in 0..rows {
        for c in 0..cols {
            // rows >= cols: W = Q (big = rows), W[r][c] = q_c[r]; rows < cols: W = Q^T, W[r][c] = q_r[c].
            let v = if rows >= cols { a[c * big + r] } else { a[r * big + c] };
            w[r * cols + c] = (v * gain) as f32;
        }
    }
    w
}

/// A layer: a weight in PyTorch's layout and, but for a progressive network's lateral adapters, a bias.
#[derive(Debug)]
pub(crate) struct Layer {
    pub(crate) name: String,
    pub(crate) shape: Vec<usize>, // weight shape
    pub(crate) w: Var,
    pub(crate) b: Option<Var>,
}

/// Where a fresh layer's weights come from: drawn from a generator, or zeros for a network whose parameters
/// are loaded next ([`crate::ppo::PolicyNet::from_parameters`]: no orthogonalisation of the Nature CNN's 512 x 3136 fc
/// per column only to overwrite it; `fame export` of two Nature CNN checkpoints took 3.15 s with it and 0.12 s
/// without, docs/BENCHMARKS.md).
pub(crate) enum Init<'a> {
    Draw(&'a mut Rng),
    Zeros,
}

impl Init<'_> {
    fn orthogonal(&mut self, rows: usize, cols: usize, gain: f64) -> Vec<f32> {
        match self {
            Init::Draw(rng) => orthogonal(rows, cols, gain, rng),
            Init::Zeros => vec![0.0; rows * cols],
        }
    }

    /// `n` values uniform in +-`bound`.
    fn uniform(&mut self, n: usize, bound: f64) -> Vec<f32> {
        match self {
            Init::Draw(rng) => (0..n).map(|_| ((rng.uniform() * 2.0 - 1.0) * bound) as f32).collect(),
            Init::Zeros => vec![0.0; n],
        }
    }
}

impl Layer {
    /// A weight of `shape` (`(out, in)` or `(out, in, k, k)`), orthogonal over `(out, prod(rest))`, and a
    /// zero bias.
    pub(crate) fn new(name: &str, shape: &[usize], gain: f64, init: &mut Init, dev: &Device) -> Result<Self> {
        let mut l = Self::lateral(name, shape, gain, init, dev)?;
        l.b = Some(Var::from_tensor(&Tensor::zeros(shape[0], DType::F32, dev)?)?);
        Ok(l)
    }

    /// The same weight without a bias (a lateral adapter).
    pub(crate) fn lateral(name: &str, shape: &[usize], gain: f64, init: &mut Init, dev: &Device) -> Result<Self> {
        let fan: usize = shape[1..].iter().product();
        let w = init.orthogonal(shape[0], fan, gain);
        Ok(Layer { name: name.to_string(), shape: shape.to_vec(), w: Var::from_tensor(&Tensor::from_vec(w, shape, dev)?)?, b: None })
    }

    /// PyTorch's default `nn.Linear` initialisation: weight and bias uniform in +-1/sqrt(fan_in).
    pub(crate) fn torch_default(name: &str, shape: &[usize], init: &mut Init, dev: &Device) -> Result<Self> {
        let fan: usize = shape[1..].iter().product();
        let bound = 1.0 / (fan as f64).sqrt();
        let w = Tensor::from_vec(init.uniform(shape.iter().product(), bound), shape, dev)?;
        let b = Tensor::from_vec(init.uniform(shape[0], bound), shape[0], dev)?;
        Ok(Layer { name: name.to_string(), shape: shape.to_vec(), w: Var::from_tensor(&w)?, b: Some(Var::from_tensor(&b)?) })
    }

    /// `x + b` (`x` unchanged without a bias).
    pub(crate) fn add_bias(&self, x: Tensor) -> Result<Tensor> {
        match &self.b {
            Some(b) => x.broadcast_add(b.as_tensor()),
            None => Ok(x),
        }
    }

    /// `x W^T + b`.
    pub(crate) fn linear(&self, x: &Tensor) -> Result<Tensor> {
        self.forward(x, false)
    }

    /// [`Layer::linear`]; with `detach`, its parameters get no gradient from this use (SAC's target and
    /// actor-loss passes through the critics).
    pub(crate) fn forward(&self, x: &Tensor, detach: bool) -> Result<Tensor> {
        let held = |v: &Var| if detach { v.as_tensor().detach() } else { v.as_tensor().clone() };
        let y = x.matmul(&held(&self.w).t()?)?;
        match &self.b {
            Some(b) => y.broadcast_add(&held(b)),
            None => Ok(y),
        }
    }

    /// The weight's rows: the layer's outputs.
    pub(crate) fn outputs(&self) -> usize {
        self.shape[0]
    }

    /// Inputs per output (the fan-in).
    pub(crate) fn inputs(&self) -> usize {
        self.shape[1..].iter().product()
    }

    /// The weight as `(F, C * k * k)`.
    pub(crate) fn w2(&self) -> Result<Tensor> {
        self.w.as_tensor().reshape((self.shape[0], self.shape[1..].iter().product::<usize>()))
    }

    /// A convolution weight `(F, C, k, k)` as `(F, k * k * C)`, the column order of [`crate::conv::Im2ColNhwc`].
    pub(crate) fn w2_hwc(&self) -> Result<Tensor> {
        let f = self.shape[0];
        self.w.as_tensor().permute((0, 2, 3, 1))?.contiguous()?.reshape((f, self.shape[1..].iter().product::<usize>()))
    }

    pub(crate) fn shapes(&self) -> Vec<(String, Vec<usize>)> {
        let mut s = vec![(format!("{}.weight", self.name), self.shape.clone())];
        if self.b.is_some() {
            s.push((format!("{}.bias", self.name), vec![self.shape[0]]));
        }
        s
    }

    pub(crate) fn vars(&self) -> Vec<&Var> {
        std::iter::once(&self.w).chain(&self.b).collect()
    }
}
