//! The grasp trial's protocol, the same on every physics engine: the grasp frame, the
//! top-down approach check, when the fingers count as closed, the palm's lift-hold-shake
//! path and the success rule. An engine only steps its own world and reports poses.
//!
//! The rule's step counts are counts of `physics.rate_hz` steps (rapier's rate); an engine
//! at another step size applies them as the same durations, and rapier applies exactly the
//! counts it always did, at any rate.

use crate::config::SimConfig;
use crate::object::ObjectModel;
use crate::physics::{TABLE_HALF_M, part_shape};
use crate::physics::{TrialResult, to_pose};
use condex_grasp::{GripperConfig, WorldGrasp};
use nalgebra::{Isometry3, Matrix3, Rotation3, UnitQuaternion, Vector3};
use rapier3d::parry::shape::{Cuboid, Shape, SharedShape};
use rapier3d::prelude::Pose;

/// `count` steps of `rule_dt_s` (the config's `physics.rate_hz`) as steps of `dt_s`, at
/// least one; exactly `count` when the two steps are one.
fn steps_at(count: u32, rule_dt_s: f64, dt_s: f64) -> u32 {
    if rule_dt_s == dt_s { count } else { ((count as f64 * rule_dt_s / dt_s).round() as u32).max(1) }
}

/// How near a finger must be to the object at the end to count as touching it, m, for an
/// engine that measures distance: rapier's reach for an active contact (its prediction
/// distance, 0.02 at a length unit of 1 m), which rapier's trial has always judged by. An
/// approximation of rapier's rule, whose reach is at least this: it also keeps contacts it
/// recycles (up to 5 cm of drift) or predicts from the velocity.
pub const TOUCH_DISTANCE_M: f64 = 0.02;

/// One grasp's geometry: where the hand goes and how wide it opens.
#[derive(Clone, Debug)]
pub struct GraspFrame {
    /// x = the closing axis, z = up, origin at the fingertip center.
    pub world_from_grasp: Isometry3<f64>,
    pub x_axis: Vector3<f64>,
    pub y_axis: Vector3<f64>,
    /// The open gripper's inner width, m.
    pub opening_m: f64,
    /// Each finger center's distance from the grasp axis when open, m.
    pub finger_offset_m: f64,
    /// The palm center's height above the fingertips, m.
    pub palm_z_m: f64,
    /// The palm's pose when the fingers close.
    pub world_from_palm: Isometry3<f64>,
}

impl GraspFrame {
    pub fn new(g: &GripperConfig, grasp: &WorldGrasp) -> Self {
        let x_axis = grasp.axis_in_world.into_inner();
        let y_axis = Vector3::z().cross(&x_axis);
        let rotation =
            UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(Matrix3::from_columns(&[x_axis, y_axis, Vector3::z()])));
        let world_from_grasp = Isometry3::from_parts(grasp.center_in_world.coords.into(), rotation);
        let opening_m = g.approach_opening_m(grasp.width_m);
        let half_t = g.finger_thickness_m / 2.0;
        let palm_z_m = g.finger_length_m + g.palm_extents_m[2] / 2.0;
        Self {
            world_from_palm: world_from_grasp * Isometry3::translation(0.0, 0.0, palm_z_m),
            world_from_grasp,
            x_axis,
            y_axis,
            opening_m,
            finger_offset_m: opening_m / 2.0 + half_t,
            palm_z_m,
        }
    }

    /// Whether the open fingers and the palm, swept straight down from far above to the
    /// grasp, would touch any of `obstacles` (world poses and shapes: the object's parts
    /// and the table). A grasp below the table top always collides.
    pub fn approach_collides(&self, g: &GripperConfig, grasp: &WorldGrasp, obstacles: &[(Pose, &dyn Shape)]) -> bool {
        if grasp.center_in_world.z < 0.0 {
            return true;
        }
        let half_t = g.finger_thickness_m / 2.0;
        let sweep_half = 0.5;
        let finger_sweep = Cuboid::new(rapier3d::math::Vector::new(half_t as f32, (g.pad_width_m / 2.0) as f32, sweep_half as f32));
        let palm_sweep = Cuboid::new(rapier3d::math::Vector::new(
            (g.palm_extents_m[0] / 2.0) as f32,
            (g.palm_extents_m[1] / 2.0) as f32,
            sweep_half as f32,
        ));
        let finger = |sign: f64| self.world_from_grasp * Isometry3::translation(sign * self.finger_offset_m, 0.0, sweep_half);
        let sweeps: [(&dyn Shape, Isometry3<f64>); 3] = [
            (&finger_sweep, finger(-1.0)),
            (&finger_sweep, finger(1.0)),
            (&palm_sweep, self.world_from_grasp * Isometry3::translation(0.0, 0.0, g.finger_length_m + sweep_half)),
        ];
        sweeps.iter().any(|(shape, pose)| {
            let pose = to_pose(pose);
            obstacles.iter().any(|(at, other)| {
                rapier3d::parry::query::intersection_test(&pose, *shape, at, *other).map(|i| i.intersecting).unwrap_or(true)
            })
        })
    }
}

