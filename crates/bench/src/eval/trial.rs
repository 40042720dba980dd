//! One trial = one planner on one start–goal pair, validated in both duration regimes: a line of the
//! results JSONL exactly as `docs/results-format.md` says (field order included). [`Trial::check`]
//! applies the rules the report's loader (`eval/deft_report/loader.py`) enforces on one line.

use crate::sampling::FailureType;
use deft_core::names::NameError;
use deft_core::problem::Task;
use serde::{Deserialize, Serialize};

/// The evaluation arms: the planners of EVALUATION.md §6 that `deft eval pairs` runs ([`Self::PAIRS`],
/// in report order, the derived order) and the scene benchmark's ([`Self::SCENES`], in its report
/// order; [`super::scenes`]). The serialised name is the `planner` of a results line.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum EvalPlanner {
    /// The raw model: one sample, no refinement, no fallback. In the scene benchmark: best of N with
    /// refinement and the scene-aware post-processing (shortcut, refinement and retiming checked
    /// against the scene), no fallback (`deft_refine`'s options in the scene).
    Deft,
    /// Best of N samples, no refinement, no fallback.
    DeftBestOfN,
    /// Best of N samples with refinement of constrained samples, no fallback.
    DeftRefine,
    /// What the service answers with `STRATEGY_DEFT_FIRST` (`planner: AUTO`; the default before the
    /// cascade): `deft_refine`, then the classical
    /// fallback (RRT-Connect / Cartesian, time-optimal or minimum-jerk timing) when no sample is valid.
    DeftService,
    /// What the service answers by default (`planner: AUTO`, `STRATEGY_CASCADE`, through the
    /// `planning::Planner` facade): `classical_service`'s planner first, DEFT (adaptive, refinement)
    /// only when that answer is not valid, then the better of the two.
    DeftCascade,
    /// The ablation model (ξ and τ zeroed in training) as `deft`: one sample, no refinement.
    DeftNocond,
    /// The paper's baseline: RRT-Connect / Cartesian line under ξ, minimum-jerk timing.
    Baseline,
    /// The strongest classical pipeline: the service's classical planner for the task (RRT-Connect /
    /// Cartesian under ξ, through the `planning::Planner` facade) with the service's post-processing
    /// (time-optimal retiming with refinement, or minimum jerk) and its one selection rule.
    ClassicalService,
    /// The trivial baseline: the joint-space straight line (unconstrained) or the Cartesian line
    /// (constrained), minimum-jerk timing.
    StraightLine,
    /// The scene benchmark's `deft` with `WorldGuide` at the run's scale: every denoising step's x̂0
    /// pushed out of the scene, the arm's own links and the floor.
    DeftGuided,
}

impl EvalPlanner {
    /// The arms of `deft eval pairs`, in report order.
    pub const PAIRS: [EvalPlanner; 9] = [
        EvalPlanner::Deft,
        EvalPlanner::DeftBestOfN,
        EvalPlanner::DeftRefine,
        EvalPlanner::DeftService,
        EvalPlanner::DeftCascade,
        EvalPlanner::DeftNocond,
        EvalPlanner::Baseline,
        EvalPlanner::ClassicalService,
        EvalPlanner::StraightLine,
    ];

    /// The arms of the scene benchmark, in its report order.
    pub const SCENES: [EvalPlanner; 4] = [
        EvalPlanner::Deft,
        EvalPlanner::DeftGuided,
        EvalPlanner::ClassicalService,
        EvalPlanner::DeftCascade,
    ];

    pub fn name(self) -> &'static str {
        match self {
            EvalPlanner::Deft => "deft",
            EvalPlanner::DeftBestOfN => "deft_best_of_n",
            EvalPlanner::DeftRefine => "deft_refine",
            EvalPlanner::DeftService => "deft_service",
            EvalPlanner::DeftCascade => "deft_cascade",
            EvalPlanner::DeftNocond => "deft_nocond",
            EvalPlanner::Baseline => "baseline",
            EvalPlanner::ClassicalService => "classical_service",
            EvalPlanner::StraightLine => "straight_line",
            EvalPlanner::DeftGuided => "deft_guided",
        }
    }

    /// Whether it runs a diffusion model.
    pub fn is_deft(self) -> bool {
        matches!(
            self,
            EvalPlanner::Deft
                | EvalPlanner::DeftBestOfN
                | EvalPlanner::DeftRefine
                | EvalPlanner::DeftService
                | EvalPlanner::DeftCascade
                | EvalPlanner::DeftNocond
                | EvalPlanner::DeftGuided
        )
    }

    /// Whether it runs through the `planning::Planner` facade as the service does (its RRT-Connect has
    /// the service's wall-time budget, so its trials need not reproduce byte for byte under load).
    pub fn is_service(self) -> bool {
        matches!(
            self,
            EvalPlanner::DeftService | EvalPlanner::DeftCascade | EvalPlanner::ClassicalService
        )
    }
}

