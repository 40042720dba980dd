//! Proto ↔ domain conversions ("parse, don't validate", DESIGN.md §3).
//!
//! Every conversion from a proto message destructures the message completely (`let pb::X { a, b, .. }`
//! is never used), so adding a field to the proto breaks the build here until the field is handled.
//! Errors are lists of [`Violation`]s whose `field` is the path of the bad field **relative to the
//! converted message**; the caller prefixes its own path with [`nest`], so the client finally sees
//! `problem.failure.joints.failures[1].velocity_range.min`.

use super::backend::{PlanOptions, PlanOutcome, PlannerKind, Report, Strategy};
use super::error::{Violation, echo};
use super::pb;
use deft_classical::ClassicalPlanner;
use deft_core::embodiment::{Embodiment, EmbodimentError, JointFailure, XI_LEN, XiField};
use deft_core::problem::Task;
use deft_core::robot::{DOF, Joints, NominalLimits};
use deft_core::trajectory::{PointJson, Trajectory, TrajectoryJson};
use deft_core::validate::{Check, Comparison, Location, Source, Tolerances};
use deft_planning::GoalProblem;

/// Most points accepted in a trajectory (a 4 MiB message holds about 20 000 points with velocities and
/// accelerations; 10 000 at 1 kHz is ten seconds).
pub const MAX_POINTS: usize = 10_000;
/// Most per-joint failure entries in one request.
pub const MAX_FAILURES: usize = 64;
/// Longest `max_duration` accepted, in seconds.
pub const MAX_DURATION_LIMIT: f64 = 3600.0;
/// Samples drawn when a request does not say.
pub const DEFAULT_SAMPLES: usize = 8;

/// Conversion errors: every bad field found (at least one).
pub type Violations = Vec<Violation>;

/// Prefix the fields of `violations` with `parent` (`nest("problem", ..)`: `start[2]` becomes
/// `problem.start[2]`).
pub fn nest(parent: &str) -> impl Fn(Violations) -> Violations + '_ {
    move |vs| {
        vs.into_iter()
            .map(|v| Violation {
                field: if v.field.is_empty() {
                    parent.to_string()
                } else if v.field.starts_with('[') {
                    format!("{parent}{}", v.field)
                } else {
                    format!("{parent}.{}", v.field)
                },
                reason: v.reason,
            })
            .collect()
    }
}

fn one(field: impl Into<String>, reason: impl Into<String>) -> Violations {
    vec![Violation::new(field, reason)]
}

fn finite(field: &str, x: f64, out: &mut Violations) -> f64 {
    if !x.is_finite() {
        out.push(Violation::new(
            field,
            format!("is {x}, not a finite number"),
        ));
    }
    x
}

/// A joint vector: exactly 7 finite values.
pub fn joints(field: &str, v: &[f64]) -> Result<Joints, Violations> {
    let q: Joints = v.try_into().map_err(|_| {
        one(
            field,
            format!("has {} values, expected {DOF} (one per joint)", v.len()),
        )
    })?;
    let bad: Violations = q
        .iter()
        .enumerate()
        .filter(|(_, x)| !x.is_finite())
        .map(|(j, x)| {
            Violation::new(
                format!("{field}[{j}]"),
                format!("is {x}, not a finite number"),
            )
        })
        .collect();
    if bad.is_empty() { Ok(q) } else { Err(bad) }
}

/// The task enum (unknown values and `TASK_UNSPECIFIED` are refused).
pub fn task(value: i32) -> Result<Task, Violations> {
    match pb::Task::try_from(value) {
        Ok(pb::Task::Unconstrained) => Ok(Task::Unconstrained),
        Ok(pb::Task::Constrained) => Ok(Task::Constrained),
        Ok(pb::Task::Unspecified) => Err(one(
            "",
            "is TASK_UNSPECIFIED: set TASK_UNCONSTRAINED or TASK_CONSTRAINED",
        )),
        Err(_) => Err(one(
            "",
            format!(
                "unknown value {value}: expected TASK_UNCONSTRAINED (1) or TASK_CONSTRAINED (2)"
            ),
        )),
    }
}

