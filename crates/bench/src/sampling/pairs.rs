//! Start–goal pairs of EVALUATION.md §4: uniform and direction-consistent, "hard" (an invalid
//! straight segment), constrained (level-pose IK or projection).

use deft_classical::ik::{self, IkConfig};
use deft_classical::{Direction, directions, segment_interior_free};
use deft_core::embodiment::Embodiment;
use deft_core::robot::{CollisionWorld, DOF, Joints};
use deft_core::seed::uniform;
use rand::Rng;
use serde::{Deserialize, Serialize};
use std::f64::consts::PI;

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
            resolution: deft_classical::DEFAULT_RESOLUTION,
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
pub fn draw_configuration<'r, R: Rng + ?Sized>(
    world: impl Into<CollisionWorld<'r>>,
    e: &Embodiment,
    rng: &mut R,
    max_tries: usize,
) -> Result<Joints, PairError> {
    let world = world.into();
    for _ in 0..max_tries {
        let q = uniform_configuration(e, rng);
        if world.is_free(&q) {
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

/// An unconstrained pair (EVALUATION.md §4): both uniform inside ξ, collision free in `world` (a
/// bare `&Robot`: the robot alone; a scene's world: its objects too), direction consistent with
/// one-sided velocity ranges.
pub fn draw_unconstrained_pair<'r, R: Rng + ?Sized>(
    world: impl Into<CollisionWorld<'r>>,
    e: &Embodiment,
    rng: &mut R,
    config: &PairConfig,
) -> Result<StartGoal, PairError> {
    let world = world.into();
    let mut tries = 0;
    for _ in 0..config.max_configuration_tries {
        tries += 1;
        let mut s = uniform_configuration(e, rng);
        let mut g = uniform_configuration(e, rng);
        orient_pair(e, &mut s, &mut g);
        if world.is_free(&s) && world.is_free(&g) {
            return Ok(StartGoal {
                start: s,
                goal: g,
                tries,
            });
        }
    }
    Err(PairError::NoFreeConfiguration { tries })
}

/// An unconstrained pair whose straight joint-space segment is invalid (self-collision, floor or the
/// world's scene at `config.resolution`): the problems a straight line cannot solve.
pub fn draw_hard_unconstrained_pair<'r, R: Rng + ?Sized>(
    world: impl Into<CollisionWorld<'r>>,
    e: &Embodiment,
    rng: &mut R,
    config: &PairConfig,
) -> Result<StartGoal, PairError> {
    let world = world.into();
    let mut tries = 0;
    for _ in 0..config.max_pair_tries {
        let p = draw_unconstrained_pair(&world, e, rng, config)?;
        tries += p.tries;
        if !segment_interior_free(&world, &p.start, &p.goal, config.resolution) {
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
pub fn draw_constrained_pair<'r, R: Rng + ?Sized>(
    world: impl Into<CollisionWorld<'r>>,
    e: &Embodiment,
    rng: &mut R,
    config: &PairConfig,
) -> Result<ConstrainedPair, PairError> {
    let world = world.into();
    let robot = world.robot();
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
        if !world.is_free(&q_s) {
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
        if !world.is_free(&g.q) || !direction_consistent(e, &q_s, &g.q) {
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::sampling::{FailureDistribution, derive_seed, rng, sample_failure};
    use deft_core::embodiment::JointFailure;
    use deft_core::robot::Robot;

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
            deft_classical::check_problem(&robot, &e, &p.start, &p.goal).unwrap();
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
}
