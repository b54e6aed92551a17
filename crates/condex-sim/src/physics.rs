//! The physics grasp trial in rapier3d: a table, the object dropped and settled once, and a
//! parallel-jaw gripper (kinematic palm, two dynamic fingers on force-limited prismatic
//! joint motors). A trial clones the settled world, so every trial on an object starts from
//! the same state and its outcome does not depend on which trials ran before.
//!
//! Protocol: check the top-down approach for collisions, place the open gripper, close with
//! the configured force, lift, hold, shake; success = the object is lifted, still touched by
//! both fingers, and has not swung more than `trial.max_tilt_deg` in the hand.
//!
//! rapier3d 0.36 uses glam (f32) math; everything outside this module is nalgebra f64.
//! The world frame is the table frame: z up, the table top at z = 0.

use crate::config::SimConfig;
use crate::object::{ObjectModel, PartShape};
use crate::trial::{CloseWatch, GraspFrame, LiftRule, MISSED_GAP_M};
use condex_grasp::WorldGrasp;
use nalgebra::{Isometry3, Point3, Quaternion, Translation3, UnitQuaternion, Vector3};
use rapier3d::parry::shape::Shape;
use rapier3d::prelude::*;
use serde::{Deserialize, Serialize};

pub(crate) fn to_pose(iso: &Isometry3<f64>) -> Pose {
    let t = iso.translation.vector;
    let q = iso.rotation.quaternion();
    Pose::from_parts(
        Vector::new(t.x as f32, t.y as f32, t.z as f32),
        Rotation::from_xyzw(q.i as f32, q.j as f32, q.k as f32, q.w as f32).normalize(),
    )
}

pub(crate) fn to_iso(pose: &Pose) -> Isometry3<f64> {
    let t = pose.translation;
    let q = pose.rotation;
    Isometry3::from_parts(
        Translation3::new(t.x as f64, t.y as f64, t.z as f64),
        UnitQuaternion::new_normalize(Quaternion::new(q.w as f64, q.x as f64, q.y as f64, q.z as f64)),
    )
}

pub(crate) fn vec3(v: Vector3<f64>) -> Vector {
    Vector::new(v.x as f32, v.y as f32, v.z as f32)
}

/// The rapier shape of a part, in the part frame. Boxes are boxes; cylinders and capsules
/// are the convex hulls of the same polygonal meshes the depth renderer draws. That keeps
/// physics and images identical, and gives a flat pad a polygonal contact patch: rapier's
/// exact cylinder meets a box in one or two points, which carry no torsional friction, so
/// every off-center grasp of a bottle would spin out.
pub(crate) fn part_shape(shape: &PartShape) -> SharedShape {
    match *shape {
        PartShape::Box { half_extents_m: [x, y, z] } => SharedShape::cuboid(x as f32, y as f32, z as f32),
        PartShape::Cylinder { .. } | PartShape::Capsule { .. } => {
            let mesh = crate::render::Mesh::of_shape(shape);
            let points: Vec<Vector> = mesh.vertices.iter().map(|p| Vector::new(p.x as f32, p.y as f32, p.z as f32)).collect();
            SharedShape::convex_hull(&points).expect("a cylinder mesh has a 3D hull")
        }
    }
}

/// Why a trial ended as it did.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum TrialResult {
    Success,
    /// The open gripper's top-down approach would hit the object or the table.
    ApproachCollision,
    /// The fingers closed on nothing.
    Missed,
    /// The object fell out or was not lifted.
    Dropped,
    /// The object swung in the grasp beyond `trial.max_tilt_deg`.
    Tilted,
}

impl TrialResult {
    pub fn code(self) -> u8 {
        self as u8
    }
    pub fn from_code(code: u8) -> Option<Self> {
        [Self::Success, Self::ApproachCollision, Self::Missed, Self::Dropped, Self::Tilted].get(code as usize).copied()
    }
}

