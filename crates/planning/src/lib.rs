//! What a `Plan` request runs, in one place (DESIGN.md §3):
//!
//! - [`Planner`] (`planner.rs`): the facade — DEFT best-of-N through the shared engine, every sample
//!   post-processed and validated, the best one returned, the classical planner as fallback (or alone,
//!   without a model), all by the request's [`PlanOptions`]; [`check_endpoints`] refuses a bad start
//!   or goal first.
//! - Which planner (`kind.rs`): [`PlannerKind`], the request's choice (auto, DEFT, or one classical
//!   planner), and [`PlannedBy`], the planner that answered; both name a classical planner as
//!   [`deft_classical::ClassicalPlanner`].
//! - [`outcome`]: what a request produced ([`PlanOutcome`], every planner run as an [`Attempt`], the
//!   [`Timings`]) and how answers are compared ([`outcome::pick`]).
//! - Errors (`error.rs`): [`PlanError`], this layer's error (mapped to gRPC status in
//!   `service::error`); names that are no planner or strategy are `deft_core::names::NameError`.
//! - [`postprocess`]: a sampled path made an executable trajectory (clamp into ξ, exact endpoints,
//!   one-sided projection, shortcut or refinement, time-optimal retiming).
//! - [`refine`]: constrained waypoints projected onto the task geometry.
//! - [`select`]: THE timing-selection policy — a path timed several ways ([`select::Candidate`]), each
//!   validated, the best kept ([`select::better`]); used by the facade, the evaluation and the
//!   classical baseline.
//! - [`strategy`]: how a `PLANNER_AUTO` request combines the planners ([`Strategy`]: cascade, DEFT
//!   first, best) and when the cascade skips DEFT ([`strategy::unreachable_in_time`]).
//! - [`guide`]: [`guide::WorldGuide`], cost guidance of DEFT's samples away from the collision world.
//! - [`goal`]: a problem whose goal is joints or a TCP pose ([`Goal`], [`GoalProblem`]), resolved into
//!   a [`deft_core::Problem`] (pose goals by multi-seed IK; constrained tasks keep height and orientation).
//! - [`sequence`]: sequences of motions, each segment from where the last ended, at rest, joined into
//!   one trajectory with the boundaries marked; the first failing segment ends it.
//! - [`baseline`]: the EVALUATION.md §6 baseline (the classical planner for the task, minimum-jerk
//!   timing; [`plan_baseline`]), also the training-data generator's planner.

pub mod baseline;
mod error;
pub mod goal;
pub mod guide;
mod kind;
pub mod outcome;
mod planner;
pub mod postprocess;
pub mod refine;
pub mod select;
pub mod sequence;
pub mod strategy;

#[cfg(test)]
mod tests;

pub use baseline::{BaselineConfig, BaselineError, BaselinePlan, plan_baseline};
pub use error::PlanError;
pub use goal::{Goal, GoalProblem, ResolvedGoal};
pub use kind::{PlannedBy, PlannerKind};
pub use outcome::{Attempt, PlanOutcome, Timings};
pub use planner::{CARTESIAN_POSITION_TOLERANCE, PlanOptions, Planner, check_endpoints};
pub use strategy::Strategy;
