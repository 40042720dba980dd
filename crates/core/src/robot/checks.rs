//! The collision checks of a configuration, a segment or a path, each through a [`WorldProbe`]: a
//! world's ([`CollisionWorld::is_free`], [`CollisionWorld::clearance`], …) and the robot's own
//! ([`Robot::is_collision_free`], [`Robot::floor_clearance`], …: the robot alone, no scene).

use super::lanes::{Beyond, Gaps, LaneVerdict};
use super::{
    Clearance, CollisionWorld, Contact, FloorContact, Joints, LANES, Robot, SceneContact,
    WorldProbe, interpolation_steps, lerp,
};

impl<'r> CollisionWorld<'r> {
    /// The closest scene pair at `q` (see [`SceneContact`]); `None` without a scene and attached
    /// objects.
    pub fn closest_scene_contact(&self, q: &Joints) -> Option<SceneContact> {
        let mut p = self.probe();
        p.set(q);
        p.closest_scene_below(f64::INFINITY, false)
    }

    /// Scratch for checking many configurations in turn (see [`WorldProbe`]).
    pub fn probe(&self) -> WorldProbe<'_> {
        WorldProbe::new(self)
    }

    /// Whether `q` is free: no checked pair overlaps and every floor link is above the floor.
    pub fn is_free(&self, q: &Joints) -> bool {
        let mut p = self.probe();
        p.set(q);
        p.is_free()
    }

    /// The closest checked link pair at `q` (negative distance: overlap).
    pub fn closest_self_contact(&self, q: &Joints) -> Option<Contact> {
        let mut p = self.probe();
        p.set(q);
        p.closest_self_below(f64::INFINITY, false)
    }

    /// The lowest real surface (less the robot padding) of the floor-checked links at
    /// `q`.
    pub fn floor_clearance(&self, q: &Joints) -> FloorContact {
        let mut p = self.probe();
        p.set(q);
        p.floor_contact()
    }

    /// Both worst distances at `q`, from one FK.
    pub fn clearance(&self, q: &Joints) -> Clearance {
        let mut p = self.probe();
        p.set(q);
        Clearance {
            self_contact: p.closest_self_below(f64::INFINITY, false),
            floor: p.floor_contact(),
            scene: p.closest_scene_below(f64::INFINITY, false),
            surface: p.closest_surface_below(0.0),
        }
    }

    /// Whether the straight joint-space motion from `a` to `b` is free, checked at configurations at
    /// most `resolution` rad apart (max-norm), both ends included: the ends first, then the interior
    /// coarse to fine (midpoint first), [`LANES`] configurations at a time
    /// ([`CollisionWorld::free_flags`]), stopping at the first batch with a collision. Allocation free.
    pub fn segment_is_free(&self, a: &Joints, b: &Joints, resolution: f64) -> bool {
        let mut p = self.probe();
        segment_lanes_free(&mut p, a, b, resolution, Ends::Both)
    }

    /// [`CollisionWorld::segment_is_free`] without `a` (the caller knows it to be free): `b` and the
    /// interior in one batched pass (a tree's extension from `a` to a new `b`).
    pub fn segment_to_is_free(&self, a: &Joints, b: &Joints, resolution: f64) -> bool {
        let mut p = self.probe();
        segment_lanes_free(&mut p, a, b, resolution, Ends::B)
    }

    /// [`CollisionWorld::segment_is_free`] with the end points excluded (the caller knows them to be
    /// free).
    pub fn segment_interior_is_free(&self, a: &Joints, b: &Joints, resolution: f64) -> bool {
        let mut p = self.probe();
        segment_lanes_free(&mut p, a, b, resolution, Ends::None)
    }

    /// The configurations of `qs` (at most [`LANES`]) the lanes prove free of the floor and of
    /// self-collision (tuned spheres and real surface): bit k for `qs[k]`. Only the scene is left to
    /// check for those; the others may or may not be free. `0` when lanes are off for this world.
    pub fn robot_free_lanes(&self, qs: &[Joints]) -> u32 {
        if qs.is_empty() || qs.len() > LANES {
            return 0;
        }
        self.decide_lanes(qs, false).map_or(0, |v| v.free)
    }

    /// The configurations of `qs` (at most [`LANES`]) the lanes prove beyond each of `gaps`: the
    /// tuned-sphere self distance, the real-surface self bound and the floor clearance (see
    /// [`super::lanes::Beyond`]); all `0` when lanes are off for this world.
    pub(crate) fn robot_beyond_lanes(&self, qs: &[Joints], gaps: Gaps) -> Beyond {
        if qs.is_empty() || qs.len() > LANES {
            return Beyond::default();
        }
        match self.robot.lanes().filter(|_| self.lanes) {
            Some(model) => model.beyond(
                qs,
                self.robot.robot_padding(),
                self.environment_surface().is_some(),
                gaps,
            ),
            None => Beyond::default(),
        }
    }

    /// The lanes' verdict of `qs` (1 to [`LANES`] configurations), with the scene pass when
    /// `with_scene`; `None` when lanes are off for this world or its robot has no lane model.
    fn decide_lanes(&self, qs: &[Joints], with_scene: bool) -> Option<LaneVerdict> {
        let model = self.robot.lanes().filter(|_| self.lanes)?;
        let scene = if with_scene {
            self.lanes_scene(f64::from(super::LANE_MARGIN))
        } else {
            None
        };
        Some(model.decide(
            qs,
            self.robot.robot_padding(),
            self.environment_surface().is_some(),
            scene,
        ))
    }

    /// Whether each of `qs` is free: [`CollisionWorld::is_free`]'s verdict of each, the robot's layers
    /// decided [`LANES`] configurations at a time in `f32` lanes, the rest (undecided lanes, the scene)
    /// by the scalar check.
    pub fn free_flags(&self, qs: &[Joints]) -> Vec<bool> {
        let mut p = self.probe();
        let mut out = Vec::with_capacity(qs.len());
        for chunk in qs.chunks(LANES) {
            let m = lanes_check(&mut p, chunk, false);
            out.extend((0..chunk.len()).map(|k| m & (1 << k) != 0));
        }
        out
    }

    /// The first waypoint or edge of the polyline `path` that is not free at `resolution`, as the
    /// waypoint indices of that edge (`(i − 1, i)` for a colliding waypoint `i`, `(0, 0)` for the
    /// first), or `None` when the whole path is free. Waypoints and edges [`LANES`] configurations at a
    /// time.
    pub fn path_collision(&self, path: &[Joints], resolution: f64) -> Option<(usize, usize)> {
        let mut p = self.probe();
        for (c, chunk) in path.chunks(LANES).enumerate() {
            let m = lanes_check(&mut p, chunk, false);
            let full = (1u32 << chunk.len()) - 1;
            if m != full {
                let i = c * LANES + (!m).trailing_zeros() as usize;
                return Some((i.saturating_sub(1), i));
            }
        }
        path.windows(2)
            .position(|w| !segment_lanes_free(&mut p, &w[0], &w[1], resolution, Ends::None))
            .map(|i| (i, i + 1))
    }
}

