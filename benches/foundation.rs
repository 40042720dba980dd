//! Foundation benchmarks: FK of the TCP, one full self-collision check, validation of a 64-waypoint
//! constrained trajectory, time-optimal retiming of a 64-point path; a configuration and the
//! validation against a 50-object scene (`cargo bench --features bench --bench foundation -- scene/ 50`).
//!
//! `cargo bench --features bench --bench foundation -- --warm-up-time 1 --measurement-time 3`

use criterion::{Criterion, criterion_group, criterion_main};
use deft::embodiment::{Embodiment, JointFailure};
use deft::trajectory::timing::{
    Derivatives, JointLimits, RetimeOptions, min_jerk_path, min_jerk_rest_to_rest,
    retime_time_optimal,
};
use deft::validate::Validator;
use deft::{DOF, Problem, Robot, Task, Trajectory};
use nalgebra::{Matrix3, Matrix6, Vector3, Vector6};
use std::hint::black_box;

use deft::robot::READY;

/// A level, straight push from READY (TCP +0.15 m x, +0.1 m y, orientation kept) by damped least
/// squares at the min-jerk profile: 64 waypoints over 4 s, the kind of trajectory the service
/// validates for a constrained request.
fn constrained_push(r: &Robot) -> Trajectory {
    let n = 64;
    let tcp = r.tcp_link();
    let start = r.tcp(&READY);
    let (p0, rot) = (start.translation.vector, *start.rotation.matrix());
    let d = Vector3::new(0.15, 0.1, 0.0);
    let mut q = READY;
    let mut out = vec![READY];
    for k in 1..n {
        let tau = k as f64 / (n - 1) as f64;
        let s = tau * tau * tau * (10.0 - 15.0 * tau + 6.0 * tau * tau);
        let p = p0 + d * s;
        for _ in 0..30 {
            let pose = r.tcp(&q);
            let ep = p - pose.translation.vector;
            let re: Matrix3<f64> = rot * pose.rotation.matrix().transpose();
            let w = 0.5
                * Vector3::new(
                    re[(2, 1)] - re[(1, 2)],
                    re[(0, 2)] - re[(2, 0)],
                    re[(1, 0)] - re[(0, 1)],
                );
            let e = Vector6::new(ep.x, ep.y, ep.z, w.x, w.y, w.z);
            if e.norm() < 1e-10 {
                break;
            }
            let j = r.jacobian(&q, tcp);
            let jjt: Matrix6<f64> = j * j.transpose() + Matrix6::identity() * 1e-6;
            let dq = j.transpose() * jjt.try_inverse().expect("invertible") * e;
            for i in 0..DOF {
                q[i] += dq[i];
            }
        }
        out.push(q);
    }
    Trajectory::from_positions(out, 4.0 / (n - 1) as f64).expect("trajectory")
}

