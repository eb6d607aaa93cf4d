//! Evaluation of stored checkpoints: runs exported policies through ONNX Runtime on every task of a sequence
//! and turns the `evals` table into continual-RL metrics (average performance, forward transfer, forgetting)
//! with aggregate statistics. It reads what `fame-storage` wrote and steps `fame-envs` environments.
//!
//! Not built yet: this crate is the place for issue 6.
