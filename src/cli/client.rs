//! What the client subcommands (`healthcheck`, `loadgen`) share: the address and TLS flags.

use std::time::Duration;
use tonic::transport::{Certificate, Channel, ClientTlsConfig, Endpoint, Identity};

#[derive(clap::Args, Clone, Debug)]
pub struct ClientArgs {
    /// Server address: host:port or a URL (http://, https://).
    #[arg(long, env = "DEFT_ADDR", default_value = "127.0.0.1:50051")]
    pub addr: String,
    /// CA certificate (PEM) to verify the server with; turns TLS on.
    #[arg(long)]
    pub tls_ca: Option<std::path::PathBuf>,
    /// Client certificate (PEM) for mutual TLS.
    #[arg(long, requires = "tls_key")]
    pub tls_cert: Option<std::path::PathBuf>,
    /// Client private key (PEM) for mutual TLS.
    #[arg(long, requires = "tls_cert")]
    pub tls_key: Option<std::path::PathBuf>,
    /// Server name to verify (default: the host of --addr).
    #[arg(long)]
    pub tls_domain: Option<String>,
}

impl ClientArgs {
    fn tls(&self) -> bool {
        self.tls_ca.is_some() || self.addr.starts_with("https://")
    }

    /// The endpoint, with the scheme and TLS settings applied.
    pub fn endpoint(&self) -> anyhow::Result<Endpoint> {
        let url = if self.addr.contains("://") {
            self.addr.clone()
        } else if self.tls() {
            format!("https://{}", self.addr)
        } else {
            format!("http://{}", self.addr)
        };
        let mut ep = Endpoint::from_shared(url.clone())
            .map_err(|e| anyhow::anyhow!("--addr `{url}`: {e}"))?
            .tcp_nodelay(true)
            .connect_timeout(Duration::from_secs(5));
        if self.tls() {
            let mut tls = ClientTlsConfig::new();
            if let Some(ca) = &self.tls_ca {
                tls = tls.ca_certificate(Certificate::from_pem(
                    std::fs::read(ca)
                        .map_err(|e| anyhow::anyhow!("--tls-ca {}: {e}", ca.display()))?,
                ));
            }
            if let (Some(c), Some(k)) = (&self.tls_cert, &self.tls_key) {
                let cert = std::fs::read(c)
                    .map_err(|e| anyhow::anyhow!("--tls-cert {}: {e}", c.display()))?;
                let key = std::fs::read(k)
                    .map_err(|e| anyhow::anyhow!("--tls-key {}: {e}", k.display()))?;
                tls = tls.identity(Identity::from_pem(cert, key));
            }
            if let Some(d) = &self.tls_domain {
                tls = tls.domain_name(d.clone());
            }
            ep = ep.tls_config(tls)?;
        }
        Ok(ep)
    }

    /// Connect one channel (one HTTP/2 connection).
    pub async fn connect(&self) -> anyhow::Result<Channel> {
        let ep = self.endpoint()?;
        let uri = ep.uri().clone();
        ep.connect()
            .await
            .map_err(|e| anyhow::anyhow!("cannot connect to {uri}: {e}"))
    }
}

/// Parse a duration: a number with a unit `ns`, `us`, `ms`, `s`, `m` or `h` (`1.5s`, `500ms`, `2m`).
pub fn parse_duration(s: &str) -> Result<Duration, String> {
    let s = s.trim();
    let split = s
        .find(|c: char| !(c.is_ascii_digit() || c == '.'))
        .unwrap_or(s.len());
    let (num, unit) = s.split_at(split);
    let x: f64 = num
        .parse()
        .map_err(|_| format!("`{s}` is not a duration (e.g. 10s, 500ms, 2m)"))?;
    let secs = match unit {
        "ns" => x * 1e-9,
        "us" | "µs" => x * 1e-6,
        "ms" => x * 1e-3,
        "s" | "" => x,
        "m" => x * 60.0,
        "h" => x * 3600.0,
        u => return Err(format!("`{s}`: unknown unit `{u}` (ns, us, ms, s, m, h)")),
    };
    Duration::try_from_secs_f64(secs).map_err(|e| format!("`{s}`: {e}"))
}
