//! The `deft` command line: [`main`] parses the arguments and runs one subcommand (each in its own
//! file).

pub mod bench_engine;
pub mod bench_plan;
pub mod bench_rrt;
pub mod bench_timing;
pub mod client;
pub mod eval;
pub mod fk;
pub mod gen_data;
pub mod healthcheck;
pub mod loadgen;
pub mod plan;
pub mod scene;
pub mod serve;
pub mod validate;

use clap::{Parser, Subcommand};
use std::process::ExitCode;

#[derive(Parser)]
#[command(
    name = "deft",
    version,
    about = "DEFT: failure-aware trajectory planning for the Franka Panda"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
// Parsed once per process: the size of the largest arguments costs nothing.
#[allow(clippy::large_enum_variant)]
enum Command {
    /// Forward kinematics: joint angles in, flange and TCP poses out as JSON.
    Fk(fk::Args),
    /// Plan one problem (DEFT with the shipped model, or a classical planner): trajectory, report and
    /// timings as JSON; exit status 0 found, 1 no valid trajectory, 2 bad input.
    Plan(plan::Args),
    /// Generate a training dataset (safetensors shards + manifest.json) with the classical planners.
    GenData(gen_data::Args),
    /// Measure the denoiser ceiling and the engine's batching efficiency and overhead.
    BenchEngine(bench_engine::Args),
    /// Benchmark Plan per strategy on the evaluation's draws, in process and over gRPC: success at
    /// 5 s, execution duration, latency percentiles, Plans/s (JSON).
    BenchPlan(bench_plan::Args),
    /// Benchmark the timing: jerk-limited time-optimal vs the old slack and the
    /// time-optimal references, the controller's 1 kHz accelerations and jerks (JSON).
    BenchTiming(bench_timing::Args),
    /// Benchmark RRT-Connect per problem (each timed alone) on the vectorized and the scalar collision
    /// checks, on a problem-set file or drawn problems; can write the set for VAMP (JSON).
    BenchRrt(bench_rrt::Args),
    /// Run the gRPC planning service (deft.v1.Planner, health, reflection, Prometheus metrics).
    Serve(serve::Args),
    /// Ask a server's health service; exit 0 only when SERVING (for container health checks).
    Healthcheck(healthcheck::Args),
    /// Load-test Plan or Validate; prints a summary and writes ghz-format JSON.
    Loadgen(loadgen::Args),
    /// Evaluate the planners (EVALUATION.md): `pairs` (the default: drawn or preset failure conditions,
    /// start–goal pairs of both tasks, every planner validated at 5 s and 10 s, ID/OOD), `scenes` (the
    /// scene benchmark) or `tasks` (the Table II tasks as sequences); one JSONL line per trial.
    Eval(eval::Args),
    /// Validate a trajectory against a problem (EVALUATION.md §2): the report as JSON on stdout; exit
    /// status 0 valid, 1 invalid, 2 bad input.
    Validate(validate::Args),
}

/// Parse the command line and run the subcommand: the `deft` binary's whole `main`.
pub fn main() -> ExitCode {
    let cli = Cli::parse_from(eval::legacy_argv(std::env::args_os().collect()));
    let result = match cli.command {
        Command::Fk(args) => fk::run(args),
        Command::Plan(args) => plan::run(args),
        Command::GenData(args) => gen_data::run(args),
        Command::BenchEngine(args) => bench_engine::run(args),
        Command::BenchPlan(args) => bench_plan::run(args),
        Command::BenchTiming(args) => bench_timing::run(args),
        Command::BenchRrt(args) => bench_rrt::run(args),
        Command::Serve(args) => serve::run(args),
        Command::Healthcheck(args) => healthcheck::run(args),
        Command::Loadgen(args) => loadgen::run(args),
        Command::Validate(args) => validate::run(args),
        Command::Eval(args) => eval::run(args),
    };
    match result {
        Ok(code) => code,
        Err(e) => {
            // Each text once: most errors already include their source's message.
            let e: &(dyn std::error::Error + 'static) = e.as_ref();
            eprintln!("error: {}", deft_service::error::error_line(e));
            ExitCode::from(EXIT_BAD_INPUT)
        }
    }
}

/// Exit status for bad input (a message on stderr names the field and the reason).
pub const EXIT_BAD_INPUT: u8 = 2;

/// Parse a comma- or space-separated list of 7 joint values.
pub fn parse_joints(field: &str, s: &str) -> anyhow::Result<deft_core::Joints> {
    let v: Vec<f64> = s
        .split(|c: char| c == ',' || c.is_whitespace())
        .filter(|t| !t.is_empty())
        .map(|t| {
            t.parse::<f64>()
                .map_err(|e| anyhow::anyhow!("{field}: `{t}` is not a number: {e}"))
        })
        .collect::<Result<_, _>>()?;
    let q: deft_core::Joints = v
        .as_slice()
        .try_into()
        .map_err(|_| anyhow::anyhow!("{field}: {} values, expected {}", v.len(), deft_core::DOF))?;
    if let Some((j, x)) = q.iter().enumerate().find(|(_, x)| !x.is_finite()) {
        anyhow::bail!("{field}[{j}] is {x}, not a finite number");
    }
    Ok(q)
}

/// Load the robot: the embedded model, or `--urdf` with its extras beside it (`<name>.robot.json`).
pub fn load_robot(urdf: Option<&std::path::Path>) -> anyhow::Result<deft_core::Robot> {
    Ok(match urdf {
        None => deft_core::Robot::panda()?,
        Some(p) => {
            let extras = p.with_extension("robot.json");
            deft_core::Robot::from_files(p, &extras)?
        }
    })
}
