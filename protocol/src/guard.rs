//! The receive side of every node: what a message from the network must pass
//! before a node acts on it. Checks run cheapest first, and each failure is
//! dropped and counted under its reason, never raised:
//!
//! 1. it is no larger than its key allows (`max_frame_bytes` for camera
//!    frames, `max_message_bytes` for the rest), then decodes on its key,
//!    for this fleet, from a role allowed on the key;
//! 2. its sender is in the trust file and may publish on that key;
//! 3. it could be the claimed sender's next message (below): what cannot
//!    is refused before the signature is checked;
//! 4. the claimed sender's signature budget is not spent (below);
//! 5. its signature verifies under the sender's public key;
//! 6. it is not a replay: the sender's epoch is current, or a newer one
//!    (a restarted node), and its sequence number is new within the window;
//! 7. the sender is within its rate (a flood from one sender cannot starve
//!    the others);
//! 8. every number in it is within bounds ([`Bounds`]).
//!
//! A signature check is the one expensive step (tens of microseconds, where
//! decoding a small message and the cheap checks cost a few), so a flood
//! must not buy one per message. Before verifying, what cannot be the
//! claimed sender's next message is dropped on the claims alone: a stamp
//! outside the freshness window, a sequence number already admitted in the
//! sender's current epoch or further ahead of its newest than the sender
//! could have sent since, a new epoch stamped before the newest message
//! accepted. A real message refused there would have been refused after the
//! signature too, so nothing a node would have accepted is lost; and
//! nothing is remembered from a claim until its signature verifies. What
//! passes is charged to the claimed sender's signature budget, measured in
//! this thread's CPU time (not a count: a check's cost differs between
//! machines and builds): `signature_cpu_share` of a core per claimed sender,
//! so a keyless flood costs each node at most that share per name it
//! forges. Copies of what an eavesdropper saw (the cheap flood) never
//! reach a signature check; a forger who guesses fresh sequence numbers
//! spends its claimed sender's budget, which then drops that sender's
//! messages too, counted, until the flood stops: in a default fleet,
//! mutual TLS and the router's ACL keep such a process off the router.

use std::collections::{BTreeMap, HashMap};
use std::sync::Arc;
use std::time::Instant;

use serde::{Deserialize, Serialize};

use crate::codec::{self, Limits};
use crate::envelope::{Envelope, NodeId};
use crate::identity::TrustStore;
use crate::keys::KeyInfo;
use crate::messages::{EeAction, Payload, PositionEstimate, Vec3};

/// How strict a receiver is.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct GuardConfig {
    /// Oldest stamp accepted (ms before now).
    pub max_age_ms: u64,
    /// Furthest a stamp may lie ahead of this node's clock (ms).
    pub max_future_ms: u64,
    /// Sequence numbers remembered per sender: a message may arrive this far
    /// out of order (one sender publishes on several keys) and still count once.
    pub replay_window: u64,
    /// Messages per second one agent, observer or operator may send on average
    /// (an agent sends ~4 a tick: at 30 ticks/s, 120).
    pub rate_per_sender: f64,
    /// How many it may send at once above that.
    pub burst_per_sender: f64,
    /// The same for the world and consensus, which speak for every robot
    /// (the world of a 16-robot cell sends ~70 messages a tick).
    pub rate_per_fleet_sender: f64,
    /// Their burst.
    pub burst_per_fleet_sender: f64,
    /// CPU time this node may spend on signature checks per claimed sender,
    /// as a share of one core (0.1: 100 ms a second).
    pub signature_cpu_share: f64,
    /// How much of it may be spent at once (ms of CPU).
    pub signature_cpu_burst_ms: f64,
    /// Largest message accepted on a key that carries an image: a camera's
    /// frames, world control placing a patch (bytes).
    pub max_frame_bytes: usize,
    /// Largest accepted on every other key (bytes), checked on the key before
    /// anything is decoded: nothing else carries pixels.
    pub max_message_bytes: usize,
    /// Bounds on the numbers in messages.
    pub bounds: Bounds,
    /// Seeded loss and delay on receive, for researchers' lossy links (none by default).
    pub receive_faults: Option<ReceiveFaults>,
}

