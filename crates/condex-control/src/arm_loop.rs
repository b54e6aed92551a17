//! [`ArmLoop`]: one arm and its gripper under an [`ArmController`], one cycle per call, for
//! any [`Arm`] and [`Gripper`] backend. The caller owns the clock (a [`condex_hw::rt::Ticker`]
//! on a simulated or position-streamed arm; the robot's own state stream on a robot that
//! paces its 1 kHz loop) and the transport of its inputs and outputs (the cell's
//! `arm-control` node: the bus).
//!
//! Each cycle: read the arm (a reading far from every recent command is a tracking fault;
//! none for the backend's state timeout, of the loop's own running time, is a fault; a cycle
//! later than the backend's deadline while the arm moves brakes it and faults), apply the
//! e-stop messages, the grasp commands and the newest setpoint chunk, run the controller,
//! command the arm (only while it is followed), pass the gripper command on (clamped to the
//! hand's limits; only while idle or moving), read the gripper, and, on the cycle a grasp's
//! lift ends, decide its outcome from the gripper ([`grasp_held`]: the grasp trial's label).

use crate::controller::{ArmController, CycleOutput, StallClock};
use crate::device_clock::DeviceClock;
use condex_hw::{Arm, Deadlines, Gripper, GripperReading, GripperSetpoint, HwError, JointReading};
use condex_motion::{MotionError, Robot};
use condex_msgs::{ArmMode, GraspCommand, JointSetpoints, now_ns};
use nalgebra::Isometry3;
use serde::{Deserialize, Serialize};

/// The `[arm_control]` section of the cell config.
#[derive(Clone, Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ArmControlConfig {
    pub rate_hz: f64,
    pub spin_us: u64,
    pub realtime_priority: i32,
    pub setpoint_timeout_ms: u64,
    /// Overrides the backend's state timeout ([`Deadlines::state_timeout_ms`]); absent: the
    /// backend's.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub hardware_timeout_ms: Option<u64>,
    /// Overrides the backend's deadline ([`Deadlines::max_late_ms`]); absent: the backend's.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub max_late_ms: Option<u64>,
    pub min_grasp_width_m: f64,
    /// Absent in configs (and recordings) from before the check: off.
    #[serde(default = "rotation_check_off")]
    pub max_in_hand_rotation_deg: f64,
    pub max_gripper_force_n: f64,
}

fn rotation_check_off() -> f64 {
    180.0
}

impl ArmControlConfig {
    /// The backend's deadlines with this config's overrides.
    pub fn deadlines(&self, backend: Deadlines) -> Deadlines {
        Deadlines {
            state_timeout_ms: self.hardware_timeout_ms.unwrap_or(backend.state_timeout_ms),
            max_late_ms: self.max_late_ms.unwrap_or(backend.max_late_ms),
        }
    }
}

/// The most missed device ticks a cycle steps through (a robot stops itself after a few).
const MAX_CATCH_UP_TICKS: u64 = 20;
/// On an arm that holds itself ([`Arm::holds_itself`]), the cycles the command must stand
/// still with nothing to follow, and the arm on it (every joint within
/// [`HAND_OVER_TOLERANCE_RAD`], below 0.1 rad/s), before the motion is ended: the robot then
/// holds the arm where it is, which is then near the command: within the controller's sag
/// (a Franka's joints stand up to about 0.01 rad below their reference under gravity), and
/// well inside the tracking fault's 0.05 rad.
const HAND_OVER_CYCLES: u64 = 200;
const HAND_OVER_TOLERANCE_RAD: f64 = 0.02;

