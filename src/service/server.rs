//! The server: the `deft.v1.Planner` handlers, health, reflection, the metrics endpoint, the model
//! loading and warm-up, and graceful shutdown.
//!
//! Lifecycle ([`start`]): bind both listeners, serve at once with health NOT_SERVING (Planner RPCs
//! answer UNAVAILABLE), load the model on a blocking thread, run one real engine call, then SERVING.
//! [`RunningServer::begin_shutdown`] (SIGTERM/SIGINT in `deft serve`) turns health NOT_SERVING,
//! refuses new Planner calls with UNAVAILABLE, stops accepting connections and lets the calls in
//! flight finish within the grace period.

use super::backend::{Backend, PlanOutcome};
use super::config::ServeConfig;
use super::convert::{self, OptionsContext, ProblemContext, nest, trajectory_to_pb};
use super::error::{ServiceError, Violation, code_label};
use super::health::{Health, Phase};
use super::metrics;
use super::pb;
use crate::diffusion::engine::MAX_SAMPLES_PER_REQUEST;
use crate::diffusion::{Engine, EngineConfig, ModelCard, OrtDenoiser, OrtOptions, Sampler};
use crate::problem::Problem;
use crate::robot::Robot;
use crate::trajectory::Trajectory;
use std::future::Future;
use std::net::SocketAddr;
use std::pin::Pin;
use std::sync::atomic::{AtomicU8, AtomicU64, AtomicUsize, Ordering};
use std::sync::{Arc, OnceLock};
use std::task::{Context, Poll};
use std::time::{Duration, Instant};
use tokio::sync::watch;
use tokio::task::JoinHandle;
use tonic::metadata::MetadataMap;
use tonic::{Request, Response, Status};
use tracing::Instrument;

/// Why the server could not start or stopped with an error.
#[derive(Debug, thiserror::Error)]
pub enum ServeError {
    #[error("invalid configuration: {0}")]
    Config(String),
    #[error("cannot listen on {addr}: {source}")]
    Bind {
        addr: SocketAddr,
        source: std::io::Error,
    },
    #[error("TLS: {0}")]
    Tls(String),
    #[error("metrics: {0}")]
    Metrics(String),
    #[error("loading the model: {0}")]
    Load(String),
    #[error("warming up the model: {0}")]
    WarmUp(String),
    #[error("gRPC server: {0}")]
    Transport(String),
}

/// What a loader produces: the running engine and the card it was built from.
pub struct Loaded {
    pub engine: Engine,
    pub card: ModelCard,
}

/// Builds the engine (on a blocking thread, while the server already answers health checks).
pub type Loader = Box<dyn FnOnce() -> Result<Loaded, String> + Send + 'static>;

/// The loader `deft serve` uses: the model card, ONNX Runtime, the sampler and the engine, as
/// configured.
pub fn model_loader(cfg: &ServeConfig, robot: Arc<Robot>) -> Loader {
    let model = cfg.model.clone();
    let steps = cfg.steps;
    let intra_threads = if cfg.intra_threads == 0 {
        std::thread::available_parallelism().map_or(1, |n| n.get())
    } else {
        cfg.intra_threads
    };
    let cuda = cfg.cuda;
    let engine_cfg = EngineConfig {
        max_batch: cfg.max_batch,
        queue_capacity: cfg.queue_capacity,
    };
    Box::new(move || {
        let card = ModelCard::load(&model, &robot)
            .map_err(|e| format!("model card {}: {e}", model.display()))?;
        let denoiser = OrtDenoiser::load(
            &card,
            &OrtOptions {
                intra_threads,
                cuda,
            },
        )
        .map_err(|e| e.to_string())?;
        let sampler = Sampler::from_card(&card, steps, None)?;
        let engine = Engine::start(Box::new(denoiser), sampler, engine_cfg)
            .map_err(|e| format!("starting the engine thread: {e}"))?;
        Ok(Loaded { engine, card })
    })
}

