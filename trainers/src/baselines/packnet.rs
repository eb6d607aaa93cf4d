//! PackNet (Mallya & Lazebnik, "PackNet: Adding Multiple Tasks to a Single Network by Iterative
//! Pruning", CVPR 2018), implemented from the paper and as CompoNet's and Continual World's continual-RL
//! runs use it, over any learner whose optimisers take masks ([`Learner::set_train_masks`]: DQN, SAC, PPO).
//!
//! One network; every element of a weight tensor (the convolution and linear weights, not the biases nor
//! the output heads) has an owner: 0 free, `p + 1` the task at position `p`. At task position `p`:
//!
//! ```text
//! train:   the free weights, the heads (and, at the first task only, the biases); the weights owned by
//!          earlier tasks and (after the first task) the biases are held, bit for bit
//! prune:   after (1 - retrain_fraction) of the task's training steps: in each weight tensor, of its free
//!          weights keep the round(share * size) largest in magnitude (ties: lowest index), own them by
//!          p + 1, set the other free ones to 0
//! retrain: the rest of the task, training only the weights p + 1 owns and the heads
//! ```
//!
//! So at the end of task `p` every free weight is 0 in the network (its checkpoint holds their values
//! from before the pruning with [`PackNetConfig::restore_free`]), and the network for task `i <= p`
//! ([`task_view`]) is
//! the weights owned by tasks `<= i` with task `i`'s head: exactly the network at the end of task `i`,
//! which is PackNet's zero forgetting. The heads of the tasks are the pipeline's to keep (one per task, as
//! its MultiHead baseline keeps them); the owners travel in the fast checkpoint as tensors named
//! [`OWNER_PREFIX`]`<weight>` (owner numbers as f32, exact below 2^24).

use std::collections::BTreeMap;

use fame_envs::{ActionBatch, ObsRef};

use crate::learner::{Bc, Learner, NetSpec, Policy, TrainMasks, Transitions};
use crate::params::NamedParam;

/// The name prefix of everything a PackNet checkpoint holds beside the network.
pub const STORED_PREFIX: &str = "packnet.";

/// The name prefix of a weight tensor's owners in a PackNet checkpoint.
pub const OWNER_PREFIX: &str = "packnet.owner.";

/// Settings of a PackNet learner for one task of a sequence.
#[derive(Clone, Debug, PartialEq)]
pub struct PackNetConfig {
    /// The task's position in the sequence (its weights are owned by `position + 1`).
    pub position: u16,
    /// The share of each weight tensor a task keeps at its pruning (the paper's 1 / number of tasks).
    pub share: f64,
    /// The share of a task's training steps after its pruning, retraining the kept weights.
    pub retrain_fraction: f64,
    /// Only the parameters whose names start with this are PackNet's (owned, pruned, held, one head per
    /// task); the others train as the inner learner's do. SAC's `actor.`: the authors' Meta-World PackNet
    /// packs the actor and builds fresh critics at every task (the pipeline's part). `None`: the whole
    /// network.
    pub scope: Option<String>,
    /// The free weights the pruning set to 0 get their values from before it back in the task's checkpoint
    /// (so the next task trains from them), as CompoNet's PackNet (`set_view(None)` at save); `false`: they
    /// stay 0 (the PackNet paper). Either way they are 0 while the task retrains and in every task's view.
    pub restore_free: bool,
}

/// Each weight tensor's owner per element (0 free, `p + 1` task position `p`).
pub type Owners = BTreeMap<String, Vec<u16>>;

/// What PackNet does with a parameter of a network.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Part {
    /// A convolution or linear weight: owned element by element, pruned, held once owned.
    Weight,
    /// A bias: trained at the first task, held after it.
    Bias,
    /// An output layer: one per task, kept by the pipeline.
    Head,
    /// Anything else the learner trains (SAC's temperature): trained as usual; or stored beside the
    /// network ([`STORED_PREFIX`]).
    Other,
}

/// The part of parameter `name` of a network of `spec` whose PackNet parameters are those under `scope`
/// (all with `None`, [`PackNetConfig::scope`]).
pub fn part(spec: &NetSpec, scope: Option<&str>, name: &str) -> Part {
    if name.starts_with(STORED_PREFIX) || scope.is_some_and(|s| !name.starts_with(s)) {
        Part::Other
    } else if spec.head_parameters().iter().any(|h| h == name) {
        Part::Head
    } else if name.ends_with(".weight") {
        Part::Weight
    } else if name.ends_with(".bias") {
        Part::Bias
    } else {
        Part::Other
    }
}

