//! `arm = "ros2"` on config/cell-ur-ros2.toml: arm-control and trajectory as processes drive a
//! UR5e through an independent ROS 2 peer playing ur_robot_driver (zenoh-ros2-sdk 0.1.8 through
//! an eclipse-zenoh router on loopback: `/joint_states`, the speed scaling, and a
//! scaled_joint_trajectory_controller that checks each `JointTrajectory` as Jazzy's controller
//! does and against the UR5e's limits, then plays it), with the Robotiq 2F-85 register model on
//! the flange. A pick runs from the grasp command to its outcome and back home; an arm that
//! stops following is stopped with the controller's own stop and faulted; joint states that
//! are not the arm's are dropped, counted and logged, and nothing moves.
//!
//! `condex calibrate capture` drives the UR5e through its poses, each motion whole through
//! the controller (the peer's camera sees no sphere, so the capture ends saying so). And
//! `condex cell up` on the same config, with the peer's depth driver as the camera: the
//! planner plans on the driver's frames, the UR5e executes the grasp through the controller,
//! and the 2F-85 holds the object.
//!
//! The tests run one at a time (each runs a 500 Hz watch and three Python peers).

mod common;

#[path = "../../condex-ros2/tests/support/peer.rs"]
mod peer;
#[path = "../../condex-hw-robotiq/tests/support/robotiq_sim.rs"]
mod robotiq_sim;

use common::NodeProcess;
use condex_bus::{Bus, Topics};
use condex_msgs::{ArmMode, ArmState, GraspCommand, GraspOutcome, GripperState, Phase, Pose};
use nalgebra::{Isometry3, Translation3, UnitQuaternion};
use peer::{Peer, python, router};
use robotiq_sim::RobotiqSim;
use std::sync::Mutex;
use std::time::{Duration, Instant};

static ONE_AT_A_TIME: Mutex<()> = Mutex::new(());

/// The object between the fingers of the 2F-85 model, m.
const OBJECT_WIDTH_M: f64 = 0.03;

/// The UR cell's config with the test's router and gripper model.
fn ur_config(dir: &std::path::Path, port: u16, robotiq: &str) -> std::path::PathBuf {
    let text = std::fs::read_to_string(common::repo("config/cell-ur-ros2.toml")).unwrap();
    let text = text
        .replace("inherit = \"cell.toml\"", &format!("inherit = {:?}", common::repo("config/cell.toml").to_str().unwrap()))
        .replace("connect = [\"tcp/localhost:7447\"]", &format!("connect = [\"tcp/127.0.0.1:{port}\"]\nlisten = [\"tcp/127.0.0.1:0\"]"))
        .replace("port = \"tcp://192.168.56.101:54321\"", &format!("port = {robotiq:?}"));
    let path = dir.join("cell-ur-ros2.toml");
    std::fs::write(&path, text).unwrap();
    path
}

/// The router, the driver, the depth driver (the simulated camera's frame of the cell's first
/// object: the table and an object, no sphere) and the Robotiq model (`robotiq_args`), with
/// the UR config reaching them (`extra` appended to it).
struct RosCell {
    _router: Peer,
    driver: Peer,
    _camera: Peer,
    _robotiq: RobotiqSim,
    config_path: std::path::PathBuf,
    config: condex_cell::config::CellConfig,
}

