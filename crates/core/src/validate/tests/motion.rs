//! The endpoint, velocity, acceleration and duration checks, each tripped by a trajectory made to fail it.

#![allow(clippy::needless_range_loop)]

use super::*;

#[test]
fn endpoints_trip_on_a_missed_goal() {
    let r = robot();
    let v = Validator::new(&r);
    let (mut p, t) = clean_unconstrained(&r);
    p.goal[4] += 2e-3;
    let c = only_failure(&v, &p, &t, CheckKind::Endpoints);
    assert!((c.worst - 2e-3).abs() < 1e-12 && c.limit == 1e-3);
    let at = c.at.unwrap();
    assert_eq!((at.waypoint, at.joint), (Some(63), Some(4)));
    assert_eq!(at.joint_name.as_deref(), Some("panda_joint5"));
    // Within tolerance passes.
    p.goal[4] -= 1.5e-3;
    assert!(v.validate(&p, &t).valid);
}

#[test]
fn end_velocity_trips_on_a_moving_start() {
    let r = robot();
    let v = Validator::new(&r);
    let (p, mut t) = clean_unconstrained(&r);
    t.velocities.as_mut().unwrap()[0][1] = 0.08;
    let c = only_failure(&v, &p, &t, CheckKind::EndVelocity);
    let at = c.at.unwrap();
    assert_eq!(
        (at.waypoint, at.joint, at.source),
        (Some(0), Some(1), Some(Source::Provided))
    );
    assert_eq!(c.worst, 0.08);
    // Without velocities: a constant-velocity motion is estimated as moving at both ends.
    let mut goal = READY;
    goal[2] += 0.4;
    let t = Trajectory::from_positions(
        (0..20)
            .map(|k| std::array::from_fn(|j| READY[j] + (goal[j] - READY[j]) * k as f64 / 19.0))
            .collect(),
        0.1,
    )
    .unwrap();
    let p = nominal(&r, READY, goal, Task::Unconstrained, 5.0);
    let c = only_failure(&v, &p, &t, CheckKind::EndVelocity);
    assert!((c.worst - 0.4 / 1.9).abs() < 1e-9, "{}", c.worst);
    assert_eq!(c.at.unwrap().source, Some(Source::Estimated));
}

#[test]
fn positions_trip_outside_the_failed_range() {
    let r = robot();
    let v = Validator::new(&r);
    let (p, t) = clean_unconstrained(&r);
    // Joint 4's range reduced so that the middle of the motion leaves it (start and goal inside).
    let mut bumped = bare(t.clone());
    for (k, q) in bumped.positions.iter_mut().enumerate() {
        q[3] -= 0.5 * (std::f64::consts::PI * k as f64 / 63.0).sin().powi(2);
    }
    let lo = p.start[3].min(p.goal[3]) - 0.1;
    let e = Embodiment::from_failures(
        &[JointFailure::PositionRange {
            joint: 3,
            min: lo,
            max: -0.0698,
        }],
        &r.limits,
    )
    .unwrap();
    let p = Problem::new(p.start, p.goal, e, Task::Unconstrained, 5.0).unwrap();
    assert!(v.validate(&p, &t).valid);
    let c = only_failure(&v, &p, &bumped, CheckKind::Positions);
    assert_eq!(c.comparison, Comparison::AtLeast);
    assert!((c.limit - (lo - 1e-6)).abs() < 1e-12);
    let at = c.at.unwrap();
    assert_eq!(at.joint, Some(3));
    assert!((20..44).contains(&at.waypoint.unwrap()), "{at:?}");
    // A locked joint held exactly passes.
    let mut locked_goal = p.goal;
    locked_goal[6] = READY[6];
    let e = Embodiment::from_failures(
        &[JointFailure::Locked {
            joint: 6,
            angle: READY[6],
        }],
        &r.limits,
    )
    .unwrap();
    let t = min_jerk_rest_to_rest(&READY, &locked_goal, 3.0, 64).unwrap();
    let p = Problem::new(READY, locked_goal, e, Task::Unconstrained, 5.0).unwrap();
    assert!(v.validate(&p, &t).valid, "{}", v.validate(&p, &t).summary());
}

