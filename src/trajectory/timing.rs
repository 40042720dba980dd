//! Trajectory timing: minimum jerk (rest to rest, and along a multi-waypoint path), time-optimal
//! retiming under per-joint velocity and acceleration limits, uniform time scaling, and the projection
//! of joints with a one-sided velocity range onto monotone motion.
//!
//! # The blended path
//!
//! [`min_jerk_path`] and [`retime_time_optimal`] take a polyline in joint space (RRT waypoints, a
//! diffusion sample's positions) and first turn it into a C¹ path, [`BlendedPath`]: straight pieces
//! joined at every corner by a quadratic Bézier blend whose control points are the corner vertex and the
//! two points at distance `r` from it along the adjacent segments, with
//! `r = min(½·|segment before|, ½·|segment after|, max_blend)` (Euclidean joint-space lengths).
//! Parametrized by `u` with `|dq/du| = 1` on straight pieces and `u` advancing `2r` over a blend, the
//! tangent `dq/du` is continuous, so a continuous `u̇(t)` gives a continuous joint velocity. (A plain
//! arc-length timing of the polyline has velocity jumps at the corners, which the validator's
//! acceleration check sees as spikes that grow with the sampling rate.)
//!
//! How far the timed path may leave the polyline:
//!
//! - it passes through the first and the last waypoint exactly, and through every interior waypoint whose
//!   two segments are collinear;
//! - a corner is cut: the blend stays inside the triangle (segment point, vertex, segment point), so
//!   every joint stays between the values of the neighbouring waypoints (ξ's box ranges stay respected,
//!   a locked joint stays exactly at its angle, a monotone joint stays monotone), and its distance from
//!   the vertex is at most `r·|d_out − d_in|/4 = (r/2)·sin(θ/2) ≤ r/2`, θ the turning angle;
//!   [`BlendedPath::max_deviation`] gives the bound of a path.
//!
//! A path that was collision-checked as a polyline is therefore *not* certified by that check: the
//! caller re-validates the timed trajectory (the validator checks interpolated configurations), and can
//! shrink the cut with `max_blend` ([`min_jerk_path_with`], [`RetimeOptions::max_blend`]).
//!
//! # Time-optimal retiming
//!
//! [`retime_time_optimal`] is a phase-plane method on a fine grid of the path parameter (TOPP-RA's
//! reachability idea with the per-node constraints written out in closed form): with `x = u̇²` and
//! `a = ü`, joint j's velocity is `q'_j(u)·√x` and its acceleration `q'_j(u)·a + q''_j(u)·x`. A
//! backward pass from rest at the goal computes, per node, the largest `x` from which the rest of the
//! path can still be braked; a forward pass from rest at the start accelerates as hard as the limits
//! allow without leaving that set. The result is bang–bang in acceleration with velocity plateaus at the
//! limit of the slowest joint, so a slowed joint moves near its limit most of the way (peak ≈ 1× mean
//! speed), where a minimum-jerk profile peaks at 1.875× its mean.

use super::{Trajectory, TrajectoryError};
use crate::embodiment::Embodiment;
use crate::robot::{DOF, Joints};

/// Peak speed of a rest-to-rest minimum-jerk profile divided by its mean speed (at τ = ½: 30/16).
pub const MIN_JERK_PEAK_RATIO: f64 = 1.875;

/// Vertices closer than this (Euclidean, rad) are merged.
const SAME_POINT: f64 = 1e-12;
/// `|dq_j/du|` below this counts as "joint j does not move here".
const DQ_ZERO: f64 = 1e-12;
/// Duration of the trajectory returned for a path of zero length (start = goal), seconds.
pub const STATIONARY_DURATION: f64 = 0.1;
/// Samples of the unit-time minimum-jerk profile used to find its peak velocity and acceleration.
const MIN_JERK_PEAK_SAMPLES: usize = 4096;
/// Margin on [`min_jerk_min_duration`] for the sampled peak (relative).
const MIN_JERK_PEAK_MARGIN: f64 = 1e-3;

/// Why a timing could not be computed. Every variant carries the numbers.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum TimingError {
    #[error("duration {0} s must be a positive finite number")]
    BadDuration(f64),
    #[error("n_points = {input}: at least {required} samples are needed")]
    TooFewSamples { input: usize, required: usize },
    #[error("the path has {input} waypoints, at least {required} are needed")]
    TooFewWaypoints { input: usize, required: usize },
    #[error("path[{index}][{joint}] is {value}, not a finite number")]
    NotFinite {
        index: usize,
        joint: usize,
        value: f64,
    },
    #[error("joint {joint}: {field} = {value} is not a valid limit ({reason})")]
    BadLimit {
        joint: usize,
        field: &'static str,
        value: f64,
        reason: &'static str,
    },
    #[error(
        "joint {joint} moves {delta} rad from waypoint {index} to the next, but its velocity range \
         [{qd_min}, {qd_max}] forbids that direction (project the path with project_one_sided first)"
    )]
    WrongDirection {
        joint: usize,
        index: usize,
        delta: f64,
        qd_min: f64,
        qd_max: f64,
    },
    #[error(
        "the time-optimal duration {required:.4} s exceeds max_duration {max_duration} s \
         (slowest joint {joint}: it alone needs at least {joint_alone:.4} s)"
    )]
    ExceedsMaxDuration {
        required: f64,
        max_duration: f64,
        joint: usize,
        joint_alone: f64,
    },
    #[error("the path cannot be traversed: path velocity stays 0 around u = {u} (of {length})")]
    Stuck { u: f64, length: f64 },
    #[error("scale factor {0} must be a positive finite number")]
    BadFactor(f64),
    #[error("max_blend {0} must be a non-negative number")]
    BadBlend(f64),
    #[error(transparent)]
    Trajectory(#[from] TrajectoryError),
}

#[inline]
fn sub(a: &Joints, b: &Joints) -> Joints {
    std::array::from_fn(|j| a[j] - b[j])
}

#[inline]
fn norm(a: &Joints) -> f64 {
    a.iter().map(|x| x * x).sum::<f64>().sqrt()
}

fn check_duration(duration: f64) -> Result<(), TimingError> {
    if duration.is_finite() && duration > 0.0 {
        Ok(())
    } else {
        Err(TimingError::BadDuration(duration))
    }
}

fn check_samples(n_points: usize) -> Result<(), TimingError> {
    if n_points < 2 {
        Err(TimingError::TooFewSamples {
            input: n_points,
            required: 2,
        })
    } else {
        Ok(())
    }
}

fn check_finite(path: &[Joints]) -> Result<(), TimingError> {
    for (index, q) in path.iter().enumerate() {
        if let Some((joint, &value)) = q.iter().enumerate().find(|(_, x)| !x.is_finite()) {
            return Err(TimingError::NotFinite {
                index,
                joint,
                value,
            });
        }
    }
    Ok(())
}

/// Uniform sample times `0, T/(n−1), …, T`, the last exactly `T`.
fn uniform_times(duration: f64, n: usize) -> Vec<f64> {
    let mut t: Vec<f64> = (0..n)
        .map(|k| duration * k as f64 / (n - 1) as f64)
        .collect();
    t[n - 1] = duration;
    t
}

