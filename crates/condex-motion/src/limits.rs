//! The last step before the hardware: [`LimitEnforcer`].
//!
//! Every control period (1 kHz) the arm controller hands the enforcer the joint position it
//! wants to command; the enforcer returns the position it may command. Relative to its
//! previous output, and per joint:
//!
//! - the position stays inside `[position_min + margin, position_max - margin]`;
//! - the velocity `(q - q_last) / dt` stays within the velocity limit;
//! - the acceleration `(v - v_last) / dt` stays within the acceleration limit;
//! - the joint never gets into a state from which it cannot stop before a position bound:
//!   with the velocity `v` of this step it must still be able to brake at the acceleration
//!   limit `a` within the remaining room, `v * dt + v^2 / (2 a) <= room`, so the largest
//!   velocity toward a bound is `v_brake(room) = sqrt((a dt)^2 + 2 a room) - a dt` (the
//!   continuous braking distance over-estimates the discrete one, so this is conservative).
//!   Braking at full deceleration from a state that satisfies this always satisfies it again,
//!   so the constraints stay feasible step after step.
//!
//! A command within these bounds passes through unchanged (the output is bit-for-bit the
//! command): a feasible trajectory is never altered. A command outside them is not simply
//! clipped, which would make the joint overshoot a jump and oscillate around it: the joint
//! heads for the command as fast as it can while still being able to stop *relative to it*
//! (the same braking rule, in the frame moving with the command's own velocity
//! `(command - previous command) / dt`), and it resumes passing commands through only when it
//! has caught up, i.e. when the command is feasible and its velocity is within one period's
//! acceleration of the command's velocity. A large jump is therefore followed without
//! overshoot, and a command that ran ahead of the limits is caught up with and then tracked.
//! Joints are limited independently: a clamped command does not keep its Cartesian path (this
//! is a safety net; planners should not rely on it).
//!
//! A command with any NaN or infinity is never passed on: the whole arm decelerates instead
//! ([`LimitEnforcer::stop_step`]) and the result says so. [`LimitEnforcer::stop_step`] is also
//! the watchdog's controlled stop: it brakes every joint at its acceleration limit until rest.
//!
//! If the enforcer starts from a state that already breaks a bound (a measured position inside
//! the margin, a velocity above the limit), it brakes at the acceleration limit and moves back
//! inside without jumps; the position bound can then only be exceeded as far as braking from
//! that start requires.
//!
//! [`LimitEnforcer::enforce`] and [`LimitEnforcer::stop_step`] do not allocate, lock or log.

use crate::kinematics::JointLimits;
use crate::trajectory::JointSample;
use crate::{DOF, Joints, MotionError, ensure_finite};

/// The output of one [`LimitEnforcer::enforce`] step.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Enforced {
    /// The joint position to command, rad.
    pub q: Joints,
    /// Whether the command was changed (clamped, or replaced by a stop step).
    pub clamped: bool,
    /// Whether the command held NaN or infinity (the output is then a stop step).
    pub non_finite_input: bool,
}

/// Keeps joint position commands inside position, velocity and acceleration limits (see the
/// [module documentation](self)).
#[derive(Debug, Clone, PartialEq)]
pub struct LimitEnforcer {
    /// Lower position bound (limit plus margin), rad.
    position_min: Joints,
    /// Upper position bound (limit minus margin), rad.
    position_max: Joints,
    velocity: Joints,
    acceleration: Joints,
    dt_s: f64,
    /// The previous output, with the velocity and acceleration it realized.
    last: JointSample,
    /// The previous finite command, for the command's velocity; `None` after a stop step (a
    /// controlled stop or a non-finite command), when the next command is assumed to hold.
    previous_command: Option<Joints>,
}

impl LimitEnforcer {
    /// An enforcer for an arm at rest at `measured_q`, keeping outputs `position_margin_rad`
    /// inside the position limits, for commands every `dt_s` seconds.
    pub fn new(limits: &JointLimits, dt_s: f64, position_margin_rad: f64, measured_q: &Joints) -> Result<Self, MotionError> {
        Self::with_state(limits, dt_s, position_margin_rad, &JointSample::at_rest(*measured_q))
    }

