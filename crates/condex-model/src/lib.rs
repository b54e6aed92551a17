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

/// Whether this build runs the networks on NVIDIA GPUs (`--features cuda`).
pub const CUDA_BUILT: bool = cfg!(feature = "cuda");

/// The device a name gives: `cpu`, or `cuda` / `cuda:N` (GPU N, 0 for `cuda`), which needs a
/// build with `--features cuda` and a GPU the CUDA driver sees. The error says which of
/// the two is missing. On a GPU every layer runs on candle's own ops
/// ([`ConvKernels::CandleOps`]).
pub fn device(name: &str) -> Result<candle_core::Device, ModelError> {
    let gpu = match name {
        "cpu" => return Ok(candle_core::Device::Cpu),
        "cuda" => 0,
        other => match other.strip_prefix("cuda:").map(str::parse::<usize>) {
            Some(Ok(n)) => n,
            _ => return Err(ModelError::Device(format!("`{other}` is not a device: use cpu, cuda or cuda:N"))),
        },
    };
    if !CUDA_BUILT {
        return Err(ModelError::Device(format!(
            "`{name}`: this build has no CUDA support; build with `cargo build --release --features cuda` (it needs the CUDA toolkit's nvcc, see docs/performance.md), or use cpu"
        )));
    }
    candle_core::Device::new_cuda(gpu).map_err(|e| ModelError::Device(format!("`{name}`: no CUDA GPU {gpu} ({e})")))
}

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
    #[error("device {0}")]
    Device(String),
    #[error("tensor computation: {0}")]
    Candle(#[from] candle_core::Error),
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn device_names_say_what_is_wrong() {
        assert!(device("cpu").unwrap().is_cpu());
        for bad in ["gpu", "cuda:", "cuda:x", "CUDA", ""] {
            let e = device(bad).unwrap_err().to_string();
            assert!(e.contains("is not a device") && e.contains("cpu, cuda or cuda:N"), "{bad:?}: {e}");
        }
        for gpu in ["cuda", "cuda:1"] {
            match device(gpu) {
                Ok(d) => assert!(CUDA_BUILT && d.is_cuda()),
                Err(e) if !CUDA_BUILT => assert!(e.to_string().contains("--features cuda"), "{e}"),
                Err(e) => assert!(e.to_string().contains("no CUDA GPU"), "{e}"),
            }
        }
    }
}
