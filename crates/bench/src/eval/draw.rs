//! The evaluation's problems: failure conditions (EVALUATION.md §3) and start–goal pairs (§4), each
//! reproducible alone from one `u64`.
//!
//! ## Seeds
//!
//! Condition `i` of a run with seed `S` has the *condition seed* `derive_seed(S, STREAM, i)` with its
//! low [`PAIR_BITS`] bits cleared (`STREAM` is [`STREAM_CONDITION`] for drawn conditions; a preset's
//! stream is [`STREAM_PRESET`] and its index a hash of its name, so that a preset's pairs do not
//! depend on which other presets run beside it). Pair `p` of that condition has the *pair seed*
//! `condition_seed | p`. The pair seed is what a trial records: it regenerates the condition (from its
//! high bits: `sample_failure` with the recorded distribution, seeded `rng(seed & !PAIR_MASK)`), the
//! pair index and the task (low bits), and the pair (`rng(derive_seed(seed, STREAM_PAIR, 0))`), with
//! nothing else ([`regenerate`]).
//!
//! ## Tasks
//!
//! Every condition gets both tasks: even pairs are unconstrained, odd pairs constrained
//! ([`task_of_pair`]), so `--pairs M` is ⌈M/2⌉ unconstrained and ⌊M/2⌋ constrained pairs.
//!
//! ## Constrained feasibility
//!
//! A constrained pair is drawn by level-pose IK (`sampling::draw_constrained_pair`, 200 tries, from
//! configurations projected onto level poses when a joint is locked). When the condition's *first*
//! constrained pair (pair 1) is not found, the condition is counted infeasible for constrained motion
//! and none of its constrained pairs is drawn (the paper excluded about 5 %); a later constrained pair
//! that is not found is skipped alone. Both are listed in the run's meta file.

use crate::sampling::{
    self, FailureCondition, FailureDistribution, PairConfig, PairError, derive_seed, rng,
};
use deft_core::embodiment::Embodiment;
use deft_core::problem::Task;
use deft_core::robot::{Joints, NominalLimits, Robot};
use serde::Serialize;

/// Low bits of a pair seed that hold the pair index.
pub const PAIR_BITS: u32 = 16;
/// Mask of those bits.
pub const PAIR_MASK: u64 = (1 << PAIR_BITS) - 1;
/// Most pairs per condition.
pub const MAX_PAIRS: usize = 1 << PAIR_BITS;

/// `derive_seed` stream of drawn conditions.
pub const STREAM_CONDITION: u64 = 0xE7A1_0001;
/// `derive_seed` stream of preset conditions.
pub const STREAM_PRESET: u64 = 0xE7A1_0002;
/// `derive_seed` stream of a pair's draw.
pub const STREAM_PAIR: u64 = 0xE7A1_0003;
/// `derive_seed` stream of the RRT-Connect seed of a pair's baseline.
pub const STREAM_RRT: u64 = 0xE7A1_0004;

/// The condition seed of drawn condition `index`.
pub fn condition_seed(global: u64, index: u64) -> u64 {
    derive_seed(global, STREAM_CONDITION, index) & !PAIR_MASK
}

/// FNV-1a of a preset's name: its index in the preset stream.
pub fn name_hash(name: &str) -> u64 {
    name.bytes().fold(0xcbf2_9ce4_8422_2325u64, |h, b| {
        (h ^ b as u64).wrapping_mul(0x0000_0100_0000_01b3)
    })
}

/// The condition seed of a preset.
pub fn preset_seed(global: u64, name: &str) -> u64 {
    derive_seed(global, STREAM_PRESET, name_hash(name)) & !PAIR_MASK
}

/// The pair seed of pair `pair` of a condition (`pair < MAX_PAIRS`).
pub fn pair_seed(condition_seed: u64, pair: usize) -> u64 {
    (condition_seed & !PAIR_MASK) | (pair as u64 & PAIR_MASK)
}

