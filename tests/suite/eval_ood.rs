//! ID/OOD (EVALUATION.md §5): the runner's classifier agrees with the reference
//! `eval/deft_report/ood.py` on synthetic data (distances, thresholds, flags, normalization), and
//! reads a dataset's ξ as written; the training-ξ file shipped beside a card gives the same classifier.

use crate::eval_support;

use deft::eval::ood::{self, OodClassifier, Points, normalize_raw_xi};
use deft::eval::train_xi::{self, TrainXiRef};
use deft::sampling::{FailureDistribution, derive_seed, rng, sample_failure};
use rand::RngExt;
use serde_json::{Value, json};
use std::process::Command;

const REFERENCE: &str = r#"
import json, sys
import numpy as np
from deft_report.ood import OODClassifier, normalize_xi, panda_limits
d = json.load(open(sys.argv[1]))
out = {}
for name, s in d["sets"].items():
    clf = OODClassifier(k=5, quantile=95).fit(np.array(s["train"]), np.array(s["heldout"]))
    r = clf.classify(np.array(s["queries"]))
    out[name] = {"mahalanobis": r["mahalanobis"].tolist(), "knn": r["knn"].tolist(),
                 "ood": r["ood"].tolist(), "thresholds": clf.thresholds()}
out["normalized"] = normalize_xi(np.array(d["raw_xi"]), *panda_limits()).tolist()
print(json.dumps(out))
"#;

fn rows(p: &Points) -> Vec<Vec<f64>> {
    (0..p.len()).map(|i| p.row(i).to_vec()).collect()
}

fn close(a: f64, b: f64, what: &str) {
    assert!(
        (a - b).abs() <= 1e-8 * (1.0 + b.abs()),
        "{what}: rust {a} vs reference {b}"
    );
}

