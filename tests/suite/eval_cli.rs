//! `deft eval` end to end: the binary with the tiny fixture model and a small training dataset;
//! byte-identical classical results for a fixed seed, every line in the format (Rust rules and the
//! report's own loader), shards that concatenate into the whole run, presets, input errors.

use crate::common;
use crate::eval_support;

use common::deft;
use deft::eval::Trial;
use std::path::{Path, PathBuf};
use std::process::Output;

struct Setup {
    _dir: tempfile::TempDir,
    root: PathBuf,
    data: PathBuf,
}

fn setup() -> Setup {
    let dir = tempfile::tempdir().unwrap();
    let root = dir.path().to_path_buf();
    let data = root.join("data");
    eval_support::training_dataset(&data, 256, 2);
    Setup {
        _dir: dir,
        root,
        data,
    }
}

fn eval(s: &Setup, out: &Path, extra: &[&str]) -> Output {
    let o = deft()
        .args(["eval", "--quiet", "--train-data"])
        .arg(&s.data)
        .arg("--out")
        .arg(out)
        .args(extra)
        .output()
        .unwrap();
    assert!(
        o.status.success(),
        "deft eval {extra:?} failed: {}",
        String::from_utf8_lossy(&o.stderr)
    );
    o
}

fn trials(path: &Path) -> Vec<Trial> {
    std::fs::read_to_string(path)
        .unwrap()
        .lines()
        .map(|l| serde_json::from_str::<Trial>(l).unwrap_or_else(|e| panic!("{e}: {l}")))
        .collect()
}

const CLASSICAL: &[&str] = &[
    "--planners",
    "baseline,straight_line",
    "--conditions",
    "6",
    "--pairs",
    "4",
    "--seed",
    "3",
    "--zero-times",
];

/// `deft eval --out OUT ARGS` exits 2 with a message naming `field`.
fn assert_bad_input(out: &Path, args: &[&str], field: &str) {
    let o = deft()
        .args(["eval", "--quiet", "--out"])
        .arg(out)
        .args(args)
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(2), "{args:?}: {err}");
    assert!(
        err.contains(field),
        "{args:?}: `{err}` does not name {field}"
    );
}

#[test]
fn the_same_seed_gives_byte_identical_classical_results_whatever_the_threads() {
    let s = setup();
    let (a, b, c) = (
        s.root.join("a.jsonl"),
        s.root.join("b.jsonl"),
        s.root.join("c.jsonl"),
    );
    eval(&s, &a, &[CLASSICAL, &["--threads", "1"]].concat());
    eval(
        &s,
        &b,
        &[CLASSICAL, &["--threads", "2", "--chunk", "2"]].concat(),
    );
    let (ba, bb) = (std::fs::read(&a).unwrap(), std::fs::read(&b).unwrap());
    assert!(!ba.is_empty());
    assert_eq!(
        ba, bb,
        "same options, other threads and chunking: the same bytes"
    );
    // Another seed: other problems.
    let mut other = CLASSICAL.to_vec();
    other[7] = "4";
    eval(&s, &c, &other);
    let (ta, tc) = (trials(&a), trials(&c));
    assert_ne!(
        ta.iter().map(|t| t.seed).collect::<Vec<_>>(),
        tc.iter().map(|t| t.seed).collect::<Vec<_>>()
    );
    // Every pair has both planners, both tasks occur, the baseline solves some pairs.
    assert_eq!(ta.len() % 2, 0);
    assert!(ta.iter().any(|t| t.task == deft::Task::Constrained));
    assert!(
        ta.iter()
            .any(|t| t.planner.name() == "baseline" && t.success_scaled)
    );
}

