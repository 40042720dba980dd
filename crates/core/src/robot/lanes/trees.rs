//! The lanes' descents of the point trees: two links' surfaces against each other, and one link's
//! surface against a height. Lane-masked: a node (pair) is split while some open lane has it within
//! the margin of its threshold.

use super::{LANES, LEAF_MAX, LaneFrame, MARGIN, Node, STACK, Surface, apart, dist2, overlapping};
use wide::f32x8;

/// Lanes where `d² > (r + MARGIN)²`, for any `r` (every lane when `r + MARGIN ≤ 0`: a distance is
/// never negative).
#[inline]
pub(super) fn apart_by(d2: f32x8, r: f32) -> u32 {
    if r + MARGIN <= 0.0 {
        u32::MAX
    } else {
        apart(d2, r)
    }
}

/// Whether the point balls of surfaces `a` (frames `fa`) and `b` (frames `fb`) are apart by more than
/// `gap`, per lane of `open`: `(apart, contact)`, the lanes where every pair is apart beyond `gap` and
/// the margin and those where some pair overlaps beyond the margin (the rest: within the margin of
/// `gap`, or of contact). Node pairs are split (the larger node) while some lane has them within the
/// margin; leaf pairs compare their points.
pub(super) fn trees_apart(
    fa: &LaneFrame,
    a: &Surface,
    fb: &LaneFrame,
    b: &Surface,
    open: u32,
    gap: f32,
) -> (u32, u32) {
    // In `a`'s moving frame: its nodes and points need no transform, `b`'s one each.
    let rel = fa.relative(fb);
    let splat = |c: &[f32; 3]| c.map(f32x8::splat);
    let (mut proven, mut contact) = (open, 0u32);
    let h = a.h + b.h;
    let mut stack = [(0u32, 0u32, 0u32); STACK];
    stack[0] = (0, 0, open);
    let mut len = 1;
    while len > 0 {
        len -= 1;
        let (ia, ib, mask) = stack[len];
        let mask = mask & proven;
        if mask == 0 {
            continue;
        }
        let (na, nb) = (&a.nodes[ia as usize], &b.nodes[ib as usize]);
        let d2 = dist2(&splat(&na.ball.c), &rel.apply(&nb.ball.c));
        let close = mask & !apart_by(d2, na.ball.r + nb.ball.r + gap);
        if close == 0 {
            continue;
        }
        let (leaf_a, leaf_b) = (na.left == 0, nb.left == 0);
        if leaf_a && leaf_b {
            let (all_apart, overlap) = leaf_pair(&rel, a, na, b, nb, h, gap);
            contact |= overlap & close;
            proven &= !(close & !all_apart);
            if proven == 0 {
                return (0, contact);
            }
            continue;
        }
        if len + 2 > STACK {
            proven &= !close;
            continue;
        }
        let kids = if leaf_b || (!leaf_a && na.ball.r >= nb.ball.r) {
            [(na.left, ib), (na.right, ib)]
        } else {
            [(ia, nb.left), (ia, nb.right)]
        };
        for (x, y) in kids {
            stack[len] = (x, y, close);
            len += 1;
        }
    }
    (proven, contact)
}

/// Two leaves' points (`b`'s seen from `a` through `rel`): the lanes where every pair is apart beyond
/// `gap` and the margin (`|p − q| > h + gap + MARGIN`) and those where some pair overlaps beyond the
/// margin.
fn leaf_pair(
    rel: &LaneFrame,
    a: &Surface,
    na: &Node,
    b: &Surface,
    nb: &Node,
    h: f32,
    gap: f32,
) -> (u32, u32) {
    let pb = &b.points[nb.start as usize..nb.end as usize];
    if pb.len() > LEAF_MAX {
        return (0, 0);
    }
    let mut wb = [[f32x8::splat(0.0); 3]; LEAF_MAX];
    for (w, p) in wb.iter_mut().zip(pb) {
        *w = rel.apply(p);
    }
    let (mut all_apart, mut overlap) = (u32::MAX, 0u32);
    for p in &a.points[na.start as usize..na.end as usize] {
        let wp = p.map(f32x8::splat);
        for w in &wb[..pb.len()] {
            let d2 = dist2(&wp, w);
            all_apart &= apart_by(d2, h + gap);
            overlap |= overlapping(d2, h);
        }
    }
    (all_apart, overlap)
}

/// Whether the point balls of `surface` (frames `f`) are above height `base`, per lane: `(above,
/// below)`, the lanes where every ball is above beyond the margin and those where some ball is below
/// beyond it. Nodes are split while some lane has them within the margin; leaves compare their points.
pub(super) fn tree_above(f: &LaneFrame, surface: &Surface, base: f32) -> (u32, u32) {
    let all = u32::MAX >> (32 - LANES);
    let (mut proven, mut below) = (all, 0u32);
    let height = |c: &[f32; 3], r: f32| f.apply_z(c) - f32x8::splat(r + base);
    let mut stack = [(0u32, 0u32); STACK];
    stack[0] = (0, all);
    let mut len = 1;
    while len > 0 {
        len -= 1;
        let (i, mask) = stack[len];
        let mask = mask & proven;
        if mask == 0 {
            continue;
        }
        let n = &surface.nodes[i as usize];
        let close = mask
            & !height(&n.ball.c, n.ball.r)
                .simd_gt(f32x8::splat(MARGIN))
                .to_bitmask();
        if close == 0 {
            continue;
        }
        if n.left == 0 {
            let (mut up, mut down) = (u32::MAX, 0u32);
            for p in &surface.points[n.start as usize..n.end as usize] {
                let z = height(p, surface.h);
                up &= z.simd_gt(f32x8::splat(MARGIN)).to_bitmask();
                down |= z.simd_lt(f32x8::splat(-MARGIN)).to_bitmask();
            }
            below |= down & close;
            proven &= !(close & !up);
            if proven == 0 {
                return (0, below);
            }
            continue;
        }
        if len + 2 > STACK {
            proven &= !close;
            continue;
        }
        stack[len] = (n.left, close);
        stack[len + 1] = (n.right, close);
        len += 2;
    }
    (proven, below)
}
