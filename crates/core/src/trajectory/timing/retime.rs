//! Time-optimal retiming (the phase-plane method of the [`timing`](super) module documentation):
//! the grid along the blended path, the per-interval constraints, the backward (brakable) and forward
//! (accelerate) passes, and the resampling at uniform times.

// Joint-indexed loops over several parallel arrays read clearer with an index.
#![allow(clippy::needless_range_loop)]

use super::blend::{Piece, Shape};
use super::smooth;
use super::{
    BlendedPath, DQ_ZERO, JointLimits, STATIONARY_DURATION, TimingError, check_duration,
    check_samples, stationary, uniform_times,
};
use crate::robot::{DOF, Joints};
use crate::trajectory::Trajectory;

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

/// Options of [`retime_time_optimal`]: the duration bound, the output sampling, and how the path is
/// blended and gridded.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RetimeOptions {
    /// Refuse a timing longer than this, s ([`TimingError::ExceedsMaxDuration`] with the minimal
    /// time); it also caps the duration of a stationary path (default: none).
    pub max_duration: Option<f64>,
    /// Samples of the output, at uniform times (default: as many as the input positions).
    pub n_points: Option<usize>,
    /// Cap on the corner blend radius, rad (default: as large as the segments allow).
    pub max_blend: f64,
    /// Target number of grid intervals over the whole path (default 400); every blend gets at least
    /// 1 to 16, by how sharply it turns. The acceleration limits hold exactly whatever the grid; a
    /// finer grid places the switches of the bang–bang profile more precisely (400 is within about
    /// 0.5 % of the optimum) and tracks the velocity limit more closely inside blends.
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
            max_duration: None,
            n_points: None,
            max_blend: f64::INFINITY,
            grid_intervals: 400,
            limit_fraction: 0.999,
            derivatives: Derivatives::FromSamples,
        }
    }
}
/// Most intervals a blend is given whatever its length (more when the grid's spacing asks for more):
/// the count that kept the velocity inside a sharply turning blend's intervals within the limits (four
/// let it overshoot by 4 % on wiggly DEFT samples).
const MAX_BLEND_MIN_INTERVALS: usize = 16;
/// How far, at most, dq/du turns over one interval of a blend that gets fewer than
/// [`MAX_BLEND_MIN_INTERVALS`] (rad, the norm of its change): a blend turning 0.25 rad or more keeps
/// all 16, a gentle one as few as 1 (the velocity cap is enforced at the nodes, and between them it
/// moves with dq/du). A Cartesian line's 64 waypoints are ~60 blends of ~0.01 rad each: 16 intervals
/// apiece made their grid ~1,000 intervals against the 400 the spacing asks for, and the timing's
/// cost follows the intervals.
const BLEND_TURN_PER_INTERVAL: f64 = 1.0 / 64.0;

/// The fewest intervals of the blend `p`: enough that none turns dq/du by more than
/// [`BLEND_TURN_PER_INTERVAL`], at least 1, at most [`MAX_BLEND_MIN_INTERVALS`].
fn blend_intervals(p: &Piece) -> usize {
    // dq/du is linear along a blend: its change is the difference of its two ends'.
    let (d0, d1) = (p.velocity(0.0), p.velocity(p.len));
    let turn = (0..DOF)
        .map(|j| (d1[j] - d0[j]) * (d1[j] - d0[j]))
        .sum::<f64>()
        .sqrt();
    let n = (turn / BLEND_TURN_PER_INTERVAL).ceil();
    // `n` is finite and ≥ 0 (a blend has len > 0); NaN falls to 16 too.
    if n.is_finite() && n < MAX_BLEND_MIN_INTERVALS as f64 {
        (n as usize).max(1)
    } else {
        MAX_BLEND_MIN_INTERVALS
    }
}
mod bounds;
use bounds::IntervalBounds;

