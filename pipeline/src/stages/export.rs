//! `fame export`: every checkpoint of a run (or of a variant, which holds meta checkpoints only) as an
//! ONNX model, `model.onnx` beside its `model.safetensors`, so that it runs in ONNX Runtime without this
//! project's code (`fame eval`, `onnxruntime` in Python). The graph and the network's own metadata come
//! from the policy (`fame_trainers::Policy::onnx`: the Q-network's Q-values and greedy action, a SAC actor's
//! mean, std and action, a PPO policy's logits, value and greedy action); this job adds where the checkpoint
//! comes from (keys below). `fame export --card` also writes a model card ([`write_model_card`]).

use std::path::{Path, PathBuf};

use fame_storage::{Checkpoint, Checkpoints, Learner, Manifest, RunDir};

use crate::stages::checkpoints::policy_of;
use crate::target::{remove_stale_temporaries, Target};
use crate::stages::checkpoints::StoredFast;
use crate::{PipelineError, Result};

/// The file name of an exported checkpoint, inside the checkpoint's directory.
pub const MODEL_ONNX: &str = "model.onnx";

/// The metadata keys [`export_checkpoint`] adds to the network's own (`fame_trainers::export::METADATA_KEYS`).
pub const RUN_METADATA_KEYS: [&str; 9] = [
    "fame:role",
    "fame:task_position",
    "fame:checkpoint_step",
    "fame:task_name",
    "fame:sequence",
    "fame:run_id",
    "fame:observation_space",
    "fame:action_space",
    CHECKPOINT_DIGEST_KEY,
];

/// The metadata key of the SHA-256 of the `model.safetensors` a model was exported from: `fame eval` refuses
/// a model whose checkpoint's weights are not those ([`check_model`]).
pub const CHECKPOINT_DIGEST_KEY: &str = "fame:checkpoint_sha256";

/// The path of a checkpoint's exported model.
pub fn model_path(ckpt: &Checkpoint) -> PathBuf {
    ckpt.dir.join(MODEL_ONNX)
}

/// The path of a MultiHead checkpoint's model with the head of task index `task` (`crate::methods::multihead`):
/// `model-task=NN.onnx` beside `model.onnx`, which holds the current task's head.
pub fn head_model_path(ckpt: &Checkpoint, task: u16) -> PathBuf {
    ckpt.dir.join(format!("model-task={task:02}.onnx"))
}

/// The role a checkpoint's card names.
pub(crate) fn card_role(ckpt: &Checkpoint) -> Result<Learner> {
    Learner::parse(&ckpt.card.role).ok_or_else(|| {
        PipelineError::Invalid(format!("checkpoint {}: role `{}` is not a learner", ckpt.dir.display(), ckpt.card.role))
    })
}

/// Writes `model.onnx` of one checkpoint of `dir` (the run or a variant; `manifest` is the run's).
pub fn export_checkpoint(dir: &RunDir, manifest: &Manifest, ckpt: &Checkpoint) -> Result<PathBuf> {
    let role = card_role(ckpt)?;
    let policy = policy_of(ckpt.clone())?;
    let metadata: Vec<(String, String)> = RUN_METADATA_KEYS
        .iter()
        .map(|k| k.to_string())
        .zip([
            ckpt.card.role.clone(),
            ckpt.card.task_position.to_string(),
            // An intermediate checkpoint's step within its task; `end` for the one at the task's end.
            ckpt.card.step.map_or("end".into(), |s| s.to_string()),
            ckpt.card.task_name.clone(),
            json(&ckpt.card.sequence),
            manifest.run_id.clone(),
            json(&manifest.spaces.observation),
            json(&manifest.spaces.action),
            fame_storage::digest::checked_sha256(&ckpt.weights_path())?,
        ])
        .collect();
    let path = model_path(ckpt);
    let bad = |detail: String| PipelineError::Invalid(format!("{}: {detail}", path.display()));
    let model = policy.onnx(&metadata).map_err(|e| bad(e.to_string()))?;
    fame_storage::atomic::write_file(&path, &model.to_bytes())?;
    // One more model per task the method keeps a policy for (MultiHead's heads).
    if role == Learner::Fast {
        for (task, head) in run_method(manifest)?.run.policies_by_task(&StoredFast { run: dir, manifest, k: ckpt.card.task_position, step: ckpt.card.step }, policy.as_ref())? {
            let mut meta = metadata.clone();
            meta.push(("fame:head_task_index".into(), task.to_string()));
            let file = head_model_path(ckpt, task);
            let bad = |detail: String| PipelineError::Invalid(format!("{}: {detail}", file.display()));
            fame_storage::atomic::write_file(&file, &head.onnx(&meta).map_err(|e| bad(e.to_string()))?.to_bytes())?;
        }
    }
    Ok(path)
}

