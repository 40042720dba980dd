//! The service's integration tests that may run side by side: real servers on 127.0.0.1:0 over real
//! gRPC. One test binary for all of them (each test binary links the whole crate and tonic's client and
//! server code: twelve binaries cost CI about three minutes of compiling and linking on two cores).
//! Tests that compare process-wide metrics exactly live in `tests/service_serial/`.

#[path = "../common/mod.rs"]
mod common;

mod goals;
mod grpc;
mod limits;
mod meshes;
mod scene_sequences;
mod scenes;
mod shared_scenes;
mod sigterm_busy;
mod timing;
mod tls;
mod trust;
mod trust_two;
mod validate_bounds;
