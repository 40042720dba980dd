//! The collision world: everything a configuration can collide with, behind one type: the arm itself
//! (the checked sphere pairs), the floor, and optionally a [`Scene`] (boxes, spheres, cylinders) and
//! objects attached to the TCP ([`Attached`]). A caller holding a world (a planner, the
//! post-processing, the validator) checks all of it through [`CollisionWorld::is_free`],
//! [`Clearance`] or a [`WorldProbe`], with no parameter per kind of obstacle.
//!
//! The environment (the floor and scene objects) is decided on the real surface (issue 22): the
//! environment spheres (the covering model of issue 18, grown by the robot padding) of every link that
//! has them (one private helper, `scene_links`) are the broad phase — a bounding-sphere first pass,
//! then each covering sphere's exact signed distance ([`Scene::sphere_distance_below`]) — and wherever
//! they come below the running bound, the link's surface points decide: `min sdf(p) − h` less the
//! paddings ([`super::PointTree::min_distance_below`], branch and bound, no allocation), a real-surface
//! distance exact to within the points' covering radius `h`. The fixed base (`panda_link0`) is never a
//! sphere here: its distances to the scene are computed once per scene ([`FixedDistances`]). A robot
//! without surface points, or [`CollisionWorld::covering_spheres_only`], decides on the spheres alone.
//! Attached objects
//! (their sphere covers, moving with the TCP) are checked against the scene and against the arm's
//! links that move relative to the TCP (`attached_arm_links`: every link with spheres not on the
//! last moving frame, so not link 7, the hand or the fingers, which hold the object).
//!
//! The checks are the robot model's ([`Robot::in_self_collision`], [`Robot::closest_self_contact`],
//! [`Robot::floor_clearance`], [`Robot::motion_is_collision_free`]) with the same numbers; a
//! [`WorldProbe`] additionally keeps its scratch between configurations (link poses and sphere centres
//! computed lazily, generation stamps instead of clearing, no allocation) and prunes against a running
//! bound, which is what the validator's sweep over a whole trajectory needs.

use super::collision::{MAX_LINKS, MAX_SPHERES};
use super::{
    Contact, DOF, FloorContact, Frames, Joints, Robot, Sphere, Transform, interpolation_steps, lerp,
};
use crate::scene::{Attached, Scene};
use nalgebra::Point3;
use std::sync::Arc;

/// The scene query's exact range, m: a link whose covering spheres come within this of an object gets
/// its real-surface distance (the narrow phase); one whose spheres keep further away reports the
/// spheres' distance, a lower bound of the real one. So a reported scene distance is exact (to within
/// the points' covering radius) whenever the real one is below this, and at least this otherwise;
/// the verdict (< 0) never depends on it. Exact values of far pairs would search every link against
/// every object (validate-64 among 50 objects: 1.1 ms instead of about 0.5 ms).
pub const REAL_SURFACE_BELOW: f64 = 0.02;

/// What a configuration is checked against: the robot's own links, the floor, and optionally a scene
/// and objects attached to the TCP. Cheap to clone (the scene is shared).
#[derive(Debug, Clone)]
pub struct CollisionWorld<'r> {
    robot: &'r Robot,
    scene: Option<Arc<Scene>>,
    attached: Option<Arc<[Attached]>>,
    /// The fixed links' real-surface distances to each scene object (see [`FixedDistances`]),
    /// computed once per scene.
    fixed: Option<Arc<FixedDistances>>,
    /// Whether the real surface decides the environment checks (the narrow phase); `false` only
    /// for measurements ([`CollisionWorld::covering_spheres_only`]).
    narrow: bool,
}

/// The links that never move (on the base frame: `panda_link0`) with surface points, and each one's
/// real-surface distance to every scene object (`min sdf(p) − h`, the scene padding included, the
/// robot padding not): computed once per scene, since neither moves. Exact below
/// [`REAL_SURFACE_BELOW`] + the largest robot padding; beyond, a lower bound (as the moving links').
#[derive(Debug, Clone, PartialEq)]
pub struct FixedDistances {
    /// Identifies the surface points the distances were computed from (a robot with other points
    /// recomputes them).
    surface: usize,
    /// `(link, distance per object)`.
    links: Vec<(usize, Vec<f64>)>,
}

