//! Stored scenes: named scenes with versions, shared as whole snapshots, optionally persisted in a
//! directory (one JSON file per scene, written atomically).
//!
//! Each [`SceneStore::put`] makes a new version of its id (1 for a new id). A reader gets an
//! [`Arc`] of one whole version ([`SceneStore::get`]): a put replaces the map entry with a new `Arc`
//! only after the scene is checked and (with a directory) written, so a reader never sees a scene
//! half-way. Persistence uses `tempfile`'s `persist` (write to a temporary file in the same directory,
//! then rename over the old file), so a crash leaves either the old or the new file, never a torn one.
//! The directory is fsynced after each rename and delete. At most [`MAX_STORED`] scenes; ids are 1 to
//! [`super::MAX_ID_BYTES`] bytes of `A-Z a-z 0-9 . _ -` (not starting with `.`), so that an id is also a
//! safe file name (`<id>.json`; a file whose id is not its name is refused at load). Versions are
//! monotone per id while it is stored; a deleted id starts again at 1.

use super::{MAX_ID_BYTES, Scene, SceneError, SceneJson};
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::io::Write;
use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex, RwLock};

/// Most scenes a store holds.
pub const MAX_STORED: usize = 1024;

/// One version of a stored scene.
#[derive(Debug, Clone, PartialEq)]
pub struct StoredScene {
    pub id: String,
    pub version: u64,
    pub scene: Arc<Scene>,
}

/// Why a store operation failed.
#[derive(Debug, thiserror::Error)]
pub enum StoreError {
    #[error("scene id `{id}`: {reason}")]
    Id { id: String, reason: &'static str },
    #[error("{count} scenes are stored, at most {max}: delete one first")]
    Full { count: usize, max: usize },
    #[error("scene store {path}: {source}")]
    Io {
        path: String,
        source: std::io::Error,
    },
    #[error("stored scene {path}: {reason}")]
    File { path: String, reason: String },
}

/// The file of one stored scene.
#[derive(Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct SceneFile {
    id: String,
    version: u64,
    scene: SceneJson,
}

/// Named, versioned scenes (see the module documentation).
#[derive(Debug)]
pub struct SceneStore {
    dir: Option<PathBuf>,
    scenes: RwLock<BTreeMap<String, StoredScene>>,
    /// Serialises writers (version numbering and files); readers only take `scenes`' read lock.
    writer: Mutex<()>,
}

/// Checks an id: 1 to 128 bytes of `A-Z a-z 0-9 . _ -`, not starting with `.`.
pub fn check_id(id: &str) -> Result<(), StoreError> {
    let bad = |reason| {
        Err(StoreError::Id {
            id: id.chars().take(64).collect(),
            reason,
        })
    };
    if id.is_empty() || id.len() > MAX_ID_BYTES {
        return bad("an id is 1 to 128 bytes");
    }
    if id.starts_with('.') {
        return bad("an id must not start with `.`");
    }
    if !id
        .bytes()
        .all(|b| b.is_ascii_alphanumeric() || b"._-".contains(&b))
    {
        return bad("an id holds only A-Z a-z 0-9 . _ -");
    }
    Ok(())
}

fn io(path: &Path) -> impl FnOnce(std::io::Error) -> StoreError + '_ {
    move |source| StoreError::Io {
        path: path.display().to_string(),
        source,
    }
}

/// fsync the directory itself, so that a rename or a removal in it survives a crash.
fn sync_dir(dir: &Path) -> Result<(), StoreError> {
    std::fs::File::open(dir)
        .and_then(|d| d.sync_all())
        .map_err(io(dir))
}

/// How the temporary file of a write begins (then random characters): removed by
/// [`SceneStore::open`] when a crash left one.
pub const TMP_PREFIX: &str = ".tmp";

impl SceneStore {
    /// A store in memory only.
    pub const fn in_memory() -> Self {
        SceneStore {
            dir: None,
            scenes: RwLock::new(BTreeMap::new()),
            writer: Mutex::new(()),
        }
    }

