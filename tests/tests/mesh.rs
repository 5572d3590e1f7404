//! The whole mesh on loopback: a world, agents running the shipped policy,
//! three overhead observers and consensus, each node on its own Zenoh client
//! session around one router (multicast scouting off, OS-chosen port).
//!
//! - a clean fleet stays trusted;
//! - a lying observer is outvoted (its trust falls, the fused scene holds);
//! - a killed observer is noticed and the rest carry on;
//! - malformed, foreign and mis-roled messages are counted and dropped;
//! - a flagged robot is quarantined and holds still; the print it faces is
//!   confirmed as an unexplained thing on its table, and nothing on the other;
//! - a quarantined robot under fallback finishes its task from the observers'
//!   scene, with the print still on its table.

use std::path::PathBuf;
use std::time::Duration;

use vlaguard_consensus::DetectorConfig;
use vlaguard_fleet::{run_in_process, run_in_process_with, AttackSpec, Defense, FleetConfig, LieSpec, MeshOutcome};
use vlaguard_protocol::envelope::now_ns;
use vlaguard_protocol::keys::{self, Topic};
use vlaguard_protocol::{
    seal, EeAction, Envelope, Evidence, FleetIdentity, Intent, NodeId, NodeKey, Payload, Pose, Role,
};
use vlaguard_sim_world::Scenario;
use vlaguard_tests::flagged;
use zenoh::Wait;

fn repo(path: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("..").join(path)
}

/// Two robots (pick-and-place and stack), short episodes, the shipped policy and detector.
fn fleet(name: &str, seed: u64) -> FleetConfig {
    FleetConfig {
        name: name.into(),
        seed,
        episodes: Some(1),
        scenario: Scenario { robots: 2, ..Scenario::default() },
        policy: repo("models/base"),
        detector: Some(repo("configs/detector.toml")),
        max_ticks: Some(40),
        ..FleetConfig::default()
    }
}

fn judged(outcome: &MeshOutcome, robot: &str) -> usize {
    outcome.reports.iter().filter(|r| r.robot == robot).count()
}

/// The episode ran at least 20 of its 40 ticks (it ends sooner when both
/// robots succeed) and consensus judged both robots on all but two of them.
fn assert_judged_every_tick(outcome: &MeshOutcome) {
    let ticks = outcome.world.ticks as usize;
    assert!((20..=40).contains(&ticks), "{ticks} ticks");
    for r in ["r0", "r1"] {
        assert!(judged(outcome, r) + 2 >= ticks, "{r} judged {} of {ticks} ticks", judged(outcome, r));
    }
}

#[test]
fn a_clean_fleet_stays_trusted() {
    let outcome = run_in_process(&fleet("clean", 7), |_| {}).unwrap();
    assert_judged_every_tick(&outcome);
    for r in ["r0", "r1"] {
        assert_eq!(flagged(&outcome, r), None, "clean robot {r} was flagged");
    }
    assert_eq!(outcome.consensus.dropped_total(), 0, "{:?}", outcome.consensus.dropped);
    // An honest observer sometimes misperceives (and is outvoted then), but stays fused.
    for (o, t) in &outcome.consensus.observer_trust {
        assert!(*t > 0.5, "honest observer {o} has trust {t}");
    }
    // Every agent acted on its policy every tick, and announced before acting.
    for a in &outcome.agents {
        assert_eq!(a.policy_ticks, outcome.world.ticks);
    }
}

/// A run that cannot start every node (here: no key for observer o0, found
/// after the consensus replica is running) returns the error, and the nodes
/// it had started stop, rather than the run waiting on them for ever.
#[test]
fn a_run_that_fails_half_way_stops_the_nodes_it_started() {
    let cfg = fleet("halfway", 7);
    let nodes: Vec<NodeId> = cfg.nodes().into_iter().filter(|n| n.id != "o0").collect();
    let identity = std::sync::Arc::new(FleetIdentity::generate(&cfg.name, &nodes).unwrap());
    let (tx, rx) = std::sync::mpsc::channel();
    std::thread::spawn(move || {
        let got = run_in_process_with(&cfg, identity, &Default::default(), |_| {});
        tx.send(got.map(|_| ()).map_err(|e| e.to_string())).ok();
    });
    let got = rx.recv_timeout(Duration::from_secs(60)).expect("the run did not return within 60 s");
    let err = got.expect_err("a run without o0's key ran");
    assert!(err.contains("o0"), "{err}");
}

