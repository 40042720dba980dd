//! Refinement of constrained-motion waypoints (DESIGN.md §3.4): each interior waypoint is projected
//! onto the task's geometry — TCP at the start's height, on the start–goal segment in the plane, with
//! the start's orientation — by damped least squares, inside ξ, with locked joints held and one-sided
//! joints monotone.
//!
//! Hand-written rather than calling an optimizer crate: it is a few lines of DLS over the 6×7 Jacobian
//! we already have, runs per waypoint in microseconds, and must honour ξ's box exactly.

use deft_classical::ik;
use deft_core::embodiment::Embodiment;
use deft_core::robot::{DOF, Joints, Robot};
use deft_core::trajectory::timing::monotone_window;
use nalgebra::{Matrix3, OMatrix, U6, U7, Vector3, Vector6};

/// Refinement settings.
#[derive(Debug, Clone, Copy)]
pub struct RefineOptions {
    /// Damping λ of the least-squares step.
    pub damping: f64,
    /// Most DLS iterations per waypoint.
    pub max_iterations: usize,
    /// Stop when the position error is below this (m) and the orientation error below `rot_tol` (rad).
    pub pos_tol: f64,
    pub rot_tol: f64,
    /// Passes of the binomial low-pass (¼, ½, ¼) over the interior waypoints before the projection.
    /// A sample wiggles from waypoint to waypoint, in the null space of the task too, which the
    /// projection cannot remove; a time-optimal timing of a wiggly path is slow (0 = off).
    pub smooth_passes: usize,
}

impl Default for RefineOptions {
    fn default() -> Self {
        RefineOptions {
            damping: 0.02,
            max_iterations: 20,
            pos_tol: 1e-4,
            rot_tol: 1e-3,
            smooth_passes: 8,
        }
    }
}

/// Rotation error as a vector: the axis-angle of `target · currentᵀ` (world frame).
pub fn rotation_error(target: &Matrix3<f64>, current: &Matrix3<f64>) -> Vector3<f64> {
    deft_core::robot::rotation_vector(&(target * current.transpose()))
}

/// The constrained target for a TCP position: the closest point of the start–goal segment (in the
/// horizontal plane) lifted to the start's height.
pub fn line_target(
    p: &Vector3<f64>,
    p_start: &Vector3<f64>,
    p_goal: &Vector3<f64>,
) -> Vector3<f64> {
    line_point(p_start, p_goal, line_fraction(p, p_start, p_goal))
}

/// The point at fraction `s` of the start–goal segment in the horizontal plane, at the start's height.
fn line_point(p_start: &Vector3<f64>, p_goal: &Vector3<f64>, s: f64) -> Vector3<f64> {
    let c = p_start.xy() + (p_goal.xy() - p_start.xy()) * s;
    Vector3::new(c.x, c.y, p_start.z)
}

/// Project one configuration onto (position `target_p`, rotation `target_r`) of the TCP, inside ξ.
/// Returns the refined configuration and its remaining (position, rotation) error.
pub fn project_pose(
    robot: &Robot,
    q: &Joints,
    target_p: &Vector3<f64>,
    target_r: &Matrix3<f64>,
    e: &Embodiment,
    opts: &RefineOptions,
) -> (Joints, f64, f64) {
    let tcp = robot.tcp_link();
    let mut q = e.clamp(q);
    let free: [bool; DOF] = std::array::from_fn(|j| !e.is_locked(j));
    let (mut pos_err, mut rot_err) = (f64::INFINITY, f64::INFINITY);
    for _ in 0..=opts.max_iterations {
        let frames = robot.frames(&q);
        let pose = robot.link_pose(&frames, tcp);
        let dp = target_p - pose.translation.vector;
        let dr = rotation_error(target_r, pose.rotation.matrix());
        pos_err = dp.norm();
        rot_err = dr.norm();
        if pos_err < opts.pos_tol && rot_err < opts.rot_tol {
            break;
        }
        let jac: OMatrix<f64, U6, U7> = robot.jacobian_from_frames(&frames, tcp);
        let err = Vector6::new(dp.x, dp.y, dp.z, dr.x, dr.y, dr.z);
        // The one damped-least-squares step of the IK solver (locked columns removed there).
        let Some(dq) = ik::dls_step(&jac, &err, &free, opts.damping * opts.damping, None) else {
            break;
        };
        for j in 0..DOF {
            if free[j] {
                q[j] = (q[j] + dq[j]).clamp(e.q_min[j], e.q_max[j]);
            }
        }
    }
    (q, pos_err, rot_err)
}

