//! `deft bench-plan`: what a Plan costs and what it answers, per strategy. The evaluation's seeded
//! problem draws (`deft eval`'s conditions and pairs, both tasks, 5 s), planned in process (the
//! `planning::Planner` facade over one shared engine) and over gRPC (an in-process `deft serve` on
//! loopback), at each concurrency, for each strategy and for DEFT alone: success at 5 s, median
//! execution duration, p50/p95/p99 latency, Plans/s. JSON on stdout (and `--out`).

use super::loadgen::problem_to_pb;
use anyhow::{Context, bail};
use deft_bench::eval::draw::{draw_condition, draw_pairs};
use deft_bench::sampling::{FailureDistribution, PairConfig};
use deft_classical::ClassicalPlanner;
use deft_core::{Problem, Robot};
use deft_diffusion::{Engine, EngineConfig, ModelCard, OrtDenoiser, OrtOptions, Sampler};
use deft_planning::{PlanError, PlanOptions, PlanOutcome, Planner, PlannerKind, Strategy};
use deft_service::{self as service, pb};
use std::collections::BTreeMap;
use std::path::PathBuf;
use std::process::ExitCode;
use std::sync::Arc;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::time::{Duration, Instant};

/// The 5 s regime of EVALUATION.md.
const MAX_DURATION_S: f64 = 5.0;

#[derive(clap::Args, Debug)]
pub struct Args {
    /// Model card of the DEFT denoiser.
    #[arg(long, env = "DEFT_MODEL", default_value = "models/deft-panda.json")]
    pub model: PathBuf,
    /// Global seed of the draws (`deft eval --seed`).
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Pairs per condition (`deft eval --pairs`; even unconstrained, odd constrained).
    #[arg(long, default_value_t = 10)]
    pub pairs: usize,
    /// Problems planned per configuration: the first ones of conditions 0, 1, …
    #[arg(long, default_value_t = 100)]
    pub problems: usize,
    /// What to run, comma separated: cascade, deft_first, best (PLANNER_AUTO with that strategy),
    /// deft (the model alone, no fallback, at --deft-samples and --deft-steps).
    #[arg(
        long,
        default_value = "cascade,deft_first,best,deft",
        value_delimiter = ','
    )]
    pub configs: Vec<String>,
    /// Where: in_process, grpc (comma separated).
    #[arg(long, default_value = "in_process,grpc", value_delimiter = ',')]
    pub modes: Vec<String>,
    /// Requests in flight (comma separated).
    #[arg(long, default_value = "1,8", value_delimiter = ',')]
    pub concurrency: Vec<usize>,
    /// DEFT samples per request of the strategies (best-of-N; the adaptive ones draw 2 first).
    #[arg(long, default_value_t = 8)]
    pub samples: u32,
    /// Samples of the `deft` configuration.
    #[arg(long, default_value_t = 2)]
    pub deft_samples: u32,
    /// Denoising steps of the `deft` configuration (default: the engine's).
    #[arg(long)]
    pub deft_steps: Option<u32>,
    /// Denoising steps the engine runs (default: the model card's).
    #[arg(long)]
    pub steps: Option<usize>,
    /// ONNX Runtime intra-op threads.
    #[arg(long, default_value_t = 1)]
    pub intra_threads: usize,
    /// Also write the JSON here.
    #[arg(long)]
    pub out: Option<PathBuf>,
}

/// One configuration: a name and the request's options.
#[derive(Debug, Clone, Copy)]
struct Config {
    name: &'static str,
    planner: PlannerKind,
    strategy: Strategy,
    samples: u32,
    steps: Option<u32>,
    fallback: bool,
}

fn configs(args: &Args) -> anyhow::Result<Vec<Config>> {
    let auto = |name, strategy| Config {
        name,
        planner: PlannerKind::Auto,
        strategy,
        samples: args.samples,
        steps: None,
        fallback: true,
    };
    args.configs
        .iter()
        .map(|c| {
            Ok(match c.as_str() {
                "cascade" => auto("cascade", Strategy::Cascade),
                "deft_first" => auto("deft_first", Strategy::DeftFirst),
                "best" => auto("best", Strategy::Best),
                "deft" => Config {
                    name: "deft",
                    planner: PlannerKind::Deft,
                    strategy: Strategy::DeftFirst,
                    samples: args.deft_samples,
                    steps: args.deft_steps,
                    fallback: false,
                },
                other => bail!("--configs: unknown `{other}` (cascade, deft_first, best, deft)"),
            })
        })
        .collect()
}

/// One answered (or failed) request.
#[derive(Debug, Clone)]
struct Sample {
    /// The problem's index in the draws.
    index: usize,
    latency: Duration,
    found: bool,
    duration: Option<f64>,
    planner: String,
    /// Its attempts: `planner:valid-or-reason:planning ms:samples`, in order.
    attempts: Vec<String>,
}