/// The lanes' verdicts of `qs` (at most [`LANES`]) completed by the scalar check: the free mask, or with
/// `stop`, `0` as soon as one configuration is known not to be free (the other bits then unset).
fn lanes_check(p: &mut WorldProbe, qs: &[Joints], stop: bool) -> u32 {
    let world = p.world();
    let Some(v) = world.decide_lanes(qs, true) else {
        let mut m = 0;
        for (k, q) in qs.iter().enumerate() {
            p.set(q);
            if p.is_free() {
                m |= 1 << k;
            } else if stop {
                return 0;
            }
        }
        return m;
    };
    if stop && v.colliding != 0 {
        return 0;
    }
    let mut m = 0;
    for (k, q) in qs.iter().enumerate() {
        let bit = 1u32 << k;
        if v.colliding & bit != 0 {
            continue;
        }
        let free = if v.free & bit != 0 {
            !world.has_scene() || v.scene_clear & bit != 0 || {
                p.set(q);
                p.closest_scene_below(0.0, true).is_none()
            }
        } else {
            p.set(q);
            p.is_free()
        };
        if free {
            m |= bit;
        } else if stop {
            return 0;
        }
    }
    m
}

/// Which end points of a segment are checked besides its interior.
#[derive(Clone, Copy)]
enum Ends {
    Both,
    B,
    None,
}

/// Whether every checked configuration of a → b is free: the `ends` asked for first, then the interior
/// at most `resolution` apart coarse to fine, [`LANES`] at a time, stopping at the first batch that is
/// not all free.
fn segment_lanes_free(
    p: &mut WorldProbe,
    a: &Joints,
    b: &Joints,
    resolution: f64,
    ends: Ends,
) -> bool {
    let mut batch = [[0.0; super::DOF]; LANES];
    let mut n = 0;
    if matches!(ends, Ends::Both) {
        batch[n] = *a;
        n += 1;
    }
    if matches!(ends, Ends::Both | Ends::B) {
        batch[n] = *b;
        n += 1;
    }
    let steps = interpolation_steps(a, b, resolution);
    for k in coarse_to_fine(steps) {
        batch[n] = lerp(a, b, k as f64 / steps as f64);
        n += 1;
        if n == LANES {
            if lanes_check(p, &batch, true) == 0 {
                return false;
            }
            n = 0;
        }
    }
    n == 0 || lanes_check(p, &batch[..n], true) != 0
}

