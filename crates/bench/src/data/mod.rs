//! Training-data generation (`deft gen-data`) and the shard format of `docs/dataset-format.md`.
//!
//! ## Determinism
//!
//! Sample slots are numbered per task; slot `i` of task `τ` has the seed
//! `derive_seed(global_seed, τ, i)` and its outcome (a sample or a rejection) is a function of
//! `(config, τ, seed)` alone ([`generate_sample`]). Slots are evaluated in parallel in chunks, and their
//! outcomes consumed in slot order: the k-th kept sample of a task is the k-th accepted slot, whatever
//! the thread count or chunking. With `--task both` the output alternates unconstrained and
//! constrained samples (⌈N/2⌉ and ⌊N/2⌋). Statistics count only the slots up to the last one consumed,
//! so they are deterministic too; the shards and `manifest.json` are byte-identical for the same
//! options and seed. (What does depend on the machine — threads, wall time, rates — goes to `run.json`.)
//!
//! ## Memory
//!
//! Shards are written as soon as they are full: resident memory holds one shard being filled plus
//! one chunk of slot outcomes per task, independent of `--count`.

pub mod generate;
pub mod shard;
pub mod tighten;

pub use generate::{
    FilterConfig, Rejection, Sample, SampleConfig, SceneRef, draft_sample, generate_sample,
};
pub use shard::{Shard, ShardError, ShardSample, read_shard, read_shard_embodiments, write_shard};
pub use tighten::{TighteningConfig, tighten_to_trajectory};

use crate::sampling::derive_seed;
use deft_core::names::NameError;
use deft_core::problem::Task;
use deft_core::robot::{DOF, Robot};
use rayon::prelude::*;
use serde::Serialize;
use std::collections::{BTreeMap, VecDeque};
use std::path::{Path, PathBuf};

/// Dataset schema of `manifest.json`.
pub const DATASET_SCHEMA: &str = "deft-dataset/1";

/// Which tasks to generate.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum TaskSelection {
    Unconstrained,
    Constrained,
    /// Half and half, alternating in the output.
    Both,
}

impl std::str::FromStr for TaskSelection {
    type Err = NameError;
    fn from_str(s: &str) -> Result<Self, NameError> {
        match s {
            "unconstrained" => Ok(TaskSelection::Unconstrained),
            "constrained" => Ok(TaskSelection::Constrained),
            "both" => Ok(TaskSelection::Both),
            other => Err(NameError::unknown(
                "task",
                other,
                "unconstrained, constrained or both",
            )),
        }
    }
}

/// Options of a generation run.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct GenConfig {
    /// Trajectories to write.
    pub count: usize,
    pub task: TaskSelection,
    pub seed: u64,
    /// Samples per shard (the last may be short).
    pub shard_size: usize,
    /// Most slots per task evaluated in one parallel chunk.
    pub chunk: usize,
    /// Most slots tried per task before giving up (acceptance too low).
    pub max_attempts: usize,
    pub sample: SampleConfig,
}

impl Default for GenConfig {
    fn default() -> Self {
        GenConfig {
            count: 1000,
            task: TaskSelection::Both,
            seed: 0,
            shard_size: 4096,
            chunk: 256,
            max_attempts: 10_000_000,
            sample: SampleConfig::default(),
        }
    }
}

/// Why a run failed.
#[derive(Debug, thiserror::Error)]
pub enum DataError {
    #[error(transparent)]
    Shard(#[from] ShardError),
    #[error("{path}: {source}")]
    Io {
        path: String,
        source: std::io::Error,
    },
    #[error("option {name} = {value}: {reason}")]
    BadOption {
        name: &'static str,
        value: String,
        reason: &'static str,
    },
    #[error(
        "{task}: only {accepted} samples accepted in {attempts} attempts (max_attempts): acceptance too low"
    )]
    TooManyAttempts {
        task: &'static str,
        accepted: usize,
        attempts: usize,
    },
}

/// Per-task statistics (over the consumed slots).
#[derive(Debug, Clone, Default, PartialEq, Serialize)]
pub struct TaskStats {
    pub attempts: usize,
    pub accepted: usize,
    pub acceptance_rate: f64,
    /// Rejections by reason.
    pub rejections: BTreeMap<String, usize>,
    /// Kept samples drawn as hard problems (unconstrained).
    pub hard: usize,
    /// Kept samples whose straight joint-space segment is invalid.
    pub straight_segment_invalid: usize,
    pub failure_type_histogram: BTreeMap<String, usize>,
    /// Number of failed joints (k = 1..7) of kept samples.
    pub k_histogram: BTreeMap<String, usize>,
    /// Kept samples with at least one locked joint / one-sided velocity range in their ξ.
    pub with_locked_joint: usize,
    pub with_one_sided_velocity: usize,
    /// Kept samples planned under the drawn failure (the rest: nominal limits with its locks).
    pub planned_under_drawn: usize,
}

