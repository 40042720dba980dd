//! `deft gen-data`: generate a training dataset (safetensors shards + manifest.json, see
//! docs/dataset-format.md) with the classical planners under sampled failures.

use anyhow::Context;
use deft_bench::data::{self, GenConfig, Progress, SampleConfig, TaskSelection};
use deft_bench::sampling::scene_families::FamilySet;
use indicatif::{ProgressBar, ProgressStyle};
use std::path::PathBuf;
use std::process::ExitCode;
use std::time::Instant;

#[derive(clap::Args)]
pub struct Args {
    /// Number of trajectories to write.
    #[arg(long)]
    pub count: usize,
    /// Which motions: unconstrained (RRT-Connect), constrained (straight-line Cartesian) or both
    /// (half each, alternating).
    #[arg(long, default_value = "both", value_parser = parse_task)]
    pub task: TaskSelection,
    /// Global seed: sample i of a task has seed derive_seed(seed, task, i).
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Output folder (created if missing; existing shards of the same names are replaced).
    #[arg(long)]
    pub out: PathBuf,
    /// Trajectories per shard (the last shard may be short).
    #[arg(long, default_value_t = 4096)]
    pub shard_size: usize,
    /// Share of unconstrained problems drawn with an invalid straight joint-space segment
    /// (self-collision or floor), which a straight line cannot solve.
    #[arg(long, default_value_t = data::generate::DEFAULT_HARD_SHARE)]
    pub hard_share: f64,
    /// Worker threads (default: all cores). The output does not depend on it.
    #[arg(long, env = "DEFT_THREADS")]
    pub threads: Option<usize>,
    /// Waypoints per trajectory (T).
    #[arg(long, default_value_t = 64)]
    pub horizon: usize,
    /// Duration of every trajectory, seconds.
    #[arg(long, default_value_t = 5.0)]
    pub duration: f64,
    /// No progress bar.
    #[arg(long)]
    pub quiet: bool,
    /// Robot URDF (default: the embedded models/panda.urdf); its extras are read from <name>.robot.json.
    #[arg(long)]
    pub urdf: Option<PathBuf>,
    /// Plan every sample in a scene of its own drawn from these families (comma separated, or
    /// `all`: table, shelf, bins, cage, wall); the shards record each sample's scene family and seed.
    #[arg(long)]
    pub scenes: Option<String>,
}

fn parse_task(s: &str) -> Result<TaskSelection, deft_core::names::NameError> {
    s.parse()
}

/// What depends on the machine rather than on the options (kept out of manifest.json so that it is
/// byte-identical for the same seed).
#[derive(serde::Serialize)]
struct RunInfo {
    threads: usize,
    wall_s: f64,
    trajectories_per_s: f64,
    attempts_per_s: f64,
    version: &'static str,
}

pub fn run(args: Args) -> anyhow::Result<ExitCode> {
    let robot = super::load_robot(args.urdf.as_deref())?;
    let scenes = match &args.scenes {
        None => FamilySet::default(),
        Some(s) => FamilySet::of(
            &deft_bench::eval::scenes::parse_families(s)
                .map_err(|e| anyhow::anyhow!("scenes: {e}"))?,
        ),
    };
    let config = GenConfig {
        count: args.count,
        task: args.task,
        seed: args.seed,
        shard_size: args.shard_size,
        sample: SampleConfig {
            hard_share: args.hard_share,
            horizon: args.horizon,
            duration: args.duration,
            scenes,
            ..SampleConfig::default()
        },
        ..GenConfig::default()
    };
    let mut pool = rayon::ThreadPoolBuilder::new();
    if let Some(n) = args.threads {
        anyhow::ensure!(n >= 1, "--threads must be at least 1");
        pool = pool.num_threads(n);
    }
    let pool = pool.build().context("cannot start the worker threads")?;
    let bar = if args.quiet {
        ProgressBar::hidden()
    } else {
        let b = ProgressBar::new(args.count as u64);
        b.set_style(
            ProgressStyle::with_template(
                "{elapsed_precise} [{bar:40}] {pos}/{len} trajectories ({per_sec}, eta {eta}) {msg}",
            )
            .context("progress bar template")?
            .progress_chars("=> "),
        );
        b
    };
    let t0 = Instant::now();
    let on_progress = |p: Progress| {
        bar.set_position(p.written as u64);
        if p.written % 64 == 0 || p.written == p.total {
            bar.set_message(format!("{} attempts", p.attempts));
        }
    };
    let manifest = pool.install(|| data::generate(&robot, &config, &args.out, &on_progress))?;
    bar.finish();
    let wall = t0.elapsed().as_secs_f64();
    let info = RunInfo {
        threads: pool.current_num_threads(),
        wall_s: wall,
        trajectories_per_s: manifest.count as f64 / wall,
        attempts_per_s: manifest.stats.attempts as f64 / wall,
        version: env!("CARGO_PKG_VERSION"),
    };
    let run_path = args.out.join("run.json");
    std::fs::write(&run_path, serde_json::to_string_pretty(&info)? + "\n")
        .with_context(|| format!("cannot write {}", run_path.display()))?;
    let summary = serde_json::json!({
        "out": args.out,
        "count": manifest.count,
        "shards": manifest.shards.len(),
        "attempts": manifest.stats.attempts,
        "acceptance_rate": manifest.stats.acceptance_rate,
        "by_task": manifest.stats.by_task.iter().map(|(k, v)| (k.clone(), serde_json::json!({
            "accepted": v.accepted, "attempts": v.attempts, "acceptance_rate": v.acceptance_rate,
        }))).collect::<serde_json::Map<_, _>>(),
        "threads": info.threads,
        "wall_s": info.wall_s,
        "trajectories_per_s": info.trajectories_per_s,
    });
    println!("{}", serde_json::to_string_pretty(&summary)?);
    Ok(ExitCode::SUCCESS)
}
