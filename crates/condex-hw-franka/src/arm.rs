//! [`FrankaArm`]: a Franka arm as an [`Arm`] whose state stream paces the loop.

use crate::{Realtime, connect, device_name, error_names, not_ready};
use condex_hw::{Arm, Deadlines, HwError, JointReading};
use condex_motion::{Joints, LimitScale, RobotModel, smoothstep};
use franka::{
    ActiveMotionGenerator, FrankaError, JointPositions, MAX_JOINT_ACCELERATION, MAX_JOINT_JERK, MoveControllerMode, Robot, RobotState,
};

/// The rate limiter's acceleration and jerk bounds: Franka's (10 rad/s^2, 5000 rad/s^3) with
/// a tenth in hand. FCI v10 echoes the last command as float32, and the robot judges the next
/// one against that echo: a limiter at the bound itself (libfranka keeps 0.001) was refused by
/// franka-sim for 5000.47 rad/s^3.
const RATE_LIMIT_ACCELERATION: Joints = [0.9 * MAX_JOINT_ACCELERATION[0]; 7];
const RATE_LIMIT_JERK: Joints = [0.9 * MAX_JOINT_JERK[0]; 7];

/// What the enforcer in front of the arm keeps to, as shares of the model's limits: below the
/// rate limiter's acceleration, so that the limiter only rounds the corners of a clamped
/// command (the enforcer limits acceleration, not jerk) and catches up within a few cycles.
/// Level with it, the limiter fell behind a clamped jump for its whole ramp and, tracking
/// velocity rather than position, overshot it by 0.024 rad and oscillated.
pub const COMMAND_SCALE: LimitScale = LimitScale { velocity: 1.0, acceleration: 0.8, jerk: 0.9 };

/// The farthest a motion's first command may be from the robot's reference, rad.
const MAX_START_OFFSET_RAD: f64 = 0.05;
/// Cycles over which a motion blends from the robot's reference into the loop's commands: a
/// 0.01 rad offset then moves at most 0.04 rad/s, 0.3 rad/s^2.
const START_BLEND_CYCLES: u32 = 500;

/// How to reach and drive the arm.
#[derive(Clone, Debug)]
pub struct ArmOptions {
    /// `HOST` or `HOST:PORT` of the robot's FCI.
    pub host: String,
    pub model: RobotModel,
    pub realtime: Realtime,
}

/// Timing and quality of the cycles so far.
#[derive(Clone, Debug, Default)]
pub struct CycleStats {
    /// Commands sent.
    pub commands: u64,
    /// From a state's arrival to the command for it, ns, per command (the newest 600 000).
    pub latency_ns: Vec<u32>,
    /// The robot's own share of commands that arrived in time (`control_command_success_rate`),
    /// at the newest state of a motion.
    pub success_rate: Option<f64>,
    /// Gaps in the robot's clock between two states read in a motion (missed cycles), ms.
    pub missed_ms: u64,
}

/// A Franka FR3 or Panda over FCI.
pub struct FrankaArm {
    device: String,
    host: String,
    /// The connection, boxed and freed in `drop` after the motion that borrows it (see
    /// [`FrankaArm::open`]).
    robot: &'static Robot,
    motion: Option<ActiveMotionGenerator<'static, JointPositions>>,
    state: RobotState,
    read_at_ns: u64,
    velocity_upper: Joints,
    velocity_lower: Joints,
    /// The last command sent in this motion: the robot time of the state it answered, ms, and
    /// the command with the velocity and acceleration of its finite differences from the base
    /// it was limited against.
    sent: Option<(u64, [Joints; 3])>,
    fault: Option<String>,
    stats: CycleStats,
    /// The robot's reference minus the loop's command at the start of the motion, and the
    /// cycles blended since (see [`START_BLEND_CYCLES`]).
    start_offset: Option<(Joints, u32)>,
    /// The loop's last command (before the start blend).
    last_target: Option<Joints>,
}

impl FrankaArm {
    /// Connects, reads the first state, and refuses a robot that cannot be commanded (a reflex,
    /// the user stop pressed, FCI off), saying what to do.
    pub fn open(options: &ArmOptions) -> Result<Self, HwError> {
        let device = device_name(options.model, &options.host);
        let robot = connect(&options.host, options.model, options.realtime)?;
        // A motion borrows the robot for its whole life, and the arm keeps both: the robot is
        // leaked here and freed in `drop`, after the motion (the connection must close: an FCI
        // server takes one client at a time).
        let robot: &'static Robot = Box::leak(Box::new(robot));
        let state = robot.read_once().map_err(|e| HwError::link(device.clone(), e))?;
        if let Some(why) = not_ready(&state, &options.host) {
            return Err(HwError::Device { device, message: why });
        }
        let limits = options.model.robot().limits().clone();
        tracing::info!("{device}: FCI server version {}, robot mode {:?}, q = {:?}", robot.server_version(), state.robot_mode, state.q);
        Ok(Self {
            device,
            host: options.host.clone(),
            robot,
            motion: None,
            state,
            read_at_ns: condex_msgs::now_ns(),
            velocity_upper: limits.velocity,
            velocity_lower: limits.velocity.map(|v| -v),
            sent: None,
            fault: None,
            stats: CycleStats::default(),
            start_offset: None,
            last_target: None,
        })
    }

