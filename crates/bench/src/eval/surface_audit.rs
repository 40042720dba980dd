//! The real-surface audit of a run (`deft eval --surface-audit`): every valid answer's
//! `robot::SurfaceAudit` folded into the run's smallest bounds, where they were, and how many answers
//! went below zero (the meta file's `surface_audit`).

use super::trial::Trial;
use deft_core::robot::{Robot, SurfaceAudit};

/// Bounds below this (m) are recorded by the surface audit; the rest count as "at least this".
pub const SURFACE_AUDIT_BELOW: f64 = 0.02;

/// The real-surface audit over a run's valid answers (valid at 10 s): the smallest lower bounds of the
/// real surfaces' distances (`robot::SurfacePoints`), checked link pairs and floor, at the validator's
/// configurations.
#[derive(Debug, Clone, Default, serde::Serialize)]
pub struct SurfaceSummary {
    pub answers: usize,
    pub configurations: usize,
    /// Answers with a bound below 0 (the real surfaces may touch or overlap there).
    pub self_pair_below_zero: usize,
    pub floor_below_zero: usize,
    /// Answers with a bound below [`SURFACE_AUDIT_BELOW`].
    pub self_pair_below_threshold: usize,
    pub floor_below_threshold: usize,
    pub threshold_m: f64,
    /// The smallest bound and where: `None` when every answer kept at least the threshold.
    pub self_pair_min: Option<SurfaceWorst>,
    pub floor_min: Option<SurfaceWorst>,
    /// Answers with a bound below 0, by checked pair (`link_a+link_b`).
    pub self_pair_below_zero_by_pair: std::collections::BTreeMap<String, usize>,
    /// What a self-collision check on the covering model (instead of the tuned spheres) would see:
    /// answers whose covering spheres of a checked pair overlap, and the deepest overlap.
    pub covering_self_below_zero: usize,
    pub covering_self_min: Option<SurfaceWorst>,
}

/// Where the surface audit's smallest bound was.
#[derive(Debug, Clone, serde::Serialize)]
pub struct SurfaceWorst {
    pub bound_m: f64,
    /// The link (floor) or the two links (a checked pair).
    pub links: Vec<String>,
    pub condition: usize,
    pub pair: usize,
    pub planner: String,
}

impl SurfaceSummary {
    pub(crate) fn add(&mut self, robot: &Robot, t: &Trial, a: &SurfaceAudit) {
        let worst = |bound_m: f64, links: Vec<String>| SurfaceWorst {
            bound_m,
            links,
            condition: t.condition,
            pair: t.pair,
            planner: t.planner.name().to_string(),
        };
        let name = |l: usize| robot.links[l].name.clone();
        self.answers += 1;
        self.configurations += a.configurations;
        self.threshold_m = SURFACE_AUDIT_BELOW;
        if let Some((la, lb, d)) = a.self_pair {
            self.self_pair_below_threshold += 1;
            self.self_pair_below_zero += usize::from(d < 0.0);
            if d < 0.0 {
                *self
                    .self_pair_below_zero_by_pair
                    .entry(format!("{}+{}", name(la), name(lb)))
                    .or_default() += 1;
            }
            if self.self_pair_min.as_ref().is_none_or(|w| d < w.bound_m) {
                self.self_pair_min = Some(worst(d, vec![name(la), name(lb)]));
            }
        }
        if let Some((la, lb, d)) = a.covering_self {
            self.covering_self_below_zero += usize::from(d < 0.0);
            if self
                .covering_self_min
                .as_ref()
                .is_none_or(|w| d < w.bound_m)
            {
                self.covering_self_min = Some(worst(d, vec![name(la), name(lb)]));
            }
        }
        if let Some((l, d)) = a.floor {
            self.floor_below_threshold += 1;
            self.floor_below_zero += usize::from(d < 0.0);
            if self.floor_min.as_ref().is_none_or(|w| d < w.bound_m) {
                self.floor_min = Some(worst(d, vec![name(l)]));
            }
        }
    }
}
