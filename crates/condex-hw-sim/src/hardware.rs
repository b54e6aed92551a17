//! The simulated hardware: a position-controlled Panda whose TCP (forward kinematics of the
//! commanded joints) carries the gripper of the rapier cell world, and the depth camera over
//! the table. The `sim-hw` node steps it at 1 kHz.
//!
//! The arm tracks its position command exactly, one cycle late (the way a well-tuned joint
//! impedance controller looks at 1 kHz); like a real arm it refuses to leave its position
//! limits. Its own watchdog: no command for `hold_after_ms` and the arm holds still.

use condex_camera::{CameraCalibration, DepthImage, DepthNoise};
use condex_hw::GripperSetpoint;
use condex_motion::{Joints, Robot};
use condex_msgs::RawDepthFrame;
use condex_sim::cell::{CellWorld, FingerReading, FingerTarget};
use condex_sim::render::{Mesh, render_depth};
use condex_sim::{ObjectModel, SimConfig};
use nalgebra::Isometry3;

/// A joint command as the simulated arm takes it.
#[derive(Clone, Copy, Debug)]
pub struct SimCommand {
    pub q: Joints,
    /// When it was sent (this host's monotonic clock), ns.
    pub stamp_ns: u64,
    /// Its sequence number: one a cycle of the controller.
    pub seq: u64,
}

pub struct SimHardware {
    robot: Robot,
    world: CellWorld,
    world_from_base: Isometry3<f64>,
    dt_s: f64,
    q: Joints,
    dq: Joints,
    /// The command the arm last took: the joint velocity is the motion over the commands'
    /// own time (a stalled simulator catching up takes the newest command and moves as far as
    /// the commands did, over as long as they did).
    last_command: Option<(u64, u64)>,
    /// The controller's period: each command is one of its cycles.
    command_period_s: f64,
    last_command_ns: Option<u64>,
    hold_after_ns: u64,
    /// Commands the arm refused to follow past its position limits.
    pub limit_clamps: u64,
    /// Times the watchdog made the arm hold (commands stopped).
    pub watchdog_holds: u64,
    holding: bool,
    /// The hand's stroke and force (the sim config's `[gripper]`).
    max_opening_m: f64,
    max_force_n: f64,
}

impl SimHardware {
    pub fn new(config: &SimConfig, robot: Robot, world_from_base: Isometry3<f64>, q0: Joints, dt_s: f64, hold_after_ms: u64) -> Self {
        let world_from_tcp = world_from_base * robot.fk(&q0);
        let world = CellWorld::new(config, dt_s, &world_from_tcp);
        Self {
            robot,
            world,
            world_from_base,
            dt_s,
            q: q0,
            dq: [0.0; 7],
            last_command: None,
            command_period_s: dt_s,
            last_command_ns: None,
            hold_after_ns: hold_after_ms * 1_000_000,
            limit_clamps: 0,
            watchdog_holds: 0,
            holding: true,
            max_opening_m: config.gripper.max_opening_m,
            max_force_n: config.gripper.max_force_n,
        }
    }

    pub fn set_object(&mut self, model: &ObjectModel, world_from_object: &Isometry3<f64>) {
        self.world.set_object(model, world_from_object);
    }

    pub fn world(&self) -> &CellWorld {
        &self.world
    }

    pub fn joints(&self) -> (Joints, Joints) {
        (self.q, self.dq)
    }

    pub fn world_from_tcp(&self) -> Isometry3<f64> {
        self.world_from_base * self.robot.fk(&self.q)
    }

    pub fn gripper(&self) -> FingerReading {
        self.world.fingers()
    }

    /// Like a real hand, the simulated one moves within its stroke and force
    /// (`gripper.max_opening_m`, `gripper.max_force_n`), whatever it is asked.
    pub fn command_gripper(&mut self, setpoint: &GripperSetpoint) {
        let (max_m, max_n) = (self.max_opening_m, self.max_force_n);
        self.world.set_finger_target(match *setpoint {
            GripperSetpoint::Move { width_m, speed_m_s } => {
                FingerTarget::Move { width_m: width_m.clamp(0.0, max_m), speed_m_s: speed_m_s.clamp(0.001, 0.2) }
            }
            GripperSetpoint::Grasp { speed_m_s, force_n, .. } => {
                FingerTarget::Grasp { speed_m_s: speed_m_s.clamp(0.001, 0.2), force_n: force_n.clamp(0.0, max_n) }
            }
            GripperSetpoint::Stop => FingerTarget::Stop,
        });
    }

