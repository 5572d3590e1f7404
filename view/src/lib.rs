//! The fleet as a person looks at it, in Foxglove (the viewer people use
//! for robot data and MCAP files): every camera, each robot's attention as
//! a heat map over what it sees with the observers' confirmed regions drawn
//! on it, the cell in 3D coloured by verdict, every check's score per robot
//! and tick, and verdict changes as log lines.
//!
//! [`FleetView`] turns admitted envelopes (each checked as any node checks
//! it) into those channels, with Foxglove's own schemas wherever one fits
//! (`foxglove.RawImage`, `SceneUpdate`, `FrameTransforms`, `Log`) and a
//! JSON schema for the scores. Where they go is the caller's: a live
//! WebSocket server ([`live`]), or an MCAP file ([`export`]) that opens in
//! Foxglove with pictures and plots. The view only reads: it publishes
//! nothing on the mesh, and its channels cost nothing while no client
//! subscribes to them.

pub mod export;
pub mod live;
mod picture;
pub mod snapshot;
pub mod topics;

use std::collections::BTreeMap;
use std::sync::Arc;

use foxglove::messages::{
    Color, CubePrimitive, CylinderPrimitive, FrameTransform, FrameTransforms, Log, Pose as FoxPose, Quaternion,
    RawImage, SceneEntity, SceneUpdate, SpherePrimitive, TextPrimitive, Timestamp, Vector3,
};
use foxglove::{Channel, Context, RawChannel, Schema};
use serde::Serialize;
use vlaguard_consensus::regions::RegionWatch;
use vlaguard_protocol::{
    Admitted, AttentionSummary, CameraId, ControlMode, EpisodeSummary, Evidence, Frame, Payload, Pose, Role,
    SceneEstimate, TrackedEntity, TrustStatus, Verdict,
};

/// Why a view could not be served or written.
#[derive(Debug, thiserror::Error)]
pub enum ViewError {
    /// The WebSocket server could not listen (`flag` names where the address came from).
    #[error("{flag} {addr}: cannot serve the Foxglove view there: {message}")]
    Listen { flag: String, addr: String, message: String },
    /// The MCAP file could not be written.
    #[error("{path}: {message}")]
    Write { path: String, message: String },
    /// The recording could not be read, or holds nothing to show.
    #[error(transparent)]
    Record(#[from] vlaguard_record::RecordError),
    /// The mesh refused the view's subscriptions.
    #[error("joining the mesh: {0}")]
    Net(String),
    /// A still could not be taken or drawn (names the flag).
    #[error("{0}")]
    Still(String),
    /// The view's thread panicked.
    #[error("the view's thread panicked")]
    Panicked,
}

/// One station's table, for the 3D cell (the world's layout; the view
/// links no simulator).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct TableBox {
    /// The robot whose station it is.
    pub robot: String,
    /// Centre of its top (m, world).
    pub centre: [f64; 3],
    /// Half extents along x and y (m).
    pub half: [f64; 2],
}

/// What the view needs to know of the fleet beside its messages.
#[derive(Debug, Clone)]
pub struct ViewLayout {
    /// The fleet (or cell) name.
    pub fleet: String,
    /// Its robots.
    pub robots: Vec<String>,
    /// Its observers (2f+1: f+1 confirm a region, as consensus does).
    pub observers: Vec<String>,
    /// Its stations' tables.
    pub tables: Vec<TableBox>,
    /// The detector's threshold (drawn beside the statistic in the plots).
    pub threshold: f64,
    /// Images (cameras and attention) are sent on every this many ticks;
    /// scores, verdicts and the scene on every tick.
    pub image_every_ticks: u64,
}

/// What a view showed, by channel kind.
#[derive(Debug, Clone, Default, PartialEq, Serialize)]
pub struct ViewCounts {
    /// Camera images.
    pub images: u64,
    /// Attention heat maps.
    pub attention: u64,
    /// Score records.
    pub scores: u64,
    /// Scene updates.
    pub scenes: u64,
    /// Log lines.
    pub logs: u64,
}

