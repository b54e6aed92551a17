//! A ROS 2 node on zenoh, as rmw_zenoh makes one: a zenoh session connected to the lab's
//! router (`rmw_zenohd`), a liveliness token for the node and one for each publisher and
//! subscription (so `ros2 node list` and `ros2 topic list` show them), and samples on the
//! topics' data keys with rmw_zenoh's attachment.
//!
//! A subscription takes every sample on its topic, whatever its type, and keeps only those of
//! its own type hash that decode; the rest are dropped, counted by reason and logged (the
//! first five, then at every power of two), never handed on.

use crate::graph::{
    Attachment, Durability, EntityKind, Gid, GraphError, History, NodeInfo, Qos, Reliability, TopicInfo, gid, liveliness_key,
};
use crate::idl::{IdlError, dds_type_name, type_hash};
use crate::msgs::RosMessage;
use std::marker::PhantomData;
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::Duration;
use zenoh::Wait;
use zenoh::handlers::{RingChannel, RingChannelHandler};
use zenoh::liveliness::LivelinessToken;
use zenoh::qos::CongestionControl;
use zenoh::sample::Sample;

#[derive(Debug, thiserror::Error)]
pub enum RosError {
    #[error(transparent)]
    Graph(#[from] GraphError),
    #[error(transparent)]
    Idl(#[from] IdlError),
    #[error("zenoh config `{key}`: {message}")]
    Config { key: String, message: String },
    #[error(
        "cannot reach a zenoh router at {endpoints:?} ({message}); start one (`ros2 run rmw_zenoh_cpp rmw_zenohd` on a ROS 2 machine) or point `connect` at the lab's"
    )]
    NoRouter { endpoints: Vec<String>, message: String },
    #[error("zenoh: {0}")]
    Zenoh(String),
    #[error("not supported: {0}")]
    Unsupported(String),
}

/// How the node joins the lab's zenoh network.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Mode {
    /// As rmw_zenoh's nodes do: a peer that finds the others through the router and talks
    /// to them directly.
    #[default]
    Peer,
    /// Everything through the router.
    Client,
}

/// Where the router is and how the node is named.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Connection {
    pub mode: Mode,
    /// The router(s): `tcp/localhost:7447` by default, as in rmw_zenoh.
    pub connect: Vec<String>,
    /// A peer's own endpoints for the other peers (rmw_zenoh: `tcp/localhost:0`).
    pub listen: Vec<String>,
    /// How long opening waits for the router before it is an error.
    pub connect_timeout: Duration,
    /// TLS with mutual authentication (`tls/` endpoints); `None`: plain TCP.
    pub tls: Option<condex_link::TlsConfig>,
}

impl Default for Connection {
    fn default() -> Self {
        Self {
            mode: Mode::Peer,
            connect: vec!["tcp/localhost:7447".into()],
            listen: vec!["tcp/localhost:0".into()],
            connect_timeout: Duration::from_secs(5),
            tls: None,
        }
    }
}

impl Connection {
    /// The zenoh session config rmw_zenoh's default session config amounts to: multicast
    /// scouting off, gossip scouting through the router on.
    pub fn zenoh_config(&self) -> Result<zenoh::Config, RosError> {
        let mut c = zenoh::Config::default();
        let mut set = |k: &str, v: String| c.insert_json5(k, &v).map_err(|e| RosError::Config { key: k.into(), message: e.to_string() });
        set(
            "mode",
            match self.mode {
                Mode::Peer => "\"peer\"",
                Mode::Client => "\"client\"",
            }
            .into(),
        )?;
        let list = |v: &[String]| format!("[{}]", v.iter().map(|e| format!("{e:?}")).collect::<Vec<_>>().join(","));
        set("connect/endpoints", list(&self.connect))?;
        set("listen/endpoints", list(if self.mode == Mode::Peer { &self.listen } else { &[] }))?;
        set("connect/timeout_ms", self.connect_timeout.as_millis().to_string())?;
        set("connect/exit_on_failure", "true".into())?;
        set("scouting/multicast/enabled", "false".into())?;
        set("scouting/gossip/enabled", "true".into())?;
        let link = |e: condex_link::LinkError| RosError::Config { key: "transport/link".into(), message: e.to_string() };
        condex_link::cap_message_size(&mut c).map_err(link)?;
        if let Some(t) = &self.tls {
            t.apply(&mut c).map_err(link)?;
        }
        Ok(c)
    }
}

/// The system clock (ROS time), ns since the Unix epoch.
pub fn system_time_ns() -> i64 {
    std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).map_or(0, |d| d.as_nanos() as i64)
}

/// A ROS 2 node.
pub struct RosNode {
    session: zenoh::Session,
    info: NodeInfo,
    zid: String,
    node_id: u64,
    next_entity: AtomicU64,
    _token: LivelinessToken,
}

