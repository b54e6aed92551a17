//! The zenoh bridge: the cell's iceoryx2 topics to remote machines and, only where allowed,
//! back into the cell.
//!
//! - `out` topics go from iceoryx2 to the zenoh key `condex/<cell_id>/<topic>`, each at most
//!   `max_rate_hz` (the newest sample wins; a 1 kHz arm state is telemetry at 50 Hz).
//! - `into_cell` topics (only `grasp/command` and `estop`) go from zenoh into iceoryx2.
//!   They need zenoh user/password
//!   authentication configured (`[auth]`): the bridge then refuses every zenoh peer without
//!   credentials in its dictionary, so an unauthenticated peer's command never arrives.
//!   Each names who may send it (`from`: certificate common names with `[tls]`, user names
//!   without), enforced by zenoh's access control: an authenticated peer off the list is
//!   refused too; and only samples put on the topic's own key come in (a put on a wildcard
//!   that matches it passes the access control's rules). Each comes in at most `max_rate_hz`
//!   (a burst of two); the rest are dropped, counted and logged, except an e-stop that
//!   engages after a release, which comes in at once.
//! - `side = "remote"` is the other end, on a remote machine that runs a planner on its own
//!   bus: it takes the cell's telemetry (`into_cell`: frames, arm and gripper state, outcomes,
//!   heartbeats) into that bus and sends only commands (`out`: `grasp/command`, `estop`) back.
//!   It too takes in only from the authenticated peers of its dictionary (the cell's bridge).
//! - Every payload is the versioned wire form of `condex_msgs::wire` (magic, wire and layout
//!   version, type id, length, then the `repr(C)` bytes), decodable from any language. A
//!   payload that does not decode (another version, another type, garbage) is dropped,
//!   counted and logged, never passed on; a decoded one is validated like any bus sample.
//!
//! `config/bridge.toml` is the default; every field is documented there.

use crate::{Bus, BusError, Publisher, Subscriber, Topics};
use condex_msgs::{ArmState, DepthFrame, EStop, GraspCandidates, GraspCommand, GraspOutcome, GripperState, Heartbeat, Message, wire};
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

pub const DEFAULT_BRIDGE_TOML: &str = include_str!("../../../config/bridge.toml");

#[derive(Debug, thiserror::Error)]
pub enum BridgeError {
    #[error("bridge config {path}: {message}")]
    Config { path: PathBuf, message: String },
    #[error("bridge config {path}, field `{field}`: {message}")]
    Field { path: PathBuf, field: String, message: String },
    #[error("zenoh: {0}")]
    Zenoh(String),
    #[error(transparent)]
    Bus(#[from] BusError),
}

#[derive(Clone, Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct OutTopic {
    pub topic: String,
    pub max_rate_hz: f64,
}

#[derive(Clone, Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct InTopic {
    pub topic: String,
    /// At most this many a second come in (a burst of two); the rest are dropped, counted
    /// and logged. An e-stop that engages after a release comes in at once.
    pub max_rate_hz: f64,
    /// Who may send it: the peers' certificate common names with `[tls]`, their `[auth]` user
    /// names without. zenoh's access control refuses it from anyone else. Required on a
    /// bridge that listens; on one that only connects (no `listen`), its peers are the ones
    /// it dials, whose names zenoh's user/password check does not tell it: leave it out there.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub from: Vec<String>,
}

#[derive(Clone, Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct AuthConfig {
    /// This bridge's own credentials (for the peers it connects to).
    pub user: String,
    pub password: String,
    /// `user:password` lines: the peers allowed to connect (required when anything comes in;
    /// a bridge that only sends may leave it out and only present its own credentials).
    #[serde(default)]
    pub dictionary_file: Option<PathBuf>,
}

/// Which end of the link a bridge is.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Side {
    /// On the robot PC: telemetry out, at most commands in.
    #[default]
    Cell,
    /// On a remote machine (a planner on a GPU workstation): telemetry in, commands out.
    Remote,
}

#[derive(Clone, Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct BridgeConfig {
    pub cell_id: String,
    #[serde(default)]
    pub side: Side,
    /// "peer" or "client" (a client needs a router in `connect`).
    pub mode: String,
    pub listen: Vec<String>,
    pub connect: Vec<String>,
    pub multicast_scouting: bool,
    #[serde(default)]
    pub out: Vec<OutTopic>,
    #[serde(default)]
    pub into_cell: Vec<InTopic>,
    #[serde(default)]
    pub auth: Option<AuthConfig>,
    /// TLS with mutual authentication (`[tls]`): every endpoint is then `tls/HOST:PORT`, and
    /// only peers with a certificate of the lab's CA connect. Absent: plain TCP.
    #[serde(default)]
    pub tls: Option<condex_link::TlsConfig>,
}

