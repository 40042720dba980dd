//! PlanSequence in a scene over real gRPC against an in-process server with the tiny
//! fixture model: a ball where the straight joint-space motion would put the hand, a sequence that
//! plans around it (every point of the answer checked against the scene here, the part attached in
//! the second segment checked too), and a pose goal inside the ball refused naming it (PlanSequence
//! and Plan).

use super::goals::{pose_goal, pose_of, violations};
use crate::common::*;
use deft::robot::CollisionWorld;
use deft::service::pb;
use std::sync::Arc;

/// A ball of radius 5 cm at the TCP of the joint-space midpoint of START → GOAL (both stay free).
fn ball(robot: &deft::Robot) -> pb::Scene {
    let mid = deft::robot::lerp(&START, &GOAL, 0.5);
    let c = robot.tcp(&mid).translation.vector;
    pb::Scene {
        objects: vec![pb::CollisionObject {
            id: "ball".into(),
            pose: Some(pb::Pose {
                position: vec![c.x, c.y, c.z],
                orientation: vec![0.0, 0.0, 0.0, 1.0],
            }),
            shape: Some(pb::collision_object::Shape::Sphere(pb::Sphere {
                radius: 0.05,
            })),
        }],
        padding: 0.0,
    }
}

fn part() -> pb::AttachedObject {
    pb::AttachedObject {
        id: "part".into(),
        pose_in_tcp: Some(pb::Pose {
            position: vec![0.0, 0.0, 0.0],
            orientation: vec![0.0, 0.0, 0.0, 1.0],
        }),
        shape: Some(pb::attached_object::Shape::Box(pb::Box {
            size: vec![0.04, 0.04, 0.04],
        })),
    }
}

fn segment(
    goal: Vec<f64>,
    pose: Option<pb::PoseGoal>,
    attached: Vec<pb::AttachedObject>,
) -> pb::SequenceSegment {
    pb::SequenceSegment {
        goal,
        pose_goal: pose,
        task: pb::Task::Unconstrained as i32,
        max_duration: Some(8.0),
        hold_seconds: 0.2,
        attached,
    }
}

