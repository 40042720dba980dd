//! Forward kinematics, the geometric Jacobian and manipulability.

use super::{DOF, Joints, Robot, Transform};
use nalgebra::{Matrix3, Matrix6x1, OMatrix, Rotation3, U6, U7, Vector3};

/// The world frames of the moving links: index 0 is the base (`world_from_link0`, identity), index i
/// is `world_from_link_i`, the child of actuated joint i.
#[derive(Debug, Clone, Copy)]
pub struct Frames {
    pub world_from_moving: [Transform; DOF + 1],
}

/// A frame's pose as the `fk` command prints it: position in metres and rotation matrix (world from
/// frame). Requests carry poses as [`deft_core::pose::Pose`] (unit quaternion).
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct MatrixPose {
    pub position: [f64; 3],
    /// Row-major rotation matrix.
    pub rotation: [[f64; 3]; 3],
}

impl From<&Transform> for MatrixPose {
    fn from(t: &Transform) -> Self {
        let r = t.rotation.matrix();
        MatrixPose {
            position: [t.translation.x, t.translation.y, t.translation.z],
            rotation: [
                [r[(0, 0)], r[(0, 1)], r[(0, 2)]],
                [r[(1, 0)], r[(1, 1)], r[(1, 2)]],
                [r[(2, 0)], r[(2, 1)], r[(2, 2)]],
            ],
        }
    }
}

/// Rotation by `q` about +z, written out (the common case: every Panda joint axis is +z).
#[inline]
fn rot_z(q: f64) -> Rotation3<f64> {
    let (s, c) = q.sin_cos();
    Rotation3::from_matrix_unchecked(Matrix3::new(c, -s, 0.0, s, c, 0.0, 0.0, 0.0, 1.0))
}

/// The rotation vector (axis × angle, angle in [0, π]) of a rotation matrix, robust to the rounding of
/// products of rotations: nalgebra's `Rotation3::angle` takes `acos((tr − 1)/2)` unclamped, which is NaN
/// when rounding pushes the trace past 3; here the angle is `atan2(sin, cos)` from the skew part and the
/// trace, with a quaternion fallback near π where the skew part vanishes.
pub fn rotation_vector(r: &Matrix3<f64>) -> Vector3<f64> {
    let v = Vector3::new(
        r[(2, 1)] - r[(1, 2)],
        r[(0, 2)] - r[(2, 0)],
        r[(1, 0)] - r[(0, 1)],
    );
    let sin = 0.5 * v.norm();
    let cos = 0.5 * (r.trace() - 1.0);
    if sin < 1e-6 {
        if cos > 0.0 {
            // θ ≈ sin θ: first order.
            return 0.5 * v;
        }
        let q = nalgebra::UnitQuaternion::from_matrix(r);
        return q.scaled_axis();
    }
    let theta = sin.atan2(cos);
    v * (theta / (2.0 * sin))
}

impl Robot {
    /// World frames of every moving link at configuration `q`.
    pub fn frames(&self, q: &Joints) -> Frames {
        let mut f = [Transform::identity(); DOF + 1];
        for (i, j) in self.joints.iter().enumerate() {
            let rot = if j.axis_is_z {
                rot_z(q[i])
            } else {
                Rotation3::from_axis_angle(&j.axis, q[i])
            };
            f[i + 1] = f[i] * j.origin * Transform::from_parts(Default::default(), rot);
        }
        Frames {
            world_from_moving: f,
        }
    }

    /// `world_from_link` of link index `link` given the moving frames.
    #[inline]
    pub fn link_pose(&self, frames: &Frames, link: usize) -> Transform {
        let l = &self.links[link];
        frames.world_from_moving[l.moving_frame] * l.moving_from_link
    }

    /// `world_from_tcp`: the hand's tool centre point.
    pub fn tcp(&self, q: &Joints) -> Transform {
        self.link_pose(&self.frames(q), self.tcp)
    }

    /// `world_from_flange`.
    pub fn flange(&self, q: &Joints) -> Transform {
        self.link_pose(&self.frames(q), self.flange)
    }

    /// Link index of the TCP frame.
    pub fn tcp_link(&self) -> usize {
        self.tcp
    }

    /// Link index of the flange frame.
    pub fn flange_link(&self) -> usize {
        self.flange
    }

    /// The 6×7 geometric Jacobian of `link` (rows: linear velocity, then angular velocity, in the world
    /// frame), at the link frame's origin.
    pub fn jacobian(&self, q: &Joints, link: usize) -> OMatrix<f64, U6, U7> {
        let frames = self.frames(q);
        self.jacobian_from_frames(&frames, link)
    }

    /// As [`Robot::jacobian`], reusing frames already computed.
    pub fn jacobian_from_frames(&self, frames: &Frames, link: usize) -> OMatrix<f64, U6, U7> {
        let p = self.link_pose(frames, link).translation.vector;
        let last = self.links[link].moving_frame;
        let mut jac = OMatrix::<f64, U6, U7>::zeros();
        for (i, j) in self.joints.iter().enumerate().take(last) {
            // The joint rotates its child frame about its axis through the child's origin.
            let child = &frames.world_from_moving[i + 1];
            let z: Vector3<f64> = child.rotation * j.axis.into_inner();
            let o = child.translation.vector;
            let v = z.cross(&(p - o));
            jac.set_column(i, &Matrix6x1::new(v.x, v.y, v.z, z.x, z.y, z.z));
        }
        jac
    }

