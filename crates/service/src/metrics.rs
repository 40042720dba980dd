//! Prometheus metrics: the recorder behind the `metrics` facade (the engine records queue depth, queue
//! wait, batch size and denoiser run time through it), what the handlers record, the engine gauges
//! read at scrape time, and the `/metrics` HTTP endpoint. The names are [`deft_core::telemetry`]'s.
//!
//! | name | type | labels |
//! |---|---|---|
//! | `deft_request_duration_seconds` | histogram | `method` |
//! | `deft_requests_total` | counter | `method`, `code` |
//! | `deft_requests_in_flight` | gauge | |
//! | `deft_plan_duration_seconds` | histogram | `stage` (`queue`, `inference`, `postprocess`, `fallback`, `total`) |
//! | `deft_plans_total` | counter | `planner`, `result` (`found`, `no_valid_trajectory`) |
//! | `deft_queue_depth` | gauge | |
//! | `deft_queue_wait_seconds` | histogram | |
//! | `deft_batch_size` | histogram | |
//! | `deft_denoiser_run_seconds` | histogram | |
//! | `deft_engine_active_samples` | gauge | |
//! | `deft_engine_dropped_requests` | gauge (engine counter, read at scrape) | |
//! | `deft_engine_batches` | gauge (engine counter, read at scrape) | |
//! | `deft_ready` | gauge (1 when SERVING) | |

use super::auth::Tokens;
use deft_core::telemetry as name;
use deft_diffusion::engine::EngineStats;
use deft_planning::PlannedBy;
use deft_planning::{Strategy, Timings};
use metrics_exporter_prometheus::{BuildError, Matcher, PrometheusBuilder, PrometheusHandle};
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::{Arc, OnceLock};
use std::time::Duration;
use tokio::sync::watch;
use tokio::task::JoinHandle;
use tracing::Span;
use tracing::field::Empty;

/// Latency buckets (seconds) for the duration histograms.
pub const LATENCY_BUCKETS: &[f64] = &[
    0.0005, 0.001, 0.0025, 0.005, 0.01, 0.025, 0.05, 0.1, 0.25, 0.5, 1.0, 2.5, 5.0, 10.0, 30.0,
];
/// Buckets of `deft_batch_size`.
pub const BATCH_BUCKETS: &[f64] = &[1.0, 2.0, 4.0, 8.0, 16.0, 32.0, 64.0, 128.0, 256.0, 512.0];

/// Why the Prometheus recorder could not be installed (another recorder is installed, bad buckets).
#[derive(Debug, Clone, thiserror::Error)]
#[error("{0}")]
pub struct MetricsError(Arc<BuildError>);

static HANDLE: OnceLock<Result<PrometheusHandle, MetricsError>> = OnceLock::new();

/// Install the process-wide Prometheus recorder (once; later calls return the same handle).
pub fn install() -> Result<PrometheusHandle, MetricsError> {
    HANDLE
        .get_or_init(|| {
            let err = |e| MetricsError(Arc::new(e));
            let builder = PrometheusBuilder::new()
                .set_buckets(LATENCY_BUCKETS)
                .and_then(|b| {
                    b.set_buckets_for_metric(Matcher::Full(name::BATCH_SIZE.into()), BATCH_BUCKETS)
                })
                .map_err(err)?;
            let handle = builder.install_recorder().map_err(err)?;
            describe();
            Ok(handle)
        })
        .clone()
}

