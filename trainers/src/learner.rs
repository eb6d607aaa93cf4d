//! The two interfaces through which the pipeline drives every algorithm, so that it never names one:
//!
//! - a [`Policy`] is a stored network as it acts: greedy (or deterministic) actions for a batch of
//!   observations, its logits when it is categorical, its parameters, its ONNX graph and its [`NetSpec`];
//! - a [`Learner`] is an algorithm in training: behaviour actions for `n_envs` environments stepped side by
//!   side, the transitions they produce, how it takes over a stored fast checkpoint or a winning meta policy
//!   at the start of a task, and what its checkpoint holds.
//!
//! DQN, SAC and PPO implement both in their own files ([`crate::dqn`], [`crate::sac`], [`crate::ppo`]);
//! [`crate::registry`] is the one place that lists them. This file names none of them.

use std::any::Any;
use std::collections::BTreeMap;

use fame_envs::{ActionBatch, ObsRef};
use serde::{Deserialize, Serialize};

use crate::adam::Adam;
use crate::columns::Composition;
use crate::export::ExportError;
use crate::dqn::net::QNetConfig;
use crate::params::NamedParam;

/// The shape of an actor: enough to rebuild it from its parameters (checkpoint cards store it).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct ActorSpec {
    pub obs_dim: usize,
    pub act_dim: usize,
    pub hidden: usize,
    pub log_std_min: f32,
    pub log_std_max: f32,
    /// Columns of a progressive actor or modules of a CompoNet actor (left out of the card when 1: the
    /// plain actor).
    #[serde(default = "one", skip_serializing_if = "is_one")]
    pub columns: usize,
    /// How the columns compose (left out when progressive).
    #[serde(default, skip_serializing_if = "Composition::is_progressive")]
    pub composition: Composition,
}

/// What a checkpoint's network is, enough to rebuild it from its parameters: the `network` entry of its
/// card, tagged by `kind`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind")]
pub enum NetSpec {
    /// A DQN Q-network for MinAtar.
    #[serde(rename = "minatar-qnet")]
    QNet(QNetConfig),
    /// PT-DQN's permanent and transient Q-networks, each of this shape, acting on their sum.
    #[serde(rename = "minatar-pt-qnet")]
    PtQNet(QNetConfig),
    /// A whole SAC agent (actor, critics, temperature): a SAC fast checkpoint.
    #[serde(rename = "sac")]
    SacAgent(ActorSpec),
    /// A SAC actor alone: a SAC meta checkpoint.
    #[serde(rename = "sac-actor")]
    SacActor(ActorSpec),
    /// PPO's Nature CNN over `[C, H, W]` byte images (`hidden` is always [`crate::ppo::NATURE_HIDDEN`]);
    /// `columns` > 1: a progressive network of that many ([`crate::ppo::PolicyNet::progressive`]; left out
    /// of the card when 1); `composition` `componet`: a CompoNet of `columns` modules ([`crate::componet`];
    /// left out of the card when progressive).
    #[serde(rename = "ppo-nature-cnn")]
    PpoNatureCnn {
        obs_shape: Vec<usize>,
        hidden: usize,
        actions: usize,
        #[serde(default = "one", skip_serializing_if = "is_one")]
        columns: usize,
        #[serde(default, skip_serializing_if = "Composition::is_progressive")]
        composition: Composition,
    },
    /// PPO's actor and critic MLPs over `[d]` float vectors (`activation` is always `tanh`); `columns` and
    /// `composition` as for the CNN.
    #[serde(rename = "ppo-mlp")]
    PpoMlp {
        activation: String,
        obs_shape: Vec<usize>,
        hidden: Vec<usize>,
        actions: usize,
        #[serde(default = "one", skip_serializing_if = "is_one")]
        columns: usize,
        #[serde(default, skip_serializing_if = "Composition::is_progressive")]
        composition: Composition,
    },
}

fn one() -> usize {
    1
}

fn is_one(n: &usize) -> bool {
    *n == 1
}

