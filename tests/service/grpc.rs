//! The gRPC service against a real in-process server on 127.0.0.1:0 with the tiny fixture model (real
//! ONNX Runtime), over real gRPC with the generated tonic client: health transitions, reflection,
//! Plan/Validate/GetModelInfo, and a table of malformed requests.

use crate::common::*;
use deft::service::pb;
use std::time::Duration;
use tonic::Code;
use tonic_health::pb::health_check_response::ServingStatus;
use tonic_health::pb::health_client::HealthClient;
use tonic_health::pb::{HealthCheckRequest, HealthCheckResponse};

async fn check(h: &mut HealthClient<tonic::transport::Channel>, service: &str) -> ServingStatus {
    let r = h
        .check(HealthCheckRequest {
            service: service.into(),
        })
        .await
        .unwrap()
        .into_inner();
    ServingStatus::try_from(r.status).unwrap()
}

async fn next_status(s: &mut tonic::Streaming<HealthCheckResponse>) -> ServingStatus {
    let m = tokio::time::timeout(Duration::from_secs(10), s.message())
        .await
        .expect("no health update within 10 s")
        .unwrap()
        .expect("watch stream ended");
    ServingStatus::try_from(m.status).unwrap()
}

#[tokio::test]
async fn health_is_not_serving_until_warmed_up_and_again_while_draining() {
    let robot = robot();
    let (inner, engine) = ort_loader(robot.clone(), 8, 16);
    let (release, gate) = std::sync::mpsc::channel::<()>();
    let loader: deft::service::Loader = Box::new(move || {
        gate.recv()
            .map_err(|e| deft::service::LoadError::Other(Box::new(e)))?;
        inner()
    });
    let server = start(config(), robot, loader).await;
    let ch = channel(&server).await;
    let mut health = HealthClient::new(ch.clone());
    assert_eq!(check(&mut health, "").await, ServingStatus::NotServing);
    assert_eq!(
        check(&mut health, "deft.v1.Planner").await,
        ServingStatus::NotServing
    );
    let mut watch = health
        .watch(HealthCheckRequest {
            service: "deft.v1.Planner".into(),
        })
        .await
        .unwrap()
        .into_inner();
    assert_eq!(next_status(&mut watch).await, ServingStatus::NotServing);
    // Planner calls are refused while starting.
    let mut planner = pb::planner_client::PlannerClient::new(ch.clone());
    let e = planner
        .plan(plan_request(pb::Task::Unconstrained, 1, 1))
        .await
        .unwrap_err();
    assert_eq!(e.code(), Code::Unavailable, "{e:?}");
    assert!(
        engine.lock().unwrap().is_none(),
        "the model loaded before the gate opened"
    );

    release.send(()).unwrap();
    assert_eq!(next_status(&mut watch).await, ServingStatus::Serving);
    // SERVING only after the warm-up: the engine has run at least one batch by then.
    let batches = engine
        .lock()
        .unwrap()
        .as_ref()
        .unwrap()
        .stats()
        .batches
        .load(std::sync::atomic::Ordering::SeqCst);
    assert!(batches >= 1, "SERVING before any engine call");
    assert_eq!(check(&mut health, "").await, ServingStatus::Serving);
    assert!(
        planner
            .plan(plan_request(pb::Task::Unconstrained, 1, 1))
            .await
            .is_ok()
    );

    server.begin_shutdown();
    assert_eq!(next_status(&mut watch).await, ServingStatus::NotServing);
    drop(watch); // a watcher keeps its stream open; it leaves once told
    drop(planner);
    drop(health);
    drop(ch);
    tokio::time::timeout(Duration::from_secs(10), server.wait())
        .await
        .expect("server did not stop")
        .unwrap();
}

#[tokio::test]
async fn a_model_that_cannot_load_stops_the_server_with_the_reason() {
    let robot = robot();
    let loader: deft::service::Loader = Box::new(|| Err("no such model".into()));
    let server = start(config(), robot, loader).await;
    let r = tokio::time::timeout(Duration::from_secs(10), server.wait())
        .await
        .unwrap();
    let e = r.unwrap_err().to_string();
    assert!(e.contains("no such model"), "{e}");
}

