//! PutScene: store a scene under an id (a new version when the id is stored); UNAVAILABLE only
//! while draining (no model needed). Refusals as `scene_store.rs` says.

use super::call::Call;
use super::state::State;
use crate::convert_scene::scene;
use crate::error::ServiceError;
use crate::error::Violation;
use crate::metrics;
use crate::pb;
use deft_core::scene::{Scene, check_id};
use std::sync::Arc;

pub(crate) async fn put_scene(
    state: Arc<State>,
    _call: Call,
    req: pb::PutSceneRequest,
) -> Result<pb::PutSceneResponse, ServiceError> {
    let store = state.accepting()?;
    let pb::PutSceneRequest { id, scene: msg } = req;
    let mut v = Vec::new();
    if let Err(e) = check_id(&id) {
        v.push(Violation::new("id", e.to_string()));
    }
    let checked = match msg {
        None => Some(Scene::default()),
        Some(m) => scene("scene", &m).map_err(|e| v.extend(e)).ok(),
    };
    let Some(checked) = checked.filter(|_| v.is_empty()) else {
        return Err(ServiceError::Invalid(v));
    };
    let objects = checked.len() as u32;
    let (version, stored) = store.put(&id, checked).await?;
    metrics::record_scene_write(Some("put"), stored);
    tracing::info!(scene = %id, version, objects, "scene stored");
    Ok(pb::PutSceneResponse {
        id,
        version,
        objects,
    })
}
