//! PT-DQN (Anand & Precup, "Prediction and Control in Continual Reinforcement Learning", NeurIPS 2023),
//! implemented from the paper: the action values are the sum of a permanent and a transient network,
//! `Q(s, a) = P(s, a) + T(s, a)`, each with half the learner's convolution channels and hidden units (the
//! paper network's halves are PT-DQN's own MinAtar size, conv 16 / hidden 128; the pair then has about half
//! the paper network's parameters, its hidden layer being a quarter as wide in both directions).
//!
//! - T learns by DQN ([`Dqn`] with P as its prior, [`Dqn::set_prior`]): Adam on the TD loss of `P + T`
//!   against `r + gamma * max_a' (P + T')(s', a')`, `T'` T's target network, copied every
//!   `target_update_every` steps. P is left fixed between consolidations, so the targets use P itself.
//! - Every `consolidate_every` environment steps P is distilled towards `P_old + T` on the states of the
//!   last `consolidate_every` stored transitions: one pass in a random order, minibatches of `batch_size`,
//!   plain SGD at `permanent_lr` on the [`Distillation`] loss: by default the mean over the minibatch of
//!   `(P(s, a) - P_old(s, a) - T(s, a))^2` at the stored action `a`, as both public codes (Anand &
//!   Precup's and FAME's `PT_DQN_half.py`: `MSELoss` of the gathered values); or `1/2 sum_{s, a}` over the
//!   minibatch and every action (fame before definitions 2). Then every parameter of T is multiplied by
//!   `decay` and T's target network copied, so that `P + T'` is the consolidated function.
//!
//! The fast checkpoint holds both networks (`permanent.*`, `transient.*`; [`NetSpec::PtQNet`]); the
//! permanent network alone is a plain Q-network ([`PtQNet::permanent`]), what the paper calls the
//! prediction that persists.

use candle_core::{Device, Tensor};
use fame_envs::{ActionBatch, Env, ObsRef, Space};

use crate::dqn::{byte_transitions, Dqn, DqnConfig};
use crate::export::{merged, ExportError, Q_VALUES};
use crate::learner::{self, Bc, Learner, NetSpec, Policy, Transitions};
use crate::maths::argmax;
use crate::dqn::net::{im2col_hwc, QNet, QNetConfig};
use crate::params::NamedParam;
use crate::dqn::grad::{self, Activations, Gradients, ParamsRead};
use crate::rng::Rng;

/// Settings of a PT-DQN learner.
#[derive(Clone, Debug, PartialEq)]
pub struct PtDqnConfig {
    /// The transient network's DQN, its network already the half-size one ([`PtDqnConfig::new`]).
    pub transient: DqnConfig,
    /// SGD learning rate of the permanent network's distillation.
    pub permanent_lr: f64,
    /// Factor on the transient network's parameters after each consolidation.
    pub decay: f32,
    /// Environment steps between consolidations (and the stored transitions they distil on).
    pub consolidate_every: u64,
    pub distillation: Distillation,
}

/// The loss P is distilled on towards `y = P_old + T`.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Distillation {
    /// The mean over the minibatch of `(P(s, a) - y(s, a))^2` at the stored action (both public codes).
    TakenAction,
    /// `1/2 sum` over the minibatch and every action of `(P(s, a) - y(s, a))^2`.
    AllActions,
}

impl PtDqnConfig {
    /// The paper's MinAtar settings over the DQN settings `dqn`: two networks of half `dqn`'s network,
    /// T trained with `dqn`'s settings at lr 1e-4, P at SGD lr 1e-8, decay 0.75, a consolidation every
    /// 50,000 steps.
    pub fn new(dqn: DqnConfig) -> Self {
        let transient = DqnConfig { net: dqn.net.halved(), lr: 1e-4, ..dqn };
        PtDqnConfig { transient, permanent_lr: 1e-8, decay: 0.75, consolidate_every: 50_000, distillation: Distillation::TakenAction }
    }
}

