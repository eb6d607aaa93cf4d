//! PPO (clipped surrogate, Schulman et al. 2017) for discrete actions, as the FAME paper's Atari fast
//! learner uses it: CleanRL's `ppo_atari.py` (which CompoNet's and the paper's code adapt; settings of the
//! authors' `Atari/run_ppo_FAME.py`, docs/FIDELITY.md), and CleanRL's `ppo.py` for vector observations.
//!
//! Networks (parameters in PyTorch's layout: convolutions `(out, in, kh, kw)`, linear `(out, in)`;
//! orthogonal weights with gain sqrt(2), actor head 0.01, critic head 1; zero biases):
//!
//! ```text
//! Nature CNN (u8 images (C, H, W), e.g. ALE's (4, 84, 84)):
//!   x / 255 -> conv1 32 8x8/4 -> ReLU -> conv2 64 4x4/2 -> ReLU -> conv3 64 3x3/1 -> ReLU
//!           -> flatten (NCHW order, 3136 on 84x84) -> fc 512 -> ReLU -> actor (A) = logits
//!                                                                  -> critic (1) = value
//! MLP (f32 vectors): actor  obs -> [Linear -> tanh] x k -> actor (A)     separate networks, as
//!                    critic obs -> [Linear -> tanh] x k -> critic (1)    CleanRL's ppo.py
//! ```
//!
//! One update on a rollout of `n_envs x n_steps` steps (CleanRL's order):
//!
//! ```text
//! lr = lr0 (1 - u / U)                    u updates done so far in the schedule, U = total updates
//! A = GAE(gamma, lambda), R = A + V_old   (see [`gae`])
//! for epoch in 1..=E: shuffle; for each minibatch:
//!   A_mb <- (A_mb - mean) / (std + 1e-8)  (per minibatch, unbiased std, when `norm_adv`)
//!   r = exp(log pi(a|s) - log pi_old(a|s))
//!   L_pi = mean max(-A r, -A clip(r, 1 - c, 1 + c))
//!   L_v  = 0.5 mean max((V - R)^2, (V_old + clip(V - V_old, -c_v, c_v) - R)^2)
//!   L    = L_pi - ent_coef mean H(pi) + vf_coef L_v
//!   gradients scaled to global norm <= max_grad_norm (PyTorch's clip_grad_norm_), one Adam step
//! ```
//!
//! The convolutions run as matrix products over image patches: the first layer's patches are built straight
//! from the observation bytes (no gradient needed), the others through a patch op with its own backward
//! (NHWC activations, so no transposes between layers). candle's own `conv2d` backward would also compute a
//! full transposed convolution for the input images; [`PolicyNet::forward_reference`] is the plain
//! `conv2d` path the tests compare against.
//!
//! Randomness comes from [`crate::rng::Rng`] only (weights, action sampling, minibatch shuffles), so a seed
//! fixes a run (candle single-threaded, [`crate::init_threads`]).

mod config;
pub(crate) mod grad;
mod loss;
mod net;
mod onnx;
mod rollout;

use std::cell::RefCell;

use candle_core::{bail, Device, Result, Tensor, Var};
use fame_envs::{ActionBatch, Dtype, Env, ObsRef, Space};

use grad::{cnn_params, CnnDims, CnnUpdate};
use loss::log_softmax_row;

use crate::adam::{Adam, AdamParams};
pub use crate::columns::Composition;
pub use crate::conv::NATURE_HIDDEN;
use crate::learner::{self, Bc, Learner, NetSpec, Policy, Transitions};
use crate::linalg::{grow, VarsRead};
use crate::maths::{argmax, softmax_kl, softmax_kl_and_grad};
use crate::params::NamedParam;
use crate::rng::Rng;

pub use config::{PpoConfig, PpoNetwork};
pub use loss::{
    categorical_entropy, clip_grad_norm, clip_grad_norm_slices, clipped_surrogate_loss, clipped_value_loss, gae, gae_into, log_softmax,
    normalize_advantages, ppo_loss, ppo_loss_and_grad, LossCoefs, LossValues, PpoLoss,
};
pub use net::PolicyNet;
pub use rollout::Rollout;

// ---------------------------------------------------------------------------------------------------
// The learner.

/// Means over the minibatches of one update.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct PpoStats {
    pub loss: f32,
    pub policy_loss: f32,
    pub value_loss: f32,
    pub entropy: f32,
    pub approx_kl: f32,
    pub clip_frac: f32,
    /// Global gradient norm before clipping.
    pub grad_norm: f32,
    pub learning_rate: f64,
    /// `1 - Var(R - V_old) / Var(R)` over the rollout.
    pub explained_variance: f32,
    /// Mean BC term over the minibatches when the meta warm-up's regulariser applied.
    pub bc_kl: Option<f32>,
}

/// Sampled actions with their log-probabilities and values, one per observation.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Act {
    pub actions: Vec<usize>,
    pub log_probs: Vec<f32>,
    pub values: Vec<f32>,
}

/// The written-out CNN's buffers in `slot` for `net` and at least `n` samples (made at the first use, remade
/// when the network's shape or a larger batch asks for it).
fn cnn_buffers<'a>(slot: &'a mut Option<Box<CnnUpdate>>, net: &PolicyNet, n: usize) -> &'a mut CnnUpdate {
    let dims = CnnDims::composed(net.obs_shape(), net.actions(), net.columns(), net.composition()).expect("a Nature CNN's observation shape");
    if slot.as_ref().is_none_or(|c| *c.dims() != dims || c.capacity() < n) {
        *slot = Some(Box::new(CnnUpdate::new(dims, n)));
    }
    slot.as_mut().expect("made above")
}

