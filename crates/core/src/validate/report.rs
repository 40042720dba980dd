//! What the validator reports: a [`Check`] per check in a [`Report`] (serde JSON), and the running
//! worst value that every check accumulates while it runs.

use super::Tolerances;
use crate::problem::{Problem, Scaling, Task};
use crate::robot::{CollisionWorld, Robot};
use crate::trajectory::Trajectory;
use crate::trajectory::interp::Interpolation;
use serde::{Deserialize, Serialize};

/// The checks, in report order.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum CheckKind {
    /// The trajectory or the problem is malformed (lengths, non-finite values, times); nothing else ran.
    Input,
    Endpoints,
    EndVelocity,
    Positions,
    Velocities,
    VelocityConsistency,
    Accelerations,
    /// The accelerations of the controller's interpolation ([`deft_core::trajectory::interp`]) sampled at
    /// 1 kHz, within the nominal limits × the acceleration scaling.
    InterpolatedAccelerations,
    /// The jerks of the controller's interpolation at 1 kHz (consecutive 1 ms samples' acceleration
    /// difference over the period), within the nominal limits × the jerk scaling.
    Jerks,
    Duration,
    SelfCollision,
    /// Only when the robot has surface points ([`deft_core::robot::Robot::surface`]; the Panda does).
    SelfSurface,
    Floor,
    /// Only when the validator's world has a scene or attached objects (absent from the report
    /// otherwise).
    SceneCollision,
    Plane,
    Line,
    Orientation,
}

impl CheckKind {
    pub fn name(self) -> &'static str {
        match self {
            CheckKind::Input => "input",
            CheckKind::Endpoints => "endpoints",
            CheckKind::EndVelocity => "end_velocity",
            CheckKind::Positions => "positions",
            CheckKind::Velocities => "velocities",
            CheckKind::VelocityConsistency => "velocity_consistency",
            CheckKind::Accelerations => "accelerations",
            CheckKind::InterpolatedAccelerations => "interpolated_accelerations",
            CheckKind::Jerks => "jerks",
            CheckKind::Duration => "duration",
            CheckKind::SelfCollision => "self_collision",
            CheckKind::SelfSurface => "self_surface",
            CheckKind::Floor => "floor",
            CheckKind::SceneCollision => "scene_collision",
            CheckKind::Plane => "plane",
            CheckKind::Line => "line",
            CheckKind::Orientation => "orientation",
        }
    }

    pub(super) fn unit(self) -> &'static str {
        match self {
            CheckKind::Input => "",
            CheckKind::Endpoints | CheckKind::Positions => "rad",
            CheckKind::EndVelocity | CheckKind::Velocities | CheckKind::VelocityConsistency => {
                "rad/s"
            }
            CheckKind::Accelerations | CheckKind::InterpolatedAccelerations => "rad/s^2",
            CheckKind::Jerks => "rad/s^3",
            CheckKind::Duration => "s",
            CheckKind::SelfCollision
            | CheckKind::SelfSurface
            | CheckKind::Floor
            | CheckKind::SceneCollision
            | CheckKind::Plane
            | CheckKind::Line => "m",
            CheckKind::Orientation => "",
        }
    }
}

impl std::fmt::Display for CheckKind {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

/// How `worst` is compared with `limit`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Comparison {
    /// Passes when `worst ≤ limit`.
    AtMost,
    /// Passes when `worst ≥ limit`.
    AtLeast,
}

/// Where a value comes from, for the velocity checks.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Source {
    /// Computed from the positions and times.
    FiniteDifference,
    /// The trajectory's own velocities.
    Provided,
    /// Estimated from the positions (the end velocity of a trajectory without velocities).
    Estimated,
}

/// Where the worst value of a check occurred.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct Location {
    /// Waypoint index.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub waypoint: Option<usize>,
    /// Segment index k: between waypoints k and k + 1.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub segment: Option<usize>,
    /// For an interpolated configuration: the fraction along `segment`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub fraction: Option<f64>,
    /// Joint index (0-based).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub joint: Option<usize>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub joint_name: Option<String>,
    /// The link pair (self-collision).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub links: Option<[String; 2]>,
    /// The link (floor; scene collision: the robot link touching `object`, or the arm link touching
    /// `attached`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub link: Option<String>,
    /// The scene object's id (scene collision).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub object: Option<String>,
    /// The attached object's id (scene collision of an object held at the TCP).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub attached: Option<String>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub source: Option<Source>,
}

