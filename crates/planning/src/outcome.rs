//! What a plan request produced ([`PlanOutcome`]: the answer, the planner that gave it, every
//! planner run as an [`Attempt`], where the time went as [`Timings`]) and how answers are compared
//! ([`outcome_better`], [`pick`], [`combine`]: by [`crate::select::better`]).

use crate::kind::PlannedBy;
use crate::select::better_judged;
use crate::strategy::Strategy;
use deft_core::trajectory::Trajectory;
use deft_core::validate::Report;
use serde::Serialize;
use std::time::Duration;

/// Where the time went, per request.
#[derive(Debug, Clone, Copy, Default, Serialize)]
pub struct Timings {
    /// Waiting: in the engine's queue, and for a free post-processing thread.
    pub queue: Duration,
    pub inference: Duration,
    pub postprocess: Duration,
    pub fallback: Duration,
    pub total: Duration,
    /// Mean batch size of the denoiser calls the request's samples took part in (0: no model ran).
    /// `inference × samples / mean_batch` is the request's share of the batched denoiser time.
    pub mean_batch: f64,
}

/// What a plan request produced. "No valid trajectory" is a result, not an error.
#[derive(Debug, Clone, Serialize)]
pub struct PlanOutcome {
    pub found: bool,
    /// The returned trajectory (the best valid one, or the best attempt when none is valid).
    pub trajectory: Option<Trajectory>,
    /// The validation report of `trajectory`.
    pub report: Option<Report>,
    /// The planner that answered (the fallback's when it answered).
    pub planner: PlannedBy,
    /// The strategy that ran (`None`: the request named a planner).
    pub strategy: Option<Strategy>,
    /// Every planner run, in the order they were started.
    pub attempts: Vec<Attempt>,
    pub samples_tried: usize,
    pub valid_samples: usize,
    pub seed: u64,
    pub timings: Timings,
    /// Why nothing valid was found, when the planner can say (e.g. its budget ran out).
    pub message: Option<String>,
}

/// One planner run of a request.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Attempt {
    pub planner: PlannedBy,
    /// Whether its answer passed every check.
    pub valid: bool,
    /// Why not: the first failed check's name, or the planner's message when it produced no
    /// trajectory; `None` when valid.
    pub reason: Option<String>,
    /// Execution time of its answer, s (`None`: no trajectory).
    pub duration: Option<f64>,
    /// Wall time the planner took (sampling, post-processing, validation).
    pub planning_time: Duration,
    /// DEFT samples drawn (0 for a classical planner).
    pub samples: usize,
}

impl Attempt {
    /// The attempt that produced `outcome` in `planning_time`.
    pub fn of(outcome: &PlanOutcome, planning_time: Duration) -> Self {
        let reason = if outcome.found {
            None
        } else {
            outcome
                .report
                .as_ref()
                .and_then(|r| r.failures().next().map(|c| c.name.name().to_string()))
                .or_else(|| outcome.message.clone())
                .or_else(|| Some("no trajectory".to_string()))
        };
        Attempt {
            planner: outcome.planner,
            valid: outcome.found,
            reason,
            duration: outcome.trajectory.as_ref().map(|t| t.duration()),
            planning_time,
            samples: outcome.samples_tried,
        }
    }
}

/// Whether `a`'s answer is strictly better than `b`'s by [`crate::select::better`]; an answer with
/// a trajectory beats one without.
pub fn outcome_better(a: &PlanOutcome, b: &PlanOutcome) -> bool {
    match (
        a.report.as_ref().zip(a.trajectory.as_ref()),
        b.report.as_ref().zip(b.trajectory.as_ref()),
    ) {
        (Some(x), Some(y)) => better_judged(x, y),
        (Some(_), None) => true,
        _ => false,
    }
}

/// The better of `first` and `rest` (ties keep the earlier one), with the counts of every DEFT
/// sample drawn.
pub fn pick(first: PlanOutcome, rest: Vec<PlanOutcome>) -> PlanOutcome {
    let samples_tried = first.samples_tried + rest.iter().map(|o| o.samples_tried).sum::<usize>();
    let valid_samples = std::iter::once(&first)
        .chain(&rest)
        .filter(|o| o.planner == PlannedBy::Deft)
        .map(|o| o.valid_samples)
        .sum();
    let mut best = first;
    for o in rest {
        if outcome_better(&o, &best) {
            best = o;
        }
    }
    best.samples_tried = samples_tried;
    best.valid_samples = valid_samples;
    best
}

