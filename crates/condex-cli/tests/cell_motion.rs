//! The cell's motion side as real processes over iceoryx2: `sim-hw` + `arm-control` +
//! `trajectory` execute a scripted grasp on the simulated Letters object and lift it; a
//! kill -9 of `trajectory` mid-motion brings a controlled stop, idle where the arm stopped; a kill -9 of `arm-control`
//! leaves the simulated arm holding still; restarted nodes make the cell work again.
//!
//! The tests run one at a time (each runs two 1 kHz processes on a 2-core machine).

mod common;

use common::{NodeProcess, wait_for};
use condex_bus::{Bus, Topics};
use condex_motion::Robot;
use condex_msgs::{ArmMode, ArmState, GraspCommand, GraspOutcome, JointState, Phase, Pose};
use condex_sim::collect::Collector;
use condex_sim::{DatasetKind, SimConfig};
use nalgebra::{Isometry3, Vector3};
use std::sync::Mutex;
use std::time::Duration;

static ONE_AT_A_TIME: Mutex<()> = Mutex::new(());

/// A grasp on the sim-hw's default object (Letters "S" instance 0, seed 0, at its collection
/// placement) that succeeds in the physics trial, as the TCP pose in the robot base frame.
fn scripted_grasp() -> (Isometry3<f64>, f64) {
    let sim = SimConfig::default();
    let object = condex_sim::objects::generate(DatasetKind::Letters, false, Some(1), 0, &sim)
        .into_iter()
        .map(|(o, _)| o)
        .find(|o| o.category == "S" && o.instance == 0)
        .expect("the default sim-hw object");
    let mut collector = Collector::new(&sim, condex_camera::CameraIntrinsics::realsense_640x480());
    let trials = collector.collect(&object).unwrap();
    let com = object.mass_properties().center_of_mass_m;
    let com_in_world = trials.world_from_object * com;
    let best = trials
        .trials
        .iter()
        .filter(|t| t.outcome.success())
        .min_by(|a, b| {
            let d = |t: &&condex_sim::collect::Trial| (t.grasp_in_world.center_in_world.xy() - com_in_world.xy()).norm();
            d(a).total_cmp(&d(b))
        })
        .expect("a successful trial grasp on the default object");
    let robot = Robot::panda();
    let world_from_base = Isometry3::translation(-0.55, 0.0, 0.0);
    let home_x_in_world = world_from_base.rotation * (robot.fk(&robot.home()).rotation * Vector3::x());
    let tcp_in_world = best.grasp_in_world.tcp_pose(&home_x_in_world);
    (world_from_base.inverse() * tcp_in_world, best.grasp_in_world.width_m)
}

/// The test's own node. Its publishers live as long as it does: a sample whose publisher is
/// gone before the subscriber maps it is lost.
struct Observer {
    bus: Bus,
    topics: Topics,
    grasps: std::cell::RefCell<condex_bus::Publisher<GraspCommand>>,
}

impl Observer {
    fn new(ns: &str) -> Self {
        let bus = Bus::open("test-observer", ns).unwrap();
        let topics = Topics::default();
        let grasps = std::cell::RefCell::new(bus.publisher::<GraspCommand>(&topics.grasp_command, "panda_link0").unwrap());
        Self { bus, topics, grasps }
    }

    fn send_grasp(&self, grasp_id: u64, grasp_in_base: &Isometry3<f64>, width_m: f64) {
        self.grasps
            .borrow_mut()
            .send_with(|m| {
                m.grasp_id = grasp_id;
                m.object_id = 1;
                m.attempt = 1;
                m.quality = 1.0;
                m.grasp_in_base = Pose::from_isometry(grasp_in_base);
                m.width_m = width_m;
                m.depth_m = 0.58;
            })
            .unwrap();
    }
}

fn wait_ready(obs: &Observer) {
    let hb = obs.bus.subscriber::<condex_msgs::Heartbeat>(&obs.topics.heartbeat).unwrap();
    let arm = obs.bus.subscriber::<ArmState>(&obs.topics.arm_state).unwrap();
    let mut seen = std::collections::HashSet::new();
    wait_for("every node's heartbeat and the arm state", Duration::from_secs(120), || {
        while let Some(h) = hb.receive().unwrap() {
            seen.insert(h.node.as_str().to_string());
        }
        let arm_ok = arm.latest().unwrap().is_some_and(|s| s.mode == ArmMode::Idle.code());
        (arm_ok && ["sim-hw", "arm-control", "trajectory"].iter().all(|n| seen.contains(*n))).then_some(())
    });
}

