//! The server: the `deft.v1.Planner` handlers, health, reflection, the metrics endpoint, the model
//! loading and warm-up, and graceful shutdown.
//!
//! Lifecycle ([`start`], [`Lifecycle`]): bind both listeners, serve at once with health NOT_SERVING
//! (Planner RPCs answer UNAVAILABLE), load the model on a blocking thread, run one real engine call,
//! then SERVING. [`RunningServer::begin_shutdown`] (SIGTERM/SIGINT in `deft serve`) turns health
//! NOT_SERVING, refuses new Planner calls with UNAVAILABLE, stops accepting connections and lets the
//! calls in flight finish within the grace period.

use super::auth::{AuthError, Tokens};
use super::backend::{Backend, PlanOptions};
use super::config::{ConfigError, ServeConfig, TlsError};
use super::convert::{self, OptionsContext, ProblemContext, optional, required};
use super::convert_goal::pose_goal_solution_to_pb;
use super::convert_padding;
use super::convert_scene;
use super::convert_sequence;
use super::error::{ServiceError, code_label};
use super::guard::{Guarded, Reached};
use super::health::{Lifecycle, Phase};
use super::loader::{LoadError, Loaded, Loader};
use super::metrics::{self, InFlight, MetricsError};
use super::pb;
use super::scenes;
use crate::convert::FromProto;
use deft_core::problem::Problem;
use deft_core::robot::Robot;
use deft_core::scene::{SceneStore, StoreError};
use deft_core::trajectory::Trajectory;
use deft_core::validate::{Stop, Tolerances};
use deft_diffusion::ModelCard;
use deft_diffusion::engine::MAX_SAMPLES_PER_REQUEST;
use deft_planning::GoalProblem;
use std::future::Future;
use std::net::SocketAddr;
use std::pin::Pin;
use std::sync::atomic::{AtomicU64, AtomicUsize, Ordering};
use std::sync::{Arc, OnceLock};
use std::task::{Context, Poll};
use std::time::{Duration, Instant};
use tokio::net::TcpListener;
use tokio::sync::watch;
use tokio::task::{JoinError, JoinHandle};
use tonic::metadata::MetadataMap;
use tonic::{Request, Response, Status};
use tracing::Instrument;

