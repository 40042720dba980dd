//! The request-level planner: what a `Plan` call runs (DESIGN.md §3). DEFT samples from the shared
//! engine, each post-processed and validated; the best valid one is returned with its report; when
//! none is valid and the request allows it, the classical planner runs under ξ.

use crate::error::{PlanError, input_error};
use crate::kind::{PlannedBy, PlannerKind};
use crate::outcome::{self, Attempt, PlanOutcome, Timings, combine};
use crate::postprocess::PostOptions;
use crate::select::{self, Best, Candidate, Selected};
use crate::strategy::{self, FIRST_ROUND, Strategy};
use deft_classical::ClassicalPlanner;
use deft_classical::cartesian::{self, CartesianConfig};
use deft_classical::rrt_connect::{self, RrtConfig};
use deft_core::problem::Problem;
use deft_core::robot::{CollisionWorld, Obstacles, Robot};
use deft_core::trajectory::Trajectory;
use deft_core::validate::{Report, Tolerances, Validator};
use deft_diffusion::sampler::SampleRequest;
use deft_diffusion::{Engine, EngineRequest, Guide};
use std::sync::Arc;
use std::time::{Duration, Instant};

/// Per-request options.
#[derive(Debug, Clone)]
pub struct PlanOptions {
    /// DEFT samples drawn (best-of-N; adaptive strategies draw [`FIRST_ROUND`] first).
    pub samples: usize,
    pub seed: u64,
    /// Denoising steps of the DEFT samples (`None`: the engine's).
    pub steps: Option<usize>,
    /// Cost guidance of the DEFT samples' x̂0 at every step (`None`: unguided); see
    /// [`deft_diffusion::guide`] and [`crate::guide::WorldGuide`].
    pub guide: Option<Arc<dyn Guide>>,
    /// How a [`PlannerKind::Auto`] request combines the planners.
    pub strategy: Strategy,
    /// Refine constrained samples onto the task geometry.
    pub refine: bool,
    /// Run the classical planner when no sample is valid.
    pub fallback: bool,
    pub planner: PlannerKind,
    pub deadline: Option<Instant>,
    /// The scaling factors every planner and the validation use; `None`: the problem's
    /// own ([`Problem::scaling`]).
    pub scaling: Option<deft_core::problem::Scaling>,
}

impl Default for PlanOptions {
    fn default() -> Self {
        PlanOptions {
            samples: 8,
            seed: 0,
            steps: None,
            guide: None,
            strategy: Strategy::Cascade,
            refine: true,
            fallback: true,
            planner: PlannerKind::Auto,
            deadline: None,
            scaling: None,
        }
    }
}

/// Wall-time budget of the RRT-Connect fallback (or less: the request's deadline).
const RRT_BUDGET: Duration = Duration::from_secs(2);

/// Iteration budget of the RRT-Connect fallback.
const RRT_ITERATIONS: usize = 20_000;

/// The planner: the robot, the shared engine (when a model is loaded) and the validator's tolerances.
///
/// # Examples
///
/// Without a model, a request runs the classical planner for its task:
///
/// ```
/// use deft_classical::ClassicalPlanner;
/// use deft_planning::{PlanOptions, PlannedBy, Planner};
/// use deft_core::{Problem, Robot, Task};
/// use std::sync::Arc;
/// let robot = Arc::new(Robot::panda().unwrap());
/// let planner = Planner::new(robot.clone(), None);
/// let start = deft_core::robot::READY;
/// let mut goal = start;
/// goal[0] = 1.0;
/// let problem = Problem::nominal(&robot, start, goal, Task::Unconstrained, 5.0).unwrap();
/// let rt = tokio::runtime::Builder::new_current_thread().build().unwrap();
/// let out = rt.block_on(planner.plan(problem, PlanOptions::default())).unwrap();
/// assert!(out.found);
/// assert_eq!(out.planner, PlannedBy::Classical(ClassicalPlanner::RrtConnect));
/// let trajectory = out.trajectory.unwrap();
/// assert_eq!(trajectory.positions[0], start);
/// assert!(trajectory.duration() <= 5.0);
/// assert!(out.report.unwrap().valid);
/// ```
#[derive(Clone)]
pub struct Planner {
    robot: Arc<Robot>,
    engine: Option<Engine>,
    tolerances: Tolerances,
    post: PostOptions,
}

impl Planner {
    pub fn new(robot: Arc<Robot>, engine: Option<Engine>) -> Self {
        // The floor's hull trees are built once per process (a few hundred ms), here rather than in
        // the first request.
        if let Some(surface) = robot.surface() {
            surface.prepare_floor(&robot);
        }
        Planner {
            robot,
            engine,
            tolerances: Tolerances::default(),
            post: PostOptions::default(),
        }
    }

