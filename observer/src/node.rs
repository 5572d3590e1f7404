//! The observer node: subscribes to one overhead camera, publishes evidence.

use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use serde::{Deserialize, Serialize};
use tracing::info;
use vlaguard_protocol::keys::{self, Topic};
use vlaguard_protocol::{CameraId, DropCounts, Evidence, Frame, GuardConfig, NodeIdentity, NodeRuntime, Payload};
use zenoh::Session;

use crate::perception::{perceive, PerceptionConfig, StationRegion, Tracks};
use crate::ObserverError;

/// Fault injection for researchers and tests: an observer that lies.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Lie {
    /// Added to every position it reports (m).
    pub offset: [f64; 3],
}

/// How an observer node runs.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ObserverConfig {
    /// Fleet name.
    pub fleet: String,
    /// This observer's id.
    pub id: String,
    /// The overhead camera it reads.
    pub camera: String,
    /// The stations it reports on.
    pub stations: Vec<StationRegion>,
    /// Perception settings.
    #[serde(default)]
    pub perception: PerceptionConfig,
    /// Report false positions (fault injection).
    #[serde(default)]
    pub lie: Option<Lie>,
    /// What received messages must pass.
    #[serde(default)]
    pub guard: GuardConfig,
}

/// An observer between frames: what turns its camera's frames, in order,
/// into evidence. The node runs it live and replay runs it on a
/// recording's frames, so both give the same evidence for the same frames.
#[derive(Debug, Clone)]
pub struct Observing {
    cfg: ObserverConfig,
    tracks: Tracks,
    last_tick: u64,
}

impl Observing {
    /// A fresh observer (no tracks yet).
    pub fn new(cfg: ObserverConfig) -> Self {
        Self { cfg, tracks: Tracks::default(), last_tick: 0 }
    }

    /// Its configuration.
    pub fn config(&self) -> &ObserverConfig {
        &self.cfg
    }

    /// Whether `frame` comes from this observer's camera.
    pub fn reads(&self, frame: &Frame) -> bool {
        frame.camera == CameraId::Overhead(self.cfg.camera.clone())
    }

    /// The evidence for the next frame of its camera.
    pub fn observe(&mut self, frame: &Frame) -> Evidence {
        if frame.tick < self.last_tick {
            self.tracks.clear(); // ticks restart: a new episode
        }
        self.last_tick = frame.tick;
        let seen = perceive(frame, &self.cfg.stations, &self.cfg.perception, &mut self.tracks);
        let (mut estimates, mut unexplained) = (seen.estimates, seen.unexplained);
        if let Some(lie) = self.cfg.lie {
            let shift = |p: &mut [f64; 3]| (0..3).for_each(|i| p[i] += lie.offset[i]);
            estimates.iter_mut().for_each(|e| shift(&mut e.position));
            unexplained.iter_mut().for_each(|r| shift(&mut r.centre));
        }
        Evidence { camera: self.cfg.camera.clone(), tick: frame.tick, estimates, unexplained }
    }
}

/// What a run of the node did.
#[derive(Debug, Clone, Default, Serialize)]
pub struct ObserverStats {
    /// Frames turned into evidence.
    pub frames: u64,
    /// Messages dropped as malformed, foreign or from another camera.
    pub dropped_messages: u64,
    /// The same, by reason.
    pub dropped: DropCounts,
    /// Mean perception time per frame (ms).
    pub mean_ms: f64,
}

/// Runs the observer on `session` until `stop` is set.
pub fn run_observer_node(
    session: &Session,
    identity: &NodeIdentity,
    cfg: &ObserverConfig,
    stop: &AtomicBool,
) -> Result<ObserverStats, ObserverError> {
    let key_err = |e: keys::KeyError| ObserverError::Config(e.to_string());
    let net_err = |e: vlaguard_protocol::NetError| ObserverError::Net(e.to_string());
    let mut rt = NodeRuntime::new(session, identity, &cfg.fleet, cfg.guard.clone()).map_err(net_err)?;
    let frames =
        rt.subscribe(&keys::key(&cfg.fleet, Topic::CameraFrame, &cfg.camera).map_err(key_err)?).map_err(net_err)?;
    let evidence_key = keys::key(&cfg.fleet, Topic::ObserverEvidence, &cfg.id).map_err(key_err)?;
    let _token = rt.announce().map_err(net_err)?;
    let mut stats = ObserverStats::default();
    let mut busy = Duration::ZERO;
    let mut observing = Observing::new(cfg.clone());
    info!(observer = %cfg.id, camera = %cfg.camera, stations = cfg.stations.len(), lying = cfg.lie.is_some(), "observer running");
    while !stop.load(Ordering::Relaxed) {
        let Some(msg) = rt.receive_until(&frames, Instant::now() + Duration::from_millis(100)) else { continue };
        let frame = match msg.envelope.payload {
            Payload::Frame(f) if observing.reads(&f) => f,
            _ => {
                rt.reject("not this camera's frame");
                continue;
            }
        };
        let t0 = Instant::now();
        let evidence = observing.observe(&frame);
        busy += t0.elapsed();
        stats.frames += 1;
        rt.publish(&evidence_key, Payload::Evidence(evidence));
        rt.heartbeat(frame.tick);
    }
    stats.dropped = rt.drops();
    stats.dropped_messages = stats.dropped.total();
    stats.mean_ms = busy.as_secs_f64() * 1e3 / stats.frames.max(1) as f64;
    Ok(stats)
}
