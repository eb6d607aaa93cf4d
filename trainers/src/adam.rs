//! Adam (Kingma & Ba; PyTorch's `torch.optim.Adam` semantics) that updates candle [`Var`]s in place.
//!
//! candle-nn's `AdamW` builds about ten new tensors per parameter per step (moments, their squares and
//! scalings, the new value), each as large as the parameter: for the paper network's 2048x256 hidden
//! layer that is 2 MB per tensor, 20+ MB of fresh memory written and read at every update. This optimiser
//! keeps the first and second moments as plain `Vec<f32>`, reads each gradient's storage without copying
//! it (when the gradient is contiguous, which it is for every parameter of [`crate::nets::QNet`]) and
//! rewrites the parameter's storage in place with one fused loop per parameter (a candle [`InplaceOp2`]):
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

use std::cell::RefCell;

use candle_core::backprop::GradStore;
use candle_core::{bail, CpuStorage, InplaceOp2, Layout, Result, Tensor, Var};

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
}

/// Adam over a fixed list of `f32` CPU variables, updated in place.
pub struct Adam {
    slots: Vec<Slot>,
    params: AdamParams,
    t: u64,
    strided_grads: u64,
}

/// The fused per-parameter update: `dst` is the parameter, the source the gradient.
struct FusedStep<'a> {
    m: RefCell<&'a mut [f32]>,
    v: RefCell<&'a mut [f32]>,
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

impl InplaceOp2 for FusedStep<'_> {
    fn name(&self) -> &'static str {
        "fame-adam-step"
    }

    fn cpu_fwd(&self, s1: &mut CpuStorage, l1: &Layout, s2: &CpuStorage, l2: &Layout) -> Result<()> {
        let (p, g) = match (s1, s2) {
            (CpuStorage::F32(p), CpuStorage::F32(g)) => (p, g),
            _ => bail!("fame Adam: parameters and gradients must be f32"),
        };
        let (Some((p0, p1)), Some((g0, g1))) = (l1.contiguous_offsets(), l2.contiguous_offsets()) else {
            bail!("fame Adam: parameter and gradient must be contiguous");
        };
        let p = &mut p[p0..p1];
        let g = &g[g0..g1];
        let mut m = self.m.borrow_mut();
        let mut v = self.v.borrow_mut();
        let (m, v) = (&mut **m, &mut **v);
        if p.len() != g.len() || p.len() != m.len() || p.len() != v.len() {
            bail!("fame Adam: {} values, gradient {}, moments {}", p.len(), g.len(), m.len());
        }
        let (lr, b1, c1, b2, c2, sm, sv, eps, wd) = (
            self.lr,
            self.b1,
            self.one_minus_b1,
            self.b2,
            self.one_minus_b2,
            self.scale_m,
            self.scale_v,
            self.eps,
            self.wd,
        );
        // Same operation order as candle-nn's AdamW (each product rounded to f32 as its tensor ops do).
        for (((p, &g), m), v) in p.iter_mut().zip(g).zip(m.iter_mut()).zip(v.iter_mut()) {
            let g = if wd != 0.0 { g + wd * *p } else { g };
            let nm = *m * b1 + g * c1;
            let nv = *v * b2 + (g * g) * c2;
            *m = nm;
            *v = nv;
            let step = (nm * sm) / ((nv * sv).sqrt() + eps);
            *p -= step * lr;
        }
        Ok(())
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
            slots.push(Slot { var, m: vec![0.0; n], v: vec![0.0; n] });
        }
        Ok(Adam { slots, params, t: 0, strided_grads: 0 })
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

    /// One step with the gradients in `grads`; variables without a gradient are left alone (their moments
    /// too), as in candle-nn. The step count advances once per call.
    pub fn step(&mut self, grads: &GradStore) -> Result<()> {
        self.t += 1;
        let AdamParams { lr, beta1, beta2, eps, weight_decay } = self.params;
        let t = self.t.min(i32::MAX as u64) as i32;
        let scale_m = 1.0 / (1.0 - beta1.powi(t));
        let scale_v = 1.0 / (1.0 - beta2.powi(t));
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
            let op = FusedStep {
                m: RefCell::new(&mut slot.m),
                v: RefCell::new(&mut slot.v),
                lr: lr as f32,
                b1: beta1 as f32,
                one_minus_b1: (1.0 - beta1) as f32,
                b2: beta2 as f32,
                one_minus_b2: (1.0 - beta2) as f32,
                scale_m: scale_m as f32,
                scale_v: scale_v as f32,
                eps: eps as f32,
                wd: weight_decay as f32,
            };
            slot.var.as_tensor().inplace_op2(g, &op)?;
        }
        Ok(())
    }

    /// Back-propagates `loss` and takes one step.
    pub fn backward_step(&mut self, loss: &Tensor) -> Result<()> {
        let grads = loss.backward()?;
        self.step(&grads)
    }
}
