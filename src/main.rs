//! `deft`: the DEFT planning service's one binary. `deft --help` lists the subcommands.

mod cli;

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
enum Command {
    /// Forward kinematics: joint angles in, flange and TCP poses out as JSON.
    Fk(cli::fk::Args),
    /// Plan one problem (DEFT with the shipped model, or a classical planner): trajectory, report and
    /// timings as JSON; exit status 0 found, 1 no valid trajectory, 2 bad input.
    Plan(cli::plan::Args),
    /// Generate a training dataset (safetensors shards + manifest.json) with the classical planners.
    GenData(cli::gen_data::Args),
    /// Measure the denoiser ceiling and the engine's batching efficiency and overhead.
    BenchEngine(cli::bench_engine::Args),
    /// Benchmark Plan per strategy on the evaluation's draws, in process and over gRPC: success at
    /// 5 s, execution duration, latency percentiles, Plans/s (JSON).
    BenchPlan(cli::bench_plan::Args),
    /// Benchmark the timing (issue 23): jerk-limited time-optimal vs the old slack and the
    /// time-optimal references, the controller's 1 kHz accelerations and jerks (JSON).
    BenchTiming(cli::bench_timing::Args),
    /// Run the gRPC planning service (deft.v1.Planner, health, reflection, Prometheus metrics).
    Serve(cli::serve::Args),
    /// Ask a server's health service; exit 0 only when SERVING (for container health checks).
    Healthcheck(cli::healthcheck::Args),
    /// Load-test Plan or Validate; prints a summary and writes ghz-format JSON.
    Loadgen(cli::loadgen::Args),
    /// Evaluate the planners (EVALUATION.md): drawn or preset failure conditions, start–goal pairs of
    /// both tasks, every planner validated at 5 s and 10 s, ID/OOD; one JSONL line per trial.
    Eval(cli::eval::Args),
    /// Validate a trajectory against a problem (EVALUATION.md §2): the report as JSON on stdout; exit
    /// status 0 valid, 1 invalid, 2 bad input.
    Validate(cli::validate::Args),
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    let result = match cli.command {
        Command::Fk(args) => cli::fk::run(args),
        Command::Plan(args) => cli::plan::run(args),
        Command::GenData(args) => cli::gen_data::run(args),
        Command::BenchEngine(args) => cli::bench_engine::run(args),
        Command::BenchPlan(args) => cli::bench_plan::run(args),
        Command::BenchTiming(args) => cli::bench_timing::run(args),
        Command::Serve(args) => cli::serve::run(args),
        Command::Healthcheck(args) => cli::healthcheck::run(args),
        Command::Loadgen(args) => cli::loadgen::run(args),
        Command::Validate(args) => cli::validate::run(args),
        Command::Eval(args) => cli::eval::run(args),
    };
    match result {
        Ok(code) => code,
        Err(e) => {
            // Each text once (issue 28): most errors already include their source's message.
            let e: &(dyn std::error::Error + 'static) = e.as_ref();
            eprintln!("error: {}", deft::service::error::error_line(e));
            ExitCode::from(cli::EXIT_BAD_INPUT)
        }
    }
}