fn range(field: &str, r: Option<pb::Range>) -> Result<(f64, f64), Violations> {
    let Some(pb::Range { min, max }) = r else {
        return Err(one(field, "is not set"));
    };
    let mut v = Vec::new();
    finite(&format!("{field}.min"), min, &mut v);
    finite(&format!("{field}.max"), max, &mut v);
    if v.is_empty() && min > max {
        v.push(Violation::new(
            format!("{field}.min"),
            format!("min {min} is above max {max}"),
        ));
    }
    if v.is_empty() { Ok((min, max)) } else { Err(v) }
}

/// A domain value read from a proto message and what reading it needs (the nominal limits, the joint
/// names, the request's context), refused by field. The service's own `TryFrom`: the domain types live
/// in the crates below, which know nothing of the proto, and the orphan rule forbids implementing std's
/// `TryFrom<(message, context)>` for them here.
pub trait FromProto<T>: Sized {
    fn from_proto(value: T) -> Result<Self, Violations>;
}

impl TryFrom<pb::JointFailure> for JointFailure {
    type Error = Violations;

    fn try_from(f: pb::JointFailure) -> Result<Self, Violations> {
        use pb::joint_failure::Kind;
        let pb::JointFailure { joint, kind } = f;
        let joint = joint as usize;
        if joint >= DOF {
            return Err(one(
                "joint",
                format!("is {joint}, but the robot has joints 0..{DOF}"),
            ));
        }
        let mut v = Vec::new();
        let failure = match kind {
            None => {
                return Err(one(
                    "kind",
                    "is not set: give locked_angle, position_range, velocity_range or velocity_scale",
                ));
            }
            Some(Kind::LockedAngle(angle)) => JointFailure::Locked {
                joint,
                angle: finite("locked_angle", angle, &mut v),
            },
            Some(Kind::PositionRange(r)) => {
                let (min, max) = range("position_range", Some(r))?;
                JointFailure::PositionRange { joint, min, max }
            }
            Some(Kind::VelocityRange(r)) => {
                let (min, max) = range("velocity_range", Some(r))?;
                JointFailure::VelocityRange { joint, min, max }
            }
            Some(Kind::VelocityScale(factor)) => {
                finite("velocity_scale", factor, &mut v);
                if v.is_empty() && !(0.0..=1.0).contains(&factor) {
                    v.push(Violation::new(
                        "velocity_scale",
                        format!("is {factor}, must be in [0, 1]"),
                    ));
                }
                JointFailure::VelocityScale { joint, factor }
            }
        };
        if v.is_empty() { Ok(failure) } else { Err(v) }
    }
}

fn xi_index(field: XiField, joint: usize) -> usize {
    let k = match field {
        XiField::QMin => 0,
        XiField::QMax => 1,
        XiField::QdMin => 2,
        XiField::QdMax => 3,
    };
    k * DOF + joint
}

/// The bound that excludes 0 from a velocity range: qd_min when it is above 0, else qd_max.
fn zero_side(min: f64) -> XiField {
    if min > 0.0 {
        XiField::QdMin
    } else {
        XiField::QdMax
    }
}

/// The field of a raw-ξ error, as `xi.values[k]`.
fn xi_violation(e: &EmbodimentError) -> Violation {
    let field = match *e {
        EmbodimentError::WrongLength { .. } => "xi.values".to_string(),
        EmbodimentError::NotFinite { field, joint, .. }
        | EmbodimentError::OutsideNominal { field, joint, .. } => {
            format!("xi.values[{}]", xi_index(field, joint))
        }
        EmbodimentError::MinAboveMax {
            joint, min_field, ..
        } => format!("xi.values[{}]", xi_index(min_field, joint)),
        EmbodimentError::ZeroNotInVelocityRange { joint, min, .. } => {
            format!("xi.values[{}]", xi_index(zero_side(min), joint))
        }
        EmbodimentError::UnknownJoint { .. } | EmbodimentError::BadScale { .. } => "xi".to_string(),
    };
    Violation::new(field, e.to_string())
}

