//! The `bridge` node as a process, with zenoh on loopback (multicast scouting off): cell
//! telemetry reaches an authenticated remote peer as the documented wire form; a command
//! from an unauthenticated peer never reaches the cell, nor one from an authenticated peer off
//! the topic's `from` list (by user name, and with TLS by certificate common name); a listed
//! peer's does, at most at the topic's rate; and a payload that does not decode is dropped
//! and counted, never passed on.

mod common;

use common::wait_for;
use condex_bus::{Bus, Topics};
use condex_msgs::{ArmState, GraspCommand, Pose, wire};
use std::process::Stdio;
use std::time::Duration;
use zenoh::Wait;

fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0").unwrap().local_addr().unwrap().port()
}

fn peer(endpoint: &str, credentials: Option<(&str, &str)>) -> zenoh::Result<zenoh::Session> {
    let mut c = zenoh::Config::default();
    c.insert_json5("mode", "\"peer\"").unwrap();
    c.insert_json5("scouting/multicast/enabled", "false").unwrap();
    c.insert_json5("scouting/gossip/enabled", "false").unwrap();
    c.insert_json5("listen/endpoints", "[]").unwrap();
    c.insert_json5("connect/endpoints", &format!("[\"{endpoint}\"]")).unwrap();
    if let Some((user, password)) = credentials {
        c.insert_json5("transport/auth/usrpwd/user", &format!("\"{user}\"")).unwrap();
        c.insert_json5("transport/auth/usrpwd/password", &format!("\"{password}\"")).unwrap();
    }
    zenoh::open(c).wait()
}

/// A bridge process, killed if a test ends (or fails) without stopping it: a bridge left
/// running reaps the dead nodes of every later test's cell.
struct BridgeProcess(std::process::Child);

impl Drop for BridgeProcess {
    fn drop(&mut self) {
        if self.0.try_wait().ok().flatten().is_none() {
            let _ = self.0.kill();
            let _ = self.0.wait();
        }
    }
}

/// `condex node bridge` on `dir/bridge.toml`, its output in `dir/bridge.log`, once its
/// heartbeat is on the bus (returned with it).
fn spawn_bridge(ns: &str, dir: &std::path::Path) -> (BridgeProcess, Bus) {
    let log = std::fs::File::create(dir.join("bridge.log")).unwrap();
    let node = common::command()
        .args(["node", "bridge", "--namespace", ns, "--bridge"])
        .arg(dir.join("bridge.toml"))
        // The default log filter: what a lab's bridge logs.
        .env_remove("RUST_LOG")
        .stdout(log.try_clone().unwrap())
        .stderr(log)
        .stdin(Stdio::null())
        .spawn()
        .unwrap();
    let node = BridgeProcess(node);
    let bus = Bus::open("test", ns).unwrap();
    let heartbeat = bus.subscriber::<condex_msgs::Heartbeat>(&Topics::default().heartbeat).unwrap();
    wait_for("the bridge's heartbeat", Duration::from_secs(60), || heartbeat.receive().unwrap().map(|_| ()));
    (node, bus)
}

/// SIGTERM, and a clean exit within 20 s.
fn stop_bridge(node: &mut BridgeProcess, dir: &std::path::Path) {
    let node = &mut node.0;
    // SAFETY: kill(2) on our own child.
    unsafe { libc::kill(node.id() as i32, libc::SIGTERM) };
    let status = common::try_wait_for(Duration::from_secs(20), || node.try_wait().unwrap()).expect("the bridge stops on SIGTERM");
    assert!(status.success(), "{}", std::fs::read_to_string(dir.join("bridge.log")).unwrap_or_default());
}

fn command(grasp_id: u64) -> Box<GraspCommand> {
    let mut c = condex_msgs::boxed_zeroed::<GraspCommand>();
    c.grasp_id = grasp_id;
    c.object_id = 1;
    c.attempt = 1;
    c.width_m = 0.03;
    c.grasp_in_base = Pose::from_isometry(&nalgebra::Isometry3::translation(0.5, 0.0, 0.02));
    c
}

