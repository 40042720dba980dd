//! What a cell controller makes of a trajectory between its points: the piecewise polynomial that
//! ros2_control's joint trajectory controller interpolates (quintic through positions, velocities and
//! accelerations when all three are given; cubic through positions and velocities when only those
//! are), sampled at the Panda's 1 kHz control rate. The validator's `interpolated_accelerations` and
//! `jerks` checks read it, the post-processing places its points so that it stays within the limits,
//! and [`resample`] turns any trajectory into points a fixed period apart (for libfranka's 1 kHz
//! stream or a ros2_control update rate).
//!
//! Hand-written: the Hermite segments are ten lines of closed forms, and the analytic bounds per
//! segment ([`Interpolant::segment_peaks`]) are what the post-processing needs to place points; no
//! spline crate offers quintic Hermite segments with those bounds.

// Joint-indexed loops over several parallel arrays read clearer with an index.
#![allow(clippy::needless_range_loop)]

use super::{Trajectory, TrajectoryError};
use crate::robot::{DOF, Joints};
use serde::{Deserialize, Serialize};

/// The Panda's control period (libfranka's 1 kHz loop), s: the rate at which the interpolated
/// trajectory is sampled for the acceleration and jerk checks.
pub const CONTROL_PERIOD: f64 = 1e-3;

/// How the points are interpolated.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Interpolation {
    /// Quintic through positions, velocities and accelerations (all given): C², bounded jerk.
    Quintic,
    /// Cubic through positions and velocities (no accelerations given): C¹, the acceleration jumps at
    /// the points.
    Cubic,
    /// Positions only: velocities from central differences (zero at both ends), accelerations from
    /// central differences of those, then quintic.
    QuinticEstimated,
}

impl Interpolation {
    pub fn name(self) -> &'static str {
        match self {
            Interpolation::Quintic => "quintic",
            Interpolation::Cubic => "cubic",
            Interpolation::QuinticEstimated => "quintic_estimated",
        }
    }

    /// The interpolation of `t`: by which derivatives it carries.
    pub fn of(t: &Trajectory) -> Self {
        match (&t.velocities, &t.accelerations) {
            (Some(_), Some(_)) => Interpolation::Quintic,
            (Some(_), None) => Interpolation::Cubic,
            (None, _) => Interpolation::QuinticEstimated,
        }
    }
}

/// Coefficients `c0..c5` of `q(τ) = Σ c_i τ^i` on `τ ∈ [0, h]`, per joint.
type Poly = [f64; 6];

/// The quintic Hermite segment through `(p0, v0, a0)` at 0 and `(p1, v1, a1)` at `h`.
#[inline]
pub fn quintic(p0: f64, v0: f64, a0: f64, p1: f64, v1: f64, a1: f64, h: f64) -> Poly {
    let (h2, h3) = (h * h, h * h * h);
    let d = p1 - p0;
    [
        p0,
        v0,
        0.5 * a0,
        (20.0 * d - (8.0 * v1 + 12.0 * v0) * h - (3.0 * a0 - a1) * h2) / (2.0 * h3),
        (-30.0 * d + (14.0 * v1 + 16.0 * v0) * h + (3.0 * a0 - 2.0 * a1) * h2) / (2.0 * h3 * h),
        (12.0 * d - 6.0 * (v1 + v0) * h - (a0 - a1) * h2) / (2.0 * h3 * h2),
    ]
}

/// The cubic Hermite segment through `(p0, v0)` at 0 and `(p1, v1)` at `h`.
#[inline]
fn cubic(p0: f64, v0: f64, p1: f64, v1: f64, h: f64) -> Poly {
    let d = (p1 - p0) / h;
    [
        p0,
        v0,
        (3.0 * d - 2.0 * v0 - v1) / h,
        (v0 + v1 - 2.0 * d) / (h * h),
        0.0,
        0.0,
    ]
}

