//! The problems of the scene benchmark (`deft eval --scenes`): per family, seeded scenes
//! ([`deft_bench::sampling::scene_families`]); per scene, start–goal pairs drawn collision free under a failure ξ in
//! that scene (failures drawn as EVALUATION.md §3), each certified solvable before it is kept.
//!
//! ## Pair kinds
//!
//! - `free`: start and goal uniform inside ξ, free in the scene (`sampling::draw_unconstrained_pair`
//!   in the scene's world);
//! - `hard`: the same, with a straight joint-space segment that collides (the arm, the floor or the
//!   scene: `sampling::draw_hard_unconstrained_pair` in the scene's world);
//! - `level` (table family only): constrained motion on the table top — start and goal at the same
//!   TCP height (0.12–0.40 m above the top) and level orientation, both TCP positions above the top
//!   (`sampling::draw_constrained_pair` in the scene's world).
//!
//! - `near` (the `near` family only): a free pair whose endpoints are then each pulled into
//!   near contact — the real surface (the surface points less their covering radius, the check's
//!   own distance) [`NEAR_CLEARANCE`] from the closest scene object: a hand above a table, in a bin,
//!   under a shelf board (the `near` scene is a table, bins or shelf scene). Newton steps on that
//!   distance (finite-difference gradient) toward a target drawn in the range, locked joints held,
//!   inside ξ; the endpoint is kept when the exact check clears it inside the range.
//!
//! The table family draws free, level, hard, level (pair index mod 4); the `near` family only near
//! pairs; the other families alternate free and hard. So half of the unconstrained pairs of the five
//! original families are hard.
//!
//! ## Certification
//!
//! A pair is certified when a trajectory valid at 10 s exists in the scene: unconstrained pairs by
//! RRT-Connect under ξ with a large budget ([`CERTIFY_ITERATIONS`], no wall-time limit, seeded; the
//! baseline's RRT with shortcut), constrained pairs by the Cartesian oracle of `deft eval`
//! ([`super::runner`]: five configurations), each path timed three ways (minimum jerk over 5 s and
//! 10 s, time-optimal with refinement). A slot whose draw is not certified is drawn again (a new ξ and
//! pair from the next attempt's seed), up to [`MAX_ATTEMPTS`] times; the trial records the attempts.

use super::runner::{certify, oracle_candidates};
use super::trial::{FIXED_S, SCALED_S};
use crate::sampling::scene_families::{Family, draw_scene};
use crate::sampling::{
    self, FailureCondition, FailureDistribution, PairConfig, derive_seed, rng, sample_failure,
};
use deft_classical::RrtConfig;
use deft_core::embodiment::Embodiment;
use deft_core::problem::{Problem, ProblemError, Task};
use deft_core::robot::{CollisionWorld, Joints, Obstacles, Robot};
use deft_core::scene::{Scene, SceneJson};
use deft_core::validate::{Tolerances, Validator};
use deft_planning::{BaselineConfig, plan_baseline, select};
use serde::Serialize;
use std::sync::Arc;

/// `derive_seed` stream of a family's scenes (index: family · 2^20 + scene).
pub const STREAM_SCENE: u64 = 0x5CE7_0001;
/// `derive_seed` stream of a scene's pair slots.
pub const STREAM_SCENE_PAIR: u64 = 0x5CE7_0002;
/// `derive_seed` stream of a slot's attempts.
pub const STREAM_ATTEMPT: u64 = 0x5CE7_0003;
/// RRT-Connect iterations of the certification.
pub const CERTIFY_ITERATIONS: usize = 50_000;
/// Draws per pair slot before it is given up.
pub const MAX_ATTEMPTS: usize = 40;
/// Level pairs: TCP height above the table top, m.
pub const LEVEL_HEIGHT: (f64, f64) = (0.12, 0.40);
/// Near pairs: each endpoint's real-surface clearance to the scene, m (the check's distance, the
/// surface points less their covering radius).
pub const NEAR_CLEARANCE: (f64, f64) = (0.002, 0.010);

/// How a pair was drawn (see the module documentation).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum PairKind {
    Free,
    Hard,
    Level,
    /// Both endpoints in near contact (the `near` family).
    Near,
}

