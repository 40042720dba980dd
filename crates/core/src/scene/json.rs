//! The JSON shape of scenes and attached objects, the same as the proto's (`deft.v1.Scene`,
//! `CollisionObject`, `AttachedObject`): the `--scene` file of `deft plan` / `deft validate`.
//!
//! ```json
//! {"objects": [
//!    {"id": "table", "pose": {"position": [0.5, 0, 0.2], "orientation": [0, 0, 0, 1]},
//!     "box": {"size": [0.6, 1.0, 0.04]}},
//!    {"id": "post", "pose": {"position": [0.4, 0.4, 0.4], "orientation": [0, 0, 0, 1]},
//!     "cylinder": {"radius": 0.03, "height": 0.8}}],
//!  "padding": 0.01}
//! ```
//!
//! Unknown fields are refused; `padding` and `objects` may be left out (0, none); exactly one of
//! `box`, `sphere`, `cylinder`, `mesh` per object. A mesh is the proto's flat arrays
//! (`{"vertices": [x0, y0, z0, x1, …], "triangles": [i0, j0, k0, …]}`) or, in a `--scene` file only
//! ([`Scene::from_json_file`]), `{"file": "fixture.stl", "scale": 0.001}`: an STL or OBJ file, its
//! path relative to the scene file, its coordinates times `scale` (default 1) in metres.

