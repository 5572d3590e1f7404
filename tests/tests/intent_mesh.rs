//! Real Zenoh sessions on loopback exchanging intents: each agent publishes
//! its intent; every session (a consensus stand-in) must receive every
//! intent exactly once, intact, and in order.

use std::collections::BTreeMap;
use std::time::Duration;

use vlaguard_protocol::{
    codec, keys, net, EeAction, Envelope, GripperCommand, Intent, Limits, NodeId, Payload, Pose, Role, Topic,
};

const FLEET: &str = "itest";
const TICKS: u64 = 20;

fn intent_envelope(robot: &str, tick: u64) -> Envelope {
    let intent = Intent {
        robot: robot.to_owned(),
        tick,
        action: EeAction {
            delta_position: [tick as f32 * 0.001, -0.002, 0.0],
            delta_yaw: 0.0,
            gripper: if tick.is_multiple_of(2) { GripperCommand::Open } else { GripperCommand::Close },
        },
        ee_pose: Pose { position: [0.1 * tick as f64, 0.0, 0.3], orientation: [1.0, 0.0, 0.0, 0.0] },
        gripper_opening: 1.0,
        instruction_id: 3,
    };
    Envelope::new(FLEET, NodeId { role: Role::Agent, id: robot.to_owned() }, tick, tick, Payload::Intent(intent))
}

async fn exchange(n: usize) {
    let sessions = net::open_loopback_mesh(n).await.unwrap();
    let robots: Vec<String> = (0..n).map(|i| format!("r{i}")).collect();
    let pattern = keys::all(FLEET, Topic::AgentIntent).unwrap();

    // Every session subscribes to all intents, then announces itself.
    let mut subscribers = Vec::new();
    let mut tokens = Vec::new();
    for (i, s) in sessions.iter().enumerate() {
        subscribers.push(s.declare_subscriber(pattern.as_str()).await.unwrap());
        let token = keys::alive(FLEET, Role::Consensus, &format!("c{i}")).unwrap();
        tokens.push(s.liveliness().declare_token(token.as_str()).await.unwrap());
    }
    let alive = keys::all_alive(FLEET, Role::Consensus).unwrap();
    for s in &sessions {
        net::wait_for_tokens(s, alive.as_str(), n, Duration::from_secs(10)).await.unwrap();
    }

    for tick in 0..TICKS {
        for (s, robot) in sessions.iter().zip(&robots) {
            let key = keys::key(FLEET, Topic::AgentIntent, robot).unwrap();
            let bytes = codec::encode(&intent_envelope(robot, tick)).unwrap();
            s.put(key.as_str(), bytes).congestion_control(zenoh::qos::CongestionControl::Block).await.unwrap();
        }
    }

    // Each session hears every robot's intents, in order, intact.
    for (i, sub) in subscribers.iter().enumerate() {
        let expected = n * TICKS as usize; // Zenoh delivers a session's own puts too
        let mut by_robot: BTreeMap<String, Vec<u64>> = BTreeMap::new();
        for _ in 0..expected {
            let sample = tokio::time::timeout(Duration::from_secs(10), sub.recv_async())
                .await
                .unwrap_or_else(|_| panic!("session {i} got {:?} before timing out", by_robot))
                .unwrap();
            let (info, env) =
                codec::decode_on_key(sample.key_expr().as_str(), &sample.payload().to_bytes(), &Limits::default())
                    .unwrap();
            assert_eq!(env, intent_envelope(&info.subject, env.seq), "payload altered in transit");
            by_robot.entry(info.subject).or_default().push(env.seq);
        }
        assert_eq!(by_robot.keys().cloned().collect::<Vec<_>>(), robots, "session {i}");
        for (robot, ticks) in &by_robot {
            assert_eq!(ticks, &(0..TICKS).collect::<Vec<_>>(), "robot {robot} out of order or lossy");
        }
        // Nothing extra arrives.
        assert!(tokio::time::timeout(Duration::from_millis(100), sub.recv_async()).await.is_err());
    }
    drop(subscribers);
    drop(tokens);
    net::close_all(sessions).await.unwrap();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn two_sessions_exchange_intents() {
    exchange(2).await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn five_sessions_exchange_intents() {
    exchange(5).await;
}
