//! `deft eval views`: the 3D view of failing trials of a `deft eval pairs` run. A results line keeps
//! seeds, not trajectories: each chosen trial's condition and pair are drawn again from its seeds
//! under the run's meta file, planned again as the runner planned it (same planner options, same
//! seed, the model of the run), judged again, and compared with the line
//! (`deft_bench::eval::replay`). A trial that reproduces (success flags, failed checks, duration
//! equal) is validated at the chosen regime and written as `<out>/<planner>-c<condition>-p<pair>.html`
//! (`deft_view`: the failing checks marked where they happened); one that does not is listed with
//! what differs and gets no view. `<out>/views.json` indexes them for the report
//! (`make report VIEWS=…`). Exit 0 when every chosen trial reproduced, 1 otherwise, 2 on bad input.

use super::common::{ModelArgs, load_planner};
use anyhow::{Context, bail};
use deft_bench::eval::replay::{self, Regime, ReplayOptions, Replayed, RunMeta};
use deft_bench::eval::runner::Models;
use deft_bench::eval::trial::{self, EvalPlanner, Trial};
use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::sync::Arc;
use std::time::Instant;

/// The schema of `views.json`.
pub const VIEWS_SCHEMA: &str = "deft-views/1";

#[derive(clap::Args)]
pub struct Args {
    /// Results file of `deft eval pairs` (JSONL, or gzipped: `.gz`).
    #[arg(long)]
    pub results: PathBuf,
    /// The run's meta file [default: `<results>.meta.json`; for `R.jsonl.gz`, `R.jsonl.meta.json`].
    #[arg(long)]
    pub meta: Option<PathBuf>,
    /// Folder of the views (created): `<planner>-c<condition>-p<pair>.html` and `views.json`.
    #[arg(long)]
    pub out: PathBuf,
    /// Planners whose failing trials are drawn, comma separated.
    #[arg(long, default_value = "deft_service")]
    pub planners: String,
    /// Failing trials per report row: this many per cell (task × failure type × ID/OOD; every row
    /// of the report is a union of cells).
    #[arg(long, default_value_t = 3)]
    pub per_row: usize,
    /// The regime a trial fails at and is validated at for its view: fixed (5 s) or scaled (10 s).
    #[arg(long, default_value = "scaled")]
    pub regime: Regime,
    /// Only these trials of the chosen planners, failing or not: `condition:pair`, comma separated.
    #[arg(long)]
    pub trials: Option<String>,
    /// Model card of DEFT [default: the run's, the meta file's `model`].
    #[arg(long)]
    pub model: Option<PathBuf>,
    /// Model card of the ablation (deft_nocond) [default: the meta file's `nocond_model`].
    #[arg(long)]
    pub nocond_model: Option<PathBuf>,
    /// Largest |replayed − recorded duration| in seconds that still counts as reproduced (flags and
    /// checks must be equal); 0: exactly. Some models' float rounding depends on which samples share
    /// the engine's batch.
    #[arg(long, default_value_t = 0.0)]
    pub duration_tolerance: f64,
    /// Replay and compare only: `views.json` without the pages (to check that a run reproduces).
    #[arg(long)]
    pub check_only: bool,
    /// ONNX Runtime intra-op threads of the denoiser.
    #[arg(long, default_value_t = 1)]
    pub intra_threads: usize,
}