/// The quintic minimum-jerk profile s(τ), s'(τ), s''(τ) on τ ∈ [0, 1] (s from 0 to 1, rest to rest).
#[inline]
fn min_jerk_profile(tau: f64) -> (f64, f64, f64) {
    let t2 = tau * tau;
    let t3 = t2 * tau;
    let s = t3 * (10.0 - 15.0 * tau + 6.0 * t2);
    let ds = 30.0 * t2 * (1.0 - 2.0 * tau + t2);
    let dds = 60.0 * tau * (1.0 - 3.0 * tau + 2.0 * t2);
    (s, ds, dds)
}

/// Rest-to-rest minimum-jerk (quintic) motion from `start` to `goal` in `duration` seconds, sampled at
/// `n_points` uniform times, with analytic velocities and accelerations (zero at both ends). The peak
/// speed is [`MIN_JERK_PEAK_RATIO`] × the mean speed `|goal − start| / duration`, at mid-time.
pub fn min_jerk_rest_to_rest(
    start: &Joints,
    goal: &Joints,
    duration: f64,
    n_points: usize,
) -> Result<Trajectory, TimingError> {
    check_duration(duration)?;
    check_samples(n_points)?;
    check_finite(&[*start, *goal])?;
    let delta = sub(goal, start);
    let times = uniform_times(duration, n_points);
    let mut pos = Vec::with_capacity(n_points);
    let mut vel = Vec::with_capacity(n_points);
    let mut acc = Vec::with_capacity(n_points);
    for &t in &times {
        let (s, ds, dds) = min_jerk_profile(t / duration);
        pos.push(std::array::from_fn(|j| start[j] + delta[j] * s));
        vel.push(std::array::from_fn(|j| delta[j] * ds / duration));
        acc.push(std::array::from_fn(|j| {
            delta[j] * dds / (duration * duration)
        }));
    }
    pos[n_points - 1] = *goal;
    vel[n_points - 1] = [0.0; DOF];
    acc[n_points - 1] = [0.0; DOF];
    Ok(Trajectory::new(times, pos, Some(vel), Some(acc))?)
}

/// One piece of a [`BlendedPath`].
#[derive(Debug, Clone, Copy, PartialEq)]
enum Shape {
    /// From `a` to `b`.
    Line { a: Joints, b: Joints },
    /// Quadratic Bézier with control points `p0`, `v` (the corner), `p2`; `|v − p0| = |p2 − v| = len/2`.
    Blend { p0: Joints, v: Joints, p2: Joints },
}

#[derive(Debug, Clone, Copy, PartialEq)]
struct Piece {
    /// Path parameter at the start of the piece.
    u0: f64,
    /// Parameter length of the piece (> 0).
    len: f64,
    shape: Shape,
}

impl Piece {
    /// q, dq/du, d²q/du² at local parameter `w ∈ [0, len]`.
    #[inline]
    fn eval(&self, w: f64) -> (Joints, Joints, Joints) {
        let lambda = (w / self.len).clamp(0.0, 1.0);
        match &self.shape {
            Shape::Line { a, b } => (
                std::array::from_fn(|j| a[j] + (b[j] - a[j]) * lambda),
                std::array::from_fn(|j| (b[j] - a[j]) / self.len),
                [0.0; DOF],
            ),
            Shape::Blend { p0, v, p2 } => {
                let r = 0.5 * self.len;
                let (m, l) = (1.0 - lambda, lambda);
                (
                    // Written around the corner so that a joint with p0 = v = p2 stays exactly there.
                    std::array::from_fn(|j| v[j] + m * m * (p0[j] - v[j]) + l * l * (p2[j] - v[j])),
                    std::array::from_fn(|j| (m * (v[j] - p0[j]) + l * (p2[j] - v[j])) / r),
                    std::array::from_fn(|j| (p0[j] - v[j] + (p2[j] - v[j])) / (2.0 * r * r)),
                )
            }
        }
    }

    /// Second derivative on this piece (constant on every piece).
    #[inline]
    fn ddq(&self) -> Joints {
        self.eval(0.5 * self.len).2
    }
}

