//! The `ros2` node: the cell on a lab's ROS 2 system over rmw_zenoh (`condex-ros2`, config
//! `[ros2]`), so RViz2, Foxglove, rosbag2 and the `ros2` tools see it live: the joint states,
//! TF (base to TCP, base to camera), the metric depth image with its camera info, the scored
//! grasp candidates as markers and each grasp's outcome, each at most at its configured rate.
//! It only sends; nothing from ROS 2 reaches the cell's bus through it.

use super::NodeContext;
use crate::ros2::Ros2Config;
use crate::runner::{Flow, Node, Pace, Telemetry, Tick};
use anyhow::{Context, Result};
use condex_bus::{Subscriber, TopicListener};
use condex_camera::hand_eye::{CameraMount, HandEyeFile};
use condex_msgs::{ArmState, DepthFrame, GraspCandidates, GraspOutcome, Pose, now_ns};
use condex_ros2::msgs::{self as ros, Header, Marker, MarkerArray, Time};
use condex_ros2::node::system_time_ns;
use condex_ros2::{RosMessage, RosNode, RosPublisher};
use iceoryx2::prelude::CallbackProgression;
use iceoryx2::waitset::WaitSetRunResult;
use std::collections::VecDeque;
use std::time::Duration;

/// A publisher with its rate limit: on average at most one message per `period_ns`. Streams
/// (joint states, TF, images) send a message only when it is due and drop the rest (the next
/// one comes soon); events (candidates, outcomes) wait in `pending` until they are due.
struct Limited<T> {
    publisher: RosPublisher<T>,
    slots: Slots,
    sent: u64,
    pending: VecDeque<T>,
    /// Events dropped because `pending` was full (the oldest goes).
    overflowed: u64,
}

impl<T: RosMessage> Limited<T> {
    fn open(node: &RosNode, t: &crate::ros2::Ros2Topic) -> Result<Self> {
        let publisher = node.publisher::<T>(&t.topic, t.qos()).with_context(|| format!("the ROS 2 topic {}", t.topic))?;
        Ok(Self { publisher, slots: Slots::new(t.max_rate_hz), sent: 0, pending: VecDeque::new(), overflowed: 0 })
    }

    fn due(&mut self, now_ns: u64) -> bool {
        self.slots.due(now_ns)
    }

    fn send(&mut self, m: &T) -> Result<()> {
        self.publisher.publish(m)?;
        self.sent += 1;
        Ok(())
    }

    /// Queues an event (at most `keep` wait; when full, the oldest is dropped and counted)
    /// and sends what is due.
    fn offer(&mut self, m: T, keep: usize, now_ns: u64) -> Result<()> {
        if self.pending.len() >= keep {
            self.pending.pop_front();
            self.overflowed += 1;
            tracing::warn!(topic = %self.publisher.topic().name, overflowed = self.overflowed, "more events than the topic's rate sends: dropped the oldest waiting");
        }
        self.pending.push_back(m);
        self.flush(now_ns)
    }

    /// Sends the waiting events that are due.
    fn flush(&mut self, now_ns: u64) -> Result<()> {
        while !self.pending.is_empty() && self.due(now_ns) {
            let m = self.pending.pop_front().expect("checked");
            self.send(&m)?;
        }
        Ok(())
    }
}

/// The send slots of a rate limit: one every `period_ns`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Slots {
    period_ns: u64,
    next_ns: u64,
}

impl Slots {
    pub fn new(max_rate_hz: f64) -> Self {
        Self { period_ns: (1e9 / max_rate_hz) as u64, next_ns: 0 }
    }

    /// Whether a message may go now (it must then be sent). The slots keep the average rate:
    /// a 30 Hz stream under a 10 Hz limit goes at 10 Hz, not at every third frame's 7.5 Hz;
    /// after a pause the next message goes at once.
    pub fn due(&mut self, now_ns: u64) -> bool {
        if now_ns < self.next_ns {
            return false;
        }
        let late = now_ns - self.next_ns >= self.period_ns;
        self.next_ns = if late { now_ns.saturating_add(self.period_ns) } else { self.next_ns + self.period_ns };
        true
    }
}

