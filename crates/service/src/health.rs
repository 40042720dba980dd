//! The server's lifecycle and its readiness: the phase (starting / serving / draining), the
//! `grpc.health.v1.Health` statuses and the `deft_ready` gauge, changed together by [`Lifecycle`].
//!
//! NOT_SERVING from the start until the model is loaded **and** warmed up (one real engine call);
//! SERVING after; NOT_SERVING again from the moment draining starts, and while the engine fails
//! ([`UNHEALTHY_AFTER_FAILURES`] consecutive failed denoiser calls; SERVING again after a success,
//! as text-embeddings-inference's health watcher does). The overall status (`""`) and
//! `deft.v1.Planner` always agree. A phase only moves forward: starting → serving → draining, or
//! starting → draining.
//!
//! Draining also ends every open `Watch` stream: each is told NOT_SERVING, then closed, so
//! that a watcher does not hold the connection (and the shutdown) for the whole grace period.

use super::metrics;
use std::sync::atomic::{AtomicBool, AtomicU8, Ordering};
use tonic_health::ServingStatus;
use tonic_health::pb::health_server::{Health, HealthServer};
use tonic_health::pb::{HealthCheckRequest, HealthCheckResponse};
use tonic_health::server::{HealthReporter, HealthService};

/// The name the planner is registered under in the health service.
pub const PLANNER_SERVICE: &str = "deft.v1.Planner";

/// Consecutive failed engine (denoiser) calls after which health reports NOT_SERVING.
pub const UNHEALTHY_AFTER_FAILURES: usize = 3;

/// Where the server is in its life.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Phase {
    /// Loading and warming up the model.
    Starting,
    /// Taking requests.
    Serving,
    /// Shutting down: finishing in-flight requests, refusing new ones.
    Draining,
}

impl Phase {
    fn from_u8(v: u8) -> Phase {
        match v {
            1 => Phase::Serving,
            2 => Phase::Draining,
            _ => Phase::Starting,
        }
    }

    fn to_u8(self) -> u8 {
        match self {
            Phase::Starting => 0,
            Phase::Serving => 1,
            Phase::Draining => 2,
        }
    }

    fn status(self) -> ServingStatus {
        match self {
            Phase::Serving => ServingStatus::Serving,
            Phase::Starting | Phase::Draining => ServingStatus::NotServing,
        }
    }
}

/// The phase, the engine's health, the health reporter and the readiness gauge of one server.
pub struct Lifecycle {
    phase: AtomicU8,
    /// False after [`UNHEALTHY_AFTER_FAILURES`] consecutive failed engine calls, true again after a
    /// success.
    engine_ok: AtomicBool,
    reporter: HealthReporter,
    /// Set when draining begins, after NOT_SERVING is published: ends the open `Watch` streams.
    ending: tokio::sync::watch::Sender<bool>,
    /// Serializes publishing, so that the last status published is the current one.
    publishing: tokio::sync::Mutex<()>,
}

impl Lifecycle {
    /// A lifecycle in [`Phase::Starting`] and the health service (to add to the server), NOT_SERVING.
    pub async fn new() -> (Lifecycle, HealthServer<impl Health>) {
        let reporter = HealthReporter::new();
        let (ending, ended) = tokio::sync::watch::channel(false);
        let server = HealthServer::new(EndingHealth {
            inner: HealthService::from_health_reporter(reporter.clone()),
            ended,
        });
        let l = Lifecycle {
            phase: AtomicU8::new(Phase::Starting.to_u8()),
            engine_ok: AtomicBool::new(true),
            reporter,
            ending,
            publishing: tokio::sync::Mutex::new(()),
        };
        l.publish().await;
        (l, server)
    }

    /// The phase now.
    pub fn phase(&self) -> Phase {
        Phase::from_u8(self.phase.load(Ordering::SeqCst))
    }

    /// Starting → serving (the model is loaded and warmed up). False, and nothing changes, when a
    /// shutdown began meanwhile: a draining server never turns SERVING again.
    pub async fn serve(&self) -> bool {
        let moved = self
            .phase
            .compare_exchange(
                Phase::Starting.to_u8(),
                Phase::Serving.to_u8(),
                Ordering::SeqCst,
                Ordering::SeqCst,
            )
            .is_ok();
        if moved {
            self.publish().await;
        }
        moved
    }

    /// Any phase → draining.
    pub async fn drain(&self) {
        self.phase.store(Phase::Draining.to_u8(), Ordering::SeqCst);
        self.publish().await;
        // Every watcher has NOT_SERVING to read: now end the streams.
        self.ending.send_replace(true);
    }

    /// Whether the engine answers (see [`Lifecycle::set_engine_healthy`]).
    pub fn engine_healthy(&self) -> bool {
        self.engine_ok.load(Ordering::SeqCst)
    }

    /// The engine's health: a serving server whose engine fails reports NOT_SERVING (it still takes
    /// calls, so that one can succeed) and SERVING again once the engine recovers. The phase is not
    /// changed.
    pub async fn set_engine_healthy(&self, ok: bool) {
        if self.engine_ok.swap(ok, Ordering::SeqCst) != ok {
            self.publish().await;
        }
    }

