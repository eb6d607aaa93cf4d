//! The fast learner of a continual run, whichever algorithm the config names: DQN on byte observations
//! with discrete actions (MinAtar), SAC on float observations with box actions (Meta-World). The loop
//! steps it through this one interface; what differs between value- and policy-based FAME (paper sections
//! 3.1 and 3.2) is here: how a warm-up choice is taken over and what a checkpoint holds.

use fame_envs::{ActionRef, Env, ObsRef};
use fame_storage::{Learner, Manifest, RunDir};
use fame_trainers::warmup::Choice;
use fame_trainers::{BcRegulariser, Dqn, Sac};

use crate::checkpoints::{load_params, load_sac_agent, missing, require_qnet, save_qnet, save_sac_agent, Policy};
use crate::config::{LearnerKind, RunConfig};
use crate::multihead;
use crate::{PipelineError, Result};

/// An owned action.
#[derive(Clone, Debug, PartialEq)]
pub enum Action {
    Discrete(usize),
    Continuous(Vec<f32>),
}

impl Action {
    pub fn as_ref(&self) -> ActionRef<'_> {
        match self {
            Action::Discrete(a) => ActionRef::Discrete(*a as i64),
            Action::Continuous(v) => ActionRef::Continuous(v),
        }
    }
}

pub(crate) enum Fast {
    Dqn(Dqn),
    /// SAC trains on the environment's reward times `reward_scale`.
    Sac { sac: Sac, reward_scale: f32 },
}

fn learn(e: candle_core::Error) -> PipelineError {
    PipelineError::Learner(e.to_string())
}

fn mismatch(what: &str) -> PipelineError {
    PipelineError::Invalid(format!("{what}: the observation or action does not fit the learner"))
}

impl Fast {
    /// A fresh learner for `env`, its weights fixed by `seed`; `replay_factor` multiplies the replay
    /// capacity (LargeBuffer keeps every task's transitions).
    pub(crate) fn new(cfg: &RunConfig, env: &dyn Env, seed: u64, replay_factor: usize) -> Result<Fast> {
        Ok(match cfg.learner.kind()? {
            LearnerKind::Dqn(mut c) => {
                c.replay_capacity *= replay_factor;
                Fast::Dqn(Dqn::for_env(c, env, seed).map_err(PipelineError::Config)?)
            }
            LearnerKind::Sac(mut c) => {
                c.replay_capacity *= replay_factor;
                Fast::Sac { sac: Sac::for_env(c, env, seed).map_err(PipelineError::Config)?, reward_scale: cfg.learner.reward_scale() }
            }
            LearnerKind::Ppo(_) => return Err(PipelineError::Config("PPO steps its environments side by side (crate::continual_ppo), not one by one".into())),
        })
    }