/// Position, velocity, acceleration and jerk of `c` at `τ`.
#[inline]
fn eval(c: &Poly, tau: f64) -> [f64; 4] {
    let t = tau;
    [
        c[0] + t * (c[1] + t * (c[2] + t * (c[3] + t * (c[4] + t * c[5])))),
        c[1] + t * (2.0 * c[2] + t * (3.0 * c[3] + t * (4.0 * c[4] + t * 5.0 * c[5]))),
        2.0 * c[2] + t * (6.0 * c[3] + t * (12.0 * c[4] + t * 20.0 * c[5])),
        6.0 * c[3] + t * (24.0 * c[4] + t * 60.0 * c[5]),
    ]
}

/// Largest `|acceleration|` and `|jerk|` of `c` over `[0, h]`: the acceleration is a cubic and the
/// jerk a quadratic in τ, so both are maxima over the ends and the stationary points.
#[inline]
pub fn peaks(c: &Poly, h: f64) -> (f64, f64) {
    let acc = |t: f64| 2.0 * c[2] + t * (6.0 * c[3] + t * (12.0 * c[4] + t * 20.0 * c[5]));
    let jerk = |t: f64| 6.0 * c[3] + t * (24.0 * c[4] + t * 60.0 * c[5]);
    let mut a = acc(0.0).abs().max(acc(h).abs());
    let mut j = jerk(0.0).abs().max(jerk(h).abs());
    // Jerk stationary point: 24 c4 + 120 c5 t = 0.
    if c[5] != 0.0 {
        let t = -c[4] / (5.0 * c[5]);
        if t > 0.0 && t < h {
            j = j.max(jerk(t).abs());
        }
    }
    // Acceleration stationary points: the roots of the jerk, 60 c5 t² + 24 c4 t + 6 c3 = 0.
    let (qa, qb, qc) = (60.0 * c[5], 24.0 * c[4], 6.0 * c[3]);
    let mut roots = [f64::NAN; 2];
    if qa.abs() > 1e-300 {
        let disc = qb * qb - 4.0 * qa * qc;
        if disc >= 0.0 {
            let s = disc.sqrt();
            roots = [(-qb - s) / (2.0 * qa), (-qb + s) / (2.0 * qa)];
        }
    } else if qb.abs() > 1e-300 {
        roots[0] = -qc / qb;
    }
    for t in roots {
        if t > 0.0 && t < h {
            a = a.max(acc(t).abs());
        }
    }
    (a, j)
}

/// A trajectory as the controller interpolates it: one polynomial per joint per segment.
#[derive(Debug, Clone)]
pub struct Interpolant {
    times: Vec<f64>,
    segs: Vec<[Poly; DOF]>,
    kind: Interpolation,
}

impl Interpolant {
    /// The interpolant of `t` (at least two points, strictly increasing times: a checked
    /// [`Trajectory`]).
    pub fn new(t: &Trajectory) -> Self {
        let kind = Interpolation::of(t);
        let n = t.len();
        // Borrowed when given (the validator builds one per trajectory it checks).
        let derived;
        let (v, a): (&[Joints], &[Joints]) = match (&t.velocities, &t.accelerations) {
            (Some(v), Some(a)) => (v, a),
            (Some(v), None) => (v, &[]),
            (None, given) => {
                derived = t.derived_derivatives();
                (&derived.0, given.as_deref().unwrap_or(&derived.1))
            }
        };
        let mut segs = Vec::with_capacity(n.saturating_sub(1));
        for k in 0..n.saturating_sub(1) {
            let h = t.times[k + 1] - t.times[k];
            let (p0, p1) = (&t.positions[k], &t.positions[k + 1]);
            segs.push(std::array::from_fn(|j| match kind {
                Interpolation::Cubic => cubic(p0[j], v[k][j], p1[j], v[k + 1][j], h),
                _ => quintic(p0[j], v[k][j], a[k][j], p1[j], v[k + 1][j], a[k + 1][j], h),
            }));
        }
        Interpolant {
            times: t.times.clone(),
            segs,
            kind,
        }
    }

    pub fn kind(&self) -> Interpolation {
        self.kind
    }