/// Low-pass the interior waypoints in place: `passes` rounds of q_k ← ¼ q_{k−1} + ½ q_k + ¼ q_{k+1}
/// (the endpoints are kept). Each round is a convex combination, so a path inside ξ's box stays inside.
pub fn smooth_interior(positions: &mut [Joints], passes: usize) {
    let n = positions.len();
    if n < 3 {
        return;
    }
    let mut prev = positions.to_vec();
    for _ in 0..passes {
        prev.copy_from_slice(positions);
        for k in 1..n - 1 {
            positions[k] = std::array::from_fn(|j| {
                0.25 * prev[k - 1][j] + 0.5 * prev[k][j] + 0.25 * prev[k + 1][j]
            });
        }
    }
}

/// Where a TCP position lies along the start–goal segment in the horizontal plane, as a fraction
/// clamped to [0, 1] (0 when start and goal coincide in the plane).
fn line_fraction(p: &Vector3<f64>, p_start: &Vector3<f64>, p_goal: &Vector3<f64>) -> f64 {
    let d = p_goal.xy() - p_start.xy();
    let len2 = d.norm_squared();
    if len2 < 1e-12 {
        0.0
    } else {
        ((p.xy() - p_start.xy()).dot(&d) / len2).clamp(0.0, 1.0)
    }
}

/// Refine the interior waypoints of a constrained path in place (the endpoints are kept): low-pass
/// the path (`smooth_passes`), take each waypoint's progress along the start–goal segment, made
/// monotone (a push or a wipe never goes back), and project the waypoint onto that point of the
/// segment at the start's height with the start's orientation. A joint with a one-sided velocity
/// range is projected inside [previous waypoint, last waypoint] ([`monotone_window`]), so that it
/// moves one way only. Returns the largest remaining position error over the waypoints (m).
pub fn refine_constrained(
    robot: &Robot,
    positions: &mut [Joints],
    e: &Embodiment,
    opts: &RefineOptions,
) -> f64 {
    let n = positions.len();
    if n < 3 {
        return 0.0;
    }
    smooth_interior(positions, opts.smooth_passes);
    let start = robot.tcp(&positions[0]);
    let goal = robot.tcp(&positions[n - 1]);
    let (ps, pg) = (start.translation.vector, goal.translation.vector);
    let rs = *start.rotation.matrix();
    let mut progress: Vec<f64> = positions
        .iter()
        .map(|q| line_fraction(&robot.tcp(q).translation.vector, &ps, &pg))
        .collect();
    progress[0] = 0.0;
    progress[n - 1] = 1.0;
    for k in 1..n {
        progress[k] = progress[k].max(progress[k - 1]);
    }
    let mut worst: f64 = 0.0;
    for k in 1..n - 1 {
        let target = line_point(&ps, &pg, progress[k]);
        // One-sided joints projected inside [previous waypoint, last]: monotone, exactly.
        let ek = monotone_window(e, &positions[k - 1], &positions[n - 1]);
        let (q, pos_err, _) = project_pose(robot, &positions[k], &target, &rs, &ek, opts);
        positions[k] = q;
        worst = worst.max(pos_err);
    }
    worst
}

#[cfg(test)]
mod tests {
    use super::*;
    use deft_core::embodiment::JointFailure;

    use deft_core::robot::READY;

    #[test]
    fn projects_a_perturbed_pose_back_onto_the_target() {
        let r = Robot::panda().unwrap();
        let e = Embodiment::nominal(&r.limits);
        let target = r.tcp(&READY);
        let mut q = READY;
        q[1] += 0.1;
        q[3] -= 0.1;
        q[5] += 0.05;
        let (out, pe, re) = project_pose(
            &r,
            &q,
            &target.translation.vector,
            target.rotation.matrix(),
            &e,
            &RefineOptions::default(),
        );
        assert!(pe < 1e-4 && re < 1e-3, "{pe} {re}");
        assert!(e.contains(&out, 0.0));
    }

    #[test]
    fn locked_joints_are_held_and_limits_respected() {
        let r = Robot::panda().unwrap();
        let e = Embodiment::from_failures(
            &[
                JointFailure::Locked {
                    joint: 3,
                    angle: READY[3],
                },
                JointFailure::PositionRange {
                    joint: 1,
                    min: -0.9,
                    max: -0.7,
                },
            ],
            &r.limits,
        )
        .unwrap();
        let target = r.tcp(&READY);
        let mut q = READY;
        q[0] += 0.2;
        q[6] -= 0.3;
        let (out, _, _) = project_pose(
            &r,
            &q,
            &target.translation.vector,
            target.rotation.matrix(),
            &e,
            &RefineOptions::default(),
        );
        assert_eq!(out[3], READY[3]);
        assert!((-0.9..=-0.7).contains(&out[1]));
    }