#[test]
fn every_line_passes_the_format_and_the_report_loader() {
    let s = setup();
    let out = s.root.join("all.jsonl");
    let o = eval(
        &s,
        &out,
        &[
            "--model",
            eval_support::TINY_MODEL,
            "--conditions",
            "5",
            "--pairs",
            "4",
            "--best-of",
            "3",
            "--planners",
            "deft,deft_best_of_n,deft_refine,deft_service,deft_cascade,baseline,classical_service,\
             straight_line",
        ],
    );
    let summary: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    let ts = trials(&out);
    assert_eq!(ts.len() as u64, summary["trials"].as_u64().unwrap());
    for t in &ts {
        t.check().unwrap_or_else(|e| panic!("{e}: {t:?}"));
        match t.planner.name() {
            "deft_best_of_n" | "deft_refine" | "deft_service" => assert_eq!(t.samples, 3),
            // 0 where its classical stage answered, else one round of CASCADE_SAMPLES = 2.
            "deft_cascade" => assert!(t.samples <= 2, "{t:?}"),
            _ => assert_eq!(t.samples, 1),
        }
    }
    let planners: std::collections::BTreeSet<&str> = ts.iter().map(|t| t.planner.name()).collect();
    assert_eq!(planners.len(), 8);
    // deft_service is deft_refine where that one is valid at 10 s, and the classical fallback's
    // answer elsewhere: never worse, and better with the untrained tiny model.
    let of = |name: &str| -> std::collections::BTreeMap<(usize, usize), &deft::eval::Trial> {
        ts.iter()
            .filter(|t| t.planner.name() == name)
            .map(|t| ((t.condition, t.pair), t))
            .collect()
    };
    let (refine, service) = (of("deft_refine"), of("deft_service"));
    assert_eq!(refine.len(), service.len());
    let (mut refine_ok, mut service_ok) = (0, 0);
    for (k, r) in &refine {
        let sv = service[k];
        if r.success_scaled {
            assert!(sv.success_scaled, "{k:?}: the service lost a valid sample");
            assert_eq!(
                sv.duration_s, r.duration_s,
                "{k:?}: not deft_refine's answer"
            );
        }
        refine_ok += usize::from(r.success_scaled);
        service_ok += usize::from(sv.success_scaled);
    }
    assert!(
        service_ok > refine_ok,
        "the fallback solved nothing: service {service_ok}, refine {refine_ok} of {}",
        refine.len()
    );
    // deft_cascade is classical_service's answer wherever that one is valid at 10 s (no sample
    // drawn); elsewhere DEFT ran (one round of at most CASCADE_SAMPLES = 2), or was skipped because
    // no trajectory could arrive in time.
    let (classical, cascade) = (of("classical_service"), of("deft_cascade"));
    assert_eq!(classical.len(), cascade.len());
    for (k, c) in &classical {
        let cc = cascade[k];
        if c.success_scaled {
            assert_eq!(
                (cc.success_scaled, cc.duration_s, cc.samples),
                (true, c.duration_s, 0),
                "{k:?}: not classical_service's answer"
            );
        }
        assert!(cc.samples <= 2, "{k:?}: {cc:?}");
    }
    let solved =
        |m: &std::collections::BTreeMap<_, &Trial>| m.values().filter(|t| t.success_scaled).count();
    assert!(solved(&cascade) >= solved(&classical));
    assert!(
        classical.values().filter(|t| t.success_scaled).count() > 0,
        "the classical service solved nothing"
    );

    // The report's loader accepts the file (and its meta sidecar), and counts what we wrote.
    let report = eval_support::report(&[&out], &s.root.join("report"));
    assert_eq!(
        report["counts"]["trials"].as_u64(),
        Some(ts.len() as u64),
        "{}",
        report["counts"]
    );
    let warnings = report["warnings"].as_array().unwrap();
    assert!(warnings.is_empty(), "{warnings:?}");
    // The headline and the pair-by-pair lines (the Python tests check their numbers).
    assert_eq!(report["headline"]["a"], "deft_service");
    assert_eq!(
        report["pairwise"]["cascade_losses"]["scaled"]["both"]["pairs"].as_u64(),
        Some(refine.len() as u64)
    );
    let meta: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(s.root.join("all.jsonl.meta.json")).unwrap())
            .unwrap();
    assert_eq!(meta["schema"], "deft-eval/1");
    assert_eq!(meta["conditions"], 5);
    assert!(meta["thresholds"]["mahalanobis"].as_f64().unwrap() > 0.0);
}

#[test]
fn shards_concatenate_into_the_whole_run() {
    let s = setup();
    let whole = s.root.join("whole.jsonl");
    eval(&s, &whole, CLASSICAL);
    let mut joined = Vec::new();
    let mut parts = Vec::new();
    for i in 0..3 {
        let p = s.root.join(format!("shard-{i}.jsonl"));
        eval(
            &s,
            &p,
            &[CLASSICAL, &["--shard", &format!("{i}/3")]].concat(),
        );
        joined.extend(std::fs::read(&p).unwrap());
        parts.push(p);
    }
    assert_eq!(joined, std::fs::read(&whole).unwrap());
    let conditions: std::collections::BTreeSet<usize> =
        trials(&parts[1]).iter().map(|t| t.condition).collect();
    assert_eq!(conditions, [2, 3].into_iter().collect());
    // The report merges the shards (each with its own meta sidecar).
    let refs: Vec<&Path> = parts.iter().map(PathBuf::as_path).collect();
    let report = eval_support::report(&refs, &s.root.join("report"));
    assert_eq!(
        report["counts"]["trials"].as_u64(),
        Some(trials(&whole).len() as u64)
    );
}

