//! `deft serve` configuration: command-line flags, each with a `DEFT_*` environment fallback.

use rustls::pki_types::pem::PemObject;
use rustls::pki_types::{CertificateDer, PrivateKeyDer};
use std::net::SocketAddr;
use std::path::{Path, PathBuf};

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
    /// Most Validate calls sweeping at once (0: one per available core); beyond it Validate answers
    /// RESOURCE_EXHAUSTED with RetryInfo at once.
    #[arg(long, env = "DEFT_VALIDATE_CONCURRENCY", default_value_t = 0)]
    pub validate_concurrency: usize,
    /// Most Plan and PlanSequence calls planning at once, every planner included (0: one per available
    /// core); beyond it they are answered RESOURCE_EXHAUSTED with RetryInfo at once. Raise it
    /// for DEFT-first traffic, whose calls wait on the engine's batches rather than a core.
    #[arg(long, env = "DEFT_MAX_PLANS_IN_FLIGHT", default_value_t = 0)]
    pub max_plans_in_flight: usize,
    /// Most configurations (waypoints and interpolated ones) one Validate call may sweep; a longer
    /// one is refused with INVALID_ARGUMENT giving the count, before any work.
    #[arg(long, env = "DEFT_VALIDATE_MAX_CONFIGURATIONS", default_value_t = deft_core::validate::MAX_CONFIGURATIONS)]
    pub validate_max_configurations: usize,
    /// CPU seconds one Validate call's configuration sweeps may spend (a configuration
    /// costs up to 40 times more where the arm folds into itself); a call that needs more is stopped
    /// and refused with INVALID_ARGUMENT naming `trajectory.points`, with the counts.
    #[arg(long, env = "DEFT_VALIDATE_WORK_BUDGET_SECONDS", default_value_t = deft_core::validate::WORK_BUDGET.as_secs_f64())]
    pub validate_work_budget_seconds: f64,
    /// TLS certificate chain (PEM); with --tls-key, the server speaks TLS only.
    #[arg(long, env = "DEFT_TLS_CERT", requires = "tls_key")]
    pub tls_cert: Option<PathBuf>,
    /// TLS private key (PEM).
    #[arg(long, env = "DEFT_TLS_KEY", requires = "tls_cert")]
    pub tls_key: Option<PathBuf>,
    /// CA bundle (PEM) for client certificates: set it for mutual TLS (clients must present one).
    #[arg(long, env = "DEFT_TLS_CLIENT_CA", requires = "tls_cert")]
    pub tls_client_ca: Option<PathBuf>,
    /// Bearer tokens, one per line (`#` comments): Planner calls without `authorization: Bearer
    /// <one of them>` are answered UNAUTHENTICATED. Health and reflection stay open.
    #[arg(long, env = "DEFT_AUTH_TOKEN_FILE")]
    pub auth_token_file: Option<PathBuf>,
    /// Require one of the --auth-token-file tokens on GET /metrics too (401 without). Otherwise keep
    /// the metrics port private, e.g. `--metrics-listen 127.0.0.1:9090` (localhost only).
    #[arg(long, env = "DEFT_METRICS_REQUIRE_TOKEN", requires = "auth_token_file")]
    pub metrics_require_token: bool,
    /// Metres added to the covering sphere model in the environment checks (floor) of every Plan and
    /// Validate that does not set `robot_padding` itself, in [0, 0.1].
    #[arg(long, env = "DEFT_ROBOT_PADDING", default_value_t = 0.0)]
    pub robot_padding: f64,
    /// The fraction of ξ's velocity ranges a Plan or Validate that does not set
    /// `max_velocity_scaling_factor` uses, in (0, 1] (MoveIt's default_velocity_scaling_factor).
    #[arg(long, env = "DEFT_MAX_VELOCITY_SCALING_FACTOR", default_value_t = 1.0)]
    pub max_velocity_scaling_factor: f64,
    /// The same for the nominal acceleration limits, in (0, 1].
    #[arg(
        long,
        env = "DEFT_MAX_ACCELERATION_SCALING_FACTOR",
        default_value_t = 1.0
    )]
    pub max_acceleration_scaling_factor: f64,
    /// The same for the nominal jerk limits, in (0, 1].
    #[arg(long, env = "DEFT_MAX_JERK_SCALING_FACTOR", default_value_t = 1.0)]
    pub max_jerk_scaling_factor: f64,
    /// Directory of the stored scenes (PutScene): one `<id>.json` per scene, written atomically,
    /// loaded at start (created when missing). Not set: stored scenes live in memory only and are lost
    /// when the server stops.
    #[arg(long, env = "DEFT_SCENE_DIR")]
    pub scene_dir: Option<PathBuf>,
    /// The scene store (`--scene-store memory | dir | redis` and the shared store's address).
    #[command(flatten)]
    pub scene_store: crate::scenes::config::SceneStoreFlags,
}