#[test]
fn velocities_trip_on_a_slowed_joint_and_on_reverse_motion() {
    let r = robot();
    let v = Validator::new(&r);
    let (p, t) = clean_unconstrained(&r);
    // Joint 1 moves 1 rad in 3 s: min-jerk peak 0.625 rad/s. Limit it to 0.5.
    let e = Embodiment::from_failures(
        &[JointFailure::VelocityRange {
            joint: 0,
            min: -0.5,
            max: 0.5,
        }],
        &r.limits,
    )
    .unwrap();
    let slowed = Problem::new(p.start, p.goal, e, Task::Unconstrained, 5.0).unwrap();
    let c = only_failure(&v, &slowed, &t, CheckKind::Velocities);
    assert!((c.limit - 0.505).abs() < 1e-12, "{}", c.limit);
    assert!((c.worst - 0.625).abs() < 1e-3, "{}", c.worst);
    assert_eq!(c.at.as_ref().unwrap().joint, Some(0));
    // Without provided velocities the segment velocities trip it.
    let bare = bare(t.clone());
    let c = only_failure(&v, &slowed, &bare, CheckKind::Velocities);
    let at = c.at.unwrap();
    assert_eq!(
        (at.joint, at.source),
        (Some(0), Some(Source::FiniteDifference))
    );
    assert!(at.segment.is_some() && c.worst > 0.6);
    // One-sided [0, 2]: a path that goes up with a backwards wiggle trips the lower side, whose
    // slack is numeric only (ZERO_BOUND_SLACK).
    let e = Embodiment::from_failures(
        &[JointFailure::VelocityRange {
            joint: 0,
            min: 0.0,
            max: 2.0,
        }],
        &r.limits,
    )
    .unwrap();
    let one_sided = Problem::new(p.start, p.goal, e, Task::Unconstrained, 5.0).unwrap();
    assert!(v.validate(&one_sided, &bare).valid);
    let mut wiggle = bare.clone();
    for (k, q) in wiggle.positions.iter_mut().enumerate() {
        let x = std::f64::consts::PI * k as f64 / 63.0;
        q[0] += 0.4 * (2.0 * x).sin() * x.sin().powi(2);
    }
    let c = only_failure(&v, &one_sided, &wiggle, CheckKind::Velocities);
    assert_eq!(c.comparison, Comparison::AtLeast);
    assert_eq!(c.limit, -ZERO_BOUND_SLACK);
    assert!(c.worst < c.limit);
    // Numeric noise of a stationary one-sided joint passes (1e-9 rad over 48 ms: 2e-8 rad/s).
    let mut noisy = bare.clone();
    noisy.positions[30][0] -= 1e-9;
    assert!(v.validate(&one_sided, &noisy).valid);
}