#[tokio::test]
async fn a_sequence_in_a_scene_plans_around_an_object_and_refuses_a_pose_inside_it() {
    let robot = robot();
    let (loader, _) = ort_loader(robot.clone(), 16, 32);
    let server = start(config(), robot.clone(), loader).await;
    wait_serving(&server).await;
    let mut c = planner(&server).await;
    let scene_msg = ball(&robot);
    let scene = deft::service::convert_scene::scene("scene", &scene_msg).unwrap();
    let scene = Arc::new(scene);
    let bare = CollisionWorld::with_scene(&robot, Some(scene.clone()), vec![]);
    let held = deft::scene::Attached::new_all(vec![deft::scene::AttachedObject {
        id: "part".into(),
        pose_in_tcp: deft::pose::Pose::new([0.0; 3], [0.0, 0.0, 0.0, 1.0]).unwrap(),
        shape: deft::scene::Shape::Box { size: [0.04; 3] },
    }])
    .unwrap();
    let holding = CollisionWorld::with_scene(&robot, Some(scene.clone()), held);
    assert!(bare.is_free(&START) && bare.is_free(&GOAL));
    assert!(
        !bare.segment_is_free(&START, &GOAL, 0.01),
        "the straight motion would hit the ball"
    );
    let request = |segments, scene: Option<pb::Scene>| pb::PlanSequenceRequest {
        start: START.to_vec(),
        failure: None,
        segments,
        options: Some(pb::PlanOptions {
            samples: Some(2),
            seed: Some(5),
            ..Default::default()
        }),
        scene,
        scene_id: String::new(),
    };
    // To GOAL's TCP pose (a pose goal solved among the scene), then back to START holding the part.
    let target = pose_of(&robot, &GOAL);
    let segments = vec![
        segment(vec![], Some(pose_goal(target.clone(), false)), vec![]),
        segment(START.to_vec(), None, vec![part()]),
    ];
    let r = c
        .plan_sequence(request(segments.clone(), Some(scene_msg.clone())))
        .await
        .unwrap()
        .into_inner();
    assert_eq!(r.status, pb::PlanStatus::Found as i32, "{}", r.message);
    let t = r.trajectory.unwrap();
    let s = &r.segments;
    assert_eq!(s.len(), 2);
    for (i, p) in t.points.iter().enumerate() {
        let q: deft::Joints = p.positions.as_slice().try_into().unwrap();
        let world = if i > s[0].last_point as usize {
            &holding
        } else {
            &bare
        };
        assert!(world.is_free(&q), "point {i} collides with the scene");
    }
    let reached = robot.tcp(&s[0].goal.as_slice().try_into().unwrap());
    let want = nalgebra::Vector3::from_column_slice(&target.position);
    assert!((reached.translation.vector - want).norm() < 1e-3);
    assert!(s.iter().all(|x| x.report.as_ref().unwrap().passed));

    // Validate takes the sequence back among the scene, segment 1 holding the part; holding a 40 cm
    // box instead, segment 1 fails (it reaches the arm and the ball) while the whole (no part) passes.
    let mut whole = problem(pb::Task::Unconstrained);
    whole.goal = START.to_vec();
    whole.max_duration = Some(60.0);
    whole.scene = Some(scene_msg.clone());
    let spans = |held: Vec<pb::AttachedObject>| -> Vec<pb::ValidateSegment> {
        s.iter()
            .enumerate()
            .map(|(k, seg)| pb::ValidateSegment {
                first_point: seg.first_point,
                last_point: seg.last_point,
                task: pb::Task::Unconstrained as i32,
                max_duration: None,
                attached: if k == 1 { held.clone() } else { vec![] },
            })
            .collect()
    };
    let validate = |segments| pb::ValidateRequest {
        segments,
        ..validate_request(whole.clone(), t.clone())
    };
    let v = c
        .validate(validate(spans(vec![part()])))
        .await
        .unwrap()
        .into_inner();
    assert!(v.report.unwrap().passed);
    assert!(v.segment_reports.iter().all(|r| r.passed));
    let mut big = part();
    big.shape = Some(pb::attached_object::Shape::Box(pb::Box {
        size: vec![0.4, 0.4, 0.4],
    }));
    let v = c
        .validate(validate(spans(vec![big])))
        .await
        .unwrap()
        .into_inner();
    assert!(v.report.unwrap().passed);
    assert!(v.segment_reports[0].passed && !v.segment_reports[1].passed);

    // A pose goal at the ball's centre (the TCP pose of the midpoint): every IK solution puts the
    // hand in it.
    let inside = pose_of(&robot, &deft::robot::lerp(&START, &GOAL, 0.5));
    let bad = vec![
        segments[1].clone(),
        segment(vec![], Some(pose_goal(inside.clone(), false)), vec![]),
    ];
    let r = c
        .plan_sequence(request(bad, Some(scene_msg.clone())))
        .await
        .unwrap()
        .into_inner();
    assert_eq!(r.status, pb::PlanStatus::NoValidTrajectory as i32);
    assert_eq!(r.failed_segment, Some(1));
    assert!(
        r.message.starts_with("segments[1].pose_goal: ")
            && r.message.contains("in collision with the scene")
            && r.message.contains("object `ball`"),
        "{}",
        r.message
    );
    // The same pose without the scene is reachable: the refusal is the scene's.
    let free = vec![segment(
        vec![],
        Some(pose_goal(inside.clone(), false)),
        vec![],
    )];
    let r = c
        .plan_sequence(request(free, None))
        .await
        .unwrap()
        .into_inner();
    assert_ne!(r.segments[0].goal, Vec::<f64>::new(), "{}", r.message);

    // Plan with the same pose goal and the scene: INVALID_ARGUMENT naming the ball.
    let mut plan = plan_request(pb::Task::Unconstrained, 2, 7);
    let p = plan.problem.as_mut().unwrap();
    p.goal.clear();
    p.pose_goal = Some(pose_goal(inside, false));
    p.scene = Some(scene_msg);
    let e = c.plan(plan).await.unwrap_err();
    assert_eq!(e.code(), tonic::Code::InvalidArgument);
    let v = violations(&e);
    assert_eq!(v.len(), 1, "{v:?}");
    assert_eq!(v[0].0, "problem.pose_goal");
    assert!(v[0].1.contains("object `ball`"), "{v:?}");
    server.begin_shutdown();
}
