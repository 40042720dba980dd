//! [`WorldGuide`]: cost guidance of DEFT's samples by the collision world (the arm's own links, the
//! floor, and the request's [`Obstacles`]: a scene's objects, attached parts), the planning layer's
//! [`Guide`].
//!
//! The cost of a waypoint `q` is `Σ max(0, margin − d(q))²` over the world's worst distances at `q`
//! (the closest checked link pair, the lowest floor-checked sphere, the closest scene pair: the
//! covering spheres against the objects by exact signed distance), each queried only below `margin`
//! (the probes' bounding-sphere pruning skips everything farther). Each step moves
//! every interior waypoint by `−scale · ∇cost` (central differences over the seven joints; a waypoint
//! already `margin` clear of everything costs one clearance query and does not move), each joint by at
//! most `max_step`. Smooth where the worst contact does not change, which is enough for a push away
//! from a contact; the validator still decides.

use deft_core::robot::{CollisionWorld, DOF, Joints, Obstacles, Robot};
use deft_diffusion::Guide;
use std::sync::Arc;

/// Central-difference step of the gradient, rad.
const GRADIENT_STEP: f64 = 1e-4;

/// Guidance away from everything in the collision world (see the module documentation).
#[derive(Debug, Clone)]
pub struct WorldGuide {
    robot: Arc<Robot>,
    /// What the world holds beyond the robot and the floor (empty: the robot alone).
    obstacles: Obstacles,
    /// Distance (m) under which a contact costs.
    pub margin: f64,
    /// Gradient step scale (rad per unit of the cost's gradient, m²/rad).
    pub scale: f64,
    /// Largest move of one joint of one waypoint per step, rad.
    pub max_step: f64,
}

impl WorldGuide {
    /// Default margin: 1 cm (the closest checked pair at the ready pose is 15 mm apart; a wider
    /// margin would push valid waypoints).
    pub const DEFAULT_MARGIN: f64 = 0.01;
    /// Default scale.
    pub const DEFAULT_SCALE: f64 = 20.0;
    /// Default largest move per joint and step.
    pub const DEFAULT_MAX_STEP: f64 = 0.05;

    /// A guide with the default margin, scale and step limit.
    pub fn new(robot: Arc<Robot>) -> Self {
        WorldGuide {
            robot,
            obstacles: Obstacles::default(),
            margin: Self::DEFAULT_MARGIN,
            scale: Self::DEFAULT_SCALE,
            max_step: Self::DEFAULT_MAX_STEP,
        }
    }

    /// The guide among `obstacles` (a scene and attached objects, shared).
    pub fn with_obstacles(mut self, obstacles: Obstacles) -> Self {
        self.obstacles = obstacles;
        self
    }

    /// The guide with gradient scale `scale`.
    pub fn with_scale(mut self, scale: f64) -> Self {
        self.scale = scale;
        self
    }

    fn world(&self) -> CollisionWorld<'_> {
        CollisionWorld::with_obstacles(&self.robot, &self.obstacles)
    }

    /// The guide's cost at `q` (0 when everything is at least `margin` away).
    pub fn cost(&self, q: &Joints) -> f64 {
        self.cost_in(&self.world(), q)
    }

    fn cost_in(&self, world: &CollisionWorld<'_>, q: &Joints) -> f64 {
        let m = self.margin;
        let mut p = world.probe();
        p.set(q);
        let worst = [
            p.closest_self_below(m, false).map(|c| c.distance),
            p.lowest_floor_below(m).map(|c| c.clearance),
            p.closest_scene_below(m, false).map(|c| c.distance),
        ];
        worst.into_iter().flatten().map(|d| (m - d).powi(2)).sum()
    }

    /// The move of one waypoint: `−scale · ∇cost`, clipped per joint (zero where the cost is zero).
    pub fn step_of(&self, q: &Joints) -> Joints {
        let world = self.world();
        let mut step = [0.0; DOF];
        if self.cost_in(&world, q) == 0.0 {
            return step;
        }
        for (j, s) in step.iter_mut().enumerate() {
            let (mut lo, mut hi) = (*q, *q);
            lo[j] -= GRADIENT_STEP;
            hi[j] += GRADIENT_STEP;
            let g = (self.cost_in(&world, &hi) - self.cost_in(&world, &lo)) / (2.0 * GRADIENT_STEP);
            *s = (-self.scale * g).clamp(-self.max_step, self.max_step);
        }
        step
    }
}

