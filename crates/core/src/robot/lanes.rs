//! Eight configurations at once ([`LANES`]): the forward kinematics and the robot-alone layers of the
//! collision check — the floor, the tuned self-collision spheres, the bounding nodes of the real surface
//! — in `f32` lanes, structure of arrays (VAMP's layout: one SIMD register holds one coordinate of eight
//! configurations).
//!
//! Each layer sorts every lane into *free*, *colliding* or *undecided*: a distance further than
//! [`MARGIN`] from the layer's threshold decides; a nearer one leaves the lane to the scalar `f64`
//! check ([`super::WorldProbe`]), which also checks the scene. The verdicts are therefore the scalar
//! ones, configuration by configuration (the tests compare them on large seeded sets, near contact
//! included); the lanes only skip work. The scalar path stays the reference.
//!
//! The layers mirror the scalar check's own decisions, not the geometry in general:
//! - floor: a floor link's covering spheres above the floor decide it free (the scalar broad phase
//!   skips it then); else, with the real surface on, the surface tree's nodes above the floor do (they
//!   hold every point's ball, so the narrow phase would find nothing below); a link without points
//!   whose covering spheres are below the floor collides;
//! - tuned spheres: any sphere pair overlapping collides, every pair apart is free;
//! - real surface: the two links' point trees descended together, lane-masked (a node pair is split
//!   while any open lane has its balls within the margin): every leaf-free path apart means the
//!   dual-tree bound ([`super::PointTree::bound_below`]) is positive, so the scalar check finds no
//!   contact; a leaf pair that comes close leaves its lanes undecided (a surface contact is only ever
//!   decided in `f64`, on the points).
//!
//! Why `wide::f32x8`: a well-kept SIMD crate already in the dependency tree (simba's), safe and on stable
//! Rust; on the baseline x86-64 target it runs as two SSE halves, as one AVX register where the build
//! enables AVX. Why `f32`: eight lanes per register; its FK differs from the `f64` FK by about a
//! micrometre over the arm's reach (measured by a test), far inside [`MARGIN`].

use super::collision::MAX_LINKS;
use super::{DOF, Joints, Robot};
use nalgebra::Point3;
use wide::f32x8;

/// Configurations decided per batch (the width of `f32x8`).
pub const LANES: usize = 8;

/// Distances within this of a layer's threshold are left to the scalar check, m. The `f32` FK's error
/// is about 1e-6 m (`lane_fk_matches_the_scalar_fk`), so a distance beyond the margin has the same sign
/// in `f64`.
pub const MARGIN: f32 = 1e-4;

/// The descent's stack: two entries pushed per split, never more than the two trees' depths plus one.
const STACK: usize = 64;

/// A node of a link's point tree in the moving frame: its ball holds the `h`-balls of the points under
/// it (`points[start..end]`); `left == 0` for a leaf.
#[derive(Debug, Clone, Copy)]
struct Node {
    ball: Ball,
    left: u32,
    right: u32,
    start: u32,
    end: u32,
}

/// Most points a leaf holds here (the trees' leaves hold at most 16); a larger leaf leaves its lanes to
/// the scalar check.
const LEAF_MAX: usize = 32;

/// A link's real surface: its point tree and points (moving frame), each point standing for an
/// `h`-ball.
#[derive(Debug, Clone, Default)]
struct Surface {
    nodes: Vec<Node>,
    points: Vec<[f32; 3]>,
    h: f32,
}

/// A ball in its link's moving frame.
#[derive(Debug, Clone, Copy)]
struct Ball {
    c: [f32; 3],
    r: f32,
}

/// A run of balls in one of the flat buffers, and the ball enclosing them.
#[derive(Debug, Clone, Copy, Default)]
struct Run {
    start: usize,
    len: usize,
    bound: Option<Ball>,
}

#[derive(Debug, Clone)]
struct LaneLink {
    frame: usize,
    tuned: Run,
    env: Run,
    /// The real surface (no nodes without points).
    tree: Surface,
}

/// The robot's kinematics and spheres in `f32`, for [`LANES`] configurations at a time. Built once per
/// robot ([`Robot::lanes`]); `None` for a chain with a joint axis other than +z (the scalar path then
/// decides everything).
#[derive(Debug, Clone)]
pub(crate) struct LaneModel {
    /// `parent_from_joint` of each joint: rotation row-major (9), translation (3).
    origins: [[f32; 12]; DOF],
    links: Vec<LaneLink>,
    tuned: Vec<Ball>,
    env: Vec<Ball>,
    pairs: Vec<(usize, usize)>,
    floor: Vec<usize>,
    floor_z: f32,
}

