//! Every message of the cell: plain `#[repr(C)]` types with `ZeroCopySend`, so iceoryx2 moves
//! them between processes through shared memory without copying (a 640x480 f32 depth frame is
//! written once, in place, by the camera and read in place by the planner).
//!
//! Each message starts with a [`Header`] (sequence number, monotonic stamp in ns, frame id)
//! and has a `validate()` that checks every field a peer could have got wrong (NaN/inf,
//! sizes, enum codes); a node never acts on a message that fails it. Enumerations are stored
//! as `u32` codes and decoded with a check, because a message in shared memory may come from a
//! buggy or older peer and an out-of-range Rust enum would be undefined behaviour.
//!
//! Every message but the two depth frames also derives serde (JSON for logs, the zenoh
//! bridge and the MCAP recorder); the frames (1.2 MB) travel only in the binary wire form and
//! are recorded as images. Every message has one binary wire form, [`wire`]: a versioned 16-byte header and
//! the struct's little-endian `repr(C)` bytes, documented for non-Rust clients.

mod big_array;
pub mod wire;

use iceoryx2::prelude::ZeroCopySend;
use serde::{Deserialize, Serialize};

/// Joints of the arm (a Franka Emika Panda).
pub const ARM_DOF: usize = 7;
/// Depth frame capacity: 640x480, the cell camera's resolution.
pub const FRAME_WIDTH: usize = 640;
pub const FRAME_HEIGHT: usize = 480;
pub const FRAME_PIXELS: usize = FRAME_WIDTH * FRAME_HEIGHT;
/// DexNet-2.0's grasp-aligned depth crop, 32x32.
pub const CROP_PIXELS: usize = 32 * 32;
/// Setpoints in one [`JointSetpoints`] chunk.
pub const SETPOINT_CHUNK: usize = 128;

/// A message field a peer got wrong: which message, which field, what is wrong.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("{message}.{field}: {problem}")]
pub struct InvalidMessage {
    pub message: &'static str,
    pub field: String,
    pub problem: String,
}

/// What every message type provides.
///
/// # Safety
/// Implementors must be `#[repr(C)]` plain data without implicit padding, for which every
/// bit pattern is a valid value (integers, floats, arrays of them): [`boxed_zeroed`],
/// [`zero_in_place`] and [`wire`] rely on it. Only this crate implements it.
pub unsafe trait Message: ZeroCopySend + std::fmt::Debug + Sized + 'static {
    /// The type's name on the wire and in recordings.
    const NAME: &'static str;
    /// The wire type id (see [`wire`]).
    const TYPE_ID: u16;
    /// Samples a late-joining subscriber receives from before it joined: 1 for state (the
    /// newest state is still true), 0 for commands (a restarted node must never execute an
    /// old command).
    const HISTORY: usize = 0;
    fn header(&self) -> &Header;
    fn header_mut(&mut self) -> &mut Header;
    /// Checks every field; the error names the first bad one.
    fn validate(&self) -> Result<(), InvalidMessage>;
}

fn bad(message: &'static str, field: impl Into<String>, problem: impl Into<String>) -> InvalidMessage {
    InvalidMessage { message, field: field.into(), problem: problem.into() }
}

fn finite(message: &'static str, field: &str, values: &[f64]) -> Result<(), InvalidMessage> {
    match values.iter().position(|v| !v.is_finite()) {
        Some(i) => Err(bad(message, format!("{field}[{i}]"), format!("{} is not finite", values[i]))),
        None => Ok(()),
    }
}

fn finite1(message: &'static str, field: &str, value: f64) -> Result<(), InvalidMessage> {
    if value.is_finite() { Ok(()) } else { Err(bad(message, field, format!("{value} is not finite"))) }
}

/// Monotonic time (CLOCK_MONOTONIC) in ns: one clock for every process on the host.
pub fn now_ns() -> u64 {
    let mut ts = libc::timespec { tv_sec: 0, tv_nsec: 0 };
    // SAFETY: clock_gettime writes the timespec we own; CLOCK_MONOTONIC always exists on Linux.
    unsafe { libc::clock_gettime(libc::CLOCK_MONOTONIC, &mut ts) };
    ts.tv_sec as u64 * 1_000_000_000 + ts.tv_nsec as u64
}

/// A short fixed-capacity UTF-8 name (frame ids, node names), zero padded.
#[repr(C)]
#[derive(Clone, Copy, PartialEq, Eq, ZeroCopySend)]
pub struct Name {
    bytes: [u8; 32],
}