    /// Yoshikawa manipulability sqrt(det(J Jᵀ)) of the full 6×7 Jacobian of `link`.
    pub fn manipulability(&self, q: &Joints, link: usize) -> f64 {
        let j = self.jacobian(q, link);
        (j * j.transpose()).determinant().max(0.0).sqrt()
    }

    /// Manipulability of the translational 3×7 part.
    pub fn translational_manipulability(&self, q: &Joints, link: usize) -> f64 {
        let j = self.jacobian(q, link);
        let jt = j.fixed_rows::<3>(0);
        (jt * jt.transpose()).determinant().max(0.0).sqrt()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::f64::consts::PI;

    fn close(a: [f64; 3], b: [f64; 3], tol: f64) -> bool {
        (0..3).all(|i| (a[i] - b[i]).abs() < tol)
    }

    // Reference values from shared/panda/PANDA.md.
    const CASES: [(Joints, [f64; 3], [f64; 3]); 3] = [
        (
            [
                0.0,
                -PI / 4.0,
                0.0,
                -3.0 * PI / 4.0,
                0.0,
                PI / 2.0,
                PI / 4.0,
            ],
            [0.30689, 0.0, 0.59028],
            [0.30689, 0.0, 0.48688],
        ),
        (
            [0.0, 0.0, 0.0, -0.0698, 0.0, 0.0, 0.0],
            [0.10731, 0.0, 0.92494],
            [0.10009, 0.0, 0.82179],
        ),
        (
            [0.3, -0.2, 0.5, -1.8, 0.4, 1.9, -0.6],
            [0.32956, 0.41642, 0.64319],
            [0.32889, 0.45728, 0.54821],
        ),
    ];

    #[test]
    fn fk_matches_reference_values() {
        let r = Robot::panda().unwrap();
        for (q, flange, tcp) in CASES {
            let f = MatrixPose::from(&r.flange(&q));
            let t = MatrixPose::from(&r.tcp(&q));
            assert!(
                close(f.position, flange, 1e-4),
                "flange {:?} vs {:?}",
                f.position,
                flange
            );
            assert!(
                close(t.position, tcp, 1e-4),
                "tcp {:?} vs {:?}",
                t.position,
                tcp
            );
        }
    }

    #[test]
    fn ready_pose_points_the_gripper_down() {
        let r = Robot::panda().unwrap();
        let t = r.tcp(&CASES[0].0);
        let expected = Matrix3::new(1.0, 0.0, 0.0, 0.0, -1.0, 0.0, 0.0, 0.0, -1.0);
        assert!(
            (t.rotation.matrix() - expected).norm() < 1e-4,
            "{}",
            t.rotation.matrix()
        );
    }

    #[test]
    fn manipulability_at_ready_matches_reference() {
        let r = Robot::panda().unwrap();
        let q = CASES[0].0;
        let (flange, tcp) = (r.flange_link(), r.tcp_link());
        assert!((r.manipulability(&q, flange) - 0.0802).abs() < 1e-3);
        assert!((r.manipulability(&q, tcp) - 0.0802).abs() < 1e-3);
        assert!((r.translational_manipulability(&q, flange) - 0.0764).abs() < 1e-3);
        assert!((r.translational_manipulability(&q, tcp) - 0.0803).abs() < 1e-3);
    }

    #[test]
    fn rotation_vector_is_finite_and_exact() {
        for (axis, angle) in [
            (Vector3::z(), 0.3),
            (Vector3::new(1.0, 2.0, -0.5).normalize(), 2.9),
            (Vector3::x(), 1e-9),
            (Vector3::y(), PI - 1e-9),
        ] {
            let r = Rotation3::from_axis_angle(&nalgebra::Unit::new_normalize(axis), angle);
            let v = rotation_vector(r.matrix());
            assert!(
                (v - axis * angle).norm() < 1e-6
                    || (angle > 3.0 && (v + axis * angle).norm() < 1e-6),
                "{axis} {angle}: {v}"
            );
        }
        // A rounded identity whose trace exceeds 3: nalgebra's angle() is NaN here, ours is ~0.
        let m = Matrix3::new(
            1.0 + 1e-15,
            1e-17,
            0.0,
            -1e-17,
            1.0 + 1e-15,
            0.0,
            0.0,
            0.0,
            1.0 + 1e-15,
        );
        assert!(rotation_vector(&m).norm() < 1e-12);
    }

    #[test]
    fn jacobian_matches_finite_differences() {
        let r = Robot::panda().unwrap();
        let q = CASES[2].0;
        let tcp = r.tcp_link();
        let j = r.jacobian(&q, tcp);
        let h = 1e-6;
        for i in 0..DOF {
            let mut qp = q;
            qp[i] += h;
            let mut qm = q;
            qm[i] -= h;
            let (tp, tm) = (r.tcp(&qp), r.tcp(&qm));
            let dp = (tp.translation.vector - tm.translation.vector) / (2.0 * h);
            // Angular part: vee of (R' Rᵀ).
            let dr = (tp.rotation.matrix() - tm.rotation.matrix()) / (2.0 * h);
            let w = dr * r.tcp(&q).rotation.matrix().transpose();
            let omega = Vector3::new(w[(2, 1)], w[(0, 2)], w[(1, 0)]);
            for k in 0..3 {
                assert!((j[(k, i)] - dp[k]).abs() < 1e-6, "linear {k},{i}");
                assert!((j[(k + 3, i)] - omega[k]).abs() < 1e-6, "angular {k},{i}");
            }
        }
    }
}
