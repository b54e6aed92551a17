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
            let grasp_in_base = cmd.grasp_in_base.to_isometry();
            match plan_in_time(&robot, &motion, active.as_ref(), &state, &grasp_in_base, t.start_delay_ms) {
                Ok((plan, t0_ns, planning_ms)) => {
                    tracing::info!(
                        grasp_id = cmd.grasp_id,
                        "planned the grasp in {planning_ms:.1} ms: {:.2} s of motion{}",
                        plan.duration_s(),
                        if active.is_some() { " (replanned from the current motion)" } else { "" }
                    );
                    active = Some(activate(&plan, active.as_ref(), cmd.grasp_id, cmd.width_m, t0_ns, dt_ns, now));
                }
                Err(e) => tracing::warn!(grasp_id = cmd.grasp_id, "refusing the grasp: {e}"),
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
                Phase::ToPregrasp => Some(GripperSetpoint::Move { width_m: (a.width_m + 0.02).min(0.08), speed_m_s: t.gripper_speed_m_s }),
                Phase::Close => Some(GripperSetpoint::Grasp { width_m: 0.0, speed_m_s: t.gripper_speed_m_s, force_n: t.grasp_force_n }),
                Phase::Open => Some(GripperSetpoint::Move { width_m: 0.08, speed_m_s: t.gripper_speed_m_s }),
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

/// Plans from where the arm will be when the new motion starts. An arm at rest starts right
/// after planning; a moving arm continues from the current motion's state at the start time,
/// which must lie after planning has finished: when planning takes longer than the delay,
/// it tries again with a longer one.
fn plan_in_time(
    robot: &Robot,
    motion: &GraspMotionConfig,
    active: Option<&Active>,
    state: &ArmState,
    grasp_in_base: &nalgebra::Isometry3<f64>,
    start_delay_ms: u64,
) -> Result<(GraspPlan, u64, f64)> {
    let mut delay_ns = start_delay_ms * 1_000_000;
    for _ in 0..4 {
        let began = now_ns();
        let start_ns = began + delay_ns;
        let start = match active {
            Some(a) => a.sample_at(start_ns),
            None => JointSample::at_rest(state.q_commanded),
        };
        let plan = plan_grasp(robot, &start, grasp_in_base, motion)?;
        let done = now_ns();
        let planning_ms = (done - began) as f64 * 1e-6;
        match active {
            None => return Ok((plan, done + 2_000_000, planning_ms)),
            Some(_) if done + 1_000_000 <= start_ns => return Ok((plan, start_ns, planning_ms)),
            Some(_) => delay_ns = (done - began) * 3,
        }
    }
    anyhow::bail!("planning kept taking longer than the time to the motion's start")
}

/// The motion to stream: the new plan from `t0_ns` on; when it replaces a running motion, that
/// motion's samples up to the new plan's start come first (the new plan starts from the old
/// one's sample there), so the stream stays one continuous motion on one time grid.
fn activate(plan: &GraspPlan, previous: Option<&Active>, grasp_id: u64, width_m: f64, t0_ns: u64, dt_ns: u64, now_ns: u64) -> Active {
    let new = plan.samples().map(|(p, s)| (p, *s));
    match previous {
        Some(old) => {
            let from = old.index_at(now_ns.saturating_sub(BACKLOG_NS)).min(old.samples.len() - 1);
            let start = old.index_at(t0_ns).clamp(from, old.samples.len() - 1);
            let samples = old.samples[from..start].iter().copied().chain(new).collect();
            Active { grasp_id, width_m, samples, t0_ns: old.t0_ns + from as u64 * dt_ns, dt_ns, last_phase: old.last_phase }
        }
        None => Active { grasp_id, width_m, samples: new.collect(), t0_ns, dt_ns, last_phase: None },
    }
}
