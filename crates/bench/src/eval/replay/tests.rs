use super::*;
use crate::eval::ood::{OodClassifier, Points};
use crate::sampling::FailureType;
use deft_core::embodiment::XI_LEN;
use deft_core::problem::Task;
use rand::RngExt;

fn classifier() -> OodClassifier {
    let mut r = crate::sampling::rng(3);
    let mut draw = |n: usize| {
        let data: Vec<f64> = (0..XI_LEN * n)
            .map(|_| r.sample::<f64, _>(rand_distr::StandardNormal))
            .collect();
        Points::new(XI_LEN, data).unwrap()
    };
    OodClassifier::fit(draw(300), &draw(60)).unwrap()
}

fn meta(seed: u64, conditions: usize, pairs: usize, planners: &[&str]) -> serde_json::Value {
    serde_json::json!({
        "schema": META_SCHEMA, "seed": seed, "conditions": conditions, "pairs": pairs, "best_of": 8,
        "presets": null, "steps": null, "scheduler": null, "model": "none", "nocond_model": null,
        "planners": planners, "failure_distribution": FailureDistribution::default(),
        "pair_config": PairConfig::default(),
    })
}

/// A run of the classical planners, as `deft eval pairs` writes it.
fn classical_run(seed: u64) -> (Arc<Robot>, EvalConfig, Vec<Trial>) {
    let robot = Arc::new(Robot::panda().unwrap());
    let m = RunMeta::parse(&meta(seed, 3, 4, &["baseline", "straight_line"]).to_string()).unwrap();
    let config = m.config().unwrap();
    let mut trials = Vec::new();
    runner::run(
        &robot,
        &config,
        &classifier(),
        &Models::default(),
        Arc::new(NoProgress),
        &mut |t: &[Trial]| {
            trials.extend_from_slice(t);
            Ok(())
        },
    )
    .unwrap();
    (robot, config, trials)
}

#[test]
fn recorded_classical_trials_reproduce_and_a_changed_line_does_not() {
    let (robot, config, trials) = classical_run(11);
    assert!(trials.len() >= 12, "{}", trials.len());
    let replayed = replay(
        &robot,
        &config,
        &Models::default(),
        ReplayOptions::exact(Regime::Scaled),
        &trials,
    )
    .unwrap();
    assert_eq!(replayed.len(), trials.len());
    for r in &replayed {
        assert!(r.reproduced(), "{:?}: {:?}", r.trial, r.mismatches);
        assert_eq!(r.pair.seed, r.trial.seed);
        assert_eq!(r.problem.max_duration, SCALED_S);
        // The view's report is the recorded verdict at 10 s.
        if let Some(rep) = &r.report {
            assert_eq!(rep.valid, r.trial.success_scaled);
        }
    }
    // A line that says another duration or other failed checks does not reproduce.
    let mut changed = trials
        .iter()
        .find(|t| t.success_fixed)
        .expect("a trial valid at 5 s")
        .clone();
    changed.duration_s = changed.duration_s.map(|d| d + 1e-9);
    changed.failed_checks_fixed = vec!["floor".into()];
    changed.success_fixed = false;
    let r = replay(
        &robot,
        &config,
        &Models::default(),
        ReplayOptions::exact(Regime::Fixed),
        std::slice::from_ref(&changed),
    )
    .unwrap();
    assert!(!r[0].reproduced());
    assert!(
        r[0].mismatches.iter().any(|m| m.starts_with("duration_s")),
        "{:?}",
        r[0].mismatches
    );
    // Within a duration tolerance only the checks differ.
    let loose = ReplayOptions {
        regime: Regime::Fixed,
        duration_tolerance: 1e-6,
    };
    let r = replay(
        &robot,
        &config,
        &Models::default(),
        loose,
        std::slice::from_ref(&changed),
    )
    .unwrap();
    assert!(r[0].duration_diff_s.is_some_and(|d| d > 0.0 && d < 1e-6));
    assert!(
        r[0].mismatches.iter().all(|m| !m.starts_with("duration_s")) && !r[0].reproduced(),
        "{:?}",
        r[0].mismatches
    );
    // A seed that is not the run's is refused by field.
    let mut wrong = trials[1].clone();
    wrong.seed ^= 1 << 40;
    let e = replay(
        &robot,
        &config,
        &Models::default(),
        ReplayOptions::exact(Regime::Fixed),
        &[wrong],
    )
    .unwrap_err();
    assert!(e.to_string().starts_with("trials[0].seed:"), "{e}");
    // A DEFT trial without a loaded model is the runner's error.
    let mut deft = trials[0].clone();
    deft.planner = EvalPlanner::Deft;
    let e = replay(
        &robot,
        &config,
        &Models::default(),
        ReplayOptions::exact(Regime::Fixed),
        &[deft],
    )
    .unwrap_err();
    assert!(e.to_string().contains("needs a model"), "{e}");
}

