//! Proto → domain conversion of a request's problem: [`GoalProblem`] (a joint `goal` or a
//! `pose_goal`, what Plan takes) and [`Problem`] (a joint goal only, what Validate takes), with the
//! task enum and the `max_duration` bound.

use super::convert_base::{FromProto, Violations, joints, nest, one};
use super::error::Violation;
use super::pb;
use deft_core::embodiment::Embodiment;
use deft_core::problem::{Problem, Task};
use deft_core::robot::NominalLimits;
use deft_planning::{Goal, GoalProblem};

/// Longest `max_duration` accepted, in seconds.
pub const MAX_DURATION_LIMIT: f64 = 3600.0;

/// The task enum (unknown values and `TASK_UNSPECIFIED` are refused).
pub fn task(value: i32) -> Result<Task, Violations> {
    match pb::Task::try_from(value) {
        Ok(pb::Task::Unconstrained) => Ok(Task::Unconstrained),
        Ok(pb::Task::Constrained) => Ok(Task::Constrained),
        Ok(pb::Task::Unspecified) => Err(one(
            "",
            "is TASK_UNSPECIFIED: set TASK_UNCONSTRAINED or TASK_CONSTRAINED",
        )),
        Err(_) => Err(one(
            "",
            format!(
                "unknown value {value}: expected TASK_UNCONSTRAINED (1) or TASK_CONSTRAINED (2)"
            ),
        )),
    }
}

/// What a [`Problem`] conversion needs besides the message.
#[derive(Debug, Clone, Copy)]
pub struct ProblemContext<'a> {
    pub limits: &'a NominalLimits,
    /// `max_duration` when the request leaves it unset (the model's horizon).
    pub default_max_duration: f64,
    /// The stored scenes a `scene_id` names (`convert_scene::resolve`).
    pub scenes: &'a dyn super::convert_scene::SceneLookup,
}

