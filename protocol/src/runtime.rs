//! The typed node runtime every node publishes and subscribes through, so
//! that no node builds envelopes, sequence numbers or checks by hand: it
//! signs what the node publishes (one epoch per run, one sequence), runs the
//! [`Guard`] on what it receives, counts drops by reason, and sends the
//! node's heartbeat. Nodes keep only their tick logic.
//!
//! Nothing here returns an error for something the network did: a message
//! that fails a check is dropped and counted, and a message this node fails
//! to encode or send is logged and counted, and the node goes on.

use std::cell::RefCell;
use std::collections::VecDeque;
use std::sync::Arc;
use std::time::{Duration, Instant};

use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};

use tracing::warn;
use zenoh::handlers::{RingChannel, RingChannelHandler};
use zenoh::pubsub::Subscriber;
use zenoh::sample::Sample;
use zenoh::{Session, Wait};

use crate::codec;
use crate::envelope::{now_ns, Envelope, NodeId};
use crate::guard::{Admitted, DropCounts, Guard, GuardConfig, ReceiveFaults};
use crate::identity::{NodeKey, TrustStore};
use crate::keys::{self, Key, Topic};
use crate::messages::{Heartbeat, Payload};
use crate::net::NetError;

/// What a node needs to speak on the mesh: its own key and whom to trust.
#[derive(Debug, Clone)]
pub struct NodeIdentity {
    /// Its private key (and who it is).
    pub key: NodeKey,
    /// The fleet's trust store.
    pub trust: Arc<TrustStore>,
}

/// A subscription whose samples go through the node's guard (and, where a
/// researcher set them, seeded receive faults).
pub struct Inbox {
    sub: Subscriber<RingChannelHandler<Sample>>,
    held: RefCell<VecDeque<(Instant, Sample)>>,
}

/// Room for messages between two drains of a subscription. A ring: when a
/// flood fills it, the oldest are lost rather than Zenoh's receive path
/// blocking, which would stall every other key the node listens on.
const INBOX_CAPACITY: usize = 4096;

/// Samples a node takes off one subscription, passed or dropped, before it
/// turns to its next ([`NodeRuntime::receive_some`]): a flood on one key
/// must not keep a node from the others. Drained to empty, a stolen key's
/// 10,000 messages a second of evidence held consensus on its evidence
/// subscription for the whole second on a loaded machine (it took them in
/// more slowly than they came) while the world's tasks queued; it then took
/// ten ticks' tasks at once and closed the ticks their intents were for,
/// unjudged (docs/notebook/tests.md, "The network attack test's unjudged ticks").
pub const RECEIVE_BATCH: usize = 64;
/// How often a node says it is alive.
const HEARTBEAT_EVERY: Duration = Duration::from_secs(1);

/// One node's connection to the mesh.
pub struct NodeRuntime<'s> {
    session: &'s Session,
    key: NodeKey,
    fleet: String,
    epoch: u64,
    seq: u64,
    guard: Guard,
    started: Instant,
    last_beat: Option<Instant>,
    health_key: Key,
    send_failures: u64,
    faults: Option<(ReceiveFaults, StdRng)>,
    faulted: u64,
    last_tick: u64,
    /// Publishers declared to ask whether anyone reads a key ([`Self::consumed`]).
    watched: std::collections::HashMap<String, zenoh::pubsub::Publisher<'static>>,
}

fn op(what: &'static str) -> impl Fn(zenoh::Error) -> NetError {
    move |e| NetError::Operation { what, message: e.to_string() }
}

impl<'s> NodeRuntime<'s> {
    /// A runtime for `identity` in `fleet` on `session`, with a fresh random epoch.
    pub fn new(
        session: &'s Session,
        identity: &NodeIdentity,
        fleet: &str,
        guard: GuardConfig,
    ) -> Result<Self, NetError> {
        let mut nonce = [0u8; 8];
        getrandom::getrandom(&mut nonce)
            .map_err(|e| NetError::Open(format!("no randomness for the session epoch: {e}")))?;
        let node = &identity.key.node;
        let faults = guard.receive_faults.clone().filter(ReceiveFaults::any).map(|f| {
            // Each node its own stream, every run the same.
            let salt = node.to_string().bytes().fold(0u64, |h, b| h.wrapping_mul(31).wrapping_add(u64::from(b)));
            let rng = StdRng::seed_from_u64(f.seed ^ salt);
            (f, rng)
        });
        let health_key = keys::key(fleet, Topic::Health(node.role), &node.id)
            .map_err(|e| NetError::Config { key: "node id".into(), message: e.to_string() })?;
        Ok(Self {
            session,
            key: identity.key.clone(),
            fleet: fleet.to_owned(),
            epoch: u64::from_le_bytes(nonce),
            seq: 0,
            guard: Guard::new(fleet, identity.trust.clone(), guard),
            started: Instant::now(),
            last_beat: None,
            health_key,
            send_failures: 0,
            faults,
            faulted: 0,
            watched: std::collections::HashMap::new(),
            last_tick: 0,
        })
    }

