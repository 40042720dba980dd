//! Minimum-jerk timings: rest to rest between two configurations, along a blended multi-waypoint path,
//! and the shortest such timing within the limits.

// Joint-indexed loops over several parallel arrays read clearer with an index.
#![allow(clippy::needless_range_loop)]

use super::{
    BlendedPath, JointLimits, TimingError, check_duration, check_finite, check_samples, stationary,
    sub, uniform_times,
};
use crate::robot::{DOF, Joints};
use crate::trajectory::Trajectory;

/// Peak speed of a rest-to-rest minimum-jerk profile divided by its mean speed (at τ = ½: 30/16).
pub const MIN_JERK_PEAK_RATIO: f64 = 1.875;
/// Samples of the unit-time minimum-jerk profile used to find its peak velocity and acceleration.
const MIN_JERK_PEAK_SAMPLES: usize = 4096;
/// Margin on [`min_jerk_min_duration`] for the sampled peak (relative).
const MIN_JERK_PEAK_MARGIN: f64 = 1e-3;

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

/// A positive duration, at least 2 samples, at least 2 waypoints.
fn check_path_args(path: &[Joints], duration: f64, n_points: usize) -> Result<(), TimingError> {
    check_duration(duration)?;
    check_samples(n_points)?;
    if path.len() < 2 {
        return Err(TimingError::TooFewWaypoints {
            input: path.len(),
            required: 2,
        });
    }
    Ok(())
}

/// Minimum-jerk timing of a multi-waypoint path, rest to rest: the [`BlendedPath`] through `path`
/// (corner radii as large as the segments allow) traversed with the quintic profile
/// `u(t) = L·s(t/T)`. Continuous velocity, zero velocity and acceleration at both ends; sampled at
/// `n_points` uniform times with analytic velocities and accelerations. The first and last samples are
/// exactly the first and last waypoints; interior waypoints at corners are cut (see the documentation of
/// [`timing`](super)).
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
    check_path_args(path, duration, n_points)?;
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

/// [`min_jerk_path_with`] made executable under `limits`' jerk limit: the minimum-jerk motion over
/// `duration − T` averaged over the window `T` of [`super::jerk_window`] (continuous acceleration
/// through the blends, whose curvature jumps), `duration` s in all, sampled where the controller's
/// quintic interpolation needs points (at least `n_points`). Without a finite jerk limit (or when
/// `duration` is not longer than the window) it is [`min_jerk_path_with`].
pub fn min_jerk_path_limited(
    path: &[Joints],
    duration: f64,
    n_points: usize,
    max_blend: f64,
    limits: &JointLimits,
) -> Result<Trajectory, TimingError> {
    let Some(w) = super::jerk_window(limits).filter(|&w| w < 0.5 * duration) else {
        return min_jerk_path_with(path, duration, n_points, max_blend);
    };
    check_path_args(path, duration, n_points)?;
    check_finite(path)?;
    let bp = BlendedPath::new(path, max_blend)?;
    if bp.pieces.is_empty() {
        return stationary(&bp.start, duration, n_points);
    }
    let motion = MinJerkMotion::new(&bp, duration - w);
    let averaged = super::smooth::Averaged::new(&motion, w);
    super::smooth::sample_for_controller(&averaged, n_points, limits)
}

/// The minimum-jerk traversal of a blended path as a continuous motion: breakpoints where it crosses
/// from one piece to the next.
struct MinJerkMotion<'a> {
    bp: &'a BlendedPath,
    duration: f64,
    breakpoints: Vec<f64>,
}

impl<'a> MinJerkMotion<'a> {
    fn new(bp: &'a BlendedPath, duration: f64) -> Self {
        let l = bp.length;
        let mut breakpoints = vec![0.0];
        for p in bp.pieces.iter().skip(1) {
            // s(τ) is increasing on [0, 1]: bisect L·s(τ) = u0.
            let (mut lo, mut hi) = (0.0f64, 1.0f64);
            for _ in 0..60 {
                let mid = 0.5 * (lo + hi);
                if l * min_jerk_profile(mid).0 < p.u0 {
                    lo = mid;
                } else {
                    hi = mid;
                }
            }
            breakpoints.push(0.5 * (lo + hi) * duration);
        }
        breakpoints.push(duration);
        MinJerkMotion {
            bp,
            duration,
            breakpoints,
        }
    }
}

impl super::smooth::Motion for MinJerkMotion<'_> {
    /// Degree 10 per path piece (a quintic time law through a quadratic piece): five points, within
    /// rounding for intervals no longer than the window.
    const QUADRATURE: &'static [(f64, f64)] = &super::smooth::GAUSS_5;

    fn duration(&self) -> f64 {
        self.duration
    }

    fn eval(&self, t: f64, hint: &mut usize) -> (Joints, Joints, Joints) {
        let d = self.duration;
        let l = self.bp.length;
        let (s, ds, dds) = min_jerk_profile((t / d).clamp(0.0, 1.0));
        let (q, dq, ddq) = self.bp.eval_with_hint(l * s, hint);
        let ud = l * ds / d;
        let udd = l * dds / (d * d);
        (
            q,
            std::array::from_fn(|j| dq[j] * ud),
            std::array::from_fn(|j| ddq[j] * ud * ud + dq[j] * udd),
        )
    }

    fn breakpoints(&self) -> &[f64] {
        &self.breakpoints
    }

    fn start(&self) -> Joints {
        self.bp.start
    }

    fn end(&self) -> Joints {
        self.bp.end
    }
}

/// Smallest duration at which [`min_jerk_path`] of `path` keeps every joint within its velocity range
/// `[qd_min, qd_max]` and `|q̈| ≤ qdd_max` of `limits` (found on a dense sampling of the profile, plus 0.1 %). For two waypoints this is
/// `max_j max(1.875·|Δ_j|/v_j, sqrt(5.7735·|Δ_j|/a_j))`. Returns 0 for a path of zero length.
pub fn min_jerk_min_duration(path: &[Joints], limits: &JointLimits) -> Result<f64, TimingError> {
    min_jerk_min_duration_with(path, limits, f64::INFINITY)
}

/// [`min_jerk_min_duration`] for [`min_jerk_path_with`]'s `max_blend`.
pub fn min_jerk_min_duration_with(
    path: &[Joints],
    limits: &JointLimits,
    max_blend: f64,
) -> Result<f64, TimingError> {
    limits.check()?;
    if path.len() < 2 {
        return Err(TimingError::TooFewWaypoints {
            input: path.len(),
            required: 2,
        });
    }
    let bp = BlendedPath::new(path, max_blend)?;
    limits.check_directions(path)?;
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
                let lim = limits.side(j, v);
                tv = tv.max(v.abs() / lim);
            }
            let a = ddq[j] * ud * ud + dq[j] * udd;
            ta2 = ta2.max(a.abs() / limits.qdd_max[j]);
        }
    }
    Ok(tv.max(ta2.sqrt()) * (1.0 + MIN_JERK_PEAK_MARGIN))
}
