//! The `trajectory` node: turns each `GraspCommand` into a ruckig-planned pick (to pregrasp,
//! straight-line approach, close, lift, place, open, home) and streams it to arm-control as
//! overlapping chunks of 1 kHz setpoints ([`condex_control::stream::Motion`]), each covering
//! the next `lookahead_ms`, every `send_period_ms`; it sends the gripper commands as the
//! motion enters the close and open phases, opening the fingers as the hand's geometry says
//! (`hardware.sim_config`'s `[gripper]`, the hand of the grasp trials). A new command while
//! moving replans from the motion's state at the moment the new plan starts, so the arm never
//! jumps. When arm-control reports a fault or e-stop, the motion is dropped.
//!
//! An arm whose controller takes each motion whole (`hardware.arm = "ros2"`) gets the whole
//! motion at once instead: its chunks one after another (8 a step), starting 150 ms out so
//! arm-control has them all and has checked them before the start; a new grasp while it moves
//! is refused (a controller's trajectory is not spliced). The gripper commands still follow
//! the arm's control clock, which there is the motion's progress on the controller.
//!
//! Motions are timed on the arm's control clock (`ArmState::control_time_ns`), not this
//! host's: on a robot that paces the loop with a clock slower than this host's (a loaded
//! simulator), the motion plays at its planned speed in the robot's ticks, and takes longer
//! in wall time.

use super::NodeContext;
use crate::config::TrajectoryConfig;
use crate::runner::{Flow, Late, Node, Pace, Telemetry, Tick};
use anyhow::Result;
use condex_bus::{Publisher, Subscriber};
use condex_control::stream::Motion;
use condex_grasp::GripperConfig;
use condex_motion::{GraspMotionConfig, GraspPlan, JointSample, Phase, Robot, plan_grasp};
use condex_msgs::{ArmMode, ArmState, GraspCommand, GripperCommand, JointSetpoints, SETPOINT_CHUNK, now_ns};

/// How far out a whole-motion arm's motion starts: time for all its chunks and the check.
pub const WHOLE_MOTION_LEAD_NS: u64 = 150_000_000;
/// Chunks a step sends a whole-motion arm: a 14 s motion is 110 chunks, and the bus keeps
/// 64 for arm-control, which drains them every cycle.
pub const WHOLE_MOTION_CHUNKS_PER_STEP: usize = 8;

pub struct Trajectory {
    cfg: TrajectoryConfig,
    robot: Robot,
    motion: GraspMotionConfig,
    /// The hand the planner's sampler and the grasp trials assume: it opens as wide for the
    /// approach as the trials that trained the model did.
    hand: GripperConfig,
    commands: Subscriber<GraspCommand>,
    arm_state: Subscriber<ArmState>,
    setpoints: Publisher<JointSetpoints>,
    gripper: Publisher<GripperCommand>,
    dt_ns: u64,
    lookahead: usize,
    latest_state: Option<ArmState>,
    active: Option<Motion>,
    /// The arm takes each motion whole ([`crate::config::ArmBackend::takes_whole_motions`]),
    /// and the next of the active motion's chunks to send it.
    whole_motions: bool,
    next_chunk: usize,
    planning: Option<Planning>,
    started_resets: Option<u64>,
}

impl Node for Trajectory {
    const NAME: crate::NodeName = crate::NodeName::Trajectory;

    fn open(ctx: &NodeContext) -> Result<Option<Self>> {
        let cfg = ctx.config.trajectory.clone();
        let motion = cfg.motion.clone();
        let dt_ns = (motion.dt_s * 1e9).round() as u64;
        let lookahead = (cfg.lookahead_ms * 1_000_000 / dt_ns).clamp(1, SETPOINT_CHUNK as u64) as usize;
        Ok(Some(Self {
            robot: ctx.robot.clone(),
            motion,
            hand: ctx.sim.gripper.clone(),
            commands: ctx.bus.subscriber::<GraspCommand>(&ctx.topics.grasp_command)?,
            arm_state: ctx.bus.subscriber::<ArmState>(&ctx.topics.arm_state)?,
            setpoints: ctx.bus.publisher::<JointSetpoints>(&ctx.topics.setpoints, ctx.base_frame())?,
            gripper: ctx.bus.publisher::<GripperCommand>(&ctx.topics.gripper_command, ctx.hand_frame())?,
            dt_ns,
            lookahead,
            latest_state: None,
            active: None,
            whole_motions: ctx.config.hardware.arm.takes_whole_motions(),
            next_chunk: 0,
            planning: None,
            started_resets: None,
            cfg,
        }))
    }

    /// The stream feeds a 1 kHz controller: it runs above the planner's and the camera's
    /// threads (below the control loops), or a busy moment starves it past the chunk's end.
    fn pace(&self) -> Pace {
        Pace::Fixed {
            period_s: self.cfg.send_period_ms as f64 * 1e-3,
            spin_us: 0,
            late: Late::Skip,
            realtime_priority: self.cfg.realtime_priority,
        }
    }

