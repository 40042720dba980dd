//! What a `Plan` request runs, in one place (DESIGN.md §3): the facade [`Planner`] (DEFT best-of-N
//! through the shared engine, classical fallback), the post-processing of a sampled path
//! ([`postprocess`]), the refinement of constrained waypoints ([`refine`]).

mod planner;
pub mod postprocess;
pub mod refine;

pub use planner::{
    PlanError, PlanOptions, PlanOutcome, Planner, PlannerChoice, Timings, classical_for,
    planner_name,
};
