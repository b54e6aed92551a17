//! The robot model: joint limits, forward kinematics, the geometric Jacobian and inverse
//! kinematics.
//!
//! Inverse kinematics is damped least squares on the 6x7 geometric Jacobian:
//!
//! - **Adaptive damping** (Maciejewski and Klein's numerical filtering, the selective form of
//!   Nakamura and Chiaverini's singularity-robust inverse): the step is
//!   `dq = sum_i sigma_i / (sigma_i^2 + lambda_i^2) * v_i * (u_i . e)` over the singular
//!   values of J, with `lambda_i^2 = lambda_max^2 * (1 - (sigma_i / epsilon)^2)` only for the
//!   singular values below `epsilon`. Away from singularities it is plain Gauss-Newton (so it
//!   converges quadratically to machine precision); near them the step stays bounded.
//! - **Joint limits**: a joint that sits at a limit and whose step would push it further out is
//!   locked (its Jacobian column zeroed) and the step is solved again, so the redundant joints
//!   take over; every iterate is clamped into the limits.
//! - **Null space**: a pull toward [`Robot::home`], projected into the null space of the task
//!   Jacobian, keeps solutions in well-conditioned, mid-range postures (off for tracking, where
//!   it would add self-motion between samples).
//! - **Restarts**: if the seed does not converge, the solver retries from home and then from
//!   deterministic pseudo-random perturbations of the seed (ChaCha8 with a fixed seed),
//!   widening until they cover the whole joint range.

use nalgebra::{Isometry3, Point3, SMatrix, SVector, Translation3, Unit, UnitQuaternion, Vector3};
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use crate::trajectory::LimitScale;
use crate::{DOF, Joints};

/// The 6x7 geometric Jacobian: rows 0..3 the TCP's linear velocity (m/s per rad/s), rows 3..6
/// its angular velocity (rad/s per rad/s), both in the base frame.
pub type Jacobian = SMatrix<f64, 6, DOF>;

/// Per-joint limits of the arm.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct JointLimits {
    /// Lower position limit, rad.
    pub position_min: Joints,
    /// Upper position limit, rad.
    pub position_max: Joints,
    /// Maximum |velocity|, rad/s.
    pub velocity: Joints,
    /// Maximum |acceleration|, rad/s^2.
    pub acceleration: Joints,
    /// Maximum |jerk|, rad/s^3.
    pub jerk: Joints,
}

impl JointLimits {
    /// Whether every joint position lies inside `[position_min, position_max]` (a NaN is not).
    pub fn contains(&self, q: &Joints) -> bool {
        (0..DOF).all(|i| q[i] >= self.position_min[i] && q[i] <= self.position_max[i])
    }

    /// `q` with every joint clamped into its position range (a NaN becomes the range's middle).
    /// Never panics, even for inconsistent limits (the lower limit then wins).
    pub fn clamp(&self, q: &Joints) -> Joints {
        std::array::from_fn(|i| {
            if q[i].is_nan() {
                0.5 * (self.position_min[i] + self.position_max[i])
            } else {
                q[i].min(self.position_max[i]).max(self.position_min[i])
            }
        })
    }

    /// These limits with velocity, acceleration and jerk multiplied by `scale`'s fractions
    /// (positions unchanged).
    pub fn scaled(&self, scale: &LimitScale) -> JointLimits {
        JointLimits {
            position_min: self.position_min,
            position_max: self.position_max,
            velocity: self.velocity.map(|v| v * scale.velocity),
            acceleration: self.acceleration.map(|a| a * scale.acceleration),
            jerk: self.jerk.map(|j| j * scale.jerk),
        }
    }
}

/// One revolute joint of the chain.
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct RevoluteJoint {
    /// From the previous joint's (rotated) frame, or the base for joint 1, to this joint's
    /// frame at q = 0; fixed joints in between are folded in.
    pub(crate) parent_from_joint: Isometry3<f64>,
    /// The rotation axis in this joint's frame.
    pub(crate) axis: Unit<Vector3<f64>>,
}