fn describe() {
    use metrics::{Unit, describe_counter, describe_gauge, describe_histogram};
    describe_histogram!(
        name::REQUEST_DURATION_SECONDS,
        Unit::Seconds,
        "Time to answer a gRPC request, by method"
    );
    describe_counter!(
        name::REQUESTS_TOTAL,
        "gRPC requests answered, by method and status code"
    );
    describe_gauge!(name::REQUESTS_IN_FLIGHT, "gRPC requests being answered");
    describe_histogram!(
        name::PLAN_DURATION_SECONDS,
        Unit::Seconds,
        "Time of the stages of a Plan request (queue, inference, postprocess, fallback, total)"
    );
    describe_counter!(
        name::PLANS_TOTAL,
        "Plan results, by the planner that produced them and the result"
    );
    describe_counter!(
        name::PLAN_ANSWERS_TOTAL,
        "Plan answers, by the strategy that ran (none: a named planner) and the planner that answered"
    );
    describe_gauge!(name::QUEUE_DEPTH, "Requests waiting for the engine");
    describe_histogram!(
        name::QUEUE_WAIT_SECONDS,
        Unit::Seconds,
        "Time from submission until a request's first sample joined a batch"
    );
    describe_histogram!(
        name::BATCH_SIZE,
        "Samples in one denoiser call (continuous batching)"
    );
    describe_histogram!(
        name::DENOISER_RUN_SECONDS,
        Unit::Seconds,
        "Time of one denoising step over the batch (one ONNX call)"
    );
    describe_gauge!(
        name::ENGINE_ACTIVE_SAMPLES,
        "Samples in the engine's running batch"
    );
    describe_gauge!(
        name::ENGINE_DROPPED_REQUESTS,
        "Requests the engine dropped because their caller left or their deadline passed (since start)"
    );
    describe_gauge!(
        name::ENGINE_BATCHES,
        "Denoiser calls the engine made (since start)"
    );
    describe_gauge!(name::READY, "1 while the service is SERVING, 0 otherwise");
    describe_gauge!(name::SCENES_STORED, "Scenes in the scene store");
    describe_counter!(
        name::SCENE_WRITES_TOTAL,
        "Successful writes to the scene store, by op (put, delete)"
    );
    describe_gauge!(
        name::SCENE_STORE_UP,
        "1 while the scene store answers, 0 while a shared store cannot be reached"
    );
    describe_counter!(
        name::SCENE_STORE_ERRORS_TOTAL,
        "Shared scene store operations that failed (unreachable, no answer in time), by op"
    );
    describe_counter!(
        name::SCENE_LOOKUPS_TOTAL,
        "Stored-scene reads of the shared store, by result (cached: the replica's copy was current; fetched)"
    );
    describe_counter!(
        name::PLANS_REJECTED_TOTAL,
        "Plan and PlanSequence calls refused because --max-plans-in-flight plans were in flight, by method"
    );
}

/// The span of one gRPC request. It declares the fields [`record_plan`] fills in.
pub fn request_span(method: &'static str, request_id: &str) -> Span {
    tracing::info_span!(
        "request",
        method,
        request_id = %request_id,
        planner = Empty,
        result = Empty,
        queue_s = Empty,
        inference_s = Empty,
        postprocess_s = Empty,
        fallback_s = Empty,
        total_s = Empty,
    )
}

/// Record one answered request.
pub fn record_request(method: &'static str, code: &'static str, elapsed: Duration) {
    metrics::histogram!(name::REQUEST_DURATION_SECONDS, "method" => method)
        .record(elapsed.as_secs_f64());
    metrics::counter!(name::REQUESTS_TOTAL, "method" => method, "code" => code).increment(1);
}

/// Record one Plan request's result and per-stage timings — the one place they are recorded, called
/// once per answered Plan request: in the request's span (fields `planner`, `result`, `queue_s`,
/// `inference_s`, `postprocess_s`, `fallback_s`, `total_s`), in `deft_plan_duration_seconds{stage}`
/// and in `deft_plans_total{planner, result}`.
pub fn record_plan(span: &Span, planner: &'static str, found: bool, timings: &Timings) {
    let result = if found {
        "found"
    } else {
        "no_valid_trajectory"
    };
    span.record("planner", planner);
    span.record("result", result);
    let stages = [
        ("queue", "queue_s", timings.queue),
        ("inference", "inference_s", timings.inference),
        ("postprocess", "postprocess_s", timings.postprocess),
        ("fallback", "fallback_s", timings.fallback),
        ("total", "total_s", timings.total),
    ];
    for (stage, field, d) in stages {
        span.record(field, d.as_secs_f64());
        metrics::histogram!(name::PLAN_DURATION_SECONDS, "stage" => stage).record(d.as_secs_f64());
    }
    metrics::counter!(name::PLANS_TOTAL, "planner" => planner, "result" => result).increment(1);
}

