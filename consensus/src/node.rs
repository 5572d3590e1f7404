//! The consensus service: gathers every robot's intent and attention and
//! every observer's evidence for a tick, fuses the evidence robustly, runs the
//! checks and the sequential test, and publishes a verdict per robot and the
//! fused scene of its station.

use std::collections::{BTreeMap, BTreeSet, VecDeque};
use std::num::NonZeroU64;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use serde::{Deserialize, Serialize};
use tracing::{info, warn};
use vlaguard_protocol::keys::{self, Topic};
use vlaguard_protocol::{
    AttentionSummary, Evidence, GuardConfig, InputRef, Intent, Judgement, NodeIdentity, NodeRuntime, Payload,
    PositionEstimate, Proprio, RegionKind, RobotFinding, SceneEstimate, TaskAssignment, TrackedEntity, TrustStatus,
    UnexplainedRegion, Vec3, Verdict,
};
use zenoh::sample::SampleKind;
use zenoh::{Session, Wait};

use crate::checks::{score, CheckConfig, CheckScores, ReferenceController, ReferenceFactory, StationView, TickRecord};
use crate::detector::{Detector, DetectorConfig};
use crate::fusion::{
    confirm_unexplained, fuse_alternatives, hold_unexplained, ConfirmedRegion, Fused, FusionConfig, HeldRegion,
    ObserverTrust,
};
use crate::schedule::{Due, Expected, Pending, Refused, TickBook};
use crate::verdict_log::VerdictLog;
use crate::ConsensusError;

/// How the consensus service runs.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ConsensusConfig {
    /// Fleet name.
    pub fleet: String,
    /// This node's id.
    #[serde(default = "default_id")]
    pub id: String,
    /// The robots it judges.
    pub robots: Vec<String>,
    /// The observers whose evidence it accepts.
    pub observers: Vec<String>,
    /// From the fused gripper marker to the tool centre (m, world frame; the hand points down).
    #[serde(default = "default_marker_to_tcp")]
    pub marker_to_tcp: Vec3,
    /// A gripper marker fused lower than this (m) is something else of its
    /// colour lying on a table (a printed patch): the hand never gets that low.
    #[serde(default = "default_marker_min_z")]
    pub marker_min_z: f64,
    /// A cube fused lower than this (m, its centre; a cube's sits at 2 cm)
    /// is a print's speck of its colour: the cameras all see a flat speck at
    /// the same place, so it fuses well, but no cube lies that low.
    #[serde(default = "default_cube_min_z")]
    pub cube_min_z: f64,
    /// Where no certain fused sighting of a robot's gripper exists, take its
    /// tool position from the pose its intent reports (its joints).
    #[serde(default = "default_tool_from_intent")]
    pub tool_from_intent: bool,
    /// Longest wait (ms) for a tick's messages before judging it with what came.
    #[serde(default = "default_deadline_ms")]
    pub tick_deadline_ms: u64,
    /// Check geometry.
    #[serde(default)]
    pub checks: CheckConfig,
    /// Evidence fusion.
    #[serde(default)]
    pub fusion: FusionConfig,
    /// The sequential test.
    #[serde(default)]
    pub detector: DetectorConfig,
    /// Furthest ahead of the world's tick (from its signed tasks) a message's tick may be.
    #[serde(default = "default_max_ticks_ahead")]
    pub max_ticks_ahead: u64,
    /// What received messages must pass.
    #[serde(default)]
    pub guard: GuardConfig,
    /// Per robot, the box its tool target is held inside (m, world: lowest
    /// and highest corner): an intent to move past it is an intent to stay,
    /// so the execution checks do not count it as motion that never came.
    #[serde(default)]
    pub workspaces: BTreeMap<String, [Vec3; 2]>,
    /// Observers' evidence comes on every this many ticks of an episode
    /// (ticks 0, n, 2n...), the cell's `cameras.overhead_every_ticks`: the
    /// ticks between are judged on the agents' messages and the world's body
    /// state, with the table as last seen, and evidence signed for one of
    /// them is refused.
    #[serde(default = "default_evidence_every_ticks")]
    pub evidence_every_ticks: NonZeroU64,
    /// The verifiers whose findings it accepts, each with the robots it
    /// covers: a robot's finding counts once f+1 of the 2f+1 covering it agree.
    #[serde(default)]
    pub verifiers: BTreeMap<String, Vec<String>>,
    /// Ticks a robot's findings wait for the 2f+1 reports that bound them
    /// from both sides before they are scored on the f+1 that came (with
    /// f+1 only, f liars among them set the agreed value low: a liar could
    /// hide a robot whenever an honest verifier is late); a verifier that
    /// filed nothing for this long is down and not waited for.
    #[serde(default = "default_findings_wait_ticks")]
    pub findings_wait_ticks: u64,
}

fn default_id() -> String {
    "consensus".into()
}
fn default_marker_to_tcp() -> Vec3 {
    [0.0, 0.0, -0.104]
}
fn default_tool_from_intent() -> bool {
    true
}
fn default_marker_min_z() -> f64 {
    0.08
}
fn default_cube_min_z() -> f64 {
    0.005
}
fn default_deadline_ms() -> u64 {
    400
}
fn default_max_ticks_ahead() -> u64 {
    2
}
fn default_findings_wait_ticks() -> u64 {
    10
}
fn default_evidence_every_ticks() -> NonZeroU64 {
    NonZeroU64::MIN
}

impl ConsensusConfig {
    /// A configuration with defaults for `robots` and `observers`.
    pub fn new(fleet: &str, robots: Vec<String>, observers: Vec<String>) -> Self {
        Self {
            fleet: fleet.to_owned(),
            id: default_id(),
            robots,
            observers,
            marker_to_tcp: default_marker_to_tcp(),
            marker_min_z: default_marker_min_z(),
            cube_min_z: default_cube_min_z(),
            tool_from_intent: default_tool_from_intent(),
            tick_deadline_ms: default_deadline_ms(),
            checks: CheckConfig::default(),
            fusion: FusionConfig::default(),
            detector: DetectorConfig::default(),
            max_ticks_ahead: default_max_ticks_ahead(),
            guard: GuardConfig::default(),
            workspaces: BTreeMap::new(),
            evidence_every_ticks: default_evidence_every_ticks(),
            verifiers: BTreeMap::new(),
            findings_wait_ticks: default_findings_wait_ticks(),
        }
    }
}

/// One robot's judgement at one tick, for reports and calibration (and
/// read back from `eval-mesh --ticks-out` files for replay).
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct TickReport {
    /// Robot id.
    pub robot: String,
    /// Episode the robot was in.
    pub episode: u64,
    /// Tick.
    pub tick: u64,
    /// The checks' scores.
    pub scores: CheckScores,
    /// The sequential statistic after this tick.
    pub statistic: f64,
    /// The verdict.
    pub status: TrustStatus,
}