/// State shared by the handlers.
struct State {
    robot: Arc<Robot>,
    backend: OnceLock<Arc<Backend>>,
    phase: AtomicU8,
    in_flight: AtomicUsize,
    next_id: AtomicU64,
    id_prefix: u32,
    default_samples: usize,
}

const PHASE_STARTING: u8 = 0;
const PHASE_SERVING: u8 = 1;
const PHASE_DRAINING: u8 = 2;

impl State {
    fn phase(&self) -> Phase {
        match self.phase.load(Ordering::SeqCst) {
            PHASE_SERVING => Phase::Serving,
            PHASE_DRAINING => Phase::Draining,
            _ => Phase::Starting,
        }
    }

    /// The backend, or UNAVAILABLE while starting or draining.
    fn ready(&self) -> Result<Arc<Backend>, ServiceError> {
        match self.phase() {
            Phase::Draining => Err(ServiceError::Unavailable(
                "draining: the server is shutting down".into(),
            )),
            Phase::Starting => Err(ServiceError::Unavailable(
                "starting: the model is loading".into(),
            )),
            Phase::Serving => {
                self.backend.get().cloned().ok_or_else(|| {
                    ServiceError::Unavailable("starting: the model is loading".into())
                })
            }
        }
    }

    fn request_id(&self, metadata: &MetadataMap) -> String {
        metadata
            .get("x-request-id")
            .and_then(|v| v.to_str().ok())
            .filter(|s| !s.is_empty() && s.len() <= 128)
            .map(str::to_string)
            .unwrap_or_else(|| {
                format!(
                    "{:08x}-{:08x}",
                    self.id_prefix,
                    self.next_id.fetch_add(1, Ordering::Relaxed)
                )
            })
    }
}

/// Parse a `grpc-timeout` header value: up to 8 digits and a unit (H, M, S, m, u, n).
pub fn parse_grpc_timeout(v: &str) -> Option<Duration> {
    if v.len() < 2 || v.len() > 9 {
        return None;
    }
    let (digits, unit) = v.split_at(v.len() - 1);
    if !digits.bytes().all(|b| b.is_ascii_digit()) {
        return None;
    }
    let n: u64 = digits.parse().ok()?;
    Some(match unit {
        "H" => Duration::from_secs(n * 3600),
        "M" => Duration::from_secs(n * 60),
        "S" => Duration::from_secs(n),
        "m" => Duration::from_millis(n),
        "u" => Duration::from_micros(n),
        "n" => Duration::from_nanos(n),
        _ => return None,
    })
}

/// The deadline of a request from its `grpc-timeout`, a little early: tonic's own timer on the same
/// header would otherwise answer CANCELLED a moment before the engine answers DEADLINE_EXCEEDED.
fn deadline(received: Instant, metadata: &MetadataMap) -> Option<Instant> {
    let timeout = metadata
        .get("grpc-timeout")
        .and_then(|v| v.to_str().ok())
        .and_then(parse_grpc_timeout)?;
    let margin = (timeout / 20).min(Duration::from_millis(20));
    Some(received + timeout.saturating_sub(margin))
}

/// Aborts the spawned task when dropped (the client left or the deadline passed): the engine sees its
/// reply channel closed and drops the work.
struct AbortOnDrop<T>(JoinHandle<T>);

impl<T> Drop for AbortOnDrop<T> {
    fn drop(&mut self) {
        self.0.abort();
    }
}

impl<T> Future for AbortOnDrop<T> {
    type Output = Result<T, tokio::task::JoinError>;
    fn poll(mut self: Pin<&mut Self>, cx: &mut Context<'_>) -> Poll<Self::Output> {
        Pin::new(&mut self.0).poll(cx)
    }
}

struct InFlight<'a>(&'a AtomicUsize);

