//! The `sim-hw` node: the simulated hardware. A 1 kHz loop steps the rapier cell world with
//! the gripper at the forward kinematics of the newest joint command and publishes joint and
//! gripper state; a camera thread renders the table and object at `camera_rate_hz` and
//! publishes raw u16 depth frames, written in place in shared memory. No joint command for
//! `hold_after_ms` and the arm holds still. An object that leaves the table is put back; the
//! next object is placed once the arm is back home after the last attempt on the current one.
//! With a real arm and gripper, only the camera and the object are simulated: no physics
//! loop, and the next object is placed as soon as the last attempt on the current one ends.

use super::NodeContext;
use crate::config::{ArmBackend, GripperBackend, SimHwConfig, SpherePlace};
use crate::runner::{Flow, Late, Node, Pace, Telemetry, Tick};
use anyhow::{Context, Result};
use condex_bus::{Bus, Publisher, Subscriber};
use condex_hw::GripperSetpoint;
use condex_hw::rt::Ticker;
use condex_hw_sim::{SimCamera, SimHardware};
use condex_motion::Joints;
use condex_msgs::{GraspOutcome, GripperCommand, GripperState, JointCommand, JointState, RawDepthFrame};
use condex_sim::collect::Collector;
use condex_sim::render::Mesh;
use condex_sim::{DatasetKind, ObjectModel, SimConfig};
use nalgebra::Isometry3;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};

/// The object is more than 20 cm (in the table plane) from where it was placed, or more than
/// 5 cm above it.
fn out_of_place(pose: Option<nalgebra::Isometry3<f64>>, placement: &nalgebra::Isometry3<f64>) -> bool {
    pose.is_some_and(|p| {
        let d = p.translation.vector - placement.translation.vector;
        d.xy().norm() > 0.2 || d.z > 0.05
    })
}

/// The `n`-th configured Letters object: categories cycle, instances count up.
pub fn configured_object(cfg: &SimHwConfig, sim: &SimConfig, n: usize) -> Result<ObjectModel> {
    let category = &cfg.object_categories[n % cfg.object_categories.len()];
    let instance = cfg.object_instance + (n / cfg.object_categories.len()) as u32;
    let set = condex_sim::objects::generate(DatasetKind::Letters, false, Some(instance + 1), cfg.object_seed, sim);
    set.into_iter()
        .map(|(o, _)| o)
        .find(|o| &o.category == category && o.instance == instance)
        .with_context(|| format!("field `sim_hw.object_categories`: no Letters {category} instance {instance}"))
}

pub struct SimHw {
    cfg: SimHwConfig,
    sim: SimConfig,
    hw: SimHardware,
    home: Joints,
    object_index: usize,
    object: ObjectModel,
    placement: Isometry3<f64>,
    max_attempts: u32,
    outcomes: Subscriber<GraspOutcome>,
    commands: Subscriber<JointCommand>,
    gripper_commands: Subscriber<GripperCommand>,
    joint_state: Publisher<JointState>,
    gripper_state: Publisher<GripperState>,
    /// What the camera thread renders, and from where.
    view: Arc<Mutex<View>>,
    /// The calibration sphere and its place, when configured.
    sphere: Option<(Mesh, SpherePlace)>,
    /// The camera on the TCP (`sim_hw.camera_on_tcp`), when it rides there.
    tcp_from_camera: Option<Isometry3<f64>>,
    stop_camera: Arc<AtomicBool>,
    camera: Option<std::thread::JoinHandle<Result<()>>>,
    swap_pending: bool,
    still_cycles: u32,
    failed_since_placed: bool,
    /// Neither the arm nor the gripper is simulated: only the camera and the object, with no
    /// 1 kHz physics (a real arm is not in the simulated world).
    camera_only: bool,
    world_from_base: Isometry3<f64>,
}

/// The bookkeeping rate of a camera-only `sim-hw`, Hz.
const CAMERA_ONLY_RATE_HZ: f64 = 100.0;

/// What the camera thread renders: the scene in the world, and the camera's pose when it
/// rides on the arm (otherwise its fixed calibration's).
#[derive(Default)]
struct View {
    scene: Option<Arc<Mesh>>,
    world_from_camera: Option<Isometry3<f64>>,
}

