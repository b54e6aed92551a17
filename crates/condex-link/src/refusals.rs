//! [`AccessRefusals`]: the puts zenoh's access control refuses, said as warnings with the
//! peer's identity.
//!
//! zenoh 1.10 drops a put its access control denies inside the transport, before any
//! subscriber sees it, and says so only in a trace-level event of
//! [`ACCESS_CONTROL_TARGET`]: `"{zid} on {subject} is unauthorized to put on {key}"` the first
//! when a key is first judged for a link (the subject names the peer: its interface, certificate
//! common name, user name, link protocol and zenoh id, as zenoh matched them), then
//! `"Using cached result: {zid} is unauthorized to put on {key}"` for every put on a key it
//! has judged. This layer takes those events (and nothing else of zenoh's trace output) and
//! logs each refusal as a `warn` of target `condex_link::refusals`, with the identity zenoh
//! matched for that zenoh id: the first five refusals of a peer on a key, then the 8th, 16th,
//! 32nd... with the count, so a flood cannot fill the log. Authorized puts are not logged.
//!
//! Install it beside the log's own layer, with [`AccessRefusals::filter`] as its filter (a
//! global filter that hides zenoh's trace level from the process would hide these events
//! too).

use std::collections::HashMap;
use std::fmt::Write as _;
use std::sync::Mutex;
use tracing::field::{Field, Visit};
use tracing_subscriber::filter::Targets;
use tracing_subscriber::layer::{Context, Layer};

/// The module of zenoh that judges each message against the access control.
pub const ACCESS_CONTROL_TARGET: &str = "zenoh::net::routing::interceptor::access_control";

/// The refusals logged in full per peer and key before only powers of two are.
const LOGGED_IN_FULL: u64 = 5;
/// The most peers remembered (their zenoh id and identity): beyond, identities are not kept.
const MAX_PEERS: usize = 1024;

/// One refusal as zenoh said it.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Refusal {
    /// The peer's zenoh id.
    pub zid: String,
    /// What zenoh matched the peer as (`interface+common name+user+protocol+zid`), if it said.
    pub subject: Option<String>,
    /// `put`, `delete`, `declare subscriber`...
    pub action: String,
    pub key: String,
}

impl Refusal {
    /// Parses one of zenoh's access control messages; `None` for anything but a refusal.
    pub fn parse(message: &str) -> Option<Self> {
        let (who, rest) = message.split_once(" is unauthorized to ")?;
        let (action, key) = rest.rsplit_once(" on ")?;
        let (zid, subject) = match who.strip_prefix("Using cached result: ") {
            Some(zid) => (zid, None),
            None => match who.split_once(" on ") {
                Some((zid, subject)) => (zid, Some(subject.to_owned())),
                None => (who, None),
            },
        };
        if zid.is_empty() || zid.contains(' ') || key.is_empty() {
            return None;
        }
        Some(Self { zid: zid.to_owned(), subject, action: action.to_owned(), key: key.to_owned() })
    }
}

#[derive(Default)]
struct Seen {
    /// Each peer's identity, from its first uncached refusal.
    subjects: HashMap<String, String>,
    /// Refusals per (zid, action, key).
    counts: HashMap<(String, String, String), u64>,
}

/// A [`Layer`] that logs zenoh's access control refusals (see the module's doc).
#[derive(Default)]
pub struct AccessRefusals {
    seen: Mutex<Seen>,
}

impl AccessRefusals {
    pub fn new() -> Self {
        Self::default()
    }

    /// The filter to install this layer with: zenoh's access control events at every level.
    pub fn filter() -> Targets {
        Targets::new().with_target(ACCESS_CONTROL_TARGET, tracing::Level::TRACE)
    }

    /// Takes one of zenoh's access control messages; the line to log, if one is due.
    ///
    /// When zenoh first meets a key on a link it judges every kind of message on it at once,
    /// for its cache (`ACL (ingress): caching permissions for `key` ...`, then one judgement
    /// per kind, on the same thread): those judgements teach the peer's identity but are no
    /// message, so they are not counted. Every message after that is judged from the cache.
    fn observe(&self, message: &str) -> Option<String> {
        if let Some(rest) = message
            .strip_prefix("ACL (ingress): caching permissions for `")
            .or_else(|| message.strip_prefix("ACL (egress): caching permissions for `"))
        {
            let key = rest.split_once('`').map_or(rest, |(k, _)| k);
            CACHING.with(|c| *c.borrow_mut() = Some(key.to_owned()));
            return None;
        }
        if message.starts_with("Using cached result: ") {
            CACHING.with(|c| *c.borrow_mut() = None);
        }
        let r = Refusal::parse(message).or_else(|| {
            // An authorized judgement teaches the identity too.
            let (who, _) = message.split_once(" is authorized to ")?;
            let (zid, subject) = who.split_once(" on ")?;
            self.learn(zid, subject);
            None
        })?;
        if let Some(s) = &r.subject {
            self.learn(&r.zid, s);
        }
        let for_the_cache = r.subject.is_some() && CACHING.with(|c| c.borrow().as_deref() == Some(r.key.as_str()));
        if for_the_cache { None } else { self.note(r) }
    }

    fn learn(&self, zid: &str, subject: &str) {
        let mut seen = self.seen.lock().unwrap_or_else(std::sync::PoisonError::into_inner);
        if seen.subjects.len() < MAX_PEERS || seen.subjects.contains_key(zid) {
            seen.subjects.insert(zid.to_owned(), subject.to_owned());
        }
    }

