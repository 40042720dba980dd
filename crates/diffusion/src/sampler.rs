//! The DEFT sampler (DESIGN.md §5, paper Algorithm 1), one sample at a time or many in a batch:
//!
//! ```text
//! x ~ N(0, I)                                      seeded per sample
//! for t in timesteps (descending):
//!     x  <- clamp(inpaint(x))                      waypoint 0 <- (q_s, 0), waypoint T−1 <- (q_g, 0)
//!     x̂0 <- denoiser(x, t, ξ, τ)
//!     x̂0 <- inpaint(clamp(guide(x̂0)))            guide: optional, per sample (super::guide)
//!     x  <- step(x, x̂0, t -> t − stride)
//! return x̂0 of the last step
//! ```
//!
//! A [`SampleState`] carries one sample through those steps with its own ξ, endpoints, task, noise and
//! step index, so that samples at different steps share one denoiser call ([`Sampler::step_batch`]):
//! the engine's continuous batching is built on it.

use super::card::ModelCard;
use super::denoiser::{Denoiser, DenoiserBatch, DenoiserError};
use super::guide::Guide;
use super::schedule::{Schedule, ScheduleError, Scheduler, inference_stride, inference_timesteps};
use deft_core::embodiment::{Embodiment, Normalization, XI_LEN};
use deft_core::problem::Task;
use deft_core::robot::{DOF, Joints};
use deft_core::trajectory::Trajectory;
use rand::SeedableRng;
use rand_distr::{Distribution, StandardNormal};
use std::sync::Arc;

/// Where a sample's Gaussian noise comes from: the initial x_T, and each step's noise.
pub trait NoiseSource: Send {
    fn initial(&mut self, out: &mut [f32]);
    /// Noise for step `index` (only called for steps that use noise).
    fn step(&mut self, index: usize, out: &mut [f32]);
}

/// Seeded standard normal noise (ChaCha20): the same seed gives the same trajectory.
pub struct SeededNoise(rand_chacha::ChaCha20Rng);

impl SeededNoise {
    pub fn new(seed: u64) -> Self {
        SeededNoise(rand_chacha::ChaCha20Rng::seed_from_u64(seed))
    }
}

impl NoiseSource for SeededNoise {
    fn initial(&mut self, out: &mut [f32]) {
        out.iter_mut()
            .for_each(|v| *v = StandardNormal.sample(&mut self.0));
    }
    fn step(&mut self, _index: usize, out: &mut [f32]) {
        out.iter_mut()
            .for_each(|v| *v = StandardNormal.sample(&mut self.0));
    }
}

/// The seed of sample `index` of a request seeded `seed` (SplitMix64 finalizer: well-mixed, stable).
pub fn sample_seed(seed: u64, index: u64) -> u64 {
    let mut z = seed ^ index.wrapping_add(1).wrapping_mul(0x9E37_79B9_7F4A_7C15);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// What one sample is conditioned on.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SampleRequest {
    pub start: Joints,
    pub goal: Joints,
    pub embodiment: Embodiment,
    pub task: Task,
}

/// The shared, immutable part of sampling: schedule, timesteps, scheduler, normalization, shapes.
#[derive(Debug, Clone)]
pub struct Sampler {
    pub schedule: Schedule,
    pub scheduler: Scheduler,
    pub timesteps: Vec<i64>,
    pub stride: i64,
    pub normalization: Normalization,
    pub horizon: usize,
    pub channels: usize,
    pub n_tasks: usize,
    pub dt: f64,
    /// The ablation model ignores ξ and τ; they are still passed (the graph zeroes them).
    pub no_conditioning: bool,
}

