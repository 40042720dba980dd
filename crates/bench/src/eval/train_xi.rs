//! The training ξ shipped beside a model card (`models/deft-panda.train-xi.safetensors`): what ID/OOD
//! (EVALUATION.md §5) needs of the training set, so that `deft eval` classifies conditions exactly as
//! against the dataset's shards without the dataset itself.
//!
//! Format `deft-train-xi/1`: a safetensors file with one tensor `embodiment`, F32 `[N, 28]`, the raw ξ
//! (`q_min[7], q_max[7], qd_min[7], qd_max[7]`, rad and rad/s, not normalized) exactly as the shards
//! store them, in dataset order (the shards as `manifest.json` lists them, the samples in shard order).
//! The classifier built from it is bit-identical to the one built from the shards. The metadata
//! (`schema`, `count`, `layout`) and the tensor entry are written with sorted keys, compact JSON and
//! the header padded with spaces to a multiple of 8, so the same ξ give the same bytes (the card records
//! their sha256); `models/train/deft_train/card.py` writes the same bytes.
//!
//! The card names the file in `provenance.dataset.train_xi` (`file` relative to the card, `sha256`,
//! `count`); [`TrainXiRef::from_card`] reads that entry and [`TrainXiRef::load`] checks the hash and
//! the count before the ξ are used.

use deft_core::embodiment::XI_LEN;
pub use deft_diffusion::card::sha256_hex;
use serde_json::{Value, json};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

/// The schema named in the file's metadata.
pub const TRAIN_XI_SCHEMA: &str = "deft-train-xi/1";
/// The one tensor of the file.
pub const TRAIN_XI_TENSOR: &str = "embodiment";
/// The metadata's description of a row.
pub const TRAIN_XI_LAYOUT: &str =
    "q_min[7] q_max[7] qd_min[7] qd_max[7]; rad, rad/s; raw, not normalized; dataset order";

/// Why a training-ξ file could not be written, read or trusted.
#[derive(Debug, thiserror::Error)]
pub enum TrainXiError {
    #[error("{path}: {source}")]
    Io {
        path: String,
        source: std::io::Error,
    },
    #[error("{path}: not a deft-train-xi/1 file: {reason}")]
    Format { path: String, reason: String },
    #[error("ξ row {row}, value {col} = {value} is not exactly an f32 (the shards store f32)")]
    NotF32 { row: usize, col: usize, value: f64 },
    #[error("{path}: sha256 {found}, the model card records {expected}")]
    Hash {
        path: String,
        expected: String,
        found: String,
    },
    #[error("{path}: {found} training ξ, the model card records {expected}")]
    Count {
        path: String,
        expected: usize,
        found: usize,
    },
    #[error("model card {path}: {reason}")]
    Card { path: String, reason: String },
}

fn io_err(path: &Path) -> impl FnOnce(std::io::Error) -> TrainXiError + '_ {
    move |source| TrainXiError::Io {
        path: path.display().to_string(),
        source,
    }
}

/// What a written file is, for the card's `provenance.dataset.train_xi`.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct TrainXiDigest {
    pub sha256: String,
    pub bytes: usize,
    pub count: usize,
}

/// The file's bytes for raw ξ rows (each value must be an f32, as the shards hold them).
pub fn encode(xi: &[[f64; XI_LEN]]) -> Result<Vec<u8>, TrainXiError> {
    let n = xi.len();
    let mut data = Vec::with_capacity(n * XI_LEN * 4);
    for (row, x) in xi.iter().enumerate() {
        for (col, &value) in x.iter().enumerate() {
            let f = value as f32;
            if f as f64 != value && !(value.is_nan() && f.is_nan()) {
                return Err(TrainXiError::NotF32 { row, col, value });
            }
            data.extend_from_slice(&f.to_le_bytes());
        }
    }
    let metadata: BTreeMap<&str, String> = BTreeMap::from([
        ("count", n.to_string()),
        ("layout", TRAIN_XI_LAYOUT.to_string()),
        ("schema", TRAIN_XI_SCHEMA.to_string()),
    ]);
    let header: BTreeMap<&str, Value> = BTreeMap::from([
        ("__metadata__", json!(metadata)),
        (
            TRAIN_XI_TENSOR,
            json!({"data_offsets": [0, data.len()], "dtype": "F32", "shape": [n, XI_LEN]}),
        ),
    ]);
    // serde_json writes compact JSON; the maps are ordered by key (the `json!` object is a
    // BTreeMap without serde_json's preserve_order feature, and its keys are written sorted above).
    let mut header = serde_json::to_vec(&header).map_err(|e| TrainXiError::Format {
        path: "<memory>".into(),
        reason: e.to_string(),
    })?;
    header.resize(header.len().next_multiple_of(8), b' ');
    let mut out = Vec::with_capacity(8 + header.len() + data.len());
    out.extend_from_slice(&(header.len() as u64).to_le_bytes());
    out.extend_from_slice(&header);
    out.extend_from_slice(&data);
    Ok(out)
}