/// What a trial measured.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct TrialOutcome {
    pub result: TrialResult,
    /// Gap between the fingers once closed, meters (0 if the trial ended before closing).
    pub closed_gap_m: f64,
    /// Physics steps the trial took.
    pub steps: u32,
}

impl TrialOutcome {
    pub fn success(&self) -> bool {
        self.result == TrialResult::Success
    }
}

/// The cloneable part of a rapier world.
#[derive(Clone)]
pub(crate) struct WorldState {
    pub(crate) bodies: RigidBodySet,
    pub(crate) colliders: ColliderSet,
    pub(crate) islands: IslandManager,
    pub(crate) broad_phase: BroadPhaseBvh,
    pub(crate) narrow_phase: NarrowPhase,
    pub(crate) impulse_joints: ImpulseJointSet,
    pub(crate) multibody_joints: MultibodyJointSet,
    pub(crate) ccd: CCDSolver,
}

impl WorldState {
    pub(crate) fn new() -> Self {
        Self {
            bodies: RigidBodySet::new(),
            colliders: ColliderSet::new(),
            islands: IslandManager::new(),
            broad_phase: BroadPhaseBvh::new(),
            narrow_phase: NarrowPhase::new(),
            impulse_joints: ImpulseJointSet::new(),
            multibody_joints: MultibodyJointSet::new(),
            ccd: CCDSolver::new(),
        }
    }

    pub(crate) fn step(&mut self, pipeline: &mut PhysicsPipeline, params: &IntegrationParameters) {
        let mut soft = SoftBodySet::default();
        pipeline.step(
            Vector::new(0.0, 0.0, -9.81),
            params,
            &mut self.islands,
            &mut self.broad_phase,
            &mut self.narrow_phase,
            &mut self.bodies,
            &mut self.colliders,
            &mut self.impulse_joints,
            &mut self.multibody_joints,
            &mut soft,
            &mut self.ccd,
            &(),
            &(),
        );
    }
}

/// Whether rapier may carry a contact pair's points over from the previous step.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) enum ContactRecycling {
    /// rapier's default. The grasp trial keeps it: its gripper appears at the grasp and only
    /// closes, lifts and shakes, and the collected datasets were labeled with it.
    On,
    /// Every contact point recomputed every step. The live cell needs it: when a finger slides
    /// down past the object during the approach, recycled points (kept up to 5 cm) act on an
    /// object the finger never touches; measured in the cell, a finger passing 5 mm beside a
    /// cube pushed it 1-2 mm, and on Letters objects up to 19 mm.
    Off,
}
/// The table: a fixed box whose top is the world's z = 0 plane. Returns its collider.
pub(crate) fn add_table(state: &mut WorldState, friction: f64) -> ColliderHandle {
    let table = state.bodies.insert(RigidBodyBuilder::fixed().translation(Vector::new(0.0, 0.0, -0.025)));
    state.colliders.insert_with_parent(
        ColliderBuilder::cuboid(TABLE_HALF_M, TABLE_HALF_M, 0.025)
            .friction(friction as f32)
            .friction_combine_rule(CoefficientCombineRule::Multiply),
        table,
        &mut state.bodies,
    )
}

/// The object as one dynamic body of its parts (each with its density and friction), placed
/// 0.5 mm above `world_from_object` to fall onto the table: the one object of the grasp
/// trials and the live cell. Returns the body and its colliders.
pub(crate) fn add_object(
    state: &mut WorldState,
    object: &ObjectModel,
    world_from_object: &Isometry3<f64>,
) -> (RigidBodyHandle, Vec<ColliderHandle>) {
    let lifted = Isometry3::translation(0.0, 0.0, 0.0005) * world_from_object;
    let body = state.bodies.insert(RigidBodyBuilder::dynamic().pose(to_pose(&lifted)).can_sleep(true));
    let colliders = object
        .parts
        .iter()
        .map(|p| {
            state.colliders.insert_with_parent(
                ColliderBuilder::new(part_shape(&p.shape))
                    .position(to_pose(&p.object_from_part))
                    .density(p.density_kg_m3 as f32)
                    .friction(p.friction as f32)
                    .friction_combine_rule(CoefficientCombineRule::Multiply),
                body,
                &mut state.bodies,
            )
        })
        .collect();
    (body, colliders)
}

