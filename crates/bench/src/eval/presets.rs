//! Named failure conditions: the paper's real-world configurations (Table II of the paper) and a few
//! more that stress one mechanism each. `deft eval --preset NAME[,NAME…]` runs them instead of drawn
//! conditions (every other option as usual: pairs, planners, both tasks, both duration regimes).
//!
//! | name | what | type |
//! |---|---|---|
//! | `drawer` | paper Table II: all seven joints' position ranges reduced | angle |
//! | `erasing` | paper Table II: J4 locked at −2.59 rad; J1, J5, J6 reduced | angle |
//! | `erasing_text` | the same with J4 locked at −2.4 rad, as the paper's text (§IV-B) says | angle |
//! | `pick_place` | the `pick_place` task's: J4 locked at −2.59 rad (the paper's erasing lock), the rest nominal | angle |
//! | `elbow_locked` | J4 (elbow) locked at −2.0 rad, mid-range | angle |
//! | `base_locked` | J1 (base) locked at 0: the arm moves in one vertical plane (plus the wrist) | angle |
//! | `shoulder_slow` | J2 at 10 % of its nominal speed in both directions | velocity |
//! | `wrist_one_sided` | J6 may only turn up, at 25 % speed; J7 at 50 % speed | velocity |
//! | `elbow_stiff` | J4 range reduced to [−2.4, −1.6] and at 20 % speed; J6 at 30 % speed | both |
//!
//! Joints are numbered J1..J7 as in the paper; in code they are 0-based (J4 is joint 3). The paper's
//! Table II gives the erasing lock as −2.59 rad while its text says −2.4 rad; `erasing` follows the
//! table, `erasing_text` the text.

use crate::sampling::{FailureCondition, FailureType};
use deft_core::embodiment::{Embodiment, EmbodimentError, JointFailure};
use deft_core::robot::NominalLimits;

/// A named failure condition.
#[derive(Debug, Clone, PartialEq)]
pub struct Preset {
    pub name: &'static str,
    pub description: &'static str,
    pub failures: Vec<JointFailure>,
}

fn range(joint: usize, min: f64, max: f64) -> JointFailure {
    JointFailure::PositionRange { joint, min, max }
}

fn locked(joint: usize, angle: f64) -> JointFailure {
    JointFailure::Locked { joint, angle }
}

fn scale(joint: usize, factor: f64) -> JointFailure {
    JointFailure::VelocityScale { joint, factor }
}

/// Every preset, in a fixed order.
pub fn all() -> Vec<Preset> {
    vec![
        Preset {
            name: "drawer",
            description: "paper Table II (drawer): all seven joints' position ranges reduced",
            failures: vec![
                range(0, -0.81, 0.17),
                range(1, 0.10, 1.50),
                range(2, -0.90, 0.60),
                range(3, -2.60, -1.30),
                range(4, -0.10, 1.70),
                range(5, 0.90, 2.50),
                range(6, -0.85, 1.60),
            ],
        },
        Preset {
            name: "erasing",
            description: "paper Table II (erasing): J4 locked at -2.59 rad; J1, J5, J6 reduced",
            failures: vec![
                range(0, 0.033, 1.028),
                locked(3, -2.59),
                range(4, -0.073, 0.957),
                range(5, 1.865, 2.958),
            ],
        },
        Preset {
            name: "erasing_text",
            description: "erasing with J4 locked at -2.4 rad (the paper's text; its table says -2.59)",
            failures: vec![
                range(0, 0.033, 1.028),
                locked(3, -2.4),
                range(4, -0.073, 0.957),
                range(5, 1.865, 2.958),
            ],
        },
        Preset {
            name: "pick_place",
            description: "the pick_place task: J4 locked at -2.59 rad, the rest nominal",
            failures: vec![locked(3, -2.59)],
        },
        Preset {
            name: "elbow_locked",
            description: "J4 (elbow) locked at -2.0 rad",
            failures: vec![locked(3, -2.0)],
        },
        Preset {
            name: "base_locked",
            description: "J1 (base) locked at 0 rad",
            failures: vec![locked(0, 0.0)],
        },
        Preset {
            name: "shoulder_slow",
            description: "J2 (shoulder) at 10 % of its nominal speed",
            failures: vec![scale(1, 0.10)],
        },
        Preset {
            name: "wrist_one_sided",
            description: "J6 may only turn up (velocity range [0, 25 %]); J7 at 50 % speed",
            failures: vec![
                JointFailure::VelocityRange {
                    joint: 5,
                    min: 0.0,
                    max: 0.25 * 2.61,
                },
                scale(6, 0.5),
            ],
        },
        Preset {
            name: "elbow_stiff",
            description: "J4 range [-2.4, -1.6] at 20 % speed; J6 at 30 % speed",
            failures: vec![range(3, -2.4, -1.6), scale(3, 0.2), scale(5, 0.3)],
        },
    ]
}

