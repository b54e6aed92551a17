//! [`ArmController`]: the control logic of one arm, independent of processes, clocks and
//! hardware; [`crate::ArmLoop`] runs it at 1 kHz against an [`condex_hw::Arm`].
//!
//! Each cycle: honour the e-stop, take the newest setpoint chunk, pick the sample due now and
//! pass it through the [`LimitEnforcer`] (the last step before the hardware: nothing outside
//! the joint position, velocity and acceleration limits ever leaves).
//!
//! Safety behaviour (unit-tested without processes):
//! - Setpoints stop while moving (the chunk ran out without being the motion's last, or none
//!   arrived for `setpoint_timeout_ms`: the trajectory died or stalled): a controlled stop
//!   within the limits. Before the fingers close (to the pregrasp, the approach, home), it ends
//!   `Idle` where the arm stopped, counted as a reset (the lost motion is void, the next one
//!   starts from there), as with a trajectory controller whose client went away. From the
//!   close on an object may be in the hand, which the next motion would open wherever the arm
//!   stopped: it ends `Faulted`, until a reset.
//! - E-stop engaged: braking starts in the same cycle; `EStopped` until released. Releasing
//!   the e-stop (an `EStop` with `engaged = 0`) also resets a fault once the arm is at rest.
//! - Setpoints arriving while stopping, faulted or e-stopped are ignored (counted).
//! - A chunk that would make the arm jump (a stale or foreign motion) is rejected.
//! - A measured position far from every recent command (tracking error), a silent hardware,
//!   or a device that stopped itself (a reflex): `Faulted`, and nothing is commanded until a
//!   reset re-synchronizes.

use condex_motion::{JointLimits, Joints, LimitEnforcer, MotionError};
use condex_msgs::{ArmMode, JointSetpoints, Phase};

/// A joint this far from every recent command means the arm is not following (or was moved).
const TRACKING_LIMIT_RAD: f64 = 0.05;
/// Cycles of commands a reading is compared with.
const HISTORY: usize = 256;
/// How far the arm may lag the motion it follows when a chunk continuing it arrives, in jump
/// limits (20 ms at the velocity limit each): a cycle the machine runs late is clamped to the
/// limits and caught up on later, and shared machines have shown 25 ms stalls.
const CATCH_UP: f64 = 3.0;

/// What one cycle decided.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct CycleOutput {
    pub q: Joints,
    pub dq: Joints,
    pub mode: ArmMode,
    pub phase: Phase,
    pub grasp_id: u64,
    /// Set on the cycle a grasp's lift phase ended: decide its outcome now.
    pub lift_done: Option<u64>,
}

/// The control logic of one arm, independent of processes and clocks.
pub struct ArmController {
    enforcer: LimitEnforcer,
    setpoint_timeout_ns: u64,
    /// This loop's own stalls: a chunk's age counts only the time the loop ran.
    clock: StallClock,
    /// `clock.stalled_ns` when the chunk was received.
    stalled_at_chunk_ns: u64,
    mode: ArmMode,
    chunk: Option<JointSetpoints>,
    /// The chunk before `chunk`: a late cycle (catching up) may still be inside it while the
    /// newest chunk already starts later.
    previous_chunk: Option<JointSetpoints>,
    chunk_received_ns: u64,
    estop: bool,
    /// An e-stop release that arrived while still braking: reset once at rest.
    release_pending: bool,
    /// What a controlled stop ends in: `Idle` when only the setpoints stopped, `Faulted` when
    /// something failed (the gripper).
    after_stop: ArmMode,
    /// False after a hardware or tracking fault: nothing is sent to the arm until a reset
    /// re-synchronizes with where the arm really is.
    commanding: bool,
    measured_q: Option<Joints>,
    /// The commands of the last `HISTORY` cycles: a measured position is compared with all of
    /// them, since readings arrive late by a cycle or, on a loaded machine, by tens of them.
    history: [Joints; HISTORY],
    history_len: usize,
    history_next: usize,
    /// Resets since start (reported in ArmState; a motion planned before one must not resume).
    pub resets: u64,
    /// Cycles that ran later than the backend's deadline (in any mode), since start.
    pub deadlines_missed: u64,
    phase: Phase,
    grasp_id: u64,
    /// Largest distance per joint between the arm and a new chunk's current sample (20 ms at
    /// the velocity limit): farther is a jump (e.g. a stale motion after a restart).
    jump_limit: Joints,
    rejecting_jumps: bool,
    /// The followed chunk's motion reached its last sample (set in `follow`, cleared by the
    /// next accepted chunk).
    finished: bool,
    pub setpoints_ignored: u64,
    pub commands_clamped: u64,
    pub non_finite_commands: u64,
}