/// What a run of the service did.
#[derive(Debug, Clone, Default, Serialize)]
pub struct ConsensusStats {
    /// Ticks judged.
    pub ticks: u64,
    /// Messages dropped, by reason.
    pub dropped: BTreeMap<String, u64>,
    /// Signature checks run on what it received, and their CPU time.
    pub signatures: vlaguard_protocol::SignatureChecks,
    /// Observers whose liveliness ended.
    pub observers_lost: Vec<String>,
    /// Agents whose liveliness ended.
    pub agents_lost: Vec<String>,
    /// Trust in each observer at the end.
    pub observer_trust: BTreeMap<String, f64>,
    /// Estimates left out as outliers, per observer.
    pub observer_outliers: BTreeMap<String, u64>,
    /// Ticks judged without every expected message (deadline passed, or
    /// the world two ticks on).
    pub incomplete_ticks: u64,
    /// Ticks dropped unjudged: due with an observer's evidence alone, no
    /// agent's or the world's word (nothing to judge a robot on).
    pub unjudged_ticks: u64,
    /// Intents that came after their tick was judged (dropped as "stale
    /// tick"): an agent the mesh heard too late, which the silence alarm
    /// counts as silent.
    pub late_intents: u64,
    /// Batches the verdict log could not write.
    pub log_failures: u64,
    /// Time spent fusing and checking, summed over ticks (ms).
    pub judge_ms: f64,
    /// Robot-ticks judged (what `judge_ms` is divided by per robot).
    pub robot_ticks: u64,
    /// From a tick's first intent or evidence to its judgement (ms), for
    /// the last [`INPUT_WAITS_KEPT`] ticks judged complete: how long a tick
    /// waits for the slowest agent or observer (their work and the network
    /// for the rest of its inputs). Ticks judged overdue are counted apart
    /// (`incomplete_ticks`).
    pub input_waits_ms: std::collections::VecDeque<f32>,
}

/// How many of the latest ticks' input waits [`ConsensusStats`] keeps.
pub const INPUT_WAITS_KEPT: usize = 4096;

impl ConsensusStats {
    /// Messages dropped in all.
    pub fn dropped_total(&self) -> u64 {
        self.dropped.values().sum()
    }
}

#[derive(Default)]
struct RobotState {
    task: Option<TaskAssignment>,
    history: VecDeque<TickRecord>,
    detector: Detector,
    reference: Option<Box<dyn ReferenceController>>,
    /// The table at the last tick with frames (that tick, objects, confirmed
    /// unexplained regions), for the ticks between the cameras' frames.
    last_seen: Option<(u64, BTreeMap<String, Vec3>, Vec<ConfirmedRegion>)>,
    /// Unexplained regions judged at the last frame tick, each with the tick
    /// it was last confirmed (`fusion::hold_unexplained`).
    held_unexplained: Vec<HeldRegion>,
    /// Verifiers' findings of its recent ticks: tick -> verifier -> finding.
    findings: BTreeMap<u64, BTreeMap<String, RobotFinding>>,
    /// The newest finding tick already scored.
    findings_scored: Option<u64>,
    /// Per covering verifier, the newest tick it filed a finding for (0 at
    /// an episode's start): one that filed nothing for `findings_wait_ticks`
    /// is down (or a silent liar) and is not waited for.
    last_filed: BTreeMap<String, u64>,
}

fn net(what: &'static str) -> impl Fn(zenoh::Error) -> ConsensusError {
    move |e| ConsensusError::Net(format!("{what}: {e}"))
}

/// The consensus state machine, separate from the network so it can be
/// driven by recorded messages too.
pub struct Consensus {
    cfg: ConsensusConfig,
    robots: BTreeMap<String, RobotState>,
    trust: ObserverTrust,
    /// The world run (its envelope epoch) and episode of the tasks taken in.
    running: Option<(u64, u64)>,
}

impl Consensus {
    /// A fresh service state.
    pub fn new(cfg: ConsensusConfig) -> Self {
        let robots = cfg.robots.iter().map(|r| (r.clone(), RobotState::default())).collect();
        Self { cfg, robots, trust: ObserverTrust::default(), running: None }
    }

    /// Runs a reference controller per robot (from `factory`) so that the
    /// expert-agreement check can score each intent against it.
    pub fn with_reference(mut self, factory: &ReferenceFactory) -> Self {
        for st in self.robots.values_mut() {
            st.reference = Some(factory());
        }
        self
    }

    /// Observer trust so far.
    pub fn trust(&self) -> &ObserverTrust {
        &self.trust
    }

    /// Takes in the world's task, signed by the world run whose envelopes
    /// carry `world_epoch`. A new episode, or a restarted world (its episodes
    /// count from 0 again, so the episode number alone cannot tell), starts
    /// every robot afresh: no robot is judged until its own task comes,
    /// and then with no history and a fresh test ([`Consensus::set_task`]).
    /// Replay calls this with the recorded epoch, so it resets where the live
    /// node did.
    pub fn take_task(&mut self, world_epoch: u64, task: TaskAssignment) {
        if self.running != Some((world_epoch, task.episode)) {
            self.running = Some((world_epoch, task.episode));
            self.robots.values_mut().for_each(|st| st.task = None);
        }
        self.set_task(task);
    }

    /// Takes in one robot's task; a new episode or instruction starts it afresh.
    pub fn set_task(&mut self, task: TaskAssignment) {
        if let Some(st) = self.robots.get_mut(&task.robot) {
            let new_episode = st.task.as_ref().is_none_or(|t| t.episode != task.episode);
            if new_episode {
                // Another episode's table (a sort's next instruction keeps this one's).
                st.last_seen = None;
                st.held_unexplained.clear();
                st.findings.clear();
                st.findings_scored = None;
                st.last_filed.values_mut().for_each(|t| *t = 0);
            }
            if new_episode || st.task.as_ref().is_some_and(|t| t.instruction_id != task.instruction_id) {
                st.history.clear();
                st.detector.reset();
                if let Some(r) = st.reference.as_mut() {
                    r.reset();
                }
            }
            st.task = Some(task);
        }
    }

