//! A seeded fuzz test of the request checks over real gRPC: more than 1,000 generated malformed
//! requests against an in-process server (wrong lengths, NaN/Inf/huge values, inverted ranges,
//! inconsistent locks and directions, bad enums, bad times, bad tolerances, and undecodable bodies
//! sent as raw bytes on the HTTP/2 gRPC path). Every answer must be INVALID_ARGUMENT naming a field
//! (OUT_OF_RANGE for a declared size over the limit), nothing else; every answer is counted once in
//! `deft_requests_total` with its code; afterwards the server is healthy and a valid Plan is answered.
//!
//! The cases avoid what other checks decide (a start or goal in self-collision, tolerance upper
//! bounds, long echoed strings): each expected answer holds with or without those checks.
//!
//! One test in this binary: the metric deltas it asserts are process-wide.

use crate::common::*;
use deft::diffusion::EngineConfig;
use deft::service::pb;
use prost::Message;
use rand::{Rng, RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use std::collections::BTreeMap;
use std::time::{Duration, Instant};
use tonic::Code;
use tonic::codegen::{Bytes, Service, http};
use tonic::transport::Channel;

const SEED: u64 = 0xDEF7_F022;
const MAX_MESSAGE_BYTES: usize = 64 * 1024;

/// A generated request and what its refusal must say.
enum Case {
    Plan(pb::PlanRequest),
    Validate(pb::ValidateRequest),
    /// A raw HTTP/2 body for `/deft.v1.Planner/<method>`.
    Raw {
        method: &'static str,
        body: Vec<u8>,
    },
}

/// What the answer must be: INVALID_ARGUMENT naming a field that starts with each of the prefixes
/// (any field when empty), or OUT_OF_RANGE.
#[derive(Debug, Clone)]
enum Want {
    Invalid(Vec<String>),
    OutOfRange,
}

fn invalid(prefixes: &[&str]) -> Want {
    Want::Invalid(prefixes.iter().map(|s| s.to_string()).collect())
}

fn bad_number(rng: &mut ChaCha8Rng) -> f64 {
    [
        f64::NAN,
        f64::INFINITY,
        f64::NEG_INFINITY,
        1e300,
        -1e300,
        1e10,
    ][rng.random_range(0..6)]
}

fn non_finite(rng: &mut ChaCha8Rng) -> f64 {
    [f64::NAN, f64::INFINITY, f64::NEG_INFINITY][rng.random_range(0..3)]
}

fn wrong_len(rng: &mut ChaCha8Rng, right: usize) -> usize {
    loop {
        let n = rng.random_range(0..right * 3);
        if n != right {
            return n;
        }
    }
}

fn failure_joints(failures: Vec<pb::JointFailure>) -> Option<pb::Failure> {
    Some(pb::Failure {
        spec: Some(pb::failure::Spec::Joints(pb::JointFailures { failures })),
    })
}

/// A mutation of the problem (Plan and Validate share it): the field prefix it must be refused with.
fn break_problem(rng: &mut ChaCha8Rng, p: &mut pb::Problem) -> &'static str {
    use pb::joint_failure::Kind;
    let j = rng.random_range(0..7usize);
    let jf = |kind| pb::JointFailure {
        joint: j as u32,
        kind,
    };
    match rng.random_range(0..17) {
        16 => {
            // An object far away (positions bounded to 100 m), by component.
            let mut position = vec![0.5, 0.0, 0.3];
            position[rng.random_range(0..3)] =
                [1e308, -1e308, 1e10, 150.0, -100.5][rng.random_range(0..5)];
            p.scene = Some(pb::Scene {
                objects: vec![pb::CollisionObject {
                    id: "far".into(),
                    pose: Some(pb::Pose {
                        position,
                        orientation: vec![0.0, 0.0, 0.0, 1.0],
                    }),
                    shape: Some(pb::collision_object::Shape::Sphere(pb::Sphere {
                        radius: 0.05,
                    })),
                }],
                padding: 0.0,
            });
            "problem.scene.objects[0].pose.position["
        }
        0 => {
            let n = wrong_len(rng, 7);
            p.start.resize(n, 0.1);
            "problem.start"
        }
        1 => {
            let n = wrong_len(rng, 7);
            p.goal.resize(n, 0.1);
            "problem.goal"
        }
        2 => {
            p.start[j] = bad_number(rng);
            "problem.start"
        }
        3 => {
            p.goal[j] = bad_number(rng);
            "problem.goal"
        }
        4 => {
            let mut xi = nominal_xi();
            let n = wrong_len(rng, xi.len());
            xi.resize(n, 0.0);
            p.failure = Some(pb::Failure {
                spec: Some(pb::failure::Spec::Xi(pb::Xi { values: xi })),
            });
            "problem.failure.xi.values"
        }
        5 => {
            let mut xi = nominal_xi();
            let k = rng.random_range(0..xi.len());
            xi[k] = bad_number(rng);
            p.failure = Some(pb::Failure {
                spec: Some(pb::failure::Spec::Xi(pb::Xi { values: xi })),
            });
            "problem.failure.xi.values"
        }
        6 => {
            // Inverted position range in ξ: q_min > q_max.
            let mut xi = nominal_xi();
            let (lo, hi) = (xi[j], xi[7 + j]);
            let a = lo + (hi - lo) * rng.random_range(0.55..0.95);
            let b = lo + (hi - lo) * rng.random_range(0.05..0.45);
            xi[j] = a;
            xi[7 + j] = b;
            p.failure = Some(pb::Failure {
                spec: Some(pb::failure::Spec::Xi(pb::Xi { values: xi })),
            });
            "problem.failure.xi.values"
        }
        7 => {
            let a = rng.random_range(0.1..1.0);
            p.failure = failure_joints(vec![jf(Some(Kind::PositionRange(pb::Range {
                min: a,
                max: -a,
            })))]);
            "problem.failure.joints.failures[0].position_range"
        }
        8 => {
            // A velocity range that does not contain 0.
            let a = rng.random_range(0.1..1.0);
            let r = if rng.random_bool(0.5) {
                pb::Range {
                    min: a,
                    max: 2.0 * a,
                }
            } else {
                pb::Range {
                    min: -2.0 * a,
                    max: -a,
                }
            };
            p.failure = failure_joints(vec![jf(Some(Kind::VelocityRange(r)))]);
            "problem.failure.joints.failures[0].velocity_range"
        }
        9 => {
            p.failure = failure_joints(vec![pb::JointFailure {
                joint: rng.random_range(7..10_000),
                kind: Some(Kind::LockedAngle(0.0)),
            }]);
            "problem.failure.joints.failures[0].joint"
        }
        10 => {
            let s = [1.5, -0.5, f64::NAN, f64::INFINITY, 1e300][rng.random_range(0..5)];
            p.failure = failure_joints(vec![jf(Some(Kind::VelocityScale(s)))]);
            "problem.failure.joints.failures[0].velocity_scale"
        }
        11 => {
            p.failure = failure_joints(vec![jf(Some(Kind::LockedAngle(non_finite(rng))))]);
            "problem.failure.joints.failures[0].locked_angle"
        }
        12 => {
            // Inconsistent lock: the joint is locked at its start angle but the goal moves it.
            p.failure = failure_joints(vec![jf(Some(Kind::LockedAngle(START[j])))]);
            "problem.goal"
        }
        13 => {
            // Inconsistent direction: the joint may only move away from the goal.
            let v = rng.random_range(0.1..1.0);
            let r = if GOAL[j] > START[j] {
                pb::Range { min: -v, max: 0.0 }
            } else {
                pb::Range { min: 0.0, max: v }
            };
            p.failure = failure_joints(vec![jf(Some(Kind::VelocityRange(r)))]);
            "problem.goal"
        }
        14 => {
            p.task = [0, 3, 7, 1000, -1, i32::MAX][rng.random_range(0..6)];
            "problem.task"
        }
        _ => {
            p.max_duration =
                Some([0.0, -1.0, f64::NAN, f64::INFINITY, 1e9, -1e300][rng.random_range(0..6)]);
            "problem.max_duration"
        }
    }
}