impl ArmController {
    /// A controller whose enforcer keeps every command within `limits` (the robot model's, as
    /// far as the device takes them unchanged: [`condex_hw::Arm::command_scale`]).
    pub fn new(limits: &JointLimits, dt_s: f64, setpoint_timeout_ms: u64, measured_q: &Joints) -> Result<Self, MotionError> {
        Ok(Self {
            enforcer: LimitEnforcer::new(limits, dt_s, 0.01, measured_q)?,
            setpoint_timeout_ns: setpoint_timeout_ms * 1_000_000,
            clock: StallClock::new(dt_s),
            stalled_at_chunk_ns: 0,
            mode: ArmMode::Idle,
            chunk: None,
            previous_chunk: None,
            chunk_received_ns: 0,
            estop: false,
            release_pending: false,
            after_stop: ArmMode::Faulted,
            commanding: true,
            measured_q: Some(*measured_q),
            history: [*measured_q; HISTORY],
            history_len: 1,
            history_next: 1,
            resets: 0,
            deadlines_missed: 0,
            phase: Phase::None,
            grasp_id: 0,
            jump_limit: limits.velocity.map(|v| v * 0.02),
            rejecting_jumps: false,
            finished: false,
            setpoints_ignored: 0,
            commands_clamped: 0,
            non_finite_commands: 0,
        })
    }

    /// Whether it holds a motion to follow (a chunk, maybe one that starts later) that has not
    /// reached its last sample.
    pub fn has_motion(&self) -> bool {
        self.chunk.is_some() && !self.finished
    }

    /// Whether its last command stands still (zero velocity and acceleration).
    pub fn at_rest(&self) -> bool {
        self.enforcer.is_at_rest()
    }

    /// The mode this controller is in.
    pub fn mode(&self) -> ArmMode {
        self.mode
    }

    /// A new (validated) chunk of setpoints.
    pub fn on_setpoints(&mut self, chunk: &JointSetpoints, now_ns: u64) {
        self.clock.observe(now_ns);
        if matches!(self.mode, ArmMode::Stopping | ArmMode::Faulted | ArmMode::EStopped) {
            self.setpoints_ignored += 1;
            return;
        }
        let dt = chunk.dt_ns.max(1) as u64;
        let i = ((now_ns.saturating_sub(chunk.t0_ns) + dt / 2) / dt).min(chunk.count as u64 - 1) as usize;
        let last = self.enforcer.last().q;
        // A chunk that continues the motion being followed must agree with it; the arm may lag
        // that motion (a late cycle's step is clamped to the limits), by up to CATCH_UP of the
        // jump limit. Any other chunk must start where the arm is.
        let t_i = chunk.t0_ns.saturating_add(i as u64 * dt);
        let (reference, what, too_far) = match self.followed_sample(chunk.grasp_id, t_i) {
            Some(followed) => {
                let lag = (0..7).find(|&j| (chunk.q[i][j] - last[j]).abs() > CATCH_UP * self.jump_limit[j]);
                match lag {
                    Some(j) => (last, "the arm, which lags its motion too far", Some(j)),
                    None => (followed, "the motion it continues", None),
                }
            }
            None => (last, "the arm's position", None),
        };
        let jump = too_far.or_else(|| (0..7).find(|&j| (chunk.q[i][j] - reference[j]).abs() > self.jump_limit[j]));
        if let Some(j) = jump {
            if !self.rejecting_jumps {
                tracing::warn!(
                    grasp_id = chunk.grasp_id,
                    "rejected setpoints: joint {} would jump {:.3} rad from {what} (a stale or foreign motion)",
                    j + 1,
                    chunk.q[i][j] - reference[j]
                );
            }
            self.rejecting_jumps = true;
            self.setpoints_ignored += 1;
            return;
        }
        self.rejecting_jumps = false;
        self.finished = false;
        self.previous_chunk = self.chunk.replace(*chunk);
        self.chunk_received_ns = now_ns;
        self.stalled_at_chunk_ns = self.clock.stalled_ns;
    }

    /// The sample at `t_ns` of the motion being followed, if a held chunk of grasp `grasp_id`
    /// covers that time.
    fn followed_sample(&self, grasp_id: u64, t_ns: u64) -> Option<Joints> {
        if !matches!(self.mode, ArmMode::Moving) {
            return None;
        }
        [self.chunk.as_ref(), self.previous_chunk.as_ref()].into_iter().flatten().filter(|c| c.grasp_id == grasp_id).find_map(|c| {
            let dt = c.dt_ns.max(1) as u64;
            let k = t_ns.saturating_add(dt / 2).checked_sub(c.t0_ns)? / dt;
            (k < c.count as u64).then(|| c.q[k as usize])
        })
    }

    /// An e-stop message: engage, or release (which also resets a fault once at rest).
    pub fn on_estop(&mut self, engaged: bool) {
        if engaged {
            if !self.estop {
                tracing::warn!("e-stop engaged: braking");
            }
            self.estop = true;
            self.release_pending = false;
            self.enter(ArmMode::EStopped);
        } else {
            self.estop = false;
            if matches!(self.mode, ArmMode::EStopped | ArmMode::Faulted | ArmMode::Stopping) {
                self.release_pending = true;
                self.try_reset();
            }
        }
    }

