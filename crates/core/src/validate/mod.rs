//! THE validator: every check of `EVALUATION.md` §2, with the tolerances as parameters. The planners,
//! the data generator's filter, the service and the evaluation all call [`Validator::validate`] (or its
//! early-exit form [`Validator::is_valid`]), so that "valid" means one thing everywhere.
//!
//! | check | rule (default tolerance) |
//! |---|---|
//! | `endpoints` | `max_j |q_0 − q_s|, |q_last − q_g| ≤ 1e-3` rad |
//! | `end_velocity` | `|qd|` at the first and last waypoint ≤ 0.05 rad/s (the provided velocities; without them, the one-sided second-order difference of the positions, exact for a start at constant acceleration) |
//! | `positions` | every waypoint inside ξ's position range ± 1e-6 rad |
//! | `velocities` | segment velocities `(q_{k+1} − q_k)/(t_{k+1} − t_k)` and provided velocities inside ξ's velocity range widened by 1 % of each bound's magnitude; a bound of 0 (one-sided range) is widened by [`ZERO_BOUND_SLACK`] = 1e-6 rad/s only, numeric noise (a deviation from `EVALUATION.md` §2's 1 % of the nominal limit: a joint that may turn one way only is never driven the other way) |
//! | `velocity_consistency` | (only with provided velocities) at interior waypoints `|qd_k − c_k| ≤ 0.1 rad/s + 10 %·|c_k|`, `c_k` the central difference of the positions (exact for quadratics on uneven grids) |
//! | `accelerations` | finite-difference accelerations at interior waypoints (change of segment velocity over the distance between segment midpoints) within the nominal limits + 1 % |
//! | `self_collision` | smallest signed distance of the checked sphere pairs ≥ 0 at every waypoint and at interpolated configurations at most 0.05 rad apart (max-norm) |
//! | `self_surface` | (only when the robot has surface points: the Panda's `panda-surface-v2`, `models/panda.surface-points.json`) smallest lower bound of the real surfaces' distance of the checked pairs, `d(P_a, P_b) − h_a − h_b` (stored points `P`, covering radii `h` ≈ 2.2–2.5 mm) ≥ 0, at the same configurations; exact at or below 0, within 5.3 % above, computed below [`SURFACE_REPORTED_BELOW`] = 0.01 m (a trajectory whose pairs stay further apart reports 0.01, unlocated) |
//! | `floor` | lowest real surface of the floor-checked links (link 2 onward, hand and fingers): `min z(p) − h` over the surface points less the robot padding (the covering spheres `panda-covering-v2` prune; the spheres alone for a robot without points) ≥ z = 0, at the same configurations |
//! | `scene_collision` | (only when the world has a scene or attached objects; absent from the report otherwise) smallest real-surface distance of the robot's links to the scene's objects, `min sdf(p) − h` over the surface points less the robot padding and the scene padding (exact to within the covering radius `h` below `robot::REAL_SURFACE_BELOW` = 2 cm, a lower bound above; the covering spheres, every link that has them, prune; the fixed base's distances computed once per scene), and of the attached objects' sphere covers to the scene's objects, and of the attached objects to the arm links, ≥ 0, at the same configurations; where: waypoint or segment + fraction, `link`, `object` id, `attached` id |
//! | `duration` | time of the last waypoint ≤ max_duration (+ 0 s) |
//! | `plane` | (constrained) `|z_tcp − z_tcp(q_s)| ≤ 0.01` m at every waypoint |
//! | `line` | (constrained) xy distance of the TCP from the segment TCP(q_s)–TCP(q_g) ≤ 0.02 m at every waypoint |
//! | `orientation` | (constrained) `‖R_tcp − R_tcp(q_s)‖_F ≤ 0.1` at every waypoint |
//!
//! Each [`Check`] reports `worst` (the value closest to, or furthest past, its limit), `limit` (the
//! bound it is compared with, tolerance included), the comparison, and where: the waypoint, the segment
//! (and fraction along it for interpolated configurations), the joint, the link pair or link. The
//! report names the environment model and the robot padding its floor check used.
//!
//! Cost: one FK per checked configuration, shared by the collision, floor and constrained checks;
//! link poses and sphere centres computed lazily; bounding spheres prune pairs against the smallest
//! distance found so far over the whole trajectory; no allocation per configuration.
//!
//! The parts: [`Tolerances`] (`tolerances.rs`), the [`Report`] and its [`Check`]s (`report.rs`), the
//! array checks, one function each (`checks.rs`), and the configuration sweep through a
//! [`CollisionWorld`] (`sweep.rs`); [`Validator`] runs them in report order.

