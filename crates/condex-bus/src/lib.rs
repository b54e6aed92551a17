//! The cell's local bus: iceoryx2 `ipc` publish-subscribe for every topic, with an iceoryx2
//! event service beside each topic so receivers block in a `WaitSet` instead of polling.
//!
//! - [`Topics`] names every topic (`config/topics.toml`, embedded as the default); a bus
//!   namespace prefixes them, so several cells (or parallel tests) share a host.
//! - [`Bus`] is one iceoryx2 node: it makes typed [`Publisher`]s and [`Subscriber`]s and
//!   finds dead peers (a process killed without cleaning up), says so in the log and removes
//!   their stale resources, so a restarted node can take their place.
//! - A [`Subscriber`] validates every sample ([`condex_msgs::Message::validate`]); a bad one
//!   is counted, logged with the topic and the field, and never handed on.
//!
//! - [`bridge`] forwards configured topics to zenoh and, where allowed and authenticated,
//!   back into the cell.
//!
//! Service settings are a function of the message type alone, so whichever node opens a
//! topic first creates it with the settings every other node expects.

pub mod bridge;
mod topics;

pub use topics::{TopicError, Topics};

use condex_msgs::Message;
use iceoryx2::node::NodeView;
use iceoryx2::port::listener::Listener;
use iceoryx2::port::notifier::Notifier;
use iceoryx2::prelude::*;
use std::time::Duration;

pub type Sample<T> = iceoryx2::sample::Sample<ipc::Service, T, ()>;
pub type WaitSet = iceoryx2::waitset::WaitSet<ipc::Service>;
/// The event listener beside a topic (what a [`WaitSet`] waits on).
pub type TopicListener = Listener<ipc::Service>;

#[derive(Debug, thiserror::Error)]
pub enum BusError {
    #[error("iceoryx2 node {node:?}: {what}")]
    Node { node: String, what: String },
    #[error(
        "topic {topic:?}: {what}. Check that every node runs the same condex build and config/topics.toml; a crashed node's leftovers are removed by the next node that starts"
    )]
    Topic { topic: String, what: String },
    #[error("topic {topic:?}: {what}")]
    Io { topic: String, what: String },
}

/// Which peers a [`Bus::reap_dead_peers`] call found dead.
#[derive(Debug, Default, Clone, PartialEq, Eq)]
pub struct DeadPeers {
    pub names: Vec<String>,
}

/// One iceoryx2 node of the cell.
pub struct Bus {
    node: Node<ipc::Service>,
    name: String,
    namespace: String,
}

impl Bus {
    /// Creates the node `name` in `namespace` (e.g. "cell0"); removes dead peers first.
    pub fn open(name: &str, namespace: &str) -> Result<Self, BusError> {
        let err = |what: String| BusError::Node { node: name.to_string(), what };
        // iceoryx2 logs its own warnings (dead nodes it cleans up) at length; ours say it.
        iceoryx2::prelude::set_log_level_from_env_or(iceoryx2::prelude::LogLevel::Error);
        let node_name = NodeName::new(&format!("{namespace}/{name}")).map_err(|e| err(format!("invalid node name: {e:?}")))?;
        let node = NodeBuilder::new()
            .name(&node_name)
            .signal_handling_mode(SignalHandlingMode::HandleTerminationRequests)
            .create::<ipc::Service>()
            .map_err(|e| err(format!("cannot create the node: {e:?}")))?;
        let bus = Self { node, name: name.to_string(), namespace: namespace.to_string() };
        bus.reap_dead_peers();
        Ok(bus)
    }

    pub fn name(&self) -> &str {
        &self.name
    }

    pub fn namespace(&self) -> &str {
        &self.namespace
    }

    fn service_name(&self, topic: &str) -> Result<ServiceName, BusError> {
        ServiceName::new(&format!("{}/{topic}", self.namespace))
            .map_err(|e| BusError::Topic { topic: topic.to_string(), what: format!("not a valid service name: {e:?}") })
    }

