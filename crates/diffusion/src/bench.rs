//! Engine efficiency measurements (DESIGN.md §9), reported by `deft bench-engine`: figures and ratios
//! measured in one run, since these machines are noisy.
//!
//! - denoiser ceiling at batch B: B ÷ (K × one call at batch B), samples per second;
//! - engine throughput at saturation ÷ that ceiling at the engine's max batch (aim ≥ 0.9);
//! - single-request latency ÷ (K × one call at batch 1) (aim ≤ 1.15): the Rust-side overhead.

use super::denoiser::{Denoiser, DenoiserBatch, DenoiserError};
use super::engine::{Engine, EngineConfig, EngineError, EngineRequest};
use super::sampler::{SampleRequest, Sampler};
use serde::Serialize;
use std::time::{Duration, Instant};

/// Median wall time of one denoiser call at batch `b` over `reps` calls (after one warm-up call).
pub fn time_call(
    denoiser: &mut dyn Denoiser,
    b: usize,
    reps: usize,
) -> Result<Duration, DenoiserError> {
    let (t, c) = (denoiser.horizon(), denoiser.channels());
    let sample: Vec<f32> = (0..b * t * c)
        .map(|i| ((i % 17) as f32 - 8.0) * 0.1)
        .collect();
    let timestep = vec![10i64; b];
    let embodiment: Vec<f32> = (0..b * 2 * c)
        .map(|i| if (i / (c / 2)) % 2 == 0 { -1.0 } else { 1.0 })
        .collect();
    let task: Vec<f32> = (0..b).flat_map(|_| [1.0f32, 0.0]).collect();
    let batch = DenoiserBatch {
        batch: b,
        sample: &sample,
        timestep: &timestep,
        embodiment: &embodiment,
        task: &task,
    };
    denoiser.denoise(&batch)?;
    let mut times: Vec<Duration> = (0..reps.max(1))
        .map(|_| {
            let t0 = Instant::now();
            denoiser.denoise(&batch).map(|_| t0.elapsed())
        })
        .collect::<Result<_, _>>()?;
    times.sort();
    Ok(times[times.len() / 2])
}

#[derive(Debug, Clone, Serialize)]
pub struct CeilingPoint {
    pub batch: usize,
    pub call_ms: f64,
    /// B ÷ (K × call): samples per second if the engine did nothing but call the model.
    pub ceiling_samples_per_s: f64,
}

#[derive(Debug, Clone, Serialize)]
pub struct EngineBench {
    pub steps: usize,
    pub max_batch: usize,
    pub ceiling: Vec<CeilingPoint>,
    pub single_latency_ms: f64,
    /// single latency ÷ (K × call at batch 1)
    pub single_latency_ratio: f64,
    pub saturation_samples_per_s: f64,
    /// saturation throughput ÷ ceiling at max batch
    pub saturation_efficiency: f64,
    pub saturation_mean_batch: f64,
    pub requests: usize,
}

/// Measure the denoiser ceiling at each batch size, then the engine: a lone request, and a flood of
/// single-sample requests that keeps the batch full.
pub fn run(
    mut probe: Box<dyn Denoiser>,
    engine_denoiser: Box<dyn Denoiser>,
    sampler: Sampler,
    max_batch: usize,
    batches: &[usize],
    request: SampleRequest,
    requests: usize,
) -> Result<EngineBench, EngineError> {
    let k = sampler.steps();
    let mut ceiling = Vec::new();
    let mut sizes: Vec<usize> = batches.to_vec();
    if !sizes.contains(&1) {
        sizes.push(1);
    }
    if !sizes.contains(&max_batch) {
        sizes.push(max_batch);
    }
    sizes.sort();
    for &b in &sizes {
        let call = time_call(probe.as_mut(), b, 15)?;
        ceiling.push(CeilingPoint {
            batch: b,
            call_ms: call.as_secs_f64() * 1e3,
            ceiling_samples_per_s: b as f64 / (k as f64 * call.as_secs_f64()),
        });
    }
    drop(probe);
    let engine = Engine::start(
        engine_denoiser,
        sampler,
        EngineConfig {
            max_batch,
            queue_capacity: requests + 8,
        },
    )
    .map_err(|_| EngineError::Stopped)?;
    // Lone request latency (median of 7).
    let mut lone: Vec<Duration> = Vec::new();
    for i in 0..8 {
        let t0 = Instant::now();
        engine.sample_blocking(EngineRequest {
            request,
            samples: 1,
            seed: i,
            steps: None,
            guide: None,
            first_sample: 0,
            deadline: None,
            span: tracing::Span::none(),
        })?;
        if i > 0 {
            lone.push(t0.elapsed());
        }
    }
    lone.sort();
    let single = lone[lone.len() / 2];
    let call1 = ceiling
        .iter()
        .find(|c| c.batch == 1)
        .map_or(f64::NAN, |c| c.call_ms);
    // Saturation: submit everything at once; the engine keeps max_batch samples in flight.
    let t0 = Instant::now();
    let pending: Vec<_> = (0..requests)
        .map(|i| {
            engine.submit(EngineRequest {
                request,
                samples: 1,
                seed: 1000 + i as u64,
                steps: None,
                guide: None,
                first_sample: 0,
                deadline: None,
                span: tracing::Span::none(),
            })
        })
        .collect::<Result<_, _>>()?;
    let mut batch_sum = 0.0;
    for p in pending {
        let out = p.blocking_recv().map_err(|_| EngineError::Stopped)??;
        batch_sum += out.mean_batch;
    }
    let elapsed = t0.elapsed().as_secs_f64();
    let throughput = requests as f64 / elapsed;
    let ceil_max = ceiling
        .iter()
        .find(|c| c.batch == max_batch)
        .map_or(f64::NAN, |c| c.ceiling_samples_per_s);
    Ok(EngineBench {
        steps: k,
        max_batch,
        single_latency_ms: single.as_secs_f64() * 1e3,
        single_latency_ratio: single.as_secs_f64() * 1e3 / (k as f64 * call1),
        saturation_samples_per_s: throughput,
        saturation_efficiency: throughput / ceil_max,
        saturation_mean_batch: batch_sum / requests as f64,
        ceiling,
        requests,
    })
}