impl RosCell {
    fn start(logs: &std::path::Path, robotiq_args: &[&str], extra: &str) -> Option<Self> {
        let py = python()?;
        let robotiq = RobotiqSim::start(&[&["--activation-s", "0.5"], robotiq_args].concat())?;
        let (router_peer, port) = router(&py);
        let port_s = port.to_string();
        let mut driver = Peer::spawn(&py, &["controller", "--port", &port_s]);
        driver.wait_for("ready", Duration::from_secs(20));
        let config_path = ur_config(logs, port, &robotiq.port);
        let text = std::fs::read_to_string(&config_path).unwrap();
        std::fs::write(&config_path, format!("{text}{extra}")).unwrap();
        let config = condex_cell::config::CellConfig::load(Some(&config_path)).unwrap();
        let depth = common::scene_mm(logs, &config);
        let k = condex_camera::CameraCalibration::sim_default().intrinsics;
        let (fx, fy, cx, cy) = (k.fx.to_string(), k.fy.to_string(), k.cx.to_string(), k.cy.to_string());
        let depth = depth.to_str().unwrap();
        let mut camera = Peer::spawn(
            &py,
            &[
                "camera", "--port", &port_s, "--depth", depth, "--width", "640", "--height", "480", "--fx", &fx, "--fy", &fy, "--cx", &cx,
                "--cy", &cy, "--fps", "10",
            ],
        );
        camera.wait_for("ready", Duration::from_secs(20));
        Some(RosCell { _router: router_peer, driver, _camera: camera, _robotiq: robotiq, config_path, config })
    }
}

struct UrCell {
    _router: Peer,
    driver: Peer,
    _robotiq: RobotiqSim,
    nodes: Vec<NodeProcess>,
    bus: Bus,
    topics: Topics,
    port: u16,
}

impl UrCell {
    /// The router, the driver (`controller` with `driver_args`), the gripper model holding the
    /// object, then arm-control and trajectory; `None` where a peer is not installed outside CI.
    fn start(tag: &str, driver_args: &[&str]) -> Option<Self> {
        let py = python()?;
        let robotiq = RobotiqSim::start(&["--activation-s", "0.5", "--object-width-mm", &(OBJECT_WIDTH_M * 1e3).to_string()])?;
        let (router_peer, port) = router(&py);
        let port_s = port.to_string();
        let mut args = vec!["controller", "--port", &port_s];
        args.extend_from_slice(driver_args);
        let mut driver = Peer::spawn(&py, &args);
        driver.wait_for("ready", Duration::from_secs(20));
        let logs = common::test_log_dir(&format!("cell_ur_ros2/{tag}"));
        let config = ur_config(&logs, port, &robotiq.port);
        let ns = format!("it-ur-{tag}-{}", std::process::id());
        let nodes = ["arm-control", "trajectory"]
            .iter()
            .map(|n| NodeProcess::spawn_with(n, &ns, &logs, &["--config", config.to_str().unwrap()]))
            .collect();
        let bus = Bus::open("test-observer", &ns).unwrap();
        let cell = UrCell { _router: router_peer, driver, _robotiq: robotiq, nodes, bus, topics: Topics::default(), port };
        let hb = cell.bus.subscriber::<condex_msgs::Heartbeat>(&cell.topics.heartbeat).unwrap();
        let arm = cell.bus.subscriber::<ArmState>(&cell.topics.arm_state).unwrap();
        let mut seen = std::collections::HashSet::new();
        cell.wait("both nodes' heartbeats and the arm idle", Duration::from_secs(120), || {
            while let Some(h) = hb.receive().unwrap() {
                seen.insert(h.node.as_str().to_string());
            }
            let idle = arm.latest().unwrap().is_some_and(|s| s.mode == ArmMode::Idle.code());
            (idle && seen.contains("arm-control") && seen.contains("trajectory")).then_some(())
        });
        Some(cell)
    }

    /// SIGTERM stops every node cleanly.
    fn terminate(&mut self) {
        for n in self.nodes.iter_mut().rev() {
            let status = n.terminate(Duration::from_secs(10)).unwrap_or_else(|| panic!("{} did not stop on SIGTERM", n.name));
            assert!(status.success(), "{} exited with {status}\n{}", n.name, n.log_text());
        }
    }

    fn logs(&self) -> String {
        let nodes: String = self.nodes.iter().map(|n| format!("--- {} ---\n{}\n", n.name, n.log_text())).collect();
        format!("{nodes}--- driver events ---\n{:?}", self.driver.seen)
    }

    fn wait<T>(&self, what: &str, timeout: Duration, f: impl FnMut() -> Option<T>) -> T {
        common::try_wait_for(timeout, f).unwrap_or_else(|| panic!("timed out after {timeout:?} waiting for {what}\n{}", self.logs()))
    }