/// Write raw ξ rows to `path` (through a temporary file beside it).
pub fn write(path: &Path, xi: &[[f64; XI_LEN]]) -> Result<TrainXiDigest, TrainXiError> {
    let bytes = encode(xi)?;
    let tmp = path.with_extension("safetensors.partial");
    std::fs::write(&tmp, &bytes).map_err(io_err(&tmp))?;
    std::fs::rename(&tmp, path).map_err(io_err(path))?;
    Ok(TrainXiDigest {
        sha256: sha256_hex(&bytes),
        bytes: bytes.len(),
        count: xi.len(),
    })
}

/// The raw ξ rows of a file's bytes (`path` names it in errors).
pub fn decode(bytes: &[u8], path: &Path) -> Result<Vec<[f64; XI_LEN]>, TrainXiError> {
    use safetensors::{Dtype, SafeTensors};
    let fmt = |reason: String| TrainXiError::Format {
        path: path.display().to_string(),
        reason,
    };
    let (_, meta) = SafeTensors::read_metadata(bytes).map_err(|e| fmt(e.to_string()))?;
    let md = meta.metadata().clone().unwrap_or_default();
    if md.get("schema").map(String::as_str) != Some(TRAIN_XI_SCHEMA) {
        return Err(fmt(format!(
            "schema {:?}, expected {TRAIN_XI_SCHEMA}",
            md.get("schema")
        )));
    }
    let st = SafeTensors::deserialize(bytes).map_err(|e| fmt(e.to_string()))?;
    let t = st
        .tensor(TRAIN_XI_TENSOR)
        .map_err(|e| fmt(format!("{TRAIN_XI_TENSOR}: {e}")))?;
    if t.dtype() != Dtype::F32 {
        return Err(fmt(format!(
            "{TRAIN_XI_TENSOR}: dtype {:?}, expected F32",
            t.dtype()
        )));
    }
    let n = match t.shape() {
        [n, w] if *w == XI_LEN => *n,
        s => {
            return Err(fmt(format!(
                "{TRAIN_XI_TENSOR}: shape {s:?}, expected [N, {XI_LEN}]"
            )));
        }
    };
    if let Some(c) = md
        .get("count")
        .filter(|c| c.parse::<usize>().ok() != Some(n))
    {
        return Err(fmt(format!(
            "metadata count {c}, the tensor holds {n} rows"
        )));
    }
    let values: Vec<f64> = t
        .data()
        .chunks_exact(4)
        .map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]]) as f64)
        .collect();
    Ok(values
        .chunks_exact(XI_LEN)
        .map(|r| std::array::from_fn(|i| r[i]))
        .collect())
}

/// Read a file without a card to check it against.
pub fn read(path: &Path) -> Result<Vec<[f64; XI_LEN]>, TrainXiError> {
    let bytes = std::fs::read(path).map_err(io_err(path))?;
    decode(&bytes, path)
}

/// A model card's reference to its training ξ (`provenance.dataset.train_xi`).
#[derive(Debug, Clone, PartialEq)]
pub struct TrainXiRef {
    /// The file, resolved against the card's folder.
    pub path: PathBuf,
    pub sha256: String,
    pub count: usize,
}

impl TrainXiRef {
    /// The card's entry, `None` when the card has none. `card_path` is where the card was read from:
    /// the file name is relative to its folder.
    pub fn from_card(card: &Value, card_path: &Path) -> Result<Option<Self>, TrainXiError> {
        let entry = &card["provenance"]["dataset"]["train_xi"];
        if entry.is_null() {
            return Ok(None);
        }
        let bad = |reason: &str| TrainXiError::Card {
            path: card_path.display().to_string(),
            reason: format!("provenance.dataset.train_xi.{reason}"),
        };
        let file = entry["file"]
            .as_str()
            .filter(|f| !f.is_empty())
            .ok_or_else(|| bad("file: missing or not a string"))?;
        if Path::new(file).is_absolute() {
            return Err(bad(&format!(
                "file: {file} is absolute, expected a name relative to the card"
            )));
        }
        let sha256 = entry["sha256"]
            .as_str()
            .filter(|h| h.len() == 64 && h.bytes().all(|b| b.is_ascii_hexdigit()))
            .ok_or_else(|| bad("sha256: missing or not 64 hex digits"))?
            .to_ascii_lowercase();
        let count = entry["count"]
            .as_u64()
            .ok_or_else(|| bad("count: missing or not a count"))? as usize;
        let dir = card_path.parent().unwrap_or(Path::new(""));
        Ok(Some(TrainXiRef {
            path: dir.join(file),
            sha256,
            count,
        }))
    }

    /// Read the card at `card_path` and its entry.
    pub fn from_card_file(card_path: &Path) -> Result<Option<Self>, TrainXiError> {
        let text = std::fs::read_to_string(card_path).map_err(io_err(card_path))?;
        let card: Value = serde_json::from_str(&text).map_err(|e| TrainXiError::Card {
            path: card_path.display().to_string(),
            reason: e.to_string(),
        })?;
        Self::from_card(&card, card_path)
    }

