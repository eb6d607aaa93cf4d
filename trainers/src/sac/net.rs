//! SAC's networks: the squashed-Gaussian [`Actor`] (one column, or a column per task composed as
//! ProgressiveNet's or CompoNet's) and the twin-Q [`Critic`], their layers, parameters by name and the
//! in-place Polyak op the target critics follow with.

use candle_core::{Device, Result, Tensor, Var};

use super::config::SacConfig;
use super::maths::{bounded_log_std_t, polyak_update};
use crate::columns::{column_prefix, Composition};
use crate::componet::{stack, ModuleLayers, Widths};
use crate::layer::{Init, Layer};

use crate::linalg::{cpu_f32, cpu_f32_mut};
use crate::params::{load_params, NamedParam};
use crate::rng::Rng;

pub(super) fn named(prefix: &str, layers: &[&Layer]) -> Result<Vec<NamedParam>> {
    read(targets(prefix, layers))
}

/// The values of the variables as named parameters.
pub(super) fn read(targets: Vec<(String, Vec<usize>, &Var)>) -> Result<Vec<NamedParam>> {
    targets.into_iter().map(|(name, shape, var)| Ok(NamedParam { name, shape, data: var.as_tensor().flatten_all()?.to_vec1()? })).collect()
}

/// The layers' parameters as [`load_params`] targets, named `{prefix}.<layer>.{weight,bias}`.
pub(super) fn targets<'a>(prefix: &str, layers: &[&'a Layer]) -> Vec<(String, Vec<usize>, &'a Var)> {
    layers.iter().flat_map(|l| l.shapes().into_iter().zip(l.vars()).map(|((name, shape), var)| (format!("{prefix}.{name}"), shape, var))).collect()
}

pub(super) fn load_named(prefix: &str, layers: &[&Layer], params: &[NamedParam]) -> std::result::Result<(), String> {
    load_params(targets(prefix, layers), params)
}

pub use crate::learner::ActorSpec;

/// The squashed-Gaussian actor: its `forward` gives the pre-tanh mean and the bounded log-std.
///
/// An actor of m > 1 columns, one per task, the earlier ones held, as in CompoNet's authors' Meta-World SAC:
/// - progressive (ProgressiveNet, Rusu et al. 2016): column k's `fc2` also reads every earlier column's
///   `fc1` activations through a lateral adapter (no bias), `h2 = relu(fc2 h1 + sum_j U_j h1^(j))`; its own
///   heads read its `h2`;
/// - CompoNet (Malagón et al. 2024, [`crate::componet`]): module 0 a plain actor's mean; module k > 0's mean
///   is its output head over the earlier modules' means plus its internal policy (two hidden layers over
///   `[x, obs]`, output `fc_mean`), attention and internal-policy width `hidden`, no encoder (the
///   observation itself); its log-std `fc_logstd` over its own `fc1`, `fc2`, as the authors' separate
///   log-std network.
///
/// One column is the plain actor, draw for draw.
#[derive(Debug)]
pub struct Actor {
    pub(super) fc1: Layer,
    pub(super) fc2: Layer,
    pub(super) fc_mean: Layer,
    pub(super) fc_logstd: Layer,
    pub(super) log_std_min: f32,
    pub(super) log_std_max: f32,
    /// The prefix of its parameters' names: `actor`, or `actor.col{j}` for held column j.
    pub(super) prefix: String,
    /// CompoNet's module k > 0: the internal policy and attention heads its mean comes from.
    pub(super) module: Option<ModuleLayers>,
    /// ProgressiveNet's column k: `laterals[j]` from column j's `fc1` activations into its `fc2`.
    pub(super) laterals: Vec<Layer>,
    /// The earlier columns, held, in order (none: the plain actor).
    pub(super) held: Vec<Actor>,
    pub(super) composition: Composition,
}

impl Actor {
    pub(super) fn new(cfg: &SacConfig, obs_dim: usize, act_dim: usize, rng: &mut Rng, dev: &Device) -> Result<Self> {
        let m = cfg.columns.max(1);
        let held = (0..m - 1).map(|j| Self::column(cfg, obs_dim, act_dim, j, format!("actor.{}", column_prefix(j, m).trim_end_matches('.')), rng, dev));
        let held = held.collect::<Result<Vec<_>>>()?;
        Ok(Actor { held, ..Self::column(cfg, obs_dim, act_dim, m - 1, "actor".into(), rng, dev)? })
    }

