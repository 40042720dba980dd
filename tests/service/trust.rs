//! Defects an outside test found, kept closed, each over real gRPC
//! against an in-process server: the served ONNX hash is the file's, echoed client strings cannot
//! overflow the trailer, start and goal are checked before any planner, PLANNER_DEFT is the model
//! only, and health follows the engine.

use crate::common::*;
use deft::diffusion::{
    Denoiser, DenoiserBatch, DenoiserError, Engine, EngineConfig, ModelCard, Sampler,
};
use deft::service::pb;
use deft::service::{LoadError, Loaded, Loader};
use deft::{Joints, Robot};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};
use tonic::Code;
use tonic_health::pb::HealthCheckRequest;
use tonic_health::pb::health_check_response::ServingStatus;
use tonic_health::pb::health_client::HealthClient;

#[tokio::test]
async fn model_info_reports_the_onnx_files_own_hash() {
    let robot = robot();
    let (loader, _) = ort_loader(robot.clone(), 8, 16);
    let server = start(config(), robot, loader).await;
    wait_serving(&server).await;
    let m = planner(&server)
        .await
        .get_model_info(pb::GetModelInfoRequest {})
        .await
        .unwrap()
        .into_inner();
    let card = card_path();
    let onnx = std::fs::read(card.with_file_name("tiny-denoiser.onnx")).unwrap();
    let out = std::process::Command::new("sha256sum")
        .arg(card.with_file_name("tiny-denoiser.onnx"))
        .output()
        .unwrap();
    let file_hash = String::from_utf8(out.stdout).unwrap();
    let file_hash = file_hash.split_whitespace().next().unwrap();
    assert!(!onnx.is_empty());
    assert_eq!(m.onnx_sha256, file_hash);
}

/// Seven 100,000-character joint names: the refusal names the field and stays small.
#[tokio::test]
async fn echoed_client_strings_are_truncated_below_the_metadata_limit() {
    let robot = robot();
    let (loader, _) = ort_loader(robot.clone(), 8, 16);
    let server = start(config(), robot, loader).await;
    wait_serving(&server).await;
    let mut c = planner(&server).await;
    for len in [500, 100_000] {
        let mut trajectory = line(8, 4.0);
        trajectory.joint_names = (0..7)
            .map(|j| format!("{j}{}", "x".repeat(len - 1)))
            .collect();
        let e = c
            .validate(validate_request(
                problem(pb::Task::Unconstrained),
                trajectory,
            ))
            .await
            .unwrap_err();
        assert_eq!(e.code(), Code::InvalidArgument, "{len}: {:?}", e.code());
        assert_eq!(violated_fields(&e), ["trajectory.joint_names"]);
        assert!(e.message().len() < 2048, "{len}: {}", e.message().len());
        assert!(e.details().len() < 4096, "{len}: {}", e.details().len());
        // A prefix is kept and the length said.
        assert!(e.message().contains("characters"), "{}", e.message());
        assert!(e.message().contains("0xxxx"), "{}", e.message());
    }
}

/// A configuration of the healthy robot in self-collision (above the floor) and one below the floor
/// (not in self-collision), found on a fixed grid.
fn bad_configurations(robot: &Robot) -> (Joints, Joints) {
    let mut self_hit = None;
    let mut floor_hit = None;
    let l = &robot.limits;
    for k in 0..20_000u64 {
        // A fixed low-discrepancy walk over the joint ranges.
        let q: Joints = std::array::from_fn(|j| {
            let u = ((k as f64 + 1.0) * (0.618_033_988_75 + 0.1 * j as f64)).fract();
            l.q_min[j] + 0.02 + u * (l.q_max[j] - l.q_min[j] - 0.04)
        });
        let below = robot.floor_clearance(&q).clearance < -0.01;
        let selfc = robot.in_self_collision(&q);
        if selfc && !below && self_hit.is_none() {
            self_hit = Some(q);
        }
        if below && !selfc && floor_hit.is_none() {
            floor_hit = Some(q);
        }
        if let (Some(s), Some(f)) = (self_hit, floor_hit) {
            return (s, f);
        }
    }
    panic!("no bad configurations found");
}

#[tokio::test]
async fn start_and_goal_in_collision_are_refused_before_any_planner() {
    let robot = robot();
    let (self_hit, floor_hit) = bad_configurations(&robot);
    let (loader, _) = ort_loader(robot.clone(), 8, 16);
    let server = start(config(), robot, loader).await;
    wait_serving(&server).await;
    let mut c = planner(&server).await;
    let planners = [
        pb::PlannerChoice::PlannerAuto,
        pb::PlannerChoice::PlannerDeft,
        pb::PlannerChoice::PlannerRrtConnect,
        pb::PlannerChoice::PlannerCartesian,
    ];
    for (what, q) in [("self-collision", self_hit), ("floor", floor_hit)] {
        for which in ["start", "goal"] {
            for planner in planners {
                for fallback in [None, Some(true), Some(false)] {
                    for task in [pb::Task::Unconstrained, pb::Task::Constrained] {
                        let mut r = plan_request(task, 2, 5);
                        let p = r.problem.as_mut().unwrap();
                        match which {
                            "start" => p.start = q.to_vec(),
                            _ => p.goal = q.to_vec(),
                        }
                        let o = r.options.as_mut().unwrap();
                        o.planner = planner as i32;
                        o.fallback = fallback;
                        let case =
                            format!("{what} {which} {planner:?} fallback={fallback:?} {task:?}");
                        let e = match c.plan(r).await {
                            Ok(r) => panic!("{case}: answered {:?}", r.into_inner().status),
                            Err(e) => e,
                        };
                        assert_eq!(e.code(), Code::InvalidArgument, "{case}: {e:?}");
                        assert_eq!(
                            violated_fields(&e),
                            [format!("problem.{which}")],
                            "{case}: {}",
                            e.message()
                        );
                    }
                }
            }
        }
    }
    // The healthy problem is still planned.
    let r = c
        .plan(plan_request(pb::Task::Unconstrained, 2, 5))
        .await
        .unwrap()
        .into_inner();
    assert!(r.samples_tried > 0 || r.planner != "deft");
}

