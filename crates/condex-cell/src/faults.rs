//! Fault injection for `condex cell up` (`[launcher.faults]`): at random intervals from a seed,
//! one random node is killed (SIGKILL; its restart policy brings it back) or stalled (SIGSTOP,
//! then SIGCONT), the way a crashing or starved process would, or the e-stop is engaged and
//! released (the simulated arm only), as an operator would. Each fault is logged, printed,
//! published on the `faults` topic (the recorder writes it into the MCAP file) just before it
//! acts, and listed in the run's `summary.json`.
//!
//! A stalled node is always continued, and an injected e-stop released: when its time is up,
//! and before the launcher stops the cell.

use crate::config::{FaultsConfig, Restart};
use crate::nodes::NodeName;
use crate::process::NodeChild;
use anyhow::Result;
use condex_bus::{Bus, Publisher, Topics};
use condex_msgs::{EStop, FaultInjected, FaultKind, Name};
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::Serialize;
use std::collections::BTreeMap;
use std::time::{Duration, Instant};

/// One injected fault, as `summary.json` lists it.
#[derive(Clone, Debug, Serialize, PartialEq)]
pub struct FaultRecord {
    pub number: u64,
    /// Seconds since the launcher started the cell.
    pub at_s: f64,
    pub node: &'static str,
    pub pid: u32,
    pub kind: FaultKind,
    /// 0 for a kill.
    pub stall_ms: u64,
}

/// A stalled node to continue, or an e-stop to release, at `until`.
struct Stall {
    kind: FaultKind,
    pid: u32,
    node: &'static str,
    until: Instant,
}

/// The launcher's fault injector.
pub struct FaultInjector {
    config: FaultsConfig,
    restart: BTreeMap<NodeName, Restart>,
    rng: ChaCha8Rng,
    publisher: Publisher<FaultInjected>,
    estop: Publisher<EStop>,
    t0: Instant,
    next_at: Instant,
    stall: Option<Stall>,
    pub injected: Vec<FaultRecord>,
}

/// How long a fault's message has to reach the recorder before the fault acts (it polls every
/// `recorder.poll_us`, 1 ms by default).
const ANNOUNCE: Duration = Duration::from_millis(20);

impl FaultInjector {
    /// An injector whose first fault comes one interval from now; `t0` is the start of the
    /// clock its records count from (the launcher's).
    pub fn new(config: &FaultsConfig, restart: &BTreeMap<NodeName, Restart>, bus: &Bus, topics: &Topics, t0: Instant) -> Result<Self> {
        let mut rng = ChaCha8Rng::seed_from_u64(config.seed);
        let next_at = Instant::now() + interval(&mut rng, config);
        Ok(Self {
            config: config.clone(),
            restart: restart.clone(),
            rng,
            publisher: bus.publisher::<FaultInjected>(&topics.faults, "")?,
            estop: bus.publisher::<EStop>(&topics.estop, "")?,
            t0,
            next_at,
            stall: None,
            injected: Vec::new(),
        })
    }