/// Why the loop could not start or go on.
#[derive(Debug, thiserror::Error)]
pub enum ControlError {
    #[error(transparent)]
    Hardware(#[from] HwError),
    #[error("the arm controller: {0}")]
    Limits(#[from] MotionError),
    #[error("no joint state from the arm after {0} s: is its driver (or sim-hw) running?")]
    NoFirstReading(u64),
}

/// A grasp whose lift just ended, and what the gripper says of it.
#[derive(Clone, Copy, Debug)]
pub struct Outcome {
    pub grasp_id: u64,
    pub success: bool,
    /// The gripper's reading it was judged on (`None`: the gripper never reported).
    pub gripper: Option<GripperReading>,
    /// The grasp command it executed, if this loop saw it (its crop is the planner's context).
    pub command: Option<GraspCommand>,
}

/// What the caller gives one cycle.
#[derive(Clone, Copy, Debug, Default)]
pub struct Inputs<'a> {
    /// E-stop messages since the last cycle, in order: engaged (true) or released.
    pub estops: &'a [bool],
    /// Grasp commands since the last cycle (kept to attach their crops to outcomes).
    pub grasp_commands: &'a [GraspCommand],
    /// The newest (validated) setpoint chunk, if one arrived.
    pub setpoints: Option<&'a JointSetpoints>,
    /// The newest gripper command, if one arrived.
    pub gripper: Option<GripperSetpoint>,
}

/// What one cycle did, for the caller's telemetry.
#[derive(Clone, Copy, Debug)]
pub struct Report {
    pub out: CycleOutput,
    /// The arm's newest reading (`None` until it reports).
    pub measured: Option<JointReading>,
    pub gripper: Option<GripperReading>,
    pub outcome: Option<Outcome>,
    /// Forward kinematics of the measured joints (of the command before a reading).
    pub tcp_in_base: Isometry3<f64>,
    /// The loop's time of this cycle, ns: the clock the motion's chunks are sampled on (the
    /// deadline on the loop's own ticker; the robot's ticks on a robot that paces the loop).
    pub control_time_ns: u64,
}

/// The grasp commands seen recently, to attach their crops to outcomes.
#[derive(Default)]
pub(crate) struct RecentCommands {
    commands: Vec<GraspCommand>,
}

impl RecentCommands {
    pub(crate) fn push(&mut self, c: GraspCommand) {
        if self.commands.len() >= 16 {
            self.commands.remove(0);
        }
        self.commands.push(c);
    }
    pub(crate) fn get(&self, grasp_id: u64) -> Option<&GraspCommand> {
        self.commands.iter().rev().find(|c| c.grasp_id == grasp_id)
    }
}

/// Whether the lifted object is held the way the models' training label counts a success:
/// the fingers stopped on something at least `min_width_m` wide, and it has not turned more
/// than `max_rotation_rad` in the hand (checked only where the gripper senses rotation).
pub fn grasp_held(g: &GripperReading, min_width_m: f64, max_rotation_rad: f64) -> bool {
    g.object_detected && g.width_m >= min_width_m && g.in_hand_rotation_rad.is_none_or(|r| r <= max_rotation_rad)
}

/// The gripper command within the hand's limits (opening `0..=max_opening_m`, speed
/// 1-200 mm/s, force `1..=max_force_n`); each clamped field counts once in `clamped`.
pub fn clamp_gripper(s: GripperSetpoint, max_opening_m: f64, max_force_n: f64, clamped: &mut u64) -> GripperSetpoint {
    let mut c = |v: f64, lo: f64, hi: f64| {
        let r = v.clamp(lo, hi);
        if r != v {
            *clamped += 1;
        }
        r
    };
    match s {
        GripperSetpoint::Move { width_m, speed_m_s } => {
            GripperSetpoint::Move { width_m: c(width_m, 0.0, max_opening_m), speed_m_s: c(speed_m_s, 0.001, 0.2) }
        }
        GripperSetpoint::Grasp { width_m, speed_m_s, force_n } => GripperSetpoint::Grasp {
            width_m: c(width_m, 0.0, max_opening_m),
            speed_m_s: c(speed_m_s, 0.001, 0.2),
            force_n: c(force_n, 1.0, max_force_n),
        },
        GripperSetpoint::Stop => GripperSetpoint::Stop,
    }
}

/// Waits (up to 30 s, polling every 2 ms) for an arm's first reading; `Ok(None)` when
/// `stop_requested` said so first.
pub(crate) fn first_reading(
    mut read: impl FnMut() -> Result<Option<JointReading>, HwError>,
    stop_requested: impl Fn() -> bool,
) -> Result<Option<JointReading>, ControlError> {
    const FIRST_READING_TIMEOUT_S: u64 = 30;
    let started = now_ns();
    loop {
        if let Some(r) = read()? {
            return Ok(Some(r));
        }
        if stop_requested() {
            return Ok(None);
        }
        if now_ns() - started > FIRST_READING_TIMEOUT_S * 1_000_000_000 {
            return Err(ControlError::NoFirstReading(FIRST_READING_TIMEOUT_S));
        }
        std::thread::sleep(std::time::Duration::from_millis(2));
    }
}

/// One arm and its gripper under the controller.
pub struct ArmLoop<A: Arm, G: Gripper> {
    arm: A,
    gripper: G,
    robot: Robot,
    config: ArmControlConfig,
    max_opening_m: f64,
    controller: ArmController,
    deadlines: Deadlines,
    /// This loop's own stalls: the hardware's silence counts only while the loop runs.
    clock: StallClock,
    /// The cycle's time on a device that paces the loop, and the device time of its last
    /// state.
    device_clock: DeviceClock,
    last_device_ns: Option<u64>,
    last_reading_ns: u64,
    stalled_at_reading_ns: u64,
    previous_mode: ArmMode,
    recent: RecentCommands,
    warned_no_rotation: bool,
    cycles: u64,
    /// Cycles the command has stood still with nothing to follow, and whether the motion was
    /// handed over to the arm (it holds itself).
    still_cycles: u64,
    handed_over: bool,
    /// Consecutive cycles that commanded the arm: the robot's clock runs on while a backend
    /// starts or ends a motion (a handshake), so missed ticks count as lateness only from the
    /// second command of a motion on.
    streamed_cycles: u64,
    /// Gripper command fields clamped to the hand's limits.
    pub gripper_clamped: u64,
    /// Device ticks the loop missed (on a robot that paces it: states it did not answer,
    /// stepped through afterwards), since start.
    pub device_ticks_missed: u64,
}

impl<A: Arm, G: Gripper> ArmLoop<A, G> {
    /// Waits (up to 30 s, polling every 2 ms) for the arm's first reading, and starts the
    /// controller where the arm is. `Ok(None)` when `stop_requested` said so first.
    /// `max_opening_m`: the hand's widest opening.
    pub fn start(
        mut arm: A,
        gripper: G,
        robot: Robot,
        config: ArmControlConfig,
        max_opening_m: f64,
        stop_requested: impl Fn() -> bool,
    ) -> Result<Option<Self>, ControlError> {
        let Some(first) = first_reading(|| arm.read(), stop_requested)? else { return Ok(None) };
        let dt_s = 1.0 / config.rate_hz;
        let limits = robot.limits().scaled(&arm.command_scale());
        let controller = ArmController::new(&limits, dt_s, config.setpoint_timeout_ms, &first.q)?;
        let deadlines = config.deadlines(arm.deadlines());
        tracing::info!(
            "controlling the arm from q = {:?}; its state may be {} ms old at most, a cycle {} ms late while it moves (the backend's: {:?})",
            first.q,
            deadlines.state_timeout_ms,
            deadlines.max_late_ms,
            arm.deadlines()
        );
        Ok(Some(Self {
            arm,
            gripper,
            robot,
            config,
            max_opening_m,
            controller,
            deadlines,
            clock: StallClock::new(dt_s),
            device_clock: DeviceClock::new(),
            last_device_ns: None,
            last_reading_ns: first.stamp_ns,
            stalled_at_reading_ns: 0,
            previous_mode: ArmMode::Idle,
            recent: RecentCommands::default(),
            warned_no_rotation: false,
            cycles: 0,
            still_cycles: 0,
            handed_over: false,
            streamed_cycles: 0,
            gripper_clamped: 0,
            device_ticks_missed: 0,
        }))
    }