impl RosNode {
    pub fn open(connection: &Connection, info: NodeInfo) -> Result<Self, RosError> {
        let session = zenoh::open(connection.zenoh_config()?)
            .wait()
            .map_err(|e| RosError::NoRouter { endpoints: connection.connect.clone(), message: e.to_string() })?;
        let zid = session.zid().to_string();
        let node_id = 0;
        let key = liveliness_key(&zid, node_id, node_id, EntityKind::Node, &info, None);
        let token = session.liveliness().declare_token(&key).wait().map_err(|e| RosError::Zenoh(format!("declaring {key}: {e}")))?;
        tracing::info!(node = %info.name, namespace = %info.namespace, domain = info.domain_id, zid = %zid, "ROS 2 node on zenoh");
        Ok(Self { session, info, zid, node_id, next_entity: AtomicU64::new(node_id + 1), _token: token })
    }

    pub fn info(&self) -> &NodeInfo {
        &self.info
    }

    pub fn session(&self) -> &zenoh::Session {
        &self.session
    }

    fn endpoint<T: RosMessage>(&self, topic: &str, qos: Qos, kind: EntityKind) -> Result<(TopicInfo, String, LivelinessToken), RosError> {
        if qos.durability == Durability::TransientLocal {
            // rmw_zenoh keeps a publication cache and queries it for these; condex has neither,
            // so it must not advertise them.
            return Err(RosError::Unsupported(format!("{topic}: TRANSIENT_LOCAL durability (only VOLATILE)")));
        }
        let topic = TopicInfo { name: self.info.resolve(topic)?, type_name: T::TYPE_NAME.into(), type_hash: type_hash(T::TYPE_NAME)?, qos };
        let id = self.next_entity.fetch_add(1, Ordering::Relaxed);
        let key = liveliness_key(&self.zid, self.node_id, id, kind, &self.info, Some(&topic));
        let token = self.session.liveliness().declare_token(&key).wait().map_err(|e| RosError::Zenoh(format!("declaring {key}: {e}")))?;
        Ok((topic, key, token))
    }

    pub fn publisher<T: RosMessage>(&self, topic: &str, qos: Qos) -> Result<RosPublisher<T>, RosError> {
        let (topic, token_key, token) = self.endpoint::<T>(topic, qos, EntityKind::Publisher)?;
        let key = topic.data_key(self.info.domain_id);
        // rmw_zenoh blocks only a reliable keep-all publisher; the rest drop under congestion.
        // (It also marks best-effort publishers best effort in zenoh, which zenoh 1.10 offers
        // only as an unstable API; samples then go reliably, which no subscriber can tell.)
        let congestion = match (qos.reliability, qos.history) {
            (Reliability::Reliable, History::KeepAll) => CongestionControl::Block,
            _ => CongestionControl::Drop,
        };
        let publisher = self
            .session
            .declare_publisher(key.clone())
            .congestion_control(congestion)
            .wait()
            .map_err(|e| RosError::Zenoh(format!("declaring the publisher {key}: {e}")))?;
        // rmw_zenoh numbers a publisher's samples from 1.
        Ok(RosPublisher { topic, gid: gid(&token_key), publisher, sequence_number: 1, _token: token, _type: PhantomData })
    }

    pub fn subscriber<T: RosMessage>(&self, topic: &str, qos: Qos) -> Result<RosSubscriber<T>, RosError> {
        let (topic, _, token) = self.endpoint::<T>(topic, qos, EntityKind::Subscription)?;
        let prefix = format!("{}/{}/", self.info.domain_id, topic.name.trim_matches('/'));
        let depth = match qos.history {
            History::KeepLast(n) => n.clamp(1, 1024) as usize,
            History::KeepAll => 1024,
        };
        let subscriber = self
            .session
            .declare_subscriber(format!("{prefix}*/*"))
            .with(RingChannel::new(depth))
            .wait()
            .map_err(|e| RosError::Zenoh(format!("subscribing to {prefix}*/*: {e}")))?;
        Ok(RosSubscriber {
            dds_type: dds_type_name(&topic.type_name),
            topic,
            prefix,
            subscriber,
            counts: SubscriptionCounts::default(),
            _token: token,
            _type: PhantomData,
        })
    }
}

pub struct RosPublisher<T> {
    topic: TopicInfo,
    gid: [u8; 16],
    publisher: zenoh::pubsub::Publisher<'static>,
    sequence_number: i64,
    _token: LivelinessToken,
    _type: PhantomData<fn(&T)>,
}

impl<T: RosMessage> RosPublisher<T> {
    pub fn topic(&self) -> &TopicInfo {
        &self.topic
    }

    pub fn gid(&self) -> &[u8; 16] {
        &self.gid
    }

