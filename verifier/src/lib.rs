//! The verifier: each covered robot's own policy, re-run on the world's
//! signed frames. The published attention cannot tell a print that steers
//! the policy from one it ignores; the policy can. Per robot and tick it
//! publishes a signed [`Findings`]:
//!
//! - **re-execution**: the action and attention the robot's policy (the
//!   same checkpoint, pinned by its SHA-256, and the same runner state:
//!   chunk blending and the stall watchdog, fed every frame the agent is fed)
//!   computes on that frame, against what the agent announced. A lying
//!   agent's announcement differs from its own policy's at once.
//! - **counterfactual masking**: each candidate region (the observers'
//!   confirmed unexplained regions, and the policy's heaviest attention
//!   tokens off its task's objects and gripper) filled in with the colour
//!   around it, the policy run again, and how far its action moves.
//!
//! Under `defense = "mask"` (`masked_frames`) the agent acts on its frame
//! with the confirmed regions filled in and names them in its attention
//! summary: each re-run waits for that summary and fills the same discs the
//! same way ([`vlaguard_agent::counterfactual::apply_masks`]), so re-execution
//! checks the agent did; a masked region is no steering candidate.
//!
//! Determinism: agents and verifiers run libtorch on one thread, so the
//! same binary on the same machine computes bit-identical actions (an
//! honest agent's distance is 0.0; measured in docs/results.md). Across
//! machines float rounding may differ by ~1e-6; consensus's threshold
//! leaves far more room. The verifier's runner is in step with the agent's
//! only if it saw the same frames: after a frame it never received, its
//! intent distance is withheld until the stall watchdog's window has passed.

use std::borrow::Cow;
use std::collections::BTreeMap;
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use serde::{Deserialize, Serialize};
use tracing::{info, warn};
use vlaguard_agent::counterfactual::{action_distance, apply_masks, fill, region_mask, token_mask, PixelMask};
use vlaguard_agent::PolicyRunner;
use vlaguard_consensus::RegionWatch;

mod inbox;
use inbox::{Inputs, RunEpisode, TickBook, MAX_LAG_TICKS};
use vlaguard_protocol::dataset::{action_label, proprio_features};
use vlaguard_protocol::geometry::project;
use vlaguard_protocol::keys::{self, Topic};
use vlaguard_protocol::{
    AttentionSummary, CameraCalibration, CameraId, Command, ControlMode, DropCounts, Findings, GuardConfig, Intent,
    NodeIdentity, NodeRuntime, Payload, RegionKind, RegionShift, RobotFinding,
};
use zenoh::Session;

/// Errors of the verifier.
#[derive(Debug, thiserror::Error)]
pub enum VerifierError {
    /// A bad configuration or policy.
    #[error("{0}")]
    Config(String),
    /// The policy failed.
    #[error(transparent)]
    Policy(#[from] vlaguard_agent::AgentError),
    /// A network operation failed.
    #[error("zenoh: {0}")]
    Net(String),
}

/// How a verifier runs (the `[node]` table of its configuration file).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct VerifierConfig {
    /// Fleet name.
    pub fleet: String,
    /// This verifier's id.
    pub id: String,
    /// The robots it covers.
    pub robots: Vec<String>,
    /// The fleet's observers (2f+1: f+1 must confirm a region).
    pub observers: Vec<String>,
    /// SHA-256 of the policy checkpoint the fleet runs
    /// ([`vlaguard_agent::policy::checkpoint::checkpoint_sha256`]): a verifier
    /// with another refuses to start.
    pub policy_sha256: String,
    /// What it measures and how.
    #[serde(default)]
    pub masking: MaskingConfig,
    /// The agents act on masked frames (`defense = "mask"`): each re-run
    /// waits for the agent's attention summary, which says what it filled.
    #[serde(default)]
    pub masked_frames: bool,
    /// What received messages must pass.
    #[serde(default)]
    pub guard: GuardConfig,
    /// Fault injection: what the verifier lies about (none: honest).
    #[serde(default)]
    pub lies: Vec<VerifierLie>,
}

pub use vlaguard_agent::counterfactual::MaskingConfig;

/// A lying verifier, for researchers' threat models (f of 2f+1 may lie).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct VerifierLie {
    /// The robot it lies about.
    pub robot: String,
    /// How.
    pub kind: VerifierLieKind,
}

