//! The real arm's surface, sampled: the points of `models/panda.surface-points.json`
//! (`scripts/surface_points.py`: the detailed meshes of the `franka_panda` model in the pinned
//! `pybullet` wheel, in our link frames), and what they bound.
//!
//! Each link carries points `P` and a covering radius `h`: every point of the link's real surface lies
//! within `h` of a point of `P`. So for two links, the distance between their real surfaces is at least
//! `d(P_a, P_b) − h_a − h_b`, and a link's real surface is at least `min_z(P) − h` above the floor;
//! [`SurfacePoints::clearance`] computes those bounds at a configuration. The covering model's spheres
//! contain every point's `h`-ball (the test in this file), which makes them a sound pruning bound: a
//! pair whose environment spheres are `s` apart has a bound ≥ `s`.

use super::surface_tree::PointTree;
use super::{Joints, Robot, Sphere, Transform};
use base64::Engine as _;
use nalgebra::Point3;
use serde::Deserialize;
use std::collections::HashMap;
use std::sync::OnceLock;

/// The committed surface points of the Panda, for tests and measurements (the path; [`PANDA_SURFACE_POINTS`] is its text).
pub const PANDA_SURFACE_POINTS_FILE: &str = "models/panda.surface-points.json";

/// That file, embedded: [`Robot::panda`] carries its points for the validator's `self_surface` check.
pub const PANDA_SURFACE_POINTS: &str = include_str!("../../../../models/panda.surface-points.json");

/// Errors while reading a surface-points file.
#[derive(Debug, thiserror::Error)]
pub enum SurfaceError {
    #[error("cannot read {path}: {source}")]
    Io {
        path: String,
        source: std::io::Error,
    },
    #[error("surface points JSON: {0}")]
    Json(String),
    #[error("surface points of link `{link}`: {reason}")]
    Link { link: String, reason: String },
}

#[derive(Deserialize)]
struct FileLink {
    covering_radius_m: f64,
    count: usize,
    points_i16le_b64: String,
}

#[derive(Deserialize)]
struct File {
    /// The points' name (`panda-surface-v2`), reported by the validator.
    model: String,
    unit: f64,
    links: HashMap<String, FileLink>,
}

/// One link's surface points (link frame, m) and covering radius, in a bounding-sphere tree
/// ([`PointTree`]: the bounds below are branch-and-bound queries of it).
#[derive(Debug, Clone)]
pub struct LinkSurface {
    pub link: usize,
    pub tree: PointTree,
    /// The tree of the points' convex hull vertices, built on first use ([`LinkSurface::lowest_tree`]).
    hull: OnceLock<Option<PointTree>>,
}

impl LinkSurface {
    /// The link's points in a tree, and the tree its lowest-point queries use (the floor).
    pub fn new(link: usize, tree: PointTree) -> Self {
        LinkSurface {
            link,
            tree,
            hull: OnceLock::new(),
        }
    }

    /// The tree for [`PointTree::lowest_below`]: the hull vertices' ([`PointTree::hull_tree`]: the same
    /// lowest point from about a tenth of the points), or the full tree where the hull is not trusted.
    /// The hull is built on the first call (tens of ms a link); [`SurfacePoints::prepare_floor`] builds
    /// them ahead.
    pub fn lowest_tree(&self) -> &PointTree {
        self.hull
            .get_or_init(|| self.tree.hull_tree())
            .as_ref()
            .unwrap_or(&self.tree)
    }

    /// The points (link frame, m), in the tree's order.
    pub fn points(&self) -> &[Point3<f64>] {
        self.tree.points()
    }

    /// Every point of the real surface lies within this distance of a point, m.
    pub fn covering_radius(&self) -> f64 {
        self.tree.covering_radius()
    }
}

/// The surface points of every link that has them.
#[derive(Debug, Clone)]
pub struct SurfacePoints {
    /// The file's `model` name (`panda-surface-v2`).
    pub model: String,
    /// Indexed by link (`None`: no points for that link).
    pub links: Vec<Option<LinkSurface>>,
}

