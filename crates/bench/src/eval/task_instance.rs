//! What both task programs ([`super::tasks`], [`super::pick_place`]) build on: a drawn
//! [`Instance`], why none could be drawn ([`TaskError`]), home and uniform draws inside ξ.

use deft_core::embodiment::Embodiment;
use deft_core::pose::Pose;
use deft_core::robot::{Joints, READY};
use deft_planning::sequence::Sequence;
use rand::RngExt;

/// One randomised instance of a task.
#[derive(Debug, Clone, PartialEq)]
pub struct Instance {
    pub sequence: Sequence,
    /// The handle (board) pose, `world_from_tcp`.
    pub target: Pose,
    /// Draws rejected before this one (a pulled/retreat pose without IK solution).
    pub rejected: usize,
}

/// Why no instance could be drawn.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum TaskError {
    #[error("{task}: no instance with reachable poses in {draws} draws")]
    NoInstance { task: &'static str, draws: usize },
    #[error("{task}: the home configuration is in collision under the failure")]
    BadHome { task: &'static str },
    #[error("{task}: the held part is refused: {reason}")]
    BadPart { task: &'static str, reason: String },
}

/// Home: the ready pose clamped into ξ.
pub fn home(e: &Embodiment) -> Joints {
    e.clamp(&READY)
}

/// A configuration drawn uniformly inside ξ, 5 % of each range off its bounds (a locked joint at its
/// angle).
pub fn random_inside(e: &Embodiment, rng: &mut rand_chacha::ChaCha8Rng) -> Joints {
    std::array::from_fn(|j| {
        let (lo, hi) = (e.q_min[j], e.q_max[j]);
        let m = 0.05 * (hi - lo);
        if hi > lo {
            rng.random_range(lo + m..=hi - m)
        } else {
            lo
        }
    })
}
