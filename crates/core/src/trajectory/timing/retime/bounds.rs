//! One grid interval's acceleration bounds and the largest brakable `x` they allow (the backward pass
//! of `Profile::fastest`).

use crate::robot::{DOF, Joints};
use crate::trajectory::timing::DQ_ZERO;

/// Most affine acceleration bounds per grid interval: 7 joints at each of its two ends.
const MAX_BOUNDS: usize = 2 * DOF;

/// The constraints of one grid interval `[u_i, u_i + h]` on `(x, a)`, `x = u̇²` at its start and `a = ü`
/// constant over it: lower and upper bounds `α + β·x` on `a`, and a bound on `x` alone.
///
/// Within an interval (inside one piece) `q'` is linear in u and so is `x(u) = x + 2(u − u_i)a`, so
/// joint j's acceleration `q'_j(u)·a + q''_j·x(u)` is linear in u: requiring it at both ends requires it
/// everywhere. At the end it reads `(q'_j(u_i + h) + 2h·q''_j)·a + q''_j·x`, again affine in `(x, a)`.
pub(super) struct IntervalBounds {
    /// Upper bounds `(α, β)`: `a ≤ α + β·x`; the matching lower bound is `a ≥ −α + β·x`.
    hi: [(f64, f64); MAX_BOUNDS],
    n: usize,
    x_max: f64,
    /// Every β is zero (a straight piece): no pair of bounds limits x ([`IntervalBounds::brakable`]).
    flat: bool,
}

impl IntervalBounds {
    #[inline]
    pub(super) fn new(dq0: &Joints, dq1: &Joints, ddq: &Joints, h: f64, qdd: &Joints) -> Self {
        let mut b = IntervalBounds {
            hi: [(0.0, 0.0); MAX_BOUNDS],
            n: 0,
            x_max: f64::INFINITY,
            flat: ddq.iter().all(|&d| d == 0.0),
        };
        for end in 0..2 {
            for j in 0..DOF {
                let c = if end == 0 {
                    dq0[j]
                } else {
                    dq1[j] + 2.0 * h * ddq[j]
                };
                if end == 1 && c == dq0[j] {
                    continue; // The first end's bound again (a straight interior): changes nothing.
                }
                let d = ddq[j];
                if c.abs() > DQ_ZERO {
                    // −Q ≤ c·a + d·x ≤ Q  ⇔  a ∈ [−Q/|c| − (d/c)x, Q/|c| − (d/c)x].
                    let beta = -d / c;
                    let alpha = qdd[j] / c.abs();
                    b.hi[b.n] = (alpha, beta);
                    b.n += 1;
                } else if d != 0.0 {
                    b.x_max = b.x_max.min(qdd[j] / d.abs());
                }
            }
        }
        b
    }

    /// Largest `x ∈ [0, x_cap]` from which some acceleration satisfies every bound and lands
    /// `x + 2h·a` in `[0, next]`. `x = 0` is always feasible (every lower bound is negative there and
    /// every upper bound positive), so the feasible set is `[0, result]`: the minimum over all
    /// (lower, upper) pairs that bound x from above.
    #[inline]
    pub(super) fn brakable(&self, h: f64, next: f64, x_cap: f64) -> f64 {
        let x = self.pairs_limit(x_cap.min(self.x_max));
        self.landing_limit(x, h, next)
    }

    /// The largest x ≤ `x0` where every lower bound is at most every upper bound. Bound k's lower and
    /// upper are (−α_k, β_k) and (α_k, β_k); lower k ≤ upper l reads (β_k − β_l)·x ≤ α_k + α_l, so
    /// the answer is the smallest such ratio, as [`IntervalBounds::pairs_limit_by_pairs`] finds it over
    /// all n² pairs. Here in O(n) a step: the gap between the lowest upper line and the highest lower
    /// line is concave in x and positive at 0, so Newton's method from the right lands on its root,
    /// each step on the ratio of the pair active at the current x, in a few steps (hand-written: a
    /// piecewise-linear root, no solver needed). Same ratios, so the same answer to the last bits
    /// (tested against the pairs); the pairs decide if the steps do not settle.
    fn pairs_limit(&self, x0: f64) -> f64 {
        let hi = &self.hi[..self.n];
        if self.flat || hi.len() < 2 {
            return x0; // Every slope zero (or one bound): no pair binds (α > 0).
        }
        let mut x = x0;
        if !x.is_finite() {
            // From infinity the pair of the most different slopes binds first (ties: the smaller α).
            let (mut up, mut low) = (hi[0], hi[0]);
            for &(a, b) in &hi[1..] {
                if b < up.1 || (b == up.1 && a < up.0) {
                    up = (a, b);
                }
                if b > low.1 || (b == low.1 && a < low.0) {
                    low = (a, b);
                }
            }
            if low.1 <= up.1 || low.1.is_nan() {
                return x0;
            }
            x = (low.0 + up.0) / (low.1 - up.1);
        }
        for _ in 0..2 * hi.len() + 2 {
            // The upper bound lowest at x and the lower bound highest at x.
            let (mut u, mut ui, mut l, mut li) = (f64::INFINITY, 0, f64::NEG_INFINITY, 0);
            for (i, &(a, b)) in hi.iter().enumerate() {
                let bx = b * x;
                if a + bx < u {
                    (u, ui) = (a + bx, i);
                }
                if bx - a > l {
                    (l, li) = (bx - a, i);
                }
            }
            if l <= u {
                return x;
            }
            let ((ak, bk), (al, bl)) = (hi[li], hi[ui]);
            let next = (ak + al) / (bk - bl).abs();
            if next.is_nan() || next >= x {
                return x; // Rounding: the active pair's ratio is x itself.
            }
            x = next;
        }
        self.pairs_limit_by_pairs(x0)
    }

