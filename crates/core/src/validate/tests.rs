//! The validator's tests: one clean trajectory per task passes every check, and each check trips on
//! the trajectory made to fail it (with the fast path agreeing).

// Joint-indexed loops over several parallel arrays read clearer with an index.
#![allow(clippy::needless_range_loop)]

use super::*;
use crate::embodiment::{Embodiment, JointFailure};
use crate::problem::Task;
use crate::robot::{Joints, interpolation_steps};
use crate::trajectory::timing::{min_jerk_path_with, min_jerk_rest_to_rest};
use nalgebra::{Matrix3, Matrix6, Vector3, Vector6};

pub use crate::robot::READY;

pub fn robot() -> Robot {
    Robot::panda().unwrap()
}

fn nominal(r: &Robot, start: Joints, goal: Joints, task: Task, d: f64) -> Problem {
    Problem::nominal(r, start, goal, task, d).unwrap()
}

/// A free-space motion that passes every check: READY to a nearby pose, min-jerk, 3 s, 64 points.
pub fn clean_unconstrained(r: &Robot) -> (Problem, Trajectory) {
    let mut goal = READY;
    goal[0] += 1.0;
    goal[1] += 0.3;
    goal[3] += 0.4;
    goal[5] -= 0.3;
    let t = min_jerk_rest_to_rest(&READY, &goal, 3.0, 64).unwrap();
    (nominal(r, READY, goal, Task::Unconstrained, 5.0), t)
}

/// Damped-least-squares IK tracking `target(s)` (TCP position, orientation of the start kept) at
/// the min-jerk profile s(τ_k), k = 0..n: a level, straight push. Positions only, uniform times.
pub fn tcp_track(
    r: &Robot,
    q0: Joints,
    n: usize,
    duration: f64,
    target: impl Fn(f64) -> Vector3<f64>,
) -> Trajectory {
    let tcp = r.tcp_link();
    let rot = *r.tcp(&q0).rotation.matrix();
    let mut q = q0;
    let mut out = vec![q0];
    for k in 1..n {
        let tau = k as f64 / (n - 1) as f64;
        let s = tau * tau * tau * (10.0 - 15.0 * tau + 6.0 * tau * tau);
        let p = target(s);
        for _ in 0..30 {
            let pose = r.tcp(&q);
            let ep = p - pose.translation.vector;
            let re: Matrix3<f64> = rot * pose.rotation.matrix().transpose();
            let w = 0.5
                * Vector3::new(
                    re[(2, 1)] - re[(1, 2)],
                    re[(0, 2)] - re[(2, 0)],
                    re[(1, 0)] - re[(0, 1)],
                );
            let e = Vector6::new(ep.x, ep.y, ep.z, w.x, w.y, w.z);
            if e.norm() < 1e-10 {
                break;
            }
            let j = r.jacobian(&q, tcp);
            let jjt: Matrix6<f64> = j * j.transpose() + Matrix6::identity() * 1e-6;
            let dq = j.transpose() * jjt.try_inverse().unwrap() * e;
            for i in 0..DOF {
                q[i] += dq[i];
            }
        }
        out.push(q);
    }
    Trajectory::from_positions(out, duration / (n - 1) as f64).unwrap()
}

/// A constrained push that passes every check: the TCP 0.15 m along x and 0.1 m along y at constant
/// height and orientation, 64 waypoints over 4 s.
pub fn clean_constrained(r: &Robot) -> (Problem, Trajectory) {
    let p0 = r.tcp(&READY).translation.vector;
    let d = Vector3::new(0.15, 0.1, 0.0);
    let t = tcp_track(r, READY, 64, 4.0, |s| p0 + d * s);
    let goal = *t.positions.last().unwrap();
    (nominal(r, READY, goal, Task::Constrained, 5.0), t)
}

/// The trajectory without provided velocities and accelerations.
fn bare(mut t: Trajectory) -> Trajectory {
    t.velocities = None;
    t.accelerations = None;
    t
}

fn failed(report: &Report) -> Vec<CheckKind> {
    report.failures().map(|c| c.name).collect()
}

/// The one check that fails, with the fast path agreeing.
fn only_failure(v: &Validator, p: &Problem, t: &Trajectory, kind: CheckKind) -> Check {
    let report = v.validate(p, t);
    assert_eq!(failed(&report), vec![kind], "{}", report.summary());
    assert!(!report.valid);
    assert!(!v.is_valid(p, t));
    assert_eq!(v.first_failure(p, t).map(|c| c.name), Some(kind));
    report.check(kind).unwrap().clone()
}