/// A serial arm of 7 revolute joints (or 6, see [`Robot::dof`]): kinematic chain, limits and home posture. Build it with
/// [`Robot::panda`] or [`Robot::load`] (see [`crate::urdf`]).
#[derive(Debug, Clone, PartialEq)]
pub struct Robot {
    pub(crate) name: String,
    pub(crate) source_name: String,
    pub(crate) joint_names: Vec<String>,
    /// The revolute joints the model has: 7, or 6 for an arm whose seventh slot is held at 0.
    pub(crate) dof: usize,
    pub(crate) base_link: String,
    pub(crate) flange_link: String,
    pub(crate) tcp_link: String,
    pub(crate) joints: [RevoluteJoint; DOF],
    /// From the last joint's rotated frame to the flange.
    pub(crate) joint7_from_flange: Isometry3<f64>,
    pub(crate) flange_from_tcp: Isometry3<f64>,
    pub(crate) limits: JointLimits,
    pub(crate) home: Joints,
    /// Joint 1's origin in the base frame: the point reach is measured from.
    pub(crate) shoulder_in_base: Point3<f64>,
    /// An upper bound of the distance from the shoulder to the TCP over all postures.
    pub(crate) max_reach_m: f64,
}

/// The result of [`Robot::ik_with`].
#[derive(Debug, Clone, PartialEq)]
pub struct IkSolution {
    /// The joint solution, inside the joint limits.
    pub q: Joints,
    /// Distance between the solution's TCP and the target, m.
    pub position_error_m: f64,
    /// Angle between the solution's TCP orientation and the target's, rad.
    pub rotation_error_rad: f64,
    /// Solver iterations over all attempts.
    pub iterations: usize,
    /// Attempts used (1 = the seed converged).
    pub attempts: usize,
}

/// Tuning of [`Robot::ik_with`]. The defaults suit one-off poses (grasp, pregrasp);
/// [`IkOptions::tracking`] suits following a densely sampled path.
#[derive(Debug, Clone, PartialEq)]
pub struct IkOptions {
    /// Converged when the TCP is this close to the target, m.
    pub position_tolerance_m: f64,
    /// ... and its orientation this close, rad.
    pub rotation_tolerance_rad: f64,
    /// Iterations per attempt.
    pub max_iterations: usize,
    /// Attempts after the seed (home first, then perturbations of the seed).
    pub restarts: usize,
    /// Seed of the perturbations (the same inputs always give the same answer).
    pub restart_seed: u64,
    /// Gain of the null-space pull toward home (0 = off), per iteration.
    pub nullspace_gain: f64,
    /// Largest position error one iteration tries to remove, m (keeps steps in the
    /// linearization's range).
    pub max_step_m: f64,
    /// Largest rotation error one iteration tries to remove, rad.
    pub max_step_rad: f64,
    /// Singular values below this are damped.
    pub singular_threshold: f64,
    /// Damping at a singular value of 0.
    pub max_damping: f64,
}

impl Default for IkOptions {
    fn default() -> Self {
        IkOptions {
            position_tolerance_m: 1e-6,
            rotation_tolerance_rad: 1e-5,
            max_iterations: 150,
            restarts: 24,
            restart_seed: 0x00c0_4dec_1c00_0001,
            nullspace_gain: 0.05,
            max_step_m: 0.1,
            max_step_rad: 0.5,
            singular_threshold: 0.05,
            max_damping: 0.05,
        }
    }
}

impl IkOptions {
    /// For following a path sampled densely from a nearby seed: tight tolerances (the samples
    /// are finite-differenced), no null-space motion, no restarts (a restart would jump to
    /// another branch).
    pub fn tracking() -> Self {
        IkOptions {
            position_tolerance_m: 1e-10,
            rotation_tolerance_rad: 1e-9,
            max_iterations: 40,
            restarts: 0,
            nullspace_gain: 0.0,
            ..IkOptions::default()
        }
    }
}

/// Why inverse kinematics returned no solution.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum IkError {
    /// The target pose or the seed contains NaN or infinity.
    #[error("inverse kinematics: {what} has {value} at index {index}; every value must be finite")]
    NonFinite {
        /// `target pose translation`, `target pose rotation` or `seed`.
        what: &'static str,
        /// Index of the first non-finite value.
        index: usize,
        /// The value.
        value: f64,
    },
    /// No joint configuration within the limits reaches the pose.
    #[error("{}", unreachable_message(*.position_error_m, *.rotation_error_deg, *.distance_from_shoulder_m, *.max_reach_m, *.attempts))]
    Unreachable {
        /// Position error of the best attempt, m.
        position_error_m: f64,
        /// Rotation error of the best attempt, degrees.
        rotation_error_deg: f64,
        /// Distance of the target TCP position from joint 1's origin, m.
        distance_from_shoulder_m: f64,
        /// Upper bound of that distance over all postures, m.
        max_reach_m: f64,
        /// Attempts made.
        attempts: usize,
        /// The best attempt's joints (inside the limits).
        closest_q: Joints,
    },
    /// The options are unusable.
    #[error("inverse kinematics options: {0}")]
    InvalidOptions(String),
}

