//! The page's data: FK poses, objects, a failing check resolved to its state, size bound.

use super::*;
use deft_core::pose::Pose;
use deft_core::robot::{CollisionWorld, Joints, READY};
use deft_core::scene::{Attached, AttachedObject, CollisionObject, Scene};
use deft_core::trajectory::timing::min_jerk_rest_to_rest;
use deft_core::validate::{CheckKind, Location, Tolerances, Validator};
use std::sync::Arc;

/// READY turning joint 1 by 0.8 rad, 3 s, `n` points; the TCP position halfway.
fn sweep(r: &Robot, n: usize) -> (Problem, Trajectory, [f64; 3]) {
    let mut goal = READY;
    goal[0] += 0.8;
    let t = min_jerk_rest_to_rest(&READY, &goal, 3.0, n).unwrap();
    let p = Problem::nominal(r, READY, goal, Task::Unconstrained, 5.0).unwrap();
    let mid: Joints = lerp(&READY, &goal, 0.5);
    let c = r.tcp(&mid).translation;
    (p, t, [c.x, c.y, c.z])
}

fn object(id: &str, p: [f64; 3], shape: Shape) -> CollisionObject {
    CollisionObject {
        id: id.into(),
        pose: Pose::new(p, [0.0, 0.0, 0.0, 1.0]).unwrap(),
        shape,
    }
}

fn obstacles(objects: Vec<CollisionObject>) -> Obstacles {
    Obstacles::new(Some(Arc::new(Scene::new(objects, 0.0).unwrap())), vec![])
}

fn input<'a>(
    r: &'a Robot,
    t: &'a Trajectory,
    p: &'a Problem,
    o: &'a Obstacles,
    rep: Option<&'a Report>,
) -> ViewInput<'a> {
    ViewInput {
        robot: r,
        trajectory: t,
        problem: Some(p),
        obstacles: o,
        report: rep,
        goal_pose: None,
        title: "test".into(),
    }
}

#[test]
fn states_are_the_fk_link_poses_and_the_surface_is_subsampled() {
    let r = Robot::panda().unwrap();
    let (p, t, _) = sweep(&r, 16);
    let o = Obstacles::default();
    let d = ViewData::new(&input(&r, &t, &p, &o, None)).unwrap();
    assert_eq!(d.links.len(), 11, "every link with surface points");
    let total: usize = d.links.iter().map(|l| l.points_mm.len() / 3).sum();
    assert!((2000..=MAX_POINTS).contains(&total), "{total} points");
    assert_eq!(d.states.len(), 16);
    assert!(
        d.states.iter().all(|s| s.len() == 7 * (d.links.len() + 1)),
        "links + TCP"
    );
    let tcp = pose7(&r.tcp(&t.positions[5]));
    assert_eq!(&d.states[5][7 * d.links.len()..], &tcp);
    assert_eq!(d.times.len(), 16);
    for (k, q) in t.positions.iter().enumerate() {
        let frames = r.frames(q);
        for (l, link) in d.links.iter().enumerate() {
            let idx = r.link_index(&link.name).unwrap();
            let want = r.link_pose(&frames, idx);
            let got = &d.states[k][7 * l..7 * l + 7];
            let pos = nalgebra::Vector3::new(got[0], got[1], got[2]);
            assert!(
                (pos - want.translation.vector).norm() < 1e-4,
                "{k} {}",
                link.name
            );
            let q = UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(
                got[6], got[3], got[4], got[5],
            ));
            let wq = UnitQuaternion::from_rotation_matrix(&want.rotation);
            assert!(q.angle_to(&wq) < 1e-4, "{k} {}", link.name);
        }
    }
    // The TCP path: 4 samples per segment and the last waypoint, starting at the start's TCP.
    assert_eq!(d.tcp_path.len(), 3 * (15 * PATH_STEPS + 1));
    let s = r.tcp(&READY).translation;
    assert!((d.tcp_path[0] - s.x).abs() < 1e-4 && (d.tcp_path[2] - s.z).abs() < 1e-4);
    assert!(d.constraint.is_none() && d.objects.is_empty() && d.checks.is_empty());
    // The subsampled points lie on the arm: every one within 1 cm of a real surface point.
    let surface = r.surface().unwrap();
    for (l, link) in d.links.iter().enumerate().step_by(3) {
        let pts = surface.links[r.link_index(&link.name).unwrap()]
            .as_ref()
            .unwrap()
            .points();
        for c in link.points_mm.chunks_exact(3).step_by(25) {
            let v = Point3::new(c[0] as f64, c[1] as f64, c[2] as f64) * 1e-3;
            let near = pts.iter().map(|p| (p - v).norm()).fold(f64::MAX, f64::min);
            assert!(near < 1e-3, "link {l}: {near}");
        }
    }
}

