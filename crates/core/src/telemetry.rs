//! Every metric name the crate records, in one place (the engine in `diffusion`, the handlers in
//! `service`). The dashboards and alert rules in `deploy/` and the tests read these names: change
//! one only together with them.
//!
//! Naming: durations are histograms `deft_<subject>_duration_seconds` (older ones `…_seconds`), with a
//! counter `deft_<subject>s_total` beside them labelled with the result; gauges name what they count.
//! The Prometheus recorder, the descriptions and the `/metrics` endpoint are in `service::metrics`.

/// Histogram, label `method`: time to answer a gRPC request.
pub const REQUEST_DURATION_SECONDS: &str = "deft_request_duration_seconds";
/// Counter, labels `method`, `code`: gRPC requests answered.
pub const REQUESTS_TOTAL: &str = "deft_requests_total";
/// Gauge: gRPC requests being answered now.
pub const REQUESTS_IN_FLIGHT: &str = "deft_requests_in_flight";
/// Histogram, label `stage` (`queue`, `inference`, `postprocess`, `fallback`, `total`): the stages of
/// one Plan request.
pub const PLAN_DURATION_SECONDS: &str = "deft_plan_duration_seconds";
/// Counter, labels `planner`, `result` (`found`, `no_valid_trajectory`): Plan results.
pub const PLANS_TOTAL: &str = "deft_plans_total";
/// Counter, labels `strategy` (`cascade`, `deft_first`, `best`, `none`: a named planner), `planner`
/// (the one that answered: `deft`, `rrt_connect`, `cartesian`): Plan answers.
pub const PLAN_ANSWERS_TOTAL: &str = "deft_plan_answers_total";
/// Gauge: requests waiting for the engine.
pub const QUEUE_DEPTH: &str = "deft_queue_depth";
/// Histogram: time from submission until a request's first sample joined a batch.
pub const QUEUE_WAIT_SECONDS: &str = "deft_queue_wait_seconds";
/// Histogram: samples in one denoiser call.
pub const BATCH_SIZE: &str = "deft_batch_size";
/// Histogram: time of one denoising step over the batch (one denoiser call).
pub const DENOISER_RUN_SECONDS: &str = "deft_denoiser_run_seconds";
/// Gauge: samples in the engine's running batch.
pub const ENGINE_ACTIVE_SAMPLES: &str = "deft_engine_active_samples";
/// Gauge (the engine's counter, read at scrape): requests dropped because their caller left or their
/// deadline passed.
pub const ENGINE_DROPPED_REQUESTS: &str = "deft_engine_dropped_requests";
/// Gauge (the engine's counter, read at scrape): denoiser calls made.
pub const ENGINE_BATCHES: &str = "deft_engine_batches";
/// Gauge: 1 while the service is SERVING, 0 otherwise.
pub const READY: &str = "deft_ready";
/// Gauge: scenes in the scene store (PutScene).
pub const SCENES_STORED: &str = "deft_scenes_stored";
/// Counter, label `op` (`put`, `delete`): successful writes to the scene store.
pub const SCENE_WRITES_TOTAL: &str = "deft_scene_writes_total";
/// Gauge: 1 while the scene store answers (always 1 for the `memory` and `dir` stores), 0 while a
/// shared store cannot be reached.
pub const SCENE_STORE_UP: &str = "deft_scene_store_up";
/// Counter, label `op` (`get`, `put`, `delete`, `list`, `probe`): shared scene store operations that
/// failed (unreachable, no answer in time).
pub const SCENE_STORE_ERRORS_TOTAL: &str = "deft_scene_store_errors_total";
/// Counter, label `result` (`cached`: the replica's parsed copy was current, `fetched`: read and
/// parsed from the shared store, or not stored): stored-scene reads of the shared store.
pub const SCENE_LOOKUPS_TOTAL: &str = "deft_scene_lookups_total";
/// Counter, label `method` (`Plan`, `PlanSequence`): calls refused RESOURCE_EXHAUSTED because
/// `--max-plans-in-flight` plans were in flight.
pub const PLANS_REJECTED_TOTAL: &str = "deft_plans_rejected_total";

/// Every name above (for the tests that check the exposition).
pub const ALL: &[&str] = &[
    REQUEST_DURATION_SECONDS,
    REQUESTS_TOTAL,
    REQUESTS_IN_FLIGHT,
    PLAN_DURATION_SECONDS,
    PLANS_TOTAL,
    PLAN_ANSWERS_TOTAL,
    QUEUE_DEPTH,
    QUEUE_WAIT_SECONDS,
    BATCH_SIZE,
    DENOISER_RUN_SECONDS,
    ENGINE_ACTIVE_SAMPLES,
    ENGINE_DROPPED_REQUESTS,
    ENGINE_BATCHES,
    READY,
    SCENES_STORED,
    SCENE_WRITES_TOTAL,
    SCENE_STORE_UP,
    SCENE_STORE_ERRORS_TOTAL,
    SCENE_LOOKUPS_TOTAL,
    PLANS_REJECTED_TOTAL,
];

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_are_prefixed_distinct_and_follow_the_units_rule() {
        let mut seen = std::collections::BTreeSet::new();
        for n in ALL {
            assert!(n.starts_with("deft_"), "{n}");
            assert!(
                n.bytes().all(|b| b.is_ascii_lowercase() || b == b'_'),
                "{n}"
            );
            assert!(seen.insert(*n), "{n} twice");
        }
        for n in [REQUEST_DURATION_SECONDS, PLAN_DURATION_SECONDS] {
            assert!(n.ends_with("_duration_seconds"), "{n}");
        }
        for n in [
            REQUESTS_TOTAL,
            PLANS_TOTAL,
            PLAN_ANSWERS_TOTAL,
            SCENE_WRITES_TOTAL,
            SCENE_STORE_ERRORS_TOTAL,
            SCENE_LOOKUPS_TOTAL,
        ] {
            assert!(n.ends_with("s_total"), "{n}");
        }
    }
}