/// The per-joint entry responsible for a value of ξ: the last entry on that joint that sets it.
fn entry_field(list: &[JointFailure], joint: usize, field: XiField) -> String {
    let found = list.iter().enumerate().rev().find_map(|(i, f)| {
        let sub = match (*f, field) {
            (JointFailure::Locked { joint: j, .. }, XiField::QMin | XiField::QMax)
                if j == joint =>
            {
                "locked_angle"
            }
            (JointFailure::PositionRange { joint: j, .. }, XiField::QMin) if j == joint => {
                "position_range.min"
            }
            (JointFailure::PositionRange { joint: j, .. }, XiField::QMax) if j == joint => {
                "position_range.max"
            }
            (JointFailure::VelocityRange { joint: j, .. }, XiField::QdMin) if j == joint => {
                "velocity_range.min"
            }
            (JointFailure::VelocityRange { joint: j, .. }, XiField::QdMax) if j == joint => {
                "velocity_range.max"
            }
            (JointFailure::VelocityScale { joint: j, .. }, XiField::QdMin | XiField::QdMax)
                if j == joint =>
            {
                "velocity_scale"
            }
            _ => return None,
        };
        Some(format!("joints.failures[{i}].{sub}"))
    });
    found.unwrap_or_else(|| "joints.failures".to_string())
}

fn joints_violation(e: &EmbodimentError, list: &[JointFailure]) -> Violation {
    let field = match *e {
        EmbodimentError::NotFinite { field, joint, .. }
        | EmbodimentError::OutsideNominal { field, joint, .. } => entry_field(list, joint, field),
        EmbodimentError::MinAboveMax {
            joint, min_field, ..
        } => entry_field(list, joint, min_field),
        EmbodimentError::ZeroNotInVelocityRange { joint, min, .. } => {
            entry_field(list, joint, zero_side(min))
        }
        EmbodimentError::UnknownJoint { joint } | EmbodimentError::BadScale { joint, .. } => list
            .iter()
            .position(|f| f.joint() == joint)
            .map(|i| format!("joints.failures[{i}]"))
            .unwrap_or_else(|| "joints.failures".into()),
        EmbodimentError::WrongLength { .. } => "joints".into(),
    };
    Violation::new(field, e.to_string())
}

impl FromProto<(pb::Failure, &NominalLimits)> for Embodiment {
    fn from_proto((f, limits): (pb::Failure, &NominalLimits)) -> Result<Self, Violations> {
        use pb::failure::Spec;
        let pb::Failure { spec } = f;
        match spec {
            None => Err(one(
                "",
                "sets neither xi nor joints (leave failure unset for the healthy robot)",
            )),
            Some(Spec::Xi(pb::Xi { values })) => {
                if values.len() != XI_LEN {
                    return Err(one(
                        "xi.values",
                        format!(
                            "has {} values, expected {XI_LEN} (q_min, q_max, qd_min, qd_max for {DOF} joints)",
                            values.len()
                        ),
                    ));
                }
                Embodiment::from_xi(&values, limits).map_err(|e| vec![xi_violation(&e)])
            }
            Some(Spec::Joints(pb::JointFailures { failures })) => {
                if failures.len() > MAX_FAILURES {
                    return Err(one(
                        "joints.failures",
                        format!("has {} entries, at most {MAX_FAILURES}", failures.len()),
                    ));
                }
                let mut list = Vec::with_capacity(failures.len());
                let mut v = Vec::new();
                for (i, f) in failures.into_iter().enumerate() {
                    match JointFailure::try_from(f) {
                        Ok(f) => list.push(f),
                        Err(e) => v.extend(nest(&format!("joints.failures[{i}]"))(e)),
                    }
                }
                if !v.is_empty() {
                    return Err(v);
                }
                Embodiment::from_failures(&list, limits)
                    .map_err(|e| vec![joints_violation(&e, &list)])
            }
        }
    }
}

/// What a [`Problem`] conversion needs besides the message.
#[derive(Debug, Clone, Copy)]
pub struct ProblemContext<'a> {
    pub limits: &'a NominalLimits,
    /// `max_duration` when the request leaves it unset (the model's horizon).
    pub default_max_duration: f64,
    /// The stored scenes a `scene_id` names (`convert_scene::resolve`).
    pub scenes: &'a deft_core::scene::SceneStore,
}

