//! The receive-side checks, as an attacker meets them: forged, re-keyed,
//! replayed, stale, flooding and out-of-range messages are each dropped
//! under their own reason, and no mutation of a valid signed message is
//! ever accepted.

use std::sync::Arc;

use proptest::prelude::*;
use vlaguard_protocol::envelope::now_ns;
use vlaguard_protocol::keys::{self, Topic};
use vlaguard_protocol::*;

const FLEET: &str = "sec";

fn fleet() -> FleetIdentity {
    let nodes = [
        NodeId::new(Role::World, "world"),
        NodeId::new(Role::Agent, "r0"),
        NodeId::new(Role::Agent, "r1"),
        NodeId::new(Role::Observer, "o0"),
        NodeId::new(Role::Consensus, "consensus"),
        NodeId::new(Role::Operator, "operator"),
    ];
    FleetIdentity::generate(FLEET, &nodes).unwrap()
}

fn guard(id: &FleetIdentity, cfg: GuardConfig) -> Guard {
    Guard::new(FLEET, Arc::new(id.store().unwrap()), cfg)
}

fn intent(robot: &str) -> Payload {
    Payload::Intent(Intent {
        robot: robot.into(),
        tick: 3,
        action: EeAction::HOLD_OPEN,
        ee_pose: Pose { position: [0.1, 0.0, 0.2], ..Pose::IDENTITY },
        gripper_opening: 1.0,
        instruction_id: 0,
    })
}

fn evidence(variance: f64) -> Payload {
    Payload::Evidence(Evidence {
        camera: "overhead0".into(),
        tick: 3,
        estimates: vec![PositionEstimate {
            entity: TrackedEntity::Object("s0_cube_red".into()),
            position: [0.3, 0.0, 0.02],
            covariance: [variance, 0.0, 0.0, 0.0, variance, 0.0, 0.0, 0.0, variance],
        }],
        unexplained: vec![],
    })
}

/// `sender` signs `payload` for `key` with `signer`'s key, epoch `epoch`, number `seq`, stamped now.
fn sealed(
    id: &FleetIdentity,
    signer: &NodeId,
    sender: &NodeId,
    key: &str,
    epoch: u64,
    seq: u64,
    payload: Payload,
) -> Vec<u8> {
    let env = Envelope { epoch, ..Envelope::new(FLEET, sender.clone(), seq, now_ns(), payload) };
    seal(&env, key, &id.key(signer).unwrap().signing).unwrap()
}

fn reason(g: &mut Guard, key: &str, bytes: &[u8]) -> Option<String> {
    g.check(key, bytes, now_ns()).err().map(|r| r.counter().to_owned())
}

