//! The simulated hardware as the cell's nodes see it: clients of the `hw/*` topics that the
//! `sim-hw` node serves (joint command and state, gripper command and state, raw depth).

use condex_bus::{Bus, BusError, Publisher, Subscriber, Topics};
use condex_hw::{Arm, Camera, Deadlines, Gripper, GripperReading, GripperSetpoint, HwError, JointReading};
use condex_motion::Joints;
use condex_msgs::{GripperCommand, GripperState, JointCommand, JointState, RawDepthFrame};

fn bus_error(device: &'static str) -> impl Fn(BusError) -> HwError {
    move |e| HwError::link(device, e)
}

/// The simulated arm: joint commands out on `hw/joint_command`, joint state in.
pub struct BusArm {
    joint_command: Publisher<JointCommand>,
    joint_state: Subscriber<JointState>,
    last_joint: Option<JointReading>,
}

const ARM: &str = "the simulated arm (sim-hw)";
const GRIPPER: &str = "the simulated gripper (sim-hw)";
const CAMERA: &str = "the simulated camera (sim-hw)";

impl BusArm {
    pub fn open(bus: &Bus, topics: &Topics) -> Result<Self, HwError> {
        Ok(Self {
            joint_command: bus.publisher(&topics.hw_joint_command, "panda_link0").map_err(bus_error(ARM))?,
            joint_state: bus.subscriber(&topics.hw_joint_state).map_err(bus_error(ARM))?,
            last_joint: None,
        })
    }
}

impl Arm for BusArm {
    fn read(&mut self) -> Result<Option<JointReading>, HwError> {
        if let Some(s) = self.joint_state.latest().map_err(bus_error(ARM))? {
            // Stamped on receipt: staleness is judged on this host's clock.
            self.last_joint = Some(JointReading { q: s.q, dq: s.dq, stamp_ns: condex_msgs::now_ns(), device_time_ns: None });
        }
        Ok(self.last_joint)
    }

    fn command(&mut self, q: &Joints, dq: &Joints) -> Result<(), HwError> {
        self.joint_command
            .send_with(|m| {
                m.q = *q;
                m.dq = *dq;
            })
            .map_err(bus_error(ARM))
    }

    /// sim-hw publishes a state every millisecond on this host: 100 ms without one is a dead
    /// process. A late cycle leaves the simulated arm on its last command, which harms
    /// nothing; 250 ms is beyond the whole-machine stalls a shared or loaded host shows (up
    /// to 100 ms), so only a loop that truly cannot run stops the arm.
    fn deadlines(&self) -> Deadlines {
        Deadlines { state_timeout_ms: 100, max_late_ms: 250 }
    }
}

/// The simulated gripper: gripper commands out on `hw/gripper_command`, its state in.
pub struct BusGripper {
    gripper_command: Publisher<GripperCommand>,
    gripper_state: Subscriber<GripperState>,
    last_gripper: Option<GripperReading>,
}

impl BusGripper {
    pub fn open(bus: &Bus, topics: &Topics) -> Result<Self, HwError> {
        Ok(Self {
            gripper_command: bus.publisher(&topics.hw_gripper_command, "panda_hand").map_err(bus_error(GRIPPER))?,
            gripper_state: bus.subscriber(&topics.hw_gripper_state).map_err(bus_error(GRIPPER))?,
            last_gripper: None,
        })
    }
}

impl Gripper for BusGripper {
    fn read(&mut self) -> Result<Option<GripperReading>, HwError> {
        if let Some(s) = self.gripper_state.latest().map_err(bus_error(GRIPPER))? {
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
        self.gripper_command.send_with(|m| setpoint.write_msg(m)).map_err(bus_error(GRIPPER))
    }
}

/// Raw depth frames from the bus (the sim camera in `sim-hw`).
pub struct BusCamera {
    frames: Subscriber<RawDepthFrame>,
    waitset: condex_bus::WaitSet,
    terminated: bool,
}

impl BusCamera {
    pub fn open(bus: &Bus, topics: &Topics) -> Result<Self, HwError> {
        Ok(Self {
            frames: bus.subscriber(&topics.raw_depth).map_err(bus_error(CAMERA))?,
            waitset: bus.waitset().map_err(bus_error(CAMERA))?,
            terminated: false,
        })
    }
}

impl Camera for BusCamera {
    fn next_frame(&mut self, timeout: std::time::Duration, on_frame: &mut dyn FnMut(&RawDepthFrame)) -> Result<bool, HwError> {
        if let Some(f) = self.frames.latest().map_err(bus_error(CAMERA))? {
            on_frame(&f);
            return Ok(true);
        }
        let guard = self
            .waitset
            .attach_notification(self.frames.listener())
            .map_err(|e| HwError::Device { device: CAMERA.into(), message: format!("cannot wait on {}: {e:?}", self.frames.topic()) })?;
        // Only SIGINT/SIGTERM stop: a wait interrupted by another signal (the process was
        // stopped and continued) goes on.
        if let Ok(iceoryx2::waitset::WaitSetRunResult::TerminationRequest) =
            self.waitset.wait_and_process_once_with_timeout(|_| iceoryx2::prelude::CallbackProgression::Stop, timeout)
        {
            self.terminated = true;
        }
        drop(guard);
        self.frames.clear_events();
        match self.frames.latest().map_err(bus_error(CAMERA))? {
            Some(f) => {
                on_frame(&f);
                Ok(true)
            }
            None => Ok(false),
        }
    }

    fn termination_requested(&self) -> bool {
        self.terminated
    }
}