#[tokio::test]
async fn reflection_lists_the_services_in_v1_and_v1alpha() {
    let robot = robot();
    let (loader, _) = ort_loader(robot.clone(), 8, 16);
    let server = start(config(), robot, loader).await;
    let ch = channel(&server).await;
    let expected = ["deft.v1.Planner", "grpc.health.v1.Health"];

    {
        use tonic_reflection::pb::v1::server_reflection_client::ServerReflectionClient;
        use tonic_reflection::pb::v1::server_reflection_request::MessageRequest;
        use tonic_reflection::pb::v1::server_reflection_response::MessageResponse;
        use tonic_reflection::pb::v1::{ServerReflectionRequest, ServerReflectionResponse};
        let mut c = ServerReflectionClient::new(ch.clone());
        let ask = |m: MessageRequest| ServerReflectionRequest {
            host: String::new(),
            message_request: Some(m),
        };
        let reqs = vec![
            ask(MessageRequest::ListServices(String::new())),
            ask(MessageRequest::FileContainingSymbol(
                "deft.v1.Planner".into(),
            )),
        ];
        let mut s = c
            .server_reflection_info(tokio_stream_iter(reqs))
            .await
            .unwrap()
            .into_inner();
        let r: ServerReflectionResponse = s.message().await.unwrap().unwrap();
        let Some(MessageResponse::ListServicesResponse(l)) = r.message_response else {
            panic!("{r:?}")
        };
        let names: Vec<_> = l.service.iter().map(|s| s.name.as_str()).collect();
        for e in expected {
            assert!(names.contains(&e), "v1 lists {names:?}");
        }
        let r = s.message().await.unwrap().unwrap();
        let Some(MessageResponse::FileDescriptorResponse(f)) = r.message_response else {
            panic!("{r:?}")
        };
        assert!(!f.file_descriptor_proto.is_empty());
    }
    {
        use tonic_reflection::pb::v1alpha::ServerReflectionRequest;
        use tonic_reflection::pb::v1alpha::server_reflection_client::ServerReflectionClient;
        use tonic_reflection::pb::v1alpha::server_reflection_request::MessageRequest;
        use tonic_reflection::pb::v1alpha::server_reflection_response::MessageResponse;
        let mut c = ServerReflectionClient::new(ch.clone());
        let reqs = vec![ServerReflectionRequest {
            host: String::new(),
            message_request: Some(MessageRequest::ListServices(String::new())),
        }];
        let mut s = c
            .server_reflection_info(tokio_stream_iter(reqs))
            .await
            .unwrap()
            .into_inner();
        let r = s.message().await.unwrap().unwrap();
        let Some(MessageResponse::ListServicesResponse(l)) = r.message_response else {
            panic!("{r:?}")
        };
        let names: Vec<_> = l.service.iter().map(|s| s.name.as_str()).collect();
        for e in expected {
            assert!(names.contains(&e), "v1alpha lists {names:?}");
        }
    }
}

/// A finite request stream for the client-streaming reflection call.
fn tokio_stream_iter<T: Send + 'static>(
    items: Vec<T>,
) -> impl tonic::codegen::tokio_stream::Stream<Item = T> + Send + 'static {
    tonic::codegen::tokio_stream::iter(items)
}

#[tokio::test]
async fn plan_happy_paths_for_both_tasks() {
    let robot = robot();
    let (loader, _) = ort_loader(robot.clone(), 16, 32);
    let server = start(config(), robot.clone(), loader).await;
    wait_serving(&server).await;
    let mut c = planner(&server).await;
    for task in [pb::Task::Unconstrained, pb::Task::Constrained] {
        let resp = c.plan(deft_first(plan_request(task, 3, 42))).await.unwrap();
        let id = resp
            .metadata()
            .get("x-request-id")
            .expect("x-request-id header")
            .to_str()
            .unwrap()
            .to_string();
        let r = resp.into_inner();
        assert_eq!(r.request_id, id);
        // The tiny fixture model is no planner: its samples may or may not be valid. The status must
        // agree with the report the validator wrote on the returned trajectory.
        let report = r.report.clone().expect("a validation report");
        let found = r.status == pb::PlanStatus::Found as i32;
        assert!(
            found || r.status == pb::PlanStatus::NoValidTrajectory as i32,
            "{task:?}"
        );
        assert_eq!(found, report.passed, "{report:#?}");
        assert_eq!(found, r.valid_samples > 0);
        assert!(
            report_check(&report, "endpoints").passed,
            "inpainting keeps the endpoints"
        );
        let geometry = report.checks.iter().any(|k| k.name == "plane");
        assert_eq!(geometry, task == pb::Task::Constrained);
        assert_eq!(r.planner, "deft");
        assert_eq!(r.samples_tried, 3);
        assert_eq!(r.seed, 42);
        assert_eq!(r.strategy, "deft_first");
        assert_eq!(r.attempts[0].planner, "deft");
        assert_eq!(r.attempts[0].samples, 3);
        assert_eq!(r.attempts[0].valid, found);
        let t = r.trajectory.expect("a trajectory");
        assert_eq!(t.joint_names, robot.joint_names);
        assert!(t.points.len() >= 16, "at least the fixture model's horizon");
        let (first, last) = (&t.points[0], t.points.last().unwrap());
        for j in 0..7 {
            assert!((first.positions[j] - START[j]).abs() < 1e-4);
            assert!((last.positions[j] - GOAL[j]).abs() < 1e-4);
        }
        assert_eq!(first.time_from_start, 0.0);
        assert!(
            t.points
                .iter()
                .all(|p| p.velocities.len() == 7 && p.accelerations.len() == 7)
        );
        // The Validate RPC agrees with the report that came with the plan.
        let again = c
            .validate(validate_request(problem(task), t.clone()))
            .await
            .unwrap()
            .into_inner()
            .report
            .unwrap();
        assert_eq!(again.passed, report.passed);
        let tm = r.timings.unwrap();
        assert!(tm.total_seconds > 0.0 && tm.inference_seconds > 0.0);
        assert!(tm.total_seconds >= tm.inference_seconds);
        assert!(tm.postprocess_seconds > 0.0);
    }
    // Same seed, same trajectory; the server draws (and returns) a seed when none is given.
    let a = c
        .plan(plan_request(pb::Task::Unconstrained, 2, 7))
        .await
        .unwrap()
        .into_inner();
    let b = c
        .plan(plan_request(pb::Task::Unconstrained, 2, 7))
        .await
        .unwrap()
        .into_inner();
    assert_eq!(a.trajectory, b.trajectory);
    let mut req = plan_request(pb::Task::Unconstrained, 2, 0);
    req.options.as_mut().unwrap().seed = None;
    let d = c.plan(req.clone()).await.unwrap().into_inner();
    req.options.as_mut().unwrap().seed = Some(d.seed);
    let e = c.plan(req).await.unwrap().into_inner();
    assert_eq!(
        d.trajectory, e.trajectory,
        "the returned seed reproduces the plan"
    );
    // Defaults: no options at all (the cascade; RRT-Connect answers this free pair), and only the
    // strategy set: DEFT's default samples.
    let r = c
        .plan(pb::PlanRequest {
            problem: Some(problem(pb::Task::Unconstrained)),
            options: None,
        })
        .await
        .unwrap()
        .into_inner();
    assert_eq!((r.strategy.as_str(), r.samples_tried), ("cascade", 0));
    let r = c
        .plan(deft_first(pb::PlanRequest {
            problem: Some(problem(pb::Task::Unconstrained)),
            options: None,
        }))
        .await
        .unwrap()
        .into_inner();
    assert_eq!(
        r.samples_tried as usize,
        deft::service::convert::DEFAULT_SAMPLES
    );
    // A failed joint: locked joint 3 (start = goal there), per-joint encoding.
    let mut p = problem(pb::Task::Unconstrained);
    p.goal[3] = p.start[3];
    p.failure = Some(pb::Failure {
        spec: Some(pb::failure::Spec::Joints(pb::JointFailures {
            failures: vec![pb::JointFailure {
                joint: 3,
                kind: Some(pb::joint_failure::Kind::LockedAngle(START[3])),
            }],
        })),
    });
    let r = c
        .plan(pb::PlanRequest {
            problem: Some(p),
            options: None,
        })
        .await
        .unwrap()
        .into_inner();
    let t = r.trajectory.unwrap();
    assert!(
        t.points
            .iter()
            .all(|q| (q.positions[3] - START[3]).abs() < 1e-4),
        "locked joint moved"
    );
}

