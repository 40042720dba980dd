//! The projection of joints with a one-sided velocity range onto monotone motion.

use crate::embodiment::Embodiment;
use crate::robot::{DOF, Joints};

/// Make the position sequence monotone on every joint whose velocity range is one-sided: running
/// maximum for `qd_min ≥ 0` (the joint may only move up), running minimum for `qd_max ≤ 0`, capped at
/// the last position so that both endpoints stay exact. A joint with `qd_min = qd_max = 0` is held at
/// its first position (the last stays as given). Other joints are untouched. If the last position lies
/// on the forbidden side of the first, the interior is held at the first position and the final step
/// remains a violation the validator reports (such a problem is rejected by [`deft_core::Problem::new`]).
pub fn project_one_sided(positions: &mut [Joints], e: &Embodiment) {
    let n = positions.len();
    if n < 3 {
        return;
    }
    for j in 0..DOF {
        let up = e.qd_min[j] >= 0.0;
        let down = e.qd_max[j] <= 0.0;
        let (first, last) = (positions[0][j], positions[n - 1][j]);
        if up && down {
            for p in positions[1..n - 1].iter_mut() {
                p[j] = first;
            }
        } else if up {
            let cap = last.max(first);
            let mut run = first;
            for p in positions[1..n - 1].iter_mut() {
                run = run.max(p[j]);
                p[j] = run.min(cap);
            }
        } else if down {
            let cap = last.min(first);
            let mut run = first;
            for p in positions[1..n - 1].iter_mut() {
                run = run.min(p[j]);
                p[j] = run.max(cap);
            }
        }
    }
}

/// ξ narrowed for the waypoint after `prev` on a path ending at `last`, so that a joint with a
/// one-sided velocity range moves one way only: for `qd_min ≥ 0` the position range becomes
/// [prev, max(prev, last)] (inside ξ's), for `qd_max ≤ 0` [min(prev, last), prev], for both the
/// joint is held at `prev`. Other joints keep ξ's range. For planners that solve each waypoint inside
/// a box (the Cartesian planner's IK, the refinement's projection): their output is then monotone on
/// those joints by construction, exactly.
pub fn monotone_window(e: &Embodiment, prev: &Joints, last: &Joints) -> Embodiment {
    let mut w = *e;
    for j in 0..DOF {
        let up = e.qd_min[j] >= 0.0;
        let down = e.qd_max[j] <= 0.0;
        let p = prev[j].clamp(e.q_min[j], e.q_max[j]);
        let (lo, hi) = if up && down {
            (p, p)
        } else if up {
            (p, last[j].max(p).min(e.q_max[j]))
        } else if down {
            (last[j].min(p).max(e.q_min[j]), p)
        } else {
            continue;
        };
        w.q_min[j] = lo;
        w.q_max[j] = hi;
    }
    w
}
