//! Cost guidance during denoising (as in Motion Planning Diffusion): at every step the sampler hands
//! the waypoint positions of x̂0 to a [`Guide`], which moves them down the gradient of its cost, before
//! x̂0 is clamped to ξ and inpainted. The model never saw what the cost describes (obstacles, the
//! floor, the arm's own links); the guide pushes each step's prediction away from it and the
//! remaining steps denoise around the change.
//!
//! The guide is a trait so that the diffusion layer needs no collision model: the planning layer's
//! `planning::guide::WorldGuide` implements it with the collision world.

use deft_core::robot::Joints;

/// Moves the waypoints of one sample's x̂0 (joint angles, rad) in place.
pub trait Guide: Send + Sync + std::fmt::Debug {
    /// `positions` holds all T waypoints of x̂0 (the first and last are inpainted afterwards: moving
    /// them has no effect). `step` is the 0-based index of the denoising step whose x̂0 this is, of
    /// `steps`. Deterministic: the same input gives the same output, so a guided sample is the same
    /// alone and in a batch.
    fn guide(&self, positions: &mut [Joints], step: usize, steps: usize);
}