    fn event_service(&self, topic: &str) -> Result<iceoryx2::service::port_factory::event::PortFactory<ipc::Service>, BusError> {
        let name = ServiceName::new(&format!("{}/{topic}/event", self.namespace))
            .map_err(|e| BusError::Topic { topic: topic.to_string(), what: format!("not a valid service name: {e:?}") })?;
        self.node
            .service_builder(&name)
            .event()
            .max_notifiers(8)
            .max_listeners(16)
            .max_nodes(32)
            .open_or_create()
            .map_err(|e| BusError::Topic { topic: topic.to_string(), what: format!("cannot open its event service: {e:?}") })
    }

    fn pubsub<T: Message>(
        &self,
        topic: &str,
    ) -> Result<iceoryx2::service::port_factory::publish_subscribe::PortFactory<ipc::Service, T, ()>, BusError> {
        // Frames are large and only the latest matters; small messages queue.
        let big = size_of::<T>() > 64 * 1024;
        self.node
            .service_builder(&self.service_name(topic)?)
            .publish_subscribe::<T>()
            .max_publishers(16)
            .max_subscribers(16)
            .max_nodes(32)
            .subscriber_max_buffer_size(if big { 2 } else { 64 })
            .subscriber_max_borrowed_samples(if big { 2 } else { 4 })
            .history_size(T::HISTORY)
            .enable_safe_overflow(true)
            .open_or_create()
            .map_err(|e| BusError::Topic { topic: topic.to_string(), what: format!("cannot open it for {}: {e:?}", T::NAME) })
    }

    pub fn publisher<T: Message>(&self, topic: &str, frame_id: &str) -> Result<Publisher<T>, BusError> {
        let service = self.pubsub::<T>(topic)?;
        let publisher = service
            .publisher_builder()
            .create()
            .map_err(|e| BusError::Topic { topic: topic.to_string(), what: format!("cannot create a publisher: {e:?}") })?;
        let notifier = self
            .event_service(topic)?
            .notifier_builder()
            .create()
            .map_err(|e| BusError::Topic { topic: topic.to_string(), what: format!("cannot create a notifier: {e:?}") })?;
        Ok(Publisher { publisher, notifier, _service: service, topic: topic.to_string(), frame_id: frame_id.to_string(), seq: 0 })
    }

    pub fn subscriber<T: Message>(&self, topic: &str) -> Result<Subscriber<T>, BusError> {
        let service = self.pubsub::<T>(topic)?;
        let subscriber = service
            .subscriber_builder()
            .create()
            .map_err(|e| BusError::Topic { topic: topic.to_string(), what: format!("cannot create a subscriber: {e:?}") })?;
        let listener = self
            .event_service(topic)?
            .listener_builder()
            .create()
            .map_err(|e| BusError::Topic { topic: topic.to_string(), what: format!("cannot create a listener: {e:?}") })?;
        Ok(Subscriber {
            subscriber,
            listener,
            _service: service,
            topic: topic.to_string(),
            received: Default::default(),
            rejected: Default::default(),
        })
    }

    /// A listener of `topic`'s events (every send wakes it), for a WaitSet that waits on a
    /// topic without subscribing to it.
    pub fn listener(&self, topic: &str) -> Result<Listener<ipc::Service>, BusError> {
        self.event_service(topic)?
            .listener_builder()
            .create()
            .map_err(|e| BusError::Topic { topic: topic.to_string(), what: format!("cannot create a listener: {e:?}") })
    }

    /// A WaitSet that also returns on SIGINT/SIGTERM.
    pub fn waitset(&self) -> Result<WaitSet, BusError> {
        WaitSetBuilder::new()
            .signal_handling_mode(SignalHandlingMode::HandleTerminationRequests)
            .create::<ipc::Service>()
            .map_err(|e| BusError::Node { node: self.name.clone(), what: format!("cannot create a WaitSet: {e:?}") })
    }