/// What the lanes decided: bit k for configuration k.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) struct LaneVerdict {
    /// Free of the floor and of self-collision (tuned spheres and real surface): only the scene is left.
    pub free: u32,
    /// Colliding with the floor or itself: not free whatever the scene.
    pub colliding: u32,
    /// Clear of the scene asked about ([`SceneLanes`]): every scene link's covering bound apart from
    /// every object's bounding box beyond the margin, so the scalar scene query would prune every pair
    /// (`0` when no scene was asked about).
    pub scene_clear: u32,
}

/// The scene pass of [`LaneModel::decide`]: the scene (no attached objects), the links its query
/// takes from the cached fixed distances (bit per link) and whether those are all clear.
#[derive(Clone, Copy)]
pub(crate) struct SceneLanes<'a> {
    pub scene: &'a crate::scene::Scene,
    pub fixed_links: u32,
    pub fixed_clear: bool,
}

/// Moving frames of eight configurations: rotation row-major, translation.
#[derive(Clone, Copy)]
struct LaneFrame {
    r: [f32x8; 9],
    t: [f32x8; 3],
}

impl LaneFrame {
    fn identity() -> Self {
        let (o, z) = (f32x8::splat(1.0), f32x8::splat(0.0));
        LaneFrame {
            r: [o, z, z, z, o, z, z, z, o],
            t: [z; 3],
        }
    }

    /// `self · origin · Rz(q)` for the joint `origin` (row-major rotation, translation).
    #[inline]
    fn child(&self, o: &[f32; 12], sin: f32x8, cos: f32x8) -> Self {
        let s = |i: usize| f32x8::splat(o[i]);
        let mut a = [f32x8::splat(0.0); 9];
        let mut t = [f32x8::splat(0.0); 3];
        for i in 0..3 {
            let row = [self.r[3 * i], self.r[3 * i + 1], self.r[3 * i + 2]];
            for j in 0..3 {
                a[3 * i + j] = row[0].mul_add(s(j), row[1].mul_add(s(3 + j), row[2] * s(6 + j)));
            }
            t[i] = row[0].mul_add(
                s(9),
                row[1].mul_add(s(10), row[2].mul_add(s(11), self.t[i])),
            );
        }
        // · Rz(q): the first two columns rotate, the third stays.
        let mut r = a;
        for i in 0..3 {
            let (x, y) = (a[3 * i], a[3 * i + 1]);
            r[3 * i] = x.mul_add(cos, y * sin);
            r[3 * i + 1] = y.mul_add(cos, -(x * sin));
        }
        LaneFrame { r, t }
    }

    /// `self⁻¹ · other`: `other`'s frame seen from this one (rotation `Rᵀ R'`, translation
    /// `Rᵀ (t' − t)`).
    #[inline]
    fn relative(&self, other: &LaneFrame) -> LaneFrame {
        let a = &self.r;
        let b = &other.r;
        let r = std::array::from_fn(|k| {
            let (i, j) = (k / 3, k % 3);
            a[i].mul_add(b[j], a[3 + i].mul_add(b[3 + j], a[6 + i] * b[6 + j]))
        });
        let d = [
            other.t[0] - self.t[0],
            other.t[1] - self.t[1],
            other.t[2] - self.t[2],
        ];
        let t =
            std::array::from_fn(|i| a[i].mul_add(d[0], a[3 + i].mul_add(d[1], a[6 + i] * d[2])));
        LaneFrame { r, t }
    }

    /// A point of the moving frame in the world.
    #[inline]
    fn apply(&self, c: &[f32; 3]) -> [f32x8; 3] {
        let (x, y, z) = (f32x8::splat(c[0]), f32x8::splat(c[1]), f32x8::splat(c[2]));
        std::array::from_fn(|i| {
            self.r[3 * i].mul_add(
                x,
                self.r[3 * i + 1].mul_add(y, self.r[3 * i + 2].mul_add(z, self.t[i])),
            )
        })
    }

    /// Only the world height of a point of the moving frame.
    #[inline]
    fn apply_z(&self, c: &[f32; 3]) -> f32x8 {
        let (x, y, z) = (f32x8::splat(c[0]), f32x8::splat(c[1]), f32x8::splat(c[2]));
        self.r[6].mul_add(x, self.r[7].mul_add(y, self.r[8].mul_add(z, self.t[2])))
    }
}

#[inline]
fn dist2(a: &[f32x8; 3], b: &[f32x8; 3]) -> f32x8 {
    let (dx, dy, dz) = (a[0] - b[0], a[1] - b[1], a[2] - b[2]);
    dx.mul_add(dx, dy.mul_add(dy, dz * dz))
}

