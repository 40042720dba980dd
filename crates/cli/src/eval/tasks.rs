//! `deft eval tasks --preset drawer,erasing --instances N`: the Table II tasks as sequences
//! (`deft_bench::eval::tasks`), randomised instances at the presets' failures, every segment re-validated;
//! one JSONL line per instance in `--out` and the summary (whole-task success, success per segment,
//! duration, planning time) as JSON on stdout. Exit 0 when every instance succeeded, 1 otherwise.

use anyhow::{Context, bail};
use deft_bench::eval::presets;
use deft_bench::eval::tasks::{self, TaskKind, TaskResult};
use deft_planning::Planner;
use rayon::prelude::*;
use std::io::Write;
use std::path::PathBuf;
use std::process::ExitCode;
use std::sync::Arc;

#[derive(clap::Args)]
pub struct Args {
    /// The tasks: drawer, erasing and/or pick_place, comma separated (see `deft eval pairs
    /// --list-presets`).
    #[arg(long)]
    pub preset: String,
    /// Randomised instances per task.
    #[arg(long)]
    pub instances: usize,
    /// Global seed: every instance is a function of it and its index.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Results file (JSONL, one line per instance) [default: runs/tasks-<names>-s<seed>.jsonl].
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Worker threads (default: all cores).
    #[arg(long, env = "DEFT_THREADS")]
    pub threads: Option<usize>,
}

pub fn run(args: Args) -> anyhow::Result<ExitCode> {
    let Args {
        preset,
        instances,
        seed,
        out,
        threads,
    } = args;
    let preset = preset.as_str();
    if instances == 0 || instances > 100_000 {
        bail!("instances: {instances} is not in 1..=100000");
    }
    let robot = Arc::new(crate::load_robot(None)?);
    let list = presets::parse_list(preset).map_err(|e| anyhow::anyhow!("preset: {e}"))?;
    let mut kinds = Vec::new();
    for p in &list {
        let kind = TaskKind::from_preset(p.name).with_context(|| {
            format!(
                "preset: `{}` has no task sequence (--instances runs drawer, erasing and pick_place)",
                p.name
            )
        })?;
        let e = p
            .embodiment(&robot.limits)
            .map_err(|e| anyhow::anyhow!("preset: {e}"))?;
        kinds.push((kind, e));
    }
    let out = out.unwrap_or_else(|| {
        PathBuf::from(format!(
            "runs/tasks-{}-s{seed}.jsonl",
            preset.replace(',', "+")
        ))
    });
    if let Some(dir) = out.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir)
            .with_context(|| format!("out: cannot create {}", dir.display()))?;
    }
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(threads.unwrap_or(0))
        .build()?;
    let planner = Planner::new(robot, None);
    let mut file = std::io::BufWriter::new(
        std::fs::File::create(&out)
            .with_context(|| format!("out: cannot write {}", out.display()))?,
    );
    let mut summaries = Vec::new();
    let mut all_ok = true;
    for (kind, e) in kinds {
        let results: Vec<TaskResult> = pool.install(|| {
            (0..instances)
                .into_par_iter()
                .map(|i| {
                    let rt = tokio::runtime::Builder::new_current_thread()
                        .enable_all()
                        .build()?;
                    Ok(rt.block_on(tasks::run_instance(&planner, kind, &e, seed, i))?)
                })
                .collect::<anyhow::Result<Vec<_>>>()
        })?;
        for r in &results {
            writeln!(file, "{}", serde_json::to_string(r)?)?;
        }
        let s = tasks::summarize(kind, &results);
        all_ok &= s.successes == s.instances;
        summaries.push(s);
    }
    file.flush()?;
    println!(
        "{}",
        serde_json::to_string_pretty(&serde_json::json!({
            "seed": seed, "results": out, "tasks": summaries,
        }))?
    );
    Ok(if all_ok {
        ExitCode::SUCCESS
    } else {
        ExitCode::from(1)
    })
}
