//! The training-data generator end to end: shards read back with the safetensors reader, every stored
//! trajectory checked by the validator against its own ξ, byte-identical output for the same seed with
//! 1 and 2 threads, per-sample regeneration from the stored seed, and the manifest's fields.

use deft::data::{self, GenConfig, SampleConfig, TaskSelection, read_shard};
use deft::validate::Validator;
use deft::{DOF, Embodiment, Problem, Robot, Task, Trajectory};
use std::path::Path;

fn config(count: usize, seed: u64) -> GenConfig {
    GenConfig {
        count,
        task: TaskSelection::Both,
        seed,
        shard_size: 16,
        ..GenConfig::default()
    }
}

fn run(robot: &Robot, config: &GenConfig, out: &Path, threads: usize) -> data::Manifest {
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()
        .unwrap();
    pool.install(|| data::generate(robot, config, out, &|_| {}))
        .unwrap()
}

#[test]
fn every_stored_trajectory_passes_the_validator_with_its_own_xi() {
    let robot = Robot::panda().unwrap();
    let dir = tempfile::tempdir().unwrap();
    let cfg = config(48, 11);
    let manifest = run(&robot, &cfg, dir.path(), 2);
    assert_eq!(manifest.count, 48);
    assert_eq!(manifest.shards.iter().map(|s| s.count).sum::<usize>(), 48);
    assert_eq!(manifest.shards.len(), 3);
    let validator = Validator::new(&robot);
    let (mut n, mut tasks, mut locked_seen) = (0, [0usize; 2], 0);
    for entry in &manifest.shards {
        let shard = read_shard(&dir.path().join(&entry.file)).unwrap();
        assert_eq!(shard.samples.len(), entry.count);
        assert_eq!(shard.horizon, 64);
        assert!((shard.dt - 5.0 / 63.0).abs() < 1e-12);
        assert_eq!(shard.joint_names, robot.joint_names);
        for s in &shard.samples {
            let xi = Embodiment::from_xi(&s.embodiment, &robot.limits).unwrap();
            let times = (0..shard.horizon).map(|k| k as f64 * shard.dt).collect();
            let t = Trajectory::new(times, s.positions.clone(), Some(s.velocities.clone()), None)
                .unwrap();
            let task = Task::from_index(s.task as usize).unwrap();
            let (start, goal) = (s.positions[0], s.positions[shard.horizon - 1]);
            let problem = Problem::new(start, goal, xi, task, 5.0).unwrap();
            let report = validator.validate(&problem, &t);
            assert!(report.valid, "sample seed {}: {}", s.seed, report.summary());
            // Rest to rest.
            assert!(
                s.velocities[0]
                    .iter()
                    .chain(&s.velocities[shard.horizon - 1])
                    .all(|v| v.abs() < 1e-6)
            );
            // A locked joint never moves.
            for j in 0..DOF {
                if xi.is_locked(j) {
                    locked_seen += 1;
                    assert!(
                        s.positions.iter().all(|q| q[j] == start[j]),
                        "joint {j} moved"
                    );
                    assert!(s.velocities.iter().all(|v| v[j].abs() < 1e-9));
                }
            }
            // Both tasks alternate, starting with unconstrained.
            assert_eq!(s.task as usize, n % 2);
            tasks[s.task as usize] += 1;
            n += 1;
        }
    }
    assert_eq!(tasks, [24, 24]);
    assert!(
        locked_seen > 0,
        "no locked joint in 48 samples: the check above never ran"
    );
}

#[test]
fn same_seed_same_bytes_with_one_and_two_threads() {
    let robot = Robot::panda().unwrap();
    let (a, b, c) = (
        tempfile::tempdir().unwrap(),
        tempfile::tempdir().unwrap(),
        tempfile::tempdir().unwrap(),
    );
    let cfg = config(40, 5);
    let m1 = run(&robot, &cfg, a.path(), 1);
    let m2 = run(&robot, &cfg, b.path(), 2);
    assert_eq!(m1, m2);
    let mut files: Vec<String> = m1.shards.iter().map(|s| s.file.clone()).collect();
    files.push("manifest.json".into());
    for f in &files {
        let (x, y) = (
            std::fs::read(a.path().join(f)).unwrap(),
            std::fs::read(b.path().join(f)).unwrap(),
        );
        assert!(x == y, "{f} differs between 1 and 2 threads");
    }
    // Another seed gives other data.
    run(&robot, &config(40, 6), c.path(), 2);
    let (x, y) = (
        std::fs::read(a.path().join(&files[0])).unwrap(),
        std::fs::read(c.path().join(&files[0])).unwrap(),
    );
    assert_ne!(x, y);
}

