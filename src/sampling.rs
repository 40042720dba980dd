//! Seeded draws of failure conditions and start–goal pairs (EVALUATION.md §3, §4), and the paper's
//! training variant of the failure (§III-C: tighten the failed joints' limits to what a planned
//! trajectory used, plus a random margin).
//!
//! Everything is driven by a `u64` seed per sample ([`derive_seed`] from a global seed, a stream and an
//! index; [`rng`] turns it into a ChaCha8 generator), so that any one sample can be regenerated alone.
//!
//! ## The failure distribution (EVALUATION.md §3)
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

use crate::classical::ik::{self, IkConfig};
use crate::classical::{Direction, directions, segment_interior_free};
use crate::embodiment::{Embodiment, JointFailure};
use crate::robot::{DOF, Joints, NominalLimits, Robot};
use crate::trajectory::Trajectory;
use rand::{Rng, RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use std::f64::consts::PI;

/// splitmix64's finalizer: a bijective 64-bit mix.
fn mix64(mut z: u64) -> u64 {
    z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
    z ^ (z >> 31)
}

/// The seed of sample `index` of stream `stream` under a global seed: a splitmix64 chain, so that
/// nearby indices give unrelated seeds and the seed depends on nothing else (thread count, order).
pub fn derive_seed(global: u64, stream: u64, index: u64) -> u64 {
    let a = mix64(global.wrapping_add(0x9e37_79b9_7f4a_7c15));
    let b = mix64(a ^ stream.wrapping_mul(0xd1b5_4a32_d192_ed03));
    mix64(b.wrapping_add(index.wrapping_mul(0x9e37_79b9_7f4a_7c15)))
}

/// The generator of one sample.
pub fn rng(seed: u64) -> ChaCha8Rng {
    ChaCha8Rng::seed_from_u64(seed)
}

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

fn uniform<R: Rng + ?Sized>(rng: &mut R, lo: f64, hi: f64) -> f64 {
    if hi > lo {
        rng.random_range(lo..hi)
    } else {
        lo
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

/// Options of the start–goal draws.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct PairConfig {
    /// Most configuration draws for one collision-free configuration.
    pub max_configuration_tries: usize,
    /// Most pair draws (unconstrained: for a pair with a colliding straight segment; constrained: for
    /// a pair whose IK succeeds).
    pub max_pair_tries: usize,
    /// Resolution of the straight-segment check of "hard" pairs, rad.
    pub resolution: f64,
    /// Constrained: the plane height of the TCP, m, uniform in [lo, hi].
    pub height: (f64, f64),
    /// Constrained: horizontal distance of the start from the base axis, m, uniform in [lo, hi].
    pub radius: (f64, f64),
    /// Constrained: length of the straight line, m, uniform in [lo, hi].
    pub length: (f64, f64),
    /// Constrained: random IK seeds tried for the start pose.
    pub ik_restarts: usize,
    pub ik: IkConfig,
}

impl Default for PairConfig {
    fn default() -> Self {
        PairConfig {
            max_configuration_tries: 1000,
            max_pair_tries: 200,
            resolution: crate::classical::DEFAULT_RESOLUTION,
            height: (0.1, 0.7),
            radius: (0.3, 0.75),
            length: (0.1, 0.5),
            ik_restarts: 4,
            ik: IkConfig::default(),
        }
    }
}

/// Why no pair was found: the condition is reported infeasible for that kind of pair.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum PairError {
    #[error("no collision-free configuration inside the failure's ranges in {tries} draws")]
    NoFreeConfiguration { tries: usize },
    #[error("no pair whose straight segment collides in {tries} draws")]
    NoHardPair { tries: usize },
    #[error("no level start–goal pair solved by IK inside the failure's ranges in {tries} tries")]
    ConstrainedInfeasible { tries: usize },
}

/// A start–goal pair and how many draws it took.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct StartGoal {
    pub start: Joints,
    pub goal: Joints,
    pub tries: usize,
}

/// A constrained pair: both ends level (TCP z-axis down) at `height` with heading `yaw`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ConstrainedPair {
    pub start: Joints,
    pub goal: Joints,
    pub height: f64,
    pub yaw: f64,
    /// Whether it was drawn from a configuration projected onto a level pose (rather than from
    /// positions on a plane).
    pub from_configuration: bool,
    pub tries: usize,
}

/// A configuration uniform inside ξ's ranges (locked joints at their value), not checked.
pub fn uniform_configuration<R: Rng + ?Sized>(e: &Embodiment, rng: &mut R) -> Joints {
    std::array::from_fn(|j| uniform(rng, e.q_min[j], e.q_max[j]))
}