/// The interior indices 1..steps, coarse to fine (midpoint first): k = (2m + 1) · 2^tz for decreasing
/// tz covers each exactly once.
fn coarse_to_fine(steps: usize) -> impl Iterator<Item = usize> {
    let top = if steps < 2 {
        None
    } else {
        Some(usize::BITS - 1 - (steps - 1).leading_zeros())
    };
    top.into_iter().flat_map(move |top| {
        (0..=top).rev().flat_map(move |tz| {
            let stride = 1usize << tz;
            (stride..steps).step_by(2 * stride)
        })
    })
}

impl Robot {
    /// The floor clearance at `q` the environment check decides on (the robot's
    /// [`CollisionWorld`]): the lowest real surface (surface points − covering radius) of the
    /// floor-checked links, less the robot padding; the covering spheres when the robot has no
    /// surface points.
    pub fn floor_clearance(&self, q: &Joints) -> FloorContact {
        CollisionWorld::new(self).floor_clearance(q)
    }

    /// Whether the real surfaces of a checked pair may touch at `q`: the surface points' bound
    /// ([`super::SurfacePoints::closest_pair_below`]) below zero; `false` for a robot without surface
    /// points.
    pub fn in_surface_contact(&self, q: &Joints) -> bool {
        let world = CollisionWorld::new(self);
        let mut probe = world.probe();
        probe.set(q);
        probe.closest_surface_below(0.0).is_some()
    }

    /// Whether `q` is above the floor and free of self-collision: the tuned spheres apart and the real
    /// surfaces apart (what the validator's `floor`, `self_collision` and `self_surface` checks ask).
    /// One FK for the three (the robot's [`CollisionWorld`]).
    pub fn is_collision_free(&self, q: &Joints) -> bool {
        CollisionWorld::new(self).is_free(q)
    }

    /// Whether the straight joint-space motion from `a` to `b` is collision free, checked at
    /// configurations at most `resolution` rad apart (max-norm), both ends included.
    pub fn motion_is_collision_free(&self, a: &Joints, b: &Joints, resolution: f64) -> bool {
        let steps = interpolation_steps(a, b, resolution);
        // Check the middle first (bisection order): collisions are found earlier on average.
        let mut order: Vec<usize> = (0..=steps).collect();
        order.sort_by_key(|&k| bit_reverse_key(k, steps));
        order.into_iter().all(|k| {
            let t = k as f64 / steps as f64;
            self.is_collision_free(&lerp(a, b, t))
        })
    }
}