impl FixedDistances {
    fn compute(robot: &Robot, scene: &Scene) -> Option<FixedDistances> {
        let surface = robot.surface()?;
        let frames = robot.frames(&[0.0; DOF]);
        let links = (0..robot.links.len())
            .filter(|&l| robot.links[l].moving_frame == 0)
            .filter_map(|l| {
                let points = surface.links[l].as_ref()?;
                let world_from_link = robot.link_pose(&frames, l);
                // Exact within the scene query's range at any robot padding; further, a lower
                // bound (the range's edge, or the covering spheres' distance if larger).
                let range = REAL_SURFACE_BELOW + super::MAX_ROBOT_PADDING;
                let d = (0..scene.len())
                    .map(|i| {
                        let t = scene.object_from_world(i) * world_from_link;
                        points
                            .tree
                            .min_distance_below(
                                |p, max| scene.local_distance_below(i, &(t * p), max),
                                range,
                            )
                            .unwrap_or_else(|| {
                                let spheres = robot.links[l]
                                    .environment_spheres
                                    .iter()
                                    .map(|s| {
                                        scene.sphere_distance(
                                            i,
                                            &(world_from_link * s.center),
                                            s.radius,
                                        )
                                    })
                                    .fold(f64::INFINITY, f64::min);
                                spheres.max(range)
                            })
                    })
                    .collect();
                Some((l, d))
            })
            .collect();
        Some(FixedDistances {
            surface: surface_id(surface),
            links,
        })
    }

    /// The distance of fixed link `link` to object `i`, if `link` is one of them.
    #[inline]
    fn get(&self, link: usize, i: usize) -> Option<f64> {
        self.links
            .iter()
            .find(|(l, _)| *l == link)
            .map(|(_, d)| d[i])
    }
}

fn surface_id(s: &super::SurfacePoints) -> usize {
    std::ptr::from_ref(s) as usize
}

/// The closest (or most penetrating) pair of the scene check: a robot link or an attached object
/// against a scene object, or an attached object against an arm link. Exactly two of `link`,
/// `attached`, `object` are set.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SceneContact {
    /// The robot link (index into `Robot::links`).
    pub link: Option<usize>,
    /// The attached object (index into [`CollisionWorld::attached`]).
    pub attached: Option<usize>,
    /// The scene object (index into [`Scene::objects`]).
    pub object: Option<usize>,
    /// Signed distance, m; negative when they overlap.
    pub distance: f64,
}

/// The part of a world beyond the robot, owned and cheap to clone (shared): a scene and the attached
/// objects. What a request carries across tasks and threads; [`CollisionWorld::with_obstacles`] puts
/// it around a robot.
#[derive(Debug, Clone, Default)]
pub struct Obstacles {
    scene: Option<Arc<Scene>>,
    attached: Option<Arc<[Attached]>>,
    /// The fixed links' distances to the scene, computed by the first world built around these
    /// obstacles (shared by every clone).
    fixed: Arc<std::sync::OnceLock<Option<Arc<FixedDistances>>>>,
}

/// Equal when the scene and the attached objects are (the cached distances follow from them).
impl PartialEq for Obstacles {
    fn eq(&self, other: &Self) -> bool {
        self.scene == other.scene && self.attached == other.attached
    }
}

impl Obstacles {
    /// A scene (`None` or empty: none) and the attached objects (checked by [`Attached::new_all`]).
    pub fn new(scene: Option<Arc<Scene>>, attached: Vec<Attached>) -> Self {
        Obstacles {
            scene: scene.filter(|s| !s.is_empty()),
            attached: (!attached.is_empty()).then(|| attached.into()),
            fixed: Arc::default(),
        }
    }

    /// Whether there is nothing beyond the robot and the floor.
    pub fn is_empty(&self) -> bool {
        self.scene.is_none() && self.attached.is_none()
    }

    pub fn scene(&self) -> Option<&Arc<Scene>> {
        self.scene.as_ref()
    }

    /// The attached objects.
    pub fn attached(&self) -> &[Attached] {
        self.attached.as_deref().unwrap_or(&[])
    }

