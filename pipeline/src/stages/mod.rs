//! The stages of a task, each reading and writing a run directory: evaluation of its checkpoints
//! ([`evaluate`]), curation of the meta buffer ([`curate`]) and meta integration ([`integrate`]), which the
//! loop calls at every task and `fame curate` / `fame integrate` / `fame eval` run over a finished run;
//! and what they share: checkpoints as the trainers' plain data ([`checkpoints`]), policies as they play
//! ([`policy`]), the ONNX export ([`export`]) and its evaluation through ONNX Runtime ([`ort_eval`]).

pub mod checkpoints;
pub mod curate;
pub mod evaluate;
pub mod export;
pub mod integrate;
pub mod ort_eval;
pub mod policy;
