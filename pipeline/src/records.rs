//! The records a run stores beside its tables as JSON, read back by the jobs and the command line: the
//! warm-up's decision at each task (`warmup/task=NN.json`, written by the FAME method).

use fame_storage::RunDir;
use fame_trainers::fame::warmup::{Choice, Decision};
use serde::{Deserialize, Serialize};

/// What a warm-up decided and why (`warmup/task=NN.json`, `RunDir::warmup_record`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct WarmupRecord {
    pub task_position: u16,
    pub task_name: String,
    pub decision: Decision,
    /// The returns of each candidate's episodes that ended on their own or at the cap.
    pub returns: CandidateReturns,
    pub steps_per_candidate: u64,
    pub episode_cap: u32,
    /// The candidates sampled their policies (PPO's `warmup.sample`) instead of acting greedily.
    #[serde(default)]
    pub sampled: bool,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct CandidateReturns {
    pub fast: Vec<f64>,
    pub meta: Option<Vec<f64>>,
    pub reset: Vec<f64>,
}

impl WarmupRecord {
    /// The record of the warm-up at the start of task k, if it had one and it reads.
    pub fn read(run: &RunDir, k: u16) -> Option<WarmupRecord> {
        serde_json::from_str(&std::fs::read_to_string(run.warmup_record(k)).ok()?).ok()
    }
}

/// The choice of the warm-up at the start of task k and its reason, from its record (None when the task had
/// no warm-up, or its record does not say).
pub fn warmup_choice(run: &RunDir, k: u16) -> Option<(Choice, String)> {
    WarmupRecord::read(run, k).map(|r| (r.decision.choice, r.decision.reason))
}
