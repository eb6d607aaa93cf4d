//! Synthetic runs for the storage tests: deterministic rows of the shapes the environments produce.
#![allow(dead_code)]

use std::path::{Path, PathBuf};

use fame_storage::{
    Action, Dtype, EpisodeRow, Learner, Phase, RunDir, Space, Spaces, StepRow, Table, TableWriter, Value,
    WriterOptions,
};

/// SplitMix64: a tiny deterministic generator for test data.
pub struct Rng(pub u64);

impl Rng {
    pub fn next(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }
    pub fn unit(&mut self) -> f32 {
        (self.next() >> 40) as f32 / (1u64 << 24) as f32
    }
}

pub fn minatar_spaces() -> Spaces {
    Spaces {
        observation: Space::Box { shape: vec![10, 10, 7], dtype: Dtype::Bool, low: 0.into(), high: 1.into() },
        action: Space::Discrete { n: 6 },
    }
}

pub fn metaworld_spaces() -> Spaces {
    Spaces {
        observation: Space::Box { shape: vec![39], dtype: Dtype::F32, low: "-inf".into(), high: "inf".into() },
        action: Space::Box { shape: vec![4], dtype: Dtype::F32, low: (-1).into(), high: 1.into() },
    }
}

pub fn atari_spaces() -> Spaces {
    Spaces {
        observation: Space::Box { shape: vec![4, 84, 84], dtype: Dtype::U8, low: 0.into(), high: 255.into() },
        action: Space::Discrete { n: 6 },
    }
}

/// One generated step with owned buffers.
#[derive(Clone, Debug, PartialEq)]
pub struct OwnedStep {
    pub index: u64,
    pub episode_index: u64,
    pub frame_index: u32,
    pub task_position: u16,
    pub task_step: u64,
    pub phase: Phase,
    pub learner: Learner,
    pub obs_bytes: Vec<u8>,
    pub obs_floats: Vec<f32>,
    pub action_discrete: i64,
    pub action_floats: Vec<f32>,
    pub reward: f32,
    pub terminated: bool,
    pub truncated: bool,
}

pub const TASK_NAMES: [&str; 3] = ["minatar/breakout", "minatar/space_invaders", "minatar/freeway"];

impl OwnedStep {
    pub fn row(&self, spaces: &Spaces) -> StepRow<'_> {
        let (observation, action) = match spaces.action {
            Space::Discrete { .. } => (Value::Bytes(&self.obs_bytes), Action::Discrete(self.action_discrete)),
            Space::Box { .. } => (Value::Floats(&self.obs_floats), Action::Continuous(&self.action_floats)),
        };
        StepRow {
            index: self.index,
            episode_index: self.episode_index,
            frame_index: self.frame_index,
            task_index: self.task_position % 3,
            task_position: self.task_position,
            task_name: TASK_NAMES[(self.task_position % 3) as usize],
            task_step: self.task_step,
            phase: self.phase,
            learner: self.learner,
            seed: 7,
            observation,
            action,
            reward: self.reward,
            terminated: self.terminated,
            truncated: self.truncated,
        }
    }
}

/// Generates `per_task` steps for each of `tasks` task positions, with episodes ending at random.
pub fn generate_steps(spaces: &Spaces, tasks: u16, per_task: u64, seed: u64) -> Vec<OwnedStep> {
    let mut rng = Rng(seed);
    let obs_len = spaces.observation.len();
    let act_len = spaces.action.len();
    let mut out = Vec::new();
    let (mut index, mut episode, mut frame) = (0u64, 0u64, 0u32);
    for task in 0..tasks {
        for task_step in 0..per_task {
            let end = rng.next() % 50 == 0 || task_step + 1 == per_task;
            let terminated = end && task_step + 1 != per_task;
            let obs_bytes = (0..obs_len).map(|_| (rng.next() % 9 == 0) as u8).collect();
            let obs_floats = (0..obs_len).map(|_| rng.unit() * 2.0 - 1.0).collect();
            out.push(OwnedStep {
                index,
                episode_index: episode,
                frame_index: frame,
                task_position: task,
                task_step,
                phase: if task_step < 20 { Phase::Warmup } else { Phase::Train },
                learner: if task_step < 20 { Learner::Meta } else { Learner::Fast },
                obs_bytes,
                obs_floats,
                action_discrete: (rng.next() % 6) as i64,
                action_floats: (0..act_len).map(|_| rng.unit() * 2.0 - 1.0).collect(),
                reward: (rng.next() % 3) as f32 - 1.0,
                terminated,
                truncated: end && !terminated,
            });
            index += 1;
            frame += 1;
            if end {
                episode += 1;
                frame = 0;
            }
        }
    }
    out
}

