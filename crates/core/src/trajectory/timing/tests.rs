//! The timings' tests: minimum jerk, the blended path, time-optimal retiming, scaling and the
//! one-sided projection.

// Joint-indexed loops over several parallel arrays read clearer with an index.
#![allow(clippy::needless_range_loop)]

use super::*;
use crate::embodiment::Embodiment;
use crate::robot::Robot;

use crate::robot::READY;

/// Retiming within `max_duration` at `n_points` samples, the other options at their defaults.
fn within(max_duration: Option<f64>, n_points: Option<usize>) -> RetimeOptions {
    RetimeOptions {
        max_duration,
        n_points,
        ..RetimeOptions::default()
    }
}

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
    let t = retime_time_optimal(
        &path,
        &JointLimits::new(lo, hi, qdd),
        &within(None, Some(64)),
    )
    .unwrap();
    let (rv, ra) = limit_ratios(&t, &lo, &hi, &qdd);
    assert!(
        rv <= 1.0 && ra <= 1.0,
        "velocity ratio {rv}, acceleration ratio {ra}"
    );
    let mj = min_jerk_min_duration(&path, &JointLimits::new(lo, hi, qdd)).unwrap();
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
        let t = retime_time_optimal(
            &path,
            &JointLimits::new(lo, hi, qdd),
            &within(None, Some(n)),
        )
        .unwrap();
        let (rv, ra) = limit_ratios(&t, &lo, &hi, &qdd);
        assert!(
            rv <= 1.0 && ra <= 1.0,
            "n {n}: velocity ratio {rv}, acceleration ratio {ra}"
        );
        // Saturated somewhere: time-optimal.
        assert!(rv.max(ra) > 0.9, "n {n}: {rv} {ra}");
        let mj = min_jerk_min_duration(&path, &JointLimits::new(lo, hi, qdd)).unwrap();
        assert!(t.duration() < mj, "{} vs {mj}", t.duration());
    }
    // Default sample count: as many as the input.
    let t =
        retime_time_optimal(&path, &JointLimits::new(lo, hi, qdd), &within(None, None)).unwrap();
    assert_eq!(t.len(), path.len());
}

