//! The constrained-motion checks, malformed input, tolerances, the report's JSON and the fast path.

#![allow(clippy::needless_range_loop)]

use super::*;

#[test]
fn plane_line_and_orientation_trip_on_constrained_motion() {
    let r = robot();
    let v = Validator::new(&r);
    let (p, _) = clean_constrained(&r);
    let p0 = r.tcp(&READY).translation.vector;
    let d = Vector3::new(0.15, 0.1, 0.0);
    let bump = |s: f64| (std::f64::consts::PI * s).sin();
    // 2 cm up in the middle.
    let t = tcp_track(&r, READY, 64, 4.0, |s| {
        p0 + d * s + Vector3::z() * 0.02 * bump(s)
    });
    let p = Problem {
        goal: *t.positions.last().unwrap(),
        ..p
    };
    let c = only_failure(&v, &p, &t, CheckKind::Plane);
    assert!((c.worst - 0.02).abs() < 1e-3, "{}", c.worst);
    assert!((25..39).contains(&c.at.unwrap().waypoint.unwrap()));
    // 4 cm sideways in the plane.
    let side = Vector3::new(-d.y, d.x, 0.0).normalize();
    let t = tcp_track(&r, READY, 64, 4.0, |s| p0 + d * s + side * 0.04 * bump(s));
    let p = Problem {
        goal: *t.positions.last().unwrap(),
        ..p
    };
    let c = only_failure(&v, &p, &t, CheckKind::Line);
    assert!((c.worst - 0.04).abs() < 1e-3, "{}", c.worst);
    // Twist about the last joint (the TCP sits on its axis, so only the orientation changes).
    let (p, mut t) = clean_constrained(&r);
    for (k, q) in t.positions.iter_mut().enumerate() {
        q[6] += 0.2 * bump(k as f64 / 63.0).powi(2);
    }
    let c = only_failure(&v, &p, &t, CheckKind::Orientation);
    let expected = 2.0 * 2f64.sqrt() * (0.1f64).sin(); // ‖R_z(0.2) − I‖_F
    assert!(
        (c.worst - expected).abs() < 1e-3,
        "{} vs {expected}",
        c.worst
    );
    // The same trajectories are fine as unconstrained motion.
    let free = Problem {
        task: Task::Unconstrained,
        ..p
    };
    assert!(v.validate(&free, &t).valid);
}

#[test]
fn malformed_input_is_reported_not_panicked() {
    let r = robot();
    let v = Validator::new(&r);
    let (p, t) = clean_unconstrained(&r);
    let mut bad = t.clone();
    bad.times[5] = bad.times[4];
    let report = v.validate(&p, &bad);
    assert!(!report.valid && !v.is_valid(&p, &bad));
    let c = report.check(CheckKind::Input).unwrap();
    assert!(
        c.detail
            .as_ref()
            .unwrap()
            .contains("points[5].time_from_start"),
        "{c:?}"
    );
    let mut bad = t.clone();
    bad.positions[3][2] = f64::NAN;
    assert!(
        v.validate(&p, &bad)
            .check(CheckKind::Input)
            .unwrap()
            .detail
            .as_ref()
            .unwrap()
            .contains("points[3].positions[2]")
    );
    let mut bad = t.clone();
    bad.velocities.as_mut().unwrap().pop();
    assert!(!v.validate(&p, &bad).valid);
    let mut bad = t.clone();
    bad.positions.truncate(1);
    bad.times.truncate(1);
    assert!(!v.validate(&p, &bad).valid);
    let mut q = p;
    q.embodiment.qd_min[2] = 0.3;
    let d = v.validate(&q, &t).checks[0].detail.clone().unwrap();
    assert!(d.contains("does not contain 0"), "{d}");
    let mut q = p;
    q.max_duration = f64::NAN;
    assert!(!v.validate(&q, &t).valid);
}

#[test]
fn absurd_positions_are_reported_quickly() {
    let r = robot();
    let v = Validator::new(&r);
    let (p, mut t) = clean_unconstrained(&r);
    t.positions[10][2] = 1e300;
    t.velocities = None;
    let started = std::time::Instant::now();
    let report = v.validate(&p, &t);
    assert!(started.elapsed().as_secs_f64() < 1.0);
    assert!(!report.passed(CheckKind::Positions));
    assert!(
        report.configurations_checked < 1000,
        "{}",
        report.configurations_checked
    );
}

