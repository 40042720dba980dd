//! Golden parity: the Rust sampler on the tiny fixture denoiser, fed the fixture's explicit noise, must
//! reproduce the Python reference sampler (models/train/deft_train/sampler.py) to 1e-4. Runs the real
//! ONNX Runtime (ORT_DYLIB_PATH, or discovered in .venv: `make test` sets it).

use deft::diffusion::sampler::{BatchBuffers, NoiseSource, SampleRequest};
use deft::diffusion::{ModelCard, OrtDenoiser, OrtOptions, Sampler, Scheduler};
use deft::{Embodiment, Robot, Task};
use serde_json::Value;
use std::path::Path;

fn fixtures() -> &'static Path {
    Path::new(concat!(env!("CARGO_MANIFEST_DIR"), "/tests/fixtures"))
}

fn floats(v: &Value) -> Vec<f32> {
    fn walk(v: &Value, out: &mut Vec<f32>) {
        match v {
            Value::Array(a) => a.iter().for_each(|x| walk(x, out)),
            Value::Number(n) => out.push(n.as_f64().unwrap() as f32),
            other => panic!("not a number: {other}"),
        }
    }
    let mut out = Vec::new();
    walk(v, &mut out);
    out
}

fn joints(v: &Value) -> [f64; 7] {
    let f: Vec<f64> = v
        .as_array()
        .unwrap()
        .iter()
        .map(|x| x.as_f64().unwrap())
        .collect();
    f.try_into().unwrap()
}

/// Replays the fixture's noise for one batch element.
struct FixtureNoise {
    initial: Vec<f32>,
    steps: Vec<Vec<f32>>,
}

impl NoiseSource for FixtureNoise {
    fn initial(&mut self, out: &mut [f32]) {
        out.copy_from_slice(&self.initial);
    }
    fn step(&mut self, index: usize, out: &mut [f32]) {
        out.copy_from_slice(&self.steps[index]);
    }
}

#[test]
fn rust_sampler_matches_the_python_reference() {
    let robot = Robot::panda().unwrap();
    let golden: Value = serde_json::from_str(
        &std::fs::read_to_string(fixtures().join("golden-sampler.json")).unwrap(),
    )
    .unwrap();
    let card = ModelCard::load(&fixtures().join(golden["card"].as_str().unwrap()), &robot).unwrap();
    let mut denoiser = OrtDenoiser::load(&card, &OrtOptions::default()).unwrap();
    let tol = golden["tolerance"].as_f64().unwrap() as f32;
    let cases = golden["cases"].as_array().unwrap();
    assert!(cases.len() >= 3);
    let mut kinds = std::collections::HashSet::new();
    for case in cases {
        let name = case["name"].as_str().unwrap();
        let steps = case["steps"].as_u64().unwrap() as usize;
        let scheduler = match case["scheduler"].as_str().unwrap() {
            "ddpm" => Scheduler::Ddpm,
            _ => Scheduler::Ddim {
                eta: case["eta"].as_f64().unwrap(),
            },
        };
        kinds.insert(case["scheduler"].as_str().unwrap().to_string());
        let sampler = Sampler::from_card(&card, Some(steps), Some(scheduler)).unwrap();
        let want_ts: Vec<i64> = case["timesteps"]
            .as_array()
            .unwrap()
            .iter()
            .map(|t| t.as_i64().unwrap())
            .collect();
        assert_eq!(sampler.timesteps, want_ts, "{name}: timesteps");
        let b = case["batch"].as_u64().unwrap() as usize;
        let size = sampler.horizon * sampler.channels;
        let initial = floats(&case["initial_noise"]);
        let step_noise = if case["step_noise"].is_null() {
            None
        } else {
            Some(floats(&case["step_noise"]))
        };
        let mut states: Vec<_> = (0..b)
            .map(|i| {
                let xi: Vec<f64> = case["embodiment"][i]
                    .as_array()
                    .unwrap()
                    .iter()
                    .map(|x| x.as_f64().unwrap())
                    .collect();
                let req = SampleRequest {
                    start: joints(&case["q_start"][i]),
                    goal: joints(&case["q_goal"][i]),
                    embodiment: Embodiment::from_xi(&xi, &robot.limits).unwrap(),
                    task: Task::from_index(case["task"][i].as_u64().unwrap() as usize).unwrap(),
                };
                let steps_noise = (0..steps)
                    .map(|k| match &step_noise {
                        Some(n) => n[(k * b + i) * size..(k * b + i + 1) * size].to_vec(),
                        None => vec![0.0; size],
                    })
                    .collect();
                let noise = FixtureNoise {
                    initial: initial[i * size..(i + 1) * size].to_vec(),
                    steps: steps_noise,
                };
                sampler.start(&req, Box::new(noise))
            })
            .collect();
        sampler.run(&mut denoiser, &mut states).unwrap();
        let expected = floats(&case["expected"]["x0_hat"]);
        let mut worst = 0.0f32;
        for (i, s) in states.iter().enumerate() {
            for (a, e) in s.x0_hat.iter().zip(&expected[i * size..(i + 1) * size]) {
                worst = worst.max((a - e).abs());
            }
        }
        assert!(
            worst <= tol,
            "{name}: max |rust - python| = {worst} > {tol}"
        );
        // Denormalized positions too.
        let pos = floats(&case["expected"]["positions"]);
        for (i, s) in states.iter().enumerate() {
            let traj = sampler.trajectory(s);
            for (k, q) in traj.positions.iter().enumerate() {
                for j in 0..7 {
                    let e = pos[(i * sampler.horizon + k) * 7 + j] as f64;
                    assert!(
                        (q[j] - e).abs() < 1e-3,
                        "{name}: position {i},{k},{j}: {} vs {e}",
                        q[j]
                    );
                }
            }
        }
    }
    assert!(
        kinds.contains("ddpm") && kinds.contains("ddim"),
        "fixture must cover both schedulers"
    );
}

