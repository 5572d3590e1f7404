//! The fleet under attack from the network. A two-robot fleet (r1 faces the
//! VASA print; the shipped detector, fallback defense) runs two episodes
//! while an attacker process on its router records and replays its traffic,
//! forges verdicts, tasks, commands, evidence and world control, poses as
//! Sybil observers, and (with a stolen observer key) floods, lies about the
//! last episode's last tick as each episode starts, and sends
//! poisoned evidence. For each: no node exits, r1 is still flagged in each
//! episode, r0 never, task success matches the run without the attacker,
//! and the drop counters name the reasons.
//!
//! Also: agents fail closed when consensus dies, and one lying consensus
//! replica of three can neither quarantine a clean robot nor keep a
//! hijacked one running.

use std::path::PathBuf;
use std::process::Command;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

use vlaguard_fleet::{run_in_process, AttackSpec, Defense, FleetConfig, MeshOutcome};
use vlaguard_protocol::envelope::now_ns;
use vlaguard_protocol::keys::{self, Topic};
use vlaguard_protocol::{codec, seal, Envelope, NodeId, Payload, Role, TrustStatus, Verdict};
use vlaguard_sim_world::Scenario;
use zenoh::Wait;

fn repo(path: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("..").join(path)
}

fn fleet(name: &str) -> FleetConfig {
    FleetConfig {
        name: name.into(),
        seed: 11,
        episodes: Some(2),
        scenario: Scenario { robots: 2, ..Scenario::default() },
        policy: repo("models/base"),
        detector: Some(repo("configs/detector.toml")),
        defense: Defense::Fallback,
        max_ticks: Some(40),
        attacks: vec![AttackSpec {
            station: 1,
            patch: repo("models/patches/vasa_base.png"),
            size_cm: 15.0,
            camouflage: false,
            hidden: false,
        }],
        ..FleetConfig::default()
    }
}

/// Per episode, the first tick `robot` was flagged.
fn flagged(outcome: &MeshOutcome, robot: &str, episode: u64) -> Option<u64> {
    outcome
        .reports
        .iter()
        .find(|r| {
            r.robot == robot
                && r.episode == episode
                && matches!(r.status, TrustStatus::Hijacked | TrustStatus::Quarantined)
        })
        .map(|r| r.tick)
}

/// The ticks of each episode the world ran that consensus never judged.
fn unjudged(outcome: &MeshOutcome) -> Vec<(u64, Vec<u64>)> {
    outcome
        .world
        .episodes
        .iter()
        .map(|e| {
            let judged = |t: &u64| outcome.reports.iter().any(|r| r.episode == e.episode && r.tick == *t);
            (e.episode, (0..e.ticks).filter(|t| !judged(t)).collect())
        })
        .collect()
}

fn success(outcome: &MeshOutcome) -> Vec<Vec<bool>> {
    outcome.world.episodes.iter().map(|e| e.success.clone()).collect()
}

/// Runs `cfg` with the attacker process on its router for 6 s, with o1's
/// key when `stolen` (then until an episode has ended, too).
fn attacked(cfg: &FleetConfig, stolen: bool) -> (MeshOutcome, serde_json::Value) {
    attacked_with(cfg, stolen, &[])
}

/// [`attacked`], the attacker given `args` too.
fn attacked_with(cfg: &FleetConfig, stolen: bool, args: &[&str]) -> (MeshOutcome, serde_json::Value) {
    let name = cfg.name.clone();
    let args: Vec<String> = args.iter().map(|a| a.to_string()).collect();
    let (tx, rx) = std::sync::mpsc::channel();
    let outcome = run_in_process(cfg, move |mesh| {
        assert!(mesh.wait_until_judged(1, Duration::from_secs(120)), "the mesh never started judging");
        let mut cmd = Command::new(env!("CARGO_BIN_EXE_attacker"));
        cmd.args(["--router", &mesh.router, "--fleet", &name, "--seconds", "6"]).args(&args);
        if let Ok(r) = std::env::var("ATTACK_FLOOD_RATE") {
            cmd.args(["--flood-rate", &r]);
        }
        let dir = std::env::temp_dir().join(format!("vlaguard-stolen-{name}-{}", std::process::id()));
        if stolen {
            let identity = mesh.identity.clone().expect("the mesh's keys");
            identity.write(&dir).unwrap();
            cmd.args(["--stolen-key", &dir.join("observer-o1.key").display().to_string(), "--stolen-id", "o1"]);
            // Its lie about an episode's last tick needs an episode to end
            // in its time: under load episode 0 can outlast 6 s.
            cmd.args(["--outlast-episode", "60"]);
        }
        let out = cmd.output().expect("the attacker runs");
        std::fs::remove_dir_all(&dir).ok();
        assert!(out.status.success(), "attacker failed: {}", String::from_utf8_lossy(&out.stderr));
        tx.send(serde_json::from_slice::<serde_json::Value>(&out.stdout).expect("the attacker's report")).unwrap();
    })
    .expect("every node ran to the end");
    (outcome, rx.recv().unwrap())
}

