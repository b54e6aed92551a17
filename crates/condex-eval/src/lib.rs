//! The paper's evaluations and their plots: the error rate against the number of context
//! trials (`condex eval`, [`error_curve`]), grasp accuracy in the physics simulator
//! ([`grasp`]), regrasping in the same scene ([`regrasp`]), the hidden-physics ceiling
//! ([`ceiling`]), rapier against MuJoCo on the same grasps ([`engines`]), and the PNG plots of these and of the dataset statistics ([`plot`]).
//!
//! This is the application layer of the research pipeline: its errors are `anyhow` chains
//! naming the file and the flag, reported by the `condex` binary.

pub mod ceiling;
pub mod engines;
pub mod error_curve;
pub mod grasp;
pub mod plot;
pub mod regrasp;

pub use error_curve::{EvalArgs, run};