    /// The arm backend.
    pub fn arm(&self) -> &A {
        &self.arm
    }

    pub fn controller(&self) -> &ArmController {
        &self.controller
    }

    /// The deadlines the loop keeps: the backend's, with the config's overrides.
    pub fn deadlines(&self) -> Deadlines {
        self.deadlines
    }

    /// Setpoints the controller ignored or rejected (stopping, faulted, e-stopped, jumps,
    /// gripper commands outside idle and moving).
    pub fn setpoints_ignored(&self) -> u64 {
        self.controller.setpoints_ignored
    }

    /// Commands the limits changed: arm commands clamped, non-finite ones, gripper fields.
    pub fn commands_clamped(&self) -> u64 {
        self.controller.commands_clamped + self.controller.non_finite_commands + self.gripper_clamped
    }

    /// One cycle with deadline `deadline_ns`, running `late_ns` after it.
    pub fn cycle(&mut self, deadline_ns: u64, late_ns: u64, inputs: Inputs) -> Result<Report, ControlError> {
        // The time this cycle really runs: a missed deadline's stall is credited now.
        self.clock.observe(deadline_ns + late_ns);
        self.cycles += 1;
        // Readings are stamped on receipt (this host's clock), so a peer's clock cannot hide
        // its silence.
        let measured = match self.arm.read() {
            Err(HwError::Fault { device, message }) => {
                self.controller.on_device_fault(&format!("{device}: {message}"));
                None
            }
            // A reading that is no position is a device fault: nothing is commanded on it.
            Ok(Some(m)) if !m.is_finite() => {
                self.controller.on_device_fault(&format!("the arm reported a non-finite joint state (q {:?}, dq {:?})", m.q, m.dq));
                None
            }
            r => r?,
        };
        // On a device that paces the loop, the time of this cycle is the device's (one tick per
        // tick while a motion is followed; on this host's clock while idle): the motion's
        // chunks are stamped in it (the trajectory node reads it from `ArmState`).
        // A state that comes more than a period after the last one (the loop missed states)
        // is answered as if the missed ticks had run: the controller steps through each, so
        // the command moves as far as the robot's clock did, with every step within the limits
        // (the robot differences it over the ticks that passed).
        let (cycle_ns, missed_ticks) = match measured.and_then(|m| m.device_time_ns.map(|d| (d, m.stamp_ns))) {
            Some((device_ns, received_ns)) => {
                let idle = !self.controller.has_motion() && !matches!(self.controller.mode(), ArmMode::Moving | ArmMode::Stopping);
                let now = self.device_clock.observe(device_ns, received_ns, idle);
                let period_ns = (1e9 / self.config.rate_hz) as u64;
                let ticks = self.last_device_ns.map_or(1, |last| (device_ns.saturating_sub(last) / period_ns).max(1));
                self.last_device_ns = Some(device_ns);
                (now, ticks - 1)
            }
            None => (deadline_ns, 0),
        };
        // How late this cycle is: after its ticker's deadline, or by the device's ticks it did
        // not answer while it streamed a motion (not those a motion's start or end took).
        let missed_streaming = if self.streamed_cycles >= 2 { missed_ticks } else { 0 };
        let late_ms = (late_ns / 1_000_000).max((missed_streaming as f64 * 1e3 / self.config.rate_hz) as u64);
        let missed_ticks = missed_ticks.min(MAX_CATCH_UP_TICKS - 1);
        if let Some(m) = measured
            && m.stamp_ns != self.last_reading_ns
        {
            self.last_reading_ns = m.stamp_ns;
            self.stalled_at_reading_ns = self.clock.stalled_ns;
            self.controller.on_measured(&m.q);
        }
        // Credited stalls stretch the timeout to at most 3x in wall time: a loop that is slow by
        // itself must not hide a dead driver for long.
        let hardware_timeout_ns = self.deadlines.state_timeout_ms * 1_000_000;
        let silent_ns = now_ns().saturating_sub(self.last_reading_ns);
        if silent_ns.saturating_sub(self.clock.stalled_ns - self.stalled_at_reading_ns) > hardware_timeout_ns
            || silent_ns > 3 * hardware_timeout_ns
        {
            self.controller.on_hardware_silent();
        }
        if late_ms > self.deadlines.max_late_ms {
            self.controller.on_deadline_missed(late_ms, self.deadlines.max_late_ms);
        }
        for &engaged in inputs.estops {
            self.controller.on_estop(engaged);
        }
        for c in inputs.grasp_commands {
            self.recent.push(*c);
        }
        // The missed ticks on the motion they were part of; then the new chunk, at this tick.
        let tick_ns = (1e9 / self.config.rate_hz) as u64;
        let mut lift_done = None;
        self.device_ticks_missed += missed_ticks;
        for k in (1..=missed_ticks).rev() {
            lift_done = lift_done.or(self.controller.cycle(cycle_ns.saturating_sub(k * tick_ns)).lift_done);
        }
        if let Some(chunk) = inputs.setpoints {
            self.controller.on_setpoints(chunk, cycle_ns);
        }
        let mut out = self.controller.cycle(cycle_ns);
        out.lift_done = out.lift_done.or(lift_done);
        // An arm that holds itself takes over once the command has stood still with nothing
        // to follow (idle, or stopped by an e-stop or a fault) for HAND_OVER_CYCLES; the next
        // command starts a new motion.
        let on_the_command = measured.is_some_and(|m| {
            (0..7)
                .all(|j| (m.q[j] - out.q[j]).abs() < HAND_OVER_TOLERANCE_RAD && m.dq[j].abs() < condex_msgs::ArmState::STILL_VELOCITY_RAD_S)
        });
        let still = self.controller.at_rest()
            && !self.controller.has_motion()
            && out.mode != ArmMode::Moving
            && out.mode != ArmMode::Stopping
            && (on_the_command || self.handed_over);
        self.still_cycles = if still { self.still_cycles + 1 } else { 0 };
        let hand_over = self.arm.holds_itself() && self.still_cycles > HAND_OVER_CYCLES;
        if hand_over != self.handed_over {
            self.handed_over = hand_over;
            if hand_over {
                tracing::info!("the arm stands still on its command with nothing to follow: the motion ends, the robot holds the arm");
            }
        }
        if self.controller.commanding() && !hand_over {
            self.streamed_cycles += 1;
            match self.arm.command(&out.q, &out.dq) {
                Err(HwError::Fault { device, message }) => self.controller.on_device_fault(&format!("{device}: {message}")),
                r => r?,
            }
        } else {
            self.streamed_cycles = 0;
            match self.arm.release() {
                Err(HwError::Fault { device, message }) => self.controller.on_device_fault(&format!("{device}: {message}")),
                r => r?,
            }
        }
        // A gripper that fails (its link, or a fault of its own) stops the arm under control:
        // the loop goes on, braking, and reports the arm faulted.
        if let Some(g) = inputs.gripper {
            if matches!(out.mode, ArmMode::Idle | ArmMode::Moving) {
                let s = clamp_gripper(g, self.max_opening_m, self.config.max_gripper_force_n, &mut self.gripper_clamped);
                if let Err(e) = self.gripper.command(&s) {
                    self.controller.on_gripper_fault(&e.to_string());
                }
            } else {
                self.controller.setpoints_ignored += 1;
            }
        }
        if out.mode == ArmMode::EStopped
            && (self.previous_mode != ArmMode::EStopped || self.cycles.is_multiple_of(100))
            && let Err(e) = self.gripper.command(&GripperSetpoint::Stop)
        {
            self.controller.on_gripper_fault(&e.to_string());
        }
        self.previous_mode = out.mode;
        let (gripper, gripper_read) = match GripperReading::checked(self.gripper.read(), "the gripper") {
            Ok(g) => (g, true),
            Err(e) => {
                self.controller.on_gripper_fault(&e.to_string());
                (None, false)
            }
        };
        // No outcome from a gripper that could not be read: it is no failed grasp.
        let outcome = out.lift_done.filter(|_| gripper_read).map(|grasp_id| self.outcome(grasp_id, gripper));
        let q_measured = measured.map_or(out.q, |m| m.q);
        Ok(Report { out, measured, gripper, outcome, tcp_in_base: self.robot.fk(&q_measured), control_time_ns: cycle_ns })
    }