pub fn run(args: Args) -> anyhow::Result<ExitCode> {
    let started = Instant::now();
    if args.per_row == 0 {
        bail!("per-row: must be at least 1");
    }
    let planners =
        trial::parse_planners(&args.planners).map_err(|e| anyhow::anyhow!("planners: {e}"))?;
    let meta_path = args
        .meta
        .clone()
        .unwrap_or_else(|| meta_beside(&args.results));
    let meta_text = std::fs::read_to_string(&meta_path)
        .with_context(|| format!("meta: cannot read {}", meta_path.display()))?;
    let meta = RunMeta::parse(&meta_text).map_err(|e| anyhow::anyhow!("{e}"))?;
    let config = meta.config().map_err(|e| anyhow::anyhow!("{e}"))?;
    let trials = read_trials(&args.results)?;
    let chosen = match &args.trials {
        Some(list) => pick(&trials, &planners, list)?,
        None => replay::select(&trials, &planners, args.regime, args.per_row),
    };
    let robot = Arc::new(crate::load_robot(None)?);
    let models = load_models(&args, &meta, &planners, &robot)?;
    let options = ReplayOptions {
        regime: args.regime,
        duration_tolerance: args.duration_tolerance,
    };
    let replayed = replay::replay(&robot, &config, &models, options, &chosen)
        .map_err(|e| anyhow::anyhow!("{e}"))?;
    std::fs::create_dir_all(&args.out)
        .with_context(|| format!("out: cannot create {}", args.out.display()))?;
    let mut entries = Vec::new();
    let mut bytes_max = 0usize;
    for r in &replayed {
        let (file, bytes) = match (r.reproduced(), &r.trajectory) {
            (true, Some(t)) if !args.check_only => {
                let name = view_name(&r.trial);
                let bytes = write_view(&args.out.join(&name), &robot, r, t, args.regime)?;
                bytes_max = bytes_max.max(bytes);
                (Some(name), Some(bytes))
            }
            _ => (None, None),
        };
        entries.push(entry(r, args.regime, file, bytes));
    }
    let not_reproduced = replayed.iter().filter(|r| !r.reproduced()).count();
    let index = serde_json::json!({
        "schema": VIEWS_SCHEMA,
        "results": args.results,
        "regime": args.regime.name(),
        "seconds": args.regime.seconds(),
        "planners": planners.iter().map(|p| p.name()).collect::<Vec<_>>(),
        "per_row": args.per_row,
        "duration_tolerance_s": args.duration_tolerance,
        "reproduced": replayed.len() - not_reproduced,
        "not_reproduced": not_reproduced,
        "views": entries,
    });
    let index_path = args.out.join("views.json");
    std::fs::write(&index_path, serde_json::to_string_pretty(&index)? + "\n")
        .with_context(|| format!("out: cannot write {}", index_path.display()))?;
    println!(
        "{}",
        serde_json::to_string_pretty(&serde_json::json!({
            "index": index_path,
            "trials": replayed.len(),
            "reproduced": replayed.len() - not_reproduced,
            "not_reproduced": not_reproduced,
            "largest_view_bytes": bytes_max,
            "wall_time_s": started.elapsed().as_secs_f64(),
        }))?
    );
    for r in replayed.iter().filter(|r| !r.reproduced()) {
        eprintln!(
            "not reproduced: {} condition {} pair {}: {}",
            r.trial.planner,
            r.trial.condition,
            r.trial.pair,
            r.mismatches.join("; ")
        );
    }
    Ok(if not_reproduced == 0 {
        ExitCode::SUCCESS
    } else {
        ExitCode::from(1)
    })
}

/// `<results>.meta.json`, or for `R.jsonl.gz` `R.jsonl.meta.json` (where `deft eval` wrote it before
/// the results were compressed).
fn meta_beside(results: &Path) -> PathBuf {
    let base = match results.extension() {
        Some(e) if e == "gz" => results.with_extension(""),
        _ => results.to_path_buf(),
    };
    let mut s = base.into_os_string();
    s.push(".meta.json");
    PathBuf::from(s)
}

/// The results file's lines, each parsed and checked (the loader's rules), refused by line and field.
fn read_trials(path: &Path) -> anyhow::Result<Vec<Trial>> {
    let text = if path.extension().is_some_and(|e| e == "gz") {
        let o = std::process::Command::new("gzip")
            .arg("-dc")
            .arg(path)
            .output()
            .with_context(|| format!("results: cannot run gzip -dc {}", path.display()))?;
        if !o.status.success() {
            bail!(
                "results: {} does not decompress: {}",
                path.display(),
                String::from_utf8_lossy(&o.stderr).trim()
            );
        }
        String::from_utf8(o.stdout).with_context(|| format!("results: {}", path.display()))?
    } else {
        std::fs::read_to_string(path)
            .with_context(|| format!("results: cannot read {}", path.display()))?
    };
    let mut out = Vec::new();
    for (i, line) in text
        .lines()
        .enumerate()
        .filter(|(_, l)| !l.trim().is_empty())
    {
        let t: Trial = serde_json::from_str(line)
            .map_err(|e| anyhow::anyhow!("results line {}: {e}", i + 1))?;
        t.check()
            .map_err(|e| anyhow::anyhow!("results line {}: {e}", i + 1))?;
        out.push(t);
    }
    if out.is_empty() {
        bail!("results: {} holds no trial", path.display());
    }
    Ok(out)
}

/// `--trials c:p,…`: those trials of `planners`, each required to be in the results.
fn pick(trials: &[Trial], planners: &[EvalPlanner], list: &str) -> anyhow::Result<Vec<Trial>> {
    let mut out = Vec::new();
    for item in list.split(',').map(str::trim).filter(|s| !s.is_empty()) {
        let bad = || anyhow::anyhow!("trials: `{item}`: expected condition:pair, e.g. 12:3");
        let (c, p) = item.split_once(':').ok_or_else(bad)?;
        let (c, p): (usize, usize) = (
            c.trim().parse().map_err(|_| bad())?,
            p.trim().parse().map_err(|_| bad())?,
        );
        for &planner in planners {
            let t = trials
                .iter()
                .find(|t| t.condition == c && t.pair == p && t.planner == planner)
                .ok_or_else(|| {
                    anyhow::anyhow!("trials: `{item}`: no trial of {planner} in the results")
                })?;
            out.push(t.clone());
        }
    }
    if out.is_empty() {
        bail!("trials: no trial named");
    }
    Ok(out)
}