/// The publisher, if its message may go now.
fn due<T: RosMessage>(p: &mut Option<Limited<T>>, now_ns: u64) -> Option<&mut Limited<T>> {
    let p = p.as_mut()?;
    p.due(now_ns).then_some(p)
}

fn open<T: RosMessage>(node: &RosNode, t: &Option<crate::ros2::Ros2Topic>) -> Result<Option<Limited<T>>> {
    t.as_ref().map(|t| Limited::open(node, t)).transpose()
}

/// A bus stamp (CLOCK_MONOTONIC, ns) as ROS time (the system clock).
fn ros_time(stamp_ns: u64) -> Time {
    let offset = system_time_ns() - now_ns() as i64;
    Time::from_ns(stamp_ns as i64 + offset)
}

fn transform(pose: &Pose) -> ros::Transform {
    let [x, y, z] = pose.translation_m;
    let [qx, qy, qz, qw] = pose.rotation_xyzw;
    ros::Transform { translation: ros::Vector3 { x, y, z }, rotation: ros::Quaternion { x: qx, y: qy, z: qz, w: qw } }
}

/// The bus subscriptions and the ROS 2 publishers.
struct Sender {
    config: Ros2Config,
    base_frame: String,
    joint_names: Vec<String>,
    mount: CameraMount,
    _node: RosNode,
    arm: Subscriber<ArmState>,
    depth: Subscriber<DepthFrame>,
    candidates: Subscriber<GraspCandidates>,
    outcomes: Subscriber<GraspOutcome>,
    joint_states: Option<Limited<ros::JointState>>,
    tf: Option<Limited<ros::TfMessage>>,
    image: Option<Limited<ros::Image>>,
    camera_info: Option<Limited<ros::CameraInfo>>,
    markers: Option<Limited<MarkerArray>>,
    outcome: Option<Limited<ros::GraspOutcome>>,
}

pub struct Ros2Node {
    sender: Sender,
    listeners: Vec<TopicListener>,
    waitset: condex_bus::WaitSet,
    next_report_ns: u64,
}

impl Sender {
    fn header(&self, stamp_ns: u64, frame: &str) -> Header {
        Header { stamp: ros_time(stamp_ns), frame_id: frame.into() }
    }

    fn on_arm(&mut self, s: &ArmState, now: u64) -> Result<()> {
        if let Some(p) = due(&mut self.joint_states, now) {
            let m = ros::JointState {
                header: Header { stamp: ros_time(s.header.stamp_ns), frame_id: String::new() },
                name: self.joint_names.clone(),
                // One value per named joint: a six-joint arm's seventh slot is not a joint.
                position: s.q[..self.joint_names.len()].to_vec(),
                velocity: s.dq[..self.joint_names.len()].to_vec(),
                effort: Vec::new(),
            };
            p.send(&m)?;
        }
        if self.tf.as_mut().is_some_and(|p| p.due(now)) {
            let base_from_tcp = s.tcp_in_base.to_isometry();
            let base_from_camera = Pose::from_isometry(&self.mount.base_from_camera(&base_from_tcp));
            let header = self.header(s.header.stamp_ns, &self.base_frame);
            let m = ros::TfMessage {
                transforms: vec![
                    ros::TransformStamped {
                        header: header.clone(),
                        child_frame_id: self.config.tcp_frame.clone(),
                        transform: transform(&s.tcp_in_base),
                    },
                    ros::TransformStamped {
                        header,
                        child_frame_id: self.config.camera_frame.clone(),
                        transform: transform(&base_from_camera),
                    },
                ],
            };
            self.tf.as_mut().expect("checked").send(&m)?;
        }
        Ok(())
    }