/// Lower bounds of the real surfaces' distances at one configuration (m).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SurfaceClearance {
    /// The closest checked link pair: `d(P_a, P_b) − h_a − h_b` (`None` when it is at least the bound
    /// the caller passed, or no pair has points).
    pub self_pair: Option<(usize, usize, f64)>,
    /// The lowest link: `min_z(P) − h − floor_z` over the floor links (`None` as above).
    pub floor: Option<(usize, f64)>,
    /// The closest checked pair on the covering model (environment spheres, no padding), exact
    /// whatever the bound passed: what a self-collision check on the covering model would see.
    pub covering_self: Option<(usize, usize, f64)>,
}

/// The smallest real-surface bounds over many configurations (m), as [`SurfaceClearance`]: `None`
/// where every configuration kept at least the threshold the caller passed.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct SurfaceAudit {
    /// Configurations looked at.
    pub configurations: usize,
    pub self_pair: Option<(usize, usize, f64)>,
    pub floor: Option<(usize, f64)>,
    /// Exact minimum over the configurations (see [`SurfaceClearance::covering_self`]).
    pub covering_self: Option<(usize, usize, f64)>,
}

impl SurfacePoints {
    /// Read a surface-points file for `robot` (links by name; unknown names are refused).
    pub fn load(robot: &Robot, path: &std::path::Path) -> Result<Self, SurfaceError> {
        let text = std::fs::read_to_string(path).map_err(|source| SurfaceError::Io {
            path: path.display().to_string(),
            source,
        })?;
        Self::from_json(robot, &text)
    }

    /// Parse the JSON text of a surface-points file.
    pub fn from_json(robot: &Robot, text: &str) -> Result<Self, SurfaceError> {
        let file: File =
            serde_json::from_str(text).map_err(|e| SurfaceError::Json(e.to_string()))?;
        let mut links = vec![None; robot.links.len()];
        for (name, l) in file.links {
            let bad = |reason: String| SurfaceError::Link {
                link: name.clone(),
                reason,
            };
            let link = robot
                .link_index(&name)
                .ok_or_else(|| bad("no such link in the robot model".into()))?;
            let raw = base64::engine::general_purpose::STANDARD
                .decode(&l.points_i16le_b64)
                .map_err(|e| bad(format!("points_i16le_b64: {e}")))?;
            if raw.len() != 6 * l.count {
                return Err(bad(format!(
                    "{} bytes of points, expected 6 × count = {}",
                    raw.len(),
                    6 * l.count
                )));
            }
            if !(l.covering_radius_m.is_finite() && l.covering_radius_m >= 0.0) {
                return Err(bad(format!("covering_radius_m {}", l.covering_radius_m)));
            }
            let coord =
                |k: usize| f64::from(i16::from_le_bytes([raw[2 * k], raw[2 * k + 1]])) * file.unit;
            let points = (0..l.count)
                .map(|i| Point3::new(coord(3 * i), coord(3 * i + 1), coord(3 * i + 2)))
                .collect();
            let tree = PointTree::new(points, l.covering_radius_m)
                .ok_or_else(|| bad("no points".into()))?;
            links[link] = Some(LinkSurface::new(link, tree));
        }
        Ok(SurfacePoints {
            model: file.model,
            links,
        })
    }

    /// The bounds at `q` that are below `below` (pass `f64::INFINITY` for the exact values): the checked
    /// pairs and the floor links of `robot`. Pairs and links whose environment spheres (no padding)
    /// already keep them at or above `below` are skipped without looking at their points, so a running
    /// minimum over many configurations is cheap.
    pub fn clearance(&self, robot: &Robot, q: &Joints, below: f64) -> SurfaceClearance {
        self.clearance_below(robot, q, below, below)
    }

