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
    /// The node's index among the launcher's children.
    index: usize,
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
    /// Times the launcher reset arm-control after a fault that followed an injected one.
    pub soak_resets: u64,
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
            soak_resets: 0,
        })
    }

    /// Ends a stall or an e-stop whose time is up, and injects the next fault when it is due.
    /// No fault is injected while a node waits for its restart (`restarting`: their indices;
    /// the launcher waits for a restarted node, and a stall would outlast its time). The draws
    /// (the kind, the time, the node among those listed for the kind) do not depend on what
    /// runs, so a seed gives the same faults in the same order: one due to a node that does not
    /// run is skipped and said.
    pub fn step(&mut self, children: &mut [NodeChild], restarting: &[usize]) -> Result<()> {
        if self.stall.as_ref().is_some_and(|s| Instant::now() >= s.until) {
            self.resume(children)?;
        }
        if self.stall.is_some() || !restarting.is_empty() || Instant::now() < self.next_at {
            return Ok(());
        }
        self.next_at = Instant::now() + interval(&mut self.rng, &self.config);
        let kind = self.config.kinds[self.rng.random_range(0..self.config.kinds.len())];
        let [lo, hi] = self.config.stall_ms;
        let stall_ms = match kind {
            FaultKind::Kill => 0,
            FaultKind::Stall | FaultKind::Estop => self.rng.random_range(lo..=hi),
        };
        let target = match kind {
            FaultKind::Estop => NodeName::ArmControl,
            _ => {
                let listed: Vec<NodeName> =
                    self.config.nodes.iter().copied().filter(|n| self.config.kinds_for(*n, &self.restart).contains(&kind)).collect();
                if listed.is_empty() {
                    return Ok(());
                }
                listed[self.rng.random_range(0..listed.len())]
            }
        };
        // The bridge that stands in for a remote planner takes the planner's faults.
        let mut running = None;
        for (i, c) in children.iter_mut().enumerate() {
            if (c.name == target || (target == NodeName::GraspPlanner && c.name == NodeName::Bridge))
                && matches!(c.child.try_wait(), Ok(None))
            {
                running = Some((i, &*c));
                break;
            }
        }
        let Some((index, c)) = running else {
            tracing::warn!("a {} of {} is due, but it does not run: skipped", kind.name().to_lowercase(), target.as_str());
            return Ok(());
        };
        let (node, pid) = (c.name.as_str(), c.child.id());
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
            self.stall = Some(Stall { kind, index, pid, node, until: Instant::now() + Duration::from_millis(stall_ms) });
        }
        self.injected.push(record);
        Ok(())
    }

    /// The number of the newest fault injected within `window_s` before `now_s` (the
    /// launcher's clock), if any.
    pub fn within(&self, now_s: f64, window_s: f64) -> Option<u64> {
        self.injected.last().filter(|f| now_s - f.at_s <= window_s + f.stall_ms as f64 * 1e-3).map(|f| f.number)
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
    pub fn resume(&mut self, children: &mut [NodeChild]) -> Result<()> {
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
                // Only the same, unreaped child: a stalled node killed meanwhile (and reaped by
                // the launcher) has given its pid back.
                let same = children.get_mut(s.index).is_some_and(|c| c.child.id() == s.pid && matches!(c.child.try_wait(), Ok(None)));
                if same {
                    // SAFETY: kill(2) on our own child, alive and not reaped (checked above).
                    unsafe { libc::kill(s.pid as i32, libc::SIGCONT) };
                    tracing::info!(node = s.node, pid = s.pid, "stalled node continued");
                } else {
                    tracing::warn!(node = s.node, pid = s.pid, "the stalled node exited meanwhile: nothing to continue");
                }
            }
        }
        Ok(())
    }
}

fn interval(rng: &mut ChaCha8Rng, c: &FaultsConfig) -> Duration {
    let [lo, hi] = c.interval_s;
    Duration::from_secs_f64(if hi > lo { rng.random_range(lo..=hi) } else { lo })
}