impl PairKind {
    /// The kind of pair `index` of a scene of `family`.
    pub fn of(family: Family, index: usize) -> PairKind {
        match (family, index % 4) {
            (Family::Near, _) => PairKind::Near,
            (Family::Table, 1 | 3) => PairKind::Level,
            (Family::Table, 2) => PairKind::Hard,
            (_, 0 | 2) => PairKind::Free,
            _ => PairKind::Hard,
        }
    }

    pub fn task(self) -> Task {
        match self {
            PairKind::Level => Task::Constrained,
            _ => Task::Unconstrained,
        }
    }
}

/// One drawn scene of the benchmark.
#[derive(Debug, Clone)]
pub struct DrawnScene {
    pub family: Family,
    /// Index within the family.
    pub index: usize,
    pub seed: u64,
    pub json: SceneJson,
    pub obstacles: Obstacles,
}

/// Scene `index` of `family` in a run with seed `global` (independent of the other families).
pub fn scene_seed(global: u64, family: Family, index: usize) -> u64 {
    derive_seed(
        global,
        STREAM_SCENE,
        ((family.index() as u64) << 20) | index as u64,
    )
}

/// A drawn scene its collision objects refuse.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("{family} scene {index}: {reason}")]
pub struct SceneDrawError {
    pub family: &'static str,
    pub index: usize,
    pub reason: String,
}

/// Draws scene `index` of `family`.
pub fn draw(global: u64, family: Family, index: usize) -> Result<DrawnScene, SceneDrawError> {
    let seed = scene_seed(global, family, index);
    let json = draw_scene(family, seed);
    let scene = Scene::try_from(&json).map_err(|e| SceneDrawError {
        family: family.name(),
        index,
        reason: e.to_string(),
    })?;
    Ok(DrawnScene {
        family,
        index,
        seed,
        json,
        obstacles: Obstacles::new(Some(Arc::new(scene)), Vec::new()),
    })
}

/// The table top of a table scene: height, then the footprint's x range and y range, m.
type TableTop = (f64, (f64, f64), (f64, f64));

/// The table top of a table scene: height and footprint (x range, y range), m.
fn table_top(json: &SceneJson) -> Option<TableTop> {
    let t = json.objects.iter().find(|o| o.id == "table")?;
    let &[sx, sy, sz] = t.box_.as_ref()?.size.as_slice() else {
        return None;
    };
    let size = [sx, sy, sz];
    let &[x, y, z] = t.pose.as_ref()?.position.as_slice() else {
        return None;
    };
    Some((
        z + 0.5 * size[2],
        (x - 0.5 * size[0], x + 0.5 * size[0]),
        (y - 0.5 * size[1], y + 0.5 * size[1]),
    ))
}

/// A certified pair of a scene.
#[derive(Debug, Clone)]
pub struct ScenePair {
    /// Index within the scene.
    pub index: usize,
    pub kind: PairKind,
    /// The seed of the attempt that was kept.
    pub seed: u64,
    /// Draws it took (the kept one included).
    pub attempts: usize,
    pub failure: FailureCondition,
    pub start: Joints,
    pub goal: Joints,
}

impl ScenePair {
    pub fn embodiment(&self) -> &Embodiment {
        &self.failure.embodiment
    }

    /// The pair's problem with `max_duration` = `d`.
    pub fn problem(&self, d: f64) -> Result<Problem, ProblemError> {
        Problem::new(
            self.start,
            self.goal,
            *self.embodiment(),
            self.kind.task(),
            d,
        )
    }
}

