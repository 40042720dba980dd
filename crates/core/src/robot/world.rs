//! The collision world: everything a configuration can collide with, behind one type: the arm itself
//! (the checked sphere pairs), the floor, and optionally a [`Scene`] (boxes, spheres, cylinders) and
//! objects attached to the TCP ([`Attached`]). A caller holding a world (a planner, the
//! post-processing, the validator) checks all of it through [`CollisionWorld::is_free`],
//! [`Clearance`] or a [`WorldProbe`], with no parameter per kind of obstacle.
//!
//! The environment (the floor and scene objects) is decided on the real surface: the
//! environment spheres (the covering model, grown by the robot padding) of every link that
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

use super::{Contact, DOF, FloorContact, Robot};
use crate::scene::{Attached, Scene};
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
    pub(super) robot: &'r Robot,
    scene: Option<Arc<Scene>>,
    attached: Option<Arc<[Attached]>>,
    /// The fixed links' real-surface distances to each scene object (see [`FixedDistances`]),
    /// computed once per scene.
    pub(super) fixed: Option<Arc<FixedDistances>>,
    /// Whether the real surface decides the environment checks (the narrow phase); `false` only
    /// for measurements ([`CollisionWorld::covering_spheres_only`]).
    pub(super) narrow: bool,
    /// Whether segments and batches are decided in `f32` lanes first ([`super::LANES`] at a time);
    /// `false` for measurements and the reference ([`CollisionWorld::one_at_a_time`]).
    pub(super) lanes: bool,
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
    pub(super) fn get(&self, link: usize, i: usize) -> Option<f64> {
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
pub(super) fn scene_links(robot: &Robot) -> impl Iterator<Item = usize> + '_ {
    (0..robot.links.len()).filter(|&l| !robot.links[l].environment_spheres.is_empty())
}

/// The arm links an attached object is checked against: every link with spheres that moves relative
/// to the TCP (not on the last moving frame, which carries link 7, the hand, the fingers and the TCP).
pub(super) fn attached_arm_links(robot: &Robot) -> impl Iterator<Item = usize> + '_ {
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
            lanes: true,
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
            lanes: true,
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
    /// the environment checks decided before the real surface did). For measurements: the cost of the narrow phase, and the false
    /// refusals (configurations the real surface clears but the covering spheres refuse).
    pub fn covering_spheres_only(mut self) -> Self {
        self.narrow = false;
        self
    }

    /// For the lanes' scene pass (no attached objects): the scene, the links whose scene distances are
    /// the cached fixed ones (bit per link, as the scene query takes them) and whether those are all
    /// beyond `margin` (with the robot padding). `None` without a scene or with attached objects.
    pub(super) fn lanes_scene(&self, margin: f64) -> Option<super::lanes::SceneLanes<'_>> {
        let scene = self.scene.as_deref().filter(|_| self.attached.is_none())?;
        let pad = self.robot.robot_padding;
        let (mut fixed_links, mut clear) = (0u32, true);
        if let Some(fixed) = self.fixed.as_ref().filter(|_| self.narrow) {
            for l in scene_links(self.robot) {
                if fixed.get(l, 0).is_some() && l < 32 {
                    fixed_links |= 1 << l;
                    clear &= (0..scene.len())
                        .all(|i| fixed.get(l, i).unwrap_or(f64::INFINITY) - pad > margin);
                }
            }
        }
        Some(super::lanes::SceneLanes {
            scene,
            fixed_links,
            fixed_clear: clear,
        })
    }

    /// This world checking segments and batches one configuration at a time on the scalar check alone:
    /// the reference the lanes are measured against (same verdicts, tested).
    pub fn one_at_a_time(mut self) -> Self {
        self.lanes = false;
        self
    }

    /// The surface points the environment checks decide on (`None`: the covering spheres decide).
    #[inline]
    pub(super) fn environment_surface(&self) -> Option<&'r super::SurfacePoints> {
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
}

#[cfg(test)]
mod tests;
