//! `fame rollout`: plays an environment for N steps (actions from a file, else uniformly random) and writes
//! every step in the storage schema: into a run directory (manifest, `steps`, `episodes`) or one Parquet file.

use std::path::{Path, PathBuf};
use std::time::Instant;

use fame_envs::{ActionRef, Bound, Env, ObsRef, Space};
use fame_storage::manifest::Status;
use fame_storage::{
    Action, EpisodeRow, Learner, Manifest, Phase, RunDir, Spaces, StepRow, Table, TableWriter, Value, WriterOptions,
};

use crate::{storage_space, PipelineError, Result};

/// Where the actions come from.
#[derive(Clone, Debug, PartialEq)]
pub enum Actions {
    /// Uniform over the action space, from a generator seeded by the rollout's seed.
    Random,
    /// One action per step, in order (`Continuous` vectors for box action spaces).
    Listed(Vec<ListedAction>),
}

#[derive(Clone, Debug, PartialEq)]
pub enum ListedAction {
    Discrete(i64),
    Continuous(Vec<f32>),
}

/// Reads an actions file: one integer, or one comma-separated vector, per line. Errors name the line.
pub fn read_actions(path: &Path) -> Result<Vec<ListedAction>> {
    let text = std::fs::read_to_string(path).map_err(|source| PipelineError::Io { path: path.into(), source })?;
    let bad = |line: usize, detail: String| PipelineError::Actions { path: path.into(), line, detail };
    let mut out = Vec::new();
    for (i, line) in text.lines().enumerate() {
        let line = line.trim();
        if line.is_empty() {
            continue;
        }
        if line.contains(',') {
            let v = line
                .split(',')
                .map(|x| x.trim().parse::<f32>())
                .collect::<std::result::Result<Vec<f32>, _>>()
                .map_err(|e| bad(i + 1, format!("`{line}` is not a comma-separated vector of numbers: {e}")))?;
            out.push(ListedAction::Continuous(v));
        } else if let Ok(a) = line.parse::<i64>() {
            out.push(ListedAction::Discrete(a));
        } else {
            let v = line.parse::<f32>().map_err(|_| bad(i + 1, format!("`{line}` is not an action")))?;
            out.push(ListedAction::Continuous(vec![v]));
        }
    }
    Ok(out)
}

/// What a rollout wrote.
#[derive(Clone, Debug, PartialEq)]
pub struct RolloutSummary {
    pub out: PathBuf,
    pub steps: u64,
    pub episodes: u64,
    pub mean_return: Option<f64>,
    pub steps_per_second: f64,
}

/// SplitMix64, for random actions: small, fast and fully determined by the seed.
struct SplitMix(u64);

impl SplitMix {
    fn next_u64(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }
    fn unit(&mut self) -> f32 {
        (self.next_u64() >> 40) as f32 / (1u64 << 24) as f32
    }
}

fn bound(b: &Bound, i: usize) -> f32 {
    match b {
        Bound::Scalar(v) => *v,
        Bound::PerElement(v) => v[i],
    }
}

