//! The lanes against the scalar check: the FK's error, and verdict for verdict on seeded sets (random
//! configurations and configurations within millimetres of a contact), in every kind of world.

use super::*;
use crate::pose::Pose;
use crate::robot::{CollisionWorld, READY, interpolation_steps, lerp};
use crate::scene::{Attached, AttachedObject, CollisionObject, Scene, Shape};
use rand::{RngExt, SeedableRng};
use std::sync::Arc;

fn configurations(r: &Robot, n: usize, seed: u64) -> Vec<Joints> {
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
    (0..n)
        .map(|_| std::array::from_fn(|j| rng.random_range(r.limits.q_min[j]..r.limits.q_max[j])))
        .collect()
}

/// Configurations on either side of the boundary between free and not free, found by bisecting
/// segments from a free configuration to a colliding one down to `1e-7` of the segment, then taken
/// at offsets of 1e-6 to 1e-3 of it: within micrometres to millimetres of a contact of some layer.
fn near_contact(w: &CollisionWorld, n: usize, seed: u64) -> Vec<Joints> {
    let r = w.robot();
    let all = configurations(r, 4 * n, seed);
    let (free, hit): (Vec<_>, Vec<_>) = all.iter().partition(|q| w.is_free(q));
    let mut out = Vec::new();
    for (a, b) in free.iter().zip(hit.iter()).take(n) {
        let (mut lo, mut hi) = (0.0, 1.0);
        while hi - lo > 1e-7 {
            let mid = 0.5 * (lo + hi);
            if w.is_free(&lerp(a, b, mid)) {
                lo = mid;
            } else {
                hi = mid;
            }
        }
        for off in [-1e-3, -1e-4, -1e-5, -1e-6, 0.0, 1e-6, 1e-5, 1e-4, 1e-3] {
            out.push(lerp(a, b, (lo + off).clamp(0.0, 1.0)));
        }
    }
    out
}

fn boxes_scene() -> Arc<Scene> {
    let object = |id: &str, p: [f64; 3], size: [f64; 3]| CollisionObject {
        id: id.into(),
        pose: Pose::new(p, [0.0, 0.0, 0.0, 1.0]).unwrap(),
        shape: Shape::Box { size },
    };
    let objects = vec![
        object("table", [0.55, 0.0, 0.1], [0.5, 0.8, 0.2]),
        object("post", [0.3, 0.45, 0.5], [0.06, 0.06, 1.0]),
        object("shelf", [-0.2, -0.5, 0.6], [0.4, 0.3, 0.02]),
    ];
    Arc::new(Scene::new(objects, 0.005).unwrap())
}

fn rod() -> Vec<Attached> {
    Attached::new_all(vec![AttachedObject {
        id: "rod".into(),
        pose_in_tcp: Pose::new([0.0, 0.0, 0.1], [0.0, 0.0, 0.0, 1.0]).unwrap(),
        shape: Shape::Cylinder {
            radius: 0.02,
            height: 0.2,
        },
    }])
    .unwrap()
}

#[test]
fn lane_fk_matches_the_scalar_fk() {
    let r = Robot::panda().unwrap();
    let model = r.lanes().unwrap();
    let qs = configurations(&r, 4000, 11);
    let mut worst = 0.0f64;
    for chunk in qs.chunks(LANES) {
        for (l, link) in r.links.iter().enumerate() {
            let t = link.moving_from_link.translation.vector;
            let c = [t.x as f32, t.y as f32, t.z as f32];
            let lanes = model.world_point(chunk, link.moving_frame, c);
            for (k, q) in chunk.iter().enumerate() {
                let p = r.link_pose(&r.frames(q), l).translation.vector;
                for i in 0..3 {
                    worst = worst.max((f64::from(lanes[i][k]) - p[i]).abs());
                }
            }
        }
    }
    eprintln!("largest f32 FK error over 4000 configurations, every link: {worst:.2e} m");
    assert!(worst < f64::from(MARGIN) / 10.0, "{worst}");
}