/// The episodes of generated steps.
pub fn episodes_of(steps: &[OwnedStep]) -> Vec<(OwnedStep, u32, f64)> {
    let mut out = Vec::new();
    let mut start = 0;
    for (i, s) in steps.iter().enumerate() {
        if s.terminated || s.truncated {
            let ret = steps[start..=i].iter().map(|s| s.reward as f64).sum();
            out.push((steps[start].clone(), (i + 1 - start) as u32, ret));
            start = i + 1;
        }
    }
    out
}

pub fn episode_row<'a>(first: &'a OwnedStep, last: &'a OwnedStep, length: u32, ret: f64, spaces: &Spaces) -> EpisodeRow<'a> {
    let row = last.row(spaces);
    EpisodeRow {
        episode_index: first.episode_index,
        task_index: first.task_position % 3,
        task_position: first.task_position,
        task_name: TASK_NAMES[(first.task_position % 3) as usize],
        phase: first.phase,
        learner: first.learner,
        seed: 7,
        reset_seed: (first.episode_index % 2 == 0).then_some(first.episode_index * 11),
        start_index: first.index,
        length,
        episode_return: ret,
        success: match spaces.action {
            Space::Box { .. } => Some(ret > 0.0),
            Space::Discrete { .. } => None,
        },
        terminated: last.terminated,
        truncated: last.truncated,
        final_observation: row.observation,
    }
}

/// Writes generated steps and episodes into a run directory, one writer per task partition.
pub fn write_run(root: &Path, spaces: &Spaces, steps: &[OwnedStep], options: WriterOptions) -> RunDir {
    let run = RunDir::new(root);
    let tasks = steps.iter().map(|s| s.task_position).max().map_or(0, |m| m + 1);
    for task in 0..tasks {
        let mut w =
            TableWriter::create(run.partition_dir(Table::Steps, task), Table::Steps, spaces, options.clone()).unwrap();
        for s in steps.iter().filter(|s| s.task_position == task) {
            w.push(&s.row(spaces)).unwrap();
        }
        w.finish().unwrap();
        let mut w =
            TableWriter::create(run.partition_dir(Table::Episodes, task), Table::Episodes, spaces, options.clone())
                .unwrap();
        let task_steps: Vec<OwnedStep> = steps.iter().filter(|s| s.task_position == task).cloned().collect();
        let mut start = 0;
        for (first, length, ret) in episodes_of(&task_steps) {
            let last = &task_steps[start + length as usize - 1];
            w.push(&episode_row(&first, last, length, ret, spaces)).unwrap();
            start += length as usize;
        }
        w.finish().unwrap();
    }
    run
}

/// The project's Python interpreter: `FAME_PYTHON`, else the workspace's `.venv`. Missing is a failure that
/// says how to fix it, never a silent skip.
pub fn python() -> PathBuf {
    if let Ok(p) = std::env::var("FAME_PYTHON") {
        return PathBuf::from(p);
    }
    let venv = std::path::PathBuf::from(std::env::var("CARGO_MANIFEST_DIR").unwrap_or_else(|_| env!("CARGO_MANIFEST_DIR").into())).join("../.venv/bin/python");
    assert!(
        venv.exists(),
        "the project's Python environment is missing ({}): run `scripts/setup.sh` first, or set FAME_PYTHON",
        venv.display()
    );
    venv
}
