//! `deft validate`: a trajectory file and a problem (file and/or flags) in, the validator's report out
//! as JSON. Exit status 0 valid, 1 invalid, 2 bad input (the message names the field).
//!
//! Problem JSON (every field optional in the file; flags override it):
//!
//! ```json
//! { "start": [7 numbers], "goal": [7 numbers],
//!   "xi": [28 numbers: q_min, q_max, qd_min, qd_max per joint]   -- or --
//!   "failures": [ {"type": "locked", "joint": 3, "angle": -2.0},
//!                 {"type": "position_range", "joint": 0, "min": -1.0, "max": 0.5},
//!                 {"type": "velocity_range", "joint": 4, "min": 0.0, "max": 1.0},
//!                 {"type": "velocity_scale", "joint": 6, "factor": 0.25} ],
//!   "task": "unconstrained" | "constrained",
//!   "max_duration": 5.0 }
//! ```
//!
//! `start` and `goal` are required (from the file or `--start`/`--goal`); without `xi` or `failures`
//! the robot is healthy; `task` defaults to unconstrained, `max_duration` to 5.0 s (EVALUATION.md's
//! fixed regime).

use anyhow::{Context, bail};
use deft_core::embodiment::{Embodiment, JointFailure};
use deft_core::trajectory::Trajectory;
use deft_core::validate::{Tolerances, Validator};
use deft_core::{Problem, Task};
use serde::Deserialize;
use std::path::{Path, PathBuf};
use std::process::ExitCode;

/// Exit status of an invalid trajectory.
pub const EXIT_INVALID: u8 = 1;

/// Default max_duration when neither the file nor the flags give one (EVALUATION.md's fixed regime).
pub const DEFAULT_MAX_DURATION: f64 = 5.0;

#[derive(clap::Args)]
pub struct Args {
    /// Trajectory JSON (ROS JointTrajectory-shaped: {"points": [{"positions", "velocities"?,
    /// "accelerations"?, "time_from_start"}]}).
    #[arg(long)]
    pub trajectory: PathBuf,
    #[command(flatten)]
    pub problem: ProblemArgs,
    /// Tolerances JSON (any subset of the fields; the others keep EVALUATION.md's defaults).
    #[arg(long)]
    pub tolerances: Option<PathBuf>,
    /// Print the report on one line.
    #[arg(long)]
    pub compact: bool,
    /// Also write a self-contained 3D view of the trajectory, the scene and the report's
    /// failed checks here (one HTML file, opens offline).
    #[arg(long)]
    pub view: Option<PathBuf>,
}

/// The problem, from a file and/or flags (shared by `deft validate` and `deft plan`).
#[derive(clap::Args)]
pub struct ProblemArgs {
    /// Problem JSON: start, goal, xi or failures, task, max_duration (see README).
    #[arg(long)]
    pub problem: Option<PathBuf>,
    /// Start configuration, 7 values (overrides the problem file).
    #[arg(long, allow_hyphen_values = true)]
    pub start: Option<String>,
    /// Goal configuration, 7 values (overrides the problem file).
    #[arg(long, allow_hyphen_values = true)]
    pub goal: Option<String>,
    /// Raw failure ξ, 28 values: q_min, q_max, qd_min, qd_max per joint (overrides the problem file).
    #[arg(long, allow_hyphen_values = true, conflicts_with = "failures")]
    pub xi: Option<String>,
    /// Per-joint failures as a JSON list (overrides the problem file), e.g.
    /// '[{"type":"locked","joint":3,"angle":-2.0}]'.
    #[arg(long)]
    pub failures: Option<String>,
    /// Task constraint: unconstrained or constrained (overrides the problem file).
    #[arg(long)]
    pub task: Option<Task>,
    /// Maximum duration in seconds (overrides the problem file).
    #[arg(long, allow_hyphen_values = true)]
    pub max_duration: Option<f64>,
    /// Robot URDF (default: the embedded models/panda.urdf); its extras are read from <name>.robot.json.
    #[arg(long)]
    pub urdf: Option<PathBuf>,
    /// Metres added to the covering sphere model in the environment checks (floor and scene), in
    /// [0, 0.1].
    #[arg(long, default_value_t = 0.0, allow_hyphen_values = true)]
    pub robot_padding: f64,
    /// Collision scene JSON (the proto's Scene shape: {"objects": [{"id", "pose", "box"|"sphere"|
    /// "cylinder"}], "padding"}); checked against as well as the floor and the arm itself.
    #[arg(long)]
    pub scene: Option<PathBuf>,
    /// The fraction of ξ's velocity ranges the motion may use, in (0, 1] (MoveIt's
    /// max_velocity_scaling_factor; overrides the problem file's `scaling.velocity`).
    #[arg(long, allow_hyphen_values = true)]
    pub max_velocity_scaling_factor: Option<f64>,
    /// The fraction of the nominal acceleration limits, in (0, 1].
    #[arg(long, allow_hyphen_values = true)]
    pub max_acceleration_scaling_factor: Option<f64>,
    /// The fraction of the nominal jerk limits, in (0, 1].
    #[arg(long, allow_hyphen_values = true)]
    pub max_jerk_scaling_factor: Option<f64>,
}

