//! DQN for MinAtar, as the FAME paper's fast learner uses it, with the original MinAtar settings as a
//! second preset.
//!
//! Update rule (one update every `update_every` environment steps once the replay buffer holds at least
//! `max(batch_size, learning_starts)` transitions; a batch drawn uniformly with replacement):
//!
//! ```text
//! y_i   = r_i + (1 - terminated_i) * gamma * max_a Q_target(s'_i, a)
//! loss  = mean_i L(Q(s_i, a_i) - y_i)          L = d^2 (MSE) or Huber(delta)
//! ```
//!
//! Only `terminated` stops the bootstrap: a transition cut by a time limit (`truncated`) is stored as not
//! terminated and bootstraps from its next state. The target network is a hard copy of the online network,
//! made at construction and every `target_update_every` environment steps. The optimiser is Adam
//! ([`crate::adam::Adam`]: in place, PyTorch's Adam with weight decay 0, bit-identical to candle-nn's `AdamW`
//! with weight decay 0).
//!
//! Meta warm-up by behaviour cloning (paper section 3.1.2): while a [`BcRegulariser`] is set, the loss of a
//! batch of states `s` is `TD + lambda * mean_s KL(pi_meta(.|s) || softmax(Q(s, .) / tau))`, with
//! `pi_meta = softmax(Q_meta / tau)` of a fixed teacher network, until a given environment step.
//!
//! With a prior network set ([`Dqn::set_prior`], PT-DQN's permanent network), every `Q` above is `prior +
//! online` and every `Q_target` is `prior + target` (in the loss, the targets and the behaviour actions;
//! [`Dqn::q_values`] and [`Dqn::target_q_values`] stay the online and target networks' own); only the online
//! network learns.
//!
//! Gradient steps run through the network's forward and backward passes written out ([`grad`]);
//! [`Dqn::loss_on`] computes the same loss with candle's tensor ops, the reference the tests hold them to.

//!
//! Beside it: its network ([`net`]), the network's forward and backward passes written out ([`grad`]) and
//! its ONNX graph ([`onnx`]).

pub mod grad;
pub mod net;
pub mod onnx;

use candle_core::{Device, Result, Tensor};
use fame_envs::{ActionBatch, Env, ObsRef, Space};

use crate::adam::{Adam, AdamParams};
use crate::learner::{self, Bc, Learner, NetSpec, Policy, Transitions};
use crate::maths::{argmax, softmax_kl, softmax_kl_and_grad};
use crate::params::NamedParam;
use crate::replay::ReplayBuffer;
use crate::rng::Rng;
use grad::{Activations, Gradients, ParamsRead};
use net::{im2col_hwc, QNet, QNetConfig};

/// Which network.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum NetPreset {
    /// Conv 3x3 32 channels, 256 hidden ([`QNetConfig::paper`]).
    Paper,
    /// Conv 3x3 16 channels, 128 hidden ([`QNetConfig::minatar`]).
    MinAtar,
    /// Conv 3x3 `conv_channels`, `hidden` units (PT-DQN's half-size networks).
    Sized { conv_channels: usize, hidden: usize },
}

impl NetPreset {
    /// The network of this preset for `(h, w, c)` byte observations and `actions` actions.
    pub fn qnet(&self, h: usize, w: usize, c: usize, actions: usize) -> QNetConfig {
        match *self {
            NetPreset::Paper => QNetConfig::paper(h, w, c, actions),
            NetPreset::MinAtar => QNetConfig::minatar(h, w, c, actions),
            NetPreset::Sized { conv_channels, hidden } => QNetConfig { conv_channels, hidden, ..QNetConfig::paper(h, w, c, actions) },
        }
    }

    /// The preset's network with half its convolution channels and hidden units.
    pub fn halved(&self) -> NetPreset {
        let full = self.qnet(10, 10, 1, 1);
        NetPreset::Sized { conv_channels: (full.conv_channels / 2).max(1), hidden: (full.hidden / 2).max(1) }
    }
}

/// Exploration rate as a function of the environment steps taken so far.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Epsilon {
    Constant(f64),
    /// `start` for the first `after` environment steps, then from `start` to `end` linearly over
    /// `steps` steps, then `end`.
    Linear { start: f64, end: f64, steps: u64, after: u64 },
}

impl Epsilon {
    pub fn value(&self, step: u64) -> f64 {
        match *self {
            Epsilon::Constant(e) => e,
            Epsilon::Linear { start, end, steps, after } => {
                let t = step.saturating_sub(after);
                if step < after {
                    start
                } else if steps == 0 || t >= steps {
                    end
                } else {
                    start + (end - start) * (t as f64 / steps as f64)
                }
            }
        }
    }
}

/// The per-sample TD loss.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum TdLoss {
    /// `d^2`, averaged (PyTorch `mse_loss`).
    Mse,
    /// `0.5 d^2` for `|d| <= delta`, `delta (|d| - 0.5 delta)` beyond, averaged (PyTorch `huber_loss`;
    /// `delta = 1` is `smooth_l1_loss`).
    Huber { delta: f32 },
}

