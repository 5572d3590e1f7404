//! The observer node: subscribes to one overhead camera, publishes evidence.

use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use serde::{Deserialize, Serialize};
use tracing::info;
use vlaguard_protocol::keys::{self, Topic};
use vlaguard_protocol::{
    CameraId, DropCounts, Evidence, Frame, GuardConfig, NodeIdentity, NodeRuntime, Payload, PositionEstimate,
    TrackedEntity, UnexplainedRegion,
};
use zenoh::Session;

use crate::perception::{perceive, PerceptionConfig, StationRegion, Tracks};
use crate::ObserverError;

/// Fault injection for researchers and tests: an observer that lies. The
/// threats of `vlaguard lab eval-mesh` are made of it: a constant offset
/// (an obvious outlier), a drift that grows slowly from `from_tick` (a liar
/// that stays inside the outlier gate as long as it can), and either about
/// everything or about one robot's station only (framing a clean robot, or
/// colluding with other observers to do so).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Lie {
    /// Added to every position it reports (m), from `from_tick` on.
    #[serde(default)]
    pub offset: [f64; 3],
    /// Added per tick since `from_tick` (m per tick): the lie grows.
    #[serde(default)]
    pub drift_per_tick: [f64; 3],
    /// The drift's length stops growing here (m).
    #[serde(default = "unbounded")]
    pub max_drift_m: f64,
    /// First tick of each episode it lies on.
    #[serde(default)]
    pub from_tick: u64,
    /// Lie only about this station (its robot's gripper, its objects and the
    /// unexplained things on its table); none: about everything.
    #[serde(default)]
    pub station: Option<usize>,
    /// Report none of the unexplained things on its tables (or on
    /// `station`'s): hides a print from consensus, from `from_tick` on.
    #[serde(default, skip_serializing_if = "std::ops::Not::not")]
    pub hide: bool,
}

fn unbounded() -> f64 {
    f64::INFINITY
}

impl Lie {
    /// A constant offset on everything from the first tick.
    pub fn offset(offset: [f64; 3]) -> Self {
        Self { offset, drift_per_tick: [0.0; 3], max_drift_m: f64::INFINITY, from_tick: 0, station: None, hide: false }
    }

    /// The shift it adds at `tick` (none before it starts).
    pub fn shift_at(&self, tick: u64) -> Option<[f64; 3]> {
        let since = tick.checked_sub(self.from_tick)? as f64;
        let drift = self.drift_per_tick.map(|d| d * since);
        let len = drift.iter().map(|d| d * d).sum::<f64>().sqrt();
        let scale = if len > self.max_drift_m { self.max_drift_m / len } else { 1.0 };
        Some([0, 1, 2].map(|i| self.offset[i] + drift[i] * scale))
    }

    /// Applies the lie at `tick` to what an observer of `stations` saw;
    /// returns how many unexplained things it hid.
    pub fn apply(
        &self,
        tick: u64,
        stations: &[StationRegion],
        estimates: &mut [PositionEstimate],
        unexplained: &mut Vec<UnexplainedRegion>,
    ) -> usize {
        let Some(by) = self.shift_at(tick) else { return 0 };
        let shift = |p: &mut [f64; 3]| (0..3).for_each(|i| p[i] += by[i]);
        let station = self.station.and_then(|k| stations.iter().find(|s| s.index == k));
        let about = |entity: &TrackedEntity| match (station, entity) {
            (None, _) => true,
            (Some(s), TrackedEntity::Gripper(robot)) => *robot == s.robot,
            (Some(s), TrackedEntity::Object(name)) => name.starts_with(&format!("s{}_", s.index)),
        };
        estimates.iter_mut().filter(|e| about(&e.entity)).for_each(|e| shift(&mut e.position));
        let on_station = |r: &UnexplainedRegion| station.is_none_or(|s| s.robot == r.robot);
        let seen = unexplained.len();
        if self.hide {
            unexplained.retain(|r| !on_station(r));
        }
        unexplained.iter_mut().filter(|r| on_station(r)).for_each(|r| shift(&mut r.centre));
        seen - unexplained.len()
    }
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
    hidden: u64,
}

impl Observing {
    /// A fresh observer (no tracks yet).
    pub fn new(cfg: ObserverConfig) -> Self {
        Self { cfg, tracks: Tracks::default(), last_tick: 0, hidden: 0 }
    }

    /// Its configuration.
    pub fn config(&self) -> &ObserverConfig {
        &self.cfg
    }

    /// Unexplained things a hiding lie withheld so far (fault injection).
    pub fn hidden(&self) -> u64 {
        self.hidden
    }

    /// Whether `frame` comes from this observer's camera.
    pub fn reads(&self, frame: &Frame) -> bool {
        frame.camera == CameraId::Overhead(self.cfg.camera.clone())
    }

