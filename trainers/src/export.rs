//! What every ONNX export of a policy shares, so that a checkpoint runs in ONNX Runtime (`ort` in the
//! evaluators, `onnxruntime` in Python) without this project's code or candle: the names of the graph's
//! input and outputs, the metadata keys, and the error. Each network's graph is written beside the network
//! ([`crate::dqn::onnx::qnet_onnx`], [`crate::sac::sac_actor_onnx`], [`crate::ppo::ppo_policy_onnx`]), and
//! [`crate::Policy::onnx`] gives any policy's.
//!
//! Every graph takes the observation exactly as the environment gives it, so a reader needs no
//! preprocessing of its own; the initializers carry the parameter names of the checkpoint's safetensors;
//! metadata (`metadata_props`, ONNX Runtime's `custom_metadata_map`) describes the learner, the network, the
//! observation and the outputs (keys in [`METADATA_KEYS`]), so that a reader can check what it loaded; the
//! caller adds its own pairs (task, run, step...).

use fame_onnx::OnnxError;

/// Name of the graph input: `uint8 [batch, H, W, C]`.
pub const OBSERVATION: &str = "observation";
/// Name of the Q-value output: `float [batch, actions]`.
pub const Q_VALUES: &str = "q_values";
/// Name of the greedy-action output: `int64 [batch]`.
pub const GREEDY_ACTION: &str = "greedy_action";
/// Name of the symbolic batch dimension.
pub const BATCH: &str = "batch";

/// The metadata keys every policy export writes first, in order.
pub const METADATA_KEYS: [&str; 7] = [
    "fame:learner",
    "fame:network",
    "fame:input",
    "fame:observation_shape",
    "fame:observation_dtype",
    "fame:actions",
    "fame:outputs",
];

/// Why an export failed.
#[derive(Debug)]
pub enum ExportError {
    /// Reading the parameters out of candle failed.
    Candle(candle_core::Error),
    /// The ONNX description was inconsistent (a parameter of the wrong length).
    Onnx(OnnxError),
    /// A metadata key was given twice, or clashes with one of [`METADATA_KEYS`]: ONNX readers keep only
    /// one value per key, so the file would say something the caller did not mean.
    DuplicateMetadataKey(String),
}

impl std::fmt::Display for ExportError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            ExportError::Candle(e) => write!(f, "ONNX export: reading the network's parameters: {e}"),
            ExportError::Onnx(e) => write!(f, "ONNX export: {e}"),
            ExportError::DuplicateMetadataKey(k) => {
                write!(f, "ONNX export: metadata key `{k}` given twice (the export writes {METADATA_KEYS:?} itself)")
            }
        }
    }
}

impl std::error::Error for ExportError {
    fn source(&self) -> Option<&(dyn std::error::Error + 'static)> {
        match self {
            ExportError::Candle(e) => Some(e),
            ExportError::Onnx(e) => Some(e),
            ExportError::DuplicateMetadataKey(_) => None,
        }
    }
}

impl From<candle_core::Error> for ExportError {
    fn from(e: candle_core::Error) -> Self {
        ExportError::Candle(e)
    }
}

impl From<OnnxError> for ExportError {
    fn from(e: OnnxError) -> Self {
        ExportError::Onnx(e)
    }
}

/// The learner's own metadata followed by the caller's pairs; a key given twice is refused (ONNX readers
/// keep one value per key).
pub(crate) fn merged(mut pairs: Vec<(String, String)>, extra: &[(String, String)]) -> Result<Vec<(String, String)>, ExportError> {
    for (k, v) in extra {
        if pairs.iter().any(|(have, _)| have == k) {
            return Err(ExportError::DuplicateMetadataKey(k.clone()));
        }
        pairs.push((k.clone(), v.clone()));
    }
    Ok(pairs)
}

/// Names of the SAC actor graph's outputs: the pre-tanh Gaussian (what FAME-WD compares) and the
/// deterministic action `tanh(mean)`.
pub const SAC_MEAN: &str = "mean";
pub const SAC_STD: &str = "std";
pub const SAC_ACTION: &str = "action";

/// Names of the PPO policy graph's outputs (and [`GREEDY_ACTION`]).
pub const PPO_LOGITS: &str = "logits";
pub const PPO_VALUE: &str = "value";

