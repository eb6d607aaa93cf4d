//! Soft actor-critic for Meta-World, as the FAME paper's fast learner uses it (its public code's settings,
//! `Metaworld/agent/sac.py`, docs/FIDELITY.md; the structure follows CleanRL's `sac_continuous_action.py`).
//!
//! Networks (parameters in PyTorch's `(out, in)` layout, orthogonal weights, zero biases):
//!
//! ```text
//! actor:   obs -> fc1 (256) -> ReLU -> fc2 (256) -> ReLU -> fc_mean (A)      = mu
//!                                                        -> fc_logstd (A)    = x
//!          log_std = min + 0.5 (max - min) (tanh(x) + 1)   in [min, max] = [-5, 2]   (CleanRL's rescaling)
//!          u = mu + exp(log_std) * eps,  eps ~ N(0, I);    a = tanh(u) in (-1, 1)^A
//! q1, q2:  concat(obs, a) -> fc1 (256) -> ReLU -> fc2 (256) -> ReLU -> fc3 (1)
//! ```
//!
//! Log-probability of a squashed action (change of variables through `tanh`, no `+1e-6` fudge):
//!
//! ```text
//! log pi(a|s) = sum_i [ log N(u_i; mu_i, sigma_i) - log(1 - tanh(u_i)^2) ]
//! log(1 - tanh(u)^2) = 2 (log 2 - u - softplus(-2u))          (the numerically stable form)
//! ```
//!
//! One update (CleanRL's order; every environment step once the buffer holds
//! `max(batch_size, learning_starts)` transitions; a batch drawn uniformly with replacement):
//!
//! ```text
//! alpha   = exp(log_alpha)                                        (value before this update)
//! a' ~ pi(.|s'),  y = r + gamma (1 - terminated) (min(Q1'(s',a'), Q2'(s',a')) - alpha log pi(a'|s'))
//! critic  = mean (Q1(s,a) - y)^2 + mean (Q2(s,a) - y)^2           -> Adam step of q1, q2
//! a ~ pi(.|s) (reparameterised), with the critics just updated:
//! actor   = mean (alpha log pi(a|s) - min(Q1(s,a), Q2(s,a)))      -> Adam step of the actor
//! alpha_l = -mean (log_alpha (log pi(a|s) + target_entropy))      -> Adam step of log_alpha
//! target  <- tau online + (1 - tau) target                        (both critics, every update)
//! ```
//!
//! The temperature loss is on `log_alpha` (the SAC paper's / Stable-Baselines3's form; CleanRL multiplies
//! by `alpha` instead, which has the same sign of gradient) and uses the `log pi` of the actor loss's sample,
//! drawn before the actor's step (CleanRL draws a fresh one after it). Only `terminated` stops the bootstrap:
//! a transition cut by a time limit is stored as not terminated. Actions are in `[-1, 1]^A`; a caller whose
//! environment has other bounds maps them (Meta-World's action space is `[-1, 1]^4`). The paper's training
//! reward scaling (Meta-World rewards divided by 500) is the caller's: [`Sac::observe`] stores the reward
//! it is given.
//!
//! Randomness comes from [`crate::rng::Rng`] only (initial weights, random actions, action noise, replay
//! sampling), so a seed fixes a run (candle single-threaded, [`crate::init_threads`]).

mod config;
pub(crate) mod grad;
mod held;
mod maths;
mod net;
mod onnx;

use candle_core::{Device, Result, Tensor, Var};
use fame_envs::{ActionBatch, Env, ObsRef, Space};

use grad::{concat_rows, ActorLayers, CompoLayers, CriticLayers, SacTapes};
use held::HeldMeans;
use crate::componet::ModuleLayers;
use crate::componet_grad::ModuleDense;
use net::{load_named, named, targets};
use crate::layer::Layer;

use crate::adam::{Adam, AdamParams};
use crate::learner::{self, Bc, Learner, NetSpec, Policy, Transitions};
use crate::linalg::{join, Dense, VarsRead};
use crate::params::{load_params, NamedParam};
pub use crate::replay::ContinuousReplay;
use crate::rng::Rng;

pub use config::SacConfig;
pub use maths::{
    bounded_log_std, bounded_log_std_t, polyak_update, sac_td_targets, softplus, squashed_gaussian_log_prob, squashed_gaussian_log_prob_f64,
    tanh_log_det_jacobian,
};
pub use net::{Actor, ActorSpec, Critic};

/// The variables `read` holds, taken in order as layers' slices: each layer's weight, then its bias if it has one.
struct LayerSlices<'a, 'r> {
    read: &'a VarsRead<'r>,
    next: usize,
}

impl<'a> LayerSlices<'a, '_> {
    fn dense(&mut self, l: &Layer) -> Result<Dense<'a>> {
        let w = self.read.slice(self.next)?;
        let b = if l.vars().len() == 2 { self.read.slice(self.next + 1)? } else { &[] };
        self.next += l.vars().len();
        Ok(Dense { w, b, inputs: l.inputs(), outputs: l.outputs() })
    }
}

/// The layers as slices of the variables `read` holds (weight and bias of each layer, in order).
fn dense_layers<'a, const K: usize>(layers: [&Layer; K], read: &'a VarsRead<'_>) -> Result<[Dense<'a>; K]> {
    let mut slices = LayerSlices { read, next: 0 };
    let out = layers.iter().map(|l| slices.dense(l)).collect::<Result<Vec<_>>>()?;
    Ok(out.try_into().unwrap_or_else(|_| unreachable!("K layers")))
}

/// The actor's layers as slices of `read`, which holds [`Actor::written_out_vars`] (in the order of
/// [`Actor::written_out_layers`]).
fn actor_layers<'a>(actor: &Actor, read: &'a VarsRead<'_>) -> Result<ActorLayers<'a>> {
    let (layers, mut slices) = (actor.written_out_layers(), LayerSlices { read, next: 0 });
    let mut layers = layers.into_iter();
    let mut next = || slices.dense(layers.next().expect("a layer of written_out_layers"));
    let own = [next()?, next()?, next()?, next()?];
    let held = if actor.laterals.is_empty() { Vec::new() } else { (0..actor.held.len()).map(|_| Ok((next()?, next()?))).collect::<Result<_>>()? };
    // A module's internal policy and heads, then its output layer unless given.
    fn module<'a>(m: &ModuleLayers, output: Option<Dense<'a>>, next: &mut impl FnMut() -> Result<Dense<'a>>) -> Result<ModuleDense<'a>> {
        let policy = m.policy.iter().map(|_| next()).collect::<Result<_>>()?;
        let heads = [next()?, next()?, next()?, next()?, next()?];
        Ok(ModuleDense { policy, heads: Some(heads), output: match output { Some(o) => o, None => next()? } })
    }
    let compo = match &actor.module {
        None => None,
        Some(m) => {
            let last = module(m, Some(own[2]), &mut next)?;
            let first = [next()?, next()?, next()?];
            let held = actor.held[1..].iter().map(|c| module(c.module.as_ref().expect("a held CompoNet module after the first"), None, &mut next)).collect::<Result<_>>()?;
            Some(CompoLayers { first, held, last })
        }
    };
    Ok(ActorLayers { own, held, compo })
}

fn critic_layers<'a>(critic: &Critic, read: &'a VarsRead<'_>) -> Result<CriticLayers<'a>> {
    dense_layers(critic.layers(), read)
}

/// What both halves of a written-out update share: the batch's size `n` (means are over the whole batch), the
/// temperature, the discount, the actor's log-std bounds and the observation and action widths.
struct UpdateConsts {
    n: usize,
    alpha: f32,
    gamma: f32,
    log_std: (f32, f32),
    od: usize,
    ad: usize,
}

