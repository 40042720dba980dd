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
//! Planners return geometric paths (`Vec<Joints>`); timing (minimum jerk, time-optimal retiming) is the
//! trajectory module's job. Every planner refuses invalid input with a [`PlanError`] carrying the numbers.

pub mod cartesian;
pub mod ik;
pub mod rrt_connect;
pub mod shortcut;

pub use cartesian::{CartesianConfig, CartesianPlan};
pub use ik::{IkConfig, IkError, IkSolution};
pub use rrt_connect::{RrtConfig, RrtPlan, RrtStats};
pub use shortcut::ShortcutConfig;

use crate::embodiment::{Embodiment, EmbodimentError};
use crate::problem::{Problem, Task};
use crate::robot::{DOF, Joints, Robot};
pub use crate::robot::{interpolation_steps, lerp};
use crate::trajectory::Trajectory;
use crate::trajectory::timing::{self, TimingError};

/// Which classical planner produced a plan.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Planner {
    RrtConnect,
    Cartesian,
}

impl Planner {
    pub fn name(self) -> &'static str {
        match self {
            Planner::RrtConnect => "rrt_connect",
            Planner::Cartesian => "cartesian",
        }
    }
}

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
            waypoints: 64,
            max_blend: 0.2,
        }
    }
}

/// A baseline plan: the geometric path and its minimum-jerk timing.
#[derive(Debug, Clone, PartialEq)]
pub struct BaselinePlan {
    pub planner: Planner,
    pub path: Vec<Joints>,
    pub trajectory: Trajectory,
}