#[test]
fn a_zero_velocity_bound_gets_numeric_slack_only() {
    let r = robot();
    let v = Validator::new(&r);
    const { assert!(ZERO_BOUND_SLACK > 0.0 && ZERO_BOUND_SLACK <= 1e-6) };
    // Joint 3 may only move up (qd_min = 0); the clean trajectory holds it while others move.
    let e = Embodiment::from_failures(
        &[JointFailure::VelocityRange {
            joint: 2,
            min: 0.0,
            max: 1.0,
        }],
        &r.limits,
    )
    .unwrap();
    let (p, _) = clean_unconstrained(&r);
    let p = Problem::new(p.start, p.goal, e, Task::Unconstrained, 5.0).unwrap();
    // Down at `rate` from waypoint 21 to 32, then back up by waypoint 43 (positions only).
    let with_drift = |rate: f64| {
        let mut t = bare(clean_unconstrained(&r).1);
        let times = t.times.clone();
        let (a, m, b) = (times[21], times[32], times[43]);
        for (q, &tk) in t.positions.iter_mut().zip(&times) {
            q[2] -= rate * ((tk.clamp(a, m) - a) - (tk.clamp(m, b) - m));
        }
        t
    };
    // The case: −0.0175 rad/s passed the old rule (slack 1 % of the nominal 2.175 rad/s).
    let c = only_failure(&v, &p, &with_drift(0.0175), CheckKind::Velocities);
    assert_eq!((c.limit, c.at.unwrap().joint), (-ZERO_BOUND_SLACK, Some(2)));
    assert!((c.worst + 0.0175).abs() < 1e-9, "{}", c.worst);
    // Just beyond the slack fails; within it passes.
    assert!(!v.validate(&p, &with_drift(2.0 * ZERO_BOUND_SLACK)).valid);
    assert!(v.validate(&p, &with_drift(0.5 * ZERO_BOUND_SLACK)).valid);
    // A nonzero bound keeps its relative slack.
    let c = only_failure(
        &v,
        &Problem {
            embodiment: Embodiment {
                qd_min: {
                    let mut m = e.qd_min;
                    m[2] = -0.01;
                    m
                },
                ..e
            },
            ..p
        },
        &with_drift(0.0175),
        CheckKind::Velocities,
    );
    assert!((c.limit + 0.0101).abs() < 1e-12, "{}", c.limit);
}

#[test]
fn provided_velocities_out_of_range_trip_velocities() {
    let r = robot();
    let v = Validator::new(&r);
    let (p, mut t) = clean_unconstrained(&r);
    // 2.2 rad/s on joint 3 (limit 2.175 + 1 %): out of range, and inconsistent.
    t.velocities.as_mut().unwrap()[30][2] = 2.2;
    let report = v.validate(&p, &t);
    // The controller's quintic through the spike accelerates and jerks out of its limits too.
    assert_eq!(
        failed(&report),
        vec![
            CheckKind::Velocities,
            CheckKind::VelocityConsistency,
            CheckKind::InterpolatedAccelerations,
            CheckKind::Jerks
        ]
    );
    let c = report.check(CheckKind::Velocities).unwrap();
    let at = c.at.as_ref().unwrap();
    assert_eq!(
        (at.waypoint, at.joint, at.source),
        (Some(30), Some(2), Some(Source::Provided))
    );
}

#[test]
fn velocity_consistency_trips_on_velocities_that_disagree_with_the_positions() {
    let r = robot();
    let v = Validator::new(&r);
    let (p, mut t) = clean_unconstrained(&r);
    let c0 = t.central_velocities()[10][3];
    t.velocities.as_mut().unwrap()[10][3] = c0 + 0.1 + 0.1 * c0.abs() + 0.01;
    let c = only_failure(&v, &p, &t, CheckKind::VelocityConsistency);
    let at = c.at.unwrap();
    assert_eq!((at.waypoint, at.joint), (Some(10), Some(3)));
    assert!((c.limit - (0.1 + 0.1 * c0.abs())).abs() < 1e-12);
    // Just inside passes.
    t.velocities.as_mut().unwrap()[10][3] = c0 + 0.1 + 0.1 * c0.abs() - 0.01;
    assert!(v.validate(&p, &t).valid);
}

#[test]
fn accelerations_trip_on_a_velocity_jump() {
    let r = robot();
    let v = Validator::new(&r);
    // A corner without blending: the velocity jumps at the middle waypoint.
    let mut mid = READY;
    mid[0] += 0.5;
    let mut goal = mid;
    goal[1] += 0.3;
    let t = bare(min_jerk_path_with(&[READY, mid, goal], 1.5, 64, 0.0).unwrap());
    let p = nominal(&r, READY, goal, Task::Unconstrained, 5.0);
    let report = v.validate(&p, &t);
    // Seen at the waypoints and, larger, by the controller's interpolation at 1 kHz.
    assert_eq!(
        failed(&report),
        vec![
            CheckKind::Accelerations,
            CheckKind::InterpolatedAccelerations,
            CheckKind::Jerks
        ]
    );
    let c = report.check(CheckKind::Accelerations).unwrap().clone();
    let at = c.at.unwrap();
    assert!(at.joint == Some(0) || at.joint == Some(1));
    assert!(c.worst > c.limit);
    let ci = report.check(CheckKind::InterpolatedAccelerations).unwrap();
    assert!(ci.worst > c.worst, "{} vs {}", ci.worst, c.worst);
    // Jerk limited (averaged over a few ms, points placed for the quintic): valid.
    let limits = crate::trajectory::timing::JointLimits::nominal(&r.limits);
    let t = crate::trajectory::timing::min_jerk_path_limited(
        &[READY, mid, goal],
        1.5,
        64,
        f64::INFINITY,
        &limits,
    )
    .unwrap();
    assert!(v.validate(&p, &t).valid, "{}", v.validate(&p, &t).summary());
}