    pub fn duration(&self) -> f64 {
        self.times.last().copied().unwrap_or(0.0) - self.times[0]
    }

    /// Segment `k`'s largest `|acceleration|` and `|jerk|` per joint.
    pub fn segment_peaks(&self, k: usize) -> ([f64; DOF], [f64; DOF]) {
        let h = self.times[k + 1] - self.times[k];
        let mut a = [0.0; DOF];
        let mut j = [0.0; DOF];
        for i in 0..DOF {
            (a[i], j[i]) = peaks(&self.segs[k][i], h);
        }
        (a, j)
    }

    /// Number of segments.
    pub fn segments(&self) -> usize {
        self.segs.len()
    }

    /// Position, velocity, acceleration at `t` (clamped to the trajectory's span), searching forward
    /// from segment `hint` (monotone sampling is O(1)); `hint` is updated. Also returns the segment
    /// and the fraction along it.
    pub fn eval_with_hint(&self, t: f64, hint: &mut usize) -> Sample {
        let (k, tau, fraction) = self.locate(t, hint);
        let mut s = Sample {
            segment: k,
            fraction,
            ..Sample::default()
        };
        for j in 0..DOF {
            let [q, v, a, _] = eval(&self.segs[k][j], tau);
            s.position[j] = q;
            s.velocity[j] = v;
            s.acceleration[j] = a;
        }
        s
    }

    /// [`Interpolant::eval_with_hint`]'s search: the segment holding `t` (clamped to the span), the
    /// offset `τ` into it and the fraction along it; `hint` is updated.
    pub fn locate(&self, t: f64, hint: &mut usize) -> (usize, f64, f64) {
        let m = self.segs.len();
        let t = t.clamp(self.times[0], self.times[m]);
        let mut k = (*hint).min(m - 1);
        if self.times[k] > t {
            k = self
                .times
                .partition_point(|&x| x <= t)
                .saturating_sub(1)
                .min(m - 1);
        }
        while k + 1 < m && self.times[k + 1] <= t {
            k += 1;
        }
        *hint = k;
        let h = self.times[k + 1] - self.times[k];
        let tau = t - self.times[k];
        (k, tau, (tau / h).clamp(0.0, 1.0))
    }

    /// The acceleration alone at `τ` into segment `k`: bit for bit [`Interpolant::eval_with_hint`]'s.
    #[inline]
    pub fn acceleration_at(&self, k: usize, tau: f64) -> Joints {
        std::array::from_fn(|j| {
            let c = &self.segs[k][j];
            2.0 * c[2] + tau * (6.0 * c[3] + tau * (12.0 * c[4] + tau * 20.0 * c[5]))
        })
    }

    /// Segment `k`'s sums of term magnitudes per joint: bounds on its `|acceleration|` and `|jerk|`
    /// over the segment (looser than [`Interpolant::segment_peaks`], no roots to find).
    #[inline]
    pub fn term_bounds(&self, k: usize) -> (Joints, Joints) {
        let h = self.times[k + 1] - self.times[k];
        let (mut a, mut jk) = ([0.0; DOF], [0.0; DOF]);
        for j in 0..DOF {
            let c = &self.segs[k][j];
            a[j] = (2.0 * c[2]).abs()
                + h * ((6.0 * c[3]).abs() + h * ((12.0 * c[4]).abs() + h * (20.0 * c[5]).abs()));
            jk[j] = (6.0 * c[3]).abs() + h * ((24.0 * c[4]).abs() + h * (60.0 * c[5]).abs());
        }
        (a, jk)
    }

    /// Start and end times of segment `k`.
    #[inline]
    pub fn segment_span(&self, k: usize) -> (f64, f64) {
        (self.times[k], self.times[k + 1])
    }

