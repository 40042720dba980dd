//! The collision checks (self-collision, the real surface, the floor) and the robot's world.

#![allow(clippy::needless_range_loop)]

use super::*;

#[test]
fn self_collision_trips_at_a_waypoint_and_between_waypoints() {
    // The tuned spheres alone (the real-surface check has a test of its own).
    let r = robot().with_surface(None);
    let v = Validator::new(&r);
    // Into the folded elbow (the hand comes down onto the upper arm).
    let free = [0.0, 0.0, 0.0, -1.5, 0.0, 1.5, 0.0];
    let folded = [0.0, 0.0, 0.0, -3.0, 0.0, 0.2, 0.0];
    let t = min_jerk_rest_to_rest(&free, &folded, 4.0, 64).unwrap();
    let p = nominal(&r, free, folded, Task::Unconstrained, 10.0);
    let c = only_failure(&v, &p, &t, CheckKind::SelfCollision);
    assert!(c.worst < 0.0);
    let at = c.at.unwrap();
    let links = at.links.unwrap();
    assert!(links[0].starts_with("panda_link"), "{links:?}");
    // Two free waypoints whose straight motion collides in the middle: only the interpolated
    // configurations see it.
    let a = [0.0, 0.42, 0.52, -2.98, -0.97, 0.24, -1.2];
    let b = [0.0, -0.42, -0.52, -3.02, 0.97, 0.16, 1.2];
    assert!(r.is_collision_free(&a) && r.is_collision_free(&b));
    let t = Trajectory::new(vec![0.0, 4.0], vec![a, b], Some(vec![[0.0; DOF]; 2]), None).unwrap();
    let p = nominal(&r, a, b, Task::Unconstrained, 5.0);
    let c = only_failure(&v, &p, &t, CheckKind::SelfCollision);
    let at = c.at.unwrap();
    assert_eq!(at.segment, Some(0));
    assert!(at.fraction.is_some_and(|f| f > 0.0 && f < 1.0));
    assert_eq!(at.waypoint, None);
    // A coarser resolution than the collision's extent can miss it; the default does not.
    let coarse = Validator::with_tolerances(
        &r,
        Tolerances {
            interpolation_resolution: 10.0,
            ..Tolerances::default()
        },
    )
    .unwrap();
    assert!(coarse.validate(&p, &t).valid);
}

/// Where the tuned spheres keep two links apart but their real surfaces come closer than the points
/// can tell apart, `self_surface` fails alone, naming the pair; without surface points the check is
/// absent and the same motion is valid.
#[test]
fn self_surface_trips_where_the_tuned_spheres_pass() {
    let r = robot();
    let v = Validator::new(&r);
    let surface = r.surface().unwrap();
    let (q, frames) =
        crate::robot::surface_contact_configuration(&r).expect("a touching configuration");
    let (a, b, d) = surface.closest_pair_below(&r, &frames, 0.0).unwrap();
    let t = Trajectory::new(vec![0.0, 1.0], vec![q, q], Some(vec![[0.0; DOF]; 2]), None).unwrap();
    let p = nominal(&r, q, q, Task::Unconstrained, 5.0);
    let c = only_failure(&v, &p, &t, CheckKind::SelfSurface);
    assert!(
        (c.worst - d).abs() < 1e-12 && c.worst < -0.002,
        "{} {d}",
        c.worst
    );
    let names = [r.links[a].name.clone(), r.links[b].name.clone()];
    assert_eq!(c.at.unwrap().links, Some(names));
    let without = r.with_surface(None);
    let bare = Validator::new(&without);
    let report = bare.validate(&p, &t);
    assert!(report.valid && report.check(CheckKind::SelfSurface).is_none());
    assert_eq!(report.surface_model, "");
}

#[test]
fn floor_trips_below_z_0() {
    let r = robot();
    let v = Validator::new(&r);
    let a = [0.0, 0.3, 0.0, -0.5, 0.0, 1.5, 0.0];
    let b = [0.0, 1.76, 0.0, -0.07, 0.0, 1.5, 0.0];
    let t = min_jerk_rest_to_rest(&a, &b, 4.0, 64).unwrap();
    let p = nominal(&r, a, b, Task::Unconstrained, 5.0);
    let c = only_failure(&v, &p, &t, CheckKind::Floor);
    // The real surface (panda-surface-v2, less its covering radius) reaches 7.8 cm below the floor
    // here; the covering model (panda-covering-v2, now the broad phase only) 8.2 cm.
    assert!(c.worst < -0.075 && c.worst > -0.08, "{}", c.worst);
    assert!(r.covering_floor_clearance(&b).clearance < c.worst);
    let at = c.at.unwrap();
    assert_eq!(at.waypoint, Some(63));
    assert!(at.link.is_some());
}

