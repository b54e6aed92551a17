//! A whole pick, from the current state back to home, as sampled segments.
//!
//! [`plan_grasp`] takes the TCP pose at the grasp (`grasp_in_base`; for a top-down grasp its
//! z axis points down into the object) and plans, in order:
//!
//! | phase | motion |
//! | --- | --- |
//! | [`Phase::ToPregrasp`] | ruckig joint motion to the pregrasp: the grasp pose moved back `approach_distance_m` along its z axis (up, for a top-down grasp) |
//! | [`Phase::Approach`] | straight TCP line down to the grasp |
//! | [`Phase::Close`] | hold still for `close_hold_s` while the gripper closes |
//! | [`Phase::Lift`] | straight TCP line up `lift_height_m` along the base's z axis |
//! | [`Phase::Place`] | joint motion to the place posture or pose |
//! | [`Phase::Open`] | hold still for `open_hold_s` while the gripper opens |
//! | [`Phase::Home`] | joint motion to [`Robot::home`] |
//!
//! The segments join without gaps or duplicates: the first segment starts with the current
//! state, and every later one starts one period after the previous one's last sample, so
//! [`GraspPlan::samples`] is one continuous command stream at `dt_s`.

use std::path::Path;

use nalgebra::{Isometry3, Translation3};
use serde::{Deserialize, Serialize};

use crate::kinematics::{Robot, pose_from_xyz_rpy};
use crate::trajectory::{CartesianLimits, JointSample, LimitScale, MAX_DT_S, MIN_DT_S, cartesian_line, hold, joint_motion};
use crate::{CONTROL_DT_S, Joints, MotionError};

/// Where the object is put down.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case", deny_unknown_fields)]
pub enum PlaceTarget {
    /// A joint posture, rad.
    Joints {
        /// Joint positions, rad.
        q_rad: Joints,
    },
    /// A TCP pose in the base frame (solved by inverse kinematics from the lifted posture).
    Pose {
        /// TCP position in the base frame, m.
        xyz_m: [f64; 3],
        /// TCP orientation as roll, pitch, yaw about the base's x, y, z axes, rad.
        rpy_rad: [f64; 3],
    },
}

impl Default for PlaceTarget {
    /// Home turned 90 degrees to the robot's right (-y): the TCP about 0.31 m to the side and
    /// 0.49 m up, pointing down.
    fn default() -> Self {
        PlaceTarget::Joints { q_rad: [-1.571, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785] }
    }
}

/// How a pick moves (TOML-readable; unknown fields are rejected).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct GraspMotionConfig {
    /// Distance of the pregrasp behind the grasp along the approach (TCP z) axis, m.
    pub approach_distance_m: f64,
    /// Height of the lift above the grasp along the base's z axis, m.
    pub lift_height_m: f64,
    /// TCP limits of the approach and the lift.
    pub cartesian: CartesianLimits,
    /// Fractions of the joint limits used by every segment.
    pub joint_scale: LimitScale,
    /// Standing still while the gripper closes, s.
    pub close_hold_s: f64,
    /// Standing still while the gripper opens, s.
    pub open_hold_s: f64,
    /// Where the object goes.
    pub place: PlaceTarget,
    /// Sample period, s.
    pub dt_s: f64,
}

impl Default for GraspMotionConfig {
    fn default() -> Self {
        GraspMotionConfig {
            approach_distance_m: 0.10,
            lift_height_m: 0.15,
            cartesian: CartesianLimits::default(),
            joint_scale: LimitScale::default(),
            close_hold_s: 0.5,
            open_hold_s: 0.5,
            place: PlaceTarget::default(),
            dt_s: CONTROL_DT_S,
        }
    }
}

impl GraspMotionConfig {
    /// Parses TOML text (`source_name` appears in errors) and validates it.
    pub fn from_toml_str(text: &str, source_name: &str) -> Result<Self, MotionError> {
        let config: GraspMotionConfig =
            toml::from_str(text).map_err(|e| MotionError::ConfigFile { source_name: source_name.to_owned(), message: e.to_string() })?;
        config.validate()?;
        Ok(config)
    }

    /// Reads and validates a TOML file.
    pub fn load(path: impl AsRef<Path>) -> Result<Self, MotionError> {
        let path = path.as_ref();
        let text = condex_files::read_to_string(path, condex_files::CONFIG_MAX_BYTES)
            .map_err(|e| MotionError::ConfigFile { source_name: path.display().to_string(), message: e.to_string() })?;
        Self::from_toml_str(&text, &path.display().to_string())
    }

