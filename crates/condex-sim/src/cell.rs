//! The live cell world for the simulated hardware (`sim-hw`): the same table, object physics
//! and parallel-jaw gripper as the grasp trials, but stepped in real time with the gripper's
//! palm following the arm's TCP pose (forward kinematics of the commanded joints) and the
//! fingers driven by gripper commands instead of a scripted trial.
//!
//! Frames: world = the table frame (z up, table top at z = 0). The TCP frame is the Franka
//! Hand's: z out of the flange (down for a top-down grasp), y the fingers' closing direction,
//! origin at the fingertip center.

use crate::config::SimConfig;
use crate::object::ObjectModel;
use crate::physics::{
    ContactRecycling, FingerDrive, Hand, TABLE_HALF_M, WorldState, add_object, add_table, build_hand, integration_parameters, to_iso,
    to_pose,
};
use crate::render::Mesh;
use nalgebra::{Isometry3, Matrix3, Rotation3, UnitQuaternion, Vector3};
use rapier3d::prelude::*;

/// What the fingers are asked to do.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum FingerTarget {
    /// Move to an opening (m) at a speed (m/s).
    Move { width_m: f64, speed_m_s: f64 },
    /// Close at a speed until they squeeze with a force (N).
    Grasp { speed_m_s: f64, force_n: f64 },
    /// Hold where they are.
    Stop,
}

/// The gripper as its sensors report it.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct FingerReading {
    pub width_m: f64,
    pub force_n: f64,
    pub moving: bool,
    /// A grasp stopped on something: the fingers stalled before closing.
    pub object_detected: bool,
    /// The most the held object has turned relative to the hand since the fingers stopped on
    /// it, rad (0 when nothing is held): what the grasp trial compares with
    /// `trial.max_tilt_deg`. A real hand senses it with tactile pads or a wrist camera.
    pub in_hand_rotation_rad: f64,
}

struct CellObject {
    model: ObjectModel,
    body: RigidBodyHandle,
}

/// The table, one object and the gripper, stepped at `dt_s`.
pub struct CellWorld {
    config: SimConfig,
    params: IntegrationParameters,
    pipeline: PhysicsPipeline,
    state: WorldState,
    object: Option<CellObject>,
    palm: RigidBodyHandle,
    fingers: [RigidBodyHandle; 2],
    joints: [ImpulseJointHandle; 2],
    target: FingerTarget,
    /// The position motors' current set point (finger center offset from the axis), m.
    finger_setpoint_m: f64,
    stalled_steps: u32,
    world_from_tcp: Isometry3<f64>,
    /// The object's orientation in the palm frame when the fingers stopped on it.
    palm_from_object_at_hold: Option<UnitQuaternion<f64>>,
    in_hand_rotation_rad: f64,
}

/// TCP frame -> the trial's grasp frame (x = closing axis, z = up).
fn tcp_from_grasp() -> Isometry3<f64> {
    let r = Rotation3::from_matrix_unchecked(Matrix3::from_columns(&[Vector3::y(), Vector3::x(), -Vector3::z()]));
    Isometry3::from_parts(Default::default(), UnitQuaternion::from_rotation_matrix(&r))
}

impl CellWorld {
    /// A world with the table and an open gripper at `world_from_tcp`, no object yet.
    pub fn new(config: &SimConfig, dt_s: f64, world_from_tcp: &Isometry3<f64>) -> Self {
        let params = integration_parameters(config, dt_s, ContactRecycling::Off);
        let mut state = WorldState::new();
        add_table(&mut state, config.physics.table_friction);
        let g = &config.gripper;
        let open_m = g.max_opening_m / 2.0 + g.finger_thickness_m / 2.0;
        let drive = FingerDrive::Hold { offset_m: open_m, max_force_n: g.max_force_n };
        let Hand { palm, fingers, joints, .. } = build_hand(&mut state, g, &(world_from_tcp * tcp_from_grasp()), open_m, drive);
        Self {
            config: config.clone(),
            params,
            pipeline: PhysicsPipeline::new(),
            state,
            object: None,
            palm,
            fingers,
            joints,
            target: FingerTarget::Move { width_m: g.max_opening_m, speed_m_s: 0.1 },
            finger_setpoint_m: open_m,
            stalled_steps: 0,
            world_from_tcp: *world_from_tcp,
            palm_from_object_at_hold: None,
            in_hand_rotation_rad: 0.0,
        }
    }