/// The owners stored among a checkpoint's parameters: one tensor for every weight of `spec`'s network that
/// PackNet packs (the weights with an owner tensor; at least one). [`Learner::continue_from`] holds them to
/// the learner's own [`PackNetConfig::scope`].
pub fn stored_owners(spec: &NetSpec, params: &[NamedParam]) -> Result<Owners, String> {
    let mut owners = Owners::new();
    for p in params.iter().filter(|p| part(spec, None, &p.name) == Part::Weight) {
        let name = format!("{OWNER_PREFIX}{}", p.name);
        let Some(o) = params.iter().find(|o| o.name == name) else { continue };
        if o.data.len() != p.data.len() {
            return Err(format!("`{name}`: {} owners for {} weights", o.data.len(), p.data.len()));
        }
        let ids = o.data.iter().map(|&v| (v >= 0.0 && v.fract() == 0.0 && v <= u16::MAX as f32).then_some(v as u16)).collect::<Option<Vec<u16>>>();
        owners.insert(p.name.clone(), ids.ok_or_else(|| format!("`{name}`: an owner that is not a task number"))?);
    }
    if owners.is_empty() {
        return Err(format!("no `{OWNER_PREFIX}*` tensors: not a PackNet checkpoint"));
    }
    Ok(owners)
}

/// The owners as checkpoint tensors, shaped as their weights in `params`.
pub fn owner_params(owners: &Owners, params: &[NamedParam]) -> Vec<NamedParam> {
    params
        .iter()
        .filter_map(|p| owners.get(&p.name).map(|o| NamedParam { name: format!("{OWNER_PREFIX}{}", p.name), shape: p.shape.clone(), data: o.iter().map(|&v| v as f32).collect() }))
        .collect()
}

/// The network of the task at `position`: `params` without what is stored beside it, every weight owned
/// by a later task (or free) set to 0.
pub fn task_view(params: &[NamedParam], owners: &Owners, position: u16) -> Vec<NamedParam> {
    params
        .iter()
        .filter(|p| !p.name.starts_with(STORED_PREFIX))
        .map(|p| match owners.get(&p.name) {
            Some(o) => {
                let data = p.data.iter().zip(o).map(|(&w, &o)| if o == 0 || o > position + 1 { 0.0 } else { w }).collect();
                NamedParam { data, ..p.clone() }
            }
            None => p.clone(),
        })
        .collect()
}

/// The indices of the free weights (`owner == 0`) to keep: the `keep` largest in magnitude, lowest index
/// first among equals.
fn largest_free(weights: &[f32], owners: &[u16], keep: usize) -> Vec<usize> {
    let mut free: Vec<usize> = (0..weights.len()).filter(|&i| owners[i] == 0).collect();
    free.sort_by(|&a, &b| weights[b].abs().total_cmp(&weights[a].abs()).then(a.cmp(&b)));
    free.truncate(keep);
    free
}

/// What a task's pruning did, over all weight tensors.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Pruning {
    /// Weights the task now owns, and the weight elements of the network.
    pub kept: usize,
    pub weights: usize,
    /// Weights still free after it.
    pub free: usize,
}

/// A learner trained as PackNet's task `cfg.position` (see the module doc).
pub struct PackNet {
    inner: Box<dyn Learner>,
    cfg: PackNetConfig,
    spec: NetSpec,
    owners: Owners,
    /// The biases and their sizes.
    biases: Vec<(String, usize)>,
    /// Training steps seen, and the step count at which the pruning is due.
    seen: u64,
    prune_at: u64,
    pruning: Option<Pruning>,
    /// The weight tensors as they were before the pruning (with `restore_free`).
    before_pruning: BTreeMap<String, Vec<f32>>,
}

impl PackNet {
    /// PackNet over a fresh `inner` learner: every weight free (the first task; a later task takes the
    /// owners of the previous one through [`Learner::continue_from`]).
    pub fn new(inner: Box<dyn Learner>, cfg: PackNetConfig) -> Result<Self, String> {
        if !(cfg.share > 0.0 && cfg.share <= 1.0) || !(cfg.retrain_fraction > 0.0 && cfg.retrain_fraction < 1.0) {
            return Err(format!("PackNet: share {} must be in (0, 1] and retrain_fraction {} in (0, 1)", cfg.share, cfg.retrain_fraction));
        }
        let (spec, params) = inner.checkpoint()?;
        let (spec_ref, scope) = (&spec, cfg.scope.as_deref());
        let of = |kind: Part| params.iter().filter(move |p| part(spec_ref, scope, &p.name) == kind).map(|p| (p.name.clone(), p.data.len()));
        let owners = of(Part::Weight).map(|(n, len)| (n, vec![0; len])).collect();
        let biases = of(Part::Bias).collect();
        Ok(PackNet { inner, cfg, spec, owners, biases, seen: 0, prune_at: 0, pruning: None, before_pruning: BTreeMap::new() })
    }

