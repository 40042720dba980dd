//! `deft eval`: the evaluation of EVALUATION.md — draw failure conditions and start–goal pairs, run
//! every planner on every pair, validate in both duration regimes, classify conditions ID/OOD, and
//! write one JSONL line per trial (docs/results-format.md) plus `<out>.meta.json`.

use anyhow::{Context, bail};
use deft_bench::eval::draw::Shard;
use deft_bench::eval::runner::{self, ConditionSource, EvalConfig, Models, Progress};
use deft_bench::eval::train_xi::TrainXiRef;
use deft_bench::eval::trial::{self, EvalPlanner, FIXED_S, SCALED_S, Trial};
use deft_bench::eval::{describe_distribution, ood, presets};
use deft_bench::sampling::{FailureDistribution, PairConfig};
use deft_diffusion::{
    Engine, EngineConfig, ModelCard, OrtDenoiser, OrtOptions, Sampler, Scheduler,
};
use deft_planning::Planner;
use indicatif::{ProgressBar, ProgressStyle};
use std::io::Write;
use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::sync::Arc;

/// `--quick`: sized to finish in about 15 minutes on the 2-core development machine with the shipped
/// model's architecture (README, "Evaluation").
pub const QUICK_CONDITIONS: usize = 200;
pub const QUICK_PAIRS: usize = 10;
pub const QUICK_BEST_OF: usize = 8;

const DEFAULT_CONDITIONS: usize = 300;
const DEFAULT_PAIRS: usize = 10;
const DEFAULT_BEST_OF: usize = 8;