    /// This node.
    pub fn node(&self) -> &NodeId {
        &self.key.node
    }

    /// The Zenoh session.
    pub fn session(&self) -> &'s Session {
        self.session
    }

    /// Subscribes to `key` (a concrete key or a pattern).
    pub fn subscribe(&self, key: &Key) -> Result<Inbox, NetError> {
        let sub = self
            .session
            .declare_subscriber(key.as_str())
            .with(RingChannel::new(INBOX_CAPACITY))
            .wait()
            .map_err(op("subscribing"))?;
        Ok(Inbox { sub, held: RefCell::new(VecDeque::new()) })
    }

    /// Declares this node's liveliness token (after its subscriptions).
    pub fn announce(&self) -> Result<zenoh::liveliness::LivelinessToken, NetError> {
        let key = keys::alive(&self.fleet, self.key.node.role, &self.key.node.id)
            .map_err(|e| NetError::Config { key: "node id".into(), message: e.to_string() })?;
        self.session.liveliness().declare_token(key.as_str()).wait().map_err(op("liveliness token"))
    }

    /// The next message on `inbox` that passes every check, if one is
    /// waiting, however many are dropped before it (a flood on the key holds
    /// the caller until it stops: nodes take [`Self::receive_some`]).
    pub fn receive(&mut self, inbox: &Inbox) -> Option<Admitted> {
        loop {
            match self.take(inbox) {
                Some(Some(a)) => return Some(a),
                Some(None) => continue,
                None => return None,
            }
        }
    }

    /// The messages that pass every check among the next [`RECEIVE_BATCH`]
    /// samples waiting on `inbox`, in arrival order: what a node with
    /// several subscriptions takes from each in turn.
    pub fn receive_some(&mut self, inbox: &Inbox) -> Vec<Admitted> {
        let mut admitted = Vec::new();
        for _ in 0..RECEIVE_BATCH {
            match self.take(inbox) {
                Some(Some(a)) => admitted.push(a),
                Some(None) => {}
                None => break,
            }
        }
        admitted
    }

    /// One sample off `inbox` (one held back whose delay is over first):
    /// `None` when nothing waits, `Some(None)` when it was dropped (counted)
    /// or held back by the receive faults.
    fn take(&mut self, inbox: &Inbox) -> Option<Option<Admitted>> {
        let sample = match Self::due(inbox) {
            Some(sample) => sample,
            None => match inbox.sub.try_recv() {
                Ok(Some(sample)) => match self.arrive(inbox, sample) {
                    Some(sample) => sample,
                    None => return Some(None),
                },
                Ok(None) | Err(_) => return None,
            },
        };
        Some(self.take_in(&sample))
    }

    /// Like [`Self::receive`], waiting until `deadline` for one.
    pub fn receive_until(&mut self, inbox: &Inbox, deadline: Instant) -> Option<Admitted> {
        loop {
            if let Some(sample) = Self::due(inbox) {
                if let Some(a) = self.take_in(&sample) {
                    return Some(a);
                }
                continue;
            }
            let next_due = inbox.held.borrow().front().map(|(t, _)| *t);
            let until = next_due.map_or(deadline, |t| t.min(deadline));
            match inbox.sub.recv_deadline(until) {
                Ok(Some(sample)) => {
                    if let Some(a) = self.arrive(inbox, sample).and_then(|s| self.take_in(&s)) {
                        return Some(a);
                    }
                }
                Ok(None) if Instant::now() < deadline => continue,
                Ok(None) | Err(_) => return None,
            }
        }
    }

    /// A held-back sample whose delay is over.
    fn due(inbox: &Inbox) -> Option<Sample> {
        let mut held = inbox.held.borrow_mut();
        match held.front() {
            Some((t, _)) if *t <= Instant::now() => held.pop_front().map(|(_, s)| s),
            _ => None,
        }
    }

    /// Applies the receive faults to a sample just in: lost, held back, or passed on.
    fn arrive(&mut self, inbox: &Inbox, sample: Sample) -> Option<Sample> {
        let Some((f, rng)) = self.faults.as_mut() else { return Some(sample) };
        if rng.gen::<f64>() < f.drop {
            self.faulted += 1;
            return None;
        }
        if f.delay_ms > 0 || f.jitter_ms > 0 {
            let jitter = if f.jitter_ms > 0 { rng.gen_range(0..=f.jitter_ms) } else { 0 };
            let due = Instant::now() + Duration::from_millis(f.delay_ms + jitter);
            // Held in order of when each is due (jitter lets a later one overtake).
            let mut held = inbox.held.borrow_mut();
            let at = held.partition_point(|(t, _)| *t <= due);
            held.insert(at, (due, sample));
            return None;
        }
        Some(sample)
    }

    /// The guard's checks, then the partitions: a message between a node cut
    /// off and the rest is lost (counted as a fault) once its sender is known.
    fn take_in(&mut self, sample: &Sample) -> Option<Admitted> {
        let admitted = self.guard.admit(sample.key_expr().as_str(), &sample.payload().to_bytes(), now_ns())?;
        if let Some((f, _)) = &self.faults {
            let tick = admitted.envelope.payload.tick().unwrap_or(self.last_tick);
            let (sender, me) = (admitted.envelope.sender.id.as_str(), self.key.node.id.as_str());
            if f.partitions.iter().any(|p| p.cuts(sender, me, tick)) {
                self.faulted += 1;
                return None;
            }
        }
        Some(admitted)
    }

    /// Runs the checks on bytes that came another way (a query's payload) on `key`.
    pub fn admit_bytes(&mut self, key: &str, bytes: &[u8]) -> Option<Admitted> {
        self.guard.admit(key, bytes, now_ns())
    }

    /// Signs `payload` and publishes it on `key`; false (logged, counted) when it could not.
    pub fn publish(&mut self, key: &Key, payload: Payload) -> bool {
        self.seq += 1;
        let env = Envelope {
            epoch: self.epoch,
            ..Envelope::new(&self.fleet, self.key.node.clone(), self.seq, now_ns(), payload)
        };
        let qos = key.qos();
        let sent = codec::seal(&env, key.as_str(), &self.key.signing).map_err(|e| e.to_string()).and_then(|bytes| {
            self.session
                .put(key.as_str(), bytes)
                .priority(qos.priority)
                .congestion_control(qos.congestion)
                .express(qos.express)
                .wait()
                .map_err(|e| e.to_string())
        });
        match sent {
            Ok(()) => true,
            Err(e) => {
                self.send_failures += 1;
                warn!(node = %self.key.node, "could not publish on {key}: {e}");
                false
            }
        }
    }

    /// Whether some subscriber on the mesh takes what is published on `key`,
    /// so a producer can skip making what nobody reads (a camera no node
    /// consumes is not rendered). When the mesh cannot say, it counts as read.
    pub fn consumed(&mut self, key: &Key) -> bool {
        if !self.watched.contains_key(key.as_str()) {
            match self.session.declare_publisher(key.as_str().to_owned()).wait() {
                Ok(p) => {
                    self.watched.insert(key.as_str().to_owned(), p);
                }
                Err(e) => {
                    warn!(node = %self.key.node, "cannot watch {key} for readers: {e}");
                    return true;
                }
            }
        }
        self.watched.get(key.as_str()).and_then(|p| p.matching_status().wait().ok()).is_none_or(|m| m.matching())
    }

    /// Publishes the node's heartbeat if the last one is a second old, and
    /// notes `last_tick` (the tick a partition counts a message without one by).
    pub fn heartbeat(&mut self, last_tick: u64) {
        self.last_tick = last_tick;
        if self.last_beat.is_some_and(|t| t.elapsed() < HEARTBEAT_EVERY) {
            return;
        }
        self.last_beat = Some(Instant::now());
        let beat = Heartbeat {
            uptime_ns: self.started.elapsed().as_nanos() as u64,
            last_tick,
            dropped_messages: self.guard.drops().total(),
        };
        let key = self.health_key.clone();
        self.publish(&key, Payload::Heartbeat(beat));
    }

    /// The signature checks this node's guard ran, and their CPU time.
    pub fn signature_checks(&self) -> crate::SignatureChecks {
        self.guard.signature_checks()
    }

    /// Counts a valid message the node cannot use.
    pub fn reject(&mut self, why: impl Into<String>) {
        self.guard.reject(crate::guard::DropReason::Unexpected(why.into()));
    }

    /// Messages dropped so far, by reason (own send failures under "send failed").
    pub fn drops(&self) -> DropCounts {
        let mut d = self.guard.drops().clone();
        if self.send_failures > 0 {
            d.0.insert("send failed".into(), self.send_failures);
        }
        if self.faulted > 0 {
            d.0.insert("lost by fault injection".into(), self.faulted);
        }
        d
    }

    /// The fleet's trust store.
    pub fn trust(&self) -> &TrustStore {
        self.guard.trust()
    }
}