    /// The same scene (shared), holding `attached` instead (none: the scene alone): a sequence's
    /// segment with its own attached objects.
    pub fn holding(&self, attached: &[Attached]) -> Obstacles {
        Obstacles {
            scene: self.scene.clone(),
            attached: (!attached.is_empty()).then(|| attached.into()),
            fixed: self.fixed.clone(),
        }
    }
}

/// The robot alone (no scene): what an entry point taking `impl Into<CollisionWorld>` gets from a bare
/// `&Robot`.
impl<'r> From<&'r Robot> for CollisionWorld<'r> {
    fn from(robot: &'r Robot) -> Self {
        CollisionWorld::new(robot)
    }
}

/// A world passed by reference to an entry point taking `impl Into<CollisionWorld>` (a cheap clone:
/// the scene is shared).
impl<'r> From<&CollisionWorld<'r>> for CollisionWorld<'r> {
    fn from(world: &CollisionWorld<'r>) -> Self {
        world.clone()
    }
}

/// The links whose spheres scene objects are checked against: THE one place that says which — every
/// link with environment spheres (the covering model, [`WorldProbe::environment_spheres`], the same
/// spheres and robot padding as the floor check).
fn scene_links(robot: &Robot) -> impl Iterator<Item = usize> + '_ {
    (0..robot.links.len()).filter(|&l| !robot.links[l].environment_spheres.is_empty())
}

/// The arm links an attached object is checked against: every link with spheres that moves relative
/// to the TCP (not on the last moving frame, which carries link 7, the hand, the fingers and the TCP).
fn attached_arm_links(robot: &Robot) -> impl Iterator<Item = usize> + '_ {
    (0..robot.links.len())
        .filter(|&l| robot.links[l].moving_frame < DOF && !robot.links[l].spheres.is_empty())
}

/// The worst distances of one configuration.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Clearance {
    /// The closest checked link pair (negative distance: overlap); `None` when no pair has spheres.
    pub self_contact: Option<Contact>,
    /// The lowest real surface (surface points − covering radius − robot padding; the covering
    /// spheres' without points) of the floor-checked links (`clearance` infinite when there are none).
    pub floor: FloorContact,
    /// The closest scene pair; `None` without a scene or attached objects.
    pub scene: Option<SceneContact>,
    /// A checked pair whose real surfaces may touch (surface-points bound < 0, the most negative);
    /// `None` when every pair's bound is ≥ 0 or the robot has no surface points.
    pub surface: Option<Contact>,
}

impl Clearance {
    /// Whether nothing overlaps: every checked pair at distance ≥ 0 (tuned spheres and real surfaces),
    /// every floor link at height ≥ 0, every scene pair at distance ≥ 0.
    pub fn is_free(&self) -> bool {
        self.floor.clearance >= 0.0
            && self.self_contact.is_none_or(|c| c.distance >= 0.0)
            && self.surface.is_none()
            && self.scene.is_none_or(|c| c.distance >= 0.0)
    }
}

impl<'r> CollisionWorld<'r> {
    /// The robot alone: self-collision and the floor of its description.
    pub fn new(robot: &'r Robot) -> Self {
        CollisionWorld {
            robot,
            scene: None,
            attached: None,
            fixed: None,
            narrow: true,
        }
    }

    /// The robot in `scene` (if any), holding `attached` (checked by [`Attached::new_all`]).
    pub fn with_scene(
        robot: &'r Robot,
        scene: Option<Arc<Scene>>,
        attached: Vec<Attached>,
    ) -> Self {
        CollisionWorld::with_obstacles(robot, &Obstacles::new(scene, attached))
    }

    /// The robot among `obstacles` (shared, not copied). The fixed links' distances to the scene
    /// are computed here the first time (then shared by every world of these obstacles).
    pub fn with_obstacles(robot: &'r Robot, obstacles: &Obstacles) -> Self {
        let fixed = obstacles.scene.as_ref().and_then(|scene| {
            let id = robot.surface().map(surface_id)?;
            let cached = obstacles
                .fixed
                .get_or_init(|| FixedDistances::compute(robot, scene).map(Arc::new));
            match cached {
                Some(f) if f.surface == id => Some(f.clone()),
                // Another robot's points: computed for this world alone.
                _ => FixedDistances::compute(robot, scene).map(Arc::new),
            }
        });
        CollisionWorld {
            robot,
            scene: obstacles.scene.clone(),
            attached: obstacles.attached.clone(),
            fixed,
            narrow: true,
        }
    }