/// The metrics listener: an address, or off.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct MetricsListen(pub Option<SocketAddr>);

/// A `--metrics-listen` value that is neither an address nor `off`.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("`{text}` is not an address (host:port) or `off`: {source}")]
pub struct MetricsListenError {
    pub text: String,
    pub source: std::net::AddrParseError,
}

impl std::str::FromStr for MetricsListen {
    type Err = MetricsListenError;
    fn from_str(s: &str) -> Result<Self, MetricsListenError> {
        match s {
            "off" | "none" | "" => Ok(MetricsListen(None)),
            a => a
                .parse()
                .map(|a| MetricsListen(Some(a)))
                .map_err(|source| MetricsListenError {
                    text: a.to_string(),
                    source,
                }),
        }
    }
}

/// A flag value clap cannot check (ranges).
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ConfigError {
    #[error("--max-batch must be at least 1")]
    MaxBatchZero,
    #[error("--queue-capacity must be at least 1")]
    QueueCapacityZero,
    #[error("--default-samples must be in 1..={max}")]
    DefaultSamplesOutOfRange { samples: usize, max: usize },
    #[error("--steps must be at least 1")]
    StepsZero,
    #[error("--drain-seconds must be a non-negative number")]
    DrainSeconds { seconds: f64 },
    #[error(
        "--validate-work-budget-seconds must be a number of seconds in (0, 3600], got {seconds}"
    )]
    WorkBudget { seconds: f64 },
    #[error("--max-message-bytes must be at least {min}")]
    MaxMessageBytes { bytes: usize, min: usize },
    #[error("--metrics-require-token needs --auth-token-file")]
    MetricsTokenWithoutTokens,
    #[error("--robot-padding is {padding} m, must be a finite number in [0, {max}] m")]
    RobotPadding { padding: f64, max: f64 },
    #[error("--{} is {value}, must be in (0, 1]", .field.replace('_', "-"))]
    Scaling { field: &'static str, value: f64 },
}

/// Why the TLS settings cannot be used: each names the file and what is wrong with it.
#[derive(Debug, thiserror::Error)]
pub enum TlsError {
    #[error("--tls-cert and --tls-key go together (and --tls-client-ca needs both)")]
    Unpaired,
    #[error("cannot read {}: {source}", path.display())]
    Read {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("{}: not valid PEM: {reason}", path.display())]
    BadPem { path: PathBuf, reason: String },
    #[error("{}: no PEM certificate (`-----BEGIN CERTIFICATE-----`) in it", path.display())]
    NoCertificate { path: PathBuf },
    #[error(
        "{}: no PEM private key (`-----BEGIN PRIVATE KEY-----`, PKCS#8, PKCS#1 or SEC1) in it",
        path.display()
    )]
    NoKey { path: PathBuf },
    #[error(
        "{}: the private key is encrypted (a passphrase-protected PEM); the server needs it unencrypted (`openssl pkey -in KEY -out KEY.plain`, then keep that file private)",
        path.display()
    )]
    EncryptedKey { path: PathBuf },
    #[error("{}: the private key cannot be used: {reason}", path.display())]
    BadKey { path: PathBuf, reason: String },
    #[error(
        "the private key {} does not match the certificate {} (its public key is another one)",
        key.display(),
        cert.display()
    )]
    KeyMismatch { cert: PathBuf, key: PathBuf },
    #[error(
        "{}: the certificate expired on {} (valid from {} to {}; now {})",
        path.display(),
        super::cert_validity::format_utc(*not_after),
        super::cert_validity::format_utc(*not_before),
        super::cert_validity::format_utc(*not_after),
        super::cert_validity::format_utc(*now)
    )]
    Expired {
        path: PathBuf,
        not_before: i64,
        not_after: i64,
        now: i64,
    },
    #[error(
        "{}: the certificate is not valid yet (valid from {} to {}; now {})",
        path.display(),
        super::cert_validity::format_utc(*not_before),
        super::cert_validity::format_utc(*not_after),
        super::cert_validity::format_utc(*now)
    )]
    NotYetValid {
        path: PathBuf,
        not_before: i64,
        not_after: i64,
        now: i64,
    },
    #[error("{}", chain(.0))]
    Transport(#[from] tonic::transport::Error),
}

