//! RRT-Connect in joint space under a failure ξ (Kuffner & LaValle 2000), for unconstrained motion.
//!
//! - **Space**: ξ's position ranges. A locked joint (zero-width range) is a constant: samples, steering
//!   and interpolation never move it, so the search runs in the reduced space of the free joints (the
//!   locked coordinates contribute nothing to distances).
//! - **One-sided velocity ranges** ([0, v] or [−v, 0]): such a joint may only move one way, so every
//!   edge must move it in the allowed direction. The start tree extends monotonically away from q_s,
//!   the goal tree monotonically back from q_g (steering targets are clamped per joint), and samples of
//!   that joint are drawn between q_s and q_g. Every path the planner returns is therefore monotone in
//!   those joints, and shortcutting keeps it so.
//! - **Edges** are checked for self-collision and the floor at configurations at most `resolution`
//!   (≤ 0.05 rad, max-norm) apart with [`Robot::is_collision_free`], midpoint first.
//! - **Direct connection first**: the straight segment solves most random problems in an empty scene.
//! - **Goal biasing**: with probability `goal_bias` a tree extends toward the other tree's root.
//! - **Budget**: iterations and wall time. Seeded (ChaCha8): the same problem, options and seed give the
//!   same path, as long as the wall-time budget is not what stopped it.
//! - **Smoothing**: [`super::shortcut`] (greedy then random shortcuts, seeded from the same seed).
//!
//! Nearest neighbours are found by brute force over a flat array of nodes: the trees of the problems
//! this planner sees have tens to a few hundred nodes, where a scan over 7 doubles per node beats a
//! kd-tree's bookkeeping (measured in `benches/planners.rs`).

use super::shortcut::{ShortcutConfig, shortcut};
use super::{
    ClassicalError, DEFAULT_RESOLUTION, Direction, check_problem, check_resolution, directions,
    segment_interior_free,
};
use deft_core::embodiment::Embodiment;
use deft_core::robot::{CollisionWorld, DOF, Joints};
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use std::time::{Duration, Instant};

/// Options of the planner.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct RrtConfig {
    /// Seed of the sampler and the smoother.
    pub seed: u64,
    /// Most extend steps (one per iteration, alternating trees).
    pub max_iterations: usize,
    /// Wall-time budget; `None`: iterations only (fully reproducible).
    pub max_time: Option<Duration>,
    /// Longest edge an extension adds, Euclidean norm in rad.
    pub range: f64,
    /// Edge-checking resolution, max-norm rad, in (0, 0.05].
    pub resolution: f64,
    /// Probability that a tree extends toward the other tree's root instead of a uniform sample.
    pub goal_bias: f64,
    /// Try the straight segment before growing trees.
    pub try_direct: bool,
    pub shortcut: ShortcutConfig,
}

impl Default for RrtConfig {
    fn default() -> Self {
        RrtConfig {
            seed: 0,
            max_iterations: 20_000,
            max_time: Some(Duration::from_secs(2)),
            range: 0.5,
            resolution: DEFAULT_RESOLUTION,
            goal_bias: 0.05,
            try_direct: true,
            shortcut: ShortcutConfig::default(),
        }
    }
}

/// What the search did.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct RrtStats {
    /// The straight segment was free: no trees were grown.
    pub direct: bool,
    pub iterations: usize,
    pub start_tree: usize,
    pub goal_tree: usize,
    /// Waypoints of the path before and after smoothing.
    pub raw_waypoints: usize,
    pub waypoints: usize,
    pub elapsed: Duration,
}

/// A collision-free path from start to goal (both included) and the search statistics.
#[derive(Debug, Clone, PartialEq)]
pub struct RrtPlan {
    pub path: Vec<Joints>,
    pub stats: RrtStats,
}

/// A tree: flat node array and parent links.
struct Tree {
    nodes: Vec<Joints>,
    parents: Vec<u32>,
    /// Whether this tree grows from the start (edges move forward in time) or from the goal.
    from_start: bool,
}

impl Tree {
    fn new(root: Joints, from_start: bool) -> Self {
        Tree {
            nodes: vec![root],
            parents: vec![0],
            from_start,
        }
    }

