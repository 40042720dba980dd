//! The `scene_collision` check: it trips on a crafted violation of each shape (and of an attached
//! object), passes a clean trajectory, and is absent without a scene.

use crate::pose::Pose;
use crate::problem::Task;
use crate::robot::{Joints, READY, lerp};
use crate::scene::{Attached, AttachedObject, CollisionObject, Scene, Shape};
use crate::trajectory::timing::min_jerk_rest_to_rest;
use crate::validate::*;
use std::sync::Arc;

/// READY turning joint 1 by 0.8 rad, 3 s, 64 points; the TCP position halfway.
fn sweep_motion(r: &Robot) -> (Problem, Trajectory, nalgebra::Vector3<f64>) {
    let mut goal = READY;
    goal[0] += 0.8;
    let t = min_jerk_rest_to_rest(&READY, &goal, 3.0, 64).unwrap();
    let p = Problem::nominal(r, READY, goal, Task::Unconstrained, 5.0).unwrap();
    let mid: Joints = lerp(&READY, &goal, 0.5);
    (p, t, r.tcp(&mid).translation.vector)
}

fn at(id: &str, p: [f64; 3], shape: Shape) -> CollisionObject {
    CollisionObject {
        id: id.into(),
        pose: Pose::new(p, [0.0, 0.0, 0.0, 1.0]).unwrap(),
        shape,
    }
}

fn validator<'r>(
    r: &'r Robot,
    objects: Vec<CollisionObject>,
    held: Vec<AttachedObject>,
) -> Validator<'r> {
    let scene = Arc::new(Scene::new(objects, 0.0).unwrap());
    let world = CollisionWorld::with_scene(r, Some(scene), Attached::new_all(held).unwrap());
    Validator::with_world(world, Tolerances::default()).unwrap()
}

#[test]
fn each_shape_in_the_path_trips_the_scene_check() {
    let r = Robot::panda().unwrap();
    let (p, t, mid) = sweep_motion(&r);
    let c = [mid.x, mid.y, mid.z];
    let shapes = [
        Shape::Box {
            size: [0.08, 0.08, 0.08],
        },
        Shape::Sphere { radius: 0.04 },
        Shape::Cylinder {
            radius: 0.04,
            height: 0.08,
        },
    ];
    for shape in shapes {
        let far = at("far", [-0.6, -0.6, 0.2], shape.clone());
        let v = validator(&r, vec![far, at("obstacle", c, shape.clone())], vec![]);
        let report = v.validate(&p, &t);
        let failed: Vec<_> = report.failures().map(|c| c.name).collect();
        assert_eq!(
            failed,
            [CheckKind::SceneCollision],
            "{shape:?}: {}",
            report.summary()
        );
        let check = report.check(CheckKind::SceneCollision).unwrap();
        assert!(check.worst < -0.01 && check.limit == 0.0, "{check:?}");
        let where_ = check.at.as_ref().unwrap();
        assert_eq!(where_.object.as_deref(), Some("obstacle"));
        assert!(where_.link.is_some() && where_.attached.is_none());
        // Around halfway (the deepest point is where a finger, not the TCP, is at the centre).
        let k = where_.waypoint.or(where_.segment).unwrap();
        assert!((20..=43).contains(&k), "{where_:?}");
        // The fast forms agree.
        assert!(!v.is_valid(&p, &t));
        assert_eq!(
            v.first_failure(&p, &t).unwrap().name,
            CheckKind::SceneCollision
        );
    }
}

#[test]
fn a_clean_trajectory_passes_and_no_scene_means_no_check() {
    let r = Robot::panda().unwrap();
    let (p, t, _) = sweep_motion(&r);
    let v = validator(
        &r,
        vec![at("far", [-0.6, -0.6, 0.2], Shape::Sphere { radius: 0.1 })],
        vec![],
    );
    let report = v.validate(&p, &t);
    assert!(report.valid, "{}", report.summary());
    let check = report.check(CheckKind::SceneCollision).unwrap();
    assert!(check.passed && check.worst > 0.3, "{check:?}");
    assert_eq!(check.at.as_ref().unwrap().object.as_deref(), Some("far"));
    assert!(v.is_valid(&p, &t));
    // The robot alone: the report has no scene check at all.
    let bare = Validator::new(&r).validate(&p, &t);
    assert!(bare.valid && bare.check(CheckKind::SceneCollision).is_none());
    assert_eq!(bare.checks.len() + 1, report.checks.len());
}

#[test]
fn an_attached_object_is_checked() {
    let r = Robot::panda().unwrap();
    let (p, t, mid) = sweep_motion(&r);
    // A rod 0.2 m long held along the TCP's z (down at READY), and a block whose top is 0.18 m below
    // the TCP halfway: the hand clears it, the rod does not.
    let rod = AttachedObject {
        id: "rod".into(),
        pose_in_tcp: Pose::new([0.0, 0.0, 0.1], [0.0, 0.0, 0.0, 1.0]).unwrap(),
        shape: Shape::Cylinder {
            radius: 0.02,
            height: 0.2,
        },
    };
    let block = at(
        "block",
        [mid.x, mid.y, mid.z - 0.18 - 0.05],
        Shape::Box {
            size: [0.1, 0.1, 0.1],
        },
    );
    let free = validator(&r, vec![block.clone()], vec![]).validate(&p, &t);
    assert!(free.valid, "{}", free.summary());
    let v = validator(&r, vec![block], vec![rod]);
    let report = v.validate(&p, &t);
    let check = report.check(CheckKind::SceneCollision).unwrap();
    assert!(!check.passed, "{}", report.summary());
    let where_ = check.at.as_ref().unwrap();
    assert_eq!(where_.attached.as_deref(), Some("rod"));
    assert_eq!(where_.object.as_deref(), Some("block"));
    assert!(!v.is_valid(&p, &t));
}