    pub fn publish(&mut self, message: &T) -> Result<(), RosError> {
        let attachment = Attachment { sequence_number: self.sequence_number, source_timestamp_ns: system_time_ns(), gid: self.gid };
        self.sequence_number += 1;
        self.publisher
            .put(message.encode())
            .attachment(attachment.encode().to_vec())
            .wait()
            .map_err(|e| RosError::Zenoh(format!("publishing on {}: {e}", self.publisher.key_expr())))
    }
}

/// Why samples were dropped, since the subscription began.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct SubscriptionCounts {
    pub received: u64,
    /// Another type name or type hash on the topic (another definition, another distribution).
    pub wrong_type: u64,
    /// No attachment, or not rmw_zenoh's.
    pub bad_attachment: u64,
    /// The payload is not this type's CDR (truncated, garbage, out of bounds).
    pub undecodable: u64,
}

impl SubscriptionCounts {
    pub fn dropped(&self) -> u64 {
        self.wrong_type + self.bad_attachment + self.undecodable
    }
}

/// A received message with its attachment.
#[derive(Debug, Clone)]
pub struct Received<T> {
    pub message: T,
    pub attachment: Attachment,
}

pub struct RosSubscriber<T> {
    topic: TopicInfo,
    dds_type: String,
    prefix: String,
    subscriber: zenoh::pubsub::Subscriber<RingChannelHandler<Sample>>,
    counts: SubscriptionCounts,
    _token: LivelinessToken,
    _type: PhantomData<fn() -> T>,
}

impl<T: RosMessage> RosSubscriber<T> {
    pub fn topic(&self) -> &TopicInfo {
        &self.topic
    }

    pub fn counts(&self) -> SubscriptionCounts {
        self.counts
    }

    /// The next good message that has arrived, if any (bad ones before it are dropped).
    pub fn try_recv(&mut self) -> Option<Received<T>> {
        while let Ok(Some(sample)) = self.subscriber.try_recv() {
            if let Some(r) = self.accept(&sample) {
                return Some(r);
            }
        }
        None
    }

    /// The newest good message that has arrived, if any (older ones are dropped silently:
    /// a newer state supersedes them).
    pub fn latest(&mut self) -> Option<Received<T>> {
        let mut newest = None;
        while let Some(r) = self.try_recv() {
            newest = Some(r);
        }
        newest
    }

    /// Waits up to `timeout` for a good message.
    pub fn recv_timeout(&mut self, timeout: Duration) -> Option<Received<T>> {
        let until = std::time::Instant::now() + timeout;
        loop {
            if let Some(r) = self.try_recv() {
                return Some(r);
            }
            let left = until.saturating_duration_since(std::time::Instant::now());
            if left.is_zero() {
                return None;
            }
            match self.subscriber.recv_timeout(left) {
                Ok(Some(sample)) => {
                    if let Some(r) = self.accept(&sample) {
                        return Some(r);
                    }
                }
                Ok(None) => return None,
                Err(_) => return None,
            }
        }
    }

    fn accept(&mut self, sample: &Sample) -> Option<Received<T>> {
        let key = sample.key_expr().as_str();
        let rest = key.strip_prefix(&self.prefix).unwrap_or_default();
        let decoded = match rest.split_once('/') {
            Some((ty, hash)) if ty == self.dds_type && hash == self.topic.type_hash => match sample.attachment() {
                None => Err((Drop::Attachment, "no attachment (rmw_zenoh sends one with every sample)".to_string())),
                Some(a) => match Attachment::decode(&a.to_bytes()) {
                    Err(e) => Err((Drop::Attachment, e.to_string())),
                    Ok(attachment) => match T::decode(&sample.payload().to_bytes()) {
                        Ok(message) => Ok(Received { message, attachment }),
                        Err(e) => Err((Drop::Undecodable, format!("not a {} (GID {}): {e}", T::TYPE_NAME, Gid(&attachment.gid)))),
                    },
                },
            },
            _ => Err((Drop::WrongType, format!("type {rest:?} is not {}/{}", self.dds_type, self.topic.type_hash))),
        };
        match decoded {
            Ok(r) => {
                self.counts.received += 1;
                Some(r)
            }
            Err((why, message)) => {
                match why {
                    Drop::WrongType => self.counts.wrong_type += 1,
                    Drop::Attachment => self.counts.bad_attachment += 1,
                    Drop::Undecodable => self.counts.undecodable += 1,
                }
                let dropped = self.counts.dropped();
                if dropped <= 5 || dropped.is_power_of_two() {
                    tracing::warn!(topic = %self.topic.name, dropped, "a sample on {key} was dropped: {message}");
                }
                None
            }
        }
    }
}

enum Drop {
    WrongType,
    Attachment,
    Undecodable,
}
