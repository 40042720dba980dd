//! The tolerances of the checks, their defaults (`EVALUATION.md` §2), their ranges ([`RANGES`]) and
//! their own check.

use serde::{Deserialize, Serialize};

/// The tolerances of the checks; defaults are exactly `EVALUATION.md` §2.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Tolerances {
    /// First/last waypoint vs start/goal, rad; in [0, 0.1].
    pub endpoint_position: f64,
    /// Start and end velocity, rad/s; in [0, 1].
    pub endpoint_velocity: f64,
    /// Slack on ξ's position ranges, rad; in [0, 0.1].
    pub position: f64,
    /// Slack on ξ's velocity ranges, as a fraction of each bound's magnitude; in [0, 1]. A bound of 0
    /// (a one-sided range) gets numeric slack only, [`ZERO_BOUND_SLACK`], whatever this is.
    pub velocity_fraction: f64,
    /// Provided vs central-difference velocity: absolute part, rad/s; in [0, 10].
    pub velocity_consistency_abs: f64,
    /// Provided vs central-difference velocity: relative part (of the central difference); in [0, 10].
    pub velocity_consistency_rel: f64,
    /// Slack on the nominal acceleration limits, as a fraction; in [0, 1].
    pub acceleration_fraction: f64,
    /// Largest joint step (max-norm, rad) between configurations checked for collisions; in
    /// [1e-3, 10] ([`MIN_INTERPOLATION_RESOLUTION`], [`MAX_INTERPOLATION_RESOLUTION`]).
    pub interpolation_resolution: f64,
    /// Slack on max_duration, s; in [0, 3600].
    pub duration: f64,
    /// ε_p: TCP height deviation from the start's, m; in [0, 1].
    pub plane: f64,
    /// ε_line: in-plane TCP distance from the start–goal segment, m; in [0, 1].
    pub line: f64,
    /// ε_R: Frobenius norm of R_t − R_s; in [0, 3] (the norm is at most 2√2).
    pub orientation: f64,
}

impl Default for Tolerances {
    fn default() -> Self {
        Tolerances {
            endpoint_position: 1e-3,
            endpoint_velocity: 0.05,
            position: 1e-6,
            velocity_fraction: 0.01,
            velocity_consistency_abs: 0.1,
            velocity_consistency_rel: 0.1,
            acceleration_fraction: 0.01,
            interpolation_resolution: 0.05,
            duration: 0.0,
            plane: 0.01,
            line: 0.02,
            orientation: 0.1,
        }
    }
}

/// The accepted range of each tolerance, `(field, min, max, unit)`, in the field order of
/// [`Tolerances`]: every value must lie inside its closed range. The upper ends keep a check meaningful
/// (a slack wider than the quantity it bounds turns the check off); the interpolation resolution's
/// lower end bounds the work of one validation (a 6 rad segment is at most 6 000 configurations), its
/// upper end (wider than any joint range) checks the waypoints only.
pub const RANGES: [(&str, f64, f64, &str); 12] = [
    ("endpoint_position", 0.0, 0.1, "rad"),
    ("endpoint_velocity", 0.0, 1.0, "rad/s"),
    ("position", 0.0, 0.1, "rad"),
    ("velocity_fraction", 0.0, 1.0, ""),
    ("velocity_consistency_abs", 0.0, 10.0, "rad/s"),
    ("velocity_consistency_rel", 0.0, 10.0, ""),
    ("acceleration_fraction", 0.0, 1.0, ""),
    (
        "interpolation_resolution",
        MIN_INTERPOLATION_RESOLUTION,
        MAX_INTERPOLATION_RESOLUTION,
        "rad",
    ),
    ("duration", 0.0, 3600.0, "s"),
    ("plane", 0.0, 1.0, "m"),
    ("line", 0.0, 1.0, "m"),
    ("orientation", 0.0, 3.0, ""),
];

/// The slack of a velocity bound of 0 (a one-sided range), rad/s: numeric noise only, so that a joint
/// that may only turn one way is never driven the other way (`velocity_fraction` is relative to the
/// bound and gives a bound of 0 nothing). A deviation from `EVALUATION.md` §2, which widens a bound of
/// 0 by 1 % of the nominal limit.
pub const ZERO_BOUND_SLACK: f64 = 1e-6;

/// Smallest accepted `interpolation_resolution`, rad.
pub const MIN_INTERPOLATION_RESOLUTION: f64 = 1e-3;
/// Largest accepted `interpolation_resolution`, rad.
pub const MAX_INTERPOLATION_RESOLUTION: f64 = 10.0;

/// A tolerance outside its range ([`RANGES`]), or not a number.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("tolerance {field} = {value:?}: {}", self.reason())]
pub struct ToleranceError {
    pub field: &'static str,
    pub value: f64,
    pub min: f64,
    pub max: f64,
    pub unit: &'static str,
}

impl ToleranceError {
    /// Why the value is refused: `must be a finite number in [min, max] unit`.
    pub fn reason(&self) -> String {
        let unit = if self.unit.is_empty() {
            String::new()
        } else {
            format!(" {}", self.unit)
        };
        format!(
            "must be a finite number in [{}, {}]{unit}",
            self.min, self.max
        )
    }
}

impl Tolerances {
    /// The values in the order of [`RANGES`].
    fn values(&self) -> [f64; 12] {
        [
            self.endpoint_position,
            self.endpoint_velocity,
            self.position,
            self.velocity_fraction,
            self.velocity_consistency_abs,
            self.velocity_consistency_rel,
            self.acceleration_fraction,
            self.interpolation_resolution,
            self.duration,
            self.plane,
            self.line,
            self.orientation,
        ]
    }

    /// Every tolerance finite and inside its range ([`RANGES`]); the first one that is not is the
    /// error.
    pub fn check(&self) -> Result<(), ToleranceError> {
        for ((field, min, max, unit), value) in RANGES.into_iter().zip(self.values()) {
            if !(value.is_finite() && (min..=max).contains(&value)) {
                return Err(ToleranceError {
                    field,
                    value,
                    min,
                    max,
                    unit,
                });
            }
        }
        Ok(())
    }
}