    /// The card's `learner`.
    pub(crate) fn algo(&self) -> &'static str {
        match self {
            Fast::Dqn(_) => "dqn",
            Fast::Sac { .. } => "sac",
        }
    }

    /// The learner's current policy as a stand-alone copy (the warm-up's fresh candidate).
    pub(crate) fn policy(&self) -> Result<Policy> {
        Ok(match self {
            Fast::Dqn(d) => {
                let q = fame_trainers::QNet::new(*d.net_config(), &mut fame_trainers::rng::Rng::new(0), &candle_core::Device::Cpu).map_err(learn)?;
                q.copy_from(d.online()).map_err(learn)?;
                Policy::Q(q)
            }
            Fast::Sac { sac, .. } => {
                let a = sac.actor();
                let params = a.named_parameters().map_err(learn)?;
                Policy::Gaussian(fame_trainers::sac::Actor::from_parameters(&a.spec(), &params).map_err(PipelineError::Learner)?)
            }
        })
    }

    /// Checks that a stored policy has this learner's network (a run's checkpoints all share one).
    pub(crate) fn check_fits(&self, policy: &Policy, what: &str) -> Result<()> {
        let fits = match (self, policy) {
            (Fast::Dqn(d), Policy::Q(q)) => q.config() == d.net_config(),
            (Fast::Sac { sac, .. }, Policy::Gaussian(a)) => a.spec() == sac.actor().spec(),
            _ => false,
        };
        if fits {
            Ok(())
        } else {
            Err(PipelineError::Invalid(format!("{what}: the stored {} network is not the configured {} learner's", policy.learner(), self.algo())))
        }
    }

    /// The behaviour action (with exploration) at `obs`.
    pub(crate) fn behaviour(&mut self, obs: ObsRef<'_>) -> Result<Action> {
        match (self, obs) {
            (Fast::Dqn(d), ObsRef::U8(o)) => Ok(Action::Discrete(d.behaviour_action(o).map_err(learn)?)),
            (Fast::Sac { sac, .. }, ObsRef::F32(o)) => Ok(Action::Continuous(sac.behaviour_action(o).map_err(learn)?)),
            _ => Err(mismatch("behaviour action")),
        }
    }

    /// Records a training step and updates when due.
    pub(crate) fn observe(&mut self, obs: ObsRef<'_>, action: ActionRef<'_>, reward: f64, next: ObsRef<'_>, terminated: bool) -> Result<()> {
        match (self, obs, action, next) {
            (Fast::Dqn(d), ObsRef::U8(o), ActionRef::Discrete(a), ObsRef::U8(n)) => {
                d.observe(o, a as usize, reward as f32, n, terminated).map_err(learn)?;
            }
            (Fast::Sac { sac, reward_scale }, ObsRef::F32(o), ActionRef::Continuous(a), ObsRef::F32(n)) => {
                sac.observe(o, a, reward as f32 * *reward_scale, n, terminated).map_err(learn)?;
            }
            _ => return Err(mismatch("training step")),
        }
        Ok(())
    }

    /// Stores a transition in the replay buffer without counting or updating (warm-up steps, LargeBuffer).
    pub(crate) fn remember(&mut self, obs: ObsRef<'_>, action: ActionRef<'_>, reward: f64, next: ObsRef<'_>, terminated: bool) -> Result<()> {
        match (self, obs, action, next) {
            (Fast::Dqn(d), ObsRef::U8(o), ActionRef::Discrete(a), ObsRef::U8(n)) => d.remember(o, a as usize, reward as f32, n, terminated),
            (Fast::Sac { sac, reward_scale }, ObsRef::F32(o), ActionRef::Continuous(a), ObsRef::F32(n)) => {
                sac.remember(o, a, reward as f32 * *reward_scale, n, terminated)
            }
            _ => return Err(mismatch("stored transition")),
        }
        Ok(())
    }

    /// Takes over the warm-up's choice at the start of task k. Fast: the previous fast learner continues
    /// (DQN: its Q-network; SAC: the whole agent, critics and temperature included). Meta: DQN keeps its
    /// fresh network and is regularised towards the meta policy for `bc_steps` steps (section 3.1.2);
    /// SAC copies the meta actor's weights (section 3.2). Reset: the fresh learner as it is.
    pub(crate) fn adopt(&mut self, choice: Choice, run: &RunDir, k: u16, meta: Option<Policy>, cfg: &RunConfig) -> Result<()> {
        match (choice, self) {
            (Choice::Reset, _) => Ok(()),
            (Choice::Fast, Fast::Dqn(d)) => {
                let prev = require_qnet(run, Learner::Fast, k - 1)?;
                d.load_parameters(&prev.named_parameters().map_err(learn)?).map_err(PipelineError::Learner)
            }
            (Choice::Fast, Fast::Sac { sac, .. }) => load_sac_agent(run, k - 1, sac),
            (Choice::Meta, Fast::Dqn(d)) => {
                let Some(Policy::Q(teacher)) = meta else { return Err(PipelineError::Invalid(format!("task {k}: meta won without a Q-network meta learner"))) };
                let until = d.env_steps() + cfg.warmup.bc_steps;
                d.set_bc(Some(BcRegulariser { teacher, lambda: cfg.warmup.lambda, tau: cfg.warmup.tau, until_env_step: until }))
                    .map_err(PipelineError::Learner)
            }
            (Choice::Meta, Fast::Sac { sac, .. }) => {
                let Some(Policy::Gaussian(actor)) = meta else { return Err(PipelineError::Invalid(format!("task {k}: meta won without a SAC meta actor"))) };
                sac.set_actor(&actor).map_err(PipelineError::Learner)
            }
        }
    }

    /// MultiHead at the start of task k > 0 (`crate::multihead`): the previous task's trunk, and the stored
    /// head of task index `task` or, for a task met for the first time, this learner's fresh head.
    pub(crate) fn adopt_multihead(&mut self, run: &RunDir, k: u16, task: u16) -> Result<()> {
        let Fast::Dqn(d) = self else { return Err(PipelineError::Config("method = multihead runs DQN only".into())) };
        let fresh = d.parameters().map_err(learn)?;
        let previous = require_qnet(run, Learner::Fast, k - 1)?.named_parameters().map_err(learn)?;
        let heads = multihead::stored_heads(run, k - 1)?;
        let mut params = multihead::with_head(&previous, &heads, task);
        if !heads.contains_key(&task) {
            for p in params.iter_mut().filter(|p| p.name.starts_with("head.")) {
                *p = fresh.iter().find(|f| f.name == p.name).expect("the same network").clone();
            }
        }
        d.load_parameters(&params).map_err(PipelineError::Learner)
    }

    /// Stores a MultiHead learner trained on task index `task` as the fast checkpoint of task k, with every
    /// head so far.
    pub(crate) fn save_multihead(&self, run: &RunDir, manifest: &Manifest, k: u16, task: u16) -> Result<()> {
        let Fast::Dqn(d) = self else { return Err(PipelineError::Config("method = multihead runs DQN only".into())) };
        let heads = if k > 0 { multihead::stored_heads(run, k - 1)? } else { Default::default() };
        let params = multihead::checkpoint_params(d.parameters().map_err(learn)?, heads, task);
        save_qnet(run, manifest, Learner::Fast, k, d.net_config(), &params)
    }

    /// The Average baseline at task k: the TD targets also average the critics of the fast checkpoints of
    /// tasks `0..k`.
    pub(crate) fn average_over_earlier_critics(&mut self, run: &RunDir, k: u16) -> Result<()> {
        let Fast::Sac { sac, .. } = self else { return Err(PipelineError::Config("method = average runs SAC only".into())) };
        let mut agents = Vec::with_capacity(k as usize);
        for j in 0..k {
            let (_, params) = load_params(run, Learner::Fast, j)?.ok_or_else(|| missing(run, Learner::Fast, j))?;
            agents.push(params);
        }
        sac.set_past_critics(&agents).map_err(PipelineError::Invalid)
    }

    /// Stores the learner as the fast checkpoint of task k.
    pub(crate) fn save(&self, run: &RunDir, manifest: &Manifest, k: u16) -> Result<()> {
        match self {
            Fast::Dqn(d) => save_qnet(run, manifest, Learner::Fast, k, d.net_config(), &d.parameters().map_err(learn)?),
            Fast::Sac { sac, .. } => save_sac_agent(run, manifest, k, sac),
        }
    }

    /// The DQN learner, for the steps only it has (LargeBuffer's refill).
    pub(crate) fn dqn_mut(&mut self) -> Option<&mut Dqn> {
        match self {
            Fast::Dqn(d) => Some(d),
            Fast::Sac { .. } => None,
        }
    }
}
