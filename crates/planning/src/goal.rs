//! A problem whose goal is a joint configuration or a TCP pose, and its resolution into a
//! [`Problem`] (the pose solved by [`deft_classical::pose_goal`]).
//!
//! For a constrained task the pose must keep the start's height and orientation within the
//! constrained-task tolerances (the validator's `plane` and `orientation`); otherwise the request is
//! refused with the numbers before any IK runs. Its goal is then where IK continuation along the
//! line from the start arrives ([`pose_goal::follow_line`]), the multi-seed solution only when that
//! fails.

use super::PlanError;
use deft_classical::pose_goal::{self, PoseGoal, PoseGoalConfig, PoseGoalSolution};
use deft_core::embodiment::Embodiment;
use deft_core::problem::{Problem, ProblemError, Task};
use deft_core::robot::{CollisionWorld, Joints};
use deft_core::validate::Tolerances;

/// Generator of the wider search's seeds (xor the configuration's).
const WIDER_RNG: u64 = 0x0005_1de5_ca1e;

/// What a motion should reach.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Goal {
    /// A joint configuration.
    Joints(Joints),
    /// A TCP pose (solved by IK when planned).
    Pose(PoseGoal),
}

/// A planning problem before its goal is resolved.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GoalProblem {
    pub start: Joints,
    pub goal: Goal,
    pub embodiment: Embodiment,
    pub task: Task,
    pub max_duration: f64,
}

impl GoalProblem {
    /// Checked as [`Problem::new`] checks (a pose goal: the start and the duration only).
    pub fn new(
        start: Joints,
        goal: Goal,
        embodiment: Embodiment,
        task: Task,
        max_duration: f64,
    ) -> Result<GoalProblem, ProblemError> {
        let q_goal = match goal {
            Goal::Joints(q) => q,
            Goal::Pose(_) => start,
        };
        Problem::new(start, q_goal, embodiment, task, max_duration)?;
        Ok(GoalProblem {
            start,
            goal,
            embodiment,
            task,
            max_duration,
        })
    }
}

impl From<Problem> for GoalProblem {
    fn from(p: Problem) -> GoalProblem {
        GoalProblem {
            start: p.start,
            goal: Goal::Joints(p.goal),
            embodiment: p.embodiment,
            task: p.task,
            max_duration: p.max_duration,
        }
    }
}

/// A resolved problem and, for a pose goal, the IK solution chosen.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ResolvedGoal {
    pub problem: Problem,
    pub pose_solution: Option<PoseGoalSolution>,
}

/// Resolve the goal in `world` (the request's scene and attached objects: IK solutions in collision
/// with them are dropped, a pose whose every solution collides is refused naming the link and the
/// object): a joint goal as it is, a pose goal by [`pose_goal::solve_pose_goal`] from the start (CPU
/// work, some milliseconds). Errors are the caller's ([`PlanError::Invalid`], fields relative to the
/// problem: `pose_goal.pose.position`, `pose_goal`).
pub fn resolve(
    world: &CollisionWorld<'_>,
    p: &GoalProblem,
    tolerances: &Tolerances,
) -> Result<ResolvedGoal, PlanError> {
    resolve_preferring(world, p, tolerances, |_| true)
}

