//! Intel RealSense D4xx depth cameras behind the `condex-hw` [`condex_hw::Camera`] trait.
//!
//! librealsense is used through its official Python wheel (`pyrealsense2`, which carries
//! librealsense inside): a camera process (`python/realsense_node.py`, carried in the binary
//! and run by the configured Python) opens the camera or a librealsense recording (`.db3`),
//! applies the configured librealsense filters, and writes each Z16 frame into the cell's
//! iceoryx2 bus as a `RawDepthFrame` through iceoryx2's Python bindings, with the camera's
//! frame number, its timestamp and its depth unit. [`RealsenseCamera`] starts that process,
//! waits for it to stream, takes its frames from the bus, counts the dropped ones, reports the
//! device's intrinsics ([`condex_hw::Camera::intrinsics`]), and ends the process when dropped.
//! [`check`] is `condex hw check realsense`.

pub mod camera;
pub mod check;

pub use camera::{Filter, Options, Ready, RealsenseCamera, Source};

use std::path::PathBuf;

/// The Python that `scripts/realsense/setup.sh` installs, under a repository root.
pub fn default_python(repo: &std::path::Path) -> PathBuf {
    repo.join("target/realsense/venv/bin/python")
}