/// The bits of the first `n` lanes (`n ≤ LANES`).
#[inline]
fn lanes_mask(n: usize) -> u32 {
    if n >= LANES {
        u32::MAX >> (32 - LANES)
    } else {
        (1u32 << n) - 1
    }
}

/// Lanes where `d² > (r + MARGIN)²`: apart beyond the margin.
#[inline]
fn apart(d2: f32x8, r: f32) -> u32 {
    let hi = r + MARGIN;
    d2.simd_gt(f32x8::splat(hi * hi)).to_bitmask()
}

/// Lanes where `d² < (r − MARGIN)²`: overlapping beyond the margin.
#[inline]
fn overlapping(d2: f32x8, r: f32) -> u32 {
    let lo = (r - MARGIN).max(0.0);
    d2.simd_lt(f32x8::splat(lo * lo)).to_bitmask()
}

fn ball(center: &Point3<f64>, radius: f64) -> Ball {
    Ball {
        c: [center.x as f32, center.y as f32, center.z as f32],
        r: radius as f32,
    }
}

impl LaneModel {
    pub(crate) fn new(robot: &Robot) -> Option<LaneModel> {
        if robot.joints.len() != DOF || robot.joints.iter().any(|j| !j.axis_is_z) {
            return None;
        }
        let origins = std::array::from_fn(|i| {
            let o = &robot.joints[i].origin;
            let r = o.rotation.matrix();
            let t = o.translation.vector;
            let mut v = [0.0f32; 12];
            for a in 0..3 {
                for b in 0..3 {
                    v[3 * a + b] = r[(a, b)] as f32;
                }
                v[9 + a] = t[a] as f32;
            }
            v
        });
        let (mut tuned, mut env) = (Vec::new(), Vec::new());
        let mut links = Vec::with_capacity(robot.links.len());
        for (l, link) in robot.links.iter().enumerate() {
            let m = link.moving_from_link;
            let push = |buf: &mut Vec<Ball>, balls: Vec<(Point3<f64>, f64)>, bound| {
                let start = buf.len();
                buf.extend(balls.iter().map(|(c, r)| ball(&(m * c), *r)));
                Run {
                    start,
                    len: balls.len(),
                    bound,
                }
            };
            let spheres = |s: &[super::Sphere]| s.iter().map(|s| (s.center, s.radius)).collect();
            let tuned_run = push(
                &mut tuned,
                spheres(&link.spheres),
                (!link.spheres.is_empty())
                    .then(|| ball(&(m * link.bounding.center), link.bounding.radius)),
            );
            let env_run = push(
                &mut env,
                spheres(&link.environment_spheres),
                (!link.environment_spheres.is_empty()).then(|| {
                    ball(
                        &(m * link.environment_bounding.center),
                        link.environment_bounding.radius,
                    )
                }),
            );
            let tree = robot
                .surface()
                .and_then(|s| s.links[l].as_ref())
                .map(|s| &s.tree);
            let tree = tree.map_or_else(Surface::default, |t| Surface {
                nodes: t
                    .nodes()
                    .map(|(c, r, left, right, start, end)| Node {
                        ball: ball(&(m * c), r),
                        left,
                        right,
                        start,
                        end,
                    })
                    .collect(),
                points: t.points().iter().map(|p| ball(&(m * p), 0.0).c).collect(),
                h: t.covering_radius() as f32,
            });
            links.push(LaneLink {
                frame: link.moving_frame,
                tuned: tuned_run,
                env: env_run,
                tree,
            });
        }
        Some(LaneModel {
            origins,
            links,
            tuned,
            env,
            pairs: robot.collision_pairs.clone(),
            floor: robot.floor_links.clone(),
            floor_z: robot.floor_z as f32,
        })
    }

    /// The moving frames of up to [`LANES`] configurations (missing lanes repeat the first).
    fn frames(&self, qs: &[Joints]) -> [LaneFrame; DOF + 1] {
        let mut f = [LaneFrame::identity(); DOF + 1];
        for j in 0..DOF {
            let q = f32x8::new(std::array::from_fn(|k| {
                qs.get(k).unwrap_or(&qs[0])[j] as f32
            }));
            let (sin, cos) = q.sin_cos();
            f[j + 1] = f[j].child(&self.origins[j], sin, cos);
        }
        f
    }