/// Refuses the exported model `model` of `ckpt` when it is not the file fame wrote (its directory's ledger)
/// or not made from the checkpoint's weights as they are now (its [`CHECKPOINT_DIGEST_KEY`]: a model copied
/// over another checkpoint's, or weights replaced after the export). Models exported before the key was
/// written are checked against the ledger alone.
pub(crate) fn check_model(ckpt: &Checkpoint, model: &Path, metadata: &std::collections::BTreeMap<String, String>) -> Result<()> {
    fame_storage::digest::check(model)?;
    let Some(exported_from) = metadata.get(CHECKPOINT_DIGEST_KEY) else { return Ok(()) };
    match exported_from_other_weights(&ckpt.weights_path(), exported_from)? {
        Some(detail) => Err(PipelineError::Invalid(format!(
            "{}: {detail}: a model of another checkpoint, or one older than its weights; export it again with `fame export`",
            model.display()
        ))),
        None => Ok(()),
    }
}

/// What is wrong when a model's recorded [`CHECKPOINT_DIGEST_KEY`] (`exported_from`) is not the digest of
/// the weights file `weights` as it is now (None when it is); `fame eval` and `fame verify` both ask.
pub(crate) fn exported_from_other_weights(weights: &Path, exported_from: &str) -> Result<Option<String>> {
    let now = fame_storage::digest::checked_sha256(weights)?;
    Ok((now != exported_from).then(|| format!("exported from other weights (SHA-256 {exported_from}) than {}'s ({now})", weights.display())))
}

/// A value as compact JSON, for the ONNX metadata.
fn json<T: serde::Serialize + ?Sized>(v: &T) -> String {
    serde_json::to_string(v).expect("metadata values serialise")
}

/// The method of the run a manifest describes.
pub(crate) fn run_method(manifest: &Manifest) -> Result<&'static crate::MethodRow> {
    crate::methods::of(&manifest.method).map_err(|e| PipelineError::Invalid(format!("manifest: {e}")))
}

/// The run's manifest (a variant has none of its own: its checkpoints come from the run's sequence).
pub(crate) fn run_manifest(run: &RunDir) -> Result<Manifest> {
    Ok(Manifest::load(run)?)
}

/// `fame export`: writes `model.onnx` for every checkpoint of the run, or of `run.variant(name)`, replacing
/// any earlier export, under the directory's write lock. Every model is written whole under a temporary
/// name (a killed export leaves each checkpoint with its old model or its new one, both made from the same
/// weights); temporaries a killed export left are removed first. Returns the files written, in the order of
/// `Checkpoints::list`.
pub fn export_run(run: &RunDir, variant: Option<&str>) -> Result<Vec<PathBuf>> {
    let manifest = run_manifest(run)?;
    let target = Target::existing(run, variant)?;
    let dir = &target.dir;
    let ckpts = Checkpoints::new(dir).list()?;
    if ckpts.is_empty() {
        return Err(PipelineError::Invalid(format!("{}: no checkpoints to export", dir.checkpoints_dir().display())));
    }
    for c in &ckpts {
        remove_stale_temporaries(&c.dir)?;
    }
    ckpts.iter().map(|c| export_checkpoint(dir, &manifest, c)).collect()
}

/// Exports the checkpoints among `ckpts` that have no `model.onnx` yet; returns the files written.
pub(crate) fn export_missing(dir: &RunDir, manifest: &Manifest, ckpts: &[Checkpoint]) -> Result<Vec<PathBuf>> {
    for c in ckpts {
        remove_stale_temporaries(&c.dir)?;
    }
    ckpts
        .iter()
        .filter(|c| !Path::new(&model_path(c)).exists())
        .map(|c| export_checkpoint(dir, manifest, c))
        .collect()
}

/// The model card's file, in the checkpoints directory.
pub const MODEL_CARD: &str = "README.md";

/// The line that marks a model card fame wrote, after its YAML header (a README.md without it is not replaced).
const CARD_MARK: &str = "<!-- model card written by `fame export --card`; the next one replaces it -->";

