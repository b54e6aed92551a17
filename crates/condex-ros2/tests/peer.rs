//! condex-ros2 against an independent ROS 2 peer on rmw_zenoh (zenoh-ros2-sdk 0.1.8, rosbags
//! 0.11.9, eclipse-zenoh 1.10.2), through a zenoh router on loopback: the peer finds condex's
//! node and topics by their liveliness tokens, decodes condex's samples with rosbags, and
//! condex takes the peer's; garbage, other type hashes, truncated CDR and samples without an
//! attachment are dropped and counted, and a good sample after them still arrives.

mod support;

use condex_ros2::graph::Gid;
use condex_ros2::msgs::{Header, Image, JointState, Marker, MarkerArray, TfMessage, Time, TransformStamped};
use condex_ros2::{NodeInfo, Qos, RosMessage, RosNode};
use std::time::Duration;
use support::peer::{Peer, connection, python, router};

fn header(frame: &str) -> Header {
    Header { stamp: Time::from_ns(condex_ros2::node::system_time_ns()), frame_id: frame.into() }
}

#[test]
fn condex_topics_are_discovered_and_decode_with_rosbags() {
    let Some(py) = python() else { return };
    let (_router, port) = router(&py);
    let node = RosNode::open(&connection(port), NodeInfo::new(0, "/", "condex").unwrap()).unwrap();
    let mut joints = node.publisher::<JointState>("/joint_states", Qos::reliable(10)).unwrap();
    let mut tf = node.publisher::<TfMessage>("/tf", Qos::reliable(100)).unwrap();
    let _markers = node.publisher::<MarkerArray>("grasp_candidates", Qos::reliable(1)).unwrap();

    let port_s = port.to_string();
    let expect = ["--expect-topic", "/joint_states", "--expect-topic", "/tf", "--expect-topic", "/grasp_candidates"];
    let mut graph = Peer::spawn(&py, &[&["graph", "--port", &port_s, "--node", "condex"][..], &expect].concat());
    let g = graph.wait_for("graph", Duration::from_secs(30));
    assert!(g["nodes"].as_array().unwrap().iter().any(|n| n == "condex"), "ros2 node list: {g}");
    let topics: Vec<(String, String)> =
        g["topics"].as_array().unwrap().iter().map(|t| (t[0].as_str().unwrap().to_owned(), t[1][0].as_str().unwrap().to_owned())).collect();
    for (name, ty) in
        [("/joint_states", JointState::TYPE_NAME), ("/tf", TfMessage::TYPE_NAME), ("/grasp_candidates", MarkerArray::TYPE_NAME)]
    {
        assert!(topics.contains(&(name.to_owned(), ty.to_owned())), "ros2 topic list: {name} {ty} not in {topics:?}");
        let p = &g["publishers"][name][0];
        assert_eq!(p["node"], "condex", "{p}");
        assert_eq!(p["hash"], condex_ros2::idl::type_hash(ty).unwrap(), "{name}: the token's type hash");
    }
    assert_eq!(g["publishers"]["/joint_states"][0]["qos"], "::,10:,:,:,,");

    // The peer subscribes on the key it computes itself (rosbags' hash): only an exact
    // match of type name and hash reaches it.
    let mut listen = Peer::spawn(
        &py,
        &["listen", "--port", &port.to_string(), "--topic", "/joint_states", "--type", JointState::TYPE_NAME, "--count", "3"],
    );
    listen.wait_for("ready", Duration::from_secs(20));
    let mut tf_listen =
        Peer::spawn(&py, &["listen", "--port", &port.to_string(), "--topic", "/tf", "--type", TfMessage::TYPE_NAME, "--count", "1"]);
    tf_listen.wait_for("ready", Duration::from_secs(20));
    std::thread::sleep(Duration::from_millis(500));
    let mut got = Vec::new();
    let mut tf_got = Vec::new();
    for i in 0..100 {
        let m = JointState {
            header: header("base"),
            name: vec!["shoulder_pan_joint".into(), "elbow_joint".into()],
            position: vec![0.5, -1.0 - f64::from(i)],
            velocity: vec![0.0, 0.1],
            effort: vec![],
        };
        joints.publish(&m).unwrap();
        let t = TransformStamped { header: header("base"), child_frame_id: "tool0".into(), ..Default::default() };
        tf.publish(&TfMessage { transforms: vec![t] }).unwrap();
        std::thread::sleep(Duration::from_millis(50));
        got.extend(listen.collect("message", Duration::from_millis(1)));
        tf_got.extend(tf_listen.collect("message", Duration::from_millis(1)));
        if got.len() >= 3 && !tf_got.is_empty() {
            break;
        }
    }
    assert!(got.len() >= 3, "the peer decoded {} JointStates; seen {:?}", got.len(), listen.seen);
    let gid: String = joints.gid().iter().map(|b| format!("{b:02x}")).collect();
    for (k, m) in got.iter().enumerate() {
        let msg = &m["message"];
        assert_eq!(msg["name"], serde_json::json!(["shoulder_pan_joint", "elbow_joint"]), "{m}");
        assert_eq!(msg["position"][0], 0.5);
        assert_eq!(msg["header"]["frame_id"], "base");
        assert_eq!(m["gid"], gid, "the attachment's GID is the publisher's ({})", Gid(joints.gid()));
        if k > 0 {
            assert_eq!(m["sequence"].as_i64().unwrap(), got[k - 1]["sequence"].as_i64().unwrap() + 1);
        }
        let age_ns = condex_ros2::node::system_time_ns() - m["source_timestamp_ns"].as_i64().unwrap();
        assert!((0..10_000_000_000).contains(&age_ns), "source timestamp {age_ns} ns old");
    }
    assert_eq!(tf_got[0]["message"]["transforms"][0]["child_frame_id"], "tool0", "{:?}", tf_got[0]);
    assert_eq!(tf_got[0]["message"]["transforms"][0]["transform"]["rotation"]["w"], 1.0);
}

