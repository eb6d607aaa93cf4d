//! CompoNet (Malagón, Ceberio & Lozano, "Self-Composing Policies for Scalable Continual Reinforcement
//! Learning", ICML 2024), the strongest published method on the Atari mode sequences, for PPO and SAC: a
//! new module per task whose output head attends over the earlier, held modules' outputs and whose input
//! head feeds what it read to its internal policy ([`fame_trainers::componet`] has the module; PPO: each
//! module with its own encoder and critic, over the modules' probabilities; SAC: the actor's modules over
//! their means, the critics and temperature fresh per task as every method's). Task position k trains a
//! CompoNet of k + 1 modules, its last one fresh, with a fresh optimiser, as every method here.
//!
//! Checkpoints and per-task policies are ProgressiveNet's (`super::progressivenet`): a fast checkpoint is
//! the whole network (`columns` and `composition = componet` in its card), the policy of task index i at
//! checkpoint k is the network of modules `0..=p`, p the last position <= k that trained i, exactly the
//! network at the end of position p. Parameters and compute grow with every task, as the paper states.

use fame_trainers::columns::Composition;

use super::progressivenet::ColumnPerTask;

pub(crate) const COMPONET: ColumnPerTask = ColumnPerTask { method: "componet", composition: Composition::CompoNet };