    /// The smallest bounds over `configurations` (a trajectory as the validator sweeps it:
    /// [`deft_core::validate::Validator::swept_configurations`]) that are below `below`. Each
    /// configuration prunes against the smallest bound found so far, so a trajectory far from contact
    /// costs about one sphere pass per configuration.
    pub fn audit<'q>(
        &self,
        robot: &Robot,
        configurations: impl IntoIterator<Item = &'q Joints>,
        below: f64,
    ) -> SurfaceAudit {
        let mut out = SurfaceAudit::default();
        for q in configurations {
            out.configurations += 1;
            let self_below = out.self_pair.map_or(below, |(_, _, d)| d);
            let floor_below = out.floor.map_or(below, |(_, d)| d);
            let c = self.clearance_below(robot, q, self_below, floor_below);
            out.self_pair = c.self_pair.or(out.self_pair);
            out.floor = c.floor.or(out.floor);
            if let Some(cs) = c.covering_self
                && out.covering_self.is_none_or(|(_, _, d)| cs.2 < d)
            {
                out.covering_self = Some(cs);
            }
        }
        out
    }

    fn clearance_below(
        &self,
        robot: &Robot,
        q: &Joints,
        self_below: f64,
        floor_below: f64,
    ) -> SurfaceClearance {
        let frames = robot.frames(q);
        let poses: Vec<_> = (0..robot.links.len())
            .map(|l| robot.link_pose(&frames, l))
            .collect();
        let world = |l: usize, s: &Sphere| Sphere {
            center: poses[l] * s.center,
            radius: s.radius,
        };
        let mut covering_self: Option<(usize, usize, f64)> = None;
        for &(a, b) in &robot.collision_pairs {
            if self.links[a].is_none() || self.links[b].is_none() {
                continue;
            }
            let ea: Vec<Sphere> = robot
                .environment_spheres(a)
                .iter()
                .map(|s| world(a, s))
                .collect();
            let apart = robot
                .environment_spheres(b)
                .iter()
                .map(|s| world(b, s))
                .flat_map(|y| {
                    ea.iter()
                        .map(move |x| (x.center - y.center).norm() - x.radius - y.radius)
                })
                .fold(f64::INFINITY, f64::min);
            if covering_self.is_none_or(|(_, _, d)| apart < d) {
                covering_self = Some((a, b, apart));
            }
        }
        SurfaceClearance {
            self_pair: self.closest_pair_below(robot, &poses, self_below),
            floor: self.lowest_below(robot, &poses, floor_below),
            covering_self,
        }
    }

    /// The checked pair of `robot` with the smallest real-surface bound below `below`, at the link
    /// poses `world_from_link` (indexed by link): `(link_a, link_b, d(P_a, P_b) − h_a − h_b)`. Pairs
    /// without points are skipped. What the validator's `self_surface` check computes.
    pub fn closest_pair_below(
        &self,
        robot: &Robot,
        world_from_link: &[Transform],
        below: f64,
    ) -> Option<(usize, usize, f64)> {
        let mut best = below;
        let mut found = None;
        for &(a, b) in &robot.collision_pairs {
            if let Some(d) = self.pair_below(a, b, world_from_link, best) {
                best = d;
                found = Some((a, b, d));
            }
        }
        found
    }

    /// The real-surface bound of links `a` and `b` when it is below `below` (`None` also when either
    /// has no points).
    pub fn pair_below(
        &self,
        a: usize,
        b: usize,
        world_from_link: &[Transform],
        below: f64,
    ) -> Option<f64> {
        let (Some(sa), Some(sb)) = (&self.links[a], &self.links[b]) else {
            return None;
        };
        let a_from_b = world_from_link[a].inverse() * world_from_link[b];
        sa.tree.bound_below(&sb.tree, &a_from_b, below)
    }

    /// Builds the floor links' hull trees now ([`LinkSurface::lowest_tree`]), so that no request pays
    /// for them (a server calls it at start).
    pub fn prepare_floor(&self, robot: &Robot) {
        // One thread a link: the links are independent, and a process waits for this once (later
        // calls find every hull built and spawn nothing).
        std::thread::scope(|scope| {
            for &l in &robot.floor_links {
                if let Some(s) = &self.links[l]
                    && s.hull.get().is_none()
                {
                    scope.spawn(|| s.lowest_tree());
                }
            }
        });
    }

    /// The floor link with the lowest real surface below `below` (height above `robot.floor_z`).
    pub fn lowest_below(
        &self,
        robot: &Robot,
        world_from_link: &[Transform],
        below: f64,
    ) -> Option<(usize, f64)> {
        let mut best = below;
        let mut found = None;
        for &l in &robot.floor_links {
            let Some(s) = &self.links[l] else { continue };
            if let Some(z) = s
                .lowest_tree()
                .lowest_below(&world_from_link[l], best + robot.floor_z)
            {
                best = z - robot.floor_z;
                found = Some((l, best));
            }
        }
        found
    }
}

