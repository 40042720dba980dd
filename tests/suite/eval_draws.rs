//! `deft eval`'s problems: the same seed gives the same conditions and pairs, a pair seed alone
//! regenerates its condition and pair, shards partition the conditions, presets load and validate.

use deft::eval::draw::{self, shard_range, task_of_pair};
use deft::eval::presets;
use deft::eval::runner::{ConditionSource, EvalConfig};
use deft::planning::BaselineConfig;
use deft::sampling::{FailureDistribution, PairConfig};
use deft::validate::Validator;
use deft::{Problem, Robot, Task};

fn drawn(seed: u64, count: usize) -> EvalConfig {
    EvalConfig {
        seed,
        source: ConditionSource::Drawn {
            count,
            distribution: FailureDistribution::default(),
        },
        ..EvalConfig::default()
    }
}

#[test]
fn the_same_seed_gives_the_same_conditions_and_pairs() {
    let robot = Robot::panda().unwrap();
    let cfg = PairConfig::default();
    let a = drawn(11, 12);
    let b = drawn(11, 12);
    let c = drawn(12, 12);
    let mut differs = 0;
    for i in 0..12 {
        let ca = a.condition(&robot, i).unwrap();
        let cb = b.condition(&robot, i).unwrap();
        assert_eq!(ca, cb);
        let pa = draw::draw_pairs(&robot, &ca, 6, &cfg);
        let pb = draw::draw_pairs(&robot, &cb, 6, &cfg);
        assert_eq!(pa, pb);
        differs += (c.condition(&robot, i).unwrap().failure != ca.failure) as usize;
        // Both tasks, alternating; seeds distinct.
        for p in &pa.pairs {
            assert_eq!(p.task, task_of_pair(p.index));
            assert_eq!(p.condition, i);
        }
        let mut seeds: Vec<u64> = pa.pairs.iter().map(|p| p.seed).collect();
        seeds.dedup();
        assert_eq!(seeds.len(), pa.pairs.len());
        assert!(pa.pairs.iter().any(|p| p.task == Task::Unconstrained));
    }
    assert!(
        differs >= 11,
        "another seed gives other conditions ({differs}/12 differ)"
    );
}

#[test]
fn a_pair_seed_alone_regenerates_its_condition_and_pair() {
    let robot = Robot::panda().unwrap();
    let cfg = PairConfig::default();
    let dist = FailureDistribution::default();
    let run = drawn(5, 30);
    for i in [0usize, 7, 29] {
        let c = run.condition(&robot, i).unwrap();
        let pairs = draw::draw_pairs(&robot, &c, 4, &cfg);
        for p in &pairs.pairs {
            let (failure, again) = draw::regenerate(&robot, &dist, &cfg, p.seed);
            assert_eq!(failure, c.failure);
            let again = again.unwrap();
            assert_eq!(
                (again.index, again.task, again.start, again.goal),
                (p.index, p.task, p.start, p.goal)
            );
        }
    }
}

#[test]
fn pairs_are_valid_problems_of_their_condition() {
    let robot = Robot::panda().unwrap();
    let cfg = PairConfig::default();
    let run = drawn(3, 10);
    let mut constrained = 0;
    for i in 0..10 {
        let c = run.condition(&robot, i).unwrap();
        let d = draw::draw_pairs(&robot, &c, 4, &cfg);
        for p in &d.pairs {
            let e = c.embodiment();
            assert!(e.contains(&p.start, 1e-9) && e.contains(&p.goal, 1e-9));
            deft::classical::check_problem(&robot, e, &p.start, &p.goal).unwrap();
            Problem::new(p.start, p.goal, *e, p.task, 5.0).unwrap();
            if p.task == Task::Constrained {
                constrained += 1;
                let (ts, tg) = (robot.tcp(&p.start), robot.tcp(&p.goal));
                assert!((ts.translation.z - tg.translation.z).abs() < 2e-3);
            }
        }
        if d.constrained_infeasible {
            assert!(d.pairs.iter().all(|p| p.task == Task::Unconstrained));
            assert!(d.skipped.iter().any(|s| s.pair == 1));
        }
    }
    assert!(constrained > 5, "{constrained}");
}

