//! `condex cell new-object`: the operator tells a running cell's planner that a new object is
//! on the table, so its grasps start a new context (`grasp_planner.context_rule`).

use crate::config::CellConfig;
use anyhow::{Context, Result, bail};
use condex_bus::{Bus, Topics};
use condex_msgs::{Name, NewObject};
use std::path::PathBuf;

#[derive(clap::Args)]
pub struct NewObjectArgs {
    /// The cell config the cell runs with (its bus namespace; default: the embedded one).
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Topics file (default: the embedded config/topics.toml).
    #[arg(long)]
    pub topics: Option<PathBuf>,
    /// Overrides bus.namespace.
    #[arg(long)]
    pub namespace: Option<String>,
    /// Who says so (recorded with the message).
    #[arg(long, default_value = "operator")]
    pub reason: String,
}

/// Publishes one [`NewObject`] to the cell's planner; an error when no planner runs there.
pub fn new_object(a: &NewObjectArgs) -> Result<()> {
    let config = CellConfig::load(a.config.as_deref())?;
    let namespace = a.namespace.clone().unwrap_or(config.bus.namespace);
    let topics = Topics::load(a.topics.as_deref())?;
    if a.reason.is_empty() || a.reason.len() > 32 {
        bail!("--reason {:?}: give 1 to 32 bytes", a.reason);
    }
    let reason = Name::new(&a.reason);
    let bus = Bus::open("operator", &namespace)?;
    let peers = bus.live_peers();
    if !peers.iter().any(|p| p.rsplit('/').next() == Some("grasp-planner")) {
        bail!(
            "no grasp planner runs in namespace {namespace:?} (running: {}): start the cell first (`condex cell up`), or give its --namespace",
            if peers.is_empty() { "nothing".to_string() } else { peers.join(", ") }
        );
    }
    let mut publisher = bus.publisher::<NewObject>(&topics.new_object, "")?;
    publisher.send_with(|m| m.reason = reason).with_context(|| format!("publishing on {:?}", topics.new_object))?;
    // The message lives in this process's shared memory until the planner takes it, which it
    // looks for at least every 50 ms: stay that long, and then some.
    std::thread::sleep(std::time::Duration::from_millis(500));
    println!("told the grasp planner in namespace {namespace:?}: a new object is on the table (its grasps start a new context)");
    Ok(())
}
