//! The cell's motion side on a simulated FR3: `arm-control` and `trajectory` as real
//! processes over iceoryx2, with `config/cell-franka.toml` pointed at franka-sim 1.1.7 (an
//! independent server of the Franka network protocol, which enforces the robot's motion
//! limits and communication constraints and aborts a motion with a reflex where a real FR3
//! would). A pick from a `GraspCommand` runs and the hand grasps the simulator's object; a
//! kill -9 of `trajectory` mid-motion and an e-stop mid-motion each end in a stop within the
//! limits with no reflex; a setpoint step no robot could follow is clamped by the enforcer
//! (the clamp counter shows it) and reaches the robot as a motion it accepts; a robot lost
//! mid-motion is a fault and an error exit, never a hang. With a Robotiq 2F-85 on the flange
//! instead of the hand (the register model of `scripts/robotiq-sim`, over RTU-over-TCP), the
//! same pick grasps the model's object.
//!
//! franka-sim's ports are fixed, so the tests run one at a time. Outside CI they are skipped
//! where franka-sim is not installed (`scripts/franka-sim/setup.sh`).

mod common;

#[path = "../../condex-hw-franka/tests/support/franka_sim.rs"]
mod franka_sim;
#[path = "../../condex-hw-robotiq/tests/support/robotiq_sim.rs"]
mod robotiq_sim;

use common::NodeProcess;
use condex_bus::{Bus, Topics};
use condex_motion::RobotModel;
use condex_msgs::{ArmMode, ArmState, EStop, GraspCommand, GraspOutcome, GripperState, JointSetpoints, Phase, Pose, SETPOINT_CHUNK};
use franka_sim::FrankaSim;
use nalgebra::{Isometry3, Translation3};
use robotiq_sim::RobotiqSim;
use std::path::{Path, PathBuf};
use std::sync::Mutex;
use std::time::Duration;

static ONE_AT_A_TIME: Mutex<()> = Mutex::new(());

/// The width of the object franka-sim puts between the fingers, m.
const OBJECT_WIDTH_M: f64 = 0.03;

/// `config/cell-franka.toml`, pointed at franka-sim on 127.0.0.1 without the real-time
/// requirement, written into `dir`.
/// With `robotiq`, the gripper is a Robotiq on that port instead of the hand.
fn franka_config(dir: &Path, robotiq: Option<&str>) -> PathBuf {
    let text = std::fs::read_to_string(common::repo("config/cell-franka.toml")).unwrap();
    let mut text = text.replace("host = \"172.16.0.2\"", "host = \"127.0.0.1\"").replace("realtime = \"enforce\"", "realtime = \"ignore\"");
    assert!(
        text.contains("host = \"127.0.0.1\"") && text.contains("realtime = \"ignore\""),
        "config/cell-franka.toml changed its [hardware.franka]"
    );
    if let Some(port) = robotiq {
        text = text.replacen("gripper = \"franka\"", "gripper = \"robotiq\"", 1).replacen(
            "\n[bus]",
            &format!("\n[hardware.robotiq]\nport = \"{port}\"\nopen_count = 3\nclosed_count = 228\n\n[bus]"),
            1,
        );
    }
    let path = dir.join("cell-franka-sim.toml");
    std::fs::write(&path, text).unwrap();
    path
}

/// franka-sim, then arm-control and trajectory on the Franka config; logs in
/// `target/test-logs/cell_franka/<tag>/`.
struct FrankaCell {
    sim: FrankaSim,
    /// The gripper model, when a Robotiq takes the hand's place (killed on drop).
    _robotiq: Option<RobotiqSim>,
    nodes: Vec<NodeProcess>,
    bus: Bus,
    topics: Topics,
}

impl FrankaCell {
    fn start(tag: &str) -> Option<Self> {
        Self::start_with(tag, None)
    }

    /// With `robotiq`, a Robotiq 2F-85 model holding the object takes the hand's place.
    fn start_with(tag: &str, robotiq: Option<RobotiqSim>) -> Option<Self> {
        let sim = FrankaSim::start(&["--gripper-object-width", &OBJECT_WIDTH_M.to_string()])?;
        let ns = format!("it-fr3-{tag}-{}", std::process::id());
        let logs = common::test_log_dir(&format!("cell_franka/{tag}"));
        let config = franka_config(&logs, robotiq.as_ref().map(|r| r.port.as_str()));
        let config = config.to_str().unwrap();
        let nodes = ["arm-control", "trajectory"].iter().map(|n| NodeProcess::spawn_with(n, &ns, &logs, &["--config", config])).collect();
        let bus = Bus::open("test-observer", &ns).unwrap();
        let cell = Self { sim, _robotiq: robotiq, nodes, bus, topics: Topics::default() };
        cell.wait_ready();
        Some(cell)
    }