/// The approach check's obstacles for `object` at `world_from_object`: its parts (the
/// shapes rapier simulates) and the table.
pub fn obstacles(object: &ObjectModel, world_from_object: &Isometry3<f64>) -> Vec<(Pose, SharedShape)> {
    object
        .parts
        .iter()
        .map(|p| (to_pose(&(world_from_object * p.object_from_part)), part_shape(&p.shape)))
        .chain([(
            to_pose(&Isometry3::translation(0.0, 0.0, -0.025)),
            SharedShape::new(Cuboid::new(rapier3d::math::Vector::new(TABLE_HALF_M, TABLE_HALF_M, 0.025))),
        )])
        .collect()
}

/// [`obstacles`] as [`GraspFrame::approach_collides`] takes them.
pub fn obstacle_refs(obstacles: &[(Pose, SharedShape)]) -> Vec<(Pose, &dyn Shape)> {
    obstacles.iter().map(|(p, s)| (*p, s.as_ref())).collect()
}

/// When the closing fingers count as stopped: after a short start, both slower than
/// 3 mm/s for a few steps in a row.
pub struct CloseWatch {
    start_steps: u32,
    still_steps: u32,
    still: u32,
}

impl CloseWatch {
    /// The watch of an engine stepping `dt_s` under `config`'s rule.
    pub fn new(config: &SimConfig, dt_s: f64) -> Self {
        let rule = config.dt_s();
        Self { start_steps: steps_at(5, rule, dt_s), still_steps: steps_at(4, rule, dt_s), still: 0 }
    }

    /// Step `k` (from 0) saw the fingers' fastest speed along the closing axis; true when
    /// the closing is over.
    pub fn stopped(&mut self, k: u32, finger_speed_m_s: f64) -> bool {
        if k > self.start_steps && finger_speed_m_s < 0.003 {
            self.still += 1;
            self.still >= self.still_steps
        } else {
            self.still = 0;
            false
        }
    }
}

/// The fingertips' gap below which the fingers closed on nothing, m.
pub const MISSED_GAP_M: f64 = 0.002;

/// The lift, hold and shake: the palm's path and the checks along it.
pub struct LiftRule {
    lift_steps: u32,
    hold_steps: u32,
    shake_steps: u32,
    check_every: u32,
    dt_s: f64,
    lift_height_m: f64,
    shake_amplitude_m: f64,
    shake_frequency_hz: f64,
    max_tilt_rad: f64,
    rest_z_m: f64,
    palm_from_object0: UnitQuaternion<f64>,
}

