//! `camera = "ros2"`: a depth driver on an independent ROS 2 peer (zenoh-ros2-sdk 0.1.8,
//! through an eclipse-zenoh router on loopback) publishes `sensor_msgs/Image` 16UC1 and
//! `CameraInfo` on realsense2_camera's topics; camera-ingest takes them with the driver's
//! intrinsics and stamps, and the grasp planner plans a grasp on them.

mod common;

#[path = "../../condex-ros2/tests/support/peer.rs"]
mod peer;

use condex_bus::{Bus, Topics};
use condex_msgs::{ArmMode, ArmState, DepthFrame, GraspCommand, Phase, Pose};
use peer::{Peer, python, router};
use std::time::{Duration, Instant};

#[test]
fn a_ros2_depth_driver_feeds_camera_ingest_and_the_planner_plans_on_it() {
    let Some(py) = python() else { return };
    let (_router, port) = router(&py);
    let logs = common::test_log_dir("camera_ros2");
    let dir = tempfile::tempdir().unwrap();
    let cfg = dir.path().join("cell-ros2-camera.toml");
    std::fs::write(
        &cfg,
        format!(
            "inherit = {:?}\n\n[hardware]\ncamera = \"ros2\"\n\n[ros2]\ndomain_id = 0\nnamespace = \"/\"\nnode_name = \"condex\"\n\
             connect = [\"tcp/127.0.0.1:{port}\"]\nlisten = [\"tcp/127.0.0.1:0\"]\n",
            common::repo("config/cell-franka.toml").to_str().unwrap()
        ),
    )
    .unwrap();
    let config = condex_cell::config::CellConfig::load(Some(&cfg)).unwrap();
    let depth_file = common::scene_mm(dir.path(), &config);
    let port_s = port.to_string();
    let mut cam = Peer::spawn(
        &py,
        &[
            "camera",
            "--port",
            &port_s,
            "--depth",
            depth_file.to_str().unwrap(),
            "--width",
            "640",
            "--height",
            "480",
            "--fx",
            "615",
            "--fy",
            "615",
            "--cx",
            "319.5",
            "--cy",
            "239.5",
            "--fps",
            "10",
        ],
    );
    cam.wait_for("ready", Duration::from_secs(20));

    let ns = format!("it-ros2-camera-{}", std::process::id());
    let bus = Bus::open("test", &ns).unwrap();
    let t = Topics::default();
    let frames = bus.subscriber::<DepthFrame>(&t.depth).unwrap();
    let commands = bus.subscriber::<GraspCommand>(&t.grasp_command).unwrap();
    let mut arm = bus.publisher::<ArmState>(&t.arm_state, "fr3_link0").unwrap();
    let robot = config.robot.model.robot();
    let home = robot.home();
    let tcp = Pose::from_isometry(&robot.fk(&home));
    let args = ["--config", cfg.to_str().unwrap()];
    let ingest = common::NodeProcess::spawn_with("camera-ingest", &ns, &logs, &args);
    let planner = common::NodeProcess::spawn_with("grasp-planner", &ns, &logs, &args);

    let start = Instant::now();
    let mut frame = None;
    let mut command = None;
    while command.is_none() && start.elapsed() < Duration::from_secs(120) {
        // An arm at rest at home, as arm-control would report it.
        arm.send_with(|s| {
            s.q = home;
            s.q_commanded = home;
            s.tcp_in_base = tcp;
            s.mode = ArmMode::Idle.code();
            s.phase = Phase::None.code();
        })
        .unwrap();
        if let Some(f) = frames.receive().unwrap() {
            frame = Some((f.width, f.height, f.intrinsics, f.capture_stamp_ns, f.pixels()[240 * 640 + 320]));
        }
        if let Some(c) = commands.receive().unwrap() {
            command = Some((c.grasp_id, c.grasp_in_base, c.quality));
        }
        std::thread::sleep(Duration::from_millis(10));
    }
    let logs_text = || format!("camera-ingest:\n{}\ngrasp-planner:\n{}", ingest.log_text(), planner.log_text());
    let (w, h, k, stamp, center) = frame.unwrap_or_else(|| panic!("no metric frame; {}", logs_text()));
    assert_eq!((w, h), (640, 480));
    assert_eq!(k, [615.0, 615.0, 319.5, 239.5], "the driver's intrinsics");
    assert!(stamp > 0 && stamp <= condex_msgs::now_ns(), "the driver's stamp on this host's clock: {stamp}");
    assert!((0.3..1.5).contains(&center), "the table or the object at the image center: {center} m");
    let (grasp_id, grasp, quality) = command.unwrap_or_else(|| panic!("no grasp command within 120 s; {}", logs_text()));
    assert!(grasp_id >= 1 && quality > 0.0, "{grasp_id} {quality}");
    let [x, y, z] = grasp.translation_m;
    assert!(x.is_finite() && y.is_finite() && (-0.1..0.5).contains(&z), "a grasp near the table: {:?}", grasp.translation_m);
    assert!(ingest.log_text().contains("ROS 2 camera: 640x480 fx 615.00 fy 615.00"), "{}", logs_text());
}
