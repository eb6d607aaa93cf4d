//! Adam (Kingma & Ba; PyTorch's `torch.optim.Adam` semantics) that updates candle [`Var`]s in place.
//!
//! candle-nn's `AdamW` builds about ten new tensors per parameter per step (moments, their squares and
//! scalings, the new value), each as large as the parameter: for the paper network's 2048x256 hidden
//! layer that is 2 MB per tensor, 20+ MB of fresh memory written and read at every update. This optimiser
//! keeps the first and second moments as plain `Vec<f32>`, reads each gradient's storage without copying
//! it (when the gradient is contiguous, which it is for every parameter of [`crate::dqn::net::QNet`]) and
//! rewrites the parameter's storage in place with one fused loop per parameter (a candle
//! [`candle_core::InplaceOp1`]):
//!
//! ```text
//! t += 1;  g += weight_decay * p   (PyTorch's L2 form, only when weight_decay != 0)
//! m = b1 m + (1 - b1) g;  v = b2 v + (1 - b2) g^2
//! p -= lr * (m / (1 - b1^t)) / (sqrt(v / (1 - b2^t)) + eps)
//! ```
//!
//! The arithmetic is done in `f32` in the same order as candle-nn's `AdamW` (with weight decay 0), so
//! both give bit-identical parameters (tested in `tests/adam.rs`); PyTorch computes the same formula with
//! a different grouping of the scalings (`step_size = lr / bc1`, `denom = sqrt(v) / sqrt(bc2) + eps`), a
//! rounding-level difference.
//!
//! A parameter may carry a mask ([`Adam::set_masks`]: PackNet's frozen and pruned weights): its gradient
//! is multiplied by the mask and the moments of the masked-out elements are zeroed when the mask is set,
//! so those elements take steps of exactly `0 / (0 + eps) = 0` and keep their values bit for bit.

use std::cell::RefCell;

use candle_core::backprop::GradStore;
use candle_core::{bail, CpuStorage, InplaceOp1, Layout, Result, Storage, Tensor, Var};
use multiversion::multiversion;

use crate::linalg::{cpu_f32, cpu_f32_mut};

/// Adam's settings (PyTorch's defaults through [`AdamParams::default`], except `lr`, also 1e-3 there).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct AdamParams {
    pub lr: f64,
    pub beta1: f64,
    pub beta2: f64,
    pub eps: f64,
    /// L2 penalty added to the gradient (`torch.optim.Adam`'s `weight_decay`, not AdamW's decoupled decay).
    pub weight_decay: f64,
}

impl Default for AdamParams {
    fn default() -> Self {
        AdamParams { lr: 1e-3, beta1: 0.9, beta2: 0.999, eps: 1e-8, weight_decay: 0.0 }
    }
}

struct Slot {
    var: Var,
    m: Vec<f32>,
    v: Vec<f32>,
    /// 1.0 where the element may change, 0.0 where it is held (none: all may change).
    mask: Option<Vec<f32>>,
}

/// Adam over a fixed list of `f32` CPU variables, updated in place.
pub struct Adam {
    slots: Vec<Slot>,
    params: AdamParams,
    t: u64,
    strided_grads: u64,
    parallel: bool,
}

/// One step's constants, shared by every parameter.
#[derive(Clone, Copy)]
struct StepConsts {
    lr: f32,
    b1: f32,
    one_minus_b1: f32,
    b2: f32,
    one_minus_b2: f32,
    scale_m: f32,
    scale_v: f32,
    eps: f32,
    wd: f32,
}

/// The fused update of one parameter `p` with gradient `g` (times `mask` where there is one) and moments
/// `m`, `v` (all the same length).
#[multiversion(targets = "simd")]
fn fused_step(p: &mut [f32], g: &[f32], mask: Option<&[f32]>, m: &mut [f32], v: &mut [f32], c: StepConsts) -> Result<()> {
    if p.len() != g.len() || p.len() != m.len() || p.len() != v.len() || mask.is_some_and(|k| k.len() != p.len()) {
        bail!("fame Adam: {} values, gradient {}, moments {}", p.len(), g.len(), m.len());
    }
    match mask {
        None => {
            // Same operation order as candle-nn's AdamW (each product rounded to f32 as its tensor ops do).
            for (((p, &g), m), v) in p.iter_mut().zip(g).zip(m.iter_mut()).zip(v.iter_mut()) {
                let g = if c.wd != 0.0 { g + c.wd * *p } else { g };
                update(p, g, m, v, c);
            }
        }
        Some(k) => {
            // The mask after the weight decay, which would otherwise move held elements.
            for ((((p, &g), &k), m), v) in p.iter_mut().zip(g).zip(k).zip(m.iter_mut()).zip(v.iter_mut()) {
                let g = (if c.wd != 0.0 { g + c.wd * *p } else { g }) * k;
                update(p, g, m, v, c);
            }
        }
    }
    Ok(())
}