#[derive(clap::Args)]
pub struct Args {
    /// Failure conditions drawn (EVALUATION.md §3), over all shards [default: 300; --quick: 200].
    #[arg(long, conflicts_with = "preset")]
    pub conditions: Option<usize>,
    /// Start–goal pairs per condition: even ones unconstrained, odd ones constrained
    /// [default: 10; --quick: 10].
    #[arg(long)]
    pub pairs: Option<usize>,
    /// Global seed: every condition and pair is a function of it and its index.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Results file (JSONL); the run's parameters go to <out>.meta.json
    /// [default: runs/eval-s<seed>.jsonl, runs/preset-<names>-s<seed>.jsonl; -shard-<i>-of-<n> added].
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Model card of DEFT (the ONNX file beside it).
    #[arg(long, env = "DEFT_MODEL", default_value = "models/deft-panda.json")]
    pub model: PathBuf,
    /// Model card of the ablation DEFT-NoConditioning (planner deft_nocond).
    #[arg(long, default_value = "models/deft-panda-nocond.json")]
    pub nocond_model: PathBuf,
    /// Planners, comma separated, or `all` [default: all whose model exists]:
    /// deft, deft_best_of_n, deft_refine, deft_service, deft_cascade, deft_nocond, baseline,
    /// classical_service, straight_line.
    #[arg(long)]
    pub planners: Option<String>,
    /// Training dataset (a `deft gen-data` folder) whose ξ define in-distribution (EVALUATION.md §5)
    /// [default: the training ξ shipped beside the model card, provenance.dataset.train_xi].
    #[arg(long)]
    pub train_data: Option<PathBuf>,
    /// Run shard i of n (0-based): a contiguous block of the conditions, global indices kept, so
    /// that the shards' results concatenate into the whole run.
    #[arg(long, default_value = "0/1")]
    pub shard: Shard,
    /// The quick preset: 200 conditions × 10 pairs, best of 8 (about 15 minutes on 2 cores).
    #[arg(long)]
    pub quick: bool,
    /// Samples of deft_best_of_n, deft_refine and deft_service [default: 8].
    #[arg(long)]
    pub best_of: Option<usize>,
    /// Named failure conditions instead of drawn ones: comma separated, or `all` (see
    /// `deft eval --list-presets`).
    #[arg(long)]
    pub preset: Option<String>,
    /// List the presets and exit.
    #[arg(long)]
    pub list_presets: bool,
    /// With --preset drawer, erasing and/or pick_place: run the task as a sequence (reach, pull/wipe/
    /// carry, retreat) on this many randomised instances instead of drawn pairs (issue 14;
    /// `deft_bench::eval::tasks`, `deft_bench::eval::pick_place`).
    #[arg(long, requires = "preset")]
    pub instances: Option<usize>,
    /// Worker threads of the classical planners and the post-processing (default: all cores).
    #[arg(long, env = "DEFT_THREADS")]
    pub threads: Option<usize>,
    /// ONNX Runtime intra-op threads of the denoiser.
    #[arg(long, default_value_t = 1)]
    pub intra_threads: usize,
    /// Denoising steps (default: the model card's).
    #[arg(long)]
    pub steps: Option<usize>,
    /// Denoising scheduler: ddpm or ddim (default: the model card's).
    #[arg(long)]
    pub scheduler: Option<Scheduler>,
    /// Conditions per chunk (drawn, planned and written together).
    #[arg(long, default_value_t = 16)]
    pub chunk: usize,
    /// DEFT requests in flight at once (the engine batches them).
    #[arg(long, default_value_t = 128)]
    pub in_flight: usize,
    /// Engine batch size (samples per denoiser call).
    #[arg(long, default_value_t = 64)]
    pub max_batch: usize,
    /// Write planning_time_s = 0, so that two runs with the same options are byte-identical.
    #[arg(long)]
    pub zero_times: bool,
    /// Issue 18: bound the real arm's surface distances on every valid answer (checked link pairs and
    /// the floor, at the validator's configurations) with the committed surface points (or this file);
    /// the smallest bounds go into the meta file's `surface_audit` and the printed summary.
    #[arg(long, num_args = 0..=1, default_missing_value = deft_core::robot::PANDA_SURFACE_POINTS_FILE)]
    pub surface_audit: Option<PathBuf>,
    /// No progress bar.
    #[arg(long)]
    pub quiet: bool,
    /// The scene benchmark instead (issue 13): these scene families, comma separated, or `all`
    /// (table, shelf, bins, cage, wall); --pairs is then pairs per scene [default: 5] and --planners
    /// picks among deft, deft_guided, classical_service, deft_cascade [default: all four]. It runs
    /// whole (no --shard, --chunk or --surface-audit).
    #[arg(long, conflicts_with_all = ["preset", "conditions", "quick", "shard", "chunk", "surface_audit"])]
    pub scenes: Option<String>,
    /// With --scenes: scenes drawn per family.
    #[arg(long, default_value_t = 8, requires = "scenes")]
    pub scene_count: usize,
    /// With --scenes: the gradient scale of deft_guided's WorldGuide.
    #[arg(long, default_value_t = deft_planning::guide::WorldGuide::DEFAULT_SCALE, requires = "scenes")]
    pub guide_scale: f64,
    /// With --scenes: deft_guided's largest move of one joint of one waypoint per denoising step, rad.
    #[arg(long, default_value_t = deft_bench::eval::scenes::GUIDE_MAX_STEP, requires = "scenes")]
    pub guide_max_step: f64,
}

/// Where the training ξ of ID/OOD come from.
enum TrainSource {
    /// `--train-data DIR`: a `deft gen-data` folder.
    Dir(PathBuf),
    /// The file the model card ships (`provenance.dataset.train_xi`).
    Shipped(TrainXiRef),
}

impl TrainSource {
    fn describe(&self) -> String {
        match self {
            TrainSource::Dir(d) => d.display().to_string(),
            TrainSource::Shipped(r) => r.path.display().to_string(),
        }
    }
}

struct Bar(ProgressBar);

impl Progress for Bar {
    fn set_total(&self, total: u64) {
        self.0.set_length(total);
    }
    fn inc(&self, n: u64) {
        self.0.inc(n);
    }
}