/// For tests: a seeded configuration of `robot` whose tuned spheres keep every checked pair apart and
/// whose links are above the floor, but where the real surfaces of a checked pair may touch (bound
/// below −2 mm), with its link poses. The tests of the checks above the robot use it (a pair the
/// sphere check passes and the real-surface check refuses). `None` when the robot has no surface
/// points or 50,000 seeded draws find none.
pub fn surface_contact_configuration(robot: &Robot) -> Option<(Joints, Vec<Transform>)> {
    use rand::{RngExt, SeedableRng};
    let surface = robot.surface()?;
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(18);
    for _ in 0..50_000 {
        let q: Joints =
            std::array::from_fn(|j| rng.random_range(robot.limits.q_min[j]..robot.limits.q_max[j]));
        let f = robot.frames(&q);
        let poses: Vec<Transform> = (0..robot.links.len())
            .map(|l| robot.link_pose(&f, l))
            .collect();
        if !robot.in_self_collision(&q)
            && robot.floor_clearance(&q).clearance > 0.0
            && surface.closest_pair_below(robot, &poses, -0.002).is_some()
        {
            return Some((q, poses));
        }
    }
    None
}

#[cfg(test)]
mod tests {
    use super::*;

    fn panda_points(r: &Robot) -> SurfacePoints {
        let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("../..")
            .join(PANDA_SURFACE_POINTS_FILE);
        SurfacePoints::load(r, &path).unwrap()
    }

    /// The covering model's promise: every surface point's h-ball (hence the real surface) lies inside
    /// one of its link's environment spheres, for every link with geometry (all configurations follow
    /// from the link frames).
    #[test]
    fn the_environment_spheres_cover_every_surface_point() {
        let r = Robot::panda().unwrap();
        let sp = panda_points(&r);
        let mut links = 0;
        for s in sp.links.iter().flatten() {
            let spheres = r.environment_spheres(s.link);
            let mut worst = f64::NEG_INFINITY;
            for p in s.points() {
                // How far the point's h-ball sticks out of the sphere it sticks out of least.
                let out = spheres
                    .iter()
                    .map(|e| (p - e.center).norm() + s.covering_radius() - e.radius)
                    .fold(f64::INFINITY, f64::min);
                worst = worst.max(out);
            }
            assert!(
                worst <= 1e-12,
                "{}: sticks out by {worst} m",
                r.links[s.link].name
            );
            assert!(
                s.points().len() > 1000 && s.covering_radius() > 0.0 && s.covering_radius() < 0.003
            );
            links += 1;
        }
        // link0 .. link7, the hand and both fingers.
        assert_eq!(links, 11);
    }

    /// The tuned self-collision spheres do not cover the arm (PANDA.md: up to 26 mm out), which is why
    /// the environment checks use the covering model.
    #[test]
    fn the_tuned_spheres_do_not_cover_the_surface() {
        let r = Robot::panda().unwrap();
        let sp = panda_points(&r);
        let link1 = r.link_index("panda_link1").unwrap();
        let s = sp.links[link1].as_ref().unwrap();
        let worst = s
            .points()
            .iter()
            .map(|p| {
                r.links[link1]
                    .spheres
                    .iter()
                    .map(|e| (p - e.center).norm() - e.radius)
                    .fold(f64::INFINITY, f64::min)
            })
            .fold(f64::NEG_INFINITY, f64::max);
        assert!(worst > 0.02 && worst < 0.03, "{worst}");
    }

