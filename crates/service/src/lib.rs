//! The gRPC service (`deft.v1.Planner`): the handlers (`handlers/`, one file per RPC), proto ↔ domain
//! conversions (`convert*.rs`, a request's options in `options.rs`), the one error → status mapping,
//! the backend seam, the lifecycle (`server.rs`) and health, metrics, configuration and model
//! loading.

/// The generated code of `proto/deft/v1/planner.proto` (messages, client and server).
#[allow(clippy::all, missing_docs)]
pub mod pb {
    tonic::include_proto!("deft.v1");

    /// The encoded file descriptor set of `deft.v1` (and its imports), for the reflection service.
    pub const FILE_DESCRIPTOR_SET: &[u8] =
        include_bytes!(concat!(env!("OUT_DIR"), "/deft_v1_descriptor.bin"));
}

pub mod auth;
pub mod backend;
pub mod cert_validity;
pub mod config;
pub mod convert;
pub mod convert_base;
pub mod convert_failure;
pub mod convert_goal;
pub mod convert_padding;
pub mod convert_pose;
pub mod convert_problem;
pub mod convert_scaling;
pub mod convert_scene;
pub mod convert_sequence;
pub mod error;
pub mod guard;
pub mod handlers;
pub mod health;
pub mod loader;
pub mod metrics;
pub mod options;
pub mod scenes;
pub mod server;

pub use auth::{AuthError, Tokens};
pub use config::{ConfigError, ServeConfig, TlsError};
pub use error::{ServiceError, Violation};
pub use loader::{LoadError, Loaded, Loader, model_loader};
pub use server::{BoxFuture, RunningServer, ServeError, ShutdownHandle, start};