    pub fn with_tolerances(mut self, tolerances: Tolerances) -> Self {
        self.tolerances = tolerances;
        self
    }

    /// Post-processing options (refinement is set per request by `PlanOptions::refine`).
    pub fn with_post_options(mut self, post: PostOptions) -> Self {
        self.post = post;
        self
    }

    pub fn robot(&self) -> &Robot {
        &self.robot
    }

    /// This planner on another robot (the same engine and options): e.g. the robot with a request's
    /// padding ([`Robot::with_robot_padding`]).
    pub fn with_robot(mut self, robot: Arc<Robot>) -> Self {
        self.robot = robot;
        self
    }

    pub fn engine(&self) -> Option<&Engine> {
        self.engine.as_ref()
    }

    /// Validate with the planner's tolerances (or the given ones).
    pub fn validate(
        &self,
        problem: &Problem,
        traj: &Trajectory,
        tol: Option<&Tolerances>,
    ) -> Result<Report, PlanError> {
        Ok(self.validator(tol)?.validate(problem, traj))
    }

    /// The validator of the planner's tolerances (or the given ones, checked).
    pub fn validator(&self, tol: Option<&Tolerances>) -> Result<Validator<'_>, PlanError> {
        self.validator_in(tol, &Obstacles::default())
    }

    /// The planner's robot among `obstacles` (a request's scene and attached objects).
    pub fn world(&self, obstacles: &Obstacles) -> CollisionWorld<'_> {
        CollisionWorld::with_obstacles(&self.robot, obstacles)
    }

    /// [`Planner::validator`] checking configurations among `obstacles` too.
    pub fn validator_in(
        &self,
        tol: Option<&Tolerances>,
        obstacles: &Obstacles,
    ) -> Result<Validator<'_>, PlanError> {
        let tol = tol.cloned().unwrap_or(self.tolerances);
        Validator::with_world(self.world(obstacles), tol).map_err(|e| PlanError::Invalid {
            field: format!("tolerances.{}", e.field),
            reason: format!("is {:?}: {}", e.value, e.reason()),
        })
    }

    /// Plan one problem: start and goal first ([`check_endpoints`]), then a named planner, or for
    /// [`PlannerKind::Auto`] the request's [`Strategy`]. The robot alone (no scene): see
    /// [`Planner::plan_in`].
    pub async fn plan(
        &self,
        problem: Problem,
        opts: PlanOptions,
    ) -> Result<PlanOutcome, PlanError> {
        self.plan_in(problem, opts, Obstacles::default()).await
    }

    /// [`Planner::plan`] among `obstacles` (a scene and attached objects): every planner, the
    /// post-processing and the validation check against them, and a start or goal in collision with
    /// them is the caller's error.
    pub async fn plan_in(
        &self,
        problem: Problem,
        opts: PlanOptions,
        obstacles: Obstacles,
    ) -> Result<PlanOutcome, PlanError> {
        let t0 = Instant::now();
        let mut problem = problem;
        if let Some(s) = opts.scaling {
            problem.scaling = s;
        }
        check_endpoints(self.world(&obstacles), &problem)?;
        let obs = &obstacles;
        let mut outcome = match (opts.planner, opts.strategy) {
            (PlannerKind::Auto, Strategy::Cascade) => {
                self.plan_cascade(problem, &opts, obs).await?
            }
            (PlannerKind::Auto, Strategy::Best) => self.plan_best(problem, &opts, obs).await?,
            _ => self.plan_deft_first(problem, &opts, obs).await?,
        };
        if opts.planner == PlannerKind::Auto {
            outcome.strategy = Some(opts.strategy);
        }
        outcome.timings.total = t0.elapsed();
        Ok(outcome)
    }

    /// A named planner, or DEFT first with the classical fallback ([`Strategy::DeftFirst`]).
    async fn plan_deft_first(
        &self,
        problem: Problem,
        opts: &PlanOptions,
        obs: &Obstacles,
    ) -> Result<PlanOutcome, PlanError> {
        // `None`: DEFT.
        let classical = match opts.planner {
            PlannerKind::Auto if self.engine.is_none() => {
                Some(ClassicalPlanner::for_task(problem.task))
            }
            PlannerKind::Auto | PlannerKind::Deft => None,
            PlannerKind::Classical(c) => Some(c),
        };
        let mut outcome = match classical {
            None => self.plan_deft(&problem, opts, false, obs).await?,
            Some(c) => self.timed_classical(problem, c, opts, obs).await?,
        };
        if !outcome.found && opts.fallback && classical.is_none() {
            let fb = self
                .timed_classical(problem, ClassicalPlanner::for_task(problem.task), opts, obs)
                .await?;
            outcome = combine(outcome, vec![fb]);
        }
        Ok(outcome)
    }

    /// [`Strategy::Cascade`]: the classical planner for the task; DEFT (adaptive) only when its
    /// answer is not valid and some trajectory could be ([`strategy::unreachable_in_time`]), at most
    /// [`strategy::CASCADE_SAMPLES`] samples; then the better answer. Without a model, the classical
    /// answer.
    async fn plan_cascade(
        &self,
        problem: Problem,
        opts: &PlanOptions,
        obs: &Obstacles,
    ) -> Result<PlanOutcome, PlanError> {
        let task_planner = ClassicalPlanner::for_task(problem.task);
        let mut classical = self
            .timed_classical(problem, task_planner, opts, obs)
            .await?;
        if classical.found || self.engine.is_none() {
            return Ok(classical);
        }
        // No trajectory can pass: DEFT's samples could not either.
        if let Some(why) = strategy::unreachable_in_time(&problem, &self.tolerances) {
            classical.message = Some(why.to_string());
            return Ok(classical);
        }
        let capped = PlanOptions {
            samples: opts.samples.min(strategy::CASCADE_SAMPLES),
            ..opts.clone()
        };
        let deft = self.plan_deft(&problem, &capped, true, obs).await?;
        Ok(combine(classical, vec![deft]))
    }

    /// [`Strategy::Best`]: DEFT (adaptive, when a model is loaded) and both classical planners at
    /// once; the best answer ([`select::better`]).
    async fn plan_best(
        &self,
        problem: Problem,
        opts: &PlanOptions,
        obs: &Obstacles,
    ) -> Result<PlanOutcome, PlanError> {
        let task_planner = ClassicalPlanner::for_task(problem.task);
        let other = match task_planner {
            ClassicalPlanner::RrtConnect => ClassicalPlanner::Cartesian,
            ClassicalPlanner::Cartesian => ClassicalPlanner::RrtConnect,
        };
        let deft = async {
            match self.engine {
                Some(_) => self.plan_deft(&problem, opts, true, obs).await.map(Some),
                None => Ok(None),
            }
        };
        let (first, second, deft) = tokio::join!(
            self.timed_classical(problem, task_planner, opts, obs),
            self.timed_classical(problem, other, opts, obs),
            deft
        );
        let mut rest = vec![second?];
        if let Some(d) = deft? {
            rest.insert(0, d);
        }
        Ok(combine(first?, rest))
    }

    /// A classical planner run as one attempt, its time in `timings.fallback`.
    async fn timed_classical(
        &self,
        problem: Problem,
        planner: ClassicalPlanner,
        opts: &PlanOptions,
        obs: &Obstacles,
    ) -> Result<PlanOutcome, PlanError> {
        let started = Instant::now();
        let mut o = self
            .run_classical(problem, planner, opts.clone(), obs.clone())
            .await?;
        o.timings.fallback = started.elapsed();
        o.attempts = vec![Attempt::of(&o, o.timings.fallback)];
        Ok(o)
    }

    /// DEFT best-of-`samples` as one attempt; `adaptive`: [`FIRST_ROUND`] samples first, the rest
    /// only when none of them is valid.
    async fn plan_deft(
        &self,
        problem: &Problem,
        opts: &PlanOptions,
        adaptive: bool,
        obs: &Obstacles,
    ) -> Result<PlanOutcome, PlanError> {
        let started = Instant::now();
        let first = if adaptive {
            opts.samples.min(FIRST_ROUND)
        } else {
            opts.samples
        };
        let mut o = self.deft_round(problem, opts, 0, first, obs).await?;
        if !o.found && first < opts.samples {
            // Samples `first..samples` of the same seed: both rounds together are exactly the
            // samples of one best-of-`samples` request, and the better of them is its answer.
            let more = self
                .deft_round(problem, opts, first, opts.samples - first, obs)
                .await?;
            let t = (o.timings, more.timings);
            o = outcome::pick(o, vec![more]);
            o.timings = Timings {
                queue: t.0.queue + t.1.queue,
                inference: t.0.inference + t.1.inference,
                postprocess: t.0.postprocess + t.1.postprocess,
                mean_batch: 0.5 * (t.0.mean_batch + t.1.mean_batch),
                ..Default::default()
            };
        }
        o.seed = opts.seed;
        o.attempts = vec![Attempt::of(&o, started.elapsed())];
        Ok(o)
    }

    /// One engine request of `samples` samples of the request's seed from index `first_sample` on,
    /// every sample post-processed and validated.
    async fn deft_round(
        &self,
        problem: &Problem,
        opts: &PlanOptions,
        first_sample: usize,
        samples: usize,
        obs: &Obstacles,
    ) -> Result<PlanOutcome, PlanError> {
        let seed = opts.seed;
        let engine = self.engine.as_ref().ok_or_else(|| {
            PlanError::Unavailable(
                "no DEFT model is loaded: use planner rrt_connect or cartesian".into(),
            )
        })?;
        let req = EngineRequest {
            request: SampleRequest {
                start: problem.start,
                goal: problem.goal,
                embodiment: problem.embodiment,
                task: problem.task,
            },
            samples,
            seed,
            steps: opts.steps,
            guide: opts.guide.clone(),
            first_sample,
            deadline: opts.deadline,
            span: tracing::Span::current(),
        };
        let out = engine.sample(req).await?;
        let started = Instant::now();
        let me = self.clone();
        let problem = *problem;
        let refine = opts.refine;
        let obs = obs.clone();
        // CPU work (retiming, refinement, validation) off the async runtime. `postprocess` is the
        // work itself; waiting for a free blocking thread counts as queueing.
        let (selected, postprocess) = tokio::task::spawn_blocking(move || {
            let t = Instant::now();
            let r = me.select(&problem, &out.trajectories, refine, &obs);
            (r, t.elapsed())
        })
        .await
        .map_err(|e| PlanError::Internal(format!("post-processing task failed: {e}")))?;
        let (best, valid) = selected?;
        let pool_wait = started.elapsed().saturating_sub(postprocess);
        Ok(PlanOutcome {
            found: best.as_ref().is_some_and(|c| c.report.valid),
            report: best.as_ref().map(|c| c.report.clone()),
            trajectory: best.map(|c| c.trajectory),
            planner: PlannedBy::Deft,
            strategy: None,
            attempts: Vec::new(),
            samples_tried: samples,
            valid_samples: valid,
            seed,
            timings: Timings {
                queue: out.queue_wait + pool_wait,
                inference: out.inference,
                postprocess,
                mean_batch: out.mean_batch,
                ..Default::default()
            },
            message: None,
        })
    }

    /// Post-process and validate every sample; the best one ([`select::better`]; ties keep the earlier
    /// sample) and the number of valid ones.
    fn select(
        &self,
        problem: &Problem,
        samples: &[Trajectory],
        refine: bool,
        obs: &Obstacles,
    ) -> Result<(Option<Selected>, usize), PlanError> {
        let world = self.world(obs);
        let validator = Validator::with_world(world.clone(), self.tolerances)
            .map_err(|e| PlanError::Internal(e.to_string()))?;
        let timing = Candidate::TimeOptimal(PostOptions {
            refine,
            ..self.post
        });
        let mut best = Best::default();
        for (index, s) in samples.iter().enumerate() {
            let trajectory = match timing.time(&world, problem, &s.positions) {
                Ok(t) => t,
                // Retiming failed (e.g. the path needs longer than max_duration): judge the sample as
                // sampled, so that the report says what is wrong with it.
                Err(_) => s.clone().with_derived_derivatives(),
            };
            let report = validator.validate(problem, &trajectory);
            best.offer(Selected {
                trajectory,
                report,
                index,
            });
        }
        let valid = best.valid();
        Ok((best.into_best(), valid))
    }

    async fn run_classical(
        &self,
        problem: Problem,
        planner: ClassicalPlanner,
        opts: PlanOptions,
        obs: Obstacles,
    ) -> Result<PlanOutcome, PlanError> {
        let me = self.clone();
        tokio::task::spawn_blocking(move || {
            let mut out = me.classical_blocking(&problem, planner, &opts, &obs)?;
            // Among scene objects a timed RRT path can cut a corner into one (both timings fail the
            // validator's scene check, the path itself was free at its resolution): RRT again with
            // other seeds (derived, so the answer stays reproducible from the seed).
            for k in 1..SCENE_RRT_ATTEMPTS {
                let late = opts.deadline.is_some_and(|d| Instant::now() >= d);
                if out.found || planner != ClassicalPlanner::RrtConnect || obs.is_empty() || late {
                    break;
                }
                let o = PlanOptions {
                    seed: deft_core::seed::derive_seed(opts.seed, 0x5cee, k as u64),
                    ..opts.clone()
                };
                out = me.classical_blocking(&problem, planner, &o, &obs)?;
                out.seed = opts.seed;
            }
            Ok(out)
        })
        .await
        .map_err(|e| PlanError::Internal(format!("classical planner task failed: {e}")))?
    }

    /// The classical planner under ξ: its path timed both time-optimally (as DEFT samples are) and
    /// with minimum jerk over `max_duration` (the paper's baseline), each validated; the better wins
    /// ([`select::select_best`]).
    fn classical_blocking(
        &self,
        problem: &Problem,
        planner: ClassicalPlanner,
        opts: &PlanOptions,
        obs: &Obstacles,
    ) -> Result<PlanOutcome, PlanError> {
        let world = self.world(obs);
        let e = &problem.embodiment;
        let path = match planner {
            ClassicalPlanner::RrtConnect => {
                // A wall-time budget bounded by the request's deadline (the data generator plans by
                // iterations only, for reproducibility; a service request must answer in time).
                let budget = opts.deadline.map_or(RRT_BUDGET, |d| {
                    d.saturating_duration_since(Instant::now()).min(RRT_BUDGET)
                });
                let cfg = RrtConfig {
                    seed: opts.seed,
                    max_time: Some(budget),
                    max_iterations: RRT_ITERATIONS,
                    ..RrtConfig::default()
                };
                rrt_connect::plan(&world, e, &problem.start, &problem.goal, &cfg).map(|p| p.path)
            }
            ClassicalPlanner::Cartesian => cartesian::plan(
                &world,
                e,
                &problem.start,
                &problem.goal,
                &CartesianConfig {
                    position_tolerance: CARTESIAN_POSITION_TOLERANCE,
                    ..CartesianConfig::default()
                },
            )
            .map(|p| p.path),
        };
        let name = PlannedBy::from(planner);
        let path = match path {
            Ok(p) => p,
            Err(err) => {
                if let Some((field, reason)) = input_error(&err) {
                    return Err(PlanError::Invalid { field, reason });
                }
                // The planner gave up (budget, IK failure, …): a result without a trajectory.
                return Ok(PlanOutcome {
                    found: false,
                    trajectory: None,
                    report: None,
                    planner: name,
                    strategy: None,
                    attempts: Vec::new(),
                    samples_tried: 0,
                    valid_samples: 0,
                    seed: opts.seed,
                    timings: Timings::default(),
                    message: Some(err.to_string()),
                });
            }
        };
        let validator = Validator::with_world(world, self.tolerances)
            .map_err(|e| PlanError::Internal(e.to_string()))?;
        let candidates = [
            Candidate::TimeOptimal(PostOptions {
                refine: opts.refine,
                n_points: Some(select::WAYPOINTS),
                ..self.post
            }),
            Candidate::min_jerk(problem.max_duration),
        ];
        let best = select::select_best(&validator, problem, &path, &candidates);
        let found = best.as_ref().is_some_and(|c| c.report.valid);
        Ok(PlanOutcome {
            found,
            report: best.as_ref().map(|c| c.report.clone()),
            trajectory: best.map(|c| c.trajectory),
            planner: name,
            strategy: None,
            attempts: Vec::new(),
            samples_tried: 0,
            valid_samples: 0,
            seed: opts.seed,
            timings: Timings::default(),
            message: None,
        })
    }
}