pub(super) fn load_planner(
    robot: &Arc<deft_core::Robot>,
    path: &Path,
    args: &Args,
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

pub(super) fn git_commit() -> String {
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
pub(super) fn write_meta(out: &Path, meta: &serde_json::Value) -> anyhow::Result<PathBuf> {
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

fn default_out(args: &Args) -> PathBuf {
    let what = match &args.preset {
        Some(p) => format!("preset-{}", p.replace(',', "+").replace(' ', "")),
        None => "eval".into(),
    };
    let shard = if args.shard.count > 1 {
        format!("-shard-{}-of-{}", args.shard.index, args.shard.count)
    } else {
        String::new()
    };
    PathBuf::from(format!("runs/{what}-s{}{shard}.jsonl", args.seed))
}

pub fn run(args: Args) -> anyhow::Result<ExitCode> {
    if args.list_presets {
        for p in presets::all() {
            println!("{:16} {}", p.name, p.description);
        }
        return Ok(ExitCode::SUCCESS);
    }
    if let Some(families) = args.scenes.clone() {
        return super::eval_scenes::run(&args, &families);
    }
    if let (Some(n), Some(p)) = (args.instances, &args.preset) {
        return super::eval_tasks::run(p, n, args.seed, args.out.clone(), args.threads);
    }
    let out = args.out.clone().unwrap_or_else(|| default_out(&args));
    let robot = Arc::new(super::load_robot(None)?);
    let pairs = args.pairs.unwrap_or(if args.quick {
        QUICK_PAIRS
    } else {
        DEFAULT_PAIRS
    });
    let best_of = args.best_of.unwrap_or(if args.quick {
        QUICK_BEST_OF
    } else {
        DEFAULT_BEST_OF
    });
    if best_of == 0 || best_of > deft_diffusion::engine::MAX_SAMPLES_PER_REQUEST {
        bail!(
            "best-of: {best_of} is not in 1..={}",
            deft_diffusion::engine::MAX_SAMPLES_PER_REQUEST
        );
    }
    if pairs == 0 || pairs > deft_bench::eval::draw::MAX_PAIRS {
        bail!(
            "pairs: {pairs} is not in 1..={}",
            deft_bench::eval::draw::MAX_PAIRS
        );
    }
    let distribution = FailureDistribution::default();
    let source = match &args.preset {
        Some(list) => {
            let p = presets::parse_list(list).map_err(|e| anyhow::anyhow!("preset: {e}"))?;
            if p.is_empty() {
                bail!("preset: no preset named");
            }
            for preset in &p {
                preset
                    .condition(&robot.limits)
                    .map_err(|e| anyhow::anyhow!("preset: {e}"))?;
            }
            ConditionSource::Presets(p)
        }
        None => {
            let count = args.conditions.unwrap_or(if args.quick {
                QUICK_CONDITIONS
            } else {
                DEFAULT_CONDITIONS
            });
            if count == 0 {
                bail!("conditions: must be at least 1");
            }
            ConditionSource::Drawn {
                count,
                distribution,
            }
        }
    };

    // Planners and models.
    let explicit = args.planners.is_some();
    let mut planners = match &args.planners {
        Some(s) => trial::parse_planners(s).map_err(|e| anyhow::anyhow!("planners: {e}"))?,
        None => EvalPlanner::ALL.to_vec(),
    };
    let wants_deft = planners
        .iter()
        .any(|p| p.is_deft() && *p != EvalPlanner::DeftNocond);
    let wants_nocond = planners.contains(&EvalPlanner::DeftNocond);
    let mut models = Models::default();
    if wants_deft {
        if args.model.exists() {
            let (p, _) = load_planner(&robot, &args.model, &args)
                .with_context(|| format!("model {}", args.model.display()))?;
            models.deft = Some(p);
        } else if explicit {
            bail!(
                "model: {} not found (planners deft, deft_best_of_n, deft_refine, deft_service, deft_cascade need it)",
                args.model.display()
            );
        } else {
            eprintln!(
                "note: no model at {}; running the classical planners only",
                args.model.display()
            );
            planners.retain(|p| !p.is_deft() || *p == EvalPlanner::DeftNocond);
        }
    }
    if wants_nocond {
        if args.nocond_model.exists() {
            let (p, _) = load_planner(&robot, &args.nocond_model, &args)
                .with_context(|| format!("nocond-model {}", args.nocond_model.display()))?;
            models.nocond = Some(p);
        } else if explicit {
            bail!(
                "nocond-model: {} not found (planner deft_nocond needs it)",
                args.nocond_model.display()
            );
        } else {
            eprintln!(
                "note: no ablation model at {}; deft_nocond is not run",
                args.nocond_model.display()
            );
            planners.retain(|p| *p != EvalPlanner::DeftNocond);
        }
    }
    if planners.is_empty() {
        bail!("planners: nothing to run");
    }

    // ID/OOD against the training ξ: a dataset folder, or by default the file the model card ships.
    let train = match &args.train_data {
        Some(d) => TrainSource::Dir(d.clone()),
        None => {
            if !args.model.exists() {
                bail!(
                    "train-data: ID/OOD (EVALUATION.md §5) needs the training ξ: the model card {} is                      not there to name them; pass --train-data DIR (a deft gen-data folder)",
                    args.model.display()
                );
            }
            match TrainXiRef::from_card_file(&args.model)
                .map_err(|e| anyhow::anyhow!("train-data: {e}"))?
            {
                Some(r) => TrainSource::Shipped(r),
                None => bail!(
                    "train-data: the model card {} ships no training ξ (provenance.dataset.train_xi); \
                     pass --train-data DIR (a deft gen-data folder)",
                    args.model.display()
                ),
            }
        }
    };
    let mut pool = rayon::ThreadPoolBuilder::new();
    if let Some(n) = args.threads {
        anyhow::ensure!(n >= 1, "--threads must be at least 1");
        pool = pool.num_threads(n);
    }
    let pool = pool.build().context("cannot start the worker threads")?;
    let classifier = pool
        .install(|| match &train {
            TrainSource::Dir(d) => ood::fit_dataset(d, &robot.limits),
            TrainSource::Shipped(r) => ood::fit_train_xi(r, &robot.limits),
        })
        .map_err(|e| anyhow::anyhow!("train-data: {e}"))?;

    let config = EvalConfig {
        seed: args.seed,
        source,
        pairs,
        shard: args.shard,
        planners: planners.clone(),
        best_of,
        pair_config: PairConfig::default(),
        chunk: args.chunk.max(1),
        max_in_flight: args.in_flight.max(1),
        zero_times: args.zero_times,
        surface: match &args.surface_audit {
            Some(p) => Some(Arc::new(
                deft_core::robot::SurfacePoints::load(&robot, p)
                    .map_err(|e| anyhow::anyhow!("--surface-audit: {e}"))?,
            )),
            None => None,
        },
        ..EvalConfig::default()
    };

    if let Some(dir) = out.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir).with_context(|| format!("cannot create {}", dir.display()))?;
    }
    let file =
        std::fs::File::create(&out).with_context(|| format!("cannot write {}", out.display()))?;
    let mut w = std::io::BufWriter::new(file);
    let bar = if args.quiet {
        ProgressBar::hidden()
    } else {
        let b = ProgressBar::new(0);
        b.set_style(
            ProgressStyle::with_template(
                "{elapsed_precise} [{bar:40}] {pos}/{len} trials ({per_sec}, eta {eta})",
            )
            .context("progress bar template")?
            .progress_chars("=> "),
        );
        b
    };
    let progress: Arc<dyn Progress> = Arc::new(Bar(bar.clone()));
    let mut sink = |trials: &[Trial]| -> Result<(), runner::EvalError> {
        for t in trials {
            debug_assert!(t.check().is_ok(), "{:?}", t.check());
            serde_json::to_writer(&mut w, t).map_err(std::io::Error::other)?;
            w.write_all(b"\n")?;
        }
        w.flush()?;
        Ok(())
    };
    let summary = pool.install(|| {
        runner::run(
            &robot,
            &config,
            &classifier,
            &models,
            progress.clone(),
            &mut sink,
        )
    })?;
    bar.finish_and_clear();
    w.flush()?;

    let thresholds = classifier.thresholds();
    let (model_name, presets_run) = match &config.source {
        ConditionSource::Presets(p) => (
            args.model.display().to_string(),
            Some(p.iter().map(|p| p.name).collect::<Vec<_>>()),
        ),
        ConditionSource::Drawn { .. } => (args.model.display().to_string(), None),
    };
    let range = config.condition_range();
    let meta = serde_json::json!({
        "schema": "deft-eval/1",
        "conditions": config.total_conditions(),
        "pairs": pairs,
        "seed": args.seed,
        "model": if models.deft.is_some() { model_name } else { "none".to_string() },
        "nocond_model": models.nocond.as_ref().map(|_| args.nocond_model.display().to_string()),
        "planners": planners.iter().map(|p| p.name()).collect::<Vec<_>>(),
        "thresholds": thresholds,
        "infeasible_constrained_conditions": summary.infeasible_constrained.len(),
        "magnitudes": describe_distribution(&distribution),
        "git_commit": git_commit(),
        "shard": { "index": config.shard.index, "count": config.shard.count,
                   "conditions": [range.start, range.end] },
        "presets": presets_run,
        "quick": args.quick,
        "best_of": best_of,
        "steps": args.steps,
        "scheduler": args.scheduler.map(|s| s.name()),
        "train_data": train.describe(),
        "train_xi_sha256": match &train {
            TrainSource::Shipped(r) => Some(r.sha256.clone()),
            TrainSource::Dir(_) => None,
        },
        "regimes": { "fixed": FIXED_S, "scaled": SCALED_S },
        "tasks": "even pairs unconstrained, odd pairs constrained",
        "timing_policy": "DEFT: planned with max_duration 10 s, timed jerk-limited time-optimal (no slack); baseline/straight_line: minimum jerk over 5 s, stretched to 10 s when \
            the 5 s trajectory fails only timing checks; one trajectory per trial, validated at 5 s and 10 s",
        "certified": "constrained pair solved (valid at 10 s) by the Cartesian planner with a generous budget: \
            5 configurations (baseline, 200 IK iterations, 128 waypoints, null-space gains 0.1 and 0.6) x 3 \
            timings (minimum jerk 5 s, 10 s, time-optimal with refinement)",
        "planning_time": if args.zero_times { "zeroed (--zero-times)" } else {
            "classical: path + timing wall time; DEFT: the request's share of the batched denoiser time \
             (inference x samples / mean batch) + post-processing and validation of its samples" },
        "infeasible_constrained": summary.infeasible_constrained,
        "pairs_not_drawn": summary.skipped,
        "failure_distribution": distribution,
        "pair_config": config.pair_config,
        "summary": {
            "trials": summary.trials,
            "trials_by_planner": summary.trials_by_planner,
            "pairs_drawn": summary.pairs_drawn,
            "constrained_pairs": summary.constrained_pairs,
            "certified_pairs": summary.certified_pairs,
            "ood_conditions": summary.ood_conditions,
            "wall_time_s": summary.wall_time_s,
            "threads": pool.current_num_threads(),
            "intra_threads": args.intra_threads,
        },
        "surface_audit": summary.surface,
    });
    let mp = write_meta(&out, &meta)?;
    println!(
        "{}",
        serde_json::to_string_pretty(&serde_json::json!({
            "out": out,
            "meta": mp,
            "conditions": [range.start, range.end],
            "trials": summary.trials,
            "pairs": summary.pairs_drawn,
            "infeasible_constrained_conditions": summary.infeasible_constrained.len(),
            "certified_pairs": summary.certified_pairs,
            "constrained_pairs": summary.constrained_pairs,
            "ood_conditions": summary.ood_conditions,
            "wall_time_s": summary.wall_time_s,
            "surface_audit": summary.surface,
        }))?
    );
    Ok(ExitCode::SUCCESS)
}
