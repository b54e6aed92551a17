//! [`Ros2Arm`]: an arm through ros2_control (`ur_robot_driver`, or any driver with a
//! `joint_trajectory_controller`), as a [`TrajectoryArm`]: the controller runs the 1 kHz loop,
//! condex sends it whole motions and reads the arm back.
//!
//! - **State:** `sensor_msgs/JointState` (`/joint_states`, the joint_state_broadcaster's),
//!   matched to the model's joints by name, in any order and among any others (a gripper's
//!   finger joints). A message that lacks one of the model's joints, or has a non-finite
//!   value, is dropped and counted, and so is one whose joints jump farther from the last
//!   reading than the joints' speed limits allow (another publisher on the topic, a replayed
//!   bag). Velocities are optional (0 without them). Readings are stamped on receipt.
//! - **Motions:** one `trajectory_msgs/JointTrajectory` per motion to the controller's
//!   `~/joint_trajectory` topic (`/scaled_joint_trajectory_controller/joint_trajectory`, as
//!   ur_robot_driver starts it), with the model's joint names, a zero `header.stamp` ("start
//!   now") and one point every controller period (`controller_rate_hz`: positions,
//!   velocities and accelerations of the planned motion there, and its last sample). The
//!   first point is one period in: the controller starts from its own present state, which
//!   the motion's first sample is (the caller checked that).
//! - **Stop:** a one-point trajectory to the braking position, at rest, `within_s` ahead:
//!   a joint_trajectory_controller takes a new trajectory in place of the running one, and
//!   splines from its present state to that point. (Jazzy's controller refuses an empty
//!   trajectory, so there is no "cancel" message.)
//! - **Progress:** a UR's scaled controller slows the motion's time by the robot's speed
//!   scaling, which ur_robot_driver's speed_scaling_state_broadcaster publishes in percent
//!   (`std_msgs/Float64` on `/speed_scaling_state_broadcaster/speed_scaling`); a plain
//!   controller runs at 1. Until the first value arrives the rate is 1.

use condex_hw::{HwError, JointReading, TrajectoryArm};
use condex_motion::{DOF, JointSample, Joints};
use condex_msgs::now_ns;
use condex_ros2::msgs::{Duration as RosDuration, Float64Msg, Header, JointState, JointTrajectory, JointTrajectoryPoint};
use condex_ros2::{Connection, NodeInfo, Qos, RosNode, RosPublisher, RosSubscriber};
use std::time::{Duration, Instant};

/// Where the arm's driver and controller are.
#[derive(Debug, Clone)]
pub struct ArmOptions {
    pub connection: Connection,
    /// This node, as the ROS 2 graph shows it.
    pub node: NodeInfo,
    /// The model's joint names, base first (ur_robot_driver's names for the UR5e model).
    pub joint_names: Vec<String>,
    /// The model's joint speed limits, rad/s: a reading farther from the last one than they
    /// allow is not the arm's.
    pub velocity_limits: Joints,
    pub joint_states_topic: String,
    pub trajectory_topic: String,
    /// `None` for a controller that does not scale its speed.
    pub speed_scaling_topic: Option<String>,
    /// The controller's update rate: one trajectory point a period.
    pub controller_rate_hz: f64,
    pub qos: Qos,
    /// How long opening waits for the first joint state.
    pub start_timeout: Duration,
}

/// What the arm's subscriptions dropped, since the start.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct ArmCounts {
    pub joint_states: u64,
    /// Joint states without one of the model's joints, or with a non-finite value.
    pub unusable: u64,
    pub trajectories_sent: u64,
}

pub struct Ros2Arm {
    _node: RosNode,
    device: String,
    joint_names: Vec<String>,
    states: RosSubscriber<JointState>,
    scaling: Option<RosSubscriber<Float64Msg>>,
    trajectories: RosPublisher<JointTrajectory>,
    controller_period_s: f64,
    newest: Option<JointReading>,
    velocity_limits: Joints,
    rate: f64,
    counts: ArmCounts,
}

