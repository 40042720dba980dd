//! DEFT inference: the model card, the noise schedule, the denoiser backend (ONNX Runtime through
//! `ort`), the sampler (DESIGN.md §5, paper Algorithm 1) and the continuous-batching engine.

pub mod bench;
pub mod card;
pub mod denoiser;
pub mod engine;
pub mod guide;
pub mod sampler;
pub mod schedule;

pub use card::{CardError, ModelCard};
pub use denoiser::{Denoiser, DenoiserBatch, DenoiserError, OrtDenoiser, OrtOptions};
pub use engine::{Engine, EngineConfig, EngineError, EngineOutput, EngineRequest};
pub use guide::Guide;
pub use sampler::{NoiseSource, SampleRequest, SampleState, Sampler, SeededNoise};
pub use schedule::{Schedule, ScheduleError, Scheduler};