#[test]
fn a_stored_seed_regenerates_its_sample_alone() {
    let robot = Robot::panda().unwrap();
    let dir = tempfile::tempdir().unwrap();
    let cfg = GenConfig {
        task: TaskSelection::Constrained,
        ..config(6, 2)
    };
    let m = run(&robot, &cfg, dir.path(), 2);
    let shard = read_shard(&dir.path().join(&m.shards[0].file)).unwrap();
    for s in shard.samples.iter().rev().take(3) {
        let task = Task::from_index(s.task as usize).unwrap();
        let again = data::generate_sample(&robot, &cfg.sample, task, s.seed).unwrap();
        assert_eq!(again.trajectory.positions, s.positions);
        assert_eq!(again.embodiment.to_xi(), s.embodiment);
    }
}

#[test]
fn manifest_follows_the_dataset_format() {
    let robot = Robot::panda().unwrap();
    let dir = tempfile::tempdir().unwrap();
    let cfg = GenConfig {
        task: TaskSelection::Unconstrained,
        sample: SampleConfig {
            hard_share: 1.0,
            ..SampleConfig::default()
        },
        ..config(10, 8)
    };
    run(&robot, &cfg, dir.path(), 2);
    let text = std::fs::read_to_string(dir.path().join("manifest.json")).unwrap();
    let m: serde_json::Value = serde_json::from_str(&text).unwrap();
    assert_eq!(m["schema"], "deft-dataset/1");
    assert_eq!(m["count"], 10);
    assert_eq!(m["horizon"], 64);
    assert!((m["dt"].as_f64().unwrap() - 0.07936507936507936).abs() < 1e-15);
    assert_eq!(m["joint_names"].as_array().unwrap().len(), 7);
    assert_eq!(
        m["task_order"],
        serde_json::json!(["unconstrained", "constrained"])
    );
    assert_eq!(m["shards"][0]["file"], "shard-00000.safetensors");
    assert_eq!(m["params"]["seed"], 8);
    assert_eq!(m["params"]["task"], "unconstrained");
    assert_eq!(m["params"]["sample"]["hard_share"], 1.0);
    let stats = &m["stats"];
    let attempts = stats["attempts"].as_u64().unwrap();
    assert_eq!(stats["accepted"], 10);
    assert!(attempts >= 10);
    assert!((stats["acceptance_rate"].as_f64().unwrap() - 10.0 / attempts as f64).abs() < 1e-12);
    let u = &stats["by_task"]["unconstrained"];
    // Every kept sample was drawn hard, so none of them is solved by the straight segment.
    assert_eq!(u["hard"], 10);
    assert_eq!(u["straight_segment_invalid"], 10);
    let k_total: u64 = stats["k_histogram"]
        .as_object()
        .unwrap()
        .values()
        .map(|v| v.as_u64().unwrap())
        .sum();
    let t_total: u64 = stats["failure_type_histogram"]
        .as_object()
        .unwrap()
        .values()
        .map(|v| v.as_u64().unwrap())
        .sum();
    assert_eq!((k_total, t_total), (10, 10));
    let rejected: u64 = u["rejections"]
        .as_object()
        .unwrap()
        .values()
        .map(|v| v.as_u64().unwrap())
        .sum();
    assert_eq!(rejected + 10, attempts);
}

#[test]
fn bad_options_are_refused() {
    let robot = Robot::panda().unwrap();
    let dir = tempfile::tempdir().unwrap();
    let mut cfg = config(4, 1);
    cfg.sample.hard_share = 1.5;
    let err = data::generate(&robot, &cfg, dir.path(), &|_| {}).unwrap_err();
    assert!(
        matches!(
            err,
            data::DataError::BadOption {
                name: "hard_share",
                ..
            }
        ),
        "{err}"
    );
    let err = data::generate(&robot, &config(0, 1), dir.path(), &|_| {}).unwrap_err();
    assert!(
        matches!(err, data::DataError::BadOption { name: "count", .. }),
        "{err}"
    );
}