impl Guide for WorldGuide {
    fn guide(&self, positions: &mut [Joints], _step: usize, _steps: usize) {
        let n = positions.len();
        for q in positions.iter_mut().take(n.saturating_sub(1)).skip(1) {
            let s = self.step_of(q);
            for j in 0..DOF {
                q[j] += s[j];
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use deft_core::robot::READY;

    fn robot() -> Arc<Robot> {
        Arc::new(Robot::panda().unwrap())
    }

    /// A configuration with the hand below the floor: shoulder and elbow folded down.
    fn below_floor(r: &Robot) -> Joints {
        let mut q = READY;
        // Search joint 2 (shoulder) forward until the floor clearance is a few cm negative.
        for k in 0..200 {
            q[1] = READY[1] + 0.01 * k as f64;
            let c = CollisionWorld::new(r).floor_clearance(&q).clearance;
            if c < -0.01 {
                return q;
            }
        }
        panic!("no configuration below the floor found");
    }

    #[test]
    fn a_clear_waypoint_does_not_move() {
        let g = WorldGuide::new(robot());
        assert_eq!(g.cost(&READY), 0.0);
        assert_eq!(g.step_of(&READY), [0.0; DOF]);
    }

    #[test]
    fn guidance_lifts_a_waypoint_out_of_the_floor() {
        let r = robot();
        let g = WorldGuide::new(r.clone());
        let q0 = below_floor(&r);
        let c0 = g.cost(&q0);
        assert!(c0 > 0.0);
        let mut path = vec![READY, q0, READY];
        for step in 0..40 {
            g.guide(&mut path, step, 40);
        }
        // The end points are left alone; the interior waypoint came up.
        assert_eq!(path[0], READY);
        assert_eq!(path[2], READY);
        let c1 = g.cost(&path[1]);
        assert!(c1 < 0.25 * c0, "cost {c0} -> {c1}");
        let before = CollisionWorld::new(&r).floor_clearance(&q0).clearance;
        let after = CollisionWorld::new(&r).floor_clearance(&path[1]).clearance;
        assert!(after > before, "floor clearance {before} -> {after}");
    }

    #[test]
    fn guidance_pushes_a_waypoint_out_of_a_scene_object() {
        let r = robot();
        let t = r.tcp(&READY).translation.vector;
        let json = format!(
            r#"{{"objects": [{{"id": "ball", "pose": {{"position": [{}, {}, {}], "orientation": [0, 0, 0, 1]}},
                "sphere": {{"radius": 0.05}}}}]}}"#,
            t.x + 0.03,
            t.y,
            t.z
        );
        let scene = Arc::new(deft_core::scene::Scene::from_json(&json).unwrap());
        let obstacles = Obstacles::new(Some(scene), Vec::new());
        let world = CollisionWorld::with_obstacles(&r, &obstacles);
        let d0 = world.closest_scene_contact(&READY).unwrap().distance;
        assert!(d0 < 0.0, "the ball overlaps the hand: {d0}");
        // The robot alone sees nothing to avoid at READY; the guide in the scene does.
        assert_eq!(WorldGuide::new(r.clone()).cost(&READY), 0.0);
        let g = WorldGuide::new(r.clone()).with_obstacles(obstacles.clone());
        assert!(g.cost(&READY) > 0.0);
        let mut path = vec![READY, READY, READY];
        for step in 0..40 {
            g.guide(&mut path, step, 40);
        }
        let d1 = world.closest_scene_contact(&path[1]).unwrap().distance;
        assert!(d1 > d0 + 0.02, "scene distance {d0} -> {d1}");
        assert!(g.cost(&path[1]) < 0.25 * g.cost(&READY));
        assert_eq!((path[0], path[2]), (READY, READY));
    }

    #[test]
    fn each_joint_moves_at_most_max_step() {
        let r = robot();
        let mut g = WorldGuide::new(r.clone());
        g.scale = 1e6;
        let s = g.step_of(&below_floor(&r));
        assert!(s.iter().all(|x| x.abs() <= g.max_step + 1e-15), "{s:?}");
        assert!(s.iter().any(|x| x.abs() > 0.0));
    }
}
