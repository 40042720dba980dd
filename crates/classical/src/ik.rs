//! Damped-least-squares inverse kinematics of the TCP inside a failure ξ.
//!
//! Each iteration solves `J dq = e` in the damped least-squares sense, `dq = Jᵀ (J Jᵀ + λ² I)⁻¹ e`, with:
//! - **locked joints removed** from the Jacobian (their columns are zero, so they never move);
//! - **joint ranges as an active set**: a step that would leave ξ's range on a joint clamps that joint
//!   at its bound, removes its column, and re-solves the remaining joints for what is left of the error;
//! - an optional **null-space term** `(I − J⁺ J) k (q_null − q)` that pulls the redundant degrees of
//!   freedom toward a given configuration without disturbing the task (the Cartesian planner pulls
//!   toward the straight joint-space line, which keeps the path landing on q_g);
//! - a step limit (max-norm) for robustness far from the solution.
//!
//! Targets: a full TCP pose ([`IkTarget::Pose`]), or a **level pose at a height** ([`IkTarget::Level`]:
//! TCP z-axis pointing down at height z, horizontal position and yaw free), used to project a
//! configuration onto the level poses at its current height (EVALUATION.md §4).

use deft_core::embodiment::Embodiment;
use deft_core::robot::{DOF, Joints, Robot, Transform};
use nalgebra::{Matrix6, OMatrix, Rotation3, SMatrix, Translation3, U6, U7, Vector3, Vector6};

/// A 7-vector of joint values as a column.
type JVec = SMatrix<f64, DOF, 1>;

/// Options of the solver.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct IkConfig {
    pub max_iterations: usize,
    /// Converged when the TCP is this close to the target position (m) ...
    pub position_tolerance: f64,
    /// ... and this close to its orientation (rotation angle, rad).
    pub orientation_tolerance: f64,
    /// Base damping λ (the effective λ² grows with the squared error, Levenberg–Marquardt style).
    pub damping: f64,
    /// Largest change of any joint in one iteration, rad.
    pub max_step: f64,
    /// Gain k of the null-space pull toward `q_null` (per iteration, in [0, 1]).
    pub null_gain: f64,
}

impl Default for IkConfig {
    fn default() -> Self {
        IkConfig {
            max_iterations: 100,
            position_tolerance: 1e-4,
            orientation_tolerance: 1e-3,
            damping: 1e-3,
            max_step: 0.25,
            null_gain: 0.3,
        }
    }
}

/// What the TCP should reach.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum IkTarget {
    /// A full pose, `world_from_tcp`.
    Pose(Transform),
    /// TCP at height `z` with its z-axis pointing straight down; x, y and yaw free.
    Level { z: f64 },
}

/// The solver's last iterate (always inside ξ) and how far from the target it is.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct IkSolution {
    pub q: Joints,
    /// Distance of the TCP from the target position, m (for `Level`: the height error).
    pub position_error: f64,
    /// Rotation angle between the TCP and the target orientation, rad (for `Level`: the tilt of the
    /// TCP z-axis from straight down).
    pub orientation_error: f64,
    pub iterations: usize,
    pub converged: bool,
}

/// Why IK gave no solution.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum IkError {
    #[error(
        "IK did not converge in {iterations} iterations: position error {position_error:.2e} m, \
         orientation error {orientation_error:.2e} rad"
    )]
    NotConverged {
        iterations: usize,
        position_error: f64,
        orientation_error: f64,
    },
    #[error("seed[{joint}] is {value}, not a finite number")]
    BadSeed { joint: usize, value: f64 },
    #[error("target is not finite")]
    BadTarget,
}

/// The rotation of a level TCP (z-axis straight down) with heading `yaw`: `Rz(yaw) · diag(1, −1, −1)`.
/// At yaw 0 it is the ready pose's TCP orientation.
pub fn level_rotation(yaw: f64) -> Rotation3<f64> {
    Rotation3::from_axis_angle(&Vector3::z_axis(), yaw)
        * Rotation3::from_matrix_unchecked(nalgebra::Matrix3::new(
            1.0, 0.0, 0.0, 0.0, -1.0, 0.0, 0.0, 0.0, -1.0,
        ))
}

/// A level TCP pose at `position` with heading `yaw`.
pub fn level_pose(position: [f64; 3], yaw: f64) -> Transform {
    Transform::from_parts(
        Translation3::new(position[0], position[1], position[2]),
        level_rotation(yaw),
    )
}

/// Heading of a TCP rotation: the angle of its x-axis projected onto the horizontal plane.
pub fn yaw_of(r: &Rotation3<f64>) -> f64 {
    let m = r.matrix();
    m[(1, 0)].atan2(m[(0, 0)])
}

