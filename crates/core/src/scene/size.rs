//! The sizes a shape accepts ([`MAX_SIZE`]) and the error refusing the others ([`ShapeError`]), for
//! the primitives and the meshes alike.

/// Largest accepted size (a box's full extent, a radius, a cylinder's height), m.
pub const MAX_SIZE: f64 = 10.0;

/// A size that is not finite, not positive or not below [`MAX_SIZE`]; `field` is relative to the
/// shape's message (`box.size[1]`, `sphere.radius`, `cylinder.height`).
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ShapeError {
    #[error("{field} is {value} m: a size must be finite, > 0 and < {max} m")]
    Size { field: String, value: f64, max: f64 },
    #[error("{field} has {len} values, expected 3 (full extents x, y, z in metres)")]
    SizeLen { field: String, len: usize },
    /// A mesh refused (`mesh.triangles`: too many, an index out of range; `mesh.vertices[3]`: not
    /// finite), the numbers in `reason`.
    #[error("{field}: {reason}")]
    Mesh { field: String, reason: String },
}

impl ShapeError {
    /// The field the error is about, relative to the shape's owner.
    pub fn field(&self) -> &str {
        match self {
            ShapeError::Size { field, .. }
            | ShapeError::SizeLen { field, .. }
            | ShapeError::Mesh { field, .. } => field,
        }
    }
}
