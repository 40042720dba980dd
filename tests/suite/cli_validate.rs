//! `deft validate` end to end: the binary on files, its exit status (0 valid, 1 invalid, 2 bad input),
//! its JSON report and its error messages.

use deft::trajectory::TrajectoryJson;
use deft::trajectory::timing::min_jerk_rest_to_rest;
use deft::{Joints, Trajectory};
use serde_json::{Value, json};
use std::path::{Path, PathBuf};
use std::process::Command;

use deft::robot::READY;

fn goal() -> Joints {
    let mut g = READY;
    g[0] += 1.0;
    g[1] += 0.3;
    g[3] += 0.4;
    g
}

struct Run {
    code: i32,
    stdout: String,
    stderr: String,
}

impl Run {
    fn report(&self) -> Value {
        serde_json::from_str(&self.stdout).unwrap_or_else(|e| panic!("{e}: {}", self.stdout))
    }
}

fn deft(args: &[&str]) -> Run {
    let out = Command::new(env!("CARGO_BIN_EXE_deft"))
        .args(args)
        .output()
        .expect("run deft");
    Run {
        code: out.status.code().expect("exit code"),
        stdout: String::from_utf8_lossy(&out.stdout).into_owned(),
        stderr: String::from_utf8_lossy(&out.stderr).into_owned(),
    }
}

struct Files {
    dir: tempfile::TempDir,
}

impl Files {
    fn new() -> Self {
        Files {
            dir: tempfile::tempdir().expect("tempdir"),
        }
    }

    fn write(&self, name: &str, text: &str) -> PathBuf {
        let p = self.dir.path().join(name);
        std::fs::write(&p, text).expect("write");
        p
    }

    fn json(&self, name: &str, v: &Value) -> PathBuf {
        self.write(name, &serde_json::to_string_pretty(v).unwrap())
    }

    fn trajectory(&self, name: &str, t: &Trajectory) -> PathBuf {
        self.write(
            name,
            &serde_json::to_string(&TrajectoryJson::from(t)).unwrap(),
        )
    }
}

fn s(p: &Path) -> &str {
    p.to_str().unwrap()
}

fn clean() -> Trajectory {
    min_jerk_rest_to_rest(&READY, &goal(), 3.0, 64).unwrap()
}

fn check<'a>(report: &'a Value, name: &str) -> &'a Value {
    report["checks"]
        .as_array()
        .unwrap()
        .iter()
        .find(|c| c["name"] == name)
        .unwrap_or_else(|| panic!("no check {name} in {report}"))
}

#[test]
fn a_valid_trajectory_exits_0_with_the_full_report() {
    let f = Files::new();
    let traj = f.trajectory("t.json", &clean());
    let problem = f.json(
        "p.json",
        &json!({"start": READY, "goal": goal(), "task": "unconstrained", "max_duration": 5.0}),
    );
    let r = deft(&[
        "validate",
        "--trajectory",
        s(&traj),
        "--problem",
        s(&problem),
    ]);
    assert_eq!(r.code, 0, "{}{}", r.stdout, r.stderr);
    let rep = r.report();
    assert_eq!(rep["valid"], true);
    assert_eq!(rep["waypoints"], 64);
    for name in [
        "endpoints",
        "end_velocity",
        "positions",
        "velocities",
        "velocity_consistency",
        "accelerations",
        "duration",
        "self_collision",
        "self_surface",
        "floor",
    ] {
        let c = check(&rep, name);
        assert_eq!(c["passed"], true, "{c}");
        assert!(c["worst"].is_number() && c["limit"].is_number(), "{c}");
    }
    assert!(check(&rep, "self_collision")["at"]["links"].is_array());
    assert_eq!(rep["surface_model"], "panda-surface-v2");
    assert_eq!(rep["tolerances"]["interpolation_resolution"], 0.05);
    // Flags instead of a file, compact output.
    let start = READY.map(|x| x.to_string()).join(",");
    let g = goal().map(|x| x.to_string()).join(",");
    let r = deft(&[
        "validate",
        "--trajectory",
        s(&traj),
        "--start",
        &start,
        "--goal",
        &g,
        "--compact",
    ]);
    assert_eq!(r.code, 0, "{}", r.stderr);
    assert_eq!(r.stdout.trim().lines().count(), 1);
}