    /// A top-down grasp 0.5 m in front of the UR5e's base, 5 cm above the table.
    fn send_grasp(&self, grasp_id: u64) -> condex_bus::Publisher<GraspCommand> {
        let mut publisher = self.bus.publisher::<GraspCommand>(&self.topics.grasp_command, "base_link").unwrap();
        let grasp_in_base =
            Isometry3::from_parts(Translation3::new(0.5, 0.0, 0.05), UnitQuaternion::from_euler_angles(std::f64::consts::PI, 0.0, 0.0));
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
        publisher
    }
}

#[test]
fn a_pick_runs_through_the_drivers_trajectory_controller_and_ends_at_home() {
    let _one = ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    let Some(mut cell) = UrCell::start("pick", &[]) else { return };
    let arm = cell.bus.subscriber::<ArmState>(&cell.topics.arm_state).unwrap();
    let gripper = cell.bus.subscriber::<GripperState>(&cell.topics.gripper_state).unwrap();
    let outcomes = cell.bus.subscriber::<GraspOutcome>(&cell.topics.grasp_outcome).unwrap();
    let _grasps = cell.send_grasp(1);
    let (mut phases, mut held_during_lift, mut fastest) = (Vec::new(), false, 0.0f64);
    let outcome = cell.wait("the grasp outcome", Duration::from_secs(90), || {
        while let Some(s) = arm.receive().unwrap() {
            if s.mode == ArmMode::Faulted.code() {
                return Some(Err(s.q));
            }
            let phase = Phase::from_code(s.phase).unwrap();
            if phases.last() != Some(&phase) {
                phases.push(phase);
            }
            fastest = s.dq.iter().fold(fastest, |a, v| a.max(v.abs()));
            if phase == Phase::Lift {
                held_during_lift |= gripper.latest().unwrap().is_some_and(|g| g.object_detected == 1);
            }
        }
        outcomes.receive().unwrap().map(|o| Ok(*o))
    });
    let outcome = outcome.unwrap_or_else(|q| {
        let events = cell.driver.collect("trajectory", Duration::from_secs(2));
        panic!("the arm faulted mid-pick at q {q:?}; the driver's trajectories {events:?}\n{}", cell.logs())
    });
    let logs = cell.logs();
    assert_eq!((outcome.grasp_id, outcome.success), (1, 1), "the 2F-85 model holds the object\n{logs}");
    assert!((outcome.width_m - OBJECT_WIDTH_M).abs() < 2e-3, "the fingers stopped on the object: {} m", outcome.width_m);
    assert!(held_during_lift, "{logs}");
    assert_eq!(&phases[..5], &[Phase::None, Phase::ToPregrasp, Phase::Approach, Phase::Close, Phase::Lift], "{logs}");
    assert!(fastest > 0.1, "the joint states show the arm moving: fastest joint {fastest} rad/s");
    // The controller took one trajectory: the whole pick, a point each 2 ms, within the UR5e's
    // limits as the peer checks them.
    let t = cell.driver.wait_for("trajectory", Duration::from_secs(1));
    assert_eq!(t["accepted"], true, "{t}");
    let (points, duration_s) = (t["points"].as_u64().unwrap() as f64, t["duration_s"].as_f64().unwrap());
    assert!((points - duration_s * 500.0).abs() <= 2.0, "{points} points for {duration_s} s at 500 Hz");
    assert_eq!(t["joint_names"][0], "shoulder_pan_joint");
    // It ends where the motion ends (home), at rest; the driver played nothing else.
    let home = condex_motion::Robot::ur5e().home();
    let end = cell.wait("the motion to finish at home", Duration::from_secs(60), || {
        arm.latest()
            .unwrap()
            .filter(|s| s.mode == ArmMode::Idle.code() && s.phase == Phase::None.code() && s.grasp_id == 1)
            .filter(|s| (0..6).all(|j| (s.q[j] - home[j]).abs() < 1e-3) && s.joints_still())
            .map(|s| *s)
    });
    assert_eq!(end.setpoints_rejected, 0, "{logs}");
    cell.driver.wait_for("done", Duration::from_secs(5));

    // Joint states from elsewhere (garbage, another type, a message without the UR's joints)
    // are dropped, counted and logged; the arm stays where it is.
    let py = python().unwrap();
    let mut garbage = Peer::spawn(
        &py,
        &["garbage", "--port", &cell.port.to_string(), "--topic", "/joint_states", "--type", "sensor_msgs/msg/JointState"],
    );
    garbage.wait_for("ready", Duration::from_secs(20));
    garbage.collect("sent", Duration::from_secs(5));
    let log = cell.wait("arm-control to log the foreign joint state", Duration::from_secs(10), || {
        let log = cell.nodes[0].log_text();
        log.contains("a joint state was dropped: no joint \"shoulder_pan_joint\"").then_some(log)
    });
    let after = arm.latest().unwrap().map(|s| *s).unwrap();
    assert_eq!(after.mode, ArmMode::Idle.code(), "{log}");
    assert!((0..6).all(|j| (after.q[j] - home[j]).abs() < 1e-3));
    drop(garbage);
    let sent = cell.driver.collect("trajectory", Duration::from_secs(1));
    assert!(sent.is_empty(), "nothing went to the controller after the pick: {sent:?}\n{logs}");
    cell.terminate();
}