#[test]
fn presets_run_alone() {
    let s = setup();
    let out = s.root.join("presets.jsonl");
    eval(
        &s,
        &out,
        &[
            "--preset",
            "drawer,erasing",
            "--pairs",
            "4",
            "--planners",
            "baseline,straight_line",
        ],
    );
    let ts = trials(&out);
    let drawer: Vec<&Trial> = ts.iter().filter(|t| t.condition == 0).collect();
    let erasing: Vec<&Trial> = ts.iter().filter(|t| t.condition == 1).collect();
    assert!(!drawer.is_empty() && !erasing.is_empty());
    assert!(drawer.iter().all(|t| t.k_failed == 7 && t.locked == 0));
    assert!(erasing.iter().all(|t| t.k_failed == 4 && t.locked == 1));
    assert!(
        ts.iter()
            .all(|t| t.failure_type == deft::sampling::FailureType::Angle)
    );
    eval_support::report(&[&out], &s.root.join("report"));
    // Without --out: runs/preset-<names>-s<seed>.jsonl under the working directory.
    let o = deft()
        .current_dir(&s.root)
        .args([
            "eval",
            "--quiet",
            "--preset",
            "elbow_locked",
            "--pairs",
            "2",
            "--planners",
            "baseline",
        ])
        .arg("--train-data")
        .arg(&s.data)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let default = s.root.join("runs/preset-elbow_locked-s1.jsonl");
    assert!(
        trials(&default)
            .iter()
            .all(|t| t.locked == 1 && t.k_failed == 1)
    );
    let list = deft().args(["eval", "--list-presets"]).output().unwrap();
    let text = String::from_utf8_lossy(&list.stdout);
    assert!(
        text.contains("drawer") && text.contains("wrist_one_sided"),
        "{text}"
    );
}

/// With --surface-audit every valid answer is bounded against the real arm's surface (the
/// committed surface points), and no valid answer lets the real surfaces touch: checked link pairs and
/// the floor keep a bound ≥ 0.
#[test]
fn the_surface_audit_bounds_every_valid_answer() {
    let s = setup();
    let out = s.root.join("audit.jsonl");
    let o = eval(&s, &out, &[CLASSICAL, &["--surface-audit"]].concat());
    let printed: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    let meta: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(format!("{}.meta.json", out.display())).unwrap(),
    )
    .unwrap();
    let a = &meta["surface_audit"];
    assert_eq!(a, &printed["surface_audit"]);
    let valid = trials(&out).iter().filter(|t| t.success_scaled).count();
    assert!(valid > 0);
    assert_eq!(a["answers"], valid, "{a}");
    assert!(
        a["configurations"].as_u64().unwrap() >= 64 * valid as u64,
        "{a}"
    );
    assert_eq!(a["self_pair_below_zero"], 0, "{a}");
    assert_eq!(a["floor_below_zero"], 0, "{a}");
    // Some answer comes within the 2 cm threshold of a checked pair, and names it.
    let worst = &a["self_pair_min"];
    assert!(worst["bound_m"].as_f64().unwrap() >= 0.0, "{a}");
    assert_eq!(worst["links"].as_array().unwrap().len(), 2, "{a}");
    // Without the flag there is no audit; a missing file is refused naming the flag.
    let plain = s.root.join("plain.jsonl");
    let o = eval(&s, &plain, CLASSICAL);
    let printed: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert!(printed["surface_audit"].is_null());
    let o = deft()
        .args(["eval", "--quiet", "--train-data"])
        .arg(&s.data)
        .args(CLASSICAL)
        .args(["--surface-audit", "/nonexistent.json", "--out"])
        .arg(s.root.join("x.jsonl"))
        .output()
        .unwrap();
    assert!(!o.status.success());
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        err.contains("--surface-audit") && err.contains("/nonexistent.json"),
        "{err}"
    );
}

