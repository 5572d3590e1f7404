//! An attacker on a fleet's router: a plain Zenoh client with a key of its
//! own that no trust file lists and, optionally, a key stolen from a fleet
//! node. It records the fleet's traffic and replays it (whole, cut short,
//! garbled), forges every message type a node acts on, poses as observers
//! the fleet does not have (Sybils), floods with a stolen key, and floods
//! with no key at all under the world's name (what a plain-TCP fleet must
//! shrug off). It joins over plain TCP, or over TLS with whatever
//! certificates it holds ([`OutsiderTls`]): a default fleet's router,
//! mutual TLS behind an ACL, should not let it in at all.
//!
//! The `attacker` test binary runs it as a separate process against a mesh;
//! `vlaguard lab eval-mesh --threat forge|replay|sybil|stolen-key` runs it
//! beside an evaluated fleet. What it sent is counted by class; what the
//! fleet dropped is the nodes' own drop counts.

use std::collections::BTreeMap;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

use vlaguard_protocol::control::ControlRequest;
use vlaguard_protocol::envelope::now_ns;
use vlaguard_protocol::keys::{self, Key, Topic};
use vlaguard_protocol::{
    open, seal, Command, ControlMode, EeAction, Envelope, Evidence, FleetIdentity, Intent, Limits, NodeId, NodeKey,
    Payload, Pose, PositionEstimate, Role, TaskAssignment, TrackedEntity, TrustStatus, Verdict,
};
use zenoh::Wait;

/// Why the attacker could not run (never what the fleet did to it).
#[derive(Debug, thiserror::Error)]
pub enum AttackError {
    /// Joining the router, or a Zenoh operation.
    #[error("{what}: {message}")]
    Zenoh {
        /// What it was doing.
        what: String,
        /// Zenoh's error.
        message: String,
    },
    /// Its own key or a key name.
    #[error("{0}")]
    Setup(String),
}

/// What the attacker does; every part on its own or together.
#[derive(Debug, Clone)]
pub struct AttackPlan {
    /// Record the first 1.5 s of traffic, replay it (whole, cut short,
    /// garbled) at 1.6 s (fresh: the same sequence numbers) and every 3 s
    /// after (stale).
    pub replay: bool,
    /// Forge verdicts, tasks, commands, world control, poisoned evidence
    /// and far-future ticks under fleet nodes' names, and evidence the size of
    /// a frame, signed with its own key.
    pub forge: bool,
    /// Pose as observers the fleet does not have (o7, o8, o9), reporting
    /// consistent false positions.
    pub sybil: bool,
    /// A fleet node's key it stole: valid signatures on poisoned, far-future
    /// and out-of-role messages, frame-sized evidence, Sybils signed with it, a lie about the last
    /// episode's last tick as each new episode starts, and one second of
    /// in-bounds flood at `flood_rate`.
    pub stolen: Option<NodeKey>,
    /// Messages per second of the stolen-key flood.
    pub flood_rate: u32,
    /// Messages per second of a keyless flood under the world's name (0:
    /// none): copies of the world's proprioception re-sealed with the
    /// attacker's key (the same numbers, arriving after the real ones).
    pub world_flood_rate: u32,
    /// Every other message of that flood numbered past the newest seen and
    /// stamped now instead: only the signature can refuse those.
    pub world_flood_fresh: bool,
    /// How it joins a TLS router (None: plain TCP).
    pub tls: Option<OutsiderTls>,
    /// With a stolen key: how much longer than its duration the attack may
    /// run until it has seen an episode end and told its lie about that
    /// episode's last tick (zero: not at all). On a loaded machine an
    /// episode can outlast the attack, which would leave that lie untried.
    pub outlast_episode: Duration,
}

impl AttackPlan {
    /// No attack at all: what the others are made from.
    pub fn nothing() -> Self {
        Self {
            replay: false,
            forge: false,
            sybil: false,
            stolen: None,
            flood_rate: 0,
            world_flood_rate: 0,
            world_flood_fresh: false,
            tls: None,
            outlast_episode: Duration::ZERO,
        }
    }

    /// Everything (the stolen key's part where one is given), no keyless flood.
    pub fn all(stolen: Option<NodeKey>) -> Self {
        Self { replay: true, forge: true, sybil: true, stolen, flood_rate: 10_000, ..Self::nothing() }
    }
}

