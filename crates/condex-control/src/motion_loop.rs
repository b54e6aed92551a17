//! [`MotionLoop`]: an arm whose own controller executes whole motions ([`TrajectoryArm`]: a
//! ROS 2 `joint_trajectory_controller`, whose 1 kHz loop is the controller's) and its gripper,
//! one watch cycle per call.
//!
//! The trajectory node streams a planned motion as setpoint chunks, the same chunks
//! [`crate::ArmLoop`] follows sample by sample. Here they are assembled into the whole motion,
//! which is checked before it leaves: every sample within the robot model's position,
//! velocity, acceleration and jerk limits ([`check_limits`]), and its first sample where the
//! arm stands. It is sent once, at its start time. Then, each cycle:
//!
//! - **Progress.** The loop's place on the motion (`tau`) advances by the cycle's time times
//!   the controller's progress rate ([`TrajectoryArm::progress_rate`]: a UR's speed scaling).
//!   The loop's time (`control_time_ns`: the motion's start plus `tau`) is what the trajectory
//!   node plays the phases and the gripper commands on, so they follow the arm, however the
//!   controller slows it.
//! - **Tracking.** Each new reading must lie within `tracking_tolerance_rad` (every joint) of
//!   the motion somewhere between `max_lag_ms` behind `tau` and a little ahead of it: the
//!   readings lag the reference by the controller's tracking and the transport. Farther off,
//!   the arm is stopped and faulted.
//! - **End.** Once `tau` reaches the motion's end and the arm stands on its last sample
//!   (within [`START_TOLERANCE_RAD`], nearly still: where a next motion may start) the loop is
//!   idle again; an arm that does not get there within `settle_timeout_ms` is faulted.
//! - **Outcome.** On the cycle the lift phase ends, the grasp's outcome is decided from the
//!   gripper ([`crate::grasp_held`], as for a streamed arm).
//!
//! A stop (a fault, an e-stop, a gripper that fails) is the controller's own kind: a one-point
//! trajectory to the braking position, reached at half the model's acceleration
//! ([`TrajectoryArm::stop`]). The release of the e-stop resets a stopped arm once it is at
//! rest. An arm silent for its backend's state timeout ([`TrajectoryArm::state_timeout_ms`],
//! or `arm_control.hardware_timeout_ms`) is faulted; the controller keeps the motion's cycles,
//! so `arm_control.max_late_ms` does not apply.

use crate::arm_loop::{ArmControlConfig, ControlError, Inputs, Outcome, RecentCommands, Report, clamp_gripper, judge_outcome};
use crate::controller::CycleOutput;
use condex_hw::{Gripper, GripperReading, GripperSetpoint, HwError, JointReading, TrajectoryArm};
use condex_motion::{DOF, JointLimits, JointSample, Joints, Robot, check_limits};
use condex_msgs::{ArmMode, ArmState, JointSetpoints, Phase, now_ns};
use serde::{Deserialize, Serialize};

/// How the loop watches a motion it handed to the arm's controller.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MotionWatch {
    /// The farthest any joint may be from the motion, rad.
    pub tracking_tolerance_rad: f64,
    /// How far the readings may lag the motion (the controller's tracking and the transport), ms.
    pub max_lag_ms: u64,
    /// How long the arm may take to stand on the motion's last sample after its end, ms.
    pub settle_timeout_ms: u64,
}

impl Default for MotionWatch {
    fn default() -> Self {
        MotionWatch { tracking_tolerance_rad: 0.05, max_lag_ms: 150, settle_timeout_ms: 2000 }
    }
}

/// The longest motion the loop assembles: 120 s at 1 kHz.
pub const MAX_MOTION_SAMPLES: usize = 120_000;
/// How far ahead of `tau` a reading may be (the controller runs a little ahead of the watch).
const LEAD_NS: f64 = 20e6;
/// The latest a motion may start after its start time.
const MAX_START_DELAY_NS: u64 = 50_000_000;
/// The share of the model's acceleration a stop brakes with.
const STOP_ACCELERATION_SHARE: f64 = 0.5;
/// The shortest stop the controller is given, s.
const MIN_STOP_S: f64 = 0.05;
/// How far a motion's first sample may be from where the arm stands: the controller splines
/// from its own state to the first point one period in, so an offset becomes a jump.
pub const START_TOLERANCE_RAD: f64 = 0.01;
/// The fastest a joint may move when a motion starts (the arm at rest), rad/s.
const START_SPEED_RAD_S: f64 = 0.05;
/// A motion starts and ends at rest: the speed its first and last samples may have, rad/s
/// (a planned motion's are exactly 0; Jazzy's controller refuses a motion that does not end at
/// rest).
const REST_SAMPLE_SPEED_RAD_S: f64 = 1e-6;

/// A motion being assembled from its chunks.
struct Assembly {
    grasp_id: u64,
    t0_ns: u64,
    dt_ns: u64,
    phases: Vec<Phase>,
    samples: Vec<JointSample>,
}

/// A whole motion, checked: waiting for its start, or handed to the controller.
struct Active {
    grasp_id: u64,
    t0_ns: u64,
    dt_ns: u64,
    phases: Vec<Phase>,
    samples: Vec<JointSample>,
    started: bool,
    /// The loop's place on the motion, ns from its start.
    tau_ns: f64,
    /// When `tau` reached the end (this host's clock).
    ended_ns: Option<u64>,
    last_phase: Phase,
}

impl Active {
    fn duration_ns(&self) -> f64 {
        (self.samples.len() - 1) as f64 * self.dt_ns as f64
    }
    fn index(&self, tau_ns: f64) -> usize {
        ((tau_ns.max(0.0) / self.dt_ns as f64) as usize).min(self.samples.len() - 1)
    }
}

