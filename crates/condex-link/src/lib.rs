//! What the cell's remote links share in their zenoh sessions: the zenoh bridge
//! (`condex-bus`) and the ROS 2 link (`condex-ros2`) both cross a lab's network.
//!
//! - [`TlsConfig`]: zenoh's TLS transport with mutual authentication. Each side presents a
//!   certificate signed by the lab's CA and accepts only peers whose certificate that CA
//!   signed; a connecting side also checks the listener's host name against its certificate.
//!   `scripts/certs/make-lab-certs.sh` makes a lab's CA and certificates.
//! - [`check_endpoint`]: with TLS configured, only `tls/` endpoints (a plaintext listener
//!   would let any peer in beside it), and TLS the only transport the session opens, for
//!   learned locators too ([`tls_only`]); without, only `tcp/`. Nothing may follow HOST:PORT.
//! - [`MAX_MESSAGE_BYTES`]: zenoh reassembles fragmented messages up to 1 GiB by default; the
//!   links cap it at what their largest message needs.
//! - [`refusals::AccessRefusals`]: the puts zenoh's access control refuses, logged as warnings
//!   with the peer's identity (zenoh says them only at its trace level).

pub mod refusals;

use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

/// The largest message a link reassembles: a depth frame's wire form is 1.25 MB, a ROS 2
/// 640x480 32FC1 image 1.2 MB; 8 MiB leaves room and refuses the absurd.
pub const MAX_MESSAGE_BYTES: usize = 8 << 20;

#[derive(Debug, thiserror::Error)]
pub enum LinkError {
    #[error("field `{field}`: {message}")]
    Field { field: String, message: String },
    #[error("zenoh config `{key}`: {message}")]
    Zenoh { key: String, message: String },
}

/// `[tls]` (the bridge) or `[ros2.tls]`: this machine's certificate and the lab's CA.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TlsConfig {
    /// The lab's CA certificate (PEM): the only issuer whose peers are let in.
    pub root_ca_certificate: PathBuf,
    /// This machine's certificate (PEM, signed by that CA; its names must include the host
    /// the peers connect to) and its private key (PEM).
    pub certificate: PathBuf,
    pub private_key: PathBuf,
}

impl TlsConfig {
    /// Each file exists, is a regular file of at most 1 MiB, and holds PEM of its kind.
    /// `section` names the config section in errors (`tls`, `ros2.tls`).
    pub fn validate(&self, section: &str) -> Result<(), LinkError> {
        for (field, path, kind) in [
            ("root_ca_certificate", &self.root_ca_certificate, "CERTIFICATE"),
            ("certificate", &self.certificate, "CERTIFICATE"),
            ("private_key", &self.private_key, "PRIVATE KEY"),
        ] {
            let err = |message: String| LinkError::Field { field: format!("{section}.{field}"), message };
            let text = condex_files::read_to_string(path, 1 << 20).map_err(|e| err(format!("cannot read {}: {e}", path.display())))?;
            if !text.lines().any(|l| l.starts_with("-----BEGIN ") && l.ends_with(&format!("{kind}-----"))) {
                return Err(err(format!("{} holds no PEM {kind} (scripts/certs/make-lab-certs.sh makes them)", path.display())));
            }
        }
        Ok(())
    }

    /// Sets zenoh's TLS transport: this certificate for listening and connecting, the CA for
    /// the peers', mutual authentication, host names checked, links closed when a
    /// certificate expires.
    pub fn apply(&self, c: &mut zenoh::Config) -> Result<(), LinkError> {
        let path = |p: &Path| serde_json::to_string(&p.to_string_lossy()).expect("a string");
        let ca = path(&self.root_ca_certificate);
        let cert = path(&self.certificate);
        let key = path(&self.private_key);
        for (k, v) in [
            ("root_ca_certificate", ca.as_str()),
            ("listen_certificate", cert.as_str()),
            ("listen_private_key", key.as_str()),
            ("connect_certificate", cert.as_str()),
            ("connect_private_key", key.as_str()),
            ("enable_mtls", "true"),
            ("verify_name_on_connect", "true"),
            ("close_link_on_expiration", "true"),
        ] {
            let key = format!("transport/link/tls/{k}");
            c.insert_json5(&key, v).map_err(|e| LinkError::Zenoh { key: key.clone(), message: e.to_string() })?;
        }
        tls_only(c)
    }
}