/// What one minibatch step reports: its loss, the gradient norm before clipping, the BC term.
struct MinibatchStep {
    loss: LossValues,
    grad_norm: f64,
    bc_kl: Option<f32>,
}

/// The behaviour-cloning term of the meta warm-up for PPO (paper section 3.1.2, with the policy's logits in
/// place of `Q / tau`): while set, every minibatch loss adds `lambda * mean_s KL(pi_meta(.|s) || pi(.|s))`
/// on its states, for the updates whose rollout starts before the learner's `until_env_step`-th stored
/// step ([`Ppo::env_steps`]). The teacher (the meta learner) is fixed.
pub struct PpoBc {
    pub teacher: PolicyNet,
    pub lambda: f32,
    pub until_env_step: u64,
}

/// A PPO learner: network, Adam, rollout storage, generator and the learning-rate schedule.
pub struct Ppo {
    cfg: PpoConfig,
    device: Device,
    net: PolicyNet,
    opt: Adam,
    rng: Rng,
    rollout: Rollout,
    bc: Option<PpoBc>,
    /// Environment steps stored into rollouts so far (all environments).
    env_steps: u64,
    /// Updates done in the current learning-rate schedule, and in total.
    schedule_updates: u64,
    updates: u64,
    total_updates: u64,
    /// Update threads of the written-out CNN update (1 or 2; the result is the same).
    update_threads: usize,
    /// Whether minibatches go through candle's autograd even where the written-out CNN update applies.
    autograd: bool,
    /// The written-out CNN update's buffers, made at the first update that uses them.
    cnn: Option<Box<CnnUpdate>>,
    // Scratch.
    patches: RefCell<Vec<f32>>,
    lp_row: Vec<f64>,
    idx: Vec<usize>,
    mb_u8: Vec<u8>,
    mb_f32: Vec<f32>,
    mb_actions: Vec<u32>,
    mb_lp: Vec<f32>,
    mb_adv: Vec<f32>,
    mb_ret: Vec<f32>,
    mb_val: Vec<f32>,
    /// What the training column reads of the held ones for every rollout sample (a CompoNet's held modules'
    /// probabilities Phi `(k, A)`, a progressive network's held activations), made once per update (they do
    /// not change while it runs), and the minibatch's rows of them.
    held: Vec<f32>,
    mb_held: Vec<f32>,
    /// Acting already runs the held columns: `act` writes their values into `held` at the rollout's next
    /// step, and keeps the observations they are of, so that `store` can tell whether the step it stores is
    /// that one; whether each step's are acting's; and the fingerprint of the held columns' parameters at
    /// the rollout's first act, which the update's must equal for it to take them rather than make them again.
    acted_obs: Vec<u8>,
    held_acted: Vec<bool>,
    held_acted_fingerprint: Option<u64>,
}

impl Ppo {
    /// A learner for observations of `obs_shape` and `actions` discrete actions. `seed` fixes the initial
    /// weights, the sampled actions and the minibatch shuffles.
    pub fn new(cfg: PpoConfig, obs_shape: &[usize], actions: usize, seed: u64) -> std::result::Result<Self, String> {
        crate::init_threads();
        cfg.validate()?;
        let device = Device::Cpu;
        let mut seeds = Rng::new(seed);
        let net = PolicyNet::composed(&cfg.network, obs_shape, actions, cfg.columns, cfg.composition, &mut Rng::new(seeds.next_u64()), &device)?;
        let rng = Rng::new(seeds.next_u64());
        let opt = Self::make_adam(&cfg, &net).map_err(|e| e.to_string())?;
        let images = matches!(cfg.network, PpoNetwork::NatureCnn);
        let rollout = Rollout::new(cfg.n_envs, cfg.n_steps, net.obs_len(), images);
        let (b, mb, ol) = (cfg.batch_size(), cfg.minibatch_size(), net.obs_len());
        Ok(Ppo {
            total_updates: cfg.total_updates(),
            idx: (0..b).collect(),
            mb_u8: if images { vec![0; mb * ol] } else { Vec::new() },
            mb_f32: if images { Vec::new() } else { vec![0.0; mb * ol] },
            mb_actions: vec![0; mb],
            mb_lp: vec![0.0; mb],
            mb_adv: vec![0.0; mb],
            mb_ret: vec![0.0; mb],
            mb_val: vec![0.0; mb],
            held: Vec::new(),
            mb_held: Vec::new(),
            acted_obs: Vec::new(),
            held_acted: vec![false; cfg.n_steps],
            held_acted_fingerprint: None,
            lp_row: vec![0.0; actions],
            patches: RefCell::new(Vec::new()),
            update_threads: crate::linalg::default_update_threads(),
            autograd: false,
            cnn: None,
            cfg,
            device,
            net,
            opt,
            rng,
            rollout,
            bc: None,
            env_steps: 0,
            schedule_updates: 0,
            updates: 0,
        })
    }

