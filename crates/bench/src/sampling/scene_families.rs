//! Seeded, procedural collision scenes for the scene benchmark, modelled on MotionBenchMaker's
//! families: a table with objects on it, a shelf with 2–3 levels, two bins, a cage, a wall in front
//! of the arm; and `near` (issue 22): a table, bins or shelf scene (by seed) whose benchmark pairs
//! have both endpoints in near contact (`eval::scene_pairs`, pair kind `near`). Poses and sizes are drawn from each family's ranges; every object keeps out of the
//! arm's base column (a cylinder of radius [`BASE_CLEARANCE`] around the base axis), so the arm's
//! first two links never start in collision.
//!
//! A scene is written as the JSON of `deft.v1.Scene` (`{"objects": [{"id", "pose": {"position",
//! "orientation"}, "box": {"size"}} | "sphere": {"radius"} | "cylinder": {"radius", "height"}],
//! "padding"}`), the format `deft plan --scene` reads, so the generator needs nothing of the
//! collision code and a drawn scene can be saved and replayed as it is.
//!
//! ```
//! use deft_bench::sampling::scene_families::{Family, draw_scene};
//! let a = draw_scene(Family::Shelf, 7);
//! assert_eq!(a, draw_scene(Family::Shelf, 7));
//! assert!(a.objects.len() >= 6);
//! ```

use super::rng;
use deft_core::scene::Scene;
use rand::RngExt;
use serde::Serialize;
use std::f64::consts::PI;

/// No object comes nearer than this (m) to the base axis below [`BASE_COLUMN_HEIGHT`].
pub const BASE_CLEARANCE: f64 = 0.25;
/// Height (m) of the kept-free base column.
pub const BASE_COLUMN_HEIGHT: f64 = 0.45;

/// A scene family.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Family {
    Table,
    Shelf,
    Bins,
    Cage,
    Wall,
    /// Near contact (issue 22): the scene of [`Family::near_base`], pairs of kind `near`.
    Near,
}

impl Family {
    pub const ALL: [Family; 6] = [
        Family::Table,
        Family::Shelf,
        Family::Bins,
        Family::Cage,
        Family::Wall,
        Family::Near,
    ];

    /// The family whose scene a `near` scene of `seed` is: a table, bins or a shelf.
    pub fn near_base(seed: u64) -> Family {
        [Family::Table, Family::Bins, Family::Shelf][(seed % 3) as usize]
    }

    pub fn name(self) -> &'static str {
        match self {
            Family::Table => "table",
            Family::Shelf => "shelf",
            Family::Bins => "bins",
            Family::Cage => "cage",
            Family::Wall => "wall",
            Family::Near => "near",
        }
    }

    /// Position in [`Family::ALL`].
    pub fn index(self) -> usize {
        self as usize
    }

    /// The family of a name (`table`, `shelf`, `bins`, `cage`, `wall`).
    pub fn parse(name: &str) -> Option<Family> {
        Family::ALL.into_iter().find(|f| f.name() == name)
    }
}

/// A set of families (a bit per [`Family::ALL`] entry): cheap to copy, serialised as the list of
/// names in [`Family::ALL`] order (the data generator's `--scenes`).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Hash)]
pub struct FamilySet(u8);

impl FamilySet {
    /// The set of `families`.
    pub fn of(families: &[Family]) -> Self {
        FamilySet(families.iter().fold(0, |m, f| m | (1 << f.index())))
    }

    pub fn is_empty(&self) -> bool {
        self.0 == 0
    }

    /// The members, in [`Family::ALL`] order.
    pub fn families(&self) -> Vec<Family> {
        Family::ALL
            .into_iter()
            .filter(|f| self.0 & (1 << f.index()) != 0)
            .collect()
    }
}

impl Serialize for FamilySet {
    fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        s.collect_seq(self.families().iter().map(|f| f.name()))
    }
}

/// A shape as the proto's oneof.
#[derive(Debug, Clone, PartialEq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum ShapeJson {
    /// Full extents x, y, z (m).
    Box {
        size: [f64; 3],
    },
    Sphere {
        radius: f64,
    },
    /// Axis = the object's z.
    Cylinder {
        radius: f64,
        height: f64,
    },
}

/// A pose as the proto's (position m, unit quaternion x, y, z, w; the robot base frame).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct PoseJson {
    pub position: [f64; 3],
    pub orientation: [f64; 4],
}

