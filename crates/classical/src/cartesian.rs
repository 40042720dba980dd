//! The straight-line Cartesian planner (the constrained baseline, EVALUATION.md §6).
//!
//! TCP targets are interpolated along the start–goal segment **at the start's height and with the
//! start's orientation**; each is solved by damped-least-squares IK inside ξ ([`super::ik`]: locked
//! joints removed from the Jacobian, ranges as an active set), warm-started from the previous waypoint.
//! A null-space term pulls the redundant degree of freedom toward the straight joint-space line from q_s
//! to q_g at the same fraction: without it the elbow drifts along the self-motion manifold and the plan
//! arrives far from q_g (most plans then fail at the last waypoint). The last waypoint is q_g itself.
//!
//! A joint with a one-sided velocity range (a bound of 0) is solved inside [previous waypoint, goal]
//! (or the reverse), so that the path never moves it the forbidden way.
//!
//! The path is refused (with the numbers) when a waypoint's IK does not reach its target, when a joint
//! jumps more than `max_joint_step` between waypoints (a branch switch), or when it collides.

use super::ik::{self, IkConfig, IkTarget};
use super::lerp;
use super::{ClassicalError, DEFAULT_RESOLUTION, check_problem, check_resolution, path_collision};
use deft_core::embodiment::Embodiment;
use deft_core::robot::{CollisionWorld, DOF, Joints, Transform};
use deft_core::trajectory::timing::monotone_window;
use nalgebra::Translation3;

/// Options of the planner.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct CartesianConfig {
    /// Waypoints of the path, start and goal included.
    pub waypoints: usize,
    /// The per-waypoint IK (its tolerances are what it aims for).
    pub ik: IkConfig,
    /// A waypoint is accepted when its TCP is within this distance of the target, m ...
    pub position_tolerance: f64,
    /// ... and within this rotation angle of the start's orientation, rad.
    pub orientation_tolerance: f64,
    /// Largest change of a joint between consecutive waypoints, rad.
    pub max_joint_step: f64,
    /// The goal's TCP must lie this close to the start's plane (m) ...
    pub goal_plane_tolerance: f64,
    /// ... and this close to its orientation (‖R_g − R_s‖_F).
    pub goal_orientation_tolerance: f64,
    /// Check the path for collisions at this resolution (rad, ≤ 0.05); `None`: do not check.
    pub collision_resolution: Option<f64>,
}

impl Default for CartesianConfig {
    fn default() -> Self {
        CartesianConfig {
            waypoints: 64,
            ik: IkConfig {
                max_iterations: 40,
                ..IkConfig::default()
            },
            position_tolerance: 1e-3,
            orientation_tolerance: 1e-2,
            max_joint_step: 0.35,
            goal_plane_tolerance: 0.01,
            goal_orientation_tolerance: 0.1,
            collision_resolution: Some(DEFAULT_RESOLUTION),
        }
    }
}

/// A path whose TCP follows the straight line, and how closely it does.
#[derive(Debug, Clone, PartialEq)]
pub struct CartesianPlan {
    pub path: Vec<Joints>,
    /// Fraction of the segment of each waypoint (0 for the start, 1 for the goal).
    pub fractions: Vec<f64>,
    /// Largest TCP position error of an IK waypoint, m.
    pub max_position_error: f64,
    /// Largest TCP orientation error of an IK waypoint, rad.
    pub max_orientation_error: f64,
    /// IK iterations over all waypoints.
    pub ik_iterations: usize,
}

