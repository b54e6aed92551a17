//! The one place that turns the `[hardware]` section of the cell config into devices: each
//! node asks for an arm, a gripper or a camera and gets the configured backend behind the
//! `condex-hw` trait. A new backend adds a variant to the enums of [`crate::config`] and an
//! arm to the matches here; nothing else in the cell changes.

use crate::config::{ArmBackend, CameraBackend, FrankaConfig, GripperBackend};
use crate::nodes::NodeContext;
use anyhow::{Context, Result};
use condex_hw::{Arm, Camera, Gripper, TrajectoryArm};

/// An arm as `hardware.arm` gives it: commanded each control cycle, or through a controller
/// of its own that takes each motion whole.
pub enum ArmDevice {
    Streamed(Box<dyn Arm>),
    WholeMotions(Box<dyn TrajectoryArm>),
}

/// The arm of `hardware.arm`.
pub fn open_arm(ctx: &NodeContext) -> Result<ArmDevice> {
    match ctx.config.hardware.arm {
        ArmBackend::Sim => Ok(ArmDevice::Streamed(Box::new(
            condex_hw_sim::BusArm::open(&ctx.bus, &ctx.topics).context("the simulated arm (hardware.arm = \"sim\")")?,
        ))),
        ArmBackend::Franka => {
            let f = franka(ctx)?;
            let options = condex_hw_franka::ArmOptions { host: f.host.clone(), model: ctx.config.robot.model, realtime: f.realtime };
            Ok(ArmDevice::Streamed(Box::new(condex_hw_franka::FrankaArm::open(&options).context("hardware.arm = \"franka\"")?)))
        }
        ArmBackend::Ros2 => {
            let ros2 = ctx.config.ros2.as_ref().context("section `[ros2]` is missing")?;
            let o = ros2_arm(ctx).options(ros2, &ctx.robot)?;
            Ok(ArmDevice::WholeMotions(Box::new(condex_hw_ros2::Ros2Arm::open(&o).context("hardware.arm = \"ros2\"")?)))
        }
    }
}

/// `[hardware.ros2_arm]`, or ur_robot_driver's defaults.
pub fn ros2_arm(ctx: &NodeContext) -> crate::ros2::Ros2ArmConfig {
    ctx.config.hardware.ros2_arm.clone().unwrap_or_default()
}

/// `[hardware.franka]` (the config check makes sure it is there when a device needs it).
fn franka(ctx: &NodeContext) -> Result<&FrankaConfig> {
    ctx.config.hardware.franka.as_ref().context("section `[hardware.franka]` is missing (host = \"<the robot's FCI address>\")")
}

/// The gripper of `hardware.gripper`.
pub fn open_gripper(ctx: &NodeContext) -> Result<Box<dyn Gripper>> {
    match ctx.config.hardware.gripper {
        GripperBackend::Sim => Ok(Box::new(
            condex_hw_sim::BusGripper::open(&ctx.bus, &ctx.topics).context("the simulated gripper (hardware.gripper = \"sim\")")?,
        )),
        GripperBackend::Franka => Ok(Box::new(
            condex_hw_franka::FrankaHand::open(&franka(ctx)?.host, ctx.config.robot.model).context("hardware.gripper = \"franka\"")?,
        )),
        GripperBackend::Robotiq => {
            let r =
                ctx.config.hardware.robotiq.as_ref().context("section `[hardware.robotiq]` is missing (port, open_count, closed_count)")?;
            Ok(Box::new(condex_hw_robotiq::RobotiqGripper::open(&r.options()?).context("hardware.gripper = \"robotiq\"")?))
        }
    }
}

/// The depth camera of `hardware.camera`.
pub fn open_camera(ctx: &NodeContext) -> Result<Box<dyn Camera>> {
    match ctx.config.hardware.camera {
        CameraBackend::Sim => {
            Ok(Box::new(condex_hw_sim::BusCamera::open(&ctx.bus, &ctx.topics).context("the simulated camera (hardware.camera = \"sim\")")?))
        }
        CameraBackend::Realsense => {
            let r = ctx.config.hardware.realsense.as_ref().context("section `[hardware.realsense]` is missing")?;
            Ok(Box::new(condex_hw_realsense::RealsenseCamera::open(&ctx.bus, &r.options()).context("hardware.camera = \"realsense\"")?))
        }
        CameraBackend::Ros2 => {
            let ros2 = ctx.config.ros2.as_ref().context("section `[ros2]` is missing")?;
            let o = ctx.config.hardware.ros2_camera.clone().unwrap_or_default().options(ros2)?;
            Ok(Box::new(condex_hw_ros2::Ros2Camera::open(&o).context("hardware.camera = \"ros2\"")?))
        }
    }
}

/// The arm, for messages: which backend, and where it is reached.
pub fn describe_arm(ctx: &NodeContext) -> String {
    match ctx.config.hardware.arm {
        ArmBackend::Sim => {
            format!("hardware.arm = \"sim\": the sim-hw node's joint state on topic {:?}; is sim-hw running?", ctx.topics.hw_joint_state)
        }
        ArmBackend::Franka => match &ctx.config.hardware.franka {
            Some(f) => format!("hardware.arm = \"franka\": the {} at {} over FCI", ctx.config.robot.model, f.host),
            None => "hardware.arm = \"franka\" without [hardware.franka]".into(),
        },
        ArmBackend::Ros2 => {
            let a = ros2_arm(ctx);
            format!(
                "hardware.arm = \"ros2\": the {} through {} and {}; is its driver running, on the router and ROS_DOMAIN_ID of [ros2]?",
                ctx.config.robot.model, a.joint_states_topic, a.trajectory_topic
            )
        }
    }
}