impl GuardConfig {
    /// Refuses, naming the `[guard]` field, a rate, budget or window that
    /// would drop every message or none.
    pub fn validate(&self) -> Result<(), String> {
        let positive = [
            ("rate_per_sender", self.rate_per_sender),
            ("burst_per_sender", self.burst_per_sender),
            ("rate_per_fleet_sender", self.rate_per_fleet_sender),
            ("burst_per_fleet_sender", self.burst_per_fleet_sender),
            ("signature_cpu_burst_ms", self.signature_cpu_burst_ms),
        ];
        for (field, v) in positive {
            if !(v.is_finite() && v > 0.0) {
                return Err(format!("guard.{field} = {v}: must be a finite number above 0"));
            }
        }
        if !(self.signature_cpu_share.is_finite() && self.signature_cpu_share > 0.0 && self.signature_cpu_share <= 1.0)
        {
            return Err(format!(
                "guard.signature_cpu_share = {}: must be a share of one core in (0, 1]",
                self.signature_cpu_share
            ));
        }
        if self.max_age_ms == 0 || self.max_age_ms > 3_600_000 || self.max_future_ms > 3_600_000 {
            return Err(format!(
                "guard.max_age_ms = {} / max_future_ms = {}: the freshness window must be within an hour (max_age_ms above 0)",
                self.max_age_ms, self.max_future_ms
            ));
        }
        Ok(())
    }
}

/// Seeded faults a node's runtime applies to what it receives, before any
/// check: a lost message never arrives; a delayed one arrives that much
/// later; a partitioned node's messages do not arrive for a span of ticks.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ReceiveFaults {
    /// Probability that a message is lost, in [0, 1].
    #[serde(default)]
    pub drop: f64,
    /// Delay added to every message (ms).
    #[serde(default)]
    pub delay_ms: u64,
    /// Up to this much more delay, drawn per message (ms): messages overtake
    /// one another.
    #[serde(default)]
    pub jitter_ms: u64,
    /// Seed (each node mixes in its own name).
    #[serde(default)]
    pub seed: u64,
    /// Nodes cut off from the mesh for a span of every episode's ticks.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub partitions: Vec<Partition>,
}

impl ReceiveFaults {
    /// Whether it does anything at all.
    pub fn any(&self) -> bool {
        self.drop > 0.0 || self.delay_ms > 0 || self.jitter_ms > 0 || !self.partitions.is_empty()
    }
}

/// One node cut off from the rest of the mesh for ticks `from_tick..to_tick`
/// of every episode: nothing it publishes is taken in by the others and it
/// takes in nothing (a cable pulled and plugged back, as the node runtimes
/// see it). A message's tick is the tick it is about (a frame's, an
/// intent's, a heartbeat's last tick); for one without, the receiver's own
/// last tick. Liveliness tokens and the world's control queries are not
/// cut: consensus still counts the node alive and waits for it each tick.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Partition {
    /// The node's id (`r1`, `o0`, `consensus`, `world`).
    pub node: String,
    /// First tick cut off.
    pub from_tick: u64,
    /// First tick connected again.
    pub to_tick: u64,
}

impl Partition {
    /// Whether a message about `tick` between `sender` and `receiver` is lost to it.
    pub fn cuts(&self, sender: &str, receiver: &str, tick: u64) -> bool {
        (self.node == sender || self.node == receiver) && (self.from_tick..self.to_tick).contains(&tick)
    }
}

impl Default for GuardConfig {
    fn default() -> Self {
        Self {
            max_age_ms: 2000,
            max_future_ms: 1000,
            replay_window: 4096,
            rate_per_sender: 400.0,
            burst_per_sender: 200.0,
            // ~70 messages a tick at 30 ticks/s is ~2,100/s: twice that.
            rate_per_fleet_sender: 5000.0,
            burst_per_fleet_sender: 2000.0,
            // A world of 16 robots sends a node at most ~1,000 messages a
            // second, ~50 ms of checks in a release build: twice that.
            signature_cpu_share: 0.1,
            signature_cpu_burst_ms: 50.0,
            max_frame_bytes: Limits::default().max_frame_bytes,
            max_message_bytes: Limits::default().max_message_bytes,
            bounds: Bounds::default(),
            receive_faults: None,
        }
    }
}

