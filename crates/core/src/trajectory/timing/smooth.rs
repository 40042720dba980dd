//! Jerk limiting and the controller's points: a rest-to-rest motion whose acceleration jumps (the
//! bang–bang time-optimal profile, a blended path's curvature changes) is averaged over a short moving
//! window, and the result is sampled at points placed so that the controller's quintic interpolation
//! through them ([`deft_core::trajectory::interp`]) stays within the acceleration and jerk limits.
//!
//! # The moving average
//!
//! `q_f(t) = (1/T)·∫_{t−T}^{t} q(τ) dτ` with `q` held at its ends outside `[0, D]` (Biagiotti &
//! Melchiorri's FIR smoothing of a trajectory). Then `q̇_f(t) = (q(t) − q(t−T))/T`,
//! `q̈_f(t) = (q̇(t) − q̇(t−T))/T` and `q⃛_f(t) = (q̈(t) − q̈(t−T))/T`, so:
//!
//! - every velocity, acceleration and position of `q_f` is an average of the original's: asymmetric and
//!   one-sided velocity ranges, `|q̈| ≤ A`, ξ's position boxes and monotone joints all survive;
//! - `|q⃛_f| ≤ 2A/T` per joint: with `T = max_j 2·A_j / (κ·J_j)` the jerk stays within `κ` of the limit
//!   ([`JERK_USE`]), and the acceleration is continuous;
//! - it starts and ends at rest with zero acceleration, endpoints exact; it lasts `D + T`;
//! - it leaves the original path by at most about `A·T²/24` per joint (about 0.03 mrad for the Panda:
//!   the corners of the bang–bang profile are rounded in time, not in space), which the validator checks
//!   like any other deviation.
//!
//! Against a jerk-limited time optimum (Ruckig, rest to rest) the window costs `T − A/J` (a few ms per
//! motion); against the acceleration-limited optimum `T`.
//!
//! The position integral is taken piece by piece of the original between its breakpoints (where its
//! acceleration may jump): in closed form where the motion has one (`Motion::integral`: the
//! time-optimal profile, quartic in t per grid interval), else Gauss–Legendre with the motion's own
//! rule (`Motion::QUADRATURE`: five points, within rounding for minimum jerk, degree 10 per path
//! piece, intervals ≤ T).
//!
//! # The points
//!
//! [`sample_for_controller`] starts from uniformly spaced points and splits every segment whose quintic
//! (through the motion's exact positions, velocities and accelerations at its ends) exceeds the
//! acceleration limit or [`JERK_USE_INTERPOLATED`] of the jerk limit, leaves the motion by more than
//! [`MAX_INTERPOLATION_DEVIATION`], or whose points' central differences disagree with their velocities
//! ([`CONSISTENCY_ABS`], [`CONSISTENCY_REL`]), until none does (or [`MAX_POINTS`]).

// Joint-indexed loops over several parallel arrays read clearer with an index.
#![allow(clippy::needless_range_loop)]

use super::{JointLimits, TimingError, uniform_times};
use crate::robot::{DOF, Joints};
use crate::trajectory::Trajectory;
use crate::trajectory::interp::{peaks, quintic};

/// Fraction of the jerk limit the moving average is designed for (`T = 2A/(κJ)`): the rest is left to
/// the controller's interpolation between the points.
pub const JERK_USE: f64 = 0.5;
/// Fraction of the acceleration limit the time-optimal motion is planned with before it is averaged:
/// the quintic between two points may then exceed the motion's own peak by 1 % before a segment is
/// split (at 0.999 of the limit a jerk-limited DEFT sample needed ~8 points per 100 ms).
pub const ACCELERATION_USE: f64 = 0.99;
/// Fraction of the jerk limit that the quintic between two points may reach before the segment is split.
pub const JERK_USE_INTERPOLATED: f64 = 0.9;
/// Largest distance (rad, per joint) between a segment's quintic and the motion at the segment's middle.
pub const MAX_INTERPOLATION_DEVIATION: f64 = 1e-4;
/// Central difference vs velocity at a point: absolute part, rad/s (half the validator's default).
pub const CONSISTENCY_ABS: f64 = 0.05;
/// Central difference vs velocity at a point: relative part (half the validator's default).
pub const CONSISTENCY_REL: f64 = 0.05;
/// Most points [`sample_for_controller`] places.
pub const MAX_POINTS: usize = 4096;
/// Most splitting rounds.
const MAX_ROUNDS: usize = 16;