    /// True once SIGINT or SIGTERM arrived. Any other signal that interrupts the wait is not a
    /// request to stop: a process stopped (SIGSTOP, Ctrl-Z, a debugger) and continued sees its
    /// sleep fail with EINTR, and must run on.
    pub fn termination_requested(&self) -> bool {
        matches!(self.node.wait(Duration::ZERO), Err(iceoryx2::node::NodeWaitFailure::TerminationRequest))
    }

    /// The live nodes of this namespace other than this one.
    pub fn live_peers(&self) -> Vec<String> {
        let mut alive = Vec::new();
        let ours = format!("{}/", self.namespace);
        let me = format!("{}/{}", self.namespace, self.name);
        let listed = Node::<ipc::Service>::list(self.node.config(), |state| {
            if let NodeState::Alive(view) = state
                && let Some(name) = view.details().as_ref().map(|d| d.name().to_string())
                && name.starts_with(&ours)
                && name != me
            {
                alive.push(name);
            }
            CallbackProgression::Continue
        });
        if let Err(e) = listed {
            tracing::warn!(node = %self.name, "cannot list the iceoryx2 nodes: {e:?}");
        }
        alive
    }

    /// Finds nodes whose process died without cleaning up, logs each, and removes their
    /// stale resources. Call it at start and now and then (e.g. once a second); a real-time
    /// loop leaves it to a [`Reaper`] on another thread (removing a dead node's resources
    /// takes milliseconds).
    pub fn reap_dead_peers(&self) -> DeadPeers {
        self.reaper().reap()
    }

    /// A [`Reaper`] of this node's peers, to move to another thread.
    pub fn reaper(&self) -> Reaper {
        Reaper { config: self.node.config().clone(), name: self.name.clone(), namespace: self.namespace.clone() }
    }
}

/// Dead-peer reaping ([`Bus::reap_dead_peers`]) without the node: it can run on a thread of
/// its own, so a 1 kHz loop does not stall while a killed peer's resources are removed
/// (measured: 0.6 ms for the listing alone, 17 ms with a removal, on an idle 2-core host).
#[derive(Clone, Debug)]
pub struct Reaper {
    config: iceoryx2::config::Config,
    name: String,
    namespace: String,
}

impl Reaper {
    /// See [`Bus::reap_dead_peers`].
    pub fn reap(&self) -> DeadPeers {
        let mut dead = Vec::new();
        let listed = Node::<ipc::Service>::list(&self.config, |state| {
            if let NodeState::Dead(view) = state {
                let name = view.details().as_ref().map(|d| d.name().to_string()).unwrap_or_else(|| "<unnamed>".to_string());
                dead.push((name, view));
            }
            CallbackProgression::Continue
        });
        if let Err(e) = listed {
            tracing::warn!(node = %self.name, "cannot list the iceoryx2 nodes: {e:?}");
        }
        let mut names = Vec::new();
        let ours = format!("{}/", self.namespace);
        for (name, view) in dead {
            // Another node (or iceoryx2's own cleanup on open) may be removing it already.
            let removal = match view.try_remove_stale_resources() {
                Ok(()) => "removed its stale resources".to_string(),
                Err(e) => format!("its stale resources are being removed ({e:?})"),
            };
            if name.starts_with(&ours) {
                tracing::warn!(node = %self.name, "peer node {name} died without cleaning up; {removal}");
            } else {
                tracing::debug!(node = %self.name, "a node of another cell, {name}, died; {removal}");
            }
            names.push(name);
        }
        DeadPeers { names }
    }
}