/// `deft_plan_answers_total{strategy, planner}`: one answered Plan, by the strategy that ran (`none`
/// when the request named a planner) and the planner whose trajectory was returned.
pub fn record_answer(strategy: Option<Strategy>, planner: PlannedBy) {
    let strategy = strategy.map_or("none", Strategy::as_str);
    metrics::counter!(name::PLAN_ANSWERS_TOTAL, "strategy" => strategy, "planner" => planner.as_str())
        .increment(1);
}

/// `deft_scenes_stored` (= `stored`) and `deft_scene_writes_total{op}` after a write to the scene
/// store (`op`: `put`, `delete`); `None` at start, which registers both counters at 0.
pub fn record_scene_write(op: Option<&'static str>, stored: usize) {
    metrics::gauge!(name::SCENES_STORED).set(stored as f64);
    for o in ["put", "delete"] {
        let n = u64::from(op == Some(o));
        metrics::counter!(name::SCENE_WRITES_TOTAL, "op" => o).increment(n);
    }
}

/// `deft_scene_store_up`: whether the scene store answers.
pub fn record_store_up(up: bool) {
    metrics::gauge!(name::SCENE_STORE_UP).set(if up { 1.0 } else { 0.0 });
}

/// `deft_scene_store_errors_total{op}`: one failed shared-store operation.
pub fn record_store_error(op: &'static str) {
    metrics::counter!(name::SCENE_STORE_ERRORS_TOTAL, "op" => op).increment(1);
}

/// `deft_scene_lookups_total{result}`: one stored-scene read of the shared store.
pub fn record_scene_lookup(cached: bool) {
    let result = if cached { "cached" } else { "fetched" };
    metrics::counter!(name::SCENE_LOOKUPS_TOTAL, "result" => result).increment(1);
}

/// Registers the scene store's series at start (the up gauge at 1, the counters at 0), so that a
/// scrape shows them before the first failure or read.
pub fn register_scene_store() {
    record_store_up(true);
    for op in ["get", "put", "delete", "list", "probe"] {
        metrics::counter!(name::SCENE_STORE_ERRORS_TOTAL, "op" => op).increment(0);
    }
    for result in ["cached", "fetched"] {
        metrics::counter!(name::SCENE_LOOKUPS_TOTAL, "result" => result).increment(0);
    }
}

/// Methods whose calls hold a plan permit (`--max-plans-in-flight`).
pub const PLAN_METHODS: [&str; 2] = ["Plan", "PlanSequence"];

/// `deft_plans_rejected_total{method}`: one call of `method` refused for want of a plan permit;
/// `None` at start, which registers the counter of every method at 0.
pub fn record_plan_rejected(method: Option<&'static str>) {
    for m in PLAN_METHODS {
        let n = u64::from(method == Some(m));
        metrics::counter!(name::PLANS_REJECTED_TOTAL, "method" => m).increment(n);
    }
}

/// `deft_ready`: 1 while serving.
pub fn set_ready(ready: bool) {
    metrics::gauge!(name::READY).set(if ready { 1.0 } else { 0.0 });
}

/// Counts a call as in flight while it lives. The gauge `deft_requests_in_flight` is published from
/// the count at scrape time ([`publish_in_flight`]): setting it here, on every change, let two calls
/// ending together write their values in the wrong order and leave a stale 1 behind.
pub struct InFlight<'a>(&'a AtomicUsize);

impl<'a> InFlight<'a> {
    pub fn new(count: &'a AtomicUsize) -> Self {
        count.fetch_add(1, Ordering::SeqCst);
        InFlight(count)
    }
}

impl Drop for InFlight<'_> {
    fn drop(&mut self) {
        self.0.fetch_sub(1, Ordering::SeqCst);
    }
}

/// `deft_requests_in_flight` from the live count (called by the `/metrics` handler).
pub fn publish_in_flight(count: &AtomicUsize) {
    metrics::gauge!(name::REQUESTS_IN_FLIGHT).set(count.load(Ordering::SeqCst) as f64);
}

/// The engine's counters as gauges (published at scrape time).
pub fn publish_engine_gauges(s: &EngineStats) {
    metrics::gauge!(name::ENGINE_ACTIVE_SAMPLES)
        .set(s.active_samples.load(Ordering::Relaxed) as f64);
    metrics::gauge!(name::ENGINE_DROPPED_REQUESTS).set(s.dropped.load(Ordering::Relaxed) as f64);
    metrics::gauge!(name::ENGINE_BATCHES).set(s.batches.load(Ordering::Relaxed) as f64);
    metrics::gauge!(name::QUEUE_DEPTH).set(s.queued.load(Ordering::SeqCst) as f64);
}

