//! The evaluation loop: conditions in chunks; per chunk the pairs are drawn (rayon), the classical
//! planners and the oracle run on the rayon pool while the DEFT variants go through one shared engine
//! (many requests in flight, so that the engine batches them), every answer is validated in both
//! duration regimes, and the chunk's trials are handed to the sink in (condition, pair, planner)
//! order — the output does not depend on the thread count or on completion order.
//!
//! ## Duration regimes: one trajectory per trial, judged at 5 s and at 10 s
//!
//! The results format has one trajectory per trial, validated against both limits (only the
//! duration check can differ). Each planner therefore plans once, under a policy that is fair to both:
//!
//! - **DEFT variants** plan with `max_duration` = 10 s and are timed as fast as the limits allow (the
//!   jerk-limited time optimum, no slack: issue 23). So a trajectory fails the fixed regime on duration
//!   exactly when its jerk-limited time-optimal timing needs more than 5 s.
//! - **baseline and straight_line** time their path with minimum jerk over 5 s, the paper's fixed
//!   horizon. When that trajectory fails only timing checks (velocities, velocity consistency,
//!   accelerations, end velocity), the same path is timed with minimum jerk over 10 s (the scaled
//!   regime's `max_duration`) and that trajectory is the trial's: it fails the fixed regime on
//!   duration and passes the scaled one when 10 s are slow enough. Minimum jerk visits the same path
//!   points at any duration, so stretching changes no geometric check
//!   ([`deft_planning::select::first_or_slower`]).
//!
//! ## Certified constrained pairs
//!
//! The oracle is the Cartesian planner with a generous budget: five configurations (the baseline's,
//! 200 IK iterations, 128 waypoints, null-space gains 0.1 and 0.6), each path timed three ways
//! (minimum jerk over 5 s and over 10 s, time-optimal retiming with refinement within 10 s). The pair
//! is certified when one of them is valid at 10 s ([`deft_planning::select::select_best`]). The
//! baseline's own trajectories are among them, so every pair the baseline solves is certified.

use super::draw::{self, Condition, ConditionPairs, Pair, Shard, Skipped};
use super::ood::{OodClassifier, OodScore, normalize_xi};
use super::presets::Preset;
use super::surface_audit::{SURFACE_AUDIT_BELOW, SurfaceSummary};
use super::trial::{EvalPlanner, FIXED_S, NO_TRAJECTORY, SCALED_S, Trial};
use crate::sampling::{FailureDistribution, PairConfig, derive_seed};
use deft_classical::cartesian::{self, CartesianConfig};
use deft_classical::{ClassicalPlanner, IkConfig, RrtConfig};
use deft_core::embodiment::Embodiment;
use deft_core::problem::{Problem, ProblemError, Task};
use deft_core::robot::{Robot, SurfaceAudit, SurfacePoints};
use deft_core::trajectory::Trajectory;
use deft_core::validate::Validator;
use deft_planning::BaselineConfig;
use deft_planning::postprocess::PostOptions;
use deft_planning::select::{self, Candidate};
use deft_planning::{PlanError, PlanOptions, Planner, PlannerKind, Strategy};
use rayon::prelude::*;
use std::collections::HashMap;
use std::sync::Arc;
use std::time::Instant;