/// What one consolidation did: the states it distilled on and the distillation loss per state (its
/// [`Distillation`]'s, over every state) before and after.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Consolidation {
    pub states: usize,
    pub loss_before: f32,
    pub loss_after: f32,
}

/// A PT-DQN learner: T as a DQN over the prior P, and the consolidations.
pub struct PtDqn {
    cfg: PtDqnConfig,
    transient: Dqn,
    net_cfg: QNetConfig,
    rng: Rng,
    consolidations: u64,
    last: Option<Consolidation>,
}

impl PtDqn {
    /// A learner for HWC byte observations of `obs_shape` and `actions` actions; `seed` fixes both
    /// networks' initial weights and every random draw.
    pub fn new(cfg: PtDqnConfig, obs_shape: [usize; 3], actions: usize, seed: u64) -> candle_core::Result<Self> {
        if cfg.consolidate_every == 0 {
            candle_core::bail!("PT-DQN: consolidate_every must be > 0");
        }
        let mut seeds = Rng::new(seed);
        let mut transient = Dqn::new(cfg.transient.clone(), obs_shape, actions, seeds.next_u64())?;
        let net_cfg = *transient.net_config();
        let permanent = QNet::new(net_cfg, &mut Rng::new(seeds.next_u64()), &Device::Cpu)?;
        transient.set_prior(permanent).expect("the same network shape");
        Ok(PtDqn { cfg, transient, net_cfg, rng: Rng::new(seeds.next_u64()), consolidations: 0, last: None })
    }

    /// A learner for an environment with an `(H, W, C)` byte observation and discrete actions.
    pub fn for_env(cfg: PtDqnConfig, env: &dyn Env, seed: u64) -> Result<Self, String> {
        let (Space::Box { shape, .. }, Space::Discrete { n }) = (env.observation_space(), env.action_space()) else {
            return Err(format!("PT-DQN needs an (H, W, C) box observation and discrete actions; `{}` has others", env.id()));
        };
        let [h, w, c] = shape[..] else { return Err(format!("PT-DQN needs an (H, W, C) observation; `{}` has {shape:?}", env.id())) };
        Self::new(cfg, [h, w, c], *n as usize, seed).map_err(learner::err)
    }

    pub fn config(&self) -> &PtDqnConfig {
        &self.cfg
    }

    /// The transient network's DQN (its prior is the permanent network).
    pub fn transient(&self) -> &Dqn {
        &self.transient
    }

    pub fn permanent(&self) -> &QNet {
        self.transient.prior().expect("PT-DQN's transient DQN has the permanent network as its prior")
    }

    /// Consolidations so far, and the last one's report.
    pub fn consolidations(&self) -> (u64, Option<Consolidation>) {
        (self.consolidations, self.last)
    }

    /// Records one environment step (T updates when due) and consolidates every `consolidate_every` steps.
    pub fn observe(&mut self, obs: &[u8], action: usize, reward: f32, next_obs: &[u8], terminated: bool) -> candle_core::Result<()> {
        self.transient.observe(obs, action, reward, next_obs, terminated)?;
        if self.transient.env_steps().is_multiple_of(self.cfg.consolidate_every) {
            self.consolidate()?;
        }
        Ok(())
    }