/// Every lane the lanes decide is decided as the scalar check does; the rest are undecided.
fn assert_lanes_agree(w: &CollisionWorld, qs: &[Joints]) -> (usize, usize, usize) {
    let r = w.robot();
    let model = r.lanes().unwrap();
    let (mut free, mut colliding, mut undecided) = (0, 0, 0);
    for chunk in qs.chunks(LANES) {
        let v = model.decide(
            chunk,
            r.robot_padding(),
            w.environment_surface().is_some(),
            None,
        );
        assert_eq!(v.free & v.colliding, 0);
        for (k, q) in chunk.iter().enumerate() {
            let bit = 1 << k;
            // The robot alone: what the lanes decide (the scene is the scalar check's).
            let mut p = w.probe();
            p.set(q);
            let robot_free = p.lowest_floor_below(0.0).is_none()
                && p.closest_self_below(0.0, true).is_none()
                && p.closest_surface_below(0.0).is_none();
            if v.free & bit != 0 {
                assert!(robot_free, "lanes: free, scalar: not free at {q:?}");
                free += 1;
            } else if v.colliding & bit != 0 {
                assert!(!robot_free, "lanes: colliding, scalar: free at {q:?}");
                colliding += 1;
            } else {
                undecided += 1;
            }
        }
        assert_eq!(
            (v.free | v.colliding) >> chunk.len(),
            0,
            "bits past the batch"
        );
    }
    (free, colliding, undecided)
}

#[test]
fn lanes_decide_as_the_scalar_check() {
    let r = Robot::panda().unwrap();
    let w = CollisionWorld::new(&r);
    let (free, colliding, undecided) = assert_lanes_agree(&w, &configurations(&r, 20_000, 12));
    eprintln!("random: {free} free, {colliding} colliding, {undecided} left to the scalar check");
    assert!(free > 0 && colliding > 0);
    // The lanes do the work on most configurations (the scalar check is left the near ones).
    assert!(undecided * 4 < free + colliding, "{undecided} undecided");
    let near = near_contact(&w, 300, 13);
    let (free, colliding, undecided) = assert_lanes_agree(&w, &near);
    eprintln!("near contact: {free} free, {colliding} colliding, {undecided} undecided");
    assert!(
        undecided > 0,
        "configurations this near contact must reach the scalar check"
    );
}

#[test]
fn lanes_decide_as_the_scalar_check_with_padding_and_without_points() {
    let r = Robot::panda().unwrap();
    let padded = r.with_robot_padding(0.02).unwrap();
    let bare = r.with_surface(None);
    for robot in [&padded, &bare] {
        for w in [
            CollisionWorld::new(robot),
            CollisionWorld::new(robot).covering_spheres_only(),
        ] {
            let (free, colliding, _) = assert_lanes_agree(&w, &configurations(robot, 3000, 14));
            assert!(free > 0 && colliding > 0);
            assert_lanes_agree(&w, &near_contact(&w, 60, 15));
        }
    }
}

#[test]
fn free_flags_are_the_scalar_verdicts_in_every_world() {
    let r = Robot::panda().unwrap();
    let scene = boxes_scene();
    let worlds = [
        CollisionWorld::new(&r),
        CollisionWorld::new(&r).covering_spheres_only(),
        CollisionWorld::with_scene(&r, Some(scene.clone()), vec![]),
        CollisionWorld::with_scene(&r, Some(scene), rod()),
        CollisionWorld::with_scene(&r, None, rod()),
    ];
    for (i, w) in worlds.iter().enumerate() {
        let mut qs = configurations(&r, 2000, 16 + i as u64);
        qs.extend(near_contact(w, 40, 20 + i as u64));
        let flags = w.free_flags(&qs);
        assert_eq!(flags.len(), qs.len());
        let mut free = 0;
        for (q, f) in qs.iter().zip(&flags) {
            assert_eq!(*f, w.is_free(q), "world {i} at {q:?}");
            free += *f as usize;
        }
        assert!(free > 0 && free < qs.len(), "world {i}: {free} free");
    }
}

