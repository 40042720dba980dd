//! The classical baseline of EVALUATION.md §6 (also the training-data generator's planner): the
//! classical planner for the task under ξ, its path timed with minimum jerk over the problem's
//! `max_duration` through the one timing policy ([`super::select`]). It lives here, above
//! `classical`, because it times and selects: `classical` only plans paths.

use super::select::{self, Candidate};
use deft_classical::cartesian::{self, CartesianConfig};
use deft_classical::rrt_connect::{self, RrtConfig};
use deft_classical::{ClassicalError, ClassicalPlanner};
use deft_core::problem::Problem;
use deft_core::robot::{CollisionWorld, Joints};
use deft_core::trajectory::Trajectory;
use deft_core::trajectory::timing::TimingError;

/// Options of [`plan_baseline`].
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct BaselineConfig {
    pub rrt: RrtConfig,
    pub cartesian: CartesianConfig,
    /// Waypoints of the timed trajectory.
    pub waypoints: usize,
    /// Largest corner blend of the minimum-jerk timing, rad.
    pub max_blend: f64,
}

impl Default for BaselineConfig {
    fn default() -> Self {
        BaselineConfig {
            rrt: RrtConfig::default(),
            cartesian: CartesianConfig::default(),
            waypoints: select::WAYPOINTS,
            max_blend: select::MAX_BLEND,
        }
    }
}

/// A baseline plan: the geometric path and its minimum-jerk timing.
#[derive(Debug, Clone, PartialEq)]
pub struct BaselinePlan {
    pub planner: ClassicalPlanner,
    pub path: Vec<Joints>,
    pub trajectory: Trajectory,
}

/// Why the baseline produced no trajectory.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum BaselineError {
    #[error(transparent)]
    Plan(#[from] ClassicalError),
    #[error("timing: {0}")]
    Timing(#[from] TimingError),
}

/// The classical baseline of EVALUATION.md §6: RRT-Connect for unconstrained problems, the
/// straight-line Cartesian planner for constrained ones, both under ξ, timed with minimum jerk over the
/// problem's `max_duration` (rest to rest, `waypoints` samples). The trajectory is not validated here:
/// the caller runs the validator (a cut corner of the timing may leave the checked path).
///
/// ```
/// use deft_classical::ClassicalPlanner;
/// use deft_planning::{BaselineConfig, plan_baseline};
/// use deft_core::{Embodiment, Problem, Robot, Task};
/// let robot = Robot::panda().unwrap();
/// let xi = Embodiment::nominal(&robot.limits);
/// let start = deft_core::robot::READY;
/// let mut goal = start;
/// goal[0] = 1.0;
/// let problem = Problem::new(start, goal, xi, Task::Unconstrained, 5.0).unwrap();
/// let plan = plan_baseline(&robot, &problem, &BaselineConfig::default()).unwrap();
/// assert_eq!(plan.planner, ClassicalPlanner::RrtConnect);
/// assert_eq!(plan.path, vec![start, goal]); // the straight segment is free
/// assert_eq!(plan.trajectory.len(), 64);
/// assert_eq!(plan.trajectory.duration(), 5.0);
/// ```
pub fn plan_baseline<'r>(
    world: impl Into<CollisionWorld<'r>>,
    problem: &Problem,
    config: &BaselineConfig,
) -> Result<BaselinePlan, BaselineError> {
    let world = world.into();
    let e = &problem.embodiment;
    let planner = ClassicalPlanner::for_task(problem.task);
    let path = match planner {
        ClassicalPlanner::RrtConnect => {
            rrt_connect::plan(&world, e, &problem.start, &problem.goal, &config.rrt)?.path
        }
        ClassicalPlanner::Cartesian => {
            let c = CartesianConfig {
                waypoints: config.waypoints.max(2),
                ..config.cartesian
            };
            cartesian::plan(&world, e, &problem.start, &problem.goal, &c)?.path
        }
    };
    let trajectory = Candidate::MinJerk {
        duration: problem.max_duration,
        waypoints: config.waypoints,
        max_blend: config.max_blend,
    }
    .time(&world, problem, &path)?;
    Ok(BaselinePlan {
        planner,
        path,
        trajectory,
    })
}
