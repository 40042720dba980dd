//! The run's options ([`EvalConfig`], [`ConditionSource`], [`Models`]), its error, progress reporting
//! and what it did ([`Summary`]).

use crate::eval::draw::{self, Condition, Shard, Skipped};
use crate::eval::presets::Preset;
use crate::eval::surface_audit::SurfaceSummary;
use crate::eval::trial::EvalPlanner;
use crate::sampling::{FailureDistribution, PairConfig};
use deft_core::problem::ProblemError;
use deft_core::robot::{Robot, SurfacePoints};
use deft_planning::{PlanError, Planner};
use std::sync::Arc;

/// Why a run stopped.
#[derive(Debug, thiserror::Error)]
pub enum EvalError {
    #[error("planner {0} needs a model, and none is loaded")]
    NoModel(EvalPlanner),
    #[error("{0}")]
    Config(String),
    #[error("condition {condition}, pair {pair}: {source}")]
    Problem {
        condition: usize,
        pair: usize,
        source: ProblemError,
    },
    #[error("condition {condition}, pair {pair}, {planner}: {source}")]
    Planner {
        condition: usize,
        pair: usize,
        planner: EvalPlanner,
        source: PlanError,
    },
    #[error(transparent)]
    SceneDraw(#[from] crate::eval::scene_pairs::SceneDrawError),
    /// A scene pair's problem the core refuses.
    #[error(transparent)]
    ScenePair(#[from] ProblemError),
    #[error("preset: {0}")]
    Preset(#[from] crate::eval::presets::PresetError),
    #[error("runtime: {0}")]
    Runtime(String),
    #[error("writing results: {0}")]
    Io(#[from] std::io::Error),
}

/// Where the conditions come from.
#[derive(Debug, Clone, PartialEq)]
pub enum ConditionSource {
    /// `count` conditions drawn from the distribution (EVALUATION.md §3).
    Drawn {
        count: usize,
        distribution: FailureDistribution,
    },
    /// Named conditions, one each, in order.
    Presets(Vec<Preset>),
}

/// Options of a run.
#[derive(Debug, Clone)]
pub struct EvalConfig {
    pub seed: u64,
    pub source: ConditionSource,
    /// Pairs per condition (even indices unconstrained, odd constrained).
    pub pairs: usize,
    pub shard: Shard,
    pub planners: Vec<EvalPlanner>,
    /// Samples of `deft_best_of_n`, `deft_refine` and `deft_service`.
    pub best_of: usize,
    pub pair_config: PairConfig,
    /// Conditions per chunk (drawn, planned and written together).
    pub chunk: usize,
    /// DEFT requests in flight at once (the engine's queue must hold them).
    pub max_in_flight: usize,
    /// RRT-Connect iteration budget of the baseline (no wall-time budget, so results reproduce).
    pub rrt_iterations: usize,
    /// Write `planning_time_s` = 0 so that runs are byte-identical (tests, reproducibility checks).
    pub zero_times: bool,
    /// Measure every valid answer's real-surface bounds with these points
    /// (`--surface-audit`); the smallest are in [`Summary::surface`].
    pub surface: Option<Arc<SurfacePoints>>,
}

impl Default for EvalConfig {
    fn default() -> Self {
        EvalConfig {
            seed: 1,
            source: ConditionSource::Drawn {
                count: 300,
                distribution: FailureDistribution::default(),
            },
            pairs: 10,
            shard: Shard::default(),
            planners: EvalPlanner::PAIRS.to_vec(),
            best_of: 8,
            pair_config: PairConfig::default(),
            chunk: 16,
            max_in_flight: 128,
            rrt_iterations: 20_000,
            zero_times: false,
            surface: None,
        }
    }
}

impl EvalConfig {
    /// Total conditions of the run (all shards).
    pub fn total_conditions(&self) -> usize {
        match &self.source {
            ConditionSource::Drawn { count, .. } => *count,
            ConditionSource::Presets(p) => p.len(),
        }
    }

    /// This shard's conditions (global indices).
    pub fn condition_range(&self) -> std::ops::Range<usize> {
        draw::shard_range(self.total_conditions(), self.shard.index, self.shard.count)
    }

    /// Condition `index` (global).
    pub fn condition(&self, robot: &Robot, index: usize) -> Result<Condition, EvalError> {
        match &self.source {
            ConditionSource::Drawn { distribution, .. } => Ok(draw::draw_condition(
                &robot.limits,
                distribution,
                self.seed,
                index,
            )),
            ConditionSource::Presets(list) => {
                let p = list.get(index).ok_or_else(|| {
                    EvalError::Config(format!("condition {index}: no such preset"))
                })?;
                Ok(Condition {
                    index,
                    seed: draw::preset_seed(self.seed, p.name),
                    failure: p.condition(&robot.limits)?,
                    preset: Some(p.name),
                })
            }
        }
    }

    /// Samples a trial of `p` may draw (`deft_cascade` writes those it drew, 0 when its classical
    /// stage answered).
    pub(crate) fn samples_of(&self, p: EvalPlanner) -> usize {
        match p {
            EvalPlanner::DeftBestOfN
            | EvalPlanner::DeftRefine
            | EvalPlanner::DeftService
            | EvalPlanner::DeftCascade => self.best_of,
            _ => 1,
        }
    }
}

/// The DEFT planners (each wraps the shared engine of its model).
#[derive(Clone, Default)]
pub struct Models {
    /// The shipped model: `deft`, `deft_best_of_n`, `deft_refine`.
    pub deft: Option<Planner>,
    /// The ablation model: `deft_nocond`.
    pub nocond: Option<Planner>,
}

/// Progress reporting (the CLI's bar).
pub trait Progress: Send + Sync {
    /// The number of trials expected (updated as pairs are drawn).
    fn set_total(&self, total: u64);
    /// `n` more trials done.
    fn inc(&self, n: u64);
}

/// No progress reporting.
pub struct NoProgress;

impl Progress for NoProgress {
    fn set_total(&self, _: u64) {}
    fn inc(&self, _: u64) {}
}

/// What a run did (for the meta file).
#[derive(Debug, Clone, Default, serde::Serialize)]
pub struct Summary {
    pub conditions: Vec<usize>,
    pub trials: usize,
    pub trials_by_planner: std::collections::BTreeMap<String, usize>,
    pub pairs_drawn: usize,
    /// Conditions infeasible for constrained motion (no first constrained pair found).
    pub infeasible_constrained: Vec<usize>,
    /// Pairs not drawn (the infeasible conditions' first constrained pair included).
    pub skipped: Vec<Skipped>,
    pub certified_pairs: usize,
    pub constrained_pairs: usize,
    pub ood_conditions: usize,
    pub wall_time_s: f64,
    /// The real-surface audit of the valid answers (`None` without [`EvalConfig::surface`]).
    pub surface: Option<SurfaceSummary>,
}