    /// Counts `r`; the line to log, if this one is logged.
    fn note(&self, r: Refusal) -> Option<String> {
        let mut seen = self.seen.lock().unwrap_or_else(std::sync::PoisonError::into_inner);
        let subject = seen.subjects.get(&r.zid).cloned();
        let key = (r.zid.clone(), r.action.clone(), r.key.clone());
        if !seen.counts.contains_key(&key) && seen.counts.len() >= MAX_PEERS * 8 {
            seen.counts.clear();
        }
        let n = seen.counts.entry(key).or_insert(0);
        *n += 1;
        let n = *n;
        if n > LOGGED_IN_FULL && !n.is_power_of_two() {
            return None;
        }
        let action = r.action.to_lowercase();
        let what = match (action.strip_suffix(" (ingress)"), action.strip_suffix(" (egress)")) {
            (Some(a), _) => format!("an incoming {a}"),
            (_, Some(a)) => format!("an outgoing {a}"),
            _ => format!("a {action}"),
        };
        let mut line = format!("access control refused {what} on `{}` from peer {}", r.key, r.zid);
        match subject {
            Some(s) => {
                let _ = write!(line, " ({s})");
            }
            None => line.push_str(" (identity not seen)"),
        }
        if n > 1 {
            let _ = write!(line, ": {n} refused so far");
        }
        Some(line)
    }
}

thread_local! {
    /// The key zenoh is computing its cached judgements of on this thread, if it is.
    static CACHING: std::cell::RefCell<Option<String>> = const { std::cell::RefCell::new(None) };
}

struct Message(String);

impl Visit for Message {
    fn record_str(&mut self, field: &Field, value: &str) {
        if field.name() == "message" {
            self.0.push_str(value);
        }
    }
    fn record_debug(&mut self, field: &Field, value: &dyn std::fmt::Debug) {
        if field.name() == "message" {
            let _ = write!(self.0, "{value:?}");
        }
    }
}

impl<S: tracing::Subscriber> Layer<S> for AccessRefusals {
    fn on_event(&self, event: &tracing::Event<'_>, _ctx: Context<'_, S>) {
        if !event.metadata().target().starts_with(ACCESS_CONTROL_TARGET) {
            return;
        }
        let mut m = Message(String::new());
        event.record(&mut m);
        if let Some(line) = self.observe(&m.0) {
            tracing::warn!(target: "condex_link::refusals", "{line}");
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parses_zenohs_refusals_and_nothing_else() {
        let r = Refusal::parse("a1b2 on lo+planner+tcp+a1b2 is unauthorized to put on condex/cell0/grasp/command").unwrap();
        assert_eq!(r.zid, "a1b2");
        assert_eq!(r.subject.as_deref(), Some("lo+planner+tcp+a1b2"));
        assert_eq!(r.action, "put");
        assert_eq!(r.key, "condex/cell0/grasp/command");
        let c = Refusal::parse("Using cached result: a1b2 is unauthorized to put on condex/cell0/estop").unwrap();
        assert_eq!((c.zid.as_str(), c.subject, c.key.as_str()), ("a1b2", None, "condex/cell0/estop"));
        assert!(Refusal::parse("a1b2 on lo+planner is authorized to put on condex/cell0/estop").is_none());
        assert!(Refusal::parse("Using cached result: a1b2 is authorized to put on x").is_none());
        assert!(Refusal::parse("ACL (ingress): caching permissions for `x` ...").is_none());
        assert!(Refusal::parse(" is unauthorized to put on x").is_none());
    }

    #[test]
    fn a_flood_is_logged_five_times_then_at_powers_of_two_with_the_identity_seen_first() {
        let layer = AccessRefusals::new();
        // The cache's judgements on declaring the key: the identity, nothing logged.
        assert_eq!(layer.observe("ACL (ingress): caching permissions for `k` ..."), None);
        assert_eq!(layer.observe("z1 on lo+viewer+tcp+z1 is unauthorized to Put (ingress) on k"), None);
        assert_eq!(layer.observe("z1 on lo+viewer+tcp+z1 is unauthorized to Delete (ingress) on k"), None);
        assert_eq!(layer.observe("z1 on lo+viewer+tcp+z1 is authorized to Query (ingress) on k"), None);
        let cached = "Using cached result: z1 is unauthorized to Put (ingress) on k";
        assert_eq!(layer.observe(cached).unwrap(), "access control refused an incoming put on `k` from peer z1 (lo+viewer+tcp+z1)");
        let logged: Vec<u64> = (2..=100u64).filter_map(|n| layer.observe(cached).map(|_| n)).collect();
        assert_eq!(logged, vec![2, 3, 4, 5, 8, 16, 32, 64]);
        // A judgement outside a cache's computation is a message.
        let line = layer.observe("z1 on lo+viewer+tcp+z1 is unauthorized to Put (ingress) on other").unwrap();
        assert_eq!(line, "access control refused an incoming put on `other` from peer z1 (lo+viewer+tcp+z1)");
        let l = AccessRefusals::new();
        let line = l.observe("Using cached result: z9 is unauthorized to Put (ingress) on k").unwrap();
        assert!(line.ends_with("(identity not seen)"), "{line}");
        for _ in 0..6 {
            l.observe("Using cached result: z9 is unauthorized to Put (ingress) on k");
        }
        assert!(l.observe("Using cached result: z9 is unauthorized to Put (ingress) on k").unwrap().ends_with(": 8 refused so far"));
    }
}
