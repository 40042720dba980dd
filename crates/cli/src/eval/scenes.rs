//! `deft eval scenes --families FAMILIES`: the scene benchmark (`deft_bench::eval::scenes`): per
//! family `--scene-count` scenes × `--pairs` certified pairs, each planner in the scene, one JSONL line per
//! trial in `--out` plus `<out>.meta.json`, a progress line per scene on stderr, the summary as JSON
//! on stdout.

use super::common::{ModelArgs, git_commit, load_planner, write_meta};
use anyhow::{Context, bail};
use deft_bench::eval::scene_pairs::{
    CERTIFY_ITERATIONS, LEVEL_HEIGHT, MAX_ATTEMPTS, NEAR_CLEARANCE,
};
use deft_bench::eval::scenes::{self, SceneDone, SceneEvalConfig, SceneSummary, SceneTrial};
use deft_bench::eval::trial::EvalPlanner;
use deft_bench::eval::trial::{FIXED_S, SCALED_S};
use std::io::Write;
use std::path::PathBuf;
use std::process::ExitCode;
use std::sync::Arc;
use std::time::Instant;

/// Pairs per scene when --pairs is not given.
const DEFAULT_SCENE_PAIRS: usize = 5;

#[derive(clap::Args)]
pub struct Args {
    /// Scene families, comma separated, or `all` (table, shelf, bins, cage, wall, near).
    #[arg(long, default_value = "all")]
    pub families: String,
    /// Scenes drawn per family.
    #[arg(long, default_value_t = 8)]
    pub scene_count: usize,
    /// Certified start–goal pairs per scene [default: 5].
    #[arg(long)]
    pub pairs: Option<usize>,
    /// Planners, comma separated, or `all`: deft, deft_guided, classical_service, deft_cascade
    /// [default: all four].
    #[arg(long)]
    pub planners: Option<String>,
    /// Global seed: every scene and pair is a function of it and its index.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Results file (JSONL); the run's parameters go to <out>.meta.json [default: runs/scenes-s<seed>.jsonl].
    #[arg(long)]
    pub out: Option<PathBuf>,
    #[command(flatten)]
    pub engine: ModelArgs,
    /// Samples of the DEFT planners [default: 8].
    #[arg(long)]
    pub best_of: Option<usize>,
    /// The gradient scale of deft_guided's WorldGuide.
    #[arg(long, default_value_t = deft_planning::guide::WorldGuide::DEFAULT_SCALE)]
    pub guide_scale: f64,
    /// deft_guided's largest move of one joint of one waypoint per denoising step, rad.
    #[arg(long, default_value_t = deft_bench::eval::scenes::GUIDE_MAX_STEP)]
    pub guide_max_step: f64,
    /// Worker threads of the classical planners and the post-processing (default: all cores).
    #[arg(long, env = "DEFT_THREADS")]
    pub threads: Option<usize>,
    /// Write planning_time_s = 0, so that two runs with the same options are byte-identical.
    #[arg(long)]
    pub zero_times: bool,
    /// No progress line per scene.
    #[arg(long)]
    pub quiet: bool,
}

/// The checked sizes and scales of a run: families, planners, pairs per scene, samples.
struct Checked {
    families: Vec<deft_bench::sampling::scene_families::Family>,
    planners: Vec<EvalPlanner>,
    pairs: usize,
    best_of: usize,
}

fn check(args: &Args) -> anyhow::Result<Checked> {
    let families =
        scenes::parse_families(&args.families).map_err(|e| anyhow::anyhow!("families: {e}"))?;
    let planners = match &args.planners {
        Some(s) => scenes::parse_scene_planners(s).map_err(|e| anyhow::anyhow!("planners: {e}"))?,
        None => EvalPlanner::SCENES.to_vec(),
    };
    let pairs = args.pairs.unwrap_or(DEFAULT_SCENE_PAIRS);
    if pairs == 0 || pairs > 10_000 {
        bail!("pairs: {pairs} is not in 1..=10000");
    }
    if args.scene_count == 0 || args.scene_count > 100_000 {
        bail!("scene-count: {} is not in 1..=100000", args.scene_count);
    }
    if !(args.guide_scale.is_finite() && args.guide_scale >= 0.0) {
        bail!(
            "guide-scale: {} is not a finite number >= 0",
            args.guide_scale
        );
    }
    if !(args.guide_max_step.is_finite() && args.guide_max_step > 0.0 && args.guide_max_step <= 1.0)
    {
        bail!(
            "guide-max-step: {} is not in (0, 1] rad",
            args.guide_max_step
        );
    }
    let best_of = args.best_of.unwrap_or(8);
    if best_of == 0 || best_of > deft_diffusion::engine::MAX_SAMPLES_PER_REQUEST {
        bail!(
            "best-of: {best_of} is not in 1..={}",
            deft_diffusion::engine::MAX_SAMPLES_PER_REQUEST
        );
    }
    Ok(Checked {
        families,
        planners,
        pairs,
        best_of,
    })
}

