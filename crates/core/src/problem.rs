//! A planning problem: start, goal, failure, task constraint and the allowed duration.

use crate::embodiment::Embodiment;
use crate::robot::{DOF, Joints, Robot};
use serde::{Deserialize, Serialize};

/// The task constraint τ. The index is the one-hot position in the model's `task` input.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Task {
    /// Free-space motion between two configurations (pick-and-place, transport).
    Unconstrained,
    /// End effector on a horizontal plane, orientation kept, approximately straight line (push, pull, wipe).
    Constrained,
}

impl Task {
    pub const ALL: [Task; 2] = [Task::Unconstrained, Task::Constrained];

    /// One-hot index (model card `task_order`).
    pub fn index(self) -> usize {
        match self {
            Task::Unconstrained => 0,
            Task::Constrained => 1,
        }
    }

    pub fn from_index(i: usize) -> Option<Task> {
        Task::ALL.get(i).copied()
    }

    pub fn name(self) -> &'static str {
        match self {
            Task::Unconstrained => "unconstrained",
            Task::Constrained => "constrained",
        }
    }
}

impl std::str::FromStr for Task {
    type Err = crate::names::NameError;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s {
            "unconstrained" => Ok(Task::Unconstrained),
            "constrained" => Ok(Task::Constrained),
            other => Err(crate::names::NameError::unknown(
                "task",
                other,
                "unconstrained or constrained",
            )),
        }
    }
}

/// Why a problem is malformed; `field` names the offending input.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ProblemError {
    #[error("{field}[{joint}] is {value}, not a finite number")]
    NotFinite {
        field: &'static str,
        joint: usize,
        value: f64,
    },
    #[error("{field}[{joint}] = {value} is outside the failure's position range [{min}, {max}]")]
    OutsideRange {
        field: &'static str,
        joint: usize,
        value: f64,
        min: f64,
        max: f64,
    },
    #[error("max_duration {0} must be a positive finite number of seconds")]
    BadDuration(f64),
    #[error("{field} has {input} values, expected {required}")]
    WrongLength {
        field: &'static str,
        input: usize,
        required: usize,
    },
    #[error(
        "joint {joint} may only move {direction} (one-sided velocity range), but goal − start = {delta}"
    )]
    WrongDirection {
        joint: usize,
        direction: &'static str,
        delta: f64,
    },
}

impl ProblemError {
    pub fn field(&self) -> String {
        match self {
            ProblemError::NotFinite { field, joint, .. }
            | ProblemError::OutsideRange { field, joint, .. } => {
                format!("{field}[{joint}]")
            }
            ProblemError::BadDuration(_) => "max_duration".into(),
            ProblemError::WrongLength { field, .. } => (*field).into(),
            ProblemError::WrongDirection { joint, .. } => format!("goal[{joint}]"),
        }
    }
}

/// A checked planning problem.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Problem {
    pub start: Joints,
    pub goal: Joints,
    pub embodiment: Embodiment,
    pub task: Task,
    /// Seconds; the trajectory's last waypoint must come no later.
    pub max_duration: f64,
    /// The fractions of the limits the motion may use (MoveIt's scaling factors; default 1.0 each):
    /// ξ's velocity ranges, the nominal acceleration and jerk limits, times these.
    #[serde(default, skip_serializing_if = "Scaling::is_full")]
    pub scaling: Scaling,
}

/// MoveIt's `max_velocity_scaling_factor`, `max_acceleration_scaling_factor` and (Pilz / Ruckig)
/// `max_jerk_scaling_factor`: each in (0, 1], 1.0 = the limits themselves. Velocity scales ξ's
/// velocity ranges (so a one-sided range stays one-sided), acceleration and jerk the nominal limits.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Scaling {
    pub velocity: f64,
    pub acceleration: f64,
    pub jerk: f64,
}

impl Default for Scaling {
    fn default() -> Self {
        Scaling::FULL
    }
}

/// A scaling factor outside (0, 1]; `field` is MoveIt's name of it.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("{field} = {value}: must be a number in (0, 1] (1.0 = the limits themselves)")]
pub struct ScalingError {
    pub field: &'static str,
    pub value: f64,
}

impl Scaling {
    /// The limits themselves.
    pub const FULL: Scaling = Scaling {
        velocity: 1.0,
        acceleration: 1.0,
        jerk: 1.0,
    };

    /// Checked: each factor in (0, 1], the first that is not is the error, named as MoveIt names it
    /// (`max_velocity_scaling_factor`, `max_acceleration_scaling_factor`, `max_jerk_scaling_factor`).
    ///
    /// ```
    /// use deft_core::problem::Scaling;
    /// assert!(Scaling::new(0.5, 1.0, 1.0).is_ok());
    /// let e = Scaling::new(1.0, 0.0, 1.0).unwrap_err();
    /// assert_eq!(e.field, "max_acceleration_scaling_factor");
    /// assert!(Scaling::new(f64::NAN, 1.0, 1.0).is_err());
    /// ```
    pub fn new(velocity: f64, acceleration: f64, jerk: f64) -> Result<Self, ScalingError> {
        let s = Scaling {
            velocity,
            acceleration,
            jerk,
        };
        s.check()?;
        Ok(s)
    }

    /// Each factor in (0, 1].
    pub fn check(&self) -> Result<(), ScalingError> {
        for (field, value) in [
            ("max_velocity_scaling_factor", self.velocity),
            ("max_acceleration_scaling_factor", self.acceleration),
            ("max_jerk_scaling_factor", self.jerk),
        ] {
            if !(value.is_finite() && value > 0.0 && value <= 1.0) {
                return Err(ScalingError { field, value });
            }
        }
        Ok(())
    }