/// Settings of a DQN learner.
#[derive(Clone, Debug, PartialEq)]
pub struct DqnConfig {
    pub net: NetPreset,
    pub batch_size: usize,
    pub replay_capacity: usize,
    /// Updates start once the buffer holds `max(batch_size, learning_starts)` transitions.
    pub learning_starts: usize,
    /// One update every this many environment steps.
    pub update_every: u64,
    /// Hard copy of the online network into the target network every this many environment steps.
    pub target_update_every: u64,
    pub gamma: f32,
    pub epsilon: Epsilon,
    pub loss: TdLoss,
    pub lr: f64,
    pub adam_beta1: f64,
    pub adam_beta2: f64,
    pub adam_eps: f64,
}

impl DqnConfig {
    /// The FAME paper's fast learner on MinAtar (its public code's settings, `MinAtar/FAME.py`; docs/FIDELITY.md):
    /// paper network, batch 64, replay 100,000, updates from 64 samples on, one update per step, target
    /// copy every 1,000 steps, gamma 0.99, epsilon 0.1 constant, MSE, Adam lr 1e-5 (PyTorch's Adam
    /// defaults otherwise: betas 0.9/0.999, eps 1e-8).
    pub fn paper() -> Self {
        DqnConfig {
            net: NetPreset::Paper,
            batch_size: 64,
            replay_capacity: 100_000,
            learning_starts: 64,
            update_every: 1,
            target_update_every: 1_000,
            gamma: 0.99,
            epsilon: Epsilon::Constant(0.1),
            loss: TdLoss::Mse,
            lr: 1e-5,
            adam_beta1: 0.9,
            adam_beta2: 0.999,
            adam_eps: 1e-8,
        }
    }

    /// The paper's meta learner's learning rate (1e-3) with otherwise the paper's settings.
    pub fn paper_meta_lr() -> Self {
        DqnConfig { lr: 1e-3, ..Self::paper() }
    }

    /// The original MinAtar DQN (Young & Tian 2019, `examples/dqn.py` of the `minatar` package):
    /// 16-channel / 128-unit network, batch 32, replay 100,000, replay start 5,000, one update per
    /// step, target copy every 1,000 steps, gamma 0.99, uniform random actions for the first 5,000
    /// steps, then epsilon linear 1.0 -> 0.1 over 100,000 steps, Huber (smooth L1) loss, lr 2.5e-4.
    /// Differences: that script uses centred RMSprop with momentum (alpha 0.95, momentum 0.95, eps 0.01),
    /// this preset uses Adam with the same learning rate (RMSprop is not implemented here); it samples a
    /// batch without replacement, this buffer with replacement.
    pub fn minatar_original() -> Self {
        DqnConfig {
            net: NetPreset::MinAtar,
            batch_size: 32,
            replay_capacity: 100_000,
            learning_starts: 5_000,
            update_every: 1,
            target_update_every: 1_000,
            gamma: 0.99,
            epsilon: Epsilon::Linear { start: 1.0, end: 0.1, steps: 100_000, after: 5_000 },
            loss: TdLoss::Huber { delta: 1.0 },
            lr: 2.5e-4,
            adam_beta1: 0.9,
            adam_beta2: 0.999,
            adam_eps: 1e-8,
        }
    }

    /// A preset by name: `paper`, `paper-meta-lr`, `minatar`.
    pub fn preset(name: &str) -> std::result::Result<Self, String> {
        match name {
            "paper" => Ok(Self::paper()),
            "paper-meta-lr" => Ok(Self::paper_meta_lr()),
            "minatar" => Ok(Self::minatar_original()),
            other => Err(format!("unknown DQN preset `{other}`: use paper, paper-meta-lr or minatar")),
        }
    }
}

/// One transition as plain data (for [`Dqn::loss_on`]).
#[derive(Clone, Copy, Debug)]
pub struct Transition<'a> {
    pub obs: &'a [u8],
    pub action: usize,
    pub reward: f32,
    pub next_obs: &'a [u8],
    pub terminated: bool,
}

/// TD targets `y_i = r_i + (1 - terminated_i) * gamma * max_a next_q[i, a]`, `next_q` row-major
/// `(n, actions)`. Writes `out[..n]`.
pub fn td_targets(rewards: &[f32], terminated: &[bool], next_q: &[f32], actions: usize, gamma: f32, out: &mut [f32]) {
    let n = rewards.len();
    assert_eq!(terminated.len(), n);
    assert_eq!(next_q.len(), n * actions);
    for i in 0..n {
        let row = &next_q[i * actions..(i + 1) * actions];
        let max = row.iter().copied().fold(f32::NEG_INFINITY, f32::max);
        out[i] = rewards[i] + if terminated[i] { 0.0 } else { gamma * max };
    }
}

/// `softmax(q / tau)` into `out` (numerically stable); `tau > 0`.
pub fn softmax_with_temperature(q: &[f32], tau: f32, out: &mut [f32]) {
    assert!(tau > 0.0, "softmax temperature must be > 0, got {tau}");
    let max = q.iter().copied().fold(f32::NEG_INFINITY, f32::max);
    let mut sum = 0.0f64;
    for (o, &x) in out.iter_mut().zip(q) {
        let e = (((x - max) / tau) as f64).exp();
        *o = e as f32;
        sum += e;
    }
    for o in out.iter_mut() {
        *o = (*o as f64 / sum) as f32;
    }
}

