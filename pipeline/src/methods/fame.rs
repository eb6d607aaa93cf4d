//! FAME (the paper's Algorithm 1): at the start of every task after the first, the adaptive meta warm-up
//! plays the preceding fast learner (unless `warmup.candidates = "meta-fresh"`, SAC's default as the
//! authors' Meta-World code), the meta learner and the fresh learner for `warmup.steps` steps each
//! (episodes cut at `warmup.episode_cap`; the steps count against the task's budget and go into the new
//! replay buffer of an off-policy learner) and decides by the configured rule, recorded in
//! `warmup/task=NN.json`. Fast wins: the previous fast learner continues; meta wins: for DQN and PPO the
//! previous fast learner continues with BC towards the meta policy for `bc_steps` steps (the appendix's
//! "initialization from the preceding fast learner with ... behavior cloning", the authors' code;
//! `warmup.meta_start = "fresh"` regularises the fresh learner instead), for SAC the fresh agent takes the
//! meta actor; reset wins: the fresh learner as it is. At the end of every task the meta buffer is curated and the meta
//! learner integrated by the batch jobs `fame curate` and `fame integrate` run.

use fame_storage::Learner;
use fame_trainers::fame::warmup::{decide, Decision};
use fame_trainers::Bc;

use crate::stages::checkpoints::load_policy;
use crate::config::{BcScale, Candidates, MetaStart, RunConfig};
use crate::stages::curate::{curate_task, CurateOptions};
use crate::io::write_json;
use crate::records::{CandidateReturns, WarmupRecord};
use crate::stages::integrate::{integrate_task, IntegrationRecord};
use crate::stages::evaluate::reset_seed;
use crate::continual::task::{ContinualMethod, Plan, TaskContext, TaskRun};
use crate::{PipelineError, Result};

pub(crate) struct Fame;

impl ContinualMethod for Fame {
    /// The meta buffer at the last integration: `min(meta.capacity, tasks x min(meta.last_n,
    /// steps_per_task))` states (a task gives at most its own steps), each its
    /// observation, action, task and the integration's targets (a Q-value per action, or a Gaussian's
    /// mean and std per action dimension), and one minibatch of float observations; and, where a config
    /// sets the networks' widths, the networks it holds beside the learner's.
    fn buffers(&self, cfg: &RunConfig, plan: Plan, spaces: &fame_storage::Spaces) -> Vec<(String, u128)> {
        let m = &cfg.meta;
        let states = (m.capacity as u128).min(plan.tasks as u128 * m.last_n.min(cfg.steps_per_task) as u128);
        let obs = spaces.observation.len() as u128;
        let images = spaces.observation.is_bytes();
        let (action, targets) = match spaces.action {
            fame_storage::Space::Discrete { n } => (8, 4 * n as u128),
            ref a => (4 * a.len() as u128, 8 * a.len() as u128),
        };
        let state = if images { obs } else { 4 * obs } + action + 2 + targets;
        let mut out = vec![
            ("the meta buffer (meta.capacity, meta.last_n)".into(), states * state),
            ("an integration minibatch (meta.batch_size)".into(), m.batch_size as u128 * 4 * obs),
        ];
        // Beside the learner's own networks: the warm-up's previous fast and meta policies, or the meta
        // learner an integration trains; two networks bound either.
        if let Some(network) = cfg.learner.kind().ok().and_then(|s| s.network_bytes(spaces.observation.len(), spaces.action_outputs())) {
            out.push(("the warm-up's candidates and the meta learner (learner.hidden)".into(), 2 * network));
        }
        out
    }

    fn check(&self, cfg: &RunConfig, plan: Plan) -> std::result::Result<(), String> {
        let w = &cfg.warmup;
        let n = plan.n_envs as u64;
        if !w.steps.is_multiple_of(n) {
            return Err(format!(
                "warmup.steps = {}: {} steps {n} environments side by side, so each warm-up candidate's steps must be multiples of {n}",
                w.steps,
                cfg.learner.algo.as_str().to_uppercase()
            ));
        }
        // Overflow-safe: a warm-up near 2^64 / 3 must not wrap around to a small number.
        let count = w.candidates_for(cfg.learner.algo).count();
        let candidates = w.steps.saturating_mul(count);
        if candidates >= cfg.steps_per_task {
            return Err(format!(
                "warmup.steps = {} leaves no training steps: the {count} candidates take {} of the {} steps of a task",
                w.steps, candidates, cfg.steps_per_task
            ));
        }
        Ok(())
    }