#[test]
fn agrees_with_the_reference_implementation() {
    let robot = deft::Robot::panda().unwrap();
    let limits = &robot.limits;
    // Set 1: a correlated Gaussian in 6-D (x = A z + b), queries near and far.
    let mut r = rng(21);
    let a: Vec<f64> = (0..36).map(|_| r.random_range(-1.0..1.0)).collect();
    let mut gaussian = |n: usize, scale: f64| {
        let mut data = Vec::with_capacity(6 * n);
        for _ in 0..n {
            let z: Vec<f64> = (0..6)
                .map(|_| scale * r.sample::<f64, _>(rand_distr::StandardNormal))
                .collect();
            for i in 0..6 {
                data.push(0.5 * i as f64 + (0..6).map(|k| a[6 * i + k] * z[k]).sum::<f64>());
            }
        }
        Points::new(6, data).unwrap()
    };
    let g_train = gaussian(700, 1.0);
    let g_heldout = gaussian(120, 1.0);
    let g_queries =
        Points::new(6, [gaussian(30, 1.0).data, gaussian(10, 3.0).data].concat()).unwrap();
    // Set 2: normalized Panda ξ of the evaluation distribution; queries from it and from a narrower
    // one (every joint failed, tiny ranges).
    let xi = |seed: u64, n: usize, dist: &FailureDistribution| {
        let v: Vec<[f64; 28]> = (0..n)
            .map(|i| {
                let c = sample_failure(limits, dist, &mut rng(derive_seed(seed, 0, i as u64)));
                normalize_raw_xi(&c.embodiment.to_xi(), limits)
            })
            .collect();
        Points::from_rows(&v)
    };
    let dist = FailureDistribution::default();
    // Far from training: every joint failed at once, tiny ranges, 2 % speed.
    let far = |seed: u64, n: usize| {
        let mut r = rng(seed);
        let v: Vec<[f64; 28]> = (0..n)
            .map(|_| {
                let mut e = deft::Embodiment::nominal(limits);
                for j in 0..7 {
                    let w = 0.02 * (limits.q_max[j] - limits.q_min[j]);
                    let lo = r.random_range(limits.q_min[j]..limits.q_max[j] - w);
                    e.q_min[j] = lo;
                    e.q_max[j] = lo + w;
                    e.qd_min[j] = -0.02 * limits.qd_max[j];
                    e.qd_max[j] = 0.02 * limits.qd_max[j];
                }
                normalize_raw_xi(&e.to_xi(), limits)
            })
            .collect();
        Points::from_rows(&v)
    };
    let x_train = xi(1, 900, &dist);
    let x_heldout = xi(2, 150, &dist);
    let x_queries = Points::new(28, [xi(3, 30, &dist).data, far(4, 20).data].concat()).unwrap();
    let raw_xi: Vec<Vec<f64>> = (0..5)
        .map(|i| {
            sample_failure(limits, &dist, &mut rng(derive_seed(8, 0, i)))
                .embodiment
                .to_xi()
                .to_vec()
        })
        .collect();

    let dir = tempfile::tempdir().unwrap();
    let input = dir.path().join("in.json");
    let sets = [
        ("gaussian", &g_train, &g_heldout, &g_queries),
        ("panda", &x_train, &x_heldout, &x_queries),
    ];
    let mut js = serde_json::Map::new();
    for (name, tr, ho, q) in &sets {
        js.insert(
            name.to_string(),
            json!({"train": rows(tr), "heldout": rows(ho), "queries": rows(q)}),
        );
    }
    std::fs::write(&input, json!({"sets": js, "raw_xi": raw_xi}).to_string()).unwrap();
    let out = Command::new(eval_support::python())
        .current_dir(concat!(env!("CARGO_MANIFEST_DIR"), "/eval"))
        .args(["-c", REFERENCE])
        .arg(&input)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let reference: Value = serde_json::from_slice(&out.stdout).unwrap();

    for (name, tr, ho, q) in sets {
        let clf = OodClassifier::fit((*tr).clone(), ho).unwrap();
        let want = &reference[name];
        let t = clf.thresholds();
        close(
            t.mahalanobis,
            want["thresholds"]["mahalanobis"].as_f64().unwrap(),
            name,
        );
        close(t.knn, want["thresholds"]["knn"].as_f64().unwrap(), name);
        assert_eq!(
            t.n_train as u64,
            want["thresholds"]["n_train"].as_u64().unwrap()
        );
        let (mut n_ood, mut n_id) = (0, 0);
        for i in 0..q.len() {
            let s = clf.classify(q.row(i));
            close(
                s.mahalanobis,
                want["mahalanobis"][i].as_f64().unwrap(),
                name,
            );
            close(s.knn, want["knn"][i].as_f64().unwrap(), name);
            assert_eq!(s.ood, want["ood"][i].as_bool().unwrap(), "{name} query {i}");
            if s.ood { n_ood += 1 } else { n_id += 1 }
        }
        // Both outcomes occur: the queries from far away are OOD, most of the near ones ID.
        assert!(n_ood >= 8 && n_id >= 20, "{name}: {n_ood} OOD, {n_id} ID");
    }
    for (i, raw) in raw_xi.iter().enumerate() {
        let x = normalize_raw_xi(&raw.as_slice().try_into().unwrap(), limits);
        for (k, v) in x.iter().enumerate() {
            close(
                *v,
                reference["normalized"][i][k].as_f64().unwrap(),
                "normalize_xi",
            );
        }
    }
}