    /// Whether every sample of segment `k`, as computed in `f64`, has `|acceleration| ≤ a_max[j]` and
    /// `|Δa / Δt| ≤ j_max[j]` between two samples in it at least `dt_min` apart, per joint. Each joint is
    /// judged by the sum of its terms' magnitudes (a bound on the cubic and the quadratic over the
    /// segment, cheap), then, where that is not enough, by the exact peaks ([`peaks`]; the mean value
    /// theorem bounds a difference quotient by the largest jerk); both plus the rounding of the samples'
    /// Horner sums (a few ulps of the sum of their terms' magnitudes, taken generously), so a sample
    /// never exceeds what was proven.
    pub fn samples_within(&self, k: usize, dt_min: f64, a_max: &Joints, j_max: &Joints) -> bool {
        let h = self.times[k + 1] - self.times[k];
        let (terms, jerk_terms) = self.term_bounds(k);
        (0..DOF).all(|j| {
            let c = &self.segs[k][j];
            let (terms, jerk_terms) = (terms[j], jerk_terms[j]);
            let round = 64.0 * f64::EPSILON * terms;
            let within = |pa: f64, pj: f64| {
                pa * (1.0 + 1e-9) + round + 1e-12 <= a_max[j]
                    && pj * (1.0 + 1e-9) + 2.0 * round / dt_min + 1e-9 <= j_max[j]
            };
            within(terms, jerk_terms) || {
                let (pa, pj) = peaks(c, h);
                within(pa, pj)
            }
        })
    }

    /// The sample times at the control rate: `0, period, 2·period, …` and the last point's time.
    pub fn control_times(&self, period: f64) -> impl Iterator<Item = f64> + '_ {
        (0..self.control_count(period)).map(move |n| self.control_time(period, n))
    }

    /// How many samples [`Interpolant::control_times`] gives.
    pub fn control_count(&self, period: f64) -> usize {
        let end = self.times[self.times.len() - 1];
        let n = (end / period).floor() as usize;
        n + 1 + usize::from((n as f64 * period) < end - 1e-12)
    }

    /// Sample `n` of [`Interpolant::control_times`] (`n < control_count`): `n·period`, or the last
    /// point's time for the sample after the last whole period.
    #[inline]
    pub fn control_time(&self, period: f64, n: usize) -> f64 {
        let end = self.times[self.times.len() - 1];
        if n <= (end / period).floor() as usize {
            n as f64 * period
        } else {
            end
        }
    }
}

/// The worst acceleration and jerk of `t`'s controller interpolation at 1 kHz ([`CONTROL_PERIOD`]), as
/// fractions of `qdd_max` and `jerk_max` (per joint; jerk as the validator's `jerks` check measures it):
/// for benchmarks and tests that report how close a timing runs to the limits.
pub fn worst_ratios(t: &Trajectory, qdd_max: &Joints, jerk_max: &Joints) -> (f64, f64) {
    let ip = Interpolant::new(t);
    let (mut wa, mut wj) = (0.0f64, 0.0f64);
    let mut hint = 0;
    let mut prev: Option<(f64, Joints)> = None;
    for time in ip.control_times(CONTROL_PERIOD) {
        let s = ip.eval_with_hint(time, &mut hint);
        for j in 0..DOF {
            wa = wa.max(s.acceleration[j].abs() / qdd_max[j]);
            if let Some((t0, a0)) = prev {
                wj = wj.max(((s.acceleration[j] - a0[j]) / (time - t0)).abs() / jerk_max[j]);
            }
        }
        prev = Some((time, s.acceleration));
    }
    (wa, wj)
}

/// The interpolant at one time.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct Sample {
    pub position: Joints,
    pub velocity: Joints,
    pub acceleration: Joints,
    /// The segment (between points `segment` and `segment + 1`) and the fraction along it.
    pub segment: usize,
    pub fraction: f64,
}

