//! The blended path: a polyline in joint space made C¹ by quadratic Bézier corner blends (see the
//! module documentation of [`super`] for the construction and how far it may leave the polyline).

use super::{SAME_POINT, TimingError, check_finite, norm, sub};
use crate::robot::{DOF, Joints};

/// One piece of a [`BlendedPath`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub(super) enum Shape {
    /// From `a` to `b`.
    Line { a: Joints, b: Joints },
    /// Quadratic Bézier with control points `p0`, `v` (the corner), `p2`; `|v − p0| = |p2 − v| = len/2`.
    Blend { p0: Joints, v: Joints, p2: Joints },
}

#[derive(Debug, Clone, Copy, PartialEq)]
pub(super) struct Piece {
    /// Path parameter at the start of the piece.
    pub u0: f64,
    /// Parameter length of the piece (> 0).
    pub len: f64,
    pub shape: Shape,
}

impl Piece {
    /// q, dq/du, d²q/du² at local parameter `w ∈ [0, len]`.
    #[inline]
    pub(super) fn eval(&self, w: f64) -> (Joints, Joints, Joints) {
        let q = self.position(w);
        let dq = self.velocity(w);
        match &self.shape {
            Shape::Line { .. } => (q, dq, [0.0; DOF]),
            Shape::Blend { p0, v, p2 } => {
                let r = 0.5 * self.len;
                (
                    q,
                    dq,
                    std::array::from_fn(|j| (p0[j] - v[j] + (p2[j] - v[j])) / (2.0 * r * r)),
                )
            }
        }
    }

    /// dq/du alone at local parameter `w`, as [`Piece::eval`] computes it.
    #[inline]
    pub(super) fn velocity(&self, w: f64) -> Joints {
        match &self.shape {
            Shape::Line { a, b } => std::array::from_fn(|j| (b[j] - a[j]) / self.len),
            Shape::Blend { p0, v, p2 } => {
                let r = 0.5 * self.len;
                let (m, l) = self.weights(w);
                std::array::from_fn(|j| (m * (v[j] - p0[j]) + l * (p2[j] - v[j])) / r)
            }
        }
    }

    /// `(1 − λ, λ)`, λ = w / len clamped to [0, 1].
    #[inline]
    fn weights(&self, w: f64) -> (f64, f64) {
        let lambda = (w / self.len).clamp(0.0, 1.0);
        (1.0 - lambda, lambda)
    }

    /// q alone at local parameter `w` ([`Piece::eval`]'s q: the jerk-limited averaging integrates
    /// positions only, at most of its evaluations).
    #[inline]
    pub(super) fn position(&self, w: f64) -> Joints {
        let (m, l) = self.weights(w);
        match &self.shape {
            Shape::Line { a, b } => std::array::from_fn(|j| a[j] + (b[j] - a[j]) * l),
            // Written around the corner so that a joint with p0 = v = p2 stays exactly there.
            Shape::Blend { p0, v, p2 } => {
                std::array::from_fn(|j| v[j] + m * m * (p0[j] - v[j]) + l * l * (p2[j] - v[j]))
            }
        }
    }

    /// Second derivative on this piece (constant on every piece).
    #[inline]
    pub(super) fn ddq(&self) -> Joints {
        self.eval(0.5 * self.len).2
    }
}

/// A C¹ path near a polyline: straight pieces and quadratic Bézier corner blends (see the module
/// documentation for the construction and how far it may leave the polyline).
#[derive(Debug, Clone, PartialEq)]
pub struct BlendedPath {
    pub(super) pieces: Vec<Piece>,
    pub(super) length: f64,
    pub(super) start: Joints,
    pub(super) end: Joints,
    max_deviation: f64,
}

