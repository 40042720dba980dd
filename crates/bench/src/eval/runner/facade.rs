//! The trials that run through the `planning::Planner` facade: the DEFT variants through the shared
//! engine (many requests in flight on one tokio runtime) and `classical_service`; which of them are
//! copies, the second pass of `deft_service`, the request options and the planning time a trial
//! writes.

use super::config::{EvalConfig, EvalError, Models, Progress};
use super::judge::Judged;
use crate::eval::draw::Pair;
use crate::eval::trial::{EvalPlanner, SCALED_S};
use deft_classical::ClassicalPlanner;
use deft_core::embodiment::Embodiment;
use deft_core::problem::{Problem, Task};
use deft_core::trajectory::Trajectory;
use deft_planning::postprocess::PostOptions;
use deft_planning::{PlanOptions, Planner, PlannerKind, Strategy};
use std::collections::HashMap;
use std::sync::Arc;

/// A DEFT answer before judging.
pub(crate) struct DeftAnswer {
    pub(crate) pair: usize,
    pub(crate) planner: EvalPlanner,
    pub(crate) trajectory: Option<Trajectory>,
    pub(crate) time_s: f64,
    /// Samples drawn, as the trial writes them.
    pub(crate) samples: usize,
}

/// A judged answer of the facade loop: the judgement, the planning time, the samples written.
pub(super) type Answers = HashMap<(usize, EvalPlanner), (Judged, f64, usize)>;

/// The trials of the chunk that run through the `planning::Planner` facade and the shared engine
/// (pair index, planner): the DEFT variants and `classical_service`; some are copies.
///
/// - `deft_refine` on an unconstrained pair is `deft_best_of_n`'s answer (refinement does nothing
///   there; same seed, same samples).
/// - `deft_service` is `deft_refine`'s answer wherever that one is valid at 10 s: the service falls
///   back only when no sample is valid under the request's max_duration (10 s here), so it runs in a
///   second pass, on the other pairs only ([`service_jobs`]).
pub(super) fn deft_jobs(
    config: &EvalConfig,
    pairs: &[(Pair, Embodiment)],
) -> Vec<(usize, EvalPlanner)> {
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
pub(crate) fn through_facade(p: EvalPlanner) -> bool {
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
pub(super) fn refine_key(answers: &Answers, i: usize) -> (usize, EvalPlanner) {
    if answers.contains_key(&(i, EvalPlanner::DeftRefine)) {
        (i, EvalPlanner::DeftRefine)
    } else {
        (i, EvalPlanner::DeftBestOfN)
    }
}

/// Second pass of `deft_service`: the pairs where `deft_refine` found nothing valid at 10 s.
pub(super) fn service_jobs(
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
pub(crate) fn run_deft(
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