/// Starts the three nodes; their logs go to `target/test-logs/cell_motion/<tag>/` (kept for
/// reading after a failure).
fn start_cell(tag: &str) -> (String, std::path::PathBuf, Vec<NodeProcess>) {
    let ns = format!("it-{tag}-{}", std::process::id());
    let logs = common::test_log_dir(&format!("cell_motion/{tag}"));
    let nodes = ["sim-hw", "arm-control", "trajectory"].iter().map(|n| NodeProcess::spawn(n, &ns, &logs)).collect();
    (ns, logs, nodes)
}

/// Waits like `wait_for`, and on a timeout fails with every node's log.
fn wait_or_logs<T>(what: &str, timeout: Duration, nodes: &[NodeProcess], f: impl FnMut() -> Option<T>) -> T {
    common::try_wait_for(timeout, f).unwrap_or_else(|| panic!("timed out after {timeout:?} waiting for {what}\n{}", logs_of(nodes)))
}

fn logs_of(nodes: &[NodeProcess]) -> String {
    nodes.iter().map(|n| format!("--- {} ---\n{}", n.name, n.log_text())).collect()
}

#[test]
fn the_cell_executes_a_scripted_grasp_and_lifts_the_object() {
    let _one = ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    let (grasp_in_base, width) = scripted_grasp();
    let (ns, _logs, mut nodes) = start_cell("grasp");
    let obs = Observer::new(&ns);
    let arm = obs.bus.subscriber::<ArmState>(&obs.topics.arm_state).unwrap();
    let outcomes = obs.bus.subscriber::<GraspOutcome>(&obs.topics.grasp_outcome).unwrap();
    let gripper = obs.bus.subscriber::<condex_msgs::GripperState>(&obs.topics.gripper_state).unwrap();
    wait_ready(&obs);
    obs.send_grasp(1, &grasp_in_base, width);
    let (mut lift_top_z, mut held_during_lift, mut phases) = (f64::MIN, false, Vec::new());
    let outcome = wait_or_logs("the grasp outcome", Duration::from_secs(60), &nodes, || {
        while let Some(s) = arm.receive().unwrap() {
            let phase = Phase::from_code(s.phase).unwrap();
            if phases.last() != Some(&phase) {
                phases.push(phase);
            }
            if phase == Phase::Lift {
                lift_top_z = lift_top_z.max(s.tcp_in_base.translation_m[2]);
                if let Some(g) = gripper.latest().unwrap() {
                    held_during_lift |= g.object_detected == 1;
                }
            }
        }
        outcomes.receive().unwrap().map(|o| *o)
    });
    let logs = logs_of(&nodes);
    assert_eq!(outcome.grasp_id, 1);
    assert_eq!(outcome.success, 1, "the object was lifted; gripper width {} m\n{logs}", outcome.width_m);
    assert!(held_during_lift, "{logs}");
    assert!(lift_top_z > grasp_in_base.translation.z + 0.14, "lifted 15 cm: top z {lift_top_z}");
    assert_eq!(&phases[..5], &[Phase::None, Phase::ToPregrasp, Phase::Approach, Phase::Close, Phase::Lift][..phases.len().min(5)]);
    // The motion finishes at home, at rest, with no command ever clamped.
    let state = wait_or_logs("the motion to finish", Duration::from_secs(60), &nodes, || {
        arm.latest().unwrap().filter(|s| s.mode == ArmMode::Idle.code() && s.phase == Phase::None.code() && s.grasp_id == 1).map(|s| *s)
    });
    // A planned motion needs no clamping, unless the loop missed cycles (the skipped samples
    // are then caught up within the limits).
    assert!(state.commands_clamped == 0 || state.cycles_missed > 0, "{} clamps\n{}", state.commands_clamped, logs_of(&nodes));
    assert_eq!(state.setpoints_rejected, 0);
    // SIGTERM stops every node cleanly.
    for n in nodes.iter_mut().rev() {
        let status = n.terminate(Duration::from_secs(10)).unwrap_or_else(|| panic!("{} did not stop on SIGTERM", n.name));
        assert!(status.success(), "{} exited with {status}\n{}", n.name, n.log_text());
    }
}