#[test]
fn bad_input_exits_2_naming_the_field() {
    let s = setup();
    let out = s.root.join("x.jsonl");
    let data = s.data.display().to_string();
    let cases: [(&[&str], &str); 6] = [
        (
            &[
                "--planners",
                "deft",
                "--model",
                "/nonexistent.json",
                "--train-data",
                &data,
            ],
            "model",
        ),
        (
            &["--planners", "baseline,rrt", "--train-data", &data],
            "planners",
        ),
        (
            &["--planners", "baseline", "--model", "/nonexistent.json"],
            "train-data",
        ),
        (
            &["--planners", "baseline", "--train-data", "/nonexistent"],
            "train-data",
        ),
        (
            &[
                "--planners",
                "baseline",
                "--train-data",
                &data,
                "--preset",
                "sofa",
            ],
            "preset",
        ),
        (
            &[
                "--planners",
                "baseline",
                "--train-data",
                &data,
                "--pairs",
                "0",
            ],
            "pairs",
        ),
    ];
    for (args, field) in cases {
        assert_bad_input(&out, args, field);
    }
    let o = deft()
        .args(["eval", "--shard", "3/3", "--out"])
        .arg(&out)
        .output()
        .unwrap();
    assert_eq!(o.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&o.stderr).contains("shard"));
}

/// `deft eval --scenes`: one family, one scene, two certified pairs (a free one and a hard one), the
/// four scene planners with the real model; every line names its family and scene, the cascade
/// solves every certified pair at 10 s, and the DEFT planners (no wall-time budget) rerun byte for
/// byte.
#[test]
fn scenes_run_certified_pairs_and_record_the_family() {
    let dir = tempfile::tempdir().unwrap();
    let run = |name: &str, planners: &str| {
        let out = dir.path().join(name);
        let o = deft()
            .args([
                "eval",
                "scenes",
                "--families",
                "wall",
                "--scene-count",
                "1",
                "--pairs",
                "2",
            ])
            .args([
                "--seed",
                "4",
                "--best-of",
                "4",
                "--zero-times",
                "--planners",
                planners,
            ])
            .arg("--out")
            .arg(&out)
            .output()
            .unwrap();
        assert!(
            o.status.success(),
            "deft eval --scenes failed: {}",
            String::from_utf8_lossy(&o.stderr)
        );
        // One progress line per scene on stderr.
        assert!(String::from_utf8_lossy(&o.stderr).contains("scene 1/1: wall #0"));
        let text = std::fs::read_to_string(&out).unwrap();
        let lines: Vec<serde_json::Value> = text
            .lines()
            .map(|l| serde_json::from_str(l).unwrap())
            .collect();
        (text, lines)
    };
    let (_, lines) = run("all.jsonl", "all");
    assert_eq!(lines.len(), 2 * 4);
    for l in &lines {
        assert_eq!(l["family"], "wall", "{l}");
        assert_eq!(l["scene"], 0);
        assert!(l["attempts"].as_u64().unwrap() >= 1);
    }
    let kinds: Vec<&str> = lines.iter().map(|l| l["kind"].as_str().unwrap()).collect();
    assert_eq!(kinds[0], "free");
    assert_eq!(kinds[4], "hard");
    for l in lines.iter().filter(|l| l["planner"] == "deft_cascade") {
        assert_eq!(l["success_scaled"], true, "a certified pair unsolved: {l}");
    }
    let meta: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(dir.path().join("all.jsonl.meta.json")).unwrap(),
    )
    .unwrap();
    assert_eq!(meta["schema"], "deft-eval-scenes/1");
    assert_eq!(meta["summary"]["pairs"], 2);
    let (a, _) = run("a.jsonl", "deft,deft_guided");
    let (b, _) = run("b.jsonl", "deft,deft_guided");
    assert_eq!(a, b);
    // Bad input names the flag.
    for (args, field) in [
        (&["--scenes", "kitchen"][..], "families"),
        (
            &["--scenes", "wall", "--planners", "baseline"][..],
            "planners",
        ),
        (&["--scenes", "wall", "--guide-scale=-1"][..], "guide-scale"),
        // Flags the scene benchmark does not take are refused, not ignored.
        (&["--scenes", "wall", "--shard", "1/2"][..], "shard"),
        (&["--scenes", "wall", "--chunk", "4"][..], "chunk"),
        (
            &["--scenes", "wall", "--surface-audit"][..],
            "surface-audit",
        ),
    ] {
        assert_bad_input(&dir.path().join("x.jsonl"), args, field);
    }
}

/// `deft eval views ARGS` on `results` into `out`.
fn views(results: &Path, out: &Path, extra: &[&str]) -> Output {
    deft()
        .args(["eval", "views", "--results"])
        .arg(results)
        .arg("--out")
        .arg(out)
        .args(extra)
        .output()
        .unwrap()
}

