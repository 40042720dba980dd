//! A bounding-sphere tree over one link's surface points, and the lower bound of the distance between
//! two links' real surfaces that it answers fast (the self check on the real arm).
//!
//! Hand-written rather than a k-d tree crate: the query is a *dual-tree* branch and bound between two
//! point sets under a rigid transform, each point standing for an `h`-ball, pruned against a running
//! threshold — one short loop over a fixed-size stack, no allocation per call. Nearest-neighbour crates
//! answer one point at a time (and `parry3d`'s mesh distances would need the meshes in the repository).
//!
//! Every node's sphere contains the `h`-balls of the points under it (radius = farthest point + `h`),
//! so for any two nodes, `|c_a − c_b| − r_a − r_b` is at most the bound `|p_a − p_b| − h_a − h_b` of any
//! two of their points: a node pair at or above the threshold is skipped whole.

use super::Transform;
use nalgebra::Point3;

/// How close to exact a positive bound is: node pairs whose lower bound is within this fraction of the
/// best bound found are skipped. A bound at or below zero is exact (the sign, what the check decides,
/// never depends on it); a positive one is at most 1 / (1 − 0.05) ≈ 5.3 % above the exact value. Exact
/// values of links 30 cm apart would visit every facing leaf pair (12 ms a configuration instead of
/// microseconds).
pub const RELATIVE_SLACK: f64 = 0.05;

/// What a node's lower bound in [`PointTree::lowest_below`] gives away for the rounding of its few
/// products and sums (about 1e-16 m at the arm's scale), m.
const BOUND_SLACK: f64 = 1e-12;

/// Points per leaf: 16 points on a 2 mm grid are a patch about 8 mm across.
const LEAF: usize = 16;
/// The traversal's stack: depth-first, two entries pushed per split, so it never holds more than the
/// sum of the two trees' depths plus one (≤ 2 × 24 for a million points a link).
const STACK: usize = 64;

#[derive(Debug, Clone, Copy)]
struct Node {
    /// The centre of the points' bounding box (link frame).
    center: Point3<f64>,
    /// Farthest point under the node from `center`, plus `h`.
    radius: f64,
    /// Half the bounding box's extent per axis (no `h`): a tighter bound than the ball along a
    /// direction where the patch is thin ([`PointTree::lowest_below`]).
    half: [f64; 3],
    start: u32,
    end: u32,
    /// Child indices (`0`: a leaf; the root is node 0, never a child).
    left: u32,
    right: u32,
}

/// One link's points (link frame, m), reordered so that each node's points are contiguous.
#[derive(Debug, Clone)]
pub struct PointTree {
    points: Vec<Point3<f64>>,
    nodes: Vec<Node>,
    h: f64,
}

impl PointTree {
    /// The tree of `points`, each standing for a ball of radius `h` (the link's covering radius).
    /// `None` for an empty set.
    pub fn new(mut points: Vec<Point3<f64>>, h: f64) -> Option<Self> {
        if points.is_empty() {
            return None;
        }
        let mut nodes = Vec::with_capacity(2 * points.len() / LEAF + 1);
        build(&mut points, 0, &mut nodes, h);
        let depth = depth(&nodes, 0);
        // The fixed stack holds both trees' depths; a link would need billions of points to exceed it.
        debug_assert!(2 * depth < STACK, "depth {depth}");
        Some(PointTree { points, nodes, h })
    }

    /// The points, in the tree's order.
    pub fn points(&self) -> &[Point3<f64>] {
        &self.points
    }

    /// The covering radius every point stands for.
    pub fn covering_radius(&self) -> f64 {
        self.h
    }

    /// The root's bounding sphere (centre in the link frame, radius including `h`).
    pub fn bounding(&self) -> (Point3<f64>, f64) {
        (self.nodes[0].center, self.nodes[0].radius)
    }