/// One half of a written-out update's batch: its rows of the scratch buffers.
#[derive(Clone, Copy)]
struct HalfBatch<'a> {
    obs: &'a [f32],
    next_obs: &'a [f32],
    act: &'a [f32],
    rewards: &'a [f32],
    term: &'a [bool],
    eps_next: &'a [f32],
    eps_cur: &'a [f32],
    /// A CompoNet actor's held modules' means `Phi` of `obs` and of `next_obs`, from the replay's cache.
    held_obs: Option<&'a [f32]>,
    held_next: Option<&'a [f32]>,
    rows: usize,
}

/// The critics' step on one half: its TD targets into `y`, both critics' gradients into `t.critic_grads`.
/// Returns the half's sum of squared errors of both critics.
fn critic_half(
    t: &mut SacTapes,
    b: HalfBatch<'_>,
    actor: &ActorLayers<'_>,
    targets: &[(CriticLayers<'_>, CriticLayers<'_>)],
    (q1, q2): &(CriticLayers<'_>, CriticLayers<'_>),
    c: &UpdateConsts,
    y: &mut [f32],
) -> f64 {
    let ((od, ad), rows, (lmin, lmax)) = ((c.od, c.ad), b.rows, c.log_std);
    t.grow_batch(rows, od, ad);
    t.actor.forward(actor, b.next_obs, rows, b.eps_next, lmin, lmax, b.held_next);
    concat_rows(b.next_obs, od, &t.actor.action, ad, rows, &mut t.next_x);
    for (k, (c1, c2)) in targets.iter().enumerate() {
        t.c1.forward(c1, &t.next_x, rows);
        t.c2.forward(c2, &t.next_x, rows);
        for (i, v) in t.next_v[..rows].iter_mut().enumerate() {
            let m = t.c1.q[i].min(t.c2.q[i]);
            *v = if k == 0 { m } else { *v + m };
        }
    }
    if targets.len() > 1 {
        t.next_v[..rows].iter_mut().for_each(|v| *v /= targets.len() as f32);
    }
    let v = &t.next_v[..rows];
    sac_td_targets(b.rewards, b.term, v, v, &t.actor.log_prob[..rows], c.alpha, c.gamma, y);
    concat_rows(b.obs, od, b.act, ad, rows, &mut t.x);
    t.c1.forward(q1, &t.x, rows);
    t.c2.forward(q2, &t.x, rows);
    let mut sum = 0.0f64;
    for (tape, d_q) in [(&t.c1, &mut t.d_q1), (&t.c2, &mut t.d_q2)] {
        for i in 0..rows {
            let d = tape.q[i] - y[i];
            sum += (d * d) as f64;
            d_q[i] = 2.0 * d / c.n as f32;
        }
    }
    let (g1, g2) = t.critic_grads.split_at_mut(6);
    t.c1.backward(q1, &t.x, rows, &t.d_q1, Some(g1), None);
    t.c2.backward(q2, &t.x, rows, &t.d_q2, Some(g2), None);
    sum
}

/// The actor's step on one half, against the updated critics: the actor's gradients into `t.actor_grads`.
/// Returns the half's sums of the loss terms, of `log pi` and of `min(Q1, Q2)`.
fn actor_half(t: &mut SacTapes, b: HalfBatch<'_>, actor: &ActorLayers<'_>, (q1, q2): &(CriticLayers<'_>, CriticLayers<'_>), c: &UpdateConsts) -> [f64; 3] {
    let ((od, ad), rows, (lmin, lmax)) = ((c.od, c.ad), b.rows, c.log_std);
    t.actor.forward(actor, b.obs, rows, b.eps_cur, lmin, lmax, b.held_obs);
    concat_rows(b.obs, od, &t.actor.action, ad, rows, &mut t.xa);
    t.c1.forward(q1, &t.xa, rows);
    t.c2.forward(q2, &t.xa, rows);
    let (mut loss, mut sum_lp, mut sum_q) = (0.0f64, 0.0f64, 0.0f64);
    let share = 1.0 / c.n as f32;
    for i in 0..rows {
        let (a, b) = (t.c1.q[i], t.c2.q[i]);
        let q = a.min(b);
        let lp = t.actor.log_prob[i];
        loss += (lp * c.alpha - q) as f64;
        sum_lp += lp as f64;
        sum_q += q as f64;
        // dL/dq = -1/n to the critic that gave the minimum (half each on a tie, as candle's `minimum`).
        let (w1, w2) = if a < b { (1.0, 0.0) } else if b < a { (0.0, 1.0) } else { (0.5, 0.5) };
        t.d_q1[i] = -share * w1;
        t.d_q2[i] = -share * w2;
    }
    t.c1.backward(q1, &t.xa, rows, &t.d_q1, None, Some(&mut t.d_x1[..]));
    t.c2.backward(q2, &t.xa, rows, &t.d_q2, None, Some(&mut t.d_x2[..]));
    let w = od + ad;
    for i in 0..rows {
        for j in 0..ad {
            t.d_action[i * ad + j] = t.d_x1[i * w + od + j] + t.d_x2[i * w + od + j];
        }
    }
    t.actor.backward(actor, b.obs, rows, b.eps_cur, &t.d_action, c.alpha * share, lmin, lmax, &mut t.actor_grads);
    [loss, sum_lp, sum_q]
}

/// `first[i] += second[i]`, parameter by parameter.
fn sum_into_first(first: &mut [Vec<f32>], second: &[Vec<f32>]) {
    for (f, s) in first.iter_mut().zip(second) {
        f.iter_mut().zip(s).for_each(|(x, y)| *x += y);
    }
}

/// The written-out update's buffers, with one gradient per parameter of the critics and the actor.
fn new_tapes(nets: &Nets) -> SacTapes {
    let zeros = |vars: Vec<Var>| vars.iter().map(|v| vec![0.0; v.elem_count()]).collect::<Vec<_>>();
    let mut critic_grads = zeros(nets.q1.vars());
    critic_grads.extend(zeros(nets.q2.vars()));
    SacTapes { critic_grads, actor_grads: zeros(nets.actor.vars()), ..SacTapes::default() }
}

// ---------------------------------------------------------------------------------------------------
// The learner.

/// One transition as plain data (for [`Sac::update_on`] and the other `*_on` methods).
#[derive(Clone, Copy, Debug)]
pub struct SacTransition<'a> {
    pub obs: &'a [f32],
    pub action: &'a [f32],
    pub reward: f32,
    pub next_obs: &'a [f32],
    pub terminated: bool,
}

/// The values of one update, before its steps.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SacLosses {
    /// `mean (Q1 - y)^2 + mean (Q2 - y)^2`.
    pub critic: f32,
    /// `mean (alpha log pi - min(Q1, Q2))` (with the critics after their step, inside an update).
    pub actor: f32,
    /// `-mean (log_alpha (log pi + target_entropy))`.
    pub alpha_loss: f32,
    /// The temperature used in this update.
    pub alpha: f32,
    /// `mean log pi(a|s)` of the actor loss's sample.
    pub log_prob: f32,
    /// `mean min(Q1, Q2)(s, a)` of the actor loss's sample.
    pub q: f32,
}

/// A SAC learner: actor, twin critics and their targets, temperature, three Adams, replay buffer.
pub struct Sac {
    cfg: SacConfig,
    obs_dim: usize,
    act_dim: usize,
    target_entropy: f64,
    device: Device,
    actor: Actor,
    q1: Critic,
    q2: Critic,
    q1_target: Critic,
    q2_target: Critic,
    log_alpha: Var,
    actor_opt: Adam,
    critic_opt: Adam,
    alpha_opt: Adam,
    replay: ContinuousReplay,
    /// A CompoNet actor's held modules' means of each replay slot's observations, and the batch's rows.
    held: HeldMeans,
    /// Frozen critic pairs of earlier tasks whose targets the TD target averages (the Average baseline).
    past_critics: Vec<(Critic, Critic)>,
    /// Whether updates go through candle's autograd even where the written-out passes apply.
    autograd: bool,
    rng: Rng,
    env_steps: u64,
    updates: u64,
    // Scratch, sized at construction (grown by the `*_on` methods for larger batches).
    idx: Vec<usize>,
    obs_b: Vec<f32>,
    act_b: Vec<f32>,
    next_b: Vec<f32>,
    rewards_b: Vec<f32>,
    term_b: Vec<bool>,
    targets_b: Vec<f32>,
    eps_next: Vec<f32>,
    eps_cur: Vec<f32>,
    eps1: Vec<f32>,
    /// The written-out update's buffers for each half of a batch.
    tapes: [SacTapes; 2],
    update_threads: usize,
}

