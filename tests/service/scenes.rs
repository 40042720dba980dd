//! Stored scenes over real gRPC against in-process servers with the tiny fixture model
//! (real ONNX Runtime): PutScene / GetScene / ListScenes / DeleteScene with versions, Plan and
//! Validate by `scene_id` (the answer names the version; the stored objects are avoided / checked),
//! unknown ids and the limits, concurrent puts and plans that never see a half-written scene, and a
//! restart on the same `--scene-dir`.

use crate::common::*;
use deft::service::pb;
use std::collections::HashMap;
use std::sync::{Arc, Mutex};
use tonic::Code;

fn cube(id: &str, p: [f64; 3], size: f64) -> pb::CollisionObject {
    pb::CollisionObject {
        id: id.into(),
        pose: Some(pb::Pose {
            position: p.to_vec(),
            orientation: vec![0.0, 0.0, 0.0, 1.0],
        }),
        shape: Some(pb::collision_object::Shape::Box(pb::Box {
            size: vec![size; 3],
        })),
    }
}

fn scene(objects: Vec<pb::CollisionObject>) -> Option<pb::Scene> {
    Some(pb::Scene {
        objects,
        padding: 0.0,
    })
}

fn put(id: &str, s: Option<pb::Scene>) -> pb::PutSceneRequest {
    pb::PutSceneRequest {
        id: id.into(),
        scene: s,
    }
}

fn validate_in(scene_id: &str, inline: Option<pb::Scene>) -> pb::ValidateRequest {
    let mut p = problem(pb::Task::Unconstrained);
    p.scene_id = scene_id.into();
    p.scene = inline;
    validate_request(p, line(50, 10.0))
}

/// The TCP position of START → GOAL at `t` (where the straight line passes).
fn on_line(t: f64) -> [f64; 3] {
    let v = robot()
        .tcp(&deft::robot::lerp(&START, &GOAL, t))
        .translation
        .vector;
    [v.x, v.y, v.z]
}