    /// Distils P towards `P_old + T` on the states of the last `consolidate_every` stored transitions, then
    /// decays T and copies its target (see the module documentation). Nothing to do on an empty replay.
    pub fn consolidate(&mut self) -> candle_core::Result<Option<Consolidation>> {
        let cfg = self.net_cfg;
        let (ol, a) = (cfg.obs_len(), cfg.actions);
        let replay = self.transient.replay();
        let m = (self.cfg.consolidate_every as usize).min(replay.len());
        if m == 0 {
            return Ok(None);
        }
        let (mut obs, mut taken) = (Vec::with_capacity(m * ol), Vec::with_capacity(m));
        for k in 0..m {
            obs.extend_from_slice(replay.obs(replay.recent(k)));
            taken.push(replay.action(replay.recent(k))[0] as usize);
        }
        let loss = self.cfg.distillation;
        let p = self.transient.prior().expect("PT-DQN's transient DQN has the permanent network as its prior");
        let t = self.transient.online();
        let p_old = p.q_values(&obs, m)?;
        let targets: Vec<f32> = p_old.iter().zip(t.q_values(&obs, m)?).map(|(x, y)| x + y).collect();
        let loss_before = distillation_loss(loss, &p_old, &targets, &taken, a);

        // One pass over the states in a random order (Fisher-Yates), SGD per minibatch.
        let mut order: Vec<usize> = (0..m).collect();
        for i in (1..m).rev() {
            order.swap(i, self.rng.below(i as u64 + 1) as usize);
        }
        let b = self.cfg.transient.batch_size;
        let pl = cfg.positions() * cfg.patch_len();
        let (mut batch, mut patches) = (vec![0u8; b * ol], vec![0f32; b * pl]);
        let (mut act, mut grads, mut d_q) = (Activations::new(&cfg, b), Gradients::new(&cfg, b), vec![0f32; b * a]);
        let lr = self.cfg.permanent_lr as f32;
        for chunk in order.chunks(b) {
            let n = chunk.len();
            for (k, &i) in chunk.iter().enumerate() {
                batch[k * ol..(k + 1) * ol].copy_from_slice(&obs[i * ol..(i + 1) * ol]);
            }
            im2col_hwc(&cfg, &batch[..n * ol], n, &mut patches[..n * pl]);
            {
                let read = ParamsRead::of(p);
                let params = read.params()?;
                grad::forward(&cfg, &params, &patches, n, &mut act);
                for (k, &i) in chunk.iter().enumerate() {
                    let (q, y) = (&act.q(&cfg, n)[k * a..(k + 1) * a], &targets[i * a..(i + 1) * a]);
                    for j in 0..a {
                        d_q[k * a + j] = match loss {
                            // d/dP(s, a) of 1/n sum_s (P(s, a) - y(s, a))^2, at the stored action only.
                            Distillation::TakenAction if j == taken[i] => 2.0 * (q[j] - y[j]) / n as f32,
                            Distillation::TakenAction => 0.0,
                            // d/dP of 1/2 sum (P - y)^2 is P - y.
                            Distillation::AllActions => q[j] - y[j],
                        };
                    }
                }
                grad::backward(&cfg, &params, &patches, n, &act, &d_q[..n * a], &mut grads, false);
            }
            for (var, g) in p.vars().iter().zip(grads.as_slices()) {
                let g = Tensor::from_slice(g, var.shape(), var.device())?;
                var.set(&(var.as_tensor() - (g * lr as f64)?)?)?;
            }
        }
        let loss_after = distillation_loss(loss, &p.q_values(&obs, m)?, &targets, &taken, a);

        for var in t.vars() {
            var.set(&(var.as_tensor() * self.cfg.decay as f64)?)?;
        }
        self.transient.sync_target()?;
        self.consolidations += 1;
        self.last = Some(Consolidation { states: m, loss_before, loss_after });
        Ok(self.last)
    }

    /// The policy of both networks as they are now.
    pub fn policy_net(&self) -> candle_core::Result<PtQNet> {
        Ok(PtQNet { permanent: self.permanent().duplicate()?, transient: self.transient.online().duplicate()? })
    }
}

/// The distillation loss over every state, from P's values `q` (`n x a` row-major, as `targets`) and the
/// stored actions `taken`: the mean of `(P(s, a) - y(s, a))^2` at the stored actions, or the mean over
/// states of `1/2 sum_a (P(s, a) - y(s, a))^2`.
fn distillation_loss(loss: Distillation, q: &[f32], targets: &[f32], taken: &[usize], a: usize) -> f32 {
    let n = taken.len();
    let sum: f64 = match loss {
        Distillation::TakenAction => taken.iter().enumerate().map(|(i, &t)| ((q[i * a + t] - targets[i * a + t]) as f64).powi(2)).sum(),
        Distillation::AllActions => q.iter().zip(targets).map(|(q, y)| 0.5 * ((q - y) as f64).powi(2)).sum(),
    };
    (sum / n as f64) as f32
}

