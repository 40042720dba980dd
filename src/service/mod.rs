//! The gRPC service (`deft.v1.Planner`): handlers, proto ↔ domain conversions, the one error → status
//! mapping, health, metrics, configuration and the server itself.

/// The generated code of `proto/deft/v1/planner.proto` (messages, client and server).
#[allow(clippy::all, missing_docs)]
pub mod pb {
    tonic::include_proto!("deft.v1");

    /// The encoded file descriptor set of `deft.v1` (and its imports), for the reflection service.
    pub const FILE_DESCRIPTOR_SET: &[u8] =
        include_bytes!(concat!(env!("OUT_DIR"), "/deft_v1_descriptor.bin"));
}

pub mod backend;
pub mod config;
pub mod convert;
pub mod error;
pub mod health;
pub mod metrics;
pub mod server;

pub use config::ServeConfig;
pub use error::{ServiceError, Violation};
pub use server::{Loaded, Loader, RunningServer, ServeError, ShutdownHandle, model_loader, start};
