//! The grasp trial in MuJoCo 3.17.0 (through mujoco-rs): the same table, object, gripper and
//! protocol as the rapier trial (`crate::physics`), judged by the same rule (`crate::trial`).
//!
//! The scene is one MJCF model per object (`scene_mjcf`):
//! - the table, a fixed box whose top is z = 0;
//! - the object, one free body whose geoms are its parts in the MJCF form the Bottles files
//!   hold (`crate::mjcf`), each with its density; MuJoCo's exact boxes, cylinders and
//!   capsules;
//! - the gripper: a palm on x, y, z and yaw joints whose path is prescribed (its position
//!   and velocity set every step, like rapier's kinematic palm), carrying two fingers on
//!   slide joints, each driven by a velocity actuator whose force is capped
//!   at `gripper.grasp_force_n`;
//! - every contact an explicit `<pair>` whose friction is the product of the two surfaces'
//!   (rapier's rule here), with the `[mujoco]` section's solref and solimp; condim is the
//!   section's on cylinders and capsules (MuJoCo touches them at one point, which cannot
//!   resist twisting without torsional friction) and 3 on boxes (a face on a face gets
//!   several points).
//!
//! Every trial on an object starts from a copy of the settled `mjData`, so its outcome does
//! not depend on which trials ran before; MuJoCo on one thread is deterministic.

use crate::SimError;
use crate::config::SimConfig;
use crate::engine::{Engine, GraspEngine, Settled};
use crate::object::{ObjectModel, PartShape};
use crate::physics::{TABLE_HALF_M, TrialOutcome, TrialResult};
use crate::trial::{CloseWatch, GraspFrame, LiftRule, MISSED_GAP_M, TOUCH_DISTANCE_M};
use crate::xml::nums;
use condex_grasp::WorldGrasp;
use mujoco_rs::prelude::*;
use mujoco_rs::wrappers::mj_model::MjtObjBase;
use nalgebra::{Isometry3, Quaternion, Translation3, UnitQuaternion};
use rapier3d::parry::shape::SharedShape;
use rapier3d::prelude::Pose;
use std::fmt::Write;
use std::path::Path;
use std::sync::Arc;

/// The libmujoco version this build was compiled against, as `mj_version` gives it.
const VERSION: i32 = mujoco_rs::mujoco_c::mjVERSION_HEADER as i32;

fn version_text(v: i32) -> String {
    format!("{}.{}.{}", v / 1_000_000, (v / 1000) % 1000, v % 1000)
}

/// Checks the libmujoco this process loaded: the version this build was compiled against.
pub fn check_library() -> Result<String, SimError> {
    // SAFETY: mj_version takes no arguments and returns a constant of the loaded library.
    let loaded = unsafe { mujoco_rs::mujoco_c::mj_version() };
    if loaded != VERSION {
        return Err(SimError::Engine {
            engine: "mujoco",
            message: format!(
                "the libmujoco loaded is {}, this build needs {}: point MUJOCO_DYNAMIC_LINK_DIR at the directory of \
                 libmujoco.so.{} (scripts/mujoco/setup.sh) and build again",
                version_text(loaded),
                version_text(VERSION),
                version_text(VERSION)
            ),
        });
    }
    Ok(format!("MuJoCo {}", version_text(loaded)))
}

/// Compiles an object's own file (MJCF, or URDF, which MuJoCo also reads) on its own:
/// MuJoCo's error, with its element and line, names the file.
pub fn check_object_file(path: &Path) -> Result<(), SimError> {
    MjModel::from_xml(path).map(|_| ()).map_err(|e| SimError::Mujoco { path: path.to_owned(), message: error_text(&e) })
}

fn error_text(e: &impl std::fmt::Display) -> String {
    e.to_string().split_whitespace().collect::<Vec<_>>().join(" ")
}

/// MuJoCo's message on a generated model, with the model's line it names.
fn with_line(message: &str, xml: &str) -> String {
    let line = message.split("line ").nth(1).and_then(|rest| rest.split(|c: char| !c.is_ascii_digit()).next()?.parse::<usize>().ok());
    match line.and_then(|n| xml.lines().nth(n.checked_sub(1)?)) {
        Some(text) => format!("{message} (the scene's line: `{}`)", text.trim()),
        None => message.to_owned(),
    }
}

