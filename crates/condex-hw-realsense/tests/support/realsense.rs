//! The RealSense camera process's Python (pyrealsense2 2.59 and iceoryx2 0.10, installed by
//! `scripts/realsense/setup.sh`, which `.ci/run` runs) and the test recordings it makes.
//! Shared by the backend's tests and the cell's, which include it with `#[path]`.

#![allow(dead_code)]

use std::path::{Path, PathBuf};
use std::process::Command;

pub fn repo() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../..")
}

/// The camera process's Python (`$CONDEX_REALSENSE_DIR`, default `target/realsense`), or
/// `None` where it is not installed: outside CI that skips the test (said on stderr), in CI
/// it fails it.
pub fn python() -> Option<PathBuf> {
    let dir = std::env::var_os("CONDEX_REALSENSE_DIR").map(PathBuf::from).unwrap_or_else(|| repo().join("target/realsense"));
    let python = dir.join("venv/bin/python");
    if python.exists() {
        return Some(python);
    }
    assert!(
        std::env::var_os("CI").is_none(),
        "the RealSense Python is not installed in {}: .ci/run runs scripts/realsense/setup.sh",
        dir.display()
    );
    eprintln!("SKIPPED: the RealSense Python is not installed in {} (run scripts/realsense/setup.sh)", dir.display());
    None
}

/// Writes `dir/name` with `scripts/realsense/make_recording.py` and the given arguments.
pub fn make_recording(python: &Path, dir: &Path, name: &str, args: &[&str]) -> PathBuf {
    let out = dir.join(name);
    let status = Command::new(python).arg(repo().join("scripts/realsense/make_recording.py")).arg(&out).args(args).status().unwrap();
    assert!(status.success(), "make_recording.py {name} {args:?} failed");
    out
}

/// kill -9 of a process.
pub fn kill(pid: u32) {
    let status = Command::new("kill").args(["-9", &pid.to_string()]).status().unwrap();
    assert!(status.success());
}