/// Time-optimal retiming of the path through `positions`, rest to rest, under `limits`: per-joint
/// velocity ranges `[qd_min, qd_max]` (asymmetric and one-sided ranges honoured: a joint whose range is
/// `[0, v]` never moves negative), symmetric acceleration limits `qdd_max` and, when `jerk_max` is
/// finite, the jerk limits. The path is the [`BlendedPath`] through the waypoints (endpoints exact;
/// corners cut as documented in the [`timing`](super) module docs). Positions must already be monotone
/// on one-sided joints ([`project_one_sided`](super::project_one_sided)), otherwise
/// [`TimingError::WrongDirection`].
///
/// With a jerk limit (the robot's nominal limits have one) the phase-plane optimum is averaged over
/// the window of [`super::jerk_window`] (the `smooth` module: continuous acceleration, jerk within
/// [`super::JERK_USE`] of the limit, the window's few ms longer) and sampled at
/// [`RetimeOptions::n_points`] uniform times *or more*: a segment whose controller quintic would leave
/// the limits is split ([`super::JERK_USE_INTERPOLATED`]); the derivatives are the exact ones of the
/// averaged motion. Without one, the optimum itself at `n_points` uniform times, its velocities and
/// accelerations chosen by [`RetimeOptions::derivatives`].
///
/// Returns [`TimingError::ExceedsMaxDuration`] with the minimal time when it exceeds
/// [`RetimeOptions::max_duration`].
///
/// # Examples
///
/// ```
/// use deft_core::robot::Robot;
/// use deft_core::trajectory::timing::{JointLimits, RetimeOptions, TimingError, retime_time_optimal};
///
/// let robot = Robot::panda().unwrap();
/// let mut limits = JointLimits::nominal(&robot.limits);
/// // Joint 1 slowed to 0.2 rad/s, and allowed to move forward only.
/// (limits.qd_min[0], limits.qd_max[0]) = (0.0, 0.2);
/// let start = deft_core::robot::READY;
/// let mut goal = start;
/// goal[0] += 0.5;
/// goal[3] += 0.3;
/// let opts = RetimeOptions {
///     max_duration: Some(5.0),
///     n_points: Some(64),
///     ..RetimeOptions::default()
/// };
/// let t = retime_time_optimal(&[start, goal], &limits, &opts).unwrap();
/// assert!(t.len() >= 64); // more points where the controller's quintic needs them
/// assert_eq!((t.positions[0], *t.positions.last().unwrap()), (start, goal));
/// // The slowed joint sets the pace: 0.5 rad at 0.2 rad/s, plus a little to speed up and stop.
/// assert!(t.duration() > 2.5 && t.duration() < 2.7, "{}", t.duration());
/// assert!(t.velocities.unwrap().iter().all(|v| v[0] >= 0.0 && v[0] <= 0.2));
///
/// // A bound below the minimal time is an error carrying it.
/// let hurried = RetimeOptions { max_duration: Some(2.0), ..opts };
/// let err = retime_time_optimal(&[start, goal], &limits, &hurried).unwrap_err();
/// assert!(matches!(err, TimingError::ExceedsMaxDuration { joint: 0, .. }));
/// ```
pub fn retime_time_optimal(
    positions: &[Joints],
    limits: &JointLimits,
    opts: &RetimeOptions,
) -> Result<Trajectory, TimingError> {
    if positions.len() < 2 {
        return Err(TimingError::TooFewWaypoints {
            input: positions.len(),
            required: 2,
        });
    }
    let n_out = opts.n_points.unwrap_or(positions.len());
    check_samples(n_out)?;
    let max_duration = opts.max_duration;
    if let Some(d) = max_duration {
        check_duration(d)?;
    }
    limits.check()?;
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
    limits.check_directions(positions)?;
    if bp.pieces.is_empty() {
        let d = max_duration.map_or(STATIONARY_DURATION, |m| m.min(STATIONARY_DURATION));
        return stationary(&bp.start, d, n_out);
    }
    // Jerk limited: the averaged motion leaves a little of the acceleration limit to the controller's
    // quintic between its points (`smooth::ACCELERATION_USE`), or the points would crowd wherever the
    // profile sits at the limit.
    let acc_frac = if smooth::jerk_window(limits).is_some() {
        frac * smooth::ACCELERATION_USE
    } else {
        frac
    };
    let used = JointLimits {
        qd_min: std::array::from_fn(|j| limits.qd_min[j] * frac),
        qd_max: std::array::from_fn(|j| limits.qd_max[j] * frac),
        qdd_max: std::array::from_fn(|j| limits.qdd_max[j] * acc_frac),
        jerk_max: limits.jerk_max,
    };
    let grid = Grid::new(&bp, opts.grid_intervals);
    let profile = Profile::fastest(&grid, &used, bp.length)?;
    let total = profile.duration();
    if let Some(md) = max_duration
        && total > md
    {
        let (joint, joint_alone) = slowest_joint(positions, limits);
        return Err(TimingError::ExceedsMaxDuration {
            required: total,
            max_duration: md,
            joint,
            joint_alone,
        });
    }
    // Jerk limited: the profile averaged over a short window (`smooth`), sampled where the
    // controller's quintic interpolation needs points.
    if let Some(w) = smooth::jerk_window(&used) {
        if let Some(md) = max_duration
            && total + w > md
        {
            let (joint, joint_alone) = slowest_joint(positions, limits);
            return Err(TimingError::ExceedsMaxDuration {
                required: total + w,
                max_duration: md,
                joint,
                joint_alone,
            });
        }
        let motion = ProfileMotion {
            profile: &profile,
            bp: &bp,
            grid: &grid,
        };
        let averaged = smooth::Averaged::new(&motion, w);
        return smooth::sample_for_controller(&averaged, n_out, limits);
    }
    let t = profile.sample(&bp, &grid, n_out)?;
    Ok(match opts.derivatives {
        Derivatives::Analytic => t,
        Derivatives::FromSamples => t.with_derived_derivatives(),
    })
}