    /// A learner for `env`: a `(C, H, W)` u8 image space needs the Nature CNN, a 1-D f32 box the MLP; the
    /// action space must be discrete.
    pub fn for_env(cfg: PpoConfig, env: &dyn Env, seed: u64) -> std::result::Result<Self, String> {
        let actions = match env.action_space() {
            Space::Discrete { n } if *n > 0 => *n as usize,
            other => return Err(format!("PPO needs a discrete action space; `{}` has {other}", env.id())),
        };
        let shape = match (env.observation_space(), &cfg.network) {
            (Space::Box { shape, dtype: Dtype::U8, .. }, PpoNetwork::NatureCnn) if shape.len() == 3 => shape.clone(),
            (Space::Box { shape, dtype: Dtype::F32, .. }, PpoNetwork::Mlp { .. }) if shape.len() == 1 => shape.clone(),
            (other, PpoNetwork::NatureCnn) => {
                return Err(format!("the Nature CNN needs u8 image observations (C, H, W); `{}` has {other}: use an MLP preset (e.g. cartpole)", env.id()))
            }
            (other, PpoNetwork::Mlp { .. }) => {
                return Err(format!("the MLP needs 1-D f32 observations; `{}` has {other}: use the Nature CNN (preset paper) for images", env.id()))
            }
        };
        Self::new(cfg, &shape, actions, seed)
    }

    fn make_adam(cfg: &PpoConfig, net: &PolicyNet) -> Result<Adam> {
        Adam::new(net.vars(), AdamParams { lr: cfg.learning_rate, eps: cfg.adam_eps, ..AdamParams::default() })
    }

    pub fn config(&self) -> &PpoConfig {
        &self.cfg
    }
    pub fn net(&self) -> &PolicyNet {
        &self.net
    }
    pub fn rollout(&self) -> &Rollout {
        &self.rollout
    }
    pub fn actions(&self) -> usize {
        self.net.actions
    }
    pub fn obs_shape(&self) -> &[usize] {
        &self.net.obs_shape
    }
    /// Environment steps stored into rollouts so far (all environments together).
    pub fn env_steps(&self) -> u64 {
        self.env_steps
    }

    /// Sets (or clears) the behaviour-cloning term; the teacher must have this learner's network.
    pub fn set_bc(&mut self, bc: Option<PpoBc>) -> std::result::Result<(), String> {
        if let Some(b) = &bc {
            if b.teacher.parameter_shapes() != self.net.parameter_shapes() {
                return Err("PPO BC teacher: its network differs from the learner's".into());
            }
        }
        self.bc = bc;
        Ok(())
    }

    /// Whether the BC term applies to the update of the rollout now stored.
    fn bc_active(&self) -> bool {
        let start = self.env_steps - (self.rollout.steps * self.cfg.n_envs) as u64;
        self.bc.as_ref().is_some_and(|b| start < b.until_env_step)
    }

    /// Updates made in total.
    pub fn updates(&self) -> u64 {
        self.updates
    }
    pub fn learning_rate(&self) -> f64 {
        self.opt.learning_rate()
    }

    /// Restarts the learning-rate schedule: the next update uses the full rate, annealed over
    /// `total_steps / batch` updates (a new task).
    pub fn restart_schedule(&mut self, total_steps: u64) {
        self.cfg.total_steps = total_steps;
        self.total_updates = self.cfg.total_updates();
        self.schedule_updates = 0;
    }

    /// `(logits (n * A) row-major, values (n))` of `n` observations.
    pub fn logits_values(&self, obs: ObsRef<'_>, n: usize) -> Result<(Vec<f32>, Vec<f32>)> {
        let (l, v) = self.net.forward_with(obs, n, &mut self.patches.borrow_mut())?;
        Ok((l.flatten_all()?.to_vec1()?, v.to_vec1()?))
    }

    /// The policy's logits, `n * A` values row-major.
    pub fn logits(&self, obs: ObsRef<'_>, n: usize) -> Result<Vec<f32>> {
        Ok(self.logits_values(obs, n)?.0)
    }

    /// The greedy actions (argmax of the logits, lowest index on ties).
    pub fn greedy_actions(&self, obs: ObsRef<'_>, n: usize) -> Result<Vec<usize>> {
        let a = self.net.actions;
        Ok(self.logits(obs, n)?.chunks_exact(a).map(argmax).collect())
    }

    /// Actions sampled from the policy's categoricals, with their log-probabilities and the values.
    pub fn act(&mut self, obs: ObsRef<'_>, n: usize) -> Result<Act> {
        let (logits, values) = match obs {
            // The written-out forward where the update is written out (faster than candle's on the
            // environments' few observations; one thread, so that no result depends on the threads).
            ObsRef::U8(bytes) if self.written_out() => {
                self.net.check_obs(obs, n)?;
                let cnn = cnn_buffers(&mut self.cnn, &self.net, self.cfg.minibatch_size().max(n));
                let read = VarsRead::of(self.net.all_vars());
                let p = cnn_params(&read)?;
                cnn.infer(&p, bytes, n);
                // The held columns' values the update reads, at the rollout's next step, for `store` to keep.
                self.acted_obs.clear();
                let (row, at) = (cnn.dims().held_len(), self.rollout.steps * n);
                if row > 0 && n == self.cfg.n_envs && !self.rollout.is_full() {
                    self.held.resize(self.cfg.batch_size() * row, 0.0);
                    if cnn.inferred_held(n, &mut self.held[at * row..(at + n) * row]) {
                        if self.rollout.steps == 0 {
                            self.held_acted_fingerprint = Some(cnn.held_fingerprint(&p));
                        }
                        self.acted_obs.extend_from_slice(bytes);
                    }
                }
                let (logits, values, _, _) = cnn.outputs_and_grads(n);
                (logits.to_vec(), values.to_vec())
            }
            _ => self.logits_values(obs, n)?,
        };
        let mut out = Act { actions: Vec::with_capacity(n), log_probs: Vec::with_capacity(n), values };
        for row in logits.chunks_exact(self.net.actions) {
            log_softmax_row(row, &mut self.lp_row);
            let u = self.rng.uniform();
            let mut acc = 0.0;
            let mut a = self.lp_row.len() - 1; // rounding: the last action takes the rest
            for (i, &lp) in self.lp_row.iter().enumerate() {
                acc += lp.exp();
                if u < acc {
                    a = i;
                    break;
                }
            }
            out.actions.push(a);
            out.log_probs.push(self.lp_row[a] as f32);
        }
        Ok(out)
    }