/// A C¹ path near a polyline: straight pieces and quadratic Bézier corner blends (see the module
/// documentation for the construction and how far it may leave the polyline).
#[derive(Debug, Clone, PartialEq)]
pub struct BlendedPath {
    pieces: Vec<Piece>,
    length: f64,
    start: Joints,
    end: Joints,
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
        if self.pieces.is_empty() {
            return (self.start, [0.0; DOF], [0.0; DOF]);
        }
        let u = u.clamp(0.0, self.length);
        let i = self.locate(u, *hint);
        *hint = i;
        let p = &self.pieces[i];
        p.eval(u - p.u0)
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

/// A trajectory that stays at `q` for `duration` seconds.
fn stationary(q: &Joints, duration: f64, n_points: usize) -> Result<Trajectory, TimingError> {
    let times = uniform_times(duration, n_points);
    Ok(Trajectory::new(
        times,
        vec![*q; n_points],
        Some(vec![[0.0; DOF]; n_points]),
        Some(vec![[0.0; DOF]; n_points]),
    )?)
}

/// Minimum-jerk timing of a multi-waypoint path, rest to rest: the [`BlendedPath`] through `path`
/// (corner radii as large as the segments allow) traversed with the quintic profile
/// `u(t) = L·s(t/T)`. Continuous velocity, zero velocity and acceleration at both ends; sampled at
/// `n_points` uniform times with analytic velocities and accelerations. The first and last samples are
/// exactly the first and last waypoints; interior waypoints at corners are cut (see the module docs).
pub fn min_jerk_path(
    path: &[Joints],
    duration: f64,
    n_points: usize,
) -> Result<Trajectory, TimingError> {
    min_jerk_path_with(path, duration, n_points, f64::INFINITY)
}

/// [`min_jerk_path`] with corner blends capped at `max_blend` rad (smaller: closer to the polyline,
/// higher accelerations at the corners).
pub fn min_jerk_path_with(
    path: &[Joints],
    duration: f64,
    n_points: usize,
    max_blend: f64,
) -> Result<Trajectory, TimingError> {
    check_duration(duration)?;
    check_samples(n_points)?;
    if path.len() < 2 {
        return Err(TimingError::TooFewWaypoints {
            input: path.len(),
            required: 2,
        });
    }
    let bp = BlendedPath::new(path, max_blend)?;
    if bp.pieces.is_empty() {
        return stationary(&bp.start, duration, n_points);
    }
    let times = uniform_times(duration, n_points);
    let l = bp.length;
    let mut pos = Vec::with_capacity(n_points);
    let mut vel = Vec::with_capacity(n_points);
    let mut acc = Vec::with_capacity(n_points);
    let mut hint = 0;
    for &t in &times {
        let (s, ds, dds) = min_jerk_profile(t / duration);
        let (q, dq, ddq) = bp.eval_with_hint(l * s, &mut hint);
        let ud = l * ds / duration;
        let udd = l * dds / (duration * duration);
        pos.push(q);
        vel.push(std::array::from_fn(|j| dq[j] * ud));
        acc.push(std::array::from_fn(|j| ddq[j] * ud * ud + dq[j] * udd));
    }
    pos[0] = bp.start;
    pos[n_points - 1] = bp.end;
    vel[0] = [0.0; DOF];
    vel[n_points - 1] = [0.0; DOF];
    acc[0] = [0.0; DOF];
    acc[n_points - 1] = [0.0; DOF];
    Ok(Trajectory::new(times, pos, Some(vel), Some(acc))?)
}

/// Check velocity/acceleration limit vectors: finite, `qd_min ≤ 0 ≤ qd_max`, `qdd_max > 0`.
fn check_limits(qd_min: &Joints, qd_max: &Joints, qdd_max: &Joints) -> Result<(), TimingError> {
    for j in 0..DOF {
        let bad = |field, value, reason| TimingError::BadLimit {
            joint: j,
            field,
            value,
            reason,
        };
        if !qd_min[j].is_finite() {
            return Err(bad("qd_min", qd_min[j], "not finite"));
        }
        if !qd_max[j].is_finite() {
            return Err(bad("qd_max", qd_max[j], "not finite"));
        }
        if qd_min[j] > 0.0 {
            return Err(bad("qd_min", qd_min[j], "must be ≤ 0"));
        }
        if qd_max[j] < 0.0 {
            return Err(bad("qd_max", qd_max[j], "must be ≥ 0"));
        }
        if !(qdd_max[j].is_finite() && qdd_max[j] > 0.0) {
            return Err(bad("qdd_max", qdd_max[j], "must be positive and finite"));
        }
    }
    Ok(())
}

/// Every segment of the polyline must move each joint in a direction its velocity range allows.
fn check_directions(path: &[Joints], qd_min: &Joints, qd_max: &Joints) -> Result<(), TimingError> {
    for (index, w) in path.windows(2).enumerate() {
        for j in 0..DOF {
            let delta = w[1][j] - w[0][j];
            if (delta > 0.0 && qd_max[j] <= 0.0) || (delta < 0.0 && qd_min[j] >= 0.0) {
                return Err(TimingError::WrongDirection {
                    joint: j,
                    index,
                    delta,
                    qd_min: qd_min[j],
                    qd_max: qd_max[j],
                });
            }
        }
    }
    Ok(())
}

/// The velocity limit in the direction of `dq` (0 when the joint may not move that way).
#[inline]
fn side_limit(dq: f64, lo: f64, hi: f64) -> f64 {
    if dq > 0.0 { hi } else { -lo }
}

/// Smallest duration at which [`min_jerk_path`] of `path` keeps every joint within `[qd_min, qd_max]`
/// and `|q̈| ≤ qdd_max` (found on a dense sampling of the profile, plus 0.1 %). For two waypoints this is
/// `max_j max(1.875·|Δ_j|/v_j, sqrt(5.7735·|Δ_j|/a_j))`. Returns 0 for a path of zero length.
pub fn min_jerk_min_duration(
    path: &[Joints],
    qd_min: &Joints,
    qd_max: &Joints,
    qdd_max: &Joints,
) -> Result<f64, TimingError> {
    min_jerk_min_duration_with(path, qd_min, qd_max, qdd_max, f64::INFINITY)
}

/// [`min_jerk_min_duration`] for [`min_jerk_path_with`]'s `max_blend`.
pub fn min_jerk_min_duration_with(
    path: &[Joints],
    qd_min: &Joints,
    qd_max: &Joints,
    qdd_max: &Joints,
    max_blend: f64,
) -> Result<f64, TimingError> {
    check_limits(qd_min, qd_max, qdd_max)?;
    if path.len() < 2 {
        return Err(TimingError::TooFewWaypoints {
            input: path.len(),
            required: 2,
        });
    }
    let bp = BlendedPath::new(path, max_blend)?;
    check_directions(path, qd_min, qd_max)?;
    if bp.pieces.is_empty() {
        return Ok(0.0);
    }
    let l = bp.length;
    // At T = 1: velocity dq·L·s', acceleration ddq·(L s')² + dq·L·s''. Velocities scale with 1/T,
    // accelerations with 1/T².
    let (mut tv, mut ta2): (f64, f64) = (0.0, 0.0);
    let mut hint = 0;
    for k in 0..=MIN_JERK_PEAK_SAMPLES {
        let tau = k as f64 / MIN_JERK_PEAK_SAMPLES as f64;
        let (s, ds, dds) = min_jerk_profile(tau);
        let (_, dq, ddq) = bp.eval_with_hint(l * s, &mut hint);
        let (ud, udd) = (l * ds, l * dds);
        for j in 0..DOF {
            let v = dq[j] * ud;
            if v.abs() > 0.0 {
                let lim = side_limit(v, qd_min[j], qd_max[j]);
                tv = tv.max(v.abs() / lim);
            }
            let a = ddq[j] * ud * ud + dq[j] * udd;
            ta2 = ta2.max(a.abs() / qdd_max[j]);
        }
    }
    Ok(tv.max(ta2.sqrt()) * (1.0 + MIN_JERK_PEAK_MARGIN))
}

/// Which velocities and accelerations a retimed trajectory carries.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Derivatives {
    /// The exact values of the continuous time-optimal motion at the sample times.
    Analytic,
    /// Derived from the sampled positions ([`Trajectory::with_derived_derivatives`]: central
    /// differences, zero at both ends). On a coarse sampling of a bang–bang profile these are what the
    /// samples can represent, and what the validator's velocity-consistency check compares with.
    FromSamples,
}

/// Options of [`retime_time_optimal_with`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RetimeOptions {
    /// Cap on the corner blend radius, rad (default: as large as the segments allow).
    pub max_blend: f64,
    /// Target number of grid intervals over the whole path (default 400); every blend gets at least
    /// 4. The acceleration limits hold exactly whatever the grid; a finer grid places the switches
    /// of the bang–bang profile more precisely (400 is within about 0.5 % of the optimum) and tracks the
    /// velocity limit more closely inside blends.
    pub grid_intervals: usize,
    /// Fraction of the velocity and acceleration limits that the retiming uses (default 0.999). The
    /// acceleration constraints hold exactly between grid nodes; the velocity constraints are
    /// enforced at the nodes, and the margin covers their change inside a blend's intervals.
    pub limit_fraction: f64,
    /// Velocities and accelerations of the output (default [`Derivatives::FromSamples`]).
    pub derivatives: Derivatives,
}

impl Default for RetimeOptions {
    fn default() -> Self {
        RetimeOptions {
            max_blend: f64::INFINITY,
            grid_intervals: 400,
            limit_fraction: 0.999,
            derivatives: Derivatives::FromSamples,
        }
    }
}

/// Minimal intervals per blend in the retiming grid.
const MIN_BLEND_INTERVALS: usize = 4;
/// Most affine acceleration bounds per grid interval: 7 joints at each of its two ends.
const MAX_BOUNDS: usize = 2 * DOF;