#[test]
fn reads_a_datasets_xi_and_splits_off_a_heldout_part() {
    let robot = deft::Robot::panda().unwrap();
    let dir = tempfile::tempdir().unwrap();
    eval_support::training_dataset(dir.path(), 300, 4);
    let points = ood::load_training_xi(dir.path(), &robot.limits).unwrap();
    assert_eq!(points.len(), 300);
    // As stored: f32-rounded raw ξ, then normalized.
    let c = sample_failure(
        &robot.limits,
        &FailureDistribution::default(),
        &mut rng(derive_seed(4, 9, 17)),
    );
    let stored: [f64; 28] = c.embodiment.to_xi().map(|v| v as f32 as f64);
    assert_eq!(
        points.row(17),
        normalize_raw_xi(&stored, &robot.limits).as_slice()
    );
    let clf = ood::fit_dataset(dir.path(), &robot.limits).unwrap();
    let t = clf.thresholds();
    assert_eq!((t.n_train, t.n_heldout), (270, 30));
    assert!(t.mahalanobis > 0.0 && t.knn > 0.0);
    // Deterministic: every shard of a run gets the same thresholds.
    assert_eq!(
        ood::fit_dataset(dir.path(), &robot.limits)
            .unwrap()
            .thresholds(),
        t
    );
    // No shards: an error naming the folder.
    let empty = tempfile::tempdir().unwrap();
    let err = ood::fit_dataset(empty.path(), &robot.limits)
        .unwrap_err()
        .to_string();
    assert!(err.contains(&empty.path().display().to_string()), "{err}");
}

/// The Python card writer (`deft_train.card.write_train_xi`): its entry as JSON.
const PY_WRITE_TRAIN_XI: &str = r#"
import json, sys
sys.path.insert(0, "models/train")
from deft_train.card import write_train_xi
print(json.dumps(write_train_xi(sys.argv[1], sys.argv[2])))
"#;

#[test]
fn the_shipped_training_xi_give_the_classifier_of_the_shards() {
    let robot = deft::Robot::panda().unwrap();
    let limits = &robot.limits;
    let dir = tempfile::tempdir().unwrap();
    let data = dir.path().join("data");
    eval_support::training_dataset(&data, 300, 5);
    let raw = ood::read_dataset_xi(&data).unwrap();
    assert_eq!(raw.len(), 300);
    let file = dir.path().join("m.train-xi.safetensors");
    let digest = train_xi::write(&file, &raw).unwrap();
    let shipped = TrainXiRef {
        path: file.clone(),
        sha256: digest.sha256.clone(),
        count: 300,
    };
    let from_shards = ood::fit_dataset(&data, limits).unwrap();
    let from_file = ood::fit_train_xi(&shipped, limits).unwrap();
    assert_eq!(from_shards.thresholds(), from_file.thresholds());
    // Fresh draws from the evaluation distribution and far-off vectors: the same distances and labels,
    // bit for bit, and both labels occur.
    let mut labels = [0usize; 2];
    for i in 0..200u64 {
        let c = sample_failure(
            limits,
            &FailureDistribution::default(),
            &mut rng(derive_seed(77, 3, i)),
        );
        let x = ood::normalize_xi(&c.embodiment, limits);
        let (a, b) = (from_shards.classify(&x), from_file.classify(&x));
        assert_eq!(a, b, "condition {i}");
        labels[a.ood as usize] += 1;
    }
    let far = [3.0; 28];
    assert!(from_file.classify(&far).ood && from_shards.classify(&far) == from_file.classify(&far));
    assert!(labels[0] > 0 && labels[1] > 0, "{labels:?}");
    // A changed byte: refused by its hash.
    let mut bytes = std::fs::read(&file).unwrap();
    let last = bytes.len() - 1;
    bytes[last] ^= 1;
    let bad = dir.path().join("bad.train-xi.safetensors");
    std::fs::write(&bad, &bytes).unwrap();
    let e = ood::fit_train_xi(
        &TrainXiRef {
            path: bad,
            ..shipped.clone()
        },
        limits,
    )
    .unwrap_err();
    assert!(e.to_string().contains("sha256"), "{e}");
    // The Python card writer writes the same bytes.
    let py_file = dir.path().join("py.train-xi.safetensors");
    let o = Command::new(eval_support::python())
        .current_dir(env!("CARGO_MANIFEST_DIR"))
        .args(["-c", PY_WRITE_TRAIN_XI])
        .arg(&data)
        .arg(&py_file)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let entry: Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(
        std::fs::read(&py_file).unwrap(),
        std::fs::read(&file).unwrap()
    );
    assert_eq!(entry["sha256"], json!(digest.sha256));
    assert_eq!(entry["count"], json!(300));
}
