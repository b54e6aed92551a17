//! zenoh's TLS transport as the links configure it, on loopback, with certificates from
//! `scripts/certs/make-lab-certs.sh` (openssl): a peer with a certificate of the lab's CA
//! gets the data; a peer without a certificate, with one of another CA, with an expired one,
//! or over plain TCP, gets nothing.

use condex_link::{TlsConfig, cap_message_size};
use std::path::Path;
use std::process::Command;
use std::time::{Duration, Instant};
use zenoh::Wait;

fn certs(dir: &Path, args: &[&str]) {
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../scripts/certs/make-lab-certs.sh");
    let status = Command::new("bash").arg(script).arg(dir).args(args).status().expect("bash and openssl (the machine image has both)");
    assert!(status.success(), "make-lab-certs.sh {args:?}");
}

fn tls(dir: &Path, name: &str, ca: &Path) -> TlsConfig {
    TlsConfig {
        root_ca_certificate: ca.to_owned(),
        certificate: dir.join(format!("{name}.pem")),
        private_key: dir.join(format!("{name}.key")),
    }
}

fn base(endpoints_key: &str, endpoint: &str) -> zenoh::Config {
    let mut c = zenoh::Config::default();
    for (k, v) in [
        ("mode", "\"peer\"".to_string()),
        ("scouting/multicast/enabled", "false".into()),
        ("scouting/gossip/enabled", "false".into()),
        ("listen/endpoints", "[]".into()),
        ("connect/endpoints", "[]".into()),
        ("connect/timeout_ms", "2000".into()),
        ("connect/exit_on_failure", "true".into()),
        (endpoints_key, format!("[{endpoint:?}]")),
    ] {
        c.insert_json5(k, &v).unwrap();
    }
    cap_message_size(&mut c).unwrap();
    c
}

/// Whether a peer with `config` receives what the cell publishes, within 3 s (false also when
/// its session does not open).
fn receives(config: zenoh::Config, cell: &zenoh::Session, key: &str) -> bool {
    let Ok(peer) = zenoh::open(config).wait() else { return false };
    let sub = peer.declare_subscriber(key).wait().unwrap();
    let until = Instant::now() + Duration::from_secs(3);
    while Instant::now() < until {
        cell.put(key, "telemetry").wait().unwrap();
        if let Ok(Some(_)) = sub.recv_timeout(Duration::from_millis(100)) {
            return true;
        }
    }
    false
}

#[test]
fn only_peers_with_a_certificate_of_the_labs_ca_get_in() {
    let lab = tempfile::tempdir().unwrap();
    let other = tempfile::tempdir().unwrap();
    certs(lab.path(), &["cell", "planner", "--expired", "old"]);
    certs(other.path(), &["intruder"]);
    let ca = lab.path().join("ca.pem");
    let cell_tls = tls(lab.path(), "cell", &ca);
    cell_tls.validate("tls").unwrap();
    let port = std::net::TcpListener::bind("127.0.0.1:0").unwrap().local_addr().unwrap().port();
    let mut c = base("listen/endpoints", &format!("tls/localhost:{port}"));
    cell_tls.apply(&mut c).unwrap();
    let cell = zenoh::open(c).wait().unwrap();
    let connect = format!("tls/localhost:{port}");
    let key = "condex/cell0/arm/state";

    let peer = |t: Option<TlsConfig>| {
        let mut c = base("connect/endpoints", &connect);
        if let Some(t) = t {
            t.apply(&mut c).unwrap();
        } else {
            // TLS with the CA alone: no client certificate.
            c.insert_json5("transport/link/tls/root_ca_certificate", &format!("{:?}", ca.to_str().unwrap())).unwrap();
        }
        c
    };
    assert!(receives(peer(Some(tls(lab.path(), "planner", &ca))), &cell, key), "a certificate of the lab's CA gets in");
    assert!(!receives(peer(None), &cell, key), "no client certificate: refused");
    assert!(!receives(peer(Some(tls(other.path(), "intruder", &ca))), &cell, key), "another CA's certificate: refused");
    assert!(!receives(peer(Some(tls(lab.path(), "old", &ca))), &cell, key), "an expired certificate: refused");
    assert!(!receives(base("connect/endpoints", &format!("tcp/localhost:{port}")), &cell, key), "plain TCP to the TLS port: refused");
    // And the one that got in still does.
    assert!(receives(peer(Some(tls(lab.path(), "planner", &ca))), &cell, key));
}