/// Requests listed per row in `slowest` (where the tail comes from).
const SLOWEST: usize = 5;

fn attempt_line(planner: &str, reason: Option<&str>, planning_s: f64, samples: u32) -> String {
    format!(
        "{planner}:{}:{:.1}ms:{samples}",
        reason.unwrap_or("valid"),
        planning_s * 1e3
    )
}

/// The evaluation's draws: conditions 0, 1, … of `seed`, `pairs` pairs each, until `n` problems.
fn problems(robot: &Robot, seed: u64, pairs: usize, n: usize) -> Vec<(Problem, u64)> {
    let dist = FailureDistribution::default();
    let mut out = Vec::with_capacity(n);
    let mut index = 0;
    while out.len() < n && index < 100_000 {
        let c = draw_condition(&robot.limits, &dist, seed, index);
        for pair in draw_pairs(robot, &c, pairs, &PairConfig::default()).pairs {
            if let Ok(p) = Problem::new(
                pair.start,
                pair.goal,
                *c.embodiment(),
                pair.task,
                MAX_DURATION_S,
            ) && out.len() < n
            {
                out.push((p, pair.seed));
            }
        }
        index += 1;
    }
    out
}

fn quantile(sorted: &[f64], q: f64) -> f64 {
    if sorted.is_empty() {
        return f64::NAN;
    }
    let i = ((q * sorted.len() as f64).ceil() as usize).clamp(1, sorted.len()) - 1;
    sorted[i]
}

fn summarize(samples: &[Sample], wall: Duration) -> serde_json::Value {
    let n = samples.len();
    let mut lat: Vec<f64> = samples
        .iter()
        .map(|s| s.latency.as_secs_f64() * 1e3)
        .collect();
    lat.sort_by(f64::total_cmp);
    let mut dur: Vec<f64> = samples
        .iter()
        .filter(|s| s.found)
        .filter_map(|s| s.duration)
        .collect();
    dur.sort_by(f64::total_cmp);
    let found = samples.iter().filter(|s| s.found).count();
    let mut by = BTreeMap::new();
    for s in samples {
        *by.entry(s.planner.clone()).or_insert(0usize) += 1;
    }
    let mut slow: Vec<&Sample> = samples.iter().collect();
    slow.sort_by_key(|s| std::cmp::Reverse(s.latency));
    let slowest: Vec<serde_json::Value> = slow
        .iter()
        .take(SLOWEST)
        .map(|s| {
            serde_json::json!({
                "problem": s.index,
                "latency_ms": s.latency.as_secs_f64() * 1e3,
                "found": s.found,
                "planner": s.planner,
                "attempts": s.attempts,
            })
        })
        .collect();
    serde_json::json!({
        "problems": n,
        "success_5s": found as f64 / n.max(1) as f64,
        "median_duration_s": quantile(&dur, 0.5),
        "latency_ms": { "p50": quantile(&lat, 0.5), "p95": quantile(&lat, 0.95), "p99": quantile(&lat, 0.99) },
        "plans_per_s": n as f64 / wall.as_secs_f64(),
        "answered_by": by,
        "slowest": slowest,
    })
}

/// Run `one(i)` for every problem index with `c` in flight; the samples and the wall time.
async fn drive<F, Fut>(n: usize, c: usize, one: F) -> (Vec<Sample>, Duration)
where
    F: Fn(usize) -> Fut + Clone + Send + 'static,
    Fut: std::future::Future<Output = Sample> + Send,
{
    let next = Arc::new(AtomicUsize::new(0));
    let t0 = Instant::now();
    let mut workers = Vec::new();
    for _ in 0..c.max(1) {
        let (next, one) = (next.clone(), one.clone());
        workers.push(tokio::spawn(async move {
            let mut out = Vec::new();
            loop {
                let i = next.fetch_add(1, Ordering::SeqCst);
                if i >= n {
                    break;
                }
                out.push(one(i).await);
            }
            out
        }));
    }
    let mut all = Vec::with_capacity(n);
    for w in workers {
        if let Ok(v) = w.await {
            all.extend(v);
        }
    }
    (all, t0.elapsed())
}

fn plan_options(cfg: &Config, seed: u64) -> PlanOptions {
    PlanOptions {
        samples: cfg.samples as usize,
        seed,
        steps: cfg.steps.map(|s| s as usize),
        guide: None,
        strategy: cfg.strategy,
        refine: true,
        fallback: cfg.fallback,
        planner: cfg.planner,
        deadline: None,
        scaling: None,
    }
}