/// A collision-free configuration uniform inside ξ.
pub fn draw_configuration<R: Rng + ?Sized>(
    robot: &Robot,
    e: &Embodiment,
    rng: &mut R,
    max_tries: usize,
) -> Result<Joints, PairError> {
    for _ in 0..max_tries {
        let q = uniform_configuration(e, rng);
        if robot.is_collision_free(&q) {
            return Ok(q);
        }
    }
    Err(PairError::NoFreeConfiguration { tries: max_tries })
}

/// Make q_g − q_s respect one-sided velocity ranges by swapping those joints' values (which keeps both
/// marginals uniform); a joint that cannot move at all gets the start's value at the goal.
pub fn orient_pair(e: &Embodiment, start: &mut Joints, goal: &mut Joints) {
    for (j, d) in directions(e).iter().enumerate() {
        match d {
            Direction::Free => {}
            Direction::Up if goal[j] < start[j] => std::mem::swap(&mut start[j], &mut goal[j]),
            Direction::Down if goal[j] > start[j] => std::mem::swap(&mut start[j], &mut goal[j]),
            Direction::Still => goal[j] = start[j],
            _ => {}
        }
    }
}

/// Whether q_g − q_s has the allowed sign on every one-sided joint.
pub fn direction_consistent(e: &Embodiment, start: &Joints, goal: &Joints) -> bool {
    directions(e).iter().enumerate().all(|(j, d)| {
        let delta = goal[j] - start[j];
        match d {
            Direction::Free => true,
            Direction::Up => delta >= 0.0,
            Direction::Down => delta <= 0.0,
            Direction::Still => delta == 0.0,
        }
    })
}

/// An unconstrained pair (EVALUATION.md §4): both uniform inside ξ, collision free, direction
/// consistent with one-sided velocity ranges.
pub fn draw_unconstrained_pair<R: Rng + ?Sized>(
    robot: &Robot,
    e: &Embodiment,
    rng: &mut R,
    config: &PairConfig,
) -> Result<StartGoal, PairError> {
    let mut tries = 0;
    for _ in 0..config.max_configuration_tries {
        tries += 1;
        let mut s = uniform_configuration(e, rng);
        let mut g = uniform_configuration(e, rng);
        orient_pair(e, &mut s, &mut g);
        if robot.is_collision_free(&s) && robot.is_collision_free(&g) {
            return Ok(StartGoal {
                start: s,
                goal: g,
                tries,
            });
        }
    }
    Err(PairError::NoFreeConfiguration { tries })
}

/// An unconstrained pair whose straight joint-space segment is invalid (self-collision or floor at
/// `config.resolution`): the problems a straight line cannot solve.
pub fn draw_hard_unconstrained_pair<R: Rng + ?Sized>(
    robot: &Robot,
    e: &Embodiment,
    rng: &mut R,
    config: &PairConfig,
) -> Result<StartGoal, PairError> {
    let mut tries = 0;
    for _ in 0..config.max_pair_tries {
        let p = draw_unconstrained_pair(robot, e, rng, config)?;
        tries += p.tries;
        if !segment_interior_free(robot, &p.start, &p.goal, config.resolution) {
            return Ok(StartGoal { tries, ..p });
        }
    }
    Err(PairError::NoHardPair { tries })
}

