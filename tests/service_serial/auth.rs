//! Bearer tokens over real gRPC (`--auth-token-file`): Planner calls need one of the tokens
//! (UNAUTHENTICATED otherwise, counted with that code), health and reflection stay open, /metrics
//! needs a token with `--metrics-require-token`, and the client subcommands send one.

use crate::common::*;
use deft::diffusion::EngineConfig;
use deft::service::pb;
use std::process::Command;
use std::time::Duration;
use tonic::Code;

const ONE: &str = "cell-7f3a9c2e41d8b6aa";
const TWO: &str = "cell-rotated-0c1e9b77d2";

fn with_token<T>(msg: T, token: Option<&str>) -> tonic::Request<T> {
    let mut r = tonic::Request::new(msg);
    if let Some(t) = token {
        r.metadata_mut().insert("authorization", t.parse().unwrap());
    }
    r
}

/// A well-formed Validate request: a 20-point line.
fn line_validate_request() -> pb::ValidateRequest {
    validate_request(problem(pb::Task::Unconstrained), line(20, 8.0))
}

/// GET `path` with optional headers: (status line, body).
async fn get(addr: std::net::SocketAddr, path: &str, auth: Option<&str>) -> (String, String) {
    use tokio::io::{AsyncReadExt, AsyncWriteExt};
    let mut s = tokio::net::TcpStream::connect(addr).await.unwrap();
    let auth = auth.map_or(String::new(), |a| format!("Authorization: {a}\r\n"));
    s.write_all(
        format!("GET {path} HTTP/1.1\r\nHost: {addr}\r\n{auth}Connection: close\r\n\r\n")
            .as_bytes(),
    )
    .await
    .unwrap();
    let mut buf = Vec::new();
    s.read_to_end(&mut buf).await.unwrap();
    let text = String::from_utf8_lossy(&buf).to_string();
    let (head, body) = text.split_once("\r\n\r\n").unwrap_or((&text, ""));
    (
        head.lines().next().unwrap_or("").to_string(),
        body.to_string(),
    )
}

