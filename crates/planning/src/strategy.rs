//! How a `PLANNER_AUTO` request spends its effort ([`Strategy`]) and when the cascade skips DEFT
//! ([`unreachable_in_time`]). What each planner run produced and how the answers are compared is
//! [`crate::outcome`] ([`crate::Attempt`], [`crate::outcome::pick`]).
//!
//! - [`Strategy::Cascade`] (the default): the classical planner for the task first; when its answer
//!   is valid it is returned; otherwise DEFT (one round of at most [`CASCADE_SAMPLES`] of the
//!   request's `samples`; refinement), then the better of the two answers. DEFT is skipped when no
//!   trajectory at all can pass ([`unreachable_in_time`]: the goal is farther than the velocity
//!   bounds can carry some joint within `max_duration`).
//! - [`Strategy::DeftFirst`]: DEFT best-of-N (all `samples` at once), the classical planner when no
//!   sample is valid and `fallback` is set; the better answer.
//! - [`Strategy::Best`]: DEFT (adaptive) and both classical planners at once; the best answer (the
//!   valid one with the shortest execution time, ties by joint-path length).

use deft_core::names::NameError;
use deft_core::problem::Problem;
use deft_core::validate::{Tolerances, ZERO_BOUND_SLACK};
use serde::Serialize;

/// DEFT samples drawn first by an adaptive request; the rest of `samples` only when none is valid.
pub const FIRST_ROUND: usize = 2;

/// Most DEFT samples the cascade draws after a classical failure (of the request's `samples`): one
/// round. Measured with `deft eval --conditions 100 --pairs 10 --planners classical_service,
/// deft_cascade --steps 5` (941 pairs, seed 1; README "Cascade policy"): the classical service failed
/// 21 pairs at 10 s; DEFT rescued 12, every one within its first 2 samples, and the 9 that drew all 8
/// found none valid. Drawing the other 6 cost 300–500 ms per such request (the cascade's p99) and won
/// nothing; `STRATEGY_DEFT_FIRST` and `STRATEGY_BEST` still draw all `samples`.
pub const CASCADE_SAMPLES: usize = FIRST_ROUND;

/// A joint that cannot reach its goal in time: the cascade's reason to skip DEFT.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Unreachable {
    pub joint: usize,
    /// The least time any trajectory the validator accepts needs for this joint, s.
    pub needs: f64,
    /// The problem's `max_duration` plus the duration tolerance, s.
    pub allowed: f64,
}

impl std::fmt::Display for Unreachable {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "no trajectory reaches the goal in time: joint {} needs at least {:.3} s at its velocity \
             bound, {:.3} s are allowed",
            self.joint, self.needs, self.allowed
        )
    }
}

/// Whether the goal is out of reach within `max_duration` for every trajectory the validator would
/// accept (so DEFT cannot fix the classical planner's failure, and the cascade does not run it).
///
/// The bound is exact, not a heuristic: the `velocities` check holds every segment's velocity inside
/// ξ's range widened by `velocity_fraction` of the bound (a bound of 0 by [`ZERO_BOUND_SLACK`]), the
/// endpoints may miss start and goal by `endpoint_position` each, and the duration may exceed
/// `max_duration` by `duration`. So joint j travels at least `|goal_j − start_j| − 2·endpoint_position`
/// at most at its widened bound in that direction. On the quick problems (bench-plan, seed 1) this is
/// the reason of 3 of the 4 classical failures, each of which then cost 350–510 ms of DEFT samples
/// that could not be valid (docs/measurements/bench-plan-cascade.json).
pub fn unreachable_in_time(problem: &Problem, tol: &Tolerances) -> Option<Unreachable> {
    let e = &problem.embodiment;
    let allowed = problem.max_duration + tol.duration;
    // The velocity scaling factor narrows the ranges the `velocities` check holds.
    let sv = problem.scaling.velocity;
    let widened = |b: f64| {
        if b == 0.0 {
            ZERO_BOUND_SLACK
        } else {
            b.abs() * sv * (1.0 + tol.velocity_fraction)
        }
    };
    (0..problem.start.len())
        .filter_map(|j| {
            let delta = problem.goal[j] - problem.start[j];
            let distance = delta.abs() - 2.0 * tol.endpoint_position;
            if distance <= 0.0 {
                return None;
            }
            // The bound in the direction of travel; a range that excludes that direction (checked
            // before planning) allows only the numeric slack.
            let bound = if delta > 0.0 {
                if e.qd_max[j] > 0.0 {
                    widened(e.qd_max[j])
                } else {
                    ZERO_BOUND_SLACK
                }
            } else if e.qd_min[j] < 0.0 {
                widened(e.qd_min[j])
            } else {
                ZERO_BOUND_SLACK
            };
            let needs = distance / bound;
            (needs > allowed).then_some(Unreachable {
                joint: j,
                needs,
                allowed,
            })
        })
        .max_by(|a, b| a.needs.total_cmp(&b.needs))
}

