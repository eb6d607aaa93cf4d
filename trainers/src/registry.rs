//! The one place that lists the learners: [`Algo`] (the fast learners a config names), [`LearnerSettings`]
//! (a learner's settings, one variant per algorithm) builds a fresh [`Learner`], and [`load_policy`]
//! rebuilds a stored [`Policy`] from its [`NetSpec`]. Adding a learner: its folder, then a variant of
//! [`Algo`] and an arm in each here and in [`NetSpec`].

use fame_envs::Env;
use serde::{Deserialize, Serialize};

use crate::dqn::{Dqn, DqnConfig};
use crate::learner::{Learner, NetSpec, Policy};
use crate::dqn::net::QNet;
use crate::params::NamedParam;
use crate::baselines::packnet::{PackNet, PackNetConfig};
use crate::baselines::ptdqn::{PtDqn, PtDqnConfig, PtQNet};
use crate::ppo::{PolicyNet, Ppo, PpoConfig, PpoLearner, PpoNetwork, NATURE_HIDDEN};
use crate::sac::{Actor, Sac, SacConfig};

/// Rebuilds a stored policy from its spec and parameters (a SAC agent's loads as its actor). Parameters of
/// other names are ignored; a missing or misshapen one is an error naming it.
pub fn load_policy(spec: &NetSpec, params: &[NamedParam]) -> Result<Box<dyn Policy>, String> {
    Ok(match spec {
        NetSpec::QNet(cfg) => Box::new(QNet::from_parameters(*cfg, params, &candle_core::Device::Cpu)?),
        NetSpec::PtQNet(cfg) => Box::new(PtQNet::from_parameters(*cfg, params)?),
        NetSpec::SacAgent(spec) | NetSpec::SacActor(spec) => Box::new(Actor::from_parameters(spec, params)?),
        NetSpec::PpoNatureCnn { obs_shape, hidden, actions, columns, composition } => {
            if *hidden != NATURE_HIDDEN {
                return Err(format!("card.network.hidden is {hidden}: the Nature CNN has {NATURE_HIDDEN}"));
            }
            Box::new(PolicyNet::from_parameters(&PpoNetwork::NatureCnn, obs_shape, *actions, (*columns, *composition), params)?)
        }
        NetSpec::PpoMlp { activation, obs_shape, hidden, actions, columns, composition } => {
            if activation != "tanh" {
                return Err(format!("card.network.activation is {activation:?}: PPO's MLP uses tanh"));
            }
            Box::new(PolicyNet::from_parameters(&PpoNetwork::Mlp { hidden: hidden.clone() }, obs_shape, *actions, (*columns, *composition), params)?)
        }
    })
}

/// A fast learner as a config names it (`learner.algo`): what it learns and which environments it is for.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(try_from = "String", into = "&'static str")]
pub enum Algo {
    /// DQN, for MinAtar ([`crate::dqn`]).
    Dqn,
    /// SAC, for Meta-World ([`crate::sac`]).
    Sac,
    /// PPO, for the ALE Atari modes and vector observations ([`crate::ppo`]).
    Ppo,
}

impl Algo {
    pub const ALL: [Algo; 3] = [Algo::Dqn, Algo::Sac, Algo::Ppo];

    pub fn as_str(self) -> &'static str {
        match self {
            Algo::Dqn => "dqn",
            Algo::Sac => "sac",
            Algo::Ppo => "ppo",
        }
    }

    /// The environments it is for, as help and errors name them.
    pub fn environments(self) -> &'static str {
        match self {
            Algo::Dqn => "MinAtar",
            Algo::Sac => "Meta-World",
            Algo::Ppo => "ALE Atari modes, vector observations",
        }
    }
}

impl std::fmt::Display for Algo {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.as_str())
    }
}

impl std::str::FromStr for Algo {
    type Err = String;

    fn from_str(name: &str) -> Result<Algo, String> {
        Algo::ALL.into_iter().find(|a| a.as_str() == name).ok_or_else(|| {
            let known: Vec<String> = Algo::ALL.iter().map(|a| format!("`{a}` ({})", a.environments())).collect();
            format!("`{name}` is not a learner: use {}", known.join(", "))
        })
    }
}

impl TryFrom<String> for Algo {
    type Error = String;

    fn try_from(name: String) -> Result<Algo, String> {
        name.parse()
    }
}

impl From<Algo> for &'static str {
    fn from(algo: Algo) -> &'static str {
        algo.as_str()
    }
}

/// The settings of a fast learner, one variant per algorithm.
#[derive(Clone, Debug, PartialEq)]
pub enum LearnerSettings {
    Dqn(DqnConfig),
    /// PT-DQN (the `ptdqn` method's learner).
    PtDqn(PtDqnConfig),
    Sac(SacConfig),
    Ppo(PpoConfig),
    /// A learner trained as PackNet's task of a sequence (the `packnet` method's).
    PackNet(Box<LearnerSettings>, PackNetConfig),
}

impl LearnerSettings {
    /// The configured fast learner these settings train (PT-DQN's is DQN; PackNet's, the one it wraps).
    pub fn algo(&self) -> Algo {
        match self {
            LearnerSettings::Dqn(_) | LearnerSettings::PtDqn(_) => Algo::Dqn,
            LearnerSettings::Sac(_) => Algo::Sac,
            LearnerSettings::Ppo(_) => Algo::Ppo,
            LearnerSettings::PackNet(inner, _) => inner.algo(),
        }
    }