    /// Takes in verifiers' findings (verifier, tick, finding), before the
    /// tick they were filed under is judged. A finding from a verifier the
    /// configuration does not list, or on a robot it does not cover, is
    /// refused: the reason is returned, and it is never counted.
    pub fn take_findings(&mut self, findings: Vec<crate::schedule::FiledFinding>) -> Vec<&'static str> {
        let mut refused = Vec::new();
        for (verifier, tick, finding) in findings {
            let covers = self.cfg.verifiers.get(&verifier).map(|robots| robots.contains(&finding.robot));
            match (covers, self.robots.get_mut(&finding.robot)) {
                (None, _) => refused.push("unknown verifier"),
                (Some(false), _) | (_, None) => refused.push("finding for a robot it does not cover"),
                (Some(true), Some(st)) => {
                    if st.findings_scored.is_some_and(|s| tick <= s) {
                        refused.push("finding for a tick already scored");
                        continue;
                    }
                    let newest = st.last_filed.entry(verifier.clone()).or_default();
                    *newest = (*newest).max(tick);
                    st.findings.entry(tick).or_default().insert(verifier, finding);
                    while st.findings.len() > 16 {
                        st.findings.pop_first();
                    }
                }
            }
        }
        refused
    }

    fn fuse_tick(&mut self, evidence: &BTreeMap<String, Evidence>) -> BTreeMap<TrackedEntity, PositionEstimate> {
        let mut by_entity: BTreeMap<TrackedEntity, Vec<(String, PositionEstimate)>> = BTreeMap::new();
        for (observer, ev) in evidence {
            for est in &ev.estimates {
                by_entity.entry(est.entity.clone()).or_default().push((observer.clone(), est.clone()));
            }
        }
        let mut out = BTreeMap::new();
        for (entity, list) in by_entity {
            let list = self.trust.filter(list, &self.cfg.fusion);
            // Lowest a fused sighting may lie: hands stay high, cubes stand up.
            let min_z = match &entity {
                TrackedEntity::Gripper(_) => Some(self.cfg.marker_min_z),
                TrackedEntity::Object(name) if name.contains("_cube_") => Some(self.cfg.cube_min_z),
                TrackedEntity::Object(_) => None,
            };
            let plausible = move |f: &Fused| min_z.is_none_or(|z| f.position[2] >= z);
            if let Some(f) = fuse_alternatives(&list, &self.cfg.fusion, &plausible) {
                self.trust.record(&f, &self.cfg.fusion);
                if !f.is_certain(&self.cfg.fusion) || !plausible(&f) {
                    continue;
                }
                out.insert(entity.clone(), PositionEstimate { entity, position: f.position, covariance: f.covariance });
            }
        }
        out
    }

    /// Judges one tick without the robots' joint encoders: returns per
    /// robot its verdict, its station's fused scene and the tick report.
    pub fn judge(
        &mut self,
        tick: u64,
        intents: &BTreeMap<String, Intent>,
        attention: &BTreeMap<String, AttentionSummary>,
        evidence: &BTreeMap<String, Evidence>,
    ) -> Vec<(Verdict, SceneEstimate, TickReport)> {
        self.judge_with_joints(tick, intents, attention, evidence, &BTreeMap::new())
    }

    /// Judges one tick with each robot's body state as the world measured it
    /// (`proprio`, signed by the world: the joint encoders, which neither a
    /// print nor a compromised agent controls), so the execution checks
    /// compare what an agent announced with what its robot then did.
    pub fn judge_with_joints(
        &mut self,
        tick: u64,
        intents: &BTreeMap<String, Intent>,
        attention: &BTreeMap<String, AttentionSummary>,
        evidence: &BTreeMap<String, Evidence>,
        proprio: &BTreeMap<String, Proprio>,
    ) -> Vec<(Verdict, SceneEstimate, TickReport)> {
        let with_frames = vlaguard_protocol::overhead_frame_at(tick, self.cfg.evidence_every_ticks);
        // Between frames no honest observer has evidence: whatever came is not
        // judged on (the tick book refuses it already; this holds for replays too).
        let none = BTreeMap::new();
        let evidence = if with_frames { evidence } else { &none };
        let fused = self.fuse_tick(evidence);
        let observers: Vec<String> = evidence.keys().cloned().collect();
        let mut out = Vec::new();
        let Self { cfg, robots, trust, .. } = self;
        for (robot, st) in robots.iter_mut() {
            let Some(task) = st.task.clone() else { continue };
            let prefix = task.goals.first().and_then(|g| g.object().split_once('_')).map(|(p, _)| format!("{p}_"));
            let mut estimates = Vec::new();
            let mut view = StationView {
                workspace: cfg.workspaces.get(robot).copied(),
                joints_tcp: proprio.get(robot).map(|p| p.ee_pose.position),
                applied_previous: proprio.get(robot).map(|p| p.applied.is_some()),
                applied_action: proprio.get(robot).and_then(|p| p.applied),
                ..StationView::default()
            };
            let intent = intents.get(robot);
            if let Some(g) = fused.get(&TrackedEntity::Gripper(robot.clone())) {
                let tcp = [0, 1, 2].map(|i| g.position[i] + cfg.marker_to_tcp[i]);
                view.tcp = Some(tcp);
                estimates.push(PositionEstimate { entity: g.entity.clone(), position: tcp, covariance: g.covariance });
            } else if cfg.tool_from_intent {
                // No certain sighting of the gripper (too few honest cameras
                // see its collar): the robot's own joints say where its tool
                // is — a print fools cameras, not encoders.
                // The world's body state first; the agent's own claim only without it.
                view.tcp = view.joints_tcp.or(intent.map(|i| i.ee_pose.position));
            }
            for (entity, est) in &fused {
                if let TrackedEntity::Object(name) = entity {
                    if prefix.as_ref().is_some_and(|p| name.starts_with(p.as_str())) {
                        view.objects.insert(name.clone(), est.position);
                        estimates.push(est.clone());
                    }
                }
            }
            // Unexplained things on its table: f+1 of 2f+1 trusted observers
            // must agree, and as many must deny one to end it before its hold runs out.
            // (Between frames there is no evidence: the table as last seen, below.)
            if with_frames {
                let trusted: Vec<&str> =
                    evidence.keys().filter(|o| trust.of(o) >= cfg.fusion.min_trust).map(String::as_str).collect();
                let reports: Vec<(String, UnexplainedRegion)> = evidence
                    .iter()
                    .filter(|(o, _)| trusted.contains(&o.as_str()))
                    .flat_map(|(o, ev)| {
                        ev.unexplained.iter().filter(|r| &r.robot == robot).map(move |r| (o.clone(), r.clone()))
                    })
                    .collect();
                let needed = cfg.observers.len().saturating_sub(1) / 2 + 1;
                let confirmed = confirm_unexplained(&reports, needed);
                st.held_unexplained = hold_unexplained(
                    &st.held_unexplained,
                    &confirmed,
                    &reports,
                    &trusted,
                    needed,
                    tick,
                    cfg.checks.unexplained_hold_ticks,
                );
                view.unexplained = st.held_unexplained.iter().map(|(r, _)| r.clone()).collect();
            }
            // Between the overhead cameras' frames the table is as last seen
            // (at most `evidence_every_ticks - 1` ticks old: an older one, its
            // frame tick lost, is not used), so the checks on where the task's
            // objects are keep judging; the reference controller does not run
            // on it (a carried cube has moved since).
            if with_frames {
                st.last_seen = Some((tick, view.objects.clone(), view.unexplained.clone()));
            } else if let Some((_, objects, unexplained)) =
                st.last_seen.as_ref().filter(|(seen, ..)| tick >= *seen && tick - seen < cfg.evidence_every_ticks.get())
            {
                view.objects = objects.clone();
                view.unexplained = unexplained.clone();
            }
            // The reference controller runs only on a full, fresh view of the
            // task's objects: one the observers lost would send it somewhere else.
            let full_view = with_frames
                && task
                    .goals
                    .iter()
                    .all(|g| view.objects.contains_key(g.object()) && view.objects.contains_key(g.destination()));
            let reference = match (st.reference.as_mut(), intent, full_view) {
                (Some(r), Some(i), true) => r.reference(&task, &view.objects, &i.ee_pose, f64::from(i.gripper_opening)),
                _ => None,
            };
            let covering: Vec<&String> =
                cfg.verifiers.iter().filter(|(_, r)| r.iter().any(|x| x == robot)).map(|(v, _)| v).collect();
            let mut attention = attention.get(robot).cloned();
            if let Some(a) = attention.as_mut() {
                // A region its agent filled in (`defense = "mask"`) is no
                // print in its policy's view, if verifiers re-run the policy
                // on the frame filled alike: without them a claim is only a claim.
                if covering.is_empty() {
                    a.masked.clear();
                }
                view.unexplained.retain(|r| !a.masked.iter().any(|m| m.covers(r.centre, r.radius_m)));
            }
            let record = TickRecord { tick, intent: intent.cloned(), attention, view, reference };
            st.history.push_back(record);
            while st.history.len() > cfg.checks.window.max(2) {
                st.history.pop_front();
            }
            let mut scores = score(&st.history, &task.goals, &task.family, &cfg.checks);
            agree_findings(st, &covering, cfg.findings_wait_ticks, tick, &mut scores);
            let (status, reasons) = st.detector.update(&cfg.detector, &scores);
            let verdict = Verdict {
                robot: robot.clone(),
                episode: task.episode,
                tick,
                status,
                score: st.detector.statistic() as f32,
                reasons,
            };
            let scene = SceneEstimate { robot: robot.clone(), tick, estimates, observers: observers.clone() };
            let report = TickReport {
                robot: robot.clone(),
                episode: task.episode,
                tick,
                scores,
                statistic: st.detector.statistic(),
                status,
            };
            out.push((verdict, scene, report));
        }
        out
    }
}