/// PT-DQN's two networks as a policy: greedy in `P + T`.
pub struct PtQNet {
    pub permanent: QNet,
    pub transient: QNet,
}

const PERMANENT: &str = "permanent.";
const TRANSIENT: &str = "transient.";

impl PtQNet {
    /// The two networks of shape `cfg` from parameters named `permanent.*` and `transient.*`.
    pub fn from_parameters(cfg: QNetConfig, params: &[NamedParam]) -> Result<Self, String> {
        if let Some(p) = params.iter().find(|p| !p.name.starts_with(PERMANENT) && !p.name.starts_with(TRANSIENT)) {
            return Err(format!("parameter `{}` is of neither PT-DQN network ({PERMANENT}* or {TRANSIENT}*)", p.name));
        }
        let part = |prefix: &str| -> Result<QNet, String> {
            let own: Vec<NamedParam> = params
                .iter()
                .filter_map(|p| p.name.strip_prefix(prefix).map(|name| NamedParam { name: name.to_string(), ..p.clone() }))
                .collect();
            QNet::from_parameters(cfg, &own, &Device::Cpu).map_err(|e| format!("the {}network: {e}", prefix.replace('.', " ")))
        };
        Ok(PtQNet { permanent: part(PERMANENT)?, transient: part(TRANSIENT)? })
    }

    /// `P(s, .) + T(s, .)` of `n` HWC byte observations, `(n, A)` row-major.
    pub fn q_values(&self, obs: &[u8], n: usize) -> candle_core::Result<Vec<f32>> {
        Ok(self.permanent.q_values(obs, n)?.iter().zip(self.transient.q_values(obs, n)?).map(|(p, t)| p + t).collect())
    }
}

impl Policy for PtQNet {
    fn spec(&self) -> NetSpec {
        NetSpec::PtQNet(*self.permanent.config())
    }

    fn actions(&self, obs: ObsRef<'_>, n: usize, out: &mut ActionBatch) -> Result<(), String> {
        let ObsRef::U8(obs) = obs else { return Err("a PT-DQN policy takes byte observations; the task gives floats".into()) };
        let q = self.q_values(obs, n).map_err(learner::err)?;
        *out = ActionBatch::Discrete(q.chunks(self.permanent.config().actions).map(argmax).collect());
        Ok(())
    }

    fn parameters(&self) -> Result<Vec<NamedParam>, String> {
        let mut out = Vec::new();
        for (prefix, net) in [(PERMANENT, &self.permanent), (TRANSIENT, &self.transient)] {
            out.extend(net.named_parameters().map_err(learner::err)?.into_iter().map(|p| NamedParam { name: format!("{prefix}{}", p.name), ..p }));
        }
        Ok(out)
    }

    /// The graph of [`crate::dqn::onnx::qnet_onnx`] twice, on one cast of the observation, the two Q-values
    /// added: `q_values = permanent(obs) + transient(obs)`.
    fn onnx(&self, metadata: &[(String, String)]) -> Result<fame_onnx::Model, ExportError> {
        let cfg = *self.permanent.config();
        let pairs = crate::dqn::onnx::q_metadata("ptdqn", &NetSpec::PtQNet(cfg), &cfg);
        let mut g = fame_onnx::Graph::new("fame_ptdqn_qnet");
        g.doc_string = format!("PT-DQN: Q = permanent + transient, two Q-networks of conv {} and hidden {}", cfg.conv_channels, cfg.hidden);
        crate::dqn::onnx::add_network(&mut g, &self.permanent, PERMANENT, "permanent.q")?;
        crate::dqn::onnx::add_network(&mut g, &self.transient, TRANSIENT, "transient.q")?;
        g.nodes.push(fame_onnx::Node::new("Add", "permanent_plus_transient", &["permanent.q", "transient.q"], &[Q_VALUES]));
        crate::dqn::onnx::finish_q_graph(&mut g, &cfg);
        let mut model = fame_onnx::Model::new(g).with_doc_string("fame PT-DQN Q-networks (fame-trainers, fame-onnx)");
        model.metadata = merged(pairs, metadata)?;
        Ok(model)
    }