fn break_options(rng: &mut ChaCha8Rng, o: &mut pb::PlanOptions) -> &'static str {
    match rng.random_range(0..3) {
        0 => {
            o.samples = Some([0, 257, 1_000_000, u32::MAX][rng.random_range(0..4)]);
            "options.samples"
        }
        1 => {
            o.steps = Some([0, 1_000_000, u32::MAX][rng.random_range(0..3)]);
            "options.steps"
        }
        _ => {
            o.planner = [4, 9, 100, -1, i32::MIN][rng.random_range(0..5)];
            "options.planner"
        }
    }
}

fn break_trajectory(rng: &mut ChaCha8Rng, t: &mut pb::JointTrajectory) -> &'static str {
    let n = t.points.len();
    let k = rng.random_range(1..n);
    let j = rng.random_range(0..7);
    match rng.random_range(0..9) {
        0 => {
            t.points.truncate(rng.random_range(0..2));
            "trajectory.points"
        }
        1 => {
            let m = wrong_len(rng, 7);
            t.points[k].positions.resize(m, 0.0);
            "trajectory.points"
        }
        2 => {
            t.points[k].positions[j] = non_finite(rng);
            "trajectory.points"
        }
        3 => {
            t.points[k].velocities[j] = non_finite(rng);
            "trajectory.points"
        }
        4 => {
            t.points[k].time_from_start = t.points[k - 1].time_from_start;
            "trajectory.points"
        }
        5 => {
            t.points[k].time_from_start = non_finite(rng);
            "trajectory.points"
        }
        6 => {
            t.points[0].time_from_start = rng.random_range(0.01..1.0);
            "trajectory.points"
        }
        7 => {
            t.points[k].velocities.clear();
            "trajectory.points"
        }
        _ => {
            // Short wrong names (long echoed ones are another check's business).
            let names = ["elbow", "", "panda_joint8", "PANDA_JOINT1", "j"];
            t.joint_names[j] = names[rng.random_range(0..names.len())].to_string();
            "trajectory.joint_names"
        }
    }
}

