//! The Franka arms and the Franka Hand behind the `condex-hw` traits, over the Franka Control
//! Interface (FCI) through `franka-rs`, a pure-Rust FCI client: the Franka Research 3 (FR3,
//! FCI v10) and the Panda (FER, FCI v5).
//!
//! - [`FrankaArm`] is an [`condex_hw::Arm`] whose state stream paces the control loop: each
//!   [`condex_hw::Arm::read`] waits for the robot's next state (one a millisecond) and the
//!   command for it goes back within the cycle. Motion runs as one joint position motion under
//!   the robot's joint impedance controller, started on the first command and ended with
//!   `motion_finished` when the loop stops commanding or the arm is dropped; it starts at the
//!   robot's reference and blends into the loop's commands. After the loop's limit enforcer
//!   (kept to [`arm::COMMAND_SCALE`] of the limits), each command passes libfranka's rate
//!   limiter (`limit_rate_joint_positions`, the jerk limit the enforcer does not know) against
//!   the robot's reference for the tick before, followed through late and unanswered ticks.
//! - A reflex or a communication constraint violation is a [`condex_hw::HwError::Fault`]: the
//!   loop stops commanding, the robot's error flags are logged by name, and nothing moves until
//!   an operator runs the robot's error recovery ([`reset`], `condex hw reset franka`).
//! - [`FrankaHand`] is a [`condex_hw::Gripper`]: homed at start, then move, grasp and stop on
//!   worker threads (the hand's commands block for as long as the fingers move), with the
//!   width and `is_grasped` from the hand's own state stream. It cannot sense in-hand rotation.
//! - [`check`]: the self-test `condex hw check franka` runs, and [`check::stream`], the motion
//!   loop it shares with `condex bench franka`.

pub mod arm;
pub mod check;
pub mod hand;

pub use arm::{ArmOptions, FrankaArm};
pub use hand::FrankaHand;

use condex_hw::HwError;
use condex_motion::RobotModel;
use franka::{FciVersion, FrankaError, RealtimeConfig, Robot, RobotMode, RobotOptions, RobotState, VersionPolicy};

/// Whether the 1 kHz loop insists on a real-time kernel and SCHED_FIFO (libfranka's check).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, serde::Deserialize, serde::Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Realtime {
    /// Refuse to move without a PREEMPT_RT kernel and real-time priority: a real robot.
    #[default]
    Enforce,
    /// Run anyway (a simulator, or a first look at a robot): cycles are missed under load, and
    /// the robot reports them as a falling command success rate.
    Ignore,
}

impl Realtime {
    fn config(self) -> RealtimeConfig {
        match self {
            Realtime::Enforce => RealtimeConfig::Enforce,
            Realtime::Ignore => RealtimeConfig::Ignore,
        }
    }
}

/// The FCI version a model's controller speaks (`None`: the model is no Franka).
pub fn fci_version(model: RobotModel) -> Option<FciVersion> {
    match model {
        RobotModel::Fr3 => Some(FciVersion::V10),
        RobotModel::Panda => Some(FciVersion::V5),
        RobotModel::Ur5e => None,
    }
}

/// The device name errors carry: `franka fr3 at HOST`.
pub fn device_name(model: RobotModel, host: &str) -> String {
    format!("franka {} at {host}", model.name())
}

/// Connects to the robot at `host` (`HOST` or `HOST:PORT`, FCI's port 1337 by default),
/// speaking exactly the FCI version of `model`. Every failure is one line that says what to do.
pub fn connect(host: &str, model: RobotModel, realtime: Realtime) -> Result<Robot, HwError> {
    let device = device_name(model, host);
    let Some(version) = fci_version(model) else {
        return Err(HwError::Device { device, message: format!("robot.model = \"{model}\" is no Franka (panda or fr3)") });
    };
    let options = RobotOptions::new(realtime.config()).with_version(VersionPolicy::Exact(version));
    Robot::with_options(host, options).map_err(|e| connect_error(&device, host, model, e))
}

fn connect_error(device: &str, host: &str, model: RobotModel, e: FrankaError) -> HwError {
    let message = match e {
        FrankaError::IncompatibleVersion { server_version, library_version } => {
            let other = match server_version {
                5 => " (FCI 5 is a Panda/FER: set robot = \"panda\")",
                v if v >= 10 => " (FCI 10 and later is an FR3: set robot = \"fr3\")",
                _ => "",
            };
            format!("the robot speaks FCI version {server_version}, but robot = \"{}\" speaks {library_version}{other}", model.name())
        }
        FrankaError::Realtime(why) => format!(
            "{why}: a real robot needs a PREEMPT_RT kernel and real-time priority (docs/hardware.md); \
             set realtime = \"ignore\" only for a simulator"
        ),
        FrankaError::Network(why) => {
            format!("cannot connect to {host}: {why}; is the robot on, FCI activated in Desk, and {host} its address (ping it)?")
        }
        other => format!("connecting: {other}"),
    };
    HwError::Device { device: device.to_string(), message }
}

/// The robot's active error flags by name (`joint_position_limits_violation, ...`), or `none`.
pub fn error_names(errors: &franka::Errors) -> String {
    let names = errors.names();
    if names.is_empty() { "none".to_string() } else { names.join(", ") }
}

/// Why a robot in `state` cannot be commanded, in words that say what to do; `None` if it can.
pub fn not_ready(state: &RobotState, host: &str) -> Option<String> {
    match state.robot_mode {
        RobotMode::Idle | RobotMode::Move => None,
        RobotMode::Reflex => Some(format!(
            "the robot is in a reflex (errors: {}; last motion: {}): check the cell, then run `condex hw reset franka --host {host}`",
            error_names(&state.current_errors),
            error_names(&state.last_motion_errors)
        )),
        RobotMode::UserStopped => Some("the user stop (the enabling device) is pressed: release it".into()),
        RobotMode::Guiding => Some("the robot is in guiding mode: leave it in Desk (or release the pilot's guiding button)".into()),
        RobotMode::AutomaticErrorRecovery => Some("the robot is recovering from an error: wait a second and try again".into()),
        RobotMode::Other => Some("the robot is not ready for FCI (mode Other): unlock the joints and activate FCI in Desk".into()),
    }
}

/// The robot's error recovery, for an operator: clears a reflex once its cause is fixed.
/// Returns the robot mode and the errors before it.
pub fn reset(host: &str, model: RobotModel, realtime: Realtime) -> Result<(RobotState, RobotState), HwError> {
    let device = device_name(model, host);
    let robot = connect(host, model, realtime)?;
    let link = |e: FrankaError| HwError::Device { device: device.clone(), message: e.to_string() };
    let before = robot.read_once().map_err(link)?;
    robot.automatic_error_recovery().map_err(|e| HwError::Device {
        device: device.clone(),
        message: format!("error recovery failed: {e} (is the user stop pressed, or the cause of the reflex still there?)"),
    })?;
    let after = robot.read_once().map_err(link)?;
    Ok((before, after))
}
