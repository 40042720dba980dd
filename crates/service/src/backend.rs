//! The seam between the handlers and the planning stack: the request-level facade
//! [`deft_planning::Planner`] (DEFT best-of-N with post-processing and validation, fallback) and the
//! validator, plus what the service adds around them (warm-up).

use super::convert_base::nest;
use super::error::{ServiceError, Violation};
use super::options::RequestOptions;
use deft_core::problem::{Problem, Scaling};
use deft_core::robot::Obstacles;
use deft_core::robot::Robot;
use deft_core::trajectory::Trajectory;
use deft_core::validate::{Report, Stop, StopReason, Tolerances, ValidateError};
use deft_diffusion::{Engine, ModelCard};
use deft_planning::sequence::{Sequence, SequenceOutcome, resolve_blocking};
use deft_planning::{
    self as planning, GoalProblem, PlanError, PlanOutcome, Planner, PlannerKind, ResolvedGoal,
    Strategy,
};
use std::sync::Arc;
use std::time::{Duration, Instant};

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

    /// The planner, on a robot with `padding` when one is given and differs from the server's (a
    /// per-request robot padding); a padding outside its range names `robot_padding`.
    fn planner_with_padding(
        &self,
        padding: Option<f64>,
    ) -> Result<std::borrow::Cow<'_, Planner>, ServiceError> {
        match padding {
            Some(p) if p != self.robot().robot_padding() => {
                let robot = self
                    .robot()
                    .with_robot_padding(p)
                    .map_err(|e| ServiceError::invalid("robot_padding", e.to_string()))?;
                Ok(std::borrow::Cow::Owned(
                    self.planner.clone().with_robot(Arc::new(robot)),
                ))
            }
            _ => Ok(std::borrow::Cow::Borrowed(&self.planner)),
        }
    }

    /// The planner for the request's robot padding and the pipeline's options: every field of the
    /// service's options (destructured, so a new one cannot be forgotten); the service plans unguided.
    fn pipeline(
        &self,
        opts: RequestOptions,
    ) -> Result<(std::borrow::Cow<'_, Planner>, planning::PlanOptions), ServiceError> {
        let RequestOptions {
            samples,
            seed,
            steps,
            refine,
            fallback,
            planner,
            strategy,
            deadline,
            robot_padding,
            scaling,
            // Applied to the answer by the callers (`resampled`).
            sample_period: _,
        } = opts;
        let padded = self.planner_with_padding(robot_padding)?;
        let opts = planning::PlanOptions {
            samples,
            seed,
            steps,
            guide: None,
            strategy,
            refine,
            fallback,
            planner,
            deadline,
            scaling: Some(scaling),
        };
        Ok((padded, opts))
    }

    /// Plan one problem (the robot alone).
    pub async fn plan(
        &self,
        problem: Problem,
        opts: RequestOptions,
    ) -> Result<PlanOutcome, ServiceError> {
        self.plan_in(problem, opts, Obstacles::default()).await
    }

    /// Plan one problem among `obstacles` (the request's scene and attached objects).
    pub async fn plan_in(
        &self,
        problem: Problem,
        opts: RequestOptions,
        obstacles: Obstacles,
    ) -> Result<PlanOutcome, ServiceError> {
        let period = opts.sample_period;
        let (padded, opts) = self.pipeline(opts)?;
        // Any steps in 1..=the training steps (checked at conversion and by the engine): the
        // engine batches samples of different steps together.
        let mut out = padded
            .plan_in(problem, opts.clone(), obstacles.clone())
            .await
            .map_err(|e| match e {
                // The planner's fields are the problem's (`goal`): the request's path is
                // `problem.goal`.
                PlanError::Invalid { field, reason } => {
                    ServiceError::Invalid(nest("problem")(vec![Violation::new(field, reason)]))
                }
                other => other.into(),
            })?;
        if let (Some(p), Some(t)) = (period, out.trajectory.as_ref()) {
            super::convert_scaling::answer_fits("options.sample_period", p, t.duration())
                .map_err(|v| ServiceError::Invalid(vec![v]))?;
            let mut problem = problem;
            problem.scaling = opts.scaling.unwrap_or(problem.scaling);
            let (t, report) = resampled(&padded, &obstacles, &problem, t, p)?;
            out.found = report.valid;
            out.trajectory = Some(t);
            out.report = Some(report);
        }
        Ok(out)
    }

    /// Validate a trajectory against a problem (CPU work: call it off the async workers), sweeping at
    /// most `max_configurations` configurations (refused before the sweep, naming
    /// `trajectory.points` with the count) and stopping when `stop` says so (its deadline:
    /// DEADLINE_EXCEEDED; cancelled: the caller left).
    /// `robot_padding`: as [`RequestOptions::robot_padding`].
    /// `obstacles`: the request's scene and attached objects.
    #[allow(clippy::too_many_arguments)] // one per part of a Validate request, each named at the call
    pub fn validate(
        &self,
        problem: &Problem,
        traj: &Trajectory,
        tolerances: Option<&Tolerances>,
        robot_padding: Option<f64>,
        obstacles: &Obstacles,
        max_configurations: usize,
        stop: &Stop,
    ) -> Result<Report, ServiceError> {
        let planner = self.planner_with_padding(robot_padding)?;
        let v = planner.validator_in(tolerances, obstacles)?;
        v.validate_within(problem, traj, max_configurations, stop)
            .map_err(|e| match e {
                ValidateError::TooManyConfigurations { .. }
                | ValidateError::TooLong { .. }
                | ValidateError::OverBudget { .. } => {
                    ServiceError::invalid("trajectory.points", e.to_string())
                }
                ValidateError::Stopped {
                    reason: StopReason::Deadline,
                    ..
                } => ServiceError::DeadlineExceeded {
                    stage: "validating",
                },
                ValidateError::Stopped {
                    reason: StopReason::Cancelled | StopReason::Budget,
                    ..
                } => ServiceError::Unavailable(format!("validation cancelled: {e}")),
            })
    }

    // --- pose goals and sequences ---

    /// Plan a problem whose goal may be a pose: the goal resolved first among `obstacles` (a pose by
    /// IK, off the async workers; refusals name `problem.pose_goal`, a pose in collision with the
    /// scene the link and the object), then [`Backend::plan_in`].
    pub async fn plan_goal(
        &self,
        problem: GoalProblem,
        opts: RequestOptions,
        obstacles: Obstacles,
    ) -> Result<(PlanOutcome, ResolvedGoal), ServiceError> {
        // Solved with the request's robot padding, as the plan's collision checks run.
        let padded = self.planner_with_padding(opts.robot_padding)?;
        let resolved = resolve_blocking(
            &padded,
            &obstacles,
            &problem,
            &Tolerances::default(),
            |_| true,
        )
        .map_err(|e| match e {
            PlanError::Invalid { field, reason } => {
                ServiceError::Invalid(nest("problem")(vec![Violation::new(field, reason)]))
            }
            other => other.into(),
        })?;
        let out = self.plan_in(resolved.problem, opts, obstacles).await?;
        Ok((out, resolved))
    }

    /// Plan a sequence (`planning::sequence`): a segment that cannot be planned is in the answer.
    /// With a sample period, the joined trajectory is resampled (each segment's first and last point
    /// moved to the resampled point at its start and end time) and validated again.
    pub async fn plan_sequence(
        &self,
        seq: &Sequence,
        opts: RequestOptions,
    ) -> Result<SequenceOutcome, ServiceError> {
        let period = opts.sample_period;
        let (padded, opts) = self.pipeline(opts)?;
        // Every joint goal checked before anything is planned, as Plan's is.
        planning::sequence::check_joint_goals(&padded, seq)?;
        let mut out = planning::sequence::plan_sequence(&padded, seq, opts.clone()).await?;
        if let (Some(p), Some(t)) = (period, out.trajectory.as_ref()) {
            super::convert_scaling::answer_fits("options.sample_period", p, t.duration())
                .map_err(|v| ServiceError::Invalid(vec![v]))?;
            let whole = planning::sequence::whole_problem(seq, t, &opts)?;
            let d0 = t.duration();
            let (t, report) = resampled(&padded, &seq.obstacles.holding(&[]), &whole, t, p)?;
            let stretch = t.duration() / d0.max(1e-12);
            let index = |time: f64| ((time * stretch / p).round() as usize).min(t.len() - 1);
            for s in &mut out.segments {
                s.first_point = index(s.start_time);
                s.last_point = index(s.end_time);
                s.start_time = t.times[s.first_point];
                s.end_time = t.times[s.last_point];
            }
            out.found &= report.valid;
            out.trajectory = Some(t);
            out.report = Some(report);
        }
        Ok(out)
    }

    /// One real engine call (the health check turns SERVING only after it succeeds).
    pub async fn warm_up(&self, timeout: Duration) -> Result<Duration, ServiceError> {
        let t0 = Instant::now();
        let l = &self.robot().limits;
        let mid: deft_core::Joints = std::array::from_fn(|j| 0.5 * (l.q_min[j] + l.q_max[j]));
        let goal: deft_core::Joints =
            std::array::from_fn(|j| mid[j] + 0.1 * (l.q_max[j] - l.q_min[j]));
        let problem = Problem::nominal(
            self.robot(),
            mid,
            goal,
            deft_core::Task::Unconstrained,
            self.card.horizon_s.max(1.0) * 2.0,
        )
        .map_err(|e| ServiceError::Internal(format!("warm-up problem: {e}")))?;
        let out = self
            .plan(
                problem,
                RequestOptions {
                    samples: 1,
                    seed: 0,
                    steps: None,
                    refine: false,
                    fallback: false,
                    planner: PlannerKind::Deft,
                    robot_padding: None,
                    scaling: Scaling::FULL,
                    sample_period: None,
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

/// `t` resampled every `period` s ([`deft_core::trajectory::interp::resample`]) and validated in the
/// planner's world among `obstacles`.
fn resampled(
    planner: &Planner,
    obstacles: &Obstacles,
    problem: &Problem,
    t: &Trajectory,
    period: f64,
) -> Result<(Trajectory, Report), ServiceError> {
    let r = deft_core::trajectory::interp::resample(t, period)
        .map_err(|e| ServiceError::Internal(format!("resampling the answer: {e}")))?;
    let v = planner.validator_in(None, obstacles)?;
    let report = v.validate(problem, &r);
    Ok((r, report))
}