fn unreachable_message(position_error_m: f64, rotation_error_deg: f64, distance_m: f64, max_reach_m: f64, attempts: usize) -> String {
    if distance_m > max_reach_m {
        format!(
            "pose {distance_m:.3} m from the shoulder is out of reach (no posture gets the TCP \
             further than {max_reach_m:.3} m; the Panda's documented reach is ~0.855 m): move the \
             target toward the robot"
        )
    } else {
        format!(
            "pose is unreachable within the joint limits: the best of {attempts} attempts ended \
             {:.2} mm and {rotation_error_deg:.2} deg from it ({distance_m:.3} m from the \
             shoulder); move it toward the middle of the workspace or change its orientation",
            position_error_m * 1000.0
        )
    }
}

/// Rotation about a unit axis as a quaternion.
fn rotation_about(axis: &Unit<Vector3<f64>>, angle_rad: f64) -> UnitQuaternion<f64> {
    UnitQuaternion::from_axis_angle(axis, angle_rad)
}

/// The 6-vector `[position error; rotation error]` that takes `current` to `target`, both in
/// the base frame (the rotation error is the rotation vector of `target * current^-1`).
fn pose_error(target: &Isometry3<f64>, current: &Isometry3<f64>) -> SVector<f64, 6> {
    let e_pos = target.translation.vector - current.translation.vector;
    let e_rot = (target.rotation * current.rotation.inverse()).scaled_axis();
    SVector::<f64, 6>::new(e_pos.x, e_pos.y, e_pos.z, e_rot.x, e_rot.y, e_rot.z)
}

struct Attempt {
    q: Joints,
    position_error_m: f64,
    rotation_error_rad: f64,
    iterations: usize,
    converged: bool,
}

impl Attempt {
    /// Combined error for picking the best failed attempt (0.1 m per rad).
    fn score(&self) -> f64 {
        self.position_error_m + 0.1 * self.rotation_error_rad
    }
}

impl Robot {
    /// The model's name (`<robot name>`).
    pub fn name(&self) -> &str {
        &self.name
    }

    /// Where the model came from (a path, or `embedded panda.urdf`).
    pub fn source_name(&self) -> &str {
        &self.source_name
    }

    /// Names of the model's revolute joints ([`Robot::dof`] of them), base first.
    pub fn joint_names(&self) -> &[String] {
        &self.joint_names
    }

    /// How many revolute joints the model has: [`DOF`], or 6 for a six-joint arm, whose
    /// seventh slot in every [`Joints`] array is held at 0 (a zero position range) and never
    /// moves the TCP.
    pub fn dof(&self) -> usize {
        self.dof
    }

    /// Names of the base, flange and TCP links.
    pub fn frame_names(&self) -> (&str, &str, &str) {
        (&self.base_link, &self.flange_link, &self.tcp_link)
    }

    /// The joint limits.
    pub fn limits(&self) -> &JointLimits {
        &self.limits
    }

    /// The preferred posture (for the Panda `[0, -0.785, 0, -2.356, 0, 1.571, 0.785]`: the TCP
    /// about 0.5 m in front of the base, pointing down).
    pub fn home(&self) -> Joints {
        self.home
    }

    /// Whether `q` is inside the position limits (NaN is not).
    pub fn within_limits(&self, q: &Joints) -> bool {
        self.limits.contains(q)
    }

    /// The flange pose relative to the TCP (fixed): `flange_from_tcp`.
    pub fn flange_from_tcp(&self) -> Isometry3<f64> {
        self.flange_from_tcp
    }

    /// An upper bound of the distance between joint 1's origin and the TCP, m.
    pub fn max_reach_m(&self) -> f64 {
        self.max_reach_m
    }

    /// Forward kinematics of the flange: `base_from_flange`. Non-finite joints give a
    /// non-finite pose (no panic).
    pub fn fk_flange(&self, q: &Joints) -> Isometry3<f64> {
        let mut base_from_joint = Isometry3::identity();
        for (joint, &angle) in self.joints.iter().zip(q) {
            base_from_joint *= joint.parent_from_joint;
            base_from_joint.rotation *= rotation_about(&joint.axis, angle);
        }
        base_from_joint * self.joint7_from_flange
    }