struct Nets {
    actor: Actor,
    q1: Critic,
    q2: Critic,
    q1_target: Critic,
    q2_target: Critic,
}

impl Sac {
    /// A learner for `obs_dim` f32 observations and `act_dim` actions in `[-1, 1]`. `seed` fixes the
    /// initial weights, the random actions, the action noise and the replay sampling. Sets
    /// single-threaded candle unless the environment says otherwise ([`crate::init_threads`]).
    pub fn new(cfg: SacConfig, obs_dim: usize, act_dim: usize, seed: u64) -> Result<Self> {
        crate::init_threads();
        assert!(obs_dim > 0 && act_dim > 0, "Sac: zero observation or action dimension");
        assert!(cfg.batch_size > 0 && cfg.update_every > 0 && cfg.hidden > 0, "SacConfig: zero batch, update_every or hidden");
        assert!(cfg.initial_alpha > 0.0, "SacConfig: initial_alpha must be > 0");
        assert!(cfg.log_std_min < cfg.log_std_max, "SacConfig: log_std_min must be below log_std_max");
        let device = Device::Cpu;
        let mut seeds = Rng::new(seed);
        let nets = Self::make_nets(&cfg, obs_dim, act_dim, seeds.next_u64(), &device)?;
        let replay = ContinuousReplay::new(cfg.replay_capacity, obs_dim, act_dim, seeds.next_u64());
        let rng = Rng::new(seeds.next_u64());
        let log_alpha = Var::from_tensor(&Tensor::new(&[cfg.initial_alpha.ln() as f32], &device)?)?;
        let (actor_opt, critic_opt, alpha_opt) = Self::make_optimizers(&cfg, &nets.actor, &nets.q1, &nets.q2, &log_alpha)?;
        let b = cfg.batch_size;
        Ok(Sac {
            target_entropy: cfg.target_entropy.unwrap_or(-(act_dim as f64)),
            idx: vec![0; b],
            obs_b: vec![0.0; b * obs_dim],
            act_b: vec![0.0; b * act_dim],
            next_b: vec![0.0; b * obs_dim],
            rewards_b: vec![0.0; b],
            term_b: vec![false; b],
            targets_b: vec![0.0; b],
            eps_next: vec![0.0; b * act_dim],
            eps_cur: vec![0.0; b * act_dim],
            eps1: vec![0.0; act_dim],
            tapes: [new_tapes(&nets), new_tapes(&nets)],
            update_threads: crate::linalg::default_update_threads(),
            cfg,
            obs_dim,
            act_dim,
            device,
            actor: nets.actor,
            q1: nets.q1,
            q2: nets.q2,
            q1_target: nets.q1_target,
            q2_target: nets.q2_target,
            log_alpha,
            actor_opt,
            critic_opt,
            alpha_opt,
            replay,
            held: HeldMeans::default(),
            past_critics: Vec::new(),
            autograd: false,
            rng,
            env_steps: 0,
            updates: 0,
        })
    }

    /// A learner for an environment with a 1-D `Box` f32 observation and a 1-D `Box` action space. The
    /// learner's actions are in `[-1, 1]`: for other bounds the caller maps them (Meta-World's are
    /// `[-1, 1]`).
    pub fn for_env(cfg: SacConfig, env: &dyn Env, seed: u64) -> std::result::Result<Self, String> {
        let obs_dim = match env.observation_space() {
            Space::Box { shape, dtype: fame_envs::Dtype::F32, .. } if shape.len() == 1 => shape[0],
            other => return Err(format!("SAC needs a 1-D f32 box observation; `{}` has {other:?}", env.id())),
        };
        let act_dim = match env.action_space() {
            Space::Box { shape, .. } if shape.len() == 1 => shape[0],
            other => return Err(format!("SAC needs a 1-D box action space; `{}` has {other:?}", env.id())),
        };
        Self::new(cfg, obs_dim, act_dim, seed).map_err(|e| e.to_string())
    }

    fn make_nets(cfg: &SacConfig, obs_dim: usize, act_dim: usize, seed: u64, dev: &Device) -> Result<Nets> {
        let mut rng = Rng::new(seed);
        let actor = Actor::new(cfg, obs_dim, act_dim, &mut rng, dev)?;
        let q1 = Critic::new(cfg, obs_dim, act_dim, &mut rng, dev)?;
        let q2 = Critic::new(cfg, obs_dim, act_dim, &mut rng, dev)?;
        // The targets start as copies (their own draws are overwritten).
        let q1_target = Critic::new(cfg, obs_dim, act_dim, &mut Rng::new(0), dev)?;
        let q2_target = Critic::new(cfg, obs_dim, act_dim, &mut Rng::new(0), dev)?;
        q1_target.copy_from(&q1)?;
        q2_target.copy_from(&q2)?;
        Ok(Nets { actor, q1, q2, q1_target, q2_target })
    }

    fn adam(cfg: &SacConfig, vars: Vec<Var>, lr: f64) -> Result<Adam> {
        Adam::new(vars, AdamParams { lr, beta1: cfg.adam_beta1, beta2: cfg.adam_beta2, eps: cfg.adam_eps, weight_decay: 0.0 })
    }

    fn make_optimizers(cfg: &SacConfig, actor: &Actor, q1: &Critic, q2: &Critic, log_alpha: &Var) -> Result<(Adam, Adam, Adam)> {
        let mut critic_vars = q1.vars();
        critic_vars.extend(q2.vars());
        Ok((
            Self::adam(cfg, actor.vars(), cfg.actor_lr)?,
            Self::adam(cfg, critic_vars, cfg.critic_lr)?,
            Self::adam(cfg, vec![log_alpha.clone()], cfg.alpha_lr)?,
        ))
    }

    pub fn config(&self) -> &SacConfig {
        &self.cfg
    }
    pub fn obs_dim(&self) -> usize {
        self.obs_dim
    }
    pub fn act_dim(&self) -> usize {
        self.act_dim
    }
    pub fn target_entropy(&self) -> f64 {
        self.target_entropy
    }
    pub fn env_steps(&self) -> u64 {
        self.env_steps
    }
    pub fn updates(&self) -> u64 {
        self.updates
    }
    pub fn replay(&self) -> &ContinuousReplay {
        &self.replay
    }
    /// The actor (for the meta learner's losses and exports).
    pub fn actor(&self) -> &Actor {
        &self.actor
    }
    pub fn critics(&self) -> (&Critic, &Critic) {
        (&self.q1, &self.q2)
    }
    /// The current temperature `exp(log_alpha)`.
    pub fn alpha(&self) -> Result<f32> {
        Ok(self.log_alpha.as_tensor().to_vec1::<f32>()?[0].exp())
    }
    /// Whether the next behaviour action is uniform random (the buffer holds fewer than
    /// `learning_starts` transitions).
    pub fn random_phase(&self) -> bool {
        self.replay.len() < self.cfg.learning_starts
    }

    fn obs_tensor(&self, obs: &[f32], n: usize) -> Result<Tensor> {
        Tensor::from_slice(obs, (n, self.obs_dim), &self.device)
    }

    /// Pre-tanh `(mean, std)` of the policy at one observation (what FAME-WD compares).
    pub fn policy(&self, obs: &[f32]) -> Result<(Vec<f32>, Vec<f32>)> {
        self.policy_batch(obs, 1)
    }

