//! The `bridge` node: `condex_bus::bridge` as a process. It forwards the `out` topics of
//! `config/bridge.toml` (or `--bridge FILE`) to zenoh and the allowed, authenticated
//! `into_cell` topics back, and logs what it forwarded and dropped every 10 s and at exit.

use super::{Housekeeping, NodeContext};
use anyhow::Result;
use condex_bus::bridge::{Bridge, BridgeConfig};
use condex_msgs::now_ns;
use iceoryx2::prelude::CallbackProgression;
use iceoryx2::waitset::WaitSetRunResult;
use std::time::Duration;

pub fn run(ctx: NodeContext, bridge_config: Option<&std::path::Path>) -> Result<()> {
    let config = BridgeConfig::load(bridge_config, &ctx.topics)?;
    let mut bridge = Bridge::open(&ctx.bus, &ctx.topics, &config)?;
    let mut housekeeping = Housekeeping::new(&ctx)?;
    tracing::info!(
        cell_id = %config.cell_id,
        "ready: {} topics out, {} into the cell{}, listening on {:?}",
        config.out.len(),
        config.into_cell.len(),
        if config.auth.is_some() { " (authenticated peers only)" } else { "" },
        config.listen
    );
    println!("condex node bridge ready");
    // Woken by any out topic's send; every 0.5 ms regardless, for what zenoh brought in and
    // for samples the rate limit held back.
    let listeners = config.out.iter().map(|o| ctx.bus.listener(&o.topic)).collect::<Result<Vec<_>, _>>()?;
    let waitset = ctx.bus.waitset()?;
    let _guards = listeners.iter().map(|l| waitset.attach_notification(l)).collect::<Result<Vec<_>, _>>().map_err(|e| anyhow::anyhow!("attaching the bridge's topics to a WaitSet: {e:?}"))?;
    let mut next_report = now_ns() + 10_000_000_000;
    let report = |bridge: &Bridge| {
        for (topic, c) in bridge.counts() {
            tracing::info!(topic, forwarded = c.forwarded, dropped = c.dropped, "bridge counts");
        }
    };
    while !ctx.bus.termination_requested() {
        let now = now_ns();
        housekeeping.tick(&ctx.bus, now)?;
        if !bridge.poll(now)? {
            match waitset.wait_and_process_once_with_timeout(|_| CallbackProgression::Stop, Duration::from_micros(500)) {
                Ok(WaitSetRunResult::TerminationRequest | WaitSetRunResult::Interrupt) => break,
                Ok(_) => {}
                Err(e) => anyhow::bail!("waiting for the bridge's topics: {e:?}"),
            }
            for l in &listeners {
                let _ = l.try_wait(|_| {});
            }
        }
        if now > next_report {
            report(&bridge);
            next_report = now + 10_000_000_000;
        }
    }
    report(&bridge);
    tracing::info!("stopping");
    Ok(())
}
