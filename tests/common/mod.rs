//! Shared by the integration test binaries (`mod common;`; `tests/service/` and
//! `tests/service_serial/` include it by path): the `deft` binary as a [`Command`], an in-process server
//! on 127.0.0.1:0 with the tiny fixture model (real ONNX Runtime) or a slow fake denoiser, gRPC
//! clients from the generated code, request builders, and a small Prometheus text parser.
#![allow(dead_code)]

use deft::diffusion::{
    Denoiser, DenoiserBatch, DenoiserError, Engine, EngineConfig, ModelCard, OrtDenoiser,
    OrtOptions, Sampler,
};
use deft::service::pb;
use deft::service::pb::planner_client::PlannerClient;
use deft::service::{LoadError, Loaded, Loader, RunningServer, ServeConfig};
use deft::{Embodiment, Robot};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::Command;
use std::sync::Arc;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::time::Duration;
use tonic::transport::Channel;

/// The `deft` binary built with these tests.
pub fn deft() -> Command {
    Command::new(env!("CARGO_BIN_EXE_deft"))
}

/// `deft` run in `dir`.
pub fn deft_in(dir: impl AsRef<Path>) -> Command {
    let mut c = deft();
    c.current_dir(dir);
    c
}

/// `deft` without the environment's `DEFT_LISTEN` and `DEFT_METRICS_LISTEN` (a `deft serve` or
/// `deft healthcheck` then listens or calls where its flags say, whatever the caller's shell set).
pub fn deft_server() -> Command {
    let mut c = deft();
    c.env_remove("DEFT_LISTEN")
        .env_remove("DEFT_METRICS_LISTEN");
    c
}

pub fn card_path() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/tiny-denoiser.json")
}

pub fn robot() -> Arc<Robot> {
    Arc::new(Robot::panda().unwrap())
}

pub fn config() -> ServeConfig {
    ServeConfig::local(card_path())
}

/// The real model: tiny fixture card, ONNX Runtime.
pub fn ort_loader(
    robot: Arc<Robot>,
    max_batch: usize,
    queue: usize,
) -> (Loader, Arc<std::sync::Mutex<Option<Engine>>>) {
    let slot = Arc::new(std::sync::Mutex::new(None));
    let s = slot.clone();
    let loader: Loader = Box::new(move || {
        let card = ModelCard::load(&card_path(), &robot).map_err(|source| LoadError::Card {
            path: card_path(),
            source,
        })?;
        let d = OrtDenoiser::load(&card, &OrtOptions::default())?;
        let sampler = Sampler::from_card(&card, None, None)?;
        let engine = Engine::start(
            Box::new(d),
            sampler,
            EngineConfig {
                max_batch,
                queue_capacity: queue,
            },
        )?;
        *s.lock().unwrap() = Some(engine.clone());
        Ok(Loaded { engine, card })
    });
    (loader, slot)
}

/// A fake denoiser taking `delay` per call (returns its input), for queue and deadline tests.
pub struct Slow {
    pub delay: Duration,
    pub horizon: usize,
    pub calls: Arc<AtomicUsize>,
}

impl Denoiser for Slow {
    fn denoise(&mut self, b: &DenoiserBatch<'_>) -> Result<Vec<f32>, DenoiserError> {
        std::thread::sleep(self.delay);
        self.calls.fetch_add(1, Ordering::SeqCst);
        Ok(b.sample.to_vec())
    }
    fn horizon(&self) -> usize {
        self.horizon
    }
    fn channels(&self) -> usize {
        14
    }
}