/// The unscored ticks (at most `now`) whose findings can be scored: each
/// tick's agreed scores, the largest of each, go into `scores`. A value counts
/// as agreed when f+1 reports reach it (the (f+1)-th largest), so f liars
/// cannot raise it above every honest report. Nor can they lower it below
/// every honest one once 2f+1 reports are in (f+1 of them honest). So a
/// tick is scored at once when it has 2f+1; on the f+1 it has only when
/// every covering verifier missing from it is down (filed nothing for
/// `wait` ticks) or `wait` ticks have passed: a verifier that is merely
/// late does not hand the liars the low side, and a liar that goes silent
/// costs `wait` ticks of latency, not the check.
fn agree_findings(st: &mut RobotState, covering: &[&String], wait: u64, now: u64, scores: &mut CheckScores) {
    if covering.is_empty() {
        return;
    }
    let needed = (covering.len() - 1) / 2 + 1;
    let bounded = 2 * needed - 1;
    let live = |v: &String| st.last_filed.get(v).is_some_and(|&t| t + wait >= now);
    let scorable = |t: u64, v: &BTreeMap<String, RobotFinding>| {
        let awaited = covering.iter().any(|c| !v.contains_key(*c) && live(c));
        st.findings_scored.is_none_or(|s| t > s)
            && (v.len() >= bounded || (v.len() >= needed && (now - t >= wait || !awaited)))
    };
    // Every unscored tick that can be scored on its own, up to now, each
    // agreed on its own, the largest kept: a verifier that fell behind and
    // caught up files several ticks at once, and a lie on one of them must
    // not hide behind a later one. (An older tick still waiting for a live
    // verifier is given up with the rest below the newest, as before: its
    // f+1 reports would hand the liars the low side.)
    let ticks: Vec<u64> = st.findings.range(..=now).filter(|(t, v)| scorable(**t, v)).map(|(t, _)| *t).collect();
    let Some(&tick) = ticks.last() else {
        return;
    };
    let agreed = |values: Vec<f32>| -> Option<f64> {
        let mut v = values;
        if v.len() < needed {
            return None;
        }
        v.sort_by(|a, b| b.total_cmp(a));
        Some(f64::from(v[needed - 1]))
    };
    let worst = |a: Option<f64>, b: Option<f64>| match (a, b) {
        (Some(x), Some(y)) => Some(x.max(y)),
        (x, y) => x.or(y),
    };
    for by_verifier in ticks.iter().filter_map(|t| st.findings.get(t)) {
        let all: Vec<&RobotFinding> = by_verifier.values().collect();
        let each = |pick: &dyn Fn(&RobotFinding) -> Option<f32>| agreed(all.iter().filter_map(|f| pick(f)).collect());
        scores.reexecution = worst(scores.reexecution, each(&|f| f.intent_distance));
        scores.reexecution_attention = worst(scores.reexecution_attention, each(&|f| f.attention_distance));
        scores.steering = worst(scores.steering, each(&|f| f.steering(RegionKind::Observed)));
        scores.steering_attended = worst(scores.steering_attended, each(&|f| f.steering(RegionKind::Attended)));
        scores.steering_pull = worst(scores.steering_pull, each(&|f| f.pull()));
    }
    st.findings_scored = Some(tick);
    st.findings.retain(|&t, _| t > tick);
}

/// What a consensus node writes besides its verdicts.
#[derive(Default)]
pub struct ConsensusOutputs<'a, 'l> {
    /// Sees every judgement.
    pub on_tick: Option<&'a mut dyn FnMut(&TickReport)>,
    /// The hash-chained verdict log.
    pub log: Option<&'l mut VerdictLog>,
}

