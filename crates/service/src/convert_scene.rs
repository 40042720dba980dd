//! Proto ↔ domain conversion of scenes (`deft.v1.Scene`, `CollisionObject`, `AttachedObject`) and
//! the world a request plans in ([`resolve`], [`obstacles`]: inline scene, stored scene by id from the
//! [`SceneStore`], attached objects). The messages go through the scene's JSON shape
//! ([`deft_core::scene::SceneJson`], the proto's), so that a `--scene` file and a request are checked by
//! the same code with the same field paths (`scene.objects[3].box.size[1]`).

use super::convert_base::{Violations, nest};
use super::error::Violation;
use super::pb;
use deft_core::pose::PoseJson;
use deft_core::robot::Obstacles;
use deft_core::scene::{
    Attached, AttachedObjectJson, BoxJson, CollisionObjectJson, CylinderJson, MeshJson, Scene,
    SceneError, SceneJson, SceneStore, Shape, ShapeFields, SphereJson, StoredScene,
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

/// The proto's `oneof shape` in the JSON shape (`box`, `sphere`, `cylinder`, `mesh`; at most one is
/// set).
type ShapeJson = ShapeFields;

fn object_shape(s: Option<&pb::collision_object::Shape>) -> ShapeJson {
    use pb::collision_object::Shape as S;
    match s {
        None => (None, None, None, None),
        Some(S::Box(pb::Box { size })) => (Some(BoxJson { size: size.clone() }), None, None, None),
        Some(S::Sphere(pb::Sphere { radius })) => {
            (None, Some(SphereJson { radius: *radius }), None, None)
        }
        Some(S::Cylinder(pb::Cylinder { radius, height })) => (
            None,
            None,
            Some(CylinderJson {
                radius: *radius,
                height: *height,
            }),
            None,
        ),
        Some(S::Mesh(pb::Mesh {
            vertices,
            triangles,
        })) => (
            None,
            None,
            None,
            Some(MeshJson {
                vertices: vertices.clone(),
                triangles: triangles.iter().map(|&i| u64::from(i)).collect(),
                file: None,
                scale: None,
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
        S::Mesh(m) => pb::collision_object::Shape::Mesh(m.clone()),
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
                let (box_, sphere, cylinder, mesh) = object_shape(shape.as_ref());
                CollisionObjectJson {
                    id: id.clone(),
                    pose: pose_json(pose.as_ref()),
                    box_,
                    sphere,
                    cylinder,
                    mesh,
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
            let (box_, sphere, cylinder, mesh) = attached_shape(shape.as_ref());
            AttachedObjectJson {
                id: id.clone(),
                pose_in_tcp: pose_json(pose_in_tcp.as_ref()),
                box_,
                sphere,
                cylinder,
                mesh,
            }
            .to_object(&format!("attached[{i}]"))
        })
        .collect::<Result<Vec<_>, SceneError>>()
        .map_err(|e| vec![Violation::new(e.field(), e.to_string())])?;
    Attached::new_all(objects).map_err(|e| vec![Violation::new(e.field(), e.to_string())])
}

/// Where [`resolve`] finds the stored scene a `scene_id` names: a local [`SceneStore`] (tests, tools),
/// or the one version a handler fetched from the server's store before converting ([`Fetched`]).
pub trait SceneLookup: std::fmt::Debug + Sync {
    /// The current version of `id`, `None` when none is stored.
    fn lookup(&self, id: &str) -> Option<StoredScene>;
}

impl SceneLookup for SceneStore {
    fn lookup(&self, id: &str) -> Option<StoredScene> {
        self.get(id)
    }
}

/// The version of the one stored scene a request names, fetched before its conversion (`None`:
/// none named, or not stored).
#[derive(Debug, Clone, Default)]
pub struct Fetched(pub Option<StoredScene>);

impl SceneLookup for Fetched {
    fn lookup(&self, id: &str) -> Option<StoredScene> {
        self.0.as_ref().filter(|s| s.id == id).cloned()
    }
}

/// The world of a request and the stored scene version in it.
#[derive(Debug, Clone, Default)]
pub struct RequestWorld {
    pub obstacles: Obstacles,
    /// The stored scene (`scene_id`) the world holds: its id and version.
    pub stored: Option<(String, u64)>,
}

/// The stored scene `id` (one whole version, taken now), or the violation naming `scene_id`.
fn stored(store: &dyn SceneLookup, id: &str) -> Result<StoredScene, Violation> {
    deft_core::scene::check_id(id).map_err(|e| Violation::new("scene_id", e.to_string()))?;
    store.lookup(id).ok_or_else(|| {
        Violation::new(
            "scene_id",
            format!("no scene `{id}` is stored (PutScene stores one, ListScenes lists them)"),
        )
    })
}

/// THE resolution of a request's scene fields (Plan, Validate, PlanSequence): the inline scene, the
/// stored scene `scene_id` (its current version, one snapshot for the whole request), both (the
/// stored objects, then the inline ones: [`Scene::extended`]), and the attached objects. Violations
/// are relative to the message holding the fields (`scene.objects[3].box.size[1]`,
/// `attached[0].pose_in_tcp`, `scene_id`: an id not stored is INVALID_ARGUMENT on it); every
/// independent field is reported.
pub fn resolve(
    store: &dyn SceneLookup,
    scene_msg: Option<&pb::Scene>,
    scene_id: &str,
    attached_msgs: &[pb::AttachedObject],
) -> Result<RequestWorld, Violations> {
    let mut v = Vec::new();
    let stored = (!scene_id.is_empty())
        .then(|| stored(store, scene_id))
        .transpose()
        .map_err(|e| v.push(e))
        .ok()
        .flatten();
    let inline = scene_msg
        .map(|s| scene("scene", s))
        .transpose()
        .map_err(|e| v.extend(e))
        .ok()
        .flatten();
    let attached = attached(attached_msgs).map_err(|e| v.extend(e)).ok();
    let scene = match (&stored, inline) {
        (Some(s), Some(more)) => s
            .scene
            .extended(&more)
            .map(Arc::new)
            .map_err(|e| {
                v.push(Violation::new(
                    "scene",
                    format!(
                        "with the stored scene `{}` (version {}, {} objects first): {e}",
                        s.id,
                        s.version,
                        s.scene.len()
                    ),
                ))
            })
            .ok(),
        (Some(s), None) => Some(s.scene.clone()),
        (None, more) => more.map(Arc::new),
    };
    match attached {
        Some(a) if v.is_empty() => Ok(RequestWorld {
            obstacles: Obstacles::new(scene, a),
            stored: stored.map(|s| (s.id, s.version)),
        }),
        _ => Err(v),
    }
}

/// The world of a request's problem (its scene fields taken out of the message; the rest
/// converts as before), or `None` with the violations (`problem.scene_id`,
/// `problem.scene.objects[3]…`) added to `v`.
pub fn problem_world(
    store: &dyn SceneLookup,
    problem: Option<&mut pb::Problem>,
    v: &mut Violations,
) -> Option<RequestWorld> {
    let Some(p) = problem else {
        return Some(RequestWorld::default());
    };
    let (scene, scene_id, attached) = (
        p.scene.take(),
        std::mem::take(&mut p.scene_id),
        std::mem::take(&mut p.attached),
    );
    resolve(store, scene.as_ref(), &scene_id, &attached)
        .map_err(|e| v.extend(nest("problem")(e)))
        .ok()
}

/// The world of a request from its scene fields ([`resolve`] without the stored version).
pub fn obstacles(
    store: &dyn SceneLookup,
    scene_msg: Option<&pb::Scene>,
    scene_id: &str,
    attached_msgs: &[pb::AttachedObject],
) -> Result<Obstacles, Violations> {
    resolve(store, scene_msg, scene_id, attached_msgs).map(|w| w.obstacles)
}

fn shape_to_pb(shape: &Shape) -> pb::collision_object::Shape {
    use pb::collision_object::Shape as S;
    match shape {
        Shape::Mesh(m) => S::Mesh(pb::Mesh {
            vertices: m.vertices().iter().flatten().copied().collect(),
            triangles: m.triangles().iter().flatten().copied().collect(),
        }),
        &Shape::Box { size } => S::Box(pb::Box {
            size: size.to_vec(),
        }),
        &Shape::Sphere { radius } => S::Sphere(pb::Sphere { radius }),
        &Shape::Cylinder { radius, height } => S::Cylinder(pb::Cylinder { radius, height }),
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
        let store = SceneStore::in_memory();
        let e = obstacles(
            &store,
            Some(&bad_scene),
            "stored",
            std::slice::from_ref(&held),
        )
        .unwrap_err();
        let fields: Vec<_> = e.iter().map(|v| v.field.as_str()).collect();
        assert_eq!(
            fields,
            ["scene_id", "scene.padding", "attached[0].pose_in_tcp"]
        );
        assert!(e[0].reason.contains("no scene `stored`"), "{}", e[0].reason);
        let e = obstacles(&store, None, "../x", &[]).unwrap_err();
        assert_eq!(e[0].field, "scene_id");
        let ok = pb::AttachedObject {
            pose_in_tcp: unit(),
            ..held
        };
        let o = obstacles(&store, None, "", &[ok]).unwrap();
        assert!(!o.is_empty() && o.scene().is_none());
        assert!(obstacles(&store, None, "", &[]).unwrap().is_empty());
    }

    #[test]
    fn a_stored_scene_resolves_alone_and_with_inline_objects() {
        use pb::collision_object::Shape as S;
        let store = SceneStore::in_memory();
        let wall = pb::Scene {
            objects: vec![object(
                "wall",
                S::Box(pb::Box {
                    size: vec![0.05, 1.0, 1.0],
                }),
            )],
            padding: 0.0,
        };
        store.put("cell", scene("scene", &wall).unwrap()).unwrap();
        store.put("cell", scene("scene", &wall).unwrap()).unwrap();
        let w = resolve(&store, None, "cell", &[]).unwrap();
        assert_eq!(w.stored, Some(("cell".to_string(), 2)));
        assert_eq!(w.obstacles.scene().unwrap().len(), 1);
        let ball = pb::Scene {
            objects: vec![object("ball", S::Sphere(pb::Sphere { radius: 0.05 }))],
            padding: 0.02,
        };
        let w = resolve(&store, Some(&ball), "cell", &[]).unwrap();
        let s = w.obstacles.scene().unwrap();
        let ids: Vec<_> = s.objects().iter().map(|o| o.id.as_str()).collect();
        assert_eq!((ids, s.padding()), (vec!["wall", "ball"], 0.02));
        // An inline id that the stored scene has already: refused on `scene`.
        let e = resolve(&store, Some(&wall), "cell", &[]).unwrap_err();
        assert_eq!(e[0].field, "scene");
        assert!(
            e[0].reason.contains("stored scene `cell` (version 2"),
            "{}",
            e[0].reason
        );
        // Inline only: no stored version.
        assert_eq!(resolve(&store, Some(&ball), "", &[]).unwrap().stored, None);
    }
}