/// A loader with the slow fake denoiser; returns the engine (for its stats) once loaded.
pub fn slow_loader(
    robot: Arc<Robot>,
    delay: Duration,
    steps: usize,
    config: EngineConfig,
) -> (
    Loader,
    Arc<std::sync::Mutex<Option<Engine>>>,
    Arc<AtomicUsize>,
) {
    let slot = Arc::new(std::sync::Mutex::new(None));
    let calls = Arc::new(AtomicUsize::new(0));
    let (s, c) = (slot.clone(), calls.clone());
    let loader: Loader = Box::new(move || {
        let card = ModelCard::load(&card_path(), &robot).map_err(|source| LoadError::Card {
            path: card_path(),
            source,
        })?;
        let sampler = Sampler::from_card(&card, Some(steps), None)?;
        let d = Slow {
            delay,
            horizon: card.horizon,
            calls: c,
        };
        let engine = Engine::start(Box::new(d), sampler, config)?;
        *s.lock().unwrap() = Some(engine.clone());
        Ok(Loaded { engine, card })
    });
    (loader, slot, calls)
}

pub async fn start(cfg: ServeConfig, robot: Arc<Robot>, loader: Loader) -> RunningServer {
    deft::service::start(cfg, robot, loader).await.unwrap()
}

pub async fn channel(server: &RunningServer) -> Channel {
    tonic::transport::Endpoint::from_shared(format!("http://{}", server.grpc_addr))
        .unwrap()
        .connect()
        .await
        .unwrap()
}

pub async fn planner(server: &RunningServer) -> PlannerClient<Channel> {
    PlannerClient::new(channel(server).await).max_decoding_message_size(64 << 20)
}

/// Wait (bounded) until the server says SERVING.
pub async fn wait_serving(server: &RunningServer) {
    let t0 = std::time::Instant::now();
    while !server.is_serving() {
        assert!(
            t0.elapsed() < Duration::from_secs(30),
            "server never became SERVING"
        );
        tokio::time::sleep(Duration::from_millis(5)).await;
    }
}

pub const START: [f64; 7] = [0.0, -0.6, 0.0, -2.2, 0.0, 1.6, 0.785];
pub const GOAL: [f64; 7] = [0.8, -0.3, 0.2, -1.8, 0.1, 1.5, 0.6];

pub fn problem(task: pb::Task) -> pb::Problem {
    pb::Problem {
        start: START.to_vec(),
        goal: GOAL.to_vec(),
        failure: None,
        task: task as i32,
        max_duration: Some(10.0),
        ..Default::default()
    }
}

pub fn nominal_xi() -> Vec<f64> {
    Embodiment::nominal(&Robot::panda().unwrap().limits)
        .to_xi()
        .to_vec()
}

pub fn plan_request(task: pb::Task, samples: u32, seed: u64) -> pb::PlanRequest {
    pb::PlanRequest {
        problem: Some(problem(task)),
        options: Some(pb::PlanOptions {
            samples: Some(samples),
            seed: Some(seed),
            ..Default::default()
        }),
    }
}

/// `r` with `strategy = STRATEGY_DEFT_FIRST` (the diffusion model first, whatever the classical
/// planner would answer).
pub fn deft_first(mut r: pb::PlanRequest) -> pb::PlanRequest {
    r.options.get_or_insert_with(Default::default).strategy = pb::Strategy::DeftFirst as i32;
    r
}

/// A Validate request of `trajectory` against `problem`, every other field unset (the special cases
/// add theirs with struct-update syntax: `pb::ValidateRequest { segments, ..validate_request(p, t) }`).
pub fn validate_request(
    problem: pb::Problem,
    trajectory: pb::JointTrajectory,
) -> pb::ValidateRequest {
    pb::ValidateRequest {
        problem: Some(problem),
        trajectory: Some(trajectory),
        ..Default::default()
    }
}

/// A rest-to-rest minimum-jerk line from START to GOAL over `duration` s, `n` points.
pub fn line(n: usize, duration: f64) -> pb::JointTrajectory {
    let positions = (0..n)
        .map(|k| {
            let s = k as f64 / (n - 1) as f64;
            let s = s * s * s * (10.0 - 15.0 * s + 6.0 * s * s);
            std::array::from_fn(|j| START[j] + s * (GOAL[j] - START[j]))
        })
        .collect();
    let t = deft::Trajectory::from_positions(positions, duration / (n - 1) as f64)
        .unwrap()
        .with_derived_derivatives();
    deft::service::convert::trajectory_to_pb(&t, &Robot::panda().unwrap().joint_names)
}