/// The robot of `--urdf` with `--robot-padding`.
pub fn robot_from(args: &ProblemArgs) -> anyhow::Result<deft_core::Robot> {
    super::load_robot(args.urdf.as_deref())?
        .with_robot_padding(args.robot_padding)
        .map_err(|e| anyhow::anyhow!("--robot-padding: {e}"))
}

/// The problem file.
#[derive(Debug, Default, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ProblemFile {
    pub start: Option<Vec<f64>>,
    pub goal: Option<Vec<f64>>,
    pub xi: Option<Vec<f64>>,
    pub failures: Option<Vec<JointFailure>>,
    pub task: Option<Task>,
    pub max_duration: Option<f64>,
    /// `{"velocity", "acceleration", "jerk"}` factors in (0, 1] (missing: 1.0).
    pub scaling: Option<deft_core::problem::Scaling>,
}

fn read(path: &Path, what: &str) -> anyhow::Result<String> {
    std::fs::read_to_string(path).with_context(|| format!("{what}: cannot read {}", path.display()))
}

/// Parse a comma/space separated list of numbers (any length).
pub fn parse_list(field: &str, s: &str) -> anyhow::Result<Vec<f64>> {
    s.split(|c: char| c == ',' || c.is_whitespace())
        .filter(|t| !t.is_empty())
        .map(|t| {
            t.parse::<f64>()
                .map_err(|e| anyhow::anyhow!("{field}: `{t}` is not a number: {e}"))
        })
        .collect()
}

/// Joints from a list, naming the field on a wrong length or a value that is not finite.
fn joints(field: &str, v: &[f64]) -> anyhow::Result<deft_core::Joints> {
    let q: deft_core::Joints = v.try_into().map_err(|_| {
        anyhow::anyhow!(
            "{field}: {} values, expected {} (one per joint)",
            v.len(),
            deft_core::DOF
        )
    })?;
    if let Some((j, x)) = q.iter().enumerate().find(|(_, x)| !x.is_finite()) {
        bail!("{field}[{j}] is {x}, not a finite number");
    }
    Ok(q)
}

/// Build the checked problem from the file and the flags.
pub fn problem_from(args: &ProblemArgs, robot: &deft_core::Robot) -> anyhow::Result<Problem> {
    problem_goal_optional(args, robot, false)
}

/// [`problem_from`], with a missing goal taken as the start when `goal_optional` (`deft plan
/// --goal-pose` gives the goal as a pose).
pub fn problem_goal_optional(
    args: &ProblemArgs,
    robot: &deft_core::Robot,
    goal_optional: bool,
) -> anyhow::Result<Problem> {
    let mut file = match &args.problem {
        Some(p) => {
            let text = read(p, "--problem")?;
            serde_json::from_str::<ProblemFile>(&text)
                .with_context(|| format!("problem {}: invalid problem JSON", p.display()))?
        }
        None => ProblemFile::default(),
    };
    if let Some(s) = &args.start {
        file.start = Some(parse_list("start", s)?);
    }
    if let Some(s) = &args.goal {
        file.goal = Some(parse_list("goal", s)?);
    }
    if let Some(s) = &args.xi {
        file.xi = Some(parse_list("xi", s)?);
        file.failures = None;
    }
    if let Some(s) = &args.failures {
        file.failures =
            Some(serde_json::from_str(s).context("failures: not a JSON list of joint failures")?);
        file.xi = None;
    }
    if let Some(t) = args.task {
        file.task = Some(t);
    }
    if let Some(d) = args.max_duration {
        file.max_duration = Some(d);
    }
    let start = joints(
        "start",
        file.start
            .as_deref()
            .context("start: missing (give it in --problem or with --start)")?,
    )?;
    let goal = match file.goal.as_deref() {
        None if goal_optional => start,
        g => joints(
            "goal",
            g.context("goal: missing (give it in --problem or with --goal)")?,
        )?,
    };
    let embodiment = match (&file.xi, &file.failures) {
        (Some(_), Some(_)) => bail!("xi and failures: give one of them, not both"),
        (Some(xi), None) => Embodiment::from_xi(xi, &robot.limits)
            .map_err(|e| anyhow::anyhow!("xi: {}", named(&e.field(), e.to_string())))?,
        (None, Some(f)) => Embodiment::from_failures(f, &robot.limits)
            .map_err(|e| anyhow::anyhow!("failures: {}", named(&e.field(), e.to_string())))?,
        (None, None) => Embodiment::nominal(&robot.limits),
    };
    let task = file.task.unwrap_or(Task::Unconstrained);
    let max_duration = file.max_duration.unwrap_or(DEFAULT_MAX_DURATION);
    let problem = Problem::new(start, goal, embodiment, task, max_duration)
        .map_err(|e| anyhow::anyhow!(named(&e.field(), e.to_string())))?;
    let mut scaling = file.scaling.unwrap_or_default();
    scaling.velocity = args.max_velocity_scaling_factor.unwrap_or(scaling.velocity);
    scaling.acceleration = args
        .max_acceleration_scaling_factor
        .unwrap_or(scaling.acceleration);
    scaling.jerk = args.max_jerk_scaling_factor.unwrap_or(scaling.jerk);
    problem
        .with_scaling(scaling)
        .map_err(|e| anyhow::anyhow!("--{}: {e}", e.field.replace('_', "-")))
}

