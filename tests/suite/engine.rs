//! The continuous-batching engine: batch invariance and determinism on the real ONNX Runtime with the
//! tiny fixture model; dropping, deadlines, queue limits and a concurrent stress test with a slow fake
//! denoiser (the mechanism under test is the engine, not the model).

use deft::diffusion::sampler::SampleRequest;
use deft::diffusion::{
    Denoiser, DenoiserBatch, DenoiserError, Engine, EngineConfig, EngineError, EngineRequest,
    ModelCard, OrtDenoiser, OrtOptions, Sampler,
};
use deft::{Embodiment, Robot, Task};
use std::path::Path;
use std::sync::atomic::Ordering;
use std::time::{Duration, Instant};

fn card(robot: &Robot) -> ModelCard {
    ModelCard::load(
        &Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/tiny-denoiser.json"),
        robot,
    )
    .unwrap()
}

fn problem(robot: &Robot, k: f64) -> SampleRequest {
    SampleRequest {
        start: [0.0, -0.5, 0.0, -2.0, 0.0, 1.5, 0.0],
        goal: [0.6 * k - 0.3, 0.2, 0.3, -1.5, 0.2, 2.0, 0.4],
        embodiment: Embodiment::nominal(&robot.limits),
        task: if k > 0.5 {
            Task::Constrained
        } else {
            Task::Unconstrained
        },
    }
}

fn ort_engine(robot: &Robot, max_batch: usize) -> Engine {
    let card = card(robot);
    let denoiser = OrtDenoiser::load(&card, &OrtOptions::default()).unwrap();
    let sampler = Sampler::from_card(&card, Some(10), None).unwrap();
    Engine::start(
        Box::new(denoiser),
        sampler,
        EngineConfig {
            max_batch,
            queue_capacity: 64,
        },
    )
    .unwrap()
}

fn max_diff(a: &deft::Trajectory, b: &deft::Trajectory) -> f64 {
    a.positions
        .iter()
        .flatten()
        .zip(b.positions.iter().flatten())
        .map(|(x, y)| (x - y).abs())
        .fold(0.0, f64::max)
}

#[test]
fn same_answer_alone_and_among_fifteen_others() {
    let robot = Robot::panda().unwrap();
    let engine = ort_engine(&robot, 64);
    let target = EngineRequest {
        request: problem(&robot, 0.3),
        samples: 3,
        seed: 99,
        steps: None,
        guide: None,
        first_sample: 0,
        deadline: None,
        span: tracing::Span::none(),
    };
    let alone = engine.sample_blocking(target.clone()).unwrap();
    assert_eq!(alone.trajectories.len(), 3);
    // Submit 15 others first, at staggered times, then the target: they share batches at different steps.
    let mut pending = Vec::new();
    for i in 0..15 {
        let r = EngineRequest {
            request: problem(&robot, i as f64 / 15.0),
            samples: 1 + i % 4,
            seed: i as u64,
            steps: None,
            guide: None,
            first_sample: 0,
            deadline: None,
            span: tracing::Span::none(),
        };
        pending.push(engine.submit(r).unwrap());
        if i % 5 == 4 {
            std::thread::sleep(Duration::from_millis(2));
        }
    }
    let batched = engine
        .submit(target)
        .unwrap()
        .blocking_recv()
        .unwrap()
        .unwrap();
    for p in pending {
        assert!(p.blocking_recv().unwrap().is_ok());
    }
    assert!(
        batched.mean_batch > 1.0,
        "the target should have shared batches (mean {})",
        batched.mean_batch
    );
    for (a, b) in alone.trajectories.iter().zip(&batched.trajectories) {
        let d = max_diff(a, b);
        assert!(d <= 1e-5, "alone vs batched differ by {d}");
    }
    // Distinct samples of one request differ (their seeds differ).
    assert!(max_diff(&alone.trajectories[0], &alone.trajectories[1]) > 1e-6);
}

