//! Node processes for the launcher and replay: start one (`<this executable> node <name>`, its
//! output into its log), wait until it says on the bus that it is ready, stop it.
//!
//! Children run in their own process group (a terminal's Ctrl-C reaches only the launcher,
//! which orders the stop) and get SIGTERM if the launcher dies, even by kill -9.

use crate::nodes::NodeName;
use anyhow::{Context, Result, bail};
use condex_bus::{Bus, Subscriber, Topics};
use condex_msgs::{Heartbeat, NodeState};
use std::collections::BTreeSet;
use std::path::{Path, PathBuf};
use std::process::{Child, Command};
use std::time::{Duration, Instant};

/// A node's child process and its log.
/// The log filter of `condex` and of the nodes it starts, unless `RUST_LOG` says otherwise:
/// condex at info, zenoh's warnings, and zenoh's accepting side of each session handshake at
/// debug, which logs every link it accepts (the peer's zenoh id and address) and every one it
/// refuses (a failed login, a bad handshake).
pub const DEFAULT_LOG_FILTER: &str = "info,zenoh=warn,zenoh_transport=warn,zenoh_transport::unicast::establishment::accept=debug";

pub struct NodeChild {
    pub name: NodeName,
    pub child: Child,
    pub log: PathBuf,
    pub restarts: u32,
}

/// Starts node `name` of the bus namespace `namespace` with the cell config at `config`,
/// appending its output to `log`.
pub fn spawn(
    name: NodeName,
    config: &Path,
    topics: Option<&Path>,
    namespace: &str,
    log: &Path,
    extra: &[std::ffi::OsString],
) -> Result<Child> {
    use std::os::unix::process::CommandExt;
    let file = std::fs::OpenOptions::new().create(true).append(true).open(log).with_context(|| format!("opening {}", log.display()))?;
    let exe = std::env::current_exe().context("finding the condex binary")?;
    let mut cmd = Command::new(exe);
    cmd.args(["node", name.as_str(), "--namespace", namespace, "--config"]).arg(config);
    if let Some(t) = topics {
        cmd.arg("--topics").arg(t);
    }
    cmd.args(extra);
    if std::env::var_os("RUST_LOG").is_none() {
        cmd.env("RUST_LOG", DEFAULT_LOG_FILTER);
    }
    cmd.stdin(std::process::Stdio::null()).stdout(file.try_clone()?).stderr(file);
    let parent = std::process::id() as i32;
    // SAFETY: only async-signal-safe calls (setpgid, prctl, getppid) between fork and exec.
    unsafe {
        cmd.pre_exec(move || {
            // Own process group: a terminal's Ctrl-C goes to the launcher only.
            libc::setpgid(0, 0);
            // SIGTERM when the launcher dies, however it dies.
            libc::prctl(libc::PR_SET_PDEATHSIG, libc::SIGTERM);
            if libc::getppid() != parent {
                return Err(std::io::Error::other("the launcher exited while starting the node"));
            }
            Ok(())
        });
    }
    cmd.spawn().with_context(|| format!("starting node {}", name.as_str()))
}

/// The last `lines` lines of a log (empty when unreadable).
pub fn log_tail(path: &Path, lines: usize) -> String {
    let text = std::fs::read_to_string(path).unwrap_or_default();
    let all: Vec<&str> = text.lines().collect();
    all[all.len().saturating_sub(lines)..].join("\n")
}

/// The nodes' readiness, from their heartbeats: a node is ready once a heartbeat from its
/// process says [`NodeState::Running`]. Open it before starting the nodes it is to see.
pub struct Readiness {
    heartbeats: Subscriber<Heartbeat>,
    /// (node, pid) of every process that said it is running.
    running: BTreeSet<(String, u32)>,
}

impl Readiness {
    pub fn open(bus: &Bus, topics: &Topics) -> Result<Self> {
        Ok(Self { heartbeats: bus.subscriber(&topics.heartbeat)?, running: BTreeSet::new() })
    }

    /// Takes the heartbeats that arrived.
    pub fn update(&mut self) -> Result<()> {
        while let Some(h) = self.heartbeats.receive()? {
            if NodeState::from_code(h.state) == Some(NodeState::Running) {
                self.running.insert((h.node.as_str().to_string(), h.pid));
            }
        }
        Ok(())
    }

    /// Waits until `c`'s process says it is ready (`Ok(true)`), or until SIGINT/SIGTERM asks
    /// the caller to stop (`Ok(false)`: the signal is taken here, so the caller must act on
    /// it); an error if the node exits first or takes longer than `timeout`.
    pub fn wait(&mut self, c: &mut NodeChild, timeout: Duration, bus: &Bus) -> Result<bool> {
        let start = Instant::now();
        let key = (c.name.as_str().to_string(), c.child.id());
        loop {
            self.update()?;
            if self.running.contains(&key) {
                return Ok(true);
            }
            if let Some(status) = c.child.try_wait()? {
                bail!(
                    "node {} exited while starting ({status}); the end of its log ({}):\n{}",
                    c.name.as_str(),
                    c.log.display(),
                    log_tail(&c.log, 15)
                );
            }
            if start.elapsed() > timeout {
                bail!(
                    "node {} did not get ready within {} s (launcher.ready_timeout_s); see {}",
                    c.name.as_str(),
                    timeout.as_secs(),
                    c.log.display()
                );
            }
            if bus.termination_requested() {
                return Ok(false);
            }
            std::thread::sleep(Duration::from_millis(20));
        }
    }
}

/// SIGTERM, then SIGKILL after `timeout`.
pub fn stop_child(c: &mut NodeChild, timeout: Duration) {
    if let Ok(Some(_)) = c.child.try_wait() {
        return;
    }
    // SAFETY: kill(2) on our own child.
    unsafe { libc::kill(c.child.id() as i32, libc::SIGTERM) };
    let start = Instant::now();
    while start.elapsed() < timeout {
        if let Ok(Some(status)) = c.child.try_wait() {
            tracing::info!("{} stopped ({status})", c.name.as_str());
            return;
        }
        std::thread::sleep(Duration::from_millis(10));
    }
    tracing::warn!("{} did not stop within {} s of SIGTERM: killing it", c.name.as_str(), timeout.as_secs());
    let _ = c.child.kill();
    let _ = c.child.wait();
}