    fn outcome(&mut self, grasp_id: u64, gripper: Option<GripperReading>) -> Outcome {
        judge_outcome(grasp_id, gripper, &self.config, &self.recent, &mut self.warned_no_rotation)
    }
}

/// The outcome of the grasp whose lift just ended, judged on the gripper's reading.
pub(crate) fn judge_outcome(
    grasp_id: u64,
    gripper: Option<GripperReading>,
    config: &ArmControlConfig,
    recent: &RecentCommands,
    warned_no_rotation: &mut bool,
) -> Outcome {
    let max_rotation_rad = config.max_in_hand_rotation_deg.to_radians();
    let success = gripper.is_some_and(|g| grasp_held(&g, config.min_grasp_width_m, max_rotation_rad));
    if gripper.is_some_and(|g| g.in_hand_rotation_rad.is_none()) && !*warned_no_rotation {
        *warned_no_rotation = true;
        tracing::warn!(
            "the gripper does not sense in-hand rotation: outcomes are judged by the finger width alone (arm_control.max_in_hand_rotation_deg is not checked)"
        );
    }
    tracing::info!(grasp_id, success, "grasp outcome after the lift (gripper {:?})", gripper);
    Outcome { grasp_id, success, gripper, command: recent.get(grasp_id).copied() }
}

#[cfg(test)]
mod tests {
    use super::*;

    use condex_msgs::Phase;
    use std::cell::RefCell;
    use std::rc::Rc;

    /// An arm that follows its commands exactly, one cycle late, and can fall silent.
    #[derive(Clone, Default)]
    struct TestArm {
        state: Rc<RefCell<ArmSide>>,
    }

    #[derive(Default)]
    struct ArmSide {
        q: Option<condex_motion::Joints>,
        commands: usize,
        silent: bool,
        /// The arm stopped itself (a reflex): commands fail with a fault.
        reflex: bool,
        releases: usize,
        /// The arm holds itself between motions (`Arm::holds_itself`).
        holds_itself: bool,
        /// Where the arm stands off its command (joint 1), rad.
        off_rad: f64,
        /// The device's clock, ms, on an arm that stamps its states with it.
        device_ms: Option<u64>,
    }