    fn on_depth(&mut self, f: &DepthFrame, now: u64) -> Result<()> {
        if !self.image.as_mut().is_some_and(|p| p.due(now)) {
            return Ok(());
        }
        let header = self.header(f.capture_stamp_ns, &self.config.camera_frame);
        let data: Vec<u8> = f.pixels().iter().flat_map(|d| d.to_le_bytes()).collect();
        let image = ros::Image {
            header: header.clone(),
            height: f.height,
            width: f.width,
            encoding: "32FC1".into(),
            is_bigendian: 0,
            step: f.width * 4,
            data,
        };
        self.image.as_mut().expect("checked").send(&image)?;
        // The camera info at most at its own rate, each with the stamp of the image it goes with.
        if let Some(p) = due(&mut self.camera_info, now) {
            let [fx, fy, cx, cy] = f.intrinsics;
            let info = ros::CameraInfo {
                header,
                height: f.height,
                width: f.width,
                // condex's depth is undistorted (a pinhole model): no distortion coefficients.
                distortion_model: "plumb_bob".into(),
                d: vec![0.0; 5],
                k: [fx, 0.0, cx, 0.0, fy, cy, 0.0, 0.0, 1.0],
                r: [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0],
                p: [fx, 0.0, cx, 0.0, 0.0, fy, cy, 0.0, 0.0, 0.0, 1.0, 0.0],
                ..Default::default()
            };
            p.send(&info)?;
        }
        Ok(())
    }

    /// The newest candidates wait for their slot (an older set waiting is replaced: RViz shows
    /// the newest plan).
    fn on_candidates(&mut self, c: &GraspCandidates, now: u64) -> Result<()> {
        let Some(p) = self.markers.as_mut() else { return Ok(()) };
        let header = Header { stamp: ros_time(c.header.stamp_ns), frame_id: self.base_frame.clone() };
        p.pending.clear();
        p.offer(candidate_markers(c, &header, self.config.max_markers), 1, now)
    }

    fn on_outcome(&mut self, o: &GraspOutcome, now: u64) -> Result<()> {
        let Some(p) = self.outcome.as_mut() else { return Ok(()) };
        let keep = self.config.out.grasp_outcome.as_ref().map_or(1, |t| t.depth as usize);
        let t = transform(&o.grasp_in_base);
        let m = ros::GraspOutcome {
            header: Header { stamp: ros_time(o.header.stamp_ns), frame_id: self.base_frame.clone() },
            grasp_id: o.grasp_id,
            object_id: o.object_id,
            attempt: o.attempt,
            success: o.success != 0,
            width_m: o.width_m,
            force_n: o.force_n,
            grasp_in_base: ros::Pose {
                position: ros::Point { x: t.translation.x, y: t.translation.y, z: t.translation.z },
                orientation: t.rotation,
            },
        };
        // Every outcome goes (they are events): those beyond the rate wait for their slot.
        p.offer(m, keep, now)
    }

    /// Everything waiting on the bus; true when something came.
    fn poll(&mut self) -> Result<bool> {
        let now = now_ns();
        let mut busy = false;
        // The arm's newest state only (it comes at 1 kHz; the topics go at most at their rate).
        if let Some(s) = self.arm.latest()? {
            busy = true;
            let s = *s;
            self.on_arm(&s, now)?;
        }
        while let Some(f) = self.depth.receive()? {
            busy = true;
            self.on_depth(&f, now)?;
        }
        while let Some(c) = self.candidates.receive()? {
            busy = true;
            self.on_candidates(&c, now)?;
        }
        while let Some(o) = self.outcomes.receive()? {
            busy = true;
            let o = *o;
            self.on_outcome(&o, now)?;
        }
        for p in [self.markers.as_mut().map(|p| p.flush(now)), self.outcome.as_mut().map(|p| p.flush(now))].into_iter().flatten() {
            p?;
        }
        Ok(busy)
    }

    fn report(&self) {
        tracing::info!(
            joint_states = self.joint_states.as_ref().map_or(0, |p| p.sent),
            tf = self.tf.as_ref().map_or(0, |p| p.sent),
            depth_image = self.image.as_ref().map_or(0, |p| p.sent),
            grasp_markers = self.markers.as_ref().map_or(0, |p| p.sent),
            grasp_outcome = self.outcome.as_ref().map_or(0, |p| p.sent),
            "ROS 2 messages sent"
        );
    }
}

