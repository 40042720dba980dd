//! `deft plan` end to end: the binary, real ONNX Runtime with the tiny fixture model, exit codes.

use crate::common;

use common::deft;

const START: &str = "0,-0.785,0,-2.356,0,1.571,0.785";
const GOAL: &str = "0.9,-0.4,0.3,-2.0,0.2,1.9,0.5";

#[test]
fn plans_with_the_model_and_with_a_classical_planner() {
    let fixture = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/tests/fixtures/tiny-denoiser.json"
    );
    let dir = tempfile::tempdir().unwrap();
    let traj = dir.path().join("t.json");
    let out = deft()
        .args([
            "plan",
            "--start",
            START,
            "--goal",
            GOAL,
            "--model",
            fixture,
            "--samples",
            "4",
            "--seed",
            "7",
            "--strategy",
            "deft_first",
            "--compact",
            "--out",
        ])
        .arg(&traj)
        .output()
        .unwrap();
    let v: serde_json::Value = serde_json::from_slice(&out.stdout)
        .unwrap_or_else(|e| panic!("{e}: {}", String::from_utf8_lossy(&out.stderr)));
    assert_eq!(
        out.status.code(),
        Some(if v["found"].as_bool().unwrap() { 0 } else { 1 })
    );
    assert_eq!(v["samples_tried"], 4);
    assert_eq!(v["strategy"], "deft_first");
    assert_eq!(v["attempts"][0]["planner"], "deft");
    assert_eq!(v["attempts"][0]["samples"], 4);
    assert!(v["timings_ms"]["total"].as_f64().unwrap() > 0.0);
    assert!(v["report"]["checks"].as_array().unwrap().len() >= 9);
    // The written trajectory validates with `deft validate` exactly as the report says.
    let status = deft()
        .args(["validate", "--start", START, "--goal", GOAL, "--trajectory"])
        .arg(&traj)
        .output()
        .unwrap();
    assert_eq!(
        status.status.code(),
        Some(if v["report"]["valid"].as_bool().unwrap() {
            0
        } else {
            1
        })
    );

    let out = deft()
        .args([
            "plan",
            "--start",
            START,
            "--goal",
            GOAL,
            "--planner",
            "rrt_connect",
            "--compact",
        ])
        .output()
        .unwrap();
    assert_eq!(
        out.status.code(),
        Some(0),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(v["planner"], "rrt_connect");
    assert_eq!(v["found"], true);
}

#[test]
fn bad_input_exits_2_naming_the_field() {
    let cases: [(&[&str], &str); 4] = [
        (&["--start", "0,0,0", "--goal", GOAL], "start"),
        (
            &[
                "--start",
                START,
                "--goal",
                GOAL,
                "--failures",
                r#"[{"type":"locked","joint":3,"angle":-2.0}]"#,
            ],
            "start[3]",
        ),
        (
            &["--start", START, "--goal", GOAL, "--samples", "0"],
            "samples",
        ),
        (
            &[
                "--start",
                START,
                "--goal",
                GOAL,
                "--planner",
                "deft",
                "--model",
                "/nonexistent.json",
            ],
            "model",
        ),
    ];
    for (args, field) in cases {
        let out = deft().arg("plan").args(args).output().unwrap();
        let err = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(2), "{args:?}: {err}");
        assert!(
            err.contains(field),
            "{args:?}: `{err}` does not name {field}"
        );
    }
}

#[test]
fn goal_pose_plans_to_the_ik_goal_and_refusals_say_why() {
    let robot = deft::Robot::panda().unwrap();
    let goal: deft::Joints = [0.9, -0.4, 0.3, -2.0, 0.2, 1.9, 0.5];
    let p = deft::pose::Pose::from_transform(&robot.tcp(&goal));
    let (x, o) = (p.position(), p.orientation());
    let pose = format!(
        "{},{},{},{},{},{},{}",
        x[0], x[1], x[2], o[0], o[1], o[2], o[3]
    );
    let out = deft()
        .args(["plan", "--start", START, "--goal-pose", &pose])
        .args(["--planner", "rrt_connect", "--compact"])
        .output()
        .unwrap();
    assert_eq!(
        out.status.code(),
        Some(0),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    let q: Vec<f64> = serde_json::from_value(v["goal"].clone()).unwrap();
    let q: deft::Joints = q.try_into().unwrap();
    let reached = robot.tcp(&q);
    assert!((reached.translation.vector - robot.tcp(&goal).translation.vector).norm() < 1e-3);
    assert!(v["pose_goal_solution"]["solutions"].as_u64().unwrap() >= 1);
    let out = deft()
        .args([
            "plan",
            "--start",
            START,
            "--planner",
            "rrt_connect",
            "--goal-pose",
        ])
        .arg(r#"{"position":[2,0,0.5],"orientation":[1,0,0,0]}"#)
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(2));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("pose_goal: pose position (2.0000") && err.contains("out of reach"),
        "{err}"
    );
    let out = deft()
        .args(["plan", "--start", START, "--goal-pose", "1,2,3"])
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&out.stderr).contains("goal-pose: 3 values, expected 7"));
}

/// `--sample-period` and the scaling factors, and the same factors for `deft validate`.
#[test]
fn a_sample_period_and_scaling_factors_on_the_command_line() {
    let dir = tempfile::tempdir().unwrap();
    let traj = dir.path().join("t.json");
    let out = deft()
        .args([
            "plan",
            "--start",
            START,
            "--goal",
            GOAL,
            "--planner",
            "rrt_connect",
            "--sample-period",
            "0.004",
            "--max-velocity-scaling-factor",
            "0.5",
            "--compact",
            "--out",
        ])
        .arg(&traj)
        .output()
        .unwrap();
    assert_eq!(
        out.status.code(),
        Some(0),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(v["report"]["scaling"]["velocity"], 0.5);
    assert_eq!(v["report"]["interpolation"], "quintic");
    let times = v["trajectory"]["points"].as_array().unwrap();
    for (k, p) in times.iter().enumerate() {
        let t = p["time_from_start"].as_f64().unwrap();
        assert!((t - 0.004 * k as f64).abs() < 1e-9, "point {k} at {t}");
    }
    // Valid at half the velocity, and so at full velocity too; not at a quarter.
    let validate = |factor: &str| {
        deft()
            .args([
                "validate",
                "--start",
                START,
                "--goal",
                GOAL,
                "--max-velocity-scaling-factor",
            ])
            .arg(factor)
            .arg("--trajectory")
            .arg(&traj)
            .output()
            .unwrap()
    };
    assert_eq!(validate("0.5").status.code(), Some(0));
    assert_eq!(validate("1").status.code(), Some(0));
    assert_eq!(validate("0.25").status.code(), Some(1));
    // Outside (0, 1]: exit 2 naming the flag.
    let bad = validate("1.5");
    assert_eq!(bad.status.code(), Some(2));
    let err = String::from_utf8_lossy(&bad.stderr);
    assert!(err.contains("--max-velocity-scaling-factor"), "{err}");
    let bad = deft()
        .args([
            "plan",
            "--start",
            START,
            "--goal",
            GOAL,
            "--sample-period",
            "0",
        ])
        .output()
        .unwrap();
    assert_eq!(bad.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&bad.stderr).contains("--sample-period"));
}