#[test]
fn objects_and_the_constraint_are_drawn_as_given() {
    let r = Robot::panda().unwrap();
    let (mut p, t, _) = sweep(&r, 8);
    p.task = Task::Constrained;
    let o = obstacles(vec![
        object(
            "table",
            [0.5, 0.0, 0.2],
            Shape::Box {
                size: [0.4, 0.6, 0.02],
            },
        ),
        object("ball", [0.3, 0.3, 0.5], Shape::Sphere { radius: 0.05 }),
        object(
            "post",
            [-0.3, 0.3, 0.3],
            Shape::Cylinder {
                radius: 0.03,
                height: 0.6,
            },
        ),
        object(
            "bowl",
            [0.0, 0.5, 0.3],
            Shape::Mesh(Arc::new(
                deft_core::scene::Mesh::uv_sphere(0.05, 6, 8).unwrap(),
            )),
        ),
    ]);
    let d = ViewData::new(&input(&r, &t, &p, &o, None)).unwrap();
    let ids: Vec<&str> = d.objects.iter().map(|o| o.id.as_str()).collect();
    assert_eq!(ids, ["table", "ball", "post", "bowl"]);
    assert_eq!(d.objects[0].pose, [0.5, 0.0, 0.2, 0.0, 0.0, 0.0, 1.0]);
    assert_eq!(
        d.objects[0].shape,
        ShapeView::Box {
            size: [0.4, 0.6, 0.02]
        }
    );
    let json = serde_json::to_value(&d.objects[3]).unwrap();
    assert_eq!(json["kind"], "mesh");
    let mesh = deft_core::scene::Mesh::uv_sphere(0.05, 6, 8).unwrap();
    assert_eq!(
        json["vertices"].as_array().unwrap().len(),
        3 * mesh.vertices().len()
    );
    assert_eq!(
        json["triangles"].as_array().unwrap().len(),
        3 * mesh.triangles().len()
    );
    let json = serde_json::to_value(&d.objects[2]).unwrap();
    assert_eq!(json["kind"], "cylinder");
    assert_eq!(json["height"], 0.6);
    let c = d.constraint.unwrap();
    let s = r.tcp(&p.start).translation;
    let g = r.tcp(&p.goal).translation;
    assert!((c.z - s.z).abs() < 1e-4);
    assert!((c.a[0] - s.x).abs() < 1e-4 && (c.b[1] - g.y).abs() < 1e-4);
}