/// The TD loss (mean over the batch) of Q-values `q (n, A)` at the taken `actions` against `targets`, and
/// its gradient `dL/dQ` written into `d_q` (zero except at the taken actions).
pub fn td_loss_and_grad(loss: TdLoss, q: &[f32], actions: &[usize], targets: &[f32], d_q: &mut [f32]) -> f32 {
    let n = actions.len();
    let a = q.len() / n.max(1);
    d_q.fill(0.0);
    let mut total = 0.0f64;
    for (k, (&action, &y)) in actions.iter().zip(targets).enumerate() {
        let d = q[k * a + action] - y;
        let (value, slope) = match loss {
            TdLoss::Mse => (d * d, 2.0 * d),
            TdLoss::Huber { delta } if d.abs() <= delta => (0.5 * d * d, d),
            TdLoss::Huber { delta } => (delta * (d.abs() - 0.5 * delta), delta * d.signum()),
        };
        total += value as f64;
        d_q[k * a + action] = slope / n as f32;
    }
    (total / n as f64) as f32
}

/// The behaviour-cloning term of the meta warm-up: a fixed teacher network (the meta learner), its weight
/// `lambda`, the softmax temperature `tau`, and the environment step from which it is no longer applied.
pub struct BcRegulariser {
    pub teacher: QNet,
    pub lambda: f32,
    pub tau: f32,
    pub until_env_step: u64,
}

/// A fixed network whose Q-values are added to the online and the target network's: the learner then
/// trains a correction `Q = prior + online` (PT-DQN's transient network over its permanent one,
/// [`crate::baselines::ptdqn`]). The prior gets no gradient; its owner changes it between updates.
struct Prior {
    net: QNet,
    act: Activations,
    next_act: Activations,
    // prior + online on the states, prior + target on the next states: (n, A) each.
    q: Vec<f32>,
    next_q: Vec<f32>,
}

impl Prior {
    fn new(net: QNet, capacity: usize) -> Self {
        let cfg = *net.config();
        Prior { act: Activations::new(&cfg, capacity), next_act: Activations::new(&cfg, capacity), q: vec![0.0; capacity * cfg.actions], next_q: vec![0.0; capacity * cfg.actions], net }
    }
}

/// `a + b` elementwise into `out` (resized to their length), returned.
fn sum_into<'a>(a: &[f32], b: &[f32], out: &'a mut Vec<f32>) -> &'a [f32] {
    out.clear();
    out.extend(a.iter().zip(b).map(|(x, y)| x + y));
    out
}

/// A DQN learner: online and target networks, Adam, replay buffer, exploration.
pub struct Dqn {
    cfg: DqnConfig,
    net_cfg: QNetConfig,
    device: Device,
    online: QNet,
    target: QNet,
    opt: Adam,
    replay: ReplayBuffer,
    rng: Rng,
    env_steps: u64,
    updates: u64,
    bc: Option<BcRegulariser>,
    prior: Option<Prior>,
    // Scratch, sized at construction (no allocation per step on the Rust side; candle allocates its
    // tensors).
    idx: Vec<usize>,
    obs_b: Vec<u8>,
    next_b: Vec<u8>,
    actions_b: Vec<usize>,
    rewards_b: Vec<f32>,
    term_b: Vec<bool>,
    targets_b: Vec<f32>,
    one_hot: Vec<f32>,
    patches: Vec<f32>,
    next_patches: Vec<f32>,
    patch1: Vec<f32>,
    q1: Vec<f32>,
    online_act: Activations,
    target_act: Activations,
    teacher_act: Activations,
    grads: Gradients,
    d_q: Vec<f32>,
    update_threads: usize,
}

impl Dqn {
    /// A learner for observations of HWC shape `obs_shape` (bytes) and `actions` discrete actions.
    /// `seed` fixes the initial weights, the exploration and the replay sampling.
    /// Sets single-threaded candle unless the environment says otherwise ([`crate::init_threads`]).
    pub fn new(cfg: DqnConfig, obs_shape: [usize; 3], actions: usize, seed: u64) -> Result<Self> {
        crate::init_threads();
        assert!(cfg.batch_size > 0 && cfg.update_every > 0 && cfg.target_update_every > 0, "DqnConfig: zero batch, update_every or target_update_every");
        let [h, w, c] = obs_shape;
        let net_cfg = cfg.net.qnet(h, w, c, actions);
        let device = Device::Cpu;
        let mut seeds = Rng::new(seed);
        let mut init_rng = Rng::new(seeds.next_u64());
        let online = QNet::new(net_cfg, &mut init_rng, &device)?;
        let target = QNet::new(net_cfg, &mut init_rng, &device)?;
        target.copy_from(&online)?;
        let opt = Self::make_optimizer(&cfg, &online)?;
        let replay = ReplayBuffer::new(cfg.replay_capacity, net_cfg.obs_len(), 1, seeds.next_u64());
        let rng = Rng::new(seeds.next_u64());
        let b = cfg.batch_size;
        let ol = net_cfg.obs_len();
        let pl = net_cfg.positions() * net_cfg.patch_len();
        Ok(Dqn {
            idx: vec![0; b],
            obs_b: vec![0; b * ol],
            next_b: vec![0; b * ol],
            actions_b: vec![0; b],
            rewards_b: vec![0.0; b],
            term_b: vec![false; b],
            targets_b: vec![0.0; b],
            one_hot: vec![0.0; b * actions],
            patches: vec![0.0; b * pl],
            next_patches: vec![0.0; b * pl],
            patch1: vec![0.0; pl],
            q1: vec![0.0; actions],
            online_act: Activations::new(&net_cfg, b),
            target_act: Activations::new(&net_cfg, b),
            teacher_act: Activations::new(&net_cfg, b),
            grads: Gradients::new(&net_cfg, b),
            d_q: vec![0.0; b * actions],
            update_threads: crate::linalg::default_update_threads(),
            cfg,
            net_cfg,
            device,
            online,
            target,
            opt,
            replay,
            rng,
            env_steps: 0,
            updates: 0,
            bc: None,
            prior: None,
        })
    }

