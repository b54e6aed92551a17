//! The hardware seam: the [`Arm`], [`Gripper`] and [`Camera`] traits the cell drives, and the
//! timing of its fixed-rate loops ([`rt::Ticker`]: absolute deadlines, no drift, sleep then
//! spin for the last microseconds). Nothing else: every backend is a crate of its own beside
//! this one (`condex-hw-sim` today: the simulated arm, gripper and camera), picked by the
//! `[hardware]` section of the cell config, and nothing above this crate names one.
//!
//! An arm whose own controller follows whole motions (a ROS 2 `joint_trajectory_controller`)
//! implements [`TrajectoryArm`] instead of [`Arm`]: the cell checks each planned motion against
//! every limit, sends it once, and watches the arm follow it.
//!
//! A backend implements the traits for its device and reports its failures as [`HwError`]s
//! that name the device. On a real robot the robot's state stream can pace the control loop
//! ([`Arm::paces_loop`]); the loop's limit enforcer is still the last step before
//! [`Arm::command`].

pub mod rt;

use condex_motion::{JointSample, Joints, LimitScale};
use condex_msgs::{GripperAction, GripperCommand};

/// A backend's failure: which device, and what went wrong.
#[derive(Debug, thiserror::Error)]
pub enum HwError {
    /// The link to the device (a bus, a socket, a serial line) failed.
    #[error("{device}: {source}")]
    Link { device: String, source: Box<dyn std::error::Error + Send + Sync> },
    /// The device answered, but with something the backend cannot use.
    #[error("{device}: {message}")]
    Device { device: String, message: String },
    /// The device stopped itself and stays stopped until an operator clears it (a robot's
    /// reflex, its safety controller's lock): the loop stops commanding it, reports the arm
    /// faulted and goes on reading.
    #[error("{device}: {message}")]
    Fault { device: String, message: String },
}

impl HwError {
    /// A link failure of `device`.
    pub fn link(device: impl Into<String>, source: impl Into<Box<dyn std::error::Error + Send + Sync>>) -> Self {
        HwError::Link { device: device.into(), source: source.into() }
    }
}

/// Joint positions (rad) and velocities (rad/s) as the arm measured them.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct JointReading {
    pub q: Joints,
    pub dq: Joints,
    /// When the reading arrived (CLOCK_MONOTONIC on this host).
    pub stamp_ns: u64,
    /// The device's own clock at the reading, ns, for a device that paces the loop
    /// ([`Arm::paces_loop`]: it advances one period a state); `None` for others.
    pub device_time_ns: Option<u64>,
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

impl JointReading {
    /// Whether every position and velocity is a number: the loops treat any other reading as
    /// a device fault and command nothing on it.
    pub fn is_finite(&self) -> bool {
        self.q.iter().chain(&self.dq).all(|v| v.is_finite())
    }
}

impl GripperReading {
    /// Whether the width, force and rotation are numbers: any other reading is the gripper's
    /// failure.
    pub fn is_finite(&self) -> bool {
        self.width_m.is_finite() && self.force_n.is_finite() && self.in_hand_rotation_rad.is_none_or(f64::is_finite)
    }

    /// `read`'s result with a reading that is no number turned into a device error of `device`.
    pub fn checked(read: Result<Option<Self>, HwError>, device: &str) -> Result<Option<Self>, HwError> {
        match read {
            Ok(Some(g)) if !g.is_finite() => Err(HwError::Device {
                device: device.to_owned(),
                message: format!(
                    "a reading that is no number (width {} m, force {} N, rotation {:?} rad)",
                    g.width_m, g.force_n, g.in_hand_rotation_rad
                ),
            }),
            r => r,
        }
    }
}

/// A gripper command.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum GripperSetpoint {
    Move { width_m: f64, speed_m_s: f64 },
    Grasp { width_m: f64, speed_m_s: f64, force_n: f64 },
    Stop,
}

impl GripperSetpoint {
    /// The setpoint a (validated) [`GripperCommand`] message asks for; an unknown action
    /// stops the gripper.
    pub fn from_msg(m: &GripperCommand) -> Self {
        match GripperAction::from_code(m.action) {
            Some(GripperAction::Move) => GripperSetpoint::Move { width_m: m.width_m, speed_m_s: m.speed_m_s },
            Some(GripperAction::Grasp) => GripperSetpoint::Grasp { width_m: m.width_m, speed_m_s: m.speed_m_s, force_n: m.force_n },
            Some(GripperAction::Stop) | None => GripperSetpoint::Stop,
        }
    }