    /// The nodes, root first: centre (link frame), radius (including `h`), left and right child
    /// (`0, 0` for a leaf), and the range of [`PointTree::points`] under it. For the lanes' descent
    /// (`robot/lanes.rs`), which mirrors the queries here.
    pub fn nodes(&self) -> impl Iterator<Item = (Point3<f64>, f64, u32, u32, u32, u32)> + '_ {
        self.nodes
            .iter()
            .map(|n| (n.center, n.radius, n.left, n.right, n.start, n.end))
    }

    /// `b = min |p_a − a_from_b·p_b| − h_a − h_b` over the points of `self` (frame a) and `other`
    /// (frame b), when it is below `below`; `None` when it is at least `below` (then it was not
    /// computed). Exact when `b ≤ 0`; a positive value `v` has `b ≤ v ≤ b / (1 − RELATIVE_SLACK)`
    /// (see [`RELATIVE_SLACK`]), and `None` then means `b ≥ (1 − RELATIVE_SLACK) · below`.
    pub fn bound_below(&self, other: &PointTree, a_from_b: &Transform, below: f64) -> Option<f64> {
        let mut best = below;
        let mut found = false;
        let skip = |best: f64| {
            if best > 0.0 {
                (1.0 - RELATIVE_SLACK) * best
            } else {
                best
            }
        };
        let lower = |na: &Node, nb: &Node| {
            (na.center - a_from_b * nb.center).norm() - na.radius - nb.radius
        };
        let mut stack = [(0u32, 0u32, 0.0f64); STACK];
        stack[0] = (0, 0, lower(&self.nodes[0], &other.nodes[0]));
        let mut len = 1;
        while len > 0 {
            len -= 1;
            let (ia, ib, lb) = stack[len];
            if lb >= skip(best) {
                continue;
            }
            let (na, nb) = (&self.nodes[ia as usize], &other.nodes[ib as usize]);
            let (leaf_a, leaf_b) = (na.left == 0, nb.left == 0);
            if leaf_a && leaf_b {
                let pa = &self.points[na.start as usize..na.end as usize];
                let mut d2 = f64::INFINITY;
                for q in &other.points[nb.start as usize..nb.end as usize] {
                    let q = a_from_b * q;
                    for p in pa {
                        d2 = d2.min((p - q).norm_squared());
                    }
                }
                let bound = d2.sqrt() - self.h - other.h;
                if bound < best {
                    best = bound;
                    found = true;
                }
                continue;
            }
            // Split the larger node (a leaf is never split); visit the nearer child pair first.
            let pairs = if leaf_b || (!leaf_a && na.radius >= nb.radius) {
                [(na.left, ib), (na.right, ib)]
            } else {
                [(ia, nb.left), (ia, nb.right)]
            };
            let lbs = pairs.map(|(x, y)| lower(&self.nodes[x as usize], &other.nodes[y as usize]));
            let (near, far) = if lbs[0] <= lbs[1] { (0, 1) } else { (1, 0) };
            for k in [far, near] {
                if lbs[k] < skip(best) {
                    stack[len] = (pairs[k].0, pairs[k].1, lbs[k]);
                    len += 1;
                }
            }
        }
        found.then_some(best)
    }

    /// `min sdf(p) − h` over the points `p` (link frame), when it is below `below`; `None` when it is
    /// at least `below` (then it was not computed). `sdf` must be 1-Lipschitz (a signed or unsigned
    /// Euclidean distance, in the link frame: the caller composes the object's pose), so that a node's
    /// `sdf(centre) − radius` is a lower bound of every point under it: branch and bound, nearer child
    /// first, a fixed stack, no allocation. Exact (no slack): the value is the smallest point bound.
    /// `sdf(p, max)` may return any value ≥ `max` where the distance is at least `max` (a search cut
    /// short: a mesh's BVH); it must be exact below `max`.
    pub fn min_distance_below(
        &self,
        mut sdf: impl FnMut(&Point3<f64>, f64) -> f64,
        below: f64,
    ) -> Option<f64> {
        let mut best = below;
        let mut found = false;
        let mut stack = [(0u32, 0.0f64); STACK];
        let root = &self.nodes[0];
        stack[0] = (0, sdf(&root.center, below + root.radius) - root.radius);
        let mut len = 1;
        while len > 0 {
            len -= 1;
            let (i, lb) = stack[len];
            if lb >= best {
                continue;
            }
            let n = &self.nodes[i as usize];
            if n.left == 0 {
                for p in &self.points[n.start as usize..n.end as usize] {
                    let d = sdf(p, best + self.h) - self.h;
                    if d < best {
                        best = d;
                        found = true;
                    }
                }
                continue;
            }
            let kids = [n.left, n.right];
            let lbs = kids.map(|k| {
                let c = &self.nodes[k as usize];
                sdf(&c.center, best + c.radius) - c.radius
            });
            let (near, far) = if lbs[0] <= lbs[1] { (0, 1) } else { (1, 0) };
            for k in [far, near] {
                if lbs[k] < best {
                    stack[len] = (kids[k], lbs[k]);
                    len += 1;
                }
            }
        }
        found.then_some(best)
    }

    /// The lowest `z` of the points' `h`-balls under `world_from_link`, when it is below `below`.
    /// Branch and bound, lower child first, so that the running minimum tightens early and prunes the
    /// rest; only the transform's z row is applied ([`ZRow`]: bit for bit the `z` of the full product).
    /// A node's bound is the higher of its ball's bottom and its box's lowest corner (less
    /// [`BOUND_SLACK`] for rounding): both are below every point under it, and the box is much tighter
    /// on a flat patch seen edge-on. Pruning never changes the answer, only the work.
    pub fn lowest_below(&self, world_from_link: &Transform, below: f64) -> Option<f64> {
        self.lowest_along(ZRow::of(world_from_link), below)
    }

    /// [`PointTree::lowest_below`] along any row: the lowest `z_of.z(p) − h` below `below`.
    fn lowest_along(&self, z_of: ZRow, below: f64) -> Option<f64> {
        let reach = z_of.r.map(f64::abs);
        let h = self.h;
        let mut best = below;
        let mut found = false;
        let lower = |n: &Node| {
            let zc = z_of.z(&n.center);
            let boxed =
                zc - (reach[0] * n.half[0] + reach[1] * n.half[1] + reach[2] * n.half[2]) - h;
            (zc - n.radius).max(boxed) - BOUND_SLACK
        };
        let mut stack = [(0u32, 0.0f64); STACK];
        stack[0] = (0, lower(&self.nodes[0]));
        let mut len = 1;
        while len > 0 {
            len -= 1;
            let (i, lb) = stack[len];
            if lb >= best {
                continue;
            }
            let n = &self.nodes[i as usize];
            if n.left == 0 {
                for p in &self.points[n.start as usize..n.end as usize] {
                    let z = z_of.z(p) - self.h;
                    if z < best {
                        best = z;
                        found = true;
                    }
                }
                continue;
            }
            let kids = [n.left, n.right];
            let lbs = kids.map(|k| lower(&self.nodes[k as usize]));
            let (near, far) = if lbs[0] <= lbs[1] { (0, 1) } else { (1, 0) };
            for k in [far, near] {
                if lbs[k] < best {
                    stack[len] = (kids[k], lbs[k]);
                    len += 1;
                }
            }
        }
        found.then_some(best)
    }
}

