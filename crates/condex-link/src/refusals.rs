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
//! matched for that zenoh id: the first five refusals of a peer, kind and key, then the 8th,
//! 16th, 32nd... with the count, so a flood cannot fill the log. Authorized puts are not
//! logged. zenoh judges a peer against each access control subject it matches and lets a
//! message in at the first that allows it, so a refusal judged outside the cache counts only
//! once its thread has judged the peer's other subjects (or after 50 ms): an allow for the
//! same message cancels it; on that path a message refused by two subjects counts twice. The
//! judgements zenoh makes to build its cache for a key are no message and are not counted.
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

/// The refusals logged in full per peer, kind and key before only powers of two are.
const LOGGED_IN_FULL: u64 = 5;
/// The most peers (zenoh ids) whose identity and counts are kept: beyond, they are forgotten
/// and learnt again.
const MAX_PEERS: usize = 1024;
/// A refusal judged outside the cache waits this long at most for the judgement of the
/// peer's next subject before it counts (its thread's next event settles it sooner).
const SETTLE: std::time::Duration = std::time::Duration::from_millis(50);
/// The kinds zenoh judges, in order, when it builds its cache for a key.
const CACHE_ORDER: [&str; 9] = [
    "Query",
    "Reply",
    "Put",
    "Delete",
    "Declare/Undeclare Subscriber",
    "Declare/Undeclare Queryable",
    "Declare/Undeclare Liveliness Token",
    "Liveliness Query",
    "Declare Liveliness Subscriber",
];

/// One judgement as zenoh said it.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Judgement {
    /// The peer's zenoh id.
    pub zid: String,
    /// What zenoh matched the peer as (`interface+common name+user+protocol+zid`); `None` for
    /// a judgement taken from the cache.
    pub subject: Option<String>,
    /// `Put (ingress)`, `Delete (egress)`, `Declare/Undeclare Subscriber (ingress)`...
    pub action: String,
    pub key: String,
    pub allowed: bool,
}

impl Judgement {
    /// Parses one of zenoh's access control messages; `None` for anything but a judgement.
    pub fn parse(message: &str) -> Option<Self> {
        let (who, rest, allowed) = match message.split_once(" is unauthorized to ") {
            Some((who, rest)) => (who, rest, false),
            None => {
                let (who, rest) = message.split_once(" is authorized to ")?;
                (who, rest, true)
            }
        };
        let (action, key) = rest.rsplit_once(" on ")?;
        let (zid, subject) = match who.strip_prefix("Using cached result: ") {
            Some(zid) => (zid, None),
            None => {
                let (zid, subject) = who.split_once(" on ")?;
                (zid, Some(subject.to_owned()))
            }
        };
        if zid.is_empty() || zid.contains(' ') || key.is_empty() {
            return None;
        }
        Some(Self { zid: zid.to_owned(), subject, action: action.to_owned(), key: key.to_owned(), allowed })
    }

    fn same_message(&self, other: &Self) -> bool {
        (&self.zid, &self.action, &self.key) == (&other.zid, &other.action, &other.key)
    }

    /// The kind's place in the cache's order.
    fn cache_place(&self) -> Option<usize> {
        let kind = self.action.strip_suffix(" (ingress)").or_else(|| self.action.strip_suffix(" (egress)"))?;
        CACHE_ORDER.iter().position(|k| *k == kind)
    }
}

/// What one thread of zenoh's is in the middle of.
#[derive(Default)]
struct ThreadState {
    /// The key zenoh builds its cache for, and the last kind judged for it.
    caching: Option<(String, usize)>,
    /// A refusal judged outside the cache, waiting for the peer's other subjects: zenoh judges
    /// a peer against each subject it matches (the bridge's `everyone`, then the peer's own,
    /// in any order) and lets the message in at the first that allows it.
    pending: Option<(Judgement, std::time::Instant)>,
}

#[derive(Default)]
struct Seen {
    /// Each peer's identity, from its judgements outside the cache.
    subjects: HashMap<String, String>,
    /// Refusals per (zid, kind, key).
    counts: HashMap<(String, String, String), u64>,
    threads: HashMap<std::thread::ThreadId, ThreadState>,
}

/// A [`Layer`] that logs zenoh's access control refusals (see the module's doc).
#[derive(Default)]
pub struct AccessRefusals {
    seen: Mutex<Seen>,
    /// Whether any thread holds a refusal waiting or a cache build: until then a judgement the
    /// cache allowed (every message a peer may send, a flood's included) changes nothing and
    /// takes no lock.
    any_state: std::sync::atomic::AtomicBool,
}

impl AccessRefusals {
    pub fn new() -> Self {
        Self::default()
    }

    /// The filter to install this layer with: zenoh's access control events at every level.
    pub fn filter() -> Targets {
        Targets::new().with_target(ACCESS_CONTROL_TARGET, tracing::Level::TRACE)
    }