/// The constraints of one grid interval `[u_i, u_i + h]` on `(x, a)`, `x = u̇²` at its start and `a = ü`
/// constant over it: lower and upper bounds `α + β·x` on `a`, and a bound on `x` alone.
///
/// Within an interval (inside one piece) `q'` is linear in u and so is `x(u) = x + 2(u − u_i)a`, so
/// joint j's acceleration `q'_j(u)·a + q''_j·x(u)` is linear in u: requiring it at both ends requires it
/// everywhere. At the end it reads `(q'_j(u_i + h) + 2h·q''_j)·a + q''_j·x`, again affine in `(x, a)`.
struct IntervalBounds {
    /// Upper bounds `(α, β)`: `a ≤ α + β·x`; the matching lower bound is `a ≥ −α + β·x`.
    hi: [(f64, f64); MAX_BOUNDS],
    n: usize,
    x_max: f64,
}

impl IntervalBounds {
    #[inline]
    fn new(dq0: &Joints, dq1: &Joints, ddq: &Joints, h: f64, qdd: &Joints) -> Self {
        let mut b = IntervalBounds {
            hi: [(0.0, 0.0); MAX_BOUNDS],
            n: 0,
            x_max: f64::INFINITY,
        };
        for end in 0..2 {
            for j in 0..DOF {
                let c = if end == 0 {
                    dq0[j]
                } else {
                    dq1[j] + 2.0 * h * ddq[j]
                };
                let d = ddq[j];
                if c.abs() > DQ_ZERO {
                    // −Q ≤ c·a + d·x ≤ Q  ⇔  a ∈ [−Q/|c| − (d/c)x, Q/|c| − (d/c)x].
                    let beta = -d / c;
                    let alpha = qdd[j] / c.abs();
                    b.hi[b.n] = (alpha, beta);
                    b.n += 1;
                } else if d != 0.0 {
                    b.x_max = b.x_max.min(qdd[j] / d.abs());
                }
            }
        }
        b
    }

    /// Largest `x ∈ [0, x_cap]` from which some acceleration satisfies every bound and lands
    /// `x + 2h·a` in `[0, next]`. `x = 0` is always feasible (every lower bound is negative there and
    /// every upper bound positive), so the feasible set is `[0, result]`: the minimum over all
    /// (lower, upper) pairs that bound x from above.
    #[inline]
    fn brakable(&self, h: f64, next: f64, x_cap: f64) -> f64 {
        let mut x = x_cap.min(self.x_max);
        let inv = 1.0 / (2.0 * h);
        let n = self.n;
        // Bound k's lower and upper are (−α_k, β_k) and (α_k, β_k). Lower k ≤ upper l reads
        // (β_k − β_l)·x ≤ α_k + α_l: for every unordered pair the one with the larger β binds.
        // Compare before dividing: only the few binding pairs pay for a division.
        for k in 0..n {
            let (ak, bk) = self.hi[k];
            for &(al, bl) in &self.hi[k + 1..n] {
                let slope = (bk - bl).abs();
                if ak + al < x * slope {
                    x = (ak + al) / slope;
                }
            }
            // Lower k ≤ (next − x)/2h: (β_k + 1/2h)·x ≤ next/2h + α_k.
            let slope = bk + inv;
            let rhs = next * inv + ak;
            if slope > 0.0 && rhs < x * slope {
                x = rhs / slope;
            }
            // −x/2h ≤ upper k: (−1/2h − β_k)·x ≤ α_k.
            let slope = -inv - bk;
            if slope > 0.0 && ak < x * slope {
                x = ak / slope;
            }
        }
        x.max(0.0)
    }

    /// Largest acceleration at `x` that keeps `x + 2h·a ≤ next`.
    #[inline]
    fn a_max(&self, x: f64, h: f64, next: f64) -> f64 {
        self.hi[..self.n]
            .iter()
            .map(|&(a, b)| a + b * x)
            .fold((next - x) / (2.0 * h), f64::min)
    }
}

/// Time-optimal retiming of the path through `positions`, rest to rest, under per-joint velocity
/// ranges `[qd_min, qd_max]` (asymmetric and one-sided ranges honoured: a joint whose range is `[0, v]`
/// never moves negative) and symmetric acceleration limits `qdd_max`. The path is the
/// [`BlendedPath`] through the waypoints (endpoints exact; corners cut as documented in the module
/// docs). Positions must already be monotone on one-sided joints ([`project_one_sided`]), otherwise
/// [`TimingError::WrongDirection`].
///
/// Returns [`TimingError::ExceedsMaxDuration`] with the minimal time when it exceeds `max_duration`.
/// The trajectory is sampled at `n_points` uniform times (default: as many as `positions`); its
/// velocities and accelerations are chosen by [`RetimeOptions::derivatives`].
pub fn retime_time_optimal(
    positions: &[Joints],
    qd_min: &Joints,
    qd_max: &Joints,
    qdd_max: &Joints,
    max_duration: Option<f64>,
    n_points: Option<usize>,
) -> Result<Trajectory, TimingError> {
    retime_time_optimal_with(
        positions,
        qd_min,
        qd_max,
        qdd_max,
        max_duration,
        n_points,
        &RetimeOptions::default(),
    )
}

