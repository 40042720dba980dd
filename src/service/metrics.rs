//! Prometheus metrics: the recorder behind the `metrics` facade (the engine records queue depth, queue
//! wait, batch size and denoiser run time through it) and the `/metrics` HTTP endpoint.
//!
//! | name | type | labels |
//! |---|---|---|
//! | `deft_request_duration_seconds` | histogram | `method` |
//! | `deft_requests_total` | counter | `method`, `code` |
//! | `deft_requests_in_flight` | gauge | |
//! | `deft_plans_total` | counter | `planner`, `result` (`found`, `no_valid_trajectory`) |
//! | `deft_queue_depth` | gauge | |
//! | `deft_queue_wait_seconds` | histogram | |
//! | `deft_batch_size` | histogram | |
//! | `deft_denoiser_run_seconds` | histogram | |
//! | `deft_engine_active_samples` | gauge | |
//! | `deft_engine_dropped_requests` | gauge (engine counter, read at scrape) | |
//! | `deft_engine_batches` | gauge (engine counter, read at scrape) | |
//! | `deft_ready` | gauge (1 when SERVING) | |

use metrics_exporter_prometheus::{Matcher, PrometheusBuilder, PrometheusHandle};
use std::sync::OnceLock;
use std::time::Duration;

/// Latency buckets (seconds) for the duration histograms.
pub const LATENCY_BUCKETS: &[f64] = &[
    0.0005, 0.001, 0.0025, 0.005, 0.01, 0.025, 0.05, 0.1, 0.25, 0.5, 1.0, 2.5, 5.0, 10.0, 30.0,
];
/// Buckets of `deft_batch_size`.
pub const BATCH_BUCKETS: &[f64] = &[1.0, 2.0, 4.0, 8.0, 16.0, 32.0, 64.0, 128.0, 256.0, 512.0];

static HANDLE: OnceLock<Result<PrometheusHandle, String>> = OnceLock::new();

/// Install the process-wide Prometheus recorder (once; later calls return the same handle).
pub fn install() -> Result<PrometheusHandle, String> {
    HANDLE
        .get_or_init(|| {
            let builder = PrometheusBuilder::new()
                .set_buckets(LATENCY_BUCKETS)
                .and_then(|b| {
                    b.set_buckets_for_metric(Matcher::Full("deft_batch_size".into()), BATCH_BUCKETS)
                })
                .map_err(|e| e.to_string())?;
            let handle = builder.install_recorder().map_err(|e| e.to_string())?;
            describe();
            Ok(handle)
        })
        .clone()
}

fn describe() {
    use metrics::{Unit, describe_counter, describe_gauge, describe_histogram};
    describe_histogram!(
        "deft_request_duration_seconds",
        Unit::Seconds,
        "Time to answer a gRPC request, by method"
    );
    describe_counter!(
        "deft_requests_total",
        "gRPC requests answered, by method and status code"
    );
    describe_gauge!("deft_requests_in_flight", "gRPC requests being answered");
    describe_counter!(
        "deft_plans_total",
        "Plan results, by the planner that produced them and the result"
    );
    describe_gauge!("deft_queue_depth", "Requests waiting for the engine");
    describe_histogram!(
        "deft_queue_wait_seconds",
        Unit::Seconds,
        "Time from submission until a request's first sample joined a batch"
    );
    describe_histogram!(
        "deft_batch_size",
        "Samples in one denoiser call (continuous batching)"
    );
    describe_histogram!(
        "deft_denoiser_run_seconds",
        Unit::Seconds,
        "Time of one denoising step over the batch (one ONNX call)"
    );
    describe_gauge!(
        "deft_engine_active_samples",
        "Samples in the engine's running batch"
    );
    describe_gauge!(
        "deft_engine_dropped_requests",
        "Requests the engine dropped because their caller left or their deadline passed (since start)"
    );
    describe_gauge!(
        "deft_engine_batches",
        "Denoiser calls the engine made (since start)"
    );
    describe_gauge!("deft_ready", "1 while the service is SERVING, 0 otherwise");
}

/// Record one answered request.
pub fn record_request(method: &'static str, code: &'static str, elapsed: Duration) {
    metrics::histogram!("deft_request_duration_seconds", "method" => method)
        .record(elapsed.as_secs_f64());
    metrics::counter!("deft_requests_total", "method" => method, "code" => code).increment(1);
}

/// Record one plan result.
pub fn record_plan(planner: &'static str, found: bool) {
    let result = if found {
        "found"
    } else {
        "no_valid_trajectory"
    };
    metrics::counter!("deft_plans_total", "planner" => planner, "result" => result).increment(1);
}