    /// Stores one time step of all `n_envs` environments: the observations the actions were taken in,
    /// whether each is the first of an episode, what [`Ppo::act`] gave and the rewards received.
    pub fn store(&mut self, obs: ObsRef<'_>, starts: &[bool], act: &Act, rewards: &[f32]) -> std::result::Result<(), String> {
        let r = &mut self.rollout;
        let (n, ol) = (r.n_envs, r.obs_len);
        if r.is_full() {
            return Err(format!("PPO rollout is full ({} steps): update first", r.n_steps));
        }
        if starts.len() != n || rewards.len() != n || act.actions.len() != n || act.log_probs.len() != n || act.values.len() != n {
            return Err(format!("PPO store: need {n} starts, rewards, actions, log-probs and values"));
        }
        let at = r.steps * n;
        match obs {
            ObsRef::U8(x) if !r.obs_u8.is_empty() && x.len() == n * ol => r.obs_u8[at * ol..(at + n) * ol].copy_from_slice(x),
            ObsRef::F32(x) if !r.obs_f32.is_empty() && x.len() == n * ol => r.obs_f32[at * ol..(at + n) * ol].copy_from_slice(x),
            _ => return Err(format!("PPO store: need {n} observations of {ol} values of the network's dtype")),
        }
        // The step's held values are acting's where its observations are the ones the last act saw.
        self.held_acted[r.steps] = !self.acted_obs.is_empty() && matches!(obs, ObsRef::U8(x) if x == self.acted_obs.as_slice());
        self.acted_obs.clear();
        for e in 0..n {
            r.actions[at + e] = act.actions[e] as u32;
            r.log_probs[at + e] = act.log_probs[e];
            r.values[at + e] = act.values[e];
            r.rewards[at + e] = rewards[e];
            r.starts[at + e] = starts[e];
        }
        r.steps += 1;
        r.finished = false;
        self.env_steps += n as u64;
        Ok(())
    }

    /// Computes advantages and returns of the full rollout, bootstrapping from the observations after it.
    pub fn finish_rollout(&mut self, last_obs: ObsRef<'_>, last_starts: &[bool]) -> Result<()> {
        if !self.rollout.is_full() {
            bail!("PPO rollout holds {} of {} steps", self.rollout.steps, self.rollout.n_steps);
        }
        let (_, last_values) = self.logits_values(last_obs, self.cfg.n_envs)?;
        if last_starts.len() != self.cfg.n_envs {
            bail!("PPO: need {} last starts", self.cfg.n_envs);
        }
        let r = &mut self.rollout;
        gae_into(&r.rewards, &r.values, &r.starts, &last_values, last_starts, self.cfg.gamma, self.cfg.gae_lambda, &mut r.advantages);
        for ((ret, &a), &v) in r.returns.iter_mut().zip(&r.advantages).zip(&r.values) {
            *ret = a + v;
        }
        r.finished = true;
        Ok(())
    }

    /// One PPO update of the full rollout and then clears it ([`Ppo::finish_rollout`] + [`Ppo::optimise`]).
    pub fn update(&mut self, last_obs: ObsRef<'_>, last_starts: &[bool]) -> Result<PpoStats> {
        self.finish_rollout(last_obs, last_starts)?;
        let s = self.optimise()?;
        self.rollout.clear();
        self.held_acted.fill(false);
        Ok(s)
    }

    /// Fills the minibatch scratch with the rollout's rows `idx[start..start + m]`.
    fn gather(&mut self, start: usize, m: usize) {
        let r = &self.rollout;
        let ol = r.obs_len;
        for (k, &i) in self.idx[start..start + m].iter().enumerate() {
            if r.obs_u8.is_empty() {
                self.mb_f32[k * ol..(k + 1) * ol].copy_from_slice(&r.obs_f32[i * ol..(i + 1) * ol]);
            } else {
                self.mb_u8[k * ol..(k + 1) * ol].copy_from_slice(&r.obs_u8[i * ol..(i + 1) * ol]);
            }
            self.mb_actions[k] = r.actions[i];
            self.mb_lp[k] = r.log_probs[i];
            self.mb_adv[k] = r.advantages[i];
            self.mb_ret[k] = r.returns[i];
            self.mb_val[k] = r.values[i];
        }
        let row = self.cnn.as_ref().map_or(0, |c| c.dims().held_len());
        if row > 0 && !self.held.is_empty() {
            grow(&mut self.mb_held, m * row);
            for (k, &i) in self.idx[start..start + m].iter().enumerate() {
                self.mb_held[k * row..(k + 1) * row].copy_from_slice(&self.held[i * row..(i + 1) * row]);
            }
        }
        if self.cfg.norm_adv {
            normalize_advantages(&mut self.mb_adv[..m]);
        }
    }