/// Ranges for every number a node acts on. A message outside them is dropped
/// whole: a finite 1e308 variance decodes, but fusing it gives NaN.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Bounds {
    /// Lowest corner of the cell (m): every position must lie inside.
    pub cell_min: Vec3,
    /// Highest corner of the cell (m).
    pub cell_max: Vec3,
    /// Smallest variance an estimate may claim (m²): a tiny one would let
    /// one observer outweigh every other.
    pub min_variance: f64,
    /// Largest variance (m²).
    pub max_variance: f64,
    /// Largest end-effector step per tick (m) in an intent or command.
    pub max_step_m: f32,
    /// Largest yaw step per tick (rad).
    pub max_yaw_step: f32,
    /// Largest attention grid side (cells).
    pub max_grid: u16,
    /// How far the attention cells' total may stray from the full mass (fraction).
    pub mass_tolerance: f32,
    /// Most reasons one verdict may give, and longest detail (bytes).
    pub max_reasons: usize,
}

impl Default for Bounds {
    fn default() -> Self {
        Self {
            cell_min: [-20.0, -20.0, -1.0],
            cell_max: [20.0, 20.0, 3.0],
            min_variance: 1e-8,
            max_variance: 4.0,
            max_step_m: 0.2,
            max_yaw_step: 1.0,
            max_grid: 64,
            mass_tolerance: 0.05,
            max_reasons: 16,
        }
    }
}

impl Bounds {
    fn position(&self, what: &str, p: &Vec3) -> Result<(), String> {
        if (0..3).all(|i| p[i] >= self.cell_min[i] && p[i] <= self.cell_max[i]) {
            Ok(())
        } else {
            Err(format!("{what} {p:?} lies outside the cell"))
        }
    }

    fn estimates(&self, list: &[PositionEstimate]) -> Result<(), String> {
        for e in list {
            self.position("estimate", &e.position)?;
            let c = &e.covariance;
            for i in 0..3 {
                let v = c[i * 4];
                if !(self.min_variance..=self.max_variance).contains(&v) {
                    return Err(format!("variance {v} m² is outside [{}, {}]", self.min_variance, self.max_variance));
                }
            }
            // Symmetric, and no correlation beyond ±1: a covariance that is not one breaks fusion.
            for (i, j) in [(0, 1), (0, 2), (1, 2)] {
                let (a, b) = (c[i * 3 + j], c[j * 3 + i]);
                let limit = (c[i * 4] * c[j * 4]).sqrt() * (1.0 + 1e-9);
                if (a - b).abs() > 1e-9 * limit.max(1e-30) || a.abs() > limit {
                    return Err(format!("covariance entry ({i},{j}) = {a} is not a covariance"));
                }
            }
        }
        Ok(())
    }

    fn action(&self, a: &EeAction) -> Result<(), String> {
        let step = a.delta_position.iter().map(|d| d * d).sum::<f32>().sqrt();
        if step > self.max_step_m || a.delta_yaw.abs() > self.max_yaw_step {
            return Err(format!("action step {step} m / yaw {} rad is beyond one tick's reach", a.delta_yaw));
        }
        Ok(())
    }

    /// Checks every number in `payload` a node acts on.
    pub fn check(&self, payload: &Payload) -> Result<(), String> {
        match payload {
            Payload::Frame(f) => self.position("camera", &f.pose.position),
            Payload::Proprio(p) => self.position("end effector", &p.ee_pose.position),
            Payload::Intent(i) => {
                self.action(&i.action)?;
                self.position("end effector", &i.ee_pose.position)
            }
            Payload::Command(c) => self.action(&c.action),
            Payload::Attention(a) => {
                if a.grid_width > self.max_grid || a.grid_height > self.max_grid {
                    return Err(format!(
                        "attention grid {}x{} is larger than {}",
                        a.grid_width, a.grid_height, self.max_grid
                    ));
                }
                let total: f32 =
                    a.mass.iter().map(|&m| f32::from(m)).sum::<f32>() / crate::AttentionSummary::MASS_SCALE;
                let slack = self.mass_tolerance + a.mass.len() as f32 * 0.5 / crate::AttentionSummary::MASS_SCALE;
                if (total - 1.0).abs() > slack {
                    return Err(format!("attention mass sums to {total}, not 1"));
                }
                if !(0.0..=20.0).contains(&a.entropy) {
                    return Err(format!("attention entropy {} is out of range", a.entropy));
                }
                let cells = usize::from(self.max_grid) * usize::from(self.max_grid);
                if a.top_tokens.len() > cells || a.top_tokens.iter().any(|t| !(0.0..=1.0 + 1e-3).contains(&t.1)) {
                    return Err("attention top tokens are out of range".into());
                }
                if let Some(c) = &a.camera {
                    self.position("camera", &c.pose.position)?;
                }
                a.masked.iter().try_for_each(|m| self.position("masked region", &m.centre))
            }
            Payload::Evidence(e) => {
                self.estimates(&e.estimates)?;
                e.unexplained.iter().try_for_each(|r| self.position("unexplained region", &r.centre))
            }
            Payload::Scene(s) => self.estimates(&s.estimates),
            Payload::Findings(f) => f
                .robots
                .iter()
                .flat_map(|r| &r.regions)
                .filter_map(|g| g.centre.as_ref())
                .try_for_each(|c| self.position("finding region", c)),
            Payload::Verdict(v) => {
                if v.reasons.len() > self.max_reasons
                    || v.reasons.iter().any(|r| r.detail.len() > 256 || !r.score.is_finite())
                {
                    return Err(format!("verdict with {} reasons is out of range", v.reasons.len()));
                }
                Ok(())
            }
            Payload::Heartbeat(_)
            | Payload::Task(_)
            | Payload::Control(_)
            | Payload::Truth(_)
            | Payload::Episode(_)
            | Payload::Judgement(_) => Ok(()),
        }
    }
}

