//! The array checks: one function per check, each returning its running worst over the waypoints
//! (segments, joints). They read only the trajectory's arrays and the limits, no kinematics; the
//! configuration checks are in `sweep.rs`. The input guard that every check relies on is here too.

// Joint-indexed loops over several parallel arrays read clearer with an index.
#![allow(clippy::needless_range_loop)]

use super::report::{Comparison, Loc, Source, Worst};
use super::{Tolerances, ZERO_BOUND_SLACK};
use crate::embodiment::EmbodimentError;
use crate::problem::Problem;
use crate::robot::{DOF, Joints, NominalLimits, Robot};
use crate::trajectory::Trajectory;
use crate::trajectory::interp::{CONTROL_PERIOD, Interpolant};

/// What the array checks read: the problem, the trajectory (checked by [`check_input`]), the
/// tolerances and the robot's nominal limits.
pub(super) struct Input<'a> {
    pub problem: &'a Problem,
    pub traj: &'a Trajectory,
    pub tol: &'a Tolerances,
    pub nominal: &'a NominalLimits,
    /// The 1 kHz pass over the controller's interpolation, shared by its two checks.
    pub controller: std::cell::OnceCell<(Worst, Worst)>,
}

/// An array check: its running worst, or `None` when it does not apply to the input.
pub(super) type ArrayCheck = fn(&Input) -> Option<Worst>;

impl Input<'_> {
    /// `interpolated_accelerations` and `jerks`, computed once.
    pub fn controller(&self) -> (Worst, Worst) {
        *self.controller.get_or_init(|| controller(self))
    }

    #[inline]
    fn arrays(&self) -> (&[Joints], &[f64], usize) {
        let q = &self.traj.positions;
        (q, &self.traj.times, q.len())
    }
}

/// `endpoints`: the first and last waypoint against start and goal, per joint.
pub(super) fn endpoints(i: &Input) -> Worst {
    let (q, _, n) = i.arrays();
    let (problem, tol) = (i.problem, i.tol);
    let mut w = Worst::new(tol.endpoint_position, Comparison::AtMost);
    for j in 0..DOF {
        let loc = |k| Loc {
            waypoint: Some(k),
            joint: Some(j),
            ..Loc::default()
        };
        w.at_most(
            (q[0][j] - problem.start[j]).abs(),
            tol.endpoint_position,
            loc(0),
        );
        w.at_most(
            (q[n - 1][j] - problem.goal[j]).abs(),
            tol.endpoint_position,
            loc(n - 1),
        );
    }
    w
}

/// `end_velocity`: provided, or estimated from the positions.
pub(super) fn end_velocity(i: &Input) -> Worst {
    let (q, t, n) = i.arrays();
    let tol = i.tol;
    let mut w = Worst::new(tol.endpoint_velocity, Comparison::AtMost);
    let (v0, v1, source) = match &i.traj.velocities {
        Some(v) => (v[0], v[n - 1], Source::Provided),
        None => {
            let (a, b) = end_velocity_estimates(t, q);
            (a, b, Source::Estimated)
        }
    };
    for j in 0..DOF {
        for (k, v) in [(0, v0[j]), (n - 1, v1[j])] {
            let loc = Loc {
                waypoint: Some(k),
                joint: Some(j),
                source: Some(source),
                ..Loc::default()
            };
            w.at_most(v.abs(), tol.endpoint_velocity, loc);
        }
    }
    w
}

/// `positions`: every waypoint inside ξ's position range.
pub(super) fn positions(i: &Input) -> Worst {
    let (q, _, _) = i.arrays();
    let (xi, tol) = (&i.problem.embodiment, i.tol);
    let mut w = Worst::new(tol.position, Comparison::AtMost);
    for (k, qk) in q.iter().enumerate() {
        for j in 0..DOF {
            let loc = Loc {
                waypoint: Some(k),
                joint: Some(j),
                ..Loc::default()
            };
            w.at_most(qk[j], xi.q_max[j] + tol.position, loc);
            w.at_least(qk[j], xi.q_min[j] - tol.position, loc);
        }
    }
    w
}

