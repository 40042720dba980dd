//! `deft plan`: one planning request from the command line (problem JSON and/or flags), the answer,
//! its validation report and timings as JSON. Exit status 0 found, 1 no valid trajectory, 2 bad input.

use super::validate::{ProblemArgs, problem_from};
use deft::diffusion::{Engine, EngineConfig, ModelCard, OrtDenoiser, OrtOptions, Sampler};
use deft::planning::{PlanError, PlanOptions, Planner, PlannerChoice, Strategy};
use std::path::PathBuf;
use std::process::ExitCode;
use std::sync::Arc;

#[derive(clap::Args)]
pub struct Args {
    #[command(flatten)]
    pub problem: ProblemArgs,
    /// Model card of the DEFT denoiser (the ONNX file beside it). Without it (or with `--planner
    /// rrt_connect|cartesian`) only the classical planners run.
    #[arg(long, env = "DEFT_MODEL", default_value = "models/deft-panda.json")]
    pub model: PathBuf,
    /// auto (by --strategy; without a model the classical planner), deft, rrt_connect, cartesian.
    #[arg(long, default_value = "auto")]
    pub planner: PlannerChoice,
    /// With --planner auto: cascade (classical first, DEFT when it fails), deft_first, best.
    #[arg(long, default_value = "cascade")]
    pub strategy: Strategy,
    /// DEFT samples (best-of-N).
    #[arg(long, default_value_t = 8)]
    pub samples: usize,
    /// Seed: the same seed gives the same trajectory.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Denoising steps (default: the model card's).
    #[arg(long)]
    pub steps: Option<usize>,
    /// Do not refine constrained samples onto the plane, line and orientation.
    #[arg(long)]
    pub no_refine: bool,
    /// Do not fall back to the classical planner when no sample is valid.
    #[arg(long)]
    pub no_fallback: bool,
    /// ONNX Runtime intra-op threads.
    #[arg(long, default_value_t = 1)]
    pub intra_threads: usize,
    /// Also write the trajectory (JSON file format) here.
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Print on one line.
    #[arg(long)]
    pub compact: bool,
}

fn ms(d: std::time::Duration) -> f64 {
    d.as_secs_f64() * 1e3
}

pub fn run(args: Args) -> anyhow::Result<ExitCode> {
    let robot = Arc::new(super::validate::robot_from(&args.problem)?);
    let problem = problem_from(&args.problem, &robot)?;
    let obstacles = super::scene::obstacles_from(args.problem.scene.as_deref())?;
    if args.samples == 0 || args.samples > deft::diffusion::engine::MAX_SAMPLES_PER_REQUEST {
        anyhow::bail!(
            "samples: {} is not in 1..={}",
            args.samples,
            deft::diffusion::engine::MAX_SAMPLES_PER_REQUEST
        );
    }
    let wants_model = matches!(args.planner, PlannerChoice::Auto | PlannerChoice::Deft);
    let engine = if wants_model && args.model.exists() {
        let card = ModelCard::load(&args.model, &robot)?;
        let denoiser = OrtDenoiser::load(
            &card,
            &OrtOptions {
                intra_threads: args.intra_threads,
                cuda: false,
            },
        )?;
        let sampler = Sampler::from_card(&card, args.steps, None)
            .map_err(|e| anyhow::anyhow!("steps: {e}"))?;
        Some(Engine::start(
            Box::new(denoiser),
            sampler,
            EngineConfig::default(),
        )?)
    } else {
        if args.planner == PlannerChoice::Deft {
            anyhow::bail!(
                "model: {} not found (train one with models/train/reproduce.sh)",
                args.model.display()
            );
        }
        if wants_model {
            eprintln!(
                "note: no model at {}; planning with the classical planner",
                args.model.display()
            );
        }
        None
    };
    let planner = Planner::new(robot, engine);
    let opts = PlanOptions {
        samples: args.samples,
        seed: args.seed,
        refine: !args.no_refine,
        fallback: !args.no_fallback,
        planner: args.planner,
        strategy: args.strategy,
        deadline: None,
        // The engine runs the sampler's steps (`--steps`).
        steps: None,
        guide: None,
    };
    let rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(1)
        .enable_all()
        .build()?;
    let outcome = match rt.block_on(planner.plan_in(problem, opts, obstacles)) {
        Ok(o) => o,
        Err(PlanError::Invalid { field, reason }) => anyhow::bail!("{field}: {reason}"),
        Err(e) => return Err(e.into()),
    };
    if let (Some(path), Some(t)) = (&args.out, &outcome.trajectory) {
        std::fs::write(path, serde_json::to_string_pretty(t)?)?;
    }
    let t = outcome.timings;
    let json = serde_json::json!({
        "found": outcome.found,
        "planner": outcome.planner,
        "strategy": outcome.strategy,
        "attempts": outcome.attempts.iter().map(|a| serde_json::json!({
            "planner": a.planner, "valid": a.valid, "reason": a.reason, "duration": a.duration,
            "planning_ms": ms(a.planning_time), "samples": a.samples,
        })).collect::<Vec<_>>(),
        "samples_tried": outcome.samples_tried,
        "valid_samples": outcome.valid_samples,
        "seed": outcome.seed,
        "message": outcome.message,
        "timings_ms": { "queue": ms(t.queue), "inference": ms(t.inference), "postprocess": ms(t.postprocess), "fallback": ms(t.fallback), "total": ms(t.total) },
        "report": outcome.report,
        "trajectory": outcome.trajectory,
    });
    println!(
        "{}",
        if args.compact {
            serde_json::to_string(&json)?
        } else {
            serde_json::to_string_pretty(&json)?
        }
    );
    Ok(if outcome.found {
        ExitCode::SUCCESS
    } else {
        ExitCode::from(1)
    })
}
