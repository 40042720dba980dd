//! Timing over real gRPC: the scaling factors, the output sample period and the controller's
//! checks (`interpolated_accelerations`, `jerks`) in Plan and Validate.

use crate::common::*;
use deft::service::pb;

const JERK_LIMITS: [f64; 7] = [7500.0, 3750.0, 5000.0, 6250.0, 7500.0, 10000.0, 10000.0];

fn rrt(mut r: pb::PlanRequest) -> pb::PlanRequest {
    let o = r.options.get_or_insert_with(Default::default);
    o.planner = pb::PlannerChoice::PlannerRrtConnect as i32;
    o.fallback = Some(false);
    r
}

fn peak_speed(t: &pb::JointTrajectory) -> f64 {
    t.points
        .iter()
        .flat_map(|p| p.velocities.iter().map(|v| v.abs()))
        .fold(0.0, f64::max)
}

fn duration(t: &pb::JointTrajectory) -> f64 {
    t.points.last().unwrap().time_from_start
}

#[tokio::test]
async fn scaling_factors_slow_the_answer_and_are_refused_outside_zero_one() {
    let robot = robot();
    let (loader, _) = ort_loader(robot.clone(), 8, 16);
    let server = start(config(), robot, loader).await;
    wait_serving(&server).await;
    let mut c = planner(&server).await;
    let full = c
        .plan(rrt(plan_request(pb::Task::Unconstrained, 1, 5)))
        .await
        .unwrap()
        .into_inner();
    assert_eq!(
        full.status,
        pb::PlanStatus::Found as i32,
        "{}",
        full.message
    );
    let report = full.report.clone().unwrap();
    assert_eq!(report.interpolation, "quintic");
    assert_eq!(report.max_velocity_scaling_factor, 1.0);
    for name in ["interpolated_accelerations", "jerks"] {
        assert!(report_check(&report, name).passed, "{name}");
    }
    // Half the velocity, a quarter of the acceleration, an eighth of the jerk: the same motion twice
    // as slow (same path: RRT-Connect is seeded).
    let mut half = rrt(plan_request(pb::Task::Unconstrained, 1, 5));
    {
        let o = half.options.as_mut().unwrap();
        o.max_velocity_scaling_factor = Some(0.5);
        o.max_acceleration_scaling_factor = Some(0.25);
        o.max_jerk_scaling_factor = Some(0.125);
    }
    let slow = c.plan(half).await.unwrap().into_inner();
    assert_eq!(
        slow.status,
        pb::PlanStatus::Found as i32,
        "{}",
        slow.message
    );
    let (t1, t2) = (full.trajectory.unwrap(), slow.trajectory.unwrap());
    let ratio = duration(&t2) / duration(&t1);
    assert!((ratio - 2.0).abs() < 0.04, "duration ratio {ratio}");
    let speed = peak_speed(&t2) / peak_speed(&t1);
    assert!((speed - 0.5).abs() < 0.01, "peak speed ratio {speed}");
    let r2 = slow.report.unwrap();
    assert_eq!(r2.max_acceleration_scaling_factor, 0.25);
    // The full-speed answer is refused by a Validate at half the velocity.
    let v = c
        .validate(pb::ValidateRequest {
            max_velocity_scaling_factor: Some(0.5),
            ..validate_request(problem(pb::Task::Unconstrained), t1.clone())
        })
        .await
        .unwrap()
        .into_inner()
        .report
        .unwrap();
    assert!(!v.passed && !report_check(&v, "velocities").passed);
    assert_eq!(v.max_velocity_scaling_factor, 0.5);
    // Outside (0, 1]: INVALID_ARGUMENT naming the field, for Plan and Validate.
    for bad in [0.0, 1.5, f64::NAN] {
        let mut r = rrt(plan_request(pb::Task::Unconstrained, 1, 5));
        r.options.as_mut().unwrap().max_velocity_scaling_factor = Some(bad);
        let e = c.plan(r).await.unwrap_err();
        assert_eq!(e.code(), tonic::Code::InvalidArgument);
        assert_eq!(
            violated_fields(&e),
            ["options.max_velocity_scaling_factor"],
            "{bad}"
        );
    }
    let e = c
        .validate(pb::ValidateRequest {
            max_jerk_scaling_factor: Some(-1.0),
            ..validate_request(problem(pb::Task::Unconstrained), t1)
        })
        .await
        .unwrap_err();
    assert_eq!(e.code(), tonic::Code::InvalidArgument);
    assert_eq!(violated_fields(&e), ["max_jerk_scaling_factor"]);
}

