//! The simulated hardware backend: a position-controlled Panda whose TCP carries the gripper
//! of the rapier cell world, and the depth camera over the table ([`hardware`]), stepped at
//! 1 kHz by the cell's `sim-hw` node; and the clients the cell's nodes hold as their
//! [`condex_hw::Arm`], [`condex_hw::Gripper`] and [`condex_hw::Camera`] ([`bus`]), which reach
//! that node over the `hw/*` topics of the bus, as a driver process of a real device would be
//! reached.
//!
//! Picked by `arm = "sim"`, `gripper = "sim"` and `camera = "sim"` in the `[hardware]` section
//! of the cell config.

pub mod bus;
pub mod hardware;

pub use bus::{BusArm, BusCamera, BusGripper};
pub use hardware::{SIM_DEPTH_UNIT_M, SimCamera, SimCommand, SimHardware};