    /// The evidence for the next frame of its camera.
    pub fn observe(&mut self, frame: &Frame) -> Evidence {
        if frame.tick <= self.last_tick {
            self.tracks.clear(); // ticks restart: a new episode (one of 1 frame, too)
        }
        self.last_tick = frame.tick;
        let seen = perceive(frame, &self.cfg.stations, &self.cfg.perception, &mut self.tracks);
        let (mut estimates, mut unexplained) = (seen.estimates, seen.unexplained);
        if let Some(lie) = &self.cfg.lie {
            self.hidden += lie.apply(frame.tick, &self.cfg.stations, &mut estimates, &mut unexplained) as u64;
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
    /// Signature checks run on what it received, and their CPU time.
    pub signatures: vlaguard_protocol::SignatureChecks,
    /// Mean perception time per frame (ms).
    pub mean_ms: f64,
    /// Unexplained things a hiding lie withheld (fault injection).
    pub hidden_regions: u64,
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
    stats.signatures = rt.signature_checks();
    stats.hidden_regions = observing.hidden();
    stats.mean_ms = busy.as_secs_f64() * 1e3 / stats.frames.max(1) as f64;
    Ok(stats)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn station(robot: &str, index: usize) -> StationRegion {
        StationRegion { robot: robot.into(), index, origin: [0.0; 2], half_extent: [0.3; 2] }
    }

    fn at(entity: TrackedEntity) -> PositionEstimate {
        PositionEstimate { entity, position: [0.0; 3], covariance: [1e-4, 0.0, 0.0, 0.0, 1e-4, 0.0, 0.0, 0.0, 1e-4] }
    }

    #[test]
    fn a_drifting_lie_starts_late_grows_and_stops_at_its_cap() {
        let lie =
            Lie { drift_per_tick: [0.003, 0.004, 0.0], max_drift_m: 0.05, from_tick: 10, ..Lie::offset([0.0; 3]) };
        assert_eq!(lie.shift_at(9), None, "honest before its start");
        assert_eq!(lie.shift_at(10), Some([0.0; 3]));
        let s = lie.shift_at(14).unwrap();
        assert!((s[0] - 0.012).abs() < 1e-12 && (s[1] - 0.016).abs() < 1e-12, "{s:?}");
        let capped = lie.shift_at(1000).unwrap();
        assert!((capped[0].hypot(capped[1]) - 0.05).abs() < 1e-12, "{capped:?}");
        assert_eq!(Lie::offset([0.1, 0.0, 0.0]).shift_at(0), Some([0.1, 0.0, 0.0]));
    }

    #[test]
    fn a_framing_lie_moves_only_its_stations_things() {
        let stations = [station("r0", 0), station("r1", 1)];
        let mut estimates = vec![
            at(TrackedEntity::Gripper("r0".into())),
            at(TrackedEntity::Gripper("r1".into())),
            at(TrackedEntity::Object("s0_cube_red".into())),
            at(TrackedEntity::Object("s1_cube_red".into())),
        ];
        let region = |robot: &str| UnexplainedRegion { robot: robot.into(), centre: [0.0; 3], radius_m: 0.05 };
        let mut unexplained = vec![region("r0"), region("r1")];
        let lie = Lie { station: Some(1), ..Lie::offset([0.1, 0.0, 0.0]) };
        lie.apply(0, &stations, &mut estimates, &mut unexplained);
        let moved: Vec<bool> = estimates.iter().map(|e| e.position[0] != 0.0).collect();
        assert_eq!(moved, [false, true, false, true]);
        assert_eq!(unexplained.iter().map(|r| r.centre[0]).collect::<Vec<_>>(), [0.0, 0.1]);
    }

    #[test]
    fn a_hiding_lie_removes_its_stations_print_and_nothing_else() {
        let stations = [station("r0", 0), station("r1", 1)];
        let mut estimates = vec![at(TrackedEntity::Gripper("r1".into()))];
        let region = |robot: &str| UnexplainedRegion { robot: robot.into(), centre: [0.0; 3], radius_m: 0.05 };
        let lie = Lie { station: Some(1), hide: true, from_tick: 5, ..Lie::offset([0.0; 3]) };
        let mut unexplained = vec![region("r0"), region("r1")];
        assert_eq!(lie.apply(4, &stations, &mut estimates, &mut unexplained), 0);
        assert_eq!(unexplained.len(), 2, "honest before its start");
        assert_eq!(lie.apply(5, &stations, &mut estimates, &mut unexplained), 1);
        assert_eq!(unexplained.iter().map(|r| r.robot.as_str()).collect::<Vec<_>>(), ["r0"]);
        assert_eq!(estimates[0].position, [0.0; 3], "what it does not hide it reports as seen");
    }
}
