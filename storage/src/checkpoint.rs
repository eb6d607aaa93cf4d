//! The checkpoint store: `checkpoints/<role>/task=NN/` holds `model.safetensors` (the weights, with the card
//! also in its metadata so a lone file describes itself) and `card.json`; an intermediate checkpoint taken
//! within the task (`eval.checkpoint_every`) lies in `task=NN/step=SSSSSSS/` the same way. A checkpoint
//! directory is written under a temporary name and renamed when complete.

use std::collections::HashMap;
use std::fs;
use std::path::{Path, PathBuf};

use safetensors::tensor::{Dtype as SafeDtype, SafeTensors, TensorView};
use serde::{Deserialize, Serialize};

use crate::atomic;
use crate::error::{IoContext, Result, StorageError};
use crate::layout::{is_temporary, partition_value, RunDir};
use crate::rows::Learner;

pub const WEIGHTS: &str = "model.safetensors";
pub const CARD: &str = "card.json";
const CARD_KEY: &str = "fame:card";

/// What a checkpoint is: enough to rebuild the network and place it in the run.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct CheckpointCard {
    /// `dqn`, `sac` or `ppo`.
    pub learner: String,
    /// `fast` or `meta`.
    pub role: String,
    /// The network's specification (layers, sizes), as the trainer describes it.
    pub network: serde_json::Value,
    /// Taken in this task position: at its end, or after `step` of its steps.
    pub task_position: u16,
    /// An intermediate checkpoint: the task's steps (warm-up included) taken when it was stored. Absent
    /// for the checkpoint at the task's end.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub step: Option<u64>,
    pub task_name: String,
    /// The run's sequence of environment ids.
    pub sequence: Vec<String>,
    pub config_hash: String,
    pub created: String,
}

/// Element type of a stored tensor.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum TensorDtype {
    F32,
    F64,
    I64,
    U8,
}

impl TensorDtype {
    fn to_safe(self) -> SafeDtype {
        match self {
            TensorDtype::F32 => SafeDtype::F32,
            TensorDtype::F64 => SafeDtype::F64,
            TensorDtype::I64 => SafeDtype::I64,
            TensorDtype::U8 => SafeDtype::U8,
        }
    }

    fn from_safe(d: SafeDtype) -> Option<Self> {
        Some(match d {
            SafeDtype::F32 => TensorDtype::F32,
            SafeDtype::F64 => TensorDtype::F64,
            SafeDtype::I64 => TensorDtype::I64,
            SafeDtype::U8 => TensorDtype::U8,
            _ => return None,
        })
    }
}

/// A named tensor as little-endian bytes.
#[derive(Clone, Debug, PartialEq)]
pub struct Tensor {
    pub name: String,
    pub dtype: TensorDtype,
    pub shape: Vec<usize>,
    pub data: Vec<u8>,
}

impl Tensor {
    pub fn f32(name: &str, shape: &[usize], values: &[f32]) -> Tensor {
        let data = values.iter().flat_map(|v| v.to_le_bytes()).collect();
        Tensor { name: name.into(), dtype: TensorDtype::F32, shape: shape.to_vec(), data }
    }

    /// The values of an f32 tensor.
    pub fn to_f32(&self) -> Option<Vec<f32>> {
        (self.dtype == TensorDtype::F32)
            .then(|| self.data.chunks_exact(4).map(|b| f32::from_le_bytes(b.try_into().unwrap())).collect())
    }
}

/// A stored checkpoint: where it is and what it is.
#[derive(Clone, Debug, PartialEq)]
pub struct Checkpoint {
    pub dir: PathBuf,
    pub card: CheckpointCard,
}

impl Checkpoint {
    pub fn weights_path(&self) -> PathBuf {
        self.dir.join(WEIGHTS)
    }

    /// Loads the tensors.
    pub fn load(&self) -> Result<Vec<Tensor>> {
        read_weights(&self.weights_path())
    }
}