fn bench(c: &mut Criterion) {
    let r = Robot::panda().expect("robot");
    let q = [0.3, -0.2, 0.5, -1.8, 0.4, 1.9, -0.6];

    c.bench_function("fk/tcp", |b| b.iter(|| r.tcp(black_box(&q))));
    c.bench_function("fk/all_frames", |b| b.iter(|| r.frames(black_box(&q))));
    c.bench_function("collision/in_self_collision (free, full check)", |b| {
        b.iter(|| r.in_self_collision(black_box(&READY)))
    });
    c.bench_function("collision/closest_self_contact", |b| {
        b.iter(|| r.closest_self_contact(black_box(&READY)))
    });
    c.bench_function("collision/floor_clearance", |b| {
        b.iter(|| r.floor_clearance(black_box(&READY)))
    });
    // The floor check on the tuned spheres, as before the covering model (the same code on
    // a robot whose environment spheres are the tuned ones), and the covering model through a probe.
    let mut tuned = r.clone();
    for l in &mut tuned.links {
        l.environment_spheres = l.spheres.clone();
        l.environment_bounding = l.bounding;
    }
    c.bench_function("collision/floor_clearance tuned spheres (before)", |b| {
        b.iter(|| tuned.floor_clearance(black_box(&READY)))
    });
    let low = [0.0, 1.2, 0.0, -0.5, 0.0, 1.5, 0.0];
    c.bench_function("collision/floor_clearance low arm", |b| {
        b.iter(|| r.floor_clearance(black_box(&low)))
    });
    c.bench_function(
        "collision/floor_clearance low arm tuned spheres (before)",
        |b| b.iter(|| tuned.floor_clearance(black_box(&low))),
    );

    bench_lanes(c, &r);

    let v = Validator::new(&r);
    let push = constrained_push(&r);
    let goal = *push.positions.last().expect("goal");
    let cp = Problem::nominal(&r, READY, goal, Task::Constrained, 5.0).expect("problem");
    assert!(
        v.validate(&cp, &push).valid,
        "{}",
        v.validate(&cp, &push).summary()
    );
    c.bench_function("validate/constrained_64 (full report)", |b| {
        b.iter(|| v.validate(black_box(&cp), black_box(&push)))
    });
    c.bench_function("validate/constrained_64 is_valid", |b| {
        b.iter(|| v.is_valid(black_box(&cp), black_box(&push)))
    });
    let mut g = READY;
    g[0] += 1.0;
    g[1] += 0.3;
    g[3] += 0.4;
    g[5] -= 0.3;
    let free = min_jerk_rest_to_rest(&READY, &g, 3.0, 64).expect("min jerk");
    let up = Problem::nominal(&r, READY, g, Task::Unconstrained, 5.0).expect("problem");
    assert!(v.validate(&up, &free).valid);
    c.bench_function(
        "validate/unconstrained_64 with velocities (full report)",
        |b| b.iter(|| v.validate(black_box(&up), black_box(&free))),
    );
    // The same validations without the real-surface self check (`self_surface`), for its cost.
    let tuned_only = r.with_surface(None);
    let vt = Validator::new(&tuned_only);
    c.bench_function(
        "validate/constrained_64 (full report) without self_surface",
        |b| b.iter(|| vt.validate(black_box(&cp), black_box(&push))),
    );
    c.bench_function(
        "validate/constrained_64 is_valid without self_surface",
        |b| b.iter(|| vt.is_valid(black_box(&cp), black_box(&push))),
    );
    c.bench_function(
        "validate/unconstrained_64 with velocities (full report) without self_surface",
        |b| b.iter(|| vt.validate(black_box(&up), black_box(&free))),
    );
    let surface = r.surface().expect("the Panda's surface points");
    let frames = r.frames(&READY);
    let poses: Vec<_> = (0..r.links.len())
        .map(|l| r.link_pose(&frames, l))
        .collect();
    c.bench_function(
        "collision/self_surface exact, one configuration (READY)",
        |b| b.iter(|| surface.closest_pair_below(&r, black_box(&poses), f64::INFINITY)),
    );
    c.bench_function(
        "collision/self_surface below 0, one configuration (READY)",
        |b| b.iter(|| surface.closest_pair_below(&r, black_box(&poses), 0.0)),
    );

    // Retiming: the 64 waypoints of the constrained push, nominal limits and a slowed joint.
    let e = Embodiment::nominal(&r.limits);
    let nominal = JointLimits::for_embodiment(&e, &r.limits);
    c.bench_function("timing/retime_time_optimal 64 points", |b| {
        let opts = RetimeOptions {
            max_duration: Some(10.0),
            n_points: Some(64),
            ..RetimeOptions::default()
        };
        b.iter(|| retime_time_optimal(black_box(&push.positions), &nominal, &opts))
    });
    let slowed = Embodiment::from_failures(
        &[JointFailure::VelocityScale {
            joint: 1,
            factor: 0.1,
        }],
        &r.limits,
    )
    .expect("failure");
    c.bench_function(
        "timing/retime_time_optimal 64 points, slowed joint, analytic",
        |b| {
            let limits = JointLimits::for_embodiment(&slowed, &r.limits);
            let opts = RetimeOptions {
                n_points: Some(64),
                derivatives: Derivatives::Analytic,
                ..RetimeOptions::default()
            };
            b.iter(|| retime_time_optimal(black_box(&push.positions), &limits, &opts))
        },
    );
    c.bench_function("timing/min_jerk_path 64 points", |b| {
        b.iter(|| min_jerk_path(black_box(&push.positions), 4.0, 64))
    });
}