/// An arm whose controller follows whole motions, and its gripper, under the watch.
pub struct MotionLoop<A: TrajectoryArm, G: Gripper> {
    arm: A,
    gripper: G,
    robot: Robot,
    limits: JointLimits,
    config: ArmControlConfig,
    watch: MotionWatch,
    max_opening_m: f64,
    mode: ArmMode,
    /// Where the arm is held when no motion runs (the newest reading at rest, or the braking position).
    hold_q: Joints,
    assembly: Option<Assembly>,
    motion: Option<Active>,
    measured: Option<JointReading>,
    last_reading_ns: u64,
    /// No new reading for this long is a lost arm (the backend's, or the config's override).
    state_timeout_ns: u64,
    last_cycle_ns: Option<u64>,
    estop: bool,
    /// An e-stop release not yet acted on: the reset waits for the arm at rest and a fresh
    /// reading.
    release_pending: bool,
    /// The grasp whose motion was refused: its further chunks are ignored.
    refused_grasp: Option<u64>,
    /// The grasp of the newest motion (kept after it ends, as `ArmState::grasp_id`).
    grasp_id: u64,
    recent: RecentCommands,
    warned_no_rotation: bool,
    previous_mode: ArmMode,
    cycles: u64,
    /// Setpoint chunks and gripper commands refused (a gap in a motion, a motion that broke a
    /// limit or did not start where the arm is, anything while stopped).
    pub setpoints_ignored: u64,
    /// Gripper command fields clamped to the hand's limits.
    pub gripper_clamped: u64,
    /// Resets (e-stop releases that brought the arm back to idle).
    pub resets: u64,
}

impl<A: TrajectoryArm, G: Gripper> MotionLoop<A, G> {
    /// Waits (up to 30 s, polling every 2 ms) for the arm's first reading; `Ok(None)` when
    /// `stop_requested` said so first. `max_opening_m`: the hand's widest opening.
    pub fn start(
        mut arm: A,
        gripper: G,
        robot: Robot,
        config: ArmControlConfig,
        watch: MotionWatch,
        max_opening_m: f64,
        stop_requested: impl Fn() -> bool,
    ) -> Result<Option<Self>, ControlError> {
        let Some(first) = crate::arm_loop::first_reading(|| arm.read(), stop_requested)? else { return Ok(None) };
        let state_timeout_ms = config.hardware_timeout_ms.unwrap_or(arm.state_timeout_ms());
        tracing::info!("watching the arm's controller from q = {:?}; its state may be {state_timeout_ms} ms old at most", first.q);
        let mut l = Self {
            arm,
            gripper,
            limits: robot.limits().clone(),
            robot,
            config,
            watch,
            max_opening_m,
            mode: ArmMode::Idle,
            hold_q: first.q,
            assembly: None,
            motion: None,
            measured: Some(first),
            last_reading_ns: first.stamp_ns,
            state_timeout_ns: state_timeout_ms * 1_000_000,
            last_cycle_ns: None,
            estop: false,
            release_pending: false,
            refused_grasp: None,
            grasp_id: 0,
            recent: RecentCommands::default(),
            warned_no_rotation: false,
            previous_mode: ArmMode::Idle,
            cycles: 0,
            setpoints_ignored: 0,
            gripper_clamped: 0,
            resets: 0,
        };
        // A controller still running a motion (of an arm-control that died) is stopped: nothing
        // watches it.
        if !at_rest(&first) {
            l.stop(ArmMode::Faulted, "the arm was moving when arm-control started (a motion nothing watches)");
        }
        Ok(Some(l))
    }

    /// Stops the arm if a motion runs: arm-control is ending, and nothing would watch it.
    pub fn shutdown(&mut self) {
        let moving = self.motion.as_ref().is_some_and(|m| m.started) || self.measured.is_some_and(|m| !at_rest(&m));
        if moving && !matches!(self.mode, ArmMode::Faulted | ArmMode::EStopped) {
            self.stop(ArmMode::Faulted, "arm-control is ending with the arm moving");
        }
    }

    pub fn arm(&self) -> &A {
        &self.arm
    }

    pub fn mode(&self) -> ArmMode {
        self.mode
    }

