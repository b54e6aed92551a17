//! The `trajectory` node: turns each `GraspCommand` into a ruckig-planned pick (to pregrasp,
//! straight-line approach, close, lift, place, open, home) and streams it to arm-control as
//! overlapping chunks of 1 kHz setpoints, each covering the next `lookahead_ms`; it sends the
//! gripper commands as the motion enters the close and open phases. A new command while
//! moving replans from the motion's state at the moment the new plan starts, so the arm never
//! jumps. When arm-control reports a fault or e-stop, the motion is dropped.

use super::{Housekeeping, NodeContext, phase_code};
use anyhow::Result;
use condex_hw::GripperSetpoint;
use condex_hw::bus_backend::write_gripper_command;
use condex_motion::{GraspMotionConfig, GraspPlan, JointSample, Phase, Robot, plan_grasp};
use condex_msgs::{ArmMode, ArmState, GraspCommand, GripperCommand, JointSetpoints, SETPOINT_CHUNK, now_ns};
use iceoryx2::prelude::CallbackProgression;
use std::time::Duration;

/// How far into the past each chunk reaches.
const BACKLOG_NS: u64 = 4_000_000;

/// A plan being streamed.
struct Active {
    grasp_id: u64,
    width_m: f64,
    samples: Vec<(Phase, JointSample)>,
    t0_ns: u64,
    dt_ns: u64,
    last_phase: Option<Phase>,
}

impl Active {
    fn index_at(&self, t_ns: u64) -> usize {
        (t_ns.saturating_sub(self.t0_ns) / self.dt_ns) as usize
    }

    /// The motion's state at `t_ns` (its last sample once finished).
    fn sample_at(&self, t_ns: u64) -> JointSample {
        let i = self.index_at(t_ns).min(self.samples.len() - 1);
        self.samples[i].1
    }
}

