//! Why a classical planner refused a problem or found no path.

use deft_core::embodiment::EmbodimentError;
use deft_core::problem::ProblemError;

/// Which end of a problem an error is about.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Endpoint {
    Start,
    Goal,
}

impl std::fmt::Display for Endpoint {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            Endpoint::Start => "start",
            Endpoint::Goal => "goal",
        })
    }
}

/// Why a planner refused a problem or found no path. Every variant carries the numbers.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ClassicalError {
    #[error("invalid failure: {0}")]
    Embodiment(#[from] EmbodimentError),
    /// Start or goal not finite, outside ξ, or moving a one-sided joint the wrong way: the problem's
    /// own check ([`deft_core::problem::check_endpoints`], [`deft_core::problem::check_directions`]).
    #[error(transparent)]
    Problem(#[from] ProblemError),
    #[error("joint {joint} is locked at {angle}, but start = {start} and goal = {goal}")]
    LockedJointMoves {
        joint: usize,
        angle: f64,
        start: f64,
        goal: f64,
    },
    #[error("{which} is in self-collision: {link_a} and {link_b} overlap by {depth:.4} m")]
    SelfCollision {
        which: Endpoint,
        link_a: String,
        link_b: String,
        depth: f64,
    },
    #[error(
        "{which} is in self-collision: the real surfaces of {link_a} and {link_b} may touch (surface \
         points {depth:.4} m inside their covering radii)"
    )]
    SurfaceContact {
        which: Endpoint,
        link_a: String,
        link_b: String,
        depth: f64,
    },
    #[error(
        "{which} is in collision with the scene: {body} overlaps {obstacle} by {depth:.4} m ({model})"
    )]
    SceneCollision {
        which: Endpoint,
        /// The robot link or attached object (`attached object `part``).
        body: String,
        /// The scene object (`object `table``) or the arm link an attached object touches.
        obstacle: String,
        depth: f64,
        /// What decided it ([`deft_core::robot::CollisionWorld::environment_model`]: `real surface
        /// panda-surface-v2`).
        model: String,
    },
    #[error("{which} is below the floor: {link} reaches {depth:.4} m below it ({model})")]
    BelowFloor {
        which: Endpoint,
        link: String,
        depth: f64,
        /// What decided it, as for [`ClassicalError::SceneCollision`].
        model: String,
    },
    #[error("planner option {name} = {value} is invalid: {reason}")]
    BadOption {
        name: &'static str,
        value: f64,
        reason: &'static str,
    },
    #[error(
        "no path found: {iterations} iterations in {elapsed_s:.3} s (budget {max_iterations} iterations, \
         {max_time_s} s); trees of {start_tree} and {goal_tree} nodes"
    )]
    Exhausted {
        iterations: usize,
        max_iterations: usize,
        elapsed_s: f64,
        max_time_s: f64,
        start_tree: usize,
        goal_tree: usize,
    },
    #[error(
        "goal TCP is {dz:.4} m off the start's plane and {orientation:.4} (Frobenius) off its orientation \
         (tolerances {plane_tol} m, {orientation_tol}): not a straight-line problem"
    )]
    GoalOffConstraint {
        dz: f64,
        orientation: f64,
        plane_tol: f64,
        orientation_tol: f64,
    },
    #[error(
        "IK failed at waypoint {waypoint} of {count}: position error {position_error:.2e} m, orientation \
         error {orientation_error:.2e} rad after {iterations} iterations"
    )]
    IkFailed {
        waypoint: usize,
        count: usize,
        position_error: f64,
        orientation_error: f64,
        iterations: usize,
    },
    #[error(
        "joint {joint} jumps {step:.3} rad between waypoints {waypoint} and {next} (at most {max_step})"
    )]
    Discontinuity {
        waypoint: usize,
        next: usize,
        joint: usize,
        step: f64,
        max_step: f64,
    },
    #[error("the path collides between waypoints {waypoint} and {next}")]
    PathCollision { waypoint: usize, next: usize },
}