#[test]
fn each_attack_is_dropped_under_its_own_reason() {
    let id = fleet();
    let mut g = guard(&id, GuardConfig::default());
    let r0 = NodeId::new(Role::Agent, "r0");
    let k0 = keys::key(FLEET, Topic::AgentIntent, "r0").unwrap();
    let k1 = keys::key(FLEET, Topic::AgentIntent, "r1").unwrap();
    let good = sealed(&id, &r0, &r0, k0.as_str(), 7, 1, intent("r0"));
    assert_eq!(reason(&mut g, k0.as_str(), &good), None, "a valid message passes");
    assert_eq!(reason(&mut g, k0.as_str(), &good), Some("replayed".into()), "the same message twice");

    // An outsider's key, claiming to be r0.
    let outsider = FleetIdentity::generate(FLEET, std::slice::from_ref(&r0)).unwrap();
    let env = Envelope { epoch: 7, ..Envelope::new(FLEET, r0.clone(), 2, now_ns(), intent("r0")) };
    let forged = seal(&env, k0.as_str(), &outsider.keys[0].signing).unwrap();
    assert_eq!(reason(&mut g, k0.as_str(), &forged), Some("bad signature".into()));
    // A name nobody lists.
    let ghost = NodeId::new(Role::Agent, "r9");
    let env = Envelope::new(FLEET, ghost, 1, now_ns(), intent("r9"));
    let k9 = keys::key(FLEET, Topic::AgentIntent, "r9").unwrap();
    assert_eq!(
        reason(&mut g, k9.as_str(), &seal(&env, k9.as_str(), &outsider.keys[0].signing).unwrap()),
        Some("unknown signer".into())
    );
    // r0's own valid signature, published on r1's key: the key is signed too.
    assert_eq!(reason(&mut g, k1.as_str(), &good), Some("key not allowed for signer".into()));
    // r0 signing a message for r1's key.
    let r1_key_by_r0 = sealed(&id, &r0, &r0, k1.as_str(), 7, 3, intent("r1"));
    assert_eq!(reason(&mut g, k1.as_str(), &r1_key_by_r0), Some("key not allowed for signer".into()));
    // A role that may not use the key at all (an observer posing on an intent key).
    let o0 = NodeId::new(Role::Observer, "o0");
    assert_eq!(
        reason(&mut g, k0.as_str(), &sealed(&id, &o0, &o0, k0.as_str(), 1, 1, intent("r0"))),
        Some("role not allowed on key".into())
    );
    // Another fleet's message.
    let other = keys::key("other", Topic::AgentIntent, "r0").unwrap();
    assert_eq!(reason(&mut g, other.as_str(), &good), Some("wrong fleet".into()));
    // Garbage.
    assert_eq!(
        reason(&mut g, k0.as_str(), b"garbage, not a message at all, long enough to split off a signature......"),
        Some("malformed".into())
    );

    // Stale and future stamps (signed, so an attacker cannot refresh them).
    let at = |stamp_ns: u64, seq: u64| {
        let env = Envelope { epoch: 7, ..Envelope::new(FLEET, r0.clone(), seq, stamp_ns, intent("r0")) };
        seal(&env, k0.as_str(), &id.key(&r0).unwrap().signing).unwrap()
    };
    assert_eq!(reason(&mut g, k0.as_str(), &at(now_ns() - 5_000_000_000, 10)), Some("stale".into()));
    assert_eq!(reason(&mut g, k0.as_str(), &at(now_ns() + 5_000_000_000, 11)), Some("from the future".into()));

    // A restarted sender (new epoch, later stamps) is accepted; its old run replayed is not.
    let newer = sealed(&id, &r0, &r0, k0.as_str(), 8, 1, intent("r0"));
    assert_eq!(reason(&mut g, k0.as_str(), &newer), None, "a new epoch");
    let old_run = at(now_ns() - 1_000_000_000, 50);
    assert_eq!(reason(&mut g, k0.as_str(), &old_run), Some("old epoch".into()));

    // Out-of-range numbers that still decode.
    let ko = keys::key(FLEET, Topic::ObserverEvidence, "o0").unwrap();
    let huge = sealed(&id, &o0, &o0, ko.as_str(), 1, 1, evidence(1e308));
    assert_eq!(reason(&mut g, ko.as_str(), &huge), Some("out of bounds".into()));
    let tiny = sealed(&id, &o0, &o0, ko.as_str(), 1, 2, evidence(1e-20));
    assert_eq!(reason(&mut g, ko.as_str(), &tiny), Some("out of bounds".into()));
    assert_eq!(reason(&mut g, ko.as_str(), &sealed(&id, &o0, &o0, ko.as_str(), 1, 3, evidence(1e-4))), None);

    // Validly signed by o0, but larger than an evidence key takes: refused
    // on its size, before it is decoded; the next message of o0 still passes.
    let small = GuardConfig { max_message_bytes: 1024, ..GuardConfig::default() };
    let mut g = guard(&id, small);
    let bulky = Payload::Evidence(Evidence {
        camera: "overhead0".into(),
        tick: 3,
        estimates: (0..20)
            .map(|_| PositionEstimate {
                entity: TrackedEntity::Object("s0_cube_red".into()),
                position: [0.3, 0.0, 0.02],
                covariance: [1e-4, 0.0, 0.0, 0.0, 1e-4, 0.0, 0.0, 0.0, 1e-4],
            })
            .collect(),
        unexplained: vec![],
    });
    let big = sealed(&id, &o0, &o0, ko.as_str(), 1, 4, bulky);
    assert!(big.len() > 1024);
    assert_eq!(reason(&mut g, ko.as_str(), &big), Some("oversized".into()));
    assert_eq!(reason(&mut g, ko.as_str(), &sealed(&id, &o0, &o0, ko.as_str(), 1, 5, evidence(1e-4))), None);
}

