//! Pose goals: a TCP pose solved into a joint goal by multi-seed IK under ξ, collision free.
//!
//! [`solve_pose_goal`] runs the damped-least-squares IK of [`super::ik`] from several seeds (the
//! start, the ready pose and the middle of ξ, then seeded random configurations inside ξ), each with
//! its redundancy pulled toward the start. A joint whose velocity range is one-sided may only move its
//! way, so its range is cut at the start before solving (the goal is then always reachable in the
//! allowed direction). With `free_yaw`, rotation about the goal's z-axis (the tool axis) is free: the
//! fixed seeds aim at the yaw closest to the start's orientation, the random seeds at yaws spread
//! around the circle. Among the converged, collision-free solutions the one with the smallest
//! velocity-limited time from the start ([`velocity_limited_time`]) is chosen.
//!
//! When no solution is found the error says why: [`PoseGoalError::OutOfReach`] (the healthy arm cannot
//! reach it either), [`PoseGoalError::OutsideLimits`] (the healthy arm can, not under ξ), or
//! [`PoseGoalError::InCollision`] (every solution under ξ collides, the first contact named).

use super::ik::{self, IkConfig, IkTarget};
use deft_core::embodiment::Embodiment;
use deft_core::pose::Pose;
use deft_core::robot::{CollisionWorld, DOF, Joints, READY, Robot, Transform};
use nalgebra::{Rotation3, Vector3};
use rand::{RngExt, SeedableRng};

/// Position tolerance of a pose goal when the request gives none, m.
pub const DEFAULT_POSITION_TOLERANCE: f64 = 1e-3;
/// Orientation tolerance of a pose goal when the request gives none, rad.
pub const DEFAULT_ORIENTATION_TOLERANCE: f64 = 0.01;
/// Largest accepted position tolerance, m.
pub const MAX_POSITION_TOLERANCE: f64 = 0.05;
/// Largest accepted orientation tolerance, rad.
pub const MAX_ORIENTATION_TOLERANCE: f64 = 0.5;

/// A TCP pose to reach, in the robot base frame, with its tolerances.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PoseGoal {
    /// `world_from_tcp`.
    pub pose: Pose,
    /// Largest distance of the TCP from `pose`'s position, m.
    pub position_tolerance: f64,
    /// Largest rotation angle between the TCP and `pose`'s orientation (with `free_yaw`: between
    /// their z-axes), rad.
    pub orientation_tolerance: f64,
    /// Rotation about the goal's z-axis (the tool axis) is free.
    pub free_yaw: bool,
}

/// Why a pose goal's tolerances were refused.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum PoseGoalToleranceError {
    #[error("is {value}, must be a finite number in [0, {max}] {unit} (0: the default {default})")]
    OutOfRange {
        field: &'static str,
        value: f64,
        max: f64,
        default: f64,
        unit: &'static str,
    },
}

impl PoseGoalToleranceError {
    /// `position_tolerance` or `orientation_tolerance`.
    pub fn field(&self) -> &'static str {
        match self {
            PoseGoalToleranceError::OutOfRange { field, .. } => field,
        }
    }
}

impl PoseGoal {
    /// A pose goal; a tolerance of 0 takes the default ([`DEFAULT_POSITION_TOLERANCE`],
    /// [`DEFAULT_ORIENTATION_TOLERANCE`]).
    pub fn new(
        pose: Pose,
        position_tolerance: f64,
        orientation_tolerance: f64,
        free_yaw: bool,
    ) -> Result<PoseGoal, PoseGoalToleranceError> {
        let check = |field, value: f64, max, default, unit| {
            if value.is_finite() && (0.0..=max).contains(&value) {
                Ok(if value == 0.0 { default } else { value })
            } else {
                Err(PoseGoalToleranceError::OutOfRange {
                    field,
                    value,
                    max,
                    default,
                    unit,
                })
            }
        };
        Ok(PoseGoal {
            pose,
            position_tolerance: check(
                "position_tolerance",
                position_tolerance,
                MAX_POSITION_TOLERANCE,
                DEFAULT_POSITION_TOLERANCE,
                "m",
            )?,
            orientation_tolerance: check(
                "orientation_tolerance",
                orientation_tolerance,
                MAX_ORIENTATION_TOLERANCE,
                DEFAULT_ORIENTATION_TOLERANCE,
                "rad",
            )?,
            free_yaw,
        })
    }