/// [`retime_time_optimal`] with explicit [`RetimeOptions`].
pub fn retime_time_optimal_with(
    positions: &[Joints],
    qd_min: &Joints,
    qd_max: &Joints,
    qdd_max: &Joints,
    max_duration: Option<f64>,
    n_points: Option<usize>,
    opts: &RetimeOptions,
) -> Result<Trajectory, TimingError> {
    if positions.len() < 2 {
        return Err(TimingError::TooFewWaypoints {
            input: positions.len(),
            required: 2,
        });
    }
    let n_out = n_points.unwrap_or(positions.len());
    check_samples(n_out)?;
    if let Some(d) = max_duration {
        check_duration(d)?;
    }
    check_limits(qd_min, qd_max, qdd_max)?;
    let frac = opts.limit_fraction;
    if !(frac.is_finite() && frac > 0.0 && frac <= 1.0) {
        return Err(TimingError::BadLimit {
            joint: 0,
            field: "limit_fraction",
            value: frac,
            reason: "must be in (0, 1]",
        });
    }
    let bp = BlendedPath::new(positions, opts.max_blend)?;
    check_directions(positions, qd_min, qd_max)?;
    if bp.pieces.is_empty() {
        let d = max_duration.map_or(STATIONARY_DURATION, |m| m.min(STATIONARY_DURATION));
        return stationary(&bp.start, d, n_out);
    }
    let vlo: Joints = std::array::from_fn(|j| qd_min[j] * frac);
    let vhi: Joints = std::array::from_fn(|j| qd_max[j] * frac);
    let amax: Joints = std::array::from_fn(|j| qdd_max[j] * frac);

    // The grid: every piece subdivided, nodes at the piece boundaries. Per node u and dq/du (continuous),
    // per interval the (constant) d²q/du² of its piece.
    let delta = bp.length / opts.grid_intervals.max(1) as f64;
    let mut us: Vec<f64> = Vec::new();
    let mut dqs: Vec<Joints> = Vec::new();
    let mut ddqs: Vec<Joints> = Vec::new();
    for p in &bp.pieces {
        let min_n = match p.shape {
            Shape::Blend { .. } => MIN_BLEND_INTERVALS,
            Shape::Line { .. } => 1,
        };
        let n = ((p.len / delta).ceil() as usize).max(min_n);
        let ddq = p.ddq();
        for k in 0..n {
            let w = p.len * k as f64 / n as f64;
            us.push(p.u0 + w);
            dqs.push(p.eval(w).1);
            ddqs.push(ddq);
        }
    }
    if let Some(p) = bp.pieces.last() {
        us.push(bp.length);
        dqs.push(p.eval(p.len).1);
    }
    let m = us.len() - 1;

    // Velocity limit per node: x = u̇² ≤ (v_j / |q'_j|)².
    let vcap: Vec<f64> = dqs
        .iter()
        .map(|dq| {
            let mut x = f64::INFINITY;
            for j in 0..DOF {
                if dq[j].abs() > DQ_ZERO {
                    let v = side_limit(dq[j], vlo[j], vhi[j]) / dq[j].abs();
                    x = x.min(v * v);
                }
            }
            x
        })
        .collect();

    // Backward pass: the largest x from which the rest of the path can be braked to rest.
    let mut kmax = vec![0.0; m + 1];
    for i in (0..m).rev() {
        let h = us[i + 1] - us[i];
        let b = IntervalBounds::new(&dqs[i], &dqs[i + 1], &ddqs[i], h, &amax);
        kmax[i] = b.brakable(h, kmax[i + 1], vcap[i]);
    }

    // Forward pass: accelerate as hard as allowed, staying inside the brakable set.
    let mut xs = vec![0.0; m + 1];
    let mut accs = vec![0.0; m];
    for i in 0..m {
        let h = us[i + 1] - us[i];
        let b = IntervalBounds::new(&dqs[i], &dqs[i + 1], &ddqs[i], h, &amax);
        let a = b.a_max(xs[i], h, kmax[i + 1]);
        let next = (xs[i] + 2.0 * h * a).max(0.0);
        xs[i + 1] = next;
        accs[i] = (next - xs[i]) / (2.0 * h);
    }

    // Times at the nodes.
    let mut ts = vec![0.0; m + 1];
    for i in 0..m {
        let h = us[i + 1] - us[i];
        let dt = 2.0 * h / (xs[i].sqrt() + xs[i + 1].sqrt());
        if !dt.is_finite() {
            return Err(TimingError::Stuck {
                u: us[i],
                length: bp.length,
            });
        }
        ts[i + 1] = ts[i] + dt;
    }
    let total = ts[m];
    if let Some(md) = max_duration
        && total > md
    {
        let (joint, joint_alone) = slowest_joint(positions, qd_min, qd_max, qdd_max);
        return Err(TimingError::ExceedsMaxDuration {
            required: total,
            max_duration: md,
            joint,
            joint_alone,
        });
    }

    // Resample at uniform times: within a grid interval the path acceleration is constant.
    let times = uniform_times(total, n_out);
    let mut pos = Vec::with_capacity(n_out);
    let mut vel = Vec::with_capacity(n_out);
    let mut acc = Vec::with_capacity(n_out);
    let (mut i, mut hint) = (0usize, 0usize);
    for &t in &times {
        while i + 1 < m && ts[i + 1] <= t {
            i += 1;
        }
        let sd0 = xs[i].sqrt();
        let a = accs[i];
        let tau = (t - ts[i]).clamp(0.0, ts[i + 1] - ts[i]);
        let u = (us[i] + sd0 * tau + 0.5 * a * tau * tau).clamp(us[i], us[i + 1]);
        let sd = (sd0 + a * tau).max(0.0);
        let (q, dq, ddq) = bp.eval_with_hint(u, &mut hint);
        pos.push(q);
        vel.push(std::array::from_fn(|j| dq[j] * sd));
        acc.push(std::array::from_fn(|j| ddq[j] * sd * sd + dq[j] * a));
    }
    pos[0] = bp.start;
    pos[n_out - 1] = bp.end;
    vel[0] = [0.0; DOF];
    vel[n_out - 1] = [0.0; DOF];
    let t = Trajectory::new(times, pos, Some(vel), Some(acc))?;
    Ok(match opts.derivatives {
        Derivatives::Analytic => t,
        Derivatives::FromSamples => t.with_derived_derivatives(),
    })
}

/// The joint that alone needs the longest time to travel its total distance along the polyline (a
/// trapezoidal profile at its limits), and that time: a hint for error messages.
fn slowest_joint(
    path: &[Joints],
    qd_min: &Joints,
    qd_max: &Joints,
    qdd_max: &Joints,
) -> (usize, f64) {
    let mut best = (0, 0.0);
    for j in 0..DOF {
        let (mut up, mut down) = (0.0, 0.0);
        for w in path.windows(2) {
            let d = w[1][j] - w[0][j];
            if d > 0.0 {
                up += d;
            } else {
                down -= d;
            }
        }
        let trapezoid = |dist: f64, v: f64, a: f64| -> f64 {
            if dist <= 0.0 {
                0.0
            } else if v <= 0.0 {
                f64::INFINITY
            } else if dist >= v * v / a {
                dist / v + v / a
            } else {
                2.0 * (dist / a).sqrt()
            }
        };
        let t = trapezoid(up, qd_max[j], qdd_max[j]) + trapezoid(down, -qd_min[j], qdd_max[j]);
        if t > best.1 {
            best = (j, t);
        }
    }
    best
}

/// Uniform time scaling: times × `factor`, velocities / `factor`, accelerations / `factor²`.
/// `factor` must be positive and finite; any other value returns the trajectory unchanged (use
/// [`try_scale_uniform`] to get an error instead).
pub fn scale_uniform(t: &Trajectory, factor: f64) -> Trajectory {
    try_scale_uniform(t, factor).unwrap_or_else(|_| t.clone())
}

/// [`scale_uniform`], refusing a factor that is not positive and finite.
pub fn try_scale_uniform(t: &Trajectory, factor: f64) -> Result<Trajectory, TimingError> {
    if !(factor.is_finite() && factor > 0.0) {
        return Err(TimingError::BadFactor(factor));
    }
    let scale = |v: &Option<Vec<Joints>>, s: f64| {
        v.as_ref()
            .map(|v| v.iter().map(|x| x.map(|y| y * s)).collect::<Vec<Joints>>())
    };
    Ok(Trajectory {
        times: t.times.iter().map(|x| x * factor).collect(),
        positions: t.positions.clone(),
        velocities: scale(&t.velocities, 1.0 / factor),
        accelerations: scale(&t.accelerations, 1.0 / (factor * factor)),
    })
}

