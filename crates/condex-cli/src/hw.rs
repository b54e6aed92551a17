//! `condex hw`: the first commands a lab runs on a new cell's hardware.
//!
//! - `condex hw check franka --host HOST [--robot fr3|panda] [--yes]`: the Franka self-test
//!   (`condex_hw_franka::check`); without `--yes` it moves nothing.
//! - `condex hw check robotiq --port /dev/ttyUSB0|tcp://HOST:PORT [--model 2f-85|2f-140]
//!   [--yes]`: the Robotiq gripper's self-test (`condex_hw_robotiq::check`), which measures
//!   the calibration counts the cell config needs; without `--yes` it moves nothing.
//! - `condex hw reset franka --host HOST`: the robot's error recovery after a reflex, once its
//!   cause is fixed.

use anyhow::{Result, bail};
use condex_hw_franka::check::{self, CheckOptions};
use condex_hw_franka::{ArmOptions, Realtime};
use condex_motion::RobotModel;

#[derive(clap::Subcommand)]
pub enum CheckCommand {
    /// A Franka FR3 or Panda with the Franka Hand, over FCI.
    Franka(FrankaCheckArgs),
    /// A Robotiq 2F-85 or 2F-140 gripper over Modbus RTU.
    Robotiq(RobotiqCheckArgs),
    /// An Intel RealSense D4xx depth camera, or a librealsense recording of one.
    Realsense(RealsenseCheckArgs),
}

#[derive(clap::Args)]
pub struct RealsenseCheckArgs {
    /// The camera's serial number (default: the only one attached).
    #[arg(long, conflicts_with = "playback")]
    serial: Option<String>,
    /// Play a librealsense recording (.db3) instead.
    #[arg(long)]
    playback: Option<std::path::PathBuf>,
    /// How long to stream, s.
    #[arg(long, default_value_t = 3.0)]
    seconds: f64,
    #[arg(long, default_value_t = 640)]
    width: u32,
    #[arg(long, default_value_t = 480)]
    height: u32,
    #[arg(long, default_value_t = 30)]
    fps: u32,
    /// The Python with pyrealsense2 and iceoryx2 (`scripts/realsense/setup.sh` installs it).
    #[arg(long, default_value = "target/realsense/venv/bin/python")]
    python: std::path::PathBuf,
}

#[derive(clap::Args)]
pub struct RobotiqCheckArgs {
    /// The serial device (`/dev/ttyUSB0`, 115200 8N1) or `tcp://HOST:PORT` (RTU over TCP).
    #[arg(long)]
    port: condex_hw_robotiq::Port,
    /// `2f-85` or `2f-140`.
    #[arg(long, default_value = "2f-85")]
    model: condex_hw_robotiq::Model,
    /// The Modbus slave id.
    #[arg(long, default_value_t = condex_hw_robotiq::registers::DEFAULT_SLAVE)]
    slave: u8,
    /// Move: activate (the fingers open and close fully), open, close on nothing and open
    /// again. Keep the space between the fingers clear.
    #[arg(long)]
    yes: bool,
}

#[derive(clap::Subcommand)]
pub enum ResetCommand {
    /// Run the Franka's error recovery (clears a reflex; the cause must be gone).
    Franka(FrankaArgs),
}

#[derive(clap::Args)]
pub struct FrankaArgs {
    /// The robot's FCI address (`HOST` or `HOST:PORT`).
    #[arg(long)]
    host: String,
    #[arg(long, default_value = "fr3")]
    robot: RobotModel,
    /// `ignore` runs without a real-time kernel (a simulator; expect missed cycles).
    #[arg(long, value_enum, default_value = "enforce")]
    realtime: RealtimeArg,
}

#[derive(clap::Args)]
pub struct FrankaCheckArgs {
    #[command(flatten)]
    franka: FrankaArgs,
    /// Move: each joint by --joint-step-rad and back in one slow motion, then the hand
    /// homed, closed and opened. Keep the space around the arm clear.
    #[arg(long)]
    yes: bool,
    #[arg(long, default_value_t = 0.05)]
    joint_step_rad: f64,
    /// Leave the hand out.
    #[arg(long)]
    no_hand: bool,
}

