//! ListScenes: the stored scenes' ids, versions and object counts.

use super::call::Call;
use super::state::State;
use crate::error::ServiceError;
use crate::pb;
use std::sync::Arc;

pub(crate) async fn list_scenes(
    state: Arc<State>,
    _call: Call,
    req: pb::ListScenesRequest,
) -> Result<pb::ListScenesResponse, ServiceError> {
    let store = state.accepting()?;
    let pb::ListScenesRequest {} = req;
    Ok(pb::ListScenesResponse {
        scenes: store
            .list()
            .await?
            .into_iter()
            .map(|s| pb::StoredSceneInfo {
                objects: s.objects,
                id: s.id,
                version: s.version,
            })
            .collect(),
    })
}
