//! GetModelInfo: the loaded model's card and the engine's settings.

use super::call::Call;
use super::state::State;
use crate::error::ServiceError;
use crate::pb;
use deft_diffusion::engine::MAX_SAMPLES_PER_REQUEST;
use std::sync::Arc;

pub(crate) async fn get_model_info(
    state: Arc<State>,
    _call: Call,
    req: pb::GetModelInfoRequest,
) -> Result<pb::GetModelInfoResponse, ServiceError> {
    let pb::GetModelInfoRequest {} = req;
    let backend = state.ready()?;
    let card = backend.card();
    let engine = backend.engine();
    let sampler = engine.sampler();
    Ok(pb::GetModelInfoResponse {
        card_json: serde_json::to_string_pretty(&card.raw)
            .map_err(|e| ServiceError::Internal(format!("model card JSON: {e}")))?,
        name: card.name.clone(),
        schema_version: card.schema_version.clone(),
        robot: card.robot.clone(),
        joint_names: card.joint_names.clone(),
        horizon: card.horizon as u32,
        dt: card.dt,
        horizon_s: card.horizon_s,
        task_order: card.task_order.clone(),
        steps: sampler.steps() as u32,
        train_steps: card.schedule.num_train_timesteps as u32,
        scheduler: sampler.scheduler.name().to_string(),
        onnx_sha256: card.onnx_file_sha256.clone(),
        max_samples: MAX_SAMPLES_PER_REQUEST as u32,
        max_batch: engine.config().max_batch as u32,
    })
}