/// Whether a part's contacts need torsional friction: MuJoCo touches a curved surface at one
/// point, which cannot resist twisting; a face on a face gets several points, which can.
fn curved(shape: &PartShape) -> bool {
    !matches!(shape, PartShape::Box { .. })
}

/// The palm's mass, kg: its path is prescribed, so it only has to be heavy enough that the
/// forces of one step do not move it off the path (its velocity is set every step).
const PALM_MASS_KG: f64 = 10.0;

/// Where the palm waits while the object settles, m above the table.
const PALM_AWAY_M: f64 = 10.0;

/// The MJCF model of one trial scene: table, gripper and `object` at its origin.
pub fn scene_mjcf(config: &SimConfig, object: &ObjectModel) -> String {
    let g = &config.gripper;
    let m = &config.mujoco;
    let half_t = g.finger_thickness_m / 2.0;
    let palm_z = g.finger_length_m + g.palm_extents_m[2] / 2.0;
    let finger_center_z = g.finger_length_m / 2.0;
    let mut s = String::new();
    let _ = write!(
        s,
        "<mujoco model=\"condex-trial\">\n  <compiler angle=\"radian\" autolimits=\"true\"/>\n  \
         <option timestep=\"{}\" gravity=\"0 0 -9.81\" integrator=\"implicitfast\" cone=\"elliptic\" impratio=\"{}\"/>\n  \
         <default><geom contype=\"0\" conaffinity=\"0\"/></default>\n  <worldbody>\n    \
         <geom name=\"table\" type=\"box\" size=\"{TABLE_HALF_M} {TABLE_HALF_M} 0.025\" pos=\"0 0 -0.025\"/>\n    \
         <body name=\"palm\" gravcomp=\"1\">\n      <joint name=\"palm_x\" type=\"slide\" axis=\"1 0 0\"/>\n      \
         <joint name=\"palm_y\" type=\"slide\" axis=\"0 1 0\"/>\n      <joint name=\"palm_z\" type=\"slide\" axis=\"0 0 1\"/>\n      \
         <joint name=\"palm_yaw\" type=\"hinge\" axis=\"0 0 1\"/>\n      \
         <geom name=\"palm\" type=\"box\" size=\"{}\" mass=\"{PALM_MASS_KG}\"/>\n",
        m.timestep_s,
        m.impratio,
        nums(&g.palm_extents_m.map(|v| v / 2.0)),
    );
    for (k, sign) in [-1.0f64, 1.0].into_iter().enumerate() {
        let _ = write!(
            s,
            "      <body name=\"finger{k}\" pos=\"0 0 {}\">\n        <joint name=\"finger{k}\" type=\"slide\" axis=\"{sign} 0 0\" range=\"{} {}\"/>\n        \
             <geom name=\"finger{k}\" type=\"box\" size=\"{}\" mass=\"{}\"/>\n      </body>\n",
            finger_center_z - palm_z,
            half_t + 0.0005,
            g.max_opening_m / 2.0 + half_t,
            nums(&[half_t, g.pad_width_m / 2.0, g.finger_length_m / 2.0]),
            g.finger_mass_kg,
        );
    }
    s.push_str("    </body>\n    <body name=\"object\">\n      <freejoint name=\"object\"/>\n");
    for (k, p) in object.parts.iter().enumerate() {
        let _ = writeln!(s, "      {}/>", crate::mjcf::geom_open(&format!("part{k}"), p));
    }
    s.push_str("    </body>\n  </worldbody>\n  <actuator>\n");
    for k in 0..2 {
        let _ = writeln!(
            s,
            "    <velocity name=\"finger{k}\" joint=\"finger{k}\" kv=\"{}\" forcerange=\"{} {}\"/>",
            m.finger_kv, -g.grasp_force_n, g.grasp_force_n
        );
    }
    s.push_str("  </actuator>\n  <contact>\n");
    let mut pair = |a: &str, b: &str, mu: f64, curved: bool| {
        let condim = if curved { m.condim } else { 3 };
        let _ = writeln!(
            s,
            "    <pair geom1=\"{a}\" geom2=\"{b}\" condim=\"{condim}\" friction=\"{}\" solref=\"{}\" solimp=\"{}\"/>",
            nums(&[mu, mu, mu * m.torsional_length_m, mu * m.rolling_length_m, mu * m.rolling_length_m]),
            nums(&m.solref),
            nums(&m.solimp),
        );
    };
    // rapier's palm collider keeps rapier's default friction, 0.5.
    const PALM_FRICTION: f64 = 0.5;
    for (k, p) in object.parts.iter().enumerate() {
        let part = format!("part{k}");
        let c = curved(&p.shape);
        pair(&part, "table", p.friction * config.physics.table_friction, c);
        pair(&part, "finger0", p.friction * g.finger_friction, c);
        pair(&part, "finger1", p.friction * g.finger_friction, c);
        pair(&part, "palm", p.friction * PALM_FRICTION, c);
    }
    pair("finger0", "table", g.finger_friction * config.physics.table_friction, false);
    pair("finger1", "table", g.finger_friction * config.physics.table_friction, false);
    s.push_str("  </contact>\n</mujoco>\n");
    s
}

