//! The failure ξ: reduced or locked position ranges and reduced (possibly one-sided) velocity ranges.
//!
//! ξ = [q_min(1..N), q_max(1..N), qd_min(1..N), qd_max(1..N)] (EVALUATION.md §1). A valid ξ has, for
//! every joint: q_min ≤ q_max inside the nominal range, qd_min ≤ 0 ≤ qd_max inside the nominal velocity
//! range. A locked joint has q_min = q_max.

use crate::robot::{DOF, Joints, NominalLimits, Robot};
use serde::{Deserialize, Serialize};

/// Length of the raw ξ vector.
pub const XI_LEN: usize = 4 * DOF;

/// Slack when comparing a value with a nominal limit, so that a ξ equal to the nominal limits read back
/// from f32 (the model space) still validates.
const NOMINAL_TOL: f64 = 1e-6;

/// Which part of ξ a value belongs to; also names the field in error messages.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum XiField {
    QMin,
    QMax,
    QdMin,
    QdMax,
}

impl std::fmt::Display for XiField {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            XiField::QMin => "q_min",
            XiField::QMax => "q_max",
            XiField::QdMin => "qd_min",
            XiField::QdMax => "qd_max",
        })
    }
}

/// Why a failure specification is invalid. Every variant names the joint (0-based) and the numbers.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum EmbodimentError {
    #[error(
        "xi has {input} values, expected {required} (q_min, q_max, qd_min, qd_max for {DOF} joints)"
    )]
    WrongLength { input: usize, required: usize },
    #[error("{field}[{joint}] is {value}, not a finite number")]
    NotFinite {
        field: XiField,
        joint: usize,
        value: f64,
    },
    #[error("joint {joint}: {min_field} {min} is above {max_field} {max}")]
    MinAboveMax {
        joint: usize,
        min_field: XiField,
        max_field: XiField,
        min: f64,
        max: f64,
    },
    #[error("{field}[{joint}] = {value} is outside the nominal range [{lo}, {hi}]")]
    OutsideNominal {
        field: XiField,
        joint: usize,
        value: f64,
        lo: f64,
        hi: f64,
    },
    #[error(
        "joint {joint}: velocity range [{min}, {max}] does not contain 0, so the joint could not stop"
    )]
    ZeroNotInVelocityRange { joint: usize, min: f64, max: f64 },
    #[error("failure names joint {joint}, but the robot has joints 0..{DOF}")]
    UnknownJoint { joint: usize },
    #[error("joint {joint}: velocity scale {factor} is not in [0, 1]")]
    BadScale { joint: usize, factor: f64 },
}

impl EmbodimentError {
    /// The field the error is about, as `q_min[3]`, for field violations.
    pub fn field(&self) -> String {
        match self {
            EmbodimentError::WrongLength { .. } => "xi".into(),
            EmbodimentError::NotFinite { field, joint, .. }
            | EmbodimentError::OutsideNominal { field, joint, .. } => format!("{field}[{joint}]"),
            EmbodimentError::MinAboveMax {
                joint, min_field, ..
            } => format!("{min_field}[{joint}]"),
            EmbodimentError::ZeroNotInVelocityRange { joint, .. } => format!("qd_min[{joint}]"),
            EmbodimentError::UnknownJoint { joint } | EmbodimentError::BadScale { joint, .. } => {
                format!("failures[joint={joint}]")
            }
        }
    }
}

/// One joint's failure, as a cell controller describes it.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(tag = "type", rename_all = "snake_case")]
pub enum JointFailure {
    /// The joint cannot move: held at `angle`.
    Locked { joint: usize, angle: f64 },
    /// The joint's position range is reduced to [min, max].
    PositionRange { joint: usize, min: f64, max: f64 },
    /// The joint's velocity range is reduced to [min, max] (min ≤ 0 ≤ max; one-sided when one is 0).
    VelocityRange { joint: usize, min: f64, max: f64 },
    /// The joint's velocity limit is scaled by `factor` ∈ [0, 1] in both directions.
    VelocityScale { joint: usize, factor: f64 },
}

impl JointFailure {
    /// The joint the failure applies to.
    pub fn joint(&self) -> usize {
        match *self {
            JointFailure::Locked { joint, .. }
            | JointFailure::PositionRange { joint, .. }
            | JointFailure::VelocityRange { joint, .. }
            | JointFailure::VelocityScale { joint, .. } => joint,
        }
    }
}

/// A validated failure ξ.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Embodiment {
    pub q_min: Joints,
    pub q_max: Joints,
    pub qd_min: Joints,
    pub qd_max: Joints,
}

impl Embodiment {
    /// The healthy robot: the nominal limits.
    pub fn nominal(limits: &NominalLimits) -> Self {
        Embodiment {
            q_min: limits.q_min,
            q_max: limits.q_max,
            qd_min: limits.qd_max.map(|v| -v),
            qd_max: limits.qd_max,
        }
    }

