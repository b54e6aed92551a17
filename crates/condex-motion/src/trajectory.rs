//! Jerk-limited trajectories sampled at a fixed period.
//!
//! - [`joint_motion`]: the time-optimal jerk-limited motion from any finite state (also a
//!   moving one: replanning mid-motion) to a joint target at rest, computed by ruckig with the
//!   robot's limits times a [`LimitScale`].
//! - [`cartesian_line`]: the TCP on a straight line (position linear, orientation slerp) timed
//!   by a jerk-limited one-DoF ruckig profile of the path parameter, with inverse kinematics at
//!   every sample; slowed down until every joint is within its scaled limits.
//! - [`check_limits`]: verifies a sampled trajectory (bounds and continuity).
//!
//! Every trajectory is a `Vec<JointSample>` at exactly `dt_s` spacing whose first sample is the
//! start state and whose last sample is the target at rest. A profile's duration is rounded up
//! to a whole number of periods: joint motions sample ruckig's profile at `k * dt_s` and end
//! with the target at rest (reached within the last period); Cartesian lines, which start at
//! rest, stretch their path profile in time by at most one period (which only lowers velocity,
//! acceleration and jerk).

use nalgebra::{Isometry3, Translation3, UnitQuaternion};
use ruckig::{InputParameter, Result as RuckigResult, Ruckig, Trajectory};
use serde::{Deserialize, Serialize};

use crate::kinematics::{IkOptions, JointLimits, Robot};
use crate::{DOF, Joints, MotionError, ensure_finite};

/// The arm's state at one sample: positions (rad), velocities (rad/s), accelerations (rad/s^2).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct JointSample {
    /// Joint positions, rad.
    pub q: Joints,
    /// Joint velocities, rad/s.
    pub dq: Joints,
    /// Joint accelerations, rad/s^2.
    pub ddq: Joints,
}

impl JointSample {
    /// At rest at `q`.
    pub fn at_rest(q: Joints) -> JointSample {
        JointSample { q, dq: [0.0; DOF], ddq: [0.0; DOF] }
    }

    /// Whether every |velocity| and |acceleration| is at most `tolerance`.
    pub fn is_at_rest(&self, tolerance: f64) -> bool {
        self.dq.iter().chain(&self.ddq).all(|v| v.abs() <= tolerance)
    }

    fn ensure_finite(&self, what: &str) -> Result<(), MotionError> {
        ensure_finite(&format!("{what} position"), &self.q)?;
        ensure_finite(&format!("{what} velocity"), &self.dq)?;
        ensure_finite(&format!("{what} acceleration"), &self.ddq)
    }
}

/// Fractions of the robot's velocity, acceleration and jerk limits a planner may use. The
/// defaults (0.5, 0.3, 0.1) are conservative on purpose: a real Panda rejects commands whose
/// finite-difference jerk or acceleration comes near its limits ("discontinuity" reflexes).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct LimitScale {
    /// Fraction of the velocity limits, in (0, 1].
    pub velocity: f64,
    /// Fraction of the acceleration limits, in (0, 1].
    pub acceleration: f64,
    /// Fraction of the jerk limits, in (0, 1].
    pub jerk: f64,
}

impl Default for LimitScale {
    fn default() -> Self {
        LimitScale { velocity: 0.5, acceleration: 0.3, jerk: 0.1 }
    }
}

impl LimitScale {
    /// The full limits (for tests and simulation; see the type's note before using on hardware).
    pub const FULL: LimitScale = LimitScale { velocity: 1.0, acceleration: 1.0, jerk: 1.0 };

    /// Checks every fraction is in (0, 1]; the error names the field.
    pub fn validate(&self) -> Result<(), MotionError> {
        self.check().map_err(|(field, message)| MotionError::InvalidInput { what: format!("limit scale `{field}`"), message })
    }

    /// `(field, message)` of the first bad fraction.
    pub(crate) fn check(&self) -> Result<(), (&'static str, String)> {
        for (field, value) in [("velocity", self.velocity), ("acceleration", self.acceleration), ("jerk", self.jerk)] {
            if !(value > 0.0 && value <= 1.0) {
                return Err((field, format!("{value} must be a fraction in (0, 1] of the robot's limit")));
            }
        }
        Ok(())
    }
}

