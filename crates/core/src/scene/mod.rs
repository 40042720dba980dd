//! Collision scenes: the objects of a robot cell (boxes, spheres, cylinders at poses in the robot base
//! frame, with a padding added to every object) and the objects the robot holds (attached to the TCP).
//!
//! A [`Scene`] is checked once when built ([`Scene::new`]): at most [`MAX_OBJECTS`] objects, ids
//! non-empty and unique, every size finite, > 0 and < [`MAX_SIZE`] m, the padding finite, ≥ 0 and ≤
//! [`MAX_PADDING`]; the poses are already checked [`Pose`]s. Each error names the field relative to
//! the scene (`objects[3].box.size[1]`) and carries the numbers; the service prefixes its own path.
//! The JSON shape (`json.rs`, the `--scene` file) is the proto's. [`SceneStore`] (`store.rs`) holds
//! named, versioned scenes (the service's PutScene/GetScene), optionally persisted in a directory.
//!
//! Distances: [`Scene::sphere_distance`] is the exact signed distance of a sphere (centre, radius) to an
//! object (negative: penetration), padding included, [`Scene::local_distance`] of a point in the
//! object's frame (what the real-surface narrow phase asks), their `_below` forms the same
//! with a search cut at a bound (a mesh's BVH); [`Scene::bound`] the cheap first pass (the object's
//! bounding sphere), a lower bound of every exact distance to that object. The robot-side
//! queries (which link spheres, attached objects moving with the TCP) are the
//! [`CollisionWorld`](deft_core::robot::CollisionWorld)'s.

mod json;
mod mesh;
mod shape;
mod size;
mod store;

pub use json::{
    AttachedObjectJson, BoxJson, CollisionObjectJson, CylinderJson, MeshJson, SceneFileError,
    SceneJson, ShapeFields, SphereJson,
};
pub use mesh::{MAX_TRIANGLES, MAX_VERTICES, Mesh, MeshFileError, read_mesh_file};
pub use shape::Shape;
pub use size::{MAX_SIZE, ShapeError};
pub use store::{MAX_STORED, SceneStore, StoreError, StoredScene, check_id};

use crate::pose::{Pose, PoseError};
use crate::transform::Transform;
use nalgebra::Point3;
use std::collections::HashMap;

/// Most objects in one scene.
pub const MAX_OBJECTS: usize = 256;
/// Most objects attached to the TCP at once.
pub const MAX_ATTACHED: usize = 4;
/// Largest accepted padding, m.
pub const MAX_PADDING: f64 = 1.0;
/// Longest accepted object id, bytes.
pub const MAX_ID_BYTES: usize = 128;
/// Cell side of an attached object's sphere cover, m (see [`Shape::cover`]).
pub const ATTACHED_CELL: f64 = 0.02;
/// Most cover cells per axis of an attached object (so at most 4³ = 64 spheres).
pub const ATTACHED_CELLS_PER_AXIS: usize = 4;

/// An object of the scene: an id, its pose (`world_from_object`, robot base frame) and its shape.
#[derive(Debug, Clone, PartialEq)]
pub struct CollisionObject {
    pub id: String,
    pub pose: Pose,
    pub shape: Shape,
}

/// An object the robot holds: it moves with the TCP (`tcp_from_object` = `pose_in_tcp`) and is checked
/// against the scene and the arm's links (not those rigid with the TCP: the hand, the fingers, link 7).
#[derive(Debug, Clone, PartialEq)]
pub struct AttachedObject {
    pub id: String,
    pub pose_in_tcp: Pose,
    pub shape: Shape,
}

/// Why a scene or an attached object was refused. [`SceneError::field`] is the path of the field
/// (relative to the scene, or to the problem for `attached[i]`).
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum SceneError {
    #[error("{field}: {count} objects, at most {max} are accepted")]
    TooMany {
        field: &'static str,
        count: usize,
        max: usize,
    },
    #[error("{field}: an id must be 1 to {max} bytes, got {len}")]
    IdLength {
        field: String,
        len: usize,
        max: usize,
    },
    #[error("{field}: id `{id}` is already used by {first}")]
    DuplicateId {
        field: String,
        id: String,
        first: String,
    },
    #[error("{field}.{source}")]
    Pose { field: String, source: PoseError },
    #[error("{field}: required")]
    Missing { field: String },
    #[error("{field}: {reason}")]
    Shape { field: String, reason: String },
    #[error("{field}.{source}")]
    Size { field: String, source: ShapeError },
    #[error("padding is {value} m: it must be finite, ≥ 0 and ≤ {max} m")]
    Padding { value: f64, max: f64 },
}