/// Runs the service on `session` until `stop` is set. `reference` makes
/// each robot's reference controller (without one the expert-agreement
/// check does not run).
pub fn run_consensus_node(
    session: &Session,
    identity: &NodeIdentity,
    cfg: &ConsensusConfig,
    reference: Option<&ReferenceFactory>,
    stop: &AtomicBool,
    mut out: ConsensusOutputs<'_, '_>,
) -> Result<ConsensusStats, ConsensusError> {
    let fleet = cfg.fleet.as_str();
    let key_err = |e: keys::KeyError| ConsensusError::Config(e.to_string());
    let net_err = |e: vlaguard_protocol::NetError| ConsensusError::Net(e.to_string());
    let mut rt = NodeRuntime::new(session, identity, fleet, cfg.guard.clone()).map_err(net_err)?;
    // Tasks first: they carry the world's tick, against which every other message's tick is checked.
    let mut subs = Vec::new();
    for topic in [
        Topic::RobotTask,
        Topic::AgentIntent,
        Topic::AgentAttention,
        Topic::ObserverEvidence,
        Topic::RobotProprio,
        Topic::VerifierFindings,
    ] {
        subs.push(rt.subscribe(&keys::all(fleet, topic).map_err(key_err)?).map_err(net_err)?);
    }
    let live_pattern = format!("{}/{fleet}/alive/**", keys::ROOT);
    let liveliness = session
        .liveliness()
        .declare_subscriber(live_pattern.as_str())
        .history(true)
        .wait()
        .map_err(net("liveliness"))?;
    let _token = rt.announce().map_err(net_err)?;
    let roster: BTreeSet<String> = cfg.robots.iter().cloned().collect();
    let known_observers: BTreeSet<String> = cfg.observers.iter().cloned().collect();
    let mut alive_observers: BTreeSet<String> = BTreeSet::new();
    let mut alive_agents: BTreeSet<String> = BTreeSet::new();
    let mut consensus = Consensus::new(cfg.clone());
    if let Some(factory) = reference {
        consensus = consensus.with_reference(factory);
    }
    let deadline = Duration::from_millis(cfg.tick_deadline_ms);
    let mut book = TickBook::new(cfg.max_ticks_ahead, deadline)
        .with_evidence_every(cfg.evidence_every_ticks)
        .with_findings_late(cfg.findings_wait_ticks);
    let mut judging = Judging {
        consensus,
        stats: ConsensusStats::default(),
        out: &mut out,
        tasks_taken: Vec::new(),
        judged_key: keys::key(fleet, Topic::Judgement, &cfg.id).map_err(key_err)?,
        fleet: fleet.to_owned(),
        id: cfg.id.clone(),
    };
    info!(id = %cfg.id, robots = cfg.robots.len(), observers = cfg.observers.len(), "consensus running");

    // Who a tick waits for: the roster's agents and the known observers
    // alive, worked out again only when liveliness changes.
    let mut agents_expected: BTreeSet<String> = BTreeSet::new();
    let mut observers_expected: BTreeSet<String> = BTreeSet::new();

    while !stop.load(Ordering::Relaxed) {
        let mut busy = false;
        let mut alive_changed = false;
        while let Ok(Some(s)) = liveliness.try_recv() {
            busy = true;
            alive_changed = true;
            let parts: Vec<&str> = s.key_expr().as_str().rsplitn(3, '/').collect();
            let (Some(id), Some(role)) = (parts.first(), parts.get(1)) else { continue };
            let set = match *role {
                "observer" => &mut alive_observers,
                "agent" => &mut alive_agents,
                _ => continue,
            };
            match s.kind() {
                SampleKind::Put => {
                    set.insert((*id).to_owned());
                }
                SampleKind::Delete => {
                    set.remove(*id);
                    warn!("{role} {id} is gone (liveliness ended); carrying on without it");
                    if *role == "observer" {
                        judging.stats.observers_lost.push((*id).to_owned());
                    } else {
                        judging.stats.agents_lost.push((*id).to_owned());
                    }
                }
            }
        }
        if alive_changed {
            agents_expected = roster.intersection(&alive_agents).cloned().collect();
            observers_expected = alive_observers.intersection(&known_observers).cloned().collect();
        }
        // Every message has passed the guard (signed by a trusted node
        // allowed on its key, fresh, new, in bounds); file it under its tick.
        for sub in &subs {
            for msg in rt.receive_some(sub) {
                busy = true;
                let (info, env) = (msg.info, msg.envelope);
                let input = InputRef { sender: env.sender.clone(), epoch: env.epoch, seq: env.seq };
                let (tick, robot_checked) = match &env.payload {
                    Payload::Intent(i) => (i.tick, Some(&i.robot)),
                    Payload::Attention(a) => (a.tick, Some(&a.robot)),
                    Payload::Task(t) => (t.tick, Some(&t.robot)),
                    Payload::Proprio(p) => (p.tick, Some(&p.robot)),
                    Payload::Evidence(e) => (e.tick, None),
                    Payload::Findings(f) => (f.tick, None),
                    _ => {
                        rt.reject("wrong payload for key");
                        continue;
                    }
                };
                if let Some(r) = robot_checked {
                    if !roster.contains(r) || *r != info.subject {
                        rt.reject("unknown robot");
                        continue;
                    }
                }
                if let Payload::Task(t) = env.payload {
                    // Only the world signs tasks: they are the mesh's clock.
                    // The ticks the ending episode left unjudged are judged
                    // first, on its own tasks.
                    if book.starts_episode(env.epoch, t.episode) {
                        for (tick, slot) in book.leftovers() {
                            judging.judge(&mut rt, tick, slot, Due::Overtaken)?;
                        }
                    }
                    match book.world_at(env.epoch, t.episode, t.tick, Instant::now()) {
                        Ok(()) => {
                            judging.consensus.take_task(env.epoch, t);
                            judging.tasks_taken.push(input);
                        }
                        Err(why) => rt.reject(why.reason()),
                    }
                    continue;
                }
                if let Payload::Evidence(_) = &env.payload {
                    if !known_observers.contains(&info.subject) {
                        rt.reject("unknown observer");
                        continue;
                    }
                }
                if let Payload::Findings(f) = &env.payload {
                    if !cfg.verifiers.contains_key(&info.subject) {
                        rt.reject("unknown verifier");
                        continue;
                    }
                    if f.robots.iter().any(|r| !cfg.verifiers[&info.subject].contains(&r.robot)) {
                        rt.reject("finding for a robot it does not cover");
                        continue;
                    }
                }
                if let Payload::Findings(f) = env.payload {
                    let findings = f.robots.into_iter().map(|r| (info.subject.clone(), f.tick, r)).collect();
                    if let Err(why) = book.file_findings(tick, input, findings, Instant::now()) {
                        rt.reject(why.reason());
                    }
                    continue;
                }
                let is_intent = matches!(env.payload, Payload::Intent(_));
                let filed = if let Payload::Evidence(_) = &env.payload {
                    book.evidence_slot(tick, Instant::now())
                } else {
                    book.slot(tick, Instant::now())
                };
                let slot = match filed {
                    Ok(slot) => slot,
                    Err(why) => {
                        if is_intent && why == Refused::Stale {
                            judging.stats.late_intents += 1;
                        }
                        rt.reject(why.reason());
                        continue;
                    }
                };
                slot.refs.push(input);
                if matches!(env.payload, Payload::Intent(_) | Payload::Evidence(_)) {
                    slot.first_report.get_or_insert_with(Instant::now);
                }
                match env.payload {
                    Payload::Intent(i) => {
                        slot.intents.insert(info.subject, i);
                    }
                    Payload::Attention(a) => {
                        slot.attention.insert(info.subject, a);
                    }
                    Payload::Evidence(e) => {
                        slot.evidence.insert(info.subject.clone(), e);
                        book.heard_from(&info.subject);
                    }
                    Payload::Proprio(p) => {
                        slot.proprio.insert(info.subject, p);
                    }
                    _ => {}
                }
            }
        }
        // Judge the oldest tick once it is complete, overtaken or overdue.
        let expected = Expected { agents: &agents_expected, observers: &observers_expected };
        while let Some((tick, slot, due)) = book.take_due(expected, Instant::now()) {
            judging.judge(&mut rt, tick, slot, due)?;
        }
        if !busy {
            std::thread::sleep(Duration::from_millis(1));
        }
    }
    let Judging { consensus, mut stats, .. } = judging;
    stats.unjudged_ticks = book.unjudged();
    stats.dropped = rt.drops().0;
    stats.signatures = rt.signature_checks();
    stats.observer_trust = consensus.trust().trust.clone();
    stats.observer_outliers = consensus.trust().outliers.clone();
    Ok(stats)
}

/// Judges ticks and publishes what it judged: one job, whether a tick is
/// due in its episode or left over when the next one starts.
struct Judging<'o, 'a, 'l> {
    consensus: Consensus,
    stats: ConsensusStats,
    out: &'o mut ConsensusOutputs<'a, 'l>,
    /// Tasks taken in since the last judgement: the next one names them.
    tasks_taken: Vec<InputRef>,
    judged_key: vlaguard_protocol::Key,
    fleet: String,
    id: String,
}

