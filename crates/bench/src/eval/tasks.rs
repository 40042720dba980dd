//! Tasks as sequences: the paper's real-robot tasks (Table II) `drawer` and `erasing` as
//! [`Sequence`]s with randomised handle and board poses at the presets' failures, planned by
//! [`plan_sequence`] and every segment re-validated on its own (a fresh [`Validator`] on the span of
//! the joined trajectory, against a problem from the span's first to its last point with the
//! segment's task). `deft eval tasks --preset drawer --instances N` runs it.
//!
//! - **drawer** (preset `drawer`, every joint's range reduced): reach the handle (a TCP pose, hold
//!   0.5 s: grasp), pull it 10–20 cm horizontally toward the base at the handle's height and
//!   orientation (constrained, hold 0.5 s: release), retreat 8 cm up, back home.
//! - **erasing** (preset `erasing`, J4 locked at −2.59): reach the board (a level TCP pose, hold
//!   0.3 s), wipe along a horizontal stroke, back, and again (three constrained strokes), retreat home (at a fixed
//!   orientation the locked elbow leaves little room to lift).
//!
//! Instances are drawn from a seed: the handle (board) pose is the TCP pose of a random collision-free
//! configuration inside ξ (for erasing projected onto a level pose) at a height in [0.15, 0.7] m; a
//! draw is kept when the pull (wipe) line is reachable from that configuration ([`line_reachable`]:
//! IK continuation every centimetre under ξ, collision free) and, for the drawer, the retreat pose
//! has an IK solution (the count of draws rejected so is reported). A drawer pull is 10–20 cm long;
//! an erasing stroke is the longest of 15, 10 and 5 cm along one of 12 directions (random offset)
//! whose line is reachable (at a fixed height and orientation the erasing ξ leaves a small patch of
//! board). Home is the ready pose clamped into ξ.

use deft_classical::ik::{IkConfig, project_to_level};
use deft_classical::pose_goal::{PoseGoal, PoseGoalConfig, follow_line, solve_pose_goal};
use deft_core::embodiment::Embodiment;
use deft_core::pose::Pose;
use deft_core::problem::{Problem, Task};
use deft_core::robot::{CollisionWorld, DOF, Joints, Obstacles, Robot, Transform};
use deft_core::validate::Validator;
use deft_planning::sequence::{Segment, Sequence, SequenceOutcome, plan_sequence};
use deft_planning::{Goal, PlanOptions, Planner};
use nalgebra::{Translation3, Vector3};
use rand::{RngExt, SeedableRng};
use serde::Serialize;

use super::task_instance::{Instance, TaskError, home, random_inside};

/// A task of Table II.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum TaskKind {
    Drawer,
    Erasing,
    PickPlace,
}

impl TaskKind {
    /// The task of a preset name (`drawer`, `erasing`); `None` for the other presets.
    pub fn from_preset(name: &str) -> Option<TaskKind> {
        match name {
            "drawer" => Some(TaskKind::Drawer),
            "erasing" => Some(TaskKind::Erasing),
            "pick_place" => Some(TaskKind::PickPlace),
            _ => None,
        }
    }

    pub fn name(self) -> &'static str {
        match self {
            TaskKind::Drawer => "drawer",
            TaskKind::Erasing => "erasing",
            TaskKind::PickPlace => "pick_place",
        }
    }

    /// The segments' names, in order.
    pub fn segment_names(self) -> &'static [&'static str] {
        match self {
            TaskKind::Drawer => &["reach", "pull", "retreat", "home"],
            TaskKind::Erasing => &["reach", "wipe", "wipe_back", "wipe_again", "retreat"],
            TaskKind::PickPlace => super::pick_place::SEGMENT_NAMES,
        }
    }
}

/// Seconds each motion may take.
const SEGMENT_MAX_DURATION: f64 = 10.0;
/// Draws tried per instance before giving up.
const MAX_DRAWS: usize = 500;

fn pose_goal(t: &Transform) -> PoseGoal {
    PoseGoal {
        pose: Pose::from_transform(t),
        position_tolerance: deft_classical::pose_goal::DEFAULT_POSITION_TOLERANCE,
        orientation_tolerance: deft_classical::pose_goal::DEFAULT_ORIENTATION_TOLERANCE,
        free_yaw: false,
    }
}

fn shifted(t: &Transform, d: Vector3<f64>) -> Transform {
    Transform::from_parts(Translation3::from(t.translation.vector + d), t.rotation)
}