    /// A learner for an environment with a `Box` observation `(H, W, C)` of bytes and a `Discrete`
    /// action space (native MinAtar).
    pub fn for_env(cfg: DqnConfig, env: &dyn Env, seed: u64) -> std::result::Result<Self, String> {
        let shape = match env.observation_space() {
            Space::Box { shape, .. } if shape.len() == 3 => [shape[0], shape[1], shape[2]],
            other => return Err(format!("DQN needs an (H, W, C) box observation; `{}` has {other:?}", env.id())),
        };
        let actions = match env.action_space() {
            Space::Discrete { n } => *n as usize,
            other => return Err(format!("DQN needs a discrete action space; `{}` has {other:?}", env.id())),
        };
        Self::new(cfg, shape, actions, seed).map_err(|e| e.to_string())
    }

    fn make_optimizer(cfg: &DqnConfig, net: &QNet) -> Result<Adam> {
        Adam::new(
            net.vars().to_vec(),
            AdamParams {
                lr: cfg.lr,
                beta1: cfg.adam_beta1,
                beta2: cfg.adam_beta2,
                eps: cfg.adam_eps,
                weight_decay: 0.0,
            },
        )
    }

    pub fn config(&self) -> &DqnConfig {
        &self.cfg
    }
    pub fn net_config(&self) -> &QNetConfig {
        &self.net_cfg
    }
    pub fn env_steps(&self) -> u64 {
        self.env_steps
    }
    pub fn updates(&self) -> u64 {
        self.updates
    }
    pub fn replay(&self) -> &ReplayBuffer {
        &self.replay
    }
    /// The online network (for exports).
    pub fn online(&self) -> &QNet {
        &self.online
    }
    /// The exploration rate of the next behaviour action.
    pub fn epsilon(&self) -> f64 {
        self.cfg.epsilon.value(self.env_steps)
    }

    fn patches_tensor(&self, data: &[f32], n: usize) -> Result<Tensor> {
        Tensor::from_slice(data, (n * self.net_cfg.positions(), self.net_cfg.patch_len()), &self.device)
    }

    /// Q-values of the online network for `n` observations (`obs.len() == n * H * W * C`), row-major
    /// `(n, actions)`.
    pub fn q_values(&self, obs: &[u8], n: usize) -> Result<Vec<f32>> {
        self.online.q_values(obs, n)
    }

    /// Q-values of the target network, as [`Dqn::q_values`].
    pub fn target_q_values(&self, obs: &[u8], n: usize) -> Result<Vec<f32>> {
        self.target.q_values(obs, n)
    }

    fn q1(&mut self, obs: &[u8]) -> Result<()> {
        im2col_hwc(&self.net_cfg, obs, 1, &mut self.patch1);
        let t = self.patches_tensor(&self.patch1, 1)?;
        let mut q = self.online.forward_patches(&t)?;
        if let Some(prior) = &self.prior {
            q = (q + prior.net.forward_patches(&t)?)?;
        }
        let v: Vec<f32> = q.flatten_all()?.to_vec1()?;
        self.q1.copy_from_slice(&v);
        Ok(())
    }

    /// The greedy action `argmax_a Q(obs, a)` (the lowest index among ties).
    pub fn greedy_action(&mut self, obs: &[u8]) -> Result<usize> {
        self.q1(obs)?;
        Ok(argmax(&self.q1))
    }

    /// The behaviour action: uniform random with probability [`Dqn::epsilon`], else greedy.
    pub fn behaviour_action(&mut self, obs: &[u8]) -> Result<usize> {
        if self.rng.uniform() < self.epsilon() {
            Ok(self.rng.below(self.net_cfg.actions as u64) as usize)
        } else {
            self.greedy_action(obs)
        }
    }

    /// The policy distribution `softmax(Q(obs, .) / tau)`.
    pub fn policy(&mut self, obs: &[u8], tau: f32) -> Result<Vec<f32>> {
        self.q1(obs)?;
        let mut out = vec![0.0; self.net_cfg.actions];
        softmax_with_temperature(&self.q1, tau, &mut out);
        Ok(out)
    }

    /// Records one environment step and, when due, updates the network and copies the target.
    /// `terminated` is the environment's `terminated` only (never `truncated`). Returns the loss of
    /// the update made at this step, if any.
    pub fn observe(&mut self, obs: &[u8], action: usize, reward: f32, next_obs: &[u8], terminated: bool) -> Result<Option<f32>> {
        self.replay.push(obs, &[action as u32], reward, next_obs, terminated);
        self.env_steps += 1;
        let mut loss = None;
        let ready = self.replay.len() >= self.cfg.batch_size.max(self.cfg.learning_starts);
        if ready && self.env_steps.is_multiple_of(self.cfg.update_every) {
            loss = Some(self.update()?);
        }
        if self.env_steps.is_multiple_of(self.cfg.target_update_every) {
            self.sync_target()?;
        }
        Ok(loss)
    }