/// Tilt of a TCP rotation's z-axis from straight down, rad.
pub fn tilt_of(r: &Rotation3<f64>) -> f64 {
    let z = r.matrix().column(2).into_owned();
    (-z.z).clamp(-1.0, 1.0).acos()
}

/// Task error (linear; angular) in the world frame, the row mask it uses, and the scalar errors.
fn task_error(target: &IkTarget, tcp: &Transform) -> (Vector6<f64>, [bool; 6], f64, f64) {
    match target {
        IkTarget::Pose(t) => {
            let dp = t.translation.vector - tcp.translation.vector;
            let w =
                deft_core::robot::rotation_vector((t.rotation * tcp.rotation.inverse()).matrix());
            let e = Vector6::new(dp.x, dp.y, dp.z, w.x, w.y, w.z);
            (e, [true; 6], dp.norm(), w.norm())
        }
        IkTarget::Level { z } => {
            let dz = z - tcp.translation.z;
            let a: Vector3<f64> = tcp.rotation.matrix().column(2).into_owned();
            let b = Vector3::new(0.0, 0.0, -1.0);
            let angle = a.dot(&b).clamp(-1.0, 1.0).acos();
            let c = a.cross(&b);
            let n = c.norm();
            let w = if n > 1e-12 {
                c * (angle / n)
            } else if angle > 1.0 {
                // Pointing straight up: any horizontal axis turns it down.
                Vector3::new(angle, 0.0, 0.0)
            } else {
                Vector3::zeros()
            };
            let e = Vector6::new(0.0, 0.0, dz, w.x, w.y, 0.0);
            (e, [false, false, true, true, true, false], dz.abs(), angle)
        }
    }
}

/// Damped least-squares step for the columns in `active`: returns `dq` (zero on inactive columns), or
/// `None` when `J Jᵀ + λ² I` is not positive definite (λ = 0 at a singularity). Shared by the IK
/// solver, the Cartesian planner (through it) and the refinement of constrained samples.
pub fn dls_step(
    jac: &OMatrix<f64, U6, U7>,
    e: &Vector6<f64>,
    active: &[bool; DOF],
    lambda2: f64,
    null: Option<&JVec>,
) -> Option<JVec> {
    let mut j = *jac;
    for (c, &on) in active.iter().enumerate() {
        if !on {
            j.column_mut(c).fill(0.0);
        }
    }
    let a: Matrix6<f64> = j * j.transpose() + Matrix6::identity() * lambda2;
    let chol = a.cholesky()?;
    let mut dq: JVec = j.transpose() * chol.solve(e);
    if let Some(z) = null {
        // (I − J⁺ J) z with J⁺ = Jᵀ (J Jᵀ + λ² I)⁻¹, restricted to the active columns.
        let mut z = *z;
        for (c, &on) in active.iter().enumerate() {
            if !on {
                z[c] = 0.0;
            }
        }
        let jz: Vector6<f64> = j * z;
        dq += z - j.transpose() * chol.solve(&jz);
    }
    Some(dq)
}