/// The smallest factor `f` such that `scale_uniform(t, f)` has its finite-difference (segment)
/// velocities and provided velocities within `[qd_min, qd_max]` and its finite-difference
/// accelerations within `±qdd_max`. Below 1 the trajectory could run faster. Infinite when a joint
/// moves in a direction its range forbids (no scaling helps); 0 for a trajectory that does not move.
pub fn time_scale_for_limits(
    t: &Trajectory,
    qd_min: &Joints,
    qd_max: &Joints,
    qdd_max: &Joints,
) -> f64 {
    let mut f: f64 = 0.0;
    let mut vel = |v: f64, j: usize| {
        if v != 0.0 {
            let lim = side_limit(v, qd_min[j], qd_max[j]);
            f = f.max(if lim > 0.0 {
                v.abs() / lim
            } else {
                f64::INFINITY
            });
        }
    };
    for v in t.fd_velocities() {
        for (j, &x) in v.iter().enumerate() {
            vel(x, j);
        }
    }
    if let Some(vs) = &t.velocities {
        for v in vs {
            for (j, &x) in v.iter().enumerate() {
                vel(x, j);
            }
        }
    }
    let mut fa2: f64 = 0.0;
    for a in t.fd_accelerations() {
        for j in 0..DOF {
            fa2 = fa2.max(a[j].abs() / qdd_max[j]);
        }
    }
    f.max(fa2.sqrt())
}

