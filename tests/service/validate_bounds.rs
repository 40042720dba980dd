//! Validate's work is bounded, over real gRPC: tolerances inside their documented
//! ranges, a bound on the configurations one call may sweep (refused before the sweep, with the count),
//! the sweep stops at the deadline and when the caller leaves, and concurrent Validate work is bounded
//! (RESOURCE_EXHAUSTED with RetryInfo beyond it). A fake denoiser: no ONNX Runtime needed.

use crate::common::*;
use deft::diffusion::EngineConfig;
use deft::service::pb;
use deft::service::pb::planner_client::PlannerClient;
use deft::service::{RunningServer, ServeConfig};
use deft::{Robot, Trajectory};
use std::time::{Duration, Instant};
use tonic::Code;
use tonic::transport::Channel;
use tonic_types::StatusExt;

async fn serve(f: impl FnOnce(&mut ServeConfig)) -> (RunningServer, PlannerClient<Channel>) {
    let robot = robot();
    let (loader, _, _) = slow_loader(
        robot.clone(),
        Duration::from_millis(1),
        2,
        EngineConfig {
            max_batch: 8,
            queue_capacity: 16,
        },
    );
    let mut cfg = config();
    f(&mut cfg);
    let server = start(cfg, robot, loader).await;
    wait_serving(&server).await;
    let c = planner(&server).await;
    (server, c)
}

/// `n` points alternating between the two ends of every joint's range (1 cm inside): the most
/// configurations a trajectory of `n` points can ask for.
fn zig_zag(n: usize) -> pb::JointTrajectory {
    let r = Robot::panda().unwrap();
    let l = &r.limits;
    let positions = (0..n)
        .map(|k| {
            std::array::from_fn(|j| {
                if k % 2 == 0 {
                    l.q_min[j] + 0.01
                } else {
                    l.q_max[j] - 0.01
                }
            })
        })
        .collect();
    let t = Trajectory::from_positions(positions, 0.01).unwrap();
    deft::service::convert::trajectory_to_pb(&t, &r.joint_names)
}

fn request(trajectory: pb::JointTrajectory, resolution: Option<f64>) -> pb::ValidateRequest {
    pb::ValidateRequest {
        tolerances: resolution.map(|r| pb::Tolerances {
            interpolation_resolution: Some(r),
            ..Default::default()
        }),
        ..validate_request(problem(pb::Task::Unconstrained), trajectory)
    }
}

/// A call sweeping about 58 million configurations (minutes of work) when nothing stops it.
fn long_request() -> pb::ValidateRequest {
    request(zig_zag(10_000), Some(1e-3))
}