/// A problem whose goal is `goal` or `pose_goal` (exactly one); `Problem::from_proto` (in
/// `convert_goal.rs`) takes joint goals only.
impl FromProto<(pb::Problem, ProblemContext<'_>)> for GoalProblem {
    fn from_proto((p, ctx): (pb::Problem, ProblemContext<'_>)) -> Result<Self, Violations> {
        let pb::Problem {
            start,
            goal,
            failure,
            task: task_value,
            max_duration,
            // The scene fields are the world's, converted by `convert_scene::obstacles`.
            scene: _,
            scene_id: _,
            attached: _,
            pose_goal,
        } = p;
        let mut v = Vec::new();
        let start = joints("start", &start).map_err(|e| v.extend(e)).ok();
        let goal = super::convert_goal::goal(&goal, pose_goal)
            .map_err(|e| v.extend(e))
            .ok();
        let embodiment = match failure {
            None => Some(Embodiment::nominal(ctx.limits)),
            Some(f) => Embodiment::from_proto((f, ctx.limits))
                .map_err(|e| v.extend(nest("failure")(e)))
                .ok(),
        };
        let task = task(task_value).map_err(|e| v.extend(nest("task")(e))).ok();
        let max_duration = max_duration.unwrap_or(ctx.default_max_duration);
        if !(max_duration.is_finite() && max_duration > 0.0 && max_duration <= MAX_DURATION_LIMIT) {
            v.push(Violation::new(
                "max_duration",
                format!(
                    "is {max_duration}, must be a number of seconds in (0, {MAX_DURATION_LIMIT}]"
                ),
            ));
        }
        match (start, goal, embodiment, task) {
            (Some(s), Some(g), Some(e), Some(t)) if v.is_empty() => {
                GoalProblem::new(s, g, e, t, max_duration)
                    .map_err(|e| one(e.field(), e.to_string()))
            }
            _ => Err(v),
        }
    }
}

/// A problem with a joint goal (Validate checks a trajectory against its goal configuration; a pose
/// goal is refused on `pose_goal`).
impl FromProto<(pb::Problem, ProblemContext<'_>)> for Problem {
    fn from_proto(x: (pb::Problem, ProblemContext<'_>)) -> Result<Self, Violations> {
        let gp = GoalProblem::from_proto(x)?;
        match gp.goal {
            Goal::Joints(goal) => Ok(Problem {
                start: gp.start,
                goal,
                embodiment: gp.embodiment,
                task: gp.task,
                max_duration: gp.max_duration,
                scaling: deft_core::problem::Scaling::FULL,
            }),
            Goal::Pose(_) => Err(vec![Violation::new(
                "pose_goal",
                "is not accepted here: give the joint goal (a Plan answer's `goal` is the one it chose)",
            )]),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::convert_base::{optional, required};
    use deft_core::Robot;

    static NO_SCENES: deft_core::scene::SceneStore = deft_core::scene::SceneStore::in_memory();

    fn ctx(robot: &Robot) -> ProblemContext<'_> {
        ProblemContext {
            limits: &robot.limits,
            default_max_duration: 5.0,
            scenes: &NO_SCENES,
        }
    }

    fn problem() -> pb::Problem {
        pb::Problem {
            start: vec![0.0, -0.5, 0.0, -2.0, 0.0, 1.5, 0.0],
            goal: vec![0.3, 0.2, 0.3, -1.5, 0.2, 2.0, 0.4],
            failure: None,
            task: pb::Task::Unconstrained as i32,
            max_duration: None,
            ..Default::default()
        }
    }

    fn fields(e: Violations) -> Vec<String> {
        e.into_iter().map(|v| v.field).collect()
    }

    #[test]
    fn a_good_problem_converts_and_defaults_apply() {
        let r = Robot::panda().unwrap();
        let p = Problem::from_proto((problem(), ctx(&r))).unwrap();
        assert_eq!(p.max_duration, 5.0);
        assert_eq!(p.task, Task::Unconstrained);
        assert_eq!(p.embodiment, Embodiment::nominal(&r.limits));
    }

    #[test]
    fn independent_errors_are_all_reported() {
        let r = Robot::panda().unwrap();
        let mut p = problem();
        p.start[2] = f64::NAN;
        p.goal.pop();
        p.task = 0;
        p.max_duration = Some(-1.0);
        let f = fields(Problem::from_proto((p, ctx(&r))).unwrap_err());
        assert_eq!(f, ["start[2]", "goal", "task", "max_duration"]);
    }

    #[test]
    fn per_joint_failures_name_the_entry() {
        use pb::joint_failure::Kind;
        let r = Robot::panda().unwrap();
        let mut p = problem();
        p.failure = Some(pb::Failure {
            spec: Some(pb::failure::Spec::Joints(pb::JointFailures {
                failures: vec![
                    pb::JointFailure {
                        joint: 3,
                        kind: Some(Kind::LockedAngle(-2.0)),
                    },
                    pb::JointFailure {
                        joint: 5,
                        kind: Some(Kind::VelocityRange(pb::Range { min: 0.2, max: 1.0 })),
                    },
                ],
            })),
        });
        let f = fields(Problem::from_proto((p, ctx(&r))).unwrap_err());
        assert_eq!(f, ["failure.joints.failures[1].velocity_range.min"]);
    }

    #[test]
    fn required_and_optional_messages_nest_their_violations() {
        let r = Robot::panda().unwrap();
        let conv = |p| Problem::from_proto((p, ctx(&r)));
        let mut v = Vec::new();
        assert!(required("problem", None::<pb::Problem>, conv, &mut v).is_none());
        assert_eq!(fields(v), ["problem"]);
        let mut v = Vec::new();
        let bad = pb::Problem {
            start: vec![0.0; 3],
            ..problem()
        };
        assert!(required("problem", Some(bad), conv, &mut v).is_none());
        assert_eq!(fields(v), ["problem.start"]);
        let mut v = Vec::new();
        assert!(required("problem", Some(problem()), conv, &mut v).is_some());
        assert_eq!(
            optional("problem", None::<pb::Problem>, conv, &mut v),
            Some(None)
        );
        assert!(v.is_empty());
    }

    /// A problem with a pose goal is a [`GoalProblem`]; the joint-goal-only [`Problem`] refuses it on
    /// `pose_goal`.
    #[test]
    fn a_pose_goal_is_a_goal_problem_but_not_a_problem() {
        let r = Robot::panda().unwrap();
        let p = pb::Problem {
            start: deft_core::robot::READY.to_vec(),
            goal: vec![],
            failure: None,
            task: pb::Task::Unconstrained as i32,
            max_duration: None,
            pose_goal: Some(pb::PoseGoal {
                pose: Some(pb::Pose {
                    position: vec![0.5, 0.0, 0.4],
                    orientation: vec![1.0, 0.0, 0.0, 0.0],
                }),
                position_tolerance: 0.0,
                orientation_tolerance: 0.0,
                free_yaw: false,
            }),
            ..Default::default()
        };
        assert!(GoalProblem::from_proto((p.clone(), ctx(&r))).is_ok());
        assert_eq!(
            fields(Problem::from_proto((p, ctx(&r))).unwrap_err()),
            ["pose_goal"]
        );
    }
}