    impl Arm for TestArm {
        fn read(&mut self) -> Result<Option<JointReading>, HwError> {
            let s = self.state.borrow();
            let off = s.off_rad;
            Ok(if s.silent {
                None
            } else {
                s.q.map(|mut q| {
                    q[0] += off;
                    JointReading { q, dq: [0.0; 7], stamp_ns: now_ns(), device_time_ns: s.device_ms.map(|ms| ms * 1_000_000) }
                })
            })
        }
        fn command(&mut self, q: &condex_motion::Joints, _dq: &condex_motion::Joints) -> Result<(), HwError> {
            let mut s = self.state.borrow_mut();
            if s.reflex {
                return Err(HwError::Fault { device: "test arm".into(), message: "cartesian_reflex".into() });
            }
            s.commands += 1;
            s.q = Some(*q);
            Ok(())
        }
        fn release(&mut self) -> Result<(), HwError> {
            self.state.borrow_mut().releases += 1;
            Ok(())
        }
        fn holds_itself(&self) -> bool {
            self.state.borrow().holds_itself
        }
    }

    #[derive(Clone, Default)]
    struct TestGripper {
        reading: Rc<RefCell<Option<GripperReading>>>,
        commands: Rc<RefCell<Vec<GripperSetpoint>>>,
        /// The gripper reports a fault of its own on every call.
        faulted: Rc<RefCell<bool>>,
    }

    impl Gripper for TestGripper {
        fn read(&mut self) -> Result<Option<GripperReading>, HwError> {
            if *self.faulted.borrow() {
                return Err(HwError::Fault { device: "test gripper".into(), message: "gFLT 0x0E (overcurrent triggered)".into() });
            }
            Ok(*self.reading.borrow())
        }
        fn command(&mut self, setpoint: &GripperSetpoint) -> Result<(), HwError> {
            if *self.faulted.borrow() {
                return Err(HwError::Fault { device: "test gripper".into(), message: "gFLT 0x0E (overcurrent triggered)".into() });
            }
            self.commands.borrow_mut().push(*setpoint);
            Ok(())
        }
    }

    fn config() -> ArmControlConfig {
        ArmControlConfig {
            rate_hz: 1000.0,
            spin_us: 0,
            realtime_priority: 0,
            setpoint_timeout_ms: 20,
            hardware_timeout_ms: Some(20),
            max_late_ms: None,
            min_grasp_width_m: 0.002,
            max_in_hand_rotation_deg: 20.0,
            max_gripper_force_n: 70.0,
        }
    }

    fn started(arm: &TestArm, gripper: &TestGripper) -> ArmLoop<TestArm, TestGripper> {
        arm.state.borrow_mut().q = Some(Robot::panda().home());
        ArmLoop::start(arm.clone(), gripper.clone(), Robot::panda(), config(), 0.08, || false).unwrap().unwrap()
    }

    #[test]
    fn start_waits_for_the_arm_and_gives_up_on_a_stop_request() {
        let stopped = ArmLoop::start(TestArm::default(), TestGripper::default(), Robot::panda(), config(), 0.08, || true).unwrap();
        assert!(stopped.is_none(), "no reading and a stop request: no loop");
        let (arm, gripper) = (TestArm::default(), TestGripper::default());
        let l = started(&arm, &gripper);
        assert_eq!(l.controller().mode(), ArmMode::Idle);
    }

    #[test]
    fn a_silent_arm_is_a_fault_and_is_no_longer_commanded() {
        let (arm, gripper) = (TestArm::default(), TestGripper::default());
        let mut l = started(&arm, &gripper);
        let t0 = now_ns();
        l.cycle(t0, 0, Inputs::default()).unwrap();
        let commanded = arm.state.borrow().commands;
        assert!(commanded > 0);
        arm.state.borrow_mut().silent = true;
        std::thread::sleep(std::time::Duration::from_millis(80));
        let r = l.cycle(t0 + 80_000_000, 0, Inputs::default()).unwrap();
        assert_eq!(r.out.mode, ArmMode::Faulted);
        l.cycle(t0 + 81_000_000, 0, Inputs::default()).unwrap();
        assert_eq!(arm.state.borrow().commands, commanded, "nothing is sent to an arm that stopped answering");
    }

    #[test]
    fn a_reflex_faults_the_arm_which_is_then_released_and_never_commanded() {
        let (arm, gripper) = (TestArm::default(), TestGripper::default());
        let mut l = started(&arm, &gripper);
        let t0 = now_ns();
        l.cycle(t0, 0, Inputs::default()).unwrap();
        let commanded = arm.state.borrow().commands;
        arm.state.borrow_mut().reflex = true;
        // The cycle whose command the arm refuses is not an error that ends the loop; from the
        // next on the arm is faulted.
        l.cycle(t0 + 1_000_000, 0, Inputs::default()).unwrap();
        for i in 2..10 {
            let r = l.cycle(t0 + i * 1_000_000, 0, Inputs::default()).unwrap();
            assert_eq!(r.out.mode, ArmMode::Faulted);
        }
        let s = arm.state.borrow();
        assert_eq!(s.commands, commanded, "nothing is sent to an arm that stopped itself");
        assert_eq!(s.releases, 8, "each cycle without a command releases the arm");
    }

    #[test]
    fn a_failing_gripper_brakes_the_arm_under_control_and_the_loop_goes_on() {
        let (arm, gripper) = (TestArm::default(), TestGripper::default());
        let mut l = started(&arm, &gripper);
        let t0 = now_ns();
        l.cycle(t0, 0, Inputs::default()).unwrap();
        *gripper.faulted.borrow_mut() = true;
        let close = GripperSetpoint::Grasp { width_m: 0.0, speed_m_s: 0.1, force_n: 40.0 };
        let r = l.cycle(t0 + 1_000_000, 0, Inputs { gripper: Some(close), ..Inputs::default() }).unwrap();
        // The cycle's own command went out before the gripper failed; from then on it brakes.
        assert!(matches!(l.controller().mode(), ArmMode::Stopping | ArmMode::Faulted), "{:?}", l.controller().mode());
        assert!(r.gripper.is_none());
        let commanded = arm.state.borrow().commands;
        let mut mode = l.controller().mode();
        for i in 2..50 {
            mode = l.cycle(t0 + i * 1_000_000, 0, Inputs::default()).unwrap().out.mode;
        }
        assert_eq!(mode, ArmMode::Faulted, "braked to rest, then faulted");
        assert!(arm.state.borrow().commands > commanded, "the arm is still commanded while it brakes (it was at rest: it holds)");
    }

