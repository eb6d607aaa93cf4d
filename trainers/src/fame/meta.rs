//! Knowledge integration for value-based learners: the supervised training of the meta Q-network on the
//! meta buffer (paper section 3.1.1 and appendix A).
//!
//! - [`QDivergence::Kl`] (Proposition 1): minimising the policy-based forgetting under KL with softmax
//!   policies is maximum likelihood of the buffer's (state, action) pairs under `softmax(Q_meta(s) / tau)`:
//!   `loss = -mean log softmax(Q_meta(s) / tau)[a]`. The pairs come from every task so far.
//! - [`QDivergence::QL2`] (Proposition 3, appendix): the incremental Q regression
//!   `loss = mean (Q_meta(s, a) - y)^2` with `y = Q^M_{k-1}(s, a)` on the states of earlier tasks and
//!   `y = Q_k(s, a)` on the new task's; the caller computes the targets ([`MetaBatchSource::targets`]).
//!
//! Every task weighs the same, as the paper's objective sums over tasks: a minibatch takes its samples from
//! the tasks in turn (starting at a random task), each uniformly within its task, so a task with fewer
//! stored samples is not drowned by one with more. The optimiser is a fresh Adam per integration with
//! exponential learning-rate decay (the paper: 1e-3, x0.95 every 2 epochs, 200 epochs).

use candle_core::{Device, Result, Tensor};
use serde::Serialize;

use crate::adam::{Adam, AdamParams};
use crate::dqn::net::{im2col_hwc, QNet};
use crate::rng::Rng;

/// Which divergence the meta learner minimises.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
#[serde(tag = "divergence", rename_all = "kebab-case")]
pub enum QDivergence {
    /// Forward KL between softmax policies, i.e. the MLE of the stored actions (Proposition 1).
    Kl { tau: f32 },
    /// Squared error of Q-values at the stored actions against the incremental targets (Proposition 3).
    QL2,
    /// Squared error of every action's Q-value against the teachers' (the previous meta learner on earlier
    /// tasks' states, the fast learner on the new task's): not in the paper; the MSE distillation of Rusu et
    /// al. (2015), which also constrains the actions the buffer never took.
    #[serde(rename = "q-l2-all")]
    QL2All,
}

/// Settings of one integration.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct IntegrateConfig {
    pub epochs: usize,
    pub batch_size: usize,
    /// Minibatches per epoch; None: `ceil(samples / batch_size)`.
    pub batches_per_epoch: Option<usize>,
    pub lr: f64,
    /// The learning rate is multiplied by `lr_decay` every `decay_every` epochs.
    pub lr_decay: f64,
    pub decay_every: usize,
    pub seed: u64,
}

impl IntegrateConfig {
    /// The paper's MinAtar settings: 200 epochs of batches of 64, Adam lr 1e-3 decayed x0.95 every 2 epochs.
    pub fn paper() -> Self {
        IntegrateConfig { epochs: 200, batch_size: 64, batches_per_epoch: None, lr: 1e-3, lr_decay: 0.95, decay_every: 2, seed: 0 }
    }
}

/// The meta buffer as plain data: observations (HWC bytes, `obs_len` each), the action of each sample,
/// the task (any label; samples with the same label form one task) and, for [`QDivergence::QL2`], the
/// regression target of each sample (for [`QDivergence::QL2All`], one target per action: `n * A` values).
#[derive(Clone, Copy, Debug)]
pub struct MetaBatchSource<'a> {
    pub obs: &'a [u8],
    pub actions: &'a [u32],
    pub tasks: &'a [u16],
    pub targets: Option<&'a [f32]>,
}

impl MetaBatchSource<'_> {
    pub fn len(&self) -> usize {
        self.actions.len()
    }
    pub fn is_empty(&self) -> bool {
        self.actions.is_empty()
    }
}

/// What an integration did.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct IntegrationReport {
    pub samples: usize,
    pub tasks: usize,
    pub epochs: usize,
    pub updates: usize,
    /// Mean minibatch loss of each epoch.
    pub epoch_losses: Vec<f32>,
    /// The loss over the whole buffer before and after (the objective, each task weighted equally).
    pub loss_before: f32,
    pub loss_after: f32,
    pub seconds: f64,
}