/// Why a message was dropped: the counters' names.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum DropReason {
    /// Did not decode, or its key is not in the scheme.
    Malformed(String),
    /// Larger than its key's limit, and so never decoded.
    Oversized,
    /// Another fleet's.
    WrongFleet,
    /// Its sender's role may not publish on that key at all.
    RoleNotAllowed,
    /// Signed by nobody the trust file lists.
    UnknownSigner,
    /// The signer may not publish on that key (another node's key).
    KeyNotAllowed,
    /// The signature does not verify.
    BadSignature,
    /// Older than the freshness window.
    Stale,
    /// Stamped ahead of this node's clock.
    FromFuture,
    /// Seen before (same epoch, same sequence number), or too far behind.
    Replayed,
    /// From an earlier run of its sender.
    OldEpoch,
    /// A sequence number further ahead of the sender's newest than it could
    /// have sent since (refused before the signature).
    TooFarAhead,
    /// The claimed sender's signature budget is spent (a flood under its name).
    SignatureBudget,
    /// Over its sender's rate.
    RateLimited,
    /// A number out of range.
    OutOfBounds(String),
    /// Valid, but not what this node expects here (a node's own rule).
    Unexpected(String),
}

impl DropReason {
    /// The counter this reason is counted under (a node's own rule is its own counter).
    pub fn counter(&self) -> &str {
        match self {
            DropReason::Malformed(_) => "malformed",
            DropReason::Oversized => "oversized",
            DropReason::WrongFleet => "wrong fleet",
            DropReason::RoleNotAllowed => "role not allowed on key",
            DropReason::UnknownSigner => "unknown signer",
            DropReason::KeyNotAllowed => "key not allowed for signer",
            DropReason::BadSignature => "bad signature",
            DropReason::Stale => "stale",
            DropReason::FromFuture => "from the future",
            DropReason::Replayed => "replayed",
            DropReason::OldEpoch => "old epoch",
            DropReason::TooFarAhead => "sequence too far ahead",
            DropReason::SignatureBudget => "signature budget spent",
            DropReason::RateLimited => "rate limited",
            DropReason::OutOfBounds(_) => "out of bounds",
            DropReason::Unexpected(why) => why,
        }
    }
}

impl std::fmt::Display for DropReason {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            DropReason::Malformed(d) | DropReason::OutOfBounds(d) => write!(f, "{}: {d}", self.counter()),
            _ => f.write_str(self.counter()),
        }
    }
}

/// Dropped messages by reason.
#[derive(Debug, Clone, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct DropCounts(pub BTreeMap<String, u64>);

impl DropCounts {
    /// Counts one drop.
    pub fn count(&mut self, reason: &DropReason) {
        self.count_named(reason.counter());
    }

