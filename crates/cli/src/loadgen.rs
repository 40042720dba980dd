//! `deft loadgen`: a load generator for `Plan` and `Validate`, printing a summary and writing JSON in
//! ghz's format (count, total, average, fastest, slowest, rps, latencyDistribution,
//! statusCodeDistribution, errorDistribution; durations in nanoseconds), so that results compare with
//! ghz runs of `deploy/ghz/*.json`.
//!
//! As in ghz, `average`, `fastest`, `slowest` and the latency distribution are over the calls that
//! answered OK; `count` and `rps` over all calls.

use super::client::{AuthChannel, ClientArgs, parse_duration};
use deft_core::embodiment::Embodiment;
use deft_core::{Problem, Robot, Task, Trajectory};
use deft_service::pb;
use serde::Serialize;
use std::collections::BTreeMap;
use std::process::ExitCode;
use std::sync::Arc;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

#[derive(Clone, Copy, Debug, clap::ValueEnum)]
pub enum Call {
    Plan,
    Validate,
}

#[derive(clap::Args)]
pub struct Args {
    #[command(flatten)]
    pub client: ClientArgs,
    /// Which RPC to call.
    #[arg(long, value_enum, default_value = "plan")]
    pub call: Call,
    /// Calls in flight at once (workers).
    #[arg(long, short = 'c', default_value_t = 8)]
    pub concurrency: usize,
    /// Stop after this many calls (default 200 unless --duration is given).
    #[arg(long, short = 'n')]
    pub total: Option<usize>,
    /// Stop after this long (e.g. 30s); with --total, whichever comes first.
    #[arg(long, short = 'z', value_parser = parse_duration)]
    pub duration: Option<Duration>,
    /// Calls per second over all workers (0: as fast as possible).
    #[arg(long, default_value_t = 0.0)]
    pub rate: f64,
    /// HTTP/2 connections the workers share round-robin.
    #[arg(long, default_value_t = 1)]
    pub connections: usize,
    /// Deadline of each call (sent as grpc-timeout).
    #[arg(long, default_value = "20s", value_parser = parse_duration)]
    pub timeout: Duration,
    /// Task of the built-in problem.
    #[arg(long, default_value = "unconstrained")]
    pub task: Task,
    /// Samples per Plan call.
    #[arg(long, default_value_t = 8)]
    pub samples: u32,
    /// A problem JSON file (as `deft validate --problem`) instead of the built-in one.
    #[arg(long)]
    pub problem: Option<std::path::PathBuf>,
    /// Write the ghz-format JSON report here.
    #[arg(long, short = 'o')]
    pub output: Option<std::path::PathBuf>,
}

/// The built-in problem: the healthy robot between two collision-free configurations.
fn builtin_problem(robot: &Robot, task: Task) -> anyhow::Result<Problem> {
    let start = [0.0, -0.6, 0.0, -2.2, 0.0, 1.6, 0.785];
    let goal = [0.8, -0.3, 0.2, -1.8, 0.1, 1.5, 0.6];
    Ok(Problem::new(
        start,
        goal,
        Embodiment::nominal(&robot.limits),
        task,
        10.0,
    )?)
}

pub fn problem_to_pb(p: &Problem) -> pb::Problem {
    pb::Problem {
        start: p.start.to_vec(),
        goal: p.goal.to_vec(),
        failure: Some(pb::Failure {
            spec: Some(pb::failure::Spec::Xi(pb::Xi {
                values: p.embodiment.to_xi().to_vec(),
            })),
        }),
        task: match p.task {
            Task::Unconstrained => pb::Task::Unconstrained,
            Task::Constrained => pb::Task::Constrained,
        } as i32,
        max_duration: Some(p.max_duration),
        ..Default::default()
    }
}

/// A trajectory to validate: the straight joint-space line, 50 points, rest to rest.
fn line_trajectory(p: &Problem, robot: &Robot) -> anyhow::Result<pb::JointTrajectory> {
    let n = 50;
    let duration = p.max_duration.min(8.0);
    let positions = (0..n)
        .map(|k| {
            let s = k as f64 / (n - 1) as f64;
            let s = s * s * s * (10.0 - 15.0 * s + 6.0 * s * s); // minimum jerk
            std::array::from_fn(|j| p.start[j] + s * (p.goal[j] - p.start[j]))
        })
        .collect();
    let t = Trajectory::from_positions(positions, duration / (n - 1) as f64)?
        .with_derived_derivatives();
    Ok(deft_service::convert::trajectory_to_pb(
        &t,
        &robot.joint_names,
    ))
}