    /// The world positions of `link`'s TCP-independent frame origin for tests: each lane's point `c`
    /// of `link`'s moving frame.
    #[cfg(test)]
    fn world_point(&self, qs: &[Joints], frame: usize, c: [f32; 3]) -> [[f32; LANES]; 3] {
        let f = self.frames(qs);
        f[frame].apply(&c).map(|v| v.to_array())
    }

    /// Decide up to [`LANES`] configurations (see the module's layers). `padding` is the robot padding
    /// the floor check adds; `floor_surface` whether the floor check's narrow phase (the real surface)
    /// is on.
    pub(crate) fn decide(
        &self,
        qs: &[Joints],
        padding: f64,
        floor_surface: bool,
        scene: Option<SceneLanes>,
    ) -> LaneVerdict {
        debug_assert!(!qs.is_empty() && qs.len() <= LANES);
        let valid = lanes_mask(qs.len());
        let frames = self.frames(qs);
        let mut colliding = 0u32;
        let mut undecided = 0u32;
        self.floor_layer(
            &frames,
            padding,
            floor_surface,
            &mut colliding,
            &mut undecided,
        );
        SCRATCH.with_borrow_mut(|scratch| {
            scratch.fit(self);
            self.pairs_layer(&frames, valid, scratch, &mut colliding, &mut undecided);
        });
        colliding &= valid;
        let free = valid & !colliding & !undecided;
        let scene_clear = match scene {
            Some(sl) if sl.fixed_clear && free != 0 => {
                self.scene_layer(&frames, padding, &sl, free)
            }
            _ => 0,
        };
        LaneVerdict {
            free,
            colliding,
            scene_clear,
        }
    }

    /// The lanes of `open` whose scene links (those with covering spheres, but the fixed ones) keep
    /// their covering bound (robot padding included) apart beyond the margin from every object's
    /// bounding box in its frame (scene padding included). The box holds the object, so the scalar
    /// query's covering spheres are then apart from it too and it prunes every pair.
    fn scene_layer(
        &self,
        frames: &[LaneFrame; DOF + 1],
        padding: f64,
        sl: &SceneLanes,
        open: u32,
    ) -> u32 {
        let mut clear = open;
        let zero = f32x8::splat(0.0);
        // The links' bounding centres in the world, once.
        let mut centers = [[zero; 3]; MAX_LINKS];
        for (l, link) in self.links.iter().enumerate().take(MAX_LINKS) {
            if let Some(b) = link.env.bound {
                centers[l] = frames[link.frame].apply(&b.c);
            }
        }
        let grow = (padding + sl.scene.padding()) as f32 + MARGIN;
        for i in 0..sl.scene.len() {
            let t = sl.scene.object_from_world(i);
            let (center, half) = sl.scene.objects()[i].shape.bounding_box();
            let r = t.rotation.matrix();
            // object_from_world, shifted to the box centre.
            let rot: [f32; 9] = std::array::from_fn(|k| r[(k / 3, k % 3)] as f32);
            let tr: [f32; 3] =
                std::array::from_fn(|k| (t.translation.vector[k] - center[k]) as f32);
            for (l, link) in self.links.iter().enumerate().take(MAX_LINKS) {
                let Some(b) = link.env.bound else { continue };
                if l < 32 && sl.fixed_links & (1 << l) != 0 {
                    continue;
                }
                let c = &centers[l];
                let mut out2 = zero;
                for k in 0..3 {
                    let q = f32x8::splat(rot[3 * k]).mul_add(
                        c[0],
                        f32x8::splat(rot[3 * k + 1]).mul_add(
                            c[1],
                            f32x8::splat(rot[3 * k + 2]).mul_add(c[2], f32x8::splat(tr[k])),
                        ),
                    );
                    let o = (q.abs() - f32x8::splat(half[k] as f32)).max(zero);
                    out2 = o.mul_add(o, out2);
                }
                let reach = b.r + grow;
                clear &= out2.simd_gt(f32x8::splat(reach * reach)).to_bitmask();
                if clear == 0 {
                    return 0;
                }
            }
        }
        clear
    }

    /// The world centres of link `l`'s tuned spheres (frames `f`) into `out`, once per batch (`done`).
    fn tuned_centres(
        &self,
        l: usize,
        f: &LaneFrame,
        done: &mut [bool; MAX_LINKS],
        out: &mut [[f32x8; 3]],
    ) {
        if !done[l] {
            let run = self.links[l].tuned;
            for k in run.start..run.start + run.len {
                out[k] = f.apply(&self.tuned[k].c);
            }
            done[l] = true;
        }
    }

