//! franka-sim 1.1.7 as a test peer: `scripts/franka-sim/serve.sh` (installed by
//! `scripts/franka-sim/setup.sh`, which `.ci/run` runs) on 127.0.0.1, killed on drop. Shared by
//! the tests that drive the simulated FR3 (`condex-hw-franka`'s and the cell's), which include
//! it with `#[path]`.
//!
//! The server's ports are fixed (1337, 1338): one server at a time, so each test file that
//! starts one holds a lock around it.

#![allow(dead_code)]

use std::io::{BufRead, BufReader};
use std::path::PathBuf;
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

pub fn repo() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../..")
}

/// Whether franka-sim is installed (`$CONDEX_FRANKA_SIM_DIR`, default `target/franka-sim`).
/// Outside CI its absence skips the test (said on stderr); in CI it fails it.
pub fn installed() -> bool {
    let dir = std::env::var_os("CONDEX_FRANKA_SIM_DIR").map(PathBuf::from).unwrap_or_else(|| repo().join("target/franka-sim"));
    if dir.join("venv/bin/python").exists() {
        return true;
    }
    assert!(std::env::var_os("CI").is_none(), "franka-sim is not installed in {}: .ci/run runs scripts/franka-sim/setup.sh", dir.display());
    eprintln!("SKIPPED: franka-sim is not installed in {} (run scripts/franka-sim/setup.sh)", dir.display());
    false
}

/// A franka-sim server on 127.0.0.1, killed on drop.
pub struct FrankaSim {
    pub child: Child,
    pub log: PathBuf,
}

impl FrankaSim {
    /// Starts a server (extra arguments to it), or `None` where franka-sim is not installed
    /// outside CI (in CI its absence fails the test).
    pub fn start(extra: &[&str]) -> Option<Self> {
        if !installed() {
            return None;
        }
        static STARTED: std::sync::atomic::AtomicU32 = std::sync::atomic::AtomicU32::new(0);
        let n = STARTED.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
        let log = std::env::temp_dir().join(format!("condex-franka-sim-{}-{n}.log", std::process::id()));
        let file = std::fs::File::create(&log).unwrap();
        let child = Command::new(repo().join("scripts/franka-sim/serve.sh"))
            .args(extra)
            .stdout(file.try_clone().unwrap())
            .stderr(file)
            .stdin(Stdio::null())
            .spawn()
            .unwrap();
        let mut sim = FrankaSim { child, log };
        let started = Instant::now();
        // Ready once it accepts clients (it binds the port before its physics is up).
        while !sim.log_text().contains("Server ready for new client connection") {
            assert!(sim.child.try_wait().unwrap().is_none(), "franka-sim exited:\n{}", sim.log_text());
            assert!(started.elapsed() < Duration::from_secs(60), "franka-sim not ready in 60 s:\n{}", sim.log_text());
            std::thread::sleep(Duration::from_millis(50));
        }
        Some(sim)
    }

    pub fn log_text(&self) -> String {
        let Ok(f) = std::fs::File::open(&self.log) else { return String::new() };
        BufReader::new(f).lines().map_while(Result::ok).collect::<Vec<_>>().join("\n")
    }
}

impl Drop for FrankaSim {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}