/// `deft eval views`: failing trials of a run drawn again from their seeds, planned again with the
/// run's model (named by its meta file), equal to their lines, one page each under 3 MB and
/// `views.json`; bad input refused by field with exit 2.
#[test]
fn views_reproduce_failing_trials_and_refuse_bad_input() {
    let s = setup();
    let out = s.root.join("run.jsonl");
    eval(
        &s,
        &out,
        &[
            "--model",
            eval_support::TINY_MODEL,
            "--conditions",
            "3",
            "--pairs",
            "2",
            "--best-of",
            "2",
            "--planners",
            "deft,deft_service,straight_line",
            "--zero-times",
        ],
    );
    let recorded = trials(&out);
    let dir = s.root.join("views");
    // The tiny model's samples round differently in other batches: its durations agree to 1e-4 s.
    let o = views(
        &out,
        &dir,
        &[
            "--planners",
            "deft,straight_line",
            "--per-row",
            "1",
            "--duration-tolerance",
            "1e-4",
        ],
    );
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(o.status.success(), "{err}");
    let summary: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(summary["not_reproduced"], 0, "{summary}");
    let index: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("views.json")).unwrap()).unwrap();
    assert_eq!(index["schema"], "deft-views/1");
    let entries = index["views"].as_array().unwrap();
    assert!(!entries.is_empty(), "the tiny model fails some trials");
    assert_eq!(summary["trials"].as_u64().unwrap(), entries.len() as u64);
    for e in entries {
        let (c, p, planner) = (
            e["condition"].as_u64().unwrap() as usize,
            e["pair"].as_u64().unwrap() as usize,
            e["planner"].as_str().unwrap(),
        );
        let line = recorded
            .iter()
            .find(|t| t.condition == c && t.pair == p && t.planner.name() == planner)
            .unwrap();
        assert!(!line.success_scaled, "only failing trials: {line:?}");
        assert_eq!(
            e["failed_checks"],
            serde_json::json!(line.failed_checks_scaled)
        );
        assert_eq!(e["reproduced"], true);
        let diff = e["duration_diff_s"].as_f64().unwrap();
        assert!(diff <= 1e-4, "{e}");
        if planner == "straight_line" {
            assert_eq!(diff, 0.0, "a classical trial reproduces exactly: {e}");
        }
        let file = e["file"].as_str().unwrap();
        assert_eq!(file, format!("{planner}-c{c}-p{p}.html"));
        let html = std::fs::read_to_string(dir.join(file)).unwrap();
        assert!(html.len() < 3_000_000, "{file}: {} bytes", html.len());
        assert!(html.contains(&format!("condition {c} pair {p}")), "{file}");
        assert_eq!(e["bytes"].as_u64().unwrap() as usize, html.len());
    }
    // One trial named: drawn whether it fails or not.
    let named = format!("{}:{}", recorded[0].condition, recorded[0].pair);
    let o = views(
        &out,
        &s.root.join("one"),
        &["--planners", "deft", "--trials", &named],
    );
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));

    // Bad input: exit 2, the field named.
    let bad = |results: &Path, extra: &[&str], field: &str| {
        let o = views(results, &s.root.join("bad"), extra);
        let err = String::from_utf8_lossy(&o.stderr);
        assert_eq!(o.status.code(), Some(2), "{extra:?}: {err}");
        assert!(
            err.contains(field),
            "{extra:?}: `{err}` does not name {field}"
        );
    };
    bad(&out, &["--per-row", "0"], "per-row");
    bad(&out, &["--planners", "rrt"], "planners");
    bad(&out, &["--trials", "99:0"], "trials");
    bad(&out, &["--regime", "7"], "regime");
    bad(&out, &["--duration-tolerance=-1"], "duration-tolerance");
    bad(&s.root.join("absent.jsonl"), &[], "meta");
    // A line that breaks the format, beside the run's meta file.
    let broken = s.root.join("broken.jsonl");
    let mut first: serde_json::Value = serde_json::to_value(&recorded[0]).unwrap();
    first["k_failed"] = serde_json::json!(0);
    std::fs::write(&broken, format!("{first}\n")).unwrap();
    let meta = std::fs::read(s.root.join("run.jsonl.meta.json")).unwrap();
    std::fs::write(s.root.join("broken.jsonl.meta.json"), &meta).unwrap();
    bad(&broken, &[], "results line 1: field 'k_failed'");
    // A line of another run (its seed is not the meta file's).
    let other = s.root.join("other.jsonl");
    let mut t = recorded[0].clone();
    t.seed ^= 1 << 40;
    std::fs::write(&other, serde_json::to_string(&t).unwrap() + "\n").unwrap();
    std::fs::write(s.root.join("other.jsonl.meta.json"), &meta).unwrap();
    bad(
        &other,
        &["--planners", t.planner.name(), "--trials", &named],
        "trials[0].seed",
    );
}
