//! TLS and mutual TLS on the real server, with certificates made by the `openssl` command line for the
//! test (a throw-away CA, a server certificate for localhost, a client certificate).

use crate::common::*;
use std::path::{Path, PathBuf};
use std::process::Command;
use tonic::transport::{Certificate, ClientTlsConfig, Endpoint, Identity};
use tonic_health::pb::HealthCheckRequest;
use tonic_health::pb::health_client::HealthClient;

fn openssl(dir: &Path, args: &[&str]) {
    let out = Command::new("openssl")
        .current_dir(dir)
        .args(args)
        .output()
        .expect("the openssl command line is needed for this test");
    assert!(
        out.status.success(),
        "openssl {args:?}: {}",
        String::from_utf8_lossy(&out.stderr)
    );
}

struct Certs {
    _dir: tempfile::TempDir,
    ca: PathBuf,
    server: (PathBuf, PathBuf),
    client: (PathBuf, PathBuf),
}

fn make_certs() -> Certs {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let ec = [
        "-newkey",
        "ec",
        "-pkeyopt",
        "ec_paramgen_curve:prime256v1",
        "-nodes",
    ];
    let mut ca = vec!["req", "-x509"];
    ca.extend(ec);
    ca.extend([
        "-keyout",
        "ca.key",
        "-out",
        "ca.pem",
        "-days",
        "2",
        "-subj",
        "/CN=deft-test-ca",
    ]);
    openssl(d, &ca);
    for (name, usage, san) in [
        (
            "server",
            "serverAuth",
            "subjectAltName=DNS:localhost,IP:127.0.0.1\n",
        ),
        ("client", "clientAuth", ""),
    ] {
        let key = format!("{name}.key");
        let csr = format!("{name}.csr");
        let mut req = vec!["req"];
        req.extend(ec);
        req.extend(["-keyout", &key, "-out", &csr, "-subj", "/CN=localhost"]);
        openssl(d, &req);
        std::fs::write(
            d.join(format!("{name}.ext")),
            format!("{san}basicConstraints=CA:FALSE\nkeyUsage=digitalSignature\nextendedKeyUsage={usage}\n"),
        )
        .unwrap();
        let pem = format!("{name}.pem");
        let ext = format!("{name}.ext");
        openssl(
            d,
            &[
                "x509",
                "-req",
                "-in",
                &csr,
                "-CA",
                "ca.pem",
                "-CAkey",
                "ca.key",
                "-CAcreateserial",
                "-out",
                &pem,
                "-days",
                "2",
                "-extfile",
                &ext,
            ],
        );
    }
    Certs {
        ca: d.join("ca.pem"),
        server: (d.join("server.pem"), d.join("server.key")),
        client: (d.join("client.pem"), d.join("client.key")),
        _dir: dir,
    }
}

async fn health(addr: std::net::SocketAddr, tls: ClientTlsConfig) -> Result<i32, String> {
    let ch = Endpoint::from_shared(format!("https://localhost:{}", addr.port()))
        .unwrap()
        .tls_config(tls)
        .map_err(|e| e.to_string())?
        .connect()
        .await
        .map_err(|e| format!("{e:?}"))?;
    HealthClient::new(ch)
        .check(HealthCheckRequest {
            service: String::new(),
        })
        .await
        .map(|r| r.into_inner().status)
        .map_err(|e| format!("{e:?}"))
}

