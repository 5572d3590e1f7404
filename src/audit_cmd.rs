//! `vlaguard audit LOG`: verifies a verdict log's hash chain and prints who was flagged when.

use std::path::Path;

use anyhow::Result;

/// Verifies `log` (an error names the first broken line) and prints a summary.
pub fn run(log: &Path) -> Result<()> {
    let report = vlaguard_consensus::audit(log)?;
    println!(
        "{}: {} records, hash chain intact{}",
        log.display(),
        report.records.len(),
        if report.torn_tail { " (a torn last line from an interrupted write was ignored)" } else { "" }
    );
    let first = report.first_flags();
    if first.is_empty() {
        println!("nobody was flagged");
    }
    for ((replica, episode, robot), r) in &first {
        println!("episode {episode}: {robot} {:?} at tick {} by {replica} ({})", r.status, r.tick, r.checks.join(", "));
    }
    if let Some(h) = &report.last_hash {
        println!("head {h}");
    }
    Ok(())
}
