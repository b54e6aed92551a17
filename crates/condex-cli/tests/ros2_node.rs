//! `condex node ros2` as a process, against an independent ROS 2 peer on rmw_zenoh
//! (zenoh-ros2-sdk 0.1.8 and rosbags 0.11.9, through an eclipse-zenoh router on loopback):
//! `ros2 node list` and `ros2 topic list` on the peer show condex and its topics, with the type
//! hashes Jazzy gives them, and the peer decodes with rosbags what the cell's bus carries: joint
//! states, TF, the metric depth image and its camera info, the grasp markers and the outcomes.

mod common;

#[path = "../../condex-ros2/tests/support/peer.rs"]
mod peer;

use condex_bus::{Bus, Topics};
use condex_msgs::{ArmState, DepthFrame, GraspCandidates, GraspOutcome, Pose};
use peer::{Peer, python, router};
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

/// config/ros2.toml on the router at `port`, inheriting the repository's config/cell.toml.
fn config(dir: &Path, port: u16) -> PathBuf {
    let text = std::fs::read_to_string(common::repo("config/ros2.toml")).unwrap();
    let cell = common::repo("config/cell.toml");
    let text = text
        .replacen("inherit = \"cell.toml\"", &format!("inherit = {:?}", cell.to_str().unwrap()), 1)
        .replacen("connect = [\"tcp/localhost:7447\"]", &format!("connect = [\"tcp/127.0.0.1:{port}\"]"), 1)
        .replacen("listen = [\"tcp/localhost:0\"]", "listen = [\"tcp/127.0.0.1:0\"]", 1);
    assert!(text.contains(&format!("127.0.0.1:{port}")), "config/ros2.toml changed");
    let path = dir.join("ros2.toml");
    std::fs::write(&path, text).unwrap();
    path
}

fn listen(py: &Path, port: u16, topic: &str, ty: &str, extra: &[&str]) -> Peer {
    let port = port.to_string();
    let mut p = Peer::spawn(py, &[&["listen", "--port", &port, "--topic", topic, "--type", ty, "--count", "2"][..], extra].concat());
    p.wait_for("ready", Duration::from_secs(20));
    p
}