    /// The checked pairs: tuned spheres, then the real surface (see the module's layers).
    fn pairs_layer(
        &self,
        frames: &[LaneFrame; DOF + 1],
        valid: u32,
        scratch: &mut Scratch,
        colliding: &mut u32,
        undecided: &mut u32,
    ) {
        // World centres of the tuned spheres and of the surface cuts, computed per link on first use.
        let mut tuned_done = [false; MAX_LINKS];
        let tuned_w = &mut scratch.tuned;
        for &(a, b) in &self.pairs {
            let open = valid & !*colliding;
            if open == 0 {
                break;
            }
            let (la, lb) = (&self.links[a], &self.links[b]);
            let (fa, fb) = (&frames[la.frame], &frames[lb.frame]);
            // Tuned spheres: bounding pair first.
            if let (Some(ba), Some(bb)) = (la.tuned.bound, lb.tuned.bound) {
                let d2 = dist2(&fa.apply(&ba.c), &fb.apply(&bb.c));
                if apart(d2, ba.r + bb.r) & open != open {
                    for (l, f) in [(a, fa), (b, fb)] {
                        self.tuned_centres(l, f, &mut tuned_done, tuned_w);
                    }
                    let (mut all_apart, mut any_overlap) = (u32::MAX, 0u32);
                    for i in la.tuned.start..la.tuned.start + la.tuned.len {
                        for k in lb.tuned.start..lb.tuned.start + lb.tuned.len {
                            let d2 = dist2(&tuned_w[i], &tuned_w[k]);
                            let r = self.tuned[i].r + self.tuned[k].r;
                            all_apart &= apart(d2, r);
                            any_overlap |= overlapping(d2, r);
                        }
                    }
                    *colliding |= any_overlap & open;
                    *undecided |= !all_apart & !any_overlap & open;
                }
            }
            // The real surface: the two trees descended together.
            let open = valid & !*colliding & !*undecided;
            if open == 0 || la.tree.nodes.is_empty() || lb.tree.nodes.is_empty() {
                continue;
            }
            let (apart, contact) = trees_apart(fa, &la.tree, fb, &lb.tree, open, 0.0);
            *colliding |= contact & open;
            *undecided |= open & !apart & !contact;
        }
    }

    /// The floor: see the module's layers.
    fn floor_layer(
        &self,
        frames: &[LaneFrame; DOF + 1],
        padding: f64,
        floor_surface: bool,
        colliding: &mut u32,
        undecided: &mut u32,
    ) {
        let base = self.floor_z + padding as f32;
        let above = |z: f32x8| z.simd_gt(f32x8::splat(MARGIN)).to_bitmask();
        let below = |z: f32x8| z.simd_lt(f32x8::splat(-MARGIN)).to_bitmask();
        let min_height = |f: &LaneFrame, balls: &[Ball]| {
            balls
                .iter()
                .map(|b| f.apply_z(&b.c) - f32x8::splat(b.r + base))
                .fold(f32x8::splat(f32::INFINITY), |m, z| m.min(z))
        };
        for &l in &self.floor {
            let link = &self.links[l];
            let Some(bound) = link.env.bound else {
                continue;
            };
            let f = &frames[link.frame];
            // Every lane's bounding sphere above: the scalar check skips the link.
            if above(f.apply_z(&bound.c) - f32x8::splat(bound.r + base)) == u32::MAX >> (32 - LANES)
            {
                continue;
            }
            let spheres = min_height(f, &self.env[link.env.start..link.env.start + link.env.len]);
            let mut decided = above(spheres);
            if floor_surface && !link.tree.nodes.is_empty() {
                let (above, below) = tree_above(f, &link.tree, base);
                *colliding |= below & !decided;
                decided |= above | below;
            } else {
                *colliding |= below(spheres);
                decided |= below(spheres);
            }
            *undecided |= !decided;
        }
    }
}

/// World centres of the tuned spheres of one batch, per thread (no allocation per check once a thread
/// has decided its first batch).
#[derive(Default)]
struct Scratch {
    tuned: Vec<[f32x8; 3]>,
}

impl Scratch {
    fn fit(&mut self, model: &LaneModel) {
        let zero = [f32x8::splat(0.0); 3];
        if self.tuned.len() < model.tuned.len() {
            self.tuned.resize(model.tuned.len(), zero);
        }
    }
}

thread_local! {
    static SCRATCH: std::cell::RefCell<Scratch> = std::cell::RefCell::new(Scratch::default());
}

mod beyond;
mod trees;
pub(crate) use beyond::{Beyond, Gaps};
use trees::{tree_above, trees_apart};

#[cfg(test)]
mod tests;