    /// Ends a stall or an e-stop whose time is up, and injects the next fault when it is due
    /// (a kill or a stall into a node that runs: `restarting` are the indices of nodes
    /// waiting for their restart).
    pub fn step(&mut self, children: &mut [NodeChild], restarting: &[usize]) -> Result<()> {
        if self.stall.as_ref().is_some_and(|s| Instant::now() >= s.until) {
            self.resume()?;
        }
        if self.stall.is_some() || Instant::now() < self.next_at {
            return Ok(());
        }
        self.next_at = Instant::now() + interval(&mut self.rng, &self.config);
        let kind = self.config.kinds[self.rng.random_range(0..self.config.kinds.len())];
        let [lo, hi] = self.config.stall_ms;
        let stall_ms = match kind {
            FaultKind::Kill => 0,
            FaultKind::Stall | FaultKind::Estop => self.rng.random_range(lo..=hi),
        };
        let (node, pid) = if kind == FaultKind::Estop {
            match children.iter().find(|c| c.name == NodeName::ArmControl) {
                Some(c) => (c.name.as_str(), c.child.id()),
                None => return Ok(()),
            }
        } else {
            // The candidates: listed, running, not waiting for a restart, and open to this
            // kind. The bridge that stands in for a remote planner takes the planner's faults.
            let mut candidates = Vec::new();
            for (i, c) in children.iter_mut().enumerate() {
                let listed = if c.name == NodeName::Bridge { NodeName::GraspPlanner } else { c.name };
                if self.config.nodes.contains(&listed)
                    && self.config.kinds_for(c.name, &self.restart).contains(&kind)
                    && !restarting.contains(&i)
                    && matches!(c.child.try_wait(), Ok(None))
                {
                    candidates.push(i);
                }
            }
            if candidates.is_empty() {
                tracing::warn!("a {} is due, but no listed node that can take it runs: skipped", kind.name().to_lowercase());
                return Ok(());
            }
            let c = &children[candidates[self.rng.random_range(0..candidates.len())]];
            (c.name.as_str(), c.child.id())
        };
        let record =
            FaultRecord { number: self.injected.len() as u64 + 1, at_s: self.t0.elapsed().as_secs_f64(), node, pid, kind, stall_ms };
        self.announce(&record)?;
        match kind {
            // SAFETY: kill(2) on our own child, which has not been reaped (it was running above).
            FaultKind::Kill => unsafe {
                libc::kill(pid as i32, libc::SIGKILL);
            },
            // SAFETY: as above.
            FaultKind::Stall => unsafe {
                libc::kill(pid as i32, libc::SIGSTOP);
            },
            FaultKind::Estop => {
                self.estop.send_with(|m| {
                    m.engaged = 1;
                    m.reason = Name::new(&format!("injected fault {}", record.number));
                })?;
            }
        }
        if kind != FaultKind::Kill {
            self.stall = Some(Stall { kind, pid, node, until: Instant::now() + Duration::from_millis(stall_ms) });
        }
        self.injected.push(record);
        Ok(())
    }

    /// Logs, prints and publishes the fault, then gives the recorder time to write it down.
    fn announce(&mut self, f: &FaultRecord) -> Result<()> {
        let what = match f.kind {
            FaultKind::Kill => "kill -9".to_string(),
            FaultKind::Stall => format!("stall for {} ms", f.stall_ms),
            FaultKind::Estop => format!("e-stop for {} ms", f.stall_ms),
        };
        tracing::warn!(number = f.number, node = f.node, pid = f.pid, "injected fault: {what}");
        println!("  fault {}: {what} of {} (pid {})", f.number, f.node, f.pid);
        self.publisher.send_with(|m| {
            m.node = Name::new(f.node);
            m.pid = f.pid;
            m.kind = f.kind.code();
            m.stall_ms = f.stall_ms;
            m.number = f.number;
        })?;
        std::thread::sleep(ANNOUNCE);
        Ok(())
    }

    /// Continues the stalled node, or releases the injected e-stop, if any.
    pub fn resume(&mut self) -> Result<()> {
        let Some(s) = self.stall.take() else { return Ok(()) };
        match s.kind {
            FaultKind::Estop => {
                self.estop.send_with(|m| {
                    m.engaged = 0;
                    m.reason = Name::new("injected fault over");
                })?;
                tracing::info!("injected e-stop released");
            }
            _ => {
                // SAFETY: kill(2) on our own child; a child that died meanwhile is a zombie until
                // the launcher reaps it, so the pid is still its own.
                unsafe { libc::kill(s.pid as i32, libc::SIGCONT) };
                tracing::info!(node = s.node, pid = s.pid, "stalled node continued");
            }
        }
        Ok(())
    }
}

fn interval(rng: &mut ChaCha8Rng, c: &FaultsConfig) -> Duration {
    let [lo, hi] = c.interval_s;
    Duration::from_secs_f64(if hi > lo { rng.random_range(lo..=hi) } else { lo })
}
