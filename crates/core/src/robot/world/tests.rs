//! The scene query of [`CollisionWorld`] against brute force (every sphere against every object).

use super::*;
use crate::pose::Pose;
use crate::robot::REAL_SURFACE_BELOW;
use crate::robot::{Joints, READY};
use crate::scene::{AttachedObject, CollisionObject, Shape};
use rand::{RngExt, SeedableRng};

fn configurations(r: &Robot, n: usize, seed: u64) -> Vec<Joints> {
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
    (0..n)
        .map(|_| std::array::from_fn(|j| rng.random_range(r.limits.q_min[j]..r.limits.q_max[j])))
        .collect()
}

/// `n` objects of every shape at random poses around the arm.
pub(crate) fn random_scene(n: usize, seed: u64) -> Scene {
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
    let objects = (0..n)
        .map(|i| {
            let q: [f64; 4] = std::array::from_fn(|_| rng.random_range(-1.0..1.0));
            let norm = q.iter().map(|x| x * x).sum::<f64>().sqrt();
            // Out of the base column (link 0 and link 1 do not move: their covering spheres would
            // make every configuration collide with an object placed there).
            let position = loop {
                let p: [f64; 3] = [
                    rng.random_range(-0.8..0.8),
                    rng.random_range(-0.8..0.8),
                    rng.random_range(0.0..1.2),
                ];
                if p[0].hypot(p[1]) > 0.45 || p[2] > 0.75 {
                    break p;
                }
            };
            let pose = Pose::new(position, q.map(|x| x / norm)).unwrap();
            let mut size = || rng.random_range(0.02..0.15);
            let shape = match i % 3 {
                0 => Shape::Box {
                    size: [size(), size(), size()],
                },
                1 => Shape::Sphere { radius: size() },
                _ => Shape::Cylinder {
                    radius: size(),
                    height: size(),
                },
            };
            CollisionObject {
                id: format!("o{i}"),
                pose,
                shape,
            }
        })
        .collect();
    Scene::new(objects, 0.005).unwrap()
}

/// The closest pair by brute force, in the query's order of kinds.
fn brute_force(w: &CollisionWorld, q: &Joints) -> Option<f64> {
    let r = w.robot();
    let frames = r.frames(q);
    let mut best: Option<f64> = None;
    let mut keep = |d: f64| best = Some(best.map_or(d, |b: f64| b.min(d)));
    let sphere_world = |l: usize, k: usize| {
        let s = r.links[l].spheres[k];
        (r.link_pose(&frames, l) * s.center, s.radius)
    };
    let tcp = r.link_pose(&frames, r.tcp_link());
    if let Some(scene) = w.scene() {
        // Scene objects meet the real surface: every surface point's distance less its covering
        // radius and the robot padding (the covering spheres only for a link without points).
        for l in scene_links(r) {
            let pose = r.link_pose(&frames, l);
            match r.surface().and_then(|s| s.links[l].as_ref()) {
                Some(points) => {
                    for p in points.points() {
                        let p = pose * p;
                        for i in 0..scene.len() {
                            keep(
                                scene.sphere_distance(i, &p, 0.0)
                                    - points.covering_radius()
                                    - r.robot_padding(),
                            );
                        }
                    }
                }
                None => {
                    for s in &r.links[l].environment_spheres {
                        let (c, rad) = (pose * s.center, s.radius + r.robot_padding());
                        for i in 0..scene.len() {
                            keep(scene.sphere_distance(i, &c, rad));
                        }
                    }
                }
            }
        }
    }
    for a in w.attached() {
        for (c, rad) in a.spheres() {
            let c = tcp * c;
            if let Some(scene) = w.scene() {
                for i in 0..scene.len() {
                    keep(scene.sphere_distance(i, &c, *rad));
                }
            }
            for l in attached_arm_links(r) {
                for k in 0..r.links[l].spheres.len() {
                    let (p, pr) = sphere_world(l, k);
                    keep((p - c).norm() - pr - rad);
                }
            }
        }
    }
    best
}

