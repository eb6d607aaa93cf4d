//! Fast and meta learners of fame: the networks, DQN / SAC / PPO, meta integration under KL, Wasserstein or
//! Q-value L2, adaptive warm-up selection and BC regularisation. It sits between the environments
//! (`fame-envs`), whose observations it learns from, and the pipeline, which stores what it produces.
//!
//! Not built yet: this crate is the place for issue 4 (fast learners) and the learning half of issue 5.
