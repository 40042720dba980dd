//! `--scene scene.json` of `deft plan` and `deft validate`: a collision scene in the proto's JSON shape
//! (`deft_core::scene`'s `SceneJson`), read and checked; a bad file is an error naming the file and the
//! field (exit 2).

use anyhow::Context;
use deft_core::robot::Obstacles;
use deft_core::scene::{Scene, SceneFileError};
use std::path::Path;
use std::sync::Arc;

/// The scene of `--scene` (none without the flag), as the world's obstacles.
pub fn obstacles_from(path: Option<&Path>) -> anyhow::Result<Obstacles> {
    let Some(path) = path else {
        return Ok(Obstacles::default());
    };
    std::fs::metadata(path).with_context(|| format!("--scene: cannot read {}", path.display()))?;
    // Mesh objects may name an STL or OBJ file, relative to the scene file.
    let scene = Scene::from_json_file(path).map_err(|e| match e {
        SceneFileError::Json { reason } => {
            anyhow::anyhow!("scene {}: invalid scene JSON: {reason}", path.display())
        }
        e => anyhow::anyhow!("{} {e}", path.display()),
    })?;
    Ok(Obstacles::new(Some(Arc::new(scene)), vec![]))
}
