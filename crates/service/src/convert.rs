//! Proto ↔ domain conversions ("parse, don't validate", DESIGN.md §3).
//!
//! Every conversion from a proto message destructures the message completely (`let pb::X { a, b, .. }`
//! is never used), so adding a field to the proto breaks the build here until the field is handled.
//! Errors are lists of [`Violation`](crate::error::Violation)s whose `field` is the path of the bad
//! field **relative to the converted message**; the caller prefixes its own path with
//! [`nest`](crate::convert_base::nest), so the client finally sees
//! `problem.failure.joints.failures[1].velocity_range.min`.
//!
//! This file holds the trajectory, tolerances, report and Plan answer conversions; the others are
//! beside it: `convert_base.rs` (what every conversion uses), `convert_failure.rs` (ξ),
//! `convert_problem.rs`, `convert_goal.rs`, `convert_pose.rs`, `convert_scene.rs`,
//! `convert_sequence.rs`, `convert_scaling.rs`, `convert_padding.rs`, and `options.rs` (a request's
//! options).

use super::convert_base::{FromProto, Violations, one};
use super::error::echo;
use super::pb;
use deft_core::trajectory::{PointJson, Trajectory, TrajectoryJson};
use deft_core::validate::{Check, Comparison, Location, Report, Source, Tolerances};
use deft_planning::PlanOutcome;

/// Most points accepted in a trajectory (a 4 MiB message holds about 20 000 points with velocities and
/// accelerations; 10 000 at 1 kHz is ten seconds).
pub const MAX_POINTS: usize = 10_000;
/// Samples drawn when a request does not say.
pub const DEFAULT_SAMPLES: usize = 8;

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
mod tests {
    use super::*;
    use deft_core::Robot;
    use deft_core::robot::DOF;

    #[test]
    fn trajectories_round_trip() {
        let r = Robot::panda().unwrap();
        let t = Trajectory::from_positions(vec![[0.1; DOF], [0.2; DOF], [0.3; DOF]], 0.5)
            .unwrap()
            .with_derived_derivatives();
        let msg = trajectory_to_pb(&t, &r.joint_names);
        let back = Trajectory::from_proto((msg, r.joint_names.as_slice())).unwrap();
        assert_eq!(back, t);
    }
}
