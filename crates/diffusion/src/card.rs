//! The model card (`models/deft-panda.json`): what the Rust side needs to drive the exported denoiser.
//! Written by `models/train/deft_train/card.py`; the loader refuses a card that disagrees with the
//! robot model (robot name, joint names, normalization limits), with the contract (`dt`, the
//! embodiment size, the tensor shapes it describes), with its ONNX file (`onnx.sha256`) or with the
//! ONNX graph's inputs and outputs.

use crate::schedule::{Schedule, Scheduler, inference_timesteps};
use deft_core::problem::Task;
use deft_core::robot::{DOF, Robot};
use serde::Deserialize;
use std::path::{Path, PathBuf};

/// The schema this loader reads.
pub const CARD_SCHEMA: &str = "deft-model-card/1";

/// Why a card is refused. Each variant names the field.
#[derive(Debug, thiserror::Error)]
pub enum CardError {
    #[error("cannot read model card {path}: {reason}")]
    Read { path: String, reason: String },
    #[error("model card field `{field}`: {reason}")]
    Field { field: String, reason: String },
    /// The ONNX file the card names (`onnx.file`) cannot be read (said as such, not as a card that
    /// cannot be read).
    #[error("the model's ONNX file {path} (the card's `onnx.file`) {reason}")]
    OnnxFile { path: String, reason: String },
    #[error("model card field `onnx.sha256`: the card says {card}, but {path} has sha256 {file}")]
    OnnxHash {
        path: String,
        card: String,
        file: String,
    },
    #[error(
        "model card field `dt`: is {card}, but horizon_s / (horizon - 1) = {horizon_s} / {} = {expected}",
        horizon - 1
    )]
    Dt {
        card: f64,
        expected: f64,
        horizon_s: f64,
        horizon: usize,
    },
    #[error("model card field `robot`: is {card:?}, but the URDF's robot is {urdf:?}")]
    Robot { card: String, urdf: String },
    #[error(
        "model card field `embodiment_layout.count`: is {card}, but the embodiment has {expected} values (4 per joint)"
    )]
    EmbodimentSize { card: i64, expected: usize },
    #[error(
        "model card field `{tensor}`: shape {card}, expected {expected:?} (-1 = the batch axis)"
    )]
    TensorShape {
        tensor: String,
        card: String,
        expected: Vec<i64>,
    },
}

/// One tensor of the contract: name, element type, shape (-1: the batch axis).
type TensorContract = (&'static str, &'static str, Vec<i64>);

/// The sha256 of a file, lower-case hex.
pub fn file_sha256(path: &Path) -> Result<String, CardError> {
    let bytes = std::fs::read(path).map_err(|e| CardError::Read {
        path: path.display().to_string(),
        reason: e.to_string(),
    })?;
    Ok(sha256_hex(&bytes))
}

/// Lower-case hex sha256 of `bytes` (the model file's, the training-ξ file's).
pub fn sha256_hex(bytes: &[u8]) -> String {
    ring::digest::digest(&ring::digest::SHA256, bytes)
        .as_ref()
        .iter()
        .map(|b| format!("{b:02x}"))
        .collect()
}

fn field(field: &str, reason: impl Into<String>) -> CardError {
    CardError::Field {
        field: field.to_string(),
        reason: reason.into(),
    }
}

#[derive(Debug, Clone, Deserialize)]
pub struct TensorSpec {
    pub name: String,
    pub dtype: String,
    /// Dimensions: a number, or a string naming a dynamic axis ("batch").
    pub shape: Vec<serde_json::Value>,
}

#[derive(Debug, Clone, Deserialize)]
pub struct OnnxSpec {
    pub file: String,
    #[serde(default)]
    pub sha256: Option<String>,
    pub opset: i64,
    pub inputs: Vec<TensorSpec>,
    pub outputs: Vec<TensorSpec>,
}

#[derive(Debug, Clone, Deserialize)]
pub struct NormalizationSpec {
    pub q_lo: Vec<f64>,
    pub q_hi: Vec<f64>,
    pub qd_max: Vec<f64>,
}

#[derive(Debug, Clone, Deserialize)]
pub struct ScheduleSpec {
    pub name: String,
    pub num_train_timesteps: usize,
    pub alphas_cumprod: Vec<f64>,
}

#[derive(Debug, Clone, Deserialize)]
pub struct InferenceSpec {
    pub default_steps: usize,
    pub default_scheduler: String,
    pub timesteps: Vec<i64>,
    #[serde(default = "one")]
    pub final_alpha_cumprod: f64,
    #[serde(default = "variance_min")]
    pub ddpm_variance_min: f64,
    #[serde(default)]
    pub ddim_eta: f64,
}