/// A typed publisher: fills the header, sends, and wakes the topic's listeners.
pub struct Publisher<T: Message> {
    publisher: iceoryx2::port::publisher::Publisher<ipc::Service, T, ()>,
    notifier: Notifier<ipc::Service>,
    _service: iceoryx2::service::port_factory::publish_subscribe::PortFactory<ipc::Service, T, ()>,
    topic: String,
    frame_id: String,
    seq: u64,
}

impl<T: Message> Publisher<T> {
    pub fn topic(&self) -> &str {
        &self.topic
    }

    /// Loans a zeroed sample in shared memory, lets `fill` write it in place, stamps the
    /// header (sequence, monotonic time, frame id) and sends it: no copy of the payload.
    pub fn send_with(&mut self, fill: impl FnOnce(&mut T)) -> Result<(), BusError> {
        self.send_if(|m| {
            fill(m);
            true
        })
        .map(|_| ())
    }

    /// Like [`Publisher::send_with`], but `fill` may decline (return false): the loaned
    /// sample is then dropped unsent. Returns whether it was sent.
    pub fn send_if(&mut self, fill: impl FnOnce(&mut T) -> bool) -> Result<bool, BusError> {
        let io = |what: String| BusError::Io { topic: self.topic.clone(), what };
        let mut sample = self.publisher.loan_uninit().map_err(|e| io(format!("cannot loan a sample: {e:?}")))?;
        let msg = condex_msgs::zero_in_place(sample.payload_mut());
        if !fill(msg) {
            return Ok(false);
        }
        self.seq += 1;
        *msg.header_mut() = condex_msgs::Header::new(self.seq, &self.frame_id);
        // SAFETY: the payload was initialized by `zero_in_place` above.
        let sample = unsafe { sample.assume_init() };
        sample.send().map_err(|e| io(format!("cannot send: {e:?}")))?;
        self.notifier.notify().map_err(|e| io(format!("cannot notify: {e:?}")))?;
        Ok(true)
    }

    /// Connects subscribers that arrived since the last send and hands them the topic's
    /// history (iceoryx2 does this on every send; a rarely sending publisher calls this now
    /// and then, so a restarted node gets the history without waiting for the next sample).
    pub fn update_connections(&self) -> Result<(), BusError> {
        use iceoryx2::port::update_connections::UpdateConnections;
        self.publisher
            .update_connections()
            .map_err(|e| BusError::Io { topic: self.topic.clone(), what: format!("cannot update its connections: {e:?}") })
    }

    /// Sends a copy of `msg` with a fresh header.
    pub fn send(&mut self, msg: &T) -> Result<(), BusError>
    where
        T: Copy,
    {
        self.send_with(|m| *m = *msg)
    }
}

/// A typed subscriber that hands on only valid samples.
pub struct Subscriber<T: Message> {
    subscriber: iceoryx2::port::subscriber::Subscriber<ipc::Service, T, ()>,
    listener: Listener<ipc::Service>,
    _service: iceoryx2::service::port_factory::publish_subscribe::PortFactory<ipc::Service, T, ()>,
    topic: String,
    received: std::cell::Cell<u64>,
    rejected: std::cell::Cell<u64>,
}

impl<T: Message> Subscriber<T> {
    pub fn topic(&self) -> &str {
        &self.topic
    }

    /// The next valid sample, if any; invalid ones are counted, logged and dropped.
    pub fn receive(&self) -> Result<Option<Sample<T>>, BusError> {
        loop {
            let sample = self
                .subscriber
                .receive()
                .map_err(|e| BusError::Io { topic: self.topic.clone(), what: format!("cannot receive: {e:?}") })?;
            let Some(sample) = sample else { return Ok(None) };
            self.received.set(self.received.get() + 1);
            match sample.payload().validate() {
                Ok(()) => return Ok(Some(sample)),
                Err(e) => {
                    self.rejected.set(self.rejected.get() + 1);
                    tracing::warn!(topic = %self.topic, rejected = self.rejected.get(), "rejected a {}: {e}", T::NAME);
                }
            }
        }
    }

