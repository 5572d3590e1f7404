//! The observer node: subscribes to one overhead camera, publishes evidence.

use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use serde::{Deserialize, Serialize};
use tracing::{debug, info};
use vlaguard_protocol::envelope::now_ns;
use vlaguard_protocol::keys::{self, Topic};
use vlaguard_protocol::{codec, CameraId, Envelope, Evidence, Heartbeat, Limits, NodeId, Payload, Role};
use zenoh::qos::CongestionControl;
use zenoh::{Session, Wait};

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
}

/// What a run of the node did.
#[derive(Debug, Clone, Default, Serialize)]
pub struct ObserverStats {
    /// Frames turned into evidence.
    pub frames: u64,
    /// Messages dropped as malformed, foreign or from another camera.
    pub dropped_messages: u64,
    /// Mean perception time per frame (ms).
    pub mean_ms: f64,
}

fn net(what: &'static str) -> impl Fn(zenoh::Error) -> ObserverError {
    move |e| ObserverError::Net(format!("{what}: {e}"))
}

/// Runs the observer on `session` until `stop` is set.
pub fn run_observer_node(session: &Session, cfg: &ObserverConfig, stop: &AtomicBool) -> Result<ObserverStats, ObserverError> {
    let key_err = |e: keys::KeyError| ObserverError::Config(e.to_string());
    let frames = session
        .declare_subscriber(keys::key(&cfg.fleet, Topic::CameraFrame, &cfg.camera).map_err(key_err)?.as_str())
        .wait()
        .map_err(net("subscribing to the camera"))?;
    let evidence_key = keys::key(&cfg.fleet, Topic::ObserverEvidence, &cfg.id).map_err(key_err)?;
    let health_key = keys::key(&cfg.fleet, Topic::Health(Role::Observer), &cfg.id).map_err(key_err)?;
    let alive = keys::alive(&cfg.fleet, Role::Observer, &cfg.id).map_err(key_err)?;
    let _token = session.liveliness().declare_token(alive.as_str()).wait().map_err(net("liveliness"))?;
    let sender = NodeId { role: Role::Observer, id: cfg.id.clone() };
    let limits = Limits::default();
    let started = Instant::now();
    let mut stats = ObserverStats::default();
    let mut seq = 0u64;
    let mut busy = Duration::ZERO;
    let mut tracks = Tracks::default();
    let mut last_tick = 0u64;
    info!(observer = %cfg.id, camera = %cfg.camera, stations = cfg.stations.len(), lying = cfg.lie.is_some(), "observer running");
    while !stop.load(Ordering::Relaxed) {
        let Ok(Some(sample)) = frames.recv_timeout(Duration::from_millis(100)) else { continue };
        let frame = match codec::decode_on_key(sample.key_expr().as_str(), &sample.payload().to_bytes(), &limits) {
            Ok((_, Envelope { payload: Payload::Frame(f), .. })) if f.camera == CameraId::Overhead(cfg.camera.clone()) => f,
            Ok(_) => {
                stats.dropped_messages += 1;
                debug!("dropped a message that is not this camera's frame");
                continue;
            }
            Err(e) => {
                stats.dropped_messages += 1;
                debug!("dropped a malformed frame: {e}");
                continue;
            }
        };
        let t0 = Instant::now();
        if frame.tick < last_tick {
            tracks.clear(); // ticks restart: a new episode
        }
        last_tick = frame.tick;
        let seen = perceive(&frame, &cfg.stations, &cfg.perception, &mut tracks);
        let (mut estimates, mut unexplained) = (seen.estimates, seen.unexplained);
        busy += t0.elapsed();
        if let Some(lie) = cfg.lie {
            let shift = |p: &mut [f64; 3]| (0..3).for_each(|i| p[i] += lie.offset[i]);
            estimates.iter_mut().for_each(|e| shift(&mut e.position));
            unexplained.iter_mut().for_each(|r| shift(&mut r.centre));
        }
        stats.frames += 1;
        seq += 1;
        let evidence = Evidence { camera: cfg.camera.clone(), tick: frame.tick, estimates, unexplained };
        let env = Envelope::new(&cfg.fleet, sender.clone(), seq, now_ns(), Payload::Evidence(evidence));
        let bytes = codec::encode(&env).map_err(|e| ObserverError::Net(e.to_string()))?;
        session
            .put(evidence_key.as_str(), bytes)
            .congestion_control(CongestionControl::Block)
            .wait()
            .map_err(net("publishing evidence"))?;
        if stats.frames % 10 == 1 {
            seq += 1;
            let beat = Heartbeat {
                uptime_ns: started.elapsed().as_nanos() as u64,
                last_tick: frame.tick,
                dropped_messages: stats.dropped_messages,
            };
            let env = Envelope::new(&cfg.fleet, sender.clone(), seq, now_ns(), Payload::Heartbeat(beat));
            let bytes = codec::encode(&env).map_err(|e| ObserverError::Net(e.to_string()))?;
            session.put(health_key.as_str(), bytes).wait().map_err(net("publishing a heartbeat"))?;
        }
    }
    stats.mean_ms = busy.as_secs_f64() * 1e3 / stats.frames.max(1) as f64;
    Ok(stats)
}