/// Why the baseline produced no trajectory.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum BaselineError {
    #[error(transparent)]
    Plan(#[from] PlanError),
    #[error("timing: {0}")]
    Timing(#[from] TimingError),
}

/// The classical baseline of EVALUATION.md §6: RRT-Connect for unconstrained problems, the
/// straight-line Cartesian planner for constrained ones, both under ξ, timed with minimum jerk over the
/// problem's `max_duration` (rest to rest, `waypoints` samples). The trajectory is not validated here:
/// the caller runs the validator (a cut corner of the timing may leave the checked path).
pub fn plan_baseline(
    robot: &Robot,
    problem: &Problem,
    config: &BaselineConfig,
) -> Result<BaselinePlan, BaselineError> {
    let e = &problem.embodiment;
    let (planner, path) = match problem.task {
        Task::Unconstrained => (
            Planner::RrtConnect,
            rrt_connect::plan(robot, e, &problem.start, &problem.goal, &config.rrt)?.path,
        ),
        Task::Constrained => {
            let c = CartesianConfig {
                waypoints: config.waypoints.max(2),
                ..config.cartesian
            };
            (
                Planner::Cartesian,
                cartesian::plan(robot, e, &problem.start, &problem.goal, &c)?.path,
            )
        }
    };
    let trajectory = timing::min_jerk_path_with(
        &path,
        problem.max_duration,
        config.waypoints,
        config.max_blend,
    )?;
    Ok(BaselinePlan {
        planner,
        path,
        trajectory,
    })
}

/// Tolerance on start/goal lying inside ξ (the validator's position tolerance).
pub const RANGE_TOL: f64 = 1e-6;

/// The default edge-checking resolution (max-norm, rad): EVALUATION.md §2 checks at most 0.05 rad apart.
pub const DEFAULT_RESOLUTION: f64 = 0.05;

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
pub enum PlanError {
    #[error("invalid failure: {0}")]
    Embodiment(#[from] EmbodimentError),
    #[error("{which}[{joint}] is {value}, not a finite number")]
    NotFinite {
        which: Endpoint,
        joint: usize,
        value: f64,
    },
    #[error("joint {joint} is locked at {angle}, but start = {start} and goal = {goal}")]
    LockedJointMoves {
        joint: usize,
        angle: f64,
        start: f64,
        goal: f64,
    },
    #[error("{which}[{joint}] = {value} is outside the failure's position range [{min}, {max}]")]
    OutsideRange {
        which: Endpoint,
        joint: usize,
        value: f64,
        min: f64,
        max: f64,
    },
    #[error("{which} is in self-collision: {link_a} and {link_b} overlap by {depth:.4} m")]
    SelfCollision {
        which: Endpoint,
        link_a: String,
        link_b: String,
        depth: f64,
    },
    #[error("{which} is below the floor: {link} reaches {depth:.4} m below it")]
    BelowFloor {
        which: Endpoint,
        link: String,
        depth: f64,
    },
    #[error(
        "joint {joint} may only move {direction} (one-sided velocity range), but goal − start = {delta}"
    )]
    WrongDirection {
        joint: usize,
        direction: &'static str,
        delta: f64,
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

/// Direction a joint may move in (from its velocity range): one-sided ranges allow one way only.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Direction {
    Free,
    /// qd_min = 0: the joint may only increase.
    Up,
    /// qd_max = 0: the joint may only decrease.
    Down,
    /// qd_min = qd_max = 0: the joint cannot move.
    Still,
}

/// The direction each joint may move in under ξ.
pub fn directions(e: &Embodiment) -> [Direction; DOF] {
    std::array::from_fn(|j| match (e.qd_min[j] >= 0.0, e.qd_max[j] <= 0.0) {
        (true, true) => Direction::Still,
        (true, false) => Direction::Up,
        (false, true) => Direction::Down,
        (false, false) => Direction::Free,
    })
}

/// Check a problem for the planners: ξ valid, start and goal finite, inside ξ (locked joints at their
/// angle), consistent with one-sided velocity ranges, and collision free (self and floor).
pub fn check_problem(
    robot: &Robot,
    e: &Embodiment,
    start: &Joints,
    goal: &Joints,
) -> Result<(), PlanError> {
    e.validate(&robot.limits)?;
    for (which, q) in [(Endpoint::Start, start), (Endpoint::Goal, goal)] {
        if let Some((joint, &value)) = q.iter().enumerate().find(|(_, v)| !v.is_finite()) {
            return Err(PlanError::NotFinite {
                which,
                joint,
                value,
            });
        }
    }
    for j in 0..DOF {
        if e.is_locked(j) && (start[j] - goal[j]).abs() > RANGE_TOL {
            return Err(PlanError::LockedJointMoves {
                joint: j,
                angle: e.q_min[j],
                start: start[j],
                goal: goal[j],
            });
        }
    }
    for (which, q) in [(Endpoint::Start, start), (Endpoint::Goal, goal)] {
        if let Some((joint, value, min, max)) = e.first_violation(q, RANGE_TOL) {
            return Err(PlanError::OutsideRange {
                which,
                joint,
                value,
                min,
                max,
            });
        }
    }
    let dirs = directions(e);
    for j in 0..DOF {
        let delta = goal[j] - start[j];
        let wrong = match dirs[j] {
            Direction::Free => None,
            Direction::Up => (delta < -RANGE_TOL).then_some("up (qd_min = 0)"),
            Direction::Down => (delta > RANGE_TOL).then_some("down (qd_max = 0)"),
            Direction::Still => {
                (delta.abs() > RANGE_TOL).then_some("not at all (qd_min = qd_max = 0)")
            }
        };
        if let Some(direction) = wrong {
            return Err(PlanError::WrongDirection {
                joint: j,
                direction,
                delta,
            });
        }
    }
    for (which, q) in [(Endpoint::Start, start), (Endpoint::Goal, goal)] {
        check_configuration(robot, which, q)?;
    }
    Ok(())
}

/// Self-collision and floor check of one endpoint, with the contact in the error.
pub fn check_configuration(robot: &Robot, which: Endpoint, q: &Joints) -> Result<(), PlanError> {
    let floor = robot.floor_clearance(q);
    if floor.clearance < 0.0 {
        return Err(PlanError::BelowFloor {
            which,
            link: robot.links[floor.link].name.clone(),
            depth: -floor.clearance,
        });
    }
    if robot.in_self_collision(q)
        && let Some(c) = robot.closest_self_contact(q)
    {
        return Err(PlanError::SelfCollision {
            which,
            link_a: robot.links[c.link_a].name.clone(),
            link_b: robot.links[c.link_b].name.clone(),
            depth: -c.distance,
        });
    }
    Ok(())
}

/// Whether the straight motion a → b is collision free at configurations at most `resolution` apart
/// (max-norm), the end points excluded (the caller knows them to be free). Interior points are visited
/// coarse to fine (midpoint first), so that a collision is usually found after few checks. Allocation
/// free; each point is checked with [`Robot::is_collision_free`].
pub fn segment_interior_free(robot: &Robot, a: &Joints, b: &Joints, resolution: f64) -> bool {
    let steps = interpolation_steps(a, b, resolution);
    if steps < 2 {
        return true;
    }
    // k = (2m + 1) · 2^tz for decreasing tz covers 1..steps exactly once.
    let mut tz = usize::BITS - 1 - (steps - 1).leading_zeros();
    loop {
        let stride = 1usize << tz;
        let mut k = stride;
        while k < steps {
            if !robot.is_collision_free(&lerp(a, b, k as f64 / steps as f64)) {
                return false;
            }
            k += 2 * stride;
        }
        if tz == 0 {
            return true;
        }
        tz -= 1;
    }
}

/// Whether the whole polyline is collision free at `resolution` (every waypoint and every edge).
/// Returns the first colliding edge (waypoint indices) on failure.
pub fn path_collision(robot: &Robot, path: &[Joints], resolution: f64) -> Option<(usize, usize)> {
    if let Some(i) = path.iter().position(|q| !robot.is_collision_free(q)) {
        return Some((i.saturating_sub(1), i));
    }
    path.windows(2)
        .position(|w| !segment_interior_free(robot, &w[0], &w[1], resolution))
        .map(|i| (i, i + 1))
}

pub(crate) fn check_resolution(resolution: f64) -> Result<(), PlanError> {
    if !(resolution > 0.0 && resolution <= DEFAULT_RESOLUTION) {
        return Err(PlanError::BadOption {
            name: "resolution",
            value: resolution,
            reason: "edges are checked at most 0.05 rad apart (EVALUATION.md §2): use (0, 0.05]",
        });
    }
    Ok(())
}

/// Euclidean distance in joint space.
#[inline]
pub fn distance(a: &Joints, b: &Joints) -> f64 {
    a.iter()
        .zip(b)
        .map(|(x, y)| (x - y) * (x - y))
        .sum::<f64>()
        .sqrt()
}

/// Joint-space arc length of a polyline.
pub fn path_length(path: &[Joints]) -> f64 {
    path.windows(2).map(|w| distance(&w[0], &w[1])).sum()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::embodiment::JointFailure;
    use std::f64::consts::PI;

    const READY: Joints = [
        0.0,
        -PI / 4.0,
        0.0,
        -3.0 * PI / 4.0,
        0.0,
        PI / 2.0,
        PI / 4.0,
    ];

    #[test]
    fn segment_interior_visits_every_interior_point_once() {
        // Count the checks through a path that is free: compare with the step count.
        let r = Robot::panda().unwrap();
        let mut b = READY;
        b[0] += 0.05 * 37.0;
        assert_eq!(interpolation_steps(&READY, &b, 0.05), 37);
        assert!(segment_interior_free(&r, &READY, &b, 0.05));
        // And it agrees with the robot's own motion check on colliding and free segments.
        let a = [0.0, 1.0, 0.0, -0.5, 0.0, 1.5, 0.0];
        let c = [0.0, -1.0, 0.0, -0.5, 0.0, 1.5, 0.0];
        for (x, y) in [(a, c), (READY, b), (a, READY)] {
            let ends = r.is_collision_free(&x) && r.is_collision_free(&y);
            assert_eq!(
                ends && segment_interior_free(&r, &x, &y, 0.05),
                r.motion_is_collision_free(&x, &y, 0.05)
            );
        }
    }

    #[test]
    fn problems_are_checked_with_precise_errors() {
        let r = Robot::panda().unwrap();
        let e = Embodiment::from_failures(
            &[
                JointFailure::Locked {
                    joint: 2,
                    angle: 0.0,
                },
                JointFailure::VelocityRange {
                    joint: 0,
                    min: 0.0,
                    max: 1.0,
                },
            ],
            &r.limits,
        )
        .unwrap();
        let mut g = READY;
        g[0] = 0.5;
        assert_eq!(check_problem(&r, &e, &READY, &g), Ok(()));
        let mut moved = g;
        moved[2] = 0.3;
        assert_eq!(
            check_problem(&r, &e, &READY, &moved),
            Err(PlanError::LockedJointMoves {
                joint: 2,
                angle: 0.0,
                start: 0.0,
                goal: 0.3
            })
        );
        let mut out = g;
        out[5] = 3.9;
        assert!(matches!(
            check_problem(&r, &e, &READY, &out),
            Err(PlanError::OutsideRange {
                which: Endpoint::Goal,
                joint: 5,
                value: 3.9,
                ..
            })
        ));
        let err = check_problem(&r, &e, &g, &READY).unwrap_err();
        assert!(
            matches!(
                err,
                PlanError::WrongDirection {
                    joint: 0,
                    delta: -0.5,
                    ..
                }
            ),
            "{err}"
        );
        let folded = [0.0, 0.0, 0.0, -3.0, 0.0, 0.2, 0.0];
        let err = check_problem(&r, &e, &folded, &folded).unwrap_err();
        assert!(
            matches!(err, PlanError::SelfCollision { which: Endpoint::Start, depth, .. } if depth > 0.0),
            "{err}"
        );
        let down = [0.0, 1.76, 0.0, -0.07, 0.0, 1.5, 0.0];
        assert!(matches!(
            check_problem(&r, &e, &READY, &down),
            Err(PlanError::BelowFloor {
                which: Endpoint::Goal,
                ..
            })
        ));
        let mut nan = READY;
        nan[6] = f64::NAN;
        assert!(matches!(
            check_problem(&r, &e, &nan, &g),
            Err(PlanError::NotFinite {
                which: Endpoint::Start,
                joint: 6,
                ..
            })
        ));
        let mut bad = e;
        bad.q_min[1] = 1.0;
        bad.q_max[1] = 0.0;
        assert!(matches!(
            check_problem(&r, &bad, &READY, &g),
            Err(PlanError::Embodiment(_))
        ));
    }

    #[test]
    fn baseline_plans_pass_the_validator_on_easy_problems() {
        use crate::validate::Validator;
        let r = Robot::panda().unwrap();
        let e = Embodiment::nominal(&r.limits);
        let v = Validator::new(&r);
        // Unconstrained: a detour is needed (the straight segment collides).
        let pair = crate::sampling::draw_hard_unconstrained_pair(
            &r,
            &e,
            &mut crate::sampling::rng(4),
            &Default::default(),
        )
        .unwrap();
        let (s, g) = (pair.start, pair.goal);
        let p = Problem::new(s, g, e, Task::Unconstrained, 5.0).unwrap();
        assert!(!r.motion_is_collision_free(&s, &g, 0.05));
        let b = plan_baseline(&r, &p, &BaselineConfig::default()).unwrap();
        assert_eq!(b.planner, Planner::RrtConnect);
        assert!(b.path.len() > 2);
        assert_eq!(b.trajectory.len(), 64);
        let report = v.validate(&p, &b.trajectory);
        assert!(report.valid, "{}", report.summary());
        // Constrained: 20 cm along y at the ready pose's height.
        let t = r.tcp(&READY);
        let q = t.translation.vector;
        let goal = ik::solve_level(
            &r,
            &e,
            [q.x, q.y + 0.2, q.z],
            0.0,
            &READY,
            &IkConfig::default(),
        )
        .unwrap()
        .q;
        let p = Problem::new(READY, goal, e, Task::Constrained, 5.0).unwrap();
        let b = plan_baseline(&r, &p, &BaselineConfig::default()).unwrap();
        assert_eq!(b.planner, Planner::Cartesian);
        let report = v.validate(&p, &b.trajectory);
        assert!(report.valid, "{}", report.summary());
    }

    #[test]
    fn directions_follow_the_velocity_range() {
        let r = Robot::panda().unwrap();
        let mut e = Embodiment::nominal(&r.limits);
        e.qd_min[1] = 0.0;
        e.qd_max[2] = 0.0;
        e.qd_min[3] = 0.0;
        e.qd_max[3] = 0.0;
        let d = directions(&e);
        assert_eq!(
            &d[..4],
            &[
                Direction::Free,
                Direction::Up,
                Direction::Down,
                Direction::Still
            ]
        );
    }
}