#[test]
fn an_invalid_trajectory_exits_1_and_says_why() {
    let f = Files::new();
    let traj = f.trajectory("t.json", &clean());
    let problem = f.json("p.json", &json!({"start": READY, "goal": goal()}));
    // The flag overrides the file's (default) max_duration.
    let r = deft(&[
        "validate",
        "--trajectory",
        s(&traj),
        "--problem",
        s(&problem),
        "--max-duration",
        "2.5",
    ]);
    assert_eq!(r.code, 1, "{}{}", r.stdout, r.stderr);
    let rep = r.report();
    assert_eq!(rep["valid"], false);
    let d = check(&rep, "duration");
    assert_eq!(
        (d["passed"].clone(), d["worst"].clone(), d["limit"].clone()),
        (json!(false), json!(3.0), json!(2.5))
    );
    assert!(r.stderr.contains("duration"), "{}", r.stderr);
    // A slowed joint: velocities fail, with the joint named.
    let r = deft(&[
        "validate",
        "--trajectory",
        s(&traj),
        "--problem",
        s(&problem),
        "--failures",
        r#"[{"type": "velocity_scale", "joint": 0, "factor": 0.2}]"#,
    ]);
    assert_eq!(r.code, 1);
    let v = check(&r.report(), "velocities").clone();
    assert_eq!(v["passed"], false);
    assert_eq!(v["at"]["joint"], 0);
    assert_eq!(v["at"]["joint_name"], "panda_joint1");
    // Looser tolerances from a file turn a missed goal into a pass.
    let mut off = goal();
    off[2] += 2e-3;
    let p2 = f.json("p2.json", &json!({"start": READY, "goal": off}));
    let r = deft(&["validate", "--trajectory", s(&traj), "--problem", s(&p2)]);
    assert_eq!(r.code, 1);
    assert_eq!(check(&r.report(), "endpoints")["at"]["joint"], 2);
    let tol = f.json("tol.json", &json!({"endpoint_position": 5e-3}));
    let r = deft(&[
        "validate",
        "--trajectory",
        s(&traj),
        "--problem",
        s(&p2),
        "--tolerances",
        s(&tol),
    ]);
    assert_eq!(r.code, 0, "{}", r.stdout);
    assert_eq!(r.report()["tolerances"]["endpoint_position"], 5e-3);
}

#[test]
fn constrained_checks_run_for_constrained_tasks() {
    // Twisting the last joint keeps the TCP in place but turns the gripper: orientation fails,
    // plane and line pass.
    let f = Files::new();
    let mut g = READY;
    g[6] += 0.5;
    let traj = f.trajectory(
        "t.json",
        &min_jerk_rest_to_rest(&READY, &g, 2.0, 32).unwrap(),
    );
    let problem = f.json(
        "p.json",
        &json!({"start": READY, "goal": g, "task": "constrained", "max_duration": 5.0}),
    );
    let r = deft(&[
        "validate",
        "--trajectory",
        s(&traj),
        "--problem",
        s(&problem),
    ]);
    assert_eq!(r.code, 1, "{}", r.stdout);
    let rep = r.report();
    assert_eq!(check(&rep, "orientation")["passed"], false);
    assert_eq!(check(&rep, "orientation")["at"]["waypoint"], 31);
    assert_eq!(check(&rep, "plane")["passed"], true);
    assert_eq!(check(&rep, "line")["passed"], true);
    // As unconstrained motion it is fine, and the constrained checks are absent.
    let r = deft(&[
        "validate",
        "--trajectory",
        s(&traj),
        "--problem",
        s(&problem),
        "--task",
        "unconstrained",
    ]);
    assert_eq!(r.code, 0, "{}", r.stdout);
    assert!(
        r.report()["checks"]
            .as_array()
            .unwrap()
            .iter()
            .all(|c| c["name"] != "orientation")
    );
}