    /// Index of the node nearest to `q` over the free joints.
    fn nearest(&self, q: &Joints, free: &[usize]) -> usize {
        let mut best = 0;
        let mut best_d = f64::INFINITY;
        for (i, n) in self.nodes.iter().enumerate() {
            let mut d = 0.0;
            for &j in free {
                let x = n[j] - q[j];
                d += x * x;
            }
            if d < best_d {
                best_d = d;
                best = i;
            }
        }
        best
    }

    /// Path from the root to node `i`, root first.
    fn branch(&self, mut i: usize) -> Vec<Joints> {
        let mut out = vec![self.nodes[i]];
        while i != 0 {
            i = self.parents[i] as usize;
            out.push(self.nodes[i]);
        }
        out.reverse();
        out
    }
}

#[derive(Debug, Clone, Copy, PartialEq)]
enum Extend {
    Trapped,
    Advanced(usize),
    Reached(usize),
}

/// The search state shared by both trees.
struct Search<'a> {
    world: CollisionWorld<'a>,
    config: &'a RrtConfig,
    free: Vec<usize>,
    dirs: [Direction; DOF],
    /// Sampling interval per joint: ξ's range, or [min(q_s, q_g), max(q_s, q_g)] for one-sided joints.
    lo: Joints,
    hi: Joints,
}

impl Search<'_> {
    fn sample(&self, rng: &mut ChaCha8Rng, q: &mut Joints) {
        for &j in &self.free {
            q[j] = if self.hi[j] > self.lo[j] {
                rng.random_range(self.lo[j]..self.hi[j])
            } else {
                self.lo[j]
            };
        }
    }

    /// Clamp a steering target so that the edge from `near` moves one-sided joints the allowed way.
    fn clamp_direction(&self, tree: &Tree, near: &Joints, target: &mut Joints) {
        for &j in &self.free {
            let (lo, hi) = match (self.dirs[j], tree.from_start) {
                (Direction::Free, _) => continue,
                (Direction::Still, _) => (near[j], near[j]),
                (Direction::Up, true) | (Direction::Down, false) => (near[j], self.hi[j]),
                (Direction::Down, true) | (Direction::Up, false) => (self.lo[j], near[j]),
            };
            target[j] = target[j].clamp(lo, hi);
        }
    }

    /// One RRT extension of `tree` toward `target`.
    fn extend(&self, tree: &mut Tree, target: &Joints) -> Extend {
        let near_i = tree.nearest(target, &self.free);
        let near = tree.nodes[near_i];
        let mut goal = *target;
        self.clamp_direction(tree, &near, &mut goal);
        let mut d2 = 0.0;
        for &j in &self.free {
            let x = goal[j] - near[j];
            d2 += x * x;
        }
        let d = d2.sqrt();
        if d < 1e-12 {
            return if goal == *target {
                Extend::Reached(near_i)
            } else {
                Extend::Trapped
            };
        }
        let reached = d <= self.config.range && goal == *target;
        let new = if d <= self.config.range {
            goal
        } else {
            let s = self.config.range / d;
            let mut q = near;
            for &j in &self.free {
                q[j] = near[j] + (goal[j] - near[j]) * s;
            }
            q
        };
        // `new` and the edge to it in one batched pass (`near` is in the tree: free).
        if !self
            .world
            .segment_to_is_free(&near, &new, self.config.resolution)
        {
            return Extend::Trapped;
        }
        tree.nodes.push(new);
        tree.parents.push(near_i as u32);
        let i = tree.nodes.len() - 1;
        if reached {
            Extend::Reached(i)
        } else {
            Extend::Advanced(i)
        }
    }

    /// Extend `tree` toward `target` until it reaches it or gets stuck.
    fn connect(&self, tree: &mut Tree, target: &Joints) -> Extend {
        loop {
            match self.extend(tree, target) {
                Extend::Advanced(_) => continue,
                other => return other,
            }
        }
    }
}