impl std::str::FromStr for EvalPlanner {
    type Err = NameError;
    /// An arm of `deft eval pairs` by name.
    fn from_str(s: &str) -> Result<Self, NameError> {
        EvalPlanner::PAIRS
            .into_iter()
            .find(|p| p.name() == s)
            .ok_or_else(|| {
                NameError::unknown(
                    "planner",
                    s,
                    format!("one of {}", EvalPlanner::PAIRS.map(|p| p.name()).join(", ")),
                )
            })
    }
}

impl std::fmt::Display for EvalPlanner {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

/// Parse `deft,baseline,…` (or `all`), keeping report order and dropping repeats.
pub fn parse_planners(s: &str) -> Result<Vec<EvalPlanner>, NameError> {
    if s.trim() == "all" {
        return Ok(EvalPlanner::PAIRS.to_vec());
    }
    let mut v: Vec<EvalPlanner> = s
        .split(',')
        .map(str::trim)
        .filter(|t| !t.is_empty())
        .map(str::parse)
        .collect::<Result<_, _>>()?;
    if v.is_empty() {
        return Err(NameError::NoneGiven { what: "planner" });
    }
    v.sort();
    v.dedup();
    Ok(v)
}

/// The name a trial gives when the planner returned no trajectory at all (it gave up: search
/// budget, IK failure along the line, …); not a validator check.
pub const NO_TRAJECTORY: &str = "no_trajectory";

/// The fixed and scaled duration limits (EVALUATION.md §2), s.
pub const FIXED_S: f64 = 5.0;
pub const SCALED_S: f64 = 10.0;

/// One line of the results file.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Trial {
    pub condition: usize,
    pub pair: usize,
    pub seed: u64,
    pub planner: EvalPlanner,
    pub task: Task,
    pub failure_type: FailureType,
    pub k_failed: usize,
    pub locked: usize,
    pub ood: bool,
    pub mahalanobis: f64,
    pub knn: f64,
    pub certified: Option<bool>,
    pub success_fixed: bool,
    pub success_scaled: bool,
    pub failed_checks_fixed: Vec<String>,
    pub failed_checks_scaled: Vec<String>,
    pub planning_time_s: f64,
    pub duration_s: Option<f64>,
    pub samples: usize,
}

/// A trial that breaks the format; names the field.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("field '{field}': {reason}")]
pub struct TrialError {
    pub field: &'static str,
    pub reason: String,
}

fn err(field: &'static str, reason: impl Into<String>) -> Result<(), TrialError> {
    Err(TrialError {
        field,
        reason: reason.into(),
    })
}

fn finite_nonneg(field: &'static str, v: f64) -> Result<(), TrialError> {
    if !(v.is_finite() && v >= 0.0) {
        return err(field, format!("expected a finite number >= 0, got {v}"));
    }
    Ok(())
}

fn checks(field: &'static str, v: &[String]) -> Result<(), TrialError> {
    if v.iter().any(String::is_empty) {
        return err(field, "an empty check name");
    }
    let mut s = v.to_vec();
    s.sort();
    s.dedup();
    if s.len() != v.len() {
        return err(field, format!("lists a check twice: {v:?}"));
    }
    Ok(())
}

