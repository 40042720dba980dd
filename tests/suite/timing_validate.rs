//! Timing and the validator together, as the planners use them: a path, timed, must pass
//! `EVALUATION.md` §2 — in particular under a slowed or one-sided joint, where minimum jerk does not fit
//! the allowed duration and time-optimal retiming does.

use deft::embodiment::{Embodiment, JointFailure};
use deft::trajectory::timing::{
    Derivatives, JointLimits, RetimeOptions, TimingError, min_jerk_min_duration, min_jerk_path,
    min_jerk_rest_to_rest, project_one_sided, retime_time_optimal,
};
use deft::validate::{CheckKind, Validator};
use deft::{Joints, Problem, Robot, Task};

use deft::robot::READY;

/// Retiming within `max_duration` s at `n_points` samples.
fn within(max_duration: f64, n_points: usize) -> RetimeOptions {
    RetimeOptions {
        max_duration: Some(max_duration),
        n_points: Some(n_points),
        ..RetimeOptions::default()
    }
}

fn goal() -> Joints {
    let mut g = READY;
    g[0] += 0.8;
    g[3] += 0.5;
    g[5] -= 0.3;
    g
}

#[test]
fn a_slowed_joint_fits_5_s_time_optimally_but_not_with_minimum_jerk() {
    let r = Robot::panda().unwrap();
    let v = Validator::new(&r);
    let e = Embodiment::from_failures(
        &[JointFailure::VelocityScale {
            joint: 0,
            factor: 0.1,
        }],
        &r.limits,
    )
    .unwrap();
    let p = Problem::new(READY, goal(), e, Task::Unconstrained, 5.0).unwrap();
    let limits = JointLimits::for_embodiment(&e, &r.limits);
    // Minimum jerk peaks at 1.875× the mean: at 5 s joint 1 would need 0.3 rad/s of its 0.2175.
    let mj = min_jerk_rest_to_rest(&READY, &goal(), 5.0, 64).unwrap();
    let report = v.validate(&p, &mj);
    assert!(
        !report.passed(CheckKind::Velocities),
        "{}",
        report.summary()
    );
    let needed = min_jerk_min_duration(&[READY, goal()], &limits).unwrap();
    assert!(needed > 6.8, "{needed}");
    // Time-optimal: about 0.8 / 0.2175 = 3.7 s, and valid.
    for derivatives in [Derivatives::FromSamples, Derivatives::Analytic] {
        let opts = RetimeOptions {
            max_duration: Some(p.max_duration),
            n_points: Some(64),
            derivatives,
            ..RetimeOptions::default()
        };
        let t = retime_time_optimal(&[READY, goal()], &limits, &opts).unwrap();
        assert!(t.duration() < 3.9, "{}", t.duration());
        let report = v.validate(&p, &t);
        assert!(report.valid, "{derivatives:?}: {}", report.summary());
    }
}

#[test]
fn a_one_sided_joint_moves_monotonically_after_projection() {
    let r = Robot::panda().unwrap();
    let v = Validator::new(&r);
    let e = Embodiment::from_failures(
        &[JointFailure::VelocityRange {
            joint: 0,
            min: 0.0,
            max: 0.5,
        }],
        &r.limits,
    )
    .unwrap();
    let p = Problem::new(READY, goal(), e, Task::Unconstrained, 5.0).unwrap();
    // A jittery path (as a diffusion sample or a planner may give): joint 1 steps back now and then.
    let mut path: Vec<Joints> = (0..64)
        .map(|k| {
            let s = k as f64 / 63.0;
            let mut q: Joints = std::array::from_fn(|j| READY[j] + (goal()[j] - READY[j]) * s);
            if k > 0 && k < 63 {
                q[0] += 0.02 * (k as f64 * 1.7).sin();
            }
            q
        })
        .collect();
    let limits = JointLimits::for_embodiment(&e, &r.limits);
    assert!(matches!(
        retime_time_optimal(&path, &limits, &within(5.0, 64)),
        Err(TimingError::WrongDirection { joint: 0, .. })
    ));
    project_one_sided(&mut path, &e);
    let t = retime_time_optimal(&path, &limits, &within(5.0, 64)).unwrap();
    let report = v.validate(&p, &t);
    assert!(report.valid, "{}", report.summary());
    assert!(t.positions.windows(2).all(|w| w[1][0] >= w[0][0]));
}

#[test]
fn a_multi_waypoint_path_timed_at_its_minimum_jerk_duration_is_valid() {
    let r = Robot::panda().unwrap();
    let v = Validator::new(&r);
    // An RRT-like polyline with sharp corners.
    let mut a = READY;
    a[0] += 0.4;
    a[1] += 0.3;
    let mut b = a;
    b[3] += 0.5;
    b[1] -= 0.2;
    let path = [READY, a, b, goal()];
    let e = Embodiment::nominal(&r.limits);
    let limits = JointLimits::for_embodiment(&e, &r.limits);
    let d = min_jerk_min_duration(&path, &limits).unwrap();
    let p = Problem::new(READY, goal(), e, Task::Unconstrained, 5.0).unwrap();
    // Plain minimum jerk jumps in acceleration where a blend starts or ends; averaged over the jerk
    // window (the motion at `d`, the window longer) it is what the controller can follow.
    let jerk_limited = JointLimits::nominal(&r.limits);
    let w = deft::trajectory::timing::jerk_window(&jerk_limited).unwrap();
    let t = deft::trajectory::timing::min_jerk_path_limited(
        &path,
        d + w,
        64,
        f64::INFINITY,
        &jerk_limited,
    )
    .unwrap();
    let report = v.validate(&p, &t);
    assert!(report.valid, "{}", report.summary());
    // The acceleration or a velocity is at its limit: the duration is the smallest that works.
    let t = min_jerk_path(&path, 0.9 * d, 256).unwrap();
    assert!(!v.validate(&p, &t).valid);
    // Time-optimal is faster still, and valid.
    let t = retime_time_optimal(&path, &limits, &within(5.0, 64)).unwrap();
    assert!(t.duration() < 0.8 * d, "{} vs {d}", t.duration());
    let report = v.validate(&p, &t);
    assert!(report.valid, "{}", report.summary());
}

#[test]
fn too_short_a_max_duration_is_an_error_with_the_numbers() {
    let r = Robot::panda().unwrap();
    let e = Embodiment::from_failures(
        &[JointFailure::VelocityScale {
            joint: 3,
            factor: 0.05,
        }],
        &r.limits,
    )
    .unwrap();
    let limits = JointLimits::for_embodiment(&e, &r.limits);
    let err = retime_time_optimal(&[READY, goal()], &limits, &within(2.0, 64)).unwrap_err();
    let TimingError::ExceedsMaxDuration {
        required,
        max_duration,
        joint,
        ..
    } = err
    else {
        panic!("{err}");
    };
    // Joint 4 moves 0.5 rad at 0.109 rad/s: at least 4.6 s.
    assert!(required > 4.5 && required < 4.8, "{required}");
    assert_eq!((max_duration, joint), (2.0, 3));
}