impl SceneError {
    /// The path of the field the error is about.
    pub fn field(&self) -> String {
        match self {
            SceneError::TooMany { field, .. } => (*field).to_string(),
            SceneError::IdLength { field, .. }
            | SceneError::DuplicateId { field, .. }
            | SceneError::Missing { field }
            | SceneError::Shape { field, .. } => field.clone(),
            SceneError::Pose { field, source } => format!("{field}.{}", source.field()),
            SceneError::Size { field, source } => format!("{field}.{}", source.field()),
            SceneError::Padding { .. } => "padding".into(),
        }
    }

    /// The error with `prefix.` put before its field path (`problem.scene` → `problem.scene.objects[3]…`).
    pub fn message_with_prefix(&self, prefix: &str) -> (String, String) {
        (format!("{prefix}.{}", self.field()), self.to_string())
    }
}

/// Checks one object's id and shape; `field` is its path (`objects[3]`).
fn check_object(field: &str, id: &str, shape: &Shape) -> Result<(), SceneError> {
    if id.is_empty() || id.len() > MAX_ID_BYTES {
        return Err(SceneError::IdLength {
            field: format!("{field}.id"),
            len: id.len(),
            max: MAX_ID_BYTES,
        });
    }
    shape.check().map_err(|source| SceneError::Size {
        field: field.to_string(),
        source,
    })
}

/// Ids unique: the first repeat names both places.
fn check_unique<'a>(prefix: &str, ids: impl Iterator<Item = &'a str>) -> Result<(), SceneError> {
    let mut seen: HashMap<&str, usize> = HashMap::new();
    for (i, id) in ids.enumerate() {
        if let Some(first) = seen.insert(id, i) {
            return Err(SceneError::DuplicateId {
                field: format!("{prefix}[{i}].id"),
                id: id.to_string(),
                first: format!("{prefix}[{first}]"),
            });
        }
    }
    Ok(())
}

/// [`Scene::near`]'s objects, ascending.
#[derive(Debug, Clone)]
pub struct Near {
    words: [u64; MAX_OBJECTS.div_ceil(64)],
    word: usize,
}

impl Iterator for Near {
    type Item = usize;

    #[inline]
    fn next(&mut self) -> Option<usize> {
        while self.word < self.words.len() {
            let m = self.words[self.word];
            if m != 0 {
                self.words[self.word] = m & (m - 1);
                return Some(64 * self.word + m.trailing_zeros() as usize);
            }
            self.word += 1;
        }
        None
    }
}

/// An object placed in the world, with what the distance queries need precomputed.
#[derive(Debug, Clone, PartialEq)]
struct Placed {
    object_from_world: Transform,
    /// Bounding-sphere centre in the world and radius, padding included.
    center: Point3<f64>,
    bound_radius: f64,
}

/// A checked scene: its objects and the padding added to each.
#[derive(Debug, Clone, PartialEq)]
pub struct Scene {
    objects: Vec<CollisionObject>,
    padding: f64,
    placed: Vec<Placed>,
    /// The bounding spheres again, structure of arrays (centre x, y, z, radius): [`Scene::near`]'s pass.
    bounds: [Vec<f64>; 4],
}

impl Default for Scene {
    fn default() -> Self {
        Scene {
            objects: Vec::new(),
            padding: 0.0,
            placed: Vec::new(),
            bounds: Default::default(),
        }
    }
}

