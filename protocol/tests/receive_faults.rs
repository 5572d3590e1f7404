//! The runtime's seeded receive faults, over a real Zenoh link on loopback:
//! a lossy link loses about the share it is set to (the same messages for
//! the same seed), and a slow one delivers each message no sooner than its delay.

use std::time::{Duration, Instant};

mod common;

use vlaguard_protocol::keys::{self, Topic};
use vlaguard_protocol::*;
use zenoh::Wait;

const FLEET: &str = "faults";

/// Sends 200 heartbeats from r0 to a receiver with `faults`; returns the
/// sequence numbers received and the shortest delay seen.
fn run(faults: Option<ReceiveFaults>) -> (Vec<u64>, Duration) {
    let (r0, o0) = common::sender_and_receiver(FLEET);
    let (a, b) = common::linked_peers();
    let mut sender = NodeRuntime::new(&a, &r0, FLEET, GuardConfig::default()).unwrap();
    let guard = GuardConfig { receive_faults: faults, ..GuardConfig::default() };
    let mut receiver = NodeRuntime::new(&b, &o0, FLEET, guard).unwrap();
    let key = keys::key(FLEET, Topic::Health(Role::Agent), "r0").unwrap();
    let inbox = receiver.subscribe(&key).unwrap();
    let _token = receiver.announce().unwrap();
    net::wait_for_tokens_blocking(
        &a,
        keys::alive(FLEET, Role::Observer, "o0").unwrap().as_str(),
        1,
        Duration::from_secs(10),
    )
    .unwrap();
    std::thread::sleep(Duration::from_millis(200));
    let mut sent_at = Vec::new();
    for k in 0..200u64 {
        sent_at.push(Instant::now());
        assert!(sender.publish(&key, Payload::Heartbeat(Heartbeat { uptime_ns: 0, last_tick: k, dropped_messages: 0 })));
        std::thread::sleep(Duration::from_micros(200));
    }
    let (mut got, mut shortest) = (Vec::new(), Duration::MAX);
    while let Some(msg) = receiver.receive_until(&inbox, Instant::now() + Duration::from_millis(500)) {
        let Payload::Heartbeat(h) = msg.envelope.payload else { panic!("not a heartbeat") };
        shortest = shortest.min(sent_at[h.last_tick as usize].elapsed());
        got.push(h.last_tick);
    }
    if let Some(f) = guard_faults(&receiver) {
        assert_eq!(f, 200 - got.len() as u64, "every loss is counted");
    }
    drop(inbox);
    a.close().wait().unwrap();
    b.close().wait().unwrap();
    (got, shortest)
}

fn guard_faults(rt: &NodeRuntime) -> Option<u64> {
    rt.drops().0.get("lost by fault injection").copied()
}

#[test]
fn a_lossy_link_loses_its_share_the_same_way_each_run() {
    let (clean, _) = run(None);
    assert_eq!(clean.len(), 200, "no faults, no loss");
    let lossy = Some(ReceiveFaults { drop: 0.25, delay_ms: 0, jitter_ms: 0, seed: 3, ..Default::default() });
    let (first, _) = run(lossy.clone());
    let (second, _) = run(lossy);
    assert!((110..=190).contains(&first.len()), "{} of 200 arrived at 25% loss", first.len());
    assert_eq!(first, second, "the same seed loses the same messages");
}

#[test]
fn a_slow_link_delivers_nothing_before_its_delay() {
    let (got, shortest) =
        run(Some(ReceiveFaults { drop: 0.0, delay_ms: 50, jitter_ms: 0, seed: 1, ..Default::default() }));
    assert_eq!(got.len(), 200);
    assert!(shortest >= Duration::from_millis(50), "a message arrived after {shortest:?}");
    assert!(got.windows(2).all(|w| w[0] < w[1]), "delayed messages keep their order");
}

#[test]
fn a_jittery_link_reorders_but_loses_nothing() {
    let (got, shortest) =
        run(Some(ReceiveFaults { drop: 0.0, delay_ms: 10, jitter_ms: 40, seed: 2, ..Default::default() }));
    assert_eq!(got.len(), 200, "jitter delays, it does not lose");
    assert!(shortest >= Duration::from_millis(10), "a message arrived after {shortest:?}");
    assert!(got.windows(2).any(|w| w[0] > w[1]), "with 40 ms of jitter on messages 0.2 ms apart, some overtake");
    let mut sorted = got.clone();
    sorted.sort_unstable();
    assert_eq!(sorted, (0..200).collect::<Vec<_>>(), "each arrives once");
}

#[test]
fn a_partitioned_node_is_cut_off_for_its_ticks_only() {
    let cut = |node: &str| ReceiveFaults {
        partitions: vec![Partition { node: node.into(), from_tick: 50, to_tick: 120 }],
        ..Default::default()
    };
    // The sender cut off: the receiver hears nothing about ticks 50..120 (and
    // the run's assertion checks each loss is counted as a fault).
    let (got, _) = run(Some(cut("r0")));
    assert_eq!(got, (0..50).chain(120..200).collect::<Vec<_>>());
    // The receiver cut off: the same, from the other end.
    let (got, _) = run(Some(cut("o0")));
    assert_eq!(got, (0..50).chain(120..200).collect::<Vec<_>>());
    // Another node cut off: these two still talk.
    let (got, _) = run(Some(cut("o1")));
    assert_eq!(got.len(), 200);
}