#[test]
fn same_seed_same_trajectory_other_seed_other_trajectory() {
    let robot = Robot::panda().unwrap();
    let engine = ort_engine(&robot, 8);
    let r = |seed| EngineRequest {
        request: problem(&robot, 0.7),
        samples: 2,
        seed,
        steps: None,
        guide: None,
        first_sample: 0,
        deadline: None,
        span: tracing::Span::none(),
    };
    let a = engine.sample_blocking(r(5)).unwrap();
    let b = engine.sample_blocking(r(5)).unwrap();
    let c = engine.sample_blocking(r(6)).unwrap();
    assert_eq!(a.trajectories, b.trajectories);
    assert!(max_diff(&a.trajectories[0], &c.trajectories[0]) > 1e-6);
    // Endpoints are inpainted exactly (to f32 precision of the normalized space).
    let t = &a.trajectories[0];
    for j in 0..7 {
        assert!((t.positions[0][j] - r(5).request.start[j]).abs() < 1e-5);
        assert!((t.positions.last().unwrap()[j] - r(5).request.goal[j]).abs() < 1e-5);
    }
}

/// A fake denoiser that takes `delay` per call and returns the input (so samples never finish early).
struct Slow {
    delay: Duration,
    horizon: usize,
    calls: std::sync::Arc<std::sync::atomic::AtomicUsize>,
    max_batch_seen: std::sync::Arc<std::sync::atomic::AtomicUsize>,
}

impl Denoiser for Slow {
    fn denoise(&mut self, b: &DenoiserBatch<'_>) -> Result<Vec<f32>, DenoiserError> {
        std::thread::sleep(self.delay);
        self.calls.fetch_add(1, Ordering::SeqCst);
        self.max_batch_seen.fetch_max(b.batch, Ordering::SeqCst);
        Ok(b.sample.to_vec())
    }
    fn horizon(&self) -> usize {
        self.horizon
    }
    fn channels(&self) -> usize {
        14
    }
}

fn slow_engine(
    robot: &Robot,
    delay_ms: u64,
    steps: usize,
    config: EngineConfig,
) -> (
    Engine,
    std::sync::Arc<std::sync::atomic::AtomicUsize>,
    std::sync::Arc<std::sync::atomic::AtomicUsize>,
) {
    let card = card(robot);
    let calls = std::sync::Arc::new(std::sync::atomic::AtomicUsize::new(0));
    let seen = std::sync::Arc::new(std::sync::atomic::AtomicUsize::new(0));
    let d = Slow {
        delay: Duration::from_millis(delay_ms),
        horizon: card.horizon,
        calls: calls.clone(),
        max_batch_seen: seen.clone(),
    };
    let sampler = Sampler::from_card(&card, Some(steps), None).unwrap();
    (
        Engine::start(Box::new(d), sampler, config).unwrap(),
        calls,
        seen,
    )
}

#[test]
fn the_active_samples_gauge_is_zero_once_the_reply_arrives() {
    // The gauge is published before the replies go out: a scrape right after a reply never counts
    // the samples of the finished request.
    let robot = Robot::panda().unwrap();
    let (engine, _, _) = slow_engine(
        &robot,
        1,
        5,
        EngineConfig {
            max_batch: 64,
            queue_capacity: 8,
        },
    );
    for round in 0..20 {
        let rx = engine
            .submit(EngineRequest {
                request: problem(&robot, 0.2),
                samples: 3,
                seed: round,
                steps: None,
                guide: None,
                first_sample: 0,
                deadline: None,
                span: tracing::Span::none(),
            })
            .unwrap();
        let got = rx.blocking_recv().unwrap().unwrap();
        assert_eq!(got.trajectories.len(), 3);
        assert_eq!(
            engine.stats().active_samples.load(Ordering::SeqCst),
            0,
            "round {round}: the finished samples are still counted after the reply"
        );
    }
}