    /// Checks every value is in range; the error names the field (as written in TOML).
    pub fn validate(&self) -> Result<(), MotionError> {
        let bad = |field: &str, message: String| Err(MotionError::Config { field: field.to_owned(), message });
        let in_range = |value: f64, lo: f64, hi: f64, lo_open: bool| {
            value.is_finite() && value <= hi && (if lo_open { value > lo } else { value >= lo })
        };
        if !in_range(self.approach_distance_m, 0.0, 0.5, true) {
            return bad("approach_distance_m", format!("{} m must be in (0, 0.5]", self.approach_distance_m));
        }
        if !in_range(self.lift_height_m, 0.0, 0.5, false) {
            return bad("lift_height_m", format!("{} m must be in [0, 0.5]", self.lift_height_m));
        }
        for (field, value) in [("close_hold_s", self.close_hold_s), ("open_hold_s", self.open_hold_s)] {
            if !in_range(value, 0.0, 10.0, false) {
                return bad(field, format!("{value} s must be in [0, 10]"));
            }
        }
        if !in_range(self.dt_s, MIN_DT_S, MAX_DT_S, false) {
            return bad("dt_s", format!("{} s must be in [{MIN_DT_S}, {MAX_DT_S}] (the Panda runs at 0.001)", self.dt_s));
        }
        if let Err((field, message)) = self.cartesian.check() {
            return bad(&format!("cartesian.{field}"), message);
        }
        if let Err((field, message)) = self.joint_scale.check() {
            return bad(&format!("joint_scale.{field}"), message);
        }
        let (field, values): (&str, Vec<f64>) = match &self.place {
            PlaceTarget::Joints { q_rad } => ("place.q_rad", q_rad.to_vec()),
            PlaceTarget::Pose { xyz_m, rpy_rad } => ("place.xyz_m/rpy_rad", xyz_m.iter().chain(rpy_rad).copied().collect()),
        };
        if let Some(v) = values.iter().find(|v| !v.is_finite()) {
            return bad(field, format!("{v} is not finite"));
        }
        // No arm reaches farther than 2 m from its base; an angle beyond a turn either way is
        // a slip of units.
        match &self.place {
            PlaceTarget::Pose { xyz_m, .. } if xyz_m.iter().any(|v| v.abs() > 2.0) => {
                return bad("place.xyz_m", format!("{xyz_m:?} m must lie within 2 m of the base on each axis"));
            }
            PlaceTarget::Pose { rpy_rad, .. } if rpy_rad.iter().any(|v| v.abs() > std::f64::consts::TAU) => {
                return bad("place.rpy_rad", format!("{rpy_rad:?} rad must lie within a turn either way"));
            }
            PlaceTarget::Joints { q_rad } if q_rad.iter().any(|v| v.abs() > std::f64::consts::TAU) => {
                return bad("place.q_rad", format!("{q_rad:?} rad must lie within a turn either way"));
            }
            _ => {}
        }
        Ok(())
    }
}

/// What the arm is doing in a segment of a [`GraspPlan`].
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Phase {
    /// Joint motion from the current state to the pregrasp.
    ToPregrasp,
    /// Straight line from the pregrasp to the grasp.
    Approach,
    /// Standing still at the grasp while the gripper closes.
    Close,
    /// Straight line up from the grasp.
    Lift,
    /// Joint motion to the place target.
    Place,
    /// Standing still while the gripper opens.
    Open,
    /// Joint motion to home.
    Home,
}

impl Phase {
    /// Every phase, in plan order.
    pub const ALL: [Phase; 7] = [Phase::ToPregrasp, Phase::Approach, Phase::Close, Phase::Lift, Phase::Place, Phase::Open, Phase::Home];

    /// The phase's name in snake case (as in logs and serialized plans).
    pub fn name(self) -> &'static str {
        match self {
            Phase::ToPregrasp => "to_pregrasp",
            Phase::Approach => "approach",
            Phase::Close => "close",
            Phase::Lift => "lift",
            Phase::Place => "place",
            Phase::Open => "open",
            Phase::Home => "home",
        }
    }
}

impl std::fmt::Display for Phase {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

/// One phase's samples.
#[derive(Debug, Clone, PartialEq)]
pub struct Segment {
    /// What the arm does.
    pub phase: Phase,
    /// Its samples, `dt_s` apart (may be empty, e.g. a zero-length hold).
    pub samples: Vec<JointSample>,
}

/// A planned pick: segments in [`Phase::ALL`] order.
#[derive(Debug, Clone, PartialEq)]
pub struct GraspPlan {
    /// The segments, in execution order.
    pub segments: Vec<Segment>,
    /// Sample period, s.
    pub dt_s: f64,
    /// The grasp's TCP pose the plan reaches (as requested).
    pub grasp_in_base: Isometry3<f64>,
    /// The pregrasp's TCP pose.
    pub pregrasp_in_base: Isometry3<f64>,
}

impl GraspPlan {
    /// Total duration from the first to the last sample, s.
    pub fn duration_s(&self) -> f64 {
        self.sample_count().saturating_sub(1) as f64 * self.dt_s
    }

    /// Number of samples over all segments.
    pub fn sample_count(&self) -> usize {
        self.segments.iter().map(|s| s.samples.len()).sum()
    }

    /// Every sample, in order, with its phase.
    pub fn samples(&self) -> impl Iterator<Item = (Phase, &JointSample)> + '_ {
        self.segments.iter().flat_map(|segment| segment.samples.iter().map(move |s| (segment.phase, s)))
    }

    /// The segment of `phase`.
    pub fn segment(&self, phase: Phase) -> Option<&Segment> {
        self.segments.iter().find(|s| s.phase == phase)
    }

