//! THE validator: every check of `EVALUATION.md` §2, with the tolerances as parameters. The planners,
//! the data generator's filter, the service and the evaluation all call [`Validator::validate`] (or its
//! early-exit form [`Validator::is_valid`]), so that "valid" means one thing everywhere.
//!
//! | check | rule (default tolerance) |
//! |---|---|
//! | `endpoints` | `max_j |q_0 − q_s|, |q_last − q_g| ≤ 1e-3` rad |
//! | `end_velocity` | `|qd|` at the first and last waypoint ≤ 0.05 rad/s (the provided velocities; without them, the one-sided second-order difference of the positions, exact for a start at constant acceleration) |
//! | `positions` | every waypoint inside ξ's position range ± 1e-6 rad |
//! | `velocities` | segment velocities `(q_{k+1} − q_k)/(t_{k+1} − t_k)` and provided velocities inside ξ's velocity range widened by 1 % of each bound's magnitude; a bound of 0 (one-sided range) is widened by 1 % of the nominal limit, so that numeric noise passes |
//! | `velocity_consistency` | (only with provided velocities) at interior waypoints `|qd_k − c_k| ≤ 0.1 rad/s + 10 %·|c_k|`, `c_k` the central difference of the positions (exact for quadratics on uneven grids) |
//! | `accelerations` | finite-difference accelerations at interior waypoints (change of segment velocity over the distance between segment midpoints) within the nominal limits + 1 % |
//! | `self_collision` | smallest signed distance of the checked sphere pairs ≥ 0 at every waypoint and at interpolated configurations at most 0.05 rad apart (max-norm) |
//! | `floor` | lowest sphere surface of the floor-checked links (link 2 onward, hand and fingers) ≥ z = 0, at the same configurations |
//! | `duration` | time of the last waypoint ≤ max_duration (+ 0 s) |
//! | `plane` | (constrained) `|z_tcp − z_tcp(q_s)| ≤ 0.01` m at every waypoint |
//! | `line` | (constrained) xy distance of the TCP from the segment TCP(q_s)–TCP(q_g) ≤ 0.02 m at every waypoint |
//! | `orientation` | (constrained) `‖R_tcp − R_tcp(q_s)‖_F ≤ 0.1` at every waypoint |
//!
//! Each [`Check`] reports `worst` (the value closest to, or furthest past, its limit), `limit` (the
//! bound it is compared with, tolerance included), the comparison, and where: the waypoint, the segment
//! (and fraction along it for interpolated configurations), the joint, the link pair or link.
//!
//! Cost: one FK per checked configuration, shared by the collision, floor and constrained checks;
//! link poses and sphere centres computed lazily; bounding spheres prune pairs against the smallest
//! distance found so far over the whole trajectory; no allocation per configuration.

// Joint-indexed loops over several parallel arrays read clearer with an index.
#![allow(clippy::needless_range_loop)]