/// Make the position sequence monotone on every joint whose velocity range is one-sided: running
/// maximum for `qd_min ≥ 0` (the joint may only move up), running minimum for `qd_max ≤ 0`, capped at
/// the last position so that both endpoints stay exact. A joint with `qd_min = qd_max = 0` is held at
/// its first position (the last stays as given). Other joints are untouched. If the last position lies
/// on the forbidden side of the first, the interior is held at the first position and the final step
/// remains a violation the validator reports (such a problem is rejected by [`crate::Problem::new`]).
pub fn project_one_sided(positions: &mut [Joints], e: &Embodiment) {
    let n = positions.len();
    if n < 3 {
        return;
    }
    for j in 0..DOF {
        let up = e.qd_min[j] >= 0.0;
        let down = e.qd_max[j] <= 0.0;
        let (first, last) = (positions[0][j], positions[n - 1][j]);
        if up && down {
            for p in positions[1..n - 1].iter_mut() {
                p[j] = first;
            }
        } else if up {
            let cap = last.max(first);
            let mut run = first;
            for p in positions[1..n - 1].iter_mut() {
                run = run.max(p[j]);
                p[j] = run.min(cap);
            }
        } else if down {
            let cap = last.min(first);
            let mut run = first;
            for p in positions[1..n - 1].iter_mut() {
                run = run.min(p[j]);
                p[j] = run.max(cap);
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::robot::Robot;

    const READY: Joints = [0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785];

    fn nominal() -> (Joints, Joints, Joints) {
        let r = Robot::panda().unwrap();
        let l = r.limits;
        (l.qd_max.map(|v| -v), l.qd_max, l.qdd_max)
    }

    /// Worst ratio of |finite-difference or provided velocity| to its side limit and of |fd acceleration| to qdd.
    fn limit_ratios(t: &Trajectory, lo: &Joints, hi: &Joints, qdd: &Joints) -> (f64, f64) {
        let mut rv: f64 = 0.0;
        let provided = t.velocities.clone().unwrap_or_default();
        for v in t.fd_velocities().into_iter().chain(provided) {
            for j in 0..DOF {
                if v[j] > 0.0 {
                    rv = rv.max(v[j] / hi[j]);
                } else if v[j] < 0.0 {
                    rv = rv.max(v[j] / lo[j]);
                }
            }
        }
        let mut ra: f64 = 0.0;
        for a in t.fd_accelerations() {
            for j in 0..DOF {
                ra = ra.max(a[j].abs() / qdd[j]);
            }
        }
        (rv, ra)
    }

    #[test]
    fn min_jerk_peaks_at_1_875_times_the_mean_speed() {
        let mut goal = READY;
        goal[0] += 1.0;
        goal[3] += 0.5;
        let t = min_jerk_rest_to_rest(&READY, &goal, 2.0, 201).unwrap();
        let v = t.velocities.as_ref().unwrap();
        let peak = v.iter().map(|x| x[0]).fold(0.0, f64::max);
        let mean = 1.0 / 2.0;
        assert!(
            (peak / mean - MIN_JERK_PEAK_RATIO).abs() < 1e-9,
            "{}",
            peak / mean
        );
        assert_eq!(t.positions[0], READY);
        assert_eq!(t.positions[200], goal);
        assert_eq!(t.duration(), 2.0);
        // Zero velocity and acceleration at both ends, analytic derivatives match finite differences.
        let a = t.accelerations.as_ref().unwrap();
        assert!(
            v[0].iter()
                .chain(&v[200])
                .chain(&a[0])
                .chain(&a[200])
                .all(|x| x.abs() < 1e-12)
        );
        let cv = t.central_velocities();
        for k in 1..200 {
            assert!((cv[k][0] - v[k][0]).abs() < 1e-3, "{k}");
        }
        let fa = t.fd_accelerations();
        for k in 1..200 {
            assert!((fa[k - 1][3] - a[k][3]).abs() < 1e-2, "{k}");
        }
        // Locked joints stay exactly put.
        assert!(
            t.positions
                .iter()
                .all(|q| q[1] == READY[1] && q[6] == READY[6])
        );
    }

    #[test]
    fn min_jerk_rejects_bad_arguments() {
        assert_eq!(
            min_jerk_rest_to_rest(&READY, &READY, 0.0, 10).unwrap_err(),
            TimingError::BadDuration(0.0)
        );
        assert!(matches!(
            min_jerk_rest_to_rest(&READY, &READY, 1.0, 1),
            Err(TimingError::TooFewSamples {
                input: 1,
                required: 2
            })
        ));
        let mut bad = READY;
        bad[4] = f64::NAN;
        assert!(matches!(
            min_jerk_rest_to_rest(&READY, &bad, 1.0, 5),
            Err(TimingError::NotFinite {
                index: 1,
                joint: 4,
                ..
            })
        ));
        assert!(matches!(
            min_jerk_path(&[READY], 1.0, 5),
            Err(TimingError::TooFewWaypoints { input: 1, .. })
        ));
    }

    fn zigzag() -> Vec<Joints> {
        let mut p = vec![READY];
        for k in 1..=6 {
            let mut q = *p.last().unwrap();
            q[0] += 0.3;
            q[1] += if k % 2 == 0 { 0.25 } else { -0.25 };
            q[4] += 0.1 * k as f64;
            p.push(q);
        }
        p
    }

    #[test]
    fn min_jerk_path_has_continuous_velocity() {
        let path = zigzag();
        // A velocity jump at a corner makes the finite-difference acceleration grow with the sampling
        // rate; with blended corners it converges.
        let peak_acc = |n: usize| {
            let t = min_jerk_path(&path, 4.0, n).unwrap();
            t.fd_accelerations()
                .iter()
                .flat_map(|a| a.iter().map(|x| x.abs()))
                .fold(0.0, f64::max)
        };
        let (coarse, fine) = (peak_acc(400), peak_acc(4000));
        assert!(fine < coarse * 1.1, "coarse {coarse} fine {fine}");
        // An unblended polyline (max_blend 0) does grow.
        let raw = |n: usize| {
            let t = min_jerk_path_with(&path, 4.0, n, 0.0).unwrap();
            t.fd_accelerations()
                .iter()
                .flat_map(|a| a.iter().map(|x| x.abs()))
                .fold(0.0, f64::max)
        };
        assert!(raw(4000) > 5.0 * raw(400));
        let t = min_jerk_path(&path, 4.0, 300).unwrap();
        assert_eq!(t.positions[0], path[0]);
        assert_eq!(t.positions[299], *path.last().unwrap());
        let v = t.velocities.as_ref().unwrap();
        assert!(v[0].iter().chain(&v[299]).all(|x| *x == 0.0));
        // Provided velocities agree with central differences of the positions.
        let cv = t.central_velocities();
        for k in 1..299 {
            for j in 0..DOF {
                assert!(
                    (cv[k][j] - v[k][j]).abs() < 0.02,
                    "{k} {j}: {} vs {}",
                    cv[k][j],
                    v[k][j]
                );
            }
        }
    }

    /// Distance from `q` to the polyline `path` (Euclidean).
    fn distance_to_polyline(q: &Joints, path: &[Joints]) -> f64 {
        path.windows(2)
            .map(|w| {
                let d = sub(&w[1], &w[0]);
                let l2: f64 = d.iter().map(|x| x * x).sum();
                let e = sub(q, &w[0]);
                let s = (e.iter().zip(&d).map(|(a, b)| a * b).sum::<f64>() / l2).clamp(0.0, 1.0);
                norm(&std::array::from_fn(|j| e[j] - s * d[j]))
            })
            .fold(f64::INFINITY, f64::min)
    }

    #[test]
    fn blended_path_stays_within_its_documented_deviation() {
        let path = zigzag();
        let bp = BlendedPath::new(&path, f64::INFINITY).unwrap();
        assert!(bp.max_deviation() > 0.0);
        let mut worst: f64 = 0.0;
        for k in 0..=5000 {
            let (q, dq, _) = bp.eval(bp.length() * k as f64 / 5000.0);
            worst = worst.max(distance_to_polyline(&q, &path));
            assert!(norm(&dq) <= 1.0 + 1e-9);
            // Per joint between the extreme waypoint values.
            for j in 0..DOF {
                let lo = path.iter().map(|p| p[j]).fold(f64::INFINITY, f64::min);
                let hi = path.iter().map(|p| p[j]).fold(f64::NEG_INFINITY, f64::max);
                assert!(q[j] >= lo - 1e-12 && q[j] <= hi + 1e-12);
            }
        }
        assert!(
            worst <= bp.max_deviation() + 1e-12,
            "{worst} > {}",
            bp.max_deviation()
        );
        assert!(worst > 0.5 * bp.max_deviation());
        // A tighter cap cuts less.
        let tight = BlendedPath::new(&path, 0.02).unwrap();
        assert!(tight.max_deviation() < 0.02 / 2.0 + 1e-12);
        assert!(matches!(
            BlendedPath::new(&path, -1.0),
            Err(TimingError::BadBlend(_))
        ));
    }

    #[test]
    fn time_optimal_respects_limits_and_beats_min_jerk_under_a_slowed_joint() {
        let (mut lo, mut hi, qdd) = nominal();
        // Joint 1 slowed to 10 % of its nominal speed.
        hi[0] = 0.2175;
        lo[0] = -0.2175;
        let mut goal = READY;
        goal[0] += 0.8;
        goal[3] += 0.6;
        goal[5] -= 0.4;
        let path = [READY, goal];
        let t = retime_time_optimal(&path, &lo, &hi, &qdd, None, Some(64)).unwrap();
        let (rv, ra) = limit_ratios(&t, &lo, &hi, &qdd);
        assert!(
            rv <= 1.0 && ra <= 1.0,
            "velocity ratio {rv}, acceleration ratio {ra}"
        );
        let mj = min_jerk_min_duration(&path, &lo, &hi, &qdd).unwrap();
        assert!((mj - 1.875 * 0.8 / 0.2175).abs() < 0.02 * mj, "{mj}");
        assert!(
            t.duration() < 0.6 * mj,
            "time-optimal {} vs min-jerk {mj}",
            t.duration()
        );
        // The slowed joint runs at about its limit: peak ≈ 1× mean speed.
        let v = t.velocities.as_ref().unwrap();
        let peak = v.iter().map(|x| x[0].abs()).fold(0.0, f64::max);
        let mean = 0.8 / t.duration();
        assert!(peak / mean < 1.1, "peak/mean {}", peak / mean);
        assert!(peak <= 0.2175 * (1.0 + 1e-9));
        assert_eq!(t.positions[0], READY);
        assert_eq!(t.positions[63], goal);
        assert!(v[0].iter().chain(&v[63]).all(|x| *x == 0.0));
    }

    #[test]
    fn time_optimal_on_a_multi_waypoint_path_respects_limits() {
        let (lo, hi, qdd) = nominal();
        let path = zigzag();
        for n in [64, 400] {
            let t = retime_time_optimal(&path, &lo, &hi, &qdd, None, Some(n)).unwrap();
            let (rv, ra) = limit_ratios(&t, &lo, &hi, &qdd);
            assert!(
                rv <= 1.0 && ra <= 1.0,
                "n {n}: velocity ratio {rv}, acceleration ratio {ra}"
            );
            // Saturated somewhere: time-optimal.
            assert!(rv.max(ra) > 0.9, "n {n}: {rv} {ra}");
            let mj = min_jerk_min_duration(&path, &lo, &hi, &qdd).unwrap();
            assert!(t.duration() < mj, "{} vs {mj}", t.duration());
        }
        // Default sample count: as many as the input.
        let t = retime_time_optimal(&path, &lo, &hi, &qdd, None, None).unwrap();
        assert_eq!(t.len(), path.len());
    }

    #[test]
    fn time_optimal_analytic_derivatives_match_the_motion() {
        let (lo, hi, qdd) = nominal();
        let opts = RetimeOptions {
            derivatives: Derivatives::Analytic,
            ..RetimeOptions::default()
        };
        let n = 4001;
        let t = retime_time_optimal_with(&zigzag(), &lo, &hi, &qdd, None, Some(n), &opts).unwrap();
        let (v, a) = (
            t.velocities.as_ref().unwrap(),
            t.accelerations.as_ref().unwrap(),
        );
        let cv = t.central_velocities();
        let h = t.times[1];
        for k in 1..n - 1 {
            for j in 0..DOF {
                // Central differences err by at most h·|Δa|/4 where the acceleration switches.
                let tol = 1e-9 + h * 2.0 * qdd[j];
                assert!(
                    (cv[k][j] - v[k][j]).abs() < tol,
                    "{k} {j}: {} vs {}",
                    cv[k][j],
                    v[k][j]
                );
                assert!(
                    a[k][j].abs() <= qdd[j] * (1.0 + 1e-9),
                    "{k} {j}: {}",
                    a[k][j]
                );
            }
        }
        // The default derives them from the samples: central differences exactly.
        let d = retime_time_optimal(&zigzag(), &lo, &hi, &qdd, None, Some(64)).unwrap();
        assert_eq!(d.velocities.as_ref().unwrap(), &d.central_velocities());
    }

    #[test]
    fn time_optimal_honours_one_sided_ranges() {
        let (mut lo, mut hi, qdd) = nominal();
        lo[2] = 0.0; // joint 3 may only move up
        hi[2] = 0.5;
        hi[4] = 0.0; // joint 5 may only move down
        lo[4] = -0.3;
        let mut path = vec![READY];
        for k in 1..20 {
            let mut q = READY;
            q[2] += 0.05 * k as f64 + 0.1 * (k as f64).sin(); // wiggles backwards
            q[4] -= 0.03 * k as f64;
            q[0] += 0.3 * (k as f64 * 0.3).sin();
            path.push(q);
        }
        assert!(matches!(
            retime_time_optimal(&path, &lo, &hi, &qdd, None, Some(64)),
            Err(TimingError::WrongDirection { joint: 2, .. })
        ));
        let e = Embodiment {
            q_min: [-3.0; DOF],
            q_max: [4.0; DOF],
            qd_min: lo,
            qd_max: hi,
        };
        project_one_sided(&mut path, &e);
        let t = retime_time_optimal(&path, &lo, &hi, &qdd, None, Some(64)).unwrap();
        for w in t.positions.windows(2) {
            assert!(w[1][2] >= w[0][2], "joint 3 moved down");
            assert!(w[1][4] <= w[0][4], "joint 5 moved up");
        }
        for v in t.velocities.as_ref().unwrap() {
            assert!(v[2] >= 0.0 && v[4] <= 0.0);
        }
        let (rv, ra) = limit_ratios(&t, &lo, &hi, &qdd);
        assert!(rv <= 1.0 && ra <= 1.0, "{rv} {ra}");
    }

    #[test]
    fn time_optimal_reports_a_too_short_max_duration() {
        let (mut lo, mut hi, qdd) = nominal();
        hi[1] = 0.1;
        lo[1] = -0.1;
        let mut goal = READY;
        goal[1] += 1.0;
        let err =
            retime_time_optimal(&[READY, goal], &lo, &hi, &qdd, Some(5.0), Some(64)).unwrap_err();
        match err {
            TimingError::ExceedsMaxDuration {
                required,
                max_duration,
                joint,
                joint_alone,
            } => {
                assert!(required > 10.0 && required < 10.5, "{required}");
                assert_eq!(max_duration, 5.0);
                assert_eq!(joint, 1);
                assert!((joint_alone - (10.0 + 0.1 / 7.5)).abs() < 1e-9);
            }
            other => panic!("{other}"),
        }
        assert!(err.to_string().contains("exceeds max_duration 5"));
        assert!(retime_time_optimal(&[READY, goal], &lo, &hi, &qdd, Some(10.5), Some(64)).is_ok());
        let mut bad = qdd;
        bad[6] = 0.0;
        assert!(matches!(
            retime_time_optimal(&[READY, goal], &lo, &hi, &bad, None, None),
            Err(TimingError::BadLimit {
                joint: 6,
                field: "qdd_max",
                ..
            })
        ));
        let mut bad = lo;
        bad[3] = 0.5;
        assert!(matches!(
            retime_time_optimal(&[READY, goal], &bad, &hi, &qdd, None, None),
            Err(TimingError::BadLimit {
                joint: 3,
                field: "qd_min",
                ..
            })
        ));
    }

    #[test]
    fn a_path_of_zero_length_is_a_stationary_trajectory() {
        let (lo, hi, qdd) = nominal();
        let t = retime_time_optimal(&[READY, READY, READY], &lo, &hi, &qdd, Some(5.0), Some(5))
            .unwrap();
        assert_eq!(t.len(), 5);
        assert_eq!(t.duration(), STATIONARY_DURATION);
        assert!(t.positions.iter().all(|q| *q == READY));
        let t = min_jerk_path(&[READY, READY], 2.0, 4).unwrap();
        assert!(t.positions.iter().all(|q| *q == READY));
        assert_eq!(
            min_jerk_min_duration(&[READY, READY], &lo, &hi, &qdd).unwrap(),
            0.0
        );
    }

    #[test]
    fn scaling_is_uniform() {
        let mut goal = READY;
        goal[2] += 1.0;
        let t = min_jerk_rest_to_rest(&READY, &goal, 2.0, 11).unwrap();
        let s = scale_uniform(&t, 2.0);
        assert_eq!(s.duration(), 4.0);
        let (v, sv) = (
            t.velocities.as_ref().unwrap(),
            s.velocities.as_ref().unwrap(),
        );
        let (a, sa) = (
            t.accelerations.as_ref().unwrap(),
            s.accelerations.as_ref().unwrap(),
        );
        for k in 0..11 {
            assert_eq!(s.positions[k], t.positions[k]);
            assert!((sv[k][2] - v[k][2] / 2.0).abs() < 1e-15);
            assert!((sa[k][2] - a[k][2] / 4.0).abs() < 1e-15);
        }
        assert_eq!(scale_uniform(&t, -1.0), t);
        assert_eq!(
            try_scale_uniform(&t, f64::NAN).unwrap_err().to_string(),
            "scale factor NaN must be a positive finite number"
        );
        // The limit scale factor brings the trajectory exactly to its limits.
        let (lo, hi, qdd) = nominal();
        let f = time_scale_for_limits(&t, &lo, &hi, &qdd);
        let (rv, ra) = limit_ratios(&scale_uniform(&t, f), &lo, &hi, &qdd);
        assert!((rv.max(ra) - 1.0).abs() < 1e-9, "{rv} {ra}");
    }

    #[test]
    fn one_sided_projection_is_monotone_with_exact_endpoints() {
        let r = Robot::panda().unwrap();
        let mut e = Embodiment::nominal(&r.limits);
        e.qd_min[0] = 0.0;
        e.qd_max[1] = 0.0;
        e.qd_min[2] = 0.0;
        e.qd_max[2] = 0.0;
        let mut p: Vec<Joints> = (0..30)
            .map(|k| {
                let x = k as f64 / 29.0;
                let mut q = [0.0; DOF];
                q[0] = x + 0.2 * (9.0 * x).sin() * (1.0 - x); // up, with overshoot and back-steps
                q[1] = -x - 0.1 * (7.0 * x).sin();
                q[2] = 0.3 * (5.0 * x).sin();
                q[3] = (3.0 * x).sin(); // two-sided: untouched
                q
            })
            .collect();
        let before = p.clone();
        project_one_sided(&mut p, &e);
        assert_eq!(p[0], before[0]);
        assert_eq!(p[29], before[29]);
        for w in p.windows(2) {
            assert!(w[1][0] >= w[0][0]);
            assert!(w[1][1] <= w[0][1]);
        }
        assert!(p[..29].iter().all(|q| q[2] == before[0][2]));
        assert!(p.iter().zip(&before).all(|(a, b)| a[3] == b[3]));
        // Interior capped at the goal.
        assert!(p.iter().all(|q| q[0] <= before[29][0]));
        assert_ne!(p, before);
    }
}