/// Gauss–Legendre nodes and weights on [−1, 1], 5 points (exact to degree 9).
pub(super) const GAUSS_5: [(f64, f64); 5] = [
    (0.0, 0.568_888_888_888_888_9),
    (-0.538_469_310_105_683_1, 0.478_628_670_499_366_5),
    (0.538_469_310_105_683_1, 0.478_628_670_499_366_5),
    (-0.906_179_845_938_664, 0.236_926_885_056_189_1),
    (0.906_179_845_938_664, 0.236_926_885_056_189_1),
];

/// Gauss–Legendre nodes and weights on [−1, 1], 3 points (exact to degree 5): ±√(3/5) weighted 5/9,
/// 0 weighted 8/9.
pub(super) const GAUSS_3: [(f64, f64); 3] = [
    (0.0, 0.888_888_888_888_888_8),
    (-0.774_596_669_241_483_4, 0.555_555_555_555_555_6),
    (0.774_596_669_241_483_4, 0.555_555_555_555_555_6),
];

/// A continuous rest-to-rest motion on `[0, duration]`.
pub(super) trait Motion {
    fn duration(&self) -> f64;
    /// Position, velocity and acceleration at `t ∈ [0, duration]`; `hint` speeds up nearby calls.
    fn eval(&self, t: f64, hint: &mut usize) -> (Joints, Joints, Joints);
    /// The position alone, bit for bit `eval`'s (a motion can skip its derivatives).
    fn position(&self, t: f64, hint: &mut usize) -> Joints {
        self.eval(t, hint).0
    }
    /// Sorted times in `[0, duration]` (both included) between which the motion is smooth.
    fn breakpoints(&self) -> &[f64];
    /// The Gauss–Legendre rule the averaging integrates one smooth piece with: the fewest points that
    /// are exact for the motion's positions between two breakpoints (every point is a position
    /// evaluation, most of the averaging's cost).
    const QUADRATURE: &'static [(f64, f64)];
    /// `∫_{lo}^{hi} (q − start)` over one smooth piece (`0 ≤ lo < hi ≤ duration`, no breakpoint
    /// strictly inside) in closed form, where the motion has one (`None`: the averaging integrates
    /// with [`Motion::QUADRATURE`]). A joint that never moves must integrate to exactly zero.
    fn integral(&self, _lo: f64, _hi: f64, _hint: &mut usize) -> Option<Joints> {
        None
    }
    fn start(&self) -> Joints;
    fn end(&self) -> Joints;
}

/// The moving-average window for `limits`: `max_j 2·qdd_max_j / (JERK_USE·jerk_max_j)`; `None` when no
/// joint has a finite jerk limit.
pub fn jerk_window(limits: &JointLimits) -> Option<f64> {
    let w = (0..DOF)
        .filter(|&j| limits.jerk_max[j].is_finite())
        .map(|j| 2.0 * limits.qdd_max[j] / (JERK_USE * limits.jerk_max[j]))
        .fold(0.0, f64::max);
    (w > 0.0).then_some(w)
}

/// `m` averaged over a moving window of `window` s (module documentation): lasts `D + window`.
pub(super) struct Averaged<'m, M: Motion> {
    m: &'m M,
    window: f64,
}

impl<'m, M: Motion> Averaged<'m, M> {
    pub(super) fn new(m: &'m M, window: f64) -> Self {
        Averaged { m, window }
    }

    pub(super) fn duration(&self) -> f64 {
        self.m.duration() + self.window
    }

    /// The original at `t`, held at its ends outside `[0, D]`.
    fn at(&self, t: f64, hint: &mut usize) -> (Joints, Joints, Joints) {
        let d = self.m.duration();
        if t <= 0.0 {
            (self.m.start(), [0.0; DOF], [0.0; DOF])
        } else if t >= d {
            (self.m.end(), [0.0; DOF], [0.0; DOF])
        } else {
            self.m.eval(t, hint)
        }
    }

    /// The original's position at `t`, held at its ends outside `[0, D]` ([`Averaged::at`]'s q).
    fn position_at(&self, t: f64, hint: &mut usize) -> Joints {
        let d = self.m.duration();
        if t <= 0.0 {
            self.m.start()
        } else if t >= d {
            self.m.end()
        } else {
            self.m.position(t, hint)
        }
    }

