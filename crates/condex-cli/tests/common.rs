//! Helpers for the integration tests: the real `condex` binary (the one cargo built for
//! these tests), run from the repository's root so the embedded configs' relative paths
//! (`models/`, `calibration/`) resolve.

#![allow(dead_code)]

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

/// Path of the `condex` binary.
pub fn condex_bin() -> PathBuf {
    PathBuf::from(env!("CARGO_BIN_EXE_condex"))
}

/// The repository's root.
pub fn repo_root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../..").canonicalize().expect("the repository root")
}

/// A path in the repository.
pub fn repo(path: &str) -> PathBuf {
    repo_root().join(path)
}

/// `condex` as a command, run from the repository's root.
pub fn command() -> Command {
    let mut c = Command::new(condex_bin());
    c.current_dir(repo_root());
    c
}

pub fn condex(args: &[&str]) -> Output {
    command().args(args).env("RUST_LOG", "warn").output().expect("running condex")
}

/// `condex objects generate` of `per_category` instances of each category of `dataset`.
pub fn generate_objects(dir: &Path, dataset: &str, per_category: u32, seed: u64) {
    let out = condex(&[
        "objects",
        "generate",
        "--dataset",
        dataset,
        "--instances-per-category",
        &per_category.to_string(),
        "--seed",
        &seed.to_string(),
        "--out",
        dir.to_str().unwrap(),
    ]);
    assert!(out.status.success(), "{}", text(&out));
}

pub fn text(out: &Output) -> String {
    format!("{}{}", String::from_utf8_lossy(&out.stdout), String::from_utf8_lossy(&out.stderr))
}

/// A node process of the cell, killed (SIGKILL) when dropped.
pub struct NodeProcess {
    pub name: String,
    pub child: std::process::Child,
    pub log: PathBuf,
}

impl NodeProcess {
    /// Starts `condex node <name> --namespace <ns>`, its output into `<log_dir>/<name>.log`.
    pub fn spawn(name: &str, namespace: &str, log_dir: &std::path::Path) -> Self {
        Self::spawn_with(name, namespace, log_dir, &[])
    }

    /// The same with more arguments.
    pub fn spawn_with(name: &str, namespace: &str, log_dir: &std::path::Path, extra: &[&str]) -> Self {
        std::fs::create_dir_all(log_dir).expect("log dir");
        let log = log_dir.join(format!("{name}.log"));
        let file = std::fs::OpenOptions::new().create(true).append(true).open(&log).expect("log file");
        let child = command()
            .args(["node", name, "--namespace", namespace])
            .args(extra)
            .env("RUST_LOG", "info")
            .stdout(file.try_clone().expect("log file"))
            .stderr(file)
            .spawn()
            .expect("spawning a node");
        Self { name: name.to_string(), child, log }
    }

    /// kill -9.
    pub fn kill9(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }

    /// SIGTERM, then waits up to `timeout` for the exit; returns the exit status if it exited.
    pub fn terminate(&mut self, timeout: std::time::Duration) -> Option<std::process::ExitStatus> {
        // SAFETY: plain kill(2) on our own child's pid.
        unsafe { libc::kill(self.child.id() as i32, libc::SIGTERM) };
        let start = std::time::Instant::now();
        while start.elapsed() < timeout {
            if let Ok(Some(status)) = self.child.try_wait() {
                return Some(status);
            }
            std::thread::sleep(std::time::Duration::from_millis(20));
        }
        None
    }

    pub fn log_text(&self) -> String {
        std::fs::read_to_string(&self.log).unwrap_or_default()
    }
}

impl Drop for NodeProcess {
    fn drop(&mut self) {
        self.kill9();
    }
}

/// Polls `f` every millisecond until it returns Some, or panics after `timeout` with `what`.
pub fn wait_for<T>(what: &str, timeout: std::time::Duration, f: impl FnMut() -> Option<T>) -> T {
    try_wait_for(timeout, f).unwrap_or_else(|| panic!("timed out after {timeout:?} waiting for {what}"))
}

/// Polls `f` every millisecond until it returns Some, or None after `timeout`.
pub fn try_wait_for<T>(timeout: std::time::Duration, mut f: impl FnMut() -> Option<T>) -> Option<T> {
    let start = std::time::Instant::now();
    loop {
        if let Some(v) = f() {
            return Some(v);
        }
        if start.elapsed() >= timeout {
            return None;
        }
        std::thread::sleep(std::time::Duration::from_millis(1));
    }
}

/// A fresh `target/test-logs/<name>/` for a test's node logs (kept after the run).
pub fn test_log_dir(name: &str) -> PathBuf {
    let exe = std::env::current_exe().expect("test executable path");
    let target = exe.ancestors().nth(3).expect("target dir").to_owned();
    let dir = target.join("test-logs").join(name);
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).expect("creating the test log dir");
    dir
}

/// The sim camera's frame of the cell's first object, in millimeters (little-endian u16), as
/// a file for the ROS 2 peer's depth driver.
pub fn scene_mm(dir: &Path, config: &condex_cell::config::CellConfig) -> PathBuf {
    let sim = condex_sim::SimConfig::default();
    let robot = config.robot.model.robot();
    let mut hw = condex_hw_sim::SimHardware::new(&sim, robot.clone(), config.world_from_base(), robot.home(), 0.001, 20);
    let object = condex_cell::nodes::sim_hw::configured_object(&config.sim_hw, &sim, 0).unwrap();
    hw.set_object(&object, &condex_sim::collect::Collector::placement(&object));
    let mut camera = condex_hw_sim::SimCamera::new(condex_camera::CameraCalibration::sim_default(), sim.camera.noise, 0);
    let image = camera.render(hw.world().object_mesh_in_world().as_ref());
    let mm: Vec<u8> = image
        .depth_m
        .iter()
        .flat_map(|&d| (if d.is_finite() && d > 0.0 { (d * 1000.0).round() as u16 } else { 0 }).to_le_bytes())
        .collect();
    let path = dir.join("scene.u16");
    std::fs::write(&path, mm).unwrap();
    path
}