/// The time-optimal motion as a continuous [`smooth::Motion`]: breakpoints at the grid nodes (within
/// an interval the path acceleration is constant and the joint positions are quartic in t).
struct ProfileMotion<'a> {
    profile: &'a Profile,
    bp: &'a BlendedPath,
    grid: &'a Grid,
}

impl ProfileMotion<'_> {
    /// The grid interval at time `t`, searching from `hint` (updated to it).
    #[inline]
    fn interval(&self, t: f64, hint: &mut usize) -> usize {
        let ts = &self.profile.ts;
        let m = self.profile.accs.len();
        let mut i = (*hint).min(m - 1);
        if ts[i] > t {
            i = ts.partition_point(|&x| x <= t).saturating_sub(1).min(m - 1);
        }
        while i + 1 < m && ts[i + 1] <= t {
            i += 1;
        }
        *hint = i;
        i
    }

    /// At time `t`: the grid interval, the path parameter u, u̇ and ü.
    #[inline]
    fn at(&self, t: f64, hint: &mut usize) -> (usize, f64, f64, f64) {
        let p = self.profile;
        let (accs, ts, us) = (&p.accs, &p.ts, &self.grid.us);
        let i = self.interval(t, hint);
        let sd0 = p.sds[i];
        let a = accs[i];
        let tau = (t - ts[i]).clamp(0.0, ts[i + 1] - ts[i]);
        let u = (us[i] + sd0 * tau + 0.5 * a * tau * tau).clamp(us[i], us[i + 1]);
        let sd = (sd0 + a * tau).max(0.0);
        (i, u, sd, a)
    }
}