    #[test]
    fn an_estop_refuses_gripper_commands_and_stops_the_gripper() {
        let (arm, gripper) = (TestArm::default(), TestGripper::default());
        let mut l = started(&arm, &gripper);
        let t = now_ns();
        let close = GripperSetpoint::Grasp { width_m: 0.0, speed_m_s: 0.1, force_n: 500.0 };
        l.cycle(t, 0, Inputs { gripper: Some(close), ..Inputs::default() }).unwrap();
        assert_eq!(
            *gripper.commands.borrow(),
            vec![GripperSetpoint::Grasp { width_m: 0.0, speed_m_s: 0.1, force_n: 70.0 }],
            "clamped to the force limit"
        );
        assert_eq!(l.commands_clamped(), 1);
        l.cycle(t + 1_000_000, 0, Inputs { estops: &[true], gripper: Some(close), ..Inputs::default() }).unwrap();
        assert_eq!(gripper.commands.borrow().last(), Some(&GripperSetpoint::Stop));
        assert_eq!(gripper.commands.borrow().len(), 2, "the close was refused");
        assert_eq!(l.setpoints_ignored(), 1);
    }

    #[test]
    fn the_end_of_a_lift_is_an_outcome_with_the_command_and_the_gripper_verdict() {
        let (arm, gripper) = (TestArm::default(), TestGripper::default());
        let mut l = started(&arm, &gripper);
        *gripper.reading.borrow_mut() = Some(GripperReading {
            width_m: 0.03,
            force_n: 40.0,
            moving: false,
            object_detected: true,
            in_hand_rotation_rad: Some(0.05),
            stamp_ns: 0,
        });
        let home = Robot::panda().home();
        let mut chunk = *condex_msgs::boxed_zeroed::<JointSetpoints>();
        chunk.grasp_id = 9;
        chunk.dt_ns = 1_000_000;
        chunk.count = 10;
        chunk.last = 1;
        for k in 0..10 {
            chunk.q[k] = home;
            chunk.phase[k] = if k < 5 { Phase::Lift.code() } else { Phase::Place.code() };
        }
        let mut command = *condex_msgs::boxed_zeroed::<GraspCommand>();
        command.grasp_id = 9;
        command.object_id = 4;
        command.attempt = 2;
        command.crop[0] = 0.5;
        let t0 = now_ns();
        chunk.t0_ns = t0;
        let mut outcomes = Vec::new();
        for k in 0..10u64 {
            let inputs = Inputs {
                grasp_commands: if k == 0 { std::slice::from_ref(&command) } else { &[] },
                setpoints: (k == 0).then_some(&chunk),
                ..Inputs::default()
            };
            outcomes.extend(l.cycle(t0 + k * 1_000_000, 0, inputs).unwrap().outcome);
        }
        assert_eq!(outcomes.len(), 1, "one outcome per lift");
        let o = outcomes[0];
        assert!(o.success && o.grasp_id == 9);
        let c = o.command.expect("the command of the grasp");
        assert_eq!((c.object_id, c.attempt, c.crop[0]), (4, 2, 0.5));
    }

    /// A chunk of `count` samples at `q` from `t0_ns`, the motion's last.
    fn standing_chunk(grasp_id: u64, t0_ns: u64, q: condex_motion::Joints, count: usize) -> JointSetpoints {
        let mut chunk = *condex_msgs::boxed_zeroed::<JointSetpoints>();
        (chunk.grasp_id, chunk.t0_ns, chunk.dt_ns, chunk.count, chunk.last) = (grasp_id, t0_ns, 1_000_000, count as u32, 1);
        for k in 0..count {
            chunk.q[k] = q;
            chunk.phase[k] = Phase::Home.code();
        }
        chunk
    }

    /// A motion of joint 1 at 0.3 rad/s for 2 s from home, in one chunk.
    fn moving_chunk(t0_ns: u64) -> JointSetpoints {
        let home = Robot::panda().home();
        let mut chunk = *condex_msgs::boxed_zeroed::<JointSetpoints>();
        let count = 100;
        (chunk.grasp_id, chunk.t0_ns, chunk.dt_ns, chunk.count, chunk.last) = (3, t0_ns, 20_000_000, count as u32, 1);
        for k in 0..count {
            chunk.q[k] = home;
            chunk.q[k][0] += 0.3 * 0.02 * k as f64;
            chunk.phase[k] = Phase::Approach.code();
        }
        chunk
    }