fn break_tolerances(rng: &mut ChaCha8Rng) -> pb::Tolerances {
    // Non-finite or negative: refused whatever the bounds on the finite values are.
    let x = [f64::NAN, f64::INFINITY, f64::NEG_INFINITY, -1.0, -1e-9][rng.random_range(0..5)];
    let mut t = pb::Tolerances::default();
    let slots: [&mut Option<f64>; 12] = [
        &mut t.endpoint_position,
        &mut t.endpoint_velocity,
        &mut t.position,
        &mut t.velocity_fraction,
        &mut t.velocity_consistency_abs,
        &mut t.velocity_consistency_rel,
        &mut t.acceleration_fraction,
        &mut t.interpolation_resolution,
        &mut t.duration,
        &mut t.plane,
        &mut t.line,
        &mut t.orientation,
    ];
    let k = rng.random_range(0..slots.len());
    for (i, s) in slots.into_iter().enumerate() {
        if i == k {
            *s = Some(x);
        }
    }
    t
}

fn cheap_plan(seed: u64) -> pb::PlanRequest {
    let mut r = plan_request(pb::Task::Unconstrained, 2, seed);
    let o = r.options.as_mut().unwrap();
    o.planner = pb::PlannerChoice::PlannerRrtConnect as i32;
    o.fallback = Some(false);
    r
}

/// The Validate request every case mutates: a 12-point line.
fn line_validate_request() -> pb::ValidateRequest {
    validate_request(problem(pb::Task::Unconstrained), line(12, 8.0))
}

