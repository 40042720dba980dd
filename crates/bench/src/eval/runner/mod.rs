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
//!   jerk-limited time optimum, no slack). So a trajectory fails the fixed regime on duration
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

mod config;
mod facade;
mod judge;

pub use config::{ConditionSource, EvalConfig, EvalError, Models, NoProgress, Progress, Summary};
pub(crate) use facade::{
    DeftAnswer, eval_post_options, eval_runtime, facade_options_for, request_time, run_deft,
    through_facade,
};
pub(crate) use judge::{Judged, certify, classical_trial, judge, oracle_candidates, problems};

use super::draw::{self, Condition, ConditionPairs, Pair};
use super::ood::{OodClassifier, OodScore, normalize_xi};
use super::surface_audit::SurfaceSummary;
use super::trial::{EvalPlanner, Trial};
use deft_core::embodiment::Embodiment;
use deft_core::problem::Task;
use deft_core::robot::Robot;
use deft_core::validate::Validator;
use deft_planning::Planner;
use facade::{Answers, deft_jobs, refine_key, service_jobs};
use rayon::prelude::*;
use std::collections::HashMap;
use std::sync::Arc;
use std::time::Instant;

/// The classical planners' judged trials of one pair: its index, whether it is certified
/// (constrained pairs only), and per planner the judgement and the planning time.
type ClassicalPair = (usize, Option<bool>, Vec<(EvalPlanner, Judged, f64)>);

/// What the loop shares between chunks: the planners, the runtime of the facade requests, progress.
struct Context<'a> {
    robot: &'a Arc<Robot>,
    config: &'a EvalConfig,
    models: &'a Models,
    classical: &'a Planner,
    rt: &'a tokio::runtime::Runtime,
    progress: &'a Arc<dyn Progress>,
}