/// Limits of the TCP along a straight line.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct CartesianLimits {
    /// Maximum TCP speed, m/s.
    pub speed_m_s: f64,
    /// Maximum TCP acceleration, m/s^2.
    pub acceleration_m_s2: f64,
    /// Maximum TCP jerk, m/s^3.
    pub jerk_m_s3: f64,
    /// Maximum TCP angular speed, rad/s.
    pub angular_speed_rad_s: f64,
    /// Maximum TCP angular acceleration, rad/s^2.
    pub angular_acceleration_rad_s2: f64,
    /// Maximum TCP angular jerk, rad/s^3.
    pub angular_jerk_rad_s3: f64,
}

impl Default for CartesianLimits {
    fn default() -> Self {
        CartesianLimits {
            speed_m_s: 0.1,
            acceleration_m_s2: 0.5,
            jerk_m_s3: 5.0,
            angular_speed_rad_s: 0.5,
            angular_acceleration_rad_s2: 2.5,
            angular_jerk_rad_s3: 25.0,
        }
    }
}

impl CartesianLimits {
    /// `(field, message)` of the first value that is not finite and positive.
    pub(crate) fn check(&self) -> Result<(), (&'static str, String)> {
        for (field, value) in [
            ("speed_m_s", self.speed_m_s),
            ("acceleration_m_s2", self.acceleration_m_s2),
            ("jerk_m_s3", self.jerk_m_s3),
            ("angular_speed_rad_s", self.angular_speed_rad_s),
            ("angular_acceleration_rad_s2", self.angular_acceleration_rad_s2),
            ("angular_jerk_rad_s3", self.angular_jerk_rad_s3),
        ] {
            if !(value.is_finite() && value > 0.0) {
                return Err((field, format!("{value} must be finite and > 0")));
            }
        }
        Ok(())
    }
}

/// The first limit a sampled trajectory breaks (joints are numbered from 1, samples from 0).
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum LimitViolation {
    /// A sample holds NaN or infinity.
    #[error("sample {sample}: joint {joint} has a non-finite value")]
    NonFinite { sample: usize, joint: usize },
    /// A position outside the joint range.
    #[error("sample {sample}: joint {joint} at {q_rad:.6} rad is outside [{min_rad}, {max_rad}] rad")]
    Position { sample: usize, joint: usize, q_rad: f64, min_rad: f64, max_rad: f64 },
    /// A velocity above the limit (`measure`: the sampled dq or the finite difference of q).
    #[error("sample {sample}: joint {joint} {measure} velocity {value:.6} rad/s exceeds the limit {limit:.6} rad/s")]
    Velocity { sample: usize, joint: usize, measure: &'static str, value: f64, limit: f64 },
    /// An acceleration above the limit.
    #[error("sample {sample}: joint {joint} {measure} acceleration {value:.6} rad/s^2 exceeds the limit {limit:.6} rad/s^2")]
    Acceleration { sample: usize, joint: usize, measure: &'static str, value: f64, limit: f64 },
    /// A jerk (finite difference of the sampled ddq) above the limit.
    #[error("sample {sample}: joint {joint} jerk {value:.3} rad/s^3 exceeds the limit {limit:.3} rad/s^3")]
    Jerk { sample: usize, joint: usize, value: f64, limit: f64 },
    /// A position step that the sampled velocities do not explain (a jump).
    #[error(
        "sample {sample}: joint {joint} moves {step_rad:.3e} rad in one period but its velocities imply {expected_rad:.3e} rad (discontinuity)"
    )]
    Discontinuity { sample: usize, joint: usize, step_rad: f64, expected_rad: f64 },
}

/// Relative tolerance of [`check_limits`] on velocity, acceleration and jerk.
const RELATIVE_TOLERANCE: f64 = 1e-6;
/// Absolute tolerance on positions, rad.
const POSITION_TOLERANCE_RAD: f64 = 1e-9;