    /// What this world holds beyond the robot (shared, not copied).
    pub fn obstacles(&self) -> Obstacles {
        let cache = std::sync::OnceLock::new();
        if self.fixed.is_some() {
            let _ = cache.set(self.fixed.clone());
        }
        Obstacles {
            scene: self.scene.clone(),
            attached: self.attached.clone(),
            fixed: Arc::new(cache),
        }
    }

    /// This world with the environment checks on the covering spheres alone (no narrow phase: what
    /// they decided before issue 22). For measurements: the cost of the narrow phase, and the false
    /// refusals (configurations the real surface clears but the covering spheres refuse).
    pub fn covering_spheres_only(mut self) -> Self {
        self.narrow = false;
        self
    }

    /// The surface points the environment checks decide on (`None`: the covering spheres decide).
    #[inline]
    fn environment_surface(&self) -> Option<&'r super::SurfacePoints> {
        if self.narrow {
            self.robot.surface()
        } else {
            None
        }
    }

    /// What the environment checks (`floor`, the scene) decide on, for messages and reports: the
    /// real surface's points (`real surface panda-surface-v2`, covering radius h ≈ 2.2–2.5 mm; the
    /// covering spheres only prune), or the covering spheres when the robot has no points.
    pub fn environment_model(&self) -> String {
        match self.environment_surface() {
            Some(s) => format!("real surface {}", s.model),
            None => format!("covering spheres {}", self.robot.environment_model),
        }
    }

    pub fn robot(&self) -> &'r Robot {
        self.robot
    }

    /// The scene, when it has objects.
    pub fn scene(&self) -> Option<&Scene> {
        self.scene.as_deref()
    }

    /// The shared scene, when it has objects.
    pub fn scene_arc(&self) -> Option<&Arc<Scene>> {
        self.scene.as_ref()
    }

    /// The objects attached to the TCP.
    pub fn attached(&self) -> &[Attached] {
        self.attached.as_deref().unwrap_or(&[])
    }

    /// Whether anything beyond the robot and the floor is checked (a scene or attached objects).
    pub fn has_scene(&self) -> bool {
        self.scene.is_some() || self.attached.is_some()
    }

    /// A name for the body of a [`SceneContact`] (`panda_link5`, `attached part`) and its obstacle
    /// (`object table`, `panda_link3`), for messages.
    pub fn describe(&self, c: &SceneContact) -> (String, String) {
        let link = |l: usize| self.robot.links[l].name.clone();
        let att = |a: usize| format!("attached object `{}`", self.attached()[a].object().id);
        let obj = |o: usize| {
            let id = self.scene().map_or("", |s| s.objects()[o].id.as_str());
            format!("object `{id}`")
        };
        match (c.link, c.attached, c.object) {
            (Some(l), _, Some(o)) => (link(l), obj(o)),
            (_, Some(a), Some(o)) => (att(a), obj(o)),
            (Some(l), Some(a), None) => (att(a), link(l)),
            _ => (String::new(), String::new()),
        }
    }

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
    /// coarse to fine (midpoint first), so that a collision is usually found after few checks.
    /// Allocation free.
    pub fn segment_is_free(&self, a: &Joints, b: &Joints, resolution: f64) -> bool {
        let mut p = self.probe();
        let mut free = |q: &Joints| {
            p.set(q);
            p.is_free()
        };
        free(a) && free(b) && interior_is_free(&mut free, a, b, resolution)
    }

    /// [`CollisionWorld::segment_is_free`] with the end points excluded (the caller knows them to be
    /// free).
    pub fn segment_interior_is_free(&self, a: &Joints, b: &Joints, resolution: f64) -> bool {
        let mut p = self.probe();
        let mut free = |q: &Joints| {
            p.set(q);
            p.is_free()
        };
        interior_is_free(&mut free, a, b, resolution)
    }

    /// The first waypoint or edge of the polyline `path` that is not free at `resolution`, as the
    /// waypoint indices of that edge (`(i − 1, i)` for a colliding waypoint `i`, `(0, 0)` for the
    /// first), or `None` when the whole path is free.
    pub fn path_collision(&self, path: &[Joints], resolution: f64) -> Option<(usize, usize)> {
        let mut p = self.probe();
        let mut free = |q: &Joints| {
            p.set(q);
            p.is_free()
        };
        if let Some(i) = path.iter().position(|q| !free(q)) {
            return Some((i.saturating_sub(1), i));
        }
        path.windows(2)
            .position(|w| !interior_is_free(&mut free, &w[0], &w[1], resolution))
            .map(|i| (i, i + 1))
    }
}