/// How the finger joint motors are driven when the hand is built.
#[derive(Clone, Copy, Debug)]
pub(crate) enum FingerDrive {
    /// Close at `speed_m_s` with at most `force_n` per finger (the grasp trial).
    Close { speed_m_s: f64, force_n: f64 },
    /// Hold each finger center `offset_m` from the grasp axis, with at most `max_force_n`
    /// (the live cell, whose commands move the set point).
    Hold { offset_m: f64, max_force_n: f64 },
}

/// The hand built into a world: a kinematic palm and two dynamic fingers on prismatic joints.
pub(crate) struct Hand {
    pub palm: RigidBodyHandle,
    pub fingers: [RigidBodyHandle; 2],
    pub finger_colliders: [ColliderHandle; 2],
    pub joints: [ImpulseJointHandle; 2],
}

/// Builds the gripper `g` into `state`, the one hand of the grasp trials and the live cell.
/// `world_from_grasp`: x = closing axis, z = up, origin at the fingertip center; each finger
/// center starts `finger_offset_m` from it along the closing axis.
pub(crate) fn build_hand(
    state: &mut WorldState,
    g: &crate::config::GripperConfig,
    world_from_grasp: &Isometry3<f64>,
    finger_offset_m: f64,
    drive: FingerDrive,
) -> Hand {
    let half_t = g.finger_thickness_m / 2.0;
    let palm_z = g.finger_length_m + g.palm_extents_m[2] / 2.0;
    let world_from_palm = world_from_grasp * Isometry3::translation(0.0, 0.0, palm_z);
    let palm = state.bodies.insert(RigidBodyBuilder::kinematic_position_based().pose(to_pose(&world_from_palm)));
    state.colliders.insert_with_parent(
        ColliderBuilder::cuboid((g.palm_extents_m[0] / 2.0) as f32, (g.palm_extents_m[1] / 2.0) as f32, (g.palm_extents_m[2] / 2.0) as f32),
        palm,
        &mut state.bodies,
    );
    let finger_volume = g.finger_thickness_m * g.pad_width_m * g.finger_length_m;
    let finger_center_z = g.finger_length_m / 2.0;
    let mut fingers = [RigidBodyHandle::invalid(); 2];
    let mut finger_colliders = [ColliderHandle::invalid(); 2];
    let mut joints = [ImpulseJointHandle::invalid(); 2];
    for (k, sign) in [-1.0f64, 1.0].into_iter().enumerate() {
        let pose = world_from_grasp * Isometry3::translation(sign * finger_offset_m, 0.0, finger_center_z);
        let body = state.bodies.insert(RigidBodyBuilder::dynamic().pose(to_pose(&pose)).can_sleep(false).ccd_enabled(false));
        finger_colliders[k] = state.colliders.insert_with_parent(
            ColliderBuilder::cuboid(half_t as f32, (g.pad_width_m / 2.0) as f32, (g.finger_length_m / 2.0) as f32)
                .density((g.finger_mass_kg / finger_volume) as f32)
                .friction(g.finger_friction as f32)
                .friction_combine_rule(CoefficientCombineRule::Multiply),
            body,
            &mut state.bodies,
        );
        // Joint coordinate = the finger center's distance from the grasp center, along the
        // outward direction; the motor drives it with a capped force.
        let joint = PrismaticJointBuilder::new(vec3(Vector3::x() * sign))
            .local_anchor1(vec3(Vector3::new(0.0, 0.0, finger_center_z - palm_z)))
            .local_anchor2(Vector::ZERO)
            .limits([(half_t + 0.0005) as f32, (g.max_opening_m / 2.0 + half_t) as f32])
            .motor_model(MotorModel::ForceBased);
        let joint = match drive {
            FingerDrive::Close { speed_m_s, force_n } => joint.motor_velocity(-(speed_m_s as f32), 200.0).motor_max_force(force_n as f32),
            FingerDrive::Hold { offset_m, max_force_n } => {
                joint.motor_position(offset_m as f32, 4000.0, 200.0).motor_max_force(max_force_n as f32)
            }
        };
        joints[k] = state.impulse_joints.insert(palm, body, joint.contacts_enabled(false), true);
        fingers[k] = body;
    }
    Hand { palm, fingers, finger_colliders, joints }
}

