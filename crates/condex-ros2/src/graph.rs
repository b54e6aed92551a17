//! The ROS 2 graph as rmw_zenoh (ROS 2 Jazzy, rmw_zenoh_cpp 0.2) writes it into zenoh: data
//! keys, liveliness tokens with the QoS encoded, entity GIDs and the attachment of each sample.
//!
//! - Data key: `<domain>/<topic without its leading slash>/<DDS type name>/<RIHS01 hash>`.
//! - Liveliness token, one per node and per publisher and subscription:
//!   `@ros2_lv/<domain>/<zenoh id>/<node id>/<entity id>/<NN|MP|MS>/<enclave>/<namespace>/<node>`
//!   and, for publishers and subscriptions, `/<topic>/<DDS type name>/<hash>/<QoS>`; every
//!   name mangled (`/` to `%`; the root namespace and enclave are `%`).
//! - QoS: `reliability:durability:history,depth:deadline s,ns:lifespan s,ns:liveliness,s,ns`,
//!   each field left empty where it is rmw_zenoh's default (reliable, volatile, keep last 42,
//!   infinite durations, automatic liveliness).
//! - GID: the 16 bytes of XXH3-128 of the entity's liveliness key (low half first).
//! - Attachment: zenoh-ext serialization of `(i64 sequence number, i64 source timestamp ns,
//!   [u8; 16] GID)`: 8 + 8 bytes little endian, the length 16 as LEB128, the 16 bytes.

use std::fmt;

pub const ADMIN_SPACE: &str = "@ros2_lv";

#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum GraphError {
    #[error("{what} {name:?}: {problem}")]
    Name { what: &'static str, name: String, problem: &'static str },
    #[error("attachment of {0} bytes is not rmw_zenoh's 33 (sequence number, source timestamp, 16-byte GID)")]
    AttachmentSize(usize),
    #[error("attachment GID length {0} is not 16")]
    GidLength(u8),
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Reliability {
    #[default]
    Reliable,
    BestEffort,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Durability {
    #[default]
    Volatile,
    TransientLocal,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum History {
    KeepLast(u32),
    KeepAll,
}

/// The QoS of a publisher or subscription (deadline, lifespan and liveliness are always
/// rmw_zenoh's defaults here).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Qos {
    pub reliability: Reliability,
    pub durability: Durability,
    pub history: History,
}

/// rmw_zenoh's default history depth.
const DEFAULT_DEPTH: u32 = 42;

impl Default for Qos {
    fn default() -> Self {
        Self { reliability: Reliability::Reliable, durability: Durability::Volatile, history: History::KeepLast(DEFAULT_DEPTH) }
    }
}

impl Qos {
    /// ROS 2's sensor-data profile: best effort, keep last 5.
    pub const SENSOR_DATA: Qos =
        Qos { reliability: Reliability::BestEffort, durability: Durability::Volatile, history: History::KeepLast(5) };

    /// A reliable, volatile profile keeping the last `depth` samples.
    pub fn reliable(depth: u32) -> Self {
        Self { history: History::KeepLast(depth), ..Self::default() }
    }

    /// The QoS part of a liveliness token.
    pub fn to_keyexpr(&self) -> String {
        let default = Qos::default();
        let mut s = String::new();
        if self.reliability != default.reliability {
            s.push_str(match self.reliability {
                Reliability::Reliable => "1",
                Reliability::BestEffort => "2",
            });
        }
        s.push(':');
        if self.durability != default.durability {
            s.push_str(match self.durability {
                Durability::TransientLocal => "1",
                Durability::Volatile => "2",
            });
        }
        s.push(':');
        match self.history {
            History::KeepLast(depth) => {
                s.push(',');
                if depth != DEFAULT_DEPTH {
                    s.push_str(&depth.to_string());
                }
            }
            History::KeepAll => s.push_str("2,"),
        }
        // Deadline, lifespan, liveliness: the defaults.
        s.push_str(":,:,:,,");
        s
    }
}

/// A node of the graph: where it is and what it is called.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct NodeInfo {
    pub domain_id: u32,
    /// `/` or `/a/b`.
    pub namespace: String,
    pub name: String,
}

fn is_token(s: &str) -> bool {
    !s.is_empty() && !s.starts_with(|c: char| c.is_ascii_digit()) && s.chars().all(|c| c.is_ascii_alphanumeric() || c == '_')
}