    fn wait_ready(&self) {
        let hb = self.bus.subscriber::<condex_msgs::Heartbeat>(&self.topics.heartbeat).unwrap();
        let arm = self.bus.subscriber::<ArmState>(&self.topics.arm_state).unwrap();
        let mut seen = std::collections::HashSet::new();
        self.wait("both nodes' heartbeats and the arm idle", Duration::from_secs(120), || {
            while let Some(h) = hb.receive().unwrap() {
                seen.insert(h.node.as_str().to_string());
            }
            let idle = arm.latest().unwrap().is_some_and(|s| s.mode == ArmMode::Idle.code());
            (idle && seen.contains("arm-control") && seen.contains("trajectory")).then_some(())
        });
    }

    /// Waits like `common::wait_for`, and on a timeout fails with every log.
    fn wait<T>(&self, what: &str, timeout: Duration, f: impl FnMut() -> Option<T>) -> T {
        common::try_wait_for(timeout, f).unwrap_or_else(|| panic!("timed out after {timeout:?} waiting for {what}\n{}", self.logs()))
    }

    fn logs(&self) -> String {
        let nodes: String = self.nodes.iter().map(|n| format!("--- {} ---\n{}\n", n.name, n.log_text())).collect();
        format!("{nodes}--- franka-sim ---\n{}", self.sim.log_text())
    }

    /// franka-sim's account of a reflex: it logs each abort of a motion it refused.
    fn assert_no_reflex(&self) {
        let sim = self.sim.log_text();
        assert!(!sim.contains("aborting the motion"), "franka-sim aborted a motion\n{}", self.logs());
        let arm_control = self.nodes[0].log_text();
        assert!(!arm_control.contains("reflex"), "arm-control saw a reflex\n{}", self.logs());
    }

    /// A top-down grasp on a table 0.5 m in front of the FR3 (its home TCP orientation), of
    /// the simulator's object width.
    fn send_grasp(&self, publisher: &mut condex_bus::Publisher<GraspCommand>, grasp_id: u64) {
        let robot = RobotModel::Fr3.robot();
        let home = robot.fk(&robot.home());
        let grasp_in_base = Isometry3::from_parts(Translation3::new(0.5, 0.0, 0.1), home.rotation);
        publisher
            .send_with(|m| {
                m.grasp_id = grasp_id;
                m.object_id = 1;
                m.attempt = 1;
                m.quality = 1.0;
                m.grasp_in_base = Pose::from_isometry(&grasp_in_base);
                m.width_m = OBJECT_WIDTH_M;
                m.depth_m = 0.5;
            })
            .unwrap();
    }

    fn grasp_publisher(&self) -> condex_bus::Publisher<GraspCommand> {
        self.bus.publisher::<GraspCommand>(&self.topics.grasp_command, "fr3_link0").unwrap()
    }

    /// The first arm state for which `f` holds, within `timeout`.
    fn wait_state(
        &self,
        what: &str,
        timeout: Duration,
        arm: &condex_bus::Subscriber<ArmState>,
        mut f: impl FnMut(&ArmState) -> bool,
    ) -> ArmState {
        self.wait(what, timeout, || {
            while let Some(s) = arm.receive().unwrap() {
                if f(&s) {
                    return Some(*s);
                }
            }
            None
        })
    }
}

fn fastest_joint(s: &ArmState) -> f64 {
    s.dq.iter().map(|v| v.abs()).fold(0.0, f64::max)
}

#[test]
fn a_pick_on_the_simulated_fr3_runs_through_trajectory_and_the_hand_grasps() {
    let _one = ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    let Some(cell) = FrankaCell::start("pick") else { return };
    pick(&cell);
}

