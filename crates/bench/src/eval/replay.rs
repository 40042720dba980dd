//! Replaying recorded trials of `deft eval pairs`. A results line keeps the pair seed, not the
//! trajectory; a trial's condition and pair are drawn again from its seeds ([`draw`]) under the run's
//! options (its meta file: [`RunMeta`]), planned again through the runner's own code paths (the
//! facade planners with the runner's request options and post-processing through
//! `runner::run_deft`, the classical ones through `runner::classical_trial`), judged at 5 s and
//! 10 s as the runner judges, and compared with the recorded line: the success flags, the failed
//! checks and the duration must be equal, or [`Replayed::mismatches`] says what differs. The
//! evaluation is deterministic (per-sample noise seeded by the pair seed, in any batch; RRT-Connect
//! by iterations), so a mismatch means another build, model or option than the run's. `deft eval
//! views` draws the replays ([`select`] picks which).

use super::draw::{self, Pair};
use super::presets;
use super::runner::{self, ConditionSource, EvalConfig, EvalError, Judged, Models, NoProgress};
use super::trial::{EvalPlanner, FIXED_S, SCALED_S, Trial, parse_planners};
use crate::sampling::{FailureDistribution, PairConfig};
use deft_core::embodiment::Embodiment;
use deft_core::problem::Problem;
use deft_core::robot::Robot;
use deft_core::trajectory::Trajectory;
use deft_core::validate::{Report, Validator};
use rayon::prelude::*;
use std::collections::HashMap;
use std::sync::Arc;

/// Why trials cannot be replayed: an input refused by field, or the run itself.
#[derive(Debug, thiserror::Error)]
pub enum ReplayError {
    #[error("{field}: {reason}")]
    Input { field: String, reason: String },
    #[error(transparent)]
    Eval(#[from] EvalError),
}

fn input(field: impl Into<String>, reason: impl Into<String>) -> ReplayError {
    ReplayError::Input {
        field: field.into(),
        reason: reason.into(),
    }
}

/// The duration limit a trial is judged at: 5 s (`success_fixed`) or 10 s (`success_scaled`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Regime {
    Fixed,
    Scaled,
}

impl Regime {
    pub fn name(self) -> &'static str {
        match self {
            Regime::Fixed => "fixed",
            Regime::Scaled => "scaled",
        }
    }

    /// The problem's max duration, s.
    pub fn seconds(self) -> f64 {
        match self {
            Regime::Fixed => FIXED_S,
            Regime::Scaled => SCALED_S,
        }
    }

    /// Whether the recorded trial failed at this limit.
    pub fn failed(self, t: &Trial) -> bool {
        match self {
            Regime::Fixed => !t.success_fixed,
            Regime::Scaled => !t.success_scaled,
        }
    }

    /// The recorded trial's failed checks at this limit.
    pub fn failed_checks(self, t: &Trial) -> &[String] {
        match self {
            Regime::Fixed => &t.failed_checks_fixed,
            Regime::Scaled => &t.failed_checks_scaled,
        }
    }
}

impl std::str::FromStr for Regime {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "fixed" | "5" => Ok(Regime::Fixed),
            "scaled" | "10" => Ok(Regime::Scaled),
            _ => Err(format!("`{s}`: expected fixed (5 s) or scaled (10 s)")),
        }
    }
}

/// The schema of a run's meta file that [`RunMeta`] reads.
pub const META_SCHEMA: &str = "deft-eval/1";

/// What a run's meta file (`<results>.meta.json`) says about how its trials were drawn and planned.
#[derive(Debug, Clone, serde::Deserialize)]
pub struct RunMeta {
    pub schema: String,
    pub seed: u64,
    pub conditions: usize,
    pub pairs: usize,
    pub best_of: usize,
    #[serde(default)]
    pub presets: Option<Vec<String>>,
    #[serde(default)]
    pub steps: Option<usize>,
    #[serde(default)]
    pub scheduler: Option<String>,
    pub model: String,
    #[serde(default)]
    pub nocond_model: Option<String>,
    pub planners: Vec<String>,
    pub failure_distribution: FailureDistribution,
    pub pair_config: serde_json::Value,
}