impl LiftRule {
    /// The rule for an object resting at height `rest_z_m` that the hand holds at
    /// `palm_from_object` when the fingers have closed.
    pub fn new(config: &SimConfig, dt_s: f64, rest_z_m: f64, palm_from_object: &Isometry3<f64>) -> Self {
        let t = &config.trial;
        Self {
            lift_steps: (t.lift_time_s / dt_s).ceil() as u32,
            hold_steps: (t.hold_time_s / dt_s).ceil() as u32,
            shake_steps: (t.shake_time_s / dt_s).ceil() as u32,
            check_every: steps_at(8, config.dt_s(), dt_s),
            dt_s,
            lift_height_m: t.lift_height_m,
            shake_amplitude_m: t.shake_amplitude_m,
            shake_frequency_hz: t.shake_frequency_hz,
            max_tilt_rad: t.max_tilt_deg.to_radians(),
            rest_z_m,
            palm_from_object0: palm_from_object.rotation,
        }
    }

    /// Steps of the whole path.
    pub fn steps(&self) -> u32 {
        self.lift_steps + self.hold_steps + self.shake_steps
    }

    fn smooth(&self, k: u32) -> f64 {
        let lift_s = (k as f64 / self.lift_steps as f64).min(1.0);
        lift_s * lift_s * (3.0 - 2.0 * lift_s)
    }

    /// The palm's pose at step `k` (1..=steps), from its pose at the close.
    pub fn palm_target(&self, k: u32, frame: &GraspFrame) -> Isometry3<f64> {
        let shake_t = k.saturating_sub(self.lift_steps + self.hold_steps) as f64 * self.dt_s;
        let shake = self.shake_amplitude_m * (std::f64::consts::TAU * self.shake_frequency_hz * shake_t).sin();
        Isometry3::translation(0.0, 0.0, self.lift_height_m * self.smooth(k))
            * Isometry3::from_parts((frame.y_axis * shake).into(), UnitQuaternion::identity())
            * frame.world_from_palm
    }

    /// After step `k`'s physics: the failure it shows, if it is a checking step. The object
    /// fails by swinging more than `trial.max_tilt_deg` in the hand, or by falling behind
    /// the lift (less than a quarter of it, past its first half).
    pub fn check(&self, k: u32, world_from_palm: &Isometry3<f64>, world_from_object: &Isometry3<f64>) -> Option<TrialResult> {
        if !(k.is_multiple_of(self.check_every) || k == self.steps()) {
            return None;
        }
        let rel = world_from_palm.inverse() * world_from_object;
        let tilt = (rel.rotation * self.palm_from_object0.inverse()).angle();
        if tilt > self.max_tilt_rad {
            return Some(TrialResult::Tilted);
        }
        let lifted_by = world_from_object.translation.z - self.rest_z_m;
        if k > self.lift_steps / 2 && lifted_by < 0.25 * self.lift_height_m * self.smooth(k) {
            return Some(TrialResult::Dropped);
        }
        None
    }

    /// The end of the path: a success when both fingers still touch the object (within
    /// [`TOUCH_DISTANCE_M`]) and it is at least half the lift above where it rested.
    pub fn judge(&self, both_fingers_touch: bool, object_z_m: f64) -> TrialResult {
        if !both_fingers_touch || object_z_m - self.rest_z_m < 0.5 * self.lift_height_m {
            TrialResult::Dropped
        } else {
            TrialResult::Success
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn step_counts_are_exact_at_the_rules_rate_and_durations_at_another() {
        let rule = 1.0 / 240.0;
        assert_eq!(steps_at(5, rule, rule), 5);
        let rule_480 = 1.0 / 480.0;
        assert_eq!(steps_at(8, rule_480, rule_480), 8, "a rapier world at 480 Hz keeps its counts");
        // 8 steps at 240 Hz are 33.3 ms: 33 steps of 1 ms.
        assert_eq!(steps_at(8, rule, 0.001), 33);
        assert_eq!(steps_at(1, rule, 0.1), 1, "at least one step");
    }
}