/// A short call answers OK within `within` (retrying while the validator is still busy).
async fn short_call_ok_within(c: &mut PlannerClient<Channel>, within: Duration) -> Duration {
    let t0 = Instant::now();
    loop {
        match c.validate(request(line(50, 8.0), None)).await {
            Ok(r) => {
                assert!(r.into_inner().report.unwrap().passed);
                return t0.elapsed();
            }
            Err(e) => {
                assert_eq!(e.code(), Code::ResourceExhausted, "{e:?}");
                assert!(
                    t0.elapsed() < within,
                    "the validator is still busy after {:?}: the abandoned sweep did not stop",
                    t0.elapsed()
                );
                tokio::time::sleep(Duration::from_millis(20)).await;
            }
        }
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn tolerances_outside_their_ranges_are_refused_naming_the_range() {
    let (server, mut c) = serve(|_| {}).await;
    for bad in [1e-300, 1e-4, 0.0, 20.0] {
        let t0 = Instant::now();
        let e = c
            .validate(request(line(2, 8.0), Some(bad)))
            .await
            .unwrap_err();
        assert_eq!(e.code(), Code::InvalidArgument, "{bad}: {e:?}");
        assert_eq!(
            violated_fields(&e),
            ["tolerances.interpolation_resolution"],
            "{bad}"
        );
        assert!(e.message().contains("[0.001, 10] rad"), "{}", e.message());
        assert!(t0.elapsed() < Duration::from_secs(1));
    }
    for (field, t) in [
        (
            "tolerances.endpoint_position",
            pb::Tolerances {
                endpoint_position: Some(1e9),
                ..Default::default()
            },
        ),
        (
            "tolerances.orientation",
            pb::Tolerances {
                orientation: Some(4.0),
                ..Default::default()
            },
        ),
    ] {
        let mut r = request(line(50, 8.0), None);
        r.tolerances = Some(t);
        let e = c.validate(r).await.unwrap_err();
        assert_eq!(e.code(), Code::InvalidArgument);
        assert_eq!(violated_fields(&e), [field]);
    }
    // The edges of the range are accepted.
    let r = c
        .validate(request(line(50, 8.0), Some(1e-3)))
        .await
        .unwrap()
        .into_inner()
        .report
        .unwrap();
    assert!(r.passed);
    server.shutdown().await.unwrap();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn too_many_configurations_are_refused_with_the_count_before_the_sweep() {
    let (server, mut c) = serve(|_| {}).await;
    let t0 = Instant::now();
    let e = c
        .validate(request(zig_zag(10_000), None))
        .await
        .unwrap_err();
    let took = t0.elapsed();
    assert_eq!(e.code(), Code::InvalidArgument, "{e:?}");
    assert_eq!(violated_fields(&e), ["trajectory.points"]);
    let reason = &e.get_details_bad_request().unwrap().field_violations[0].description;
    // 9 999 segments of 116 steps (5.77 rad at 0.05 rad) and the last waypoint.
    let l = Robot::panda().unwrap().limits;
    let span = (0..7)
        .map(|j| l.q_max[j] - l.q_min[j] - 0.02)
        .fold(0.0, f64::max);
    let count = 9_999 * (span / 0.05).ceil() as usize + 1;
    assert_eq!(count, 1_159_885);
    assert!(reason.contains(&count.to_string()), "{reason}");
    assert!(
        reason.contains(&deft::validate::MAX_CONFIGURATIONS.to_string()),
        "{reason}"
    );
    assert!(took < Duration::from_millis(500), "{took:?}");
    // A bound of the server's own choice.
    server.shutdown().await.unwrap();
    let (server, mut c) = serve(|cfg| cfg.validate_max_configurations = 40).await;
    let e = c.validate(request(line(50, 8.0), None)).await.unwrap_err();
    assert_eq!(violated_fields(&e), ["trajectory.points"]);
    let (server2, mut c2) = serve(|cfg| cfg.validate_max_configurations = 10_000).await;
    assert!(
        c2.validate(request(line(50, 8.0), None))
            .await
            .unwrap()
            .into_inner()
            .report
            .unwrap()
            .passed
    );
    server.shutdown().await.unwrap();
    server2.shutdown().await.unwrap();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_sweep_stops_at_the_deadline() {
    let (server, mut c) = serve(|cfg| {
        cfg.validate_max_configurations = usize::MAX;
        cfg.validate_concurrency = 1;
    })
    .await;
    let mut r = tonic::Request::new(long_request());
    r.set_timeout(Duration::from_millis(300));
    let t0 = Instant::now();
    let e = c.validate(r).await.unwrap_err();
    // DEADLINE_EXCEEDED from the handler (its deadline is a little early); on a loaded machine
    // tonic's own timer on the same header may answer first (CANCELLED, "Timeout expired").
    assert!(
        e.code() == Code::DeadlineExceeded
            || (e.code() == Code::Cancelled && e.message() == "Timeout expired"),
        "{e:?}"
    );
    assert!(t0.elapsed() < Duration::from_secs(2));
    // The one permit comes back soon: the sweep stopped (it would run for minutes).
    let wait = short_call_ok_within(&mut c, Duration::from_secs(1)).await;
    assert!(wait < Duration::from_secs(1), "{wait:?}");
    server.shutdown().await.unwrap();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_sweep_stops_when_the_caller_leaves_and_concurrency_is_bounded() {
    let (server, mut c) = serve(|cfg| {
        cfg.validate_max_configurations = usize::MAX;
        cfg.validate_concurrency = 1;
    })
    .await;
    let mut long = c.clone();
    let call = tokio::spawn(async move { long.validate(long_request()).await });
    tokio::time::sleep(Duration::from_millis(300)).await;
    // The one permit is taken: a second call is refused at once, with RetryInfo.
    let t0 = Instant::now();
    let e = c.validate(request(line(50, 8.0), None)).await.unwrap_err();
    assert_eq!(e.code(), Code::ResourceExhausted, "{e:?}");
    assert!(e.get_details_retry_info().is_some(), "{e:?}");
    assert!(e.message().contains("1 at a time"), "{}", e.message());
    assert!(t0.elapsed() < Duration::from_millis(500));
    // The caller leaves: its sweep stops and the permit comes back.
    call.abort();
    let _ = call.await;
    let wait = short_call_ok_within(&mut c, Duration::from_secs(1)).await;
    assert!(wait < Duration::from_secs(1), "{wait:?}");
    server.shutdown().await.unwrap();
}

/// The worst trajectory under the configuration bound — a full-range zig-zag at the finest
/// resolution, just under the bound, the arm folding into itself all along — is stopped by the work
/// budget (CPU time of the sweep) and refused naming `trajectory.points` with the numbers, instead
/// of a minute of work; an hour-long trajectory's 1 kHz checks are refused before any check.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_worst_trajectory_under_the_bound_is_stopped_by_the_work_budget() {
    let (server, mut c) = serve(|cfg| cfg.validate_work_budget_seconds = 0.3).await;
    let l = Robot::panda().unwrap().limits;
    let span = (0..7)
        .map(|j| l.q_max[j] - l.q_min[j] - 0.02)
        .fold(0.0, f64::max);
    let per_segment = (span / 1e-3).ceil() as usize;
    let segments = (deft::validate::MAX_CONFIGURATIONS - 1) / per_segment;
    let count = segments * per_segment + 1;
    assert!(
        count <= deft::validate::MAX_CONFIGURATIONS && count > 490_000,
        "{count}"
    );
    let e = c
        .validate(request(zig_zag(segments + 1), Some(1e-3)))
        .await
        .unwrap_err();
    assert_eq!(e.code(), Code::InvalidArgument, "{e:?}");
    assert_eq!(violated_fields(&e), ["trajectory.points"]);
    let reason = &e.get_details_bad_request().unwrap().field_violations[0].description;
    assert!(
        reason.contains("work budget")
            && reason.contains("0.3 s of CPU")
            && reason.contains(&count.to_string()),
        "{reason}"
    );
    // The permit came back: a short call is answered.
    short_call_ok_within(&mut c, Duration::from_secs(1)).await;
    // Two points an hour and a half apart: 5.4 million controller samples, refused at once.
    let mut t = line(2, 5400.0);
    t.points[1].time_from_start = 5400.0;
    let mut r = request(t, None);
    r.problem.as_mut().unwrap().max_duration = Some(3600.0);
    let e = c.validate(r).await.unwrap_err();
    assert_eq!(violated_fields(&e), ["trajectory.points"], "{e:?}");
    assert!(
        e.message().contains("5400000 controller samples"),
        "{}",
        e.message()
    );
    server.shutdown().await.unwrap();
}