#[test]
fn segments_and_paths_are_decided_as_one_configuration_at_a_time() {
    let r = Robot::panda().unwrap();
    let worlds = [
        CollisionWorld::new(&r),
        CollisionWorld::with_scene(&r, Some(boxes_scene()), rod()),
    ];
    for w in &worlds {
        let qs = configurations(&r, 400, 30);
        let (mut free, mut blocked) = (0, 0);
        for pair in qs.chunks(2) {
            let (a, b) = (&pair[0], &pair[1]);
            // Shorter segments too: half of them from READY a tenth of the way.
            let b_near = lerp(&READY, b, 0.1);
            for (a, b) in [(a, b), (&READY, &b_near)] {
                let lanes = w.segment_is_free(a, b, 0.05);
                let reference = w.clone().one_at_a_time();
                assert_eq!(
                    lanes,
                    reference.segment_is_free(a, b, 0.05),
                    "{a:?} → {b:?}"
                );
                let steps = interpolation_steps(a, b, 0.05);
                let brute = (1..steps).all(|k| w.is_free(&lerp(a, b, k as f64 / steps as f64)));
                assert_eq!(
                    w.segment_interior_is_free(a, b, 0.05),
                    brute,
                    "{a:?} → {b:?}"
                );
                assert_eq!(w.segment_to_is_free(a, b, 0.05), brute && w.is_free(b));
                if lanes {
                    free += 1;
                } else {
                    blocked += 1;
                }
            }
        }
        assert!(free > 0 && blocked > 0, "{free} free, {blocked} blocked");
        // Paths: the first colliding waypoint, else the first blocked edge.
        for path in qs.chunks(9).map(|c| {
            let mut p: Vec<Joints> = c.iter().map(|q| lerp(&READY, q, 0.15)).collect();
            p.insert(0, READY);
            p
        }) {
            let want = match path.iter().position(|q| !w.is_free(q)) {
                Some(i) => Some((i.saturating_sub(1), i)),
                None => path
                    .windows(2)
                    .position(|e| !w.segment_interior_is_free(&e[0], &e[1], 0.05))
                    .map(|i| (i, i + 1)),
            };
            assert_eq!(w.path_collision(&path, 0.05), want);
        }
    }
}

#[test]
fn the_scene_pass_clears_only_what_the_scalar_query_finds_free() {
    let r = Robot::panda().unwrap();
    let w = CollisionWorld::with_scene(&r, Some(boxes_scene()), vec![]);
    let model = r.lanes().unwrap();
    let sl = w.lanes_scene(f64::from(MARGIN)).unwrap();
    assert!(sl.fixed_clear, "the base is clear of the boxes");
    let mut qs = configurations(&r, 4000, 40);
    qs.extend(near_contact(&w, 60, 41));
    let (mut cleared, mut robot_free) = (0, 0);
    for chunk in qs.chunks(LANES) {
        let v = model.decide(chunk, 0.0, true, Some(sl));
        assert_eq!(
            v.scene_clear & !v.free,
            0,
            "cleared lanes are robot-free lanes"
        );
        for (k, q) in chunk.iter().enumerate() {
            if v.scene_clear & (1 << k) != 0 {
                let mut p = w.probe();
                p.set(q);
                assert!(p.closest_scene_below(0.0, true).is_none(), "{q:?}");
                cleared += 1;
            }
            robot_free += (v.free >> k) as usize & 1;
        }
    }
    eprintln!(
        "scene pass: {cleared} of {robot_free} robot-free configurations cleared without the scalar query"
    );
    assert!(cleared > 0 && cleared < robot_free);
    // Attached objects: no scene pass (the scalar query decides them).
    assert!(
        CollisionWorld::with_scene(&r, Some(boxes_scene()), rod())
            .lanes_scene(1e-4)
            .is_none()
    );
}

/// The scalar queries of the report sweep at `gaps` for `q`: whether each finds nothing below its gap.
fn scalar_finds_nothing(w: &CollisionWorld, q: &Joints, gaps: Gaps) -> (bool, bool, bool) {
    let mut p = w.probe();
    p.set(q);
    (
        p.closest_self_below(gaps.self_spheres, false).is_none(),
        p.closest_surface_below(gaps.surface).is_none(),
        p.lowest_floor_below(gaps.floor).is_none(),
    )
}

