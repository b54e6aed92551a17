//! `condex replay FILE [--speed X] [--check]`: hardware-in-the-loop replay. The recording
//! takes the place of the camera and the arm: camera-ingest, grasp-planner and trajectory run
//! as real processes, with the config the recording was made with, on the recorded frames,
//! arm states and grasp outcomes, so the planner's context evolves exactly as it did.
//!
//! What is replayed, in recorded order and timing (divided by `--speed`):
//! - the arm and gripper states, and each grasp's outcome after its command;
//! - of the camera frames, the ones the recorded grasps were planned on (a command names its
//!   frame's capture stamp). The planner plans on the first frame taken `settle_ms` after
//!   the arm came to rest; which frame that is depends on the milliseconds of scheduling, so
//!   a replay that sent every frame would not be deterministic. Each planning frame goes out
//!   once the replayed arm has rested for `settle_ms` (and 100 ms more), whatever the speed.
//! - At each recorded command the replay waits for the stack's command (the planner needs
//!   its 100-400 ms, whatever the speed) and compares the two: every field bit for bit (the
//!   header's stamp and sequence aside: they are the time of sending), and that it was
//!   planned on the replayed frame. `--check` stops at the first difference, printing it, and
//!   exits non-zero.
//!
//! The planner draws its random candidates from a stream per grasp id, so a replay
//! reproduces them however many frames the original run planned on without a grasp.

use crate::config::CellConfig;
use crate::nodes::NodeName;
use crate::nodes::grasp_planner::resting;
use crate::process::{NodeChild, Readiness, log_tail, spawn, stop_child};
use anyhow::{Context, Result, bail};
use condex_bus::{Bus, Topics};
use condex_msgs::{ArmState, GraspCommand, GraspOutcome, GripperState, RawDepthFrame, now_ns};
use condex_record::{Event, encode};
use std::collections::BTreeSet;
use std::ops::ControlFlow;
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

#[derive(clap::Args)]
pub struct ReplayArgs {
    /// The recording (`condex cell up` writes logs/<run-id>/cell.mcap).
    pub file: PathBuf,
    /// Replay this many times faster than recorded (planning still takes its time).
    #[arg(long, default_value_t = 1.0)]
    pub speed: f64,
    /// Compare every grasp command with the recorded one; exit non-zero at the first
    /// difference.
    #[arg(long)]
    pub check: bool,
    /// Run the stack with this cell config instead of the recorded one.
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Topics file (default: the embedded config/topics.toml).
    #[arg(long)]
    pub topics: Option<PathBuf>,
    /// Bus namespace of the replayed stack (default: replay-<pid>, apart from any live cell).
    #[arg(long)]
    pub namespace: Option<String>,
    /// The nodes' logs go to <logs-dir>/<run-id>/.
    #[arg(long, default_value = "logs")]
    pub logs_dir: PathBuf,
    #[arg(long)]
    pub run_id: Option<String>,
}

/// What the first pass learns from the recording.
struct Plan {
    cell_toml: Option<String>,
    commands: Vec<GraspCommand>,
    frames: usize,
    /// Capture stamps of the recorded raw frames.
    frame_stamps: BTreeSet<u64>,
}

/// The meters per count of a raw depth channel (its `depth_unit_m` metadata): a number in
/// (0, 0.01] (a RealSense counts 0.001 m, or 0.0001 in its short-range presets).
fn depth_unit_m(channel: &condex_record::ChannelInfo) -> std::result::Result<f32, String> {
    let text =
        channel.metadata.get(encode::META_DEPTH_UNIT).ok_or_else(|| format!("the channel has no {} metadata", encode::META_DEPTH_UNIT))?;
    match text.parse::<f32>() {
        Ok(unit) if unit > 0.0 && unit <= 0.01 => Ok(unit),
        _ => Err(format!("{} = {text:?} is not a depth unit in meters per count, in (0, 0.01]", encode::META_DEPTH_UNIT)),
    }
}