    /// Column `k` alone (column 0: the plain actor), its names under `prefix`: its layers, then CompoNet's
    /// module layers or ProgressiveNet's laterals.
    pub(super) fn column(cfg: &SacConfig, obs_dim: usize, act_dim: usize, k: usize, prefix: String, rng: &mut Rng, dev: &Device) -> Result<Self> {
        let (h, g) = (cfg.hidden, cfg.init_gain);
        let (fc1, fc2) = (Layer::new("fc1", &[h, obs_dim], g, &mut Init::Draw(rng), dev)?, Layer::new("fc2", &[h, h], g, &mut Init::Draw(rng), dev)?);
        let (fc_mean, fc_logstd) = (Layer::new("fc_mean", &[act_dim, h], g, &mut Init::Draw(rng), dev)?, Layer::new("fc_logstd", &[act_dim, h], g, &mut Init::Draw(rng), dev)?);
        let (mut module, mut laterals) = (None, Vec::new());
        match cfg.composition {
            Composition::CompoNet if k > 0 => {
                let widths = Widths { input: obs_dim, d: h, a: act_dim, hidden_layers: 2 };
                module = Some(ModuleLayers::new(&format!("{prefix}."), k, widths, g, &mut Init::Draw(rng), dev)?);
            }
            Composition::CompoNet => {}
            Composition::Progressive | Composition::ProgressiveTrunk => {
                laterals = (0..k).map(|j| Layer::lateral(&format!("{prefix}.lateral{j}.fc2"), &[h, h], g, &mut Init::Draw(rng), dev)).collect::<Result<_>>()?;
            }
        }
        let (log_std_min, log_std_max, composition) = (cfg.log_std_min, cfg.log_std_max, cfg.composition);
        Ok(Actor { fc1, fc2, fc_mean, fc_logstd, log_std_min, log_std_max, prefix, module, laterals, held: Vec::new(), composition })
    }

    /// The plain actor's layers (a CompoNet's last module's own), the written-out update's.
    pub(super) fn layers(&self) -> [&Layer; 4] {
        [&self.fc1, &self.fc2, &self.fc_mean, &self.fc_logstd]
    }

    pub fn spec(&self) -> ActorSpec {
        ActorSpec {
            obs_dim: self.fc1.inputs(),
            act_dim: self.fc_mean.outputs(),
            hidden: self.fc1.outputs(),
            log_std_min: self.log_std_min,
            log_std_max: self.log_std_max,
            columns: self.held.len() + 1,
            composition: self.composition,
        }
    }

    /// A fresh actor of `spec` (orthogonal weights of `gain`, zero biases), fixed by `seed`.
    pub fn fresh(spec: &ActorSpec, gain: f64, seed: u64) -> Result<Self> {
        let cfg = SacConfig {
            hidden: spec.hidden,
            log_std_min: spec.log_std_min,
            log_std_max: spec.log_std_max,
            init_gain: gain,
            columns: spec.columns,
            composition: spec.composition,
            ..SacConfig::paper()
        };
        Actor::new(&cfg, spec.obs_dim, spec.act_dim, &mut Rng::new(seed), &Device::Cpu)
    }

    /// An actor of `spec` with the given parameters (`actor.*`, as [`Actor::named_parameters`] gives).
    pub fn from_parameters(spec: &ActorSpec, params: &[NamedParam]) -> std::result::Result<Self, String> {
        let actor = Actor::fresh(spec, 1.0, 0).map_err(|e| e.to_string())?;
        actor.load(params)?;
        Ok(actor)
    }

    /// Every parameter as (name, shape, variable): its own layers, a CompoNet module's or its laterals, then
    /// the held columns' (the order of [`Actor::named_parameters`]).
    pub(super) fn entries(&self) -> Vec<(String, Vec<usize>, &Var)> {
        let mut out = targets(&self.prefix, &self.layers());
        for l in self.extra_layers() {
            for ((name, shape), var) in l.shapes().into_iter().zip(l.vars()) {
                out.push((name, shape, var));
            }
        }
        out.extend(self.held.iter().flat_map(|m| m.entries()));
        out
    }

    /// A CompoNet module's layers or ProgressiveNet's laterals.
    pub(super) fn extra_layers(&self) -> impl Iterator<Item = &Layer> {
        self.module.iter().flat_map(|m| m.layers()).chain(&self.laterals)
    }

    /// The parameters as plain data, `actor.{fc1,fc2,fc_mean,fc_logstd}.{weight,bias}` (of several
    /// columns: also the held columns' `actor.col{j}.*`, and a CompoNet's `actor.policy_fc{1,2}.*`,
    /// `actor.att_{out,in}.*` or a progressive actor's `actor.lateral{j}.fc2.weight`).
    pub fn named_parameters(&self) -> Result<Vec<NamedParam>> {
        read(self.entries())
    }