/// How a `PLANNER_AUTO` request combines DEFT and the classical planners.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Strategy {
    /// The classical planner first; DEFT only when its answer is not valid.
    #[default]
    Cascade,
    /// DEFT first; the classical planner as fallback (the service's behaviour before strategies).
    DeftFirst,
    /// Every planner; the valid answer with the shortest execution time.
    Best,
}

impl Strategy {
    /// `cascade`, `deft_first`, `best` (the serde names; the proto's and the metrics' label).
    pub fn as_str(self) -> &'static str {
        match self {
            Strategy::Cascade => "cascade",
            Strategy::DeftFirst => "deft_first",
            Strategy::Best => "best",
        }
    }

    /// Every strategy, in the proto's order.
    pub const ALL: [Strategy; 3] = [Strategy::Cascade, Strategy::DeftFirst, Strategy::Best];
}

impl std::fmt::Display for Strategy {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.as_str())
    }
}

impl std::str::FromStr for Strategy {
    type Err = NameError;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s {
            "cascade" => Ok(Strategy::Cascade),
            "deft_first" | "deft-first" => Ok(Strategy::DeftFirst),
            "best" => Ok(Strategy::Best),
            other => Err(NameError::unknown(
                "strategy",
                other,
                "cascade, deft_first or best",
            )),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use deft_core::problem::{Problem, Task};
    use deft_core::robot::Robot;
    use deft_core::{Embodiment, Joints};

    const START: Joints = deft_core::robot::READY;

    #[test]
    fn a_goal_out_of_reach_in_time_is_named_by_its_joint() {
        let r = Robot::panda().unwrap();
        let tol = Tolerances::default();
        let mut e = Embodiment::nominal(&r.limits);
        let mut goal = START;
        goal[0] += 1.0;
        goal[3] += 0.5;
        let problem =
            |e: Embodiment, d: f64| Problem::new(START, goal, e, Task::Unconstrained, d).unwrap();
        assert_eq!(unreachable_in_time(&problem(e, 5.0), &tol), None);
        // Joint 0 at 0.1 rad/s: 1 rad needs (1 − 2 mrad) / 0.101 = 9.88 s.
        e.qd_max[0] = 0.1;
        e.qd_min[0] = -0.1;
        let u = unreachable_in_time(&problem(e, 5.0), &tol).unwrap();
        assert_eq!(u.joint, 0);
        assert!((u.needs - 0.998 / 0.101).abs() < 1e-9, "{u:?}");
        assert!(u.to_string().contains("joint 0"));
        assert_eq!(unreachable_in_time(&problem(e, 10.0), &tol), None);
        // The direction of travel counts: joint 3 moves up; its lower bound does not limit it.
        let mut e = Embodiment::nominal(&r.limits);
        e.qd_min[3] = -0.01;
        assert_eq!(unreachable_in_time(&problem(e, 5.0), &tol), None);
        e.qd_max[3] = 0.05;
        assert_eq!(
            unreachable_in_time(&problem(e, 5.0), &tol).unwrap().joint,
            3
        );
        // The duration tolerance widens what is allowed.
        let loose = Tolerances {
            duration: 10.0,
            ..tol
        };
        assert_eq!(unreachable_in_time(&problem(e, 5.0), &loose), None);
    }

    #[test]
    fn names_round_trip() {
        for s in Strategy::ALL {
            assert_eq!(s.as_str().parse::<Strategy>(), Ok(s));
        }
        assert_eq!(Strategy::default(), Strategy::Cascade);
        let e = "fastest".parse::<Strategy>().unwrap_err();
        assert_eq!(
            e.to_string(),
            "unknown strategy `fastest`: expected cascade, deft_first or best"
        );
    }
}