#[test]
fn clean_trajectories_pass_every_check() {
    let r = robot();
    let v = Validator::new(&r);
    let (p, t) = clean_unconstrained(&r);
    let report = v.validate(&p, &t);
    assert!(report.valid, "{}", report.summary());
    assert!(v.is_valid(&p, &t));
    assert!(v.first_failure(&p, &t).is_none());
    let names: Vec<_> = report.checks.iter().map(|c| c.name).collect();
    use CheckKind::*;
    assert_eq!(
        names,
        vec![
            Endpoints,
            EndVelocity,
            Positions,
            Velocities,
            VelocityConsistency,
            Accelerations,
            InterpolatedAccelerations,
            Jerks,
            Duration,
            SelfCollision,
            SelfSurface,
            Floor
        ]
    );
    assert_eq!(report.surface_model, "panda-surface-v2");
    // Every pair's real surfaces more than the reported range apart: that value, unlocated.
    let ss = report.check(SelfSurface).unwrap();
    assert!(ss.passed && ss.worst == crate::validate::SURFACE_REPORTED_BELOW && ss.at.is_none());
    assert!(report.configurations_checked >= 64);
    // The configurations it reports checking are the ones it lists, waypoints first and last.
    let swept = v.swept_configurations(&t);
    assert_eq!(swept.len(), report.configurations_checked);
    assert_eq!(swept.len(), v.configurations(&t));
    assert_eq!(
        (swept[0], *swept.last().unwrap()),
        (t.positions[0], *t.positions.last().unwrap())
    );
    // The closest pair and the lowest link are reported even when passing.
    let sc = report.check(SelfCollision).unwrap();
    assert!(sc.worst > 0.0 && sc.at.as_ref().unwrap().links.is_some());
    assert!(
        report
            .check(Floor)
            .unwrap()
            .at
            .as_ref()
            .unwrap()
            .link
            .is_some()
    );

    let (p, t) = clean_constrained(&r);
    let report = v.validate(&p, &t);
    assert!(report.valid, "{}", report.summary());
    for kind in [Plane, Line, Orientation] {
        let c = report.check(kind).unwrap();
        assert!(c.passed && c.worst < 1e-6, "{kind}: {}", c.worst);
    }
    // Without velocities there is no consistency check; the end velocity is estimated.
    assert!(report.check(VelocityConsistency).is_none());
    let ev = report.check(EndVelocity).unwrap();
    assert_eq!(ev.at.as_ref().unwrap().source, Some(Source::Estimated));
}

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
    // The issue's case: −0.0175 rad/s passed the old rule (slack 1 % of the nominal 2.175 rad/s).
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

#[test]
fn self_collision_trips_at_a_waypoint_and_between_waypoints() {
    // The tuned spheres alone (the real-surface check has a test of its own).
    let r = robot().with_surface(None);
    let v = Validator::new(&r);
    // Into the folded elbow (the hand comes down onto the upper arm).
    let free = [0.0, 0.0, 0.0, -1.5, 0.0, 1.5, 0.0];
    let folded = [0.0, 0.0, 0.0, -3.0, 0.0, 0.2, 0.0];
    let t = min_jerk_rest_to_rest(&free, &folded, 4.0, 64).unwrap();
    let p = nominal(&r, free, folded, Task::Unconstrained, 10.0);
    let c = only_failure(&v, &p, &t, CheckKind::SelfCollision);
    assert!(c.worst < 0.0);
    let at = c.at.unwrap();
    let links = at.links.unwrap();
    assert!(links[0].starts_with("panda_link"), "{links:?}");
    // Two free waypoints whose straight motion collides in the middle: only the interpolated
    // configurations see it.
    let a = [0.0, 0.42, 0.52, -2.98, -0.97, 0.24, -1.2];
    let b = [0.0, -0.42, -0.52, -3.02, 0.97, 0.16, 1.2];
    assert!(r.is_collision_free(&a) && r.is_collision_free(&b));
    let t = Trajectory::new(vec![0.0, 4.0], vec![a, b], Some(vec![[0.0; DOF]; 2]), None).unwrap();
    let p = nominal(&r, a, b, Task::Unconstrained, 5.0);
    let c = only_failure(&v, &p, &t, CheckKind::SelfCollision);
    let at = c.at.unwrap();
    assert_eq!(at.segment, Some(0));
    assert!(at.fraction.is_some_and(|f| f > 0.0 && f < 1.0));
    assert_eq!(at.waypoint, None);
    // A coarser resolution than the collision's extent can miss it; the default does not.
    let coarse = Validator::with_tolerances(
        &r,
        Tolerances {
            interpolation_resolution: 10.0,
            ..Tolerances::default()
        },
    )
    .unwrap();
    assert!(coarse.validate(&p, &t).valid);
}