/// The message types a topic carries (the bridge forwards typed, validated messages).
fn topic_type(topics: &Topics, topic: &str) -> Option<&'static str> {
    let t = topics;
    [
        (&t.depth, DepthFrame::NAME),
        (&t.grasp_command, GraspCommand::NAME),
        (&t.grasp_candidates, GraspCandidates::NAME),
        (&t.grasp_outcome, GraspOutcome::NAME),
        (&t.arm_state, ArmState::NAME),
        (&t.gripper_state, GripperState::NAME),
        (&t.heartbeat, Heartbeat::NAME),
        (&t.estop, EStop::NAME),
    ]
    .into_iter()
    .find(|(name, _)| name.as_str() == topic)
    .map(|(_, ty)| ty)
}

/// The frame a message type is expressed in (a message that comes in gets this bus's header).
fn frame_of(type_name: &str) -> &'static str {
    match type_name {
        n if n == DepthFrame::NAME => "camera_depth_optical_frame",
        n if n == GripperState::NAME => "panda_hand",
        n if n == GraspCommand::NAME || n == GraspCandidates::NAME || n == GraspOutcome::NAME || n == ArmState::NAME => "panda_link0",
        _ => "",
    }
}

impl BridgeConfig {
    pub fn load(path: Option<&Path>, topics: &Topics) -> Result<Self, BridgeError> {
        let (text, name) = match path {
            None => (DEFAULT_BRIDGE_TOML.to_string(), PathBuf::from("config/bridge.toml (embedded)")),
            Some(p) => (
                condex_files::read_to_string(p, condex_files::CONFIG_MAX_BYTES)
                    .map_err(|e| BridgeError::Config { path: p.to_owned(), message: format!("cannot read it: {e}") })?,
                p.to_owned(),
            ),
        };
        let config: BridgeConfig = toml::from_str(&text).map_err(|e| BridgeError::Config { path: name.clone(), message: e.to_string() })?;
        config.validate(&name, topics)?;
        Ok(config)
    }