/// Solve IK from `seed` (clamped into ξ). Always returns the last iterate, inside ξ, with its errors;
/// `converged` says whether the tolerances were met. `q_null`, when given, is the configuration the
/// redundant degrees of freedom are pulled toward.
pub fn solve(
    robot: &Robot,
    e: &Embodiment,
    target: &IkTarget,
    seed: &Joints,
    q_null: Option<&Joints>,
    config: &IkConfig,
) -> Result<IkSolution, IkError> {
    if let Some((joint, &value)) = seed.iter().enumerate().find(|(_, v)| !v.is_finite()) {
        return Err(IkError::BadSeed { joint, value });
    }
    let finite = match target {
        IkTarget::Pose(t) => t
            .translation
            .vector
            .iter()
            .chain(t.rotation.matrix().iter())
            .all(|v| v.is_finite()),
        IkTarget::Level { z } => z.is_finite(),
    };
    if !finite {
        return Err(IkError::BadTarget);
    }
    let tcp_link = robot.tcp_link();
    let locked: [bool; DOF] = std::array::from_fn(|j| e.is_locked(j));
    let q_null = q_null.map(|n| e.clamp(n));
    let mut q = e.clamp(seed);
    let mut iterations = 0;
    loop {
        let frames = robot.frames(&q);
        let tcp = robot.link_pose(&frames, tcp_link);
        let (mut err, mask, pos_err, ori_err) = task_error(target, &tcp);
        let converged =
            pos_err <= config.position_tolerance && ori_err <= config.orientation_tolerance;
        if converged || iterations >= config.max_iterations {
            return Ok(IkSolution {
                q,
                position_error: pos_err,
                orientation_error: ori_err,
                iterations,
                converged,
            });
        }
        iterations += 1;
        let mut jac = robot.jacobian_from_frames(&frames, tcp_link);
        for (r, &on) in mask.iter().enumerate() {
            if !on {
                jac.row_mut(r).fill(0.0);
                err[r] = 0.0;
            }
        }
        let lambda2 = config.damping * config.damping + 0.01 * err.norm_squared();
        let null: Option<JVec> =
            q_null.map(|n| JVec::from_fn(|j, _| config.null_gain * (n[j] - q[j])));
        // Active set: joints that would leave ξ are clamped at the bound and the rest re-solved.
        let mut active: [bool; DOF] = std::array::from_fn(|j| !locked[j]);
        let mut fixed = JVec::zeros();
        let mut dq = JVec::zeros();
        for _ in 0..DOF {
            let residual = err - jac * fixed;
            // λ² > 0 (damping plus the error term) keeps J Jᵀ + λ² I positive definite.
            dq = dls_step(&jac, &residual, &active, lambda2, null.as_ref()).unwrap_or_default();
            let mut changed = false;
            for j in 0..DOF {
                if !active[j] {
                    continue;
                }
                let next = q[j] + dq[j];
                if next < e.q_min[j] || next > e.q_max[j] {
                    fixed[j] = next.clamp(e.q_min[j], e.q_max[j]) - q[j];
                    active[j] = false;
                    changed = true;
                }
            }
            if !changed {
                break;
            }
        }
        let mut step = dq + fixed;
        for j in 0..DOF {
            if locked[j] {
                step[j] = 0.0;
            }
        }
        let largest = step.amax();
        if largest > config.max_step {
            step *= config.max_step / largest;
        }
        if largest < 1e-14 {
            // Stuck (at a bound or a singularity): no further progress possible.
            return Ok(IkSolution {
                q,
                position_error: pos_err,
                orientation_error: ori_err,
                iterations,
                converged: false,
            });
        }
        let next: Joints = std::array::from_fn(|j| q[j] + step[j]);
        q = e.clamp(&next);
    }
}

/// Solve and require convergence.
pub fn solve_converged(
    robot: &Robot,
    e: &Embodiment,
    target: &IkTarget,
    seed: &Joints,
    q_null: Option<&Joints>,
    config: &IkConfig,
) -> Result<IkSolution, IkError> {
    let s = solve(robot, e, target, seed, q_null, config)?;
    if s.converged {
        Ok(s)
    } else {
        Err(IkError::NotConverged {
            iterations: s.iterations,
            position_error: s.position_error,
            orientation_error: s.orientation_error,
        })
    }
}

/// A level TCP pose at `position` with heading `yaw`, solved from `seed` inside ξ (locked joints held),
/// with the redundancy pulled toward the seed.
pub fn solve_level(
    robot: &Robot,
    e: &Embodiment,
    position: [f64; 3],
    yaw: f64,
    seed: &Joints,
    config: &IkConfig,
) -> Result<IkSolution, IkError> {
    let target = IkTarget::Pose(level_pose(position, yaw));
    solve_converged(robot, e, &target, seed, Some(seed), config)
}

/// A configuration projected onto the level poses at its current TCP height.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LevelProjection {
    pub q: Joints,
    /// The TCP position after projection (its height is the original one).
    pub position: [f64; 3],
    /// The TCP heading after projection.
    pub yaw: f64,
    pub iterations: usize,
}