#[test]
fn a_flood_from_one_sender_is_cut_to_its_rate_and_others_still_pass() {
    let id = fleet();
    // Signature time unbounded here: this is about the rate after the signature.
    let cfg = GuardConfig {
        rate_per_sender: 100.0,
        burst_per_sender: 50.0,
        signature_cpu_share: 1.0,
        signature_cpu_burst_ms: 1e6,
        ..GuardConfig::default()
    };
    let mut g = guard(&id, cfg);
    let o0 = NodeId::new(Role::Observer, "o0");
    let ko = keys::key(FLEET, Topic::ObserverEvidence, "o0").unwrap();
    let mut admitted = 0;
    for seq in 1..=2000 {
        let bytes = sealed(&id, &o0, &o0, ko.as_str(), 1, seq, evidence(1e-4));
        if g.admit(ko.as_str(), &bytes, now_ns()).is_some() {
            admitted += 1;
        }
    }
    // The burst, plus what the rate refills while 2,000 messages are signed and checked.
    assert!((50..400).contains(&admitted), "{admitted} of 2000 admitted");
    assert_eq!(g.drops().get("rate limited"), 2000 - admitted);
    let r0 = NodeId::new(Role::Agent, "r0");
    let k0 = keys::key(FLEET, Topic::AgentIntent, "r0").unwrap();
    assert!(
        g.admit(k0.as_str(), &sealed(&id, &r0, &r0, k0.as_str(), 1, 1, intent("r0")), now_ns()).is_some(),
        "another sender is not starved"
    );
}

/// What an eavesdropper's flood is made of never reaches a signature
/// check: a copy of an admitted message (re-sealed with another key), a
/// number far beyond what the sender could have sent, a stamp outside the
/// window, an earlier run's epoch; each is refused on its claims alone, and
/// the sender's next real message still passes.
#[test]
fn what_cannot_be_the_senders_next_message_is_refused_before_the_signature() {
    let id = fleet();
    let mut g = guard(&id, GuardConfig::default());
    let world = NodeId::new(Role::World, "world");
    let kp = keys::key(FLEET, Topic::RobotProprio, "r0").unwrap();
    let proprio = |tick: u64| {
        Payload::Proprio(Proprio {
            robot: "r0".into(),
            tick,
            joint_positions: vec![0.0; 7],
            joint_velocities: vec![0.0; 7],
            ee_pose: Pose { position: [0.1, 0.0, 0.2], ..Pose::IDENTITY },
            gripper_opening: 1.0,
            applied: None,
        })
    };
    let real = |seq: u64| sealed(&id, &world, &world, kp.as_str(), 5, seq, proprio(seq));
    assert_eq!(reason(&mut g, kp.as_str(), &real(1)), None);
    assert_eq!(reason(&mut g, kp.as_str(), &real(2)), None);
    let checks = g.signature_checks();
    assert_eq!((checks.passed, checks.failed), (2, 0));
    let mallory = FleetIdentity::generate(FLEET, std::slice::from_ref(&world)).unwrap();
    let forge = |epoch: u64, seq: u64, stamp_ns: u64| {
        let env = Envelope { epoch, ..Envelope::new(FLEET, world.clone(), seq, stamp_ns, proprio(seq)) };
        seal(&env, kp.as_str(), &mallory.keys[0].signing).unwrap()
    };
    let now = now_ns();
    for _ in 0..100 {
        assert_eq!(reason(&mut g, kp.as_str(), &forge(5, 2, now)), Some("replayed".into()), "a copy");
    }
    assert_eq!(reason(&mut g, kp.as_str(), &forge(5, 1 << 40, now)), Some("sequence too far ahead".into()));
    assert_eq!(reason(&mut g, kp.as_str(), &forge(5, 3, now - 10_000_000_000)), Some("stale".into()));
    assert_eq!(reason(&mut g, kp.as_str(), &forge(5, 3, now + 10_000_000_000)), Some("from the future".into()));
    // A "new run" stamped before the newest message accepted.
    assert_eq!(reason(&mut g, kp.as_str(), &forge(6, 1, now - 1_000_000_000)), Some("old epoch".into()));
    assert_eq!(g.signature_checks().failed, 0, "none of those cost a signature check");
    // A forgery that could be the next message costs one check, and the real one still passes.
    assert_eq!(reason(&mut g, kp.as_str(), &forge(5, 3, now_ns())), Some("bad signature".into()));
    assert_eq!(g.signature_checks().failed, 1);
    assert_eq!(reason(&mut g, kp.as_str(), &real(3)), None, "the sender's real next message");
    // A restarted world (new epoch, later stamp, numbering from 1) is taken.
    let restarted = sealed(&id, &world, &world, kp.as_str(), 6, 1, proprio(1));
    assert_eq!(reason(&mut g, kp.as_str(), &restarted), None);
}