/// What the camera renders: the object, and the calibration sphere on the TCP or in the cell.
fn scene_of(hw: &SimHardware, world_from_base: &Isometry3<f64>, sphere: Option<&(Mesh, SpherePlace)>) -> Option<Arc<Mesh>> {
    let mut mesh = hw.world().object_mesh_in_world();
    if let Some((ball, place)) = sphere {
        let center = match place {
            SpherePlace::OnTcp(c) => hw.world_from_tcp() * nalgebra::Point3::from(*c),
            SpherePlace::InBase(c) => world_from_base * c,
        };
        mesh.get_or_insert_with(Mesh::default).append(ball, &Isometry3::translation(center.x, center.y, center.z));
    }
    mesh.map(Arc::new)
}

impl SimHw {
    /// The camera's object with a real arm: after a success or the last failed attempt, the
    /// next object takes the table at once (the real arm holds the last one).
    fn camera_only_step(&mut self) -> Result<Flow> {
        while let Some(o) = self.outcomes.receive()? {
            if o.success == 1 || o.attempt >= self.max_attempts {
                self.object_index += 1;
                self.object = configured_object(&self.cfg, &self.sim, self.object_index)?;
                self.placement = Collector::placement(&self.object);
                self.hw.set_object(&self.object, &self.placement);
                self.view.lock().expect("view lock").scene = scene_of(&self.hw, &self.world_from_base, self.sphere.as_ref());
                tracing::info!("object {} on the table", self.object.name);
            }
        }
        Ok(Flow::Continue)
    }
}

impl Node for SimHw {
    const NAME: crate::NodeName = crate::NodeName::SimHw;

    fn open(ctx: &NodeContext) -> Result<Option<Self>> {
        let cfg = ctx.config.sim_hw.clone();
        let sim = ctx.sim.clone();
        let robot = ctx.robot.clone();
        let home = robot.home();
        let dt_s = 1.0 / cfg.rate_hz;
        let mut hw = SimHardware::new(&sim, robot, ctx.config.world_from_base(), home, dt_s, cfg.hold_after_ms);
        hw.set_command_period_s(1.0 / ctx.config.arm_control.rate_hz);
        let object = configured_object(&cfg, &sim, 0)?;
        let placement = Collector::placement(&object);
        hw.set_object(&object, &placement);
        tracing::info!("object {} on the table", object.name);
        let outcomes = ctx.bus.subscriber::<GraspOutcome>(&ctx.topics.grasp_outcome)?;
        let commands = ctx.bus.subscriber::<JointCommand>(&ctx.topics.hw_joint_command)?;
        let gripper_commands = ctx.bus.subscriber::<GripperCommand>(&ctx.topics.hw_gripper_command)?;
        let joint_state = ctx.bus.publisher::<JointState>(&ctx.topics.hw_joint_state, ctx.base_frame())?;
        let gripper_state = ctx.bus.publisher::<GripperState>(&ctx.topics.hw_gripper_state, ctx.hand_frame())?;

        // The camera renders on its own thread (1.6 ms a frame would break the 1 kHz loop).
        let sphere = cfg.calibration_sphere.map(|c| {
            let place = c.place();
            match place {
                SpherePlace::OnTcp(p) => tracing::info!("a calibration sphere of {} m at {:?} m on the TCP", c.diameter_m, p.as_slice()),
                SpherePlace::InBase(p) => {
                    tracing::info!("a calibration sphere of {} m fixed at {:?} m in the base", c.diameter_m, p.coords.as_slice())
                }
            }
            (Mesh::sphere(c.diameter_m / 2.0), place)
        });
        let tcp_from_camera = match &cfg.camera_on_tcp {
            Some(pose) => {
                let iso = pose.to_isometry().map_err(|m| anyhow::anyhow!("field `sim_hw.camera_on_tcp`: {m}"))?;
                tracing::info!("the simulated camera rides on the TCP (tcp_from_camera {iso})");
                Some(iso)
            }
            None => None,
        };
        let world_from_base = ctx.config.world_from_base();
        let view = View {
            scene: scene_of(&hw, &world_from_base, sphere.as_ref()),
            world_from_camera: tcp_from_camera.map(|x| hw.world_from_tcp() * x),
        };
        let view = Arc::new(Mutex::new(view));
        let stop_camera = Arc::new(AtomicBool::new(false));
        let camera = {
            let (view, stop) = (view.clone(), stop_camera.clone());
            let (namespace, topic, rate) = (ctx.config.bus.namespace.clone(), ctx.topics.raw_depth.clone(), cfg.camera_rate_hz);
            let calibration = condex_camera::CameraCalibration::sim_default();
            let (noise, nice) = (sim.camera.noise, cfg.camera_nice);
            std::thread::Builder::new().name("camera".into()).spawn(move || -> Result<()> {
                if nice != 0 {
                    crate::runner::set_nice("the simulated camera's thread ", nice, "sim_hw.camera_nice");
                }
                let bus = Bus::open("sim-hw-camera", &namespace)?;
                let mut frames = bus.publisher::<RawDepthFrame>(&topic, "camera_depth_optical_frame")?;
                let mut camera = SimCamera::new(calibration, noise, 0);
                let mut ticker = Ticker::new(1.0 / rate, 0);
                let fixed = camera.calibration.world_from_camera;
                while !stop.load(Ordering::Relaxed) {
                    ticker.wait();
                    let (mesh, pose) = {
                        let v = view.lock().expect("view lock");
                        (v.scene.clone(), v.world_from_camera)
                    };
                    camera.calibration.world_from_camera = pose.unwrap_or(fixed);
                    let img = camera.render(mesh.as_deref());
                    frames.send_with(|f| SimCamera::write_raw(&img, f))?;
                }
                Ok(())
            })?
        };
        Ok(Some(Self {
            max_attempts: ctx.config.grasp_planner.max_attempts,
            cfg,
            sim,
            hw,
            home,
            object_index: 0,
            object,
            placement,
            outcomes,
            commands,
            gripper_commands,
            joint_state,
            gripper_state,
            view,
            sphere,
            tcp_from_camera,
            world_from_base,
            stop_camera,
            camera: Some(camera),
            swap_pending: false,
            still_cycles: 0,
            failed_since_placed: false,
            camera_only: ctx.config.hardware.arm != ArmBackend::Sim && ctx.config.hardware.gripper != GripperBackend::Sim,
        }))
    }