#[test]
fn a_caller_who_leaves_is_dropped_from_the_running_batch() {
    let robot = Robot::panda().unwrap();
    let (engine, calls, _) = slow_engine(
        &robot,
        5,
        100,
        EngineConfig {
            max_batch: 64,
            queue_capacity: 8,
        },
    );
    let rx = engine
        .submit(EngineRequest {
            request: problem(&robot, 0.2),
            samples: 16,
            seed: 1,
            steps: None,
            guide: None,
            first_sample: 0,
            deadline: None,
            span: tracing::Span::none(),
        })
        .unwrap();
    let t0 = Instant::now();
    while engine.stats().active_samples.load(Ordering::SeqCst) != 16 {
        assert!(
            t0.elapsed() < Duration::from_secs(5),
            "samples never joined the batch"
        );
        std::thread::sleep(Duration::from_millis(1));
    }
    drop(rx);
    while engine.stats().active_samples.load(Ordering::SeqCst) != 0 {
        assert!(
            t0.elapsed() < Duration::from_secs(5),
            "dropped samples stayed in the batch"
        );
        std::thread::sleep(Duration::from_millis(1));
    }
    let after = calls.load(Ordering::SeqCst);
    assert!(
        after < 100,
        "the engine ran all {after} steps for a caller who left"
    );
    assert_eq!(engine.stats().dropped.load(Ordering::SeqCst), 1);
    std::thread::sleep(Duration::from_millis(30));
    assert_eq!(
        calls.load(Ordering::SeqCst),
        after,
        "an idle engine must not keep calling the denoiser"
    );
}

#[test]
fn deadline_answers_deadline_exceeded_and_frees_the_batch() {
    let robot = Robot::panda().unwrap();
    let (engine, _, _) = slow_engine(
        &robot,
        5,
        100,
        EngineConfig {
            max_batch: 64,
            queue_capacity: 8,
        },
    );
    let deadline = Instant::now() + Duration::from_millis(60);
    let rx = engine
        .submit(EngineRequest {
            request: problem(&robot, 0.2),
            samples: 4,
            seed: 1,
            steps: None,
            guide: None,
            first_sample: 0,
            deadline: Some(deadline),
            span: tracing::Span::none(),
        })
        .unwrap();
    let got = rx.blocking_recv().unwrap();
    assert!(
        matches!(got, Err(EngineError::DeadlineExceeded { .. })),
        "{got:?}"
    );
    assert!(Instant::now() < deadline + Duration::from_millis(200));
    assert_eq!(engine.stats().active_samples.load(Ordering::SeqCst), 0);
}

#[test]
fn a_full_queue_is_refused_at_once() {
    let robot = Robot::panda().unwrap();
    let (engine, _, _) = slow_engine(
        &robot,
        20,
        50,
        EngineConfig {
            max_batch: 1,
            queue_capacity: 2,
        },
    );
    let mut ok = Vec::new();
    let mut full = 0;
    for i in 0..10 {
        let t = Instant::now();
        match engine.submit(EngineRequest {
            request: problem(&robot, 0.1),
            samples: 1,
            seed: i,
            steps: None,
            guide: None,
            first_sample: 0,
            deadline: None,
            span: tracing::Span::none(),
        }) {
            Ok(rx) => ok.push(rx),
            Err(EngineError::QueueFull { capacity: 2 }) => full += 1,
            Err(e) => panic!("{e}"),
        }
        assert!(
            t.elapsed() < Duration::from_millis(50),
            "submit must not block"
        );
    }
    assert!(
        full >= 6,
        "only {full} refusals with capacity 2 and a busy engine"
    );
    assert!(!ok.is_empty());
    drop(ok);
}