/// One structured malformed request: one or two mutations in separate parts of the request.
fn structured(rng: &mut ChaCha8Rng) -> (Case, Want) {
    if rng.random_bool(0.5) {
        let mut r = cheap_plan(rng.random());
        let mut want = Vec::new();
        match rng.random_range(0..4) {
            0 => want.push(break_problem(rng, r.problem.as_mut().unwrap())),
            1 => want.push(break_options(rng, r.options.as_mut().unwrap())),
            2 => {
                want.push(break_problem(rng, r.problem.as_mut().unwrap()));
                want.push(break_options(rng, r.options.as_mut().unwrap()));
            }
            _ => {
                r.problem = None;
                want.push("problem");
            }
        }
        (Case::Plan(r), invalid(&want))
    } else {
        let mut r = line_validate_request();
        let mut want = Vec::new();
        match rng.random_range(0..6) {
            0 => want.push(break_problem(rng, r.problem.as_mut().unwrap())),
            1 => want.push(break_trajectory(rng, r.trajectory.as_mut().unwrap())),
            2 => {
                r.tolerances = Some(break_tolerances(rng));
                want.push("tolerances");
            }
            3 => {
                want.push(break_problem(rng, r.problem.as_mut().unwrap()));
                want.push(break_trajectory(rng, r.trajectory.as_mut().unwrap()));
            }
            4 => {
                want.push(break_trajectory(rng, r.trajectory.as_mut().unwrap()));
                r.tolerances = Some(break_tolerances(rng));
                want.push("tolerances");
            }
            _ => {
                if rng.random_bool(0.5) {
                    r.problem = None;
                    want.push("problem");
                } else {
                    r.trajectory = None;
                    want.push("trajectory");
                }
            }
        }
        (Case::Validate(r), invalid(&want))
    }
}

/// The gRPC length-prefixed frame of one message.
fn frame(flag: u8, payload: &[u8]) -> Vec<u8> {
    let mut out = vec![flag];
    out.extend((payload.len() as u32).to_be_bytes());
    out.extend(payload);
    out
}

/// An encoded request with no problem: whatever a decoder makes of a damaged copy, it is refused.
fn problemless(rng: &mut ChaCha8Rng) -> (&'static str, Vec<u8>) {
    if rng.random_bool(0.5) {
        let mut r = cheap_plan(rng.random());
        r.problem = None;
        ("Plan", r.encode_to_vec())
    } else {
        let mut r = line_validate_request();
        r.problem = None;
        r.tolerances = Some(pb::Tolerances {
            plane: Some(0.01),
            ..Default::default()
        });
        ("Validate", r.encode_to_vec())
    }
}

/// One undecodable (or at least refusable) raw body.
fn raw(rng: &mut ChaCha8Rng) -> (Case, Want) {
    let any = Want::Invalid(Vec::new());
    let method = if rng.random_bool(0.5) {
        "Plan"
    } else {
        "Validate"
    };
    let (method, body, want) = match rng.random_range(0..9) {
        0 => {
            // Random bytes, frame header included.
            let n = rng.random_range(0..64);
            let mut body = vec![0u8; n];
            rng.fill_bytes(&mut body);
            let want = if n >= 5
                && body[0] == 0
                && u32::from_be_bytes([body[1], body[2], body[3], body[4]]) as usize
                    > MAX_MESSAGE_BYTES
            {
                Want::OutOfRange
            } else {
                any
            };
            (method, body, want)
        }
        1 => {
            // A good frame header around random bytes.
            let mut payload = vec![0u8; rng.random_range(1..256)];
            rng.fill_bytes(&mut payload);
            (method, frame(0, &payload), any)
        }
        2 => {
            // A whole valid request cut short: the frame promises more than the body holds.
            let payload = if method == "Plan" {
                cheap_plan(1).encode_to_vec()
            } else {
                line_validate_request().encode_to_vec()
            };
            let mut body = frame(0, &payload);
            let cut = rng.random_range(0..body.len());
            body.truncate(cut);
            (method, body, any)
        }
        3 => {
            // A damaged message truncated, the frame length matching.
            let (method, mut payload) = problemless(rng);
            let cut = rng.random_range(1..payload.len());
            payload.truncate(cut);
            (method, frame(0, &payload), any)
        }
        4 => {
            // Bit flips in the message.
            let (method, mut payload) = problemless(rng);
            for _ in 0..rng.random_range(1..4) {
                let i = rng.random_range(0..payload.len());
                payload[i] ^= 1 << rng.random_range(0..8);
            }
            (method, frame(0, &payload), any)
        }
        5 => {
            // Deep nesting: groups of an unknown field, nested past the decoder's recursion limit
            // (or not: then they are skipped and the request lacks a problem).
            let (method, mut payload) = problemless(rng);
            let depth = rng.random_range(50..400);
            let field = 15u8;
            payload.extend(std::iter::repeat_n((field << 3) | 3, depth));
            payload.extend(std::iter::repeat_n((field << 3) | 4, depth));
            (method, frame(0, &payload), any)
        }
        6 => {
            // A declared length over the limit.
            let len = rng.random_range(MAX_MESSAGE_BYTES as u32 + 1..=u32::MAX);
            let mut body = vec![0u8];
            body.extend(len.to_be_bytes());
            body.extend([0u8; 16]);
            (method, body, Want::OutOfRange)
        }
        7 => {
            // A compression flag without an encoding, or an invalid flag.
            let (method, payload) = problemless(rng);
            let flag = rng.random_range(1..=255u8);
            (method, frame(flag, &payload), any)
        }
        _ => (method, Vec::new(), any),
    };
    (Case::Raw { method, body }, want)
}