    fn into_any(self: Box<Self>) -> Box<dyn std::any::Any> {
        self
    }
}

/// PT-DQN steps one environment and has no warm-up: a new task continues both networks.
impl Learner for PtDqn {
    fn n_envs(&self) -> usize {
        1
    }

    fn policy_spec(&self) -> NetSpec {
        NetSpec::PtQNet(self.net_cfg)
    }

    fn policy(&self) -> Result<Box<dyn Policy>, String> {
        Ok(Box::new(self.policy_net().map_err(learner::err)?))
    }

    fn act(&mut self, obs: ObsRef<'_>, n: usize) -> Result<ActionBatch, String> {
        Learner::act(&mut self.transient, obs, n)
    }

    fn observe(&mut self, step: &Transitions<'_>, _now: ObsRef<'_>, _starts: &[bool]) -> Result<(), String> {
        byte_transitions(step, "training step", "PT-DQN", |o, a, r, next, term| self.observe(o, a, r, next, term))
    }

    fn remember(&mut self, step: &Transitions<'_>) -> Result<(), String> {
        Learner::remember(&mut self.transient, step)
    }

    fn continue_from(&mut self, params: &[NamedParam]) -> Result<(), String> {
        let stored = PtQNet::from_parameters(self.net_cfg, params)?;
        self.permanent().copy_from(&stored.permanent).map_err(learner::err)?;
        self.transient.load_parameters(&stored.transient.named_parameters().map_err(learner::err)?)
    }

    fn start_from_meta(&mut self, _meta: Box<dyn Policy>, _bc: Bc) -> Result<(), String> {
        Err("PT-DQN has no meta warm-up: a new task continues both networks".into())
    }

    fn checkpoint(&self) -> Result<(NetSpec, Vec<NamedParam>), String> {
        Ok((self.policy_spec(), self.policy_net().map_err(learner::err)?.parameters()?))
    }

    fn status(&self) -> String {
        format!(", {} consolidations", self.consolidations)
    }

    fn summary(&self) -> String {
        match self.last {
            Some(c) => format!(", {} consolidations, the last on {} states: distillation loss {:.4} -> {:.4}", self.consolidations, c.states, c.loss_before, c.loss_after),
            None => ", no consolidation".into(),
        }
    }

