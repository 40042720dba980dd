//! The server's lifecycle: [`start`] binds both listeners, serves at once with health NOT_SERVING
//! (Planner RPCs answer UNAVAILABLE), loads the model on a blocking thread, runs one real engine
//! call, then SERVING; health follows the engine afterwards. [`RunningServer::begin_shutdown`]
//! (SIGTERM/SIGINT in `deft serve`) turns health NOT_SERVING, refuses new Planner calls with
//! UNAVAILABLE, stops accepting connections and lets the calls in flight finish within the grace
//! period. Beside the planner (`handlers/`): health, reflection, TLS and the metrics endpoint.

use super::auth::{AuthError, Tokens};
use super::backend::Backend;
use super::config::{ConfigError, ServeConfig, TlsError};
use super::error::ServiceError;
use super::guard::Guarded;
use super::handlers::PlannerService;
use super::handlers::state::State;
use super::health::{Lifecycle, Phase, UNHEALTHY_AFTER_FAILURES};
use super::loader::{LoadError, Loaded, Loader};
use super::metrics::{self, MetricsError};
use super::pb;
use super::scenes::config::StoreConfigError;
use super::scenes::{Scenes, ScenesError};
use deft_core::robot::Robot;
use std::net::SocketAddr;
use std::sync::atomic::{AtomicU64, AtomicUsize, Ordering};
use std::sync::{Arc, OnceLock};
use std::time::{Duration, Instant};
use tokio::net::TcpListener;
use tokio::sync::watch;
use tokio::task::{JoinError, JoinHandle};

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
    Scenes(#[from] ScenesError),
    #[error("scene store: {0}")]
    SceneStoreConfig(#[from] StoreConfigError),
    #[error("loading the model: loader task: {0}")]
    LoaderTask(#[source] JoinError),
    #[error("warming up the model: {0}")]
    WarmUp(#[source] ServiceError),
    #[error("gRPC server: reflection: {0}")]
    Reflection(#[from] tonic_reflection::server::Error),
    #[error("gRPC server: {0}")]
    Transport(#[from] tonic::transport::Error),
    #[error("gRPC server: server task: {0}")]
    Task(#[source] JoinError),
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
    pub fn wait(self) -> BoxFuture<Result<(), ServeError>> {
        Box::pin(async move { self.task.await.unwrap_or_else(|e| Err(ServeError::Task(e))) })
    }

    /// Shut down and wait.
    pub fn shutdown(self) -> BoxFuture<Result<(), ServeError>> {
        self.begin_shutdown();
        self.wait()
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

/// A boxed future: what the entry points other crates await return. An `async fn`'s state machine is
/// compiled again in every crate that polls it (release builds share no generic instances between
/// crates), and `start`'s holds the whole server: tonic, h2, hyper and axum were compiled once more in
/// the CLI, the evaluation and each test binary (~40 s of CPU in a clean build). Behind a box they are
/// compiled here only; the cost is one allocation per server start.
pub type BoxFuture<T> = std::pin::Pin<Box<dyn std::future::Future<Output = T> + Send + 'static>>;

/// Start serving: bind, answer health checks at once, load and warm up the model in the background.
pub fn start(
    cfg: ServeConfig,
    robot: Arc<Robot>,
    loader: Loader,
) -> BoxFuture<Result<RunningServer, ServeError>> {
    Box::pin(start_boxed(cfg, robot, loader))
}

async fn start_boxed(
    cfg: ServeConfig,
    robot: Arc<Robot>,
    loader: Loader,
) -> Result<RunningServer, ServeError> {
    cfg.check()?;
    // The server's default robot padding: on the robot every request starts from.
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
    let choice = cfg.scene_store.choice(cfg.scene_dir.as_deref())?;
    let (scenes, stored) = Scenes::open(&choice).await?;
    metrics::record_scene_write(None, stored);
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
        scenes,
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
        // The gauges read from live state, published at each scrape.
        let publish_gauges = move || {
            if let Some(b) = s.backend.get() {
                metrics::publish_engine_gauges(b.engine().stats());
            }
            metrics::publish_in_flight(&s.in_flight);
        };
        metrics::spawn_endpoint(
            l,
            handle,
            publish_gauges,
            metrics_tokens,
            shutdown_rx.clone(),
        )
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
/// [`UNHEALTHY_AFTER_FAILURES`] consecutive failed denoiser calls, SERVING again after
/// a successful one (a request's or the probe's).
async fn follow_engine(
    state: Arc<State>,
    mut failures: watch::Receiver<usize>,
    mut shutdown: watch::Receiver<bool>,
) {
    loop {
        let n = *failures.borrow_and_update();
        let ok = n < UNHEALTHY_AFTER_FAILURES;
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
mod tests {
    use super::*;

    /// The loader signals the stop, then its thread is preempted before its task completes (what a
    /// loaded machine does): the supervisor must still report the load failure, never a clean stop.
    #[tokio::test(flavor = "multi_thread", worker_threads = 2)]
    async fn a_load_failure_is_reported_even_when_the_loader_is_slow_to_finish() {
        for _ in 0..5 {
            let (tx, rx) = watch::channel(false);
            // The gRPC server notices the drain on the other worker (woken by its timer, not by
            // the loader's thread) and ends at once.
            let grpc_rx = rx.clone();
            let grpc = tokio::spawn(async move {
                while !*grpc_rx.borrow() {
                    tokio::time::sleep(Duration::from_millis(1)).await;
                }
                Ok(())
            });
            let loading = tokio::spawn(async move {
                let _ = tx.send(true);
                // Preempted between the signal and the end of the task.
                std::thread::sleep(Duration::from_millis(200));
                Err(ServeError::Load(LoadError::from("corrupt model")))
            });
            let r = supervise(grpc, None, loading, rx, Duration::from_secs(5)).await;
            let e = r.expect_err("a failed load was reported as a clean stop");
            assert!(e.to_string().contains("corrupt model"), "{e}");
        }
    }
}