    /// The newest valid sample, dropping older ones.
    pub fn latest(&self) -> Result<Option<Sample<T>>, BusError> {
        let mut last = None;
        while let Some(s) = self.receive()? {
            last = Some(s);
        }
        Ok(last)
    }

    /// The listener to attach to a WaitSet; it fires when a publisher sent.
    pub fn listener(&self) -> &Listener<ipc::Service> {
        &self.listener
    }

    /// Consumes pending wake-ups (call after the WaitSet fired for this subscriber).
    pub fn clear_events(&self) {
        let _ = self.listener.try_wait(|_| {});
    }

    /// Samples received and rejected since start.
    pub fn counts(&self) -> (u64, u64) {
        (self.received.get(), self.rejected.get())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use condex_msgs::{ArmState, JointCommand, Pose};

    fn namespace(tag: &str) -> String {
        format!("test-{tag}-{}", std::process::id())
    }

    #[test]
    fn publishes_and_receives_in_one_process() {
        let ns = namespace("pubsub");
        let bus = Bus::open("a", &ns).unwrap();
        let mut publisher = bus.publisher::<JointCommand>("hw/joint_command", "panda_link0").unwrap();
        let subscriber = bus.subscriber::<JointCommand>("hw/joint_command").unwrap();
        publisher.send_with(|m| m.q[2] = 0.5).unwrap();
        publisher.send_with(|m| m.q[2] = 0.7).unwrap();
        let first = subscriber.receive().unwrap().unwrap();
        assert_eq!(first.q[2], 0.5);
        assert_eq!(first.header.seq, 1);
        assert_eq!(first.header.frame_id.as_str(), "panda_link0");
        drop(first);
        assert_eq!(subscriber.latest().unwrap().unwrap().q[2], 0.7);
        assert!(subscriber.receive().unwrap().is_none());
    }

    #[test]
    fn invalid_samples_are_counted_and_dropped() {
        let ns = namespace("invalid");
        let bus = Bus::open("a", &ns).unwrap();
        let mut publisher = bus.publisher::<ArmState>("arm/state", "panda_link0").unwrap();
        let subscriber = bus.subscriber::<ArmState>("arm/state").unwrap();
        publisher
            .send_with(|m| {
                m.tcp_in_base = Pose::IDENTITY;
                m.q[0] = f64::NAN;
            })
            .unwrap();
        publisher
            .send_with(|m| {
                m.tcp_in_base = Pose::IDENTITY;
                m.q[0] = 0.1;
            })
            .unwrap();
        let s = subscriber.receive().unwrap().unwrap();
        assert_eq!(s.q[0], 0.1);
        assert_eq!(subscriber.counts(), (2, 1));
    }

    #[test]
    fn a_waitset_wakes_on_a_send() {
        let ns = namespace("wake");
        let bus = Bus::open("a", &ns).unwrap();
        let subscriber = bus.subscriber::<JointCommand>("x").unwrap();
        let ws = bus.waitset().unwrap();
        let guard = ws.attach_notification(subscriber.listener()).unwrap();
        let sender = std::thread::spawn({
            let ns = ns.clone();
            move || {
                let bus = Bus::open("b", &ns).unwrap();
                let mut p = bus.publisher::<JointCommand>("x", "f").unwrap();
                std::thread::sleep(Duration::from_millis(50));
                p.send_with(|m| m.dq[1] = 3.0).unwrap();
                std::thread::sleep(Duration::from_millis(200));
            }
        });
        let mut woke = false;
        ws.wait_and_process_once_with_timeout(
            |id| {
                woke |= id.has_event_from(&guard);
                CallbackProgression::Stop
            },
            Duration::from_secs(5),
        )
        .unwrap();
        assert!(woke);
        subscriber.clear_events();
        assert_eq!(subscriber.receive().unwrap().unwrap().dq[1], 3.0);
        sender.join().unwrap();
    }
}