impl Scene {
    /// Checks the objects and the padding (see the module documentation).
    pub fn new(objects: Vec<CollisionObject>, padding: f64) -> Result<Scene, SceneError> {
        if objects.len() > MAX_OBJECTS {
            return Err(SceneError::TooMany {
                field: "objects",
                count: objects.len(),
                max: MAX_OBJECTS,
            });
        }
        if !(padding.is_finite() && (0.0..=MAX_PADDING).contains(&padding)) {
            return Err(SceneError::Padding {
                value: padding,
                max: MAX_PADDING,
            });
        }
        for (i, o) in objects.iter().enumerate() {
            check_object(&format!("objects[{i}]"), &o.id, &o.shape)?;
        }
        check_unique("objects", objects.iter().map(|o| o.id.as_str()))?;
        let placed = objects
            .iter()
            .map(|o| {
                let world_from_object = o.pose.transform();
                let (center, radius) = o.shape.bounding_sphere();
                Placed {
                    object_from_world: world_from_object.inverse(),
                    center: world_from_object * center,
                    bound_radius: radius + padding,
                }
            })
            .collect::<Vec<Placed>>();
        let bounds = [
            placed.iter().map(|p| p.center.x).collect(),
            placed.iter().map(|p| p.center.y).collect(),
            placed.iter().map(|p| p.center.z).collect(),
            placed.iter().map(|p| p.bound_radius).collect(),
        ];
        Ok(Scene {
            objects,
            padding,
            placed,
            bounds,
        })
    }

    pub fn objects(&self) -> &[CollisionObject] {
        &self.objects
    }

    pub fn padding(&self) -> f64 {
        self.padding
    }

    pub fn len(&self) -> usize {
        self.objects.len()
    }

    pub fn is_empty(&self) -> bool {
        self.objects.is_empty()
    }

    /// This scene with `more`'s objects after its own (a stored scene plus a request's inline
    /// objects), under the larger of the two paddings; checked like [`Scene::new`].
    pub fn extended(&self, more: &Scene) -> Result<Scene, SceneError> {
        let mut objects = self.objects.clone();
        objects.extend(more.objects.iter().cloned());
        Scene::new(objects, self.padding.max(more.padding))
    }

    /// The objects whose [`Scene::bound`] to the sphere (`center`, `radius`) may lie below `below`, in
    /// ascending order: every object for which `bound(i, center, radius) < below`, and perhaps a few
    /// more (squared distances against a threshold widened far beyond their rounding, so none is ever
    /// dropped; a caller keeps its own `bound` test). One pass without square roots over the
    /// bounding spheres, 64 objects a step (hand-written: the structure of arrays is what lets the
    /// compiler vectorize the pass; a broad-phase crate would build a tree for a few dozen objects).
    pub fn near(&self, center: &Point3<f64>, radius: f64, below: f64) -> Near {
        let [xs, ys, zs, rs] = &self.bounds;
        let n = xs.len();
        let mut words = [0u64; MAX_OBJECTS.div_ceil(64)];
        for (w, word) in words.iter_mut().enumerate().take(n.div_ceil(64)) {
            let lo = 64 * w;
            let hi = (lo + 64).min(n);
            let mut m = 0u64;
            for (k, i) in (lo..hi).enumerate() {
                let (dx, dy, dz) = (center.x - xs[i], center.y - ys[i], center.z - zs[i]);
                let d2 = dx * dx + dy * dy + dz * dz;
                let s = below + radius + rs[i];
                let s = s + 1e-9 * (1.0 + s.abs());
                let keep = !(s > 0.0 && d2 > s * s);
                m |= (keep as u64) << k;
            }
            *word = m;
        }
        Near { words, word: 0 }
    }

    /// A lower bound of [`Scene::sphere_distance`] for object `i` and every sphere inside the sphere
    /// (`center`, `radius`): the distance between it and the object's bounding sphere.
    #[inline]
    pub fn bound(&self, i: usize, center: &Point3<f64>, radius: f64) -> f64 {
        let p = &self.placed[i];
        (center - p.center).norm() - radius - p.bound_radius
    }

    /// `object_from_world` of object `i` (the inverse of its pose, precomputed).
    #[inline]
    pub fn object_from_world(&self, i: usize) -> &Transform {
        &self.placed[i].object_from_world
    }

    /// Exact signed distance of the point `p` (in object `i`'s frame) to object `i`, padding
    /// included (negative inside; see [`Shape::signed_distance`]). 1-Lipschitz in `p`.
    #[inline]
    pub fn local_distance(&self, i: usize, p: &Point3<f64>) -> f64 {
        self.objects[i].shape.signed_distance(p) - self.padding
    }

    /// [`Scene::local_distance`] where it is below `max`, otherwise a value ≥ `max` (see
    /// [`Shape::distance_below`]).
    #[inline]
    pub fn local_distance_below(&self, i: usize, p: &Point3<f64>, max: f64) -> f64 {
        self.objects[i].shape.distance_below(p, max + self.padding) - self.padding
    }