fn one() -> f64 {
    1.0
}
fn variance_min() -> f64 {
    1e-20
}

#[derive(Debug, Clone, Deserialize)]
pub struct ChannelsSpec {
    pub layout: String,
    pub count: usize,
}

#[derive(Debug, Clone, Default, Deserialize)]
pub struct ConditioningSpec {
    #[serde(default)]
    pub no_conditioning: bool,
}

/// The parts of the card the engine uses (other fields are kept in `raw` and served by GetModelInfo).
#[derive(Debug, Clone, Deserialize)]
pub struct ModelCard {
    pub schema_version: String,
    pub name: String,
    pub onnx: OnnxSpec,
    pub robot: String,
    pub joint_names: Vec<String>,
    pub n_joints: usize,
    pub horizon: usize,
    pub dt: f64,
    pub horizon_s: f64,
    pub channels: ChannelsSpec,
    pub task_order: Vec<String>,
    pub normalization: NormalizationSpec,
    pub schedule: ScheduleSpec,
    pub prediction_type: String,
    pub inference: InferenceSpec,
    #[serde(default)]
    pub conditioning: ConditioningSpec,
    /// The card as written, for `GetModelInfo`.
    #[serde(skip)]
    pub raw: serde_json::Value,
    /// Where the card was read from (the ONNX file is resolved relative to it).
    #[serde(skip)]
    pub dir: PathBuf,
    /// The sha256 of the ONNX file as read (hex).
    #[serde(skip)]
    pub onnx_file_sha256: String,
}

impl ModelCard {
    /// Read and check a card against the robot (not yet against the ONNX graph: see
    /// [`ModelCard::check_io`]).
    pub fn load(path: &Path, robot: &Robot) -> Result<Self, CardError> {
        let text = std::fs::read_to_string(path).map_err(|e| CardError::Read {
            path: path.display().to_string(),
            reason: e.to_string(),
        })?;
        let raw: serde_json::Value = serde_json::from_str(&text).map_err(|e| CardError::Read {
            path: path.display().to_string(),
            reason: e.to_string(),
        })?;
        let mut card: ModelCard =
            serde_json::from_value(raw.clone()).map_err(|e| CardError::Read {
                path: path.display().to_string(),
                reason: e.to_string(),
            })?;
        card.raw = raw;
        card.dir = path.parent().map(Path::to_path_buf).unwrap_or_default();
        card.check(robot)?;
        card.onnx_file_sha256 = card.check_onnx_hash()?;
        Ok(card)
    }

    /// The ONNX file's sha256, refused unless it is the card's `onnx.sha256` (a different model
    /// under the card's file name must not be served).
    fn check_onnx_hash(&self) -> Result<String, CardError> {
        let path = self.onnx_path();
        let bytes = std::fs::read(&path).map_err(|e| CardError::OnnxFile {
            path: path.display().to_string(),
            reason: match e.kind() {
                std::io::ErrorKind::NotFound => "does not exist".into(),
                _ => format!("cannot be read: {e}"),
            },
        })?;
        let file = sha256_hex(&bytes);
        let Some(card) = &self.onnx.sha256 else {
            return Err(field(
                "onnx.sha256",
                format!("is not set; {} has sha256 {file}", path.display()),
            ));
        };
        if !card.eq_ignore_ascii_case(&file) {
            return Err(CardError::OnnxHash {
                path: path.display().to_string(),
                card: card.clone(),
                file,
            });
        }
        Ok(file)
    }

    /// The contract's graph (DESIGN.md §4): inputs and the output as (name, element type, shape), -1
    /// the batch axis.
    fn contract(&self) -> ([TensorContract; 4], [TensorContract; 1]) {
        let (h, c) = (self.horizon as i64, self.channels() as i64);
        (
            [
                ("sample", "float32", vec![-1, h, c]),
                ("timestep", "int64", vec![-1]),
                ("embodiment", "float32", vec![-1, 4 * self.n_joints as i64]),
                ("task", "float32", vec![-1, self.n_tasks() as i64]),
            ],
            [("x0", "float32", vec![-1, h, c])],
        )
    }