impl TaskStats {
    fn count(&mut self, outcome: &Outcome) {
        self.attempts += 1;
        match outcome {
            Outcome::Rejected(key) => *self.rejections.entry(key.clone()).or_default() += 1,
            Outcome::Accepted(s) => {
                self.accepted += 1;
                self.hard += s.hard as usize;
                self.straight_segment_invalid += s.straight_invalid as usize;
                *self
                    .failure_type_histogram
                    .entry(s.condition.kind.name().into())
                    .or_default() += 1;
                *self
                    .k_histogram
                    .entry(s.condition.k().to_string())
                    .or_default() += 1;
                self.with_locked_joint += (0..DOF).any(|j| s.embodiment.is_locked(j)) as usize;
                self.with_one_sided_velocity += (0..DOF)
                    .any(|j| s.embodiment.qd_min[j] >= 0.0 || s.embodiment.qd_max[j] <= 0.0)
                    as usize;
                self.planned_under_drawn += (s.planned == s.condition.embodiment) as usize;
            }
        }
        self.acceptance_rate = self.accepted as f64 / self.attempts as f64;
    }
}

/// Statistics of a run.
#[derive(Debug, Clone, Default, PartialEq, Serialize)]
pub struct Stats {
    pub attempts: usize,
    pub accepted: usize,
    pub acceptance_rate: f64,
    pub by_task: BTreeMap<String, TaskStats>,
    pub failure_type_histogram: BTreeMap<String, usize>,
    pub k_histogram: BTreeMap<String, usize>,
}

impl Stats {
    fn update_totals(&mut self) {
        self.attempts = self.by_task.values().map(|t| t.attempts).sum();
        self.accepted = self.by_task.values().map(|t| t.accepted).sum();
        self.acceptance_rate = if self.attempts > 0 {
            self.accepted as f64 / self.attempts as f64
        } else {
            0.0
        };
        self.failure_type_histogram.clear();
        self.k_histogram.clear();
        for t in self.by_task.values() {
            for (k, v) in &t.failure_type_histogram {
                *self.failure_type_histogram.entry(k.clone()).or_default() += v;
            }
            for (k, v) in &t.k_histogram {
                *self.k_histogram.entry(k.clone()).or_default() += v;
            }
        }
    }
}

/// A shard entry of the manifest.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ShardEntry {
    pub file: String,
    pub count: usize,
}

/// `manifest.json`.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Manifest {
    pub schema: &'static str,
    pub count: usize,
    pub horizon: usize,
    pub dt: f64,
    pub joint_names: Vec<String>,
    pub task_order: Vec<&'static str>,
    pub shards: Vec<ShardEntry>,
    pub params: GenConfig,
    pub stats: Stats,
}

/// Progress reported after each chunk.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Progress {
    pub written: usize,
    pub total: usize,
    pub attempts: usize,
}

enum Outcome {
    Accepted(Box<Sample>),
    Rejected(String),
}

/// The slots of one task, evaluated ahead in chunks and consumed in order.
struct Stream {
    task: Task,
    next_slot: u64,
    pending: VecDeque<Outcome>,
    stats: TaskStats,
}

impl Stream {
    /// The next accepted sample, evaluating further chunks as needed; rejections before it are counted.
    fn next_sample(
        &mut self,
        robot: &Robot,
        config: &GenConfig,
        still_needed: usize,
    ) -> Result<Box<Sample>, DataError> {
        loop {
            while let Some(o) = self.pending.pop_front() {
                self.stats.count(&o);
                if let Outcome::Accepted(s) = o {
                    return Ok(s);
                }
            }
            if self.stats.attempts >= config.max_attempts {
                return Err(DataError::TooManyAttempts {
                    task: self.task.name(),
                    accepted: self.stats.accepted,
                    attempts: self.stats.attempts,
                });
            }
            // Chunk size from what is still needed and the acceptance so far (both deterministic);
            // the output does not depend on it, only the amount of work done ahead does.
            let rate = if self.stats.attempts >= 32 {
                (self.stats.accepted as f64 / self.stats.attempts as f64).max(0.02)
            } else {
                0.5
            };
            let want = ((still_needed as f64 / rate) * 1.1).ceil() as usize;
            let n = want.clamp(16, config.chunk.max(16)) as u64;
            let slots: Vec<u64> = (self.next_slot..self.next_slot + n).collect();
            self.next_slot += n;
            let task = self.task;
            let outcomes: Vec<Outcome> = slots
                .into_par_iter()
                .map(|slot| {
                    let seed = derive_seed(config.seed, task.index() as u64, slot);
                    match generate_sample(robot, &config.sample, task, seed) {
                        Ok(s) => Outcome::Accepted(Box::new(s)),
                        Err(e) => Outcome::Rejected(e.key()),
                    }
                })
                .collect();
            self.pending.extend(outcomes);
        }
    }
}

