//! Classical planner benchmarks: RRT-Connect on random self-collision problems (nominal robot, empty
//! scene: start and goal uniform and collision free) and on the subset whose straight segment collides,
//! and the Cartesian planner per 64-waypoint path.
//!
//! Besides criterion's estimates (which average over a cycle of problems), the bench prints the
//! median and p95 over the problem set, each problem timed alone: the figure to compare with VAMP's
//! per-problem medians. `cargo bench --features bench --bench planners`.

use criterion::{Criterion, criterion_group};
use deft::classical::{CartesianConfig, RrtConfig, cartesian, distance, path_length, rrt_connect};
use deft::data::{self, GenConfig, TaskSelection};
use deft::robot::CollisionWorld;
use deft::sampling::{self, PairConfig};
use deft::{Embodiment, Joints, Robot};
use std::hint::black_box;
use std::time::{Duration, Instant};

fn problems(robot: &Robot, n: usize, hard: bool, seed: u64) -> Vec<(Joints, Joints)> {
    let e = Embodiment::nominal(&robot.limits);
    let mut rng = sampling::rng(seed);
    let cfg = PairConfig::default();
    (0..n)
        .filter_map(|_| {
            let p = if hard {
                sampling::draw_hard_unconstrained_pair(robot, &e, &mut rng, &cfg)
            } else {
                sampling::draw_unconstrained_pair(robot, &e, &mut rng, &cfg)
            };
            p.ok().map(|p| (p.start, p.goal))
        })
        .collect()
}

fn constrained_problems(robot: &Robot, n: usize, seed: u64) -> Vec<(Joints, Joints)> {
    let e = Embodiment::nominal(&robot.limits);
    let mut rng = sampling::rng(seed);
    let mut out = Vec::new();
    while out.len() < n {
        if let Ok(p) = sampling::draw_constrained_pair(robot, &e, &mut rng, &PairConfig::default())
            && cartesian::plan(robot, &e, &p.start, &p.goal, &CartesianConfig::default()).is_ok()
        {
            out.push((p.start, p.goal));
        }
    }
    out
}

fn percentile(sorted: &[Duration], p: f64) -> Duration {
    sorted[((sorted.len() - 1) as f64 * p).round() as usize]
}

/// Time each problem alone (best of `reps`, to take out scheduler noise), print median and p95.
fn report<F: FnMut(usize) -> bool>(name: &str, n: usize, reps: usize, mut run: F) {
    let mut times = Vec::with_capacity(n);
    let mut solved = 0;
    for i in 0..n {
        let mut best = Duration::MAX;
        let mut ok = false;
        for _ in 0..reps {
            let t = Instant::now();
            ok = run(i);
            best = best.min(t.elapsed());
        }
        solved += ok as usize;
        times.push(best);
    }
    times.sort();
    println!(
        "{name}: {n} problems, {solved} solved; median {:.3} ms, p95 {:.3} ms, max {:.3} ms",
        percentile(&times, 0.5).as_secs_f64() * 1e3,
        percentile(&times, 0.95).as_secs_f64() * 1e3,
        times[times.len() - 1].as_secs_f64() * 1e3
    );
}

fn rrt_summary() {
    let panda = Robot::panda().expect("robot");
    let random = problems(&panda, 300, false, 1);
    let hard = problems(&panda, 100, true, 2);
    // The same problems planned without the real-surface self check, for its cost; and each checked
    // one configuration at a time (the scalar reference), for the lanes' gain.
    for (label, robot, lanes) in [
        ("", panda.clone(), true),
        (" [one at a time]", panda.clone(), false),
        (" [without self_surface]", panda.with_surface(None), true),
        (
            " [without self_surface, one at a time]",
            panda.with_surface(None),
            false,
        ),
    ] {
        rrt_summary_for(label, &robot, lanes, &random, &hard);
    }
}