    /// The robot's clock at the newest state, ms (one tick a control cycle).
    pub fn robot_time_ms(&self) -> u64 {
        self.state.time.as_millis()
    }

    /// The newest robot state.
    pub fn state(&self) -> &RobotState {
        &self.state
    }

    /// The connection, for requests outside the loop (the error recovery, the collision
    /// thresholds).
    pub fn robot(&self) -> &Robot {
        self.robot
    }

    pub fn stats(&self) -> &CycleStats {
        &self.stats
    }

    /// The latched fault, if the robot stopped itself.
    pub fn fault(&self) -> Option<&str> {
        self.fault.as_deref()
    }

    fn latch(&mut self, message: String) -> HwError {
        if self.fault.is_none() {
            tracing::error!("{}: {message}", self.device);
            self.fault = Some(message.clone());
        }
        HwError::Fault { device: self.device.clone(), message }
    }

    /// A motion that ended with an error: a fault, with the robot's error flags by name.
    fn motion_failed(&mut self, e: FrankaError) -> HwError {
        self.motion = None;
        self.sent = None;
        self.start_offset = None;
        let errors = match &e {
            FrankaError::Control(c) => c.log.last().map(|r| error_names(&r.state.last_motion_errors)),
            _ => None,
        }
        .or_else(|| self.robot.read_once().ok().map(|s| error_names(&s.last_motion_errors)))
        .unwrap_or_else(|| "unknown".into());
        self.latch(format!(
            "the motion was aborted: {e} (errors: {errors}); nothing moves until `condex hw reset franka --host {}`",
            self.host
        ))
    }

    /// What the next command is rate-limited against: the robot's reference for the cycle
    /// before, as the robot differenced it (franka-sim's behaviour, checked against its
    /// traces).
    /// - The state echoes the last command (`q_d`, to its float32 rounding): its `dq_d` and
    ///   `ddq_d` are the robot's own differences (over two cycles where a state went
    ///   unanswered), with the command's exact position.
    /// - It does not, but the last command answered the state before: that command arrived
    ///   after this state was sent, and is the reference all the same (franka-sim rewinds
    ///   the extrapolation it had made in its place), with its own differences.
    /// - The state before went unanswered: the robot extrapolated it, and the echo is that
    ///   extrapolation, as libfranka uses it.
    fn rate_limit_base(&self) -> [Joints; 3] {
        let s = &self.state;
        match self.sent {
            None => [s.q_d, [0.0; 7], [0.0; 7]],
            Some((_, [q, _, _])) if (0..7).all(|j| (q[j] - s.q_d[j]).abs() < 1e-6) => [q, s.dq_d, s.ddq_d],
            Some((answered_ms, last)) if answered_ms + 1 == s.time.as_millis() => last,
            Some(_) => [s.q_d, s.dq_d, s.ddq_d],
        }
    }

    /// Ends the running motion where the robot was last commanded, with `motion_finished`.
    fn finish(&mut self) -> Result<(), HwError> {
        let Some(mut motion) = self.motion.take() else { return Ok(()) };
        let q = self.sent.map_or(self.state.q_d, |(_, [q, _, _])| q);
        self.sent = None;
        self.start_offset = None;
        let mut last = JointPositions::new(q);
        last.motion_finished = true;
        motion.write_once(&last, None).map_err(|e| self.motion_failed(e))
    }
}

/// A Franka stops its motion (`communication_constraints_violation`) when 20 commands in a row
/// missed their 1 ms cycle: the loop stops the arm itself at that lateness rather than
/// command a robot that has stopped, and takes 20 ms without a state for a lost robot.
const DEADLINES: Deadlines = Deadlines { state_timeout_ms: 20, max_late_ms: 20 };

impl Arm for FrankaArm {
    fn read(&mut self) -> Result<Option<JointReading>, HwError> {
        let previous_ms = self.state.time.as_millis();
        let state = match self.motion.as_mut() {
            Some(m) => match m.read_once() {
                Ok((state, _)) => state,
                Err(e) => return Err(self.motion_failed(e)),
            },
            None => self.robot.read_once().map_err(|e| HwError::link(self.device.clone(), e))?,
        };
        self.read_at_ns = condex_msgs::now_ns();
        if self.motion.is_some() {
            self.stats.missed_ms += state.time.as_millis().saturating_sub(previous_ms + 1);
            self.stats.success_rate = Some(state.control_command_success_rate);
        }
        self.state = state;
        if self.fault.is_none()
            && let Some(why) = not_ready(&self.state, &self.host)
        {
            self.motion = None;
            self.sent = None;
            self.start_offset = None;
            return Err(self.latch(why));
        }
        Ok(Some(JointReading {
            q: self.state.q,
            dq: self.state.dq,
            stamp_ns: self.read_at_ns,
            device_time_ns: Some(self.state.time.as_millis() * 1_000_000),
        }))
    }