use super::mesh::{Mesh, MeshFileError, read_mesh_file};
use super::{AttachedObject, CollisionObject, Scene, SceneError, Shape};
use crate::pose::{Pose, PoseJson};
use serde::{Deserialize, Serialize};
use std::sync::Arc;

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct BoxJson {
    #[serde(default)]
    pub size: Vec<f64>,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SphereJson {
    #[serde(default)]
    pub radius: f64,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CylinderJson {
    #[serde(default)]
    pub radius: f64,
    #[serde(default)]
    pub height: f64,
}

/// A mesh: the proto's flat arrays, or (scene files only) a file to read them from.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MeshJson {
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub vertices: Vec<f64>,
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub triangles: Vec<u64>,
    /// An STL or OBJ file (relative to the scene file); read by [`Scene::from_json_file`] only.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub file: Option<String>,
    /// The file's unit in metres (0.001 for millimetres); default 1.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub scale: Option<f64>,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CollisionObjectJson {
    #[serde(default)]
    pub id: String,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub pose: Option<PoseJson>,
    #[serde(rename = "box", default, skip_serializing_if = "Option::is_none")]
    pub box_: Option<BoxJson>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub sphere: Option<SphereJson>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub cylinder: Option<CylinderJson>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub mesh: Option<MeshJson>,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct AttachedObjectJson {
    #[serde(default)]
    pub id: String,
    #[serde(alias = "poseInTcp", default, skip_serializing_if = "Option::is_none")]
    pub pose_in_tcp: Option<PoseJson>,
    #[serde(rename = "box", default, skip_serializing_if = "Option::is_none")]
    pub box_: Option<BoxJson>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub sphere: Option<SphereJson>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub cylinder: Option<CylinderJson>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub mesh: Option<MeshJson>,
}

#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SceneJson {
    #[serde(default)]
    pub objects: Vec<CollisionObjectJson>,
    #[serde(default)]
    pub padding: f64,
}

/// The one shape of a `oneof shape`; `field` is the owner's path.
pub(crate) fn shape_of(
    field: &str,
    b: Option<&BoxJson>,
    s: Option<&SphereJson>,
    c: Option<&CylinderJson>,
    m: Option<&MeshJson>,
) -> Result<Shape, SceneError> {
    if let Some(m) = m {
        if b.is_some() || s.is_some() || c.is_some() {
            return Err(SceneError::Shape {
                field: field.to_string(),
                reason: "more than one shape: give one of box, sphere, cylinder, mesh".into(),
            });
        }
        if m.file.is_some() || m.scale.is_some() {
            return Err(SceneError::Shape {
                field: format!("{field}.mesh.file"),
                reason: "a mesh file is read only from a --scene file; send the vertices and \
                         triangles inline"
                    .into(),
            });
        }
        let mesh =
            Mesh::from_flat(&m.vertices, &m.triangles).map_err(|source| SceneError::Size {
                field: field.to_string(),
                source,
            })?;
        return Ok(Shape::Mesh(Arc::new(mesh)));
    }
    let shape = match (b, s, c) {
        (Some(b), None, None) => {
            let size: [f64; 3] = b.size.as_slice().try_into().map_err(|_| SceneError::Size {
                field: field.to_string(),
                source: super::ShapeError::SizeLen {
                    field: "box.size".into(),
                    len: b.size.len(),
                },
            })?;
            Shape::Box { size }
        }
        (None, Some(s), None) => Shape::Sphere { radius: s.radius },
        (None, None, Some(c)) => Shape::Cylinder {
            radius: c.radius,
            height: c.height,
        },
        (None, None, None) => {
            return Err(SceneError::Shape {
                field: field.to_string(),
                reason: "no shape: give one of box, sphere, cylinder, mesh".into(),
            });
        }
        _ => {
            return Err(SceneError::Shape {
                field: field.to_string(),
                reason: "more than one shape: give one of box, sphere, cylinder, mesh".into(),
            });
        }
    };
    shape.check().map_err(|source| SceneError::Size {
        field: field.to_string(),
        source,
    })?;
    Ok(shape)
}

/// A checked pose; `field` is the pose's path.
pub(crate) fn pose_of(field: String, p: Option<&PoseJson>) -> Result<Pose, SceneError> {
    let p = p.ok_or_else(|| SceneError::Missing {
        field: field.clone(),
    })?;
    Pose::try_from(p).map_err(|source| SceneError::Pose { field, source })
}

/// The four optional shapes of a `oneof shape` (exactly one set for a valid object).
pub type ShapeFields = (
    Option<BoxJson>,
    Option<SphereJson>,
    Option<CylinderJson>,
    Option<MeshJson>,
);

pub(crate) fn shape_json(shape: &Shape) -> ShapeFields {
    match shape {
        &Shape::Box { size } => (
            Some(BoxJson {
                size: size.to_vec(),
            }),
            None,
            None,
            None,
        ),
        &Shape::Sphere { radius } => (None, Some(SphereJson { radius }), None, None),
        &Shape::Cylinder { radius, height } => {
            (None, None, Some(CylinderJson { radius, height }), None)
        }
        Shape::Mesh(m) => (
            None,
            None,
            None,
            Some(MeshJson {
                vertices: m.vertices().iter().flatten().copied().collect(),
                triangles: m
                    .triangles()
                    .iter()
                    .flatten()
                    .map(|&i| u64::from(i))
                    .collect(),
                file: None,
                scale: None,
            }),
        ),
    }
}

impl TryFrom<&SceneJson> for Scene {
    type Error = SceneError;
    fn try_from(j: &SceneJson) -> Result<Scene, SceneError> {
        let SceneJson { objects, padding } = j;
        let objects = objects
            .iter()
            .enumerate()
            .map(|(i, o)| {
                let CollisionObjectJson {
                    id,
                    pose,
                    box_,
                    sphere,
                    cylinder,
                    mesh,
                } = o;
                let field = format!("objects[{i}]");
                Ok(CollisionObject {
                    id: id.clone(),
                    pose: pose_of(format!("{field}.pose"), pose.as_ref())?,
                    shape: shape_of(
                        &field,
                        box_.as_ref(),
                        sphere.as_ref(),
                        cylinder.as_ref(),
                        mesh.as_ref(),
                    )?,
                })
            })
            .collect::<Result<Vec<_>, SceneError>>()?;
        Scene::new(objects, *padding)
    }
}

impl From<&Scene> for SceneJson {
    fn from(s: &Scene) -> SceneJson {
        SceneJson {
            objects: s
                .objects()
                .iter()
                .map(|o| {
                    let (box_, sphere, cylinder, mesh) = shape_json(&o.shape);
                    CollisionObjectJson {
                        id: o.id.clone(),
                        pose: Some(PoseJson::from(&o.pose)),
                        box_,
                        sphere,
                        cylinder,
                        mesh,
                    }
                })
                .collect(),
            padding: s.padding(),
        }
    }
}

impl AttachedObjectJson {
    /// The unchecked object (the shape's sizes are checked; ids and counts by
    /// [`super::Attached::new_all`]); `field` is its path (`attached[0]`).
    pub fn to_object(&self, field: &str) -> Result<AttachedObject, SceneError> {
        let AttachedObjectJson {
            id,
            pose_in_tcp,
            box_,
            sphere,
            cylinder,
            mesh,
        } = self;
        Ok(AttachedObject {
            id: id.clone(),
            pose_in_tcp: pose_of(format!("{field}.pose_in_tcp"), pose_in_tcp.as_ref())?,
            shape: shape_of(
                field,
                box_.as_ref(),
                sphere.as_ref(),
                cylinder.as_ref(),
                mesh.as_ref(),
            )?,
        })
    }
}

impl Scene {
    /// Parses and checks a scene in its JSON shape (the `--scene` file); a JSON error says where.
    pub fn from_json(text: &str) -> Result<Scene, SceneFileError> {
        let j: SceneJson = serde_json::from_str(text).map_err(|e| SceneFileError::Json {
            reason: e.to_string(),
        })?;
        Ok(Scene::try_from(&j)?)
    }

    /// Reads a `--scene` file: [`Scene::from_json`], with each mesh object's `file` (relative to the
    /// scene file) read into its vertices and triangles first.
    pub fn from_json_file(path: &std::path::Path) -> Result<Scene, SceneFileError> {
        let text = std::fs::read_to_string(path).map_err(|e| SceneFileError::Json {
            reason: format!("cannot read {}: {e}", path.display()),
        })?;
        let mut j: SceneJson = serde_json::from_str(&text).map_err(|e| SceneFileError::Json {
            reason: e.to_string(),
        })?;
        let dir = path.parent().unwrap_or(std::path::Path::new("."));
        for (i, o) in j.objects.iter_mut().enumerate() {
            let Some(m) = o.mesh.as_mut() else { continue };
            let Some(file) = m.file.take() else { continue };
            let field = format!("objects[{i}].mesh.file");
            if !(m.vertices.is_empty() && m.triangles.is_empty()) {
                return Err(SceneFileError::Invalid(SceneError::Shape {
                    field,
                    reason: "give a file or vertices and triangles, not both".into(),
                }));
            }
            let (v, t) = read_mesh_file(&dir.join(&file), m.scale.take().unwrap_or(1.0))
                .map_err(|source| SceneFileError::Mesh { field, source })?;
            m.vertices = v;
            m.triangles = t;
        }
        Ok(Scene::try_from(&j)?)
    }
}

/// A scene file that could not be read.
#[derive(Debug, thiserror::Error)]
pub enum SceneFileError {
    #[error("scene JSON: {reason}")]
    Json { reason: String },
    #[error("scene: {0}")]
    Invalid(#[from] SceneError),
    #[error("scene: {field}: {source}")]
    Mesh {
        field: String,
        source: MeshFileError,
    },
}

#[cfg(test)]
mod tests {
    use super::*;

    const TABLE: &str = r#"{"objects": [
        {"id": "table", "pose": {"position": [0.5, 0, 0.2], "orientation": [0, 0, 0, 1]},
         "box": {"size": [0.6, 1.0, 0.04]}},
        {"id": "post", "pose": {"position": [0.4, 0.4, 0.4], "orientation": [0, 0, 0, 1]},
         "cylinder": {"radius": 0.03, "height": 0.8}},
        {"id": "ball", "pose": {"position": [0.4, -0.4, 0.4], "orientation": [0, 0, 0, 1]},
         "sphere": {"radius": 0.05}}],
      "padding": 0.01}"#;

    #[test]
    fn parses_the_proto_shape_and_round_trips() {
        let s = Scene::from_json(TABLE).unwrap();
        assert_eq!(s.len(), 3);
        assert_eq!(s.padding(), 0.01);
        assert_eq!(
            s.objects()[1].shape,
            Shape::Cylinder {
                radius: 0.03,
                height: 0.8
            }
        );
        let j = SceneJson::from(&s);
        let text = serde_json::to_string(&j).unwrap();
        assert!(text.contains("\"box\""), "{text}");
        assert_eq!(Scene::from_json(&text).unwrap(), s);
        assert!(Scene::from_json("{}").unwrap().is_empty());
    }

    #[test]
    fn a_mesh_round_trips_and_a_file_is_read_only_from_scene_files() {
        let text = r#"{"objects": [{"id": "tri", "pose": {"position": [0.5, 0, 0.3],
            "orientation": [0, 0, 0, 1]}, "mesh": {"vertices": [0, 0, 0, 0.1, 0, 0, 0, 0.1, 0],
            "triangles": [0, 1, 2]}}]}"#;
        let s = Scene::from_json(text).unwrap();
        assert_eq!(s.objects()[0].shape.kind(), "mesh");
        let again = serde_json::to_string(&SceneJson::from(&s)).unwrap();
        assert_eq!(Scene::from_json(&again).unwrap(), s);
        // A file outside a scene file, both shapes at once, an index out of range: refused by field.
        let err = |t: &str| match Scene::from_json(t) {
            Err(SceneFileError::Invalid(e)) => e.field(),
            other => panic!("{other:?}"),
        };
        let obj = |shape: &str| {
            format!(
                r#"{{"objects": [{{"id": "m", "pose": {{"position": [0, 0, 0],
                "orientation": [0, 0, 0, 1]}}, {shape}}}]}}"#
            )
        };
        assert_eq!(
            err(&obj(r#""mesh": {"file": "a.stl"}"#)),
            "objects[0].mesh.file"
        );
        assert_eq!(
            err(&obj(
                r#""mesh": {"vertices": [0,0,0], "triangles": [0,0,0]}, "sphere": {"radius": 1}"#
            )),
            "objects[0]"
        );
        assert_eq!(
            err(&obj(
                r#""mesh": {"vertices": [0,0,0,1,0,0,0,1,0], "triangles": [0,1,5]}"#
            )),
            "objects[0].mesh.triangles[0]"
        );
        // From a scene file: the path is relative to it, `scale` applied.
        let dir = tempfile::tempdir().unwrap();
        std::fs::write(
            dir.path().join("tri.obj"),
            "v 0 0 0\nv 100 0 0\nv 0 100 0\nf 1 2 3\n",
        )
        .unwrap();
        let scene = dir.path().join("scene.json");
        std::fs::write(
            &scene,
            obj(r#""mesh": {"file": "tri.obj", "scale": 0.001}"#),
        )
        .unwrap();
        let s = Scene::from_json_file(&scene).unwrap();
        let Shape::Mesh(m) = &s.objects()[0].shape else {
            panic!("not a mesh")
        };
        assert_eq!(m.vertices()[1], [0.1, 0.0, 0.0]);
        assert!(!m.is_closed());
    }

    #[test]
    fn bad_files_name_the_field() {
        let err = |t: &str| match Scene::from_json(t) {
            Err(SceneFileError::Invalid(e)) => e.field(),
            other => panic!("{other:?}"),
        };
        let no_shape = r#"{"objects": [{"id": "a", "pose": {"position": [0,0,0], "orientation": [0,0,0,1]}}]}"#;
        assert_eq!(err(no_shape), "objects[0]");
        let two = r#"{"objects": [{"id": "a", "pose": {"position": [0,0,0], "orientation": [0,0,0,1]},
            "sphere": {"radius": 0.1}, "box": {"size": [1,1,1]}}]}"#;
        assert_eq!(err(two), "objects[0]");
        let short = r#"{"objects": [{"id": "a", "pose": {"position": [0,0,0], "orientation": [0,0,0,1]},
            "box": {"size": [1,1]}}]}"#;
        assert_eq!(err(short), "objects[0].box.size");
        let quat = r#"{"objects": [{"id": "a", "pose": {"position": [0,0,0], "orientation": [0,0,0,2]},
            "sphere": {"radius": 0.1}}]}"#;
        assert_eq!(err(quat), "objects[0].pose.orientation");
        let no_pose = r#"{"objects": [{"id": "a", "sphere": {"radius": 0.1}}]}"#;
        assert_eq!(err(no_pose), "objects[0].pose");
        assert!(matches!(
            Scene::from_json(r#"{"objects": [], "colour": 1}"#),
            Err(SceneFileError::Json { .. })
        ));
    }

    #[test]
    fn attached_objects_parse_with_either_name() {
        let j: AttachedObjectJson = serde_json::from_str(
            r#"{"id": "part", "poseInTcp": {"position": [0,0,0.05], "orientation": [0,0,0,1]},
                "sphere": {"radius": 0.03}}"#,
        )
        .unwrap();
        let o = j.to_object("attached[0]").unwrap();
        assert_eq!(o.pose_in_tcp.position(), [0.0, 0.0, 0.05]);
        let j: AttachedObjectJson =
            serde_json::from_str(r#"{"id": "part", "sphere": {"radius": 0.03}}"#).unwrap();
        assert_eq!(
            j.to_object("attached[0]").unwrap_err().field(),
            "attached[0].pose_in_tcp"
        );
    }
}