#[test]
fn stress_every_request_is_answered_exactly_once() {
    let robot = Robot::panda().unwrap();
    let (engine, _, seen) = slow_engine(
        &robot,
        1,
        5,
        EngineConfig {
            max_batch: 16,
            queue_capacity: 32,
        },
    );
    let mut handles = Vec::new();
    for t in 0..8u64 {
        let engine = engine.clone();
        let req = problem(&robot, t as f64 / 8.0);
        handles.push(std::thread::spawn(move || {
            let (mut answered, mut full, mut late) = (0, 0, 0);
            for i in 0..25u64 {
                let deadline = (i % 7 == 3).then(|| Instant::now() + Duration::from_millis(2));
                match engine.submit(EngineRequest {
                    request: req,
                    samples: 1 + (i as usize % 5),
                    seed: t * 100 + i,
                    steps: None,
                    guide: None,
                    first_sample: 0,
                    deadline,
                    span: tracing::Span::none(),
                }) {
                    Ok(rx) => {
                        if i % 11 == 5 {
                            drop(rx); // the caller leaves
                            continue;
                        }
                        match rx
                            .blocking_recv()
                            .expect("a request was lost: its reply channel closed unanswered")
                        {
                            Ok(out) => {
                                assert_eq!(out.trajectories.len(), 1 + (i as usize % 5));
                                answered += 1
                            }
                            Err(EngineError::DeadlineExceeded { .. }) => late += 1,
                            Err(e) => panic!("{e}"),
                        }
                    }
                    Err(EngineError::QueueFull { .. }) => full += 1,
                    Err(e) => panic!("{e}"),
                }
            }
            (answered, full, late)
        }));
    }
    let t0 = Instant::now();
    let mut total = 0;
    for h in handles {
        let (a, f, l) = h.join().unwrap();
        total += a + f + l;
    }
    assert!(t0.elapsed() < Duration::from_secs(60));
    // 8 threads × 25, less the 2 per thread that left (i = 5, 16).
    assert_eq!(total, 8 * 23);
    assert!(
        seen.load(Ordering::SeqCst) > 1,
        "concurrent requests never shared a batch"
    );
    assert!(seen.load(Ordering::SeqCst) <= 16, "max_batch exceeded");
}

#[test]
fn per_request_steps_match_an_engine_configured_with_them_alone_and_batched() {
    let robot = Robot::panda().unwrap();
    let card = card(&robot);
    let engine_with = |k| {
        let denoiser = OrtDenoiser::load(&card, &OrtOptions::default()).unwrap();
        let sampler = Sampler::from_card(&card, Some(k), None).unwrap();
        Engine::start(Box::new(denoiser), sampler, EngineConfig::default()).unwrap()
    };
    let request = |steps, seed| EngineRequest {
        request: problem(&robot, 0.3),
        samples: 2,
        seed,
        steps,
        guide: None,
        first_sample: 0,
        deadline: None,
        span: tracing::Span::none(),
    };
    let ten = engine_with(10);
    let reference = engine_with(25).sample_blocking(request(None, 5)).unwrap();
    let alone = ten.sample_blocking(request(Some(25), 5)).unwrap();
    let default = ten.sample_blocking(request(None, 5)).unwrap();
    // Others at the engine's 10 steps in the same batches.
    let others: Vec<_> = (0..6)
        .map(|i| ten.submit(request(None, 100 + i)).unwrap())
        .collect();
    let batched = ten.sample_blocking(request(Some(25), 5)).unwrap();
    for o in others {
        assert!(o.blocking_recv().unwrap().is_ok());
    }
    for i in 0..2 {
        let d = max_diff(&reference.trajectories[i], &alone.trajectories[i]);
        assert!(
            d <= 1e-5,
            "25 steps per request vs configured differ by {d}"
        );
        let d = max_diff(&reference.trajectories[i], &batched.trajectories[i]);
        assert!(
            d <= 1e-5,
            "25 steps batched with 10-step samples differ by {d}"
        );
        assert!(max_diff(&default.trajectories[i], &alone.trajectories[i]) > 1e-6);
    }
    // A request continued from sample 2 of the same seed gives samples 2.. of one request of all.
    let all = ten.sample_blocking(EngineRequest {
        samples: 5,
        ..request(None, 8)
    });
    let tail = ten.sample_blocking(EngineRequest {
        samples: 3,
        first_sample: 2,
        ..request(None, 8)
    });
    let (all, tail) = (all.unwrap(), tail.unwrap());
    for i in 0..3 {
        let d = max_diff(&all.trajectories[2 + i], &tail.trajectories[i]);
        assert!(d <= 1e-5, "continued sample {i} differs by {d}");
    }
    // Outside 1..=the training steps: refused at once.
    for k in [0, 101] {
        match ten.submit(request(Some(k), 1)) {
            Err(EngineError::BadSteps { got, max }) => assert_eq!((got, max), (k, 100)),
            other => panic!("steps {k}: {:?}", other.map(|_| ())),
        }
    }
}