impl Name {
    /// The name, cut at 32 bytes (on a character boundary).
    pub fn new(s: &str) -> Self {
        let mut bytes = [0u8; 32];
        let mut n = s.len().min(32);
        while !s.is_char_boundary(n) {
            n -= 1;
        }
        bytes[..n].copy_from_slice(&s.as_bytes()[..n]);
        Self { bytes }
    }
    pub fn as_str(&self) -> &str {
        let n = self.bytes.iter().position(|&b| b == 0).unwrap_or(32);
        std::str::from_utf8(&self.bytes[..n]).unwrap_or("<invalid utf-8>")
    }
    fn validate(&self, message: &'static str, field: &str) -> Result<(), InvalidMessage> {
        let n = self.bytes.iter().position(|&b| b == 0).unwrap_or(32);
        std::str::from_utf8(&self.bytes[..n]).map_err(|_| bad(message, field, "is not UTF-8"))?;
        Ok(())
    }
}

impl std::fmt::Debug for Name {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{:?}", self.as_str())
    }
}

impl Serialize for Name {
    fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        s.serialize_str(self.as_str())
    }
}

impl<'de> Deserialize<'de> for Name {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        let s = String::deserialize(d)?;
        if s.len() > 32 {
            return Err(serde::de::Error::custom(format!("name {s:?} is longer than 32 bytes")));
        }
        Ok(Name::new(&s))
    }
}

/// Sequence number, monotonic stamp (ns, [`now_ns`]) and the frame the data is expressed in.
#[repr(C)]
#[derive(Clone, Copy, Debug, PartialEq, ZeroCopySend, Serialize, Deserialize)]
pub struct Header {
    pub seq: u64,
    pub stamp_ns: u64,
    pub frame_id: Name,
}

impl Header {
    pub fn new(seq: u64, frame_id: &str) -> Self {
        Self { seq, stamp_ns: now_ns(), frame_id: Name::new(frame_id) }
    }
}

/// A rigid transform: translation in meters, unit quaternion (x, y, z, w).
#[repr(C)]
#[derive(Clone, Copy, Debug, PartialEq, ZeroCopySend, Serialize, Deserialize)]
pub struct Pose {
    pub translation_m: [f64; 3],
    pub rotation_xyzw: [f64; 4],
}

impl Pose {
    pub const IDENTITY: Pose = Pose { translation_m: [0.0; 3], rotation_xyzw: [0.0, 0.0, 0.0, 1.0] };

    pub fn from_isometry(iso: &nalgebra::Isometry3<f64>) -> Self {
        let t = iso.translation.vector;
        let q = iso.rotation.quaternion();
        Self { translation_m: [t.x, t.y, t.z], rotation_xyzw: [q.i, q.j, q.k, q.w] }
    }

    pub fn to_isometry(&self) -> nalgebra::Isometry3<f64> {
        let [x, y, z] = self.translation_m;
        let [qx, qy, qz, qw] = self.rotation_xyzw;
        nalgebra::Isometry3::from_parts(
            nalgebra::Translation3::new(x, y, z),
            nalgebra::UnitQuaternion::new_normalize(nalgebra::Quaternion::new(qw, qx, qy, qz)),
        )
    }

    fn validate(&self, message: &'static str, field: &str) -> Result<(), InvalidMessage> {
        finite(message, &format!("{field}.translation_m"), &self.translation_m)?;
        finite(message, &format!("{field}.rotation_xyzw"), &self.rotation_xyzw)?;
        let norm = self.rotation_xyzw.iter().map(|v| v * v).sum::<f64>().sqrt();
        if (norm - 1.0).abs() > 1e-3 {
            return Err(bad(message, format!("{field}.rotation_xyzw"), format!("has norm {norm:.6}, not a unit quaternion")));
        }
        Ok(())
    }
}