/// Send a raw body on the gRPC path; the status the server answered with.
async fn send_raw(
    ch: &mut Channel,
    addr: std::net::SocketAddr,
    method: &str,
    body: Vec<u8>,
) -> tonic::Status {
    use http_body_util::BodyExt;
    let req = http::Request::builder()
        .method("POST")
        .uri(format!("http://{addr}/deft.v1.Planner/{method}"))
        .header("content-type", "application/grpc")
        .header("te", "trailers")
        .body(tonic::body::Body::new(http_body_util::Full::new(
            Bytes::from(body),
        )))
        .unwrap();
    std::future::poll_fn(|cx| ch.poll_ready(cx)).await.unwrap();
    let resp = ch.call(req).await.unwrap();
    if let Some(s) = tonic::Status::from_header_map(resp.headers()) {
        return s;
    }
    let collected = resp.into_body().collect().await.unwrap();
    let trailers = collected.trailers().cloned().unwrap_or_default();
    tonic::Status::from_header_map(&trailers).expect("a grpc-status in the trailers")
}

/// No number in a message longer than 20 characters (1e308 is written `1e308`).
fn compact(s: &tonic::Status) -> Result<(), String> {
    let longest = s
        .message()
        .split(|c: char| !(c.is_ascii_digit() || c == '.'))
        .map(str::len)
        .max()
        .unwrap_or(0);
    if longest > 20 {
        return Err(format!("a {longest}-character number: {}", s.message()));
    }
    Ok(())
}

fn check(want: &Want, s: &tonic::Status) -> Result<(), String> {
    compact(s)?;
    match want {
        Want::OutOfRange if s.code() == Code::OutOfRange => Ok(()),
        Want::Invalid(prefixes) if s.code() == Code::InvalidArgument => {
            let fields = violated_fields(s);
            if fields.is_empty() {
                return Err(format!("no field named: {}", s.message()));
            }
            match prefixes
                .iter()
                .find(|p| !fields.iter().any(|f| f.starts_with(p.as_str())))
            {
                Some(p) => Err(format!("no field under {p}: {fields:?} ({})", s.message())),
                None => Ok(()),
            }
        }
        _ => Err(format!("{:?} {:?}: {}", want, s.code(), s.message())),
    }
}