/// Plan a collision-free joint-space path from `start` to `goal` inside ξ.
///
/// ```
/// use deft_core::{Embodiment, Robot};
/// use deft_classical::{rrt_connect, RrtConfig};
/// let robot = Robot::panda().unwrap();
/// let xi = Embodiment::nominal(&robot.limits);
/// let start = deft_core::robot::READY;
/// let mut goal = start;
/// goal[0] = 1.0;
/// let plan = rrt_connect::plan(&robot, &xi, &start, &goal, &RrtConfig::default()).unwrap();
/// assert_eq!(plan.path, vec![start, goal]); // the straight segment is free
/// ```
pub fn plan<'r>(
    world: impl Into<CollisionWorld<'r>>,
    embodiment: &Embodiment,
    start: &Joints,
    goal: &Joints,
    config: &RrtConfig,
) -> Result<RrtPlan, ClassicalError> {
    let t0 = Instant::now();
    let world = world.into();
    check_config(config)?;
    check_problem(&world, embodiment, start, goal)?;
    // Locked joints take their exact value (start and goal agree to within the range tolerance).
    let start = embodiment.clamp(start);
    let mut goal = embodiment.clamp(goal);
    for j in 0..DOF {
        if embodiment.is_locked(j) {
            goal[j] = start[j];
        }
    }
    let mut stats = RrtStats::default();
    if config.try_direct && segment_interior_free(&world, &start, &goal, config.resolution) {
        stats.direct = true;
        stats.raw_waypoints = 2;
        stats.waypoints = 2;
        stats.elapsed = t0.elapsed();
        return Ok(RrtPlan {
            path: vec![start, goal],
            stats,
        });
    }
    let dirs = directions(embodiment);
    let free: Vec<usize> = (0..DOF)
        .filter(|&j| !embodiment.is_locked(j) && dirs[j] != Direction::Still)
        .collect();
    let mut lo = embodiment.q_min;
    let mut hi = embodiment.q_max;
    for j in 0..DOF {
        if embodiment.is_locked(j) || dirs[j] != Direction::Free {
            lo[j] = start[j].min(goal[j]);
            hi[j] = start[j].max(goal[j]);
        }
    }
    let search = Search {
        world: world.clone(),
        config,
        free,
        dirs,
        lo,
        hi,
    };
    let mut rng = ChaCha8Rng::seed_from_u64(config.seed);
    let mut a = Tree::new(start, true);
    let mut b = Tree::new(goal, false);
    let mut q_rand = start;
    let mut iterations = 0;
    let found = loop {
        if iterations >= config.max_iterations {
            break None;
        }
        if iterations % 32 == 0
            && let Some(limit) = config.max_time
            && t0.elapsed() > limit
        {
            break None;
        }
        iterations += 1;
        if rng.random_bool(config.goal_bias) {
            q_rand = b.nodes[0];
        } else {
            search.sample(&mut rng, &mut q_rand);
        }
        let new_a = match search.extend(&mut a, &q_rand) {
            Extend::Trapped => None,
            Extend::Advanced(i) | Extend::Reached(i) => Some(i),
        };
        if let Some(ia) = new_a {
            let target = a.nodes[ia];
            if let Extend::Reached(ib) = search.connect(&mut b, &target) {
                break Some((ia, ib));
            }
        }
        std::mem::swap(&mut a, &mut b);
    };
    let (start_tree, goal_tree) = if a.from_start { (&a, &b) } else { (&b, &a) };
    stats.iterations = iterations;
    stats.start_tree = start_tree.nodes.len();
    stats.goal_tree = goal_tree.nodes.len();
    let Some((ia, ib)) = found else {
        return Err(ClassicalError::Exhausted {
            iterations,
            max_iterations: config.max_iterations,
            elapsed_s: t0.elapsed().as_secs_f64(),
            max_time_s: config.max_time.map_or(f64::INFINITY, |d| d.as_secs_f64()),
            start_tree: stats.start_tree,
            goal_tree: stats.goal_tree,
        });
    };
    let (is, ig) = if a.from_start { (ia, ib) } else { (ib, ia) };
    let mut raw = start_tree.branch(is);
    let mut back = goal_tree.branch(ig);
    back.reverse();
    // The two branches meet at the same configuration: keep it once.
    raw.extend(back.into_iter().skip(1));
    stats.raw_waypoints = raw.len();
    let mut smooth_rng = ChaCha8Rng::seed_from_u64(config.seed ^ 0x5348_4f52_5443_5554);
    let path = shortcut(
        &world,
        &raw,
        config.resolution,
        &config.shortcut,
        &mut smooth_rng,
    );
    stats.waypoints = path.len();
    stats.elapsed = t0.elapsed();
    Ok(RrtPlan { path, stats })
}

