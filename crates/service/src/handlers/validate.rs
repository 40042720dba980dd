//! Validate: a trajectory (and optionally its segments) checked against a problem in the request's
//! world, on the blocking pool under a validate permit, within the deadline and the work budget.

use super::call::Call;
use super::scene_store::fetch;
use super::state::State;
use crate::convert::report_to_pb;
use crate::convert_base::{FromProto, optional, required};
use crate::convert_padding;
use crate::convert_scaling;
use crate::convert_scene;
use crate::convert_sequence;
use crate::error::ServiceError;
use crate::pb;
use deft_core::problem::Problem;
use deft_core::trajectory::Trajectory;
use deft_core::validate::{Stop, Tolerances};
use std::sync::Arc;

pub(crate) async fn validate(
    state: Arc<State>,
    call: Call,
    req: pb::ValidateRequest,
) -> Result<pb::ValidateResponse, ServiceError> {
    let backend = state.ready()?;
    let pb::ValidateRequest {
        mut problem,
        trajectory,
        tolerances,
        robot_padding,
        segments,
        max_velocity_scaling_factor,
        max_acceleration_scaling_factor,
        max_jerk_scaling_factor,
    } = req;
    let mut v = Vec::new();
    v.extend(convert_padding::robot_padding(robot_padding));
    let scaling = convert_scaling::scaling(
        max_velocity_scaling_factor,
        max_acceleration_scaling_factor,
        max_jerk_scaling_factor,
        state.default_scaling,
        &mut v,
    );
    let scene_id = problem.as_ref().map_or("", |p| p.scene_id.as_str());
    let fetched = fetch(&state.scenes, scene_id).await?;
    let world = convert_scene::problem_world(&fetched, problem.as_mut(), &mut v);
    let problem = required(
        "problem",
        problem,
        |p| Problem::from_proto((p, state.problem_context(backend.card(), &fetched))),
        &mut v,
    );
    let names = state.robot.joint_names.as_slice();
    let trajectory = required(
        "trajectory",
        trajectory,
        |t| Trajectory::from_proto((t, names)),
        &mut v,
    );
    let tolerances = optional("tolerances", tolerances, Tolerances::try_from, &mut v);
    let (Some(mut problem), Some(trajectory), Some(tolerances), Some(world), true) =
        (problem, trajectory, tolerances, world, v.is_empty())
    else {
        return Err(ServiceError::Invalid(v));
    };
    problem.scaling = scaling;
    let pieces = convert_sequence::validate_segments(segments, &problem, &trajectory)
        .map_err(ServiceError::Invalid)?;
    // The validator is CPU work: keep it off the async workers, at most `validate_limit` at once (the
    // blocking task holds the permit until its sweep ends), stopped at the deadline or when this
    // future is dropped (the caller left, the deadline passed, the grace period ended).
    let permit = state
        .validate_permits
        .clone()
        .try_acquire_owned()
        .map_err(|_| ServiceError::ValidatorBusy {
            limit: state.validate_limit,
        })?;
    let stop = Stop::new(call.deadline).with_budget(state.validate_work_budget);
    let _cancel = stop.cancel_on_drop();
    let max_configurations = state.validate_max_configurations;
    let (obstacles, stored) = (world.obstacles, world.stored);
    let report = tokio::task::spawn_blocking(move || {
        let _permit = permit;
        let tol = tolerances.as_ref();
        let check = |p: &Problem, t: &Trajectory, o: &deft_core::robot::Obstacles| {
            backend.validate(p, t, tol, robot_padding, o, max_configurations, &stop)
        };
        let whole = check(&problem, &trajectory, &obstacles)?;
        let parts = pieces
            .iter()
            .map(|(p, t, held)| match held {
                None => check(p, t, &obstacles),
                Some(a) => check(p, t, &obstacles.holding(a)),
            })
            .collect::<Result<Vec<_>, _>>()?;
        Ok::<_, ServiceError>((whole, parts))
    })
    .await
    .map_err(|e| ServiceError::Internal(format!("validator task: {e}")))??;
    let (scene_id, scene_version) = stored.unwrap_or_default();
    Ok(pb::ValidateResponse {
        report: Some(report_to_pb(&report.0)),
        request_id: call.id,
        segment_reports: report.1.iter().map(report_to_pb).collect(),
        scene_id,
        scene_version,
    })
}
