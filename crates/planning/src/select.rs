//! Timing a geometric path several ways and keeping the best: THE selection policy of every planner
//! in the crate (the DEFT samples and the classical fallback of [`super::Planner`], the evaluation's
//! baseline, straight line and oracle, the classical baseline's timing).
//!
//! A [`Candidate`] is one way of timing a path: time-optimal retiming through [`postprocess`], or
//! minimum jerk over a given duration ([`WAYPOINTS`] samples, corner blends up to [`MAX_BLEND`] by
//! default). Two rules pick among the timings:
//!
//! - [`select_best`]: every candidate is timed and validated, the best one by [`better`] is kept —
//!   valid first, then fewer failed checks, then shorter duration, then shorter joint path; ties keep
//!   the earlier candidate. The DEFT
//!   samples go through the same ordering with [`Best`].
//! - [`first_or_slower`]: the evaluation's fixed-horizon rule — the first timing, unless it fails only
//!   checks that a slower timing of the same path can fix ([`fixable_by_slower_timing`]); then the
//!   slower one.

use super::postprocess::{PostOptions, postprocess};
use deft_classical::path_length;
use deft_core::problem::Problem;
use deft_core::robot::{CollisionWorld, Joints};
use deft_core::trajectory::Trajectory;
use deft_core::trajectory::timing::{self, TimingError};
use deft_core::validate::{CheckKind, Report, Validator};
use std::time::{Duration, Instant};

/// Waypoints of a timed trajectory (the classical planners' timings and the baseline of EVALUATION.md
/// §6).
pub const WAYPOINTS: usize = 64;

/// Largest corner blend of a minimum-jerk timing, rad.
pub const MAX_BLEND: f64 = 0.2;

/// One way of timing a path.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Candidate {
    /// [`postprocess`]: clamped into ξ, exact endpoints, one-sided joints monotone, shortcut or
    /// refinement, then jerk-limited time-optimal retiming within the problem's `max_duration` (with
    /// the options' waypoint count).
    TimeOptimal(PostOptions),
    /// Minimum jerk over `duration` s, rest to rest, along the blended path through the waypoints
    /// (corner blends up to `max_blend` rad), `waypoints` samples (the paper's baseline timing: its
    /// acceleration jumps where a blend starts or ends, which the validator's `jerks` check judges at
    /// 1 kHz; [`timing::min_jerk_path_limited`] is the jerk-limited variant); one-sided joints made
    /// monotone first.
    MinJerk {
        duration: f64,
        waypoints: usize,
        max_blend: f64,
    },
    /// [`Candidate::MinJerk`], except that a path of two waypoints is the analytic quintic segment
    /// between them (the straight line's timing in the evaluation).
    MinJerkQuintic {
        duration: f64,
        waypoints: usize,
        max_blend: f64,
    },
}

impl Candidate {
    /// Minimum jerk over `duration` s with [`WAYPOINTS`] samples and blends up to [`MAX_BLEND`].
    pub const fn min_jerk(duration: f64) -> Self {
        Candidate::MinJerk {
            duration,
            waypoints: WAYPOINTS,
            max_blend: MAX_BLEND,
        }
    }

    /// [`Candidate::MinJerkQuintic`] over `duration` s with [`WAYPOINTS`] samples and blends up to
    /// [`MAX_BLEND`].
    pub const fn min_jerk_quintic(duration: f64) -> Self {
        Candidate::MinJerkQuintic {
            duration,
            waypoints: WAYPOINTS,
            max_blend: MAX_BLEND,
        }
    }

    /// Time `path` for `problem` this way (not validated).
    pub fn time<'r>(
        &self,
        world: impl Into<CollisionWorld<'r>>,
        problem: &Problem,
        path: &[Joints],
    ) -> Result<Trajectory, TimingError> {
        match *self {
            Candidate::TimeOptimal(opts) => postprocess(world, problem, path, &opts),
            Candidate::MinJerk {
                duration,
                waypoints,
                max_blend,
            } => {
                let path = one_sided(problem, path);
                timing::min_jerk_path_with(&path, duration, waypoints, max_blend)
            }
            Candidate::MinJerkQuintic {
                duration,
                waypoints,
                max_blend,
            } => match path {
                [a, b] => timing::min_jerk_rest_to_rest(a, b, duration, waypoints),
                _ => {
                    let path = one_sided(problem, path);
                    timing::min_jerk_path_with(&path, duration, waypoints, max_blend)
                }
            },
        }
    }
}