    pub fn owners(&self) -> &Owners {
        &self.owners
    }

    /// What the task's pruning did (none before it).
    pub fn pruning(&self) -> Option<Pruning> {
        self.pruning
    }

    /// The masks of what trains now: before the pruning the free weights, after it the task's own; the
    /// biases at the first task only; heads and the rest always.
    fn masks(&self) -> TrainMasks {
        let own = if self.pruning.is_some() { self.cfg.position + 1 } else { 0 };
        let mut masks: TrainMasks = self.owners.iter().map(|(n, o)| (n.clone(), o.iter().map(|&o| if o == own { 1.0 } else { 0.0 }).collect())).collect();
        if self.cfg.position > 0 {
            masks.extend(self.biases.iter().map(|(n, len)| (n.clone(), vec![0.0; *len])));
        }
        masks
    }

    /// Prunes the free weights to the task's share and holds all but its own from now on.
    pub fn prune(&mut self) -> Result<Pruning, String> {
        let (_, mut params) = self.inner.checkpoint()?;
        let own = self.cfg.position + 1;
        let (mut kept, mut weights, mut free) = (0, 0, 0);
        for p in params.iter_mut() {
            let Some(owners) = self.owners.get_mut(&p.name) else { continue };
            if self.cfg.restore_free {
                self.before_pruning.insert(p.name.clone(), p.data.clone());
            }
            let keep = (self.cfg.share * p.data.len() as f64).round() as usize;
            for i in largest_free(&p.data, owners, keep) {
                owners[i] = own;
                kept += 1;
            }
            for (w, o) in p.data.iter_mut().zip(owners.iter()) {
                if *o == 0 {
                    *w = 0.0;
                    free += 1;
                }
            }
            weights += p.data.len();
        }
        self.inner.continue_from(&params)?;
        let pruning = Pruning { kept, weights, free };
        self.pruning = Some(pruning);
        self.inner.set_train_masks(&self.masks())?;
        Ok(pruning)
    }
}

impl Learner for PackNet {
    fn n_envs(&self) -> usize {
        self.inner.n_envs()
    }

    fn policy_spec(&self) -> NetSpec {
        self.inner.policy_spec()
    }

    fn policy(&self) -> Result<Box<dyn Policy>, String> {
        self.inner.policy()
    }

    fn act(&mut self, obs: ObsRef<'_>, n: usize) -> Result<ActionBatch, String> {
        self.inner.act(obs, n)
    }

    /// Learns from the step, then prunes when the step count reaches the pruning point.
    fn observe(&mut self, step: &Transitions<'_>, now: ObsRef<'_>, starts: &[bool]) -> Result<(), String> {
        self.inner.observe(step, now, starts)?;
        self.seen += step.n() as u64;
        if self.pruning.is_none() && self.seen >= self.prune_at {
            self.prune()?;
        }
        Ok(())
    }

    fn remember(&mut self, step: &Transitions<'_>) -> Result<(), String> {
        self.inner.remember(step)
    }

    /// Places the pruning after `1 - retrain_fraction` of the `steps` (at the last vector step at the
    /// latest).
    fn begin_training(&mut self, steps: u64) {
        self.inner.begin_training(steps);
        self.seen = 0;
        let n = self.inner.n_envs() as u64;
        self.prune_at = (steps - (self.cfg.retrain_fraction * steps as f64).round() as u64).min(steps / n * n);
    }

    /// Continues from the previous task's PackNet checkpoint (its network with this task's head, and the
    /// owners), training the free weights and holding the rest.
    fn continue_from(&mut self, params: &[NamedParam]) -> Result<(), String> {
        let owners = stored_owners(&self.spec, params)?;
        if !owners.keys().eq(self.owners.keys()) {
            let names = |o: &Owners| o.keys().cloned().collect::<Vec<_>>().join(", ");
            return Err(format!("the checkpoint's PackNet weights ({}) are not this learner's ({})", names(&owners), names(&self.owners)));
        }
        self.inner.continue_from(params)?;
        self.owners = owners;
        self.pruning = None;
        self.before_pruning.clear();
        self.inner.set_train_masks(&self.masks())
    }