    /// Forward kinematics of the TCP: `base_from_tcp`.
    pub fn fk(&self, q: &Joints) -> Isometry3<f64> {
        self.fk_flange(q) * self.flange_from_tcp
    }

    /// The geometric Jacobian of the TCP in the base frame (see [`Jacobian`]).
    pub fn jacobian(&self, q: &Joints) -> Jacobian {
        self.fk_and_jacobian(q).1
    }

    /// `base_from_tcp` and the TCP's geometric Jacobian in one pass.
    pub fn fk_and_jacobian(&self, q: &Joints) -> (Isometry3<f64>, Jacobian) {
        let mut axes_in_base = [Vector3::zeros(); DOF];
        let mut origins_in_base = [Vector3::zeros(); DOF];
        let mut base_from_joint = Isometry3::identity();
        for (i, (joint, &angle)) in self.joints.iter().zip(q).enumerate() {
            base_from_joint *= joint.parent_from_joint;
            axes_in_base[i] = base_from_joint.rotation * joint.axis.into_inner();
            origins_in_base[i] = base_from_joint.translation.vector;
            base_from_joint.rotation *= rotation_about(&joint.axis, angle);
        }
        let base_from_tcp = base_from_joint * self.joint7_from_flange * self.flange_from_tcp;
        let tcp_in_base = base_from_tcp.translation.vector;
        let mut jacobian = Jacobian::zeros();
        // A six-joint arm's seventh slot moves nothing: its column stays zero.
        for i in 0..self.dof {
            let linear = axes_in_base[i].cross(&(tcp_in_base - origins_in_base[i]));
            jacobian.fixed_view_mut::<3, 1>(0, i).copy_from(&linear);
            jacobian.fixed_view_mut::<3, 1>(3, i).copy_from(&axes_in_base[i]);
        }
        (base_from_tcp, jacobian)
    }

    /// Inverse kinematics of the TCP with the default [`IkOptions`]: joints inside the limits
    /// whose [`Robot::fk`] is within 1 um and 0.0006 deg of `base_from_tcp_target`, found from
    /// `seed` (use the current joints for the solution nearest to them).
    pub fn ik(&self, base_from_tcp_target: &Isometry3<f64>, seed: &Joints) -> Result<Joints, IkError> {
        self.ik_with(base_from_tcp_target, seed, &IkOptions::default()).map(|s| s.q)
    }

    /// Inverse kinematics with explicit options, returning the residual errors too.
    pub fn ik_with(&self, base_from_tcp_target: &Isometry3<f64>, seed: &Joints, options: &IkOptions) -> Result<IkSolution, IkError> {
        check_target(base_from_tcp_target)?;
        if let Some(index) = seed.iter().position(|v| !v.is_finite()) {
            return Err(IkError::NonFinite { what: "seed", index, value: seed[index] });
        }
        validate_options(options)?;

        let distance_m = (base_from_tcp_target.translation.vector - self.shoulder_in_base.coords).norm();
        let out_of_reach = distance_m > self.max_reach_m;
        // Out of reach: one attempt for the error figures, no restarts.
        let restarts = if out_of_reach { 0 } else { options.restarts };

        let mut rng = ChaCha8Rng::seed_from_u64(options.restart_seed);
        let mut best: Option<Attempt> = None;
        let mut iterations = 0;
        for attempt_index in 0..=restarts {
            let start = if attempt_index == 0 {
                *seed
            } else if attempt_index == 1 && self.home != *seed {
                self.home
            } else {
                self.perturbed_seed(seed, attempt_index, restarts, &mut rng)
            };
            let attempt = self.ik_attempt(base_from_tcp_target, &start, options);
            iterations += attempt.iterations;
            if attempt.converged {
                return Ok(IkSolution {
                    q: attempt.q,
                    position_error_m: attempt.position_error_m,
                    rotation_error_rad: attempt.rotation_error_rad,
                    iterations,
                    attempts: attempt_index + 1,
                });
            }
            if best.as_ref().is_none_or(|b| attempt.score() < b.score()) {
                best = Some(attempt);
            }
        }
        // `best` is always set: the loop runs at least once.
        let best = best.unwrap_or(Attempt {
            q: *seed,
            position_error_m: f64::INFINITY,
            rotation_error_rad: f64::INFINITY,
            iterations: 0,
            converged: false,
        });
        Err(IkError::Unreachable {
            position_error_m: best.position_error_m,
            rotation_error_deg: best.rotation_error_rad.to_degrees(),
            distance_from_shoulder_m: distance_m,
            max_reach_m: self.max_reach_m,
            attempts: restarts + 1,
            closest_q: best.q,
        })
    }