/// A keyless flood numbered as the sender's next messages gets a signature
/// check each, but only as much CPU time as the claimed sender's budget
/// gives; the rest are dropped under their own reason, another sender is
/// untouched, and once the flood stops the budget refills.
#[test]
fn signature_checks_per_claimed_sender_are_bounded_by_cpu_time() {
    let id = fleet();
    let share = 0.05;
    let cfg = GuardConfig { signature_cpu_share: share, signature_cpu_burst_ms: 5.0, ..GuardConfig::default() };
    let mut g = guard(&id, cfg);
    let o0 = NodeId::new(Role::Observer, "o0");
    let ko = keys::key(FLEET, Topic::ObserverEvidence, "o0").unwrap();
    assert_eq!(reason(&mut g, ko.as_str(), &sealed(&id, &o0, &o0, ko.as_str(), 1, 1, evidence(1e-4))), None);
    let mallory = FleetIdentity::generate(FLEET, std::slice::from_ref(&o0)).unwrap();
    let forged: Vec<Vec<u8>> = (0..3000u64)
        .map(|i| {
            let env = Envelope { epoch: 1, ..Envelope::new(FLEET, o0.clone(), 2 + i % 50, now_ns(), evidence(1e-4)) };
            seal(&env, ko.as_str(), &mallory.keys[0].signing).unwrap()
        })
        .collect();
    let started = std::time::Instant::now();
    for f in &forged {
        assert!(g.admit(ko.as_str(), f, now_ns()).is_none());
    }
    let wall = started.elapsed().as_secs_f64();
    let checks = g.signature_checks();
    let spent_ms = checks.failed_cpu_ms;
    // The burst, the refill over the flood's wall time, and the one check that
    // may overdraw (a few of the mean, for a check slower than most).
    let per_check_ms = spent_ms / checks.failed.max(1) as f64;
    let bound_ms = 5.0 + share * wall * 1000.0 + 3.0 * per_check_ms;
    println!(
        "{} checks of 3000 forgeries, {spent_ms:.1} ms CPU in {:.0} ms (bound {bound_ms:.1} ms)",
        checks.failed,
        wall * 1e3
    );
    assert!(spent_ms <= bound_ms, "{spent_ms} ms of signature checks, bound {bound_ms} ms");
    assert!(checks.failed < 3000, "every forgery got a check");
    assert_eq!(g.drops().get("signature budget spent") + g.drops().get("bad signature"), 3000);
    // Another sender's budget is its own.
    let r0 = NodeId::new(Role::Agent, "r0");
    let k0 = keys::key(FLEET, Topic::AgentIntent, "r0").unwrap();
    assert_eq!(reason(&mut g, k0.as_str(), &sealed(&id, &r0, &r0, k0.as_str(), 1, 1, intent("r0"))), None);
    // After the flood, o0's own messages pass again.
    std::thread::sleep(std::time::Duration::from_millis(150));
    assert_eq!(reason(&mut g, ko.as_str(), &sealed(&id, &o0, &o0, ko.as_str(), 1, 60, evidence(1e-4))), None);
}