/// Project `q` to a level pose (TCP z-axis down) at its current TCP height, moving as little as the
/// null-space pull toward `q` allows; locked joints held, inside ξ. This is how constrained start–goal
/// pairs are drawn under locked joints (EVALUATION.md §4): level poses form a thin set that random
/// target positions rarely hit, but a projection from a configuration inside ξ usually lands on one.
pub fn project_to_level(
    robot: &Robot,
    e: &Embodiment,
    q: &Joints,
    config: &IkConfig,
) -> Result<LevelProjection, IkError> {
    let z = robot.tcp(q).translation.z;
    let s = solve_converged(robot, e, &IkTarget::Level { z }, q, Some(q), config)?;
    let tcp = robot.tcp(&s.q);
    Ok(LevelProjection {
        q: s.q,
        position: [tcp.translation.x, tcp.translation.y, tcp.translation.z],
        yaw: yaw_of(&tcp.rotation),
        iterations: s.iterations,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use deft_core::embodiment::JointFailure;
    use rand::{RngExt, SeedableRng};

    use deft_core::robot::READY;

    #[test]
    fn level_rotation_matches_the_ready_pose() {
        let r = Robot::panda().unwrap();
        let t = r.tcp(&READY);
        // Ready: R = diag(1, −1, −1), the hand rotated −π/4 about z relative to the flange.
        assert!((t.rotation.matrix() - level_rotation(0.0).matrix()).norm() < 1e-4);
        assert!(yaw_of(&t.rotation).abs() < 1e-4);
        assert!(tilt_of(&t.rotation) < 1e-4);
        for yaw in [-3.0, -1.0, 0.5, 2.5] {
            assert!((yaw_of(&level_rotation(yaw)) - yaw).abs() < 1e-12);
            assert!(tilt_of(&level_rotation(yaw)) < 1e-7);
        }
    }

    #[test]
    fn reaches_random_reachable_poses_inside_the_limits() {
        let r = Robot::panda().unwrap();
        let e = Embodiment::nominal(&r.limits);
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(4);
        let mut solved = 0;
        let n = 100;
        for _ in 0..n {
            // A reachable target: FK of a random configuration; seed: a perturbation of it.
            let q: Joints =
                std::array::from_fn(|j| rng.random_range(r.limits.q_min[j]..r.limits.q_max[j]));
            let seed: Joints = std::array::from_fn(|j| q[j] + rng.random_range(-0.3..0.3));
            let target = IkTarget::Pose(r.tcp(&q));
            let s = solve(&r, &e, &target, &seed, None, &IkConfig::default()).unwrap();
            assert!(e.contains(&s.q, 0.0));
            if s.converged {
                solved += 1;
                let t = r.tcp(&s.q);
                assert!((t.translation.vector - r.tcp(&q).translation.vector).norm() < 1e-4);
            }
        }
        assert!(solved >= 90, "{solved}/{n}");
    }

    #[test]
    fn locked_joints_hold_and_level_targets_are_met() {
        let r = Robot::panda().unwrap();
        let e = Embodiment::from_failures(
            &[JointFailure::Locked {
                joint: 0,
                angle: 0.3,
            }],
            &r.limits,
        )
        .unwrap();
        let mut seed = READY;
        seed[0] = 0.3;
        let p = r.tcp(&seed).translation.vector;
        let s = solve_level(
            &r,
            &e,
            [p.x + 0.05, p.y - 0.03, p.z - 0.02],
            0.2,
            &seed,
            &IkConfig::default(),
        )
        .unwrap();
        assert_eq!(s.q[0], 0.3);
        let t = r.tcp(&s.q);
        assert!(tilt_of(&t.rotation) < 1e-3);
        assert!((yaw_of(&t.rotation) - 0.2).abs() < 1e-3);
        assert!((t.translation.z - (p.z - 0.02)).abs() < 1e-4);
    }

    #[test]
    fn projection_keeps_the_height_and_levels_the_gripper() {
        let r = Robot::panda().unwrap();
        let e = Embodiment::from_failures(
            &[JointFailure::Locked {
                joint: 3,
                angle: -2.2,
            }],
            &r.limits,
        )
        .unwrap();
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(8);
        let mut ok = 0;
        for _ in 0..50 {
            let q: Joints = std::array::from_fn(|j| {
                if e.is_locked(j) {
                    e.q_min[j]
                } else {
                    rng.random_range(e.q_min[j]..e.q_max[j])
                }
            });
            let z = r.tcp(&q).translation.z;
            if let Ok(p) = project_to_level(&r, &e, &q, &IkConfig::default()) {
                ok += 1;
                assert_eq!(p.q[3], -2.2);
                let t = r.tcp(&p.q);
                assert!((t.translation.z - z).abs() < 1e-4);
                assert!(tilt_of(&t.rotation) < 1e-3);
                assert!((p.position[2] - z).abs() < 1e-4);
            }
        }
        assert!(ok >= 30, "{ok}/50 projections");
    }

    #[test]
    fn bad_input_is_refused() {
        let r = Robot::panda().unwrap();
        let e = Embodiment::nominal(&r.limits);
        let mut seed = READY;
        seed[4] = f64::NAN;
        let err = solve(
            &r,
            &e,
            &IkTarget::Level { z: 0.3 },
            &seed,
            None,
            &IkConfig::default(),
        )
        .unwrap_err();
        assert!(
            matches!(err, IkError::BadSeed { joint: 4, value } if value.is_nan()),
            "{err}"
        );
        let err = solve(
            &r,
            &e,
            &IkTarget::Level { z: f64::INFINITY },
            &READY,
            None,
            &IkConfig::default(),
        );
        assert_eq!(err, Err(IkError::BadTarget));
        // Unreachable: 2 m above the base.
        let err =
            solve_level(&r, &e, [0.0, 0.0, 2.0], 0.0, &READY, &IkConfig::default()).unwrap_err();
        assert!(
            matches!(err, IkError::NotConverged { position_error, .. } if position_error > 0.5),
            "{err}"
        );
    }
}