/// Verifies a trajectory sampled every `dt_s`: every value finite; positions within the
/// position limits; sampled velocities and accelerations, and the finite differences of
/// positions (velocity), velocities (acceleration) and accelerations (jerk) within the limits
/// (relative tolerance 1e-6); and each position step consistent with the mean of its two
/// sampled velocities (to within a full-acceleration period: no jumps). Pass
/// [`JointLimits::scaled`] limits to check a planner's safety fractions.
pub fn check_limits(samples: &[JointSample], limits: &JointLimits, dt_s: f64) -> Result<(), LimitViolation> {
    let within = |value: f64, limit: f64| value.abs() <= limit * (1.0 + RELATIVE_TOLERANCE) + 1e-12;
    for (k, s) in samples.iter().enumerate() {
        for j in 0..DOF {
            let joint = j + 1;
            if !(s.q[j].is_finite() && s.dq[j].is_finite() && s.ddq[j].is_finite()) {
                return Err(LimitViolation::NonFinite { sample: k, joint });
            }
            let (min_rad, max_rad) = (limits.position_min[j], limits.position_max[j]);
            if s.q[j] < min_rad - POSITION_TOLERANCE_RAD || s.q[j] > max_rad + POSITION_TOLERANCE_RAD {
                return Err(LimitViolation::Position { sample: k, joint, q_rad: s.q[j], min_rad, max_rad });
            }
            if !within(s.dq[j], limits.velocity[j]) {
                return Err(LimitViolation::Velocity { sample: k, joint, measure: "sampled", value: s.dq[j], limit: limits.velocity[j] });
            }
            if !within(s.ddq[j], limits.acceleration[j]) {
                return Err(LimitViolation::Acceleration {
                    sample: k,
                    joint,
                    measure: "sampled",
                    value: s.ddq[j],
                    limit: limits.acceleration[j],
                });
            }
        }
        if k == 0 {
            continue;
        }
        let p = &samples[k - 1];
        for j in 0..DOF {
            let joint = j + 1;
            let fd_velocity = (s.q[j] - p.q[j]) / dt_s;
            if !within(fd_velocity, limits.velocity[j]) {
                return Err(LimitViolation::Velocity {
                    sample: k,
                    joint,
                    measure: "finite-difference",
                    value: fd_velocity,
                    limit: limits.velocity[j],
                });
            }
            let fd_acceleration = (s.dq[j] - p.dq[j]) / dt_s;
            if !within(fd_acceleration, limits.acceleration[j]) {
                return Err(LimitViolation::Acceleration {
                    sample: k,
                    joint,
                    measure: "finite-difference",
                    value: fd_acceleration,
                    limit: limits.acceleration[j],
                });
            }
            let fd_jerk = (s.ddq[j] - p.ddq[j]) / dt_s;
            if !within(fd_jerk, limits.jerk[j]) {
                return Err(LimitViolation::Jerk { sample: k, joint, value: fd_jerk, limit: limits.jerk[j] });
            }
            let step_rad = s.q[j] - p.q[j];
            let expected_rad = 0.5 * (s.dq[j] + p.dq[j]) * dt_s;
            if (step_rad - expected_rad).abs() > limits.acceleration[j] * dt_s * dt_s + 1e-9 {
                return Err(LimitViolation::Discontinuity { sample: k, joint, step_rad, expected_rad });
            }
        }
    }
    Ok(())
}

/// Shortest sample period accepted, s (100 kHz).
pub(crate) const MIN_DT_S: f64 = 1e-5;
/// Longest sample period accepted, s.
pub(crate) const MAX_DT_S: f64 = 0.1;

fn validate_dt(dt_s: f64) -> Result<(), MotionError> {
    if (MIN_DT_S..=MAX_DT_S).contains(&dt_s) {
        Ok(())
    } else {
        Err(MotionError::InvalidInput {
            what: "dt_s".into(),
            message: format!("{dt_s} s must be in [{MIN_DT_S}, {MAX_DT_S}] (the Panda runs at 0.001)"),
        })
    }
}

/// The longest trajectory the planners produce, s.
const MAX_DURATION_S: f64 = 600.0;
/// The most samples one trajectory may have (10 minutes at 1 kHz; about 100 MB).
const MAX_SAMPLES: usize = 600_000;

/// Number of periods a profile of `duration_s` takes (rounded up) and the time-stretch factor
/// `c >= 1` that makes it exactly that long.
fn periods(duration_s: f64, dt_s: f64, what: &str) -> Result<(usize, f64), MotionError> {
    if !(0.0..=MAX_DURATION_S).contains(&duration_s) {
        return Err(MotionError::Ruckig {
            what: what.to_owned(),
            result: format!("duration {duration_s} s (at most {MAX_DURATION_S} s is planned)"),
        });
    }
    // A hair below a whole period rounds down instead of adding a nearly empty one.
    let n = ((duration_s / dt_s) - 1e-9).ceil().max(0.0) as usize;
    if n > MAX_SAMPLES {
        return Err(MotionError::Ruckig {
            what: what.to_owned(),
            result: format!("{n} samples of {dt_s} s (at most {MAX_SAMPLES} are planned); use a longer period or a shorter motion"),
        });
    }
    let stretch = if n == 0 { 1.0 } else { n as f64 * dt_s / duration_s };
    Ok((n, stretch.max(1.0)))
}

