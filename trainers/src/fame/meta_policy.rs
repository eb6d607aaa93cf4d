//! Knowledge integration for policy-based learners: the supervised training of the meta actor (a
//! squashed diagonal Gaussian, [`crate::sac::Actor`]) on the meta buffer (paper section 3.2).
//!
//! - [`PolicyDivergence::Kl`] (Method 1, FAME-KL): minimising the forward KL to every task's policy is
//!   maximum likelihood of the buffer's (state, action) pairs under the meta actor:
//!   `loss = -mean log pi_meta(a|s)`, with the squashed-Gaussian log-density at `u = atanh(a)`.
//! - [`PolicyDivergence::Wd`] (Method 2, FAME-WD, Proposition 2): the closed-form squared 2-Wasserstein
//!   distance between diagonal Gaussians, `||mu - mu_t||^2 + ||sigma - sigma_t||^2` on the pre-tanh
//!   mean and std, with the previous meta actor's outputs as targets on earlier tasks' states and the fast
//!   actor's on the new task's (the caller computes them, [`PolicyMetaSource::targets`]); stored actions
//!   are not used.
//!
//! - [`integrate_categorical`]: the categorical policy of a PPO learner ([`crate::ppo::PolicyNet`], the
//!   Atari modes). Forward KL to every task's policy is again the NLL of the stored actions, now under
//!   `softmax(logits(s))` (Proposition 1 with the logits in place of `Q / tau`); only the policy's layers
//!   learn (the critic head gets no gradient).
//!
//! Minibatches weigh every task the same and the optimiser is a fresh Adam with a decaying learning rate,
//! as for the Q-network meta learner ([`crate::fame::meta`]).

use candle_core::{Device, Result, Tensor};
use fame_envs::ObsRef;
use serde::Serialize;

use crate::fame::meta::{by_task, fit, IntegrateConfig, IntegrationReport};
use crate::ppo::{log_softmax, PolicyNet};
use crate::sac::{squashed_gaussian_log_prob, Actor};

/// Which divergence the meta actor minimises.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
#[serde(tag = "divergence", rename_all = "kebab-case")]
pub enum PolicyDivergence {
    /// Forward KL: the NLL of the stored actions (policy distillation).
    Kl,
    /// Closed-form W2 between diagonal Gaussians against the teachers' means and stds.
    Wd,
}

/// Stored actions are clamped to `+-(1 - ACTION_EDGE)` before `atanh`: a tanh-squashed sample can round to
/// exactly +-1 in f32, whose pre-image is infinite.
pub const ACTION_EDGE: f32 = 1e-6;

/// The meta buffer as plain data: `obs_dim` floats per observation, `act_dim` floats per action, the task
/// label of each sample and, for [`PolicyDivergence::Wd`], the teacher's pre-tanh mean and std of each
/// sample (`n * act_dim` values each).
#[derive(Clone, Copy, Debug)]
pub struct PolicyMetaSource<'a> {
    pub obs: &'a [f32],
    pub actions: &'a [f32],
    pub tasks: &'a [u16],
    pub targets: Option<(&'a [f32], &'a [f32])>,
}

fn check(actor: &Actor, data: &PolicyMetaSource<'_>, div: PolicyDivergence) -> std::result::Result<(), String> {
    let spec = actor.spec();
    let n = data.tasks.len();
    if n == 0 {
        return Err("the meta buffer is empty".into());
    }
    if data.obs.len() != n * spec.obs_dim || data.actions.len() != n * spec.act_dim {
        return Err(format!(
            "meta buffer: {n} samples with {} observation and {} action values do not fit an actor of {} inputs and {} actions",
            data.obs.len(),
            data.actions.len(),
            spec.obs_dim,
            spec.act_dim
        ));
    }
    match (div, data.targets) {
        (PolicyDivergence::Wd, None) => Err("wd integration needs the teachers' mean and std for every sample".into()),
        (PolicyDivergence::Wd, Some((m, s))) if m.len() != n * spec.act_dim || s.len() != n * spec.act_dim => {
            Err(format!("wd: {} means and {} stds for {n} samples x {} actions", m.len(), s.len(), spec.act_dim))
        }
        _ => Ok(()),
    }
}

/// The loss of the samples `idx`.
fn batch_loss(actor: &Actor, data: &PolicyMetaSource<'_>, div: PolicyDivergence, idx: &[usize]) -> Result<Tensor> {
    let spec = actor.spec();
    let (od, ad, n) = (spec.obs_dim, spec.act_dim, idx.len());
    let gather = |src: &[f32], width: usize| -> Vec<f32> { idx.iter().flat_map(|&i| src[i * width..(i + 1) * width].iter().copied()).collect() };
    let obs = Tensor::from_vec(gather(data.obs, od), (n, od), &Device::Cpu)?;
    let (mean, log_std) = actor.forward(&obs)?;
    match div {
        PolicyDivergence::Kl => {
            let u: Vec<f32> = gather(data.actions, ad).into_iter().map(|a| a.clamp(-1.0 + ACTION_EDGE, 1.0 - ACTION_EDGE).atanh()).collect();
            let u = Tensor::from_vec(u, (n, ad), &Device::Cpu)?;
            squashed_gaussian_log_prob(&mean, &log_std, &u)?.mean_all()?.neg()
        }
        PolicyDivergence::Wd => {
            let (tm, ts) = data.targets.expect("checked");
            let tm = Tensor::from_vec(gather(tm, ad), (n, ad), &Device::Cpu)?;
            let ts = Tensor::from_vec(gather(ts, ad), (n, ad), &Device::Cpu)?;
            let dm = (mean - tm)?.sqr()?.sum(1)?;
            let ds = (log_std.exp()? - ts)?.sqr()?.sum(1)?;
            (dm + ds)?.mean_all()
        }
    }
}