/// How far outside its convex hull's faces a point may lie for [`PointTree::hull_tree`] to accept the
/// hull, m: the faces' normals are rounded products (about 1e-16 m here), so this is rounding with room.
pub const HULL_TOLERANCE: f64 = 1e-9;

impl PointTree {
    /// The tree of this tree's convex hull vertices (same `h`), for [`PointTree::lowest_below`]: a
    /// linear function's minimum over a point set is at a vertex of its hull, so both trees give the
    /// same lowest point, and the hull keeps about a tenth of a link's points (a flat patch keeps only
    /// its rim). `None` when the hull is not to be trusted.
    ///
    /// The hull is `parry3d`'s quickhull (a well-kept library rather than our own), which can come back
    /// wrong on inputs with many coplanar points (this repository's points are on a 0.1 mm lattice: one
    /// Panda link's hull left points 8.6 cm outside it). So it is checked: the faces must close a
    /// surface (every edge shared by two faces, opposite ways), and every face's farthest point along its
    /// outward normal, found by this tree ([`PointTree::lowest_along`], cheap because it prunes at the
    /// face), must lie within [`HULL_TOLERANCE`] of the face. The vertices are a subset of the points, so
    /// the hull's lowest point is never below the points' and at most the tolerance above it. A hull
    /// that fails the check, or that `parry3d` refuses, gives `None` and the caller keeps the full tree.
    pub fn hull_tree(&self) -> Option<PointTree> {
        use parry3d_f64::math::Vector3;
        let pts: Vec<Vector3> = self
            .points
            .iter()
            .map(|p| Vector3::new(p.x, p.y, p.z))
            .collect();
        let (vertices, faces) = parry3d_f64::transformation::try_convex_hull(&pts).ok()?;
        if !self.holds(&vertices, &faces) {
            return None;
        }
        let vertices = vertices.iter().map(|v| Point3::new(v.x, v.y, v.z));
        PointTree::new(vertices.collect(), self.h)
    }

