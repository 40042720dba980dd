//! `deft bench-timing`: how fast and how executable the service's timing is. On the
//! evaluation's seeded draws (both tasks, 5 s), the classical planner's path is post-processed as a
//! Plan answer is, then timed three ways:
//!
//! - **now**: the jerk-limited time-optimal timing of the service (`postprocess::time_path`);
//! - **before**: the acceleration-limited time-optimal timing stretched by the old fixed slack
//!   (`min(1.25, max_duration / T)`), sampled at 64 uniform points with derivatives from the samples;
//! - **references**: the acceleration-limited time optimum of the same blended path (`T_acc`, a lower
//!   bound of every jerk-limited timing of it) and, for straight answers, the jerk-limited optimum
//!   along the line in closed form (the 7-phase S-curve of the path parameter under the tightest
//!   joint's velocity, acceleration and jerk: what Ruckig computes for a synchronised straight move;
//!   independent of the phase-plane code).
//!
//! Each timing is interpolated as a trajectory controller does (quintic through positions,
//! velocities and accelerations) and sampled at 1 kHz: the worst acceleration and jerk as fractions
//! of the limits. JSON on stdout (and `--out`).

use anyhow::Context;
use deft_bench::eval::draw::{draw_condition, draw_pairs};
use deft_bench::sampling::{FailureDistribution, PairConfig};
use deft_core::robot::{CollisionWorld, DOF, NominalLimits};
use deft_core::trajectory::Trajectory;
use deft_core::trajectory::timing::{self, JointLimits, RetimeOptions};
use deft_core::validate::Validator;
use deft_core::{Problem, Robot, Task};
use deft_planning::postprocess::{PostOptions, prepare_path, time_path};
use deft_planning::{BaselineConfig, plan_baseline};
use std::path::PathBuf;
use std::process::ExitCode;
use std::time::Instant;

#[derive(clap::Args, Debug)]
pub struct Args {
    /// Global seed of the draws (`deft eval --seed`).
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Pairs per condition (`deft eval --pairs`; even unconstrained, odd constrained).
    #[arg(long, default_value_t = 10)]
    pub pairs: usize,
    /// Problems timed: the first ones of conditions 0, 1, …
    #[arg(long, default_value_t = 200)]
    pub problems: usize,
    /// max_duration of the problems, s.
    #[arg(long, default_value_t = 5.0)]
    pub max_duration: f64,
    /// Also write the JSON here.
    #[arg(long)]
    pub out: Option<PathBuf>,
}

/// The old fixed slack.
const OLD_SLACK: f64 = 1.25;

/// Rest-to-rest jerk-limited time optimum of a distance `d` under `v`, `a`, `j` (the 7-phase
/// S-curve; Biagiotti & Melchiorri, Trajectory Planning for Automatic Machines and Robots, §3.4).
pub fn s_curve_duration(d: f64, v: f64, a: f64, j: f64) -> f64 {
    if d <= 0.0 {
        return 0.0;
    }
    // Acceleration phase to the cruise speed v.
    let ta = if v * j >= a * a {
        a / j + v / a
    } else {
        2.0 * (v / j).sqrt()
    };
    if d / v >= ta {
        // A cruise at v: T = Ta + d/v.
        return ta + d / v;
    }
    // No cruise: the peak speed is lower. With the acceleration limit reached: d = a·(Ta − Tj)·Ta.
    let tj = a / j;
    let ta = 0.5 * tj + (0.25 * tj * tj + d / a).sqrt();
    if ta >= 2.0 * tj {
        return 2.0 * ta;
    }
    // Not even the acceleration limit: a triangular acceleration, d = 2·j·Tj³.
    4.0 * (d / (2.0 * j)).cbrt()
}

/// The jerk-limited optimum along the straight segment `a → b` under `limits`.
fn straight_optimum(a: &deft_core::Joints, b: &deft_core::Joints, limits: &JointLimits) -> f64 {
    let (mut v, mut acc, mut jk) = (f64::INFINITY, f64::INFINITY, f64::INFINITY);
    for i in 0..DOF {
        let d = (b[i] - a[i]).abs();
        if d > 1e-12 {
            let side = if b[i] > a[i] {
                limits.qd_max[i]
            } else {
                -limits.qd_min[i]
            };
            v = v.min(side / d);
            acc = acc.min(limits.qdd_max[i] / d);
            jk = jk.min(limits.jerk_max[i] / d);
        }
    }
    s_curve_duration(1.0, v, acc, jk)
}