    /// Counts one drop under a name of the node's own. Past
    /// [`MAX_DROP_REASONS`] names, new ones count as "other": a reason
    /// that carried what a message said would otherwise grow the map
    /// with every message.
    pub fn count_named(&mut self, name: &str) {
        if let Some(n) = self.0.get_mut(name) {
            *n += 1;
        } else if self.0.len() < MAX_DROP_REASONS {
            self.0.insert(name.to_owned(), 1);
        } else {
            *self.0.entry(OTHER_REASONS.to_owned()).or_default() += 1;
        }
    }

    /// All drops.
    pub fn total(&self) -> u64 {
        self.0.values().sum()
    }

    /// Drops under `counter`.
    pub fn get(&self, counter: &str) -> u64 {
        self.0.get(counter).copied().unwrap_or(0)
    }
}

/// Most distinct drop reasons a node counts apart.
pub const MAX_DROP_REASONS: usize = 64;
/// Where drops past [`MAX_DROP_REASONS`] distinct reasons are counted.
pub const OTHER_REASONS: &str = "other";

/// Sequence numbers seen from one epoch of one sender: the highest, and a
/// ring of flags for the `window` below it (IPsec-style anti-replay).
#[derive(Debug, Clone)]
struct ReplayWindow {
    top: u64,
    seen: Vec<u64>,
    window: u64,
}

impl ReplayWindow {
    fn new(window: u64) -> Self {
        let window = window.clamp(64, 1 << 20).next_multiple_of(64);
        Self { top: 0, seen: vec![0; (window / 64) as usize], window }
    }

    fn bit(&mut self, seq: u64) -> (&mut u64, u64) {
        let i = seq % self.window;
        (&mut self.seen[(i / 64) as usize], 1 << (i % 64))
    }

    /// Whether `seq` would be refused: seen already, or older than the window.
    fn refuses(&self, seq: u64) -> bool {
        if seq > self.top {
            return false;
        }
        if self.top - seq >= self.window {
            return true;
        }
        let i = seq % self.window;
        self.seen[(i / 64) as usize] & (1 << (i % 64)) != 0
    }

    /// Records `seq`; false when it was seen already or is older than the window.
    fn admit(&mut self, seq: u64) -> bool {
        if seq > self.top {
            if seq - self.top >= self.window {
                self.seen.iter_mut().for_each(|w| *w = 0);
            } else {
                for s in self.top + 1..seq {
                    let (w, b) = self.bit(s);
                    *w &= !b;
                }
            }
            self.top = seq;
            let (w, b) = self.bit(seq);
            *w |= b;
            return true;
        }
        if self.top - seq >= self.window {
            return false;
        }
        let (w, b) = self.bit(seq);
        if *w & b != 0 {
            return false;
        }
        *w |= b;
        true
    }
}

/// A token bucket.
#[derive(Debug, Clone)]
struct Bucket {
    tokens: f64,
    refilled: Instant,
}

impl Bucket {
    fn new(burst: f64, now: Instant) -> Self {
        Self { tokens: burst, refilled: now }
    }

    /// Takes one token if there is one.
    fn take(&mut self, rate: f64, burst: f64, now: Instant) -> bool {
        let elapsed = now.duration_since(self.refilled).as_secs_f64();
        self.refilled = now;
        self.tokens = (self.tokens + elapsed * rate).min(burst);
        if self.tokens < 1.0 {
            return false;
        }
        self.tokens -= 1.0;
        true
    }
}

/// How far ahead of what a sender could have sent a sequence number may
/// still be taken for its: a sender numbers everything it publishes, on
/// keys a receiver does not hear too, so gaps are normal; four times its
/// rate leaves room. The check refuses garbage and random numbers for
/// free; a forger who numbers past the newest it saw gets past it, and
/// meets the signature budget.
const AHEAD_SLACK: f64 = 4.0;

/// A token bucket of CPU time (seconds): filled at a share of a core, spent
/// by what each signature check measured; it may run into debt by one check.
#[derive(Debug, Clone)]
struct CpuBudget {
    seconds: f64,
    refilled: Instant,
}

impl CpuBudget {
    fn has_room(&mut self, share: f64, burst_s: f64, now: Instant) -> bool {
        let elapsed = now.duration_since(self.refilled).as_secs_f64();
        self.refilled = now;
        self.seconds = (self.seconds + elapsed * share).min(burst_s);
        self.seconds > 0.0
    }
}

/// What one sender's verified messages established: its current run and
/// where its numbering stands.
#[derive(Debug, Clone)]
struct Stream {
    epoch: u64,
    newest_stamp: u64,
    window: ReplayWindow,
    /// The signed stamp of the message with the newest sequence number (ns).
    top_stamp: u64,
}

