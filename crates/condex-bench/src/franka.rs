//! `condex bench franka`: a Franka arm (or franka-sim) driven for a minute at the robot's
//! pace, the way arm-control drives it (every command through the limit enforcer, then the
//! backend's rate limiter), while the grasp planner scores frames on the same cores. Each joint
//! swings 0.1 rad about where the arm stands (smooth sines of 3-7 s periods, faded in and out
//! over 2 s). Figures: the robot's command success rate (its `control_command_success_rate`,
//! the target is at least 0.999), the ticks the loop missed, the state-to-command time p50/p99,
//! the largest tracking error and the clamped commands; JSON beside.

use anyhow::{Context, Result};
use condex_cell::CellConfig;
use condex_cell::nodes::grasp_planner::PlannerSetup;
use condex_hw_franka::{ArmOptions, FrankaArm, Realtime};
use condex_hw_sim::{SimCamera, SimHardware};
use condex_motion::{Joints, RobotModel, smoothstep};
use condex_planner::{Planner, Policy};
use condex_sim::SimConfig;
use condex_sim::collect::Collector;
use serde_json::json;
use std::path::PathBuf;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};

#[derive(clap::Args)]
pub struct BenchFrankaArgs {
    /// The robot's FCI address (HOST or HOST:PORT); 127.0.0.1 for franka-sim.
    #[arg(long, default_value = "127.0.0.1")]
    pub host: String,
    #[arg(long, default_value = "fr3")]
    pub robot: RobotModel,
    /// `enforce` on a real robot (a PREEMPT_RT kernel and SCHED_FIFO), `ignore` for franka-sim.
    #[arg(long, value_enum, default_value = "ignore")]
    pub realtime: RealtimeArg,
    /// Seconds of motion.
    #[arg(long, default_value_t = 60.0)]
    pub seconds: f64,
    /// How far each joint swings either way, rad.
    #[arg(long, default_value_t = 0.1)]
    pub amplitude_rad: f64,
    /// Without the planner scoring beside the loop.
    #[arg(long)]
    pub no_load: bool,
    #[arg(long, default_value = "logs/bench-franka.json")]
    pub out: PathBuf,
}

/// `--realtime`.
#[derive(Clone, Copy, Debug, clap::ValueEnum)]
pub enum RealtimeArg {
    Enforce,
    Ignore,
}

/// The command success rate the robot must see.
const TARGET_SUCCESS_RATE: f64 = 0.999;
/// The loop's SCHED_FIFO priority (arm-control's default).
const REALTIME_PRIORITY: i32 = 20;
/// Seconds over which the swing fades in and out.
const FADE_S: f64 = 2.0;

/// The planner scoring the cell's first object's frame until `stop`, counting its plans.
fn planner_load(stop: Arc<AtomicBool>, plans: Arc<AtomicU64>) -> Result<std::thread::JoinHandle<Result<()>>> {
    let config = CellConfig::load(None)?;
    let sim = SimConfig::default();
    let robot = condex_motion::Robot::panda();
    let mut hw = SimHardware::new(&sim, robot.clone(), config.world_from_base(), robot.home(), 0.001, 20);
    let object = condex_cell::nodes::sim_hw::configured_object(&config.sim_hw, &sim, 0)?;
    hw.set_object(&object, &Collector::placement(&object));
    let mut camera = SimCamera::new(condex_camera::CameraCalibration::sim_default(), sim.camera.noise, 0);
    let image = camera.render(hw.world().object_mesh_in_world().as_ref());
    let setup = PlannerSetup::load(&config)?;
    let base_from_camera = setup.mount.base_from_camera(&robot.fk(&robot.home()));
    let g = &config.grasp_planner;
    let mut planner = Planner::new(setup.model, &setup.camera, &sim.gripper, sim.sampler, Policy::Rank, g.num_candidates, g.seed)?;
    Ok(std::thread::Builder::new().name("planner-load".into()).spawn(move || -> Result<()> {
        while !stop.load(Ordering::Relaxed) {
            let _ = planner.plan(&image, &base_from_camera)?;
            plans.fetch_add(1, Ordering::Relaxed);
        }
        Ok(())
    })?)
}