impl RunMeta {
    /// The meta file's text, checked: its schema, and the pair options this build draws with.
    pub fn parse(text: &str) -> Result<RunMeta, ReplayError> {
        let meta: RunMeta = serde_json::from_str(text).map_err(|e| input("meta", e.to_string()))?;
        if meta.schema != META_SCHEMA {
            return Err(input(
                "meta.schema",
                format!("expected {META_SCHEMA}, got {}", meta.schema),
            ));
        }
        let ours = serde_json::to_value(PairConfig::default())
            .map_err(|e| input("meta.pair_config", e.to_string()))?;
        if meta.pair_config != ours {
            return Err(input(
                "meta.pair_config",
                format!(
                    "{} differs from this build's pair options {ours}: the pairs cannot be drawn again",
                    meta.pair_config
                ),
            ));
        }
        if meta.best_of == 0 || meta.best_of > deft_diffusion::engine::MAX_SAMPLES_PER_REQUEST {
            return Err(input(
                "meta.best_of",
                format!(
                    "{} is not in 1..={}",
                    meta.best_of,
                    deft_diffusion::engine::MAX_SAMPLES_PER_REQUEST
                ),
            ));
        }
        if meta.pairs == 0 || meta.pairs > draw::MAX_PAIRS {
            return Err(input(
                "meta.pairs",
                format!("{} is not in 1..={}", meta.pairs, draw::MAX_PAIRS),
            ));
        }
        parse_planners(&meta.planners.join(","))
            .map_err(|e| input("meta.planners", e.to_string()))?;
        Ok(meta)
    }

    /// The run's options as the runner had them (all shards; times zeroed, no surface audit).
    pub fn config(&self) -> Result<EvalConfig, ReplayError> {
        let source = match &self.presets {
            Some(names) => ConditionSource::Presets(
                presets::parse_list(&names.join(","))
                    .map_err(|e| input("meta.presets", e.to_string()))?,
            ),
            None => ConditionSource::Drawn {
                count: self.conditions,
                distribution: self.failure_distribution,
            },
        };
        Ok(EvalConfig {
            seed: self.seed,
            source,
            pairs: self.pairs,
            planners: parse_planners(&self.planners.join(","))
                .map_err(|e| input("meta.planners", e.to_string()))?,
            best_of: self.best_of,
            pair_config: PairConfig::default(),
            zero_times: true,
            surface: None,
            ..EvalConfig::default()
        })
    }
}

/// Up to `per_cell` failing trials (at `regime`, with a trajectory to look at) of each planner of
/// `planners` per cell (task × failure type × ID/OOD: every row of the report is a union of cells,
/// so each row finds up to `per_cell` of them), one per condition first; in the order of
/// `planners`, then of (condition, pair).
pub fn select(
    trials: &[Trial],
    planners: &[EvalPlanner],
    regime: Regime,
    per_cell: usize,
) -> Vec<Trial> {
    let mut out = Vec::new();
    for &p in planners {
        let failing: Vec<&Trial> = trials
            .iter()
            .filter(|t| t.planner == p && regime.failed(t) && t.duration_s.is_some())
            .collect();
        let mut cells: HashMap<(bool, u8, bool), Vec<&Trial>> = HashMap::new();
        for t in failing {
            let key = (
                t.task == deft_core::problem::Task::Constrained,
                t.failure_type as u8,
                t.ood,
            );
            cells.entry(key).or_default().push(t);
        }
        let mut picked: Vec<&Trial> = cells
            .into_values()
            .flat_map(|c| spread(&c, per_cell))
            .collect();
        picked.sort_by_key(|t| (t.condition, t.pair));
        out.extend(picked.into_iter().cloned());
    }
    out
}

