//! The engine records a request's events in the caller's span, on the engine thread: `queued`,
//! `batched`, `finished` for an answered request, `dropped` for one whose caller left. (Its own test
//! binary: it installs the global subscriber, which the engine thread uses.)

use deft::diffusion::sampler::SampleRequest;
use deft::diffusion::{
    Denoiser, DenoiserBatch, DenoiserError, Engine, EngineConfig, EngineRequest, ModelCard, Sampler,
};
use deft::{Embodiment, Robot, Task};
use std::path::Path;
use std::sync::{Arc, Mutex};
use tracing::field::{Field, Visit};
use tracing_subscriber::layer::{Context, Layer, SubscriberExt};
use tracing_subscriber::registry::LookupSpan;

/// (span name, event message, thread name) of every event that has a span.
type Seen = Arc<Mutex<Vec<(String, String, String)>>>;

struct Capture(Seen);

struct Message(String);

impl Visit for Message {
    fn record_debug(&mut self, field: &Field, value: &dyn std::fmt::Debug) {
        if field.name() == "message" {
            self.0 = format!("{value:?}");
        }
    }
}

impl<S: tracing::Subscriber + for<'a> LookupSpan<'a>> Layer<S> for Capture {
    fn on_event(&self, event: &tracing::Event<'_>, ctx: Context<'_, S>) {
        if let Some(span) = ctx.event_span(event) {
            let mut m = Message(String::new());
            event.record(&mut m);
            let thread = std::thread::current().name().unwrap_or("").to_string();
            self.0
                .lock()
                .unwrap()
                .push((span.name().to_string(), m.0, thread));
        }
    }
}

struct Echo(usize);

impl Denoiser for Echo {
    fn denoise(&mut self, b: &DenoiserBatch<'_>) -> Result<Vec<f32>, DenoiserError> {
        std::thread::sleep(std::time::Duration::from_millis(2));
        Ok(b.sample.to_vec())
    }
    fn horizon(&self) -> usize {
        self.0
    }
    fn channels(&self) -> usize {
        14
    }
}

#[test]
fn the_engine_records_the_requests_events_in_the_callers_span() {
    let seen: Seen = Arc::default();
    tracing::subscriber::set_global_default(
        tracing_subscriber::registry().with(Capture(seen.clone())),
    )
    .unwrap();
    let robot = Robot::panda().unwrap();
    let card = ModelCard::load(
        &Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/tiny-denoiser.json"),
        &robot,
    )
    .unwrap();
    let sampler = Sampler::from_card(&card, Some(5), None).unwrap();
    let engine = Engine::start(
        Box::new(Echo(card.horizon)),
        sampler,
        EngineConfig::default(),
    )
    .unwrap();
    let request = |span| EngineRequest {
        request: SampleRequest {
            start: [0.0, -0.5, 0.0, -2.0, 0.0, 1.5, 0.0],
            goal: [0.3, 0.2, 0.3, -1.5, 0.2, 2.0, 0.4],
            embodiment: Embodiment::nominal(&robot.limits),
            task: Task::Unconstrained,
        },
        samples: 2,
        seed: 1,
        steps: None,
        guide: None,
        first_sample: 0,
        deadline: None,
        span,
    };
    let out = engine
        .sample_blocking(request(tracing::info_span!("answered")))
        .unwrap();
    assert_eq!(out.trajectories.len(), 2);
    // A caller who leaves at once: its request is dropped, in its own span.
    drop(engine.submit(request(tracing::info_span!("left"))).unwrap());
    engine
        .sample_blocking(request(tracing::info_span!("after")))
        .unwrap();

    let seen = seen.lock().unwrap().clone();
    let of = |span: &str| -> Vec<String> {
        seen.iter()
            .filter(|(s, _, _)| s == span)
            .map(|(_, m, _)| m.clone())
            .collect()
    };
    assert_eq!(
        of("answered"),
        ["queued", "batched", "finished"],
        "{seen:?}"
    );
    // (The engine may have taken it off the queue, even batched it, before the caller left.)
    let left = of("left");
    assert_eq!(left.last().map(String::as_str), Some("dropped"), "{seen:?}");
    assert!(!left.contains(&"finished".to_string()), "{seen:?}");
    assert_eq!(of("after"), ["queued", "batched", "finished"], "{seen:?}");
    assert!(
        seen.iter().all(|(_, _, thread)| thread == "deft-engine"),
        "recorded on the engine thread: {seen:?}"
    );
}
