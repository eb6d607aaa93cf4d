//! ProgressiveNet (Rusu et al., "Progressive Neural Networks", 2016), the paper's baseline on the Atari
//! modes, for PPO and SAC: a new column per task, the earlier columns held; for PPO a whole network with
//! lateral adapters from every earlier column into its conv2, conv3 and fc, its actor and critic heads
//! reading its own features, as the authors' Atari code (`progressivenet.laterals = "trunk"`;
//! `"every-layer"` adds laterals into the heads too, [`fame_trainers::ppo::PolicyNet::progressive`]), for
//! SAC an actor column whose `fc2` reads the earlier columns' `fc1` ([`fame_trainers::sac::Actor`]), its
//! critics fresh. Task position k trains a network of
//! k + 1 columns, its last one fresh, with a fresh optimiser, as every method here. The same
//! [`ColumnPerTask`] is CompoNet's method, composed as its modules.
//!
//! A fast checkpoint is the whole network (`columns` in its card), its last column under the plain
//! names, so the checkpoint plays the task it ended. The policy of task index i at checkpoint k is the
//! network of columns `0..=p`, p the last position <= k that trained i ([`fame_trainers::columns::column_view`]):
//! exactly the network at the end of position p, since later tasks never change those columns. A task not
//! met yet plays the checkpoint as it is. Parameters and compute grow with every task, the method's known cost.

use std::collections::BTreeMap;

use fame_storage::{Learner as Role, Manifest, RunDir};
use fame_trainers::columns::{column_view_in, grow_columns_in};
use fame_trainers::fame::warmup::Decision;
use fame_trainers::columns::Composition;
use fame_trainers::{LearnerSettings, Policy, PpoConfig, SacConfig};

use crate::stages::checkpoints::{load_params_at, missing, require_params};
use crate::config::{LateralsInto, RunConfig};
use crate::continual::task::{ContinualMethod, Plan, TaskRun};
use crate::stages::checkpoints::StoredFast;
use crate::{PipelineError, Result};

pub(crate) const PROGRESSIVENET: ColumnPerTask = ColumnPerTask { method: "progressivenet", composition: Composition::Progressive };

/// A method that trains a network of a column per task so far, the earlier columns held, composed as
/// `composition`: ProgressiveNet's (its laterals where `[progressivenet]` says), and CompoNet's
/// (`super::componet`).
pub(crate) struct ColumnPerTask {
    pub method: &'static str,
    pub composition: Composition,
}

impl ColumnPerTask {
    /// How a run of `cfg` composes its columns: CompoNet's modules, or ProgressiveNet's laterals into the
    /// trunk alone or into every layer.
    fn composition(&self, cfg: &RunConfig) -> Composition {
        if !self.composition.has_laterals() {
            return self.composition;
        }
        match cfg.progressivenet.clone().unwrap_or_default().laterals {
            LateralsInto::Trunk => Composition::ProgressiveTrunk,
            LateralsInto::EveryLayer => Composition::Progressive,
        }
    }
}

impl ContinualMethod for ColumnPerTask {
    fn resolve(&self, cfg: &mut RunConfig, _plan: Plan) {
        let own = cfg.progressivenet.take().unwrap_or_default();
        cfg.clear_method_sections();
        if self.composition.has_laterals() {
            cfg.progressivenet = Some(own);
        }
    }

    fn check(&self, cfg: &RunConfig, _plan: Plan) -> std::result::Result<(), String> {
        let laterals = cfg.progressivenet.clone().unwrap_or_default().laterals;
        if laterals == LateralsInto::EveryLayer && cfg.learner.algo != fame_trainers::Algo::Ppo {
            return Err(format!(
                "progressivenet.laterals = \"every-layer\" is PPO's (a SAC actor's laterals go into its fc2 alone); learner.algo is {}",
                cfg.learner.algo
            ));
        }
        Ok(())
    }

    /// The learner's PPO network or SAC actor with one column per task so far.
    fn settings(&self, cfg: &RunConfig, _plan: Plan, position: u16, settings: LearnerSettings) -> Result<LearnerSettings> {
        let (columns, composition) = (position as usize + 1, self.composition(cfg));
        match settings {
            LearnerSettings::Ppo(c) => Ok(LearnerSettings::Ppo(PpoConfig { columns, composition, ..c })),
            LearnerSettings::Sac(c) => Ok(LearnerSettings::Sac(SacConfig { columns, composition, ..c })),
            other => Err(PipelineError::Config(format!("method = {} runs PPO or SAC; learner.algo is {}", self.method, other.name()))),
        }
    }