/// One chunk's conditions, their ID/OOD scores and their drawn pairs (each with its condition's
/// embodiment); `cond_of` maps a condition's global index to its place in `conditions`.
struct ChunkPairs {
    conditions: Vec<Condition>,
    scores: Vec<OodScore>,
    pairs: Vec<(Pair, Embodiment)>,
    cond_of: HashMap<usize, usize>,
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
    check_run(config, models)?;
    let (models, classical) = eval_planners(robot, models);
    let rt = eval_runtime()?;
    let range = config.condition_range();
    let n_planners = config.planners.len() as u64;
    let mut total = (range.len() * config.pairs) as u64 * n_planners;
    progress.set_total(total);
    let mut summary = Summary {
        conditions: range.clone().collect(),
        ..Summary::default()
    };
    let cx = Context {
        robot,
        config,
        models: &models,
        classical: &classical,
        rt: &rt,
        progress: &progress,
    };
    let indices: Vec<usize> = range.collect();
    for chunk in indices.chunks(config.chunk.max(1)) {
        let drawn = draw_chunk(&cx, ood, chunk, n_planners, &mut total, &mut summary)?;
        let (classical_out, deft_out) = plan_chunk(&cx, &drawn.pairs);
        let classical_out = classical_out?;
        let deft_out = deft_out??;
        let by_pair_planner = judge_facade(&cx, &drawn.pairs, deft_out)?;
        let mut trials =
            assemble_trials(&cx, &drawn, &classical_out, &by_pair_planner, &mut summary)?;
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

/// The planners of a run as the evaluation configures them: the models' with the evaluation's
/// post-processing, and the facade without a model (`classical_service`).
pub(crate) fn eval_planners(robot: &Arc<Robot>, models: &Models) -> (Models, Planner) {
    let post = eval_post_options();
    let models = Models {
        deft: models.deft.clone().map(|p| p.with_post_options(post)),
        nocond: models.nocond.clone().map(|p| p.with_post_options(post)),
    };
    let classical = Planner::new(robot.clone(), None).with_post_options(post);
    (models, classical)
}

/// The run's options are usable: pairs in range, a planner, every DEFT planner's model loaded.
fn check_run(config: &EvalConfig, models: &Models) -> Result<(), EvalError> {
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
    Ok(())
}

/// The chunk's conditions, scores and pairs (drawn on rayon); the summary's infeasible conditions,
/// skipped pairs, pairs drawn and OOD conditions updated, the expected total less the pairs not drawn.
fn draw_chunk(
    cx: &Context<'_>,
    ood: &OodClassifier,
    chunk: &[usize],
    n_planners: u64,
    total: &mut u64,
    summary: &mut Summary,
) -> Result<ChunkPairs, EvalError> {
    let (robot, config) = (cx.robot, cx.config);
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
        *total -= missing;
        pairs.extend(d.pairs.iter().map(|p| (*p, *c.embodiment())));
    }
    cx.progress.set_total(*total);
    summary.pairs_drawn += pairs.len();
    summary.ood_conditions += scores.iter().filter(|s| s.ood).count();
    Ok(ChunkPairs {
        conditions,
        scores,
        pairs,
        cond_of,
    })
}

/// The classical planners and the oracle on the rayon pool and, concurrently, the first pass of the
/// facade trials through the engine.
#[allow(clippy::type_complexity)]
fn plan_chunk(
    cx: &Context<'_>,
    pairs: &[(Pair, Embodiment)],
) -> (
    Result<Vec<ClassicalPair>, EvalError>,
    Result<Result<Vec<DeftAnswer>, EvalError>, EvalError>,
) {
    let (robot, config, progress) = (cx.robot, cx.config, cx.progress);
    let classical_planners: Vec<EvalPlanner> = config
        .planners
        .iter()
        .copied()
        .filter(|p| !through_facade(*p))
        .collect();
    std::thread::scope(|s| {
        let first = deft_jobs(config, pairs);
        let deft = s.spawn(|| {
            run_deft(
                cx.rt,
                config,
                cx.models,
                cx.classical,
                pairs,
                first,
                progress,
            )
        });
        let classical: Result<Vec<_>, EvalError> = pairs
            .par_iter()
            .enumerate()
            .map(|(i, (pair, e))| {
                let v = Validator::new(robot);
                let (p5, p10) = problems(pair, e)?;
                let certified = (pair.task == Task::Constrained).then(|| judge::certify(&v, &p10));
                let mut out = Vec::new();
                for &p in &classical_planners {
                    let (t, time) = classical_trial(robot, &v, p, pair, &p5, config.rrt_iterations);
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
    })
}

/// The facade answers judged; then the service's fallback pass, where `deft_refine` failed, judged
/// too.
fn judge_facade(
    cx: &Context<'_>,
    pairs: &[(Pair, Embodiment)],
    deft_out: Vec<DeftAnswer>,
) -> Result<Answers, EvalError> {
    let (robot, config) = (cx.robot, cx.config);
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
    let second = service_jobs(config, pairs, &by_pair_planner);
    if !second.is_empty() {
        let answers = run_deft(
            cx.rt,
            config,
            cx.models,
            cx.classical,
            pairs,
            second,
            cx.progress,
        )?;
        by_pair_planner.extend(judge_all(answers)?);
    }
    Ok(by_pair_planner)
}

/// The chunk's trials, classical ones first, then per pair the facade ones (copies resolved); the
/// summary's surface audit, constrained and certified pairs updated. Not yet in output order.
fn assemble_trials(
    cx: &Context<'_>,
    drawn: &ChunkPairs,
    classical_out: &[ClassicalPair],
    by_pair_planner: &Answers,
    summary: &mut Summary,
) -> Result<Vec<Trial>, EvalError> {
    let (robot, config, progress) = (cx.robot, cx.config, cx.progress);
    let pairs = &drawn.pairs;
    let mut certified: Vec<Option<bool>> = vec![None; pairs.len()];
    let mut trials: Vec<Trial> = Vec::new();
    let make = |i: usize,
                planner: EvalPlanner,
                j: &Judged,
                time: f64,
                samples: usize,
                cert: Option<bool>| {
        let (pair, _) = &pairs[i];
        let ci = drawn.cond_of[&pair.condition];
        let c = &drawn.conditions[ci];
        let s = drawn.scores[ci];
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
    for (i, cert, out) in classical_out {
        certified[*i] = *cert;
        for (p, j, time) in out {
            trials.push(make(*i, *p, j, *time, 1, *cert));
            audit(summary, trials.last(), j);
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
                refine_key(by_pair_planner, i)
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
            audit(summary, trials.last(), j);
        }
    }
    summary.constrained_pairs += constrained;
    summary.certified_pairs += certified.iter().filter(|c| **c == Some(true)).count();
    Ok(trials)
}