    pub fn validate(&self, path: &Path, topics: &Topics) -> Result<(), BridgeError> {
        let field = |f: &str, message: String| BridgeError::Field { path: path.to_owned(), field: f.to_string(), message };
        if self.cell_id.is_empty() || !self.cell_id.chars().all(|c| c.is_ascii_alphanumeric() || c == '-' || c == '_') {
            return Err(field("cell_id", format!("{:?} must be letters, digits, '-' or '_'", self.cell_id)));
        }
        if self.mode != "peer" && self.mode != "client" {
            return Err(field("mode", format!("{:?} is not \"peer\" or \"client\"", self.mode)));
        }
        if self.mode == "client" && self.connect.is_empty() {
            return Err(field("connect", "a client needs a router (or peer) to connect to".into()));
        }
        for (name, list) in [("listen", &self.listen), ("connect", &self.connect)] {
            for (i, e) in list.iter().enumerate() {
                condex_link::check_endpoint(e, self.tls.is_some()).map_err(|m| field(&format!("{name}[{i}]"), m))?;
            }
        }
        if let Some(t) = &self.tls {
            t.validate("tls").map_err(|e| BridgeError::Config { path: path.to_owned(), message: e.to_string() })?;
            // A scouted peer is dialed, and a dialing TLS side trusts the public web CAs besides
            // the lab's (zenoh 1.10's TLS client): with TLS, peers are the configured ones only.
            if self.multicast_scouting {
                return Err(field(
                    "multicast_scouting",
                    "with [tls] the bridge connects only to its configured endpoints: set it false".into(),
                ));
            }
        }
        let t = topics;
        let commands = [t.grasp_command.as_str(), t.estop.as_str()];
        let telemetry = [t.depth.as_str(), t.arm_state.as_str(), t.gripper_state.as_str(), t.grasp_outcome.as_str(), t.heartbeat.as_str()];
        for (i, o) in self.out.iter().enumerate() {
            if topic_type(topics, &o.topic).is_none() {
                return Err(field(
                    &format!("out[{i}].topic"),
                    format!(
                        "{:?} is not a topic the bridge forwards (camera/depth, grasp/*, arm/state, gripper/state, heartbeat, estop)",
                        o.topic
                    ),
                ));
            }
            if self.side == Side::Remote && !commands.contains(&o.topic.as_str()) {
                return Err(field(&format!("out[{i}].topic"), format!("{:?}: a remote side sends only {commands:?} to the cell", o.topic)));
            }
            if !(o.max_rate_hz.is_finite() && o.max_rate_hz > 0.0 && o.max_rate_hz <= 10_000.0) {
                return Err(field(&format!("out[{i}].max_rate_hz"), format!("{} is not in (0, 10000]", o.max_rate_hz)));
            }
        }
        for (i, it) in self.into_cell.iter().enumerate() {
            match self.side {
                // Only what a remote machine may legitimately say to a cell: a grasp to
                // execute (a remote planner) or an e-stop. Never states, which the cell's own
                // nodes own, and never hardware commands.
                Side::Cell if !commands.contains(&it.topic.as_str()) => {
                    return Err(field(
                        &format!("into_cell[{i}].topic"),
                        format!("{:?} may not come into the cell: only {:?} and {:?} may", it.topic, t.grasp_command, t.estop),
                    ));
                }
                // A remote planner's inputs; never a hardware command.
                Side::Remote if !telemetry.contains(&it.topic.as_str()) => {
                    return Err(field(
                        &format!("into_cell[{i}].topic"),
                        format!("{:?}: a remote side takes in only the cell's telemetry {telemetry:?}", it.topic),
                    ));
                }
                _ => {}
            }
            if self.out.iter().any(|o| o.topic == it.topic) {
                return Err(field(&format!("into_cell[{i}].topic"), format!("{:?} is also in `out`: a topic goes one way", it.topic)));
            }
            if self.into_cell[..i].iter().any(|o| o.topic == it.topic) {
                return Err(field(&format!("into_cell[{i}].topic"), format!("{:?} is listed twice", it.topic)));
            }
            if !(it.max_rate_hz.is_finite() && it.max_rate_hz > 0.0 && it.max_rate_hz <= 10_000.0) {
                return Err(field(&format!("into_cell[{i}].max_rate_hz"), format!("{} is not in (0, 10000]", it.max_rate_hz)));
            }
            let who = if self.tls.is_some() { "the certificate common names" } else { "the [auth] user names" };
            match (self.listen.is_empty(), it.from.is_empty()) {
                (false, true) => {
                    return Err(field(&format!("into_cell[{i}].from"), format!("give {who} of the peers that may send {:?}", it.topic)));
                }
                (true, false) => {
                    return Err(field(
                        &format!("into_cell[{i}].from"),
                        "this bridge only connects (no `listen`): what comes in comes from the peers it dials (`connect`), and zenoh does not tell it their names: remove `from`".into(),
                    ));
                }
                _ => {}
            }
            for (j, name) in it.from.iter().enumerate() {
                if name.is_empty() || !name.chars().all(|c| c.is_ascii_alphanumeric() || "-_.@".contains(c)) {
                    return Err(field(
                        &format!("into_cell[{i}].from[{j}]"),
                        format!("{name:?}: {who} are letters, digits, '-', '_', '.' or '@'"),
                    ));
                }
            }
        }
        // Whatever comes in, on either side, comes only from authenticated peers: commands into
        // a cell, and a remote planner's inputs (and a remote-side config run by mistake on the
        // robot PC lets nothing in unauthenticated).
        match &self.auth {
            None if !self.into_cell.is_empty() => {
                return Err(field(
                    "auth",
                    "topics coming in (`into_cell`) need zenoh authentication: give [auth] user, password and dictionary_file".into(),
                ));
            }
            Some(a) => {
                if a.user.is_empty() || a.password.is_empty() {
                    return Err(field("auth", "user and password must not be empty".into()));
                }
                match &a.dictionary_file {
                    None if !self.into_cell.is_empty() => {
                        return Err(field(
                            "auth.dictionary_file",
                            "a bridge that takes topics in needs the allowed peers (`user:password` lines)".into(),
                        ));
                    }
                    None => {}
                    Some(d) => {
                        let text = condex_files::read_to_string(d, condex_files::CONFIG_MAX_BYTES)
                            .map_err(|e| field("auth.dictionary_file", format!("cannot read {}: {e}", d.display())))?;
                        if !text.lines().any(|l| l.split_once(':').is_some_and(|(u, p)| !u.is_empty() && !p.is_empty())) {
                            return Err(field("auth.dictionary_file", format!("{} has no `user:password` line", d.display())));
                        }
                    }
                }
            }
            None => {}
        }
        Ok(())
    }

