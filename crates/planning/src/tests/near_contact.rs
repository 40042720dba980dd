//! Near contact with primitives: the environment check decides on the real surface (the
//! surface points with their covering radius), the covering spheres only prune. A hand a few
//! millimetres above a table top is accepted and planned; a millimetre of real overlap is refused
//! naming the link and the object; the fixed base a few centimetres from a table is accepted.

use crate::{BaselineConfig, check_endpoints, plan_baseline};
use deft_core::embodiment::Embodiment;
use deft_core::problem::{Problem, Task};
use deft_core::robot::{CollisionWorld, Joints, Obstacles, READY, Robot};
use deft_core::scene::Scene;
use deft_core::validate::Validator;
use std::sync::Arc;

/// The lowest point of the real surface (the surface points, no covering radius) of the links on the
/// last moving frame (link 7, the hand, the fingers) at `q`, and the link it is on.
fn lowest_point(r: &Robot, q: &Joints) -> (nalgebra::Point3<f64>, usize) {
    let s = r.surface().unwrap();
    let f = r.frames(q);
    let mut best = (nalgebra::Point3::new(0.0, 0.0, f64::INFINITY), 0);
    for (l, points) in s.links.iter().enumerate() {
        let Some(points) = points else { continue };
        if r.links[l].moving_frame != deft_core::robot::DOF {
            continue;
        }
        let pose = r.link_pose(&f, l);
        for p in points.points() {
            let w = pose * p;
            if w.z < best.0.z {
                best = (w, l);
            }
        }
    }
    best
}

fn scene_json(id: &str, center: [f64; 3], size: [f64; 3]) -> Arc<Scene> {
    let json = format!(
        r#"{{"objects": [{{"id": "{id}", "pose": {{"position": [{}, {}, {}], "orientation": [0, 0, 0, 1]}},
            "box": {{"size": [{}, {}, {}]}}}}]}}"#,
        center[0], center[1], center[2], size[0], size[1], size[2]
    );
    Arc::new(Scene::from_json(&json).unwrap())
}

/// A table whose top is `gap` below the lowest real point of the hand at READY (the hand hangs
/// lowest there), wide enough for READY turned about joint 1 by ±0.4 rad (which keeps every height).
fn table_below_hand(r: &Robot, gap: f64) -> (Arc<Scene>, usize) {
    let (low, link) = lowest_point(r, &READY);
    let top = low.z - gap;
    (
        scene_json("table", [low.x, low.y, top - 0.01], [0.3, 0.5, 0.02]),
        link,
    )
}

fn turned(dq0: f64) -> Joints {
    let mut q = READY;
    q[0] += dq0;
    q
}

/// The covering spheres alone (the broad phase's verdict without the surface points): the smallest distance of
/// any link's environment spheres to the scene.
fn covering_distance(world: &CollisionWorld, q: &Joints) -> f64 {
    let r = world.robot();
    let scene = world.scene().unwrap();
    let mut p = world.probe();
    p.set(q);
    let mut d = f64::INFINITY;
    for l in 0..r.links.len() {
        for s in p.environment_spheres(l).collect::<Vec<_>>() {
            for i in 0..scene.len() {
                d = d.min(scene.sphere_distance(i, &s.center, s.radius));
            }
        }
    }
    d
}

#[test]
fn the_hand_five_millimetres_above_a_table_is_accepted_and_planned() {
    let r = Robot::panda().unwrap();
    let (scene, _) = table_below_hand(&r, 0.005);
    let obstacles = Obstacles::new(Some(scene), vec![]);
    let world = CollisionWorld::with_obstacles(&r, &obstacles);
    let (start, goal) = (turned(-0.4), turned(0.4));
    // The covering spheres reach into the table: they alone would refuse it.
    let covering = covering_distance(&world, &start);
    assert!(covering < 0.0, "{covering}");
    assert!(!world.clone().covering_spheres_only().is_free(&start));
    // The real surface clears it by 5 mm less the covering radius (≤ 2.5 mm).
    let c = world.closest_scene_contact(&start).unwrap();
    assert!(c.distance > 0.002 && c.distance < 0.005, "{c:?}");
    let e = Embodiment::nominal(&r.limits);
    let problem = Problem::new(start, goal, e, Task::Unconstrained, 5.0).unwrap();
    check_endpoints(&world, &problem).unwrap();
    let plan = plan_baseline(&world, &problem, &BaselineConfig::default()).unwrap();
    let v = Validator::with_world(world.clone(), Default::default()).unwrap();
    let report = v.validate(&problem, &plan.trajectory);
    assert!(report.valid, "{}", report.summary());
    let scene_check = report
        .check(deft_core::validate::CheckKind::SceneCollision)
        .unwrap();
    assert!(
        scene_check.worst > 0.0 && scene_check.worst < 0.005,
        "{scene_check:?}"
    );
}

#[test]
fn a_millimetre_of_real_overlap_is_refused_naming_the_link_and_the_object() {
    let r = Robot::panda().unwrap();
    let (scene, link) = table_below_hand(&r, -0.001);
    let world = CollisionWorld::with_scene(&r, Some(scene), vec![]);
    let e = Embodiment::nominal(&r.limits);
    let problem = Problem::new(READY, turned(0.3), e, Task::Unconstrained, 5.0).unwrap();
    let err = check_endpoints(&world, &problem).unwrap_err().to_string();
    let name = &r.links[link].name;
    assert!(
        err.contains("in collision with the scene")
            && err.contains(name.as_str())
            && err.contains("object `table`")
            && err.contains("real surface panda-surface-v2"),
        "{err}"
    );
    // The depth is the real overlap plus at most the covering radius.
    let c = world.closest_scene_contact(&READY).unwrap();
    assert!(c.distance < -0.001 && c.distance > -0.0036, "{c:?}");
}

#[test]
fn the_base_three_centimetres_from_a_table_is_accepted() {
    let r = Robot::panda().unwrap();
    let s = r.surface().unwrap();
    let base = r.link_index("panda_link0").unwrap();
    let f = r.frames(&READY);
    let pose = r.link_pose(&f, base);
    // The base's real front (+x) face.
    let front = s.links[base]
        .as_ref()
        .unwrap()
        .points()
        .iter()
        .map(|p| (pose * p).x)
        .fold(f64::NEG_INFINITY, f64::max);
    // A low table in front of the base, 3 cm from its real surface, below the arm at READY.
    let near = front + 0.03;
    let scene = scene_json("table", [near + 0.2, 0.0, 0.05], [0.4, 0.6, 0.1]);
    let world = CollisionWorld::with_scene(&r, Some(scene), vec![]);
    // The base's single covering sphere (0.165 m) reaches into it.
    assert!(covering_distance(&world, &READY) < 0.0);
    let c = world.closest_scene_contact(&READY).unwrap();
    assert_eq!(c.link, Some(base), "{c:?}");
    assert!(c.distance > 0.025 && c.distance <= 0.03, "{c:?}");
    assert!(world.is_free(&READY));
    let e = Embodiment::nominal(&r.limits);
    let problem = Problem::new(READY, turned(0.5), e, Task::Unconstrained, 5.0).unwrap();
    check_endpoints(&world, &problem).unwrap();
    // The robot padding keeps its meaning on top of the real surface.
    let padded = r.with_robot_padding(0.04).unwrap();
    let w = CollisionWorld::with_scene(&padded, world.scene_arc().cloned(), vec![]);
    let d = w.closest_scene_contact(&READY).unwrap().distance;
    assert!((d - (c.distance - 0.04)).abs() < 1e-12, "{d}");
    assert!(!w.is_free(&READY));
}