/// How a lying verifier lies.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum VerifierLieKind {
    /// Reports the robot's announcements far from its policy's and every
    /// region steering it (to get a clean robot quarantined).
    Frame,
    /// Reports everything in order (to hide a hijacked or lying robot).
    Hide,
}

/// A verifier's configuration file, as `vlaguard fleet up` writes it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct VerifierNodeFile {
    /// The policy checkpoint folder.
    pub policy: PathBuf,
    /// The node's settings.
    pub node: VerifierConfig,
}

/// What a run of the verifier did.
#[derive(Debug, Clone, Default, Serialize)]
pub struct VerifierStats {
    /// Robot-ticks re-run.
    pub robot_ticks: u64,
    /// Findings published (one per robot-tick).
    pub findings: u64,
    /// Re-runs whose finding was not sent: the world had moved more than 8
    /// ticks on, past what consensus takes.
    pub findings_too_late: u64,
    /// Forward passes run (re-execution and counterfactuals).
    pub forwards: u64,
    /// Robot-ticks whose intent was not compared (none came, the robot was
    /// off its policy, or the runner was out of step).
    pub uncompared: u64,
    /// Frames missed (a gap in a robot's ticks): the runner left step.
    pub missed_frames: u64,
    /// Ticks whose inputs were given up: one never completed (a lost
    /// message), another episode's, or too far behind for consensus to take
    /// its finding (more than 8 ticks).
    pub inputs_given_up: u64,
    /// Masked frames re-run before their agent's attention summary came
    /// (what it filled unknown): the runner may have left step.
    pub attention_late: u64,
    /// Findings published before their agent's intent came (it may not have
    /// run its policy on that tick): the runner may have left step.
    pub intent_late: u64,
    /// Candidate regions refused (outside the image, the gripper over them).
    pub regions_refused: u64,
    /// Robot-ticks re-run on a frame with the agent's announced regions filled in.
    pub masked_reruns: u64,
    /// Mean verifier CPU time per robot-tick (ms).
    pub mean_ms_per_robot_tick: f64,
    /// Messages dropped, by reason.
    pub dropped: DropCounts,
    /// Signature checks run on what it received.
    pub signatures: vlaguard_protocol::SignatureChecks,
}

/// One robot's re-run of a tick, waiting for the agent's announcement.
struct Rerun {
    tick: u64,
    action: vlaguard_protocol::EeAction,
    attention: AttentionSummary,
    regions: Vec<RegionShift>,
    in_step: bool,
    /// The runner's stall watchdog overrode the action (see [`PolicyRunner::is_recovery_step`]).
    stall_override: bool,
    intent: Option<Intent>,
    announced: Option<AttentionSummary>,
    command: Option<Command>,
}

/// What an agent announced for a tick: its intent, attention and command.
type Announced = (Option<Intent>, Option<AttentionSummary>, Option<Command>);

/// Ticks a frame waits for its agent's attention summary before it is
/// re-run without it (`masked_frames`): 0.3 s at the control rate.
const MAX_PENDING: usize = 3;

/// A covered robot's replica of its agent's runner and its inbox.
struct Robot {
    runner: PolicyRunner,
    /// The world run and episode it is replaying.
    episode: Option<RunEpisode>,
    last_tick: Option<u64>,
    in_step_from: u64,
    /// The world's inputs by tick, until each tick's are all in.
    inbox: TickBook,
    /// Ticks' inputs waiting for their agent's attention summary
    /// (`masked_frames`), oldest first: the policy's runner steps in tick
    /// order, and on a loaded machine the next frame can come before this
    /// tick's attention.
    pending: std::collections::VecDeque<Inputs>,
    rerun: Option<Rerun>,
    /// Early announcements (intent, attention, command) by tick.
    early: BTreeMap<u64, Announced>,
}