#[test]
fn telemetry_goes_out_and_only_authenticated_commands_come_in() {
    let ns = format!("it-bridge-{}", std::process::id());
    let cell_id = format!("it{}", std::process::id());
    let dir = common::test_log_dir("bridge");
    let port = free_port();
    let endpoint = format!("tcp/127.0.0.1:{port}");
    std::fs::write(dir.join("users.txt"), "planner:planner-pw\nviewer:viewer-pw\n").unwrap();
    let config = format!(
        "cell_id = \"{cell_id}\"\nmode = \"peer\"\nlisten = [\"{endpoint}\"]\nconnect = []\nmulticast_scouting = false\n\
         [[out]]\ntopic = \"arm/state\"\nmax_rate_hz = 50.0\n\
         [[into_cell]]\ntopic = \"grasp/command\"\nmax_rate_hz = 20.0\nfrom = [\"planner\"]\n\
         [auth]\nuser = \"bridge\"\npassword = \"bridge-pw\"\ndictionary_file = {:?}\n",
        dir.join("users.txt")
    );
    std::fs::write(dir.join("bridge.toml"), config).unwrap();
    let (mut node, bus) = spawn_bridge(&ns, &dir);
    let log_text = || std::fs::read_to_string(dir.join("bridge.log")).unwrap_or_default();
    let topics = Topics::default();
    let mut arm = bus.publisher::<ArmState>(&topics.arm_state, "panda_link0").unwrap();
    let commands = bus.subscriber::<GraspCommand>(&topics.grasp_command).unwrap();

    // Telemetry: an authenticated peer sees the arm state, decodable with the wire format.
    let remote = peer(&endpoint, Some(("planner", "planner-pw"))).expect("an authenticated peer connects");
    let states = remote.declare_subscriber(format!("condex/{cell_id}/arm/state")).wait().unwrap();
    let received = wait_for("the arm state over zenoh", Duration::from_secs(30), || {
        arm.send_with(|m| {
            m.q[3] = -2.0;
            m.tcp_in_base = Pose::from_isometry(&nalgebra::Isometry3::identity());
        })
        .unwrap();
        std::thread::sleep(Duration::from_millis(5));
        states.try_recv().unwrap().map(|s| s.payload().to_bytes().to_vec())
    });
    let state = wire::decode::<ArmState>(&received).unwrap();
    assert_eq!(state.q[3], -2.0);
    assert_eq!(remote.info().peers_zid().wait().count(), 1, "the authenticated peer is connected to the bridge");

    // An unauthenticated peer: refused by the bridge, its command never arrives.
    // (zenoh may refuse the session outright, or open it with no connection.)
    if let Ok(intruder) = peer(&endpoint, None) {
        assert_eq!(intruder.info().peers_zid().wait().count(), 0, "the bridge accepted a peer without credentials");
        let key = format!("condex/{cell_id}/grasp/command");
        for _ in 0..20 {
            let _ = intruder.put(&key, wire::encode(&*command(666))).wait();
            std::thread::sleep(Duration::from_millis(100));
        }
        assert!(commands.receive().unwrap().is_none(), "an unauthenticated peer's command reached the cell\n{}", log_text());
    }

    // A wrong password: refused too, and the bridge's log says so (zenoh's handshake, logged
    // at the default filter), as it logs every peer it accepts with its address.
    if let Ok(guesser) = peer(&endpoint, Some(("planner", "not-the-password"))) {
        assert_eq!(guesser.info().peers_zid().wait().count(), 0, "the bridge accepted a wrong password");
    }
    wait_for("the refused logins in the bridge's log", Duration::from_secs(10), || {
        let log = log_text();
        (log.contains("Invalid password") && log.contains("Expected extension")).then_some(())
    });
    assert!(log_text().contains("New transport link accepted from"), "{}", log_text());

    // The authenticated peer's garbage is dropped; its valid command arrives.
    let key = format!("condex/{cell_id}/grasp/command");
    remote.put(&key, b"not a condex message".to_vec()).wait().unwrap();
    let mut wrong_layout = wire::encode(&*command(7));
    wrong_layout[8] ^= 0xff;
    remote.put(&key, wrong_layout).wait().unwrap();
    let got = wait_for("the authenticated command in the cell", Duration::from_secs(30), || {
        remote.put(&key, wire::encode(&*command(42))).wait().unwrap();
        std::thread::sleep(Duration::from_millis(50));
        commands.receive().unwrap().map(|c| c.grasp_id)
    });
    assert_eq!(got, 42, "only the valid command comes in");
    wait_for("the bridge to log the undecodable payloads", Duration::from_secs(10), || {
        log_text().contains("does not decode").then_some(())
    });
    assert!(log_text().contains("layout version"), "the version mismatch is named:\n{}", log_text());

    // An authenticated peer off the `from` list: it gets the telemetry, but zenoh's access
    // control refuses its commands.
    let viewer = peer(&endpoint, Some(("viewer", "viewer-pw"))).expect("an authenticated viewer connects");
    let viewer_states = viewer.declare_subscriber(format!("condex/{cell_id}/arm/state")).wait().unwrap();
    wait_for("the arm state at the viewer", Duration::from_secs(30), || {
        arm.send_with(|m| m.tcp_in_base = Pose::IDENTITY).unwrap();
        std::thread::sleep(Duration::from_millis(5));
        viewer_states.try_recv().unwrap().map(|_| ())
    });
    while commands.receive().unwrap().is_some() {}
    for i in 0..20 {
        viewer.put(&key, wire::encode(&*command(1000 + i))).wait().unwrap();
        std::thread::sleep(Duration::from_millis(50));
    }
    assert!(commands.receive().unwrap().is_none(), "a peer off the `from` list commanded the cell\n{}", log_text());
    // Each refusal is logged with the peer's identity (its user name), a flood in part.
    let refused = format!("access control refused an incoming put on `{key}` from peer {}", viewer.zid());
    let refusal_lines = wait_for("the access control's refusals in the bridge's log", Duration::from_secs(10), || {
        let lines: Vec<String> = log_text().lines().filter(|l| l.contains(&refused)).map(str::to_owned).collect();
        (lines.len() >= 5).then_some(lines)
    });
    assert!(refusal_lines.iter().all(|l| l.contains("Username(viewer)") && l.contains("WARN")), "{refusal_lines:#?}");
    assert!(refusal_lines.len() <= 7 && refusal_lines.iter().any(|l| l.ends_with("16 refused so far")), "{refusal_lines:#?}");
    // Nor on a wildcard key that matches the command topic's (the access control's rules
    // name the exact key; the bridge takes only the exact key in).
    for wildcard in [format!("condex/{cell_id}/**"), format!("condex/{cell_id}/grasp/*"), "**".to_string()] {
        for i in 0..5 {
            viewer.put(&wildcard, wire::encode(&*command(2000 + i))).wait().unwrap();
            std::thread::sleep(Duration::from_millis(50));
        }
    }
    std::thread::sleep(Duration::from_millis(300));
    assert!(commands.receive().unwrap().is_none(), "a wildcard put commanded the cell\n{}", log_text());
    wait_for("the wildcard puts in the log", Duration::from_secs(10), || log_text().contains("only one on").then_some(()));

    // A flood from the listed peer: at most 20 a second (a burst of two) come in.
    let started = std::time::Instant::now();
    let mut sent = 0;
    while started.elapsed() < Duration::from_secs(1) {
        remote.put(&key, wire::encode(&*command(5000 + sent))).wait().unwrap();
        sent += 1;
    }
    std::thread::sleep(Duration::from_millis(500));
    let elapsed = started.elapsed().as_secs_f64();
    let mut arrived = 0;
    while commands.receive().unwrap().is_some() {
        arrived += 1;
    }
    eprintln!("a flood of {sent} commands in 1 s: {arrived} came in within {elapsed:.2} s");
    assert!(sent > 500, "the flood sent only {sent}");
    assert!(arrived >= 10 && arrived as f64 <= 20.0 * elapsed + 3.0, "{arrived} of {sent} came in within {elapsed:.2} s");
    wait_for("the bridge to log the flood", Duration::from_secs(10), || log_text().contains("faster than its max_rate_hz").then_some(()));
    // The listed peer matches the access control's `everyone` (refused) and its own subject
    // (allowed): none of its commands is said to be refused.
    let planner_refused = format!("from peer {}", remote.zid());
    assert!(!log_text().lines().any(|l| l.contains("access control refused") && l.contains(&planner_refused)), "{}", log_text());

    stop_bridge(&mut node, &dir);
    assert!(log_text().contains("bridge counts"), "{}", log_text());
}