/// `n` objects (boxes, spheres, cylinders of 2–12 cm at random poses in the arm's workspace)
/// none of which touches the constrained push: a cluttered cell in which every configuration of the
/// push is free, so that each check measures the full query rather than an early exit.
/// The batched check against the scalar one: 64 random configurations (about 83 % free, as the
/// samplers draw them), and one long edge checked to the end (free, 60 configurations at 0.05 rad).
fn bench_lanes(c: &mut Criterion, r: &Robot) {
    use deft::robot::CollisionWorld;
    use rand::{RngExt, SeedableRng};
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(5);
    let qs: Vec<deft::Joints> = (0..64)
        .map(|_| std::array::from_fn(|j| rng.random_range(r.limits.q_min[j]..r.limits.q_max[j])))
        .collect();
    let w = CollisionWorld::new(r);
    c.bench_function(
        "lanes/64 random configurations, one at a time (scalar)",
        |b| b.iter(|| qs.iter().filter(|q| w.is_free(black_box(q))).count()),
    );
    c.bench_function("lanes/64 random configurations, free_flags (lanes)", |b| {
        b.iter(|| w.free_flags(black_box(&qs)).iter().filter(|f| **f).count())
    });
    let mut far = READY;
    far[0] += 2.9;
    far[3] += 0.5;
    let reference = w.clone().one_at_a_time();
    assert!(w.segment_is_free(&READY, &far, 0.05));
    c.bench_function(
        "lanes/free edge of 59 configurations, one at a time (scalar)",
        |b| b.iter(|| reference.segment_interior_is_free(black_box(&READY), black_box(&far), 0.05)),
    );
    c.bench_function("lanes/free edge of 59 configurations (lanes)", |b| {
        b.iter(|| w.segment_interior_is_free(black_box(&READY), black_box(&far), 0.05))
    });
}

fn cluttered_scene(r: &Robot, push: &Trajectory, n: usize) -> deft::scene::Scene {
    use deft::pose::Pose;
    use deft::robot::CollisionWorld;
    use deft::scene::{CollisionObject, Scene, Shape};
    use rand::{RngExt, SeedableRng};
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(13);
    let mut objects: Vec<CollisionObject> = Vec::new();
    while objects.len() < n {
        let i = objects.len();
        let q: [f64; 4] = std::array::from_fn(|_| rng.random_range(-1.0..1.0));
        let norm = q.iter().map(|x| x * x).sum::<f64>().sqrt();
        let p = [
            rng.random_range(-0.8..0.8),
            rng.random_range(-0.8..0.8),
            rng.random_range(0.05..1.2),
        ];
        let mut size = || rng.random_range(0.02..0.12);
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
        let o = CollisionObject {
            id: format!("o{i}"),
            pose: Pose::new(p, q.map(|x| x / norm)).expect("pose"),
            shape,
        };
        let one = std::sync::Arc::new(Scene::new(vec![o.clone()], 0.0).expect("scene"));
        let w = CollisionWorld::with_scene(r, Some(one), vec![]);
        if w.path_collision(&push.positions, 0.05).is_none() {
            objects.push(o);
        }
    }
    Scene::new(objects, 0.0).expect("scene")
}

/// One configuration against a 50-object scene ≤ 10 µs; validate-64 with 50
/// objects ≤ 1 ms.
fn bench_scene(c: &mut Criterion) {
    use deft::robot::CollisionWorld;
    use deft::validate::{CheckKind, Tolerances};
    let r = Robot::panda().expect("robot");
    let push = constrained_push(&r);
    let goal = *push.positions.last().expect("goal");
    let cp = Problem::nominal(&r, READY, goal, Task::Constrained, 5.0).expect("problem");
    let scene = std::sync::Arc::new(cluttered_scene(&r, &push, 50));
    // A world from new obstacles computes the fixed base's real-surface distance to every
    // object (once per scene; worlds of the same `Obstacles` share it).
    c.bench_function(
        "scene/50 objects: a world from new obstacles (the base's distances)",
        |b| b.iter(|| CollisionWorld::with_scene(&r, Some(scene.clone()), vec![])),
    );
    let world = CollisionWorld::with_scene(&r, Some(scene), vec![]);
    let mid = push.positions[32];
    let closest = world.closest_scene_contact(&mid).expect("contact");
    assert!(closest.distance > 0.0, "{closest:?}");
    c.bench_function(
        "scene/50 objects: closest contact, one configuration",
        |b| b.iter(|| world.closest_scene_contact(black_box(&mid))),
    );
    c.bench_function(
        "scene/50 objects: clearance (self, floor, scene), one configuration",
        |b| b.iter(|| world.clearance(black_box(&mid))),
    );
    c.bench_function("scene/50 objects: is_free, one configuration", |b| {
        b.iter(|| world.is_free(black_box(&mid)))
    });
    // The cost of the narrow phase (the real surface decides where a covering sphere
    // meets an object): the same queries on the covering spheres alone.
    let spheres_only = world.clone().covering_spheres_only();
    c.bench_function(
        "scene/50 objects: is_free, one configuration, covering spheres only",
        |b| b.iter(|| spheres_only.is_free(black_box(&mid))),
    );
    // Every configuration of the push (64 waypoints, objects near the arm: the narrow phase runs
    // wherever a covering sphere meets one); per configuration = the time / 64.
    c.bench_function("scene/50 objects: is_free, 64 push waypoints", |b| {
        b.iter(|| push.positions.iter().filter(|q| world.is_free(q)).count())
    });
    c.bench_function(
        "scene/50 objects: free_flags, 64 push waypoints (lanes)",
        |b| {
            b.iter(|| {
                world
                    .free_flags(black_box(&push.positions))
                    .iter()
                    .filter(|f| **f)
                    .count()
            })
        },
    );
    c.bench_function(
        "scene/50 objects: is_free, 64 push waypoints, covering spheres only",
        |b| {
            b.iter(|| {
                push.positions
                    .iter()
                    .filter(|q| spheres_only.is_free(q))
                    .count()
            })
        },
    );
    bench_mesh(c, &r, &push);
    let v = Validator::with_world(world.clone(), Tolerances::default()).expect("validator");
    let report = v.validate(&cp, &push);
    assert!(report.valid && report.check(CheckKind::SceneCollision).is_some());
    c.bench_function("validate/constrained_64, 50 objects (full report)", |b| {
        b.iter(|| v.validate(black_box(&cp), black_box(&push)))
    });
    c.bench_function("validate/constrained_64, 50 objects is_valid", |b| {
        b.iter(|| v.is_valid(black_box(&cp), black_box(&push)))
    });
}