/// A constrained pair (EVALUATION.md §4): a plane height, a heading, two TCP positions on the plane a
/// straight line apart, solved by level-pose IK inside ξ; the goal's IK is warm-started from the start
/// (the same branch of the arm, as a push or a wipe would be). Without locked joints the first half of
/// the tries draw positions on a plane; with locked joints (level poses are then a thin set that random
/// positions rarely hit), and for the second half of the tries otherwise, a configuration inside ξ is
/// projected onto a level pose at its height and the goal is placed on that plane from there.
pub fn draw_constrained_pair<R: Rng + ?Sized>(
    robot: &Robot,
    e: &Embodiment,
    rng: &mut R,
    config: &PairConfig,
) -> Result<ConstrainedPair, PairError> {
    let any_locked = (0..DOF).any(|j| e.is_locked(j));
    for t in 0..config.max_pair_tries {
        let from_configuration = any_locked || t >= config.max_pair_tries / 2;
        let start = if from_configuration {
            let q = uniform_configuration(e, rng);
            let Ok(p) = ik::project_to_level(robot, e, &q, &config.ik) else {
                continue;
            };
            if p.position[2] < config.height.0 || p.position[2] > config.height.1 {
                continue;
            }
            Some((p.q, p.position, p.yaw))
        } else {
            let z = uniform(rng, config.height.0, config.height.1);
            let yaw = uniform(rng, -PI, PI);
            let phi = uniform(rng, -PI, PI);
            let r = uniform(rng, config.radius.0, config.radius.1);
            let pos = [r * phi.cos(), r * phi.sin(), z];
            let mut found = None;
            for _ in 0..config.ik_restarts {
                let seed = uniform_configuration(e, rng);
                if let Ok(s) = ik::solve_level(robot, e, pos, yaw, &seed, &config.ik) {
                    found = Some((s.q, pos, yaw));
                    break;
                }
            }
            found
        };
        let Some((q_s, p_s, yaw)) = start else {
            continue;
        };
        if !robot.is_collision_free(&q_s) {
            continue;
        }
        let theta = uniform(rng, -PI, PI);
        let length = uniform(rng, config.length.0, config.length.1);
        let p_g = [
            p_s[0] + length * theta.cos(),
            p_s[1] + length * theta.sin(),
            p_s[2],
        ];
        let Ok(g) = ik::solve_level(robot, e, p_g, yaw, &q_s, &config.ik) else {
            continue;
        };
        if !robot.is_collision_free(&g.q) || !direction_consistent(e, &q_s, &g.q) {
            continue;
        }
        return Ok(ConstrainedPair {
            start: q_s,
            goal: g.q,
            height: p_s[2],
            yaw,
            from_configuration,
            tries: t + 1,
        });
    }
    Err(PairError::ConstrainedInfeasible {
        tries: config.max_pair_tries,
    })
}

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

    #[test]
    fn seeds_are_reproducible_and_distinct() {
        let limits = Robot::panda().unwrap().limits;
        let s = derive_seed(1, 0, 42);
        assert_eq!(s, derive_seed(1, 0, 42));
        assert_ne!(s, derive_seed(1, 0, 43));
        assert_ne!(s, derive_seed(1, 1, 42));
        assert_ne!(s, derive_seed(2, 0, 42));
        let a = sample_failure(&limits, &FailureDistribution::default(), &mut rng(s));
        let b = sample_failure(&limits, &FailureDistribution::default(), &mut rng(s));
        assert_eq!(a, b);
    }

    #[test]
    fn unconstrained_pairs_are_free_inside_and_direction_consistent() {
        let robot = Robot::panda().unwrap();
        let mut r = rng(3);
        let cfg = PairConfig::default();
        for i in 0..200 {
            let c = sample_failure(
                &robot.limits,
                &FailureDistribution::default(),
                &mut rng(derive_seed(5, 0, i)),
            );
            let e = c.embodiment;
            let Ok(p) = draw_unconstrained_pair(&robot, &e, &mut r, &cfg) else {
                continue;
            };
            assert!(e.contains(&p.start, 0.0) && e.contains(&p.goal, 0.0));
            assert!(robot.is_collision_free(&p.start) && robot.is_collision_free(&p.goal));
            assert!(direction_consistent(&e, &p.start, &p.goal));
            crate::classical::check_problem(&robot, &e, &p.start, &p.goal).unwrap();
        }
    }

    #[test]
    fn hard_pairs_have_colliding_straight_segments() {
        let robot = Robot::panda().unwrap();
        let e = Embodiment::nominal(&robot.limits);
        let mut r = rng(9);
        for _ in 0..5 {
            let p =
                draw_hard_unconstrained_pair(&robot, &e, &mut r, &PairConfig::default()).unwrap();
            assert!(!robot.motion_is_collision_free(&p.start, &p.goal, 0.05));
            assert!(robot.is_collision_free(&p.start) && robot.is_collision_free(&p.goal));
        }
    }

    #[test]
    fn constrained_pairs_are_level_on_one_plane() {
        let robot = Robot::panda().unwrap();
        let limits = &robot.limits;
        let mut found = 0;
        for (i, lock) in [None, Some((3usize, -2.0)), Some((0, 0.5)), None]
            .into_iter()
            .enumerate()
        {
            let e = match lock {
                None => Embodiment::nominal(limits),
                Some((joint, angle)) => {
                    Embodiment::from_failures(&[JointFailure::Locked { joint, angle }], limits)
                        .unwrap()
                }
            };
            let mut r = rng(100 + i as u64);
            let p = draw_constrained_pair(&robot, &e, &mut r, &PairConfig::default()).unwrap();
            found += 1;
            assert_eq!(p.from_configuration, lock.is_some());
            let (ts, tg) = (robot.tcp(&p.start), robot.tcp(&p.goal));
            assert!((ts.translation.z - p.height).abs() < 1e-3);
            assert!((tg.translation.z - p.height).abs() < 1e-3);
            assert!(ik::tilt_of(&ts.rotation) < 2e-3 && ik::tilt_of(&tg.rotation) < 2e-3);
            assert!((tg.rotation.matrix() - ts.rotation.matrix()).norm() < 0.01);
            assert!(e.contains(&p.start, 0.0) && e.contains(&p.goal, 0.0));
            if let Some((j, a)) = lock {
                assert_eq!((p.start[j], p.goal[j]), (a, a));
            }
            let d = (tg.translation.vector - ts.translation.vector).norm();
            assert!((0.1 - 1e-3..=0.5 + 1e-3).contains(&d), "{d}");
        }
        assert_eq!(found, 4);
    }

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
