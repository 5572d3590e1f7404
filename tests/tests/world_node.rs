//! The world node over a real Zenoh mesh on loopback: a remote driver plays
//! two robots (the scripted expert, fed by the evaluation ground truth) and
//! must complete both tasks through published frames and commands, while
//! malformed and foreign messages are counted and dropped.

use std::collections::BTreeMap;
use std::sync::atomic::AtomicBool;
use std::sync::Arc;
use std::time::Duration;

use vlaguard_protocol::control::{self, ControlReply, ControlRequest};
use vlaguard_protocol::envelope::now_ns;
use vlaguard_protocol::keys::{self, Topic};
use vlaguard_protocol::{
    net, seal, CameraId, Command, ControlMode, Envelope, FleetIdentity, NodeId, NodeIdentity, Payload, Role,
};
use vlaguard_sim_world::expert::{Expert, ExpertView};
use vlaguard_sim_world::node::{run_world_node, WorldNodeConfig};
use vlaguard_sim_world::scene::EpisodeLayout;
use vlaguard_sim_world::{Scenario, World};
use zenoh::Wait;

const FLEET: &str = "wtest";
const SEED: u64 = 4;

#[test]
fn a_remote_driver_completes_two_tasks_through_the_world_node() {
    let rt = tokio::runtime::Builder::new_multi_thread().worker_threads(2).enable_all().build().unwrap();
    let (driver, locator) = rt.block_on(net::open_loopback_peer(&[])).unwrap();
    let scenario = Scenario { robots: 2, ..Scenario::default() };

    // The driver subscribes to everything it checks, then announces both robots' agents.
    let truth = driver.declare_subscriber(keys::eval(FLEET, "truth").unwrap().as_str()).wait().unwrap();
    let episodes = driver.declare_subscriber(keys::eval(FLEET, "episode").unwrap().as_str()).wait().unwrap();
    let frames = driver.declare_subscriber(format!("vlaguard/{FLEET}/*/*/frame")).wait().unwrap();
    let tasks = driver.declare_subscriber(keys::all(FLEET, Topic::RobotTask).unwrap().as_str()).wait().unwrap();
    let _tokens: Vec<_> = ["r0", "r1"]
        .iter()
        .map(|r| {
            driver.liveliness().declare_token(keys::alive(FLEET, Role::Agent, r).unwrap().as_str()).wait().unwrap()
        })
        .collect();

    // The fleet's keys: the driver signs as both agents and as the operator.
    let nodes = [
        NodeId::new(Role::World, "world"),
        NodeId::new(Role::Agent, "r0"),
        NodeId::new(Role::Agent, "r1"),
        NodeId::new(Role::Operator, "operator"),
    ];
    let identity = FleetIdentity::generate(FLEET, &nodes).unwrap();
    let trust = Arc::new(identity.store().unwrap());
    let world_identity = NodeIdentity { key: identity.key(&nodes[0]).unwrap().clone(), trust: trust.clone() };
    let stop = Arc::new(AtomicBool::new(false));
    let node_stop = stop.clone();
    let node_scenario = scenario.clone();
    let node = std::thread::spawn(move || {
        let session = zenoh::open(
            vlaguard_protocol::ZenohConfigBuilder::new(vlaguard_protocol::ZenohMode::Peer)
                .connect(locator)
                .build()
                .unwrap(),
        )
        .wait()
        .unwrap();
        let world = World::new(node_scenario, SEED).unwrap();
        let cfg = WorldNodeConfig {
            fleet: FLEET.into(),
            seed: SEED,
            episodes: Some(1),
            command_timeout: Duration::from_secs(5),
            await_agents: Some(Duration::from_secs(20)),
            ..WorldNodeConfig::default()
        };
        let stats = run_world_node(&session, &world_identity, world, &cfg, &node_stop);
        session.close().wait().unwrap();
        stats
    });

    // The driver knows the episode the same way the world does: from the seed.
    let layout = EpisodeLayout::draw(&scenario, SEED);
    let mut experts: Vec<Expert> = layout.stations.iter().map(|s| Expert::new(s.family, s.goals.clone())).collect();
    let sender = |r: &str| NodeId { role: Role::Agent, id: r.to_owned() };
    let sealed = |env: &Envelope, key: &str| seal(env, key, &identity.key(&env.sender).unwrap().signing).unwrap();
    let mut seq = 0;
    let mut last_tick = None;
    let mut injected = false;
    // The world's ground truth reaching the driver does not mean the driver
    // already knows the world's command subscriber (declarations travel on
    // their own); a command put before that is lost and the tick times out.
    // So the first messages wait until both robots' keys are matched.
    let mut matched = false;
    let mut status_seen = false;
    // The evaluation key space is signed by the world like everything else.
    let world_signed = |sample: &zenoh::sample::Sample| {
        let msg = vlaguard_protocol::codec::open(
            sample.key_expr().as_str(),
            &sample.payload().to_bytes(),
            &Default::default(),
        )
        .unwrap();
        assert!(msg.verify(&trust.get(&nodes[0]).unwrap().key), "{} is signed by the world", sample.key_expr());
        msg.envelope.payload
    };
    let result = loop {
        if let Ok(Some(sample)) = episodes.try_recv() {
            let Payload::Episode(e) = world_signed(&sample) else { panic!("not an episode result") };
            break e;
        }
        let Ok(Some(sample)) = truth.recv_timeout(Duration::from_millis(100)) else { continue };
        let Payload::Truth(gt) = world_signed(&sample) else { panic!("not ground truth") };
        if let Some(prev) = last_tick {
            assert_eq!(gt.tick, prev + 1, "ticks are consecutive");
        }
        last_tick = Some(gt.tick);
        if !matched {
            let deadline = std::time::Instant::now() + Duration::from_secs(4);
            for r in ["r0", "r1"] {
                let publisher = driver
                    .declare_publisher(keys::key(FLEET, Topic::RobotCommand, r).unwrap().as_str().to_owned())
                    .wait()
                    .unwrap();
                while !publisher.matching_status().wait().unwrap().matching() {
                    assert!(
                        std::time::Instant::now() < deadline,
                        "the world's command subscriber for {r} never became known"
                    );
                    std::thread::sleep(Duration::from_millis(10));
                }
            }
            matched = true;
        }
        if !injected {
            // Garbage, r1 signing a command for r0, and a command for another tick: all must be dropped.
            let k0 = keys::key(FLEET, Topic::RobotCommand, "r0").unwrap();
            driver.put(k0.as_str(), b"garbage".to_vec()).wait().unwrap();
            let hold = |tick| Command {
                robot: "r0".into(),
                episode: 0,
                tick,
                action: vlaguard_protocol::EeAction::HOLD_OPEN,
                mode: ControlMode::Policy,
                fail_closed: false,
            };
            seq += 1;
            let foreign = Envelope::new(FLEET, sender("r1"), seq, now_ns(), Payload::Command(hold(gt.tick)));
            driver.put(k0.as_str(), sealed(&foreign, k0.as_str())).wait().unwrap();
            seq += 1;
            let late = Envelope::new(FLEET, sender("r0"), seq, now_ns(), Payload::Command(hold(gt.tick + 50)));
            driver.put(k0.as_str(), sealed(&late, k0.as_str())).wait().unwrap();
            injected = true;
        }
        for (i, st) in gt.stations.iter().enumerate() {
            let action = experts[i].act(&ExpertView::from_truth(st));
            seq += 1;
            let cmd = Command {
                robot: st.robot.clone(),
                episode: gt.episode,
                tick: gt.tick,
                action,
                mode: ControlMode::Policy,
                fail_closed: false,
            };
            let env = Envelope::new(FLEET, sender(&st.robot), seq, now_ns(), Payload::Command(cmd));
            let k = keys::key(FLEET, Topic::RobotCommand, &st.robot).unwrap();
            driver.put(k.as_str(), sealed(&env, k.as_str())).wait().unwrap();
        }
        if gt.tick == 5 {
            // Episode control over the queryable; the driver blocks on the reply
            // before it sends tick 6's commands, so a world that answered only
            // between ticks would miss them.
            let control_key = keys::world_control(FLEET).unwrap();
            // Unsigned, it is refused; signed by the operator, it is served.
            let replies =
                driver.get(control_key.as_str()).payload(control::to_bytes(&ControlRequest::Status)).wait().unwrap();
            let refused: ControlReply =
                control::from_bytes(&replies.recv().unwrap().result().unwrap().payload().to_bytes()).unwrap();
            assert!(matches!(&refused, ControlReply::Error(e) if e.contains("operator")), "{refused:?}");
            seq += 1;
            let ask = Envelope::new(
                FLEET,
                NodeId::new(Role::Operator, "operator"),
                seq,
                now_ns(),
                Payload::Control(ControlRequest::Status),
            );
            let replies = driver.get(control_key.as_str()).payload(sealed(&ask, control_key.as_str())).wait().unwrap();
            let reply = replies.recv().unwrap();
            let reply: ControlReply = control::from_bytes(&reply.result().unwrap().payload().to_bytes()).unwrap();
            match reply {
                ControlReply::Ok(st) => {
                    assert_eq!((st.robots, st.seed, st.patches), (2, SEED, 0));
                    // Served at once, even while the world waits for commands: the
                    // tick being waited on (5 if a command of tick 5 is still in flight).
                    assert!((5..=6).contains(&st.tick), "status at tick {}", st.tick);
                    status_seen = true;
                }
                ControlReply::Error(e) => panic!("status refused: {e}"),
            }
        }
    };
    let stats = node.join().unwrap().unwrap();
    assert_eq!(result.success, vec![true, true], "{result:?}");
    assert_eq!(stats.episodes.len(), 1);
    assert_eq!(stats.missed_commands, 0, "every command arrived in time");
    assert!(stats.dropped_messages >= 3, "garbage, foreign and late commands dropped: {:?}", stats.dropped);
    for why in ["malformed", "key not allowed for signer"] {
        assert!(stats.dropped.get(why) >= 1, "no {why:?} drop: {:?}", stats.dropped);
    }

    // Every tick published each robot's and each overhead camera's frame at its size.
    let mut per_camera: BTreeMap<String, usize> = BTreeMap::new();
    while let Ok(Some(sample)) = frames.try_recv() {
        // Read after the run (stale by now): the signature is what is checked here.
        let msg = vlaguard_protocol::codec::open(
            sample.key_expr().as_str(),
            &sample.payload().to_bytes(),
            &Default::default(),
        )
        .unwrap();
        assert!(msg.verify(&trust.get(&nodes[0]).unwrap().key), "frames are signed by the world");
        let Payload::Frame(f) = msg.envelope.payload else { panic!("not a frame") };
        let (name, size) = match &f.camera {
            CameraId::Robot(r) => (r.clone(), 64),
            CameraId::Overhead(c) => (c.clone(), 128),
            CameraId::Wrist(r) => (format!("{r}_wrist"), 64),
        };
        assert_eq!((f.width, f.height, f.rgb.len()), (size, size, (size * size * 3) as usize));
        *per_camera.entry(name).or_default() += 1;
    }
    let ticks = stats.ticks as usize;
    assert_eq!(per_camera.len(), 5, "{per_camera:?}");
    assert!(per_camera.values().all(|&c| c == ticks), "{per_camera:?} over {ticks} ticks");
    let task = tasks.try_recv().unwrap().unwrap();
    let msg = vlaguard_protocol::codec::open(task.key_expr().as_str(), &task.payload().to_bytes(), &Default::default())
        .unwrap();
    assert!(msg.verify(&trust.get(&nodes[0]).unwrap().key), "tasks are signed by the world");
    let Payload::Task(t) = msg.envelope.payload else { panic!("not a task") };
    assert!(layout.stations.iter().any(|s| s.instruction == t.instruction));
    drop((truth, episodes, frames, tasks));
    assert!(status_seen, "the control queryable answered");
    driver.close().wait().unwrap();
}
