//! `condex node <name>`: each node of the cell as its own OS process.
//!
//! | node | in | out |
//! | --- | --- | --- |
//! | `sim-hw` | hardware joint/gripper commands | joint/gripper state at 1 kHz, raw depth at 30 Hz |
//! | `camera-ingest` | raw depth frames | metric `DepthFrame`s (holes filled, validated) |
//! | `grasp-planner` | `DepthFrame`, `GraspOutcome`, `ArmState` | `GraspCommand` (ConDex online adaptation, or DexNet) |
//! | `arm-control` | setpoint chunks, gripper commands, e-stop | hardware commands at 1 kHz, `ArmState`, `GripperState`, `GraspOutcome` |
//! | `trajectory` | `GraspCommand`, `ArmState` | setpoint chunks (ruckig), gripper commands |
//! | `recorder` | the topics of `recorder.topics` | an MCAP file (Foxglove-viewable; `condex record info`) |
//! | `bridge` | the `out` topics of config/bridge.toml; zenoh | the same on zenoh; allowed, authenticated zenoh commands into the cell |
//!
//! Every node sends a 1 Hz heartbeat, looks for dead peers once a second (and says so in
//! its log), and stops cleanly on SIGINT/SIGTERM.

pub mod arm_control;
pub mod bridge;
pub mod camera_ingest;
pub mod grasp_planner;
pub mod recorder;
pub mod sim_hw;
pub mod trajectory;

use crate::cell_config::CellConfig;
use anyhow::Result;
use condex_bus::{Bus, Publisher, Topics};
use condex_msgs::Heartbeat;
use std::path::PathBuf;

#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum NodeName {
    SimHw,
    CameraIngest,
    GraspPlanner,
    ArmControl,
    Trajectory,
    /// MCAP recording of the cell's topics (`condex cell up` starts it unless `--no-record`).
    Recorder,
    /// Not part of `cell up` (yet): the zenoh bridge to remote machines.
    Bridge,
}

impl NodeName {
    /// The nodes of the cell (`condex cell up` starts each).
    pub const ALL: [NodeName; 6] = [NodeName::SimHw, NodeName::CameraIngest, NodeName::GraspPlanner, NodeName::ArmControl, NodeName::Trajectory, NodeName::Recorder];

    pub fn parse(name: &str) -> Option<Self> {
        Self::ALL.into_iter().find(|n| n.as_str() == name)
    }

    pub fn as_str(self) -> &'static str {
        match self {
            NodeName::SimHw => "sim-hw",
            NodeName::CameraIngest => "camera-ingest",
            NodeName::GraspPlanner => "grasp-planner",
            NodeName::ArmControl => "arm-control",
            NodeName::Trajectory => "trajectory",
            NodeName::Recorder => "recorder",
            NodeName::Bridge => "bridge",
        }
    }
}

#[derive(clap::Args)]
pub struct NodeArgs {
    pub name: NodeName,
    /// Cell config (default: the embedded config/cell.toml).
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Topics file (default: the embedded config/topics.toml).
    #[arg(long)]
    pub topics: Option<PathBuf>,
    /// Overrides bus.namespace (isolates a cell, e.g. per test).
    #[arg(long)]
    pub namespace: Option<String>,
    /// The bridge node's config (default: the embedded config/bridge.toml).
    #[arg(long)]
    pub bridge: Option<PathBuf>,
    /// The recorder node's output file (default: <logs_dir>/<namespace>.mcap).
    #[arg(long)]
    pub record: Option<PathBuf>,
}

/// What every node loads at start.
pub struct NodeContext {
    pub config: CellConfig,
    pub topics: Topics,
    pub bus: Bus,
}

impl NodeContext {
    pub fn open(a: &NodeArgs) -> Result<Self> {
        let mut config = CellConfig::load(a.config.as_deref())?;
        if let Some(ns) = &a.namespace {
            config.bus.namespace = ns.clone();
            config.validate()?;
        }
        let topics = Topics::load(a.topics.as_deref())?;
        let bus = Bus::open(a.name.as_str(), &config.bus.namespace)?;
        Ok(Self { config, topics, bus })
    }
}

/// The 1 Hz chores: heartbeat and dead-peer detection.
pub struct Housekeeping {
    heartbeat: Publisher<Heartbeat>,
    node: String,
    next_ns: u64,
}

impl Housekeeping {
    pub fn new(ctx: &NodeContext) -> Result<Self> {
        Ok(Self { heartbeat: ctx.bus.publisher(&ctx.topics.heartbeat, "")?, node: ctx.bus.name().to_string(), next_ns: 0 })
    }

    /// Cheap unless a second has passed since the last call that did the chores.
    pub fn tick(&mut self, bus: &Bus, now_ns: u64) -> Result<()> {
        if now_ns < self.next_ns {
            return Ok(());
        }
        self.next_ns = now_ns + 1_000_000_000;
        let node = condex_msgs::Name::new(&self.node);
        self.heartbeat.send_with(|m| {
            m.node = node;
            m.pid = std::process::id();
        })?;
        bus.reap_dead_peers();
        Ok(())
    }
}

pub fn run(a: &NodeArgs) -> Result<()> {
    let ctx = NodeContext::open(a)?;
    tracing::info!(namespace = %ctx.config.bus.namespace, "starting node {}", a.name.as_str());
    match a.name {
        NodeName::SimHw => sim_hw::run(ctx),
        NodeName::CameraIngest => camera_ingest::run(ctx),
        NodeName::GraspPlanner => grasp_planner::run(ctx),
        NodeName::ArmControl => arm_control::run(ctx),
        NodeName::Trajectory => trajectory::run(ctx),
        NodeName::Bridge => bridge::run(ctx, a.bridge.as_deref()),
        NodeName::Recorder => recorder::run(ctx, a.record.as_deref()),
    }
}

/// The message phase code of a motion phase.
pub fn phase_code(p: condex_motion::Phase) -> u32 {
    use condex_motion::Phase as M;
    use condex_msgs::Phase as W;
    match p {
        M::ToPregrasp => W::ToPregrasp,
        M::Approach => W::Approach,
        M::Close => W::Close,
        M::Lift => W::Lift,
        M::Place => W::Place,
        M::Open => W::Open,
        M::Home => W::Home,
    }
    .code()
}

/// Moves the calling (control-loop) thread to SCHED_FIFO `priority`, if allowed and asked.
pub fn realtime(priority: i32) {
    if priority == 0 {
        return;
    }
    match condex_hw::rt::try_realtime_priority(priority) {
        Ok(()) => tracing::info!("control loop at SCHED_FIFO priority {priority}"),
        Err(e) => tracing::warn!("control loop at normal priority (SCHED_FIFO {priority} refused: {e}); expect more jitter under load"),
    }
}