mod budget;
mod checks;
mod report;
mod sweep;
#[cfg(test)]
pub(crate) mod tests;
mod tolerances;

pub use budget::{
    CHECK_EVERY, CancelOnDrop, MAX_CONFIGURATIONS, MAX_CONTROL_SAMPLES, Stop, StopReason,
    ValidateError, WORK_BUDGET,
};
pub use report::{Check, CheckKind, Comparison, Location, Report, Source};
pub use sweep::SURFACE_REPORTED_BELOW;
pub use tolerances::{
    MAX_INTERPOLATION_RESOLUTION, MIN_INTERPOLATION_RESOLUTION, RANGES as TOLERANCE_RANGES,
    ToleranceError, Tolerances, ZERO_BOUND_SLACK,
};

use crate::problem::Problem;
use crate::robot::{CollisionWorld, DOF, Robot};
use crate::trajectory::Trajectory;
use checks::Input;

/// The validator: a robot (its [`CollisionWorld`]) and the tolerances.
///
/// # Examples
///
/// ```
/// use deft_core::robot::Robot;
/// use deft_core::trajectory::timing::min_jerk_rest_to_rest;
/// use deft_core::validate::{CheckKind, Validator};
/// use deft_core::{Problem, Task};
///
/// let robot = Robot::panda().unwrap();
/// let validator = Validator::new(&robot);
/// let start = deft_core::robot::READY;
/// let mut goal = start;
/// goal[0] += 0.5;
/// let problem = Problem::nominal(&robot, start, goal, Task::Unconstrained, 5.0).unwrap();
/// let trajectory = min_jerk_rest_to_rest(&start, &goal, 3.0, 64).unwrap();
///
/// let report = validator.validate(&problem, &trajectory);
/// assert!(report.valid, "{}", report.summary());
/// assert!(validator.is_valid(&problem, &trajectory));
///
/// // Too slow for a 2 s limit: only the duration check fails, and the fast form agrees.
/// let hurried = Problem { max_duration: 2.0, ..problem };
/// let report = validator.validate(&hurried, &trajectory);
/// assert_eq!(report.failures().map(|c| c.name).collect::<Vec<_>>(), [CheckKind::Duration]);
/// assert_eq!(report.check(CheckKind::Duration).unwrap().worst, 3.0);
/// assert_eq!(validator.first_failure(&hurried, &trajectory).unwrap().name, CheckKind::Duration);
/// ```
#[derive(Debug, Clone)]
pub struct Validator<'r> {
    world: CollisionWorld<'r>,
    tol: Tolerances,
    /// Most interpolation steps a segment can need inside the nominal ranges; a segment jumping
    /// further (its waypoints are outside the ranges, which the positions check reports) is checked
    /// at this many configurations, so that absurd input cannot stall the validator.
    max_steps: usize,
}

/// The array checks in report order; `None`: the check does not apply.
const ARRAY_CHECKS: [(CheckKind, checks::ArrayCheck); 9] = [
    (CheckKind::Endpoints, |i| Some(checks::endpoints(i))),
    (CheckKind::EndVelocity, |i| Some(checks::end_velocity(i))),
    (CheckKind::Positions, |i| Some(checks::positions(i))),
    (CheckKind::Velocities, |i| Some(checks::velocities(i))),
    (CheckKind::VelocityConsistency, checks::velocity_consistency),
    (CheckKind::Accelerations, |i| Some(checks::accelerations(i))),
    (CheckKind::InterpolatedAccelerations, |i| {
        Some(i.controller().0)
    }),
    (CheckKind::Jerks, |i| Some(i.controller().1)),
    (CheckKind::Duration, |i| Some(checks::duration(i))),
];

