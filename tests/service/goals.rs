//! Pose goals and PlanSequence over real gRPC against an in-process server with the tiny
//! fixture model (real ONNX Runtime): goals reached within 1 mm / 0.01 rad (checked by forward
//! kinematics), refusals naming the pose and the reason, a sequence joined with its boundaries, a
//! failing middle segment, and Validate with segments.

use crate::common::*;
use deft::Robot;
use deft::service::pb;
use tonic_types::StatusExt;

pub(crate) fn pose_of(robot: &Robot, q: &[f64]) -> pb::Pose {
    let q: deft::Joints = q.try_into().unwrap();
    let p = deft::pose::Pose::from_transform(&robot.tcp(&q));
    deft::service::convert_pose::pose_to_pb(&p)
}

pub(crate) fn pose_goal(pose: pb::Pose, free_yaw: bool) -> pb::PoseGoal {
    pb::PoseGoal {
        pose: Some(pose),
        position_tolerance: 0.0,
        orientation_tolerance: 0.0,
        free_yaw,
    }
}

fn pose_request(
    goal: pb::PoseGoal,
    task: pb::Task,
    failure: Option<pb::Failure>,
) -> pb::PlanRequest {
    let mut r = plan_request(task, 2, 7);
    let p = r.problem.as_mut().unwrap();
    p.goal.clear();
    p.pose_goal = Some(goal);
    p.failure = failure;
    r
}

fn locked_j4(angle: f64) -> Option<pb::Failure> {
    Some(pb::Failure {
        spec: Some(pb::failure::Spec::Joints(pb::JointFailures {
            failures: vec![pb::JointFailure {
                joint: 3,
                kind: Some(pb::joint_failure::Kind::LockedAngle(angle)),
            }],
        })),
    })
}

/// (position error m, rotation angle rad; with `free_yaw` the z-axis angle) of FK(q) against `p`.
fn errors(robot: &Robot, q: &[f64], p: &pb::Pose, free_yaw: bool) -> (f64, f64) {
    let q: deft::Joints = q.try_into().unwrap();
    let target = deft::pose::Pose::from_slices(&p.position, &p.orientation).unwrap();
    let g = deft::classical::PoseGoal::new(target, 0.0, 0.0, free_yaw).unwrap();
    g.errors(&robot.tcp(&q))
}

pub(crate) fn violations(s: &tonic::Status) -> Vec<(String, String)> {
    s.get_details_bad_request()
        .map(|b| {
            b.field_violations
                .into_iter()
                .map(|v| (v.field, v.description))
                .collect()
        })
        .unwrap_or_default()
}

