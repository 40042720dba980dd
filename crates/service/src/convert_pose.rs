//! Proto ↔ domain conversion of [`deft_core::pose::Pose`] (messages that hold poses convert them
//! through [`pose`]).

use super::convert_base::Violations;
use super::error::Violation;
use super::pb;
use deft_core::pose::Pose;

/// A pose: 3 finite position values, a quaternion of norm within 1e-3 of 1. The violation's field is
/// `field.position`, `field.orientation[3]`, ...; a missing message (`None`) is refused as `field`.
pub fn pose(field: &str, p: Option<&pb::Pose>) -> Result<Pose, Violations> {
    let Some(pb::Pose {
        position,
        orientation,
    }) = p
    else {
        return Err(vec![Violation::new(field, "is required (a pose)")]);
    };
    Pose::from_slices(position, orientation).map_err(|e| {
        vec![Violation::new(
            format!("{field}.{}", e.field()),
            e.to_string(),
        )]
    })
}

/// The proto form of a pose.
pub fn pose_to_pb(p: &Pose) -> pb::Pose {
    pb::Pose {
        position: p.position().to_vec(),
        orientation: p.orientation().to_vec(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_the_sub_field() {
        let bad = pb::Pose {
            position: vec![0.0, 0.0, 0.0],
            orientation: vec![0.0, 0.0, 0.0, 0.5],
        };
        let e = pose("problem.pose_goal.pose", Some(&bad)).unwrap_err();
        assert_eq!(e[0].field, "problem.pose_goal.pose.orientation");
        assert!(e[0].reason.contains("0.5"), "{}", e[0].reason);
        let e = pose("scene.objects[2].pose", None).unwrap_err();
        assert_eq!(e[0].field, "scene.objects[2].pose");
        let ok = pb::Pose {
            position: vec![0.1, 0.2, 0.3],
            orientation: vec![0.0, 0.0, 0.0, 1.0],
        };
        let p = pose("p", Some(&ok)).unwrap();
        assert_eq!(pose_to_pb(&p), ok);
    }
}
