//! `condex node <name>`: each node of the cell as its own OS process, run by
//! [`crate::runner::run`] through the one node lifecycle.

pub mod arm_control;
pub mod bridge;
pub mod camera_ingest;
pub mod grasp_planner;
pub mod recorder;
pub mod ros2;
pub mod sim_hw;
pub mod trajectory;

use crate::config::CellConfig;
use crate::runner;
use anyhow::Result;
use condex_bus::{Bus, Topics};
use condex_motion::Robot;
use condex_sim::SimConfig;
use serde::{Deserialize, Serialize};
use std::path::PathBuf;

/// The nodes of the cell.
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "kebab-case")]
pub enum NodeName {
    SimHw,
    CameraIngest,
    GraspPlanner,
    ArmControl,
    Trajectory,
    /// MCAP recording of the cell's topics (`condex cell up` starts it unless `--no-record`).
    Recorder,
    /// The zenoh bridge to remote machines (`cell up` starts it in the planner's place with
    /// `--remote-planner`).
    Bridge,
    /// The cell on a lab's ROS 2 system over rmw_zenoh (`[ros2]`): joint states, TF, depth,
    /// grasp markers and outcomes out.
    Ros2,
}

impl NodeName {
    /// The nodes `condex cell up` starts (each in `launcher.order`).
    pub const CELL: [NodeName; 6] =
        [NodeName::SimHw, NodeName::CameraIngest, NodeName::GraspPlanner, NodeName::ArmControl, NodeName::Trajectory, NodeName::Recorder];

    pub fn as_str(self) -> &'static str {
        match self {
            NodeName::SimHw => "sim-hw",
            NodeName::CameraIngest => "camera-ingest",
            NodeName::GraspPlanner => "grasp-planner",
            NodeName::ArmControl => "arm-control",
            NodeName::Trajectory => "trajectory",
            NodeName::Recorder => "recorder",
            NodeName::Bridge => "bridge",
            NodeName::Ros2 => "ros2",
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
    /// The simulation config of `hardware.sim_config`: the hand's geometry, and the world
    /// of the simulated devices.
    pub sim: SimConfig,
    /// The arm's model (`robot.model`): kinematics and limits.
    pub robot: Robot,
    /// `--bridge` and `--record`.
    pub bridge_config: Option<PathBuf>,
    pub record: Option<PathBuf>,
}

impl NodeContext {
    /// The frame of arm messages (the robot's base link, e.g. `fr3_link0`).
    pub fn base_frame(&self) -> &str {
        self.robot.frame_names().0
    }

    /// The frame of gripper messages (the hand's link, e.g. `fr3_hand`).
    pub fn hand_frame(&self) -> &'static str {
        self.config.robot.model.hand_frame()
    }

    pub fn open(a: &NodeArgs) -> Result<Self> {
        let mut config = CellConfig::load(a.config.as_deref())?;
        if let Some(ns) = &a.namespace {
            config.bus.namespace = ns.clone();
            config.validate()?;
        }
        let topics = Topics::load(a.topics.as_deref())?;
        let sim = config.hardware.load_sim_config()?;
        let bus = Bus::open(a.name.as_str(), &config.bus.namespace)?;
        let robot = config.robot.model.robot();
        Ok(Self { config, topics, bus, sim, robot, bridge_config: a.bridge.clone(), record: a.record.clone() })
    }
}

/// Runs the node `a.name` until SIGINT/SIGTERM (or its own end).
pub fn run(a: &NodeArgs) -> Result<()> {
    let ctx = NodeContext::open(a)?;
    tracing::info!(namespace = %ctx.config.bus.namespace, "starting node {}", a.name.as_str());
    match a.name {
        NodeName::SimHw => runner::run::<sim_hw::SimHw>(ctx),
        NodeName::CameraIngest => runner::run::<camera_ingest::CameraIngest>(ctx),
        NodeName::GraspPlanner => runner::run::<grasp_planner::GraspPlanner>(ctx),
        NodeName::ArmControl => runner::run::<arm_control::ArmControl>(ctx),
        NodeName::Trajectory => runner::run::<trajectory::Trajectory>(ctx),
        NodeName::Bridge => runner::run::<bridge::BridgeNode>(ctx),
        NodeName::Recorder => runner::run::<recorder::RecorderNode>(ctx),
        NodeName::Ros2 => runner::run::<ros2::Ros2Node>(ctx),
    }
}
