//! The robot cell's runtime: each node of the cell as an adaptor between the bus and a
//! library (the planner, the control loop, the hardware backends, the recorder), one node
//! lifecycle and its runner ([`runner`]: open, step at the node's pace, stop; heartbeats,
//! readiness on the bus, termination, telemetry failures), the cell config
//! ([`config::CellConfig`], whose `[hardware]` section picks each device's backend, turned
//! into devices by [`hardware`] alone), the launcher (`condex cell up`: preflight, start,
//! supervise, shutdown; [`faults`]: the faults a soak injects), `condex record check` ([`check`]: the
//! safety limits verified from a recording alone), the operator's `cell new-object` and hardware-in-the-loop replay.
//!
//! | node | in | out |
//! | --- | --- | --- |
//! | `sim-hw` | hardware joint/gripper commands | joint/gripper state at 1 kHz, raw depth at 30 Hz |
//! | `camera-ingest` | raw depth frames | metric `DepthFrame`s (holes filled, validated) |
//! | `grasp-planner` | `DepthFrame`, `GraspOutcome`, `ArmState` | `GraspCommand` (ConDex online adaptation, or DexNet, or IGML) |
//! | `arm-control` | setpoint chunks, gripper commands, e-stop | hardware commands at 1 kHz, `ArmState`, `GripperState`, `GraspOutcome` |
//! | `trajectory` | `GraspCommand`, `ArmState` | setpoint chunks (ruckig), gripper commands |
//! | `recorder` | the topics of `recorder.topics` | an MCAP file (Foxglove-viewable; `condex record info`) |
//! | `bridge` | the `out` topics of config/bridge.toml; zenoh | the same on zenoh; allowed, authenticated zenoh commands into the cell |
//! | `ros2` | `ArmState`, `DepthFrame`, `GraspCandidates`, `GraspOutcome` | ROS 2 over rmw_zenoh (`[ros2]`): joint states, TF, depth image and camera info, markers, outcomes |
//!
//! Every node sends a 1 Hz heartbeat (the first one says it is ready), looks for dead peers
//! once a second (and says so in its log), and stops cleanly on SIGINT/SIGTERM.
//!
//! This is the application layer: its errors are `anyhow` chains with the context a user
//! needs (the file, the field, the node), reported by the `condex` binary.

pub mod capture;
pub mod check;
pub mod config;
pub mod faults;
pub mod hardware;
pub mod launcher;
pub mod nodes;
pub mod operator;
pub mod process;
pub mod replay;
pub mod resources;
pub mod ros2;
pub mod runner;

pub use config::CellConfig;
pub use nodes::{NodeArgs, NodeContext, NodeName};
