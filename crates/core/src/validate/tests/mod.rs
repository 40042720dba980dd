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

mod collision;
mod input;
mod motion;
mod scene;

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
