//! DeleteScene: remove a stored scene; NOT_FOUND when none is stored under the id.

use super::call::Call;
use super::scene_store::not_found;
use super::state::State;
use crate::error::ServiceError;
use crate::metrics;
use crate::pb;
use deft_core::scene::check_id;
use std::sync::Arc;

pub(crate) async fn delete_scene(
    state: Arc<State>,
    _call: Call,
    req: pb::DeleteSceneRequest,
) -> Result<pb::DeleteSceneResponse, ServiceError> {
    let store = state.accepting()?;
    let pb::DeleteSceneRequest { id } = req;
    check_id(&id)?;
    let (removed, stored) = store.delete(&id).await?;
    let version = removed.ok_or_else(|| not_found(&id))?;
    metrics::record_scene_write(Some("delete"), stored);
    tracing::info!(scene = %id, version, "scene deleted");
    Ok(pb::DeleteSceneResponse { id, version })
}