fn check_config(c: &RrtConfig) -> Result<(), ClassicalError> {
    check_resolution(c.resolution)?;
    if !(c.range.is_finite() && c.range > 0.0) {
        return Err(ClassicalError::BadOption {
            name: "range",
            value: c.range,
            reason: "must be a positive number of rad",
        });
    }
    if !(0.0..=1.0).contains(&c.goal_bias) {
        return Err(ClassicalError::BadOption {
            name: "goal_bias",
            value: c.goal_bias,
            reason: "is a probability: use [0, 1]",
        });
    }
    if c.max_iterations == 0 {
        return Err(ClassicalError::BadOption {
            name: "max_iterations",
            value: 0.0,
            reason: "must be at least 1",
        });
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::path_collision;
    use deft_core::embodiment::JointFailure;
    use deft_core::robot::Robot;
    use rand::RngExt;

    /// Random collision-free pairs inside ξ whose straight segment collides.
    fn hard_pairs(r: &Robot, e: &Embodiment, n: usize, seed: u64) -> Vec<(Joints, Joints)> {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let draw = |rng: &mut ChaCha8Rng| -> Joints {
            loop {
                let q: Joints = std::array::from_fn(|j| {
                    if e.is_locked(j) {
                        e.q_min[j]
                    } else {
                        rng.random_range(e.q_min[j]..e.q_max[j])
                    }
                });
                if r.is_collision_free(&q) {
                    return q;
                }
            }
        };
        let mut out = Vec::new();
        while out.len() < n {
            let (s, g) = (draw(&mut rng), draw(&mut rng));
            if !r.motion_is_collision_free(&s, &g, 0.05) {
                out.push((s, g));
            }
        }
        out
    }

    #[test]
    fn solves_hard_problems_with_collision_free_paths() {
        let r = Robot::panda().unwrap();
        let e = Embodiment::nominal(&r.limits);
        let cfg = RrtConfig {
            max_time: None,
            ..RrtConfig::default()
        };
        for (i, (s, g)) in hard_pairs(&r, &e, 12, 11).into_iter().enumerate() {
            let p = plan(
                &r,
                &e,
                &s,
                &g,
                &RrtConfig {
                    seed: i as u64,
                    ..cfg
                },
            )
            .unwrap();
            assert!(!p.stats.direct);
            assert_eq!(p.path.first(), Some(&s));
            assert_eq!(p.path.last(), Some(&g));
            assert!(
                p.path.len() >= 3,
                "a colliding straight segment cannot be the answer"
            );
            // Collision free at 0.05 rad, checked with the robot's own motion check.
            for w in p.path.windows(2) {
                assert!(r.motion_is_collision_free(&w[0], &w[1], 0.05));
            }
            assert!(path_collision(&r, &p.path, 0.05).is_none());
            assert!(p.path.iter().all(|q| e.contains(q, 1e-12)));
        }
    }

    #[test]
    fn same_seed_same_path() {
        let r = Robot::panda().unwrap();
        let e = Embodiment::nominal(&r.limits);
        let (s, g) = hard_pairs(&r, &e, 1, 5)[0];
        let cfg = RrtConfig {
            seed: 9,
            max_time: None,
            ..RrtConfig::default()
        };
        let a = plan(&r, &e, &s, &g, &cfg).unwrap();
        let b = plan(&r, &e, &s, &g, &cfg).unwrap();
        assert_eq!(a.path, b.path);
        assert_eq!(a.stats.iterations, b.stats.iterations);
    }

    #[test]
    fn locked_joints_never_move_and_one_sided_joints_are_monotone() {
        let r = Robot::panda().unwrap();
        let e = Embodiment::from_failures(
            &[
                JointFailure::Locked {
                    joint: 2,
                    angle: 0.4,
                },
                JointFailure::VelocityRange {
                    joint: 0,
                    min: 0.0,
                    max: 1.0,
                },
                JointFailure::VelocityRange {
                    joint: 5,
                    min: -1.0,
                    max: 0.0,
                },
            ],
            &r.limits,
        )
        .unwrap();
        let mut solved = 0;
        for (i, (mut s, mut g)) in hard_pairs(&r, &e, 40, 3).into_iter().enumerate() {
            // Make the pair direction-consistent.
            if g[0] < s[0] {
                std::mem::swap(&mut s[0], &mut g[0]);
            }
            if g[5] > s[5] {
                std::mem::swap(&mut s[5], &mut g[5]);
            }
            if !r.is_collision_free(&s)
                || !r.is_collision_free(&g)
                || r.motion_is_collision_free(&s, &g, 0.05)
            {
                continue;
            }
            let cfg = RrtConfig {
                seed: i as u64,
                max_time: None,
                max_iterations: 5000,
                ..RrtConfig::default()
            };
            let Ok(p) = plan(&r, &e, &s, &g, &cfg) else {
                continue;
            };
            solved += 1;
            for w in p.path.windows(2) {
                assert_eq!(w[0][2], 0.4);
                assert_eq!(w[1][2], 0.4);
                assert!(
                    w[1][0] >= w[0][0],
                    "joint 0 moved down: {} -> {}",
                    w[0][0],
                    w[1][0]
                );
                assert!(
                    w[1][5] <= w[0][5],
                    "joint 5 moved up: {} -> {}",
                    w[0][5],
                    w[1][5]
                );
                assert!(r.motion_is_collision_free(&w[0], &w[1], 0.05));
            }
        }
        assert!(solved >= 5, "only {solved} problems solved");
    }

    #[test]
    fn refuses_invalid_input_and_options() {
        let r = Robot::panda().unwrap();
        let e = Embodiment::from_failures(
            &[JointFailure::Locked {
                joint: 3,
                angle: -2.0,
            }],
            &r.limits,
        )
        .unwrap();
        let s = [0.0, -0.5, 0.0, -2.0, 0.0, 1.5, 0.0];
        let mut g = s;
        g[3] = -1.5;
        assert_eq!(
            plan(&r, &e, &s, &g, &RrtConfig::default()).unwrap_err(),
            ClassicalError::LockedJointMoves {
                joint: 3,
                angle: -2.0,
                start: -2.0,
                goal: -1.5
            }
        );
        let bad = RrtConfig {
            resolution: 0.1,
            ..RrtConfig::default()
        };
        assert!(matches!(
            plan(&r, &e, &s, &s, &bad).unwrap_err(),
            ClassicalError::BadOption {
                name: "resolution",
                value: 0.1,
                ..
            }
        ));
        let bad = RrtConfig {
            goal_bias: 1.5,
            ..RrtConfig::default()
        };
        assert!(matches!(
            plan(&r, &e, &s, &s, &bad).unwrap_err(),
            ClassicalError::BadOption {
                name: "goal_bias",
                ..
            }
        ));
    }

    #[test]
    fn reports_an_exhausted_budget_with_numbers() {
        let r = Robot::panda().unwrap();
        let e = Embodiment::nominal(&r.limits);
        let (s, g) = hard_pairs(&r, &e, 1, 21)[0];
        let cfg = RrtConfig {
            max_iterations: 1,
            max_time: None,
            goal_bias: 0.0,
            ..RrtConfig::default()
        };
        match plan(&r, &e, &s, &g, &cfg) {
            Err(ClassicalError::Exhausted {
                iterations: 1,
                max_iterations: 1,
                start_tree,
                goal_tree,
                ..
            }) => {
                assert!(start_tree + goal_tree >= 2);
            }
            // One iteration can get lucky; then the path must still be valid.
            Ok(p) => assert!(path_collision(&r, &p.path, 0.05).is_none()),
            Err(other) => panic!("{other}"),
        }
    }
}