fn first_pass(path: &Path, topics: &Topics) -> Result<Plan> {
    let mut plan = Plan { cell_toml: None, commands: Vec::new(), frames: 0, frame_stamps: BTreeSet::new() };
    let mut seen: BTreeSet<String> = BTreeSet::new();
    let mut problem: Option<anyhow::Error> = None;
    let end = condex_record::walk(path, |e| {
        let r = (|| -> Result<()> {
            match e {
                Event::Channel(c) => {
                    c.condex_type(path)?;
                    if c.topic == topics.raw_depth {
                        depth_unit_m(c).map_err(|what| anyhow::anyhow!("{}: channel {:?}: {what}", path.display(), c.topic))?;
                    }
                    seen.insert(c.topic.clone());
                }
                Event::Metadata { name, metadata } if name == crate::nodes::recorder::CELL_METADATA => {
                    plan.cell_toml = metadata.get("cell_toml").cloned()
                }
                Event::Message { channel, data, .. } if channel.topic == topics.grasp_command => {
                    plan.commands.push(
                        encode::decode_json::<GraspCommand>(data)
                            .map_err(|w| anyhow::anyhow!("{}: a grasp command: {w}", path.display()))?,
                    );
                }
                Event::Message { channel, header, .. } if channel.topic == topics.raw_depth => {
                    plan.frames += 1;
                    plan.frame_stamps.insert(header.publish_time);
                }
                Event::DamagedChunk(d) => bail!(
                    "{}: {} at byte offset {}: its messages are lost; `condex record recover {}` saves the rest, then replay that",
                    path.display(),
                    d.what,
                    d.offset,
                    path.display()
                ),
                _ => {}
            }
            Ok(())
        })();
        match r {
            Ok(()) => ControlFlow::Continue(()),
            Err(e) => {
                problem = Some(e);
                ControlFlow::Break(())
            }
        }
    })?;
    if let Some(e) = problem {
        return Err(e);
    }
    if let Err(d) = end {
        bail!(
            "{}: damaged at byte offset {}: {}; `condex record recover {}` saves what is readable, then replay that",
            path.display(),
            d.offset,
            d.what,
            path.display()
        );
    }
    for (field, topic) in [
        ("raw_depth", &topics.raw_depth),
        ("arm_state", &topics.arm_state),
        ("grasp_command", &topics.grasp_command),
        ("grasp_outcome", &topics.grasp_outcome),
    ] {
        if !seen.contains(topic.as_str()) {
            bail!("{}: no {topic:?} channel; replay needs {field} recorded (recorder.topics)", path.display());
        }
    }
    if let Some(c) = plan.commands.iter().find(|c| !plan.frame_stamps.contains(&c.frame_stamp_ns)) {
        bail!(
            "{}: grasp {} (object {}, attempt {}) was planned on a frame the recording does not hold (capture stamp {}); `condex record info` shows what the recorder dropped",
            path.display(),
            c.grasp_id,
            c.object_id,
            c.attempt,
            c.frame_stamp_ns
        );
    }
    Ok(plan)
}