    /// The newest joint reading: a command the arm does not follow (tracking error) faults.
    pub fn on_measured(&mut self, q: &Joints) {
        self.measured_q = Some(*q);
        if self.commanding {
            // Distance to the nearest recent command (the worst joint).
            let worst = |h: &Joints| (0..7).map(|j| (j, (q[j] - h[j]).abs())).fold((0, 0.0), |a, b| if b.1 > a.1 { b } else { a });
            let (distance, nearest) = self.history[..self.history_len]
                .iter()
                .map(|h| (worst(h).1, h))
                .fold((f64::INFINITY, None), |a, (d, h)| if d < a.0 { (d, Some(h)) } else { a });
            if distance > TRACKING_LIMIT_RAD {
                let (j, nearest_q) = nearest.map_or((0, f64::NAN), |h| (worst(h).0, h[worst(h).0]));
                tracing::error!(
                    "tracking error: the arm is {distance:.3} rad from every command of the last {HISTORY} ms (joint {} at {:.4} rad, the nearest command {nearest_q:.4}; measured {q:?}): faulted, commands stopped",
                    j + 1,
                    q[j]
                );
                self.commanding = false;
                self.enter(ArmMode::Faulted);
            }
        }
    }

    /// The hardware stopped answering: faulted, and nothing is sent until a reset.
    pub fn on_hardware_silent(&mut self) {
        if self.mode != ArmMode::Faulted || self.commanding {
            tracing::error!("the hardware stopped reporting joint state: faulted, commands stopped");
        }
        self.commanding = false;
        self.measured_q = None;
        self.enter(ArmMode::Faulted);
    }

    /// The device stopped itself (a robot's reflex): faulted, and nothing is sent until a
    /// reset; the device's own fault must be cleared first (its backend refuses commands
    /// until then).
    pub fn on_device_fault(&mut self, why: &str) {
        if self.mode != ArmMode::Faulted || self.commanding {
            tracing::error!("the arm faulted: {why}; commands stopped until an operator clears the fault");
        }
        self.commanding = false;
        self.enter(ArmMode::Faulted);
    }

    /// A cycle ran `late_ms` after its deadline, more than the backend's `max_late_ms`: the
    /// device stood on the last command meanwhile. A motion is void: the arm brakes to a stop
    /// within its limits and stays faulted until a reset (a loop that cannot keep time needs a
    /// look). A stop under way ends faulted too; an arm at rest stays as it is.
    pub fn on_deadline_missed(&mut self, late_ms: u64, max_late_ms: u64) {
        self.deadlines_missed += 1;
        match self.mode {
            ArmMode::Moving => {
                tracing::error!(
                    grasp_id = self.grasp_id,
                    "the control loop ran {late_ms} ms after its deadline (at most {max_late_ms} ms while the arm moves): the arm brakes to a stop and stays faulted; give the loop a real-time priority or an idle core"
                );
                self.after_stop = ArmMode::Faulted;
                self.enter(ArmMode::Stopping);
            }
            ArmMode::Stopping if self.after_stop != ArmMode::Faulted => {
                tracing::error!("the control loop ran {late_ms} ms after its deadline while braking: the stop ends faulted");
                self.after_stop = ArmMode::Faulted;
            }
            _ => {}
        }
    }

    /// The gripper failed (its link, or a fault of its own): the arm brakes to a stop within
    /// its limits and stays faulted until a reset; a gripper that still fails then faults it
    /// again.
    pub fn on_gripper_fault(&mut self, why: &str) {
        // A stop already under way (the setpoints stopped) ends faulted too.
        self.after_stop = ArmMode::Faulted;
        if !matches!(self.mode, ArmMode::Stopping | ArmMode::Faulted | ArmMode::EStopped) {
            tracing::error!(
                "the gripper failed: {why}; the arm brakes to a stop and stays faulted: fix the gripper and restart arm-control (a new start reconnects and reactivates it)"
            );
            self.enter(ArmMode::Stopping);
        }
    }

    /// Whether this cycle's command should go to the hardware.
    pub fn commanding(&self) -> bool {
        self.commanding
    }

    fn enter(&mut self, mode: ArmMode) {
        self.mode = mode;
        self.phase = Phase::None;
        self.chunk = None;
        self.previous_chunk = None;
    }

    /// A pending release resets once the arm is at rest and where its last command was.
    fn try_reset(&mut self) {
        // At rest, or not commanding at all (nothing to bring to rest).
        let settled = self.enforcer.is_at_rest() || !self.commanding;
        if !self.release_pending || self.estop || !settled {
            return;
        }
        let Some(measured) = self.measured_q else {
            tracing::warn!("reset refused: no joint state from the hardware");
            self.release_pending = false;
            return;
        };
        let last = self.enforcer.last().q;
        if self.commanding && (0..7).any(|j| (measured[j] - last[j]).abs() > TRACKING_LIMIT_RAD) {
            tracing::warn!("reset refused: the arm is not where it was commanded");
            self.release_pending = false;
            return;
        }
        if self.enforcer.reset(&measured).is_err() {
            self.release_pending = false;
            return;
        }
        self.release_pending = false;
        self.commanding = true;
        self.history = [measured; HISTORY];
        self.history_len = 1;
        self.history_next = 1;
        self.resets += 1;
        tracing::info!(resets = self.resets, "e-stop released: reset to idle at the measured position");
        self.enter(ArmMode::Idle);
    }