#[test]
fn beyond_proves_only_what_the_scalar_queries_would_not_find() {
    let r = Robot::panda().unwrap();
    let padded = r.with_robot_padding(0.01).unwrap();
    let worlds = [
        CollisionWorld::new(&r),
        CollisionWorld::new(&padded),
        CollisionWorld::new(&r).covering_spheres_only(),
    ];
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(77);
    for w in &worlds {
        let model = w.robot().lanes().unwrap();
        let mut qs = configurations(w.robot(), 1200, 78);
        qs.extend(near_contact(w, 40, 79));
        let (mut proven, mut asked) = ([0usize; 3], 0usize);
        for chunk in qs.chunks(LANES) {
            // Each configuration's own values, then gaps around them: below (provable), at, above.
            let mut p = w.probe();
            let truth: Vec<[f64; 3]> = chunk
                .iter()
                .map(|q| {
                    p.set(q);
                    [
                        p.closest_self_below(f64::INFINITY, false)
                            .map_or(f64::INFINITY, |c| c.distance),
                        p.closest_surface_below(0.01).map_or(0.01, |c| c.distance),
                        p.floor_contact().clearance,
                    ]
                })
                .collect();
            for shift in [-0.02, -0.005, -1e-3, -1e-4, 0.0, 1e-4, 0.01] {
                let k = rng.random_range(0..chunk.len());
                let base = truth[k];
                let gaps = Gaps {
                    self_spheres: base[0] + shift,
                    surface: (base[1] + shift).min(0.01),
                    floor: base[2] + shift,
                };
                let b = model.beyond(
                    chunk,
                    w.robot().robot_padding(),
                    w.environment_surface().is_some(),
                    gaps,
                );
                assert_eq!(
                    (b.self_spheres | b.surface | b.floor) >> chunk.len(),
                    0,
                    "bits past the batch"
                );
                for (i, q) in chunk.iter().enumerate() {
                    let (s, t, f) = scalar_finds_nothing(w, q, gaps);
                    let bit = 1 << i;
                    assert!(
                        b.self_spheres & bit == 0 || s,
                        "tuned: proven beyond {gaps:?} at {q:?}"
                    );
                    assert!(
                        b.surface & bit == 0 || t,
                        "surface: proven beyond {gaps:?} at {q:?}"
                    );
                    assert!(
                        b.floor & bit == 0 || f,
                        "floor: proven beyond {gaps:?} at {q:?}"
                    );
                    if i == k && shift <= -1e-3 {
                        asked += 1;
                        proven[0] += (b.self_spheres & bit != 0) as usize;
                        proven[1] += (b.surface & bit != 0) as usize;
                        proven[2] += (b.floor & bit != 0) as usize;
                    }
                }
            }
        }
        // 1 mm or more under a configuration's own value, the lanes nearly always prove it.
        for (name, n) in ["tuned", "surface", "floor"].iter().zip(proven) {
            assert!(n * 10 >= asked * 9, "{name}: {n} of {asked} proven");
        }
    }
    // Gaps too large for f32 prove nothing; so does a world without lanes.
    let w = CollisionWorld::new(&r);
    let qs = configurations(&r, 8, 80);
    let inf = Gaps {
        self_spheres: f64::INFINITY,
        surface: f64::INFINITY,
        floor: f64::INFINITY,
    };
    assert_eq!(w.robot_beyond_lanes(&qs, inf), Beyond::default());
    let low = Gaps {
        self_spheres: -1.0,
        surface: -1.0,
        floor: -1.0,
    };
    assert_eq!(
        w.clone().one_at_a_time().robot_beyond_lanes(&qs, low),
        Beyond::default()
    );
    assert_eq!(
        w.robot_beyond_lanes(&qs, low).floor,
        0xff,
        "everything is above 1 m below the floor"
    );
}