use crate::problem::{Problem, Task};
use crate::robot::{DOF, Frames, Joints, Robot, Transform, interpolation_steps};
use crate::trajectory::Trajectory;
use nalgebra::Point3;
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
    Duration,
    SelfCollision,
    Floor,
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
            CheckKind::Duration => "duration",
            CheckKind::SelfCollision => "self_collision",
            CheckKind::Floor => "floor",
            CheckKind::Plane => "plane",
            CheckKind::Line => "line",
            CheckKind::Orientation => "orientation",
        }
    }

    fn unit(self) -> &'static str {
        match self {
            CheckKind::Input => "",
            CheckKind::Endpoints | CheckKind::Positions => "rad",
            CheckKind::EndVelocity | CheckKind::Velocities | CheckKind::VelocityConsistency => {
                "rad/s"
            }
            CheckKind::Accelerations => "rad/s^2",
            CheckKind::Duration => "s",
            CheckKind::SelfCollision | CheckKind::Floor | CheckKind::Plane | CheckKind::Line => "m",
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
    /// The link (floor).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub link: Option<String>,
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
struct Loc {
    waypoint: Option<usize>,
    segment: Option<usize>,
    fraction: Option<f64>,
    joint: Option<usize>,
    links: Option<(usize, usize)>,
    link: Option<usize>,
    source: Option<Source>,
}

/// The running worst of a check: the smallest margin (limit − value, sign per comparison).
#[derive(Debug, Clone, Copy)]
struct Worst {
    margin: f64,
    value: f64,
    limit: f64,
    cmp: Comparison,
    loc: Option<Loc>,
}

impl Worst {
    /// No sample yet: passes, with `limit` reported.
    fn new(limit: f64, cmp: Comparison) -> Self {
        Worst {
            margin: f64::INFINITY,
            value: 0.0,
            limit,
            cmp,
            loc: None,
        }
    }

    #[inline]
    fn at_most(&mut self, value: f64, limit: f64, loc: Loc) {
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

    #[inline]
    fn at_least(&mut self, value: f64, limit: f64, loc: Loc) {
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
    fn passed(&self) -> bool {
        self.margin >= 0.0
    }
}

/// Per-call scratch for FK and the sphere model: link poses and sphere centres computed lazily for
/// the current configuration (generation stamps instead of clearing).
struct Kin<'a> {
    robot: &'a Robot,
    offsets: &'a [usize],
    frames: Frames,
    stamp: u32,
    poses: Vec<Transform>,
    pose_stamp: Vec<u32>,
    centers: Vec<Point3<f64>>,
    center_stamp: Vec<u32>,
}

impl<'a> Kin<'a> {
    fn new(robot: &'a Robot, offsets: &'a [usize], spheres: usize) -> Self {
        let n = robot.links.len();
        Kin {
            robot,
            offsets,
            frames: Frames {
                world_from_moving: [Transform::identity(); DOF + 1],
            },
            stamp: 0,
            poses: vec![Transform::identity(); n],
            pose_stamp: vec![0; n],
            centers: vec![Point3::origin(); spheres],
            center_stamp: vec![0; n],
        }
    }

    #[inline]
    fn set(&mut self, q: &Joints) {
        self.frames = self.robot.frames(q);
        self.stamp = self.stamp.wrapping_add(1);
        if self.stamp == 0 {
            // Wrapped: forget everything.
            self.pose_stamp.iter_mut().for_each(|s| *s = u32::MAX);
            self.center_stamp.iter_mut().for_each(|s| *s = u32::MAX);
            self.stamp = 1;
        }
    }

    #[inline]
    fn pose(&mut self, link: usize) -> Transform {
        if self.pose_stamp[link] != self.stamp {
            self.poses[link] = self.robot.link_pose(&self.frames, link);
            self.pose_stamp[link] = self.stamp;
        }
        self.poses[link]
    }

    #[inline]
    fn ensure_centers(&mut self, link: usize) {
        if self.center_stamp[link] != self.stamp {
            let pose = self.pose(link);
            let off = self.offsets[link];
            for (k, s) in self.robot.links[link].spheres.iter().enumerate() {
                self.centers[off + k] = pose * s.center;
            }
            self.center_stamp[link] = self.stamp;
        }
    }

    /// The closest checked pair whose signed distance is below `below` (bounding spheres prune the
    /// rest), or `None`. With `stop_on_overlap`, returns at the first overlap.
    fn closest_pair_below(
        &mut self,
        below: f64,
        stop_on_overlap: bool,
    ) -> Option<(f64, usize, usize)> {
        let robot = self.robot;
        let mut best = below;
        let mut found = None;
        for &(a, b) in &robot.collision_pairs {
            let (la, lb) = (&robot.links[a], &robot.links[b]);
            if la.spheres.is_empty() || lb.spheres.is_empty() {
                continue;
            }
            let pa = self.pose(a) * la.bounding.center;
            let pb = self.pose(b) * lb.bounding.center;
            let bound = (pa - pb).norm() - la.bounding.radius - lb.bounding.radius;
            if bound >= best {
                continue;
            }
            self.ensure_centers(a);
            self.ensure_centers(b);
            let (oa, ob) = (self.offsets[a], self.offsets[b]);
            let ca = &self.centers[oa..oa + la.spheres.len()];
            let cb = &self.centers[ob..ob + lb.spheres.len()];
            let mut d_min = f64::INFINITY;
            for (c1, s1) in ca.iter().zip(&la.spheres) {
                for (c2, s2) in cb.iter().zip(&lb.spheres) {
                    let d = (c1 - c2).norm() - s1.radius - s2.radius;
                    d_min = d_min.min(d);
                }
            }
            if d_min < best {
                best = d_min;
                found = Some((d_min, a, b));
                if stop_on_overlap && d_min < 0.0 {
                    return found;
                }
            }
        }
        found
    }

    /// The lowest sphere surface (height above the floor) of the floor links if below `below`.
    fn lowest_below(&mut self, below: f64) -> Option<(f64, usize)> {
        let robot = self.robot;
        let mut best = below;
        let mut found = None;
        for &l in &robot.floor_links {
            let link = &robot.links[l];
            if link.spheres.is_empty() {
                continue;
            }
            let pose = self.pose(l);
            let zb = (pose * link.bounding.center).z - link.bounding.radius - robot.floor_z;
            if zb >= best {
                continue;
            }
            for s in &link.spheres {
                let z = (pose * s.center).z - s.radius - robot.floor_z;
                if z < best {
                    best = z;
                    found = Some((z, l));
                }
            }
        }
        found
    }
}

/// The validator: a robot and the tolerances.
#[derive(Debug, Clone)]
pub struct Validator<'r> {
    robot: &'r Robot,
    tol: Tolerances,
    /// Start of each link's spheres in the flat centre buffer.
    offsets: Vec<usize>,
    spheres: usize,
    /// Most interpolation steps a segment can need inside the nominal ranges; a segment jumping
    /// further (its waypoints are outside the ranges, which the positions check reports) is checked
    /// at this many configurations, so that absurd input cannot stall the validator.
    max_steps: usize,
}

/// The TCP references of a constrained problem.
struct Reference {
    z: f64,
    a: [f64; 2],
    b: [f64; 2],
    rot: nalgebra::Matrix3<f64>,
}

impl Reference {
    #[inline]
    fn line_distance(&self, p: [f64; 2]) -> f64 {
        let d = [self.b[0] - self.a[0], self.b[1] - self.a[1]];
        let e = [p[0] - self.a[0], p[1] - self.a[1]];
        let l2 = d[0] * d[0] + d[1] * d[1];
        let s = if l2 > 0.0 {
            ((e[0] * d[0] + e[1] * d[1]) / l2).clamp(0.0, 1.0)
        } else {
            0.0
        };
        ((e[0] - s * d[0]).powi(2) + (e[1] - s * d[1]).powi(2)).sqrt()
    }
}

impl<'r> Validator<'r> {
    /// With the default tolerances (`EVALUATION.md` §2).
    pub fn new(robot: &'r Robot) -> Self {
        let mut offsets = Vec::with_capacity(robot.links.len());
        let mut total = 0;
        for l in &robot.links {
            offsets.push(total);
            total += l.spheres.len();
        }
        let mut v = Validator {
            robot,
            tol: Tolerances::default(),
            offsets,
            spheres: total,
            max_steps: 1,
        };
        v.max_steps = v.steps_cap();
        v
    }

    fn steps_cap(&self) -> usize {
        let l = &self.robot.limits;
        let span = (0..DOF)
            .map(|j| l.q_max[j] - l.q_min[j])
            .fold(0.0, f64::max);
        ((span / self.tol.interpolation_resolution).ceil() as usize).max(1)
    }

    /// With the given tolerances, checked.
    pub fn with_tolerances(robot: &'r Robot, tol: Tolerances) -> Result<Self, ToleranceError> {
        tol.check()?;
        let mut v = Validator::new(robot);
        v.tol = tol;
        v.max_steps = v.steps_cap();
        Ok(v)
    }

    pub fn tolerances(&self) -> &Tolerances {
        &self.tol
    }

    pub fn robot(&self) -> &'r Robot {
        self.robot
    }

    /// Run every check and report each one.
    pub fn validate(&self, problem: &Problem, traj: &Trajectory) -> Report {
        self.run(problem, traj, false)
    }

    /// Whether the trajectory passes every check, stopping at the first failure (the cheap checks
    /// first, then the configurations, each stopping at its first overlap): for filters.
    pub fn is_valid(&self, problem: &Problem, traj: &Trajectory) -> bool {
        self.run(problem, traj, true).valid
    }

    /// The first failing check in the early-exit order of [`Validator::is_valid`] (its worst value is
    /// the first violation found, not necessarily the largest), or `None` when valid.
    pub fn first_failure(&self, problem: &Problem, traj: &Trajectory) -> Option<Check> {
        let r = self.run(problem, traj, true);
        r.checks.into_iter().find(|c| !c.passed)
    }

    fn location(&self, loc: &Loc) -> Location {
        let name = |l: usize| self.robot.links[l].name.clone();
        Location {
            waypoint: loc.waypoint,
            segment: loc.segment,
            fraction: loc.fraction,
            joint: loc.joint,
            joint_name: loc
                .joint
                .and_then(|j| self.robot.joint_names.get(j).cloned()),
            links: loc.links.map(|(a, b)| [name(a), name(b)]),
            link: loc.link.map(name),
            source: loc.source,
        }
    }

    fn finish(&self, kind: CheckKind, w: &Worst) -> Check {
        Check {
            name: kind,
            passed: w.passed(),
            worst: w.value,
            limit: w.limit,
            comparison: w.cmp,
            unit: kind.unit().to_string(),
            at: w.loc.as_ref().map(|l| self.location(l)),
            detail: None,
        }
    }

    fn input_failure(&self, problem: &Problem, traj: &Trajectory, why: String) -> Report {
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
            tolerances: self.tol,
        }
    }

    fn run(&self, problem: &Problem, traj: &Trajectory, fast: bool) -> Report {
        if let Err(why) = check_input(self.robot, problem, traj) {
            return self.input_failure(problem, traj, why);
        }
        let tol = &self.tol;
        let n = traj.positions.len();
        let (q, t) = (&traj.positions, &traj.times);
        let xi = &problem.embodiment;
        let nominal = &self.robot.limits;
        let mut report = Report {
            valid: true,
            task: problem.task,
            waypoints: n,
            duration: t[n - 1],
            configurations_checked: 0,
            checks: Vec::with_capacity(12),
            tolerances: *tol,
        };
        // Push a finished check; in fast mode, tell the caller to stop at a failure.
        let push = |report: &mut Report, kind: CheckKind, w: &Worst| -> bool {
            let c = self.finish(kind, w);
            report.valid &= c.passed;
            report.checks.push(c);
            fast && !report.valid
        };

        // Endpoints.
        let mut w = Worst::new(tol.endpoint_position, Comparison::AtMost);
        for j in 0..DOF {
            let loc = |k| Loc {
                waypoint: Some(k),
                joint: Some(j),
                ..Loc::default()
            };
            w.at_most(
                (q[0][j] - problem.start[j]).abs(),
                tol.endpoint_position,
                loc(0),
            );
            w.at_most(
                (q[n - 1][j] - problem.goal[j]).abs(),
                tol.endpoint_position,
                loc(n - 1),
            );
        }
        if push(&mut report, CheckKind::Endpoints, &w) {
            return report;
        }

        // End velocity: provided, or estimated from the positions.
        let mut w = Worst::new(tol.endpoint_velocity, Comparison::AtMost);
        let (v0, v1, source) = match &traj.velocities {
            Some(v) => (v[0], v[n - 1], Source::Provided),
            None => {
                let (a, b) = end_velocity_estimates(t, q);
                (a, b, Source::Estimated)
            }
        };
        for j in 0..DOF {
            for (k, v) in [(0, v0[j]), (n - 1, v1[j])] {
                let loc = Loc {
                    waypoint: Some(k),
                    joint: Some(j),
                    source: Some(source),
                    ..Loc::default()
                };
                w.at_most(v.abs(), tol.endpoint_velocity, loc);
            }
        }
        if push(&mut report, CheckKind::EndVelocity, &w) {
            return report;
        }

        // Positions inside ξ.
        let mut w = Worst::new(tol.position, Comparison::AtMost);
        for (k, qk) in q.iter().enumerate() {
            for j in 0..DOF {
                let loc = Loc {
                    waypoint: Some(k),
                    joint: Some(j),
                    ..Loc::default()
                };
                w.at_most(qk[j], xi.q_max[j] + tol.position, loc);
                w.at_least(qk[j], xi.q_min[j] - tol.position, loc);
            }
        }
        if push(&mut report, CheckKind::Positions, &w) {
            return report;
        }

        // Velocities inside ξ's velocity range (segment and provided).
        let vhi: Joints = std::array::from_fn(|j| {
            let b = xi.qd_max[j];
            let scale = if b > 0.0 { b } else { nominal.qd_max[j] };
            b + tol.velocity_fraction * scale
        });
        let vlo: Joints = std::array::from_fn(|j| {
            let b = xi.qd_min[j];
            let scale = if b < 0.0 { -b } else { nominal.qd_max[j] };
            b - tol.velocity_fraction * scale
        });
        let mut w = Worst::new(vhi[0], Comparison::AtMost);
        for k in 0..n - 1 {
            let dt = t[k + 1] - t[k];
            for j in 0..DOF {
                let v = (q[k + 1][j] - q[k][j]) / dt;
                let loc = Loc {
                    segment: Some(k),
                    joint: Some(j),
                    source: Some(Source::FiniteDifference),
                    ..Loc::default()
                };
                w.at_most(v, vhi[j], loc);
                w.at_least(v, vlo[j], loc);
            }
        }
        if let Some(vs) = &traj.velocities {
            for (k, vk) in vs.iter().enumerate() {
                for j in 0..DOF {
                    let loc = Loc {
                        waypoint: Some(k),
                        joint: Some(j),
                        source: Some(Source::Provided),
                        ..Loc::default()
                    };
                    w.at_most(vk[j], vhi[j], loc);
                    w.at_least(vk[j], vlo[j], loc);
                }
            }
        }
        if push(&mut report, CheckKind::Velocities, &w) {
            return report;
        }

        // Provided velocities vs central differences.
        if let Some(vs) = &traj.velocities {
            let mut w = Worst::new(tol.velocity_consistency_abs, Comparison::AtMost);
            for k in 1..n - 1 {
                let (h0, h1) = (t[k] - t[k - 1], t[k + 1] - t[k]);
                for j in 0..DOF {
                    let (q0, q1, q2) = (q[k - 1][j], q[k][j], q[k + 1][j]);
                    let c = (h0 * h0 * (q2 - q1) + h1 * h1 * (q1 - q0)) / (h0 * h1 * (h0 + h1));
                    let err = (vs[k][j] - c).abs();
                    let lim = tol.velocity_consistency_abs + tol.velocity_consistency_rel * c.abs();
                    let loc = Loc {
                        waypoint: Some(k),
                        joint: Some(j),
                        source: Some(Source::Provided),
                        ..Loc::default()
                    };
                    w.at_most(err, lim, loc);
                }
            }
            if push(&mut report, CheckKind::VelocityConsistency, &w) {
                return report;
            }
        }

        // Accelerations within the nominal limits.
        let ahi: Joints =
            std::array::from_fn(|j| nominal.qdd_max[j] * (1.0 + tol.acceleration_fraction));
        let mut w = Worst::new(ahi[0], Comparison::AtMost);
        for k in 1..n - 1 {
            let (h0, h1) = (t[k] - t[k - 1], t[k + 1] - t[k]);
            let h = 0.5 * (t[k + 1] - t[k - 1]);
            for j in 0..DOF {
                let v0 = (q[k][j] - q[k - 1][j]) / h0;
                let v1 = (q[k + 1][j] - q[k][j]) / h1;
                let a = (v1 - v0) / h;
                let loc = Loc {
                    waypoint: Some(k),
                    joint: Some(j),
                    ..Loc::default()
                };
                w.at_most(a.abs(), ahi[j], loc);
            }
        }
        if push(&mut report, CheckKind::Accelerations, &w) {
            return report;
        }

        // Duration.
        let mut w = Worst::new(problem.max_duration, Comparison::AtMost);
        w.at_most(
            t[n - 1],
            problem.max_duration + tol.duration,
            Loc {
                waypoint: Some(n - 1),
                ..Loc::default()
            },
        );
        if push(&mut report, CheckKind::Duration, &w) {
            return report;
        }

        // Configurations: self-collision and floor at waypoints and interpolated configurations,
        // TCP constraints at waypoints, one FK each.
        let constrained = problem.task == Task::Constrained;
        let reference = constrained.then(|| {
            let s = self.robot.tcp(&problem.start);
            let g = self.robot.tcp(&problem.goal);
            Reference {
                z: s.translation.z,
                a: [s.translation.x, s.translation.y],
                b: [g.translation.x, g.translation.y],
                rot: *s.rotation.matrix(),
            }
        });
        let tcp_link = self.robot.tcp_link();
        let mut kin = Kin::new(self.robot, &self.offsets, self.spheres);
        let mut wc = Worst::new(0.0, Comparison::AtLeast);
        let mut wf = Worst::new(0.0, Comparison::AtLeast);
        let mut wp = Worst::new(tol.plane, Comparison::AtMost);
        let mut wl = Worst::new(tol.line, Comparison::AtMost);
        let mut wo = Worst::new(tol.orientation, Comparison::AtMost);
        let mut configs = 0usize;
        'outer: for k in 0..n {
            let steps = if k + 1 < n {
                interpolation_steps(&q[k], &q[k + 1], tol.interpolation_resolution)
                    .min(self.max_steps)
            } else {
                1
            };
            for i in 0..steps {
                let (cfg, loc) = if i == 0 {
                    (
                        q[k],
                        Loc {
                            waypoint: Some(k),
                            ..Loc::default()
                        },
                    )
                } else {
                    let s = i as f64 / steps as f64;
                    (
                        std::array::from_fn(|j| q[k][j] + (q[k + 1][j] - q[k][j]) * s),
                        Loc {
                            segment: Some(k),
                            fraction: Some(s),
                            ..Loc::default()
                        },
                    )
                };
                kin.set(&cfg);
                configs += 1;
                // In fast mode look only for overlaps (distance < 0).
                let below = if fast { 0.0 } else { wc.margin };
                if let Some((d, a, b)) = kin.closest_pair_below(below, fast) {
                    wc.at_least(
                        d,
                        0.0,
                        Loc {
                            links: Some((a, b)),
                            ..loc
                        },
                    );
                }
                let below = if fast { 0.0 } else { wf.margin };
                if let Some((z, l)) = kin.lowest_below(below) {
                    wf.at_least(
                        z,
                        0.0,
                        Loc {
                            link: Some(l),
                            ..loc
                        },
                    );
                }
                if i == 0
                    && let Some(r) = &reference
                {
                    let p = kin.pose(tcp_link);
                    wp.at_most((p.translation.z - r.z).abs(), tol.plane, loc);
                    wl.at_most(
                        r.line_distance([p.translation.x, p.translation.y]),
                        tol.line,
                        loc,
                    );
                    wo.at_most((p.rotation.matrix() - r.rot).norm(), tol.orientation, loc);
                }
                if fast
                    && !(wc.passed() && wf.passed() && wp.passed() && wl.passed() && wo.passed())
                {
                    break 'outer;
                }
            }
        }
        report.configurations_checked = configs;
        let mut kinds = vec![(CheckKind::SelfCollision, wc), (CheckKind::Floor, wf)];
        if constrained {
            kinds.extend([
                (CheckKind::Plane, wp),
                (CheckKind::Line, wl),
                (CheckKind::Orientation, wo),
            ]);
        }
        for (kind, w) in &kinds {
            if push(&mut report, *kind, w) {
                return report;
            }
        }
        report
    }
}