#[tokio::test]
async fn a_sample_period_of_one_millisecond_streams_to_a_1khz_controller() {
    let robot = robot();
    let (loader, _) = ort_loader(robot.clone(), 8, 16);
    let server = start(config(), robot, loader).await;
    wait_serving(&server).await;
    let mut c = planner(&server).await;
    let mut r = rrt(plan_request(pb::Task::Unconstrained, 1, 5));
    r.options.as_mut().unwrap().sample_period = Some(0.001);
    let out = c.plan(r).await.unwrap().into_inner();
    assert_eq!(out.status, pb::PlanStatus::Found as i32, "{}", out.message);
    let t = out.trajectory.unwrap();
    let n = t.points.len();
    assert!(n > 100, "{n} points");
    for (k, p) in t.points.iter().enumerate() {
        assert!(
            (p.time_from_start - k as f64 * 0.001).abs() < 1e-9,
            "point {k}"
        );
        assert_eq!(p.accelerations.len(), 7);
    }
    assert_eq!(t.points[0].positions, START.to_vec());
    assert_eq!(t.points[n - 1].positions, GOAL.to_vec());
    // Finite-difference jerk of the positions, as libfranka sees the stream.
    let q = |k: usize, j: usize| t.points[k].positions[j];
    let mut worst: f64 = 0.0;
    for k in 0..n - 3 {
        for j in 0..7 {
            let d3 = q(k + 3, j) - 3.0 * q(k + 2, j) + 3.0 * q(k + 1, j) - q(k, j);
            worst = worst.max((d3 / 1e-9).abs() / JERK_LIMITS[j]);
        }
    }
    assert!(
        worst <= 1.0,
        "finite-difference jerk at {worst} of the limit"
    );
    let report = out.report.unwrap();
    assert!(report.passed);
    assert_eq!(report.waypoints as usize, n);
    // An answer of more than 10 000 points is refused, naming the field and the duration: a motion
    // at 5 % of the velocity lasts over 5 s (joint 1 travels 0.8 rad), 0.5 ms apart that is too many.
    let mut r = rrt(plan_request(pb::Task::Unconstrained, 1, 5));
    {
        let o = r.options.as_mut().unwrap();
        o.max_velocity_scaling_factor = Some(0.05);
        o.sample_period = Some(0.0005);
    }
    let e = c.plan(r).await.unwrap_err();
    assert_eq!(e.code(), tonic::Code::InvalidArgument);
    assert_eq!(violated_fields(&e), ["options.sample_period"]);
    assert!(e.message().contains("the answer lasts"), "{}", e.message());
    // Outside [0.0005, 1] s: refused too.
    let mut r = rrt(plan_request(pb::Task::Unconstrained, 1, 5));
    r.options.as_mut().unwrap().sample_period = Some(0.0);
    let e = c.plan(r).await.unwrap_err();
    assert_eq!(violated_fields(&e), ["options.sample_period"]);
}

#[tokio::test]
async fn plan_sequence_resamples_the_joined_motion_and_keeps_each_segment_at_its_goal() {
    let robot = robot();
    let (loader, _) = ort_loader(robot.clone(), 8, 16);
    let server = start(config(), robot, loader).await;
    wait_serving(&server).await;
    let mut c = planner(&server).await;
    let segment = |goal: [f64; 7], hold: f64| pb::SequenceSegment {
        goal: goal.to_vec(),
        task: pb::Task::Unconstrained as i32,
        max_duration: Some(8.0),
        hold_seconds: hold,
        ..Default::default()
    };
    let r = c
        .plan_sequence(pb::PlanSequenceRequest {
            start: START.to_vec(),
            segments: vec![segment(GOAL, 0.2), segment(START, 0.0)],
            options: Some(pb::PlanOptions {
                planner: pb::PlannerChoice::PlannerRrtConnect as i32,
                seed: Some(2),
                max_velocity_scaling_factor: Some(0.5),
                sample_period: Some(0.004),
                ..Default::default()
            }),
            ..Default::default()
        })
        .await
        .unwrap()
        .into_inner();
    assert_eq!(r.status, pb::PlanStatus::Found as i32, "{}", r.message);
    let report = r.report.unwrap();
    assert!(report.passed && report.max_velocity_scaling_factor == 0.5);
    let t = r.trajectory.unwrap();
    for (k, p) in t.points.iter().enumerate() {
        assert!(
            (p.time_from_start - k as f64 * 0.004).abs() < 1e-9,
            "point {k}"
        );
    }
    let s = &r.segments;
    assert_eq!(s.len(), 2);
    assert_eq!(s[0].first_point, 0);
    assert_eq!(s[1].last_point as usize, t.points.len() - 1);
    // The hold: 0.2 s at rest between the two motions, 50 periods.
    assert!((s[1].start_time - s[0].end_time - 0.2).abs() < 0.01);
    for seg in s {
        let end = &t.points[seg.last_point as usize];
        let off = end
            .positions
            .iter()
            .zip(&seg.goal)
            .map(|(a, b)| (a - b).abs())
            .fold(0.0, f64::max);
        assert!(off < 1e-4, "segment end {off} rad from its goal");
        assert!(end.velocities.iter().all(|v| v.abs() < 0.01), "at rest");
        assert_eq!(end.time_from_start, seg.end_time);
    }
}