    /// The period of the controller that sends the commands (default: this simulator's).
    pub fn set_command_period_s(&mut self, period_s: f64) {
        self.command_period_s = period_s;
    }

    /// One 1 kHz cycle at time `now_ns`, with the newest joint command if one arrived.
    ///
    /// The joint velocity it reports is the motion over the controller's cycles between the
    /// commands it took (their sequence numbers, one controller period each): the arm follows
    /// each command in the controller's time, as a robot takes one command a tick of its own
    /// clock, whatever the wall clock did between the sends. So a command that jumps is seen
    /// as the speed it asks for, and a simulator catching up after a stall (taking the newest
    /// of several commands) reports the speed the commands had.
    pub fn step(&mut self, now_ns: u64, command: Option<&SimCommand>) {
        let previous = self.q;
        let mut elapsed_s = self.dt_s;
        match command {
            Some(SimCommand { q: q_cmd, stamp_ns, seq }) if q_cmd.iter().all(|v| v.is_finite()) => {
                if let Some((_, last_seq)) = self.last_command {
                    elapsed_s = seq.saturating_sub(last_seq).max(1) as f64 * self.command_period_s;
                }
                self.last_command = Some((*stamp_ns, *seq));
                let limits = self.robot.limits();
                let clamped = limits.clamp(q_cmd);
                if clamped != *q_cmd {
                    self.limit_clamps += 1;
                }
                self.q = clamped;
                self.last_command_ns = Some(now_ns);
                self.holding = false;
            }
            _ => {
                let silent = self.last_command_ns.is_none_or(|t| now_ns.saturating_sub(t) > self.hold_after_ns);
                if silent && !self.holding {
                    self.holding = true;
                    self.watchdog_holds += 1;
                    tracing::warn!("no joint commands for {} ms: the arm holds still", self.hold_after_ns / 1_000_000);
                }
            }
        }
        for ((dq, q), q_before) in self.dq.iter_mut().zip(&self.q).zip(&previous) {
            *dq = (q - q_before) / elapsed_s;
        }
        let world_from_tcp = self.world_from_tcp();
        self.world.step(&world_from_tcp);
    }

    pub fn is_holding(&self) -> bool {
        self.holding
    }
}

/// The simulated depth camera: renders the table and the object, adds DexNet-form noise, and
/// writes a raw u16 frame in millimeters (0 = no reading), as a RealSense does.
/// The simulated camera's raw unit: 1 mm, a RealSense D435's.
pub const SIM_DEPTH_UNIT_M: f32 = 0.001;

pub struct SimCamera {
    pub calibration: CameraCalibration,
    pub noise: DepthNoise,
    rng: rand_chacha::ChaCha8Rng,
}

impl SimCamera {
    pub fn new(calibration: CameraCalibration, noise: DepthNoise, seed: u64) -> Self {
        use rand::SeedableRng;
        Self { calibration, noise, rng: rand_chacha::ChaCha8Rng::seed_from_u64(seed) }
    }

    pub fn render(&mut self, object_in_world: Option<&Mesh>) -> DepthImage {
        let meshes: Vec<&Mesh> = object_in_world.into_iter().collect();
        let mut img = render_depth(&self.calibration.intrinsics, &self.calibration.world_from_camera, &meshes);
        self.noise.apply(&mut img, &mut self.rng);
        img
    }

    /// Quantizes `img` into a raw frame ([`SIM_DEPTH_UNIT_M`] units).
    pub fn write_raw(img: &DepthImage, out: &mut RawDepthFrame) {
        out.width = img.width;
        out.height = img.height;
        out.depth_unit_m = SIM_DEPTH_UNIT_M;
        for (o, &d) in out.data.iter_mut().zip(&img.depth_m) {
            *o = quantize(d);
        }
    }
}