/// Adam's update of one element `p` with its gradient and moments.
#[inline(always)]
fn update(p: &mut f32, g: f32, m: &mut f32, v: &mut f32, c: StepConsts) {
    let nm = *m * c.b1 + g * c.one_minus_b1;
    let nv = *v * c.b2 + (g * g) * c.one_minus_b2;
    *m = nm;
    *v = nv;
    let step = (nm * c.scale_m) / ((nv * c.scale_v).sqrt() + c.eps);
    *p -= step * c.lr;
}

/// The in-place step of one parameter (the op's storage) with its gradient.
struct GradStep<'a> {
    grad: &'a [f32],
    mask: Option<&'a [f32]>,
    m: RefCell<&'a mut [f32]>,
    v: RefCell<&'a mut [f32]>,
    consts: StepConsts,
    parallel: bool,
}

/// Parameters at least this long are stepped in two halves on two threads when the optimiser is parallel:
/// at ~0.7 ns per element a half of 2^17 saves ~90 us against the ~20 us of starting and joining a thread
/// (DQN's and the Nature CNN's hidden weights qualify, SAC's 256x256 layers do not).
const PARALLEL_MIN_LEN: usize = 1 << 18;

impl InplaceOp1 for GradStep<'_> {
    fn name(&self) -> &'static str {
        "fame-adam-step"
    }

    fn cpu_fwd(&self, s: &mut CpuStorage, l: &Layout) -> Result<()> {
        let (p, g, k, c) = (cpu_f32_mut(s, l)?, self.grad, self.mask, self.consts);
        let (m, v) = (&mut **self.m.borrow_mut(), &mut **self.v.borrow_mut());
        let n = p.len();
        let lengths_agree = g.len() == n && m.len() == n && v.len() == n && k.is_none_or(|k| k.len() == n);
        if !self.parallel || n < PARALLEL_MIN_LEN || !lengths_agree {
            return fused_step(p, g, k, m, v, c);
        }
        // Elementwise, so the two halves give exactly the values of one pass.
        let half = n / 2;
        let ((p0, p1), (g0, g1), (m0, m1), (v0, v1)) = (p.split_at_mut(half), g.split_at(half), m.split_at_mut(half), v.split_at_mut(half));
        let (k0, k1) = k.map(|k| k.split_at(half)).unzip();
        let (mut first, mut second) = (Ok(()), Ok(()));
        crate::linalg::join(true, || first = fused_step(p0, g0, k0, m0, v0, c), || second = fused_step(p1, g1, k1, m1, v1, c));
        first.and(second)
    }
}

impl Adam {
    /// Adam over `vars` (every one must be an `f32` CPU variable), moments zero, step count 0.
    pub fn new(vars: Vec<Var>, params: AdamParams) -> Result<Self> {
        let mut slots = Vec::with_capacity(vars.len());
        for var in vars {
            if var.dtype() != candle_core::DType::F32 || !var.device().is_cpu() {
                bail!("fame Adam supports f32 CPU variables only, got {:?} on {:?}", var.dtype(), var.device());
            }
            let n = var.elem_count();
            slots.push(Slot { var, m: vec![0.0; n], v: vec![0.0; n], mask: None });
        }
        Ok(Adam { slots, params, t: 0, strided_grads: 0, parallel: false })
    }

    /// Steps each large parameter (at least 2^18 values) in two halves on two threads; the values are the
    /// same as on one.
    pub fn set_parallel(&mut self, parallel: bool) {
        self.parallel = parallel;
    }

    pub fn learning_rate(&self) -> f64 {
        self.params.lr
    }

    pub fn set_learning_rate(&mut self, lr: f64) {
        self.params.lr = lr;
    }

    pub fn params(&self) -> &AdamParams {
        &self.params
    }

    /// Steps taken so far.
    pub fn step_count(&self) -> u64 {
        self.t
    }

    /// Gradients that were not contiguous and had to be copied first (0 for the Q-networks).
    pub fn strided_gradients(&self) -> u64 {
        self.strided_grads
    }

    /// Zero moments and step count 0 (the variables keep their values).
    pub fn reset(&mut self) {
        self.t = 0;
        for s in self.slots.iter_mut() {
            s.m.fill(0.0);
            s.v.fill(0.0);
        }
    }