    /// `∫_{lo}^{hi} (q − q_start)` (lo < hi, within one smooth piece or outside `[0, D]`). Relative to
    /// the start so that a joint that never moves (a locked joint) averages to exactly its angle.
    fn integral_piece(&self, lo: f64, hi: f64, hint: &mut usize) -> Joints {
        let q0 = self.m.start();
        let d = self.m.duration();
        if hi <= 0.0 {
            return [0.0; DOF];
        }
        if lo >= d {
            let q1 = self.m.end();
            return std::array::from_fn(|j| (hi - lo) * (q1[j] - q0[j]));
        }
        if let Some(s) = self.m.integral(lo, hi, hint) {
            return s;
        }
        let (c, r) = (0.5 * (lo + hi), 0.5 * (hi - lo));
        let mut s = [0.0; DOF];
        for &(x, w) in M::QUADRATURE {
            let q = self.position_at(c + r * x, hint);
            for j in 0..DOF {
                s[j] += w * r * (q[j] - q0[j]);
            }
        }
        s
    }

    /// Position, velocity, acceleration of the averaged motion at `t ∈ [0, D + T]`. `hint` holds the
    /// window's two ends' places in the motion (`t − T` and `t`): each follows its end from call to
    /// call, so increasing times walk forward instead of searching (any hints give the same answer).
    pub(super) fn eval(&self, t: f64, hint: &mut [usize; 2]) -> (Joints, Joints, Joints) {
        let tw = self.window;
        let (lo, hi) = (t - tw, t);
        let [h_lo, h_hi] = hint;
        let (q_lo, v_lo, _) = self.at(lo, h_lo);
        let h0 = *h_lo;
        let (q_hi, v_hi, _) = self.at(hi, h_hi);
        let v: Joints = std::array::from_fn(|j| (q_hi[j] - q_lo[j]) / tw);
        let a: Joints = std::array::from_fn(|j| (v_hi[j] - v_lo[j]) / tw);
        // ∫ over [lo, hi], split at 0, D and the breakpoints inside, in ascending order: 0 comes
        // before every breakpoint and D after (they lie in [0, D]), so the cuts need no sorting and
        // no buffer (an equal cut, a zero-width piece, is skipped).
        let d = self.m.duration();
        let bps = self.m.breakpoints();
        let first = bps.partition_point(|&b| b <= lo);
        let inside = |x: f64| x > lo && x < hi;
        let cuts = inside(0.0)
            .then_some(0.0)
            .into_iter()
            .chain(bps[first..].iter().copied().take_while(|&b| b < hi))
            .chain(inside(d).then_some(d))
            .chain(std::iter::once(hi));
        let mut s = [0.0; DOF];
        let mut h1 = h0;
        let mut prev = lo;
        for cut in cuts {
            if cut > prev {
                let p = self.integral_piece(prev, cut, &mut h1);
                for j in 0..DOF {
                    s[j] += p[j];
                }
                prev = cut;
            }
        }
        let q0 = self.m.start();
        (std::array::from_fn(|j| q0[j] + s[j] / tw), v, a)
    }
}

/// One point of the output: time, position, velocity, acceleration.
type Point = (f64, Joints, Joints, Joints);