    /// Pre-tanh `(mean, std)` of `n` observations, row-major `(n, A)` each, in chunks of at most 1,024.
    pub fn policy_batch(&self, obs: &[f32], n: usize) -> Result<(Vec<f32>, Vec<f32>)> {
        self.actor.mean_std(obs, n)
    }

    /// `tanh(mean)`: the deterministic (evaluation) action.
    pub fn deterministic_action(&self, obs: &[f32]) -> Result<Vec<f32>> {
        let (mut mean, _) = self.policy(obs)?;
        mean.iter_mut().for_each(|m| *m = m.tanh());
        Ok(mean)
    }

    /// `tanh(mean + std * eps)`, `eps ~ N(0, I)`: an action sampled from the policy.
    pub fn sample_action(&mut self, obs: &[f32]) -> Result<Vec<f32>> {
        let (mut mean, std) = self.policy(obs)?;
        for e in self.eps1.iter_mut() {
            *e = self.rng.normal() as f32;
        }
        for ((m, s), e) in mean.iter_mut().zip(&std).zip(&self.eps1) {
            *m = (*m + s * e).tanh();
        }
        Ok(mean)
    }

    /// The behaviour action: uniform in `[-1, 1]^A` while [`Sac::random_phase`], else sampled.
    pub fn behaviour_action(&mut self, obs: &[f32]) -> Result<Vec<f32>> {
        if self.random_phase() {
            Ok((0..self.act_dim).map(|_| (self.rng.uniform() * 2.0 - 1.0) as f32).collect())
        } else {
            self.sample_action(obs)
        }
    }

    /// Records one environment step and, when due, makes one update. `terminated` is the environment's
    /// `terminated` only (never `truncated`). Returns the update's values, if one was made.
    pub fn observe(&mut self, obs: &[f32], action: &[f32], reward: f32, next_obs: &[f32], terminated: bool) -> Result<Option<SacLosses>> {
        self.held.forget(self.replay.next_index());
        self.replay.push(obs, action, reward, next_obs, terminated);
        self.env_steps += 1;
        let ready = self.replay.len() >= self.cfg.batch_size.max(self.cfg.learning_starts);
        if ready && self.env_steps.is_multiple_of(self.cfg.update_every) {
            return Ok(Some(self.update()?));
        }
        Ok(None)
    }

    /// Stores a transition without counting an environment step or updating (warm-up evaluation steps).
    pub fn remember(&mut self, obs: &[f32], action: &[f32], reward: f32, next_obs: &[f32], terminated: bool) {
        self.held.forget(self.replay.next_index());
        self.replay.push(obs, action, reward, next_obs, terminated);
    }

    /// Empties the replay buffer (memory kept), as the paper does at a task switch.
    pub fn clear_replay(&mut self) {
        self.replay.clear();
    }

    /// Updates through candle's autograd (`true`) or, where they apply, the written-out passes (`false`, the
    /// default): the same losses and steps, for comparison and benchmarks.
    pub fn set_autograd(&mut self, on: bool) {
        self.autograd = on;
    }

    /// Threads of an update: 1, or 2 (the default on two cores or more) to run the twin critics' passes side
    /// by side. The parameters after an update are the same either way.
    pub fn set_update_threads(&mut self, threads: usize) {
        self.update_threads = threads.clamp(1, 2);
    }

    fn fill_noise(&mut self, n: usize) {
        let k = n * self.act_dim;
        for e in self.eps_next[..k].iter_mut() {
            *e = self.rng.normal() as f32;
        }
        for e in self.eps_cur[..k].iter_mut() {
            *e = self.rng.normal() as f32;
        }
    }

    /// One update on a batch drawn from the replay buffer.
    pub fn update(&mut self) -> Result<SacLosses> {
        let (b, od, ad) = (self.cfg.batch_size, self.obs_dim, self.act_dim);
        self.replay.sample_indices(&mut self.idx);
        for (k, &i) in self.idx.iter().enumerate() {
            self.obs_b[k * od..(k + 1) * od].copy_from_slice(self.replay.obs(i));
            self.next_b[k * od..(k + 1) * od].copy_from_slice(self.replay.next_obs(i));
            self.act_b[k * ad..(k + 1) * ad].copy_from_slice(self.replay.action(i));
            self.rewards_b[k] = self.replay.reward(i);
            self.term_b[k] = self.replay.terminated(i);
        }
        self.fill_noise(b);
        if self.autograd {
            return self.scratch_update(b, true);
        }
        let held = self.gather_held(b)?;
        self.written_out_update(b, held)
    }

    /// A CompoNet actor's held modules' means of the batch's observations and next observations into
    /// [`HeldMeans`]' batch rows, from its cache of the replay's slots; `false` for any other actor.
    fn gather_held(&mut self, b: usize) -> Result<bool> {
        let read = VarsRead::of(self.actor.written_out_vars());
        let layers = actor_layers(&self.actor, &read)?;
        let Some(c) = &layers.compo else { return Ok(false) };
        self.held.gather(c, self.act_dim, &self.replay, &self.idx[..b], &mut self.tapes[0].actor);
        Ok(true)
    }

    /// The update on the first `n` scratch transitions: written out, or through candle's autograd when
    /// [`Sac::set_autograd`] asked for it.
    fn step(&mut self, n: usize) -> Result<SacLosses> {
        if self.autograd {
            self.scratch_update(n, true)
        } else {
            self.written_out_update(n, false)
        }
    }

