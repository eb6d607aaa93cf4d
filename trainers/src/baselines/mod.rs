//! The learners of the paper's baselines that are not DQN, SAC or PPO as they stand: PT-DQN's permanent
//! and transient Q-networks ([`ptdqn`], over DQN) and PackNet's owned, pruned and held weights
//! ([`packnet`], over any of the three). The other baselines are methods over the plain learners (the
//! pipeline's `methods`); ProgressiveNet's and CompoNet's columns are networks of PPO and SAC.

pub mod packnet;
pub mod ptdqn;
