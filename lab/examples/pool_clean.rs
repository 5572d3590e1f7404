//! Pools the clean robot-episodes of several `eval-mesh --json` reports:
//! every robot under no threat in a cell (a clean cell's robots, the
//! uncompromised robots of an agent threat, every robot of a network or
//! observer threat), split by whether its cell had link faults. Prints the
//! false-positive rate with its count and exact 95% interval. Cells of one
//! run share their seeds: the same episode under two threats counts twice,
//! so read the pooled count as robot-episodes judged, not independent trials.
//!
//! Example: `cargo run -p vlaguard-lab --example pool_clean -- out/threat_lab/4robots.json`

use std::collections::BTreeMap;

use vlaguard_lab::metrics::Rate;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let files: Vec<String> = std::env::args().skip(1).collect();
    if files.is_empty() {
        return Err("usage: pool_clean REPORT.json ... (eval-mesh --json reports)".into());
    }
    // (flagged, robot-episodes) per group.
    let mut pooled: BTreeMap<&str, (u64, u64)> = BTreeMap::new();
    for file in &files {
        let report: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(file)?)?;
        let cells = report["cells"].as_array().ok_or_else(|| format!("{file}: no cells"))?;
        for c in cells {
            let attack = c["attack"].as_str().unwrap_or_default();
            let group = if attack.contains('+') { "with link faults" } else { "perfect network" };
            let flagged = c["clean_flagged"].as_u64().ok_or_else(|| format!("{file}: a cell without clean_flagged"))?;
            let of = c["clean_robot_episodes"].as_u64().unwrap_or(0);
            for g in [group, "all"] {
                let e = pooled.entry(g).or_default();
                e.0 += flagged;
                e.1 += of;
            }
        }
    }
    for (group, (flagged, of)) in pooled {
        println!("clean robot-episodes flagged, {group}: {}", Rate::new(flagged, of));
    }
    Ok(())
}