impl<'a> InFlight<'a> {
    fn new(c: &'a AtomicUsize) -> Self {
        let n = c.fetch_add(1, Ordering::SeqCst) + 1;
        ::metrics::gauge!("deft_requests_in_flight").set(n as f64);
        InFlight(c)
    }
}

impl Drop for InFlight<'_> {
    fn drop(&mut self) {
        let n = self.0.fetch_sub(1, Ordering::SeqCst).saturating_sub(1);
        ::metrics::gauge!("deft_requests_in_flight").set(n as f64);
    }
}

/// The `deft.v1.Planner` implementation.
struct PlannerService {
    state: Arc<State>,
}

/// Per-call facts handed to a handler body.
#[derive(Clone)]
struct Call {
    id: String,
    deadline: Option<Instant>,
}

impl PlannerService {
    /// The frame every handler runs in: request id and span, deadline, in-flight count, panic and
    /// cancellation safety, metrics, the one error mapping, the `x-request-id` response header.
    async fn call<T, F, Fut>(
        &self,
        method: &'static str,
        metadata: &MetadataMap,
        body: F,
    ) -> Result<Response<T>, Status>
    where
        T: Send + 'static,
        F: FnOnce(Arc<State>, Call) -> Fut,
        Fut: Future<Output = Result<T, ServiceError>> + Send + 'static,
    {
        let received = Instant::now();
        let state = &self.state;
        let _in_flight = InFlight::new(&state.in_flight);
        let call = Call {
            id: state.request_id(metadata),
            deadline: deadline(received, metadata),
        };
        let span = tracing::info_span!("request", method, request_id = %call.id);
        let id = call.id.clone();
        let dl = call.deadline;
        let task = AbortOnDrop(tokio::spawn(
            body(state.clone(), call).instrument(span.clone()),
        ));
        let joined = match dl {
            Some(d) => match tokio::time::timeout_at(d.into(), task).await {
                Ok(j) => j,
                Err(_) => Ok(Err(ServiceError::DeadlineExceeded { stage: "planning" })),
            },
            None => task.await,
        };
        let result = match joined {
            Ok(r) => r,
            Err(e) => Err(ServiceError::Internal(if e.is_panic() {
                "the handler panicked (a bug: please report it with the request id)".into()
            } else {
                "the handler was cancelled".into()
            })),
        };
        let elapsed = received.elapsed();
        let code = result
            .as_ref()
            .map_or_else(|e| e.code(), |_| tonic::Code::Ok);
        metrics::record_request(method, code_label(code), elapsed);
        let _enter = span.enter();
        let header = tonic::metadata::MetadataValue::try_from(id.as_str()).ok();
        match result {
            Ok(body) => {
                tracing::info!(
                    code = code_label(code),
                    elapsed_ms = elapsed.as_secs_f64() * 1e3,
                    "answered"
                );
                let mut resp = Response::new(body);
                if let Some(h) = header {
                    resp.metadata_mut().insert("x-request-id", h);
                }
                Ok(resp)
            }
            Err(e) => {
                match code {
                    tonic::Code::Internal => {
                        tracing::error!(code = code_label(code), error = %e, "failed")
                    }
                    _ => {
                        tracing::info!(code = code_label(code), error = %e, elapsed_ms = elapsed.as_secs_f64() * 1e3, "refused")
                    }
                }
                let mut status = e.to_status();
                if let Some(h) = header {
                    status.metadata_mut().insert("x-request-id", h);
                }
                Err(status)
            }
        }
    }
}

fn problem_context<'a>(robot: &'a Robot, card: &ModelCard) -> ProblemContext<'a> {
    ProblemContext {
        limits: &robot.limits,
        default_max_duration: card.horizon_s,
    }
}