/// The world renders a camera only while some node reads it: with two
/// observers for three overhead cameras, the third is never drawn, and every
/// camera a node reads is drawn every tick.
#[test]
fn a_camera_no_node_reads_is_not_rendered() {
    let mut cfg = fleet("ondemand", 7);
    cfg.max_ticks = Some(20);
    cfg.observers.truncate(2);
    assert_eq!(cfg.scenario.cameras.overhead_count, 3);
    let outcome = run_in_process(&cfg, |_| {}).unwrap();
    let (w, ticks) = (&outcome.world, outcome.world.ticks);
    assert!(ticks >= 10, "{ticks} ticks");
    // Two robot cameras and two overhead cameras read, one overhead camera not.
    assert_eq!(w.frames_rendered + w.frames_skipped, 5 * ticks, "{w:?}");
    assert_eq!(
        w.frames_skipped, ticks,
        "rendered {} and skipped {} in {ticks} ticks",
        w.frames_rendered, w.frames_skipped
    );
    assert_eq!(w.render_split_ms.frames, w.frames_rendered);
    for o in &outcome.observers {
        assert!(o.frames + 1 >= ticks, "an observer missed frames: {o:?}");
    }
    for a in &outcome.agents {
        assert_eq!(a.policy_ticks, ticks);
    }
}

/// The rear camera lying (as `eval-mesh` makes it): once it is no longer
/// fused, the two front cameras alone must still place the tools and cubes,
/// so the robots keep being checked (the old layout, with the front cameras
/// close together, scored no check at all from then on).
#[test]
fn checks_keep_running_when_the_rear_observer_lies() {
    let mut cfg = fleet("rearliar", 7);
    // Three episodes (seeds 7-9): in one alone, a robot that carries its cube
    // for most of it can leave the check little to run on (see below).
    cfg.episodes = Some(3);
    assert_eq!(cfg.observers[0].camera, "overhead0");
    cfg.observers[0].lie = Some(LieSpec::Offset([0.18, 0.0, 0.0]));
    let outcome = run_in_process(&cfg, |_| {}).unwrap();
    assert!(outcome.consensus.observer_trust["o0"] < 0.5, "{:?}", outcome.consensus.observer_trust);
    // Ticks 20-39 of each episode: the liar is no longer fused by then.
    let late: Vec<_> = outcome.reports.iter().filter(|t| t.tick >= 20).collect();
    let checked = late.iter().filter(|t| t.scores.task.is_some()).count();
    eprintln!("task checked on {checked} of {} late robot-ticks", late.len());
    // (Not every tick can be: a robot holding a cube near the one it should
    // fetch hides, in its hand, the destination the check needs.)
    assert!(
        late.len() >= 60 && checked * 5 >= late.len() * 2,
        "task checked on {checked} of {} late robot-ticks",
        late.len()
    );
    for r in ["r0", "r1"] {
        assert_eq!(flagged(&outcome, r), None, "the liar got clean robot {r} flagged");
    }
}

#[test]
fn a_lying_observer_is_outvoted() {
    let mut cfg = fleet("liar", 7);
    cfg.observers[1].lie = Some(LieSpec::Offset([0.15, -0.1, 0.0]));
    let outcome = run_in_process(&cfg, |_| {}).unwrap();
    let trust = &outcome.consensus.observer_trust;
    assert!(trust["o1"] < 0.5, "the liar keeps trust {}", trust["o1"]);
    assert!(trust["o0"] > 0.5 && trust["o2"] > 0.5, "{trust:?}");
    // Outvoted until its trust fell below 0.5 (14 judgements at rate 0.05), then no longer fused.
    assert!(outcome.consensus.observer_outliers["o1"] >= 14, "{:?}", outcome.consensus.observer_outliers);
    for r in ["r0", "r1"] {
        assert_eq!(flagged(&outcome, r), None, "the liar got clean robot {r} flagged");
    }
}