/// The time-optimal jerk-limited joint motion from `start` (position, velocity and
/// acceleration: a moving start replans mid-motion) to `target_q` at rest, with the robot's
/// velocity, acceleration and jerk limits times `scale`, sampled every `dt_s` (use
/// [`crate::CONTROL_DT_S`]). The first sample is `start`, the last `target_q` at rest.
///
/// If `start` moves faster than the scaled limits allow, ruckig first brakes it; the result is
/// then verified against the robot's full limits instead of the scaled ones.
pub fn joint_motion(
    robot: &Robot,
    start: &JointSample,
    target_q: &Joints,
    scale: &LimitScale,
    dt_s: f64,
) -> Result<Vec<JointSample>, MotionError> {
    validate_dt(dt_s)?;
    scale.validate()?;
    start.ensure_finite("start")?;
    ensure_finite("target_q", target_q)?;
    let limits = robot.limits();
    for (what, q) in [("start", &start.q), ("target_q", target_q)] {
        if let Some(j) = (0..DOF).find(|&j| !(limits.position_min[j]..=limits.position_max[j]).contains(&q[j])) {
            return Err(MotionError::InvalidInput {
                what: what.to_owned(),
                message: format!(
                    "joint {} = {:.4} rad is outside its limits [{}, {}]; {}",
                    j + 1,
                    q[j],
                    limits.position_min[j],
                    limits.position_max[j],
                    if what == "start" {
                        "bring the arm inside its limits (guiding mode) before planning"
                    } else {
                        "choose a target inside the limits"
                    }
                ),
            });
        }
    }
    let scaled = limits.scaled(scale);

    let mut input = InputParameter::new(DOF);
    input.current_position = start.q.to_vec();
    input.current_velocity = start.dq.to_vec();
    input.current_acceleration = start.ddq.to_vec();
    input.target_position = target_q.to_vec();
    input.target_velocity = vec![0.0; DOF];
    input.target_acceleration = vec![0.0; DOF];
    input.max_velocity = scaled.velocity.to_vec();
    input.max_acceleration = scaled.acceleration.to_vec();
    input.max_jerk = scaled.jerk.to_vec();
    input.min_position = limits.position_min.to_vec();
    input.max_position = limits.position_max.to_vec();

    let what = "the joint motion";
    let trajectory = calculate(DOF, &mut input, what)?;
    let duration_s = trajectory.get_duration();
    // No time stretch here: it would change a moving start's velocity.
    let (n, _) = periods(duration_s, dt_s, what)?;

    let mut samples = Vec::with_capacity(n + 1);
    samples.push(*start);
    for k in 1..n {
        let (q, dq, ddq) = trajectory.at_time(k as f64 * dt_s);
        samples.push(JointSample { q: to_joints(&q), dq: to_joints(&dq), ddq: to_joints(&ddq) });
    }
    if n > 0 {
        samples.push(JointSample::at_rest(*target_q));
    }

    let start_within_scaled = (0..DOF).all(|j| start.dq[j].abs() <= scaled.velocity[j] && start.ddq[j].abs() <= scaled.acceleration[j]);
    let verify = if start_within_scaled { &scaled } else { limits };
    check_limits(&samples, verify, dt_s).map_err(|violation| MotionError::Limit { what: what.to_owned(), violation })?;
    Ok(samples)
}

fn calculate(dofs: usize, input: &mut InputParameter, what: &str) -> Result<Trajectory, MotionError> {
    let mut ruckig = Ruckig::new_direct_and_offline(dofs);
    let mut trajectory = Trajectory::new_direct(dofs);
    match ruckig.calculate(input, &mut trajectory) {
        RuckigResult::Working | RuckigResult::Finished => Ok(trajectory),
        RuckigResult::ErrorPositionalLimits => Err(MotionError::Ruckig {
            what: what.to_owned(),
            result:
                "the motion would leave the joint position limits (the start moves too fast toward a limit to stop in time); brake first"
                    .to_owned(),
        }),
        other => Err(MotionError::Ruckig { what: what.to_owned(), result: format!("{other:?}") }),
    }
}

fn to_joints(values: &[f64]) -> Joints {
    std::array::from_fn(|i| values.get(i).copied().unwrap_or(f64::NAN))
}

