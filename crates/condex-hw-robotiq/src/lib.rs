//! The Robotiq 2F-85 and 2F-140 adaptive grippers behind the `condex-hw` [`condex_hw::Gripper`]
//! trait, over Modbus RTU through `tokio-modbus`: on a serial port (115200 8N1, a USB-RS485
//! adapter) or as RTU frames over TCP (a gateway, a robot controller's RS485 tunnel).
//!
//! - [`registers`]: the manual's register map (commands at 0x03E8, status at 0x07D0: rACT,
//!   rGTO, rPR, rSP, rFR; gACT, gGTO, gSTA, gOBJ, gFLT, gPR, gPO, gCU), pure encoding.
//! - [`model`]: the 2F-85 and 2F-140 ranges, and the [`model::Calibration`] that maps widths
//!   in meters to position counts through the fully-open and fully-closed counts the gripper
//!   reports.
//! - [`link`]: the RTU link, every transaction with a deadline and its failure named.
//! - [`gripper`]: [`RobotiqGripper`], activated at start, its link on a worker thread so the
//!   1 kHz loop never waits on the line; "object detected" is gOBJ, a fault is gFLT by name.
//! - [`check`]: what `condex hw check robotiq` measures (the calibration counts, the speed,
//!   the transaction time).

pub mod check;
pub mod gripper;
pub mod link;
pub mod model;
pub mod registers;

pub use gripper::{Options, RobotiqGripper};
pub use link::Port;
pub use model::{Calibration, Model};
