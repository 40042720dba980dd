//! The seam between the handlers and the planning stack.
//!
//! The handlers only see [`Backend::plan`], [`Backend::validate`] and the option/outcome types here,
//! which have the shape of the request-level facade `crate::planner` (`PlannerChoice`, `PlanOptions`,
//! `PlanOutcome`, `Timings`). Until that facade lands, `plan` calls the engine directly: it draws the
//! samples and returns the first one, **unvalidated** (`report: None`), and the classical planners and
//! the validator answer `UNIMPLEMENTED`. Switching to the facade replaces the body of this file.

use super::error::ServiceError;
use crate::diffusion::sampler::SampleRequest;
use crate::diffusion::{Engine, EngineRequest, ModelCard};
use crate::problem::Problem;
use crate::robot::Robot;
use crate::trajectory::Trajectory;
use std::sync::Arc;
use std::time::{Duration, Instant};

/// Which planner a request asks for.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum PlannerChoice {
    Auto,
    Deft,
    RrtConnect,
    Cartesian,
}

/// Request-level options (the proto's `PlanOptions`, parsed, plus the deadline).
#[derive(Debug, Clone, PartialEq)]
pub struct PlanOptions {
    pub samples: usize,
    pub seed: u64,
    pub steps: Option<usize>,
    pub refine: bool,
    pub fallback: bool,
    pub planner: PlannerChoice,
    pub deadline: Option<Instant>,
}

/// Where a plan's time went.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct Timings {
    pub queue: Duration,
    pub inference: Duration,
    pub postprocess: Duration,
    pub fallback: Duration,
    pub total: Duration,
}

/// The validator's report. Uninhabited until the validator lands: no report can be produced, so none
/// can be claimed.
#[derive(Debug, Clone)]
pub enum Report {}

/// The outcome of a plan that did not fail.
#[derive(Debug, Clone)]
pub struct PlanOutcome {
    pub found: bool,
    pub trajectory: Option<Trajectory>,
    pub report: Option<Report>,
    pub planner: &'static str,
    pub samples_tried: usize,
    pub seed: u64,
    pub timings: Timings,
}

/// What the handlers plan and validate with.
pub struct Backend {
    robot: Arc<Robot>,
    engine: Engine,
    card: Arc<ModelCard>,
}

impl Backend {
    pub fn new(robot: Arc<Robot>, engine: Engine, card: Arc<ModelCard>) -> Self {
        Backend {
            robot,
            engine,
            card,
        }
    }

    pub fn card(&self) -> &ModelCard {
        &self.card
    }

    pub fn engine(&self) -> &Engine {
        &self.engine
    }

    pub fn robot(&self) -> &Robot {
        &self.robot
    }

    /// Plan one problem.
    pub async fn plan(
        &self,
        problem: Problem,
        opts: PlanOptions,
    ) -> Result<PlanOutcome, ServiceError> {
        let t0 = Instant::now();
        match opts.planner {
            PlannerChoice::Auto | PlannerChoice::Deft => {}
            PlannerChoice::RrtConnect | PlannerChoice::Cartesian => {
                return Err(ServiceError::Unimplemented(
                    "the classical planners are not wired into this build yet".into(),
                ));
            }
        }
        let steps = self.engine.sampler().steps();
        if let Some(s) = opts.steps
            && s != steps
        {
            return Err(ServiceError::invalid(
                "options.steps",
                format!(
                    "this server runs {steps} denoising steps; leave steps unset or give {steps}"
                ),
            ));
        }
        let out = self
            .engine
            .sample(EngineRequest {
                request: SampleRequest {
                    start: problem.start,
                    goal: problem.goal,
                    embodiment: problem.embodiment,
                    task: problem.task,
                },
                samples: opts.samples,
                seed: opts.seed,
                deadline: opts.deadline,
            })
            .await?;
        let post = Instant::now();
        let samples_tried = out.trajectories.len();
        let trajectory = out
            .trajectories
            .into_iter()
            .next()
            .map(Trajectory::with_derived_derivatives);
        let postprocess = post.elapsed();
        Ok(PlanOutcome {
            found: trajectory.is_some(),
            trajectory,
            report: None,
            planner: "deft",
            samples_tried,
            seed: opts.seed,
            timings: Timings {
                queue: out.queue_wait,
                inference: out.inference,
                postprocess,
                fallback: Duration::ZERO,
                total: t0.elapsed(),
            },
        })
    }

    /// Validate a trajectory against a problem.
    pub fn validate(&self, _problem: &Problem, _traj: &Trajectory) -> Result<Report, ServiceError> {
        Err(ServiceError::Unimplemented(
            "the validator is not wired into this build yet".into(),
        ))
    }

    /// One real engine call (the health check turns SERVING only after it succeeds).
    pub async fn warm_up(&self, timeout: Duration) -> Result<Duration, ServiceError> {
        let t0 = Instant::now();
        let l = &self.robot.limits;
        let mid: crate::Joints = std::array::from_fn(|j| 0.5 * (l.q_min[j] + l.q_max[j]));
        let goal: crate::Joints = std::array::from_fn(|j| mid[j] + 0.1 * (l.q_max[j] - l.q_min[j]));
        let problem = Problem::nominal(
            &self.robot,
            mid,
            goal,
            crate::Task::Unconstrained,
            self.card.horizon_s,
        )
        .map_err(|e| ServiceError::Internal(format!("warm-up problem: {e}")))?;
        let out = self
            .plan(
                problem,
                PlanOptions {
                    samples: 1,
                    seed: 0,
                    steps: None,
                    refine: false,
                    fallback: false,
                    planner: PlannerChoice::Deft,
                    deadline: Some(Instant::now() + timeout),
                },
            )
            .await?;
        if out.samples_tried != 1 {
            return Err(ServiceError::Internal(format!(
                "warm-up: expected 1 sample, got {}",
                out.samples_tried
            )));
        }
        Ok(t0.elapsed())
    }
}