    /// The zenoh session config: loopback or configured endpoints only, multicast and
    /// gossip scouting as configured (off by default), authentication when configured.
    pub fn zenoh_config(&self) -> Result<zenoh::Config, BridgeError> {
        let mut c = zenoh::Config::default();
        let mut set = |k: &str, v: String| c.insert_json5(k, &v).map_err(|e| BridgeError::Zenoh(format!("config {k}: {e}")));
        set("mode", format!("{:?}", self.mode))?;
        set("scouting/multicast/enabled", self.multicast_scouting.to_string())?;
        set("scouting/gossip/enabled", "false".into())?;
        set("listen/endpoints", serde_json::to_string(&self.listen).expect("strings"))?;
        set("connect/endpoints", serde_json::to_string(&self.connect).expect("strings"))?;
        let link = |e: condex_link::LinkError| BridgeError::Zenoh(format!("config: {e}"));
        condex_link::cap_message_size(&mut c).map_err(link)?;
        if let Some(t) = &self.tls {
            t.apply(&mut c).map_err(link)?;
        }
        let mut set = |k: &str, v: String| c.insert_json5(k, &v).map_err(|e| BridgeError::Zenoh(format!("config {k}: {e}")));
        if let Some(a) = &self.auth {
            set("transport/auth/usrpwd/user", serde_json::to_string(&a.user).expect("a string"))?;
            set("transport/auth/usrpwd/password", serde_json::to_string(&a.password).expect("a string"))?;
            if let Some(d) = &a.dictionary_file {
                set("transport/auth/usrpwd/dictionary_file", serde_json::to_string(d).expect("a path"))?;
            }
        }
        if let Some(acl) = self.access_control() {
            set("access_control", acl.to_string())?;
        }
        Ok(c)
    }

    /// zenoh's access control for what comes in (absent when nothing does, or when the bridge
    /// does not listen): every peer is
    /// refused `put` and `delete` on every `into_cell` key, and each peer named in a `from` list
    /// is allowed on the keys that list it. A peer matches the subject `everyone` and its own
    /// (by certificate common name with `[tls]`, by user name without); zenoh lets a message in
    /// when any of a peer's subjects allows it, and a subject's deny rules win within it, so
    /// each named peer's policy denies the keys it is not listed on.
    pub fn access_control(&self) -> Option<serde_json::Value> {
        use serde_json::json;
        // A bridge that only connects takes in from the peers it dials (see `InTopic::from`).
        if self.into_cell.is_empty() || self.listen.is_empty() {
            return None;
        }
        let rule = |i: usize, permission: &str| {
            json!({
                "id": format!("{permission}-{}", self.into_cell[i].topic),
                "permission": permission,
                "flows": ["ingress"],
                "messages": ["put", "delete"],
                "key_exprs": [self.key(&self.into_cell[i].topic)],
            })
        };
        let n = self.into_cell.len();
        let mut rules: Vec<serde_json::Value> = (0..n).map(|i| rule(i, "deny")).collect();
        rules.extend((0..n).map(|i| rule(i, "allow")));
        let mut names: Vec<&str> = self.into_cell.iter().flat_map(|t| t.from.iter().map(String::as_str)).collect();
        names.sort_unstable();
        names.dedup();
        let property = if self.tls.is_some() { "cert_common_names" } else { "usernames" };
        let mut subjects = vec![json!({ "id": "everyone" })];
        let mut policies = vec![json!({
            "id": "nobody-sends-in",
            "subjects": ["everyone"],
            "rules": self.into_cell.iter().map(|t| format!("deny-{}", t.topic)).collect::<Vec<_>>(),
        })];
        for (k, name) in names.iter().enumerate() {
            subjects.push(json!({ "id": format!("peer-{k}"), property: [name] }));
            let rules: Vec<String> = self
                .into_cell
                .iter()
                .map(|t| format!("{}-{}", if t.from.iter().any(|f| f == name) { "allow" } else { "deny" }, t.topic))
                .collect();
            policies.push(json!({ "id": format!("from-{name}"), "subjects": [format!("peer-{k}")], "rules": rules }));
        }
        Some(json!({ "enabled": true, "default_permission": "allow", "rules": rules, "subjects": subjects, "policies": policies }))
    }

    pub fn key(&self, topic: &str) -> String {
        format!("condex/{}/{topic}", self.cell_id)
    }
}

/// Counts of one direction of one topic.
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub struct Counts {
    pub forwarded: u64,
    /// Out: samples superseded by a newer one within the rate limit. In: samples put on another
    /// key than the topic's (a wildcard), and payloads that did not
    /// decode or validate.
    pub dropped: u64,
    /// In: valid messages over the topic's rate limit.
    pub over_rate: u64,
}