#[tokio::test]
async fn pose_goals_are_reached_within_a_millimetre_and_refusals_say_why() {
    let robot = robot();
    let (loader, _) = ort_loader(robot.clone(), 16, 32);
    let server = start(config(), robot.clone(), loader).await;
    wait_serving(&server).await;
    let mut c = planner(&server).await;

    // Healthy arm, full pose; J4 locked at the start's −2.2 with free yaw.
    let mut locked_goal = GOAL;
    locked_goal[3] = START[3];
    let cases = [
        (GOAL, false, None, pb::Task::Unconstrained),
        (
            locked_goal,
            true,
            locked_j4(START[3]),
            pb::Task::Unconstrained,
        ),
    ];
    for (q, free_yaw, failure, task) in cases {
        let target = pose_of(&robot, &q);
        let r = c
            .plan(pose_request(
                pose_goal(target.clone(), free_yaw),
                task,
                failure.clone(),
            ))
            .await
            .unwrap()
            .into_inner();
        assert_eq!(r.status, pb::PlanStatus::Found as i32, "{}", r.message);
        assert_eq!(r.goal.len(), 7);
        let (dp, da) = errors(&robot, &r.goal, &target, free_yaw);
        assert!(
            dp <= 1e-3 && da <= 0.01,
            "goal misses the pose: {dp} m, {da} rad"
        );
        let last = r.trajectory.unwrap().points.pop().unwrap();
        let (dp, da) = errors(&robot, &last.positions, &target, free_yaw);
        assert!(dp <= 1e-3 + 1e-4 && da <= 0.01 + 1e-3, "{dp} m, {da} rad");
        let s = r.pose_goal_solution.expect("the chosen solution");
        assert!(s.solutions >= 1 && s.seeds >= s.solutions && s.velocity_limited_time > 0.0);
        if failure.is_some() {
            assert_eq!(r.goal[3], START[3], "the locked joint stays");
        }
    }
    // A joint goal answers its own goal.
    let r = c
        .plan(plan_request(pb::Task::Unconstrained, 2, 7))
        .await
        .unwrap()
        .into_inner();
    assert_eq!(r.goal, GOAL.to_vec());
    assert!(r.pose_goal_solution.is_none());

    // Refusals: INVALID_ARGUMENT naming the field, the pose and the reason.
    let refuse = |r: pb::PlanRequest| {
        let mut c = c.clone();
        async move {
            let e = c.plan(r).await.unwrap_err();
            assert_eq!(e.code(), tonic::Code::InvalidArgument, "{e:?}");
            violations(&e)
        }
    };
    let mut both = pose_request(
        pose_goal(pose_of(&robot, &GOAL), false),
        pb::Task::Unconstrained,
        None,
    );
    both.problem.as_mut().unwrap().goal = GOAL.to_vec();
    let v = refuse(both).await;
    assert_eq!(
        v.iter().map(|x| x.0.as_str()).collect::<Vec<_>>(),
        ["problem.goal", "problem.pose_goal"]
    );
    let mut neither = plan_request(pb::Task::Unconstrained, 2, 7);
    neither.problem.as_mut().unwrap().goal.clear();
    assert_eq!(refuse(neither).await[0].0, "problem.goal");
    let far = pb::Pose {
        position: vec![2.0, 0.0, 0.5],
        orientation: vec![1.0, 0.0, 0.0, 0.0],
    };
    let below = pb::Pose {
        position: vec![0.5, 0.0, -0.05],
        orientation: vec![1.0, 0.0, 0.0, 0.0],
    };
    let mut bent = locked_goal;
    bent[3] = -1.0;
    for (pose, free_yaw, failure, reason) in [
        (far, false, None, "out of reach"),
        (below, true, None, "in collision"),
        (
            pose_of(&robot, &bent),
            false,
            locked_j4(START[3]),
            "outside ξ",
        ),
    ] {
        let v = refuse(pose_request(
            pose_goal(pose.clone(), free_yaw),
            pb::Task::Unconstrained,
            failure,
        ))
        .await;
        assert_eq!(v[0].0, "problem.pose_goal", "{v:?}");
        let named = format!(
            "pose position ({:.4}, {:.4}, {:.4})",
            pose.position[0], pose.position[1], pose.position[2]
        );
        assert!(v[0].1.contains(reason) && v[0].1.contains(&named), "{v:?}");
    }
    // Constrained: the goal must keep the start's height.
    let mut high = pose_of(&robot, &START);
    high.position[0] += 0.1;
    high.position[2] += 0.05;
    let v = refuse(pose_request(
        pose_goal(high, false),
        pb::Task::Constrained,
        None,
    ))
    .await;
    assert_eq!(v[0].0, "problem.pose_goal.pose.position");
    assert!(
        v[0].1.contains("by 0.0500 m") && v[0].1.contains("0.01 m"),
        "{v:?}"
    );
    // Validate takes joint goals only.
    let mut p = problem(pb::Task::Unconstrained);
    p.goal.clear();
    p.pose_goal = Some(pose_goal(pose_of(&robot, &GOAL), false));
    let e = c
        .validate(validate_request(p, line(20, 8.0)))
        .await
        .unwrap_err();
    assert_eq!(violated_fields(&e), ["problem.pose_goal"]);
    server.begin_shutdown();
}

fn segment(
    goal: Vec<f64>,
    pose: Option<pb::PoseGoal>,
    task: pb::Task,
    hold: f64,
) -> pb::SequenceSegment {
    pb::SequenceSegment {
        goal,
        pose_goal: pose,
        task: task as i32,
        max_duration: Some(8.0),
        hold_seconds: hold,
        attached: vec![],
    }
}