#[test]
fn a_validator_of_the_robots_world_reports_as_the_robots() {
    let r = robot();
    let v = Validator::new(&r);
    let w = Validator::with_world(CollisionWorld::new(&r), Tolerances::default()).unwrap();
    for (p, t) in [clean_unconstrained(&r), clean_constrained(&r)] {
        let hurried = Problem {
            max_duration: 1.0,
            ..p
        };
        assert_eq!(w.validate(&p, &t), v.validate(&p, &t));
        assert_eq!(w.validate(&hurried, &t), v.validate(&hurried, &t));
        assert!(!w.validate(&hurried, &t).valid);
    }
    let bad = Tolerances {
        line: f64::NAN,
        ..Tolerances::default()
    };
    assert_eq!(
        Validator::with_world(CollisionWorld::new(&r), bad)
            .unwrap_err()
            .field,
        "line"
    );
}

#[test]
fn collision_worst_matches_the_robot_checker() {
    // The validator's own pruned search finds the same closest pair as Robot::closest_self_contact.
    let r = robot();
    let v = Validator::new(&r);
    let (p, t) = clean_unconstrained(&r);
    let report = v.validate(&p, &t);
    let c = report.check(CheckKind::SelfCollision).unwrap();
    let tol = Tolerances::default().interpolation_resolution;
    let mut best = f64::INFINITY;
    for w in t.positions.windows(2) {
        let steps = interpolation_steps(&w[0], &w[1], tol);
        for i in 0..steps {
            let s = i as f64 / steps as f64;
            let q: Joints = std::array::from_fn(|j| w[0][j] + (w[1][j] - w[0][j]) * s);
            best = best.min(r.closest_self_contact(&q).unwrap().distance);
        }
    }
    best = best.min(
        r.closest_self_contact(t.positions.last().unwrap())
            .unwrap()
            .distance,
    );
    assert!((c.worst - best).abs() < 1e-12, "{} vs {best}", c.worst);
    let f = report.check(CheckKind::Floor).unwrap();
    assert!(f.worst > 0.0);
}

/// The full report skips a robot check wherever the lanes prove a configuration beyond its running
/// worst; the report must be the one that asks every configuration (the scalar reference world):
/// every worst value, limit and location, on motions that collide, graze and stay clear.
#[test]
fn the_report_with_lane_skips_is_the_reference_report() {
    use rand::{RngExt, SeedableRng};
    let r = robot();
    let padded = r.with_robot_padding(0.01).unwrap();
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(91);
    let mut random = |r: &Robot| -> Joints {
        std::array::from_fn(|j| rng.random_range(r.limits.q_min[j]..r.limits.q_max[j]))
    };
    let (mut motions, mut failing) = (0, 0);
    for robot in [&r, &padded] {
        let worlds = [
            CollisionWorld::new(robot),
            CollisionWorld::new(robot).covering_spheres_only(),
        ];
        for w in &worlds {
            let fast = Validator::with_world(w.clone(), Tolerances::default()).unwrap();
            let reference =
                Validator::with_world(w.clone().one_at_a_time(), Tolerances::default()).unwrap();
            for k in 0..60 {
                // Long random motions (most collide), short ones from READY (most are clear).
                let a = if k % 2 == 0 { random(robot) } else { READY };
                let far = random(robot);
                let b = if k % 2 == 0 {
                    far
                } else {
                    crate::robot::lerp(&READY, &far, 0.3)
                };
                let t = min_jerk_rest_to_rest(&a, &b, 4.0, 64).unwrap();
                let p = nominal(robot, a, b, Task::Unconstrained, 5.0);
                let got = fast.validate(&p, &t);
                assert_eq!(got, reference.validate(&p, &t), "{a:?} → {b:?}");
                motions += 1;
                failing += !got.valid as usize;
            }
            let (p, t) = clean_constrained(robot);
            assert_eq!(fast.validate(&p, &t), reference.validate(&p, &t));
        }
    }
    assert!(
        failing > 20 && failing + 20 < motions,
        "{failing} of {motions} failing"
    );
}