/// The better of `first` and `rest` ([`pick`]; ties keep `first`) with every attempt, in
/// order, and the timings summed (the engine's from the DEFT answer, the classical planners' in
/// `fallback`).
pub(crate) fn combine(first: PlanOutcome, rest: Vec<PlanOutcome>) -> PlanOutcome {
    let mut attempts = first.attempts.clone();
    let mut timings = first.timings;
    for o in &rest {
        attempts.extend(o.attempts.iter().cloned());
        timings.queue += o.timings.queue;
        timings.inference += o.timings.inference;
        timings.postprocess += o.timings.postprocess;
        timings.fallback += o.timings.fallback;
        if o.timings.mean_batch > 0.0 {
            timings.mean_batch = o.timings.mean_batch;
        }
    }
    let seed = first.seed;
    let mut best = pick(first, rest);
    best.attempts = attempts;
    best.timings = timings;
    best.seed = seed;
    best
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::select::Candidate;
    use deft_classical::ClassicalPlanner;
    use deft_core::problem::{Problem, Task};
    use deft_core::robot::Robot;
    use deft_core::validate::Validator;
    use deft_core::{Embodiment, Joints};

    const START: Joints = deft_core::robot::READY;
    const GOAL: Joints = [0.6, -0.5, 0.2, -2.0, 0.1, 1.8, 0.5];
    const RRT: PlannedBy = PlannedBy::Classical(ClassicalPlanner::RrtConnect);
    const CARTESIAN: PlannedBy = PlannedBy::Classical(ClassicalPlanner::Cartesian);

    /// An answer of `planner`: the start–goal line timed with minimum jerk over `duration` s
    /// (`None`: no trajectory), validated, with `samples` samples drawn.
    fn answer(planner: PlannedBy, duration: Option<f64>, samples: usize) -> PlanOutcome {
        let r = Robot::panda().unwrap();
        let p = Problem::new(
            START,
            GOAL,
            Embodiment::nominal(&r.limits),
            Task::Unconstrained,
            5.0,
        )
        .unwrap();
        let trajectory =
            duration.map(|d| Candidate::min_jerk(d).time(&r, &p, &[START, GOAL]).unwrap());
        let report = trajectory
            .as_ref()
            .map(|t| Validator::new(&r).validate(&p, t));
        PlanOutcome {
            found: report.as_ref().is_some_and(|r| r.valid),
            trajectory,
            report,
            planner,
            strategy: None,
            attempts: Vec::new(),
            samples_tried: samples,
            valid_samples: samples.min(1),
            seed: 0,
            timings: Timings::default(),
            message: duration.is_none().then(|| "budget".to_string()),
        }
    }

    #[test]
    fn the_shortest_valid_answer_wins_and_counts_add_up() {
        let slow = answer(RRT, Some(4.0), 0);
        let fast = answer(PlannedBy::Deft, Some(3.0), 2);
        let too_long = answer(CARTESIAN, Some(6.0), 0);
        let none = answer(CARTESIAN, None, 0);
        assert!(fast.found && slow.found && !too_long.found);
        assert!(outcome_better(&fast, &slow) && !outcome_better(&slow, &fast));
        // Valid beats invalid whatever the duration; any trajectory beats none.
        assert!(outcome_better(&slow, &too_long) && !outcome_better(&too_long, &slow));
        assert!(outcome_better(&too_long, &none) && !outcome_better(&none, &too_long));
        let best = pick(slow.clone(), vec![none.clone(), fast, too_long]);
        assert_eq!(
            (best.planner, best.samples_tried, best.valid_samples),
            (PlannedBy::Deft, 2, 1)
        );
        // Ties keep the first.
        let twin = answer(PlannedBy::Deft, Some(4.0), 0);
        assert_eq!(pick(slow, vec![twin]).planner, RRT);
        // Why an attempt failed: its first failed check, or its message.
        let a = Attempt::of(&answer(CARTESIAN, Some(6.0), 0), Duration::ZERO);
        assert_eq!(a.reason.as_deref(), Some("duration"));
        let a = Attempt::of(&none, Duration::ZERO);
        assert_eq!((a.reason.as_deref(), a.duration), (Some("budget"), None));
    }
}