/// A depth in meters as the raw frame's u16 ([`SIM_DEPTH_UNIT_M`] units, rounded half away
/// from zero, at most `u16::MAX`); 0 (no reading) for zero, negative or no number. Branch
/// free (a frame's loop vectorizes): clamped first, so the rounding works on [0, 65535],
/// where truncation and the fraction are exact.
#[inline]
fn quantize(depth_m: f32) -> u16 {
    let valid = (depth_m > 0.0) & (depth_m < f32::INFINITY);
    let units = if valid { (depth_m / SIM_DEPTH_UNIT_M).min(u16::MAX as f32) } else { 0.0 };
    let t = units as i32;
    (t + ((units - t as f32 >= 0.5) as i32)) as u16
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn quantizing_is_rounding_then_clamping() {
        let defined = |d: f32| if d.is_finite() && d > 0.0 { (d / SIM_DEPTH_UNIT_M).round().clamp(0.0, u16::MAX as f32) as u16 } else { 0 };
        let mut x = 1e-9f32;
        while x < 1e9 {
            let half = (x / SIM_DEPTH_UNIT_M).floor() + 0.5;
            for v in [x, x.next_up(), x.next_down(), half * SIM_DEPTH_UNIT_M, (half * SIM_DEPTH_UNIT_M).next_down(), -x] {
                assert_eq!(quantize(v), defined(v), "{v}");
            }
            x *= 1.07;
        }
        for v in [0.0, -0.0, 0.0005, 0.0015, 65.5349, 65.535, 65.5351, 65.536, 8388.608, f32::MAX, f32::INFINITY, f32::NAN, -f32::NAN] {
            assert_eq!(quantize(v), defined(v), "{v}");
        }
    }

    fn hw() -> SimHardware {
        let robot = Robot::panda();
        let home = robot.home();
        SimHardware::new(&SimConfig::default(), robot, Isometry3::translation(-0.55, 0.0, 0.0), home, 0.001, 20)
    }

    #[test]
    fn the_arm_follows_commands_and_holds_when_they_stop() {
        let mut hw = hw();
        let mut q = hw.joints().0;
        let mut t = 0;
        let cmd = |q: Joints, stamp_ns: u64, seq: u64| Some(SimCommand { q, stamp_ns, seq });
        let mut seq = 0;
        for _ in 0..100 {
            q[0] += 0.0005;
            t += 1_000_000;
            seq += 1;
            hw.step(t, cmd(q, t, seq).as_ref());
        }
        assert_eq!(hw.joints().0, q);
        assert!((hw.joints().1[0] - 0.5).abs() < 1e-9, "dq = 0.0005 rad per ms");
        // After a stall of 6 ms, the first step catching up (its tick 1 ms on) takes the
        // newest command, 6 ms on: it reports the velocity the motion had, not six times it.
        q[0] += 0.003;
        seq += 6;
        hw.step(t + 1_000_000, cmd(q, t + 6_000_000, seq).as_ref());
        assert!((hw.joints().1[0] - 0.5).abs() < 1e-9, "after a stall: {} rad/s", hw.joints().1[0]);
        t += 6_000_000;
        // Two commands in one step, sent 1.9 ms apart (the controller ran late, then on
        // time): two cycles of motion over two periods.
        q[0] += 0.001;
        seq += 2;
        hw.step(t + 1_000_000, cmd(q, t + 1_900_000, seq).as_ref());
        assert!((hw.joints().1[0] - 0.5).abs() < 1e-9, "{} rad/s", hw.joints().1[0]);
        let previous_stamp = t + 1_900_000;
        // A command that jumps (3 mrad in one cycle, sent 3 ms after the one before): the
        // speed it asks for, 3 rad/s, not the 1 rad/s of its wall-clock time.
        q[0] += 0.003;
        seq += 1;
        hw.step(t + 2_000_000, cmd(q, previous_stamp + 3_000_000, seq).as_ref());
        assert!((hw.joints().1[0] - 3.0).abs() < 1e-9, "{} rad/s", hw.joints().1[0]);
        for _ in 0..50 {
            t += 1_000_000;
            hw.step(t, None);
        }
        assert!(hw.is_holding());
        assert_eq!(hw.joints().0, q, "holds where the commands stopped");
        assert_eq!(hw.joints().1, [0.0; 7]);
        assert_eq!(hw.watchdog_holds, 1);
    }

    #[test]
    fn commands_beyond_the_position_limits_are_clamped() {
        let mut hw = hw();
        let mut q = hw.joints().0;
        q[3] = 1.0; // joint 4 must stay below -0.0698 rad
        hw.step(1_000_000, Some(&SimCommand { q, stamp_ns: 1_000_000, seq: 1 }));
        assert!(hw.joints().0[3] <= -0.0698 + 1e-9);
        assert_eq!(hw.limit_clamps, 1);
        q[2] = f64::NAN;
        hw.step(2_000_000, Some(&SimCommand { q, stamp_ns: 2_000_000, seq: 2 }));
        assert!(hw.joints().0.iter().all(|v| v.is_finite()));
    }
}