/// Whether `free` holds at the interior configurations of a → b at most `resolution` apart, visited
/// coarse to fine (midpoint first).
fn interior_is_free(
    free: &mut impl FnMut(&Joints) -> bool,
    a: &Joints,
    b: &Joints,
    resolution: f64,
) -> bool {
    let steps = interpolation_steps(a, b, resolution);
    if steps < 2 {
        return true;
    }
    // k = (2m + 1) · 2^tz for decreasing tz covers 1..steps exactly once.
    let mut tz = usize::BITS - 1 - (steps - 1).leading_zeros();
    loop {
        let stride = 1usize << tz;
        let mut k = stride;
        while k < steps {
            if !free(&lerp(a, b, k as f64 / steps as f64)) {
                return false;
            }
            k += 2 * stride;
        }
        if tz == 0 {
            return true;
        }
        tz -= 1;
    }
}

/// Per-call scratch of a [`CollisionWorld`] for one configuration at a time: [`WorldProbe::set`] runs
/// the FK; link poses and sphere centres are computed on first use (generation stamps instead of
/// clearing, fixed-size buffers, no allocation).
pub struct WorldProbe<'w> {
    world: &'w CollisionWorld<'w>,
    frames: Frames,
    stamp: u32,
    poses: [Transform; MAX_LINKS],
    pose_stamp: [u32; MAX_LINKS],
    centers: [Point3<f64>; MAX_SPHERES],
    center_stamp: [u32; MAX_LINKS],
    /// World-frame centres of the environment spheres, per link on first use.
    environment_centers: [Point3<f64>; MAX_SPHERES],
    environment_stamp: [u32; MAX_LINKS],
    /// World centres of the attached objects' cover spheres, flat (empty without attached objects).
    attached_centers: Vec<Point3<f64>>,
    attached_stamp: u32,
}

impl<'w> WorldProbe<'w> {
    fn new(world: &'w CollisionWorld<'w>) -> Self {
        WorldProbe {
            world,
            frames: Frames {
                world_from_moving: [Transform::identity(); super::DOF + 1],
            },
            stamp: 0,
            poses: [Transform::identity(); MAX_LINKS],
            pose_stamp: [0; MAX_LINKS],
            centers: [Point3::origin(); MAX_SPHERES],
            center_stamp: [0; MAX_LINKS],
            environment_centers: [Point3::origin(); MAX_SPHERES],
            environment_stamp: [0; MAX_LINKS],
            attached_centers: vec![
                Point3::origin();
                world.attached().iter().map(|a| a.spheres().len()).sum()
            ],
            attached_stamp: 0,
        }
    }

    /// Move to configuration `q` (one FK; everything else is computed on demand).
    #[inline]
    pub fn set(&mut self, q: &Joints) {
        self.frames = self.world.robot.frames(q);
        self.stamp = self.stamp.wrapping_add(1);
        if self.stamp == 0 {
            // Wrapped: forget everything.
            self.pose_stamp.iter_mut().for_each(|s| *s = u32::MAX);
            self.center_stamp.iter_mut().for_each(|s| *s = u32::MAX);
            self.environment_stamp
                .iter_mut()
                .for_each(|s| *s = u32::MAX);
            self.attached_stamp = u32::MAX;
            self.stamp = 1;
        }
    }

