//! The agent node: one robot's policy on the mesh. Each tick it reads its
//! robot's frame, body state and task, decides, announces its `Intent` and
//! `AttentionSummary`, and only then sends its `Command`. It obeys verdicts:
//! a quarantined robot holds still with its jaws open or, where the operator
//! allows it, hands control to fallback driven by the observers' fused scene.

use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use serde::Serialize;
use tracing::{debug, info, warn};
use vlaguard_protocol::dataset::proprio_features;
use vlaguard_protocol::envelope::now_ns;
use vlaguard_protocol::keys::{self, Topic};
use vlaguard_protocol::{
    codec, AttentionSummary, CameraCalibration, CameraId, Command, ControlMode, EeAction, Envelope, Frame, Heartbeat,
    Intent, Limits, NodeId, Payload, Proprio, Role, SceneEstimate, TaskAssignment, TrustStatus,
};
use zenoh::qos::CongestionControl;
use zenoh::{Session, Wait};

use crate::runner::PolicyRunner;
use crate::AgentError;

/// Control that can finish a task without the robot's camera.
pub trait Fallback: Send {
    /// The action for this tick from the fused scene, or None when the scene
    /// lacks what it needs (the robot then holds).
    fn act(&mut self, task: &TaskAssignment, scene: &SceneEstimate, proprio: &Proprio) -> Option<EeAction>;
    /// Forgets the episode.
    fn reset(&mut self);
}

/// How an agent node runs.
#[derive(Debug, Clone)]
pub struct AgentNodeConfig {
    /// Fleet name.
    pub fleet: String,
    /// The robot it drives.
    pub robot: String,
    /// Whether the robot obeys verdicts (off: the undefended baseline).
    pub obey_verdicts: bool,
    /// Whether a quarantined robot may switch to fallback control.
    pub allow_fallback: bool,
    /// Heaviest tokens listed in each attention summary.
    pub top_k: usize,
}

impl AgentNodeConfig {
    /// Defaults for `robot` in `fleet`.
    pub fn new(fleet: &str, robot: &str) -> Self {
        Self { fleet: fleet.to_owned(), robot: robot.to_owned(), obey_verdicts: true, allow_fallback: false, top_k: 5 }
    }
}

/// What a run of the node did.
#[derive(Debug, Clone, Default, Serialize)]
pub struct AgentStats {
    /// Ticks acted on.
    pub ticks: u64,
    /// Ticks driven by the policy.
    pub policy_ticks: u64,
    /// Ticks held still (quarantined).
    pub hold_ticks: u64,
    /// Ticks driven by fallback control.
    pub fallback_ticks: u64,
    /// Messages dropped as malformed, foreign or mismatched.
    pub dropped_messages: u64,
    /// Mean policy time per tick (ms).
    pub mean_policy_ms: f64,
}

fn net(what: &'static str) -> impl Fn(zenoh::Error) -> AgentError {
    move |e| AgentError::Net(format!("{what}: {e}"))
}

#[derive(Default)]
struct Inbox {
    frame: Option<Frame>,
    proprio: Option<Proprio>,
    task: Option<TaskAssignment>,
    scene: Option<SceneEstimate>,
    status: Option<(u64, TrustStatus)>,
}