/// The first field in which two commands differ (`None`: the same grasp, bit for bit).
fn difference(recorded: &GraspCommand, live: &GraspCommand) -> Option<String> {
    let bits64 = |v: &[f64]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
    let fields: [(&str, bool, String, String); 8] = [
        ("grasp_id", recorded.grasp_id == live.grasp_id, recorded.grasp_id.to_string(), live.grasp_id.to_string()),
        ("object_id", recorded.object_id == live.object_id, recorded.object_id.to_string(), live.object_id.to_string()),
        ("attempt", recorded.attempt == live.attempt, recorded.attempt.to_string(), live.attempt.to_string()),
        ("quality", recorded.quality.to_bits() == live.quality.to_bits(), format!("{:?}", recorded.quality), format!("{:?}", live.quality)),
        (
            "grasp_in_base.translation_m",
            bits64(&recorded.grasp_in_base.translation_m) == bits64(&live.grasp_in_base.translation_m),
            format!("{:?}", recorded.grasp_in_base.translation_m),
            format!("{:?}", live.grasp_in_base.translation_m),
        ),
        (
            "grasp_in_base.rotation_xyzw",
            bits64(&recorded.grasp_in_base.rotation_xyzw) == bits64(&live.grasp_in_base.rotation_xyzw),
            format!("{:?}", recorded.grasp_in_base.rotation_xyzw),
            format!("{:?}", live.grasp_in_base.rotation_xyzw),
        ),
        ("width_m", recorded.width_m.to_bits() == live.width_m.to_bits(), format!("{:?}", recorded.width_m), format!("{:?}", live.width_m)),
        ("depth_m", recorded.depth_m.to_bits() == live.depth_m.to_bits(), format!("{:?}", recorded.depth_m), format!("{:?}", live.depth_m)),
    ];
    if let Some((name, _, r, l)) = fields.into_iter().find(|f| !f.1) {
        return Some(format!("{name}: recorded {r}, replayed {l}"));
    }
    if let Some(i) = (0..recorded.crop.len()).find(|&i| recorded.crop[i].to_bits() != live.crop[i].to_bits()) {
        return Some(format!(
            "crop[{i}] (row {}, column {}): recorded {:?}, replayed {:?}",
            i / 32,
            i % 32,
            recorded.crop[i],
            live.crop[i]
        ));
    }
    None
}

/// Sleeps until `due`, returning early on SIGINT/SIGTERM (false then).
fn sleep_until(due: Instant, bus: &Bus) -> bool {
    loop {
        if bus.termination_requested() {
            return false;
        }
        let now = Instant::now();
        if now >= due {
            return true;
        }
        std::thread::sleep((due - now).min(Duration::from_millis(20)));
    }
}