/// Plays `env_id` for `steps` steps from `seed` and writes the steps (and, for a run directory, the episodes
/// and a manifest) to `out`: a path ending in `.parquet` is one steps file, anything else a run directory.
pub fn rollout(env_id: &str, seed: u64, steps: u64, actions: &Actions, out: &Path) -> Result<RolloutSummary> {
    if steps == 0 {
        return Err(PipelineError::Config("--steps 0: a rollout plays at least one step".into()));
    }
    if steps > u64::from(u32::MAX) {
        return Err(PipelineError::Config(format!("--steps {steps}: at most {} (an episode's frames are counted in 32 bits)", u32::MAX)));
    }
    let mut env = fame_envs::make(env_id)?;
    if let Actions::Listed(list) = actions {
        if (list.len() as u64) < steps {
            return Err(PipelineError::Invalid(format!(
                "the actions file has {} actions for {steps} steps",
                list.len()
            )));
        }
    }
    let spaces = Spaces {
        observation: storage_space(env.observation_space())?,
        action: storage_space(env.action_space())?,
    };
    let single_file = out.extension().is_some_and(|e| e == "parquet");
    let run = RunDir::new(out);
    let mut manifest = (!single_file).then(|| {
        let mut m = Manifest::new(&run_id(out), "rollout", seed, spaces.clone(), vec![(0, env.id().to_string(), steps)]);
        m.config = serde_json::json!({
            "env": env.id(), "seed": seed, "steps": steps,
            "actions": if matches!(actions, Actions::Random) { "random" } else { "listed" },
        });
        m.status = Status::Running;
        m.sequence[0].status = Status::Running;
        m.versions = crate::versions::built();
        m
    });
    // A new file, or a new run directory, never one that exists (the file is linked into place only if its
    // name is still free when it is complete).
    let _lock = match manifest.as_mut() {
        Some(m) => {
            let lock = fame_storage::guard::new_run(&run, "choose a new directory")?;
            m.save(&run)?;
            Some(lock)
        }
        None => {
            if out.exists() {
                return Err(fame_storage::StorageError::NotOwned {
                    path: out.to_path_buf(),
                    detail: "exists already; fame rollout writes a new file and never replaces one: choose a new path".into(),
                }
                .into());
            }
            None
        }
    };
    let options = WriterOptions::default();
    let mut step_writer = if single_file {
        TableWriter::create_file(out, Table::Steps, &spaces, options.clone())?
    } else {
        TableWriter::create(run.partition_dir(Table::Steps, 0), Table::Steps, &spaces, options.clone())?
    };
    let mut episode_writer = if single_file {
        None
    } else {
        Some(TableWriter::create(run.partition_dir(Table::Episodes, 0), Table::Episodes, &spaces, options)?)
    };

    let task_name = env.id().to_string();
    env.reset(Some(seed))?;
    let mut rng = SplitMix(seed ^ 0x5EED_AC71_0000_0000);
    let mut obs = ObsBuffer::default();
    let mut action_buf: Vec<f32> = match env.action_space() {
        Space::Box { shape, .. } => vec![0.0; shape.iter().product()],
        Space::Discrete { .. } => Vec::new(),
    };
    let (mut episode, mut frame, mut start, mut ret, mut success) = (0u64, 0u32, 0u64, 0.0f64, None::<bool>);
    let mut reset_seed = Some(seed);
    let (mut returns_sum, mut episodes) = (0.0, 0u64);
    let timer = Instant::now();

    for index in 0..steps {
        obs.copy_from(env.as_ref());
        let action = choose(env.as_ref(), actions, index as usize, &mut rng, &mut action_buf);
        let action_ref = match &action {
            Action::Discrete(a) => ActionRef::Discrete(*a),
            Action::Continuous(v) => ActionRef::Continuous(v),
        };
        let step = env.step(action_ref)?;
        let last = index + 1 == steps;
        let truncated = step.truncated || (last && !step.terminated);
        ret += step.reward;
        if let Some(s) = step.success {
            success = Some(success.unwrap_or(false) || s);
        }
        step_writer.push(&StepRow {
            index,
            episode_index: episode,
            frame_index: frame,
            task_index: 0,
            task_position: 0,
            task_name: &task_name,
            task_step: index,
            phase: Phase::Train,
            learner: Learner::Random,
            seed,
            observation: obs.value(),
            action,
            reward: step.reward as f32,
            terminated: step.terminated,
            truncated,
        })?;
        frame += 1;
        if step.terminated || truncated {
            if let Some(w) = episode_writer.as_mut() {
                obs.copy_from(env.as_ref());
                w.push(&EpisodeRow {
                    episode_index: episode,
                    task_index: 0,
                    task_position: 0,
                    task_name: &task_name,
                    phase: Phase::Train,
                    learner: Learner::Random,
                    seed,
                    reset_seed,
                    start_index: start,
                    length: frame,
                    episode_return: ret,
                    success,
                    terminated: step.terminated,
                    truncated,
                    final_observation: obs.value(),
                })?;
            }
            returns_sum += ret;
            episodes += 1;
            episode += 1;
            frame = 0;
            start = index + 1;
            ret = 0.0;
            success = None;
            reset_seed = None;
            if !last {
                env.reset(None)?;
            }
        }
    }
    step_writer.finish()?;
    if let Some(w) = episode_writer {
        w.finish()?;
    }
    if let Some(m) = manifest.as_mut() {
        m.sequence[0].status = Status::Complete;
        m.sequence[0].steps_done = steps;
        m.set_artifact("steps/task=00", Status::Complete, Some(steps));
        m.set_artifact("episodes/task=00", Status::Complete, Some(episodes));
        m.status = Status::Complete;
        m.save(&run)?;
    }
    Ok(RolloutSummary {
        out: out.to_path_buf(),
        steps,
        episodes,
        mean_return: (episodes > 0).then(|| returns_sum / episodes as f64),
        steps_per_second: steps as f64 / timer.elapsed().as_secs_f64(),
    })
}

fn run_id(out: &Path) -> String {
    out.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_else(|| "run".into())
}

/// A copy of the current observation in a reused buffer (the env overwrites its own on the next step).
enum ObsBuffer {
    Bytes(Vec<u8>),
    Floats(Vec<f32>),
}

impl Default for ObsBuffer {
    fn default() -> Self {
        ObsBuffer::Bytes(Vec::new())
    }
}

impl ObsBuffer {
    fn copy_from(&mut self, env: &dyn Env) {
        match (env.observation(), &mut *self) {
            (ObsRef::U8(o), ObsBuffer::Bytes(b)) => {
                b.clear();
                b.extend_from_slice(o);
            }
            (ObsRef::F32(o), ObsBuffer::Floats(f)) => {
                f.clear();
                f.extend_from_slice(o);
            }
            (ObsRef::U8(o), _) => *self = ObsBuffer::Bytes(o.to_vec()),
            (ObsRef::F32(o), _) => *self = ObsBuffer::Floats(o.to_vec()),
        }
    }

    fn value(&self) -> Value<'_> {
        match self {
            ObsBuffer::Bytes(b) => Value::Bytes(b),
            ObsBuffer::Floats(f) => Value::Floats(f),
        }
    }
}

fn choose<'a>(env: &dyn Env, actions: &'a Actions, i: usize, rng: &mut SplitMix, buf: &'a mut [f32]) -> Action<'a> {
    match actions {
        Actions::Listed(list) => match &list[i] {
            ListedAction::Discrete(a) => Action::Discrete(*a),
            ListedAction::Continuous(v) => Action::Continuous(v),
        },
        Actions::Random => match env.action_space() {
            Space::Discrete { n } => Action::Discrete((rng.next_u64() % n) as i64),
            Space::Box { low, high, .. } => {
                for (j, a) in buf.iter_mut().enumerate() {
                    let (lo, hi) = (bound(low, j), bound(high, j));
                    *a = lo + (hi - lo) * rng.unit();
                }
                Action::Continuous(buf)
            }
        },
    }
}
