//! The state the handlers share (the robot, the backend once loaded, the lifecycle, the permits, the
//! stored scenes) and what they ask of it: the backend when serving, permits, request ids, the
//! conversions' contexts.

use crate::backend::Backend;
use crate::convert_problem::ProblemContext;
use crate::convert_scene::SceneLookup;
use crate::error::ServiceError;
use crate::health::{Lifecycle, Phase};
use crate::metrics;
use crate::options::OptionsContext;
use crate::scenes::Scenes;
use deft_core::robot::Robot;
use deft_diffusion::ModelCard;
use deft_diffusion::engine::MAX_SAMPLES_PER_REQUEST;
use std::sync::atomic::{AtomicU64, AtomicUsize, Ordering};
use std::sync::{Arc, OnceLock};
use std::time::Duration;
use tonic::metadata::MetadataMap;

/// State shared by the handlers.
pub(crate) struct State {
    pub(crate) robot: Arc<Robot>,
    pub(crate) backend: OnceLock<Arc<Backend>>,
    pub(crate) lifecycle: Lifecycle,
    pub(crate) in_flight: AtomicUsize,
    pub(crate) next_id: AtomicU64,
    pub(crate) id_prefix: u32,
    pub(crate) default_samples: usize,
    /// The scaling factors of requests that do not set them.
    pub(crate) default_scaling: deft_core::problem::Scaling,
    /// Validate calls sweeping now: one permit each, held by the blocking task until its sweep ends.
    pub(crate) validate_permits: Arc<tokio::sync::Semaphore>,
    pub(crate) validate_limit: usize,
    pub(crate) validate_max_configurations: usize,
    /// CPU time one Validate call's sweeps may spend (`--validate-work-budget-seconds`).
    pub(crate) validate_work_budget: Duration,
    /// Plan and PlanSequence calls planning now: one permit each, held until the answer.
    pub(crate) plan_permits: Arc<tokio::sync::Semaphore>,
    pub(crate) plan_limit: usize,
    /// Stored scenes (PutScene): `--scene-store` memory, dir (`--scene-dir`) or shared (Redis).
    pub(crate) scenes: Scenes,
}

impl State {
    /// The backend, or UNAVAILABLE while starting or draining.
    pub(crate) fn ready(&self) -> Result<Arc<Backend>, ServiceError> {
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
    pub(crate) fn plan_permit(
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
    pub(crate) fn accepting(&self) -> Result<Scenes, ServiceError> {
        match self.lifecycle.phase() {
            Phase::Draining => Err(ServiceError::Unavailable(
                "draining: the server is shutting down".into(),
            )),
            _ => Ok(self.scenes.clone()),
        }
    }

    pub(crate) fn request_id(&self, metadata: &MetadataMap) -> String {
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

    /// The conversion's context; `scenes`: the stored scene the request names, fetched before
    /// (`scene_store::fetch`).
    pub(crate) fn problem_context<'a>(
        &'a self,
        card: &ModelCard,
        scenes: &'a dyn SceneLookup,
    ) -> ProblemContext<'a> {
        ProblemContext {
            limits: &self.robot.limits,
            default_max_duration: card.horizon_s,
            scenes,
        }
    }

    pub(crate) fn options_context(&self, card: &ModelCard) -> OptionsContext {
        OptionsContext {
            max_samples: MAX_SAMPLES_PER_REQUEST,
            max_steps: card.schedule.num_train_timesteps,
            default_samples: self.default_samples,
            default_scaling: self.default_scaling,
        }
    }
}