    /// `world_from_link` of `link` at the current configuration.
    #[inline]
    pub fn link_pose(&mut self, link: usize) -> Transform {
        if self.pose_stamp[link] != self.stamp {
            self.poses[link] = self.world.robot.link_pose(&self.frames, link);
            self.pose_stamp[link] = self.stamp;
        }
        self.poses[link]
    }

    #[inline]
    fn ensure_centers(&mut self, link: usize) {
        if self.center_stamp[link] != self.stamp {
            let pose = self.link_pose(link);
            let robot = self.world.robot;
            let off = robot.sphere_offsets[link];
            for (k, s) in robot.links[link].spheres.iter().enumerate() {
                self.centers[off + k] = pose * s.center;
            }
            self.center_stamp[link] = self.stamp;
        }
    }

    /// The closest checked pair whose signed distance is below `below` (bounding spheres prune the
    /// rest), or `None`. With `stop_on_overlap`, returns at the first overlap found.
    pub fn closest_self_below(&mut self, below: f64, stop_on_overlap: bool) -> Option<Contact> {
        let robot = self.world.robot;
        let mut best = below;
        let mut found = None;
        for &(a, b) in &robot.collision_pairs {
            let (la, lb) = (&robot.links[a], &robot.links[b]);
            if la.spheres.is_empty() || lb.spheres.is_empty() {
                continue;
            }
            let pa = self.link_pose(a) * la.bounding.center;
            let pb = self.link_pose(b) * lb.bounding.center;
            let bound = (pa - pb).norm() - la.bounding.radius - lb.bounding.radius;
            if bound >= best {
                continue;
            }
            self.ensure_centers(a);
            self.ensure_centers(b);
            let (oa, ob) = (robot.sphere_offsets[a], robot.sphere_offsets[b]);
            let ca = &self.centers[oa..oa + la.spheres.len()];
            let cb = &self.centers[ob..ob + lb.spheres.len()];
            let mut d_min = f64::INFINITY;
            for (c1, s1) in ca.iter().zip(&la.spheres) {
                for (c2, s2) in cb.iter().zip(&lb.spheres) {
                    let d = (c1 - c2).norm() - s1.radius - s2.radius;
                    d_min = d_min.min(d);
                }
            }
            if d_min < best {
                best = d_min;
                found = Some(Contact {
                    link_a: a,
                    link_b: b,
                    distance: d_min,
                });
                if stop_on_overlap && d_min < 0.0 {
                    return found;
                }
            }
        }
        found
    }

    /// The checked pair with the smallest real-surface bound below `below`
    /// ([`super::SurfacePoints::closest_pair_below`]: `d(P_a, P_b) − h_a − h_b` from the robot's surface
    /// points), or `None` (also for a robot without surface points).
    pub fn closest_surface_below(&mut self, below: f64) -> Option<Contact> {
        let robot = self.world.robot;
        let surface = robot.surface()?;
        let n = robot.links.len();
        for l in 0..n {
            self.link_pose(l);
        }
        surface
            .closest_pair_below(robot, &self.poses[..n], below)
            .map(|(link_a, link_b, distance)| Contact {
                link_a,
                link_b,
                distance,
            })
    }