#[test]
fn a_failing_scene_check_shows_its_object_link_and_state() {
    let r = Robot::panda().unwrap();
    let (p, t, mid) = sweep(&r, 64);
    let o = obstacles(vec![
        object("far", [-0.6, -0.6, 0.2], Shape::Sphere { radius: 0.04 }),
        object(
            "board2",
            mid,
            Shape::Box {
                size: [0.08, 0.08, 0.08],
            },
        ),
    ]);
    let world = CollisionWorld::with_obstacles(&r, &o);
    let rep = Validator::with_world(world, Tolerances::default())
        .unwrap()
        .validate(&p, &t);
    assert!(!rep.valid);
    let d = ViewData::new(&input(&r, &t, &p, &o, Some(&rep))).unwrap();
    assert_eq!(d.valid, Some(false));
    let c = d
        .checks
        .iter()
        .find(|c| c.check.name == CheckKind::SceneCollision)
        .unwrap();
    assert!(!c.check.passed);
    assert_eq!(c.objects, ["board2"]);
    let at = c.check.at.as_ref().unwrap();
    assert_eq!(c.links, [at.link.clone().unwrap()]);
    let w = c.waypoint.unwrap();
    assert!((20..=43).contains(&w), "{w}");
    // The state drawn is the failing configuration: the named link is inside the box there.
    let s = c.state.unwrap();
    let link = r.link_index(&c.links[0]).unwrap();
    let q = match (at.waypoint, at.segment) {
        (Some(k), _) => t.positions[k],
        (None, Some(k)) => lerp(&t.positions[k], &t.positions[k + 1], at.fraction.unwrap()),
        _ => unreachable!(),
    };
    let want = pose7(&r.link_pose(&r.frames(&q), link));
    let l = d.links.iter().position(|l| l.name == c.links[0]).unwrap();
    assert_eq!(&d.states[s][7 * l..7 * l + 7], &want);
    let inside = d
        .arm_points(s)
        .iter()
        .filter(|p| (0..3).all(|i| (p[i] - mid[i]).abs() < 0.04))
        .count();
    assert!(
        inside > 0,
        "the arm reaches into board2 at the failing state"
    );
    // Passed checks carry no highlight; the page data says where to go for each failure.
    for c in d.checks.iter().filter(|c| c.check.passed) {
        assert!(c.objects.is_empty());
    }
}

#[test]
fn segment_locations_get_their_own_interpolated_state_and_joints_their_link() {
    let r = Robot::panda().unwrap();
    let (p, t, _) = sweep(&r, 10);
    let o = Obstacles::default();
    let mut rep = Validator::new(&r).validate(&p, &t);
    rep.checks[0].passed = false;
    rep.checks[0].at = Some(Location {
        segment: Some(4),
        fraction: Some(0.75),
        links: Some(["panda_link5".into(), "panda_hand".into()]),
        ..Location::default()
    });
    rep.checks[1].passed = false;
    rep.checks[1].at = Some(Location {
        waypoint: Some(7),
        joint: Some(3),
        ..Location::default()
    });
    let d = ViewData::new(&input(&r, &t, &p, &o, Some(&rep))).unwrap();
    // After the 10 waypoints, one interpolated state per check located on a segment.
    let c = &d.checks[0];
    let s = c.state.unwrap();
    assert!(s >= 10 && s < d.states.len());
    assert_eq!(c.waypoint, Some(5));
    assert_eq!(c.links, ["panda_link5", "panda_hand"]);
    assert_eq!(d.state_labels[s], "segment 4 + 0.75");
    let q = lerp(&t.positions[4], &t.positions[5], 0.75);
    let hand = r.link_index("panda_hand").unwrap();
    let l = d.links.iter().position(|l| l.name == "panda_hand").unwrap();
    assert_eq!(
        &d.states[s][7 * l..7 * l + 7],
        &pose7(&r.link_pose(&r.frames(&q), hand))
    );
    assert_eq!(d.checks[1].links, ["panda_link4"], "joint 3 moves link 4");
    assert_eq!(d.checks[1].state, Some(7));
}