/// The ids of a scene's named elements.
#[derive(Clone, Debug)]
struct Ids {
    /// qpos and qvel addresses of the palm's x, y, z and yaw joints.
    palm_qpos: [usize; 4],
    palm_qvel: [usize; 4],
    /// qpos and qvel addresses of the two finger joints and the object's free joint.
    finger_qpos: [usize; 2],
    finger_qvel: [usize; 2],
    object_qpos: usize,
    object_qvel: usize,
    finger_geoms: [i32; 2],
    /// The object's geoms are ids `parts.start..parts.end`.
    parts: std::ops::Range<i32>,
}

fn ids(model: &MjModel, parts: usize) -> Result<Ids, String> {
    let id = |kind, name: &str| model.name_to_id(kind, name).ok_or_else(|| format!("the scene has no `{name}`"));
    let joint = |name: &str| -> Result<(usize, usize), String> {
        let j = id(MjtObjBase::mjOBJ_JOINT, name)?;
        Ok((model.jnt_qposadr()[j] as usize, model.jnt_dofadr()[j] as usize))
    };
    let mut palm_qpos = [0; 4];
    let mut palm_qvel = [0; 4];
    for (k, name) in ["palm_x", "palm_y", "palm_z", "palm_yaw"].into_iter().enumerate() {
        (palm_qpos[k], palm_qvel[k]) = joint(name)?;
    }
    let (f0, v0) = joint("finger0")?;
    let (f1, v1) = joint("finger1")?;
    let (o, ov) = joint("object")?;
    let first = id(MjtObjBase::mjOBJ_GEOM, "part0")? as i32;
    Ok(Ids {
        palm_qpos,
        palm_qvel,
        finger_qpos: [f0, f1],
        finger_qvel: [v0, v1],
        object_qpos: o,
        object_qvel: ov,
        finger_geoms: [id(MjtObjBase::mjOBJ_GEOM, "finger0")? as i32, id(MjtObjBase::mjOBJ_GEOM, "finger1")? as i32],
        parts: first..first + parts as i32,
    })
}

/// An object at rest in its MuJoCo scene.
pub struct MujocoSettled {
    data: MjData<Arc<MjModel>>,
    ids: Ids,
    /// The object's parts as rapier shapes at rest (the approach check's obstacles).
    obstacles: Vec<(Pose, SharedShape)>,
    pub world_from_object: Isometry3<f64>,
}

impl Settled for MujocoSettled {
    fn world_from_object(&self) -> Isometry3<f64> {
        self.world_from_object
    }
}

/// Runs grasp trials in MuJoCo with one configuration.
pub struct MujocoSimulator {
    config: SimConfig,
}

impl MujocoSimulator {
    /// Checks the loaded libmujoco first (see [`check_library`]).
    pub fn new(config: &SimConfig) -> Result<Self, SimError> {
        check_library()?;
        Ok(Self { config: config.clone() })
    }
}

fn object_pose(data: &MjData<Arc<MjModel>>, adr: usize) -> Isometry3<f64> {
    let q = &data.qpos()[adr..adr + 7];
    Isometry3::from_parts(Translation3::new(q[0], q[1], q[2]), UnitQuaternion::new_normalize(Quaternion::new(q[3], q[4], q[5], q[6])))
}