    /// Position and orientation error of a TCP pose against this goal (m, rad; with `free_yaw` the
    /// angle between the z-axes).
    pub fn errors(&self, tcp: &Transform) -> (f64, f64) {
        let t = self.pose.transform();
        let dp = (t.translation.vector - tcp.translation.vector).norm();
        let angle = if self.free_yaw {
            let a: Vector3<f64> = t.rotation.matrix().column(2).into_owned();
            let b: Vector3<f64> = tcp.rotation.matrix().column(2).into_owned();
            a.dot(&b).clamp(-1.0, 1.0).acos()
        } else {
            (t.rotation.inverse() * tcp.rotation).angle()
        };
        (dp, angle)
    }

    /// The goal's rotation turned about its z-axis by the yaw that brings it closest to `r`.
    pub fn aligned_rotation(&self, r: &Rotation3<f64>) -> Rotation3<f64> {
        let g = self.pose.transform().rotation;
        let m = (g.inverse() * r).into_inner();
        let yaw = (m[(1, 0)] - m[(0, 1)]).atan2(m[(0, 0)] + m[(1, 1)]);
        g * Rotation3::from_axis_angle(&Vector3::z_axis(), yaw)
    }

    fn describe(&self) -> String {
        let p = self.pose.position();
        let o = self.pose.orientation();
        format!(
            "pose position ({:.4}, {:.4}, {:.4}) m, orientation ({:.4}, {:.4}, {:.4}, {:.4})",
            p[0], p[1], p[2], o[0], o[1], o[2], o[3]
        )
    }
}

/// How hard [`solve_pose_goal`] tries.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PoseGoalConfig {
    /// Random seeds inside ξ besides the start, the ready pose and the middle of ξ.
    pub random_seeds: usize,
    /// Seed of the random seeds' generator (the answer is deterministic).
    pub rng_seed: u64,
    /// Random seeds of a second, wider round when the first converges nowhere under ξ (0: none).
    /// Narrowed ranges leave small islands of solutions that 19 seeds can miss: on 100 `erasing`
    /// instances the first round missed 2 poses whose own drawn configuration solves them.
    pub retry_seeds: usize,
    /// When nothing is found under ξ, search again under the nominal limits to tell "outside ξ" from
    /// "out of reach" (off: every miss is [`PoseGoalError::OutOfReach`], at half the cost).
    pub classify: bool,
    pub ik: IkConfig,
}

impl Default for PoseGoalConfig {
    fn default() -> Self {
        PoseGoalConfig {
            random_seeds: 16,
            rng_seed: 0,
            retry_seeds: 64,
            classify: true,
            ik: IkConfig {
                max_iterations: 150,
                ..IkConfig::default()
            },
        }
    }
}

/// The joint goal chosen for a pose goal.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PoseGoalSolution {
    pub q: Joints,
    /// Distance of the TCP at `q` from the goal position, m.
    pub position_error: f64,
    /// Orientation error at `q` (see [`PoseGoal::errors`]), rad.
    pub orientation_error: f64,
    /// Velocity-limited time from the start ([`velocity_limited_time`]), s.
    pub time: f64,
    /// Converged, collision-free solutions found (the chosen one among them).
    pub solutions: usize,
    /// IK runs.
    pub seeds: usize,
}