    /// Start of restart `attempt_index` (>= 1): the seed perturbed uniformly by a fraction of
    /// each joint range that grows with the attempt, the last third uniform over the range.
    fn perturbed_seed(&self, seed: &Joints, attempt_index: usize, restarts: usize, rng: &mut ChaCha8Rng) -> Joints {
        let fraction = (attempt_index as f64 / (restarts.max(1) as f64 * 2.0 / 3.0)).min(1.0);
        std::array::from_fn(|i| {
            let (lo, hi) = (self.limits.position_min[i], self.limits.position_max[i]);
            let u: f64 = rng.random_range(-1.0..=1.0);
            if fraction >= 1.0 { lo + 0.5 * (u + 1.0) * (hi - lo) } else { (seed[i] + u * fraction * (hi - lo)).clamp(lo, hi) }
        })
    }

    fn ik_attempt(&self, target: &Isometry3<f64>, start: &Joints, options: &IkOptions) -> Attempt {
        let limits = &self.limits;
        let mut q = limits.clamp(start);
        let mut best_score = f64::INFINITY;
        let mut since_improvement = 0;
        let mut result = Attempt { q, position_error_m: f64::INFINITY, rotation_error_rad: f64::INFINITY, iterations: 0, converged: false };
        for iteration in 0..=options.max_iterations {
            let (pose, jacobian) = self.fk_and_jacobian(&q);
            let mut error = pose_error(target, &pose);
            let position_error_m = error.fixed_rows::<3>(0).norm();
            let rotation_error_rad = error.fixed_rows::<3>(3).norm();
            result.iterations = iteration;
            if !(position_error_m.is_finite() && rotation_error_rad.is_finite()) {
                break;
            }
            let score = position_error_m + 0.1 * rotation_error_rad;
            if score < result.position_error_m + 0.1 * result.rotation_error_rad {
                result.q = q;
                result.position_error_m = position_error_m;
                result.rotation_error_rad = rotation_error_rad;
            }
            if position_error_m <= options.position_tolerance_m && rotation_error_rad <= options.rotation_tolerance_rad {
                result.converged = true;
                break;
            }
            if iteration == options.max_iterations {
                break;
            }
            // Give up on a local minimum: no 1 % improvement in 25 iterations.
            if score < 0.99 * best_score {
                best_score = score;
                since_improvement = 0;
            } else {
                since_improvement += 1;
                if since_improvement > 25 {
                    break;
                }
            }

            if position_error_m > options.max_step_m {
                error.fixed_rows_mut::<3>(0).scale_mut(options.max_step_m / position_error_m);
            }
            if rotation_error_rad > options.max_step_rad {
                error.fixed_rows_mut::<3>(3).scale_mut(options.max_step_rad / rotation_error_rad);
            }

            // Near the solution, finish with (almost) undamped Gauss-Newton steps and no
            // null-space motion, which converge quadratically; far from it, damp and pull.
            let closeness = (score / 0.01).min(1.0);
            let dq = self.constrained_step(&q, &jacobian, &error, options, closeness);
            for i in 0..DOF {
                q[i] = (q[i] + dq[i]).clamp(limits.position_min[i], limits.position_max[i]);
            }
        }
        result
    }

    /// One damped-least-squares step with the joints that sit at a limit and would be pushed
    /// out locked, plus the null-space pull toward home.
    fn constrained_step(
        &self,
        q: &Joints,
        jacobian: &Jacobian,
        error: &SVector<f64, 6>,
        options: &IkOptions,
        closeness: f64,
    ) -> SVector<f64, DOF> {
        let limits = &self.limits;
        let pull_gain = if closeness >= 0.1 { options.nullspace_gain * closeness } else { 0.0 };
        let mut locked: [bool; DOF] = std::array::from_fn(|i| i >= self.dof);
        let mut dq = SVector::<f64, DOF>::zeros();
        for _ in 0..=DOF {
            let mut jac = *jacobian;
            let mut pull = SVector::<f64, DOF>::zeros();
            for i in 0..DOF {
                if locked[i] {
                    jac.column_mut(i).fill(0.0);
                } else {
                    pull[i] = pull_gain * (self.home[i] - q[i]);
                }
            }
            dq = damped_step(&jac, error, &pull, options, closeness);
            let mut newly_locked = false;
            for i in 0..DOF {
                let at_min = q[i] <= limits.position_min[i] && dq[i] < 0.0;
                let at_max = q[i] >= limits.position_max[i] && dq[i] > 0.0;
                if !locked[i] && (at_min || at_max) {
                    locked[i] = true;
                    newly_locked = true;
                }
            }
            if !newly_locked {
                break;
            }
        }
        // Bound the joint step so one iteration cannot swing the arm around.
        let largest = dq.amax();
        if largest > 0.5 {
            dq *= 0.5 / largest;
        }
        dq
    }
}