    /// Whether `faces` over `vertices` (outward, counter-clockwise) close a surface that every point of
    /// this tree lies inside, within [`HULL_TOLERANCE`] (see [`PointTree::hull_tree`]).
    fn holds(&self, vertices: &[parry3d_f64::math::Vector3], faces: &[[u32; 3]]) -> bool {
        if vertices.len() < 4 || faces.is_empty() || !closed(faces) {
            return false;
        }
        for f in faces {
            let [a, b, c] = f.map(|i| vertices.get(i as usize).copied());
            let (Some(a), Some(b), Some(c)) = (a, b, c) else {
                return false;
            };
            let n = (b - a).cross(c - a);
            let len = n.length();
            if !(len.is_finite() && len > 0.0) {
                return false;
            }
            let n = n / len;
            // The farthest point along n is the lowest along −n; outside means −n·p < −n·a − tolerance.
            let down = ZRow {
                r: [-n.x, -n.y, -n.z],
                t: 0.0,
            };
            let limit = -(n.x * a.x + n.y * a.y + n.z * a.z) - HULL_TOLERANCE - self.h;
            if self.lowest_along(down, limit).is_some() {
                return false;
            }
        }
        true
    }
}

/// Whether oriented triangles close a surface: every directed edge once, and its reverse once (with
/// every point inside every face, the surface then bounds the hull: no face missing).
fn closed(faces: &[[u32; 3]]) -> bool {
    let mut edges: std::collections::HashSet<(u32, u32)> =
        std::collections::HashSet::with_capacity(3 * faces.len());
    for f in faces {
        for k in 0..3 {
            if !edges.insert((f[k], f[(k + 1) % 3])) {
                return false;
            }
        }
    }
    edges.iter().all(|&(a, b)| edges.contains(&(b, a)))
}

/// The z row of a rigid transform: a point's world height without the x and y rows. The products and
/// sums are nalgebra's own order for `(t * p).z` (rotation column by column, then the translation), so
/// the result is the same float (tested bit for bit).
#[derive(Debug, Clone, Copy)]
struct ZRow {
    r: [f64; 3],
    t: f64,
}

impl ZRow {
    fn of(t: &Transform) -> Self {
        let m = t.rotation.matrix();
        ZRow {
            r: [m[(2, 0)], m[(2, 1)], m[(2, 2)]],
            t: t.translation.vector.z,
        }
    }

    #[inline]
    fn z(&self, p: &Point3<f64>) -> f64 {
        self.r[0] * p.x + self.r[1] * p.y + self.r[2] * p.z + self.t
    }
}