#[tokio::test]
async fn stored_scenes_round_trip_with_versions_and_limits() {
    let robot = robot();
    let (loader, _) = ort_loader(robot.clone(), 8, 16);
    let server = start(config(), robot.clone(), loader).await;
    let mut c = planner(&server).await;
    // The store answers while the model loads.
    let r = c
        .put_scene(put(
            "table",
            scene(vec![cube("top", [0.5, 0.0, -0.3], 0.4)]),
        ))
        .await
        .unwrap()
        .into_inner();
    assert_eq!((r.id.as_str(), r.version, r.objects), ("table", 1, 1));
    let two = scene(vec![
        cube("top", [0.5, 0.0, -0.3], 0.4),
        cube("leg", [0.5, 0.3, -0.6], 0.1),
    ]);
    let r = c.put_scene(put("table", two.clone())).await.unwrap();
    assert_eq!((r.get_ref().version, r.get_ref().objects), (2, 2));
    c.put_scene(put("empty", None)).await.unwrap();
    let g = c
        .get_scene(pb::GetSceneRequest { id: "table".into() })
        .await
        .unwrap()
        .into_inner();
    assert_eq!((g.version, g.scene), (2, two.clone()));
    let l = c
        .list_scenes(pb::ListScenesRequest {})
        .await
        .unwrap()
        .into_inner();
    let listed: Vec<_> = l
        .scenes
        .iter()
        .map(|s| (s.id.as_str(), s.version, s.objects))
        .collect();
    assert_eq!(listed, [("empty", 1, 0), ("table", 2, 2)]);
    let d = c
        .delete_scene(pb::DeleteSceneRequest { id: "table".into() })
        .await
        .unwrap()
        .into_inner();
    assert_eq!((d.id.as_str(), d.version), ("table", 2));
    for e in [
        c.get_scene(pb::GetSceneRequest { id: "table".into() })
            .await
            .unwrap_err(),
        c.delete_scene(pb::DeleteSceneRequest { id: "table".into() })
            .await
            .unwrap_err(),
    ] {
        assert_eq!(e.code(), Code::NotFound, "{e:?}");
        assert!(e.message().contains("`table`"), "{}", e.message());
    }
    // A deleted id starts again at 1.
    let r = c.put_scene(put("table", two.clone())).await.unwrap();
    assert_eq!(r.get_ref().version, 1);

    // Limits: ids (a file name: no separators, no leading dot), objects, shapes, the store's size.
    for bad in ["", "../etc", "a/b", ".hidden", "sp ace", &"x".repeat(129)] {
        let e = c.put_scene(put(bad, None)).await.unwrap_err();
        assert_eq!(e.code(), Code::InvalidArgument, "{bad:?}");
        assert_eq!(violated_fields(&e), ["id"], "{bad:?}");
        let e = c
            .get_scene(pb::GetSceneRequest { id: bad.into() })
            .await
            .unwrap_err();
        assert_eq!(
            (e.code(), violated_fields(&e)),
            (Code::InvalidArgument, vec!["id".to_string()])
        );
    }
    let many = (0..257)
        .map(|i| cube(&format!("b{i}"), [0.5, 0.0, -1.0 - 0.01 * i as f64], 0.01))
        .collect();
    let e = c.put_scene(put("many", scene(many))).await.unwrap_err();
    assert_eq!(violated_fields(&e), ["scene.objects"]);
    let e = c
        .put_scene(put(
            "flat",
            scene(vec![cube("flat", [0.5, 0.0, -0.3], 0.0)]),
        ))
        .await
        .unwrap_err();
    assert_eq!(violated_fields(&e), ["scene.objects[0].box.size[0]"]);
    let stored = 2; // "empty" and "table"
    for i in 0..(deft::scene::MAX_STORED - stored) {
        c.put_scene(put(&format!("s{i}"), None)).await.unwrap();
    }
    let e = c.put_scene(put("one-too-many", None)).await.unwrap_err();
    assert_eq!(violated_fields(&e), ["id"]);
    assert!(e.message().contains("at most 1024"), "{}", e.message());
    // A new version of a stored id still goes in.
    let r = c.put_scene(put("empty", None)).await.unwrap();
    assert_eq!(r.get_ref().version, 2);
    server.begin_shutdown();
}