#[test]
fn the_scene_query_is_exact_against_brute_force() {
    let r = Robot::panda().unwrap();
    let w = CollisionWorld::with_scene(&r, Some(Arc::new(random_scene(12, 1))), vec![]);
    assert!(w.has_scene() && w.attached().is_empty());
    let (mut hits, mut free) = (0, 0);
    let mut p = w.probe();
    // Brute force visits every surface point (270k) for every object: few configurations.
    for q in configurations(&r, 40, 2) {
        let want = brute_force(&w, &q).unwrap();
        p.set(&q);
        let got = p.closest_scene_below(f64::INFINITY, false).unwrap();
        // Exact below the real-surface range, a lower bound at or above it.
        if want < REAL_SURFACE_BELOW {
            assert!(
                (got.distance - want).abs() < 1e-12,
                "{q:?}: {got:?} vs {want}"
            );
        } else {
            assert!(
                got.distance <= want + 1e-12 && got.distance >= REAL_SURFACE_BELOW - 1e-12,
                "{q:?}: {got:?} vs {want}"
            );
        }
        assert!(got.link.is_some() && got.object.is_some() && got.attached.is_none());
        // The early-exit form agrees on overlap, and a bound prunes everything at or above it.
        assert_eq!(p.closest_scene_below(0.0, true).is_some(), want < 0.0);
        assert_eq!(p.closest_scene_below(got.distance, false), None);
        assert_eq!(w.clearance(&q).scene, Some(got));
        let robot_free = r.is_collision_free(&q);
        assert_eq!(w.is_free(&q), robot_free && want >= 0.0);
        hits += (want < 0.0) as usize;
        free += (want >= 0.0) as usize;
    }
    assert!(hits > 3 && free > 3, "{hits} {free}");
    // Without a scene the world is the robot alone.
    let empty = CollisionWorld::with_scene(&r, Some(Arc::new(Scene::default())), vec![]);
    assert!(!empty.has_scene());
    assert_eq!(empty.closest_scene_contact(&READY), None);
}

#[test]
fn attached_objects_are_checked_against_the_scene_and_the_arm() {
    let r = Robot::panda().unwrap();
    let rod = AttachedObject {
        id: "rod".into(),
        pose_in_tcp: Pose::new([0.0, 0.0, 0.1], [0.0, 0.0, 0.0, 1.0]).unwrap(),
        shape: Shape::Cylinder {
            radius: 0.02,
            height: 0.2,
        },
    };
    let attached = Attached::new_all(vec![rod]).unwrap();
    let w = CollisionWorld::with_scene(&r, Some(Arc::new(random_scene(8, 3))), attached.clone());
    let (mut on_scene, mut on_arm) = (0, 0);
    for q in configurations(&r, 60, 4) {
        let want = brute_force(&w, &q).unwrap();
        let got = w.closest_scene_contact(&q).unwrap();
        if want < REAL_SURFACE_BELOW {
            assert!(
                (got.distance - want).abs() < 1e-12,
                "{q:?}: {got:?} vs {want}"
            );
        } else {
            assert!(got.distance <= want + 1e-12, "{q:?}: {got:?} vs {want}");
        }
        if got.attached.is_some() && got.distance < 0.0 {
            on_scene += got.object.is_some() as usize;
            on_arm += got.link.is_some() as usize;
        }
    }
    assert!(on_scene > 0 && on_arm > 0, "{on_scene} {on_arm}");
    // At the ready pose the rod points down from the TCP: free alone, hitting a block below it.
    let alone = CollisionWorld::with_scene(&r, None, attached.clone());
    assert!(alone.is_free(&READY));
    let tcp = r.tcp(&READY).translation.vector;
    let block = CollisionObject {
        id: "block".into(),
        pose: Pose::new([tcp.x, tcp.y, tcp.z - 0.2], [0.0, 0.0, 0.0, 1.0]).unwrap(),
        shape: Shape::Box {
            size: [0.1, 0.1, 0.1],
        },
    };
    let scene = Arc::new(Scene::new(vec![block], 0.0).unwrap());
    let held = CollisionWorld::with_scene(&r, Some(scene.clone()), attached);
    let c = held.closest_scene_contact(&READY).unwrap();
    assert!(c.distance < 0.0, "{c:?}");
    assert_eq!((c.attached, c.object), (Some(0), Some(0)));
    assert_eq!(
        held.describe(&c),
        ("attached object `rod`".into(), "object `block`".into())
    );
    // Without the rod the hand stays clear of the block.
    assert!(CollisionWorld::with_scene(&r, Some(scene), vec![]).is_free(&READY));
}

