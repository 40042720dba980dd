//! What the evaluation programs share: the model and engine options ([`ModelArgs`], [`load_planner`]),
//! the meta file beside a results file ([`write_meta`]) and the commit it names ([`git_commit`]).

use anyhow::Context;
use deft_diffusion::{
    Engine, EngineConfig, ModelCard, OrtDenoiser, OrtOptions, Sampler, Scheduler,
};
use deft_planning::Planner;
use std::path::{Path, PathBuf};
use std::sync::Arc;

/// The DEFT model and its engine.
#[derive(clap::Args, Clone, Debug)]
pub struct ModelArgs {
    /// Model card of DEFT (the ONNX file beside it).
    #[arg(long, env = "DEFT_MODEL", default_value = "models/deft-panda.json")]
    pub model: PathBuf,
    /// ONNX Runtime intra-op threads of the denoiser.
    #[arg(long, default_value_t = 1)]
    pub intra_threads: usize,
    /// Denoising steps (default: the model card's).
    #[arg(long)]
    pub steps: Option<usize>,
    /// Denoising scheduler: ddpm or ddim (default: the model card's).
    #[arg(long)]
    pub scheduler: Option<Scheduler>,
    /// DEFT requests in flight at once (the engine batches them).
    #[arg(long, default_value_t = 128)]
    pub in_flight: usize,
    /// Engine batch size (samples per denoiser call).
    #[arg(long, default_value_t = 64)]
    pub max_batch: usize,
}

/// The planner of the model card at `path` with its own engine.
pub fn load_planner(
    robot: &Arc<deft_core::Robot>,
    path: &Path,
    args: &ModelArgs,
) -> anyhow::Result<(Planner, ModelCard)> {
    let card = ModelCard::load(path, robot)?;
    let denoiser = OrtDenoiser::load(
        &card,
        &OrtOptions {
            intra_threads: args.intra_threads,
            cuda: false,
        },
    )?;
    let sampler = Sampler::from_card(&card, args.steps, args.scheduler)
        .map_err(|e| anyhow::anyhow!("steps: {e}"))?;
    let engine = Engine::start(
        Box::new(denoiser),
        sampler,
        EngineConfig {
            max_batch: args.max_batch.max(1),
            queue_capacity: args.in_flight.max(1) + 16,
        },
    )?;
    Ok((Planner::new(robot.clone(), Some(engine)), card))
}

/// The commit the run was built from: `DEFT_GIT_COMMIT`, else git's HEAD (`-dirty` with changes to
/// tracked files), else `unknown`.
pub fn git_commit() -> String {
    if let Ok(c) = std::env::var("DEFT_GIT_COMMIT") {
        return c;
    }
    let run = |args: &[&str]| {
        std::process::Command::new("git")
            .args(args)
            .output()
            .ok()
            .filter(|o| o.status.success())
            .map(|o| String::from_utf8_lossy(&o.stdout).trim().to_string())
    };
    match run(&["rev-parse", "HEAD"]) {
        Some(head) if !head.is_empty() => {
            let dirty = run(&["status", "--porcelain", "--untracked-files=no"])
                .is_some_and(|s| !s.is_empty());
            if dirty { format!("{head}-dirty") } else { head }
        }
        _ => "unknown".into(),
    }
}

/// Write `meta` (pretty JSON) beside the results `out` as `<out>.meta.json`; its path.
pub fn write_meta(out: &Path, meta: &serde_json::Value) -> anyhow::Result<PathBuf> {
    let mp = meta_path(out);
    std::fs::write(&mp, serde_json::to_string_pretty(meta)? + "\n")
        .with_context(|| format!("cannot write {}", mp.display()))?;
    Ok(mp)
}

fn meta_path(out: &Path) -> PathBuf {
    let mut s = out.as_os_str().to_owned();
    s.push(".meta.json");
    PathBuf::from(s)
}