#[test]
fn time_optimal_analytic_derivatives_match_the_motion() {
    let (lo, hi, qdd) = nominal();
    let n = 4001;
    let opts = RetimeOptions {
        derivatives: Derivatives::Analytic,
        ..within(None, Some(n))
    };
    let t = retime_time_optimal(&zigzag(), &JointLimits::new(lo, hi, qdd), &opts).unwrap();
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
    let d = retime_time_optimal(
        &zigzag(),
        &JointLimits::new(lo, hi, qdd),
        &within(None, Some(64)),
    )
    .unwrap();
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
        retime_time_optimal(
            &path,
            &JointLimits::new(lo, hi, qdd),
            &within(None, Some(64))
        ),
        Err(TimingError::WrongDirection { joint: 2, .. })
    ));
    let e = Embodiment {
        q_min: [-3.0; DOF],
        q_max: [4.0; DOF],
        qd_min: lo,
        qd_max: hi,
    };
    project_one_sided(&mut path, &e);
    let t = retime_time_optimal(
        &path,
        &JointLimits::new(lo, hi, qdd),
        &within(None, Some(64)),
    )
    .unwrap();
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
    let err = retime_time_optimal(
        &[READY, goal],
        &JointLimits::new(lo, hi, qdd),
        &within(Some(5.0), Some(64)),
    )
    .unwrap_err();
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
    assert!(
        retime_time_optimal(
            &[READY, goal],
            &JointLimits::new(lo, hi, qdd),
            &within(Some(10.5), Some(64))
        )
        .is_ok()
    );
    let mut bad = qdd;
    bad[6] = 0.0;
    assert!(matches!(
        retime_time_optimal(
            &[READY, goal],
            &JointLimits::new(lo, hi, bad),
            &within(None, None)
        ),
        Err(TimingError::BadLimit {
            joint: 6,
            field: "qdd_max",
            ..
        })
    ));
    let mut bad = lo;
    bad[3] = 0.5;
    assert!(matches!(
        retime_time_optimal(
            &[READY, goal],
            &JointLimits::new(bad, hi, qdd),
            &within(None, None)
        ),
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
    let t = retime_time_optimal(
        &[READY, READY, READY],
        &JointLimits::new(lo, hi, qdd),
        &within(Some(5.0), Some(5)),
    )
    .unwrap();
    assert_eq!(t.len(), 5);
    assert_eq!(t.duration(), STATIONARY_DURATION);
    assert!(t.positions.iter().all(|q| *q == READY));
    let t = min_jerk_path(&[READY, READY], 2.0, 4).unwrap();
    assert!(t.positions.iter().all(|q| *q == READY));
    assert_eq!(
        min_jerk_min_duration(&[READY, READY], &JointLimits::new(lo, hi, qdd)).unwrap(),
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
    let f = time_scale_for_limits(&t, &JointLimits::new(lo, hi, qdd));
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

/// Worst acceleration and jerk of the controller's quintic at 1 kHz, as fractions of `limits`.
fn controller_ratios(t: &Trajectory, limits: &JointLimits) -> (f64, f64) {
    crate::trajectory::interp::worst_ratios(t, &limits.qdd_max, &limits.jerk_max)
}

#[test]
fn jerk_limited_retiming_is_within_every_limit_at_1khz_and_close_to_the_optimum() {
    let r = Robot::panda().unwrap();
    let limits = JointLimits::nominal(&r.limits);
    let acc_only = JointLimits::new(limits.qd_min, limits.qd_max, limits.qdd_max);
    for path in [vec![READY, [0.9, -0.4, 0.3, -2.0, 0.2, 1.9, 0.5]], zigzag()] {
        let t = retime_time_optimal(&path, &limits, &within(None, Some(64))).unwrap();
        assert!(t.len() >= 64);
        assert_eq!(
            (t.positions[0], *t.positions.last().unwrap()),
            (path[0], path[path.len() - 1])
        );
        let (wa, wj) = controller_ratios(&t, &limits);
        assert!(wa <= 1.0 + 1e-9, "acceleration at {wa} of the limit");
        assert!(
            wj <= JERK_USE_INTERPOLATED + 1e-9,
            "jerk at {wj} of the limit"
        );
        // Rest to rest with zero acceleration at both ends.
        let a = t.accelerations.as_ref().unwrap();
        assert!(a[0].iter().chain(a[a.len() - 1].iter()).all(|x| *x == 0.0));
        // The price of the jerk limit: the averaging window, a few ms.
        let fast = retime_time_optimal(&path, &acc_only, &within(None, Some(64))).unwrap();
        let w = jerk_window(&limits).unwrap();
        // (The window is computed from the limits the retiming uses, 0.999 of these; the motion under
        // it is planned at ACCELERATION_USE of the acceleration limit: at most 1/√0.99 slower.)
        let core = (t.duration() - 0.999 * w) / fast.duration();
        assert!(
            core >= 1.0 - 1e-9 && core <= 1.0 / ACCELERATION_USE.sqrt() + 1e-6,
            "{core}"
        );
        assert!(w < 0.01, "{w}");
    }
}

#[test]
fn velocity_scaling_by_half_doubles_a_velocity_bound_move_and_halves_its_peak_speed() {
    let r = Robot::panda().unwrap();
    // Joint 1 slowed to 20 %: the move is bound by its velocity, so half the speed doubles it.
    let mut limits = JointLimits::nominal(&r.limits);
    (limits.qd_min[0], limits.qd_max[0]) = (-0.435, 0.435);
    let mut goal = READY;
    goal[0] += 2.0;
    goal[3] += 0.3;
    let full = retime_time_optimal(&[READY, goal], &limits, &within(None, Some(64))).unwrap();
    let mut half = limits;
    half.qd_min = half.qd_min.map(|v| v * 0.5);
    half.qd_max = half.qd_max.map(|v| v * 0.5);
    let slow = retime_time_optimal(&[READY, goal], &half, &within(None, Some(64))).unwrap();
    let ratio = slow.duration() / full.duration();
    assert!((ratio - 2.0).abs() < 0.02 * 2.0, "{ratio}");
    let peak = |t: &Trajectory| {
        t.velocities
            .as_ref()
            .unwrap()
            .iter()
            .map(|v| v[0].abs())
            .fold(0.0, f64::max)
    };
    let speed = peak(&slow) / peak(&full);
    assert!((speed - 0.5).abs() < 0.005, "{speed}");
}

#[test]
fn a_one_millisecond_resampling_keeps_the_finite_difference_jerk_within_the_limits() {
    let r = Robot::panda().unwrap();
    let limits = JointLimits::nominal(&r.limits);
    let t = retime_time_optimal(&zigzag(), &limits, &within(None, Some(64))).unwrap();
    let s = crate::trajectory::interp::resample(&t, 1e-3).unwrap();
    assert!(s.duration() >= t.duration() && s.duration() < t.duration() + 1e-3);
    for (k, w) in s.times.windows(2).enumerate() {
        assert!((w[1] - w[0] - 1e-3).abs() < 1e-12, "{k}");
    }
    let q = &s.positions;
    let mut worst: f64 = 0.0;
    for k in 0..q.len() - 3 {
        for j in 0..DOF {
            let d3 = q[k + 3][j] - 3.0 * q[k + 2][j] + 3.0 * q[k + 1][j] - q[k][j];
            worst = worst.max((d3 / 1e-9).abs() / limits.jerk_max[j]);
        }
    }
    assert!(worst <= 1.0, "{worst}");
    assert!(
        worst > 0.05,
        "{worst}: the motion should use some of the jerk limit"
    );
}

#[test]
fn a_joint_that_does_not_move_stays_exactly_at_its_angle_through_the_average() {
    let r = Robot::panda().unwrap();
    let limits = JointLimits::nominal(&r.limits);
    // Joint 7 locked at 0.785 through a multi-waypoint path (the average must not add rounding).
    let path: Vec<Joints> = zigzag()
        .into_iter()
        .map(|mut q| {
            q[6] = 0.785;
            q
        })
        .collect();
    let t = retime_time_optimal(&path, &limits, &within(None, Some(64))).unwrap();
    assert!(t.positions.iter().all(|q| q[6] == 0.785));
    assert!(t.velocities.unwrap().iter().all(|v| v[6] == 0.0));
    assert!(t.accelerations.unwrap().iter().all(|a| a[6] == 0.0));
}