fn check_config(c: &GenConfig) -> Result<(), DataError> {
    let bad = |name, value: String, reason| {
        Err(DataError::BadOption {
            name,
            value,
            reason,
        })
    };
    if c.count == 0 {
        return bad("count", "0".into(), "must be at least 1");
    }
    if c.shard_size == 0 {
        return bad("shard_size", "0".into(), "must be at least 1");
    }
    if !(0.0..=1.0).contains(&c.sample.hard_share) {
        return bad(
            "hard_share",
            c.sample.hard_share.to_string(),
            "is a share: use [0, 1]",
        );
    }
    if c.sample.horizon < 2 {
        return bad(
            "horizon",
            c.sample.horizon.to_string(),
            "must be at least 2",
        );
    }
    if !(c.sample.duration.is_finite() && c.sample.duration > 0.0) {
        return bad(
            "duration",
            c.sample.duration.to_string(),
            "must be a positive number of seconds",
        );
    }
    Ok(())
}

/// The file name of shard `i`.
pub fn shard_name(i: usize) -> String {
    format!("shard-{i:05}.safetensors")
}

/// Generate `config.count` trajectories into `out` (created if missing): shards and `manifest.json`.
/// Runs on the current rayon pool (`ThreadPool::install` chooses the thread count).
pub fn generate(
    robot: &Robot,
    config: &GenConfig,
    out: &Path,
    progress: &(dyn Fn(Progress) + Sync),
) -> Result<Manifest, DataError> {
    check_config(config)?;
    std::fs::create_dir_all(out).map_err(|source| DataError::Io {
        path: out.display().to_string(),
        source,
    })?;
    let tasks: Vec<Task> = match config.task {
        TaskSelection::Unconstrained => vec![Task::Unconstrained],
        TaskSelection::Constrained => vec![Task::Constrained],
        TaskSelection::Both => vec![Task::Unconstrained, Task::Constrained],
    };
    // Output order: alternate between the tasks while both still need samples.
    let quota: Vec<usize> = match tasks.len() {
        1 => vec![config.count],
        _ => vec![config.count.div_ceil(2), config.count / 2],
    };
    let mut streams: Vec<Stream> = tasks
        .iter()
        .map(|&task| Stream {
            task,
            next_slot: 0,
            pending: VecDeque::new(),
            stats: TaskStats::default(),
        })
        .collect();
    let horizon = config.sample.horizon;
    let dt = config.sample.duration / (horizon - 1) as f64;
    let mut written_per_task = vec![0usize; tasks.len()];
    let mut shards = Vec::new();
    let mut buffer: Vec<ShardSample> = Vec::with_capacity(config.shard_size.min(config.count));
    let mut written = 0;
    let mut turn = 0;
    while written < config.count {
        // Whose turn: round robin over the tasks that still need samples.
        let mut s = turn % tasks.len();
        while written_per_task[s] >= quota[s] {
            s = (s + 1) % tasks.len();
        }
        turn = s + 1;
        let needed = quota[s] - written_per_task[s];
        let sample = streams[s].next_sample(robot, config, needed)?;
        let t = &sample.trajectory;
        let velocities = t
            .velocities
            .clone()
            .unwrap_or_else(|| t.central_velocities());
        buffer.push(ShardSample {
            positions: t.positions.clone(),
            velocities,
            embodiment: sample.embodiment.to_xi(),
            task: sample.task.index() as u8,
            seed: sample.seed,
            scene: sample.scene.map(|s| (s.family.index() as u8, s.seed)),
        });
        written_per_task[s] += 1;
        written += 1;
        if buffer.len() == config.shard_size || written == config.count {
            let file = shard_name(shards.len());
            write_shard(&out.join(&file), &buffer, horizon, dt, &robot.joint_names)?;
            shards.push(ShardEntry {
                file,
                count: buffer.len(),
            });
            buffer.clear();
        }
        progress(Progress {
            written,
            total: config.count,
            attempts: streams.iter().map(|s| s.stats.attempts).sum(),
        });
    }
    let mut stats = Stats::default();
    for st in &streams {
        stats
            .by_task
            .insert(st.task.name().into(), st.stats.clone());
    }
    stats.update_totals();
    let manifest = Manifest {
        schema: DATASET_SCHEMA,
        count: written,
        horizon,
        dt,
        joint_names: robot.joint_names.clone(),
        task_order: Task::ALL.iter().map(|t| t.name()).collect(),
        shards,
        params: *config,
        stats,
    };
    let path: PathBuf = out.join("manifest.json");
    let text = serde_json::to_string_pretty(&manifest).map_err(|e| DataError::Io {
        path: path.display().to_string(),
        source: std::io::Error::other(e),
    })?;
    std::fs::write(&path, text + "\n").map_err(|source| DataError::Io {
        path: path.display().to_string(),
        source,
    })?;
    Ok(manifest)
}