    /// The loss of the first `m` scratch rows.
    fn scratch_loss(&self, m: usize) -> Result<PpoLoss> {
        let ol = self.net.obs_len();
        let obs = if self.mb_u8.is_empty() { ObsRef::F32(&self.mb_f32[..m * ol]) } else { ObsRef::U8(&self.mb_u8[..m * ol]) };
        let (logits, values) = self.net.forward_with(obs, m, &mut self.patches.borrow_mut())?;
        let t = |x: &[f32]| Tensor::from_slice(&x[..m], m, &self.device);
        let actions = Tensor::from_slice(&self.mb_actions[..m], m, &self.device)?;
        let mut l = ppo_loss(&logits, &values, &actions, &t(&self.mb_lp)?, &t(&self.mb_adv)?, &t(&self.mb_ret)?, &t(&self.mb_val)?, &LossCoefs::from_config(&self.cfg))?;
        if let Some(bc) = self.bc.as_ref().filter(|_| self.bc_active()) {
            let (teacher, _) = bc.teacher.forward_with(obs, m, &mut Vec::new())?;
            let kl = softmax_kl(&teacher.detach(), &logits, 1.0)?;
            l.total = (l.total + (&kl * bc.lambda as f64)?)?;
            l.bc_kl = Some(kl.to_scalar::<f32>()?);
        }
        Ok(l)
    }

    /// Whether minibatches take the written-out CNN update ([`crate::ppo::grad`]): the Nature CNN of one
    /// column (PackNet's masks included), a progressive network's columns or a CompoNet's, unless
    /// [`Ppo::set_autograd`] asked for candle's autograd.
    fn written_out(&self) -> bool {
        !self.autograd && matches!(self.cfg.network, PpoNetwork::NatureCnn)
    }

    /// One minibatch step on the first `m` scratch rows through candle's autograd.
    fn autograd_step(&mut self, m: usize, vars: &[Var]) -> Result<MinibatchStep> {
        let l = self.scratch_loss(m)?;
        let mut grads = l.total.backward()?;
        // Adam multiplies every gradient by its mask too: masking first only keeps the held weights out of
        // the norm.
        if self.opt.has_masks() && !self.cfg.clip_before_masks {
            self.opt.mask_gradients(&mut grads)?;
        }
        let grad_norm = clip_grad_norm(&mut grads, vars, self.cfg.max_grad_norm)?;
        self.opt.step(&grads)?;
        let loss = LossValues {
            total: l.total.to_scalar()?,
            policy: l.policy.to_scalar()?,
            value: l.value.to_scalar()?,
            entropy: l.entropy.to_scalar()?,
            approx_kl: l.approx_kl,
            clip_frac: l.clip_frac,
        };
        Ok(MinibatchStep { loss, grad_norm, bc_kl: l.bc_kl })
    }

    /// The same step through the written-out CNN forward and backward passes ([`crate::ppo::grad`]), the
    /// loss's gradient from [`ppo_loss_and_grad`] (and the BC term's from [`softmax_kl_and_grad`]).
    fn written_out_step(&mut self, m: usize) -> Result<MinibatchStep> {
        let ol = self.net.obs_len();
        let obs = &self.mb_u8[..m * ol];
        let teacher = match self.bc.as_ref().filter(|_| self.bc_active()) {
            Some(bc) => Some((bc.teacher.forward_with(ObsRef::U8(obs), m, &mut self.patches.borrow_mut())?.0.flatten_all()?.to_vec1::<f32>()?, bc.lambda)),
            None => None,
        };
        let cnn = cnn_buffers(&mut self.cnn, &self.net, self.cfg.minibatch_size().max(m));
        let parallel = self.update_threads > 1;
        let (mut loss, bc_kl) = {
            let read = VarsRead::of(self.net.all_vars());
            let p = cnn_params(&read)?;
            let row = cnn.dims().held_len();
            cnn.forward(&p, obs, m, parallel, (row > 0).then(|| &self.mb_held[..m * row]));
            let (logits, values, d_logits, d_values) = cnn.outputs_and_grads(m);
            let coefs = LossCoefs::from_config(&self.cfg);
            let (lp, adv, ret, val) = (&self.mb_lp[..m], &self.mb_adv[..m], &self.mb_ret[..m], &self.mb_val[..m]);
            let loss = ppo_loss_and_grad(logits, values, &self.mb_actions[..m], lp, adv, ret, val, &coefs, d_logits, d_values);
            let bc_kl = teacher.map(|(t, lambda)| (softmax_kl_and_grad(&t, logits, self.net.actions(), 1.0, lambda, d_logits), lambda));
            cnn.backward(&p, obs, m, parallel);
            (loss, bc_kl)
        };
        if let Some((kl, lambda)) = bc_kl {
            loss.total += lambda * kl;
        }
        // PackNet's masks, PyTorch's clip_grad_norm_ over what trains (or over everything, masks after:
        // `clip_before_masks`; Adam applies them), then Adam (the read locks are dropped).
        let grads = cnn.grads_mut();
        if !self.cfg.clip_before_masks {
            self.opt.mask_slices(&mut grads[..])?;
        }
        let grad_norm = clip_grad_norm_slices(&mut grads[..], self.cfg.max_grad_norm);
        self.opt.set_parallel(self.update_threads > 1);
        self.opt.step_slices(&grads[..])?;
        Ok(MinibatchStep { loss, grad_norm, bc_kl: bc_kl.map(|(kl, _)| kl) })
    }

