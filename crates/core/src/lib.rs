//! The foundation every other crate stands on: the Panda model ([`robot`]: URDF, FK, collision),
//! collision [`scene`]s, [`pose`]s as requests carry them, the failure ξ ([`embodiment`]), planning
//! [`problem`]s, [`trajectory`]s and their timing, THE validator ([`validate`], EVALUATION.md §2),
//! every metric name ([`telemetry`]), the per-sample [`seed`]s and the one error of the name parsers
//! ([`names`]).

pub mod embodiment;
pub mod names;
pub mod pose;
pub mod problem;
pub mod robot;
pub mod scene;
pub mod seed;
pub mod telemetry;
pub mod trajectory;
pub mod transform;
pub mod validate;

pub use embodiment::{Embodiment, EmbodimentError, JointFailure};
pub use problem::{Problem, Task};
pub use robot::{DOF, Joints, Robot};
pub use trajectory::Trajectory;