/// Builds the subtree of `points` (the slice starting at `offset` in the tree's order) into `nodes`;
/// returns its index.
fn build(points: &mut [Point3<f64>], offset: usize, nodes: &mut Vec<Node>, h: f64) -> u32 {
    let (mut lo, mut hi) = (points[0], points[0]);
    for p in points.iter() {
        lo = lo.inf(p);
        hi = hi.sup(p);
    }
    let center = nalgebra::center(&lo, &hi);
    let radius = points
        .iter()
        .map(|p| (p - center).norm())
        .fold(0.0, f64::max)
        + h;
    let index = nodes.len();
    nodes.push(Node {
        center,
        radius,
        half: [
            0.5 * (hi.x - lo.x),
            0.5 * (hi.y - lo.y),
            0.5 * (hi.z - lo.z),
        ],
        start: offset as u32,
        end: (offset + points.len()) as u32,
        left: 0,
        right: 0,
    });
    if points.len() > LEAF {
        let extent = hi - lo;
        let axis = extent.imax();
        let mid = points.len() / 2;
        points.select_nth_unstable_by(mid, |a, b| a[axis].total_cmp(&b[axis]));
        let (left, right) = points.split_at_mut(mid);
        let l = build(left, offset, nodes, h);
        let r = build(right, offset + mid, nodes, h);
        nodes[index].left = l;
        nodes[index].right = r;
    }
    index as u32
}