/// The preset of that name.
pub fn by_name(name: &str) -> Option<Preset> {
    all().into_iter().find(|p| p.name == name)
}

/// Names of every preset, comma separated (for error messages and help).
pub fn names() -> String {
    all().iter().map(|p| p.name).collect::<Vec<_>>().join(", ")
}

/// Why a preset list is refused.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum PresetError {
    #[error("unknown preset `{0}` (known: {known})", known = names())]
    Unknown(String),
    #[error("preset {name}: {source}")]
    Invalid {
        name: String,
        source: EmbodimentError,
    },
    #[error("preset {0} fails no joint")]
    Empty(String),
}

/// Parse `drawer,erasing` or `all`.
pub fn parse_list(s: &str) -> Result<Vec<Preset>, PresetError> {
    if s.trim() == "all" {
        return Ok(all());
    }
    s.split(',')
        .map(str::trim)
        .filter(|t| !t.is_empty())
        .map(|t| by_name(t).ok_or_else(|| PresetError::Unknown(t.to_string())))
        .collect()
}

impl Preset {
    /// ξ of the preset, validated against the nominal limits.
    pub fn embodiment(&self, limits: &NominalLimits) -> Result<Embodiment, PresetError> {
        Embodiment::from_failures(&self.failures, limits).map_err(|source| PresetError::Invalid {
            name: self.name.to_string(),
            source,
        })
    }

    /// The preset as a failure condition (type from its failures: angle, velocity or both; the failed
    /// joints in joint order).
    pub fn condition(&self, limits: &NominalLimits) -> Result<FailureCondition, PresetError> {
        let embodiment = self.embodiment(limits)?;
        let angle = self.failures.iter().any(|f| {
            matches!(
                f,
                JointFailure::Locked { .. } | JointFailure::PositionRange { .. }
            )
        });
        let velocity = self.failures.iter().any(|f| {
            matches!(
                f,
                JointFailure::VelocityRange { .. } | JointFailure::VelocityScale { .. }
            )
        });
        let kind = match (angle, velocity) {
            (true, true) => FailureType::Both,
            (false, true) => FailureType::Velocity,
            _ => FailureType::Angle,
        };
        let joints = embodiment.failed_joints(limits);
        if joints.is_empty() {
            return Err(PresetError::Empty(self.name.to_string()));
        }
        Ok(FailureCondition {
            embodiment,
            kind,
            joints,
            failures: self.failures.clone(),
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use deft_core::Robot;

    #[test]
    fn every_preset_is_a_valid_failure() {
        let limits = Robot::panda().unwrap().limits;
        let all = all();
        assert!(all.len() >= 6);
        for p in &all {
            let c = p.condition(&limits).unwrap();
            c.embodiment.validate(&limits).unwrap();
            assert!(!c.joints.is_empty(), "{}", p.name);
        }
        let mut names: Vec<_> = all.iter().map(|p| p.name).collect();
        names.sort();
        names.dedup();
        assert_eq!(names.len(), all.len(), "names are unique");
    }

    #[test]
    fn lists_parse_and_unknown_names_are_refused() {
        assert_eq!(parse_list("all").unwrap().len(), all().len());
        let two = parse_list("erasing, drawer").unwrap();
        assert_eq!(two[0].name, "erasing");
        assert_eq!(two[1].name, "drawer");
        let err = parse_list("drawer,sofa").unwrap_err();
        assert!(err.to_string().contains("sofa") && err.to_string().contains("drawer"));
    }
}