/// The models the chosen planners need, the run's unless overridden, with the run's steps and
/// scheduler.
fn load_models(
    args: &Args,
    meta: &RunMeta,
    planners: &[EvalPlanner],
    robot: &Arc<deft_core::Robot>,
) -> anyhow::Result<Models> {
    let scheduler = match &meta.scheduler {
        Some(s) => Some(
            s.parse()
                .map_err(|e| anyhow::anyhow!("meta.scheduler: {e}"))?,
        ),
        None => None,
    };
    let engine = |model: PathBuf| ModelArgs {
        model,
        intra_threads: args.intra_threads.max(1),
        steps: meta.steps,
        scheduler,
        in_flight: 128,
        max_batch: 64,
    };
    let mut models = Models::default();
    let wants = |f: fn(&EvalPlanner) -> bool| planners.iter().any(f);
    if wants(|p| p.is_deft() && *p != EvalPlanner::DeftNocond) {
        let path = match (&args.model, meta.model.as_str()) {
            (Some(p), _) => p.clone(),
            (None, "none") => bail!("model: the run loaded no model; pass --model"),
            (None, m) => PathBuf::from(m),
        };
        let (p, _) = load_planner(robot, &path, &engine(path.clone()))
            .with_context(|| format!("model {}", path.display()))?;
        models.deft = Some(p);
    }
    if wants(|p| *p == EvalPlanner::DeftNocond) {
        let path = match (&args.nocond_model, &meta.nocond_model) {
            (Some(p), _) => p.clone(),
            (None, Some(m)) => PathBuf::from(m),
            (None, None) => {
                bail!("nocond-model: the run loaded no ablation model; pass --nocond-model")
            }
        };
        let (p, _) = load_planner(robot, &path, &engine(path.clone()))
            .with_context(|| format!("nocond-model {}", path.display()))?;
        models.nocond = Some(p);
    }
    Ok(models)
}

/// `<planner>-c<condition>-p<pair>.html`.
pub fn view_name(t: &Trial) -> String {
    format!("{}-c{}-p{}.html", t.planner, t.condition, t.pair)
}

/// One replayed trial's view; its size in bytes.
fn write_view(
    path: &Path,
    robot: &deft_core::Robot,
    r: &Replayed,
    trajectory: &deft_core::trajectory::Trajectory,
    regime: Regime,
) -> anyhow::Result<usize> {
    let t = &r.trial;
    let failed = regime.failed_checks(t);
    let title = format!(
        "{} · condition {} pair {} · {:?} · {} failure{} · at {} s: {}",
        t.planner,
        t.condition,
        t.pair,
        t.task,
        t.failure_type.name(),
        if t.ood { " (OOD)" } else { "" },
        regime.seconds(),
        if failed.is_empty() {
            "valid".to_string()
        } else {
            format!("fails {}", failed.join(", "))
        }
    );
    let obstacles = deft_core::robot::Obstacles::default();
    let input = deft_view::ViewInput {
        robot,
        trajectory,
        problem: Some(&r.problem),
        obstacles: &obstacles,
        report: r.report.as_ref(),
        goal_pose: None,
        title,
    };
    deft_view::write_view(path, &input).map_err(|e| anyhow::anyhow!("view {}: {e}", path.display()))
}

/// The index entry of one replayed trial.
fn entry(
    r: &Replayed,
    regime: Regime,
    file: Option<String>,
    bytes: Option<usize>,
) -> serde_json::Value {
    let t = &r.trial;
    let first = r.report.as_ref().and_then(|rep| rep.failures().next()).map(|c| {
        serde_json::json!({"name": c.name.name(), "worst": c.worst, "limit": c.limit, "unit": c.unit, "at": c.at})
    });
    serde_json::json!({
        "planner": t.planner.name(),
        "condition": t.condition,
        "pair": t.pair,
        "seed": t.seed,
        "task": t.task,
        "failure_type": t.failure_type.name(),
        "k_failed": t.k_failed,
        "ood": t.ood,
        "failed_checks": regime.failed_checks(t),
        "first_failure": first,
        "reproduced": r.reproduced(),
        "mismatches": r.mismatches,
        "duration_diff_s": r.duration_diff_s,
        "file": file,
        "bytes": bytes,
    })
}
