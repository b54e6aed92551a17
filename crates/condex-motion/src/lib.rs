//! The arm: the 7-DoF Franka Emika Panda's (or Franka Research 3's) model, kinematics, trajectories and limits.
//!
//! This crate owns everything between "a TCP pose in the robot base frame" and "a joint
//! position command the hardware will accept":
//!
//! - [`Robot`]: the Panda's URDF model (`config/robots/panda.urdf`, embedded as the default,
//!   [`Robot::panda`]), the Franka Research 3's (`config/robots/fr3.urdf`, [`Robot::fr3`]: same
//!   kinematics, the FR3's constant-box limits), both also named by [`RobotModel`]; any serial
//!   7-revolute-joint URDF through [`Robot::load`]; its
//!   [`JointLimits`] (position, velocity, and the acceleration and jerk limits URDF has no
//!   field for, carried in a documented `condex:limits` element), forward kinematics
//!   ([`Robot::fk`] = `base_from_tcp`, [`Robot::fk_flange`]), the geometric Jacobian
//!   ([`Robot::jacobian`]) and inverse kinematics ([`Robot::ik`]: damped least squares with
//!   singular-value-adaptive damping, joint-limit locking, a null-space pull toward home and
//!   deterministic restarts).
//! - [`trajectory`]: time-optimal jerk-limited joint motions through the official `ruckig`
//!   crate ([`trajectory::joint_motion`], also from a moving start state for replanning),
//!   straight-line Cartesian TCP motions ([`trajectory::cartesian_line`]) that are verified
//!   against the joint limits and slowed down until they pass, and [`trajectory::check_limits`].
//! - [`grasp`]: a whole pick as ordered [`grasp::Phase`]s (to pregrasp, approach, close, lift,
//!   place, open, home) sampled at the control rate ([`grasp::plan_grasp`]).
//! - [`limits`]: [`limits::LimitEnforcer`], the last step before the hardware in the 1 kHz loop:
//!   allocation-free, never lets a non-finite command through, keeps every output inside the
//!   position, velocity and acceleration limits, brakes early enough to stop before a position
//!   limit, and brings the arm to a controlled stop for the watchdog.
//!
//! Conventions: f64 everywhere; radians, meters, seconds; transforms are named
//! `a_from_b` (they map coordinates in frame `b` into frame `a`, and compose right to left);
//! "base" is the robot's base link (`panda_link0`), "flange" `panda_link8` and "TCP" the Franka
//! Hand's tool center point between the fingertips (`panda_hand_tcp`). Every trajectory is a
//! `Vec` of [`JointSample`]s at a fixed `dt_s` ([`CONTROL_DT_S`] = 1 ms by default), the first
//! sample being the start state. Bad input (non-finite numbers, malformed URDF, invalid config)
//! is an error, never a panic.

pub mod grasp;
pub mod kinematics;
pub mod limits;
pub mod trajectory;
pub mod urdf;

pub use grasp::{GraspMotionConfig, GraspPlan, Phase, PlaceTarget, Segment, plan_grasp};
pub use kinematics::{IkError, IkOptions, IkSolution, JointLimits, Robot};
pub use limits::{Enforced, LimitEnforcer};
pub use trajectory::{CartesianLimits, JointSample, LimitScale, LimitViolation, cartesian_line, check_limits, joint_motion};
pub use urdf::RobotModel;

/// Degrees of freedom of the arm (the Panda has seven revolute joints).
pub const DOF: usize = 7;

/// One value per joint, joint 1 (at the base) first: positions in rad, velocities in rad/s, ...
pub type Joints = [f64; DOF];

/// The Panda's control period: 1 kHz (libfranka's real-time loop).
pub const CONTROL_DT_S: f64 = 0.001;

/// Everything in this crate that can fail, apart from inverse kinematics on its own
/// ([`IkError`], wrapped here as [`MotionError::Ik`] where a planner needed a pose).
#[derive(Debug, thiserror::Error)]
pub enum MotionError {
    /// The robot description file could not be read.
    #[error("cannot read robot description {path}: {source} (check the path; the default Panda model is config/robots/panda.urdf)")]
    ReadUrdf {
        /// The file that was asked for.
        path: std::path::PathBuf,
        /// What the OS said.
        source: std::io::Error,
    },

    /// The robot description is not valid XML, or not a model this crate can use.
    #[error("{file}:{line}: {element}: {message}")]
    Urdf {
        /// The file (or the name of the embedded text).
        file: String,
        /// 1-based line of the offending element.
        line: u32,
        /// The element (and attribute) at fault, e.g. `<joint name="panda_joint3"> <limit lower>`.
        element: String,
        /// What is wrong and what to write instead.
        message: String,
    },

    /// A caller passed a value this crate cannot work with (non-finite, out of range, wrong size).
    #[error("invalid {what}: {message}")]
    InvalidInput {
        /// Which argument, e.g. `target_q` or `dt_s`.
        what: String,
        /// What is wrong with it.
        message: String,
    },

    /// A planner needed a joint solution for a pose and there is none.
    #[error("{what}: {source}")]
    Ik {
        /// Which pose, e.g. `pregrasp pose (0.100 m back along the approach axis)`.
        what: String,
        /// Why inverse kinematics failed (boxed: it carries the closest joints).
        #[source]
        source: Box<IkError>,
    },

    /// Ruckig could not compute a trajectory for the given state and limits.
    #[error("ruckig could not plan {what}: {result} (check that the start state is finite and the limits are positive)")]
    Ruckig {
        /// Which motion.
        what: String,
        /// Ruckig's result code.
        result: String,
    },

    /// A straight-line Cartesian motion cannot be executed within the joint limits.
    #[error("cartesian line infeasible: {reason}")]
    CartesianInfeasible {
        /// Why, and where along the line.
        reason: String,
    },

    /// A planned trajectory broke a limit (a bug, or limits changed under the planner).
    #[error("{what} violates a joint limit: {violation}")]
    Limit {
        /// Which motion.
        what: String,
        /// The first violation found.
        violation: LimitViolation,
    },

    /// A configuration value is out of range.
    #[error("grasp motion config: field `{field}`: {message}")]
    Config {
        /// The field's name as written in the TOML file.
        field: String,
        /// What is wrong and the accepted range.
        message: String,
    },

    /// A configuration file could not be read or parsed.
    #[error("grasp motion config {source_name}: {message}")]
    ConfigFile {
        /// The file.
        source_name: String,
        /// The reader's or parser's message (unknown fields are rejected).
        message: String,
    },
}

/// Returns an [`MotionError::InvalidInput`] if any element of `values` is NaN or infinite.
pub(crate) fn ensure_finite(what: &str, values: &[f64]) -> Result<(), MotionError> {
    match values.iter().position(|v| !v.is_finite()) {
        None => Ok(()),
        Some(i) => Err(MotionError::InvalidInput {
            what: what.to_owned(),
            message: format!("element {i} is {} (every value must be finite)", values[i]),
        }),
    }
}

/// The quintic smoothstep: 0 at or below 0, 1 at or above 1, with zero velocity and
/// acceleration at both ends (a fade or blend with no jump in any derivative a robot checks).
pub fn smoothstep(s: f64) -> f64 {
    let s = s.clamp(0.0, 1.0);
    s * s * s * (10.0 - 15.0 * s + 6.0 * s * s)
}
