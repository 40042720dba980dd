//! The server's scene store, chosen at start (`--scene-store`): [`Scenes::Local`], the process's own
//! [`SceneStore`] (`memory`, or `dir` persisted in `--scene-dir`), or [`Scenes::Shared`], a Redis that
//! every replica shares ([`shared::SharedScenes`]: compare-and-set writes, a per-replica cache checked
//! against the store's version on every read).
//!
//! Every operation is async and answers with the store's own view: a read takes one whole version of
//! a scene (an `Arc`, the same snapshot for the whole request), a write answers the version it made.
//! A shared store that cannot be reached is [`ScenesError::Unreachable`] (UNAVAILABLE with RetryInfo
//! over gRPC); the local stores never are.

pub mod config;
pub mod shared;

use deft_core::scene::{Scene, SceneStore, StoreError, StoredScene};
use std::sync::Arc;

/// One stored scene as ListScenes shows it.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct SceneInfo {
    pub id: String,
    pub version: u64,
    pub objects: u32,
}

/// Why a scene store operation failed.
#[derive(Debug, thiserror::Error)]
pub enum ScenesError {
    /// A refusal of the store itself (a bad id, the store full, a local write that failed).
    #[error(transparent)]
    Store(#[from] StoreError),
    /// The shared store cannot be reached (or did not answer in time): retry later.
    #[error("the scene store {store} cannot be reached ({op}): {reason}")]
    Unreachable {
        store: String,
        op: &'static str,
        reason: String,
    },
    /// The shared store holds something this server cannot read (another program wrote it).
    #[error("the scene store holds an unreadable scene `{id}`: {reason}")]
    Corrupt { id: String, reason: String },
}

/// The stored scenes of a server.
#[derive(Debug, Clone)]
pub enum Scenes {
    /// This process's store (`memory` or `dir`).
    Local(Arc<SceneStore>),
    /// The shared Redis store.
    Shared(Arc<shared::SharedScenes>),
}

/// A local write on the blocking pool (it may fsync).
async fn blocking<T: Send + 'static>(
    f: impl FnOnce() -> Result<T, StoreError> + Send + 'static,
) -> Result<T, ScenesError> {
    tokio::task::spawn_blocking(f)
        .await
        .map_err(|e| {
            ScenesError::Store(StoreError::Io {
                path: "scene store task".into(),
                source: std::io::Error::other(e.to_string()),
            })
        })?
        .map_err(ScenesError::from)
}

impl Scenes {
    /// The store `choice` names and the scenes stored in it now. A shared store that cannot be reached
    /// yet is not an error (the server starts; scene_id requests answer UNAVAILABLE until it can):
    /// the log says so. A `dir` store whose files cannot be read is.
    pub async fn open(choice: &config::StoreChoice) -> Result<(Self, usize), ScenesError> {
        crate::metrics::register_scene_store();
        match choice {
            config::StoreChoice::Memory => Ok((Self::in_memory(), 0)),
            config::StoreChoice::Dir(dir) => {
                let store = SceneStore::open(dir)?;
                let n = store.len();
                Ok((Scenes::Local(Arc::new(store)), n))
            }
            config::StoreChoice::Redis(target) => {
                let store = shared::SharedScenes::connect(target)?;
                let n = match store.list().await {
                    Ok(l) => {
                        tracing::info!(store = %store.url(), scenes = l.len(), "shared scene store");
                        l.len()
                    }
                    Err(e) => {
                        tracing::warn!(error = %e, "the shared scene store cannot be reached at start: serving; scene_id requests answer UNAVAILABLE until it can");
                        0
                    }
                };
                Ok((Scenes::Shared(store), n))
            }
        }
    }

    /// A store in this process's memory.
    pub fn in_memory() -> Self {
        Scenes::Local(Arc::new(SceneStore::in_memory()))
    }

    /// The backend's name (`memory`, `dir`, `redis`) for logs and the metric.
    pub fn kind(&self) -> &'static str {
        match self {
            Scenes::Local(s) if s.is_persistent() => "dir",
            Scenes::Local(_) => "memory",
            Scenes::Shared(_) => "redis",
        }
    }

    /// The current version of `id` (one whole version, shared), `None` when none is stored.
    pub async fn get(&self, id: &str) -> Result<Option<StoredScene>, ScenesError> {
        match self {
            Scenes::Local(s) => Ok(s.get(id)),
            Scenes::Shared(s) => s.get(id).await,
        }
    }

    /// Store `scene` as the next version of `id`: the version made and the scenes stored after it.
    pub async fn put(&self, id: &str, scene: Scene) -> Result<(u64, usize), ScenesError> {
        match self {
            Scenes::Local(s) => {
                let (s, id) = (s.clone(), id.to_string());
                blocking(move || Ok((s.put(&id, scene)?, s.len()))).await
            }
            Scenes::Shared(s) => s.put(id, scene).await,
        }
    }

    /// Remove `id`: the version removed (`None`: none was stored) and the scenes stored after it.
    pub async fn delete(&self, id: &str) -> Result<(Option<u64>, usize), ScenesError> {
        match self {
            Scenes::Local(s) => {
                let (s, id) = (s.clone(), id.to_string());
                blocking(move || Ok((s.delete(&id)?, s.len()))).await
            }
            Scenes::Shared(s) => s.delete(id).await,
        }
    }

    /// Every stored scene's id, current version and object count, by id.
    pub async fn list(&self) -> Result<Vec<SceneInfo>, ScenesError> {
        match self {
            Scenes::Local(s) => Ok(s
                .list()
                .into_iter()
                .map(|s| SceneInfo {
                    objects: s.scene.len() as u32,
                    id: s.id,
                    version: s.version,
                })
                .collect()),
            Scenes::Shared(s) => s.list().await,
        }
    }
}