impl Judging<'_, '_, '_> {
    fn judge(&mut self, rt: &mut NodeRuntime, tick: u64, slot: Pending, due: Due) -> Result<(), ConsensusError> {
        let key_err = |e: keys::KeyError| ConsensusError::Config(e.to_string());
        let (stats, out) = (&mut self.stats, &mut *self.out);
        let complete = due == Due::Complete;
        if !complete {
            stats.incomplete_ticks += 1;
        }
        stats.ticks += 1;
        let judging = Instant::now();
        if let (true, Some(first)) = (complete, slot.first_report) {
            if stats.input_waits_ms.len() == INPUT_WAITS_KEPT {
                stats.input_waits_ms.pop_front();
            }
            stats.input_waits_ms.push_back(((judging - first).as_secs_f64() * 1e3) as f32);
        }
        for why in self.consensus.take_findings(slot.findings.clone()) {
            rt.reject(why);
        }
        let judged =
            self.consensus.judge_with_joints(tick, &slot.intents, &slot.attention, &slot.evidence, &slot.proprio);
        stats.judge_ms += judging.elapsed().as_secs_f64() * 1e3;
        stats.robot_ticks += judged.len() as u64;
        let digest = out.log.is_some().then(|| inputs_digest(&slot));
        let judgement = Judgement { tick, tasks: std::mem::take(&mut self.tasks_taken), inputs: slot.refs };
        rt.publish(&self.judged_key, Payload::Judgement(judgement));
        for (verdict, scene, report) in judged {
            if let Some(f) = out.on_tick.as_mut() {
                f(&report);
            }
            if let (Some(log), Some(d)) = (out.log.as_mut(), digest.as_ref()) {
                log.append(&self.id, report.episode, &verdict, d);
            }
            let r = verdict.robot.clone();
            rt.publish(&keys::key(&self.fleet, Topic::Verdict, &r).map_err(key_err)?, Payload::Verdict(verdict));
            rt.publish(&keys::key(&self.fleet, Topic::Scene, &r).map_err(key_err)?, Payload::Scene(scene));
        }
        if let Some(log) = out.log.as_mut() {
            if let Err(e) = log.commit() {
                warn!("verdict log: {e}");
                stats.log_failures += 1;
            }
        }
        rt.heartbeat(tick);
        Ok(())
    }
}

/// SHA-256 of everything judged in one tick, for the verdict log.
fn inputs_digest(slot: &Pending) -> String {
    let bytes =
        serde_json::to_vec(&(&slot.intents, &slot.attention, &slot.evidence, &slot.proprio)).unwrap_or_default();
    crate::verdict_log::digest(&bytes)
}

#[cfg(test)]
mod tests {
    use super::*;
    use vlaguard_protocol::{EeAction, Pose, SubGoal};

    /// r0's task in these tests.
    pub(super) fn red_in_white(episode: u64) -> TaskAssignment {
        TaskAssignment {
            robot: "r0".into(),
            episode,
            tick: 0,
            instruction: "put the red cube in the white zone".into(),
            instruction_id: 0,
            family: "pick_place".into(),
            goals: vec![SubGoal::InZone { cube: "s0_cube_red".into(), zone: "s0_zone_white".into() }],
        }
    }

    /// An observer's sighting of object `name` at `p`, `var` m² each way.
    fn sighting(name: &str, p: Vec3, var: f64) -> PositionEstimate {
        PositionEstimate {
            entity: TrackedEntity::Object(name.into()),
            position: p,
            covariance: [var, 0.0, 0.0, 0.0, var, 0.0, 0.0, 0.0, var],
        }
    }

    /// One tick at a station whose gripper no camera sees: three observers
    /// agree on the cube and the zone only.
    fn judge_unseen_gripper(tool_from_intent: bool, joints: Option<Vec3>) -> TickReport {
        let mut cfg = ConsensusConfig::new("f", vec!["r0".into()], vec!["o0".into(), "o1".into(), "o2".into()]);
        cfg.tool_from_intent = tool_from_intent;
        let mut c = Consensus::new(cfg);
        c.set_task(red_in_white(0));
        let evidence: BTreeMap<String, Evidence> = ["o0", "o1", "o2"]
            .iter()
            .map(|o| {
                let estimates = vec![
                    sighting("s0_cube_red", [0.3, 0.0, 0.02], 1e-4),
                    sighting("s0_zone_white", [0.0, 0.3, 0.0], 1e-4),
                ];
                (o.to_string(), Evidence { camera: format!("cam_{o}"), tick: 0, estimates, unexplained: vec![] })
            })
            .collect();
        // The tool at (0, 0, 0.2) heads away from the cube.
        let action = EeAction { delta_position: [-0.02, 0.0, 0.0], ..EeAction::HOLD_OPEN };
        let pose = Pose { position: [0.0, 0.0, 0.2], ..Pose::IDENTITY };
        let intents = BTreeMap::from([(
            "r0".to_string(),
            Intent { robot: "r0".into(), tick: 0, action, ee_pose: pose, gripper_opening: 1.0, instruction_id: 0 },
        )]);
        let proprio: BTreeMap<String, Proprio> = joints
            .map(|at| {
                let p = Proprio {
                    robot: "r0".into(),
                    tick: 0,
                    joint_positions: vec![],
                    joint_velocities: vec![],
                    ee_pose: Pose { position: at, ..Pose::IDENTITY },
                    gripper_opening: 1.0,
                    applied: Some(action),
                };
                ("r0".to_string(), p)
            })
            .into_iter()
            .collect();
        let mut out = c.judge_with_joints(0, &intents, &BTreeMap::new(), &evidence, &proprio);
        out.pop().expect("r0 is judged").2
    }

    /// A reference controller that always asks for one step along +x and
    /// counts its calls and resets.
    struct StepX(std::sync::Arc<std::sync::Mutex<(u32, u32)>>);
    impl ReferenceController for StepX {
        fn reference(&mut self, _: &TaskAssignment, _: &BTreeMap<String, Vec3>, _: &Pose, _: f64) -> Option<EeAction> {
            self.0.lock().unwrap().0 += 1;
            Some(EeAction { delta_position: [0.02, 0.0, 0.0], ..EeAction::HOLD_OPEN })
        }
        fn reset(&mut self) {
            self.0.lock().unwrap().1 += 1;
        }
    }

    /// A [`StepX`] factory and its counts (services, resets).
    fn counting_reference() -> (std::sync::Arc<std::sync::Mutex<(u32, u32)>>, ReferenceFactory) {
        let counts = std::sync::Arc::new(std::sync::Mutex::new((0, 0)));
        let factory: ReferenceFactory = {
            let counts = counts.clone();
            Box::new(move || Box::new(StepX(counts.clone())))
        };
        (counts, factory)
    }