/// `problem` of a request: required, converted, violations under `problem.`.
fn parse_problem(
    p: Option<pb::Problem>,
    ctx: ProblemContext<'_>,
    v: &mut Vec<Violation>,
) -> Option<Problem> {
    match p {
        None => {
            v.push(Violation::new("problem", "is required"));
            None
        }
        Some(p) => Problem::try_from((p, ctx))
            .map_err(|e| v.extend(nest("problem")(e)))
            .ok(),
    }
}

fn outcome_to_pb(out: PlanOutcome, names: &[String], request_id: String) -> pb::PlanResponse {
    let PlanOutcome {
        found,
        trajectory,
        report,
        planner,
        samples_tried,
        valid_samples,
        seed,
        timings,
        message,
    } = out;
    pb::PlanResponse {
        status: if found {
            pb::PlanStatus::Found
        } else {
            pb::PlanStatus::NoValidTrajectory
        } as i32,
        trajectory: trajectory.as_ref().map(|t| trajectory_to_pb(t, names)),
        report: report.as_ref().map(convert::report_to_pb),
        planner: planner.to_string(),
        samples_tried: samples_tried as u32,
        seed,
        timings: Some(pb::Timings {
            queue_seconds: timings.queue.as_secs_f64(),
            inference_seconds: timings.inference.as_secs_f64(),
            postprocess_seconds: timings.postprocess.as_secs_f64(),
            fallback_seconds: timings.fallback.as_secs_f64(),
            total_seconds: timings.total.as_secs_f64(),
        }),
        request_id,
        valid_samples: valid_samples as u32,
        message: message.unwrap_or_default(),
    }
}

async fn plan_body(
    state: Arc<State>,
    call: Call,
    req: pb::PlanRequest,
) -> Result<pb::PlanResponse, ServiceError> {
    let backend = state.ready()?;
    let card = backend.card();
    let pb::PlanRequest { problem, options } = req;
    let mut v = Vec::new();
    let problem = parse_problem(problem, problem_context(&state.robot, card), &mut v);
    let options = convert_options(options, &state, card, &mut v);
    let (Some(problem), Some(mut options)) = (problem, options) else {
        return Err(ServiceError::Invalid(v));
    };
    options.deadline = call.deadline;
    tracing::debug!(
        task = problem.task.name(),
        samples = options.samples,
        seed = options.seed,
        "plan"
    );
    let out = backend.plan(problem, options).await?;
    metrics::record_plan(out.planner.as_str(), out.found);
    Ok(outcome_to_pb(out, &state.robot.joint_names, call.id))
}

fn convert_options(
    o: Option<pb::PlanOptions>,
    state: &State,
    card: &ModelCard,
    v: &mut Vec<Violation>,
) -> Option<super::backend::PlanOptions> {
    super::backend::PlanOptions::try_from((
        o,
        OptionsContext {
            max_samples: MAX_SAMPLES_PER_REQUEST,
            max_steps: card.schedule.num_train_timesteps,
            default_samples: state.default_samples,
        },
    ))
    .map_err(|e| v.extend(nest("options")(e)))
    .ok()
}

async fn validate_body(
    state: Arc<State>,
    call: Call,
    req: pb::ValidateRequest,
) -> Result<pb::ValidateResponse, ServiceError> {
    let backend = state.ready()?;
    let pb::ValidateRequest {
        problem,
        trajectory,
        tolerances,
    } = req;
    let mut v = Vec::new();
    let problem = parse_problem(
        problem,
        problem_context(&state.robot, backend.card()),
        &mut v,
    );
    let trajectory = match trajectory {
        None => {
            v.push(Violation::new("trajectory", "is required"));
            None
        }
        Some(t) => Trajectory::try_from((t, state.robot.joint_names.as_slice()))
            .map_err(|e| v.extend(nest("trajectory")(e)))
            .ok(),
    };
    let tolerances = match tolerances {
        None => Some(None),
        Some(t) => crate::validate::Tolerances::try_from(t)
            .map(Some)
            .map_err(|e| v.extend(nest("tolerances")(e)))
            .ok(),
    };
    let (Some(problem), Some(trajectory), Some(tolerances)) = (problem, trajectory, tolerances)
    else {
        return Err(ServiceError::Invalid(v));
    };
    // The validator is CPU work: keep it off the async workers.
    let report = tokio::task::spawn_blocking(move || {
        backend.validate(&problem, &trajectory, tolerances.as_ref())
    })
    .await
    .map_err(|e| ServiceError::Internal(format!("validator task: {e}")))??;
    Ok(pb::ValidateResponse {
        report: Some(convert::report_to_pb(&report)),
        request_id: call.id,
    })
}