    fn step(&mut self, _ctx: &NodeContext, _tick: Tick, _telemetry: &mut Telemetry) -> Result<Flow> {
        let host_now = now_ns();
        if let Some(s) = self.arm_state.latest()? {
            self.latest_state = Some(*s);
        }
        let now = self.arm_time_ns(host_now);
        while let Some(cmd) = self.commands.receive()? {
            self.take_command(*cmd, now)?;
        }
        self.poll_planning(now)?;
        self.stream(now, host_now)?;
        Ok(Flow::Continue)
    }
}

impl Trajectory {
    /// The arm's control time at `host_now` (this host's clock), which motions are timed in:
    /// the newest arm state's `control_time_ns` plus the time since it was sent. A state is a
    /// few milliseconds old at most, so a robot clock slower than this host's (a loaded
    /// simulator) errs by a fraction of that, well inside a chunk's overlap with the next.
    /// This host's clock before the first state, and for states without a loop time (a replay).
    fn arm_time_ns(&self, host_now: u64) -> u64 {
        self.latest_state.map_or(host_now, |s| s.control_time_at(host_now))
    }

    fn take_command(&mut self, cmd: GraspCommand, now: u64) -> Result<()> {
        let Some(state) = self.latest_state else {
            tracing::warn!(grasp_id = cmd.grasp_id, "refusing the grasp: no arm state yet (is arm-control running?)");
            return Ok(());
        };
        let mode = ArmMode::from_code(state.mode);
        if !matches!(mode, Some(ArmMode::Idle | ArmMode::Moving)) {
            tracing::warn!(grasp_id = cmd.grasp_id, "refusing the grasp: the arm is {}", mode.map_or("in an unknown mode", |m| m.name()));
            return Ok(());
        }
        if self.planning.is_some() {
            tracing::warn!(grasp_id = cmd.grasp_id, "refusing the grasp: still planning the previous one");
            return Ok(());
        }
        if let Some(a) = &self.active
            && self.whole_motions
        {
            tracing::warn!(
                grasp_id = cmd.grasp_id,
                "refusing the grasp: the arm's controller runs grasp {}'s motion whole; the next grasp waits for its end",
                a.grasp_id
            );
            return Ok(());
        }
        if let Some(a) = &self.active
            && matches!(a.phase_at(now), Phase::Close | Phase::Lift)
        {
            tracing::warn!(
                grasp_id = cmd.grasp_id,
                "refusing the grasp: grasp {} is closing or lifting (its outcome is pending)",
                a.grasp_id
            );
            return Ok(());
        }
        self.planning =
            Some(Planning::spawn(&self.robot, &self.motion, self.active.as_ref(), &state, cmd, now, self.cfg.start_delay_ms * 1_000_000)?);
        Ok(())
    }

    /// A finished plan becomes the motion; one that finished too late for its start (a
    /// moving arm has passed that state already) is planned again with more lead time.
    fn poll_planning(&mut self, now: u64) -> Result<()> {
        let Some(result) = self.planning.as_ref().and_then(Planning::poll) else { return Ok(()) };
        let p = self.planning.take().expect("planning");
        match result {
            Ok((plan, planning_ms)) => {
                let on_time = self.active.is_none() || now + 1_000_000 <= p.start_ns;
                if on_time {
                    // From rest, the motion starts 20 ms out: a chunk that reaches arm-control a
                    // few ms late (a loaded host, a robot clock that jumped) then still starts at
                    // its first sample, not partway into its acceleration.
                    // A whole-motion arm gets every chunk and checks the motion before it starts.
                    let lead_ns = if self.whole_motions { WHOLE_MOTION_LEAD_NS } else { 20_000_000 };
                    let t0_ns = if self.active.is_none() { now + lead_ns } else { p.start_ns };
                    tracing::info!(
                        grasp_id = p.command.grasp_id,
                        "planned the grasp in {planning_ms:.1} ms: {:.2} s of motion{}",
                        plan.duration_s(),
                        if self.active.is_some() { " (replanned from the current motion)" } else { "" }
                    );
                    self.active =
                        Some(Motion::splice(&plan, self.active.as_ref(), p.command.grasp_id, p.command.width_m, t0_ns, self.dt_ns, now));
                    self.started_resets = self.latest_state.map(|s| s.resets);
                    self.next_chunk = 0;
                } else if p.lead_ns < 2_000_000_000 {
                    let state = self.latest_state.unwrap_or(p.state);
                    self.planning =
                        Some(Planning::spawn(&self.robot, &self.motion, self.active.as_ref(), &state, p.command, now, p.lead_ns * 3)?);
                } else {
                    tracing::warn!(grasp_id = p.command.grasp_id, "refusing the grasp: planning keeps taking longer than the lead time");
                }
            }
            Err(e) => tracing::warn!(grasp_id = p.command.grasp_id, "refusing the grasp: {e}"),
        }
        Ok(())
    }

