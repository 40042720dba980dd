//! Plan: one problem (a joint or pose goal, in the request's world), planned under a plan permit.

use super::call::Call;
use super::scene_store::fetch;
use super::state::State;
use crate::convert::outcome_to_pb;
use crate::convert_base::{FromProto, nest, required};
use crate::convert_goal::pose_goal_solution_to_pb;
use crate::convert_scene;
use crate::error::ServiceError;
use crate::metrics;
use crate::options::RequestOptions;
use crate::pb;
use deft_planning::GoalProblem;
use std::sync::Arc;

pub(crate) async fn plan(
    state: Arc<State>,
    call: Call,
    req: pb::PlanRequest,
) -> Result<pb::PlanResponse, ServiceError> {
    let backend = state.ready()?;
    let card = backend.card();
    let pb::PlanRequest {
        mut problem,
        options,
    } = req;
    // The stored scene it names: one version, fetched now, used for the whole request.
    let scene_id = problem.as_ref().map_or("", |p| p.scene_id.as_str());
    let fetched = fetch(&state.scenes, scene_id).await?;
    let mut v = Vec::new();
    let world = convert_scene::problem_world(&fetched, problem.as_mut(), &mut v);
    let problem = required(
        "problem",
        problem,
        |p| GoalProblem::from_proto((p, state.problem_context(card, &fetched))),
        &mut v,
    );
    // Options are optional as a whole: their conversion applies the defaults to an absent message.
    let options = RequestOptions::try_from((options, state.options_context(card)))
        .map_err(|e| v.extend(nest("options")(e)))
        .ok();
    let (Some(problem), Some(mut options), Some(world)) = (problem, options, world) else {
        return Err(ServiceError::Invalid(v));
    };
    options.deadline = call.deadline;
    // Every planner (classical included) runs under a plan permit, held until the answer.
    let _permit = state.plan_permit("Plan")?;
    tracing::debug!(
        task = problem.task.name(),
        samples = options.samples,
        seed = options.seed,
        "plan"
    );
    let (out, resolved) = backend.plan_goal(problem, options, world.obstacles).await?;
    metrics::record_plan(&call.span, out.planner.as_str(), out.found, &out.timings);
    metrics::record_answer(out.strategy, out.planner);
    let mut resp = outcome_to_pb(out, &state.robot.joint_names, call.id);
    resp.goal = resolved.problem.goal.to_vec();
    resp.pose_goal_solution = resolved
        .pose_solution
        .as_ref()
        .map(pose_goal_solution_to_pb);
    (resp.scene_id, resp.scene_version) = world.stored.unwrap_or_default();
    Ok(resp)
}
