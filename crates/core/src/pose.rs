//! A pose as requests carry it (proto `deft.v1.Pose`, the JSON of `--scene` files and pose goals):
//! a position in metres and a unit quaternion `x, y, z, w`, both in the robot base frame unless the
//! field says otherwise (an attached object's `pose_in_tcp`).
//!
//! [`Pose::new`] is the one place that checks a pose: three finite coordinates within
//! [`MAX_POSITION`] m of the origin each (a scene object, an attached object or a pose goal
//! 1e308 m away is a mistake, and far coordinates lose the precision of the distances), four finite quaternion
//! components whose norm is within [`QUATERNION_NORM_TOLERANCE`] of 1 (then normalised). Its error
//! names the component and carries the numbers; the service prefixes the field path.
//!
//! ```
//! use deft_core::pose::{Pose, PoseError};
//! let p = Pose::new([0.5, 0.0, 0.2], [0.0, 0.0, 0.0, 1.0]).unwrap();
//! assert_eq!(p.transform().translation.x, 0.5);
//! assert!(matches!(
//!     Pose::new([0.5, 0.0, 0.2], [0.0, 0.0, 0.0, 2.0]),
//!     Err(PoseError::QuaternionNorm { .. })
//! ));
//! ```

use crate::transform::Transform;
use nalgebra::{Quaternion, Translation3, UnitQuaternion};
use serde::{Deserialize, Serialize};

/// Largest accepted `|x|`, `|y|`, `|z|` of a pose's position, in metres.
pub const MAX_POSITION: f64 = 100.0;

/// Largest accepted `|‖q‖ − 1|` of a pose's quaternion.
pub const QUATERNION_NORM_TOLERANCE: f64 = 1e-3;

/// A validated pose: `parent_from_frame` as a position and a unit quaternion.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Pose {
    position: [f64; 3],
    /// Unit quaternion `x, y, z, w` (normalised).
    orientation: [f64; 4],
}

/// Why a pose was refused.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum PoseError {
    #[error("position has {len} values, expected 3 (x, y, z in metres)")]
    PositionLen { len: usize },
    #[error("position[{index}] is {value}, not a finite number")]
    PositionNotFinite { index: usize, value: f64 },
    #[error("position[{index}] is {value} m, outside [-{MAX_POSITION}, {MAX_POSITION}] m")]
    PositionTooFar { index: usize, value: f64 },
    #[error("orientation has {len} values, expected 4 (unit quaternion x, y, z, w)")]
    OrientationLen { len: usize },
    #[error("orientation[{index}] is {value}, not a finite number")]
    OrientationNotFinite { index: usize, value: f64 },
    #[error(
        "orientation has norm {norm}, expected a unit quaternion (norm within {QUATERNION_NORM_TOLERANCE} of 1)"
    )]
    QuaternionNorm { norm: f64 },
}

impl PoseError {
    /// The sub-field the error is about (`position`, `position[1]`, `orientation`, ...), for the
    /// service's field paths.
    pub fn field(&self) -> String {
        match self {
            PoseError::PositionLen { .. } => "position".into(),
            PoseError::PositionNotFinite { index, .. }
            | PoseError::PositionTooFar { index, .. } => {
                format!("position[{index}]")
            }
            PoseError::OrientationLen { .. } | PoseError::QuaternionNorm { .. } => {
                "orientation".into()
            }
            PoseError::OrientationNotFinite { index, .. } => format!("orientation[{index}]"),
        }
    }
}

impl Pose {
    /// The identity pose.
    pub const IDENTITY: Pose = Pose {
        position: [0.0; 3],
        orientation: [0.0, 0.0, 0.0, 1.0],
    };

    /// Checks and normalises a pose (see the module documentation).
    pub fn new(position: [f64; 3], orientation: [f64; 4]) -> Result<Pose, PoseError> {
        if let Some((index, &value)) = position.iter().enumerate().find(|(_, x)| !x.is_finite()) {
            return Err(PoseError::PositionNotFinite { index, value });
        }
        if let Some((index, &value)) = position
            .iter()
            .enumerate()
            .find(|(_, x)| x.abs() > MAX_POSITION)
        {
            return Err(PoseError::PositionTooFar { index, value });
        }
        if let Some((index, &value)) = orientation.iter().enumerate().find(|(_, x)| !x.is_finite())
        {
            return Err(PoseError::OrientationNotFinite { index, value });
        }
        let norm = orientation.iter().map(|x| x * x).sum::<f64>().sqrt();
        if (norm - 1.0).abs() > QUATERNION_NORM_TOLERANCE {
            return Err(PoseError::QuaternionNorm { norm });
        }
        Ok(Pose {
            position,
            orientation: orientation.map(|x| x / norm),
        })
    }

    /// [`Pose::new`] from slices of any length (a proto's repeated fields).
    pub fn from_slices(position: &[f64], orientation: &[f64]) -> Result<Pose, PoseError> {
        let p: [f64; 3] = position.try_into().map_err(|_| PoseError::PositionLen {
            len: position.len(),
        })?;
        let o: [f64; 4] = orientation
            .try_into()
            .map_err(|_| PoseError::OrientationLen {
                len: orientation.len(),
            })?;
        Pose::new(p, o)
    }

