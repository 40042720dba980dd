//! DEFT planning service: failure-aware joint-space trajectory planning for the Franka Panda.
//!
//! The crate is one library and one binary (`deft`). See `ARCHITECTURE.md` for the parts and the data
//! flow of a request. The public API is flat and small:
//!
//! - [`robot`]: the Panda model from `models/panda.urdf` (FK, Jacobian, manipulability, collision);
//! - [`embodiment`]: the failure ξ, its validation and normalization;
//! - [`problem`]: a planning problem (start, goal, ξ, task, max duration);
//! - [`trajectory`]: the trajectory type, derivatives, timing;
//! - [`validate`]: THE validator (EVALUATION.md §2), used everywhere;
//! - [`classical`]: the classical planners (RRT-Connect, straight-line Cartesian, IK, the §6 baseline);
//! - [`sampling`]: seeds, failure and start–goal draws (the evaluation distributions);
//! - [`data`]: the training-data generator (with the paper's tightening of ξ) and its shards;
//! - [`diffusion`]: the model card, sampler and continuous-batching engine;
//! - [`planning`]: what a Plan request runs (the facade `Planner`: DEFT best-of-N, post-processing,
//!   validation, fallback) and THE timing-selection policy (`planning::select`);
//! - [`pose`]: a pose as requests carry it (position, unit quaternion), checked once;
//! - [`scene`]: collision scenes (boxes, spheres, cylinders; attached objects) and their exact distances;
//! - [`telemetry`]: every metric name (engine and service);
//! - [`eval`]: `deft eval`, the evaluation protocol (draws, planners, both regimes, ID/OOD, results).

pub mod classical;
pub mod data;
pub mod diffusion;
pub mod embodiment;
pub mod eval;
pub mod planning;
pub mod pose;
pub mod problem;
pub mod robot;
pub mod sampling;
pub mod scene;
pub mod service;
pub mod telemetry;
pub mod trajectory;
pub mod validate;
pub mod view;

pub use embodiment::{Embodiment, EmbodimentError, JointFailure};
pub use problem::{Problem, Task};
pub use robot::{DOF, Joints, Robot};
pub use trajectory::Trajectory;