/// One draw of a slot: a failure and a pair of its kind, free in the scene (`None`: none found).
fn draw_once(
    world: &CollisionWorld<'_>,
    scene: &DrawnScene,
    kind: PairKind,
    seed: u64,
    dist: &FailureDistribution,
) -> Option<(FailureCondition, Joints, Joints)> {
    let robot = world.robot();
    let mut r = rng(seed);
    let failure = sample_failure(&robot.limits, dist, &mut r);
    let e = failure.embodiment;
    let config = PairConfig::default();
    let (start, goal) = match kind {
        PairKind::Free => {
            let p = sampling::draw_unconstrained_pair(world, &e, &mut r, &config).ok()?;
            (p.start, p.goal)
        }
        PairKind::Hard => {
            let p = sampling::draw_hard_unconstrained_pair(world, &e, &mut r, &config).ok()?;
            (p.start, p.goal)
        }
        PairKind::Near => {
            use rand::RngExt;
            let p = sampling::draw_unconstrained_pair(world, &e, &mut r, &config).ok()?;
            let (lo, hi) = NEAR_CLEARANCE;
            let mut target = || r.random_range(lo + 0.001..hi - 0.001);
            let (ts, tg) = (target(), target());
            (
                near_contact(world, &e, p.start, ts)?,
                near_contact(world, &e, p.goal, tg)?,
            )
        }
        PairKind::Level => {
            let (top, xs, ys) = table_top(&scene.json)?;
            let config = PairConfig {
                height: (top + LEVEL_HEIGHT.0, top + LEVEL_HEIGHT.1),
                ..config
            };
            let p = sampling::draw_constrained_pair(world, &e, &mut r, &config).ok()?;
            let above = |q: &Joints| {
                let t = robot.tcp(q).translation.vector;
                (xs.0..=xs.1).contains(&t.x) && (ys.0..=ys.1).contains(&t.y)
            };
            if !(above(&p.start) && above(&p.goal)) {
                return None;
            }
            (p.start, p.goal)
        }
    };
    Some((failure, start, goal))
}

/// The real-surface clearance of `q` to the scene (the closest scene pair's distance; infinite without
/// a scene).
pub fn scene_clearance(world: &CollisionWorld<'_>, q: &Joints) -> f64 {
    world
        .closest_scene_contact(q)
        .map_or(f64::INFINITY, |c| c.distance)
}

/// `q` moved until its real-surface clearance to the scene is `target` (kept when it lands inside
/// [`NEAR_CLEARANCE`] and the configuration is free): Newton steps on the clearance with a central
/// difference gradient, each step at most 0.3 rad (max-norm), joints clamped into ξ, locked joints
/// (a zero-width range) held. `None` when it does not land within 30 steps.
pub fn near_contact(
    world: &CollisionWorld<'_>,
    e: &Embodiment,
    mut q: Joints,
    target: f64,
) -> Option<Joints> {
    const H: f64 = 1e-4;
    for _ in 0..30 {
        let d = scene_clearance(world, &q);
        if !d.is_finite() {
            return None;
        }
        if (NEAR_CLEARANCE.0..=NEAR_CLEARANCE.1).contains(&d) && world.is_free(&q) {
            return Some(q);
        }
        let mut g = [0.0; deft_core::robot::DOF];
        for (j, gj) in g.iter_mut().enumerate() {
            if e.q_max[j] - e.q_min[j] <= 2.0 * H {
                continue;
            }
            let (mut a, mut b) = (q, q);
            a[j] = (q[j] - H).max(e.q_min[j]);
            b[j] = (q[j] + H).min(e.q_max[j]);
            *gj = (scene_clearance(world, &b) - scene_clearance(world, &a)) / (b[j] - a[j]);
        }
        let g2: f64 = g.iter().map(|x| x * x).sum();
        if g2 < 1e-12 {
            return None;
        }
        let scale = (d - target) / g2;
        let step = g.map(|x| -scale * x);
        let m = step.iter().fold(0.0f64, |m, x| m.max(x.abs()));
        let shrink = if m > 0.3 { 0.3 / m } else { 1.0 };
        for j in 0..deft_core::robot::DOF {
            q[j] = (q[j] + shrink * step[j]).clamp(e.q_min[j], e.q_max[j]);
        }
    }
    None
}

/// Whether a trajectory valid at 10 s exists for `p10` in the validator's world (module
/// documentation).
pub fn certify_in(v: &Validator, p10: &Problem, seed: u64) -> bool {
    if p10.task == Task::Constrained {
        return certify(v, p10);
    }
    let config = BaselineConfig {
        rrt: RrtConfig {
            seed,
            max_iterations: CERTIFY_ITERATIONS,
            max_time: None,
            ..RrtConfig::default()
        },
        ..BaselineConfig::default()
    };
    plan_baseline(v.world(), p10, &config).is_ok_and(|plan| {
        select::select_best(v, p10, &plan.path, &oracle_candidates())
            .is_some_and(|s| s.report.valid)
    })
}

