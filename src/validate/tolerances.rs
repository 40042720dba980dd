//! The tolerances of the checks, their defaults (`EVALUATION.md` §2) and their own check.

use serde::{Deserialize, Serialize};

/// The tolerances of the checks; defaults are exactly `EVALUATION.md` §2.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Tolerances {
    /// First/last waypoint vs start/goal, rad.
    pub endpoint_position: f64,
    /// Start and end velocity, rad/s.
    pub endpoint_velocity: f64,
    /// Slack on ξ's position ranges, rad.
    pub position: f64,
    /// Slack on ξ's velocity ranges, as a fraction of each bound's magnitude (of the nominal limit for
    /// a bound of 0).
    pub velocity_fraction: f64,
    /// Provided vs central-difference velocity: absolute part, rad/s.
    pub velocity_consistency_abs: f64,
    /// Provided vs central-difference velocity: relative part (of the central difference).
    pub velocity_consistency_rel: f64,
    /// Slack on the nominal acceleration limits, as a fraction.
    pub acceleration_fraction: f64,
    /// Largest joint step (max-norm, rad) between configurations checked for collisions.
    pub interpolation_resolution: f64,
    /// Slack on max_duration, s.
    pub duration: f64,
    /// ε_p: TCP height deviation from the start's, m.
    pub plane: f64,
    /// ε_line: in-plane TCP distance from the start–goal segment, m.
    pub line: f64,
    /// ε_R: Frobenius norm of R_t − R_s.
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

/// A tolerance that cannot be used.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("tolerance {field} = {value}: {reason}")]
pub struct ToleranceError {
    pub field: &'static str,
    pub value: f64,
    pub reason: &'static str,
}

impl Tolerances {
    /// Every tolerance finite and ≥ 0; the interpolation resolution > 0.
    pub fn check(&self) -> Result<(), ToleranceError> {
        let fields = [
            ("endpoint_position", self.endpoint_position),
            ("endpoint_velocity", self.endpoint_velocity),
            ("position", self.position),
            ("velocity_fraction", self.velocity_fraction),
            ("velocity_consistency_abs", self.velocity_consistency_abs),
            ("velocity_consistency_rel", self.velocity_consistency_rel),
            ("acceleration_fraction", self.acceleration_fraction),
            ("interpolation_resolution", self.interpolation_resolution),
            ("duration", self.duration),
            ("plane", self.plane),
            ("line", self.line),
            ("orientation", self.orientation),
        ];
        for (field, value) in fields {
            if !(value.is_finite() && value >= 0.0) {
                return Err(ToleranceError {
                    field,
                    value,
                    reason: "must be a finite number ≥ 0",
                });
            }
        }
        if self.interpolation_resolution <= 0.0 {
            return Err(ToleranceError {
                field: "interpolation_resolution",
                value: self.interpolation_resolution,
                reason: "must be > 0",
            });
        }
        Ok(())
    }
}