    /// The status of now: SERVING only while serving with a healthy engine.
    fn status(&self) -> ServingStatus {
        match self.phase().status() {
            ServingStatus::Serving if !self.engine_healthy() => ServingStatus::NotServing,
            s => s,
        }
    }

    async fn publish(&self) {
        let _one_at_a_time = self.publishing.lock().await;
        let status = self.status();
        metrics::set_ready(status == ServingStatus::Serving);
        for name in ["", PLANNER_SERVICE] {
            self.reporter.set_service_status(name, status).await;
        }
    }
}

/// The health service: `Check` as tonic-health answers it; `Watch` streams that end when draining
/// begins (after NOT_SERVING).
struct EndingHealth {
    inner: HealthService,
    ended: tokio::sync::watch::Receiver<bool>,
}

#[tonic::async_trait]
impl Health for EndingHealth {
    async fn check(
        &self,
        request: tonic::Request<HealthCheckRequest>,
    ) -> Result<tonic::Response<HealthCheckResponse>, tonic::Status> {
        self.inner.check(request).await
    }

    type WatchStream = EndingWatch;

    async fn watch(
        &self,
        request: tonic::Request<HealthCheckRequest>,
    ) -> Result<tonic::Response<Self::WatchStream>, tonic::Status> {
        let inner = self.inner.watch(request).await?.into_inner();
        let mut ended = self.ended.clone();
        Ok(tonic::Response::new(EndingWatch {
            inner,
            ended: Box::pin(async move {
                // An error: the lifecycle is gone, which ends the stream too.
                let _ = ended.wait_for(|e| *e).await;
            }),
            last: None,
            done: false,
        }))
    }
}

/// A `Watch` stream that ends when draining begins: the statuses of tonic-health's stream, then, if
/// the last one sent was not NOT_SERVING, NOT_SERVING, then the end.
pub struct EndingWatch {
    inner: tonic_health::server::WatchStream,
    ended: std::pin::Pin<Box<dyn std::future::Future<Output = ()> + Send>>,
    last: Option<i32>,
    done: bool,
}

impl tonic::codegen::tokio_stream::Stream for EndingWatch {
    type Item = Result<HealthCheckResponse, tonic::Status>;

    fn poll_next(
        mut self: std::pin::Pin<&mut Self>,
        cx: &mut std::task::Context<'_>,
    ) -> std::task::Poll<Option<Self::Item>> {
        use std::task::Poll;
        if self.done {
            return Poll::Ready(None);
        }
        // The statuses published before the end come first (the drain publishes NOT_SERVING, then
        // ends the streams).
        match std::pin::Pin::new(&mut self.inner).poll_next(cx) {
            Poll::Ready(Some(Ok(m))) => {
                self.last = Some(m.status);
                return Poll::Ready(Some(Ok(m)));
            }
            Poll::Ready(other) => {
                self.done = true;
                return Poll::Ready(other);
            }
            Poll::Pending => {}
        }
        if self.ended.as_mut().poll(cx).is_pending() {
            return Poll::Pending;
        }
        self.done = true;
        let not_serving = tonic_health::pb::health_check_response::ServingStatus::NotServing as i32;
        if self.last == Some(not_serving) {
            Poll::Ready(None)
        } else {
            Poll::Ready(Some(Ok(HealthCheckResponse {
                status: not_serving,
            })))
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[tokio::test]
    async fn phases_move_forward_only() {
        let (l, _server) = Lifecycle::new().await;
        assert_eq!(l.phase(), Phase::Starting);
        assert!(l.serve().await);
        assert_eq!(l.phase(), Phase::Serving);
        assert!(!l.serve().await, "already serving");
        l.drain().await;
        assert_eq!(l.phase(), Phase::Draining);
        assert!(!l.serve().await, "a draining server stays draining");
        assert_eq!(l.phase(), Phase::Draining);
    }

    #[tokio::test]
    async fn a_failing_engine_is_not_serving_until_it_recovers() {
        let (l, _server) = Lifecycle::new().await;
        assert!(l.serve().await);
        assert_eq!(l.status(), ServingStatus::Serving);
        l.set_engine_healthy(false).await;
        assert_eq!(l.status(), ServingStatus::NotServing);
        assert_eq!(l.phase(), Phase::Serving, "still taking calls");
        l.set_engine_healthy(true).await;
        assert_eq!(l.status(), ServingStatus::Serving);
        l.drain().await;
        assert_eq!(l.status(), ServingStatus::NotServing);
    }

    #[test]
    fn only_serving_is_serving() {
        for p in [Phase::Starting, Phase::Serving, Phase::Draining] {
            assert_eq!(Phase::from_u8(p.to_u8()), p);
        }
        assert_eq!(Phase::Serving.status(), ServingStatus::Serving);
        assert_eq!(Phase::Draining.status(), ServingStatus::NotServing);
        assert_eq!(Phase::Starting.status(), ServingStatus::NotServing);
    }
}