/// Plan with `config.waypoints` waypoints evenly spaced along the segment.
///
/// ```
/// use deft_core::{Embodiment, Robot};
/// use deft_classical::{cartesian, CartesianConfig, ik};
/// let robot = Robot::panda().unwrap();
/// let xi = Embodiment::nominal(&robot.limits);
/// let start = deft_core::robot::READY;
/// let p = robot.tcp(&start).translation.vector;
/// let goal = ik::solve_level(&robot, &xi, [p.x, p.y + 0.2, p.z], 0.0, &start, &Default::default()).unwrap().q;
/// let plan = cartesian::plan(&robot, &xi, &start, &goal, &CartesianConfig::default()).unwrap();
/// assert_eq!(plan.path.len(), 64);
/// assert_eq!(plan.path[63], goal);
/// ```
pub fn plan<'r>(
    world: impl Into<CollisionWorld<'r>>,
    e: &Embodiment,
    start: &Joints,
    goal: &Joints,
    config: &CartesianConfig,
) -> Result<CartesianPlan, ClassicalError> {
    if config.waypoints < 2 {
        return Err(ClassicalError::BadOption {
            name: "waypoints",
            value: config.waypoints as f64,
            reason: "a path needs at least 2 waypoints",
        });
    }
    let n = config.waypoints;
    let fractions: Vec<f64> = (0..n).map(|k| k as f64 / (n - 1) as f64).collect();
    plan_at(world, e, start, goal, &fractions, config)
}

/// Plan with waypoints at the given fractions of the segment (first 0, last 1, non-decreasing): e.g. a
/// minimum-jerk profile, so that waypoints at uniform times lie exactly on the line.
pub fn plan_at<'r>(
    world: impl Into<CollisionWorld<'r>>,
    e: &Embodiment,
    start: &Joints,
    goal: &Joints,
    fractions: &[f64],
    config: &CartesianConfig,
) -> Result<CartesianPlan, ClassicalError> {
    check_fractions(fractions)?;
    if let Some(res) = config.collision_resolution {
        check_resolution(res)?;
    }
    let world = world.into();
    let robot = world.robot();
    check_problem(&world, e, start, goal)?;
    let start = e.clamp(start);
    let mut goal = e.clamp(goal);
    for j in 0..DOF {
        if e.is_locked(j) {
            goal[j] = start[j];
        }
    }
    let t_s = robot.tcp(&start);
    let t_g = robot.tcp(&goal);
    let dz = t_g.translation.z - t_s.translation.z;
    let orientation = (t_g.rotation.matrix() - t_s.rotation.matrix()).norm();
    if dz.abs() > config.goal_plane_tolerance || orientation > config.goal_orientation_tolerance {
        return Err(ClassicalError::GoalOffConstraint {
            dz,
            orientation,
            plane_tol: config.goal_plane_tolerance,
            orientation_tol: config.goal_orientation_tolerance,
        });
    }
    let p_s = t_s.translation.vector;
    let mut p_g = t_g.translation.vector;
    p_g.z = p_s.z;
    let line = Line {
        start,
        goal,
        rotation: t_s.rotation,
        p_s,
        p_g,
    };
    // First pass: the redundancy pulled toward the joint-space line. Where a waypoint's IK stalls
    // there (e.g. near reduced bounds with a locked elbow, 2 of 100 `erasing` strokes), a second pass
    // pulls it toward the previous waypoint instead (IK continuation, as `pose_goal::follow_line`
    // reaches a constrained pose goal); the first pass's error is kept when both fail.
    let (mut path, max_pos, max_ori, iters) =
        match line.waypoints(robot, e, fractions, config, NullPull::JointLine) {
            Err(first @ ClassicalError::IkFailed { .. }) => line
                .waypoints(robot, e, fractions, config, NullPull::Previous)
                .map_err(|_| first)?,
            other => other?,
        };
    path.push(goal);
    for (k, w) in path.windows(2).enumerate() {
        for (j, (a, b)) in w[0].iter().zip(&w[1]).enumerate() {
            let step = (b - a).abs();
            if step > config.max_joint_step {
                return Err(ClassicalError::Discontinuity {
                    waypoint: k,
                    next: k + 1,
                    joint: j,
                    step,
                    max_step: config.max_joint_step,
                });
            }
        }
    }
    if let Some(res) = config.collision_resolution
        && let Some((waypoint, next)) = path_collision(&world, &path, res)
    {
        return Err(ClassicalError::PathCollision { waypoint, next });
    }
    Ok(CartesianPlan {
        path,
        fractions: fractions.to_vec(),
        max_position_error: max_pos,
        max_orientation_error: max_ori,
        ik_iterations: iters,
    })
}