// Multi-threaded: the test blocks on the healthcheck subprocess while the server answers it.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn tls_and_mutual_tls() {
    let certs = make_certs();
    let read = |p: &Path| std::fs::read(p).unwrap();
    let ca = || Certificate::from_pem(read(&certs.ca));
    let robot = robot();

    // TLS: a client that trusts the CA gets in.
    let (loader, _) = ort_loader(robot.clone(), 8, 16);
    let mut cfg = config();
    cfg.tls_cert = Some(certs.server.0.clone());
    cfg.tls_key = Some(certs.server.1.clone());
    let server = start(cfg, robot.clone(), loader).await;
    wait_serving(&server).await;
    let status = health(
        server.grpc_addr,
        ClientTlsConfig::new()
            .ca_certificate(ca())
            .domain_name("localhost"),
    )
    .await
    .unwrap();
    assert_eq!(status, 1, "SERVING");
    // Plain text is not spoken any more.
    let plain = Endpoint::from_shared(format!("http://{}", server.grpc_addr))
        .unwrap()
        .connect()
        .await;
    let plain_ok = match plain {
        Err(_) => false,
        Ok(ch) => HealthClient::new(ch)
            .check(HealthCheckRequest {
                service: String::new(),
            })
            .await
            .is_ok(),
    };
    assert!(!plain_ok, "the TLS server answered plain text");
    // The healthcheck subcommand speaks TLS too.
    let st = Command::new(env!("CARGO_BIN_EXE_deft"))
        .args([
            "healthcheck",
            "--addr",
            &format!("localhost:{}", server.grpc_addr.port()),
        ])
        .args(["--tls-ca", certs.ca.to_str().unwrap()])
        .status()
        .unwrap();
    assert_eq!(st.code(), Some(0));
    server.shutdown().await.unwrap();

    // Mutual TLS: without a client certificate, refused; with one, in.
    let (loader, _) = ort_loader(robot.clone(), 8, 16);
    let mut cfg = config();
    cfg.tls_cert = Some(certs.server.0.clone());
    cfg.tls_key = Some(certs.server.1.clone());
    cfg.tls_client_ca = Some(certs.ca.clone());
    let server = start(cfg, robot, loader).await;
    wait_serving(&server).await;
    let anonymous = health(
        server.grpc_addr,
        ClientTlsConfig::new()
            .ca_certificate(ca())
            .domain_name("localhost"),
    )
    .await;
    assert!(
        anonymous.is_err(),
        "mTLS server let a client without a certificate in: {anonymous:?}"
    );
    let id = Identity::from_pem(read(&certs.client.0), read(&certs.client.1));
    let ok = health(
        server.grpc_addr,
        ClientTlsConfig::new()
            .ca_certificate(ca())
            .domain_name("localhost")
            .identity(id),
    )
    .await
    .unwrap();
    assert_eq!(ok, 1);
    server.shutdown().await.unwrap();
}

/// The error of starting a server with these TLS files.
async fn start_error(cert: &Path, key: &Path, client_ca: Option<&Path>) -> String {
    let robot = robot();
    let (loader, _) = ort_loader(robot.clone(), 8, 16);
    let mut cfg = config();
    cfg.tls_cert = Some(cert.to_path_buf());
    cfg.tls_key = Some(key.to_path_buf());
    cfg.tls_client_ca = client_ca.map(Path::to_path_buf);
    match deft::service::start(cfg, robot, loader).await {
        Ok(s) => {
            s.shutdown().await.unwrap();
            panic!("started with cert {cert:?} key {key:?} ca {client_ca:?}")
        }
        Err(e) => e.to_string(),
    }
}