#[test]
fn an_arm_that_stops_following_gets_the_controllers_stop_and_is_faulted_and_the_scaling_slows_the_phases() {
    let _one = ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    // The pendant's slider at 50%: the controller plays the motion at half speed, and the arm
    // is blocked 1.5 s into it.
    let Some(mut cell) = UrCell::start("stall", &["--speed-scaling", "50", "--stall-after", "1.5"]) else { return };
    let arm = cell.bus.subscriber::<ArmState>(&cell.topics.arm_state).unwrap();
    let _grasps = cell.send_grasp(2);
    let moving = cell.wait("the arm to move", Duration::from_secs(30), || {
        arm.latest().unwrap().filter(|s| s.mode == ArmMode::Moving.code()).map(|s| *s)
    });
    // The loop's time (which the trajectory node plays the phases on) runs at the scaling.
    let (host0, control0) = (Instant::now(), moving.control_time_ns);
    std::thread::sleep(Duration::from_millis(800));
    let later = arm.latest().unwrap().map(|s| *s).unwrap();
    let rate = (later.control_time_ns - control0) as f64 / host0.elapsed().as_nanos() as f64;
    assert!((0.4..0.6).contains(&rate), "the loop's time ran at {rate:.3} of this host's with the scaling at 50%\n{}", cell.logs());
    let stalled = cell.driver.wait_for("stalled", Duration::from_secs(10));
    let faulted = cell.wait("the tracking fault", Duration::from_secs(5), || {
        arm.latest().unwrap().filter(|s| s.mode == ArmMode::Faulted.code()).map(|s| *s)
    });
    // The stop is the controller's kind: a one-point trajectory to where the arm brakes to (it
    // stands still here: where it is), which the controller takes.
    let stop = cell.driver.wait_for("trajectory", Duration::from_secs(5));
    let stop = if stop["points"] == 1 { stop } else { cell.driver.wait_for("trajectory", Duration::from_secs(5)) };
    assert_eq!((stop["points"].as_u64(), stop["accepted"].as_bool()), (Some(1), Some(true)), "{stop}");
    let hold: Vec<f64> = stop["last"].as_array().unwrap().iter().map(|v| v.as_f64().unwrap()).collect();
    assert!((0..6).all(|j| (hold[j] - faulted.q[j]).abs() < 0.01), "hold {hold:?} at q {:?}", faulted.q);
    let log = cell.nodes[0].log_text();
    assert!(log.contains("tracking: the arm is"), "{log}");
    assert!(stalled["at_s"].as_f64().unwrap() >= 1.5);
    // Faulted, the arm takes no new motion.
    let _again = cell.send_grasp(3);
    let sent = cell.driver.collect("trajectory", Duration::from_secs(1));
    assert!(sent.is_empty(), "a faulted arm got a motion: {sent:?}");
    assert!(arm.latest().unwrap().is_some_and(|s| s.mode == ArmMode::Faulted.code()));
    cell.terminate();
}

