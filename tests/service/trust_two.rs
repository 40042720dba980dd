//! Trust, round two, over real gRPC against in-process servers with the fake denoiser (no
//! ONNX Runtime): plans beyond `--max-plans-in-flight` refused RESOURCE_EXHAUSTED with RetryInfo on
//! every path (AUTO's classical cascade, DEFT, PlanSequence) and counted; open health `Watch` streams
//! told NOT_SERVING and closed when the drain begins, so that they do not hold the shutdown; a
//! sequence's joint goal in collision refused up front naming `segments[i].goal`; the worst
//! trajectory under Validate's configuration bound refused by its work bound.

use crate::common::*;
use deft::diffusion::EngineConfig;
use deft::service::pb;
use deft::service::pb::planner_client::PlannerClient;
use deft::service::{RunningServer, ServeConfig};
use std::time::{Duration, Instant};
use tonic::Code;
use tonic::transport::Channel;
use tonic_health::pb::health_client::HealthClient;
use tonic_health::pb::{HealthCheckRequest, health_check_response::ServingStatus};
use tonic_types::StatusExt;

async fn serve(
    delay: Duration,
    f: impl FnOnce(&mut ServeConfig),
) -> (RunningServer, PlannerClient<Channel>) {
    let robot = robot();
    let (loader, _, _) = slow_loader(
        robot.clone(),
        delay,
        2,
        EngineConfig {
            max_batch: 8,
            queue_capacity: 64,
        },
    );
    let mut cfg = config();
    f(&mut cfg);
    let server = start(cfg, robot, loader).await;
    wait_serving(&server).await;
    let c = planner(&server).await;
    (server, c)
}