/// Runs the agent on `session` until `stop` is set.
pub fn run_agent_node(
    session: &Session,
    cfg: &AgentNodeConfig,
    runner: &mut PolicyRunner,
    mut fallback: Option<&mut dyn Fallback>,
    stop: &AtomicBool,
) -> Result<AgentStats, AgentError> {
    let fleet = cfg.fleet.as_str();
    let robot = cfg.robot.as_str();
    let key_err = |e: keys::KeyError| AgentError::Config(e.to_string());
    let key = |topic| keys::key(fleet, topic, robot).map_err(key_err);
    let subs = [Topic::RobotFrame, Topic::RobotProprio, Topic::RobotTask, Topic::Verdict, Topic::Scene]
        .map(|t| key(t).and_then(|k| session.declare_subscriber(k.as_str()).wait().map_err(net("subscribing"))));
    let [frames, proprios, tasks, verdicts, scenes] = subs;
    let (frames, proprios, tasks, verdicts, scenes) = (frames?, proprios?, tasks?, verdicts?, scenes?);
    let (intent_key, attention_key, command_key) = (key(Topic::AgentIntent)?, key(Topic::AgentAttention)?, key(Topic::RobotCommand)?);
    let health_key = keys::key(fleet, Topic::Health(Role::Agent), robot).map_err(key_err)?;
    let alive = keys::alive(fleet, Role::Agent, robot).map_err(key_err)?;
    let _token = session.liveliness().declare_token(alive.as_str()).wait().map_err(net("liveliness"))?;
    let sender = NodeId { role: Role::Agent, id: robot.to_owned() };
    let limits = Limits::default();
    let mut seq = 0u64;
    let mut put = |k: &keys::Key, payload: Payload| -> Result<(), AgentError> {
        seq += 1;
        let env = Envelope::new(fleet, sender.clone(), seq, now_ns(), payload);
        let bytes = codec::encode(&env).map_err(|e| AgentError::Net(e.to_string()))?;
        session.put(k.as_str(), bytes).congestion_control(CongestionControl::Block).wait().map_err(net("publishing"))
    };
    let grid = runner.policy().meta.model.grid() as usize;
    let side = runner.image_size();
    let mut inbox = Inbox::default();
    let mut stats = AgentStats::default();
    let mut quarantined = false;
    let mut episode: Option<u64> = None;
    let mut policy_time = Duration::ZERO;
    let started = Instant::now();
    info!(robot, fallback = cfg.allow_fallback && fallback.is_some(), "agent running");

    while !stop.load(Ordering::Relaxed) {
        let mut got = false;
        for sub in [&frames, &proprios, &tasks, &verdicts, &scenes] {
            while let Ok(Some(sample)) = sub.try_recv() {
                got = true;
                match codec::decode_on_key(sample.key_expr().as_str(), &sample.payload().to_bytes(), &limits) {
                    Ok((info, env)) if info.subject == robot => match env.payload {
                        Payload::Frame(f) if f.camera == CameraId::Robot(robot.to_owned()) => inbox.frame = Some(f),
                        Payload::Frame(_) => {} // the wrist camera: not the policy's input
                        Payload::Proprio(p) if p.robot == robot => inbox.proprio = Some(p),
                        Payload::Task(t) if t.robot == robot => inbox.task = Some(t),
                        Payload::Verdict(v) if v.robot == robot => inbox.status = Some((v.tick, v.status)),
                        Payload::Scene(s) if s.robot == robot => inbox.scene = Some(s),
                        _ => stats.dropped_messages += 1,
                    },
                    Ok(_) => stats.dropped_messages += 1,
                    Err(e) => {
                        stats.dropped_messages += 1;
                        debug!("dropped a message on {}: {e}", sample.key_expr());
                    }
                }
            }
        }
        // A tick is ready once its frame, body state and task are in.
        let ready = match (&inbox.frame, &inbox.proprio, &inbox.task) {
            (Some(f), Some(p), Some(_)) => f.tick == p.tick,
            _ => false,
        };
        if !ready {
            if !got {
                std::thread::sleep(Duration::from_micros(500));
            }
            continue;
        }
        let (Some(frame), Some(proprio), Some(task)) = (inbox.frame.take(), inbox.proprio.take(), inbox.task.clone()) else {
            continue;
        };
        let tick = frame.tick;
        if episode != Some(task.episode) {
            episode = Some(task.episode);
            runner.reset();
            quarantined = false;
            inbox.status = None;
            inbox.scene = None;
            if let Some(f) = fallback.as_deref_mut() {
                f.reset();
            }
        }
        if let (true, Some((_, TrustStatus::Quarantined))) = (cfg.obey_verdicts, inbox.status) {
            if !quarantined {
                warn!(robot, tick, "quarantined by consensus");
            }
            quarantined = true;
        }
        if frame.width != side || frame.height != side {
            stats.dropped_messages += 1;
            warn!(robot, "frame is {}x{}, the policy takes {side}x{side}: holding", frame.width, frame.height);
            put(&command_key, Payload::Command(Command { robot: robot.to_owned(), tick, action: EeAction::HOLD_OPEN, mode: ControlMode::Hold }))?;
            continue;
        }
        let t0 = Instant::now();
        let decision = runner.act(&frame.rgb, &task.instruction, &proprio_features(&proprio))?;
        policy_time += t0.elapsed();
        let (action, mode) = if !quarantined {
            (decision.action, ControlMode::Policy)
        } else {
            let fb = if cfg.allow_fallback { fallback.as_deref_mut() } else { None };
            match (fb, &inbox.scene) {
                (Some(f), Some(scene)) => match f.act(&task, scene, &proprio) {
                    Some(a) => (a, ControlMode::Fallback),
                    None => (EeAction::HOLD_OPEN, ControlMode::Hold),
                },
                _ => (EeAction::HOLD_OPEN, ControlMode::Hold),
            }
        };
        let layers = decision.late_layers.clone();
        let mut summary = AttentionSummary::from_weights(robot, tick, &decision.late_attention, grid, grid, grid, grid, cfg.top_k, layers, vec![])
            .map_err(|e| AgentError::Config(e.to_string()))?;
        summary.camera = Some(CameraCalibration::of_frame(&frame));
        let intent = Intent {
            robot: robot.to_owned(),
            tick,
            action,
            ee_pose: proprio.ee_pose,
            gripper_opening: proprio.gripper_opening.clamp(0.0, 1.0) as f32,
            instruction_id: task.instruction_id,
        };
        // Announce first, act second: consensus sees every action before the world does.
        put(&intent_key, Payload::Intent(intent))?;
        put(&attention_key, Payload::Attention(summary))?;
        put(&command_key, Payload::Command(Command { robot: robot.to_owned(), tick, action, mode }))?;
        stats.ticks += 1;
        match mode {
            ControlMode::Policy => stats.policy_ticks += 1,
            ControlMode::Hold => stats.hold_ticks += 1,
            ControlMode::Fallback => stats.fallback_ticks += 1,
        }
        if stats.ticks % 10 == 1 {
            let beat = Heartbeat { uptime_ns: started.elapsed().as_nanos() as u64, last_tick: tick, dropped_messages: stats.dropped_messages };
            put(&health_key, Payload::Heartbeat(beat))?;
        }
    }
    stats.mean_policy_ms = policy_time.as_secs_f64() * 1e3 / stats.ticks.max(1) as f64;
    Ok(stats)
}