impl Sampler {
    /// From the model card, with `steps` denoising steps (default: the card's) and a scheduler.
    pub fn from_card(
        card: &ModelCard,
        steps: Option<usize>,
        scheduler: Option<Scheduler>,
    ) -> Result<Self, ScheduleError> {
        let k = steps.unwrap_or(card.inference.default_steps);
        let n = card.schedule.num_train_timesteps;
        let scheduler = match scheduler {
            Some(s) => s,
            None => match card.inference.default_scheduler.parse::<Scheduler>()? {
                Scheduler::Ddim { .. } => Scheduler::Ddim {
                    eta: card.inference.ddim_eta,
                },
                s => s,
            },
        };
        Ok(Sampler {
            schedule: card.noise_schedule(),
            scheduler,
            timesteps: inference_timesteps(n, k)?,
            stride: inference_stride(n, k)? as i64,
            normalization: Normalization {
                q_lo: to_joints(&card.normalization.q_lo),
                q_hi: to_joints(&card.normalization.q_hi),
                qd_max: to_joints(&card.normalization.qd_max),
            },
            horizon: card.horizon,
            channels: card.channels(),
            n_tasks: card.n_tasks(),
            dt: card.dt,
            no_conditioning: card.conditioning.no_conditioning,
        })
    }

    /// Number of denoising steps K.
    pub fn steps(&self) -> usize {
        self.timesteps.len()
    }

    /// A fresh sample: x_T drawn from `noise`, bounds and endpoints normalized; the sampler's steps.
    pub fn start(&self, req: &SampleRequest, noise: Box<dyn NoiseSource>) -> SampleState {
        let timesteps: Arc<[i64]> = Arc::from(self.timesteps.as_slice());
        self.start_on(req, noise, timesteps, self.stride)
    }

    /// [`Sampler::start`] with `steps` denoising steps of its own ("leading" timesteps over the same
    /// schedule, skip-aware DDPM or DDIM as the sampler's scheduler): samples with different steps
    /// share a batch. Fails when `steps` is not in 1..=the training steps.
    pub fn start_with_steps(
        &self,
        req: &SampleRequest,
        noise: Box<dyn NoiseSource>,
        steps: usize,
    ) -> Result<SampleState, ScheduleError> {
        if steps == self.steps() {
            return Ok(self.start(req, noise));
        }
        let n = self.schedule.num_train_timesteps();
        let timesteps: Arc<[i64]> = inference_timesteps(n, steps)?.into();
        let stride = inference_stride(n, steps)? as i64;
        Ok(self.start_on(req, noise, timesteps, stride))
    }

    fn start_on(
        &self,
        req: &SampleRequest,
        mut noise: Box<dyn NoiseSource>,
        timesteps: Arc<[i64]>,
        stride: i64,
    ) -> SampleState {
        let n = &self.normalization;
        let xi = n.embodiment(&req.embodiment);
        let mut lo = vec![0.0f32; self.channels];
        let mut hi = vec![0.0f32; self.channels];
        for j in 0..DOF {
            lo[j] = xi[j];
            hi[j] = xi[DOF + j];
            lo[DOF + j] = xi[2 * DOF + j];
            hi[DOF + j] = xi[3 * DOF + j];
        }
        let mut task = vec![0.0f32; self.n_tasks];
        if let Some(v) = task.get_mut(req.task.index()) {
            *v = 1.0;
        }
        let mut x = vec![0.0f32; self.horizon * self.channels];
        noise.initial(&mut x);
        SampleState {
            x0_hat: vec![0.0; x.len()],
            x,
            lo,
            hi,
            start: std::array::from_fn(|j| n.position(j, req.start[j]) as f32),
            goal: std::array::from_fn(|j| n.position(j, req.goal[j]) as f32),
            xi,
            task,
            step: 0,
            timesteps,
            stride,
            noise,
            scratch: Vec::new(),
            guide: None,
            guide_scratch: Vec::new(),
        }
    }

    /// Inpaint and clamp `x` of every state and stack the batch inputs (appended to `buf`).
    fn stack(&self, states: &mut [&mut SampleState], buf: &mut BatchBuffers) {
        buf.clear();
        for s in states.iter_mut() {
            s.inpaint_x(self.horizon, self.channels);
            clamp(&mut s.x, &s.lo, &s.hi, self.channels);
            buf.sample.extend_from_slice(&s.x);
            buf.timestep.push(s.timesteps[s.step]);
            buf.embodiment.extend_from_slice(&s.xi);
            buf.task.extend_from_slice(&s.task);
        }
    }