/// Go's names of gRPC codes (ghz writes these).
fn go_code_name(c: tonic::Code) -> &'static str {
    use tonic::Code::*;
    match c {
        Ok => "OK",
        Cancelled => "Canceled",
        Unknown => "Unknown",
        InvalidArgument => "InvalidArgument",
        DeadlineExceeded => "DeadlineExceeded",
        NotFound => "NotFound",
        AlreadyExists => "AlreadyExists",
        PermissionDenied => "PermissionDenied",
        ResourceExhausted => "ResourceExhausted",
        FailedPrecondition => "FailedPrecondition",
        Aborted => "Aborted",
        OutOfRange => "OutOfRange",
        Unimplemented => "Unimplemented",
        Internal => "Internal",
        Unavailable => "Unavailable",
        DataLoss => "DataLoss",
        Unauthenticated => "Unauthenticated",
    }
}

struct Sample {
    latency: Duration,
    code: tonic::Code,
    error: Option<String>,
}

#[derive(Serialize)]
#[serde(rename_all = "camelCase")]
struct LatencyPoint {
    percentage: u32,
    latency: u64,
}

#[derive(Serialize)]
struct Bucket {
    mark: f64,
    count: usize,
    frequency: f64,
}

#[derive(Serialize)]
#[serde(rename_all = "camelCase")]
struct Options {
    call: String,
    host: String,
    concurrency: usize,
    total: Option<usize>,
    duration: Option<u64>,
    rps: f64,
    connections: usize,
    timeout: u64,
}

#[derive(Serialize)]
#[serde(rename_all = "camelCase")]
struct GhzReport {
    date: String,
    end_reason: String,
    options: Options,
    count: usize,
    total: u64,
    average: u64,
    fastest: u64,
    slowest: u64,
    rps: f64,
    histogram: Vec<Bucket>,
    latency_distribution: Vec<LatencyPoint>,
    status_code_distribution: BTreeMap<String, usize>,
    error_distribution: BTreeMap<String, usize>,
}

/// RFC 3339 UTC time of a Unix timestamp (civil-from-days, H. Hinnant).
fn rfc3339(t: SystemTime) -> String {
    let secs = t.duration_since(UNIX_EPOCH).map_or(0, |d| d.as_secs()) as i64;
    let (y, m, d, hh, mm, ss) = deft_service::cert_validity::civil_utc(secs);
    format!("{y:04}-{m:02}-{d:02}T{hh:02}:{mm:02}:{ss:02}Z")
}

fn percentile(sorted: &[Duration], p: f64) -> Duration {
    if sorted.is_empty() {
        return Duration::ZERO;
    }
    let rank = ((p / 100.0) * sorted.len() as f64).ceil() as usize;
    sorted[rank.clamp(1, sorted.len()) - 1]
}

fn report(
    args: &Args,
    samples: &[Sample],
    wall: Duration,
    end_reason: &str,
    started: SystemTime,
) -> GhzReport {
    let mut ok: Vec<Duration> = samples
        .iter()
        .filter(|s| s.code == tonic::Code::Ok)
        .map(|s| s.latency)
        .collect();
    ok.sort();
    let mut codes = BTreeMap::new();
    let mut errors = BTreeMap::new();
    for s in samples {
        *codes.entry(go_code_name(s.code).to_string()).or_insert(0) += 1;
        if let Some(e) = &s.error {
            *errors.entry(e.clone()).or_insert(0) += 1;
        }
    }
    let ns = |d: Duration| d.as_nanos() as u64;
    let average = if ok.is_empty() {
        Duration::ZERO
    } else {
        ok.iter().sum::<Duration>() / ok.len() as u32
    };
    let histogram = match (ok.first(), ok.last()) {
        (Some(&lo), Some(&hi)) => {
            let buckets = 10;
            let width = (hi - lo).as_secs_f64() / buckets as f64;
            (0..=buckets)
                .map(|b| {
                    let mark = lo.as_secs_f64() + width * b as f64;
                    let prev = mark - width;
                    let count = ok
                        .iter()
                        .filter(|d| {
                            let x = d.as_secs_f64();
                            if b == 0 {
                                x <= mark
                            } else {
                                x > prev && x <= mark
                            }
                        })
                        .count();
                    Bucket {
                        mark,
                        count,
                        frequency: count as f64 / ok.len() as f64,
                    }
                })
                .collect()
        }
        _ => Vec::new(),
    };
    GhzReport {
        date: rfc3339(started),
        end_reason: end_reason.into(),
        options: Options {
            call: match args.call {
                Call::Plan => "deft.v1.Planner.Plan",
                Call::Validate => "deft.v1.Planner.Validate",
            }
            .into(),
            host: args.client.addr.clone(),
            concurrency: args.concurrency,
            total: args.total,
            duration: args.duration.map(ns),
            rps: args.rate,
            connections: args.connections,
            timeout: ns(args.timeout),
        },
        count: samples.len(),
        total: ns(wall),
        average: ns(average),
        fastest: ok.first().copied().map_or(0, ns),
        slowest: ok.last().copied().map_or(0, ns),
        rps: samples.len() as f64 / wall.as_secs_f64().max(1e-9),
        histogram,
        latency_distribution: [10, 25, 50, 75, 90, 95, 99]
            .iter()
            .map(|&p| LatencyPoint {
                percentage: p,
                latency: ns(percentile(&ok, p as f64)),
            })
            .collect(),
        status_code_distribution: codes,
        error_distribution: errors,
    }
}