    /// A pose from a transform (its rotation re-orthonormalised into a quaternion).
    pub fn from_transform(t: &Transform) -> Pose {
        let q = UnitQuaternion::from_rotation_matrix(&t.rotation);
        Pose {
            position: [t.translation.x, t.translation.y, t.translation.z],
            orientation: [q.i, q.j, q.k, q.w],
        }
    }

    /// Position in metres.
    pub fn position(&self) -> [f64; 3] {
        self.position
    }

    /// Unit quaternion `x, y, z, w`.
    pub fn orientation(&self) -> [f64; 4] {
        self.orientation
    }

    /// `parent_from_frame` as the robot's transform type.
    pub fn transform(&self) -> Transform {
        let [x, y, z, w] = self.orientation;
        let q = UnitQuaternion::new_unchecked(Quaternion::new(w, x, y, z));
        Transform::from_parts(Translation3::from(self.position), q.to_rotation_matrix())
    }
}

/// The JSON shape of a pose, the same as the proto's: `{"position": [x, y, z], "orientation": [x, y,
/// z, w]}` (unchecked; [`Pose::try_from`] checks it).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PoseJson {
    pub position: Vec<f64>,
    pub orientation: Vec<f64>,
}

impl TryFrom<&PoseJson> for Pose {
    type Error = PoseError;
    fn try_from(j: &PoseJson) -> Result<Pose, PoseError> {
        Pose::from_slices(&j.position, &j.orientation)
    }
}

impl From<&Pose> for PoseJson {
    fn from(p: &Pose) -> PoseJson {
        PoseJson {
            position: p.position.to_vec(),
            orientation: p.orientation.to_vec(),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{Rotation3, Vector3};

    #[test]
    fn round_trips_through_a_transform() {
        let r = Rotation3::from_euler_angles(0.3, -0.7, 1.9);
        let t = Transform::from_parts(Translation3::new(0.4, -0.1, 0.6), r);
        let p = Pose::from_transform(&t);
        let back = p.transform();
        assert!((back.rotation.matrix() - t.rotation.matrix()).norm() < 1e-12);
        assert!((back.translation.vector - t.translation.vector).norm() < 1e-15);
        let n: f64 = p.orientation().iter().map(|x| x * x).sum();
        assert!((n - 1.0).abs() < 1e-12);
    }

    #[test]
    fn normalises_a_nearly_unit_quaternion() {
        let p = Pose::new([0.0; 3], [0.0, 0.0, 0.0, 1.0005]).unwrap();
        assert_eq!(p.orientation(), [0.0, 0.0, 0.0, 1.0]);
        // 90° about z maps x to y.
        let h = std::f64::consts::FRAC_1_SQRT_2;
        let p = Pose::new([1.0, 2.0, 3.0], [0.0, 0.0, h, h]).unwrap();
        let v = p.transform() * nalgebra::Point3::from(Vector3::x());
        assert!((v.coords - Vector3::new(1.0, 3.0, 3.0)).norm() < 1e-12);
    }

    #[test]
    fn far_positions_are_refused_by_component() {
        assert!(Pose::new([100.0, -100.0, 0.0], [0.0, 0.0, 0.0, 1.0]).is_ok());
        let e = Pose::new([0.0, 1e308, 0.0], [0.0, 0.0, 0.0, 1.0]).unwrap_err();
        assert_eq!(
            e,
            PoseError::PositionTooFar {
                index: 1,
                value: 1e308
            }
        );
        assert_eq!(e.field(), "position[1]");
        assert!(e.to_string().contains("[-100, 100] m"), "{e}");
    }

    #[test]
    fn refusals_name_the_component_and_the_numbers() {
        let e = Pose::from_slices(&[0.0, 0.0], &[0.0, 0.0, 0.0, 1.0]).unwrap_err();
        assert_eq!(e, PoseError::PositionLen { len: 2 });
        assert_eq!(e.field(), "position");
        let e = Pose::new([0.0, f64::NAN, 0.0], [0.0, 0.0, 0.0, 1.0]).unwrap_err();
        assert_eq!(e.field(), "position[1]");
        let e = Pose::new([0.0; 3], [0.0, 0.0, 0.0, 0.99]).unwrap_err();
        assert_eq!(e.field(), "orientation");
        assert!(e.to_string().contains("0.99"), "{e}");
        let e = Pose::from_slices(&[0.0; 3], &[1.0]).unwrap_err();
        assert_eq!(e, PoseError::OrientationLen { len: 1 });
        let e = Pose::new([0.0; 3], [0.0, f64::INFINITY, 0.0, 1.0]).unwrap_err();
        assert_eq!(e.field(), "orientation[1]");
    }

    #[test]
    fn json_has_the_proto_shape() {
        let j: PoseJson =
            serde_json::from_str(r#"{"position":[1,2,3],"orientation":[0,0,0,1]}"#).unwrap();
        let p = Pose::try_from(&j).unwrap();
        assert_eq!(p.position(), [1.0, 2.0, 3.0]);
        assert_eq!(PoseJson::from(&p), j);
        assert!(serde_json::from_str::<PoseJson>(r#"{"position":[1,2,3]}"#).is_err());
    }
}