pub fn run(args: Args) -> anyhow::Result<ExitCode> {
    let Checked {
        families,
        planners,
        pairs,
        best_of,
    } = check(&args)?;
    let args = &args;
    let robot = Arc::new(crate::load_robot(None)?);
    let deft = if planners.iter().any(|p| p.is_deft()) {
        if !args.engine.model.exists() {
            bail!(
                "model: {} not found (planners deft, deft_guided, deft_cascade need it)",
                args.engine.model.display()
            );
        }
        let (p, _) = load_planner(&robot, &args.engine.model, &args.engine)
            .with_context(|| format!("model {}", args.engine.model.display()))?;
        Some(p)
    } else {
        None
    };
    let config = SceneEvalConfig {
        seed: args.seed,
        families: families.clone(),
        scenes: args.scene_count,
        pairs,
        planners: planners.clone(),
        best_of,
        guide_scale: args.guide_scale,
        guide_max_step: args.guide_max_step,
        max_in_flight: args.engine.in_flight.max(1),
        zero_times: args.zero_times,
        ..SceneEvalConfig::default()
    };
    let out = args
        .out
        .clone()
        .unwrap_or_else(|| PathBuf::from(format!("runs/scenes-s{}.jsonl", args.seed)));
    if let Some(dir) = out.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir)
            .with_context(|| format!("out: cannot create {}", dir.display()))?;
    }
    let file = std::fs::File::create(&out)
        .with_context(|| format!("out: cannot write {}", out.display()))?;
    let mut w = std::io::BufWriter::new(file);
    let mut pool = rayon::ThreadPoolBuilder::new();
    if let Some(n) = args.threads {
        anyhow::ensure!(n >= 1, "threads: must be at least 1");
        pool = pool.num_threads(n);
    }
    let pool = pool.build().context("cannot start the worker threads")?;
    let started = Instant::now();
    let total = families.len() * args.scene_count;
    let mut done_scenes = 0usize;
    let quiet = args.quiet;
    let mut progress = |d: &SceneDone| {
        done_scenes += 1;
        if quiet {
            return;
        }
        let ok: Vec<String> = d
            .successes
            .iter()
            .map(|(p, n)| format!("{} {n}/{}", p.name(), d.pairs))
            .collect();
        eprintln!(
            "[{:7.1} s] scene {done_scenes}/{total}: {} #{} — {} pairs ({} slots given up), at 10 s: {} (draw {:.1} s, plan {:.1} s)",
            started.elapsed().as_secs_f64(),
            d.family.name(),
            d.scene,
            d.pairs,
            d.slots_given_up,
            ok.join(", "),
            d.draw_s,
            d.plan_s,
        );
    };
    let mut sink = |trials: &[SceneTrial]| -> Result<(), deft_bench::eval::EvalError> {
        for t in trials {
            serde_json::to_writer(&mut w, t).map_err(std::io::Error::other)?;
            w.write_all(b"\n")?;
        }
        w.flush()?;
        Ok(())
    };
    let summary =
        pool.install(|| scenes::run(&robot, &config, deft.as_ref(), &mut progress, &mut sink))?;
    w.flush()?;
    let model = deft
        .as_ref()
        .map(|_| args.engine.model.display().to_string());
    let checked = Checked {
        families,
        planners,
        pairs,
        best_of,
    };
    let meta = meta(args, &checked, model, &summary, pool.current_num_threads());
    let mp = write_meta(&out, &meta)?;
    println!(
        "{}",
        serde_json::to_string_pretty(&serde_json::json!({
            "out": out, "meta": mp, "summary": summary,
        }))?
    );
    Ok(ExitCode::SUCCESS)
}

/// The run's `<out>.meta.json` (schema `deft-eval-scenes/1`).
fn meta(
    args: &Args,
    checked: &Checked,
    model: Option<String>,
    summary: &SceneSummary,
    threads: usize,
) -> serde_json::Value {
    serde_json::json!({
        "schema": "deft-eval-scenes/1",
        "seed": args.seed,
        "families": checked.families.iter().map(|f| f.name()).collect::<Vec<_>>(),
        "scenes_per_family": args.scene_count,
        "pairs_per_scene": checked.pairs,
        "planners": checked.planners.iter().map(|p| p.name()).collect::<Vec<_>>(),
        "model": model,
        "best_of": checked.best_of,
        "guide_scale": args.guide_scale,
        "guide_max_step": args.guide_max_step,
        "steps": args.engine.steps,
        "regimes": { "fixed": FIXED_S, "scaled": SCALED_S },
        "pair_kinds": "table: free, level, hard, level (pair index mod 4); near: near only; other families: free, \
            hard alternating; level = constrained motion on the table top (TCP height above the top in the level \
            range, both TCP positions above it); near = both endpoints' real-surface clearance to the scene in the \
            near range (a table, bins or shelf scene)",
        "near_clearance_m": NEAR_CLEARANCE,
        "environment_check": "covering spheres (panda-covering-v2) as the broad phase, the real surface \
            (panda-surface-v2 points less their covering radius) decides; covering_refused: the spheres alone \
            would refuse an endpoint",
        "level_height_above_top_m": LEVEL_HEIGHT,
        "certified": format!("every kept pair: unconstrained by RRT-Connect under xi in the scene ({CERTIFY_ITERATIONS} \
            iterations, no time limit, shortcut), constrained by the Cartesian oracle of deft eval (5 configurations); \
            each path timed minimum jerk 5 s / 10 s and time-optimal, valid at 10 s; up to {MAX_ATTEMPTS} draws per slot"),
        "planning_time": if args.zero_times { "zeroed (--zero-times)" } else {
            "the request's share of the batched denoiser time + post-processing, validation and fallback" },
        "git_commit": git_commit(),
        "summary": summary,
        "threads": threads,
    })
}
