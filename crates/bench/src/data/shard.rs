//! Shard IO: the safetensors files of `docs/dataset-format.md`.
//!
//! The writer emits the safetensors layout itself (8-byte little-endian header length, JSON header
//! padded with spaces to a multiple of 8, then the tensor bytes) instead of calling
//! `safetensors::serialize`: that function writes the `__metadata__` map in `HashMap` iteration order,
//! which is random per process, and the generator promises identical bytes for the same seed. Here
//! every key is written in sorted order. The files are read back with the `safetensors` crate
//! ([`read_shard`]), which is what the tests check them with.

use deft_core::embodiment::XI_LEN;
use deft_core::robot::{DOF, Joints};
use serde_json::{Value, json};
use std::collections::BTreeMap;
use std::io::Write;
use std::path::{Path, PathBuf};

/// Shard schema written into each file's `__metadata__`.
pub const SHARD_SCHEMA: &str = "deft-shard/1";

/// Errors reading or writing shards.
#[derive(Debug, thiserror::Error)]
pub enum ShardError {
    #[error("{path}: {source}")]
    Io {
        path: String,
        source: std::io::Error,
    },
    #[error("{path}: not a valid shard: {reason}")]
    Format { path: String, reason: String },
    #[error("sample {index} has {found} waypoints, the shard's horizon is {horizon}")]
    Horizon {
        index: usize,
        found: usize,
        horizon: usize,
    },
}

/// One stored sample (raw units).
#[derive(Debug, Clone, PartialEq)]
pub struct ShardSample {
    pub positions: Vec<Joints>,
    pub velocities: Vec<Joints>,
    pub embodiment: [f64; XI_LEN],
    /// 0 = unconstrained, 1 = constrained.
    pub task: u8,
    pub seed: u64,
    /// The scene it was planned in: (family index in `Family::ALL`, scene seed); the optional
    /// tensors `scene_family` / `scene_seed`, written when every sample of the shard has one.
    pub scene: Option<(u8, u64)>,
}

/// A shard read back into memory.
#[derive(Debug, Clone, PartialEq)]
pub struct Shard {
    pub horizon: usize,
    pub dt: f64,
    pub joint_names: Vec<String>,
    /// f32 values, widened back to f64.
    pub samples: Vec<ShardSample>,
}

fn io_err(path: &Path) -> impl FnOnce(std::io::Error) -> ShardError + '_ {
    move |source| ShardError::Io {
        path: path.display().to_string(),
        source,
    }
}