/// The candidates as RViz2 markers: a DELETEALL, then an arrow along each candidate's approach
/// (the TCP's z) ending at its grasp point, red (quality 0) to green (1); the chosen one, the
/// first, blue and thicker.
pub fn candidate_markers(c: &GraspCandidates, header: &Header, max: usize) -> MarkerArray {
    let mut markers = vec![Marker { header: header.clone(), ns: "condex_grasps".into(), action: Marker::DELETEALL, ..Default::default() }];
    let n = (c.count as usize).min(condex_msgs::MAX_CANDIDATES).min(max);
    for i in 0..n {
        let pose = c.grasp_in_base[i].to_isometry();
        let approach = pose.rotation * nalgebra::Vector3::z();
        let end = pose.translation.vector;
        let start = end - approach * 0.08;
        let q = c.quality[i].clamp(0.0, 1.0);
        let (color, shaft) = if i == 0 {
            (ros::ColorRgba { r: 0.1, g: 0.3, b: 1.0, a: 1.0 }, 0.006)
        } else {
            (ros::ColorRgba { r: 1.0 - q, g: q, b: 0.0, a: 0.6 }, 0.003)
        };
        let point = |v: nalgebra::Vector3<f64>| ros::Point { x: v.x, y: v.y, z: v.z };
        markers.push(Marker {
            header: header.clone(),
            ns: "condex_grasps".into(),
            id: i as i32,
            type_: Marker::ARROW,
            action: Marker::ADD,
            scale: ros::Vector3 { x: shaft, y: 2.0 * shaft, z: 0.015 },
            color,
            points: vec![point(start), point(end)],
            text: format!("{q:.3}"),
            ..Default::default()
        });
    }
    MarkerArray { markers }
}

impl Node for Ros2Node {
    const NAME: crate::NodeName = crate::NodeName::Ros2;

    fn open(ctx: &NodeContext) -> Result<Option<Self>> {
        let config = ctx.config.ros2.clone().context("section `[ros2]` is missing: `condex node ros2` needs it (see config/ros2.toml)")?;
        let cal = &ctx.config.calibration;
        let hand_eye = HandEyeFile::load(&cal.hand_eye)
            .with_context(|| format!("the hand-eye calibration (field `calibration.hand_eye` = {})", cal.hand_eye.display()))?;
        let mount = hand_eye.mount_transform(&cal.hand_eye)?;
        let node = RosNode::open(&config.connection(), config.node_info()?).context("section `[ros2]`")?;
        let t = &ctx.topics;
        let o = &config.out;
        let joint_states = open(&node, &o.joint_states)?;
        let tf = open(&node, &o.tf)?;
        let image = open(&node, &o.depth_image)?;
        let camera_info = open(&node, &o.camera_info)?;
        let markers = open(&node, &o.grasp_markers)?;
        let outcome = open(&node, &o.grasp_outcome)?;
        let topics = [&t.arm_state, &t.depth, &t.grasp_candidates, &t.grasp_outcome];
        let listeners = topics.iter().map(|n| ctx.bus.listener(n)).collect::<Result<Vec<_>, _>>()?;
        for (field, topic) in config.topics() {
            tracing::info!(field, topic = %topic.topic, rate_hz = topic.max_rate_hz, qos = %topic.qos().to_keyexpr(), "ROS 2 topic out");
        }
        let sender = Sender {
            base_frame: ctx.base_frame().to_owned(),
            joint_names: ctx.robot.joint_names().to_vec(),
            mount,
            arm: ctx.bus.subscriber(&t.arm_state)?,
            depth: ctx.bus.subscriber(&t.depth)?,
            candidates: ctx.bus.subscriber(&t.grasp_candidates)?,
            outcomes: ctx.bus.subscriber(&t.grasp_outcome)?,
            _node: node,
            joint_states,
            tf,
            image,
            camera_info,
            markers,
            outcome,
            config,
        };
        Ok(Some(Self { sender, listeners, waitset: ctx.bus.waitset()?, next_report_ns: now_ns() + 10_000_000_000 }))
    }

