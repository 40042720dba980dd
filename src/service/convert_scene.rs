//! Proto ↔ domain conversion of scenes (`deft.v1.Scene`, `CollisionObject`, `AttachedObject`) and
//! the world a request plans in ([`obstacles`]). The messages go through the scene's JSON shape
//! ([`crate::scene::SceneJson`], the proto's), so that a `--scene` file and a request are checked by
//! the same code with the same field paths (`scene.objects[3].box.size[1]`).

use super::convert::Violations;
use super::error::Violation;
use super::pb;
use crate::pose::PoseJson;
use crate::robot::Obstacles;
use crate::scene::{
    Attached, AttachedObjectJson, BoxJson, CollisionObjectJson, CylinderJson, Scene, SceneError,
    SceneJson, Shape, SphereJson,
};
use std::sync::Arc;

fn pose_json(p: Option<&pb::Pose>) -> Option<PoseJson> {
    p.map(
        |pb::Pose {
             position,
             orientation,
         }| PoseJson {
            position: position.clone(),
            orientation: orientation.clone(),
        },
    )
}

/// The proto's `oneof shape` in the JSON shape (`box`, `sphere`, `cylinder`; at most one is set).
type ShapeJson = (Option<BoxJson>, Option<SphereJson>, Option<CylinderJson>);

fn object_shape(s: Option<&pb::collision_object::Shape>) -> ShapeJson {
    use pb::collision_object::Shape as S;
    match s {
        None => (None, None, None),
        Some(S::Box(pb::Box { size })) => (Some(BoxJson { size: size.clone() }), None, None),
        Some(S::Sphere(pb::Sphere { radius })) => {
            (None, Some(SphereJson { radius: *radius }), None)
        }
        Some(S::Cylinder(pb::Cylinder { radius, height })) => (
            None,
            None,
            Some(CylinderJson {
                radius: *radius,
                height: *height,
            }),
        ),
    }
}

fn attached_shape(s: Option<&pb::attached_object::Shape>) -> ShapeJson {
    use pb::attached_object::Shape as S;
    let s = s.map(|s| match s {
        S::Box(b) => pb::collision_object::Shape::Box(b.clone()),
        S::Sphere(x) => pb::collision_object::Shape::Sphere(*x),
        S::Cylinder(c) => pb::collision_object::Shape::Cylinder(*c),
    });
    object_shape(s.as_ref())
}

/// The scene message in its JSON shape (unchecked).
pub fn scene_json(s: &pb::Scene) -> SceneJson {
    let pb::Scene { objects, padding } = s;
    SceneJson {
        objects: objects
            .iter()
            .map(|o| {
                let pb::CollisionObject { id, pose, shape } = o;
                let (box_, sphere, cylinder) = object_shape(shape.as_ref());
                CollisionObjectJson {
                    id: id.clone(),
                    pose: pose_json(pose.as_ref()),
                    box_,
                    sphere,
                    cylinder,
                }
            })
            .collect(),
        padding: *padding,
    }
}

fn violation(prefix: &str, e: &SceneError) -> Violations {
    vec![Violation::new(
        format!("{prefix}.{}", e.field()),
        e.to_string(),
    )]
}

/// A checked scene; violations name `field.objects[i]…` (`field`: the message's path).
pub fn scene(field: &str, s: &pb::Scene) -> Result<Scene, Violations> {
    Scene::try_from(&scene_json(s)).map_err(|e| violation(field, &e))
}

/// Checked attached objects; violations name `attached[i]…` (relative to the problem).
pub fn attached(list: &[pb::AttachedObject]) -> Result<Vec<Attached>, Violations> {
    let objects = list
        .iter()
        .enumerate()
        .map(|(i, a)| {
            let pb::AttachedObject {
                id,
                pose_in_tcp,
                shape,
            } = a;
            let (box_, sphere, cylinder) = attached_shape(shape.as_ref());
            AttachedObjectJson {
                id: id.clone(),
                pose_in_tcp: pose_json(pose_in_tcp.as_ref()),
                box_,
                sphere,
                cylinder,
            }
            .to_object(&format!("attached[{i}]"))
        })
        .collect::<Result<Vec<_>, SceneError>>()
        .map_err(|e| vec![Violation::new(e.field(), e.to_string())])?;
    Attached::new_all(objects).map_err(|e| vec![Violation::new(e.field(), e.to_string())])
}