/// The objective on the whole buffer, each task weighted equally (no gradient).
pub fn objective(actor: &Actor, data: &PolicyMetaSource<'_>, div: PolicyDivergence) -> std::result::Result<f32, String> {
    check(actor, data, div)?;
    let groups = by_task(data.tasks);
    let mut total = 0.0f64;
    for g in &groups {
        let mut sum = 0.0f64;
        for chunk in g.chunks(1024) {
            let l = batch_loss(actor, data, div, chunk).and_then(|l| l.to_scalar::<f32>()).map_err(|e| e.to_string())?;
            sum += l as f64 * chunk.len() as f64;
        }
        total += sum / g.len() as f64;
    }
    Ok((total / groups.len() as f64) as f32)
}

/// Trains `actor` (in place) on the meta buffer. Deterministic for a seed.
pub fn integrate_actor(
    actor: &Actor,
    data: &PolicyMetaSource<'_>,
    div: PolicyDivergence,
    cfg: &IntegrateConfig,
) -> std::result::Result<IntegrationReport, String> {
    crate::init_threads();
    check(actor, data, div)?;
    fit(actor.vars(), data.tasks, cfg, || objective(actor, data, div), |idx| batch_loss(actor, data, div, idx))
}

/// The meta buffer of a categorical meta policy as plain data: `n` observations in the network's dtype
/// (u8 images for the Nature CNN, f32 vectors for the MLP), the stored action and the task label of each.
#[derive(Clone, Copy, Debug)]
pub struct CategoricalMetaSource<'a> {
    pub obs: ObsRef<'a>,
    pub actions: &'a [u32],
    pub tasks: &'a [u16],
}

fn check_categorical(net: &PolicyNet, data: &CategoricalMetaSource<'_>) -> std::result::Result<(), String> {
    let n = data.actions.len();
    if n == 0 {
        return Err("the meta buffer is empty".into());
    }
    let values = match data.obs {
        ObsRef::U8(o) => o.len(),
        ObsRef::F32(o) => o.len(),
    };
    if data.tasks.len() != n || values != n * net.obs_len() {
        return Err(format!(
            "meta buffer: {n} actions, {} task labels and {values} observation values do not fit observations of {:?}",
            data.tasks.len(),
            net.obs_shape()
        ));
    }
    if let Some(bad) = data.actions.iter().find(|&&a| a as usize >= net.actions()) {
        return Err(format!("meta buffer: action {bad} out of range for {} actions", net.actions()));
    }
    Ok(())
}

/// `-mean log softmax(logits(s))[a]` over the samples `idx`.
fn categorical_batch_loss(net: &PolicyNet, data: &CategoricalMetaSource<'_>, idx: &[usize]) -> Result<Tensor> {
    let ol = net.obs_len();
    let (logits, _) = match data.obs {
        ObsRef::U8(o) => {
            let x: Vec<u8> = idx.iter().flat_map(|&i| o[i * ol..(i + 1) * ol].iter().copied()).collect();
            net.forward(ObsRef::U8(&x), idx.len())?
        }
        ObsRef::F32(o) => {
            let x: Vec<f32> = idx.iter().flat_map(|&i| o[i * ol..(i + 1) * ol].iter().copied()).collect();
            net.forward(ObsRef::F32(&x), idx.len())?
        }
    };
    let actions: Vec<u32> = idx.iter().map(|&i| data.actions[i]).collect();
    let actions = Tensor::from_vec(actions, (idx.len(), 1), &Device::Cpu)?;
    log_softmax(&logits)?.gather(&actions, 1)?.mean_all()?.neg()
}

/// The categorical objective on the whole buffer, each task weighted equally (no gradient).
pub fn categorical_objective(net: &PolicyNet, data: &CategoricalMetaSource<'_>) -> std::result::Result<f32, String> {
    check_categorical(net, data)?;
    let mut total = 0.0f64;
    let groups = by_task(data.tasks);
    for g in &groups {
        let mut sum = 0.0f64;
        for chunk in g.chunks(256) {
            let l = categorical_batch_loss(net, data, chunk).and_then(|l| l.to_scalar::<f32>()).map_err(|e| e.to_string())?;
            sum += l as f64 * chunk.len() as f64;
        }
        total += sum / g.len() as f64;
    }
    Ok((total / groups.len() as f64) as f32)
}

/// Trains the policy of `net` (in place) on the meta buffer by the NLL of the stored actions.
/// Deterministic for a seed.
pub fn integrate_categorical(net: &PolicyNet, data: &CategoricalMetaSource<'_>, cfg: &IntegrateConfig) -> std::result::Result<IntegrationReport, String> {
    crate::init_threads();
    check_categorical(net, data)?;
    fit(net.vars(), data.tasks, cfg, || categorical_objective(net, data), |idx| categorical_batch_loss(net, data, idx))
}