    /// Takes one setpoint chunk: the next piece of the motion being assembled, or the first
    /// of a new one. The chunk that ends a motion has it checked and, if it passes, scheduled.
    pub fn on_chunk(&mut self, c: &JointSetpoints) {
        if !matches!(self.mode, ArmMode::Idle) || self.motion.as_ref().is_some_and(|m| m.started) {
            self.refuse(c.grasp_id, &format!("the arm is {} (a whole-motion arm takes one motion at a time)", self.describe_mode()));
            return;
        }
        if self.refused_grasp == Some(c.grasp_id) {
            self.setpoints_ignored += 1;
            return;
        }
        if self.motion.as_ref().is_some_and(|m| m.grasp_id == c.grasp_id) {
            // The scheduled motion's chunks again: it is whole already.
            self.setpoints_ignored += 1;
            return;
        }
        let n = (c.count as usize).min(c.q.len());
        let dt_ns = u64::from(c.dt_ns);
        let continues = self.assembly.as_ref().filter(|a| a.grasp_id == c.grasp_id && a.dt_ns == dt_ns).map(|a| {
            let next_ns = a.t0_ns + a.samples.len() as u64 * a.dt_ns;
            (next_ns, a.t0_ns)
        });
        let skip = match continues {
            // A chunk that reaches back over samples already taken contributes the rest.
            Some((next_ns, t0_ns)) if c.t0_ns >= t0_ns && c.t0_ns <= next_ns && (next_ns - c.t0_ns).is_multiple_of(dt_ns) => {
                ((next_ns - c.t0_ns) / dt_ns) as usize
            }
            Some((next_ns, _)) => {
                self.assembly = None;
                self.refuse(c.grasp_id, &format!("a chunk went missing (expected one from {next_ns} ns, got one from {} ns)", c.t0_ns));
                return;
            }
            None => {
                if dt_ns == 0 || n == 0 {
                    self.refuse(c.grasp_id, "an empty chunk or one without a sample period");
                    return;
                }
                // A motion starts at rest: a chunk from its middle (its first ones lost) is no start.
                if c.dq[0].iter().any(|v| v.abs() > REST_SAMPLE_SPEED_RAD_S) {
                    self.refuse(c.grasp_id, "its first chunk went missing (the first one that came starts in motion)");
                    return;
                }
                self.assembly = Some(Assembly { grasp_id: c.grasp_id, t0_ns: c.t0_ns, dt_ns, phases: Vec::new(), samples: Vec::new() });
                0
            }
        };
        let a = self.assembly.as_mut().expect("assembly");
        if a.samples.len() + n.saturating_sub(skip) > MAX_MOTION_SAMPLES {
            let id = a.grasp_id;
            self.assembly = None;
            self.refuse(id, &format!("the motion is longer than {MAX_MOTION_SAMPLES} samples"));
            return;
        }
        for k in skip..n {
            let phase = Phase::from_code(c.phase[k]).unwrap_or(Phase::None);
            a.phases.push(phase);
            a.samples.push(JointSample { q: c.q[k], dq: c.dq[k], ddq: [0.0; DOF] });
        }
        if c.last == 1 {
            let a = self.assembly.take().expect("assembly");
            self.schedule(a);
        }
    }

    /// Checks an assembled motion and keeps it for its start time.
    fn schedule(&mut self, mut a: Assembly) {
        let dt_s = a.dt_ns as f64 * 1e-9;
        // The chunks carry positions and velocities; the accelerations are their (central)
        // differences.
        let n = a.samples.len();
        for k in 0..n {
            let (before, after) = (a.samples[k.saturating_sub(1)].dq, a.samples[(k + 1).min(n - 1)].dq);
            let span_s = ((k + 1).min(n - 1) - k.saturating_sub(1)) as f64 * dt_s;
            a.samples[k].ddq = if span_s > 0.0 { std::array::from_fn(|j| (after[j] - before[j]) / span_s) } else { [0.0; DOF] };
        }
        let (first, last) = (a.samples[0], a.samples[n - 1]);
        if first.dq.iter().chain(&last.dq).any(|v| v.abs() > REST_SAMPLE_SPEED_RAD_S) {
            self.refuse(a.grasp_id, "the motion does not start and end at rest");
            return;
        }
        if let Err(v) = check_limits(&a.samples, &self.limits, dt_s) {
            self.refuse(a.grasp_id, &format!("the motion breaks the robot's limits: {v}"));
            return;
        }
        if let Some(why) = self.start_mismatch(&first.q) {
            self.refuse(a.grasp_id, &why);
            return;
        }
        tracing::info!(grasp_id = a.grasp_id, "motion checked: {} samples, {:.2} s", a.samples.len(), (a.samples.len() - 1) as f64 * dt_s);
        self.motion = Some(Active {
            grasp_id: a.grasp_id,
            t0_ns: a.t0_ns,
            dt_ns: a.dt_ns,
            phases: a.phases,
            samples: a.samples,
            started: false,
            tau_ns: 0.0,
            ended_ns: None,
            last_phase: Phase::None,
        });
    }

    /// Why a motion from `q` cannot start now: the arm stands elsewhere, or moves.
    fn start_mismatch(&self, q: &Joints) -> Option<String> {
        let Some(m) = self.measured else { return Some("no joint state from the arm".into()) };
        let (joint, off) = worst(q, &m.q);
        if off > START_TOLERANCE_RAD {
            return Some(format!("the motion starts {off:.4} rad from where the arm is (joint {})", joint + 1));
        }
        let speed = m.dq.iter().fold(0.0f64, |a, v| a.max(v.abs()));
        (speed > START_SPEED_RAD_S).then(|| format!("the arm moves ({speed:.3} rad/s) where the motion starts at rest"))
    }

    fn refuse(&mut self, grasp_id: u64, why: &str) {
        self.refused_grasp = Some(grasp_id);
        self.setpoints_ignored += 1;
        if self.setpoints_ignored <= 5 || self.setpoints_ignored.is_power_of_two() {
            tracing::warn!(grasp_id, refused = self.setpoints_ignored, "motion refused: {why}");
        }
    }

