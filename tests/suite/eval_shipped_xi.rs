//! `deft eval` on a clean clone: ID/OOD from the training ξ shipped beside the model card, with no
//! flag and no dataset. The labels, distances and thresholds equal those of the committed `--quick`
//! run (docs/results/quick-s1), which was classified against the full 120,000-trajectory training
//! set's shards; a card's shipped ξ give the labels of the dataset they were taken from.

use crate::common;
use crate::eval_support;

use common::deft_in;
use serde_json::Value;
use std::collections::BTreeMap;
use std::path::Path;
use std::process::{Command, Output};

const ROOT: &str = env!("CARGO_MANIFEST_DIR");
const COMMITTED: &str = "docs/results/quick-s1/results.jsonl.gz";

fn ok(o: Output, what: &str) -> Output {
    assert!(
        o.status.success(),
        "{what}: exit {:?}\n{}",
        o.status.code(),
        String::from_utf8_lossy(&o.stderr)
    );
    o
}

fn lines(text: &str) -> Vec<Value> {
    text.lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect()
}

/// (ood, mahalanobis, knn) per condition, checking that every trial of a condition agrees.
fn labels(trials: &[Value]) -> BTreeMap<u64, (bool, f64, f64)> {
    let mut m = BTreeMap::new();
    for t in trials {
        let l = (
            t["ood"].as_bool().unwrap(),
            t["mahalanobis"].as_f64().unwrap(),
            t["knn"].as_f64().unwrap(),
        );
        let c = t["condition"].as_u64().unwrap();
        assert_eq!(*m.entry(c).or_insert(l), l, "condition {c}");
    }
    m
}

fn committed() -> (BTreeMap<u64, (bool, f64, f64)>, Value) {
    let o = ok(
        Command::new("gzip")
            .args(["-dc", COMMITTED])
            .current_dir(ROOT)
            .output()
            .unwrap(),
        "gzip -dc",
    );
    let meta: Value = serde_json::from_str(
        &std::fs::read_to_string(
            Path::new(ROOT).join("docs/results/quick-s1/results.jsonl.meta.json"),
        )
        .unwrap(),
    )
    .unwrap();
    (labels(&lines(&String::from_utf8(o.stdout).unwrap())), meta)
}

fn meta_of(out: &Path) -> Value {
    let mut p = out.as_os_str().to_owned();
    p.push(".meta.json");
    serde_json::from_str(&std::fs::read_to_string(p).unwrap()).unwrap()
}

fn same_thresholds(a: &Value, b: &Value) {
    for k in [
        "mahalanobis",
        "knn",
        "n_train",
        "n_heldout",
        "k",
        "quantile",
        "ridge",
    ] {
        assert_eq!(a["thresholds"][k], b["thresholds"][k], "thresholds.{k}");
    }
}

#[test]
fn a_clean_clone_runs_the_readme_eval_without_extra_flags() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("q.jsonl");
    // The README's command at a small size, nothing else but where to write.
    let o = ok(
        deft_in(ROOT)
            .args([
                "eval",
                "--conditions",
                "5",
                "--pairs",
                "4",
                "--quiet",
                "--out",
            ])
            .arg(&out)
            .output()
            .unwrap(),
        "deft eval --conditions 5 --pairs 4",
    );
    let summary: Value = serde_json::from_slice(&o.stdout).unwrap();
    let trials = lines(&std::fs::read_to_string(&out).unwrap());
    assert_eq!(summary["trials"].as_u64(), Some(trials.len() as u64));
    assert!(trials.iter().any(|t| t["planner"] == "deft_service"));
    let meta = meta_of(&out);
    assert_eq!(meta["train_data"], "models/deft-panda.train-xi.safetensors");
    assert_eq!(meta["train_xi_sha256"].as_str().map(str::len), Some(64));
    let (reference, reference_meta) = committed();
    same_thresholds(&meta, &reference_meta);
    for (c, l) in labels(&trials) {
        assert_eq!(l, reference[&c], "condition {c}");
    }
}

