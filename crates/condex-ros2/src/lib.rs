//! ROS 2 without ROS: the cell speaks ROS 2's own wire format over zenoh, as the rmw_zenoh
//! middleware of ROS 2 Jazzy (rmw_zenoh_cpp 0.2) does, so a lab's ROS 2 drivers, RViz, rosbag2
//! and the `ros2` tools see condex's topics and condex takes theirs. No ROS installation, no
//! DDS, no C++.
//!
//! - [`cdr`]: the CDR codec, bounded by the payload it reads.
//! - [`idl`]: the carried `.msg` definitions and their RIHS01 type hashes.
//! - [`msgs`]: the message types, field for field.
//! - [`graph`]: data keys, liveliness tokens, QoS strings, GIDs and attachments.
//! - `node` (the default feature `node`): a node on a zenoh session, with publishers and
//!   subscriptions.
//!
//! docs/ros2.md says what is covered and what is not.

pub mod cdr;
pub mod graph;
pub mod idl;
pub mod msgs;
#[cfg(feature = "node")]
pub mod node;

pub use graph::{Durability, History, NodeInfo, Qos, Reliability};
pub use msgs::RosMessage;
#[cfg(feature = "node")]
pub use node::{Connection, Mode, Received, RosError, RosNode, RosPublisher, RosSubscriber, SubscriptionCounts};
