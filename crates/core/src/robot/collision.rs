//! Self-collision on the tuned sphere model and the floor check on the covering model (environment
//! spheres + robot padding), each with a bounding-sphere first pass.

use super::{Frames, Joints, Robot, Transform};
use nalgebra::Point3;

/// Most spheres the checker holds on the stack (the Panda has 59); the loader refuses more.
pub(crate) const MAX_SPHERES: usize = 128;
/// Most links the checker holds on the stack.
pub(crate) const MAX_LINKS: usize = 16;

/// The closest (or most overlapping) checked link pair.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Contact {
    pub link_a: usize,
    pub link_b: usize,
    /// Signed distance between the two closest spheres' surfaces, m; negative when they overlap.
    pub distance: f64,
}

/// The lowest point of the floor-checked links.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FloorContact {
    pub link: usize,
    /// Height above the floor of the lowest real surface (surface points − covering radius − robot
    /// padding; the covering spheres' for a robot without points), m; negative below it.
    pub clearance: f64,
}

/// World-frame sphere centres, computed per link on first use.
struct SphereCache {
    poses: [Option<Transform>; MAX_LINKS],
    centers: [Point3<f64>; MAX_SPHERES],
    done: [bool; MAX_LINKS],
}

impl Robot {
    fn pose_cached(&self, frames: &Frames, cache: &mut SphereCache, link: usize) -> Transform {
        if let Some(p) = cache.poses[link] {
            return p;
        }
        let p = self.link_pose(frames, link);
        cache.poses[link] = Some(p);
        p
    }

    fn ensure_centers(&self, frames: &Frames, cache: &mut SphereCache, link: usize) {
        let off = self.sphere_offsets[link];
        if !cache.done[link] {
            let pose = self.pose_cached(frames, cache, link);
            for (k, s) in self.links[link].spheres.iter().enumerate() {
                cache.centers[off + k] = pose * s.center;
            }
            cache.done[link] = true;
        }
    }

    fn new_cache() -> SphereCache {
        SphereCache {
            poses: [None; MAX_LINKS],
            centers: [Point3::origin(); MAX_SPHERES],
            done: [false; MAX_LINKS],
        }
    }

    /// Signed distance of the closest checked pair, found with bounding-sphere pruning. With
    /// `stop_on_overlap`, returns the first overlapping pair found (fast path for planners).
    fn closest_pair(&self, q: &Joints, stop_on_overlap: bool) -> Option<Contact> {
        let frames = self.frames(q);
        let mut cache = Self::new_cache();
        let mut best: Option<Contact> = None;
        for &(a, b) in &self.collision_pairs {
            let (la, lb) = (&self.links[a], &self.links[b]);
            if la.spheres.is_empty() || lb.spheres.is_empty() {
                continue;
            }
            let pa = self.pose_cached(&frames, &mut cache, a) * la.bounding.center;
            let pb = self.pose_cached(&frames, &mut cache, b) * lb.bounding.center;
            let bound = (pa - pb).norm() - la.bounding.radius - lb.bounding.radius;
            let best_d = best.map_or(f64::INFINITY, |c| c.distance);
            if bound >= best_d || (stop_on_overlap && bound >= 0.0) {
                continue;
            }
            self.ensure_centers(&frames, &mut cache, a);
            self.ensure_centers(&frames, &mut cache, b);
            let (oa, ob) = (self.sphere_offsets[a], self.sphere_offsets[b]);
            let ca = &cache.centers[oa..oa + la.spheres.len()];
            let cb = &cache.centers[ob..ob + lb.spheres.len()];
            let mut d_min = f64::INFINITY;
            for (c1, s1) in ca.iter().zip(&la.spheres) {
                for (c2, s2) in cb.iter().zip(&lb.spheres) {
                    let d = (c1 - c2).norm() - s1.radius - s2.radius;
                    if d < d_min {
                        d_min = d;
                    }
                }
            }
            if d_min < best_d {
                best = Some(Contact {
                    link_a: a,
                    link_b: b,
                    distance: d_min,
                });
                if stop_on_overlap && d_min < 0.0 {
                    return best;
                }
            }
        }
        best
    }

    /// Whether any checked pair of spheres overlaps at `q`.
    pub fn in_self_collision(&self, q: &Joints) -> bool {
        self.closest_pair(q, true).is_some_and(|c| c.distance < 0.0)
    }

    /// The closest checked link pair at `q` (negative distance: overlap), for reports.
    pub fn closest_self_contact(&self, q: &Joints) -> Option<Contact> {
        self.closest_pair(q, false)
    }

