//! `condex bench record`: does the recorder keep up with the cell? A real `condex node
//! recorder` process records a cell's traffic, published over iceoryx2 by this process at the
//! cell's rates: 30 Hz 640x480 raw (u16) and metric (f32) depth frames of the sim camera
//! (objects on the table, sensor noise), five 1 kHz state/command topics, 200 Hz setpoint
//! chunks, heartbeats and a grasp every few seconds. Reports MB/s written, the compression
//! ratio, the recorder's CPU share and the drops, counted twice: by the recorder, and as
//! published minus recorded per topic.

use anyhow::{Context, Result, bail};
use condex_bus::{Bus, Topics};
use condex_camera::ingest::{inpaint, to_metric};
use condex_cell::CellConfig;
use condex_hw_sim::{SimCamera, SimHardware};
use condex_motion::Robot;
use condex_msgs::{
    ArmState, DepthFrame, GraspCommand, GraspOutcome, GripperState, Heartbeat, JointCommand, JointSetpoints, JointState, Pose,
    RawDepthFrame,
};
use condex_sim::SimConfig;
use condex_sim::collect::Collector;
use serde_json::json;
use std::collections::BTreeMap;
use std::path::PathBuf;
use std::time::{Duration, Instant};

#[derive(clap::Args)]
pub struct BenchRecordArgs {
    /// Seconds of cell traffic to record.
    #[arg(long, default_value_t = 20.0)]
    pub seconds: f64,
    /// Distinct camera frames to cycle through (rendered before the clock starts).
    #[arg(long, default_value_t = 12)]
    pub frames: usize,
    /// The recording (deleted afterwards unless --keep).
    #[arg(long, default_value = "logs/bench-record.mcap")]
    pub mcap: PathBuf,
    #[arg(long)]
    pub keep: bool,
    #[arg(long, default_value = "logs/bench-record.json")]
    pub out: PathBuf,
}

/// The recorder process, killed if the benchmark stops early (an error on the way).
struct KillOnDrop(std::process::Child);

impl Drop for KillOnDrop {
    fn drop(&mut self) {
        if let Ok(None) = self.0.try_wait() {
            let _ = self.0.kill();
            let _ = self.0.wait();
        }
    }
}

/// CPU seconds (user + system) of process `pid` so far.
fn cpu_seconds(pid: u32) -> Option<f64> {
    let stat = std::fs::read_to_string(format!("/proc/{pid}/stat")).ok()?;
    let after = &stat[stat.rfind(')')? + 2..];
    let fields: Vec<&str> = after.split_whitespace().collect();
    // After the name: state is field 3; utime and stime are fields 14 and 15 of stat(5).
    let (utime, stime): (f64, f64) = (fields.get(11)?.parse().ok()?, fields.get(12)?.parse().ok()?);
    // SAFETY: sysconf has no preconditions.
    let ticks = unsafe { libc::sysconf(libc::_SC_CLK_TCK) } as f64;
    Some((utime + stime) / ticks)
}

