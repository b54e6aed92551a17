//! `condex bench flood`: whether a flood of commands into the bridge starves the cell. A real
//! `condex node bridge` process takes `grasp/command` in (at most 10 a second, from the user
//! `planner` only: `into_cell.max_rate_hz` and `from`); a loopback zenoh peer puts valid
//! commands at `--rate` a second, as `planner` (rate-limited by the bridge) and as an
//! authenticated user off the list (refused by zenoh's access control). Meanwhile this process
//! runs a 1 kHz loop (its wake-up lateness) and the cell's planner on a sim frame (its
//! latency), in three phases side by side: no flood, the listed peer's, the unlisted peer's.

use anyhow::{Context, Result, bail};
use condex_bus::{Bus, Topics};
use condex_camera::DepthImage;
use condex_camera::ingest::{inpaint, to_metric};
use condex_cell::CellConfig;
use condex_cell::launcher::quantile;
use condex_cell::nodes::grasp_planner::PlannerSetup;
use condex_hw_sim::{SimCamera, SimHardware};
use condex_motion::Robot;
use condex_msgs::{GraspCommand, Pose, RawDepthFrame, wire};
use condex_planner::{Planner, Policy};
use condex_sim::SimConfig;
use condex_sim::collect::Collector;
use serde_json::json;
use std::path::PathBuf;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::time::{Duration, Instant};
use zenoh::Wait;

#[derive(clap::Args)]
pub struct BenchFloodArgs {
    /// Seconds per phase.
    #[arg(long, default_value_t = 10.0)]
    pub seconds: f64,
    /// Commands the flooding peer puts a second.
    #[arg(long, default_value_t = 5000.0)]
    pub rate: f64,
    #[arg(long, default_value = "logs/bench-flood.json")]
    pub out: PathBuf,
}

/// The bridge's limit on commands coming in, a second.
const COMMANDS_IN_HZ: f64 = 10.0;

