//! The Robotiq 2F-85 register model (`scripts/robotiq-sim/serve.py`, on pymodbus, installed by
//! `scripts/robotiq-sim/setup.sh`, which `.ci/run` runs) as a test peer on a free loopback
//! port, killed on drop. Shared by the Robotiq backend's tests and the cell's, which include it
//! with `#[path]`.

#![allow(dead_code)]

use std::io::{BufRead, BufReader, Write};
use std::path::PathBuf;
use std::process::{Child, ChildStdin, Command, Stdio};

pub fn repo() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../..")
}

/// The model's Python (`$CONDEX_ROBOTIQ_SIM_DIR`, default `target/robotiq-sim`), or `None`
/// where it is not installed: outside CI that skips the test (said on stderr), in CI it fails.
pub fn python() -> Option<PathBuf> {
    let dir = std::env::var_os("CONDEX_ROBOTIQ_SIM_DIR").map(PathBuf::from).unwrap_or_else(|| repo().join("target/robotiq-sim"));
    let python = dir.join("venv/bin/python");
    if python.exists() {
        return Some(python);
    }
    assert!(
        std::env::var_os("CI").is_none(),
        "robotiq-sim is not installed in {}: .ci/run runs scripts/robotiq-sim/setup.sh",
        dir.display()
    );
    eprintln!("SKIPPED: robotiq-sim is not installed in {} (run scripts/robotiq-sim/setup.sh)", dir.display());
    None
}

/// A running gripper model.
pub struct RobotiqSim {
    child: Child,
    stdin: ChildStdin,
    /// `tcp://127.0.0.1:PORT`, or the pseudo-terminal's path with `--pty`.
    pub port: String,
}

impl RobotiqSim {
    /// Starts the model (extra arguments to serve.py), or `None` where it is not installed
    /// outside CI.
    pub fn start(extra: &[&str]) -> Option<Self> {
        let python = python()?;
        let mut child = Command::new(python)
            .arg(repo().join("scripts/robotiq-sim/serve.py"))
            .args(["--port", "0"])
            .args(extra)
            .stdin(Stdio::piped())
            .stdout(Stdio::piped())
            .stderr(Stdio::inherit())
            .spawn()
            .unwrap();
        let mut line = String::new();
        BufReader::new(child.stdout.take().unwrap()).read_line(&mut line).unwrap();
        let where_ = line.trim().strip_prefix("listening on ").unwrap_or_else(|| panic!("serve.py did not start: {line:?}")).to_owned();
        let port = if where_.starts_with('/') { where_ } else { format!("tcp://{where_}") };
        let stdin = child.stdin.take().unwrap();
        Some(RobotiqSim { child, stdin, port })
    }

    /// Sends the model one of its commands (`object 30`, `fault 0x0E`, `mute`, `corrupt 5`).
    pub fn tell(&mut self, line: &str) {
        writeln!(self.stdin, "{line}").unwrap();
        self.stdin.flush().unwrap();
        // The model applies it on its own thread: give it a moment.
        std::thread::sleep(std::time::Duration::from_millis(50));
    }

    pub fn kill(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

impl Drop for RobotiqSim {
    fn drop(&mut self) {
        self.kill();
    }
}