#[test]
fn a_pick_on_the_simulated_fr3_with_a_robotiq_2f85_grasps_the_models_object() {
    let _one = ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    let object_mm = (OBJECT_WIDTH_M * 1e3).to_string();
    let Some(robotiq) = RobotiqSim::start(&["--activation-s", "0.5", "--object-width-mm", &object_mm]) else { return };
    let Some(cell) = FrankaCell::start_with("pick-robotiq", Some(robotiq)) else { return };
    pick(&cell);
    let log = cell.nodes[0].log_text();
    assert!(log.contains("Robotiq 2F-85 at tcp://127.0.0.1:") && log.contains("active after"), "{}", cell.logs());
}

/// One pick from a grasp command to home, with the gripper holding the object in the lift.
fn pick(cell: &FrankaCell) {
    let arm = cell.bus.subscriber::<ArmState>(&cell.topics.arm_state).unwrap();
    let gripper = cell.bus.subscriber::<GripperState>(&cell.topics.gripper_state).unwrap();
    let outcomes = cell.bus.subscriber::<GraspOutcome>(&cell.topics.grasp_outcome).unwrap();
    let mut grasps = cell.grasp_publisher();
    cell.send_grasp(&mut grasps, 1);
    let (mut phases, mut held_during_lift, mut fastest) = (Vec::new(), false, 0.0f64);
    let outcome = cell.wait("the grasp outcome", Duration::from_secs(90), || {
        while let Some(s) = arm.receive().unwrap() {
            assert_ne!(
                s.mode,
                ArmMode::Faulted.code(),
                "the arm faulted mid-pick: q {:?}, commanded {:?}\n{}",
                s.q,
                s.q_commanded,
                cell.logs()
            );
            let phase = Phase::from_code(s.phase).unwrap();
            if phases.last() != Some(&phase) {
                phases.push(phase);
            }
            fastest = fastest.max(fastest_joint(&s));
            if phase == Phase::Lift {
                held_during_lift |= gripper.latest().unwrap().is_some_and(|g| g.object_detected == 1);
            }
        }
        outcomes.receive().unwrap().map(|o| *o)
    });
    assert_eq!(outcome.grasp_id, 1);
    assert_eq!(outcome.success, 1, "the hand holds the simulated object: width {} m\n{}", outcome.width_m, cell.logs());
    assert!((outcome.width_m - OBJECT_WIDTH_M).abs() < 2e-3, "the fingers stopped on the object: {} m", outcome.width_m);
    assert!(held_during_lift, "{}", cell.logs());
    assert!(phases.len() >= 5, "the phases seen: {phases:?}");
    assert_eq!(&phases[..5], &[Phase::None, Phase::ToPregrasp, Phase::Approach, Phase::Close, Phase::Lift]);
    assert!(fastest > 0.2, "the arm really moved: fastest joint {fastest} rad/s");
    // It ends at home, at rest, no command clamped (a planned motion needs none), no reflex.
    let end = cell.wait_state("the motion to finish", Duration::from_secs(90), &arm, |s| {
        s.mode == ArmMode::Idle.code() && s.phase == Phase::None.code() && s.grasp_id == 1 && s.joints_still()
    });
    let home = RobotModel::Fr3.robot().home();
    let off_home = (0..7).map(|j| (end.q_commanded[j] - home[j]).abs()).fold(0.0, f64::max);
    assert!(off_home < 1e-3, "the pick ends at home: {off_home} rad off");
    // A planned motion needs no clamping, but for a few commands after each robot tick the
    // loop missed (the motion then catches up within the limits).
    assert!(
        end.commands_clamped <= 20 * end.cycles_missed,
        "{} clamps for {} missed ticks\n{}",
        end.commands_clamped,
        end.cycles_missed,
        cell.logs()
    );
    assert_eq!(end.setpoints_rejected, 0, "{}", cell.logs());
    cell.assert_no_reflex();
}