    /// The raw ξ, after checking the file's sha256 and count against the card.
    pub fn load(&self) -> Result<Vec<[f64; XI_LEN]>, TrainXiError> {
        let bytes = std::fs::read(&self.path).map_err(io_err(&self.path))?;
        let found = sha256_hex(&bytes);
        if found != self.sha256 {
            return Err(TrainXiError::Hash {
                path: self.path.display().to_string(),
                expected: self.sha256.clone(),
                found,
            });
        }
        let xi = decode(&bytes, &self.path)?;
        if xi.len() != self.count {
            return Err(TrainXiError::Count {
                path: self.path.display().to_string(),
                expected: self.count,
                found: xi.len(),
            });
        }
        Ok(xi)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn rows(n: usize) -> Vec<[f64; XI_LEN]> {
        (0..n)
            .map(|i| std::array::from_fn(|k| ((i * XI_LEN + k) as f32 * 0.37 - 3.0) as f64))
            .collect()
    }

    #[test]
    fn round_trips_exactly_and_deterministically() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("x.train-xi.safetensors");
        let xi = rows(37);
        let d = write(&p, &xi).unwrap();
        assert_eq!(read(&p).unwrap(), xi);
        let bytes = std::fs::read(&p).unwrap();
        assert_eq!((d.bytes, d.count), (bytes.len(), 37));
        assert_eq!(d.sha256, sha256_hex(&bytes));
        assert_eq!(encode(&xi).unwrap(), bytes, "same ξ, same bytes");
        // Header length is a multiple of 8 and the data follows it.
        let h = u64::from_le_bytes(bytes[..8].try_into().unwrap()) as usize;
        assert_eq!(h % 8, 0);
        assert_eq!(bytes.len(), 8 + h + 37 * XI_LEN * 4);
    }

    #[test]
    fn sha256_of_a_known_string() {
        assert_eq!(
            sha256_hex(b"abc"),
            "ba7816bf8f01cfea414140de5dae2223b00361a396177a9cb410ff61f20015ad"
        );
    }

    #[test]
    fn refuses_values_that_are_not_f32() {
        let mut xi = rows(2);
        xi[1][3] = 0.1;
        assert!(matches!(
            encode(&xi),
            Err(TrainXiError::NotF32 { row: 1, col: 3, .. })
        ));
    }

    #[test]
    fn the_card_reference_is_checked() {
        let dir = tempfile::tempdir().unwrap();
        let xi = rows(5);
        let d = write(&dir.path().join("t.safetensors"), &xi).unwrap();
        let card_path = dir.path().join("card.json");
        let card = |file: &str, sha: &str, count: usize| json!({"provenance": {"dataset": {"train_xi": {"file": file, "sha256": sha, "count": count}}}});
        let r = TrainXiRef::from_card(&card("t.safetensors", &d.sha256, 5), &card_path)
            .unwrap()
            .unwrap();
        assert_eq!(r.path, dir.path().join("t.safetensors"));
        assert_eq!(r.load().unwrap(), xi);
        // No entry: None.
        assert_eq!(
            TrainXiRef::from_card(&json!({"provenance": {}}), &card_path).unwrap(),
            None
        );
        // A wrong hash, a wrong count, an absolute path, a malformed hash.
        let wrong = "0".repeat(64);
        let e = TrainXiRef::from_card(&card("t.safetensors", &wrong, 5), &card_path)
            .unwrap()
            .unwrap()
            .load()
            .unwrap_err();
        assert!(matches!(e, TrainXiError::Hash { .. }), "{e}");
        let e = TrainXiRef::from_card(&card("t.safetensors", &d.sha256, 6), &card_path)
            .unwrap()
            .unwrap()
            .load()
            .unwrap_err();
        assert!(
            matches!(
                e,
                TrainXiError::Count {
                    expected: 6,
                    found: 5,
                    ..
                }
            ),
            "{e}"
        );
        let e = TrainXiRef::from_card(&card("/abs/t.safetensors", &d.sha256, 5), &card_path)
            .unwrap_err();
        assert!(e.to_string().contains("absolute"), "{e}");
        let e = TrainXiRef::from_card(&card("t.safetensors", "abc", 5), &card_path).unwrap_err();
        assert!(e.to_string().contains("sha256"), "{e}");
    }

    #[test]
    fn refuses_another_schema() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("shard.safetensors");
        let names: Vec<String> = (1..=7).map(|j| format!("panda_joint{j}")).collect();
        let s = crate::data::ShardSample {
            positions: vec![[0.0; 7]; 2],
            velocities: vec![[0.0; 7]; 2],
            embodiment: rows(1)[0],
            task: 0,
            seed: 0,
            scene: None,
        };
        crate::data::write_shard(&p, &[s], 2, 0.1, &names).unwrap();
        let e = read(&p).unwrap_err();
        assert!(e.to_string().contains("deft-train-xi/1"), "{e}");
    }
}