/// One check's outcome.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Check {
    pub name: CheckKind,
    pub passed: bool,
    /// The value closest to (or furthest past) the limit.
    pub worst: f64,
    /// The bound `worst` is compared with, tolerance included.
    pub limit: f64,
    pub comparison: Comparison,
    pub unit: String,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub at: Option<Location>,
    /// Extra words, e.g. why the input is malformed.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub detail: Option<String>,
}

/// The validation report: every check run, and the tolerances used.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Report {
    pub valid: bool,
    pub task: Task,
    pub waypoints: usize,
    /// Time of the last waypoint, s.
    pub duration: f64,
    /// Configurations checked for collisions (waypoints and interpolated ones).
    pub configurations_checked: usize,
    pub checks: Vec<Check>,
    pub tolerances: Tolerances,
    /// The sphere model the environment checks (`floor`, `scene_collision`) prune with: the robot's
    /// covering model (`panda-covering-v2`; `self_collision` always uses the tuned spheres). With
    /// surface points (`surface_model`) those checks' values are real-surface distances.
    #[serde(default)]
    pub environment_model: String,
    /// Metres added to every environment sphere's radius in those checks.
    #[serde(default)]
    pub robot_padding: f64,
    /// The surface points the `self_surface` check used, which also decide `floor` and
    /// `scene_collision` (`panda-surface-v2`; empty: no such check, the covering spheres decide).
    #[serde(default)]
    pub surface_model: String,
    /// How the controller interpolates the points, as the `interpolated_accelerations` and `jerks`
    /// checks did (`None`: malformed input, they did not run).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub interpolation: Option<Interpolation>,
    /// The problem's scaling factors the limits were multiplied by.
    #[serde(default)]
    pub scaling: Scaling,
}

impl Report {
    /// The check of that kind, if it ran.
    pub fn check(&self, kind: CheckKind) -> Option<&Check> {
        self.checks.iter().find(|c| c.name == kind)
    }

    /// Whether the check of that kind ran and passed.
    pub fn passed(&self, kind: CheckKind) -> bool {
        self.check(kind).is_some_and(|c| c.passed)
    }

    /// The failed checks.
    pub fn failures(&self) -> impl Iterator<Item = &Check> {
        self.checks.iter().filter(|c| !c.passed)
    }

    /// One line: "valid" or the failed checks with their worst values.
    pub fn summary(&self) -> String {
        if self.valid {
            return "valid".into();
        }
        let parts: Vec<String> = self
            .failures()
            .map(|c| {
                let op = match c.comparison {
                    Comparison::AtMost => "<=",
                    Comparison::AtLeast => ">=",
                };
                format!("{} {:.6} (needs {op} {:.6})", c.name, c.worst, c.limit)
            })
            .collect();
        format!("invalid: {}", parts.join("; "))
    }
}

/// A cheap, copyable location (indices only); names are looked up once per check.
#[derive(Debug, Clone, Copy, Default)]
pub(super) struct Loc {
    pub waypoint: Option<usize>,
    pub segment: Option<usize>,
    pub fraction: Option<f64>,
    pub joint: Option<usize>,
    pub links: Option<(usize, usize)>,
    pub link: Option<usize>,
    /// Scene object index (scene collision).
    pub object: Option<usize>,
    /// Attached object index (scene collision).
    pub attached: Option<usize>,
    pub source: Option<Source>,
}

impl Loc {
    /// With the names looked up in the robot model.
    fn location(&self, robot: &Robot) -> Location {
        let name = |l: usize| robot.links[l].name.clone();
        Location {
            waypoint: self.waypoint,
            segment: self.segment,
            fraction: self.fraction,
            joint: self.joint,
            joint_name: self.joint.and_then(|j| robot.joint_names.get(j).cloned()),
            links: self.links.map(|(a, b)| [name(a), name(b)]),
            link: self.link.map(name),
            object: None,
            attached: None,
            source: self.source,
        }
    }
}

/// The running worst of a check: the smallest margin (limit − value, sign per comparison).
#[derive(Debug, Clone, Copy)]
pub(super) struct Worst {
    pub margin: f64,
    value: f64,
    limit: f64,
    cmp: Comparison,
    loc: Option<Loc>,
}

impl Worst {
    /// No sample yet: passes, with `limit` reported.
    pub fn new(limit: f64, cmp: Comparison) -> Self {
        Worst {
            margin: f64::INFINITY,
            value: 0.0,
            limit,
            cmp,
            loc: None,
        }
    }

