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
    let cfg = GuardConfig { rate_per_sender: 100.0, burst_per_sender: 50.0, ..GuardConfig::default() };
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