/// Where the redundancy of a waypoint's IK is pulled.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum NullPull {
    /// Toward the straight joint-space line from the start to the goal at the same fraction.
    JointLine,
    /// Toward the previous waypoint (IK continuation).
    Previous,
}

/// The TCP line of a plan: from the start's position to the goal's at the start's height, at the
/// start's orientation.
struct Line {
    start: Joints,
    goal: Joints,
    rotation: nalgebra::Rotation3<f64>,
    p_s: nalgebra::Vector3<f64>,
    p_g: nalgebra::Vector3<f64>,
}

/// Waypoints solved along a line, and the largest errors and the iterations.
type Waypoints = (Vec<Joints>, f64, f64, usize);

impl Line {
    /// The start and every interior waypoint (not the goal), each solved warm-started from the
    /// previous one.
    fn waypoints(
        &self,
        robot: &deft_core::robot::Robot,
        e: &Embodiment,
        fractions: &[f64],
        config: &CartesianConfig,
        pull: NullPull,
    ) -> Result<Waypoints, ClassicalError> {
        let n = fractions.len();
        let mut path = Vec::with_capacity(n);
        path.push(self.start);
        let (mut max_pos, mut max_ori, mut iters) = (0.0f64, 0.0f64, 0usize);
        for (k, &s) in fractions.iter().enumerate().take(n - 1).skip(1) {
            let p = self.p_s + (self.p_g - self.p_s) * s;
            let target =
                IkTarget::Pose(Transform::from_parts(Translation3::from(p), self.rotation));
            let prev = path[k - 1];
            let q_null = match pull {
                NullPull::JointLine => lerp(&self.start, &self.goal, s),
                NullPull::Previous => prev,
            };
            // One-sided joints solved inside [prev, goal]: the path is monotone on them, exactly.
            let ek = monotone_window(e, &prev, &self.goal);
            let sol =
                ik::solve(robot, &ek, &target, &prev, Some(&q_null), &config.ik).map_err(|_| {
                    ClassicalError::IkFailed {
                        waypoint: k,
                        count: n,
                        position_error: f64::NAN,
                        orientation_error: f64::NAN,
                        iterations: 0,
                    }
                })?;
            iters += sol.iterations;
            if sol.position_error > config.position_tolerance
                || sol.orientation_error > config.orientation_tolerance
            {
                return Err(ClassicalError::IkFailed {
                    waypoint: k,
                    count: n,
                    position_error: sol.position_error,
                    orientation_error: sol.orientation_error,
                    iterations: sol.iterations,
                });
            }
            max_pos = max_pos.max(sol.position_error);
            max_ori = max_ori.max(sol.orientation_error);
            path.push(sol.q);
        }
        Ok((path, max_pos, max_ori, iters))
    }
}