fn busy(s: &tonic::Status) -> bool {
    s.code() == Code::ResourceExhausted
        && s.message().contains("plans in flight")
        && s.get_details_retry_info()
            .and_then(|r| r.retry_delay)
            .is_some()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn plans_beyond_the_bound_are_refused_with_retry_info_on_every_path() {
    const BOUND: usize = 2;
    let (server, c) = serve(Duration::from_millis(150), |cfg| {
        cfg.max_plans_in_flight = BOUND
    })
    .await;
    let rejected = |text: &str| {
        prom_value(
            &parse_prometheus(text),
            "deft_plans_rejected_total",
            &[("method", "Plan")],
        )
        .unwrap_or(0.0)
    };
    let before = rejected(&scrape(&server).await);

    // A burst of AUTO Plans (the classical cascade: no engine queue on the way) at 8× the bound.
    let n = 8 * BOUND;
    let line_up = std::sync::Arc::new(tokio::sync::Barrier::new(n));
    let calls: Vec<_> = (0..n)
        .map(|i| {
            let (mut c, line_up) = (c.clone(), line_up.clone());
            tokio::spawn(async move {
                line_up.wait().await;
                c.plan(plan_request(pb::Task::Unconstrained, 1, i as u64))
                    .await
            })
        })
        .collect();
    let (mut ok, mut refused) = (0, 0);
    for call in calls {
        match call.await.unwrap() {
            Ok(r) => {
                assert_eq!(r.into_inner().status, pb::PlanStatus::Found as i32);
                ok += 1;
            }
            Err(s) => {
                assert!(busy(&s), "{s:?}");
                refused += 1;
            }
        }
    }
    assert_eq!(ok + refused, n);
    assert!(ok >= BOUND, "{ok} answered, {refused} refused");
    assert!(refused >= 1, "{ok} answered, {refused} refused");
    let counted = rejected(&scrape(&server).await) - before;
    assert!(
        counted >= refused as f64,
        "{counted} counted, {refused} refused"
    );

    // The bound held by DEFT plans waiting on a slow engine: AUTO and PlanSequence are refused at once.
    let held: Vec<_> = (0..BOUND)
        .map(|i| {
            let mut c = c.clone();
            tokio::spawn(async move {
                let mut r = deft_first(plan_request(pb::Task::Unconstrained, 1, i as u64));
                r.options.as_mut().unwrap().fallback = Some(false);
                c.plan(r).await
            })
        })
        .collect();
    let t0 = Instant::now();
    while server.in_flight() < BOUND {
        assert!(t0.elapsed() < Duration::from_secs(5));
        tokio::time::sleep(Duration::from_millis(1)).await;
    }
    let mut c2 = c.clone();
    let t = Instant::now();
    let s = c2
        .plan(plan_request(pb::Task::Unconstrained, 1, 99))
        .await
        .unwrap_err();
    assert!(busy(&s), "{s:?}");
    let s = c2
        .plan_sequence(pb::PlanSequenceRequest {
            start: START.to_vec(),
            segments: vec![pb::SequenceSegment {
                goal: GOAL.to_vec(),
                task: pb::Task::Unconstrained as i32,
                max_duration: Some(8.0),
                ..Default::default()
            }],
            ..Default::default()
        })
        .await
        .unwrap_err();
    assert!(busy(&s), "{s:?}");
    assert!(
        t.elapsed() < Duration::from_millis(500),
        "{:?}",
        t.elapsed()
    );
    for h in held {
        assert!(h.await.unwrap().is_ok());
    }
    // The permits come back: a plan is answered again.
    assert!(
        c2.plan(plan_request(pb::Task::Unconstrained, 1, 7))
            .await
            .is_ok()
    );
    server.shutdown().await.unwrap();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn open_watch_streams_end_at_the_drain_and_do_not_hold_the_shutdown() {
    let (server, _c) = serve(Duration::from_millis(1), |cfg| cfg.drain_seconds = 10.0).await;
    let ch = channel(&server).await;
    let mut streams = Vec::new();
    for i in 0..5 {
        let mut h = HealthClient::new(ch.clone());
        let service = if i % 2 == 0 { "" } else { "deft.v1.Planner" };
        let mut s = h
            .watch(HealthCheckRequest {
                service: service.into(),
            })
            .await
            .unwrap()
            .into_inner();
        let first = s.message().await.unwrap().unwrap();
        assert_eq!(first.status, ServingStatus::Serving as i32);
        streams.push((h, s));
    }
    let t0 = Instant::now();
    server.begin_shutdown();
    for (_, s) in &mut streams {
        let m = tokio::time::timeout(Duration::from_secs(2), s.message())
            .await
            .expect("no NOT_SERVING")
            .unwrap()
            .unwrap();
        assert_eq!(m.status, ServingStatus::NotServing as i32);
        let end = tokio::time::timeout(Duration::from_secs(2), s.message())
            .await
            .expect("the stream stayed open");
        assert!(matches!(end, Ok(None)), "{end:?}");
    }
    // The watchers (and their connection) are still here: the server ends anyway, long before the
    // 10 s grace period.
    tokio::time::timeout(Duration::from_secs(2), server.wait())
        .await
        .expect("the server waited for the watchers")
        .unwrap();
    let took = t0.elapsed();
    assert!(took < Duration::from_millis(1500), "{took:?}");
    drop(streams);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_sequence_goal_in_collision_is_refused_before_anything_is_planned() {
    let (server, mut c) = serve(Duration::from_millis(1), |_| {}).await;
    let r = robot();
    let world = deft::robot::CollisionWorld::with_scene(&r, None, vec![]);
    // A configuration inside the nominal limits whose links overlap (the elbow folded in).
    let bad = [
        [0.0, 1.5, 0.0, -0.1, 0.0, 3.5, 0.0],
        [0.0, 0.0, 0.0, -3.0, 0.0, 0.0, 0.0],
        [0.0, 1.7, 0.0, -0.1, 0.0, 0.0, 0.0],
        [0.0, -1.7, 0.0, -3.0, 0.0, 3.7, 0.0],
    ]
    .into_iter()
    .find(|q| !world.is_free(q))
    .expect("no colliding configuration among the candidates");
    let segment = |goal: [f64; 7]| pb::SequenceSegment {
        goal: goal.to_vec(),
        task: pb::Task::Unconstrained as i32,
        max_duration: Some(8.0),
        ..Default::default()
    };
    let request = |segments| pb::PlanSequenceRequest {
        start: START.to_vec(),
        segments,
        ..Default::default()
    };
    let t0 = Instant::now();
    let e = c
        .plan_sequence(request(vec![segment(GOAL), segment(bad), segment(START)]))
        .await
        .unwrap_err();
    assert_eq!(e.code(), Code::InvalidArgument, "{e:?}");
    assert_eq!(violated_fields(&e), ["segments[1].goal"]);
    assert!(e.message().contains("goal"), "{}", e.message());
    assert!(t0.elapsed() < Duration::from_secs(1), "{:?}", t0.elapsed());
    // Plan refuses the same goal the same way.
    let mut p = plan_request(pb::Task::Unconstrained, 1, 1);
    p.problem.as_mut().unwrap().goal = bad.to_vec();
    let e = c.plan(p).await.unwrap_err();
    assert_eq!(e.code(), Code::InvalidArgument, "{e:?}");
    assert_eq!(violated_fields(&e), ["problem.goal"]);
    server.shutdown().await.unwrap();
}
