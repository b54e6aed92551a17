//! The independent ROS 2 peer (`scripts/ros2-peer/peer.py`: eclipse-zenoh, zenoh-ros2-sdk,
//! rosbags) as child processes of a test, and a zenoh router on a free loopback port.
#![allow(dead_code)]

use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::process::{Child, ChildStdin, Command, Stdio};
use std::sync::mpsc::{Receiver, RecvTimeoutError, channel};
use std::time::{Duration, Instant};

pub fn repo() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../..").canonicalize().unwrap()
}

/// The peer's Python (`scripts/ros2-peer/setup.sh`); `None` (the test skips) only outside CI.
pub fn python() -> Option<PathBuf> {
    let dir = std::env::var_os("CONDEX_ROS2_PEER_DIR").map(PathBuf::from).unwrap_or_else(|| repo().join("target/ros2-peer"));
    let python = dir.join("venv/bin/python");
    if python.exists() {
        return Some(python);
    }
    assert!(
        std::env::var_os("CI").is_none(),
        "the ROS 2 peer is not installed in {}: .ci/run runs scripts/ros2-peer/setup.sh",
        dir.display()
    );
    eprintln!("SKIPPED: the ROS 2 peer is not installed in {} (run scripts/ros2-peer/setup.sh)", dir.display());
    None
}

pub fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0").unwrap().local_addr().unwrap().port()
}

/// One peer process: its JSON lines as they come; closing stdin (drop) ends it.
pub struct Peer {
    pub name: String,
    child: Child,
    stdin: Option<ChildStdin>,
    lines: Receiver<String>,
    pub seen: Vec<serde_json::Value>,
}

impl Peer {
    pub fn spawn(python: &Path, args: &[&str]) -> Peer {
        let mut child = Command::new(python)
            .arg(repo().join("scripts/ros2-peer/peer.py"))
            .args(args)
            .current_dir(repo().join("scripts/ros2-peer"))
            .stdin(Stdio::piped())
            .stdout(Stdio::piped())
            .stderr(Stdio::inherit())
            .spawn()
            .unwrap();
        let stdout = child.stdout.take().unwrap();
        let (tx, rx) = channel();
        std::thread::spawn(move || {
            for line in BufReader::new(stdout).lines().map_while(Result::ok) {
                if tx.send(line).is_err() {
                    break;
                }
            }
        });
        Peer { name: args.join(" "), stdin: child.stdin.take(), child, lines: rx, seen: Vec::new() }
    }

    /// The next line whose `event` is `event`, within `timeout`.
    pub fn wait_for(&mut self, event: &str, timeout: Duration) -> serde_json::Value {
        let until = Instant::now() + timeout;
        loop {
            let left = until.saturating_duration_since(Instant::now());
            match self.lines.recv_timeout(left) {
                Ok(line) => {
                    let v: serde_json::Value = serde_json::from_str(&line).unwrap_or_else(|e| panic!("{}: {line:?}: {e}", self.name));
                    self.seen.push(v.clone());
                    if v["event"] == event {
                        return v;
                    }
                }
                Err(RecvTimeoutError::Timeout) => panic!("{}: no {event:?} within {timeout:?}; seen {:?}", self.name, self.seen),
                Err(RecvTimeoutError::Disconnected) => panic!("{}: exited before {event:?}; seen {:?}", self.name, self.seen),
            }
        }
    }

    /// Every `event` line until the process ends (or `timeout`).
    pub fn collect(&mut self, event: &str, timeout: Duration) -> Vec<serde_json::Value> {
        let until = Instant::now() + timeout;
        let mut out = Vec::new();
        while let Ok(line) = self.lines.recv_timeout(until.saturating_duration_since(Instant::now())) {
            let v: serde_json::Value = serde_json::from_str(&line).unwrap();
            self.seen.push(v.clone());
            let end = v["event"] == "end";
            if v["event"] == event {
                out.push(v);
            }
            if end {
                break;
            }
        }
        out
    }

    pub fn kill(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

impl Drop for Peer {
    fn drop(&mut self) {
        drop(self.stdin.take());
        let until = Instant::now() + Duration::from_secs(3);
        while Instant::now() < until {
            if let Ok(Some(_)) = self.child.try_wait() {
                return;
            }
            std::thread::sleep(Duration::from_millis(20));
        }
        self.kill();
    }
}

/// A router on a free port, and the connection a condex node uses to reach it.
pub fn router(python: &Path) -> (Peer, u16) {
    let port = free_port();
    let mut r = Peer::spawn(python, &["router", "--port", &port.to_string()]);
    r.wait_for("ready", Duration::from_secs(20));
    (r, port)
}

pub fn connection(port: u16) -> condex_ros2::Connection {
    condex_ros2::Connection { connect: vec![format!("tcp/127.0.0.1:{port}")], listen: vec!["tcp/127.0.0.1:0".into()], ..Default::default() }
}