/// The tensors of a `model.safetensors` file, checked against its ledger (`crate::digest`).
pub fn read_weights(path: &Path) -> Result<Vec<Tensor>> {
    let bytes = crate::digest::read_checked(path)?;
    let bad = |detail: String| StorageError::Checkpoint { path: path.to_path_buf(), detail };
    let st = SafeTensors::deserialize(&bytes).map_err(|e| bad(format!("not a safetensors file: {e}")))?;
    let mut out: Vec<Tensor> = st
        .iter()
        .map(|(name, view)| {
            let dtype =
                TensorDtype::from_safe(view.dtype()).ok_or_else(|| bad(format!("tensor `{name}`: dtype {:?} not supported", view.dtype())))?;
            Ok(Tensor { name: name.to_string(), dtype, shape: view.shape().to_vec(), data: view.data().to_vec() })
        })
        .collect::<Result<_>>()?;
    out.sort_by(|a, b| a.name.cmp(&b.name));
    Ok(out)
}

/// The checkpoints of a run (or of a variant).
pub struct Checkpoints {
    root: PathBuf,
}

impl Checkpoints {
    pub fn new(run: &RunDir) -> Self {
        Checkpoints { root: run.checkpoints_dir() }
    }

    /// The directory of the checkpoint at the end of a task position.
    pub fn dir(&self, role: Learner, task_position: u16) -> PathBuf {
        self.root.join(role.as_str()).join(format!("task={task_position:02}"))
    }

    /// The directory of a checkpoint: at the task's end (`step` None) or an intermediate one.
    pub fn dir_at(&self, role: Learner, task_position: u16, step: Option<u64>) -> PathBuf {
        let dir = self.dir(role, task_position);
        match step {
            Some(s) => dir.join(format!("step={s:07}")),
            None => dir,
        }
    }

    /// Stores a checkpoint, replacing one of the same role, task and step only once the new one is
    /// complete. The intermediate checkpoints inside a task's directory stay through the replacement of
    /// the task's own: the new directory holds hard links to their files before it takes the old one's
    /// place, so a reader (or a kill) sees the old directory or the new one, both with them.
    pub fn save(&self, card: &CheckpointCard, tensors: &[Tensor]) -> Result<Checkpoint> {
        let role = Learner::parse(&card.role).ok_or_else(|| StorageError::Checkpoint {
            path: self.root.clone(),
            detail: format!("role `{}` is not one of fast, meta, fresh, random", card.role),
        })?;
        let dir = self.dir_at(role, card.task_position, card.step);
        let parent = dir.parent().expect("has a role directory");
        fs::create_dir_all(parent).at(parent)?;
        // What an interrupted save left is put right first (a parked old directory back in place).
        let tmp = atomic::fresh_staging(&dir)?;

        let card_json = serde_json::to_string_pretty(card).expect("a card serialises");
        let views = tensors
            .iter()
            .map(|t| {
                TensorView::new(t.dtype.to_safe(), t.shape.clone(), &t.data)
                    .map(|v| (t.name.clone(), v))
                    .map_err(|e| StorageError::Checkpoint { path: tmp.join(WEIGHTS), detail: format!("tensor `{}`: {e}", t.name) })
            })
            .collect::<Result<Vec<_>>>()?;
        let bytes = safetensors::serialize(views, Some(HashMap::from([(CARD_KEY.to_string(), card_json.clone())])))
            .map_err(|e| StorageError::Checkpoint { path: tmp.join(WEIGHTS), detail: e.to_string() })?;
        atomic::write_file(&tmp.join(WEIGHTS), &bytes)?;
        atomic::write_file(&tmp.join(CARD), card_json.as_bytes())?;
        if card.step.is_none() {
            link_steps(&dir, &tmp)?;
        }

        atomic::replace_dir(&tmp, &dir)?;
        Ok(Checkpoint { dir, card: card.clone() })
    }

    /// One checkpoint at a task's end, if stored.
    pub fn get(&self, role: Learner, task_position: u16) -> Result<Option<Checkpoint>> {
        self.get_at(role, task_position, None)
    }

    /// One checkpoint (at the task's end, or the intermediate one at `step`), if stored.
    pub fn get_at(&self, role: Learner, task_position: u16, step: Option<u64>) -> Result<Option<Checkpoint>> {
        let dir = self.dir_at(role, task_position, step);
        if !dir.join(CARD).exists() {
            return Ok(None);
        }
        Ok(Some(Checkpoint { card: read_card(&dir, role, task_position, step)?, dir }))
    }

