//! Mesh collision objects over real gRPC: a closed mesh of a few thousand triangles on
//! the straight START → GOAL motion is planned around (the answer's `scene_collision` names it), a
//! start inside a mesh is refused naming the link and the mesh, and the size and index limits are
//! refused by field.

use crate::common::*;
use deft::service::pb;
use tonic::Code;

/// A closed UV sphere of `radius` at the origin: `rings` × `segments` (2 · rings · segments − 2 ·
/// segments triangles), shared vertices (a watertight mesh).
fn uv_sphere(radius: f64, rings: u32, segments: u32) -> pb::Mesh {
    let mut vertices = vec![0.0, 0.0, radius];
    for i in 1..rings {
        let theta = std::f64::consts::PI * f64::from(i) / f64::from(rings);
        for j in 0..segments {
            let phi = 2.0 * std::f64::consts::PI * f64::from(j) / f64::from(segments);
            vertices.extend([
                radius * theta.sin() * phi.cos(),
                radius * theta.sin() * phi.sin(),
                radius * theta.cos(),
            ]);
        }
    }
    vertices.extend([0.0, 0.0, -radius]);
    let south = 1 + (rings - 1) * segments;
    let at = |i: u32, j: u32| 1 + (i - 1) * segments + (j % segments);
    let mut triangles = Vec::new();
    for j in 0..segments {
        triangles.extend([0, at(1, j), at(1, j + 1)]);
        triangles.extend([south, at(rings - 1, j + 1), at(rings - 1, j)]);
    }
    for i in 1..rings - 1 {
        for j in 0..segments {
            let (a, b, c, d) = (at(i, j), at(i, j + 1), at(i + 1, j), at(i + 1, j + 1));
            triangles.extend([a, c, b, b, c, d]);
        }
    }
    pb::Mesh {
        vertices,
        triangles,
    }
}

fn mesh_object(id: &str, p: [f64; 3], mesh: pb::Mesh) -> pb::CollisionObject {
    pb::CollisionObject {
        id: id.into(),
        pose: Some(pb::Pose {
            position: p.to_vec(),
            orientation: vec![0.0, 0.0, 0.0, 1.0],
        }),
        shape: Some(pb::collision_object::Shape::Mesh(mesh)),
    }
}

fn tcp_at(q: &[f64; 7]) -> [f64; 3] {
    let v = robot().tcp(q).translation.vector;
    [v.x, v.y, v.z]
}

#[tokio::test]
async fn a_mesh_is_planned_around_and_a_start_inside_it_is_refused_by_name() {
    let robot = robot();
    let (loader, _) = ort_loader(robot.clone(), 8, 16);
    let server = start(config(), robot.clone(), loader).await;
    wait_serving(&server).await;
    let mut c = planner(&server).await;
    let ball = uv_sphere(0.08, 40, 64);
    assert!(
        ball.triangles.len() / 3 > 4000,
        "{}",
        ball.triangles.len() / 3
    );
    let mid = tcp_at(&deft::robot::lerp(&START, &GOAL, 0.5));
    let mut req = plan_request(pb::Task::Unconstrained, 2, 5);
    req.options.as_mut().unwrap().planner = pb::PlannerChoice::PlannerRrtConnect as i32;
    let with = |req: &pb::PlanRequest, o: pb::CollisionObject| {
        let mut r = req.clone();
        r.problem.as_mut().unwrap().scene = Some(pb::Scene {
            objects: vec![o],
            padding: 0.0,
        });
        r
    };
    let r = c
        .plan(with(&req, mesh_object("fixture", mid, ball.clone())))
        .await
        .unwrap()
        .into_inner();
    assert_eq!(r.status, pb::PlanStatus::Found as i32, "{}", r.message);
    let report = r.report.unwrap();
    let sc = report_check(&report, "scene_collision");
    assert!(sc.passed && sc.object == "fixture", "{sc:?}");
    // The straight START → GOAL line drives through it.
    let mut p = problem(pb::Task::Unconstrained);
    p.scene = Some(pb::Scene {
        objects: vec![mesh_object("fixture", mid, ball.clone())],
        padding: 0.0,
    });
    let v = c
        .validate(validate_request(p, line(50, 10.0)))
        .await
        .unwrap()
        .into_inner();
    let sc = report_check(v.report.as_ref().unwrap(), "scene_collision");
    assert!(!sc.passed && sc.object == "fixture", "{sc:?}");

    // A start inside the mesh: refused naming the link and the mesh.
    let e = c
        .plan(with(
            &req,
            mesh_object("fixture", tcp_at(&START), ball.clone()),
        ))
        .await
        .unwrap_err();
    assert_eq!(e.code(), Code::InvalidArgument);
    assert_eq!(violated_fields(&e), ["problem.start"]);
    assert!(
        e.message().contains("object `fixture`")
            && e.message().contains("panda_")
            && e.message().contains("real surface"),
        "{}",
        e.message()
    );

    // Limits by field: too many triangles, an index out of range.
    let mut big = ball.clone();
    big.triangles = (0..3 * 20_001).map(|k| k % 3).collect();
    let e = c
        .plan(with(&req, mesh_object("big", mid, big)))
        .await
        .unwrap_err();
    assert_eq!(
        violated_fields(&e),
        ["problem.scene.objects[0].mesh.triangles"]
    );
    assert!(
        e.message().contains("20001 triangles, at most 20000"),
        "{}",
        e.message()
    );
    let mut bad = ball;
    bad.triangles[4] = 1_000_000;
    let e = c
        .plan(with(&req, mesh_object("bad", mid, bad)))
        .await
        .unwrap_err();
    assert_eq!(
        violated_fields(&e),
        ["problem.scene.objects[0].mesh.triangles[1]"]
    );
    assert!(e.message().contains("1000000"), "{}", e.message());
}
