//! The `pick_place` task: a part picked from a table and placed beyond
//! a wall standing on it, under the paper's failure (preset `pick_place`: J4 locked at −2.59 rad).
//!
//! An instance is drawn from a seed: the pick pose is the level TCP pose (z-axis down) of a random
//! configuration inside ξ ([`project_to_level`]) at 0.12–0.5 m height; the place pose is 25–40 cm
//! away horizontally in a random direction, at the same height and orientation. The scene: a table
//! (a 4 cm box under both poses, its top 1.5 cm below the part's bottom: the margin of the part's
//! sphere cover) and a wall (4 cm thick, 10–20 cm wide, across the line at its middle, its top 2–8 cm
//! above the carried part's top, so that the straight carry at lift height collides). The part is a
//! 4 cm cube held centred at the TCP; it is not a scene object before the grasp (the fingers close
//! around it).
//!
//! The sequence (free-yaw pose goals, lift 10 cm): reach above the part; descend (hold 0.5 s:
//! grasp); lift, carry over or around the wall to above the place pose, descend (hold 0.5 s:
//! release) — these three holding the part ([`Segment::attached`]); retreat up without it. A draw is
//! kept when home is free in the scene and every pose has a collision-free IK solution in its
//! segment's world (rejected draws counted), a property of the instance, not of a planner.

use super::task_instance::{Instance, TaskError, home, random_inside};
use deft_classical::ik::{IkConfig, project_to_level};
use deft_classical::pose_goal::{
    DEFAULT_ORIENTATION_TOLERANCE, DEFAULT_POSITION_TOLERANCE, PoseGoal, PoseGoalConfig,
    solve_pose_goal,
};
use deft_core::embodiment::Embodiment;
use deft_core::pose::Pose;
use deft_core::problem::Task;
use deft_core::robot::{CollisionWorld, Obstacles, Robot, Transform};
use deft_core::scene::{Attached, AttachedObject, CollisionObject, Scene, Shape};
use deft_planning::Goal;
use deft_planning::sequence::{Segment, Sequence};
use nalgebra::{Rotation3, Translation3, Vector3};
use rand::{RngExt, SeedableRng};
use std::sync::Arc;

/// The segments' names, in order.
pub const SEGMENT_NAMES: &[&str] = &["reach", "descend", "lift", "carry", "place", "retreat"];

/// Edge of the cubic part, m.
pub const PART_SIZE: f64 = 0.04;
/// Height of the approach poses above the pick and place poses, m.
pub const LIFT: f64 = 0.08;
/// Largest tilt of the tool axis at the approach poses above the pick and place poses, rad: with J4
/// locked the level poses form a thin shell that a vertical lift leaves.
pub const APPROACH_TILT: f64 = 0.3;
/// Gap between the part's bottom and the table top, m (the part's sphere cover reaches up to
/// 0.73 cm below a 4 cm cube).
pub const TABLE_GAP: f64 = 0.015;
const TABLE_THICKNESS: f64 = 0.04;
const WALL_THICKNESS: f64 = 0.04;
/// Edge of the square table top under each pose, m.
const TABLE_SIZE: f64 = 0.16;
/// Place poses drawn per pick pose.
const PLACES_PER_PICK: usize = 20;
/// Seconds each motion may take.
const SEGMENT_MAX_DURATION: f64 = 10.0;
const MAX_DRAWS: usize = 2000;

/// The part held centred at the TCP.
pub fn part() -> Result<Vec<Attached>, deft_core::scene::SceneError> {
    Attached::new_all(vec![AttachedObject {
        id: "part".into(),
        pose_in_tcp: Pose::from_transform(&Transform::identity()),
        shape: Shape::Box {
            size: [PART_SIZE; 3],
        },
    }])
}

fn object(id: &str, center: Vector3<f64>, yaw: f64, size: [f64; 3]) -> CollisionObject {
    CollisionObject {
        id: id.into(),
        pose: Pose::from_transform(&Transform::from_parts(
            Translation3::from(center),
            Rotation3::from_axis_angle(&Vector3::z_axis(), yaw),
        )),
        shape: Shape::Box { size },
    }
}

fn up(t: &Transform, dz: f64) -> Transform {
    Transform::from_parts(
        Translation3::from(t.translation.vector + Vector3::new(0.0, 0.0, dz)),
        t.rotation,
    )
}

/// A free-yaw pose goal; an approach pose (`tilt`) may tilt the tool axis by up to
/// [`APPROACH_TILT`].
fn pose_goal(t: &Transform, tilt: bool) -> PoseGoal {
    PoseGoal {
        pose: Pose::from_transform(t),
        position_tolerance: DEFAULT_POSITION_TOLERANCE,
        orientation_tolerance: if tilt {
            APPROACH_TILT
        } else {
            DEFAULT_ORIENTATION_TOLERANCE
        },
        free_yaw: true,
    }
}

