//! Joint-space geometry of paths.

use deft_core::robot::Joints;

/// Euclidean distance in joint space.
#[inline]
pub fn distance(a: &Joints, b: &Joints) -> f64 {
    a.iter()
        .zip(b)
        .map(|(x, y)| (x - y) * (x - y))
        .sum::<f64>()
        .sqrt()
}

/// Joint-space arc length of a polyline.
pub fn path_length(path: &[Joints]) -> f64 {
    path.windows(2).map(|w| distance(&w[0], &w[1])).sum()
}