trait Forward {
    fn topic(&self) -> &str;
    fn poll(&mut self, now_ns: u64) -> Result<bool, BridgeError>;
    fn counts(&self) -> Counts;
}

struct Out<T: Message> {
    sub: Subscriber<T>,
    publisher: zenoh::pubsub::Publisher<'static>,
    limit: RateLimit,
    pending: Option<Vec<u8>>,
    counts: Counts,
}

/// At most `rate` sends a second in the long run, with a burst of two: a token bucket.
/// A stream at exactly the limit (30 Hz frames under a 30 Hz limit) goes through as it
/// comes, jitter and all; a plain minimum interval would hold every early frame back until
/// its slot (at 30 Hz that added 18 ms to the median frame).
#[derive(Clone, Debug)]
struct RateLimit {
    period_ns: u64,
    /// Tokens, in ns of credit (one send costs `period_ns`), up to `2 * period_ns`.
    credit_ns: u64,
    last_ns: u64,
}

impl RateLimit {
    fn new(max_rate_hz: f64) -> Self {
        let period_ns = (1e9 / max_rate_hz) as u64;
        Self { period_ns, credit_ns: 2 * period_ns, last_ns: 0 }
    }

    /// Whether a send may go now; takes its token if so.
    fn try_take(&mut self, now_ns: u64) -> bool {
        if self.last_ns != 0 {
            self.credit_ns = (self.credit_ns + now_ns.saturating_sub(self.last_ns)).min(2 * self.period_ns);
        }
        self.last_ns = now_ns;
        if self.credit_ns >= self.period_ns {
            self.credit_ns -= self.period_ns;
            true
        } else {
            false
        }
    }
}

impl<T: Message> Forward for Out<T> {
    fn topic(&self) -> &str {
        self.sub.topic()
    }

    fn poll(&mut self, now_ns: u64) -> Result<bool, BridgeError> {
        use zenoh::Wait;
        let mut busy = false;
        while let Some(s) = self.sub.receive()? {
            if self.pending.is_some() {
                self.counts.dropped += 1;
            }
            self.pending = Some(wire::encode(&*s));
            busy = true;
        }
        if self.pending.is_some() && self.limit.try_take(now_ns) {
            let bytes = self.pending.take().expect("checked");
            self.publisher.put(bytes).wait().map_err(|e| BridgeError::Zenoh(format!("put on {}: {e}", self.publisher.key_expr())))?;
            self.counts.forwarded += 1;
            busy = true;
        }
        Ok(busy)
    }

    fn counts(&self) -> Counts {
        self.counts.clone()
    }
}

struct In<T: Message> {
    subscriber: zenoh::pubsub::Subscriber<zenoh::handlers::FifoChannelHandler<zenoh::sample::Sample>>,
    /// The topic's own key: a sample put on any other (a wildcard that matches it) is dropped.
    key: String,
    publisher: Publisher<T>,
    limit: RateLimit,
    /// A message that passes the rate limit when the last one forwarded was not such (an
    /// e-stop that engages after a release): the change comes in at once, its repeats at
    /// the rate.
    urgent: fn(&T) -> bool,
    urgent_last: bool,
    counts: Counts,
}

/// The most samples one forwarder takes in per poll, so a flood on one topic cannot keep the
/// others (an e-stop) waiting.
const MAX_IN_PER_POLL: usize = 64;

impl<T: Message> Forward for In<T> {
    fn topic(&self) -> &str {
        self.publisher.topic()
    }