/// The rapier settings of every world here: `physics.*` of the config at step `dt_s`.
pub(crate) fn integration_parameters(config: &SimConfig, dt_s: f64, recycling: ContactRecycling) -> IntegrationParameters {
    let mut params = IntegrationParameters {
        dt: dt_s as f32,
        num_solver_iterations: config.physics.solver_iterations,
        friction_model: FrictionModel::Coulomb,
        contact_recycling: recycling == ContactRecycling::On,
        ..IntegrationParameters::default()
    };
    // rapier's soft contacts have a stiffness proportional to the effective mass
    // (k = m w^2): at the default 30 Hz a 15 g cube squeezed by two 12 N fingers behaves
    // like a 500 N/m spring and the fingers pass through it. Grasping needs near-rigid
    // contacts; see `physics.contact_natural_frequency_hz`.
    params.contact_softness.natural_frequency = config.physics.contact_natural_frequency_hz as f32;
    params
}

/// An object at rest on the table, ready for any number of trials.
#[derive(Clone)]
pub struct SettledObject {
    state: WorldState,
    object: RigidBodyHandle,
    object_colliders: Vec<ColliderHandle>,
    table_collider: ColliderHandle,
    /// The object's pose at rest.
    pub world_from_object: Isometry3<f64>,
    /// Height of the object's top at rest, meters.
    pub top_z_m: f64,
}

/// Runs grasp trials with one configuration; holds the reusable pipeline.
pub struct GraspSimulator {
    config: SimConfig,
    params: IntegrationParameters,
    pipeline: PhysicsPipeline,
}

pub(crate) const TABLE_HALF_M: f32 = 0.5;

impl GraspSimulator {
    pub fn new(config: &SimConfig) -> Self {
        let params = integration_parameters(config, config.dt_s(), ContactRecycling::On);
        Self { config: config.clone(), params, pipeline: PhysicsPipeline::new() }
    }

    pub fn config(&self) -> &SimConfig {
        &self.config
    }

    /// Places `object` on the table at `world_from_object` (its z = 0 plane on the table) and
    /// steps until it rests, or `physics.settle_max_steps`.
    pub fn settle(&mut self, object: &ObjectModel, world_from_object: &Isometry3<f64>) -> SettledObject {
        let mut state = WorldState::new();
        let table_collider = add_table(&mut state, self.config.physics.table_friction);
        let (handle, object_colliders) = add_object(&mut state, object, world_from_object);
        let mut still = 0;
        for _ in 0..self.config.physics.settle_max_steps {
            state.step(&mut self.pipeline, &self.params);
            let b = &state.bodies[handle];
            if b.is_sleeping() || (b.linvel().length() < 1e-3 && b.angvel().length() < 1e-2) {
                still += 1;
                if still >= 10 {
                    break;
                }
            } else {
                still = 0;
            }
        }
        let world_from_object = to_iso(state.bodies[handle].position());
        let mut settled = SettledObject { state, object: handle, object_colliders, table_collider, world_from_object, top_z_m: 0.0 };
        settled.top_z_m = settled.top_z();
        settled
    }