#[test]
fn duration_trips_past_max_duration() {
    let r = robot();
    let v = Validator::new(&r);
    let (mut p, t) = clean_unconstrained(&r);
    p.max_duration = 2.9;
    let c = only_failure(&v, &p, &t, CheckKind::Duration);
    assert_eq!((c.worst, c.limit), (3.0, 2.9));
    p.max_duration = 3.0;
    assert!(v.validate(&p, &t).valid);
}

/// The controller's pass skips the inside of segments that cannot beat the running worsts: on every
/// kind of interpolation, valid and failing, smooth and cornered, scaled down or not, its two worsts
/// (margin, value, location) are the every-sample reference's, bit for bit.
#[test]
fn the_controller_pass_skipping_segments_is_every_samples() {
    use super::super::checks::{Input, controller_every_sample};
    use crate::trajectory::timing::{JointLimits, RetimeOptions, retime_time_optimal};
    use rand::{RngExt, SeedableRng};
    let r = robot();
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(27);
    let tol = Tolerances::default();
    let (mut compared, mut failing) = (0, 0);
    for case in 0..240 {
        let start = READY;
        let n = 2 + case % 5;
        let path: Vec<Joints> = (0..n)
            .map(|k| {
                let mut q = READY;
                for j in 0..DOF {
                    let d = if k == 0 {
                        0.0
                    } else {
                        rng.random_range(-0.8..0.8)
                    };
                    q[j] = (q[j] + d).clamp(r.limits.q_min[j] + 0.05, r.limits.q_max[j] - 0.05);
                }
                q
            })
            .collect();
        let goal = *path.last().unwrap();
        let mut p = nominal(&r, start, goal, Task::Unconstrained, 30.0);
        let limits = JointLimits::nominal(&r.limits);
        let timed = match case % 4 {
            // The service's timing: quintic through its own derivatives.
            0 | 1 => retime_time_optimal(&path, &limits, &RetimeOptions::default()).unwrap(),
            // Minimum jerk, corners unblended (acceleration jumps) or blended.
            2 => min_jerk_path_with(&path, rng.random_range(0.6..4.0), 64, 0.0).unwrap(),
            _ => min_jerk_path_with(&path, rng.random_range(0.6..4.0), 48, 0.2).unwrap(),
        };
        let trajectories = [
            timed.clone(),
            Trajectory {
                accelerations: None,
                ..timed.clone()
            },
            bare(timed),
        ];
        for t in &trajectories {
            // Full limits, then scaled down until samples fail.
            for scale in [1.0, 0.7, 0.3] {
                p.scaling.acceleration = scale;
                p.scaling.jerk = scale;
                let input = Input {
                    problem: &p,
                    traj: t,
                    tol: &tol,
                    nominal: &r.limits,
                    controller: Default::default(),
                };
                let (fast, every) = (input.controller(), controller_every_sample(&input));
                assert_eq!(
                    format!("{fast:?}"),
                    format!("{every:?}"),
                    "case {case}, scale {scale}"
                );
                compared += 1;
                failing += (!every.0.passed() || !every.1.passed()) as usize;
            }
        }
    }
    // Both kinds of answer were compared, many times each.
    assert!(
        failing > 300 && compared - failing > 300,
        "{failing} of {compared} failing"
    );
}