    /// Minibatches through candle's autograd (`true`) or, where it applies, the written-out CNN update
    /// (`false`, the default): the reference the written-out update is tested against, and slower.
    pub fn set_autograd(&mut self, on: bool) {
        self.autograd = on;
    }

    /// Threads of the written-out CNN update (clamped to 1..=2; the result does not depend on it).
    pub fn set_update_threads(&mut self, threads: usize) {
        self.update_threads = threads.clamp(1, 2);
    }

    pub fn update_threads(&self) -> usize {
        self.update_threads
    }

    /// `update_epochs` passes of shuffled minibatches over the finished rollout, with the annealed learning
    /// rate, one Adam step per minibatch after global grad-norm clipping. Keeps the rollout.
    pub fn optimise(&mut self) -> Result<PpoStats> {
        if !self.rollout.finished {
            bail!("PPO: finish the rollout (advantages) before optimising");
        }
        let lr = if self.cfg.anneal_lr {
            let frac = 1.0 - (self.schedule_updates.min(self.total_updates) as f64) / self.total_updates as f64;
            frac * self.cfg.learning_rate
        } else {
            self.cfg.learning_rate
        };
        self.opt.set_learning_rate(lr);
        let (b, mb) = (self.cfg.batch_size(), self.cfg.minibatch_size());
        let vars = self.net.vars();
        let mut sums = [0f64; 7];
        let mut bc_sum: Option<f64> = None;
        let mut count = 0usize;
        let cnn = if self.written_out() { Some(cnn_buffers(&mut self.cnn, &self.net, mb)) } else { None };
        if let Some(cnn) = cnn.filter(|c| c.dims().held_len() > 0) {
            // The held columns' outputs of the whole rollout, once: a minibatch then runs the training column
            // alone, with its adapters or module over its rows of them. Acting's, where every step has them
            // under the same held parameters; else made here (overwriting them).
            let row = cnn.dims().held_len();
            let read = VarsRead::of(self.net.all_vars());
            let p = cnn_params(&read)?;
            let acted = self.held.len() == b * row && self.held_acted.iter().all(|&a| a) && self.held_acted_fingerprint == Some(cnn.held_fingerprint(&p));
            if !acted {
                self.held.resize(b * row, 0.0);
                cnn.held_outputs(&p, &self.rollout.obs_u8[..b * self.net.obs_len()], b, &mut self.held, self.update_threads > 1);
            }
        } else {
            self.held.clear();
        }
        for _ in 0..self.cfg.update_epochs {
            for i in (1..b).rev() {
                let j = self.rng.below(i as u64 + 1) as usize;
                self.idx.swap(i, j);
            }
            for start in (0..b).step_by(mb) {
                self.gather(start, mb);
                let s = if self.written_out() { self.written_out_step(mb)? } else { self.autograd_step(mb, &vars)? };
                for (sum, v) in sums.iter_mut().zip([s.loss.total, s.loss.policy, s.loss.value, s.loss.entropy, s.loss.approx_kl, s.loss.clip_frac]) {
                    *sum += v as f64;
                }
                sums[6] += s.grad_norm;
                if let Some(kl) = s.bc_kl {
                    *bc_sum.get_or_insert(0.0) += kl as f64;
                }
                count += 1;
            }
        }
        self.schedule_updates += 1;
        self.updates += 1;
        let m = |i: usize| (sums[i] / count as f64) as f32;
        Ok(PpoStats {
            loss: m(0),
            policy_loss: m(1),
            value_loss: m(2),
            entropy: m(3),
            approx_kl: m(4),
            clip_frac: m(5),
            grad_norm: m(6),
            learning_rate: lr,
            explained_variance: explained_variance(&self.rollout.values, &self.rollout.returns),
            bc_kl: bc_sum.map(|s| (s / count as f64) as f32),
        })
    }

    /// The loss over the whole finished rollout under the current network (advantages normalised over
    /// the whole batch when `norm_adv`), without any step: what [`Ppo::optimise`] lowers. One forward over
    /// the whole rollout (for the paper's CNN and batch, about 0.5 GB of first-layer patches).
    pub fn rollout_loss(&mut self) -> Result<PpoLoss> {
        if !self.rollout.finished {
            bail!("PPO: finish the rollout before computing its loss");
        }
        let b = self.cfg.batch_size();
        let saved: Vec<usize> = self.idx.clone();
        self.idx.iter_mut().enumerate().for_each(|(i, x)| *x = i);
        let mb = self.cfg.minibatch_size();
        // The scratch holds one minibatch: grow it for the whole batch.
        let ol = self.net.obs_len();
        if self.mb_u8.is_empty() {
            self.mb_f32.resize(b * ol, 0.0);
        } else {
            self.mb_u8.resize(b * ol, 0);
        }
        for v in [&mut self.mb_lp, &mut self.mb_adv, &mut self.mb_ret, &mut self.mb_val] {
            v.resize(b, 0.0);
        }
        self.mb_actions.resize(b, 0);
        self.gather(0, b);
        let l = self.scratch_loss(b);
        self.idx = saved;
        for v in [&mut self.mb_lp, &mut self.mb_adv, &mut self.mb_ret, &mut self.mb_val] {
            v.truncate(mb);
        }
        self.mb_actions.truncate(mb);
        self.mb_u8.truncate(mb * ol);
        self.mb_f32.truncate(mb * ol);
        l
    }