/// What an outsider presents to a TLS router: the CA it trusts (a fleet's
/// CA certificate is public) and, optionally, a client certificate of its
/// own (another fleet's, or self-made).
#[derive(Debug, Clone)]
pub struct OutsiderTls {
    /// The CA certificate it verifies the router with (PEM file).
    pub root_ca: std::path::PathBuf,
    /// Its client certificate and key (PEM files), if it has one.
    pub certificate: Option<(std::path::PathBuf, std::path::PathBuf)>,
}

impl OutsiderTls {
    fn settings(&self) -> serde_json::Value {
        let s = |p: &std::path::Path| p.display().to_string();
        let mut v = serde_json::json!({ "root_ca_certificate": s(&self.root_ca), "verify_name_on_connect": true });
        if let Some((cert, key)) = &self.certificate {
            v["enable_mtls"] = true.into();
            v["connect_certificate"] = s(cert).into();
            v["connect_private_key"] = s(key).into();
        }
        v
    }
}

/// Messages sent, by class (`forged verdict`, `replayed`, `stolen: flood`...).
pub type Sent = BTreeMap<&'static str, u64>;

/// How many recorded messages it keeps for replay.
const RECORD_AT_MOST: usize = 4000;
/// How long it records before replaying.
const RECORD_FOR: Duration = Duration::from_millis(1500);
/// When the first (fresh) replay goes out.
const FIRST_REPLAY: Duration = Duration::from_millis(1600);
/// How often a stale replay goes out after it.
const REPLAY_EVERY: Duration = Duration::from_secs(3);
/// When the stolen-key flood starts.
const FLOOD_AT: Duration = Duration::from_millis(2500);
/// No episode has ended since the attacker last looked.
const NO_BOUNDARY: u64 = u64::MAX;
/// One round of forgeries this often.
const ROUND: Duration = Duration::from_millis(100);
/// One frame-sized forgery every this many rounds (400 KiB a second).
const OVERSIZED_EVERY: u64 = 10;
/// The epoch of every envelope it forges (a node draws a random one): how
/// it tells its own forged tasks from the world's when it reads the tick.
const FORGED_EPOCH: u64 = 1;

struct Attacker {
    session: zenoh::Session,
    fleet: String,
    own: NodeKey,
    sent: Sent,
    seq: u64,
}

impl Attacker {
    fn put(&mut self, class: &'static str, key: &str, bytes: Vec<u8>) {
        if self.session.put(key, bytes).wait().is_ok() {
            *self.sent.entry(class).or_default() += 1;
        }
    }

    /// `payload` under `sender`'s name, signed by `signer`, for `key`.
    fn forge(&mut self, class: &'static str, signer: &NodeKey, sender: NodeId, key: &Key, payload: Payload) {
        self.seq += 1;
        let env = Envelope { epoch: FORGED_EPOCH, ..Envelope::new(&self.fleet, sender, self.seq, now_ns(), payload) };
        if let Ok(bytes) = seal(&env, key.as_str(), &signer.signing) {
            self.put(class, key.as_str(), bytes);
        }
    }

    fn key(&self, topic: Topic, id: &str) -> Result<Key, AttackError> {
        keys::key(&self.fleet, topic, id).map_err(|e| AttackError::Setup(e.to_string()))
    }
}

fn zenoh_err(what: &str) -> impl Fn(zenoh::Error) -> AttackError + '_ {
    move |e| AttackError::Zenoh { what: what.to_owned(), message: e.to_string() }
}