    /// [`Scene::sphere_distance`] where it is below `max`, otherwise a value ≥ `max`.
    #[inline]
    pub fn sphere_distance_below(
        &self,
        i: usize,
        center: &Point3<f64>,
        radius: f64,
        max: f64,
    ) -> f64 {
        let p = self.placed[i].object_from_world * center;
        self.local_distance_below(i, &p, max + radius) - radius
    }

    /// Exact signed distance between the sphere (`center` in the world, `radius`) and object `i`,
    /// padding included: negative when they overlap (minus the penetration depth).
    #[inline]
    pub fn sphere_distance(&self, i: usize, center: &Point3<f64>, radius: f64) -> f64 {
        let p = self.placed[i].object_from_world * center;
        self.objects[i].shape.signed_distance(&p) - radius - self.padding
    }
}

/// An attached object, checked, with its sphere cover in the TCP frame.
#[derive(Debug, Clone, PartialEq)]
pub struct Attached {
    object: AttachedObject,
    /// Cover spheres: centre in the TCP frame, radius.
    spheres: Vec<(Point3<f64>, f64)>,
    /// A sphere (TCP frame) enclosing the cover.
    bounding: (Point3<f64>, f64),
}

impl Attached {
    /// Checks the attached objects (at most [`MAX_ATTACHED`], ids unique, sizes as a scene's) and
    /// covers each with spheres ([`Shape::cover`] at [`ATTACHED_CELL`]); fields are `attached[i]…`.
    pub fn new_all(objects: Vec<AttachedObject>) -> Result<Vec<Attached>, SceneError> {
        if objects.len() > MAX_ATTACHED {
            return Err(SceneError::TooMany {
                field: "attached",
                count: objects.len(),
                max: MAX_ATTACHED,
            });
        }
        for (i, o) in objects.iter().enumerate() {
            check_object(&format!("attached[{i}]"), &o.id, &o.shape)?;
        }
        check_unique("attached", objects.iter().map(|o| o.id.as_str()))?;
        Ok(objects
            .into_iter()
            .map(|object| {
                let tcp_from_object = object.pose_in_tcp.transform();
                let spheres: Vec<_> = object
                    .shape
                    .cover(ATTACHED_CELL, ATTACHED_CELLS_PER_AXIS)
                    .into_iter()
                    .map(|(c, r)| (tcp_from_object * c, r))
                    .collect();
                let center = Point3::from(tcp_from_object.translation.vector);
                let radius = spheres
                    .iter()
                    .map(|(c, r)| (c - center).norm() + r)
                    .fold(0.0, f64::max);
                Attached {
                    object,
                    spheres,
                    bounding: (center, radius),
                }
            })
            .collect())
    }

    pub fn object(&self) -> &AttachedObject {
        &self.object
    }

    /// The cover spheres: centre in the TCP frame, radius.
    pub fn spheres(&self) -> &[(Point3<f64>, f64)] {
        &self.spheres
    }