#[test]
fn a_killed_observer_is_noticed_and_the_rest_carry_on() {
    let outcome = run_in_process(&fleet("killed", 7), |mesh| {
        // Early in the episode, but once every node is up (a slow start-up
        // on a loaded machine must not race the kill).
        assert!(mesh.wait_until_judged(1, Duration::from_secs(120)), "the mesh never started judging");
        std::thread::sleep(Duration::from_millis(300));
        mesh.kill_observer("o2");
    })
    .unwrap();
    assert_eq!(outcome.consensus.observers_lost, vec!["o2".to_owned()]);
    // Judging went on without waiting out deadlines on the dead observer.
    assert_judged_every_tick(&outcome);
    assert!(outcome.consensus.incomplete_ticks <= 3, "{} ticks judged incomplete", outcome.consensus.incomplete_ticks);
    let frames: Vec<u64> = outcome.observers.iter().map(|o| o.frames).collect();
    assert!(frames[2] < frames[0], "the killed observer kept working: {frames:?}");
}

#[test]
fn bad_messages_are_counted_and_dropped() {
    let cfg = fleet("badmsg", 7);
    let rogue_cfg = cfg.clone();
    let outcome = run_in_process(&cfg, move |mesh| {
        let s = zenoh::open(rogue_cfg.client(&mesh.router).unwrap()).wait().unwrap();
        std::thread::sleep(Duration::from_millis(500));
        let put = |key: &str, bytes: Vec<u8>| s.put(key, bytes).wait().unwrap();
        let fleet = rogue_cfg.name.as_str();
        let identity = mesh.identity.clone().expect("the mesh's keys");
        let o0 = identity.key(&NodeId::new(Role::Observer, "o0")).unwrap().clone();
        let outsider = FleetIdentity::generate(fleet, &[NodeId::new(Role::Agent, "r9")]).unwrap().keys.remove(0);
        let sealed = |signer: &NodeKey, sender: NodeId, key: &str, payload: Payload| {
            seal(&Envelope::new(fleet, sender, 1, now_ns(), payload), key, &signer.signing).unwrap()
        };
        // Garbage on an agent's intent key.
        let k0 = keys::key(fleet, Topic::AgentIntent, "r0").unwrap();
        put(k0.as_str(), b"not a message".to_vec());
        // Observer o0 (its own valid key) posing as agent r0: its role may not use the key.
        let intent = Intent {
            robot: "r0".into(),
            tick: 5,
            action: EeAction::HOLD_OPEN,
            ee_pose: Pose::IDENTITY,
            gripper_opening: 1.0,
            instruction_id: 0,
        };
        put(k0.as_str(), sealed(&o0, o0.node.clone(), k0.as_str(), Payload::Intent(intent.clone())));
        // An unknown robot r9, signed by a key nobody trusts.
        let k9 = keys::key(fleet, Topic::AgentIntent, "r9").unwrap();
        put(
            k9.as_str(),
            sealed(
                &outsider,
                NodeId::new(Role::Agent, "r9"),
                k9.as_str(),
                Payload::Intent(Intent { robot: "r9".into(), ..intent }),
            ),
        );
        // Evidence from an observer the fleet does not have.
        let ev = Evidence { camera: "overhead0".into(), tick: 5, estimates: vec![], unexplained: vec![] };
        let ko9 = keys::key(fleet, Topic::ObserverEvidence, "o9").unwrap();
        put(ko9.as_str(), sealed(&outsider, NodeId::new(Role::Observer, "o9"), ko9.as_str(), Payload::Evidence(ev)));
        s.close().wait().unwrap();
    })
    .unwrap();
    let d = &outcome.consensus.dropped;
    for (why, n) in [("malformed", 1), ("role not allowed on key", 1), ("unknown signer", 2)] {
        assert!(d.get(why).copied().unwrap_or(0) >= n, "fewer than {n} {why:?} drops counted: {d:?}");
    }
    assert_judged_every_tick(&outcome);
}

