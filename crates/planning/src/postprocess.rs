//! Post-processing of one sampled path into an executable trajectory (DESIGN.md §3.4, §6):
//! endpoints exact and positions inside ξ (by construction), one-sided joints made monotone,
//! constrained waypoints optionally refined onto the task geometry, then jerk-limited time-optimal
//! retiming within `max_duration` under the problem's scaling factors (no hidden slack: a cell that
//! wants a margin sets `max_velocity_scaling_factor` and friends).

use super::refine::{RefineOptions, refine_constrained};
use deft_core::problem::{Problem, Task};
use deft_core::robot::{CollisionWorld, Joints};
use deft_core::trajectory::Trajectory;
use deft_core::trajectory::timing::{self, JointLimits, RetimeOptions, TimingError};

/// Blend caps (rad) tried in turn when the time-optimal timing's corner blends collide.
const TIGHTER_BLENDS: [f64; 3] = [0.1, 0.03, 0.0];

/// Whether the trajectory's waypoints and the motions between them are free in `world` (self, floor,
/// scene), checked as the validator does (at most 0.05 rad apart).
fn trajectory_is_collision_free(world: &CollisionWorld, t: &Trajectory) -> bool {
    world
        .path_collision(&t.positions, deft_classical::DEFAULT_RESOLUTION)
        .is_none()
}

/// Post-processing choices.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PostOptions {
    /// Project constrained waypoints onto the plane, the line and the start orientation.
    pub refine: bool,
    /// Waypoints of the output (default: as many as the input).
    pub n_points: Option<usize>,
    /// Unconstrained tasks: replace stretches of the sampled path by collision-checked straight
    /// segments (the classical planners' deterministic shortcut smoother) before retiming. Sampled
    /// paths wiggle from waypoint to waypoint, and a time-optimal timing of a wiggly path is slow.
    pub shortcut: bool,
}

impl Default for PostOptions {
    fn default() -> Self {
        PostOptions {
            refine: true,
            n_points: None,
            shortcut: true,
        }
    }
}

/// Make `positions` an executable trajectory for `problem`. Fails when the path cannot be timed
/// within `max_duration` (or is malformed).
///
/// # Examples
///
/// ```
/// use deft_planning::postprocess::{PostOptions, postprocess};
/// use deft_core::validate::Validator;
/// use deft_core::{Problem, Robot, Task};
/// let robot = Robot::panda().unwrap();
/// let start = deft_core::robot::READY;
/// let goal = [0.8, -0.5, 0.2, -2.0, 0.1, 1.8, 0.5];
/// let problem = Problem::nominal(&robot, start, goal, Task::Unconstrained, 5.0).unwrap();
/// // A sampled path: 32 waypoints, bowed a little off the straight line.
/// let path: Vec<_> = (0..32)
///     .map(|k| {
///         let s = k as f64 / 31.0;
///         let mut q = deft_core::robot::lerp(&start, &goal, s);
///         q[1] += 0.02 * (std::f64::consts::PI * s).sin();
///         q
///     })
///     .collect();
/// let t = postprocess(&robot, &problem, &path, &PostOptions::default()).unwrap();
/// assert_eq!((t.positions[0], *t.positions.last().unwrap()), (start, goal));
/// assert!(t.duration() <= 5.0);
/// assert!(Validator::new(&robot).validate(&problem, &t).valid);
/// ```
pub fn postprocess<'r>(
    world: impl Into<CollisionWorld<'r>>,
    problem: &Problem,
    positions: &[Joints],
    opts: &PostOptions,
) -> Result<Trajectory, TimingError> {
    let world = world.into();
    // Output waypoints: at least as many as the input (before the shortcut thins the path).
    let n = opts.n_points.unwrap_or(positions.len());
    let path = prepare_path(&world, problem, positions, opts);
    time_path(&world, problem, &path, n)
}

/// The geometric half of [`postprocess`]: clamped into ξ, exact endpoints, one-sided joints monotone,
/// shortcut (unconstrained) or refinement (constrained) as `opts` say.
pub fn prepare_path(
    world: &CollisionWorld<'_>,
    problem: &Problem,
    positions: &[Joints],
    opts: &PostOptions,
) -> Vec<Joints> {
    let robot = world.robot();
    let e = &problem.embodiment;
    let mut path: Vec<Joints> = positions.iter().map(|q| e.clamp(q)).collect();
    if let Some(first) = path.first_mut() {
        *first = problem.start;
    }
    if let Some(last) = path.last_mut() {
        *last = problem.goal;
    }
    timing::project_one_sided(&mut path, e);
    if opts.shortcut && problem.task == Task::Unconstrained {
        use rand::SeedableRng;
        // Seeded and deterministic: the same sample gives the same trajectory.
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(0);
        path = deft_classical::shortcut::shortcut(
            world,
            &path,
            deft_classical::DEFAULT_RESOLUTION,
            &deft_classical::shortcut::ShortcutConfig::default(),
            &mut rng,
        );
        timing::project_one_sided(&mut path, e);
    }
    if opts.refine && problem.task == Task::Constrained {
        refine_constrained(robot, &mut path, e, &RefineOptions::default());
        timing::project_one_sided(&mut path, e);
    }
    path
}

