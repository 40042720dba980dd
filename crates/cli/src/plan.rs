//! `deft plan`: one planning request from the command line (problem JSON and/or flags), the answer,
//! its validation report and timings as JSON. Exit status 0 found, 1 no valid trajectory, 2 bad input.

use super::validate::{ProblemArgs, parse_list, problem_goal_optional};
use deft_classical::PoseGoal;
use deft_core::pose::{Pose, PoseJson};
use deft_core::robot::Obstacles;
use deft_core::validate::Tolerances;
use deft_core::{Problem, Robot};
use deft_diffusion::{Engine, EngineConfig, ModelCard, OrtDenoiser, OrtOptions, Sampler};
use deft_planning::{Goal, GoalProblem, PlanOutcome, ResolvedGoal, sequence::resolve_blocking};
use deft_planning::{PlanError, PlanOptions, Planner, PlannerKind, Strategy};
use std::path::PathBuf;
use std::process::ExitCode;
use std::sync::Arc;

#[derive(clap::Args)]
pub struct Args {
    #[command(flatten)]
    pub problem: ProblemArgs,
    /// The goal as a TCP pose instead of --goal: `x,y,z,qx,qy,qz,qw` (m, unit quaternion, base
    /// frame), or JSON: a pose `{"position":[..],"orientation":[..]}` or a pose goal `{"pose":{..},
    /// "position_tolerance":..,"orientation_tolerance":..,"free_yaw":..}`. Solved by IK under the
    /// failure; the answer's `goal` is the configuration chosen.
    #[arg(long, allow_hyphen_values = true, conflicts_with = "goal")]
    pub goal_pose: Option<String>,
    /// With --goal-pose: rotation about the TCP z-axis is free.
    #[arg(long, requires = "goal_pose")]
    pub free_yaw: bool,
    /// Model card of the DEFT denoiser (the ONNX file beside it). Without it (or with `--planner
    /// rrt_connect|cartesian`) only the classical planners run.
    #[arg(long, env = "DEFT_MODEL", default_value = "models/deft-panda.json")]
    pub model: PathBuf,
    /// auto (by --strategy; without a model the classical planner), deft, rrt_connect, cartesian.
    #[arg(long, default_value = "auto")]
    pub planner: PlannerKind,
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
    /// Also write a self-contained 3D view of the answer (arm, scene, TCP path, the report's
    /// failed checks) here: one HTML file that opens offline.
    #[arg(long)]
    pub view: Option<PathBuf>,
    /// Print on one line.
    #[arg(long)]
    pub compact: bool,
    /// Resample the answer every this many seconds (0.001: libfranka's 1 kHz stream;
    /// 0.004: a 250 Hz ros2_control loop), in [0.0005, 1]; the answer may have at most 10000 points.
    #[arg(long)]
    pub sample_period: Option<f64>,
}

fn ms(d: std::time::Duration) -> f64 {
    d.as_secs_f64() * 1e3
}