/// `velocities`: segment and provided velocities inside ξ's velocity range.
pub(super) fn velocities(i: &Input) -> Worst {
    let (q, t, n) = i.arrays();
    let (xi, tol) = (&i.problem.embodiment, i.tol);
    // Relative slack on a nonzero bound; numeric slack only on a bound of 0 (a one-sided range).
    let slack = |b: f64| {
        if b == 0.0 {
            ZERO_BOUND_SLACK
        } else {
            tol.velocity_fraction * b.abs()
        }
    };
    let sv = i.problem.scaling.velocity;
    let vhi: Joints = std::array::from_fn(|j| xi.qd_max[j] * sv + slack(xi.qd_max[j] * sv));
    let vlo: Joints = std::array::from_fn(|j| xi.qd_min[j] * sv - slack(xi.qd_min[j] * sv));
    let mut w = Worst::new(vhi[0], Comparison::AtMost);
    for k in 0..n - 1 {
        let dt = t[k + 1] - t[k];
        for j in 0..DOF {
            let v = (q[k + 1][j] - q[k][j]) / dt;
            let loc = Loc {
                segment: Some(k),
                joint: Some(j),
                source: Some(Source::FiniteDifference),
                ..Loc::default()
            };
            w.at_most(v, vhi[j], loc);
            w.at_least(v, vlo[j], loc);
        }
    }
    if let Some(vs) = &i.traj.velocities {
        for (k, vk) in vs.iter().enumerate() {
            for j in 0..DOF {
                let loc = Loc {
                    waypoint: Some(k),
                    joint: Some(j),
                    source: Some(Source::Provided),
                    ..Loc::default()
                };
                w.at_most(vk[j], vhi[j], loc);
                w.at_least(vk[j], vlo[j], loc);
            }
        }
    }
    w
}

/// `velocity_consistency`: provided velocities against central differences of the positions; `None`
/// (the check does not run) without provided velocities.
pub(super) fn velocity_consistency(i: &Input) -> Option<Worst> {
    let (q, t, n) = i.arrays();
    let tol = i.tol;
    let vs = i.traj.velocities.as_ref()?;
    let mut w = Worst::new(tol.velocity_consistency_abs, Comparison::AtMost);
    for k in 1..n - 1 {
        let (h0, h1) = (t[k] - t[k - 1], t[k + 1] - t[k]);
        for j in 0..DOF {
            let (q0, q1, q2) = (q[k - 1][j], q[k][j], q[k + 1][j]);
            let c = (h0 * h0 * (q2 - q1) + h1 * h1 * (q1 - q0)) / (h0 * h1 * (h0 + h1));
            let err = (vs[k][j] - c).abs();
            let lim = tol.velocity_consistency_abs + tol.velocity_consistency_rel * c.abs();
            let loc = Loc {
                waypoint: Some(k),
                joint: Some(j),
                source: Some(Source::Provided),
                ..Loc::default()
            };
            w.at_most(err, lim, loc);
        }
    }
    Some(w)
}

/// `accelerations`: finite-difference accelerations at interior waypoints within the nominal limits.
pub(super) fn accelerations(i: &Input) -> Worst {
    let (q, t, n) = i.arrays();
    let (tol, nominal) = (i.tol, i.nominal);
    let sa = i.problem.scaling.acceleration;
    let ahi: Joints =
        std::array::from_fn(|j| nominal.qdd_max[j] * sa * (1.0 + tol.acceleration_fraction));
    let mut w = Worst::new(ahi[0], Comparison::AtMost);
    for k in 1..n - 1 {
        let (h0, h1) = (t[k] - t[k - 1], t[k + 1] - t[k]);
        let h = 0.5 * (t[k + 1] - t[k - 1]);
        for j in 0..DOF {
            let v0 = (q[k][j] - q[k - 1][j]) / h0;
            let v1 = (q[k + 1][j] - q[k][j]) / h1;
            let a = (v1 - v0) / h;
            let loc = Loc {
                waypoint: Some(k),
                joint: Some(j),
                ..Loc::default()
            };
            w.at_most(a.abs(), ahi[j], loc);
        }
    }
    w
}

/// The controller checks' limits per joint: acceleration and jerk, nominal × the problem's scaling × the
/// slack.
fn controller_limits(i: &Input) -> (Joints, Joints) {
    let (tol, nominal, s) = (i.tol, i.nominal, i.problem.scaling);
    let slack = 1.0 + tol.acceleration_fraction;
    (
        std::array::from_fn(|j| nominal.qdd_max[j] * s.acceleration * slack),
        std::array::from_fn(|j| nominal.jerk_max[j] * s.jerk * slack),
    )
}