fn depth(nodes: &[Node], i: usize) -> usize {
    let n = &nodes[i];
    if n.left == 0 {
        1
    } else {
        1 + depth(nodes, n.left as usize).max(depth(nodes, n.right as usize))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{Rotation3, Translation3, Vector3};
    use rand::{RngExt, SeedableRng};

    fn cloud(n: usize, seed: u64, scale: f64) -> Vec<Point3<f64>> {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
        (0..n)
            .map(|_| {
                Point3::new(
                    rng.random_range(-scale..scale),
                    rng.random_range(-scale..scale) * 0.5,
                    rng.random_range(-scale..scale) * 0.2,
                )
            })
            .collect()
    }

    fn brute(a: &[Point3<f64>], b: &[Point3<f64>], t: &Transform, ha: f64, hb: f64) -> f64 {
        let mut d2 = f64::INFINITY;
        for q in b {
            let q = t * q;
            for p in a {
                d2 = d2.min((p - q).norm_squared());
            }
        }
        d2.sqrt() - ha - hb
    }

    /// The lowest `z − h` of `points` under `t`, by brute force.
    fn brute_lowest(points: &[Point3<f64>], t: &Transform, h: f64) -> f64 {
        points
            .iter()
            .map(|p| (t * p).z - h)
            .fold(f64::INFINITY, f64::min)
    }

    fn random_pose(rng: &mut rand_chacha::ChaCha8Rng) -> Transform {
        let axis = Vector3::new(
            rng.random_range(-1.0..1.0),
            rng.random_range(-1.0..1.0),
            rng.random_range(-1.0..1.0),
        );
        Transform::from_parts(
            Translation3::new(
                rng.random_range(-1.0..1.0),
                rng.random_range(-1.0..1.0),
                rng.random_range(-1.0..1.0),
            ),
            Rotation3::new(axis * rng.random_range(0.0..3.0)),
        )
    }

    #[test]
    fn the_z_row_is_the_full_products_z_bit_for_bit() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(41);
        for _ in 0..2000 {
            let t = random_pose(&mut rng);
            let z = ZRow::of(&t);
            for p in cloud(50, rng.random(), 0.3) {
                assert_eq!(z.z(&p).to_bits(), (t * p).z.to_bits(), "{t:?} {p:?}");
            }
        }
    }

    #[test]
    fn the_lowest_point_is_the_brute_force_minimum_below_the_threshold() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(43);
        let h = 0.001;
        for k in 0..200 {
            let pts = cloud(300 + 7 * k, k as u64, 0.1);
            let tree = PointTree::new(pts.clone(), h).unwrap();
            let t = random_pose(&mut rng);
            let brute = brute_lowest(&pts, &t, h);
            assert_eq!(tree.lowest_below(&t, f64::INFINITY), Some(brute));
            assert_eq!(tree.lowest_below(&t, brute + 1e-9), Some(brute));
            assert_eq!(tree.lowest_below(&t, brute), None);
        }
    }

    #[test]
    fn the_lowest_point_of_each_real_link_surface_is_the_brute_force_minimum() {
        let robot = crate::robot::Robot::panda().unwrap();
        let surface = robot.surface().unwrap();
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(44);
        let mut links = 0;
        for link in surface.links.iter().flatten() {
            let (tree, h) = (&link.tree, link.tree.covering_radius());
            links += 1;
            for _ in 0..100 {
                let t = random_pose(&mut rng);
                let brute = brute_lowest(tree.points(), &t, h);
                assert_eq!(tree.lowest_below(&t, f64::INFINITY), Some(brute));
                assert_eq!(tree.lowest_below(&t, brute), None);
            }
        }
        assert!(links >= 9, "{links} links with points");
    }

    /// The floor's queries run on the hull vertices' tree: on every real link whose hull passed the
    /// check, the lowest point is every point's lowest (bit for bit here: the vertices are points), and
    /// the hull keeps a small part of the points.
    #[test]
    fn the_hull_trees_lowest_point_is_every_points_lowest() {
        let robot = crate::robot::Robot::panda().unwrap();
        let surface = robot.surface().unwrap();
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(46);
        let (mut hulls, mut links, mut kept, mut all) = (0, 0, 0, 0);
        for link in surface.links.iter().flatten() {
            links += 1;
            let Some(hull) = link.tree.hull_tree() else {
                continue;
            };
            hulls += 1;
            let (tree, h) = (&link.tree, link.tree.covering_radius());
            assert_eq!(hull.covering_radius(), h);
            (kept, all) = (kept + hull.points().len(), all + tree.points().len());
            for _ in 0..300 {
                let t = random_pose(&mut rng);
                let brute = brute_lowest(tree.points(), &t, h);
                assert_eq!(
                    hull.lowest_below(&t, f64::INFINITY),
                    Some(brute),
                    "link {}",
                    link.link
                );
                assert_eq!(hull.lowest_below(&t, brute), None);
            }
        }
        // Measured: 10 of the 11 links (parry's hull of panda_link7 leaves points outside).
        assert!(hulls >= 9, "{hulls} of {links} links kept a hull");
        assert!(10 * kept < all, "the hulls keep {kept} of {all} points");
    }

    /// The hull check refuses a hull with a face missing, or with a point outside it.
    #[test]
    fn a_hull_that_misses_a_point_or_a_face_is_refused() {
        use parry3d_f64::math::Vector3 as V;
        // A box's surface on a 1 mm lattice (coplanar points everywhere, as the real links have).
        let mut pts = Vec::new();
        for i in 0..=20 {
            for j in 0..=10 {
                for k in 0..=6 {
                    if i % 20 == 0 || j % 10 == 0 || k % 6 == 0 {
                        pts.push(Point3::new(i as f64, j as f64, k as f64) * 1e-3);
                    }
                }
            }
        }
        let tree = PointTree::new(pts.clone(), 0.001).unwrap();
        let hull = tree.hull_tree().expect("a box's hull");
        assert!(
            hull.points().len() < pts.len() / 10,
            "{} vertices",
            hull.points().len()
        );
        let vs: Vec<V> = pts.iter().map(|p| V::new(p.x, p.y, p.z)).collect();
        let (v, f) = parry3d_f64::transformation::try_convex_hull(&vs).unwrap();
        assert!(tree.holds(&v, &f));
        assert!(!tree.holds(&v, &f[1..]), "a face missing");
        // The far corner moved 0.1 mm in: the corner point lies outside the hull.
        let far = v
            .iter()
            .position(|p| p.x > 0.019 && p.y > 0.009 && p.z > 0.005)
            .unwrap();
        let mut moved = v.clone();
        moved[far] -= V::new(1e-4, 1e-4, 1e-4);
        assert!(!tree.holds(&moved, &f), "a point outside");
        // Inward faces (clockwise) have every point outside.
        let flipped: Vec<[u32; 3]> = f.iter().map(|t| [t[0], t[2], t[1]]).collect();
        assert!(!tree.holds(&v, &flipped));
    }

    #[test]
    fn the_dual_tree_bound_is_the_brute_force_minimum_and_prunes_at_the_threshold() {
        let (pa, pb) = (cloud(700, 1, 0.1), cloud(450, 2, 0.08));
        let (ta, tb) = (
            PointTree::new(pa.clone(), 0.002).unwrap(),
            PointTree::new(pb.clone(), 0.003).unwrap(),
        );
        assert_eq!(ta.points().len(), 700);
        let mut signs = [0, 0];
        for (k, dx) in [0.0, 0.02, 0.05, 0.15, 0.25, 0.6].into_iter().enumerate() {
            let t = Transform::from_parts(
                Translation3::new(dx, 0.02 * k as f64, -0.01),
                Rotation3::from_scaled_axis(Vector3::new(0.3, -0.2 * k as f64, 0.7)),
            );
            let exact = brute(&pa, &pb, &t, 0.002, 0.003);
            let got = ta.bound_below(&tb, &t, f64::INFINITY).unwrap();
            let within = |v: f64| {
                if exact <= 0.0 {
                    (v - exact).abs() < 1e-12
                } else {
                    v >= exact - 1e-12 && v <= exact / (1.0 - RELATIVE_SLACK) + 1e-12
                }
            };
            assert!(within(got), "{dx}: {got} vs {exact}");
            // At or below (1 − slack) × the value: pruned; above the value: found.
            assert_eq!(
                ta.bound_below(&tb, &t, exact.min(exact * (1.0 - RELATIVE_SLACK)) - 1e-9),
                None
            );
            let above = if exact > 0.0 {
                exact / (1.0 - RELATIVE_SLACK)
            } else {
                exact
            };
            assert!(ta.bound_below(&tb, &t, above + 1e-9).is_some_and(within));
            // Symmetric: b against a under the inverse transform.
            let back = tb.bound_below(&ta, &t.inverse(), f64::INFINITY).unwrap();
            assert!(within(back));
            signs[usize::from(exact > 0.0)] += 1;
        }
        // Overlapping and apart clouds both met.
        assert!(signs[0] > 0 && signs[1] > 0, "{signs:?}");
    }

    #[test]
    fn the_distance_bound_is_the_brute_force_minimum_and_prunes() {
        let p = cloud(900, 4, 0.2);
        let t = PointTree::new(p.clone(), 0.003).unwrap();
        // A ball of radius 0.05 at a few places: inside the cloud, touching it, far.
        for c in [
            Point3::new(0.0, 0.0, 0.0),
            Point3::new(0.15, 0.05, 0.02),
            Point3::new(0.6, -0.3, 0.4),
        ] {
            let sdf = |q: &Point3<f64>, _: f64| (q - c).norm() - 0.05;
            let exact = p
                .iter()
                .map(|q| sdf(q, f64::INFINITY))
                .fold(f64::INFINITY, f64::min)
                - 0.003;
            let got = t.min_distance_below(sdf, f64::INFINITY).unwrap();
            assert!((got - exact).abs() < 1e-12, "{got} {exact}");
            assert_eq!(t.min_distance_below(sdf, exact), None);
            assert!(t.min_distance_below(sdf, exact + 1e-9).is_some());
        }
    }

    #[test]
    fn the_lowest_point_is_the_brute_force_minimum() {
        let p = cloud(900, 3, 0.2);
        let t = PointTree::new(p.clone(), 0.004).unwrap();
        let pose = Transform::from_parts(
            Translation3::new(0.1, 0.0, 0.3),
            Rotation3::from_scaled_axis(Vector3::new(1.1, 0.4, -0.2)),
        );
        let exact = p.iter().map(|q| (pose * q).z).fold(f64::INFINITY, f64::min) - 0.004;
        assert!((t.lowest_below(&pose, f64::INFINITY).unwrap() - exact).abs() < 1e-12);
        assert_eq!(t.lowest_below(&pose, exact), None);
        assert!(PointTree::new(Vec::new(), 0.001).is_none());
    }
}