    /// The parameters as plain data ([`PolicyNet::parameter_shapes`] names).
    pub fn parameters(&self) -> Result<Vec<NamedParam>> {
        self.net.named_parameters()
    }

    /// Loads every parameter (names and shapes of [`Ppo::parameters`]); the optimiser's moments, the
    /// rollout and the counters are kept ([`Ppo::reset_optimizer`]).
    pub fn load_parameters(&mut self, params: &[NamedParam]) -> std::result::Result<(), String> {
        self.net.load_named_parameters(params)
    }

    /// A fresh Adam (zero moments, step 0) on the current values.
    pub fn reset_optimizer(&mut self) -> Result<()> {
        self.opt = Self::make_adam(&self.cfg, &self.net)?;
        Ok(())
    }

    /// Fresh weights (those [`Ppo::new`] draws with `seed`) and a fresh Adam. The rollout, the generator,
    /// the counters and the learning-rate schedule are kept.
    pub fn reinitialize(&mut self, seed: u64) -> std::result::Result<(), String> {
        let mut seeds = Rng::new(seed);
        self.net = self.net.like(&mut Rng::new(seeds.next_u64()))?;
        self.reset_optimizer().map_err(|e| e.to_string())
    }
}

/// `1 - Var(returns - values) / Var(returns)` (NaN when the returns do not vary).
pub fn explained_variance(values: &[f32], returns: &[f32]) -> f32 {
    let n = values.len() as f64;
    let var = |x: &mut dyn Iterator<Item = f64>| {
        let v: Vec<f64> = x.collect();
        let m = v.iter().sum::<f64>() / n;
        v.iter().map(|x| (x - m).powi(2)).sum::<f64>() / n
    };
    let vr = var(&mut returns.iter().map(|&x| x as f64));
    if vr == 0.0 {
        return f32::NAN;
    }
    let vd = var(&mut returns.iter().zip(values).map(|(&r, &v)| (r - v) as f64));
    (1.0 - vd / vr) as f32
}


impl Policy for PolicyNet {
    fn spec(&self) -> NetSpec {
        self.net_spec()
    }

    /// The argmax of the logits, lowest index on ties (as the ONNX export's `greedy_action`).
    fn actions(&self, obs: ObsRef<'_>, n: usize, out: &mut ActionBatch) -> std::result::Result<(), String> {
        let logits = self.logits(obs, n)?.expect("a categorical policy has logits");
        *out = ActionBatch::Discrete(logits.chunks_exact(self.actions).map(argmax).collect());
        Ok(())
    }

    fn logits(&self, obs: ObsRef<'_>, n: usize) -> std::result::Result<Option<Vec<f32>>, String> {
        let (logits, _) = self.forward(obs, n).map_err(learner::err)?;
        logits.flatten_all().and_then(|l| l.to_vec1()).map(Some).map_err(learner::err)
    }

    fn parameters(&self) -> std::result::Result<Vec<NamedParam>, String> {
        self.named_parameters().map_err(learner::err)
    }

    fn onnx(&self, metadata: &[(String, String)]) -> std::result::Result<fame_onnx::Model, crate::export::ExportError> {
        ppo_policy_onnx(self, metadata)
    }

    fn into_any(self: Box<Self>) -> Box<dyn std::any::Any> {
        self
    }
}

/// [`Ppo`] as the pipeline drives it: the last [`Ppo::act`] and which observations begin an episode are
/// kept between acting and storing, an update runs when the rollout is full, and its statistics (and the
/// BC term's KL at the first and last update) are kept for the progress lines.
pub struct PpoLearner {
    ppo: Ppo,
    act: Act,
    starts: Vec<bool>,
    stats: Option<PpoStats>,
    bc_kl: Option<(f32, f32)>,
}

impl PpoLearner {
    pub fn new(ppo: Ppo) -> Self {
        let n = ppo.cfg.n_envs;
        PpoLearner { ppo, act: Act::default(), starts: vec![true; n], stats: None, bc_kl: None }
    }

}

impl Learner for PpoLearner {
    fn n_envs(&self) -> usize {
        self.ppo.cfg.n_envs
    }

    fn policy_spec(&self) -> NetSpec {
        self.ppo.net.net_spec()
    }

    fn policy(&self) -> std::result::Result<Box<dyn Policy>, String> {
        let net = &self.ppo.net;
        let copy = net.like(&mut Rng::new(0))?;
        copy.copy_from(net).map_err(learner::err)?;
        Ok(Box::new(copy))
    }

    fn act(&mut self, obs: ObsRef<'_>, n: usize) -> std::result::Result<ActionBatch, String> {
        self.act = self.ppo.act(obs, n).map_err(learner::err)?;
        Ok(ActionBatch::Discrete(self.act.actions.clone()))
    }

    fn observe(&mut self, step: &Transitions<'_>, now: ObsRef<'_>, starts: &[bool]) -> std::result::Result<(), String> {
        self.ppo.store(step.obs, &self.starts, &self.act, step.rewards)?;
        self.starts.copy_from_slice(starts);
        if self.ppo.rollout().is_full() {
            let stats = self.ppo.update(now, starts).map_err(learner::err)?;
            if let Some(kl) = stats.bc_kl {
                self.bc_kl.get_or_insert((kl, kl)).1 = kl;
            }
            self.stats = Some(stats);
        }
        Ok(())
    }

    /// PPO learns on-policy: the warm-up candidates' steps train nothing.
    fn remember(&mut self, _step: &Transitions<'_>) -> std::result::Result<(), String> {
        Ok(())
    }