pub fn run(a: &BenchFrankaArgs) -> Result<()> {
    if cfg!(debug_assertions) {
        eprintln!("warning: built without --release; these figures are not representative");
    }
    anyhow::ensure!(
        a.seconds > 2.0 * FADE_S && a.seconds <= 3600.0,
        "--seconds {}: give more than {} and at most 3600",
        a.seconds,
        2.0 * FADE_S
    );
    anyhow::ensure!(a.amplitude_rad > 0.0 && a.amplitude_rad <= 0.3, "--amplitude-rad {}: give (0, 0.3]", a.amplitude_rad);
    let realtime = match a.realtime {
        RealtimeArg::Enforce => Realtime::Enforce,
        RealtimeArg::Ignore => Realtime::Ignore,
    };
    let (stop, plans) = (Arc::new(AtomicBool::new(false)), Arc::new(AtomicU64::new(0)));
    let load = if a.no_load { None } else { Some(planner_load(stop.clone(), plans.clone()).context("starting the planner load")?) };
    let robot = a.robot.robot();
    // The loop runs as arm-control runs it: at SCHED_FIFO where allowed.
    if let Err(e) = condex_hw::rt::try_realtime_priority(REALTIME_PRIORITY) {
        println!("(SCHED_FIFO {REALTIME_PRIORITY} refused: {e}; the loop runs at normal priority)");
    }
    let mut arm = FrankaArm::open(&ArmOptions { host: a.host.clone(), model: a.robot, realtime })?;
    let q0 = arm.state().q;
    let limits = robot.limits();
    // Each joint's swing, less where a limit is near.
    let amplitude: Joints = std::array::from_fn(|j| {
        let room = (limits.position_max[j] - q0[j]).min(q0[j] - limits.position_min[j]) - 0.05;
        a.amplitude_rad.min(room.max(0.0))
    });
    let ticks = (a.seconds * 1000.0) as usize;
    println!(
        "{} at {}: {} s of motion, amplitude {:.3} rad, {}",
        a.robot,
        a.host,
        a.seconds,
        a.amplitude_rad,
        if a.no_load { "no load" } else { "the planner scoring beside it" }
    );
    let started = std::time::Instant::now();
    let target = |i: usize| -> Joints {
        let t = i as f64 * 1e-3;
        let fade = smoothstep(t / FADE_S) * smoothstep((a.seconds - t) / FADE_S);
        std::array::from_fn(|j| q0[j] + fade * amplitude[j] * (std::f64::consts::TAU * t / (3.0 + 0.7 * j as f64)).sin())
    };
    let result = condex_hw_franka::check::stream(&mut arm, &robot, ticks, target);
    let wall_s = started.elapsed().as_secs_f64();
    stop.store(true, Ordering::Relaxed);
    if let Some(l) = load {
        l.join().map_err(|_| anyhow::anyhow!("the planner load panicked"))??;
    }
    let (f, _) = result?;
    let plans_per_s = plans.load(Ordering::Relaxed) as f64 / wall_s;
    let passed = f.success_rate >= TARGET_SUCCESS_RATE;
    println!("command success rate: {:.5} (target >= {TARGET_SUCCESS_RATE}: {})", f.success_rate, if passed { "met" } else { "NOT met" });
    println!("ticks: {} commanded, {} missed (the robot extrapolated them)", f.cycles, f.missed_ms);
    println!("state to command: p50 {:.1} us, p99 {:.1} us", f.latency_p50_us, f.latency_p99_us);
    println!("largest tracking error: {:.5} rad", f.max_tracking_error_rad);
    println!("commands clamped: {}", f.clamped);
    println!("robot clock: {:.1} ticks per second of this host's", f.cycles as f64 / wall_s);
    if !a.no_load {
        println!("planner beside it: {plans_per_s:.1} plans/s");
    }
    let report = json!({
        "host": a.host, "robot": a.robot.name(), "seconds": a.seconds, "amplitude_rad": a.amplitude_rad, "load": !a.no_load,
        "success_rate": f.success_rate, "target_success_rate": TARGET_SUCCESS_RATE, "met": passed,
        "ticks_commanded": f.cycles, "ticks_missed": f.missed_ms,
        "state_to_command_p50_us": f.latency_p50_us, "state_to_command_p99_us": f.latency_p99_us,
        "max_tracking_error_rad": f.max_tracking_error_rad, "clamped": f.clamped,
        "robot_ticks_per_host_s": f.cycles as f64 / wall_s, "planner_plans_per_s": plans_per_s,
        "machine": crate::machine_note(),
    });
    if let Some(dir) = a.out.parent() {
        std::fs::create_dir_all(dir)?;
    }
    std::fs::write(&a.out, serde_json::to_string_pretty(&report)?).with_context(|| format!("writing {}", a.out.display()))?;
    println!("wrote {}", a.out.display());
    Ok(())
}