    /// Loads every parameter from `params` (other names ignored; all checked before anything changes).
    pub(super) fn load(&self, params: &[NamedParam]) -> std::result::Result<(), String> {
        load_params(self.entries(), params)
    }

    /// Pre-tanh `(mean, std)` of `n` observations (row-major `(n, A)` each, no gradient), in chunks of at
    /// most 1,024: what FAME-WD compares.
    pub fn mean_std(&self, obs: &[f32], n: usize) -> Result<(Vec<f32>, Vec<f32>)> {
        let (od, ad) = (self.fc1.inputs(), self.fc_mean.outputs());
        assert_eq!(obs.len(), n * od, "policy: observation length");
        let (mut means, mut stds) = (Vec::with_capacity(n * ad), Vec::with_capacity(n * ad));
        for start in (0..n).step_by(1024) {
            let m = (n - start).min(1024);
            let x = Tensor::from_slice(&obs[start * od..(start + m) * od], (m, od), &Device::Cpu)?;
            let (mean, log_std) = self.forward_with(&x, true)?;
            means.extend(mean.flatten_all()?.to_vec1::<f32>()?);
            stds.extend(log_std.exp()?.flatten_all()?.to_vec1::<f32>()?);
        }
        Ok((means, stds))
    }

    /// `tanh(mean)` of `n` observations: the deterministic (evaluation) actions, row-major `(n, A)`.
    pub fn deterministic_actions(&self, obs: &[f32], n: usize) -> Result<Vec<f32>> {
        let (mut mean, _) = self.mean_std(obs, n)?;
        mean.iter_mut().for_each(|m| *m = m.tanh());
        Ok(mean)
    }

    /// The variables that train, for an optimiser: its own layers and a CompoNet module's or its laterals
    /// (not the held columns').
    pub fn vars(&self) -> Vec<Var> {
        let extra = self.extra_layers().flat_map(|l| l.vars());
        self.all_vars().chain(extra).cloned().collect()
    }

    /// The plain layers' variables.
    pub(super) fn all_vars(&self) -> impl Iterator<Item = &Var> {
        self.layers().into_iter().flat_map(|l| l.vars())
    }

    /// The layers the written-out passes read ([`crate::sac::grad`]), in order: its own four; a progressive
    /// actor's held columns' `fc1`, each followed by the lateral from it; a CompoNet actor's module layers
    /// (internal policy, then heads), the first held module's `fc1`, `fc2` and `fc_mean`, then each later
    /// held module's layers and `fc_mean`.
    pub(super) fn written_out_layers(&self) -> Vec<&Layer> {
        let mut out: Vec<&Layer> = self.layers().to_vec();
        for (column, lateral) in self.held.iter().zip(&self.laterals) {
            out.extend([&column.fc1, lateral]);
        }
        if let (Some(module), Some((first, later))) = (&self.module, self.held.split_first()) {
            out.extend(module.layers());
            out.extend([&first.fc1, &first.fc2, &first.fc_mean]);
            for m in later {
                out.extend(m.module.iter().flat_map(|m| m.layers()));
                out.push(&m.fc_mean);
            }
        }
        out
    }

    /// The variables of [`Actor::written_out_layers`], weight then bias of each.
    pub(super) fn written_out_vars(&self) -> impl Iterator<Item = &Var> {
        self.written_out_layers().into_iter().flat_map(|l| l.vars())
    }

    /// `(mean, log_std)`, both `(n, A)`, of observations `(n, obs_dim)`; differentiable in the parameters.
    pub fn forward(&self, obs: &Tensor) -> Result<(Tensor, Tensor)> {
        self.forward_with(obs, false)
    }

    pub(super) fn trunk(&self, obs: &Tensor, detach: bool) -> Result<Tensor> {
        let h = self.fc1.forward(obs, detach)?.relu()?;
        self.fc2.forward(&h, detach)?.relu()
    }

    /// This module's mean given the earlier modules' means `phi` `(n, k, A)`.
    pub(super) fn module_mean(&self, obs: &Tensor, phi: Option<&Tensor>, detach: bool) -> Result<Tensor> {
        match &self.module {
            None => self.fc_mean.forward(&self.trunk(obs, detach)?, detach),
            Some(m) => m.output(&|x| self.fc_mean.forward(x, detach), obs, phi),
        }
    }