/// `path` with the joints of a one-sided velocity range made monotone ([`timing::project_one_sided`]):
/// a minimum-jerk timing of a monotone path is monotone (the blends stay in each corner's convex hull,
/// the profile never goes back), so no timing drives such a joint the forbidden way.
fn one_sided(problem: &Problem, path: &[Joints]) -> Vec<Joints> {
    let mut p = path.to_vec();
    timing::project_one_sided(&mut p, &problem.embodiment);
    p
}

/// A validated trajectory: the timing (or the sample) and its report.
#[derive(Debug, Clone, PartialEq)]
pub struct Selected {
    pub trajectory: Trajectory,
    pub report: Report,
    /// Position of its candidate (or sample) in the order offered.
    pub index: usize,
}

/// Whether `a` is strictly better than `b`: valid first; then fewer failed checks; then shorter
/// duration (execution time); then shorter joint-space path. THE rule of every selection in the
/// crate (samples, timings, the strategies' attempts of [`super::Planner`], the evaluation's oracle).
pub fn better(a: &Selected, b: &Selected) -> bool {
    better_judged((&a.report, &a.trajectory), (&b.report, &b.trajectory))
}

/// [`better`] on a (report, trajectory) pair each: whether `a` is strictly better than `b`.
pub fn better_judged(a: (&Report, &Trajectory), b: (&Report, &Trajectory)) -> bool {
    let key = |(report, trajectory): (&Report, &Trajectory)| {
        (
            report.valid,
            std::cmp::Reverse(report.failures().count()),
            std::cmp::Reverse(ordered(trajectory.duration())),
            std::cmp::Reverse(ordered(path_length(&trajectory.positions))),
        )
    };
    key(a) > key(b)
}

fn ordered(x: f64) -> u64 {
    // Durations are positive and finite: their bit patterns order like the values.
    x.max(0.0).to_bits()
}

/// The best of the validated trajectories offered so far (by [`better`]; ties keep the earlier one)
/// and how many of them were valid.
#[derive(Debug, Clone, Default)]
pub struct Best {
    best: Option<Selected>,
    valid: usize,
}

impl Best {
    /// Offer one validated trajectory.
    pub fn offer(&mut self, s: Selected) {
        self.valid += s.report.valid as usize;
        if self.best.as_ref().is_none_or(|b| better(&s, b)) {
            self.best = Some(s);
        }
    }

    /// Valid trajectories offered.
    pub fn valid(&self) -> usize {
        self.valid
    }

    /// The best one (`None`: nothing was offered).
    pub fn into_best(self) -> Option<Selected> {
        self.best
    }
}

/// Time `path` with every candidate, in order, validate each timing and keep the best by [`better`]
/// (ties keep the earlier candidate). Candidates that cannot time the path are skipped; `None` when
/// none can.
pub fn select_best(
    validator: &Validator,
    problem: &Problem,
    path: &[Joints],
    candidates: &[Candidate],
) -> Option<Selected> {
    let mut best = Best::default();
    for (index, c) in candidates.iter().enumerate() {
        if let Ok(trajectory) = c.time(validator.world(), problem, path) {
            // A valid best with a strictly shorter duration outranks this timing whatever its report
            // says ([`better`]: validity, failures, then duration), so its validation is skipped: the
            // same answer, one sweep fewer (the time-optimal timing is usually valid and shorter than
            // minimum jerk over `max_duration`).
            if best
                .best
                .as_ref()
                .is_some_and(|b| b.report.valid && b.trajectory.duration() < trajectory.duration())
            {
                continue;
            }
            let report = validator.validate(problem, &trajectory);
            best.offer(Selected {
                trajectory,
                report,
                index,
            });
        }
    }
    best.into_best()
}