    /// A value that stands for the whole check, at no location.
    pub fn unlocated(value: f64, limit: f64, cmp: Comparison) -> Self {
        let margin = match cmp {
            Comparison::AtLeast => value - limit,
            Comparison::AtMost => limit - value,
        };
        Worst {
            margin,
            value,
            limit,
            cmp,
            loc: None,
        }
    }

    #[inline]
    pub fn at_most(&mut self, value: f64, limit: f64, loc: Loc) {
        let m = limit - value;
        if m < self.margin || m.is_nan() {
            *self = Worst {
                margin: m,
                value,
                limit,
                cmp: Comparison::AtMost,
                loc: Some(loc),
            };
        }
    }

    /// [`Worst::at_most`] with the location built only when it is kept (hot loops).
    #[inline]
    pub fn at_most_with(&mut self, value: f64, limit: f64, loc: impl FnOnce() -> Loc) {
        let m = limit - value;
        if m < self.margin || m.is_nan() {
            self.at_most(value, limit, loc());
        }
    }

    #[inline]
    pub fn at_least(&mut self, value: f64, limit: f64, loc: Loc) {
        let m = value - limit;
        if m < self.margin || m.is_nan() {
            *self = Worst {
                margin: m,
                value,
                limit,
                cmp: Comparison::AtLeast,
                loc: Some(loc),
            };
        }
    }

    #[inline]
    pub fn passed(&self) -> bool {
        self.margin >= 0.0
    }

    /// The finished check of `kind`, names looked up in the robot model.
    pub fn check(self, kind: CheckKind, robot: &Robot) -> Check {
        Check {
            name: kind,
            passed: self.passed(),
            worst: self.value,
            limit: self.limit,
            comparison: self.cmp,
            unit: kind.unit().to_string(),
            at: self.loc.as_ref().map(|l| l.location(robot)),
            detail: None,
        }
    }

    /// [`Worst::check`] with the scene's and the attached objects' ids looked up in `world`.
    pub fn check_in(self, kind: CheckKind, world: &CollisionWorld) -> Check {
        let mut c = self.check(kind, world.robot());
        if let (Some(at), Some(loc)) = (c.at.as_mut(), self.loc) {
            at.object = loc
                .object
                .and_then(|o| world.scene().map(|s| s.objects()[o].id.clone()));
            at.attached = loc
                .attached
                .map(|a| world.attached()[a].object().id.clone());
        }
        c
    }
}

impl Report {
    /// An empty report (valid, nothing checked yet) for `traj` under `problem`.
    pub(super) fn start(
        problem: &Problem,
        traj: &Trajectory,
        tol: &Tolerances,
        robot: &Robot,
    ) -> Self {
        let n = traj.positions.len();
        Report {
            valid: true,
            task: problem.task,
            waypoints: n,
            duration: traj.times[n - 1],
            configurations_checked: 0,
            checks: Vec::with_capacity(12),
            tolerances: *tol,
            environment_model: robot.environment_model.clone(),
            robot_padding: robot.robot_padding(),
            surface_model: robot.surface().map(|s| s.model.clone()).unwrap_or_default(),
            interpolation: Some(Interpolation::of(traj)),
            scaling: problem.scaling,
        }
    }

    /// The report of malformed input: one failed [`CheckKind::Input`] check saying why.
    pub(super) fn input_failure(
        problem: &Problem,
        traj: &Trajectory,
        tol: &Tolerances,
        robot: &Robot,
        why: String,
    ) -> Self {
        Report {
            valid: false,
            task: problem.task,
            waypoints: traj.positions.len(),
            duration: traj.times.last().copied().unwrap_or(0.0),
            configurations_checked: 0,
            checks: vec![Check {
                name: CheckKind::Input,
                passed: false,
                worst: 0.0,
                limit: 0.0,
                comparison: Comparison::AtMost,
                unit: String::new(),
                at: None,
                detail: Some(why),
            }],
            tolerances: *tol,
            environment_model: robot.environment_model.clone(),
            robot_padding: robot.robot_padding(),
            surface_model: robot.surface().map(|s| s.model.clone()).unwrap_or_default(),
            interpolation: None,
            scaling: problem.scaling,
        }
    }

    /// Add a finished check; whether it failed.
    pub(super) fn push(&mut self, check: Check) -> bool {
        let failed = !check.passed;
        self.valid &= check.passed;
        self.checks.push(check);
        failed
    }
}
