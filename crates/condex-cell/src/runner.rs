//! One lifecycle for every node of the cell, and the runner that drives it.
//!
//! A node is opened (everything up to ready: its config checked, its hardware answering, its
//! model loaded), then stepped at its [`Pace`] until SIGINT/SIGTERM or until it says
//! [`Flow::Stop`], then stopped (it says what it did). The runner owns what every node
//! shares:
//! - the pace: a [`Ticker`] (absolute deadlines) for fixed-rate nodes, with the node's
//!   real-time priority; a device-paced node (arm-control on a robot that streams its state)
//!   waits for the device inside `step`, steps back to back; a self-paced node waits for its
//!   own inputs inside `step`;
//! - readiness, as a message on the bus: the node's first heartbeat, sent as soon as it is
//!   open, says [`NodeState::Running`] (the launcher waits for it), then one a second;
//! - dead-peer reaping, once a second, on a thread of its own;
//! - termination: SIGINT/SIGTERM end the loop between steps;
//! - telemetry failures ([`Telemetry`]): a message that could not be published is logged
//!   and counted, never a reason to stop a node, and the count is in its last log line.

use crate::nodes::{NodeContext, NodeName};
use anyhow::Result;
use condex_bus::Publisher;
use condex_hw::rt::Ticker;
use condex_msgs::{Heartbeat, NodeState, now_ns};

/// How the runner calls [`Node::step`].
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Pace {
    /// At the deadlines of a [`Ticker`] of `period_s` (sleep, then spin for the last
    /// `spin_us`), the thread at SCHED_FIFO `realtime_priority` (0: normal scheduling).
    Fixed { period_s: f64, spin_us: u64, late: Late, realtime_priority: i32 },
    /// `step` waits for the node's own inputs (for at most about 100 ms) and returns.
    SelfPaced,
    /// `step` waits for a device that sends its state every cycle (a robot's 1 kHz state
    /// stream) and answers it: the steps run back to back, the thread at SCHED_FIFO
    /// `realtime_priority`, and the device's clock is the loop's. Missed cycles are the
    /// device's to count.
    Device { realtime_priority: i32 },
}

/// What a fixed-rate loop does with deadlines it missed.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Late {
    /// Run them back to back (a simulator whose time must keep up with the wall clock).
    CatchUp,
    /// Skip them (a loop commanding hardware takes the newest command each cycle; a burst
    /// would be a jump in real time). Skipped cycles are counted in [`Tick::overruns`].
    Skip,
}

/// One step's time.
#[derive(Clone, Copy, Debug)]
pub struct Tick {
    /// The deadline this step runs for (fixed pace), or the time the step began (self-paced).
    pub deadline_ns: u64,
    /// How late after the deadline the step began (0 when self-paced).
    pub late_ns: u64,
    /// Steps so far, this one included.
    pub cycle: u64,
    /// Deadlines skipped so far (fixed pace, [`Late::Skip`]).
    pub overruns: u64,
}

/// Whether the node goes on.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Flow {
    Continue,
    Stop,
}

/// A node of the cell.
pub trait Node: Sized {
    const NAME: NodeName;
    /// Everything up to ready. `Ok(None)`: asked to stop while opening.
    fn open(ctx: &NodeContext) -> Result<Option<Self>>;
    fn pace(&self) -> Pace;
    /// One step. An error stops the node (and is its exit's reason).
    fn step(&mut self, ctx: &NodeContext, tick: Tick, telemetry: &mut Telemetry) -> Result<Flow>;
    /// After the last step, whatever ended the loop: finish files, join threads, log totals.
    fn stop(&mut self, _ctx: &NodeContext, _telemetry: &Telemetry) -> Result<()> {
        Ok(())
    }
}

/// Counts and logs the messages a node could not publish.
#[derive(Debug, Default)]
pub struct Telemetry {
    /// Publishes that failed.
    pub failures: u64,
}

impl Telemetry {
    /// A publish's result: a failure is logged (the first five, then at each power of two)
    /// and counted.
    pub fn check<E: std::fmt::Display>(&mut self, what: &str, result: Result<(), E>) {
        if let Err(e) = result {
            self.failures += 1;
            if self.failures <= 5 || self.failures.is_power_of_two() {
                tracing::warn!(failures = self.failures, "{what}: {e}");
            }
        }
    }
}

/// The once-a-second chores: the heartbeat (with the node's state), in the node's loop, and
/// dead-peer reaping, on a thread of its own at normal priority (it is spawned before the
/// loop's thread goes real-time), so a killed peer's cleanup never stalls a 1 kHz loop.
struct Housekeeping {
    heartbeat: Publisher<Heartbeat>,
    node: condex_msgs::Name,
    state: NodeState,
    next_ns: u64,
    reaper: Option<(std::sync::Arc<std::sync::atomic::AtomicBool>, std::thread::JoinHandle<()>)>,
}

impl Housekeeping {
    fn new(ctx: &NodeContext) -> Result<Self> {
        let stop = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
        let (reaper, stop_reaping) = (ctx.bus.reaper(), stop.clone());
        let thread = std::thread::Builder::new().name("reaper".into()).spawn(move || {
            while !stop_reaping.load(std::sync::atomic::Ordering::Relaxed) {
                reaper.reap();
                for _ in 0..20 {
                    if stop_reaping.load(std::sync::atomic::Ordering::Relaxed) {
                        return;
                    }
                    std::thread::sleep(std::time::Duration::from_millis(50));
                }
            }
        })?;
        Ok(Self {
            heartbeat: ctx.bus.publisher(&ctx.topics.heartbeat, "")?,
            node: condex_msgs::Name::new(ctx.bus.name()),
            state: NodeState::Starting,
            next_ns: 0,
            reaper: Some((stop, thread)),
        })
    }

