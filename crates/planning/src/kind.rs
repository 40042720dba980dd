//! Which planner: the request's choice ([`PlannerKind`]) and the planner that answered
//! ([`PlannedBy`]). Both name a classical planner through [`ClassicalPlanner`] (the one enum of the
//! two classical planners, `deft_classical`'s), so no variant is spelled twice. Their names —
//! `auto`, `deft`, `rrt_connect`, `cartesian` — are the serde names, the metrics' labels and the
//! proto's values.

use deft_classical::ClassicalPlanner;
use deft_core::names::NameError;
use serde::{Serialize, Serializer};

/// Which planner a request asks for.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum PlannerKind {
    /// By the request's [`crate::Strategy`] (without a model: the classical planner for the task).
    Auto,
    Deft,
    /// One classical planner, without DEFT.
    Classical(ClassicalPlanner),
}

impl PlannerKind {
    /// `auto`, `deft`, `rrt_connect`, `cartesian` (the serde names).
    pub fn as_str(self) -> &'static str {
        match self {
            PlannerKind::Auto => "auto",
            PlannerKind::Deft => "deft",
            PlannerKind::Classical(c) => c.as_str(),
        }
    }
}

impl Serialize for PlannerKind {
    fn serialize<S: Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        s.serialize_str(self.as_str())
    }
}

impl std::str::FromStr for PlannerKind {
    type Err = NameError;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s {
            "auto" => Ok(PlannerKind::Auto),
            "deft" => Ok(PlannerKind::Deft),
            "rrt_connect" | "rrt-connect" | "rrt" => {
                Ok(PlannerKind::Classical(ClassicalPlanner::RrtConnect))
            }
            "cartesian" => Ok(PlannerKind::Classical(ClassicalPlanner::Cartesian)),
            other => Err(NameError::unknown(
                "planner",
                other,
                "auto, deft, rrt_connect or cartesian",
            )),
        }
    }
}

/// Which planner answered a request.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum PlannedBy {
    Deft,
    Classical(ClassicalPlanner),
}

impl PlannedBy {
    /// `deft`, `rrt_connect`, `cartesian` (the serde names; the proto's and the metrics' label).
    pub fn as_str(self) -> &'static str {
        match self {
            PlannedBy::Deft => "deft",
            PlannedBy::Classical(c) => c.as_str(),
        }
    }
}

impl From<ClassicalPlanner> for PlannedBy {
    fn from(p: ClassicalPlanner) -> Self {
        PlannedBy::Classical(p)
    }
}

impl Serialize for PlannedBy {
    fn serialize<S: Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        s.serialize_str(self.as_str())
    }
}

impl std::fmt::Display for PlannedBy {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.as_str())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_are_the_serde_names_and_round_trip() {
        let kinds = [
            PlannerKind::Auto,
            PlannerKind::Deft,
            PlannerKind::Classical(ClassicalPlanner::RrtConnect),
            PlannerKind::Classical(ClassicalPlanner::Cartesian),
        ];
        let names: Vec<_> = kinds.iter().map(|k| k.as_str()).collect();
        assert_eq!(names, ["auto", "deft", "rrt_connect", "cartesian"]);
        for k in kinds {
            assert_eq!(k.as_str().parse::<PlannerKind>(), Ok(k));
            let json = serde_json::to_string(&k).unwrap();
            assert_eq!(json, format!("\"{}\"", k.as_str()));
        }
        assert_eq!(
            "rrt".parse::<PlannerKind>(),
            Ok(PlannerKind::Classical(ClassicalPlanner::RrtConnect))
        );
        let e = "fastest".parse::<PlannerKind>().unwrap_err();
        assert_eq!(
            e.to_string(),
            "unknown planner `fastest`: expected auto, deft, rrt_connect or cartesian"
        );
        let by = [
            (PlannedBy::Deft, "deft"),
            (ClassicalPlanner::RrtConnect.into(), "rrt_connect"),
            (ClassicalPlanner::Cartesian.into(), "cartesian"),
        ];
        for (p, name) in by {
            assert_eq!((p.as_str(), p.to_string()), (name, name.to_string()));
            assert_eq!(serde_json::to_string(&p).unwrap(), format!("\"{name}\""));
        }
    }
}