    /// From a raw ξ vector of length 4N, validated.
    ///
    /// ```
    /// use deft_core::{embodiment::Embodiment, robot::Robot};
    /// let robot = Robot::panda().unwrap();
    /// let mut xi = Embodiment::nominal(&robot.limits).to_xi().to_vec();
    /// xi[3] = -2.0; // q_min of joint 4
    /// xi[7 + 3] = -2.0; // q_max of joint 4: locked at -2.0
    /// let e = Embodiment::from_xi(&xi, &robot.limits).unwrap();
    /// assert!(e.is_locked(3));
    /// xi.pop();
    /// assert!(Embodiment::from_xi(&xi, &robot.limits).is_err());
    /// ```
    pub fn from_xi(xi: &[f64], limits: &NominalLimits) -> Result<Self, EmbodimentError> {
        if xi.len() != XI_LEN {
            return Err(EmbodimentError::WrongLength {
                input: xi.len(),
                required: XI_LEN,
            });
        }
        let part = |k: usize| -> Joints { std::array::from_fn(|j| xi[k * DOF + j]) };
        let e = Embodiment {
            q_min: part(0),
            q_max: part(1),
            qd_min: part(2),
            qd_max: part(3),
        };
        e.validate(limits)?;
        Ok(e)
    }

    /// The nominal robot with the given per-joint failures applied in order, validated.
    pub fn from_failures(
        failures: &[JointFailure],
        limits: &NominalLimits,
    ) -> Result<Self, EmbodimentError> {
        let mut e = Embodiment::nominal(limits);
        for f in failures {
            let j = f.joint();
            if j >= DOF {
                return Err(EmbodimentError::UnknownJoint { joint: j });
            }
            match *f {
                JointFailure::Locked { angle, .. } => {
                    e.q_min[j] = angle;
                    e.q_max[j] = angle;
                }
                JointFailure::PositionRange { min, max, .. } => {
                    e.q_min[j] = min;
                    e.q_max[j] = max;
                }
                JointFailure::VelocityRange { min, max, .. } => {
                    e.qd_min[j] = min;
                    e.qd_max[j] = max;
                }
                JointFailure::VelocityScale { factor, .. } => {
                    if !(0.0..=1.0).contains(&factor) {
                        return Err(EmbodimentError::BadScale { joint: j, factor });
                    }
                    e.qd_min[j] = -limits.qd_max[j] * factor;
                    e.qd_max[j] = limits.qd_max[j] * factor;
                }
            }
        }
        e.validate(limits)?;
        Ok(e)
    }

    /// Check EVALUATION.md §1; the first violation found is returned.
    pub fn validate(&self, limits: &NominalLimits) -> Result<(), EmbodimentError> {
        for j in 0..DOF {
            for (field, v) in [
                (XiField::QMin, self.q_min[j]),
                (XiField::QMax, self.q_max[j]),
                (XiField::QdMin, self.qd_min[j]),
                (XiField::QdMax, self.qd_max[j]),
            ] {
                if !v.is_finite() {
                    return Err(EmbodimentError::NotFinite {
                        field,
                        joint: j,
                        value: v,
                    });
                }
            }
            if self.q_min[j] > self.q_max[j] {
                return Err(EmbodimentError::MinAboveMax {
                    joint: j,
                    min_field: XiField::QMin,
                    max_field: XiField::QMax,
                    min: self.q_min[j],
                    max: self.q_max[j],
                });
            }
            if self.qd_min[j] > self.qd_max[j] {
                return Err(EmbodimentError::MinAboveMax {
                    joint: j,
                    min_field: XiField::QdMin,
                    max_field: XiField::QdMax,
                    min: self.qd_min[j],
                    max: self.qd_max[j],
                });
            }
            let (lo, hi) = (limits.q_min[j], limits.q_max[j]);
            for (field, v) in [
                (XiField::QMin, self.q_min[j]),
                (XiField::QMax, self.q_max[j]),
            ] {
                if v < lo - NOMINAL_TOL || v > hi + NOMINAL_TOL {
                    return Err(EmbodimentError::OutsideNominal {
                        field,
                        joint: j,
                        value: v,
                        lo,
                        hi,
                    });
                }
            }
            let (lo, hi) = (-limits.qd_max[j], limits.qd_max[j]);
            for (field, v) in [
                (XiField::QdMin, self.qd_min[j]),
                (XiField::QdMax, self.qd_max[j]),
            ] {
                if v < lo - NOMINAL_TOL || v > hi + NOMINAL_TOL {
                    return Err(EmbodimentError::OutsideNominal {
                        field,
                        joint: j,
                        value: v,
                        lo,
                        hi,
                    });
                }
            }
            if self.qd_min[j] > 0.0 || self.qd_max[j] < 0.0 {
                return Err(EmbodimentError::ZeroNotInVelocityRange {
                    joint: j,
                    min: self.qd_min[j],
                    max: self.qd_max[j],
                });
            }
        }
        Ok(())
    }