    /// Fills the action fields of a [`GripperCommand`] message.
    pub fn write_msg(&self, m: &mut GripperCommand) {
        match *self {
            GripperSetpoint::Move { width_m, speed_m_s } => {
                m.action = GripperAction::Move.code();
                m.width_m = width_m;
                m.speed_m_s = speed_m_s;
            }
            GripperSetpoint::Grasp { width_m, speed_m_s, force_n } => {
                m.action = GripperAction::Grasp.code();
                m.width_m = width_m;
                m.speed_m_s = speed_m_s;
                m.force_n = force_n;
            }
            GripperSetpoint::Stop => m.action = GripperAction::Stop.code(),
        }
    }
}

/// How far a backend lets the loop fall behind before it stops the arm: what its device
/// tolerates. The cell config may tighten or widen them (`arm_control.hardware_timeout_ms`,
/// `arm_control.max_late_ms`).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Deadlines {
    /// No new state from the device for this long (in the loop's own running time) is a lost
    /// arm: faulted, nothing more is sent.
    pub state_timeout_ms: u64,
    /// A cycle that runs this much after its deadline while the arm is commanded in motion
    /// (the device stood on the last command meanwhile) voids the motion: the arm is braked
    /// to a stop within its limits and faulted.
    pub max_late_ms: u64,
}

impl Deadlines {
    /// What a backend that says nothing gets.
    pub const DEFAULT: Self = Self { state_timeout_ms: 100, max_late_ms: 100 };
}

/// A position-controlled arm, commanded once per control cycle.
pub trait Arm {
    /// The newest joint reading, if one arrived since start (`None` until the arm reports).
    fn read(&mut self) -> Result<Option<JointReading>, HwError>;
    /// Sends one joint position command (already within every limit) with its velocity.
    fn command(&mut self, q: &Joints, dq: &Joints) -> Result<(), HwError>;
    /// Called on each cycle that sends no command (the loop faulted, or stopped commanding):
    /// a backend whose robot wants a command every cycle of a motion ends its motion here.
    fn release(&mut self) -> Result<(), HwError> {
        Ok(())
    }
    /// Whether the device's own state stream paces the loop: [`Arm::read`] then waits for the
    /// device's next state (at most one cycle), and the loop runs on no ticker of its own.
    fn paces_loop(&self) -> bool {
        false
    }
    /// The share of the robot model's limits within which the device takes commands unchanged:
    /// the limit enforcer in front of it keeps to these (a device that smooths commands of its
    /// own, such as a robot's rate limiter, needs room to do so without lagging them).
    fn command_scale(&self) -> LimitScale {
        LimitScale::FULL
    }
    /// Whether the device holds the arm by itself when no motion is commanded (a Franka in
    /// its idle mode): the loop then ends the motion ([`Arm::release`]) once the arm has stood
    /// at rest with nothing to follow for a moment, and the next command starts a new one.
    fn holds_itself(&self) -> bool {
        false
    }
    /// How far the loop may fall behind this device ([`Deadlines::DEFAULT`] unless it says).
    fn deadlines(&self) -> Deadlines {
        Deadlines::DEFAULT
    }
}

/// An arm whose own controller executes whole motions (a ROS 2 `joint_trajectory_controller`:
/// its 1 kHz loop is the controller's). The caller checks every motion against the robot's
/// limits before [`TrajectoryArm::execute`], and watches the arm's readings follow it.
pub trait TrajectoryArm {
    /// The newest joint reading, if one arrived since start (`None` until the arm reports).
    fn read(&mut self) -> Result<Option<JointReading>, HwError>;
    /// Starts `motion` now: one sample every `dt_s`, the first the arm's present state, every
    /// sample within the limits. It replaces any motion the controller still follows.
    fn execute(&mut self, motion: &[JointSample], dt_s: f64) -> Result<(), HwError>;
    /// Stops the arm: it comes to rest at `hold_q` (the braking position) `within_s` from now.
    fn stop(&mut self, hold_q: &Joints, within_s: f64) -> Result<(), HwError>;
    /// How fast the controller plays the motion against its plan: 1 for a plain controller,
    /// the speed scaling of a UR's scaled controller (0 while the robot is paused). The caller
    /// advances its place on the motion by it.
    fn progress_rate(&mut self) -> f64 {
        1.0
    }
    /// No new state from the arm for this long is a lost arm: faulted (the controller runs the
    /// motion's cycles, so only the state's age is this side's to watch).
    fn state_timeout_ms(&self) -> u64 {
        Deadlines::DEFAULT.state_timeout_ms
    }
}