#[test]
fn a_trust_file_names_the_field_it_refuses() {
    let id = fleet();
    let dir = std::env::temp_dir().join(format!("vlaguard-trust-{}", std::process::id()));
    id.write(&dir).unwrap();
    let trust = dir.join(identity::TRUST_FILE);
    // Keys are written 0600 and load back.
    let r0 = NodeId::new(Role::Agent, "r0");
    let (key, _) = identity::load_node(&dir, &r0, FLEET).unwrap();
    assert_eq!(key.signing.verifying_key(), id.key(&r0).unwrap().signing.verifying_key());
    // Another fleet's trust file.
    let e = identity::load_node(&dir, &r0, "elsewhere").unwrap_err().to_string();
    assert!(e.contains("fleet") && e.contains("trust.toml"), "{e}");
    // A node the trust file does not list.
    let e = identity::load_node(&dir, &NodeId::new(Role::Agent, "r7"), FLEET).unwrap_err().to_string();
    assert!(e.contains("agent-r7.key"), "{e}");
    // A world-readable private key.
    use std::os::unix::fs::PermissionsExt;
    let key_file = dir.join("agent-r0.key");
    std::fs::set_permissions(&key_file, std::fs::Permissions::from_mode(0o644)).unwrap();
    let e = identity::load_node(&dir, &r0, FLEET).unwrap_err().to_string();
    assert!(e.contains("agent-r0.key") && e.contains("chmod 600"), "{e}");
    std::fs::set_permissions(&key_file, std::fs::Permissions::from_mode(0o600)).unwrap();
    // The trust file lists r0 under another role.
    let text = std::fs::read_to_string(&trust).unwrap();
    let moved = text.replacen("id = \"r0\"\nrole = \"agent\"", "id = \"r0\"\nrole = \"observer\"", 1);
    assert_ne!(moved, text, "the edit applies");
    std::fs::write(&trust, &moved).unwrap();
    let e = identity::load_node(&dir, &r0, FLEET).unwrap_err().to_string();
    assert!(e.contains("does not list agent/r0"), "{e}");
    // A bad public key names its field.
    std::fs::write(&trust, text.replacen("public_key = \"", "public_key = \"zz", 1)).unwrap();
    let e = identity::load_node(&dir, &r0, FLEET).unwrap_err().to_string();
    assert!(e.contains("public_key"), "{e}");
    std::fs::remove_dir_all(&dir).unwrap();
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(512))]
    #[test]
    fn no_mutation_of_a_signed_message_is_accepted(flips in prop::collection::vec((any::<prop::sample::Index>(), 1u8..=255), 1..4)) {
        let id = fleet();
        let r0 = NodeId::new(Role::Agent, "r0");
        let k0 = keys::key(FLEET, Topic::AgentIntent, "r0").unwrap();
        let good = sealed(&id, &r0, &r0, k0.as_str(), 7, 1, intent("r0"));
        let mut bad = good.clone();
        for (at, x) in &flips {
            let i = at.index(bad.len());
            bad[i] ^= x;
        }
        prop_assume!(bad != good);
        let mut g = guard(&id, GuardConfig::default());
        prop_assert!(g.check(k0.as_str(), &bad, now_ns()).is_err());
        // Truncated or extended, too.
        let cut = flips[0].0.index(good.len());
        prop_assert!(g.check(k0.as_str(), &good[..cut], now_ns()).is_err());
        let mut longer = good.clone();
        longer.push(flips[0].1);
        prop_assert!(g.check(k0.as_str(), &longer, now_ns()).is_err());
        // And the original still passes (nothing above was mistaken for it).
        prop_assert!(g.check(k0.as_str(), &good, now_ns()).is_ok());
    }
}