pub fn run(args: Args) -> anyhow::Result<ExitCode> {
    let robot = Arc::new(super::validate::robot_from(&args.problem)?);
    let problem = problem_goal_optional(&args.problem, &robot, args.goal_pose.is_some())?;
    let obstacles = super::scene::obstacles_from(args.problem.scene.as_deref())?;
    let goal = match &args.goal_pose {
        None => Goal::Joints(problem.goal),
        Some(s) => Goal::Pose(goal_pose(s, args.free_yaw)?),
    };
    check_samples(args.samples)?;
    let planner = Planner::new(robot.clone(), load_engine(&args, &robot)?);
    let opts = plan_options(&args, &problem);
    let rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(1)
        .enable_all()
        .build()?;
    let goal_view = goal_view(&goal);
    let gp = GoalProblem {
        goal,
        ..GoalProblem::from(problem)
    };
    let mut resolved =
        resolve_blocking(&planner, &obstacles, &gp, &Tolerances::default(), |_| true)
            .map_err(|e| anyhow::anyhow!("{e}"))?;
    resolved.problem.scaling = problem.scaling;
    check_sample_period(args.sample_period)?;
    let mut outcome = match rt.block_on(planner.plan_in(resolved.problem, opts, obstacles.clone()))
    {
        Ok(o) => o,
        Err(PlanError::Invalid { field, reason }) => anyhow::bail!("{field}: {reason}"),
        Err(e) => return Err(e.into()),
    };
    if let Some(p) = args.sample_period {
        resample_answer(&planner, &obstacles, &resolved.problem, p, &mut outcome)?;
    }
    write_files(
        &args,
        &robot,
        &outcome,
        &resolved.problem,
        &obstacles,
        goal_view,
    )?;
    let json = answer_json(&outcome, &resolved);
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

/// `--samples` is in 1..=the engine's per-request maximum.
fn check_samples(samples: usize) -> anyhow::Result<()> {
    if samples == 0 || samples > deft_diffusion::engine::MAX_SAMPLES_PER_REQUEST {
        anyhow::bail!(
            "samples: {} is not in 1..={}",
            samples,
            deft_diffusion::engine::MAX_SAMPLES_PER_REQUEST
        );
    }
    Ok(())
}

/// The DEFT engine when the planner may use it and the model card exists; `None` (classical
/// planners only) otherwise, an error when `--planner deft` asks for a missing model.
fn load_engine(args: &Args, robot: &Robot) -> anyhow::Result<Option<Engine>> {
    let wants_model = matches!(args.planner, PlannerKind::Auto | PlannerKind::Deft);
    if wants_model && args.model.exists() {
        let card = ModelCard::load(&args.model, robot)?;
        let denoiser = OrtDenoiser::load(
            &card,
            &OrtOptions {
                intra_threads: args.intra_threads,
                cuda: false,
            },
        )?;
        let sampler = Sampler::from_card(&card, args.steps, None)
            .map_err(|e| anyhow::anyhow!("steps: {e}"))?;
        return Ok(Some(Engine::start(
            Box::new(denoiser),
            sampler,
            EngineConfig::default(),
        )?));
    }
    if args.planner == PlannerKind::Deft {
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
    Ok(None)
}

/// The request's options from the flags.
fn plan_options(args: &Args, problem: &Problem) -> PlanOptions {
    PlanOptions {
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
        // The problem file's `scaling`, or the --max-*-scaling-factor flags.
        scaling: Some(problem.scaling),
    }
}

/// The pose goal as the 3D view draws it (`None` for a joint goal).
fn goal_view(goal: &Goal) -> Option<deft_view::GoalPoseView> {
    match goal {
        Goal::Pose(g) => Some(deft_view::GoalPoseView {
            pose: deft_view::pose7(&g.pose.transform()),
            position_tolerance: g.position_tolerance,
            orientation_tolerance: g.orientation_tolerance,
        }),
        Goal::Joints(_) => None,
    }
}

/// `--sample-period` is a period the service accepts.
fn check_sample_period(period: Option<f64>) -> anyhow::Result<()> {
    if let Some(p) = period {
        let mut v = Vec::new();
        deft_service::convert_scaling::sample_period(Some(p), &mut v);
        if let Some(bad) = v.into_iter().next() {
            anyhow::bail!("--sample-period: {}", bad.reason);
        }
    }
    Ok(())
}

/// The answer resampled every `period` seconds, validated again (its report and `found` replaced).
fn resample_answer(
    planner: &Planner,
    obstacles: &Obstacles,
    problem: &Problem,
    period: f64,
    outcome: &mut PlanOutcome,
) -> anyhow::Result<()> {
    let Some(t) = outcome.trajectory.as_ref() else {
        return Ok(());
    };
    if let Err(bad) =
        deft_service::convert_scaling::answer_fits("sample_period", period, t.duration())
    {
        anyhow::bail!("--sample-period: {}", bad.reason);
    }
    let r = deft_core::trajectory::interp::resample(t, period)?;
    let report = planner
        .validator_in(None, obstacles)
        .map_err(|e| anyhow::anyhow!("{e}"))?
        .validate(problem, &r);
    outcome.found = report.valid;
    outcome.trajectory = Some(r);
    outcome.report = Some(report);
    Ok(())
}

/// `--out` (the trajectory file) and `--view` (the 3D view of the answer).
fn write_files(
    args: &Args,
    robot: &Robot,
    outcome: &PlanOutcome,
    problem: &Problem,
    obstacles: &Obstacles,
    goal_view: Option<deft_view::GoalPoseView>,
) -> anyhow::Result<()> {
    if let (Some(path), Some(t)) = (&args.out, &outcome.trajectory) {
        std::fs::write(path, serde_json::to_string_pretty(t)?)?;
    }
    if let (Some(path), Some(t)) = (&args.view, &outcome.trajectory) {
        let title = format!("deft plan · {}", outcome.planner.as_str());
        super::validate::write_view(
            path,
            robot,
            t,
            problem,
            obstacles,
            outcome.report.as_ref(),
            goal_view,
            title,
        )?;
    } else if args.view.is_some() {
        eprintln!(
            "view: no trajectory to draw ({})",
            outcome.message.as_deref().unwrap_or("no answer")
        );
    }
    Ok(())
}

/// The answer as printed: the outcome, the goal reached, its IK solution, timings and report.
fn answer_json(outcome: &PlanOutcome, resolved: &ResolvedGoal) -> serde_json::Value {
    let t = outcome.timings;
    serde_json::json!({
        "found": outcome.found,
        "planner": outcome.planner,
        "strategy": outcome.strategy,
        "attempts": outcome.attempts.iter().map(|a| serde_json::json!({
            "planner": a.planner, "valid": a.valid, "reason": a.reason, "duration": a.duration,
            "planning_ms": ms(a.planning_time), "samples": a.samples,
        })).collect::<Vec<_>>(),
        "goal": resolved.problem.goal,
        "pose_goal_solution": resolved.pose_solution.map(|s| serde_json::json!({
            "position_error": s.position_error, "orientation_error": s.orientation_error,
            "velocity_limited_time": s.time, "solutions": s.solutions, "seeds": s.seeds,
        })),
        "samples_tried": outcome.samples_tried,
        "valid_samples": outcome.valid_samples,
        "seed": outcome.seed,
        "message": outcome.message,
        "timings_ms": { "queue": ms(t.queue), "inference": ms(t.inference), "postprocess": ms(t.postprocess), "fallback": ms(t.fallback), "total": ms(t.total) },
        "report": outcome.report,
        "trajectory": outcome.trajectory,
    })
}

/// The pose goal JSON of `--goal-pose` (the proto's shape; tolerances 0 or absent: the defaults).
#[derive(serde::Deserialize)]
#[serde(deny_unknown_fields)]
struct PoseGoalJson {
    pose: PoseJson,
    #[serde(default)]
    position_tolerance: f64,
    #[serde(default)]
    orientation_tolerance: f64,
    #[serde(default)]
    free_yaw: bool,
}

/// `--goal-pose`: seven numbers, a pose JSON or a pose goal JSON.
fn goal_pose(s: &str, free_yaw: bool) -> anyhow::Result<PoseGoal> {
    let named = |e: deft_core::pose::PoseError| anyhow::anyhow!("goal-pose.{}: {e}", e.field());
    let (pose, pt, ot, fy) = if s.trim_start().starts_with('{') {
        let v: serde_json::Value =
            serde_json::from_str(s).map_err(|e| anyhow::anyhow!("goal-pose: invalid JSON: {e}"))?;
        if v.get("pose").is_some() {
            let g: PoseGoalJson = serde_json::from_value(v)
                .map_err(|e| anyhow::anyhow!("goal-pose: not a pose goal: {e}"))?;
            let p = Pose::try_from(&g.pose).map_err(named)?;
            (p, g.position_tolerance, g.orientation_tolerance, g.free_yaw)
        } else {
            let j: PoseJson = serde_json::from_value(v)
                .map_err(|e| anyhow::anyhow!("goal-pose: not a pose: {e}"))?;
            (Pose::try_from(&j).map_err(named)?, 0.0, 0.0, false)
        }
    } else {
        let v = parse_list("goal-pose", s)?;
        if v.len() != 7 {
            anyhow::bail!(
                "goal-pose: {} values, expected 7 (x, y, z in m, then the unit quaternion qx, qy, qz, qw)",
                v.len()
            );
        }
        (
            Pose::from_slices(&v[..3], &v[3..]).map_err(named)?,
            0.0,
            0.0,
            false,
        )
    };
    PoseGoal::new(pose, pt, ot, fy || free_yaw)
        .map_err(|e| anyhow::anyhow!("goal-pose.{}: {e}", e.field()))
}
