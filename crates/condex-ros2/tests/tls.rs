//! The ROS 2 link over TLS with mutual authentication (`Connection::tls`): two condex nodes
//! reach each other through a TLS router with certificates of the lab's CA
//! (`scripts/certs/make-lab-certs.sh`); a node with another CA's certificate cannot open.

mod support;

use condex_link::TlsConfig;
use condex_ros2::msgs::StringMsg;
use condex_ros2::{Connection, NodeInfo, Qos, RosNode};
use std::path::Path;
use std::time::Duration;
use zenoh::Wait;

fn certs(dir: &Path, names: &[&str]) {
    let status = std::process::Command::new("bash")
        .arg(support::peer::repo().join("scripts/certs/make-lab-certs.sh"))
        .arg(dir)
        .args(names)
        .status()
        .unwrap();
    assert!(status.success());
}

fn tls(dir: &Path, ca: &Path, name: &str) -> TlsConfig {
    TlsConfig {
        root_ca_certificate: ca.to_owned(),
        certificate: dir.join(format!("{name}.pem")),
        private_key: dir.join(format!("{name}.key")),
    }
}

#[test]
fn nodes_with_the_labs_certificates_talk_through_a_tls_router_and_others_cannot_join() {
    let lab = tempfile::tempdir().unwrap();
    let other = tempfile::tempdir().unwrap();
    certs(lab.path(), &["router", "cell", "viewer"]);
    certs(other.path(), &["intruder"]);
    let ca = lab.path().join("ca.pem");
    let port = support::peer::free_port();
    let mut c = zenoh::Config::default();
    c.insert_json5("mode", "\"router\"").unwrap();
    c.insert_json5("listen/endpoints", &format!("[\"tls/localhost:{port}\"]")).unwrap();
    c.insert_json5("scouting/multicast/enabled", "false").unwrap();
    tls(lab.path(), &ca, "router").apply(&mut c).unwrap();
    let _router = zenoh::open(c).wait().unwrap();

    // Client mode, as [ros2.tls] requires: everything through the router.
    let connection = |t: TlsConfig| Connection {
        mode: condex_ros2::Mode::Client,
        connect: vec![format!("tls/localhost:{port}")],
        listen: Vec::new(),
        connect_timeout: Duration::from_secs(3),
        tls: Some(t),
    };
    let cell = RosNode::open(&connection(tls(lab.path(), &ca, "cell")), NodeInfo::new(0, "/", "condex").unwrap()).unwrap();
    let viewer = RosNode::open(&connection(tls(lab.path(), &ca, "viewer")), NodeInfo::new(0, "/", "viewer").unwrap()).unwrap();
    let mut sub = viewer.subscriber::<StringMsg>("/chatter", Qos::reliable(10)).unwrap();
    let mut publisher = cell.publisher::<StringMsg>("/chatter", Qos::reliable(10)).unwrap();
    let got = (0..100).find_map(|_| {
        publisher.publish(&StringMsg { data: "over TLS".into() }).unwrap();
        sub.recv_timeout(Duration::from_millis(100))
    });
    assert_eq!(got.expect("the message crosses the TLS router").message.data, "over TLS");

    let e = RosNode::open(&connection(tls(other.path(), &ca, "intruder")), NodeInfo::new(0, "/", "intruder").unwrap())
        .err()
        .expect("another CA's certificate cannot join");
    assert!(e.to_string().contains(&format!("tls/localhost:{port}")), "{e}");
}