#[tokio::test]
async fn a_thousand_malformed_requests_are_refused_naming_the_field() {
    let _serial = crate::serial();
    let robot = robot();
    // The fake denoiser: nothing here reaches it but the final Plan.
    let (loader, engine, _) = slow_loader(
        robot.clone(),
        Duration::from_millis(1),
        5,
        EngineConfig {
            max_batch: 8,
            queue_capacity: 16,
        },
    );
    let mut cfg = config();
    cfg.max_message_bytes = MAX_MESSAGE_BYTES;
    let server = start(cfg, robot, loader).await;
    wait_serving(&server).await;
    let mut c = planner(&server).await;
    let mut ch = channel(&server).await;
    let counts = |m: &[PromSample]| -> BTreeMap<(String, String), f64> {
        m.iter()
            .filter(|s| s.name == "deft_requests_total")
            .map(|s| {
                (
                    (s.labels["method"].clone(), s.labels["code"].clone()),
                    s.value,
                )
            })
            .collect()
    };
    let before = counts(&parse_prometheus(&scrape(&server).await));
    let batches_before = engine
        .lock()
        .unwrap()
        .as_ref()
        .unwrap()
        .stats()
        .batches
        .load(std::sync::atomic::Ordering::SeqCst);

    let mut rng = ChaCha8Rng::seed_from_u64(SEED);
    let t0 = Instant::now();
    let mut failures = Vec::new();
    let mut answered: BTreeMap<(String, String), f64> = BTreeMap::new();
    let mut kinds = [0usize; 2];
    const N: usize = 1200;
    for i in 0..N {
        let (case, want) = if rng.random_bool(0.6) {
            kinds[0] += 1;
            structured(&mut rng)
        } else {
            kinds[1] += 1;
            raw(&mut rng)
        };
        let (method, result) = match case {
            Case::Plan(r) => ("Plan", c.plan(r).await.map(|_| ())),
            Case::Validate(r) => ("Validate", c.validate(r).await.map(|_| ())),
            Case::Raw { method, body } => {
                let s = send_raw(&mut ch, server.grpc_addr, method, body).await;
                (method, if s.code() == Code::Ok { Ok(()) } else { Err(s) })
            }
        };
        let code = match &result {
            Ok(()) => "OK".to_string(),
            Err(s) => deft::service::error::code_label(s.code()).to_string(),
        };
        *answered.entry((method.to_string(), code)).or_default() += 1.0;
        match result {
            Ok(()) => failures.push(format!("case {i} ({method}): accepted, wanted {want:?}")),
            Err(s) => {
                if let Err(e) = check(&want, &s) {
                    failures.push(format!("case {i} ({method}): {e}"));
                }
            }
        }
    }
    let took = t0.elapsed();
    assert!(
        failures.is_empty(),
        "{} of {N} cases answered wrongly:\n{}",
        failures.len(),
        failures[..failures.len().min(40)].join("\n")
    );
    assert!(kinds[0] >= 400 && kinds[1] >= 300, "{kinds:?}");
    assert!(
        took < Duration::from_secs(40),
        "the fuzz cases took {took:?}"
    );

    // Every answer was counted once, with its code.
    let after = counts(&parse_prometheus(&scrape(&server).await));
    let mut delta: BTreeMap<(String, String), f64> = BTreeMap::new();
    for (k, v) in &after {
        let d = v - before.get(k).copied().unwrap_or(0.0);
        if d != 0.0 {
            delta.insert(k.clone(), d);
        }
    }
    assert_eq!(
        delta, answered,
        "deft_requests_total moved differently from the answers"
    );

    // Nothing reached the engine; the server is healthy and still plans.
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
    let mut h = tonic_health::pb::health_client::HealthClient::new(channel(&server).await);
    let st = h
        .check(tonic_health::pb::HealthCheckRequest {
            service: "deft.v1.Planner".into(),
        })
        .await
        .unwrap()
        .into_inner()
        .status;
    assert_eq!(st, 1, "SERVING after the fuzz cases");
    let r = c.plan(cheap_plan(7)).await.unwrap().into_inner();
    assert_eq!(r.status, pb::PlanStatus::Found as i32, "{}", r.message);
    let r = c
        .plan(deft_first(plan_request(pb::Task::Unconstrained, 2, 3)))
        .await
        .unwrap()
        .into_inner();
    assert_eq!(r.samples_tried, 2);
    server.shutdown().await.unwrap();
}