/// Where the tuned spheres keep two links apart but their real surfaces come closer than the points
/// can tell apart, `self_surface` fails alone, naming the pair; without surface points the check is
/// absent and the same motion is valid.
#[test]
fn self_surface_trips_where_the_tuned_spheres_pass() {
    let r = robot();
    let v = Validator::new(&r);
    let surface = r.surface().unwrap();
    let (q, frames) = crate::robot::surface_contact_configuration(&r);
    let (a, b, d) = surface.closest_pair_below(&r, &frames, 0.0).unwrap();
    let t = Trajectory::new(vec![0.0, 1.0], vec![q, q], Some(vec![[0.0; DOF]; 2]), None).unwrap();
    let p = nominal(&r, q, q, Task::Unconstrained, 5.0);
    let c = only_failure(&v, &p, &t, CheckKind::SelfSurface);
    assert!(
        (c.worst - d).abs() < 1e-12 && c.worst < -0.002,
        "{} {d}",
        c.worst
    );
    let names = [r.links[a].name.clone(), r.links[b].name.clone()];
    assert_eq!(c.at.unwrap().links, Some(names));
    let without = r.with_surface(None);
    let bare = Validator::new(&without);
    let report = bare.validate(&p, &t);
    assert!(report.valid && report.check(CheckKind::SelfSurface).is_none());
    assert_eq!(report.surface_model, "");
}

#[test]
fn floor_trips_below_z_0() {
    let r = robot();
    let v = Validator::new(&r);
    let a = [0.0, 0.3, 0.0, -0.5, 0.0, 1.5, 0.0];
    let b = [0.0, 1.76, 0.0, -0.07, 0.0, 1.5, 0.0];
    let t = min_jerk_rest_to_rest(&a, &b, 4.0, 64).unwrap();
    let p = nominal(&r, a, b, Task::Unconstrained, 5.0);
    let c = only_failure(&v, &p, &t, CheckKind::Floor);
    // The real surface (panda-surface-v2, less its covering radius) reaches 7.8 cm below the floor
    // here; the covering model (panda-covering-v2, now the broad phase only) 8.2 cm.
    assert!(c.worst < -0.075 && c.worst > -0.08, "{}", c.worst);
    assert!(r.covering_floor_clearance(&b).clearance < c.worst);
    let at = c.at.unwrap();
    assert_eq!(at.waypoint, Some(63));
    assert!(at.link.is_some());
}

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

#[test]
fn a_validator_of_the_robots_world_reports_as_the_robots() {
    let r = robot();
    let v = Validator::new(&r);
    let w = Validator::with_world(CollisionWorld::new(&r), Tolerances::default()).unwrap();
    for (p, t) in [clean_unconstrained(&r), clean_constrained(&r)] {
        let hurried = Problem {
            max_duration: 1.0,
            ..p
        };
        assert_eq!(w.validate(&p, &t), v.validate(&p, &t));
        assert_eq!(w.validate(&hurried, &t), v.validate(&hurried, &t));
        assert!(!w.validate(&hurried, &t).valid);
    }
    let bad = Tolerances {
        line: f64::NAN,
        ..Tolerances::default()
    };
    assert_eq!(
        Validator::with_world(CollisionWorld::new(&r), bad)
            .unwrap_err()
            .field,
        "line"
    );
}

#[test]
fn collision_worst_matches_the_robot_checker() {
    // The validator's own pruned search finds the same closest pair as Robot::closest_self_contact.
    let r = robot();
    let v = Validator::new(&r);
    let (p, t) = clean_unconstrained(&r);
    let report = v.validate(&p, &t);
    let c = report.check(CheckKind::SelfCollision).unwrap();
    let tol = Tolerances::default().interpolation_resolution;
    let mut best = f64::INFINITY;
    for w in t.positions.windows(2) {
        let steps = interpolation_steps(&w[0], &w[1], tol);
        for i in 0..steps {
            let s = i as f64 / steps as f64;
            let q: Joints = std::array::from_fn(|j| w[0][j] + (w[1][j] - w[0][j]) * s);
            best = best.min(r.closest_self_contact(&q).unwrap().distance);
        }
    }
    best = best.min(
        r.closest_self_contact(t.positions.last().unwrap())
            .unwrap()
            .distance,
    );
    assert!((c.worst - best).abs() < 1e-12, "{} vs {best}", c.worst);
    let f = report.check(CheckKind::Floor).unwrap();
    assert!(f.worst > 0.0);
}