    fn fill_scratch(&mut self, batch: &[SacTransition<'_>]) {
        let (n, od, ad) = (batch.len(), self.obs_dim, self.act_dim);
        if n > self.rewards_b.len() {
            self.obs_b.resize(n * od, 0.0);
            self.next_b.resize(n * od, 0.0);
            self.act_b.resize(n * ad, 0.0);
            self.rewards_b.resize(n, 0.0);
            self.term_b.resize(n, false);
            self.targets_b.resize(n, 0.0);
            self.eps_next.resize(n * ad, 0.0);
            self.eps_cur.resize(n * ad, 0.0);
        }
        for (k, t) in batch.iter().enumerate() {
            assert!(t.obs.len() == od && t.next_obs.len() == od && t.action.len() == ad, "transition {k}: wrong lengths");
            self.obs_b[k * od..(k + 1) * od].copy_from_slice(t.obs);
            self.next_b[k * od..(k + 1) * od].copy_from_slice(t.next_obs);
            self.act_b[k * ad..(k + 1) * ad].copy_from_slice(t.action);
            self.rewards_b[k] = t.reward;
            self.term_b[k] = t.terminated;
        }
    }

    fn set_noise(&mut self, n: usize, eps_next: &[f32], eps_cur: &[f32]) {
        let k = n * self.act_dim;
        assert!(eps_next.len() == k && eps_cur.len() == k, "noise: need batch * act_dim values");
        self.eps_next[..k].copy_from_slice(eps_next);
        self.eps_cur[..k].copy_from_slice(eps_cur);
    }

    /// One update on the given transitions (not the replay buffer), noise from the learner's generator.
    pub fn update_on(&mut self, batch: &[SacTransition<'_>]) -> Result<SacLosses> {
        self.fill_scratch(batch);
        self.fill_noise(batch.len());
        self.step(batch.len())
    }

    /// The losses of the given transitions under the current networks, without any step, with the given
    /// standard-normal noise (`batch * act_dim` values each, row-major): `eps_next` makes `a'` at `s'`,
    /// `eps_cur` makes the actor loss's `a` at `s`.
    pub fn losses_on(&mut self, batch: &[SacTransition<'_>], eps_next: &[f32], eps_cur: &[f32]) -> Result<SacLosses> {
        self.fill_scratch(batch);
        self.set_noise(batch.len(), eps_next, eps_cur);
        self.scratch_update(batch.len(), false)
    }

    /// The TD targets of the given transitions under the current actor and target critics, with `a'` made
    /// from the given noise (as [`Sac::losses_on`]).
    pub fn targets_on(&mut self, batch: &[SacTransition<'_>], eps_next: &[f32]) -> Result<Vec<f32>> {
        self.fill_scratch(batch);
        let zeros = vec![0.0; eps_next.len()];
        self.set_noise(batch.len(), eps_next, &zeros);
        let n = batch.len();
        let alpha = self.alpha()?;
        self.compute_targets(n, alpha)?;
        Ok(self.targets_b[..n].to_vec())
    }

    /// Writes `targets_b[..n]` from the scratch batch and `eps_next`.
    fn compute_targets(&mut self, n: usize, alpha: f32) -> Result<()> {
        let (od, ad) = (self.obs_dim, self.act_dim);
        let next = self.obs_tensor(&self.next_b[..n * od], n)?;
        let (mu, log_std) = self.actor.forward_with(&next, true)?;
        let eps = Tensor::from_slice(&self.eps_next[..n * ad], (n, ad), &self.device)?;
        let u = (&mu + (log_std.exp()? * eps)?)?;
        let log_prob: Vec<f32> = squashed_gaussian_log_prob(&mu, &log_std, &u)?.to_vec1()?;
        let x = Tensor::cat(&[&next, &u.tanh()?], 1)?;
        let mut q1: Vec<f32> = self.q1_target.forward_with(&x, true)?.to_vec1()?;
        let mut q2: Vec<f32> = self.q2_target.forward_with(&x, true)?.to_vec1()?;
        if !self.past_critics.is_empty() {
            // Average: min(Q1', Q2') averaged over the current targets and every earlier task's critics.
            let mut avg: Vec<f32> = q1.iter().zip(&q2).map(|(a, b)| a.min(*b)).collect();
            for (p1, p2) in &self.past_critics {
                let a: Vec<f32> = p1.forward_with(&x, true)?.to_vec1()?;
                let b: Vec<f32> = p2.forward_with(&x, true)?.to_vec1()?;
                for ((m, a), b) in avg.iter_mut().zip(a).zip(b) {
                    *m += a.min(b);
                }
            }
            let sets = (1 + self.past_critics.len()) as f32;
            avg.iter_mut().for_each(|m| *m /= sets);
            q1.copy_from_slice(&avg);
            q2 = avg;
        }
        sac_td_targets(&self.rewards_b[..n], &self.term_b[..n], &q1, &q2, &log_prob, alpha, self.cfg.gamma, &mut self.targets_b[..n]);
        Ok(())
    }

    /// The update on the first `n` scratch transitions and noise, through the written-out passes of
    /// [`crate::sac::grad`]: the same losses and steps as [`Sac::losses_on`]'s candle graph (critics, then
    /// the actor against the updated critics, then the temperature, then the Polyak step).
    ///
    /// Each step's passes run on the two halves of the batch, side by side on two update threads when there
    /// are two, each into its own buffers; the halves' gradients are summed in a fixed order, so one thread
    /// and two give the same update. (Splitting the batch keeps both threads busy through the actor's passes
    /// too, where splitting by critic leaves the actor on one; two joins per update instead of five.)
    fn written_out_update(&mut self, n: usize, held: bool) -> Result<SacLosses> {
        let (od, ad) = (self.obs_dim, self.act_dim);
        let log_alpha = self.log_alpha.as_tensor().to_vec1::<f32>()?[0];
        let alpha = log_alpha.exp(); // as Sac::alpha
        let parallel = self.update_threads > 1;
        let consts = UpdateConsts { n, alpha, gamma: self.cfg.gamma, log_std: (self.actor.log_std_min, self.actor.log_std_max), od, ad };
        let first = n.div_ceil(2);
        let held_row = self.held.row();
        let half = |rows: std::ops::Range<usize>| HalfBatch {
            obs: &self.obs_b[rows.start * od..rows.end * od],
            next_obs: &self.next_b[rows.start * od..rows.end * od],
            act: &self.act_b[rows.start * ad..rows.end * ad],
            rewards: &self.rewards_b[rows.clone()],
            term: &self.term_b[rows.clone()],
            eps_next: &self.eps_next[rows.start * ad..rows.end * ad],
            eps_cur: &self.eps_cur[rows.start * ad..rows.end * ad],
            held_obs: held.then(|| &self.held.obs_b[rows.start * held_row..rows.end * held_row]),
            held_next: held.then(|| &self.held.next_b[rows.start * held_row..rows.end * held_row]),
            rows: rows.len(),
        };
        let (b0, b1) = (half(0..first), half(first..n));
        let [t0, t1] = &mut self.tapes;
        // Critics: TD targets from a' ~ pi(s') and the target critics' min at (s', a') (averaged with earlier
        // tasks' critics), then mean (Q_k(s, a) - y)^2 each.
        let critic = {
            let read_actor = VarsRead::of(self.actor.written_out_vars());
            let actor = actor_layers(&self.actor, &read_actor)?;
            let target_nets: Vec<(&Critic, &Critic)> =
                std::iter::once((&self.q1_target, &self.q2_target)).chain(self.past_critics.iter().map(|(a, b)| (a, b))).collect();
            let reads: Vec<(VarsRead, VarsRead)> = target_nets.iter().map(|(a, b)| (VarsRead::of(a.all_vars()), VarsRead::of(b.all_vars()))).collect();
            let targets = target_nets.iter().zip(&reads).map(|((a, b), (ra, rb))| Ok((critic_layers(a, ra)?, critic_layers(b, rb)?))).collect::<Result<Vec<_>>>()?;
            let (r1, r2) = (VarsRead::of(self.q1.all_vars()), VarsRead::of(self.q2.all_vars()));
            let critics = (critic_layers(&self.q1, &r1)?, critic_layers(&self.q2, &r2)?);
            let (y0, y1) = self.targets_b[..n].split_at_mut(first);
            let (mut s0, mut s1) = (0.0, 0.0);
            let (actor, targets, critics, c) = (&actor, &targets, &critics, &consts);
            join(parallel, || s0 = critic_half(t0, b0, actor, targets, critics, c, y0), || s1 = critic_half(t1, b1, actor, targets, critics, c, y1));
            ((s0 + s1) / n as f64) as f32
        };
        sum_into_first(&mut t0.critic_grads, &t1.critic_grads);
        self.critic_opt.set_parallel(parallel);
        self.critic_opt.step_slices(&t0.critic_grads)?;
        // Actor: mean(alpha log pi(a|s) - min(Q1, Q2)(s, a)), a ~ pi(s), against the updated critics.
        let (actor, mean_log_prob, mean_q) = {
            let read_actor = VarsRead::of(self.actor.written_out_vars());
            let actor = actor_layers(&self.actor, &read_actor)?;
            let (r1, r2) = (VarsRead::of(self.q1.all_vars()), VarsRead::of(self.q2.all_vars()));
            let critics = (critic_layers(&self.q1, &r1)?, critic_layers(&self.q2, &r2)?);
            let (mut s0, mut s1) = ([0.0; 3], [0.0; 3]);
            let (actor, critics, c) = (&actor, &critics, &consts);
            join(parallel, || s0 = actor_half(t0, b0, actor, critics, c), || s1 = actor_half(t1, b1, actor, critics, c));
            let mean = |k: usize| ((s0[k] + s1[k]) / n as f64) as f32;
            (mean(0), mean(1), mean(2))
        };
        sum_into_first(&mut t0.actor_grads, &t1.actor_grads);
        self.actor_opt.set_parallel(parallel);
        self.actor_opt.step_slices(&t0.actor_grads)?;
        // Temperature: -log_alpha (mean log pi + H), whose gradient is the constant c.
        let c = -(mean_log_prob as f64 + self.target_entropy);
        let alpha_loss = log_alpha * c as f32;
        if self.cfg.learn_alpha {
            self.alpha_opt.step_slices(&[[c as f32]])?;
        }
        self.soft_update_targets()?;
        self.updates += 1;
        Ok(SacLosses { critic, actor, alpha_loss, alpha, log_prob: mean_log_prob, q: mean_q })
    }

    /// The update (or, without `step`, only its losses) on the first `n` scratch transitions and noise.
    fn scratch_update(&mut self, n: usize, step: bool) -> Result<SacLosses> {
        let (od, ad) = (self.obs_dim, self.act_dim);
        let alpha = self.alpha()?;
        // Critics.
        self.compute_targets(n, alpha)?;
        let obs = self.obs_tensor(&self.obs_b[..n * od], n)?;
        let act = Tensor::from_slice(&self.act_b[..n * ad], (n, ad), &self.device)?;
        let y = Tensor::from_slice(&self.targets_b[..n], n, &self.device)?;
        let x = Tensor::cat(&[&obs, &act], 1)?;
        let l1 = (self.q1.forward_with(&x, false)? - &y)?.sqr()?.mean_all()?;
        let l2 = (self.q2.forward_with(&x, false)? - &y)?.sqr()?.mean_all()?;
        let critic_loss = (l1 + l2)?;
        let critic = critic_loss.to_scalar::<f32>()?;
        if step {
            self.critic_opt.backward_step(&critic_loss)?;
        }
        // Actor, against the (updated) critics, whose parameters get no gradient here.
        let (mu, log_std) = self.actor.forward_with(&obs, false)?;
        let eps = Tensor::from_slice(&self.eps_cur[..n * ad], (n, ad), &self.device)?;
        let u = (&mu + (log_std.exp()? * eps)?)?;
        let log_prob = squashed_gaussian_log_prob(&mu, &log_std, &u)?;
        let xa = Tensor::cat(&[&obs, &u.tanh()?], 1)?;
        let q = self.q1.forward_with(&xa, true)?.minimum(&self.q2.forward_with(&xa, true)?)?;
        let actor_loss = ((&log_prob * alpha as f64)? - &q)?.mean_all()?;
        let actor = actor_loss.to_scalar::<f32>()?;
        let mean_log_prob = log_prob.mean_all()?.to_scalar::<f32>()?;
        let mean_q = q.mean_all()?.to_scalar::<f32>()?;
        if step {
            self.actor_opt.backward_step(&actor_loss)?;
        }
        // Temperature: -mean(log_alpha (log pi + H)) = -log_alpha (mean log pi + H).
        let c = -(mean_log_prob as f64 + self.target_entropy);
        let alpha_loss_t = (self.log_alpha.as_tensor() * c)?.sum_all()?;
        let alpha_loss = alpha_loss_t.to_scalar::<f32>()?;
        if step {
            if self.cfg.learn_alpha {
                self.alpha_opt.backward_step(&alpha_loss_t)?;
            }
            self.soft_update_targets()?;
            self.updates += 1;
        }
        Ok(SacLosses { critic, actor, alpha_loss, alpha, log_prob: mean_log_prob, q: mean_q })
    }

    /// One Polyak step of both target critics: `target <- tau online + (1 - tau) target`.
    pub fn soft_update_targets(&mut self) -> Result<()> {
        self.q1_target.soft_update_from(&self.q1, self.cfg.tau)?;
        self.q2_target.soft_update_from(&self.q2, self.cfg.tau)
    }

    /// Hard copy of the critics into the target critics.
    pub fn sync_targets(&mut self) -> Result<()> {
        self.q1_target.copy_from(&self.q1)?;
        self.q2_target.copy_from(&self.q2)
    }

    /// The parameters as plain data: `actor.{fc1,fc2,fc_mean,fc_logstd}.{weight,bias}`,
    /// `q1.{fc1,fc2,fc3}.{weight,bias}`, the same for `q2`, and `log_alpha` (shape `[1]`).
    pub fn parameters(&self) -> Result<Vec<NamedParam>> {
        let mut p = self.actor_parameters()?;
        p.extend(named("q1", &self.q1.layers())?);
        p.extend(named("q2", &self.q2.layers())?);
        p.push(NamedParam { name: "log_alpha".into(), shape: vec![1], data: self.log_alpha.as_tensor().to_vec1()? });
        Ok(p)
    }

    /// The actor's parameters only (`actor.*`).
    pub fn actor_parameters(&self) -> Result<Vec<NamedParam>> {
        self.actor.named_parameters()
    }

    /// The target critics' parameters (`q1_target.*`, `q2_target.*`).
    pub fn target_parameters(&self) -> Result<Vec<NamedParam>> {
        let mut p = named("q1_target", &self.q1_target.layers())?;
        p.extend(named("q2_target", &self.q2_target.layers())?);
        Ok(p)
    }

    /// Loads everything [`Sac::parameters`] gives (all names required) and copies the critics into the
    /// targets. Optimiser states, replay buffer and counters are kept ([`Sac::reset_optimizers`]).
    pub fn load_parameters(&mut self, params: &[NamedParam]) -> std::result::Result<(), String> {
        let la = params.iter().find(|p| p.name == "log_alpha").ok_or("parameter `log_alpha` missing")?;
        if la.shape != [1] || la.data.len() != 1 {
            return Err(format!("parameter `log_alpha`: shape {:?}, needs [1]", la.shape));
        }
        // Actor and critics in one load, all checked before anything changes.
        let mut all = self.actor.entries();
        all.extend(targets("q1", &self.q1.layers()));
        all.extend(targets("q2", &self.q2.layers()));
        load_params(all, params)?;
        let t = Tensor::from_slice(&la.data, 1, &self.device).map_err(|e| e.to_string())?;
        self.log_alpha.set(&t).map_err(|e| e.to_string())?;
        self.sync_targets().map_err(|e| e.to_string())
    }

    /// The Average baseline: every TD target averages `min(Q1', Q2')` at `(s', a')` over this learner's
    /// target critics and the given earlier tasks' critics (each the `q1.*`, `q2.*` parameters of a stored
    /// agent, [`Sac::parameters`]), held frozen. An empty list restores the plain target.
    pub fn set_past_critics(&mut self, agents: &[Vec<NamedParam>]) -> std::result::Result<(), String> {
        let mut past = Vec::with_capacity(agents.len());
        for params in agents {
            let make = |prefix: &str| -> std::result::Result<Critic, String> {
                let c = Critic::new(&self.cfg, self.obs_dim, self.act_dim, &mut Rng::new(0), &self.device).map_err(|e| e.to_string())?;
                load_named(prefix, &c.layers(), params)?;
                Ok(c)
            };
            past.push((make("q1")?, make("q2")?));
        }
        self.past_critics = past;
        Ok(())
    }

    /// Loads only the actor (`actor.*`; other names are ignored): the FAME warm-up copies the meta
    /// actor's weights and nothing else.
    pub fn load_actor_parameters(&mut self, params: &[NamedParam]) -> std::result::Result<(), String> {
        self.actor.load(params)
    }

    /// Copies another learner's actor (same shapes) into this one.
    pub fn copy_actor_from(&mut self, other: &Sac) -> Result<()> {
        self.actor.copy_from(&other.actor)
    }

    /// Copies an actor of the same spec into this learner (the FAME warm-up's meta actor).
    pub fn set_actor(&mut self, actor: &Actor) -> std::result::Result<(), String> {
        if actor.spec() != self.actor.spec() {
            return Err(format!("actor {:?} does not fit the learner's {:?}", actor.spec(), self.actor.spec()));
        }
        self.actor.copy_from(actor).map_err(|e| e.to_string())
    }

    /// Fresh Adams (zero moments, step 0) for actor, critics and temperature, on the current values.
    pub fn reset_optimizers(&mut self) -> Result<()> {
        let (a, c, t) = Self::make_optimizers(&self.cfg, &self.actor, &self.q1, &self.q2, &self.log_alpha)?;
        self.actor_opt = a;
        self.critic_opt = c;
        self.alpha_opt = t;
        Ok(())
    }

    /// Fresh weights (those [`Sac::new`] draws with `seed`), targets copied, `alpha = initial_alpha`,
    /// fresh Adams. The replay buffer, the generators and the step counters are kept.
    pub fn reinitialize(&mut self, seed: u64) -> Result<()> {
        let nets = Self::make_nets(&self.cfg, self.obs_dim, self.act_dim, Rng::new(seed).next_u64(), &self.device)?;
        self.actor = nets.actor;
        self.q1 = nets.q1;
        self.q2 = nets.q2;
        self.q1_target = nets.q1_target;
        self.q2_target = nets.q2_target;
        self.log_alpha.set(&Tensor::new(&[self.cfg.initial_alpha.ln() as f32], &self.device)?)?;
        self.reset_optimizers()
    }
}

impl Policy for Actor {
    fn spec(&self) -> NetSpec {
        NetSpec::SacActor(Actor::spec(self))
    }

    fn actions(&self, obs: ObsRef<'_>, n: usize, out: &mut ActionBatch) -> std::result::Result<(), String> {
        let ObsRef::F32(obs) = obs else {
            return Err("a SAC actor takes float observations; the task gives bytes".into());
        };
        let values = self.deterministic_actions(obs, n).map_err(learner::err)?;
        *out = ActionBatch::Continuous { dim: self.fc_mean.outputs(), values };
        Ok(())
    }

    fn parameters(&self) -> std::result::Result<Vec<NamedParam>, String> {
        self.named_parameters().map_err(learner::err)
    }

    fn onnx(&self, metadata: &[(String, String)]) -> std::result::Result<fame_onnx::Model, crate::export::ExportError> {
        sac_actor_onnx(self, metadata)
    }

    fn into_any(self: Box<Self>) -> Box<dyn std::any::Any> {
        self
    }
}

/// SAC steps one environment; its fast checkpoint is the whole agent, and a winning meta actor is copied
/// into it (paper section 3.2).
impl Learner for Sac {
    fn n_envs(&self) -> usize {
        1
    }

    fn policy_spec(&self) -> NetSpec {
        NetSpec::SacActor(self.actor.spec())
    }

    fn policy(&self) -> std::result::Result<Box<dyn Policy>, String> {
        let params = self.actor.named_parameters().map_err(learner::err)?;
        Ok(Box::new(Actor::from_parameters(&self.actor.spec(), &params)?))
    }

    fn act(&mut self, obs: ObsRef<'_>, n: usize) -> std::result::Result<ActionBatch, String> {
        let mut values = Vec::with_capacity(n * self.act_dim);
        for i in 0..n {
            let ObsRef::F32(o) = obs.row(i, n) else { return Err(learner::mismatch("behaviour action", "SAC")) };
            values.extend(self.behaviour_action(o).map_err(learner::err)?);
        }
        Ok(ActionBatch::Continuous { dim: self.act_dim, values })
    }

    fn observe(&mut self, step: &Transitions<'_>, _now: ObsRef<'_>, _starts: &[bool]) -> std::result::Result<(), String> {
        self.each(step, "training step", |s, o, a, r, next, term| s.observe(o, a, r, next, term).map(|_| ()))
    }

    fn remember(&mut self, step: &Transitions<'_>) -> std::result::Result<(), String> {
        self.each(step, "stored transition", |s, o, a, r, next, term| {
            s.remember(o, a, r, next, term);
            Ok(())
        })
    }

    fn continue_from(&mut self, params: &[NamedParam]) -> std::result::Result<(), String> {
        self.load_parameters(params)
    }

    fn set_train_masks(&mut self, masks: &learner::TrainMasks) -> std::result::Result<(), String> {
        let names = |prefix: &str, shapes: Vec<(String, Vec<usize>)>| shapes.into_iter().map(|(n, _)| format!("{prefix}.{n}")).collect::<Vec<_>>();
        let actor = names("actor", self.actor.layers().iter().flat_map(|l| l.shapes()).collect());
        let mut critics = names("q1", self.q1.layers().iter().flat_map(|l| l.shapes()).collect());
        critics.extend(names("q2", self.q2.layers().iter().flat_map(|l| l.shapes()).collect()));
        learner::set_train_masks(&mut [(&mut self.actor_opt, actor), (&mut self.critic_opt, critics)], masks)
    }

    fn start_from_meta(&mut self, meta: Box<dyn Policy>, _bc: Bc) -> std::result::Result<(), String> {
        let actor = meta.into_any().downcast::<Actor>().map_err(|_| "the meta policy is not a SAC actor".to_string())?;
        self.set_actor(&actor)
    }

    fn checkpoint(&self) -> std::result::Result<(NetSpec, Vec<NamedParam>), String> {
        Ok((NetSpec::SacAgent(self.actor.spec()), self.parameters().map_err(learner::err)?))
    }

    fn as_any_mut(&mut self) -> &mut dyn std::any::Any {
        self
    }
}

impl Sac {
    /// Calls `f` on every transition of a vector step (float observations, box actions).
    fn each(
        &mut self,
        step: &Transitions<'_>,
        what: &str,
        mut f: impl FnMut(&mut Sac, &[f32], &[f32], f32, &[f32], bool) -> Result<()>,
    ) -> std::result::Result<(), String> {
        let n = step.n();
        let ActionBatch::Continuous { dim, values } = step.actions else { return Err(learner::mismatch(what, "SAC")) };
        for i in 0..n {
            let (ObsRef::F32(o), ObsRef::F32(next)) = (step.obs.row(i, n), step.next_obs.row(i, n)) else {
                return Err(learner::mismatch(what, "SAC"));
            };
            f(self, o, &values[i * dim..(i + 1) * dim], step.rewards[i], next, step.terminated[i]).map_err(learner::err)?;
        }
        Ok(())
    }
}

/// The actor's ONNX graph (the names and metadata keys every policy export shares: [`crate::export`]).
pub use onnx::sac_actor_onnx;

#[cfg(test)]
mod tests {
    use super::*;

    fn batch_data(n: usize, od: usize, ad: usize, seed: u64) -> (Vec<f32>, Vec<f32>, Vec<f32>) {
        let mut rng = Rng::new(seed);
        let obs = (0..(n + 1) * od).map(|_| rng.normal() as f32).collect();
        let act = (0..n * ad).map(|_| (rng.uniform() * 2.0 - 1.0) as f32).collect();
        let rew = (0..n).map(|_| rng.normal() as f32).collect();
        (obs, act, rew)
    }

    /// [`batch_data`]'s values as transitions: each one's next observation is the following one's, and every
    /// `terminal_every`-th ends its episode.
    fn transitions<'a>(obs: &'a [f32], act: &'a [f32], rew: &[f32], (od, ad): (usize, usize), terminal_every: usize) -> Vec<SacTransition<'a>> {
        (0..rew.len())
            .map(|i| SacTransition {
                obs: &obs[i * od..(i + 1) * od],
                action: &act[i * ad..(i + 1) * ad],
                reward: rew[i],
                next_obs: &obs[(i + 1) * od..(i + 2) * od],
                terminated: i % terminal_every == 0,
            })
            .collect()
    }

    fn all_values(sac: &Sac) -> Vec<(String, Vec<f32>)> {
        let mut p = sac.parameters().unwrap();
        p.extend(sac.target_parameters().unwrap());
        p.into_iter().map(|p| (p.name, p.data)).collect()
    }

    /// Three updates through the written-out passes leave every parameter (actor, critics, targets,
    /// temperature) where three updates through candle's autograd graph leave them, with the same losses;
    /// with the Average baseline's earlier critics too, with one or two update threads, for a batch of one,
    /// and for progressive and CompoNet actors of several columns (their held columns forward only).
    #[test]
    fn written_out_update_equals_candles_autograd_update() {
        // A batch of 10, then of 1 (the second half of the batch empty).
        use crate::columns::Composition::{CompoNet, Progressive};
        // `linear`: Adam's eps far above every gradient and the rates 1, so that each step is about the
        // gradient / 100: the parameters then tell a gradient's scale too, which Adam's normalised steps hide.
        let cases = [(10, 1, Progressive, false), (1, 1, Progressive, false), (10, 3, Progressive, false), (1, 3, Progressive, false)];
        let cases = cases.into_iter().chain([(10, 2, CompoNet, false), (10, 3, CompoNet, false), (1, 3, CompoNet, false)]);
        for (n, columns, composition, linear) in cases.chain([(10, 1, Progressive, true), (10, 3, Progressive, true), (10, 3, CompoNet, true)]) {
            let (od, ad) = (7, 3);
            let mut cfg = SacConfig { hidden: 16, batch_size: n, columns, composition, ..SacConfig::paper() };
            if linear {
                (cfg.adam_eps, cfg.actor_lr, cfg.critic_lr, cfg.alpha_lr) = (100.0, 1.0, 1.0, 1.0);
            }
            let (obs, act, rew) = batch_data(n, od, ad, 4);
            let batch = transitions(&obs, &act, &rew, (od, ad), 4);
            for (past, threads) in [(false, 1), (true, 2)] {
                let (mut ours, mut theirs) = (Sac::new(cfg.clone(), od, ad, 3).unwrap(), Sac::new(cfg.clone(), od, ad, 3).unwrap());
                ours.set_update_threads(threads);
                if past {
                    let earlier = Sac::new(cfg.clone(), od, ad, 8).unwrap().parameters().unwrap();
                    ours.set_past_critics(std::slice::from_ref(&earlier)).unwrap();
                    theirs.set_past_critics(&[earlier]).unwrap();
                }
                for step in 0..3 {
                    let a = ours.update_on(&batch).unwrap();
                    theirs.fill_scratch(&batch);
                    theirs.fill_noise(n);
                    let b = theirs.scratch_update(n, true).unwrap();
                    for (x, y, what) in [
                        (a.critic, b.critic, "critic"),
                        (a.actor, b.actor, "actor"),
                        (a.alpha_loss, b.alpha_loss, "alpha loss"),
                        (a.alpha, b.alpha, "alpha"),
                        (a.log_prob, b.log_prob, "log prob"),
                        (a.q, b.q, "q"),
                    ] {
                        assert!((x - y).abs() <= 1e-4 * y.abs().max(1.0), "step {step} {what}: {x} vs candle {y}");
                    }
                    for ((name, x), (_, y)) in all_values(&ours).iter().zip(all_values(&theirs)) {
                        // An attention key's bias adds the same to every score, which the softmax takes away: its
                        // gradient is zero but for round-off, which Adam scales up to steps of up to the learning
                        // rate, in either direction. Both sides are held to those steps.
                        let tolerance = if name.ends_with(".key.bias") && !linear { 2.0 * (step + 1) as f32 * cfg.actor_lr as f32 } else { 1e-5 };
                        for (u, v) in x.iter().zip(&y) {
                            assert!((u - v).abs() <= tolerance * v.abs().max(1.0), "{columns} columns, past {past}, step {step}, {name}: {u} vs candle {v}");
                        }
                    }
                }
                assert!(all_values(&ours) != all_values(&Sac::new(cfg.clone(), od, ad, 3).unwrap()), "the updates moved nothing");
            }
        }
    }

    /// The written-out update's halves give the same parameters, bit for bit, on one update thread and on
    /// two, on an odd batch (halves of 6 and 5) with the Average baseline's earlier critics; for the plain,
    /// progressive and CompoNet actors.
    #[test]
    fn one_update_thread_and_two_give_the_same_parameters() {
        use crate::columns::Composition::{CompoNet, Progressive};
        for (columns, composition) in [(1, Progressive), (3, Progressive), (3, CompoNet)] {
            one_thread_and_two(SacConfig { hidden: 16, batch_size: 11, columns, composition, ..SacConfig::paper() });
        }
    }

    /// A CompoNet actor's held modules' means taken from the replay's cache (made when a slot is first
    /// sampled, dropped when the slot is written again) give the updates that computing them afresh for each
    /// batch gives: updates from the replay against `update_on` of the same sampled transitions on a twin
    /// learner, with pushes between them that overwrite sampled slots, and a load of the actor's parameters
    /// (a new fingerprint) midway.
    #[test]
    fn componet_held_means_from_the_replay_cache_equal_them_made_afresh() {
        use crate::columns::Composition::CompoNet;
        let (od, ad) = (7, 3);
        let cfg = SacConfig { hidden: 16, batch_size: 9, columns: 3, composition: CompoNet, replay_capacity: 24, learning_starts: 0, ..SacConfig::paper() };
        let (mut cached, mut afresh) = (Sac::new(cfg.clone(), od, ad, 3).unwrap(), Sac::new(cfg.clone(), od, ad, 3).unwrap());
        let other = Sac::new(cfg, od, ad, 11).unwrap().actor_parameters().unwrap();
        let mut rng = Rng::new(7);
        let mut push = |[a, b]: [&mut Sac; 2], count: usize| {
            for _ in 0..count {
                let v: Vec<f32> = (0..2 * od + ad + 1).map(|_| rng.normal() as f32).collect();
                let (obs, rest) = v.split_at(od);
                let (next, rest) = rest.split_at(od);
                a.remember(obs, &rest[..ad], rest[ad], next, false);
                b.remember(obs, &rest[..ad], rest[ad], next, false);
            }
        };
        push([&mut cached, &mut afresh], 30);
        for step in 0..8 {
            if step == 4 {
                for sac in [&mut cached, &mut afresh] {
                    sac.load_actor_parameters(&other).unwrap();
                }
            }
            let got = cached.update().unwrap();
            assert!(cached.held.holds_any(), "the cache holds the sampled slots");
            let batch: Vec<(Vec<f32>, Vec<f32>, f32, Vec<f32>, bool)> = cached.idx.iter().map(|&i| {
                let r = &cached.replay;
                (r.obs(i).to_vec(), r.action(i).to_vec(), r.reward(i), r.next_obs(i).to_vec(), r.terminated(i))
            }).collect();
            let batch: Vec<SacTransition<'_>> = batch.iter().map(|(o, a, r, n, t)| SacTransition { obs: o, action: a, reward: *r, next_obs: n, terminated: *t }).collect();
            let want = afresh.update_on(&batch).unwrap();
            for (g, w, what) in [(got.critic, want.critic, "critic loss"), (got.actor, want.actor, "actor loss"), (got.log_prob, want.log_prob, "log prob")] {
                assert!((g - w).abs() <= 1e-5 * w.abs().max(1.0), "step {step}, {what}: {g} from the cache vs {w} afresh");
            }
            push([&mut cached, &mut afresh], 5);
        }
        // An attention key's bias has a zero gradient but for round-off, which Adam scales up to steps of the
        // learning rate: it is held to that, as in the test against candle's autograd.
        let lr = cached.config().actor_lr as f32;
        for ((name, g), (_, w)) in all_values(&cached).iter().zip(all_values(&afresh).iter()) {
            let tolerance = if name.ends_with(".key.bias") { 2.0 * 8.0 * lr } else { 1e-5 };
            for (x, y) in g.iter().zip(w) {
                assert!((x - y).abs() <= tolerance * y.abs().max(1.0), "{name}: {x} from the cache vs {y} afresh");
            }
        }
    }

    fn one_thread_and_two(cfg: SacConfig) {
        let (od, ad, n) = (7, 3, cfg.batch_size);
        let (obs, act, rew) = batch_data(n, od, ad, 5);
        let batch = transitions(&obs, &act, &rew, (od, ad), 3);
        let earlier = Sac::new(cfg.clone(), od, ad, 8).unwrap().parameters().unwrap();
        let values = |threads: usize| {
            let mut sac = Sac::new(cfg.clone(), od, ad, 3).unwrap();
            sac.set_update_threads(threads);
            sac.set_past_critics(std::slice::from_ref(&earlier)).unwrap();
            let losses: Vec<f32> = (0..4).map(|_| sac.update_on(&batch).unwrap().critic).collect();
            (losses, all_values(&sac))
        };
        assert_eq!(values(1), values(2));
    }
}