    /// The previous task's columns, held, and this learner's fresh last column.
    fn start_task(&self, task: &mut TaskRun<'_>) -> Result<Option<Decision>> {
        grow_from_previous(task)
    }

    fn policies_by_task(&self, stored: &StoredFast<'_>, policy: &dyn Policy) -> Result<BTreeMap<u16, Box<dyn Policy>>> {
        column_policies(stored.run, stored.manifest, stored.k, stored.step, policy)
    }

    fn has_models_by_task(&self) -> bool {
        true
    }
}

/// The start of task k of a network of a column per task (ProgressiveNet's, CompoNet's): the fast
/// checkpoint of task k - 1, every column held, and the learner's fresh last column (and, for a SAC agent,
/// its fresh critics and temperature).
fn grow_from_previous(task: &mut TaskRun<'_>) -> Result<Option<Decision>> {
    let k = task.ctx.k;
    let (spec, fresh) = task.learner.checkpoint().map_err(PipelineError::Learner)?;
    let stored = require_params(task.ctx.run, Role::Fast, k - 1)?;
    let params = grow_columns_in(spec.column_scope(), &stored, &fresh, k as usize);
    task.learner.continue_from(&params).map_err(|e| PipelineError::Invalid(format!("task {k}: the fast checkpoint of task {}: {e}", k - 1)))?;
    Ok(None)
}

/// For every task index met by fast checkpoint k, the network of columns `0..=p`, p the last position
/// that trained it: the network at the end of position p.
fn column_policies(dir: &RunDir, manifest: &Manifest, k: u16, step: Option<u64>, policy: &dyn Policy) -> Result<BTreeMap<u16, Box<dyn Policy>>> {
    let spec = policy.spec();
    let (ckpt, params) = load_params_at(dir, Role::Fast, k, step)?.ok_or_else(|| missing(dir, Role::Fast, k))?;
    let columns = spec.columns();
    if columns != k as usize + 1 {
        return Err(PipelineError::Invalid(format!("checkpoint {}: {columns} columns at task position {k}, not {}", ckpt.dir.display(), k + 1)));
    }
    let mut by_task = BTreeMap::new();
    for (index, p) in manifest.last_positions(k) {
        let view = column_view_in(spec.column_scope(), &params, columns, p as usize);
        let net = fame_trainers::load_policy(&spec.with_columns(p as usize + 1), &view).map_err(PipelineError::Learner)?;
        by_task.insert(index, net);
    }
    Ok(by_task)
}

#[cfg(test)]
mod tests {
    use crate::config::{LateralsInto, RunConfig};

    const PPO: &str = "method = \"progressivenet\"\nsequence = [\"gym/CartPole-v1\", \"gym/CartPole-v0\"]\nsteps_per_task = 512\n[learner]\nalgo = \"ppo\"\npreset = \"cartpole\"\n";

    /// A run stores the laterals it used (the trunk alone by default); every layer is PPO's alone.
    #[test]
    fn progressivenet_stores_its_laterals_and_every_layer_is_ppos() {
        let cfg = RunConfig::parse(PPO, "ppo.toml").unwrap().resolved().unwrap();
        assert_eq!(cfg.progressivenet.unwrap().laterals, LateralsInto::Trunk);
        let every = format!("{PPO}[progressivenet]\nlaterals = \"every-layer\"\n");
        assert_eq!(RunConfig::parse(&every, "every.toml").unwrap().resolved().unwrap().progressivenet.unwrap().laterals, LateralsInto::EveryLayer);
        let sac = every.replace("algo = \"ppo\"\npreset = \"cartpole\"", "algo = \"sac\"").replace("gym/CartPole-v1", "gym/Pendulum-v1").replace("gym/CartPole-v0", "gym/Pendulum-v1");
        let err = RunConfig::parse(&sac, "sac.toml").unwrap_err().to_string();
        assert!(err.contains("every-layer") && err.contains("sac"), "{err}");
        // Another method leaves the section out.
        let componet = PPO.replace("progressivenet", "componet");
        assert!(RunConfig::parse(&componet, "c.toml").unwrap().resolved().unwrap().progressivenet.is_none());
    }
}