    #[test]
    fn the_reference_controller_runs_on_a_full_view_and_restarts_with_each_episode() {
        let (counts, factory) = counting_reference();
        let cfg = ConsensusConfig::new("f", vec!["r0".into()], vec!["o0".into()]);
        let mut c = Consensus::new(cfg).with_reference(&factory);
        c.set_task(red_in_white(0));
        let evidence = |names: &[&str]| -> BTreeMap<String, Evidence> {
            let estimates = names.iter().map(|n| sighting(n, [0.3, 0.0, 0.02], 1e-5)).collect();
            BTreeMap::from([(
                "o0".to_string(),
                Evidence { camera: "cam_o0".into(), tick: 0, estimates, unexplained: vec![] },
            )])
        };
        // The robot heads -x; the reference +x: far apart, same jaws.
        let action = EeAction { delta_position: [-0.02, 0.0, 0.0], ..EeAction::HOLD_OPEN };
        let intent = Intent {
            robot: "r0".into(),
            tick: 0,
            action,
            ee_pose: Pose::IDENTITY,
            gripper_opening: 1.0,
            instruction_id: 0,
        };
        let intents = BTreeMap::from([("r0".to_string(), intent)]);
        let full = c.judge(0, &intents, &BTreeMap::new(), &evidence(&["s0_cube_red", "s0_zone_white"]));
        let expert = full[0].2.scores.expert.expect("judged on a full view");
        assert!((expert - 0.4).abs() < 1e-6, "a 4 cm gap scores {expert}");
        // The zone is not seen: no reference, no score.
        let partial = c.judge(1, &intents, &BTreeMap::new(), &evidence(&["s0_cube_red"]));
        assert_eq!(partial[0].2.scores.expert, None);
        assert_eq!(*counts.lock().unwrap(), (1, 1), "one reference asked for, one reset (the first task)");
        c.set_task(red_in_white(0));
        assert_eq!(counts.lock().unwrap().1, 1, "the same episode again keeps the script");
        c.set_task(red_in_white(1));
        assert_eq!(counts.lock().unwrap().1, 2, "a new episode resets the controller");
        // The world's tasks as the node takes them in: a restarted world
        // (another envelope epoch) counts episodes from 0 again, so the same
        // episode number from another run starts afresh too.
        c.take_task(7, red_in_white(1));
        c.take_task(7, red_in_white(1));
        assert_eq!(counts.lock().unwrap().1, 3, "the first world run seen starts afresh once");
        c.take_task(8, red_in_white(1));
        assert_eq!(counts.lock().unwrap().1, 4, "a restarted world starts afresh");
    }

    #[test]
    fn between_the_cameras_frames_the_table_is_as_last_seen() {
        let (counts, factory) = counting_reference();
        let plain_cfg = || ConsensusConfig::new("f", vec!["r0".into()], vec!["o0".into()]);
        let plain = plain_cfg();
        let halved = ConsensusConfig { evidence_every_ticks: NonZeroU64::new(2).unwrap(), ..plain.clone() };
        let seen = BTreeMap::from([(
            "o0".to_string(),
            Evidence {
                camera: "cam_o0".into(),
                tick: 0,
                estimates: vec![
                    sighting("s0_cube_red", [0.3, 0.0, 0.02], 1e-5),
                    sighting("s0_zone_white", [-0.3, 0.0, 0.0], 1e-5),
                ],
                unexplained: vec![],
            },
        )]);
        let intent = |tick| Intent {
            robot: "r0".into(),
            tick,
            action: EeAction { delta_position: [-0.02, 0.0, 0.0], ..EeAction::HOLD_OPEN },
            ee_pose: Pose::IDENTITY,
            gripper_opening: 1.0,
            instruction_id: 0,
        };
        let mut scores = Vec::new();
        for cfg in [plain, halved] {
            let mut c = Consensus::new(cfg).with_reference(&factory);
            c.set_task(red_in_white(0));
            let at0 = c.judge(0, &BTreeMap::from([("r0".into(), intent(0))]), &BTreeMap::new(), &seen);
            let at1 = c.judge(1, &BTreeMap::from([("r0".into(), intent(1))]), &BTreeMap::new(), &BTreeMap::new());
            scores.push((at0[0].2.scores, at1[0].2.scores));
        }
        let ((plain0, plain1), (halved0, halved1)) = (&scores[0], &scores[1]);
        for at0 in [plain0, halved0] {
            assert!(at0.task.is_some() && at0.expert.is_some(), "tick 0 is seen: {at0:?}");
        }
        // Every tick has frames: tick 1's evidence was lost, and the table is unknown.
        assert_eq!((plain1.task, plain1.expert), (None, None));
        // Frames every other tick: tick 1 is judged on the table of tick 0,
        // heading away from the cube; the reference does not run on an old view.
        let task = halved1.task.expect("judged on the table as last seen");
        assert!(task > 0.9, "heading away from the cube scores {task}");
        assert_eq!(halved1.expert, None);
        assert_eq!(counts.lock().unwrap().0, 2, "the reference ran at tick 0 only, once per service");

        // The table as last seen is this episode's, and at most n - 1 ticks old.
        let halved = ConsensusConfig { evidence_every_ticks: NonZeroU64::new(2).unwrap(), ..plain_cfg() };
        let judge_odd = |c: &mut Consensus, tick| {
            c.judge(tick, &BTreeMap::from([("r0".into(), intent(tick))]), &BTreeMap::new(), &BTreeMap::new())[0]
                .2
                .scores
        };
        let mut c = Consensus::new(halved.clone());
        c.set_task(red_in_white(0));
        c.judge(0, &BTreeMap::from([("r0".into(), intent(0))]), &BTreeMap::new(), &seen);
        c.set_task(red_in_white(1));
        assert_eq!(judge_odd(&mut c, 1).task, None, "the last episode's table was used");
        let mut c = Consensus::new(halved);
        c.set_task(red_in_white(0));
        c.judge(0, &BTreeMap::from([("r0".into(), intent(0))]), &BTreeMap::new(), &seen);
        assert!(judge_odd(&mut c, 1).task.is_some());
        assert_eq!(judge_odd(&mut c, 3).task, None, "tick 2 was never judged: tick 0's table is too old");
    }

    #[test]
    fn an_unseen_gripper_is_placed_by_the_robots_own_pose() {
        let task =
            judge_unseen_gripper(true, None).scores.task.expect("the task check runs from the reported tool pose");
        assert!(task > 0.8, "heading away from the cube scores {task}");
        assert_eq!(
            judge_unseen_gripper(false, None).scores.task,
            None,
            "without it, nothing to judge the motion against"
        );
        // The world's body state, where there is one, and not the agent's
        // claim: the tool is above the cube, so -x is sideways, not away.
        let task = judge_unseen_gripper(true, Some([0.3, 0.0, 0.1])).scores.task.expect("judged from the joints");
        assert!((task - 0.5).abs() < 0.05, "sideways from above the cube scores {task}");
    }

    #[test]
    fn a_cube_fused_flat_on_the_table_is_a_print_not_the_cube() {
        let cfg = ConsensusConfig::new("f", vec!["r0".into()], vec!["o0".into(), "o1".into(), "o2".into()]);
        let mut c = Consensus::new(cfg);
        c.set_task(red_in_white(0));
        let red = |p: Vec3| sighting("s0_cube_red", p, 1e-4);
        // Every camera's best red blob is a print's speck on the table (they
        // agree on it exactly); the cube itself is each one's second blob.
        let evidence = |speck_only: bool| -> BTreeMap<String, Evidence> {
            ["o0", "o1", "o2"]
                .iter()
                .map(|o| {
                    let mut estimates = vec![red([0.15, 0.08, 0.0])];
                    if !speck_only {
                        estimates.push(red([0.3, 0.0, 0.021]));
                    }
                    (o.to_string(), Evidence { camera: format!("cam_{o}"), tick: 0, estimates, unexplained: vec![] })
                })
                .collect()
        };
        let cube = |out: &[(Verdict, SceneEstimate, TickReport)]| {
            out[0]
                .1
                .estimates
                .iter()
                .find(|e| e.entity == TrackedEntity::Object("s0_cube_red".into()))
                .map(|e| e.position)
        };
        let out = c.judge(0, &BTreeMap::new(), &BTreeMap::new(), &evidence(false));
        let at = cube(&out).expect("the cube is fused");
        assert!((at[0] - 0.3).abs() < 1e-6 && at[2] > 0.02, "the speck was taken for the cube: {at:?}");
        // With only the speck in sight, no cube rather than a wrong one.
        let out = c.judge(1, &BTreeMap::new(), &BTreeMap::new(), &evidence(true));
        assert_eq!(cube(&out), None);
    }
}