pub fn run(a: &ReplayArgs) -> Result<()> {
    if !(a.speed.is_finite() && a.speed > 0.0 && a.speed <= 1000.0) {
        bail!("--speed {}: give a factor in (0, 1000]", a.speed);
    }
    let topics = Topics::load(a.topics.as_deref())?;
    let plan = first_pass(&a.file, &topics)?;
    if a.check && plan.commands.is_empty() {
        bail!(
            "{}: no grasp command on {:?} to compare, so --check would check nothing (a recording of a cell that never planned, or one made with another topics file: pass it with --topics)",
            a.file.display(),
            topics.grasp_command
        );
    }
    let mut config = match (&a.config, &plan.cell_toml) {
        (Some(p), _) => CellConfig::load(Some(p))?,
        (None, Some(text)) => {
            let c: CellConfig =
                toml::from_str(text).with_context(|| format!("{}: the recorded cell config (condex.cell metadata)", a.file.display()))?;
            c.validate().with_context(|| format!("{}: the recorded cell config", a.file.display()))?;
            c
        }
        (None, None) => {
            bail!("{}: no recorded cell config (condex.cell metadata); give the one it ran with: --config FILE", a.file.display())
        }
    };
    config.bus.namespace = a.namespace.clone().unwrap_or_else(|| format!("replay-{}", std::process::id()));
    // The replay publishes the recorded raw frames where the simulated camera does: the
    // ingest reads them from there, whatever camera made the recording.
    config.hardware.camera = crate::config::CameraBackend::Sim;
    config.validate()?;
    let settle = Duration::from_millis(config.grasp_planner.settle_ms) + Duration::from_millis(100);
    let run_id = a.run_id.clone().unwrap_or_else(|| format!("{}-replay", condex_record::time::utc_stamp()));
    let run_dir = a.logs_dir.join(&run_id);
    std::fs::create_dir_all(&run_dir).with_context(|| format!("creating {}", run_dir.display()))?;
    let config_path = run_dir.join("cell.toml");
    std::fs::write(&config_path, toml::to_string(&config)?).with_context(|| format!("writing {}", config_path.display()))?;
    let frame_stamps: BTreeSet<u64> = plan.commands.iter().map(|c| c.frame_stamp_ns).collect();
    println!(
        "condex replay: {} ({} grasp commands, {} frames, {} of them planned on), {} planner, speed {}x, logs in {}",
        a.file.display(),
        plan.commands.len(),
        plan.frames,
        frame_stamps.len(),
        config.grasp_planner.planner.name(),
        a.speed,
        run_dir.display()
    );

    let ns = config.bus.namespace.clone();
    let bus = Bus::open("replay", &ns)?;
    // Never into a running cell: the replayed trajectory node would command its arm.
    let peers = bus.live_peers();
    if !peers.is_empty() {
        bail!(
            "namespace {ns:?} has running nodes ({}): a live cell? replay needs a namespace of its own (leave out --namespace)",
            peers.join(", ")
        );
    }
    let mut raw_pub = bus.publisher::<RawDepthFrame>(&topics.raw_depth, "camera_depth_optical_frame")?;
    let robot = config.robot.model.robot();
    let base_frame = robot.frame_names().0;
    let mut arm_pub = bus.publisher::<ArmState>(&topics.arm_state, base_frame)?;
    let mut gripper_pub = bus.publisher::<GripperState>(&topics.gripper_state, config.robot.model.hand_frame())?;
    let mut outcome_pub = bus.publisher::<GraspOutcome>(&topics.grasp_outcome, base_frame)?;
    let live_commands = bus.subscriber::<GraspCommand>(&topics.grasp_command)?;

    let mut readiness = Readiness::open(&bus, &topics)?;
    let mut children: Vec<NodeChild> = Vec::new();
    let started = (|| -> Result<()> {
        for name in [NodeName::CameraIngest, NodeName::Trajectory, NodeName::GraspPlanner] {
            let log = run_dir.join(format!("{}.log", name.as_str()));
            let child = spawn(name, &config_path, a.topics.as_deref(), &ns, &log, &[])?;
            children.push(NodeChild { name, child, log, restarts: 0 });
            if !readiness.wait(children.last_mut().expect("pushed"), Duration::from_secs(config.launcher.ready_timeout_s), &bus)? {
                bail!("stopped by a signal while starting node {}", name.as_str());
            }
            println!("  {} ready", name.as_str());
        }
        Ok(())
    })();
    let result = started.and_then(|()| {
        replay(
            a,
            &bus,
            &topics,
            &plan,
            &frame_stamps,
            settle,
            &mut raw_pub,
            &mut arm_pub,
            &mut gripper_pub,
            &mut outcome_pub,
            &live_commands,
            &mut children,
        )
    });
    for c in children.iter_mut().rev() {
        stop_child(c, Duration::from_secs(config.launcher.stop_timeout_s));
    }
    let report = result?;
    println!(
        "replayed {} grasp commands: {} identical, {} different; {} frames sent",
        report.compared,
        report.identical,
        report.compared - report.identical,
        report.frames_sent
    );
    if let Some(first) = &report.first_difference {
        println!("first difference: {first}");
    }
    Ok(())
}

struct Report {
    compared: usize,
    identical: usize,
    frames_sent: usize,
    first_difference: Option<String>,
}