/// `fame export --card`: a model card, `checkpoints/README.md` of the run (or of a variant), saying what
/// every exported file is: the checkpoint's role and task, its network, its ONNX input and outputs, its
/// files, and its mean evaluation return on every task from the `evals` table. Written under the
/// directory's write lock; a README.md fame did not write is never replaced.
pub fn write_model_card(run: &RunDir, variant: Option<&str>) -> Result<PathBuf> {
    let manifest = run_manifest(run)?;
    let target = Target::existing(run, variant)?;
    let dir = &target.dir;
    let path = dir.checkpoints_dir().join(MODEL_CARD);
    fame_storage::guard::check_not_link(&path)?;
    // Only a card fame wrote is replaced: any README.md that cannot be read, or lacks the mark, is someone's.
    match std::fs::read(&path) {
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => {}
        Ok(old) if old.windows(CARD_MARK.len()).any(|w| w == CARD_MARK.as_bytes()) => {}
        _ => {
            return Err(fame_storage::StorageError::NotOwned {
                path: path.clone(),
                detail: "a README.md fame did not write (or cannot read); move it away first".into(),
            }
            .into())
        }
    }
    let scores = crate::metrics::eval_means(dir, crate::metrics::Score::Return)?;
    // The YAML header first: the Hugging Face Hub reads a model card's metadata only there.
    let mut s = format!("---\nlibrary_name: onnx\ntags:\n- reinforcement-learning\n- continual-learning\n- fame\n---\n\n{CARD_MARK}\n\n");
    s += &format!(
        "# Checkpoints of the fame run `{}`\n\nThe `{}` method on {} tasks, seed {} ({}). Each checkpoint directory holds \
         `model.safetensors` (the parameters, named as below) and `card.json` (what the network is); `model.onnx` \
         runs the policy in ONNX Runtime with no code of fame's.\n\n",
        manifest.run_id,
        manifest.method,
        manifest.sequence.len(),
        manifest.seed,
        manifest.versions.get("fame").map_or("fame".to_string(), |v| format!("fame {v}"))
    );
    s += "| task | environment |\n| --- | --- |\n";
    for t in &manifest.sequence {
        s += &format!("| {} | `{}` |\n", t.position, t.name);
    }
    for ckpt in Checkpoints::new(dir).list()? {
        let card = &ckpt.card;
        let spec = crate::stages::checkpoints::card_spec(card).map_err(|e| PipelineError::Invalid(format!("checkpoint {}: {e}", ckpt.dir.display())))?;
        let rel = ckpt.dir.strip_prefix(dir.checkpoints_dir()).unwrap_or(&ckpt.dir).display().to_string();
        let when = card.step.map_or("after task".to_string(), |s| format!("{s} steps into task"));
        s += &format!("\n## `{rel}`: the {} learner {when} {} (`{}`)\n\n", card.role, card.task_position, card.task_name);
        s += &format!("- network: `{}`\n", card.network);
        let files: Vec<String> = std::fs::read_dir(&ckpt.dir)
            .into_iter()
            .flatten()
            .flatten()
            .map(|e| e.file_name().to_string_lossy().into_owned())
            .filter(|f| !f.starts_with('.'))
            .collect::<std::collections::BTreeSet<_>>()
            .into_iter()
            .collect();
        s += &format!("- files: {}\n", files.iter().map(|f| format!("`{f}`")).collect::<Vec<_>>().join(", "));
        if files.iter().any(|f| f.starts_with("model-task=")) {
            s += "- `model-task=NN.onnx`: the model that plays task index NN (with that task's own head); `model.onnx` plays the \
                  task it was taken at\n";
        }
        let ((input, what), outputs) = spec.onnx_io();
        s += &format!("- ONNX input `{input}`: {what}\n");
        for (name, what) in outputs {
            s += &format!("- ONNX output `{name}`: {what}\n");
        }
        let row: Vec<String> = manifest
            .sequence
            .iter()
            .map(|t| scores.get(&(card.role.clone(), card.task_position, card.step, t.position)).map_or("-".into(), |v| format!("{v:.2}")))
            .collect();
        s += &format!("- mean evaluation return on tasks 0..{}: {}\n", manifest.sequence.len(), row.join(", "));
    }
    fame_storage::atomic::write_file(&path, s.as_bytes())?;
    Ok(path)
}