/// How far (m) a Cartesian waypoint's TCP may stay from the line when the IK cannot close the gap (a
/// failed joint can make the exact line unreachable by a millimetre or two): half the validator's
/// plane tolerance (EVALUATION.md §2: 1 cm; the line's is 2 cm). The path is then refined and the
/// trajectory validated like any other. The planner's own default (1 mm) stays for the training data,
/// which must lie on the line.
pub const CARTESIAN_POSITION_TOLERANCE: f64 = 5e-3;

/// RRT-Connect runs of a classical plan among scene objects, until one is valid.
const SCENE_RRT_ATTEMPTS: usize = 3;

/// Start and goal checked once, before any planner and whatever the options: inside ξ (locked joints
/// at their angle, one-sided joints moving their way) and collision free (self, floor, and the
/// world's scene and attached objects: the error names the link and the object). A bad endpoint is
/// the caller's error, its field `start` / `goal` (or `start[j]` / `goal[j]` for one joint), relative
/// to the problem. `world`: a [`CollisionWorld`] or a bare `&Robot`.
pub fn check_endpoints<'r>(
    world: impl Into<CollisionWorld<'r>>,
    problem: &Problem,
) -> Result<(), PlanError> {
    deft_classical::check_problem(world, &problem.embodiment, &problem.start, &problem.goal)
        .map_err(|err| match input_error(&err) {
            Some((field, reason)) => PlanError::Invalid { field, reason },
            None => PlanError::Internal(format!("checking the problem: {err}")),
        })
}