#[allow(clippy::too_many_arguments)]
fn replay(
    a: &ReplayArgs,
    bus: &Bus,
    topics: &Topics,
    plan: &Plan,
    frame_stamps: &BTreeSet<u64>,
    settle: Duration,
    raw_pub: &mut condex_bus::Publisher<RawDepthFrame>,
    arm_pub: &mut condex_bus::Publisher<ArmState>,
    gripper_pub: &mut condex_bus::Publisher<GripperState>,
    outcome_pub: &mut condex_bus::Publisher<GraspOutcome>,
    live: &condex_bus::Subscriber<GraspCommand>,
    children: &mut [NodeChild],
) -> Result<Report> {
    let mut report = Report { compared: 0, identical: 0, frames_sent: 0, first_difference: None };
    let mut raw = condex_msgs::boxed_zeroed::<RawDepthFrame>();
    let mut t_first: Option<u64> = None;
    let mut wall0 = Instant::now();
    let mut rest_since: Option<Instant> = None;
    // The window in which the replayed planning frame was stamped.
    let mut frame_window: Option<(u64, u64)> = None;
    let mut failure: Option<anyhow::Error> = None;
    let file = a.file.clone();
    let end = condex_record::walk(&a.file, |e| {
        let Event::Message { channel, header, data } = e else { return ControlFlow::Continue(()) };
        let step = (|| -> Result<bool> {
            let t0 = *t_first.get_or_insert(header.log_time);
            // Recorded timing, scaled; a wait for the planner shifts the rest of the clock.
            let due = wall0 + Duration::from_nanos(((header.log_time.saturating_sub(t0)) as f64 / a.speed) as u64);
            if !sleep_until(due, bus) {
                return Ok(false);
            }
            let topic = channel.topic.as_str();
            let bad = |what: String| anyhow::anyhow!("{}: {topic} message {}: {what}", file.display(), header.sequence);
            if topic == topics.arm_state {
                let mut s: ArmState = encode::decode_json(data).map_err(bad)?;
                // The recorded loop ran on its own clock, not this run's: 0 makes the replayed
                // trajectory node time its motions on this host's.
                s.control_time_ns = 0;
                match (resting(&s), rest_since) {
                    (true, None) => rest_since = Some(Instant::now()),
                    (false, _) => rest_since = None,
                    _ => {}
                }
                arm_pub.send(&s)?;
            } else if topic == topics.gripper_state {
                gripper_pub.send(&encode::decode_json::<GripperState>(data).map_err(bad)?)?;
            } else if topic == topics.raw_depth && frame_stamps.contains(&header.publish_time) {
                let unit = depth_unit_m(channel).map_err(bad)?;
                encode::decode_raw_depth(data, unit, header.sequence, header.publish_time, &mut raw).map_err(bad)?;
                // The planner takes a frame only once the arm has rested for settle_ms.
                let rested = rest_since.unwrap_or_else(Instant::now) + settle;
                let paused = Instant::now();
                if !sleep_until(rested, bus) {
                    return Ok(false);
                }
                wall0 += paused.elapsed();
                let before = now_ns();
                raw_pub.send_with(|m| {
                    m.width = raw.width;
                    m.height = raw.height;
                    m.depth_unit_m = raw.depth_unit_m;
                    m.data.copy_from_slice(&raw.data);
                })?;
                frame_window = Some((before, now_ns()));
                report.frames_sent += 1;
            } else if topic == topics.grasp_command {
                let recorded: GraspCommand = encode::decode_json(data).map_err(bad)?;
                let waited = Instant::now();
                let live_cmd = loop {
                    if let Some(c) = live.receive()? {
                        break *c;
                    }
                    if let Some(c) = children.iter_mut().find_map(|c| c.child.try_wait().ok().flatten().map(|s| (c.name, s, c.log.clone())))
                    {
                        bail!("{} exited ({}) during the replay; the end of its log:\n{}", c.0.as_str(), c.1, log_tail(&c.2, 15));
                    }
                    if waited.elapsed() > Duration::from_secs(60) {
                        bail!(
                            "the stack sent no grasp command within 60 s for recorded grasp {} (object {}, attempt {}); see the grasp-planner log",
                            recorded.grasp_id,
                            recorded.object_id,
                            recorded.attempt
                        );
                    }
                    if bus.termination_requested() {
                        return Ok(false);
                    }
                    std::thread::sleep(Duration::from_millis(2));
                };
                wall0 += waited.elapsed();
                report.compared += 1;
                let on_frame = frame_window.take().is_some_and(|(lo, hi)| (lo..=hi).contains(&live_cmd.frame_stamp_ns));
                let diff = if on_frame {
                    difference(&recorded, &live_cmd)
                } else {
                    Some(format!("planned on another frame than the replayed one (capture stamp {})", live_cmd.frame_stamp_ns))
                };
                match diff {
                    None => {
                        report.identical += 1;
                        println!(
                            "  grasp {} (object {}, attempt {}): identical (quality {:.3})",
                            recorded.grasp_id, recorded.object_id, recorded.attempt, recorded.quality
                        );
                    }
                    Some(d) => {
                        let text =
                            format!("grasp {} (object {}, attempt {}): {d}", recorded.grasp_id, recorded.object_id, recorded.attempt);
                        println!("  {text}");
                        if a.check {
                            bail!("replay check failed at the first difference: {text}");
                        }
                        report.first_difference.get_or_insert(text);
                    }
                }
            } else if topic == topics.grasp_outcome {
                let o: GraspOutcome = encode::decode_json(data).map_err(bad)?;
                outcome_pub.send(&o)?;
            }
            Ok(true)
        })();
        match step {
            Ok(true) => ControlFlow::Continue(()),
            Ok(false) => ControlFlow::Break(()),
            Err(e) => {
                failure = Some(e);
                ControlFlow::Break(())
            }
        }
    })?;
    if let Some(e) = failure {
        return Err(e);
    }
    if let Err(d) = end {
        bail!("{}: damaged at byte offset {}: {}", a.file.display(), d.offset, d.what);
    }
    if bus.termination_requested() {
        bail!("replay stopped by a signal after {} of {} commands", report.compared, plan.commands.len());
    }
    if a.check && report.compared < plan.commands.len() {
        bail!("replay check failed: {} of the {} recorded grasp commands were compared", report.compared, plan.commands.len());
    }
    // A command the stack sent beyond the recorded ones is a difference too.
    std::thread::sleep(Duration::from_millis(300));
    if let Some(extra) = live.receive()? {
        let text = format!(
            "the stack sent grasp {} (object {}, attempt {}) that the recording does not have",
            extra.grasp_id, extra.object_id, extra.attempt
        );
        if a.check {
            bail!("replay check failed: {text}");
        }
        report.first_difference.get_or_insert(text);
    }
    Ok(report)
}