    /// Executes one top-down grasp on a settled object.
    pub fn run_trial(&mut self, settled: &SettledObject, grasp: &WorldGrasp) -> TrialOutcome {
        let g = &self.config.gripper;
        let dt = self.config.dt_s();
        let fail = |result, gap, steps| TrialOutcome { result, closed_gap_m: gap, steps };
        let frame = GraspFrame::new(g, grasp);

        // 1. The approach: fingers and palm swept straight down from far above.
        let obstacles: Vec<(Pose, &dyn Shape)> = settled
            .object_colliders
            .iter()
            .chain([&settled.table_collider])
            .map(|&h| {
                let c = &settled.state.colliders[h];
                (*c.position(), c.shape())
            })
            .collect();
        if frame.approach_collides(g, grasp, &obstacles) {
            return fail(TrialResult::ApproachCollision, 0.0, 0);
        }

        // 2. Place the open gripper.
        let mut state = settled.state.clone();
        let drive = FingerDrive::Close { speed_m_s: g.close_speed_m_s, force_n: g.grasp_force_n };
        let Hand { palm, fingers, finger_colliders, .. } = build_hand(&mut state, g, &frame.world_from_grasp, frame.finger_offset_m, drive);
        let half_t = g.finger_thickness_m / 2.0;
        let x_axis = frame.x_axis;
        let mut steps = 0u32;
        let gap = |state: &WorldState| -> f64 {
            let a = to_iso(state.bodies[fingers[0]].position()).translation.vector;
            let b = to_iso(state.bodies[fingers[1]].position()).translation.vector;
            ((b - a).dot(&x_axis) - 2.0 * half_t).max(0.0)
        };

        // 3. Close until the fingers stop.
        let close_steps = (self.config.trial.close_time_s / dt).ceil() as u32;
        let mut watch = CloseWatch::new(&self.config, dt);
        for k in 0..close_steps {
            state.step(&mut self.pipeline, &self.params);
            steps += 1;
            let speed = fingers.iter().map(|&f| state.bodies[f].linvel().dot(vec3(x_axis)).abs()).fold(0.0f32, f32::max);
            if watch.stopped(k, speed as f64) {
                break;
            }
        }
        let closed_gap = gap(&state);
        if closed_gap < MISSED_GAP_M {
            return fail(TrialResult::Missed, closed_gap, steps);
        }
        let palm_from_object0 = to_iso(state.bodies[palm].position()).inverse() * to_iso(state.bodies[settled.object].position());
        let rule = LiftRule::new(&self.config, dt, settled.world_from_object.translation.z, &palm_from_object0);

        // 4-6. Lift, hold, shake; the palm follows a smooth kinematic path.
        for k in 1..=rule.steps() {
            state.bodies[palm].set_next_kinematic_position(to_pose(&rule.palm_target(k, &frame)));
            state.step(&mut self.pipeline, &self.params);
            steps += 1;
            let palm_now = to_iso(state.bodies[palm].position());
            let object_now = to_iso(state.bodies[settled.object].position());
            if let Some(result) = rule.check(k, &palm_now, &object_now) {
                return fail(result, closed_gap, steps);
            }
        }
        let object_z = state.bodies[settled.object].position().translation.z as f64;
        let touching = |finger: ColliderHandle| {
            settled.object_colliders.iter().any(|&c| state.narrow_phase.contact_pair(finger, c).is_some_and(|p| p.has_any_active_contact()))
        };
        let held = touching(finger_colliders[0]) && touching(finger_colliders[1]);
        TrialOutcome { result: rule.judge(held, object_z), closed_gap_m: closed_gap, steps }
    }
}

impl SettledObject {
    /// The object's axis-aligned top at rest (max z over its colliders' bounding boxes).
    fn top_z(&self) -> f64 {
        self.object_colliders.iter().map(|&h| self.state.colliders[h].compute_aabb().maxs.z as f64).fold(0.0, f64::max)
    }

    /// The object's center of mass in the world, at rest.
    pub fn center_of_mass_in_world(&self) -> Point3<f64> {
        let c = self.state.bodies[self.object].center_of_mass();
        Point3::new(c.x as f64, c.y as f64, c.z as f64)
    }

    /// The object's mass as rapier computed it from the parts' densities.
    pub fn mass_kg(&self) -> f64 {
        self.state.bodies[self.object].mass() as f64
    }
}
