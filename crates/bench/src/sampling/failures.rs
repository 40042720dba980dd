//! The failure distribution of EVALUATION.md §3.
//!
//! - **k**, the number of failed joints: P(k = 1) = 0.5; each further k half as likely as the one
//!   before, the remaining 0.5 shared so that P sums to 1: P(k) = 0.5 · 2^−(k−2) / (63/32) for
//!   k = 2..7, i.e. 0.5, 0.254, 0.127, 0.063, 0.032, 0.016, 0.008 ([`k_probabilities`]).
//! - **which joints**: uniformly without replacement (partial Fisher–Yates).
//! - **type** of the condition, for all its joints: angle, velocity or both, equally likely.
//! - **angle failure** of a joint: locked with probability `lock_share` (default 0.25) at an angle
//!   uniform in the nominal range; otherwise its range is reduced to a width uniform in
//!   `width_fraction` (default 5 %–95 %) of the nominal width, placed uniformly inside it.
//! - **velocity failure** of a joint: the limit is scaled by a factor uniform in `velocity_fraction`
//!   (default 5 %–95 %); with probability `one_sided_share` (default 0.25) the range is one-sided,
//!   [0, f·v] or [−f·v, 0] with equal probability, otherwise [−f·v, f·v].

use deft_core::embodiment::{Embodiment, JointFailure};
use deft_core::robot::{DOF, NominalLimits};
use deft_core::seed::uniform;
use rand::{Rng, RngExt};
use serde::{Deserialize, Serialize};

/// P(k) for k = 1..7 (index k − 1): P(1) = 0.5, then halving, normalized to sum to 1.
pub fn k_probabilities() -> [f64; DOF] {
    let tail: f64 = (0..DOF - 1).map(|i| 0.5f64.powi(i as i32)).sum();
    std::array::from_fn(|i| {
        if i == 0 {
            0.5
        } else {
            0.5 * 0.5f64.powi(i as i32 - 1) / tail
        }
    })
}

/// Draw the number of failed joints.
pub fn sample_k<R: Rng + ?Sized>(rng: &mut R) -> usize {
    let p = k_probabilities();
    let u: f64 = rng.random();
    let mut acc = 0.0;
    for (i, pk) in p.iter().enumerate() {
        acc += pk;
        if u < acc {
            return i + 1;
        }
    }
    DOF
}

/// The type of a failure condition.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum FailureType {
    /// Position range reduced (a share of them locked).
    Angle,
    /// Velocity limit reduced (one-sided ranges included).
    Velocity,
    /// Both, on every failed joint.
    Both,
}

impl FailureType {
    pub const ALL: [FailureType; 3] =
        [FailureType::Angle, FailureType::Velocity, FailureType::Both];

    pub fn name(self) -> &'static str {
        match self {
            FailureType::Angle => "angle",
            FailureType::Velocity => "velocity",
            FailureType::Both => "both",
        }
    }

    pub fn has_angle(self) -> bool {
        matches!(self, FailureType::Angle | FailureType::Both)
    }

    pub fn has_velocity(self) -> bool {
        matches!(self, FailureType::Velocity | FailureType::Both)
    }
}

/// Magnitudes of the failure distribution (see the module documentation).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct FailureDistribution {
    /// Reduced range width as a fraction of the nominal width, uniform in [lo, hi].
    pub width_fraction: (f64, f64),
    /// Share of angle failures that lock the joint.
    pub lock_share: f64,
    /// Velocity limit as a fraction of the nominal one, uniform in [lo, hi].
    pub velocity_fraction: (f64, f64),
    /// Share of velocity failures with a one-sided range.
    pub one_sided_share: f64,
}

impl Default for FailureDistribution {
    fn default() -> Self {
        FailureDistribution {
            width_fraction: (0.05, 0.95),
            lock_share: 0.25,
            velocity_fraction: (0.05, 0.95),
            one_sided_share: 0.25,
        }
    }
}

/// A drawn failure condition: ξ and how it was drawn.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct FailureCondition {
    pub embodiment: Embodiment,
    pub kind: FailureType,
    /// The failed joints, in draw order.
    pub joints: Vec<usize>,
    /// The per-joint failures that make up ξ.
    pub failures: Vec<JointFailure>,
}

impl FailureCondition {
    /// Number of failed joints.
    pub fn k(&self) -> usize {
        self.joints.len()
    }

    /// The locked joints.
    pub fn locked(&self) -> Vec<usize> {
        (0..DOF).filter(|&j| self.embodiment.is_locked(j)).collect()
    }
}