    fn brake(&mut self) -> Joints {
        self.enforcer.stop_step()
    }

    /// How long the loop has run since the current chunk came: the time since, less the loop's
    /// own stalls. When the whole machine stalls (a virtual CPU descheduled for 100 ms), the
    /// producer had no chance to send; a producer that stops while this loop runs is still
    /// caught after the timeout, and no chunk is followed past its end either way.
    fn chunk_age_ns(&self, now_ns: u64) -> u64 {
        now_ns.saturating_sub(self.chunk_received_ns).saturating_sub(self.clock.stalled_ns - self.stalled_at_chunk_ns)
    }

    /// One control cycle at `now_ns`.
    pub fn cycle(&mut self, now_ns: u64) -> CycleOutput {
        self.clock.observe(now_ns);
        let previous_phase = self.phase;
        let previous_grasp = self.grasp_id;
        let q = match self.mode {
            ArmMode::EStopped | ArmMode::Faulted => {
                let q = self.brake();
                self.try_reset();
                q
            }
            ArmMode::Stopping => {
                let q = self.brake();
                if self.enforcer.is_at_rest() && self.after_stop == ArmMode::Idle {
                    self.resets += 1;
                    tracing::warn!(
                        resets = self.resets,
                        "controlled stop complete: the arm rests where it stopped; the lost motion is void, the next one starts here"
                    );
                    self.enter(ArmMode::Idle);
                } else if self.enforcer.is_at_rest() {
                    tracing::warn!("controlled stop complete: faulted until reset (release the e-stop topic to reset)");
                    self.enter(ArmMode::Faulted);
                    self.try_reset();
                }
                q
            }
            ArmMode::Idle | ArmMode::Moving => self.follow(now_ns),
        };
        self.history[self.history_next] = q;
        self.history_next = (self.history_next + 1) % HISTORY;
        self.history_len = (self.history_len + 1).min(HISTORY);
        let dq = self.enforcer.last().dq;
        // Only a lift that ended by the motion going on (not by a stop or fault) has an outcome.
        let followed = matches!(self.mode, ArmMode::Idle | ArmMode::Moving);
        let lift_done = (followed && previous_phase == Phase::Lift && (self.phase != Phase::Lift || self.grasp_id != previous_grasp))
            .then_some(previous_grasp);
        CycleOutput { q, dq, mode: self.mode, phase: self.phase, grasp_id: self.grasp_id, lift_done }
    }

    fn follow(&mut self, now_ns: u64) -> Joints {
        let hold = self.enforcer.last().q;
        // A chunk starts at its first sample's time (the motion is interpolated between samples).
        let starts_later = |c: &JointSetpoints| now_ns < c.t0_ns;
        let covers = |c: &JointSetpoints| !starts_later(c) && now_ns < c.t0_ns.saturating_add(c.count as u64 * c.dt_ns as u64);
        let chunk = match (&self.chunk, &self.previous_chunk) {
            (None, _) => {
                self.mode = ArmMode::Idle;
                return self.enforce(&hold);
            }
            (Some(c), Some(p)) if starts_later(c) && covers(p) => p,
            (Some(c), _) => c,
        };
        let dt = chunk.dt_ns as u64;
        let count = chunk.count as usize;
        let stale = self.chunk_age_ns(now_ns) > self.setpoint_timeout_ns;
        let future = now_ns < chunk.t0_ns;
        if future && !stale {
            // Due in the future: hold until it starts.
            return self.enforce(&hold);
        }
        // Between samples, the motion is interpolated: a loop whose clock is not on the chunk's
        // sample grid (a robot's own clock) must not see a sample skipped or repeated, which is
        // a velocity step.
        let elapsed = now_ns.saturating_sub(chunk.t0_ns);
        let i = (elapsed / dt) as usize;
        let fraction = (elapsed % dt) as f64 / dt as f64;
        let finished = chunk.last == 1 && i >= count - 1;
        self.finished = finished;
        if finished {
            let target = chunk.q[count - 1];
            self.grasp_id = chunk.grasp_id;
            self.phase = Phase::None;
            self.mode = ArmMode::Idle;
            return self.enforce(&target);
        }
        if i >= count || stale {
            tracing::warn!(
                grasp_id = chunk.grasp_id,
                "setpoints stopped while moving ({} ms since the last chunk, {:.1} ms into its {} ms): controlled stop",
                self.chunk_age_ns(now_ns) / 1_000_000,
                elapsed as f64 / 1e6,
                count as u64 * dt / 1_000_000
            );
            // Before the fingers close nothing is in the hand: the next motion may start where
            // the arm stops. From the close on, an object may be in it, and the next motion
            // would open the hand wherever the arm stopped: that waits for a person (a reset).
            let hand_empty = matches!(self.phase, Phase::None | Phase::ToPregrasp | Phase::Approach | Phase::Home);
            self.after_stop = if hand_empty { ArmMode::Idle } else { ArmMode::Faulted };
            self.enter(ArmMode::Stopping);
            return self.brake();
        }
        self.mode = ArmMode::Moving;
        self.grasp_id = chunk.grasp_id;
        self.phase = Phase::from_code(chunk.phase[i]).unwrap_or(Phase::None);
        let target: Joints = match chunk.q.get(i + 1).filter(|_| i + 1 < count && fraction > 0.0) {
            Some(next) => std::array::from_fn(|j| chunk.q[i][j] + fraction * (next[j] - chunk.q[i][j])),
            None => chunk.q[i],
        };
        self.enforce(&target)
    }