    /// Sets the mask of each variable (in the order they were given; `None`: every element trains) and
    /// zeroes the moments of the elements it holds, so that they keep their values from now on.
    pub fn set_masks(&mut self, masks: Vec<Option<Vec<f32>>>) -> Result<()> {
        if masks.len() != self.slots.len() {
            bail!("fame Adam: {} masks for {} variables", masks.len(), self.slots.len());
        }
        for (slot, mask) in self.slots.iter_mut().zip(masks) {
            if let Some(k) = &mask {
                if k.len() != slot.m.len() {
                    bail!("fame Adam: a mask of {} values for a variable of {}", k.len(), slot.m.len());
                }
                for ((m, v), &k) in slot.m.iter_mut().zip(slot.v.iter_mut()).zip(k) {
                    if k == 0.0 {
                        (*m, *v) = (0.0, 0.0);
                    }
                }
            }
            slot.mask = mask;
        }
        Ok(())
    }

    /// Whether some variable has a mask.
    pub fn has_masks(&self) -> bool {
        self.slots.iter().any(|s| s.mask.is_some())
    }

    /// Multiplies the gradients in `grads` by the masks, so that what is computed from them before the
    /// step (PPO's global gradient norm) sees only the elements that train, as PackNet's authors do.
    pub fn mask_gradients(&self, grads: &mut GradStore) -> Result<()> {
        for slot in &self.slots {
            let (Some(mask), Some(g)) = (&slot.mask, grads.get(slot.var.as_tensor())) else { continue };
            let masked = g.mul(&Tensor::from_slice(mask, g.shape(), g.device())?)?;
            grads.insert(slot.var.as_tensor(), masked);
        }
        Ok(())
    }

    /// [`Adam::mask_gradients`] for gradient slices, one per variable in the order they were given.
    pub fn mask_slices<G: AsMut<[f32]>>(&self, grads: &mut [G]) -> Result<()> {
        if grads.len() != self.slots.len() {
            bail!("fame Adam: {} gradients for {} variables", grads.len(), self.slots.len());
        }
        for (slot, g) in self.slots.iter().zip(grads) {
            if let Some(mask) = &slot.mask {
                g.as_mut().iter_mut().zip(mask).for_each(|(g, &k)| *g *= k);
            }
        }
        Ok(())
    }

    /// One step with the gradients in `grads`; variables without a gradient are left alone (their moments
    /// too), as in candle-nn. The step count advances once per call.
    pub fn step(&mut self, grads: &GradStore) -> Result<()> {
        let (consts, parallel) = (self.advance(), self.parallel);
        for slot in self.slots.iter_mut() {
            let Some(g) = grads.get(slot.var.as_tensor()) else { continue };
            let contiguous;
            let g: &Tensor = if g.is_contiguous() {
                g
            } else {
                self.strided_grads += 1;
                contiguous = g.contiguous()?;
                &contiguous
            };
            let (storage, layout) = g.storage_and_layout();
            let Storage::Cpu(cpu) = &*storage else { bail!("fame Adam: gradients must be on the CPU") };
            let op = GradStep { grad: cpu_f32(cpu, layout)?, mask: slot.mask.as_deref(), m: RefCell::new(&mut slot.m), v: RefCell::new(&mut slot.v), consts, parallel };
            slot.var.as_tensor().inplace_op1(&op)?;
        }
        Ok(())
    }

    /// One step with one gradient slice per variable, in the order the variables were given; the same
    /// arithmetic as [`Adam::step`].
    pub fn step_slices<G: AsRef<[f32]>>(&mut self, grads: &[G]) -> Result<()> {
        if grads.len() != self.slots.len() {
            bail!("fame Adam: {} gradients for {} variables", grads.len(), self.slots.len());
        }
        let (consts, parallel) = (self.advance(), self.parallel);
        for (slot, grad) in self.slots.iter_mut().zip(grads) {
            let op = GradStep { grad: grad.as_ref(), mask: slot.mask.as_deref(), m: RefCell::new(&mut slot.m), v: RefCell::new(&mut slot.v), consts, parallel };
            slot.var.as_tensor().inplace_op1(&op)?;
        }
        Ok(())
    }

    /// Counts a step and gives its constants (bias corrections for the new step count).
    fn advance(&mut self) -> StepConsts {
        self.t += 1;
        let AdamParams { lr, beta1, beta2, eps, weight_decay } = self.params;
        let t = self.t.min(i32::MAX as u64) as i32;
        StepConsts {
            lr: lr as f32,
            b1: beta1 as f32,
            one_minus_b1: (1.0 - beta1) as f32,
            b2: beta2 as f32,
            one_minus_b2: (1.0 - beta2) as f32,
            scale_m: (1.0 / (1.0 - beta1.powi(t))) as f32,
            scale_v: (1.0 / (1.0 - beta2.powi(t))) as f32,
            eps: eps as f32,
            wd: weight_decay as f32,
        }
    }

    /// Back-propagates `loss` and takes one step.
    pub fn backward_step(&mut self, loss: &Tensor) -> Result<()> {
        let grads = loss.backward()?;
        self.step(&grads)
    }
}