/// PLANNER_DEFT is the diffusion model only: with `fallback` unset nothing else runs; with
/// `fallback` explicitly true the classical planner runs when no sample is valid. (On `common`'s
/// constrained problem the tiny model finds nothing valid.)
#[tokio::test]
async fn planner_deft_is_the_model_only_unless_fallback_is_set() {
    let robot = robot();
    let (loader, _) = ort_loader(robot.clone(), 8, 16);
    let server = start(config(), robot, loader).await;
    wait_serving(&server).await;
    let mut c = planner(&server).await;
    let request = |fallback: Option<bool>| {
        let mut r = plan_request(pb::Task::Constrained, 4, 7);
        let o = r.options.as_mut().unwrap();
        o.planner = pb::PlannerChoice::PlannerDeft as i32;
        o.fallback = fallback;
        r
    };
    for fallback in [None, Some(false)] {
        let r = c.plan(request(fallback)).await.unwrap().into_inner();
        assert_eq!(r.planner, "deft", "fallback={fallback:?}");
        assert_eq!(r.status, pb::PlanStatus::NoValidTrajectory as i32);
        assert_eq!(
            r.timings.unwrap().fallback_seconds,
            0.0,
            "PLANNER_DEFT fell back with fallback={fallback:?}"
        );
    }
    let r = c.plan(request(Some(true))).await.unwrap().into_inner();
    assert!(
        r.timings.unwrap().fallback_seconds > 0.0,
        "explicit fallback did not run"
    );
}

/// A denoiser that echoes its input, or fails while `failing` is set.
struct Flaky {
    failing: Arc<AtomicBool>,
    horizon: usize,
}

impl Denoiser for Flaky {
    fn denoise(&mut self, b: &DenoiserBatch<'_>) -> Result<Vec<f32>, DenoiserError> {
        if self.failing.load(Ordering::SeqCst) {
            return Err(DenoiserError::Run("injected failure".into()));
        }
        Ok(b.sample.to_vec())
    }
    fn horizon(&self) -> usize {
        self.horizon
    }
    fn channels(&self) -> usize {
        14
    }
}

fn flaky_loader(robot: Arc<Robot>, failing: Arc<AtomicBool>) -> Loader {
    Box::new(move || {
        let card = ModelCard::load(&card_path(), &robot).map_err(|source| LoadError::Card {
            path: card_path(),
            source,
        })?;
        let sampler = Sampler::from_card(&card, None, None)?;
        let d = Flaky {
            failing,
            horizon: card.horizon,
        };
        let engine = Engine::start(Box::new(d), sampler, EngineConfig::default())?;
        Ok(Loaded { engine, card })
    })
}

async fn status(h: &mut HealthClient<tonic::transport::Channel>, service: &str) -> ServingStatus {
    let r = h
        .check(HealthCheckRequest {
            service: service.into(),
        })
        .await
        .unwrap()
        .into_inner();
    ServingStatus::try_from(r.status).unwrap()
}

/// Wait (bounded) until both health names report `want`.
async fn wait_health(h: &mut HealthClient<tonic::transport::Channel>, want: ServingStatus) {
    let t0 = Instant::now();
    loop {
        if status(h, "").await == want && status(h, "deft.v1.Planner").await == want {
            return;
        }
        assert!(
            t0.elapsed() < Duration::from_secs(5),
            "health never turned {want:?}"
        );
        tokio::time::sleep(Duration::from_millis(10)).await;
    }
}

#[tokio::test]
async fn health_follows_the_engine() {
    let robot = robot();
    let failing = Arc::new(AtomicBool::new(false));
    let server = start(
        config(),
        robot.clone(),
        flaky_loader(robot, failing.clone()),
    )
    .await;
    wait_serving(&server).await;
    let ch = channel(&server).await;
    let mut health = HealthClient::new(ch.clone());
    let mut c = pb::planner_client::PlannerClient::new(ch);
    wait_health(&mut health, ServingStatus::Serving).await;
    let deft_only = || {
        let mut r = plan_request(pb::Task::Unconstrained, 1, 3);
        let o = r.options.as_mut().unwrap();
        o.planner = pb::PlannerChoice::PlannerDeft as i32;
        o.fallback = Some(false);
        r
    };
    failing.store(true, Ordering::SeqCst);
    let n = deft::service::health::UNHEALTHY_AFTER_FAILURES;
    assert!(n >= 2);
    for i in 0..n {
        if i == n - 1 {
            // One failure short of the threshold: still SERVING.
            tokio::time::sleep(Duration::from_millis(50)).await;
            assert_eq!(status(&mut health, "").await, ServingStatus::Serving);
        }
        let e = c.plan(deft_only()).await.unwrap_err();
        assert_eq!(e.code(), Code::Internal, "{e:?}");
    }
    wait_health(&mut health, ServingStatus::NotServing).await;
    // Not draining: the server still takes calls (so that one can succeed and bring it back).
    failing.store(false, Ordering::SeqCst);
    let r = c.plan(deft_only()).await.unwrap().into_inner();
    assert_eq!(r.planner, "deft");
    wait_health(&mut health, ServingStatus::Serving).await;
}