/// (condition seed, pair index) of a pair seed.
pub fn split_seed(seed: u64) -> (u64, usize) {
    (seed & !PAIR_MASK, (seed & PAIR_MASK) as usize)
}

/// The task of pair `pair`: even unconstrained, odd constrained.
pub fn task_of_pair(pair: usize) -> Task {
    if pair % 2 == 0 {
        Task::Unconstrained
    } else {
        Task::Constrained
    }
}

/// A failure condition of the run.
#[derive(Debug, Clone, PartialEq)]
pub struct Condition {
    /// Global index (across shards).
    pub index: usize,
    /// Condition seed (low [`PAIR_BITS`] bits zero).
    pub seed: u64,
    pub failure: FailureCondition,
    /// The preset's name, for preset conditions.
    pub preset: Option<&'static str>,
}

impl Condition {
    pub fn embodiment(&self) -> &Embodiment {
        &self.failure.embodiment
    }

    /// Number of failed joints (joints whose limits differ from the nominal ones).
    pub fn k_failed(&self) -> usize {
        self.failure.joints.len()
    }

    /// Number of locked joints.
    pub fn locked(&self) -> usize {
        self.failure.locked().len()
    }
}

/// Draw condition `index` of a run (EVALUATION.md §3).
pub fn draw_condition(
    limits: &NominalLimits,
    dist: &FailureDistribution,
    global: u64,
    index: usize,
) -> Condition {
    let seed = condition_seed(global, index as u64);
    Condition {
        index,
        seed,
        failure: sampling::sample_failure(limits, dist, &mut rng(seed)),
        preset: None,
    }
}

/// A start–goal pair of a condition.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Pair {
    pub condition: usize,
    pub index: usize,
    /// The pair seed (see the module documentation).
    pub seed: u64,
    pub task: Task,
    pub start: Joints,
    pub goal: Joints,
}

/// Draw the pair of a pair seed under ξ: unconstrained pairs uniform inside ξ, collision free and
/// direction consistent; constrained pairs level at both ends on one plane, by IK inside ξ.
pub fn draw_pair(
    robot: &Robot,
    e: &Embodiment,
    condition: usize,
    seed: u64,
    config: &PairConfig,
) -> Result<Pair, PairError> {
    let (_, index) = split_seed(seed);
    let task = task_of_pair(index);
    let mut r = rng(derive_seed(seed, STREAM_PAIR, 0));
    let (start, goal) = match task {
        Task::Unconstrained => {
            let p = sampling::draw_unconstrained_pair(robot, e, &mut r, config)?;
            (p.start, p.goal)
        }
        Task::Constrained => {
            let p = sampling::draw_constrained_pair(robot, e, &mut r, config)?;
            (p.start, p.goal)
        }
    };
    Ok(Pair {
        condition,
        index,
        seed,
        task,
        start,
        goal,
    })
}

/// A pair that was not drawn, and why.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Skipped {
    pub condition: usize,
    pub pair: usize,
    pub task: Task,
    pub reason: String,
}

/// The pairs of one condition.
#[derive(Debug, Clone, PartialEq)]
pub struct ConditionPairs {
    pub pairs: Vec<Pair>,
    pub skipped: Vec<Skipped>,
    /// No constrained pair was found for the first constrained slot: the condition is infeasible for
    /// constrained motion and no constrained pair was drawn.
    pub constrained_infeasible: bool,
}

/// Draw the `n` pairs of a condition (see the module documentation for the infeasibility rule).
pub fn draw_pairs(
    robot: &Robot,
    condition: &Condition,
    n: usize,
    config: &PairConfig,
) -> ConditionPairs {
    let mut out = ConditionPairs {
        pairs: Vec::with_capacity(n),
        skipped: Vec::new(),
        constrained_infeasible: false,
    };
    for p in 0..n.min(MAX_PAIRS) {
        let task = task_of_pair(p);
        if task == Task::Constrained && out.constrained_infeasible {
            continue;
        }
        let seed = pair_seed(condition.seed, p);
        match draw_pair(robot, condition.embodiment(), condition.index, seed, config) {
            Ok(pair) => out.pairs.push(pair),
            Err(e) => {
                if task == Task::Constrained && p == 1 {
                    out.constrained_infeasible = true;
                }
                out.skipped.push(Skipped {
                    condition: condition.index,
                    pair: p,
                    task,
                    reason: e.to_string(),
                });
            }
        }
    }
    out
}