impl NodeInfo {
    /// Checks the names by ROS 2's rules (alphanumerics and `_`, no leading digit; a
    /// namespace absolute).
    pub fn new(domain_id: u32, namespace: &str, name: &str) -> Result<Self, GraphError> {
        if !is_token(name) {
            return Err(GraphError::Name {
                what: "node name",
                name: name.into(),
                problem: "is not letters, digits and '_' (not starting with a digit)",
            });
        }
        if domain_id > 232 {
            return Err(GraphError::Name { what: "domain id", name: domain_id.to_string(), problem: "is not in 0..=232" });
        }
        let ns_ok = namespace == "/" || (namespace.starts_with('/') && namespace[1..].split('/').all(is_token));
        if !ns_ok {
            return Err(GraphError::Name {
                what: "namespace",
                name: namespace.into(),
                problem: "is not `/` or `/a/b` (each part letters, digits, '_')",
            });
        }
        Ok(Self { domain_id, namespace: namespace.into(), name: name.into() })
    }

    /// A topic's fully qualified name: an absolute name as it is, a relative one under the
    /// namespace.
    pub fn resolve(&self, topic: &str) -> Result<String, GraphError> {
        let bad = |problem| GraphError::Name { what: "topic", name: topic.into(), problem };
        let relative = topic.strip_prefix('/');
        let body = relative.unwrap_or(topic);
        if !body.split('/').all(is_token) {
            return Err(bad("is not `/a/b` or `a/b` (each part letters, digits, '_', not starting with a digit; no `~`, no `{}`)"));
        }
        Ok(match relative {
            Some(_) => topic.to_owned(),
            None if self.namespace == "/" => format!("/{topic}"),
            None => format!("{}/{topic}", self.namespace),
        })
    }
}

/// `/` to `%`, as rmw_zenoh writes names into a liveliness key.
pub fn mangle(name: &str) -> String {
    name.replace('/', "%")
}

/// The kind of a graph entity, as in its liveliness token.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum EntityKind {
    Node,
    Publisher,
    Subscription,
}

impl EntityKind {
    pub fn as_str(self) -> &'static str {
        match self {
            EntityKind::Node => "NN",
            EntityKind::Publisher => "MP",
            EntityKind::Subscription => "MS",
        }
    }
}

/// A topic endpoint, as its token describes it.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct TopicInfo {
    /// Fully qualified: `/joint_states`.
    pub name: String,
    /// `package/msg/Name`.
    pub type_name: String,
    pub type_hash: String,
    pub qos: Qos,
}

impl TopicInfo {
    /// The data key of the topic's samples.
    pub fn data_key(&self, domain_id: u32) -> String {
        format!("{domain_id}/{}/{}/{}", self.name.trim_matches('/'), crate::idl::dds_type_name(&self.type_name), self.type_hash)
    }
}

/// One entity's liveliness key: `zid` is the zenoh session id, `node_id` the node's number in
/// the session and `entity_id` this entity's (the node's own for a node).
pub fn liveliness_key(zid: &str, node_id: u64, entity_id: u64, kind: EntityKind, node: &NodeInfo, topic: Option<&TopicInfo>) -> String {
    let mut key = format!(
        "{ADMIN_SPACE}/{}/{zid}/{node_id}/{entity_id}/{}/%/{}/{}",
        node.domain_id,
        kind.as_str(),
        mangle(&node.namespace),
        mangle(&node.name)
    );
    if let Some(t) = topic {
        key.push_str(&format!(
            "/{}/{}/{}/{}",
            mangle(&t.name),
            crate::idl::dds_type_name(&t.type_name),
            mangle(&t.type_hash),
            t.qos.to_keyexpr()
        ));
    }
    key
}

/// An entity's 16-byte GID from its liveliness key, as rmw_zenoh computes it.
pub fn gid(liveliness_key: &str) -> [u8; 16] {
    let h = xxhash_rust::xxh3::xxh3_128(liveliness_key.as_bytes());
    let mut g = [0u8; 16];
    g[..8].copy_from_slice(&(h as u64).to_le_bytes());
    g[8..].copy_from_slice(&((h >> 64) as u64).to_le_bytes());
    g
}

/// The attachment rmw_zenoh sends with every sample.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Attachment {
    pub sequence_number: i64,
    /// The publisher's system clock (ns since the Unix epoch) when it sent the sample.
    pub source_timestamp_ns: i64,
    pub gid: [u8; 16],
}

pub struct Gid<'a>(pub &'a [u8; 16]);

impl fmt::Display for Gid<'_> {
    /// As `ros2 topic info --verbose` prints a GID: dotted hex bytes.
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        for (i, b) in self.0.iter().enumerate() {
            if i > 0 {
                f.write_str(".")?;
            }
            write!(f, "{b:02x}")?;
        }
        Ok(())
    }
}