/// Write `samples` as one shard at `path` (via a temporary file renamed into place).
pub fn write_shard(
    path: &Path,
    samples: &[ShardSample],
    horizon: usize,
    dt: f64,
    joint_names: &[String],
) -> Result<(), ShardError> {
    let m = samples.len();
    for (index, s) in samples.iter().enumerate() {
        for found in [s.positions.len(), s.velocities.len()] {
            if found != horizon {
                return Err(ShardError::Horizon {
                    index,
                    found,
                    horizon,
                });
            }
        }
    }
    let mut seed = Vec::with_capacity(m * 8);
    let mut embodiment = Vec::with_capacity(m * XI_LEN * 4);
    let mut positions = Vec::with_capacity(m * horizon * DOF * 4);
    let mut velocities = Vec::with_capacity(m * horizon * DOF * 4);
    let mut task = Vec::with_capacity(m);
    let scenes: Option<Vec<(u8, u64)>> = samples.iter().map(|s| s.scene).collect();
    let scenes = scenes.filter(|_| m > 0);
    let mut scene_family = Vec::new();
    let mut scene_seed = Vec::new();
    for &(f, seed) in scenes.iter().flatten() {
        scene_family.push(f);
        scene_seed.extend_from_slice(&seed.to_le_bytes());
    }
    for s in samples {
        seed.extend_from_slice(&s.seed.to_le_bytes());
        for v in s.embodiment {
            embodiment.extend_from_slice(&(v as f32).to_le_bytes());
        }
        for q in &s.positions {
            for v in q {
                positions.extend_from_slice(&(*v as f32).to_le_bytes());
            }
        }
        for q in &s.velocities {
            for v in q {
                velocities.extend_from_slice(&(*v as f32).to_le_bytes());
            }
        }
        task.push(s.task);
    }
    // Data order as safetensors sorts it: by alignment (largest first), then by name.
    let with_scenes = scenes.is_some();
    let tensors: Vec<(&str, &str, Vec<usize>, &[u8])> = [
        (with_scenes, ("scene_seed", "U64", vec![m], &scene_seed[..])),
        (true, ("seed", "U64", vec![m], &seed[..])),
        (
            true,
            ("embodiment", "F32", vec![m, XI_LEN], &embodiment[..]),
        ),
        (
            true,
            ("positions", "F32", vec![m, horizon, DOF], &positions[..]),
        ),
        (
            true,
            ("velocities", "F32", vec![m, horizon, DOF], &velocities[..]),
        ),
        (
            with_scenes,
            ("scene_family", "U8", vec![m], &scene_family[..]),
        ),
        (true, ("task", "U8", vec![m], &task[..])),
    ]
    .into_iter()
    .filter_map(|(keep, t)| keep.then_some(t))
    .collect();
    let mut header: BTreeMap<String, Value> = BTreeMap::new();
    let metadata: BTreeMap<&str, String> = BTreeMap::from([
        ("dt", format!("{dt}")),
        ("horizon", horizon.to_string()),
        ("joint_names", joint_names.join(",")),
        ("schema", SHARD_SCHEMA.to_string()),
    ]);
    header.insert("__metadata__".into(), json!(metadata));
    let mut offset = 0usize;
    for (name, dtype, shape, data) in &tensors {
        header.insert(
            (*name).into(),
            json!({"dtype": dtype, "shape": shape, "data_offsets": [offset, offset + data.len()]}),
        );
        offset += data.len();
    }
    let mut header_bytes = serde_json::to_vec(&header).map_err(|e| ShardError::Format {
        path: path.display().to_string(),
        reason: e.to_string(),
    })?;
    header_bytes.resize(header_bytes.len().next_multiple_of(8), b' ');
    let tmp: PathBuf = path.with_extension("safetensors.partial");
    {
        let file = std::fs::File::create(&tmp).map_err(io_err(&tmp))?;
        let mut w = std::io::BufWriter::with_capacity(1 << 20, file);
        w.write_all(&(header_bytes.len() as u64).to_le_bytes())
            .map_err(io_err(&tmp))?;
        w.write_all(&header_bytes).map_err(io_err(&tmp))?;
        for (_, _, _, data) in &tensors {
            w.write_all(data).map_err(io_err(&tmp))?;
        }
        w.flush().map_err(io_err(&tmp))?;
    }
    std::fs::rename(&tmp, path).map_err(io_err(path))?;
    Ok(())
}