/// `interpolated_accelerations` and `jerks`: the controller's interpolation of the points
/// ([`Interpolant`]: quintic through positions, velocities and accelerations; cubic without
/// accelerations; quintic through estimated derivatives without velocities) sampled at 1 kHz
/// ([`CONTROL_PERIOD`]). The acceleration at every sample within the nominal limit × the acceleration
/// scaling; the jerk — the difference of consecutive samples' accelerations over their time step, what
/// a 1 kHz controller sees (an acceleration jump at a point of a cubic shows up in full) — within the
/// nominal jerk limit × the jerk scaling; both with `acceleration_fraction` of slack.
///
/// Exact, with fewer evaluations: a segment whose bounds ([`Interpolant::samples_within`]: the bounds of
/// its acceleration and jerk, rounding included) cannot beat either running worst is not
/// evaluated inside; only its first and last samples are (their differences with the neighbouring
/// segments' samples are computed as ever, an acceleration jump at a point included). A sample that is
/// skipped could not have lowered a margin ([`Worst::at_most`] keeps the first strictly lower one), so
/// the two worsts are every sample's, bit for bit ([`controller_every_sample`], the reference, in the
/// tests).
fn controller(i: &Input) -> (Worst, Worst) {
    let (ahi, jhi) = controller_limits(i);
    let mut wa = Worst::new(ahi[0], Comparison::AtMost);
    let mut wj = Worst::new(jhi[0], Comparison::AtMost);
    let ip = Interpolant::new(i.traj);
    let last_segment = ip.segments() - 1;
    let (pilot_a, pilot_j) = pilot_margins(&ip, &ahi, &jhi);
    // The samples of `control_times`, by index.
    let count = ip.control_count(CONTROL_PERIOD);
    let time = |n: usize| ip.control_time(CONTROL_PERIOD, n);
    let mut hint = 0;
    // The previous sample (time, acceleration) when it was evaluated; the segment being sampled.
    let mut prev: Option<(f64, Joints)> = None;
    let mut segment: Option<usize> = None;
    let evaluate = |wa: &mut Worst,
                    wj: &mut Worst,
                    prev: &mut Option<(f64, Joints)>,
                    (t, k, tau, fraction): (f64, usize, f64, f64)| {
        let acc = ip.acceleration_at(k, tau);
        let loc = |j| Loc {
            segment: Some(k),
            fraction: Some(fraction),
            joint: Some(j),
            ..Loc::default()
        };
        for j in 0..DOF {
            wa.at_most_with(acc[j].abs(), ahi[j], || loc(j));
        }
        if let Some((t0, a0)) = *prev {
            let dt = t - t0;
            for j in 0..DOF {
                wj.at_most_with(((acc[j] - a0[j]) / dt).abs(), jhi[j], || loc(j));
            }
        }
        *prev = Some((t, acc));
    };
    let mut n = 0;
    while n < count {
        let t = time(n);
        let (k, tau, fraction) = ip.locate(t, &mut hint);
        if segment != Some(k) {
            segment = Some(k);
            // The last segment holds the final sample, less than a period after the one before.
            let skip = k < last_segment && {
                let (ma, mj) = (wa.margin.min(pilot_a), wj.margin.min(pilot_j));
                let a_max = ahi.map(|x| x - ma);
                let j_max = jhi.map(|x| x - mj);
                ip.samples_within(k, 0.5 * CONTROL_PERIOD, &a_max, &j_max)
            };
            if skip {
                // This first sample, then the segment's last one (both as ever: their differences
                // with the neighbouring segments' samples count); none in between.
                let t1 = ip.segment_span(k).1;
                let mut last = ((t1 / CONTROL_PERIOD).ceil() as usize).clamp(n, count - 1);
                while last > n && time(last) >= t1 {
                    last -= 1;
                }
                while last + 1 < count && time(last + 1) < t1 {
                    last += 1;
                }
                if last > n + 1 {
                    evaluate(&mut wa, &mut wj, &mut prev, (t, k, tau, fraction));
                    prev = None;
                    n = last;
                    continue;
                }
            }
        }
        evaluate(&mut wa, &mut wj, &mut prev, (t, k, tau, fraction));
        n += 1;
    }
    (wa, wj)
}