/// The slack a jump check allows beyond the joints' speed limits, rad (sensor noise, a
/// reading delayed on the way).
const JUMP_SLACK_RAD: f64 = 0.02;

/// Why `q` cannot follow `previous` after `dt_s`: a joint farther than its speed limit
/// (times 1.5, plus [`JUMP_SLACK_RAD`]) allows.
pub fn jump(previous: &Joints, q: &Joints, dt_s: f64, velocity_limits: &Joints) -> Option<String> {
    (0..DOF).find_map(|j| {
        let d = (q[j] - previous[j]).abs();
        (d > 1.5 * velocity_limits[j] * dt_s + JUMP_SLACK_RAD).then(|| {
            format!("joint {} jumps {d:.3} rad in {:.1} ms, faster than its limit of {} rad/s", j + 1, dt_s * 1e3, velocity_limits[j])
        })
    })
}

/// The model's joints in `state`, by name; `Err` says what is missing or not finite.
pub fn reading_from(state: &JointState, joint_names: &[String]) -> Result<(Joints, Joints), String> {
    let mut q = [0.0; DOF];
    let mut dq = [0.0; DOF];
    for (j, name) in joint_names.iter().enumerate().take(DOF) {
        let Some(i) = state.name.iter().position(|n| n == name) else {
            return Err(format!("no joint {name:?} (it has {:?})", state.name));
        };
        let Some(&p) = state.position.get(i) else {
            return Err(format!("{} names but {} positions", state.name.len(), state.position.len()));
        };
        let v = if state.velocity.is_empty() { 0.0 } else { state.velocity.get(i).copied().unwrap_or(f64::NAN) };
        if !(p.is_finite() && v.is_finite()) {
            return Err(format!("joint {name:?}: position {p}, velocity {v}"));
        }
        q[j] = p;
        dq[j] = v;
    }
    Ok((q, dq))
}

/// The `JointTrajectory` of `motion` (samples every `dt_s`) for a controller updating every
/// `period_s`: a point each period from the first period on, and the last sample.
pub fn trajectory_of(motion: &[JointSample], dt_s: f64, period_s: f64, joint_names: &[String]) -> JointTrajectory {
    let n = joint_names.len().min(DOF);
    let step = ((period_s / dt_s).round() as usize).max(1);
    let mut indices: Vec<usize> = (step..motion.len()).step_by(step).collect();
    if motion.len() > 1 && indices.last() != Some(&(motion.len() - 1)) {
        indices.push(motion.len() - 1);
    }
    let last = motion.len().saturating_sub(1);
    let points = indices
        .into_iter()
        .map(|k| {
            let s = &motion[k];
            // The motion ends at rest (the caller checked it): exactly, as a controller wants it.
            let rest = k == last;
            JointTrajectoryPoint {
                positions: s.q[..n].to_vec(),
                velocities: if rest { vec![0.0; n] } else { s.dq[..n].to_vec() },
                accelerations: if rest { vec![0.0; n] } else { s.ddq[..n].to_vec() },
                effort: Vec::new(),
                time_from_start: RosDuration::from_ns((k as f64 * dt_s * 1e9).round() as i64),
            }
        })
        .collect();
    JointTrajectory { header: Header::default(), joint_names: joint_names[..n].to_vec(), points }
}