    #[test]
    fn refines_a_bowed_path_onto_the_line() {
        let r = Robot::panda().unwrap();
        let e = Embodiment::nominal(&r.limits);
        let start = READY;
        let mut goal = READY;
        goal[0] = 0.4;
        // Joint-space line between two level poses bows off the Cartesian line; perturb it more.
        let mut path: Vec<Joints> = (0..16)
            .map(|k| deft_core::robot::lerp(&start, &goal, k as f64 / 15.0))
            .collect();
        for (k, q) in path.iter_mut().enumerate().take(15).skip(1) {
            q[1] += 0.05 * ((k as f64) * 0.4).sin();
        }
        let before = path.clone();
        let worst = refine_constrained(&r, &mut path, &e, &RefineOptions::default());
        assert!(worst < 1e-3, "{worst}");
        assert_eq!(path[0], before[0]);
        assert_eq!(path[15], before[15]);
        let (ps, pg) = (
            r.tcp(&start).translation.vector,
            r.tcp(&goal).translation.vector,
        );
        for q in &path {
            let p = r.tcp(q).translation.vector;
            assert!((p.z - ps.z).abs() < 1e-3);
            assert!((line_target(&p, &ps, &pg) - p).norm() < 1e-3);
        }
    }

    #[test]
    fn one_sided_joints_stay_monotone() {
        let r = Robot::panda().unwrap();
        let mut goal = READY;
        goal[0] = 0.4;
        let bowed = || {
            let mut path: Vec<Joints> = (0..16)
                .map(|k| deft_core::robot::lerp(&READY, &goal, k as f64 / 15.0))
                .collect();
            for (k, q) in path.iter_mut().enumerate().take(15).skip(1) {
                q[1] += 0.05 * ((k as f64) * 0.4).sin();
            }
            path
        };
        // Following the chord moves joints 2 and 4 out and back (net 0): make joint 2 up-only and
        // joint 4 down-only.
        let mut e = Embodiment::nominal(&r.limits);
        let mut free = bowed();
        refine_constrained(&r, &mut free, &e, &RefineOptions::default());
        let goes = |p: &[Joints], j: usize, sign: f64| {
            p.windows(2)
                .map(|w| (w[1][j] - w[0][j]) * sign)
                .fold(0.0, f64::max)
        };
        assert!(goes(&free, 1, -1.0) > 1e-3 && goes(&free, 3, 1.0) > 1e-3);
        e.qd_min[1] = 0.0;
        e.qd_max[3] = 0.0;
        let mut path = bowed();
        refine_constrained(&r, &mut path, &e, &RefineOptions::default());
        assert_eq!(goes(&path, 1, -1.0), 0.0, "joint 2 went down");
        assert_eq!(goes(&path, 3, 1.0), 0.0, "joint 4 went up");
        assert_eq!((path[0], path[15]), (READY, goal));
    }

    #[test]
    fn smoothing_keeps_the_endpoints_and_damps_the_wiggle() {
        let a = READY;
        let mut b = READY;
        b[0] = 0.5;
        let mut path: Vec<Joints> = (0..32)
            .map(|k| deft_core::robot::lerp(&a, &b, k as f64 / 31.0))
            .collect();
        let clean = path.clone();
        for (k, q) in path.iter_mut().enumerate().take(31).skip(1) {
            q[3] += if k % 2 == 0 { 0.02 } else { -0.02 };
        }
        smooth_interior(&mut path, 8);
        assert_eq!(path[0], clean[0]);
        assert_eq!(path[31], clean[31]);
        // A straight line is a fixed point of the kernel; the alternating wiggle is damped.
        let worst = path
            .iter()
            .zip(&clean)
            .map(|(p, c)| (p[3] - c[3]).abs())
            .fold(0.0, f64::max);
        assert!(worst < 0.004, "{worst}");
        assert!((path[10][0] - clean[10][0]).abs() < 1e-12);
    }

    #[test]
    fn progress_along_the_line_never_goes_back() {
        let r = Robot::panda().unwrap();
        let e = Embodiment::nominal(&r.limits);
        let start = READY;
        let mut goal = READY;
        goal[0] = 0.4;
        let mut path: Vec<Joints> = (0..24)
            .map(|k| deft_core::robot::lerp(&start, &goal, k as f64 / 23.0))
            .collect();
        // Waypoints 8..12 go back toward the start.
        for k in 8..12 {
            path[k] = path[k - 6];
        }
        refine_constrained(&r, &mut path, &e, &RefineOptions::default());
        let (ps, pg) = (
            r.tcp(&start).translation.vector,
            r.tcp(&goal).translation.vector,
        );
        let s: Vec<f64> = path
            .iter()
            .map(|q| line_fraction(&r.tcp(q).translation.vector, &ps, &pg))
            .collect();
        assert!(s.windows(2).all(|w| w[1] >= w[0] - 1e-3), "{s:?}");
    }
}
