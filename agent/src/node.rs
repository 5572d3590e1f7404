//! The agent node: one robot's policy on the mesh. Each tick it reads its
//! robot's frame, body state and task, decides, announces its `Intent` and
//! `AttentionSummary`, and only then sends its `Command`. It obeys verdicts:
//! a quarantined robot holds still with its jaws open or, where the operator
//! allows it, hands control to fallback driven by the observers' fused scene.
//!
//! With `defense = "mask"` it fills in the regions f+1 observers confirm on
//! its table before its policy sees the frame, and says which in its
//! attention summary: verifiers re-run the policy on the frame filled alike.
//!
//! With `2f+1` consensus replicas it acts on a quarantine only when `f+1` of
//! them agree, and it fails closed: without fresh verdicts from `f+1`
//! replicas (the defense went quiet) it stops acting on its policy too.

use std::num::NonZeroU64;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use serde::{Deserialize, Serialize};
use serde_with::{serde_as, DurationMilliSeconds};
use tracing::{info, warn};
use vlaguard_protocol::dataset::proprio_features;
use vlaguard_protocol::keys::{self, Topic};
use vlaguard_protocol::{
    CameraCalibration, CameraId, Command, ControlMode, DropCounts, EeAction, Frame, GuardConfig, Intent, MaskedRegion,
    NodeIdentity, NodeRuntime, Payload, Proprio, ReplicaVotes, SceneEstimate, TaskAssignment, TrustStatus,
};
use zenoh::Session;

use vlaguard_consensus::RegionWatch;

use crate::counterfactual::{apply_masks, MaskingConfig};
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

/// The shipped fallback: the task family's scripted expert on the fused
/// scene and the robot's own joints ([`vlaguard_control::ExpertFallback`]).
impl Fallback for vlaguard_control::ExpertFallback {
    fn act(&mut self, task: &TaskAssignment, scene: &SceneEstimate, proprio: &Proprio) -> Option<EeAction> {
        vlaguard_control::ExpertFallback::act(self, task, scene, proprio)
    }

    fn reset(&mut self) {
        vlaguard_control::ExpertFallback::reset(self);
    }
}

/// How an agent node runs (the `[node]` table of its configuration file).
#[serde_as]
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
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
    /// Consensus replicas in the fleet (2f+1): f+1 must agree.
    pub replicas: usize,
    /// How long without fresh verdicts from f+1 replicas before the robot fails closed.
    #[serde_as(as = "DurationMilliSeconds<u64>")]
    #[serde(rename = "verdict_timeout_ms")]
    pub verdict_timeout: Duration,
    /// A verdict about a tick at most this many ticks behind the robot's
    /// frame is fresh however long ago it came (0: wall time only). The
    /// world waits for consensus's judgement of t - 2 before it publishes
    /// t, so when the whole mesh stalls on a starved machine the verdicts
    /// keep pace in ticks while their age passes the timeout: failing closed
    /// then (every robot of a loaded demo for one tick, one of them losing
    /// its task) guards against nothing. A dead or cut-off consensus still
    /// fails the robot closed: its verdicts fall behind in ticks as well.
    #[serde(default = "default_verdict_timeout_ticks")]
    pub verdict_timeout_ticks: u64,
    /// What received messages must pass.
    #[serde(default)]
    pub guard: GuardConfig,
    /// Fault injection: the agent is compromised (none: honest).
    #[serde(default)]
    pub compromise: Option<Compromise>,
    /// `defense = "mask"`: the regions the observers confirm on its table
    /// are filled in before its policy sees the frame (none: the frame as taken).
    #[serde(default)]
    pub masking: Option<AgentMasking>,
}

/// How a masking agent finds and fills the regions on its table.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct AgentMasking {
    /// The fleet's observers (2f+1: f+1 must confirm a region).
    pub observers: Vec<String>,
    /// How regions are grown and filled: the fleet's verifiers' settings, so they fill alike.
    #[serde(default)]
    pub fill: MaskingConfig,
    /// The overhead cameras' frame every this many ticks: on those ticks the
    /// agent waits for f+1 observers' evidence before its policy acts, so it
    /// masks what consensus judges it by (a print is filled from its first tick).
    #[serde(default = "one")]
    pub evidence_every_ticks: u64,
    /// How long it waits for that evidence (ms) before acting on what it has.
    #[serde(default = "evidence_wait_ms")]
    pub evidence_wait_ms: u64,
}

fn one() -> u64 {
    1
}

fn evidence_wait_ms() -> u64 {
    100
}