    /// [`IntervalBounds::pairs_limit`] over every pair: the reference, and the fallback.
    fn pairs_limit_by_pairs(&self, x0: f64) -> f64 {
        let (n, mut x) = (self.n, x0);
        // Compare before dividing: only the few binding pairs pay for a division.
        for k in 0..n {
            let (ak, bk) = self.hi[k];
            for &(al, bl) in &self.hi[k + 1..n] {
                let slope = (bk - bl).abs();
                if ak + al < x * slope {
                    x = (ak + al) / slope;
                }
            }
        }
        x
    }

    /// The largest x ≤ `x0` from which some allowed acceleration lands `x + 2h·a` in `[0, next]`.
    fn landing_limit(&self, x0: f64, h: f64, next: f64) -> f64 {
        let (inv, mut x) = (1.0 / (2.0 * h), x0);
        for &(ak, bk) in &self.hi[..self.n] {
            // Lower k ≤ (next − x)/2h: (β_k + 1/2h)·x ≤ next/2h + α_k.
            let slope = bk + inv;
            let rhs = next * inv + ak;
            if slope > 0.0 && rhs < x * slope {
                x = rhs / slope;
            }
            // −x/2h ≤ upper k: (−1/2h − β_k)·x ≤ α_k.
            let slope = -inv - bk;
            if slope > 0.0 && ak < x * slope {
                x = ak / slope;
            }
        }
        x.max(0.0)
    }

    /// Largest acceleration at `x` that keeps `x + 2h·a ≤ next`.
    #[inline]
    pub(super) fn a_max(&self, x: f64, h: f64, next: f64) -> f64 {
        self.hi[..self.n]
            .iter()
            .map(|&(a, b)| a + b * x)
            .fold((next - x) / (2.0 * h), f64::min)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{RngExt, SeedableRng};

    /// Newton's steps find the pairs' answer: on seeded intervals (curved, straight, with joints at
    /// rest and a blend's sign changes), from finite and infinite starts, the same x bit for bit on all
    /// but a few near-ties, and those within rounding.
    #[test]
    fn newtons_steps_find_the_smallest_pair_ratio() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(71);
        let qdd = [15.0, 7.5, 10.0, 12.5, 15.0, 20.0, 20.0];
        let (mut same, mut bound, mut total) = (0, 0, 0);
        for k in 0..20_000 {
            let joint = |rng: &mut rand_chacha::ChaCha8Rng| -> Joints {
                std::array::from_fn(|_| match rng.random_range(0..6) {
                    0 => 0.0,
                    _ => rng.random_range(-2.0..2.0),
                })
            };
            let (dq0, ddq) = (
                joint(&mut rng),
                if k % 5 == 0 {
                    [0.0; DOF]
                } else {
                    joint(&mut rng)
                },
            );
            let h = rng.random_range(1e-4..0.05);
            let dq1: Joints = std::array::from_fn(|j| dq0[j] + h * ddq[j]);
            let b = IntervalBounds::new(&dq0, &dq1, &ddq, h, &qdd);
            for x0 in [
                f64::INFINITY,
                rng.random_range(0.0..50.0),
                rng.random_range(0.0..1e4),
            ] {
                let (fast, pairs) = (b.pairs_limit(x0), b.pairs_limit_by_pairs(x0));
                total += 1;
                bound += usize::from(pairs < x0);
                if fast == pairs {
                    same += 1;
                } else {
                    assert!(
                        (fast - pairs).abs() <= 1e-12 * pairs.abs(),
                        "{fast} vs {pairs}, x0 {x0}"
                    );
                }
            }
        }
        // Measured: all 60,000 the same; pairs bind in 45,082 of them (the test is not vacuous).
        assert!(same * 1000 >= total * 999, "{same} of {total} the same");
        assert!(bound * 2 > total, "pairs bound {bound} of {total}");
    }
}