    fn as_any_mut(&mut self) -> &mut dyn std::any::Any {
        self
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::dqn::NetPreset;

    fn learner(cfg: PtDqnConfig, seed: u64) -> PtDqn {
        PtDqn::new(cfg, [10, 10, 4], 3, seed).unwrap()
    }

    fn params(net: &QNet) -> Vec<f32> {
        net.named_parameters().unwrap().into_iter().flat_map(|p| p.data).collect()
    }

    fn random_obs(rng: &mut Rng) -> Vec<u8> {
        (0..400).map(|_| (rng.uniform() < 0.3) as u8).collect()
    }

    /// The paper's settings on half the learner's network.
    #[test]
    fn the_two_networks_are_half_the_learners() {
        let cfg = PtDqnConfig::new(DqnConfig::paper());
        assert_eq!(cfg.transient.net, NetPreset::Sized { conv_channels: 16, hidden: 128 });
        assert_eq!((cfg.transient.lr, cfg.permanent_lr, cfg.decay, cfg.consolidate_every), (1e-4, 1e-8, 0.75, 50_000));
        let pt = learner(cfg, 1);
        assert_eq!(*pt.permanent().config(), QNetConfig::minatar(10, 10, 4, 3));
        assert_eq!(pt.transient().online().config(), pt.permanent().config());
    }

    /// A consolidation lowers the distillation loss on the states it distils on, moves P only, and
    /// multiplies every parameter of T by the decay; the behaviour then acts on P + T.
    #[test]
    fn consolidation_distils_into_p_and_decays_t() {
        let cfg = PtDqnConfig { permanent_lr: 1e-3, consolidate_every: 200, ..PtDqnConfig::new(DqnConfig { batch_size: 16, learning_starts: 16, ..DqnConfig::paper() }) };
        let mut pt = learner(cfg, 4);
        let mut rng = Rng::new(2);
        let mut obs = random_obs(&mut rng);
        let (mut t_before, mut p_before) = (Vec::new(), Vec::new());
        for step in 1..=200u64 {
            let next = random_obs(&mut rng);
            if step == 200 {
                // The consolidation happens within this step, after T's update.
                pt.transient.observe(&obs, (step % 3) as usize, 1.0, &next, false).unwrap();
                t_before = params(pt.transient().online());
                p_before = params(pt.permanent());
                assert!(pt.consolidate().unwrap().is_some());
                break;
            }
            pt.observe(&obs, (step % 3) as usize, (step % 2) as f32, &next, step % 17 == 0).unwrap();
            obs = next;
        }
        assert_eq!(pt.consolidations().0, 1, "no consolidation before step 200");
        let c = pt.consolidations().1.unwrap();
        assert_eq!(c.states, 200);
        assert!(c.loss_after < 0.9 * c.loss_before, "distillation loss {} -> {}", c.loss_before, c.loss_after);
        assert_ne!(params(pt.permanent()), p_before);
        let decayed: Vec<f32> = t_before.iter().map(|x| x * 0.75).collect();
        let t_after = params(pt.transient().online());
        for (got, want) in t_after.iter().zip(&decayed) {
            assert!((got - want).abs() <= 1e-7 * want.abs(), "T decayed to {got}, want {want}");
        }
        assert_eq!(params(pt.transient().online()), pt.transient().target_parameters().unwrap().into_iter().flat_map(|p| p.data).collect::<Vec<_>>());
        // The policy's Q is P + T.
        let policy = pt.policy_net().unwrap();
        let q = policy.q_values(&obs, 1).unwrap();
        let (p, t) = (pt.permanent().q_values(&obs, 1).unwrap(), pt.transient().q_values(&obs, 1).unwrap());
        for j in 0..3 {
            assert_eq!(q[j], p[j] + t[j]);
        }
    }

    /// One consolidation over one minibatch is one SGD step on the configured distillation loss, held to
    /// candle's autograd of that loss written as the public codes write it: `MSELoss(P(s).gather(a), y)`,
    /// the mean over the minibatch at the stored actions (or half the sum over every state and action).
    #[test]
    fn distillation_is_one_sgd_step_on_the_authors_loss() {
        use crate::dqn::net::obs_to_nchw;
        for distillation in [Distillation::TakenAction, Distillation::AllActions] {
            let dqn = DqnConfig { batch_size: 16, learning_starts: 1000, ..DqnConfig::paper() };
            let cfg = PtDqnConfig { permanent_lr: 0.05, consolidate_every: 16, distillation, ..PtDqnConfig::new(dqn) };
            let mut pt = learner(cfg, 9);
            let mut rng = Rng::new(4);
            for i in 0..16 {
                let (o, next) = (random_obs(&mut rng), random_obs(&mut rng));
                pt.transient.remember(&o, i % 3, 0.0, &next, false);
            }
            // y = P_old + T at the stored states, and the expected step from candle's gradient of the loss.
            let replay = pt.transient().replay();
            let states: Vec<u8> = (0..16).flat_map(|k| replay.obs(replay.recent(k)).to_vec()).collect();
            let taken: Vec<u32> = (0..16).map(|k| replay.action(replay.recent(k))[0]).collect();
            let net_cfg = *pt.permanent().config();
            let x = obs_to_nchw(&net_cfg, &states, 16, &Device::Cpu).unwrap();
            let y = (pt.permanent().forward_nchw(&x).unwrap() + pt.transient().online().forward_nchw(&x).unwrap()).unwrap().detach();
            let q = pt.permanent().forward_nchw(&x).unwrap();
            let loss = match distillation {
                Distillation::TakenAction => {
                    let idx = Tensor::from_slice(&taken, (16, 1), &Device::Cpu).unwrap();
                    let d = (q.gather(&idx, 1).unwrap() - y.gather(&idx, 1).unwrap()).unwrap();
                    d.sqr().unwrap().mean_all().unwrap()
                }
                Distillation::AllActions => ((q - &y).unwrap().sqr().unwrap().sum_all().unwrap() * 0.5).unwrap(),
            };
            let grads = loss.backward().unwrap();
            let expected: Vec<f32> = pt
                .permanent()
                .vars()
                .iter()
                .flat_map(|v| (v.as_tensor() - (grads.get(v).unwrap() * 0.05).unwrap()).unwrap().flatten_all().unwrap().to_vec1::<f32>().unwrap())
                .collect();
            let before = params(pt.permanent());
            pt.consolidate().unwrap().unwrap();
            let after = params(pt.permanent());
            let moved: f32 = after.iter().zip(&before).map(|(a, b)| (a - b).abs()).sum();
            assert!(moved > 0.0, "{distillation:?}: P did not move");
            for (i, (got, want)) in after.iter().zip(&expected).enumerate() {
                assert!((got - want).abs() <= 1e-5 * want.abs().max(1e-2), "{distillation:?}: parameter {i}: {got} vs {want}");
            }
        }
    }

    /// The loss a consolidation reports, by hand: two states, two actions.
    #[test]
    fn distillation_loss_by_hand() {
        let (q, y, taken) = ([1.0, 2.0, 3.0, 4.0], [0.0, 0.0, 0.0, 1.0], [1, 0]);
        // Taken: state 0 at action 1 (2 - 0)^2 = 4, state 1 at action 0 (3 - 0)^2 = 9: mean 6.5.
        assert_eq!(distillation_loss(Distillation::TakenAction, &q, &y, &taken, 2), 6.5);
        // All: 1/2 (1 + 4 + 9 + 9) = 11.5 over two states: 5.75.
        assert_eq!(distillation_loss(Distillation::AllActions, &q, &y, &taken, 2), 5.75);
    }

    /// The checkpoint holds both networks under their prefixes and a fresh learner continues from it
    /// exactly.
    #[test]
    fn checkpoints_round_trip_both_networks() {
        let pt = learner(PtDqnConfig::new(DqnConfig::paper()), 5);
        let (spec, stored) = Learner::checkpoint(&pt).unwrap();
        assert_eq!(spec, NetSpec::PtQNet(QNetConfig::minatar(10, 10, 4, 3)));
        assert_eq!(stored.len(), 12);
        assert!(stored[..6].iter().all(|p| p.name.starts_with("permanent.")) && stored[6..].iter().all(|p| p.name.starts_with("transient.")));
        let mut other = learner(PtDqnConfig::new(DqnConfig::paper()), 6);
        assert_ne!(Learner::checkpoint(&other).unwrap().1, stored);
        other.continue_from(&stored).unwrap();
        assert_eq!(Learner::checkpoint(&other).unwrap().1, stored);
        let loaded = crate::registry::load_policy(&spec, &stored).unwrap();
        assert_eq!(loaded.parameters().unwrap(), stored);
        let err = PtQNet::from_parameters(QNetConfig::minatar(10, 10, 4, 3), &stored[..6]).err().unwrap();
        assert!(err.contains("the transient network") && err.contains("missing"), "{err}");
    }
}
