//! `vlaguard audit LOG`: verifies a verdict log's hash chain and prints who was flagged when.

use std::collections::BTreeMap;
use std::path::Path;

use anyhow::Result;
use vlaguard_protocol::TrustStatus;

/// Verifies `log` (an error names the first broken line) and prints a summary.
pub fn run(log: &Path) -> Result<()> {
    let report = vlaguard_consensus::audit(log)?;
    println!(
        "{}: {} records, hash chain intact{}",
        log.display(),
        report.records.len(),
        if report.torn_tail { " (a torn last line from an interrupted write was ignored)" } else { "" }
    );
    // First flag per (replica, episode, robot).
    // (replica, episode, robot) -> (tick, status, reasons).
    type FirstFlag = (u64, TrustStatus, Vec<String>);
    let mut first: BTreeMap<(String, u64, String), FirstFlag> = BTreeMap::new();
    for r in &report.records {
        if matches!(r.status, TrustStatus::Hijacked | TrustStatus::Quarantined) {
            first.entry((r.replica.clone(), r.episode, r.robot.clone())).or_insert((
                r.tick,
                r.status,
                r.checks.clone(),
            ));
        }
    }
    if first.is_empty() {
        println!("nobody was flagged");
    }
    for ((replica, episode, robot), (tick, status, checks)) in &first {
        println!("episode {episode}: {robot} {status:?} at tick {tick} by {replica} ({})", checks.join(", "));
    }
    if let Some(h) = &report.last_hash {
        println!("head {h}");
    }
    Ok(())
}
