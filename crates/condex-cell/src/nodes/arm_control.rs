//! The `arm-control` node: [`condex_control::ArmLoop`] at 1 kHz between the planners and the
//! hardware the `[hardware]` section picks, with its inputs and outputs on the bus.
//!
//! Each cycle (on absolute deadlines, sleep then spin, or, for an arm whose state stream paces
//! the loop such as a Franka, on each state the robot sends): take the e-stop messages, the grasp
//! commands and the newest setpoint chunk and gripper command, run the loop (the limit
//! enforcer is the last step before the hardware), publish `ArmState` and `GripperState`,
//! and on the cycle a grasp's lift ends, its `GraspOutcome` with the crop and gripper depth
//! of the matching `GraspCommand`: the planner's new context trial. The control logic and
//! its safety behaviour are in `condex-control`.
//!
//! An arm whose own controller takes each motion whole (`hardware.arm = "ros2"`: a
//! joint_trajectory_controller) runs under [`condex_control::MotionLoop`] instead, at
//! `arm_control.rate_hz`: it takes every chunk of a motion, checks the whole motion against
//! the model's limits, sends it once and watches the arm follow; the messages in and out are
//! the same.

use super::NodeContext;
use crate::hardware::{self, ArmDevice};
use crate::runner::{Flow, Late, Node, Pace, Telemetry, Tick};
use anyhow::{Context, Result};
use condex_bus::{Publisher, Subscriber};
use condex_control::{ArmLoop, Inputs, MotionLoop, Report};
use condex_hw::{Arm, Gripper, GripperSetpoint, TrajectoryArm};
use condex_msgs::{ArmState, EStop, GraspCommand, GraspOutcome, GripperCommand, GripperState, JointSetpoints, Pose};

/// The loop over the configured arm.
enum Driver {
    /// Commanded every cycle, the limit enforcer the last step.
    Streamed(Box<ArmLoop<Box<dyn Arm>, Box<dyn Gripper>>>),
    /// A controller of its own takes each motion whole.
    WholeMotions(Box<MotionLoop<Box<dyn TrajectoryArm>, Box<dyn Gripper>>>),
}

impl Driver {
    fn setpoints_ignored(&self) -> u64 {
        match self {
            Driver::Streamed(l) => l.setpoints_ignored(),
            Driver::WholeMotions(l) => l.setpoints_ignored,
        }
    }
    fn commands_clamped(&self) -> u64 {
        match self {
            Driver::Streamed(l) => l.commands_clamped(),
            Driver::WholeMotions(l) => l.gripper_clamped,
        }
    }
    fn resets(&self) -> u64 {
        match self {
            Driver::Streamed(l) => l.controller().resets,
            Driver::WholeMotions(l) => l.resets,
        }
    }
    fn device_ticks_missed(&self) -> u64 {
        match self {
            Driver::Streamed(l) => l.device_ticks_missed,
            Driver::WholeMotions(_) => 0,
        }
    }
    /// Cycles later than the backend's deadline (its controller keeps the motion's on an arm
    /// that takes whole motions).
    fn deadlines_missed(&self) -> u64 {
        match self {
            Driver::Streamed(l) => l.controller().deadlines_missed,
            Driver::WholeMotions(_) => 0,
        }
    }
}

pub struct ArmControl {
    driver: Driver,
    setpoints: Subscriber<JointSetpoints>,
    gripper_commands: Subscriber<GripperCommand>,
    grasp_commands: Subscriber<GraspCommand>,
    estop: Subscriber<EStop>,
    arm_state: Publisher<ArmState>,
    gripper_state: Publisher<GripperState>,
    outcomes: Publisher<GraspOutcome>,
    /// Reused each cycle (no allocation in the loop once they have grown).
    estops: Vec<bool>,
    commands: Vec<GraspCommand>,
    rate_hz: f64,
    spin_us: u64,
    realtime_priority: i32,
    overruns: u64,
}

impl Node for ArmControl {
    const NAME: crate::NodeName = crate::NodeName::ArmControl;

