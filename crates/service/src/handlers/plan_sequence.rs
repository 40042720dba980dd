//! PlanSequence: a start and segments (conversions in `convert_sequence.rs`, planning in
//! `deft_planning::sequence`), planned under a plan permit.

use super::call::Call;
use super::scene_store::fetch;
use super::state::State;
use crate::convert_sequence;
use crate::error::ServiceError;
use crate::pb;
use std::sync::Arc;

pub(crate) async fn plan_sequence(
    state: Arc<State>,
    call: Call,
    req: pb::PlanSequenceRequest,
) -> Result<pb::PlanSequenceResponse, ServiceError> {
    let backend = state.ready()?;
    let card = backend.card();
    let fetched = fetch(&state.scenes, &req.scene_id).await?;
    let ctx = (
        state.problem_context(card, &fetched),
        state.options_context(card),
    );
    let (seq, mut options) =
        convert_sequence::sequence_request(req, ctx.0, ctx.1).map_err(ServiceError::Invalid)?;
    options.deadline = call.deadline;
    let _permit = state.plan_permit("PlanSequence")?;
    let seed = options.seed;
    let out = backend.plan_sequence(&seq, options).await?;
    let names = &state.robot.joint_names;
    Ok(convert_sequence::sequence_outcome_to_pb(
        out, names, call.id, seed,
    ))
}