fn pb_request(cfg: &Config, problem: &Problem, seed: u64) -> pb::PlanRequest {
    let strategy = match cfg.strategy {
        Strategy::Cascade => pb::Strategy::Cascade,
        Strategy::DeftFirst => pb::Strategy::DeftFirst,
        Strategy::Best => pb::Strategy::Best,
    };
    let planner = match cfg.planner {
        PlannerKind::Auto => pb::PlannerChoice::PlannerAuto,
        PlannerKind::Deft => pb::PlannerChoice::PlannerDeft,
        PlannerKind::Classical(ClassicalPlanner::RrtConnect) => {
            pb::PlannerChoice::PlannerRrtConnect
        }
        PlannerKind::Classical(ClassicalPlanner::Cartesian) => pb::PlannerChoice::PlannerCartesian,
    };
    pb::PlanRequest {
        problem: Some(problem_to_pb(problem)),
        options: Some(pb::PlanOptions {
            robot_padding: None,
            samples: Some(cfg.samples),
            seed: Some(seed),
            steps: cfg.steps,
            refine: Some(true),
            fallback: Some(cfg.fallback),
            planner: planner as i32,
            strategy: strategy as i32,
            ..Default::default()
        }),
    }
}

pub fn run(args: Args) -> anyhow::Result<ExitCode> {
    let robot = Arc::new(Robot::panda()?);
    let configs = configs(&args)?;
    check_modes(&args.modes)?;
    let problems = Arc::new(problems(&robot, args.seed, args.pairs, args.problems));
    let card = ModelCard::load(&args.model, &robot).context("--model")?;
    let rt = tokio::runtime::Builder::new_multi_thread()
        .enable_all()
        .build()?;
    let mut rows = Vec::new();
    for mode in &args.modes {
        let result: anyhow::Result<()> = rt.block_on(async {
            match mode.as_str() {
                "in_process" => {
                    bench_in_process(mode, &args, &robot, &card, &configs, &problems, &mut rows)
                        .await
                }
                _ => bench_grpc(mode, &args, &robot, &configs, &problems, &mut rows).await,
            }
        });
        result?;
    }
    let json = serde_json::json!({
        "seed": args.seed,
        "pairs": args.pairs,
        "problems": problems.len(),
        "max_duration_s": MAX_DURATION_S,
        "intra_threads": args.intra_threads,
        "engine_steps": args.steps.unwrap_or(card.inference.default_steps),
        "rows": rows,
    });
    let text = serde_json::to_string_pretty(&json)?;
    if let Some(p) = &args.out {
        std::fs::write(p, &text).with_context(|| format!("--out {}", p.display()))?;
    }
    println!("{text}");
    Ok(ExitCode::SUCCESS)
}

/// `--modes` names only in_process and grpc.
fn check_modes(modes: &[String]) -> anyhow::Result<()> {
    for m in modes {
        if !["in_process", "grpc"].contains(&m.as_str()) {
            bail!("--modes: unknown `{m}` (in_process, grpc)");
        }
    }
    Ok(())
}

/// The problems and their pair seeds, shared by the workers.
type Problems = Arc<Vec<(Problem, u64)>>;

/// Every configuration at every concurrency through an in-process `Planner` over one engine: a row
/// each.
async fn bench_in_process(
    mode: &str,
    args: &Args,
    robot: &Arc<Robot>,
    card: &ModelCard,
    configs: &[Config],
    problems: &Problems,
    rows: &mut Vec<serde_json::Value>,
) -> anyhow::Result<()> {
    let denoiser = OrtDenoiser::load(
        card,
        &OrtOptions {
            intra_threads: args.intra_threads,
            cuda: false,
        },
    )?;
    let sampler = Sampler::from_card(card, args.steps, None)?;
    let engine = Engine::start(Box::new(denoiser), sampler, EngineConfig::default())?;
    let planner = Planner::new(robot.clone(), Some(engine));
    for cfg in configs {
        // One request first: the engine's first calls are slow.
        let (p, s) = problems[0];
        let _ = planner.plan(p, plan_options(cfg, s)).await;
        for &c in &args.concurrency {
            let (planner, problems, cfg2) = (planner.clone(), problems.clone(), *cfg);
            let (samples, wall) = drive(problems.len(), c, move |i| {
                let (planner, problems) = (planner.clone(), problems.clone());
                async move {
                    let (p, seed) = problems[i];
                    let t = Instant::now();
                    let out = planner.plan(p, plan_options(&cfg2, seed)).await;
                    let latency = t.elapsed();
                    in_process_sample(i, latency, out)
                }
            })
            .await;
            rows.push(row(mode, cfg, c, &samples, wall));
        }
    }
    Ok(())
}