#[test]
fn labels_equal_those_of_the_full_training_set() {
    // 40 conditions of the committed run (6 of them OOD), the classical trivial planner only: the
    // labels do not depend on the planners.
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("l.jsonl");
    ok(
        deft_in(ROOT)
            .args([
                "eval",
                "--conditions",
                "40",
                "--pairs",
                "1",
                "--planners",
                "straight_line",
                "--quiet",
                "--out",
            ])
            .arg(&out)
            .output()
            .unwrap(),
        "deft eval --conditions 40",
    );
    let (reference, reference_meta) = committed();
    same_thresholds(&meta_of(&out), &reference_meta);
    let got = labels(&lines(&std::fs::read_to_string(&out).unwrap()));
    assert_eq!(got.len(), 40);
    for (c, l) in &got {
        assert_eq!(*l, reference[c], "condition {c}");
    }
    assert!(got.values().filter(|l| l.0).count() >= 5, "{got:?}");
}

#[test]
fn a_cards_shipped_xi_label_as_its_dataset() {
    // The tiny fixture model with a copy of its card that ships the ξ of a small dataset.
    let dir = tempfile::tempdir().unwrap();
    let data = dir.path().join("data");
    eval_support::training_dataset(&data, 256, 6);
    let fixtures = Path::new(ROOT).join("tests/fixtures");
    std::fs::copy(
        fixtures.join("tiny-denoiser.onnx"),
        dir.path().join("tiny-denoiser.onnx"),
    )
    .unwrap();
    let digest = deft::eval::train_xi::write(
        &dir.path().join("tiny.train-xi.safetensors"),
        &deft::eval::ood::read_dataset_xi(&data).unwrap(),
    )
    .unwrap();
    let mut card: Value = serde_json::from_str(
        &std::fs::read_to_string(fixtures.join("tiny-denoiser.json")).unwrap(),
    )
    .unwrap();
    card["provenance"]["dataset"] = serde_json::json!({"train_xi": {
        "file": "tiny.train-xi.safetensors", "sha256": digest.sha256, "count": 256}});
    let card_path = dir.path().join("tiny-denoiser.json");
    std::fs::write(&card_path, card.to_string()).unwrap();
    let run = |out: &Path, extra: &[&str]| {
        ok(
            deft_in(ROOT)
                .args(["eval", "--quiet", "--conditions", "12", "--pairs", "2"])
                .args(["--planners", "deft,baseline", "--zero-times", "--model"])
                .arg(&card_path)
                .arg("--out")
                .arg(out)
                .args(extra)
                .output()
                .unwrap(),
            "deft eval --model <card with train_xi>",
        )
    };
    let (a, b) = (dir.path().join("a.jsonl"), dir.path().join("b.jsonl"));
    run(&a, &[]);
    run(&b, &["--train-data", data.to_str().unwrap()]);
    let (ta, tb) = (
        std::fs::read_to_string(&a).unwrap(),
        std::fs::read_to_string(&b).unwrap(),
    );
    let (la, lb) = (lines(&ta), lines(&tb));
    assert!(!la.is_empty());
    assert_eq!(labels(&la), labels(&lb), "the shipped ξ and the shards");
    // The classical trials are byte-identical too (DEFT's may differ in the last bits with the
    // engine's batching under load).
    let baseline = |t: &[Value]| -> Vec<Value> {
        t.iter()
            .filter(|t| t["planner"] == "baseline")
            .cloned()
            .collect()
    };
    assert_eq!(baseline(&la), baseline(&lb));
    assert!(la.iter().any(|t| t["planner"] == "deft"));
    same_thresholds(&meta_of(&a), &meta_of(&b));
    assert_eq!(
        meta_of(&a)["train_data"],
        dir.path()
            .join("tiny.train-xi.safetensors")
            .display()
            .to_string()
    );
    // The fixture's own card ships no ξ: without --train-data, an error naming the option.
    let o = deft_in(ROOT)
        .args(["eval", "--quiet", "--planners", "baseline", "--model"])
        .arg(fixtures.join("tiny-denoiser.json"))
        .arg("--out")
        .arg(dir.path().join("x.jsonl"))
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(2), "{err}");
    assert!(
        err.contains("train-data") && err.contains("ships no training"),
        "{err}"
    );
    // A shipped file that does not match its card's hash is refused.
    std::fs::write(dir.path().join("tiny.train-xi.safetensors"), b"12345678").unwrap();
    let o = deft_in(ROOT)
        .args(["eval", "--quiet", "--planners", "baseline", "--model"])
        .arg(&card_path)
        .arg("--out")
        .arg(dir.path().join("y.jsonl"))
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(2), "{err}");
    assert!(err.contains("sha256"), "{err}");
}