/// Target: `is_free` among a 5,000-triangle mesh ≤ 20 µs. A closed UV sphere (4,992
/// triangles, radius 30 cm) under the hand at the push's middle waypoint, raised until the real
/// surface is within 5 mm (the covering spheres reach into it: the narrow phase decides).
fn bench_mesh(c: &mut Criterion, r: &Robot, push: &Trajectory) {
    use deft::pose::Pose;
    use deft::robot::CollisionWorld;
    use deft::scene::{CollisionObject, Mesh, Scene, Shape};
    let mid = push.positions[32];
    let mesh = std::sync::Arc::new(Mesh::uv_sphere(0.3, 40, 64).expect("mesh"));
    assert_eq!(mesh.triangles().len(), 4992);
    let tcp = r.tcp(&mid).translation.vector;
    let at = |dz: f64| {
        let o = CollisionObject {
            id: "fixture".into(),
            pose: Pose::new([tcp.x, tcp.y, tcp.z - dz], [0.0, 0.0, 0.0, 1.0]).expect("pose"),
            shape: Shape::Mesh(mesh.clone()),
        };
        std::sync::Arc::new(Scene::new(vec![o], 0.0).expect("scene"))
    };
    // Raise it until the covering spheres reach into it (the real surface still clear).
    let mut dz = 0.6;
    let _world = loop {
        let w = CollisionWorld::with_scene(r, Some(at(dz)), vec![]);
        if !w.clone().covering_spheres_only().is_free(&mid) {
            break w;
        }
        dz -= 0.0005;
    };
    // Then on until the real surface is within 5 mm: the narrow phase descends the point trees.
    let world = loop {
        let w = CollisionWorld::with_scene(r, Some(at(dz)), vec![]);
        if w.closest_scene_contact(&mid).expect("contact").distance < 0.005 {
            break w;
        }
        dz -= 0.0005;
    };
    let d = world.closest_scene_contact(&mid).expect("contact").distance;
    assert!(d > 0.0 && world.is_free(&mid), "{d}");
    eprintln!("mesh bench: real-surface clearance {d:.4} m, covering spheres overlap");
    let spheres_only = world.clone().covering_spheres_only();
    c.bench_function("mesh/4992 triangles, just below the hand: is_free", |b| {
        b.iter(|| world.is_free(black_box(&mid)))
    });
    c.bench_function(
        "mesh/4992 triangles, just below the hand: is_free, covering spheres only",
        |b| b.iter(|| spheres_only.is_free(black_box(&mid))),
    );
    c.bench_function("mesh/4992 triangles: is_free, 64 push waypoints", |b| {
        b.iter(|| push.positions.iter().filter(|q| world.is_free(q)).count())
    });
}

criterion_group!(benches, bench, bench_scene);
criterion_main!(benches);