/// Velocities at the first and last waypoint estimated from the positions: the derivative of the
/// quadratic through the first (last) three waypoints (exact for motion at constant acceleration, so a
/// rest-to-rest start reads 0), or the segment velocity for a two-point trajectory.
fn end_velocity_estimates(t: &[f64], q: &[Joints]) -> (Joints, Joints) {
    let n = q.len();
    if n < 3 {
        let v: Joints = std::array::from_fn(|j| (q[1][j] - q[0][j]) / (t[1] - t[0]));
        return (v, v);
    }
    let (h0, h1) = (t[1] - t[0], t[2] - t[1]);
    let start = std::array::from_fn(|j| {
        -(2.0 * h0 + h1) / (h0 * (h0 + h1)) * q[0][j] + (h0 + h1) / (h0 * h1) * q[1][j]
            - h0 / (h1 * (h0 + h1)) * q[2][j]
    });
    let (h0, h1) = (t[n - 2] - t[n - 3], t[n - 1] - t[n - 2]);
    let end = std::array::from_fn(|j| {
        h1 / (h0 * (h0 + h1)) * q[n - 3][j] - (h0 + h1) / (h0 * h1) * q[n - 2][j]
            + (2.0 * h1 + h0) / (h1 * (h0 + h1)) * q[n - 1][j]
    });
    (start, end)
}