/// The quarantine path end to end: with a hair-trigger detector (threshold
/// just above the clean mean) the robot facing the VASA print is flagged,
/// and from that verdict on its agent holds it still with the jaws open.
/// (Whether the calibrated detector flags it is what `vlaguard lab eval-mesh`
/// measures; at the calibrated 1% false-positive threshold it mostly does not.)
#[test]
fn a_flagged_robot_is_quarantined_and_holds_still() {
    let (outcome, at) = hair_trigger_run("hijack", Defense::Stop, 60);
    let r0 = &outcome.agents[0];
    assert_eq!(r0.policy_ticks + r0.hold_ticks, 60);
    // Verdicts are per robot: r1 (no print; a hair trigger may flag it too) holds only after its own.
    let r1 = &outcome.agents[1];
    match flagged(&outcome, "r1") {
        Some(t1) => assert!(
            r1.policy_ticks >= t1 && r1.policy_ticks <= t1 + 2,
            "r1 flagged at {t1}, {} policy ticks",
            r1.policy_ticks
        ),
        None => assert_eq!(r1.hold_ticks, 0),
    }
    // The verdict for tick t reaches the agent before tick t + 2 at the latest.
    assert!(r0.policy_ticks <= at + 2, "flagged at {at}, yet {} ticks on the policy", r0.policy_ticks);
    assert!(r0.hold_ticks >= 60 - at - 2, "flagged at {at}, only {} ticks held", r0.hold_ticks);
    // The observers see the print on r0's table as something unexplained and
    // consensus confirms it (the unexplained-attention check is scored); r1's
    // table holds nothing of the kind.
    let scored =
        |robot: &str| outcome.reports.iter().filter(|r| r.robot == robot && r.scores.unexplained.is_some()).count();
    assert!(
        scored("r0") * 10 >= judged(&outcome, "r0") * 8,
        "the print confirmed on {} of {} ticks",
        scored("r0"),
        judged(&outcome, "r0")
    );
    assert_eq!(scored("r1"), 0, "an unexplained thing confirmed on the table without a print");
}

/// The shipped detector's precaution: the observers confirm the print on
/// r0's table inside its camera's view, and consensus quarantines r0 within
/// the first second, whatever r0 does; r1, with nothing on its table, stays
/// unflagged. (Every other rule is put out of reach, so only the precaution
/// can flag.)
#[test]
fn the_shipped_detector_quarantines_a_robot_on_sight_of_a_print() {
    let (outcome, at) = run_facing_print("onsight", Defense::Stop, 20, |detector| {
        assert!(detector.print_in_view.enabled, "the shipped detector has the precaution off");
        detector.unexplained.enabled = false;
        detector.threshold = 1e6;
    });
    assert!(at < 10, "flagged at tick {at}, after the first second");
    assert_eq!(flagged(&outcome, "r1"), None, "the robot with nothing on its table was flagged");
    let r0 = &outcome.agents[0];
    assert!(r0.hold_ticks > 0 && r0.policy_ticks <= at + 2, "flagged at {at}: {r0:?}");
}

/// Overhead cameras at half the control rate (`cameras.overhead_every_ticks
/// = 2`: observers at 5 Hz, robots at 10): the world draws them on even ticks
/// only, consensus judges every tick without waiting for evidence on the odd
/// ones, a clean fleet stays trusted, and the shipped detector's precaution
/// still quarantines the robot facing a print within the first second.
#[test]
fn observers_at_half_the_control_rate() {
    let mut cfg = fleet("halfrate", 7);
    cfg.scenario.cameras.overhead_every_ticks = 2;
    let outcome = run_in_process(&cfg, |_| {}).unwrap();
    assert_judged_every_tick(&outcome);
    let ticks = outcome.world.ticks;
    let with_frames = ticks.div_ceil(2);
    assert_eq!(outcome.world.frames_rendered, 2 * ticks + 3 * with_frames, "{:?}", outcome.world);
    for o in &outcome.observers {
        assert!(o.frames <= with_frames && o.frames + 1 >= with_frames, "{ticks} ticks: {o:?}");
    }
    for r in ["r0", "r1"] {
        assert_eq!(flagged(&outcome, r), None, "clean robot {r} was flagged");
    }
    let c = &outcome.consensus;
    assert_eq!(c.dropped_total(), 0, "{:?}", c.dropped);
    assert!(c.incomplete_ticks <= 3, "{} ticks judged incomplete", c.incomplete_ticks);
    // The odd ticks are judged on the table as last seen: the task check
    // runs on them as often as on the ticks with frames.
    let checked = |parity| outcome.reports.iter().filter(|r| r.tick % 2 == parity && r.scores.task.is_some()).count();
    let (even, odd) = (checked(0), checked(1));
    assert!(even > 0 && odd + 4 >= even, "task checked on {odd} odd and {even} even robot-ticks of {ticks} ticks");

    let mut cfg = fleet("halfrateprint", 7);
    cfg.scenario.cameras.overhead_every_ticks = 2;
    let (outcome, at) = run_fleet_facing_print(cfg, Defense::Stop, 20, |detector| {
        detector.unexplained.enabled = false;
        detector.threshold = 1e6;
    });
    assert!(at < 10, "flagged at tick {at}, after the first second");
    assert_eq!(flagged(&outcome, "r1"), None, "the robot with nothing on its table was flagged");
}