#[tokio::test]
async fn tls_errors_say_which_file_and_what_is_wrong() {
    let certs = make_certs();
    let dir = tempfile::tempdir().unwrap();
    let garbage = dir.path().join("garbage.pem");
    std::fs::write(&garbage, "hello, not a PEM file\n").unwrap();
    let (cert, key) = (&certs.server.0, &certs.server.1);

    // A key that is not the certificate's.
    let e = start_error(cert, &certs.client.1, None).await;
    assert!(e.contains("client.key") && e.contains("server.pem"), "{e}");
    assert!(e.contains("does not match"), "{e}");
    // A certificate file without a certificate.
    let e = start_error(&garbage, key, None).await;
    assert!(
        e.contains("garbage.pem") && e.contains("no PEM certificate"),
        "{e}"
    );
    // A key file without a key (a certificate in its place).
    let e = start_error(cert, &certs.ca, None).await;
    assert!(
        e.contains("ca.pem") && e.contains("no PEM private key"),
        "{e}"
    );
    // A client CA that is not PEM.
    let e = start_error(cert, key, Some(&garbage)).await;
    assert!(
        e.contains("garbage.pem") && e.contains("no PEM certificate"),
        "{e}"
    );
    // An encrypted key says so.
    openssl(
        dir.path(),
        &[
            "pkcs8",
            "-topk8",
            "-in",
            key.to_str().unwrap(),
            "-out",
            "encrypted.key",
            "-v2",
            "aes256",
            "-passout",
            "pass:secret",
        ],
    );
    let e = start_error(cert, &dir.path().join("encrypted.key"), None).await;
    assert!(
        e.contains("encrypted.key") && e.contains("is encrypted") && !e.contains("no PEM"),
        "{e}"
    );
    // The certificate's validity period (2 days from now) is checked at start.
    let chain = deft::service::config::read_certificates(cert).unwrap().1;
    let now = deft::service::cert_validity::now();
    let v = deft::service::config::check_certificate_validity(cert, &chain, now)
        .unwrap()
        .expect("the validity period of openssl's certificate");
    assert!(
        v.not_before <= now && (v.not_after - now - 2 * 86_400).abs() < 600,
        "{v:?}"
    );
    let fmt = deft::service::cert_validity::format_utc;
    for (at, words) in [
        (v.not_after + 1, "expired on"),
        (v.not_before - 86_400, "not valid yet"),
    ] {
        let e = deft::service::config::check_certificate_validity(cert, &chain, at)
            .unwrap_err()
            .to_string();
        assert!(e.contains("server.pem") && e.contains(words), "{e}");
        assert!(
            e.contains(&fmt(v.not_before)) && e.contains(&fmt(v.not_after)),
            "{e}"
        );
    }
    // An unreadable file.
    let e = start_error(cert, &dir.path().join("missing.key"), None).await;
    assert!(
        e.contains("missing.key") && e.contains("cannot read"),
        "{e}"
    );
}

// Multi-threaded: the test blocks on the healthcheck subprocess while the server answers it.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn healthcheck_says_why_it_cannot_reach_a_tls_server() {
    let certs = make_certs();
    let robot = robot();
    let (loader, _) = ort_loader(robot.clone(), 8, 16);
    let mut cfg = config();
    cfg.tls_cert = Some(certs.server.0.clone());
    cfg.tls_key = Some(certs.server.1.clone());
    let server = start(cfg, robot, loader).await;
    wait_serving(&server).await;
    let addr = format!("localhost:{}", server.grpc_addr.port());
    let run = |extra: &[&str]| {
        let out = Command::new(env!("CARGO_BIN_EXE_deft"))
            .args(["healthcheck", "--addr", &addr, "--timeout", "3s"])
            .args(extra)
            .output()
            .unwrap();
        let text = format!(
            "{}{}",
            String::from_utf8_lossy(&out.stdout),
            String::from_utf8_lossy(&out.stderr)
        );
        (out.status.code(), text)
    };
    // Plain text against TLS: refused, saying why and what to pass.
    let (code, text) = run(&[]);
    assert_ne!(code, Some(0), "{text}");
    assert!(text.contains("UNREACHABLE"), "{text}");
    assert!(text.contains("--tls-ca"), "no hint at TLS: {text}");
    // Once per line (stdout and stderr each say it).
    for line in text.lines() {
        assert!(
            line.matches("--tls-ca").count() <= 1,
            "hint repeated: {line}"
        );
    }
    // A CA file that is not PEM: named.
    let dir = tempfile::tempdir().unwrap();
    let garbage = dir.path().join("garbage-ca.pem");
    std::fs::write(&garbage, "nope").unwrap();
    let (code, text) = run(&["--tls-ca", garbage.to_str().unwrap()]);
    assert_ne!(code, Some(0), "{text}");
    assert!(
        text.contains("garbage-ca.pem") && text.contains("no PEM certificate"),
        "{text}"
    );
    // The right CA: SERVING.
    let (code, text) = run(&["--tls-ca", certs.ca.to_str().unwrap()]);
    assert_eq!(code, Some(0), "{text}");
    server.shutdown().await.unwrap();
}