/// The adaptively damped least-squares step for `error`, plus `pull` projected into the null
/// space of `jacobian`.
fn damped_step(
    jacobian: &Jacobian,
    error: &SVector<f64, 6>,
    pull: &SVector<f64, DOF>,
    options: &IkOptions,
    closeness: f64,
) -> SVector<f64, DOF> {
    // J^T is 7x6 and J J^T 6x6; the SVD of J (6x7) gives U (6x6), sigma (6) and V^T (6x7).
    let svd = jacobian.svd(true, true);
    let (Some(u), Some(v_t)) = (svd.u.as_ref(), svd.v_t.as_ref()) else {
        return SVector::zeros();
    };
    let epsilon = options.singular_threshold;
    let lambda_max_sq = options.max_damping * options.max_damping * closeness.max(1e-3);
    let mut dq = SVector::<f64, DOF>::zeros();
    let mut row_space_projector = SMatrix::<f64, DOF, DOF>::zeros();
    for k in 0..6 {
        let sigma = svd.singular_values[k];
        let damping_sq = if sigma < epsilon { lambda_max_sq * (1.0 - (sigma / epsilon).powi(2)) } else { 0.0 };
        let denominator = sigma * sigma + damping_sq;
        if denominator <= 0.0 {
            continue;
        }
        let v_k = v_t.row(k).transpose();
        let u_k = u.column(k);
        dq += v_k * (sigma / denominator * u_k.dot(error));
        if sigma > 1e-9 {
            row_space_projector += v_k * v_k.transpose();
        }
    }
    if pull.iter().any(|&p| p != 0.0) {
        dq += pull - row_space_projector * pull;
    }
    dq
}

fn check_target(target: &Isometry3<f64>) -> Result<(), IkError> {
    let t = target.translation.vector;
    if let Some(index) = t.iter().position(|v| !v.is_finite()) {
        return Err(IkError::NonFinite { what: "target pose translation", index, value: t[index] });
    }
    let r = target.rotation.coords;
    if let Some(index) = r.iter().position(|v| !v.is_finite()) {
        return Err(IkError::NonFinite { what: "target pose rotation", index, value: r[index] });
    }
    Ok(())
}

fn validate_options(options: &IkOptions) -> Result<(), IkError> {
    let positive = [
        ("position_tolerance_m", options.position_tolerance_m),
        ("rotation_tolerance_rad", options.rotation_tolerance_rad),
        ("max_step_m", options.max_step_m),
        ("max_step_rad", options.max_step_rad),
        ("singular_threshold", options.singular_threshold),
    ];
    for (name, value) in positive {
        if !(value.is_finite() && value > 0.0) {
            return Err(IkError::InvalidOptions(format!("{name} = {value}; must be finite and > 0")));
        }
    }
    for (name, value) in [("nullspace_gain", options.nullspace_gain), ("max_damping", options.max_damping)] {
        if !(value.is_finite() && value >= 0.0) {
            return Err(IkError::InvalidOptions(format!("{name} = {value}; must be finite and >= 0")));
        }
    }
    Ok(())
}

/// A pose from a position (m) and roll-pitch-yaw (rad, URDF convention: about fixed x, then y,
/// then z).
pub fn pose_from_xyz_rpy(xyz_m: [f64; 3], rpy_rad: [f64; 3]) -> Isometry3<f64> {
    Isometry3::from_parts(
        Translation3::new(xyz_m[0], xyz_m[1], xyz_m[2]),
        UnitQuaternion::from_euler_angles(rpy_rad[0], rpy_rad[1], rpy_rad[2]),
    )
}

/// Position error (m) and rotation error (rad) between two poses.
pub fn pose_distance(a: &Isometry3<f64>, b: &Isometry3<f64>) -> (f64, f64) {
    let position_m = (a.translation.vector - b.translation.vector).norm();
    let rotation_rad = a.rotation.angle_to(&b.rotation);
    (position_m, rotation_rad)
}
