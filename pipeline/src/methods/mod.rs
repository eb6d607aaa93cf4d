//! The continual-learning methods `fame run --method` knows, one file each: how a task starts (which
//! weights, which replay, BC or not), how its fast checkpoint is stored, what happens at its end, and which
//! policies are evaluated and exported after it. Each implements the task driver's interface,
//! [`crate::task::ContinualMethod`]; [`of`] is the one place that lists them, and [`check`] holds a config
//! to what its method declares.
//!
//! Adding a method: a file here implementing `ContinualMethod`, a variant of `config::Method` (its name
//! in configs and manifests) and its arm in [`of`].

mod average;
mod componet;
mod fame;
mod finetune;
mod largebuffer;
pub(crate) mod multihead;
mod packnet;
mod progressivenet;
mod ptdqn;
mod reset;

pub(crate) use fame::WarmupRecord;

use crate::config::{Method, RunConfig};
use crate::task::ContinualMethod;

/// The method of a name.
pub(crate) fn of(method: Method) -> &'static dyn ContinualMethod {
    match method {
        Method::Fame => &fame::Fame,
        Method::Reset => &reset::Reset,
        Method::Finetune => &finetune::Finetune,
        Method::LargeBuffer => &largebuffer::LargeBuffer,
        Method::MultiHead => &multihead::MultiHead,
        Method::Average => &average::Average,
        Method::PtDqn => &ptdqn::PtDqn,
        Method::PackNet => &packnet::PackNet,
        Method::ProgressiveNet => &progressivenet::PROGRESSIVENET,
        Method::CompoNet => &componet::COMPONET,
    }
}

/// Checks a config against what its method declares: the learners it runs with and its own settings.
pub(crate) fn check(cfg: &RunConfig, algo: &str, n_envs: usize) -> std::result::Result<(), String> {
    check_learner(cfg.method, algo)?;
    of(cfg.method).check(cfg, n_envs)
}

/// Checks that `method` runs with the learner `algo` (`learner.algo`), saying which methods do if not.
fn check_learner(method: Method, algo: &str) -> std::result::Result<(), String> {
    let Some((learners, why)) = of(method).learners() else { return Ok(()) };
    if learners.contains(&algo) {
        return Ok(());
    }
    let others: Vec<&str> = Method::ALL.iter().filter(|m| of(**m).learners().is_none_or(|(l, _)| l.contains(&algo))).map(|m| m.as_str()).collect();
    let (last, rest) = others.split_last().expect("reset runs every learner");
    let runs = if rest.is_empty() { last.to_string() } else { format!("{} or {last}", rest.join(", ")) };
    Err(format!(
        "method = {} runs {} only ({why}); {} runs {runs}",
        method.as_str(),
        learners.iter().map(|l| l.to_uppercase()).collect::<Vec<_>>().join(" or "),
        algo.to_uppercase()
    ))
}