/// Sort key visiting 0..=n in a coarse-to-fine order.
fn bit_reverse_key(k: usize, n: usize) -> (u32, usize) {
    if k == 0 || k == n {
        return (0, k);
    }
    (k.trailing_zeros().wrapping_neg(), k)
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{RngExt, SeedableRng};

    fn random_configurations(r: &Robot, n: usize, seed: u64) -> Vec<Joints> {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
        (0..n)
            .map(|_| {
                std::array::from_fn(|j| rng.random_range(r.limits.q_min[j]..r.limits.q_max[j]))
            })
            .collect()
    }

    #[test]
    fn agrees_with_the_robot_checks_on_random_configurations() {
        let r = Robot::panda().unwrap();
        let w = CollisionWorld::new(&r);
        let (mut free, mut self_hits, mut floor_hits) = (0, 0, 0);
        for q in random_configurations(&r, 3000, 3) {
            assert_eq!(w.is_free(&q), r.is_collision_free(&q), "{q:?}");
            let c = w.closest_self_contact(&q);
            assert_eq!(c, r.closest_self_contact(&q), "{q:?}");
            let f = w.floor_clearance(&q);
            assert_eq!(f, r.floor_clearance(&q), "{q:?}");
            let both = w.clearance(&q);
            assert_eq!((both.self_contact, both.floor), (c, f));
            assert_eq!(both.is_free(), r.is_collision_free(&q));
            free += w.is_free(&q) as usize;
            self_hits += r.in_self_collision(&q) as usize;
            floor_hits += (f.clearance < 0.0) as usize;
        }
        // Every outcome occurs, so the agreement means something.
        assert!(
            free > 0 && self_hits > 0 && floor_hits > 0,
            "{free} {self_hits} {floor_hits}"
        );
    }

    #[test]
    fn a_reused_probe_agrees_with_fresh_checks() {
        let r = Robot::panda().unwrap();
        let w = CollisionWorld::new(&r);
        let mut p = w.probe();
        for q in random_configurations(&r, 500, 5) {
            p.set(&q);
            let tcp = p.link_pose(r.tcp_link());
            assert!((tcp.translation.vector - r.tcp(&q).translation.vector).norm() < 1e-12);
            assert_eq!(p.is_free(), r.is_collision_free(&q));
            assert_eq!(
                p.closest_self_below(f64::INFINITY, false),
                r.closest_self_contact(&q)
            );
            // A bound prunes: nothing is reported at or above it.
            let c = r.closest_self_contact(&q).unwrap();
            assert_eq!(p.closest_self_below(c.distance, false), None);
            assert_eq!(p.floor_contact(), r.floor_clearance(&q));
        }
    }

    /// Every checked pair, every sphere pair, no bounding sphere and no skip: the reference for
    /// `closest_self_below`'s pruning. The same arithmetic per sphere pair, so equal means bit for bit.
    fn brute_force_self_below(r: &Robot, q: &Joints, below: f64) -> Option<Contact> {
        let frames = r.frames(q);
        let mut found: Option<Contact> = None;
        for &(a, b) in &r.collision_pairs {
            let (pa, pb) = (r.link_pose(&frames, a), r.link_pose(&frames, b));
            let mut d_min = f64::INFINITY;
            for s1 in &r.links[a].spheres {
                for s2 in &r.links[b].spheres {
                    let d = (pa * s1.center - pb * s2.center).norm() - s1.radius - s2.radius;
                    d_min = d_min.min(d);
                }
            }
            if d_min < found.map_or(below, |c| c.distance) {
                found = Some(Contact {
                    link_a: a,
                    link_b: b,
                    distance: d_min,
                });
            }
        }
        found
    }

    #[test]
    fn the_pruned_self_query_is_the_brute_force_minimum_at_every_bound() {
        let r = Robot::panda().unwrap();
        let w = CollisionWorld::new(&r);
        let mut p = w.probe();
        let mut reported = 0;
        for q in random_configurations(&r, 400, 17) {
            p.set(&q);
            let all = brute_force_self_below(&r, &q, f64::INFINITY).unwrap();
            let d = all.distance;
            // Around the answer (where a skip would go wrong first), and a spread of bounds.
            for below in [
                f64::INFINITY,
                d + 1e-6,
                d + 1e-15,
                d,
                d - 1e-15,
                d - 1e-3,
                0.0,
                0.05,
            ] {
                let got = p.closest_self_below(below, false);
                assert_eq!(
                    got,
                    brute_force_self_below(&r, &q, below),
                    "q {q:?}, below {below}"
                );
                reported += usize::from(got.is_some());
            }
        }
        // Both outcomes occur, so the agreement means something.
        assert!(reported > 400 && reported < 3200, "{reported}");
    }

    #[test]
    fn segments_and_paths_agree_with_the_robot_checks() {
        let r = Robot::panda().unwrap();
        let w = CollisionWorld::new(&r);
        let qs = random_configurations(&r, 200, 9);
        let mut blocked = 0;
        for ab in qs.chunks(2) {
            let (a, b) = (&ab[0], &ab[1]);
            let free = w.segment_is_free(a, b, 0.05);
            assert_eq!(free, r.motion_is_collision_free(a, b, 0.05));
            let interior = (1..interpolation_steps(a, b, 0.05)).all(|k| {
                let s = k as f64 / interpolation_steps(a, b, 0.05) as f64;
                r.is_collision_free(&lerp(a, b, s))
            });
            assert_eq!(w.segment_interior_is_free(a, b, 0.05), interior);
            blocked += !free as usize;
        }
        assert!(blocked > 0 && blocked < 100, "{blocked}");
        // Paths: the first colliding waypoint or edge, as the planners' check reports it.
        let mut hits = 0;
        for path in qs.chunks(4) {
            let got = w.path_collision(path, 0.05);
            // Brute force with the robot's own checks: the first colliding waypoint, else the first
            // edge whose motion collides.
            let expected = match path.iter().position(|q| !r.is_collision_free(q)) {
                Some(i) => Some((i.saturating_sub(1), i)),
                None => path
                    .windows(2)
                    .position(|e| !r.motion_is_collision_free(&e[0], &e[1], 0.05))
                    .map(|i| (i, i + 1)),
            };
            assert_eq!(got, expected, "{path:?}");
            hits += got.is_some() as usize;
        }
        assert!(hits > 0 && hits < 50, "{hits}");
        let ready = crate::robot::READY;
        let mut up = ready;
        up[0] += 0.5;
        let folded = [0.0, 0.0, 0.0, -3.0, 0.0, 0.2, 0.0];
        assert_eq!(w.path_collision(&[ready, up], 0.05), None);
        assert_eq!(w.path_collision(&[ready, up, folded], 0.05), Some((1, 2)));
        assert_eq!(w.path_collision(&[folded, ready], 0.05), Some((0, 0)));
    }
}
