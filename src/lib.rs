//! DEFT planning service: failure-aware joint-space trajectory planning for the Franka Panda.
//!
//! The workspace's crates follow the layers of `ARCHITECTURE.md`; this facade names their modules in
//! one place, so that the integration tests, the benchmarks and library users write `deft::robot`,
//! `deft::planning`, … whatever crate a module lives in:
//!
//! - `deft-core` ([`robot`], [`scene`], [`pose`], [`embodiment`], [`problem`], [`trajectory`],
//!   [`validate`], [`telemetry`], [`seed`]): the Panda model, collision scenes, poses, the failure ξ,
//!   problems, trajectories and their timing, THE validator (EVALUATION.md §2);
//! - `deft-classical` ([`classical`]): RRT-Connect, the straight-line Cartesian planner, IK, shortcut;
//! - `deft-diffusion` ([`diffusion`]): the model card, sampler and continuous-batching engine;
//! - `deft-planning` ([`planning`]): what a Plan request runs (the `Planner` facade) and THE
//!   timing-selection policy (`planning::select`);
//! - `deft-view` ([`view`]): the 3D view of a plan;
//! - `deft-service` ([`service`]): the gRPC service;
//! - `deft-bench` ([`sampling`], [`data`], [`eval`]): the seeded draws, the training-data generator,
//!   the evaluation;
//! - `deft-cli` ([`cli`]): every `deft` subcommand.

pub use deft_bench::{data, eval, sampling};
pub use deft_classical as classical;
pub use deft_cli as cli;
pub use deft_core::{
    embodiment, pose, problem, robot, scene, seed, telemetry, trajectory, validate,
};
pub use deft_diffusion as diffusion;
pub use deft_planning as planning;
pub use deft_service as service;
pub use deft_view as view;

pub use deft_core::embodiment::{Embodiment, EmbodimentError, JointFailure};
pub use deft_core::problem::{Problem, Task};
pub use deft_core::robot::{DOF, Joints, Robot};
pub use deft_core::trajectory::Trajectory;