    /// Replaces the object on the table: placed at `world_from_object` and settled (the
    /// gripper should be away from the table).
    pub fn set_object(&mut self, model: &ObjectModel, world_from_object: &Isometry3<f64>) {
        self.remove_object();
        let (body, _) = add_object(&mut self.state, model, world_from_object);
        self.object = Some(CellObject { model: model.clone(), body });
        let tcp = self.world_from_tcp;
        for _ in 0..self.config.physics.settle_max_steps {
            self.step(&tcp);
        }
    }

    pub fn remove_object(&mut self) {
        self.palm_from_object_at_hold = None;
        self.in_hand_rotation_rad = 0.0;
        if let Some(o) = self.object.take() {
            let s = &mut self.state;
            s.bodies.remove(
                o.body,
                &mut s.islands,
                &mut s.colliders,
                &mut s.impulse_joints,
                &mut s.multibody_joints,
                &mut SoftBodySet::default(),
                true,
            );
        }
    }

    pub fn object_model(&self) -> Option<&ObjectModel> {
        self.object.as_ref().map(|o| &o.model)
    }

    /// The object's pose now.
    pub fn world_from_object(&self) -> Option<Isometry3<f64>> {
        self.object.as_ref().map(|o| to_iso(self.state.bodies[o.body].position()))
    }

    /// True when the object lies off the table (fell, or was dropped outside it).
    pub fn object_off_table(&self) -> bool {
        self.world_from_object().is_some_and(|p| {
            let t = p.translation.vector;
            t.z < -0.05 || t.x.abs() > TABLE_HALF_M as f64 || t.y.abs() > TABLE_HALF_M as f64
        })
    }

    /// The object's mesh in the world, for the depth camera.
    pub fn object_mesh_in_world(&self) -> Option<Mesh> {
        let o = self.object.as_ref()?;
        Some(Mesh::of_object(&o.model).transformed(&to_iso(self.state.bodies[o.body].position())))
    }

    pub fn set_finger_target(&mut self, target: FingerTarget) {
        if target != self.target {
            self.stalled_steps = 0;
            self.palm_from_object_at_hold = None;
            self.in_hand_rotation_rad = 0.0;
        }
        self.target = target;
    }

    fn finger_offsets_m(&self) -> [f64; 2] {
        let palm = to_iso(self.state.bodies[self.palm].position());
        self.fingers.map(|f| {
            let p = palm.inverse() * to_iso(self.state.bodies[f].position());
            p.translation.vector.x.abs()
        })
    }

    /// The gripper's sensors.
    pub fn fingers(&self) -> FingerReading {
        let half_t = self.config.gripper.finger_thickness_m / 2.0;
        let [a, b] = self.finger_offsets_m();
        let width_m = (a + b - 2.0 * half_t).max(0.0);
        let speed = self
            .fingers
            .iter()
            .map(|&f| {
                let palm_v = self.state.bodies[self.palm].linvel();
                (self.state.bodies[f].linvel() - palm_v).length() as f64
            })
            .fold(0.0, f64::max);
        let stalled = self.stalled_steps >= 20;
        let (force_n, object_detected) = match self.target {
            FingerTarget::Grasp { force_n, .. } if stalled && width_m > 0.002 => (force_n, true),
            _ => (0.0, false),
        };
        let in_hand_rotation_rad = if object_detected { self.in_hand_rotation_rad } else { 0.0 };
        FingerReading { width_m, force_n, moving: speed > 0.003 && !stalled, object_detected, in_hand_rotation_rad }
    }

    /// Follows the held object's orientation in the hand: the reference is taken when a grasp
    /// first detects the object, and the largest turn since is kept until the fingers get
    /// another target (`set_finger_target` forgets both).
    fn track_in_hand_rotation(&mut self) {
        let Some(o) = self.object.as_ref().filter(|_| self.fingers().object_detected) else {
            return;
        };
        let palm = to_iso(self.state.bodies[self.palm].position()).rotation;
        let palm_from_object = palm.inverse() * to_iso(self.state.bodies[o.body].position()).rotation;
        let at_hold = *self.palm_from_object_at_hold.get_or_insert(palm_from_object);
        let turned = (palm_from_object * at_hold.inverse()).angle();
        self.in_hand_rotation_rad = self.in_hand_rotation_rad.max(turned);
    }