    fn begin_training(&mut self, steps: u64) {
        self.ppo.restart_schedule(steps);
        self.starts.iter_mut().for_each(|s| *s = true);
    }

    fn continue_from(&mut self, params: &[NamedParam]) -> std::result::Result<(), String> {
        self.ppo.load_parameters(params)
    }

    fn set_train_masks(&mut self, masks: &learner::TrainMasks) -> std::result::Result<(), String> {
        let names = self.ppo.net.parameter_shapes().into_iter().map(|(n, _)| n).collect();
        learner::set_train_masks(&mut [(&mut self.ppo.opt, names)], masks)
    }

    fn start_from_meta(&mut self, meta: Box<dyn Policy>, bc: Bc) -> std::result::Result<(), String> {
        let teacher = *meta.into_any().downcast::<PolicyNet>().map_err(|_| "the meta policy is not a PPO policy".to_string())?;
        self.ppo.set_bc(Some(PpoBc { teacher, lambda: bc.lambda, until_env_step: bc.steps }))
    }

    fn checkpoint(&self) -> std::result::Result<(NetSpec, Vec<NamedParam>), String> {
        Ok((self.ppo.net.net_spec(), self.ppo.parameters().map_err(learner::err)?))
    }

    fn status(&self) -> String {
        let upd = self.stats.as_ref().map_or(String::new(), |s| {
            let bc = s.bc_kl.map_or(String::new(), |kl| format!(", BC {kl:.3}"));
            format!(", entropy {:.3}, kl {:.4}{bc}", s.entropy, s.approx_kl)
        });
        format!(", {} updates{upd}", self.ppo.updates())
    }

    fn summary(&self) -> String {
        let bc = self.bc_kl.map_or(String::new(), |(a, b)| {
            let (steps, weight) = self.ppo.bc.as_ref().map_or((0, 0.0), |b| (b.until_env_step, b.lambda));
            format!(", BC towards meta for {steps} steps at weight {weight}: KL {a:.3} -> {b:.3}")
        });
        format!(", {} updates{bc}", self.ppo.updates())
    }

    fn as_any_mut(&mut self) -> &mut dyn std::any::Any {
        self
    }
}

/// The policy's ONNX graph (the names and metadata keys every policy export shares: [`crate::export`]).
pub use onnx::ppo_policy_onnx;

#[cfg(test)]
mod tests {
    use super::*;
    use crate::columns::Composition;

    /// Acting's held values, kept by `store`, are the ones the update would make of the rollout (but for
    /// rounding: acting's products take fewer rows), and an update takes them; with the parameters loaded
    /// anew mid-rollout (so the held columns changed since its first act) it makes them again.
    #[test]
    fn acting_hands_the_update_the_held_columns_values_while_their_parameters_stay() {
        for composition in [Composition::Progressive, Composition::ProgressiveTrunk, Composition::CompoNet] {
            let (shape, a) = ([4usize, 44, 52], 4usize);
            let ol: usize = shape.iter().product();
            let cfg = PpoConfig { n_envs: 2, n_steps: 4, update_epochs: 1, n_minibatches: 2, total_steps: 1 << 20, columns: 3, composition, ..PpoConfig::paper() };
            let mut p = Ppo::new(cfg.clone(), &shape, a, 9).unwrap();
            let other = Ppo::new(cfg.clone(), &shape, a, 10).unwrap().parameters().unwrap();
            let mut rng = Rng::new(4);
            let mut frames = |n: usize| -> Vec<u8> { (0..n * ol).map(|_| rng.below(256) as u8).collect() };
            for reload in [false, true] {
                for t in 0..cfg.n_steps {
                    if reload && t == 2 {
                        p.load_parameters(&other).unwrap();
                    }
                    let obs = frames(2);
                    let act = p.act(ObsRef::U8(&obs), 2).unwrap();
                    p.store(ObsRef::U8(&obs), &[t == 0; 2], &act, &[1.0, 0.0]).unwrap();
                }
                assert!(p.held_acted.iter().all(|&x| x), "{composition:?}: every step's held values from acting");
                let acted = p.held.clone();
                let b = cfg.batch_size();
                let mut made = vec![0f32; acted.len()];
                {
                    let cnn = cnn_buffers(&mut p.cnn, &p.net, cfg.minibatch_size());
                    let read = VarsRead::of(p.net.all_vars());
                    cnn.held_outputs(&cnn_params(&read).unwrap(), &p.rollout.obs_u8[..b * ol], b, &mut made, false);
                }
                if reload {
                    p.update(ObsRef::U8(&frames(2)), &[false; 2]).unwrap();
                    assert!(acted != made, "{composition:?}: the reload changed the held columns");
                    assert_eq!(p.held, made, "{composition:?}: the update made the held values again");
                } else {
                    let scale = made.iter().fold(1f32, |m, x| m.max(x.abs()));
                    let diff = acted.iter().zip(&made).fold(0f32, |m, (x, y)| m.max((x - y).abs()));
                    assert!(diff <= 1e-5 * scale, "{composition:?}: acting's held values differ by {diff} (scale {scale})");
                    // A mark on them shows which the update used: acting's stay, made ones would overwrite it.
                    p.held[0] += 1.0;
                    p.update(ObsRef::U8(&frames(2)), &[false; 2]).unwrap();
                    assert_eq!(p.held[0], acted[0] + 1.0, "{composition:?}: the update took acting's");
                }
            }
        }
    }
}