#[tokio::test]
async fn validate_happy_paths_for_both_tasks() {
    let robot = robot();
    let (loader, _) = ort_loader(robot.clone(), 8, 16);
    let server = start(config(), robot, loader).await;
    wait_serving(&server).await;
    let mut c = planner(&server).await;
    let validate =
        |task: pb::Task, t: pb::JointTrajectory, tol: Option<pb::Tolerances>| pb::ValidateRequest {
            tolerances: tol,
            ..validate_request(problem(task), t)
        };
    // A slow minimum-jerk line between two free configurations: valid unconstrained.
    let r = c
        .validate(validate(pb::Task::Unconstrained, line(50, 8.0), None))
        .await
        .unwrap();
    assert!(r.metadata().get("x-request-id").is_some());
    let r = r.into_inner().report.unwrap();
    assert!(r.passed, "{r:#?}");
    assert_eq!(r.waypoints, 50);
    assert!((r.duration - 8.0).abs() < 1e-9);
    assert!(r.configurations_checked >= 50);
    // The report names the environment model and the padding (the server's default, 0).
    assert_eq!(r.environment_model, "panda-covering-v2");
    assert_eq!(r.surface_model, "panda-surface-v2");
    assert_eq!(r.robot_padding, 0.0);
    let floor = report_check(&r, "floor").worst;
    let mut padded = validate(pb::Task::Unconstrained, line(50, 8.0), None);
    padded.robot_padding = Some(0.05);
    let p = c
        .validate(padded.clone())
        .await
        .unwrap()
        .into_inner()
        .report
        .unwrap();
    assert_eq!(p.robot_padding, 0.05);
    let padded_floor = report_check(&p, "floor").worst;
    assert!(
        (floor - padded_floor - 0.05).abs() < 1e-9,
        "{floor} {padded_floor}"
    );
    padded.robot_padding = Some(0.5);
    let e = c.validate(padded).await.unwrap_err();
    assert_eq!(e.code(), tonic::Code::InvalidArgument);
    assert!(e.message().contains("robot_padding"), "{}", e.message());
    for name in [
        "endpoints",
        "positions",
        "velocities",
        "accelerations",
        "self_collision",
        "self_surface",
        "floor",
        "duration",
    ] {
        let k = report_check(&r, name);
        assert!(k.passed, "{k:?}");
        assert_ne!(k.comparison, pb::Comparison::Unspecified as i32);
    }
    assert!(
        r.checks
            .iter()
            .all(|k| !["plane", "line", "orientation"].contains(&k.name.as_str()))
    );
    let tol = r.tolerances.unwrap();
    assert_eq!(
        tol.endpoint_position,
        Some(1e-3),
        "the defaults are reported"
    );
    // The same path is not a constrained motion: the report says which geometry check fails.
    let r = c
        .validate(validate(pb::Task::Constrained, line(50, 8.0), None))
        .await
        .unwrap()
        .into_inner()
        .report
        .unwrap();
    assert!(!r.passed);
    let plane = report_check(&r, "plane");
    assert!(
        !plane.passed && plane.worst > plane.limit && plane.waypoint.is_some(),
        "{plane:?}"
    );
    assert_eq!(plane.unit, "m");
    // Too fast for the joints: accelerations fail, with the joint named.
    let r = c
        .validate(validate(pb::Task::Unconstrained, line(50, 0.3), None))
        .await
        .unwrap()
        .into_inner()
        .report
        .unwrap();
    assert!(!r.passed);
    let acc = report_check(&r, "accelerations");
    assert!(
        !acc.passed && acc.joint.is_some() && !acc.joint_name.is_empty(),
        "{acc:?}"
    );
    // A tolerance override is used and reported; a bad one is refused naming it.
    let loose = pb::Tolerances {
        duration: Some(5.0),
        ..Default::default()
    };
    let r = c
        .validate(validate(
            pb::Task::Unconstrained,
            line(50, 8.0),
            Some(loose),
        ))
        .await
        .unwrap()
        .into_inner()
        .report
        .unwrap();
    assert_eq!(r.tolerances.unwrap().duration, Some(5.0));
    let bad = pb::Tolerances {
        interpolation_resolution: Some(0.0),
        ..Default::default()
    };
    let e = c
        .validate(validate(pb::Task::Unconstrained, line(50, 8.0), Some(bad)))
        .await
        .unwrap_err();
    assert_eq!(e.code(), Code::InvalidArgument);
    assert_eq!(violated_fields(&e), ["tolerances.interpolation_resolution"]);
}