/// Waits until the arm moves fast in a pick, then does `interrupt`; the arm must brake into
/// `stopped_mode` within the robot's acceleration limit, stand still, and raise no reflex.
/// `None` where franka-sim is not installed.
fn interrupt_a_pick(tag: &str, stopped_mode: ArmMode, interrupt: impl FnOnce(&mut FrankaCell)) -> Option<FrankaCell> {
    let mut cell = FrankaCell::start(tag)?;
    let arm = cell.bus.subscriber::<ArmState>(&cell.topics.arm_state).unwrap();
    let mut grasps = cell.grasp_publisher();
    cell.send_grasp(&mut grasps, 1);
    cell.wait_state("the arm to move fast", Duration::from_secs(60), &arm, |s| fastest_joint(s) > 0.2);
    interrupt(&mut cell);
    let a_max = RobotModel::Fr3.robot().limits().acceleration;
    let mut window: Vec<ArmState> = Vec::new();
    let mut modes = Vec::new();
    let stopped = cell.wait_state(&format!("a stop into {stopped_mode:?}"), Duration::from_secs(10), &arm, |s| {
        let mode = ArmMode::from_code(s.mode).unwrap();
        if modes.last() != Some(&mode) {
            modes.push(mode);
        }
        if window.last().is_some_and(|p| p.control_time_ns + 1_000_000 != s.control_time_ns) {
            window.clear();
        }
        window.push(*s);
        if window.len() > 3 {
            window.remove(0);
        }
        let [a, b, c] = &window[..] else { return false };
        // Over three consecutive robot ticks the commands' acceleration stays within the
        // limit, braking included.
        for (j, limit) in a_max.iter().enumerate() {
            let acc = (c.q_commanded[j] - 2.0 * b.q_commanded[j] + a.q_commanded[j]) / 1e-6;
            assert!(acc.abs() <= limit * (1.0 + 1e-6) + 1e-6, "joint {} accelerated at {acc} rad/s^2 in {mode:?}", j + 1);
        }
        // Stopped: in the mode, the command standing from one tick to the next.
        mode == stopped_mode && b.q_commanded == c.q_commanded
    });
    assert!(modes.len() > 1, "it went from moving to stopped: {modes:?}");
    // The command stands for a second after, the arm stays where it was stopped, and the
    // robot never refused a command. (Holding a constant command, franka-sim's arm keeps a
    // small limit cycle of its own in some postures, up to about 0.01 rad and 0.3 rad/s at
    // joint 2: its joint servo's, not the command's, so the check is on position.)
    let mut worst_off_rad = 0.0f64;
    let started = std::time::Instant::now();
    while started.elapsed() < Duration::from_secs(1) {
        let s = cell.wait_state("a fresh arm state", Duration::from_secs(2), &arm, |_| true);
        assert_eq!(s.mode, stopped_mode.code(), "{}", cell.logs());
        let moved = (0..7).map(|j| (s.q_commanded[j] - stopped.q_commanded[j]).abs()).fold(0.0, f64::max);
        assert!(moved < 1e-9, "no command moved after the stop: {moved} rad\n{}", cell.logs());
        worst_off_rad = worst_off_rad.max((0..7).map(|j| (s.q[j] - s.q_commanded[j]).abs()).fold(0.0, f64::max));
    }
    assert!(worst_off_rad < 0.03, "the arm stays where it stopped: {worst_off_rad} rad off\n{}", cell.logs());
    cell.assert_no_reflex();
    Some(cell)
}

#[test]
fn killing_trajectory_mid_motion_on_the_simulated_fr3_is_a_controlled_stop_with_no_reflex() {
    let _one = ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    // On the way to the pregrasp (the hand empty), a lost motion ends idle where the arm
    // stopped, with no reset by hand.
    let Some(cell) = interrupt_a_pick("kill-traj", ArmMode::Idle, |cell| cell.nodes[1].kill9()) else { return };
    let logs = cell.logs();
    assert!(logs.contains("setpoints stopped while moving") && logs.contains("the lost motion is void"), "{logs}");
}

#[test]
fn an_estop_mid_motion_on_the_simulated_fr3_brakes_within_the_limits_with_no_reflex() {
    let _one = ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    // The e-stop's publisher outlives the stop (a sample whose publisher is gone before the
    // subscriber maps it is lost).
    let mut estop = None;
    let Some(cell) = interrupt_a_pick("estop", ArmMode::EStopped, |cell| {
        let mut p = cell.bus.publisher::<EStop>(&cell.topics.estop, "").unwrap();
        p.send_with(|m| m.engaged = 1).unwrap();
        estop = Some(p);
    }) else {
        return;
    };
    assert!(cell.logs().contains("e-stop engaged"), "{}", cell.logs());
}