    #[test]
    fn clearance_bounds_agree_with_brute_force_and_the_covering_spheres() {
        let r = Robot::panda().unwrap();
        let sp = panda_points(&r);
        let q = [0.0, 1.2, 0.0, -0.5, 0.0, 1.5, 0.0];
        let c = sp.clearance(&r, &q, f64::INFINITY);
        let (l, floor) = c.floor.unwrap();
        // Brute force over every floor link.
        let frames = r.frames(&q);
        let brute = r
            .floor_links
            .iter()
            .filter_map(|&l| sp.links[l].as_ref())
            .map(|s| {
                let pose = r.link_pose(&frames, s.link);
                s.points()
                    .iter()
                    .map(|p| (pose * p).z)
                    .fold(f64::INFINITY, f64::min)
                    - s.covering_radius()
            })
            .fold(f64::INFINITY, f64::min);
        assert!((floor - brute).abs() < 1e-12, "{floor} {brute}");
        // The covering spheres' floor clearance is a lower bound of the real surface's, which is
        // what the floor check decides on.
        assert!(
            r.covering_floor_clearance(&q).clearance <= floor,
            "{}",
            r.links[l].name
        );
        assert!((r.floor_clearance(&q).clearance - floor).abs() < 1e-12);
        let (_, _, d) = c.self_pair.unwrap();
        assert!(d > 0.0 && d.is_finite());
        // A bound at or below the values prunes them.
        let pruned = sp.clearance(&r, &q, d.min(floor) - 1e-9);
        assert_eq!((pruned.self_pair, pruned.floor), (None, None));
        // The covering spheres' pair distance is exact whatever the bound, and below the points' bound.
        let (_, _, cs) = pruned.covering_self.unwrap();
        assert_eq!(pruned.covering_self, c.covering_self);
        assert!(cs <= d, "{cs} {d}");
        // Folded onto itself: the real surfaces overlap.
        let folded = [0.0, 0.0, 0.0, -3.0, 0.0, 0.2, 0.0];
        let (_, _, d) = sp.clearance(&r, &folded, f64::INFINITY).self_pair.unwrap();
        assert!(d < 0.0, "{d}");
    }

    /// The audit's running pruning finds the same minimum as exact bounds at every configuration, and
    /// says where; a threshold above every bound hides them.
    #[test]
    fn an_audit_is_the_minimum_of_the_exact_bounds() {
        let r = Robot::panda().unwrap();
        let sp = panda_points(&r);
        let configs: Vec<Joints> = (0..6)
            .map(|i| {
                let s = i as f64 / 5.0;
                [
                    0.3 * s,
                    0.4 + 0.9 * s,
                    -0.2,
                    -2.6 + 1.2 * s,
                    0.1,
                    1.2 + 0.8 * s,
                    0.5,
                ]
            })
            .collect();
        let exact: Vec<SurfaceClearance> = configs
            .iter()
            .map(|q| sp.clearance(&r, q, f64::INFINITY))
            .collect();
        let min_self = exact
            .iter()
            .filter_map(|c| c.self_pair)
            .min_by(|a, b| a.2.total_cmp(&b.2))
            .unwrap();
        let min_floor = exact
            .iter()
            .filter_map(|c| c.floor)
            .min_by(|a, b| a.1.total_cmp(&b.1))
            .unwrap();
        let a = sp.audit(&r, &configs, f64::INFINITY);
        assert_eq!(a.configurations, 6);
        assert_eq!(a.self_pair, Some(min_self));
        assert_eq!(a.floor, Some(min_floor));
        let below = min_self.2.min(min_floor.1) - 1e-9;
        let hidden = sp.audit(&r, &configs, below);
        assert_eq!((hidden.self_pair, hidden.floor), (None, None));
        let min_covering = exact
            .iter()
            .filter_map(|c| c.covering_self)
            .min_by(|a, b| a.2.total_cmp(&b.2));
        assert_eq!(hidden.covering_self, min_covering);
        // A fold in the middle of the motion is found, with its pair.
        let mut folded = configs.clone();
        folded.insert(3, [0.0, 0.0, 0.0, -3.0, 0.0, 0.2, 0.0]);
        let (la, lb, d) = sp.audit(&r, &folded, 0.02).self_pair.unwrap();
        assert!(d < 0.0 && la != lb, "{d}");
    }
}