fn rrt_summary_for(
    label: &str,
    robot: &Robot,
    lanes: bool,
    random: &[(Joints, Joints)],
    hard: &[(Joints, Joints)],
) {
    println!("-- planners{label}");
    let world = if lanes {
        CollisionWorld::new(robot)
    } else {
        CollisionWorld::new(robot).one_at_a_time()
    };
    let robot = robot.clone();
    let e = Embodiment::nominal(&robot.limits);
    let cfg = RrtConfig {
        max_time: None,
        ..RrtConfig::default()
    };
    report("rrt_connect/random", random.len(), 3, |i| {
        let (s, g) = &random[i];
        rrt_connect::plan(
            &world,
            &e,
            s,
            g,
            &RrtConfig {
                seed: i as u64,
                ..cfg
            },
        )
        .is_ok()
    });
    // The search alone (no smoothing), and the path length against the straight distance.
    let raw = RrtConfig {
        shortcut: deft::classical::ShortcutConfig {
            greedy: false,
            iterations: 0,
            patience: 0,
        },
        ..cfg
    };
    for (name, c) in [("", cfg), (" (search only, no smoothing)", raw)] {
        report(
            &format!("rrt_connect/straight-segment-collides{name}"),
            hard.len(),
            3,
            |i| {
                let (s, g) = &hard[i];
                rrt_connect::plan(
                    &world,
                    &e,
                    s,
                    g,
                    &RrtConfig {
                        seed: i as u64,
                        ..c
                    },
                )
                .is_ok()
            },
        );
        let ratios: Vec<f64> = hard
            .iter()
            .enumerate()
            .filter_map(|(i, (s, g))| {
                let p = rrt_connect::plan(
                    &world,
                    &e,
                    s,
                    g,
                    &RrtConfig {
                        seed: i as u64,
                        ..c
                    },
                )
                .ok()?;
                Some(path_length(&p.path) / distance(s, g))
            })
            .collect();
        println!(
            "   mean path length / straight distance {:.3}",
            ratios.iter().sum::<f64>() / ratios.len().max(1) as f64
        );
    }
    // Tree sizes on the hard problems: what nearest-neighbour search has to scan.
    let mut sizes: Vec<usize> = hard
        .iter()
        .enumerate()
        .filter_map(|(i, (s, g))| {
            rrt_connect::plan(
                &world,
                &e,
                s,
                g,
                &RrtConfig {
                    seed: i as u64,
                    ..cfg
                },
            )
            .ok()
            .map(|p| p.stats.start_tree + p.stats.goal_tree)
        })
        .collect();
    sizes.sort();
    if !sizes.is_empty() {
        println!(
            "rrt_connect/straight-segment-collides: nodes in both trees: median {}, p95 {}, max {}",
            sizes[sizes.len() / 2],
            sizes[(sizes.len() - 1) * 95 / 100],
            sizes[sizes.len() - 1]
        );
    }
    let constrained = constrained_problems(&robot, 50, 3);
    let ccfg = CartesianConfig::default();
    report("cartesian/64-waypoints", constrained.len(), 3, |i| {
        let (s, g) = &constrained[i];
        cartesian::plan(&world, &e, s, g, &ccfg).is_ok()
    });
    // The cost of one collision check, for scale.
    let qs: Vec<Joints> = random.iter().map(|p| p.0).collect();
    let t = Instant::now();
    let reps = 200;
    let mut free = 0;
    for _ in 0..reps {
        for q in &qs {
            free += robot.is_collision_free(black_box(q)) as usize;
        }
    }
    println!(
        "is_collision_free: {:.2} µs per configuration ({free} free)",
        t.elapsed().as_secs_f64() * 1e6 / (reps * qs.len()) as f64
    );
}

/// `deft gen-data` throughput per task on all cores (the library call the command makes).
fn generation_summary() {
    let robot = Robot::panda().expect("robot");
    let threads = rayon::current_num_threads();
    for (name, task, count) in [
        ("unconstrained", TaskSelection::Unconstrained, 1000),
        ("constrained", TaskSelection::Constrained, 1000),
        ("both", TaskSelection::Both, 1000),
    ] {
        let dir = tempfile::tempdir().expect("tempdir");
        let config = GenConfig {
            count,
            task,
            seed: 1,
            ..GenConfig::default()
        };
        let t = Instant::now();
        let m = data::generate(&robot, &config, dir.path(), &|_| {}).expect("generate");
        let wall = t.elapsed().as_secs_f64();
        println!(
            "gen-data/{name}: {} trajectories in {wall:.2} s on {threads} threads: {:.0} trajectories/s, \
             acceptance {:.3} ({} attempts)",
            m.count,
            m.count as f64 / wall,
            m.stats.acceptance_rate,
            m.stats.attempts
        );
    }
}

fn benches(c: &mut Criterion) {
    let robot = Robot::panda().expect("robot");
    let e = Embodiment::nominal(&robot.limits);
    let random = problems(&robot, 200, false, 1);
    let hard = problems(&robot, 50, true, 2);
    let cfg = RrtConfig {
        max_time: None,
        ..RrtConfig::default()
    };
    let mut i = 0;
    c.bench_function("rrt_connect/random (cycle of 200)", |b| {
        b.iter(|| {
            i = (i + 1) % random.len();
            let (s, g) = &random[i];
            black_box(rrt_connect::plan(&robot, &e, s, g, &cfg).is_ok())
        })
    });
    let mut i = 0;
    c.bench_function("rrt_connect/straight-segment-collides (cycle of 50)", |b| {
        b.iter(|| {
            i = (i + 1) % hard.len();
            let (s, g) = &hard[i];
            black_box(
                rrt_connect::plan(
                    &robot,
                    &e,
                    s,
                    g,
                    &RrtConfig {
                        seed: i as u64,
                        ..cfg
                    },
                )
                .is_ok(),
            )
        })
    });
    let constrained = constrained_problems(&robot, 20, 3);
    let ccfg = CartesianConfig::default();
    let mut i = 0;
    c.bench_function("cartesian/64-waypoints (cycle of 20)", |b| {
        b.iter(|| {
            i = (i + 1) % constrained.len();
            let (s, g) = &constrained[i];
            black_box(cartesian::plan(&robot, &e, s, g, &ccfg).is_ok())
        })
    });
}

criterion_group! {
    name = group;
    config = Criterion::default().sample_size(20).measurement_time(Duration::from_secs(4)).warm_up_time(Duration::from_secs(1));
    targets = benches
}

fn main() {
    rrt_summary();
    generation_summary();
    if std::env::args().any(|a| a == "--summary-only") {
        return;
    }
    group();
    Criterion::default().configure_from_args().final_summary();
}
