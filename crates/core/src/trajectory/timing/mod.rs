//! Trajectory timing: minimum jerk (rest to rest, and along a multi-waypoint path), time-optimal
//! retiming under per-joint velocity and acceleration limits, uniform time scaling, and the projection
//! of joints with a one-sided velocity range onto monotone motion.
//!
//! # The blended path
//!
//! [`min_jerk_path`] and [`retime_time_optimal`] take a polyline in joint space (RRT waypoints, a
//! diffusion sample's positions) and first turn it into a C¹ path, [`BlendedPath`]: straight pieces
//! joined at every corner by a quadratic Bézier blend whose control points are the corner vertex and the
//! two points at distance `r` from it along the adjacent segments, with
//! `r = min(½·|segment before|, ½·|segment after|, max_blend)` (Euclidean joint-space lengths).
//! Parametrized by `u` with `|dq/du| = 1` on straight pieces and `u` advancing `2r` over a blend, the
//! tangent `dq/du` is continuous, so a continuous `u̇(t)` gives a continuous joint velocity. (A plain
//! arc-length timing of the polyline has velocity jumps at the corners, which the validator's
//! acceleration check sees as spikes that grow with the sampling rate.)
//!
//! How far the timed path may leave the polyline:
//!
//! - it passes through the first and the last waypoint exactly, and through every interior waypoint whose
//!   two segments are collinear;
//! - a corner is cut: the blend stays inside the triangle (segment point, vertex, segment point), so
//!   every joint stays between the values of the neighbouring waypoints (ξ's box ranges stay respected,
//!   a locked joint stays exactly at its angle, a monotone joint stays monotone), and its distance from
//!   the vertex is at most `r·|d_out − d_in|/4 = (r/2)·sin(θ/2) ≤ r/2`, θ the turning angle;
//!   [`BlendedPath::max_deviation`] gives the bound of a path.
//!
//! A path that was collision-checked as a polyline is therefore *not* certified by that check: the
//! caller re-validates the timed trajectory (the validator checks interpolated configurations), and can
//! shrink the cut with `max_blend` ([`min_jerk_path_with`], [`RetimeOptions::max_blend`]).
//!
//! # Time-optimal retiming
//!
//! [`retime_time_optimal`] is a phase-plane method on a fine grid of the path parameter (TOPP-RA's
//! reachability idea with the per-node constraints written out in closed form): with `x = u̇²` and
//! `a = ü`, joint j's velocity is `q'_j(u)·√x` and its acceleration `q'_j(u)·a + q''_j(u)·x`. A
//! backward pass from rest at the goal computes, per node, the largest `x` from which the rest of the
//! path can still be braked; a forward pass from rest at the start accelerates as hard as the limits
//! allow without leaving that set. The result is bang–bang in acceleration with velocity plateaus at the
//! limit of the slowest joint, so a slowed joint moves near its limit most of the way (peak ≈ 1× mean
//! speed), where a minimum-jerk profile peaks at 1.875× its mean.
//!
//! # Jerk limiting
//!
//! A bang–bang profile jumps in acceleration, and a controller at 1 kHz (libfranka; ros2_control's
//! quintic interpolation) sees each jump as a jerk spike that aborts the motion. With a finite jerk
//! limit, the time-optimal motion is averaged over a moving window `T = max_j 2·A_j/(κ·J_j)` (κ =
//! [`JERK_USE`]; 8 ms for the Panda's datasheet limits): velocities, accelerations and positions stay
//! inside their ranges (averages of values inside them), the acceleration becomes continuous and the
//! jerk at most κ of its limit, the motion `T` longer. Its points are placed where the controller's
//! quintic through them needs them (`smooth.rs`). Why not Ruckig or TOTG + Ruckig smoothing: the
//! community Ruckig has no intermediate waypoints, and a per-waypoint rest-to-rest Ruckig stops at
//! every corner; TOTG's jerk is unbounded where its acceleration switches. The averaged phase-plane
//! optimum keeps every guarantee of the phase plane (one-sided ranges, exact acceleration bounds) and
//! costs `T − A/J` against the jerk-limited optimum of a straight move (`deft bench-timing`: median
//! 1.005× the closed-form S-curve optimum on the straight answers, 1.007× the acceleration-limited
//! optimum on all).
//!
//! # The parts
//!
//! One file each: the blended path (`blend.rs`), the limits a timing works under ([`JointLimits`],
//! `limits.rs`), minimum jerk (`min_jerk.rs`), time-optimal retiming (`retime.rs`), jerk limiting and
//! the controller's points (`smooth.rs`), uniform scaling (`scale.rs`) and the one-sided projection
//! (`one_sided.rs`); everything is re-exported here.

mod blend;
mod limits;
mod min_jerk;
mod one_sided;
mod retime;
mod scale;
mod smooth;
#[cfg(test)]
mod tests;