    fn pace(&self) -> Pace {
        Pace::SelfPaced
    }

    /// Sends for up to 100 ms, woken by any of its bus topics.
    fn step(&mut self, ctx: &NodeContext, tick: Tick, _telemetry: &mut Telemetry) -> Result<Flow> {
        let guards = self.listeners.iter().map(|l| self.waitset.attach_notification(l)).collect::<Result<Vec<_>, _>>();
        let _guards = guards.map_err(|e| anyhow::anyhow!("attaching the ros2 node's topics to a WaitSet: {e:?}"))?;
        let until = tick.deadline_ns + 100_000_000;
        while now_ns() < until {
            if !self.sender.poll()? {
                match self.waitset.wait_and_process_once_with_timeout(|_| CallbackProgression::Stop, Duration::from_millis(5)) {
                    Ok(WaitSetRunResult::TerminationRequest) => return Ok(Flow::Stop),
                    // SIGINT/SIGTERM interrupt the wait (taken now), and so does another signal (a
                    // stop and continue), after which the node goes on.
                    Ok(WaitSetRunResult::Interrupt) if ctx.bus.termination_requested() => return Ok(Flow::Stop),
                    Ok(_) => {}
                    Err(e) => anyhow::bail!("waiting for the ros2 node's topics: {e:?}"),
                }
                for l in &self.listeners {
                    let _ = l.try_wait(|_| {});
                }
            }
        }
        if tick.deadline_ns > self.next_report_ns {
            self.sender.report();
            self.next_report_ns = tick.deadline_ns + 10_000_000_000;
        }
        Ok(Flow::Continue)
    }

    fn stop(&mut self, _ctx: &NodeContext, _telemetry: &Telemetry) -> Result<()> {
        self.sender.report();
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_slots_keep_the_average_rate() {
        let ms = 1_000_000u64;
        // 30 Hz into 10 Hz for 10 s: 100 go, not 75.
        let mut s = Slots::new(10.0);
        let sent = (0..300u64).filter(|&i| s.due(i * 33_333_333)).count();
        assert!((99..=101).contains(&sent), "{sent}");
        // 1 kHz into 50 Hz for 2 s: 100.
        let mut s = Slots::new(50.0);
        assert_eq!((0..2000u64).filter(|&i| s.due(i * ms)).count(), 100);
        // After a pause, the next goes at once, and no burst follows.
        let mut s = Slots::new(10.0);
        assert!(s.due(0) && !s.due(50 * ms) && s.due(5_000 * ms) && !s.due(5_050 * ms) && s.due(5_100 * ms));
    }

    #[test]
    fn candidates_become_a_deleteall_and_one_arrow_each_the_chosen_first() {
        let mut c = condex_msgs::boxed_zeroed::<GraspCandidates>();
        c.count = 3;
        for k in 0..3 {
            c.grasp_in_base[k] = Pose::from_isometry(&nalgebra::Isometry3::translation(0.5, 0.0, 0.1));
            c.quality[k] = 1.0 - 0.5 * k as f32;
        }
        let header = Header { stamp: Time::default(), frame_id: "base".into() };
        let m = candidate_markers(&c, &header, 2);
        assert_eq!(m.markers.len(), 3, "DELETEALL and the best two");
        assert_eq!(m.markers[0].action, Marker::DELETEALL);
        let arrow = &m.markers[1];
        assert_eq!(arrow.type_, Marker::ARROW);
        // The arrow ends at the grasp point and comes 8 cm along the approach (the TCP's z).
        assert_eq!((arrow.points[1].x, arrow.points[1].z), (0.5, 0.1));
        assert!((arrow.points[0].z - 0.02).abs() < 1e-12, "{:?}", arrow.points[0]);
        assert_eq!(arrow.color.b, 1.0, "the chosen grasp is blue");
        assert_eq!((m.markers[2].color.r, m.markers[2].color.g), (0.5, 0.5));
    }
}