    fn start_from_meta(&mut self, _meta: Box<dyn Policy>, _bc: Bc) -> Result<(), String> {
        Err("PackNet has no meta policy to start from".into())
    }

    /// The network with the owners (before the pruning, the task owns none yet); after it, with
    /// `restore_free`, the free weights hold their values from before it.
    fn checkpoint(&self) -> Result<(NetSpec, Vec<NamedParam>), String> {
        let (spec, mut params) = self.inner.checkpoint()?;
        for p in params.iter_mut() {
            let (Some(before), Some(owners)) = (self.before_pruning.get(&p.name), self.owners.get(&p.name)) else { continue };
            for ((w, &b), &o) in p.data.iter_mut().zip(before).zip(owners) {
                if o == 0 {
                    *w = b;
                }
            }
        }
        params.extend(owner_params(&self.owners, &params));
        Ok((spec, params))
    }

    fn status(&self) -> String {
        format!("{}{}", self.inner.status(), if self.pruning.is_some() { ", retraining after the pruning" } else { "" })
    }

    fn summary(&self) -> String {
        let pruned = self.pruning.map_or(String::new(), |p| {
            let pct = |n: usize| 100.0 * n as f64 / p.weights.max(1) as f64;
            format!(", PackNet kept {:.1}% of the weights for this task, {:.1}% free", pct(p.kept), pct(p.free))
        });
        format!("{}{pruned}", self.inner.summary())
    }

    fn as_any_mut(&mut self) -> &mut dyn std::any::Any {
        self
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::dqn::{Dqn, DqnConfig, NetPreset};
    use crate::ppo::{Ppo, PpoConfig, PpoLearner};
    use crate::rng::Rng;

    fn dqn(seed: u64) -> Box<dyn Learner> {
        let cfg = DqnConfig { net: NetPreset::Sized { conv_channels: 8, hidden: 32 }, batch_size: 16, learning_starts: 16, lr: 1e-3, ..DqnConfig::paper() };
        Box::new(Dqn::new(cfg, [10, 10, 4], 3, seed).unwrap())
    }

    fn ppo(seed: u64) -> Box<dyn Learner> {
        let cfg = PpoConfig { n_envs: 2, n_steps: 16, n_minibatches: 2, update_epochs: 2, ..PpoConfig::cartpole() };
        Box::new(PpoLearner::new(Ppo::new(cfg, &[4], 2, seed).unwrap()))
    }

    /// The Nature CNN on small frames: its written-out update under PackNet's masks.
    fn ppo_cnn(seed: u64) -> Box<dyn Learner> {
        let cfg = PpoConfig { n_envs: 2, n_steps: 16, n_minibatches: 2, update_epochs: 2, ..PpoConfig::paper() };
        Box::new(PpoLearner::new(Ppo::new(cfg, &[4, 36, 36], 3, seed).unwrap()))
    }

    /// Both PPO networks with the norm clipped before the masks (CompoNet's order): Adam's masks still hold.
    fn ppo_clip_first(seed: u64) -> Box<dyn Learner> {
        let cfg = PpoConfig { n_envs: 2, n_steps: 16, n_minibatches: 2, update_epochs: 2, clip_before_masks: true, ..PpoConfig::cartpole() };
        Box::new(PpoLearner::new(Ppo::new(cfg, &[4], 2, seed).unwrap()))
    }

    fn ppo_cnn_clip_first(seed: u64) -> Box<dyn Learner> {
        let cfg = PpoConfig { n_envs: 2, n_steps: 16, n_minibatches: 2, update_epochs: 2, clip_before_masks: true, ..PpoConfig::paper() };
        Box::new(PpoLearner::new(Ppo::new(cfg, &[4, 36, 36], 3, seed).unwrap()))
    }

    fn packnet(inner: Box<dyn Learner>, position: u16) -> PackNet {
        PackNet::new(inner, PackNetConfig { position, share: 1.0 / 3.0, retrain_fraction: 0.5, scope: None, restore_free: false }).unwrap()
    }

    /// `steps` random training steps (byte images for DQN and PPO's CNN, vectors for PPO's MLP).
    fn train(l: &mut PackNet, steps: u64, seed: u64) {
        let n = l.n_envs();
        let (bytes, len) = match l.policy_spec() {
            NetSpec::QNet(_) => (true, 400),
            NetSpec::PpoNatureCnn { obs_shape, .. } => (true, obs_shape.iter().product()),
            _ => (false, 4),
        };
        let mut rng = Rng::new(seed);
        let draw = |rng: &mut Rng| -> (Vec<u8>, Vec<f32>) {
            if bytes {
                ((0..len * n).map(|_| (rng.uniform() < 0.3) as u8).collect(), vec![])
            } else {
                (vec![], (0..4 * n).map(|_| rng.uniform() as f32 - 0.5).collect())
            }
        };
        fn as_ref(o: &(Vec<u8>, Vec<f32>)) -> ObsRef<'_> {
            if o.1.is_empty() { ObsRef::U8(&o.0) } else { ObsRef::F32(&o.1) }
        }
        l.begin_training(steps);
        let mut obs = draw(&mut rng);
        for t in 0..steps / n as u64 {
            let actions = l.act(as_ref(&obs), n).unwrap();
            let next = draw(&mut rng);
            let rewards: Vec<f32> = (0..n).map(|e| ((t as usize + e) % 2) as f32).collect();
            let terminated: Vec<bool> = (0..n).map(|e| (t as usize + e) % 13 == 0).collect();
            let step = Transitions { obs: as_ref(&obs), actions: &actions, rewards: &rewards, next_obs: as_ref(&next), terminated: &terminated };
            l.observe(&step, as_ref(&next), &terminated).unwrap();
            obs = next;
        }
    }