impl NetSpec {
    /// The spec as the card's `network` entry writes it, compact: also the value of an ONNX model's
    /// `fame:network` metadata, so a model and its checkpoint describe their network in one vocabulary.
    pub fn to_json(&self) -> String {
        serde_json::to_string(self).expect("a network spec serialises")
    }

    /// Every `kind` a card may name.
    pub const KINDS: [&'static str; 6] = ["minatar-qnet", "minatar-pt-qnet", "sac", "sac-actor", "ppo-nature-cnn", "ppo-mlp"];

    /// The input and the outputs of the network's ONNX graph, each `(name, "type [shape]: meaning")`.
    pub fn onnx_io(&self) -> ((String, String), Vec<(String, String)>) {
        use crate::export::{GREEDY_ACTION, OBSERVATION, PPO_LOGITS, PPO_VALUE, Q_VALUES, SAC_ACTION, SAC_MEAN, SAC_STD};
        let io = |name: &str, what: String| (name.to_string(), what);
        let dims = |s: &[usize]| s.iter().map(|d| d.to_string()).collect::<Vec<_>>().join(", ");
        match self {
            NetSpec::QNet(c) | NetSpec::PtQNet(c) => (
                io(OBSERVATION, format!("uint8 [batch, {}, {}, {}]: observations as the environment gives them (HWC)", c.height, c.width, c.channels)),
                vec![
                    io(Q_VALUES, format!("float32 [batch, {}]: Q(s, a) of every action{}", c.actions, if matches!(self, NetSpec::PtQNet(_)) { " (permanent + transient)" } else { "" })),
                    io(GREEDY_ACTION, "int64 [batch]: argmax of q_values, lowest index on ties".into()),
                ],
            ),
            NetSpec::SacAgent(a) | NetSpec::SacActor(a) => (
                io(OBSERVATION, format!("float32 [batch, {}]: observations", a.obs_dim)),
                vec![
                    io(SAC_MEAN, format!("float32 [batch, {}]: the pre-tanh Gaussian's mean", a.act_dim)),
                    io(SAC_STD, format!("float32 [batch, {}]: its standard deviation", a.act_dim)),
                    io(SAC_ACTION, format!("float32 [batch, {}]: the deterministic action tanh(mean)", a.act_dim)),
                ],
            ),
            NetSpec::PpoNatureCnn { obs_shape, actions, .. } | NetSpec::PpoMlp { obs_shape, actions, .. } => {
                let ty = if matches!(self, NetSpec::PpoNatureCnn { .. }) { "uint8" } else { "float32" };
                (
                    io(OBSERVATION, format!("{ty} [batch, {}]: observations as the environment gives them", dims(obs_shape))),
                    vec![
                        io(PPO_LOGITS, format!("float32 [batch, {actions}]: logits of the categorical policy")),
                        io(PPO_VALUE, "float32 [batch]: the critic's state value".into()),
                        io(GREEDY_ACTION, "int64 [batch]: argmax of logits, lowest index on ties".into()),
                    ],
                )
            }
        }
    }

    /// The parameters of the network's output layers, which PackNet keeps one of per task: a Q-network's
    /// `head`, PPO's `actor` and `critic`, SAC's actor mean and log-std layers and each critic's last layer.
    pub fn head_parameters(&self) -> Vec<String> {
        let layers: &[&str] = match self {
            NetSpec::QNet(_) => &["head"],
            NetSpec::PpoNatureCnn { .. } | NetSpec::PpoMlp { .. } => &["actor", "critic"],
            NetSpec::SacAgent(_) => &["actor.fc_mean", "actor.fc_logstd", "q1.fc3", "q2.fc3"],
            NetSpec::SacActor(_) => &["actor.fc_mean", "actor.fc_logstd"],
            NetSpec::PtQNet(_) => &["permanent.head", "transient.head"],
        };
        layers.iter().flat_map(|l| [format!("{l}.weight"), format!("{l}.bias")]).collect()
    }

    /// The same network with `columns` columns (a progressive PPO network's or a CompoNet's first
    /// `columns`; other networks have one).
    pub fn with_columns(&self, n: usize) -> NetSpec {
        let mut spec = self.clone();
        match &mut spec {
            NetSpec::PpoNatureCnn { columns, .. } | NetSpec::PpoMlp { columns, .. } => *columns = n,
            NetSpec::SacAgent(a) | NetSpec::SacActor(a) => a.columns = n,
            NetSpec::QNet(_) | NetSpec::PtQNet(_) => {}
        }
        spec
    }

    /// Columns of the network: a progressive PPO network's or SAC actor's, a CompoNet's modules, else 1.
    pub fn columns(&self) -> usize {
        match self {
            NetSpec::PpoNatureCnn { columns, .. } | NetSpec::PpoMlp { columns, .. } => *columns,
            NetSpec::SacAgent(a) | NetSpec::SacActor(a) => a.columns,
            NetSpec::QNet(_) | NetSpec::PtQNet(_) => 1,
        }
    }

    /// The part of the parameter names a network's columns are under ([`crate::columns::grow_columns_in`]):
    /// a SAC agent's or actor's columns are its actor's, `actor.`; a PPO network's columns are the whole
    /// network.
    pub fn column_scope(&self) -> &'static str {
        match self {
            NetSpec::SacAgent(_) | NetSpec::SacActor(_) => "actor.",
            _ => "",
        }
    }