#[tokio::test]
async fn model_info_serves_the_card() {
    let robot = robot();
    let (loader, _) = ort_loader(robot.clone(), 8, 16);
    let server = start(config(), robot.clone(), loader).await;
    wait_serving(&server).await;
    let mut c = planner(&server).await;
    let m = c
        .get_model_info(pb::GetModelInfoRequest {})
        .await
        .unwrap()
        .into_inner();
    assert_eq!(m.name, "tiny-denoiser");
    assert_eq!(m.joint_names, robot.joint_names);
    assert_eq!(m.horizon, 16);
    assert_eq!(m.steps, 5, "the card's default steps");
    assert_eq!(m.train_steps, 100);
    assert_eq!(m.task_order, ["unconstrained", "constrained"]);
    assert_eq!(m.max_batch, 8);
    assert_eq!(m.onnx_sha256.len(), 64);
    let card: serde_json::Value = serde_json::from_str(&m.card_json).unwrap();
    assert_eq!(card["name"], "tiny-denoiser");
    assert!(card["provenance"].is_object());
}

/// A request that must be refused, and the field the refusal must name.
enum Bad {
    Plan(pb::PlanRequest),
    Validate(pb::ValidateRequest),
}

fn plan_with(f: impl FnOnce(&mut pb::PlanRequest)) -> Bad {
    let mut r = plan_request(pb::Task::Unconstrained, 2, 1);
    f(&mut r);
    Bad::Plan(r)
}

fn problem_with(f: impl FnOnce(&mut pb::Problem)) -> Bad {
    plan_with(|r| f(r.problem.as_mut().unwrap()))
}

fn xi_with(f: impl FnOnce(&mut Vec<f64>)) -> Bad {
    problem_with(|p| {
        let mut xi = nominal_xi();
        f(&mut xi);
        p.failure = Some(pb::Failure {
            spec: Some(pb::failure::Spec::Xi(pb::Xi { values: xi })),
        });
    })
}

fn joints_with(failures: Vec<pb::JointFailure>) -> Bad {
    problem_with(|p| {
        p.failure = Some(pb::Failure {
            spec: Some(pb::failure::Spec::Joints(pb::JointFailures { failures })),
        })
    })
}

fn jf(joint: u32, kind: Option<pb::joint_failure::Kind>) -> pb::JointFailure {
    pb::JointFailure { joint, kind }
}

fn range(min: f64, max: f64) -> pb::Range {
    pb::Range { min, max }
}

fn validate_with(f: impl FnOnce(&mut pb::JointTrajectory)) -> Bad {
    let mut t = line(20, 8.0);
    f(&mut t);
    Bad::Validate(validate_request(problem(pb::Task::Unconstrained), t))
}