/// [`resolve`], a pose goal's solution the fastest one that `prefer` accepts: a sequence prefers the
/// solution from which its next, constrained, line can be planned. When `prefer` accepts none of the
/// first search's solutions, a second, wider search ([`PoseGoalConfig::retry_seeds`] random seeds
/// from another generator) looks for one it accepts; failing that, the fastest of the first search.
pub fn resolve_preferring(
    world: &CollisionWorld<'_>,
    p: &GoalProblem,
    tolerances: &Tolerances,
    prefer: impl Fn(&Joints) -> bool,
) -> Result<ResolvedGoal, PlanError> {
    let robot = world.robot();
    let invalid = |field: &str, reason: String| PlanError::Invalid {
        field: field.to_string(),
        reason,
    };
    let g = match p.goal {
        Goal::Joints(q) => {
            let problem = Problem::new(p.start, q, p.embodiment, p.task, p.max_duration)
                .map_err(|e| invalid(&e.field(), e.to_string()))?;
            return Ok(ResolvedGoal {
                problem,
                pose_solution: None,
            });
        }
        Goal::Pose(g) => g,
    };
    let g = if p.task == Task::Constrained {
        constrained_pose_goal(robot, p, g, tolerances)?
    } else {
        g
    };
    // A constrained motion follows the line: its goal is where IK continuation along it from the
    // start arrives (1 cm steps), when that works; otherwise the multi-seed solution.
    if p.task == Task::Constrained
        && let Some(resolved) = follow_the_line(world, p, &g)?
    {
        return Ok(resolved);
    }
    let config = PoseGoalConfig::default();
    let all = pose_goal::solve_pose_goal_all(world, &p.embodiment, &p.start, &g, &config)
        .map_err(|e| invalid("pose_goal", e.to_string()))?;
    let wider = || {
        let c = PoseGoalConfig {
            random_seeds: config.retry_seeds,
            rng_seed: config.rng_seed ^ WIDER_RNG,
            retry_seeds: 0,
            classify: false,
            ..config
        };
        pose_goal::solve_pose_goal_all(world, &p.embodiment, &p.start, &g, &c).ok()
    };
    let sol = all
        .iter()
        .find(|s| prefer(&s.q))
        .copied()
        .or_else(|| wider()?.into_iter().find(|s| prefer(&s.q)))
        .or(all.first().copied())
        .ok_or_else(|| PlanError::Internal("a pose goal without solutions".into()))?;
    let problem = Problem::new(p.start, sol.q, p.embodiment, p.task, p.max_duration)
        .map_err(|e| PlanError::Internal(format!("the IK goal of a pose goal: {e}")))?;
    Ok(ResolvedGoal {
        problem,
        pose_solution: Some(sol),
    })
}

/// A constrained task's pose goal checked against the start (the same height within
/// `tolerances.plane`, the same orientation within `tolerances.orientation`, free yaw aligned to the
/// start's) and aimed at with free yaw fixed: the Cartesian line keeps the start's orientation.
fn constrained_pose_goal(
    robot: &deft_core::robot::Robot,
    p: &GoalProblem,
    g: PoseGoal,
    tolerances: &Tolerances,
) -> Result<PoseGoal, PlanError> {
    let invalid = |field: &str, reason: String| PlanError::Invalid {
        field: field.to_string(),
        reason,
    };
    let mut g = g;
    let s = robot.tcp(&p.start);
    let t = g.pose.transform();
    let dz = t.translation.z - s.translation.z;
    if dz.abs() > tolerances.plane {
        return Err(invalid(
            "pose_goal.pose.position",
            format!(
                "the goal's height z = {:.4} m differs from the start's {:.4} m by {:.4} m: a \
                 constrained task keeps the height within {} m",
                t.translation.z, s.translation.z, dz, tolerances.plane
            ),
        ));
    }
    let r = if g.free_yaw {
        g.aligned_rotation(&s.rotation)
    } else {
        t.rotation
    };
    let dr = (r.matrix() - s.rotation.matrix()).norm();
    if dr > tolerances.orientation {
        return Err(invalid(
            "pose_goal.pose.orientation",
            format!(
                "the goal's orientation differs from the start's by ‖R_goal − R_start‖_F = {dr:.4}: a \
                 constrained task keeps it within {}",
                tolerances.orientation
            ),
        ));
    }
    // The Cartesian line keeps the start's orientation: aim at it with free yaw fixed.
    if g.free_yaw {
        let pose = deft_core::pose::Pose::from_transform(&deft_core::robot::Transform::from_parts(
            t.translation,
            r,
        ));
        g = PoseGoal {
            pose,
            free_yaw: false,
            ..g
        };
    }
    Ok(g)
}

/// A constrained pose goal resolved by IK continuation along the line from the start (1 cm
/// steps), when it arrives within the goal's tolerances; `None` otherwise.
fn follow_the_line(
    world: &CollisionWorld<'_>,
    p: &GoalProblem,
    g: &PoseGoal,
) -> Result<Option<ResolvedGoal>, PlanError> {
    let robot = world.robot();
    let limited = pose_goal::directional(&p.embodiment, &p.start);
    let target = g.pose.transform();
    if let Some(q) = pose_goal::follow_line(world, &limited, &p.start, &target, 0.01) {
        let (dp, da) = g.errors(&robot.tcp(&q));
        if dp <= g.position_tolerance && da <= g.orientation_tolerance {
            let problem = Problem::new(p.start, q, p.embodiment, p.task, p.max_duration)
                .map_err(|e| PlanError::Internal(format!("the IK goal of a pose goal: {e}")))?;
            let time = pose_goal::velocity_limited_time(&p.embodiment, &p.start, &q);
            return Ok(Some(ResolvedGoal {
                problem,
                pose_solution: Some(PoseGoalSolution {
                    q,
                    position_error: dp,
                    orientation_error: da,
                    time,
                    solutions: 1,
                    seeds: 1,
                }),
            }));
        }
    }
    Ok(None)
}

