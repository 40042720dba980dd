//! `deft serve` configuration: command-line flags, each with a `DEFT_*` environment fallback.

use std::net::SocketAddr;
use std::path::PathBuf;

/// How to run the planning service. Every flag can also be set through the environment variable
/// named in its help (the flag wins).
#[derive(Debug, Clone, clap::Args)]
pub struct ServeConfig {
    /// gRPC listen address (port 0: any free port).
    #[arg(long, env = "DEFT_LISTEN", default_value = "0.0.0.0:50051")]
    pub listen: SocketAddr,
    /// Prometheus metrics listen address (HTTP, GET /metrics), or `off`.
    #[arg(long, env = "DEFT_METRICS_LISTEN", default_value = "0.0.0.0:9090")]
    pub metrics_listen: MetricsListen,
    /// Model card of the denoiser (the ONNX file is resolved next to it).
    #[arg(long, env = "DEFT_MODEL", default_value = "models/deft-panda.json")]
    pub model: PathBuf,
    /// Most samples in one denoiser call (the engine's batch).
    #[arg(long, env = "DEFT_MAX_BATCH", default_value_t = 64)]
    pub max_batch: usize,
    /// Most requests waiting for the engine; beyond it Plan answers RESOURCE_EXHAUSTED at once.
    #[arg(long, env = "DEFT_QUEUE_CAPACITY", default_value_t = 256)]
    pub queue_capacity: usize,
    /// ONNX Runtime intra-op threads (0: one per available core).
    #[arg(long, env = "DEFT_INTRA_THREADS", default_value_t = 0)]
    pub intra_threads: usize,
    /// Denoising steps (default: the model card's).
    #[arg(long, env = "DEFT_STEPS")]
    pub steps: Option<usize>,
    /// Samples per Plan request when the request does not say.
    #[arg(long, env = "DEFT_DEFAULT_SAMPLES", default_value_t = super::convert::DEFAULT_SAMPLES)]
    pub default_samples: usize,
    /// Run the denoiser on CUDA (needs a build with the `cuda` feature and the onnxruntime-gpu wheel).
    #[arg(long, env = "DEFT_CUDA")]
    pub cuda: bool,
    /// Log JSON lines instead of text (filter with RUST_LOG, default `info`).
    #[arg(long, env = "DEFT_LOG_JSON")]
    pub log_json: bool,
    /// Largest request or response message in bytes.
    #[arg(long, env = "DEFT_MAX_MESSAGE_BYTES", default_value_t = 4 * 1024 * 1024)]
    pub max_message_bytes: usize,
    /// Grace period on SIGTERM/SIGINT: in-flight requests get this long to finish.
    #[arg(long, env = "DEFT_DRAIN_SECONDS", default_value_t = 20.0)]
    pub drain_seconds: f64,
    /// TLS certificate chain (PEM); with --tls-key, the server speaks TLS only.
    #[arg(long, env = "DEFT_TLS_CERT", requires = "tls_key")]
    pub tls_cert: Option<PathBuf>,
    /// TLS private key (PEM).
    #[arg(long, env = "DEFT_TLS_KEY", requires = "tls_cert")]
    pub tls_key: Option<PathBuf>,
    /// CA bundle (PEM) for client certificates: set it for mutual TLS (clients must present one).
    #[arg(long, env = "DEFT_TLS_CLIENT_CA", requires = "tls_cert")]
    pub tls_client_ca: Option<PathBuf>,
}

/// The metrics listener: an address, or off.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct MetricsListen(pub Option<SocketAddr>);

impl std::str::FromStr for MetricsListen {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "off" | "none" | "" => Ok(MetricsListen(None)),
            a => a
                .parse()
                .map(|a| MetricsListen(Some(a)))
                .map_err(|e| format!("`{a}` is not an address (host:port) or `off`: {e}")),
        }
    }
}

impl ServeConfig {
    /// Defaults for an in-process server on loopback ephemeral ports (tests, benchmarks).
    pub fn local(model: PathBuf) -> Self {
        ServeConfig {
            listen: SocketAddr::from(([127, 0, 0, 1], 0)),
            metrics_listen: MetricsListen(Some(SocketAddr::from(([127, 0, 0, 1], 0)))),
            model,
            max_batch: 64,
            queue_capacity: 256,
            intra_threads: 1,
            steps: None,
            default_samples: super::convert::DEFAULT_SAMPLES,
            cuda: false,
            log_json: false,
            max_message_bytes: 4 * 1024 * 1024,
            drain_seconds: 5.0,
            tls_cert: None,
            tls_key: None,
            tls_client_ca: None,
        }
    }

    /// Check values clap cannot (ranges).
    pub fn check(&self) -> Result<(), String> {
        if self.max_batch == 0 {
            return Err("--max-batch must be at least 1".into());
        }
        if self.queue_capacity == 0 {
            return Err("--queue-capacity must be at least 1".into());
        }
        if self.default_samples == 0
            || self.default_samples > crate::diffusion::engine::MAX_SAMPLES_PER_REQUEST
        {
            return Err(format!(
                "--default-samples must be in 1..={}",
                crate::diffusion::engine::MAX_SAMPLES_PER_REQUEST
            ));
        }
        if self.steps == Some(0) {
            return Err("--steps must be at least 1".into());
        }
        if !(self.drain_seconds.is_finite() && self.drain_seconds >= 0.0) {
            return Err("--drain-seconds must be a non-negative number".into());
        }
        if self.max_message_bytes < 1024 {
            return Err("--max-message-bytes must be at least 1024".into());
        }
        Ok(())
    }
}