    /// Says `state` now, and from now on.
    fn announce(&mut self, state: NodeState, telemetry: &mut Telemetry) {
        self.state = state;
        self.next_ns = 0;
        self.tick(now_ns(), telemetry);
    }

    /// Cheap unless a second has passed since the last call that did the chores.
    fn tick(&mut self, now_ns: u64, telemetry: &mut Telemetry) {
        if now_ns < self.next_ns {
            return;
        }
        self.next_ns = now_ns + 1_000_000_000;
        let (node, state) = (self.node, self.state.code());
        let sent = self.heartbeat.send_with(|m| {
            m.node = node;
            m.pid = std::process::id();
            m.state = state;
        });
        telemetry.check("heartbeat", sent);
    }
}

impl Drop for Housekeeping {
    fn drop(&mut self) {
        if let Some((stop, thread)) = self.reaper.take() {
            stop.store(true, std::sync::atomic::Ordering::Relaxed);
            let _ = thread.join();
        }
    }
}

/// Moves the calling thread to SCHED_FIFO `priority`, if allowed and asked.
pub fn realtime(priority: i32) {
    if priority == 0 {
        return;
    }
    match condex_hw::rt::try_realtime_priority(priority) {
        Ok(()) => tracing::info!("at SCHED_FIFO priority {priority}"),
        Err(e) => tracing::warn!("at normal priority (SCHED_FIFO {priority} refused: {e}); expect more jitter under load"),
    }
}

/// Puts the calling thread at niceness `nice` (config field `field`) and says so, or says
/// which niceness it keeps and why; `thread` names it in the log line ("" for a node's main
/// thread).
pub fn set_nice(thread: &str, nice: i32, field: &str) {
    match condex_hw::rt::set_nice(nice) {
        Ok(()) => tracing::info!("{thread}at nice {nice} (field `{field}`)"),
        Err(e) => tracing::warn!("{thread}at nice {} (field `{field}` asks for {nice}: {e})", condex_hw::rt::nice()),
    }
}

/// Opens node `N`, says it is ready, steps it until SIGINT/SIGTERM or its own end, stops it.
pub fn run<N: Node>(ctx: NodeContext) -> Result<()> {
    // Before the node starts any thread: they all inherit it.
    if let Some(&nice) = ctx.config.launcher.nice.get(&N::NAME) {
        set_nice("", nice, "launcher.nice");
    }
    let mut telemetry = Telemetry::default();
    let mut housekeeping = Housekeeping::new(&ctx)?;
    let Some(mut node) = N::open(&ctx)? else {
        tracing::info!("stopped while starting");
        return Ok(());
    };
    let pace = node.pace();
    if let Pace::Fixed { realtime_priority, .. } | Pace::Device { realtime_priority } = pace {
        realtime(realtime_priority);
    }
    housekeeping.announce(NodeState::Running, &mut telemetry);
    tracing::info!("ready");
    println!("condex node {} ready", N::NAME.as_str());
    let result = match pace {
        Pace::Fixed { period_s, spin_us, late, .. } => {
            let mut ticker = match late {
                Late::CatchUp => Ticker::new(period_s, spin_us),
                Late::Skip => Ticker::skipping(period_s, spin_us),
            };
            // SIGINT/SIGTERM are looked for about every 16 ms.
            let check_every = ((0.016 / period_s) as u64).max(1);
            let mut cycle = 0u64;
            loop {
                let (deadline_ns, late_ns) = ticker.wait();
                cycle += 1;
                if cycle.is_multiple_of(check_every) && ctx.bus.termination_requested() {
                    break Ok(());
                }
                let tick = Tick { deadline_ns, late_ns, cycle, overruns: ticker.overruns };
                match node.step(&ctx, tick, &mut telemetry) {
                    Ok(Flow::Continue) => {}
                    Ok(Flow::Stop) => break Ok(()),
                    Err(e) => break Err(e),
                }
                housekeeping.tick(deadline_ns, &mut telemetry);
            }
        }
        Pace::Device { .. } => {
            let mut cycle = 0u64;
            loop {
                cycle += 1;
                // SIGINT/SIGTERM are looked for every 16 steps (about 16 ms).
                if cycle.is_multiple_of(16) && ctx.bus.termination_requested() {
                    break Ok(());
                }
                let now = now_ns();
                match node.step(&ctx, Tick { deadline_ns: now, late_ns: 0, cycle, overruns: 0 }, &mut telemetry) {
                    Ok(Flow::Continue) => {}
                    Ok(Flow::Stop) => break Ok(()),
                    Err(e) => break Err(e),
                }
                housekeeping.tick(now, &mut telemetry);
            }
        }
        Pace::SelfPaced => {
            let mut cycle = 0u64;
            loop {
                if ctx.bus.termination_requested() {
                    break Ok(());
                }
                cycle += 1;
                let now = now_ns();
                match node.step(&ctx, Tick { deadline_ns: now, late_ns: 0, cycle, overruns: 0 }, &mut telemetry) {
                    Ok(Flow::Continue) => {}
                    Ok(Flow::Stop) => break Ok(()),
                    Err(e) => break Err(e),
                }
                housekeeping.tick(now_ns(), &mut telemetry);
            }
        }
    };
    housekeeping.announce(NodeState::Stopping, &mut telemetry);
    let stopped = node.stop(&ctx, &telemetry);
    if telemetry.failures > 0 {
        tracing::warn!("{} messages could not be published", telemetry.failures);
    }
    result.and(stopped)
}