#[test]
fn the_cells_topics_reach_a_ros2_peer_that_finds_and_decodes_them() {
    let Some(py) = python() else { return };
    let (_router, port) = router(&py);
    let logs = common::test_log_dir("ros2_node");
    let dir = tempfile::tempdir().unwrap();
    let cfg = config(dir.path(), port);
    let ns = format!("it-ros2-{}", std::process::id());
    let bus = Bus::open("test", &ns).unwrap();
    let t = Topics::default();
    let mut arm = bus.publisher::<ArmState>(&t.arm_state, "panda_link0").unwrap();
    let mut depth = bus.publisher::<DepthFrame>(&t.depth, "camera").unwrap();
    let mut candidates = bus.publisher::<GraspCandidates>(&t.grasp_candidates, "panda_link0").unwrap();
    let mut outcome = bus.publisher::<GraspOutcome>(&t.grasp_outcome, "panda_link0").unwrap();
    let node = common::NodeProcess::spawn_with("ros2", &ns, &logs, &["--config", cfg.to_str().unwrap()]);

    let port_s = port.to_string();
    let mut args = vec!["graph", "--port", &port_s, "--node", "condex", "--timeout", "30"];
    for t in
        ["/joint_states", "/tf", "/condex/depth/image", "/condex/depth/camera_info", "/condex/grasp_candidates", "/condex/grasp_outcome"]
    {
        args.extend(["--expect-topic", t]);
    }
    let mut graph = Peer::spawn(&py, &args);
    let g = graph.wait_for("graph", Duration::from_secs(40));
    assert!(g["nodes"].as_array().unwrap().iter().any(|n| n == "condex"), "ros2 node list: {g}\nthe node's log:\n{}", node.log_text());
    for (topic, ty) in [
        ("/joint_states", "sensor_msgs/msg/JointState"),
        ("/tf", "tf2_msgs/msg/TFMessage"),
        ("/condex/depth/image", "sensor_msgs/msg/Image"),
        ("/condex/depth/camera_info", "sensor_msgs/msg/CameraInfo"),
        ("/condex/grasp_candidates", "visualization_msgs/msg/MarkerArray"),
        ("/condex/grasp_outcome", "condex_msgs/msg/GraspOutcome"),
    ] {
        let p = &g["publishers"][topic][0];
        assert_eq!(p["type"], ty, "ros2 topic info -v {topic}: {g}");
        assert_eq!(p["node"], "condex");
    }

    let outcome_msg = common::repo("crates/condex-ros2/interfaces/condex_msgs/msg/GraspOutcome.msg");
    let mut peers = [
        ("joint_states", listen(&py, port, "/joint_states", "sensor_msgs/msg/JointState", &[])),
        ("tf", listen(&py, port, "/tf", "tf2_msgs/msg/TFMessage", &[])),
        ("image", listen(&py, port, "/condex/depth/image", "sensor_msgs/msg/Image", &[])),
        ("info", listen(&py, port, "/condex/depth/camera_info", "sensor_msgs/msg/CameraInfo", &[])),
        ("markers", listen(&py, port, "/condex/grasp_candidates", "visualization_msgs/msg/MarkerArray", &[])),
        ("outcome", listen(&py, port, "/condex/grasp_outcome", "condex_msgs/msg/GraspOutcome", &["--msg", outcome_msg.to_str().unwrap()])),
    ];
    let tcp = Pose::from_isometry(&nalgebra::Isometry3::translation(0.4, 0.1, 0.3));
    let mut got: Vec<Vec<serde_json::Value>> = vec![Vec::new(); peers.len()];
    let start = Instant::now();
    let mut i = 0u64;
    while got.iter().any(|g| g.len() < 2) && start.elapsed() < Duration::from_secs(40) {
        arm.send_with(|m| {
            m.q = [0.1, -0.2, 0.3, -1.5, 0.0, 1.6, 0.7];
            m.dq[0] = 0.01;
            m.tcp_in_base = tcp;
        })
        .unwrap();
        if i.is_multiple_of(10) {
            depth
                .send_with(|f| {
                    f.width = 640;
                    f.height = 480;
                    f.intrinsics = [615.0, 615.0, 319.5, 239.5];
                    f.capture_stamp_ns = condex_msgs::now_ns();
                    f.depth_m[..640 * 480].fill(0.6);
                })
                .unwrap();
            candidates
                .send_with(|c| {
                    c.count = 3;
                    c.grasp_id = 7;
                    for k in 0..3 {
                        c.grasp_in_base[k] = Pose::from_isometry(&nalgebra::Isometry3::translation(0.5, 0.01 * k as f64, 0.02));
                        c.quality[k] = 0.9 - 0.1 * k as f32;
                    }
                })
                .unwrap();
            outcome
                .send_with(|o| {
                    o.grasp_id = 7;
                    o.object_id = 2;
                    o.attempt = 1;
                    o.success = 1;
                    o.width_m = 0.031;
                    o.grasp_in_base = tcp;
                })
                .unwrap();
        }
        i += 1;
        std::thread::sleep(Duration::from_millis(10));
        for (k, (_, p)) in peers.iter_mut().enumerate() {
            got[k].extend(p.collect("message", Duration::from_millis(1)));
        }
    }
    for (k, (name, p)) in peers.iter().enumerate() {
        assert!(got[k].len() >= 2, "{name}: {} messages; seen {:?}\nthe node's log:\n{}", got[k].len(), p.seen, node.log_text());
    }
    let m = |k: usize| &got[k][0]["message"];
    assert_eq!(m(0)["name"][0], "panda_joint1", "{}", m(0));
    assert_eq!(m(0)["position"][3], -1.5);
    let tf = &m(1)["transforms"];
    assert_eq!(tf[0]["header"]["frame_id"], "panda_link0");
    assert_eq!(tf[0]["child_frame_id"], "condex_tcp");
    assert_eq!(tf[0]["transform"]["translation"]["x"], 0.4);
    assert_eq!(tf[1]["child_frame_id"], "condex_camera_optical");
    let image = m(2);
    assert_eq!((image["width"].as_u64(), image["height"].as_u64(), image["step"].as_u64()), (Some(640), Some(480), Some(2560)));
    assert_eq!(image["encoding"], "32FC1");
    assert_eq!(image["data"]["len"], 640 * 480 * 4);
    assert_eq!(m(3)["k"], serde_json::json!([615.0, 0.0, 319.5, 0.0, 615.0, 239.5, 0.0, 0.0, 1.0]));
    assert_eq!(m(3)["header"]["frame_id"], "condex_camera_optical");
    let markers = m(4)["markers"].as_array().unwrap();
    assert_eq!(markers.len(), 4, "DELETEALL and three arrows");
    assert_eq!(markers[0]["action"], 3);
    assert_eq!(markers[1]["points"][1]["x"], 0.5);
    let o = m(5);
    assert_eq!((o["grasp_id"].as_u64(), o["object_id"].as_u64(), o["success"].as_bool()), (Some(7), Some(2), Some(true)));
    // The node's stamps are ROS time (the system clock), not the bus's monotonic clock.
    let now_s = condex_ros2::node::system_time_ns() / 1_000_000_000;
    let stamp_s = m(0)["header"]["stamp"]["sec"].as_i64().unwrap();
    assert!((now_s - stamp_s).abs() < 60, "stamp {stamp_s} s, now {now_s} s");
}