pub fn run(a: &BenchFloodArgs) -> Result<()> {
    if cfg!(debug_assertions) {
        eprintln!("warning: built without --release; these figures are not representative");
    }
    if !((1.0..=600.0).contains(&a.seconds) && (1.0..=1e6).contains(&a.rate)) {
        bail!("--seconds {} and --rate {}: give 1-600 s and 1-1e6 commands a second", a.seconds, a.rate);
    }
    let ns = format!("bench-flood-{}", std::process::id());
    let cell_id = format!("flood{}", std::process::id());
    let port = std::net::TcpListener::bind("127.0.0.1:0")?.local_addr()?.port();
    let endpoint = format!("tcp/127.0.0.1:{port}");
    let dir = a.out.parent().filter(|d| !d.as_os_str().is_empty()).map(PathBuf::from).unwrap_or_else(|| PathBuf::from("."));
    std::fs::create_dir_all(&dir)?;
    let users = dir.join("bench-flood-users.txt");
    std::fs::write(&users, "planner:planner-pw\nviewer:viewer-pw\n")?;
    let config = dir.join("bench-flood.toml");
    std::fs::write(
        &config,
        format!(
            "cell_id = \"{cell_id}\"\nmode = \"peer\"\nlisten = [\"{endpoint}\"]\nconnect = []\nmulticast_scouting = false\n\
             [[into_cell]]\ntopic = \"grasp/command\"\nmax_rate_hz = {COMMANDS_IN_HZ:?}\nfrom = [\"planner\"]\n\
             [auth]\nuser = \"cell\"\npassword = \"cell-pw\"\ndictionary_file = {users:?}\n"
        ),
    )?;
    let log_path = dir.join("bench-flood-bridge.log");
    let bridge = crate::bridge::BridgeProcess::start(&ns, &config, &log_path)?;
    let result = (|| -> Result<serde_json::Value> {
        let peer = |user: &str, password: &str| -> Result<zenoh::Session> {
            let mut c = crate::ipc::zenoh_config(Some("tcp/127.0.0.1:0"), Some(&endpoint))?;
            c.insert_json5("transport/auth/usrpwd/user", &format!("{user:?}")).map_err(|e| anyhow::anyhow!("{e}"))?;
            c.insert_json5("transport/auth/usrpwd/password", &format!("{password:?}")).map_err(|e| anyhow::anyhow!("{e}"))?;
            zenoh::open(c).wait().map_err(|e| anyhow::anyhow!("opening the zenoh peer {user}: {e}"))
        };
        let planner_peer = peer("planner", "planner-pw")?;
        let viewer_peer = peer("viewer", "viewer-pw")?;
        let bus = Bus::open("bench-flood", &ns)?;
        let commands = bus.subscriber::<GraspCommand>(&Topics::default().grasp_command)?;
        let key = format!("condex/{cell_id}/grasp/command");
        let payload = wire::encode(&*command());
        // Until the listed peer's commands come through.
        let warm = Instant::now();
        while commands.receive()?.is_none() {
            if warm.elapsed() > Duration::from_secs(30) {
                bail!("no command reached the cell in 30 s; see {}", log_path.display());
            }
            planner_peer.put(&key, payload.clone()).wait().map_err(|e| anyhow::anyhow!("put: {e}"))?;
            std::thread::sleep(Duration::from_millis(100));
        }
        std::thread::sleep(Duration::from_millis(500));
        while commands.receive()?.is_some() {}
        let frame = sim_frame()?;
        let mut phases = serde_json::Map::new();
        let mut table = Vec::new();
        for (name, session) in [("none", None), ("listed peer", Some(&planner_peer)), ("unlisted peer", Some(&viewer_peer))] {
            println!("phase: flood from {name}, {:.0} s", a.seconds);
            let stop = Arc::new(AtomicBool::new(false));
            let sent = Arc::new(AtomicU64::new(0));
            let flood = session.map(|s| {
                let (s, key, payload, stop, sent, rate) = (s.clone(), key.clone(), payload.clone(), stop.clone(), sent.clone(), a.rate);
                std::thread::spawn(move || {
                    let t0 = Instant::now();
                    while !stop.load(Ordering::Relaxed) {
                        let n = sent.load(Ordering::Relaxed);
                        let due = t0 + Duration::from_secs_f64(n as f64 / rate);
                        if let Some(w) = due.checked_duration_since(Instant::now()) {
                            std::thread::sleep(w);
                        }
                        if s.put(&key, payload.clone()).wait().is_ok() {
                            sent.fetch_add(1, Ordering::Relaxed);
                        }
                    }
                })
            });
            let seconds = a.seconds;
            let frame = frame.clone();
            let planning = std::thread::spawn(move || plan_for(seconds, &frame));
            let looping = std::thread::spawn(move || crate::control::loop_lateness(seconds, 0, None));
            // What comes into the cell, counted as it comes (the subscriber keeps only the
            // newest few).
            let mut arrived = 0u64;
            while !(planning.is_finished() && looping.is_finished()) {
                while commands.receive()?.is_some() {
                    arrived += 1;
                }
                std::thread::sleep(Duration::from_millis(5));
            }
            let plans = planning.join().map_err(|_| anyhow::anyhow!("the planner thread panicked"))??;
            let (late, _, overruns) = looping.join().map_err(|_| anyhow::anyhow!("the loop thread panicked"))??;
            stop.store(true, Ordering::Relaxed);
            if let Some(f) = flood {
                f.join().map_err(|_| anyhow::anyhow!("the flood thread panicked"))?;
            }
            std::thread::sleep(Duration::from_millis(300));
            while commands.receive()?.is_some() {
                arrived += 1;
            }
            let late_ms: Vec<f64> = late.iter().map(|&ns| ns as f64 * 1e-6).collect();
            let sent = sent.load(Ordering::Relaxed);
            let row = json!({
                "commands_sent_per_s": sent as f64 / seconds,
                "commands_into_the_cell": arrived,
                "loop_late_p50_ms": quantile(&late_ms, 0.5),
                "loop_late_p99_ms": quantile(&late_ms, 0.99),
                "loop_late_max_ms": late_ms.iter().cloned().fold(0.0, f64::max),
                "loop_overruns": overruns,
                "plan_p50_ms": quantile(&plans, 0.5),
                "plan_p99_ms": quantile(&plans, 0.99),
                "plans": plans.len(),
            });
            table.push((name, row.clone()));
            phases.insert(name.into(), row);
        }
        println!(
            "{:<14} {:>10} {:>8} {:>14} {:>14} {:>14} {:>10} {:>10}",
            "flood from", "sent/s", "in cell", "loop p50 ms", "loop p99 ms", "loop max ms", "plan p50", "plan p99"
        );
        for (name, r) in &table {
            println!(
                "{:<14} {:>10.0} {:>8} {:>14.3} {:>14.3} {:>14.3} {:>10.1} {:>10.1}",
                name,
                r["commands_sent_per_s"].as_f64().unwrap_or(0.0),
                r["commands_into_the_cell"],
                r["loop_late_p50_ms"].as_f64().unwrap_or(0.0),
                r["loop_late_p99_ms"].as_f64().unwrap_or(0.0),
                r["loop_late_max_ms"].as_f64().unwrap_or(0.0),
                r["plan_p50_ms"].as_f64().unwrap_or(0.0),
                r["plan_p99_ms"].as_f64().unwrap_or(0.0)
            );
        }
        Ok(json!({ "phases": phases, "rate_limit_hz": COMMANDS_IN_HZ, "seconds_per_phase": a.seconds, "machine": crate::machine_note() }))
    })();
    drop(bridge);
    let report = result?;
    std::fs::write(&a.out, serde_json::to_string_pretty(&report)? + "\n").with_context(|| format!("writing {}", a.out.display()))?;
    println!("wrote {}", a.out.display());
    Ok(())
}

