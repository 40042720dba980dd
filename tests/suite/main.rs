//! The integration tests that keep no process-wide state of their own, in one binary: each test binary
//! links the whole workspace and tonic, ONNX Runtime's loader and the rest, so one binary instead of
//! fourteen saves minutes of CI on two cores — add a module here rather than a new file under `tests/`.
//! Beside it: `tests/service/` (the gRPC service's tests), `tests/service_serial/` (those that compare
//! process-wide metrics, one at a time) and `tests/engine_spans.rs` (installs a global tracing
//! subscriber).

#[path = "../common/mod.rs"]
mod common;
#[path = "../eval_support/mod.rs"]
mod eval_support;

mod cli_plan;
mod cli_validate;
mod engine;
mod eval_cli;
mod eval_draws;
mod eval_ood;
mod eval_shipped_xi;
mod gen_data;
mod golden_sampler;
mod layers;
mod one_sided_census;
mod planner;
mod serve_load_failure;
mod timing_validate;