#[tokio::test]
async fn malformed_requests_are_invalid_argument_naming_the_field() {
    use pb::joint_failure::Kind;
    let robot = robot();
    let (loader, engine) = ort_loader(robot.clone(), 8, 16);
    let server = start(config(), robot, loader).await;
    wait_serving(&server).await;
    let mut c = planner(&server).await;
    let table: Vec<(&str, Bad, &str)> = vec![
        (
            "NaN in start",
            problem_with(|p| p.start[2] = f64::NAN),
            "problem.start[2]",
        ),
        (
            "+inf in goal",
            problem_with(|p| p.goal[0] = f64::INFINITY),
            "problem.goal[0]",
        ),
        (
            "-inf in start",
            problem_with(|p| p.start[5] = f64::NEG_INFINITY),
            "problem.start[5]",
        ),
        (
            "start too short",
            problem_with(|p| {
                p.start.pop();
            }),
            "problem.start",
        ),
        (
            "goal too long",
            problem_with(|p| p.goal.push(0.0)),
            "problem.goal",
        ),
        (
            "empty start",
            problem_with(|p| p.start.clear()),
            "problem.start",
        ),
        (
            "xi too short",
            xi_with(|x| {
                x.pop();
            }),
            "problem.failure.xi.values",
        ),
        (
            "xi NaN",
            xi_with(|x| x[10] = f64::NAN),
            "problem.failure.xi.values[10]",
        ),
        (
            "xi q_min > q_max",
            xi_with(|x| {
                x[0] = 1.0;
                x[7] = 0.5;
            }),
            "problem.failure.xi.values[0]",
        ),
        (
            "xi 0 outside velocity range",
            xi_with(|x| {
                x[14 + 5] = 0.5;
                x[21 + 5] = 1.0;
            }),
            "problem.failure.xi.values[19]",
        ),
        (
            "xi outside nominal",
            xi_with(|x| x[3] = -3.5),
            "problem.failure.xi.values[3]",
        ),
        (
            "range min > max",
            joints_with(vec![jf(1, Some(Kind::PositionRange(range(0.5, -0.5))))]),
            "problem.failure.joints.failures[0].position_range.min",
        ),
        (
            "0 outside velocity range",
            joints_with(vec![jf(2, Some(Kind::VelocityRange(range(-1.0, -0.5))))]),
            "problem.failure.joints.failures[0].velocity_range.max",
        ),
        (
            "unknown joint",
            joints_with(vec![jf(7, Some(Kind::LockedAngle(0.0)))]),
            "problem.failure.joints.failures[0].joint",
        ),
        (
            "velocity scale > 1",
            joints_with(vec![jf(6, Some(Kind::VelocityScale(1.5)))]),
            "problem.failure.joints.failures[0].velocity_scale",
        ),
        (
            "failure kind unset",
            joints_with(vec![jf(4, Some(Kind::VelocityScale(0.5))), jf(1, None)]),
            "problem.failure.joints.failures[1].kind",
        ),
        (
            "locked angle NaN",
            joints_with(vec![jf(0, Some(Kind::LockedAngle(f64::NAN)))]),
            "problem.failure.joints.failures[0].locked_angle",
        ),
        (
            "range outside nominal",
            joints_with(vec![jf(3, Some(Kind::PositionRange(range(-3.5, -1.0))))]),
            "problem.failure.joints.failures[0].position_range.min",
        ),
        (
            "failure without spec",
            problem_with(|p| p.failure = Some(pb::Failure { spec: None })),
            "problem.failure",
        ),
        (
            "start outside xi",
            joints_with(vec![jf(0, Some(Kind::PositionRange(range(0.5, 1.0))))]),
            "problem.start[0]",
        ),
        (
            "start != goal on a locked joint",
            joints_with(vec![jf(3, Some(Kind::LockedAngle(START[3])))]),
            "problem.goal[3]",
        ),
        (
            "goal against a one-sided velocity range",
            joints_with(vec![jf(0, Some(Kind::VelocityRange(range(-1.0, 0.0))))]),
            "problem.goal[0]",
        ),
        (
            "TASK_UNSPECIFIED",
            problem_with(|p| p.task = 0),
            "problem.task",
        ),
        (
            "unknown task value",
            problem_with(|p| p.task = 7),
            "problem.task",
        ),
        (
            "unknown planner value",
            plan_with(|r| r.options.as_mut().unwrap().planner = 9),
            "options.planner",
        ),
        (
            "unknown strategy value",
            plan_with(|r| r.options.as_mut().unwrap().strategy = 9),
            "options.strategy",
        ),
        (
            "zero samples",
            plan_with(|r| r.options.as_mut().unwrap().samples = Some(0)),
            "options.samples",
        ),
        (
            "absurd samples",
            plan_with(|r| r.options.as_mut().unwrap().samples = Some(1_000_000)),
            "options.samples",
        ),
        (
            "zero steps",
            plan_with(|r| r.options.as_mut().unwrap().steps = Some(0)),
            "options.steps",
        ),
        (
            "absurd steps",
            plan_with(|r| r.options.as_mut().unwrap().steps = Some(1_000_000)),
            "options.steps",
        ),
        (
            "negative max_duration",
            problem_with(|p| p.max_duration = Some(-1.0)),
            "problem.max_duration",
        ),
        (
            "zero max_duration",
            problem_with(|p| p.max_duration = Some(0.0)),
            "problem.max_duration",
        ),
        (
            "NaN max_duration",
            problem_with(|p| p.max_duration = Some(f64::NAN)),
            "problem.max_duration",
        ),
        (
            "absurd max_duration",
            problem_with(|p| p.max_duration = Some(1e9)),
            "problem.max_duration",
        ),
        ("no problem", plan_with(|r| r.problem = None), "problem"),
        (
            "Validate: no trajectory",
            Bad::Validate(pb::ValidateRequest {
                trajectory: None,
                ..validate_request(problem(pb::Task::Unconstrained), line(5, 1.0))
            }),
            "trajectory",
        ),
        (
            "Validate: no problem",
            Bad::Validate(pb::ValidateRequest {
                problem: None,
                ..validate_request(problem(pb::Task::Unconstrained), line(5, 1.0))
            }),
            "problem",
        ),
        (
            "Validate: one point",
            validate_with(|t| t.points.truncate(1)),
            "trajectory.points",
        ),
        (
            "Validate: short positions",
            validate_with(|t| {
                t.points[1].positions.pop();
            }),
            "trajectory.points[1].positions",
        ),
        (
            "Validate: time not increasing",
            validate_with(|t| t.points[2].time_from_start = t.points[1].time_from_start),
            "trajectory.points[2].time_from_start",
        ),
        (
            "Validate: first time not 0",
            validate_with(|t| t.points[0].time_from_start = 0.1),
            "trajectory.points[0].time_from_start",
        ),
        (
            "Validate: NaN velocity",
            validate_with(|t| t.points[3].velocities[4] = f64::NAN),
            "trajectory.points[3].velocities[4]",
        ),
        (
            "Validate: infinite time",
            validate_with(|t| t.points[5].time_from_start = f64::INFINITY),
            "trajectory.points[5].time_from_start",
        ),
        (
            "Validate: velocities on some points only",
            validate_with(|t| t.points[1].velocities.clear()),
            "trajectory.points[1].velocities",
        ),
        (
            "Validate: wrong joint names",
            validate_with(|t| t.joint_names[0] = "elbow".into()),
            "trajectory.joint_names",
        ),
        (
            "Validate: oversized (too many points)",
            validate_with(|t| {
                let p = t.points[0].clone();
                t.points = (0..10_001)
                    .map(|i| pb::JointTrajectoryPoint {
                        time_from_start: i as f64 * 1e-3,
                        ..p.clone()
                    })
                    .collect();
            }),
            "trajectory.points",
        ),
        (
            "Validate: bad problem too",
            Bad::Validate(validate_request(
                pb::Problem {
                    task: 0,
                    ..problem(pb::Task::Unconstrained)
                },
                line(5, 1.0),
            )),
            "problem.task",
        ),
    ];
    assert!(table.len() >= 20);
    let batches_before = engine
        .lock()
        .unwrap()
        .as_ref()
        .unwrap()
        .stats()
        .batches
        .load(std::sync::atomic::Ordering::SeqCst);
    let mut failures = Vec::new();
    for (name, bad, field) in table {
        let result = match bad {
            Bad::Plan(r) => c.plan(r).await.map(|_| ()),
            Bad::Validate(r) => c.validate(r).await.map(|_| ()),
        };
        match result {
            Ok(()) => failures.push(format!("{name}: accepted")),
            Err(s) if s.code() != Code::InvalidArgument => {
                failures.push(format!("{name}: {:?} {}", s.code(), s.message()))
            }
            Err(s) => {
                let fields = violated_fields(&s);
                if !fields.iter().any(|f| f == field) {
                    failures.push(format!(
                        "{name}: violations {fields:?}, expected {field} ({})",
                        s.message()
                    ));
                }
            }
        }
    }
    assert!(failures.is_empty(), "{}", failures.join("\n"));
    let batches_after = engine
        .lock()
        .unwrap()
        .as_ref()
        .unwrap()
        .stats()
        .batches
        .load(std::sync::atomic::Ordering::SeqCst);
    assert_eq!(
        batches_before, batches_after,
        "a malformed request reached the engine"
    );
}