/// Why a run stopped.
#[derive(Debug, thiserror::Error)]
pub enum EvalError {
    #[error("planner {0} needs a model, and none is loaded")]
    NoModel(EvalPlanner),
    #[error("{0}")]
    Config(String),
    #[error("condition {condition}, pair {pair}: {source}")]
    Problem {
        condition: usize,
        pair: usize,
        source: ProblemError,
    },
    #[error("condition {condition}, pair {pair}, {planner}: {source}")]
    Planner {
        condition: usize,
        pair: usize,
        planner: EvalPlanner,
        source: PlanError,
    },
    #[error("preset: {0}")]
    Preset(#[from] super::presets::PresetError),
    #[error("runtime: {0}")]
    Runtime(String),
    #[error("writing results: {0}")]
    Io(#[from] std::io::Error),
}

/// Where the conditions come from.
#[derive(Debug, Clone, PartialEq)]
pub enum ConditionSource {
    /// `count` conditions drawn from the distribution (EVALUATION.md §3).
    Drawn {
        count: usize,
        distribution: FailureDistribution,
    },
    /// Named conditions, one each, in order.
    Presets(Vec<Preset>),
}

/// Options of a run.
#[derive(Debug, Clone)]
pub struct EvalConfig {
    pub seed: u64,
    pub source: ConditionSource,
    /// Pairs per condition (even indices unconstrained, odd constrained).
    pub pairs: usize,
    pub shard: Shard,
    pub planners: Vec<EvalPlanner>,
    /// Samples of `deft_best_of_n`, `deft_refine` and `deft_service`.
    pub best_of: usize,
    pub pair_config: PairConfig,
    /// Conditions per chunk (drawn, planned and written together).
    pub chunk: usize,
    /// DEFT requests in flight at once (the engine's queue must hold them).
    pub max_in_flight: usize,
    /// RRT-Connect iteration budget of the baseline (no wall-time budget, so results reproduce).
    pub rrt_iterations: usize,
    /// Write `planning_time_s` = 0 so that runs are byte-identical (tests, reproducibility checks).
    pub zero_times: bool,
    /// Issue 18: measure every valid answer's real-surface bounds with these points
    /// (`--surface-audit`); the smallest are in [`Summary::surface`].
    pub surface: Option<Arc<SurfacePoints>>,
}

impl Default for EvalConfig {
    fn default() -> Self {
        EvalConfig {
            seed: 1,
            source: ConditionSource::Drawn {
                count: 300,
                distribution: FailureDistribution::default(),
            },
            pairs: 10,
            shard: Shard::default(),
            planners: EvalPlanner::ALL.to_vec(),
            best_of: 8,
            pair_config: PairConfig::default(),
            chunk: 16,
            max_in_flight: 128,
            rrt_iterations: 20_000,
            zero_times: false,
            surface: None,
        }
    }
}

impl EvalConfig {
    /// Total conditions of the run (all shards).
    pub fn total_conditions(&self) -> usize {
        match &self.source {
            ConditionSource::Drawn { count, .. } => *count,
            ConditionSource::Presets(p) => p.len(),
        }
    }

    /// This shard's conditions (global indices).
    pub fn condition_range(&self) -> std::ops::Range<usize> {
        draw::shard_range(self.total_conditions(), self.shard.index, self.shard.count)
    }

    /// Condition `index` (global).
    pub fn condition(&self, robot: &Robot, index: usize) -> Result<Condition, EvalError> {
        match &self.source {
            ConditionSource::Drawn { distribution, .. } => Ok(draw::draw_condition(
                &robot.limits,
                distribution,
                self.seed,
                index,
            )),
            ConditionSource::Presets(list) => {
                let p = list.get(index).ok_or_else(|| {
                    EvalError::Config(format!("condition {index}: no such preset"))
                })?;
                Ok(Condition {
                    index,
                    seed: draw::preset_seed(self.seed, p.name),
                    failure: p.condition(&robot.limits)?,
                    preset: Some(p.name),
                })
            }
        }
    }

    /// Samples a trial of `p` may draw (`deft_cascade` writes those it drew, 0 when its classical
    /// stage answered).
    fn samples_of(&self, p: EvalPlanner) -> usize {
        match p {
            EvalPlanner::DeftBestOfN
            | EvalPlanner::DeftRefine
            | EvalPlanner::DeftService
            | EvalPlanner::DeftCascade => self.best_of,
            _ => 1,
        }
    }
}

/// The DEFT planners (each wraps the shared engine of its model).
#[derive(Clone, Default)]
pub struct Models {
    /// The shipped model: `deft`, `deft_best_of_n`, `deft_refine`.
    pub deft: Option<Planner>,
    /// The ablation model: `deft_nocond`.
    pub nocond: Option<Planner>,
}

/// Progress reporting (the CLI's bar).
pub trait Progress: Send + Sync {
    /// The number of trials expected (updated as pairs are drawn).
    fn set_total(&self, total: u64);
    /// `n` more trials done.
    fn inc(&self, n: u64);
}

/// No progress reporting.
pub struct NoProgress;

impl Progress for NoProgress {
    fn set_total(&self, _: u64) {}
    fn inc(&self, _: u64) {}
}

/// What a run did (for the meta file).
#[derive(Debug, Clone, Default, serde::Serialize)]
pub struct Summary {
    pub conditions: Vec<usize>,
    pub trials: usize,
    pub trials_by_planner: std::collections::BTreeMap<String, usize>,
    pub pairs_drawn: usize,
    /// Conditions infeasible for constrained motion (no first constrained pair found).
    pub infeasible_constrained: Vec<usize>,
    /// Pairs not drawn (the infeasible conditions' first constrained pair included).
    pub skipped: Vec<Skipped>,
    pub certified_pairs: usize,
    pub constrained_pairs: usize,
    pub ood_conditions: usize,
    pub wall_time_s: f64,
    /// The real-surface audit of the valid answers (`None` without [`EvalConfig::surface`]).
    pub surface: Option<SurfaceSummary>,
}

/// One trajectory judged in both regimes.
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct Judged {
    pub(crate) success_fixed: bool,
    pub(crate) success_scaled: bool,
    pub(crate) failed_fixed: Vec<String>,
    pub(crate) failed_scaled: Vec<String>,
    pub(crate) duration: Option<f64>,
    /// The real-surface audit of a valid answer, when the run measures it.
    pub(crate) surface: Option<SurfaceAudit>,
}

fn failed_names(r: &deft_core::validate::Report) -> Vec<String> {
    r.failures().map(|c| c.name.name().to_string()).collect()
}

/// `t` validated at 5 s (`p5`) and at 10 s (`p10`) by `v` (its world: the robot, or a scene too);
/// with `surface`, a valid answer's real-surface audit too.
pub(crate) fn judge(
    v: &Validator,
    p5: &Problem,
    p10: &Problem,
    t: Option<&Trajectory>,
    surface: Option<&SurfacePoints>,
) -> Judged {
    match t {
        None => Judged {
            success_fixed: false,
            success_scaled: false,
            failed_fixed: vec![NO_TRAJECTORY.into()],
            failed_scaled: vec![NO_TRAJECTORY.into()],
            duration: None,
            surface: None,
        },
        Some(t) => {
            let r5 = v.validate(p5, t);
            let r10 = v.validate(p10, t);
            let surface = surface
                .filter(|_| r10.valid)
                .map(|s| s.audit(v.robot(), &v.swept_configurations(t), SURFACE_AUDIT_BELOW));
            Judged {
                surface,
                success_fixed: r5.valid,
                success_scaled: r10.valid,
                failed_fixed: failed_names(&r5),
                failed_scaled: failed_names(&r10),
                duration: Some(t.duration()),
            }
        }
    }
}

/// The two problems of a pair: max_duration 5 s and 10 s.
fn problems(pair: &Pair, e: &Embodiment) -> Result<(Problem, Problem), EvalError> {
    let mk = |d| {
        Problem::new(pair.start, pair.goal, *e, pair.task, d).map_err(|source| EvalError::Problem {
            condition: pair.condition,
            pair: pair.index,
            source,
        })
    };
    Ok((mk(FIXED_S)?, mk(SCALED_S)?))
}

/// A classical planner's trajectory for a pair (see the module documentation for the timing rule:
/// [`select::first_or_slower`]) and the wall time of planning + timing.
fn classical_trial(
    robot: &Robot,
    v: &Validator,
    planner: EvalPlanner,
    pair: &Pair,
    p5: &Problem,
    rrt_iterations: usize,
) -> (Option<Trajectory>, f64) {
    let t0 = Instant::now();
    let path: Option<Vec<deft_core::Joints>> = match (planner, pair.task) {
        (EvalPlanner::Baseline, _) => {
            let cfg = BaselineConfig {
                rrt: RrtConfig {
                    seed: derive_seed(pair.seed, draw::STREAM_RRT, 0),
                    max_iterations: rrt_iterations,
                    max_time: None,
                    ..RrtConfig::default()
                },
                ..BaselineConfig::default()
            };
            deft_planning::plan_baseline(robot, p5, &cfg)
                .ok()
                .map(|p| p.path)
        }
        (_, Task::Unconstrained) => Some(vec![pair.start, pair.goal]),
        (_, Task::Constrained) => cartesian::plan(
            robot,
            &p5.embodiment,
            &pair.start,
            &pair.goal,
            &CartesianConfig::default(),
        )
        .ok()
        .map(|p| p.path),
    };
    let Some(path) = path else {
        return (None, t0.elapsed().as_secs_f64());
    };
    let planned = t0.elapsed();
    match select::first_or_slower(
        v,
        p5,
        &path,
        &Candidate::min_jerk_quintic(FIXED_S),
        &Candidate::min_jerk_quintic(SCALED_S),
    ) {
        Some(r) => (Some(r.trajectory), (planned + r.timing).as_secs_f64()),
        None => (None, t0.elapsed().as_secs_f64()),
    }
}

/// The Cartesian configurations the oracle tries, the baseline's first.
fn oracle_configs() -> Vec<CartesianConfig> {
    let base = CartesianConfig::default();
    let ik200 = |null_gain: f64| CartesianConfig {
        ik: IkConfig {
            max_iterations: 200,
            null_gain,
            ..base.ik
        },
        ..base
    };
    vec![
        base,
        ik200(base.ik.null_gain),
        CartesianConfig {
            waypoints: 128,
            ..ik200(base.ik.null_gain)
        },
        ik200(0.1),
        ik200(0.6),
    ]
}

/// The timings the oracle tries on each of its paths: minimum jerk over 5 s and 10 s, time-optimal
/// with refinement within 10 s.
pub(crate) fn oracle_candidates() -> [Candidate; 3] {
    [
        Candidate::min_jerk(FIXED_S),
        Candidate::min_jerk(SCALED_S),
        Candidate::TimeOptimal(PostOptions {
            refine: true,
            n_points: Some(select::WAYPOINTS),
            ..PostOptions::default()
        }),
    ]
}

/// Whether the oracle finds a trajectory valid at 10 s for a constrained problem (in the validator's
/// world: the robot alone, or a scene's).
pub(crate) fn certify(v: &Validator, p10: &Problem) -> bool {
    let candidates = oracle_candidates();
    oracle_configs().iter().any(|cfg| {
        cartesian::plan(v.world(), &p10.embodiment, &p10.start, &p10.goal, cfg).is_ok_and(|plan| {
            select::select_best(v, p10, &plan.path, &candidates).is_some_and(|s| s.report.valid)
        })
    })
}

/// A DEFT answer before judging.
struct DeftAnswer {
    pair: usize,
    planner: EvalPlanner,
    trajectory: Option<Trajectory>,
    time_s: f64,
    /// Samples drawn, as the trial writes them.
    samples: usize,
}

/// A judged answer of the facade loop: the judgement, the planning time, the samples written.
type Answers = HashMap<(usize, EvalPlanner), (Judged, f64, usize)>;

/// The trials of the chunk that run through the `planning::Planner` facade and the shared engine
/// (pair index, planner): the DEFT variants and `classical_service`; some are copies.
///
/// - `deft_refine` on an unconstrained pair is `deft_best_of_n`'s answer (refinement does nothing
///   there; same seed, same samples).
/// - `deft_service` is `deft_refine`'s answer wherever that one is valid at 10 s: the service falls
///   back only when no sample is valid under the request's max_duration (10 s here), so it runs in a
///   second pass, on the other pairs only ([`service_jobs`]).
fn deft_jobs(config: &EvalConfig, pairs: &[(Pair, Embodiment)]) -> Vec<(usize, EvalPlanner)> {
    let copy_refine = config.planners.contains(&EvalPlanner::DeftBestOfN);
    let has_refine = config.planners.contains(&EvalPlanner::DeftRefine);
    let mut jobs = Vec::new();
    for (i, (pair, _)) in pairs.iter().enumerate() {
        for &p in config.planners.iter().filter(|p| through_facade(**p)) {
            if p == EvalPlanner::DeftRefine && pair.task == Task::Unconstrained && copy_refine {
                continue;
            }
            if p == EvalPlanner::DeftService && has_refine {
                continue;
            }
            jobs.push((i, p));
        }
    }
    jobs
}

/// Whether `p` runs in the facade loop ([`run_deft`]) rather than on the rayon pool.
fn through_facade(p: EvalPlanner) -> bool {
    p.is_deft() || p == EvalPlanner::ClassicalService
}

/// The request options of facade planner `p` on `pair`.
fn facade_options(config: &EvalConfig, p: EvalPlanner, pair: &Pair) -> PlanOptions {
    facade_options_for(config.samples_of(p), p, pair.seed, pair.task)
}

/// [`facade_options`] of a planner drawing `samples` for a pair of seed `seed` and task `task`.
pub(crate) fn facade_options_for(
    samples: usize,
    p: EvalPlanner,
    seed: u64,
    task: Task,
) -> PlanOptions {
    let base = PlanOptions {
        samples,
        seed,
        refine: matches!(
            p,
            EvalPlanner::DeftRefine
                | EvalPlanner::DeftService
                | EvalPlanner::DeftCascade
                | EvalPlanner::ClassicalService
        ),
        fallback: p == EvalPlanner::DeftService,
        planner: PlannerKind::Deft,
        ..PlanOptions::default()
    };
    match p {
        EvalPlanner::DeftCascade => PlanOptions {
            planner: PlannerKind::Auto,
            strategy: Strategy::Cascade,
            fallback: true,
            ..base
        },
        EvalPlanner::ClassicalService => PlanOptions {
            planner: match task {
                Task::Unconstrained => PlannerKind::Classical(ClassicalPlanner::RrtConnect),
                Task::Constrained => PlannerKind::Classical(ClassicalPlanner::Cartesian),
            },
            samples: 1,
            ..base
        },
        _ => base,
    }
}

/// The answer `deft_refine` gave on pair `i` (its own, or the copy of `deft_best_of_n`'s).
fn refine_key(answers: &Answers, i: usize) -> (usize, EvalPlanner) {
    if answers.contains_key(&(i, EvalPlanner::DeftRefine)) {
        (i, EvalPlanner::DeftRefine)
    } else {
        (i, EvalPlanner::DeftBestOfN)
    }
}

/// Second pass of `deft_service`: the pairs where `deft_refine` found nothing valid at 10 s.
fn service_jobs(
    config: &EvalConfig,
    pairs: &[(Pair, Embodiment)],
    answers: &Answers,
) -> Vec<(usize, EvalPlanner)> {
    if !config.planners.contains(&EvalPlanner::DeftService)
        || !config.planners.contains(&EvalPlanner::DeftRefine)
    {
        return Vec::new();
    }
    (0..pairs.len())
        .filter(|&i| {
            answers
                .get(&refine_key(answers, i))
                .is_none_or(|(j, _, _)| !j.success_scaled)
        })
        .map(|i| (i, EvalPlanner::DeftService))
        .collect()
}

/// The given facade trials: the DEFT variants through the shared engine, `classical_service` through
/// `classical` (the facade without a model).
fn run_deft(
    rt: &tokio::runtime::Runtime,
    config: &EvalConfig,
    models: &Models,
    classical: &Planner,
    pairs: &[(Pair, Embodiment)],
    todo: Vec<(usize, EvalPlanner)>,
    progress: &Arc<dyn Progress>,
) -> Result<Vec<DeftAnswer>, EvalError> {
    let mut jobs: Vec<(usize, EvalPlanner, Planner)> = Vec::new();
    for (i, p) in todo {
        let planner = match p {
            EvalPlanner::DeftNocond => models.nocond.clone(),
            EvalPlanner::ClassicalService => Some(classical.clone()),
            _ => models.deft.clone(),
        }
        .ok_or(EvalError::NoModel(p))?;
        jobs.push((i, p, planner));
    }
    if jobs.is_empty() {
        return Ok(Vec::new());
    }
    let sem = Arc::new(tokio::sync::Semaphore::new(config.max_in_flight.max(1)));
    let results = rt.block_on(async {
        let mut set = tokio::task::JoinSet::new();
        for (i, p, planner) in jobs {
            let (pair, e) = pairs[i];
            let opts = facade_options(config, p, &pair);
            let samples = opts.samples;
            let sem = sem.clone();
            let progress = progress.clone();
            set.spawn(async move {
                let _permit = sem.acquire_owned().await;
                let problem = Problem::new(pair.start, pair.goal, e, pair.task, SCALED_S).map_err(
                    |source| EvalError::Problem {
                        condition: pair.condition,
                        pair: pair.index,
                        source,
                    },
                )?;
                let out =
                    planner
                        .plan(problem, opts)
                        .await
                        .map_err(|source| EvalError::Planner {
                            condition: pair.condition,
                            pair: pair.index,
                            planner: p,
                            source,
                        })?;
                let drawn = out.samples_tried;
                let time_s = request_time(&out);
                progress.inc(1);
                Ok::<_, EvalError>(DeftAnswer {
                    pair: i,
                    planner: p,
                    trajectory: out.trajectory,
                    time_s,
                    samples: if p == EvalPlanner::DeftCascade {
                        drawn
                    } else {
                        samples
                    },
                })
            });
        }
        let mut out = Vec::new();
        while let Some(r) = set.join_next().await {
            match r {
                Ok(Ok(a)) => out.push(a),
                Ok(Err(e)) => return Err(e),
                Err(e) => return Err(EvalError::Runtime(e.to_string())),
            }
        }
        Ok(out)
    })?;
    Ok(results)
}

/// The runtime of the facade requests: one worker, the blocking pool as wide as rayon's.
pub(crate) fn eval_runtime() -> Result<tokio::runtime::Runtime, EvalError> {
    tokio::runtime::Builder::new_multi_thread()
        .worker_threads(1)
        .max_blocking_threads(rayon::current_num_threads().max(1))
        .enable_all()
        .build()
        .map_err(|e| EvalError::Runtime(e.to_string()))
}

/// The post-processing of every facade planner of the evaluation: the service's own (jerk-limited
/// time-optimal, no slack; module documentation).
pub(crate) fn eval_post_options() -> PostOptions {
    PostOptions::default()
}

/// The planning time a trial writes for a facade answer: the request's share of the batched denoiser
/// time, plus its post-processing and validation of every sample and its fallback (module
/// documentation of `deft eval`).
pub(crate) fn request_time(out: &deft_planning::PlanOutcome) -> f64 {
    let t = out.timings;
    let drawn = out.samples_tried;
    let share = if t.mean_batch > 0.0 {
        t.inference.as_secs_f64() * drawn as f64 / t.mean_batch.max(drawn as f64)
    } else {
        t.inference.as_secs_f64()
    };
    share + t.postprocess.as_secs_f64() + t.fallback.as_secs_f64()
}

/// Run the evaluation of this shard's conditions; the sink gets each chunk's trials in order.
pub fn run(
    robot: &Arc<Robot>,
    config: &EvalConfig,
    ood: &OodClassifier,
    models: &Models,
    progress: Arc<dyn Progress>,
    sink: &mut dyn FnMut(&[Trial]) -> Result<(), EvalError>,
) -> Result<Summary, EvalError> {
    let started = Instant::now();
    if config.pairs == 0 || config.pairs > draw::MAX_PAIRS {
        return Err(EvalError::Config(format!(
            "pairs: {} is not in 1..={}",
            config.pairs,
            draw::MAX_PAIRS
        )));
    }
    if config.planners.is_empty() {
        return Err(EvalError::Config("no planner to run".into()));
    }
    for &p in &config.planners {
        let loaded = match p {
            EvalPlanner::DeftNocond => models.nocond.is_some(),
            p if p.is_deft() => models.deft.is_some(),
            _ => true,
        };
        if !loaded {
            return Err(EvalError::NoModel(p));
        }
    }
    let post = eval_post_options();
    let models = Models {
        deft: models.deft.clone().map(|p| p.with_post_options(post)),
        nocond: models.nocond.clone().map(|p| p.with_post_options(post)),
    };
    let classical = Planner::new(robot.clone(), None).with_post_options(post);
    let rt = eval_runtime()?;
    let range = config.condition_range();
    let n_planners = config.planners.len() as u64;
    let mut total = (range.len() * config.pairs) as u64 * n_planners;
    progress.set_total(total);
    let mut summary = Summary {
        conditions: range.clone().collect(),
        ..Summary::default()
    };
    let indices: Vec<usize> = range.collect();
    for chunk in indices.chunks(config.chunk.max(1)) {
        let conditions: Vec<Condition> = chunk
            .iter()
            .map(|&i| config.condition(robot, i))
            .collect::<Result<_, _>>()?;
        let scores: Vec<OodScore> = conditions
            .iter()
            .map(|c| ood.classify(&normalize_xi(c.embodiment(), &robot.limits)))
            .collect();
        let drawn: Vec<ConditionPairs> = conditions
            .par_iter()
            .map(|c| draw::draw_pairs(robot, c, config.pairs, &config.pair_config))
            .collect();
        let mut pairs: Vec<(Pair, Embodiment)> = Vec::new();
        let mut cond_of: HashMap<usize, usize> = HashMap::new();
        for (ci, (c, d)) in conditions.iter().zip(&drawn).enumerate() {
            cond_of.insert(c.index, ci);
            if d.constrained_infeasible {
                summary.infeasible_constrained.push(c.index);
            }
            summary.skipped.extend(d.skipped.iter().cloned());
            let missing = (config.pairs - d.pairs.len()) as u64 * n_planners;
            total -= missing;
            pairs.extend(d.pairs.iter().map(|p| (*p, *c.embodiment())));
        }
        progress.set_total(total);
        summary.pairs_drawn += pairs.len();
        summary.ood_conditions += scores.iter().filter(|s| s.ood).count();

        let classical_planners: Vec<EvalPlanner> = config
            .planners
            .iter()
            .copied()
            .filter(|p| !through_facade(*p))
            .collect();
        // Classical planners and the oracle on the rayon pool, DEFT through the engine, concurrently.
        let (classical_out, deft_out) = std::thread::scope(|s| {
            let first = deft_jobs(config, &pairs);
            let deft =
                s.spawn(|| run_deft(&rt, config, &models, &classical, &pairs, first, &progress));
            let classical: Result<Vec<_>, EvalError> = pairs
                .par_iter()
                .enumerate()
                .map(|(i, (pair, e))| {
                    let v = Validator::new(robot);
                    let (p5, p10) = problems(pair, e)?;
                    let certified = (pair.task == Task::Constrained).then(|| certify(&v, &p10));
                    let mut out = Vec::new();
                    for &p in &classical_planners {
                        let (t, time) =
                            classical_trial(robot, &v, p, pair, &p5, config.rrt_iterations);
                        out.push((
                            p,
                            judge(&v, &p5, &p10, t.as_ref(), config.surface.as_deref()),
                            time,
                        ));
                        progress.inc(1);
                    }
                    Ok((i, certified, out))
                })
                .collect();
            let deft = deft
                .join()
                .map_err(|_| EvalError::Runtime("the DEFT thread panicked".into()));
            (classical, deft)
        });
        let classical_out = classical_out?;
        let deft_out = deft_out??;
        // Judge the DEFT answers; then the service's fallback pass, where deft_refine failed.
        let judge_all = |answers: Vec<DeftAnswer>| {
            answers
                .into_par_iter()
                .map(|a| {
                    let (pair, e) = &pairs[a.pair];
                    let v = Validator::new(robot);
                    let (p5, p10) = problems(pair, e)?;
                    Ok((
                        (a.pair, a.planner),
                        (
                            judge(
                                &v,
                                &p5,
                                &p10,
                                a.trajectory.as_ref(),
                                config.surface.as_deref(),
                            ),
                            a.time_s,
                            a.samples,
                        ),
                    ))
                })
                .collect::<Result<Vec<_>, EvalError>>()
        };
        let mut by_pair_planner: Answers = judge_all(deft_out)?.into_iter().collect();
        let second = service_jobs(config, &pairs, &by_pair_planner);
        if !second.is_empty() {
            let answers = run_deft(&rt, config, &models, &classical, &pairs, second, &progress)?;
            by_pair_planner.extend(judge_all(answers)?);
        }
        // Assemble the chunk's trials.
        let mut certified: Vec<Option<bool>> = vec![None; pairs.len()];
        let mut trials: Vec<Trial> = Vec::new();
        let make = |i: usize,
                    planner: EvalPlanner,
                    j: &Judged,
                    time: f64,
                    samples: usize,
                    cert: Option<bool>| {
            let (pair, _) = &pairs[i];
            let ci = cond_of[&pair.condition];
            let c = &conditions[ci];
            let s = scores[ci];
            Trial {
                condition: c.index,
                pair: pair.index,
                seed: pair.seed,
                planner,
                task: pair.task,
                failure_type: c.failure.kind,
                k_failed: c.k_failed(),
                locked: c.locked(),
                ood: s.ood,
                mahalanobis: s.mahalanobis,
                knn: s.knn,
                certified: cert,
                success_fixed: j.success_fixed,
                success_scaled: j.success_scaled,
                failed_checks_fixed: j.failed_fixed.clone(),
                failed_checks_scaled: j.failed_scaled.clone(),
                planning_time_s: if config.zero_times { 0.0 } else { time },
                duration_s: j.duration,
                samples,
            }
        };
        let audit = |summary: &mut Summary, t: Option<&Trial>, j: &Judged| {
            if let (Some(t), Some(a)) = (t, &j.surface) {
                summary
                    .surface
                    .get_or_insert_with(SurfaceSummary::default)
                    .add(robot, t, a);
            }
        };
        for (i, cert, out) in &classical_out {
            certified[*i] = *cert;
            for (p, j, time) in out {
                trials.push(make(*i, *p, j, *time, 1, *cert));
                audit(&mut summary, trials.last(), j);
            }
        }
        let constrained = pairs
            .iter()
            .filter(|(p, _)| p.task == Task::Constrained)
            .count();
        for (i, (pair, _)) in pairs.iter().enumerate() {
            for &p in config.planners.iter().filter(|p| through_facade(**p)) {
                let key = if by_pair_planner.contains_key(&(i, p)) {
                    (i, p)
                } else if p == EvalPlanner::DeftRefine && pair.task == Task::Unconstrained {
                    progress.inc(1);
                    (i, EvalPlanner::DeftBestOfN)
                } else if p == EvalPlanner::DeftService {
                    progress.inc(1);
                    refine_key(&by_pair_planner, i)
                } else {
                    (i, p)
                };
                let (j, time, _) = by_pair_planner
                    .get(&key)
                    .ok_or_else(|| EvalError::Runtime(format!("no answer of {p} on pair {i}")))?;
                // A copy writes its own planner's samples (the same as the original's).
                let samples = match by_pair_planner.get(&(i, p)) {
                    Some((_, _, s)) => *s,
                    None => config.samples_of(p),
                };
                trials.push(make(i, p, j, *time, samples, certified[i]));
                audit(&mut summary, trials.last(), j);
            }
        }
        summary.constrained_pairs += constrained;
        summary.certified_pairs += certified.iter().filter(|c| **c == Some(true)).count();
        trials.sort_by_key(|t| (t.condition, t.pair, t.planner));
        for t in &trials {
            *summary
                .trials_by_planner
                .entry(t.planner.name().to_string())
                .or_default() += 1;
        }
        summary.trials += trials.len();
        sink(&trials)?;
    }
    summary.wall_time_s = started.elapsed().as_secs_f64();
    Ok(summary)
}