#[test]
fn the_page_is_self_contained_and_small() {
    let r = Robot::panda().unwrap();
    let (p, t, _) = sweep(&r, 64);
    // 50 objects, every kind.
    let objects: Vec<_> = (0..50)
        .map(|i| {
            let x = -0.8 + 0.035 * i as f64;
            let shape = match i % 3 {
                0 => Shape::Box {
                    size: [0.05, 0.05, 0.05],
                },
                1 => Shape::Sphere { radius: 0.03 },
                _ => Shape::Cylinder {
                    radius: 0.02,
                    height: 0.1,
                },
            };
            object(&format!("object-{i}</script>"), [x, -0.7, 0.1], shape)
        })
        .collect();
    let o = obstacles(objects);
    let world = CollisionWorld::with_obstacles(&r, &o);
    let rep = Validator::with_world(world, Tolerances::default())
        .unwrap()
        .validate(&p, &t);
    let d = ViewData::new(&input(&r, &t, &p, &o, Some(&rep))).unwrap();
    let html = render_html(&d).unwrap();
    assert!(html.len() < 3_000_000, "{} bytes", html.len());
    assert!(html.len() > 690_000, "three.js is inlined");
    // One script element closes per opening: ids cannot close the data element.
    assert_eq!(
        html.matches("<script").count(),
        html.matches("</script>").count()
    );
    assert_eq!(html.matches("</script>").count(), 4);
    assert!(html.contains("globalThis.THREE={"));
    assert!(html.contains("WebGLRenderer:"));
    assert!(!html.contains("/*@DATA@*/") && !html.contains("/*@THREE@*/"));
    // No URL a browser would fetch: the only one is an XML namespace inside three.js.
    let urls: Vec<&str> = ["http://", "https://"]
        .iter()
        .flat_map(|s| html.match_indices(s))
        .map(|(i, _)| &html[i..(i + 40).min(html.len())])
        .collect();
    assert_eq!(urls.len(), 1, "{urls:?}");
    assert!(
        urls[0].starts_with("http://www.w3.org/1999/xhtml"),
        "{urls:?}"
    );
    assert!(html.contains("default-src 'none'"));
    // The data parses back.
    let start = html.find(r#"id="deft-data">"#).unwrap() + r#"id="deft-data">"#.len();
    let end = start + html[start..].find("</script>").unwrap();
    let v: serde_json::Value = serde_json::from_str(&html[start..end]).unwrap();
    assert_eq!(v["objects"].as_array().unwrap().len(), 50);
    assert_eq!(v["objects"][0]["id"], "object-0</script>");
    assert_eq!(v["three"], THREE_VERSION);
}

#[test]
fn held_objects_hang_from_the_tcp_and_are_highlighted_when_they_touch() {
    let r = Robot::panda().unwrap();
    let (p, t, mid) = sweep(&r, 32);
    let held = AttachedObject {
        id: "part".into(),
        pose_in_tcp: Pose::new([0.0, 0.0, 0.05], [0.0, 0.0, 0.0, 1.0]).unwrap(),
        shape: Shape::Box {
            size: [0.04, 0.04, 0.06],
        },
    };
    // A thin plate just below the TCP's path halfway: the part hits it first.
    let scene = Scene::new(
        vec![object(
            "plate",
            [mid[0], mid[1], mid[2] - 0.08],
            Shape::Box {
                size: [0.3, 0.3, 0.01],
            },
        )],
        0.0,
    )
    .unwrap();
    let o = Obstacles::new(
        Some(Arc::new(scene)),
        Attached::new_all(vec![held]).unwrap(),
    );
    let world = CollisionWorld::with_obstacles(&r, &o);
    let rep = Validator::with_world(world, Tolerances::default())
        .unwrap()
        .validate(&p, &t);
    let d = ViewData::new(&input(&r, &t, &p, &o, Some(&rep))).unwrap();
    assert_eq!(d.attached.len(), 1);
    assert_eq!(d.attached[0].id, "part");
    assert_eq!(d.attached[0].pose, [0.0, 0.0, 0.05, 0.0, 0.0, 0.0, 1.0]);
    let c = d
        .checks
        .iter()
        .find(|c| c.check.name == CheckKind::SceneCollision)
        .unwrap();
    if let Some(a) = c.check.at.as_ref().and_then(|a| a.attached.clone()) {
        assert!(c.objects.contains(&a), "{:?}", c.objects);
    }
    assert!(c.objects.contains(&"plate".to_string()), "{:?}", c);
}