fn segment(goal: Goal, task: Task, hold_seconds: f64) -> Segment {
    Segment {
        goal,
        task,
        max_duration: SEGMENT_MAX_DURATION,
        hold_seconds,
        attached: Vec::new(),
    }
}

/// Whether the TCP line from `from` (reached at `q`) to `to` is reachable by IK continuation under
/// ξ ([`follow_line`], 1 cm steps, collision free): a property of the instance, not of a planner.
pub fn line_reachable(
    world: &CollisionWorld<'_>,
    e: &Embodiment,
    q: &Joints,
    _from: &Transform,
    to: &Transform,
) -> bool {
    follow_line(world, e, q, to, 0.01).is_some()
}

/// Draw instance `index` of a task under ξ (deterministic in `seed` and `index`).
pub fn instance(
    robot: &Robot,
    kind: TaskKind,
    e: &Embodiment,
    seed: u64,
    index: usize,
) -> Result<Instance, TaskError> {
    if kind == TaskKind::PickPlace {
        return super::pick_place::instance(robot, e, seed, index);
    }
    let world = CollisionWorld::new(robot);
    let start = home(e);
    if !world.is_free(&start) {
        return Err(TaskError::BadHome { task: kind.name() });
    }
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(crate::sampling::derive_seed(
        seed,
        0x7a5c,
        index as u64,
    ));
    let cfg = PoseGoalConfig {
        random_seeds: 4,
        classify: false,
        retry_seeds: 0,
        ..Default::default()
    };
    let reachable = |from: &Joints, t: &Transform| {
        solve_pose_goal(&world, e, from, &pose_goal(t), &cfg).is_ok()
    };
    for rejected in 0..MAX_DRAWS {
        let q = random_inside(e, &mut rng);
        let q = match kind {
            // (pick_place is drawn by its own module, above.)
            TaskKind::Drawer | TaskKind::PickPlace => q,
            TaskKind::Erasing => match project_to_level(robot, e, &q, &IkConfig::default()) {
                Ok(p) => p.q,
                Err(_) => continue,
            },
        };
        let t = robot.tcp(&q);
        if !(0.15..=0.7).contains(&t.translation.z) || !world.is_free(&q) {
            continue;
        }
        let (lift, far) = match kind {
            TaskKind::Drawer | TaskKind::PickPlace => {
                let h = Vector3::new(t.translation.x, t.translation.y, 0.0);
                if h.norm() < 0.2 {
                    continue;
                }
                let far = shifted(&t, -h / h.norm() * rng.random_range(0.10..=0.20));
                let up = shifted(&far, Vector3::new(0.0, 0.0, 0.08));
                if !line_reachable(&world, e, &q, &t, &far) || !reachable(&q, &up) {
                    continue;
                }
                (0.08, far)
            }
            TaskKind::Erasing => {
                // At a fixed height and orientation under the erasing ξ the reachable board is a
                // small patch: the longest stroke (of 15, 10, 5 cm) along one of 12 directions
                // (random offset) whose end and middle are reachable.
                let offset: f64 = rng.random_range(0.0..std::f64::consts::TAU);
                let stroke = [0.15, 0.10, 0.05].into_iter().find_map(|length| {
                    (0..12).find_map(|k| {
                        let a = offset + k as f64 * std::f64::consts::TAU / 12.0;
                        let d = Vector3::new(a.cos(), a.sin(), 0.0) * length;
                        let far = shifted(&t, d);
                        line_reachable(&world, e, &q, &t, &far).then_some(far)
                    })
                });
                let Some(far) = stroke else { continue };
                (0.0, far)
            }
        };
        let up = shifted(&far, Vector3::new(0.0, 0.0, lift));
        let pose = |t: &Transform| Goal::Pose(pose_goal(t));
        let segments = match kind {
            TaskKind::Drawer | TaskKind::PickPlace => vec![
                segment(pose(&t), Task::Unconstrained, 0.5),
                segment(pose(&far), Task::Constrained, 0.5),
                segment(pose(&up), Task::Unconstrained, 0.0),
                segment(Goal::Joints(start), Task::Unconstrained, 0.0),
            ],
            TaskKind::Erasing => vec![
                segment(pose(&t), Task::Unconstrained, 0.3),
                segment(pose(&far), Task::Constrained, 0.0),
                segment(pose(&t), Task::Constrained, 0.0),
                segment(pose(&far), Task::Constrained, 0.0),
                segment(Goal::Joints(start), Task::Unconstrained, 0.0),
            ],
        };
        return Ok(Instance {
            sequence: Sequence {
                start,
                embodiment: *e,
                obstacles: Obstacles::default(),
                segments,
            },
            target: Pose::from_transform(&t),
            rejected,
        });
    }
    Err(TaskError::NoInstance {
        task: kind.name(),
        draws: MAX_DRAWS,
    })
}

