//! A node with several subscriptions takes each in turn
//! ([`NodeRuntime::receive_some`]), over a real Zenoh link on loopback: a
//! flood on one key, however long, keeps the node from its other keys for
//! at most [`RECEIVE_BATCH`] samples, and every sample of the flood is
//! still looked at and counted.

use std::time::{Duration, Instant};

mod common;

use vlaguard_protocol::keys::{self, Topic};
use vlaguard_protocol::runtime::RECEIVE_BATCH;
use vlaguard_protocol::*;
use zenoh::Wait;

const FLEET: &str = "fair";
const FLOOD: usize = 3_000;

fn malformed(rt: &NodeRuntime) -> u64 {
    rt.drops().0.get("malformed").copied().unwrap_or(0)
}

#[test]
fn a_flood_on_one_key_keeps_a_node_from_its_others_for_one_batch_at_most() {
    let (r0, o0) = common::sender_and_receiver(FLEET);
    let (a, b) = common::linked_peers();
    let mut sender = NodeRuntime::new(&a, &r0, FLEET, GuardConfig::default()).unwrap();
    let mut receiver = NodeRuntime::new(&b, &o0, FLEET, GuardConfig::default()).unwrap();
    let flooded = keys::key(FLEET, Topic::AgentIntent, "r0").unwrap();
    let quiet = keys::key(FLEET, Topic::Health(Role::Agent), "r0").unwrap();
    let (flood, other) = (receiver.subscribe(&flooded).unwrap(), receiver.subscribe(&quiet).unwrap());
    let _token = receiver.announce().unwrap();
    let alive = keys::alive(FLEET, Role::Observer, "o0").unwrap();
    net::wait_for_tokens_blocking(&a, alive.as_str(), 1, Duration::from_secs(10)).unwrap();
    std::thread::sleep(Duration::from_millis(200));

    // The flood first (garbage: each sample is dropped as malformed), then,
    // once it is through, one real message on the other key.
    let put = |bytes: Vec<u8>| {
        a.put(flooded.as_str(), bytes).congestion_control(zenoh::qos::CongestionControl::Block).wait().unwrap()
    };
    for k in 0..FLOOD {
        put(vec![0xA5u8; 40 + k % 7]);
    }
    std::thread::sleep(Duration::from_millis(500));
    let heartbeat = |last_tick| Payload::Heartbeat(Heartbeat { uptime_ns: 0, last_tick, dropped_messages: 0 });
    let wait_for_heartbeat = |rt: &mut NodeRuntime| {
        let deadline = Instant::now() + Duration::from_secs(10);
        loop {
            let got = rt.receive_some(&other);
            if !got.is_empty() || Instant::now() > deadline {
                return got.len();
            }
            std::thread::sleep(Duration::from_millis(20));
        }
    };
    assert!(sender.publish(&quiet, heartbeat(1)));
    assert_eq!(wait_for_heartbeat(&mut receiver), 1, "the heartbeat never came");
    assert_eq!(malformed(&receiver), 0);

    // Each turn at the flooded key looks at one batch of it at most and
    // returns; turn by turn, the whole flood is looked at and counted.
    let deadline = Instant::now() + Duration::from_secs(10);
    let mut turns = 0;
    while malformed(&receiver) < FLOOD as u64 && Instant::now() < deadline {
        let before = malformed(&receiver);
        assert!(receiver.receive_some(&flood).is_empty());
        let took = malformed(&receiver) - before;
        assert!(took <= RECEIVE_BATCH as u64, "one turn took {took} samples");
        turns += 1;
    }
    assert_eq!(malformed(&receiver), FLOOD as u64, "every sample of the flood counted");
    assert!(turns >= FLOOD.div_ceil(RECEIVE_BATCH), "{turns} turns for {FLOOD} samples");
    // `receive` still drains to the next good message however many are dropped before it.
    for _ in 0..100 {
        put(vec![0x5Au8; 41]);
    }
    std::thread::sleep(Duration::from_millis(500));
    assert!(sender.publish(&quiet, heartbeat(2)));
    assert_eq!(wait_for_heartbeat(&mut receiver), 1);
    assert!(receiver.receive(&flood).is_none());
    assert_eq!(malformed(&receiver), FLOOD as u64 + 100, "one call took all 100");
    drop((flood, other));
    a.close().wait().unwrap();
    b.close().wait().unwrap();
}