    fn poll(&mut self, now_ns: u64) -> Result<bool, BridgeError> {
        let mut busy = false;
        for _ in 0..MAX_IN_PER_POLL {
            let Ok(Some(sample)) = self.subscriber.try_recv() else { break };
            busy = true;
            // zenoh's access control matches a put by the rules' keys that include its key,
            // so a put on a wildcard (`condex/<cell>/**`) passes rules written for the exact
            // key, and reaches this subscriber: only the exact key comes in.
            if sample.key_expr().as_str() != self.key {
                self.counts.dropped += 1;
                if self.counts.dropped <= 5 || self.counts.dropped.is_power_of_two() {
                    tracing::warn!(
                        topic = self.publisher.topic(),
                        dropped = self.counts.dropped,
                        "a put on {} dropped: only one on {} comes in",
                        sample.key_expr(),
                        self.key
                    );
                }
                continue;
            }
            let bytes = sample.payload().to_bytes();
            // Decoded straight into the loaned shared-memory sample, sent only when valid and
            // within the rate (the publisher then stamps the header with the cell's sequence
            // and time).
            let mut error = None;
            let mut over_rate = false;
            let mut was_urgent = false;
            let (limit, urgent, urgent_last) = (&mut self.limit, self.urgent, self.urgent_last);
            let sent = self.publisher.send_if(|m| match wire::decode_into(&bytes, m) {
                Ok(()) => {
                    was_urgent = urgent(m);
                    if (was_urgent && !urgent_last) || limit.try_take(now_ns) {
                        true
                    } else {
                        over_rate = true;
                        false
                    }
                }
                Err(e) => {
                    error = Some(e);
                    false
                }
            })?;
            if sent {
                self.counts.forwarded += 1;
                self.urgent_last = was_urgent;
            } else if over_rate {
                self.counts.over_rate += 1;
                if self.counts.over_rate <= 5 || self.counts.over_rate.is_power_of_two() {
                    tracing::warn!(
                        topic = self.publisher.topic(),
                        over_rate = self.counts.over_rate,
                        "{} comes in faster than its max_rate_hz: dropped",
                        sample.key_expr()
                    );
                }
            } else {
                self.counts.dropped += 1;
                if self.counts.dropped <= 5 || self.counts.dropped.is_power_of_two() {
                    let why = error.map_or_else(|| "no reason".to_string(), |e| e.to_string());
                    tracing::warn!(
                        topic = self.publisher.topic(),
                        dropped = self.counts.dropped,
                        "a zenoh payload on {} does not decode: {why}; dropped",
                        sample.key_expr()
                    );
                }
            }
        }
        Ok(busy)
    }

    fn counts(&self) -> Counts {
        self.counts.clone()
    }
}

/// The running bridge: one zenoh session and a forwarder per configured topic.
pub struct Bridge {
    _session: zenoh::Session,
    forwards: Vec<Box<dyn Forward>>,
}

impl Bridge {
    pub fn open(bus: &Bus, topics: &Topics, config: &BridgeConfig) -> Result<Self, BridgeError> {
        use zenoh::Wait;
        let session = zenoh::open(config.zenoh_config()?).wait().map_err(|e| BridgeError::Zenoh(format!("opening the session: {e}")))?;
        let mut forwards: Vec<Box<dyn Forward>> = Vec::new();
        for o in &config.out {
            let ty = topic_type(topics, &o.topic).expect("validated");
            let publisher = session
                .declare_publisher(config.key(&o.topic))
                .wait()
                .map_err(|e| BridgeError::Zenoh(format!("declaring {}: {e}", config.key(&o.topic))))?;
            macro_rules! out {
                ($t:ty) => {
                    Box::new(Out::<$t> {
                        sub: bus.subscriber::<$t>(&o.topic)?,
                        publisher,
                        limit: RateLimit::new(o.max_rate_hz),
                        pending: None,
                        counts: Counts::default(),
                    })
                };
            }
            forwards.push(match ty {
                n if n == DepthFrame::NAME => out!(DepthFrame),
                n if n == GraspCommand::NAME => out!(GraspCommand),
                n if n == GraspCandidates::NAME => out!(GraspCandidates),
                n if n == GraspOutcome::NAME => out!(GraspOutcome),
                n if n == ArmState::NAME => out!(ArmState),
                n if n == GripperState::NAME => out!(GripperState),
                n if n == Heartbeat::NAME => out!(Heartbeat),
                _ => out!(EStop),
            });
        }
        for t in &config.into_cell {
            let ty = topic_type(topics, &t.topic).expect("validated");
            let subscriber = session
                .declare_subscriber(config.key(&t.topic))
                .wait()
                .map_err(|e| BridgeError::Zenoh(format!("subscribing to {}: {e}", config.key(&t.topic))))?;
            macro_rules! inward {
                ($t:ty) => {
                    inward!($t, |_| false)
                };
                ($t:ty, $urgent:expr) => {
                    Box::new(In::<$t> {
                        subscriber,
                        key: config.key(&t.topic),
                        publisher: bus.publisher::<$t>(&t.topic, frame_of(<$t>::NAME))?,
                        limit: RateLimit::new(t.max_rate_hz),
                        urgent: $urgent,
                        urgent_last: false,
                        counts: Counts::default(),
                    })
                };
            }
            forwards.push(match ty {
                n if n == DepthFrame::NAME => inward!(DepthFrame),
                n if n == GraspCommand::NAME => inward!(GraspCommand),
                n if n == GraspCandidates::NAME => inward!(GraspCandidates),
                n if n == GraspOutcome::NAME => inward!(GraspOutcome),
                n if n == ArmState::NAME => inward!(ArmState),
                n if n == GripperState::NAME => inward!(GripperState),
                n if n == Heartbeat::NAME => inward!(Heartbeat),
                _ => inward!(EStop, |e: &EStop| e.engaged != 0),
            });
        }
        Ok(Self { _session: session, forwards })
    }

