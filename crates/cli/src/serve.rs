//! `deft serve`: the gRPC planning service (see `deft serve --help` for every flag and its `DEFT_*`
//! environment variable).

use deft_service::{self as service, ServeConfig};
use std::process::ExitCode;
use std::sync::Arc;

#[derive(clap::Args)]
pub struct Args {
    #[command(flatten)]
    pub config: ServeConfig,
}

/// The log filter when `RUST_LOG` is unset: the service's own lines from info up, ONNX Runtime's (which
/// `ort` forwards from every level, arena reservations and session initialisation included) from warn
/// up. `RUST_LOG` replaces it whole (`RUST_LOG=info` shows ONNX Runtime's info lines again).
pub const DEFAULT_LOG_FILTER: &str = "info,ort=warn";

fn init_tracing(json: bool) {
    use tracing_subscriber::EnvFilter;
    let filter =
        EnvFilter::try_from_default_env().unwrap_or_else(|_| EnvFilter::new(DEFAULT_LOG_FILTER));
    let builder = tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_writer(std::io::stderr)
        .with_ansi(std::io::IsTerminal::is_terminal(&std::io::stderr()));
    if json {
        builder
            .json()
            .with_current_span(true)
            .with_span_list(false)
            .init();
    } else {
        builder.init();
    }
}

/// Wait for SIGTERM or SIGINT.
async fn stop_signal() -> anyhow::Result<&'static str> {
    #[cfg(unix)]
    {
        use tokio::signal::unix::{SignalKind, signal};
        let mut term = signal(SignalKind::terminate())?;
        let mut int = signal(SignalKind::interrupt())?;
        Ok(tokio::select! {
            _ = term.recv() => "SIGTERM",
            _ = int.recv() => "SIGINT",
        })
    }
    #[cfg(not(unix))]
    {
        tokio::signal::ctrl_c().await?;
        Ok("ctrl-c")
    }
}

pub fn run(args: Args) -> anyhow::Result<ExitCode> {
    let cfg = args.config;
    cfg.check().map_err(|e| anyhow::anyhow!(e))?;
    init_tracing(cfg.log_json);
    let rt = tokio::runtime::Builder::new_multi_thread()
        .enable_all()
        .thread_name("deft-serve")
        // Bounded: the plans and validations beyond their permits are refused, the rest
        // of the blocking work waits for a thread instead of growing the process.
        .max_blocking_threads(cfg.blocking_threads())
        .build()?;
    let result = rt.block_on(async move {
        let robot = Arc::new(deft_core::Robot::panda()?);
        if !cfg.model.exists() {
            anyhow::bail!(
                "model card {} not found: pass --model (or DEFT_MODEL) with the path of a model card such as models/deft-panda.json",
                cfg.model.display()
            );
        }
        let loader = service::model_loader(&cfg, robot.clone());
        let server = service::start(cfg, robot, loader).await?;
        // One stable line on stdout for scripts and tests (logs go to stderr).
        println!(
            "deft serve: listening grpc={} metrics={}",
            server.grpc_addr,
            server
                .metrics_addr
                .map_or_else(|| "off".to_string(), |a| a.to_string())
        );
        tracing::info!(grpc = %server.grpc_addr, metrics = ?server.metrics_addr, "listening; NOT_SERVING until the model is warmed up");
        let handle = server.shutdown_handle();
        let signals = tokio::spawn(async move {
            match stop_signal().await {
                Ok(name) => {
                    tracing::info!(signal = name, "shutting down");
                    handle.begin_shutdown();
                }
                Err(e) => tracing::error!(error = %e, "cannot listen for signals"),
            }
        });
        let result = server.wait().await;
        signals.abort();
        result?;
        Ok(ExitCode::SUCCESS)
    });
    // The server has stopped (after at most --drain-seconds of draining): do not wait for blocking
    // work that is still running (a validation or a model load nobody waits for any more), or the
    // process would outlive its drain time.
    rt.shutdown_timeout(RUNTIME_SHUTDOWN);
    result
}

/// How long the runtime waits for its blocking threads after the server stopped.
const RUNTIME_SHUTDOWN: std::time::Duration = std::time::Duration::from_millis(250);
