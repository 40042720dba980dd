//! The evaluation's programs: the seeded draws ([`sampling`]: failures, start–goal pairs, scene
//! families), the training-data generator ([`data`], `deft gen-data`) and the evaluation ([`eval`],
//! `deft eval`: EVALUATION.md's protocol, the scene benchmark, the task sequences).

pub mod data;
pub mod eval;
pub mod sampling;