/// No generated sample drives a joint against the one-sided velocity range it was
/// planned under (beyond the validator's numeric slack). Before the fix 11 of 175 constrained samples
/// of these 200 slots did (the Cartesian planner's IK and the minimum-jerk timing ignored directions).
#[test]
fn samples_respect_the_one_sided_ranges_they_were_planned_under() {
    let robot = Robot::panda().unwrap();
    let config = SampleConfig::default();
    let mut one_sided = 0;
    for slot in 0..200 {
        let seed = deft::sampling::derive_seed(0, Task::Constrained.index() as u64, slot);
        let Ok(s) = data::generate_sample(&robot, &config, Task::Constrained, seed) else {
            continue;
        };
        let e = &s.planned;
        let mut any = false;
        for v in s.trajectory.fd_velocities() {
            for (j, &vj) in v.iter().enumerate() {
                if e.qd_min[j] >= 0.0 {
                    any = true;
                    assert!(
                        vj >= -deft::validate::ZERO_BOUND_SLACK,
                        "slot {slot} joint {j}: {vj}"
                    );
                }
                if e.qd_max[j] <= 0.0 {
                    any = true;
                    assert!(
                        vj <= deft::validate::ZERO_BOUND_SLACK,
                        "slot {slot} joint {j}: {vj}"
                    );
                }
            }
        }
        one_sided += any as usize;
    }
    assert!(one_sided >= 10, "{one_sided}");
}

/// `SampleConfig::scenes`: every sample records its scene (family, seed), and every stored
/// trajectory read back from the shard is free of that scene (THE validator in the scene's world,
/// `scene_collision` included) with its own ξ; the same seed regenerates the same scene.
#[test]
fn scene_samples_record_their_scene_and_are_free_of_it() {
    use deft::data::SceneRef;
    use deft::planning::Planner;
    use deft::robot::Obstacles;
    use deft::sampling::scene_families::{Family, FamilySet};
    use std::sync::Arc;
    let robot = Robot::panda().unwrap();
    let dir = tempfile::tempdir().unwrap();
    let families = [Family::Table, Family::Shelf, Family::Wall];
    let cfg = GenConfig {
        sample: SampleConfig {
            scenes: FamilySet::of(&families),
            ..SampleConfig::default()
        },
        ..config(6, 5)
    };
    let m = run(&robot, &cfg, dir.path(), 2);
    let shard = read_shard(&dir.path().join(&m.shards[0].file)).unwrap();
    assert_eq!(shard.samples.len(), 6);
    let planner = Planner::new(Arc::new(robot.clone()), None);
    let mut seen = std::collections::BTreeSet::new();
    for s in &shard.samples {
        let (f, scene_seed) = s.scene.expect("a scene sample records its scene");
        let scene = SceneRef::of_sample(cfg.sample.scenes, s.seed).unwrap();
        assert_eq!((scene.family.index() as u8, scene.seed), (f, scene_seed));
        assert!(families.contains(&scene.family));
        seen.insert(f);
        let obstacles = Obstacles::new(Some(Arc::new(scene.scene().unwrap())), Vec::new());
        let task = Task::from_index(s.task as usize).unwrap();
        let e = Embodiment::from_xi(&s.embodiment, &robot.limits).unwrap();
        let n = s.positions.len();
        let problem = Problem::new(s.positions[0], s.positions[n - 1], e, task, 5.0).unwrap();
        let traj = Trajectory::new(
            (0..n).map(|k| k as f64 * shard.dt).collect(),
            s.positions.clone(),
            Some(s.velocities.clone()),
            None,
        )
        .unwrap();
        let report = planner
            .validator_in(None, &obstacles)
            .unwrap()
            .validate(&problem, &traj);
        assert!(report.valid, "sample {}: {}", s.seed, report.summary());
        assert!(
            report
                .checks
                .iter()
                .any(|c| c.name.name() == "scene_collision")
        );
    }
    assert!(seen.len() >= 2, "the families are drawn: {seen:?}");
    // Without scenes the shards carry no scene tensors.
    let plain = tempfile::tempdir().unwrap();
    let m = run(&robot, &config(2, 5), plain.path(), 2);
    let shard = read_shard(&plain.path().join(&m.shards[0].file)).unwrap();
    assert!(shard.samples.iter().all(|s| s.scene.is_none()));
}
