//! DEFT inference (DESIGN.md §4–§5): from a problem's endpoints, failure ξ and task to sampled
//! joint-space trajectories, through the exported denoiser.
//!
//! - [`card`]: the [`ModelCard`] (`models/deft-panda.json`), checked against the robot, its ONNX
//!   file and the ONNX graph ([`CardError`]); it also gives the noise schedule.
//! - [`schedule`]: the ᾱ table and the step rules ([`Schedule`], [`Scheduler`]: DDPM, DDIM), the
//!   inference timesteps ([`ScheduleError`]).
//! - [`denoiser`]: the [`Denoiser`] trait (one batched call, [`DenoiserBatch`]) and its ONNX Runtime
//!   implementation [`OrtDenoiser`] ([`OrtOptions`]; the library loaded at run time,
//!   [`DenoiserError`]).
//! - [`sampler`]: the [`Sampler`] (paper Algorithm 1): a [`SampleRequest`] carried step by step as a
//!   [`SampleState`] (clamp to ξ, inpaint the endpoints, optional [`Guide`]), its noise from a
//!   [`NoiseSource`] ([`SeededNoise`]: reproducible per sample).
//! - [`engine`]: the shared continuous-batching [`Engine`] ([`EngineConfig`]): one thread owns the
//!   denoiser and batches every active [`EngineRequest`]'s samples, answering an [`EngineOutput`] or
//!   an [`EngineError`].
//! - [`guide`]: the [`Guide`] trait, cost guidance of x̂0 at every step (implemented by the planning
//!   layer with the collision world).
//! - [`bench`]: the engine efficiency measurements of `deft bench-engine`.

pub mod bench;
pub mod card;
pub mod denoiser;
pub mod engine;
pub mod guide;
pub mod sampler;
pub mod schedule;

pub use card::{CardError, ModelCard};
pub use denoiser::{Denoiser, DenoiserBatch, DenoiserError, LibraryError, OrtDenoiser, OrtOptions};
pub use engine::{Engine, EngineConfig, EngineError, EngineOutput, EngineRequest};
pub use guide::Guide;
pub use sampler::{NoiseSource, SampleRequest, SampleState, Sampler, SeededNoise};
pub use schedule::{Schedule, ScheduleError, Scheduler};