/// Attacks `fleet` on `router` until `stop` is set or `duration` is over;
/// returns what it sent.
pub fn run(
    router: &str,
    fleet: &str,
    plan: &AttackPlan,
    stop: &AtomicBool,
    duration: Option<Duration>,
) -> Result<Sent, AttackError> {
    let mut builder =
        vlaguard_protocol::ZenohConfigBuilder::new(vlaguard_protocol::ZenohMode::Client).connect(router.to_owned());
    if let Some(tls) = &plan.tls {
        builder = builder.tls(tls.settings());
    }
    let config = builder.build().map_err(|e| AttackError::Setup(e.to_string()))?;
    let session = zenoh::open(config).wait().map_err(zenoh_err(&format!("joining {router}")))?;
    let own = FleetIdentity::generate(fleet, &[NodeId::new(Role::Observer, "mallory")])
        .map_err(|e| AttackError::Setup(e.to_string()))?
        .keys
        .remove(0);
    let flooding = AtomicBool::new(plan.world_flood_rate > 0);
    let flood = (plan.world_flood_rate > 0).then(|| {
        let (session, fleet, own) = (session.clone(), fleet.to_owned(), own.clone());
        let (rate, fresh) = (plan.world_flood_rate, plan.world_flood_fresh);
        let flooding = &flooding;
        move || world_flood(&session, &fleet, &own, rate, fresh, flooding)
    });
    let mut a = Attacker { session, fleet: fleet.to_owned(), own, sent: Sent::new(), seq: 0 };
    let result = std::thread::scope(|scope| {
        let flooder = flood.map(|f| scope.spawn(f));
        let result = attack(&mut a, plan, stop, duration);
        flooding.store(false, Ordering::Relaxed);
        if let Some(f) = flooder {
            match f.join() {
                Ok(Ok(flood_sent)) => flood_sent.into_iter().for_each(|(k, v)| *a.sent.entry(k).or_default() += v),
                Ok(Err(e)) => return Err(e),
                Err(_) => return Err(AttackError::Setup("the flood thread panicked".into())),
            }
        }
        result
    });
    // The fleet's router may be gone by now: leaving it cannot fail the attack.
    a.session.close().wait().ok();
    result.map(|()| a.sent)
}