#[test]
fn a_peer_camera_reaches_a_condex_subscription() {
    let Some(py) = python() else { return };
    let (_router, port) = router(&py);
    let node = RosNode::open(&connection(port), NodeInfo::new(0, "/", "condex_camera").unwrap()).unwrap();
    let mut images = node.subscriber::<Image>("/camera/camera/depth/image_rect_raw", Qos::SENSOR_DATA).unwrap();
    let dir = tempfile::tempdir().unwrap();
    let depth = dir.path().join("depth.u16");
    let mm: Vec<u8> = (0..4 * 3u16).flat_map(|i| (600 + i).to_le_bytes()).collect();
    std::fs::write(&depth, &mm).unwrap();
    let port_s = port.to_string();
    let args = ["camera", "--port", &port_s, "--depth", depth.to_str().unwrap(), "--width", "4", "--height", "3"];
    let mut cam = Peer::spawn(&py, &[&args[..], &["--fx", "600", "--fy", "601", "--cx", "2", "--cy", "1.5", "--fps", "20"]].concat());
    cam.wait_for("ready", Duration::from_secs(20));
    let r = images.recv_timeout(Duration::from_secs(15)).unwrap_or_else(|| panic!("no image; counts {:?}", images.counts()));
    assert_eq!((r.message.width, r.message.height, r.message.step), (4, 3, 8));
    assert_eq!(r.message.encoding, "16UC1");
    assert_eq!(r.message.data, mm);
    assert_eq!(r.message.header.frame_id, "camera_depth_optical_frame");
    assert_eq!(images.counts().dropped(), 0);
}