    /// Runs the motion at 1 ms cycles for 300 ms, then one cycle `late_ms` late, then 600
    /// cycles more; the modes seen after the late cycle.
    fn late_in_a_motion(config: ArmControlConfig, late_ms: u64) -> (Vec<ArmMode>, u64) {
        let (arm, gripper) = (TestArm::default(), TestGripper::default());
        arm.state.borrow_mut().q = Some(Robot::panda().home());
        let mut l = ArmLoop::start(arm.clone(), gripper.clone(), Robot::panda(), config, 0.08, || false).unwrap().unwrap();
        let t0 = now_ns();
        let chunk = moving_chunk(t0);
        for k in 0..300u64 {
            let r =
                l.cycle(t0 + k * 1_000_000, 0, Inputs { setpoints: k.is_multiple_of(10).then_some(&chunk), ..Inputs::default() }).unwrap();
            assert!(k < 5 || r.out.mode == ArmMode::Moving, "cycle {k}: {:?}", r.out.mode);
        }
        // The trajectory node goes on sending (the chunk again, every 10 ms).
        let mut modes = vec![
            l.cycle(t0 + 300 * 1_000_000, late_ms * 1_000_000, Inputs { setpoints: Some(&chunk), ..Inputs::default() }).unwrap().out.mode,
        ];
        for k in 1..600u64 {
            let inputs = Inputs { setpoints: k.is_multiple_of(10).then_some(&chunk), ..Inputs::default() };
            modes.push(l.cycle(t0 + (300 + late_ms + k) * 1_000_000, 0, inputs).unwrap().out.mode);
        }
        (modes, l.controller().deadlines_missed)
    }

    #[test]
    fn a_cycle_past_the_backends_deadline_brakes_a_moving_arm_and_faults_it_and_one_within_does_not() {
        let config = || ArmControlConfig { hardware_timeout_ms: None, setpoint_timeout_ms: 100, ..config() };
        // The test arm keeps the default deadlines: 100 ms late at most while it moves.
        let (modes, missed) = late_in_a_motion(config(), 150);
        assert_eq!(modes[0], ArmMode::Stopping, "the late cycle starts a controlled stop");
        assert_eq!(missed, 1);
        assert_eq!(*modes.last().unwrap(), ArmMode::Faulted, "braked, then faulted: {:?}", &modes[..5]);
        assert!(modes.iter().all(|m| matches!(m, ArmMode::Stopping | ArmMode::Faulted)));
        let (modes, missed) = late_in_a_motion(config(), 60);
        assert_eq!(missed, 0);
        assert!(modes.iter().take(500).all(|m| *m == ArmMode::Moving), "60 ms late is within the deadline: {:?}", &modes[..5]);
        // The config's override tightens it.
        let (modes, missed) = late_in_a_motion(ArmControlConfig { max_late_ms: Some(40), ..config() }, 60);
        assert_eq!((modes[0], missed), (ArmMode::Stopping, 1));
        assert_eq!(*modes.last().unwrap(), ArmMode::Faulted);
    }

    #[test]
    fn a_non_finite_reading_faults_the_arm_which_is_then_never_commanded() {
        let (arm, gripper) = (TestArm::default(), TestGripper::default());
        let mut l = started(&arm, &gripper);
        let t0 = now_ns();
        l.cycle(t0, 0, Inputs::default()).unwrap();
        let commanded = arm.state.borrow().commands;
        arm.state.borrow_mut().off_rad = f64::NAN;
        for i in 1..10 {
            let r = l.cycle(t0 + i * 1_000_000, 0, Inputs::default()).unwrap();
            assert_eq!(r.out.mode, ArmMode::Faulted);
            assert!(r.measured.is_none_or(|m| m.q.iter().all(|v| v.is_finite())), "the bad reading is not passed on");
        }
        assert_eq!(arm.state.borrow().commands, commanded, "nothing is sent on a reading that is no position");
    }

    #[test]
    fn ticks_of_a_robots_clock_missed_in_a_motion_past_the_deadline_fault_the_arm_and_a_motions_start_does_not() {
        // A robot that stamps its states: 1 ms a state; its clock jumps `jump_ms` at cycle
        // `jump_at` while the loop is away. The motion starts at cycle `start`.
        let run = |start: u64, jump_at: u64, jump_ms: u64, holds_itself: bool| {
            let (arm, gripper) = (TestArm::default(), TestGripper::default());
            arm.state.borrow_mut().q = Some(Robot::panda().home());
            arm.state.borrow_mut().device_ms = Some(1000);
            arm.state.borrow_mut().holds_itself = holds_itself;
            let config = ArmControlConfig { hardware_timeout_ms: None, setpoint_timeout_ms: 100, max_late_ms: Some(20), ..config() };
            let mut l = ArmLoop::start(arm.clone(), gripper.clone(), Robot::panda(), config, 0.08, || false).unwrap().unwrap();
            let (mut modes, mut chunk) = (Vec::new(), None);
            for k in 0..start + 400 {
                let device_ms = 1000 + k + if k >= jump_at { jump_ms } else { 0 };
                arm.state.borrow_mut().device_ms = Some(device_ms);
                let inputs = Inputs { setpoints: chunk.as_ref().filter(|_| (k - start).is_multiple_of(10)), ..Inputs::default() };
                let r = l.cycle(now_ns(), 0, inputs).unwrap();
                // The motion is stamped on the loop's clock (the trajectory node reads it from
                // the arm state).
                if k + 1 == start {
                    chunk = Some(moving_chunk(r.control_time_ns + 1_000_000));
                }
                modes.push(r.out.mode);
            }
            (modes, l.controller().deadlines_missed)
        };
        let (modes, missed) = run(1, 200, 30, false);
        // Braked over the missed ticks (stepped through), then faulted.
        assert_eq!(missed, 1, "30 ms of the robot's clock missed mid-motion: {:?}", &modes[195..205]);
        assert!(modes[..200].iter().skip(5).all(|m| *m == ArmMode::Moving), "{:?}", &modes[..10]);
        assert!(
            matches!(modes[200], ArmMode::Stopping | ArmMode::Faulted) && *modes.last().unwrap() == ArmMode::Faulted,
            "{:?}",
            &modes[195..205]
        );
        let (modes, missed) = run(1, 200, 10, false);
        assert_eq!(missed, 0, "10 ms is within the deadline");
        assert!(modes[200..].iter().all(|m| *m == ArmMode::Moving));
        // An arm that holds itself is released at rest; the first command of the next motion
        // may block for the backend's handshake while the robot's clock runs on.
        let (modes, missed) = run(300, 301, 30, true);
        assert_eq!(missed, 0, "{:?}", &modes[298..305]);
        assert!(modes[310..].iter().all(|m| *m == ArmMode::Moving), "{:?}", &modes[298..320]);
    }

