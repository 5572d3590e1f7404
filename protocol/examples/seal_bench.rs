//! What signing and checking cost, per message and per tick of the demo
//! fleet, against plain (unsigned) encoding and decoding measured in the
//! same run. A benchmark that prints its figures, not a timed test.
//!
//! cargo run --release -p vlaguard-protocol --example seal_bench

use std::sync::Arc;
use std::time::Instant;

use vlaguard_protocol::envelope::now_ns;
use vlaguard_protocol::keys::{self, Topic};
use vlaguard_protocol::*;

const FLEET: &str = "bench";

fn frame(side: u32) -> Payload {
    Payload::Frame(Frame {
        camera: CameraId::Robot("r0".into()),
        tick: 1,
        width: side,
        height: side,
        rgb: vec![7; (side * side * 3) as usize],
        pose: Pose::IDENTITY,
        intrinsics: Intrinsics { fx: 50.0, fy: 50.0, cx: 32.0, cy: 32.0 },
    })
}

fn evidence() -> Payload {
    let est = |i: usize| PositionEstimate {
        entity: TrackedEntity::Object(format!("s{i}_cube_red")),
        position: [0.3, 0.1, 0.02],
        covariance: [1e-4, 0.0, 0.0, 0.0, 1e-4, 0.0, 0.0, 0.0, 1e-4],
    };
    Payload::Evidence(Evidence {
        camera: "overhead0".into(),
        tick: 1,
        estimates: (0..16).map(est).collect(),
        unexplained: vec![],
    })
}

fn intent() -> Payload {
    Payload::Intent(Intent {
        robot: "r0".into(),
        tick: 1,
        action: EeAction::HOLD_OPEN,
        ee_pose: Pose { position: [0.0, 0.0, 0.2], ..Pose::IDENTITY },
        gripper_opening: 1.0,
        instruction_id: 0,
    })
}

/// Mean microseconds per call of `f` over `n` calls.
fn time(n: u32, mut f: impl FnMut(u32)) -> f64 {
    let t = Instant::now();
    for i in 0..n {
        f(i);
    }
    t.elapsed().as_secs_f64() * 1e6 / f64::from(n)
}

fn main() {
    let nodes = [NodeId::new(Role::World, "world"), NodeId::new(Role::Agent, "r0"), NodeId::new(Role::Observer, "o0")];
    let id = FleetIdentity::generate(FLEET, &nodes).unwrap();
    let trust = Arc::new(id.store().unwrap());
    let cases = [
        ("intent", NodeId::new(Role::Agent, "r0"), keys::key(FLEET, Topic::AgentIntent, "r0").unwrap(), intent()),
        (
            "evidence (16 estimates)",
            NodeId::new(Role::Observer, "o0"),
            keys::key(FLEET, Topic::ObserverEvidence, "o0").unwrap(),
            evidence(),
        ),
        (
            "frame 64x64",
            NodeId::new(Role::World, "world"),
            keys::key(FLEET, Topic::RobotFrame, "r0").unwrap(),
            frame(64),
        ),
        (
            "frame 128x128",
            NodeId::new(Role::World, "world"),
            keys::key(FLEET, Topic::CameraFrame, "overhead0").unwrap(),
            frame(128),
        ),
    ];
    println!(
        "{:<24} {:>7} {:>12} {:>12} {:>12} {:>12} {:>7}",
        "message", "bytes", "encode us", "seal us", "decode us", "check us", "ratio"
    );
    let mut per_kind = Vec::new();
    for (name, sender, key, payload) in cases {
        let n = if name.starts_with("frame") { 2000 } else { 20000 };
        let signer = id.key(&sender).unwrap().signing.clone();
        let env = Envelope::new(FLEET, sender, 1, now_ns(), payload);
        let plain = encode(&env).unwrap();
        let encode_us = time(n, |_| {
            std::hint::black_box(encode(&env).unwrap());
        });
        let seal_us = time(n, |i| {
            let e = Envelope { seq: u64::from(i) + 1, ..env.clone() };
            std::hint::black_box(seal(&e, key.as_str(), &signer).unwrap());
        });
        let decode_us = time(n, |_| {
            std::hint::black_box(codec::decode_on_key(key.as_str(), &plain, &Limits::default()).unwrap());
        });
        // Fresh sequence numbers, so every one passes all checks.
        let sealed: Vec<Vec<u8>> = (0..n)
            .map(|i| {
                seal(&Envelope { seq: u64::from(i) + 1, stamp_ns: now_ns(), ..env.clone() }, key.as_str(), &signer)
                    .unwrap()
            })
            .collect();
        let mut guard = Guard::new(
            FLEET,
            trust.clone(),
            GuardConfig {
                rate_per_sender: 1e9,
                burst_per_sender: 1e9,
                rate_per_fleet_sender: 1e9,
                burst_per_fleet_sender: 1e9,
                ..GuardConfig::default()
            },
        );
        let check_us = time(n, |i| {
            assert!(guard.admit(key.as_str(), &sealed[i as usize], now_ns()).is_some());
        });
        let ratio = (seal_us + check_us) / (encode_us + decode_us);
        println!(
            "{name:<24} {:>7} {encode_us:>12.2} {seal_us:>12.2} {decode_us:>12.2} {check_us:>12.2} {ratio:>7.1}",
            plain.len()
        );
        per_kind.push((name, encode_us + decode_us, seal_us + check_us));
    }
    // One tick of the demo fleet (4 robots, 3 observers): the world sends 8
    // robot frames, 3 overhead frames, 8 small messages (proprio, task); each
    // agent 3 (intent, attention, command), each observer 1 evidence,
    // consensus 8 (verdict, scene). Each message is checked by ~1-2 receivers.
    let (intent, evidence, f64_, f128) = (per_kind[0], per_kind[1], per_kind[2], per_kind[3]);
    let small = 8.0 + 12.0 + 8.0; // world's small ones, agents', consensus's
    let plain = small * intent.1 + 3.0 * evidence.1 + 8.0 * f64_.1 + 3.0 * f128.1;
    let signed = small * intent.2 + 3.0 * evidence.2 + 8.0 * f64_.2 + 3.0 * f128.2;
    println!("demo tick (4 robots, 3 observers): plain codec {:.0} us, signed and checked {:.0} us (+{:.0} us, all nodes together)", plain, signed, signed - plain);
}
