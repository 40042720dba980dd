//! The seam between the handlers and the planning stack: the request-level facade
//! [`crate::planning::Planner`] (DEFT best-of-N with post-processing and validation, fallback) and the
//! validator, plus what the service adds around them (warm-up).

use super::error::{ServiceError, Violation};
use crate::diffusion::{Engine, ModelCard};
use crate::planning::sequence::{Sequence, SequenceOutcome, resolve_blocking};
use crate::planning::{self, GoalProblem, PlanError, Planner, ResolvedGoal};
use crate::problem::Problem;
use crate::robot::Robot;
use crate::trajectory::Trajectory;
use crate::validate::{Stop, StopReason, Tolerances, ValidateError};
use std::sync::Arc;
use std::time::{Duration, Instant};

pub use crate::planning::{PlanOutcome, PlannerChoice, Strategy, Timings};
pub use crate::validate::Report;

/// A Plan request's options as the service parses them: the planner's options plus `steps`.
#[derive(Debug, Clone, PartialEq)]
pub struct PlanOptions {
    pub samples: usize,
    pub seed: u64,
    pub steps: Option<usize>,
    pub refine: bool,
    pub fallback: bool,
    pub planner: PlannerChoice,
    /// How a `PLANNER_AUTO` request combines the planners.
    pub strategy: Strategy,
    pub deadline: Option<Instant>,
}

impl From<PlanError> for ServiceError {
    fn from(e: PlanError) -> Self {
        match e {
            PlanError::Engine(e) => e.into(),
            PlanError::Invalid { field, reason } => {
                ServiceError::Invalid(vec![Violation::new(field, reason)])
            }
            PlanError::Unavailable(s) => ServiceError::Unavailable(s),
            PlanError::Internal(s) => ServiceError::Internal(s),
        }
    }
}

/// What the handlers plan and validate with.
pub struct Backend {
    planner: Planner,
    engine: Engine,
    card: Arc<ModelCard>,
}

impl Backend {
    pub fn new(robot: Arc<Robot>, engine: Engine, card: Arc<ModelCard>) -> Self {
        Backend {
            planner: Planner::new(robot, Some(engine.clone())),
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
        self.planner.robot()
    }

    /// Plan one problem.
    pub async fn plan(
        &self,
        problem: Problem,
        opts: PlanOptions,
    ) -> Result<PlanOutcome, ServiceError> {
        let PlanOptions {
            samples,
            seed,
            steps,
            refine,
            fallback,
            planner,
            strategy,
            deadline,
        } = opts;
        // Any steps in 1..=the training steps (checked at conversion and by the engine): the
        // engine batches samples of different steps together.
        self.planner
            .plan(
                problem,
                planning::PlanOptions {
                    samples,
                    seed,
                    steps,
                    strategy,
                    refine,
                    fallback,
                    planner,
                    deadline,
                },
            )
            .await
            .map_err(|e| match e {
                // The planner's fields are the problem's (`goal`): the request's path is
                // `problem.goal`.
                PlanError::Invalid { field, reason } => ServiceError::Invalid(
                    super::convert::nest("problem")(vec![Violation::new(field, reason)]),
                ),
                other => other.into(),
            })
    }

    /// Validate a trajectory against a problem (CPU work: call it off the async workers), sweeping at
    /// most `max_configurations` configurations (refused before the sweep, naming
    /// `trajectory.points` with the count) and stopping when `stop` says so (its deadline:
    /// DEADLINE_EXCEEDED; cancelled: the caller left).
    pub fn validate(
        &self,
        problem: &Problem,
        traj: &Trajectory,
        tolerances: Option<&Tolerances>,
        max_configurations: usize,
        stop: &Stop,
    ) -> Result<Report, ServiceError> {
        let v = self.planner.validator(tolerances)?;
        v.validate_within(problem, traj, max_configurations, stop)
            .map_err(|e| match e {
                ValidateError::TooManyConfigurations { .. } => {
                    ServiceError::invalid("trajectory.points", e.to_string())
                }
                ValidateError::Stopped {
                    reason: StopReason::Deadline,
                    ..
                } => ServiceError::DeadlineExceeded {
                    stage: "validating",
                },
                ValidateError::Stopped {
                    reason: StopReason::Cancelled,
                    ..
                } => ServiceError::Unavailable(format!("validation cancelled: {e}")),
            })
    }

    // --- issue 14: pose goals and sequences ---

    /// Plan a problem whose goal may be a pose: the goal resolved first (a pose by IK, off the async
    /// workers; refusals name `problem.pose_goal`), then [`Backend::plan`].
    pub async fn plan_goal(
        &self,
        problem: GoalProblem,
        opts: PlanOptions,
    ) -> Result<(PlanOutcome, ResolvedGoal), ServiceError> {
        let resolved = resolve_blocking(&self.planner, &problem, &Tolerances::default(), |_| true)
            .map_err(|e| match e {
                PlanError::Invalid { field, reason } => ServiceError::Invalid(
                    super::convert::nest("problem")(vec![Violation::new(field, reason)]),
                ),
                other => other.into(),
            })?;
        let out = self.plan(resolved.problem, opts).await?;
        Ok((out, resolved))
    }

    /// Plan a sequence (`planning::sequence`): a segment that cannot be planned is in the answer.
    pub async fn plan_sequence(
        &self,
        seq: &Sequence,
        opts: PlanOptions,
    ) -> Result<SequenceOutcome, ServiceError> {
        let PlanOptions {
            samples,
            seed,
            steps,
            refine,
            fallback,
            planner,
            strategy,
            deadline,
        } = opts;
        let opts = planning::PlanOptions {
            samples,
            seed,
            steps,
            strategy,
            refine,
            fallback,
            planner,
            deadline,
        };
        Ok(planning::sequence::plan_sequence(&self.planner, seq, opts).await?)
    }

    /// One real engine call (the health check turns SERVING only after it succeeds).
    pub async fn warm_up(&self, timeout: Duration) -> Result<Duration, ServiceError> {
        let t0 = Instant::now();
        let l = &self.robot().limits;
        let mid: crate::Joints = std::array::from_fn(|j| 0.5 * (l.q_min[j] + l.q_max[j]));
        let goal: crate::Joints = std::array::from_fn(|j| mid[j] + 0.1 * (l.q_max[j] - l.q_min[j]));
        let problem = Problem::nominal(
            self.robot(),
            mid,
            goal,
            crate::Task::Unconstrained,
            self.card.horizon_s.max(1.0) * 2.0,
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
                    strategy: Strategy::DeftFirst,
                    deadline: Some(Instant::now() + timeout),
                },
            )
            .await?;
        if out.samples_tried != 1 || out.trajectory.is_none() {
            return Err(ServiceError::Internal(format!(
                "warm-up: expected 1 sample with a trajectory, got {} samples",
                out.samples_tried
            )));
        }
        Ok(t0.elapsed())
    }
}