/// One segment's result in a task run.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct SegmentResult {
    pub name: &'static str,
    /// Planned with a valid trajectory and valid again when re-validated on its own.
    pub success: bool,
    pub planner: Option<String>,
    /// Duration of its motion, s.
    pub duration: f64,
    pub planning_s: f64,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub message: Option<String>,
}

/// One instance's result (one JSONL line of `deft eval tasks`).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct TaskResult {
    pub task: TaskKind,
    pub instance: usize,
    /// Every segment planned and re-validated, and the whole valid.
    pub success: bool,
    pub segments: Vec<SegmentResult>,
    /// Duration of the whole trajectory (holds included), s; 0 when nothing was planned.
    pub duration: f64,
    /// Planning the sequence, s (not drawing the instance).
    pub planning_s: f64,
    /// Drawing the instance (its reachability checks), s.
    pub draw_s: f64,
    pub rejected_draws: usize,
    pub target: deft_core::pose::PoseJson,
    /// Why not, when it failed: the failed segment's reason or the joined trajectory's failed check.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub message: Option<String>,
}

/// Re-validate each planned segment on its own span of the joined trajectory, among the scene and
/// that segment's attached objects.
pub fn revalidate(robot: &Robot, seq: &Sequence, out: &SequenceOutcome) -> Vec<bool> {
    let Some(t) = &out.trajectory else {
        return vec![false; out.segments.len()];
    };
    out.segments
        .iter()
        .zip(&seq.segments)
        .enumerate()
        .map(|(i, (s, spec))| {
            let world = CollisionWorld::with_obstacles(robot, &seq.segment_obstacles(i));
            let Ok(v) = Validator::with_world(world, Default::default()) else {
                return false;
            };
            if !s.found {
                return false;
            }
            if s.first_point == s.last_point {
                return true;
            }
            let (a, b) = (s.first_point, s.last_point);
            let t0 = t.times[a];
            let sub = |x: &Option<Vec<Joints>>| x.as_ref().map(|x| x[a..=b].to_vec());
            let piece = deft_core::Trajectory::new(
                t.times[a..=b].iter().map(|x| x - t0).collect(),
                t.positions[a..=b].to_vec(),
                sub(&t.velocities),
                sub(&t.accelerations),
            );
            let p = Problem::new(
                t.positions[a],
                t.positions[b],
                seq.embodiment,
                spec.task,
                spec.max_duration,
            );
            match (piece, p) {
                (Ok(piece), Ok(p)) => v.validate(&p, &piece).valid,
                _ => false,
            }
        })
        .collect()
}

/// Draw and plan instance `index`.
pub async fn run_instance(
    planner: &Planner,
    kind: TaskKind,
    e: &Embodiment,
    seed: u64,
    index: usize,
) -> Result<TaskResult, deft_planning::PlanError> {
    let t0 = std::time::Instant::now();
    let inst = instance(planner.robot(), kind, e, seed, index)
        .map_err(|err| deft_planning::PlanError::Internal(err.to_string()))?;
    let opts = PlanOptions {
        seed: crate::sampling::derive_seed(seed, 0x5e9, index as u64),
        ..PlanOptions::default()
    };
    let out = plan_sequence(planner, &inst.sequence, opts).await?;
    let again = revalidate(planner.robot(), &inst.sequence, &out);
    let names = kind.segment_names();
    let segments: Vec<SegmentResult> = (0..inst.sequence.segments.len())
        .map(|i| {
            let s = out.segments.get(i);
            SegmentResult {
                name: names.get(i).copied().unwrap_or("segment"),
                success: again.get(i).copied().unwrap_or(false),
                planner: s
                    .and_then(|s| s.outcome.as_ref())
                    .map(|o| o.planner.to_string()),
                duration: s.map_or(0.0, |s| s.end_time - s.start_time),
                planning_s: s.map_or(0.0, |s| s.planning_time.as_secs_f64()),
                message: s.and_then(|s| s.message.clone()),
            }
        })
        .collect();
    let success = out.found && segments.iter().all(|s| s.success);
    Ok(TaskResult {
        task: kind,
        instance: index,
        success,
        segments,
        duration: out.trajectory.as_ref().map_or(0.0, |t| t.duration()),
        planning_s: out.planning_time.as_secs_f64(),
        draw_s: (t0.elapsed() - out.planning_time).as_secs_f64(),
        rejected_draws: inst.rejected,
        target: (&inst.target).into(),
        message: out.message.clone(),
    })
}

