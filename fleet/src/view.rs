//! The fleet in Foxglove: the view's layout from the fleet file (robots,
//! observers, the detector's threshold, the stations' tables as the world
//! lays them), the live view of a running fleet (`fleet view`, `fleet
//! up|demo --view`), and recordings turned into files Foxglove shows
//! (`vlaguard recording export`) or served at recorded speed (`replay --view`).

use std::net::SocketAddr;
use std::path::Path;

use vlaguard_protocol::{GuardConfig, NodeId, Role};
use vlaguard_record::Recording;
pub use vlaguard_view::live::DEFAULT_LISTEN;
use vlaguard_view::live::{LiveSummary, LiveView};
pub use vlaguard_view::snapshot::StillAt;
use vlaguard_view::{TableBox, ViewLayout};

use crate::launch::load_identity;
use crate::{FleetConfig, FleetError, Result, OPERATOR_ID};

/// The view's layout of `cfg`'s fleet, images on every `image_every_ticks` ticks.
pub fn layout(cfg: &FleetConfig, image_every_ticks: u64) -> Result<ViewLayout> {
    let first = cfg.consensus_ids().first().cloned().unwrap_or_default();
    let consensus = cfg.consensus_config(&first)?;
    Ok(ViewLayout {
        fleet: cfg.name.clone(),
        robots: cfg.robots(),
        observers: consensus.observers.clone(),
        tables: tables(cfg.robots().len()),
        threshold: consensus.detector.threshold,
        image_every_ticks: image_every_ticks.max(1),
    })
}

/// The tables of a cell of `robots` robots, as the world lays them.
fn tables(robots: usize) -> Vec<TableBox> {
    vlaguard_sim_world::scene::station_tables(robots)
        .into_iter()
        .map(|(robot, _, c, half)| TableBox { robot, centre: [c[0], c[1], 0.0], half })
        .collect()
}

/// Reads the sealed recording `path` (`--record`, `fleet record`).
fn read_recording(path: &Path) -> Result<Recording> {
    vlaguard_record::read(path).map_err(|e| match e {
        vlaguard_record::RecordError::Missing { .. } => FleetError::Invalid(format!(
            "{e}: not a sealed recording of `--record` or `fleet record` (a file `recording export` wrote opens in Foxglove, not here)"
        )),
        e => e.into(),
    })
}

/// The view's layout of a recorded fleet, from the first recorded
/// consensus replica's configuration.
pub fn recorded_layout(recording: &Recording, image_every_ticks: u64) -> Result<ViewLayout> {
    let configs = recording.consensus_configs::<vlaguard_consensus::ConsensusConfig>()?;
    let Some(cfg) = configs.values().next() else {
        return Err(FleetError::Invalid(format!(
            "{}: no consensus configuration recorded: not a recording of `--record` or `fleet record`",
            recording.path.display()
        )));
    };
    Ok(ViewLayout {
        fleet: recording.fleet.clone(),
        robots: cfg.robots.clone(),
        observers: cfg.observers.clone(),
        tables: tables(cfg.robots.len()),
        threshold: cfg.detector.threshold,
        image_every_ticks: image_every_ticks.max(1),
    })
}

/// Where a live view serves and how often it sends images.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ViewOptions {
    /// The address to serve the Foxglove WebSocket protocol on.
    pub listen: SocketAddr,
    /// Camera and attention images on every this many ticks (scores,
    /// verdicts and the scene on every tick).
    pub image_every_ticks: u64,
}

/// Starts the live view of `cfg`'s fleet on `session`, as the operator of
/// the key folder `keys_dir` (`flag` names where the address came from).
pub fn start_live(
    session: &zenoh::Session,
    cfg: &FleetConfig,
    keys_dir: &Path,
    options: &ViewOptions,
    flag: &str,
) -> Result<LiveView> {
    let identity = load_identity(keys_dir, &NodeId::new(Role::Operator, OPERATOR_ID), &cfg.name)?;
    let guard: GuardConfig = cfg.guard.clone();
    let layout = layout(cfg, options.image_every_ticks)?;
    Ok(LiveView::start(session.clone(), identity, guard, layout, options.listen, flag)?)
}

/// What to tell the person who wants to look.
pub fn open_line(url: &str) -> String {
    format!(
        "Foxglove view: open {url} in Foxglove (Open connection, Foxglove WebSocket; layout: docs/foxglove/fleet.json): cameras, attention, the 3D cell, scores and verdicts"
    )
}

/// One line on what a live view showed and dropped.
pub fn summary_line(url: &str, s: &LiveSummary) -> String {
    let dropped: Vec<String> = s.dropped.0.iter().map(|(k, v)| format!("{k} {v}")).collect();
    format!(
        "Foxglove view on {url}: {} envelopes in; showed {} camera images, {} attention maps, {} score records, {} scene updates, {} log lines; dropped: {}",
        s.admitted,
        s.shown.images,
        s.shown.attention,
        s.shown.scores,
        s.shown.scenes,
        s.shown.logs,
        if dropped.is_empty() { "none".to_owned() } else { dropped.join(", ") }
    )
}