impl Trial {
    /// The loader's rules for one line (`eval/deft_report/loader.py::parse_record`).
    pub fn check(&self) -> Result<(), TrialError> {
        if !EvalPlanner::PAIRS.contains(&self.planner) {
            return err(
                "planner",
                format!("`{}` is not an arm of deft eval pairs", self.planner),
            );
        }
        if !(1..=7).contains(&self.k_failed) {
            return err("k_failed", format!("expected 1..7, got {}", self.k_failed));
        }
        if self.locked > self.k_failed {
            return err(
                "locked",
                format!(
                    "{} locked joints but only {} failed",
                    self.locked, self.k_failed
                ),
            );
        }
        if self.locked > 0 && self.failure_type == FailureType::Velocity {
            return err("locked", "locked joints on a velocity-only failure");
        }
        finite_nonneg("mahalanobis", self.mahalanobis)?;
        finite_nonneg("knn", self.knn)?;
        match (self.task, self.certified) {
            (Task::Constrained, None) => return err("certified", "null on a constrained pair"),
            (Task::Unconstrained, Some(_)) => {
                return err("certified", "set on an unconstrained pair");
            }
            _ => {}
        }
        checks("failed_checks_fixed", &self.failed_checks_fixed)?;
        checks("failed_checks_scaled", &self.failed_checks_scaled)?;
        for (field, ok, list) in [
            (
                "failed_checks_fixed",
                self.success_fixed,
                &self.failed_checks_fixed,
            ),
            (
                "failed_checks_scaled",
                self.success_scaled,
                &self.failed_checks_scaled,
            ),
        ] {
            if ok != list.is_empty() {
                return err(
                    field,
                    format!("success is {ok} but the checks are {list:?}"),
                );
            }
        }
        if self.success_fixed && !self.success_scaled {
            return err("success_scaled", "false although success_fixed is true");
        }
        if let Some(extra) = self
            .failed_checks_scaled
            .iter()
            .find(|c| !self.failed_checks_fixed.contains(c))
        {
            return err(
                "failed_checks_scaled",
                format!("names {extra}, which passed at 5 s"),
            );
        }
        finite_nonneg("planning_time_s", self.planning_time_s)?;
        match self.duration_s {
            None if self.success_fixed || self.success_scaled => {
                return err("duration_s", "null but the trial is marked successful");
            }
            Some(d) => {
                finite_nonneg("duration_s", d)?;
                if self.success_fixed && d > FIXED_S + 1e-6 {
                    return err("duration_s", format!("{d} s but success_fixed"));
                }
                if self.success_scaled && d > SCALED_S + 1e-6 {
                    return err("duration_s", format!("{d} s but success_scaled"));
                }
            }
            None => {}
        }
        // The cascade draws no sample where its classical stage answers.
        let least = usize::from(self.planner != EvalPlanner::DeftCascade);
        if self.samples < least || (!self.planner.is_deft() && self.samples != 1) {
            return err(
                "samples",
                format!("{} for planner {}", self.samples, self.planner),
            );
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn ok() -> Trial {
        Trial {
            condition: 0,
            pair: 1,
            seed: 42,
            planner: EvalPlanner::Baseline,
            task: Task::Constrained,
            failure_type: FailureType::Angle,
            k_failed: 2,
            locked: 1,
            ood: false,
            mahalanobis: 3.0,
            knn: 0.5,
            certified: Some(true),
            success_fixed: false,
            success_scaled: true,
            failed_checks_fixed: vec!["duration".into()],
            failed_checks_scaled: vec![],
            planning_time_s: 0.001,
            duration_s: Some(7.0),
            samples: 1,
        }
    }

    #[test]
    fn serializes_in_the_format_order() {
        let line = serde_json::to_string(&ok()).unwrap();
        assert!(line.starts_with(r#"{"condition":0,"pair":1,"seed":42,"planner":"baseline","task":"constrained","failure_type":"angle""#), "{line}");
        assert!(line.ends_with(r#""planning_time_s":0.001,"duration_s":7.0,"samples":1}"#));
        let back: Trial = serde_json::from_str(&line).unwrap();
        assert_eq!(back, ok());
    }

    #[test]
    fn the_loader_rules_reject_what_the_loader_rejects() {
        ok().check().unwrap();
        // Only the cascade may write 0 samples (its classical stage answered).
        let cascade = Trial {
            planner: EvalPlanner::DeftCascade,
            samples: 0,
            ..ok()
        };
        cascade.check().unwrap();
        type Mutation = Box<dyn Fn(&mut Trial)>;
        let cases: Vec<(&str, Mutation)> = vec![
            ("certified", Box::new(|t| t.certified = None)),
            (
                "certified",
                Box::new(|t| {
                    t.task = Task::Unconstrained;
                }),
            ),
            (
                "failed_checks_scaled",
                Box::new(|t| t.success_scaled = false),
            ),
            (
                "success_scaled",
                Box::new(|t| {
                    t.success_fixed = true;
                    t.failed_checks_fixed.clear();
                    t.success_scaled = false;
                    t.failed_checks_scaled = vec!["x".into()];
                }),
            ),
            (
                "failed_checks_scaled",
                Box::new(|t| {
                    t.success_scaled = false;
                    t.failed_checks_scaled = vec!["floor".into()];
                }),
            ),
            ("duration_s", Box::new(|t| t.duration_s = Some(10.5))),
            ("duration_s", Box::new(|t| t.duration_s = None)),
            ("samples", Box::new(|t| t.samples = 8)),
            (
                "samples",
                Box::new(|t| {
                    t.planner = EvalPlanner::DeftService;
                    t.samples = 0;
                }),
            ),
            (
                "locked",
                Box::new(|t| t.failure_type = FailureType::Velocity),
            ),
            ("k_failed", Box::new(|t| t.k_failed = 0)),
            ("knn", Box::new(|t| t.knn = f64::NAN)),
        ];
        for (field, f) in cases {
            let mut t = ok();
            f(&mut t);
            assert_eq!(t.check().unwrap_err().field, field, "{t:?}");
        }
    }

    #[test]
    fn planner_lists_parse_in_report_order() {
        assert_eq!(
            parse_planners("straight_line, deft,baseline,deft").unwrap(),
            [
                EvalPlanner::Deft,
                EvalPlanner::Baseline,
                EvalPlanner::StraightLine
            ]
        );
        assert_eq!(parse_planners("all").unwrap().len(), 9);
        assert_eq!(
            parse_planners("classical_service,deft_cascade,baseline").unwrap(),
            [
                EvalPlanner::DeftCascade,
                EvalPlanner::Baseline,
                EvalPlanner::ClassicalService
            ]
        );
        assert!(EvalPlanner::DeftCascade.is_deft() && !EvalPlanner::ClassicalService.is_deft());
        assert!(
            parse_planners("deft,rrt")
                .unwrap_err()
                .to_string()
                .contains("rrt")
        );
    }
}
