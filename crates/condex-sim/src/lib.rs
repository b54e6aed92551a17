//! The simulation world: the Letters (URDF) and Bottles (MJCF) objects with heterogeneous
//! per-part physics, their file formats, the grasp trial on rapier3d or (feature `mujoco`)
//! MuJoCo, the depth camera
//! renderer, and per-object data collection (render, sample candidates, execute trials).

pub mod bottles;
pub mod cell;
pub mod collect;
pub mod config;
pub mod engine;
pub mod hidden;
pub mod letters;
pub mod mjcf;
#[cfg(feature = "mujoco")]
pub mod mujoco;
pub mod object;
pub mod objects;
pub mod physics;
pub mod render;
pub mod seeds;
pub mod trial;
pub mod urdf;
mod xml;

pub use config::SimConfig;
pub use engine::{Engine, GraspEngine};
pub use object::{DatasetKind, MassProperties, ObjectModel, Part, PartShape};
pub use physics::{GraspSimulator, SettledObject, TrialOutcome, TrialResult};

use std::path::PathBuf;

/// Every failure of this crate; each names the file and, where there is one, the field.
#[derive(Debug, thiserror::Error)]
pub enum SimError {
    #[error("{path}: {source}")]
    Io { path: PathBuf, source: std::io::Error },
    #[error("{path}:{line}: {element}, field `{field}`: {message}")]
    Xml { path: PathBuf, line: u32, element: String, field: String, message: String },
    #[error("config {path}: {message}")]
    ConfigParse { path: PathBuf, message: String },
    #[error("config {path}, field `{field}`: {message}")]
    Config { path: PathBuf, field: String, message: String },
    #[error("object set {path}: {message}")]
    Objects { path: PathBuf, message: String },
    #[error("physics engine `{engine}`: {message}")]
    Engine { engine: &'static str, message: String },
    /// MuJoCo refused a model: its own message (with the element and line) and the file.
    #[error("{path}: MuJoCo refused it: {message}")]
    Mujoco { path: PathBuf, message: String },
}
