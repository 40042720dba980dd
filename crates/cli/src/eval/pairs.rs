//! `deft eval pairs` (and `deft eval` without a subcommand): the evaluation of EVALUATION.md — draw failure conditions and start–goal pairs, run
//! every planner on every pair, validate in both duration regimes, classify conditions ID/OOD, and
//! write one JSONL line per trial (docs/results-format.md) plus `<out>.meta.json`.

use super::common::{ModelArgs, git_commit, load_planner, write_meta};
use anyhow::{Context, bail};
use deft_bench::eval::draw::Shard;
use deft_bench::eval::runner::{self, ConditionSource, EvalConfig, Models, Progress};
use deft_bench::eval::train_xi::TrainXiRef;
use deft_bench::eval::trial::{self, EvalPlanner, FIXED_S, SCALED_S, Trial};
use deft_bench::eval::{describe_distribution, ood, presets};
use deft_bench::sampling::{FailureDistribution, PairConfig};
use indicatif::{ProgressBar, ProgressStyle};
use std::io::Write;
use std::path::PathBuf;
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
    #[command(flatten)]
    pub engine: ModelArgs,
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
    /// `deft eval pairs --list-presets`).
    #[arg(long)]
    pub preset: Option<String>,
    /// List the presets and exit.
    #[arg(long)]
    pub list_presets: bool,
    /// Worker threads of the classical planners and the post-processing (default: all cores).
    #[arg(long, env = "DEFT_THREADS")]
    pub threads: Option<usize>,
    /// Conditions per chunk (drawn, planned and written together).
    #[arg(long, default_value_t = 16)]
    pub chunk: usize,
    /// Write planning_time_s = 0, so that two runs with the same options are byte-identical.
    #[arg(long)]
    pub zero_times: bool,
    /// Bound the real arm's surface distances on every valid answer (checked link pairs and
    /// the floor, at the validator's configurations) with the committed surface points (or this file);
    /// the smallest bounds go into the meta file's `surface_audit` and the printed summary.
    #[arg(long, num_args = 0..=1, default_missing_value = deft_core::robot::PANDA_SURFACE_POINTS_FILE)]
    pub surface_audit: Option<PathBuf>,
    /// No progress bar.
    #[arg(long)]
    pub quiet: bool,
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
    let out = args.out.clone().unwrap_or_else(|| default_out(&args));
    let robot = Arc::new(crate::load_robot(None)?);
    let (pairs, best_of) = sizes(&args)?;
    let distribution = FailureDistribution::default();
    let source = condition_source(&args, &robot, distribution)?;
    let (planners, models) = load_models(&args, &robot)?;
    let train = train_source(&args)?;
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
        max_in_flight: args.engine.in_flight.max(1),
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
    let bar = progress_bar(args.quiet)?;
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

    let run = Run {
        args: &args,
        config: &config,
        models: &models,
        planners: &planners,
        train: &train,
        distribution: &distribution,
        thresholds: classifier.thresholds(),
        threads: pool.current_num_threads(),
    };
    let mp = write_meta(&out, &meta(&run, &summary))?;
    let range = config.condition_range();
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

/// Pairs per condition and samples of the best-of planners, their defaults (`--quick`'s or not)
/// applied and their ranges checked.
fn sizes(args: &Args) -> anyhow::Result<(usize, usize)> {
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
    Ok((pairs, best_of))
}

/// The presets named by `--preset` (each checked against the robot's limits), or the drawn conditions.
fn condition_source(
    args: &Args,
    robot: &deft_core::Robot,
    distribution: FailureDistribution,
) -> anyhow::Result<ConditionSource> {
    Ok(match &args.preset {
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
    })
}