/// A server certificate expiring within this many seconds is logged as a warning at start.
pub const CERT_WARN_BEFORE_S: i64 = 30 * 86_400;

/// Check the validity period of the first certificate of `path` at `now` (Unix seconds): an error
/// when it has expired or is not valid yet; the period when it can be read (`None`: not readable by
/// our small DER reader, left to the handshake).
pub fn check_certificate_validity(
    path: &Path,
    chain: &[CertificateDer<'_>],
    now: i64,
) -> Result<Option<super::cert_validity::Validity>, TlsError> {
    let Some(v) = chain
        .first()
        .and_then(|c| super::cert_validity::validity(c.as_ref()))
    else {
        return Ok(None);
    };
    let (not_before, not_after) = (v.not_before, v.not_after);
    let path = path.to_path_buf();
    if now > not_after {
        return Err(TlsError::Expired {
            path,
            not_before,
            not_after,
            now,
        });
    }
    if now < not_before {
        return Err(TlsError::NotYetValid {
            path,
            not_before,
            not_after,
            now,
        });
    }
    Ok(Some(v))
}

/// An error and its sources, `: `-separated (tonic's transport error says only "transport error").
fn chain(e: &dyn std::error::Error) -> String {
    let mut out = e.to_string();
    let mut source = e.source();
    while let Some(s) = source {
        out.push_str(": ");
        out.push_str(&s.to_string());
        source = s.source();
    }
    out
}

fn read_pem(path: &Path) -> Result<Vec<u8>, TlsError> {
    std::fs::read(path).map_err(|source| TlsError::Read {
        path: path.to_path_buf(),
        source,
    })
}

/// Read a PEM file of certificates (a chain or a CA bundle); at least one.
pub fn read_certificates(path: &Path) -> Result<(Vec<u8>, Vec<CertificateDer<'static>>), TlsError> {
    let pem = read_pem(path)?;
    let certs = CertificateDer::pem_slice_iter(&pem)
        .collect::<Result<Vec<_>, _>>()
        .map_err(|e| TlsError::BadPem {
            path: path.to_path_buf(),
            reason: e.to_string(),
        })?;
    if certs.is_empty() {
        return Err(TlsError::NoCertificate {
            path: path.to_path_buf(),
        });
    }
    Ok((pem, certs))
}

/// Read a certificate chain and its private key, checking that the key is the certificate's.
/// Returns both PEM texts.
pub fn read_identity(cert: &Path, key: &Path) -> Result<(Vec<u8>, Vec<u8>), TlsError> {
    use rustls::pki_types::pem::Error as PemError;
    let (cert_pem, chain) = read_certificates(cert)?;
    let key_pem = read_pem(key)?;
    let encrypted = |pem: &[u8]| {
        let text = String::from_utf8_lossy(pem);
        text.contains("-----BEGIN ENCRYPTED PRIVATE KEY-----")
            || text.contains("Proc-Type: 4,ENCRYPTED")
    };
    let der = PrivateKeyDer::from_pem_slice(&key_pem).map_err(|e| match e {
        _ if encrypted(&key_pem) => TlsError::EncryptedKey {
            path: key.to_path_buf(),
        },
        PemError::NoItemsFound => TlsError::NoKey {
            path: key.to_path_buf(),
        },
        e => TlsError::BadPem {
            path: key.to_path_buf(),
            reason: e.to_string(),
        },
    })?;
    let bad_key = |e: rustls::Error| TlsError::BadKey {
        path: key.to_path_buf(),
        reason: e.to_string(),
    };
    let signer = rustls::crypto::ring::sign::any_supported_type(&der).map_err(bad_key)?;
    match rustls::sign::CertifiedKey::new(chain, signer).keys_match() {
        // A key whose public half cannot be derived: the handshake will tell.
        Ok(()) | Err(rustls::Error::InconsistentKeys(rustls::InconsistentKeys::Unknown)) => {
            Ok((cert_pem, key_pem))
        }
        Err(rustls::Error::InconsistentKeys(_)) => Err(TlsError::KeyMismatch {
            cert: cert.to_path_buf(),
            key: key.to_path_buf(),
        }),
        Err(e) => Err(bad_key(e)),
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
            validate_concurrency: 0,
            // Tests put many plans in flight at once to reach the engine's own bounds.
            max_plans_in_flight: 256,
            validate_max_configurations: deft_core::validate::MAX_CONFIGURATIONS,
            validate_work_budget_seconds: deft_core::validate::WORK_BUDGET.as_secs_f64(),
            tls_cert: None,
            tls_key: None,
            tls_client_ca: None,
            auth_token_file: None,
            metrics_require_token: false,
            robot_padding: 0.0,
            max_velocity_scaling_factor: 1.0,
            max_acceleration_scaling_factor: 1.0,
            max_jerk_scaling_factor: 1.0,
            scene_dir: None,
            scene_store: crate::scenes::config::SceneStoreFlags {
                prefix: "deft".into(),
                ..Default::default()
            },
        }
    }

    /// The scaling factors of requests that set none (`--max-*-scaling-factor`).
    pub fn default_scaling(&self) -> deft_core::problem::Scaling {
        deft_core::problem::Scaling {
            velocity: self.max_velocity_scaling_factor,
            acceleration: self.max_acceleration_scaling_factor,
            jerk: self.max_jerk_scaling_factor,
        }
    }

    /// Check values clap cannot (ranges).
    pub fn check(&self) -> Result<(), ConfigError> {
        const MIN_MESSAGE_BYTES: usize = 1024;
        let max = deft_diffusion::engine::MAX_SAMPLES_PER_REQUEST;
        if self.max_batch == 0 {
            return Err(ConfigError::MaxBatchZero);
        }
        if let Err(e) = self.default_scaling().check() {
            return Err(ConfigError::Scaling {
                field: e.field,
                value: e.value,
            });
        }
        let pad = self.robot_padding;
        if !(pad.is_finite() && (0.0..=deft_core::robot::MAX_ROBOT_PADDING).contains(&pad)) {
            return Err(ConfigError::RobotPadding {
                padding: pad,
                max: deft_core::robot::MAX_ROBOT_PADDING,
            });
        }
        if self.queue_capacity == 0 {
            return Err(ConfigError::QueueCapacityZero);
        }
        if self.default_samples == 0 || self.default_samples > max {
            return Err(ConfigError::DefaultSamplesOutOfRange {
                samples: self.default_samples,
                max,
            });
        }
        if self.steps == Some(0) {
            return Err(ConfigError::StepsZero);
        }
        let b = self.validate_work_budget_seconds;
        if !(b.is_finite() && b > 0.0 && b <= 3600.0) {
            return Err(ConfigError::WorkBudget { seconds: b });
        }
        if !(self.drain_seconds.is_finite() && self.drain_seconds >= 0.0) {
            return Err(ConfigError::DrainSeconds {
                seconds: self.drain_seconds,
            });
        }
        if self.max_message_bytes < MIN_MESSAGE_BYTES {
            return Err(ConfigError::MaxMessageBytes {
                bytes: self.max_message_bytes,
                min: MIN_MESSAGE_BYTES,
            });
        }
        if self.metrics_require_token && self.auth_token_file.is_none() {
            return Err(ConfigError::MetricsTokenWithoutTokens);
        }
        Ok(())
    }

    /// Plan and PlanSequence calls that may plan at once: `--max-plans-in-flight`, or one per
    /// available core.
    pub fn plan_permits(&self) -> usize {
        match self.max_plans_in_flight {
            0 => std::thread::available_parallelism().map_or(1, |n| n.get()),
            n => n,
        }
    }

    /// The runtime's blocking threads (`max_blocking_threads`): one per plan and per Validate that
    /// may run at once, and a few for the model load and scene writes. More blocking work waits in
    /// the runtime's queue; the plans and validations beyond their permits were refused before.
    pub fn blocking_threads(&self) -> usize {
        self.plan_permits()
            .saturating_add(self.validate_permits())
            .saturating_add(4)
    }

    /// Validate calls that may sweep at once: `--validate-concurrency`, or one per available core.
    pub fn validate_permits(&self) -> usize {
        match self.validate_concurrency {
            0 => std::thread::available_parallelism().map_or(1, |n| n.get()),
            n => n,
        }
    }

    /// The bearer tokens of `--auth-token-file` (none: every call is let in).
    pub fn tokens(&self) -> Result<Option<super::auth::Tokens>, super::auth::AuthError> {
        self.auth_token_file
            .as_deref()
            .map(super::auth::Tokens::load)
            .transpose()
    }

    /// The TLS configuration of `--tls-cert`, `--tls-key` and `--tls-client-ca` (none: plaintext),
    /// each file checked first ([`read_identity`], [`read_certificates`]).
    pub fn tls(&self) -> Result<Option<tonic::transport::ServerTlsConfig>, TlsError> {
        use tonic::transport::{Certificate, Identity, ServerTlsConfig};
        let (Some(cert), Some(key)) = (&self.tls_cert, &self.tls_key) else {
            if self.tls_cert.is_some() || self.tls_key.is_some() || self.tls_client_ca.is_some() {
                return Err(TlsError::Unpaired);
            }
            return Ok(None);
        };
        // An expired (or not yet valid) certificate is refused at start, not at every
        // handshake; one that expires soon is a warning.
        let now = super::cert_validity::now();
        if let Some(v) = check_certificate_validity(cert, &read_certificates(cert)?.1, now)?
            && v.not_after - now < CERT_WARN_BEFORE_S
        {
            tracing::warn!(
                cert = %cert.display(),
                not_after = %super::cert_validity::format_utc(v.not_after),
                days_left = (v.not_after - now) as f64 / 86_400.0,
                "the server certificate expires soon"
            );
        }
        let (cert, key) = read_identity(cert, key)?;
        let mut tls = ServerTlsConfig::new().identity(Identity::from_pem(cert, key));
        if let Some(ca) = &self.tls_client_ca {
            tls = tls.client_ca_root(Certificate::from_pem(read_certificates(ca)?.0));
        }
        Ok(Some(tls))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn checks_carry_the_numbers_and_keep_the_wording() {
        let mut cfg = ServeConfig::local(PathBuf::from("m.json"));
        assert_eq!(cfg.check(), Ok(()));
        cfg.default_samples = 300;
        let e = cfg.check().unwrap_err();
        assert_eq!(
            e,
            ConfigError::DefaultSamplesOutOfRange {
                samples: 300,
                max: deft_diffusion::engine::MAX_SAMPLES_PER_REQUEST
            }
        );
        assert_eq!(e.to_string(), "--default-samples must be in 1..=256");
        cfg.default_samples = 8;
        cfg.max_message_bytes = 10;
        assert_eq!(
            cfg.check().unwrap_err().to_string(),
            "--max-message-bytes must be at least 1024"
        );
    }

    #[test]
    fn metrics_listen_parses_an_address_or_off() {
        assert_eq!("off".parse::<MetricsListen>(), Ok(MetricsListen(None)));
        assert_eq!(
            "127.0.0.1:9".parse::<MetricsListen>(),
            Ok(MetricsListen(Some(SocketAddr::from(([127, 0, 0, 1], 9)))))
        );
        let e = "nine".parse::<MetricsListen>().unwrap_err();
        assert_eq!(e.text, "nine");
        assert!(e.to_string().starts_with("`nine` is not an address"), "{e}");
    }

    #[test]
    fn tls_needs_cert_and_key_together() {
        let mut cfg = ServeConfig::local(PathBuf::from("m.json"));
        assert!(cfg.tls().unwrap().is_none());
        cfg.tls_cert = Some(PathBuf::from("/nonexistent/cert.pem"));
        assert!(matches!(cfg.tls(), Err(TlsError::Unpaired)));
        cfg.tls_key = Some(PathBuf::from("/nonexistent/key.pem"));
        let e = cfg.tls().unwrap_err();
        assert!(matches!(e, TlsError::Read { .. }), "{e}");
        assert!(e.to_string().contains("/nonexistent/cert.pem"), "{e}");
    }
}