/// The timing half of [`postprocess`]: jerk-limited time-optimal retiming of a prepared path under
/// the problem's limits and scaling factors, within its `max_duration`, at least `n_points` points;
/// when the corner blends collide, tighter blends until the timing is collision free.
pub fn time_path(
    world: &CollisionWorld<'_>,
    problem: &Problem,
    path: &[Joints],
    n_points: usize,
) -> Result<Trajectory, TimingError> {
    let robot = world.robot();
    let retime = |max_blend: f64| {
        timing::retime_time_optimal(
            path,
            &JointLimits::for_problem(problem, &robot.limits),
            &RetimeOptions {
                max_duration: Some(problem.max_duration),
                n_points: Some(n_points),
                max_blend,
                ..RetimeOptions::default()
            },
        )
    };
    let mut fast = retime(f64::INFINITY)?;
    // Corner blends leave the polyline: a path that clears the floor or the arm itself at a corner
    // can hit it on the blend. Tighter blends follow the polyline more closely (slower); the first
    // tighter timing that is collision free replaces the default one. When none is (the path itself
    // collides), the default one stays: a tight blend would only add acceleration spikes.
    if !trajectory_is_collision_free(world, &fast) {
        if let Some(t) = TIGHTER_BLENDS
            .iter()
            .filter_map(|&b| retime(b).ok())
            .find(|t| trajectory_is_collision_free(world, t))
        {
            fast = t;
        }
    }
    Ok(fast)
}

#[cfg(test)]
mod tests {
    use super::*;
    use deft_core::embodiment::{Embodiment, JointFailure};
    use deft_core::robot::Robot;
    use deft_core::validate::Validator;

    fn line(a: &Joints, b: &Joints, n: usize) -> Vec<Joints> {
        (0..n)
            .map(|k| deft_core::robot::lerp(a, b, k as f64 / (n - 1) as f64))
            .collect()
    }

    #[test]
    fn a_noisy_path_under_a_slowed_joint_becomes_valid() {
        let r = Robot::panda().unwrap();
        let e = Embodiment::from_failures(
            &[
                JointFailure::VelocityScale {
                    joint: 0,
                    factor: 0.2,
                },
                JointFailure::VelocityRange {
                    joint: 3,
                    min: 0.0,
                    max: 1.0,
                },
                JointFailure::PositionRange {
                    joint: 2,
                    min: -0.1,
                    max: 0.25,
                },
            ],
            &r.limits,
        )
        .unwrap();
        let start = [-0.5, -0.3, 0.0, -2.2, 0.0, 1.8, 0.3];
        let goal = [0.6, 0.1, 0.2, -1.6, 0.1, 2.0, 0.6];
        let p = Problem::new(start, goal, e, Task::Unconstrained, 10.0).unwrap();
        let mut path = line(&start, &goal, 64);
        // Sampled paths are noisy, also against the one-sided joint 3, and a little outside ξ.
        for (k, q) in path.iter_mut().enumerate().skip(1).take(62) {
            q[3] += 0.01 * ((k as f64) * 1.3).sin();
            q[1] += 0.005 * ((k as f64) * 0.7).cos();
        }
        for q in path.iter_mut().skip(20).take(5) {
            q[2] = e.q_max[2] + 0.02;
        }
        let t = postprocess(&r, &p, &path, &PostOptions::default()).unwrap();
        let report = Validator::new(&r).validate(&p, &t);
        assert!(report.valid, "{}", report.summary());
        assert_eq!(t.positions[0], start);
        assert_eq!(*t.positions.last().unwrap(), goal);
        assert!(
            t.positions.windows(2).all(|w| w[1][3] >= w[0][3] - 1e-12),
            "joint 3 must be monotone"
        );
    }

    #[test]
    fn a_path_that_needs_more_time_than_allowed_is_refused() {
        let r = Robot::panda().unwrap();
        let e = Embodiment::from_failures(
            &[JointFailure::VelocityScale {
                joint: 0,
                factor: 0.05,
            }],
            &r.limits,
        )
        .unwrap();
        let start = [-1.0, 0.0, 0.0, -2.0, 0.0, 2.0, 0.0];
        let goal = [1.0, 0.0, 0.0, -2.0, 0.0, 2.0, 0.0];
        let p = Problem::new(start, goal, e, Task::Unconstrained, 5.0).unwrap();
        let err =
            postprocess(&r, &p, &line(&start, &goal, 64), &PostOptions::default()).unwrap_err();
        assert!(
            matches!(err, TimingError::ExceedsMaxDuration { .. }),
            "{err}"
        );
    }

    #[test]
    fn refinement_puts_a_bowed_constrained_path_on_the_line() {
        let r = Robot::panda().unwrap();
        let e = Embodiment::nominal(&r.limits);
        let start = deft_core::robot::READY;
        // Turning joint 1 and joint 7 together keeps the gripper's yaw: the goal is a level pose at the
        // same height, reached along an arc that refinement must straighten.
        let mut goal = start;
        goal[0] = 0.35;
        goal[6] += 0.35;
        let p = Problem::new(start, goal, e, Task::Constrained, 5.0).unwrap();
        let mut path = line(&start, &goal, 64);
        for (k, q) in path.iter_mut().enumerate().skip(1).take(62) {
            q[1] += 0.04 * (std::f64::consts::PI * k as f64 / 63.0).sin();
        }
        let v = Validator::new(&r);
        let raw = postprocess(
            &r,
            &p,
            &path,
            &PostOptions {
                refine: false,
                ..Default::default()
            },
        )
        .unwrap();
        assert!(
            !v.validate(&p, &raw).valid,
            "the bowed path should fail the plane check unrefined"
        );
        let refined = postprocess(&r, &p, &path, &PostOptions::default()).unwrap();
        let report = v.validate(&p, &refined);
        assert!(report.valid, "{}", report.summary());
    }
}
