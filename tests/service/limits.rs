//! Back-pressure and deadlines through the real server, with a slow fake denoiser so that the timing
//! is controlled (the mechanism under test is the service and the engine, not the model).

use crate::common::*;
use deft::diffusion::EngineConfig;
use deft::service::pb;
use std::sync::atomic::Ordering;
use std::time::{Duration, Instant};
use tonic::Code;

#[tokio::test]
async fn a_full_queue_is_answered_resource_exhausted_at_once() {
    let robot = robot();
    // One sample at a time, one waiting: 20 ms × 30 steps = 0.6 s per request.
    let (loader, engine, _) = slow_loader(
        robot.clone(),
        Duration::from_millis(20),
        30,
        EngineConfig {
            max_batch: 1,
            queue_capacity: 1,
        },
    );
    let server = start(config(), robot, loader).await;
    wait_serving(&server).await;
    let c = planner(&server).await;
    let e = engine.lock().unwrap().clone().unwrap();
    let mut running = Vec::new();
    // One running, then one waiting (submitted one after the other so that neither races the other).
    for (i, want) in [(0u64, (1, 0)), (1, (1, 1))] {
        let mut c = c.clone();
        running.push(tokio::spawn(async move {
            c.plan(deft_first(plan_request(pb::Task::Unconstrained, 1, i)))
                .await
        }));
        let t0 = Instant::now();
        loop {
            let now = (
                e.stats().active_samples.load(Ordering::SeqCst),
                e.stats().queued.load(Ordering::SeqCst),
            );
            if now == want {
                break;
            }
            assert!(
                t0.elapsed() < Duration::from_secs(5),
                "the engine never reached (active, queued) = {want:?}: {now:?}"
            );
            tokio::time::sleep(Duration::from_millis(1)).await;
        }
    }
    let mut c2 = c.clone();
    let t = Instant::now();
    let s = c2
        .plan(deft_first(plan_request(pb::Task::Unconstrained, 1, 9)))
        .await
        .unwrap_err();
    assert_eq!(s.code(), Code::ResourceExhausted, "{s:?}");
    assert!(
        t.elapsed() < Duration::from_secs(1),
        "refusal took {:?}",
        t.elapsed()
    );
    use tonic_types::StatusExt;
    assert!(s.get_details_retry_info().is_some(), "RetryInfo detail");
    // The accepted ones still finish.
    for r in running {
        assert!(r.await.unwrap().is_ok());
    }
}

#[tokio::test]
async fn a_short_deadline_is_deadline_exceeded_and_the_engine_drops_the_work() {
    let robot = robot();
    // 5 ms × 100 steps = 0.5 s per request, far beyond the 80 ms deadline.
    let (loader, engine, calls) = slow_loader(
        robot.clone(),
        Duration::from_millis(5),
        100,
        EngineConfig {
            max_batch: 16,
            queue_capacity: 8,
        },
    );
    let server = start(config(), robot, loader).await;
    wait_serving(&server).await;
    let e = engine.lock().unwrap().clone().unwrap();
    let dropped_before = e.stats().dropped.load(Ordering::SeqCst);
    let calls_before = calls.load(Ordering::SeqCst);
    let mut c = planner(&server).await;
    let mut req = tonic::Request::new(deft_first(plan_request(pb::Task::Unconstrained, 4, 1)));
    req.set_timeout(Duration::from_millis(80));
    let t = Instant::now();
    let s = c.plan(req).await.unwrap_err();
    let took = t.elapsed();
    assert_eq!(s.code(), Code::DeadlineExceeded, "{s:?}");
    assert!(took < Duration::from_secs(2), "answered after {took:?}");
    // The engine let the samples go: the batch empties and the denoiser stops being called long
    // before the 100 steps the request would have taken.
    let t0 = Instant::now();
    while e.stats().active_samples.load(Ordering::SeqCst) != 0 {
        assert!(
            t0.elapsed() < Duration::from_secs(2),
            "samples stayed in the batch"
        );
        tokio::time::sleep(Duration::from_millis(2)).await;
    }
    assert!(
        e.stats().dropped.load(Ordering::SeqCst) > dropped_before,
        "no drop counted"
    );
    let after = calls.load(Ordering::SeqCst);
    tokio::time::sleep(Duration::from_millis(60)).await;
    assert_eq!(
        calls.load(Ordering::SeqCst),
        after,
        "the engine kept working for a caller who left"
    );
    assert!(
        after - calls_before < 50,
        "the engine ran {} of the request's 100 steps",
        after - calls_before
    );
    // And the metrics say so.
    let m = parse_prometheus(&scrape(&server).await);
    assert!(prom_value(&m, "deft_engine_dropped_requests", &[]).unwrap() >= 1.0);
    assert!(
        prom_value(
            &m,
            "deft_requests_total",
            &[("method", "Plan"), ("code", "DEADLINE_EXCEEDED")]
        )
        .unwrap()
            >= 1.0
    );
    // A generous deadline still succeeds.
    let mut req = tonic::Request::new(deft_first(plan_request(pb::Task::Unconstrained, 1, 1)));
    req.set_timeout(Duration::from_secs(10));
    assert!(c.plan(req).await.is_ok());
}

#[tokio::test]
async fn a_client_that_hangs_up_frees_the_engine() {
    let robot = robot();
    let (loader, engine, calls) = slow_loader(
        robot.clone(),
        Duration::from_millis(10),
        100,
        EngineConfig {
            max_batch: 16,
            queue_capacity: 8,
        },
    );
    let server = start(config(), robot, loader).await;
    wait_serving(&server).await;
    let e = engine.lock().unwrap().clone().unwrap();
    let calls_before = calls.load(Ordering::SeqCst);
    let mut c = planner(&server).await;
    let call = tokio::spawn(async move {
        c.plan(deft_first(plan_request(pb::Task::Unconstrained, 4, 1)))
            .await
    });
    let t0 = Instant::now();
    while e.stats().active_samples.load(Ordering::SeqCst) != 4 {
        assert!(t0.elapsed() < Duration::from_secs(5));
        tokio::time::sleep(Duration::from_millis(2)).await;
    }
    call.abort(); // the client goes away (its stream is reset)
    while e.stats().active_samples.load(Ordering::SeqCst) != 0 {
        assert!(
            t0.elapsed() < Duration::from_secs(5),
            "abandoned samples kept running"
        );
        tokio::time::sleep(Duration::from_millis(2)).await;
    }
    assert!(calls.load(Ordering::SeqCst) - calls_before < 100);
}