    pub(super) fn forward_with(&self, obs: &Tensor, detach: bool) -> Result<(Tensor, Tensor)> {
        if !self.laterals.is_empty() {
            // Progressive: every held column's fc1 activations into this column's fc2.
            let h1 = self.fc1.forward(obs, detach)?.relu()?;
            let mut z2 = self.fc2.forward(&h1, detach)?;
            for (u, col) in self.laterals.iter().zip(&self.held) {
                z2 = (z2 + u.linear(&col.fc1.forward(obs, true)?.relu()?)?)?;
            }
            let h2 = z2.relu()?;
            let raw = self.fc_logstd.forward(&h2, detach)?;
            return Ok((self.fc_mean.forward(&h2, detach)?, bounded_log_std_t(&raw, self.log_std_min, self.log_std_max)?));
        }
        let h = self.trunk(obs, detach)?;
        let raw = self.fc_logstd.forward(&h, detach)?;
        let mean = if self.module.is_none() {
            self.fc_mean.forward(&h, detach)?
        } else {
            // The held modules' means in order, each reading the earlier ones', cut from the graph.
            let mut phi: Option<Tensor> = None;
            for m in &self.held {
                let mean = m.module_mean(obs, phi.as_ref(), true)?;
                phi = Some(stack(phi, &mean)?);
            }
            self.module_mean(obs, phi.as_ref(), detach)?
        };
        Ok((mean, bounded_log_std_t(&raw, self.log_std_min, self.log_std_max)?))
    }

    pub(super) fn copy_from(&self, other: &Actor) -> Result<()> {
        for ((_, _, d), (_, _, s)) in self.entries().into_iter().zip(other.entries()) {
            d.set(&s.as_tensor().copy()?)?;
        }
        Ok(())
    }
}

/// A Q-network on `concat(obs, action)`; `forward` gives `(n,)`.
#[derive(Debug)]
pub struct Critic {
    pub(super) fc1: Layer,
    pub(super) fc2: Layer,
    pub(super) fc3: Layer,
}

impl Critic {
    pub(super) fn new(cfg: &SacConfig, obs_dim: usize, act_dim: usize, rng: &mut Rng, dev: &Device) -> Result<Self> {
        let (h, g) = (cfg.hidden, cfg.init_gain);
        Ok(Critic {
            fc1: Layer::new("fc1", &[h, obs_dim + act_dim], g, &mut Init::Draw(rng), dev)?,
            fc2: Layer::new("fc2", &[h, h], g, &mut Init::Draw(rng), dev)?,
            fc3: Layer::new("fc3", &[1, h], g, &mut Init::Draw(rng), dev)?,
        })
    }

    pub(super) fn layers(&self) -> [&Layer; 3] {
        [&self.fc1, &self.fc2, &self.fc3]
    }

    /// The variables, for an optimiser.
    pub fn vars(&self) -> Vec<Var> {
        self.all_vars().cloned().collect()
    }

    pub(super) fn all_vars(&self) -> impl Iterator<Item = &Var> {
        self.layers().into_iter().flat_map(|l| l.vars())
    }

    /// `Q(s, a)` as `(n,)` from `concat(obs, action)` rows `(n, obs_dim + act_dim)`.
    pub fn forward(&self, obs_action: &Tensor) -> Result<Tensor> {
        self.forward_with(obs_action, false)
    }

    pub(super) fn forward_with(&self, x: &Tensor, detach: bool) -> Result<Tensor> {
        let h = self.fc1.forward(x, detach)?.relu()?;
        let h = self.fc2.forward(&h, detach)?.relu()?;
        self.fc3.forward(&h, detach)?.squeeze(1)
    }

    pub(super) fn copy_from(&self, other: &Critic) -> Result<()> {
        for (d, s) in self.layers().iter().flat_map(|l| l.vars()).zip(other.layers().iter().flat_map(|l| l.vars())) {
            d.set(&s.as_tensor().copy()?)?;
        }
        Ok(())
    }

    /// `self <- tau * online + (1 - tau) * self` ([`polyak_update`]), in place.
    pub(super) fn soft_update_from(&self, online: &Critic, tau: f32) -> Result<()> {
        for (d, s) in self.all_vars().zip(online.all_vars()) {
            d.as_tensor().inplace_op2(s.as_tensor(), &Polyak(tau))?;
        }
        Ok(())
    }
}

/// [`polyak_update`] of a variable's storage (the destination) towards another's (the source).
pub(super) struct Polyak(f32);

impl candle_core::InplaceOp2 for Polyak {
    fn name(&self) -> &'static str {
        "fame-polyak"
    }

    fn cpu_fwd(&self, s1: &mut candle_core::CpuStorage, l1: &candle_core::Layout, s2: &candle_core::CpuStorage, l2: &candle_core::Layout) -> Result<()> {
        polyak_update(cpu_f32_mut(s1, l1)?, cpu_f32(s2, l2)?, self.0);
        Ok(())
    }
}