    /// Duration of one phase, s (its samples times the period).
    pub fn phase_duration_s(&self, phase: Phase) -> f64 {
        self.segment(phase).map_or(0.0, |s| s.samples.len() as f64 * self.dt_s)
    }
}

/// Plans a pick of the object at `grasp_in_base` (the TCP pose at the grasp) from the arm's
/// `current` state (which may be moving). Fails with [`MotionError::Ik`] naming the grasp or
/// pregrasp pose when one is unreachable, and with the underlying error when a segment cannot
/// be planned within the limits.
pub fn plan_grasp(
    robot: &Robot,
    current: &JointSample,
    grasp_in_base: &Isometry3<f64>,
    config: &GraspMotionConfig,
) -> Result<GraspPlan, MotionError> {
    config.validate()?;
    crate::ensure_finite("current position", &current.q)?;
    crate::ensure_finite("current velocity", &current.dq)?;
    crate::ensure_finite("current acceleration", &current.ddq)?;
    let dt_s = config.dt_s;
    let scale = &config.joint_scale;

    // The grasp first (its error is the more useful one), then the pregrasp from its solution
    // so both lie on the same inverse-kinematics branch and the approach line connects them.
    let q_grasp_check = robot
        .ik(grasp_in_base, &current.q)
        .map_err(|source| MotionError::Ik { what: "grasp pose".to_owned(), source: Box::new(source) })?;
    let pregrasp_in_base = grasp_in_base * Translation3::new(0.0, 0.0, -config.approach_distance_m);
    let q_pregrasp = robot.ik(&pregrasp_in_base, &q_grasp_check).map_err(|source| MotionError::Ik {
        what: format!("pregrasp pose ({:.3} m back along the grasp's approach axis)", config.approach_distance_m),
        source: Box::new(source),
    })?;

    let mut segments = Vec::with_capacity(Phase::ALL.len());
    let to_pregrasp = joint_motion(robot, current, &q_pregrasp, scale, dt_s).map_err(|e| in_phase(Phase::ToPregrasp, e))?;
    push(&mut segments, Phase::ToPregrasp, to_pregrasp);

    let approach =
        cartesian_line(robot, &q_pregrasp, grasp_in_base, &config.cartesian, scale, dt_s).map_err(|e| in_phase(Phase::Approach, e))?;
    let q_grasp = last_q(&approach, &q_pregrasp);
    push(&mut segments, Phase::Approach, approach);

    push(&mut segments, Phase::Close, hold(&q_grasp, config.close_hold_s, dt_s));

    let lifted_in_base = Translation3::new(0.0, 0.0, config.lift_height_m) * grasp_in_base;
    let lift = cartesian_line(robot, &q_grasp, &lifted_in_base, &config.cartesian, scale, dt_s).map_err(|e| in_phase(Phase::Lift, e))?;
    let q_lifted = last_q(&lift, &q_grasp);
    push(&mut segments, Phase::Lift, lift);

    let q_place = match &config.place {
        PlaceTarget::Joints { q_rad } => *q_rad,
        PlaceTarget::Pose { xyz_m, rpy_rad } => {
            let place_in_base = pose_from_xyz_rpy(*xyz_m, *rpy_rad);
            robot
                .ik(&place_in_base, &q_lifted)
                .map_err(|source| MotionError::Ik { what: "place pose (config field `place`)".to_owned(), source: Box::new(source) })?
        }
    };
    let place = joint_motion(robot, &JointSample::at_rest(q_lifted), &q_place, scale, dt_s).map_err(|e| in_phase(Phase::Place, e))?;
    push(&mut segments, Phase::Place, place);

    push(&mut segments, Phase::Open, hold(&q_place, config.open_hold_s, dt_s));

    let home = joint_motion(robot, &JointSample::at_rest(q_place), &robot.home(), scale, dt_s).map_err(|e| in_phase(Phase::Home, e))?;
    push(&mut segments, Phase::Home, home);

    Ok(GraspPlan { segments, dt_s, grasp_in_base: *grasp_in_base, pregrasp_in_base })
}

/// Appends a segment; all but the first drop their first sample, which repeats the previous
/// segment's last one.
fn push(segments: &mut Vec<Segment>, phase: Phase, mut samples: Vec<JointSample>) {
    if !segments.is_empty() && !samples.is_empty() {
        samples.remove(0);
    }
    segments.push(Segment { phase, samples });
}

fn last_q(samples: &[JointSample], fallback: &Joints) -> Joints {
    samples.last().map_or(*fallback, |s| s.q)
}

fn in_phase(phase: Phase, error: MotionError) -> MotionError {
    match error {
        MotionError::CartesianInfeasible { reason } => MotionError::CartesianInfeasible { reason: format!("{phase} segment: {reason}") },
        MotionError::Limit { what, violation } => MotionError::Limit { what: format!("{phase} segment ({what})"), violation },
        MotionError::Ruckig { what, result } => MotionError::Ruckig { what: format!("{phase} segment ({what})"), result },
        MotionError::InvalidInput { what, message } => MotionError::InvalidInput { what: format!("{phase} segment {what}"), message },
        other => other,
    }
}