/// Regenerate a drawn condition's failure and one of its pairs from the pair seed alone (the
/// distribution and pair options are the run's, recorded in its meta file; the defaults unless
/// changed).
pub fn regenerate(
    robot: &Robot,
    dist: &FailureDistribution,
    config: &PairConfig,
    seed: u64,
) -> (FailureCondition, Result<Pair, PairError>) {
    let (cseed, _) = split_seed(seed);
    let failure = sampling::sample_failure(&robot.limits, dist, &mut rng(cseed));
    let pair = draw_pair(robot, &failure.embodiment, 0, seed, config);
    (failure, pair)
}

/// Conditions `[start, end)` of shard `index` of `count` over `n` conditions: contiguous blocks whose
/// sizes differ by at most one, covering `0..n` exactly once over the shards.
pub fn shard_range(n: usize, index: usize, count: usize) -> std::ops::Range<usize> {
    let count = count.max(1);
    let index = index.min(count - 1);
    let bound = |i: usize| ((n as u128 * i as u128) / count as u128) as usize;
    bound(index)..bound(index + 1)
}

/// `i/n` of `--shard`, 0-based: `0/4` … `3/4`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
pub struct Shard {
    pub index: usize,
    pub count: usize,
}

impl Default for Shard {
    fn default() -> Self {
        Shard { index: 0, count: 1 }
    }
}

/// A shard that is not `i/n` with 0 ≤ i < n.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("`{given}`: expected i/n with 0 <= i < n, e.g. 0/4")]
pub struct ShardError {
    pub given: String,
}

impl std::str::FromStr for Shard {
    type Err = ShardError;
    fn from_str(s: &str) -> Result<Self, ShardError> {
        let bad = || ShardError {
            given: s.to_string(),
        };
        let (i, n) = s.split_once('/').ok_or_else(bad)?;
        let index: usize = i.trim().parse().map_err(|_| bad())?;
        let count: usize = n.trim().parse().map_err(|_| bad())?;
        if count == 0 || index >= count {
            return Err(bad());
        }
        Ok(Shard { index, count })
    }
}

impl std::fmt::Display for Shard {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{}/{}", self.index, self.count)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn pair_seeds_carry_the_condition_and_the_pair() {
        for i in 0..50u64 {
            let c = condition_seed(7, i);
            assert_eq!(c & PAIR_MASK, 0);
            for p in [0usize, 1, 2, 99, MAX_PAIRS - 1] {
                let s = pair_seed(c, p);
                assert_eq!(split_seed(s), (c, p));
            }
        }
        assert_ne!(condition_seed(7, 0), condition_seed(7, 1));
        assert_ne!(condition_seed(7, 0), condition_seed(8, 0));
        assert_ne!(preset_seed(1, "drawer"), preset_seed(1, "erasing"));
    }

    #[test]
    fn tasks_alternate() {
        let tasks: Vec<Task> = (0..4).map(task_of_pair).collect();
        assert_eq!(
            tasks,
            [
                Task::Unconstrained,
                Task::Constrained,
                Task::Unconstrained,
                Task::Constrained
            ]
        );
    }

    #[test]
    fn shard_specs_parse() {
        assert_eq!(
            "2/5".parse::<Shard>().unwrap(),
            Shard { index: 2, count: 5 }
        );
        for bad in ["5/5", "1/0", "x/2", "3", "-1/2"] {
            assert!(bad.parse::<Shard>().is_err(), "{bad}");
        }
    }
}
