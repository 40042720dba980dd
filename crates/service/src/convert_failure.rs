//! Proto → domain conversion of the failure ξ (`problem.failure`): a raw ξ (`xi.values`) or
//! per-joint failures (`joints.failures[i]`), each error named by the entry or index responsible.

use super::convert_base::{FromProto, Violations, finite, nest, one};
use super::error::Violation;
use super::pb;
use deft_core::embodiment::{Embodiment, EmbodimentError, JointFailure, XI_LEN, XiField};
use deft_core::robot::{DOF, NominalLimits};

/// Most per-joint failure entries in one request.
pub const MAX_FAILURES: usize = 64;

fn range(field: &str, r: Option<pb::Range>) -> Result<(f64, f64), Violations> {
    let Some(pb::Range { min, max }) = r else {
        return Err(one(field, "is not set"));
    };
    let mut v = Vec::new();
    finite(&format!("{field}.min"), min, &mut v);
    finite(&format!("{field}.max"), max, &mut v);
    if v.is_empty() && min > max {
        v.push(Violation::new(
            format!("{field}.min"),
            format!("min {min} is above max {max}"),
        ));
    }
    if v.is_empty() { Ok((min, max)) } else { Err(v) }
}

impl TryFrom<pb::JointFailure> for JointFailure {
    type Error = Violations;

    fn try_from(f: pb::JointFailure) -> Result<Self, Violations> {
        use pb::joint_failure::Kind;
        let pb::JointFailure { joint, kind } = f;
        let joint = joint as usize;
        if joint >= DOF {
            return Err(one(
                "joint",
                format!("is {joint}, but the robot has joints 0..{DOF}"),
            ));
        }
        let mut v = Vec::new();
        let failure = match kind {
            None => {
                return Err(one(
                    "kind",
                    "is not set: give locked_angle, position_range, velocity_range or velocity_scale",
                ));
            }
            Some(Kind::LockedAngle(angle)) => JointFailure::Locked {
                joint,
                angle: finite("locked_angle", angle, &mut v),
            },
            Some(Kind::PositionRange(r)) => {
                let (min, max) = range("position_range", Some(r))?;
                JointFailure::PositionRange { joint, min, max }
            }
            Some(Kind::VelocityRange(r)) => {
                let (min, max) = range("velocity_range", Some(r))?;
                JointFailure::VelocityRange { joint, min, max }
            }
            Some(Kind::VelocityScale(factor)) => {
                finite("velocity_scale", factor, &mut v);
                if v.is_empty() && !(0.0..=1.0).contains(&factor) {
                    v.push(Violation::new(
                        "velocity_scale",
                        format!("is {factor}, must be in [0, 1]"),
                    ));
                }
                JointFailure::VelocityScale { joint, factor }
            }
        };
        if v.is_empty() { Ok(failure) } else { Err(v) }
    }
}

fn xi_index(field: XiField, joint: usize) -> usize {
    let k = match field {
        XiField::QMin => 0,
        XiField::QMax => 1,
        XiField::QdMin => 2,
        XiField::QdMax => 3,
    };
    k * DOF + joint
}

/// The bound that excludes 0 from a velocity range: qd_min when it is above 0, else qd_max.
fn zero_side(min: f64) -> XiField {
    if min > 0.0 {
        XiField::QdMin
    } else {
        XiField::QdMax
    }
}

/// The field of a raw-ξ error, as `xi.values[k]`.
fn xi_violation(e: &EmbodimentError) -> Violation {
    let field = match *e {
        EmbodimentError::WrongLength { .. } => "xi.values".to_string(),
        EmbodimentError::NotFinite { field, joint, .. }
        | EmbodimentError::OutsideNominal { field, joint, .. } => {
            format!("xi.values[{}]", xi_index(field, joint))
        }
        EmbodimentError::MinAboveMax {
            joint, min_field, ..
        } => format!("xi.values[{}]", xi_index(min_field, joint)),
        EmbodimentError::ZeroNotInVelocityRange { joint, min, .. } => {
            format!("xi.values[{}]", xi_index(zero_side(min), joint))
        }
        EmbodimentError::UnknownJoint { .. } | EmbodimentError::BadScale { .. } => "xi".to_string(),
    };
    Violation::new(field, e.to_string())
}