#[test]
fn shards_partition_the_conditions() {
    for n in [0usize, 1, 5, 17, 100, 4700] {
        for count in 1..=9 {
            let mut covered = Vec::new();
            let mut sizes = Vec::new();
            for i in 0..count {
                let r = shard_range(n, i, count);
                assert_eq!(r.start, covered.len(), "contiguous, in order");
                sizes.push(r.len());
                covered.extend(r);
            }
            assert_eq!(covered, (0..n).collect::<Vec<_>>(), "n {n}, count {count}");
            let (lo, hi) = (sizes.iter().min().unwrap(), sizes.iter().max().unwrap());
            assert!(hi - lo <= 1, "{sizes:?}");
        }
    }
    // The shard's conditions keep their global index and are the ones of the whole run.
    let robot = Robot::panda().unwrap();
    let whole = drawn(9, 10);
    let mut part = drawn(9, 10);
    part.shard = "1/3".parse().unwrap();
    let r = part.condition_range();
    assert_eq!(r, 3..6);
    for i in r {
        assert_eq!(
            part.condition(&robot, i).unwrap(),
            whole.condition(&robot, i).unwrap()
        );
    }
}

#[test]
fn paper_presets_match_table_ii() {
    let robot = Robot::panda().unwrap();
    let drawer = presets::by_name("drawer")
        .unwrap()
        .condition(&robot.limits)
        .unwrap();
    let table = [
        (-0.81, 0.17),
        (0.10, 1.50),
        (-0.90, 0.60),
        (-2.60, -1.30),
        (-0.10, 1.70),
        (0.90, 2.50),
        (-0.85, 1.60),
    ];
    for (j, (lo, hi)) in table.iter().enumerate() {
        assert_eq!(
            (drawer.embodiment.q_min[j], drawer.embodiment.q_max[j]),
            (*lo, *hi)
        );
        assert_eq!(
            drawer.embodiment.qd_max[j], robot.limits.qd_max[j],
            "velocities nominal"
        );
    }
    assert_eq!(drawer.k(), 7);
    assert_eq!(drawer.kind.name(), "angle");
    let erasing = presets::by_name("erasing")
        .unwrap()
        .condition(&robot.limits)
        .unwrap();
    let e = erasing.embodiment;
    assert_eq!(erasing.joints, vec![0, 3, 4, 5]);
    assert_eq!(erasing.locked(), vec![3]);
    assert_eq!((e.q_min[3], e.q_max[3]), (-2.59, -2.59));
    assert_eq!((e.q_min[0], e.q_max[0]), (0.033, 1.028));
    assert_eq!((e.q_min[4], e.q_max[4]), (-0.073, 0.957));
    assert_eq!((e.q_min[5], e.q_max[5]), (1.865, 2.958));
    for j in [1, 2, 6] {
        assert_eq!(
            (e.q_min[j], e.q_max[j]),
            (robot.limits.q_min[j], robot.limits.q_max[j])
        );
    }
}

#[test]
fn every_preset_gives_pairs_the_baseline_can_plan_and_the_validator_checks() {
    let robot = Robot::panda().unwrap();
    let cfg = PairConfig::default();
    let run = EvalConfig {
        source: ConditionSource::Presets(presets::all()),
        ..EvalConfig::default()
    };
    let v = Validator::new(&robot);
    let mut solved = 0;
    for i in 0..presets::all().len() {
        let c = run.condition(&robot, i).unwrap();
        c.embodiment().validate(&robot.limits).unwrap();
        let d = draw::draw_pairs(&robot, &c, 4, &cfg);
        assert!(!d.pairs.is_empty(), "{:?}", c.preset);
        for p in &d.pairs {
            let problem = Problem::new(p.start, p.goal, *c.embodiment(), p.task, 10.0).unwrap();
            for j in c.failure.locked() {
                assert_eq!(p.start[j], p.goal[j]);
            }
            if c.preset == Some("wrist_one_sided") {
                assert!(p.goal[5] >= p.start[5], "J6 may only turn up");
            }
            if let Ok(plan) =
                deft::planning::plan_baseline(&robot, &problem, &BaselineConfig::default())
            {
                solved += v.validate(&problem, &plan.trajectory).valid as usize;
            }
        }
    }
    assert!(
        solved >= 5,
        "the baseline solves some preset pairs ({solved})"
    );
}