#[cfg(test)]
mod tests {
    use super::*;
    use condex_record::ChannelSpec;

    /// A recording of the channels replay needs, the raw depth one with `depth_unit_m`.
    fn recording(dir: &Path, depth_unit_m: f32) -> std::path::PathBuf {
        let t = Topics::default();
        let path = dir.join(format!("unit-{depth_unit_m}.mcap"));
        let specs = [
            ChannelSpec::raw_depth(&t.raw_depth, depth_unit_m),
            ChannelSpec::json::<ArmState>(&t.arm_state),
            ChannelSpec::json::<GraspCommand>(&t.grasp_command),
            ChannelSpec::json::<GraspOutcome>(&t.grasp_outcome),
        ];
        let file = condex_record::McapFile::create(&path, &specs, &condex_record::WriteSettings::default(), &[]).unwrap();
        file.finish(Vec::new(), &Default::default()).unwrap();
        path
    }

    #[test]
    fn a_recording_whose_depth_unit_is_not_one_is_refused_up_front_naming_the_channel() {
        let dir = tempfile::tempdir().unwrap();
        for unit in [f32::NAN, 0.0, -0.001, 1.0] {
            let e = first_pass(&recording(dir.path(), unit), &Topics::default()).err().unwrap().to_string();
            assert!(e.contains("camera/raw_depth") && e.contains("depth_unit_m") && e.contains("(0, 0.01]"), "{unit}: {e}");
        }
        // A good unit passes this check (the empty recording then has no command to replay).
        let e = first_pass(&recording(dir.path(), 0.001), &Topics::default()).err().map(|e| e.to_string()).unwrap_or_default();
        assert!(!e.contains("depth_unit_m"), "{e}");
    }
}