impl smooth::Motion for ProfileMotion<'_> {
    /// Within a grid interval u(t) is quadratic and q(u) is at most quadratic (one path piece), so
    /// q(t) is a quartic: three points are exact (the averaging uses the closed form,
    /// `ProfileMotion::integral`; the tests check one against the other).
    const QUADRATURE: &'static [(f64, f64)] = &smooth::GAUSS_3;

    fn duration(&self) -> f64 {
        self.profile.duration()
    }

    fn eval(&self, t: f64, hint: &mut usize) -> (Joints, Joints, Joints) {
        let (i, u, sd, a) = self.at(t, hint);
        // The interval's piece as the hint (u may sit on the next piece's first node: the lookup
        // moves on; any hint gives the same piece).
        let mut bh = self.grid.piece[i];
        let (q, dq, ddq) = self.bp.eval_with_hint(u, &mut bh);
        (
            q,
            std::array::from_fn(|j| dq[j] * sd),
            std::array::from_fn(|j| ddq[j] * sd * sd + dq[j] * a),
        )
    }

    fn position(&self, t: f64, hint: &mut usize) -> Joints {
        let (i, u, _, _) = self.at(t, hint);
        let mut bh = self.grid.piece[i];
        self.bp.position_with_hint(u, &mut bh)
    }

    fn breakpoints(&self) -> &[f64] {
        &self.profile.ts
    }

    /// In closed form: within grid interval `i`, λ = (u − u0)/len on the interval's piece is the
    /// quadratic `l0 + l1·τ + l2·τ²` of τ = t − tᵢ, and q is linear (a line) or quadratic (a blend)
    /// in λ, so the integral is a polynomial's. Three position evaluations of the Gauss rule cost
    /// more than the whole formula, and the averaging integrates every interval of the motion.
    fn integral(&self, lo: f64, hi: f64, hint: &mut usize) -> Option<Joints> {
        let i = self.interval(0.5 * (lo + hi), hint);
        let p = self.profile;
        let piece = &self.bp.pieces[self.grid.piece[i]];
        let span = p.ts[i + 1] - p.ts[i];
        let (t1, t2) = (
            (lo - p.ts[i]).clamp(0.0, span),
            (hi - p.ts[i]).clamp(0.0, span),
        );
        let l0 = (self.grid.us[i] - piece.u0) / piece.len;
        let (l1, l2) = (p.sds[i] / piece.len, 0.5 * p.accs[i] / piece.len);
        let dt = t2 - t1;
        let q0 = self.bp.start;
        Some(match &piece.shape {
            Shape::Line { a, b } => {
                let il = poly_integral(&[l0, l1, l2], t1, t2);
                std::array::from_fn(|j| (a[j] - q0[j]) * dt + (b[j] - a[j]) * il)
            }
            Shape::Blend { p0, v, p2 } => {
                // q = v + (1 − λ)²·(p0 − v) + λ²·(p2 − v), as `Piece::position` writes it.
                let il2 = square_integral(l0, l1, l2, t1, t2);
                let im2 = square_integral(1.0 - l0, -l1, -l2, t1, t2);
                std::array::from_fn(|j| {
                    (v[j] - q0[j]) * dt + (p0[j] - v[j]) * im2 + (p2[j] - v[j]) * il2
                })
            }
        })
    }

    fn start(&self) -> Joints {
        self.bp.start
    }

    fn end(&self) -> Joints {
        self.bp.end
    }
}

/// `∫_{t1}^{t2} Σ c_k τ^k dτ`.
fn poly_integral(c: &[f64], t1: f64, t2: f64) -> f64 {
    let anti = |t: f64| {
        c.iter()
            .enumerate()
            .rev()
            .fold(0.0, |acc, (k, &ck)| (acc + ck / (k + 1) as f64) * t)
    };
    anti(t2) - anti(t1)
}

/// `∫_{t1}^{t2} (c0 + c1·τ + c2·τ²)² dτ`.
fn square_integral(c0: f64, c1: f64, c2: f64, t1: f64, t2: f64) -> f64 {
    poly_integral(
        &[
            c0 * c0,
            2.0 * c0 * c1,
            c1 * c1 + 2.0 * c0 * c2,
            2.0 * c1 * c2,
            c2 * c2,
        ],
        t1,
        t2,
    )
}

/// The grid: every piece subdivided, nodes at the piece boundaries. Per node u and dq/du
/// (continuous), per interval the (constant) d²q/du² of its piece and the piece's index.
struct Grid {
    us: Vec<f64>,
    dqs: Vec<Joints>,
    ddqs: Vec<Joints>,
    piece: Vec<usize>,
}