    /// An enforcer for an arm in `state` (position and velocity; its acceleration is unused).
    pub fn with_state(limits: &JointLimits, dt_s: f64, position_margin_rad: f64, state: &JointSample) -> Result<Self, MotionError> {
        let invalid = |what: &str, message: String| MotionError::InvalidInput { what: what.to_owned(), message };
        if !(dt_s.is_finite() && dt_s > 0.0 && dt_s <= 0.1) {
            return Err(invalid("dt_s", format!("{dt_s} s must be in (0, 0.1]")));
        }
        if !(position_margin_rad.is_finite() && position_margin_rad >= 0.0) {
            return Err(invalid("position_margin_rad", format!("{position_margin_rad} must be finite and >= 0")));
        }
        let mut position_min = [0.0; DOF];
        let mut position_max = [0.0; DOF];
        for j in 0..DOF {
            let (lo, hi) = (limits.position_min[j], limits.position_max[j]);
            if !(lo.is_finite() && hi.is_finite() && hi - lo > 2.0 * position_margin_rad) {
                return Err(invalid(
                    "limits",
                    format!("joint {} range [{lo}, {hi}] must be finite and wider than twice the margin {position_margin_rad}", j + 1),
                ));
            }
            for (name, value) in [("velocity", limits.velocity[j]), ("acceleration", limits.acceleration[j])] {
                if !(value.is_finite() && value > 0.0) {
                    return Err(invalid("limits", format!("joint {} {name} limit {value} must be finite and > 0", j + 1)));
                }
            }
            position_min[j] = lo + position_margin_rad;
            position_max[j] = hi - position_margin_rad;
        }
        ensure_finite("state position", &state.q)?;
        ensure_finite("state velocity", &state.dq)?;
        Ok(LimitEnforcer {
            position_min,
            position_max,
            velocity: limits.velocity,
            acceleration: limits.acceleration,
            dt_s,
            last: JointSample { q: state.q, dq: state.dq, ddq: [0.0; DOF] },
            // As if the arm had been commanded to where it is: the first command's velocity is
            // then the one it asks for, so a feasible first command passes (also when moving).
            previous_command: Some(state.q),
        })
    }

    /// Restarts from the arm at rest at `measured_q` (e.g. after the robot recovered from an
    /// error). A non-finite position is refused and leaves the enforcer as it was.
    pub fn reset(&mut self, measured_q: &Joints) -> Result<(), MotionError> {
        ensure_finite("measured_q", measured_q)?;
        self.last = JointSample::at_rest(*measured_q);
        self.previous_command = Some(*measured_q);
        Ok(())
    }

    /// The previous output with its realized velocity and acceleration.
    pub fn last(&self) -> &JointSample {
        &self.last
    }

    /// The enforced position bounds (limits with the margin), rad.
    pub fn position_bounds(&self) -> (&Joints, &Joints) {
        (&self.position_min, &self.position_max)
    }

    /// The control period, s.
    pub fn dt_s(&self) -> f64 {
        self.dt_s
    }

    /// Whether the previous output left every joint at rest.
    pub fn is_at_rest(&self) -> bool {
        self.last.dq.iter().all(|&v| v == 0.0)
    }

    /// The position to command next for `commanded_q` (see the [module documentation](self)).
    pub fn enforce(&mut self, commanded_q: &Joints) -> Enforced {
        if commanded_q.iter().any(|v| !v.is_finite()) {
            let q = self.stop_step();
            return Enforced { q, clamped: true, non_finite_input: true };
        }
        let mut velocity = [0.0; DOF];
        let mut clamped = false;
        for j in 0..DOF {
            // Unknown command velocity (after a stop step): assume the command holds still.
            let command_velocity = self.previous_command.map_or(0.0, |p| (commanded_q[j] - p[j]) / self.dt_s);
            let (v, joint_clamped) = self.joint_velocity(j, Some((commanded_q[j], command_velocity)));
            velocity[j] = v;
            clamped |= joint_clamped;
        }
        self.previous_command = Some(*commanded_q);
        let q = self.apply(&velocity, commanded_q);
        Enforced { q, clamped, non_finite_input: false }
    }