    #[test]
    fn a_late_cycle_of_an_arm_at_rest_is_counted_and_changes_nothing() {
        let (arm, gripper) = (TestArm::default(), TestGripper::default());
        let mut l = started(&arm, &gripper);
        let t0 = now_ns();
        l.cycle(t0, 0, Inputs::default()).unwrap();
        let r = l.cycle(t0 + 1_000_000, 500_000_000, Inputs::default()).unwrap();
        assert_eq!(r.out.mode, ArmMode::Idle);
        assert_eq!(l.controller().deadlines_missed, 1);
        assert_eq!(
            l.deadlines(),
            Deadlines { state_timeout_ms: 20, max_late_ms: 100 },
            "the config's state timeout, the backend's deadline"
        );
    }

    #[test]
    fn an_arm_that_holds_itself_is_released_after_a_finished_motion_and_commanded_again_for_the_next() {
        for holds_itself in [true, false] {
            let (arm, gripper) = (TestArm::default(), TestGripper::default());
            arm.state.borrow_mut().holds_itself = holds_itself;
            let mut l = started(&arm, &gripper);
            let home = Robot::panda().home();
            let t0 = now_ns();
            let first = standing_chunk(1, t0, home, 10);
            let mut t = t0;
            for k in 0..400u64 {
                t = t0 + k * 1_000_000;
                let r = l.cycle(t, 0, Inputs { setpoints: (k == 0).then_some(&first), ..Inputs::default() }).unwrap();
                assert_ne!(r.out.mode, ArmMode::Faulted);
                if k == 150 {
                    // The motion (10 ms) has ended, but not yet 200 cycles of standing still.
                    assert_eq!(arm.state.borrow().releases, 0, "holds_itself {holds_itself}");
                }
            }
            let (commands, releases) = (arm.state.borrow().commands, arm.state.borrow().releases);
            if holds_itself {
                assert!(releases > 100, "released once the command stood still with nothing to follow: {releases}");
            } else {
                assert_eq!(releases, 0, "an arm that does not hold itself is commanded all along");
            }
            // The next motion is commanded from the cycle its chunk arrives (it starts later).
            let next = standing_chunk(2, t + 20_000_000, home, 10);
            let r = l.cycle(t + 1_000_000, 0, Inputs { setpoints: Some(&next), ..Inputs::default() }).unwrap();
            assert_eq!(r.out.mode, ArmMode::Idle);
            assert_eq!(arm.state.borrow().commands, commands + 1, "holds_itself {holds_itself}");
            assert_eq!(arm.state.borrow().releases, releases);
        }
    }

    #[test]
    fn an_arm_that_holds_itself_but_stands_off_its_command_is_not_released() {
        let (arm, gripper) = (TestArm::default(), TestGripper::default());
        arm.state.borrow_mut().holds_itself = true;
        let mut l = started(&arm, &gripper);
        // 30 mrad behind its command: released, the robot would hold it there, off the command.
        arm.state.borrow_mut().off_rad = 0.03;
        let t0 = now_ns();
        for k in 0..400u64 {
            l.cycle(t0 + k * 1_000_000, 0, Inputs::default()).unwrap();
        }
        assert_eq!(arm.state.borrow().releases, 0);
        // On it again: released after the wait.
        arm.state.borrow_mut().off_rad = 0.001;
        for k in 400..700u64 {
            l.cycle(t0 + k * 1_000_000, 0, Inputs::default()).unwrap();
        }
        assert!(arm.state.borrow().releases > 50, "{}", arm.state.borrow().releases);
    }

    #[test]
    fn gripper_commands_are_clamped_to_the_hand() {
        let mut clamped = 0;
        let s = clamp_gripper(GripperSetpoint::Grasp { width_m: 0.2, speed_m_s: 0.1, force_n: 500.0 }, 0.08, 70.0, &mut clamped);
        assert_eq!(s, GripperSetpoint::Grasp { width_m: 0.08, speed_m_s: 0.1, force_n: 70.0 });
        assert_eq!(clamped, 2);
        let s = clamp_gripper(GripperSetpoint::Move { width_m: 0.03, speed_m_s: 0.0 }, 0.08, 70.0, &mut clamped);
        assert_eq!(s, GripperSetpoint::Move { width_m: 0.03, speed_m_s: 0.001 });
        assert_eq!(clamped, 3);
    }

    #[test]
    fn a_held_object_that_turned_in_the_hand_is_a_failure() {
        let g = |width_m: f64, object_detected: bool, rotation: Option<f64>| GripperReading {
            width_m,
            force_n: 40.0,
            moving: false,
            object_detected,
            in_hand_rotation_rad: rotation,
            stamp_ns: 0,
        };
        let max = 20f64.to_radians();
        assert!(grasp_held(&g(0.03, true, Some(0.1)), 0.002, max));
        assert!(!grasp_held(&g(0.03, true, Some(0.5)), 0.002, max), "turned 29 degrees");
        assert!(!grasp_held(&g(0.03, false, Some(0.0)), 0.002, max), "nothing between the fingers");
        assert!(!grasp_held(&g(0.001, true, Some(0.0)), 0.002, max), "closed to 1 mm");
        assert!(grasp_held(&g(0.03, true, None), 0.002, max), "a gripper without the sensor: the width decides");
    }
}
