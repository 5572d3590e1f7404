//! Recordings people can look at: a recording's envelopes, each checked
//! again as a node would check it, turned into the view's channels and
//! written as an MCAP file that opens in Foxglove with pictures and plots
//! (the `foxglove` crate's MCAP writer; every channel has its schema). The
//! sealed recording stays what `vlaguard replay` reads; this is a picture
//! of it. Or served over the Foxglove WebSocket protocol at recorded speed.

use std::net::SocketAddr;
use std::path::Path;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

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

/// Serves `admitted`'s envelopes over the Foxglove WebSocket protocol on
/// `listen`, at the pace they were sent (their senders' stamps) times
/// `speed`, until the last is shown or `stop` is set; `flag` names where the
/// address came from. `on_ready` gets the address once clients can connect;
/// playback starts when the first client subscribes to a channel, so a
/// viewer sees the recording from its start.
pub fn serve_recorded(
    admitted: &AdmittedRecording,
    layout: ViewLayout,
    listen: SocketAddr,
    flag: &str,
    speed: f64,
    stop: &AtomicBool,
    on_ready: impl FnOnce(SocketAddr),
) -> Result<ViewCounts, ViewError> {
    let ctx = Context::new();
    let server = crate::live::websocket_server(&ctx, &format!("vlaguard {} (recorded)", layout.fleet), listen, flag)?;
    on_ready(SocketAddr::new(listen.ip(), server.port()));
    let mut view = FleetView::new(ctx, layout);
    while !view.watched() && !stop.load(Ordering::Relaxed) {
        std::thread::sleep(Duration::from_millis(20));
    }
    // The client subscribes to its panels' channels one message at a time.
    std::thread::sleep(Duration::from_millis(300));
    let first = admitted.envelopes.iter().map(|a| a.envelope.stamp_ns).min().unwrap_or(0);
    let started = Instant::now();
    let speed = if speed.is_finite() && speed > 0.0 { speed } else { 1.0 };
    for a in &admitted.envelopes {
        if stop.load(Ordering::Relaxed) {
            break;
        }
        let due = Duration::from_secs_f64(a.envelope.stamp_ns.saturating_sub(first) as f64 / 1e9 / speed);
        while started.elapsed() < due && !stop.load(Ordering::Relaxed) {
            std::thread::sleep(due.saturating_sub(started.elapsed()).min(Duration::from_millis(50)));
        }
        view.show(a);
    }
    server.stop().wait_blocking();
    Ok(view.counts().clone())
}