    /// The environment spheres of `link` at the current configuration: world-frame centres (computed
    /// on first use) and radii grown by the robot padding. These are the spheres the floor check uses;
    /// scene objects are checked against the same ones.
    #[inline]
    pub fn environment_spheres(&mut self, link: usize) -> impl Iterator<Item = Sphere> + '_ {
        let robot = self.world.robot;
        self.ensure_environment_centers(link);
        let off = robot.environment_offsets[link];
        let pad = robot.robot_padding;
        let spheres = &robot.links[link].environment_spheres;
        self.environment_centers[off..off + spheres.len()]
            .iter()
            .zip(spheres)
            .map(move |(&center, s)| Sphere {
                center,
                radius: s.radius + pad,
            })
    }

    /// Compute `link`'s environment sphere centres for the current configuration, once.
    #[inline]
    fn ensure_environment_centers(&mut self, link: usize) {
        if self.environment_stamp[link] != self.stamp {
            let robot = self.world.robot;
            let pose = self.link_pose(link);
            let off = robot.environment_offsets[link];
            for (k, s) in robot.links[link].environment_spheres.iter().enumerate() {
                self.environment_centers[off + k] = pose * s.center;
            }
            self.environment_stamp[link] = self.stamp;
        }
    }

    /// The lowest real surface (covering spheres as the broad phase, robot padding; height above the
    /// floor) of the floor links if below `below`, or `None`.
    pub fn lowest_floor_below(&mut self, below: f64) -> Option<FloorContact> {
        let robot = self.world.robot;
        let pad = robot.robot_padding;
        let surface = self.world.environment_surface();
        let mut best = below;
        let mut found = None;
        for &l in &robot.floor_links {
            let link = &robot.links[l];
            if link.environment_spheres.is_empty() {
                continue;
            }
            let pose = self.link_pose(l);
            let b = &link.environment_bounding;
            let zb = (pose * b.center).z - b.radius - pad - robot.floor_z;
            if zb >= best {
                continue;
            }
            // Broad phase: the covering spheres (they contain the real surface).
            let z_spheres = link
                .environment_spheres
                .iter()
                .map(|s| (pose * s.center).z - s.radius - pad - robot.floor_z)
                .fold(f64::INFINITY, f64::min);
            if z_spheres >= best {
                continue;
            }
            // Narrow phase: the real surface's points, when the link has them.
            let z = match surface.and_then(|s| s.links[l].as_ref()) {
                Some(points) => match points.tree.lowest_below(&pose, best + pad + robot.floor_z) {
                    Some(z) => z - pad - robot.floor_z,
                    None => continue,
                },
                None => z_spheres,
            };
            if z < best {
                best = z;
                found = Some(FloorContact {
                    link: l,
                    clearance: z,
                });
            }
        }
        found
    }

    /// The lowest real surface of the floor links (link 0 at infinite clearance when
    /// none has spheres).
    pub fn floor_contact(&mut self) -> FloorContact {
        self.lowest_floor_below(f64::INFINITY)
            .unwrap_or(FloorContact {
                link: 0,
                clearance: f64::INFINITY,
            })
    }

    /// Whether the current configuration is free (floor first: it is the cheaper check; the scene
    /// last).
    pub fn is_free(&mut self) -> bool {
        self.lowest_floor_below(0.0).is_none()
            && self.closest_self_below(0.0, true).is_none()
            && self.closest_surface_below(0.0).is_none()
            && self.closest_scene_below(0.0, true).is_none()
    }

    /// The attached objects' cover-sphere centres in the world at the current configuration.
    fn ensure_attached(&mut self) {
        if self.attached_stamp != self.stamp {
            let tcp = self.link_pose(self.world.robot.tcp_link());
            let mut k = 0;
            for a in self.world.attached() {
                for (c, _) in a.spheres() {
                    self.attached_centers[k] = tcp * c;
                    k += 1;
                }
            }
            self.attached_stamp = self.stamp;
        }
    }

    /// The closest scene pair whose signed distance is below `below` (bounding spheres prune the
    /// rest), or `None`; with `stop_on_overlap`, returns at the first overlap found. Checks, in
    /// order: the `scene_links` environment spheres against every object, each attached object against every
    /// object, each attached object against the `attached_arm_links`.
    pub fn closest_scene_below(
        &mut self,
        below: f64,
        stop_on_overlap: bool,
    ) -> Option<SceneContact> {
        let world = self.world;
        let robot = world.robot;
        let mut best = below;
        let mut found = None;
        // Keeps the contact when it is the closest so far; whether to stop (an overlap, when asked).
        let offer = |d: f64, c: SceneContact, best: &mut f64, found: &mut Option<SceneContact>| {
            if d < *best {
                *best = d;
                *found = Some(SceneContact { distance: d, ..c });
                stop_on_overlap && d < 0.0
            } else {
                false
            }
        };
        if let Some(scene) = world.scene() {
            let pad = robot.robot_padding;
            let surface = world.environment_surface();
            for l in scene_links(robot) {
                let link = &robot.links[l];
                let contact = |i: usize| SceneContact {
                    link: Some(l),
                    attached: None,
                    object: Some(i),
                    distance: 0.0,
                };
                // A fixed link (the base): its distances were computed once for the scene.
                if let Some(fixed) = world.fixed.as_ref().filter(|_| world.narrow)
                    && fixed.get(l, 0).is_some()
                {
                    for i in 0..scene.len() {
                        let d = fixed.get(l, i).unwrap_or(f64::INFINITY) - pad;
                        if offer(d, contact(i), &mut best, &mut found) {
                            return found;
                        }
                    }
                    continue;
                }
                let points = surface.and_then(|s| s.links[l].as_ref());
                let b = &link.environment_bounding;
                let pose = self.link_pose(l);
                let bc = pose * b.center;
                for i in 0..scene.len() {
                    if scene.bound(i, &bc, b.radius + pad) >= best {
                        continue;
                    }
                    // Broad phase: the covering spheres (they contain the real surface).
                    self.ensure_environment_centers(l);
                    let off = robot.environment_offsets[l];
                    let mut d_spheres = f64::INFINITY;
                    for (k, s) in link.environment_spheres.iter().enumerate() {
                        let d = scene.sphere_distance_below(
                            i,
                            &self.environment_centers[off + k],
                            s.radius + pad,
                            best.min(d_spheres),
                        );
                        d_spheres = d_spheres.min(d);
                    }
                    if d_spheres >= best {
                        continue;
                    }
                    // Narrow phase: the real surface's points against the object's exact distance
                    // (only where the spheres come within REAL_SURFACE_BELOW: further, their
                    // distance is the value, a lower bound of the real one).
                    let d = match points {
                        Some(points) if d_spheres < REAL_SURFACE_BELOW => {
                            let t = scene.object_from_world(i) * pose;
                            match points.tree.min_distance_below(
                                |p, max| scene.local_distance_below(i, &(t * p), max),
                                best + pad,
                            ) {
                                Some(d) => d - pad,
                                None => continue,
                            }
                        }
                        _ => d_spheres,
                    };
                    if offer(d, contact(i), &mut best, &mut found) {
                        return found;
                    }
                }
            }
        }
        if world.attached().is_empty() {
            return found;
        }
        self.ensure_attached();
        let tcp = self.link_pose(robot.tcp_link());
        let mut off = 0;
        for (ai, a) in world.attached().iter().enumerate() {
            let n = a.spheres().len();
            let (bc, br) = a.bounding();
            let bc = tcp * bc;
            let first = off;
            off += n;
            if let Some(scene) = world.scene() {
                for i in 0..scene.len() {
                    if scene.bound(i, &bc, br) >= best {
                        continue;
                    }
                    let contact = SceneContact {
                        link: None,
                        attached: Some(ai),
                        object: Some(i),
                        distance: 0.0,
                    };
                    for (m, (_, r)) in a.spheres().iter().enumerate() {
                        let d = scene.sphere_distance(i, &self.attached_centers[first + m], *r);
                        if offer(d, contact, &mut best, &mut found) {
                            return found;
                        }
                    }
                }
            }
            for l in attached_arm_links(robot) {
                let link = &robot.links[l];
                let lc = self.poses_center(l);
                if (lc - bc).norm() - link.bounding.radius - br >= best {
                    continue;
                }
                self.ensure_centers(l);
                let lo = robot.sphere_offsets[l];
                let contact = SceneContact {
                    link: Some(l),
                    attached: Some(ai),
                    object: None,
                    distance: 0.0,
                };
                for (k, s) in link.spheres.iter().enumerate() {
                    let p = self.centers[lo + k];
                    for (m, (_, r)) in a.spheres().iter().enumerate() {
                        let d = (p - self.attached_centers[first + m]).norm() - s.radius - r;
                        if offer(d, contact, &mut best, &mut found) {
                            return found;
                        }
                    }
                }
            }
        }
        found
    }

    /// The world centre of `link`'s bounding sphere.
    #[inline]
    fn poses_center(&mut self, link: usize) -> Point3<f64> {
        self.link_pose(link) * self.world.robot.links[link].bounding.center
    }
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

#[cfg(test)]
#[path = "world_scene_tests.rs"]
mod scene_tests;