impl<'r> Validator<'r> {
    /// With the default tolerances (`EVALUATION.md` §2).
    pub fn new(robot: &'r Robot) -> Self {
        let mut v = Validator {
            world: CollisionWorld::new(robot),
            tol: Tolerances::default(),
            max_steps: 1,
        };
        v.max_steps = v.steps_cap();
        v
    }

    fn steps_cap(&self) -> usize {
        let l = &self.robot().limits;
        let span = (0..DOF)
            .map(|j| l.q_max[j] - l.q_min[j])
            .fold(0.0, f64::max);
        ((span / self.tol.interpolation_resolution).ceil() as usize).max(1)
    }

    /// With the given tolerances, checked.
    pub fn with_tolerances(robot: &'r Robot, tol: Tolerances) -> Result<Self, ToleranceError> {
        Validator::with_world(CollisionWorld::new(robot), tol)
    }

    /// Checking configurations against `world`, with the given tolerances, checked.
    pub fn with_world(world: CollisionWorld<'r>, tol: Tolerances) -> Result<Self, ToleranceError> {
        tol.check()?;
        let mut v = Validator {
            world,
            tol,
            max_steps: 1,
        };
        v.max_steps = v.steps_cap();
        Ok(v)
    }

    pub fn tolerances(&self) -> &Tolerances {
        &self.tol
    }

