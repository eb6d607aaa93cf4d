//! Which reading of a method a run uses, where the paper's text, the authors' code and earlier versions of
//! fame differ (docs/FIDELITY.md has the table): the sections of the methods whose start has two readings
//! (`[largebuffer]`, `[multihead]`, `[finetune]`, `[progressivenet]`), and how a run made with earlier
//! definitions (`definitions` 1 or 2 in its manifest) is read as what it was.
//!
//! The defaults are the readings of the authors' code that produced the paper's tables where it and the
//! text disagree; the other reading is a named value of the same field. A run stores every such value
//! resolved, so its manifest says which definition it used.

use serde::{Deserialize, Serialize};
use serde_json::{json, Value};

/// How a baseline's learner starts a task after the first.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Start {
    /// Fresh weights and optimiser: the appendix's "reinitialize the parameters of all involved learners,
    /// except for DQN-Finetune", and the authors' `--reset 1`.
    Fresh,
    /// The previous task's weights go on (fame before definitions 2).
    Previous,
}

/// What LargeBuffer's replay holds.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum LargeReplay {
    /// One whole task (capacity = `steps_per_task`), emptied at every task switch: the authors'
    /// `DQN_large_buffer.py` (a 500,000-transition buffer deleted at each task's end).
    OneTask,
    /// Every earlier task's transitions too, refilled from the run's steps table (a replay of
    /// `learner.replay_capacity` per task): Anand & Precup's LargeBuffer, which never clears, and fame
    /// before definitions 2.
    AllTasks,
}

/// LargeBuffer's settings (`method = "largebuffer"`; a LargeBuffer run stores them resolved).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct LargeBufferSection {
    pub start: Start,
    pub replay: LargeReplay,
    /// The learner's Adam learning rate: `learner.lr` where the config sets it, else 1e-4, the authors'
    /// run script's for LargeBuffer (their other DQNs train at 1e-5). A run stores the value it used.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub lr: Option<f64>,
}

impl Default for LargeBufferSection {
    fn default() -> Self {
        LargeBufferSection { start: Start::Fresh, replay: LargeReplay::OneTask, lr: None }
    }
}

/// The authors' run script's learning rate for LargeBuffer.
pub const LARGEBUFFER_LR: f64 = 1e-4;

impl LargeBufferSection {
    /// The learning rate LargeBuffer trains at: its own, else the configured `learner.lr`, else 1e-4.
    pub fn lr_for(&self, learner_lr: Option<f64>) -> f64 {
        self.lr.or(learner_lr).unwrap_or(LARGEBUFFER_LR)
    }
}

/// MultiHead's settings (`method = "multihead"`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct MultiHeadSection {
    /// `fresh`: the whole multi-head network is re-created at every task (the authors'
    /// `DQN_multi_task.py`), so the heads of earlier games start again with it; `previous`: the trunk and
    /// every head go on (fame before definitions 2).
    pub start: Start,
}

impl Default for MultiHeadSection {
    fn default() -> Self {
        MultiHeadSection { start: Start::Fresh }
    }
}

/// What Finetune carries from task to task.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Carry {
    /// The whole network (DQN's and SAC's Finetune in the authors' code).
    All,
    /// PPO's encoder (the Nature CNN and its 512 hidden units) only, the actor and critic heads fresh: the
    /// authors' Atari fine-tune (`cnn-simple-ft`, CompoNet's code) reloads the encoder alone.
    Encoder,
}

/// Finetune's settings (`method = "finetune"`).
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct FinetuneSection {
    /// By default `encoder` for PPO and `all` for DQN and SAC, as the authors' code of each table; a run
    /// stores the value it used.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub carry: Option<Carry>,
}

impl FinetuneSection {
    /// What a Finetune run of learner `algo` carries.
    pub fn carry_for(&self, algo: fame_trainers::Algo) -> Carry {
        self.carry.unwrap_or(if algo == fame_trainers::Algo::Ppo { Carry::Encoder } else { Carry::All })
    }
}

/// Where a PPO ProgressiveNet's lateral adapters go.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum LateralsInto {
    /// The trunk alone (conv2, conv3, fc; the MLP's hidden layers), each task's actor and critic heads
    /// reading its own column: the authors' Atari `progressive_net.py` (CompoNet's code), and SAC's
    /// progressive actor (`fc2`'s alone).
    #[default]
    Trunk,
    /// Every layer but the first, the heads included (Rusu et al.'s every layer; PPO only; fame before
    /// definitions 3).
    EveryLayer,
}