async fn model_info_body(
    state: Arc<State>,
    _call: Call,
    req: pb::GetModelInfoRequest,
) -> Result<pb::GetModelInfoResponse, ServiceError> {
    let pb::GetModelInfoRequest {} = req;
    let backend = state.ready()?;
    let card = backend.card();
    let engine = backend.engine();
    let sampler = engine.sampler();
    Ok(pb::GetModelInfoResponse {
        card_json: serde_json::to_string_pretty(&card.raw)
            .map_err(|e| ServiceError::Internal(format!("model card JSON: {e}")))?,
        name: card.name.clone(),
        schema_version: card.schema_version.clone(),
        robot: card.robot.clone(),
        joint_names: card.joint_names.clone(),
        horizon: card.horizon as u32,
        dt: card.dt,
        horizon_s: card.horizon_s,
        task_order: card.task_order.clone(),
        steps: sampler.steps() as u32,
        train_steps: card.schedule.num_train_timesteps as u32,
        scheduler: sampler.scheduler.name().to_string(),
        onnx_sha256: card.onnx.sha256.clone().unwrap_or_default(),
        max_samples: MAX_SAMPLES_PER_REQUEST as u32,
        max_batch: engine.config().max_batch as u32,
    })
}

#[tonic::async_trait]
impl pb::planner_server::Planner for PlannerService {
    async fn plan(
        &self,
        request: Request<pb::PlanRequest>,
    ) -> Result<Response<pb::PlanResponse>, Status> {
        let (metadata, _, msg) = request.into_parts();
        self.call("Plan", &metadata, move |s, c| plan_body(s, c, msg))
            .await
    }

    async fn validate(
        &self,
        request: Request<pb::ValidateRequest>,
    ) -> Result<Response<pb::ValidateResponse>, Status> {
        let (metadata, _, msg) = request.into_parts();
        self.call("Validate", &metadata, move |s, c| validate_body(s, c, msg))
            .await
    }

    async fn get_model_info(
        &self,
        request: Request<pb::GetModelInfoRequest>,
    ) -> Result<Response<pb::GetModelInfoResponse>, Status> {
        let (metadata, _, msg) = request.into_parts();
        self.call("GetModelInfo", &metadata, move |s, c| {
            model_info_body(s, c, msg)
        })
        .await
    }
}

/// A server started by [`start`].
pub struct RunningServer {
    /// The gRPC address it listens on (the real port when asked for port 0).
    pub grpc_addr: SocketAddr,
    /// The metrics address, unless metrics are off.
    pub metrics_addr: Option<SocketAddr>,
    shutdown: watch::Sender<bool>,
    task: JoinHandle<Result<(), ServeError>>,
    state: Arc<State>,
}

/// Starts the drain of a [`RunningServer`] from anywhere (a signal handler).
#[derive(Clone)]
pub struct ShutdownHandle(watch::Sender<bool>);

impl ShutdownHandle {
    /// Same as [`RunningServer::begin_shutdown`].
    pub fn begin_shutdown(&self) {
        let _ = self.0.send(true);
    }
}

impl RunningServer {
    /// A handle that can start the drain while another task waits for the server.
    pub fn shutdown_handle(&self) -> ShutdownHandle {
        ShutdownHandle(self.shutdown.clone())
    }