/// Guard against a hand-built (unchecked) trajectory or problem: the checks index and divide freely.
fn check_input(robot: &Robot, problem: &Problem, traj: &Trajectory) -> Result<(), String> {
    let n = traj.positions.len();
    if n < 2 {
        return Err(format!("trajectory has {n} points, at least 2 are needed"));
    }
    if traj.times.len() != n {
        return Err(format!(
            "trajectory has {} times for {n} points",
            traj.times.len()
        ));
    }
    for (name, arr) in [
        ("velocities", &traj.velocities),
        ("accelerations", &traj.accelerations),
    ] {
        if let Some(a) = arr
            && a.len() != n
        {
            return Err(format!("trajectory has {} {name} for {n} points", a.len()));
        }
    }
    for (k, &tk) in traj.times.iter().enumerate() {
        if !tk.is_finite() {
            return Err(format!("points[{k}].time_from_start is {tk}"));
        }
        if k > 0 && tk <= traj.times[k - 1] {
            return Err(format!(
                "points[{k}].time_from_start = {tk} does not increase from {}",
                traj.times[k - 1]
            ));
        }
    }
    for (name, arr) in [
        ("positions", Some(&traj.positions)),
        ("velocities", traj.velocities.as_ref()),
    ] {
        for (k, p) in arr.into_iter().flatten().enumerate() {
            if let Some((j, x)) = p.iter().enumerate().find(|(_, x)| !x.is_finite()) {
                return Err(format!("points[{k}].{name}[{j}] is {x}"));
            }
        }
    }
    problem
        .embodiment
        .validate(&robot.limits)
        .map_err(|e| format!("problem: {e}"))?;
    for (name, q) in [("start", &problem.start), ("goal", &problem.goal)] {
        if let Some((j, x)) = q.iter().enumerate().find(|(_, x)| !x.is_finite()) {
            return Err(format!("problem: {name}[{j}] is {x}"));
        }
    }
    if !(problem.max_duration.is_finite() && problem.max_duration > 0.0) {
        return Err(format!(
            "problem: max_duration {} is not a positive number",
            problem.max_duration
        ));
    }
    Ok(())
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;
    use crate::embodiment::{Embodiment, JointFailure};
    use crate::trajectory::timing::{min_jerk_path_with, min_jerk_rest_to_rest};
    use nalgebra::{Matrix3, Matrix6, Vector3, Vector6};

    pub const READY: Joints = [0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785];

    pub fn robot() -> Robot {
        Robot::panda().unwrap()
    }

    fn nominal(r: &Robot, start: Joints, goal: Joints, task: Task, d: f64) -> Problem {
        Problem::nominal(r, start, goal, task, d).unwrap()
    }

    /// A free-space motion that passes every check: READY to a nearby pose, min-jerk, 3 s, 64 points.
    pub fn clean_unconstrained(r: &Robot) -> (Problem, Trajectory) {
        let mut goal = READY;
        goal[0] += 1.0;
        goal[1] += 0.3;
        goal[3] += 0.4;
        goal[5] -= 0.3;
        let t = min_jerk_rest_to_rest(&READY, &goal, 3.0, 64).unwrap();
        (nominal(r, READY, goal, Task::Unconstrained, 5.0), t)
    }

    /// Damped-least-squares IK tracking `target(s)` (TCP position, orientation of the start kept) at
    /// the min-jerk profile s(τ_k), k = 0..n: a level, straight push. Positions only, uniform times.
    pub fn tcp_track(
        r: &Robot,
        q0: Joints,
        n: usize,
        duration: f64,
        target: impl Fn(f64) -> Vector3<f64>,
    ) -> Trajectory {
        let tcp = r.tcp_link();
        let rot = *r.tcp(&q0).rotation.matrix();
        let mut q = q0;
        let mut out = vec![q0];
        for k in 1..n {
            let tau = k as f64 / (n - 1) as f64;
            let s = tau * tau * tau * (10.0 - 15.0 * tau + 6.0 * tau * tau);
            let p = target(s);
            for _ in 0..30 {
                let pose = r.tcp(&q);
                let ep = p - pose.translation.vector;
                let re: Matrix3<f64> = rot * pose.rotation.matrix().transpose();
                let w = 0.5
                    * Vector3::new(
                        re[(2, 1)] - re[(1, 2)],
                        re[(0, 2)] - re[(2, 0)],
                        re[(1, 0)] - re[(0, 1)],
                    );
                let e = Vector6::new(ep.x, ep.y, ep.z, w.x, w.y, w.z);
                if e.norm() < 1e-10 {
                    break;
                }
                let j = r.jacobian(&q, tcp);
                let jjt: Matrix6<f64> = j * j.transpose() + Matrix6::identity() * 1e-6;
                let dq = j.transpose() * jjt.try_inverse().unwrap() * e;
                for i in 0..DOF {
                    q[i] += dq[i];
                }
            }
            out.push(q);
        }
        Trajectory::from_positions(out, duration / (n - 1) as f64).unwrap()
    }

    /// A constrained push that passes every check: the TCP 0.15 m along x and 0.1 m along y at constant
    /// height and orientation, 64 waypoints over 4 s.
    pub fn clean_constrained(r: &Robot) -> (Problem, Trajectory) {
        let p0 = r.tcp(&READY).translation.vector;
        let d = Vector3::new(0.15, 0.1, 0.0);
        let t = tcp_track(r, READY, 64, 4.0, |s| p0 + d * s);
        let goal = *t.positions.last().unwrap();
        (nominal(r, READY, goal, Task::Constrained, 5.0), t)
    }

    /// The trajectory without provided velocities and accelerations.
    fn bare(mut t: Trajectory) -> Trajectory {
        t.velocities = None;
        t.accelerations = None;
        t
    }

    fn failed(report: &Report) -> Vec<CheckKind> {
        report.failures().map(|c| c.name).collect()
    }

    /// The one check that fails, with the fast path agreeing.
    fn only_failure(v: &Validator, p: &Problem, t: &Trajectory, kind: CheckKind) -> Check {
        let report = v.validate(p, t);
        assert_eq!(failed(&report), vec![kind], "{}", report.summary());
        assert!(!report.valid);
        assert!(!v.is_valid(p, t));
        assert_eq!(v.first_failure(p, t).map(|c| c.name), Some(kind));
        report.check(kind).unwrap().clone()
    }

    #[test]
    fn clean_trajectories_pass_every_check() {
        let r = robot();
        let v = Validator::new(&r);
        let (p, t) = clean_unconstrained(&r);
        let report = v.validate(&p, &t);
        assert!(report.valid, "{}", report.summary());
        assert!(v.is_valid(&p, &t));
        assert!(v.first_failure(&p, &t).is_none());
        let names: Vec<_> = report.checks.iter().map(|c| c.name).collect();
        use CheckKind::*;
        assert_eq!(
            names,
            vec![
                Endpoints,
                EndVelocity,
                Positions,
                Velocities,
                VelocityConsistency,
                Accelerations,
                Duration,
                SelfCollision,
                Floor
            ]
        );
        assert!(report.configurations_checked >= 64);
        // The closest pair and the lowest link are reported even when passing.
        let sc = report.check(SelfCollision).unwrap();
        assert!(sc.worst > 0.0 && sc.at.as_ref().unwrap().links.is_some());
        assert!(
            report
                .check(Floor)
                .unwrap()
                .at
                .as_ref()
                .unwrap()
                .link
                .is_some()
        );

        let (p, t) = clean_constrained(&r);
        let report = v.validate(&p, &t);
        assert!(report.valid, "{}", report.summary());
        for kind in [Plane, Line, Orientation] {
            let c = report.check(kind).unwrap();
            assert!(c.passed && c.worst < 1e-6, "{kind}: {}", c.worst);
        }
        // Without velocities there is no consistency check; the end velocity is estimated.
        assert!(report.check(VelocityConsistency).is_none());
        let ev = report.check(EndVelocity).unwrap();
        assert_eq!(ev.at.as_ref().unwrap().source, Some(Source::Estimated));
    }

    #[test]
    fn endpoints_trip_on_a_missed_goal() {
        let r = robot();
        let v = Validator::new(&r);
        let (mut p, t) = clean_unconstrained(&r);
        p.goal[4] += 2e-3;
        let c = only_failure(&v, &p, &t, CheckKind::Endpoints);
        assert!((c.worst - 2e-3).abs() < 1e-12 && c.limit == 1e-3);
        let at = c.at.unwrap();
        assert_eq!((at.waypoint, at.joint), (Some(63), Some(4)));
        assert_eq!(at.joint_name.as_deref(), Some("panda_joint5"));
        // Within tolerance passes.
        p.goal[4] -= 1.5e-3;
        assert!(v.validate(&p, &t).valid);
    }

    #[test]
    fn end_velocity_trips_on_a_moving_start() {
        let r = robot();
        let v = Validator::new(&r);
        let (p, mut t) = clean_unconstrained(&r);
        t.velocities.as_mut().unwrap()[0][1] = 0.08;
        let c = only_failure(&v, &p, &t, CheckKind::EndVelocity);
        let at = c.at.unwrap();
        assert_eq!(
            (at.waypoint, at.joint, at.source),
            (Some(0), Some(1), Some(Source::Provided))
        );
        assert_eq!(c.worst, 0.08);
        // Without velocities: a constant-velocity motion is estimated as moving at both ends.
        let mut goal = READY;
        goal[2] += 0.4;
        let t = Trajectory::from_positions(
            (0..20)
                .map(|k| std::array::from_fn(|j| READY[j] + (goal[j] - READY[j]) * k as f64 / 19.0))
                .collect(),
            0.1,
        )
        .unwrap();
        let p = nominal(&r, READY, goal, Task::Unconstrained, 5.0);
        let c = only_failure(&v, &p, &t, CheckKind::EndVelocity);
        assert!((c.worst - 0.4 / 1.9).abs() < 1e-9, "{}", c.worst);
        assert_eq!(c.at.unwrap().source, Some(Source::Estimated));
    }

    #[test]
    fn positions_trip_outside_the_failed_range() {
        let r = robot();
        let v = Validator::new(&r);
        let (p, t) = clean_unconstrained(&r);
        // Joint 4's range reduced so that the middle of the motion leaves it (start and goal inside).
        let mut bumped = bare(t.clone());
        for (k, q) in bumped.positions.iter_mut().enumerate() {
            q[3] -= 0.5 * (std::f64::consts::PI * k as f64 / 63.0).sin().powi(2);
        }
        let lo = p.start[3].min(p.goal[3]) - 0.1;
        let e = Embodiment::from_failures(
            &[JointFailure::PositionRange {
                joint: 3,
                min: lo,
                max: -0.0698,
            }],
            &r.limits,
        )
        .unwrap();
        let p = Problem::new(p.start, p.goal, e, Task::Unconstrained, 5.0).unwrap();
        assert!(v.validate(&p, &t).valid);
        let c = only_failure(&v, &p, &bumped, CheckKind::Positions);
        assert_eq!(c.comparison, Comparison::AtLeast);
        assert!((c.limit - (lo - 1e-6)).abs() < 1e-12);
        let at = c.at.unwrap();
        assert_eq!(at.joint, Some(3));
        assert!((20..44).contains(&at.waypoint.unwrap()), "{at:?}");
        // A locked joint held exactly passes.
        let mut locked_goal = p.goal;
        locked_goal[6] = READY[6];
        let e = Embodiment::from_failures(
            &[JointFailure::Locked {
                joint: 6,
                angle: READY[6],
            }],
            &r.limits,
        )
        .unwrap();
        let t = min_jerk_rest_to_rest(&READY, &locked_goal, 3.0, 64).unwrap();
        let p = Problem::new(READY, locked_goal, e, Task::Unconstrained, 5.0).unwrap();
        assert!(v.validate(&p, &t).valid, "{}", v.validate(&p, &t).summary());
    }

    #[test]
    fn velocities_trip_on_a_slowed_joint_and_on_reverse_motion() {
        let r = robot();
        let v = Validator::new(&r);
        let (p, t) = clean_unconstrained(&r);
        // Joint 1 moves 1 rad in 3 s: min-jerk peak 0.625 rad/s. Limit it to 0.5.
        let e = Embodiment::from_failures(
            &[JointFailure::VelocityRange {
                joint: 0,
                min: -0.5,
                max: 0.5,
            }],
            &r.limits,
        )
        .unwrap();
        let slowed = Problem::new(p.start, p.goal, e, Task::Unconstrained, 5.0).unwrap();
        let c = only_failure(&v, &slowed, &t, CheckKind::Velocities);
        assert!((c.limit - 0.505).abs() < 1e-12, "{}", c.limit);
        assert!((c.worst - 0.625).abs() < 1e-3, "{}", c.worst);
        assert_eq!(c.at.as_ref().unwrap().joint, Some(0));
        // Without provided velocities the segment velocities trip it.
        let bare = bare(t.clone());
        let c = only_failure(&v, &slowed, &bare, CheckKind::Velocities);
        let at = c.at.unwrap();
        assert_eq!(
            (at.joint, at.source),
            (Some(0), Some(Source::FiniteDifference))
        );
        assert!(at.segment.is_some() && c.worst > 0.6);
        // One-sided [0, 2]: a path that goes up with a backwards wiggle trips the lower side, whose
        // slack is 1 % of the nominal limit.
        let e = Embodiment::from_failures(
            &[JointFailure::VelocityRange {
                joint: 0,
                min: 0.0,
                max: 2.0,
            }],
            &r.limits,
        )
        .unwrap();
        let one_sided = Problem::new(p.start, p.goal, e, Task::Unconstrained, 5.0).unwrap();
        assert!(v.validate(&one_sided, &bare).valid);
        let mut wiggle = bare.clone();
        for (k, q) in wiggle.positions.iter_mut().enumerate() {
            let x = std::f64::consts::PI * k as f64 / 63.0;
            q[0] += 0.4 * (2.0 * x).sin() * x.sin().powi(2);
        }
        let c = only_failure(&v, &one_sided, &wiggle, CheckKind::Velocities);
        assert_eq!(c.comparison, Comparison::AtLeast);
        assert!((c.limit + 0.01 * 2.175).abs() < 1e-12);
        assert!(c.worst < c.limit);
        // Numeric noise of a stationary one-sided joint passes.
        let mut noisy = bare.clone();
        noisy.positions[30][0] -= 1e-6;
        assert!(v.validate(&one_sided, &noisy).valid);
    }

    #[test]
    fn provided_velocities_out_of_range_trip_velocities() {
        let r = robot();
        let v = Validator::new(&r);
        let (p, mut t) = clean_unconstrained(&r);
        // 2.2 rad/s on joint 3 (limit 2.175 + 1 %): out of range, and inconsistent.
        t.velocities.as_mut().unwrap()[30][2] = 2.2;
        let report = v.validate(&p, &t);
        assert_eq!(
            failed(&report),
            vec![CheckKind::Velocities, CheckKind::VelocityConsistency]
        );
        let c = report.check(CheckKind::Velocities).unwrap();
        let at = c.at.as_ref().unwrap();
        assert_eq!(
            (at.waypoint, at.joint, at.source),
            (Some(30), Some(2), Some(Source::Provided))
        );
    }

    #[test]
    fn velocity_consistency_trips_on_velocities_that_disagree_with_the_positions() {
        let r = robot();
        let v = Validator::new(&r);
        let (p, mut t) = clean_unconstrained(&r);
        let c0 = t.central_velocities()[10][3];
        t.velocities.as_mut().unwrap()[10][3] = c0 + 0.1 + 0.1 * c0.abs() + 0.01;
        let c = only_failure(&v, &p, &t, CheckKind::VelocityConsistency);
        let at = c.at.unwrap();
        assert_eq!((at.waypoint, at.joint), (Some(10), Some(3)));
        assert!((c.limit - (0.1 + 0.1 * c0.abs())).abs() < 1e-12);
        // Just inside passes.
        t.velocities.as_mut().unwrap()[10][3] = c0 + 0.1 + 0.1 * c0.abs() - 0.01;
        assert!(v.validate(&p, &t).valid);
    }

    #[test]
    fn accelerations_trip_on_a_velocity_jump() {
        let r = robot();
        let v = Validator::new(&r);
        // A corner without blending: the velocity jumps at the middle waypoint.
        let mut mid = READY;
        mid[0] += 0.5;
        let mut goal = mid;
        goal[1] += 0.3;
        let t = bare(min_jerk_path_with(&[READY, mid, goal], 1.5, 64, 0.0).unwrap());
        let p = nominal(&r, READY, goal, Task::Unconstrained, 5.0);
        let c = only_failure(&v, &p, &t, CheckKind::Accelerations);
        let at = c.at.unwrap();
        assert!(at.joint == Some(0) || at.joint == Some(1));
        assert!(c.worst > c.limit);
        // Blended corners pass.
        let t = crate::trajectory::timing::min_jerk_path(&[READY, mid, goal], 1.5, 64).unwrap();
        assert!(v.validate(&p, &t).valid, "{}", v.validate(&p, &t).summary());
    }

    #[test]
    fn duration_trips_past_max_duration() {
        let r = robot();
        let v = Validator::new(&r);
        let (mut p, t) = clean_unconstrained(&r);
        p.max_duration = 2.9;
        let c = only_failure(&v, &p, &t, CheckKind::Duration);
        assert_eq!((c.worst, c.limit), (3.0, 2.9));
        p.max_duration = 3.0;
        assert!(v.validate(&p, &t).valid);
    }

    #[test]
    fn self_collision_trips_at_a_waypoint_and_between_waypoints() {
        let r = robot();
        let v = Validator::new(&r);
        // Into the folded elbow (the hand comes down onto the upper arm).
        let free = [0.0, 0.0, 0.0, -1.5, 0.0, 1.5, 0.0];
        let folded = [0.0, 0.0, 0.0, -3.0, 0.0, 0.2, 0.0];
        let t = min_jerk_rest_to_rest(&free, &folded, 4.0, 64).unwrap();
        let p = nominal(&r, free, folded, Task::Unconstrained, 10.0);
        let c = only_failure(&v, &p, &t, CheckKind::SelfCollision);
        assert!(c.worst < 0.0);
        let at = c.at.unwrap();
        let links = at.links.unwrap();
        assert!(links[0].starts_with("panda_link"), "{links:?}");
        // Two free waypoints whose straight motion collides in the middle: only the interpolated
        // configurations see it.
        let a = [0.0, 0.42, 0.52, -2.98, -0.97, 0.24, -1.2];
        let b = [0.0, -0.42, -0.52, -3.02, 0.97, 0.16, 1.2];
        assert!(r.is_collision_free(&a) && r.is_collision_free(&b));
        let t =
            Trajectory::new(vec![0.0, 4.0], vec![a, b], Some(vec![[0.0; DOF]; 2]), None).unwrap();
        let p = nominal(&r, a, b, Task::Unconstrained, 5.0);
        let c = only_failure(&v, &p, &t, CheckKind::SelfCollision);
        let at = c.at.unwrap();
        assert_eq!(at.segment, Some(0));
        assert!(at.fraction.is_some_and(|f| f > 0.0 && f < 1.0));
        assert_eq!(at.waypoint, None);
        // A coarser resolution than the collision's extent can miss it; the default does not.
        let coarse = Validator::with_tolerances(
            &r,
            Tolerances {
                interpolation_resolution: 10.0,
                ..Tolerances::default()
            },
        )
        .unwrap();
        assert!(coarse.validate(&p, &t).valid);
    }

    #[test]
    fn floor_trips_below_z_0() {
        let r = robot();
        let v = Validator::new(&r);
        let a = [0.0, 0.3, 0.0, -0.5, 0.0, 1.5, 0.0];
        let b = [0.0, 1.76, 0.0, -0.07, 0.0, 1.5, 0.0];
        let t = min_jerk_rest_to_rest(&a, &b, 4.0, 64).unwrap();
        let p = nominal(&r, a, b, Task::Unconstrained, 5.0);
        let c = only_failure(&v, &p, &t, CheckKind::Floor);
        assert!(c.worst < -0.07 && c.worst > -0.08, "{}", c.worst);
        let at = c.at.unwrap();
        assert_eq!(at.waypoint, Some(63));
        assert!(at.link.is_some());
    }

    #[test]
    fn plane_line_and_orientation_trip_on_constrained_motion() {
        let r = robot();
        let v = Validator::new(&r);
        let (p, _) = clean_constrained(&r);
        let p0 = r.tcp(&READY).translation.vector;
        let d = Vector3::new(0.15, 0.1, 0.0);
        let bump = |s: f64| (std::f64::consts::PI * s).sin();
        // 2 cm up in the middle.
        let t = tcp_track(&r, READY, 64, 4.0, |s| {
            p0 + d * s + Vector3::z() * 0.02 * bump(s)
        });
        let p = Problem {
            goal: *t.positions.last().unwrap(),
            ..p
        };
        let c = only_failure(&v, &p, &t, CheckKind::Plane);
        assert!((c.worst - 0.02).abs() < 1e-3, "{}", c.worst);
        assert!((25..39).contains(&c.at.unwrap().waypoint.unwrap()));
        // 4 cm sideways in the plane.
        let side = Vector3::new(-d.y, d.x, 0.0).normalize();
        let t = tcp_track(&r, READY, 64, 4.0, |s| p0 + d * s + side * 0.04 * bump(s));
        let p = Problem {
            goal: *t.positions.last().unwrap(),
            ..p
        };
        let c = only_failure(&v, &p, &t, CheckKind::Line);
        assert!((c.worst - 0.04).abs() < 1e-3, "{}", c.worst);
        // Twist about the last joint (the TCP sits on its axis, so only the orientation changes).
        let (p, mut t) = clean_constrained(&r);
        for (k, q) in t.positions.iter_mut().enumerate() {
            q[6] += 0.2 * bump(k as f64 / 63.0).powi(2);
        }
        let c = only_failure(&v, &p, &t, CheckKind::Orientation);
        let expected = 2.0 * 2f64.sqrt() * (0.1f64).sin(); // ‖R_z(0.2) − I‖_F
        assert!(
            (c.worst - expected).abs() < 1e-3,
            "{} vs {expected}",
            c.worst
        );
        // The same trajectories are fine as unconstrained motion.
        let free = Problem {
            task: Task::Unconstrained,
            ..p
        };
        assert!(v.validate(&free, &t).valid);
    }

    #[test]
    fn malformed_input_is_reported_not_panicked() {
        let r = robot();
        let v = Validator::new(&r);
        let (p, t) = clean_unconstrained(&r);
        let mut bad = t.clone();
        bad.times[5] = bad.times[4];
        let report = v.validate(&p, &bad);
        assert!(!report.valid && !v.is_valid(&p, &bad));
        let c = report.check(CheckKind::Input).unwrap();
        assert!(
            c.detail
                .as_ref()
                .unwrap()
                .contains("points[5].time_from_start"),
            "{c:?}"
        );
        let mut bad = t.clone();
        bad.positions[3][2] = f64::NAN;
        assert!(
            v.validate(&p, &bad)
                .check(CheckKind::Input)
                .unwrap()
                .detail
                .as_ref()
                .unwrap()
                .contains("points[3].positions[2]")
        );
        let mut bad = t.clone();
        bad.velocities.as_mut().unwrap().pop();
        assert!(!v.validate(&p, &bad).valid);
        let mut bad = t.clone();
        bad.positions.truncate(1);
        bad.times.truncate(1);
        assert!(!v.validate(&p, &bad).valid);
        let mut q = p;
        q.embodiment.qd_min[2] = 0.3;
        let d = v.validate(&q, &t).checks[0].detail.clone().unwrap();
        assert!(d.contains("does not contain 0"), "{d}");
        let mut q = p;
        q.max_duration = f64::NAN;
        assert!(!v.validate(&q, &t).valid);
    }

    #[test]
    fn absurd_positions_are_reported_quickly() {
        let r = robot();
        let v = Validator::new(&r);
        let (p, mut t) = clean_unconstrained(&r);
        t.positions[10][2] = 1e300;
        t.velocities = None;
        let started = std::time::Instant::now();
        let report = v.validate(&p, &t);
        assert!(started.elapsed().as_secs_f64() < 1.0);
        assert!(!report.passed(CheckKind::Positions));
        assert!(
            report.configurations_checked < 1000,
            "{}",
            report.configurations_checked
        );
    }

    #[test]
    fn tolerances_are_parameters_and_reported() {
        let r = robot();
        let (mut p, t) = clean_unconstrained(&r);
        p.goal[4] += 2e-3;
        let loose = Tolerances {
            endpoint_position: 3e-3,
            ..Tolerances::default()
        };
        let v = Validator::with_tolerances(&r, loose).unwrap();
        let report = v.validate(&p, &t);
        assert!(report.valid);
        assert_eq!(report.tolerances.endpoint_position, 3e-3);
        assert_eq!(report.check(CheckKind::Endpoints).unwrap().limit, 3e-3);
        let bad = Tolerances {
            plane: -1.0,
            ..Tolerances::default()
        };
        assert_eq!(
            Validator::with_tolerances(&r, bad).unwrap_err().field,
            "plane"
        );
        let bad = Tolerances {
            interpolation_resolution: 0.0,
            ..Tolerances::default()
        };
        assert!(Validator::with_tolerances(&r, bad).is_err());
        // Partial JSON takes the defaults; unknown fields are refused.
        let t: Tolerances = serde_json::from_str(r#"{"line": 0.05}"#).unwrap();
        assert_eq!(
            t,
            Tolerances {
                line: 0.05,
                ..Tolerances::default()
            }
        );
        assert!(serde_json::from_str::<Tolerances>(r#"{"lines": 0.05}"#).is_err());
        // The defaults are EVALUATION.md §2's.
        let d = Tolerances::default();
        assert_eq!(
            [
                d.endpoint_position,
                d.endpoint_velocity,
                d.position,
                d.velocity_fraction,
                d.velocity_consistency_abs,
                d.velocity_consistency_rel,
                d.acceleration_fraction,
                d.interpolation_resolution,
                d.plane,
                d.line,
                d.orientation
            ],
            [
                1e-3, 0.05, 1e-6, 0.01, 0.1, 0.1, 0.01, 0.05, 0.01, 0.02, 0.1
            ]
        );
    }

    #[test]
    fn report_serializes_to_json() {
        let r = robot();
        let v = Validator::new(&r);
        let (mut p, t) = clean_unconstrained(&r);
        p.max_duration = 1.0;
        let report = v.validate(&p, &t);
        let json = serde_json::to_value(&report).unwrap();
        assert_eq!(json["valid"], false);
        let checks = json["checks"].as_array().unwrap();
        let d = checks.iter().find(|c| c["name"] == "duration").unwrap();
        assert_eq!(d["passed"], false);
        assert_eq!(d["comparison"], "at_most");
        assert_eq!(d["unit"], "s");
        assert_eq!(json["tolerances"]["line"], 0.02);
        let back: Report = serde_json::from_value(json).unwrap();
        assert_eq!(back, report);
        assert!(report.summary().starts_with("invalid: duration 3.0"));
    }

    #[test]
    fn fast_path_agrees_with_the_full_report() {
        use rand::{RngExt, SeedableRng};
        let r = robot();
        let v = Validator::new(&r);
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(11);
        let (mut valid, mut invalid) = (0, 0);
        for _ in 0..60 {
            let a: Joints =
                std::array::from_fn(|j| rng.random_range(r.limits.q_min[j]..r.limits.q_max[j]));
            let b: Joints =
                std::array::from_fn(|j| rng.random_range(r.limits.q_min[j]..r.limits.q_max[j]));
            let t = min_jerk_rest_to_rest(&a, &b, rng.random_range(2.0..6.0), 64).unwrap();
            let p = nominal(&r, a, b, Task::Unconstrained, 5.0);
            let report = v.validate(&p, &t);
            assert_eq!(report.valid, v.is_valid(&p, &t));
            if report.valid {
                valid += 1;
            } else {
                invalid += 1;
                assert!(!report.passed(v.first_failure(&p, &t).unwrap().name));
            }
        }
        assert!(valid > 0 && invalid > 0, "{valid} {invalid}");
    }

    #[test]
    fn collision_worst_matches_the_robot_checker() {
        // The validator's own pruned search finds the same closest pair as Robot::closest_self_contact.
        let r = robot();
        let v = Validator::new(&r);
        let (p, t) = clean_unconstrained(&r);
        let report = v.validate(&p, &t);
        let c = report.check(CheckKind::SelfCollision).unwrap();
        let tol = Tolerances::default().interpolation_resolution;
        let mut best = f64::INFINITY;
        for w in t.positions.windows(2) {
            let steps = interpolation_steps(&w[0], &w[1], tol);
            for i in 0..steps {
                let s = i as f64 / steps as f64;
                let q: Joints = std::array::from_fn(|j| w[0][j] + (w[1][j] - w[0][j]) * s);
                best = best.min(r.closest_self_contact(&q).unwrap().distance);
            }
        }
        best = best.min(
            r.closest_self_contact(t.positions.last().unwrap())
                .unwrap()
                .distance,
        );
        assert!((c.worst - best).abs() < 1e-12, "{} vs {best}", c.worst);
        let f = report.check(CheckKind::Floor).unwrap();
        assert!(f.worst > 0.0);
    }
}