    #[cfg(test)]
    fn chunk_count(&self) -> usize {
        self.chunk.is_some() as usize + self.previous_chunk.is_some() as usize
    }

    fn enforce(&mut self, target: &Joints) -> Joints {
        let e = self.enforcer.enforce(target);
        if e.clamped {
            self.commands_clamped += 1;
            if self.commands_clamped <= 3 || self.commands_clamped.is_power_of_two() {
                let worst = (0..7).max_by(|&a, &b| (target[a] - e.q[a]).abs().total_cmp(&(target[b] - e.q[b]).abs())).unwrap_or(0);
                tracing::warn!(
                    clamped = self.commands_clamped,
                    "clamped a command to the joint limits: joint {} asked {:.6} rad, sent {:.6} rad",
                    worst + 1,
                    target[worst],
                    e.q[worst]
                );
            }
        }
        if e.non_finite_input {
            self.non_finite_commands += 1;
        }
        e.q
    }
}

/// The time a periodic loop did not run: every gap between observed times beyond one period.
#[derive(Clone, Copy, Debug)]
pub struct StallClock {
    period_ns: u64,
    last_ns: Option<u64>,
    /// Total stalled time since start, ns.
    pub stalled_ns: u64,
}

impl StallClock {
    pub fn new(period_s: f64) -> Self {
        Self { period_ns: (period_s * 1e9) as u64, last_ns: None, stalled_ns: 0 }
    }