#[tokio::test]
async fn several_bad_fields_are_all_named() {
    let robot = robot();
    let (loader, _) = ort_loader(robot.clone(), 8, 16);
    let server = start(config(), robot, loader).await;
    wait_serving(&server).await;
    let mut c = planner(&server).await;
    let mut r = plan_request(pb::Task::Unspecified, 0, 1);
    r.problem.as_mut().unwrap().start[1] = f64::NAN;
    let s = c.plan(r).await.unwrap_err();
    assert_eq!(s.code(), Code::InvalidArgument);
    let f = violated_fields(&s);
    for want in ["problem.start[1]", "problem.task", "options.samples"] {
        assert!(f.iter().any(|x| x == want), "{f:?} lacks {want}");
    }
}

#[tokio::test]
async fn a_message_over_the_size_limit_is_refused_by_the_transport() {
    let robot = robot();
    let (loader, _) = ort_loader(robot.clone(), 8, 16);
    let mut cfg = config();
    cfg.max_message_bytes = 64 * 1024;
    let server = start(cfg, robot, loader).await;
    wait_serving(&server).await;
    let mut c = planner(&server).await;
    // ~190 KB: over the limit, refused before the handler runs (tonic answers OUT_OF_RANGE).
    let mut t = line(20, 8.0);
    let p = t.points[0].clone();
    t.points = (0..1000)
        .map(|i| pb::JointTrajectoryPoint {
            time_from_start: i as f64 * 1e-2,
            ..p.clone()
        })
        .collect();
    let s = c
        .validate(validate_request(problem(pb::Task::Unconstrained), t))
        .await
        .unwrap_err();
    assert_eq!(s.code(), Code::OutOfRange, "{s:?}");
    assert!(s.message().contains("too large"), "{}", s.message());
    // The server is unharmed.
    assert!(
        c.plan(plan_request(pb::Task::Unconstrained, 1, 1))
            .await
            .is_ok()
    );
}