fn check_fractions(f: &[f64]) -> Result<(), ClassicalError> {
    let bad = |value: f64, reason| {
        Err(ClassicalError::BadOption {
            name: "fractions",
            value,
            reason,
        })
    };
    if f.len() < 2 {
        return bad(f.len() as f64, "a path needs at least 2 waypoints");
    }
    if f[0] != 0.0 {
        return bad(f[0], "the first fraction must be 0");
    }
    if f[f.len() - 1] != 1.0 {
        return bad(f[f.len() - 1], "the last fraction must be 1");
    }
    // Written negated so that NaN fails too.
    #[allow(clippy::neg_cmp_op_on_partial_ord)]
    if let Some(w) = f.windows(2).find(|w| !(w[1] >= w[0])) {
        return bad(w[1], "fractions must not decrease");
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::ik::{solve_level, yaw_of};
    use deft_core::embodiment::JointFailure;
    use deft_core::robot::Robot;

    use deft_core::robot::READY;

    /// A goal on the start's plane and orientation, `dx`, `dy` away.
    fn goal_from(r: &Robot, e: &Embodiment, start: &Joints, dx: f64, dy: f64) -> Joints {
        let t = r.tcp(start);
        let p = t.translation.vector;
        solve_level(
            r,
            e,
            [p.x + dx, p.y + dy, p.z],
            yaw_of(&t.rotation),
            start,
            &IkConfig::default(),
        )
        .unwrap()
        .q
    }

    /// Distance of the TCP from the segment, height error and orientation error of every waypoint.
    fn deviations(r: &Robot, path: &[Joints]) -> (f64, f64, f64) {
        let (ts, tg) = (r.tcp(&path[0]), r.tcp(&path[path.len() - 1]));
        let (a, b) = (ts.translation.vector, tg.translation.vector);
        let (mut line, mut plane, mut ori) = (0.0f64, 0.0f64, 0.0f64);
        for q in path {
            let t = r.tcp(q);
            let p = t.translation.vector;
            let ab = b - a;
            let s = ((p - a).dot(&ab) / ab.norm_squared()).clamp(0.0, 1.0);
            let mut d = p - (a + ab * s);
            plane = plane.max((p.z - a.z).abs());
            d.z = 0.0;
            line = line.max(d.norm());
            ori = ori.max((t.rotation.matrix() - ts.rotation.matrix()).norm());
        }
        (line, plane, ori)
    }

    #[test]
    fn easy_problems_stay_on_the_line_plane_and_orientation() {
        let r = Robot::panda().unwrap();
        let e = Embodiment::nominal(&r.limits);
        for (dx, dy) in [(0.0, 0.25), (0.15, -0.1), (-0.1, -0.2), (0.2, 0.0)] {
            let g = goal_from(&r, &e, &READY, dx, dy);
            let p = plan(&r, &e, &READY, &g, &CartesianConfig::default()).unwrap();
            assert_eq!(p.path.len(), 64);
            assert_eq!(p.path[0], READY);
            assert_eq!(p.path[63], g);
            let (line, plane, ori) = deviations(&r, &p.path);
            assert!(line < 2e-3, "line {line}");
            assert!(plane < 2e-3, "plane {plane}");
            assert!(ori < 0.02, "orientation {ori}");
            // The null-space pull keeps the path near the joint-space line: no big last step.
            let last = (0..DOF)
                .map(|j| (p.path[63][j] - p.path[62][j]).abs())
                .fold(0.0, f64::max);
            assert!(last < 0.1, "last step {last}");
        }
    }

    /// The joints whose path goes both ways although the net motion has a sign (net, dip).
    fn non_monotone(path: &[Joints]) -> Vec<(usize, f64, f64)> {
        let n = path.len();
        (0..DOF)
            .filter_map(|j| {
                let net = path[n - 1][j] - path[0][j];
                let against = path
                    .windows(2)
                    .map(|w| (w[1][j] - w[0][j]) * -net.signum())
                    .fold(0.0, f64::max);
                (net.abs() > 1e-3 && against > 1e-9).then_some((j, net, against))
            })
            .collect()
    }

    #[test]
    fn one_sided_joints_move_one_way_only() {
        let r = Robot::panda().unwrap();
        let nominal = Embodiment::nominal(&r.limits);
        let mut checked = 0;
        for (dx, dy) in [
            (0.0, 0.2),
            (0.15, 0.0),
            (-0.1, 0.15),
            (0.1, -0.2),
            (0.2, 0.2),
        ] {
            let goal = goal_from(&r, &nominal, &READY, dx, dy);
            let Ok(free) = plan(&r, &nominal, &READY, &goal, &CartesianConfig::default()) else {
                continue;
            };
            for (j, net, against) in non_monotone(&free.path) {
                // Joint j goes back by `against` somewhere: make its range one-sided the net way.
                let mut e = nominal;
                if net > 0.0 {
                    e.qd_min[j] = 0.0;
                } else {
                    e.qd_max[j] = 0.0;
                }
                let Ok(p) = plan(&r, &e, &READY, &goal, &CartesianConfig::default()) else {
                    continue;
                };
                checked += 1;
                assert!(
                    p.path
                        .windows(2)
                        .all(|w| (w[1][j] - w[0][j]) * net.signum() >= 0.0),
                    "joint {j} (net {net}, went back {against}) still goes back toward ({dx}, {dy})"
                );
                assert_eq!(p.path[p.path.len() - 1], goal);
            }
        }
        assert!(checked >= 1, "no non-monotone case was planned");
    }

    #[test]
    fn locked_joint_is_held() {
        let r = Robot::panda().unwrap();
        let e = Embodiment::from_failures(
            &[JointFailure::Locked {
                joint: 2,
                angle: 0.0,
            }],
            &r.limits,
        )
        .unwrap();
        let g = goal_from(&r, &e, &READY, 0.1, 0.15);
        let p = plan(&r, &e, &READY, &g, &CartesianConfig::default()).unwrap();
        assert!(p.path.iter().all(|q| q[2] == 0.0));
        let (line, plane, _) = deviations(&r, &p.path);
        assert!(line < 2e-3 && plane < 2e-3);
    }

    #[test]
    fn fractions_place_waypoints_along_the_segment() {
        let r = Robot::panda().unwrap();
        let e = Embodiment::nominal(&r.limits);
        let g = goal_from(&r, &e, &READY, 0.0, 0.2);
        let f = [0.0, 0.1, 0.5, 0.9, 1.0];
        let p = plan_at(&r, &e, &READY, &g, &f, &CartesianConfig::default()).unwrap();
        let y0 = r.tcp(&READY).translation.y;
        for (q, s) in p.path.iter().zip(f) {
            assert!((r.tcp(q).translation.y - (y0 + 0.2 * s)).abs() < 1e-3);
        }
    }

    #[test]
    fn refuses_invalid_input() {
        let r = Robot::panda().unwrap();
        let e = Embodiment::nominal(&r.limits);
        // A goal off the start's plane.
        let mut up = READY;
        up[3] += 0.3;
        let err = plan(&r, &e, &READY, &up, &CartesianConfig::default()).unwrap_err();
        assert!(
            matches!(err, ClassicalError::GoalOffConstraint { dz, .. } if dz.abs() > 0.01),
            "{err}"
        );
        assert!(matches!(
            plan(
                &r,
                &e,
                &READY,
                &READY,
                &CartesianConfig {
                    waypoints: 1,
                    ..Default::default()
                }
            ),
            Err(ClassicalError::BadOption {
                name: "waypoints",
                ..
            })
        ));
        assert!(matches!(
            plan_at(
                &r,
                &e,
                &READY,
                &READY,
                &[0.0, 0.7, 0.5, 1.0],
                &CartesianConfig::default()
            ),
            Err(ClassicalError::BadOption {
                name: "fractions",
                value: 0.5,
                ..
            })
        ));
        let el = Embodiment::from_failures(
            &[JointFailure::Locked {
                joint: 6,
                angle: 0.785,
            }],
            &r.limits,
        )
        .unwrap();
        let mut g = READY;
        g[6] = 1.0;
        assert!(matches!(
            plan(&r, &el, &READY, &g, &CartesianConfig::default()),
            Err(ClassicalError::LockedJointMoves { joint: 6, .. })
        ));
        // A goal outside a boxed-in range.
        let mut boxed = e;
        boxed.q_min[1] = READY[1] - 0.01;
        boxed.q_max[1] = READY[1] + 0.01;
        let g = goal_from(&r, &e, &READY, 0.3, 0.0);
        assert!((g[1] - READY[1]).abs() > 0.01);
        assert!(matches!(
            plan(&r, &boxed, &READY, &g, &CartesianConfig::default()).unwrap_err(),
            ClassicalError::Problem(deft_core::problem::ProblemError::OutsideRange {
                field: "goal",
                joint: 1,
                ..
            })
        ));
    }
}