    /// Forwards whatever is waiting, both ways; true when something moved.
    pub fn poll(&mut self, now_ns: u64) -> Result<bool, BridgeError> {
        let mut busy = false;
        for f in &mut self.forwards {
            busy |= f.poll(now_ns)?;
        }
        Ok(busy)
    }

    /// (topic, direction, counts) of every forwarder.
    pub fn counts(&self) -> Vec<(String, Counts)> {
        self.forwards.iter().map(|f| (f.topic().to_string(), f.counts())).collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_rate_limit_passes_a_jittery_stream_at_the_limit_and_caps_a_faster_one() {
        let ms = 1_000_000u64;
        // 30 Hz with +-5 ms of jitter under a 30 Hz limit: every frame goes at once.
        let mut l = RateLimit::new(30.0);
        let sent = (1..=300u64).filter(|&i| l.try_take(i * 33_333_333 + if i % 2 == 0 { 5 * ms } else { 0 })).count();
        assert_eq!(sent, 300);
        // 1 kHz into a 50 Hz limit for 10 s: about 500 go (the burst adds at most 2).
        let mut l = RateLimit::new(50.0);
        let sent = (1..=10_000u64).filter(|&i| l.try_take(i * ms)).count();
        assert!((500..=502).contains(&sent), "{sent}");
    }

    #[test]
    fn the_embedded_config_is_valid_and_read_only() {
        let c = BridgeConfig::load(None, &Topics::default()).unwrap();
        assert!(c.into_cell.is_empty(), "by default nothing comes into the cell");
        assert!(!c.multicast_scouting);
        assert_eq!(c.key("arm/state"), "condex/cell0/arm/state");
    }

    #[test]
    fn commands_into_the_cell_need_authentication() {
        let topics = Topics::default();
        let mut c = BridgeConfig::load(None, &topics).unwrap();
        c.into_cell.push(InTopic { topic: "grasp/command".into(), max_rate_hz: 10.0, from: vec!["planner".into()] });
        let e = c.validate(Path::new("b.toml"), &topics).unwrap_err().to_string();
        assert!(e.contains("into_cell[0].topic") && e.contains("one way"), "the default sends commands out: {e}");
        c.out.retain(|o| o.topic != "grasp/command");
        let e = c.validate(Path::new("b.toml"), &topics).unwrap_err().to_string();
        assert!(e.contains("`auth`"), "{e}");
        let dir = tempfile::tempdir().unwrap();
        let dict = dir.path().join("users.txt");
        std::fs::write(&dict, "planner:secret\n").unwrap();
        c.auth = Some(AuthConfig { user: "cell".into(), password: "pw".into(), dictionary_file: None });
        assert!(c.validate(Path::new("b.toml"), &topics).unwrap_err().to_string().contains("auth.dictionary_file"));
        c.auth = Some(AuthConfig { user: "cell".into(), password: "pw".into(), dictionary_file: Some(dict) });
        c.validate(Path::new("b.toml"), &topics).unwrap();
        for forbidden in ["hw/joint_command", "arm/state"] {
            c.into_cell.push(InTopic { topic: forbidden.into(), max_rate_hz: 10.0, from: vec!["planner".into()] });
            let e = c.validate(Path::new("b.toml"), &topics).unwrap_err().to_string();
            assert!(e.contains("into_cell[1].topic") && e.contains("may not come into the cell"), "{e}");
            c.into_cell.pop();
        }
        // The remote side: telemetry in, commands out, never a hardware command.
        let mut r = c.clone();
        r.side = Side::Remote;
        r.auth = Some(AuthConfig { user: "planner".into(), password: "pw".into(), dictionary_file: None });
        r.out = vec![OutTopic { topic: "grasp/command".into(), max_rate_hz: 100.0 }];
        r.into_cell = ["camera/depth", "arm/state", "grasp/outcome"]
            .map(|t| InTopic { topic: t.into(), max_rate_hz: 100.0, from: vec!["cell".into()] })
            .to_vec();
        assert!(
            r.validate(Path::new("r.toml"), &topics).unwrap_err().to_string().contains("auth.dictionary_file"),
            "telemetry in comes from authenticated peers only"
        );
        r.auth = Some(AuthConfig { user: "planner".into(), password: "pw".into(), dictionary_file: Some(dir.path().join("users.txt")) });
        r.validate(Path::new("r.toml"), &topics).unwrap();
        r.into_cell.push(InTopic { topic: "hw/joint_command".into(), max_rate_hz: 100.0, from: vec!["cell".into()] });
        assert!(r.validate(Path::new("r.toml"), &topics).unwrap_err().to_string().contains("into_cell[3].topic"));
        r.into_cell.pop();
        r.out.push(OutTopic { topic: "arm/state".into(), max_rate_hz: 50.0 });
        assert!(r.validate(Path::new("r.toml"), &topics).unwrap_err().to_string().contains("out[1].topic"));
    }

    #[test]
    fn what_comes_in_names_its_senders_and_rate_and_zenoh_takes_the_access_control() {
        let topics = Topics::default();
        let dir = tempfile::tempdir().unwrap();
        let dict = dir.path().join("users.txt");
        std::fs::write(&dict, "planner:secret\npendant:secret\n").unwrap();
        let mut c = BridgeConfig::load(None, &topics).unwrap();
        c.out.retain(|o| o.topic != "grasp/command" && o.topic != "estop");
        c.auth = Some(AuthConfig { user: "cell".into(), password: "pw".into(), dictionary_file: Some(dict) });
        c.into_cell = vec![
            InTopic { topic: "grasp/command".into(), max_rate_hz: 10.0, from: vec!["planner".into()] },
            InTopic { topic: "estop".into(), max_rate_hz: 50.0, from: vec!["planner".into(), "pendant".into()] },
        ];
        c.validate(Path::new("b.toml"), &topics).unwrap();
        let check = |c: &BridgeConfig| c.validate(Path::new("b.toml"), &topics).unwrap_err().to_string();
        let mut bad = c.clone();
        bad.into_cell[1].from.clear();
        let e = check(&bad);
        assert!(e.contains("into_cell[1].from") && e.contains("user names"), "{e}");
        bad.into_cell[1].from = vec!["pen dant".into()];
        assert!(check(&bad).contains("into_cell[1].from[0]"));
        bad = c.clone();
        bad.into_cell[0].max_rate_hz = f64::INFINITY;
        assert!(check(&bad).contains("into_cell[0].max_rate_hz"));
        bad = c.clone();
        bad.into_cell[1].topic = "grasp/command".into();
        assert!(check(&bad).contains("listed twice"));

        let acl = c.access_control().unwrap();
        assert_eq!(acl["default_permission"], "allow");
        let policies = acl["policies"].as_array().unwrap();
        let rules_of = |id: &str| -> Vec<String> {
            let p = policies.iter().find(|p| p["id"] == id).unwrap();
            p["rules"].as_array().unwrap().iter().map(|r| r.as_str().unwrap().to_string()).collect()
        };
        assert_eq!(rules_of("nobody-sends-in"), ["deny-grasp/command", "deny-estop"]);
        assert_eq!(rules_of("from-planner"), ["allow-grasp/command", "allow-estop"]);
        assert_eq!(rules_of("from-pendant"), ["deny-grasp/command", "allow-estop"], "the pendant may stop the arm, never command it");
        let rule = acl["rules"].as_array().unwrap().iter().find(|r| r["id"] == "deny-estop").unwrap();
        assert_eq!(rule["key_exprs"][0], "condex/cell0/estop");
        assert!(acl["subjects"].as_array().unwrap().iter().any(|s| s["usernames"][0] == "pendant"));
        // zenoh itself reads it: a session opens with it (no endpoints, nothing sent).
        let mut config = c.clone();
        config.listen.clear();
        config.connect.clear();
        use zenoh::Wait;
        let session = zenoh::open(config.zenoh_config().unwrap()).wait().expect("zenoh takes the access control");
        drop(session);
        assert!(BridgeConfig { into_cell: Vec::new(), ..c.clone() }.access_control().is_none());
        // A bridge that only connects takes in from the peers it dials: no `from`, no rules.
        let mut dialing = c.clone();
        dialing.listen.clear();
        dialing.connect = vec!["tcp/127.0.0.1:7447".into()];
        let e = check(&dialing);
        assert!(e.contains("into_cell[0].from") && e.contains("only connects"), "{e}");
        for t in &mut dialing.into_cell {
            t.from.clear();
        }
        dialing.validate(Path::new("b.toml"), &topics).unwrap();
        assert!(dialing.access_control().is_none());
    }
}