/// The TCP pose at path parameter `s` in [0, 1] of the line from `start` to `goal`.
fn line_pose(start: &Isometry3<f64>, goal: &Isometry3<f64>, s: f64) -> Isometry3<f64> {
    let position = start.translation.vector.lerp(&goal.translation.vector, s);
    let rotation = start.rotation.try_slerp(&goal.rotation, s, 1e-12).unwrap_or_else(|| {
        // 180 degrees apart: slerp has no unique great circle; nlerp still ends at the goal.
        UnitQuaternion::new_normalize(start.rotation.lerp(&goal.rotation, s))
    });
    Isometry3::from_parts(Translation3::from(position), rotation)
}

/// Peak ratios of |joint velocity|, |acceleration| and |jerk| to their limits.
fn peak_ratios(samples: &[JointSample], limits: &JointLimits, dt_s: f64) -> (f64, f64, f64) {
    let mut peaks = (0.0f64, 0.0f64, 0.0f64);
    for (k, s) in samples.iter().enumerate() {
        for j in 0..DOF {
            peaks.0 = peaks.0.max(s.dq[j].abs() / limits.velocity[j]);
            peaks.1 = peaks.1.max(s.ddq[j].abs() / limits.acceleration[j]);
            if k > 0 {
                let p = &samples[k - 1];
                peaks.0 = peaks.0.max(((s.q[j] - p.q[j]) / dt_s).abs() / limits.velocity[j]);
                peaks.1 = peaks.1.max(((s.dq[j] - p.dq[j]) / dt_s).abs() / limits.acceleration[j]);
                peaks.2 = peaks.2.max(((s.ddq[j] - p.ddq[j]) / dt_s).abs() / limits.jerk[j]);
            }
        }
    }
    peaks
}