    /// One physics step with the palm moved to `world_from_tcp`.
    pub fn step(&mut self, world_from_tcp: &Isometry3<f64>) {
        let g = &self.config.gripper;
        let dt = self.params.dt as f64;
        let half_t = g.finger_thickness_m / 2.0;
        let palm_z = g.finger_length_m + g.palm_extents_m[2] / 2.0;
        self.world_from_tcp = *world_from_tcp;
        let world_from_palm = world_from_tcp * tcp_from_grasp() * Isometry3::translation(0.0, 0.0, palm_z);
        self.state.bodies[self.palm].set_next_kinematic_position(to_pose(&world_from_palm));
        let offsets = self.finger_offsets_m();
        match self.target {
            FingerTarget::Move { width_m, speed_m_s } => {
                let goal = (width_m.clamp(0.0, g.max_opening_m)) / 2.0 + half_t;
                let step = speed_m_s.max(1e-4) / 2.0 * dt;
                self.finger_setpoint_m += (goal - self.finger_setpoint_m).clamp(-step, step);
                for &j in &self.joints {
                    if let Some(joint) = self.state.impulse_joints.get_mut(j, true) {
                        joint.data.set_motor_model(JointAxis::LinX, MotorModel::ForceBased);
                        joint.data.set_motor_position(JointAxis::LinX, self.finger_setpoint_m as f32, 4000.0, 200.0);
                        joint.data.set_motor_max_force(JointAxis::LinX, g.max_force_n as f32);
                    }
                }
            }
            FingerTarget::Grasp { speed_m_s, force_n } => {
                for &j in &self.joints {
                    if let Some(joint) = self.state.impulse_joints.get_mut(j, true) {
                        joint.data.set_motor_velocity(JointAxis::LinX, -(speed_m_s as f32), 200.0);
                        joint.data.set_motor_max_force(JointAxis::LinX, force_n.min(g.max_force_n) as f32);
                    }
                }
                self.finger_setpoint_m = (offsets[0] + offsets[1]) / 2.0;
            }
            FingerTarget::Stop => {
                let hold = (offsets[0] + offsets[1]) / 2.0;
                for &j in &self.joints {
                    if let Some(joint) = self.state.impulse_joints.get_mut(j, true) {
                        joint.data.set_motor_position(JointAxis::LinX, hold as f32, 4000.0, 200.0);
                    }
                }
                self.finger_setpoint_m = hold;
            }
        }
        self.state.step(&mut self.pipeline, &self.params);
        let after = self.finger_offsets_m();
        let moved = (after[0] - offsets[0]).abs().max((after[1] - offsets[1]).abs());
        if moved < 0.003 * dt {
            self.stalled_steps = self.stalled_steps.saturating_add(1);
        } else {
            self.stalled_steps = 0;
        }
        self.track_in_hand_rotation();
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::object::{Part, PartShape};

    fn cube(edge: f64) -> ObjectModel {
        let h = edge / 2.0;
        ObjectModel {
            name: "cube".into(),
            dataset: crate::DatasetKind::Letters,
            category: "test".into(),
            instance: 0,
            seed: 1,
            parts: vec![Part {
                name: "c".into(),
                shape: PartShape::Box { half_extents_m: [h, h, h] },
                object_from_part: Isometry3::translation(0.0, 0.0, h),
                density_kg_m3: 500.0,
                friction: 0.8,
            }],
        }
    }

    fn down_at(x: f64, y: f64, z: f64) -> Isometry3<f64> {
        Isometry3::from_parts(
            nalgebra::Translation3::new(x, y, z),
            UnitQuaternion::from_axis_angle(&Vector3::x_axis(), std::f64::consts::PI),
        )
    }

    #[test]
    fn the_gripper_follows_the_tcp_and_lifts_a_cube() {
        let config = SimConfig::default();
        let mut world = CellWorld::new(&config, 0.001, &down_at(0.0, 0.0, 0.3));
        world.set_object(&cube(0.03), &Isometry3::identity());
        // Down to the cube's middle, close, lift 10 cm.
        for k in 0..=300 {
            world.step(&down_at(0.0, 0.0, 0.3 - (0.3 - 0.015) * k as f64 / 300.0));
        }
        world.set_finger_target(FingerTarget::Grasp { speed_m_s: 0.1, force_n: 40.0 });
        for _ in 0..400 {
            world.step(&down_at(0.0, 0.0, 0.015));
        }
        let held = world.fingers();
        assert!((held.width_m - 0.03).abs() < 0.002, "closed on the cube: {held:?}");
        assert!(held.object_detected && held.force_n > 0.0);
        for k in 0..=500 {
            world.step(&down_at(0.0, 0.0, 0.015 + 0.1 * k as f64 / 500.0));
        }
        let z = world.world_from_object().unwrap().translation.z;
        assert!(z > 0.09, "the cube was lifted to z = {z}");
        let held = world.fingers();
        assert!(held.in_hand_rotation_rad < 2f64.to_radians(), "a cube held at its center stays put: {held:?}");
        // Open: it falls back onto the table.
        world.set_finger_target(FingerTarget::Move { width_m: 0.08, speed_m_s: 0.1 });
        for _ in 0..1500 {
            world.step(&down_at(0.0, 0.0, 0.115));
        }
        let z = world.world_from_object().unwrap().translation.z;
        assert!(z < 0.01, "the cube fell back: z = {z}");
        assert!(!world.object_off_table());
    }

    #[test]
    fn an_approach_beside_the_object_does_not_move_it() {
        // The open fingers come down 2-10 mm beside a cube (never touching it) at the
        // approach's speeds, with a smooth start and stop.
        let config = SimConfig::default();
        for (gap_m, speed_m_s) in [(0.002, 0.1), (0.005, 0.1), (0.005, 0.3), (0.010, 0.1)] {
            let mut world = CellWorld::new(&config, 0.001, &down_at(0.0, 0.0, 0.1));
            // Closing axis = world y: the inner face of one finger is at y = 0.04.
            let y = config.gripper.max_opening_m / 2.0 - gap_m - 0.015;
            world.set_object(&cube(0.03), &Isometry3::translation(0.0, y, 0.0));
            let start = world.world_from_object().unwrap();
            let (z0, z1) = (0.1, 0.01);
            let steps = ((z0 - z1) / speed_m_s * 1000.0) as usize;
            for k in 0..=steps {
                let s = k as f64 / steps as f64;
                world.step(&down_at(0.0, 0.0, z0 - (z0 - z1) * s * s * (3.0 - 2.0 * s)));
            }
            for _ in 0..200 {
                world.step(&down_at(0.0, 0.0, z1));
            }
            let moved_m = (world.world_from_object().unwrap().translation.vector - start.translation.vector).norm();
            assert!(moved_m < 1e-4, "a {gap_m} m gap at {speed_m_s} m/s moved the cube {:.2} mm", moved_m * 1e3);
        }
    }

    #[test]
    fn a_bar_held_far_from_its_heavy_end_turns_in_the_hand() {
        // A 10 cm bar: a heavy (tungsten-like) cube at one end, light wood elsewhere, slippery.
        let config = SimConfig::default();
        let h = 0.0125;
        let part = |x: f64, density_kg_m3: f64| Part {
            name: format!("c{x}"),
            shape: PartShape::Box { half_extents_m: [h, h, h] },
            object_from_part: Isometry3::translation(x, 0.0, h),
            density_kg_m3,
            friction: 0.15,
        };
        let mut bar = cube(0.025);
        bar.parts = vec![part(-0.0375, 300.0), part(-0.0125, 300.0), part(0.0125, 300.0), part(0.0375, 19000.0)];
        // Grasped across the light end's cube (closing along world y).
        let mut world = CellWorld::new(&config, 0.001, &down_at(-0.0375, 0.0, 0.2));
        world.set_object(&bar, &Isometry3::identity());
        for k in 0..=300 {
            world.step(&down_at(-0.0375, 0.0, 0.2 - (0.2 - 0.0125) * k as f64 / 300.0));
        }
        world.set_finger_target(FingerTarget::Grasp { speed_m_s: 0.1, force_n: 40.0 });
        for _ in 0..400 {
            world.step(&down_at(-0.0375, 0.0, 0.0125));
        }
        assert!(world.fingers().object_detected, "{:?} {:?}", world.fingers(), world.world_from_object());
        assert!(world.fingers().in_hand_rotation_rad < 2f64.to_radians(), "{:?}", world.fingers());
        for k in 0..=1000 {
            world.step(&down_at(-0.0375, 0.0, 0.0125 + 0.1 * k as f64 / 1000.0));
        }
        let held = world.fingers();
        assert!(held.object_detected, "still held: {held:?}");
        assert!(held.in_hand_rotation_rad > 20f64.to_radians(), "the heavy end swung down: {held:?}");
        // Opening the hand ends the hold.
        world.set_finger_target(FingerTarget::Move { width_m: 0.08, speed_m_s: 0.1 });
        world.step(&down_at(-0.0375, 0.0, 0.1125));
        assert_eq!(world.fingers().in_hand_rotation_rad, 0.0);
    }

    #[test]
    fn closing_on_nothing_detects_no_object() {
        let config = SimConfig::default();
        let mut world = CellWorld::new(&config, 0.001, &down_at(0.0, 0.0, 0.3));
        world.set_finger_target(FingerTarget::Grasp { speed_m_s: 0.1, force_n: 40.0 });
        for _ in 0..1000 {
            world.step(&down_at(0.0, 0.0, 0.3));
        }
        let r = world.fingers();
        assert!(r.width_m < 0.002 && !r.object_detected, "{r:?}");
    }
}
