//! Seeded, procedural collision scenes for the scene benchmark, modelled on MotionBenchMaker's
//! families: a table with objects on it, a shelf with 2–3 levels, two bins, a cage, a wall in front
//! of the arm; and `near`: a table, bins or shelf scene (by seed) whose benchmark pairs have both
//! endpoints in near contact (`eval::scene_pairs`, pair kind `near`). Poses and sizes are drawn from
//! each family's ranges; every object keeps out of the arm's base column (a cylinder of radius [`BASE_CLEARANCE`] around the base axis), so the arm's
//! first two links never start in collision.
//!
//! A scene is drawn as core's [`SceneJson`], the JSON of `deft.v1.Scene` (`{"objects": [{"id", "pose":
//! {"position", "orientation"}, "box": {"size"}} | "sphere": {"radius"} | "cylinder": {"radius",
//! "height"}], "padding"}`), the format `deft plan --scene` reads, so a drawn scene can be saved and
//! replayed as it is; `Scene::try_from` makes it the collision code's [`Scene`](deft_core::scene::Scene).
//!
//! ```
//! use deft_bench::sampling::scene_families::{Family, draw_scene};
//! let a = draw_scene(Family::Shelf, 7);
//! assert_eq!(a, draw_scene(Family::Shelf, 7));
//! assert!(a.objects.len() >= 6);
//! ```

use super::rng;
use deft_core::pose::PoseJson;
use deft_core::scene::{BoxJson, CollisionObjectJson, CylinderJson, SceneJson, SphereJson};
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
    /// Near contact: the scene of [`Family::near_base`], pairs of kind `near`.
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

/// An object at `position` turned by `yaw` about z, its shape not yet set.
fn object(id: String, position: [f64; 3], yaw: f64) -> CollisionObjectJson {
    CollisionObjectJson {
        id,
        pose: Some(PoseJson {
            position: position.to_vec(),
            orientation: yaw_quaternion(yaw).to_vec(),
        }),
        box_: None,
        sphere: None,
        cylinder: None,
        mesh: None,
    }
}

struct Builder {
    objects: Vec<CollisionObjectJson>,
}

impl Builder {
    /// A box of full extents `size` (m).
    fn add_box(&mut self, id: String, position: [f64; 3], yaw: f64, size: [f64; 3]) {
        self.objects.push(CollisionObjectJson {
            box_: Some(BoxJson {
                size: size.to_vec(),
            }),
            ..object(id, position, yaw)
        });
    }

    fn add_sphere(&mut self, id: String, position: [f64; 3], yaw: f64, radius: f64) {
        self.objects.push(CollisionObjectJson {
            sphere: Some(SphereJson { radius }),
            ..object(id, position, yaw)
        });
    }

    /// A cylinder, its axis the object's z.
    fn add_cylinder(&mut self, id: String, position: [f64; 3], yaw: f64, radius: f64, height: f64) {
        self.objects.push(CollisionObjectJson {
            cylinder: Some(CylinderJson { radius, height }),
            ..object(id, position, yaw)
        });
    }

    /// A box of full extents `size` centred at `centre` (in the frame `origin`, `yaw`).
    fn boxed(&mut self, id: String, origin: [f64; 3], yaw: f64, centre: [f64; 3], size: [f64; 3]) {
        self.add_box(id, place(origin, yaw, centre), yaw, size);
    }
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
        Family::Table => table(&mut u, &mut b),
        Family::Shelf => shelf(&mut u, &mut b),
        Family::Bins => bins(&mut u, &mut b),
        Family::Cage => cage(&mut u, &mut b),
        Family::Wall => wall(&mut u, &mut b),
        // Drawn as its base family above.
        Family::Near => {}
    }
    SceneJson {
        objects: b.objects,
        padding: 0.0,
    }
}

/// A table top in front of the arm, objects standing on it.
fn table(u: &mut impl FnMut(f64, f64) -> f64, b: &mut Builder) {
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
            b.add_box(
                format!("box{i}"),
                [px, py, top + 0.5 * height],
                yaw,
                [sx, sy, height],
            );
        } else {
            b.add_cylinder(
                format!("cylinder{i}"),
                [px, py, top + 0.5 * height],
                0.0,
                u(0.02, 0.05),
                height,
            );
        }
    }
}

