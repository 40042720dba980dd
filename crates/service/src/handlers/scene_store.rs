//! The stored-scene RPCs' shared pieces: PutScene, GetScene, ListScenes and DeleteScene work on the
//! server's [`SceneStore`] (`deft serve --scene-dir`: persisted; otherwise in memory). A Plan,
//! Validate or PlanSequence names a stored scene by `scene_id`; [`crate::convert_scene::resolve`]
//! takes one whole version of it for the whole request.
//!
//! Errors: a bad id or a full store is INVALID_ARGUMENT naming `id`, a bad scene names
//! `scene.objects[i]…` as an inline scene does, an id not stored is NOT_FOUND (GetScene,
//! DeleteScene), a failed write INTERNAL. The writes touch the disk: they run on the blocking pool.

use crate::error::ServiceError;
use deft_core::scene::StoreError;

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

pub(crate) fn not_found(id: &str) -> ServiceError {
    ServiceError::NotFound(format!(
        "no scene `{id}` is stored (ListScenes lists the stored ones)"
    ))
}

/// A store write on the blocking pool (it may fsync).
pub(crate) async fn blocking<T: Send + 'static>(
    f: impl FnOnce() -> Result<T, StoreError> + Send + 'static,
) -> Result<T, ServiceError> {
    tokio::task::spawn_blocking(f)
        .await
        .map_err(|e| ServiceError::Internal(format!("scene store task: {e}")))?
        .map_err(ServiceError::from)
}