    /// A store persisted in `dir` (created when missing), loaded with every `*.json` scene file in it;
    /// a file that cannot be read or checked is an error naming it. The temporary files a write
    /// killed mid-way left behind ([`TMP_PREFIX`]`*`: no id starts with `.`) are removed first.
    pub fn open(dir: &Path) -> Result<Self, StoreError> {
        std::fs::create_dir_all(dir).map_err(io(dir))?;
        let mut scenes = BTreeMap::new();
        for entry in std::fs::read_dir(dir).map_err(io(dir))? {
            let entry = entry.map_err(io(dir))?;
            let path = entry.path();
            let leftover = entry
                .file_name()
                .to_str()
                .is_some_and(|n| n.starts_with(TMP_PREFIX));
            if leftover && entry.file_type().map_err(io(&path))?.is_file() {
                std::fs::remove_file(&path).map_err(io(&path))?;
                tracing::warn!(path = %path.display(), "removed a temporary scene file left by an interrupted write");
                continue;
            }
            if path.extension().is_none_or(|e| e != "json") {
                continue;
            }
            let file_err = |reason: String| StoreError::File {
                path: path.display().to_string(),
                reason,
            };
            let text = std::fs::read_to_string(&path).map_err(io(&path))?;
            let f: SceneFile = serde_json::from_str(&text).map_err(|e| file_err(e.to_string()))?;
            check_id(&f.id)?;
            if path.file_stem().and_then(|s| s.to_str()) != Some(f.id.as_str()) {
                return Err(file_err(format!(
                    "holds scene `{}`, not its file name",
                    f.id
                )));
            }
            let scene =
                Scene::try_from(&f.scene).map_err(|e: SceneError| file_err(e.to_string()))?;
            scenes.insert(
                f.id.clone(),
                StoredScene {
                    id: f.id,
                    version: f.version,
                    scene: Arc::new(scene),
                },
            );
        }
        if scenes.len() > MAX_STORED {
            return Err(StoreError::Full {
                count: scenes.len(),
                max: MAX_STORED,
            });
        }
        Ok(SceneStore {
            dir: Some(dir.to_path_buf()),
            scenes: RwLock::new(scenes),
            writer: Mutex::new(()),
        })
    }