/// The check `name` of a report.
pub fn report_check<'a>(r: &'a pb::ValidationReport, name: &str) -> &'a pb::ValidationCheck {
    r.checks
        .iter()
        .find(|c| c.name == name)
        .unwrap_or_else(|| panic!("no {name} check in {r:?}"))
}

/// Field names of the BadRequest detail of an INVALID_ARGUMENT status.
pub fn violated_fields(s: &tonic::Status) -> Vec<String> {
    use tonic_types::StatusExt;
    s.get_details_bad_request()
        .map(|b| b.field_violations.into_iter().map(|v| v.field).collect())
        .unwrap_or_default()
}

/// One sample of a Prometheus text exposition.
#[derive(Debug, Clone, PartialEq)]
pub struct PromSample {
    pub name: String,
    pub labels: BTreeMap<String, String>,
    pub value: f64,
}

/// Parse the Prometheus text format (0.0.4) strictly: `# HELP`/`# TYPE` lines, then samples
/// `name{label="value",...} number`. Panics with the line on anything malformed; also checks that
/// every sample's family has a TYPE and that histogram buckets are cumulative and end in +Inf.
pub fn parse_prometheus(text: &str) -> Vec<PromSample> {
    let mut types: BTreeMap<String, String> = BTreeMap::new();
    let mut out = Vec::new();
    let is_name = |s: &str| {
        !s.is_empty()
            && s.chars().enumerate().all(|(i, c)| {
                c == '_' || c == ':' || c.is_ascii_alphabetic() || (i > 0 && c.is_ascii_digit())
            })
    };
    for line in text.lines() {
        if line.trim().is_empty() {
            continue;
        }
        if let Some(rest) = line.strip_prefix("# ") {
            let mut parts = rest.splitn(3, ' ');
            let kind = parts.next().unwrap();
            let name = parts
                .next()
                .unwrap_or_else(|| panic!("bad comment line: {line}"));
            assert!(is_name(name), "bad metric name in: {line}");
            if kind == "TYPE" {
                let t = parts
                    .next()
                    .unwrap_or_else(|| panic!("TYPE without type: {line}"));
                assert!(
                    ["counter", "gauge", "histogram", "summary", "untyped"].contains(&t),
                    "unknown type in: {line}"
                );
                types.insert(name.to_string(), t.to_string());
            }
            continue;
        }
        let (series, value) = line
            .rsplit_once(' ')
            .unwrap_or_else(|| panic!("no value in: {line}"));
        let value: f64 = match value {
            "+Inf" => f64::INFINITY,
            "-Inf" => f64::NEG_INFINITY,
            "NaN" => f64::NAN,
            v => v.parse().unwrap_or_else(|_| panic!("bad value in: {line}")),
        };
        let (name, labels) = match series.split_once('{') {
            None => (series.to_string(), BTreeMap::new()),
            Some((name, rest)) => {
                let body = rest
                    .strip_suffix('}')
                    .unwrap_or_else(|| panic!("unclosed labels in: {line}"));
                let mut labels = BTreeMap::new();
                let mut rest = body;
                while !rest.is_empty() {
                    let (k, v) = rest
                        .split_once("=\"")
                        .unwrap_or_else(|| panic!("bad label in: {line}"));
                    assert!(is_name(k), "bad label name in: {line}");
                    let mut val = String::new();
                    let mut chars = v.char_indices();
                    let mut end = None;
                    while let Some((i, c)) = chars.next() {
                        match c {
                            '\\' => {
                                let (_, e) =
                                    chars.next().unwrap_or_else(|| panic!("bad escape: {line}"));
                                val.push(match e {
                                    'n' => '\n',
                                    other => other,
                                });
                            }
                            '"' => {
                                end = Some(i);
                                break;
                            }
                            c => val.push(c),
                        }
                    }
                    let end = end.unwrap_or_else(|| panic!("unterminated label value in: {line}"));
                    labels.insert(k.to_string(), val);
                    rest = &v[end + 1..];
                    rest = rest.strip_prefix(',').unwrap_or(rest);
                }
                (name.to_string(), labels)
            }
        };
        assert!(is_name(&name), "bad metric name in: {line}");
        let family = ["_bucket", "_sum", "_count"]
            .iter()
            .find_map(|s| {
                name.strip_suffix(s).filter(|f| {
                    types
                        .get(*f)
                        .is_some_and(|t| t == "histogram" || t == "summary")
                })
            })
            .unwrap_or(&name)
            .to_string();
        assert!(
            types.contains_key(&family),
            "sample without a TYPE line: {line}"
        );
        out.push(PromSample {
            name,
            labels,
            value,
        });
    }
    // Histogram buckets: cumulative, ending with +Inf equal to _count.
    for (family, t) in &types {
        if t != "histogram" {
            continue;
        }
        let buckets: Vec<&PromSample> = out
            .iter()
            .filter(|s| s.name == format!("{family}_bucket"))
            .collect();
        let mut by_series: BTreeMap<String, Vec<&PromSample>> = BTreeMap::new();
        for b in buckets {
            let mut l = b.labels.clone();
            l.remove("le");
            by_series.entry(format!("{l:?}")).or_default().push(b);
        }
        for (series, bs) in by_series {
            let mut prev = 0.0;
            for b in &bs {
                assert!(b.value >= prev, "{family}{series}: buckets not cumulative");
                prev = b.value;
            }
            assert_eq!(
                bs.last().unwrap().labels["le"],
                "+Inf",
                "{family}{series}: no +Inf bucket"
            );
        }
    }
    out
}

