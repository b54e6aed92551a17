//! The `recorder` node: the cell's topics (`recorder.topics` in config/cell.toml) into one
//! MCAP file, with views Foxglove displays directly: the depth frames as images, the grasps
//! as a 3D scene, the transforms. `condex_record::encode` says how each is stored.
//!
//! It never loses data silently: sequence gaps (it fell behind the bus) and queue overflows
//! (the disk fell behind it) are counted, logged and written into the file; a failed write
//! (a full disk) stops the node with an error naming the file. SIGINT/SIGTERM finalize the
//! file; after a kill -9 the file is readable up to its last flushed chunk (at most
//! `recorder.flush_interval_ms` old) with `condex record recover`.

use super::NodeContext;
use crate::runner::{Flow, Node, Pace, Telemetry, Tick};
use anyhow::{Context, Result, bail};
use condex_bus::{Sample, Subscriber};
use condex_camera::hand_eye::{CameraMount, HandEyeFile};
use condex_msgs::{
    ArmState, DepthFrame, EStop, FaultInjected, GraspCandidates, GraspCommand, GraspOutcome, GripperCommand, GripperState, Heartbeat,
    JointCommand, JointSetpoints, JointState, Message, NewObject, Pose, RawDepthFrame, now_ns,
};
use condex_record::{ChannelKey, ChannelSpec, Encoded, GapCounter, Recorder, View, WriteSettings, encode, realtime_ns};
use std::collections::BTreeMap;
use std::path::PathBuf;
use std::time::Duration;

/// Topic fields of config/topics.toml the recorder can take.
pub const RECORDABLE: [&str; 17] = [
    "raw_depth",
    "depth",
    "grasp_command",
    "grasp_candidates",
    "grasp_outcome",
    "setpoints",
    "arm_state",
    "gripper_command",
    "gripper_state",
    "hw_joint_command",
    "hw_joint_state",
    "hw_gripper_command",
    "hw_gripper_state",
    "heartbeat",
    "estop",
    "new_object",
    "faults",
];

/// The raw depth channel's unit: 1 mm, a RealSense D4xx's (and the simulated camera's); a
/// frame in another unit is refused, counted and logged.
const RECORDED_DEPTH_UNIT_M: f32 = 0.001;

/// The Foxglove views beside the cell topics.
const TF_TOPIC: &str = "tf";
const SCENE_TOPIC: &str = "grasp/scene";
/// The metadata record with the cell's effective config (`cell_toml`).
pub const CELL_METADATA: &str = "condex.cell";

/// Maps a message's monotonic stamp to the realtime clock (Foxglove's timeline).
#[derive(Clone, Copy)]
struct Clock {
    realtime_minus_monotonic: i128,
}

impl Clock {
    fn now() -> Self {
        Self { realtime_minus_monotonic: realtime_ns() as i128 - now_ns() as i128 }
    }

    fn realtime(&self, monotonic_ns: u64) -> u64 {
        (monotonic_ns as i128 + self.realtime_minus_monotonic).max(0) as u64
    }
}

/// What each tap needs besides its subscriber.
struct Out<'a> {
    rec: &'a mut Recorder,
    clock: Clock,
    views: &'a mut Views,
}

impl Out<'_> {
    fn submit(&mut self, channel: ChannelKey, header: &condex_msgs::Header, data: Vec<u8>) -> Result<()> {
        // Receive time on the realtime scale, but from the monotonic clock: an NTP step during
        // a run cannot make the recording (or a replay's pacing) jump.
        let m = Encoded {
            channel,
            log_time_ns: self.clock.realtime(now_ns()),
            publish_time_ns: header.stamp_ns,
            sequence: header.seq as u32,
            data,
        };
        self.rec.submit(m)?;
        Ok(())
    }
}