    fn start_task(&self, task: &mut TaskRun<'_>) -> Result<Option<Decision>> {
        let ctx = task.ctx;
        let (run, k, n) = (ctx.run, ctx.k, task.envs.len() as u64);
        let meta = load_policy(run, Learner::Meta, k - 1)?;
        if let Some(m) = &meta {
            ctx.check_fits(task.learner.as_ref(), m.as_ref(), &format!("task {k}: the meta checkpoint of task {}", k - 1))?;
        }
        let previous = task.previous_fast.take().expect("a task after the first has a previous fast learner");
        let fresh = task.learner.policy().map_err(PipelineError::Learner)?;
        let s = reset_seed(ctx.seed() ^ 0xA5A5);
        let fast_returns = match ctx.cfg.warmup.candidates_for(ctx.cfg.learner.algo) {
            Candidates::All => Some(task.play_candidate(previous.as_ref(), Learner::Fast, s)?),
            Candidates::MetaFresh => None,
        };
        let meta_returns = match &meta {
            Some(m) => Some(task.play_candidate(m.as_ref(), Learner::Meta, s + n)?),
            None => None,
        };
        let reset_returns = task.play_candidate(fresh.as_ref(), Learner::Fresh, s + 2 * n)?;
        let d = decide_and_record(ctx, fast_returns, meta_returns, reset_returns)?;
        match d.choice {
            fame_trainers::fame::warmup::Choice::Reset => {}
            fame_trainers::fame::warmup::Choice::Fast => task.continue_previous()?,
            fame_trainers::fame::warmup::Choice::Meta => {
                let meta = meta.ok_or_else(|| PipelineError::Invalid(format!("task {k}: meta won without a meta policy")))?;
                let (w, algo) = (&ctx.cfg.warmup, ctx.cfg.learner.algo);
                // SAC has no BC term: its fresh agent takes the meta actor (section 3.2).
                if algo != fame_trainers::Algo::Sac && w.meta_start == MetaStart::PreviousFast {
                    task.continue_previous()?;
                }
                let lambda = match w.bc_scale_for(algo) {
                    BcScale::Lambda => w.lambda,
                    BcScale::VfCoef => w.lambda * ctx.cfg.learner.ppo()?.vf_coef,
                };
                task.learner.start_from_meta(meta, Bc { lambda, tau: w.tau, steps: w.bc_steps }).map_err(PipelineError::Learner)?;
            }
        }
        Ok(Some(d))
    }

    fn end_task(&self, ctx: &TaskContext<'_>) -> Result<Option<IntegrationRecord>> {
        let m = &ctx.cfg.meta;
        let curate = CurateOptions { last_n: m.last_n, capacity: m.capacity, policy: m.capacity_policy };
        curate_task(ctx.run, ctx.run, ctx.k, &curate)?;
        Ok(Some(integrate_task(ctx.run, ctx.run, ctx.manifest, ctx.k, m)?))
    }

    fn has_meta(&self) -> bool {
        true
    }
}

/// The warm-up's decision at the start of task k from the candidates' returns, recorded in
/// `warmup/task=NN.json` with the returns behind it.
fn decide_and_record(ctx: &TaskContext<'_>, fast: Option<Vec<f64>>, meta: Option<Vec<f64>>, reset: Vec<f64>) -> Result<Decision> {
    let w = &ctx.cfg.warmup;
    let decision = decide(w.rule(ctx.seed()), fast.as_deref(), meta.as_deref(), &reset);
    let record = WarmupRecord {
        task_position: ctx.k,
        task_name: ctx.entry().name.clone(),
        decision,
        returns: CandidateReturns { fast: fast.unwrap_or_default(), meta, reset },
        steps_per_candidate: w.steps,
        episode_cap: w.episode_cap,
        sampled: w.sample,
    };
    // Through a JSON value, whose keys are sorted: the file reads as it always did.
    write_json(&ctx.run.warmup_record(ctx.k), &serde_json::to_value(&record).expect("a record serialises"))?;
    Ok(record.decision)
}