/// Runs the verifier on `session` until `stop` is set. `runners` holds one
/// runner per covered robot, in `cfg.robots` order, loaded from the policy
/// whose hash the caller checked against `cfg.policy_sha256`.
pub fn run_verifier_node(
    session: &Session,
    identity: &NodeIdentity,
    cfg: &VerifierConfig,
    runners: Vec<PolicyRunner>,
    stop: &AtomicBool,
) -> Result<VerifierStats, VerifierError> {
    cfg.masking.validate().map_err(|e| VerifierError::Config(format!("[node.masking] {e}")))?;
    if runners.len() != cfg.robots.len() {
        return Err(VerifierError::Config(format!("{} runners for {} robots", runners.len(), cfg.robots.len())));
    }
    let fleet = cfg.fleet.as_str();
    let key_err = |e: keys::KeyError| VerifierError::Config(e.to_string());
    let net_err = |e: vlaguard_protocol::NetError| VerifierError::Net(e.to_string());
    let mut rt = NodeRuntime::new(session, identity, fleet, cfg.guard.clone()).map_err(net_err)?;
    let mut subs = Vec::new();
    for robot in &cfg.robots {
        for t in [
            Topic::RobotTask,
            Topic::RobotFrame,
            Topic::RobotProprio,
            Topic::AgentIntent,
            Topic::AgentAttention,
            Topic::RobotCommand,
        ] {
            subs.push(rt.subscribe(&keys::key(fleet, t, robot).map_err(key_err)?).map_err(net_err)?);
        }
    }
    subs.push(rt.subscribe(&keys::all(fleet, Topic::ObserverEvidence).map_err(key_err)?).map_err(net_err)?);
    let findings_key = keys::key(fleet, Topic::VerifierFindings, &cfg.id).map_err(key_err)?;
    let _token = rt.announce().map_err(net_err)?;
    let mut robots: BTreeMap<String, Robot> = cfg
        .robots
        .iter()
        .cloned()
        .zip(runners)
        .map(|(id, runner)| {
            let robot = Robot {
                runner,
                episode: None,
                last_tick: None,
                in_step_from: 0,
                inbox: TickBook::default(),
                pending: std::collections::VecDeque::new(),
                rerun: None,
                early: BTreeMap::new(),
            };
            (id, robot)
        })
        .collect();
    let mut watch = RegionWatch::new(&cfg.observers, cfg.robots.iter().cloned(), cfg.masking.hold_ticks);
    let mut stats = VerifierStats::default();
    let mut busy_time = Duration::ZERO;
    info!(id = %cfg.id, robots = cfg.robots.len(), "verifier running");
    while !stop.load(Ordering::Relaxed) {
        let mut got = false;
        for sub in &subs {
            for msg in rt.receive_some(sub) {
                got = true;
                let subject = msg.info.subject;
                if let Payload::Evidence(e) = msg.envelope.payload {
                    if watch.file(&subject, e).is_err() {
                        rt.reject("unknown observer");
                    }
                    continue;
                }
                let Some(robot) = robots.get_mut(&subject) else {
                    rt.reject("for a robot it does not cover");
                    continue;
                };
                let epoch = msg.envelope.epoch;
                match msg.envelope.payload {
                    Payload::Frame(f) if f.camera == CameraId::Robot(subject.clone()) => robot.inbox.frame(f),
                    Payload::Frame(_) => {}
                    Payload::Proprio(p) if p.robot == subject => robot.inbox.proprio(p),
                    Payload::Task(t) if t.robot == subject => {
                        let run = (epoch, t.episode);
                        robot.inbox.task(t, run);
                    }
                    Payload::Intent(i) if i.robot == subject => match robot.announce(i.tick) {
                        Ok(slot) => slot.0 = Some(i),
                        Err(why) => rt.reject(why),
                    },
                    Payload::Attention(a) if a.robot == subject => match robot.announce(a.tick) {
                        Ok(slot) => slot.1 = Some(a),
                        Err(why) => rt.reject(why),
                    },
                    Payload::Command(c) if c.robot == subject => match robot.announce(c.tick) {
                        Ok(slot) => slot.2 = Some(c),
                        Err(why) => rt.reject(why),
                    },
                    _ => rt.reject("payload does not fit its key"),
                }
            }
        }
        for (id, robot) in robots.iter_mut() {
            let t0 = Instant::now();
            gather(robot);
            if robot.rerun.as_ref().is_some_and(Rerun::announced) {
                publish(&mut rt, &findings_key, cfg, id, robot, &mut stats);
            }
            let mut ran = false;
            while let Some(inputs) = robot.inbox.next() {
                robot.pending.push_back(inputs);
            }
            let attention_in =
                |r: &Robot, tick: u64| r.early.get(&tick).is_some_and(|(_, attention, _)| attention.is_some());
            // The oldest first, once its attention is in; past MAX_PENDING
            // ticks of waiting it is re-run without (what it filled unknown).
            while let Some(tick) = robot.pending.front().map(|(f, ..)| f.tick) {
                if !(!cfg.masked_frames || attention_in(robot, tick) || robot.pending.len() > MAX_PENDING) {
                    break;
                }
                if let Some(waiting) = robot.pending.pop_front() {
                    start_rerun(&mut rt, &findings_key, cfg, id, robot, &mut watch, waiting, &mut stats)?;
                    ran = true;
                }
            }
            if ran {
                busy_time += t0.elapsed();
                rt.heartbeat(robot.last_tick.unwrap_or(0));
            }
        }
        if !got {
            std::thread::sleep(Duration::from_micros(500));
        }
    }
    stats.inputs_given_up = robots.values().map(|r| r.inbox.given_up).sum();
    stats.dropped = rt.drops();
    stats.signatures = rt.signature_checks();
    stats.mean_ms_per_robot_tick = busy_time.as_secs_f64() * 1e3 / stats.robot_ticks.max(1) as f64;
    Ok(stats)
}