/// Worst acceleration and jerk of the controller's 1 kHz interpolation, as fractions of `limits`.
fn worst_ratios(t: &Trajectory, limits: &NominalLimits) -> (f64, f64) {
    deft_core::trajectory::interp::worst_ratios(t, &limits.qdd_max, &limits.jerk_max)
}

fn quantiles(mut xs: Vec<f64>) -> serde_json::Value {
    if xs.is_empty() {
        return serde_json::Value::Null;
    }
    xs.sort_by(f64::total_cmp);
    let q = |p: f64| xs[((xs.len() - 1) as f64 * p).round() as usize];
    serde_json::json!({
        "n": xs.len(),
        "min": xs[0],
        "p25": q(0.25),
        "median": q(0.5),
        "p75": q(0.75),
        "p95": q(0.95),
        "max": xs[xs.len() - 1],
    })
}

pub fn run(args: Args) -> anyhow::Result<ExitCode> {
    let robot = Robot::panda()?;
    let validator = Validator::new(&robot);
    let world = CollisionWorld::new(&robot);
    let problems = draw_problems(&robot, &args);
    let mut acc = Accumulated::default();
    let started = Instant::now();
    for (k, p) in problems.iter().enumerate() {
        if k % 50 == 0 {
            eprintln!(
                "bench-timing: {k}/{} problems ({:.0} s)",
                problems.len(),
                started.elapsed().as_secs_f64()
            );
        }
        time_problem(&robot, &validator, &world, p, &mut acc);
    }
    let summary = summary(&args, problems.len(), acc.series, &acc.rows);
    let out = serde_json::json!({ "summary": summary, "rows": acc.rows });
    let text = serde_json::to_string_pretty(&summary)?;
    println!("{text}");
    if let Some(path) = &args.out {
        if let Some(dir) = path.parent() {
            std::fs::create_dir_all(dir).ok();
        }
        std::fs::write(path, serde_json::to_string_pretty(&out)?)
            .with_context(|| format!("writing {}", path.display()))?;
    }
    Ok(ExitCode::SUCCESS)
}

/// The evaluation's draws: conditions 0, 1, … of `--seed`, `--pairs` pairs each, until
/// `--problems` problems.
fn draw_problems(robot: &Robot, args: &Args) -> Vec<Problem> {
    let dist = FailureDistribution::default();
    let mut problems: Vec<Problem> = Vec::with_capacity(args.problems);
    let mut index = 0;
    while problems.len() < args.problems && index < 100_000 {
        let c = draw_condition(&robot.limits, &dist, args.seed, index);
        for pair in draw_pairs(robot, &c, args.pairs, &PairConfig::default()).pairs {
            if let Ok(p) = Problem::new(
                pair.start,
                pair.goal,
                *c.embodiment(),
                pair.task,
                args.max_duration,
            ) && problems.len() < args.problems
            {
                problems.push(p);
            }
        }
        index += 1;
    }
    problems
}

/// The per-problem numbers the summary takes quantiles of, in the order problems were timed.
#[derive(Default)]
struct Series {
    ratio_before: Vec<f64>,
    ratio_acc: Vec<f64>,
    ratio_straight: Vec<f64>,
    acc_now: Vec<f64>,
    jerk_now: Vec<f64>,
    acc_before: Vec<f64>,
    jerk_before: Vec<f64>,
    points: Vec<f64>,
    micros: Vec<f64>,
    timed: usize,
    valid: usize,
    before_over: usize,
}

/// What the timed problems gave: their rows and the series of the summary.
#[derive(Default)]
struct Accumulated {
    rows: Vec<serde_json::Value>,
    series: Series,
}