pub fn run(ctx: NodeContext) -> Result<()> {
    let t = ctx.config.trajectory.clone();
    let robot = Robot::panda();
    let motion = GraspMotionConfig::default();
    // The hand the planner's sampler and the grasp trials assume (the Franka Hand's fingers):
    // it opens as wide for the approach as the trials that trained the model did.
    let hand = condex_sim::SimConfig::default().gripper;
    let commands = ctx.bus.subscriber::<GraspCommand>(&ctx.topics.grasp_command)?;
    let arm_state = ctx.bus.subscriber::<ArmState>(&ctx.topics.arm_state)?;
    let mut setpoints = ctx.bus.publisher::<JointSetpoints>(&ctx.topics.setpoints, "panda_link0")?;
    let mut gripper = ctx.bus.publisher::<GripperCommand>(&ctx.topics.gripper_command, "panda_hand")?;
    let mut housekeeping = Housekeeping::new(&ctx)?;
    let waitset = ctx.bus.waitset()?;
    let command_guard = waitset.attach_notification(commands.listener())?;
    let _tick = waitset.attach_interval(Duration::from_millis(t.send_period_ms))?;
    let dt_ns = (motion.dt_s * 1e9).round() as u64;
    let lookahead = (t.lookahead_ms * 1_000_000 / dt_ns).clamp(1, SETPOINT_CHUNK as u64) as usize;
    let mut latest_state: Option<ArmState> = None;
    let mut active: Option<Active> = None;
    let mut planning: Option<Planning> = None;
    let mut started_resets: Option<u64> = None;
    // The stream feeds a 1 kHz controller: it runs above the planner's and the camera's threads
    // (below the control loops), or a busy moment starves it past the chunk's end.
    crate::nodes::realtime(t.realtime_priority);
    tracing::info!("ready");
    println!("condex node trajectory ready");
    loop {
        let mut command_event = false;
        let result = waitset.wait_and_process_once(|id| {
            command_event |= id.has_event_from(&command_guard);
            CallbackProgression::Continue
        });
        match result {
            Ok(iceoryx2::waitset::WaitSetRunResult::TerminationRequest | iceoryx2::waitset::WaitSetRunResult::Interrupt) => break,
            Ok(_) => {}
            Err(e) => anyhow::bail!("waiting for grasp commands: {e:?}"),
        }
        let now = now_ns();
        housekeeping.tick(&ctx.bus, now)?;
        if let Some(s) = arm_state.latest()? {
            latest_state = Some(*s);
        }
        if command_event {
            commands.clear_events();
        }
        while let Some(cmd) = commands.receive()? {
            let Some(state) = latest_state else {
                tracing::warn!(grasp_id = cmd.grasp_id, "refusing the grasp: no arm state yet (is arm-control running?)");
                continue;
            };
            let mode = ArmMode::from_code(state.mode);
            if !matches!(mode, Some(ArmMode::Idle | ArmMode::Moving)) {
                tracing::warn!(grasp_id = cmd.grasp_id, "refusing the grasp: the arm is {}", mode.map_or("in an unknown mode", |m| m.name()));
                continue;
            }
            if planning.is_some() {
                tracing::warn!(grasp_id = cmd.grasp_id, "refusing the grasp: still planning the previous one");
                continue;
            }
            if let Some(a) = &active {
                let phase = a.samples[a.index_at(now).min(a.samples.len() - 1)].0;
                if matches!(phase, Phase::Close | Phase::Lift) {
                    tracing::warn!(grasp_id = cmd.grasp_id, "refusing the grasp: grasp {} is closing or lifting (its outcome is pending)", a.grasp_id);
                    continue;
                }
            }
            planning = Some(Planning::spawn(&robot, &motion, active.as_ref(), &state, *cmd, now, t.start_delay_ms * 1_000_000)?);
        }
        // A finished plan becomes the motion; one that finished too late for its start (a
        // moving arm has passed that state already) is planned again with more lead time.
        if let Some(p) = &planning
            && let Some(result) = p.poll()
        {
            let p = planning.take().expect("planning");
            let now = now_ns();
            match result {
                Ok((plan, planning_ms)) => {
                    let on_time = active.is_none() || now + 1_000_000 <= p.start_ns;
                    if on_time {
                        let t0_ns = if active.is_none() { now + 2_000_000 } else { p.start_ns };
                        tracing::info!(
                            grasp_id = p.command.grasp_id,
                            "planned the grasp in {planning_ms:.1} ms: {:.2} s of motion{}",
                            plan.duration_s(),
                            if active.is_some() { " (replanned from the current motion)" } else { "" }
                        );
                        active = Some(activate(&plan, active.as_ref(), p.command.grasp_id, p.command.width_m, t0_ns, dt_ns, now));
                        started_resets = latest_state.map(|s| s.resets);
                    } else if p.lead_ns < 2_000_000_000 {
                        let state = latest_state.unwrap_or(p.state);
                        planning = Some(Planning::spawn(&robot, &motion, active.as_ref(), &state, p.command, now, p.lead_ns * 3)?);
                    } else {
                        tracing::warn!(grasp_id = p.command.grasp_id, "refusing the grasp: planning keeps taking longer than the lead time");
                    }
                }
                Err(e) => tracing::warn!(grasp_id = p.command.grasp_id, "refusing the grasp: {e}"),
            }
        }
        let Some(a) = &mut active else { continue };
        if let Some(state) = latest_state {
            if now.saturating_sub(state.header.stamp_ns) > 100_000_000 {
                tracing::warn!(grasp_id = a.grasp_id, "arm-control is silent (no arm state for 100 ms): dropping the motion");
                active = None;
                latest_state = None;
                continue;
            }
            let mode = ArmMode::from_code(state.mode);
            if matches!(mode, Some(ArmMode::Faulted | ArmMode::EStopped | ArmMode::Stopping)) {
                tracing::warn!(grasp_id = a.grasp_id, "arm-control reports {}: dropping the motion", mode.map_or("?", |m| m.name()));
                active = None;
                continue;
            }
            // A reset since the motion started (e.g. an e-stop engaged and released between two
            // ticks): the motion is void.
            if started_resets.is_some_and(|r| r != state.resets) {
                tracing::warn!(grasp_id = a.grasp_id, "arm-control was reset since the motion started: dropping the motion");
                active = None;
                continue;
            }
            // Arm-control rejects a motion it cannot follow (e.g. one that would jump): stop
            // streaming it rather than play it to an arm that stands still.
            if now > a.t0_ns + 200_000_000 && state.grasp_id != a.grasp_id && state.mode == ArmMode::Idle.code() {
                tracing::warn!(grasp_id = a.grasp_id, "arm-control did not take up the motion: dropping it");
                active = None;
                continue;
            }
        }
        let i_now = a.index_at(now);
        if i_now >= a.samples.len() {
            tracing::info!(grasp_id = a.grasp_id, "motion done");
            active = None;
            continue;
        }
        let phase = a.samples[i_now].0;
        if a.last_phase != Some(phase) {
            let setpoint = match phase {
                Phase::ToPregrasp => Some(GripperSetpoint::Move { width_m: hand.approach_opening_m(a.width_m), speed_m_s: t.gripper_speed_m_s }),
                Phase::Close => Some(GripperSetpoint::Grasp { width_m: 0.0, speed_m_s: t.gripper_speed_m_s, force_n: t.grasp_force_n }),
                Phase::Open => Some(GripperSetpoint::Move { width_m: hand.max_opening_m, speed_m_s: t.gripper_speed_m_s }),
                _ => None,
            };
            if let Some(s) = setpoint {
                let id = a.grasp_id;
                gripper.send_with(|m| {
                    write_gripper_command(m, &s);
                    m.grasp_id = id;
                })?;
            }
            a.last_phase = Some(phase);
        }
        // Each chunk starts a few ms in the past, so a control cycle running late still finds
        // its sample in the newest chunk.
        let i0 = a.index_at(now.saturating_sub(BACKLOG_NS));
        let end = (i0 + lookahead + (BACKLOG_NS / dt_ns) as usize).min(a.samples.len()).min(i0 + SETPOINT_CHUNK);
        let (grasp_id, t0_ns, dt) = (a.grasp_id, a.t0_ns + i0 as u64 * dt_ns, dt_ns as u32);
        let chunk = &a.samples[i0..end];
        let last = end == a.samples.len();
        setpoints.send_with(|m| {
            m.grasp_id = grasp_id;
            m.t0_ns = t0_ns;
            m.dt_ns = dt;
            m.count = chunk.len() as u32;
            for (k, (p, s)) in chunk.iter().enumerate() {
                m.phase[k] = phase_code(*p);
                m.q[k] = s.q;
                m.dq[k] = s.dq;
            }
            m.last = last as u8;
        })?;
    }
    tracing::info!("stopping");
    Ok(())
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
    fn spawn(robot: &Robot, motion: &GraspMotionConfig, active: Option<&Active>, state: &ArmState, command: GraspCommand, now_ns: u64, lead_ns: u64) -> Result<Self> {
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
            let result = plan_grasp(&robot, &start, &grasp_in_base, &motion).map(|p| (p, began.elapsed().as_secs_f64() * 1e3)).map_err(|e| e.to_string());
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

/// The motion to stream: the new plan from `t0_ns` on; when it replaces a running motion, that
/// motion's samples up to the new plan's start come first (the new plan starts from the old
/// one's sample there), so the stream stays one continuous motion on one time grid.
fn activate(plan: &GraspPlan, previous: Option<&Active>, grasp_id: u64, width_m: f64, t0_ns: u64, dt_ns: u64, now_ns: u64) -> Active {
    let new = plan.samples().map(|(p, s)| (p, *s));
    match previous {
        // The old motion ended before the new one starts: nothing to splice.
        Some(old) if old.index_at(t0_ns) >= old.samples.len() => Active { grasp_id, width_m, samples: new.collect(), t0_ns, dt_ns, last_phase: None },
        Some(old) => {
            let from = old.index_at(now_ns.saturating_sub(BACKLOG_NS)).min(old.samples.len() - 1);
            let start = old.index_at(t0_ns).clamp(from, old.samples.len() - 1);
            let samples = old.samples[from..start].iter().copied().chain(new).collect();
            Active { grasp_id, width_m, samples, t0_ns: old.t0_ns + from as u64 * dt_ns, dt_ns, last_phase: old.last_phase }
        }
        None => Active { grasp_id, width_m, samples: new.collect(), t0_ns, dt_ns, last_phase: None },
    }
}
