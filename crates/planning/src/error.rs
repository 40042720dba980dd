//! The planning layer's errors: [`PlanError`] (mapped to gRPC status in `service::error`), the
//! classical planners' input errors as the caller's ([`input_error`]).

use deft_classical::{ClassicalError, Endpoint};
use deft_diffusion::EngineError;

/// Transport-neutral planning errors (mapped to gRPC status in `service::error`).
#[derive(Debug, Clone, thiserror::Error)]
pub enum PlanError {
    #[error(transparent)]
    Engine(#[from] EngineError),
    #[error("{field}: {reason}")]
    Invalid { field: String, reason: String },
    #[error("{0}")]
    Unavailable(String),
    #[error("internal error: {0}")]
    Internal(String),
}

/// The planners' input errors (a start in collision, say) are the caller's: (field, reason).
pub(crate) fn input_error(err: &ClassicalError) -> Option<(String, String)> {
    use ClassicalError as E;
    let endpoint = |w: &Endpoint| format!("{w}");
    match err {
        E::SelfCollision { which, .. }
        | E::SurfaceContact { which, .. }
        | E::BelowFloor { which, .. }
        | E::SceneCollision { which, .. } => Some((endpoint(which), err.to_string())),
        E::Problem(e) => Some((e.field(), err.to_string())),
        E::LockedJointMoves { joint, .. } => Some((format!("goal[{joint}]"), err.to_string())),
        E::Embodiment(e) => Some((e.field(), err.to_string())),
        _ => None,
    }
}