impl BlendedPath {
    /// Blend the polyline through `vertices` (at least one); corner radii capped at `max_blend` rad
    /// (`f64::INFINITY`: as large as the segments allow; 0: no blending, velocity jumps at corners).
    pub fn new(vertices: &[Joints], max_blend: f64) -> Result<Self, TimingError> {
        if vertices.is_empty() {
            return Err(TimingError::TooFewWaypoints {
                input: 0,
                required: 1,
            });
        }
        if max_blend.is_nan() || max_blend < 0.0 {
            return Err(TimingError::BadBlend(max_blend));
        }
        check_finite(vertices)?;
        // Merge repeated vertices; keep the exact last vertex.
        let mut w: Vec<Joints> = Vec::with_capacity(vertices.len());
        for q in vertices {
            match w.last() {
                Some(prev) if norm(&sub(q, prev)) <= SAME_POINT => {}
                _ => w.push(*q),
            }
        }
        let last = vertices[vertices.len() - 1];
        if let Some(l) = w.last_mut() {
            *l = last;
        }
        let start = vertices[0];
        let m = w.len() - 1;
        if m == 0 {
            return Ok(BlendedPath {
                pieces: Vec::new(),
                length: 0.0,
                start,
                end: last,
                max_deviation: 0.0,
            });
        }
        let lens: Vec<f64> = (0..m).map(|i| norm(&sub(&w[i + 1], &w[i]))).collect();
        let dirs: Vec<Joints> = (0..m)
            .map(|i| {
                let d = sub(&w[i + 1], &w[i]);
                std::array::from_fn(|j| d[j] / lens[i])
            })
            .collect();
        let mut r = vec![0.0; m + 1];
        let mut max_deviation: f64 = 0.0;
        for i in 1..m {
            let turn = norm(&sub(&dirs[i], &dirs[i - 1]));
            if turn > 1e-12 {
                r[i] = (0.5 * lens[i - 1]).min(0.5 * lens[i]).min(max_blend);
                max_deviation = max_deviation.max(r[i] * turn / 4.0);
            }
        }
        let along =
            |p: &Joints, d: &Joints, s: f64| -> Joints { std::array::from_fn(|j| p[j] + d[j] * s) };
        let mut pieces = Vec::with_capacity(2 * m);
        let mut u = 0.0;
        for i in 0..m {
            let a = if r[i] > 0.0 {
                along(&w[i], &dirs[i], r[i])
            } else {
                w[i]
            };
            let b = if r[i + 1] > 0.0 {
                along(&w[i + 1], &dirs[i], -r[i + 1])
            } else {
                w[i + 1]
            };
            let line_len = lens[i] - r[i] - r[i + 1];
            if line_len > 1e-12 * lens[i].max(1.0) {
                pieces.push(Piece {
                    u0: u,
                    len: line_len,
                    shape: Shape::Line { a, b },
                });
                u += line_len;
            }
            if i + 1 < m && r[i + 1] > 0.0 {
                let len = 2.0 * r[i + 1];
                pieces.push(Piece {
                    u0: u,
                    len,
                    shape: Shape::Blend {
                        p0: b,
                        v: w[i + 1],
                        p2: along(&w[i + 1], &dirs[i + 1], r[i + 1]),
                    },
                });
                u += len;
            }
        }
        Ok(BlendedPath {
            pieces,
            length: u,
            start,
            end: last,
            max_deviation,
        })
    }

    /// Total parameter length (≥ the Euclidean arc length; equal when there are no corners).
    pub fn length(&self) -> f64 {
        self.length
    }

    /// Upper bound of the distance (Euclidean, rad) between the path and the polyline's vertices it
    /// cuts: max over corners of `r·|d_out − d_in|/4`.
    pub fn max_deviation(&self) -> f64 {
        self.max_deviation
    }

    /// Number of pieces (straight pieces and blends).
    pub fn piece_count(&self) -> usize {
        self.pieces.len()
    }

    /// Index of the piece containing `u`, searching forward from `hint` (monotone sampling is O(1)).
    #[inline]
    fn locate(&self, u: f64, hint: usize) -> usize {
        let n = self.pieces.len();
        let mut i = hint.min(n.saturating_sub(1));
        if self.pieces[i].u0 > u {
            i = self.pieces.partition_point(|p| p.u0 <= u).saturating_sub(1);
        }
        while i + 1 < n && self.pieces[i + 1].u0 <= u {
            i += 1;
        }
        i
    }

    /// q, dq/du and d²q/du² at `u` (clamped to [0, length]); `hint` is updated to the piece used.
    pub fn eval_with_hint(&self, u: f64, hint: &mut usize) -> (Joints, Joints, Joints) {
        match self.piece_at(u, hint) {
            Some((p, w)) => p.eval(w),
            None => (self.start, [0.0; DOF], [0.0; DOF]),
        }
    }

    /// The piece at `u` (clamped to [0, length]) and the local parameter on it; `None` for a path
    /// without pieces.
    #[inline]
    fn piece_at(&self, u: f64, hint: &mut usize) -> Option<(&Piece, f64)> {
        if self.pieces.is_empty() {
            return None;
        }
        let u = u.clamp(0.0, self.length);
        let i = self.locate(u, *hint);
        *hint = i;
        let p = &self.pieces[i];
        Some((p, u - p.u0))
    }

    /// q alone at `u`, as [`BlendedPath::eval_with_hint`] computes it.
    pub(super) fn position_with_hint(&self, u: f64, hint: &mut usize) -> Joints {
        self.piece_at(u, hint)
            .map_or(self.start, |(p, w)| p.position(w))
    }

    /// q, dq/du and d²q/du² at `u` (clamped to [0, length]).
    pub fn eval(&self, u: f64) -> (Joints, Joints, Joints) {
        let mut hint = 0;
        self.eval_with_hint(u, &mut hint)
    }

    /// The first vertex.
    pub fn start(&self) -> &Joints {
        &self.start
    }

    /// The last vertex.
    pub fn end(&self) -> &Joints {
        &self.end
    }
}