    /// Takes one of zenoh's access control messages, said on `thread` at `now`; the lines to
    /// log.
    fn observe(&self, message: &str, thread: std::thread::ThreadId, now: std::time::Instant) -> Vec<String> {
        let mut seen = self.seen.lock().unwrap_or_else(std::sync::PoisonError::into_inner);
        let mut lines = Vec::new();
        // Refusals another thread left waiting past SETTLE count now.
        let overdue: Vec<Judgement> = seen
            .threads
            .iter_mut()
            .filter(|(t, s)| **t != thread && s.pending.as_ref().is_some_and(|(_, at)| now.duration_since(*at) > SETTLE))
            .filter_map(|(_, s)| s.pending.take().map(|(j, _)| j))
            .collect();
        for j in overdue {
            lines.extend(seen.count(j));
        }
        let mut state = seen.threads.remove(&thread).unwrap_or_default();
        let settled = Self::step(&mut seen, &mut state, message, now);
        if state.caching.is_some() || state.pending.is_some() {
            seen.threads.insert(thread, state);
        }
        self.any_state.store(!seen.threads.is_empty(), std::sync::atomic::Ordering::Relaxed);
        for j in settled {
            lines.extend(seen.count(j));
        }
        lines
    }

    /// One event of a thread: the refusals it settles.
    fn step(seen: &mut Seen, state: &mut ThreadState, message: &str, now: std::time::Instant) -> Vec<Judgement> {
        let mut settled = Vec::new();
        if let Some(rest) = message
            .strip_prefix("ACL (ingress): caching permissions for `")
            .or_else(|| message.strip_prefix("ACL (egress): caching permissions for `"))
        {
            settled.extend(state.pending.take().map(|(j, _)| j));
            let key = rest.split_once('`').map_or(rest, |(k, _)| k);
            state.caching = Some((key.to_owned(), 0));
            return settled;
        }
        let Some(j) = Judgement::parse(message) else {
            settled.extend(state.pending.take().map(|(j, _)| j));
            state.caching = None;
            return settled;
        };
        if let Some(subject) = &j.subject {
            seen.learn(&j.zid, subject);
        }
        // The cache's judgements come in CACHE_ORDER (a kind again for the peer's next
        // subject); anything else ends the build.
        if let Some((key, last)) = &mut state.caching {
            match j.cache_place() {
                Some(place) if j.subject.is_some() && *key == j.key && place >= *last => {
                    *last = place;
                    return settled;
                }
                _ => state.caching = None,
            }
        }
        if j.subject.is_none() {
            // From the cache: the final judgement of one message.
            settled.extend(state.pending.take().map(|(j, _)| j));
            if !j.allowed {
                settled.push(j);
            }
            return settled;
        }
        match state.pending.take() {
            // The same message, judged against the peer's next subject: allowed after all.
            // (Refused again, it may be the same message refused by a second subject, or the
            // next message: it counts, so a flood is never under-counted.)
            Some((p, _)) if p.same_message(&j) && j.allowed => {}
            other => {
                settled.extend(other.map(|(p, _)| p));
                if !j.allowed {
                    state.pending = Some((j, now));
                }
            }
        }
        settled
    }
}

impl Seen {
    fn learn(&mut self, zid: &str, subject: &str) {
        if self.subjects.get(zid).is_some_and(|s| s == subject) {
            return;
        }
        if self.subjects.len() >= MAX_PEERS {
            self.subjects.clear();
        }
        self.subjects.insert(zid.to_owned(), subject.to_owned());
    }