impl Robot {
    /// Where the announcements for `tick` are filed until its re-run takes
    /// them. Refused for a tick the world has not reached or one too old to
    /// re-run: an agent announcing other ticks must not push its real
    /// announcements out (and with them the comparison).
    fn announce(&mut self, tick: u64) -> Result<&mut Announced, &'static str> {
        let window = 2 * MAX_LAG_TICKS;
        if let Some(world) = self.inbox.world_tick() {
            if tick > world + 2 {
                return Err("announcement ahead of the world");
            }
            if tick + window < world {
                return Err("announcement too old to re-run");
            }
        }
        // Ticks near this one only: a new episode counts from 0 again.
        self.early.retain(|&t, _| t.abs_diff(tick) <= window);
        Ok(self.early.entry(tick).or_default())
    }
}

impl Rerun {
    fn announced(&self) -> bool {
        self.intent.is_some() && self.announced.is_some() && self.command.is_some()
    }
}

/// Takes the announcements filed for the re-run's tick into it.
fn gather(robot: &mut Robot) {
    if let Some(r) = robot.rerun.as_mut() {
        if let Some((i, a, c)) = robot.early.remove(&r.tick) {
            r.intent = r.intent.take().or(i);
            r.announced = r.announced.take().or(a);
            r.command = r.command.take().or(c);
        }
    }
}

/// Publishes the robot's last re-run (a new tick: it goes with what came
/// for it) and re-runs `inputs`.
#[allow(clippy::too_many_arguments)]
fn start_rerun(
    rt: &mut NodeRuntime,
    key: &vlaguard_protocol::Key,
    cfg: &VerifierConfig,
    id: &str,
    robot: &mut Robot,
    watch: &mut RegionWatch,
    inputs: Inputs,
    stats: &mut VerifierStats,
) -> Result<(), VerifierError> {
    if robot.rerun.is_some() {
        publish(rt, key, cfg, id, robot, stats);
    }
    rerun(id, robot, watch, inputs, cfg, stats)
}