/// Read a shard with the `safetensors` crate and check its layout against the format.
pub fn read_shard(path: &Path) -> Result<Shard, ShardError> {
    use safetensors::{Dtype, SafeTensors};
    let bytes = std::fs::read(path).map_err(io_err(path))?;
    let fmt = |reason: String| ShardError::Format {
        path: path.display().to_string(),
        reason,
    };
    let (_, meta) = SafeTensors::read_metadata(&bytes).map_err(|e| fmt(e.to_string()))?;
    let st = SafeTensors::deserialize(&bytes).map_err(|e| fmt(e.to_string()))?;
    let md = meta.metadata().clone().unwrap_or_default();
    if md.get("schema").map(String::as_str) != Some(SHARD_SCHEMA) {
        return Err(fmt(format!(
            "schema {:?}, expected {SHARD_SCHEMA}",
            md.get("schema")
        )));
    }
    let horizon: usize = md
        .get("horizon")
        .and_then(|h| h.parse().ok())
        .ok_or_else(|| fmt("metadata horizon missing or not a number".into()))?;
    let dt: f64 = md
        .get("dt")
        .and_then(|h| h.parse().ok())
        .ok_or_else(|| fmt("metadata dt missing or not a number".into()))?;
    let joint_names: Vec<String> = md
        .get("joint_names")
        .map(|s| s.split(',').map(String::from).collect())
        .unwrap_or_default();
    let tensor = |name: &str, dtype: Dtype, width: usize| {
        let t = st.tensor(name).map_err(|e| fmt(format!("{name}: {e}")))?;
        if t.dtype() != dtype {
            return Err(fmt(format!(
                "{name}: dtype {:?}, expected {dtype:?}",
                t.dtype()
            )));
        }
        Ok((
            t.shape().to_vec(),
            t.data()
                .chunks_exact(width)
                .map(<[u8]>::to_vec)
                .collect::<Vec<_>>(),
        ))
    };
    let (seed_shape, seeds) = tensor("seed", Dtype::U64, 8)?;
    let m = seed_shape.first().copied().unwrap_or(0);
    let (emb_shape, emb) = tensor("embodiment", Dtype::F32, 4)?;
    let (pos_shape, pos) = tensor("positions", Dtype::F32, 4)?;
    let (vel_shape, vel) = tensor("velocities", Dtype::F32, 4)?;
    let (task_shape, tasks) = tensor("task", Dtype::U8, 1)?;
    let has_scenes = st.names().contains(&"scene_seed");
    let scenes = if has_scenes {
        let (fs, families) = tensor("scene_family", Dtype::U8, 1)?;
        let (ss, seeds) = tensor("scene_seed", Dtype::U64, 8)?;
        if fs != [m] || ss != [m] {
            return Err(fmt(format!(
                "shapes scene_family {fs:?} scene_seed {ss:?} do not match M = {m}"
            )));
        }
        Some((families, seeds))
    } else {
        None
    };
    if emb_shape != [m, XI_LEN]
        || pos_shape != [m, horizon, DOF]
        || vel_shape != [m, horizon, DOF]
        || task_shape != [m]
    {
        return Err(fmt(format!(
            "shapes embodiment {emb_shape:?} positions {pos_shape:?} velocities {vel_shape:?} task {task_shape:?} \
             do not match M = {m}, T = {horizon}"
        )));
    }
    let f = |b: &Vec<u8>| f32::from_le_bytes([b[0], b[1], b[2], b[3]]) as f64;
    let joints = |data: &[Vec<u8>], i: usize, k: usize| -> Joints {
        std::array::from_fn(|j| f(&data[(i * horizon + k) * DOF + j]))
    };
    let samples = (0..m)
        .map(|i| ShardSample {
            positions: (0..horizon).map(|k| joints(&pos, i, k)).collect(),
            velocities: (0..horizon).map(|k| joints(&vel, i, k)).collect(),
            embodiment: std::array::from_fn(|x| f(&emb[i * XI_LEN + x])),
            task: tasks[i][0],
            seed: u64::from_le_bytes(std::array::from_fn(|b| seeds[i][b])),
            scene: scenes.as_ref().map(|(f, s)| {
                (
                    f[i][0],
                    u64::from_le_bytes(std::array::from_fn(|b| s[i][b])),
                )
            }),
        })
        .collect();
    Ok(Shard {
        horizon,
        dt,
        joint_names,
        samples,
    })
}