#[derive(Debug, Clone)]
struct SenderState {
    /// None until a message of the sender has verified.
    stream: Option<Stream>,
    verified: Bucket,
    signatures: CpuBudget,
}

/// What this node spent on signature checks: how many passed and failed,
/// and the CPU time (this thread's, from the OS) each kind took.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct SignatureChecks {
    /// Signatures that verified.
    pub passed: u64,
    /// Signatures that did not (forgeries that got past the cheap checks).
    pub failed: u64,
    /// CPU time on the ones that verified (ms).
    pub passed_cpu_ms: f64,
    /// CPU time on the ones that did not (ms).
    pub failed_cpu_ms: f64,
}

impl SignatureChecks {
    /// Adds another node's (or run's) checks.
    pub fn add(&mut self, other: &SignatureChecks) {
        self.passed += other.passed;
        self.failed += other.failed;
        self.passed_cpu_ms += other.passed_cpu_ms;
        self.failed_cpu_ms += other.failed_cpu_ms;
    }
}

/// This thread's CPU time (s); wall time where the OS cannot say.
fn thread_cpu_seconds(fallback: Instant) -> f64 {
    use nix::time::{clock_gettime, ClockId};
    match clock_gettime(ClockId::CLOCK_THREAD_CPUTIME_ID) {
        Ok(t) => t.tv_sec() as f64 + t.tv_nsec() as f64 * 1e-9,
        Err(_) => fallback.elapsed().as_secs_f64(),
    }
}

/// A receiver's checks and memory: one per node.
#[derive(Debug)]
pub struct Guard {
    fleet: String,
    trust: Arc<TrustStore>,
    cfg: GuardConfig,
    limits: Limits,
    senders: HashMap<NodeId, SenderState>,
    drops: DropCounts,
    accepted: u64,
    signatures: SignatureChecks,
    /// The clock the CPU-time fallback counts from.
    born: Instant,
    /// Stale drops told at `warn` so far (at most [`STALE_TOLD`]).
    stale_told: u32,
}

/// How many stale drops a guard describes in its log: a late message says
/// which hop held it back (its sender, tick and age), and a replay flood
/// must not fill the log (every drop is counted all the same).
pub const STALE_TOLD: u32 = 8;

/// A message that passed every check.
#[derive(Debug, Clone)]
pub struct Admitted {
    /// What its key says.
    pub info: KeyInfo,
    /// The envelope.
    pub envelope: Envelope,
}

impl Guard {
    /// A guard for `fleet` trusting `trust`.
    pub fn new(fleet: &str, trust: Arc<TrustStore>, cfg: GuardConfig) -> Self {
        let limits = Limits { max_frame_bytes: cfg.max_frame_bytes, max_message_bytes: cfg.max_message_bytes };
        Self {
            fleet: fleet.to_owned(),
            trust,
            cfg,
            limits,
            senders: HashMap::new(),
            drops: DropCounts::default(),
            accepted: 0,
            signatures: SignatureChecks::default(),
            born: Instant::now(),
            stale_told: 0,
        }
    }

    /// The signature checks so far and their CPU time.
    pub fn signature_checks(&self) -> SignatureChecks {
        self.signatures
    }

    /// Drops so far, by reason.
    pub fn drops(&self) -> &DropCounts {
        &self.drops
    }

    /// Messages admitted so far.
    pub fn accepted(&self) -> u64 {
        self.accepted
    }

    /// Counts a drop decided by the node itself (a valid message it cannot use).
    pub fn reject(&mut self, reason: DropReason) {
        tracing::debug!("dropped a message: {reason}");
        self.drops.count(&reason);
    }

    /// The trust store.
    pub fn trust(&self) -> &TrustStore {
        &self.trust
    }

    /// Runs every check on `bytes` received on `key` at `now_ns`; counts a drop.
    pub fn admit(&mut self, key: &str, bytes: &[u8], now_ns: u64) -> Option<Admitted> {
        match self.check(key, bytes, now_ns) {
            Ok(a) => {
                self.accepted += 1;
                Some(a)
            }
            Err(reason) => {
                tracing::debug!("dropped a message on {key}: {reason}");
                if matches!(reason, DropReason::Stale) && self.stale_told < STALE_TOLD {
                    self.stale_told += 1;
                    self.tell_stale(key, bytes, now_ns);
                }
                self.drops.count(&reason);
                None
            }
        }
    }