#[tokio::test]
async fn plan_and_validate_by_scene_id_name_the_version_and_see_the_objects() {
    let robot = robot();
    let (loader, _) = ort_loader(robot.clone(), 8, 16);
    let server = start(config(), robot.clone(), loader).await;
    wait_serving(&server).await;
    let mut c = planner(&server).await;
    c.put_scene(put("cell", scene(vec![cube("far", [-0.8, 0.8, 0.5], 0.1)])))
        .await
        .unwrap();
    // Version 2: a crate on the straight START → GOAL motion.
    let crate_on_line = cube("crate", on_line(0.5), 0.08);
    c.put_scene(put("cell", scene(vec![crate_on_line.clone()])))
        .await
        .unwrap();
    let mut req = plan_request(pb::Task::Unconstrained, 2, 3);
    req.problem.as_mut().unwrap().scene_id = "cell".into();
    req.options.as_mut().unwrap().planner = pb::PlannerChoice::PlannerRrtConnect as i32;
    let r = c.plan(req.clone()).await.unwrap().into_inner();
    assert_eq!(r.status, pb::PlanStatus::Found as i32, "{}", r.message);
    assert_eq!((r.scene_id.as_str(), r.scene_version), ("cell", 2));
    let report = r.report.unwrap();
    let sc = report_check(&report, "scene_collision");
    assert!(sc.passed && sc.object == "crate", "{sc:?}");
    // The straight line drives through the stored crate.
    let v = c
        .validate(validate_in("cell", None))
        .await
        .unwrap()
        .into_inner();
    assert_eq!((v.scene_id.as_str(), v.scene_version), ("cell", 2));
    let sc = report_check(v.report.as_ref().unwrap(), "scene_collision");
    assert!(
        !sc.passed && sc.worst < 0.0 && sc.object == "crate",
        "{sc:?}"
    );
    // Stored + inline: both are checked (the inline crate is the worst now that the stored one is far).
    c.put_scene(put("cell", scene(vec![cube("far", [-0.8, 0.8, 0.5], 0.1)])))
        .await
        .unwrap();
    let v = c
        .validate(validate_in("cell", scene(vec![crate_on_line.clone()])))
        .await
        .unwrap()
        .into_inner();
    assert_eq!(v.scene_version, 3);
    let sc = report_check(v.report.as_ref().unwrap(), "scene_collision");
    assert!(!sc.passed && sc.object == "crate", "{sc:?}");
    // An inline id clashing with a stored one names `problem.scene`.
    let e = c
        .validate(validate_in(
            "cell",
            scene(vec![cube("far", [0.0, 0.9, 0.5], 0.1)]),
        ))
        .await
        .unwrap_err();
    assert_eq!(violated_fields(&e), ["problem.scene"]);
    // A start inside a stored object: refused naming the link and the object.
    let start_tcp = robot.tcp(&START).translation.vector;
    c.put_scene(put(
        "post",
        scene(vec![cube(
            "post",
            [start_tcp.x, start_tcp.y, start_tcp.z],
            0.12,
        )]),
    ))
    .await
    .unwrap();
    let mut inside = req.clone();
    inside.problem.as_mut().unwrap().scene_id = "post".into();
    let e = c.plan(inside).await.unwrap_err();
    assert_eq!(violated_fields(&e), ["problem.start"]);
    assert!(
        e.message().contains("object `post`") && e.message().contains("panda_"),
        "{}",
        e.message()
    );
    // Unknown ids: INVALID_ARGUMENT naming problem.scene_id, for Plan and Validate.
    let mut unknown = req.clone();
    unknown.problem.as_mut().unwrap().scene_id = "nope".into();
    let e = c.plan(unknown).await.unwrap_err();
    assert_eq!(
        (e.code(), violated_fields(&e)),
        (Code::InvalidArgument, vec!["problem.scene_id".to_string()])
    );
    let e = c.validate(validate_in("nope", None)).await.unwrap_err();
    assert_eq!(violated_fields(&e), ["problem.scene_id"]);
    // No scene_id: no version.
    let r = c
        .plan(plan_request(pb::Task::Unconstrained, 2, 3))
        .await
        .unwrap()
        .into_inner();
    assert_eq!((r.scene_id.as_str(), r.scene_version), ("", 0));
    server.begin_shutdown();
}