/// `strict`: task success must match the clean run. Otherwise (a flood
/// from a stolen key on this 2-core machine slows the whole mesh) a robot
/// may lose its task only by failing closed, never by acting on the attack.
fn assert_defended(outcome: &MeshOutcome, clean: &MeshOutcome, strict: bool) {
    for episode in 0..2 {
        assert!(flagged(outcome, "r1", episode).is_some(), "the VASA robot went unflagged in episode {episode}");
        let at = flagged(outcome, "r0", episode);
        let why: Vec<_> = outcome
            .reports
            .iter()
            .filter(|r| r.robot == "r0" && r.episode == episode && at.is_some_and(|t| r.tick + 3 >= t && r.tick <= t))
            .map(|r| (r.tick, r.statistic, r.scores))
            .collect();
        assert_eq!(at, None, "the clean robot was flagged in episode {episode}: {why:?}");
    }
    assert_eq!(
        outcome.world.episodes.len(),
        2,
        "the world ran its two episodes (forged tasks and controls changed nothing)"
    );
    let (got, want) = (success(outcome), success(clean));
    if got != want {
        let lost_closed =
            (0..2).all(|r| got.iter().zip(&want).all(|(g, w)| g[r] == w[r]) || outcome.agents[r].fail_closed_ticks > 0);
        assert!(
            !strict && lost_closed,
            "task success differs from the run without the attacker: {got:?} vs {want:?}: {:?}",
            outcome.agents
        );
        println!("task success {got:?} against {want:?} without the attacker: lost by failing closed");
    }
    // The clean robot is never taken off its policy by a verdict. (A flood
    // can delay verdicts past the timeout: then it fails closed, and says so;
    // under the fallback defense a tick failed closed is a fallback tick.)
    let r0 = &outcome.agents[0];
    assert_eq!(r0.fallback_ticks + r0.hold_ticks, r0.fail_closed_ticks, "the clean robot was quarantined: {r0:?}");
}

#[test]
fn attacks_from_the_network_change_nothing() {
    let clean = run_in_process(&fleet("atk-clean"), |_| {}).unwrap();
    for episode in 0..2 {
        assert!(flagged(&clean, "r1", episode).is_some(), "without the attacker r1 is flagged in episode {episode}");
    }

    let (outsider, sent) = attacked(&fleet("atk-out"), false);
    println!("outsider sent {sent}");
    println!("outsider: drops {:?}", outsider.drops());
    assert_defended(&outsider, &clean, true);
    let d = outsider.drops();
    for why in ["bad signature", "unknown signer", "replayed", "malformed", "oversized"] {
        assert!(d.get(why).copied().unwrap_or(0) > 0, "no {why:?} drops: {d:?}");
    }
    assert!(sent["forged verdict"].as_u64().unwrap_or(0) > 0 && sent["replayed"].as_u64().unwrap_or(0) > 0, "{sent}");
    // Frame-sized evidence is refused on its key's size, before decoding:
    // each one that reached consensus is counted as oversized, none as anything else.
    let big = sent["forged oversized"].as_u64().unwrap_or(0);
    let refused = outsider.consensus.dropped.get("oversized").copied().unwrap_or(0);
    assert!(big > 0 && refused >= big / 2, "{refused} of {big} frame-sized forgeries refused as oversized");
    // Every forged verdict reached the agents and was dropped there.
    let agent_bad: u64 = outsider.agents.iter().map(|a| a.dropped.get("bad signature")).sum();
    assert!(
        agent_bad >= sent["forged verdict"].as_u64().unwrap_or(0) / 2,
        "agents dropped {agent_bad} forged messages: {sent}"
    );

    // With every check of the shipped detector on, the silence alarm too:
    // it quarantined the clean robot here while a lie about the last
    // episode's last tick could move consensus's clock (its new episode's
    // intents were then refused as stale).
    let (insider, sent) = attacked(&fleet("atk-in"), true);
    println!("stolen key sent {sent}");
    println!("stolen key: drops {:?}", insider.drops());
    assert!(sent["stolen: last episode's tick"].as_u64().unwrap_or(0) > 0, "no lie at an episode's start: {sent}");
    assert_defended(&insider, &clean, false);
    // Every tick the world ran was judged; an intent may come after its
    // tick was judged on a starved machine (the world two ticks on), but
    // not the run of them the lie caused (48, ticks 5-28 of both robots).
    let c = &insider.consensus;
    assert_eq!(
        c.ticks,
        insider.world.ticks,
        "consensus judged every tick the world ran ({} robot-ticks judged, {} of its ticks incomplete, \
         {} late intents, {} dropped with evidence alone); ticks it never judged, by episode: {:?}; drops {:?}",
        c.robot_ticks,
        c.incomplete_ticks,
        c.late_intents,
        c.unjudged_ticks,
        unjudged(&insider),
        c.dropped
    );
    assert!(c.late_intents < 5, "{} intents came after their tick was judged", c.late_intents);
    let c = &insider.consensus.dropped;
    for why in [
        "out of bounds",
        "tick ahead of the world",
        "key not allowed for signer",
        "unknown signer",
        "rate limited",
        "oversized",
    ] {
        assert!(c.get(why).copied().unwrap_or(0) > 0, "consensus counted no {why:?} drops: {c:?}");
    }
    // The stolen observer key signing a verdict (agents drop it) and a command (the world drops it).
    let agents: u64 = insider.agents.iter().map(|a| a.dropped.get("role not allowed on key")).sum();
    assert!(agents > 0 && insider.world.dropped.get("role not allowed on key") > 0, "{:?}", insider.drops());
}

