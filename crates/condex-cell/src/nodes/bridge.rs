//! The `bridge` node: `condex_bus::bridge` as a process. It forwards the `out` topics of
//! `config/bridge.toml` (or `--bridge FILE`) to zenoh and the allowed, authenticated
//! `into_cell` topics back, and logs what it forwarded and dropped every 10 s and at exit.

use super::NodeContext;
use crate::runner::{Flow, Node, Pace, Telemetry, Tick};
use anyhow::Result;
use condex_bus::TopicListener;
use condex_bus::bridge::{Bridge, BridgeConfig};
use condex_msgs::now_ns;
use iceoryx2::prelude::CallbackProgression;
use iceoryx2::waitset::WaitSetRunResult;
use std::time::Duration;

pub struct BridgeNode {
    bridge: Bridge,
    listeners: Vec<TopicListener>,
    waitset: condex_bus::WaitSet,
    next_report_ns: u64,
}

impl BridgeNode {
    fn report(&self) {
        for (topic, c) in self.bridge.counts() {
            tracing::info!(topic, forwarded = c.forwarded, dropped = c.dropped, over_rate = c.over_rate, "bridge counts");
        }
    }
}

impl Node for BridgeNode {
    const NAME: crate::NodeName = crate::NodeName::Bridge;

    fn open(ctx: &NodeContext) -> Result<Option<Self>> {
        let config = BridgeConfig::load(ctx.bridge_config.as_deref(), &ctx.topics)?;
        let bridge = Bridge::open(&ctx.bus, &ctx.topics, &config)?;
        tracing::info!(
            cell_id = %config.cell_id,
            "{} topics out, {} into the cell{}, listening on {:?}",
            config.out.len(),
            config.into_cell.len(),
            if config.auth.is_some() { " (authenticated peers only)" } else { "" },
            config.listen
        );
        let listeners = config.out.iter().map(|o| ctx.bus.listener(&o.topic)).collect::<Result<Vec<_>, _>>()?;
        Ok(Some(Self { bridge, listeners, waitset: ctx.bus.waitset()?, next_report_ns: now_ns() + 10_000_000_000 }))
    }

    fn pace(&self) -> Pace {
        Pace::SelfPaced
    }

    /// Forwards for up to 100 ms: woken by any out topic's send; every 0.5 ms regardless, for
    /// what zenoh brought in and for samples the rate limit held back.
    fn step(&mut self, ctx: &NodeContext, tick: Tick, _telemetry: &mut Telemetry) -> Result<Flow> {
        let guards = self.listeners.iter().map(|l| self.waitset.attach_notification(l)).collect::<Result<Vec<_>, _>>();
        let _guards = guards.map_err(|e| anyhow::anyhow!("attaching the bridge's topics to a WaitSet: {e:?}"))?;
        let until = tick.deadline_ns + 100_000_000;
        loop {
            let now = now_ns();
            if now >= until {
                break;
            }
            if !self.bridge.poll(now)? {
                if self.listeners.is_empty() {
                    // Nothing goes out (a bridge that only takes commands in): no topic to
                    // wake on, only zenoh's to poll.
                    if ctx.bus.termination_requested() {
                        return Ok(Flow::Stop);
                    }
                    std::thread::sleep(Duration::from_micros(500));
                    continue;
                }
                match self.waitset.wait_and_process_once_with_timeout(|_| CallbackProgression::Stop, Duration::from_micros(500)) {
                    Ok(WaitSetRunResult::TerminationRequest) => return Ok(Flow::Stop),
                    // SIGINT/SIGTERM interrupt the wait (taken now), and so does another signal (a
                    // stop and continue), after which the node goes on.
                    Ok(WaitSetRunResult::Interrupt) if ctx.bus.termination_requested() => return Ok(Flow::Stop),
                    Ok(_) => {}
                    Err(e) => anyhow::bail!("waiting for the bridge's topics: {e:?}"),
                }
                for l in &self.listeners {
                    let _ = l.try_wait(|_| {});
                }
            }
        }
        if tick.deadline_ns > self.next_report_ns {
            self.report();
            self.next_report_ns = tick.deadline_ns + 10_000_000_000;
        }
        Ok(Flow::Continue)
    }

    fn stop(&mut self, _ctx: &NodeContext, _telemetry: &Telemetry) -> Result<()> {
        self.report();
        tracing::info!("stopping");
        Ok(())
    }
}