/// Why a pose goal has no joint goal. Every message names the pose.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum PoseGoalError {
    #[error(
        "{pose} is out of reach: not even the healthy arm reaches it (closest {position_error:.4} m, \
         {orientation_error:.4} rad away, {seeds} seeds)"
    )]
    OutOfReach {
        pose: String,
        position_error: f64,
        orientation_error: f64,
        seeds: usize,
    },
    #[error(
        "{pose} is outside ξ: the healthy arm reaches it, not within the failure's limits (closest \
         {position_error:.4} m, {orientation_error:.4} rad away, {seeds} seeds)"
    )]
    OutsideLimits {
        pose: String,
        /// A configuration of the healthy arm that reaches the pose.
        healthy: Joints,
        position_error: f64,
        orientation_error: f64,
        seeds: usize,
    },
    #[error("{pose} is in collision: all {solutions} IK solutions under ξ collide ({contact})")]
    InCollision {
        pose: String,
        solutions: usize,
        contact: String,
    },
    #[error("start[{joint}] is {value}, not a finite number")]
    BadStart { joint: usize, value: f64 },
}

/// max over joints of |Δq_j| / v_j, v_j the velocity bound of ξ in Δq_j's direction (infinite when a
/// joint would have to move against a zero bound).
pub fn velocity_limited_time(e: &Embodiment, from: &Joints, to: &Joints) -> f64 {
    (0..DOF)
        .map(|j| {
            let d = to[j] - from[j];
            let v = if d > 0.0 { e.qd_max[j] } else { -e.qd_min[j] };
            if d.abs() < 1e-12 {
                0.0
            } else if v <= 0.0 {
                f64::INFINITY
            } else {
                d.abs() / v
            }
        })
        .fold(0.0, f64::max)
}

/// ξ with each one-sided joint's range cut at the start (it may only move its way).
pub fn directional(e: &Embodiment, start: &Joints) -> Embodiment {
    let mut d = *e;
    for j in 0..DOF {
        if e.qd_min[j] >= 0.0 {
            d.q_min[j] = start[j].clamp(e.q_min[j], e.q_max[j]);
        }
        if e.qd_max[j] <= 0.0 {
            d.q_max[j] = start[j].clamp(e.q_min[j], e.q_max[j]);
        }
    }
    d
}

/// Seeds and target rotations of one search.
fn attempts(
    e: &Embodiment,
    start: &Joints,
    goal: &PoseGoal,
    robot: &Robot,
    config: &PoseGoalConfig,
) -> Vec<(Joints, Rotation3<f64>)> {
    let mid: Joints = std::array::from_fn(|j| 0.5 * (e.q_min[j] + e.q_max[j]));
    let fixed = [e.clamp(start), e.clamp(&READY), mid];
    let aligned = if goal.free_yaw {
        goal.aligned_rotation(&robot.tcp(start).rotation)
    } else {
        goal.pose.transform().rotation
    };
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(config.rng_seed);
    let mut out: Vec<(Joints, Rotation3<f64>)> = fixed.iter().map(|q| (*q, aligned)).collect();
    for k in 0..config.random_seeds {
        let q: Joints = std::array::from_fn(|j| {
            if e.q_max[j] > e.q_min[j] {
                rng.random_range(e.q_min[j]..=e.q_max[j])
            } else {
                e.q_min[j]
            }
        });
        let r = if goal.free_yaw {
            let yaw = std::f64::consts::TAU * (k + 1) as f64 / (config.random_seeds + 1) as f64;
            aligned * Rotation3::from_axis_angle(&Vector3::z_axis(), yaw)
        } else {
            aligned
        };
        out.push((q, r));
    }
    out
}

/// Converged IK solutions: (configuration, position error m, orientation error rad).
type Solutions = Vec<(Joints, f64, f64)>;