/// A problem whose goal is `goal` or `pose_goal` (exactly one); `Problem::from_proto` (in
/// `convert_goal.rs`) takes joint goals only.
impl FromProto<(pb::Problem, ProblemContext<'_>)> for GoalProblem {
    fn from_proto((p, ctx): (pb::Problem, ProblemContext<'_>)) -> Result<Self, Violations> {
        let pb::Problem {
            start,
            goal,
            failure,
            task: task_value,
            max_duration,
            // The scene fields are the world's, converted by `convert_scene::obstacles`.
            scene: _,
            scene_id: _,
            attached: _,
            pose_goal,
        } = p;
        let mut v = Vec::new();
        let start = joints("start", &start).map_err(|e| v.extend(e)).ok();
        let goal = super::convert_goal::goal(&goal, pose_goal)
            .map_err(|e| v.extend(e))
            .ok();
        let embodiment = match failure {
            None => Some(Embodiment::nominal(ctx.limits)),
            Some(f) => Embodiment::from_proto((f, ctx.limits))
                .map_err(|e| v.extend(nest("failure")(e)))
                .ok(),
        };
        let task = task(task_value).map_err(|e| v.extend(nest("task")(e))).ok();
        let max_duration = max_duration.unwrap_or(ctx.default_max_duration);
        if !(max_duration.is_finite() && max_duration > 0.0 && max_duration <= MAX_DURATION_LIMIT) {
            v.push(Violation::new(
                "max_duration",
                format!(
                    "is {max_duration}, must be a number of seconds in (0, {MAX_DURATION_LIMIT}]"
                ),
            ));
        }
        match (start, goal, embodiment, task) {
            (Some(s), Some(g), Some(e), Some(t)) if v.is_empty() => {
                GoalProblem::new(s, g, e, t, max_duration)
                    .map_err(|e| one(e.field(), e.to_string()))
            }
            _ => Err(v),
        }
    }
}

impl FromProto<(pb::JointTrajectory, &[String])> for Trajectory {
    /// With the robot's joint names: `joint_names` must be empty or exactly them, in order.
    fn from_proto((t, names): (pb::JointTrajectory, &[String])) -> Result<Self, Violations> {
        let pb::JointTrajectory {
            joint_names,
            points,
        } = t;
        if !joint_names.is_empty() && joint_names != names {
            return Err(one(
                "joint_names",
                format!(
                    "is {}: give none or exactly {names:?}, in that order",
                    echo(&format!("{joint_names:?}"))
                ),
            ));
        }
        if points.len() > MAX_POINTS {
            return Err(one(
                "points",
                format!("has {} points, at most {MAX_POINTS}", points.len()),
            ));
        }
        let raw = TrajectoryJson {
            joint_names: Vec::new(),
            points: points
                .into_iter()
                .map(|p| {
                    let pb::JointTrajectoryPoint {
                        positions,
                        velocities,
                        accelerations,
                        time_from_start,
                    } = p;
                    PointJson {
                        positions,
                        velocities: (!velocities.is_empty()).then_some(velocities),
                        accelerations: (!accelerations.is_empty()).then_some(accelerations),
                        time_from_start,
                    }
                })
                .collect(),
        };
        Trajectory::try_from(&raw).map_err(|e| one(e.field(), e.to_string()))
    }
}

/// Bounds for [`PlanOptions`] conversion.
#[derive(Debug, Clone, Copy)]
pub struct OptionsContext {
    /// Most samples per request (the engine's limit).
    pub max_samples: usize,
    /// Most denoising steps (the model's training steps).
    pub max_steps: usize,
    /// Samples when the request does not say.
    pub default_samples: usize,
    /// Scaling factors when the request does not say (`deft serve --max-*-scaling-factor`).
    pub default_scaling: deft_core::problem::Scaling,
}

impl TryFrom<(Option<pb::PlanOptions>, OptionsContext)> for PlanOptions {
    type Error = Violations;

    /// Unset options take their defaults; an unset seed is drawn here (and returned to the client).
    fn try_from((o, ctx): (Option<pb::PlanOptions>, OptionsContext)) -> Result<Self, Violations> {
        let pb::PlanOptions {
            samples,
            seed,
            steps,
            refine,
            fallback,
            planner,
            strategy,
            robot_padding,
            max_velocity_scaling_factor,
            max_acceleration_scaling_factor,
            max_jerk_scaling_factor,
            sample_period,
        } = o.unwrap_or_default();
        let mut v = Vec::new();
        let scaling = super::convert_scaling::scaling(
            max_velocity_scaling_factor,
            max_acceleration_scaling_factor,
            max_jerk_scaling_factor,
            ctx.default_scaling,
            &mut v,
        );
        let sample_period = super::convert_scaling::sample_period(sample_period, &mut v);
        let samples = samples.map_or(ctx.default_samples, |s| s as usize);
        if samples == 0 || samples > ctx.max_samples {
            v.push(Violation::new(
                "samples",
                format!("is {samples}, must be in 1..={}", ctx.max_samples),
            ));
        }
        let steps = steps.map(|s| s as usize);
        if let Some(s) = steps
            && (s == 0 || s > ctx.max_steps)
        {
            v.push(Violation::new(
                "steps",
                format!(
                    "is {s}, must be in 1..={} (the model's training steps)",
                    ctx.max_steps
                ),
            ));
        }
        let planner = match pb::PlannerChoice::try_from(planner) {
            Ok(pb::PlannerChoice::PlannerAuto) => Some(PlannerKind::Auto),
            Ok(pb::PlannerChoice::PlannerDeft) => Some(PlannerKind::Deft),
            Ok(pb::PlannerChoice::PlannerRrtConnect) => {
                Some(PlannerKind::Classical(ClassicalPlanner::RrtConnect))
            }
            Ok(pb::PlannerChoice::PlannerCartesian) => {
                Some(PlannerKind::Classical(ClassicalPlanner::Cartesian))
            }
            Err(_) => {
                v.push(Violation::new(
                    "planner",
                    format!("unknown value {planner}: expected PLANNER_AUTO (0), PLANNER_DEFT (1), PLANNER_RRT_CONNECT (2) or PLANNER_CARTESIAN (3)"),
                ));
                None
            }
        };
        let strategy = match pb::Strategy::try_from(strategy) {
            Ok(pb::Strategy::Unspecified | pb::Strategy::Cascade) => Some(Strategy::Cascade),
            Ok(pb::Strategy::DeftFirst) => Some(Strategy::DeftFirst),
            Ok(pb::Strategy::Best) => Some(Strategy::Best),
            Err(_) => {
                v.push(Violation::new(
                    "strategy",
                    format!("unknown value {strategy}: expected STRATEGY_CASCADE (1), STRATEGY_DEFT_FIRST (2) or STRATEGY_BEST (3)"),
                ));
                None
            }
        };
        v.extend(super::convert_padding::robot_padding(robot_padding));
        match planner.zip(strategy) {
            Some((planner, strategy)) if v.is_empty() => Ok(PlanOptions {
                robot_padding,
                scaling,
                sample_period,
                samples,
                seed: seed.unwrap_or_else(rand::random),
                steps,
                refine: refine.unwrap_or(true),
                // PLANNER_DEFT is the model only: it falls back only when asked to.
                fallback: fallback.unwrap_or(planner != PlannerKind::Deft),
                planner,
                strategy,
                deadline: None,
            }),
            _ => Err(v),
        }
    }
}

/// A domain trajectory as the proto message, with the robot's joint names.
pub fn trajectory_to_pb(t: &Trajectory, names: &[String]) -> pb::JointTrajectory {
    pb::JointTrajectory {
        joint_names: names.to_vec(),
        points: (0..t.len())
            .map(|i| pb::JointTrajectoryPoint {
                positions: t.positions[i].to_vec(),
                velocities: t
                    .velocities
                    .as_ref()
                    .map(|v| v[i].to_vec())
                    .unwrap_or_default(),
                accelerations: t
                    .accelerations
                    .as_ref()
                    .map(|a| a[i].to_vec())
                    .unwrap_or_default(),
                time_from_start: t.times[i],
            })
            .collect(),
    }
}

impl TryFrom<pb::Tolerances> for Tolerances {
    type Error = Violations;

    /// Unset fields keep the defaults (EVALUATION.md §2); every value finite and inside its range
    /// ([`deft_core::validate::TOLERANCE_RANGES`]).
    fn try_from(t: pb::Tolerances) -> Result<Self, Violations> {
        let pb::Tolerances {
            endpoint_position,
            endpoint_velocity,
            position,
            velocity_fraction,
            velocity_consistency_abs,
            velocity_consistency_rel,
            acceleration_fraction,
            interpolation_resolution,
            duration,
            plane,
            line,
            orientation,
        } = t;
        let d = Tolerances::default();
        let tol = Tolerances {
            endpoint_position: endpoint_position.unwrap_or(d.endpoint_position),
            endpoint_velocity: endpoint_velocity.unwrap_or(d.endpoint_velocity),
            position: position.unwrap_or(d.position),
            velocity_fraction: velocity_fraction.unwrap_or(d.velocity_fraction),
            velocity_consistency_abs: velocity_consistency_abs
                .unwrap_or(d.velocity_consistency_abs),
            velocity_consistency_rel: velocity_consistency_rel
                .unwrap_or(d.velocity_consistency_rel),
            acceleration_fraction: acceleration_fraction.unwrap_or(d.acceleration_fraction),
            interpolation_resolution: interpolation_resolution
                .unwrap_or(d.interpolation_resolution),
            duration: duration.unwrap_or(d.duration),
            plane: plane.unwrap_or(d.plane),
            line: line.unwrap_or(d.line),
            orientation: orientation.unwrap_or(d.orientation),
        };
        tol.check()
            .map_err(|e| one(e.field, format!("is {:?}: {}", e.value, e.reason())))?;
        Ok(tol)
    }
}

/// Tolerances as the proto message (every field set).
pub fn tolerances_to_pb(t: &Tolerances) -> pb::Tolerances {
    let Tolerances {
        endpoint_position,
        endpoint_velocity,
        position,
        velocity_fraction,
        velocity_consistency_abs,
        velocity_consistency_rel,
        acceleration_fraction,
        interpolation_resolution,
        duration,
        plane,
        line,
        orientation,
    } = *t;
    pb::Tolerances {
        endpoint_position: Some(endpoint_position),
        endpoint_velocity: Some(endpoint_velocity),
        position: Some(position),
        velocity_fraction: Some(velocity_fraction),
        velocity_consistency_abs: Some(velocity_consistency_abs),
        velocity_consistency_rel: Some(velocity_consistency_rel),
        acceleration_fraction: Some(acceleration_fraction),
        interpolation_resolution: Some(interpolation_resolution),
        duration: Some(duration),
        plane: Some(plane),
        line: Some(line),
        orientation: Some(orientation),
    }
}

fn check_to_pb(c: &Check) -> pb::ValidationCheck {
    let Check {
        name,
        passed,
        worst,
        limit,
        comparison,
        unit,
        at,
        detail,
    } = c;
    let Location {
        waypoint,
        segment,
        fraction,
        joint,
        joint_name,
        links,
        link,
        object,
        attached,
        source,
    } = at.clone().unwrap_or_default();
    let (link_a, link_b) = match (links, link) {
        (Some([a, b]), _) => (a, b),
        (None, Some(l)) => (l, String::new()),
        (None, None) => (String::new(), String::new()),
    };
    pb::ValidationCheck {
        name: name.name().to_string(),
        passed: *passed,
        worst: *worst,
        limit: *limit,
        comparison: match comparison {
            Comparison::AtMost => pb::Comparison::AtMost,
            Comparison::AtLeast => pb::Comparison::AtLeast,
        } as i32,
        unit: unit.clone(),
        waypoint: waypoint.map(|w| w as u32),
        segment: segment.map(|s| s as u32),
        fraction,
        joint: joint.map(|j| j as u32),
        joint_name: joint_name.unwrap_or_default(),
        link_a,
        link_b,
        source: match source {
            None => String::new(),
            Some(Source::FiniteDifference) => "finite_difference".into(),
            Some(Source::Provided) => "provided".into(),
            Some(Source::Estimated) => "estimated".into(),
        },
        detail: detail.clone().unwrap_or_default(),
        object: object.unwrap_or_default(),
        attached: attached.unwrap_or_default(),
    }
}

/// The validator's report as the proto message.
pub fn report_to_pb(r: &Report) -> pb::ValidationReport {
    let Report {
        valid,
        task: _,
        waypoints,
        duration,
        configurations_checked,
        checks,
        tolerances,
        environment_model,
        robot_padding,
        surface_model,
        interpolation,
        scaling,
    } = r;
    pb::ValidationReport {
        passed: *valid,
        checks: checks.iter().map(check_to_pb).collect(),
        tolerances: Some(tolerances_to_pb(tolerances)),
        waypoints: *waypoints as u32,
        duration: *duration,
        configurations_checked: *configurations_checked as u32,
        environment_model: environment_model.clone(),
        robot_padding: *robot_padding,
        surface_model: surface_model.clone(),
        interpolation: interpolation
            .map(|i| i.name().to_string())
            .unwrap_or_default(),
        max_velocity_scaling_factor: scaling.velocity,
        max_acceleration_scaling_factor: scaling.acceleration,
        max_jerk_scaling_factor: scaling.jerk,
    }
}

/// A request's required sub-message `field`, converted; "is required" when absent, its violations
/// nested under `field` otherwise.
pub fn required<M, T>(
    field: &str,
    message: Option<M>,
    convert: impl FnOnce(M) -> Result<T, Violations>,
    v: &mut Violations,
) -> Option<T> {
    match message {
        None => {
            v.push(Violation::new(field, "is required"));
            None
        }
        Some(m) => convert(m).map_err(|e| v.extend(nest(field)(e))).ok(),
    }
}

/// A request's optional sub-message `field`: `Some(None)` when absent, `None` when it is bad (its
/// violations nested under `field`).
pub fn optional<M, T>(
    field: &str,
    message: Option<M>,
    convert: impl FnOnce(M) -> Result<T, Violations>,
    v: &mut Violations,
) -> Option<Option<T>> {
    match message {
        None => Some(None),
        Some(m) => convert(m)
            .map(Some)
            .map_err(|e| v.extend(nest(field)(e)))
            .ok(),
    }
}

/// A Plan request's outcome as the response message.
pub fn outcome_to_pb(out: PlanOutcome, names: &[String], request_id: String) -> pb::PlanResponse {
    let PlanOutcome {
        found,
        trajectory,
        report,
        planner,
        strategy,
        attempts,
        samples_tried,
        valid_samples,
        seed,
        timings,
        message,
    } = out;
    pb::PlanResponse {
        status: if found {
            pb::PlanStatus::Found
        } else {
            pb::PlanStatus::NoValidTrajectory
        } as i32,
        trajectory: trajectory.as_ref().map(|t| trajectory_to_pb(t, names)),
        report: report.as_ref().map(report_to_pb),
        planner: planner.to_string(),
        samples_tried: samples_tried as u32,
        seed,
        timings: Some(pb::Timings {
            queue_seconds: timings.queue.as_secs_f64(),
            inference_seconds: timings.inference.as_secs_f64(),
            postprocess_seconds: timings.postprocess.as_secs_f64(),
            fallback_seconds: timings.fallback.as_secs_f64(),
            total_seconds: timings.total.as_secs_f64(),
        }),
        request_id,
        valid_samples: valid_samples as u32,
        message: message.unwrap_or_default(),
        strategy: strategy.map(|s| s.as_str().to_string()).unwrap_or_default(),
        attempts: attempts.iter().map(attempt_to_pb).collect(),
        goal: Vec::new(),
        pose_goal_solution: None,
        // Set by the handler (the stored scene of the request's world).
        scene_id: String::new(),
        scene_version: 0,
    }
}

/// One planner run as the response message.
pub fn attempt_to_pb(a: &deft_planning::Attempt) -> pb::PlanAttempt {
    pb::PlanAttempt {
        planner: a.planner.to_string(),
        valid: a.valid,
        reason: a.reason.clone().unwrap_or_default(),
        duration: a.duration,
        planning_seconds: a.planning_time.as_secs_f64(),
        samples: a.samples as u32,
    }
}

#[cfg(test)]
#[path = "convert_tests.rs"]
mod tests;