/// One object.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ObjectJson {
    pub id: String,
    pub pose: PoseJson,
    #[serde(flatten)]
    pub shape: ShapeJson,
}

/// A drawn scene, serialised as `deft.v1.Scene`'s JSON.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct SceneJson {
    pub objects: Vec<ObjectJson>,
    pub padding: f64,
}

/// Rotation by `yaw` about z as a quaternion.
fn yaw_quaternion(yaw: f64) -> [f64; 4] {
    let (s, c) = (0.5 * yaw).sin_cos();
    [0.0, 0.0, s, c]
}

/// `p` (in the frame at `origin` turned by `yaw`) in the base frame.
fn place(origin: [f64; 3], yaw: f64, p: [f64; 3]) -> [f64; 3] {
    let (s, c) = yaw.sin_cos();
    [
        origin[0] + c * p[0] - s * p[1],
        origin[1] + s * p[0] + c * p[1],
        origin[2] + p[2],
    ]
}

struct Builder {
    objects: Vec<ObjectJson>,
}

impl Builder {
    fn add(&mut self, id: String, position: [f64; 3], yaw: f64, shape: ShapeJson) {
        self.objects.push(ObjectJson {
            id,
            pose: PoseJson {
                position,
                orientation: yaw_quaternion(yaw),
            },
            shape,
        });
    }

    /// A box of full extents `size` centred at `centre` (in the frame `origin`, `yaw`).
    fn boxed(&mut self, id: String, origin: [f64; 3], yaw: f64, centre: [f64; 3], size: [f64; 3]) {
        self.add(id, place(origin, yaw, centre), yaw, ShapeJson::Box { size });
    }
}

/// The `deft.v1.Scene` JSON of a drawn scene as the collision code's `Scene`.
pub fn to_scene(json: &SceneJson) -> Result<Scene, String> {
    let text = serde_json::to_string(json).map_err(|e| e.to_string())?;
    Scene::from_json(&text).map_err(|e| e.to_string())
}