/// `field: message`, unless the message already starts with the field.
fn named(field: &str, message: String) -> String {
    if message.starts_with(field) {
        message
    } else {
        format!("{field}: {message}")
    }
}

/// Read the trajectory file, naming the offending field.
pub fn trajectory_from(path: &Path) -> anyhow::Result<Trajectory> {
    let text = read(path, "--trajectory")?;
    Trajectory::from_json(&text).map_err(|e| anyhow::anyhow!("trajectory {}: {e}", path.display()))
}

/// Read the tolerances file (defaults for missing fields), checked.
pub fn tolerances_from(path: Option<&Path>) -> anyhow::Result<Tolerances> {
    let tol = match path {
        None => Tolerances::default(),
        Some(p) => {
            let text = read(p, "--tolerances")?;
            serde_json::from_str(&text)
                .with_context(|| format!("tolerances {}: invalid tolerances JSON", p.display()))?
        }
    };
    tol.check()
        .map_err(|e| anyhow::anyhow!("tolerances: {e}"))?;
    Ok(tol)
}

pub fn run(args: Args) -> anyhow::Result<ExitCode> {
    let robot = robot_from(&args.problem)?;
    let problem = problem_from(&args.problem, &robot)?;
    let traj = trajectory_from(&args.trajectory)?;
    let tol = tolerances_from(args.tolerances.as_deref())?;
    let obstacles = super::scene::obstacles_from(args.problem.scene.as_deref())?;
    let world = deft_core::robot::CollisionWorld::with_obstacles(&robot, &obstacles);
    let validator = Validator::with_world(world, tol)?;
    let report = validator.validate(&problem, &traj);
    if let Some(path) = &args.view {
        let title = format!("deft validate {}", args.trajectory.display());
        write_view(
            path,
            &robot,
            &traj,
            &problem,
            &obstacles,
            Some(&report),
            None,
            title,
        )?;
    }
    let json = if args.compact {
        serde_json::to_string(&report)?
    } else {
        serde_json::to_string_pretty(&report)?
    };
    println!("{json}");
    Ok(if report.valid {
        ExitCode::SUCCESS
    } else {
        eprintln!("{}", report.summary());
        ExitCode::from(EXIT_INVALID)
    })
}

/// `--view PATH` of `deft validate` and `deft plan`: the page written, its size on stderr.
#[allow(clippy::too_many_arguments)]
pub fn write_view(
    path: &Path,
    robot: &deft_core::Robot,
    trajectory: &Trajectory,
    problem: &Problem,
    obstacles: &deft_core::robot::Obstacles,
    report: Option<&deft_core::validate::Report>,
    goal_pose: Option<deft_view::GoalPoseView>,
    title: String,
) -> anyhow::Result<()> {
    let input = deft_view::ViewInput {
        robot,
        trajectory,
        problem: Some(problem),
        obstacles,
        report,
        goal_pose,
        title,
    };
    let bytes = deft_view::write_view(path, &input).map_err(|e| anyhow::anyhow!("--view: {e}"))?;
    eprintln!("view: {} ({} kB)", path.display(), bytes / 1000);
    Ok(())
}