/// Draw instance `index` under ξ (deterministic in `seed` and `index`).
pub fn instance(
    robot: &Robot,
    e: &Embodiment,
    seed: u64,
    index: usize,
) -> Result<Instance, TaskError> {
    let task = "pick_place";
    let start = home(e);
    let held = part().map_err(|e| TaskError::BadPart {
        task,
        reason: e.to_string(),
    })?;
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(crate::sampling::derive_seed(
        seed,
        0x91c4,
        index as u64,
    ));
    let cfg = PoseGoalConfig {
        random_seeds: 8,
        classify: false,
        retry_seeds: 64,
        ..Default::default()
    };
    let bare = CollisionWorld::new(robot);
    if !bare.is_free(&start) {
        return Err(TaskError::BadHome { task });
    }
    // A level pose at 0.12–0.5 m whose approach pose has an IK solution (the robot alone).
    let level_pose = |rng: &mut rand_chacha::ChaCha8Rng| {
        let q = project_to_level(robot, e, &random_inside(e, rng), &IkConfig::default())
            .ok()?
            .q;
        let t = robot.tcp(&q);
        let ok = (0.12..=0.5).contains(&t.translation.z)
            && solve_pose_goal(&bare, e, &q, &pose_goal(&up(&t, LIFT), true), &cfg).is_ok();
        ok.then_some((q, t))
    };
    let mut rejected = 0;
    while rejected < MAX_DRAWS {
        rejected += 1;
        let Some((q_pick, pick)) = level_pose(&mut rng) else {
            continue;
        };
        // Places tried per pick.
        let Some((_, place)) = (0..PLACES_PER_PICK).find_map(|_| {
            let (q, t) = level_pose(&mut rng)?;
            let d = t.translation.vector - pick.translation.vector;
            (0.2..=0.45).contains(&d.xy().norm()).then_some((q, t))
        }) else {
            continue;
        };
        let objects = cell_objects(&pick, &place, &mut rng);
        let Ok(scene) = Scene::new(objects, 0.0) else {
            continue;
        };
        let obstacles = Obstacles::new(Some(Arc::new(scene)), Vec::new());
        let carrying = obstacles.holding(&held);
        let free = CollisionWorld::with_obstacles(robot, &obstacles);
        let with_part = CollisionWorld::with_obstacles(robot, &carrying);
        if !free.is_free(&start) {
            continue;
        }
        let reachable = |w: &CollisionWorld<'_>, (t, tilt): &(Transform, bool)| {
            solve_pose_goal(w, e, &q_pick, &pose_goal(t, *tilt), &cfg).is_ok()
        };
        let (above_pick, above_place) = ((up(&pick, LIFT), true), (up(&place, LIFT), true));
        let checks = [
            (&free, above_pick),
            (&free, (pick, false)),
            (&with_part, above_pick),
            (&with_part, above_place),
            (&with_part, (place, false)),
            (&free, above_place),
        ];
        if !checks.iter().all(|(w, t)| reachable(w, t)) {
            continue;
        }
        let segments = pick_place_segments(pick, place, above_pick, above_place, &held);
        return Ok(Instance {
            sequence: Sequence {
                start,
                embodiment: *e,
                obstacles,
                segments,
            },
            target: Pose::from_transform(&pick),
            rejected: rejected - 1,
        });
    }
    Err(TaskError::NoInstance {
        task,
        draws: MAX_DRAWS,
    })
}

/// The cell around a pick and a place: a table under each (its top a gap below the part) and a wall
/// between them, as high as the lifted part plus a drawn margin, of a drawn width (two draws of `rng`,
/// width then margin).
fn cell_objects(
    pick: &Transform,
    place: &Transform,
    rng: &mut rand_chacha::ChaCha8Rng,
) -> Vec<CollisionObject> {
    let (zp, zq) = (pick.translation.z, place.translation.z);
    let d = (place.translation.vector - pick.translation.vector).xy();
    let angle = d.y.atan2(d.x);
    let mid = 0.5 * (pick.translation.vector + place.translation.vector);
    let width: f64 = rng.random_range(0.10..=0.20);
    let over: f64 = rng.random_range(0.02..=0.08);
    let top = |z: f64| z - 0.5 * PART_SIZE - TABLE_GAP;
    let table = |id: &str, t: &Transform| {
        let c = t.translation.vector;
        object(
            id,
            Vector3::new(c.x, c.y, top(c.z) - 0.5 * TABLE_THICKNESS),
            angle,
            [TABLE_SIZE, TABLE_SIZE, TABLE_THICKNESS],
        )
    };
    let (bottom, wall_top) = (
        top(zp.min(zq)) - TABLE_THICKNESS,
        zp.max(zq) + LIFT + 0.5 * PART_SIZE + over,
    );
    let wall = object(
        "wall",
        Vector3::new(mid.x, mid.y, 0.5 * (bottom + wall_top)),
        angle,
        [WALL_THICKNESS, width, wall_top - bottom],
    );
    vec![table("pick_table", pick), table("place_table", place), wall]
}

/// The six segments of a pick and place: above the pick, down, up holding the part, above the place,
/// down holding it, up empty.
fn pick_place_segments(
    pick: Transform,
    place: Transform,
    above_pick: (Transform, bool),
    above_place: (Transform, bool),
    held: &[Attached],
) -> Vec<Segment> {
    let seg = |(t, tilt): (Transform, bool), hold_seconds: f64, attached: &[Attached]| Segment {
        goal: Goal::Pose(pose_goal(&t, tilt)),
        task: Task::Unconstrained,
        max_duration: SEGMENT_MAX_DURATION,
        hold_seconds,
        attached: attached.to_vec(),
    };
    vec![
        seg(above_pick, 0.0, &[]),
        seg((pick, false), 0.5, &[]),
        seg(above_pick, 0.0, held),
        seg(above_place, 0.0, held),
        seg((place, false), 0.5, held),
        seg(above_place, 0.0, &[]),
    ]
}
