//! [`WorldProbe`]: a [`CollisionWorld`]'s scratch for one configuration at a time (link poses and
//! sphere centres computed lazily, generation stamps instead of clearing, no allocation), and the
//! queries on it: self-collision, the real surface, the floor, the scene, each below a running bound.

use super::collision::{MAX_LINKS, MAX_SPHERES};
use super::world::{attached_arm_links, scene_links};
use super::{
    CollisionWorld, Contact, FloorContact, Frames, Joints, REAL_SURFACE_BELOW, SceneContact, Sphere,
};
use crate::transform::Transform;
use nalgebra::Point3;

/// Margin (m) of the squared-distance skip in [`WorldProbe::closest_self_below`]: far above the
/// rounding of a distance (~1e-16 m at arm scale), far below any distance the checks compare.
const PRUNE_SLACK: f64 = 1e-9;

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
    pub(super) fn new(world: &'w CollisionWorld<'w>) -> Self {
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

    /// The world this probe checks in.
    pub(super) fn world(&self) -> &'w CollisionWorld<'w> {
        self.world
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
                    // A sphere pair that cannot come under the lower of `best` and this link pair's
                    // minimum so far is skipped on its squared distance (no square root). The reach
                    // keeps PRUNE_SLACK above that value, so a skipped pair's rounded distance is
                    // above it too: the answer is bit for bit the unpruned one's.
                    let reach = best.min(d_min) + s1.radius + s2.radius + PRUNE_SLACK;
                    if reach <= 0.0 || (c1 - c2).norm_squared() >= reach * reach {
                        continue;
                    }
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
                Some(points) => match points
                    .lowest_tree()
                    .lowest_below(&pose, best + pad + robot.floor_z)
                {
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
        let mut closest = Closest {
            best: below,
            found: None,
            stop_on_overlap,
        };
        if self.links_against_scene(&mut closest) {
            return closest.found;
        }
        if self.world.attached().is_empty() {
            return closest.found;
        }
        self.attached_against_scene_and_arm(&mut closest);
        closest.found
    }

    /// The `scene_links` environment spheres (their real surface where they come close) against every
    /// object, offered to `closest`; `true` when it asks to stop.
    fn links_against_scene(&mut self, closest: &mut Closest) -> bool {
        let world = self.world;
        let robot = world.robot;
        let Some(scene) = world.scene() else {
            return false;
        };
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
                    if closest.offer(d, contact(i)) {
                        return true;
                    }
                }
                continue;
            }
            let points = surface.and_then(|s| s.links[l].as_ref());
            let b = &link.environment_bounding;
            let pose = self.link_pose(l);
            let bc = pose * b.center;
            // Only the objects whose bound may lie below the best so far (which only falls): the rest
            // the test below would skip.
            for i in scene.near(&bc, b.radius + pad, closest.best) {
                if scene.bound(i, &bc, b.radius + pad) >= closest.best {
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
                        closest.best.min(d_spheres),
                    );
                    d_spheres = d_spheres.min(d);
                }
                if d_spheres >= closest.best {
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
                            closest.best + pad,
                        ) {
                            Some(d) => d - pad,
                            None => continue,
                        }
                    }
                    _ => d_spheres,
                };
                if closest.offer(d, contact(i)) {
                    return true;
                }
            }
        }
        false
    }

    /// Each attached object's cover spheres against every object, then against the
    /// `attached_arm_links`' spheres, offered to `closest` (returning when it asks to stop).
    fn attached_against_scene_and_arm(&mut self, closest: &mut Closest) {
        let world = self.world;
        let robot = world.robot;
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
                    if scene.bound(i, &bc, br) >= closest.best {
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
                        if closest.offer(d, contact) {
                            return;
                        }
                    }
                }
            }
            for l in attached_arm_links(robot) {
                let link = &robot.links[l];
                let lc = self.poses_center(l);
                if (lc - bc).norm() - link.bounding.radius - br >= closest.best {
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
                        if closest.offer(d, contact) {
                            return;
                        }
                    }
                }
            }
        }
    }

    /// The world centre of `link`'s bounding sphere.
    #[inline]
    fn poses_center(&mut self, link: usize) -> Point3<f64> {
        self.link_pose(link) * self.world.robot.links[link].bounding.center
    }
}

/// The closest scene contact so far, below a running bound.
struct Closest {
    best: f64,
    found: Option<SceneContact>,
    stop_on_overlap: bool,
}

impl Closest {
    /// Keeps the contact when it is the closest so far; whether to stop (an overlap, when asked).
    fn offer(&mut self, d: f64, c: SceneContact) -> bool {
        if d < self.best {
            self.best = d;
            self.found = Some(SceneContact { distance: d, ..c });
            self.stop_on_overlap && d < 0.0
        } else {
            false
        }
    }
}