    /// The loop runs at `now_ns` (the same time again, or an earlier one, is no new gap).
    pub fn observe(&mut self, now_ns: u64) {
        if let Some(last) = self.last_ns {
            if now_ns <= last {
                return;
            }
            self.stalled_ns += (now_ns - last).saturating_sub(self.period_ns);
        }
        self.last_ns = Some(now_ns);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use condex_motion::Robot;

    const MS: u64 = 1_000_000;

    fn chunk(t0_ns: u64, q: impl Fn(usize) -> Joints, count: usize, last: bool, phase: Phase) -> JointSetpoints {
        let mut c = *condex_msgs::boxed_zeroed::<JointSetpoints>();
        c.grasp_id = 7;
        c.t0_ns = t0_ns;
        c.dt_ns = MS as u32;
        c.count = count as u32;
        c.last = last as u8;
        for k in 0..count {
            c.q[k] = q(k);
            c.phase[k] = phase.code();
        }
        c
    }

    fn setup() -> (Robot, ArmController, Joints) {
        let robot = Robot::panda();
        let home = robot.home();
        let c = ArmController::new(robot.limits(), 0.001, 20, &home).unwrap();
        (robot, c, home)
    }

    #[test]
    fn follows_a_chunk_and_ends_idle_at_its_last_sample() {
        let (_, mut c, home) = setup();
        let q = |k: usize| {
            // Constant acceleration of 5 rad/s^2 from rest: within every limit.
            let mut q = home;
            q[0] += 0.5 * 5.0 * (k as f64 * 1e-3).powi(2);
            q
        };
        c.on_setpoints(&chunk(10 * MS, q, 20, true, Phase::Approach), 10 * MS);
        for t in 10..29 {
            let out = c.cycle(t * MS);
            assert_eq!(out.mode, ArmMode::Moving);
            assert!((out.q[0] - q((t - 10) as usize)[0]).abs() < 1e-12);
        }
        let out = c.cycle(29 * MS);
        assert_eq!(out.mode, ArmMode::Idle);
        assert_eq!(c.commands_clamped, 0);
    }

    /// Joint 1 moving at 0.5 rad/s for 100 ms in `phase`, then the chunks stop coming; returns
    /// the time.
    fn moving_then_silent_in(c: &mut ArmController, home: Joints, phase: Phase) -> u64 {
        let v = 0.5e-3;
        let mut t = 0;
        for n in 0..10 {
            let q0 = home[0] + v * (n * 10) as f64;
            c.on_setpoints(
                &chunk(
                    t,
                    |k| {
                        let mut q = home;
                        q[0] = q0 + v * k as f64;
                        q
                    },
                    30,
                    false,
                    phase,
                ),
                t,
            );
            for _ in 0..10 {
                c.cycle(t);
                t += MS;
            }
        }
        assert_eq!(c.mode(), ArmMode::Moving);
        t
    }

    fn moving_then_silent(c: &mut ArmController, home: Joints) -> u64 {
        moving_then_silent_in(c, home, Phase::ToPregrasp)
    }

    #[test]
    fn setpoints_that_stop_once_the_hand_may_hold_an_object_end_faulted() {
        for phase in [Phase::Close, Phase::Lift, Phase::Place, Phase::Open] {
            let (_, mut c, home) = setup();
            let mut t = moving_then_silent_in(&mut c, home, phase);
            while matches!(c.mode(), ArmMode::Moving | ArmMode::Stopping) {
                c.cycle(t);
                t += MS;
                assert!(t < 5_000 * MS);
            }
            assert_eq!(c.mode(), ArmMode::Faulted, "a stop in {phase:?}");
            assert_eq!(c.resets, 0);
        }
    }

    #[test]
    fn setpoints_that_stop_mid_motion_bring_a_controlled_stop_then_idle_where_it_stopped() {
        let (robot, mut c, home) = setup();
        let mut t = moving_then_silent(&mut c, home);
        let mut last_dq = c.enforcer.last().dq[0];
        let a_max = robot.limits().acceleration[0];
        let mut steps = 0;
        let mut modes = vec![c.mode()];
        while steps < 5 || c.mode() != ArmMode::Idle {
            let out = c.cycle(t);
            t += MS;
            steps += 1;
            if modes.last() != Some(&out.mode) {
                modes.push(out.mode);
            }
            assert!(((out.dq[0] - last_dq) / 0.001).abs() <= a_max * (1.0 + 1e-6), "braking within the acceleration limit");
            last_dq = out.dq[0];
            assert!(steps < 2000, "stopped in time");
            if c.mode() == ArmMode::Stopping {
                // Setpoints are ignored while braking.
                c.on_setpoints(&chunk(t, |_| home, 5, true, Phase::Home), t);
            }
        }
        assert_eq!(modes, [ArmMode::Moving, ArmMode::Stopping, ArmMode::Idle]);
        assert!(c.setpoints_ignored > 0);
        assert!(c.enforcer.is_at_rest());
        assert_eq!(c.resets, 1, "the lost motion is void: a reset");
        // The next motion starts where the arm stopped, with no reset by hand.
        let stopped = c.enforcer.last().q;
        let mut there = stopped;
        there[0] -= 0.002;
        c.on_setpoints(&chunk(t, |k| if k == 0 { stopped } else { there }, 15, true, Phase::Home), t);
        for _ in 0..400 {
            c.cycle(t);
            t += MS;
        }
        assert!((c.enforcer.last().q[0] - there[0]).abs() < 1e-9, "the next motion is followed");
    }

    #[test]
    fn a_gripper_fault_during_a_controlled_stop_ends_it_faulted_until_a_reset() {
        let (_, mut c, home) = setup();
        let t = moving_then_silent(&mut c, home);
        let mut t = t + 30 * MS;
        c.cycle(t);
        assert_eq!(c.mode(), ArmMode::Stopping);
        c.on_gripper_fault("the hand reports an error");
        while c.mode() == ArmMode::Stopping {
            c.cycle(t);
            t += MS;
            assert!(t < 5_000 * MS);
        }
        assert_eq!(c.mode(), ArmMode::Faulted);
        c.on_setpoints(&chunk(t, |_| home, 5, true, Phase::Home), t);
        assert!(c.setpoints_ignored > 0, "ignored while faulted");
        // The reset needs the arm to be where it was commanded.
        let mut elsewhere = c.enforcer.last().q;
        elsewhere[0] += 0.2;
        c.measured_q = Some(elsewhere);
        c.on_estop(false);
        assert_eq!(c.mode(), ArmMode::Faulted, "refused: the arm is not at its command");
        let there = c.enforcer.last().q;
        c.on_measured(&there);
        c.on_estop(false);
        assert_eq!(c.mode(), ArmMode::Idle);
        assert_eq!(c.resets, 1);
    }

    #[test]
    fn estop_brakes_in_the_same_cycle() {
        let (_, mut c, home) = setup();
        let v = 1e-3;
        for t in 0..50u64 {
            c.on_setpoints(
                &chunk(
                    t * MS,
                    |k| {
                        let mut q = home;
                        q[1] += v * (t as usize + k) as f64;
                        q
                    },
                    30,
                    false,
                    Phase::ToPregrasp,
                ),
                t * MS,
            );
            c.cycle(t * MS);
        }
        let before = c.enforcer.last().dq[1];
        c.on_estop(true);
        let out = c.cycle(50 * MS);
        assert_eq!(out.mode, ArmMode::EStopped);
        assert!(out.dq[1].abs() < before.abs(), "slower already: {} -> {}", before, out.dq[1]);
    }

    #[test]
    fn a_wild_chunk_never_leaves_the_limits() {
        let (robot, mut c, home) = setup();
        let l = robot.limits().clone();
        let mut prev = home;
        let mut prev_dq = [0.0; 7];
        for t in 0..300u64 {
            // Bang-bang around wherever the arm is, as far as the jump check lets through.
            let base = c.enforcer.last().q;
            let wild = |k: usize| {
                let mut q = base;
                for (j, v) in q.iter_mut().enumerate() {
                    *v += if (k + j + t as usize / 7).is_multiple_of(2) { 0.04 } else { -0.04 };
                }
                q
            };
            c.on_setpoints(&chunk(t * MS, wild, 30, false, Phase::Approach), t * MS);
            let out = c.cycle(t * MS);
            for j in 0..7 {
                assert!(out.q[j] >= l.position_min[j] && out.q[j] <= l.position_max[j]);
                let dq = (out.q[j] - prev[j]) / 0.001;
                assert!(dq.abs() <= l.velocity[j] * (1.0 + 1e-6), "joint {j} velocity {dq}");
                assert!(((dq - prev_dq[j]) / 0.001).abs() <= l.acceleration[j] * (1.0 + 1e-6));
                prev_dq[j] = dq;
            }
            prev = out.q;
        }
        assert!(c.commands_clamped > 0);
    }

    #[test]
    fn a_late_cycle_keeps_following_the_previous_chunk() {
        let (_, mut c, home) = setup();
        let q = |k: usize| {
            let mut q = home;
            q[0] += 0.5 * 5.0 * (k as f64 * 1e-3).powi(2);
            q
        };
        c.on_setpoints(&chunk(0, q, 30, false, Phase::Approach), 0);
        for t in 0..10 {
            c.cycle(t * MS);
        }
        // The next chunk starts at 15 ms, but this (late) cycle is still at 10 ms.
        let mut next = chunk(15 * MS, |k| q(k + 15), 30, false, Phase::Approach);
        next.grasp_id = 7;
        c.on_setpoints(&next, 10 * MS);
        assert_eq!(c.chunk_count(), 2);
        for t in 10..30 {
            let out = c.cycle(t * MS);
            assert!((out.q[0] - q(t as usize)[0]).abs() < 1e-12, "t = {t} ms");
        }
        assert_eq!(c.commands_clamped, 0);
    }

    #[test]
    fn a_stop_during_the_lift_reports_no_outcome_and_a_release_while_braking_waits() {
        let (_, mut c, home) = setup();
        let v = 1e-3;
        let mut t = 0;
        for n in 0..5u64 {
            c.on_setpoints(
                &chunk(
                    t,
                    |k| {
                        let mut q = home;
                        q[1] += v * (n as usize * 10 + k) as f64;
                        q
                    },
                    30,
                    false,
                    Phase::Lift,
                ),
                t,
            );
            for _ in 0..10 {
                assert_eq!(c.cycle(t).lift_done, None);
                t += MS;
            }
        }
        c.on_estop(true);
        c.on_estop(false); // released while still braking: latched
        let mut done = Vec::new();
        while c.mode() != ArmMode::Idle {
            let out = c.cycle(t);
            done.extend(out.lift_done);
            t += MS;
            assert!(t < 10_000 * MS);
        }
        assert!(done.is_empty(), "no outcome for a lift that an e-stop ended");
        assert_eq!(c.cycle(t).phase, Phase::None);
        assert_eq!(c.resets, 1);
    }

    #[test]
    fn a_silent_or_unfollowing_arm_is_not_commanded() {
        let (_, mut c, home) = setup();
        c.on_hardware_silent();
        assert!(!c.commanding());
        assert_eq!(c.cycle(MS).mode, ArmMode::Faulted);
        let mut moved = home;
        moved[4] += 0.3; // the arm restarted elsewhere
        c.on_measured(&moved);
        c.on_estop(false);
        assert!(c.commanding());
        assert_eq!(c.cycle(2 * MS).q, moved, "the reset resynchronized to the measured arm");
        // A reading that lags the commands is fine; one far from all of them is not.
        c.on_measured(&moved);
        assert!(c.commanding());
        let mut off = moved;
        off[0] += 0.1;
        c.on_measured(&off);
        assert!(!c.commanding(), "tracking error");
        assert_eq!(c.mode(), ArmMode::Faulted);
    }

    #[test]
    fn a_stalled_loop_catches_up_with_its_motion_and_a_foreign_continuation_is_rejected() {
        let (robot, mut c, home) = setup();
        // Joint 1 at 80 % of its velocity limit, reached with a gentle start.
        let v = 0.8 * robot.limits().velocity[0];
        let q = move |k: usize| {
            let t = k as f64 * 1e-3;
            let mut q = home;
            q[0] += if t < 0.5 { v * t * t } else { v * (t - 0.25) };
            q
        };
        let mut t = 0u64;
        let send = |c: &mut ArmController, t: u64| {
            let k = (t / MS) as usize;
            c.on_setpoints(&chunk(t, |i| q(k + i), 60, false, Phase::Approach), t);
        };
        while t < 700 * MS {
            if t.is_multiple_of(10 * MS) {
                send(&mut c, t);
            }
            c.cycle(t);
            t += MS;
        }
        // The node stalls for 40 ms. It then takes the newest chunk, 40 ms ahead of the arm's
        // last command, and its next step is clamped to the limits: the arm is behind.
        t += 40 * MS;
        send(&mut c, t);
        assert_eq!(c.setpoints_ignored, 0, "a chunk continuing the motion is not a jump");
        c.cycle(t);
        let behind = q((t / MS) as usize)[0] - c.enforcer.last().q[0];
        assert!(behind > c.jump_limit[0], "the arm lags by {behind} rad");
        t += 10 * MS;
        send(&mut c, t);
        assert_eq!(c.setpoints_ignored, 0, "nor is the next, with the arm still behind");
        c.cycle(t);
        while t < 1500 * MS {
            t += MS;
            if t.is_multiple_of(10 * MS) {
                send(&mut c, t);
            }
            assert_eq!(c.cycle(t).mode, ArmMode::Moving);
        }
        let k = (t / MS) as usize;
        assert!((c.enforcer.last().q[0] - q(k)[0]).abs() < 1e-6, "caught up");
        assert_eq!(c.setpoints_ignored, 0);
        // Same grasp, but another path: rejected.
        let mut other = chunk(t, |i| q(k + i), 60, false, Phase::Approach);
        for s in other.q.iter_mut().take(60) {
            s[3] += 0.2;
        }
        c.on_setpoints(&other, t);
        assert_eq!(c.setpoints_ignored, 1);
    }

    #[test]
    fn a_stall_of_the_whole_loop_is_not_the_producers_silence() {
        let (_, mut c, home) = setup(); // setpoint timeout 20 ms
        let v = 0.2e-3; // 0.2 rad/s on joint 1, within every limit after the first ms
        let q = move |k: usize| {
            let mut q = home;
            q[0] += v * k as f64;
            q
        };
        let send = |c: &mut ArmController, t: u64| {
            let k = (t / MS) as usize;
            c.on_setpoints(&chunk(t, |i| q(k + i), 110, false, Phase::Approach), t);
        };
        let mut t = 0;
        while t < 100 * MS {
            if t % (5 * MS) == 0 {
                send(&mut c, t);
            }
            c.cycle(t);
            t += MS;
        }
        // The loop itself does not run for 60 ms (nor does anything else): the chunk still
        // covers the time, and the producer was not given its 20 ms.
        t += 60 * MS;
        assert_eq!(c.cycle(t).mode, ArmMode::Moving);
        t += MS;
        send(&mut c, t);
        assert_eq!(c.cycle(t).mode, ArmMode::Moving);
        // Now the producer stops while the loop runs: a controlled stop after 20 ms of it.
        let stop_from = t;
        while c.mode() == ArmMode::Moving {
            t += MS;
            c.cycle(t);
            assert!(t - stop_from < 30 * MS, "the producer's silence is caught");
        }
        assert!(t - stop_from > 19 * MS);
        assert_eq!(c.mode(), ArmMode::Stopping);
    }

    #[test]
    fn a_chunk_stamped_at_the_end_of_time_is_not_a_panic() {
        let (_, mut c, home) = setup();
        for t in 0..5 {
            c.on_setpoints(&chunk(t * MS, |_| home, 30, false, Phase::Approach), t * MS);
            assert_eq!(c.cycle(t * MS).mode, ArmMode::Moving);
        }
        c.on_setpoints(&chunk(u64::MAX - 5, |_| home, 30, false, Phase::Approach), 5 * MS);
        c.cycle(5 * MS);
    }

    #[test]
    fn stall_clock_counts_gaps_beyond_one_period() {
        let mut k = StallClock::new(0.001);
        for t in [0, 1, 2, 2, 7, 8, 6, 20] {
            k.observe(t * MS);
        }
        assert_eq!(k.stalled_ns, 4 * MS + 11 * MS);
    }

    #[test]
    fn a_chunk_far_from_the_arm_is_rejected() {
        let (_, mut c, home) = setup();
        let mut far = home;
        far[2] += 0.5;
        c.on_setpoints(&chunk(0, |_| far, 10, true, Phase::Home), 0);
        assert_eq!(c.setpoints_ignored, 1);
        assert_eq!(c.cycle(MS).q, home);
    }

    #[test]
    fn the_end_of_a_lift_is_reported_once() {
        let (_, mut c, home) = setup();
        let mut chunk_lift = chunk(0, |_| home, 10, false, Phase::Lift);
        for k in 5..10 {
            chunk_lift.phase[k] = Phase::Place.code();
        }
        c.on_setpoints(&chunk_lift, 0);
        let done: Vec<_> = (0..10).filter_map(|t| c.cycle(t * MS).lift_done).collect();
        assert_eq!(done, vec![7]);
    }

    #[test]
    fn a_smooth_motion_off_the_loops_grid_passes_unclamped() {
        // Chunks of a smooth motion (joint 1 at up to 0.5 rad/s) on a grid 0.3 ms off the loop's
        // deadlines, a new one every 5 ms reaching 4 ms back and 110 ms ahead.
        let (robot, mut c, home) = setup();
        let _ = robot;
        let start = 1_000 * MS + 300_000;
        let q = |k: usize| {
            let mut q = home;
            let t = k as f64 * 1e-3;
            q[0] += 0.5 * (1.0 - (t).cos());
            q
        };
        for cycle in 0..3_000u64 {
            let now = 1_000 * MS + cycle * MS;
            if cycle % 5 == 0 {
                let k0 = (now.saturating_sub(start) / MS) as usize;
                let k0 = k0.saturating_sub(4);
                c.on_setpoints(&chunk(start + k0 as u64 * MS, |k| q(k0 + k), 114, false, Phase::Approach), now);
            }
            c.cycle(now);
        }
        assert_eq!(c.commands_clamped, 0);
    }
}