    /// One step of a controlled stop: every joint decelerates at its acceleration limit (never
    /// past a position bound) toward rest. Once at rest, it stays there.
    pub fn stop_step(&mut self) -> Joints {
        let mut velocity = [0.0; DOF];
        for (j, v) in velocity.iter_mut().enumerate() {
            *v = self.joint_velocity(j, None).0;
        }
        let hold = self.last.q;
        self.previous_command = None;
        self.apply(&velocity, &hold)
    }

    /// The velocity joint `j` gets this step, toward `commanded` = (position, the command's
    /// velocity) or, for `None`, toward rest; and whether it differs from the commanded one.
    fn joint_velocity(&self, j: usize, commanded: Option<(f64, f64)>) -> (f64, bool) {
        let dt = self.dt_s;
        let q = self.last.q[j];
        let v_last = self.last.dq[j];
        let a = self.acceleration[j];
        let v_max = self.velocity[j];
        let dv = a * dt;

        // Velocity and acceleration bounds.
        let mut hi = v_max.min(v_last + dv);
        let mut lo = (-v_max).max(v_last - dv);
        // Position bounds with braking room. Outside a bound: do not move further out.
        let room_up = self.position_max[j] - q;
        hi = hi.min(if room_up > 0.0 { brake_velocity(room_up, a, dt) } else { 0.0 });
        let room_down = q - self.position_min[j];
        lo = lo.max(if room_down > 0.0 { -brake_velocity(room_down, a, dt) } else { 0.0 });

        if lo > hi {
            // Only reachable from a start state that already breaks a bound (or by rounding at
            // one): brake as hard as the acceleration limit allows.
            return ((0.0f64).clamp(v_last - dv, v_last + dv), true);
        }
        match commanded {
            None => ((0.0f64).clamp(lo, hi), true),
            Some((target, command_velocity)) => {
                let v_wanted = (target - q) / dt;
                // Feasible, and moving with the command (so following it next period is too).
                if v_wanted >= lo && v_wanted <= hi && (v_wanted - command_velocity).abs() <= dv {
                    return (v_wanted, false);
                }
                // Catch up: in the frame moving with the command, `remaining` is the error left
                // after moving at the command's velocity this period; approach it as fast as
                // still allows stopping on it.
                let command_velocity = command_velocity.clamp(-v_max, v_max);
                let remaining = target - q - command_velocity * dt;
                let v_toward = command_velocity + remaining.signum() * brake_velocity(remaining.abs(), a, dt);
                if v_toward.is_nan() {
                    // Cannot happen for finite commands; never let it reach the output.
                    return ((0.0f64).clamp(lo, hi), true);
                }
                (v_toward.clamp(lo, hi), true)
            }
        }
    }

    /// Moves by `velocity` for one period and records the realized state. Joints whose
    /// velocity is exactly the commanded one land exactly on `commanded` (no rounding).
    fn apply(&mut self, velocity: &Joints, commanded: &Joints) -> Joints {
        let dt = self.dt_s;
        let mut q_next = [0.0; DOF];
        for j in 0..DOF {
            let q = self.last.q[j];
            let v_wanted = (commanded[j] - q) / dt;
            let mut next = if velocity[j] == v_wanted {
                commanded[j]
            } else if velocity[j] == 0.0 {
                q
            } else {
                q + velocity[j] * dt
            };
            // Rounding must not carry a joint that was inside a bound across it.
            if q <= self.position_max[j] && next > self.position_max[j] {
                next = self.position_max[j];
            }
            if q >= self.position_min[j] && next < self.position_min[j] {
                next = self.position_min[j];
            }
            q_next[j] = next;
            let v_realized = (next - q) / dt;
            self.last.ddq[j] = (v_realized - self.last.dq[j]) / dt;
            self.last.dq[j] = v_realized;
            self.last.q[j] = next;
        }
        q_next
    }
}

/// The largest velocity `v >= 0` with `v * dt + v^2 / (2 a) <= room`: moving at it for one
/// period still leaves room to brake at `a`. Written to avoid cancellation for small `room`.
/// Returns infinity for a room so large that the formula would overflow (a huge finite command).
fn brake_velocity(room: f64, a: f64, dt: f64) -> f64 {
    let adt = a * dt;
    let two_a_room = 2.0 * a * room;
    if !two_a_room.is_finite() {
        return f64::INFINITY;
    }
    two_a_room / ((adt * adt + two_a_room).sqrt() + adt)
}