/// Draw a failure condition from the evaluation distribution (EVALUATION.md §3).
pub fn sample_failure<R: Rng + ?Sized>(
    limits: &NominalLimits,
    dist: &FailureDistribution,
    rng: &mut R,
) -> FailureCondition {
    let k = sample_k(rng);
    let mut order: [usize; DOF] = std::array::from_fn(|j| j);
    for i in 0..k {
        let pick = rng.random_range(i..DOF);
        order.swap(i, pick);
    }
    let joints = order[..k].to_vec();
    let kind = FailureType::ALL[rng.random_range(0..3usize)];
    let mut e = Embodiment::nominal(limits);
    let mut failures = Vec::new();
    for &j in &joints {
        if kind.has_angle() {
            let (lo, hi) = (limits.q_min[j], limits.q_max[j]);
            if rng.random_bool(dist.lock_share) {
                let angle = uniform(rng, lo, hi);
                e.q_min[j] = angle;
                e.q_max[j] = angle;
                failures.push(JointFailure::Locked { joint: j, angle });
            } else {
                let width = uniform(rng, dist.width_fraction.0, dist.width_fraction.1) * (hi - lo);
                let min = uniform(rng, lo, hi - width);
                let max = min + width;
                e.q_min[j] = min;
                e.q_max[j] = max;
                failures.push(JointFailure::PositionRange { joint: j, min, max });
            }
        }
        if kind.has_velocity() {
            let v =
                limits.qd_max[j] * uniform(rng, dist.velocity_fraction.0, dist.velocity_fraction.1);
            let (min, max) = if rng.random_bool(dist.one_sided_share) {
                if rng.random_bool(0.5) {
                    (0.0, v)
                } else {
                    (-v, 0.0)
                }
            } else {
                (-v, v)
            };
            e.qd_min[j] = min;
            e.qd_max[j] = max;
            failures.push(JointFailure::VelocityRange { joint: j, min, max });
        }
    }
    FailureCondition {
        embodiment: e,
        kind,
        joints,
        failures,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::sampling::rng;
    use deft_core::robot::Robot;

    #[test]
    fn a_seed_gives_the_same_failure() {
        let limits = Robot::panda().unwrap().limits;
        let s = crate::sampling::derive_seed(1, 0, 42);
        let a = sample_failure(&limits, &FailureDistribution::default(), &mut rng(s));
        let b = sample_failure(&limits, &FailureDistribution::default(), &mut rng(s));
        assert_eq!(a, b);
    }

    #[test]
    fn k_probabilities_halve_and_sum_to_one() {
        let p = k_probabilities();
        assert_eq!(p[0], 0.5);
        assert!((p.iter().sum::<f64>() - 1.0).abs() < 1e-12);
        for k in 2..DOF {
            assert!((p[k] / p[k - 1] - 0.5).abs() < 1e-12);
        }
        assert!((p[1] - 16.0 / 63.0).abs() < 1e-12);
    }

    #[test]
    fn k_follows_the_distribution_chi_square() {
        // 6000 draws, 7 bins (6 degrees of freedom): the 99.9 % quantile of χ²(6) is 22.46.
        let limits = Robot::panda().unwrap().limits;
        let mut counts = [0usize; DOF];
        let mut r = rng(12345);
        let n = 6000;
        for _ in 0..n {
            let c = sample_failure(&limits, &FailureDistribution::default(), &mut r);
            counts[c.k() - 1] += 1;
            // Joints distinct.
            let mut js = c.joints.clone();
            js.sort();
            js.dedup();
            assert_eq!(js.len(), c.k());
        }
        let p = k_probabilities();
        let chi2: f64 = (0..DOF)
            .map(|i| {
                let expected = p[i] * n as f64;
                (counts[i] as f64 - expected).powi(2) / expected
            })
            .sum();
        assert!(chi2 < 22.46, "chi2 = {chi2}, counts {counts:?}");
        // And it is not uniform over k (the test can tell the difference).
        let uniform_chi2: f64 = (0..DOF)
            .map(|i| {
                let expected = n as f64 / DOF as f64;
                (counts[i] as f64 - expected).powi(2) / expected
            })
            .sum();
        assert!(uniform_chi2 > 1000.0);
    }

    #[test]
    fn failures_are_valid_and_cover_every_type_joint_and_lock() {
        let limits = Robot::panda().unwrap().limits;
        let mut r = rng(7);
        let mut types = [0usize; 3];
        let mut joint_hits = [0usize; DOF];
        let (mut locks, mut one_sided, mut angle_joints, mut velocity_joints) = (0, 0, 0, 0);
        for _ in 0..3000 {
            let c = sample_failure(&limits, &FailureDistribution::default(), &mut r);
            c.embodiment.validate(&limits).unwrap();
            assert_eq!(
                Embodiment::from_failures(&c.failures, &limits).unwrap(),
                c.embodiment
            );
            types[FailureType::ALL.iter().position(|&t| t == c.kind).unwrap()] += 1;
            assert_eq!(c.embodiment.failed_joints(&limits).len(), c.k());
            for &j in &c.joints {
                joint_hits[j] += 1;
                if c.kind.has_angle() {
                    angle_joints += 1;
                    locks += c.embodiment.is_locked(j) as usize;
                }
                if c.kind.has_velocity() {
                    velocity_joints += 1;
                    one_sided +=
                        (c.embodiment.qd_min[j] == 0.0 || c.embodiment.qd_max[j] == 0.0) as usize;
                }
            }
        }
        assert!(types.iter().all(|&t| (900..1100).contains(&t)), "{types:?}");
        let total: usize = joint_hits.iter().sum();
        assert!(
            joint_hits
                .iter()
                .all(|&h| (h as f64 / total as f64 - 1.0 / 7.0).abs() < 0.02),
            "{joint_hits:?}"
        );
        let lock_rate = locks as f64 / angle_joints as f64;
        let one_sided_rate = one_sided as f64 / velocity_joints as f64;
        assert!((lock_rate - 0.25).abs() < 0.04, "{lock_rate}");
        assert!((one_sided_rate - 0.25).abs() < 0.04, "{one_sided_rate}");
    }
}