/// Eight tasks on eight worker threads: four put new versions of one id (each version's objects all
/// carry its writer's tag in their ids), four plan and validate by that id. Every answer's version
/// must be the version whose objects it was checked against (the tag of the worst object in its
/// scene_collision check is the tag that version was put with).
#[tokio::test(flavor = "multi_thread", worker_threads = 8)]
async fn concurrent_puts_and_plans_never_see_a_half_written_scene() {
    let robot = robot();
    let (loader, _) = ort_loader(robot.clone(), 16, 64);
    let dir = tempfile::tempdir().unwrap();
    let mut cfg = config();
    cfg.scene_dir = Some(dir.path().to_path_buf());
    // One validator permit per reader: four Validates at once must not meet RESOURCE_EXHAUSTED (the
    // default is one per core, 2 on CI's machine).
    cfg.validate_concurrency = 4;
    let server = start(cfg, robot.clone(), loader).await;
    wait_serving(&server).await;
    // Off the START → GOAL motion (behind the base); `n` objects, the first the closest.
    let tagged = |tag: &str, n: usize| {
        scene(
            (0..n)
                .map(|i| {
                    cube(
                        &format!("{tag}-{i}"),
                        [-0.6 - 0.15 * i as f64, 0.6, 0.6],
                        0.05,
                    )
                })
                .collect(),
        )
    };
    let mut c = planner(&server).await;
    c.put_scene(put("cell", tagged("w0k0", 1))).await.unwrap();
    let versions: Arc<Mutex<HashMap<u64, String>>> =
        Arc::new(Mutex::new(HashMap::from([(1, "w0k0".to_string())])));
    let mut tasks = Vec::new();
    for w in 1..=4 {
        let (mut c, versions) = (planner(&server).await, versions.clone());
        tasks.push(tokio::spawn(async move {
            for k in 0..12 {
                let tag = format!("w{w}k{k}");
                let r = c
                    .put_scene(put("cell", tagged(&tag, 1 + (k % 4))))
                    .await
                    .unwrap()
                    .into_inner();
                assert_eq!(r.objects as usize, 1 + (k % 4));
                versions.lock().unwrap().insert(r.version, tag);
            }
            Vec::new()
        }));
    }
    for reader in 0..4u64 {
        let mut c = planner(&server).await;
        tasks.push(tokio::spawn(async move {
            let mut seen = Vec::new();
            for k in 0..8u64 {
                let (version, report) = if (k + reader) % 2 == 0 {
                    let r = c
                        .validate(validate_in("cell", None))
                        .await
                        .unwrap()
                        .into_inner();
                    (r.scene_version, r.report.unwrap())
                } else {
                    let mut req = plan_request(pb::Task::Unconstrained, 2, k);
                    req.problem.as_mut().unwrap().scene_id = "cell".into();
                    let r = c.plan(req).await.unwrap().into_inner();
                    assert_eq!(r.scene_id, "cell");
                    (r.scene_version, r.report.unwrap())
                };
                let sc = report_check(&report, "scene_collision").clone();
                seen.push((version, sc.object));
            }
            seen
        }));
    }
    let mut answers = Vec::new();
    for t in tasks {
        answers.extend(t.await.unwrap());
    }
    let versions = versions.lock().unwrap().clone(); // no guard held across the awaits below
    assert_eq!(versions.len(), 49, "versions 1..=49, each once");
    assert_eq!(answers.len(), 32);
    for (version, object) in &answers {
        let tag = &versions[version];
        assert_eq!(object, &format!("{tag}-0"), "version {version}");
    }
    let g = c
        .get_scene(pb::GetSceneRequest { id: "cell".into() })
        .await
        .unwrap()
        .into_inner();
    assert_eq!(g.version, 49);
    let tag = &versions[&49];
    assert!(
        g.scene
            .unwrap()
            .objects
            .iter()
            .all(|o| o.id.starts_with(&format!("{tag}-")))
    );
    server.begin_shutdown();
}

#[tokio::test]
async fn a_restart_keeps_the_stored_scenes() {
    let robot = robot();
    let dir = tempfile::tempdir().unwrap();
    let mut cfg = config();
    cfg.scene_dir = Some(dir.path().join("scenes"));
    let shelf = scene(vec![
        cube("board", [0.6, 0.0, 0.4], 0.2),
        cube("side", [0.6, 0.3, 0.4], 0.1),
    ]);
    {
        let (loader, _) = ort_loader(robot.clone(), 8, 16);
        let server = start(cfg.clone(), robot.clone(), loader).await;
        let mut c = planner(&server).await;
        c.put_scene(put("shelf", scene(vec![]))).await.unwrap();
        c.put_scene(put("shelf", shelf.clone())).await.unwrap();
        c.put_scene(put("gone", None)).await.unwrap();
        c.delete_scene(pb::DeleteSceneRequest { id: "gone".into() })
            .await
            .unwrap();
        server.shutdown().await.unwrap();
    }
    let (loader, _) = ort_loader(robot.clone(), 8, 16);
    let server = start(cfg, robot.clone(), loader).await;
    let mut c = planner(&server).await;
    let l = c
        .list_scenes(pb::ListScenesRequest {})
        .await
        .unwrap()
        .into_inner();
    let listed: Vec<_> = l
        .scenes
        .iter()
        .map(|s| (s.id.as_str(), s.version))
        .collect();
    assert_eq!(listed, [("shelf", 2)]);
    let g = c
        .get_scene(pb::GetSceneRequest { id: "shelf".into() })
        .await
        .unwrap()
        .into_inner();
    assert_eq!(g.scene, shelf);
    // Versions go on from the stored one.
    let r = c.put_scene(put("shelf", shelf)).await.unwrap();
    assert_eq!(r.get_ref().version, 3);
    server.shutdown().await.unwrap();
}