/// Margins that real samples reach, found before the pass so that it can skip from the start: the
/// smallest acceleration margin among the samples of the two segments around the point whose
/// acceleration comes closest to the limits and of the segment whose term bounds do, and the smallest
/// jerk margin among consecutive samples of the segment closest by jerk;
/// computed as the pass computes them (the same times, segments and expressions). The worst is at or
/// below each, so a sample whose bound keeps it above one is never the worst, nor the first to reach it
/// (a bound carries absolute slack, so "above" is strict).
fn pilot_margins(ip: &Interpolant, ahi: &Joints, jhi: &Joints) -> (f64, f64) {
    let closest = |limits: &Joints, pick: fn((Joints, Joints)) -> Joints| {
        (0..ip.segments())
            .map(|k| {
                let b = pick(ip.term_bounds(k));
                let m = (0..DOF)
                    .map(|j| limits[j] - b[j])
                    .fold(f64::INFINITY, f64::min);
                (k, m)
            })
            .min_by(|x, y| x.1.total_cmp(&y.1))
            .map(|(k, _)| k)
    };
    let count = ip.control_count(CONTROL_PERIOD);
    // The samples of `control_times` inside segment `k`, with their accelerations.
    let samples = |k: usize| {
        let (t0, t1) = ip.segment_span(k);
        let mut hint = k;
        let first = (t0 / CONTROL_PERIOD).floor() as usize;
        (first.min(count)..count)
            .map(|n| ip.control_time(CONTROL_PERIOD, n))
            .skip_while(move |&t| t < t0)
            .take_while(move |&t| t < t1)
            .map(move |t| {
                let (k, tau, _) = ip.locate(t, &mut hint);
                (t, ip.acceleration_at(k, tau))
            })
    };
    // By acceleration: the two segments around the point whose acceleration comes closest to the
    // limits (the worst sample usually lies next to it), then the one closest by its term bounds.
    let at_point = (0..ip.segments())
        .map(|k| {
            let a = ip.acceleration_at(k, 0.0);
            let m = (0..DOF)
                .map(|j| ahi[j] - a[j].abs())
                .fold(f64::INFINITY, f64::min);
            (k, m)
        })
        .min_by(|x, y| x.1.total_cmp(&y.1))
        .map(|(k, _)| k);
    let mut pa = f64::INFINITY;
    let around = at_point
        .into_iter()
        .flat_map(|k| [k.checked_sub(1), Some(k)])
        .flatten();
    for k in around.chain(closest(ahi, |b| b.0)) {
        for (_, a) in samples(k) {
            for j in 0..DOF {
                pa = pa.min(ahi[j] - a[j].abs());
            }
        }
    }
    let mut pj = f64::INFINITY;
    if let Some(k) = closest(jhi, |b| b.1) {
        let mut prev: Option<(f64, Joints)> = None;
        for (t, a) in samples(k) {
            if let Some((t0, a0)) = prev {
                let dt = t - t0;
                for j in 0..DOF {
                    pj = pj.min(jhi[j] - ((a[j] - a0[j]) / dt).abs());
                }
            }
            prev = Some((t, a));
        }
    }
    (pa, pj)
}

/// [`controller`] by every sample: the reference the tests hold it to.
#[cfg(test)]
pub(super) fn controller_every_sample(i: &Input) -> (Worst, Worst) {
    let (ahi, jhi) = controller_limits(i);
    let mut wa = Worst::new(ahi[0], Comparison::AtMost);
    let mut wj = Worst::new(jhi[0], Comparison::AtMost);
    let ip = Interpolant::new(i.traj);
    let mut hint = 0;
    let mut prev: Option<(f64, Joints)> = None;
    for t in ip.control_times(CONTROL_PERIOD) {
        let smp = ip.eval_with_hint(t, &mut hint);
        let loc = |j| Loc {
            segment: Some(smp.segment),
            fraction: Some(smp.fraction),
            joint: Some(j),
            ..Loc::default()
        };
        for j in 0..DOF {
            wa.at_most(smp.acceleration[j].abs(), ahi[j], loc(j));
        }
        if let Some((t0, a0)) = prev {
            let dt = t - t0;
            for j in 0..DOF {
                wj.at_most(((smp.acceleration[j] - a0[j]) / dt).abs(), jhi[j], loc(j));
            }
        }
        prev = Some((t, smp.acceleration));
    }
    (wa, wj)
}

/// `duration`: the time of the last waypoint against `max_duration`.
pub(super) fn duration(i: &Input) -> Worst {
    let (_, t, n) = i.arrays();
    let (problem, tol) = (i.problem, i.tol);
    let mut w = Worst::new(problem.max_duration, Comparison::AtMost);
    w.at_most(
        t[n - 1],
        problem.max_duration + tol.duration,
        Loc {
            waypoint: Some(n - 1),
            ..Loc::default()
        },
    );
    w
}