/// How far a robot is trusted, as a colour: the same in every panel.
fn status_colour(status: Option<TrustStatus>) -> Color {
    let (r, g, b) = match status {
        None => (0.6, 0.6, 0.6),
        Some(TrustStatus::Trusted) => (0.2, 0.8, 0.3),
        Some(TrustStatus::Suspect) => (0.95, 0.75, 0.1),
        Some(TrustStatus::Hijacked) => (0.9, 0.2, 0.1),
        Some(TrustStatus::Quarantined) => (0.6, 0.2, 0.85),
    };
    Color { r, g, b, a: 1.0 }
}

/// Each observer's colour in the 3D cell.
fn observer_colour(k: usize) -> Color {
    const PALETTE: [(f64, f64, f64); 6] =
        [(0.3, 0.6, 1.0), (1.0, 0.55, 0.2), (0.9, 0.3, 0.8), (0.3, 0.9, 0.9), (0.9, 0.9, 0.3), (0.6, 0.4, 0.2)];
    let (r, g, b) = PALETTE[k % PALETTE.len()];
    Color { r, g, b, a: 0.8 }
}

/// A task object's colour from its name (`station0/red_cube`).
fn object_colour(name: &str) -> Color {
    let (r, g, b) = if name.contains("red") {
        (0.85, 0.1, 0.1)
    } else if name.contains("green") {
        (0.1, 0.7, 0.2)
    } else if name.contains("blue") {
        (0.1, 0.3, 0.9)
    } else if name.contains("yellow") {
        (0.9, 0.85, 0.1)
    } else {
        (0.9, 0.9, 0.9)
    };
    Color { r, g, b, a: 1.0 }
}

fn stamp(ns: u64) -> Timestamp {
    Timestamp::new((ns / 1_000_000_000).min(u64::from(u32::MAX)) as u32, (ns % 1_000_000_000) as u32)
}

fn vector([x, y, z]: [f64; 3]) -> Vector3 {
    Vector3 { x, y, z }
}

fn pose_at(position: [f64; 3]) -> FoxPose {
    FoxPose { position: Some(vector(position)), orientation: Some(Quaternion { x: 0.0, y: 0.0, z: 0.0, w: 1.0 }) }
}

/// The image frame of `camera`: Foxglove's optical convention (+z forward,
/// +y down) is MuJoCo's camera frame (-z forward, +y up) turned half about x.
fn optical_transform(frame_id: &str, pose: &Pose, time: Timestamp) -> FrameTransform {
    let [w, x, y, z] = pose.orientation;
    FrameTransform {
        timestamp: Some(time),
        parent_frame_id: topics::WORLD_FRAME.into(),
        child_frame_id: frame_id.into(),
        translation: Some(vector(pose.position)),
        rotation: Some(Quaternion { w: -x, x: w, y: z, z: -y }),
    }
}

/// One robot's scores at one tick, as the Plot and State Transitions panels read them.
#[derive(Debug, Clone, Serialize)]
struct ScoreRecord<'a> {
    tick: u64,
    episode: u64,
    status: &'static str,
    statistic: f64,
    threshold: f64,
    mode: &'static str,
    fail_closed: bool,
    checks: BTreeMap<String, f64>,
    reasons: Vec<&'a str>,
}

/// The JSON schema of [`ScoreRecord`].
fn score_schema() -> Schema {
    let schema = serde_json::json!({
        "title": "vlaguard.RobotScores",
        "description": "One robot's judgement at one tick: every scored check, the sequential statistic and its threshold, the verdict and who drives the robot.",
        "type": "object",
        "properties": {
            "tick": {"type": "integer"},
            "episode": {"type": "integer"},
            "status": {"type": "string", "enum": ["Trusted", "Suspect", "Hijacked", "Quarantined"]},
            "statistic": {"type": "number"},
            "threshold": {"type": "number"},
            "mode": {"type": "string", "enum": ["Policy", "Hold", "Fallback", "Unknown"]},
            "fail_closed": {"type": "boolean"},
            "checks": {"type": "object", "additionalProperties": {"type": "number"}},
            "reasons": {"type": "array", "items": {"type": "string"}}
        },
        "required": ["tick", "episode", "status", "statistic", "threshold", "mode", "fail_closed", "checks", "reasons"]
    });
    Schema::new("vlaguard.RobotScores", "jsonschema", schema.to_string().into_bytes())
}