/// A peer on `endpoint` with `tls` (or plain TCP), as the bridge's own session would be, with
/// the user name and password of the bridge's dictionary.
fn tls_peer(endpoint: &str, tls: Option<&condex_link::TlsConfig>) -> zenoh::Result<zenoh::Session> {
    let mut c = zenoh::Config::default();
    for (k, v) in [
        ("mode", "\"peer\"".to_string()),
        ("scouting/multicast/enabled", "false".into()),
        ("scouting/gossip/enabled", "false".into()),
        ("listen/endpoints", "[]".into()),
        ("connect/endpoints", format!("[{endpoint:?}]")),
        ("connect/timeout_ms", "2000".into()),
        ("connect/exit_on_failure", "true".into()),
        ("transport/auth/usrpwd/user", "\"remote\"".into()),
        ("transport/auth/usrpwd/password", "\"remote-pw\"".into()),
    ] {
        c.insert_json5(k, &v).unwrap();
    }
    if let Some(t) = tls {
        t.apply(&mut c).unwrap();
    }
    zenoh::open(c).wait()
}

#[test]
fn with_tls_only_a_peer_with_a_certificate_of_the_labs_ca_gets_telemetry() {
    let ns = format!("it-bridge-tls-{}", std::process::id());
    let cell_id = format!("tls{}", std::process::id());
    let dir = common::test_log_dir("bridge-tls");
    let certs = tempfile::tempdir().unwrap();
    let other = tempfile::tempdir().unwrap();
    for (d, names) in [(certs.path(), &["cell", "planner", "viewer"][..]), (other.path(), &["intruder"][..])] {
        let status =
            std::process::Command::new("bash").arg(common::repo("scripts/certs/make-lab-certs.sh")).arg(d).args(names).status().unwrap();
        assert!(status.success());
    }
    let ca = certs.path().join("ca.pem");
    let tls_of = |d: &std::path::Path, name: &str| condex_link::TlsConfig {
        root_ca_certificate: ca.clone(),
        certificate: d.join(format!("{name}.pem")),
        private_key: d.join(format!("{name}.key")),
    };
    let port = free_port();
    let endpoint = format!("tls/localhost:{port}");
    let t = tls_of(certs.path(), "cell");
    let config = format!(
        "cell_id = \"{cell_id}\"\nmode = \"peer\"\nlisten = [\"{endpoint}\"]\nconnect = []\nmulticast_scouting = false\n\
         [[out]]\ntopic = \"arm/state\"\nmax_rate_hz = 50.0\n\
         [[into_cell]]\ntopic = \"grasp/command\"\nmax_rate_hz = 20.0\nfrom = [\"planner\"]\n\
         [auth]\nuser = \"bridge\"\npassword = \"bridge-pw\"\ndictionary_file = {:?}\n\
         [tls]\nroot_ca_certificate = {:?}\ncertificate = {:?}\nprivate_key = {:?}\n",
        dir.join("users.txt"),
        t.root_ca_certificate,
        t.certificate,
        t.private_key
    );
    std::fs::write(dir.join("users.txt"), "remote:remote-pw\n").unwrap();
    std::fs::write(dir.join("bridge.toml"), &config).unwrap();
    // A plaintext listener beside TLS is refused by the config check, naming the field.
    std::fs::write(
        dir.join("bridge-plain.toml"),
        config.replace(&format!("listen = [\"{endpoint}\"]"), &format!("listen = [\"{endpoint}\", \"tcp/127.0.0.1:{port}\"]")),
    )
    .unwrap();
    let out = common::condex(&["node", "bridge", "--namespace", &ns, "--bridge", dir.join("bridge-plain.toml").to_str().unwrap()]);
    let text = common::text(&out);
    assert!(!out.status.success() && text.contains("listen[1]") && text.contains("plaintext"), "{text}");

    let (mut node, bus) = spawn_bridge(&ns, &dir);
    let log_text = || std::fs::read_to_string(dir.join("bridge.log")).unwrap_or_default();
    let topics = Topics::default();
    let mut arm = bus.publisher::<ArmState>(&topics.arm_state, "panda_link0").unwrap();
    let key = format!("condex/{cell_id}/arm/state");
    let mut gets = |session: &zenoh::Session, within: Duration| {
        let sub = session.declare_subscriber(&key).wait().unwrap();
        common::try_wait_for(within, || {
            arm.send_with(|m| {
                m.q[3] = -2.0;
                m.tcp_in_base = Pose::IDENTITY;
            })
            .unwrap();
            std::thread::sleep(Duration::from_millis(20));
            sub.try_recv().unwrap().map(|_| ())
        })
        .is_some()
    };
    let planner = tls_peer(&endpoint, Some(&tls_of(certs.path(), "planner"))).expect("the lab's certificate connects");
    let started = std::time::Instant::now();
    assert!(gets(&planner, Duration::from_secs(30)), "a peer with the lab's certificate gets the telemetry\n{}", log_text());
    eprintln!("telemetry over TLS after {:?}", started.elapsed());
    for (what, session) in [
        ("another CA's certificate", tls_peer(&endpoint, Some(&tls_of(other.path(), "intruder")))),
        ("plain TCP", tls_peer(&format!("tcp/localhost:{port}"), None)),
    ] {
        if let Ok(s) = session {
            assert!(!gets(&s, Duration::from_secs(3)), "{what}: got the telemetry");
        }
    }
    assert!(log_text().contains("invalid peer certificate"), "the refused certificate is logged:\n{}", log_text());
    // The lab's certificate, but not the one `from` names: telemetry yes, commands no. The
    // one it names commands the cell.
    let viewer = tls_peer(&endpoint, Some(&tls_of(certs.path(), "viewer"))).expect("the lab's certificate connects");
    assert!(gets(&viewer, Duration::from_secs(30)), "the viewer gets the telemetry\n{}", log_text());
    let commands = bus.subscriber::<GraspCommand>(&topics.grasp_command).unwrap();
    let key = format!("condex/{cell_id}/grasp/command");
    for i in 0..20 {
        viewer.put(&key, wire::encode(&*command(100 + i))).wait().unwrap();
        std::thread::sleep(Duration::from_millis(50));
    }
    assert!(commands.receive().unwrap().is_none(), "a certificate off the `from` list commanded the cell\n{}", log_text());
    // The refusal names the certificate's common name.
    let refused = format!("access control refused an incoming put on `{key}` from peer {}", viewer.zid());
    wait_for("the access control's refusal in the bridge's log", Duration::from_secs(10), || {
        log_text().lines().any(|l| l.contains(&refused) && l.contains("CertCommonName(viewer)")).then_some(())
    });
    let got = wait_for("the listed certificate's command", Duration::from_secs(30), || {
        planner.put(&key, wire::encode(&*command(77))).wait().unwrap();
        std::thread::sleep(Duration::from_millis(100));
        commands.receive().unwrap().map(|c| c.grasp_id)
    });
    assert_eq!(got, 77);
    stop_bridge(&mut node, &dir);
}
