//! The paper's training variant of the failure (§III-C): tighten the failed joints' limits to what a
//! planned trajectory used, plus a random margin.

use crate::sampling::FailureCondition;
use deft_core::embodiment::Embodiment;
use deft_core::robot::NominalLimits;
use deft_core::seed::uniform;
use deft_core::trajectory::Trajectory;
use rand::{Rng, RngExt};
use serde::{Deserialize, Serialize};

/// Margins of the training variant's tightening.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct TighteningConfig {
    /// Position margin added beyond the observed extremum on each side, rad, uniform in [lo, hi].
    pub position_margin: (f64, f64),
    /// Velocity margin: the bound is the observed peak × (1 + m) + a, m uniform in this range ...
    pub velocity_margin: (f64, f64),
    /// ... and a uniform in this one (rad/s), so that a joint that barely moved keeps a usable range.
    pub velocity_floor: (f64, f64),
    /// Probability that a velocity failure of a joint that moved monotonically becomes one-sided.
    pub one_sided_share: f64,
}

impl Default for TighteningConfig {
    fn default() -> Self {
        TighteningConfig {
            position_margin: (0.0, 0.2),
            velocity_margin: (0.02, 0.3),
            velocity_floor: (0.01, 0.1),
            one_sided_share: 0.5,
        }
    }
}

/// The paper's training variant (§III-C): the failed joints' limits of `planned` (the ξ the trajectory
/// was planned under) are tightened to what the trajectory used, plus a random margin:
///
/// - angle failures: the position range becomes [min − m₁, max + m₂] of the joint's observed positions,
///   inside the planning range; a locked joint stays locked;
/// - velocity failures: the velocity bounds become the observed extremes (of the given velocities and
///   of the finite differences, so that the validator's velocity checks hold by construction) times
///   (1 + m) plus a, inside the nominal range; a joint that moved monotonically gets a one-sided range with
///   probability `one_sided_share`, otherwise a symmetric one.
pub fn tighten_to_trajectory<R: Rng + ?Sized>(
    limits: &NominalLimits,
    planned: &Embodiment,
    condition: &FailureCondition,
    trajectory: &Trajectory,
    config: &TighteningConfig,
    rng: &mut R,
) -> Embodiment {
    let mut e = *planned;
    let fd = trajectory.fd_velocities();
    for &j in &condition.joints {
        if condition.kind.has_angle() && !planned.is_locked(j) {
            let (lo, hi) = trajectory
                .positions
                .iter()
                .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), q| {
                    (a.min(q[j]), b.max(q[j]))
                });
            let m1 = uniform(rng, config.position_margin.0, config.position_margin.1);
            let m2 = uniform(rng, config.position_margin.0, config.position_margin.1);
            e.q_min[j] = (lo - m1).max(planned.q_min[j]);
            e.q_max[j] = (hi + m2).min(planned.q_max[j]);
        }
        if condition.kind.has_velocity() {
            let given = trajectory.velocities.iter().flatten().map(|v| v[j]);
            let (vmin, vmax) = fd
                .iter()
                .map(|v| v[j])
                .chain(given)
                .fold((0.0f64, 0.0f64), |(a, b), v| (a.min(v), b.max(v)));
            let scale = 1.0 + uniform(rng, config.velocity_margin.0, config.velocity_margin.1);
            let floor = uniform(rng, config.velocity_floor.0, config.velocity_floor.1);
            let nominal = limits.qd_max[j];
            let up = (vmax * scale + floor).min(nominal);
            let down = (-vmin * scale + floor).min(nominal);
            let one_sided = rng.random_bool(config.one_sided_share);
            let monotone_up = vmin >= 0.0 && vmax > 0.0;
            let monotone_down = vmax <= 0.0 && vmin < 0.0;
            let (min, max) = if one_sided && monotone_up {
                (0.0, up)
            } else if one_sided && monotone_down {
                (-down, 0.0)
            } else {
                let both = up.max(down);
                (-both, both)
            };
            e.qd_min[j] = min;
            e.qd_max[j] = max;
        }
    }
    e
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::sampling::{FailureType, rng};
    use deft_core::robot::{Joints, Robot};
    use std::f64::consts::PI;

    #[test]
    fn tightening_covers_the_trajectory_and_keeps_locks() {
        let robot = Robot::panda().unwrap();
        let limits = &robot.limits;
        let mut planned = Embodiment::nominal(limits);
        planned.q_min[2] = 0.1;
        planned.q_max[2] = 0.1;
        let condition = FailureCondition {
            embodiment: planned,
            kind: FailureType::Both,
            joints: vec![0, 2, 4],
            failures: vec![],
        };
        let positions: Vec<Joints> = (0..20)
            .map(|k| {
                let s = k as f64 / 19.0;
                [0.5 * s, -0.5, 0.1, -2.0, 0.3 * (PI * s).sin(), 1.5, 0.0]
            })
            .collect();
        let t = Trajectory::from_positions(positions, 0.1)
            .unwrap()
            .with_derived_derivatives();
        let mut ones = 0;
        for seed in 0..40 {
            let e = tighten_to_trajectory(
                limits,
                &planned,
                &condition,
                &t,
                &TighteningConfig::default(),
                &mut rng(seed),
            );
            e.validate(limits).unwrap();
            assert!(e.is_locked(2) && e.q_min[2] == 0.1);
            assert!(t.positions.iter().all(|q| e.contains(q, 0.0)));
            assert!(e.q_max[0] - e.q_min[0] <= 0.5 + 0.4 + 1e-12);
            for v in t
                .fd_velocities()
                .iter()
                .chain(t.velocities.as_ref().unwrap())
            {
                for j in [0, 4] {
                    assert!(v[j] >= e.qd_min[j] && v[j] <= e.qd_max[j]);
                }
            }
            // Joint 0 moved monotonically up: one-sided sometimes; joint 4 went up and down: never.
            ones += (e.qd_min[0] == 0.0) as usize;
            assert!(e.qd_min[4] < 0.0 && e.qd_max[4] > 0.0);
            // Untouched joints keep their limits.
            assert_eq!(e.q_min[1], limits.q_min[1]);
            assert_eq!(e.qd_max[6], limits.qd_max[6]);
        }
        assert!((5..35).contains(&ones), "{ones}");
    }
}