/// Bad input: exit 2, nothing on stdout, a message on stderr containing every `needles`.
fn bad_input(args: &[&str], needles: &[&str]) {
    let r = deft(args);
    assert_eq!(r.code, 2, "{args:?}: {}{}", r.stdout, r.stderr);
    assert!(r.stdout.is_empty(), "{}", r.stdout);
    for n in needles {
        assert!(r.stderr.contains(n), "{args:?}: `{n}` not in: {}", r.stderr);
    }
    assert!(!r.stderr.contains("panicked"), "{}", r.stderr);
}

#[test]
fn malformed_failures_and_problems_exit_2_naming_the_field() {
    let f = Files::new();
    let traj = f.trajectory("t.json", &clean());
    let t = s(&traj);
    let start = READY.map(|x| x.to_string()).join(",");
    let g = goal().map(|x| x.to_string()).join(",");
    let base = [
        "validate",
        "--trajectory",
        t,
        "--start",
        &start,
        "--goal",
        &g,
    ];
    let with = |extra: &[&str]| -> Vec<String> {
        base.iter().chain(extra).map(|x| x.to_string()).collect()
    };
    let run = |extra: &[&str], needles: &[&str]| {
        let a = with(extra);
        let a: Vec<&str> = a.iter().map(|x| x.as_str()).collect();
        bad_input(&a, needles);
    };
    // NaN in a configuration.
    let mut nan = start.split(',').map(str::to_string).collect::<Vec<_>>();
    nan[2] = "NaN".into();
    let nan = nan.join(",");
    bad_input(
        &["validate", "--trajectory", t, "--start", &nan, "--goal", &g],
        &["start[2]", "not a finite number"],
    );
    // Wrong length.
    bad_input(
        &[
            "validate",
            "--trajectory",
            t,
            "--start",
            "0,0,0",
            "--goal",
            &g,
        ],
        &["start", "3 values, expected 7"],
    );
    let xi27 = vec!["0"; 27].join(",");
    run(&["--xi", &xi27], &["xi", "27 values, expected 28"]);
    // min > max.
    run(
        &[
            "--failures",
            r#"[{"type":"position_range","joint":0,"min":1.0,"max":0.5}]"#,
        ],
        &["q_min[0]", "q_min 1 is above q_max 0.5"],
    );
    // 0 outside the velocity range.
    run(
        &[
            "--failures",
            r#"[{"type":"velocity_range","joint":4,"min":0.5,"max":1.0}]"#,
        ],
        &["qd_min[4]", "does not contain 0"],
    );
    // Start off a locked joint.
    run(
        &[
            "--failures",
            r#"[{"type":"locked","joint":3,"angle":-2.0}]"#,
        ],
        &[
            "start[3]",
            "-2.356",
            "outside the failure's position range [-2, -2]",
        ],
    );
    // NaN in a raw ξ.
    let mut xi: Vec<String> = vec![];
    xi.extend(
        [
            "-2.8973", "-1.7628", "-2.8973", "-3.0718", "-2.8973", "-0.0175", "-2.8973",
        ]
        .map(String::from),
    );
    xi.extend(
        [
            "2.8973", "1.7628", "2.8973", "-0.0698", "2.8973", "3.7525", "2.8973",
        ]
        .map(String::from),
    );
    xi.extend(
        [
            "-2.175", "-2.175", "-2.175", "-2.175", "-2.61", "-2.61", "-2.61",
        ]
        .map(String::from),
    );
    xi.extend(["2.175", "2.175", "2.175", "2.175", "2.61", "2.61", "2.61"].map(String::from));
    let ok = xi.join(",");
    let a = with(&["--xi", &ok]);
    let r = deft(&a.iter().map(|x| x.as_str()).collect::<Vec<_>>());
    assert_eq!(r.code, 0, "{}", r.stderr);
    // The report names the environment model and the padding; a padding out of range is
    // bad input.
    assert_eq!(r.report()["environment_model"], "panda-covering-v2");
    assert_eq!(r.report()["robot_padding"], 0.0);
    let a = with(&["--robot-padding", "0.01"]);
    let r = deft(&a.iter().map(|x| x.as_str()).collect::<Vec<_>>());
    assert_eq!(r.code, 0, "{}", r.stderr);
    assert_eq!(r.report()["robot_padding"], 0.01);
    run(
        &["--robot-padding", "0.5"],
        &["--robot-padding", "[0, 0.1]"],
    );
    xi[22] = "nan".into();
    run(
        &["--xi", &xi.join(",")],
        &["qd_max[1]", "not a finite number"],
    );
    // Unknown joint, bad duration, unknown task, unknown field, missing goal.
    run(
        &["--failures", r#"[{"type":"locked","joint":7,"angle":0.0}]"#],
        &["joint 7"],
    );
    run(&["--max-duration", "-1"], &["max_duration", "-1"]);
    run(&["--task", "wipe"], &["unknown task `wipe`"]);
    let p = f.json(
        "p.json",
        &json!({"start": READY, "goal": goal(), "tasks": "constrained"}),
    );
    run(&["--problem", s(&p)], &["unknown field `tasks`"]);
    let p = f.json("p2.json", &json!({"start": READY}));
    bad_input(
        &["validate", "--trajectory", t, "--problem", s(&p)],
        &["goal: missing"],
    );
    let p = f.json(
        "p3.json",
        &json!({"start": READY, "goal": goal(), "xi": [0.0], "failures": []}),
    );
    bad_input(
        &["validate", "--trajectory", t, "--problem", s(&p)],
        &["xi and failures"],
    );
    // Bad tolerances.
    let tol = f.json("tol.json", &json!({"plane": -1.0}));
    run(&["--tolerances", s(&tol)], &["tolerance plane = -1"]);
    let tol = f.json("tol2.json", &json!({"planes": 1.0}));
    run(&["--tolerances", s(&tol)], &["unknown field `planes`"]);
}

#[test]
fn malformed_trajectories_exit_2_naming_the_field() {
    let f = Files::new();
    let p = f.json("p.json", &json!({"start": READY, "goal": goal()}));
    let good: Value = serde_json::to_value(TrajectoryJson::from(&clean())).unwrap();
    let case = |name: &str, edit: &dyn Fn(&mut Value), needles: &[&str]| {
        let mut v = good.clone();
        edit(&mut v);
        let t = f.json(name, &v);
        bad_input(
            &["validate", "--trajectory", s(&t), "--problem", s(&p)],
            needles,
        );
    };
    case(
        "short.json",
        &|v| {
            v["points"][1]["positions"].as_array_mut().unwrap().pop();
        },
        &["points[1].positions has 6 values, expected 7"],
    );
    case(
        "time.json",
        &|v| v["points"][2]["time_from_start"] = v["points"][1]["time_from_start"].clone(),
        &["points[2].time_from_start", "does not increase"],
    );
    case(
        "t0.json",
        &|v| v["points"][0]["time_from_start"] = json!(0.5),
        &["points[0].time_from_start is 0.5, must be 0"],
    );
    case(
        "vel.json",
        &|v| {
            v["points"][5].as_object_mut().unwrap().remove("velocities");
        },
        &["points[5].velocities is missing"],
    );
    case(
        "one.json",
        &|v| {
            v["points"].as_array_mut().unwrap().truncate(1);
        },
        &["at least 2 points"],
    );
    case(
        "names.json",
        &|v| v["joint_names"] = json!(["a", "b"]),
        &["joint_names has 2 names, expected 7"],
    );
    // JSON has no NaN: a number out of range or null is a parse error naming the place.
    let t = f.write(
        "big.json",
        r#"{"points": [{"positions": [1e999, 0, 0, 0, 0, 0, 0], "time_from_start": 0}]}"#,
    );
    bad_input(
        &["validate", "--trajectory", s(&t), "--problem", s(&p)],
        &["trajectory", "line 1"],
    );
    let t = f.write(
        "null.json",
        r#"{"points": [{"positions": [null, 0, 0, 0, 0, 0, 0], "time_from_start": 0}]}"#,
    );
    bad_input(
        &["validate", "--trajectory", s(&t), "--problem", s(&p)],
        &["trajectory", "null"],
    );
    let missing = f.dir.path().join("missing.json");
    bad_input(
        &["validate", "--trajectory", s(&missing), "--problem", s(&p)],
        &["--trajectory: cannot read", "missing.json"],
    );
}

/// `--scene`: `deft plan` goes around a box on the straight motion, `deft validate` with the
/// same scene passes that answer and fails the straight motion on `scene_collision`; a bad scene file
/// exits 2 naming the field.
#[test]
fn scenes_are_planned_around_and_validated_against() {
    let f = Files::new();
    let robot = deft::Robot::panda().unwrap();
    let mut goal = READY;
    goal[0] += 1.6;
    let mid = robot
        .tcp(&deft::robot::lerp(&READY, &goal, 0.5))
        .translation
        .vector;
    let scene = f.json(
        "scene.json",
        &json!({"objects": [{"id": "crate", "pose": {"position": [mid.x, mid.y, mid.z],
            "orientation": [0, 0, 0, 1]}, "box": {"size": [0.12, 0.12, 0.12]}}], "padding": 0.01}),
    );
    let problem = f.json("p.json", &json!({"start": READY, "goal": goal}));
    let out = f.dir.path().join("planned.json");
    let r = deft(&[
        "plan",
        "--problem",
        s(&problem),
        "--scene",
        s(&scene),
        "--planner",
        "rrt_connect",
        "--compact",
        "--out",
        s(&out),
    ]);
    assert_eq!(r.code, 0, "{}{}", r.stdout, r.stderr);
    assert_eq!(
        check(&r.report()["report"], "scene_collision")["passed"],
        true
    );
    let validate = |traj: &Path| {
        deft(&[
            "validate",
            "--trajectory",
            s(traj),
            "--problem",
            s(&problem),
            "--scene",
            s(&scene),
        ])
    };
    let r = validate(&out);
    assert_eq!(r.code, 0, "{}{}", r.stdout, r.stderr);
    let straight = f.trajectory(
        "straight.json",
        &min_jerk_rest_to_rest(&READY, &goal, 3.0, 64).unwrap(),
    );
    let r = validate(&straight);
    assert_eq!(r.code, 1, "{}{}", r.stdout, r.stderr);
    let rep = r.report();
    let c = check(&rep, "scene_collision");
    assert_eq!(
        (&c["passed"], &c["at"]["object"]),
        (&json!(false), &json!("crate"))
    );
    // Without --scene there is no scene check, and the straight motion is valid.
    let r = deft(&[
        "validate",
        "--trajectory",
        s(&straight),
        "--problem",
        s(&problem),
    ]);
    assert_eq!(r.code, 0, "{}", r.stderr);
    assert!(!r.stdout.contains("scene_collision"));
    // Bad files: the field and the numbers.
    let bad = f.json(
        "bad.json",
        &json!({"objects": [{"id": "a", "pose": {"position": [0, 0, 0],
            "orientation": [0, 0, 0, 1]}, "box": {"size": [0.1, -1, 0.1]}}]}),
    );
    let t = s(&straight);
    let p = s(&problem);
    bad_input(
        &[
            "validate",
            "--trajectory",
            t,
            "--problem",
            p,
            "--scene",
            s(&bad),
        ],
        &["objects[0].box.size[1]", "-1"],
    );
    let unknown = f.json("unknown.json", &json!({"objects": [], "walls": 1}));
    bad_input(
        &["plan", "--problem", p, "--scene", s(&unknown)],
        &["scene", "walls"],
    );
    bad_input(
        &["plan", "--problem", p, "--scene", "/nonexistent/scene.json"],
        &["--scene", "cannot read"],
    );
}

/// `--scene` with a mesh object read from a file: an ASCII STL cube in millimetres
/// (`scale` 0.001) on the straight motion is planned around, the straight motion fails
/// `scene_collision` on it, and a missing mesh file exits 2 naming the field.
#[test]
fn a_scene_mesh_file_is_read_planned_around_and_validated_against() {
    let f = Files::new();
    let robot = deft::Robot::panda().unwrap();
    let mut goal = READY;
    goal[0] += 1.6;
    let mid = robot
        .tcp(&deft::robot::lerp(&READY, &goal, 0.5))
        .translation
        .vector;
    // A 120 mm cube as 12 facets, corners k = (x, y, z) bits.
    let corner = |k: usize| [k & 1, (k >> 1) & 1, (k >> 2) & 1].map(|b| 120.0 * b as f64 - 60.0);
    let facets = [
        [0, 2, 1],
        [1, 2, 3],
        [4, 5, 6],
        [5, 7, 6],
        [0, 1, 4],
        [1, 5, 4],
        [2, 6, 3],
        [3, 6, 7],
        [0, 4, 2],
        [2, 4, 6],
        [1, 3, 5],
        [3, 7, 5],
    ];
    let mut stl = String::from("solid crate\n");
    for t in facets {
        stl.push_str("facet normal 0 0 0\nouter loop\n");
        for k in t {
            let [x, y, z] = corner(k);
            stl.push_str(&format!("vertex {x} {y} {z}\n"));
        }
        stl.push_str("endloop\nendfacet\n");
    }
    stl.push_str("endsolid crate\n");
    std::fs::write(f.dir.path().join("crate.stl"), stl).unwrap();
    let scene = f.json(
        "scene.json",
        &json!({"objects": [{"id": "crate", "pose": {"position": [mid.x, mid.y, mid.z],
            "orientation": [0, 0, 0, 1]}, "mesh": {"file": "crate.stl", "scale": 0.001}}]}),
    );
    let problem = f.json("p.json", &json!({"start": READY, "goal": goal}));
    let out = f.dir.path().join("planned.json");
    let r = deft(&[
        "plan",
        "--problem",
        s(&problem),
        "--scene",
        s(&scene),
        "--planner",
        "rrt_connect",
        "--compact",
        "--out",
        s(&out),
    ]);
    assert_eq!(r.code, 0, "{}{}", r.stdout, r.stderr);
    let planned = r.report();
    let c = check(&planned["report"], "scene_collision");
    assert_eq!(c["passed"], true, "{c}");
    let straight = f.trajectory(
        "straight.json",
        &min_jerk_rest_to_rest(&READY, &goal, 3.0, 64).unwrap(),
    );
    let r = deft(&[
        "validate",
        "--trajectory",
        s(&straight),
        "--problem",
        s(&problem),
        "--scene",
        s(&scene),
    ]);
    assert_eq!(r.code, 1, "{}{}", r.stdout, r.stderr);
    let rep = r.report();
    let c = check(&rep, "scene_collision");
    assert_eq!(
        (&c["passed"], &c["at"]["object"]),
        (&json!(false), &json!("crate"))
    );
    let missing = f.json(
        "missing.json",
        &json!({"objects": [{"id": "m", "pose": {"position": [0.5, 0, 0.5],
            "orientation": [0, 0, 0, 1]}, "mesh": {"file": "nowhere.obj"}}]}),
    );
    bad_input(
        &["plan", "--problem", s(&problem), "--scene", s(&missing)],
        &["objects[0].mesh.file", "nowhere.obj"],
    );
}

/// The page's data element, parsed.
fn view_data(html: &str) -> Value {
    let tag = r#"id="deft-data">"#;
    let start = html.find(tag).expect("data element") + tag.len();
    let end = start + html[start..].find("</script>").expect("its end");
    serde_json::from_str(&html[start..end]).expect("view data JSON")
}

#[test]
fn view_writes_the_page_of_plan_and_validate() {
    let f = Files::new();
    let robot = deft::Robot::panda().unwrap();
    let mut goal = READY;
    goal[0] += 1.6;
    let mid = robot
        .tcp(&deft::robot::lerp(&READY, &goal, 0.5))
        .translation
        .vector;
    let scene = f.json(
        "scene.json",
        &json!({"objects": [{"id": "crate", "pose": {"position": [mid.x, mid.y, mid.z],
            "orientation": [0, 0, 0, 1]}, "box": {"size": [0.12, 0.12, 0.12]}},
            {"id": "post", "pose": {"position": [-0.4, -0.4, 0.3], "orientation": [0, 0, 0, 1]},
            "cylinder": {"radius": 0.03, "height": 0.6}}]}),
    );
    let problem = f.json("p.json", &json!({"start": READY, "goal": goal}));
    let straight = f.trajectory(
        "straight.json",
        &min_jerk_rest_to_rest(&READY, &goal, 3.0, 64).unwrap(),
    );
    let view = f.dir.path().join("view.html");
    let r = deft(&[
        "validate",
        "--trajectory",
        s(&straight),
        "--problem",
        s(&problem),
        "--scene",
        s(&scene),
        "--view",
        s(&view),
    ]);
    assert_eq!(r.code, 1, "still the validator's exit status: {}", r.stderr);
    assert!(r.stderr.contains("view: "), "{}", r.stderr);
    let html = std::fs::read_to_string(&view).unwrap();
    assert!(html.len() < 3_000_000);
    let d = view_data(&html);
    assert_eq!(d["objects"].as_array().unwrap().len(), 2);
    assert_eq!(d["objects"][1]["kind"], "cylinder");
    assert_eq!(d["times"].as_array().unwrap().len(), 64);
    assert_eq!(d["valid"], false);
    let c = d["checks"]
        .as_array()
        .unwrap()
        .iter()
        .find(|c| c["name"] == "scene_collision")
        .unwrap();
    assert_eq!(c["passed"], false);
    assert_eq!(c["objects"], json!(["crate"]));
    assert_eq!(c["links"], json!([c["at"]["link"].clone()]));
    assert!(c["waypoint"].as_u64().unwrap() > 10);
    // deft plan --view: the answer's page, without the crate (the arm goes around it otherwise).
    let planned = f.dir.path().join("plan.html");
    let r = deft(&[
        "plan",
        "--problem",
        s(&problem),
        "--scene",
        s(&scene),
        "--planner",
        "rrt_connect",
        "--compact",
        "--view",
        s(&planned),
    ]);
    assert_eq!(r.code, 0, "{}{}", r.stdout, r.stderr);
    let answer = r.report();
    let d = view_data(&std::fs::read_to_string(&planned).unwrap());
    assert_eq!(d["valid"], true);
    assert_eq!(
        d["times"].as_array().unwrap().len(),
        answer["trajectory"]["points"].as_array().unwrap().len()
    );
    assert!(d["title"].as_str().unwrap().contains("rrt_connect"));
    // A path that cannot be written is bad input (exit 2), naming the flag.
    bad_input(
        &[
            "validate",
            "--trajectory",
            s(&straight),
            "--problem",
            s(&problem),
            "--view",
            "/nonexistent/dir/view.html",
        ],
        &["--view", "cannot write"],
    );
}