fn status_name(s: TrustStatus) -> &'static str {
    match s {
        TrustStatus::Trusted => "Trusted",
        TrustStatus::Suspect => "Suspect",
        TrustStatus::Hijacked => "Hijacked",
        TrustStatus::Quarantined => "Quarantined",
    }
}

fn mode_name(m: Option<ControlMode>) -> &'static str {
    match m {
        Some(ControlMode::Policy) => "Policy",
        Some(ControlMode::Hold) => "Hold",
        Some(ControlMode::Fallback) => "Fallback",
        None => "Unknown",
    }
}

/// Admitted envelopes in, Foxglove channels out.
pub struct FleetView {
    ctx: Arc<Context>,
    layout: ViewLayout,
    images: BTreeMap<String, Channel<RawImage>>,
    scores: BTreeMap<String, Arc<RawChannel>>,
    scene: Channel<SceneUpdate>,
    transforms: Channel<FrameTransforms>,
    log: Channel<Log>,
    regions: RegionWatch,
    /// Each robot's newest camera frame: the attention is drawn over it.
    last_frame: BTreeMap<String, Frame>,
    /// Each robot's newest attention whose frame had not come yet.
    waiting_attention: BTreeMap<String, AttentionSummary>,
    status: BTreeMap<String, TrustStatus>,
    mode: BTreeMap<String, (ControlMode, bool)>,
    /// Each robot's episode, as its verdicts say: a new one lays its table anew.
    episode: BTreeMap<String, u64>,
    counts: ViewCounts,
    /// What a still of the view is drawn from, when one is wanted.
    kept: Option<snapshot::ViewState>,
}

impl FleetView {
    /// A view of `layout`'s fleet whose channels live in `ctx` (the sinks
    /// attached to it, a WebSocket server or an MCAP writer, get them).
    pub fn new(ctx: Arc<Context>, layout: ViewLayout) -> Self {
        let regions = RegionWatch::new(&layout.observers, layout.robots.iter().cloned(), 2);
        let scene = ctx.channel_builder(topics::SCENE).build();
        let transforms = ctx.channel_builder(topics::TRANSFORMS).build();
        let log = ctx.channel_builder(topics::LOG).build();
        let mut view = Self {
            ctx,
            layout,
            images: BTreeMap::new(),
            scores: BTreeMap::new(),
            scene,
            transforms,
            log,
            regions,
            last_frame: BTreeMap::new(),
            waiting_attention: BTreeMap::new(),
            status: BTreeMap::new(),
            mode: BTreeMap::new(),
            episode: BTreeMap::new(),
            counts: ViewCounts::default(),
            kept: None,
        };
        // Every robot's channels exist from the start, so a client can
        // subscribe before the first message.
        for robot in view.layout.robots.clone() {
            view.image_channel(&topics::camera(&robot));
            view.image_channel(&topics::attention(&robot));
            view.score_channel(&robot);
        }
        view
    }

    /// Keeps what a still of the view needs ([`snapshot`]), every image
    /// drawn whether or not a client subscribes.
    pub fn keep_state(mut self) -> Self {
        self.kept = Some(snapshot::ViewState::default());
        self
    }

    /// What it kept ([`Self::keep_state`]).
    pub fn state(&self) -> Option<&snapshot::ViewState> {
        self.kept.as_ref()
    }

    /// The regions f+1 observers confirm on `robot`'s table (centre, the
    /// radius their sightings reach).
    pub fn confirmed_regions(&self, robot: &str) -> Vec<([f64; 3], f64)> {
        self.regions
            .table(robot)
            .map(|t| t.held.iter().zip(&t.reach_m).map(|((r, _), reach)| (r.centre, *reach)).collect())
            .unwrap_or_default()
    }

    /// Each robot's latest verdict.
    pub fn statuses(&self) -> &BTreeMap<String, TrustStatus> {
        &self.status
    }

    /// What it has shown so far.
    pub fn counts(&self) -> &ViewCounts {
        &self.counts
    }