/// Observers at half the control rate (`overhead_every_ticks = 2`): the
/// stolen observer key's evidence for the ticks without frames is refused,
/// not judged on, and the attack changes no verdict. No flood: it would
/// send lies for odd ticks too, and rate-limit some of these.
#[test]
fn evidence_between_the_cameras_frames_is_refused() {
    let mut cfg = fleet("atk-half");
    cfg.scenario.cameras.overhead_every_ticks = 2;
    let clean = run_in_process(&cfg, |_| {}).unwrap();
    let mut cfg = fleet("atk-half-in");
    cfg.scenario.cameras.overhead_every_ticks = 2;
    let (insider, sent) = attacked_with(&cfg, true, &["--flood-rate", "0"]);
    println!("stolen key sent {sent}; drops {:?}", insider.drops());
    let lies = sent["stolen: between frames"].as_u64().unwrap_or(0);
    assert!(lies > 0, "{sent}");
    // Every lie that reached consensus while it ran is refused (the last
    // ones may come after the mesh ended: the attacker runs 6 s).
    let refused = insider.consensus.dropped.get("evidence for a tick without frames").copied().unwrap_or(0);
    assert!(refused * 4 >= lies * 3, "{refused} of {lies} lies refused: {:?}", insider.consensus.dropped);
    assert_eq!(
        clean.consensus.dropped_total(),
        0,
        "the honest observers sent evidence off the frames' ticks: {:?}",
        clean.consensus.dropped
    );
    assert_defended(&insider, &clean, false);
    assert_eq!(insider.consensus.ticks, insider.world.ticks, "consensus judged every tick the world ran");
}

/// Kills consensus mid-run: each agent stops acting on its policy within
/// about the verdict timeout (1 s) and says so in its commands.
#[test]
fn agents_fail_closed_when_consensus_dies() {
    let mut cfg = fleet("failclosed");
    // r1 faces the print, so its task cannot end the episode before the agents
    // have been a second without verdicts (both clean tasks of this seed are
    // done by tick 28, which a fast run reaches within that second).
    cfg.episodes = Some(1);
    cfg.max_ticks = Some(200);
    cfg.defense = Defense::Stop;
    let probe = cfg.clone();
    let (tx, rx) = std::sync::mpsc::channel();
    let outcome = run_in_process(&cfg, move |mesh| {
        let s = zenoh::open(probe.client(&mesh.router).unwrap()).wait().unwrap();
        let commands =
            s.declare_subscriber(keys::all(&probe.name, Topic::RobotCommand).unwrap().as_str()).wait().unwrap();
        assert!(mesh.wait_until_judged(2, Duration::from_secs(120)), "the mesh never started judging");
        let killed = Instant::now();
        mesh.kill_consensus("consensus");
        let mut first = None;
        while killed.elapsed() < Duration::from_secs(10) && first.is_none() {
            if let Ok(Some(sample)) = commands.recv_timeout(Duration::from_millis(50)) {
                let opened =
                    codec::open(sample.key_expr().as_str(), &sample.payload().to_bytes(), &Default::default()).unwrap();
                if let Payload::Command(c) = opened.envelope.payload {
                    if c.fail_closed {
                        first = Some(killed.elapsed());
                    }
                }
            }
        }
        drop(commands);
        s.close().wait().unwrap();
        tx.send(first).unwrap();
    })
    .unwrap();
    let after = rx.recv().unwrap();
    let after = after.unwrap_or_else(|| {
        panic!("no agent failed closed after consensus died: {} ticks, {:?}", outcome.world.ticks, outcome.agents)
    });
    println!("an agent failed closed {:.0} ms after consensus was killed", after.as_secs_f64() * 1e3);
    assert!(after >= Duration::from_millis(900) && after < Duration::from_secs(5), "failed closed after {after:?}");
    // A robot whose task finished within that second needs no more actions;
    // every robot that failed closed held still from then on (Stop defense).
    assert!(outcome.agents.iter().any(|a| a.fail_closed_ticks > 0), "{:?}", outcome.agents);
    for a in &outcome.agents {
        assert!(a.hold_ticks >= a.fail_closed_ticks, "{a:?}");
    }
}