macro_rules! code_enum {
    ($(#[$m:meta])* $name:ident { $($(#[$vm:meta])* $v:ident = $c:expr),+ $(,)? }) => {
        $(#[$m])*
        #[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
        #[serde(rename_all = "snake_case")]
        pub enum $name { $($(#[$vm])* $v = $c),+ }
        impl $name {
            pub const fn code(self) -> u32 { self as u32 }
            pub fn from_code(code: u32) -> Option<Self> {
                match code { $($c => Some(Self::$v),)+ _ => None }
            }
            pub fn name(self) -> &'static str {
                match self { $(Self::$v => stringify!($v)),+ }
            }
        }
    };
}

code_enum!(
    /// What the arm controller is doing.
    ArmMode {
        /// At rest, accepting setpoints.
        Idle = 0,
        /// Following setpoints.
        Moving = 1,
        /// Setpoints stopped while moving: braking to rest within the limits.
        Stopping = 2,
        /// Stopped after a fault (watchdog, hardware); needs a reset.
        Faulted = 3,
        /// E-stop engaged: no motion until it is released and the arm is reset.
        EStopped = 4,
    }
);

code_enum!(
    /// A phase of the grasp motion; setpoints carry it so arm-control knows when the lift ended.
    Phase {
        None = 0,
        ToPregrasp = 1,
        Approach = 2,
        Close = 3,
        Lift = 4,
        Place = 5,
        Open = 6,
        Home = 7,
    }
);

code_enum!(
    GripperAction {
        /// Move the fingers to `width_m` at `speed_m_s`.
        Move = 0,
        /// Close at `speed_m_s` until the fingers squeeze with `force_n`.
        Grasp = 1,
        /// Stop the fingers where they are.
        Stop = 2,
    }
);

fn check_code<E>(message: &'static str, field: &str, code: u32, decode: fn(u32) -> Option<E>) -> Result<(), InvalidMessage> {
    decode(code).map(|_| ()).ok_or_else(|| bad(message, field, format!("{code} is not a known code")))
}

/// A raw depth frame as a depth camera sends it: u16 units of `depth_unit_m` (a RealSense
/// D435: 1 mm), 0 = no reading. From a real camera, the header's `seq` is the camera's frame
/// number and its stamp the capture time on this host's monotonic clock. The layout is also
/// written by the RealSense camera process (`crates/condex-hw-realsense/python`): change
/// both together.
#[repr(C)]
#[derive(Debug, ZeroCopySend)]
pub struct RawDepthFrame {
    pub header: Header,
    pub width: u32,
    pub height: u32,
    /// Meters per raw unit.
    pub depth_unit_m: f32,
    pub _pad: u32,
    /// The camera's own timestamp of the frame, ns in the camera's clock; 0 where the source
    /// has none (the simulated camera, a replay).
    pub device_stamp_ns: u64,
    /// Row-major, `width * height` used, rest zero.
    pub data: [u16; FRAME_PIXELS],
}

/// A metric depth frame (meters, the camera's z), inpainted and range-clipped by
/// camera-ingest, with the intrinsics it was taken with.
#[repr(C)]
#[derive(Debug, ZeroCopySend)]
pub struct DepthFrame {
    pub header: Header,
    pub width: u32,
    pub height: u32,
    /// fx, fy, cx, cy in pixels.
    pub intrinsics: [f64; 4],
    /// When the camera took the frame (the raw frame's stamp); the header's is ingest time.
    pub capture_stamp_ns: u64,
    /// Row-major, `width * height` used.
    pub depth_m: [f32; FRAME_PIXELS],
}

fn check_size(message: &'static str, width: u32, height: u32) -> Result<usize, InvalidMessage> {
    let n = width as usize * height as usize;
    if width == 0 || height == 0 || width as usize > FRAME_WIDTH || height as usize > FRAME_HEIGHT {
        return Err(bad(message, "width/height", format!("{width}x{height} is not within 1x1..={FRAME_WIDTH}x{FRAME_HEIGHT}")));
    }
    Ok(n)
}

impl RawDepthFrame {
    pub fn pixels(&self) -> &[u16] {
        &self.data[..(self.width as usize * self.height as usize).min(FRAME_PIXELS)]
    }
}

impl DepthFrame {
    pub fn pixels(&self) -> &[f32] {
        &self.depth_m[..(self.width as usize * self.height as usize).min(FRAME_PIXELS)]
    }
}

/// The arm as arm-control sees it, at 1 kHz.
#[repr(C)]
#[derive(Clone, Copy, Debug, PartialEq, ZeroCopySend, Serialize, Deserialize)]
pub struct ArmState {
    pub header: Header,
    /// Measured joint positions, rad, and velocities, rad/s.
    pub q: [f64; ARM_DOF],
    pub dq: [f64; ARM_DOF],
    /// The last position command sent to the hardware (after limit enforcement).
    pub q_commanded: [f64; ARM_DOF],
    pub tcp_in_base: Pose,
    /// [`ArmMode`] code.
    pub mode: u32,
    /// The grasp and phase of the setpoints being executed (0 / Phase::None when idle).
    pub phase: u32,
    pub grasp_id: u64,
    /// Setpoints rejected (bad data) and commands clamped to the limits, since start.
    pub setpoints_rejected: u64,
    pub commands_clamped: u64,
    /// Control cycles skipped because the loop ran late (its ticker's overruns, or a robot's
    /// states it did not answer), since start.
    pub cycles_missed: u64,
    /// Resets (e-stop releases that cleared a fault), since start: a motion planned before a
    /// reset must not resume after it.
    pub resets: u64,
    /// The control loop's time of this state, ns: the clock the setpoint chunks are sampled
    /// on, which the trajectory node stamps them in. This host's clock on a loop on its own
    /// ticker (then close to `header.stamp_ns`); on a robot that paces the loop, the robot's
    /// ticks while a motion is followed, which on a slow simulator fall behind this host's
    /// clock (the motion takes longer in wall time). 0: no loop time (a replayed state); the
    /// trajectory node then times motions on this host's clock.
    pub control_time_ns: u64,
}

impl ArmState {
    /// The largest measured joint speed of an arm counted as still, rad/s: above a real arm's
    /// velocity noise at rest (a few mrad/s on a Franka) and franka-sim's joint 7, which dithers
    /// at +-0.08 rad/s (+-0.0001 rad) when held.
    pub const STILL_VELOCITY_RAD_S: f64 = 0.1;

    /// The arm's control time at `host_now_ns` (this host's monotonic clock): the loop's
    /// `control_time_ns` advanced by the time since the state was sent; `host_now_ns` where the
    /// state carries no control time (a replay). Motions sent to arm-control are stamped in it.
    pub fn control_time_at(&self, host_now_ns: u64) -> u64 {
        if self.control_time_ns == 0 { host_now_ns } else { self.control_time_ns + host_now_ns.saturating_sub(self.header.stamp_ns) }
    }

    /// Whether every joint's measured speed is below [`ArmState::STILL_VELOCITY_RAD_S`].
    pub fn joints_still(&self) -> bool {
        self.dq.iter().all(|v| v.abs() < Self::STILL_VELOCITY_RAD_S)
    }
}

/// A chunk of 1 kHz joint position setpoints: sample `i` is due at `t0_ns + i * dt_ns`.
/// The trajectory node sends chunks ahead of time, overlapping, so arm-control always holds
/// the next milliseconds of the motion and two 1 kHz loops on different clocks need not meet.
#[repr(C)]
#[derive(Clone, Copy, Debug, PartialEq, ZeroCopySend, Serialize, Deserialize)]
pub struct JointSetpoints {
    pub header: Header,
    pub grasp_id: u64,
    pub t0_ns: u64,
    pub dt_ns: u32,
    pub count: u32,
    /// [`Phase`] code of each sample.
    #[serde(with = "big_array")]
    pub phase: [u32; SETPOINT_CHUNK],
    #[serde(with = "big_array")]
    pub q: [[f64; ARM_DOF]; SETPOINT_CHUNK],
    #[serde(with = "big_array")]
    pub dq: [[f64; ARM_DOF]; SETPOINT_CHUNK],
    /// 1 on the last chunk of a motion: the arm is at rest at its final sample.
    pub last: u8,
    pub _pad: [u8; 7],
}

/// A gripper command (to arm-control from trajectory, and from arm-control to the hardware).
#[repr(C)]
#[derive(Clone, Copy, Debug, PartialEq, ZeroCopySend, Serialize, Deserialize)]
pub struct GripperCommand {
    pub header: Header,
    pub grasp_id: u64,
    /// [`GripperAction`] code.
    pub action: u32,
    pub _pad: u32,
    pub width_m: f64,
    pub speed_m_s: f64,
    pub force_n: f64,
}

/// The gripper, at 1 kHz.
#[repr(C)]
#[derive(Clone, Copy, Debug, PartialEq, ZeroCopySend, Serialize, Deserialize)]
pub struct GripperState {
    pub header: Header,
    /// Opening between the fingers, meters.
    pub width_m: f64,
    /// Squeezing force, N.
    pub force_n: f64,
    /// 1 while the fingers move.
    pub moving: u8,
    /// 1 when a grasp stopped on an object (the fingers did not close fully).
    pub object_detected: u8,
    /// 1 when the gripper senses how far a held object turns in the hand (the simulated one
    /// does; a real hand needs tactile pads or a wrist camera); `in_hand_rotation_rad` is 0
    /// otherwise. Absent in recordings from before it: 0.
    #[serde(default)]
    pub rotation_sensed: u8,
    #[serde(skip)]
    pub _pad: u8,
    /// The most the held object has turned relative to the hand since the fingers stopped on
    /// it, rad (0 when nothing is held).
    #[serde(default)]
    pub in_hand_rotation_rad: f32,
}

/// A grasp to execute, from the planner (no history: a restarted trajectory node must never
/// pick up and execute a command sent before it started): the TCP pose at the grasp in the robot base frame
/// and the crop and gripper depth the planner scored (they become context when it is done).
#[repr(C)]
#[derive(Clone, Copy, Debug, PartialEq, ZeroCopySend, Serialize, Deserialize)]
pub struct GraspCommand {
    pub header: Header,
    pub grasp_id: u64,
    pub object_id: u64,
    pub attempt: u32,
    /// Predicted success probability.
    pub quality: f32,
    pub grasp_in_base: Pose,
    /// Finger opening to close from, meters.
    pub width_m: f64,
    /// DexNet's gripper depth z (camera frame), meters.
    pub depth_m: f32,
    pub _pad: u32,
    /// Capture stamp of the `DepthFrame` the grasp was planned on (frame -> command
    /// latency, and the replay's check).
    pub frame_stamp_ns: u64,
    /// The 32x32 grasp-aligned depth crop, meters.
    #[serde(with = "big_array")]
    pub crop: [f32; CROP_PIXELS],
}

/// At most this many candidates in a [`GraspCandidates`] (CEM scores 250 + 3 x 50 = 400).
pub const MAX_CANDIDATES: usize = 512;

/// What the planner scored for a grasp, best first (for viewing and debugging: the chosen
/// grasp is the first; its [`GraspCommand`] follows).
#[repr(C)]
#[derive(Clone, Copy, Debug, PartialEq, ZeroCopySend, Serialize, Deserialize)]
pub struct GraspCandidates {
    pub header: Header,
    pub grasp_id: u64,
    pub object_id: u64,
    pub attempt: u32,
    /// Candidates used (the rest of the arrays is zero).
    pub count: u32,
    /// TCP pose at each grasp, robot base frame.
    #[serde(with = "big_array")]
    pub grasp_in_base: [Pose; MAX_CANDIDATES],
    /// Predicted success probability of each.
    #[serde(with = "big_array")]
    pub quality: [f32; MAX_CANDIDATES],
    /// Finger opening of each, meters.
    #[serde(with = "big_array")]
    pub width_m: [f32; MAX_CANDIDATES],
}

/// Outcomes a late subscriber still receives: a restarted planner resumes the current
/// object with its context from them, so a cell allows at most this many attempts per object.
pub const OUTCOME_HISTORY: usize = 32;

/// A grasp's result, from arm-control after the lift: the new context trial.
#[repr(C)]
#[derive(Clone, Copy, Debug, PartialEq, ZeroCopySend, Serialize, Deserialize)]
pub struct GraspOutcome {
    pub header: Header,
    pub grasp_id: u64,
    pub object_id: u64,
    pub attempt: u32,
    pub success: u8,
    pub _pad: [u8; 3],
    /// Finger opening and force after the lift.
    pub width_m: f64,
    pub force_n: f64,
    /// The executed grasp (from its `GraspCommand`): a restarted planner rebuilds the
    /// object's context, and DexNet its excluded regions, from the outcome history.
    pub grasp_in_base: Pose,
    pub depth_m: f32,
    pub _pad2: u32,
    #[serde(with = "big_array")]
    pub crop: [f32; CROP_PIXELS],
}

/// A node's periodic liveness signal; the first one a node sends says it is ready.
#[repr(C)]
#[derive(Clone, Copy, Debug, PartialEq, ZeroCopySend, Serialize, Deserialize)]
pub struct Heartbeat {
    pub header: Header,
    pub node: Name,
    pub pid: u32,
    /// A [`NodeState`] code (recordings from before it hold 0 here: starting).
    #[serde(alias = "_pad")]
    pub state: u32,
}

/// Where a node is in its lifecycle, as its heartbeat says.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum NodeState {
    /// Opening (loading, connecting to its hardware); also what a heartbeat recorded before
    /// node states reads as. The runner sends its first heartbeat once the node is open.
    Starting,
    /// Ready: stepping. The launcher starts the next node on the first heartbeat saying so.
    Running,
    /// Asked to stop, finishing.
    Stopping,
}

impl NodeState {
    pub fn code(self) -> u32 {
        match self {
            NodeState::Starting => 0,
            NodeState::Running => 1,
            NodeState::Stopping => 2,
        }
    }

    pub fn from_code(code: u32) -> Option<Self> {
        match code {
            0 => Some(NodeState::Starting),
            1 => Some(NodeState::Running),
            2 => Some(NodeState::Stopping),
            _ => None,
        }
    }
}

/// Emergency stop: `engaged` = 1 stops the arm within one control cycle.
#[repr(C)]
#[derive(Clone, Copy, Debug, PartialEq, ZeroCopySend, Serialize, Deserialize)]
pub struct EStop {
    pub header: Header,
    pub engaged: u8,
    pub _pad: [u8; 7],
    pub reason: Name,
}

/// A new object is on the table (the operator says so): the planner starts a new context.
#[repr(C)]
#[derive(Clone, Copy, Debug, PartialEq, ZeroCopySend, Serialize, Deserialize)]
pub struct NewObject {
    pub header: Header,
    /// Who or what said so (`operator`, a script's name).
    pub reason: Name,
}

/// A fault the launcher injected into one of its nodes (`launcher.faults`: a soak or a test),
/// published just before it acts: the header's stamp is when. A restarted recorder records the
/// recent ones again (at its own receive time; `number` tells them apart).
#[repr(C)]
#[derive(Clone, Copy, Debug, PartialEq, ZeroCopySend, Serialize, Deserialize)]
pub struct FaultInjected {
    pub header: Header,
    /// The node it goes to (`grasp-planner`, ...).
    pub node: Name,
    pub pid: u32,
    /// A [`FaultKind`] code.
    pub kind: u32,
    /// How long a stall or an e-stop lasts, ms; 0 for a kill.
    pub stall_ms: u64,
    /// The fault's number in the run, from 1.
    pub number: u64,
}

code_enum!(
    /// What an injected fault does to its node.
    FaultKind {
        /// SIGKILL: the restart policy brings the node back.
        Kill = 0,
        /// SIGSTOP, then SIGCONT after `stall_ms`: a node that stops running for a while.
        Stall = 1,
        /// The e-stop topic engaged for `stall_ms`, then released (`node` is arm-control).
        Estop = 2,
    }
);

/// Hardware joint command (arm-control -> the `Arm` backend), one per 1 kHz cycle.
#[repr(C)]
#[derive(Clone, Copy, Debug, PartialEq, ZeroCopySend, Serialize, Deserialize)]
pub struct JointCommand {
    pub header: Header,
    pub q: [f64; ARM_DOF],
    pub dq: [f64; ARM_DOF],
}

/// Hardware joint state (the `Arm` backend -> arm-control).
#[repr(C)]
#[derive(Clone, Copy, Debug, PartialEq, ZeroCopySend, Serialize, Deserialize)]
pub struct JointState {
    pub header: Header,
    pub q: [f64; ARM_DOF],
    pub dq: [f64; ARM_DOF],
}

fn bool_byte(message: &'static str, field: &str, v: u8) -> Result<(), InvalidMessage> {
    if v <= 1 { Ok(()) } else { Err(bad(message, field, format!("{v} is not 0 or 1"))) }
}

macro_rules! message {
    ($t:ident, $id:expr, |$s:ident| $body:block) => {
        message!($t, $id, 0, |$s| $body);
    };
    ($t:ident, $id:expr, $history:expr, |$s:ident| $body:block) => {
        // SAFETY: every message here is repr(C) integers, floats and arrays of them, with
        // explicit `_pad` fields where alignment needs them.
        unsafe impl Message for $t {
            const NAME: &'static str = stringify!($t);
            const TYPE_ID: u16 = $id;
            const HISTORY: usize = $history;
            fn header(&self) -> &Header { &self.header }
            fn header_mut(&mut self) -> &mut Header { &mut self.header }
            fn validate(&self) -> Result<(), InvalidMessage> {
                let $s = self;
                $s.header.frame_id.validate(stringify!($t), "header.frame_id")?;
                $body
                Ok(())
            }
        }
    };
}

message!(RawDepthFrame, 1, 1, |s| {
    check_size("RawDepthFrame", s.width, s.height)?;
    if !(s.depth_unit_m.is_finite() && s.depth_unit_m > 0.0) {
        return Err(bad("RawDepthFrame", "depth_unit_m", format!("{} must be a positive scale", s.depth_unit_m)));
    }
});
message!(DepthFrame, 2, 1, |s| {
    let n = check_size("DepthFrame", s.width, s.height)?;
    finite("DepthFrame", "intrinsics", &s.intrinsics)?;
    let depth_m = &s.depth_m[..n];
    // A branch-free pass over blocks (it vectorizes: every subscriber checks 30 frames a
    // second); the first bad pixel is looked for only in a block that has one.
    let is_depth = |v: &f32| (*v >= 0.0) & (*v < f32::INFINITY);
    let bad_block = depth_m.chunks(256).position(|b| !b.iter().fold(true, |ok, v| ok & is_depth(v)));
    if let Some(block) = bad_block {
        let i = block * 256 + depth_m[block * 256..].iter().position(|v| !is_depth(v)).unwrap_or(0);
        return Err(bad("DepthFrame", format!("depth_m[{i}]"), format!("{} is not a depth in meters", s.depth_m[i])));
    }
});
message!(ArmState, 3, 1, |s| {
    finite("ArmState", "q", &s.q)?;
    finite("ArmState", "dq", &s.dq)?;
    finite("ArmState", "q_commanded", &s.q_commanded)?;
    s.tcp_in_base.validate("ArmState", "tcp_in_base")?;
    check_code("ArmState", "mode", s.mode, ArmMode::from_code)?;
    check_code("ArmState", "phase", s.phase, Phase::from_code)?;
});
message!(JointSetpoints, 4, |s| {
    if s.count == 0 || s.count as usize > SETPOINT_CHUNK {
        return Err(bad("JointSetpoints", "count", format!("{} is not in 1..={SETPOINT_CHUNK}", s.count)));
    }
    if s.dt_ns == 0 || s.dt_ns > 10_000_000 {
        return Err(bad("JointSetpoints", "dt_ns", format!("{} is not in 1..=10 ms", s.dt_ns)));
    }
    for i in 0..s.count as usize {
        finite("JointSetpoints", &format!("q[{i}]"), &s.q[i])?;
        finite("JointSetpoints", &format!("dq[{i}]"), &s.dq[i])?;
        check_code("JointSetpoints", &format!("phase[{i}]"), s.phase[i], Phase::from_code)?;
    }
    bool_byte("JointSetpoints", "last", s.last)?;
});
message!(GripperCommand, 5, |s| {
    check_code("GripperCommand", "action", s.action, GripperAction::from_code)?;
    for (f, v) in [("width_m", s.width_m), ("speed_m_s", s.speed_m_s), ("force_n", s.force_n)] {
        finite1("GripperCommand", f, v)?;
        if v < 0.0 {
            return Err(bad("GripperCommand", f, format!("{v} is negative")));
        }
    }
});
message!(GripperState, 6, 1, |s| {
    finite1("GripperState", "width_m", s.width_m)?;
    finite1("GripperState", "force_n", s.force_n)?;
    bool_byte("GripperState", "moving", s.moving)?;
    bool_byte("GripperState", "object_detected", s.object_detected)?;
    bool_byte("GripperState", "rotation_sensed", s.rotation_sensed)?;
    let r = s.in_hand_rotation_rad;
    if !(r.is_finite() && (0.0..=std::f32::consts::PI).contains(&r)) {
        return Err(bad("GripperState", "in_hand_rotation_rad", format!("{r} is not an angle in [0, pi] rad")));
    }
});
message!(GraspCommand, 7, |s| {
    s.grasp_in_base.validate("GraspCommand", "grasp_in_base")?;
    finite1("GraspCommand", "width_m", s.width_m)?;
    if !(0.0..=0.2).contains(&s.width_m) {
        return Err(bad("GraspCommand", "width_m", format!("{} m is not a gripper opening", s.width_m)));
    }
    finite1("GraspCommand", "depth_m", s.depth_m as f64)?;
    finite1("GraspCommand", "quality", s.quality as f64)?;
    if let Some(i) = s.crop.iter().position(|v| !v.is_finite()) {
        return Err(bad("GraspCommand", format!("crop[{i}]"), "is not finite"));
    }
});
message!(GraspOutcome, 8, OUTCOME_HISTORY, |s| {
    bool_byte("GraspOutcome", "success", s.success)?;
    s.grasp_in_base.validate("GraspOutcome", "grasp_in_base")?;
    finite1("GraspOutcome", "width_m", s.width_m)?;
    finite1("GraspOutcome", "force_n", s.force_n)?;
    finite1("GraspOutcome", "depth_m", s.depth_m as f64)?;
    if let Some(i) = s.crop.iter().position(|v| !v.is_finite()) {
        return Err(bad("GraspOutcome", format!("crop[{i}]"), "is not finite"));
    }
});
message!(GraspCandidates, 13, |s| {
    if s.count as usize > MAX_CANDIDATES {
        return Err(bad("GraspCandidates", "count", format!("{} is more than {MAX_CANDIDATES}", s.count)));
    }
    for i in 0..s.count as usize {
        s.grasp_in_base[i].validate("GraspCandidates", &format!("grasp_in_base[{i}]"))?;
        if !(s.quality[i].is_finite() && (0.0..=1.0).contains(&s.quality[i])) {
            return Err(bad("GraspCandidates", format!("quality[{i}]"), format!("{} is not in [0, 1]", s.quality[i])));
        }
        finite1("GraspCandidates", &format!("width_m[{i}]"), s.width_m[i] as f64)?;
    }
});
message!(Heartbeat, 9, |s| {
    s.node.validate("Heartbeat", "node")?;
    check_code("Heartbeat", "state", s.state, NodeState::from_code)?;
});
message!(EStop, 10, 1, |s| {
    bool_byte("EStop", "engaged", s.engaged)?;
    s.reason.validate("EStop", "reason")?;
});
message!(NewObject, 14, |s| {
    s.reason.validate("NewObject", "reason")?;
});
// The recent faults are kept for a late subscriber: a restarted recorder records the kill of
// the recorder before it (and the others again: `number` tells them apart).
message!(FaultInjected, 15, 16, |s| {
    s.node.validate("FaultInjected", "node")?;
    check_code("FaultInjected", "kind", s.kind, FaultKind::from_code)?;
});
message!(JointCommand, 11, |s| {
    finite("JointCommand", "q", &s.q)?;
    finite("JointCommand", "dq", &s.dq)?;
});
message!(JointState, 12, 1, |s| {
    finite("JointState", "q", &s.q)?;
    finite("JointState", "dq", &s.dq)?;
});

/// A message with every byte zero, on the heap: a valid starting value for every message
/// type here (only integers, floats and byte arrays), without a 1.2 MB stack temporary.
pub fn boxed_zeroed<T: Message>() -> Box<T> {
    // SAFETY: every `Message` in this crate consists of integers, floats and arrays of them,
    // for which all-zero bytes are a valid value.
    unsafe { Box::<T>::new_zeroed().assume_init() }
}

/// Zeroes a message in place (e.g. a loaned shared-memory sample) and returns it initialized.
pub fn zero_in_place<T: Message>(slot: &mut std::mem::MaybeUninit<T>) -> &mut T {
    // SAFETY: as in `boxed_zeroed`: all-zero is a valid value of every message type.
    unsafe {
        slot.as_mut_ptr().write_bytes(0, 1);
        slot.assume_init_mut()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn zeroed_messages_are_valid_except_where_a_size_is_required() {
        assert!(boxed_zeroed::<ArmState>().validate().is_err(), "a zero quaternion is not a rotation");
        assert!(boxed_zeroed::<JointCommand>().validate().is_ok());
        let e = boxed_zeroed::<DepthFrame>().validate().unwrap_err();
        assert_eq!(e.field, "width/height");
    }

    #[test]
    fn nan_fields_are_named() {
        let mut s = *boxed_zeroed::<JointSetpoints>();
        s.count = 3;
        s.dt_ns = 1_000_000;
        assert!(s.validate().is_ok());
        s.q[2][5] = f64::NAN;
        let e = s.validate().unwrap_err();
        assert_eq!(e.to_string(), "JointSetpoints.q[2][5]: NaN is not finite");
        s.q[2][5] = 0.0;
        s.phase[1] = 99;
        assert_eq!(s.validate().unwrap_err().field, "phase[1]");
    }

    #[test]
    fn depth_frame_rejects_nan_and_wrong_size() {
        let mut f = boxed_zeroed::<DepthFrame>();
        f.width = 640;
        f.height = 480;
        assert!(f.validate().is_ok());
        f.depth_m[1000] = f32::INFINITY;
        assert_eq!(f.validate().unwrap_err().field, "depth_m[1000]");
        f.depth_m[1000] = 0.5;
        // The first bad pixel is named, wherever it lies in its block; -0.0 is a depth.
        f.depth_m[5] = -0.0;
        for (i, v) in [(255, f32::NAN), (256, -1e-6), (257, f32::NEG_INFINITY), (640 * 480 - 1, f32::NAN)] {
            f.depth_m[i] = v;
            let after = (i + 7).min(FRAME_PIXELS - 1)..(i + 9).min(FRAME_PIXELS);
            f.depth_m[after.clone()].fill(f32::NAN);
            assert_eq!(f.validate().unwrap_err().field, format!("depth_m[{i}]"));
            f.depth_m[i..i + 1].fill(0.5);
            f.depth_m[after].fill(0.5);
        }
        assert!(f.validate().is_ok());
        f.width = 641;
        assert!(f.validate().is_err());
    }

    #[test]
    fn names_cut_on_char_boundaries_and_round_trip_json() {
        let n = Name::new(&"é".repeat(20));
        assert_eq!(n.as_str().len(), 32);
        let h = Header { seq: 7, stamp_ns: 99, frame_id: Name::new("panda_link0") };
        let json = serde_json::to_string(&h).unwrap();
        assert_eq!(json, r#"{"seq":7,"stamp_ns":99,"frame_id":"panda_link0"}"#);
        assert_eq!(serde_json::from_str::<Header>(&json).unwrap(), h);
    }

    #[test]
    fn big_arrays_round_trip_json() {
        let mut c = *boxed_zeroed::<GraspCommand>();
        c.crop[1023] = 0.25;
        c.grasp_in_base = Pose::IDENTITY;
        let back: GraspCommand = serde_json::from_str(&serde_json::to_string(&c).unwrap()).unwrap();
        assert_eq!(back, c);
        let e = serde_json::from_str::<GraspCommand>(&serde_json::to_string(&c).unwrap().replace("0.25]", "0.25,1.0]"));
        assert!(e.unwrap_err().to_string().contains("1024"));
    }

    #[test]
    fn codes_decode_or_fail() {
        assert_eq!(ArmMode::from_code(3), Some(ArmMode::Faulted));
        assert_eq!(ArmMode::from_code(17), None);
        assert_eq!(Phase::Lift.code(), 4);
    }

    #[test]
    fn pose_round_trips_through_nalgebra() {
        let iso = nalgebra::Isometry3::new(nalgebra::Vector3::new(0.1, -0.2, 0.3), nalgebra::Vector3::new(0.3, 0.2, -0.1));
        let back = Pose::from_isometry(&iso).to_isometry();
        assert!((back.translation.vector - iso.translation.vector).norm() < 1e-12);
        assert!(back.rotation.angle_to(&iso.rotation) < 1e-12);
    }
}
