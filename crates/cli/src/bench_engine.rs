//! `deft bench-engine`: denoiser ceiling, engine saturation efficiency and single-request overhead,
//! measured in one run (DESIGN.md §9). Prints JSON.

use deft_core::{Embodiment, Task};
use deft_diffusion::sampler::SampleRequest;
use deft_diffusion::{ModelCard, OrtDenoiser, OrtOptions, Sampler, bench};
use std::process::ExitCode;

#[derive(clap::Args)]
pub struct Args {
    /// Model card (the ONNX file is resolved beside it).
    #[arg(long, env = "DEFT_MODEL", default_value = "models/deft-panda.json")]
    pub model: std::path::PathBuf,
    /// Engine max batch.
    #[arg(long, default_value_t = 32)]
    pub max_batch: usize,
    /// Denoising steps (default: the card's).
    #[arg(long)]
    pub steps: Option<usize>,
    /// ONNX Runtime intra-op threads.
    #[arg(long, default_value_t = 1)]
    pub intra_threads: usize,
    /// Single-sample requests for the saturation run.
    #[arg(long, default_value_t = 256)]
    pub requests: usize,
    /// Batch sizes for the ceiling table (comma separated).
    #[arg(long, default_value = "1,2,4,8,16,32,64")]
    pub batches: String,
}

pub fn run(args: Args) -> anyhow::Result<ExitCode> {
    let robot = deft_core::Robot::panda()?;
    let card = ModelCard::load(&args.model, &robot)?;
    let opts = OrtOptions {
        intra_threads: args.intra_threads,
        cuda: false,
    };
    let probe = OrtDenoiser::load(&card, &opts)?;
    let engine_denoiser = OrtDenoiser::load(&card, &opts)?;
    let sampler = Sampler::from_card(&card, args.steps, None).map_err(anyhow::Error::msg)?;
    let batches: Vec<usize> = args
        .batches
        .split(',')
        .map(|s| {
            s.trim()
                .parse::<usize>()
                .map_err(|e| anyhow::anyhow!("--batches: `{s}`: {e}"))
        })
        .collect::<Result<_, _>>()?;
    let request = SampleRequest {
        start: deft_core::robot::READY,
        goal: [0.8, -0.3, 0.4, -1.9, 0.3, 1.9, 0.2],
        embodiment: Embodiment::nominal(&robot.limits),
        task: Task::Unconstrained,
    };
    let report = bench::run(
        Box::new(probe),
        Box::new(engine_denoiser),
        sampler,
        args.max_batch,
        &batches,
        request,
        args.requests,
    )?;
    println!("{}", serde_json::to_string_pretty(&report)?);
    Ok(ExitCode::SUCCESS)
}