/// The loss of a minibatch: patches `(n * P, C * 9)`, actions, targets.
fn batch_loss(net: &QNet, patches: &Tensor, actions: &[u32], targets: Option<&[f32]>, div: QDivergence) -> Result<Tensor> {
    let n = actions.len();
    let a = net.config().actions;
    let q = net.forward_patches(patches)?;
    let mut one_hot = vec![0f32; n * a];
    for (k, &act) in actions.iter().enumerate() {
        one_hot[k * a + act as usize] = 1.0;
    }
    let mask = Tensor::from_vec(one_hot, (n, a), patches.device())?;
    match div {
        QDivergence::Kl { tau } => {
            let log_pi = candle_nn::ops::log_softmax(&(q / tau as f64)?, 1)?;
            (log_pi * mask)?.sum(1)?.mean_all()?.neg()
        }
        QDivergence::QL2 => {
            let y = Tensor::from_slice(targets.expect("QL2 needs targets"), n, patches.device())?;
            ((q * mask)?.sum(1)? - y)?.sqr()?.mean_all()
        }
        QDivergence::QL2All => {
            let y = Tensor::from_slice(targets.expect("QL2All needs targets"), (n, a), patches.device())?;
            (q - y)?.sqr()?.mean_all()
        }
    }
}

fn check(net: &QNet, data: &MetaBatchSource<'_>, div: QDivergence) -> std::result::Result<(), String> {
    let cfg = net.config();
    let n = data.len();
    if n == 0 {
        return Err("the meta buffer is empty".into());
    }
    if data.obs.len() != n * cfg.obs_len() || data.tasks.len() != n {
        return Err(format!(
            "meta buffer: {} actions, {} task labels and {} observation bytes do not fit observations of {} bytes",
            n,
            data.tasks.len(),
            data.obs.len(),
            cfg.obs_len()
        ));
    }
    if let Some(bad) = data.actions.iter().find(|&&a| a as usize >= cfg.actions) {
        return Err(format!("meta buffer: action {bad} out of range for {} actions", cfg.actions));
    }
    match (div, data.targets) {
        (QDivergence::QL2 | QDivergence::QL2All, None) => Err("q-l2 integration needs a target for every sample".into()),
        (QDivergence::QL2, Some(t)) if t.len() != n => Err(format!("q-l2: {} targets for {n} samples", t.len())),
        (QDivergence::QL2All, Some(t)) if t.len() != n * cfg.actions => {
            Err(format!("q-l2-all: {} targets for {n} samples x {} actions", t.len(), cfg.actions))
        }
        _ => Ok(()),
    }
}

/// Per-task lists of sample indices, tasks in order of their labels.
pub(crate) fn by_task(tasks: &[u16]) -> Vec<Vec<usize>> {
    let mut labels: Vec<u16> = tasks.to_vec();
    labels.sort_unstable();
    labels.dedup();
    let mut out = vec![Vec::new(); labels.len()];
    for (i, t) in tasks.iter().enumerate() {
        out[labels.binary_search(t).unwrap()].push(i);
    }
    out
}

struct Scratch {
    obs: Vec<u8>,
    actions: Vec<u32>,
    targets: Vec<f32>,
    patches: Vec<f32>,
}

impl Scratch {
    fn fill(&mut self, net: &QNet, data: &MetaBatchSource<'_>, idx: &[usize]) -> Result<Tensor> {
        let cfg = net.config();
        let ol = cfg.obs_len();
        self.obs.clear();
        self.actions.clear();
        self.targets.clear();
        let per = data.targets.map_or(0, |t| t.len() / data.actions.len());
        for &i in idx {
            self.obs.extend_from_slice(&data.obs[i * ol..(i + 1) * ol]);
            self.actions.push(data.actions[i]);
            if let Some(t) = data.targets {
                self.targets.extend_from_slice(&t[i * per..(i + 1) * per]);
            }
        }
        let n = idx.len();
        self.patches.resize(n * cfg.positions() * cfg.patch_len(), 0.0);
        im2col_hwc(cfg, &self.obs, n, &mut self.patches);
        Tensor::from_slice(&self.patches, (n * cfg.positions(), cfg.patch_len()), &Device::Cpu)
    }
}

/// The objective on the whole buffer, each task weighted equally (no gradient).
pub fn objective(net: &QNet, data: &MetaBatchSource<'_>, div: QDivergence) -> std::result::Result<f32, String> {
    check(net, data, div)?;
    let groups = by_task(data.tasks);
    let mut s = Scratch { obs: Vec::new(), actions: Vec::new(), targets: Vec::new(), patches: Vec::new() };
    let mut total = 0.0f64;
    for g in &groups {
        let mut sum = 0.0f64;
        for chunk in g.chunks(1024) {
            let p = s.fill(net, data, chunk).map_err(|e| e.to_string())?;
            let targets = data.targets.map(|_| s.targets.as_slice());
            let l = batch_loss(net, &p, &s.actions, targets, div).and_then(|l| l.to_scalar::<f32>()).map_err(|e| e.to_string())?;
            sum += l as f64 * chunk.len() as f64;
        }
        total += sum / g.len() as f64;
    }
    Ok((total / groups.len() as f64) as f32)
}