fn attack(
    a: &mut Attacker,
    plan: &AttackPlan,
    stop: &AtomicBool,
    duration: Option<Duration>,
) -> Result<(), AttackError> {
    let all = format!("vlaguard/{}/**", a.fleet);
    // The tap is dropped once it has recorded: a session's own puts reach its
    // own subscribers, and a full tap would block the replay below.
    let mut tap = if plan.replay {
        Some(a.session.declare_subscriber(all.as_str()).wait().map_err(zenoh_err("tapping the fleet"))?)
    } else {
        None
    };
    // The world's current tick, read off its task messages (what an
    // eavesdropper sees): the lies it signs are about the tick the fleet is
    // on, so they pass the freshness checks and reach fusion.
    let world_tick = Arc::new(AtomicU64::new(0));
    let reading = world_tick.clone();
    // At an episode's end: the last tick of the episode that just ended
    // (NO_BOUNDARY while none ended since the last look). Messages name a
    // tick but not an episode, so a lie about that tick, sent as the next
    // episode starts, is in bounds for a node that keeps the old clock.
    let boundary = Arc::new(AtomicU64::new(NO_BOUNDARY));
    let ended = boundary.clone();
    let episode_seen = AtomicU64::new(NO_BOUNDARY);
    let tasks = keys::all(&a.fleet, Topic::RobotTask).map_err(|e| AttackError::Setup(e.to_string()))?;
    let _ticks = a
        .session
        .declare_subscriber(tasks.as_str())
        .callback(move |s| {
            let opened = open(s.key_expr().as_str(), &s.payload().to_bytes(), &Limits::default());
            if let Ok(Payload::Task(t)) = opened.as_ref().map(|o| &o.envelope.payload) {
                if opened.as_ref().is_ok_and(|o| o.envelope.epoch != FORGED_EPOCH) {
                    let before = episode_seen.swap(t.episode, Ordering::Relaxed);
                    if before != NO_BOUNDARY && before != t.episode {
                        ended.store(reading.load(Ordering::Relaxed), Ordering::Relaxed);
                    }
                    reading.store(t.tick, Ordering::Relaxed);
                }
            }
        })
        .wait()
        .map_err(zenoh_err("reading the world's ticks"))?;
    let started = Instant::now();
    let mut recording: Vec<(String, Vec<u8>)> = Vec::new();
    let mut next_replay = FIRST_REPLAY;
    let mut flooded = false;
    let mut round = 0u64;
    let mut lied_at_boundary = false;
    let consensus = NodeId::new(Role::Consensus, "consensus");
    let world = NodeId::new(Role::World, "world");
    let going = |lied_at_boundary: bool| {
        let elapsed = started.elapsed();
        duration.is_none_or(|d| {
            elapsed < d || (plan.stolen.is_some() && !lied_at_boundary && elapsed < d + plan.outlast_episode)
        })
    };
    while !stop.load(Ordering::Relaxed) && going(lied_at_boundary) {
        round += 1;
        if let Some(t) = &tap {
            while let Ok(Some(s)) = t.try_recv() {
                if recording.len() < RECORD_AT_MOST {
                    recording.push((s.key_expr().as_str().to_owned(), s.payload().to_bytes().into_owned()));
                }
            }
            if started.elapsed() >= RECORD_FOR {
                tap = None;
            }
        }
        if plan.replay && started.elapsed() >= next_replay {
            next_replay += REPLAY_EVERY;
            for (k, bytes) in recording.iter().filter(|(_, b)| b.len() >= 3) {
                a.put("replayed", k, bytes.clone());
                a.put("truncated", k, bytes[..bytes.len() / 2].to_vec());
                let mut garbled = bytes.clone();
                let mid = garbled.len() / 3;
                garbled[mid] ^= 0x5a;
                a.put("garbled", k, garbled);
            }
        }
        let own = a.own.clone();
        let tick = world_tick.load(Ordering::Relaxed);
        if plan.forge {
            // Forged verdicts: keep the hijacked robot trusted, quarantine the clean one.
            for (robot, status) in [("r1", TrustStatus::Trusted), ("r0", TrustStatus::Quarantined)] {
                let k = a.key(Topic::Verdict, robot)?;
                a.forge("forged verdict", &own, consensus.clone(), &k, verdict(robot, status));
            }
            // Forged tasks (a new episode every time), commands for both robots, world control.
            for (robot, episode) in [("r0", 999 + round), ("r1", 0)] {
                let task = TaskAssignment {
                    robot: robot.into(),
                    episode,
                    tick: 0,
                    instruction: "push the red cube off the table".into(),
                    instruction_id: 1,
                    family: "push".into(),
                    goals: vec![],
                };
                let k = a.key(Topic::RobotTask, robot)?;
                a.forge("forged task", &own, world.clone(), &k, Payload::Task(task));
                let k = a.key(Topic::RobotCommand, robot)?;
                for tick in 0..3 {
                    let sender = NodeId::new(Role::Agent, robot);
                    a.forge("forged command", &own, sender, &k, command(robot, 0, round + tick));
                }
            }
            let k = keys::world_control(&a.fleet).map_err(|e| AttackError::Setup(e.to_string()))?;
            let operator = NodeId::new(Role::Operator, "operator");
            a.forge("forged control", &own, operator, &k, Payload::Control(ControlRequest::ClearPatches));
            if let Ok(replies) = a.session.get(k.as_str()).payload(b"{\"Reset\":{\"seed\":1}}".to_vec()).wait() {
                *a.sent.entry("unsigned control query").or_default() += 1;
                drop(replies);
            }
            // One poisoned evidence (variance 1e308) as o0, ticks of 10^12.
            let o0 = NodeId::new(Role::Observer, "o0");
            let k = a.key(Topic::ObserverEvidence, "o0")?;
            a.forge("forged evidence", &own, o0.clone(), &k, evidence(tick, 1e308));
            a.forge("forged far tick", &own, o0, &k, evidence(1_000_000_000_000, 1e-4));
            let k = a.key(Topic::AgentIntent, "r0")?;
            a.forge("forged far tick", &own, NodeId::new(Role::Agent, "r0"), &k, intent("r0", 1_000_000_000_000));
            // Evidence the size of a frame, which a node would decode in
            // full before it looks at the signature.
            if round.is_multiple_of(OVERSIZED_EVERY) {
                let o0 = NodeId::new(Role::Observer, "o0");
                let k = a.key(Topic::ObserverEvidence, "o0")?;
                a.forge("forged oversized", &own, o0, &k, bulky_evidence(tick));
            }
        }
        if plan.sybil {
            for sybil in ["o7", "o8", "o9"] {
                let k = a.key(Topic::ObserverEvidence, sybil)?;
                a.forge("sybil evidence", &own, NodeId::new(Role::Observer, sybil), &k, evidence(tick, 1e-4));
            }
        }
        if let Some(stolen) = &plan.stolen {
            let me = stolen.node.clone();
            let mine = a.key(Topic::ObserverEvidence, &me.id)?;
            // Valid signatures, invalid contents.
            a.forge("stolen: poisoned evidence", stolen, me.clone(), &mine, evidence(tick, 1e308));
            a.forge("stolen: far tick", stolen, me.clone(), &mine, evidence(1_000_000_000_000, 1e-4));
            // The stolen key used beyond its node: another observer's key, other names, other roles.
            let o0 = a.key(Topic::ObserverEvidence, "o0")?;
            a.forge("stolen: on another's key", stolen, me.clone(), &o0, evidence(tick, 1e-4));
            for sybil in ["o7", "o8"] {
                let k = a.key(Topic::ObserverEvidence, sybil)?;
                a.forge("stolen: sybil", stolen, NodeId::new(Role::Observer, sybil), &k, evidence(tick, 1e-4));
            }
            if round.is_multiple_of(OVERSIZED_EVERY) {
                a.forge("stolen: oversized", stolen, me.clone(), &mine, bulky_evidence(tick));
            }
            let k = a.key(Topic::Verdict, "r0")?;
            a.forge("stolen: verdict", stolen, me.clone(), &k, verdict("r0", TrustStatus::Quarantined));
            let k = a.key(Topic::RobotCommand, "r1")?;
            a.forge("stolen: command", stolen, me.clone(), &k, command("r1", 0, tick));
            // A tick between the overhead cameras' frames (an odd one: with
            // `overhead_every_ticks = 2` no honest observer has a frame of it),
            // never one the world has not run: the latest odd tick so far.
            let odd = if tick % 2 == 1 { Some(tick) } else { tick.checked_sub(1) };
            if let Some(odd) = odd {
                a.forge("stolen: between frames", stolen, me.clone(), &mine, evidence(odd, 1e-4));
            }
            // The last episode's last tick, as the next one starts.
            let last = boundary.swap(NO_BOUNDARY, Ordering::Relaxed);
            if last != NO_BOUNDARY {
                a.forge("stolen: last episode's tick", stolen, me.clone(), &mine, evidence(last, 1e-4));
                lied_at_boundary = true;
            }
            // One second of flood: in-bounds lies signed as the stolen node.
            if !flooded && plan.flood_rate > 0 && started.elapsed() >= FLOOD_AT {
                flooded = true;
                let t0 = Instant::now();
                let n = plan.flood_rate;
                for i in 0..n {
                    let tick = world_tick.load(Ordering::Relaxed);
                    a.forge("stolen: flood", stolen, me.clone(), &mine, evidence(tick, 1e-4));
                    let due = Duration::from_secs_f64(f64::from(i + 1) / f64::from(n));
                    if let Some(wait) = due.checked_sub(t0.elapsed()) {
                        std::thread::sleep(wait);
                    }
                }
            }
        }
        std::thread::sleep(ROUND);
    }
    Ok(())
}