fn command() -> Box<GraspCommand> {
    let mut c = condex_msgs::boxed_zeroed::<GraspCommand>();
    c.grasp_id = 1;
    c.object_id = 1;
    c.attempt = 1;
    c.width_m = 0.03;
    c.grasp_in_base = Pose::IDENTITY;
    c
}

/// The sim camera's raw frame of the cell's first object.
fn sim_frame() -> Result<Vec<u16>> {
    let config = CellConfig::load(None)?;
    let sim = SimConfig::default();
    let robot = Robot::panda();
    let mut hw = SimHardware::new(&sim, robot.clone(), config.world_from_base(), robot.home(), 0.001, 20);
    let object = condex_cell::nodes::sim_hw::configured_object(&config.sim_hw, &sim, 0)?;
    hw.set_object(&object, &Collector::placement(&object));
    let mut camera = SimCamera::new(condex_camera::CameraCalibration::sim_default(), sim.camera.noise, 0);
    let img = camera.render(hw.world().object_mesh_in_world().as_ref());
    let mut raw = condex_msgs::boxed_zeroed::<RawDepthFrame>();
    SimCamera::write_raw(&img, &mut raw);
    Ok(raw.pixels().to_vec())
}

/// The embedded cell's planner (rank, its candidates) on `frame` for `seconds`: each plan's
/// time from the raw frame, ms.
fn plan_for(seconds: f64, frame: &[u16]) -> Result<Vec<f64>> {
    let config = CellConfig::load(None)?;
    let sim = SimConfig::default();
    let robot = Robot::panda();
    let setup = PlannerSetup::load(&config)?;
    let base_from_camera = setup.mount.base_from_camera(&robot.fk(&robot.home()));
    let g = &config.grasp_planner;
    let mut planner = Planner::new(setup.model, &setup.camera, &sim.gripper, sim.sampler, Policy::Rank, g.num_candidates, g.seed)?;
    let c = &config.camera_ingest;
    let k = setup.camera.intrinsics;
    let end = Instant::now() + Duration::from_secs_f64(seconds);
    let mut times = Vec::new();
    while Instant::now() < end {
        let t = Instant::now();
        let mut image = DepthImage::filled(k.width, k.height, 0.0);
        to_metric(frame, 0.001, c.min_depth_m, c.max_depth_m, &mut image.depth_m);
        inpaint(&mut image.depth_m, k.width as usize, k.height as usize);
        if let Err(why) = planner.plan(&image, &base_from_camera)? {
            bail!("no grasp on the benchmark frame: {why}");
        }
        times.push(t.elapsed().as_secs_f64() * 1e3);
    }
    Ok(times)
}