    /// One denoising step for every state (they may be at different steps): one denoiser call.
    pub fn step_batch(
        &self,
        denoiser: &mut dyn Denoiser,
        states: &mut [&mut SampleState],
        buf: &mut BatchBuffers,
    ) -> Result<(), DenoiserError> {
        if states.is_empty() {
            return Ok(());
        }
        self.stack(states, buf);
        let out = denoiser.denoise(&DenoiserBatch {
            batch: states.len(),
            sample: &buf.sample,
            timestep: &buf.timestep,
            embodiment: &buf.embodiment,
            task: &buf.task,
        })?;
        let size = self.horizon * self.channels;
        for (i, s) in states.iter_mut().enumerate() {
            self.advance(s, &out[i * size..(i + 1) * size]);
        }
        Ok(())
    }

    /// Take the model's x̂0 for one state: guide (if the state has a guide), clamp, inpaint, scheduler
    /// step, next timestep.
    pub fn advance(&self, s: &mut SampleState, model_x0: &[f32]) {
        s.x0_hat.copy_from_slice(model_x0);
        if let Some(guide) = s.guide.clone() {
            self.apply_guide(s, guide.as_ref());
        }
        clamp(&mut s.x0_hat, &s.lo, &s.hi, self.channels);
        inpaint(
            &mut s.x0_hat,
            &s.start,
            &s.goal,
            self.horizon,
            self.channels,
        );
        let t = s.timesteps[s.step];
        let noise = if self.scheduler.needs_noise(t) {
            s.scratch.resize(s.x.len(), 0.0);
            s.noise.step(s.step, &mut s.scratch);
            Some(s.scratch.as_slice())
        } else {
            None
        };
        self.schedule
            .step(self.scheduler, &mut s.x, &s.x0_hat, t, t - s.stride, noise);
        s.step += 1;
    }

    /// Hand x̂0's positions (denormalised) to `guide` and write the interior waypoints back.
    fn apply_guide(&self, s: &mut SampleState, guide: &dyn Guide) {
        let (c, n) = (self.channels, &self.normalization);
        s.guide_scratch.clear();
        s.guide_scratch.extend(
            s.x0_hat
                .chunks_exact(c)
                .map(|row| std::array::from_fn(|j| n.position_inv(j, f64::from(row[j])))),
        );
        guide.guide(&mut s.guide_scratch, s.step, s.timesteps.len());
        let interior = 1..self.horizon.saturating_sub(1);
        for (row, q) in s
            .x0_hat
            .chunks_exact_mut(c)
            .zip(&s.guide_scratch)
            .skip(interior.start)
            .take(interior.len())
        {
            for j in 0..DOF {
                row[j] = n.position(j, q[j]) as f32;
            }
        }
    }

    /// Whether the state has been through every step.
    pub fn is_done(&self, s: &SampleState) -> bool {
        s.step >= s.timesteps.len()
    }

    /// Run every state to the end, batching all of them in each call.
    pub fn run(
        &self,
        denoiser: &mut dyn Denoiser,
        states: &mut [SampleState],
    ) -> Result<(), DenoiserError> {
        let mut buf = BatchBuffers::default();
        while states.iter().any(|s| !self.is_done(s)) {
            let mut active: Vec<&mut SampleState> =
                states.iter_mut().filter(|s| !self.is_done(s)).collect();
            self.step_batch(denoiser, &mut active, &mut buf)?;
        }
        Ok(())
    }

    /// The finished sample in raw units: positions and velocities at times k·dt.
    pub fn trajectory(&self, s: &SampleState) -> Trajectory {
        let n = &self.normalization;
        let (t, c) = (self.horizon, self.channels);
        let mut positions = Vec::with_capacity(t);
        let mut velocities = Vec::with_capacity(t);
        for k in 0..t {
            let row = &s.x0_hat[k * c..(k + 1) * c];
            positions.push(std::array::from_fn(|j| n.position_inv(j, row[j] as f64)));
            velocities.push(std::array::from_fn(|j| {
                n.velocity_inv(j, row[DOF + j] as f64)
            }));
        }
        Trajectory {
            times: (0..t).map(|k| k as f64 * self.dt).collect(),
            positions,
            velocities: Some(velocities),
            accelerations: None,
        }
    }
}