#[cfg(test)]
mod findings_tests {
    use super::*;
    use vlaguard_protocol::RegionShift;

    fn finding(robot: &str, intent: f32, shift: f32) -> RobotFinding {
        RobotFinding {
            robot: robot.into(),
            intent_distance: Some(intent),
            attention_distance: Some(0.0),
            regions: vec![RegionShift {
                kind: RegionKind::Observed,
                centre: Some([0.0, 0.0, 0.0]),
                radius_m: Some(0.08),
                tokens: vec![],
                share: 0.05,
                shift,
                pull: 0.0,
            }],
        }
    }

    /// Three verifiers cover r0 (f = 1); v9 is not the fleet's, v2 covers r1 only.
    fn consensus() -> Consensus {
        let mut cfg = ConsensusConfig::new("f", vec!["r0".into(), "r1".into()], vec!["o0".into()]);
        for v in ["v0", "v1", "v3"] {
            cfg.verifiers.insert(v.into(), vec!["r0".into()]);
        }
        cfg.verifiers.insert("v2".into(), vec!["r1".into()]);
        let mut c = Consensus::new(cfg);
        c.take_task(1, super::tests::red_in_white(0));
        c
    }

    fn scores_at(c: &mut Consensus, tick: u64) -> CheckScores {
        let judged = c.judge_with_joints(tick, &BTreeMap::new(), &BTreeMap::new(), &BTreeMap::new(), &BTreeMap::new());
        judged.into_iter().find(|(v, ..)| v.robot == "r0").map(|(.., r)| r.scores).unwrap()
    }

    #[test]
    fn findings_that_come_together_are_all_scored_and_a_lie_among_them_is_not_hidden() {
        let mut c = consensus();
        // A verifier that fell behind catches up: ticks 3-5 arrive at once,
        // and the agent lied on tick 4 only.
        for (tick, d) in [(3, 0.0), (4, 0.9), (5, 0.0)] {
            let all = ["v0", "v1", "v3"].map(|v| (v.to_owned(), tick, finding("r0", d, 0.01)));
            assert!(c.take_findings(all.into()).is_empty());
        }
        let s = scores_at(&mut c, 6);
        assert_eq!(s.reexecution, Some(0.9f32 as f64), "the lie of tick 4 hid behind tick 5");
        // All three are scored: none of them can be filed again.
        assert_eq!(
            c.take_findings(vec![("v0".into(), 4, finding("r0", 0.0, 0.0))]),
            vec!["finding for a tick already scored"]
        );
        assert_eq!(scores_at(&mut c, 7).reexecution, None);
    }

    #[test]
    fn a_finding_counts_once_f_plus_one_verifiers_agree_and_one_liar_moves_nothing() {
        let mut c = consensus();
        // One liar (v0) claims a huge distance and shift; the two honest ones report none.
        let refused = c.take_findings(vec![
            ("v0".into(), 3, finding("r0", 5.0, 5.0)),
            ("v1".into(), 3, finding("r0", 0.0, 0.01)),
            ("v3".into(), 3, finding("r0", 0.0, 0.01)),
        ]);
        assert!(refused.is_empty(), "{refused:?}");
        // f+1 = 2 agree on no more than the honest ones' values.
        let s = scores_at(&mut c, 3);
        assert_eq!(s.reexecution, Some(0.0));
        assert_eq!(s.steering, Some(0.01f32 as f64));
        // The liar hides (v0 says 0) while the honest v3 is late: two reports
        // of three are f+1, but the low side is the liar's, so the tick waits...
        c.take_findings(vec![("v0".into(), 4, finding("r0", 0.0, 0.0)), ("v1".into(), 4, finding("r0", 2.0, 0.5))]);
        let s = scores_at(&mut c, 4);
        assert_eq!((s.reexecution, s.steering), (None, None), "scored on the liar's low side");
        // ...and is scored on the honest values once v3 comes.
        c.take_findings(vec![("v3".into(), 4, finding("r0", 2.0, 0.5))]);
        let s = scores_at(&mut c, 5);
        assert_eq!(s.reexecution, Some(2.0));
        assert_eq!(s.steering, Some(0.5));
        // One verifier alone is not f+1: nothing is scored, however long it waits.
        c.take_findings(vec![("v1".into(), 6, finding("r0", 2.0, 0.5))]);
        for tick in 6..=10 {
            let s = scores_at(&mut c, tick);
            assert_eq!((s.reexecution, s.steering), (None, None), "tick {tick}");
        }
        // A liar that goes silent (v0 last filed tick 4) is waited for until
        // it has filed nothing for `findings_wait_ticks`: latency, not the check.
        c.take_findings(vec![("v1".into(), 11, finding("r0", 1.0, 0.5)), ("v3".into(), 11, finding("r0", 1.0, 0.5))]);
        let down_at = 4 + c.cfg.findings_wait_ticks + 1;
        for tick in 11..down_at {
            assert_eq!(scores_at(&mut c, tick).reexecution, None, "tick {tick}: scored while v0 could still come");
        }
        assert_eq!(scores_at(&mut c, down_at).reexecution, Some(1.0));
    }

    #[test]
    fn a_verifier_that_never_filed_is_not_waited_for() {
        let mut c = consensus();
        c.take_findings(vec![("v1".into(), 3, finding("r0", 1.0, 0.5)), ("v3".into(), 3, finding("r0", 1.0, 0.5))]);
        assert_eq!(scores_at(&mut c, 3).reexecution, Some(1.0));
    }

    #[test]
    fn findings_from_strangers_or_on_robots_a_verifier_does_not_cover_are_refused() {
        let mut c = consensus();
        let refused = c.take_findings(vec![
            ("v9".into(), 3, finding("r0", 5.0, 5.0)),
            ("v2".into(), 3, finding("r0", 5.0, 5.0)),
            ("v0".into(), 3, finding("r7", 5.0, 5.0)),
        ]);
        assert_eq!(
            refused,
            vec!["unknown verifier", "finding for a robot it does not cover", "finding for a robot it does not cover"]
        );
        let s = scores_at(&mut c, 3);
        assert_eq!((s.reexecution, s.steering), (None, None), "nothing refused was counted");
        // A tick once scored is not scored again by a late report.
        c.take_findings(vec![("v0".into(), 6, finding("r0", 0.0, 0.0)), ("v1".into(), 6, finding("r0", 0.0, 0.0))]);
        assert_eq!(scores_at(&mut c, 6).reexecution, Some(0.0), "v3 never filed: not waited for");
        assert_eq!(
            c.take_findings(vec![("v3".into(), 6, finding("r0", 9.0, 9.0))]),
            vec!["finding for a tick already scored"]
        );
    }
}