pub fn run(a: &BenchRecordArgs) -> Result<()> {
    if cfg!(debug_assertions) {
        eprintln!("warning: built without --release; these figures are not representative");
    }
    let config = CellConfig::load(None)?;
    let sim = SimConfig::default();
    let robot = Robot::panda();
    let mut hw = SimHardware::new(&sim, robot.clone(), config.world_from_base(), robot.home(), 0.001, 20);
    let mut camera = SimCamera::new(condex_camera::CameraCalibration::sim_default(), sim.camera.noise, 0);
    let k = camera.calibration.intrinsics;
    let n = (k.width * k.height) as usize;
    let mut raws = Vec::new();
    let mut metric = Vec::new();
    let mut raw = condex_msgs::boxed_zeroed::<RawDepthFrame>();
    print!("rendering {} frames ", a.frames);
    for i in 0..a.frames.max(1) {
        let object = condex_cell::nodes::sim_hw::configured_object(&config.sim_hw, &sim, i / 2)?;
        hw.set_object(&object, &Collector::placement(&object));
        let img = camera.render(hw.world().object_mesh_in_world().as_ref());
        SimCamera::write_raw(&img, &mut raw);
        let mut m = vec![0f32; n];
        to_metric(raw.pixels(), raw.depth_unit_m, config.camera_ingest.min_depth_m, config.camera_ingest.max_depth_m, &mut m);
        inpaint(&mut m, k.width as usize, k.height as usize);
        raws.push(raw.pixels().to_vec());
        metric.push(m);
        print!(".");
        use std::io::Write;
        std::io::stdout().flush().ok();
    }
    println!();

    let ns = format!("bench-record-{}", std::process::id());
    let topics = Topics::default();
    let bus = Bus::open("bench-record", &ns)?;
    if let Some(dir) = a.mcap.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir)?;
    }
    // The benchmark's own scratch file: a previous run's goes (recordings are never overwritten).
    std::fs::remove_file(&a.mcap).ok();
    let log_path = a.mcap.with_extension("log");
    let log = std::fs::File::create(&log_path).with_context(|| format!("creating {}", log_path.display()))?;
    let mut child = KillOnDrop(
        std::process::Command::new(std::env::current_exe()?)
            .args(["node", "recorder", "--namespace", &ns, "--record"])
            .arg(&a.mcap)
            .stdout(log.try_clone()?)
            .stderr(log)
            .spawn()
            .context("starting the recorder node")?,
    );
    let pid = child.0.id();
    let start = Instant::now();
    while !std::fs::read_to_string(&log_path).unwrap_or_default().contains("condex node recorder ready") {
        if let Some(s) = child.0.try_wait()? {
            bail!("the recorder exited ({s}): {}", std::fs::read_to_string(&log_path).unwrap_or_default());
        }
        if start.elapsed() > Duration::from_secs(60) {
            bail!("the recorder did not get ready in 60 s; see {}", log_path.display());
        }
        std::thread::sleep(Duration::from_millis(20));
    }

    let mut raw_pub = bus.publisher::<RawDepthFrame>(&topics.raw_depth, "camera_depth_optical_frame")?;
    let mut depth_pub = bus.publisher::<DepthFrame>(&topics.depth, "camera_depth_optical_frame")?;
    let mut arm_pub = bus.publisher::<ArmState>(&topics.arm_state, "panda_link0")?;
    let mut gripper_pub = bus.publisher::<GripperState>(&topics.gripper_state, "panda_hand")?;
    let mut hw_cmd_pub = bus.publisher::<JointCommand>(&topics.hw_joint_command, "panda_link0")?;
    let mut hw_state_pub = bus.publisher::<JointState>(&topics.hw_joint_state, "panda_link0")?;
    let mut hw_gripper_pub = bus.publisher::<GripperState>(&topics.hw_gripper_state, "panda_hand")?;
    let mut setpoints_pub = bus.publisher::<JointSetpoints>(&topics.setpoints, "panda_link0")?;
    let mut heartbeat_pub = bus.publisher::<Heartbeat>(&topics.heartbeat, "")?;
    let mut command_pub = bus.publisher::<GraspCommand>(&topics.grasp_command, "panda_link0")?;
    let mut outcome_pub = bus.publisher::<GraspOutcome>(&topics.grasp_outcome, "panda_link0")?;
    // Subscribers connect on the next send; give the recorder's a moment to be seen.
    std::thread::sleep(Duration::from_millis(200));

    let mut sent: BTreeMap<&str, u64> = BTreeMap::new();
    let q0 = robot.home();
    let tcp = Pose::from_isometry(&robot.fk(&q0));
    let cpu0 = cpu_seconds(pid).unwrap_or(0.0);
    let t0 = Instant::now();
    let total_ms = (a.seconds * 1000.0) as u64;
    let mut frame_i = 0usize;
    let mut grasp_id = 0u64;
    println!("recording {:.0} s of cell traffic ({} frames at 30 Hz, 5 topics at 1 kHz, setpoints at 200 Hz)", a.seconds, a.frames);
    for ms in 0..total_ms {
        let due = t0 + Duration::from_millis(ms);
        if let Some(wait) = due.checked_duration_since(Instant::now()) {
            std::thread::sleep(wait);
        }
        let phase = ms as f64 * 1e-3;
        let mut q = [0f64; 7];
        for (j, v) in q.iter_mut().enumerate() {
            *v = q0[j] + 0.2 * (phase + j as f64).sin();
        }
        arm_pub.send_with(|m| {
            m.q = q;
            m.q_commanded = q;
            m.dq = q.map(|v| v.cos() * 0.2);
            m.tcp_in_base = tcp;
        })?;
        hw_cmd_pub.send_with(|m| m.q = q)?;
        hw_state_pub.send_with(|m| m.q = q)?;
        gripper_pub.send_with(|m| m.width_m = 0.04 + 0.03 * phase.sin().abs())?;
        hw_gripper_pub.send_with(|m| m.width_m = 0.04)?;
        for t in ["arm/state", "hw/joint_command", "hw/joint_state", "gripper/state", "hw/gripper_state"] {
            *sent.entry(t).or_default() += 1;
        }
        if ms % 5 == 0 {
            setpoints_pub.send_with(|m| {
                m.count = condex_msgs::SETPOINT_CHUNK as u32;
                m.dt_ns = 1_000_000;
                for i in 0..condex_msgs::SETPOINT_CHUNK {
                    m.q[i] = q.map(|v| v + i as f64 * 1e-4);
                    m.dq[i] = q.map(|v| v.cos() * 0.1);
                }
            })?;
            *sent.entry("arm/setpoints").or_default() += 1;
        }
        if ms * 30 / 1000 != (ms + 1) * 30 / 1000 {
            let i = frame_i % raws.len();
            frame_i += 1;
            raw_pub.send_with(|m| {
                m.width = k.width;
                m.height = k.height;
                m.depth_unit_m = condex_hw_sim::SIM_DEPTH_UNIT_M;
                m.data[..n].copy_from_slice(&raws[i]);
            })?;
            depth_pub.send_with(|m| {
                m.width = k.width;
                m.height = k.height;
                m.intrinsics = [k.fx, k.fy, k.cx, k.cy];
                m.capture_stamp_ns = condex_msgs::now_ns();
                m.depth_m[..n].copy_from_slice(&metric[i]);
            })?;
            *sent.entry("camera/raw_depth").or_default() += 1;
            *sent.entry("camera/depth").or_default() += 1;
        }
        if ms % 200 == 0 {
            heartbeat_pub.send_with(|m| {
                m.node = condex_msgs::Name::new("bench");
                m.pid = std::process::id();
            })?;
            *sent.entry("heartbeat").or_default() += 1;
        }
        if ms % 3000 == 1500 {
            grasp_id += 1;
            command_pub.send_with(|m| {
                m.grasp_id = grasp_id;
                m.object_id = grasp_id;
                m.attempt = 1;
                m.quality = 0.7;
                m.grasp_in_base = tcp;
                m.width_m = 0.05;
                m.depth_m = 0.5;
                m.crop.fill(0.5);
            })?;
            outcome_pub.send_with(|m| {
                m.grasp_id = grasp_id;
                m.object_id = grasp_id;
                m.attempt = 1;
                m.success = (grasp_id % 2) as u8;
                m.grasp_in_base = tcp;
                m.crop.fill(0.5);
            })?;
            *sent.entry("grasp/command").or_default() += 1;
            *sent.entry("grasp/outcome").or_default() += 1;
        }
    }
    let wall = t0.elapsed().as_secs_f64();
    // Let the recorder drain what the last milliseconds sent.
    std::thread::sleep(Duration::from_millis(300));
    let cpu = cpu_seconds(pid).unwrap_or(0.0) - cpu0;
    // SAFETY: kill(2) on our own child.
    unsafe { libc::kill(pid as i32, libc::SIGTERM) };
    let status = child.0.wait()?;
    if !status.success() {
        bail!("the recorder failed ({status}): {}", std::fs::read_to_string(&log_path).unwrap_or_default());
    }
    let info = condex_record::info(&a.mcap)?;
    let recorded: BTreeMap<&str, u64> = info.topics.iter().map(|t| (t.topic.as_str(), t.messages)).collect();
    let missing: u64 = sent.iter().map(|(t, n)| n.saturating_sub(recorded.get(t).copied().unwrap_or(0))).sum();
    let message_bytes: u64 = info.topics.iter().map(|t| t.bytes).sum();
    let published: u64 = sent.values().sum();
    let mb_s = info.file_bytes as f64 / 1e6 / wall;
    let input_mb_s = message_bytes as f64 / 1e6 / wall;
    let ratio = message_bytes as f64 / info.file_bytes.max(1) as f64;
    let cpu_share = cpu / wall;
    let dropped = info.dropped().unwrap_or(u64::MAX);
    println!("record messages published: {published} ({:.0}/s)", published as f64 / wall);
    println!("record encoded MB/s: {input_mb_s:.1}");
    println!("record written MB/s: {mb_s:.1}");
    println!("record compression ratio: {ratio:.2}");
    println!("record recorder CPU: {:.0} % of one core", cpu_share * 100.0);
    println!("record dropped (recorder's count): {dropped}");
    println!("record missing (published - recorded): {missing}");
    let report = json!({
        "seconds": wall,
        "published": sent,
        "recorded": recorded,
        "file_bytes": info.file_bytes,
        "encoded_mb_s": input_mb_s,
        "written_mb_s": mb_s,
        "compression_ratio": ratio,
        "recorder_cpu_share": cpu_share,
        "dropped": dropped,
        "missing": missing,
        "machine": crate::machine_note(),
    });
    if let Some(parent) = a.out.parent() {
        std::fs::create_dir_all(parent).ok();
    }
    std::fs::write(&a.out, serde_json::to_string_pretty(&report)? + "\n").with_context(|| format!("writing {}", a.out.display()))?;
    println!("wrote {}", a.out.display());
    if !a.keep {
        std::fs::remove_file(&a.mcap).ok();
    }
    if missing > 0 || dropped > 0 {
        bail!("the recorder did not keep up: {dropped} dropped by its count, {missing} published but not recorded");
    }
    Ok(())
}