/// Boards in the frame of the shelf's front centre (x away from the arm), two sides and a back.
fn shelf(u: &mut impl FnMut(f64, f64) -> f64, b: &mut Builder) {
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

/// Two open bins, left and right of the arm.
fn bins(u: &mut impl FnMut(f64, f64) -> f64, b: &mut Builder) {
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

/// Four posts around the workspace and a square frame on top.
fn cage(u: &mut impl FnMut(f64, f64) -> f64, b: &mut Builder) {
    let (hx, hy, h, r) = (u(0.55, 0.7), u(0.55, 0.7), u(1.0, 1.2), u(0.02, 0.03));
    let yaw = u(-0.4, 0.4);
    for (i, (sx, sy)) in [(1.0, 1.0), (1.0, -1.0), (-1.0, -1.0), (-1.0, 1.0)]
        .into_iter()
        .enumerate()
    {
        b.add_cylinder(
            format!("post{i}"),
            place([0.0; 3], yaw, [sx * hx, sy * hy, 0.5 * h]),
            yaw,
            r,
            h,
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

/// A wall in front of the arm, low enough to reach over, and a ball above it.
fn wall(u: &mut impl FnMut(f64, f64) -> f64, b: &mut Builder) {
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
    b.add_sphere(
        "ball".into(),
        place(
            origin,
            yaw,
            [u(0.1, 0.25), side * u(0.2, 0.4), h + u(0.15, 0.3)],
        ),
        0.0,
        u(0.04, 0.08),
    );
}

#[cfg(test)]
mod tests {
    use super::*;
    use deft_core::scene::Scene;
    use std::collections::BTreeSet;

    /// The shape of a drawn object: its sizes (box extents; radius; radius and height), a bounding
    /// sphere's radius about its centre, and its footprint's half extents.
    fn shape(o: &CollisionObjectJson) -> (Vec<f64>, f64, (f64, f64)) {
        match (&o.box_, &o.sphere, &o.cylinder) {
            (Some(BoxJson { size }), None, None) => (
                size.clone(),
                0.5 * size.iter().map(|x| x * x).sum::<f64>().sqrt(),
                (0.5 * size[0], 0.5 * size[1]),
            ),
            (None, Some(SphereJson { radius }), None) => {
                (vec![*radius], *radius, (*radius, *radius))
            }
            (None, None, Some(CylinderJson { radius, height })) => (
                vec![*radius, *height],
                radius.hypot(0.5 * height),
                (*radius, *radius),
            ),
            _ => panic!("{o:?} has not exactly one primitive shape"),
        }
    }

    fn pose(o: &CollisionObjectJson) -> ([f64; 3], [f64; 4]) {
        let p = o.pose.as_ref().unwrap();
        (
            p.position.clone().try_into().unwrap(),
            p.orientation.clone().try_into().unwrap(),
        )
    }

    /// Distance of the closest point of a z-rotated box (or cylinder, sphere) to the base axis,
    /// by sampling its footprint (exact enough for a 1 cm check).
    fn min_axis_distance(o: &CollisionObjectJson) -> f64 {
        let ([x, y, _], [_, _, qz, qw]) = pose(o);
        let yaw = 2.0 * qz.atan2(qw);
        let (_, _, (hx, hy)) = shape(o);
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
                assert!(Scene::try_from(&s).is_ok(), "{family:?} {seed}");
                for o in &s.objects {
                    let (position, q) = pose(o);
                    let n = q.iter().map(|x| x * x).sum::<f64>().sqrt();
                    assert!((n - 1.0).abs() < 1e-12);
                    assert!(position.iter().all(|x| x.is_finite()));
                    let (sizes, bound, _) = shape(o);
                    assert!(sizes.iter().all(|&x| x > 0.0 && x < 10.0), "{o:?}");
                    // Out of the base column, or above it.
                    let low = position[2] - bound < BASE_COLUMN_HEIGHT;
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

    /// FNV-1a of the JSON text of drawn scenes, as the scene families drew them with their own JSON
    /// types (before they drew core's `SceneJson`): the same draws, the same text.
    const GOLDEN: [(&str, u64, u64); 48] = [
        ("Table", 0, 0xcbc6296196308747),
        ("Table", 1, 0xf5b3dc22587478ae),
        ("Table", 2, 0x34ccb9ef71e76645),
        ("Table", 3, 0xb2bdc0d17c9a5c31),
        ("Table", 7, 0x835904717464ffb2),
        ("Table", 11, 0x6b1741e17d27fd6d),
        ("Table", 12345, 0x4c10eba38eae318a),
        ("Table", 18446744073709551615, 0xcccc87713ad699ed),
        ("Shelf", 0, 0x4a75913154e86601),
        ("Shelf", 1, 0x1e8bcd385faa90e5),
        ("Shelf", 2, 0x46188131c6dffeb7),
        ("Shelf", 3, 0x129c9913b7b564d8),
        ("Shelf", 7, 0x2ef0184981f34ed2),
        ("Shelf", 11, 0xdae372133b663a07),
        ("Shelf", 12345, 0x8183bab3f6d92b74),
        ("Shelf", 18446744073709551615, 0xaf6bb00227fdc319),
        ("Bins", 0, 0x64edf19e3b9874c9),
        ("Bins", 1, 0x1ba71716e09d070b),
        ("Bins", 2, 0xe86491bfcb17a9c4),
        ("Bins", 3, 0x9e325db3f80e46de),
        ("Bins", 7, 0xe829f50d18d7dc1a),
        ("Bins", 11, 0x753a8bcdeb7f744c),
        ("Bins", 12345, 0x05ab636628bccef6),
        ("Bins", 18446744073709551615, 0x31ac5752ffcb916d),
        ("Cage", 0, 0x8e246d324106fb09),
        ("Cage", 1, 0x2b3d942ad6f20b1d),
        ("Cage", 2, 0x7b5fa3675b9678af),
        ("Cage", 3, 0x976cfd06cff33a2b),
        ("Cage", 7, 0xc8a8fec537729f51),
        ("Cage", 11, 0xe650c30e32a428e1),
        ("Cage", 12345, 0xf5bfd7cd2abe2c31),
        ("Cage", 18446744073709551615, 0xad2cdf4977025f79),
        ("Wall", 0, 0x802806b5feb3d670),
        ("Wall", 1, 0x0663d646f94f4681),
        ("Wall", 2, 0xd7458223b1674311),
        ("Wall", 3, 0xb4c1b10f1e626dfb),
        ("Wall", 7, 0xaf0b008a3facdeca),
        ("Wall", 11, 0x311d53e7bc355d28),
        ("Wall", 12345, 0xaba1b87a6734731b),
        ("Wall", 18446744073709551615, 0xc47e307647169875),
        ("Near", 0, 0xcbc6296196308747),
        ("Near", 1, 0x1ba71716e09d070b),
        ("Near", 2, 0x46188131c6dffeb7),
        ("Near", 3, 0xb2bdc0d17c9a5c31),
        ("Near", 7, 0xe829f50d18d7dc1a),
        ("Near", 11, 0xdae372133b663a07),
        ("Near", 12345, 0x4c10eba38eae318a),
        ("Near", 18446744073709551615, 0xcccc87713ad699ed),
    ];

    #[test]
    fn drawn_scenes_keep_their_json_text() {
        let mut seen = 0;
        for family in Family::ALL {
            for &(_, seed, want) in GOLDEN.iter().filter(|g| g.0 == format!("{family:?}")) {
                let text = serde_json::to_string(&draw_scene(family, seed)).unwrap();
                let h = text.bytes().fold(0xcbf2_9ce4_8422_2325u64, |h, b| {
                    (h ^ b as u64).wrapping_mul(0x0100_0000_01b3)
                });
                assert_eq!(h, want, "{family:?} {seed}: {text}");
                seen += 1;
            }
        }
        assert_eq!(seen, GOLDEN.len());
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