#[tokio::test]
async fn classical_planners_and_fallback_answer_with_results() {
    let robot = robot();
    let (loader, _) = ort_loader(robot.clone(), 8, 16);
    let server = start(config(), robot, loader).await;
    wait_serving(&server).await;
    let mut c = planner(&server).await;
    let with = |task: pb::Task, planner: pb::PlannerChoice, fallback: bool| {
        let mut r = plan_request(task, 2, 3);
        let o = r.options.as_mut().unwrap();
        o.planner = planner as i32;
        o.fallback = Some(fallback);
        r
    };
    // RRT-Connect between two free configurations of the healthy robot: found and valid.
    let r = c
        .plan(with(
            pb::Task::Unconstrained,
            pb::PlannerChoice::PlannerRrtConnect,
            false,
        ))
        .await
        .unwrap()
        .into_inner();
    assert_eq!(r.planner, "rrt_connect");
    assert_eq!(r.status, pb::PlanStatus::Found as i32, "{}", r.message);
    assert!(r.report.unwrap().passed);
    assert!(r.timings.unwrap().fallback_seconds > 0.0);
    // The Cartesian planner on a pair that is not level at one height: a result either way, never an
    // RPC error, and the status agrees with the report.
    let r = c
        .plan(with(
            pb::Task::Constrained,
            pb::PlannerChoice::PlannerCartesian,
            false,
        ))
        .await
        .unwrap()
        .into_inner();
    assert_eq!(r.planner, "cartesian");
    if let Some(rep) = &r.report {
        assert_eq!(rep.passed, r.status == pb::PlanStatus::Found as i32);
    } else {
        assert_eq!(r.status, pb::PlanStatus::NoValidTrajectory as i32);
    }
    // DEFT with fallback: answered (the fallback runs only when no sample is valid).
    for task in [pb::Task::Unconstrained, pb::Task::Constrained] {
        let r = c
            .plan(deft_first(with(task, pb::PlannerChoice::PlannerAuto, true)))
            .await
            .unwrap_or_else(|e| panic!("{task:?}: {e:?}"))
            .into_inner();
        assert!(["deft", "rrt_connect", "cartesian"].contains(&r.planner.as_str()));
        assert_eq!(r.samples_tried, 2);
    }
}

/// A request that leaves `refine` and `fallback` unset gets the full planner. On `common`'s
/// constrained problem (not level at one height, so nothing is valid) the tiny model's samples all
/// fail: with both explicitly off the answer stops there, while a bare request also runs the
/// Cartesian fallback, exactly as one with both explicitly on.
#[tokio::test]
async fn unset_refine_and_fallback_mean_the_full_planner() {
    let robot = robot();
    let (loader, _) = ort_loader(robot.clone(), 8, 16);
    let server = start(config(), robot, loader).await;
    wait_serving(&server).await;
    let mut c = planner(&server).await;
    let request = |flags: Option<bool>| {
        let mut r = deft_first(plan_request(pb::Task::Constrained, 4, 7));
        let o = r.options.as_mut().unwrap();
        o.refine = flags;
        o.fallback = flags;
        r
    };
    let off = c.plan(request(Some(false))).await.unwrap().into_inner();
    assert_eq!(off.status, pb::PlanStatus::NoValidTrajectory as i32);
    assert_eq!(off.planner, "deft");
    assert_eq!(off.timings.unwrap().fallback_seconds, 0.0);
    let bare_request = request(None);
    let o = bare_request.options.as_ref().unwrap();
    assert!(o.refine.is_none() && o.fallback.is_none());
    let bare = c.plan(bare_request).await.unwrap().into_inner();
    assert!(
        bare.timings.unwrap().fallback_seconds > 0.0,
        "a bare request did not fall back"
    );
    let on = c.plan(request(Some(true))).await.unwrap().into_inner();
    assert_eq!((bare.status, &bare.planner), (on.status, &on.planner));
    assert_eq!(bare.report.map(|r| r.passed), on.report.map(|r| r.passed));
}

/// PLANNER_AUTO's strategies over gRPC: the cascade's classical answer when it is valid, DEFT after
/// it when it is not (adaptively), STRATEGY_BEST's shortest valid answer of every planner; each lists
/// its attempts. Per-request steps other than the server's run.
#[tokio::test]
async fn strategies_answer_with_their_attempts() {
    let robot = robot();
    let (loader, _) = ort_loader(robot.clone(), 8, 16);
    let server = start(config(), robot, loader).await;
    wait_serving(&server).await;
    let mut c = planner(&server).await;
    // Default (unset strategy): the cascade; RRT-Connect solves `common`'s free pair.
    let r = c
        .plan(plan_request(pb::Task::Unconstrained, 4, 1))
        .await
        .unwrap()
        .into_inner();
    assert_eq!(r.strategy, "cascade");
    assert_eq!(r.status, pb::PlanStatus::Found as i32, "{}", r.message);
    assert_eq!(r.planner, "rrt_connect");
    assert_eq!(r.samples_tried, 0, "the model did not run");
    assert_eq!(r.attempts.len(), 1);
    let a = &r.attempts[0];
    assert!(a.valid && a.reason.is_empty() && a.planning_seconds > 0.0);
    assert_eq!(a.duration, Some(r.report.as_ref().unwrap().duration));
    // The support's constrained pair is not level: the Cartesian answer is invalid, DEFT runs (one
    // round of 2 of the 4 samples asked for), the better of the two answers.
    let r = c
        .plan(plan_request(pb::Task::Constrained, 4, 1))
        .await
        .unwrap()
        .into_inner();
    assert_eq!(r.status, pb::PlanStatus::NoValidTrajectory as i32);
    let planners: Vec<_> = r.attempts.iter().map(|a| a.planner.as_str()).collect();
    assert_eq!(planners, ["cartesian", "deft"]);
    assert!(r.attempts.iter().all(|a| !a.valid && !a.reason.is_empty()));
    assert_eq!((r.attempts[1].samples, r.samples_tried), (2, 2));
    let t = r.timings.unwrap();
    assert!(t.inference_seconds > 0.0 && t.fallback_seconds > 0.0);
    // Best: every planner; the returned trajectory is the shortest valid attempt.
    let mut req = plan_request(pb::Task::Unconstrained, 4, 1);
    req.options.as_mut().unwrap().strategy = pb::Strategy::Best as i32;
    let r = c.plan(req).await.unwrap().into_inner();
    assert_eq!(r.strategy, "best");
    let planners: Vec<_> = r.attempts.iter().map(|a| a.planner.as_str()).collect();
    assert_eq!(planners, ["rrt_connect", "deft", "cartesian"]);
    assert_eq!(r.status, pb::PlanStatus::Found as i32);
    let shortest = r
        .attempts
        .iter()
        .filter(|a| a.valid)
        .filter_map(|a| a.duration)
        .fold(f64::INFINITY, f64::min);
    assert_eq!(r.report.unwrap().duration, shortest);
    // A named planner: no strategy, one attempt.
    let mut req = plan_request(pb::Task::Unconstrained, 2, 1);
    req.options.as_mut().unwrap().planner = pb::PlannerChoice::PlannerDeft as i32;
    req.options.as_mut().unwrap().steps = Some(3);
    let r = c.plan(req).await.unwrap().into_inner();
    assert_eq!((r.strategy.as_str(), r.planner.as_str()), ("", "deft"));
    assert_eq!(r.attempts.len(), 1);
    assert_eq!(r.samples_tried, 2, "3 steps on a 5-step server run");
}