/// The averaged motion sampled for the controller (module documentation): at least `n_min` points,
/// exact endpoints at rest. `limits` are the limits the quintic between points must respect.
pub(super) fn sample_for_controller<M: Motion>(
    f: &Averaged<'_, M>,
    n_min: usize,
    limits: &JointLimits,
) -> Result<Trajectory, TimingError> {
    let total = f.duration();
    let mut hint = [0; 2];
    let point = |t: f64, hint: &mut [usize; 2]| -> Point {
        let (q, v, a) = f.eval(t, hint);
        (t, q, v, a)
    };
    let mut pts: Vec<Point> = uniform_times(total, n_min.max(2))
        .into_iter()
        .map(|t| point(t, &mut hint))
        .collect();
    let last = pts.len() - 1;
    pts[0] = (0.0, f.m.start(), [0.0; DOF], [0.0; DOF]);
    pts[last] = (total, f.m.end(), [0.0; DOF], [0.0; DOF]);
    // Per segment, once computed: whether its quintic breaks a limit or leaves the motion, and the
    // motion's point at its middle (where a split puts the new point). A segment that is not split
    // keeps both for the next round: its ends, so its quintic and its middle, are unchanged, and
    // only the new halves are evaluated again (the same answer as checking every segment every
    // round, at a fraction of the averaged motion's evaluations).
    let mut checked: Vec<Option<(bool, Point)>> = vec![None; pts.len() - 1];
    for _ in 0..MAX_ROUNDS {
        let n = pts.len();
        let mut bad = vec![false; n - 1];
        // Central differences against the velocities.
        for k in 1..n - 1 {
            let (t0, q0, ..) = pts[k - 1];
            let (t1, q1, v1, _) = pts[k];
            let (t2, q2, ..) = pts[k + 1];
            let (h0, h1) = (t1 - t0, t2 - t1);
            for j in 0..DOF {
                let c =
                    (h0 * h0 * (q2[j] - q1[j]) + h1 * h1 * (q1[j] - q0[j])) / (h0 * h1 * (h0 + h1));
                if (v1[j] - c).abs() > CONSISTENCY_ABS + CONSISTENCY_REL * c.abs() {
                    bad[k - 1] = true;
                    bad[k] = true;
                }
            }
        }
        // Every segment's quintic: peaks and deviation at the middle.
        let mut hint = [0; 2];
        for k in 0..n - 1 {
            let (quintic_bad, _) = *checked[k].get_or_insert_with(|| {
                let (t0, q0, v0, a0) = pts[k];
                let (t1, q1, v1, a1) = pts[k + 1];
                let h = t1 - t0;
                let mid = point(0.5 * (t0 + t1), &mut hint);
                let mut out = false;
                for j in 0..DOF {
                    let c = quintic(q0[j], v0[j], a0[j], q1[j], v1[j], a1[j], h);
                    let (pa, pj) = peaks(&c, h);
                    let x = 0.5 * h;
                    let qm = c[0] + x * (c[1] + x * (c[2] + x * (c[3] + x * (c[4] + x * c[5]))));
                    if pa > limits.qdd_max[j]
                        || pj > JERK_USE_INTERPOLATED * limits.jerk_max[j]
                        || (qm - mid.1[j]).abs() > MAX_INTERPOLATION_DEVIATION
                    {
                        out = true;
                    }
                }
                (out, mid)
            });
            bad[k] |= quintic_bad;
        }
        let splits = bad.iter().filter(|&&b| b).count();
        if splits == 0 || n + splits > MAX_POINTS {
            break;
        }
        let mut next = Vec::with_capacity(n + splits);
        let mut next_checked = Vec::with_capacity(n - 1 + splits);
        for k in 0..n - 1 {
            next.push(pts[k]);
            match checked[k] {
                Some((_, mid)) if bad[k] => {
                    next.push(mid);
                    next_checked.extend([None, None]);
                }
                c => next_checked.push(c),
            }
        }
        next.push(pts[n - 1]);
        pts = next;
        checked = next_checked;
    }
    // Joints with a one-sided velocity range: the average of a monotone motion is monotone, exactly
    // so after rounding too (the quadrature's last bits).
    for j in 0..DOF {
        let (lo, hi) = (limits.qd_min[j], limits.qd_max[j]);
        if lo >= 0.0 || hi <= 0.0 {
            let end = pts[pts.len() - 1].1[j];
            for k in 1..pts.len() - 1 {
                let prev = pts[k - 1].1[j];
                let q = &mut pts[k].1[j];
                *q = if lo >= 0.0 {
                    q.max(prev).min(end)
                } else {
                    q.min(prev).max(end)
                };
                let v = &mut pts[k].2[j];
                *v = v.clamp(lo, hi);
            }
        }
    }
    let (mut times, mut pos, mut vel, mut acc) = (
        Vec::with_capacity(pts.len()),
        Vec::with_capacity(pts.len()),
        Vec::with_capacity(pts.len()),
        Vec::with_capacity(pts.len()),
    );
    for (t, q, v, a) in pts {
        times.push(t);
        pos.push(q);
        vel.push(v);
        acc.push(a);
    }
    Ok(Trajectory::new(times, pos, Some(vel), Some(acc))?)
}