    /// The algorithm whose checkpoint this is (the card's `learner`).
    pub fn algo(&self) -> &'static str {
        match self {
            NetSpec::QNet(_) => "dqn",
            NetSpec::PtQNet(_) => "ptdqn",
            NetSpec::SacAgent(_) | NetSpec::SacActor(_) => "sac",
            NetSpec::PpoNatureCnn { .. } | NetSpec::PpoMlp { .. } => "ppo",
        }
    }
}

/// A network as it acts, whatever the algorithm that trained it.
pub trait Policy: Send + Sync + Any {
    /// What the network is (the card's `network` entry of its checkpoint; a SAC agent's policy is its actor).
    fn spec(&self) -> NetSpec;

    /// The greedy (Q-network, categorical) or deterministic (Gaussian actor) actions of `n` observations.
    fn actions(&self, obs: ObsRef<'_>, n: usize, out: &mut ActionBatch) -> Result<(), String>;

    /// The logits of a categorical policy (`n * A` values row-major); `None` for policies that have none.
    fn logits(&self, _obs: ObsRef<'_>, _n: usize) -> Result<Option<Vec<f32>>, String> {
        Ok(None)
    }

    /// The parameters as plain data, named as the checkpoint stores them.
    fn parameters(&self) -> Result<Vec<NamedParam>, String>;

    /// The ONNX model of the policy with the network's metadata, then the caller's `metadata` pairs.
    fn onnx(&self, metadata: &[(String, String)]) -> Result<fame_onnx::Model, ExportError>;

    /// The concrete network, for a learner that takes it over (a BC teacher, a copied actor).
    fn into_any(self: Box<Self>) -> Box<dyn Any>;
}

/// The BC term of the meta warm-up (paper section 3.1.2) for a learner whose meta policy won.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Bc {
    pub lambda: f32,
    /// The softmax temperature of Q-network policies.
    pub tau: f32,
    /// Environment steps of training the term applies to.
    pub steps: u64,
}

/// One vector step of `n` environments: the observations acted on, the actions, the rewards the learner
/// trains on (the environment's times the run's reward scale), the true next observations (before any
/// reset) and which transitions ended by the rules of the task.
pub struct Transitions<'a> {
    pub obs: ObsRef<'a>,
    pub actions: &'a ActionBatch,
    pub rewards: &'a [f32],
    pub next_obs: ObsRef<'a>,
    pub terminated: &'a [bool],
}

impl Transitions<'_> {
    /// Environments in the step.
    pub fn n(&self) -> usize {
        self.rewards.len()
    }
}

/// Which elements of a learner's parameters its optimisers may change: a parameter's name (as its
/// checkpoint names it) -> 1.0 where an element trains, 0.0 where it is held. Parameters not named train
/// whole.
pub type TrainMasks = BTreeMap<String, Vec<f32>>;