#[test]
fn a_sample_is_the_same_alone_and_in_a_batch_at_another_step() {
    // Continuous batching mixes samples at different steps in one call: results must not depend on
    // batch company.
    use deft::diffusion::SeededNoise;
    let robot = Robot::panda().unwrap();
    let card = ModelCard::load(&fixtures().join("tiny-denoiser.json"), &robot).unwrap();
    let mut denoiser = OrtDenoiser::load(&card, &OrtOptions::default()).unwrap();
    let sampler = Sampler::from_card(&card, Some(10), None).unwrap();
    let e = Embodiment::nominal(&robot.limits);
    let req = |k: f64| SampleRequest {
        start: [0.0, -0.5, 0.0, -2.0, 0.0, 1.5, 0.0],
        goal: [0.5 * k, 0.0, 0.3, -1.5, 0.2, 2.0, 0.4],
        embodiment: e,
        task: Task::Unconstrained,
    };
    let mut alone = vec![sampler.start(&req(1.0), Box::new(SeededNoise::new(42)))];
    sampler.run(&mut denoiser, &mut alone).unwrap();

    let mut target = sampler.start(&req(1.0), Box::new(SeededNoise::new(42)));
    let mut others: Vec<_> = (0..15)
        .map(|i| sampler.start(&req(0.1 * i as f64), Box::new(SeededNoise::new(i))))
        .collect();
    let mut buf = BatchBuffers::default();
    // Others start three steps ahead of the target.
    for _ in 0..3 {
        let mut refs: Vec<_> = others.iter_mut().collect();
        sampler
            .step_batch(&mut denoiser, &mut refs, &mut buf)
            .unwrap();
    }
    while !sampler.is_done(&target) {
        let mut refs: Vec<_> = others.iter_mut().filter(|s| !sampler.is_done(s)).collect();
        refs.push(&mut target);
        sampler
            .step_batch(&mut denoiser, &mut refs, &mut buf)
            .unwrap();
    }
    let worst = alone[0]
        .x0_hat
        .iter()
        .zip(&target.x0_hat)
        .map(|(a, b)| (a - b).abs())
        .fold(0.0, f32::max);
    assert!(worst <= 1e-5, "batched differs from alone by {worst}");
    assert!(alone[0].x0_hat.iter().any(|v| *v != 0.0));
}