impl Grid {
    fn new(bp: &BlendedPath, intervals: usize) -> Self {
        let delta = bp.length / intervals.max(1) as f64;
        let counts: Vec<usize> = bp
            .pieces
            .iter()
            .map(|p| {
                let min_n = match p.shape {
                    Shape::Blend { .. } => blend_intervals(p),
                    Shape::Line { .. } => 1,
                };
                ((p.len / delta).ceil() as usize).max(min_n)
            })
            .collect();
        let nodes = counts.iter().sum::<usize>() + 1;
        let mut us: Vec<f64> = Vec::with_capacity(nodes);
        let mut dqs: Vec<Joints> = Vec::with_capacity(nodes);
        let mut ddqs: Vec<Joints> = Vec::with_capacity(nodes);
        let mut piece: Vec<usize> = Vec::with_capacity(nodes);
        for ((pi, p), &n) in bp.pieces.iter().enumerate().zip(&counts) {
            let ddq = p.ddq();
            for k in 0..n {
                let w = p.len * k as f64 / n as f64;
                us.push(p.u0 + w);
                dqs.push(p.velocity(w));
                ddqs.push(ddq);
                piece.push(pi);
            }
        }
        if let Some(p) = bp.pieces.last() {
            us.push(bp.length);
            dqs.push(p.velocity(p.len));
        }
        Grid {
            us,
            dqs,
            ddqs,
            piece,
        }
    }

    /// Number of intervals.
    fn intervals(&self) -> usize {
        self.us.len() - 1
    }

    /// Length of interval `i`.
    #[inline]
    fn h(&self, i: usize) -> f64 {
        self.us[i + 1] - self.us[i]
    }

    /// Whether interval `i` (> 0) and the one before have a zero d²q/du² and the same dq/du at all their
    /// nodes, bit for bit: the same [`IntervalBounds`] inputs but the length, which then only
    /// multiplies the zero.
    #[inline]
    fn flat_like_previous(&self, i: usize) -> bool {
        // Element by element: comparing two mapped arrays called memcmp, 7 % of the timing.
        let same =
            |x: &Joints, y: &Joints| x.iter().zip(y).all(|(a, b)| a.to_bits() == b.to_bits());
        i > 0
            && self.ddqs[i].iter().all(|&d| d == 0.0)
            && same(&self.ddqs[i], &self.ddqs[i - 1])
            && same(&self.dqs[i - 1], &self.dqs[i])
            && same(&self.dqs[i], &self.dqs[i + 1])
    }

    /// The acceleration constraints of interval `i`.
    #[inline]
    fn bounds(&self, i: usize, qdd: &Joints) -> IntervalBounds {
        IntervalBounds::new(
            &self.dqs[i],
            &self.dqs[i + 1],
            &self.ddqs[i],
            self.h(i),
            qdd,
        )
    }

    /// Velocity limit per node: x = u̇² ≤ (v_j / |q'_j|)².
    fn velocity_caps(&self, limits: &JointLimits) -> Vec<f64> {
        self.dqs
            .iter()
            .map(|dq| {
                let mut x = f64::INFINITY;
                for j in 0..DOF {
                    if dq[j].abs() > DQ_ZERO {
                        let v = limits.side(j, dq[j]) / dq[j].abs();
                        x = x.min(v * v);
                    }
                }
                x
            })
            .collect()
    }
}

/// The time-optimal motion on a grid: `x = u̇²` per node, the constant path acceleration per
/// interval, and the time of every node.
struct Profile {
    /// `√x` at each node (u̇, x = u̇²), once: every evaluation of the motion needs its interval's.
    sds: Vec<f64>,
    accs: Vec<f64>,
    ts: Vec<f64>,
}