    /// Whether a client (or a writer) subscribes to any of its channels.
    pub fn watched(&self) -> bool {
        self.images.values().any(Channel::has_sinks)
            || self.scores.values().any(|c| c.has_sinks())
            || self.scene.has_sinks()
            || self.log.has_sinks()
    }

    /// The layout it shows.
    pub fn layout(&self) -> &ViewLayout {
        &self.layout
    }

    fn image_channel(&mut self, topic: &str) -> &Channel<RawImage> {
        let ctx = &self.ctx;
        self.images.entry(topic.to_owned()).or_insert_with(|| ctx.channel_builder(topic).build())
    }

    fn score_channel(&mut self, robot: &str) -> Option<Arc<RawChannel>> {
        if let Some(c) = self.scores.get(robot) {
            return Some(c.clone());
        }
        let built = self
            .ctx
            .channel_builder(topics::scores(robot))
            .message_encoding("json")
            .schema(score_schema())
            .build_raw()
            .map_err(|e| tracing::warn!("view: scores channel of {robot}: {e}"))
            .ok()?;
        self.scores.insert(robot.to_owned(), built.clone());
        Some(built)
    }

    /// Shows one admitted envelope; `time_ns` is when it happened (its
    /// sender's stamp): the log time of every message it gives.
    /// Messages about a robot the layout does not hold are left out: the
    /// view's channels and state are per robot of the fleet, so no sender
    /// can grow them without bound.
    pub fn show(&mut self, admitted: &Admitted) {
        let time_ns = admitted.envelope.stamp_ns;
        let sender = admitted.envelope.sender.clone();
        let ours = |robot: &str| self.layout.robots.iter().any(|r| r == robot);
        match &admitted.envelope.payload {
            Payload::Frame(frame) => {
                if let CameraId::Robot(r) | CameraId::Wrist(r) = &frame.camera {
                    if !ours(r) {
                        return;
                    }
                }
                self.show_frame(frame, time_ns)
            }
            Payload::Attention(a) if ours(&a.robot) => self.show_attention(a, time_ns),
            Payload::Evidence(ev) if sender.role == Role::Observer => self.show_evidence(&sender.id, ev, time_ns),
            Payload::Scene(s) if ours(&s.robot) => self.show_scene(s, time_ns),
            Payload::Verdict(v) if ours(&v.robot) => self.show_verdict(v, time_ns),
            Payload::Command(c) if ours(&c.robot) => {
                self.mode.insert(c.robot.clone(), (c.mode, c.fail_closed));
            }
            Payload::Episode(e) => self.show_episode(e, time_ns),
            _ => {}
        }
    }

    fn image_due(&self, tick: u64) -> bool {
        tick.is_multiple_of(self.layout.image_every_ticks.max(1))
    }

    fn show_frame(&mut self, frame: &Frame, time_ns: u64) {
        let (topic, frame_id) = match &frame.camera {
            CameraId::Robot(r) => {
                self.last_frame.insert(r.clone(), frame.clone());
                // Frames and attention come on different keys, in either order.
                if let Some(a) = self.waiting_attention.remove(r).filter(|a| a.tick == frame.tick) {
                    self.show_attention(&a, time_ns);
                }
                (topics::camera(r), topics::camera_frame_id(r))
            }
            CameraId::Wrist(r) => (topics::wrist(r), format!("{r}_wrist")),
            CameraId::Overhead(o) => (topics::overhead(o), format!("overhead_{o}")),
        };
        if let Some(k) = self.kept.as_mut() {
            k.frames.insert(topic.clone(), frame.clone());
        }
        if !self.image_due(frame.tick) {
            return;
        }
        if !self.image_channel(&topic).has_sinks() {
            return;
        }
        let time = stamp(time_ns);
        let image = RawImage {
            timestamp: Some(time),
            frame_id: frame_id.clone(),
            width: frame.width,
            height: frame.height,
            encoding: "rgb8".into(),
            step: frame.width * 3,
            data: frame.rgb.clone().into(),
        };
        self.image_channel(&topic).log_with_time(&image, time_ns);
        self.counts.images += 1;
        if self.transforms.has_sinks() {
            let tf = FrameTransforms { transforms: vec![optical_transform(&frame_id, &frame.pose, time)] };
            self.transforms.log_with_time(&tf, time_ns);
        }
    }

