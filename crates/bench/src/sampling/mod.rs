//! Seeded draws of failure conditions and start–goal pairs (EVALUATION.md §3, §4).
//!
//! Everything is driven by a `u64` seed per sample ([`derive_seed`] from a global seed, a stream and an
//! index; [`rng`] turns it into a ChaCha8 generator), so that any one sample can be regenerated alone.
//!
//! The parts: [`seeds`] (per-sample seeds), [`failures`] (§3), [`pairs`] (§4), [`scene_families`]
//! (seeded procedural scenes — table, shelf, bins, cage, wall — as `deft.v1.Scene` JSON, drawn by the
//! scene benchmark and by `deft gen-data --scenes`). The training tightening
//! of ξ to a trajectory is the data generator's (`deft_bench::data::tighten`): sampling sits below `data`.

pub mod failures;
pub mod pairs;
pub mod scene_families;

pub use deft_core::seed::{derive_seed, rng};
pub use failures::{
    FailureCondition, FailureDistribution, FailureType, k_probabilities, sample_failure, sample_k,
};
pub use pairs::{
    ConstrainedPair, PairConfig, PairError, StartGoal, direction_consistent, draw_configuration,
    draw_constrained_pair, draw_hard_unconstrained_pair, draw_unconstrained_pair, orient_pair,
    uniform_configuration,
};