/// Figures of a task run.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct TaskSummary {
    pub task: TaskKind,
    pub instances: usize,
    pub successes: usize,
    pub success_rate: f64,
    /// (segment name, success rate over the instances).
    pub per_segment: Vec<(String, f64)>,
    pub duration_mean_s: f64,
    pub duration_max_s: f64,
    pub planning_mean_s: f64,
    pub planning_p95_s: f64,
    pub planning_max_s: f64,
    pub rejected_draws: usize,
}

/// Summarise the results of one task.
pub fn summarize(kind: TaskKind, results: &[TaskResult]) -> TaskSummary {
    let n = results.len().max(1) as f64;
    let successes = results.iter().filter(|r| r.success).count();
    let per_segment = kind
        .segment_names()
        .iter()
        .enumerate()
        .map(|(i, name)| {
            let ok = results
                .iter()
                .filter(|r| r.segments.get(i).is_some_and(|s| s.success))
                .count();
            (name.to_string(), ok as f64 / n)
        })
        .collect();
    let ok: Vec<&TaskResult> = results.iter().filter(|r| r.success).collect();
    let mut planning: Vec<f64> = results.iter().map(|r| r.planning_s).collect();
    planning.sort_by(f64::total_cmp);
    let p95 = planning
        .get(((planning.len() as f64 * 0.95).ceil() as usize).saturating_sub(1))
        .copied()
        .unwrap_or(0.0);
    TaskSummary {
        task: kind,
        instances: results.len(),
        successes,
        success_rate: successes as f64 / n,
        per_segment,
        duration_mean_s: ok.iter().map(|r| r.duration).sum::<f64>() / ok.len().max(1) as f64,
        duration_max_s: ok.iter().map(|r| r.duration).fold(0.0, f64::max),
        planning_mean_s: planning.iter().sum::<f64>() / n,
        planning_p95_s: p95,
        planning_max_s: planning.last().copied().unwrap_or(0.0),
        rejected_draws: results.iter().map(|r| r.rejected_draws).sum(),
    }
}

const _: () = assert!(DOF == 7);

#[cfg(test)]
mod tests {
    use super::*;
    use std::sync::Arc;

    #[test]
    fn a_few_instances_of_each_task_succeed_and_revalidate() {
        let robot = Arc::new(Robot::panda().unwrap());
        let planner = Planner::new(robot.clone(), None);
        let rt = tokio::runtime::Builder::new_current_thread()
            .enable_all()
            .build()
            .unwrap();
        for kind in [TaskKind::Drawer, TaskKind::Erasing, TaskKind::PickPlace] {
            let e = crate::eval::presets::by_name(kind.name())
                .unwrap()
                .embodiment(&robot.limits)
                .unwrap();
            // pick_place: one instance (its draws and scene plans cost about 2 s).
            let n = if kind == TaskKind::PickPlace { 1 } else { 2 };
            let results: Vec<TaskResult> = (0..n)
                .map(|i| rt.block_on(run_instance(&planner, kind, &e, 3, i)).unwrap())
                .collect();
            for r in &results {
                assert!(r.success, "{kind:?} {r:#?}");
                assert_eq!(r.segments.len(), kind.segment_names().len());
                assert!(r.duration > 0.0);
            }
            let s = summarize(kind, &results);
            assert_eq!(s.success_rate, 1.0);
            assert!(s.per_segment.iter().all(|(_, rate)| *rate == 1.0));
            // Deterministic draws.
            let a = instance(&robot, kind, &e, 3, 1).unwrap();
            assert_eq!(a, instance(&robot, kind, &e, 3, 1).unwrap());
            if kind != TaskKind::Drawer {
                assert_eq!(a.sequence.start[3], -2.59);
            }
            if kind == TaskKind::PickPlace {
                // The part is held from the lift to the place, not before nor after.
                let held: Vec<bool> = a
                    .sequence
                    .segments
                    .iter()
                    .map(|s| !s.attached.is_empty())
                    .collect();
                assert_eq!(held, [false, false, true, true, true, false]);
                assert_eq!(a.sequence.obstacles.scene().unwrap().len(), 3);
            }
        }
    }
}