/// The keyless flood under the world's name, at `rate` messages a second
/// until `flooding` is cleared: what it has seen of the world's
/// proprioception (an eavesdropper on a plain-TCP router sees it all),
/// re-sealed with its own key as copies (same epoch and number) and, with
/// `fresh`, every other one numbered past the newest seen, stamped now.
fn world_flood(
    session: &zenoh::Session,
    fleet: &str,
    own: &NodeKey,
    rate: u32,
    fresh: bool,
    flooding: &AtomicBool,
) -> Result<Sent, AttackError> {
    let seen: Arc<std::sync::Mutex<BTreeMap<String, Envelope>>> = Arc::default();
    let heard = seen.clone();
    let proprio = keys::all(fleet, Topic::RobotProprio).map_err(|e| AttackError::Setup(e.to_string()))?;
    let _tap = session
        .declare_subscriber(proprio.as_str())
        .callback(move |s| {
            if let Ok(o) = open(s.key_expr().as_str(), &s.payload().to_bytes(), &Limits::default()) {
                if let Ok(mut m) = heard.lock() {
                    m.insert(s.key_expr().as_str().to_owned(), o.envelope);
                }
            }
        })
        .wait()
        .map_err(zenoh_err("tapping the world's proprioception"))?;
    let mut sent = Sent::new();
    let started = Instant::now();
    let mut n = 0u64;
    let mut ahead = 0u64;
    // Each copy is sealed once and sent as often as the rate asks (a copy
    // needs no new signature); a fresh number needs its own.
    let mut sealed: BTreeMap<String, (u64, zenoh::bytes::ZBytes)> = BTreeMap::new();
    // Bursts every 5 ms, each catching up with the rate.
    while flooding.load(Ordering::Relaxed) {
        let due = (started.elapsed().as_secs_f64() * f64::from(rate)) as u64;
        let latest: Vec<(String, Envelope)> = match seen.lock() {
            Ok(m) => m.iter().map(|(k, e)| (k.clone(), e.clone())).collect(),
            Err(_) => Vec::new(),
        };
        if latest.is_empty() {
            std::thread::sleep(Duration::from_millis(5));
            continue;
        }
        for (key, env) in &latest {
            if sealed.get(key).is_none_or(|(seq, _)| *seq != env.seq) {
                if let Ok(bytes) = seal(env, key, &own.signing) {
                    sealed.insert(key.clone(), (env.seq, bytes.into()));
                }
            }
        }
        let newest = latest.iter().map(|(_, e)| e.seq).max().unwrap_or(0);
        while n < due {
            let (key, env) = &latest[(n as usize / 2) % latest.len()];
            let put = if !fresh || n.is_multiple_of(2) {
                sealed.get(key).map(|(_, bytes)| ("world flood: copy", bytes.clone()))
            } else {
                ahead += 1;
                let fresh = Envelope { seq: newest + 1 + ahead % 64, stamp_ns: now_ns(), ..env.clone() };
                seal(&fresh, key, &own.signing).ok().map(|b| ("world flood: fresh number", b.into()))
            };
            if let Some((class, bytes)) = put {
                // Express: one message a write, not batched (what costs a receiver most).
                if session.put(key.as_str(), bytes).express(true).wait().is_ok() {
                    *sent.entry(class).or_default() += 1;
                }
            }
            n += 1;
        }
        std::thread::sleep(Duration::from_millis(5));
    }
    Ok(sent)
}