    /// Counts a refusal; the line to log, if this one is logged.
    fn count(&mut self, r: Judgement) -> Option<String> {
        let subject = r.subject.clone().or_else(|| self.subjects.get(&r.zid).cloned());
        let key = (r.zid.clone(), r.action.clone(), r.key.clone());
        if !self.counts.contains_key(&key) && self.counts.len() >= MAX_PEERS * 8 {
            self.counts.clear();
        }
        let n = self.counts.entry(key).or_insert(0);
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

struct Message<'a>(&'a mut String);

impl Visit for Message<'_> {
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

thread_local! {
    /// The message buffer of this thread's events (no allocation per event).
    static BUFFER: std::cell::RefCell<String> = const { std::cell::RefCell::new(String::new()) };
}

impl<S: tracing::Subscriber> Layer<S> for AccessRefusals {
    fn on_event(&self, event: &tracing::Event<'_>, _ctx: Context<'_, S>) {
        if !event.metadata().target().starts_with(ACCESS_CONTROL_TARGET) {
            return;
        }
        let lines = BUFFER.with(|b| {
            let Ok(mut buffer) = b.try_borrow_mut() else { return Vec::new() };
            buffer.clear();
            event.record(&mut Message(&mut buffer));
            let allowed_by_the_cache = buffer.starts_with("Using cached result: ") && buffer.contains(" is authorized to ");
            if allowed_by_the_cache && !self.any_state.load(std::sync::atomic::Ordering::Relaxed) {
                return Vec::new();
            }
            self.observe(&buffer, std::thread::current().id(), std::time::Instant::now())
        });
        for line in lines {
            tracing::warn!(target: "condex_link::refusals", "{line}");
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::time::{Duration, Instant};

    #[test]
    fn parses_zenohs_judgements_and_nothing_else() {
        let r = Judgement::parse("a1b2 on lo+planner+tcp+a1b2 is unauthorized to Put (ingress) on condex/cell0/grasp/command").unwrap();
        assert_eq!((r.zid.as_str(), r.subject.as_deref(), r.allowed), ("a1b2", Some("lo+planner+tcp+a1b2"), false));
        assert_eq!((r.action.as_str(), r.key.as_str(), r.cache_place()), ("Put (ingress)", "condex/cell0/grasp/command", Some(2)));
        let c = Judgement::parse("Using cached result: a1b2 is authorized to Put (egress) on condex/cell0/estop").unwrap();
        assert_eq!((c.zid.as_str(), c.subject, c.allowed, c.key.as_str()), ("a1b2", None, true, "condex/cell0/estop"));
        assert!(Judgement::parse("ACL (ingress): caching permissions for `x` ...").is_none());
        assert!(Judgement::parse(" is unauthorized to put on x").is_none());
        assert!(Judgement::parse("a1b2 is unauthorized to put on x").is_none(), "a direct judgement names its subject");
    }

    /// Feeds `events` (thread, message) and gathers the lines.
    fn run(layer: &AccessRefusals, t0: Instant, events: &[(std::thread::ThreadId, &str)]) -> Vec<String> {
        events.iter().flat_map(|(t, m)| layer.observe(m, *t, t0)).collect()
    }

    fn other_thread() -> std::thread::ThreadId {
        std::thread::spawn(|| std::thread::current().id()).join().unwrap()
    }

    #[test]
    fn a_flood_is_logged_five_times_then_at_powers_of_two_and_the_cache_build_is_no_message() {
        let (layer, t, t0) = (AccessRefusals::new(), std::thread::current().id(), Instant::now());
        // The cache's judgements on declaring the key (each kind, two subjects for some): the
        // identity, nothing logged.
        let mut build = vec![(t, "ACL (ingress): caching permissions for `k` ...".to_string())];
        for kind in CACHE_ORDER {
            build.push((t, format!("z1 on lo+viewer+tcp+z1 is unauthorized to {kind} (ingress) on k")));
            build.push((t, format!("z1 on lo+viewer+tcp+z1 is authorized to {kind} (ingress) on k")));
        }
        for (t, m) in &build {
            assert!(layer.observe(m, *t, t0).is_empty(), "{m}");
        }
        let cached = "Using cached result: z1 is unauthorized to Put (ingress) on k";
        assert_eq!(run(&layer, t0, &[(t, cached)]), vec!["access control refused an incoming put on `k` from peer z1 (lo+viewer+tcp+z1)"]);
        let logged: Vec<u64> = (2..=100u64).filter(|_| !run(&layer, t0, &[(t, cached)]).is_empty()).collect::<Vec<_>>();
        assert_eq!(logged.len(), 8, "2, 3, 4, 5, 8, 16, 32, 64");
        // After the build, a direct judgement on the same key is a message.
        let direct = "z1 on lo+viewer+tcp+z1 is unauthorized to Put (ingress) on k";
        assert!(run(&layer, t0, &[(t, direct)]).is_empty(), "waits for the peer's other subjects");
        let next = run(&layer, t0, &[(t, "Using cached result: z1 is authorized to Put (egress) on telemetry")]);
        assert_eq!(next, Vec::<String>::new(), "the 101st refusal is counted, not logged");
        let l = AccessRefusals::new();
        let line = run(&l, t0, &[(t, "Using cached result: z9 is unauthorized to Put (ingress) on k")]);
        assert!(line[0].ends_with("(identity not seen)"), "{line:?}");
    }

    #[test]
    fn a_peer_one_of_whose_subjects_allows_the_message_is_not_refused_and_each_refusal_counts() {
        let (t, t0) = (std::thread::current().id(), Instant::now());
        let deny = "z2 on lo+planner+tcp+z2 is unauthorized to Put (ingress) on condex/c/**";
        let allow = "z2 on lo+planner+tcp+z2 is authorized to Put (ingress) on condex/c/**";
        let later = "Using cached result: z2 is authorized to Put (egress) on condex/c/arm/state";
        // `everyone` refuses, then the peer's own subject allows: no refusal.
        let layer = AccessRefusals::new();
        assert!(run(&layer, t0, &[(t, deny), (t, allow), (t, later)]).is_empty());
        // Refused again: counted again (a second subject, or the next message of a flood).
        let layer = AccessRefusals::new();
        let lines = run(&layer, t0, &[(t, deny), (t, deny), (t, deny), (t, later)]);
        assert_eq!(lines.len(), 3, "{lines:?}");
        assert_eq!(lines[0], "access control refused an incoming put on `condex/c/**` from peer z2 (lo+planner+tcp+z2)");
        // A refusal its thread leaves waiting is said by the next event of any thread after
        // 50 ms, not before.
        let layer = AccessRefusals::new();
        assert!(run(&layer, t0, &[(t, deny)]).is_empty());
        let other = other_thread();
        assert!(layer.observe(later, other, t0 + Duration::from_millis(10)).is_empty());
        assert_eq!(layer.observe(later, other, t0 + Duration::from_millis(60)).len(), 1);
    }
}