/// A straight-line motion of the TCP from `fk(start_q)` to `base_from_tcp_goal`, starting
/// and ending at rest: the position moves on the line, the orientation by slerp, both with
/// one jerk-limited ruckig profile of the path parameter that respects `cartesian`'s linear and
/// angular limits. Every sample is solved by inverse kinematics seeded with the previous one
/// ([`IkOptions::tracking`], so the TCP stays on the line to well under a micrometer), and
/// dq, ddq are central finite differences of the solutions.
///
/// The result is checked against the robot's limits times `joint_scale`; if a joint would be
/// too fast, the profile is slowed down (time-scaled) and solved again. Errors
/// ([`MotionError::CartesianInfeasible`]) name where the line fails: inverse kinematics lost
/// (the line leaves the workspace or runs into a joint limit), a jump between samples, or a
/// near-singular stretch that would need more than a hundred times the requested duration.
pub fn cartesian_line(
    robot: &Robot,
    start_q: &Joints,
    base_from_tcp_goal: &Isometry3<f64>,
    cartesian: &CartesianLimits,
    joint_scale: &LimitScale,
    dt_s: f64,
) -> Result<Vec<JointSample>, MotionError> {
    validate_dt(dt_s)?;
    joint_scale.validate()?;
    cartesian.check().map_err(|(field, message)| MotionError::InvalidInput { what: format!("cartesian limit `{field}`"), message })?;
    ensure_finite("start_q", start_q)?;
    ensure_finite("goal position", base_from_tcp_goal.translation.vector.as_slice())?;
    ensure_finite("goal rotation", base_from_tcp_goal.rotation.coords.as_slice())?;
    if !robot.within_limits(start_q) {
        return Err(MotionError::InvalidInput { what: "start_q".into(), message: "outside the joint limits".into() });
    }
    let start = robot.fk(start_q);
    let goal = *base_from_tcp_goal;
    let length_m = (goal.translation.vector - start.translation.vector).norm();
    let angle_rad = start.rotation.angle_to(&goal.rotation);
    if length_m < 1e-9 && angle_rad < 1e-9 {
        return Ok(vec![JointSample::at_rest(*start_q)]);
    }
    // Limits of the path parameter s in [0, 1]: the tighter of the linear and angular ones.
    let per_unit = |linear: f64, angular: f64| {
        let a = if length_m > 0.0 { linear / length_m } else { f64::INFINITY };
        let b = if angle_rad > 0.0 { angular / angle_rad } else { f64::INFINITY };
        a.min(b)
    };
    let s_velocity = per_unit(cartesian.speed_m_s, cartesian.angular_speed_rad_s);
    let s_acceleration = per_unit(cartesian.acceleration_m_s2, cartesian.angular_acceleration_rad_s2);
    let s_jerk = per_unit(cartesian.jerk_m_s3, cartesian.angular_jerk_rad_s3);

    let joint_limits = robot.limits().scaled(joint_scale);
    let ik_options = IkOptions::tracking();
    let what = "the cartesian line";
    // Time scale: 1 = the requested Cartesian limits; smaller = slower.
    let mut time_scale = 1.0f64;
    for _ in 0..8 {
        let mut input = InputParameter::new(1);
        input.current_position = vec![0.0];
        input.target_position = vec![1.0];
        input.max_velocity = vec![s_velocity * time_scale];
        input.max_acceleration = vec![s_acceleration * time_scale.powi(2)];
        input.max_jerk = vec![s_jerk * time_scale.powi(3)];
        let profile = calculate(1, &mut input, what)?;
        let duration_s = profile.get_duration();
        let (n, stretch) = periods(duration_s, dt_s, what)?;

        let mut q_samples: Vec<Joints> = Vec::with_capacity(n + 1);
        q_samples.push(*start_q);
        for k in 1..=n {
            let s = if k == n { 1.0 } else { profile.at_time(k as f64 * dt_s / stretch).0[0].clamp(0.0, 1.0) };
            let target = line_pose(&start, &goal, s);
            let seed = q_samples[k - 1];
            match robot.ik_with(&target, &seed, &ik_options) {
                Ok(solution) => q_samples.push(solution.q),
                Err(e) => {
                    return Err(MotionError::CartesianInfeasible {
                        reason: format!(
                            "inverse kinematics lost the line at {:.1} % ({:.3} m of {:.3} m): {e}; \
                             the line leaves the workspace or runs into a joint limit, choose another start posture or goal",
                            s * 100.0,
                            s * length_m,
                            length_m
                        ),
                    });
                }
            }
        }
        let samples = differentiate(&q_samples, dt_s);
        let (velocity_ratio, acceleration_ratio, jerk_ratio) = peak_ratios(&samples, &joint_limits, dt_s);
        if velocity_ratio <= 1.0 && acceleration_ratio <= 1.0 && jerk_ratio <= 1.0 {
            check_limits(&samples, &joint_limits, dt_s).map_err(|violation| MotionError::CartesianInfeasible {
                reason: format!("{violation} (the inverse kinematics jumped between solutions; start from another posture)"),
            })?;
            return Ok(samples);
        }
        // Joint velocity scales with the time scale, acceleration with its square, jerk with its cube.
        let factor = (0.97 / velocity_ratio).min((0.97 / acceleration_ratio).sqrt()).min((0.97 / jerk_ratio).cbrt()).min(0.97);
        time_scale *= factor;
        if time_scale < MIN_TIME_SCALE {
            return Err(MotionError::CartesianInfeasible {
                reason: format!(
                    "the joints would need {velocity_ratio:.1}x their velocity, {acceleration_ratio:.1}x their acceleration and {jerk_ratio:.1}x their jerk limit \
                     at the requested speed: the line passes near a singularity or takes an inverse-kinematics jump; choose another start posture or goal"
                ),
            });
        }
        tracing::debug!(time_scale, velocity_ratio, acceleration_ratio, jerk_ratio, "cartesian line too fast for the joints; slowing down");
    }
    Err(MotionError::CartesianInfeasible { reason: "no time scaling brought the joints within their limits after 8 tries".into() })
}

/// The slowest a Cartesian line is stretched to fit the joint limits (1/100 of the requested
/// speed); slower than that means a singularity or an inverse-kinematics jump.
const MIN_TIME_SCALE: f64 = 0.01;

/// Samples with central finite-difference velocities and accelerations, at rest at both ends.
fn differentiate(q: &[Joints], dt_s: f64) -> Vec<JointSample> {
    let n = q.len();
    (0..n)
        .map(|k| {
            if k == 0 || k + 1 == n {
                JointSample::at_rest(q[k])
            } else {
                JointSample {
                    q: q[k],
                    dq: std::array::from_fn(|j| (q[k + 1][j] - q[k - 1][j]) / (2.0 * dt_s)),
                    ddq: std::array::from_fn(|j| (q[k + 1][j] - 2.0 * q[k][j] + q[k - 1][j]) / (dt_s * dt_s)),
                }
            }
        })
        .collect()
}

/// `duration_s` of standing still at `q`, sampled every `dt_s` (the first sample included).
/// The caller validates both (a validated [`crate::GraspMotionConfig`]).
pub(crate) fn hold(q: &Joints, duration_s: f64, dt_s: f64) -> Vec<JointSample> {
    let n = ((duration_s / dt_s).round().max(0.0) as usize).min(MAX_SAMPLES);
    vec![JointSample::at_rest(*q); n + 1]
}