/// The converged IK solutions under `e` (unchecked for collisions) and the closest miss.
fn search(
    robot: &Robot,
    e: &Embodiment,
    start: &Joints,
    goal: &PoseGoal,
    config: &PoseGoalConfig,
) -> (Solutions, (f64, f64), usize) {
    let ikc = IkConfig {
        position_tolerance: config.ik.position_tolerance.min(goal.position_tolerance),
        orientation_tolerance: config
            .ik
            .orientation_tolerance
            .min(goal.orientation_tolerance),
        ..config.ik
    };
    let position = goal.pose.transform().translation;
    let list = attempts(e, start, goal, robot, config);
    let seeds = list.len();
    let mut found = Vec::new();
    let mut closest = (f64::INFINITY, f64::INFINITY);
    for (seed, rotation) in list {
        let target = IkTarget::Pose(Transform::from_parts(position, rotation));
        let Ok(s) = ik::solve(robot, e, &target, &seed, Some(start), &ikc) else {
            continue;
        };
        let (dp, da) = goal.errors(&robot.tcp(&s.q));
        if dp <= goal.position_tolerance && da <= goal.orientation_tolerance {
            found.push((s.q, dp, da));
        } else if dp + da < closest.0 + closest.1 {
            closest = (dp, da);
        }
    }
    (found, closest, seeds)
}

/// Solve a pose goal from `start` under ξ in `world` (see the module documentation).
pub fn solve_pose_goal(
    world: &CollisionWorld<'_>,
    e: &Embodiment,
    start: &Joints,
    goal: &PoseGoal,
    config: &PoseGoalConfig,
) -> Result<PoseGoalSolution, PoseGoalError> {
    let mut all = solve_pose_goal_all(world, e, start, goal, config)?;
    Ok(all.swap_remove(0))
}

/// Every converged, collision-free solution of [`solve_pose_goal`] (at least one), fastest first
/// (ties keep seed order); each carries the count of all of them.
pub fn solve_pose_goal_all(
    world: &CollisionWorld<'_>,
    e: &Embodiment,
    start: &Joints,
    goal: &PoseGoal,
    config: &PoseGoalConfig,
) -> Result<Vec<PoseGoalSolution>, PoseGoalError> {
    if let Some((joint, &value)) = start.iter().enumerate().find(|(_, v)| !v.is_finite()) {
        return Err(PoseGoalError::BadStart { joint, value });
    }
    let robot = world.robot();
    let limited = directional(e, start);
    let (mut found, mut closest, mut seeds) = search(robot, &limited, start, goal, config);
    // The wider round also when every solution of the first collides (in a scene, solutions of
    // another branch of the redundancy often clear the object).
    if !found.iter().any(|(q, _, _)| world.is_free(q)) && config.retry_seeds > 0 {
        let wider = PoseGoalConfig {
            random_seeds: config.retry_seeds,
            rng_seed: config.rng_seed ^ 0x0005_eed2_0000,
            ..*config
        };
        let (again, near, more) = search(robot, &limited, start, goal, &wider);
        found.extend(again);
        seeds += more;
        if near.0 + near.1 < closest.0 + closest.1 {
            closest = near;
        }
    }
    let mut free: Vec<PoseGoalSolution> = Vec::new();
    let mut first_contact: Option<String> = None;
    for (q, dp, da) in &found {
        let c = world.clearance(q);
        if !c.is_free() {
            if first_contact.is_none() {
                first_contact = Some(describe_contact(world, &c));
            }
            continue;
        }
        free.push(PoseGoalSolution {
            q: *q,
            position_error: *dp,
            orientation_error: *da,
            time: velocity_limited_time(e, start, q),
            solutions: 0,
            seeds,
        });
    }
    if !free.is_empty() {
        free.sort_by(|a, b| a.time.total_cmp(&b.time));
        let n = free.len();
        for s in &mut free {
            s.solutions = n;
        }
        return Ok(free);
    }
    let pose = goal.describe();
    if let Some(contact) = first_contact {
        return Err(PoseGoalError::InCollision {
            pose,
            solutions: found.len(),
            contact,
        });
    }
    let nominal = Embodiment::nominal(&robot.limits);
    let healthy = if config.classify {
        search(robot, &nominal, start, goal, config).0
    } else {
        Vec::new()
    };
    match healthy.first() {
        Some((q, _, _)) => Err(PoseGoalError::OutsideLimits {
            pose,
            healthy: *q,
            position_error: closest.0,
            orientation_error: closest.1,
            seeds,
        }),
        None => Err(PoseGoalError::OutOfReach {
            pose,
            position_error: closest.0,
            orientation_error: closest.1,
            seeds,
        }),
    }
}