/// An endpoint of a link: `tls/HOST:PORT` with TLS, `tcp/HOST:PORT` without, nothing after
/// the port (zenoh reads `#...` after an endpoint as settings that override the session's:
/// `#enable_mtls=false` would turn the client check off). The error says what is wrong (the
/// caller names the field).
pub fn check_endpoint(endpoint: &str, tls: bool) -> Result<(), String> {
    let want = if tls { "tls" } else { "tcp" };
    let address = match endpoint.split_once('/') {
        Some((proto, rest)) if proto == want => rest,
        _ if tls => {
            return Err(format!(
                "{endpoint:?}: with TLS configured every endpoint is tls/HOST:PORT (a plaintext endpoint would let peers in without a certificate)"
            ));
        }
        _ => return Err(format!("{endpoint:?} is not tcp/HOST:PORT (tls/HOST:PORT needs a [tls] section)")),
    };
    if address.contains(['#', '?', '/']) {
        return Err(format!("{endpoint:?}: nothing may follow HOST:PORT (zenoh reads `#...` as settings that override the link's)"));
    }
    let port_ok = |p: &str| p.parse::<u16>().is_ok();
    let ok = match address.rsplit_once(':') {
        // [v6]:port, or host:port
        Some((host, port)) if host.starts_with('[') => host.len() > 2 && host.ends_with(']') && port_ok(port),
        Some((host, port)) => !host.is_empty() && !host.contains(':') && port_ok(port),
        None => false,
    };
    if ok { Ok(()) } else { Err(format!("{endpoint:?}: not {want}/HOST:PORT (a host, and a port of 0 to 65535)")) }
}

/// With TLS, the only transport a session may open, for its configured endpoints and for
/// any locator it learns of (scouting, gossip): no plaintext link beside the TLS ones.
pub fn tls_only(c: &mut zenoh::Config) -> Result<(), LinkError> {
    let key = "transport/link/protocols";
    c.insert_json5(key, "[\"tls\"]").map_err(|e| LinkError::Zenoh { key: key.into(), message: e.to_string() })
}

/// Caps the messages a session reassembles at [`MAX_MESSAGE_BYTES`].
pub fn cap_message_size(c: &mut zenoh::Config) -> Result<(), LinkError> {
    let key = "transport/link/rx/max_message_size";
    c.insert_json5(key, &MAX_MESSAGE_BYTES.to_string()).map_err(|e| LinkError::Zenoh { key: key.into(), message: e.to_string() })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn endpoints_match_the_transport() {
        assert!(check_endpoint("tcp/127.0.0.1:7447", false).is_ok());
        assert!(check_endpoint("tls/localhost:7447", true).is_ok());
        assert!(check_endpoint("tcp/127.0.0.1:7447", true).unwrap_err().contains("plaintext"));
        assert!(check_endpoint("tls/localhost:7447", false).unwrap_err().contains("[tls]"));
        assert!(check_endpoint("quic/localhost:7447", false).is_err() && check_endpoint("tcp/", false).is_err());
        assert!(check_endpoint("tls/0.0.0.0:7447#enable_mtls=false", true).unwrap_err().contains("override"));
        for bad in ["tls/:7447", "tls/localhost:", "tls/localhost:99999", "tls/a:b:7447"] {
            assert!(check_endpoint(bad, true).is_err(), "{bad}");
        }
        assert!(check_endpoint("tls/[::1]:7447", true).is_ok() && check_endpoint("tcp/10.0.0.5:0", false).is_ok());
    }

    #[test]
    fn files_that_are_not_pem_are_named() {
        let dir = tempfile::tempdir().unwrap();
        let pem = dir.path().join("ca.pem");
        std::fs::write(&pem, "-----BEGIN CERTIFICATE-----\nMIIB\n-----END CERTIFICATE-----\n").unwrap();
        let key = dir.path().join("k.pem");
        std::fs::write(&key, "not a key\n").unwrap();
        let t = TlsConfig { root_ca_certificate: pem.clone(), certificate: pem, private_key: key };
        let e = t.validate("tls").unwrap_err().to_string();
        assert!(e.contains("tls.private_key") && e.contains("PRIVATE KEY"), "{e}");
        let t = TlsConfig { private_key: dir.path().join("missing"), ..t };
        assert!(t.validate("ros2.tls").unwrap_err().to_string().contains("cannot read"));
    }
}