    /// Why the motion must be dropped, if arm-control's state says so (and whether that
    /// state is too old to keep). `now`: the arm's time; `host_now`: this host's.
    fn void_reason(&self, a: &Motion, now: u64, host_now: u64) -> Option<(String, bool)> {
        let state = self.latest_state?;
        // A whole-motion arm's controller runs the motion on, whatever arm-control does: its
        // phases (the gripper's close and open) go on at the extrapolated time.
        if !self.whole_motions && host_now.saturating_sub(state.header.stamp_ns) > 100_000_000 {
            return Some(("arm-control is silent (no arm state for 100 ms)".into(), true));
        }
        let mode = ArmMode::from_code(state.mode);
        if matches!(mode, Some(ArmMode::Faulted | ArmMode::EStopped | ArmMode::Stopping)) {
            return Some((format!("arm-control reports {}", mode.map_or("?", |m| m.name())), false));
        }
        // A reset since the motion started (e.g. an e-stop engaged and released between two
        // ticks): the motion is void.
        if self.started_resets.is_some_and(|r| r != state.resets) {
            return Some(("arm-control was reset since the motion started".into(), false));
        }
        // Arm-control rejects a motion it cannot follow (e.g. one that would jump): stop
        // streaming it rather than play it to an arm that stands still.
        if now > a.t0_ns() + 200_000_000 && state.grasp_id != a.grasp_id && state.mode == ArmMode::Idle.code() {
            return Some(("arm-control did not take up the motion".into(), false));
        }
        None
    }

    fn stream(&mut self, now: u64, host_now: u64) -> Result<()> {
        let Some(a) = &self.active else { return Ok(()) };
        if let Some((why, stale_state)) = self.void_reason(a, now, host_now) {
            tracing::warn!(grasp_id = a.grasp_id, "{why}: dropping the motion");
            if stale_state {
                self.latest_state = None;
            }
            self.active = None;
            return Ok(());
        }
        if a.finished_at(now) {
            tracing::info!(grasp_id = a.grasp_id, "motion done");
            self.active = None;
            return Ok(());
        }
        let a = self.active.as_mut().expect("active");
        let t = &self.cfg;
        if let Some(s) =
            a.gripper_due(now, self.hand.approach_opening_m(a.width_m), self.hand.max_opening_m, t.gripper_speed_m_s, t.grasp_force_n)
        {
            let id = a.grasp_id;
            self.gripper.send_with(|m| {
                s.write_msg(m);
                m.grasp_id = id;
            })?;
        }
        if self.whole_motions {
            let end = (self.next_chunk + WHOLE_MOTION_CHUNKS_PER_STEP).min(a.whole_chunks());
            for k in self.next_chunk..end {
                self.setpoints.send_with(|m| {
                    a.write_whole_chunk(k, m);
                })?;
            }
            self.next_chunk = end;
            return Ok(());
        }
        let lookahead = self.lookahead;
        self.setpoints.send_with(|m| a.write_chunk(now, lookahead, m))?;
        Ok(())
    }
}

/// A plan being computed on a worker thread (30-70 ms), so streaming goes on meanwhile.
struct Planning {
    command: GraspCommand,
    state: ArmState,
    /// When the new motion is to start (a moving arm continues from the current motion's
    /// state then), and the lead time that was allowed.
    start_ns: u64,
    lead_ns: u64,
    result: std::sync::mpsc::Receiver<Result<(GraspPlan, f64), String>>,
}

impl Planning {
    fn spawn(
        robot: &Robot,
        motion: &GraspMotionConfig,
        active: Option<&Motion>,
        state: &ArmState,
        command: GraspCommand,
        now_ns: u64,
        lead_ns: u64,
    ) -> Result<Self> {
        let start_ns = now_ns + lead_ns;
        let start = match active {
            Some(a) => a.sample_at(start_ns),
            None => JointSample::at_rest(state.q_commanded),
        };
        let (tx, rx) = std::sync::mpsc::channel();
        let (robot, motion, grasp_in_base) = (robot.clone(), motion.clone(), command.grasp_in_base.to_isometry());
        std::thread::Builder::new().name("plan".into()).spawn(move || {
            // Planning (30-70 ms of IK) must not run at the streaming thread's real-time priority.
            if let Err(e) = condex_hw::rt::normal_priority() {
                tracing::warn!("planning thread kept the streaming thread's priority: {e}");
            }
            let began = std::time::Instant::now();
            let result = plan_grasp(&robot, &start, &grasp_in_base, &motion)
                .map(|p| (p, began.elapsed().as_secs_f64() * 1e3))
                .map_err(|e| e.to_string());
            let _ = tx.send(result);
        })?;
        Ok(Self { command, state: *state, start_ns, lead_ns, result: rx })
    }

    fn poll(&self) -> Option<Result<(GraspPlan, f64), String>> {
        match self.result.try_recv() {
            Ok(r) => Some(r),
            Err(std::sync::mpsc::TryRecvError::Empty) => None,
            Err(std::sync::mpsc::TryRecvError::Disconnected) => Some(Err("the planning thread died".into())),
        }
    }
}