#[test]
fn garbage_other_hashes_truncated_cdr_and_missing_attachments_are_dropped_and_counted() {
    let Some(py) = python() else { return };
    let (_router, port) = router(&py);
    let node = RosNode::open(&connection(port), NodeInfo::new(0, "/", "condex_rx").unwrap()).unwrap();
    let mut sub = node.subscriber::<JointState>("/bad", Qos::reliable(64)).unwrap();
    let mut g = Peer::spawn(&py, &["garbage", "--port", &port.to_string(), "--topic", "/bad", "--type", JointState::TYPE_NAME]);
    g.wait_for("ready", Duration::from_secs(20));
    let r = sub.recv_timeout(Duration::from_secs(15)).unwrap_or_else(|| panic!("the good sample never came: {:?}", sub.counts()));
    assert_eq!(r.message.name, ["a", "b"]);
    assert_eq!(r.attachment.gid, std::array::from_fn(|i| i as u8));
    let c = sub.counts();
    assert_eq!((c.received, c.undecodable, c.wrong_type, c.bad_attachment), (1, 3, 2, 1), "{c:?}");
    let sent: Vec<_> = g.collect("sent", Duration::from_secs(1)).iter().map(|v| v["case"].as_str().unwrap().to_owned()).collect();
    assert_eq!(sent.last().map(String::as_str), Some("good"), "{sent:?}");
}

#[test]
fn no_router_is_a_clear_error() {
    let port = support::peer::free_port();
    let mut c = connection(port);
    c.connect_timeout = Duration::from_millis(500);
    let e = RosNode::open(&c, NodeInfo::new(0, "/", "condex").unwrap()).err().expect("no router");
    let text = e.to_string();
    assert!(text.contains(&format!("tcp/127.0.0.1:{port}")) && text.contains("rmw_zenohd"), "{text}");
}

#[test]
fn markers_encode_a_grasp_arrow() {
    // The arrow of a candidate, read back: the type RViz2 draws.
    let m = Marker { header: header("base"), ns: "grasps".into(), id: 1, type_: Marker::ARROW, ..Default::default() };
    let back = MarkerArray::decode(&MarkerArray { markers: vec![m.clone()] }.encode()).unwrap();
    assert_eq!(back.markers, [m]);
}

/// The fuzz seeds are rosbags' own CDR (scripts made them with rosbags 0.11.9's serializer):
/// condex's decoders read them field for field, and write them back byte for byte.
#[test]
fn rosbags_cdr_decodes_and_re_encodes_byte_for_byte() {
    use condex_ros2::msgs::{CameraInfo, JointTrajectory};
    let seed = |name: &str| {
        let b = std::fs::read(support::peer::repo().join("fuzz/corpus/ros2_cdr").join(name)).unwrap();
        b[1..].to_vec()
    };
    let js = JointState::decode(&seed("joint_state")).unwrap();
    assert_eq!((js.name.as_slice(), js.position.as_slice()), (&["a".to_string(), "b".to_string()][..], &[0.1, 0.2][..]));
    assert_eq!(js.header.stamp, Time { sec: 1797750286, nanosec: 5 });
    let info = CameraInfo::decode(&seed("camera_info")).unwrap();
    assert_eq!((info.width, info.k[0], info.k[5], info.distortion_model.as_str()), (640, 615.0, 239.5, "plumb_bob"));
    let image = Image::decode(&seed("image_16uc1")).unwrap();
    assert_eq!((image.encoding.as_str(), image.data.len()), ("16UC1", 8));
    let tf = TfMessage::decode(&seed("tf")).unwrap();
    assert_eq!(tf.transforms[1].child_frame_id, "condex_tcp");
    let jt = JointTrajectory::decode(&seed("joint_trajectory")).unwrap();
    assert_eq!(jt.points[1].time_from_start.as_ns(), 1_500_000_000);
    for (name, bytes) in [
        ("joint_state", js.encode()),
        ("camera_info", info.encode()),
        ("image_16uc1", image.encode()),
        ("tf", tf.encode()),
        ("joint_trajectory", jt.encode()),
    ] {
        let theirs = seed(name);
        // rosbags may pad the end to a multiple of 4; condex writes no tail.
        assert_eq!(&theirs[..bytes.len()], &bytes[..], "{name}");
        assert!(theirs.len() - bytes.len() < 4 && theirs[bytes.len()..].iter().all(|&b| b == 0), "{name}");
    }
}