fn print_summary(r: &GhzReport) {
    let ms = |ns: u64| ns as f64 / 1e6;
    println!("Summary:");
    println!("  Call:         {}", r.options.call);
    println!("  Count:        {}", r.count);
    println!("  Total:        {:.2} ms", ms(r.total));
    println!("  Slowest:      {:.2} ms", ms(r.slowest));
    println!("  Fastest:      {:.2} ms", ms(r.fastest));
    println!("  Average:      {:.2} ms", ms(r.average));
    println!("  Requests/sec: {:.2}", r.rps);
    println!("Latency distribution:");
    for p in &r.latency_distribution {
        println!("  {} % in {:.2} ms", p.percentage, ms(p.latency));
    }
    println!("Status code distribution:");
    for (c, n) in &r.status_code_distribution {
        println!("  [{c}]   {n} responses");
    }
    if !r.error_distribution.is_empty() {
        println!("Error distribution:");
        for (e, n) in &r.error_distribution {
            println!("  [{n}]   {e}");
        }
    }
}

pub fn run(args: Args) -> anyhow::Result<ExitCode> {
    check_args(&args)?;
    let robot = Robot::panda()?;
    let problem = load_problem(&args, &robot)?;
    let requests = Requests::new(&args, &problem, &robot)?;
    let total = match (args.total, args.duration) {
        (Some(n), _) => Some(n),
        (None, None) => Some(200),
        (None, Some(_)) => None,
    };
    let rt = tokio::runtime::Builder::new_multi_thread()
        .enable_all()
        .build()?;
    let (samples, wall, reason, started) = rt.block_on(drive(&args, &requests, total))?;
    let r = report(&args, &samples, wall, reason, started);
    print_summary(&r);
    if let Some(path) = &args.output {
        std::fs::write(path, serde_json::to_string_pretty(&r)?)
            .map_err(|e| anyhow::anyhow!("--output {}: {e}", path.display()))?;
        println!("Report written to {}", path.display());
    }
    Ok(ExitCode::SUCCESS)
}

/// The flags no run can start with.
fn check_args(args: &Args) -> anyhow::Result<()> {
    if args.concurrency == 0 || args.connections == 0 {
        anyhow::bail!("--concurrency and --connections must be at least 1");
    }
    if !(args.rate.is_finite() && args.rate >= 0.0) {
        anyhow::bail!("--rate must be a non-negative number");
    }
    Ok(())
}

/// The problem of the calls: `--problem`'s file, or the built-in one of `--task`.
fn load_problem(args: &Args, robot: &Robot) -> anyhow::Result<Problem> {
    Ok(match &args.problem {
        Some(p) => {
            let text = std::fs::read_to_string(p)
                .map_err(|e| anyhow::anyhow!("--problem {}: {e}", p.display()))?;
            let raw: Problem = serde_json::from_str(&text)
                .map_err(|e| anyhow::anyhow!("--problem {}: {e}", p.display()))?;
            Problem::new(
                raw.start,
                raw.goal,
                raw.embodiment,
                raw.task,
                raw.max_duration,
            )?
        }
        None => builtin_problem(robot, args.task)?,
    })
}

/// The request every call sends, one per RPC.
#[derive(Clone)]
struct Requests {
    plan: pb::PlanRequest,
    validate: pb::ValidateRequest,
}

impl Requests {
    fn new(args: &Args, problem: &Problem, robot: &Robot) -> anyhow::Result<Self> {
        let plan = pb::PlanRequest {
            problem: Some(problem_to_pb(problem)),
            options: Some(pb::PlanOptions {
                samples: Some(args.samples),
                ..Default::default()
            }),
        };
        let validate = pb::ValidateRequest {
            robot_padding: None,
            problem: Some(problem_to_pb(problem)),
            trajectory: Some(line_trajectory(problem, robot)?),
            tolerances: None,
            segments: vec![],
            ..Default::default()
        };
        Ok(Self { plan, validate })
    }
}

/// Rate limiting: a ticker handing out `rate` permits per second (`None` at rate 0).
fn spawn_ticker(rate: f64, concurrency: usize) -> Option<Permits> {
    if rate > 0.0 {
        let (tx, rx) = async_channel(concurrency);
        let period = Duration::from_secs_f64(1.0 / rate);
        tokio::spawn(async move {
            let mut tick = tokio::time::interval(period);
            tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Burst);
            loop {
                tick.tick().await;
                if tx.send(()).await.is_err() {
                    return;
                }
            }
        });
        Some(rx)
    } else {
        None
    }
}

