//! `deft eval`: the evaluation protocol of EVALUATION.md — failure conditions and start–goal pairs
//! drawn reproducibly (§3, §4), every planner of §6 on every pair, THE validator in both duration
//! regimes (§2), certified constrained pairs, ID/OOD against the training ξ (§5), one JSONL line per
//! trial (`docs/results-format.md`) for the report in `eval/deft_report`.
//!
//! - [`draw`]: conditions, pairs, seeds, shards;
//! - [`presets`]: named failure conditions (the paper's Table II and more);
//! - [`ood`]: the ID/OOD classifier (the same computation as `eval/deft_report/ood.py`);
//! - [`train_xi`]: the training ξ shipped beside the model card, which ID/OOD is fitted on;
//! - [`scene_pairs`]: the scene benchmark's certified start–goal pairs (free, hard, level on the
//!   table top) in those scenes;
//! - [`scenes`]: the scene benchmark's loop (`deft eval scenes`: `deft`, `deft_guided`,
//!   `classical_service`, `deft_cascade` through the facade in each scene);
//! - [`trial`]: the results line and the loader's rules;
//! - [`tasks`]: the Table II tasks `drawer` and `erasing` as sequences with randomised poses
//!   (`deft eval tasks --preset drawer --instances N`), and [`pick_place`] (a part carried around a
//!   wall in a table scene), both on [`task_instance`] (the drawn instance, its error, home);
//! - [`replay`]: recorded trials drawn, planned and judged again, checked against their lines
//!   (`deft eval views`);
//! - [`runner`]: the loop (rayon for the classical planners, one shared engine for DEFT).

pub mod draw;
pub mod ood;
pub mod pick_place;
pub mod presets;
pub mod replay;
pub mod runner;
pub mod scene_pairs;
pub mod scenes;
pub mod surface_audit;
pub mod task_instance;
pub mod tasks;
pub mod train_xi;
pub mod trial;

pub use draw::{Condition, Pair, Shard};
pub use ood::{OodClassifier, OodScore, Thresholds};
pub use presets::Preset;
pub use runner::{ConditionSource, EvalConfig, EvalError, Models, NoProgress, Progress, Summary};
pub use trial::{EvalPlanner, Trial};

/// How failures are drawn (EVALUATION.md §3), for the meta file and the report.
pub fn describe_distribution(d: &crate::sampling::FailureDistribution) -> String {
    format!(
        "k failed joints with P(1) = 0.5, halving for each further k (normalized); joints uniform without \
         replacement; type angle / velocity / both equally likely per condition; angle failure: locked with \
         probability {lock} at an angle uniform in the nominal range, otherwise the range reduced to a width \
         uniform in [{w0}, {w1}] of the nominal width, placed uniformly; velocity failure: the limit scaled by \
         a factor uniform in [{v0}, {v1}], one-sided ([0, v] or [-v, 0], equally likely) with probability \
         {one}, otherwise symmetric",
        lock = d.lock_share,
        w0 = d.width_fraction.0,
        w1 = d.width_fraction.1,
        v0 = d.velocity_fraction.0,
        v1 = d.velocity_fraction.1,
        one = d.one_sided_share,
    )
}