    /// Every complete checkpoint, ordered by role, task position and step (a task's intermediate
    /// checkpoints before the one at its end).
    pub fn list(&self) -> Result<Vec<Checkpoint>> {
        let mut out = Vec::new();
        if !self.root.exists() {
            return Ok(out);
        }
        for role in Learner::ALL {
            let role_dir = self.root.join(role.as_str());
            if !role_dir.exists() {
                continue;
            }
            let mut found = Vec::new();
            for entry in fs::read_dir(&role_dir).at(&role_dir)? {
                let entry = entry.at(&role_dir)?;
                let name = entry.file_name().to_string_lossy().into_owned();
                if is_temporary(&name) || name.starts_with('.') {
                    continue;
                }
                if let Some(position) = partition_value(&name, "task") {
                    found.push((position, entry.path()));
                }
            }
            found.sort();
            for (position, dir) in found {
                for (step, dir) in steps_in(&dir)? {
                    out.push(Checkpoint { card: read_card(&dir, *role, position, Some(step))?, dir });
                }
                // A task's directory may hold only intermediate checkpoints while the task runs.
                if dir.join(CARD).exists() {
                    out.push(Checkpoint { card: read_card(&dir, *role, position, None)?, dir });
                }
            }
        }
        Ok(out)
    }
}

/// The complete intermediate checkpoints in a task's directory, by step.
fn steps_in(dir: &Path) -> Result<Vec<(u64, PathBuf)>> {
    let mut out = Vec::new();
    for entry in fs::read_dir(dir).at(dir)? {
        let entry = entry.at(dir)?;
        let name = entry.file_name().to_string_lossy().into_owned();
        if is_temporary(&name) || name.starts_with('.') {
            continue;
        }
        if let Some(step) = name.strip_prefix("step=").and_then(|s| s.parse::<u64>().ok()) {
            if entry.path().join(CARD).exists() {
                out.push((step, entry.path()));
            }
        }
    }
    out.sort();
    Ok(out)
}

/// Hard-links the files of every intermediate checkpoint in `dir` (if it exists) into `into`, the new
/// directory that replaces it. A link is a name, not a copy: the weights are not duplicated.
fn link_steps(dir: &Path, into: &Path) -> Result<()> {
    if !dir.exists() {
        return Ok(());
    }
    for (_, step_dir) in steps_in(dir)? {
        let to = into.join(step_dir.file_name().expect("a step directory has a name"));
        fs::create_dir(&to).at(&to)?;
        for entry in fs::read_dir(&step_dir).at(&step_dir)? {
            let from = entry.at(&step_dir)?.path();
            if from.is_file() {
                let target = to.join(from.file_name().expect("a file has a name"));
                fs::hard_link(&from, &target).or_else(|_| fs::copy(&from, &target).map(|_| ())).at(&target)?;
            }
        }
    }
    Ok(())
}

/// Reads a checkpoint's card and checks it against its directory (`<role>/task=NN[/step=SSSSSSS]`): a card
/// that says it is another checkpoint would make export and evaluation act on the wrong weights.
fn read_card(dir: &Path, role: Learner, task_position: u16, step: Option<u64>) -> Result<CheckpointCard> {
    let path = dir.join(CARD);
    let text = String::from_utf8(crate::digest::read_checked(&path)?)
        .map_err(|e| StorageError::Checkpoint { path: path.clone(), detail: format!("card.json is not UTF-8: {e}") })?;
    let card: CheckpointCard =
        serde_json::from_str(&text).map_err(|e| StorageError::Checkpoint { path: path.clone(), detail: format!("card.json: {e}") })?;
    if card.role != role.as_str() || card.task_position != task_position || card.step != step {
        let at = |step: Option<u64>| step.map_or(String::new(), |s| format!(" step {s}"));
        return Err(StorageError::Checkpoint {
            path,
            detail: format!(
                "the card says role `{}` task {}{}, but it lies in {}/task={task_position:02}{}: a checkpoint directory holds its own card",
                card.role,
                card.task_position,
                at(card.step),
                role.as_str(),
                step.map_or(String::new(), |s| format!("/step={s:07}"))
            ),
        });
    }
    Ok(card)
}
