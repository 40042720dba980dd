//! The shapes of a scene and their exact signed distance: three primitives and triangle meshes.
//!
//! The primitives are closed forms of a few lines each (the only query the checker needs is the
//! signed distance of a *point*); meshes are `parry3d-f64`'s (`mesh.rs`: BVH, exact projection).

use super::mesh::Mesh;
use super::size::{MAX_SIZE, ShapeError};
use nalgebra::{Point3, Vector3};
use std::sync::Arc;

/// A shape in its own frame: a box centred at the origin with full extents `size` along x, y, z; a
/// sphere at the origin; a cylinder centred at the origin with its axis along z; a triangle mesh
/// (checked when built, shared).
#[derive(Debug, Clone, PartialEq)]
pub enum Shape {
    Box { size: [f64; 3] },
    Sphere { radius: f64 },
    Cylinder { radius: f64, height: f64 },
    Mesh(Arc<Mesh>),
}

fn check_size(field: impl FnOnce() -> String, value: f64) -> Result<(), ShapeError> {
    if value.is_finite() && value > 0.0 && value < MAX_SIZE {
        Ok(())
    } else {
        Err(ShapeError::Size {
            field: field(),
            value,
            max: MAX_SIZE,
        })
    }
}

impl Shape {
    /// The shape's message name in the proto's `oneof shape` (`box`, `sphere`, `cylinder`).
    pub fn kind(&self) -> &'static str {
        match self {
            Shape::Box { .. } => "box",
            Shape::Sphere { .. } => "sphere",
            Shape::Cylinder { .. } => "cylinder",
            Shape::Mesh(_) => "mesh",
        }
    }

    /// Every size finite, > 0 and < [`MAX_SIZE`].
    pub fn check(&self) -> Result<(), ShapeError> {
        match *self {
            Shape::Box { size } => {
                for (i, &s) in size.iter().enumerate() {
                    check_size(|| format!("box.size[{i}]"), s)?;
                }
                Ok(())
            }
            Shape::Sphere { radius } => check_size(|| "sphere.radius".into(), radius),
            Shape::Cylinder { radius, height } => {
                check_size(|| "cylinder.radius".into(), radius)?;
                check_size(|| "cylinder.height".into(), height)
            }
            // Checked when built (`Mesh::new`).
            Shape::Mesh(_) => Ok(()),
        }
    }

    /// Exact signed Euclidean distance from `p` (in the shape's frame) to the shape's surface:
    /// positive outside, negative inside (minus the depth), 0 on the surface.
    #[inline]
    pub fn signed_distance(&self, p: &Point3<f64>) -> f64 {
        match self {
            Shape::Mesh(m) => m.signed_distance(p),
            &Shape::Box { size } => {
                let q = Vector3::new(
                    p.x.abs() - 0.5 * size[0],
                    p.y.abs() - 0.5 * size[1],
                    p.z.abs() - 0.5 * size[2],
                );
                let outside = Vector3::new(q.x.max(0.0), q.y.max(0.0), q.z.max(0.0)).norm();
                outside + q.x.max(q.y).max(q.z).min(0.0)
            }
            &Shape::Sphere { radius } => p.coords.norm() - radius,
            &Shape::Cylinder { radius, height } => {
                let dr = (p.x * p.x + p.y * p.y).sqrt() - radius;
                let dz = p.z.abs() - 0.5 * height;
                let outside = (dr.max(0.0).powi(2) + dz.max(0.0).powi(2)).sqrt();
                outside + dr.max(dz).min(0.0)
            }
        }
    }

    /// [`Shape::signed_distance`] where it is below `max`, otherwise a value ≥ `max` (exact for the
    /// primitives; a mesh's search is cut at `max`).
    #[inline]
    pub fn distance_below(&self, p: &Point3<f64>, max: f64) -> f64 {
        match self {
            Shape::Mesh(m) => m.distance_below(p, max),
            _ => self.signed_distance(p),
        }
    }

    /// A sphere enclosing the shape: centre (shape frame) and radius. The origin for the primitives;
    /// a mesh's bounding-box centre.
    pub fn bounding_sphere(&self) -> (Point3<f64>, f64) {
        match self {
            Shape::Mesh(m) => m.bounding_sphere(),
            _ => (Point3::origin(), self.bounding_radius()),
        }
    }

    /// A box enclosing the shape in its frame: centre and half extents (a mesh's bounding box).
    pub fn bounding_box(&self) -> (Point3<f64>, [f64; 3]) {
        match self {
            &Shape::Box { size } => (Point3::origin(), size.map(|s| 0.5 * s)),
            &Shape::Sphere { radius } => (Point3::origin(), [radius; 3]),
            &Shape::Cylinder { radius, height } => {
                (Point3::origin(), [radius, radius, 0.5 * height])
            }
            Shape::Mesh(m) => m.bounding_box(),
        }
    }

    /// Radius of the smallest origin-centred sphere enclosing the shape.
    pub fn bounding_radius(&self) -> f64 {
        match self {
            &Shape::Box { size } => 0.5 * Vector3::from(size).norm(),
            &Shape::Sphere { radius } => radius,
            &Shape::Cylinder { radius, height } => {
                (radius * radius + 0.25 * height * height).sqrt()
            }
            Shape::Mesh(m) => {
                let (c, r) = m.bounding_sphere();
                c.coords.norm() + r
            }
        }
    }

    /// Spheres (centre in the shape's frame, radius) whose union covers the shape: a sphere is
    /// itself; a box or cylinder is cut into a grid of equal cells of side ≤ `cell` (at most
    /// `max_per_axis` per axis), each cell that meets the shape covered by the sphere through its
    /// corners. The cover is conservative: it contains the shape and lies within one cell
    /// half-diagonal of it.
    /// A mesh is covered as its bounding box (conservative).
    pub fn cover(&self, cell: f64, max_per_axis: usize) -> Vec<(Point3<f64>, f64)> {
        let extents = match self {
            &Shape::Sphere { radius } => return vec![(Point3::origin(), radius)],
            &Shape::Box { size } => size,
            &Shape::Cylinder { radius, height } => [2.0 * radius, 2.0 * radius, height],
            Shape::Mesh(m) => {
                let (c, half) = m.bounding_box();
                // Degenerate extents (a flat mesh) get a thin box.
                let size = half.map(|h| (2.0 * h).max(1e-4));
                return Shape::Box { size }
                    .cover(cell, max_per_axis)
                    .into_iter()
                    .map(|(p, r)| (p + c.coords, r))
                    .collect();
            }
        };
        let n: [usize; 3] =
            extents.map(|e| ((e / cell).ceil() as usize).clamp(1, max_per_axis.max(1)));
        let step: [f64; 3] = std::array::from_fn(|a| extents[a] / n[a] as f64);
        let half_diag = 0.5 * Vector3::from(step).norm();
        let mut out = Vec::with_capacity(n[0] * n[1] * n[2]);
        for i in 0..n[0] {
            for j in 0..n[1] {
                for k in 0..n[2] {
                    let c = Point3::new(
                        -0.5 * extents[0] + (i as f64 + 0.5) * step[0],
                        -0.5 * extents[1] + (j as f64 + 0.5) * step[1],
                        -0.5 * extents[2] + (k as f64 + 0.5) * step[2],
                    );
                    let meets = match *self {
                        // A cell meets the disc when its xy rectangle comes within the radius.
                        Shape::Cylinder { radius, .. } => {
                            let dx = (c.x.abs() - 0.5 * step[0]).max(0.0);
                            let dy = (c.y.abs() - 0.5 * step[1]).max(0.0);
                            dx * dx + dy * dy <= radius * radius
                        }
                        _ => true,
                    };
                    if meets {
                        out.push((c, half_diag));
                    }
                }
            }
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{RngExt, SeedableRng};

    /// Distance from `p` to the axis-aligned rectangle at height `z` (in-plane half extents `h`) of a
    /// plane spanned by axes `(u, v)` with normal `w`.
    fn rect_distance(p: &Point3<f64>, axes: (usize, usize, usize), h: [f64; 2], w0: f64) -> f64 {
        let (u, v, w) = axes;
        let du = (p[u].abs() - h[0]).max(0.0);
        let dv = (p[v].abs() - h[1]).max(0.0);
        (du * du + dv * dv + (p[w] - w0).powi(2)).sqrt()
    }

    /// Brute-force reference: the distance to the nearest face (each face a closed form on its own),
    /// signed by containment.
    fn box_reference(size: [f64; 3], p: &Point3<f64>) -> f64 {
        let h = size.map(|s| 0.5 * s);
        let mut d = f64::INFINITY;
        for (u, v, w) in [(1, 2, 0), (0, 2, 1), (0, 1, 2)] {
            for sign in [-1.0, 1.0] {
                d = d.min(rect_distance(p, (u, v, w), [h[u], h[v]], sign * h[w]));
            }
        }
        let inside = (0..3).all(|a| p[a].abs() <= h[a]);
        if inside { -d } else { d }
    }

    fn cylinder_reference(radius: f64, height: f64, p: &Point3<f64>) -> f64 {
        let r = (p.x * p.x + p.y * p.y).sqrt();
        let hz = 0.5 * height;
        // Side: the nearest point on the lateral surface, z clamped to the side's span.
        let side = ((r - radius).powi(2) + (p.z.abs() - hz).max(0.0).powi(2)).sqrt();
        // Caps: discs at ±hz.
        let cap = |z0: f64| ((r - radius).max(0.0).powi(2) + (p.z - z0).powi(2)).sqrt();
        let d = side.min(cap(hz)).min(cap(-hz));
        if r <= radius && p.z.abs() <= hz {
            -d
        } else {
            d
        }
    }

    fn points(n: usize, span: f64, seed: u64) -> Vec<Point3<f64>> {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
        (0..n)
            .map(|_| {
                Point3::new(
                    rng.random_range(-span..span),
                    rng.random_range(-span..span),
                    rng.random_range(-span..span),
                )
            })
            .collect()
    }

    #[test]
    fn box_distance_matches_the_face_reference() {
        let size = [0.4, 0.2, 0.1];
        let s = Shape::Box { size };
        let (mut inside, mut outside) = (0, 0);
        for p in points(20_000, 0.4, 1) {
            let d = s.signed_distance(&p);
            assert!((d - box_reference(size, &p)).abs() < 1e-9, "{p:?}");
            inside += (d < 0.0) as usize;
            outside += (d > 0.0) as usize;
        }
        assert!(inside > 100 && outside > 100, "{inside} {outside}");
        // Named cases: centre, face, edge, corner, on the surface.
        let at = |x: f64, y: f64, z: f64| s.signed_distance(&Point3::new(x, y, z));
        assert!((at(0.0, 0.0, 0.0) + 0.05).abs() < 1e-12);
        assert!((at(0.0, 0.0, 0.3) - 0.25).abs() < 1e-12);
        assert!((at(0.3, 0.2, 0.0) - (0.1f64.hypot(0.1))).abs() < 1e-12);
        let corner: f64 = Vector3::new(0.1, 0.1, 0.1).norm();
        assert!((at(0.3, 0.2, 0.15) - corner).abs() < 1e-12);
        assert!(at(0.2, 0.0, 0.0).abs() < 1e-12);
        assert!((at(0.19, 0.0, 0.0) + 0.01).abs() < 1e-12);
    }

    #[test]
    fn cylinder_distance_matches_the_surface_reference() {
        let s = Shape::Cylinder {
            radius: 0.15,
            height: 0.5,
        };
        let (mut inside, mut outside) = (0, 0);
        for p in points(20_000, 0.4, 2) {
            let d = s.signed_distance(&p);
            assert!(
                (d - cylinder_reference(0.15, 0.5, &p)).abs() < 1e-9,
                "{p:?}"
            );
            inside += (d < 0.0) as usize;
            outside += (d > 0.0) as usize;
        }
        assert!(inside > 100 && outside > 100, "{inside} {outside}");
        let at = |x: f64, y: f64, z: f64| s.signed_distance(&Point3::new(x, y, z));
        // On the axis inside: nearer the side (0.15) than the caps (0.25).
        assert!((at(0.0, 0.0, 0.0) + 0.15).abs() < 1e-12);
        // Off the rim (the edge circle) diagonally.
        assert!((at(0.25, 0.0, 0.35) - 0.1f64.hypot(0.1)).abs() < 1e-12);
        assert!((at(0.0, 0.0, -0.3) - 0.05).abs() < 1e-12);
        assert!(at(0.0, 0.15, 0.1).abs() < 1e-12);
    }

    #[test]
    fn sphere_distance_is_exact_and_bounding_spheres_bound_every_shape() {
        let shapes = [
            Shape::Sphere { radius: 0.2 },
            Shape::Box {
                size: [0.3, 0.1, 0.2],
            },
            Shape::Cylinder {
                radius: 0.1,
                height: 0.3,
            },
        ];
        let s = Shape::Sphere { radius: 0.2 };
        for p in points(2000, 0.5, 3) {
            let exact = p.coords.norm() - 0.2;
            assert!((s.signed_distance(&p) - exact).abs() < 1e-15);
        }
        for shape in shapes {
            let r = shape.bounding_radius();
            for p in points(2000, 0.5, 4) {
                let d = shape.signed_distance(&p);
                // The bounding sphere is a lower bound of the signed distance everywhere.
                assert!(d >= p.coords.norm() - r - 1e-12, "{shape:?} {p:?}");
            }
        }
    }

    #[test]
    fn covers_contain_the_shape_and_stay_close() {
        let shapes = [
            Shape::Box {
                size: [0.3, 0.1, 0.05],
            },
            Shape::Cylinder {
                radius: 0.04,
                height: 0.2,
            },
            Shape::Sphere { radius: 0.03 },
        ];
        for shape in shapes {
            let cover = shape.cover(0.02, 16);
            assert!(!cover.is_empty());
            let slack = cover.iter().map(|c| c.1).fold(0.0, f64::max);
            for p in points(5000, 0.2, 5) {
                let d = shape.signed_distance(&p);
                let covered = cover.iter().any(|(c, r)| (p - c).norm() <= *r);
                if d <= 0.0 {
                    assert!(covered, "{shape:?} {p:?}");
                }
                if covered {
                    assert!(d <= 2.0 * slack + 1e-12, "{shape:?} {p:?} {d}");
                }
            }
        }
        // The per-axis cap bounds the count.
        let big = Shape::Box {
            size: [5.0, 5.0, 5.0],
        };
        assert_eq!(big.cover(0.01, 4).len(), 64);
    }

    #[test]
    fn sizes_are_checked_with_the_field_and_number() {
        assert!(Shape::Box { size: [1.0; 3] }.check().is_ok());
        let e = Shape::Box {
            size: [1.0, -0.5, 1.0],
        }
        .check()
        .unwrap_err();
        assert_eq!(e.field(), "box.size[1]");
        assert!(e.to_string().contains("-0.5"), "{e}");
        let e = Shape::Cylinder {
            radius: 0.1,
            height: 10.0,
        }
        .check()
        .unwrap_err();
        assert_eq!(e.field(), "cylinder.height");
        let e = Shape::Sphere { radius: f64::NAN }.check().unwrap_err();
        assert_eq!(e.field(), "sphere.radius");
    }
}
