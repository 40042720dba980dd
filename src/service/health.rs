//! Readiness: the `grpc.health.v1.Health` statuses and the server's lifecycle.
//!
//! NOT_SERVING from the start until the model is loaded **and** warmed up (one real engine call);
//! SERVING after; NOT_SERVING again from the moment draining starts. The overall status (`""`) and
//! `deft.v1.Planner` always agree.

use tonic_health::ServingStatus;
use tonic_health::server::HealthReporter;

/// The name the planner is registered under in the health service.
pub const PLANNER_SERVICE: &str = "deft.v1.Planner";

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

/// The health reporter with the service names set together.
#[derive(Clone)]
pub struct Health {
    reporter: HealthReporter,
}

impl Health {
    /// A health service (to add to the server) and its reporter, both NOT_SERVING.
    pub async fn new() -> (
        Health,
        tonic_health::pb::health_server::HealthServer<impl tonic_health::pb::health_server::Health>,
    ) {
        let (reporter, server) = tonic_health::server::health_reporter();
        let h = Health { reporter };
        h.set(Phase::Starting).await;
        (h, server)
    }

    /// Publish the status for a phase.
    pub async fn set(&self, phase: Phase) {
        let status = match phase {
            Phase::Serving => ServingStatus::Serving,
            Phase::Starting | Phase::Draining => ServingStatus::NotServing,
        };
        for name in ["", PLANNER_SERVICE] {
            self.reporter.set_service_status(name, status).await;
        }
    }
}
