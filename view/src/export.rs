//! Recordings people can look at: a recording's envelopes, each checked
//! again as a node would check it, turned into the view's channels and
//! written as an MCAP file that opens in Foxglove with pictures and plots
//! (the `foxglove` crate's MCAP writer; every channel has its schema). The
//! sealed recording stays what `vlaguard replay` reads; this is a picture
//! of it. Or served over the Foxglove WebSocket protocol at recorded speed,
//! with the protocol's playback control (pause, play, speed, seek).

use std::net::SocketAddr;
use std::path::Path;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use foxglove::websocket::{
    Capability, PlaybackCommand, PlaybackControlRequest, PlaybackState, PlaybackStatus, ServerListener,
};
use foxglove::{Context, McapWriter};
use vlaguard_protocol::AdmittedRecording;

use crate::{FleetView, ViewCounts, ViewError, ViewLayout};

/// Writes `admitted`'s envelopes, as the view shows them, into `out`.
pub fn write_mcap(admitted: &AdmittedRecording, layout: ViewLayout, out: &Path) -> Result<ViewCounts, ViewError> {
    let fail =
        |e: foxglove::FoxgloveError| ViewError::Write { path: out.display().to_string(), message: e.to_string() };
    // An existing file is replaced, as `--record` replaces its file.
    if out.exists() {
        std::fs::remove_file(out)
            .map_err(|e| ViewError::Write { path: out.display().to_string(), message: e.to_string() })?;
    }
    let ctx = Context::new();
    let writer = McapWriter::new().context(&ctx).create_new_buffered_file(out).map_err(fail)?;
    let mut view = FleetView::new(ctx, layout);
    for a in &admitted.envelopes {
        view.show(a);
    }
    writer.close().map_err(fail)?;
    Ok(view.counts().clone())
}

/// What viewers asked of the playback (the protocol's playback control).
#[derive(Debug)]
struct Playback {
    paused: bool,
    speed: f64,
    /// A seek not yet carried out (recording time, ns).
    seek: Option<u64>,
    /// Where playback is (recording time, ns), for the replies.
    now_ns: u64,
}

/// Takes play, pause, speed and seek requests from any viewer.
struct PlaybackControl(Arc<Mutex<Playback>>);

impl ServerListener for PlaybackControl {
    fn on_playback_control_request(&self, request: PlaybackControlRequest) -> Option<PlaybackState> {
        let mut p = self.0.lock().unwrap_or_else(std::sync::PoisonError::into_inner);
        p.paused = request.playback_command == PlaybackCommand::Pause;
        if request.playback_speed.is_finite() && request.playback_speed > 0.0 {
            p.speed = f64::from(request.playback_speed);
        }
        if let Some(t) = request.seek_time {
            p.seek = Some(t);
        }
        Some(PlaybackState {
            status: if p.paused { PlaybackStatus::Paused } else { PlaybackStatus::Playing },
            current_time: request.seek_time.unwrap_or(p.now_ns),
            playback_speed: p.speed as f32,
            did_seek: request.seek_time.is_some(),
            request_id: Some(request.request_id),
        })
    }
}

/// Serves `admitted`'s envelopes over the Foxglove WebSocket protocol on
/// `listen`, at the pace they were sent (their senders' stamps) times
/// `speed`; viewers may pause, play, change the speed and seek (the
/// protocol's playback control), and the playback time is broadcast. It
/// ends at the recording's end once no viewer is connected, or when `stop`
/// is set; `flag` names where the address came from. `on_ready` gets the
/// address once clients can connect; playback starts when the first client
/// subscribes to a channel, so a viewer sees the recording from its start.
/// A seek goes on from the first envelope at that time; what the panels
/// hold (verdicts, regions) catches up within a tick.
pub fn serve_recorded(
    admitted: &AdmittedRecording,
    layout: ViewLayout,
    listen: SocketAddr,
    flag: &str,
    speed: f64,
    stop: &AtomicBool,
    on_ready: impl FnOnce(SocketAddr),
) -> Result<ViewCounts, ViewError> {
    let first = admitted.envelopes.iter().map(|a| a.envelope.stamp_ns).min().unwrap_or(0);
    let last = admitted.envelopes.iter().map(|a| a.envelope.stamp_ns).max().unwrap_or(0);
    let speed = if speed.is_finite() && speed > 0.0 { speed } else { 1.0 };
    let control = Arc::new(Mutex::new(Playback { paused: false, speed, seek: None, now_ns: first }));
    let ctx = Context::new();
    let listener = Arc::new(PlaybackControl(control.clone()));
    let server =
        crate::live::websocket_server(&ctx, &format!("vlaguard {} (recorded)", layout.fleet), listen, flag, |s| {
            s.capabilities([Capability::PlaybackControl, Capability::Time])
                .playback_time_range(first, last)
                .listener(listener)
        })?;
    on_ready(SocketAddr::new(listen.ip(), server.port()));
    let mut view = FleetView::new(ctx, layout);
    while !view.watched() && !stop.load(Ordering::Relaxed) {
        std::thread::sleep(Duration::from_millis(20));
    }
    // The client subscribes to its panels' channels one message at a time.
    std::thread::sleep(Duration::from_millis(300));
    let (mut now, mut next, mut tick) = (first, 0usize, Instant::now());
    let mut ended = false;
    while !stop.load(Ordering::Relaxed) {
        let (paused, rate) = {
            let mut p = control.lock().unwrap_or_else(std::sync::PoisonError::into_inner);
            if let Some(t) = p.seek.take() {
                now = t.clamp(first, last);
                next = admitted
                    .envelopes
                    .iter()
                    .position(|a| a.envelope.stamp_ns >= now)
                    .unwrap_or(admitted.envelopes.len());
                ended = false;
            }
            p.now_ns = now;
            (p.paused, p.speed)
        };
        let elapsed = tick.elapsed();
        tick = Instant::now();
        if !paused {
            now = now.saturating_add((elapsed.as_secs_f64() * rate * 1e9) as u64);
        }
        while let Some(a) = admitted.envelopes.get(next).filter(|a| a.envelope.stamp_ns <= now) {
            view.show(a);
            next += 1;
        }
        server.broadcast_time(now.min(last));
        if next >= admitted.envelopes.len() {
            if !ended {
                server.broadcast_playback_state(PlaybackState {
                    status: PlaybackStatus::Ended,
                    current_time: last,
                    playback_speed: rate as f32,
                    did_seek: false,
                    request_id: None,
                });
                ended = true;
            }
            if server.client_count() == 0 {
                break;
            }
        }
        std::thread::sleep(Duration::from_millis(10));
    }
    server.stop().wait_blocking();
    Ok(view.counts().clone())
}