    fn pace(&self) -> Pace {
        if self.camera_only {
            return Pace::Fixed { period_s: 1.0 / CAMERA_ONLY_RATE_HZ, spin_us: 0, late: Late::Skip, realtime_priority: 0 };
        }
        Pace::Fixed {
            period_s: 1.0 / self.cfg.rate_hz,
            spin_us: self.cfg.spin_us,
            late: Late::CatchUp,
            realtime_priority: self.cfg.realtime_priority,
        }
    }

    fn step(&mut self, _ctx: &NodeContext, tick: Tick, _telemetry: &mut Telemetry) -> Result<Flow> {
        if self.camera_only {
            return self.camera_only_step();
        }
        let cycle = tick.cycle;
        let command = self.commands.latest()?;
        if let Some(g) = self.gripper_commands.latest()? {
            self.hw.command_gripper(&GripperSetpoint::from_msg(&g));
        }
        let hw = &mut self.hw;
        let command = command.map(|c| condex_hw_sim::SimCommand { q: c.q, stamp_ns: c.header.stamp_ns, seq: c.header.seq });
        hw.step(tick.deadline_ns, command.as_ref());
        if let Some(tcp_from_camera) = &self.tcp_from_camera
            && let Ok(mut view) = self.view.try_lock()
        {
            // A wrist camera sees from where the arm is now (while the camera thread holds the
            // view, the next cycle updates it: the 1 kHz loop never waits for it).
            view.world_from_camera = Some(hw.world_from_tcp() * tcp_from_camera);
        }
        let (q, dq) = hw.joints();
        // The simulated device's own state stream: a failed send is an error of the device.
        self.joint_state.send_with(|m| {
            m.q = q;
            m.dq = dq;
        })?;
        let g = hw.gripper();
        self.gripper_state.send_with(|m| {
            m.width_m = g.width_m;
            m.force_n = g.force_n;
            m.moving = g.moving as u8;
            m.object_detected = g.object_detected as u8;
            m.rotation_sensed = 1;
            m.in_hand_rotation_rad = g.in_hand_rotation_rad as f32;
        })?;
        while let Some(o) = self.outcomes.receive()? {
            // A success (the object is in the hand) or the last failed attempt: the next
            // object takes the table once the arm is back at rest (placed earlier, the
            // arm's way home could knock it out of the camera's view).
            if o.success == 1 || o.attempt >= self.max_attempts {
                self.swap_pending = true;
                self.still_cycles = 0;
            }
            self.failed_since_placed |= o.success == 0;
        }
        let (q, dq) = self.hw.joints();
        self.still_cycles = if dq.iter().all(|v| v.abs() < 1e-3) { self.still_cycles + 1 } else { 0 };
        let at_home = q.iter().zip(&self.home).all(|(a, b)| (a - b).abs() < 1e-3);
        let still_s = self.still_cycles as f64 / self.cfg.rate_hz;
        // Still at home for 100 ms (well inside the planner's settle_ms of 300 ms, so its
        // first frame shows the new object); or still anywhere for 3 s (a stopped motion).
        let settled = (at_home && still_s >= 0.1) || still_s >= 3.0;
        if self.swap_pending && settled {
            self.swap_pending = false;
            self.object_index += 1;
            self.object = configured_object(&self.cfg, &self.sim, self.object_index)?;
            self.placement = Collector::placement(&self.object);
            self.hw.set_object(&self.object, &self.placement);
            self.failed_since_placed = false;
            tracing::info!("object {} on the table", self.object.name);
        } else if settled && cycle.is_multiple_of(33) && out_of_place(self.hw.world().world_from_object(), &self.placement) {
            // A failed grasp can carry the object off on a finger or push it away from
            // the camera: the planner would see an empty table and the cell would stall.
            // What a lab technician does: put it back where it was placed.
            tracing::warn!("the object is out of place (carried off or pushed away) with the arm at rest: putting it back");
            self.hw.set_object(&self.object, &self.placement);
        }
        if cycle.is_multiple_of(33) {
            if self.hw.world().object_off_table() {
                if self.swap_pending {
                    // The normal end of a success: the arm placed the object beside the table.
                    tracing::info!("the grasped object was placed off the table: back on its placement until the next object takes it");
                } else if self.failed_since_placed {
                    // A failed grasp that still lifted it (it turned in the hand) places it too.
                    tracing::info!("the object of a failed grasp was placed or dropped off the table: putting it back");
                } else {
                    tracing::warn!("the object left the table: putting it back");
                }
                self.failed_since_placed = false;
                self.hw.set_object(&self.object, &self.placement);
            }
            let scene = scene_of(&self.hw, &self.world_from_base, self.sphere.as_ref());
            // The scene it replaces is dropped after the lock is released.
            let _old = std::mem::replace(&mut self.view.lock().expect("view lock").scene, scene);
        }
        Ok(Flow::Continue)
    }

    fn stop(&mut self, _ctx: &NodeContext, _telemetry: &Telemetry) -> Result<()> {
        self.stop_camera.store(true, Ordering::Relaxed);
        if let Some(camera) = self.camera.take() {
            match camera.join() {
                Ok(r) => r.context("the camera thread")?,
                Err(_) => anyhow::bail!("the camera thread panicked"),
            }
        }
        tracing::info!("stopping: {} limit clamps, {} watchdog holds", self.hw.limit_clamps, self.hw.watchdog_holds);
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::out_of_place;
    use nalgebra::Isometry3;

    #[test]
    fn an_object_nudged_stays_one_carried_or_pushed_away_goes_back() {
        let placed = Isometry3::translation(0.0, 0.0, 0.01);
        assert!(!out_of_place(None, &placed));
        assert!(!out_of_place(Some(Isometry3::translation(0.05, -0.04, 0.012)), &placed), "a failed grasp's nudge is part of the trial");
        assert!(out_of_place(Some(Isometry3::translation(0.05, 0.0, 0.3)), &placed), "carried off on a finger");
        assert!(out_of_place(Some(Isometry3::translation(0.25, 0.0, 0.01)), &placed), "pushed out of the camera's view");
    }
}