/// The configuration that follows the TCP from its pose at `q` to `target` along the straight line
/// (orientation interpolated), by IK continuation under ξ: a solution every `step` metres (at least
/// one), each seeded with the previous one, redundancy pulled toward it, collision free. `None` when a
/// step does not converge or collides. For a constrained motion this is the goal the Cartesian line
/// leads to (a multi-seed solution may lie in another branch of the arm's redundancy).
pub fn follow_line(
    world: &CollisionWorld<'_>,
    e: &Embodiment,
    q: &Joints,
    target: &Transform,
    step: f64,
) -> Option<Joints> {
    let robot = world.robot();
    let from = robot.tcp(q);
    let d = target.translation.vector - from.translation.vector;
    let steps = (d.norm() / step.max(1e-3)).ceil().max(1.0) as usize;
    let (r0, r1) = (
        nalgebra::UnitQuaternion::from_rotation_matrix(&from.rotation),
        nalgebra::UnitQuaternion::from_rotation_matrix(&target.rotation),
    );
    let mut cur = *q;
    for k in 1..=steps {
        let s = k as f64 / steps as f64;
        let p = from.translation.vector + d * s;
        let r = r0.slerp(&r1, s).to_rotation_matrix();
        let t = IkTarget::Pose(Transform::from_parts(nalgebra::Translation3::from(p), r));
        match ik::solve_converged(robot, e, &t, &cur, Some(&cur), &IkConfig::default()) {
            Ok(sol) if world.is_free(&sol.q) => cur = sol.q,
            _ => return None,
        }
    }
    Some(cur)
}