    /// Whether every factor is 1.0.
    pub fn is_full(&self) -> bool {
        *self == Scaling::FULL
    }
}

/// Tolerance on start/goal lying inside ξ (same as the validator's position tolerance).
pub const RANGE_TOL: f64 = 1e-6;

/// Start and goal finite and inside ξ's position ranges ([`RANGE_TOL`] of slack; so a locked joint
/// has start = goal = its angle): the start first, joint by joint, each value finite before in range.
/// [`Problem::new`] checks it, and the classical planners for the endpoints they are given.
pub fn check_endpoints(start: &Joints, goal: &Joints, e: &Embodiment) -> Result<(), ProblemError> {
    for (field, q) in [("start", start), ("goal", goal)] {
        for j in 0..DOF {
            if !q[j].is_finite() {
                return Err(ProblemError::NotFinite {
                    field,
                    joint: j,
                    value: q[j],
                });
            }
            if q[j] < e.q_min[j] - RANGE_TOL || q[j] > e.q_max[j] + RANGE_TOL {
                return Err(ProblemError::OutsideRange {
                    field,
                    joint: j,
                    value: q[j],
                    min: e.q_min[j],
                    max: e.q_max[j],
                });
            }
        }
    }
    Ok(())
}

/// The goal reachable under ξ's one-sided velocity ranges: a joint with `qd_min = qd_max = 0` does not
/// move, one with `qd_max = 0` only down, one with `qd_min = 0` only up (each within [`RANGE_TOL`]).
pub fn check_directions(start: &Joints, goal: &Joints, e: &Embodiment) -> Result<(), ProblemError> {
    for j in 0..DOF {
        let delta = goal[j] - start[j];
        if e.qd_max[j] <= 0.0 && e.qd_min[j] >= 0.0 && delta.abs() > RANGE_TOL {
            return Err(ProblemError::WrongDirection {
                joint: j,
                direction: "not at all (qd_min = qd_max = 0)",
                delta,
            });
        }
        if e.qd_max[j] <= 0.0 && delta > RANGE_TOL {
            return Err(ProblemError::WrongDirection {
                joint: j,
                direction: "down (qd_max = 0)",
                delta,
            });
        }
        if e.qd_min[j] >= 0.0 && delta < -RANGE_TOL {
            return Err(ProblemError::WrongDirection {
                joint: j,
                direction: "up (qd_min = 0)",
                delta,
            });
        }
    }
    Ok(())
}

impl Problem {
    /// Build and check: finite values, start and goal inside ξ (so a locked joint has start = goal =
    /// its angle), positive duration, and a goal reachable under one-sided velocity ranges.
    pub fn new(
        start: Joints,
        goal: Joints,
        embodiment: Embodiment,
        task: Task,
        max_duration: f64,
    ) -> Result<Self, ProblemError> {
        check_endpoints(&start, &goal, &embodiment)?;
        if !(max_duration.is_finite() && max_duration > 0.0) {
            return Err(ProblemError::BadDuration(max_duration));
        }
        check_directions(&start, &goal, &embodiment)?;
        Ok(Problem {
            start,
            goal,
            embodiment,
            task,
            max_duration,
            scaling: Scaling::FULL,
        })
    }

    /// The same problem under `scaling` (checked: [`Scaling::check`]).
    pub fn with_scaling(mut self, scaling: Scaling) -> Result<Self, ScalingError> {
        scaling.check()?;
        self.scaling = scaling;
        Ok(self)
    }

    /// Parse a joint vector from a slice, naming the field on a wrong length.
    pub fn joints(field: &'static str, v: &[f64]) -> Result<Joints, ProblemError> {
        v.try_into().map_err(|_| ProblemError::WrongLength {
            field,
            input: v.len(),
            required: DOF,
        })
    }

    /// The healthy robot moving between two configurations.
    pub fn nominal(
        robot: &Robot,
        start: Joints,
        goal: Joints,
        task: Task,
        max_duration: f64,
    ) -> Result<Self, ProblemError> {
        Problem::new(
            start,
            goal,
            Embodiment::nominal(&robot.limits),
            task,
            max_duration,
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::embodiment::JointFailure;

    #[test]
    fn checks_the_problem() {
        let r = Robot::panda().unwrap();
        let e = Embodiment::from_failures(
            &[
                JointFailure::Locked {
                    joint: 3,
                    angle: -2.0,
                },
                JointFailure::VelocityRange {
                    joint: 0,
                    min: 0.0,
                    max: 1.0,
                },
            ],
            &r.limits,
        )
        .unwrap();
        let s = [0.0, 0.0, 0.0, -2.0, 0.0, 1.0, 0.0];
        let mut g = s;
        g[0] = 0.5;
        assert!(Problem::new(s, g, e, Task::Unconstrained, 5.0).is_ok());
        let mut bad = g;
        bad[3] = -1.9;
        let err = Problem::new(s, bad, e, Task::Unconstrained, 5.0).unwrap_err();
        assert_eq!(err.field(), "goal[3]");
        assert!(matches!(err, ProblemError::OutsideRange { joint: 3, .. }));
        let mut back = g;
        back[0] = -0.5;
        assert!(matches!(
            Problem::new(s, back, e, Task::Unconstrained, 5.0).unwrap_err(),
            ProblemError::WrongDirection { joint: 0, .. }
        ));
        assert!(matches!(
            Problem::new(s, g, e, Task::Unconstrained, 0.0),
            Err(ProblemError::BadDuration(_))
        ));
        let mut nan = s;
        nan[2] = f64::NAN;
        assert_eq!(
            Problem::new(nan, g, e, Task::Unconstrained, 5.0)
                .unwrap_err()
                .field(),
            "start[2]"
        );
        assert!("wipe".parse::<Task>().is_err());
    }
}