#[test]
fn tolerances_are_parameters_and_reported() {
    let r = robot();
    let (mut p, t) = clean_unconstrained(&r);
    p.goal[4] += 2e-3;
    let loose = Tolerances {
        endpoint_position: 3e-3,
        ..Tolerances::default()
    };
    let v = Validator::with_tolerances(&r, loose).unwrap();
    let report = v.validate(&p, &t);
    assert!(report.valid);
    assert_eq!(report.tolerances.endpoint_position, 3e-3);
    assert_eq!(report.check(CheckKind::Endpoints).unwrap().limit, 3e-3);
    let bad = Tolerances {
        plane: -1.0,
        ..Tolerances::default()
    };
    assert_eq!(
        Validator::with_tolerances(&r, bad).unwrap_err().field,
        "plane"
    );
    let bad = Tolerances {
        interpolation_resolution: 0.0,
        ..Tolerances::default()
    };
    assert!(Validator::with_tolerances(&r, bad).is_err());
    // Every tolerance has a closed range: its ends are accepted, beyond them refused with the range.
    let e = Tolerances {
        interpolation_resolution: 1e-300,
        ..Tolerances::default()
    }
    .check()
    .unwrap_err();
    assert_eq!(
        (e.field, e.min, e.max),
        ("interpolation_resolution", 1e-3, 10.0)
    );
    assert_eq!(
        e.to_string(),
        "tolerance interpolation_resolution = 1e-300: must be a finite number in [0.001, 10] rad"
    );
    for (i, (field, min, max, _)) in crate::validate::TOLERANCE_RANGES.into_iter().enumerate() {
        let with = |x: f64| {
            let mut t = Tolerances::default();
            let slot = match field {
                "endpoint_position" => &mut t.endpoint_position,
                "endpoint_velocity" => &mut t.endpoint_velocity,
                "position" => &mut t.position,
                "velocity_fraction" => &mut t.velocity_fraction,
                "velocity_consistency_abs" => &mut t.velocity_consistency_abs,
                "velocity_consistency_rel" => &mut t.velocity_consistency_rel,
                "acceleration_fraction" => &mut t.acceleration_fraction,
                "interpolation_resolution" => &mut t.interpolation_resolution,
                "duration" => &mut t.duration,
                "plane" => &mut t.plane,
                "line" => &mut t.line,
                "orientation" => &mut t.orientation,
                other => panic!("no tolerance {other}"),
            };
            *slot = x;
            t
        };
        assert_eq!(with(min).check(), Ok(()), "{field}");
        assert_eq!(with(max).check(), Ok(()), "{field}");
        for bad in [min - 1e-6, max * 1.01 + 1e-6, f64::NAN, f64::INFINITY] {
            let e = with(bad).check().unwrap_err();
            assert_eq!(e.field, field, "{i}");
            assert_eq!((e.min, e.max), (min, max));
        }
    }
    // Partial JSON takes the defaults; unknown fields are refused.
    let t: Tolerances = serde_json::from_str(r#"{"line": 0.05}"#).unwrap();
    assert_eq!(
        t,
        Tolerances {
            line: 0.05,
            ..Tolerances::default()
        }
    );
    assert!(serde_json::from_str::<Tolerances>(r#"{"lines": 0.05}"#).is_err());
    // The defaults are EVALUATION.md §2's.
    let d = Tolerances::default();
    assert_eq!(
        [
            d.endpoint_position,
            d.endpoint_velocity,
            d.position,
            d.velocity_fraction,
            d.velocity_consistency_abs,
            d.velocity_consistency_rel,
            d.acceleration_fraction,
            d.interpolation_resolution,
            d.plane,
            d.line,
            d.orientation
        ],
        [
            1e-3, 0.05, 1e-6, 0.01, 0.1, 0.1, 0.01, 0.05, 0.01, 0.02, 0.1
        ]
    );
}

#[test]
fn report_serializes_to_json() {
    let r = robot();
    let v = Validator::new(&r);
    let (mut p, t) = clean_unconstrained(&r);
    p.max_duration = 1.0;
    let report = v.validate(&p, &t);
    let json = serde_json::to_value(&report).unwrap();
    assert_eq!(json["valid"], false);
    let checks = json["checks"].as_array().unwrap();
    let d = checks.iter().find(|c| c["name"] == "duration").unwrap();
    assert_eq!(d["passed"], false);
    assert_eq!(d["comparison"], "at_most");
    assert_eq!(d["unit"], "s");
    assert_eq!(json["tolerances"]["line"], 0.02);
    let back: Report = serde_json::from_value(json).unwrap();
    assert_eq!(back, report);
    assert!(report.summary().starts_with("invalid: duration 3.0"));
}

#[test]
fn fast_path_agrees_with_the_full_report() {
    use rand::{RngExt, SeedableRng};
    let r = robot();
    let v = Validator::new(&r);
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(11);
    let (mut valid, mut invalid) = (0, 0);
    for _ in 0..60 {
        let a: Joints =
            std::array::from_fn(|j| rng.random_range(r.limits.q_min[j]..r.limits.q_max[j]));
        let b: Joints =
            std::array::from_fn(|j| rng.random_range(r.limits.q_min[j]..r.limits.q_max[j]));
        let t = min_jerk_rest_to_rest(&a, &b, rng.random_range(2.0..6.0), 64).unwrap();
        let p = nominal(&r, a, b, Task::Unconstrained, 5.0);
        let report = v.validate(&p, &t);
        assert_eq!(report.valid, v.is_valid(&p, &t));
        if report.valid {
            valid += 1;
        } else {
            invalid += 1;
            assert!(!report.passed(v.first_failure(&p, &t).unwrap().name));
        }
    }
    assert!(valid > 0 && invalid > 0, "{valid} {invalid}");
}
