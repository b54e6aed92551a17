//! The hardware seam: the [`Arm`], [`Gripper`] and [`Camera`] traits the cell's nodes drive,
//! and the backends behind them. Today: the simulated hardware ([`sim::SimHardware`], run by
//! the `sim-hw` node) reached over the bus ([`bus_backend`]). A real Panda (libfranka) or a
//! RealSense driver implements the same traits later; nothing above this crate changes.
//!
//! Also the timing of the cell's fixed-rate loops ([`rt::Ticker`]: absolute deadlines, no
//! drift, sleep then spin for the last microseconds).

pub mod bus_backend;
pub mod rt;
pub mod sim;

use condex_motion::Joints;

#[derive(Debug, thiserror::Error)]
pub enum HwError {
    #[error("hardware bus: {0}")]
    Bus(#[from] condex_bus::BusError),
    #[error("{0}")]
    Other(String),
}

/// Joint positions (rad) and velocities (rad/s) as the arm measured them.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct JointReading {
    pub q: Joints,
    pub dq: Joints,
    /// When the reading arrived (CLOCK_MONOTONIC on this host).
    pub stamp_ns: u64,
}

/// The gripper's sensors.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct GripperReading {
    pub width_m: f64,
    pub force_n: f64,
    pub moving: bool,
    pub object_detected: bool,
    /// The most the held object has turned in the hand since the fingers stopped on it, rad;
    /// `None` from a gripper that cannot sense it.
    pub in_hand_rotation_rad: Option<f64>,
    pub stamp_ns: u64,
}

/// A gripper command.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum GripperSetpoint {
    Move { width_m: f64, speed_m_s: f64 },
    Grasp { width_m: f64, speed_m_s: f64, force_n: f64 },
    Stop,
}

/// A position-controlled arm, commanded once per control cycle.
pub trait Arm {
    /// The newest joint reading, if one arrived since start (`None` until the arm reports).
    fn read(&mut self) -> Result<Option<JointReading>, HwError>;
    /// Sends one joint position command (already within every limit) with its velocity.
    fn command(&mut self, q: &Joints, dq: &Joints) -> Result<(), HwError>;
}

/// A parallel-jaw gripper.
pub trait Gripper {
    fn read(&mut self) -> Result<Option<GripperReading>, HwError>;
    fn command(&mut self, setpoint: &GripperSetpoint) -> Result<(), HwError>;
}

/// A depth camera delivering raw frames.
pub trait Camera {
    /// Waits up to `timeout` for the next raw frame and hands it to `on_frame`; false on
    /// timeout.
    fn next_frame(
        &mut self,
        timeout: std::time::Duration,
        on_frame: &mut dyn FnMut(&condex_msgs::RawDepthFrame),
    ) -> Result<bool, HwError>;
}
