//! `deft serve` exits within its drain time on SIGTERM whatever is running: a
//! Validate call sweeping tens of millions of configurations, with no deadline, does not keep the
//! process alive past `--drain-seconds` (plus a small margin); the exit status is 0, as after any
//! drain. (Spawns the real binary with the tiny fixture model: needs ONNX Runtime.)

use crate::common::*;
use deft::service::pb;
use deft::{Robot, Trajectory};
use std::io::{BufRead, BufReader};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn sigterm_exits_within_the_drain_time_while_a_long_validate_runs() {
    let drain = 2.0;
    let mut child = Command::new(env!("CARGO_BIN_EXE_deft"))
        .env_remove("DEFT_LISTEN")
        .env_remove("DEFT_METRICS_LISTEN")
        .args([
            "serve",
            "--listen",
            "127.0.0.1:0",
            "--metrics-listen",
            "off",
        ])
        .args(["--model", card_path().to_str().unwrap()])
        .args(["--max-batch", "8", "--intra-threads", "1"])
        .args(["--validate-max-configurations", "1000000000"])
        .args(["--drain-seconds", &drain.to_string()])
        .stdout(Stdio::piped())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    let mut first = String::new();
    BufReader::new(child.stdout.take().unwrap())
        .read_line(&mut first)
        .unwrap();
    let grpc = first
        .split_whitespace()
        .find_map(|w| w.strip_prefix("grpc="))
        .unwrap_or_else(|| panic!("no grpc= in {first:?}"))
        .to_string();
    let ch = tonic::transport::Endpoint::from_shared(format!("http://{grpc}"))
        .unwrap()
        .connect()
        .await
        .unwrap();
    let mut c = pb::planner_client::PlannerClient::new(ch);
    // SERVING: a short Validate answers.
    let t0 = Instant::now();
    while c
        .validate(validate_request(
            problem(pb::Task::Unconstrained),
            line(50, 8.0),
        ))
        .await
        .is_err()
    {
        assert!(t0.elapsed() < Duration::from_secs(30), "never SERVING");
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
    // About 58 million configurations: minutes of work, no deadline.
    let r = Robot::panda().unwrap();
    let l = r.limits;
    let positions = (0..10_000)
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
    let long = pb::ValidateRequest {
        tolerances: Some(pb::Tolerances {
            interpolation_resolution: Some(1e-3),
            ..Default::default()
        }),
        ..validate_request(
            problem(pb::Task::Unconstrained),
            deft::service::convert::trajectory_to_pb(&t, &r.joint_names),
        )
    };
    let mut lc = c.clone();
    let call = tokio::spawn(async move { lc.validate(long).await });
    tokio::time::sleep(Duration::from_millis(500)).await;
    assert!(!call.is_finished(), "the long Validate answered early");
    let st = Command::new("kill")
        .args(["-TERM", &child.id().to_string()])
        .status()
        .unwrap();
    assert!(st.success());
    let t1 = Instant::now();
    let limit = Duration::from_secs_f64(drain + 1.5);
    let status = loop {
        if let Some(s) = child.try_wait().unwrap() {
            break s;
        }
        if t1.elapsed() > Duration::from_secs(30) {
            let _ = child.kill();
            panic!("serve did not exit within 30 s of SIGTERM (drain {drain} s)");
        }
        tokio::time::sleep(Duration::from_millis(20)).await;
    };
    let took = t1.elapsed();
    assert!(
        took <= limit,
        "exit {took:?} after SIGTERM, drain {drain} s"
    );
    assert_eq!(status.code(), Some(0), "exit status {status:?}");
    // The long call got an error, not a report.
    let answer = tokio::time::timeout(Duration::from_secs(5), call)
        .await
        .expect("the long call was never answered")
        .unwrap();
    assert!(answer.is_err(), "{answer:?}");
}