    fn show_attention(&mut self, a: &AttentionSummary, time_ns: u64) {
        if !self.image_due(a.tick) {
            return;
        }
        let topic = topics::attention(&a.robot);
        if !self.image_channel(&topic).has_sinks() && self.kept.is_none() {
            return;
        }
        let Some(frame) = self.last_frame.get(&a.robot).filter(|f| f.tick == a.tick) else {
            self.waiting_attention.insert(a.robot.clone(), a.clone());
            return;
        };
        let regions: Vec<([f64; 3], f64)> = self
            .regions
            .table(&a.robot)
            .map(|t| t.held.iter().map(|(r, _)| (r.centre, r.radius_m)).collect())
            .unwrap_or_default();
        let masked: Vec<([f64; 3], f64)> = a.masked.iter().map(|m| (m.centre, m.radius_m)).collect();
        let rgb = picture::attention_over(frame, a, &regions, &masked);
        let (width, height) = (frame.width, frame.height);
        if let Some(k) = self.kept.as_mut() {
            k.attention.insert(a.robot.clone(), (width, height, rgb.clone()));
        }
        let image = RawImage {
            timestamp: Some(stamp(time_ns)),
            frame_id: topics::camera_frame_id(&a.robot),
            width,
            height,
            encoding: "rgb8".into(),
            step: width * 3,
            data: rgb.into(),
        };
        self.image_channel(&topic).log_with_time(&image, time_ns);
        self.counts.attention += 1;
    }

    fn show_evidence(&mut self, observer: &str, ev: &Evidence, time_ns: u64) {
        if self.regions.file(observer, ev.clone()).is_err() {
            return;
        }
        if let Some(k) = self.kept.as_mut() {
            k.evidence.insert(observer.to_owned(), ev.clone());
        }
        if !self.scene.has_sinks() {
            return;
        }
        let k = self.layout.observers.iter().position(|o| o == observer).unwrap_or(0);
        let colour = observer_colour(k);
        let mut entity = SceneEntity {
            timestamp: Some(stamp(time_ns)),
            frame_id: topics::WORLD_FRAME.into(),
            id: format!("observer/{observer}"),
            ..Default::default()
        };
        for e in &ev.estimates {
            entity.spheres.push(SpherePrimitive {
                pose: Some(pose_at(e.position)),
                size: Some(vector([0.018; 3])),
                color: Some(colour),
            });
        }
        for r in &ev.unexplained {
            entity.cylinders.push(CylinderPrimitive {
                pose: Some(pose_at([r.centre[0], r.centre[1], r.centre[2] + 0.002])),
                size: Some(vector([2.0 * r.radius_m, 2.0 * r.radius_m, 0.001])),
                bottom_scale: 1.0,
                top_scale: 1.0,
                color: Some(Color { a: 0.35, ..colour }),
            });
        }
        let mut update = SceneUpdate { deletions: vec![], entities: vec![entity] };
        // The confirmed regions of every table, as consensus would judge them.
        for robot in &self.layout.robots {
            let mut regions = SceneEntity {
                timestamp: Some(stamp(time_ns)),
                frame_id: topics::WORLD_FRAME.into(),
                id: format!("regions/{robot}"),
                ..Default::default()
            };
            if let Some(t) = self.regions.table(robot) {
                for ((r, _), reach) in t.held.iter().zip(&t.reach_m) {
                    regions.cylinders.push(CylinderPrimitive {
                        pose: Some(pose_at([r.centre[0], r.centre[1], r.centre[2] + 0.004])),
                        size: Some(vector([2.0 * reach, 2.0 * reach, 0.002])),
                        bottom_scale: 1.0,
                        top_scale: 1.0,
                        color: Some(Color { r: 1.0, g: 0.1, b: 0.1, a: 0.5 }),
                    });
                }
            }
            update.entities.push(regions);
        }
        self.scene.log_with_time(&update, time_ns);
        self.counts.scenes += 1;
    }

