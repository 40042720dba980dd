//! The stored-scene RPCs (issue 13): PutScene, GetScene, ListScenes, DeleteScene over the server's
//! [`SceneStore`] (`deft serve --scene-dir`: persisted; otherwise in memory). A Plan, Validate or
//! PlanSequence names a stored scene by `scene_id`; [`super::convert_scene::resolve`] takes one whole
//! version of it for the whole request.
//!
//! Errors: a bad id or a full store is INVALID_ARGUMENT naming `id`, a bad scene names
//! `scene.objects[i]…` as an inline scene does, an id not stored is NOT_FOUND (GetScene,
//! DeleteScene), a failed write INTERNAL. The writes touch the disk: they run on the blocking pool.

use super::convert_scene::{scene, scene_to_pb};
use super::error::{ServiceError, Violation};
use super::metrics;
use super::pb;
use deft_core::scene::{Scene, SceneStore, StoreError, check_id};
use std::sync::Arc;

impl From<StoreError> for ServiceError {
    fn from(e: StoreError) -> Self {
        match e {
            StoreError::Id { .. } | StoreError::Full { .. } => {
                ServiceError::invalid("id", e.to_string())
            }
            StoreError::Io { .. } | StoreError::File { .. } => {
                ServiceError::Internal(e.to_string())
            }
        }
    }
}

fn not_found(id: &str) -> ServiceError {
    ServiceError::NotFound(format!(
        "no scene `{id}` is stored (ListScenes lists the stored ones)"
    ))
}

/// A store write on the blocking pool (it may fsync).
async fn blocking<T: Send + 'static>(
    f: impl FnOnce() -> Result<T, StoreError> + Send + 'static,
) -> Result<T, ServiceError> {
    tokio::task::spawn_blocking(f)
        .await
        .map_err(|e| ServiceError::Internal(format!("scene store task: {e}")))?
        .map_err(ServiceError::from)
}

pub async fn put(
    store: Arc<SceneStore>,
    req: pb::PutSceneRequest,
) -> Result<pb::PutSceneResponse, ServiceError> {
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
    let key = id.clone();
    let (version, stored) = blocking(move || {
        let version = store.put(&key, checked)?;
        Ok((version, store.len()))
    })
    .await?;
    metrics::record_scene_write(Some("put"), stored);
    tracing::info!(scene = %id, version, objects, "scene stored");
    Ok(pb::PutSceneResponse {
        id,
        version,
        objects,
    })
}

pub fn get(
    store: &SceneStore,
    req: pb::GetSceneRequest,
) -> Result<pb::GetSceneResponse, ServiceError> {
    let pb::GetSceneRequest { id } = req;
    check_id(&id)?;
    let s = store.get(&id).ok_or_else(|| not_found(&id))?;
    Ok(pb::GetSceneResponse {
        id,
        version: s.version,
        scene: Some(scene_to_pb(&s.scene)),
    })
}

pub fn list(store: &SceneStore, req: pb::ListScenesRequest) -> pb::ListScenesResponse {
    let pb::ListScenesRequest {} = req;
    pb::ListScenesResponse {
        scenes: store
            .list()
            .into_iter()
            .map(|s| pb::StoredSceneInfo {
                objects: s.scene.len() as u32,
                id: s.id,
                version: s.version,
            })
            .collect(),
    }
}

pub async fn delete(
    store: Arc<SceneStore>,
    req: pb::DeleteSceneRequest,
) -> Result<pb::DeleteSceneResponse, ServiceError> {
    let pb::DeleteSceneRequest { id } = req;
    check_id(&id)?;
    let key = id.clone();
    let (removed, stored) = blocking(move || {
        let removed = store.delete(&key)?;
        Ok((removed, store.len()))
    })
    .await?;
    let version = removed.ok_or_else(|| not_found(&id))?;
    metrics::record_scene_write(Some("delete"), stored);
    tracing::info!(scene = %id, version, "scene deleted");
    Ok(pb::DeleteSceneResponse { id, version })
}