    /// Stores a transition in the replay buffer without counting an environment step or updating (the
    /// warm-up's evaluation steps, which go into the new task's buffer).
    pub fn remember(&mut self, obs: &[u8], action: usize, reward: f32, next_obs: &[u8], terminated: bool) {
        self.replay.push(obs, &[action as u32], reward, next_obs, terminated);
    }

    /// One gradient step on a batch drawn from the replay buffer. Returns the loss before the step.
    pub fn update(&mut self) -> Result<f32> {
        let b = self.cfg.batch_size;
        let ol = self.net_cfg.obs_len();
        self.replay.sample_indices(&mut self.idx);
        for (k, &i) in self.idx.iter().enumerate() {
            self.obs_b[k * ol..(k + 1) * ol].copy_from_slice(self.replay.obs(i));
            self.next_b[k * ol..(k + 1) * ol].copy_from_slice(self.replay.next_obs(i));
            self.actions_b[k] = self.replay.action(i)[0] as usize;
            self.rewards_b[k] = self.replay.reward(i);
            self.term_b[k] = self.replay.terminated(i);
        }
        self.gradient_step(b)
    }

    /// One Adam step on the first `n` transitions in the scratch buffers. Returns the loss before the step.
    fn gradient_step(&mut self, n: usize) -> Result<f32> {
        let loss = self.gradients(n)?;
        self.opt.set_parallel(self.update_threads > 1);
        self.opt.step_slices(&self.grads.as_slices())?;
        self.updates += 1;
        Ok(loss)
    }

    /// The loss of the first `n` transitions in the scratch buffers and its parameter gradients (into
    /// `self.grads`), through the hand-written forward and backward passes of [`crate::dqn::grad`]: the
    /// same loss as [`Dqn::loss_on`], which is candle's (the tests compare both).
    fn gradients(&mut self, n: usize) -> Result<f32> {
        let cfg = self.net_cfg;
        let a = cfg.actions;
        let pl = cfg.positions() * cfg.patch_len();
        let ol = cfg.obs_len();
        im2col_hwc(&cfg, &self.obs_b[..n * ol], n, &mut self.patches[..n * pl]);
        im2col_hwc(&cfg, &self.next_b[..n * ol], n, &mut self.next_patches[..n * pl]);
        let (patches, next_patches) = (&self.patches[..n * pl], &self.next_patches[..n * pl]);
        let bc = self.bc.as_ref().filter(|bc| self.env_steps < bc.until_env_step);
        let (target, online) = (ParamsRead::of(&self.target), ParamsRead::of(&self.online));
        let teacher = bc.map(|bc| ParamsRead::of(&bc.teacher));
        let (target_params, params) = (target.params()?, online.params()?);
        let teacher_params = teacher.as_ref().map(ParamsRead::params).transpose()?;
        let (prior_read, mut prior_act, mut prior_next_act, mut prior_sums) = match self.prior.as_mut() {
            Some(Prior { net, act, next_act, q, next_q }) => (Some(ParamsRead::of(net)), Some(act), Some(next_act), Some((q, next_q))),
            None => (None, None, None, None),
        };
        let prior_params = prior_read.as_ref().map(ParamsRead::params).transpose()?;
        let (target_act, online_act, teacher_act) = (&mut self.target_act, &mut self.online_act, &mut self.teacher_act);
        // The target network's pass on the next states beside the online (and teacher) passes on the states;
        // a prior's passes on each side.
        crate::linalg::join(
            self.update_threads > 1,
            || {
                grad::forward(&cfg, &target_params, next_patches, n, target_act);
                if let (Some(pp), Some(act)) = (&prior_params, prior_next_act.as_deref_mut()) {
                    grad::forward(&cfg, pp, next_patches, n, act);
                }
            },
            || {
                grad::forward(&cfg, &params, patches, n, online_act);
                if let Some(tp) = &teacher_params {
                    grad::forward(&cfg, tp, patches, n, teacher_act);
                }
                if let (Some(pp), Some(act)) = (&prior_params, prior_act.as_deref_mut()) {
                    grad::forward(&cfg, pp, patches, n, act);
                }
            },
        );
        let (mut next_q, mut q) = (self.target_act.q(&cfg, n), self.online_act.q(&cfg, n));
        if let (Some(act), Some(next_act), Some((sum, next_sum))) = (prior_act, prior_next_act, prior_sums.take()) {
            next_q = sum_into(next_q, next_act.q(&cfg, n), next_sum);
            q = sum_into(q, act.q(&cfg, n), sum);
        }
        td_targets(&self.rewards_b[..n], &self.term_b[..n], next_q, a, self.cfg.gamma, &mut self.targets_b[..n]);
        let d_q = &mut self.d_q[..n * a];
        let mut loss = td_loss_and_grad(self.cfg.loss, q, &self.actions_b[..n], &self.targets_b[..n], d_q);
        if let Some(&BcRegulariser { lambda, tau, .. }) = bc {
            let teacher_q = self.teacher_act.q(&cfg, n);
            loss += lambda * softmax_kl_and_grad(teacher_q, q, a, tau, lambda, d_q);
        }
        grad::backward(&cfg, &params, patches, n, &self.online_act, d_q, &mut self.grads, self.update_threads > 1);
        Ok(loss)
    }

