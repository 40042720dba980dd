//! The lanes for the validator's full report: which configurations of a batch are beyond each robot
//! check's running worst, so that the sweep can skip those scalar queries (`validate/sweep.rs`). The
//! same layers as [`LaneModel::decide`], asked against a threshold instead of contact.

use super::trees::{apart_by, tree_above, trees_apart};
use super::{
    DOF, Joints, LANES, LaneFrame, LaneModel, MARGIN, MAX_LINKS, SCRATCH, Scratch, dist2,
    lanes_mask,
};
use wide::f32x8;

/// The thresholds of the validator's report sweep ([`LaneModel::beyond`]), m: its running worst of the
/// tuned-sphere self distance, of the real-surface self bound (capped at its reporting range) and of the
/// floor clearance.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct Gaps {
    pub self_spheres: f64,
    pub surface: f64,
    pub floor: f64,
}

/// The configurations the lanes prove at or beyond each threshold of [`Gaps`] by more than [`MARGIN`]:
/// bit k for configuration k. The scalar query of that check, asked for a value below the threshold,
/// would find none for them.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub(crate) struct Beyond {
    pub self_spheres: u32,
    pub surface: u32,
    pub floor: u32,
}

/// A threshold as the lanes use it: `None` when it is too large (or not finite) to prove in `f32`.
fn lane_gap(g: f64) -> Option<f32> {
    (g.is_finite() && g.abs() < 1e3).then_some(g as f32)
}

impl LaneModel {
    /// Which of up to [`LANES`] configurations are beyond each of `gaps` ([`Beyond`]): what the
    /// validator's report sweep may skip, a running worst being something a configuration beyond it
    /// cannot change. `padding` and `floor_surface` as for [`LaneModel::decide`].
    pub(crate) fn beyond(
        &self,
        qs: &[Joints],
        padding: f64,
        floor_surface: bool,
        gaps: Gaps,
    ) -> Beyond {
        debug_assert!(!qs.is_empty() && qs.len() <= LANES);
        let valid = lanes_mask(qs.len());
        let frames = self.frames(qs);
        let floor = lane_gap(gaps.floor)
            .map_or(0, |g| self.floor_beyond(&frames, padding, floor_surface, g));
        let (self_spheres, surface) = SCRATCH.with_borrow_mut(|scratch| {
            scratch.fit(self);
            self.pairs_beyond(&frames, valid, scratch, gaps)
        });
        Beyond {
            self_spheres: self_spheres & valid,
            surface: surface & valid,
            floor: floor & valid,
        }
    }

    /// The lanes whose floor links all keep their clearance (the real surface's point balls when
    /// `floor_surface` and the link has points, else its covering spheres, as the scalar check
    /// measures it) above `gap` beyond the margin.
    fn floor_beyond(
        &self,
        frames: &[LaneFrame; DOF + 1],
        padding: f64,
        floor_surface: bool,
        gap: f32,
    ) -> u32 {
        let all = u32::MAX >> (32 - LANES);
        let base = self.floor_z + padding as f32 + gap;
        let above = |z: f32x8| z.simd_gt(f32x8::splat(MARGIN)).to_bitmask();
        let mut ok = all;
        for &l in &self.floor {
            let link = &self.links[l];
            let Some(bound) = link.env.bound else {
                continue;
            };
            let f = &frames[link.frame];
            let open = ok & !above(f.apply_z(&bound.c) - f32x8::splat(bound.r + base));
            if open == 0 {
                continue;
            }
            let proven = if floor_surface && !link.tree.nodes.is_empty() {
                tree_above(f, &link.tree, base).0
            } else {
                let env = &self.env[link.env.start..link.env.start + link.env.len];
                env.iter().fold(all, |m, b| {
                    m & above(f.apply_z(&b.c) - f32x8::splat(b.r + base))
                })
            };
            ok &= !open | proven;
            if ok == 0 {
                break;
            }
        }
        ok
    }

    /// The lanes whose checked pairs keep every tuned sphere pair apart beyond `gaps.self_spheres`,
    /// and those whose pairs with points keep every point-ball pair apart beyond `gaps.surface`.
    fn pairs_beyond(
        &self,
        frames: &[LaneFrame; DOF + 1],
        valid: u32,
        scratch: &mut Scratch,
        gaps: Gaps,
    ) -> (u32, u32) {
        let mut tuned_ok = lane_gap(gaps.self_spheres).map_or(0, |_| valid);
        let mut surface_ok = lane_gap(gaps.surface).map_or(0, |_| valid);
        let (gs, gt) = (gaps.self_spheres as f32, gaps.surface as f32);
        let mut tuned_done = [false; MAX_LINKS];
        let tuned_w = &mut scratch.tuned;
        for &(a, b) in &self.pairs {
            if tuned_ok == 0 && surface_ok == 0 {
                break;
            }
            let (la, lb) = (&self.links[a], &self.links[b]);
            let (fa, fb) = (&frames[la.frame], &frames[lb.frame]);
            if tuned_ok != 0
                && let (Some(ba), Some(bb)) = (la.tuned.bound, lb.tuned.bound)
            {
                let d2 = dist2(&fa.apply(&ba.c), &fb.apply(&bb.c));
                let open = tuned_ok & !apart_by(d2, ba.r + bb.r + gs);
                if open != 0 {
                    for (l, f) in [(a, fa), (b, fb)] {
                        self.tuned_centres(l, f, &mut tuned_done, tuned_w);
                    }
                    let mut all_apart = u32::MAX;
                    for i in la.tuned.start..la.tuned.start + la.tuned.len {
                        for k in lb.tuned.start..lb.tuned.start + lb.tuned.len {
                            let d2 = dist2(&tuned_w[i], &tuned_w[k]);
                            all_apart &= apart_by(d2, self.tuned[i].r + self.tuned[k].r + gs);
                        }
                    }
                    tuned_ok &= !open | all_apart;
                }
            }
            if surface_ok != 0 && !la.tree.nodes.is_empty() && !lb.tree.nodes.is_empty() {
                let (apart, _) = trees_apart(fa, &la.tree, fb, &lb.tree, surface_ok, gt);
                surface_ok &= apart;
            }
        }
        (tuned_ok, surface_ok)
    }
}