/// The value of one sample (labels must match exactly the given ones, other labels ignored).
pub fn prom_value(samples: &[PromSample], name: &str, labels: &[(&str, &str)]) -> Option<f64> {
    samples
        .iter()
        .find(|s| {
            s.name == name
                && labels
                    .iter()
                    .all(|(k, v)| s.labels.get(*k).map(String::as_str) == Some(*v))
        })
        .map(|s| s.value)
}

pub async fn scrape(server: &RunningServer) -> String {
    let addr = server.metrics_addr.expect("metrics on");
    http_get(addr, "/metrics").await
}

/// A minimal HTTP/1.1 GET (the test needs no HTTP client crate).
pub async fn http_get(addr: std::net::SocketAddr, path: &str) -> String {
    use tokio::io::{AsyncReadExt, AsyncWriteExt};
    let mut s = tokio::net::TcpStream::connect(addr).await.unwrap();
    s.write_all(
        format!("GET {path} HTTP/1.1\r\nHost: {addr}\r\nConnection: close\r\n\r\n").as_bytes(),
    )
    .await
    .unwrap();
    let mut buf = Vec::new();
    s.read_to_end(&mut buf).await.unwrap();
    let text = String::from_utf8(buf).unwrap();
    let (head, body) = text.split_once("\r\n\r\n").unwrap();
    assert!(head.starts_with("HTTP/1.1 200"), "{head}");
    assert!(
        head.to_ascii_lowercase()
            .contains("content-type: text/plain"),
        "{head}"
    );
    if head
        .to_ascii_lowercase()
        .contains("transfer-encoding: chunked")
    {
        dechunk(body)
    } else {
        body.to_string()
    }
}

fn dechunk(mut body: &str) -> String {
    let mut out = String::new();
    loop {
        let (size, rest) = body.split_once("\r\n").unwrap();
        let n = usize::from_str_radix(size.trim(), 16).unwrap();
        if n == 0 {
            return out;
        }
        out.push_str(&rest[..n]);
        body = &rest[n + 2..];
    }
}