    fn describe_mode(&self) -> &'static str {
        if self.motion.as_ref().is_some_and(|m| m.started) { "moving" } else { self.mode.name() }
    }

    /// Stops the arm where it brakes to, and enters `mode`.
    fn stop(&mut self, mode: ArmMode, why: &str) {
        if matches!(self.mode, ArmMode::Faulted | ArmMode::EStopped) && mode == ArmMode::Faulted {
            return;
        }
        let started = self.motion.as_ref().filter(|m| m.started);
        let was_moving = started.is_some();
        let reference = started.map(|m| {
            let s = m.samples[m.index(m.tau_ns)];
            (s.q, s.dq)
        });
        self.motion = None;
        self.assembly = None;
        if mode == ArmMode::Faulted {
            tracing::error!("{why}: stopping the arm, faulted");
        } else {
            tracing::warn!("{why}: stopping the arm");
        }
        self.mode = mode;
        // Where the arm is and how fast it goes: the newest reading, unless it is stale (the
        // arm fell silent) and a motion ran, whose reference at `tau` the controller was
        // following. The braking time covers the faster of the reading's and the
        // reference's speeds (a driver may report no velocities).
        let reference = reference.map(|(q, dq)| JointSample { q, dq, ddq: [0.0; DOF] });
        let stale = now_ns().saturating_sub(self.last_reading_ns) > self.state_timeout_ns;
        let (q, dq) = match (self.measured, reference) {
            (_, Some(r)) if stale => (r.q, r.dq),
            (Some(m), _) => (m.q, m.dq),
            (None, _) => (self.hold_q, [0.0; DOF]),
        };
        let ref_dq = reference.map_or([0.0; DOF], |r| r.dq);
        let within_s = (0..DOF)
            .map(|j| dq[j].abs().max(ref_dq[j].abs()) / (STOP_ACCELERATION_SHARE * self.limits.acceleration[j]))
            .fold(MIN_STOP_S, f64::max);
        let braked: Joints = std::array::from_fn(|j| q[j] + 0.5 * dq[j] * within_s);
        self.hold_q = self.limits.clamp(&braked);
        let moving = was_moving || dq.iter().any(|v| v.abs() > ArmState::STILL_VELOCITY_RAD_S);
        if (moving || mode == ArmMode::EStopped)
            && let Err(e) = self.arm.stop(&self.hold_q, within_s)
        {
            tracing::error!("the stop could not be sent: {e}");
        }
    }

    /// One cycle at `host_ns` (this host's clock).
    pub fn cycle(&mut self, host_ns: u64, inputs: Inputs) -> Result<Report, ControlError> {
        self.cycles += 1;
        let elapsed_ns = self.last_cycle_ns.map_or(0, |l| host_ns.saturating_sub(l));
        self.last_cycle_ns = Some(host_ns);
        let fresh = match self.arm.read() {
            Err(HwError::Fault { device, message }) => {
                self.stop(ArmMode::Faulted, &format!("{device}: {message}"));
                None
            }
            Ok(Some(m)) if !m.is_finite() => {
                if self.mode != ArmMode::Faulted {
                    self.stop(ArmMode::Faulted, &format!("the arm reported a non-finite joint state (q {:?}, dq {:?})", m.q, m.dq));
                }
                None
            }
            r => r?.filter(|m| m.stamp_ns != self.last_reading_ns),
        };
        if let Some(m) = fresh {
            self.measured = Some(m);
            self.last_reading_ns = m.stamp_ns;
        }
        let silent_ns = now_ns().saturating_sub(self.last_reading_ns);
        if silent_ns > self.state_timeout_ns && self.mode != ArmMode::Faulted {
            let silent_ms = silent_ns / 1_000_000;
            self.stop(ArmMode::Faulted, &format!("no joint state from the arm for {silent_ms} ms"));
        }
        for &engaged in inputs.estops {
            self.on_estop(engaged);
        }
        self.try_reset();
        for c in inputs.grasp_commands {
            self.recent.push(*c);
        }
        if let Some(c) = inputs.setpoints {
            self.on_chunk(c);
        }
        let progress = self.arm.progress_rate();
        let lift_done = self.follow(host_ns, elapsed_ns, progress, fresh.is_some());
        self.pass_gripper(inputs.gripper);
        self.previous_mode = self.mode;
        let (gripper, gripper_read) = match GripperReading::checked(self.gripper.read(), "the gripper") {
            Ok(g) => (g, true),
            Err(e) => {
                self.stop(ArmMode::Faulted, &format!("the gripper failed: {e}"));
                (None, false)
            }
        };
        let outcome = lift_done.filter(|_| gripper_read).map(|id| self.outcome(id, gripper));
        let (reference, phase, control_time_ns) = match &self.motion {
            Some(m) if m.started => {
                let s = m.samples[m.index(m.tau_ns)];
                (s, m.phases[m.index(m.tau_ns)], m.t0_ns + m.tau_ns as u64)
            }
            _ => (JointSample::at_rest(self.hold_q), Phase::None, host_ns),
        };
        let mode = if self.motion.as_ref().is_some_and(|m| m.started) { ArmMode::Moving } else { self.mode };
        let out = CycleOutput { q: reference.q, dq: reference.dq, mode, phase, grasp_id: self.grasp_id, lift_done };
        let q_measured = self.measured.map_or(reference.q, |m| m.q);
        Ok(Report { out, measured: self.measured, gripper, outcome, tcp_in_base: self.robot.fk(&q_measured), control_time_ns })
    }

    fn on_estop(&mut self, engaged: bool) {
        if engaged {
            if !self.estop {
                self.estop = true;
                self.stop(ArmMode::EStopped, "e-stop engaged");
            }
            return;
        }
        self.estop = false;
        if matches!(self.mode, ArmMode::EStopped | ArmMode::Faulted) {
            self.release_pending = true;
            self.try_reset();
        }
    }

    /// A pending release resets the arm once it stands still and its joint state is fresh.
    fn try_reset(&mut self) {
        if !self.release_pending || self.estop || !matches!(self.mode, ArmMode::EStopped | ArmMode::Faulted) {
            return;
        }
        let fresh = now_ns().saturating_sub(self.last_reading_ns) <= self.state_timeout_ns;
        match self.measured {
            Some(m) if fresh && at_rest(&m) => {
                self.release_pending = false;
                self.mode = ArmMode::Idle;
                self.hold_q = m.q;
                self.refused_grasp = None;
                self.resets += 1;
                tracing::info!("reset: the arm is idle at q = {:?}", self.hold_q);
            }
            _ if self.cycles.is_multiple_of(500) => {
                tracing::warn!("reset waiting: the arm must stand still with a fresh joint state");
            }
            _ => {}
        }
    }

    /// Starts the scheduled motion when due, advances `tau` and checks the arm against it.
    /// Returns the grasp whose lift just ended.
    fn follow(&mut self, now_ns: u64, elapsed_ns: u64, progress: f64, fresh: bool) -> Option<u64> {
        if self.mode != ArmMode::Idle {
            return None;
        }
        let Some(m) = self.motion.as_mut() else {
            if let Some(r) = self.measured {
                self.hold_q = r.q;
            }
            return None;
        };
        if !m.started {
            if now_ns < m.t0_ns {
                return None;
            }
            let (id, late_ns) = (m.grasp_id, now_ns - m.t0_ns);
            if late_ns > MAX_START_DELAY_NS {
                self.motion = None;
                self.refuse(id, &format!("it was ready {} ms after its start time", late_ns / 1_000_000));
                return None;
            }
            let start_q = m.samples[0].q;
            if let Some(why) = self.start_mismatch(&start_q) {
                self.motion = None;
                self.refuse(id, &format!("at its start, {why}"));
                return None;
            }
            let m = self.motion.as_mut().expect("motion");
            if let Err(e) = self.arm.execute(&m.samples, m.dt_ns as f64 * 1e-9) {
                self.stop(ArmMode::Faulted, &format!("the motion could not be sent: {e}"));
                return None;
            }
            m.started = true;
            self.grasp_id = id;
            tracing::info!(grasp_id = id, "motion sent to the arm's controller");
            return None;
        }
        let rate = if progress.is_finite() { progress.clamp(0.0, 1.0) } else { 1.0 };
        m.tau_ns = (m.tau_ns + elapsed_ns as f64 * rate).min(m.duration_ns());
        let phase = m.phases[m.index(m.tau_ns)];
        let mut lift_done = (m.last_phase == Phase::Lift && phase != Phase::Lift).then_some(m.grasp_id);
        m.last_phase = phase;
        if m.tau_ns >= m.duration_ns() && m.ended_ns.is_none() {
            m.ended_ns = Some(now_ns);
            if phase == Phase::Lift {
                lift_done = Some(m.grasp_id);
            }
        }
        let measured = self.measured?;
        let tol = self.watch.tracking_tolerance_rad;
        let mut fault = None;
        if fresh {
            let lo = m.index(m.tau_ns - self.watch.max_lag_ms as f64 * 1e6);
            let hi = m.index(m.tau_ns + LEAD_NS);
            let (off, k) = (lo..=hi)
                .map(|k| (worst(&m.samples[k].q, &measured.q).1, k))
                .fold((f64::INFINITY, lo), |a, b| if b.0 < a.0 { b } else { a });
            if off > tol {
                let (joint, _) = worst(&m.samples[k].q, &measured.q);
                fault = Some(format!(
                    "tracking: the arm is {off:.3} rad from its motion (joint {} at {:.4} rad; the motion at {:.3} s of {:.3} s)",
                    joint + 1,
                    measured.q[joint],
                    m.tau_ns * 1e-9,
                    m.duration_ns() * 1e-9
                ));
            }
        }
        if fault.is_none()
            && let Some(ended_ns) = m.ended_ns
        {
            let last = m.samples[m.samples.len() - 1].q;
            // Done when the arm stands where the next motion may start from.
            let on_it = worst(&last, &measured.q).1 <= START_TOLERANCE_RAD && measured.dq.iter().all(|v| v.abs() < START_SPEED_RAD_S);
            if on_it {
                tracing::info!(grasp_id = m.grasp_id, "motion done: the arm stands on its last sample");
                self.hold_q = last;
                self.motion = None;
            } else if now_ns.saturating_sub(ended_ns) > self.watch.settle_timeout_ms * 1_000_000 {
                fault = Some(format!("the arm did not reach the motion's end within {} ms", self.watch.settle_timeout_ms));
            }
        }
        if let Some(why) = fault {
            self.stop(ArmMode::Faulted, &why);
        }
        lift_done
    }

    /// The gripper command, clamped, while idle or moving; the gripper stopped while e-stopped.
    fn pass_gripper(&mut self, command: Option<GripperSetpoint>) {
        if let Some(g) = command {
            if self.mode == ArmMode::Idle {
                let s = clamp_gripper(g, self.max_opening_m, self.config.max_gripper_force_n, &mut self.gripper_clamped);
                if let Err(e) = self.gripper.command(&s) {
                    self.stop(ArmMode::Faulted, &format!("the gripper failed: {e}"));
                }
            } else {
                self.setpoints_ignored += 1;
            }
        }
        if self.mode == ArmMode::EStopped
            && (self.previous_mode != ArmMode::EStopped || self.cycles.is_multiple_of(100))
            && let Err(e) = self.gripper.command(&GripperSetpoint::Stop)
        {
            tracing::error!("the gripper could not be stopped: {e}");
        }
    }

    fn outcome(&mut self, grasp_id: u64, gripper: Option<GripperReading>) -> Outcome {
        judge_outcome(grasp_id, gripper, &self.config, &self.recent, &mut self.warned_no_rotation)
    }
}