impl<T: TrajectoryArm + ?Sized> TrajectoryArm for Box<T> {
    fn read(&mut self) -> Result<Option<JointReading>, HwError> {
        (**self).read()
    }
    fn execute(&mut self, motion: &[JointSample], dt_s: f64) -> Result<(), HwError> {
        (**self).execute(motion, dt_s)
    }
    fn stop(&mut self, hold_q: &Joints, within_s: f64) -> Result<(), HwError> {
        (**self).stop(hold_q, within_s)
    }
    fn progress_rate(&mut self) -> f64 {
        (**self).progress_rate()
    }
    fn state_timeout_ms(&self) -> u64 {
        (**self).state_timeout_ms()
    }
}

/// A parallel-jaw gripper.
pub trait Gripper {
    fn read(&mut self) -> Result<Option<GripperReading>, HwError>;
    fn command(&mut self, setpoint: &GripperSetpoint) -> Result<(), HwError>;
}

/// A camera's pinhole intrinsics as the device reports them (pixels).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Intrinsics {
    pub width: u32,
    pub height: u32,
    pub fx: f64,
    pub fy: f64,
    pub cx: f64,
    pub cy: f64,
}

/// A depth camera delivering raw frames.
pub trait Camera {
    /// Waits up to `timeout` for the next raw frame and hands it to `on_frame`; false on
    /// timeout.
    fn next_frame(&mut self, timeout: std::time::Duration, on_frame: &mut dyn FnMut(&condex_msgs::RawDepthFrame)) -> Result<bool, HwError>;

    /// True once the process was asked to stop (SIGINT/SIGTERM) while this camera waited for a
    /// frame: a backend that waits on the bus takes the signal there, so the caller's own
    /// check no longer sees it.
    fn termination_requested(&self) -> bool {
        false
    }

    /// The intrinsics the device reports for its stream (`None` where it reports none: the
    /// simulated camera, whose intrinsics are its calibration file's).
    fn intrinsics(&self) -> Option<Intrinsics> {
        None
    }
}

impl<T: Arm + ?Sized> Arm for Box<T> {
    fn read(&mut self) -> Result<Option<JointReading>, HwError> {
        (**self).read()
    }
    fn command(&mut self, q: &Joints, dq: &Joints) -> Result<(), HwError> {
        (**self).command(q, dq)
    }
    fn release(&mut self) -> Result<(), HwError> {
        (**self).release()
    }
    fn paces_loop(&self) -> bool {
        (**self).paces_loop()
    }
    fn command_scale(&self) -> LimitScale {
        (**self).command_scale()
    }
    fn holds_itself(&self) -> bool {
        (**self).holds_itself()
    }
    fn deadlines(&self) -> Deadlines {
        (**self).deadlines()
    }
}

impl<T: Gripper + ?Sized> Gripper for Box<T> {
    fn read(&mut self) -> Result<Option<GripperReading>, HwError> {
        (**self).read()
    }
    fn command(&mut self, setpoint: &GripperSetpoint) -> Result<(), HwError> {
        (**self).command(setpoint)
    }
}

impl<T: Camera + ?Sized> Camera for Box<T> {
    fn next_frame(&mut self, timeout: std::time::Duration, on_frame: &mut dyn FnMut(&condex_msgs::RawDepthFrame)) -> Result<bool, HwError> {
        (**self).next_frame(timeout, on_frame)
    }
    fn termination_requested(&self) -> bool {
        (**self).termination_requested()
    }
    fn intrinsics(&self) -> Option<Intrinsics> {
        (**self).intrinsics()
    }
}