    /// The card's own description of the graph, the embodiment size, `dt` and the robot name against
    /// the contract and the URDF.
    fn check_consistency(&self, robot: &Robot) -> Result<(), CardError> {
        if self.robot != robot.name {
            return Err(CardError::Robot {
                card: self.robot.clone(),
                urdf: robot.name.clone(),
            });
        }
        let expected = self.horizon_s / (self.horizon - 1) as f64;
        if !(self.horizon_s > 0.0 && (self.dt - expected).abs() <= 1e-9 * expected) {
            return Err(CardError::Dt {
                card: self.dt,
                expected,
                horizon_s: self.horizon_s,
                horizon: self.horizon,
            });
        }
        if let Some(count) = self.raw.pointer("/embodiment_layout/count") {
            let expected = 4 * self.n_joints;
            if count.as_i64() != Some(expected as i64) {
                return Err(CardError::EmbodimentSize {
                    card: count.as_i64().unwrap_or(-1),
                    expected,
                });
            }
        }
        let (inputs, outputs) = self.contract();
        for (kind, specs, want) in [
            ("inputs", &self.onnx.inputs, &inputs[..]),
            ("outputs", &self.onnx.outputs, &outputs[..]),
        ] {
            for spec in specs.iter() {
                let Some((_, _, shape)) = want.iter().find(|(n, _, _)| *n == spec.name) else {
                    continue; // an unknown name is refused with the graph (`check_io`)
                };
                let ok = spec.shape.len() == shape.len()
                    && spec.shape.iter().zip(shape).enumerate().all(|(i, (g, w))| {
                        if i == 0 {
                            g.is_string() || g.as_i64() == Some(-1)
                        } else {
                            g.as_i64() == Some(*w)
                        }
                    });
                if !ok {
                    return Err(CardError::TensorShape {
                        tensor: format!("onnx.{kind}.{}", spec.name),
                        card: serde_json::Value::from(spec.shape.clone()).to_string(),
                        expected: shape.clone(),
                    });
                }
            }
        }
        Ok(())
    }

    /// The noise schedule the card describes: its ᾱ table and the inference constants.
    pub fn noise_schedule(&self) -> Schedule {
        Schedule {
            alphas_cumprod: self.schedule.alphas_cumprod.clone(),
            final_alpha_cumprod: self.inference.final_alpha_cumprod,
            ddpm_variance_min: self.inference.ddpm_variance_min,
        }
    }

    /// Path of the ONNX file the card describes.
    pub fn onnx_path(&self) -> PathBuf {
        self.dir.join(&self.onnx.file)
    }

    /// Channels per waypoint (positions then velocities).
    pub fn channels(&self) -> usize {
        2 * self.n_joints
    }

    /// Number of task classes (one-hot width).
    pub fn n_tasks(&self) -> usize {
        self.task_order.len()
    }

    /// One-hot index of a task in this model.
    pub fn task_index(&self, task: Task) -> Option<usize> {
        self.task_order.iter().position(|t| t == task.name())
    }

    /// Every check of [`ModelCard::load`] but the ONNX file's hash, in order: the layout, the
    /// schedule, the card's own consistency.
    fn check(&self, robot: &Robot) -> Result<(), CardError> {
        self.check_layout(robot)?;
        self.check_schedule()?;
        self.check_consistency(robot)
    }

    /// The schema, the joints and normalization limits against the URDF, the channels, the task
    /// order, the horizon, `dt` and the prediction type.
    fn check_layout(&self, robot: &Robot) -> Result<(), CardError> {
        if self.schema_version != CARD_SCHEMA {
            return Err(field(
                "schema_version",
                format!("is {:?}, expected {CARD_SCHEMA:?}", self.schema_version),
            ));
        }
        if self.n_joints != DOF || self.joint_names.len() != DOF {
            return Err(field(
                "n_joints",
                format!(
                    "is {} ({} names), the robot has {DOF}",
                    self.n_joints,
                    self.joint_names.len()
                ),
            ));
        }
        if self.joint_names != robot.joint_names {
            return Err(field(
                "joint_names",
                format!(
                    "{:?} differ from the URDF's {:?}",
                    self.joint_names, robot.joint_names
                ),
            ));
        }
        let n = &self.normalization;
        for (name, card, urdf) in [
            ("normalization.q_lo", &n.q_lo, &robot.limits.q_min),
            ("normalization.q_hi", &n.q_hi, &robot.limits.q_max),
            ("normalization.qd_max", &n.qd_max, &robot.limits.qd_max),
        ] {
            if card.len() != DOF {
                return Err(field(
                    name,
                    format!("has {} entries, expected {DOF}", card.len()),
                ));
            }
            if let Some(j) = (0..DOF).find(|&j| (card[j] - urdf[j]).abs() > 1e-6) {
                return Err(field(
                    name,
                    format!("joint {j} is {}, the URDF says {}", card[j], urdf[j]),
                ));
            }
        }
        if self.channels.count != self.channels()
            || self.channels.layout != "positions_then_velocities"
        {
            return Err(field(
                "channels",
                format!(
                    "{} channels laid out {:?}; expected {} positions_then_velocities",
                    self.channels.count,
                    self.channels.layout,
                    self.channels()
                ),
            ));
        }
        for (i, t) in Task::ALL.iter().enumerate() {
            if self.task_order.get(i).map(String::as_str) != Some(t.name()) {
                return Err(field(
                    "task_order",
                    format!(
                        "{:?}; expected [\"unconstrained\", \"constrained\"]",
                        self.task_order
                    ),
                ));
            }
        }
        if self.horizon < 2 {
            return Err(field(
                "horizon",
                format!("{} waypoints; at least 2 needed", self.horizon),
            ));
        }
        if !(self.dt > 0.0 && self.dt.is_finite()) {
            return Err(field(
                "dt",
                format!("{} is not a positive time step", self.dt),
            ));
        }
        if self.prediction_type != "sample" {
            return Err(field(
                "prediction_type",
                format!(
                    "{:?}: only \"sample\" (x0) prediction is supported",
                    self.prediction_type
                ),
            ));
        }
        Ok(())
    }