/// `vlaguard fleet view`: joins a running fleet's router as the operator
/// and serves its live view until Ctrl-C.
pub fn watch(
    cfg: &FleetConfig,
    connect: &str,
    keys_dir: &Path,
    security: vlaguard_node::LinkSecurity,
    options: &ViewOptions,
) -> Result<()> {
    use std::sync::atomic::Ordering;
    use zenoh::Wait;
    let session = crate::launch::join_as_operator(cfg, connect, keys_dir, security)?;
    let live = start_live(&session, cfg, keys_dir, options, "--listen")?;
    println!("{}", open_line(&live.url()));
    println!("viewing fleet {:?} from {connect}; Ctrl-C stops", cfg.name);
    let stop = vlaguard_node::stop_on_signal()?;
    while !stop.load(Ordering::Relaxed) {
        std::thread::sleep(std::time::Duration::from_millis(50));
    }
    let url = live.url();
    println!("{}", summary_line(&url, &live.finish()?));
    session.close().wait().map_err(|e| FleetError::zenoh("closing zenoh", e))?;
    Ok(())
}

/// `vlaguard recording export`: `recording`'s envelopes that pass the
/// fleet's checks, as the view shows them, into the MCAP file `out`.
pub fn export(recording: &Path, out: &Path, image_every_ticks: u64) -> Result<ExportReport> {
    let recording = &read_recording(recording)?;
    let layout = recorded_layout(recording, image_every_ticks)?;
    let admitted = recording.admit(&GuardConfig::default())?;
    let shown = vlaguard_view::export::write_mcap(&admitted, layout, out)?;
    let bytes = std::fs::metadata(out).map_err(FleetError::read(out))?.len();
    Ok(ExportReport { envelopes: admitted.total, admitted: admitted.envelopes.len() as u64, shown, bytes })
}

/// What `recording export` wrote.
#[derive(Debug, Clone, serde::Serialize)]
pub struct ExportReport {
    /// Envelopes in the recording.
    pub envelopes: u64,
    /// Those that passed the checks.
    pub admitted: u64,
    /// What the view made of them.
    pub shown: vlaguard_view::ViewCounts,
    /// The file's size.
    pub bytes: u64,
}

/// `vlaguard replay RUN.mcap --view`: serves `recording` at recorded speed
/// on `listen` until its end or Ctrl-C.
pub fn serve_recording(recording: &Path, listen: SocketAddr, image_every_ticks: u64, speed: f64) -> Result<()> {
    let recording = &read_recording(recording)?;
    let layout = recorded_layout(recording, image_every_ticks)?;
    let admitted = recording.admit(&GuardConfig::default())?;
    let stop = vlaguard_node::stop_on_signal()?;
    let shown = vlaguard_view::export::serve_recorded(&admitted, layout, listen, "--view", speed, &stop, |addr| {
        println!("{}", open_line(&format!("ws://{addr}")));
        println!(
            "serving {} at {speed}x recorded speed from the first viewer's subscription; Ctrl-C stops",
            recording.path.display()
        );
    })?;
    println!(
        "served {} envelopes: {} camera images, {} attention maps, {} score records",
        admitted.envelopes.len(),
        shown.images,
        shown.attention,
        shown.scores
    );
    Ok(())
}

/// `vlaguard replay RUN.mcap --snapshot TICK`: the view's panels at one
/// tick of the recording, drawn to the PNG `out`.
pub fn still(recording: &Path, at: &StillAt, out: &Path) -> Result<()> {
    let recording = &read_recording(recording)?;
    let layout = recorded_layout(recording, 1)?;
    let admitted = recording.admit(&GuardConfig::default())?;
    vlaguard_view::snapshot::still(&admitted, layout, at, out)?;
    Ok(())
}

/// Tails each node's log file (name, path) into the live view's log panel,
/// every 200 ms, until `stop` (and once more then): what is appended, line
/// by line.
pub fn forward_node_logs(
    files: Vec<(String, std::path::PathBuf)>,
    to: std::sync::mpsc::Sender<vlaguard_view::live::NodeLogLine>,
    stop: std::sync::Arc<std::sync::atomic::AtomicBool>,
) -> std::thread::JoinHandle<()> {
    use std::io::{BufRead, Seek};
    std::thread::spawn(move || {
        let mut offsets = vec![0u64; files.len()];
        loop {
            // One round more once told to stop: the lines nodes write as they exit.
            let stopping = stop.load(std::sync::atomic::Ordering::Relaxed);
            for ((node, path), offset) in files.iter().zip(offsets.iter_mut()) {
                let Ok(mut f) = std::fs::File::open(path) else { continue };
                if f.seek(std::io::SeekFrom::Start(*offset)).is_err() {
                    continue;
                }
                let mut reader = std::io::BufReader::new(f);
                let mut line = String::new();
                // Whole lines only: a line still being written waits for the next round.
                while reader.read_line(&mut line).unwrap_or(0) > 0 && line.ends_with('\n') {
                    *offset += line.len() as u64;
                    let text = line.trim_end().to_owned();
                    if !text.is_empty()
                        && to.send(vlaguard_view::live::NodeLogLine { node: node.clone(), line: text }).is_err()
                    {
                        return;
                    }
                    line.clear();
                }
            }
            if stopping {
                return;
            }
            std::thread::sleep(std::time::Duration::from_millis(200));
        }
    })
}
