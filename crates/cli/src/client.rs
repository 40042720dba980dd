//! What the client subcommands (`healthcheck`, `loadgen`) share: the address, TLS and bearer-token
//! flags.

use deft_service::config::{read_certificates, read_identity};
use std::time::Duration;
use tonic::codegen::InterceptedService;
use tonic::metadata::{Ascii, MetadataValue};
use tonic::transport::{Certificate, Channel, ClientTlsConfig, Endpoint, Identity};

/// Adds `authorization: Bearer <token>` to every call (nothing without a token).
#[derive(Clone)]
pub struct Bearer(Option<MetadataValue<Ascii>>);

impl tonic::service::Interceptor for Bearer {
    fn call(&mut self, mut req: tonic::Request<()>) -> Result<tonic::Request<()>, tonic::Status> {
        if let Some(v) = &self.0 {
            req.metadata_mut().insert("authorization", v.clone());
        }
        Ok(req)
    }
}

/// A connection that sends the bearer token, if any, on every call.
pub type AuthChannel = InterceptedService<Channel, Bearer>;

/// A connection without a token, of the same type: every client of the CLI is a
/// `PlannerClient<AuthChannel>`, so that tonic's client stack is compiled for one type only.
pub fn without_token(channel: Channel) -> AuthChannel {
    InterceptedService::new(channel, Bearer(None))
}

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
    /// File whose first token (one per line, `#` comments) is sent as `authorization: Bearer …`.
    #[arg(long, env = "DEFT_AUTH_TOKEN_FILE", conflicts_with = "auth_token")]
    pub auth_token_file: Option<std::path::PathBuf>,
    /// Bearer token to send (prefer --auth-token-file: a command line is visible to other users).
    #[arg(long, env = "DEFT_AUTH_TOKEN", hide_env_values = true)]
    pub auth_token: Option<String>,
}

impl ClientArgs {
    fn tls(&self) -> bool {
        self.tls_ca.is_some() || self.addr.starts_with("https://")
    }

    /// The bearer token of --auth-token-file or --auth-token, if any.
    pub fn token(&self) -> anyhow::Result<Option<String>> {
        if let Some(t) = &self.auth_token {
            return Ok(Some(t.trim().to_string()));
        }
        let Some(path) = &self.auth_token_file else {
            return Ok(None);
        };
        let text = std::fs::read_to_string(path)
            .map_err(|e| anyhow::anyhow!("--auth-token-file {}: {e}", path.display()))?;
        let token = text
            .lines()
            .map(str::trim)
            .find(|l| !l.is_empty() && !l.starts_with('#'))
            .ok_or_else(|| {
                anyhow::anyhow!("--auth-token-file {}: no token in it", path.display())
            })?;
        Ok(Some(token.to_string()))
    }

    /// A hint for a failed connection: plaintext against a TLS server fails with an HTTP/2 error
    /// that does not say so. [`ClientArgs::connect`]'s errors carry it already.
    pub fn hint(&self) -> &'static str {
        if self.tls() {
            ""
        } else {
            " (if the server speaks TLS, pass --tls-ca <CA PEM> or an https:// --addr)"
        }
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
                let (pem, _) =
                    read_certificates(ca).map_err(|e| anyhow::anyhow!("--tls-ca: {e}"))?;
                tls = tls.ca_certificate(Certificate::from_pem(pem));
            }
            if let (Some(c), Some(k)) = (&self.tls_cert, &self.tls_key) {
                let (cert, key) = read_identity(c, k)
                    .map_err(|e| anyhow::anyhow!("--tls-cert/--tls-key: {e}"))?;
                tls = tls.identity(Identity::from_pem(cert, key));
            }
            if let Some(d) = &self.tls_domain {
                tls = tls.domain_name(d.clone());
            }
            ep = ep
                .tls_config(tls)
                .map_err(|e| anyhow::anyhow!("TLS settings: {}", error_chain(&e)))?;
        }
        Ok(ep)
    }

    /// Connect one channel (one HTTP/2 connection) that sends the bearer token, if any.
    pub async fn connect(&self) -> anyhow::Result<AuthChannel> {
        let token = self
            .token()?
            .map(|t| {
                MetadataValue::try_from(format!("Bearer {t}"))
                    .map_err(|_| anyhow::anyhow!("the bearer token is not printable ASCII"))
            })
            .transpose()?;
        let ep = self.endpoint()?;
        let uri = ep.uri().clone();
        let channel = ep.connect().await.map_err(|e| {
            anyhow::anyhow!(
                "cannot connect to {uri}: {}{}",
                error_chain(&e),
                self.hint()
            )
        })?;
        Ok(InterceptedService::new(channel, Bearer(token)))
    }
}

/// An error and its sources, `: `-separated (tonic's transport error says only "transport error"); a
/// source whose text repeats its parent's is left out (hyper's "tcp connect error" wraps another).
pub fn error_chain(e: &dyn std::error::Error) -> String {
    let mut out = e.to_string();
    let mut last = out.clone();
    let mut source = e.source();
    while let Some(s) = source {
        let text = s.to_string();
        if text != last {
            out.push_str(": ");
            out.push_str(&text);
        }
        last = text;
        source = s.source();
    }
    out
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

#[cfg(test)]
mod tests {
    use super::*;

    #[derive(Debug)]
    struct E(&'static str, Option<Box<E>>);
    impl std::fmt::Display for E {
        fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
            f.write_str(self.0)
        }
    }
    impl std::error::Error for E {
        fn source(&self) -> Option<&(dyn std::error::Error + 'static)> {
            self.1.as_deref().map(|e| e as _)
        }
    }

    #[test]
    fn error_chain_skips_a_source_that_repeats_its_parent() {
        let e = E(
            "transport error",
            Some(Box::new(E(
                "tcp connect error",
                Some(Box::new(E(
                    "tcp connect error",
                    Some(Box::new(E("Connection refused", None))),
                ))),
            ))),
        );
        assert_eq!(
            error_chain(&e),
            "transport error: tcp connect error: Connection refused"
        );
    }
}
