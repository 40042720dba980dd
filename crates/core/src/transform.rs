//! The rigid transform every frame of the crate is expressed with: link poses, poses, scene objects.

use nalgebra::IsometryMatrix3;

/// A rigid transform (rotation matrix + translation); the rotation-matrix form composes faster than
/// quaternions, which matters for FK in the collision checker.
pub type Transform = IsometryMatrix3<f64>;