/// The palm's joint values (x, y, z, yaw) of a palm pose whose z axis is up.
fn palm_joints(world_from_palm: &Isometry3<f64>) -> [f64; 4] {
    let t = world_from_palm.translation.vector;
    let x = world_from_palm.rotation * nalgebra::Vector3::x();
    [t.x, t.y, t.z, x.y.atan2(x.x)]
}

/// Puts the palm at `from` moving to `to` in one step of `dt_s`: the prescribed path as a
/// velocity the contacts see (a teleported body drags nothing along).
fn drive_palm(data: &mut MjData<Arc<MjModel>>, ids: &Ids, from: &Isometry3<f64>, to: &Isometry3<f64>, dt_s: f64) {
    let (a, b) = (palm_joints(from), palm_joints(to));
    for k in 0..4 {
        data.qpos_mut()[ids.palm_qpos[k]] = a[k];
        data.qvel_mut()[ids.palm_qvel[k]] = (b[k] - a[k]) / dt_s;
    }
}

impl GraspEngine for MujocoSimulator {
    type Settled = MujocoSettled;

    fn engine(&self) -> Engine {
        Engine::Mujoco
    }

    fn config(&self) -> &SimConfig {
        &self.config
    }

    fn settle_object(&mut self, object: &ObjectModel, world_from_object: &Isometry3<f64>) -> Result<MujocoSettled, SimError> {
        let xml = scene_mjcf(&self.config, object);
        let scene = || format!("<the MuJoCo scene of {}>", object.name);
        let model = MjModel::from_xml_string(&xml)
            .map_err(|e| SimError::Mujoco { path: scene().into(), message: with_line(&error_text(&e), &xml) })?;
        let ids = ids(&model, object.parts.len()).map_err(|message| SimError::Mujoco { path: scene().into(), message })?;
        let mut data = MjData::new(Arc::new(model));
        // The same drop as rapier's: 0.5 mm above the pose.
        let lifted = Isometry3::translation(0.0, 0.0, 0.0005) * world_from_object;
        let (t, q) = (lifted.translation.vector, lifted.rotation.quaternion());
        data.qpos_mut()[ids.object_qpos..ids.object_qpos + 7].copy_from_slice(&[t.x, t.y, t.z, q.w, q.i, q.j, q.k]);
        // Open fingers, out of the way with the palm far above.
        data.qpos_mut()[ids.palm_qpos[2]] = PALM_AWAY_M;
        for k in 0..2 {
            data.qpos_mut()[ids.finger_qpos[k]] = self.config.gripper.max_opening_m / 2.0;
        }
        data.forward();
        // As long in time as rapier's settle_max_steps at its rate.
        let dt = self.config.mujoco.timestep_s;
        let max_steps = (self.config.physics.settle_max_steps as f64 * self.config.dt_s() / dt).ceil() as u32;
        let still_needed = (10.0 * self.config.dt_s() / dt).round().max(1.0) as u32;
        let mut still = 0;
        for _ in 0..max_steps {
            data.step();
            let v = &data.qvel()[ids.object_qvel..ids.object_qvel + 6];
            let lin = (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt();
            let ang = (v[3] * v[3] + v[4] * v[4] + v[5] * v[5]).sqrt();
            if lin < 1e-3 && ang < 1e-2 {
                still += 1;
                if still >= still_needed {
                    break;
                }
            } else {
                still = 0;
            }
        }
        let world_from_object = object_pose(&data, ids.object_qpos);
        let obstacles = crate::trial::obstacles(object, &world_from_object);
        Ok(MujocoSettled { data, ids, obstacles, world_from_object })
    }

    fn trial(&mut self, settled: &MujocoSettled, grasp: &WorldGrasp) -> TrialOutcome {
        let g = &self.config.gripper;
        let dt = self.config.mujoco.timestep_s;
        let fail = |result, gap, steps| TrialOutcome { result, closed_gap_m: gap, steps };
        let frame = GraspFrame::new(g, grasp);
        let ids = &settled.ids;

        // 1. The approach: the same geometric check as rapier's, on the object at rest here.
        if frame.approach_collides(g, grasp, &crate::trial::obstacle_refs(&settled.obstacles)) {
            return fail(TrialResult::ApproachCollision, 0.0, 0);
        }

        // 2. Place the open gripper.
        let mut data = settled.data.clone();
        drive_palm(&mut data, ids, &frame.world_from_palm, &frame.world_from_palm, dt);
        for k in 0..2 {
            data.qpos_mut()[ids.finger_qpos[k]] = frame.finger_offset_m;
            data.qvel_mut()[ids.finger_qvel[k]] = 0.0;
            data.ctrl_mut()[k] = -g.close_speed_m_s;
        }
        let half_t = g.finger_thickness_m / 2.0;
        let gap = |data: &MjData<Arc<MjModel>>| (data.qpos()[ids.finger_qpos[0]] + data.qpos()[ids.finger_qpos[1]] - 2.0 * half_t).max(0.0);

        // 3. Close until the fingers stop.
        let mut steps = 0u32;
        let close_steps = (self.config.trial.close_time_s / dt).ceil() as u32;
        let mut watch = CloseWatch::new(&self.config, dt);
        for k in 0..close_steps {
            drive_palm(&mut data, ids, &frame.world_from_palm, &frame.world_from_palm, dt);
            data.step();
            steps += 1;
            let speed = ids.finger_qvel.iter().map(|&v| data.qvel()[v].abs()).fold(0.0, f64::max);
            if watch.stopped(k, speed) {
                break;
            }
        }
        let closed_gap = gap(&data);
        if closed_gap < MISSED_GAP_M {
            return fail(TrialResult::Missed, closed_gap, steps);
        }
        let palm_from_object0 = frame.world_from_palm.inverse() * object_pose(&data, ids.object_qpos);
        let rule = LiftRule::new(&self.config, dt, settled.world_from_object.translation.z, &palm_from_object0);

        // 4-6. Lift, hold, shake: the palm follows the same path.
        let mut palm_before = frame.world_from_palm;
        for k in 1..=rule.steps() {
            let palm = rule.palm_target(k, &frame);
            drive_palm(&mut data, ids, &palm_before, &palm, dt);
            palm_before = palm;
            data.step();
            steps += 1;
            if let Some(result) = rule.check(k, &palm, &object_pose(&data, ids.object_qpos)) {
                return fail(result, closed_gap, steps);
            }
        }
        // Touching as rapier's trial judges it: within its contact reach, not only pressing.
        let mut touching = |finger: i32| {
            ids.parts.clone().any(|part| data.geom_distance(finger as usize, part as usize, TOUCH_DISTANCE_M, None) < TOUCH_DISTANCE_M)
        };
        let held = touching(ids.finger_geoms[0]) && touching(ids.finger_geoms[1]);
        let object_z = object_pose(&data, ids.object_qpos).translation.z;
        TrialOutcome { result: rule.judge(held, object_z), closed_gap_m: closed_gap, steps }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::collect::Collector;
    use crate::physics::GraspSimulator;

    fn letter(category: &str, seed: u64) -> ObjectModel {
        let config = SimConfig::default();
        crate::letters::generate(category, 0, seed, &config.letters, &mut crate::seeds::rng_for(seed, &["shape"])).unwrap()
    }

    #[test]
    fn the_loaded_library_is_the_version_built_against() {
        assert_eq!(check_library().unwrap(), "MuJoCo 3.17.0");
    }

    #[test]
    fn an_object_settles_where_rapier_settles_it() {
        let config = SimConfig::default();
        let mut mj = MujocoSimulator::new(&config).unwrap();
        let mut rapier = GraspSimulator::new(&config);
        for (k, object) in [letter("L", 1), letter("T", 2)].iter().enumerate() {
            let pose = Collector::placement(object);
            let a = mj.settle_object(object, &pose).unwrap().world_from_object;
            let b = rapier.settle(object, &pose).world_from_object;
            let moved = (a.translation.vector - b.translation.vector).norm();
            let turned = (a.rotation.inverse() * b.rotation).angle();
            assert!(moved < 1e-3 && turned < 0.01, "object {k}: {moved} m, {turned} rad apart");
        }
    }

    /// Two 2 cm cubes along x: the left one `light` (density, friction), the right one
    /// `heavy`.
    fn bar(light: (f64, f64), heavy: (f64, f64)) -> ObjectModel {
        let cube = |name: &str, x: f64, (density, friction): (f64, f64)| crate::Part {
            name: name.into(),
            shape: PartShape::Box { half_extents_m: [0.01; 3] },
            object_from_part: Isometry3::translation(x, 0.0, 0.01),
            density_kg_m3: density,
            friction,
        };
        ObjectModel {
            name: "bar".into(),
            dataset: crate::DatasetKind::Letters,
            category: "I".into(),
            instance: 0,
            seed: 1,
            parts: vec![cube("light", -0.01, light), cube("heavy", 0.01, heavy)],
        }
    }

    fn across_y(x: f64, z: f64) -> WorldGrasp {
        WorldGrasp { center_in_world: nalgebra::Point3::new(x, 0.0, z), axis_in_world: nalgebra::Vector3::y_axis(), width_m: 0.02 }
    }

    /// The outcome of `grasp` on `object` (at the origin) in both engines.
    fn both(object: &ObjectModel, grasp: &WorldGrasp) -> (TrialResult, TrialResult) {
        let config = SimConfig::default();
        let mut mj = MujocoSimulator::new(&config).unwrap();
        let mut rapier = GraspSimulator::new(&config);
        let a = mj.settle_object(object, &Isometry3::identity()).unwrap();
        let b = rapier.settle(object, &Isometry3::identity());
        (mj.trial(&a, grasp).result, rapier.run_trial(&b, grasp).result)
    }

    #[test]
    fn the_same_grasp_gets_the_same_label_rule_in_both_engines() {
        let even = bar((1000.0, 0.8), (1000.0, 0.8));
        // Across the middle, where the center of mass is: lifted and held.
        assert_eq!(both(&even, &across_y(0.0, 0.01)), (TrialResult::Success, TrialResult::Success));
        // 5 cm beside the bar: the fingers close on nothing.
        assert_eq!(both(&even, &across_y(0.06, 0.01)), (TrialResult::Missed, TrialResult::Missed));
        // Below the table top, or with a finger coming down on the bar: never tried.
        assert_eq!(both(&even, &across_y(0.0, -0.001)), (TrialResult::ApproachCollision, TrialResult::ApproachCollision));
        let along = WorldGrasp { axis_in_world: nalgebra::Vector3::x_axis(), width_m: 0.005, ..across_y(0.0, 0.01) };
        assert_eq!(both(&even, &along), (TrialResult::ApproachCollision, TrialResult::ApproachCollision));
        // At the foam end of a foam-and-tungsten bar, slippery: the bar swings out of the hand.
        let lopsided = bar((30.0, 0.05), (19_000.0, 0.05));
        let (mj, rapier) = both(&lopsided, &across_y(-0.015, 0.01));
        assert!(!matches!(mj, TrialResult::Success) && !matches!(rapier, TrialResult::Success), "{mj:?} {rapier:?}");
    }

    #[test]
    fn a_collected_objects_grasps_agree_across_engines_where_geometry_decides() {
        let config = SimConfig::default();
        let object = Collector::seeded(&letter("T", 4), 7);
        let mut rapier = Collector::new(&config, condex_camera::CameraIntrinsics::realsense_640x480());
        let trials = rapier.collect(&object).unwrap();
        let mut mj = Collector::with_engine(MujocoSimulator::new(&config).unwrap(), condex_camera::CameraIntrinsics::realsense_640x480());
        let grasps: Vec<WorldGrasp> = trials.trials.iter().map(|t| t.grasp_in_world).collect();
        let outcomes = mj.rerun(&object, &Collector::placement(&object), &grasps).unwrap();
        assert_eq!(outcomes.len(), trials.trials.len());
        let collides = |r: TrialResult| r == TrialResult::ApproachCollision;
        let mut agree = 0;
        for (m, t) in outcomes.iter().zip(&trials.trials) {
            // Settled within a millimeter of each other, the approach check sees the same.
            assert_eq!(collides(m.result), collides(t.outcome.result), "{:?} vs {:?}", m, t.outcome);
            agree += (m.success() == t.outcome.success()) as usize;
        }
        assert!(agree * 10 >= trials.trials.len() * 6, "{agree} of {} labels agree", trials.trials.len());
    }
}