/// Up to `n` of `trials`, one per condition first (in order), then the others.
fn spread<'a>(trials: &[&'a Trial], n: usize) -> Vec<&'a Trial> {
    let mut seen = std::collections::HashSet::new();
    let (mut first, mut rest) = (Vec::new(), Vec::new());
    for &t in trials {
        if seen.insert(t.condition) {
            first.push(t);
        } else {
            rest.push(t);
        }
    }
    first.extend(rest);
    first.truncate(n);
    first
}

/// A trial planned and judged again.
#[derive(Debug, Clone)]
pub struct Replayed {
    /// The recorded line.
    pub trial: Trial,
    pub pair: Pair,
    /// The pair's problem at the replay's regime.
    pub problem: Problem,
    pub trajectory: Option<Trajectory>,
    /// The trajectory's validation at the replay's regime.
    pub report: Option<Report>,
    /// What differs from the recorded line (empty: the trial reproduced).
    pub mismatches: Vec<String>,
    /// |replayed − recorded duration|, s (both present).
    pub duration_diff_s: Option<f64>,
}

impl Replayed {
    pub fn reproduced(&self) -> bool {
        self.mismatches.is_empty()
    }
}

/// The recorded line against the condition drawn again and the new judgement (durations equal within
/// `duration_tolerance` s; 0: exactly).
fn compare(
    t: &Trial,
    c: &draw::Condition,
    pair: &Pair,
    j: &Judged,
    duration_tolerance: f64,
) -> Vec<String> {
    let mut out = Vec::new();
    let mut differ = |field: &str, recorded: String, replayed: String| {
        if recorded != replayed {
            out.push(format!("{field}: recorded {recorded}, replayed {replayed}"));
        }
    };
    differ("task", format!("{:?}", t.task), format!("{:?}", pair.task));
    differ(
        "failure_type",
        t.failure_type.name().into(),
        c.failure.kind.name().into(),
    );
    differ("k_failed", t.k_failed.to_string(), c.k_failed().to_string());
    differ("locked", t.locked.to_string(), c.locked().to_string());
    differ(
        "success_fixed",
        t.success_fixed.to_string(),
        j.success_fixed.to_string(),
    );
    differ(
        "success_scaled",
        t.success_scaled.to_string(),
        j.success_scaled.to_string(),
    );
    differ(
        "failed_checks_fixed",
        format!("{:?}", t.failed_checks_fixed),
        format!("{:?}", j.failed_fixed),
    );
    differ(
        "failed_checks_scaled",
        format!("{:?}", t.failed_checks_scaled),
        format!("{:?}", j.failed_scaled),
    );
    let close = match (t.duration_s, j.duration) {
        (Some(a), Some(b)) => (a - b).abs() <= duration_tolerance,
        (a, b) => a == b,
    };
    if !close {
        differ(
            "duration_s",
            format!("{:?}", t.duration_s),
            format!("{:?}", j.duration),
        );
    }
    out
}

/// Trial `i`'s condition and pair drawn again, its seed checked against the run's.
fn redraw(
    robot: &Robot,
    config: &EvalConfig,
    i: usize,
    t: &Trial,
) -> Result<(draw::Condition, Pair), ReplayError> {
    let at = |f: &str| format!("trials[{i}].{f}");
    t.check()
        .map_err(|e| input(at(e.field), e.reason.clone()))?;
    if t.condition >= config.total_conditions() {
        return Err(input(
            at("condition"),
            format!(
                "{} but the run has {} conditions",
                t.condition,
                config.total_conditions()
            ),
        ));
    }
    if t.pair >= config.pairs {
        return Err(input(
            at("pair"),
            format!(
                "{} but the run has {} pairs per condition",
                t.pair, config.pairs
            ),
        ));
    }
    let c = config.condition(robot, t.condition)?;
    let expected = draw::pair_seed(c.seed, t.pair);
    if t.seed != expected {
        return Err(input(
            at("seed"),
            format!(
                "{} is not pair {} of condition {} of a run with seed {} ({expected}): the meta file is not this run's",
                t.seed, t.pair, t.condition, config.seed
            ),
        ));
    }
    let pair = draw::draw_pair(
        robot,
        c.embodiment(),
        t.condition,
        t.seed,
        &config.pair_config,
    )
    .map_err(|e| input(at("seed"), format!("the pair cannot be drawn again: {e}")))?;
    Ok((c, pair))
}