/// Connects, runs the workers until `total` calls, the duration's end or the ticker's end, and
/// gathers their samples: the samples, the wall time, the end reason and the start time.
async fn drive(
    args: &Args,
    requests: &Requests,
    total: Option<usize>,
) -> anyhow::Result<(Vec<Sample>, Duration, &'static str, SystemTime)> {
    let mut channels = Vec::new();
    for _ in 0..args.connections {
        channels.push(args.client.connect().await?);
    }
    let issued = Arc::new(AtomicUsize::new(0));
    let end = args.duration.map(|d| Instant::now() + d);
    let permits = spawn_ticker(args.rate, args.concurrency);
    let started = SystemTime::now();
    let t0 = Instant::now();
    let mut workers = Vec::new();
    for w in 0..args.concurrency {
        let channel = channels[w % channels.len()].clone();
        let worker = Worker {
            issued: issued.clone(),
            permits: permits.clone(),
            requests: requests.clone(),
            call: args.call,
            timeout: args.timeout,
            total,
            end,
        };
        workers.push(tokio::spawn(worker.run(channel)));
    }
    let mut samples = Vec::new();
    for w in workers {
        samples.extend(w.await?);
    }
    let wall = t0.elapsed();
    let reason = if end.is_some_and(|e| Instant::now() >= e) {
        "timeout"
    } else {
        "normal"
    };
    Ok((samples, wall, reason, started))
}

/// One worker: the shared call count and permits, and what it sends.
struct Worker {
    issued: Arc<AtomicUsize>,
    permits: Option<Permits>,
    requests: Requests,
    call: Call,
    timeout: Duration,
    total: Option<usize>,
    end: Option<Instant>,
}

impl Worker {
    /// Calls over `channel` until the count reaches `total`, the ticker stops or the end passes;
    /// its samples.
    async fn run(self, channel: AuthChannel) -> Vec<Sample> {
        let mut client =
            pb::planner_client::PlannerClient::new(channel).max_decoding_message_size(64 << 20);
        let mut out = Vec::new();
        loop {
            if let Some(n) = self.total
                && self.issued.fetch_add(1, Ordering::SeqCst) >= n
            {
                break;
            }
            if let Some(p) = &self.permits
                && p.lock().await.recv().await.is_none()
            {
                break;
            }
            if self.end.is_some_and(|e| Instant::now() >= e) {
                break;
            }
            out.push(self.call_once(&mut client).await);
        }
        out
    }

    /// One timed call and its outcome.
    async fn call_once(
        &self,
        client: &mut pb::planner_client::PlannerClient<AuthChannel>,
    ) -> Sample {
        let t = Instant::now();
        let result = match self.call {
            Call::Plan => {
                let mut r = tonic::Request::new(self.requests.plan.clone());
                r.set_timeout(self.timeout);
                client.plan(r).await.map(|_| ())
            }
            Call::Validate => {
                let mut r = tonic::Request::new(self.requests.validate.clone());
                r.set_timeout(self.timeout);
                client.validate(r).await.map(|_| ())
            }
        };
        let latency = t.elapsed();
        match result {
            Ok(()) => Sample {
                latency,
                code: tonic::Code::Ok,
                error: None,
            },
            Err(s) => Sample {
                latency,
                code: s.code(),
                error: Some(format!(
                    "rpc error: code = {} desc = {}",
                    go_code_name(s.code()),
                    s.message()
                )),
            },
        }
    }
}

/// A bounded channel whose receiver the workers share.
type Permits = Arc<tokio::sync::Mutex<tokio::sync::mpsc::Receiver<()>>>;

fn async_channel(cap: usize) -> (tokio::sync::mpsc::Sender<()>, Permits) {
    let (tx, rx) = tokio::sync::mpsc::channel(cap.max(1));
    (tx, Arc::new(tokio::sync::Mutex::new(rx)))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn dates_and_percentiles() {
        assert_eq!(rfc3339(UNIX_EPOCH), "1970-01-01T00:00:00Z");
        assert_eq!(
            rfc3339(UNIX_EPOCH + Duration::from_secs(1_700_000_000)),
            "2023-11-14T22:13:20Z"
        );
        let v: Vec<Duration> = (1..=100).map(Duration::from_millis).collect();
        assert_eq!(percentile(&v, 50.0), Duration::from_millis(50));
        assert_eq!(percentile(&v, 99.0), Duration::from_millis(99));
        assert_eq!(percentile(&v, 10.0), Duration::from_millis(10));
    }
}
