//! Loading the model: what a [`Loader`] produces, why it fails, and the loader `deft serve` uses.

use super::config::ServeConfig;
use deft_core::robot::Robot;
use deft_diffusion::{
    CardError, DenoiserError, Engine, EngineConfig, ModelCard, OrtDenoiser, OrtOptions, Sampler,
    ScheduleError,
};
use std::path::PathBuf;
use std::sync::Arc;

/// What a loader produces: the running engine and the card it was built from.
pub struct Loaded {
    pub engine: Engine,
    pub card: ModelCard,
}

/// Why the model could not be loaded.
#[derive(Debug, thiserror::Error)]
pub enum LoadError {
    #[error("model card {}: {source}", path.display())]
    Card { path: PathBuf, source: CardError },
    #[error(transparent)]
    Denoiser(#[from] DenoiserError),
    /// The `--steps` (or the card's default) do not fit the card's schedule.
    #[error(transparent)]
    Schedule(#[from] ScheduleError),
    #[error("starting the engine thread: {0}")]
    EngineThread(#[from] std::io::Error),
    /// A custom loader's own reason (tests, embedders).
    #[error("{0}")]
    Other(Box<dyn std::error::Error + Send + Sync>),
}

impl From<&str> for LoadError {
    fn from(reason: &str) -> Self {
        LoadError::Other(reason.into())
    }
}

/// Builds the engine (on a blocking thread, while the server already answers health checks).
pub type Loader = Box<dyn FnOnce() -> Result<Loaded, LoadError> + Send + 'static>;

/// The loader `deft serve` uses: the model card, ONNX Runtime, the sampler and the engine, as
/// configured.
pub fn model_loader(cfg: &ServeConfig, robot: Arc<Robot>) -> Loader {
    let model = cfg.model.clone();
    let steps = cfg.steps;
    let intra_threads = if cfg.intra_threads == 0 {
        std::thread::available_parallelism().map_or(1, |n| n.get())
    } else {
        cfg.intra_threads
    };
    let cuda = cfg.cuda;
    let engine_cfg = EngineConfig {
        max_batch: cfg.max_batch,
        queue_capacity: cfg.queue_capacity,
    };
    Box::new(move || {
        let card = ModelCard::load(&model, &robot).map_err(|source| LoadError::Card {
            path: model.clone(),
            source,
        })?;
        let denoiser = OrtDenoiser::load(
            &card,
            &OrtOptions {
                intra_threads,
                cuda,
            },
        )?;
        let sampler = Sampler::from_card(&card, steps, None)?;
        let engine = Engine::start(Box::new(denoiser), sampler, engine_cfg)?;
        Ok(Loaded { engine, card })
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn errors_keep_their_numbers_and_wording() {
        let e = LoadError::from(ScheduleError::StepsOutOfRange {
            steps: 0,
            train_steps: 100,
        });
        assert_eq!(e.to_string(), "inference steps must be in [1, 100], got 0");
        let e = LoadError::from("no such model");
        assert_eq!(e.to_string(), "no such model");
        let e = LoadError::from(std::io::Error::other("no threads"));
        assert_eq!(e.to_string(), "starting the engine thread: no threads");
    }
}