impl Ros2Arm {
    pub fn open(o: &ArmOptions) -> Result<Self, HwError> {
        let device = format!("ROS 2 arm {}", o.trajectory_topic);
        let link = |e: condex_ros2::RosError| HwError::link(&device, e);
        if o.joint_names.is_empty() || o.joint_names.len() > DOF {
            return Err(HwError::Device { device, message: format!("{} joint names; the model has 1 to {DOF}", o.joint_names.len()) });
        }
        let node = RosNode::open(&o.connection, o.node.clone()).map_err(link)?;
        let mut states = node.subscriber::<JointState>(&o.joint_states_topic, o.qos).map_err(link)?;
        let scaling = match &o.speed_scaling_topic {
            Some(t) => Some(node.subscriber::<Float64Msg>(t, o.qos).map_err(link)?),
            None => None,
        };
        let trajectories = node.publisher::<JointTrajectory>(&o.trajectory_topic, o.qos).map_err(link)?;
        let mut counts = ArmCounts::default();
        let until = Instant::now() + o.start_timeout;
        let first = loop {
            let left = until.saturating_duration_since(Instant::now());
            if left.is_zero() {
                let c = states.counts();
                return Err(HwError::Device {
                    device,
                    message: format!(
                        "no sensor_msgs/JointState with the joints {:?} on {} within {:?} ({} received, {} unusable, {} dropped); is the driver running, on this ROS_DOMAIN_ID and router?",
                        o.joint_names,
                        states.topic().name,
                        o.start_timeout,
                        c.received,
                        counts.unusable,
                        c.dropped()
                    ),
                });
            }
            if let Some(r) = states.recv_timeout(left) {
                counts.joint_states += 1;
                match reading_from(&r.message, &o.joint_names) {
                    Ok((q, dq)) => break JointReading { q, dq, stamp_ns: now_ns(), device_time_ns: None },
                    Err(why) => {
                        counts.unusable += 1;
                        if counts.unusable <= 3 {
                            tracing::warn!(topic = %states.topic().name, "a joint state was dropped: {why}");
                        }
                    }
                }
            }
        };
        tracing::info!(
            topic = %trajectories.topic().name,
            "ROS 2 arm: joint states on {}, q = {:?}; motions to {} at {} Hz{}",
            states.topic().name,
            &first.q[..o.joint_names.len()],
            trajectories.topic().name,
            o.controller_rate_hz,
            o.speed_scaling_topic.as_ref().map_or(String::new(), |t| format!(", speed scaling from {t}"))
        );
        Ok(Self {
            _node: node,
            device,
            joint_names: o.joint_names.clone(),
            states,
            scaling,
            trajectories,
            controller_period_s: 1.0 / o.controller_rate_hz,
            newest: Some(first),
            velocity_limits: o.velocity_limits,
            rate: 1.0,
            counts,
        })
    }

    pub fn counts(&self) -> ArmCounts {
        self.counts
    }

    fn send(&mut self, t: &JointTrajectory) -> Result<(), HwError> {
        self.trajectories.publish(t).map_err(|e| HwError::link(&self.device, e))?;
        self.counts.trajectories_sent += 1;
        Ok(())
    }
}

impl TrajectoryArm for Ros2Arm {
    fn read(&mut self) -> Result<Option<JointReading>, HwError> {
        while let Some(r) = self.states.try_recv() {
            self.counts.joint_states += 1;
            let stamp_ns = now_ns();
            let reading = reading_from(&r.message, &self.joint_names).and_then(|(q, dq)| match self.newest {
                Some(p) => match jump(&p.q, &q, stamp_ns.saturating_sub(p.stamp_ns) as f64 * 1e-9, &self.velocity_limits) {
                    Some(why) => Err(why),
                    None => Ok((q, dq)),
                },
                None => Ok((q, dq)),
            });
            match reading {
                Ok((q, dq)) => self.newest = Some(JointReading { q, dq, stamp_ns, device_time_ns: None }),
                Err(why) => {
                    self.counts.unusable += 1;
                    let n = self.counts.unusable;
                    if n <= 5 || n.is_power_of_two() {
                        tracing::warn!(topic = %self.states.topic().name, dropped = n, "a joint state was dropped: {why}");
                    }
                }
            }
        }
        Ok(self.newest)
    }

    fn execute(&mut self, motion: &[JointSample], dt_s: f64) -> Result<(), HwError> {
        let t = trajectory_of(motion, dt_s, self.controller_period_s, &self.joint_names);
        tracing::info!(points = t.points.len(), "sending the motion to {}", self.trajectories.topic().name);
        self.send(&t)
    }