/// The derived Foxglove channels and their state.
struct Views {
    tf: ChannelKey,
    scene: ChannelKey,
    calibration: Option<ChannelKey>,
    /// Static transforms: (parent, child, pose), sent at start and once a second.
    statics: Vec<(String, String, Pose)>,
    mount: CameraMount,
    camera_frame: String,
    next_static_ns: u64,
    next_tcp_ns: u64,
    tcp_period_ns: u64,
    /// Raw frames in a unit other than the channel's (counted as dropped).
    unrecordable: u64,
}

/// One recorded topic.
trait Tap {
    /// Records everything waiting; returns how many.
    fn drain(&mut self, out: &mut Out<'_>) -> Result<usize>;
}

struct Typed<T: Message> {
    sub: Subscriber<T>,
    key: ChannelKey,
    gaps: GapCounter,
    encode: fn(&Sample<T>, &mut Out<'_>, ChannelKey) -> Result<()>,
}

impl<T: Message> Tap for Typed<T> {
    fn drain(&mut self, out: &mut Out<'_>) -> Result<usize> {
        let mut n = 0;
        while let Some(s) = self.sub.receive()? {
            let missing = self.gaps.observe(s.header().publisher_id().value(), s.payload().header().seq);
            out.rec.count_bus_drops(self.key, missing);
            (self.encode)(&s, out, self.key)?;
            n += 1;
        }
        Ok(n)
    }
}

fn json<T: Message + serde::Serialize>(s: &Sample<T>, out: &mut Out<'_>, key: ChannelKey) -> Result<()> {
    out.submit(key, s.payload().header(), encode::json(s.payload()))
}

fn raw_depth(s: &Sample<RawDepthFrame>, out: &mut Out<'_>, key: ChannelKey) -> Result<()> {
    let f = s.payload();
    if f.depth_unit_m != RECORDED_DEPTH_UNIT_M {
        out.views.unrecordable += 1;
        if out.views.unrecordable.is_power_of_two() {
            tracing::error!(
                count = out.views.unrecordable,
                "a raw frame in {} m units (the recording's raw depth channel is in {} m): not recorded",
                f.depth_unit_m,
                RECORDED_DEPTH_UNIT_M
            );
        }
        out.rec.count_refused(key);
        return Ok(());
    }
    out.submit(key, &f.header, encode::raw_depth(f, out.clock.realtime(f.header.stamp_ns)))
}

fn depth(s: &Sample<DepthFrame>, out: &mut Out<'_>, key: ChannelKey) -> Result<()> {
    let f = s.payload();
    let stamp = out.clock.realtime(f.capture_stamp_ns);
    out.submit(key, &f.header, encode::depth(f, stamp))?;
    if let Some(cal) = out.views.calibration {
        out.submit(cal, &f.header, encode::calibration(f, stamp))?;
    }
    Ok(())
}

fn grasp_command(s: &Sample<GraspCommand>, out: &mut Out<'_>, key: ChannelKey) -> Result<()> {
    let c = s.payload();
    out.submit(key, &c.header, encode::json(c))?;
    let scene = out.views.scene;
    out.submit(scene, &c.header, encode::grasp_command_scene(c, out.clock.realtime(c.header.stamp_ns)))
}

fn grasp_candidates(s: &Sample<GraspCandidates>, out: &mut Out<'_>, key: ChannelKey) -> Result<()> {
    let c = s.payload();
    out.submit(key, &c.header, encode::json(c))?;
    let scene = out.views.scene;
    out.submit(scene, &c.header, encode::candidates_scene(c, out.clock.realtime(c.header.stamp_ns)))
}

fn grasp_outcome(s: &Sample<GraspOutcome>, out: &mut Out<'_>, key: ChannelKey) -> Result<()> {
    let o = s.payload();
    out.submit(key, &o.header, encode::json(o))?;
    let scene = out.views.scene;
    out.submit(scene, &o.header, encode::grasp_outcome_scene(o, o.header.frame_id.as_str(), out.clock.realtime(o.header.stamp_ns)))
}

fn arm_state(s: &Sample<ArmState>, out: &mut Out<'_>, key: ChannelKey) -> Result<()> {
    let a = s.payload();
    out.submit(key, &a.header, encode::json(a))?;
    let v = &mut *out.views;
    if a.header.stamp_ns >= v.next_tcp_ns {
        v.next_tcp_ns = a.header.stamp_ns + v.tcp_period_ns;
        let stamp = out.clock.realtime(a.header.stamp_ns);
        let base = a.header.frame_id.as_str().to_string();
        let tf = v.tf;
        let mut frames = vec![encode::transform(&base, "tcp", &a.tcp_in_base, stamp)];
        if let CameraMount::EyeInHand { .. } = v.mount {
            let base_from_camera = v.mount.base_from_camera(&a.tcp_in_base.to_isometry());
            frames.push(encode::transform(&base, &v.camera_frame, &Pose::from_isometry(&base_from_camera), stamp));
        }
        for data in frames {
            out.submit(tf, &a.header, data)?;
        }
    }
    Ok(())
}

fn tap<T: Message + serde::Serialize>(ctx: &NodeContext, topic: &str, key: ChannelKey) -> Result<Box<dyn Tap>> {
    tap_with::<T>(ctx, topic, key, json::<T>)
}

fn tap_with<T: Message>(
    ctx: &NodeContext,
    topic: &str,
    key: ChannelKey,
    encode: fn(&Sample<T>, &mut Out<'_>, ChannelKey) -> Result<()>,
) -> Result<Box<dyn Tap>> {
    Ok(Box::new(Typed { sub: ctx.bus.subscriber::<T>(topic)?, key, gaps: GapCounter::default(), encode }))
}

/// The channel of a topic field and the tap that fills it.
fn channel_for(ctx: &NodeContext, field: &str, key: ChannelKey) -> Result<(ChannelSpec, Box<dyn Tap>)> {
    let t = &ctx.topics;
    // The channel declares the raw unit up front (the file's channels are written first);
    // a frame in another unit is refused, counted and logged (the sim camera's unit, and the
    // D435's, is 1 mm).
    let unit = RECORDED_DEPTH_UNIT_M;
    Ok(match field {
        "raw_depth" => (ChannelSpec::raw_depth(&t.raw_depth, unit), tap_with::<RawDepthFrame>(ctx, &t.raw_depth, key, raw_depth)?),
        "depth" => (ChannelSpec::depth(&t.depth), tap_with::<DepthFrame>(ctx, &t.depth, key, depth)?),
        "grasp_command" => {
            (ChannelSpec::json::<GraspCommand>(&t.grasp_command), tap_with::<GraspCommand>(ctx, &t.grasp_command, key, grasp_command)?)
        }
        "grasp_candidates" => (
            ChannelSpec::json::<GraspCandidates>(&t.grasp_candidates),
            tap_with::<GraspCandidates>(ctx, &t.grasp_candidates, key, grasp_candidates)?,
        ),
        "grasp_outcome" => {
            (ChannelSpec::json::<GraspOutcome>(&t.grasp_outcome), tap_with::<GraspOutcome>(ctx, &t.grasp_outcome, key, grasp_outcome)?)
        }
        "setpoints" => (ChannelSpec::json::<JointSetpoints>(&t.setpoints), tap::<JointSetpoints>(ctx, &t.setpoints, key)?),
        "arm_state" => (ChannelSpec::json::<ArmState>(&t.arm_state), tap_with::<ArmState>(ctx, &t.arm_state, key, arm_state)?),
        "gripper_command" => {
            (ChannelSpec::json::<GripperCommand>(&t.gripper_command), tap::<GripperCommand>(ctx, &t.gripper_command, key)?)
        }
        "gripper_state" => (ChannelSpec::json::<GripperState>(&t.gripper_state), tap::<GripperState>(ctx, &t.gripper_state, key)?),
        "hw_joint_command" => (ChannelSpec::json::<JointCommand>(&t.hw_joint_command), tap::<JointCommand>(ctx, &t.hw_joint_command, key)?),
        "hw_joint_state" => (ChannelSpec::json::<JointState>(&t.hw_joint_state), tap::<JointState>(ctx, &t.hw_joint_state, key)?),
        "hw_gripper_command" => {
            (ChannelSpec::json::<GripperCommand>(&t.hw_gripper_command), tap::<GripperCommand>(ctx, &t.hw_gripper_command, key)?)
        }
        "hw_gripper_state" => (ChannelSpec::json::<GripperState>(&t.hw_gripper_state), tap::<GripperState>(ctx, &t.hw_gripper_state, key)?),
        "heartbeat" => (ChannelSpec::json::<Heartbeat>(&t.heartbeat), tap::<Heartbeat>(ctx, &t.heartbeat, key)?),
        "estop" => (ChannelSpec::json::<EStop>(&t.estop), tap::<EStop>(ctx, &t.estop, key)?),
        "new_object" => (ChannelSpec::json::<NewObject>(&t.new_object), tap::<NewObject>(ctx, &t.new_object, key)?),
        "faults" => (ChannelSpec::json::<FaultInjected>(&t.faults), tap::<FaultInjected>(ctx, &t.faults, key)?),
        other => bail!("field `recorder.topics`: {other:?} is not a topic ({})", RECORDABLE.join(", ")),
    })
}

pub struct RecorderNode {
    path: PathBuf,
    rec: Option<Recorder>,
    clock: Clock,
    views: Views,
    taps: Vec<Box<dyn Tap>>,
    idle_sleep: Duration,
    namespace: String,
}

impl Node for RecorderNode {
    const NAME: crate::NodeName = crate::NodeName::Recorder;

    fn open(ctx: &NodeContext) -> Result<Option<Self>> {
        let cfg = ctx.config.recorder.clone();
        let path = ctx.record.clone().unwrap_or_else(|| ctx.config.launcher.logs_dir.join(format!("{}.mcap", ctx.config.bus.namespace)));
        let hand_eye = &ctx.config.calibration.hand_eye;
        let mount = HandEyeFile::load(hand_eye)
            .and_then(|f| f.mount_transform(hand_eye))
            .with_context(|| format!("the hand-eye calibration (field `calibration.hand_eye` = {})", hand_eye.display()))?;
        let camera_frame = "camera_depth_optical_frame".to_string();
        let base_frame = ctx.base_frame().to_string();

        let mut specs = Vec::new();
        let mut taps: Vec<Box<dyn Tap>> = Vec::new();
        for field in &cfg.topics {
            let (spec, tap) = channel_for(ctx, field, ChannelKey(specs.len()))?;
            specs.push(spec);
            taps.push(tap);
        }
        let tf = ChannelKey(specs.len());
        specs.push(ChannelSpec::view(TF_TOPIC, View::Transforms));
        let scene = ChannelKey(specs.len());
        specs.push(ChannelSpec::view(SCENE_TOPIC, View::Scene));
        let calibration = cfg.topics.iter().any(|t| t == "depth").then(|| {
            specs.push(ChannelSpec::view(&format!("{}/calibration", ctx.topics.depth), View::Calibration));
            ChannelKey(specs.len() - 1)
        });
        let mut statics = vec![("world".to_string(), base_frame.clone(), Pose::from_isometry(&ctx.config.world_from_base()))];
        if let CameraMount::EyeToHand { base_from_camera } = mount {
            statics.push((base_frame.clone(), camera_frame.clone(), Pose::from_isometry(&base_from_camera)));
        }
        let views = Views {
            tf,
            scene,
            calibration,
            statics,
            mount,
            camera_frame,
            next_static_ns: 0,
            next_tcp_ns: 0,
            tcp_period_ns: (1e9 / cfg.tcp_transform_rate_hz) as u64,
            unrecordable: 0,
        };

        let settings = WriteSettings {
            chunk_size: cfg.chunk_size_kib * 1024,
            zstd_level: cfg.zstd_level,
            flush_interval: Duration::from_millis(cfg.flush_interval_ms),
            queue_messages: cfg.queue_messages,
        };
        // The effective config: replay runs the planner as it ran here.
        let cell = BTreeMap::from([
            ("cell_toml".to_string(), toml::to_string(&ctx.config).context("writing the cell config as TOML")?),
            ("namespace".to_string(), ctx.config.bus.namespace.clone()),
            ("condex_version".to_string(), env!("CARGO_PKG_VERSION").to_string()),
        ]);
        let rec = Recorder::start(&path, &specs, &settings, &[(CELL_METADATA.to_string(), cell)])
            .with_context(|| format!("starting the recording {}", path.display()))?;
        tracing::info!(file = %path.display(), topics = cfg.topics.len(), "recording");
        Ok(Some(Self {
            path,
            rec: Some(rec),
            clock: Clock::now(),
            views,
            taps,
            idle_sleep: Duration::from_micros(cfg.poll_us),
            namespace: ctx.config.bus.namespace.clone(),
        }))
    }

    fn pace(&self) -> Pace {
        Pace::SelfPaced
    }

    /// Records what every topic has; sleeps `poll_us` when none had anything.
    fn step(&mut self, _ctx: &NodeContext, tick: Tick, _telemetry: &mut Telemetry) -> Result<Flow> {
        let now = tick.deadline_ns;
        let clock = self.clock;
        let rec = self.rec.as_mut().expect("the recording is open until stop");
        let mut out = Out { rec, clock, views: &mut self.views };
        let recorded = (|| -> Result<usize> {
            if now >= out.views.next_static_ns {
                out.views.next_static_ns = now + 1_000_000_000;
                let header = condex_msgs::Header::new(0, "world");
                for (parent, child, pose) in out.views.statics.clone() {
                    let data = encode::transform(&parent, &child, &pose, clock.realtime(now));
                    let tf = out.views.tf;
                    out.submit(tf, &header, data)?;
                }
            }
            let mut n = 0;
            for t in &mut self.taps {
                n += t.drain(&mut out)?;
            }
            Ok(n)
        })()
        .with_context(|| format!("recording {}", self.path.display()))?;
        if recorded == 0 {
            std::thread::sleep(self.idle_sleep);
        }
        Ok(Flow::Continue)
    }

    /// Finalizes the file whatever ended the recording: a file with a summary is worth more
    /// than the error alone.
    fn stop(&mut self, _ctx: &NodeContext, _telemetry: &Telemetry) -> Result<()> {
        let Some(rec) = self.rec.take() else { return Ok(()) };
        let extra = BTreeMap::from([
            ("namespace".to_string(), self.namespace.clone()),
            ("condex_layout".to_string(), condex_msgs::wire::LAYOUT_VERSION.to_string()),
        ]);
        let stats = rec.finish(&extra).with_context(|| format!("finishing the recording {}", self.path.display()))?;
        let dropped = stats.dropped();
        let line = format!(
            "recorded {} messages ({:.1} MB, {:.1} MB on disk) to {}; dropped {dropped}",
            stats.written(),
            stats.message_bytes() as f64 / 1e6,
            stats.file_bytes as f64 / 1e6,
            self.path.display()
        );
        if dropped > 0 {
            let per_topic: Vec<String> = stats
                .channels
                .iter()
                .filter(|(_, c)| c.dropped() > 0)
                .map(|(t, c)| {
                    format!("{t}: {} behind the disk, {} missed on the bus, {} not recordable", c.dropped_backlog, c.dropped_bus, c.refused)
                })
                .collect();
            tracing::error!("{line} ({})", per_topic.join("; "));
        } else {
            tracing::info!("{line}");
        }
        Ok(())
    }
}