/// The world of a request from its problem's scene fields; violations are relative to the problem
/// (`scene.objects[3].box.size[1]`, `attached[0].pose_in_tcp`, `scene_id`). Every independent field
/// is reported.
pub fn obstacles(
    scene_msg: Option<&pb::Scene>,
    scene_id: &str,
    attached_msgs: &[pb::AttachedObject],
) -> Result<Obstacles, Violations> {
    let mut v = Vec::new();
    if !scene_id.is_empty() {
        v.push(Violation::new(
            "scene_id",
            "stored scenes are not supported yet: send the scene inline in `scene`",
        ));
    }
    let scene = scene_msg
        .map(|s| scene("scene", s))
        .transpose()
        .map_err(|e| v.extend(e))
        .ok()
        .flatten();
    let attached = attached(attached_msgs).map_err(|e| v.extend(e)).ok();
    match attached {
        Some(a) if v.is_empty() => Ok(Obstacles::new(scene.map(Arc::new), a)),
        _ => Err(v),
    }
}

fn shape_to_pb(shape: &Shape) -> pb::collision_object::Shape {
    use pb::collision_object::Shape as S;
    match *shape {
        Shape::Box { size } => S::Box(pb::Box {
            size: size.to_vec(),
        }),
        Shape::Sphere { radius } => S::Sphere(pb::Sphere { radius }),
        Shape::Cylinder { radius, height } => S::Cylinder(pb::Cylinder { radius, height }),
    }
}

/// The proto form of a scene.
pub fn scene_to_pb(s: &Scene) -> pb::Scene {
    pb::Scene {
        objects: s
            .objects()
            .iter()
            .map(|o| pb::CollisionObject {
                id: o.id.clone(),
                pose: Some(super::convert_pose::pose_to_pb(&o.pose)),
                shape: Some(shape_to_pb(&o.shape)),
            })
            .collect(),
        padding: s.padding(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn unit() -> Option<pb::Pose> {
        Some(pb::Pose {
            position: vec![0.5, 0.0, 0.2],
            orientation: vec![0.0, 0.0, 0.0, 1.0],
        })
    }

    fn object(id: &str, shape: pb::collision_object::Shape) -> pb::CollisionObject {
        pb::CollisionObject {
            id: id.into(),
            pose: unit(),
            shape: Some(shape),
        }
    }

    #[test]
    fn scenes_round_trip_and_violations_name_the_field() {
        use pb::collision_object::Shape as S;
        let good = pb::Scene {
            objects: vec![
                object(
                    "table",
                    S::Box(pb::Box {
                        size: vec![0.6, 1.0, 0.04],
                    }),
                ),
                object("ball", S::Sphere(pb::Sphere { radius: 0.05 })),
                object(
                    "post",
                    S::Cylinder(pb::Cylinder {
                        radius: 0.03,
                        height: 0.8,
                    }),
                ),
            ],
            padding: 0.01,
        };
        let s = scene("scene", &good).unwrap();
        assert_eq!(s.len(), 3);
        assert_eq!(scene_to_pb(&s), good);
        let mut bad = good.clone();
        bad.objects[2].shape = Some(S::Box(pb::Box {
            size: vec![0.1, 0.0, 0.1],
        }));
        let e = scene("problem.scene", &bad).unwrap_err();
        assert_eq!(e[0].field, "problem.scene.objects[2].box.size[1]");
        bad.objects[2].shape = None;
        assert_eq!(scene("s", &bad).unwrap_err()[0].field, "s.objects[2]");
        bad.objects[2] = object("ball", S::Sphere(pb::Sphere { radius: 0.1 }));
        assert_eq!(scene("s", &bad).unwrap_err()[0].field, "s.objects[2].id");
        bad.objects[2].pose = None;
        bad.objects[2].id = "x".into();
        assert_eq!(scene("s", &bad).unwrap_err()[0].field, "s.objects[2].pose");
    }

    #[test]
    fn obstacles_report_every_independent_field() {
        let held = pb::AttachedObject {
            id: "part".into(),
            pose_in_tcp: None,
            shape: Some(pb::attached_object::Shape::Sphere(pb::Sphere {
                radius: 0.02,
            })),
        };
        let bad_scene = pb::Scene {
            objects: vec![],
            padding: -1.0,
        };
        let e = obstacles(Some(&bad_scene), "stored", std::slice::from_ref(&held)).unwrap_err();
        let fields: Vec<_> = e.iter().map(|v| v.field.as_str()).collect();
        assert_eq!(
            fields,
            ["scene_id", "scene.padding", "attached[0].pose_in_tcp"]
        );
        let ok = pb::AttachedObject {
            pose_in_tcp: unit(),
            ..held
        };
        let o = obstacles(None, "", &[ok]).unwrap();
        assert!(!o.is_empty() && o.scene().is_none());
        assert!(obstacles(None, "", &[]).unwrap().is_empty());
    }
}