/// The checks a slower timing of the same path can fix (velocities, velocity consistency,
/// accelerations, the controller's accelerations and jerks, end velocity): whether every failed check of `report` is one of them.
pub fn fixable_by_slower_timing(report: &Report) -> bool {
    report.failures().all(|c| {
        matches!(
            c.name,
            CheckKind::Velocities
                | CheckKind::VelocityConsistency
                | CheckKind::Accelerations
                | CheckKind::InterpolatedAccelerations
                | CheckKind::Jerks
                | CheckKind::EndVelocity
        )
    })
}

/// What [`first_or_slower`] chose.
#[derive(Debug, Clone, PartialEq)]
pub struct Retimed {
    pub trajectory: Trajectory,
    /// 0: the first timing, 1: the slower one.
    pub index: usize,
    /// Time spent timing the path (the validation not included).
    pub timing: Duration,
}

/// The first timing of `path`, validated; when it fails only checks that a slower timing can fix
/// ([`fixable_by_slower_timing`]), the `slower` timing instead — not validated: minimum jerk visits the
/// same path points at any duration, so stretching changes no geometric check. The first timing stays
/// when the slower one cannot be made; `None` when the first cannot.
pub fn first_or_slower(
    validator: &Validator,
    problem: &Problem,
    path: &[Joints],
    first: &Candidate,
    slower: &Candidate,
) -> Option<Retimed> {
    let world = validator.world();
    let t0 = Instant::now();
    let trajectory = first.time(world, problem, path).ok()?;
    let mut spent = t0.elapsed();
    let report = validator.validate(problem, &trajectory);
    if report.valid || !fixable_by_slower_timing(&report) {
        return Some(Retimed {
            trajectory,
            index: 0,
            timing: spent,
        });
    }
    let t1 = Instant::now();
    let slow = slower.time(world, problem, path).ok();
    spent += t1.elapsed();
    Some(match slow {
        Some(trajectory) => Retimed {
            trajectory,
            index: 1,
            timing: spent,
        },
        None => Retimed {
            trajectory,
            index: 0,
            timing: spent,
        },
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use deft_core::embodiment::Embodiment;
    use deft_core::problem::Task;
    use deft_core::robot::Robot;

    const START: Joints = deft_core::robot::READY;
    const GOAL: Joints = [0.6, -0.5, 0.2, -2.0, 0.1, 1.8, 0.5];

    fn problem(robot: &Robot, max_duration: f64) -> Problem {
        let e = Embodiment::nominal(&robot.limits);
        Problem::new(START, GOAL, e, Task::Unconstrained, max_duration).unwrap()
    }

    #[test]
    fn minimum_jerk_timings_move_one_sided_joints_one_way() {
        let robot = Robot::panda().unwrap();
        let mut e = Embodiment::nominal(&robot.limits);
        e.qd_min[0] = 0.0; // joint 1 only up (START → GOAL: +0.6)
        e.qd_max[2] = 0.0; // joint 3 only down (START = GOAL − 0.2 would be refused: hold it)
        let mut goal = GOAL;
        goal[2] = START[2];
        let p = Problem::new(START, goal, e, Task::Unconstrained, 6.0).unwrap();
        // A path that dips back on joint 1 and wanders up on joint 3.
        let mut mid = deft_core::robot::lerp(&START, &goal, 0.5);
        mid[0] = -0.2;
        mid[2] = 0.3;
        let path = [START, mid, goal];
        for c in [Candidate::min_jerk(6.0), Candidate::min_jerk_quintic(6.0)] {
            let t = c.time(&robot, &p, &path).unwrap();
            let v = t.fd_velocities();
            assert!(v.iter().all(|v| v[0] >= 0.0), "{c:?}: joint 1 went down");
            assert!(v.iter().all(|v| v[2] <= 0.0), "{c:?}: joint 3 went up");
            assert_eq!(t.positions[t.len() - 1], goal);
        }
    }

    fn judged(v: &Validator, p: &Problem, duration: f64, index: usize) -> Selected {
        let trajectory = Candidate::min_jerk(duration)
            .time(v.robot(), p, &[START, GOAL])
            .unwrap();
        let report = v.validate(p, &trajectory);
        Selected {
            trajectory,
            report,
            index,
        }
    }

    /// The same selection with the first `n` checks of its report marked failed.
    fn failing(s: &Selected, n: usize) -> Selected {
        let mut s = s.clone();
        s.report.valid = n == 0;
        for c in s.report.checks.iter_mut().take(n) {
            c.passed = false;
        }
        s
    }

    #[test]
    fn valid_first_then_fewer_failed_checks_then_shorter() {
        let r = Robot::panda().unwrap();
        let v = Validator::new(&r);
        let p = problem(&r, 10.0);
        let slow = judged(&v, &p, 8.0, 0);
        let fast = judged(&v, &p, 3.0, 1);
        assert!(slow.report.valid && fast.report.valid);
        // Both valid: the shorter one; equal: neither is better (ties keep the earlier).
        assert!(better(&fast, &slow) && !better(&slow, &fast));
        assert!(!better(&slow, &slow.clone()));
        // A valid slow trajectory beats an invalid fast one.
        let fast_bad = failing(&fast, 1);
        assert!(better(&slow, &fast_bad) && !better(&fast_bad, &slow));
        // Among invalid ones, fewer failed checks first, whatever the duration.
        let slow_one = failing(&slow, 1);
        let fast_two = failing(&fast, 2);
        assert!(better(&slow_one, &fast_two) && !better(&fast_two, &slow_one));
        assert!(better(&fast_bad, &slow_one));
        // Best keeps the first of equals and counts the valid ones.
        let mut best = Best::default();
        for s in [fast_two.clone(), slow.clone(), fast_bad, fast.clone(), fast] {
            best.offer(s);
        }
        assert_eq!(best.valid(), 3);
        let kept = best.into_best().unwrap();
        assert_eq!(kept.index, 1);
        assert_eq!(kept.trajectory.duration(), 3.0);
    }

    #[test]
    fn equal_durations_prefer_the_shorter_joint_path() {
        let r = Robot::panda().unwrap();
        let v = Validator::new(&r);
        let p = problem(&r, 10.0);
        let direct = judged(&v, &p, 4.0, 0);
        // The same duration through a detour in joint 0.
        let mut detour = START;
        detour[0] += 0.3;
        let trajectory = Candidate::min_jerk(4.0)
            .time(v.robot(), &p, &[START, detour, GOAL])
            .unwrap();
        let report = v.validate(&p, &trajectory);
        assert!(report.valid, "{}", report.summary());
        let detour = Selected {
            trajectory,
            report,
            index: 1,
        };
        assert_eq!(direct.trajectory.duration(), detour.trajectory.duration());
        assert!(better(&direct, &detour) && !better(&detour, &direct));
        // Duration still comes first: a faster detour beats a slower direct path.
        let slow_direct = judged(&v, &p, 6.0, 2);
        assert!(better(&detour, &slow_direct));
    }

    #[test]
    fn a_path_whose_only_valid_timing_is_the_second_candidate_picks_it() {
        let r = Robot::panda().unwrap();
        let v = Validator::new(&r);
        let p = problem(&r, 5.0);
        let path = [START, GOAL];
        // 0.2 s is far too fast (and shorter), 6 s is over max_duration: only 3 s is valid.
        let kinds = [
            Candidate::min_jerk(0.2),
            Candidate::min_jerk(3.0),
            Candidate::min_jerk(6.0),
        ];
        let s = select_best(&v, &p, &path, &kinds).unwrap();
        assert_eq!(s.index, 1);
        assert!(s.report.valid, "{}", s.report.summary());
        assert_eq!(s.trajectory.duration(), 3.0);
        // A candidate that cannot time the path is skipped; none at all gives None.
        let s = select_best(&v, &p, &path, &[Candidate::min_jerk(-1.0), kinds[1]]).unwrap();
        assert_eq!(s.index, 1);
        assert!(select_best(&v, &p, &path, &[Candidate::min_jerk(-1.0)]).is_none());
        // Time-optimal retiming of the same path is valid and shorter than 3 s: it wins.
        let kinds = [
            Candidate::min_jerk(3.0),
            Candidate::TimeOptimal(PostOptions::default()),
        ];
        let s = select_best(&v, &p, &path, &kinds).unwrap();
        assert_eq!(s.index, 1);
        assert!(s.report.valid && s.trajectory.duration() < 3.0);
    }

    #[test]
    fn skipping_outranked_validations_picks_what_validating_all_would() {
        let r = Robot::panda().unwrap();
        let v = Validator::new(&r);
        let p = problem(&r, 5.0);
        let mid = deft_core::robot::lerp(&START, &GOAL, 0.5);
        let detour = std::array::from_fn(|j| mid[j] + if j == 1 { -0.3 } else { 0.0 });
        // Every candidate validated, the best kept as `Best` keeps it: the rule without the skip.
        let all = |path: &[Joints], cs: &[Candidate]| {
            let mut best = Best::default();
            for (index, c) in cs.iter().enumerate() {
                if let Ok(trajectory) = c.time(v.world(), &p, path) {
                    let report = v.validate(&p, &trajectory);
                    best.offer(Selected {
                        trajectory,
                        report,
                        index,
                    });
                }
            }
            best.into_best()
        };
        let optimal = Candidate::TimeOptimal(PostOptions::default());
        let lists = [
            vec![optimal, Candidate::min_jerk(5.0)],
            vec![Candidate::min_jerk(5.0), optimal],
            vec![Candidate::min_jerk(3.0), Candidate::min_jerk(4.0), optimal],
            vec![
                Candidate::min_jerk(0.2),
                Candidate::min_jerk(3.0),
                Candidate::min_jerk(6.0),
            ],
            vec![Candidate::min_jerk(3.0), Candidate::min_jerk(3.0)],
        ];
        for path in [&[START, GOAL][..], &[START, detour, GOAL][..]] {
            for cs in &lists {
                let (a, b) = (select_best(&v, &p, path, cs), all(path, cs));
                assert_eq!(a.as_ref().map(|s| s.index), b.as_ref().map(|s| s.index));
                assert_eq!(a, b);
            }
        }
    }

    #[test]
    fn a_quintic_candidate_times_two_waypoints_as_one_segment() {
        let r = Robot::panda().unwrap();
        let p = problem(&r, 5.0);
        let q = Candidate::min_jerk_quintic(3.0).time(&r, &p, &[START, GOAL]);
        let exact = timing::min_jerk_rest_to_rest(&START, &GOAL, 3.0, WAYPOINTS);
        assert_eq!(q, exact);
        let mid = deft_core::robot::lerp(&START, &GOAL, 0.5);
        let three = [START, mid, GOAL];
        assert_eq!(
            Candidate::min_jerk_quintic(3.0).time(&r, &p, &three),
            Candidate::min_jerk(3.0).time(&r, &p, &three)
        );
    }

    #[test]
    fn the_slower_timing_replaces_one_that_fails_only_timing_checks() {
        let r = Robot::panda().unwrap();
        let v = Validator::new(&r);
        let p = problem(&r, 5.0);
        let path = [START, GOAL];
        let pick = |first: f64, slower: f64| {
            first_or_slower(
                &v,
                &p,
                &path,
                &Candidate::min_jerk(first),
                &Candidate::min_jerk(slower),
            )
            .unwrap()
        };
        // Valid: kept.
        assert_eq!(pick(3.0, 4.0).index, 0);
        // Too fast (velocities, accelerations): the slower one, whether or not it is valid.
        let fast = Candidate::min_jerk(0.2).time(&r, &p, &path).unwrap();
        let report = v.validate(&p, &fast);
        assert!(!report.valid && fixable_by_slower_timing(&report));
        let s = pick(0.2, 8.0);
        assert_eq!((s.index, s.trajectory.duration()), (1, 8.0));
        // Over max_duration: no slower timing fixes that.
        assert_eq!(pick(6.0, 8.0).index, 0);
        // The slower timing cannot be made: the first stays; the first cannot: nothing.
        assert_eq!(pick(0.2, -1.0).index, 0);
        assert!(
            first_or_slower(
                &v,
                &p,
                &path,
                &Candidate::min_jerk(-1.0),
                &Candidate::min_jerk(3.0)
            )
            .is_none()
        );
    }
}