    /// The loss tensor of the first `n` transitions in the scratch buffers.
    fn scratch_loss(&mut self, n: usize) -> Result<Tensor> {
        let a = self.net_cfg.actions;
        let pl = self.net_cfg.positions() * self.net_cfg.patch_len();
        let ol = self.net_cfg.obs_len();
        im2col_hwc(&self.net_cfg, &self.obs_b[..n * ol], n, &mut self.patches[..n * pl]);
        im2col_hwc(&self.net_cfg, &self.next_b[..n * ol], n, &mut self.next_patches[..n * pl]);
        // Targets from the target network, without gradient.
        let next_patches = self.patches_tensor(&self.next_patches[..n * pl], n)?;
        let mut next_q = self.target.forward_patches(&next_patches)?.detach();
        if let Some(prior) = &self.prior {
            next_q = (next_q + prior.net.forward_patches(&next_patches)?.detach())?;
        }
        let next_q: Vec<f32> = next_q.flatten_all()?.to_vec1()?;
        td_targets(&self.rewards_b[..n], &self.term_b[..n], &next_q, a, self.cfg.gamma, &mut self.targets_b[..n]);
        self.one_hot[..n * a].fill(0.0);
        for k in 0..n {
            self.one_hot[k * a + self.actions_b[k]] = 1.0;
        }
        let patches = self.patches_tensor(&self.patches[..n * pl], n)?;
        let mut q = self.online.forward_patches(&patches)?;
        if let Some(prior) = &self.prior {
            q = (q + prior.net.forward_patches(&patches)?.detach())?;
        }
        let mask = Tensor::from_slice(&self.one_hot[..n * a], (n, a), &self.device)?;
        let q_sa = (&q * mask)?.sum(1)?;
        let y = Tensor::from_slice(&self.targets_b[..n], n, &self.device)?;
        let d = (q_sa - y)?;
        let td = match self.cfg.loss {
            TdLoss::Mse => d.sqr()?.mean_all()?,
            TdLoss::Huber { delta } => {
                let abs = d.abs()?;
                let quad = abs.minimum(delta)?;
                let lin = (abs - &quad)?;
                ((quad.sqr()? * 0.5)? + (lin * delta as f64)?)?.mean_all()?
            }
        };
        match &self.bc {
            Some(bc) if self.env_steps < bc.until_env_step => {
                let teacher = bc.teacher.forward_patches(&patches)?.detach();
                let kl = softmax_kl(&teacher, &q, bc.tau)?;
                td + (kl * bc.lambda as f64)?
            }
            _ => Ok(td),
        }
    }

