//! The `bridge` node: `condex_bus::bridge` as a process. It forwards the `out` topics of
//! `config/bridge.toml` (or `--bridge FILE`) to zenoh and the allowed, authenticated
//! `into_cell` topics back, and logs what it forwarded and dropped every 10 s and at exit.

use super::{Housekeeping, NodeContext};
use anyhow::Result;
use condex_bus::bridge::{Bridge, BridgeConfig};
use condex_msgs::now_ns;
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
            std::thread::sleep(Duration::from_micros(500));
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
