//! Overload through the real server: twice the queue capacity of Plan calls at once, with a slow fake
//! denoiser so that the queue fills. Every call is answered exactly once, OK or RESOURCE_EXHAUSTED
//! with a RetryInfo, and `deft_requests_total` counts each answer once with its code. (The exact
//! refusal of one call over a full queue is `service_limits`' test.)
//!
//! One test in this binary: the metric deltas it asserts are process-wide.

use crate::common::*;
use deft::diffusion::EngineConfig;
use deft::service::pb;
use std::collections::{BTreeMap, BTreeSet};
use std::time::{Duration, Instant};
use tonic::Code;
use tonic_types::StatusExt;

const QUEUE: usize = 8;

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn twice_the_queue_capacity_at_once_is_ok_or_resource_exhausted_each_answered_once() {
    let _serial = crate::serial();
    let robot = robot();
    // Two samples per denoiser call, 20 ms × 10 steps: the burst outlasts its own arrival.
    let (loader, engine, _) = slow_loader(
        robot.clone(),
        Duration::from_millis(20),
        10,
        EngineConfig {
            max_batch: 2,
            queue_capacity: QUEUE,
        },
    );
    let server = start(config(), robot, loader).await;
    wait_serving(&server).await;
    let c = planner(&server).await;
    let count = |m: &[PromSample], code: &str| {
        prom_value(
            m,
            "deft_requests_total",
            &[("method", "Plan"), ("code", code)],
        )
        .unwrap_or(0.0)
    };
    let before = parse_prometheus(&scrape(&server).await);

    let n = 2 * QUEUE;
    let start_line = std::sync::Arc::new(tokio::sync::Barrier::new(n));
    let calls: Vec<_> = (0..n)
        .map(|i| {
            let mut c = c.clone();
            let start_line = start_line.clone();
            tokio::spawn(async move {
                // DEFT first: every call goes through the engine's queue (the cascade would answer
                // classically without queueing).
                let mut r = deft_first(plan_request(pb::Task::Unconstrained, 1, i as u64));
                let o = r.options.as_mut().unwrap();
                o.refine = Some(false);
                o.fallback = Some(false);
                let mut req = tonic::Request::new(r);
                req.metadata_mut()
                    .insert("x-request-id", format!("burst-{i}").parse().unwrap());
                start_line.wait().await;
                c.plan(req).await
            })
        })
        .collect();
    let t0 = Instant::now();
    let mut codes: BTreeMap<&str, usize> = BTreeMap::new();
    let mut ids = BTreeSet::new();
    for (i, call) in calls.into_iter().enumerate() {
        let answer = tokio::time::timeout(Duration::from_secs(30), call)
            .await
            .unwrap_or_else(|_| panic!("call {i} never answered"))
            .unwrap();
        let id = match &answer {
            Ok(r) => {
                *codes.entry("OK").or_default() += 1;
                assert_eq!(r.get_ref().request_id, format!("burst-{i}"));
                r.metadata().get("x-request-id").cloned()
            }
            Err(s) => {
                assert_eq!(s.code(), Code::ResourceExhausted, "call {i}: {s:?}");
                assert!(
                    s.get_details_retry_info()
                        .and_then(|r| r.retry_delay)
                        .is_some(),
                    "call {i}: RESOURCE_EXHAUSTED without a RetryInfo delay"
                );
                *codes.entry("RESOURCE_EXHAUSTED").or_default() += 1;
                s.metadata().get("x-request-id").cloned()
            }
        };
        let id = id.unwrap_or_else(|| panic!("call {i}: no x-request-id"));
        assert_eq!(id.to_str().unwrap(), format!("burst-{i}"));
        assert!(ids.insert(id.to_str().unwrap().to_string()));
    }
    assert!(t0.elapsed() < Duration::from_secs(30));
    let ok = codes.get("OK").copied().unwrap_or(0);
    let refused = codes.get("RESOURCE_EXHAUSTED").copied().unwrap_or(0);
    assert_eq!(ok + refused, n, "{codes:?}");
    assert!(refused >= 1, "the burst never filled the queue: {codes:?}");
    assert!(ok >= QUEUE / 2, "too few admitted: {codes:?}");

    // Each answer counted once, with its code; nothing left in the engine.
    let after = parse_prometheus(&scrape(&server).await);
    assert_eq!(count(&after, "OK") - count(&before, "OK"), ok as f64);
    assert_eq!(
        count(&after, "RESOURCE_EXHAUSTED") - count(&before, "RESOURCE_EXHAUSTED"),
        refused as f64
    );
    let total = |m: &[PromSample]| -> f64 {
        m.iter()
            .filter(|s| s.name == "deft_requests_total")
            .map(|s| s.value)
            .sum()
    };
    assert_eq!(
        total(&after) - total(&before),
        n as f64,
        "other answers were counted"
    );
    let e = engine.lock().unwrap().clone().unwrap();
    assert_eq!(
        e.stats().queued.load(std::sync::atomic::Ordering::SeqCst),
        0
    );
    assert_eq!(
        prom_value(&after, "deft_requests_in_flight", &[]),
        Some(0.0)
    );
    // And the server still plans.
    let mut c2 = c.clone();
    assert!(
        c2.plan(plan_request(pb::Task::Unconstrained, 1, 99))
            .await
            .is_ok()
    );
    server.shutdown().await.unwrap();
}