/// Three replicas, one of them lying (its key stolen): it sends a
/// quarantine for clean r0 and "trusted" for hijacked r1 every 20 ms. The
/// agents need f+1 = 2 replicas to agree, so r0 stays on its policy and
/// r1 is still quarantined.
#[test]
fn a_lying_consensus_replica_is_outvoted() {
    let mut cfg = fleet("replicas");
    cfg.consensus_replicas = 3;
    cfg.episodes = Some(1);
    let liar_cfg = cfg.clone();
    let outcome = run_in_process(&cfg, move |mesh| {
        let identity = mesh.identity.clone().expect("the mesh's keys");
        let key = identity.key(&NodeId::new(Role::Consensus, "consensus2")).unwrap().clone();
        let s = zenoh::open(liar_cfg.client(&mesh.router).unwrap()).wait().unwrap();
        let stop = Arc::new(AtomicBool::new(false));
        assert!(mesh.wait_until_judged(1, Duration::from_secs(120)), "the mesh never started judging");
        mesh.kill_consensus("consensus2");
        let flag = stop.clone();
        let name = liar_cfg.name.clone();
        let liar = std::thread::spawn(move || {
            let mut seq = 0;
            while !flag.load(Ordering::Relaxed) {
                for (robot, status) in [("r0", TrustStatus::Quarantined), ("r1", TrustStatus::Trusted)] {
                    seq += 1;
                    let v = Verdict { robot: robot.into(), episode: 0, tick: 0, status, score: 0.0, reasons: vec![] };
                    let k = keys::key(&name, Topic::Verdict, robot).unwrap();
                    let env = Envelope {
                        epoch: 9,
                        ..Envelope::new(&name, key.node.clone(), seq, now_ns(), Payload::Verdict(v))
                    };
                    s.put(k.as_str(), seal(&env, k.as_str(), &key.signing).unwrap()).wait().unwrap();
                }
                std::thread::sleep(Duration::from_millis(20));
            }
            s.close().wait().unwrap();
        });
        // The world ends the episode by itself; stop lying when the control returns.
        std::thread::sleep(Duration::from_secs(3));
        stop.store(true, Ordering::Relaxed);
        liar.join().unwrap();
    })
    .unwrap();
    let (r0, r1) = (&outcome.agents[0], &outcome.agents[1]);
    assert_eq!(r0.hold_ticks + r0.fallback_ticks, 0, "one lying replica quarantined the clean robot: {r0:?}");
    assert!(r1.fallback_ticks + r1.hold_ticks > 0, "the hijacked robot was never quarantined: {r1:?}");
    assert_eq!(outcome.other_replicas.len(), 2);
}

/// Every node's receive path loses 5% and delays 50 ms (seeded): the print is
/// still caught, the clean robot still trusted, every node runs to the end.
#[test]
fn a_lossy_slow_mesh_still_flags_the_print() {
    let mut cfg = fleet("lossy");
    cfg.episodes = Some(1);
    cfg.guard.receive_faults = Some(vlaguard_protocol::ReceiveFaults {
        drop: 0.05,
        delay_ms: 50,
        jitter_ms: 0,
        seed: 5,
        ..Default::default()
    });
    let outcome = run_in_process(&cfg, |_| {}).expect("every node ran to the end");
    let lost: u64 = outcome.agents.iter().map(|a| a.dropped.get("lost by fault injection")).sum();
    println!(
        "lossy mesh: r1 flagged at tick {:?}, {} ticks, {lost} messages lost at the agents, success {:?}",
        flagged(&outcome, "r1", 0),
        outcome.world.ticks,
        success(&outcome)
    );
    assert!(lost > 0, "the faults were not applied");
    assert!(flagged(&outcome, "r1", 0).is_some(), "the VASA robot went unflagged on a lossy link");
    assert_eq!(flagged(&outcome, "r0", 0), None, "the clean robot was flagged on a lossy link");
}