/// Velocities at the first and last waypoint estimated from the positions: the derivative of the
/// quadratic through the first (last) three waypoints (exact for motion at constant acceleration, so a
/// rest-to-rest start reads 0), or the segment velocity for a two-point trajectory.
fn end_velocity_estimates(t: &[f64], q: &[Joints]) -> (Joints, Joints) {
    let n = q.len();
    if n < 3 {
        let v: Joints = std::array::from_fn(|j| (q[1][j] - q[0][j]) / (t[1] - t[0]));
        return (v, v);
    }
    let (h0, h1) = (t[1] - t[0], t[2] - t[1]);
    let start = std::array::from_fn(|j| {
        -(2.0 * h0 + h1) / (h0 * (h0 + h1)) * q[0][j] + (h0 + h1) / (h0 * h1) * q[1][j]
            - h0 / (h1 * (h0 + h1)) * q[2][j]
    });
    let (h0, h1) = (t[n - 2] - t[n - 3], t[n - 1] - t[n - 2]);
    let end = std::array::from_fn(|j| {
        h1 / (h0 * (h0 + h1)) * q[n - 3][j] - (h0 + h1) / (h0 * h1) * q[n - 2][j]
            + (2.0 * h1 + h0) / (h1 * (h0 + h1)) * q[n - 1][j]
    });
    (start, end)
}

/// Why the validator cannot check its input (a hand-built trajectory or problem): the field and
/// the numbers.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum InputError {
    #[error("trajectory has {n} points, at least 2 are needed")]
    TooFewPoints { n: usize },
    #[error("trajectory has {times} times for {n} points")]
    TimesLen { times: usize, n: usize },
    #[error("trajectory has {len} {name} for {n} points")]
    ArrayLen {
        name: &'static str,
        len: usize,
        n: usize,
    },
    #[error("points[{k}].time_from_start is {t}")]
    TimeNotFinite { k: usize, t: f64 },
    #[error("points[{k}].time_from_start = {t} does not increase from {previous}")]
    TimeNotIncreasing { k: usize, t: f64, previous: f64 },
    #[error("points[{k}].{name}[{joint}] is {value}")]
    NotFinite {
        k: usize,
        name: &'static str,
        joint: usize,
        value: f64,
    },
    #[error("problem: {0}")]
    Embodiment(#[source] EmbodimentError),
    #[error("problem: {name}[{joint}] is {value}")]
    EndpointNotFinite {
        name: &'static str,
        joint: usize,
        value: f64,
    },
    #[error("problem: max_duration {0} is not a positive number")]
    Duration(f64),
}

/// Guard against a hand-built (unchecked) trajectory or problem: the checks index and divide freely.
pub(super) fn check_input(
    robot: &Robot,
    problem: &Problem,
    traj: &Trajectory,
) -> Result<(), InputError> {
    let n = traj.positions.len();
    if n < 2 {
        return Err(InputError::TooFewPoints { n });
    }
    if traj.times.len() != n {
        return Err(InputError::TimesLen {
            times: traj.times.len(),
            n,
        });
    }
    for (name, arr) in [
        ("velocities", &traj.velocities),
        ("accelerations", &traj.accelerations),
    ] {
        if let Some(a) = arr
            && a.len() != n
        {
            return Err(InputError::ArrayLen {
                name,
                len: a.len(),
                n,
            });
        }
    }
    for (k, &tk) in traj.times.iter().enumerate() {
        if !tk.is_finite() {
            return Err(InputError::TimeNotFinite { k, t: tk });
        }
        if k > 0 && tk <= traj.times[k - 1] {
            return Err(InputError::TimeNotIncreasing {
                k,
                t: tk,
                previous: traj.times[k - 1],
            });
        }
    }
    for (name, arr) in [
        ("positions", Some(&traj.positions)),
        ("velocities", traj.velocities.as_ref()),
    ] {
        for (k, p) in arr.into_iter().flatten().enumerate() {
            if let Some((j, x)) = p.iter().enumerate().find(|(_, x)| !x.is_finite()) {
                return Err(InputError::NotFinite {
                    k,
                    name,
                    joint: j,
                    value: *x,
                });
            }
        }
    }
    problem
        .embodiment
        .validate(&robot.limits)
        .map_err(InputError::Embodiment)?;
    for (name, q) in [("start", &problem.start), ("goal", &problem.goal)] {
        if let Some((j, x)) = q.iter().enumerate().find(|(_, x)| !x.is_finite()) {
            return Err(InputError::EndpointNotFinite {
                name,
                joint: j,
                value: *x,
            });
        }
    }
    if !(problem.max_duration.is_finite() && problem.max_duration > 0.0) {
        return Err(InputError::Duration(problem.max_duration));
    }
    Ok(())
}