/// Serve `GET /metrics` on `listener` until `shutdown` turns true. `engine` gives the engine once it
/// is loaded; its counters are read at each scrape. With `tokens`, a scrape needs
/// `authorization: Bearer <one of them>` (401 without).
pub fn spawn_endpoint<F>(
    listener: tokio::net::TcpListener,
    handle: PrometheusHandle,
    publish_gauges: F,
    tokens: Option<Arc<Tokens>>,
    mut shutdown: watch::Receiver<bool>,
) -> JoinHandle<std::io::Result<()>>
where
    F: Fn() + Clone + Send + Sync + 'static,
{
    use axum::http::{StatusCode, header};
    use axum::response::IntoResponse;
    let app = axum::Router::new().route(
        "/metrics",
        axum::routing::get(move |headers: axum::http::HeaderMap| {
            let handle = handle.clone();
            let publish_gauges = publish_gauges.clone();
            let tokens = tokens.clone();
            async move {
                if let Some(t) = &tokens {
                    let given = headers.get(header::AUTHORIZATION).map(|v| v.as_bytes());
                    if let Err(why) = t.check_header(given) {
                        return (
                            StatusCode::UNAUTHORIZED,
                            [(header::WWW_AUTHENTICATE, "Bearer")],
                            format!("{why}\n"),
                        )
                            .into_response();
                    }
                }
                publish_gauges();
                handle.run_upkeep();
                (
                    [(
                        header::CONTENT_TYPE,
                        "text/plain; version=0.0.4; charset=utf-8",
                    )],
                    handle.render(),
                )
                    .into_response()
            }
        }),
    );
    tokio::spawn(async move {
        axum::serve(listener, app)
            .with_graceful_shutdown(async move {
                let _ = shutdown.wait_for(|v| *v).await;
            })
            .await
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::sync::Mutex;
    use tracing::field::{Field, Visit};
    use tracing_subscriber::layer::{Context, Layer, SubscriberExt};
    use tracing_subscriber::registry::LookupSpan;

    /// The fields recorded into spans after their creation: (field, value).
    #[derive(Clone, Default)]
    struct Recorded(Arc<Mutex<Vec<(String, String)>>>);

    impl Visit for Recorded {
        fn record_debug(&mut self, field: &Field, value: &dyn std::fmt::Debug) {
            if let Ok(mut v) = self.0.lock() {
                v.push((field.name().to_string(), format!("{value:?}")));
            }
        }
    }

    impl<S: tracing::Subscriber + for<'a> LookupSpan<'a>> Layer<S> for Recorded {
        fn on_record(
            &self,
            _: &tracing::span::Id,
            values: &tracing::span::Record<'_>,
            _: Context<'_, S>,
        ) {
            values.record(&mut self.clone());
        }
    }

    #[test]
    fn record_plan_fills_the_request_spans_fields() {
        let recorded = Recorded::default();
        let subscriber = tracing_subscriber::registry().with(recorded.clone());
        tracing::subscriber::with_default(subscriber, || {
            let span = request_span("Plan", "abc");
            let ms = Duration::from_millis;
            let timings = Timings {
                queue: ms(1),
                inference: ms(20),
                postprocess: ms(3),
                fallback: ms(0),
                total: ms(25),
                mean_batch: 2.0,
            };
            record_plan(&span, "deft", false, &timings);
        });
        let got = recorded.0.lock().unwrap().clone();
        let value = |f: &str| {
            got.iter()
                .find(|(k, _)| k == f)
                .map(|(_, v)| v.clone())
                .unwrap_or_else(|| panic!("{f} not recorded: {got:?}"))
        };
        assert_eq!(value("planner"), "\"deft\"");
        assert_eq!(value("result"), "\"no_valid_trajectory\"");
        assert_eq!(value("inference_s"), "0.02");
        assert_eq!(value("total_s"), "0.025");
        assert_eq!(value("fallback_s"), "0.0");
        assert_eq!(got.len(), 7, "{got:?}");
    }
}
