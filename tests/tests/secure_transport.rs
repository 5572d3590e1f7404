//! The `--secure` transport through Zenoh itself, not our checks: the
//! fleet's router (configured by the same file `zenohd -c` takes) accepts
//! only clients with a certificate from the fleet's CA, and its ACL drops a
//! valid node's put on another node's key while delivering its own.

use std::path::{Path, PathBuf};
use std::time::Duration;

use vlaguard_fleet::{open_router_with, FleetConfig};
use vlaguard_protocol::keys::{self, Topic};
use vlaguard_protocol::{transport, NodeId, Role, ZenohConfigBuilder, ZenohMode};
use vlaguard_sim_world::Scenario;
use zenoh::Wait;

fn keys_for(cfg: &FleetConfig, tag: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("vlaguard-tls-{tag}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    cfg.identity().unwrap().write(&dir).unwrap();
    transport::make_certificates(&dir, &cfg.name, &cfg.nodes(), &[("fleet".into(), vec![])]).unwrap();
    dir
}

fn fleet(name: &str) -> FleetConfig {
    FleetConfig { name: name.into(), scenario: Scenario { robots: 2, ..Scenario::default() }, ..FleetConfig::default() }
}

fn router(cfg: &FleetConfig, keys: &Path) -> (zenoh::Session, String) {
    let path = keys.join("router.json5");
    std::fs::write(&path, cfg.secure_router_config(keys).unwrap()).unwrap();
    open_router_with(zenoh::Config::from_file(&path).unwrap()).unwrap()
}

#[test]
fn only_fleet_certificates_connect() {
    let cfg = fleet("tlsonly");
    let keys = keys_for(&cfg, "only");
    let (router, locator) = router(&cfg, &keys);
    assert!(locator.starts_with("tls/127.0.0.1:"), "{locator}");
    // A node of the fleet, with its certificate.
    let o0 = NodeId::new(Role::Observer, "o0");
    let member = zenoh::open(cfg.secure_client(&locator, &keys, &o0).unwrap()).wait();
    assert!(member.is_ok(), "a fleet member could not connect: {:?}", member.err());
    // TLS without a client certificate: mutual TLS refuses it.
    let no_cert = serde_json::json!({"root_ca_certificate": keys.join(transport::CA_CERT).display().to_string()});
    let anonymous = ZenohConfigBuilder::new(ZenohMode::Client).connect(locator.clone()).tls(no_cert).build().unwrap();
    assert!(zenoh::open(anonymous).wait().is_err(), "a client without a certificate connected");
    // A certificate from another fleet's CA.
    // (Our own client refuses to start with it, so the stranger builds its config by hand.)
    let other = fleet("tlsother");
    let other_keys = keys_for(&other, "other");
    let (cert, key) = transport::cert_files(&other_keys, "observer-o0");
    let s = |p: &Path| p.display().to_string();
    let foreign_tls = serde_json::json!({
        "root_ca_certificate": s(&other_keys.join(transport::CA_CERT)), "connect_certificate": s(&cert),
        "connect_private_key": s(&key), "enable_mtls": true,
    });
    let foreign = ZenohConfigBuilder::new(ZenohMode::Client).connect(locator.clone()).tls(foreign_tls).build().unwrap();
    let stranger = zenoh::open(foreign).wait();
    assert!(stranger.is_err(), "a certificate of another fleet's CA connected");
    // Plain TCP to the TLS port.
    let plain =
        ZenohConfigBuilder::new(ZenohMode::Client).connect(locator.replacen("tls/", "tcp/", 1)).build().unwrap();
    assert!(zenoh::open(plain).wait().is_err(), "a plain TCP client connected");
    // And a --secure node refuses a plain endpoint itself.
    assert!(cfg.secure_client("tcp/127.0.0.1:7447", &keys, &o0).is_err());
    member.unwrap().close().wait().unwrap();
    router.close().wait().unwrap();
    std::fs::remove_dir_all(&keys).ok();
    std::fs::remove_dir_all(&other_keys).ok();
}

#[test]
fn the_router_acl_refuses_a_put_on_another_nodes_key() {
    let cfg = fleet("tlsacl");
    let keys = keys_for(&cfg, "acl");
    let (router, locator) = router(&cfg, &keys);
    let open = |role, id: &str| {
        zenoh::open(cfg.secure_client(&locator, &keys, &NodeId::new(role, id)).unwrap()).wait().unwrap()
    };
    let consensus = open(Role::Consensus, "consensus");
    let o1 = open(Role::Observer, "o1");
    let evidence =
        consensus.declare_subscriber(keys::all(&cfg.name, Topic::ObserverEvidence).unwrap().as_str()).wait().unwrap();
    let verdicts = consensus.declare_subscriber(keys::all(&cfg.name, Topic::Verdict).unwrap().as_str()).wait().unwrap();
    std::thread::sleep(Duration::from_millis(500)); // declarations reach the router
    let own = keys::key(&cfg.name, Topic::ObserverEvidence, "o1").unwrap();
    let others = keys::key(&cfg.name, Topic::ObserverEvidence, "o0").unwrap();
    let verdict = keys::key(&cfg.name, Topic::Verdict, "r0").unwrap();
    for k in 0..5u8 {
        o1.put(own.as_str(), vec![k]).wait().unwrap();
        o1.put(others.as_str(), vec![100 + k]).wait().unwrap();
        o1.put(verdict.as_str(), vec![200 + k]).wait().unwrap();
    }
    let mut got = Vec::new();
    while let Ok(Some(s)) = evidence.recv_timeout(Duration::from_millis(1000)) {
        got.push((s.key_expr().as_str().to_owned(), s.payload().to_bytes()[0]));
    }
    assert_eq!(
        got.iter().filter(|(k, _)| k == own.as_str()).count(),
        5,
        "o1's own evidence was not delivered: {got:?}"
    );
    assert!(got.iter().all(|(k, _)| k == own.as_str()), "the router delivered o1's put on o0's key: {got:?}");
    assert!(
        verdicts.recv_timeout(Duration::from_millis(300)).unwrap().is_none(),
        "the router delivered an observer's verdict"
    );
    drop((evidence, verdicts));
    o1.close().wait().unwrap();
    consensus.close().wait().unwrap();
    router.close().wait().unwrap();
    std::fs::remove_dir_all(&keys).ok();
}

/// A node refuses to start on a certificate that is not its own: another
/// node's, one under another fleet's CA, or one from a second CA that
/// claims this fleet's name; each error names the file and the field.
#[test]
fn a_node_refuses_a_certificate_that_is_not_its_own() {
    let cfg = fleet("tlscert");
    let keys = keys_for(&cfg, "cert");
    let o0 = NodeId::new(Role::Observer, "o0");
    assert!(cfg.secure_client("tls/127.0.0.1:7447", &keys, &o0).is_ok());
    let err = |dir: &Path| format!("{:#}", cfg.secure_client("tls/127.0.0.1:7447", dir, &o0).unwrap_err());

    // Another node's certificate (and its key) under o0's name.
    let swapped = keys_for(&cfg, "cert-swapped");
    let (o0_cert, o0_key) = transport::cert_files(&swapped, "observer-o0");
    let (o1_cert, o1_key) = transport::cert_files(&swapped, "observer-o1");
    std::fs::copy(&o1_cert, &o0_cert).unwrap();
    std::fs::copy(&o1_key, &o0_key).unwrap();
    let e = err(&swapped);
    assert!(e.contains("observer-o0.crt") && e.contains("subject CN") && e.contains("observer-o1"), "{e}");

    // Another fleet's CA.
    let other = fleet("tlscert2");
    let foreign = keys_for(&other, "cert-foreign");
    let e = err(&foreign);
    assert!(e.contains("ca.crt") && e.contains("subject O") && e.contains("vlaguard-tlscert2"), "{e}");

    // A second CA made under this fleet's name: the leaf is not signed by it.
    let rival = keys_for(&cfg, "cert-rival");
    std::fs::copy(rival.join(transport::CA_CERT), keys.join(transport::CA_CERT)).unwrap();
    let e = err(&keys);
    assert!(e.contains("observer-o0.crt") && e.contains("signature"), "{e}");
    for d in [keys, swapped, foreign, rival] {
        let _ = std::fs::remove_dir_all(d);
    }
}

/// A certificate that expires within a month still connects, and the node
/// is told so at start, with the file and the date; a fresh one is not.
#[test]
fn a_certificate_about_to_expire_is_warned_of_with_its_date() {
    let cfg = fleet("tlsexpiry");
    let dir = std::env::temp_dir().join(format!("vlaguard-tls-expiry-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    cfg.identity().unwrap().write(&dir).unwrap();
    transport::make_certificates_valid_for(&dir, &cfg.name, &cfg.nodes(), &[("fleet".into(), vec![])], 5).unwrap();
    let warning = transport::check_certificate(&dir, "observer-o0", &cfg.name).unwrap().expect("a warning");
    let year = (time_now_year()).to_string();
    assert!(
        warning.contains("observer-o0.crt") && warning.contains("expires on") && warning.contains("in 4 days"),
        "{warning}"
    );
    assert!(warning.contains(&year) || warning.contains(&(time_now_year() + 1).to_string()), "{warning}");
    let o0 = NodeId::new(Role::Observer, "o0");
    assert!(cfg.secure_client("tls/127.0.0.1:7447", &dir, &o0).is_ok(), "it still connects");
    let fresh = keys_for(&cfg, "expiry-fresh");
    assert_eq!(transport::check_certificate(&fresh, "observer-o0", &cfg.name).unwrap(), None);
    std::fs::remove_dir_all(&dir).ok();
    std::fs::remove_dir_all(&fresh).ok();
}

/// This year, from the system clock (days since 1970 / 365.2425, floored).
fn time_now_year() -> u64 {
    let secs = std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).unwrap().as_secs();
    1970 + (secs as f64 / (365.2425 * 86_400.0)) as u64
}

/// One mutual-TLS link used both ways at once, as a running fleet uses the
/// world's: frames down to an agent while the agent's commands come back,
/// each at its topic's own priority and congestion control. Every message
/// arrives, in order. Upstream's TLS link (zenoh-link-tls 1.10.2,
/// eclipse-zenoh/zenoh#2557) let a read and a write run at once on one
/// rustls connection; under such traffic a write failed now and then with
/// "handshake not complete", Zenoh closed the link, and what was in flight
/// was lost (a loaded demo lost a whole tick that way; vendor/README.md).
#[test]
fn a_tls_link_carries_traffic_both_ways_at_once_and_loses_nothing() {
    const EACH: u32 = 4000;
    const SIZE: usize = 32 * 1024;
    let cfg = fleet("tlsduplex");
    let keys = keys_for(&cfg, "duplex");
    let (router, locator) = router(&cfg, &keys);
    let open = |role, id: &str| {
        zenoh::open(cfg.secure_client(&locator, &keys, &NodeId::new(role, id)).unwrap()).wait().unwrap()
    };
    let (world, agent) = (open(Role::World, "world"), open(Role::Agent, "r0"));
    let frame = keys::key(&cfg.name, Topic::RobotFrame, "r0").unwrap();
    let command = keys::key(&cfg.name, Topic::RobotCommand, "r0").unwrap();
    let frames = agent.declare_subscriber(frame.as_str()).wait().unwrap();
    let commands = world.declare_subscriber(command.as_str()).wait().unwrap();
    std::thread::sleep(Duration::from_millis(500)); // declarations reach the router
    let send = |session: &zenoh::Session, topic: Topic, key: &keys::Key| {
        let qos = topic.qos();
        for i in 0..EACH {
            let mut payload = vec![0u8; SIZE];
            payload[..4].copy_from_slice(&i.to_le_bytes());
            let put = session.put(key.as_str(), payload).priority(qos.priority).congestion_control(qos.congestion);
            put.express(qos.express).wait().unwrap();
        }
    };
    // The numbers received, in order, until all came or none came for 5 s.
    let receive = |sub: &zenoh::pubsub::Subscriber<zenoh::handlers::FifoChannelHandler<zenoh::sample::Sample>>| {
        let mut got = Vec::new();
        while got.len() < EACH as usize {
            let Ok(Some(s)) = sub.recv_timeout(Duration::from_secs(5)) else { break };
            let bytes = s.payload().to_bytes();
            got.push(u32::from_le_bytes([bytes[0], bytes[1], bytes[2], bytes[3]]));
        }
        got
    };
    let (got_frames, got_commands) = std::thread::scope(|s| {
        s.spawn(|| send(&world, Topic::RobotFrame, &frame));
        s.spawn(|| send(&agent, Topic::RobotCommand, &command));
        let f = s.spawn(|| receive(&frames));
        let c = s.spawn(|| receive(&commands));
        (f.join().unwrap(), c.join().unwrap())
    });
    let all: Vec<u32> = (0..EACH).collect();
    for (what, got) in [("frames", &got_frames), ("commands", &got_commands)] {
        let lost = EACH as usize - got.iter().collect::<std::collections::HashSet<_>>().len();
        assert!(
            got == &all,
            "{lost} of {EACH} {what} of {SIZE} bytes lost (or out of order): the link closed mid-stream"
        );
    }
    drop((frames, commands));
    world.close().wait().unwrap();
    agent.close().wait().unwrap();
    router.close().wait().unwrap();
    std::fs::remove_dir_all(&keys).ok();
}