impl<A: TrajectoryArm, G: Gripper> Drop for MotionLoop<A, G> {
    /// A motion nothing watches any more is stopped.
    fn drop(&mut self) {
        self.shutdown();
    }
}

/// Whether every joint of the reading is below [`ArmState::STILL_VELOCITY_RAD_S`].
fn at_rest(r: &JointReading) -> bool {
    r.dq.iter().all(|v| v.abs() < ArmState::STILL_VELOCITY_RAD_S)
}

/// The joint farthest apart in `a` and `b`, and by how much.
fn worst(a: &Joints, b: &Joints) -> (usize, f64) {
    (0..DOF).map(|j| (j, (a[j] - b[j]).abs())).fold((0, 0.0), |acc, x| if x.1 > acc.1 { x } else { acc })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::stream::Motion;
    use condex_motion::{GraspMotionConfig, PlaceTarget, plan_grasp};
    use nalgebra::{Isometry3, Translation3, UnitQuaternion};
    use std::cell::RefCell;
    use std::rc::Rc;

    const MS: u64 = 1_000_000;

    /// A trajectory controller that plays what it was sent, `lag` cycles behind, at `rate`
    /// of its plan, and can stall (the arm blocked).
    #[derive(Default)]
    struct Side {
        q: Joints,
        dq: Joints,
        motion: Vec<JointSample>,
        /// The controller's place on the motion, in samples.
        played: f64,
        executed: Vec<usize>,
        stops: Vec<(Joints, f64)>,
        rate: f64,
        stalled: bool,
        /// The driver stopped publishing.
        silent: bool,
    }

    #[derive(Clone)]
    struct TestArm(Rc<RefCell<Side>>);

    impl TestArm {
        /// One millisecond of the controller.
        fn tick(&self) {
            let mut s = self.0.borrow_mut();
            if s.motion.is_empty() || s.stalled {
                s.dq = [0.0; DOF];
                return;
            }
            s.played = (s.played + s.rate).min((s.motion.len() - 1) as f64);
            let k = (s.played as usize).saturating_sub(5);
            s.q = s.motion[k].q;
            s.dq = s.motion[k].dq;
            if s.played as usize == s.motion.len() - 1 {
                let last = s.motion[s.motion.len() - 1];
                (s.q, s.dq) = (last.q, [0.0; DOF]);
            }
        }
    }

    impl TrajectoryArm for TestArm {
        fn read(&mut self) -> Result<Option<JointReading>, HwError> {
            let s = self.0.borrow();
            Ok((!s.silent).then(|| JointReading { q: s.q, dq: s.dq, stamp_ns: now_ns(), device_time_ns: None }))
        }
        fn execute(&mut self, motion: &[JointSample], dt_s: f64) -> Result<(), HwError> {
            assert_eq!(dt_s, 0.001);
            let mut s = self.0.borrow_mut();
            s.executed.push(motion.len());
            s.motion = motion.to_vec();
            s.played = 0.0;
            Ok(())
        }
        fn stop(&mut self, hold_q: &Joints, within_s: f64) -> Result<(), HwError> {
            let mut s = self.0.borrow_mut();
            s.stops.push((*hold_q, within_s));
            s.motion.clear();
            Ok(())
        }
        fn progress_rate(&mut self) -> f64 {
            self.0.borrow().rate
        }
    }

    struct NoGripper;
    impl Gripper for NoGripper {
        fn read(&mut self) -> Result<Option<GripperReading>, HwError> {
            Ok(Some(GripperReading {
                width_m: 0.03,
                force_n: 20.0,
                moving: false,
                object_detected: true,
                in_hand_rotation_rad: None,
                stamp_ns: now_ns(),
            }))
        }
        fn command(&mut self, _: &GripperSetpoint) -> Result<(), HwError> {
            Ok(())
        }
    }

    fn config() -> ArmControlConfig {
        ArmControlConfig {
            rate_hz: 1000.0,
            spin_us: 0,
            realtime_priority: 0,
            setpoint_timeout_ms: 20,
            hardware_timeout_ms: Some(1000),
            max_late_ms: None,
            min_grasp_width_m: 0.002,
            max_in_hand_rotation_deg: 20.0,
            max_gripper_force_n: 70.0,
        }
    }

    fn setup(rate: f64) -> (TestArm, MotionLoop<TestArm, NoGripper>, Motion) {
        let robot = Robot::ur5e();
        let side = Side { q: robot.home(), rate, ..Default::default() };
        let arm = TestArm(Rc::new(RefCell::new(side)));
        let l =
            MotionLoop::start(arm.clone(), NoGripper, robot.clone(), config(), MotionWatch::default(), 0.085, || false).unwrap().unwrap();
        let grasp =
            Isometry3::from_parts(Translation3::new(0.5, 0.0, 0.05), UnitQuaternion::from_euler_angles(std::f64::consts::PI, 0.0, 0.0));
        let place = PlaceTarget::Pose { xyz_m: [0.3, -0.35, 0.35], rpy_rad: [std::f64::consts::PI, 0.0, 0.0] };
        let plan =
            plan_grasp(&robot, &JointSample::at_rest(robot.home()), &grasp, &GraspMotionConfig { place, ..Default::default() }).unwrap();
        let motion = Motion::splice(&plan, None, 7, 0.03, 100 * MS, MS, 0);
        (arm, l, motion)
    }

    fn send_all(l: &mut MotionLoop<TestArm, NoGripper>, motion: &Motion) {
        let mut c = condex_msgs::boxed_zeroed::<JointSetpoints>();
        let mut k = 0;
        while motion.write_whole_chunk(k, &mut c) {
            l.on_chunk(&c);
            k += 1;
        }
    }

    /// Runs 1 ms cycles from `t` until `until` says stop (or 60 s); the reports on the way.
    fn run(arm: &TestArm, l: &mut MotionLoop<TestArm, NoGripper>, t: &mut u64, mut until: impl FnMut(&Report) -> bool) -> Vec<Report> {
        let mut reports = Vec::new();
        for _ in 0..60_000 {
            arm.tick();
            *t += MS;
            let r = l.cycle(*t, Inputs::default()).unwrap();
            let done = until(&r);
            reports.push(r);
            if done {
                break;
            }
        }
        reports
    }

    #[test]
    fn a_whole_motion_is_checked_sent_once_at_its_start_and_followed_to_its_end() {
        let (arm, mut l, motion) = setup(1.0);
        send_all(&mut l, &motion);
        let mut t = 0;
        let reports = run(&arm, &mut l, &mut t, |r| r.out.mode == ArmMode::Idle && r.out.grasp_id == 7);
        let side = arm.0.borrow();
        assert_eq!(side.executed.len(), 1, "sent once");
        assert!(side.stops.is_empty());
        let first_moving = reports.iter().position(|r| r.out.mode == ArmMode::Moving).unwrap();
        assert_eq!(reports[first_moving].control_time_ns, 100 * MS, "started at its start time");
        let lifts: Vec<_> = reports.iter().filter_map(|r| r.outcome.map(|o| o.grasp_id)).collect();
        assert_eq!(lifts, [7], "one outcome, when the lift ended");
        // The loop's time is the motion's: monotonic, and it ends at the motion's last sample.
        let times: Vec<u64> = reports.iter().map(|r| r.control_time_ns).collect();
        assert!(times.windows(2).all(|w| w[1] >= w[0]));
        assert_eq!(l.setpoints_ignored, 0);
    }

    #[test]
    fn a_slowed_controller_slows_the_loops_time_so_phases_follow_the_arm() {
        let (arm, mut l, motion) = setup(0.5);
        send_all(&mut l, &motion);
        let mut t = 0;
        let reports = run(&arm, &mut l, &mut t, |r| r.outcome.is_some());
        let start = reports.iter().find(|r| r.out.mode == ArmMode::Moving).unwrap();
        let lift_end = reports.last().unwrap();
        let wall = lift_end.control_time_ns.abs_diff(start.control_time_ns) as f64;
        let host = (reports.len() - reports.iter().position(|r| r.out.mode == ArmMode::Moving).unwrap()) as f64 * 1e6;
        assert!((wall / host - 0.5).abs() < 0.02, "the loop's time ran at {:.3} of this host's", wall / host);
        assert!(arm.0.borrow().stops.is_empty(), "a slowed arm is no tracking fault");
    }

    #[test]
    fn an_arm_that_stops_following_is_stopped_at_its_braking_position_and_faulted() {
        let (arm, mut l, motion) = setup(1.0);
        send_all(&mut l, &motion);
        let mut t = 0;
        run(&arm, &mut l, &mut t, |r| r.out.mode == ArmMode::Moving && r.control_time_ns > 900 * MS);
        arm.0.borrow_mut().stalled = true;
        let reports = run(&arm, &mut l, &mut t, |r| r.out.mode == ArmMode::Faulted);
        assert!(reports.len() < 1000, "faulted {} ms after the arm stalled", reports.len());
        let side = arm.0.borrow();
        assert_eq!(side.stops.len(), 1);
        let (hold, within_s) = side.stops[0];
        assert!(within_s >= MIN_STOP_S);
        assert!(worst(&hold, &side.q).1 < 0.01, "the braking position of a stalled arm is where it stands");
        drop(side);
        // A motion sent while faulted is refused; the e-stop's release resets the arm.
        send_all(&mut l, &motion);
        assert!(l.setpoints_ignored > 0);
        let r = l.cycle(t + MS, Inputs { estops: &[false], ..Default::default() }).unwrap();
        assert_eq!((r.out.mode, l.resets), (ArmMode::Idle, 1));
    }

    /// Edits the `k`-th chunk before it is sent; false: it is not sent.
    type ChunkEdit = Box<dyn FnMut(usize, &mut JointSetpoints) -> bool>;

    /// The setup's motion under another grasp id.
    fn with_id(motion: &Motion, grasp_id: u64) -> Motion {
        let mut m = motion.clone();
        m.grasp_id = grasp_id;
        m
    }

    #[test]
    fn motions_that_break_a_limit_lack_a_chunk_or_start_elsewhere_are_refused_and_nothing_moves() {
        let (arm, mut l, motion) = setup(1.0);
        let send = |l: &mut MotionLoop<TestArm, NoGripper>, m: &Motion, mut edit: ChunkEdit| {
            let mut c = condex_msgs::boxed_zeroed::<JointSetpoints>();
            let mut k = 0;
            while m.write_whole_chunk(k, &mut c) {
                if edit(k, &mut c) {
                    l.on_chunk(&c);
                }
                k += 1;
            }
        };
        // A velocity past the UR5e's 3.14 rad/s in the second chunk: refused once, as a whole.
        send(
            &mut l,
            &with_id(&motion, 7),
            Box::new(|k, c| {
                if k == 1 {
                    c.dq[10][0] = 4.0;
                }
                true
            }),
        );
        assert_eq!((l.setpoints_ignored, l.refused_grasp), (1, Some(7)));
        assert!(l.motion.is_none());
        // A chunk missing: refused at the gap, the rest of that motion ignored.
        let before = l.setpoints_ignored;
        send(&mut l, &with_id(&motion, 8), Box::new(|k, _| k != 2));
        assert_eq!(l.refused_grasp, Some(8));
        assert_eq!(l.setpoints_ignored, before + (motion.whole_chunks() - 3) as u64, "one refusal, then the rest ignored");
        assert!(l.motion.is_none());
        // The first chunks lost: the first that comes starts in motion.
        send(&mut l, &with_id(&motion, 9), Box::new(|k, _| k >= 3));
        assert_eq!(l.refused_grasp, Some(9));
        assert!(l.motion.is_none() && l.assembly.is_none());
        // A motion from elsewhere: the arm stands 0.02 rad off its start.
        arm.0.borrow_mut().q[1] += 0.02;
        let mut t = 0;
        run(&arm, &mut l, &mut t, |_| true);
        send(&mut l, &with_id(&motion, 10), Box::new(|_, _| true));
        assert_eq!(l.refused_grasp, Some(10));
        assert!(l.motion.is_none());
        // Nothing was ever sent, past every start time.
        run(&arm, &mut l, &mut t, |r| r.control_time_ns > 2000 * MS);
        assert!(arm.0.borrow().executed.is_empty(), "nothing was sent");
    }

    #[test]
    fn an_estop_before_the_start_cancels_the_motion_and_a_moving_arm_at_start_is_stopped() {
        let (arm, mut l, motion) = setup(1.0);
        send_all(&mut l, &motion);
        assert!(l.motion.is_some(), "scheduled for 100 ms");
        let r = l.cycle(50 * MS, Inputs { estops: &[true], ..Default::default() }).unwrap();
        assert_eq!(r.out.mode, ArmMode::EStopped);
        let mut t = 50 * MS;
        run(&arm, &mut l, &mut t, |r| r.control_time_ns > 500 * MS);
        assert!(arm.0.borrow().executed.is_empty(), "the scheduled motion was dropped");
        assert_eq!(arm.0.borrow().stops.len(), 1, "the e-stop sends the stop");
        drop(l);
        // An arm-control that starts while the controller still moves the arm stops it.
        arm.0.borrow_mut().dq[0] = 0.5;
        let l =
            MotionLoop::start(arm.clone(), NoGripper, Robot::ur5e(), config(), MotionWatch::default(), 0.085, || false).unwrap().unwrap();
        assert_eq!(l.mode(), ArmMode::Faulted);
        assert_eq!(arm.0.borrow().stops.len(), 2);
    }

    #[test]
    fn a_silent_arm_is_stopped_from_the_motions_reference_and_ending_mid_motion_stops_it() {
        let (arm, mut l, motion) = setup(1.0);
        l.state_timeout_ns = 20_000_000;
        send_all(&mut l, &motion);
        let mut t = 0;
        run(&arm, &mut l, &mut t, |r| r.out.mode == ArmMode::Moving && r.control_time_ns > 1500 * MS);
        let reference = l.motion.as_ref().map(|m| m.samples[m.index(m.tau_ns)]).unwrap();
        arm.0.borrow_mut().silent = true;
        std::thread::sleep(std::time::Duration::from_millis(30));
        t += MS;
        let r = l.cycle(t, Inputs::default()).unwrap();
        assert_eq!(r.out.mode, ArmMode::Faulted);
        let (hold, within_s) = arm.0.borrow().stops[0];
        let speed = reference.dq.iter().fold(0.0f64, |a, v| a.max(v.abs()));
        assert!(speed > 0.05 && within_s > MIN_STOP_S, "braking from the reference's speed {speed}: {within_s} s");
        assert!((0..6).all(|j| (hold[j] - (reference.q[j] + 0.5 * reference.dq[j] * within_s)).abs() < 0.01), "from the reference");
        // Ending mid-motion (arm-control stopping) stops the arm.
        let (arm, mut l, motion) = setup(1.0);
        send_all(&mut l, &motion);
        let mut t = 0;
        run(&arm, &mut l, &mut t, |r| r.out.mode == ArmMode::Moving && r.control_time_ns > 1000 * MS);
        drop(l);
        assert_eq!(arm.0.borrow().stops.len(), 1, "dropped mid-motion: stopped");
    }

    #[test]
    fn an_estop_mid_motion_sends_the_stop_and_holds_until_released_at_rest() {
        let (arm, mut l, motion) = setup(1.0);
        send_all(&mut l, &motion);
        let mut t = 0;
        run(&arm, &mut l, &mut t, |r| r.out.mode == ArmMode::Moving && r.control_time_ns > 1500 * MS);
        t += MS;
        let r = l.cycle(t, Inputs { estops: &[true], ..Default::default() }).unwrap();
        assert_eq!(r.out.mode, ArmMode::EStopped);
        let side = arm.0.borrow();
        assert_eq!(side.stops.len(), 1);
        let (hold, within_s) = side.stops[0];
        // Braking at half the acceleration from the speed it had.
        let dq = side.dq;
        for j in 0..6 {
            let expected = side.q[j] + 0.5 * dq[j] * within_s;
            assert!((hold[j] - expected).abs() < 1e-9);
            assert!(dq[j].abs() / within_s <= 0.5 * Robot::ur5e().limits().acceleration[j] + 1e-9);
        }
        drop(side);
        // Released while the arm still moves: the reset waits, and comes once it is at rest.
        arm.0.borrow_mut().dq[0] = 0.5;
        let r = l.cycle(t + MS, Inputs { estops: &[false], ..Default::default() }).unwrap();
        assert_eq!(r.out.mode, ArmMode::EStopped);
        arm.0.borrow_mut().dq = [0.0; DOF];
        let r = l.cycle(t + 2 * MS, Inputs::default()).unwrap();
        assert_eq!((r.out.mode, l.resets), (ArmMode::Idle, 1));
    }
}
