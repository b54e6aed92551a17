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
    for line in &report.lines {
        println!("{line}");
    }
    if report.passed() {
        println!("check passed");
        return Ok(());
    }
    for f in &report.failures {
        println!("FAILED: {f}");
    }
    bail!("the Franka check failed ({} problems)", report.failures.len())
}

pub fn check_robotiq(a: &RobotiqCheckArgs) -> Result<()> {
    // The nominal counts: the check measures the real ones.
    let nominal = condex_hw_robotiq::Calibration { open_count: 0, closed_count: 255 };
    let mut options = condex_hw_robotiq::Options::new(a.port.clone(), a.model, nominal);
    options.slave = a.slave;
    let report = condex_hw_robotiq::check::run(&options, a.yes)?;
    for line in &report.lines {
        println!("{line}");
    }
    if report.passed() {
        println!("check passed");
        return Ok(());
    }
    for f in &report.failures {
        println!("FAILED: {f}");
    }
    bail!("the Robotiq check failed ({} problems)", report.failures.len())
}

pub fn reset_franka(a: &FrankaArgs) -> Result<()> {
    let o = a.options();
    let (before, after) = condex_hw_franka::reset(&o.host, o.model, o.realtime)?;
    println!("before: robot mode {:?}, errors: {}", before.robot_mode, condex_hw_franka::error_names(&before.current_errors));
    println!("after: robot mode {:?}, errors: {}", after.robot_mode, condex_hw_franka::error_names(&after.current_errors));
    Ok(())
}