    /// The raw ξ vector.
    pub fn to_xi(&self) -> [f64; XI_LEN] {
        let mut xi = [0.0; XI_LEN];
        xi[..DOF].copy_from_slice(&self.q_min);
        xi[DOF..2 * DOF].copy_from_slice(&self.q_max);
        xi[2 * DOF..3 * DOF].copy_from_slice(&self.qd_min);
        xi[3 * DOF..].copy_from_slice(&self.qd_max);
        xi
    }

    /// Whether joint `j` is locked (zero-width position range).
    pub fn is_locked(&self, j: usize) -> bool {
        self.q_max[j] - self.q_min[j] <= 1e-9
    }

    /// Joints whose limits differ from the nominal ones.
    pub fn failed_joints(&self, limits: &NominalLimits) -> Vec<usize> {
        let nominal = Embodiment::nominal(limits);
        (0..DOF)
            .filter(|&j| {
                (self.q_min[j] - nominal.q_min[j]).abs() > NOMINAL_TOL
                    || (self.q_max[j] - nominal.q_max[j]).abs() > NOMINAL_TOL
                    || (self.qd_min[j] - nominal.qd_min[j]).abs() > NOMINAL_TOL
                    || (self.qd_max[j] - nominal.qd_max[j]).abs() > NOMINAL_TOL
            })
            .collect()
    }

    /// Whether configuration `q` lies inside ξ's position ranges (with `tol` rad of slack).
    pub fn contains(&self, q: &Joints, tol: f64) -> bool {
        (0..DOF).all(|j| q[j] >= self.q_min[j] - tol && q[j] <= self.q_max[j] + tol)
    }

    /// The first joint of `q` outside ξ, with its value, for error messages.
    pub fn first_violation(&self, q: &Joints, tol: f64) -> Option<(usize, f64, f64, f64)> {
        (0..DOF)
            .find(|&j| q[j] < self.q_min[j] - tol || q[j] > self.q_max[j] + tol)
            .map(|j| (j, q[j], self.q_min[j], self.q_max[j]))
    }

    /// Clamp `q` into ξ's position ranges.
    pub fn clamp(&self, q: &Joints) -> Joints {
        std::array::from_fn(|j| q[j].clamp(self.q_min[j], self.q_max[j]))
    }
}

/// The model's normalized space (DESIGN.md §4): position `2 (q − q_lo)/(q_hi − q_lo) − 1`, velocity
/// `qd / qd_max`, with the robot's nominal limits (or the model card's, which must agree).
#[derive(Debug, Clone, PartialEq)]
pub struct Normalization {
    pub q_lo: Joints,
    pub q_hi: Joints,
    pub qd_max: Joints,
}

impl Normalization {
    pub fn from_limits(limits: &NominalLimits) -> Self {
        Normalization {
            q_lo: limits.q_min,
            q_hi: limits.q_max,
            qd_max: limits.qd_max,
        }
    }

    #[inline]
    pub fn position(&self, j: usize, q: f64) -> f64 {
        2.0 * (q - self.q_lo[j]) / (self.q_hi[j] - self.q_lo[j]) - 1.0
    }

    #[inline]
    pub fn position_inv(&self, j: usize, x: f64) -> f64 {
        self.q_lo[j] + (x + 1.0) * 0.5 * (self.q_hi[j] - self.q_lo[j])
    }

    #[inline]
    pub fn velocity(&self, j: usize, qd: f64) -> f64 {
        qd / self.qd_max[j]
    }

    #[inline]
    pub fn velocity_inv(&self, j: usize, x: f64) -> f64 {
        x * self.qd_max[j]
    }

    /// ξ in the model's space, as f32 (the ONNX `embodiment` input).
    pub fn embodiment(&self, e: &Embodiment) -> [f32; XI_LEN] {
        let mut out = [0.0f32; XI_LEN];
        for j in 0..DOF {
            out[j] = self.position(j, e.q_min[j]) as f32;
            out[DOF + j] = self.position(j, e.q_max[j]) as f32;
            out[2 * DOF + j] = self.velocity(j, e.qd_min[j]) as f32;
            out[3 * DOF + j] = self.velocity(j, e.qd_max[j]) as f32;
        }
        out
    }
}