impl Profile {
    /// The fastest motion along `grid` from rest to rest within `limits` (`length`: the path's, for
    /// the error of a path that cannot be traversed).
    fn fastest(grid: &Grid, limits: &JointLimits, length: f64) -> Result<Self, TimingError> {
        let m = grid.intervals();
        let vcap = grid.velocity_caps(limits);
        let amax = &limits.qdd_max;

        // Each interval's acceleration bounds, once for both passes (a pure function of the grid). Along
        // a straight piece consecutive intervals have the same inputs (the interval's length only
        // multiplies a zero d²q/du²), so the same bounds: shared, not recomputed (`of[i]` is interval
        // i's entry in `distinct`).
        let mut distinct: Vec<IntervalBounds> = Vec::with_capacity(m);
        let mut of: Vec<usize> = Vec::with_capacity(m);
        for i in 0..m {
            if distinct.is_empty() || !grid.flat_like_previous(i) {
                distinct.push(grid.bounds(i, amax));
            }
            of.push(distinct.len() - 1);
        }
        let bounds = |i: usize| &distinct[of[i]];

        // Backward pass: the largest x from which the rest of the path can be braked to rest.
        let mut kmax = vec![0.0; m + 1];
        for i in (0..m).rev() {
            let h = grid.h(i);
            kmax[i] = bounds(i).brakable(h, kmax[i + 1], vcap[i]);
        }

        // Forward pass: accelerate as hard as allowed, staying inside the brakable set.
        let mut xs = vec![0.0; m + 1];
        let mut accs = vec![0.0; m];
        for i in 0..m {
            let h = grid.h(i);
            let a = bounds(i).a_max(xs[i], h, kmax[i + 1]);
            let next = (xs[i] + 2.0 * h * a).max(0.0);
            xs[i + 1] = next;
            accs[i] = (next - xs[i]) / (2.0 * h);
        }

        // Times at the nodes.
        let sds: Vec<f64> = xs.iter().map(|x| x.sqrt()).collect();
        let mut ts = vec![0.0; m + 1];
        for i in 0..m {
            let h = grid.h(i);
            let dt = 2.0 * h / (sds[i] + sds[i + 1]);
            if !dt.is_finite() {
                return Err(TimingError::Stuck {
                    u: grid.us[i],
                    length,
                });
            }
            ts[i + 1] = ts[i] + dt;
        }
        Ok(Profile { sds, accs, ts })
    }

    fn duration(&self) -> f64 {
        self.ts[self.ts.len() - 1]
    }

    /// The motion sampled at `n_out` uniform times, with its analytic velocities and accelerations
    /// ([`ProfileMotion`]'s: within a grid interval the path acceleration is constant).
    fn sample(
        &self,
        bp: &BlendedPath,
        grid: &Grid,
        n_out: usize,
    ) -> Result<Trajectory, TimingError> {
        use smooth::Motion;
        let motion = ProfileMotion {
            profile: self,
            bp,
            grid,
        };
        let times = uniform_times(self.duration(), n_out);
        let mut pos = Vec::with_capacity(n_out);
        let mut vel = Vec::with_capacity(n_out);
        let mut acc = Vec::with_capacity(n_out);
        let mut hint = 0usize;
        for &t in &times {
            let (q, v, a) = motion.eval(t, &mut hint);
            pos.push(q);
            vel.push(v);
            acc.push(a);
        }
        pos[0] = bp.start;
        pos[n_out - 1] = bp.end;
        vel[0] = [0.0; DOF];
        vel[n_out - 1] = [0.0; DOF];
        Ok(Trajectory::new(times, pos, Some(vel), Some(acc))?)
    }
}

/// The joint that alone needs the longest time to travel its total distance along the polyline (a
/// trapezoidal profile at its limits), and that time: a hint for error messages.
fn slowest_joint(path: &[Joints], limits: &JointLimits) -> (usize, f64) {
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
        let a = limits.qdd_max[j];
        let t = trapezoid(up, limits.qd_max[j], a) + trapezoid(down, -limits.qd_min[j], a);
        if t > best.1 {
            best = (j, t);
        }
    }
    best
}

#[cfg(test)]
mod tests;