#[cfg(test)]
mod tests {
    use super::*;
    use deft_core::pose::Pose;
    use deft_core::robot::{READY, Robot};

    #[test]
    fn constrained_pose_goals_keep_height_and_orientation() {
        let r = Robot::panda().unwrap();
        let e = Embodiment::nominal(&r.limits);
        let s = r.tcp(&READY);
        let at = |dx: f64, dz: f64| {
            let mut t = s;
            t.translation.x += dx;
            t.translation.z += dz;
            GoalProblem::new(
                READY,
                Goal::Pose(PoseGoal::new(Pose::from_transform(&t), 0.0, 0.0, false).unwrap()),
                e,
                Task::Constrained,
                5.0,
            )
            .unwrap()
        };
        let tol = Tolerances::default();
        let w = CollisionWorld::new(&r);
        let ok = resolve(&w, &at(0.1, 0.0), &tol).unwrap();
        let tcp = r.tcp(&ok.problem.goal);
        assert!((tcp.translation.x - s.translation.x - 0.1).abs() < 1e-3);
        assert!(ok.pose_solution.is_some());
        let err = resolve(&w, &at(0.1, 0.05), &tol).unwrap_err();
        let PlanError::Invalid { field, reason } = err else {
            panic!("{err}")
        };
        assert_eq!(field, "pose_goal.pose.position");
        assert!(
            reason.contains("0.0500") && reason.contains("0.01"),
            "{reason}"
        );
        // A tilted goal.
        let mut t = s;
        t.rotation = nalgebra::Rotation3::from_euler_angles(0.3, 0.0, 0.0) * s.rotation;
        let gp = GoalProblem::new(
            READY,
            Goal::Pose(PoseGoal::new(Pose::from_transform(&t), 0.0, 0.0, true).unwrap()),
            e,
            Task::Constrained,
            5.0,
        )
        .unwrap();
        let err = resolve(&w, &gp, &tol).unwrap_err();
        assert!(
            matches!(&err, PlanError::Invalid { field, .. } if field == "pose_goal.pose.orientation"),
            "{err}"
        );
        // A joint goal passes through.
        let p = Problem::nominal(&r, READY, READY, Task::Unconstrained, 5.0).unwrap();
        assert_eq!(resolve(&w, &p.into(), &tol).unwrap().problem, p);
    }

    #[test]
    fn a_pose_goal_inside_a_scene_object_is_refused_naming_it() {
        use deft_core::scene::{CollisionObject, Scene, Shape};
        let r = Robot::panda().unwrap();
        let e = Embodiment::nominal(&r.limits);
        let mut q = READY;
        q[0] = 0.5;
        let tcp = r.tcp(&q);
        let c = tcp.translation.vector;
        let ball = CollisionObject {
            id: "ball".into(),
            pose: Pose::new([c.x, c.y, c.z], [0.0, 0.0, 0.0, 1.0]).unwrap(),
            shape: Shape::Sphere { radius: 0.05 },
        };
        let scene = std::sync::Arc::new(Scene::new(vec![ball], 0.0).unwrap());
        let world = CollisionWorld::with_scene(&r, Some(scene), Vec::new());
        let g = PoseGoal::new(Pose::from_transform(&tcp), 0.0, 0.0, false).unwrap();
        let gp = GoalProblem::new(READY, Goal::Pose(g), e, Task::Unconstrained, 5.0).unwrap();
        let tol = Tolerances::default();
        // Without the scene the pose is reached; with it every solution puts the hand in the ball.
        assert!(resolve(&CollisionWorld::new(&r), &gp, &tol).is_ok());
        let err = resolve(&world, &gp, &tol).unwrap_err();
        let PlanError::Invalid { field, reason } = err else {
            panic!("{err}")
        };
        assert_eq!(field, "pose_goal");
        assert!(
            reason.contains("in collision with the scene") && reason.contains("object `ball`"),
            "{reason}"
        );
    }
}
