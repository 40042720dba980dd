//! GetScene: the stored scene of an id and its version; NOT_FOUND when none is stored.

use super::call::Call;
use super::scene_store::not_found;
use super::state::State;
use crate::convert_scene::scene_to_pb;
use crate::error::ServiceError;
use crate::pb;
use deft_core::scene::check_id;
use std::sync::Arc;

pub(crate) async fn get_scene(
    state: Arc<State>,
    _call: Call,
    req: pb::GetSceneRequest,
) -> Result<pb::GetSceneResponse, ServiceError> {
    let store = state.accepting()?;
    let pb::GetSceneRequest { id } = req;
    check_id(&id)?;
    let s = store.get(&id).await?.ok_or_else(|| not_found(&id))?;
    Ok(pb::GetSceneResponse {
        id,
        version: s.version,
        scene: Some(scene_to_pb(&s.scene)),
    })
}
