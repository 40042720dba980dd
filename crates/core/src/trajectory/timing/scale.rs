//! Uniform time scaling, and the scale factor that brings a trajectory to its limits.

// Joint-indexed loops over several parallel arrays read clearer with an index.
#![allow(clippy::needless_range_loop)]

use super::{JointLimits, TimingError};
use crate::robot::{DOF, Joints};
use crate::trajectory::Trajectory;

/// Uniform time scaling: times × `factor`, velocities / `factor`, accelerations / `factor²`.
/// `factor` must be positive and finite; any other value returns the trajectory unchanged (use
/// [`try_scale_uniform`] to get an error instead).
pub fn scale_uniform(t: &Trajectory, factor: f64) -> Trajectory {
    try_scale_uniform(t, factor).unwrap_or_else(|_| t.clone())
}

/// [`scale_uniform`], refusing a factor that is not positive and finite.
pub fn try_scale_uniform(t: &Trajectory, factor: f64) -> Result<Trajectory, TimingError> {
    if !(factor.is_finite() && factor > 0.0) {
        return Err(TimingError::BadFactor(factor));
    }
    let scale = |v: &Option<Vec<Joints>>, s: f64| {
        v.as_ref()
            .map(|v| v.iter().map(|x| x.map(|y| y * s)).collect::<Vec<Joints>>())
    };
    Ok(Trajectory {
        times: t.times.iter().map(|x| x * factor).collect(),
        positions: t.positions.clone(),
        velocities: scale(&t.velocities, 1.0 / factor),
        accelerations: scale(&t.accelerations, 1.0 / (factor * factor)),
    })
}

/// The smallest factor `f` such that `scale_uniform(t, f)` has its finite-difference (segment)
/// velocities and provided velocities within the velocity ranges `[qd_min, qd_max]` of `limits` and
/// its finite-difference accelerations within `±qdd_max`. Below 1 the trajectory could run faster. Infinite when a joint
/// moves in a direction its range forbids (no scaling helps); 0 for a trajectory that does not move.
pub fn time_scale_for_limits(t: &Trajectory, limits: &JointLimits) -> f64 {
    let mut f: f64 = 0.0;
    let mut vel = |v: f64, j: usize| {
        if v != 0.0 {
            let lim = limits.side(j, v);
            f = f.max(if lim > 0.0 {
                v.abs() / lim
            } else {
                f64::INFINITY
            });
        }
    };
    for v in t.fd_velocities() {
        for (j, &x) in v.iter().enumerate() {
            vel(x, j);
        }
    }
    if let Some(vs) = &t.velocities {
        for v in vs {
            for (j, &x) in v.iter().enumerate() {
                vel(x, j);
            }
        }
    }
    let mut fa2: f64 = 0.0;
    for a in t.fd_accelerations() {
        for j in 0..DOF {
            fa2 = fa2.max(a[j].abs() / limits.qdd_max[j]);
        }
    }
    f.max(fa2.sqrt())
}