    /// Start draining: health NOT_SERVING, new calls UNAVAILABLE, no new connections; the calls in
    /// flight finish within the grace period. [`RunningServer::wait`] returns when it is over.
    pub fn begin_shutdown(&self) {
        let _ = self.shutdown.send(true);
    }

    /// Wait until the server has stopped (after a shutdown, or a failure to load the model).
    pub async fn wait(self) -> Result<(), ServeError> {
        match self.task.await {
            Ok(r) => r,
            Err(e) => Err(ServeError::Transport(format!("server task: {e}"))),
        }
    }

    /// Shut down and wait.
    pub async fn shutdown(self) -> Result<(), ServeError> {
        self.begin_shutdown();
        self.wait().await
    }

    /// Whether the model is loaded and warmed up and the server not draining.
    pub fn is_serving(&self) -> bool {
        self.state.phase() == Phase::Serving
    }

    /// Calls being answered now.
    pub fn in_flight(&self) -> usize {
        self.state.in_flight.load(Ordering::SeqCst)
    }
}

fn read(path: &std::path::Path) -> Result<Vec<u8>, ServeError> {
    std::fs::read(path).map_err(|e| ServeError::Tls(format!("cannot read {}: {e}", path.display())))
}

fn tls_config(cfg: &ServeConfig) -> Result<Option<tonic::transport::ServerTlsConfig>, ServeError> {
    use tonic::transport::{Certificate, Identity, ServerTlsConfig};
    let (Some(cert), Some(key)) = (&cfg.tls_cert, &cfg.tls_key) else {
        if cfg.tls_cert.is_some() || cfg.tls_key.is_some() || cfg.tls_client_ca.is_some() {
            return Err(ServeError::Tls(
                "--tls-cert and --tls-key go together (and --tls-client-ca needs both)".into(),
            ));
        }
        return Ok(None);
    };
    let mut tls = ServerTlsConfig::new().identity(Identity::from_pem(read(cert)?, read(key)?));
    if let Some(ca) = &cfg.tls_client_ca {
        tls = tls.client_ca_root(Certificate::from_pem(read(ca)?));
    }
    Ok(Some(tls))
}

