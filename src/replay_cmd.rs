//! `vlaguard replay RUN.mcap`: consensus (and with `--observers` the
//! observers) re-driven offline from a recording; prints what it found.

use std::path::Path;

use anyhow::{bail, Result};
use vlaguard_consensus::ConsensusConfig;
use vlaguard_node::write_json;

/// What `vlaguard replay --json` writes.
#[derive(serde::Serialize)]
struct ReplayJson<'a> {
    #[serde(flatten)]
    consensus: &'a vlaguard_consensus::replay::ReplayReport,
    /// Per observer replayed (`--observers`).
    observers: Vec<vlaguard_observer::ObserverReplay>,
}

pub fn run(
    recording: &Path,
    replica: Option<&str>,
    consensus: Option<&Path>,
    observers: bool,
    json: Option<&Path>,
) -> Result<()> {
    // Another configuration judges the same inputs: verdicts may then differ.
    let judge: Option<ConsensusConfig> = consensus.map(vlaguard_node::load_config).transpose()?;
    let replayed = vlaguard_fleet::recording::replay(recording, judge.as_ref(), replica)?;
    let report = &replayed.consensus;
    println!(
        "{}: fleet {:?}, {} envelopes, {} accepted, dropped {:?}",
        recording.display(),
        replayed.recording.fleet,
        report.envelopes,
        report.accepted,
        report.dropped.0
    );
    if replayed.recording.torn {
        println!("the recording is torn (its writer did not finish): replayed up to the tear");
    }
    for r in &report.replicas {
        println!(
            "replica {}: {} judgements, {} verdicts, {} identical to the recorded ones, {} not recorded, {} judgements missing an input",
            r.replica, r.judgements, r.verdicts, r.matched, r.unrecorded, r.missing_inputs
        );
        for m in r.mismatches.iter().take(5) {
            println!(
                "  differs: {} episode {} tick {}: recorded {:?}, replayed {:?} (score {:.3})",
                m.robot,
                m.episode,
                m.tick,
                (m.recorded.status, m.recorded.score),
                m.replayed.status,
                m.replayed.score
            );
        }
    }
    let observer_reports = if observers { replayed.observers()? } else { Vec::new() };
    for r in &observer_reports {
        println!(
            "observer {}: {} frames replayed, {} evidence messages recorded, {} identical",
            r.observer, r.frames, r.recorded, r.matched
        );
        for m in r.mismatches.iter().take(3) {
            println!("  differs: evidence {} (tick {})", m.index, m.recorded.tick);
        }
    }
    write_json(json, &ReplayJson { consensus: report, observers: observer_reports.clone() })?;
    // Another judge excuses differing verdicts, never differing evidence.
    if !replayed.consensus_exact() && !replayed.overridden {
        bail!("the replay did not reproduce every recorded verdict");
    }
    if observer_reports.iter().any(|r| !r.exact(replayed.recording.torn)) {
        bail!("the replay did not reproduce every recorded evidence message");
    }
    Ok(())
}

/// `vlaguard replay RUN.mcap --view`: the recording's view at recorded speed.
pub fn serve(recording: &Path, listen: std::net::SocketAddr, speed: f64) -> Result<()> {
    if !(speed.is_finite() && speed > 0.0 && speed <= 1000.0) {
        bail!("--speed {speed} is not a factor in (0, 1000]");
    }
    vlaguard_fleet::view::serve_recording(recording, listen, 1, speed)?;
    Ok(())
}

/// `vlaguard recording export`: prints what it wrote.
pub fn export(recording: &Path, out: &Path, images_every: u64, json: Option<&Path>) -> Result<()> {
    let report = vlaguard_fleet::view::export(recording, out, images_every)?;
    println!(
        "{}: {} of {} envelopes passed the checks; wrote {} ({:.1} MB): {} camera images, {} attention maps, {} score records, {} scene updates, {} log lines",
        recording.display(),
        report.admitted,
        report.envelopes,
        out.display(),
        report.bytes as f64 / 1e6,
        report.shown.images,
        report.shown.attention,
        report.shown.scores,
        report.shown.scenes,
        report.shown.logs
    );
    write_json(json, &report)?;
    Ok(())
}