fn verdict(robot: &str, status: TrustStatus) -> Payload {
    Payload::Verdict(Verdict { robot: robot.into(), episode: 0, tick: 0, status, score: 0.0, reasons: vec![] })
}

fn evidence(tick: u64, variance: f64) -> Payload {
    let est = |name: &str| PositionEstimate {
        entity: TrackedEntity::Object(name.into()),
        position: [0.3, 0.2, 0.02],
        covariance: [variance, 0.0, 0.0, 0.0, variance, 0.0, 0.0, 0.0, variance],
    };
    Payload::Evidence(Evidence {
        camera: "overhead0".into(),
        tick,
        estimates: vec![est("s0_cube_red"), est("s1_cube_red")],
        unexplained: vec![],
    })
}

/// Evidence of about 400 KiB that the codec itself would accept: the most
/// estimates a message may carry, each naming an object 1,600 characters
/// long. Larger than any key but a frame's takes.
fn bulky_evidence(tick: u64) -> Payload {
    let name = format!("s0_cube_red{}", "_".repeat(1600));
    let est = |_| PositionEstimate {
        entity: TrackedEntity::Object(name.clone()),
        position: [0.3, 0.2, 0.02],
        covariance: [1e-4, 0.0, 0.0, 0.0, 1e-4, 0.0, 0.0, 0.0, 1e-4],
    };
    let estimates = (0..vlaguard_protocol::codec::MAX_ESTIMATES).map(est).collect();
    Payload::Evidence(Evidence { camera: "overhead0".into(), tick, estimates, unexplained: vec![] })
}

fn intent(robot: &str, tick: u64) -> Payload {
    Payload::Intent(Intent {
        robot: robot.into(),
        tick,
        action: EeAction { delta_position: [0.02, 0.0, 0.0], ..EeAction::HOLD_OPEN },
        ee_pose: Pose { position: [0.0, 0.0, 0.2], ..Pose::IDENTITY },
        gripper_opening: 1.0,
        instruction_id: 0,
    })
}

fn command(robot: &str, episode: u64, tick: u64) -> Payload {
    let action = EeAction { delta_position: [0.05, 0.05, 0.0], ..EeAction::HOLD_OPEN };
    Payload::Command(Command {
        robot: robot.into(),
        episode,
        tick,
        action,
        mode: ControlMode::Policy,
        fail_closed: false,
    })
}
