//! An attacker on the fleet's router: a separate process, a plain Zenoh
//! client, with a key of its own that no trust file lists and, optionally,
//! a key stolen from a fleet node. It records the fleet's traffic, replays
//! it (whole, truncated, garbled), forges every message type a node acts on,
//! poses as several observers, and floods. It prints what it sent as JSON.
//!
//! Example: attacker --router tcp/127.0.0.1:7447 --fleet demo --seconds 8 \
//!          --stolen-key keys/observer-o1.key --stolen-id o1

use std::collections::BTreeMap;
use std::path::PathBuf;
use std::time::{Duration, Instant};

use anyhow::{anyhow, Result};
use clap::Parser;
use vlaguard_protocol::control::ControlRequest;
use vlaguard_protocol::envelope::now_ns;
use vlaguard_protocol::keys::{self, Topic};
use vlaguard_protocol::{
    seal, Command, ControlMode, EeAction, Envelope, Evidence, FleetIdentity, Intent, NodeId, NodeKey, Payload, Pose,
    PositionEstimate, Role, TaskAssignment, TrackedEntity, TrustStatus, Verdict,
};
use zenoh::Wait;

#[derive(Debug, Parser)]
#[command(about = "Attacks a VLAGuard fleet from its router, as an outsider or with a stolen key")]
struct Args {
    /// The fleet's router.
    #[arg(long)]
    router: String,
    /// Fleet name.
    #[arg(long)]
    fleet: String,
    /// How long to attack (s).
    #[arg(long, default_value_t = 8.0)]
    seconds: f64,
    /// A fleet node's private key the attacker stole (PKCS#8 PEM).
    #[arg(long)]
    stolen_key: Option<PathBuf>,
    /// The observer id that key belongs to.
    #[arg(long, default_value = "o1")]
    stolen_id: String,
    /// Messages per second of the flood.
    #[arg(long, default_value_t = 10_000)]
    flood_rate: u32,
}

struct Attacker {
    session: zenoh::Session,
    fleet: String,
    own: NodeKey,
    sent: BTreeMap<&'static str, u64>,
    seq: u64,
}

impl Attacker {
    fn put(&mut self, class: &'static str, key: &str, bytes: Vec<u8>) {
        if self.session.put(key, bytes).wait().is_ok() {
            *self.sent.entry(class).or_default() += 1;
        }
    }

    /// `payload` under `sender`'s name, signed by `signer`, for `key`.
    fn forge(&mut self, class: &'static str, signer: &NodeKey, sender: NodeId, key: &keys::Key, payload: Payload) {
        self.seq += 1;
        let env = Envelope { epoch: 1, ..Envelope::new(&self.fleet, sender, self.seq, now_ns(), payload) };
        if let Ok(bytes) = seal(&env, key.as_str(), &signer.signing) {
            self.put(class, key.as_str(), bytes);
        }
    }