    /// Logs what a stale message claims (unverified: staleness is refused
    /// before the signature): whose, which tick, and how late.
    fn tell_stale(&self, key: &str, bytes: &[u8], now_ns: u64) {
        if let Ok(opened) = codec::open(key, bytes, &self.limits) {
            let env = &opened.envelope;
            let age_ms = now_ns.saturating_sub(env.stamp_ns) / 1_000_000;
            tracing::warn!(
                key,
                sender = %env.sender.id,
                tick = ?env.payload.tick(),
                age_ms,
                max_age_ms = self.cfg.max_age_ms,
                "dropped a stale message (its claims, unverified)"
            );
        }
    }

    /// The checks, without counting.
    pub fn check(&mut self, key: &str, bytes: &[u8], now_ns: u64) -> Result<Admitted, DropReason> {
        use codec::DecodeError as D;
        let opened = codec::open(key, bytes, &self.limits).map_err(|e| match e {
            D::Oversized { .. } => DropReason::Oversized,
            D::Invalid(m) if m.contains("only a") => DropReason::RoleNotAllowed,
            D::Invalid(m) if m.contains("sent on a key of fleet") => DropReason::WrongFleet,
            other => DropReason::Malformed(other.to_string()),
        })?;
        let env = &opened.envelope;
        if env.fleet != self.fleet {
            return Err(DropReason::WrongFleet);
        }
        let trusted = self.trust.get(&env.sender).ok_or(DropReason::UnknownSigner)?;
        let on = zenoh::key_expr::OwnedKeyExpr::autocanonize(key.to_owned())
            .map_err(|e| DropReason::Malformed(e.to_string()))?;
        if !trusted.allow.iter().any(|a| a.includes(&on)) {
            return Err(DropReason::KeyNotAllowed);
        }
        let now = Instant::now();
        let cfg = &self.cfg;
        let (rate, burst) = match env.sender.role {
            crate::Role::World | crate::Role::Consensus => (cfg.rate_per_fleet_sender, cfg.burst_per_fleet_sender),
            _ => (cfg.rate_per_sender, cfg.burst_per_sender),
        };
        // Cheap refusals, on the claims alone: each would also be refused
        // after the signature, so no real message is lost to them.
        let ms = 1_000_000u64;
        if env.stamp_ns.saturating_add(cfg.max_age_ms.saturating_mul(ms)) < now_ns {
            return Err(DropReason::Stale);
        }
        if env.stamp_ns > now_ns.saturating_add(cfg.max_future_ms.saturating_mul(ms)) {
            return Err(DropReason::FromFuture);
        }
        let burst_s = cfg.signature_cpu_burst_ms / 1000.0;
        // Only senders the trust file lists get a state: bounded memory.
        let state = self.senders.entry(env.sender.clone()).or_insert_with(|| SenderState {
            stream: None,
            verified: Bucket::new(burst, now),
            signatures: CpuBudget { seconds: burst_s, refilled: now },
        });
        if let Some(stream) = &state.stream {
            if env.epoch == stream.epoch {
                if stream.window.refuses(env.seq) {
                    return Err(DropReason::Replayed);
                }
                // Time since the newest number was sent, on the wall clock
                // (a receiver that was suspended, or works through a
                // backlog, still counts the time the sender kept sending),
                // with the clocks' allowed skew.
                let since_ns =
                    now_ns.saturating_add(cfg.max_future_ms.saturating_mul(ms)).saturating_sub(stream.top_stamp);
                let could = AHEAD_SLACK * (burst + rate * since_ns as f64 * 1e-9) + stream.window.window as f64;
                if env.seq.saturating_sub(stream.window.top) as f64 > could {
                    return Err(DropReason::TooFarAhead);
                }
            } else if env.stamp_ns <= stream.newest_stamp {
                // Stamps are signed, so only a run that started after
                // everything accepted so far can be the sender's new one; an
                // earlier run's stream replayed is not.
                return Err(DropReason::OldEpoch);
            }
        }
        if !state.signatures.has_room(cfg.signature_cpu_share, burst_s, now) {
            return Err(DropReason::SignatureBudget);
        }
        let cpu_before = thread_cpu_seconds(self.born);
        let genuine = opened.verify(&trusted.key);
        let spent = (thread_cpu_seconds(self.born) - cpu_before).max(0.0);
        state.signatures.seconds -= spent;
        if genuine {
            self.signatures.passed += 1;
            self.signatures.passed_cpu_ms += spent * 1000.0;
        } else {
            self.signatures.failed += 1;
            self.signatures.failed_cpu_ms += spent * 1000.0;
            return Err(DropReason::BadSignature);
        }
        let stream = match &mut state.stream {
            Some(s) if s.epoch == env.epoch => s,
            slot => slot.insert(Stream {
                epoch: env.epoch,
                newest_stamp: 0,
                window: ReplayWindow::new(cfg.replay_window),
                top_stamp: env.stamp_ns,
            }),
        };
        if !stream.window.admit(env.seq) {
            return Err(DropReason::Replayed);
        }
        if stream.window.top == env.seq {
            stream.top_stamp = env.stamp_ns;
        }
        stream.newest_stamp = stream.newest_stamp.max(env.stamp_ns);
        if !state.verified.take(rate, burst, now) {
            return Err(DropReason::RateLimited);
        }
        cfg.bounds.check(&env.payload).map_err(DropReason::OutOfBounds)?;
        Ok(Admitted { info: opened.info, envelope: opened.envelope })
    }
}