impl Attachment {
    pub const SIZE: usize = 33;

    pub fn encode(&self) -> [u8; Self::SIZE] {
        let mut b = [0u8; Self::SIZE];
        b[..8].copy_from_slice(&self.sequence_number.to_le_bytes());
        b[8..16].copy_from_slice(&self.source_timestamp_ns.to_le_bytes());
        b[16] = 16;
        b[17..].copy_from_slice(&self.gid);
        b
    }

    pub fn decode(b: &[u8]) -> Result<Self, GraphError> {
        if b.len() != Self::SIZE {
            return Err(GraphError::AttachmentSize(b.len()));
        }
        if b[16] != 16 {
            return Err(GraphError::GidLength(b[16]));
        }
        Ok(Self {
            sequence_number: i64::from_le_bytes(b[..8].try_into().expect("8 bytes")),
            source_timestamp_ns: i64::from_le_bytes(b[8..16].try_into().expect("8 bytes")),
            gid: b[17..].try_into().expect("16 bytes"),
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn qos_strings_are_rmw_zenohs() {
        assert_eq!(Qos::default().to_keyexpr(), "::,:,:,:,,");
        assert_eq!(Qos::reliable(10).to_keyexpr(), "::,10:,:,:,,");
        assert_eq!(Qos::SENSOR_DATA.to_keyexpr(), "2::,5:,:,:,,");
        let q = Qos { durability: Durability::TransientLocal, history: History::KeepAll, ..Qos::default() };
        assert_eq!(q.to_keyexpr(), ":1:2,:,:,:,,");
    }

    #[test]
    fn keys_and_tokens_are_rmw_zenohs() {
        let node = NodeInfo::new(0, "/", "condex").unwrap();
        let topic = TopicInfo {
            name: node.resolve("tf").unwrap(),
            type_name: "tf2_msgs/msg/TFMessage".into(),
            type_hash: "RIHS01_e369d0f05a23ae52508854b66f6aa0437f3449d652e8cbf22d5abe85d020f087".into(),
            qos: Qos::reliable(100),
        };
        assert_eq!(
            topic.data_key(0),
            "0/tf/tf2_msgs::msg::dds_::TFMessage_/RIHS01_e369d0f05a23ae52508854b66f6aa0437f3449d652e8cbf22d5abe85d020f087"
        );
        assert_eq!(
            liveliness_key("aabb", 0, 3, EntityKind::Publisher, &node, Some(&topic)),
            "@ros2_lv/0/aabb/0/3/MP/%/%/condex/%tf/tf2_msgs::msg::dds_::TFMessage_/RIHS01_e369d0f05a23ae52508854b66f6aa0437f3449d652e8cbf22d5abe85d020f087/::,100:,:,:,,"
        );
        assert_eq!(liveliness_key("aabb", 0, 0, EntityKind::Node, &node, None), "@ros2_lv/0/aabb/0/0/NN/%/%/condex");
        let ns = NodeInfo::new(3, "/lab/cell0", "condex").unwrap();
        assert_eq!(ns.resolve("camera/depth").unwrap(), "/lab/cell0/camera/depth");
        assert_eq!(ns.resolve("/tf").unwrap(), "/tf");
        assert!(ns.resolve("~/x").is_err() && ns.resolve("a//b").is_err() && ns.resolve("/").is_err());
        assert!(NodeInfo::new(0, "lab", "x").is_err() && NodeInfo::new(0, "/", "1x").is_err() && NodeInfo::new(300, "/", "x").is_err());
    }

    #[test]
    fn the_gid_is_xxh3_128_of_the_token() {
        // XXH3-128 of "" is 99aa06d3014798d86001c324468d497f (the reference test vector),
        // written as its low 64 bits, then its high 64 bits, little endian.
        assert_eq!(Gid(&gid("")).to_string(), "7f.49.8d.46.24.c3.01.60.d8.98.47.01.d3.06.aa.99");
    }

    #[test]
    fn attachments_round_trip_and_bad_ones_are_errors() {
        let a = Attachment { sequence_number: 7, source_timestamp_ns: 1_700_000_000_123_456_789, gid: [9; 16] };
        let b = a.encode();
        assert_eq!(b[16], 16);
        assert_eq!(Attachment::decode(&b).unwrap(), a);
        assert_eq!(Attachment::decode(&b[..20]).unwrap_err(), GraphError::AttachmentSize(20));
        let mut c = b;
        c[16] = 15;
        assert_eq!(Attachment::decode(&c).unwrap_err(), GraphError::GidLength(15));
    }
}
