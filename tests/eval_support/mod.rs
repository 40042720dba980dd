//! Shared helpers of the `deft eval` tests: a small training dataset, the Python of the report.
#![allow(dead_code)]

use deft::data::{ShardSample, write_shard};
use deft::sampling::{FailureDistribution, derive_seed, rng, sample_failure};
use std::path::{Path, PathBuf};
use std::process::Command;

pub const TINY_MODEL: &str = concat!(
    env!("CARGO_MANIFEST_DIR"),
    "/tests/fixtures/tiny-denoiser.json"
);

/// A dataset folder of `n` samples whose ξ are drawn from the evaluation distribution (trajectories
/// are placeholders: only ξ is read by the ID/OOD classifier), in shards of 64, with a manifest.
pub fn training_dataset(dir: &Path, n: usize, seed: u64) {
    let robot = deft::Robot::panda().unwrap();
    let names: Vec<String> = (1..=7).map(|j| format!("panda_joint{j}")).collect();
    let samples: Vec<ShardSample> = (0..n)
        .map(|i| {
            let c = sample_failure(
                &robot.limits,
                &FailureDistribution::default(),
                &mut rng(derive_seed(seed, 9, i as u64)),
            );
            ShardSample {
                positions: vec![[0.0; 7]; 4],
                velocities: vec![[0.0; 7]; 4],
                embodiment: c.embodiment.to_xi(),
                task: (i % 2) as u8,
                seed: i as u64,
                scene: None,
            }
        })
        .collect();
    std::fs::create_dir_all(dir).unwrap();
    let mut shards = Vec::new();
    for (k, chunk) in samples.chunks(64).enumerate() {
        let file = format!("shard-{k:05}.safetensors");
        write_shard(&dir.join(&file), chunk, 4, 0.25, &names).unwrap();
        shards.push(serde_json::json!({"file": file, "count": chunk.len()}));
    }
    // The manifest's fields that the readers (Rust and models/train) need.
    let manifest = serde_json::json!({
        "schema": deft::data::DATASET_SCHEMA, "count": n, "horizon": 4, "dt": 0.25,
        "joint_names": names, "shards": shards, "params": {"count": n, "seed": seed},
    });
    std::fs::write(
        dir.join("manifest.json"),
        serde_json::to_string_pretty(&manifest).unwrap(),
    )
    .unwrap();
}

/// The Python of the repository's virtual environment (`make venv`), or `DEFT_PYTHON`.
pub fn python() -> PathBuf {
    if let Ok(p) = std::env::var("DEFT_PYTHON") {
        return PathBuf::from(p);
    }
    let p = Path::new(env!("CARGO_MANIFEST_DIR")).join(".venv/bin/python");
    assert!(
        p.exists(),
        "{} not found: these tests run the report's Python (make venv, or set DEFT_PYTHON)",
        p.display()
    );
    p
}

/// `python -m deft_report --results <files> --out <dir> --no-plots` from `eval/`; panics with its
/// output unless it exits 0.
pub fn report(results: &[&Path], out: &Path) -> serde_json::Value {
    let mut cmd = Command::new(python());
    cmd.current_dir(concat!(env!("CARGO_MANIFEST_DIR"), "/eval"))
        .args(["-m", "deft_report", "--results"]);
    for r in results {
        cmd.arg(r);
    }
    let o = cmd
        .arg("--out")
        .arg(out)
        .arg("--no-plots")
        .output()
        .unwrap();
    assert!(
        o.status.success(),
        "deft_report failed ({:?}):\n{}\n{}",
        o.status.code(),
        String::from_utf8_lossy(&o.stdout),
        String::from_utf8_lossy(&o.stderr)
    );
    serde_json::from_str(&std::fs::read_to_string(out.join("report.json")).unwrap()).unwrap()
}