/// How a replay judges and compares.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ReplayOptions {
    /// The regime each replay is validated at for its view.
    pub regime: Regime,
    /// Largest |replayed − recorded duration| (s) that still reproduces; 0: exactly. The denoiser's
    /// float rounding can depend on which samples share its batch, and the engine's batches depend
    /// on what else is in flight: some models' trials then differ in the last digits.
    pub duration_tolerance: f64,
}

impl ReplayOptions {
    /// Exact comparison at `regime`.
    pub fn exact(regime: Regime) -> Self {
        ReplayOptions {
            regime,
            duration_tolerance: 0.0,
        }
    }
}

/// Plan, judge and compare `trials` again (facade trials together through the engine, classical
/// ones on the rayon pool), each validated at the options' regime for its view.
pub fn replay(
    robot: &Arc<Robot>,
    config: &EvalConfig,
    models: &Models,
    options: ReplayOptions,
    trials: &[Trial],
) -> Result<Vec<Replayed>, ReplayError> {
    if !(options.duration_tolerance.is_finite() && options.duration_tolerance >= 0.0) {
        return Err(input(
            "duration-tolerance",
            format!("{} is not a finite number >= 0", options.duration_tolerance),
        ));
    }
    let drawn: Vec<(draw::Condition, Pair)> = trials
        .iter()
        .enumerate()
        .map(|(i, t)| redraw(robot, config, i, t))
        .collect::<Result<_, _>>()?;
    let pairs: Vec<(Pair, Embodiment)> = drawn.iter().map(|(c, p)| (*p, *c.embodiment())).collect();
    let (models, classical) = runner::eval_planners(robot, models);
    let jobs: Vec<(usize, EvalPlanner)> = trials
        .iter()
        .enumerate()
        .filter(|(_, t)| runner::through_facade(t.planner))
        .map(|(i, t)| (i, t.planner))
        .collect();
    let mut answers: HashMap<usize, Option<Trajectory>> = HashMap::new();
    if !jobs.is_empty() {
        let rt = runner::eval_runtime()?;
        let progress: Arc<dyn runner::Progress> = Arc::new(NoProgress);
        for a in runner::run_deft(&rt, config, &models, &classical, &pairs, jobs, &progress)? {
            answers.insert(a.pair, a.trajectory);
        }
    }
    trials
        .par_iter()
        .enumerate()
        .map(|(i, t)| {
            let (c, pair) = &drawn[i];
            let v = Validator::new(robot);
            let (p5, p10) = runner::problems(pair, c.embodiment())?;
            let trajectory = match answers.get(&i) {
                Some(a) => a.clone(),
                None => {
                    runner::classical_trial(robot, &v, t.planner, pair, &p5, config.rrt_iterations)
                        .0
                }
            };
            let judged = runner::judge(&v, &p5, &p10, trajectory.as_ref(), None);
            let problem = match options.regime {
                Regime::Fixed => p5,
                Regime::Scaled => p10,
            };
            let report = trajectory.as_ref().map(|tr| v.validate(&problem, tr));
            Ok(Replayed {
                trial: t.clone(),
                pair: *pair,
                problem,
                trajectory,
                report,
                mismatches: compare(t, c, pair, &judged, options.duration_tolerance),
                duration_diff_s: t
                    .duration_s
                    .zip(judged.duration)
                    .map(|(a, b)| (a - b).abs()),
            })
        })
        .collect()
}

#[cfg(test)]
mod tests;