/// Trains `net` (in place) on the meta buffer. Deterministic for a seed.
pub fn integrate(net: &QNet, data: &MetaBatchSource<'_>, div: QDivergence, cfg: &IntegrateConfig) -> std::result::Result<IntegrationReport, String> {
    crate::init_threads();
    check(net, data, div)?;
    let mut s = Scratch { obs: Vec::new(), actions: Vec::new(), targets: Vec::new(), patches: Vec::new() };
    fit(net.vars().to_vec(), data.tasks, cfg, || objective(net, data, div), |idx| {
        let p = s.fill(net, data, idx)?;
        let targets = data.targets.map(|_| s.targets.as_slice());
        batch_loss(net, &p, &s.actions, targets, div)
    })
}

/// The supervised loop every meta learner shares: `epochs` x `batches_per_epoch` minibatches, each drawn
/// task by task in turn (equal weight per task, see the module doc), a fresh Adam with the decaying
/// learning rate, and the objective before and after. `loss` gives a minibatch's loss from sample indices.
pub(crate) fn fit(
    vars: Vec<candle_core::Var>,
    tasks: &[u16],
    cfg: &IntegrateConfig,
    objective: impl Fn() -> std::result::Result<f32, String>,
    mut loss: impl FnMut(&[usize]) -> Result<Tensor>,
) -> std::result::Result<IntegrationReport, String> {
    if cfg.batch_size == 0 || cfg.decay_every == 0 {
        return Err("integration: batch_size and decay_every must be > 0".into());
    }
    let timer = std::time::Instant::now();
    let err = |e: candle_core::Error| e.to_string();
    let groups = by_task(tasks);
    let loss_before = objective()?;
    let mut opt = Adam::new(vars, AdamParams { lr: cfg.lr, ..AdamParams::default() }).map_err(err)?;
    let mut rng = Rng::new(cfg.seed);
    let batches = cfg.batches_per_epoch.unwrap_or_else(|| tasks.len().div_ceil(cfg.batch_size));
    let mut idx = vec![0usize; cfg.batch_size];
    let mut epoch_losses = Vec::with_capacity(cfg.epochs);
    let mut updates = 0;
    for epoch in 0..cfg.epochs {
        opt.set_learning_rate(cfg.lr * cfg.lr_decay.powi((epoch / cfg.decay_every) as i32));
        let mut sum = 0.0f64;
        for _ in 0..batches {
            let first = rng.below(groups.len() as u64) as usize;
            for (k, slot) in idx.iter_mut().enumerate() {
                let g = &groups[(first + k) % groups.len()];
                *slot = g[rng.below(g.len() as u64) as usize];
            }
            let l = loss(&idx).map_err(err)?;
            sum += l.to_scalar::<f32>().map_err(err)? as f64;
            opt.backward_step(&l).map_err(err)?;
            updates += 1;
        }
        epoch_losses.push((sum / batches.max(1) as f64) as f32);
    }
    let loss_after = objective()?;
    Ok(IntegrationReport {
        samples: tasks.len(),
        tasks: groups.len(),
        epochs: cfg.epochs,
        updates,
        epoch_losses,
        loss_before,
        loss_after,
        seconds: timer.elapsed().as_secs_f64(),
    })
}

/// `argmax_a Q(s, a)` of `n` observations (the greedy actions a fast learner would take: the paper's
/// `pi^{Q_i}` whose state-action distribution the meta buffer approximates).
pub fn greedy_actions(net: &QNet, obs: &[u8], n: usize) -> Result<Vec<u32>> {
    let a = net.config().actions;
    let q = net.q_values(obs, n)?;
    Ok(q.chunks(a).map(|row| crate::maths::argmax(row) as u32).collect())
}

/// `Q(s_i, a_i)` of `n` observations at the given actions (the q-l2 targets).
pub fn q_at(net: &QNet, obs: &[u8], actions: &[u32]) -> Result<Vec<f32>> {
    let a = net.config().actions;
    let q = net.q_values(obs, actions.len())?;
    Ok(q.chunks(a).zip(actions).map(|(row, &act)| row[act as usize]).collect())
}