#[tokio::test]
async fn sequences_are_joined_at_rest_and_a_failing_middle_segment_keeps_the_ones_before() {
    let robot = robot();
    let (loader, _) = ort_loader(robot.clone(), 16, 32);
    let server = start(config(), robot.clone(), loader).await;
    wait_serving(&server).await;
    let mut c = planner(&server).await;
    // Reach GOAL, slide the TCP 10 cm along x at its height (constrained pose goal), go back to START.
    let mut slide = pose_of(&robot, &GOAL);
    slide.position[0] -= 0.1;
    let request = |segments| pb::PlanSequenceRequest {
        start: START.to_vec(),
        failure: None,
        segments,
        options: Some(pb::PlanOptions {
            samples: Some(2),
            seed: Some(11),
            ..Default::default()
        }),
        scene: None,
        scene_id: String::new(),
    };
    let good = vec![
        segment(GOAL.to_vec(), None, pb::Task::Unconstrained, 0.5),
        segment(
            vec![],
            Some(pose_goal(slide.clone(), false)),
            pb::Task::Constrained,
            0.0,
        ),
        segment(START.to_vec(), None, pb::Task::Unconstrained, 0.0),
    ];
    let r = c
        .plan_sequence(request(good.clone()))
        .await
        .unwrap()
        .into_inner();
    assert_eq!(r.status, pb::PlanStatus::Found as i32, "{}", r.message);
    assert_eq!(r.failed_segment, None);
    assert_eq!(r.seed, 11);
    assert!(r.report.as_ref().unwrap().passed);
    let t = r.trajectory.clone().unwrap();
    assert_eq!(r.segments.len(), 3);
    let s = &r.segments;
    assert_eq!(s[0].first_point, 0);
    assert_eq!(s[1].first_point, s[0].last_point + 1, "one hold point");
    assert!((s[1].start_time - s[0].end_time - 0.5).abs() < 1e-9);
    assert_eq!(s[2].first_point, s[1].last_point);
    assert_eq!(s[2].last_point as usize, t.points.len() - 1);
    for (k, seg) in s.iter().enumerate() {
        assert_eq!(seg.status, pb::PlanStatus::Found as i32);
        assert!(seg.report.as_ref().unwrap().passed, "segment {k}");
        assert!(!seg.planner.is_empty() && !seg.attempts.is_empty());
        let end = &t.points[seg.last_point as usize];
        assert_eq!(end.positions, seg.goal);
        assert!(end.velocities.iter().all(|v| v.abs() < 0.05), "at rest");
        assert!((end.time_from_start - seg.end_time).abs() < 1e-9);
    }
    let plane = s[1]
        .report
        .as_ref()
        .unwrap()
        .checks
        .iter()
        .any(|k| k.name == "plane");
    assert!(plane, "the slide was validated as a constrained motion");
    let (dp, da) = errors(&robot, &s[1].goal, &slide, false);
    assert!(dp <= 1e-3 && da <= 0.01);

    // Validate accepts the sequence back with its segments.
    let spans = |tasks: [pb::Task; 3]| -> Vec<pb::ValidateSegment> {
        s.iter()
            .zip(tasks)
            .map(|(seg, task)| pb::ValidateSegment {
                first_point: seg.first_point,
                last_point: seg.last_point,
                task: task as i32,
                max_duration: None,
                attached: vec![],
            })
            .collect()
    };
    let mut whole = problem(pb::Task::Unconstrained);
    whole.goal = START.to_vec();
    whole.max_duration = Some(60.0);
    let v = c
        .validate(pb::ValidateRequest {
            segments: spans([
                pb::Task::Unconstrained,
                pb::Task::Constrained,
                pb::Task::Unconstrained,
            ]),
            ..validate_request(whole.clone(), t.clone())
        })
        .await
        .unwrap()
        .into_inner();
    assert!(v.report.unwrap().passed);
    assert_eq!(v.segment_reports.len(), 3);
    assert!(v.segment_reports.iter().all(|r| r.passed));
    // The first motion is no straight constrained line: called constrained, its report says so.
    let v = c
        .validate(pb::ValidateRequest {
            segments: spans([
                pb::Task::Constrained,
                pb::Task::Constrained,
                pb::Task::Unconstrained,
            ]),
            ..validate_request(whole.clone(), t.clone())
        })
        .await
        .unwrap()
        .into_inner();
    assert!(!v.segment_reports[0].passed && v.segment_reports[1].passed);
    let mut bad_span = spans([pb::Task::Unconstrained; 3]);
    bad_span[1].last_point = 100_000;
    let e = c
        .validate(pb::ValidateRequest {
            segments: bad_span,
            ..validate_request(whole, t)
        })
        .await
        .unwrap_err();
    assert_eq!(violated_fields(&e), ["segments[1].last_point"]);

    // A failing middle segment: out of reach. The answer keeps segment 0 and says why.
    let mut failing = good.clone();
    failing[1].pose_goal = Some(pose_goal(
        pb::Pose {
            position: vec![2.0, 0.0, 0.5],
            orientation: vec![1.0, 0.0, 0.0, 0.0],
        },
        false,
    ));
    failing[1].task = pb::Task::Unconstrained as i32;
    let r = c
        .plan_sequence(request(failing))
        .await
        .unwrap()
        .into_inner();
    assert_eq!(r.status, pb::PlanStatus::NoValidTrajectory as i32);
    assert_eq!(r.failed_segment, Some(1));
    assert_eq!(r.segments.len(), 2);
    assert_eq!(r.segments[0].status, pb::PlanStatus::Found as i32);
    assert_eq!(
        r.segments[1].status,
        pb::PlanStatus::NoValidTrajectory as i32
    );
    assert!(
        r.message.starts_with("segments[1].pose_goal: ") && r.message.contains("out of reach"),
        "{}",
        r.message
    );
    assert_eq!(r.segments[1].message, r.message);
    let t = r.trajectory.unwrap();
    assert_eq!(
        t.points.last().unwrap().positions,
        GOAL.to_vec(),
        "segment 0 and its hold"
    );
    assert!(r.report.unwrap().passed);

    // Malformed input is INVALID_ARGUMENT naming the segment's field.
    let mut malformed = good;
    malformed[1].task = pb::Task::Unspecified as i32;
    malformed[2].hold_seconds = -1.0;
    let e = c.plan_sequence(request(malformed)).await.unwrap_err();
    assert_eq!(e.code(), tonic::Code::InvalidArgument);
    assert_eq!(
        violated_fields(&e),
        ["segments[1].task", "segments[2].hold_seconds"]
    );
    let e = c.plan_sequence(request(vec![])).await.unwrap_err();
    assert_eq!(violated_fields(&e), ["segments"]);
    server.begin_shutdown();
}