    fn command(&mut self, q: &Joints, _dq: &Joints) -> Result<(), HwError> {
        if let Some(f) = &self.fault {
            return Err(HwError::Fault { device: self.device.clone(), message: f.clone() });
        }
        if self.motion.is_none() {
            // The robot holds the arm at its reference `q_d`, which differs from the measured
            // position the loop started from (the arm sags under its controller by up to a
            // centiradian): the first command must be the reference itself.
            let offset: Joints = std::array::from_fn(|j| self.state.q_d[j] - q[j]);
            if let Some(j) = (0..7).find(|&j| offset[j].abs() > MAX_START_OFFSET_RAD) {
                return Err(HwError::Device {
                    device: self.device.clone(),
                    message: format!(
                        "the first command of a motion is {:.3} rad from where the robot holds joint {} ({:.4} rad; at most {MAX_START_OFFSET_RAD} rad): nothing sent",
                        offset[j].abs(),
                        j + 1,
                        self.state.q_d[j]
                    ),
                });
            }
            let motion = self
                .robot
                .start_joint_position_control(MoveControllerMode::JointImpedance)
                .map_err(|e| self.latch(format!("starting a joint position motion: {e}")))?;
            self.motion = Some(motion);
            self.start_offset = Some((offset, 0));
        }
        self.last_target = Some(*q);
        // Blend from the robot's reference into the loop's commands.
        let q = &match self.start_offset.as_mut() {
            Some((offset, cycles)) => {
                *cycles += 1;
                let w = 1.0 - smoothstep(*cycles as f64 / START_BLEND_CYCLES as f64);
                let blended: Joints = std::array::from_fn(|j| q[j] + w * offset[j]);
                if *cycles >= START_BLEND_CYCLES {
                    self.start_offset = None;
                }
                blended
            }
            None => *q,
        };
        // The enforcer kept position, velocity and acceleration within the model's limits; the
        // robot's rate limiter adds its jerk limit, against the last command as the robot
        // applied it.
        let [last_q, last_dq, last_ddq] = self.rate_limit_base();
        let limited = franka::limit_rate_joint_positions(
            &self.velocity_upper,
            &self.velocity_lower,
            &RATE_LIMIT_ACCELERATION,
            &RATE_LIMIT_JERK,
            q,
            &last_q,
            &last_dq,
            &last_ddq,
        )
        .map_err(|e| HwError::Device { device: self.device.clone(), message: format!("command refused: {e}") })?;
        let sent = self.motion.as_mut().expect("started above").write_once(&JointPositions::new(limited), None);
        if let Err(e) = sent {
            return Err(self.motion_failed(e));
        }
        let dq: Joints = std::array::from_fn(|j| (limited[j] - last_q[j]) / franka::DELTA_T);
        let ddq: Joints = std::array::from_fn(|j| (dq[j] - last_dq[j]) / franka::DELTA_T);
        self.sent = Some((self.state.time.as_millis(), [limited, dq, ddq]));
        let latency = condex_msgs::now_ns().saturating_sub(self.read_at_ns);
        self.stats.commands += 1;
        if self.stats.latency_ns.len() < 600_000 {
            self.stats.latency_ns.push(latency.min(u32::MAX as u64) as u32);
        }
        Ok(())
    }

    /// Ends the motion, once the start blend is done: until then the robot is still being
    /// moved onto the loop's last command, and a `motion_finished` there would stop it dead.
    fn release(&mut self) -> Result<(), HwError> {
        if self.start_offset.is_some()
            && let Some(q) = self.last_target
        {
            return self.command(&q, &[0.0; 7]);
        }
        self.finish()
    }

    fn paces_loop(&self) -> bool {
        true
    }

    fn command_scale(&self) -> LimitScale {
        COMMAND_SCALE
    }

    /// Between motions the robot holds the arm in its idle mode. Streaming a constant
    /// position instead keeps the link busy for nothing, and franka-sim's position servo on a
    /// loaded host lets joint 2 swing up to 0.047 rad in 8 s of such a hold at home, against
    /// 0.01 rad once the motion ended (2026-12-20, beside two busy loops).
    fn holds_itself(&self) -> bool {
        true
    }
    fn deadlines(&self) -> Deadlines {
        DEADLINES
    }
}

impl Drop for FrankaArm {
    fn drop(&mut self) {
        if self.motion.is_some()
            && let Err(e) = self.finish()
        {
            tracing::warn!("{}: ending the motion: {e}", self.device);
        }
        drop(self.motion.take());
        let robot: *const Robot = self.robot;
        // SAFETY: `robot` came from `Box::leak` in `open`, and nothing borrows it any more: the
        // only borrower the arm made, its motion, was dropped just above, and every other borrow
        // (`FrankaArm::robot`) ends with `&self`. The field is not used after this.
        drop(unsafe { Box::from_raw(robot.cast_mut()) });
    }
}