    fn fill_scratch(&mut self, batch: &[Transition<'_>]) {
        let n = batch.len();
        let ol = self.net_cfg.obs_len();
        let a = self.net_cfg.actions;
        let pl = self.net_cfg.positions() * self.net_cfg.patch_len();
        if n > self.actions_b.len() {
            self.obs_b.resize(n * ol, 0);
            self.next_b.resize(n * ol, 0);
            self.actions_b.resize(n, 0);
            self.rewards_b.resize(n, 0.0);
            self.term_b.resize(n, false);
            self.targets_b.resize(n, 0.0);
            self.one_hot.resize(n * a, 0.0);
            self.patches.resize(n * pl, 0.0);
            self.next_patches.resize(n * pl, 0.0);
            self.online_act = Activations::new(&self.net_cfg, n);
            self.target_act = Activations::new(&self.net_cfg, n);
            self.teacher_act = Activations::new(&self.net_cfg, n);
            self.grads = Gradients::new(&self.net_cfg, n);
            self.d_q.resize(n * a, 0.0);
            if let Some(prior) = self.prior.take() {
                self.prior = Some(Prior::new(prior.net, n));
            }
        }
        for (k, t) in batch.iter().enumerate() {
            assert!(t.action < a, "action {} out of range (actions {a})", t.action);
            self.obs_b[k * ol..(k + 1) * ol].copy_from_slice(t.obs);
            self.next_b[k * ol..(k + 1) * ol].copy_from_slice(t.next_obs);
            self.actions_b[k] = t.action;
            self.rewards_b[k] = t.reward;
            self.term_b[k] = t.terminated;
        }
    }

    /// The TD loss of the given transitions under the current networks, without a gradient step.
    pub fn loss_on(&mut self, batch: &[Transition<'_>]) -> Result<f32> {
        self.fill_scratch(batch);
        self.scratch_loss(batch.len())?.to_scalar::<f32>()
    }

    /// The TD targets of the given transitions under the current target network.
    pub fn targets_on(&mut self, batch: &[Transition<'_>]) -> Result<Vec<f32>> {
        self.fill_scratch(batch);
        self.scratch_loss(batch.len())?;
        Ok(self.targets_b[..batch.len()].to_vec())
    }

    /// One gradient step on the given transitions (not the replay buffer). Returns the loss before it.
    pub fn update_on(&mut self, batch: &[Transition<'_>]) -> Result<f32> {
        self.fill_scratch(batch);
        self.gradient_step(batch.len())
    }

    /// Hard copy of the online network into the target network.
    pub fn sync_target(&mut self) -> Result<()> {
        self.target.copy_from(&self.online)
    }

    /// The online network's parameters as plain data (name, shape, values).
    pub fn parameters(&self) -> Result<Vec<NamedParam>> {
        self.online.named_parameters()
    }

    /// The target network's parameters as plain data.
    pub fn target_parameters(&self) -> Result<Vec<NamedParam>> {
        self.target.named_parameters()
    }

    /// Loads the online network from plain data and copies it into the target network. The optimiser
    /// state, the replay buffer and the step counters are kept ([`Dqn::reset_optimizer`] for a fresh Adam).
    pub fn load_parameters(&mut self, params: &[NamedParam]) -> std::result::Result<(), String> {
        self.online.load_named_parameters(params)?;
        self.sync_target().map_err(|e| e.to_string())
    }

    /// A fresh Adam (zero moments, step count 0) on the current weights.
    pub fn reset_optimizer(&mut self) -> Result<()> {
        self.opt = Self::make_optimizer(&self.cfg, &self.online)?;
        Ok(())
    }

    /// Fresh weights (drawn with `seed`), target copied, fresh Adam. The replay buffer and the step
    /// counters are kept ([`Dqn::clear_replay`] empties the buffer, as the paper does at a task switch).
    pub fn reinitialize(&mut self, seed: u64) -> Result<()> {
        let mut rng = Rng::new(Rng::new(seed).next_u64());
        self.online = QNet::new(self.net_cfg, &mut rng, &self.device)?;
        self.target = QNet::new(self.net_cfg, &mut rng, &self.device)?;
        self.target.copy_from(&self.online)?;
        self.reset_optimizer()
    }

    /// Sets (or, with None, removes) the behaviour-cloning term of the meta warm-up. The teacher must have
    /// this learner's network shape.
    pub fn set_bc(&mut self, bc: Option<BcRegulariser>) -> std::result::Result<(), String> {
        if let Some(b) = &bc {
            if b.teacher.config() != &self.net_cfg {
                return Err(format!("BC teacher network {:?} differs from the learner's {:?}", b.teacher.config(), self.net_cfg));
            }
        }
        self.bc = bc;
        Ok(())
    }

    /// Sets the prior: a fixed network of this learner's shape whose Q-values are added to the online and
    /// the target network's in acting, in the TD targets and in the loss (see [`Prior`]).
    pub fn set_prior(&mut self, net: QNet) -> std::result::Result<(), String> {
        if net.config() != &self.net_cfg {
            return Err(format!("prior network {:?} differs from the learner's {:?}", net.config(), self.net_cfg));
        }
        self.prior = Some(Prior::new(net, self.actions_b.len()));
        Ok(())
    }

    /// The prior network, if one is set.
    pub fn prior(&self) -> Option<&QNet> {
        self.prior.as_ref().map(|p| &p.net)
    }

    /// Whether the next update adds the behaviour-cloning term.
    pub fn bc_active(&self) -> bool {
        self.bc.as_ref().is_some_and(|b| self.env_steps < b.until_env_step)
    }

    /// Empties the replay buffer (memory kept).
    pub fn clear_replay(&mut self) {
        self.replay.clear();
    }

    /// Threads of a gradient step: 1, or 2 (the default on machines with two cores or more) to run the
    /// target and online forward passes, and the hidden layer's two backward products, side by side. The
    /// parameters after a step are the same either way.
    pub fn set_update_threads(&mut self, threads: usize) {
        self.update_threads = threads.clamp(1, 2);
    }

    pub fn update_threads(&self) -> usize {
        self.update_threads
    }
}

impl Policy for QNet {
    fn spec(&self) -> NetSpec {
        NetSpec::QNet(*self.config())
    }

    fn actions(&self, obs: ObsRef<'_>, n: usize, out: &mut ActionBatch) -> std::result::Result<(), String> {
        let ObsRef::U8(obs) = obs else {
            return Err("a Q-network policy takes byte observations; the task gives floats".into());
        };
        let q = self.q_values(obs, n).map_err(learner::err)?;
        *out = ActionBatch::Discrete(q.chunks(self.config().actions).map(argmax).collect());
        Ok(())
    }

    fn parameters(&self) -> std::result::Result<Vec<NamedParam>, String> {
        self.named_parameters().map_err(learner::err)
    }

    fn onnx(&self, metadata: &[(String, String)]) -> std::result::Result<fame_onnx::Model, crate::export::ExportError> {
        onnx::qnet_onnx(self, metadata)
    }

    fn into_any(self: Box<Self>) -> Box<dyn std::any::Any> {
        self
    }
}

/// DQN steps one environment; the meta policy that wins the warm-up becomes its BC teacher.
impl Learner for Dqn {
    fn n_envs(&self) -> usize {
        1
    }

    fn policy_spec(&self) -> NetSpec {
        NetSpec::QNet(self.net_cfg)
    }

    fn policy(&self) -> std::result::Result<Box<dyn Policy>, String> {
        Ok(Box::new(self.online.duplicate().map_err(learner::err)?))
    }

    fn act(&mut self, obs: ObsRef<'_>, n: usize) -> std::result::Result<ActionBatch, String> {
        let mut actions = Vec::with_capacity(n);
        for i in 0..n {
            let ObsRef::U8(o) = obs.row(i, n) else { return Err(learner::mismatch("behaviour action", "DQN")) };
            actions.push(self.behaviour_action(o).map_err(learner::err)?);
        }
        Ok(ActionBatch::Discrete(actions))
    }

    fn observe(&mut self, step: &Transitions<'_>, _now: ObsRef<'_>, _starts: &[bool]) -> std::result::Result<(), String> {
        byte_transitions(step, "training step", "DQN", |o, a, r, next, term| self.observe(o, a, r, next, term).map(|_| ()))
    }

    fn remember(&mut self, step: &Transitions<'_>) -> std::result::Result<(), String> {
        byte_transitions(step, "stored transition", "DQN", |o, a, r, next, term| {
            self.remember(o, a, r, next, term);
            Ok(())
        })
    }

    fn continue_from(&mut self, params: &[NamedParam]) -> std::result::Result<(), String> {
        self.load_parameters(params)
    }

    fn set_train_masks(&mut self, masks: &learner::TrainMasks) -> std::result::Result<(), String> {
        let names = self.net_cfg.parameter_shapes().into_iter().map(|(n, _)| n.to_string()).collect();
        learner::set_train_masks(&mut [(&mut self.opt, names)], masks)
    }

    fn start_from_meta(&mut self, meta: Box<dyn Policy>, bc: Bc) -> std::result::Result<(), String> {
        let teacher = *meta.into_any().downcast::<QNet>().map_err(|_| "the meta policy is not a Q-network".to_string())?;
        let until_env_step = self.env_steps + bc.steps;
        self.set_bc(Some(BcRegulariser { teacher, lambda: bc.lambda, tau: bc.tau, until_env_step }))
    }

    fn checkpoint(&self) -> std::result::Result<(NetSpec, Vec<NamedParam>), String> {
        Ok((NetSpec::QNet(self.net_cfg), self.parameters().map_err(learner::err)?))
    }

    fn as_any_mut(&mut self) -> &mut dyn std::any::Any {
        self
    }
}

/// Calls `f` on every transition of a vector step of byte observations and discrete actions (the steps DQN
/// and PT-DQN learn from); `what` and `algo` name them in the error of a step of another kind.
pub(crate) fn byte_transitions(
    step: &Transitions<'_>,
    what: &str,
    algo: &str,
    mut f: impl FnMut(&[u8], usize, f32, &[u8], bool) -> Result<()>,
) -> std::result::Result<(), String> {
    let n = step.n();
    let ActionBatch::Discrete(actions) = step.actions else { return Err(learner::mismatch(what, algo)) };
    for (i, &a) in actions.iter().enumerate().take(n) {
        let (ObsRef::U8(o), ObsRef::U8(next)) = (step.obs.row(i, n), step.next_obs.row(i, n)) else {
            return Err(learner::mismatch(what, algo));
        };
        f(o, a, step.rewards[i], next, step.terminated[i]).map_err(learner::err)?;
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The hand-written gradients of the whole update loss (TD under MSE and Huber, with and without the BC
    /// term) equal candle's autograd of [`Dqn::loss_on`]'s loss on the same batch.
    #[test]
    fn hand_written_gradients_equal_candles_autograd_of_the_loss() {
        let dev = Device::Cpu;
        let cases = [(TdLoss::Mse, false, false), (TdLoss::Huber { delta: 1.0 }, false, false), (TdLoss::Mse, true, false), (TdLoss::Huber { delta: 1.0 }, false, true)];
        for (loss, with_bc, with_prior) in cases {
            let cfg = DqnConfig { loss, ..DqnConfig::paper() };
            let mut dqn = Dqn::new(cfg, [10, 10, 4], 3, 5).unwrap();
            if with_bc {
                let teacher = QNet::new(dqn.net_cfg, &mut Rng::new(9), &dev).unwrap();
                dqn.set_bc(Some(BcRegulariser { teacher, lambda: 0.7, tau: 0.5, until_env_step: 1 })).unwrap();
            }
            if with_prior {
                dqn.set_prior(QNet::new(dqn.net_cfg, &mut Rng::new(10), &dev).unwrap()).unwrap();
            }
            let mut rng = Rng::new(3);
            let obs: Vec<Vec<u8>> = (0..13).map(|_| (0..400).map(|_| (rng.uniform() < 0.3) as u8).collect()).collect();
            let batch: Vec<Transition<'_>> = (0..12)
                .map(|i| Transition {
                    obs: &obs[i],
                    action: i % 3,
                    reward: (i % 4) as f32 - 1.0,
                    next_obs: &obs[i + 1],
                    terminated: i % 5 == 0,
                })
                .collect();
            dqn.fill_scratch(&batch);
            let n = batch.len();
            let candle_loss = dqn.scratch_loss(n).unwrap();
            let store = candle_loss.backward().unwrap();
            let loss = dqn.gradients(n).unwrap();
            let want = candle_loss.to_scalar::<f32>().unwrap();
            assert!((loss - want).abs() <= 1e-5 * want.abs().max(1.0), "{loss:?}/{with_bc}: loss {loss} vs candle {want}");
            for (var, got) in dqn.online.vars().iter().zip(dqn.grads.as_slices()) {
                let want: Vec<f32> = store.get(var.as_tensor()).unwrap().flatten_all().unwrap().to_vec1().unwrap();
                let scale = want.iter().fold(0f32, |m, x| m.max(x.abs())).max(1e-3);
                for (g, w) in got.iter().zip(&want) {
                    assert!((g - w).abs() <= 2e-5 * scale + 1e-7, "{loss:?}/bc {with_bc}/prior {with_prior}: gradient {g} vs candle {w}");
                }
            }
        }
    }
}