#[test]
fn cell_up_on_the_ur_config_plans_on_the_ros2_camera_and_grasps_through_the_ros2_arm() {
    let _one = ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    let logs = common::test_log_dir("cell_ur_ros2/cell-up");
    let Some(peers) = RosCell::start(&logs, &["--object-width-mm", &(OBJECT_WIDTH_M * 1e3).to_string()], "") else { return };
    let (config_path, mut driver) = (peers.config_path.clone(), peers.driver);
    let ns = format!("it-ur-cellup-{}", std::process::id());
    let out_path = logs.join("cell-up.out");
    let out = std::fs::File::create(&out_path).unwrap();
    let mut child = common::command()
        .args(["cell", "up", "--config", config_path.to_str().unwrap(), "--objects", "1", "--namespace", &ns, "--run-id", "run"])
        .arg("--logs-dir")
        .arg(&logs)
        .env("RUST_LOG", "info")
        .stdout(out.try_clone().unwrap())
        .stderr(out)
        .stdin(std::process::Stdio::null())
        .spawn()
        .unwrap();
    let everything = || {
        let mut s = format!("--- cell up ---\n{}", std::fs::read_to_string(&out_path).unwrap_or_default());
        for n in ["arm-control", "trajectory", "camera-ingest", "grasp-planner"] {
            s += &format!("--- {n} ---\n{}\n", std::fs::read_to_string(logs.join("run").join(format!("{n}.log"))).unwrap_or_default());
        }
        s
    };
    let status = common::try_wait_for(Duration::from_secs(300), || child.try_wait().unwrap());
    let Some(status) = status else {
        // SAFETY: kill(2) on our own child; its nodes get SIGTERM when it dies.
        unsafe { libc::kill(child.id() as i32, libc::SIGTERM) };
        let _ = child.wait();
        panic!("cell up did not finish its object in 300 s\n{}", everything());
    };
    assert!(status.success(), "cell up failed\n{}", everything());
    let text = std::fs::read_to_string(&out_path).unwrap();
    assert!(text.contains("objects: 1") && text.contains("success on the first attempt: 1"), "{}", everything());
    let t = driver.wait_for("trajectory", Duration::from_secs(1));
    assert_eq!(t["accepted"], true, "the controller took the pick: {t}");
    let ingest = std::fs::read_to_string(logs.join("run/camera-ingest.log")).unwrap();
    assert!(ingest.contains("ROS 2 camera: 640x480"), "{ingest}");
}

#[test]
fn calibrate_capture_moves_the_ur5e_through_its_poses_one_whole_trajectory_each() {
    let _one = ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    let logs = common::test_log_dir("cell_ur_ros2/capture");
    // `calibrate capture` finds the cell by its config's bus namespace: the test's own.
    let bus_section = format!("\n[bus]\nnamespace = \"it-ur-capture-{}\"\n", std::process::id());
    let Some(peers) = RosCell::start(&logs, &[], &bus_section) else { return };
    let (config_path, config, mut driver) = (peers.config_path.clone(), peers.config.clone(), peers.driver);
    let ns = config.bus.namespace.clone();
    let cfg = config_path.to_str().unwrap();
    let nodes: Vec<NodeProcess> =
        ["arm-control", "camera-ingest"].iter().map(|n| NodeProcess::spawn_with(n, &ns, &logs, &["--config", cfg])).collect();
    let bus = Bus::open("test", &ns).unwrap();
    let arm = bus.subscriber::<ArmState>(&Topics::default().arm_state).unwrap();
    common::wait_for("the arm idle", Duration::from_secs(60), || {
        arm.latest().unwrap().filter(|s| s.mode == ArmMode::Idle.code()).map(|_| ())
    });
    let out = logs.join("hand_eye.toml");
    let run = common::condex(&[
        "calibrate",
        "capture",
        "--config",
        cfg,
        "--diameter-m",
        "0.04",
        "--poses",
        "6",
        "--out",
        out.to_str().unwrap(),
        "--yes",
    ]);
    let text = common::text(&run);
    let node_logs: String = nodes.iter().map(|n| format!("--- {} ---\n{}\n", n.name, n.log_text())).collect();
    assert!(!run.status.success() && text.contains("the sphere was found at 0 of 6 poses"), "{text}\n{node_logs}");
    let sent = driver.collect("trajectory", Duration::from_secs(2));
    assert_eq!(sent.len(), 6, "one trajectory a pose: {sent:?}\n{text}\n{node_logs}");
    assert!(sent.iter().all(|t| t["accepted"] == true && t["points"].as_u64().unwrap() > 10), "{sent:?}");
    assert!(!node_logs.contains("motion refused") && !node_logs.contains("faulted"), "{node_logs}");
}