/// Read only the ξ of a shard (`embodiment`, raw units, f32 widened to f64): the safetensors header,
/// then that tensor's bytes, without loading the
/// trajectories (a 4096-sample shard is 15 MB, its ξ 0.46 MB). Used by the evaluation's ID/OOD
/// classification (EVALUATION.md §5).
pub fn read_shard_embodiments(path: &Path) -> Result<Vec<[f64; XI_LEN]>, ShardError> {
    use std::io::{Read, Seek, SeekFrom};
    let fmt = |reason: String| ShardError::Format {
        path: path.display().to_string(),
        reason,
    };
    let mut file = std::fs::File::open(path).map_err(io_err(path))?;
    let mut len = [0u8; 8];
    file.read_exact(&mut len).map_err(io_err(path))?;
    let n = u64::from_le_bytes(len);
    if n > 100_000_000 {
        return Err(fmt(format!("header of {n} bytes")));
    }
    let mut header = vec![0u8; n as usize];
    file.read_exact(&mut header).map_err(io_err(path))?;
    let header: Value = serde_json::from_slice(&header).map_err(|e| fmt(format!("header: {e}")))?;
    let md = &header["__metadata__"];
    if md["schema"].as_str() != Some(SHARD_SCHEMA) {
        return Err(fmt(format!(
            "schema {:?}, expected {SHARD_SCHEMA}",
            md["schema"]
        )));
    }
    let t = &header["embodiment"];
    if t["dtype"].as_str() != Some("F32") {
        return Err(fmt(format!(
            "embodiment: dtype {}, expected F32",
            t["dtype"]
        )));
    }
    let shape: Vec<u64> = t["shape"]
        .as_array()
        .map(|a| a.iter().filter_map(Value::as_u64).collect())
        .unwrap_or_default();
    let offsets: Vec<u64> = t["data_offsets"]
        .as_array()
        .map(|a| a.iter().filter_map(Value::as_u64).collect())
        .unwrap_or_default();
    let (m, begin, end) = match (shape.as_slice(), offsets.as_slice()) {
        ([m, w], [b, e]) if *w == XI_LEN as u64 && e >= b && e - b == m * XI_LEN as u64 * 4 => {
            (*m as usize, *b, *e)
        }
        _ => {
            return Err(fmt(format!(
                "embodiment: shape {shape:?}, data_offsets {offsets:?} (expected [M, {XI_LEN}] F32)"
            )));
        }
    };
    file.seek(SeekFrom::Start(8 + n + begin))
        .map_err(io_err(path))?;
    let mut bytes = vec![0u8; (end - begin) as usize];
    file.read_exact(&mut bytes).map_err(io_err(path))?;
    let mut out = Vec::with_capacity(m);
    for row in bytes.chunks_exact(XI_LEN * 4) {
        out.push(std::array::from_fn(|x| {
            let b = &row[4 * x..4 * x + 4];
            f32::from_le_bytes([b[0], b[1], b[2], b[3]]) as f64
        }));
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn round_trips_through_the_safetensors_reader() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("shard-00000.safetensors");
        let sample = |s: u64| ShardSample {
            positions: (0..4).map(|k| [k as f64 * 0.5 + s as f64; DOF]).collect(),
            velocities: (0..4).map(|k| [-(k as f64) * 0.25; DOF]).collect(),
            embodiment: std::array::from_fn(|i| i as f64 * 0.125),
            task: (s % 2) as u8,
            seed: u64::MAX - s,
            scene: None,
        };
        let samples = vec![sample(0), sample(1), sample(2)];
        let names: Vec<String> = (1..=7).map(|j| format!("panda_joint{j}")).collect();
        write_shard(&path, &samples, 4, 0.25, &names).unwrap();
        let back = read_shard(&path).unwrap();
        assert_eq!(back.samples, samples);
        assert_eq!((back.horizon, back.dt), (4, 0.25));
        assert_eq!(back.joint_names, names);
        let xi = read_shard_embodiments(&path).unwrap();
        assert_eq!(xi, samples.iter().map(|s| s.embodiment).collect::<Vec<_>>());
        // Same input, same bytes.
        let first = std::fs::read(&path).unwrap();
        write_shard(&path, &samples, 4, 0.25, &names).unwrap();
        assert_eq!(std::fs::read(&path).unwrap(), first);
        assert_eq!(u64::from_le_bytes(first[..8].try_into().unwrap()) % 8, 0);
        // A wrong horizon is refused.
        let err = write_shard(&path, &samples, 5, 0.25, &names).unwrap_err();
        assert!(
            matches!(
                err,
                ShardError::Horizon {
                    index: 0,
                    found: 4,
                    horizon: 5
                }
            ),
            "{err}"
        );
    }
}