fn to_joints(v: &[f64]) -> Joints {
    std::array::from_fn(|j| v.get(j).copied().unwrap_or(0.0))
}

/// Reused buffers for the stacked batch inputs.
#[derive(Debug, Default)]
pub struct BatchBuffers {
    pub sample: Vec<f32>,
    pub timestep: Vec<i64>,
    pub embodiment: Vec<f32>,
    pub task: Vec<f32>,
}

impl BatchBuffers {
    fn clear(&mut self) {
        self.sample.clear();
        self.timestep.clear();
        self.embodiment.clear();
        self.task.clear();
    }
}

/// One sample in flight.
pub struct SampleState {
    /// Current noisy sample x_t, normalized, [T, C].
    pub x: Vec<f32>,
    /// Latest clamped and inpainted prediction x̂0, [T, C].
    pub x0_hat: Vec<f32>,
    lo: Vec<f32>,
    hi: Vec<f32>,
    start: [f32; DOF],
    goal: [f32; DOF],
    xi: [f32; XI_LEN],
    task: Vec<f32>,
    /// Index of the next timestep to run.
    pub step: usize,
    /// This sample's descending timesteps and their stride.
    timesteps: Arc<[i64]>,
    stride: i64,
    noise: Box<dyn NoiseSource>,
    scratch: Vec<f32>,
    guide: Option<Arc<dyn Guide>>,
    guide_scratch: Vec<Joints>,
}

impl SampleState {
    /// Guide this sample's x̂0 at every remaining step (`None`: unguided, the default).
    pub fn set_guide(&mut self, guide: Option<Arc<dyn Guide>>) {
        self.guide = guide;
    }

    fn inpaint_x(&mut self, horizon: usize, channels: usize) {
        inpaint(&mut self.x, &self.start, &self.goal, horizon, channels);
    }
}

/// Waypoint 0 <- (start, 0), waypoint T−1 <- (goal, 0).
fn inpaint(x: &mut [f32], start: &[f32; DOF], goal: &[f32; DOF], horizon: usize, channels: usize) {
    let last = (horizon - 1) * channels;
    for j in 0..DOF {
        x[j] = start[j];
        x[DOF + j] = 0.0;
        x[last + j] = goal[j];
        x[last + DOF + j] = 0.0;
    }
}

/// Clamp every waypoint's channels to [lo, hi].
fn clamp(x: &mut [f32], lo: &[f32], hi: &[f32], channels: usize) {
    for row in x.chunks_exact_mut(channels) {
        for c in 0..channels {
            row[c] = row[c].max(lo[c]).min(hi[c]);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sample_seeds_differ_and_are_stable() {
        assert_eq!(sample_seed(7, 0), sample_seed(7, 0));
        assert_ne!(sample_seed(7, 0), sample_seed(7, 1));
        assert_ne!(sample_seed(7, 0), sample_seed(8, 0));
    }

    #[test]
    fn clamp_and_inpaint_hold_their_invariants() {
        let (t, c) = (4, 2 * DOF);
        let mut x: Vec<f32> = (0..t * c).map(|i| (i as f32 * 0.37).sin() * 3.0).collect();
        let lo = vec![-0.5f32; c];
        let hi = vec![0.25f32; c];
        clamp(&mut x, &lo, &hi, c);
        assert!(x.iter().all(|v| (-0.5..=0.25).contains(v)));
        let s = [0.1f32; DOF];
        let g = [-0.2f32; DOF];
        inpaint(&mut x, &s, &g, t, c);
        assert_eq!(&x[..DOF], &s);
        assert!(x[DOF..c].iter().all(|v| *v == 0.0));
        assert_eq!(&x[(t - 1) * c..(t - 1) * c + DOF], &g);
    }
}
