//! Classical planners under a failure ξ: the training-data generator, the evaluation baseline and the
//! service's fallback (DESIGN.md §1, EVALUATION.md §6).
//!
//! - [`rrt_connect`]: RRT-Connect in joint space inside ξ's position ranges (locked joints held, one-sided
//!   velocity ranges respected by monotone extension), edges checked at ≤ 0.05 rad, with a deterministic
//!   [`shortcut`] smoother. Unconstrained motion.
//! - [`cartesian`]: the straight-line Cartesian planner: TCP poses along the start–goal segment at the
//!   start's height and orientation, each solved by damped-least-squares IK inside ξ with a null-space
//!   pull toward the straight joint-space line. Constrained motion.
//! - [`ik`]: the damped-least-squares IK both of them and the start–goal draws use (level poses,
//!   projection of a configuration onto a level pose at its height).
//!
//! - [`pose_goal`]: a TCP pose goal solved into a joint goal by multi-seed IK under ξ, collision free,
//!   the fastest solution (velocity-limited time from the start) chosen.
//!
//! - [`ClassicalPlanner`] (`kind.rs`): which of the two, and the one a task gets.
//!
//! The EVALUATION.md §6 baseline (planner + minimum-jerk timing) is `deft_planning::baseline`: it
//! times and selects, which is the planning layer's job, so this module depends on nothing above it.
//!
//! Planners return geometric paths (`Vec<Joints>`); timing (minimum jerk, time-optimal retiming) is the
//! trajectory module's job, chosen in [`deft_planning::select`]. Every planner refuses invalid input
//! with a [`ClassicalError`] carrying the numbers. The shared checks (a problem's endpoints, segment
//! and path collisions) are in `check.rs`, path geometry in `path.rs`, the error in `error.rs`.

pub mod cartesian;
mod check;
mod error;
pub mod ik;
mod kind;
mod path;
pub mod pose_goal;
pub mod rrt_connect;
pub mod shortcut;

pub use cartesian::{CartesianConfig, CartesianPlan};
pub(crate) use check::check_resolution;
pub use check::{
    DEFAULT_RESOLUTION, Direction, RANGE_TOL, check_configuration, check_problem, directions,
    path_collision, segment_interior_free,
};
pub use error::{ClassicalError, Endpoint};
pub use ik::{IkConfig, IkError, IkSolution};
pub use kind::ClassicalPlanner;
pub use path::{distance, path_length};
pub use pose_goal::{
    PoseGoal, PoseGoalConfig, PoseGoalError, PoseGoalSolution, solve_pose_goal, solve_pose_goal_all,
};
pub use rrt_connect::{RrtConfig, RrtPlan, RrtStats};
pub use shortcut::ShortcutConfig;

pub use deft_core::robot::{interpolation_steps, lerp};
