//! The cell's 1 kHz control loop as a library, generic over the [`condex_hw::Arm`] and
//! [`condex_hw::Gripper`] traits: the [`ArmController`] (limit enforcer as the last step,
//! setpoint watchdog, e-stop, tracking and silence faults, resets), the [`ArmLoop`] that runs
//! it against a backend and decides each grasp's outcome, the [`MotionLoop`] that hands whole
//! motions to an arm with a controller of its own ([`condex_hw::TrajectoryArm`]) and watches
//! them, and the trajectory streaming core
//! ([`stream::Motion`]: a planned motion as overlapping setpoint chunks).
//!
//! No transport and no clock of its own: the caller (the cell's `arm-control` and
//! `trajectory` nodes, or any other program) brings the messages and the ticks. Neither the
//! networks (candle) nor the physics engine (rapier) are in its dependencies, so a 1 kHz
//! process built on it links neither.

pub mod arm_loop;
pub mod controller;
pub mod device_clock;
pub mod motion_loop;
pub mod stream;

pub use arm_loop::{ArmControlConfig, ArmLoop, ControlError, Inputs, Outcome, Report, clamp_gripper, grasp_held};
pub use controller::{ArmController, CycleOutput, StallClock};
pub use device_clock::DeviceClock;
pub use motion_loop::{MotionLoop, MotionWatch};