/// An algorithm in training, stepping [`Learner::n_envs`] environments side by side.
pub trait Learner: Any {
    /// Environments it steps side by side (1 for DQN and SAC).
    fn n_envs(&self) -> usize;

    /// The spec a stored policy must have to be played, continued or taken over by this learner.
    fn policy_spec(&self) -> NetSpec;

    /// A stand-alone copy of its current policy (the warm-up's fresh candidate).
    fn policy(&self) -> Result<Box<dyn Policy>, String>;

    /// Behaviour actions (with exploration) at `n` observations.
    fn act(&mut self, obs: ObsRef<'_>, n: usize) -> Result<ActionBatch, String>;

    /// Learns from a training step (updating when due). `now` holds the observations the next actions are
    /// taken at (an ended episode's environment already reset) and `starts` which of them begin an episode.
    fn observe(&mut self, step: &Transitions<'_>, now: ObsRef<'_>, starts: &[bool]) -> Result<(), String>;

    /// Keeps transitions it did not choose (the warm-up candidates', a refilled replay): off-policy learners
    /// put them in their replay buffer without counting or updating; on-policy learners ignore them.
    fn remember(&mut self, step: &Transitions<'_>) -> Result<(), String>;

    /// Training of `steps` environment steps begins (PPO restarts its learning-rate schedule).
    fn begin_training(&mut self, _steps: u64) {}

    /// Continues from the parameters of a stored fast checkpoint of the same learner.
    fn continue_from(&mut self, params: &[NamedParam]) -> Result<(), String>;

    /// Takes over the meta policy that won the warm-up: DQN and PPO are regularised towards it for
    /// `bc.steps` steps; SAC copies the actor (paper section 3.2).
    fn start_from_meta(&mut self, meta: Box<dyn Policy>, bc: Bc) -> Result<(), String>;

    /// Holds elements of its parameters from now on (PackNet's weights of earlier tasks and its pruned
    /// ones): they keep their values bit for bit. The masks replace any set before.
    fn set_train_masks(&mut self, _masks: &TrainMasks) -> Result<(), String> {
        Err(format!("the {} learner cannot hold parts of its parameters", self.policy_spec().algo()))
    }

    /// What its fast checkpoint holds: the network's spec and the parameters.
    fn checkpoint(&self) -> Result<(NetSpec, Vec<NamedParam>), String>;

    /// Extra text for a progress line while training (PPO: updates, entropy, KL).
    fn status(&self) -> String {
        String::new()
    }

    /// Extra text for the line closing a task.
    fn summary(&self) -> String {
        String::new()
    }

    fn as_any_mut(&mut self) -> &mut dyn Any;
}

/// Sets `masks` on optimisers, each given with the names of its variables in order; a mask naming no
/// trained parameter is an error.
pub(crate) fn set_train_masks(optimisers: &mut [(&mut Adam, Vec<String>)], masks: &TrainMasks) -> Result<(), String> {
    if let Some(name) = masks.keys().find(|n| !optimisers.iter().any(|(_, names)| names.contains(n))) {
        return Err(format!("a train mask for `{name}`: the learner trains no such parameter"));
    }
    for (opt, names) in optimisers.iter_mut() {
        opt.set_masks(names.iter().map(|n| masks.get(n).cloned()).collect()).map_err(err)?;
    }
    Ok(())
}

pub(crate) fn mismatch(what: &str, algo: &str) -> String {
    format!("{what}: the observation or action does not fit the {algo} learner")
}

pub(crate) fn err(e: candle_core::Error) -> String {
    e.to_string()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::dqn::net::QNet;
    use crate::registry::load_policy;

    /// The card's `network` entry is the JSON object a checkpoint of every earlier version holds: the kind
    /// and the shape, nothing else; and it reads back as the same spec.
    #[test]
    fn net_specs_are_the_cards_network_entries() {
        let q = QNetConfig { height: 10, width: 10, channels: 7, conv_channels: 16, hidden: 128, actions: 6 };
        let actor = ActorSpec { obs_dim: 39, act_dim: 4, hidden: 256, log_std_min: -5.0, log_std_max: 2.0, columns: 1, composition: Composition::Progressive };
        let cases = [
            (NetSpec::QNet(q), r#"{"actions":6,"channels":7,"conv_channels":16,"height":10,"hidden":128,"kind":"minatar-qnet","width":10}"#),
            (NetSpec::PtQNet(q), r#"{"actions":6,"channels":7,"conv_channels":16,"height":10,"hidden":128,"kind":"minatar-pt-qnet","width":10}"#),
            (NetSpec::SacAgent(actor), r#"{"act_dim":4,"hidden":256,"kind":"sac","log_std_max":2.0,"log_std_min":-5.0,"obs_dim":39}"#),
            (NetSpec::SacActor(actor), r#"{"act_dim":4,"hidden":256,"kind":"sac-actor","log_std_max":2.0,"log_std_min":-5.0,"obs_dim":39}"#),
            (
                NetSpec::PpoNatureCnn { obs_shape: vec![4, 84, 84], hidden: 512, actions: 6, columns: 1, composition: Composition::Progressive },
                r#"{"actions":6,"hidden":512,"kind":"ppo-nature-cnn","obs_shape":[4,84,84]}"#,
            ),
            (
                NetSpec::PpoNatureCnn { obs_shape: vec![4, 84, 84], hidden: 512, actions: 6, columns: 3, composition: Composition::Progressive },
                r#"{"actions":6,"columns":3,"hidden":512,"kind":"ppo-nature-cnn","obs_shape":[4,84,84]}"#,
            ),
            (
                NetSpec::PpoNatureCnn { obs_shape: vec![4, 84, 84], hidden: 512, actions: 6, columns: 2, composition: Composition::CompoNet },
                r#"{"actions":6,"columns":2,"composition":"componet","hidden":512,"kind":"ppo-nature-cnn","obs_shape":[4,84,84]}"#,
            ),
            (
                NetSpec::PpoMlp { activation: "tanh".into(), obs_shape: vec![4], hidden: vec![64, 64], actions: 2, columns: 1, composition: Composition::Progressive },
                r#"{"actions":2,"activation":"tanh","hidden":[64,64],"kind":"ppo-mlp","obs_shape":[4]}"#,
            ),
        ];
        for (spec, json) in cases {
            let value: serde_json::Value = serde_json::from_str(json).unwrap();
            assert_eq!(serde_json::to_value(&spec).unwrap(), value, "{spec:?}");
            assert_eq!(serde_json::from_value::<NetSpec>(value).unwrap(), spec);
            assert!(NetSpec::KINDS.contains(&serde_json::to_value(&spec).unwrap()["kind"].as_str().unwrap()));
        }
    }

    /// A stored policy rebuilds from its spec and parameters as the same network.
    #[test]
    fn policies_load_from_their_spec() {
        let q = QNet::new(QNetConfig::minatar(10, 10, 7, 6), &mut crate::rng::Rng::new(3), &candle_core::Device::Cpu).unwrap();
        let params = Policy::parameters(&q).unwrap();
        let loaded = load_policy(&Policy::spec(&q), &params).unwrap();
        assert_eq!(loaded.spec(), Policy::spec(&q));
        assert_eq!(loaded.parameters().unwrap(), params);
        let obs = vec![1u8; 700 * 3];
        let (mut a, mut b) = (ActionBatch::Discrete(vec![]), ActionBatch::Discrete(vec![]));
        q.actions(ObsRef::U8(&obs), 3, &mut a).unwrap();
        loaded.actions(ObsRef::U8(&obs), 3, &mut b).unwrap();
        assert_eq!(a, b);
        let bad = NetSpec::PpoNatureCnn { obs_shape: vec![4, 84, 84], hidden: 256, actions: 6, columns: 1, composition: Composition::Progressive };
        assert!(load_policy(&bad, &[]).err().unwrap().contains("the Nature CNN has 512"));
    }
}