/// Pushes joint 1 of every interior waypoint up by `push` rad per step (a stand-in for a collision
/// cost's gradient: the mechanism under test is where the guide runs, not what it computes).
#[derive(Debug)]
struct PushJoint1 {
    push: f64,
}

impl deft::diffusion::Guide for PushJoint1 {
    fn guide(&self, positions: &mut [deft::Joints], _step: usize, _steps: usize) {
        for q in positions.iter_mut() {
            q[0] += self.push;
        }
    }
}

#[test]
fn a_guide_moves_the_interior_before_clamping_alone_and_in_a_batch_alike() {
    let robot = Robot::panda().unwrap();
    let engine = ort_engine(&robot, 16);
    let request = |guide: Option<std::sync::Arc<dyn deft::diffusion::Guide>>, seed| EngineRequest {
        request: problem(&robot, 0.2),
        samples: 2,
        seed,
        steps: None,
        guide,
        first_sample: 0,
        deadline: None,
        span: tracing::Span::none(),
    };
    let plain = engine.sample_blocking(request(None, 3)).unwrap();
    let small: std::sync::Arc<dyn deft::diffusion::Guide> =
        std::sync::Arc::new(PushJoint1 { push: 0.05 });
    let guided = engine
        .sample_blocking(request(Some(small.clone()), 3))
        .unwrap();
    let (p, g) = (&plain.trajectories[0], &guided.trajectories[0]);
    let n = p.positions.len();
    // The interior moved towards +joint 1; the inpainted end points did not.
    let mean = |t: &deft::Trajectory| {
        t.positions[1..n - 1].iter().map(|q| q[0]).sum::<f64>() / (n - 2) as f64
    };
    assert!(mean(g) > mean(p) + 0.01, "{} vs {}", mean(g), mean(p));
    assert!((g.positions[0][0] - p.positions[0][0]).abs() < 1e-6);
    assert!((g.positions[n - 1][0] - p.positions[n - 1][0]).abs() < 1e-6);

    // A huge push is clamped to ξ: the guide runs before the clamp.
    let huge: std::sync::Arc<dyn deft::diffusion::Guide> =
        std::sync::Arc::new(PushJoint1 { push: 100.0 });
    let clamped = engine.sample_blocking(request(Some(huge), 3)).unwrap();
    let q_max = robot.limits.q_max[0];
    for q in &clamped.trajectories[0].positions[1..n - 1] {
        assert!(
            q[0] <= q_max + 1e-5 && q[0] > q_max - 1e-3,
            "{} vs {q_max}",
            q[0]
        );
    }

    // Alone or sharing batches with unguided requests: the same guided samples.
    let others: Vec<_> = (0..6)
        .map(|i| engine.submit(request(None, 10 + i)).unwrap())
        .collect();
    let batched = engine
        .submit(request(Some(small), 3))
        .unwrap()
        .blocking_recv()
        .unwrap()
        .unwrap();
    for o in others {
        assert!(o.blocking_recv().unwrap().is_ok());
    }
    for (a, b) in guided.trajectories.iter().zip(&batched.trajectories) {
        let d = max_diff(a, b);
        assert!(d <= 1e-5, "guided alone vs batched differ by {d}");
    }
}