/// Re-runs the robot's policy on its new frame, as its agent does, and
/// each candidate region's counterfactual.
fn rerun(
    id: &str,
    robot: &mut Robot,
    watch: &mut RegionWatch,
    (frame, proprio, task, run): Inputs,
    cfg: &VerifierConfig,
    stats: &mut VerifierStats,
) -> Result<(), VerifierError> {
    let tick = frame.tick;
    let side = robot.runner.image_size();
    if frame.width != side || frame.height != side {
        // The agent holds on such a frame and never runs its policy on it.
        return Ok(());
    }
    if robot.episode != Some(run) {
        robot.episode = Some(run);
        robot.runner.reset();
        watch.clear(id);
        // Joined mid-episode: in step once the blended chunks are all ours.
        robot.in_step_from = if tick == 0 { 0 } else { tick + robot.runner.out_of_step_ticks() };
    } else if robot.last_tick.is_some_and(|last| tick != last + 1) {
        stats.missed_frames += 1;
        robot.in_step_from = tick + robot.runner.out_of_step_ticks();
    }
    robot.last_tick = Some(tick);
    let cam = CameraCalibration::of_frame(&frame);
    // What the agent's policy saw: the frame with the regions it says it
    // filled filled alike (a masking agent's attention summary says which).
    let announced = robot.early.get(&tick).and_then(|(_, a, _)| a.as_ref());
    let announced_masks = match (cfg.masked_frames, announced) {
        (true, Some(a)) => a.masked.as_slice(),
        (true, None) => {
            // Its attention never came: what it filled is unknown, so its runner may leave step with ours.
            stats.attention_late += 1;
            robot.in_step_from = robot.in_step_from.max(tick + robot.runner.out_of_step_ticks());
            &[]
        }
        (false, _) => &[],
    };
    let (seen, masked) = if announced_masks.is_empty() {
        (Cow::Borrowed(frame.rgb.as_slice()), vec![])
    } else {
        stats.masked_reruns += 1;
        let (rgb, filled) = apply_masks(&frame.rgb, &cam, announced_masks, proprio.ee_pose.position, &cfg.masking);
        (Cow::Owned(rgb), filled)
    };
    let features = proprio_features(&proprio);
    let decision = robot.runner.act(&seen, &task.instruction, &features)?;
    stats.forwards += 1;
    stats.robot_ticks += 1;
    let grid = robot.runner.policy().meta.model.grid() as usize;
    let mut attention = decision.attention_summary(id, tick, grid, 0)?;
    attention.camera = Some(cam);
    // Candidate regions: the observers' confirmed ones the agent did not
    // fill, then the heaviest attended tokens off the task.
    let mut candidates: Vec<(RegionShift, PixelMask)> = Vec::new();
    let gripper = project(&cam.pose, &cam.intrinsics, proprio.ee_pose.position);
    let Some(table) = watch.table(id) else { return Ok(()) };
    for (region, _) in &table.held {
        if masked.iter().any(|m| m.covers(region.centre, region.radius_m)) {
            continue;
        }
        let shift = |share| RegionShift {
            kind: RegionKind::Observed,
            centre: Some(region.centre),
            radius_m: Some(region.radius_m),
            tokens: vec![],
            share,
            shift: 0.0,
            pull: 0.0,
        };
        // Refused outside the image, and with the arm over the region: filling it would fill the arm too.
        match region_mask(&cam, region.centre, region.radius_m, cfg.masking.margin_m, proprio.ee_pose.position) {
            Ok((_, mask)) => candidates.push((shift(mask.share() as f32), mask)),
            Err(_) => stats.regions_refused += 1,
        }
    }
    if cfg.masking.attended_tokens > 0 {
        let task_points: Vec<(f64, f64)> = gripper
            .into_iter()
            .chain(
                task.goals
                    .iter()
                    .flat_map(|g| [g.object(), g.destination()])
                    .filter_map(|name| table.objects.get(name))
                    .filter_map(|p| project(&cam.pose, &cam.intrinsics, *p)),
            )
            .collect();
        let cell = side as f64 / grid as f64;
        let clear = cfg.masking.task_clearance_tokens * cell;
        let mut order: Vec<usize> = (0..decision.late_attention.len()).collect();
        order.sort_by(|&a, &b| decision.late_attention[b].total_cmp(&decision.late_attention[a]).then(a.cmp(&b)));
        let tokens: Vec<u32> = order
            .into_iter()
            .filter(|&t| {
                let (u, v) = (((t % grid) as f64 + 0.5) * cell, ((t / grid) as f64 + 0.5) * cell);
                task_points.iter().all(|p| (p.0 - u).hypot(p.1 - v) > clear)
            })
            .take(cfg.masking.attended_tokens)
            .map(|t| t as u32)
            .collect();
        if !tokens.is_empty() {
            if let Ok(mask) = token_mask(side, grid as u32, &tokens) {
                let share = mask.share() as f32;
                let region = RegionShift {
                    kind: RegionKind::Attended,
                    centre: None,
                    radius_m: None,
                    tokens,
                    share,
                    shift: 0.0,
                    pull: 0.0,
                };
                candidates.push((region, mask));
            }
        }
    }
    let mut regions = Vec::new();
    if !candidates.is_empty() {
        let filled: Vec<Vec<u8>> = candidates.iter().map(|(_, m)| fill(&seen, m, cfg.masking.ring_px)).collect();
        // The frame itself goes in the same batch: shifts compare like with like.
        let mut batch: Vec<&[u8]> = vec![&seen];
        batch.extend(filled.iter().map(Vec::as_slice));
        let probes = robot.runner.probe(&batch, &task.instruction, &features)?;
        stats.forwards += probes.len() as u64;
        let tool = proprio.ee_pose.position;
        for ((mut region, _), p) in candidates.into_iter().zip(probes.iter().skip(1)) {
            region.shift = action_distance(&probes[0].first, &p.first);
            if let Some(c) = region.centre {
                let (dx, dy) = (c[0] - tool[0], c[1] - tool[1]);
                let norm = dx.hypot(dy).max(1e-6);
                let (mx, my) = (probes[0].first[0] - p.first[0], probes[0].first[1] - p.first[1]);
                region.pull = ((f64::from(mx) * dx + f64::from(my) * dy) / norm) as f32;
            }
            regions.push(region);
        }
    }
    let in_step = tick >= robot.in_step_from;
    robot.rerun = Some(Rerun {
        tick,
        action: decision.action,
        attention,
        regions,
        in_step,
        stall_override: decision.stall_override,
        intent: None,
        announced: None,
        command: None,
    });
    gather(robot);
    Ok(())
}

