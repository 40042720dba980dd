//! Proto ↔ domain conversion of goals: `goal` or `pose_goal` ([`goal`]), the [`PoseGoal`] message
//! and the chosen [`PoseGoalSolution`] (the problems that hold a goal are converted in
//! `convert_problem.rs`).

use super::convert_base::{Violations, joints, nest};
use super::convert_pose::pose;
use super::error::Violation;
use super::pb;
use deft_classical::pose_goal::{PoseGoal, PoseGoalSolution};
use deft_planning::Goal;

/// A pose goal message (fields relative to it: `pose.position`, `position_tolerance`).
pub fn pose_goal(g: pb::PoseGoal) -> Result<PoseGoal, Violations> {
    let pb::PoseGoal {
        pose: p,
        position_tolerance,
        orientation_tolerance,
        free_yaw,
    } = g;
    let p = pose("pose", p.as_ref())?;
    PoseGoal::new(p, position_tolerance, orientation_tolerance, free_yaw)
        .map_err(|e| vec![Violation::new(e.field(), e.to_string())])
}

/// Exactly one of a joint `goal` and a `pose_goal` (fields `goal`, `goal[3]`, `pose_goal.pose`).
pub fn goal(goal: &[f64], pose_goal_msg: Option<pb::PoseGoal>) -> Result<Goal, Violations> {
    match (goal.is_empty(), pose_goal_msg) {
        (true, None) => Err(vec![Violation::new(
            "goal",
            "is empty and pose_goal is not set: give exactly one of goal (7 joint values) and pose_goal",
        )]),
        (false, Some(_)) => Err(vec![
            Violation::new(
                "goal",
                "is set together with pose_goal: give exactly one of goal and pose_goal",
            ),
            Violation::new(
                "pose_goal",
                "is set together with goal: give exactly one of goal and pose_goal",
            ),
        ]),
        (false, None) => joints("goal", goal).map(Goal::Joints),
        (true, Some(g)) => pose_goal(g).map(Goal::Pose).map_err(nest("pose_goal")),
    }
}

/// The proto form of a chosen pose-goal solution.
pub fn pose_goal_solution_to_pb(s: &PoseGoalSolution) -> pb::PoseGoalSolution {
    pb::PoseGoalSolution {
        position_error: s.position_error,
        orientation_error: s.orientation_error,
        velocity_limited_time: s.time,
        solutions: s.solutions as u32,
        seeds: s.seeds as u32,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn pg(orientation: Vec<f64>, position_tolerance: f64) -> pb::PoseGoal {
        pb::PoseGoal {
            pose: Some(pb::Pose {
                position: vec![0.5, 0.0, 0.4],
                orientation,
            }),
            position_tolerance,
            orientation_tolerance: 0.0,
            free_yaw: false,
        }
    }

    #[test]
    fn exactly_one_goal_and_fields_named() {
        let fields = |e: Violations| e.into_iter().map(|v| v.field).collect::<Vec<_>>();
        assert_eq!(fields(goal(&[], None).unwrap_err()), ["goal"]);
        let unit = vec![1.0, 0.0, 0.0, 0.0];
        assert_eq!(
            fields(goal(&[0.0; 7], Some(pg(unit.clone(), 0.0))).unwrap_err()),
            ["goal", "pose_goal"]
        );
        assert_eq!(
            fields(goal(&[], Some(pg(vec![0.0, 0.0, 0.0, 3.0], 0.0))).unwrap_err()),
            ["pose_goal.pose.orientation"]
        );
        assert_eq!(
            fields(goal(&[], Some(pg(unit.clone(), 1.0))).unwrap_err()),
            ["pose_goal.position_tolerance"]
        );
        let Goal::Pose(g) = goal(&[], Some(pg(unit, 0.0))).unwrap() else {
            panic!("a pose goal")
        };
        assert_eq!(g.position_tolerance, 1e-3);
    }
}