// Multi-threaded: the test blocks on client subprocesses while the server answers them.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn planner_calls_need_a_token_health_and_reflection_do_not() {
    let _serial = crate::serial();
    let dir = tempfile::tempdir().unwrap();
    let tokens = dir.path().join("tokens");
    std::fs::write(&tokens, format!("# deft tokens\n{ONE}\n\n{TWO}\n")).unwrap();
    let robot = robot();
    let (loader, _, _) = slow_loader(
        robot.clone(),
        Duration::from_millis(1),
        5,
        EngineConfig {
            max_batch: 8,
            queue_capacity: 16,
        },
    );
    let mut cfg = config();
    cfg.auth_token_file = Some(tokens.clone());
    cfg.metrics_require_token = true;
    let server = start(cfg, robot, loader).await;
    wait_serving(&server).await;
    let mut c = planner(&server).await;

    // Without a valid token: UNAUTHENTICATED, whatever the request.
    for (what, token) in [
        ("none", None),
        (
            "wrong token",
            Some("Bearer cell-7f3a9c2e41d8b6ab".to_string()),
        ),
        (
            "a prefix of a token",
            Some(format!("Bearer {}", &ONE[..10])),
        ),
        ("not bearer", Some(format!("Basic {ONE}"))),
        ("the bare token", Some(ONE.to_string())),
    ] {
        let s = c
            .validate(with_token(line_validate_request(), token.as_deref()))
            .await
            .unwrap_err();
        assert_eq!(s.code(), Code::Unauthenticated, "{what}: {s:?}");
        assert!(
            !s.message().contains(ONE),
            "{what}: the answer echoes a token"
        );
        let s = c
            .get_model_info(with_token(pb::GetModelInfoRequest {}, token.as_deref()))
            .await
            .unwrap_err();
        assert_eq!(s.code(), Code::Unauthenticated, "{what}: {s:?}");
    }
    // A malformed request without a token is refused for the token, before its body is looked at.
    let mut bad = line_validate_request();
    bad.problem = None;
    let s = c.validate(with_token(bad, None)).await.unwrap_err();
    assert_eq!(s.code(), Code::Unauthenticated);
    // Either token, any case of the scheme: in.
    for auth in [format!("Bearer {ONE}"), format!("bearer {TWO}")] {
        let r = c
            .validate(with_token(line_validate_request(), Some(&auth)))
            .await
            .unwrap_or_else(|e| panic!("{auth}: {e:?}"));
        assert!(r.into_inner().report.is_some());
    }

    // Health and reflection stay open.
    let mut h = tonic_health::pb::health_client::HealthClient::new(channel(&server).await);
    let st = h
        .check(tonic_health::pb::HealthCheckRequest {
            service: "deft.v1.Planner".into(),
        })
        .await
        .unwrap()
        .into_inner()
        .status;
    assert_eq!(st, 1);
    use tonic_reflection::pb::v1::server_reflection_client::ServerReflectionClient;
    use tonic_reflection::pb::v1::{ServerReflectionRequest, server_reflection_request};
    let mut refl = ServerReflectionClient::new(channel(&server).await);
    let req = ServerReflectionRequest {
        host: String::new(),
        message_request: Some(server_reflection_request::MessageRequest::ListServices(
            String::new(),
        )),
    };
    let mut stream = refl
        .server_reflection_info(tokio_stream_once(req))
        .await
        .unwrap()
        .into_inner();
    let listed = stream.message().await.unwrap().unwrap();
    assert!(format!("{listed:?}").contains("deft.v1.Planner"));

    // /metrics needs a token too; the refusals above are counted with their code.
    let metrics = server.metrics_addr.unwrap();
    let (status, _) = get(metrics, "/metrics", None).await;
    assert!(status.contains(" 401"), "{status}");
    let (status, _) = get(metrics, "/metrics", Some("Bearer nope-nope-nope-nope")).await;
    assert!(status.contains(" 401"), "{status}");
    let (status, body) = get(metrics, "/metrics", Some(&format!("Bearer {TWO}"))).await;
    assert!(status.contains(" 200"), "{status}");
    let m = parse_prometheus(&body);
    let n = |method: &str, code: &str| {
        prom_value(
            &m,
            "deft_requests_total",
            &[("method", method), ("code", code)],
        )
        .unwrap_or(0.0)
    };
    assert_eq!(n("Validate", "UNAUTHENTICATED"), 6.0);
    assert_eq!(n("GetModelInfo", "UNAUTHENTICATED"), 5.0);
    assert_eq!(n("Validate", "OK"), 2.0);

    // The client subcommands send a token from a file.
    let addr = server.grpc_addr.to_string();
    let client_token = dir.path().join("client-token");
    std::fs::write(&client_token, format!("# mine\n{TWO}\n")).unwrap();
    let loadgen = |extra: &[&str]| {
        let report = dir.path().join("report.json");
        let out = Command::new(env!("CARGO_BIN_EXE_deft"))
            .args([
                "loadgen", "--addr", &addr, "--call", "validate", "-n", "4", "-c", "2",
            ])
            .args(["-o", report.to_str().unwrap()])
            .args(extra)
            .env_remove("DEFT_AUTH_TOKEN")
            .env_remove("DEFT_AUTH_TOKEN_FILE")
            .output()
            .unwrap();
        assert!(
            out.status.success(),
            "{}",
            String::from_utf8_lossy(&out.stderr)
        );
        let r: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(&report).unwrap()).unwrap();
        r["statusCodeDistribution"].clone()
    };
    let codes = loadgen(&["--auth-token-file", client_token.to_str().unwrap()]);
    assert_eq!(codes["OK"], 4, "{codes}");
    let codes = loadgen(&[]);
    assert_eq!(codes["Unauthenticated"], 4, "{codes}");
    let st = Command::new(env!("CARGO_BIN_EXE_deft"))
        .args(["healthcheck", "--addr", &addr])
        .args(["--auth-token-file", client_token.to_str().unwrap()])
        .status()
        .unwrap();
    assert_eq!(st.code(), Some(0));
    server.shutdown().await.unwrap();
}

fn tokio_stream_once<T: Send + 'static>(
    item: T,
) -> impl tonic::codegen::tokio_stream::Stream<Item = T> + Send + 'static {
    tonic::codegen::tokio_stream::iter(vec![item])
}

#[tokio::test]
async fn a_bad_token_file_stops_the_start_naming_it() {
    let _serial = crate::serial();
    let dir = tempfile::tempdir().unwrap();
    let tokens = dir.path().join("tokens");
    std::fs::write(&tokens, "# nothing but a comment\n").unwrap();
    let robot = robot();
    let (loader, _, _) = slow_loader(
        robot.clone(),
        Duration::from_millis(1),
        5,
        EngineConfig {
            max_batch: 8,
            queue_capacity: 16,
        },
    );
    let mut cfg = config();
    cfg.auth_token_file = Some(tokens.clone());
    let e = match deft::service::start(cfg, robot, loader).await {
        Ok(_) => panic!("started with an empty token file"),
        Err(e) => e.to_string(),
    };
    assert!(
        e.contains("--auth-token-file") && e.contains(tokens.to_str().unwrap()),
        "{e}"
    );
    assert!(e.contains("no token"), "{e}");
}