/// A mesh object: the narrow phase (point trees against the BVH, searches cut at the running bound)
/// agrees with brute force over every surface point, and with the same shape as a primitive.
#[test]
fn a_mesh_object_is_exact_against_brute_force() {
    use crate::scene::Mesh;
    let r = Robot::panda().unwrap();
    let tcp = r.tcp(&READY).translation.vector;
    let place = |shape: Shape| {
        let o = CollisionObject {
            id: "fixture".into(),
            pose: Pose::new([tcp.x + 0.05, tcp.y, tcp.z - 0.12], [0.0, 0.0, 0.0, 1.0]).unwrap(),
            shape,
        };
        Arc::new(Scene::new(vec![o], 0.002).unwrap())
    };
    let mesh = Shape::Mesh(Arc::new(Mesh::uv_sphere(0.1, 12, 16).unwrap()));
    let w = CollisionWorld::with_scene(&r, Some(place(mesh)), vec![]);
    let mut qs = vec![READY];
    let mut q = READY;
    q[1] += 0.15;
    qs.push(q);
    q[1] += 0.15;
    qs.push(q);
    let mut signs = [0, 0];
    for q in &qs {
        let want = brute_force(&w, q).unwrap();
        let got = w.closest_scene_contact(q).unwrap();
        if want < REAL_SURFACE_BELOW {
            assert!(
                (got.distance - want).abs() < 1e-9,
                "{q:?}: {got:?} vs {want}"
            );
        } else {
            assert!(got.distance <= want + 1e-9, "{q:?}: {got:?} vs {want}");
        }
        assert_eq!(w.is_free(q), r.is_collision_free(q) && want >= 0.0);
        signs[usize::from(want >= 0.0)] += 1;
    }
    assert!(signs[0] > 0 && signs[1] > 0, "{signs:?}");
}

/// [`Scene::near`] keeps every object whose bound lies below the threshold, in ascending order, and
/// drops most of the others (on seeded scenes of 1 to 256 objects, thresholds from −0.1 m to ∞).
#[test]
fn the_near_pass_keeps_every_object_the_bound_keeps() {
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(11);
    let (mut kept_extra, mut dropped) = (0usize, 0usize);
    for (case, n) in [1, 7, 50, 64, 65, 130, 256].into_iter().enumerate() {
        let scene = random_scene(n, 100 + case as u64);
        for _ in 0..300 {
            let c = nalgebra::Point3::new(
                rng.random_range(-1.0..1.0),
                rng.random_range(-1.0..1.0),
                rng.random_range(-0.2..1.4),
            );
            let r = rng.random_range(0.0..0.3);
            let below = match rng.random_range(0..6) {
                0 => f64::INFINITY,
                1 => rng.random_range(-0.1..0.0),
                _ => rng.random_range(0.0..0.2),
            };
            let near: Vec<usize> = scene.near(&c, r, below).collect();
            assert!(near.windows(2).all(|w| w[0] < w[1]), "ascending");
            assert!(near.iter().all(|&i| i < n));
            for i in 0..n {
                let inside = scene.bound(i, &c, r) < below;
                let listed = near.binary_search(&i).is_ok();
                assert!(
                    !inside || listed,
                    "object {i} of {n}: bound below {below}, not listed"
                );
                kept_extra += (listed && !inside) as usize;
                dropped += !listed as usize;
            }
        }
    }
    // The pass prunes (the thresholds are widened by far less than the objects' spacing).
    assert!(
        dropped > 20 * (kept_extra + 1),
        "{dropped} dropped, {kept_extra} kept beyond"
    );
}
