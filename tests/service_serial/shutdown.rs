//! The `deft serve` binary end to end: SIGTERM during load lets the calls in flight finish, then the
//! process exits 0; `deft healthcheck` exits 0 only when SERVING. (Spawns the real binary.)

use crate::common::*;
use deft::service::pb;
use std::io::{BufRead, BufReader};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

fn healthcheck(addr: &str) -> i32 {
    deft_server()
        .args(["healthcheck", "--addr", addr, "--timeout", "2s"])
        .stdout(Stdio::null())
        .status()
        .unwrap()
        .code()
        .unwrap()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn sigterm_during_load_finishes_in_flight_calls_and_exits_0() {
    let _serial = crate::serial();
    let mut child = deft_server()
        .args([
            "serve",
            "--listen",
            "127.0.0.1:0",
            "--metrics-listen",
            "127.0.0.1:0",
        ])
        .args(["--model", card_path().to_str().unwrap()])
        .args([
            "--steps",
            "20",
            "--max-batch",
            "8",
            "--intra-threads",
            "1",
            "--drain-seconds",
            "30",
            // Four plans in flight at once, whatever the machine's cores (the default bound).
            "--max-plans-in-flight",
            "8",
        ])
        .arg("--log-json")
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let stderr = child.stderr.take().unwrap();
    let logs = std::thread::spawn(move || {
        BufReader::new(stderr)
            .lines()
            .map_while(Result::ok)
            .collect::<Vec<String>>()
    });
    let mut line = String::new();
    BufReader::new(child.stdout.take().unwrap())
        .read_line(&mut line)
        .unwrap();
    // "deft serve: listening grpc=ADDR metrics=ADDR"
    let field = |k: &str| {
        line.split_whitespace()
            .find_map(|w| w.strip_prefix(k))
            .unwrap_or_else(|| panic!("no {k} in {line:?}"))
            .to_string()
    };
    let grpc = field("grpc=");
    let metrics: std::net::SocketAddr = field("metrics=").parse().unwrap();
    let t0 = Instant::now();
    while healthcheck(&grpc) != 0 {
        assert!(t0.elapsed() < Duration::from_secs(30), "never SERVING");
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
    let ch = tonic::transport::Endpoint::from_shared(format!("http://{grpc}"))
        .unwrap()
        .connect()
        .await
        .unwrap();
    // Four long calls: 4 × 64 samples through a batch of 8, 20 steps each.
    let calls: Vec<_> = (0..4)
        .map(|i| {
            let mut c = pb::planner_client::PlannerClient::new(ch.clone());
            tokio::spawn(async move {
                let t = Instant::now();
                let r = c
                    .plan(deft_first(plan_request(pb::Task::Unconstrained, 64, i)))
                    .await;
                (r.map(|r| r.into_inner()), t.elapsed())
            })
        })
        .collect();
    let t0 = Instant::now();
    loop {
        let m = parse_prometheus(&http_get(metrics, "/metrics").await);
        if prom_value(&m, "deft_requests_in_flight", &[]) == Some(4.0) {
            break;
        }
        assert!(
            t0.elapsed() < Duration::from_secs(10),
            "calls never in flight"
        );
        tokio::time::sleep(Duration::from_millis(5)).await;
    }
    let st = Command::new("kill")
        .args(["-TERM", &child.id().to_string()])
        .status()
        .unwrap();
    assert!(st.success());
    for c in calls {
        let (r, took) = c.await.unwrap();
        let r = r.unwrap_or_else(|e| panic!("an in-flight call failed on shutdown: {e:?}"));
        assert_eq!(r.samples_tried, 64);
        assert_eq!(r.status, pb::PlanStatus::Found as i32);
        assert!(took > Duration::ZERO);
    }
    // The process exits by itself, with status 0.
    let t1 = Instant::now();
    let status = loop {
        if let Some(s) = child.try_wait().unwrap() {
            break s;
        }
        assert!(
            t1.elapsed() < Duration::from_secs(20),
            "serve did not exit after the drain"
        );
        tokio::time::sleep(Duration::from_millis(20)).await;
    };
    assert_eq!(status.code(), Some(0), "exit status {status:?}");
    // The drain began while the four calls were in flight (JSON logs, one object a line).
    let logs = logs.join().unwrap();
    let drain: Vec<serde_json::Value> = logs
        .iter()
        .filter_map(|l| serde_json::from_str::<serde_json::Value>(l).ok())
        .filter(|v| {
            v["fields"]["message"]
                .as_str()
                .is_some_and(|m| m.starts_with("draining"))
        })
        .collect();
    assert_eq!(drain.len(), 1, "{logs:#?}");
    assert_eq!(drain[0]["fields"]["in_flight"], 4, "{:?}", drain[0]);
    assert!(
        logs.iter().any(|l| l.contains("\"request_id\"")),
        "request spans carry ids"
    );
    drop(ch);
    // Nothing listens any more: healthcheck says not serving.
    assert_eq!(healthcheck(&grpc), 1);
}

#[test]
fn healthcheck_exits_1_when_nothing_serves_and_2_on_bad_flags() {
    let _serial = crate::serial();
    // A port nothing listens on (bound, then released).
    let port = std::net::TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port();
    assert_eq!(healthcheck(&format!("127.0.0.1:{port}")), 1);
    let st = deft_server()
        .args(["healthcheck", "--timeout", "soon"])
        .stderr(Stdio::null())
        .status()
        .unwrap();
    assert_eq!(st.code(), Some(2));
}

#[test]
fn serve_refuses_a_missing_model_with_exit_2() {
    let _serial = crate::serial();
    let out = deft_server()
        .args([
            "serve",
            "--listen",
            "127.0.0.1:0",
            "--metrics-listen",
            "off",
            "--model",
            "/nonexistent/card.json",
        ])
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&out.stderr).contains("/nonexistent/card.json"));
}