/// ProgressiveNet's settings (`method = "progressivenet"`; a ProgressiveNet run stores them resolved).
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ProgressiveNetSection {
    pub laterals: LateralsInto,
}

/// The stored config of a run made with `definitions` (its manifest's), with every option it leaves out
/// set to what that revision meant, and its named sequence replaced by the tasks it ran (`tasks`: the
/// manifest's ids, since a named sequence's ids may change between revisions).
pub fn as_made(mut config: Value, definitions: u32, tasks: &[String]) -> Value {
    if definitions >= 3 {
        return config;
    }
    let Some(c) = config.as_object_mut() else { return config };
    let method = c.get("method").and_then(Value::as_str).unwrap_or("fame").to_string();
    // Definitions 2: a PPO ProgressiveNet's heads took laterals too.
    let algo = c.get("learner").and_then(|l| l.get("algo")).and_then(Value::as_str).unwrap_or_default();
    if method == "progressivenet" && algo == "ppo" {
        fill(c, "progressivenet", json!({ "laterals": "every-layer" }));
    }
    if definitions >= 2 {
        return config;
    }
    // Definitions 1: the meanings fame had before the fidelity review.
    fill(c, "warmup", json!({ "meta_start": "fresh", "bc_scale": "lambda", "candidates": "all" }));
    match method.as_str() {
        "largebuffer" => fill(c, "largebuffer", json!({ "start": "previous", "replay": "all-tasks" })),
        "multihead" => fill(c, "multihead", json!({ "start": "previous" })),
        "finetune" => fill(c, "finetune", json!({ "carry": "all" })),
        "ptdqn" => fill(c, "ptdqn", json!({ "distillation": "all-actions", "reset_transient": false })),
        "packnet" => fill(c, "packnet", json!({ "critics": "owned", "free_weights": "zero", "masks": "before-clip" })),
        _ => {}
    }
    if c.get("sequence").is_some_and(Value::is_string) {
        c.insert("sequence".into(), json!(tasks));
        c.remove("tasks");
    }
    config
}

/// Sets each of `values`' fields in section `name` of `c` where the section does not name it.
fn fill(c: &mut serde_json::Map<String, Value>, name: &str, values: Value) {
    let section = c.entry(name.to_string()).or_insert_with(|| json!({}));
    let (Some(section), Value::Object(values)) = (section.as_object_mut(), values) else { return };
    for (k, v) in values {
        section.entry(k).or_insert(v);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn an_old_runs_config_reads_as_the_old_definitions() {
        let tasks = vec!["minatar/breakout?obs=shared7".to_string(), "minatar/freeway?obs=shared7".to_string()];
        let old = json!({ "method": "largebuffer", "sequence": "minatar-1", "tasks": 2, "warmup": { "steps": 600 } });
        let read = as_made(old.clone(), 1, &tasks);
        assert_eq!(read["largebuffer"], json!({ "start": "previous", "replay": "all-tasks" }));
        assert_eq!(read["warmup"], json!({ "steps": 600, "meta_start": "fresh", "bc_scale": "lambda", "candidates": "all" }));
        assert_eq!(read["sequence"], json!(tasks));
        assert!(read.get("tasks").is_none());
        // What a run names stays; a run of definitions 2 is read as it is.
        let named = json!({ "method": "multihead", "sequence": "minatar-1", "multihead": { "start": "fresh" } });
        assert_eq!(as_made(named.clone(), 1, &tasks)["multihead"], json!({ "start": "fresh" }));
        assert_eq!(as_made(old.clone(), 2, &tasks), old);
        assert_eq!(as_made(old.clone(), 3, &tasks), old);
        // Definitions 2: a PPO ProgressiveNet's laterals went into the heads too; a SAC one's did not.
        let ppo = json!({ "method": "progressivenet", "sequence": tasks, "learner": { "algo": "ppo" } });
        assert_eq!(as_made(ppo.clone(), 2, &tasks)["progressivenet"], json!({ "laterals": "every-layer" }));
        assert_eq!(as_made(ppo.clone(), 3, &tasks), ppo);
        let sac = json!({ "method": "progressivenet", "sequence": tasks, "learner": { "algo": "sac" } });
        assert_eq!(as_made(sac.clone(), 2, &tasks), sac);
    }
}