    fn param<'a>(params: &'a [NamedParam], name: &str) -> &'a [f32] {
        &params.iter().find(|p| p.name == name).unwrap().data
    }

    /// The pruning keeps, in each weight tensor, the configured share of its free weights, the largest in
    /// magnitude, and sets the others to 0.
    #[test]
    fn pruning_keeps_the_share_of_largest_weights() {
        let mut l = PackNet::new(dqn(1), PackNetConfig { position: 0, share: 0.25, retrain_fraction: 0.2, scope: None, restore_free: false }).unwrap();
        let before = l.inner.checkpoint().unwrap().1;
        let p = l.prune().unwrap();
        let (spec, after) = l.checkpoint().unwrap();
        assert_eq!(stored_owners(&spec, &after).unwrap(), *l.owners());
        for (name, owners) in l.owners() {
            let (w0, w1) = (param(&before, name), param(&after, name));
            let kept: Vec<usize> = (0..w0.len()).filter(|&i| owners[i] == 1).collect();
            assert_eq!(kept.len(), (0.25 * w0.len() as f64).round() as usize, "{name}");
            let smallest_kept = kept.iter().map(|&i| w0[i].abs()).fold(f32::INFINITY, f32::min);
            for i in 0..w0.len() {
                if owners[i] == 1 {
                    assert_eq!(w1[i].to_bits(), w0[i].to_bits());
                } else {
                    assert_eq!((owners[i], w1[i]), (0, 0.0));
                    assert!(w0[i].abs() <= smallest_kept, "{name}[{i}] was larger than a kept weight");
                }
            }
        }
        assert_eq!((p.kept + p.free, p.weights), (p.weights, l.owners().values().map(Vec::len).sum()));
        for h in ["head.weight", "head.bias", "conv.bias"] {
            assert_eq!(param(&before, h), param(&after, h), "{h} is not pruned");
        }
    }

    /// With `restore_free` (CompoNet's PackNet) the pruning still zeroes the free weights in the network
    /// and in the task's view, but the checkpoint gives them their values from before it back, and the next
    /// task trains from them.
    #[test]
    fn restored_free_weights_are_in_the_checkpoint_not_the_view() {
        let cfg = PackNetConfig { position: 0, share: 0.25, retrain_fraction: 0.2, scope: None, restore_free: true };
        let mut l = PackNet::new(dqn(1), cfg.clone()).unwrap();
        let before = l.inner.checkpoint().unwrap().1;
        l.prune().unwrap();
        let live = l.inner.checkpoint().unwrap().1;
        let (_, stored) = l.checkpoint().unwrap();
        let view = task_view(&stored, l.owners(), 0);
        for (name, owners) in l.owners() {
            let (w0, live, stored, view) = (param(&before, name), param(&live, name), param(&stored, name), param(&view, name));
            for i in 0..w0.len() {
                let kept = owners[i] == 1;
                assert_eq!(live[i], if kept { w0[i] } else { 0.0 }, "{name}[{i}]: the network");
                assert_eq!(stored[i].to_bits(), w0[i].to_bits(), "{name}[{i}]: the checkpoint");
                assert_eq!(view[i], live[i], "{name}[{i}]: task 0's view");
            }
        }
        let mut next = PackNet::new(dqn(2), PackNetConfig { position: 1, ..cfg }).unwrap();
        next.continue_from(&l.checkpoint().unwrap().1).unwrap();
        assert_eq!(next.inner.checkpoint().unwrap().1.iter().find(|p| p.name == "fc.weight").unwrap().data, param(&before, "fc.weight"));
    }

    /// Three tasks in turn, each continuing from the last one's checkpoint: what earlier tasks own and
    /// (after the first task) the biases keep their values bit for bit, each task owns its share, and
    /// the network of task i after later tasks is the one at the end of task i (heads aside, the
    /// pipeline's to keep): PackNet's zero forgetting, measured. For DQN's written-out update, PPO's MLP
    /// through candle's autograd and PPO's CNN through its written-out update (whose gradient norms see the
    /// masked gradients).
    #[test]
    fn earlier_tasks_weights_are_held_bit_for_bit() {
        for make in [dqn as fn(u64) -> Box<dyn Learner>, ppo, ppo_cnn, ppo_clip_first, ppo_cnn_clip_first] {
            let mut ckpts: Vec<Vec<NamedParam>> = Vec::new();
            for position in 0..3u16 {
                let mut l = packnet(make(10 + position as u64), position);
                if let Some(last) = ckpts.last() {
                    l.continue_from(last).unwrap();
                }
                train(&mut l, 200, position as u64);
                assert!(l.pruning().is_some(), "pruned at step 100 of 200");
                let (spec, params) = l.checkpoint().unwrap();
                let owners = stored_owners(&spec, &params).unwrap();
                for (name, o) in &owners {
                    let own = o.iter().filter(|&&x| x == position + 1).count();
                    // A third each, the last task what the others left (8,192 weights: 2,731, 2,731, 2,730).
                    let third = (o.len() as f64 / 3.0).round() as usize;
                    assert_eq!(own, third.min(o.len() - position as usize * third), "{name}: task {position}'s share");
                }
                for (i, earlier) in ckpts.iter().enumerate() {
                    let (then, now) = (task_view(earlier, &stored_owners(&spec, earlier).unwrap(), i as u16), task_view(&params, &owners, i as u16));
                    for (a, b) in then.iter().zip(&now).filter(|(a, _)| part(&spec, None, &a.name) != Part::Head) {
                        let changed = a.data.iter().zip(&b.data).position(|(x, y)| x.to_bits() != y.to_bits());
                        assert_eq!(changed, None, "{}: task {i}'s network changed in task {position}", a.name);
                    }
                }
                if let Some(last) = ckpts.last() {
                    // The task trained: its own weights moved off the previous task's values (zero there).
                    let (name, o) = owners.iter().next().unwrap();
                    let (w0, w1) = (param(last, name), param(&params, name));
                    let moved = (0..o.len()).filter(|&i| o[i] == position + 1 && w0[i] == 0.0 && w1[i] != 0.0).count();
                    assert!(moved > 0, "{name}: task {position} trained none of its weights");
                }
                ckpts.push(params);
            }
        }
    }

    /// A checkpoint lacking its owners, or with owners that are not task numbers, is refused by name.
    #[test]
    fn bad_checkpoints_are_refused() {
        let mut l = packnet(dqn(1), 1);
        let plain = l.inner.checkpoint().unwrap().1;
        let e = l.continue_from(&plain).unwrap_err();
        assert!(e.contains("packnet.owner.") && e.contains("not a PackNet checkpoint"), "{e}");
        // One weight's owners missing: not the learner's packed weights.
        let full = l.checkpoint().unwrap().1;
        let partial: Vec<NamedParam> = full.iter().filter(|p| p.name != "packnet.owner.conv.weight").cloned().collect();
        let e = l.continue_from(&partial).unwrap_err();
        assert!(e.contains("are not this learner's") && e.contains("conv.weight"), "{e}");
        let mut bad = full;
        bad.iter_mut().find(|p| p.name == "packnet.owner.fc.weight").unwrap().data[3] = 0.5;
        assert!(l.continue_from(&bad).unwrap_err().contains("`packnet.owner.fc.weight`: an owner that is not a task number"));
    }
}