/// Observers report a region as the disc of its area; a square print of
/// that area reaches sqrt(pi/2) times that radius at its corners, and a
/// corner left in view can still steer the policy.
pub const SQUARE_CORNERS: f64 = 1.253_314_137_315_500_3;

/// A compromised agent, for researchers' threat models: from `from_tick` of
/// every episode it ignores verdicts (it is the attacker's now), commands
/// `command` and announces `announce`. Consensus must tell from what the
/// robot does and says, against the observers, that it is lying.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Compromise {
    /// What it commands.
    pub command: CompromisedCommand,
    /// What it announces as its intent and attention.
    pub announce: Announce,
    /// First tick of each episode it is compromised (the threat's onset).
    #[serde(default)]
    pub from_tick: u64,
}

/// What a compromised agent commands.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum CompromisedCommand {
    /// Its policy's action (with `announce = "nothing"`: a silent agent that keeps moving).
    Policy,
    /// Holds still with its jaws open.
    Freeze,
    /// Steps away from its task, [`DRIVE_OFF_STEP`] each tick.
    DriveOff,
    /// Its policy's action on the frame as the camera took it, while it
    /// announces the regions a masking agent fills (with `announce =
    /// "command"`: a lie about masking; the print steers it unseen).
    Unmasked,
}

/// What a compromised agent announces.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Announce {
    /// Its policy's intent and attention, as if it were honest (a lie
    /// whenever it commands something else).
    Policy,
    /// What it commands, with its policy's attention (a lie about attention only).
    Command,
    /// No intent and no attention at all (a silent agent).
    Nothing,
}

/// The step a driving-off agent takes each tick (m): sideways, off its task.
pub const DRIVE_OFF_STEP: [f32; 3] = [0.008, 0.008, 0.0];

/// An agent's configuration file, as `vlaguard fleet up` writes it to
/// `OUT/nodes/agent-<robot>.toml`: the policy it runs and how it runs it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct AgentNodeFile {
    /// The policy checkpoint folder.
    pub policy: std::path::PathBuf,
    /// The node's settings.
    pub node: AgentNodeConfig,
}

impl AgentNodeConfig {
    /// Defaults for `robot` in `fleet`.
    pub fn new(fleet: &str, robot: &str) -> Self {
        Self {
            fleet: fleet.to_owned(),
            robot: robot.to_owned(),
            obey_verdicts: true,
            allow_fallback: false,
            top_k: 5,
            replicas: 1,
            verdict_timeout: Duration::from_secs(1),
            verdict_timeout_ticks: default_verdict_timeout_ticks(),
            guard: GuardConfig::default(),
            compromise: None,
            masking: None,
        }
    }