pub use blend::BlendedPath;
pub use limits::JointLimits;
pub use min_jerk::{
    MIN_JERK_PEAK_RATIO, min_jerk_min_duration, min_jerk_min_duration_with, min_jerk_path,
    min_jerk_path_limited, min_jerk_path_with, min_jerk_rest_to_rest,
};
pub use one_sided::{monotone_window, project_one_sided};
pub use retime::{Derivatives, RetimeOptions, retime_time_optimal};
pub use scale::{scale_uniform, time_scale_for_limits, try_scale_uniform};
pub use smooth::{
    ACCELERATION_USE, CONSISTENCY_ABS, CONSISTENCY_REL, JERK_USE, JERK_USE_INTERPOLATED,
    MAX_INTERPOLATION_DEVIATION, MAX_POINTS, jerk_window,
};

use super::{Trajectory, TrajectoryError};
use crate::robot::{DOF, Joints};

/// Vertices closer than this (Euclidean, rad) are merged.
const SAME_POINT: f64 = 1e-12;
/// `|dq_j/du|` below this counts as "joint j does not move here".
const DQ_ZERO: f64 = 1e-12;
/// Duration of the trajectory returned for a path of zero length (start = goal), seconds.
pub const STATIONARY_DURATION: f64 = 0.1;

/// Why a timing could not be computed. Every variant carries the numbers.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum TimingError {
    #[error("duration {0} s must be a positive finite number")]
    BadDuration(f64),
    #[error("n_points = {input}: at least {required} samples are needed")]
    TooFewSamples { input: usize, required: usize },
    #[error("the path has {input} waypoints, at least {required} are needed")]
    TooFewWaypoints { input: usize, required: usize },
    #[error("path[{index}][{joint}] is {value}, not a finite number")]
    NotFinite {
        index: usize,
        joint: usize,
        value: f64,
    },
    #[error("joint {joint}: {field} = {value} is not a valid limit ({reason})")]
    BadLimit {
        joint: usize,
        field: &'static str,
        value: f64,
        reason: &'static str,
    },
    #[error(
        "joint {joint} moves {delta} rad from waypoint {index} to the next, but its velocity range \
         [{qd_min}, {qd_max}] forbids that direction (project the path with project_one_sided first)"
    )]
    WrongDirection {
        joint: usize,
        index: usize,
        delta: f64,
        qd_min: f64,
        qd_max: f64,
    },
    #[error(
        "the time-optimal duration {required:.4} s exceeds max_duration {max_duration} s \
         (slowest joint {joint}: it alone needs at least {joint_alone:.4} s)"
    )]
    ExceedsMaxDuration {
        required: f64,
        max_duration: f64,
        joint: usize,
        joint_alone: f64,
    },
    #[error("the path cannot be traversed: path velocity stays 0 around u = {u} (of {length})")]
    Stuck { u: f64, length: f64 },
    #[error("scale factor {0} must be a positive finite number")]
    BadFactor(f64),
    #[error("max_blend {0} must be a non-negative number")]
    BadBlend(f64),
    #[error(transparent)]
    Trajectory(#[from] TrajectoryError),
}

#[inline]
fn sub(a: &Joints, b: &Joints) -> Joints {
    std::array::from_fn(|j| a[j] - b[j])
}

#[inline]
fn norm(a: &Joints) -> f64 {
    a.iter().map(|x| x * x).sum::<f64>().sqrt()
}

fn check_duration(duration: f64) -> Result<(), TimingError> {
    if duration.is_finite() && duration > 0.0 {
        Ok(())
    } else {
        Err(TimingError::BadDuration(duration))
    }
}

fn check_samples(n_points: usize) -> Result<(), TimingError> {
    if n_points < 2 {
        Err(TimingError::TooFewSamples {
            input: n_points,
            required: 2,
        })
    } else {
        Ok(())
    }
}

fn check_finite(path: &[Joints]) -> Result<(), TimingError> {
    for (index, q) in path.iter().enumerate() {
        if let Some((joint, &value)) = q.iter().enumerate().find(|(_, x)| !x.is_finite()) {
            return Err(TimingError::NotFinite {
                index,
                joint,
                value,
            });
        }
    }
    Ok(())
}

/// Uniform sample times `0, T/(n−1), …, T`, the last exactly `T`.
fn uniform_times(duration: f64, n: usize) -> Vec<f64> {
    let mut t: Vec<f64> = (0..n)
        .map(|k| duration * k as f64 / (n - 1) as f64)
        .collect();
    t[n - 1] = duration;
    t
}

/// A trajectory that stays at `q` for `duration` seconds.
fn stationary(q: &Joints, duration: f64, n_points: usize) -> Result<Trajectory, TimingError> {
    let times = uniform_times(duration, n_points);
    Ok(Trajectory::new(
        times,
        vec![*q; n_points],
        Some(vec![[0.0; DOF]; n_points]),
        Some(vec![[0.0; DOF]; n_points]),
    )?)
}