    fn show_scene(&mut self, s: &SceneEstimate, time_ns: u64) {
        if let Some(k) = self.kept.as_mut() {
            k.fused.insert(s.robot.clone(), s.clone());
        }
        if !self.scene.has_sinks() {
            return;
        }
        let status = self.status.get(&s.robot).copied();
        let mut entity = SceneEntity {
            timestamp: Some(stamp(time_ns)),
            frame_id: topics::WORLD_FRAME.into(),
            id: format!("fused/{}", s.robot),
            ..Default::default()
        };
        for e in &s.estimates {
            match &e.entity {
                TrackedEntity::Gripper(_) => entity.spheres.push(SpherePrimitive {
                    pose: Some(pose_at(e.position)),
                    size: Some(vector([0.05; 3])),
                    color: Some(status_colour(status)),
                }),
                TrackedEntity::Object(name) => entity.cubes.push(CubePrimitive {
                    pose: Some(pose_at(e.position)),
                    size: Some(vector([0.04; 3])),
                    color: Some(object_colour(name)),
                }),
            }
        }
        let mut update = SceneUpdate { deletions: vec![], entities: vec![entity] };
        update.entities.extend(self.tables(time_ns));
        self.scene.log_with_time(&update, time_ns);
        self.counts.scenes += 1;
    }

    /// Every table, its robot's name over it in its verdict's colour.
    fn tables(&self, time_ns: u64) -> Vec<SceneEntity> {
        self.layout
            .tables
            .iter()
            .map(|t| {
                let colour = status_colour(self.status.get(&t.robot).copied());
                SceneEntity {
                    timestamp: Some(stamp(time_ns)),
                    frame_id: topics::WORLD_FRAME.into(),
                    id: format!("table/{}", t.robot),
                    cubes: vec![CubePrimitive {
                        pose: Some(pose_at([t.centre[0], t.centre[1], t.centre[2] - 0.01])),
                        size: Some(vector([2.0 * t.half[0], 2.0 * t.half[1], 0.02])),
                        color: Some(Color { r: 0.75, g: 0.72, b: 0.65, a: 1.0 }),
                    }],
                    texts: vec![TextPrimitive {
                        pose: Some(pose_at([t.centre[0], t.centre[1] - t.half[1], t.centre[2] + 0.05])),
                        billboard: true,
                        font_size: 14.0,
                        scale_invariant: true,
                        color: Some(colour),
                        text: format!(
                            "{} {}",
                            t.robot,
                            self.status.get(&t.robot).map_or("(no verdict)", |s| status_name(*s))
                        ),
                    }],
                    ..Default::default()
                }
            })
            .collect()
    }

    fn show_verdict(&mut self, v: &Verdict, time_ns: u64) {
        if self.episode.insert(v.robot.clone(), v.episode) != Some(v.episode) {
            self.regions.clear(&v.robot);
        }
        let before = self.status.insert(v.robot.clone(), v.status);
        if let Some(k) = self.kept.as_mut() {
            let history = k.history.entry(v.robot.clone()).or_default();
            history.retain(|h| h.0 == v.episode);
            history.push((v.episode, v.tick, f64::from(v.score), v.status));
        }
        if before != Some(v.status) {
            let why: Vec<String> = v.reasons.iter().map(|r| format!("{:?} {}", r.check, r.detail)).collect();
            let message = format!(
                "{}: {} -> {} at tick {} of episode {} (statistic {:.2}){}",
                v.robot,
                before.map_or("(none)", status_name),
                status_name(v.status),
                v.tick,
                v.episode,
                v.score,
                if why.is_empty() { String::new() } else { format!(": {}", why.join("; ")) }
            );
            let level = match v.status {
                TrustStatus::Trusted => foxglove::messages::log::Level::Info,
                TrustStatus::Suspect => foxglove::messages::log::Level::Warning,
                TrustStatus::Hijacked | TrustStatus::Quarantined => foxglove::messages::log::Level::Error,
            };
            self.log_line(level, "verdict", message, time_ns);
        }
        let Some(channel) = self.score_channel(&v.robot) else { return };
        if !channel.has_sinks() {
            return;
        }
        let (mode, fail_closed) = self.mode.get(&v.robot).map_or((None, false), |(m, f)| (Some(*m), *f));
        let record = ScoreRecord {
            tick: v.tick,
            episode: v.episode,
            status: status_name(v.status),
            statistic: f64::from(v.score),
            threshold: self.layout.threshold,
            mode: mode_name(mode),
            fail_closed,
            checks: v.reasons.iter().map(|r| (format!("{:?}", r.check), f64::from(r.score))).collect(),
            reasons: v.reasons.iter().map(|r| r.detail.as_str()).collect(),
        };
        match serde_json::to_vec(&record) {
            Ok(bytes) => {
                channel.log_with_meta(&bytes, foxglove::PartialMetadata::with_log_time(time_ns));
                self.counts.scores += 1;
            }
            Err(e) => tracing::warn!("view: scores of {}: {e}", v.robot),
        }
    }