    pub fn robot(&self) -> &'r Robot {
        self.world.robot()
    }

    /// What the configurations are checked against.
    pub fn world(&self) -> &CollisionWorld<'r> {
        &self.world
    }

    /// Run every check and report each one.
    pub fn validate(&self, problem: &Problem, traj: &Trajectory) -> Report {
        self.run(problem, traj, false, None).0
    }

    /// How many configurations [`Validator::validate`] checks for `traj`: every waypoint and the
    /// interpolated configurations between them. Cheap (no FK): count before validating input that
    /// comes from outside.
    pub fn configurations(&self, traj: &Trajectory) -> usize {
        sweep::count(traj, &self.tol, self.max_steps)
    }

    /// The configurations [`Validator::validate`] checks for `traj` (collision and floor checks at each
    /// of them), in order: for measurements that must look where the validator looked (the real-surface
    /// audit, `deft eval --surface-audit`).
    pub fn swept_configurations(&self, traj: &Trajectory) -> Vec<crate::robot::Joints> {
        sweep::configurations(traj, &self.tol, self.max_steps)
            .map(|(q, _)| q)
            .collect()
    }

    /// [`Validator::validate`] with its work bounded: refused before any check when it would sweep
    /// more than `max_configurations` configurations, stopped inside the sweep when `stop` says so
    /// (its deadline passed, or it was cancelled: the caller left).
    ///
    /// ```
    /// use deft_core::robot::Robot;
    /// use deft_core::trajectory::timing::min_jerk_rest_to_rest;
    /// use deft_core::validate::{Stop, StopReason, ValidateError, Validator};
    /// use deft_core::{Problem, Task};
    ///
    /// let robot = Robot::panda().unwrap();
    /// let v = Validator::new(&robot);
    /// let start = [0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785];
    /// let mut goal = start;
    /// goal[0] += 0.5;
    /// let problem = Problem::nominal(&robot, start, goal, Task::Unconstrained, 5.0).unwrap();
    /// let t = min_jerk_rest_to_rest(&start, &goal, 3.0, 64).unwrap();
    /// let n = v.configurations(&t);
    /// assert_eq!(n, 64); // 63 segments of one step (each under 0.05 rad) and the last waypoint
    /// assert!(v.validate_within(&problem, &t, n, &Stop::new(None)).unwrap().valid);
    /// assert_eq!(
    ///     v.validate_within(&problem, &t, 10, &Stop::new(None)),
    ///     Err(ValidateError::TooManyConfigurations { count: 64, max: 10 })
    /// );
    /// let stop = Stop::new(None);
    /// stop.cancel();
    /// assert!(matches!(
    ///     v.validate_within(&problem, &t, n, &stop),
    ///     Err(ValidateError::Stopped { reason: StopReason::Cancelled, .. })
    /// ));
    /// ```
    pub fn validate_within(
        &self,
        problem: &Problem,
        traj: &Trajectory,
        max_configurations: usize,
        stop: &Stop,
    ) -> Result<Report, ValidateError> {
        let count = self.configurations(traj);
        if count > max_configurations {
            return Err(ValidateError::TooManyConfigurations {
                count,
                max: max_configurations,
            });
        }
        let duration = traj.duration();
        let period = crate::trajectory::interp::CONTROL_PERIOD;
        let samples = (duration / period).ceil();
        if samples.is_nan() || samples > MAX_CONTROL_SAMPLES as f64 {
            return Err(ValidateError::TooLong {
                duration_s: duration,
                samples: if samples.is_finite() {
                    samples as usize
                } else {
                    usize::MAX
                },
                max: MAX_CONTROL_SAMPLES,
                max_s: MAX_CONTROL_SAMPLES as f64 * period,
            });
        }
        match self.run(problem, traj, false, Some(stop)) {
            (report, None) => Ok(report),
            (report, Some(StopReason::Budget)) => Err(ValidateError::OverBudget {
                budget_s: stop.budget().unwrap_or_default().as_secs_f64(),
                checked: report.configurations_checked,
                count,
            }),
            (report, Some(reason)) => Err(ValidateError::Stopped {
                reason,
                checked: report.configurations_checked,
                count,
            }),
        }
    }

    /// Whether the trajectory passes every check, stopping at the first failure (the cheap checks
    /// first, then the configurations, each stopping at its first overlap): for filters.
    pub fn is_valid(&self, problem: &Problem, traj: &Trajectory) -> bool {
        self.run(problem, traj, true, None).0.valid
    }

    /// The first failing check in the early-exit order of [`Validator::is_valid`] (its worst value is
    /// the first violation found, not necessarily the largest), or `None` when valid.
    pub fn first_failure(&self, problem: &Problem, traj: &Trajectory) -> Option<Check> {
        let (r, _) = self.run(problem, traj, true, None);
        r.checks.into_iter().find(|c| !c.passed)
    }

    /// The checks in report order: the array checks, then the configuration sweep. With `fast`, stop
    /// at the first failed check; with a `stop`, also when it says so (then the reason comes back
    /// with the incomplete report).
    fn run(
        &self,
        problem: &Problem,
        traj: &Trajectory,
        fast: bool,
        stop: Option<&Stop>,
    ) -> (Report, Option<StopReason>) {
        let robot = self.robot();
        if let Err(why) = checks::check_input(robot, problem, traj) {
            return (
                Report::input_failure(problem, traj, &self.tol, robot, why.to_string()),
                None,
            );
        }
        let mut report = Report::start(problem, traj, &self.tol, robot);
        let input = Input {
            problem,
            traj,
            tol: &self.tol,
            nominal: &robot.limits,
            controller: Default::default(),
        };
        for (kind, check) in ARRAY_CHECKS {
            if let Some(w) = check(&input)
                && report.push(w.check(kind, robot))
                && fast
            {
                return (report, None);
            }
        }
        let swept = sweep::sweep(
            &self.world,
            problem,
            traj,
            &self.tol,
            self.max_steps,
            fast,
            stop,
        );
        report.configurations_checked = swept.configurations;
        for (kind, w) in &swept.checks {
            if report.push(w.check_in(*kind, &self.world)) && fast {
                return (report, swept.stopped);
            }
        }
        (report, swept.stopped)
    }
}