/// Pair slot `index` of `scene`: drawn and certified (see the module documentation); `None` when no
/// attempt was certified.
pub fn draw_pair(
    robot: &Robot,
    scene: &DrawnScene,
    index: usize,
    dist: &FailureDistribution,
) -> Option<ScenePair> {
    let world = CollisionWorld::with_obstacles(robot, &scene.obstacles);
    let v = Validator::with_world(world.clone(), Tolerances::default()).ok()?;
    let kind = PairKind::of(scene.family, index);
    let slot = derive_seed(scene.seed, STREAM_SCENE_PAIR, index as u64);
    for a in 0..MAX_ATTEMPTS {
        let seed = derive_seed(slot, STREAM_ATTEMPT, a as u64);
        let Some((failure, start, goal)) = draw_once(&world, scene, kind, seed, dist) else {
            continue;
        };
        let pair = ScenePair {
            index,
            kind,
            seed,
            attempts: a + 1,
            failure,
            start,
            goal,
        };
        let Ok(p10) = pair.problem(SCALED_S) else {
            continue;
        };
        if pair.problem(FIXED_S).is_ok() && certify_in(&v, &p10, seed) {
            return Some(pair);
        }
    }
    None
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn kinds_alternate_and_the_table_gets_level_pairs() {
        let kinds: Vec<_> = (0..4).map(|i| PairKind::of(Family::Table, i)).collect();
        assert_eq!(
            kinds,
            [
                PairKind::Free,
                PairKind::Level,
                PairKind::Hard,
                PairKind::Level
            ]
        );
        let shelf: Vec<_> = (0..4).map(|i| PairKind::of(Family::Shelf, i)).collect();
        assert_eq!(
            shelf,
            [
                PairKind::Free,
                PairKind::Hard,
                PairKind::Free,
                PairKind::Hard
            ]
        );
    }

    #[test]
    fn a_near_pair_has_both_endpoints_in_near_contact_free_and_certified() {
        let robot = Robot::panda().unwrap();
        let scene = draw(2, Family::Near, 0).unwrap();
        let p = draw_pair(&robot, &scene, 0, &FailureDistribution::default()).unwrap();
        assert_eq!(p.kind, PairKind::Near);
        let world = CollisionWorld::with_obstacles(&robot, &scene.obstacles);
        for q in [&p.start, &p.goal] {
            assert!(world.is_free(q));
            let d = scene_clearance(&world, q);
            assert!((NEAR_CLEARANCE.0..=NEAR_CLEARANCE.1).contains(&d), "{d}");
        }
    }

    #[test]
    fn scenes_are_seeded_per_family() {
        let a = draw(3, Family::Wall, 1).unwrap();
        let b = draw(3, Family::Wall, 1).unwrap();
        assert_eq!(a.json, b.json);
        assert_ne!(a.seed, draw(3, Family::Wall, 2).unwrap().seed);
        assert_ne!(a.seed, scene_seed(3, Family::Shelf, 1));
        let t = draw(3, Family::Table, 0).unwrap();
        let (top, xs, ys) = table_top(&t.json).unwrap();
        assert!(top > 0.0 && xs.0 < xs.1 && ys.0 < ys.1);
    }

    #[test]
    fn a_hard_pair_is_free_at_its_ends_collides_on_its_segment_and_is_certified() {
        let robot = Robot::panda().unwrap();
        let scene = draw(5, Family::Wall, 0).unwrap();
        let p = draw_pair(&robot, &scene, 1, &FailureDistribution::default()).unwrap();
        assert_eq!(p.kind, PairKind::Hard);
        let world = CollisionWorld::with_obstacles(&robot, &scene.obstacles);
        assert!(world.is_free(&p.start) && world.is_free(&p.goal));
        assert!(!world.segment_interior_is_free(&p.start, &p.goal, 0.05));
        // The same slot, the same pair.
        let again = draw_pair(&robot, &scene, 1, &FailureDistribution::default()).unwrap();
        assert_eq!(
            (again.start, again.goal, again.seed),
            (p.start, p.goal, p.seed)
        );
    }
}
