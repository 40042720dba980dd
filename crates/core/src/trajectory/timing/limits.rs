//! The per-joint limits a timing works under, checked once.

// Joint-indexed loops over several parallel arrays read clearer with an index.
#![allow(clippy::needless_range_loop)]

use super::TimingError;
use crate::embodiment::Embodiment;
use crate::robot::{DOF, Joints, NominalLimits};

/// Per-joint limits of a timing: the velocity range (asymmetric and one-sided ranges allowed: a joint
/// whose range is `[0, v]` never moves negative), the symmetric acceleration limit and the jerk limit.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct JointLimits {
    /// Lowest velocity per joint, rad/s (≤ 0).
    pub qd_min: Joints,
    /// Highest velocity per joint, rad/s (≥ 0).
    pub qd_max: Joints,
    /// `|q̈| ≤ qdd_max` per joint, rad/s² (positive, finite).
    pub qdd_max: Joints,
    /// `|q⃛| ≤ jerk_max` per joint, rad/s³ (positive; infinite: none). The time-optimal retiming
    /// enforces it when finite (its moving-average window, `smooth.rs`); the minimum-jerk timings
    /// take a duration instead ([`super::min_jerk_path_limited`] averages over the same window).
    pub jerk_max: Joints,
}

impl JointLimits {
    /// A velocity range and acceleration limits; no jerk limit.
    pub fn new(qd_min: Joints, qd_max: Joints, qdd_max: Joints) -> Self {
        JointLimits {
            qd_min,
            qd_max,
            qdd_max,
            jerk_max: [f64::INFINITY; DOF],
        }
    }

    /// The robot's nominal limits: velocities `±qd_max`, its acceleration and jerk limits.
    pub fn nominal(limits: &NominalLimits) -> Self {
        JointLimits {
            qd_min: limits.qd_max.map(|v| -v),
            qd_max: limits.qd_max,
            qdd_max: limits.qdd_max,
            jerk_max: limits.jerk_max,
        }
    }

    /// Under a failure ξ: its velocity range, the nominal acceleration and jerk limits (ξ does not
    /// change those).
    pub fn for_embodiment(e: &Embodiment, limits: &NominalLimits) -> Self {
        JointLimits {
            qd_min: e.qd_min,
            qd_max: e.qd_max,
            qdd_max: limits.qdd_max,
            jerk_max: limits.jerk_max,
        }
    }

    /// What a motion solving `problem` may use: [`JointLimits::for_embodiment`] times the problem's
    /// scaling factors (velocity ranges × `scaling.velocity`, accelerations × `scaling.acceleration`,
    /// jerks × `scaling.jerk`).
    pub fn for_problem(problem: &crate::problem::Problem, limits: &NominalLimits) -> Self {
        let s = problem.scaling;
        let e = &problem.embodiment;
        JointLimits {
            qd_min: e.qd_min.map(|v| v * s.velocity),
            qd_max: e.qd_max.map(|v| v * s.velocity),
            qdd_max: limits.qdd_max.map(|a| a * s.acceleration),
            jerk_max: limits.jerk_max.map(|j| j * s.jerk),
        }
    }

    /// Every limit finite (the jerk limit may be infinite), `qd_min ≤ 0 ≤ qd_max`, `qdd_max > 0`,
    /// `jerk_max > 0`; the first violation with its joint and numbers.
    pub fn check(&self) -> Result<(), TimingError> {
        for j in 0..DOF {
            let bad = |field, value, reason| TimingError::BadLimit {
                joint: j,
                field,
                value,
                reason,
            };
            let (lo, hi, a) = (self.qd_min[j], self.qd_max[j], self.qdd_max[j]);
            if !lo.is_finite() {
                return Err(bad("qd_min", lo, "not finite"));
            }
            if !hi.is_finite() {
                return Err(bad("qd_max", hi, "not finite"));
            }
            if lo > 0.0 {
                return Err(bad("qd_min", lo, "must be ≤ 0"));
            }
            if hi < 0.0 {
                return Err(bad("qd_max", hi, "must be ≥ 0"));
            }
            if !(a.is_finite() && a > 0.0) {
                return Err(bad("qdd_max", a, "must be positive and finite"));
            }
            if self.jerk_max[j].is_nan() || self.jerk_max[j] <= 0.0 {
                return Err(bad("jerk_max", self.jerk_max[j], "must be positive"));
            }
        }
        Ok(())
    }

    /// Every segment of the polyline must move each joint in a direction its velocity range allows.
    pub(super) fn check_directions(&self, path: &[Joints]) -> Result<(), TimingError> {
        for (index, w) in path.windows(2).enumerate() {
            for j in 0..DOF {
                let delta = w[1][j] - w[0][j];
                if (delta > 0.0 && self.qd_max[j] <= 0.0) || (delta < 0.0 && self.qd_min[j] >= 0.0)
                {
                    return Err(TimingError::WrongDirection {
                        joint: j,
                        index,
                        delta,
                        qd_min: self.qd_min[j],
                        qd_max: self.qd_max[j],
                    });
                }
            }
        }
        Ok(())
    }

    /// The velocity limit of joint `j` in the direction of `dq` (0 when it may not move that way).
    #[inline]
    pub(super) fn side(&self, j: usize, dq: f64) -> f64 {
        side_limit(dq, self.qd_min[j], self.qd_max[j])
    }
}

/// The velocity limit in the direction of `dq` (0 when the joint may not move that way).
#[inline]
pub(super) fn side_limit(dq: f64, lo: f64, hi: f64) -> f64 {
    if dq > 0.0 { hi } else { -lo }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::robot::Robot;

    #[test]
    fn constructors_take_the_right_limits_and_bad_limits_are_named() {
        let r = Robot::panda().unwrap();
        let n = JointLimits::nominal(&r.limits);
        assert_eq!((n.qd_min[4], n.qd_max[4]), (-2.61, 2.61));
        assert_eq!(
            (n.qdd_max, n.jerk_max),
            (r.limits.qdd_max, r.limits.jerk_max)
        );
        assert!(n.check().is_ok());
        let mut e = Embodiment::nominal(&r.limits);
        e.qd_min[2] = 0.0;
        let l = JointLimits::for_embodiment(&e, &r.limits);
        assert_eq!((l.qd_min[2], l.qd_max[2]), (0.0, r.limits.qd_max[2]));
        assert_eq!(l.side(2, -1.0), 0.0);
        assert_eq!(l.side(2, 1.0), r.limits.qd_max[2]);
        let plain = JointLimits::new(n.qd_min, n.qd_max, n.qdd_max);
        assert!(plain.jerk_max.iter().all(|x| x.is_infinite()) && plain.check().is_ok());
        let mut bad = n;
        bad.jerk_max[5] = 0.0;
        assert!(matches!(
            bad.check(),
            Err(TimingError::BadLimit {
                joint: 5,
                field: "jerk_max",
                ..
            })
        ));
        let mut bad = n;
        bad.qd_max[1] = f64::NAN;
        assert!(matches!(
            bad.check(),
            Err(TimingError::BadLimit {
                joint: 1,
                field: "qd_max",
                ..
            })
        ));
    }
}