/// `t` resampled at a fixed `period` (s): points exactly `period` apart, positions, velocities and
/// accelerations of the controller's interpolant of `t` ([`Interpolant`]), consistent with each other.
/// The motion is stretched (never hurried) by the factor `⌈D / period⌉·period / D` so that its duration
/// is a whole number of periods; the endpoints are exact.
///
/// ```
/// use deft_core::trajectory::interp::resample;
/// use deft_core::trajectory::timing::min_jerk_rest_to_rest;
///
/// let start = deft_core::robot::READY;
/// let mut goal = start;
/// goal[0] += 0.5;
/// let t = min_jerk_rest_to_rest(&start, &goal, 1.2345, 64).unwrap();
/// let r = resample(&t, 0.001).unwrap();
/// assert_eq!(r.len(), 1236); // ⌈1.2345 / 0.001⌉ + 1 points
/// assert!(r.times.windows(2).all(|w| (w[1] - w[0] - 0.001).abs() < 1e-12));
/// assert_eq!((r.positions[0], r.positions[1235]), (start, goal));
/// ```
pub fn resample(t: &Trajectory, period: f64) -> Result<Trajectory, TrajectoryError> {
    let ip = Interpolant::new(t);
    let d = ip.duration();
    let steps = ((d / period) - 1e-9).ceil().max(1.0) as usize;
    let stretch = steps as f64 * period / d;
    let mut times = Vec::with_capacity(steps + 1);
    let mut pos = Vec::with_capacity(steps + 1);
    let mut vel = Vec::with_capacity(steps + 1);
    let mut acc = Vec::with_capacity(steps + 1);
    let mut hint = 0;
    for k in 0..=steps {
        let tk = k as f64 * period;
        let s = ip.eval_with_hint(tk / stretch, &mut hint);
        times.push(tk);
        pos.push(s.position);
        vel.push(s.velocity.map(|v| v / stretch));
        acc.push(s.acceleration.map(|a| a / (stretch * stretch)));
    }
    pos[0] = t.positions[0];
    pos[steps] = t.positions[t.len() - 1];
    Trajectory::new(times, pos, Some(vel), Some(acc))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn quintic_segments_meet_their_end_conditions_and_peaks_bound_samples() {
        let c = quintic(0.1, -0.3, 2.0, 0.4, 0.5, -1.0, 0.2);
        let [q, v, a, _] = eval(&c, 0.2);
        assert!((q - 0.4).abs() < 1e-12 && (v - 0.5).abs() < 1e-12 && (a + 1.0).abs() < 1e-9);
        let (pa, pj) = peaks(&c, 0.2);
        let (mut sa, mut sj) = (0.0f64, 0.0f64);
        for k in 0..=2000 {
            let [_, _, a, j] = eval(&c, 0.2 * k as f64 / 2000.0);
            sa = sa.max(a.abs());
            sj = sj.max(j.abs());
        }
        assert!(pa >= sa - 1e-9 && pa <= sa * (1.0 + 1e-4), "{pa} vs {sa}");
        assert!(pj >= sj - 1e-9 && pj <= sj * (1.0 + 1e-4), "{pj} vs {sj}");
    }

    #[test]
    fn the_interpolation_follows_the_given_derivatives() {
        let times = vec![0.0, 0.5, 1.0];
        let pos = vec![[0.0; DOF], [0.5; DOF], [1.0; DOF]];
        let vel = vec![[0.0; DOF], [1.0; DOF], [0.0; DOF]];
        let t = Trajectory::new(times.clone(), pos.clone(), Some(vel.clone()), None).unwrap();
        assert_eq!(Interpolation::of(&t), Interpolation::Cubic);
        let t2 = Trajectory::new(times.clone(), pos.clone(), None, None).unwrap();
        assert_eq!(Interpolation::of(&t2), Interpolation::QuinticEstimated);
        let acc = vec![[0.0; DOF]; 3];
        let t3 = Trajectory::new(times, pos, Some(vel), Some(acc)).unwrap();
        let ip = Interpolant::new(&t3);
        assert_eq!(ip.kind(), Interpolation::Quintic);
        let mut hint = 0;
        let s = ip.eval_with_hint(0.5, &mut hint);
        assert!((s.position[0] - 0.5).abs() < 1e-12 && (s.velocity[3] - 1.0).abs() < 1e-12);
        assert_eq!(ip.control_times(0.001).count(), 1001);
    }
}