    fn open(ctx: &NodeContext) -> Result<Option<Self>> {
        let cfg = ctx.config.arm_control.clone();
        let (rate_hz, spin_us, realtime_priority) = (cfg.rate_hz, cfg.spin_us, cfg.realtime_priority);
        let arm = hardware::open_arm(ctx)?;
        let gripper = hardware::open_gripper(ctx)?;
        let setpoints = ctx.bus.subscriber::<JointSetpoints>(&ctx.topics.setpoints)?;
        let gripper_commands = ctx.bus.subscriber::<GripperCommand>(&ctx.topics.gripper_command)?;
        let grasp_commands = ctx.bus.subscriber::<GraspCommand>(&ctx.topics.grasp_command)?;
        let estop = ctx.bus.subscriber::<EStop>(&ctx.topics.estop)?;
        let arm_state = ctx.bus.publisher::<ArmState>(&ctx.topics.arm_state, ctx.base_frame())?;
        let gripper_state = ctx.bus.publisher::<GripperState>(&ctx.topics.gripper_state, ctx.hand_frame())?;
        let outcomes = ctx.bus.publisher::<GraspOutcome>(&ctx.topics.grasp_outcome, ctx.base_frame())?;
        // The controller starts where the arm is: it waits for the arm's first reading.
        let stop_requested = || ctx.bus.termination_requested();
        let max_opening_m = ctx.sim.gripper.max_opening_m;
        let driver = match arm {
            ArmDevice::Streamed(arm) => ArmLoop::start(arm, gripper, ctx.robot.clone(), cfg, max_opening_m, stop_requested)
                .map(|l| l.map(|l| Driver::Streamed(Box::new(l)))),
            ArmDevice::WholeMotions(arm) => {
                let watch = hardware::ros2_arm(ctx).watch();
                MotionLoop::start(arm, gripper, ctx.robot.clone(), cfg, watch, max_opening_m, stop_requested)
                    .map(|l| l.map(|l| Driver::WholeMotions(Box::new(l))))
            }
        };
        let Some(driver) = driver.with_context(|| format!("starting the arm ({})", hardware::describe_arm(ctx)))? else { return Ok(None) };
        Ok(Some(Self {
            driver,
            setpoints,
            gripper_commands,
            grasp_commands,
            estop,
            arm_state,
            gripper_state,
            outcomes,
            estops: Vec::with_capacity(8),
            commands: Vec::with_capacity(8),
            rate_hz,
            spin_us,
            realtime_priority,
            overruns: 0,
        }))
    }

    fn pace(&self) -> Pace {
        if let Driver::Streamed(l) = &self.driver
            && l.arm().paces_loop()
        {
            // A robot that sends its state every cycle: each step waits for it in `Arm::read`.
            return Pace::Device { realtime_priority: self.realtime_priority };
        }
        Pace::Fixed { period_s: 1.0 / self.rate_hz, spin_us: self.spin_us, late: Late::Skip, realtime_priority: self.realtime_priority }
    }

