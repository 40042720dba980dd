//! `/metrics` on its own port: Prometheus text that parses, with the documented names, and counters
//! that move when requests are served.

use crate::common::*;
use deft::service::pb;

#[tokio::test]
async fn metrics_parse_and_move_with_traffic() {
    let _serial = crate::serial();
    let robot = robot();
    let (loader, _) = ort_loader(robot.clone(), 8, 16);
    let server = start(config(), robot, loader).await;
    wait_serving(&server).await;
    let before = parse_prometheus(&scrape(&server).await);
    let get = |m: &[PromSample], name: &str, labels: &[(&str, &str)]| {
        prom_value(m, name, labels).unwrap_or(0.0)
    };
    let ok_before = get(
        &before,
        "deft_requests_total",
        &[("method", "Plan"), ("code", "OK")],
    );
    let bad_before = get(
        &before,
        "deft_requests_total",
        &[("method", "Plan"), ("code", "INVALID_ARGUMENT")],
    );
    let found_before = get(
        &before,
        "deft_plans_total",
        &[("planner", "deft"), ("result", "found")],
    );
    let hist_before = get(
        &before,
        "deft_request_duration_seconds_count",
        &[("method", "Plan")],
    );
    let batches_before = get(&before, "deft_batch_size_count", &[]);

    let mut c = planner(&server).await;
    for i in 0..3 {
        c.plan(deft_first(plan_request(pb::Task::Unconstrained, 2, i)))
            .await
            .unwrap();
    }
    let _ = c
        .plan(plan_request(pb::Task::Unspecified, 2, 0))
        .await
        .unwrap_err();
    c.get_model_info(pb::GetModelInfoRequest {}).await.unwrap();

    let text = scrape(&server).await;
    let after = parse_prometheus(&text);
    assert_eq!(
        get(
            &after,
            "deft_requests_total",
            &[("method", "Plan"), ("code", "OK")]
        ) - ok_before,
        3.0
    );
    assert_eq!(
        get(
            &after,
            "deft_requests_total",
            &[("method", "Plan"), ("code", "INVALID_ARGUMENT")]
        ) - bad_before,
        1.0
    );
    assert_eq!(
        get(
            &after,
            "deft_plans_total",
            &[("planner", "deft"), ("result", "found")]
        ) - found_before,
        3.0
    );
    assert_eq!(
        get(
            &after,
            "deft_request_duration_seconds_count",
            &[("method", "Plan")]
        ) - hist_before,
        4.0
    );
    assert!(
        get(
            &after,
            "deft_requests_total",
            &[("method", "GetModelInfo"), ("code", "OK")]
        ) >= 1.0
    );
    assert!(get(&after, "deft_batch_size_count", &[]) > batches_before);
    assert_eq!(prom_value(&after, "deft_ready", &[]), Some(1.0));
    // Each answered Plan's stage timings, recorded once per request.
    for stage in ["queue", "inference", "postprocess", "fallback", "total"] {
        let count =
            |m: &[PromSample]| get(m, "deft_plan_duration_seconds_count", &[("stage", stage)]);
        assert_eq!(count(&after) - count(&before), 3.0, "{stage}");
    }
    // Answers by strategy and answering planner; a default (cascade) Plan answered by RRT-Connect.
    let answers = |m: &[PromSample], strategy: &str, planner: &str| {
        get(
            m,
            "deft_plan_answers_total",
            &[("strategy", strategy), ("planner", planner)],
        )
    };
    assert_eq!(
        answers(&after, "deft_first", "deft") - answers(&before, "deft_first", "deft"),
        3.0
    );
    let r = c
        .plan(plan_request(pb::Task::Unconstrained, 2, 9))
        .await
        .unwrap()
        .into_inner();
    assert_eq!(r.planner, "rrt_connect");
    let later = parse_prometheus(&scrape(&server).await);
    assert_eq!(
        answers(&later, "cascade", "rrt_connect") - answers(&after, "cascade", "rrt_connect"),
        1.0
    );
    // Every name the crate records is exported (the literals in this test pin their spelling).
    for name in deft::telemetry::ALL {
        assert!(text.contains(&format!("# TYPE {name} ")), "{name} missing");
    }
    // Every documented family is there, histograms with buckets.
    for h in [
        "deft_request_duration_seconds",
        "deft_queue_wait_seconds",
        "deft_batch_size",
        "deft_denoiser_run_seconds",
    ] {
        assert!(
            text.contains(&format!("# TYPE {h} histogram")),
            "{h} is not a histogram"
        );
        assert!(
            after.iter().any(|s| s.name == format!("{h}_bucket")),
            "{h} has no buckets"
        );
    }
    for g in [
        "deft_queue_depth",
        "deft_requests_in_flight",
        "deft_engine_active_samples",
    ] {
        assert!(text.contains(&format!("# TYPE {g} gauge")), "{g} missing");
    }
    assert!(text.contains("# TYPE deft_requests_total counter"));
    assert!(text.contains("# TYPE deft_plans_total counter"));
}

#[test]
fn the_parser_rejects_malformed_text() {
    let _serial = crate::serial();
    // The check above is only as good as the parser: it must fail on broken exposition.
    for bad in [
        "deft_x 1\n",                                // no TYPE
        "# TYPE deft_x counter\ndeft_x{a=\"1\" 1\n", // unclosed labels
        "# TYPE deft_x counter\ndeft_x one\n",       // bad value
        "# TYPE deft_h histogram\ndeft_h_bucket{le=\"1\"} 5\ndeft_h_bucket{le=\"+Inf\"} 3\n", // not cumulative
        "# TYPE deft_h histogram\ndeft_h_bucket{le=\"1\"} 5\n", // no +Inf
    ] {
        let r = std::panic::catch_unwind(|| parse_prometheus(bad));
        assert!(r.is_err(), "accepted: {bad:?}");
    }
    let ok = parse_prometheus(
        "# HELP deft_x x\n# TYPE deft_x counter\ndeft_x{a=\"q\\\"z\",b=\"2\"} 3\n",
    );
    assert_eq!(ok[0].labels["a"], "q\"z");
    assert_eq!(ok[0].value, 3.0);
}