    fn read(&self) -> std::sync::RwLockReadGuard<'_, BTreeMap<String, StoredScene>> {
        // A writer that panicked left the map whole (it replaces entries only): keep serving it.
        self.scenes.read().unwrap_or_else(|e| e.into_inner())
    }

    fn write(&self) -> std::sync::RwLockWriteGuard<'_, BTreeMap<String, StoredScene>> {
        self.scenes.write().unwrap_or_else(|e| e.into_inner())
    }

    /// Store `scene` as the next version of `id` (1 for a new id); the version.
    pub fn put(&self, id: &str, scene: Scene) -> Result<u64, StoreError> {
        check_id(id)?;
        let _writer = self.writer.lock().unwrap_or_else(|e| e.into_inner());
        let (version, count) = {
            let map = self.read();
            (map.get(id).map_or(1, |s| s.version + 1), map.len())
        };
        if version == 1 && count >= MAX_STORED {
            return Err(StoreError::Full {
                count,
                max: MAX_STORED,
            });
        }
        if let Some(dir) = &self.dir {
            let file = SceneFile {
                id: id.to_string(),
                version,
                scene: SceneJson::from(&scene),
            };
            let text = serde_json::to_vec_pretty(&file).map_err(|e| StoreError::File {
                path: dir.display().to_string(),
                reason: e.to_string(),
            })?;
            let mut tmp = tempfile::Builder::new()
                .prefix(TMP_PREFIX)
                .tempfile_in(dir)
                .map_err(io(dir))?;
            tmp.write_all(&text).map_err(io(dir))?;
            tmp.as_file().sync_all().map_err(io(dir))?;
            let path = dir.join(format!("{id}.json"));
            tmp.persist(&path).map_err(|e| StoreError::Io {
                path: path.display().to_string(),
                source: e.error,
            })?;
            sync_dir(dir)?;
        }
        self.write().insert(
            id.to_string(),
            StoredScene {
                id: id.to_string(),
                version,
                scene: Arc::new(scene),
            },
        );
        Ok(version)
    }

    /// The current version of `id` (one whole version, shared).
    pub fn get(&self, id: &str) -> Option<StoredScene> {
        self.read().get(id).cloned()
    }

    /// Every stored scene's current version, by id.
    pub fn list(&self) -> Vec<StoredScene> {
        self.read().values().cloned().collect()
    }

    /// Number of stored scenes.
    pub fn len(&self) -> usize {
        self.read().len()
    }

    pub fn is_empty(&self) -> bool {
        self.read().is_empty()
    }

    /// Whether the store writes its scenes to a directory.
    pub fn is_persistent(&self) -> bool {
        self.dir.is_some()
    }

    /// Remove `id`; the version removed, `None` when it was not stored.
    pub fn delete(&self, id: &str) -> Result<Option<u64>, StoreError> {
        check_id(id)?;
        let _writer = self.writer.lock().unwrap_or_else(|e| e.into_inner());
        if !self.read().contains_key(id) {
            return Ok(None);
        }
        if let Some(dir) = &self.dir {
            let path = dir.join(format!("{id}.json"));
            std::fs::remove_file(&path).map_err(io(&path))?;
            sync_dir(dir)?;
        }
        Ok(self.write().remove(id).map(|s| s.version))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::pose::Pose;
    use crate::scene::{CollisionObject, Shape};

    /// `n` spheres of radius `r`: a scene whose every object carries the same number, so that a torn
    /// scene would show.
    fn uniform(n: usize, r: f64) -> Scene {
        let objects = (0..n)
            .map(|i| CollisionObject {
                id: format!("s{i}"),
                pose: Pose::new([0.5, 0.1 * i as f64, 0.3], [0.0, 0.0, 0.0, 1.0]).unwrap(),
                shape: Shape::Sphere { radius: r },
            })
            .collect();
        Scene::new(objects, 0.0).unwrap()
    }

    #[test]
    fn eight_threads_putting_and_planning_never_see_a_torn_scene() {
        let dir = tempfile::tempdir().unwrap();
        let store = Arc::new(SceneStore::open(dir.path()).unwrap());
        store.put("cell", uniform(1, 0.01)).unwrap();
        let robot = crate::Robot::panda().unwrap();
        std::thread::scope(|s| {
            for w in 0..4 {
                let store = store.clone();
                s.spawn(move || {
                    for k in 1..=25 {
                        // Version-specific content: k + 1 objects of radius (k + 1) cm.
                        let n = (k % 7) + 1;
                        store
                            .put("cell", uniform(n, 0.01 * n as f64 + 0.001 * w as f64))
                            .unwrap();
                    }
                });
            }
            for _ in 0..4 {
                let (store, robot) = (store.clone(), &robot);
                s.spawn(move || {
                    let mut last = 0;
                    for _ in 0..200 {
                        let got = store.get("cell").unwrap();
                        assert!(got.version >= last, "{} < {last}", got.version);
                        last = got.version;
                        let n = got.scene.len();
                        let radius = |o: &CollisionObject| match o.shape {
                            Shape::Sphere { radius } => radius,
                            _ => f64::NAN,
                        };
                        let r0 = radius(&got.scene.objects()[0]);
                        assert!((r0 - 0.01 * n as f64).abs() < 0.0035, "{n} objects, r {r0}");
                        assert!(got.scene.objects().iter().all(|o| radius(o) == r0));
                        // Planning against the snapshot: a world built from it.
                        let world = crate::robot::CollisionWorld::with_scene(
                            robot,
                            Some(got.scene.clone()),
                            vec![],
                        );
                        let _ = world.is_free(&crate::robot::READY);
                    }
                });
            }
        });
        assert_eq!(store.get("cell").unwrap().version, 101);
    }

    #[test]
    fn a_temporary_file_left_by_a_crash_is_removed_at_start_and_nothing_else() {
        let dir = tempfile::tempdir().unwrap();
        {
            let store = SceneStore::open(dir.path()).unwrap();
            store.put("table", uniform(2, 0.05)).unwrap();
        }
        // A write killed mid-way: a torn temporary file (what `tempfile` names it).
        let torn = dir.path().join(".tmpAb3dEf");
        std::fs::write(&torn, vec![b'{'; 65_536]).unwrap();
        // Not ours: kept.
        std::fs::write(dir.path().join("notes.txt"), "keep me").unwrap();
        std::fs::create_dir(dir.path().join(".tmpdir")).unwrap();
        let store = SceneStore::open(dir.path()).unwrap();
        assert!(!torn.exists(), "the torn temporary file is still there");
        assert_eq!(store.get("table").unwrap().version, 1);
        let mut left: Vec<_> = std::fs::read_dir(dir.path())
            .unwrap()
            .map(|e| e.unwrap().file_name().into_string().unwrap())
            .collect();
        left.sort();
        assert_eq!(left, [".tmpdir", "notes.txt", "table.json"]);
    }

    #[test]
    fn a_restart_keeps_the_stored_scenes() {
        let dir = tempfile::tempdir().unwrap();
        {
            let store = SceneStore::open(dir.path()).unwrap();
            assert_eq!(store.put("table", uniform(2, 0.05)).unwrap(), 1);
            assert_eq!(store.put("table", uniform(3, 0.05)).unwrap(), 2);
            assert_eq!(store.put("shelf", uniform(1, 0.2)).unwrap(), 1);
            assert_eq!(store.put("gone", uniform(1, 0.2)).unwrap(), 1);
            assert_eq!(store.delete("gone").unwrap(), Some(1));
            assert_eq!(store.delete("gone").unwrap(), None);
        }
        let store = SceneStore::open(dir.path()).unwrap();
        let ids: Vec<_> = store
            .list()
            .into_iter()
            .map(|s| (s.id, s.version))
            .collect();
        assert_eq!(ids, [("shelf".to_string(), 1), ("table".to_string(), 2)]);
        assert_eq!(*store.get("table").unwrap().scene, uniform(3, 0.05));
        // Only the scene files are left (the temporary files were renamed).
        assert_eq!(std::fs::read_dir(dir.path()).unwrap().count(), 2);
        // Ids are file names: refused when they could escape the directory.
        for bad in ["", "../x", ".hidden", "a/b", &"x".repeat(129)] {
            assert!(matches!(
                store.put(bad, uniform(1, 0.1)),
                Err(StoreError::Id { .. })
            ));
        }
        // A file whose id is not its name is refused.
        let moved = std::fs::read_to_string(dir.path().join("shelf.json")).unwrap();
        std::fs::write(dir.path().join("other.json"), moved).unwrap();
        let e = SceneStore::open(dir.path()).unwrap_err();
        assert!(e.to_string().contains("other.json"), "{e}");
        std::fs::remove_file(dir.path().join("other.json")).unwrap();
        // A torn or foreign file is an error naming it.
        std::fs::write(dir.path().join("bad.json"), "{\"id\": \"bad\"").unwrap();
        let e = SceneStore::open(dir.path()).unwrap_err();
        assert!(e.to_string().contains("bad.json"), "{e}");
    }

    /// The cost of a put of a full scene (printed, not asserted: figures belong to benchmarks).
    #[test]
    fn a_full_scene_is_written_and_read_back() {
        let dir = tempfile::tempdir().unwrap();
        let store = SceneStore::open(dir.path()).unwrap();
        let full = uniform(crate::scene::MAX_OBJECTS, 0.01);
        let t0 = std::time::Instant::now();
        assert_eq!(store.put("full", full.clone()).unwrap(), 1);
        eprintln!(
            "put of {} objects to {}: {:.2} ms",
            full.len(),
            dir.path().display(),
            t0.elapsed().as_secs_f64() * 1e3
        );
        let again = SceneStore::open(dir.path()).unwrap();
        assert_eq!(*again.get("full").unwrap().scene, full);
        assert!(again.is_persistent() && !SceneStore::in_memory().is_persistent());
    }

    #[test]
    fn the_store_is_bounded() {
        let store = SceneStore::in_memory();
        for i in 0..MAX_STORED {
            store.put(&format!("s{i}"), Scene::default()).unwrap();
        }
        let e = store.put("one-more", Scene::default()).unwrap_err();
        assert!(
            matches!(
                e,
                StoreError::Full {
                    count: 1024,
                    max: 1024
                }
            ),
            "{e}"
        );
        // A new version of a stored id still goes in.
        assert_eq!(store.put("s0", Scene::default()).unwrap(), 2);
    }
}