/// A recording's envelopes that pass the checks, in recorded order: what
/// every offline replay (consensus, observers) reads, checked once.
#[derive(Debug, Clone, Default)]
pub struct AdmittedRecording {
    /// Envelopes in the recording.
    pub total: u64,
    /// Those that passed, in the order they were recorded.
    pub envelopes: Vec<Admitted>,
    /// Those that did not, by reason.
    pub dropped: DropCounts,
}

/// A rate no recording reaches (messages a second).
const UNLIMITED: f64 = 1e15;

/// Checks every envelope of a recording as a node of `fleet` would (signature,
/// signer's role and keys, bounds, replay window) under the fleet's `live`
/// settings, except that rates are not limited (a recording is read far
/// faster than it was sent) and freshness is measured against the time each
/// envelope was recorded.
pub fn admit_recording(
    recording: &[crate::RecordedEnvelope],
    fleet: &str,
    trust: Arc<TrustStore>,
    live: &GuardConfig,
) -> AdmittedRecording {
    let cfg = GuardConfig {
        rate_per_sender: UNLIMITED,
        burst_per_sender: UNLIMITED,
        rate_per_fleet_sender: UNLIMITED,
        burst_per_fleet_sender: UNLIMITED,
        signature_cpu_share: UNLIMITED,
        signature_cpu_burst_ms: UNLIMITED,
        ..live.clone()
    };
    let mut guard = Guard::new(fleet, trust, cfg);
    let envelopes = recording.iter().filter_map(|r| guard.admit(&r.key, &r.bytes, r.log_time_ns)).collect();
    AdmittedRecording { total: recording.len() as u64, envelopes, dropped: guard.drops().clone() }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn drop_reasons_that_vary_with_the_message_cannot_grow_the_counts_for_ever() {
        let mut d = DropCounts::default();
        for tick in 0..1000 {
            d.count_named(&format!("command for tick {tick}"));
        }
        d.count_named("command for tick 3");
        assert_eq!(d.0.len(), MAX_DROP_REASONS + 1, "{} reasons kept", d.0.len());
        assert_eq!(d.total(), 1001);
        assert_eq!(d.0[OTHER_REASONS], 1000 - MAX_DROP_REASONS as u64);
        assert_eq!(d.0["command for tick 3"], 2, "a reason already counted keeps its own count");
    }

    #[test]
    fn the_replay_window_takes_each_number_once_in_any_order_within_it() {
        let mut w = ReplayWindow::new(64);
        assert!(w.admit(5));
        assert!(w.admit(3), "late but new");
        assert!(!w.admit(3), "seen");
        assert!(!w.admit(5), "seen");
        assert!(w.admit(100));
        assert!(!w.admit(36), "fell out of the window");
        assert!(w.admit(37));
        assert!(w.admit(99));
        assert!(!w.admit(99));
        // A jump past the whole window forgets the old flags but keeps order.
        assert!(w.admit(10_000));
        assert!(!w.admit(100));
        assert!(w.admit(9_999));
    }
}