fn trial(condition: usize, pair: usize, task: Task, ood: bool, failed: bool) -> Trial {
    Trial {
        condition,
        pair,
        seed: 0,
        planner: EvalPlanner::Deft,
        task,
        failure_type: FailureType::Angle,
        k_failed: 1,
        locked: 0,
        ood,
        mahalanobis: 1.0,
        knn: 0.1,
        certified: (task == Task::Constrained).then_some(true),
        success_fixed: false,
        success_scaled: !failed,
        failed_checks_fixed: vec!["floor".into()],
        failed_checks_scaled: if failed { vec!["floor".into()] } else { vec![] },
        planning_time_s: 0.0,
        duration_s: Some(3.0),
        samples: 1,
    }
}

#[test]
fn select_takes_failing_trials_per_cell_one_per_condition_first() {
    let u = Task::Unconstrained;
    let mut ts = vec![
        trial(0, 0, u, false, true),
        trial(0, 2, u, false, true),
        trial(1, 0, u, false, true),
        trial(2, 0, u, false, false), // passes at 10 s
        trial(3, 0, u, true, true),   // another cell (OOD)
        trial(4, 1, Task::Constrained, false, true),
    ];
    let mut none = trial(5, 0, u, false, true);
    none.duration_s = None; // no trajectory to draw
    ts.push(none);
    let mut other = trial(6, 0, u, false, true);
    other.planner = EvalPlanner::Baseline;
    ts.push(other);
    let key = |v: Vec<Trial>| v.iter().map(|t| (t.condition, t.pair)).collect::<Vec<_>>();
    let picked = select(&ts, &[EvalPlanner::Deft], Regime::Scaled, 2);
    assert_eq!(key(picked), [(0, 0), (1, 0), (3, 0), (4, 1)]);
    let three = select(&ts, &[EvalPlanner::Deft], Regime::Scaled, 3);
    assert_eq!(key(three), [(0, 0), (0, 2), (1, 0), (3, 0), (4, 1)]);
    // At 5 s the trial that passes at 10 s fails too.
    let fixed = select(&ts, &[EvalPlanner::Deft], Regime::Fixed, 3);
    assert!(key(fixed).contains(&(2, 0)));
    let base = select(&ts, &[EvalPlanner::Baseline], Regime::Scaled, 3);
    assert_eq!(key(base), [(6, 0)]);
}

#[test]
fn meta_files_are_refused_by_field() {
    let ok = meta(1, 4, 2, &["deft"]);
    RunMeta::parse(&ok.to_string()).unwrap();
    let cases: [(&str, serde_json::Value); 5] = [
        ("meta.schema", serde_json::json!("deft-eval/0")),
        (
            "meta.pair_config",
            serde_json::json!({"radius": [0.1, 0.2]}),
        ),
        ("meta.best_of", serde_json::json!(0)),
        ("meta.pairs", serde_json::json!(0)),
        ("meta.planners", serde_json::json!(["rrt"])),
    ];
    for (field, v) in cases {
        let mut m = ok.clone();
        m[field.trim_start_matches("meta.")] = v;
        let e = RunMeta::parse(&m.to_string()).unwrap_err();
        assert!(
            e.to_string().starts_with(&format!("{field}:")),
            "{field}: {e}"
        );
    }
    let mut missing = ok.clone();
    missing.as_object_mut().unwrap().remove("seed");
    let e = RunMeta::parse(&missing.to_string()).unwrap_err();
    assert!(e.to_string().contains("seed"), "{e}");
    assert_eq!("10".parse::<Regime>(), Ok(Regime::Scaled));
    assert!("7".parse::<Regime>().is_err());
}
