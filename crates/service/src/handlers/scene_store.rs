//! The stored-scene RPCs' shared pieces: PutScene, GetScene, ListScenes and DeleteScene work on the
//! server's [`crate::scenes::Scenes`] (`--scene-store`: memory, `dir` persisted in `--scene-dir`, or a
//! shared Redis). A Plan, Validate or PlanSequence names a stored scene by `scene_id`: the handler
//! fetches that one version first ([`fetch`]) and [`crate::convert_scene::resolve`] uses it for the
//! whole request.
//!
//! Errors: a bad id or a full store is INVALID_ARGUMENT naming `id`, a bad scene names
//! `scene.objects[i]…` as an inline scene does, an id not stored is NOT_FOUND (GetScene,
//! DeleteScene), a failed local write INTERNAL, a shared store that cannot be reached UNAVAILABLE with
//! RetryInfo.

use crate::convert_scene::Fetched;
use crate::error::ServiceError;
use crate::scenes::{Scenes, ScenesError};
use deft_core::scene::{StoreError, check_id};

impl From<ScenesError> for ServiceError {
    fn from(e: ScenesError) -> Self {
        match e {
            ScenesError::Store(StoreError::Id { .. } | StoreError::Full { .. }) => {
                ServiceError::invalid("id", e.to_string())
            }
            ScenesError::Store(StoreError::Io { .. } | StoreError::File { .. })
            | ScenesError::Corrupt { .. } => ServiceError::Internal(e.to_string()),
            ScenesError::Unreachable { .. } => ServiceError::StoreUnavailable(format!(
                "{e} (retry later; requests with an inline scene are not affected)"
            )),
        }
    }
}

impl From<StoreError> for ServiceError {
    fn from(e: StoreError) -> Self {
        ScenesError::Store(e).into()
    }
}

pub(crate) fn not_found(id: &str) -> ServiceError {
    ServiceError::NotFound(format!(
        "no scene `{id}` is stored (ListScenes lists the stored ones)"
    ))
}

/// The stored scene a request names (`scene_id`; empty: none), one whole version taken now, for
/// [`crate::convert_scene::resolve`]. An id that is not a valid id, or not stored, is left to the
/// resolution to refuse by name; a store that cannot be reached is UNAVAILABLE.
pub(crate) async fn fetch(scenes: &Scenes, scene_id: &str) -> Result<Fetched, ServiceError> {
    if scene_id.is_empty() || check_id(scene_id).is_err() {
        return Ok(Fetched::default());
    }
    Ok(Fetched(scenes.get(scene_id).await?))
}