    /// The ᾱ table, the default steps' timesteps by the spacing rule, the default scheduler's name.
    fn check_schedule(&self) -> Result<(), CardError> {
        let s = &self.schedule;
        if s.alphas_cumprod.len() != s.num_train_timesteps || s.num_train_timesteps == 0 {
            return Err(field(
                "schedule.alphas_cumprod",
                format!(
                    "{} entries for {} training steps",
                    s.alphas_cumprod.len(),
                    s.num_train_timesteps
                ),
            ));
        }
        if let Some(i) = s
            .alphas_cumprod
            .iter()
            .position(|a| !(*a > 0.0 && *a <= 1.0))
        {
            return Err(field(
                "schedule.alphas_cumprod",
                format!("entry {i} = {} is not in (0, 1]", s.alphas_cumprod[i]),
            ));
        }
        let want = inference_timesteps(s.num_train_timesteps, self.inference.default_steps)
            .map_err(|e| field("inference.default_steps", e.to_string()))?;
        if want != self.inference.timesteps {
            return Err(field(
                "inference.timesteps",
                format!(
                    "{:?}, but the spacing rule gives {:?}",
                    self.inference.timesteps, want
                ),
            ));
        }
        self.inference
            .default_scheduler
            .parse::<Scheduler>()
            .map_err(|e| field("inference.default_scheduler", e.to_string()))?;
        Ok(())
    }

    /// Check the ONNX graph's inputs and outputs against the card and the contract (DESIGN.md §4):
    /// names, element types, and every non-batch dimension.
    pub fn check_io(
        &self,
        inputs: &[(String, String, Vec<i64>)],
        outputs: &[(String, String, Vec<i64>)],
    ) -> Result<(), CardError> {
        let (expect_in, expect_out) = self.contract();
        fn compare(
            kind: &str,
            got: &[(String, String, Vec<i64>)],
            want: &[(&str, &str, Vec<i64>)],
        ) -> Result<(), CardError> {
            for (name, dtype, shape) in want {
                let Some((_, gd, gs)) = got.iter().find(|(n, _, _)| n == name) else {
                    let names: Vec<_> = got.iter().map(|g| g.0.as_str()).collect();
                    return Err(field(
                        &format!("onnx.{kind}"),
                        format!("the graph has no {kind} `{name}` (it has {names:?})"),
                    ));
                };
                if gd != dtype {
                    return Err(field(
                        &format!("onnx.{kind}.{name}"),
                        format!("element type {gd}, expected {dtype}"),
                    ));
                }
                let ok = gs.len() == shape.len()
                    && gs
                        .iter()
                        .zip(shape)
                        .enumerate()
                        .all(|(i, (g, w))| if i == 0 { *g == -1 || *g > 0 } else { g == w });
                if !ok {
                    return Err(field(
                        &format!("onnx.{kind}.{name}"),
                        format!("shape {gs:?}, expected {shape:?} (-1 = dynamic batch)"),
                    ));
                }
            }
            if got.len() != want.len() {
                return Err(field(
                    &format!("onnx.{kind}"),
                    format!(
                        "the graph has {} {kind}, the contract has {}",
                        got.len(),
                        want.len()
                    ),
                ));
            }
            Ok(())
        }
        compare("inputs", inputs, &expect_in)?;
        compare("outputs", outputs, &expect_out)?;
        // The card's own description of the graph must agree too.
        for spec in self.onnx.inputs.iter().chain(&self.onnx.outputs) {
            let known = expect_in
                .iter()
                .chain(&expect_out)
                .any(|(n, d, _)| *n == spec.name && *d == spec.dtype);
            if !known {
                return Err(field(
                    "onnx.inputs",
                    format!(
                        "card lists `{}` ({}) which the contract does not have",
                        spec.name, spec.dtype
                    ),
                ));
            }
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests;
