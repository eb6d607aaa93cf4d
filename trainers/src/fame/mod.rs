//! FAME's own learning, beside the fast learners: the meta learner's supervised integration on the meta
//! buffer under KL, Wasserstein or Q-value L2 ([`meta`] for Q-networks, [`meta_policy`] for Gaussian and
//! categorical policies) and the adaptive meta warm-up's decision rules ([`warmup`]). The warm-up's BC
//! terms are in each learner, whose loss they join.

pub mod meta;
pub mod meta_policy;
pub mod warmup;