    /// The lowest environment sphere surface (covering model + robot padding) of the floor-checked
    /// links: a lower bound of the real surface's height above the floor, less the padding (the broad
    /// phase alone; what the check decided before the real surface did).
    pub fn covering_floor_clearance(&self, q: &Joints) -> FloorContact {
        let frames = self.frames(q);
        let mut worst = FloorContact {
            link: 0,
            clearance: f64::INFINITY,
        };
        let pad = self.robot_padding;
        for &l in &self.floor_links {
            let link = &self.links[l];
            let pose = self.link_pose(&frames, l);
            let b = pose * link.environment_bounding.center;
            if b.z - link.environment_bounding.radius - pad - self.floor_z >= worst.clearance {
                continue;
            }
            for s in &link.environment_spheres {
                let z = (pose * s.center).z - s.radius - pad - self.floor_z;
                if z < worst.clearance {
                    worst = FloorContact {
                        link: l,
                        clearance: z,
                    };
                }
            }
        }
        worst
    }
}

/// Number of intervals so that consecutive configurations are at most `resolution` apart.
pub fn interpolation_steps(a: &Joints, b: &Joints, resolution: f64) -> usize {
    let d = a
        .iter()
        .zip(b)
        .map(|(x, y)| (x - y).abs())
        .fold(0.0, f64::max);
    ((d / resolution).ceil() as usize).max(1)
}

/// Linear interpolation between configurations.
pub fn lerp(a: &Joints, b: &Joints, t: f64) -> Joints {
    std::array::from_fn(|j| a[j] + (b[j] - a[j]) * t)
}

#[cfg(test)]
mod tests {
    use super::*;

    use crate::robot::READY;

    #[test]
    fn ready_pose_is_free() {
        let r = Robot::panda().unwrap();
        assert!(r.is_collision_free(&READY));
        let c = r.closest_self_contact(&READY).unwrap();
        assert!(c.distance > 0.0);
        assert!(r.floor_clearance(&READY).clearance > 0.0);
    }

    #[test]
    fn folded_elbow_brings_the_hand_into_the_upper_arm() {
        let r = Robot::panda().unwrap();
        // Elbow folded fully with the wrist straight: the hand comes back down onto links 1–2.
        let q = [0.0, 0.0, 0.0, -3.0, 0.0, 0.2, 0.0];
        assert!(r.in_self_collision(&q));
        let c = r.closest_self_contact(&q).unwrap();
        assert!(c.distance < 0.0);
        let names = (
            r.links[c.link_a].name.as_str(),
            r.links[c.link_b].name.as_str(),
        );
        assert!(
            ["panda_link0", "panda_link1", "panda_link2"].contains(&names.0),
            "{names:?}"
        );
        // Unfolding the elbow frees it.
        assert!(!r.in_self_collision(&[0.0, 0.0, 0.0, -1.5, 0.0, 1.5, 0.0]));
    }

    #[test]
    fn reaching_down_hits_the_floor() {
        let r = Robot::panda().unwrap();
        // Shoulder tipped forward flat with the elbow straight: the hand is far below z = 0.
        let q = [0.0, 1.76, 0.0, -0.07, 0.0, 1.5, 0.0];
        let f = r.floor_clearance(&q);
        assert!(f.clearance < 0.0, "{f:?}");
        assert!(!r.is_collision_free(&q));
    }

    #[test]
    fn fast_and_full_checks_agree_on_random_configurations() {
        use rand::{RngExt, SeedableRng};
        let r = Robot::panda().unwrap();
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
        let mut collisions = 0;
        for _ in 0..5000 {
            let q: Joints =
                std::array::from_fn(|j| rng.random_range(r.limits.q_min[j]..r.limits.q_max[j]));
            let fast = r.in_self_collision(&q);
            let full = r.closest_self_contact(&q).unwrap().distance < 0.0;
            assert_eq!(fast, full, "{q:?}");
            collisions += fast as usize;
        }
        assert!(collisions > 0 && collisions < 5000);
    }

    #[test]
    fn motion_check_catches_a_collision_in_the_middle() {
        let r = Robot::panda().unwrap();
        let a = [0.0, 1.0, 0.0, -0.5, 0.0, 1.5, 0.0];
        let b = [0.0, -1.0, 0.0, -0.5, 0.0, 1.5, 0.0];
        assert_eq!(interpolation_steps(&a, &b, 0.05), 40);
        let brute = (0..=40).all(|k| r.is_collision_free(&lerp(&a, &b, k as f64 / 40.0)));
        assert_eq!(r.motion_is_collision_free(&a, &b, 0.05), brute);
    }
}