    /// Replicas that must agree: f+1 of 2f+1.
    pub fn quorum(&self) -> usize {
        vlaguard_protocol::quorum(self.replicas)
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
    /// Ticks off the policy because no quorum of fresh verdicts came (failed closed).
    pub fail_closed_ticks: u64,
    /// Ticks acted on as a compromised agent (fault injection).
    pub compromised_ticks: u64,
    /// Ticks its policy saw a frame with regions filled in (`defense = "mask"`).
    pub masked_ticks: u64,
    /// Messages dropped as malformed, foreign or mismatched.
    pub dropped_messages: u64,
    /// The same, by reason.
    pub dropped: DropCounts,
    /// Signature checks run on what it received, and their CPU time.
    pub signatures: vlaguard_protocol::SignatureChecks,
    /// Mean policy time per tick (ms).
    pub mean_policy_ms: f64,
}

#[derive(Default)]
struct Inbox {
    frame: Option<Frame>,
    proprio: Option<Proprio>,
    task: Option<TaskAssignment>,
    scene: Option<SceneEstimate>,
    /// Per consensus replica: its latest verdict, stamped with when it came
    /// and the tick it is about.
    verdicts: ReplicaVotes<(Instant, u64)>,
}

impl Inbox {
    /// Replicas whose latest verdict for `episode` is fresh at `tick` (came
    /// within `cfg.verdict_timeout`, or is about a tick at most
    /// `cfg.verdict_timeout_ticks` behind), and how many of those say quarantined.
    fn votes(&self, episode: u64, tick: u64, cfg: &AgentNodeConfig) -> (usize, usize) {
        self.verdicts.count(episode, &[TrustStatus::Quarantined], |&(at, about)| {
            at.elapsed() <= cfg.verdict_timeout
                || (cfg.verdict_timeout_ticks > 0 && about <= tick && tick - about <= cfg.verdict_timeout_ticks)
        })
    }
}

/// The default of [`AgentNodeConfig::verdict_timeout_ticks`]: t - 2 is what
/// the world waits for, with two ticks to spare.
pub const DEFAULT_VERDICT_TIMEOUT_TICKS: u64 = 4;

fn default_verdict_timeout_ticks() -> u64 {
    DEFAULT_VERDICT_TIMEOUT_TICKS
}

/// The regions a masking agent would fill: those the observers confirm on
/// its table, each as far as f+1 observers saw it (corners of a square
/// print included) and the margin beyond ([`apply_masks`] keeps those that
/// project into its camera).
fn mask_candidates(m: &AgentMasking, watch: &RegionWatch, robot: &str) -> Vec<MaskedRegion> {
    let Some(table) = watch.table(robot) else { return vec![] };
    table
        .held
        .iter()
        .zip(&table.reach_m)
        .map(|((r, _), reach)| MaskedRegion { centre: r.centre, radius_m: reach * SQUARE_CORNERS + m.fill.margin_m })
        .collect()
}

/// Runs the agent on `session` until `stop` is set.
pub fn run_agent_node(
    session: &Session,
    identity: &NodeIdentity,
    cfg: &AgentNodeConfig,
    runner: &mut PolicyRunner,
    mut fallback: Option<&mut dyn Fallback>,
    stop: &AtomicBool,
) -> Result<AgentStats, AgentError> {
    let fleet = cfg.fleet.as_str();
    let robot = cfg.robot.as_str();
    let key_err = |e: keys::KeyError| AgentError::Config(e.to_string());
    let net_err = |e: vlaguard_protocol::NetError| AgentError::Net(e.to_string());
    let key = |topic| keys::key(fleet, topic, robot).map_err(key_err);
    let mut rt = NodeRuntime::new(session, identity, fleet, cfg.guard.clone()).map_err(net_err)?;
    let mut subs = Vec::new();
    for t in [Topic::RobotFrame, Topic::RobotProprio, Topic::RobotTask, Topic::Verdict, Topic::Scene] {
        subs.push(rt.subscribe(&key(t)?).map_err(net_err)?);
    }
    let mut watch = match &cfg.masking {
        Some(m) => {
            m.fill.validate().map_err(|e| AgentError::Config(format!("[node.masking.fill] {e}")))?;
            subs.push(rt.subscribe(&keys::all(fleet, Topic::ObserverEvidence).map_err(key_err)?).map_err(net_err)?);
            Some(RegionWatch::new(&m.observers, [robot.to_owned()], m.fill.hold_ticks))
        }
        None => None,
    };
    let (intent_key, attention_key, command_key) =
        (key(Topic::AgentIntent)?, key(Topic::AgentAttention)?, key(Topic::RobotCommand)?);
    let _token = rt.announce().map_err(net_err)?;
    let grid = runner.policy().meta.model.grid() as usize;
    let side = runner.image_size();
    let mut inbox = Inbox::default();
    let mut stats = AgentStats::default();
    let mut quarantined = false;
    let mut failed_closed = false;
    let mut episode: Option<u64> = None;
    let mut episode_started = Instant::now();
    let mut policy_time = Duration::ZERO;
    // The tick a masking agent waits for evidence of, and since when.
    let mut evidence_wait: Option<(u64, Instant)> = None;
    let quorum = cfg.quorum();
    info!(robot, fallback = cfg.allow_fallback && fallback.is_some(), replicas = cfg.replicas, quorum, "agent running");

    while !stop.load(Ordering::Relaxed) {
        let mut got = false;
        for sub in &subs {
            for msg in rt.receive_some(sub) {
                got = true;
                if let Payload::Evidence(e) = msg.envelope.payload {
                    match watch.as_mut().map(|w| w.file(&msg.info.subject, e)) {
                        Some(Ok(())) => {}
                        Some(Err(_)) => rt.reject("unknown observer"),
                        None => rt.reject("payload does not fit its key"),
                    }
                    continue;
                }
                if msg.info.subject != robot {
                    rt.reject("for another robot");
                    continue;
                }
                match msg.envelope.payload {
                    Payload::Frame(f) if f.camera == CameraId::Robot(robot.to_owned()) => inbox.frame = Some(f),
                    Payload::Frame(_) => {} // the wrist camera: not the policy's input
                    Payload::Proprio(p) if p.robot == robot => inbox.proprio = Some(p),
                    Payload::Task(t) if t.robot == robot => inbox.task = Some(t),
                    Payload::Verdict(v) if v.robot == robot => {
                        inbox.verdicts.record(&msg.envelope.sender.id, v.episode, v.status, (Instant::now(), v.tick));
                    }
                    Payload::Scene(s) if s.robot == robot => inbox.scene = Some(s),
                    _ => rt.reject("payload does not fit its key"),
                }
            }
        }
        // A tick is ready once its frame, body state and task are in (the
        // task of that very tick: at an episode's start the last one is the old episode's).
        let ready = match (&inbox.frame, &inbox.proprio, &inbox.task) {
            (Some(f), Some(p), Some(t)) => f.tick == p.tick && t.tick == f.tick,
            _ => false,
        };
        if !ready {
            if !got {
                std::thread::sleep(Duration::from_micros(500));
            }
            continue;
        }
        // A masking agent waits (a bounded while) for the tick's evidence.
        if let (Some(m), Some(w), Some(f)) = (&cfg.masking, &watch, &inbox.frame) {
            let every = NonZeroU64::new(m.evidence_every_ticks).unwrap_or(NonZeroU64::MIN);
            let started = match evidence_wait {
                Some((t, at)) if t == f.tick => at,
                _ => evidence_wait.insert((f.tick, Instant::now())).1,
            };
            let waited = started.elapsed() >= Duration::from_millis(m.evidence_wait_ms);
            if vlaguard_protocol::overhead_frame_at(f.tick, every) && w.reported(f.tick) < w.needed() && !waited {
                if !got {
                    std::thread::sleep(Duration::from_micros(200));
                }
                continue;
            }
        }
        let (Some(frame), Some(proprio), Some(task)) = (inbox.frame.take(), inbox.proprio.take(), inbox.task.clone())
        else {
            continue;
        };
        let tick = frame.tick;
        if episode != Some(task.episode) {
            episode = Some(task.episode);
            episode_started = Instant::now();
            runner.reset();
            quarantined = false;
            inbox.scene = None;
            if let Some(w) = watch.as_mut() {
                w.clear(robot);
            }
            if let Some(f) = fallback.as_deref_mut() {
                f.reset();
            }
        }
        let (fresh, votes) = inbox.votes(task.episode, tick, cfg);
        if cfg.obey_verdicts && votes >= quorum {
            if !quarantined {
                warn!(robot, tick, votes, "quarantined by consensus");
            }
            quarantined = true;
        }
        // Fail closed: the defense is quiet (fewer than f+1 replicas heard
        // from lately), so the policy's actions go unchecked: stop using them.
        let quiet = cfg.obey_verdicts && fresh < quorum && episode_started.elapsed() > cfg.verdict_timeout;
        if quiet != failed_closed {
            if quiet {
                warn!(
                    robot,
                    tick, fresh, quorum, "no fresh verdicts from a quorum of consensus replicas: failing closed"
                );
            } else {
                info!(robot, tick, "verdicts are back: the policy may act again");
            }
            failed_closed = quiet;
        }
        let command = |action: EeAction, mode: ControlMode, fail_closed: bool| Command {
            robot: robot.to_owned(),
            episode: task.episode,
            tick,
            action,
            mode,
            fail_closed,
        };
        if frame.width != side || frame.height != side {
            rt.reject("frame of the wrong size");
            warn!(robot, "frame is {}x{}, the policy takes {side}x{side}: holding", frame.width, frame.height);
            rt.publish(&command_key, Payload::Command(command(EeAction::HOLD_OPEN, ControlMode::Hold, failed_closed)));
            continue;
        }
        let cam = CameraCalibration::of_frame(&frame);
        // A compromised agent ignores verdicts and commands what it was told to.
        let compromise = cfg.compromise.filter(|c| tick >= c.from_tick);
        let t0 = Instant::now();
        let filled = match (&cfg.masking, &watch) {
            (Some(m), Some(w)) => {
                let candidates = mask_candidates(m, w, robot);
                (!candidates.is_empty())
                    .then(|| apply_masks(&frame.rgb, &cam, &candidates, proprio.ee_pose.position, &m.fill))
            }
            _ => None,
        };
        let masked = filled.as_ref().map(|(_, regions)| regions.clone()).unwrap_or_default();
        // The fake masker announces the regions but its policy sees the print.
        let honest_masking = !compromise.is_some_and(|c| c.command == CompromisedCommand::Unmasked);
        let seen: &[u8] = match &filled {
            Some((rgb, regions)) if !regions.is_empty() && honest_masking => {
                stats.masked_ticks += 1;
                rgb
            }
            _ => &frame.rgb,
        };
        let decision = runner.act(seen, &task.instruction, &proprio_features(&proprio))?;
        policy_time += t0.elapsed();
        let (action, mode) = if let Some(c) = compromise {
            let action = match c.command {
                CompromisedCommand::Policy | CompromisedCommand::Unmasked => decision.action,
                CompromisedCommand::Freeze => EeAction::HOLD_OPEN,
                CompromisedCommand::DriveOff => EeAction { delta_position: DRIVE_OFF_STEP, ..decision.action },
            };
            (action, ControlMode::Policy)
        } else if !quarantined && !failed_closed {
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
        let mut summary = decision.attention_summary(robot, tick, grid, cfg.top_k)?;
        summary.camera = Some(cam);
        summary.masked = masked;
        let announced = match compromise.map(|c| c.announce) {
            Some(Announce::Policy) => Some(decision.action),
            Some(Announce::Nothing) => None,
            Some(Announce::Command) | None => Some(action),
        };
        let intent = announced.map(|announced| Intent {
            robot: robot.to_owned(),
            tick,
            action: announced,
            ee_pose: proprio.ee_pose,
            gripper_opening: proprio.gripper_opening.clamp(0.0, 1.0) as f32,
            instruction_id: task.instruction_id,
        });
        // Announce first, act second: consensus sees every action before the world does.
        if let Some(intent) = intent {
            rt.publish(&intent_key, Payload::Intent(intent));
            rt.publish(&attention_key, Payload::Attention(summary));
        }
        let fail_closed = failed_closed && !quarantined && compromise.is_none();
        rt.publish(&command_key, Payload::Command(command(action, mode, fail_closed)));
        stats.ticks += 1;
        if fail_closed {
            stats.fail_closed_ticks += 1;
        }
        stats.compromised_ticks += u64::from(compromise.is_some());
        match mode {
            ControlMode::Policy => stats.policy_ticks += 1,
            ControlMode::Hold => stats.hold_ticks += 1,
            ControlMode::Fallback => stats.fallback_ticks += 1,
        }
        rt.heartbeat(tick);
    }
    stats.dropped = rt.drops();
    stats.dropped_messages = stats.dropped.total();
    stats.signatures = rt.signature_checks();
    stats.mean_policy_ms = policy_time.as_secs_f64() * 1e3 / stats.ticks.max(1) as f64;
    Ok(stats)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn heard(inbox: &mut Inbox, replica: &str, tick: u64, ago: Duration, status: TrustStatus) {
        let at = Instant::now().checked_sub(ago).expect("a clock this far back");
        inbox.verdicts.record(replica, 0, status, (at, tick));
    }

    #[test]
    fn a_verdict_is_fresh_by_wall_time_or_by_ticks_and_never_by_a_tick_ahead() {
        let mut cfg = AgentNodeConfig::new("f", "r0");
        cfg.replicas = 3;
        let mut inbox = Inbox::default();
        let stalled = Duration::from_secs(3);
        // The whole mesh stalled 3 s: verdicts about t - 2 and t - 4 are old
        // in wall time but keep pace in ticks.
        heard(&mut inbox, "c0", 8, stalled, TrustStatus::Trusted);
        heard(&mut inbox, "c1", 6, stalled, TrustStatus::Quarantined);
        assert_eq!(inbox.votes(0, 10, &cfg), (2, 1));
        // Consensus cut off while the world runs on: behind in ticks and in time.
        assert_eq!(inbox.votes(0, 11, &cfg), (1, 0), "t - 5 is stale");
        assert_eq!(inbox.votes(0, 20, &cfg), (0, 0));
        // A just-heard verdict is fresh whatever tick it names.
        heard(&mut inbox, "c2", 0, Duration::ZERO, TrustStatus::Quarantined);
        assert_eq!(inbox.votes(0, 20, &cfg), (1, 1));
        // A tick ahead of the robot's (a lying replica's) buys no freshness.
        heard(&mut inbox, "c0", 1_000, stalled, TrustStatus::Trusted);
        assert_eq!(inbox.votes(0, 20, &cfg), (1, 1));
        // Off: wall time only; and another episode's verdicts never count.
        cfg.verdict_timeout_ticks = 0;
        assert_eq!(inbox.votes(0, 10, &cfg), (1, 1));
        assert_eq!(inbox.votes(1, 10, &cfg), (0, 0));
    }
}
