//! The networks in candle: DexNet-2.0's GQ-CNN (with the LRN candle lacks), ConDex (the
//! GQ-CNN with a Conditional Neural Process encoder), the IGML baseline (first-order MAML),
//! the online adaptation state the grasp planner calls, checkpoints (safetensors with config and normalization inside), and
//! training with the error-rate measure of the paper's evaluation.

pub mod adapt;
pub mod amx;
pub mod amx_trunk;
pub mod avx2_trunk;
pub mod checkpoint;
pub mod config;
pub mod conv;
pub mod data;
pub mod fast_trunk;
pub mod igml;
pub mod lrn;
pub mod net;
pub mod train;
#[cfg(target_arch = "x86_64")]
mod winograd;

pub use adapt::AdaptationState;
pub use checkpoint::{CheckpointMeta, Model};
pub use config::{IgmlConfig, LrSchedule, ModelConfig, NetworkConfig, Precision, TrainingConfig};
pub use conv::ConvKernels;
pub use data::{ObjectSpan, TrialTable};
pub use fast_trunk::TrunkKernel;
pub use net::{GraspNet, Method, Normalization};

use std::path::PathBuf;

/// Every failure of this crate; file-related ones name the file.
#[derive(Debug, thiserror::Error)]
pub enum ModelError {
    #[error("{path}: {source}")]
    Io { path: PathBuf, source: std::io::Error },
    #[error("model config {path}, field `{field}`: {message}")]
    Config { path: PathBuf, field: String, message: String },
    #[error("checkpoint {path}: {message}")]
    Checkpoint { path: PathBuf, message: String },
    #[error("dataset {path}: {message}")]
    Data { path: PathBuf, message: String },
    #[error("training: {0}")]
    Training(String),
    #[error(transparent)]
    Dataset(#[from] condex_dataset::DatasetError),
    #[error("tensor computation: {0}")]
    Candle(#[from] candle_core::Error),
}