/// Plans `p` with the classical planner, post-processes the path as a Plan answer is and times it
/// now, before and at the references; a row and the series' entries when every step succeeds.
fn time_problem(
    robot: &Robot,
    validator: &Validator,
    world: &CollisionWorld<'_>,
    p: &Problem,
    acc: &mut Accumulated,
) {
    let post = PostOptions {
        n_points: Some(64),
        ..PostOptions::default()
    };
    let s = &mut acc.series;
    let Ok(plan) = plan_baseline(world, p, &BaselineConfig::default()) else {
        return;
    };
    let path = prepare_path(world, p, &plan.path, &post);
    let t0 = Instant::now();
    let Ok(now) = time_path(world, p, &path, 64) else {
        return;
    };
    s.micros.push(t0.elapsed().as_secs_f64() * 1e6);
    // The acceleration-limited optimum of the same blended path (no jerk limit).
    let limits = JointLimits::for_problem(p, &robot.limits);
    let acc_only = JointLimits::new(limits.qd_min, limits.qd_max, limits.qdd_max);
    let opts = RetimeOptions {
        n_points: Some(64),
        ..RetimeOptions::default()
    };
    let Ok(t_acc) = timing::retime_time_optimal(&path, &acc_only, &opts) else {
        return;
    };
    s.timed += 1;
    let d_acc = t_acc.duration();
    // min then max, not clamp: a NaN ratio gives the slack (clamp would pass the NaN on).
    #[allow(clippy::manual_clamp)]
    let factor = (p.max_duration / d_acc).min(OLD_SLACK).max(1.0);
    let before = timing::scale_uniform(&t_acc, factor * (1.0 - 1e-9));
    let report = validator.validate(p, &now);
    s.valid += report.valid as usize;
    let (wa, wj) = worst_ratios(&now, &robot.limits);
    let (ba, bj) = worst_ratios(&before, &robot.limits);
    s.before_over += (ba > 1.01 || bj > 1.01) as usize;
    s.acc_now.push(wa);
    s.jerk_now.push(wj);
    s.acc_before.push(ba);
    s.jerk_before.push(bj);
    s.points.push(now.len() as f64);
    s.ratio_before.push(now.duration() / before.duration());
    s.ratio_acc.push(now.duration() / d_acc);
    let straight = (path.len() == 2).then(|| straight_optimum(&path[0], &path[1], &limits));
    if let Some(st) = straight {
        s.ratio_straight.push(now.duration() / st);
    }
    acc.rows.push(serde_json::json!({
        "task": p.task.name(),
        "planner": plan.planner.to_string(),
        "path_waypoints": path.len(),
        "duration_now": now.duration(),
        "duration_before": before.duration(),
        "acc_limited_optimum": d_acc,
        "straight_jerk_limited_optimum": straight,
        "points": now.len(),
        "valid": report.valid,
        "worst_acceleration_ratio": wa,
        "worst_jerk_ratio": wj,
        "before_worst_acceleration_ratio": ba,
        "before_worst_jerk_ratio": bj,
    }));
}

/// The summary: counts and the quantiles of each series (now over before also per task).
fn summary(
    args: &Args,
    problems: usize,
    s: Series,
    rows: &[serde_json::Value],
) -> serde_json::Value {
    let by_task = |task: Task| {
        let r: Vec<f64> = rows
            .iter()
            .filter(|r| r["task"] == task.name())
            .map(|r| {
                r["duration_now"].as_f64().unwrap_or(0.0)
                    / r["duration_before"].as_f64().unwrap_or(1.0)
            })
            .collect();
        quantiles(r)
    };
    serde_json::json!({
        "problems": problems,
        "timed": s.timed,
        "valid": s.valid,
        "now_over_before": quantiles(s.ratio_before),
        "now_over_before_unconstrained": by_task(Task::Unconstrained),
        "now_over_before_constrained": by_task(Task::Constrained),
        "now_over_acceleration_limited_optimum": quantiles(s.ratio_acc),
        "now_over_straight_jerk_limited_optimum": quantiles(s.ratio_straight),
        "worst_acceleration_ratio_now": quantiles(s.acc_now),
        "worst_jerk_ratio_now": quantiles(s.jerk_now),
        "worst_acceleration_ratio_before": quantiles(s.acc_before),
        "worst_jerk_ratio_before": quantiles(s.jerk_before),
        "before_over_a_limit": s.before_over,
        "points_now": quantiles(s.points),
        "time_path_microseconds": quantiles(s.micros),
        "seed": args.seed,
        "max_duration": args.max_duration,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_s_curve_matches_its_three_regimes() {
        // Cruise: T = Ta + d/v with Ta = a/j + v/a.
        let t = s_curve_duration(10.0, 1.0, 2.0, 10.0);
        assert!((t - (0.2 + 0.5 + 10.0)).abs() < 1e-12, "{t}");
        // No cruise, acceleration limit reached: d = a(Ta − Tj)Ta, T = 2Ta.
        let (a, j) = (2.0, 10.0);
        let t = s_curve_duration(0.5, 100.0, a, j);
        let ta = t / 2.0;
        assert!((a * (ta - a / j) * ta - 0.5).abs() < 1e-12);
        // Pure jerk: d = 2 j Tj³, T = 4 Tj.
        let t = s_curve_duration(1e-4, 100.0, 100.0, 10.0);
        let tj = t / 4.0;
        assert!((2.0 * 10.0 * tj * tj * tj - 1e-4).abs() < 1e-15);
    }
}