#[derive(Clone, Copy, clap::ValueEnum)]
pub enum RealtimeArg {
    Enforce,
    Ignore,
}

impl FrankaArgs {
    fn options(&self) -> ArmOptions {
        let realtime = match self.realtime {
            RealtimeArg::Enforce => Realtime::Enforce,
            RealtimeArg::Ignore => Realtime::Ignore,
        };
        ArmOptions { host: self.host.clone(), model: self.robot, realtime }
    }
}

pub fn check_franka(a: &FrankaCheckArgs) -> Result<()> {
    if !(0.0..=0.2).contains(&a.joint_step_rad) {
        bail!("--joint-step-rad {} is outside 0..=0.2 rad", a.joint_step_rad);
    }
    let options = CheckOptions { arm: a.franka.options(), yes: a.yes, joint_step_rad: a.joint_step_rad, hand: !a.no_hand };
    let report = check::run(&options)?;
    print_check("Franka", &report.lines, &report.failures)
}

/// A check's lines, then `check passed`, or each failure and an error.
fn print_check(device: &str, lines: &[String], failures: &[String]) -> Result<()> {
    for line in lines {
        println!("{line}");
    }
    if failures.is_empty() {
        println!("check passed");
        return Ok(());
    }
    for f in failures {
        println!("FAILED: {f}");
    }
    bail!("the {device} check failed ({} problems)", failures.len())
}

pub fn check_robotiq(a: &RobotiqCheckArgs) -> Result<()> {
    // The nominal counts: the check measures the real ones.
    let nominal = condex_hw_robotiq::Calibration { open_count: 0, closed_count: 255 };
    let mut options = condex_hw_robotiq::Options::new(a.port.clone(), a.model, nominal);
    options.slave = a.slave;
    let report = condex_hw_robotiq::check::run(&options, a.yes)?;
    print_check("Robotiq", &report.lines, &report.failures)
}

pub fn check_realsense(a: &RealsenseCheckArgs) -> Result<()> {
    use condex_hw_realsense::{Options, Source, check};
    if !(0.5..=600.0).contains(&a.seconds) {
        bail!("--seconds {} is outside 0.5..=600", a.seconds);
    }
    let source = match &a.playback {
        Some(path) => Source::Playback { path: path.clone(), realtime: true },
        None => {
            let devices = check::list(&a.python)?;
            println!("{} RealSense camera(s) attached", devices.len());
            for d in &devices {
                println!("  {d}");
            }
            Source::Camera { serial: a.serial.clone() }
        }
    };
    let mut options = Options::new(a.python.clone(), source);
    (options.width, options.height, options.fps) = (a.width, a.height, a.fps);
    let r = check::run(&options, a.seconds)?;
    let k = r.ready.intrinsics;
    println!(
        "{} {} firmware {}: {}x{} Z16, depth unit {} m, intrinsics fx {:.3} fy {:.3} cx {:.3} cy {:.3} ({})",
        r.ready.name,
        r.ready.serial,
        r.ready.firmware,
        r.ready.width,
        r.ready.height,
        r.ready.depth_unit_m as f32,
        k[0],
        k[1],
        k[2],
        k[3],
        r.ready.distortion
    );
    println!(
        "{} frames in {:.1} s: {:.1} fps (asked {}), {} dropped, {:.1}% valid pixels, depth at the center {}",
        r.frames,
        r.seconds,
        r.fps,
        r.ready.fps,
        r.dropped,
        100.0 * r.valid_share,
        r.center_depth_m.map_or("none (no valid pixel)".into(), |d| format!("{d:.3} m"))
    );
    if r.frames == 0 {
        bail!("no frame arrived");
    }
    if !r.stamps_increase {
        bail!("the frames' stamps did not always increase");
    }
    println!("check passed");
    Ok(())
}

pub fn reset_franka(a: &FrankaArgs) -> Result<()> {
    let o = a.options();
    let (before, after) = condex_hw_franka::reset(&o.host, o.model, o.realtime)?;
    println!("before: robot mode {:?}, errors: {}", before.robot_mode, condex_hw_franka::error_names(&before.current_errors));
    println!("after: robot mode {:?}, errors: {}", after.robot_mode, condex_hw_franka::error_names(&after.current_errors));
    Ok(())
}
