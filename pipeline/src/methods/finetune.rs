//! Finetune: the previous task's fast learner keeps training (its weights; a fresh optimiser and replay
//! buffer per task, as every method's). `finetune.carry` (docs/FIDELITY.md): `all` carries the whole
//! network (DQN and SAC by default, as the authors' MinAtar and Meta-World code); `encoder` carries PPO's
//! encoder and starts its actor and critic heads fresh (PPO by default, as the authors' Atari fine-tune,
//! CompoNet's `cnn-simple-ft`, which reloads the encoder alone).

use fame_trainers::fame::warmup::Decision;

use crate::config::{Carry, RunConfig};
use crate::continual::task::{ContinualMethod, Plan, TaskRun};
use crate::Result;

pub(crate) struct Finetune;

/// Whether a parameter is one of PPO's actor or critic heads (the last layers, `actor.*` and `critic.*`).
fn is_ppo_head(name: &str) -> bool {
    name.starts_with("actor.") || name.starts_with("critic.")
}

impl ContinualMethod for Finetune {
    fn resolve(&self, cfg: &mut RunConfig, _plan: Plan) {
        let own = cfg.finetune.take().unwrap_or_default();
        let carry = own.carry_for(cfg.learner.algo);
        cfg.clear_method_sections();
        cfg.finetune = Some(crate::config::FinetuneSection { carry: Some(carry) });
    }

    fn check(&self, cfg: &RunConfig, _plan: Plan) -> std::result::Result<(), String> {
        let carry = cfg.finetune.clone().unwrap_or_default().carry_for(cfg.learner.algo);
        if carry == Carry::Encoder && cfg.learner.algo != fame_trainers::Algo::Ppo {
            return Err(format!("finetune.carry = \"encoder\" is PPO's (its actor and critic heads start fresh); learner.algo is {}", cfg.learner.algo));
        }
        Ok(())
    }

    fn start_task(&self, task: &mut TaskRun<'_>) -> Result<Option<Decision>> {
        let cfg = task.ctx.cfg;
        let carry = cfg.finetune.clone().unwrap_or_default().carry_for(cfg.learner.algo);
        task.continue_previous_but(|name| carry == Carry::Encoder && is_ppo_head(name))?;
        Ok(None)
    }
}