/// The sample of an in-process answer (`error` for a planning error).
fn in_process_sample(
    index: usize,
    latency: Duration,
    out: Result<PlanOutcome, PlanError>,
) -> Sample {
    match out {
        Ok(o) => Sample {
            index,
            latency,
            found: o.found,
            duration: o.trajectory.map(|t| t.duration()),
            planner: o.planner.to_string(),
            attempts: o
                .attempts
                .iter()
                .map(|a| {
                    attempt_line(
                        a.planner.as_str(),
                        a.reason.as_deref(),
                        a.planning_time.as_secs_f64(),
                        a.samples as u32,
                    )
                })
                .collect(),
        },
        Err(_) => Sample {
            index,
            latency,
            found: false,
            duration: None,
            planner: "error".into(),
            attempts: Vec::new(),
        },
    }
}

/// Every configuration at every concurrency over gRPC to an in-process `deft serve` on loopback: a
/// row each.
async fn bench_grpc(
    mode: &str,
    args: &Args,
    robot: &Arc<Robot>,
    configs: &[Config],
    problems: &Problems,
    rows: &mut Vec<serde_json::Value>,
) -> anyhow::Result<()> {
    let mut cfg = service::ServeConfig::local(args.model.clone());
    cfg.metrics_listen = service::config::MetricsListen(None);
    cfg.intra_threads = args.intra_threads;
    cfg.steps = args.steps;
    let loader = service::model_loader(&cfg, robot.clone());
    let server = service::start(cfg, robot.clone(), loader).await?;
    let t0 = Instant::now();
    while !server.is_serving() {
        if t0.elapsed() > Duration::from_secs(120) {
            bail!("the server did not become ready in 120 s");
        }
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
    let url = format!("http://{}", server.grpc_addr);
    let channel = tonic::transport::Endpoint::from_shared(url)?
        .tcp_nodelay(true)
        .connect()
        .await?;
    let client = pb::planner_client::PlannerClient::new(super::client::without_token(channel))
        .max_decoding_message_size(64 << 20);
    for cfg in configs {
        let (p, s) = problems[0];
        let _ = client.clone().plan(pb_request(cfg, &p, s)).await;
        for &c in &args.concurrency {
            let (client, problems, cfg2) = (client.clone(), problems.clone(), *cfg);
            let (samples, wall) = drive(problems.len(), c, move |i| {
                let (mut client, problems) = (client.clone(), problems.clone());
                async move {
                    let (p, seed) = problems[i];
                    let mut req = tonic::Request::new(pb_request(&cfg2, &p, seed));
                    req.set_timeout(Duration::from_secs(60));
                    let t = Instant::now();
                    let out = client.plan(req).await;
                    let latency = t.elapsed();
                    grpc_sample(i, latency, out)
                }
            })
            .await;
            rows.push(row(mode, cfg, c, &samples, wall));
        }
    }
    server.shutdown().await?;
    Ok(())
}

/// The sample of a gRPC answer (`error:<code>` for a failed call).
fn grpc_sample(
    index: usize,
    latency: Duration,
    out: Result<tonic::Response<pb::PlanResponse>, tonic::Status>,
) -> Sample {
    match out {
        Ok(r) => {
            let r = r.into_inner();
            Sample {
                index,
                latency,
                found: r.status == pb::PlanStatus::Found as i32,
                duration: r.report.map(|x| x.duration),
                planner: r.planner,
                attempts: r
                    .attempts
                    .iter()
                    .map(|a| {
                        attempt_line(
                            &a.planner,
                            (!a.valid).then_some(a.reason.as_str()),
                            a.planning_seconds,
                            a.samples,
                        )
                    })
                    .collect(),
            }
        }
        Err(s) => Sample {
            index,
            attempts: Vec::new(),
            latency,
            found: false,
            duration: None,
            planner: format!("error:{:?}", s.code()),
        },
    }
}

fn row(
    mode: &str,
    cfg: &Config,
    c: usize,
    samples: &[Sample],
    wall: Duration,
) -> serde_json::Value {
    let mut v = summarize(samples, wall);
    if let Some(o) = v.as_object_mut() {
        o.insert("mode".into(), mode.into());
        o.insert("config".into(), cfg.name.into());
        o.insert("concurrency".into(), c.into());
        o.insert("samples".into(), cfg.samples.into());
        o.insert("steps".into(), cfg.steps.into());
    }
    eprintln!(
        "{mode:10} {:10} c={c}: {}",
        cfg.name,
        serde_json::to_string(&v).unwrap_or_default()
    );
    v
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn quantiles_pick_the_nearest_rank() {
        let v: Vec<f64> = (1..=100).map(f64::from).collect();
        assert_eq!(quantile(&v, 0.5), 50.0);
        assert_eq!(quantile(&v, 0.99), 99.0);
        assert_eq!(quantile(&[3.0], 0.95), 3.0);
        assert!(quantile(&[], 0.5).is_nan());
    }
}