    /// The learner's name as checkpoint cards record it (`learner`: `dqn`, `ptdqn`, `sac`, `ppo`).
    pub fn name(&self) -> &'static str {
        match self {
            LearnerSettings::Dqn(_) => "dqn",
            LearnerSettings::PtDqn(_) => "ptdqn",
            LearnerSettings::Sac(_) => "sac",
            LearnerSettings::Ppo(_) => "ppo",
            LearnerSettings::PackNet(inner, _) => inner.name(),
        }
    }

    /// Environments the learner steps side by side.
    pub fn n_envs(&self) -> usize {
        match self {
            LearnerSettings::Ppo(c) => c.n_envs,
            LearnerSettings::PackNet(inner, _) => inner.n_envs(),
            LearnerSettings::Dqn(_) | LearnerSettings::PtDqn(_) | LearnerSettings::Sac(_) => 1,
        }
    }

    /// The large buffers a learner of these settings allocates when it is built, with their sizes in bytes,
    /// for observations of `obs_len` values (`images`: stored as bytes) and actions of `act_len`: what a
    /// run checks against the machine's memory before it builds one.
    pub fn buffers(&self, obs_len: usize, act_len: usize, images: bool) -> Vec<(&'static str, u128)> {
        use crate::replay::{ContinuousReplay, ReplayBuffer};
        let mut out = match self {
            LearnerSettings::Dqn(c) | LearnerSettings::PtDqn(PtDqnConfig { transient: c, .. }) => {
                vec![("the replay buffer (learner.replay_capacity)", ReplayBuffer::bytes_for(c.replay_capacity, obs_len, 1))]
            }
            LearnerSettings::Sac(c) => {
                vec![("the replay buffer (learner.replay_capacity)", ContinuousReplay::bytes_for(c.replay_capacity, obs_len, act_len))]
            }
            LearnerSettings::Ppo(c) => {
                vec![("the rollout (learner.n_envs x learner.n_steps)", crate::ppo::Rollout::bytes_for(c.n_envs, c.n_steps, obs_len, images))]
            }
            LearnerSettings::PackNet(inner, _) => inner.buffers(obs_len, act_len, images),
        };
        out.extend(self.network_bytes(obs_len, act_len).map(|b| ("the networks (learner.hidden, and a column per task)", b)));
        out
    }

    /// An upper bound on the bytes of one learner's networks with their gradients and optimiser states, where
    /// a config sets their widths (SAC, PPO's MLP); None where the widths are fixed (the DQN and Nature CNN
    /// presets, whose size the frames bound).
    pub fn network_bytes(&self, obs_len: usize, act_len: usize) -> Option<u128> {
        match self {
            LearnerSettings::Sac(c) => Some(4 * c.network_values(obs_len, act_len)),
            LearnerSettings::Ppo(c) => c.network_values(obs_len, act_len).map(|v| 4 * v),
            LearnerSettings::PackNet(inner, _) => inner.network_bytes(obs_len, act_len),
            LearnerSettings::Dqn(_) | LearnerSettings::PtDqn(_) => None,
        }
    }

    /// A fresh learner for `env`, its weights and random draws fixed by `seed`.
    pub fn build(&self, env: &dyn Env, seed: u64) -> Result<Box<dyn Learner>, String> {
        Ok(match self {
            LearnerSettings::Dqn(c) => Box::new(Dqn::for_env(c.clone(), env, seed)?),
            LearnerSettings::PtDqn(c) => Box::new(PtDqn::for_env(c.clone(), env, seed)?),
            LearnerSettings::Sac(c) => Box::new(Sac::for_env(c.clone(), env, seed)?),
            LearnerSettings::Ppo(c) => Box::new(PpoLearner::new(Ppo::for_env(c.clone(), env, seed)?)),
            LearnerSettings::PackNet(inner, c) => Box::new(PackNet::new(inner.build(env, seed)?, c.clone())?),
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::columns::Composition;

    /// The bound on a learner's network bytes holds the networks as built: at least their weights, each
    /// trained one's two gradients (the update's halves) and Adam's moments, and within 2x of that.
    #[test]
    fn network_bytes_bound_the_built_networks() {
        let values = |p: &[crate::NamedParam]| p.iter().map(|p| p.data.len() as u128).sum::<u128>();
        let (obs, act) = (7, 3);
        for (columns, composition) in [(1, Composition::Progressive), (3, Composition::Progressive), (3, Composition::CompoNet)] {
            let cfg = crate::sac::SacConfig { hidden: 16, columns, composition, ..crate::sac::SacConfig::paper() };
            let sac = crate::sac::Sac::new(cfg.clone(), obs, act, 0).unwrap();
            let (actor, all) = (values(&sac.actor_parameters().unwrap()), values(&sac.parameters().unwrap()));
            // Each critic, trained (with its two gradients and two moments), and its target.
            let critics = all - actor - 1;
            let least = 4 * (5 * actor + 5 * critics + critics);
            let bound = LearnerSettings::Sac(cfg).network_bytes(obs, act).unwrap();
            assert!((least..2 * least).contains(&bound), "SAC, {columns} {composition:?}: {bound} bytes for {least}");
        }
        for (columns, composition) in [(1, Composition::Progressive), (3, Composition::Progressive), (3, Composition::CompoNet)] {
            let cfg = crate::PpoConfig { network: crate::PpoNetwork::Mlp { hidden: vec![16, 16] }, columns, composition, ..crate::PpoConfig::cartpole() };
            let ppo = crate::Ppo::new(cfg.clone(), &[obs], act, 0).unwrap();
            let least = 4 * 5 * values(&ppo.parameters().unwrap());
            let bound = LearnerSettings::Ppo(cfg).network_bytes(obs, act).unwrap();
            assert!((least..3 * least).contains(&bound), "PPO, {columns} {composition:?}: {bound} bytes for {least}");
        }
        assert_eq!(LearnerSettings::Ppo(crate::PpoConfig::paper()).network_bytes(obs, act), None, "the Nature CNN's widths are fixed");
    }
}
