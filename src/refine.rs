//! Refinement of constrained-motion waypoints (DESIGN.md §3.4): each interior waypoint is projected
//! onto the task's geometry — TCP at the start's height, on the start–goal segment in the plane, with
//! the start's orientation — by damped least squares, inside ξ, with locked joints held.
//!
//! Hand-written rather than calling an optimizer crate: it is a few lines of DLS over the 6×7 Jacobian
//! we already have, runs per waypoint in microseconds, and must honour ξ's box exactly.

use crate::embodiment::Embodiment;
use crate::plan::ik;
use crate::robot::{DOF, Joints, Robot};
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
}

impl Default for RefineOptions {
    fn default() -> Self {
        RefineOptions {
            damping: 0.02,
            max_iterations: 20,
            pos_tol: 1e-4,
            rot_tol: 1e-3,
        }
    }
}

/// Rotation error as a vector: the axis-angle of `target · currentᵀ` (world frame).
pub fn rotation_error(target: &Matrix3<f64>, current: &Matrix3<f64>) -> Vector3<f64> {
    crate::robot::rotation_vector(&(target * current.transpose()))
}

/// The constrained target for a TCP position: the closest point of the start–goal segment (in the
/// horizontal plane) lifted to the start's height.
pub fn line_target(
    p: &Vector3<f64>,
    p_start: &Vector3<f64>,
    p_goal: &Vector3<f64>,
) -> Vector3<f64> {
    let a = p_start.xy();
    let d = p_goal.xy() - a;
    let len2 = d.norm_squared();
    let s = if len2 < 1e-12 {
        0.0
    } else {
        ((p.xy() - a).dot(&d) / len2).clamp(0.0, 1.0)
    };
    let c = a + d * s;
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

/// Refine the interior waypoints of a constrained path in place (the endpoints are kept). Returns the
/// largest remaining position error over the waypoints (m).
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
    let start = robot.tcp(&positions[0]);
    let goal = robot.tcp(&positions[n - 1]);
    let (ps, pg) = (start.translation.vector, goal.translation.vector);
    let rs = *start.rotation.matrix();
    let mut worst: f64 = 0.0;
    for k in 1..n - 1 {
        let p = robot.tcp(&positions[k]).translation.vector;
        let target = line_target(&p, &ps, &pg);
        let (q, pos_err, _) = project_pose(robot, &positions[k], &target, &rs, e, opts);
        positions[k] = q;
        worst = worst.max(pos_err);
    }
    worst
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
            .map(|k| crate::robot::lerp(&start, &goal, k as f64 / 15.0))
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
}