/// An inline scene over real gRPC. A box on the straight START → GOAL motion: Plan goes
/// around it (the report's scene_collision passes and names the box), Validate fails the straight
/// line on scene_collision, a bad size and a goal inside an object are INVALID_ARGUMENT naming the
/// field (and the link and the object).
#[tokio::test]
async fn inline_scenes_are_planned_around_and_validated_against() {
    let robot = robot();
    let mid = robot
        .tcp(&deft::robot::lerp(&START, &GOAL, 0.5))
        .translation
        .vector;
    let object = |id: &str, p: [f64; 3], size: f64| pb::CollisionObject {
        id: id.into(),
        pose: Some(pb::Pose {
            position: p.to_vec(),
            orientation: vec![0.0, 0.0, 0.0, 1.0],
        }),
        shape: Some(pb::collision_object::Shape::Box(pb::Box {
            size: vec![size; 3],
        })),
    };
    let scene = pb::Scene {
        objects: vec![object("crate", [mid.x, mid.y, mid.z], 0.08)],
        padding: 0.0,
    };
    let (loader, _) = ort_loader(robot.clone(), 8, 16);
    let server = start(config(), robot.clone(), loader).await;
    wait_serving(&server).await;
    let mut c = planner(&server).await;
    let mut req = plan_request(pb::Task::Unconstrained, 2, 3);
    req.problem.as_mut().unwrap().scene = Some(scene.clone());
    req.options.as_mut().unwrap().planner = pb::PlannerChoice::PlannerRrtConnect as i32;
    let r = c.plan(req.clone()).await.unwrap().into_inner();
    assert_eq!(r.status, pb::PlanStatus::Found as i32, "{}", r.message);
    let report = r.report.unwrap();
    let sc = report_check(&report, "scene_collision");
    assert!(sc.passed && sc.object == "crate", "{sc:?}");
    // The straight line drives through the box.
    let mut problem = problem(pb::Task::Unconstrained);
    problem.scene = Some(scene.clone());
    let v = c
        .validate(validate_request(problem.clone(), line(50, 10.0)))
        .await
        .unwrap()
        .into_inner();
    let report = v.report.unwrap();
    let sc = report_check(&report, "scene_collision");
    assert!(!report.passed && !sc.passed && sc.worst < 0.0, "{sc:?}");
    assert_eq!(sc.object, "crate");
    assert!(sc.link_a.starts_with("panda_"), "{sc:?}");
    // Bad input: the field's path.
    let mut bad = req.clone();
    let s = bad.problem.as_mut().unwrap().scene.as_mut().unwrap();
    s.objects[0].shape = Some(pb::collision_object::Shape::Box(pb::Box {
        size: vec![0.1, -0.2, 0.1],
    }));
    let e = c.plan(bad).await.unwrap_err();
    assert_eq!(e.code(), Code::InvalidArgument);
    assert_eq!(
        violated_fields(&e),
        ["problem.scene.objects[0].box.size[1]"]
    );
    let goal_tcp = robot.tcp(&GOAL).translation.vector;
    let mut inside = req.clone();
    inside.problem.as_mut().unwrap().scene = Some(pb::Scene {
        objects: vec![object("post", [goal_tcp.x, goal_tcp.y, goal_tcp.z], 0.12)],
        padding: 0.0,
    });
    let e = c.plan(inside).await.unwrap_err();
    assert_eq!(e.code(), Code::InvalidArgument);
    assert_eq!(violated_fields(&e), ["problem.goal"]);
    assert!(e.message().contains("object `post`"), "{}", e.message());
}