    /// A sphere enclosing the cover: centre in the TCP frame, radius.
    pub fn bounding(&self) -> (Point3<f64>, f64) {
        self.bounding
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{Rotation3, Translation3, UnitQuaternion, Vector3};

    fn object(id: &str, pose: Pose, shape: Shape) -> CollisionObject {
        CollisionObject {
            id: id.into(),
            pose,
            shape,
        }
    }

    #[test]
    fn rotated_objects_measure_in_their_own_frame() {
        let r = Rotation3::from_euler_angles(0.4, -0.3, 1.1);
        let t = Transform::from_parts(Translation3::new(0.5, -0.2, 0.3), r);
        let pose = Pose::from_transform(&t);
        let shapes = [
            Shape::Box {
                size: [0.3, 0.2, 0.1],
            },
            Shape::Sphere { radius: 0.1 },
            Shape::Cylinder {
                radius: 0.05,
                height: 0.4,
            },
        ];
        for shape in shapes {
            let s = Scene::new(vec![object("a", pose, shape.clone())], 0.01).unwrap();
            for k in 0..200 {
                let x = k as f64 / 200.0;
                let p_in_object = Point3::new(0.4 * x - 0.2, 0.3 * (1.0 - x) - 0.1, 0.25 - 0.5 * x);
                let p_in_world = t * p_in_object;
                let want = shape.signed_distance(&p_in_object) - 0.02 - 0.01;
                let got = s.sphere_distance(0, &p_in_world, 0.02);
                assert!((got - want).abs() < 1e-9, "{shape:?} {k}");
                assert!(s.bound(0, &p_in_world, 0.02) <= got + 1e-12);
            }
        }
        // The quaternion route agrees with the matrix: a 90° yaw swaps a box's x and y extents.
        let q = UnitQuaternion::from_axis_angle(&Vector3::z_axis(), std::f64::consts::FRAC_PI_2);
        let yawed = Pose::new([0.0; 3], [q.i, q.j, q.k, q.w]).unwrap();
        let s = Scene::new(
            vec![object(
                "b",
                yawed,
                Shape::Box {
                    size: [0.4, 0.2, 0.2],
                },
            )],
            0.0,
        )
        .unwrap();
        assert!((s.sphere_distance(0, &Point3::new(0.0, 0.3, 0.0), 0.0) - 0.1).abs() < 1e-12);
        assert!((s.sphere_distance(0, &Point3::new(0.3, 0.0, 0.0), 0.0) - 0.2).abs() < 1e-12);
    }

    #[test]
    fn limits_name_the_field_and_carry_the_numbers() {
        let sphere = Shape::Sphere { radius: 0.1 };
        let many: Vec<_> = (0..=MAX_OBJECTS)
            .map(|i| object(&format!("o{i}"), Pose::IDENTITY, sphere.clone()))
            .collect();
        let e = Scene::new(many, 0.0).unwrap_err();
        assert_eq!(
            e,
            SceneError::TooMany {
                field: "objects",
                count: 257,
                max: 256
            }
        );
        let objs = vec![
            object("a", Pose::IDENTITY, sphere.clone()),
            object("b", Pose::IDENTITY, sphere.clone()),
            object("a", Pose::IDENTITY, sphere.clone()),
        ];
        let e = Scene::new(objs, 0.0).unwrap_err();
        assert_eq!(e.field(), "objects[2].id");
        assert!(e.to_string().contains("objects[0]"), "{e}");
        let bad = Shape::Box {
            size: [0.1, 0.0, 0.1],
        };
        let objs = vec![
            object("a", Pose::IDENTITY, sphere.clone()),
            object("b", Pose::IDENTITY, bad),
        ];
        assert_eq!(
            Scene::new(objs, 0.0).unwrap_err().field(),
            "objects[1].box.size[1]"
        );
        let e = Scene::new(vec![], -0.1).unwrap_err();
        assert_eq!(e.field(), "padding");
        assert!(Scene::new(vec![], f64::NAN).is_err());
        let e = Scene::new(vec![object("", Pose::IDENTITY, sphere.clone())], 0.0).unwrap_err();
        assert_eq!(e.field(), "objects[0].id");
        assert_eq!(
            e.message_with_prefix("problem.scene").0,
            "problem.scene.objects[0].id"
        );
        let att = |id: &str| AttachedObject {
            id: id.into(),
            pose_in_tcp: Pose::IDENTITY,
            shape: sphere.clone(),
        };
        let e = Attached::new_all(vec![att("x"), att("x")]).unwrap_err();
        assert_eq!(e.field(), "attached[1].id");
        let e = Attached::new_all((0..5).map(|i| att(&i.to_string())).collect()).unwrap_err();
        assert_eq!(e.field(), "attached");
    }

    #[test]
    fn attached_covers_move_into_the_tcp_frame() {
        let pose_in_tcp = Pose::new([0.0, 0.0, 0.1], [0.0, 0.0, 0.0, 1.0]).unwrap();
        let a = Attached::new_all(vec![AttachedObject {
            id: "part".into(),
            pose_in_tcp,
            shape: Shape::Box {
                size: [0.04, 0.04, 0.08],
            },
        }])
        .unwrap();
        let a = &a[0];
        assert_eq!(a.spheres().len(), 2 * 2 * 4);
        let (c, r) = a.bounding();
        assert!((c.z - 0.1).abs() < 1e-15);
        for (s, sr) in a.spheres() {
            assert!((s - c).norm() + sr <= r + 1e-12);
            assert!((s.z - 0.1).abs() <= 0.04);
        }
    }
}
