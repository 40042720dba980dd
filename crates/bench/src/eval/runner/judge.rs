//! Judging one trajectory in both duration regimes, the classical planners' trials (their timing rule:
//! the module documentation of [`super`]) and the oracle that certifies constrained pairs.

use super::config::EvalError;
use crate::eval::draw::{self, Pair};
use crate::eval::surface_audit::SURFACE_AUDIT_BELOW;
use crate::eval::trial::{EvalPlanner, FIXED_S, NO_TRAJECTORY, SCALED_S};
use crate::sampling::derive_seed;
use deft_classical::cartesian::{self, CartesianConfig};
use deft_classical::{IkConfig, RrtConfig};
use deft_core::embodiment::Embodiment;
use deft_core::problem::{Problem, Task};
use deft_core::robot::{Robot, SurfaceAudit, SurfacePoints};
use deft_core::trajectory::Trajectory;
use deft_core::validate::Validator;
use deft_planning::BaselineConfig;
use deft_planning::postprocess::PostOptions;
use deft_planning::select::{self, Candidate};
use std::time::Instant;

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
pub(crate) fn problems(pair: &Pair, e: &Embodiment) -> Result<(Problem, Problem), EvalError> {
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
pub(crate) fn classical_trial(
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