    fn stop(&mut self, hold_q: &Joints, within_s: f64) -> Result<(), HwError> {
        let n = self.joint_names.len();
        let point = JointTrajectoryPoint {
            positions: hold_q[..n].to_vec(),
            velocities: vec![0.0; n],
            accelerations: vec![0.0; n],
            effort: Vec::new(),
            time_from_start: RosDuration::from_ns((within_s * 1e9).round() as i64),
        };
        let t = JointTrajectory { header: Header::default(), joint_names: self.joint_names.clone(), points: vec![point] };
        self.send(&t)
    }

    fn progress_rate(&mut self) -> f64 {
        if let Some(s) = self.scaling.as_mut()
            && let Some(r) = s.latest()
        {
            let percent = r.message.data;
            self.rate = if percent.is_finite() { (percent / 100.0).clamp(0.0, 1.0) } else { self.rate };
        }
        self.rate
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn names() -> Vec<String> {
        ["a", "b", "c"].map(String::from).to_vec()
    }

    #[test]
    fn joints_are_matched_by_name_among_others_and_missing_or_bad_ones_refused() {
        let mut s = JointState {
            name: ["finger", "c", "a", "b"].map(String::from).to_vec(),
            position: vec![9.0, 3.0, 1.0, 2.0],
            velocity: vec![0.0, 0.3, 0.1, 0.2],
            ..Default::default()
        };
        let (q, dq) = reading_from(&s, &names()).unwrap();
        assert_eq!((&q[..4], &dq[..4]), (&[1.0, 2.0, 3.0, 0.0][..], &[0.1, 0.2, 0.3, 0.0][..]));
        s.velocity.clear();
        assert_eq!(reading_from(&s, &names()).unwrap().1, [0.0; DOF], "velocities are optional");
        s.position[2] = f64::NAN;
        assert!(reading_from(&s, &names()).unwrap_err().contains("\"a\""));
        s.position.truncate(2);
        assert!(reading_from(&s, &names()).unwrap_err().contains("positions"));
        let s = JointState { name: ["a", "b"].map(String::from).to_vec(), position: vec![1.0, 2.0], ..Default::default() };
        assert!(reading_from(&s, &names()).unwrap_err().contains("no joint \"c\""));
    }

    #[test]
    fn a_reading_farther_than_the_speed_limits_allow_is_a_jump() {
        let limits = [3.0; DOF];
        let q0 = [0.0; DOF];
        let mut q = q0;
        q[2] = 0.03 + 0.002;
        assert!(jump(&q0, &q, 0.0, &limits).is_some(), "beyond the slack at once");
        q[2] = 0.04;
        assert!(jump(&q0, &q, 0.01, &limits).is_none(), "4.5 rad/s x 10 ms + 0.02 = 0.065 rad is allowed");
        q[2] = 0.5;
        assert!(jump(&q0, &q, 0.01, &limits).unwrap().contains("joint 3 jumps 0.500 rad"));
        assert!(jump(&q0, &q, 1.0, &limits).is_none(), "after a second anything the arm could do");
    }

    #[test]
    fn a_motion_becomes_one_point_a_controller_period_from_the_first_period_to_its_end() {
        let motion: Vec<JointSample> = (0..=1001)
            .map(|k| {
                let mut s = JointSample::at_rest([k as f64 * 1e-3; DOF]);
                s.dq = [1.0; DOF];
                s
            })
            .collect();
        let t = trajectory_of(&motion, 0.001, 0.002, &names());
        assert_eq!(t.joint_names, names());
        assert_eq!(t.header.stamp.as_ns(), 0, "start now");
        assert_eq!(t.points.len(), 501, "every 2 ms from 2 ms, and the last sample at 1001 ms");
        assert_eq!(t.points[0].time_from_start.as_ns(), 2_000_000);
        assert_eq!(t.points[0].positions, vec![0.002; 3]);
        let last = t.points.last().unwrap();
        assert_eq!((last.time_from_start.as_ns(), last.positions[0]), (1_001_000_000, 1001.0 * 1e-3));
        assert_eq!(last.velocities, vec![0.0; 3], "at rest at the end, exactly");
        assert!(t.points.windows(2).all(|w| w[1].time_from_start.as_ns() > w[0].time_from_start.as_ns()), "times increase");
    }
}