/// The planners to run and the models they need: named planners must have their model; by default the
/// planners whose model is missing are dropped with a note.
fn load_models(
    args: &Args,
    robot: &Arc<deft_core::Robot>,
) -> anyhow::Result<(Vec<EvalPlanner>, Models)> {
    let model = &args.engine.model;
    let explicit = args.planners.is_some();
    let mut planners = match &args.planners {
        Some(s) => trial::parse_planners(s).map_err(|e| anyhow::anyhow!("planners: {e}"))?,
        None => EvalPlanner::PAIRS.to_vec(),
    };
    let wants_deft = planners
        .iter()
        .any(|p| p.is_deft() && *p != EvalPlanner::DeftNocond);
    let wants_nocond = planners.contains(&EvalPlanner::DeftNocond);
    let mut models = Models::default();
    if wants_deft {
        if model.exists() {
            let (p, _) = load_planner(robot, model, &args.engine)
                .with_context(|| format!("model {}", model.display()))?;
            models.deft = Some(p);
        } else if explicit {
            bail!(
                "model: {} not found (planners deft, deft_best_of_n, deft_refine, deft_service, deft_cascade need it)",
                model.display()
            );
        } else {
            eprintln!(
                "note: no model at {}; running the classical planners only",
                model.display()
            );
            planners.retain(|p| !p.is_deft() || *p == EvalPlanner::DeftNocond);
        }
    }
    if wants_nocond {
        if args.nocond_model.exists() {
            let (p, _) = load_planner(robot, &args.nocond_model, &args.engine)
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
    Ok((planners, models))
}

/// ID/OOD against the training ξ: a dataset folder, or by default the file the model card ships.
fn train_source(args: &Args) -> anyhow::Result<TrainSource> {
    let model = &args.engine.model;
    Ok(match &args.train_data {
        Some(d) => TrainSource::Dir(d.clone()),
        None => {
            if !model.exists() {
                bail!(
                    "train-data: ID/OOD (EVALUATION.md §5) needs the training ξ: the model card {} is                      not there to name them; pass --train-data DIR (a deft gen-data folder)",
                    model.display()
                );
            }
            match TrainXiRef::from_card_file(model)
                .map_err(|e| anyhow::anyhow!("train-data: {e}"))?
            {
                Some(r) => TrainSource::Shipped(r),
                None => bail!(
                    "train-data: the model card {} ships no training ξ (provenance.dataset.train_xi); \
                     pass --train-data DIR (a deft gen-data folder)",
                    model.display()
                ),
            }
        }
    })
}

/// The trials bar on stderr (hidden with `--quiet`).
fn progress_bar(quiet: bool) -> anyhow::Result<ProgressBar> {
    Ok(if quiet {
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
    })
}

/// What the meta file says about a finished run besides its summary.
struct Run<'a> {
    args: &'a Args,
    config: &'a EvalConfig,
    models: &'a Models,
    planners: &'a [EvalPlanner],
    train: &'a TrainSource,
    distribution: &'a FailureDistribution,
    thresholds: deft_bench::eval::Thresholds,
    threads: usize,
}

/// The run's `<out>.meta.json` (schema `deft-eval/1`).
fn meta(run: &Run<'_>, summary: &runner::Summary) -> serde_json::Value {
    let (args, config, train) = (run.args, run.config, run.train);
    let (model_name, presets_run) = match &config.source {
        ConditionSource::Presets(p) => (
            args.engine.model.display().to_string(),
            Some(p.iter().map(|p| p.name).collect::<Vec<_>>()),
        ),
        ConditionSource::Drawn { .. } => (args.engine.model.display().to_string(), None),
    };
    let range = config.condition_range();
    serde_json::json!({
        "schema": "deft-eval/1",
        "conditions": config.total_conditions(),
        "pairs": config.pairs,
        "seed": args.seed,
        "model": if run.models.deft.is_some() { model_name } else { "none".to_string() },
        "nocond_model": run.models.nocond.as_ref().map(|_| args.nocond_model.display().to_string()),
        "planners": run.planners.iter().map(|p| p.name()).collect::<Vec<_>>(),
        "thresholds": run.thresholds,
        "infeasible_constrained_conditions": summary.infeasible_constrained.len(),
        "magnitudes": describe_distribution(run.distribution),
        "git_commit": git_commit(),
        "shard": { "index": config.shard.index, "count": config.shard.count,
                   "conditions": [range.start, range.end] },
        "presets": presets_run,
        "quick": args.quick,
        "best_of": config.best_of,
        "steps": args.engine.steps,
        "scheduler": args.engine.scheduler.map(|s| s.name()),
        "train_data": train.describe(),
        "train_xi_sha256": match train {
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
        "failure_distribution": run.distribution,
        "pair_config": config.pair_config,
        "summary": {
            "trials": summary.trials,
            "trials_by_planner": summary.trials_by_planner,
            "pairs_drawn": summary.pairs_drawn,
            "constrained_pairs": summary.constrained_pairs,
            "certified_pairs": summary.certified_pairs,
            "ood_conditions": summary.ood_conditions,
            "wall_time_s": summary.wall_time_s,
            "threads": run.threads,
            "intra_threads": args.engine.intra_threads,
        },
        "surface_audit": summary.surface,
    })
}