impl Robot {
    /// The model-space normalization of this robot.
    pub fn normalization(&self) -> Normalization {
        Normalization::from_limits(&self.limits)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn limits() -> NominalLimits {
        Robot::panda().unwrap().limits
    }

    #[test]
    fn nominal_round_trips_through_xi() {
        let l = limits();
        let e = Embodiment::nominal(&l);
        let back = Embodiment::from_xi(&e.to_xi(), &l).unwrap();
        assert_eq!(e, back);
        assert!(e.failed_joints(&l).is_empty());
    }

    #[test]
    fn per_joint_failures_apply() {
        let l = limits();
        let e = Embodiment::from_failures(
            &[
                JointFailure::Locked {
                    joint: 3,
                    angle: -2.59,
                },
                JointFailure::PositionRange {
                    joint: 0,
                    min: -1.0,
                    max: 0.5,
                },
                JointFailure::VelocityRange {
                    joint: 4,
                    min: 0.0,
                    max: 1.0,
                },
                JointFailure::VelocityScale {
                    joint: 6,
                    factor: 0.25,
                },
            ],
            &l,
        )
        .unwrap();
        assert!(e.is_locked(3));
        assert_eq!(e.q_min[3], -2.59);
        assert_eq!((e.q_min[0], e.q_max[0]), (-1.0, 0.5));
        assert_eq!((e.qd_min[4], e.qd_max[4]), (0.0, 1.0));
        assert!((e.qd_max[6] - 2.61 * 0.25).abs() < 1e-12);
        assert_eq!(e.failed_joints(&l), vec![0, 3, 4, 6]);
    }

    #[test]
    fn malformed_failures_get_precise_errors() {
        let l = limits();
        let nominal = Embodiment::nominal(&l).to_xi();
        let with = |k: usize, v: f64| {
            let mut xi = nominal;
            xi[k] = v;
            Embodiment::from_xi(&xi, &l).unwrap_err()
        };
        assert_eq!(
            Embodiment::from_xi(&nominal[..27], &l).unwrap_err(),
            EmbodimentError::WrongLength {
                input: 27,
                required: 28
            }
        );
        assert!(matches!(
            with(2, f64::NAN),
            EmbodimentError::NotFinite {
                field: XiField::QMin,
                joint: 2,
                ..
            }
        ));
        assert!(matches!(
            with(7 + 1, f64::INFINITY),
            EmbodimentError::NotFinite {
                field: XiField::QMax,
                joint: 1,
                ..
            }
        ));
        // q_min above q_max on joint 0.
        let mut xi = nominal;
        xi[0] = 1.0;
        xi[7] = 0.5;
        assert!(matches!(
            Embodiment::from_xi(&xi, &l).unwrap_err(),
            EmbodimentError::MinAboveMax {
                joint: 0,
                min_field: XiField::QMin,
                min: 1.0,
                max: 0.5,
                ..
            }
        ));
        // Outside the nominal range.
        let e = with(3, -3.2);
        assert!(matches!(
            e,
            EmbodimentError::OutsideNominal {
                field: XiField::QMin,
                joint: 3,
                value: -3.2,
                ..
            }
        ));
        assert_eq!(e.field(), "q_min[3]");
        // Zero outside the velocity range.
        let mut xi = nominal;
        xi[14 + 5] = 0.5;
        xi[21 + 5] = 1.0;
        let e = Embodiment::from_xi(&xi, &l).unwrap_err();
        assert_eq!(
            e,
            EmbodimentError::ZeroNotInVelocityRange {
                joint: 5,
                min: 0.5,
                max: 1.0
            }
        );
        assert!(e.to_string().contains("does not contain 0"));
        assert!(matches!(
            Embodiment::from_failures(
                &[JointFailure::Locked {
                    joint: 7,
                    angle: 0.0
                }],
                &l
            ),
            Err(EmbodimentError::UnknownJoint { joint: 7 })
        ));
        assert!(matches!(
            Embodiment::from_failures(
                &[JointFailure::VelocityScale {
                    joint: 1,
                    factor: 1.5
                }],
                &l
            ),
            Err(EmbodimentError::BadScale { joint: 1, .. })
        ));
    }

    #[test]
    fn normalization_round_trips_and_maps_nominal_to_unit_box() {
        let r = Robot::panda().unwrap();
        let n = r.normalization();
        let xi = n.embodiment(&Embodiment::nominal(&r.limits));
        for j in 0..DOF {
            assert!((xi[j] + 1.0).abs() < 1e-6 && (xi[DOF + j] - 1.0).abs() < 1e-6);
            assert!((xi[2 * DOF + j] + 1.0).abs() < 1e-6 && (xi[3 * DOF + j] - 1.0).abs() < 1e-6);
            let q = 0.3 * r.limits.q_min[j] + 0.7 * r.limits.q_max[j];
            assert!((n.position_inv(j, n.position(j, q)) - q).abs() < 1e-12);
            assert!((n.velocity_inv(j, n.velocity(j, 0.7)) - 0.7).abs() < 1e-12);
        }
    }
}