/// Draws a scene of `family` from `seed` (the same seed, the same scene).
pub fn draw_scene(family: Family, seed: u64) -> SceneJson {
    if family == Family::Near {
        return draw_scene(Family::near_base(seed), seed);
    }
    let mut r = rng(seed);
    let mut u = |lo: f64, hi: f64| lo + (hi - lo) * r.random::<f64>();
    let mut b = Builder {
        objects: Vec::new(),
    };
    match family {
        Family::Table => {
            // A table top in front of the arm, objects standing on it.
            let (depth, width, thick) = (u(0.5, 0.7), u(1.0, 1.4), 0.04);
            let (x, y, top) = (
                u(0.35, 0.45) + 0.5 * depth - 0.1,
                u(-0.1, 0.1),
                u(0.05, 0.25),
            );
            let near = x - 0.5 * depth;
            b.boxed(
                "table".into(),
                [x, y, top - 0.5 * thick],
                0.0,
                [0.0; 3],
                [depth, width, thick],
            );
            let n = 3 + (u(0.0, 4.0) as usize).min(3);
            for i in 0..n {
                // Positions on the top, out of the base column.
                let (px, py) = loop {
                    let px = u(near.max(BASE_CLEARANCE) + 0.05, x + 0.5 * depth - 0.05);
                    let py = u(y - 0.5 * width + 0.05, y + 0.5 * width - 0.05);
                    if px.hypot(py) > BASE_CLEARANCE + 0.1 {
                        break (px, py);
                    }
                };
                let height = u(0.06, 0.25);
                if u(0.0, 1.0) < 0.5 {
                    let (sx, sy) = (u(0.04, 0.12), u(0.04, 0.12));
                    let yaw = u(-PI, PI);
                    b.add(
                        format!("box{i}"),
                        [px, py, top + 0.5 * height],
                        yaw,
                        ShapeJson::Box {
                            size: [sx, sy, height],
                        },
                    );
                } else {
                    b.add(
                        format!("cylinder{i}"),
                        [px, py, top + 0.5 * height],
                        0.0,
                        ShapeJson::Cylinder {
                            radius: u(0.02, 0.05),
                            height,
                        },
                    );
                }
            }
        }
        Family::Shelf => {
            // Boards in the frame of the shelf's front centre: x away from the arm.
            let (dist, yaw) = (u(0.55, 0.75), u(-0.35, 0.35));
            let origin = [dist * yaw.cos(), dist * yaw.sin(), 0.0];
            let (depth, width, t) = (u(0.3, 0.4), u(0.6, 0.9), 0.02);
            let levels = if u(0.0, 1.0) < 0.5 { 2 } else { 3 };
            let (first, gap) = (u(0.2, 0.35), u(0.25, 0.35));
            let top = first + gap * levels as f64;
            for k in 0..=levels {
                let z = first + gap * k as f64;
                b.boxed(
                    format!("board{k}"),
                    origin,
                    yaw,
                    [0.5 * depth, 0.0, z - 0.5 * t],
                    [depth, width, t],
                );
            }
            for (side, y) in [("left", 0.5 * width), ("right", -0.5 * width)] {
                b.boxed(
                    format!("side_{side}"),
                    origin,
                    yaw,
                    [0.5 * depth, y, 0.5 * top],
                    [depth, t, top],
                );
            }
            b.boxed(
                "back".into(),
                origin,
                yaw,
                [depth + 0.5 * t, 0.0, 0.5 * top],
                [t, width, top],
            );
        }
        Family::Bins => {
            // Two open bins, left and right of the arm.
            for (name, sign) in [("left", 1.0), ("right", -1.0)] {
                let c = [u(0.4, 0.55), sign * u(0.35, 0.45), 0.0];
                let yaw = u(-0.3, 0.3);
                let (sx, sy, h, t) = (u(0.28, 0.38), u(0.28, 0.38), u(0.12, 0.22), 0.015);
                b.boxed(
                    format!("{name}_bottom"),
                    c,
                    yaw,
                    [0.0, 0.0, 0.5 * t],
                    [sx, sy, t],
                );
                for (wall, x, y, size) in [
                    ("near", -0.5 * sx, 0.0, [t, sy, h]),
                    ("far", 0.5 * sx, 0.0, [t, sy, h]),
                    ("a", 0.0, 0.5 * sy, [sx, t, h]),
                    ("b", 0.0, -0.5 * sy, [sx, t, h]),
                ] {
                    b.boxed(format!("{name}_{wall}"), c, yaw, [x, y, 0.5 * h], size);
                }
            }
        }
        Family::Cage => {
            // Four posts around the workspace and a square frame on top.
            let (hx, hy, h, r) = (u(0.55, 0.7), u(0.55, 0.7), u(1.0, 1.2), u(0.02, 0.03));
            let yaw = u(-0.4, 0.4);
            for (i, (sx, sy)) in [(1.0, 1.0), (1.0, -1.0), (-1.0, -1.0), (-1.0, 1.0)]
                .into_iter()
                .enumerate()
            {
                b.add(
                    format!("post{i}"),
                    place([0.0; 3], yaw, [sx * hx, sy * hy, 0.5 * h]),
                    yaw,
                    ShapeJson::Cylinder {
                        radius: r,
                        height: h,
                    },
                );
            }
            let t = 0.04;
            for (id, c, size) in [
                ("bar_front", [hx, 0.0, h], [t, 2.0 * hy, t]),
                ("bar_back", [-hx, 0.0, h], [t, 2.0 * hy, t]),
                ("bar_left", [0.0, hy, h], [2.0 * hx, t, t]),
                ("bar_right", [0.0, -hy, h], [2.0 * hx, t, t]),
            ] {
                b.boxed(id.into(), [0.0; 3], yaw, c, size);
            }
        }
        Family::Wall => {
            // A wall in front of the arm, low enough to reach over, and a ball above it.
            let (dist, yaw) = (u(0.45, 0.6), u(-0.3, 0.3));
            let origin = [dist * yaw.cos(), dist * yaw.sin(), 0.0];
            let (width, h, t) = (u(0.6, 1.0), u(0.3, 0.55), 0.05);
            b.boxed(
                "wall".into(),
                origin,
                yaw,
                [0.5 * t, 0.0, 0.5 * h],
                [t, width, h],
            );
            let side = if u(0.0, 1.0) < 0.5 { 1.0 } else { -1.0 };
            b.add(
                "ball".into(),
                place(
                    origin,
                    yaw,
                    [u(0.1, 0.25), side * u(0.2, 0.4), h + u(0.15, 0.3)],
                ),
                0.0,
                ShapeJson::Sphere {
                    radius: u(0.04, 0.08),
                },
            );
        }
        // Drawn as its base family above.
        Family::Near => {}
    }
    SceneJson {
        objects: b.objects,
        padding: 0.0,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::collections::BTreeSet;

    /// Radius of a bounding sphere of the shape (about its centre).
    fn bound(s: &ShapeJson) -> f64 {
        match s {
            ShapeJson::Box { size } => 0.5 * size.iter().map(|x| x * x).sum::<f64>().sqrt(),
            ShapeJson::Sphere { radius } => *radius,
            ShapeJson::Cylinder { radius, height } => radius.hypot(0.5 * height),
        }
    }

    /// Distance of the closest point of a z-rotated box (or cylinder, sphere) to the base axis,
    /// by sampling its footprint (exact enough for a 1 cm check).
    fn min_axis_distance(o: &ObjectJson) -> f64 {
        let [x, y, _] = o.pose.position;
        let [_, _, qz, qw] = o.pose.orientation;
        let yaw = 2.0 * qz.atan2(qw);
        let (hx, hy) = match o.shape {
            ShapeJson::Box { size } => (0.5 * size[0], 0.5 * size[1]),
            ShapeJson::Sphere { radius } | ShapeJson::Cylinder { radius, .. } => (radius, radius),
        };
        let mut best = f64::INFINITY;
        for i in 0..=40 {
            for j in 0..=40 {
                let (a, b) = (hx * (i as f64 / 20.0 - 1.0), hy * (j as f64 / 20.0 - 1.0));
                let p = place([x, y, 0.0], yaw, [a, b, 0.0]);
                best = best.min(p[0].hypot(p[1]));
            }
        }
        best
    }

    #[test]
    fn every_family_is_seeded_valid_and_keeps_the_base_free() {
        for family in Family::ALL {
            for seed in 0..30 {
                let s = draw_scene(family, seed);
                assert_eq!(s, draw_scene(family, seed), "{family:?} {seed}");
                assert!(!s.objects.is_empty() && s.objects.len() <= 256);
                let ids: BTreeSet<_> = s.objects.iter().map(|o| o.id.as_str()).collect();
                assert_eq!(ids.len(), s.objects.len(), "ids unique");
                for o in &s.objects {
                    let q = o.pose.orientation;
                    let n = q.iter().map(|x| x * x).sum::<f64>().sqrt();
                    assert!((n - 1.0).abs() < 1e-12);
                    assert!(o.pose.position.iter().all(|x| x.is_finite()));
                    let sizes: Vec<f64> = match o.shape {
                        ShapeJson::Box { size } => size.to_vec(),
                        ShapeJson::Sphere { radius } => vec![radius],
                        ShapeJson::Cylinder { radius, height } => vec![radius, height],
                    };
                    assert!(sizes.iter().all(|&x| x > 0.0 && x < 10.0), "{o:?}");
                    // Out of the base column, or above it.
                    let low = o.pose.position[2] - bound(&o.shape) < BASE_COLUMN_HEIGHT;
                    if low {
                        let d = min_axis_distance(o);
                        assert!(
                            d >= BASE_CLEARANCE - 0.01,
                            "{family:?} {seed}: {} at {d}",
                            o.id
                        );
                    }
                }
            }
        }
        // Different seeds, different scenes.
        assert_ne!(draw_scene(Family::Table, 1), draw_scene(Family::Table, 2));
    }

    #[test]
    fn json_has_the_proto_shape() {
        let s = draw_scene(Family::Wall, 3);
        let v = serde_json::to_value(&s).unwrap();
        let wall = &v["objects"][0];
        assert_eq!(wall["id"], "wall");
        assert_eq!(wall["box"]["size"].as_array().unwrap().len(), 3);
        assert_eq!(wall["pose"]["orientation"].as_array().unwrap().len(), 4);
        assert!(v["objects"][1]["sphere"]["radius"].as_f64().unwrap() > 0.0);
        assert_eq!(v["padding"], 0.0);
        assert_eq!(Family::parse("bins"), Some(Family::Bins));
        assert_eq!(Family::parse("kitchen"), None);
        let set = FamilySet::of(&[Family::Wall, Family::Table]);
        assert_eq!(set.families(), [Family::Table, Family::Wall]);
        assert_eq!(serde_json::to_string(&set).unwrap(), r#"["table","wall"]"#);
        assert!(FamilySet::default().is_empty() && !set.is_empty());
    }
}