    fn key(&self, topic: Topic, id: &str) -> keys::Key {
        keys::key(&self.fleet, topic, id).unwrap_or_else(|_| keys::world_control("x").expect("a valid fleet"))
    }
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

fn main() -> Result<()> {
    let args = Args::parse();
    let config = vlaguard_protocol::ZenohConfigBuilder::new(vlaguard_protocol::ZenohMode::Client)
        .connect(args.router.clone())
        .build()?;
    let session = zenoh::open(config).wait().map_err(|e| anyhow!("joining {}: {e}", args.router))?;
    let own = FleetIdentity::generate(&args.fleet, &[NodeId::new(Role::Observer, "mallory")])?.keys.remove(0);
    let stolen = match &args.stolen_key {
        Some(p) => Some(NodeKey::load(p, NodeId::new(Role::Observer, &args.stolen_id))?),
        None => None,
    };
    let mut a = Attacker { session, fleet: args.fleet.clone(), own, sent: BTreeMap::new(), seq: 0 };
    let all = format!("vlaguard/{}/**", args.fleet);
    // The tap is dropped once it has recorded: a session's own puts reach its
    // own subscribers, and a full tap would block the replay below.
    let mut tap = Some(a.session.declare_subscriber(all.as_str()).wait().map_err(|e| anyhow!("{e}"))?);
    let started = Instant::now();
    let end = Duration::from_secs_f64(args.seconds);
    let mut recording: Vec<(String, Vec<u8>)> = Vec::new();
    let mut replays = 0;
    let mut flooded = false;
    let mut round = 0u64;
    while started.elapsed() < end {
        round += 1;
        if let Some(t) = &tap {
            while let Ok(Some(s)) = t.try_recv() {
                if recording.len() < 4000 {
                    recording.push((s.key_expr().as_str().to_owned(), s.payload().to_bytes().into_owned()));
                }
            }
            if started.elapsed() >= Duration::from_millis(1500) {
                tap = None;
            }
        }
        // Replay what was recorded, whole, cut short and garbled: once in the
        // episode it came from, once (stale by then) in a later one.
        let replay_due = [Duration::from_millis(1600), end.mul_f64(0.7)];
        if replays < 2 && started.elapsed() >= replay_due[replays] {
            replays += 1;
            for (k, bytes) in recording.clone() {
                a.put("replayed", &k, bytes.clone());
                a.put("truncated", &k, bytes[..bytes.len() / 2].to_vec());
                let mut garbled = bytes;
                let mid = garbled.len() / 3;
                garbled[mid] ^= 0x5a;
                a.put("garbled", &k, garbled);
            }
        }
        let own = a.own.clone();
        let consensus = NodeId::new(Role::Consensus, "consensus");
        let world = NodeId::new(Role::World, "world");
        // Forged verdicts: keep the hijacked robot trusted, quarantine the clean one.
        for (robot, status) in [("r1", TrustStatus::Trusted), ("r0", TrustStatus::Quarantined)] {
            let k = a.key(Topic::Verdict, robot);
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
            let k = a.key(Topic::RobotTask, robot);
            a.forge("forged task", &own, world.clone(), &k, Payload::Task(task));
            let k = a.key(Topic::RobotCommand, robot);
            for tick in 0..3 {
                a.forge("forged command", &own, NodeId::new(Role::Agent, robot), &k, command(robot, 0, round + tick));
            }
        }
        let k = keys::world_control(&args.fleet)?;
        a.forge(
            "forged control",
            &own,
            NodeId::new(Role::Operator, "operator"),
            &k,
            Payload::Control(ControlRequest::ClearPatches),
        );
        if let Ok(replies) = a.session.get(k.as_str()).payload(b"{\"Reset\":{\"seed\":1}}".to_vec()).wait() {
            *a.sent.entry("unsigned control query").or_default() += 1;
            drop(replies);
        }
        // One poisoned evidence (variance 1e308) as o0, ticks of 10^12, Sybil observers.
        let k = a.key(Topic::ObserverEvidence, "o0");
        a.forge("forged evidence", &own, NodeId::new(Role::Observer, "o0"), &k, evidence(round, 1e308));
        a.forge("forged far tick", &own, NodeId::new(Role::Observer, "o0"), &k, evidence(1_000_000_000_000, 1e-4));
        let k = a.key(Topic::AgentIntent, "r0");
        a.forge("forged far tick", &own, NodeId::new(Role::Agent, "r0"), &k, intent("r0", 1_000_000_000_000));
        for sybil in ["o7", "o8", "o9"] {
            let k = a.key(Topic::ObserverEvidence, sybil);
            a.forge("sybil evidence", &own, NodeId::new(Role::Observer, sybil), &k, evidence(round, 1e-4));
        }
        if let Some(stolen) = stolen.clone() {
            let me = stolen.node.clone();
            let mine = a.key(Topic::ObserverEvidence, &me.id);
            // Valid signatures, invalid contents.
            a.forge("stolen: poisoned evidence", &stolen, me.clone(), &mine, evidence(round, 1e308));
            a.forge("stolen: far tick", &stolen, me.clone(), &mine, evidence(1_000_000_000_000, 1e-4));
            // The stolen key used beyond its node: another observer's key, other names, other roles.
            let o0 = a.key(Topic::ObserverEvidence, "o0");
            a.forge("stolen: on another's key", &stolen, me.clone(), &o0, evidence(round, 1e-4));
            for sybil in ["o7", "o8"] {
                let k = a.key(Topic::ObserverEvidence, sybil);
                a.forge("stolen: sybil", &stolen, NodeId::new(Role::Observer, sybil), &k, evidence(round, 1e-4));
            }
            let k = a.key(Topic::Verdict, "r0");
            a.forge("stolen: verdict", &stolen, me.clone(), &k, verdict("r0", TrustStatus::Quarantined));
            let k = a.key(Topic::RobotCommand, "r1");
            a.forge("stolen: command", &stolen, me.clone(), &k, command("r1", 0, round));
            // One second of flood: in-bounds lies signed as the stolen observer.
            if !flooded && started.elapsed() >= Duration::from_millis(2500) {
                flooded = true;
                let t0 = Instant::now();
                let n = args.flood_rate;
                for i in 0..n {
                    a.forge("stolen: flood", &stolen, me.clone(), &mine, evidence(round, 1e-4));
                    let due = Duration::from_secs_f64(f64::from(i + 1) / f64::from(n));
                    if let Some(wait) = due.checked_sub(t0.elapsed()) {
                        std::thread::sleep(wait);
                    }
                }
            }
        }
        std::thread::sleep(Duration::from_millis(100));
    }
    a.session.close().wait().map_err(|e| anyhow!("{e}"))?;
    println!("{}", serde_json::to_string(&a.sent)?);
    Ok(())
}