#[test]
fn a_setpoint_step_no_robot_could_follow_is_clamped_before_the_fr3() {
    let _one = ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    let Some(cell) = FrankaCell::start("clamp") else { return };
    let arm = cell.bus.subscriber::<ArmState>(&cell.topics.arm_state).unwrap();
    let start = cell.wait_state("a fresh arm state", Duration::from_secs(2), &arm, |s| s.joints_still());
    assert_eq!(start.commands_clamped, 0);
    // A faulty planner's chunk: it starts where the arm is commanded, then steps joint 4 by
    // 0.03 rad in one tick (franka-sim aborts such a command with a discontinuity reflex).
    let mut setpoints = cell.bus.publisher::<JointSetpoints>(&cell.topics.setpoints, "fr3_link0").unwrap();
    let step_rad = 0.03;
    let mut target = start.q_commanded;
    target[3] += step_rad;
    let send = |setpoints: &mut condex_bus::Publisher<JointSetpoints>| {
        setpoints
            .send_with(|m| {
                m.grasp_id = 7;
                m.t0_ns = start.control_time_ns + 50_000_000;
                m.dt_ns = 1_000_000;
                m.count = SETPOINT_CHUNK as u32;
                m.last = 1;
                for i in 0..SETPOINT_CHUNK {
                    m.q[i] = if i < 10 { start.q_commanded } else { target };
                    m.phase[i] = Phase::ToPregrasp.code();
                }
            })
            .unwrap()
    };
    // The enforcer moves the arm there within the limits: the clamp counter shows each
    // clamped command, and the robot follows with no reflex. The chunk is sent again every
    // 10 ms, as the trajectory node streams (arm-control stops a motion whose chunks stop).
    let mut last_sent = std::time::Instant::now() - Duration::from_secs(1);
    let arrived = cell.wait_state("the arm at the step's target", Duration::from_secs(10), &arm, |s| {
        assert_ne!(s.mode, ArmMode::Faulted.code(), "the arm faulted\n{}", cell.logs());
        if last_sent.elapsed() > Duration::from_millis(10) {
            send(&mut setpoints);
            last_sent = std::time::Instant::now();
        }
        (s.q[3] - target[3]).abs() < 2e-3 && s.joints_still() && s.mode == ArmMode::Idle.code()
    });
    assert!(arrived.commands_clamped > 10, "the step was clamped: {} commands", arrived.commands_clamped);
    assert_eq!(arrived.setpoints_rejected, 0, "the chunk was taken, not rejected");
    assert!(cell.nodes[0].log_text().contains("clamped a command to the joint limits: joint 4"), "{}", cell.logs());
    cell.assert_no_reflex();
}

#[test]
fn losing_the_robot_mid_motion_is_a_fault_and_never_a_hang() {
    let _one = ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    let Some(mut cell) = FrankaCell::start("lost") else { return };
    let arm = cell.bus.subscriber::<ArmState>(&cell.topics.arm_state).unwrap();
    let mut grasps = cell.grasp_publisher();
    cell.send_grasp(&mut grasps, 1);
    cell.wait_state("the arm to move fast", Duration::from_secs(60), &arm, |s| fastest_joint(s) > 0.2);
    // The robot goes away mid-motion (its controller killed, the link gone).
    let _ = cell.sim.child.kill();
    let _ = cell.sim.child.wait();
    let lost = std::time::Instant::now();
    // arm-control says so within seconds: it faults, or stops with an error naming the robot.
    let noticed = common::try_wait_for(Duration::from_secs(10), || {
        while let Some(s) = arm.receive().unwrap() {
            if s.mode == ArmMode::Faulted.code() {
                return Some("faulted".to_string());
            }
        }
        cell.nodes[0].child.try_wait().unwrap().map(|status| format!("exited with {status}"))
    });
    let how = noticed.unwrap_or_else(|| panic!("arm-control did not notice the lost robot in 10 s\n{}", cell.logs()));
    let log = cell.nodes[0].log_text();
    let said = log.lines().find(|l| l.contains("ERROR") && l.contains("franka fr3 at 127.0.0.1"));
    assert!(said.is_some(), "an error names the robot ({how}, {:.1} s after)\n{log}", lost.elapsed().as_secs_f64());
    if how.starts_with("exited") {
        assert!(!cell.nodes[0].child.try_wait().unwrap().unwrap().success(), "a lost robot is an error exit\n{log}");
    }
}
