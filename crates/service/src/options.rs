//! A Plan or PlanSequence request's options as the service runs them ([`RequestOptions`]) and their
//! conversion from `PlanOptions` (defaults applied, every field checked).

use super::convert_base::Violations;
use super::error::Violation;
use super::pb;
use deft_classical::ClassicalPlanner;
use deft_core::problem::Scaling;
use deft_planning::{PlannerKind, Strategy};
use std::time::Instant;

/// A Plan or PlanSequence request's options as the service parses them: what the planning
/// pipeline's [`deft_planning::PlanOptions`] takes (the backend builds it from these), plus the
/// service's own: the robot padding and the answer's sample period.
#[derive(Debug, Clone, PartialEq)]
pub struct RequestOptions {
    pub samples: usize,
    pub seed: u64,
    pub steps: Option<usize>,
    pub refine: bool,
    pub fallback: bool,
    pub planner: PlannerKind,
    /// How a `PLANNER_AUTO` request combines the planners.
    pub strategy: Strategy,
    pub deadline: Option<Instant>,
    /// Metres on the covering model's spheres in every planner's and the validation's environment
    /// checks (checked: in [0, `MAX_ROBOT_PADDING`]); `None`: the server's (its robot's) padding.
    pub robot_padding: Option<f64>,
    /// The scaling factors (the request's, or the server's default), checked.
    pub scaling: Scaling,
    /// Resample the answer every this many seconds (checked); `None`: the planner's points.
    pub sample_period: Option<f64>,
}

/// Bounds for the [`RequestOptions`] conversion.
#[derive(Debug, Clone, Copy)]
pub struct OptionsContext {
    /// Most samples per request (the engine's limit).
    pub max_samples: usize,
    /// Most denoising steps (the model's training steps).
    pub max_steps: usize,
    /// Samples when the request does not say.
    pub default_samples: usize,
    /// Scaling factors when the request does not say (`deft serve --max-*-scaling-factor`).
    pub default_scaling: Scaling,
}

impl TryFrom<(Option<pb::PlanOptions>, OptionsContext)> for RequestOptions {
    type Error = Violations;

    /// Unset options take their defaults; an unset seed is drawn here (and returned to the client).
    fn try_from((o, ctx): (Option<pb::PlanOptions>, OptionsContext)) -> Result<Self, Violations> {
        let pb::PlanOptions {
            samples,
            seed,
            steps,
            refine,
            fallback,
            planner,
            strategy,
            robot_padding,
            max_velocity_scaling_factor,
            max_acceleration_scaling_factor,
            max_jerk_scaling_factor,
            sample_period,
        } = o.unwrap_or_default();
        let mut v = Vec::new();
        let scaling = super::convert_scaling::scaling(
            max_velocity_scaling_factor,
            max_acceleration_scaling_factor,
            max_jerk_scaling_factor,
            ctx.default_scaling,
            &mut v,
        );
        let sample_period = super::convert_scaling::sample_period(sample_period, &mut v);
        let samples = samples.map_or(ctx.default_samples, |s| s as usize);
        if samples == 0 || samples > ctx.max_samples {
            v.push(Violation::new(
                "samples",
                format!("is {samples}, must be in 1..={}", ctx.max_samples),
            ));
        }
        let steps = steps.map(|s| s as usize);
        if let Some(s) = steps
            && (s == 0 || s > ctx.max_steps)
        {
            v.push(Violation::new(
                "steps",
                format!(
                    "is {s}, must be in 1..={} (the model's training steps)",
                    ctx.max_steps
                ),
            ));
        }
        let planner = match pb::PlannerChoice::try_from(planner) {
            Ok(pb::PlannerChoice::PlannerAuto) => Some(PlannerKind::Auto),
            Ok(pb::PlannerChoice::PlannerDeft) => Some(PlannerKind::Deft),
            Ok(pb::PlannerChoice::PlannerRrtConnect) => {
                Some(PlannerKind::Classical(ClassicalPlanner::RrtConnect))
            }
            Ok(pb::PlannerChoice::PlannerCartesian) => {
                Some(PlannerKind::Classical(ClassicalPlanner::Cartesian))
            }
            Err(_) => {
                v.push(Violation::new(
                    "planner",
                    format!("unknown value {planner}: expected PLANNER_AUTO (0), PLANNER_DEFT (1), PLANNER_RRT_CONNECT (2) or PLANNER_CARTESIAN (3)"),
                ));
                None
            }
        };
        let strategy = match pb::Strategy::try_from(strategy) {
            Ok(pb::Strategy::Unspecified | pb::Strategy::Cascade) => Some(Strategy::Cascade),
            Ok(pb::Strategy::DeftFirst) => Some(Strategy::DeftFirst),
            Ok(pb::Strategy::Best) => Some(Strategy::Best),
            Err(_) => {
                v.push(Violation::new(
                    "strategy",
                    format!("unknown value {strategy}: expected STRATEGY_CASCADE (1), STRATEGY_DEFT_FIRST (2) or STRATEGY_BEST (3)"),
                ));
                None
            }
        };
        v.extend(super::convert_padding::robot_padding(robot_padding));
        match planner.zip(strategy) {
            Some((planner, strategy)) if v.is_empty() => Ok(RequestOptions {
                robot_padding,
                scaling,
                sample_period,
                samples,
                seed: seed.unwrap_or_else(rand::random),
                steps,
                refine: refine.unwrap_or(true),
                // PLANNER_DEFT is the model only: it falls back only when asked to.
                fallback: fallback.unwrap_or(planner != PlannerKind::Deft),
                planner,
                strategy,
                deadline: None,
            }),
            _ => Err(v),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn unset_options_refine_and_fall_back_and_explicit_false_is_kept() {
        let octx = || OptionsContext {
            max_steps: 100,
            default_samples: 8,
            max_samples: 64,
            default_scaling: deft_core::problem::Scaling::FULL,
        };
        // No options at all, and options without refine/fallback: the service's full planner.
        for o in [None, Some(pb::PlanOptions::default())] {
            let p = RequestOptions::try_from((o, octx())).unwrap();
            assert!(
                p.refine && p.fallback,
                "unset refine/fallback must default to true"
            );
            assert_eq!(p.samples, 8);
            assert_eq!(p.strategy, Strategy::Cascade, "unset strategy: the cascade");
        }
        let o = pb::PlanOptions {
            refine: Some(false),
            fallback: Some(false),
            ..Default::default()
        };
        let p = RequestOptions::try_from((Some(o), octx())).unwrap();
        assert!(!p.refine && !p.fallback);
    }
}