    fn step(&mut self, _ctx: &NodeContext, tick: Tick, telemetry: &mut Telemetry) -> Result<Flow> {
        self.overruns = tick.overruns;
        self.estops.clear();
        while let Some(e) = self.estop.receive()? {
            self.estops.push(e.engaged == 1);
        }
        self.commands.clear();
        while let Some(c) = self.grasp_commands.receive()? {
            self.commands.push(*c);
        }
        let gripper = self.gripper_commands.latest()?.map(|g| GripperSetpoint::from_msg(&g));
        let report = match &mut self.driver {
            Driver::Streamed(l) => {
                let setpoints = self.setpoints.latest()?;
                let inputs = Inputs { estops: &self.estops, grasp_commands: &self.commands, setpoints: setpoints.as_deref(), gripper };
                l.cycle(tick.deadline_ns, tick.late_ns, inputs)?
            }
            Driver::WholeMotions(l) => whole_motion_cycle(
                l,
                &mut self.setpoints,
                tick.deadline_ns + tick.late_ns,
                Inputs { estops: &self.estops, grasp_commands: &self.commands, setpoints: None, gripper },
            )?,
        };

        // Telemetry: a failed send is logged and counted, never a reason to leave the loop.
        if let Some(g) = report.gripper {
            let sent = self.gripper_state.send_with(|m| {
                m.width_m = g.width_m;
                m.force_n = g.force_n;
                m.moving = g.moving as u8;
                m.object_detected = g.object_detected as u8;
                m.rotation_sensed = g.in_hand_rotation_rad.is_some() as u8;
                m.in_hand_rotation_rad = g.in_hand_rotation_rad.unwrap_or(0.0) as f32;
            });
            telemetry.check("gripper state", sent);
        }
        if let Some(o) = report.outcome {
            let sent = self.outcomes.send_with(|m| {
                m.grasp_id = o.grasp_id;
                m.success = o.success as u8;
                m.grasp_in_base = Pose::from_isometry(&nalgebra::Isometry3::identity());
                if let Some(g) = o.gripper {
                    m.width_m = g.width_m;
                    m.force_n = g.force_n;
                }
                if let Some(c) = o.command {
                    m.object_id = c.object_id;
                    m.attempt = c.attempt;
                    m.depth_m = c.depth_m;
                    m.crop = c.crop;
                    m.grasp_in_base = c.grasp_in_base;
                }
            });
            if let Err(e) = sent {
                // An outcome is the planner's context: its loss is an error, not a warning.
                tracing::error!(grasp_id = o.grasp_id, "the grasp outcome could not be published: {e}");
            }
        }
        let out = report.out;
        let q_measured = report.measured.map_or(out.q, |m| m.q);
        let dq_measured = report.measured.map_or([0.0; 7], |m| m.dq);
        let tcp = Pose::from_isometry(&report.tcp_in_base);
        let rejected = self.setpoints.counts().1 + self.driver.setpoints_ignored();
        let clamped = self.driver.commands_clamped();
        let resets = self.driver.resets();
        // Cycles the loop missed: its ticker's overruns, or the robot's states it did not answer.
        let overruns = tick.overruns + self.driver.device_ticks_missed();
        let sent = self.arm_state.send_with(|m| {
            m.q = q_measured;
            m.dq = dq_measured;
            m.q_commanded = out.q;
            m.tcp_in_base = tcp;
            m.mode = out.mode.code();
            m.phase = out.phase.code();
            m.grasp_id = out.grasp_id;
            m.setpoints_rejected = rejected;
            m.commands_clamped = clamped;
            m.cycles_missed = overruns;
            m.resets = resets;
            m.control_time_ns = report.control_time_ns;
        });
        telemetry.check("arm state", sent);
        // A restarted planner gets the outcome history within 100 ms.
        if tick.cycle % 100 == 50 {
            telemetry.check("outcome history", self.outcomes.update_connections());
        }
        Ok(Flow::Continue)
    }

    fn stop(&mut self, _ctx: &NodeContext, _telemetry: &Telemetry) -> Result<()> {
        // A controller of its own would run on with nothing watching: a motion is stopped.
        if let Driver::WholeMotions(l) = &mut self.driver {
            l.shutdown();
        }
        tracing::info!(
            "stopping: {} commands clamped, {} setpoints rejected or ignored, {} overruns, {} robot ticks missed, {} cycles past the deadline",
            self.driver.commands_clamped(),
            self.setpoints.counts().1 + self.driver.setpoints_ignored(),
            self.overruns,
            self.driver.device_ticks_missed(),
            self.driver.deadlines_missed()
        );
        Ok(())
    }
}

/// One watch cycle of a whole-motion arm: every chunk that arrived (a motion is assembled from
/// all of them, not only the newest), then the cycle.
fn whole_motion_cycle(
    l: &mut MotionLoop<Box<dyn TrajectoryArm>, Box<dyn Gripper>>,
    setpoints: &mut Subscriber<JointSetpoints>,
    now_ns: u64,
    inputs: Inputs,
) -> Result<Report> {
    while let Some(c) = setpoints.receive()? {
        l.on_chunk(&c);
    }
    Ok(l.cycle(now_ns, inputs)?)
}
