//! The hardware reached over the bus: the `hw/*` topics of a hardware process (`sim-hw` now,
//! a real driver process later). arm-control holds a [`BusArm`] as its `Arm` and `Gripper`.

use crate::{Arm, Camera, Gripper, GripperReading, GripperSetpoint, HwError, JointReading};
use condex_bus::{Bus, Publisher, Subscriber, Topics};
use condex_motion::Joints;
use condex_msgs::{GripperAction, GripperCommand, GripperState, JointCommand, JointState, RawDepthFrame};

pub struct BusArm {
    joint_command: Publisher<JointCommand>,
    joint_state: Subscriber<JointState>,
    gripper_command: Publisher<GripperCommand>,
    gripper_state: Subscriber<GripperState>,
    last_joint: Option<JointReading>,
    last_gripper: Option<GripperReading>,
}

impl BusArm {
    pub fn open(bus: &Bus, topics: &Topics) -> Result<Self, HwError> {
        Ok(Self {
            joint_command: bus.publisher(&topics.hw_joint_command, "panda_link0")?,
            joint_state: bus.subscriber(&topics.hw_joint_state)?,
            gripper_command: bus.publisher(&topics.hw_gripper_command, "panda_hand")?,
            gripper_state: bus.subscriber(&topics.hw_gripper_state)?,
            last_joint: None,
            last_gripper: None,
        })
    }
}

impl Arm for BusArm {
    fn read(&mut self) -> Result<Option<JointReading>, HwError> {
        if let Some(s) = self.joint_state.latest()? {
            // Stamped on receipt: staleness is judged on this host's clock.
            self.last_joint = Some(JointReading { q: s.q, dq: s.dq, stamp_ns: condex_msgs::now_ns() });
        }
        Ok(self.last_joint)
    }

    fn command(&mut self, q: &Joints, dq: &Joints) -> Result<(), HwError> {
        self.joint_command.send_with(|m| {
            m.q = *q;
            m.dq = *dq;
        })?;
        Ok(())
    }
}

impl Gripper for BusArm {
    fn read(&mut self) -> Result<Option<GripperReading>, HwError> {
        if let Some(s) = self.gripper_state.latest()? {
            self.last_gripper = Some(GripperReading {
                width_m: s.width_m,
                force_n: s.force_n,
                moving: s.moving == 1,
                object_detected: s.object_detected == 1,
                in_hand_rotation_rad: (s.rotation_sensed == 1).then_some(s.in_hand_rotation_rad as f64),
                stamp_ns: s.header.stamp_ns,
            });
        }
        Ok(self.last_gripper)
    }

    fn command(&mut self, setpoint: &GripperSetpoint) -> Result<(), HwError> {
        self.gripper_command.send_with(|m| write_gripper_command(m, setpoint))?;
        Ok(())
    }
}

/// Fills a [`GripperCommand`] message from a setpoint.
pub fn write_gripper_command(m: &mut GripperCommand, setpoint: &GripperSetpoint) {
    match *setpoint {
        GripperSetpoint::Move { width_m, speed_m_s } => {
            m.action = GripperAction::Move.code();
            m.width_m = width_m;
            m.speed_m_s = speed_m_s;
        }
        GripperSetpoint::Grasp { width_m, speed_m_s, force_n } => {
            m.action = GripperAction::Grasp.code();
            m.width_m = width_m;
            m.speed_m_s = speed_m_s;
            m.force_n = force_n;
        }
        GripperSetpoint::Stop => m.action = GripperAction::Stop.code(),
    }
}

/// The setpoint a (validated) [`GripperCommand`] asks for.
pub fn gripper_setpoint(m: &GripperCommand) -> GripperSetpoint {
    match GripperAction::from_code(m.action) {
        Some(GripperAction::Move) => GripperSetpoint::Move { width_m: m.width_m, speed_m_s: m.speed_m_s },
        Some(GripperAction::Grasp) => GripperSetpoint::Grasp { width_m: m.width_m, speed_m_s: m.speed_m_s, force_n: m.force_n },
        Some(GripperAction::Stop) | None => GripperSetpoint::Stop,
    }
}

/// Raw depth frames from the bus (the sim camera in `sim-hw`, or a camera driver process).
pub struct BusCamera {
    frames: Subscriber<RawDepthFrame>,
    waitset: condex_bus::WaitSet,
    terminated: bool,
}

impl BusCamera {
    pub fn open(bus: &Bus, topics: &Topics) -> Result<Self, HwError> {
        Ok(Self { frames: bus.subscriber(&topics.raw_depth)?, waitset: bus.waitset()?, terminated: false })
    }

    /// True once SIGINT/SIGTERM arrived while waiting for a frame (the WaitSet takes the
    /// signal, so `Bus::termination_requested` no longer sees it).
    pub fn termination_requested(&self) -> bool {
        self.terminated
    }
}

impl Camera for BusCamera {
    fn next_frame(&mut self, timeout: std::time::Duration, on_frame: &mut dyn FnMut(&RawDepthFrame)) -> Result<bool, HwError> {
        if let Some(f) = self.frames.latest()? {
            on_frame(&f);
            return Ok(true);
        }
        let guard = self
            .waitset
            .attach_notification(self.frames.listener())
            .map_err(|e| HwError::Other(format!("cannot wait on {}: {e:?}", self.frames.topic())))?;
        if let Ok(iceoryx2::waitset::WaitSetRunResult::TerminationRequest | iceoryx2::waitset::WaitSetRunResult::Interrupt) =
            self.waitset.wait_and_process_once_with_timeout(|_| iceoryx2::prelude::CallbackProgression::Stop, timeout)
        {
            self.terminated = true;
        }
        drop(guard);
        self.frames.clear_events();
        match self.frames.latest()? {
            Some(f) => {
                on_frame(&f);
                Ok(true)
            }
            None => Ok(false),
        }
    }
}