/// Why the server could not start or stopped with an error.
#[derive(Debug, thiserror::Error)]
pub enum ServeError {
    #[error("invalid configuration: {0}")]
    Config(#[from] ConfigError),
    #[error("cannot listen on {addr}: {source}")]
    Bind {
        addr: SocketAddr,
        source: std::io::Error,
    },
    #[error("TLS: {0}")]
    Tls(#[from] TlsError),
    #[error("--auth-token-file: {0}")]
    Auth(#[from] AuthError),
    #[error("metrics: {0}")]
    Metrics(#[from] MetricsError),
    #[error("loading the model: {0}")]
    Load(#[from] LoadError),
    #[error("--scene-dir: {0}")]
    Scenes(#[from] StoreError),
    #[error("loading the model: loader task: {0}")]
    LoaderTask(JoinError),
    #[error("warming up the model: {0}")]
    WarmUp(ServiceError),
    #[error("gRPC server: reflection: {0}")]
    Reflection(#[from] tonic_reflection::server::Error),
    #[error("gRPC server: {0}")]
    Transport(#[from] tonic::transport::Error),
    #[error("gRPC server: server task: {0}")]
    Task(JoinError),
}

/// State shared by the handlers.
struct State {
    robot: Arc<Robot>,
    backend: OnceLock<Arc<Backend>>,
    lifecycle: Lifecycle,
    in_flight: AtomicUsize,
    next_id: AtomicU64,
    id_prefix: u32,
    default_samples: usize,
    /// Issue 23: the scaling factors of requests that do not set them.
    default_scaling: deft_core::problem::Scaling,
    /// Validate calls sweeping now: one permit each, held by the blocking task until its sweep ends.
    validate_permits: Arc<tokio::sync::Semaphore>,
    validate_limit: usize,
    validate_max_configurations: usize,
    /// CPU time one Validate call's sweeps may spend (`--validate-work-budget-seconds`).
    validate_work_budget: Duration,
    /// Plan and PlanSequence calls planning now (issue 28): one permit each, held until the answer.
    plan_permits: Arc<tokio::sync::Semaphore>,
    plan_limit: usize,
    /// Stored scenes (PutScene); `--scene-dir` persists them.
    scenes: Arc<SceneStore>,
}

impl State {
    /// The backend, or UNAVAILABLE while starting or draining.
    fn ready(&self) -> Result<Arc<Backend>, ServiceError> {
        let starting = || ServiceError::Unavailable("starting: the model is loading".into());
        match self.lifecycle.phase() {
            Phase::Draining => Err(ServiceError::Unavailable(
                "draining: the server is shutting down".into(),
            )),
            Phase::Starting => Err(starting()),
            Phase::Serving => self.backend.get().cloned().ok_or_else(starting),
        }
    }

    /// A plan permit (`--max-plans-in-flight`), or RESOURCE_EXHAUSTED with RetryInfo at once, counted
    /// in `deft_plans_rejected_total{method}`.
    fn plan_permit(
        &self,
        method: &'static str,
    ) -> Result<tokio::sync::OwnedSemaphorePermit, ServiceError> {
        self.plan_permits.clone().try_acquire_owned().map_err(|_| {
            metrics::record_plan_rejected(Some(method));
            ServiceError::PlannerBusy {
                limit: self.plan_limit,
            }
        })
    }

    /// UNAVAILABLE while draining (the scene RPCs need no model: they answer while starting).
    fn accepting(&self) -> Result<Arc<SceneStore>, ServiceError> {
        match self.lifecycle.phase() {
            Phase::Draining => Err(ServiceError::Unavailable(
                "draining: the server is shutting down".into(),
            )),
            _ => Ok(self.scenes.clone()),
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

    fn problem_context(&self, card: &ModelCard) -> ProblemContext<'_> {
        ProblemContext {
            limits: &self.robot.limits,
            default_max_duration: card.horizon_s,
            scenes: &self.scenes,
        }
    }

    fn options_context(&self, card: &ModelCard) -> OptionsContext {
        OptionsContext {
            max_samples: MAX_SAMPLES_PER_REQUEST,
            max_steps: card.schedule.num_train_timesteps,
            default_samples: self.default_samples,
            default_scaling: self.default_scaling,
        }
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

/// The `deft.v1.Planner` implementation.
struct PlannerService {
    state: Arc<State>,
}

/// Per-call facts handed to a handler body.
#[derive(Clone)]
struct Call {
    id: String,
    deadline: Option<Instant>,
    /// The request's span (the body runs in it; the engine records the request's events in it).
    span: tracing::Span,
}

impl PlannerService {
    /// The frame every handler runs in: request id and span, deadline, in-flight count, panic and
    /// cancellation safety, the one error mapping, the `x-request-id` response header. (The answer
    /// is counted in the metrics by [`Guarded`], which also sees the answers given before a handler.)
    async fn call<T, F, Fut>(
        &self,
        method: &'static str,
        metadata: &MetadataMap,
        extensions: &tonic::Extensions,
        body: F,
    ) -> Result<Response<T>, Status>
    where
        T: Send + 'static,
        F: FnOnce(Arc<State>, Call) -> Fut,
        Fut: Future<Output = Result<T, ServiceError>> + Send + 'static,
    {
        let received = Instant::now();
        if let Some(r) = extensions.get::<Reached>() {
            r.mark();
        }
        let state = &self.state;
        let _in_flight = InFlight::new(&state.in_flight);
        let id = state.request_id(metadata);
        let span = metrics::request_span(method, &id);
        let call = Call {
            id: id.clone(),
            deadline: deadline(received, metadata),
            span: span.clone(),
        };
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
        // Counted by the frame around the service (`guard`), with the code the client receives.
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

async fn plan_body(
    state: Arc<State>,
    call: Call,
    req: pb::PlanRequest,
) -> Result<pb::PlanResponse, ServiceError> {
    let backend = state.ready()?;
    let card = backend.card();
    let pb::PlanRequest {
        mut problem,
        options,
    } = req;
    let mut v = Vec::new();
    let world = convert_scene::problem_world(&state.scenes, problem.as_mut(), &mut v);
    let problem = required(
        "problem",
        problem,
        |p| GoalProblem::from_proto((p, state.problem_context(card))),
        &mut v,
    );
    // Options are optional as a whole: their conversion applies the defaults to an absent message.
    let options = PlanOptions::try_from((options, state.options_context(card)))
        .map_err(|e| v.extend(convert::nest("options")(e)))
        .ok();
    let (Some(problem), Some(mut options), Some(world)) = (problem, options, world) else {
        return Err(ServiceError::Invalid(v));
    };
    options.deadline = call.deadline;
    // Every planner (classical included) runs under a plan permit, held until the answer.
    let _permit = state.plan_permit("Plan")?;
    tracing::debug!(
        task = problem.task.name(),
        samples = options.samples,
        seed = options.seed,
        "plan"
    );
    let (out, resolved) = backend.plan_goal(problem, options, world.obstacles).await?;
    metrics::record_plan(&call.span, out.planner.as_str(), out.found, &out.timings);
    metrics::record_answer(out.strategy, out.planner);
    let mut resp = convert::outcome_to_pb(out, &state.robot.joint_names, call.id);
    resp.goal = resolved.problem.goal.to_vec();
    resp.pose_goal_solution = resolved
        .pose_solution
        .as_ref()
        .map(pose_goal_solution_to_pb);
    (resp.scene_id, resp.scene_version) = world.stored.unwrap_or_default();
    Ok(resp)
}

/// issue 14: PlanSequence (conversions in `convert_sequence.rs`, planning in `planning::sequence`).
async fn plan_sequence_body(
    state: Arc<State>,
    call: Call,
    req: pb::PlanSequenceRequest,
) -> Result<pb::PlanSequenceResponse, ServiceError> {
    let backend = state.ready()?;
    let card = backend.card();
    let ctx = (state.problem_context(card), state.options_context(card));
    let (seq, mut options) =
        convert_sequence::sequence_request(req, ctx.0, ctx.1).map_err(ServiceError::Invalid)?;
    options.deadline = call.deadline;
    let _permit = state.plan_permit("PlanSequence")?;
    let seed = options.seed;
    let out = backend.plan_sequence(&seq, options).await?;
    let names = &state.robot.joint_names;
    Ok(convert_sequence::sequence_outcome_to_pb(
        out, names, call.id, seed,
    ))
}

async fn validate_body(
    state: Arc<State>,
    call: Call,
    req: pb::ValidateRequest,
) -> Result<pb::ValidateResponse, ServiceError> {
    let backend = state.ready()?;
    let pb::ValidateRequest {
        mut problem,
        trajectory,
        tolerances,
        robot_padding,
        segments,
        max_velocity_scaling_factor,
        max_acceleration_scaling_factor,
        max_jerk_scaling_factor,
    } = req;
    let mut v = Vec::new();
    v.extend(convert_padding::robot_padding(robot_padding));
    let scaling = super::convert_scaling::scaling(
        max_velocity_scaling_factor,
        max_acceleration_scaling_factor,
        max_jerk_scaling_factor,
        state.default_scaling,
        &mut v,
    );
    let world = convert_scene::problem_world(&state.scenes, problem.as_mut(), &mut v);
    let problem = required(
        "problem",
        problem,
        |p| Problem::from_proto((p, state.problem_context(backend.card()))),
        &mut v,
    );
    let names = state.robot.joint_names.as_slice();
    let trajectory = required(
        "trajectory",
        trajectory,
        |t| Trajectory::from_proto((t, names)),
        &mut v,
    );
    let tolerances = optional("tolerances", tolerances, Tolerances::try_from, &mut v);
    let (Some(mut problem), Some(trajectory), Some(tolerances), Some(world), true) =
        (problem, trajectory, tolerances, world, v.is_empty())
    else {
        return Err(ServiceError::Invalid(v));
    };
    problem.scaling = scaling;
    let pieces = convert_sequence::validate_segments(segments, &problem, &trajectory)
        .map_err(ServiceError::Invalid)?;
    // The validator is CPU work: keep it off the async workers, at most `validate_limit` at once (the
    // blocking task holds the permit until its sweep ends), stopped at the deadline or when this
    // future is dropped (the caller left, the deadline passed, the grace period ended).
    let permit = state
        .validate_permits
        .clone()
        .try_acquire_owned()
        .map_err(|_| ServiceError::ValidatorBusy {
            limit: state.validate_limit,
        })?;
    let stop = Stop::new(call.deadline).with_budget(state.validate_work_budget);
    let _cancel = stop.cancel_on_drop();
    let max_configurations = state.validate_max_configurations;
    let (obstacles, stored) = (world.obstacles, world.stored);
    let report = tokio::task::spawn_blocking(move || {
        let _permit = permit;
        let tol = tolerances.as_ref();
        let check = |p: &Problem, t: &Trajectory, o: &deft_core::robot::Obstacles| {
            backend.validate(p, t, tol, robot_padding, o, max_configurations, &stop)
        };
        let whole = check(&problem, &trajectory, &obstacles)?;
        let parts = pieces
            .iter()
            .map(|(p, t, held)| match held {
                None => check(p, t, &obstacles),
                Some(a) => check(p, t, &obstacles.holding(a)),
            })
            .collect::<Result<Vec<_>, _>>()?;
        Ok::<_, ServiceError>((whole, parts))
    })
    .await
    .map_err(|e| ServiceError::Internal(format!("validator task: {e}")))??;
    let (scene_id, scene_version) = stored.unwrap_or_default();
    Ok(pb::ValidateResponse {
        report: Some(convert::report_to_pb(&report.0)),
        request_id: call.id,
        segment_reports: report.1.iter().map(convert::report_to_pb).collect(),
        scene_id,
        scene_version,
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
        onnx_sha256: card.onnx_file_sha256.clone(),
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
        let (metadata, ext, msg) = request.into_parts();
        self.call("Plan", &metadata, &ext, move |s, c| plan_body(s, c, msg))
            .await
    }

    async fn validate(
        &self,
        request: Request<pb::ValidateRequest>,
    ) -> Result<Response<pb::ValidateResponse>, Status> {
        let (metadata, ext, msg) = request.into_parts();
        self.call("Validate", &metadata, &ext, move |s, c| {
            validate_body(s, c, msg)
        })
        .await
    }

    async fn plan_sequence(
        &self,
        request: Request<pb::PlanSequenceRequest>,
    ) -> Result<Response<pb::PlanSequenceResponse>, Status> {
        let (metadata, ext, msg) = request.into_parts();
        self.call("PlanSequence", &metadata, &ext, move |s, c| {
            plan_sequence_body(s, c, msg)
        })
        .await
    }

    async fn get_model_info(
        &self,
        request: Request<pb::GetModelInfoRequest>,
    ) -> Result<Response<pb::GetModelInfoResponse>, Status> {
        let (metadata, ext, msg) = request.into_parts();
        self.call("GetModelInfo", &metadata, &ext, move |s, c| {
            model_info_body(s, c, msg)
        })
        .await
    }

    // issue 13: stored scenes (`scenes.rs`).
    async fn put_scene(
        &self,
        request: Request<pb::PutSceneRequest>,
    ) -> Result<Response<pb::PutSceneResponse>, Status> {
        let (metadata, ext, msg) = request.into_parts();
        let body = |s: Arc<State>, _| async move { scenes::put(s.accepting()?, msg).await };
        self.call("PutScene", &metadata, &ext, body).await
    }

    async fn get_scene(
        &self,
        request: Request<pb::GetSceneRequest>,
    ) -> Result<Response<pb::GetSceneResponse>, Status> {
        let (metadata, ext, msg) = request.into_parts();
        let body = |s: Arc<State>, _| async move { scenes::get(&*s.accepting()?, msg) };
        self.call("GetScene", &metadata, &ext, body).await
    }

    async fn list_scenes(
        &self,
        request: Request<pb::ListScenesRequest>,
    ) -> Result<Response<pb::ListScenesResponse>, Status> {
        let (metadata, ext, msg) = request.into_parts();
        let body = |s: Arc<State>, _| async move { Ok(scenes::list(&*s.accepting()?, msg)) };
        self.call("ListScenes", &metadata, &ext, body).await
    }

    async fn delete_scene(
        &self,
        request: Request<pb::DeleteSceneRequest>,
    ) -> Result<Response<pb::DeleteSceneResponse>, Status> {
        let (metadata, ext, msg) = request.into_parts();
        let body = |s: Arc<State>, _| async move { scenes::delete(s.accepting()?, msg).await };
        self.call("DeleteScene", &metadata, &ext, body).await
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
        self.task.await.unwrap_or_else(|e| Err(ServeError::Task(e)))
    }

    /// Shut down and wait.
    pub async fn shutdown(self) -> Result<(), ServeError> {
        self.begin_shutdown();
        self.wait().await
    }

    /// Whether the model is loaded and warmed up and the server not draining.
    pub fn is_serving(&self) -> bool {
        self.state.lifecycle.phase() == Phase::Serving
    }

    /// Calls being answered now.
    pub fn in_flight(&self) -> usize {
        self.state.in_flight.load(Ordering::SeqCst)
    }
}

async fn bind(addr: SocketAddr) -> Result<(TcpListener, SocketAddr), ServeError> {
    let bind_err = |source| ServeError::Bind { addr, source };
    let listener = TcpListener::bind(addr).await.map_err(bind_err)?;
    let local = listener.local_addr().map_err(bind_err)?;
    Ok((listener, local))
}

/// Start serving: bind, answer health checks at once, load and warm up the model in the background.
pub async fn start(
    cfg: ServeConfig,
    robot: Arc<Robot>,
    loader: Loader,
) -> Result<RunningServer, ServeError> {
    cfg.check()?;
    // The server's default robot padding (issue 18): on the robot every request starts from.
    let robot = if cfg.robot_padding != robot.robot_padding() {
        Arc::new(robot.with_robot_padding(cfg.robot_padding).map_err(|_| {
            ConfigError::RobotPadding {
                padding: cfg.robot_padding,
                max: deft_core::robot::MAX_ROBOT_PADDING,
            }
        })?)
    } else {
        robot
    };
    let tls = cfg.tls()?;
    let tokens = cfg.tokens()?.map(Arc::new);
    let prometheus = cfg
        .metrics_listen
        .0
        .map(|_| metrics::install())
        .transpose()?;
    let (listener, grpc_addr) = bind(cfg.listen).await?;
    let metrics_listener = match cfg.metrics_listen.0 {
        Some(addr) => Some(bind(addr).await?),
        None => None,
    };
    let metrics_addr = metrics_listener.as_ref().map(|(_, a)| *a);
    let scenes = match &cfg.scene_dir {
        Some(dir) => SceneStore::open(dir)?,
        None => SceneStore::in_memory(),
    };
    metrics::record_scene_write(None, scenes.len());
    metrics::record_plan_rejected(None);
    let (lifecycle, health) = Lifecycle::new().await;
    let state = Arc::new(State {
        robot,
        backend: OnceLock::new(),
        lifecycle,
        in_flight: AtomicUsize::new(0),
        next_id: AtomicU64::new(0),
        id_prefix: rand::random(),
        default_samples: cfg.default_samples,
        default_scaling: cfg.default_scaling(),
        validate_permits: Arc::new(tokio::sync::Semaphore::new(cfg.validate_permits())),
        validate_limit: cfg.validate_permits(),
        validate_max_configurations: cfg.validate_max_configurations,
        validate_work_budget: Duration::from_secs_f64(cfg.validate_work_budget_seconds),
        plan_permits: Arc::new(tokio::sync::Semaphore::new(cfg.plan_permits())),
        plan_limit: cfg.plan_permits(),
        scenes: Arc::new(scenes),
    });
    let (shutdown_tx, shutdown_rx) = watch::channel(false);

    let grpc = tokio::spawn(
        grpc_router(&cfg, tls, tokens.clone(), health, state.clone())?
            .serve_with_incoming_shutdown(
                tonic::transport::server::TcpIncoming::from(listener).with_nodelay(Some(true)),
                drain_signal(state.clone(), shutdown_rx.clone()),
            ),
    );
    if let (Some(t), Some(addr)) = (&tokens, metrics_addr)
        && !cfg.metrics_require_token
        && !addr.ip().is_loopback()
    {
        tracing::warn!(%addr, tokens = t.len(), "Planner calls need a bearer token but /metrics is open on a non-loopback address: pass --metrics-require-token or --metrics-listen 127.0.0.1:PORT");
    }
    let metrics_tokens = tokens.clone().filter(|_| cfg.metrics_require_token);
    let metrics_task = metrics_listener.zip(prometheus).map(|((l, _), handle)| {
        let s = state.clone();
        let engine = move || s.backend.get().map(|b| b.engine().clone());
        metrics::spawn_endpoint(l, handle, engine, metrics_tokens, shutdown_rx.clone())
    });
    let loading = tokio::spawn(load_and_warm_up(state.clone(), loader, shutdown_tx.clone()));
    let drain = Duration::from_secs_f64(cfg.drain_seconds);
    let task = tokio::spawn(supervise(grpc, metrics_task, loading, shutdown_rx, drain));
    Ok(RunningServer {
        grpc_addr,
        metrics_addr,
        shutdown: shutdown_tx,
        task,
        state,
    })
}

/// The gRPC services: health, reflection (v1 and v1alpha) and the planner in its frame
/// ([`Guarded`]: bearer tokens, undecodable bodies, one count per answer), with the message size
/// limits and TLS.
fn grpc_router<H: tonic_health::pb::health_server::Health>(
    cfg: &ServeConfig,
    tls: Option<tonic::transport::ServerTlsConfig>,
    tokens: Option<Arc<Tokens>>,
    health: tonic_health::pb::health_server::HealthServer<H>,
    state: Arc<State>,
) -> Result<tonic::transport::server::Router, ServeError> {
    let reflection = || {
        tonic_reflection::server::Builder::configure()
            .register_encoded_file_descriptor_set(pb::FILE_DESCRIPTOR_SET)
            .register_encoded_file_descriptor_set(tonic_health::pb::FILE_DESCRIPTOR_SET)
    };
    let planner = pb::planner_server::PlannerServer::new(PlannerService { state })
        .max_decoding_message_size(cfg.max_message_bytes)
        .max_encoding_message_size(cfg.max_message_bytes);
    let planner = Guarded::new(planner, tokens);
    let mut builder = tonic::transport::Server::builder().tcp_nodelay(true);
    if let Some(tls) = tls {
        builder = builder.tls_config(tls).map_err(TlsError::from)?;
    }
    Ok(builder
        .add_service(health)
        .add_service(reflection().build_v1()?)
        .add_service(reflection().build_v1alpha()?)
        .add_service(planner))
}

/// Resolves when a shutdown begins, after turning the lifecycle to draining (health NOT_SERVING, late
/// calls UNAVAILABLE); the gRPC server then stops accepting connections.
async fn drain_signal(state: Arc<State>, mut shutdown: watch::Receiver<bool>) {
    let _ = shutdown.wait_for(|v| *v).await;
    state.lifecycle.drain().await;
    tracing::info!(
        in_flight = state.in_flight.load(Ordering::SeqCst),
        "draining: refusing new calls, finishing the ones in flight"
    );
}

/// Load the model (on a blocking thread), warm it up, then SERVING. A failure stops the server and is
/// its reason.
async fn load_and_warm_up(
    state: Arc<State>,
    loader: Loader,
    shutdown: watch::Sender<bool>,
) -> Result<(), ServeError> {
    let stop = |e: ServeError, what: &str| {
        tracing::error!(error = %e, "{what}; stopping");
        let _ = shutdown.send(true);
        Err(e)
    };
    let t0 = Instant::now();
    let Loaded { engine, card } = match tokio::task::spawn_blocking(loader).await {
        Ok(Ok(l)) => l,
        Ok(Err(e)) => return stop(e.into(), "cannot load the model"),
        Err(e) => return stop(ServeError::LoaderTask(e), "cannot load the model"),
    };
    tracing::info!(
        model = %card.name,
        horizon = card.horizon,
        steps = engine.sampler().steps(),
        max_batch = engine.config().max_batch,
        load_ms = t0.elapsed().as_secs_f64() * 1e3,
        "model loaded"
    );
    let backend = Arc::new(Backend::new(state.robot.clone(), engine, Arc::new(card)));
    match backend.warm_up(Duration::from_secs(120)).await {
        Ok(d) => tracing::info!(warmup_ms = d.as_secs_f64() * 1e3, "warm-up done"),
        Err(e) => return stop(ServeError::WarmUp(e), "warm-up failed"),
    }
    let failures = backend.engine().consecutive_failures();
    let _ = state.backend.set(backend);
    // Not SERVING if a shutdown began meanwhile.
    if state.lifecycle.serve().await {
        tracing::info!("SERVING");
        tokio::spawn(follow_engine(state, failures, shutdown.subscribe()));
    }
    Ok(())
}

/// How often an unhealthy engine is probed with one warm-up call (a server that health checks
/// route around may get no request that could succeed).
const PROBE_INTERVAL: Duration = Duration::from_secs(5);

/// Health follows the engine until the drain: NOT_SERVING after
/// [`super::health::UNHEALTHY_AFTER_FAILURES`] consecutive failed denoiser calls, SERVING again after
/// a successful one (a request's or the probe's).
async fn follow_engine(
    state: Arc<State>,
    mut failures: watch::Receiver<usize>,
    mut shutdown: watch::Receiver<bool>,
) {
    loop {
        let n = *failures.borrow_and_update();
        let ok = n < super::health::UNHEALTHY_AFTER_FAILURES;
        if ok != state.lifecycle.engine_healthy() {
            if ok {
                tracing::info!("the engine answers again; SERVING");
            } else {
                tracing::error!(
                    consecutive_failures = n,
                    "the engine keeps failing; NOT_SERVING"
                );
            }
        }
        state.lifecycle.set_engine_healthy(ok).await;
        let probe = async {
            if ok {
                std::future::pending::<()>().await;
            }
            tokio::time::sleep(PROBE_INTERVAL).await;
            if let Some(b) = state.backend.get() {
                let _ = b.warm_up(PROBE_INTERVAL).await;
            }
        };
        tokio::select! {
            changed = failures.changed() => if changed.is_err() { return },
            _ = shutdown.wait_for(|v| *v) => return,
            () = probe => {}
        }
    }
}

/// Wait for the gRPC server to end (or, after a shutdown began, at most the grace period), then
/// stop the metrics endpoint and report why the server stopped: a loading failure first.
async fn supervise(
    mut grpc: JoinHandle<Result<(), tonic::transport::Error>>,
    metrics_task: Option<JoinHandle<std::io::Result<()>>>,
    loading: JoinHandle<Result<(), ServeError>>,
    mut shutdown: watch::Receiver<bool>,
    drain: Duration,
) -> Result<(), ServeError> {
    let served = tokio::select! {
        r = &mut grpc => Some(r),
        _ = shutdown.wait_for(|v| *v) => None,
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
    // A loader still waiting for its blocking thread or the warm-up is cancelled at that await. One
    // that has already signalled the stop but whose task has not completed yet (its thread was
    // preempted in between; `is_finished` would say false) is running, not waiting: the abort does not
    // touch it and its failure is awaited here. A failed load is never reported as a clean stop.
    loading.abort();
    if let Ok(Err(e)) = loading.await {
        return Err(e);
    }
    match served {
        Ok(Ok(())) => {
            tracing::info!("stopped");
            Ok(())
        }
        Ok(Err(e)) => Err(ServeError::Transport(e)),
        Err(e) => Err(ServeError::Task(e)),
    }
}

#[cfg(test)]
#[path = "server_tests.rs"]
mod tests;