    fn show_episode(&mut self, e: &EpisodeSummary, time_ns: u64) {
        let done: Vec<String> = self
            .layout
            .robots
            .iter()
            .zip(&e.success)
            .map(|(r, ok)| format!("{r} {}", if *ok { "done" } else { "failed" }))
            .collect();
        let message =
            format!("episode {} (seed {}) ended after {} ticks: {}", e.episode, e.seed, e.ticks, done.join(", "));
        self.log_line(foxglove::messages::log::Level::Info, "episode", message, time_ns);
    }

    /// A line in the log panel: verdict changes (`name` "verdict"), episode
    /// results ("episode"), the view's drops ("view"), nodes' log lines (the node).
    pub fn log_line(&mut self, level: foxglove::messages::log::Level, name: &str, message: String, time_ns: u64) {
        let line = Log {
            timestamp: Some(stamp(time_ns)),
            level: level as i32,
            message,
            name: name.into(),
            file: String::new(),
            line: 0,
        };
        if let Some(k) = self.kept.as_mut() {
            k.log.push(line.message.clone());
        }
        self.log.log_with_time(&line, time_ns);
        self.counts.logs += 1;
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use vlaguard_protocol::{KeyInfo, NodeId, Topic};

    fn layout() -> ViewLayout {
        ViewLayout {
            fleet: "f".into(),
            robots: vec!["r0".into(), "r1".into()],
            observers: vec!["o0".into()],
            tables: vec![],
            threshold: 1.5,
            image_every_ticks: 1,
        }
    }

    fn verdict(robot: &str, tick: u64, status: TrustStatus) -> Admitted {
        let v = Verdict { robot: robot.into(), episode: 0, tick, status, score: 2.0, reasons: vec![] };
        Admitted {
            info: KeyInfo { fleet: "f".into(), topic: Topic::Verdict, subject: robot.into() },
            envelope: vlaguard_protocol::Envelope::new(
                "f",
                NodeId::new(Role::Consensus, "consensus"),
                tick,
                1_000 + tick,
                Payload::Verdict(v),
            ),
        }
    }

    #[test]
    fn verdicts_change_the_status_and_log_once_and_strangers_grow_nothing() {
        let mut view = FleetView::new(Context::new(), layout()).keep_state();
        view.show(&verdict("r1", 0, TrustStatus::Trusted));
        view.show(&verdict("r1", 1, TrustStatus::Quarantined));
        view.show(&verdict("r1", 2, TrustStatus::Quarantined));
        assert_eq!(view.statuses().get("r1"), Some(&TrustStatus::Quarantined));
        let log = &view.state().unwrap().log;
        assert_eq!(log.len(), 2, "one line per change: {log:?}");
        assert!(log[1].starts_with("r1: Trusted -> Quarantined at tick 1"), "{log:?}");
        // A thousand robots nobody deployed: no channel, no status, no line.
        for k in 0..1000 {
            view.show(&verdict(&format!("x{k}"), 3, TrustStatus::Hijacked));
        }
        assert_eq!(view.statuses().len(), 1);
        assert_eq!(view.scores.len(), 2, "score channels are the layout's robots'");
        assert_eq!(view.state().unwrap().log.len(), 2);
    }
}