#[test]
fn killing_trajectory_mid_motion_stops_the_arm_within_limits_and_a_restart_recovers() {
    let _one = ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    let (grasp_in_base, width) = scripted_grasp();
    let (ns, logs, mut nodes) = start_cell("kill-traj");
    let obs = Observer::new(&ns);
    let arm = obs.bus.subscriber::<ArmState>(&obs.topics.arm_state).unwrap();
    wait_ready(&obs);
    obs.send_grasp(1, &grasp_in_base, width);
    wait_or_logs("the arm to move fast", Duration::from_secs(30), &nodes, || {
        arm.latest().unwrap().filter(|s| s.dq.iter().map(|v| v.abs()).fold(0.0, f64::max) > 0.2).map(|_| ())
    });
    nodes[2].kill9();
    let robot = Robot::panda();
    let a_max = robot.limits().acceleration;
    let mut window: Vec<ArmState> = Vec::new();
    let mut modes = Vec::new();
    let mut braked = false;
    let state = wait_or_logs("a controlled stop, then idle where the arm stopped", Duration::from_secs(10), &nodes, || {
        while let Some(s) = arm.receive().unwrap() {
            let mode = ArmMode::from_code(s.mode).unwrap();
            if modes.last() != Some(&mode) {
                modes.push(mode);
            }
            if window.last().is_some_and(|p| p.header.seq + 1 != s.header.seq) {
                window.clear();
            }
            window.push(*s);
            if window.len() > 3 {
                window.remove(0);
            }
            if let [a, b, c] = &window[..] {
                // Over three consecutive 1 ms cycles the commands' acceleration stays within
                // the limit, braking included.
                for (j, limit) in a_max.iter().enumerate() {
                    let acc = (c.q_commanded[j] - 2.0 * b.q_commanded[j] + a.q_commanded[j]) / 1e-6;
                    assert!(acc.abs() <= limit * (1.0 + 1e-6) + 1e-6, "joint {} accelerated at {acc} rad/s^2 in {mode:?}", j + 1);
                }
            }
            assert_ne!(mode, ArmMode::Faulted, "a lost motion is no fault of the arm");
            braked |= mode == ArmMode::Stopping;
            if braked && mode == ArmMode::Idle {
                return Some(*s);
            }
        }
        None
    });
    assert_eq!(modes.last(), Some(&ArmMode::Idle), "{modes:?}");
    assert_eq!(state.resets, 1, "the lost motion is void");
    std::thread::sleep(Duration::from_millis(100));
    let rest = arm.latest().unwrap().map(|s| *s).expect("arm state");
    assert_eq!(rest.mode, ArmMode::Idle.code());
    assert_eq!(rest.q_commanded, state.q_commanded, "no motion after the stop");
    assert_eq!(rest.dq, [0.0; 7], "at rest");
    // Restart trajectory: the cell works again, from where the arm stopped, with no reset.
    nodes[2] = NodeProcess::spawn("trajectory", &ns, &logs);
    wait_ready(&obs);
    let outcomes = obs.bus.subscriber::<GraspOutcome>(&obs.topics.grasp_outcome).unwrap();
    obs.send_grasp(2, &grasp_in_base, width);
    let outcome =
        wait_or_logs("the grasp outcome after the restart", Duration::from_secs(60), &nodes, || outcomes.receive().unwrap().map(|o| *o));
    assert_eq!(outcome.grasp_id, 2, "{}", logs_of(&nodes));
    assert!(logs_of(&nodes).contains("setpoints stopped while moving"));
}

#[test]
fn killing_arm_control_leaves_the_sim_arm_holding_and_a_restart_recovers() {
    let _one = ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    let (grasp_in_base, width) = scripted_grasp();
    let (ns, logs, mut nodes) = start_cell("kill-ctl");
    let obs = Observer::new(&ns);
    let arm = obs.bus.subscriber::<ArmState>(&obs.topics.arm_state).unwrap();
    let hw = obs.bus.subscriber::<JointState>(&obs.topics.hw_joint_state).unwrap();
    wait_ready(&obs);
    obs.send_grasp(1, &grasp_in_base, width);
    wait_or_logs("the arm to move fast", Duration::from_secs(30), &nodes, || {
        arm.latest().unwrap().filter(|s| s.dq.iter().map(|v| v.abs()).fold(0.0, f64::max) > 0.2).map(|_| ())
    });
    nodes[1].kill9();
    std::thread::sleep(Duration::from_millis(100));
    let held = hw.latest().unwrap().map(|s| s.q).expect("joint state");
    std::thread::sleep(Duration::from_millis(400));
    let after = hw.latest().unwrap().expect("sim-hw still publishes");
    assert_eq!(after.q, held, "the sim arm holds still without commands");
    assert_eq!(after.dq, [0.0; 7]);
    // Restart arm-control: it takes over from where the arm stands, and the cell works again.
    nodes[1] = NodeProcess::spawn("arm-control", &ns, &logs);
    wait_ready(&obs);
    let outcomes = obs.bus.subscriber::<GraspOutcome>(&obs.topics.grasp_outcome).unwrap();
    obs.send_grasp(2, &grasp_in_base, width);
    let outcome =
        wait_or_logs("the grasp outcome after the restart", Duration::from_secs(60), &nodes, || outcomes.receive().unwrap().map(|o| *o));
    assert_eq!(outcome.grasp_id, 2, "{}", logs_of(&nodes));
    assert!(logs_of(&nodes).contains("died without cleaning up"), "a node noticed the dead peer:\n{}", logs_of(&nodes));
}