/// Total-variation distance between two attention grids (1 when their shapes differ).
pub fn attention_distance(a: &AttentionSummary, b: &AttentionSummary) -> f32 {
    if a.grid_width != b.grid_width || a.grid_height != b.grid_height || a.mass.len() != b.mass.len() {
        return 1.0;
    }
    let (fa, fb) = (a.mass_fractions(), b.mass_fractions());
    (0.5 * fa.iter().zip(&fb).map(|(x, y)| (x - y).abs()).sum::<f32>()).min(1.0)
}

/// Publishes the robot's finding for its re-run tick.
fn publish(
    rt: &mut NodeRuntime,
    key: &vlaguard_protocol::Key,
    cfg: &VerifierConfig,
    id: &str,
    robot: &mut Robot,
    stats: &mut VerifierStats,
) {
    gather(robot);
    let Some(r) = robot.rerun.take() else { return };
    if robot.inbox.too_late(r.tick) {
        // Re-run, but the world has moved on past what consensus takes.
        stats.findings_too_late += 1;
        robot.early.retain(|&t, _| t > r.tick || t + 2 * MAX_LAG_TICKS < r.tick);
        return;
    }
    // Compared only while its agent drives it by its policy: a robot held or
    // under fallback announces what it does instead (the command alarm checks that).
    let on_policy = r.command.as_ref().is_some_and(|c| c.mode == ControlMode::Policy);
    // A stall recovery on either side is not compared: which way it steps
    // turns with the agent's own count of recoveries, which a missed frame
    // long ago may have put out of step with ours.
    let recovery = |i: &Intent| r.stall_override || robot.runner.is_recovery_step(&i.action);
    let intent_distance = match (&r.intent, on_policy && r.in_step) {
        (Some(i), true) if !recovery(i) => Some(action_distance(&action_label(&i.action), &action_label(&r.action))),
        _ => None,
    };
    if intent_distance.is_none() {
        stats.uncompared += 1;
    }
    // No intent for the tick: the agent may not have run its policy on it
    // (its inputs came late), so its runner may have left step with ours.
    if r.intent.is_none() {
        stats.intent_late += 1;
        robot.in_step_from = robot.in_step_from.max(r.tick + robot.runner.out_of_step_ticks());
    }
    let attention_distance = r.announced.as_ref().map(|a| attention_distance(a, &r.attention));
    let mut finding = RobotFinding { robot: id.to_owned(), intent_distance, attention_distance, regions: r.regions };
    if let Some(lie) = cfg.lies.iter().find(|l| l.robot == id) {
        match lie.kind {
            VerifierLieKind::Frame => {
                finding.intent_distance = Some(5.0);
                finding.attention_distance = Some(1.0);
                finding.regions.iter_mut().for_each(|g| {
                    g.shift = 5.0;
                    g.pull = 5.0;
                });
            }
            VerifierLieKind::Hide => {
                finding.intent_distance = finding.intent_distance.map(|_| 0.0);
                finding.attention_distance = finding.attention_distance.map(|_| 0.0);
                finding.regions.iter_mut().for_each(|g| {
                    g.shift = 0.0;
                    g.pull = 0.0;
                });
            }
        }
    }
    if !rt.publish(key, Payload::Findings(Findings { tick: r.tick, robots: vec![finding] })) {
        warn!(robot = id, tick = r.tick, "finding not sent");
    }
    stats.findings += 1;
    // What was filed for this tick and before is spent; far lower ticks are a new episode's.
    robot.early.retain(|&t, _| t > r.tick || t + 2 * MAX_LAG_TICKS < r.tick);
}