/// The per-joint entry responsible for a value of ξ: the last entry on that joint that sets it.
fn entry_field(list: &[JointFailure], joint: usize, field: XiField) -> String {
    let found = list.iter().enumerate().rev().find_map(|(i, f)| {
        let sub = match (*f, field) {
            (JointFailure::Locked { joint: j, .. }, XiField::QMin | XiField::QMax)
                if j == joint =>
            {
                "locked_angle"
            }
            (JointFailure::PositionRange { joint: j, .. }, XiField::QMin) if j == joint => {
                "position_range.min"
            }
            (JointFailure::PositionRange { joint: j, .. }, XiField::QMax) if j == joint => {
                "position_range.max"
            }
            (JointFailure::VelocityRange { joint: j, .. }, XiField::QdMin) if j == joint => {
                "velocity_range.min"
            }
            (JointFailure::VelocityRange { joint: j, .. }, XiField::QdMax) if j == joint => {
                "velocity_range.max"
            }
            (JointFailure::VelocityScale { joint: j, .. }, XiField::QdMin | XiField::QdMax)
                if j == joint =>
            {
                "velocity_scale"
            }
            _ => return None,
        };
        Some(format!("joints.failures[{i}].{sub}"))
    });
    found.unwrap_or_else(|| "joints.failures".to_string())
}

fn joints_violation(e: &EmbodimentError, list: &[JointFailure]) -> Violation {
    let field = match *e {
        EmbodimentError::NotFinite { field, joint, .. }
        | EmbodimentError::OutsideNominal { field, joint, .. } => entry_field(list, joint, field),
        EmbodimentError::MinAboveMax {
            joint, min_field, ..
        } => entry_field(list, joint, min_field),
        EmbodimentError::ZeroNotInVelocityRange { joint, min, .. } => {
            entry_field(list, joint, zero_side(min))
        }
        EmbodimentError::UnknownJoint { joint } | EmbodimentError::BadScale { joint, .. } => list
            .iter()
            .position(|f| f.joint() == joint)
            .map(|i| format!("joints.failures[{i}]"))
            .unwrap_or_else(|| "joints.failures".into()),
        EmbodimentError::WrongLength { .. } => "joints".into(),
    };
    Violation::new(field, e.to_string())
}

impl FromProto<(pb::Failure, &NominalLimits)> for Embodiment {
    fn from_proto((f, limits): (pb::Failure, &NominalLimits)) -> Result<Self, Violations> {
        use pb::failure::Spec;
        let pb::Failure { spec } = f;
        match spec {
            None => Err(one(
                "",
                "sets neither xi nor joints (leave failure unset for the healthy robot)",
            )),
            Some(Spec::Xi(pb::Xi { values })) => {
                if values.len() != XI_LEN {
                    return Err(one(
                        "xi.values",
                        format!(
                            "has {} values, expected {XI_LEN} (q_min, q_max, qd_min, qd_max for {DOF} joints)",
                            values.len()
                        ),
                    ));
                }
                Embodiment::from_xi(&values, limits).map_err(|e| vec![xi_violation(&e)])
            }
            Some(Spec::Joints(pb::JointFailures { failures })) => {
                if failures.len() > MAX_FAILURES {
                    return Err(one(
                        "joints.failures",
                        format!("has {} entries, at most {MAX_FAILURES}", failures.len()),
                    ));
                }
                let mut list = Vec::with_capacity(failures.len());
                let mut v = Vec::new();
                for (i, f) in failures.into_iter().enumerate() {
                    match JointFailure::try_from(f) {
                        Ok(f) => list.push(f),
                        Err(e) => v.extend(nest(&format!("joints.failures[{i}]"))(e)),
                    }
                }
                if !v.is_empty() {
                    return Err(v);
                }
                Embodiment::from_failures(&list, limits)
                    .map_err(|e| vec![joints_violation(&e, &list)])
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use deft_core::Robot;

    fn fields(e: Violations) -> Vec<String> {
        e.into_iter().map(|v| v.field).collect()
    }

    #[test]
    fn raw_xi_errors_name_the_index() {
        let r = Robot::panda().unwrap();
        let mut xi = Embodiment::nominal(&r.limits).to_xi().to_vec();
        xi[7 + 2] = xi[2] - 0.1; // q_max[2] below q_min[2]
        let f = pb::Failure {
            spec: Some(pb::failure::Spec::Xi(pb::Xi { values: xi })),
        };
        let e = Embodiment::from_proto((f, &r.limits)).unwrap_err();
        assert_eq!(fields(e), ["xi.values[2]"]);
    }
}