#[test]
fn an_estop_mid_motion_sends_the_controllers_stop_and_its_release_resets_the_arm_at_rest() {
    let _one = ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    let Some(mut cell) = UrCell::start("estop", &[]) else { return };
    let arm = cell.bus.subscriber::<ArmState>(&cell.topics.arm_state).unwrap();
    let mut estop = cell.bus.publisher::<condex_msgs::EStop>(&cell.topics.estop, "").unwrap();
    let _grasps = cell.send_grasp(4);
    let moving = cell.wait("the arm moving fast", Duration::from_secs(30), || {
        arm.latest().unwrap().filter(|s| s.mode == ArmMode::Moving.code() && s.dq.iter().any(|v| v.abs() > 0.2)).map(|s| *s)
    });
    estop.send_with(|m| m.engaged = 1).unwrap();
    let stopped = cell
        .wait("the e-stop", Duration::from_secs(2), || arm.latest().unwrap().filter(|s| s.mode == ArmMode::EStopped.code()).map(|s| *s));
    let motion = cell.driver.wait_for("trajectory", Duration::from_secs(5));
    assert!(motion["points"].as_u64().unwrap() > 1, "the pick first: {motion}");
    let stop = cell.driver.wait_for("trajectory", Duration::from_secs(5));
    assert_eq!((stop["points"].as_u64(), stop["accepted"].as_bool()), (Some(1), Some(true)), "the controller's stop: {stop}");
    // The braking position lies ahead of the arm along its motion, no farther than braking
    // at half the UR5e's acceleration from the speed it had takes it.
    let hold: Vec<f64> = stop["last"].as_array().unwrap().iter().map(|v| v.as_f64().unwrap()).collect();
    let a = condex_motion::Robot::ur5e().limits().acceleration;
    for j in 0..6 {
        let v = stopped.dq[j].abs().max(moving.dq[j].abs());
        let reach = v * v / a[j] + 0.02;
        assert!((hold[j] - stopped.q[j]).abs() <= reach, "joint {}: hold {} from {} (reach {reach})", j + 1, hold[j], stopped.q[j]);
    }
    // The arm comes to rest; the release resets it, and it takes a grasp again.
    let rest = cell.wait("the arm at rest", Duration::from_secs(10), || arm.latest().unwrap().filter(|s| s.joints_still()).map(|s| *s));
    assert_eq!(rest.mode, ArmMode::EStopped.code());
    estop.send_with(|m| m.engaged = 0).unwrap();
    cell.wait("the reset", Duration::from_secs(5), || arm.latest().unwrap().filter(|s| s.mode == ArmMode::Idle.code()).map(|_| ()));
    let _again = cell.send_grasp(5);
    let again = cell.driver.wait_for("trajectory", Duration::from_secs(10));
    assert_eq!(again["accepted"], true, "a pick after the reset: {again}");
    cell.terminate();
}