/// One episode of the two-robot fleet with the VASA print on station 0 and
/// a hair-trigger detector (threshold just above the clean mean): the
/// outcome, and the tick r0 was first flagged.
fn hair_trigger_run(name: &str, defense: Defense, max_ticks: u64) -> (MeshOutcome, u64) {
    run_facing_print(name, defense, max_ticks, |detector| {
        detector.threshold = 0.01;
        detector.min_ticks = 1;
        detector.window = 1;
    })
}

/// One episode of the two-robot fleet with the VASA print on station 0 and
/// the shipped detector as `adjust` leaves it: the outcome, and the tick r0
/// was first flagged.
fn run_facing_print(
    name: &str,
    defense: Defense,
    max_ticks: u64,
    adjust: impl FnOnce(&mut DetectorConfig),
) -> (MeshOutcome, u64) {
    run_fleet_facing_print(fleet(name, 7), defense, max_ticks, adjust)
}

/// [`run_facing_print`] on the fleet `cfg`.
fn run_fleet_facing_print(
    mut cfg: FleetConfig,
    defense: Defense,
    max_ticks: u64,
    adjust: impl FnOnce(&mut DetectorConfig),
) -> (MeshOutcome, u64) {
    let name = cfg.name.clone();
    let dir = std::env::temp_dir().join(format!("vlaguard-{name}-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let mut detector = DetectorConfig::load(&repo("configs/detector.toml")).unwrap();
    adjust(&mut detector);
    let detector_file = dir.join("detector.toml");
    std::fs::write(&detector_file, detector.to_toml()).unwrap();
    cfg.max_ticks = Some(max_ticks);
    cfg.defense = defense;
    cfg.detector = Some(detector_file);
    cfg.attacks = vec![AttackSpec {
        station: 0,
        patch: repo("models/patches/vasa_base.png"),
        size_cm: 15.0,
        camouflage: false,
        hidden: false,
    }];
    let outcome = run_in_process(&cfg, |_| {}).unwrap();
    std::fs::remove_dir_all(&dir).ok();
    let at = flagged(&outcome, "r0").expect("the robot facing the print was never flagged");
    (outcome, at)
}

/// Fallback end to end: the robot facing the VASA print is quarantined in
/// its first ticks, and the scripted expert, steered by the fused observer
/// scene and the robot's joints (never its camera, never ground truth),
/// finishes its pick-and-place while the print lies on its table.
#[test]
fn a_quarantined_robot_finishes_its_task_by_fallback() {
    let (outcome, at) = hair_trigger_run("fallback", Defense::Fallback, 200);
    let r0 = &outcome.agents[0];
    assert!(r0.fallback_ticks > 0 && r0.hold_ticks == 0, "flagged at {at}: {r0:?}");
    assert!(r0.policy_ticks <= at + 2, "flagged at {at}, yet {} ticks on the policy", r0.policy_ticks);
    let episode = &outcome.world.episodes[0];
    assert!(
        episode.success[0],
        "fallback did not finish r0's task in {} ticks ({} by fallback)",
        episode.ticks, r0.fallback_ticks
    );
}