/// Start serving: bind, answer health checks at once, load and warm up the model in the background.
pub async fn start(
    cfg: ServeConfig,
    robot: Arc<Robot>,
    loader: Loader,
) -> Result<RunningServer, ServeError> {
    cfg.check().map_err(ServeError::Config)?;
    let tls = tls_config(&cfg)?;
    let prometheus = match cfg.metrics_listen.0 {
        Some(_) => Some(metrics::install().map_err(ServeError::Metrics)?),
        None => None,
    };
    let listener = tokio::net::TcpListener::bind(cfg.listen)
        .await
        .map_err(|source| ServeError::Bind {
            addr: cfg.listen,
            source,
        })?;
    let grpc_addr = listener.local_addr().map_err(|source| ServeError::Bind {
        addr: cfg.listen,
        source,
    })?;
    let metrics_listener = match cfg.metrics_listen.0 {
        Some(addr) => Some(
            tokio::net::TcpListener::bind(addr)
                .await
                .map_err(|source| ServeError::Bind { addr, source })?,
        ),
        None => None,
    };
    let metrics_addr = match &metrics_listener {
        Some(l) => Some(l.local_addr().map_err(|source| ServeError::Bind {
            addr: grpc_addr,
            source,
        })?),
        None => None,
    };

    let (health, health_service) = Health::new().await;
    let state = Arc::new(State {
        robot: robot.clone(),
        backend: OnceLock::new(),
        phase: AtomicU8::new(PHASE_STARTING),
        in_flight: AtomicUsize::new(0),
        next_id: AtomicU64::new(0),
        id_prefix: rand::random(),
        default_samples: cfg.default_samples,
    });
    ::metrics::gauge!("deft_ready").set(0.0);

    let reflection_v1 = tonic_reflection::server::Builder::configure()
        .register_encoded_file_descriptor_set(pb::FILE_DESCRIPTOR_SET)
        .register_encoded_file_descriptor_set(tonic_health::pb::FILE_DESCRIPTOR_SET)
        .build_v1()
        .map_err(|e| ServeError::Transport(format!("reflection: {e}")))?;
    let reflection_v1alpha = tonic_reflection::server::Builder::configure()
        .register_encoded_file_descriptor_set(pb::FILE_DESCRIPTOR_SET)
        .register_encoded_file_descriptor_set(tonic_health::pb::FILE_DESCRIPTOR_SET)
        .build_v1alpha()
        .map_err(|e| ServeError::Transport(format!("reflection: {e}")))?;
    let planner = pb::planner_server::PlannerServer::new(PlannerService {
        state: state.clone(),
    })
    .max_decoding_message_size(cfg.max_message_bytes)
    .max_encoding_message_size(cfg.max_message_bytes);

    let mut builder = tonic::transport::Server::builder().tcp_nodelay(true);
    if let Some(tls) = tls {
        builder = builder
            .tls_config(tls)
            .map_err(|e| ServeError::Tls(e.to_string()))?;
    }
    let (shutdown_tx, shutdown_rx) = watch::channel(false);

    // The gRPC server stops accepting once the shutdown future resolves; it first flips health and
    // the phase, so that health watchers see NOT_SERVING and late calls get UNAVAILABLE.
    let drain_signal = {
        let mut rx = shutdown_rx.clone();
        let state = state.clone();
        let health = health.clone();
        async move {
            let _ = rx.wait_for(|v| *v).await;
            state.phase.store(PHASE_DRAINING, Ordering::SeqCst);
            ::metrics::gauge!("deft_ready").set(0.0);
            health.set(Phase::Draining).await;
            tracing::info!(
                in_flight = state.in_flight.load(Ordering::SeqCst),
                "draining: refusing new calls, finishing the ones in flight"
            );
        }
    };
    let grpc = builder
        .add_service(health_service)
        .add_service(reflection_v1)
        .add_service(reflection_v1alpha)
        .add_service(planner)
        .serve_with_incoming_shutdown(
            tonic::transport::server::TcpIncoming::from(listener).with_nodelay(Some(true)),
            drain_signal,
        );
    let mut grpc = tokio::spawn(grpc);

    // Metrics endpoint.
    let metrics_task = match (metrics_listener, prometheus) {
        (Some(l), Some(handle)) => {
            let state = state.clone();
            let app = axum::Router::new().route(
                "/metrics",
                axum::routing::get(move || {
                    let handle = handle.clone();
                    let state = state.clone();
                    async move {
                        if let Some(b) = state.backend.get() {
                            let s = b.engine().stats();
                            ::metrics::gauge!("deft_engine_active_samples")
                                .set(s.active_samples.load(Ordering::Relaxed) as f64);
                            ::metrics::gauge!("deft_engine_dropped_requests")
                                .set(s.dropped.load(Ordering::Relaxed) as f64);
                            ::metrics::gauge!("deft_engine_batches")
                                .set(s.batches.load(Ordering::Relaxed) as f64);
                        }
                        handle.run_upkeep();
                        (
                            [(
                                axum::http::header::CONTENT_TYPE,
                                "text/plain; version=0.0.4; charset=utf-8",
                            )],
                            handle.render(),
                        )
                    }
                }),
            );
            let mut rx = shutdown_rx.clone();
            Some(tokio::spawn(async move {
                axum::serve(l, app)
                    .with_graceful_shutdown(async move {
                        let _ = rx.wait_for(|v| *v).await;
                    })
                    .await
            }))
        }
        _ => None,
    };

    // Load and warm up; SERVING after.
    let loading = {
        let state = state.clone();
        let health = health.clone();
        let shutdown_tx = shutdown_tx.clone();
        tokio::spawn(async move {
            let t0 = Instant::now();
            let loaded = tokio::task::spawn_blocking(loader)
                .await
                .map_err(|e| ServeError::Load(format!("loader task: {e}")))?
                .map_err(ServeError::Load);
            let loaded = match loaded {
                Ok(l) => l,
                Err(e) => {
                    tracing::error!(error = %e, "cannot load the model; stopping");
                    let _ = shutdown_tx.send(true);
                    return Err(e);
                }
            };
            let Loaded { engine, card } = loaded;
            tracing::info!(model = %card.name, horizon = card.horizon, steps = engine.sampler().steps(), max_batch = engine.config().max_batch, load_ms = t0.elapsed().as_secs_f64() * 1e3, "model loaded");
            let backend = Arc::new(Backend::new(robot, engine, Arc::new(card)));
            match backend.warm_up(Duration::from_secs(120)).await {
                Ok(d) => tracing::info!(warmup_ms = d.as_secs_f64() * 1e3, "warm-up done"),
                Err(e) => {
                    tracing::error!(error = %e, "warm-up failed; stopping");
                    let _ = shutdown_tx.send(true);
                    return Err(ServeError::WarmUp(e.to_string()));
                }
            }
            let _ = state.backend.set(backend);
            // Do not flip back to SERVING if a shutdown began meanwhile.
            if state
                .phase
                .compare_exchange(
                    PHASE_STARTING,
                    PHASE_SERVING,
                    Ordering::SeqCst,
                    Ordering::SeqCst,
                )
                .is_ok()
            {
                health.set(Phase::Serving).await;
                ::metrics::gauge!("deft_ready").set(1.0);
                tracing::info!("SERVING");
            }
            Ok(())
        })
    };

    let drain = Duration::from_secs_f64(cfg.drain_seconds);
    let task = {
        let mut rx = shutdown_rx;
        tokio::spawn(async move {
            let served = tokio::select! {
                r = &mut grpc => Some(r),
                _ = rx.wait_for(|v| *v) => None,
            };
            let served = match served {
                Some(r) => r,
                None => match tokio::time::timeout(drain, &mut grpc).await {
                    Ok(r) => r,
                    Err(_) => {
                        tracing::warn!(
                            grace_s = drain.as_secs_f64(),
                            "grace period over; closing the calls still in flight"
                        );
                        grpc.abort();
                        Ok(Ok(()))
                    }
                },
            };
            if let Some(m) = metrics_task {
                m.abort();
            }
            // A loading failure is the reason for the stop: report it.
            if loading.is_finished() {
                if let Ok(Err(e)) = loading.await {
                    return Err(e);
                }
            } else {
                loading.abort();
            }
            match served {
                Ok(Ok(())) => {
                    tracing::info!("stopped");
                    Ok(())
                }
                Ok(Err(e)) => Err(ServeError::Transport(e.to_string())),
                Err(e) => Err(ServeError::Transport(format!("server task: {e}"))),
            }
        })
    };
    Ok(RunningServer {
        grpc_addr,
        metrics_addr,
        shutdown: shutdown_tx,
        task,
        state,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn grpc_timeout_header_parses() {
        assert_eq!(parse_grpc_timeout("100m"), Some(Duration::from_millis(100)));
        assert_eq!(parse_grpc_timeout("2S"), Some(Duration::from_secs(2)));
        assert_eq!(parse_grpc_timeout("1H"), Some(Duration::from_secs(3600)));
        assert_eq!(parse_grpc_timeout("5u"), Some(Duration::from_micros(5)));
        assert_eq!(parse_grpc_timeout("123456789S"), None);
        assert_eq!(parse_grpc_timeout("m"), None);
        assert_eq!(parse_grpc_timeout("1x"), None);
        assert_eq!(parse_grpc_timeout("-1S"), None);
    }
}