fn describe_contact(world: &CollisionWorld<'_>, c: &deft_core::robot::Clearance) -> String {
    let robot = world.robot();
    if c.floor.clearance < 0.0 {
        return format!(
            "{} is {:.4} m below the floor ({})",
            robot.links[c.floor.link].name,
            -c.floor.clearance,
            world.environment_model()
        );
    }
    match c.self_contact {
        Some(k) if k.distance < 0.0 => format!(
            "{} and {} overlap by {:.4} m",
            robot.links[k.link_a].name, robot.links[k.link_b].name, -k.distance
        ),
        _ => match (c.surface, c.scene) {
            (Some(k), _) => format!(
                "the real surfaces of {} and {} may touch ({:.4} m inside their covering radii)",
                robot.links[k.link_a].name, robot.links[k.link_b].name, -k.distance
            ),
            (None, Some(k)) if k.distance < 0.0 => {
                let (body, obstacle) = world.describe(&k);
                format!(
                    "in collision with the scene: {body} and {obstacle} overlap by {:.4} m ({})",
                    -k.distance,
                    world.environment_model()
                )
            }
            _ => "a collision".into(),
        },
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use deft_core::embodiment::JointFailure;

    fn goal_at(robot: &Robot, q: &Joints, free_yaw: bool) -> PoseGoal {
        PoseGoal::new(Pose::from_transform(&robot.tcp(q)), 0.0, 0.0, free_yaw).unwrap()
    }

    #[test]
    fn reaches_a_pose_within_a_millimetre_and_picks_the_fastest() {
        let r = Robot::panda().unwrap();
        let w = CollisionWorld::new(&r);
        let e = Embodiment::nominal(&r.limits);
        let target = [0.5, -0.2, 0.3, -1.9, 0.2, 1.8, 0.4];
        let g = goal_at(&r, &target, false);
        let s = solve_pose_goal(&w, &e, &READY, &g, &PoseGoalConfig::default()).unwrap();
        let (dp, da) = g.errors(&r.tcp(&s.q));
        assert!(dp < 1e-3 && da < 0.01, "{dp} {da}");
        assert!(s.solutions >= 1 && s.seeds == 19);
        assert!((s.time - velocity_limited_time(&e, &READY, &s.q)).abs() < 1e-12);
        assert!(w.is_free(&s.q));
    }

    #[test]
    fn free_yaw_and_locked_joints() {
        let r = Robot::panda().unwrap();
        let w = CollisionWorld::new(&r);
        let e = Embodiment::from_failures(
            &[JointFailure::Locked {
                joint: 3,
                angle: -2.2,
            }],
            &r.limits,
        )
        .unwrap();
        let mut start = READY;
        start[3] = -2.2;
        let mut q = [0.4, 0.1, -0.2, -2.2, 0.1, 2.1, 1.5];
        let g = goal_at(&r, &q, true);
        let s = solve_pose_goal(&w, &e, &start, &g, &PoseGoalConfig::default()).unwrap();
        assert_eq!(s.q[3], -2.2);
        let (dp, da) = g.errors(&r.tcp(&s.q));
        assert!(dp < 1e-3 && da < 0.01, "{dp} {da}");
        // Free yaw: joint 7 need not turn to 1.5 (the yaw closest to the start's is taken).
        assert!((s.q[6] - start[6]).abs() < 0.5, "{:?}", s.q);
        // Outside ξ: the healthy arm reaches this pose with J4 at −1.2, the locked one does not.
        q[3] = -1.0;
        let g = goal_at(&r, &q, false);
        let err = solve_pose_goal(&w, &e, &start, &g, &PoseGoalConfig::default()).unwrap_err();
        assert!(matches!(err, PoseGoalError::OutsideLimits { .. }), "{err}");
        assert!(err.to_string().contains("outside ξ") && err.to_string().contains("pose position"));
    }

    #[test]
    fn refusals_say_why() {
        let r = Robot::panda().unwrap();
        let w = CollisionWorld::new(&r);
        let e = Embodiment::nominal(&r.limits);
        let far = PoseGoal::new(
            Pose::new([2.0, 0.0, 0.5], [1.0, 0.0, 0.0, 0.0]).unwrap(),
            0.0,
            0.0,
            false,
        )
        .unwrap();
        let cfg = PoseGoalConfig {
            random_seeds: 4,
            ..Default::default()
        };
        let err = solve_pose_goal(&w, &e, &READY, &far, &cfg).unwrap_err();
        assert!(matches!(err, PoseGoalError::OutOfReach { .. }), "{err}");
        assert!(
            err.to_string().contains("(2.0000, 0.0000, 0.5000)"),
            "{err}"
        );
        // Below the floor, TCP pointing down: the solutions put the hand under z = 0.
        let low = PoseGoal::new(
            Pose::from_transform(&ik::level_pose([0.5, 0.0, -0.05], 0.0)),
            0.0,
            0.0,
            true,
        )
        .unwrap();
        let err = solve_pose_goal(&w, &e, &READY, &low, &cfg).unwrap_err();
        assert!(matches!(err, PoseGoalError::InCollision { .. }), "{err}");
        assert!(err.to_string().contains("floor"), "{err}");
        assert!(matches!(
            PoseGoal::new(Pose::IDENTITY, 0.2, 0.0, false),
            Err(PoseGoalToleranceError::OutOfRange {
                field: "position_tolerance",
                ..
            })
        ));
    }

    #[test]
    fn one_sided_joints_move_their_way_only() {
        let r = Robot::panda().unwrap();
        let w = CollisionWorld::new(&r);
        let e = Embodiment::from_failures(
            &[JointFailure::VelocityRange {
                joint: 0,
                min: 0.0,
                max: 1.0,
            }],
            &r.limits,
        )
        .unwrap();
        let q = [0.6, -0.2, 0.1, -2.0, 0.1, 1.9, 0.8];
        let s =
            solve_pose_goal(&w, &e, &READY, &goal_at(&r, &q, false), &Default::default()).unwrap();
        assert!(s.q[0] >= READY[0]);
        assert!(velocity_limited_time(&e, &READY, &[-1.0; 7]).is_infinite());
    }
}
