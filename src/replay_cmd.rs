//! `vlaguard replay RUN.mcap`: consensus (and with `--observers` the
//! observers) re-driven offline from a recording.

use std::collections::BTreeMap;
use std::path::Path;

use anyhow::{bail, Context, Result};
use vlaguard_consensus::{expert_reference, replay, ConsensusConfig};
use vlaguard_observer::{replay_observer, ObserverConfig};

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
    let rec = vlaguard_record::read(recording)?;
    let mut configs: BTreeMap<String, ConsensusConfig> = rec.consensus_configs()?;
    // Another configuration judges the same inputs: verdicts may then differ.
    let overridden = consensus.is_some();
    if let Some(path) = consensus {
        let own: ConsensusConfig = vlaguard_node::load_config(path)?;
        for (id, cfg) in configs.iter_mut() {
            *cfg = ConsensusConfig { id: id.clone(), ..own.clone() };
        }
    }
    // Every envelope checked once, as a node of the fleet would check it.
    let admitted = rec.admit(&configs.values().next().map(|c| c.guard.clone()).unwrap_or_default())?;
    let reference = expert_reference();
    let report = replay(&admitted, &configs, Some(&reference), replica)
        .with_context(|| format!("replaying {}", recording.display()))?;
    println!(
        "{}: fleet {:?}, {} envelopes, {} accepted, dropped {:?}",
        recording.display(),
        rec.fleet,
        report.envelopes,
        report.accepted,
        report.dropped.0
    );
    if report.replicas.is_empty() {
        bail!(
            "{}: no consensus judgements recorded{}",
            recording.display(),
            replica.map_or(String::new(), |r| format!(" for replica {r:?}"))
        );
    }
    if rec.torn {
        println!("the recording is torn (its writer did not finish): replayed up to the tear");
    }
    let mut exact = true;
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
        // A torn recording lost its last verdicts; every one it holds must match.
        exact &= if rec.torn { r.exact_as_far_as_recorded() } else { r.exact() };
    }
    let mut observer_reports = Vec::new();
    if observers {
        if rec.observers.is_empty() {
            bail!(
                "{}: no observer configurations recorded (recorded before observers could be replayed?)",
                recording.display()
            );
        }
        let configs: BTreeMap<String, ObserverConfig> = rec.observer_configs()?;
        for cfg in configs.values() {
            let r = replay_observer(&admitted, cfg);
            println!(
                "observer {}: {} frames replayed, {} evidence messages recorded, {} identical",
                r.observer, r.frames, r.recorded, r.matched
            );
            for m in r.mismatches.iter().take(3) {
                println!("  differs: evidence {} (tick {})", m.index, m.recorded.tick);
            }
            exact &= r.exact(rec.torn);
            observer_reports.push(r);
        }
    }
    write_json(json, &ReplayJson { consensus: &report, observers: observer_reports })?;
    if !exact && !overridden {
        bail!("the replay did not reproduce every recorded verdict");
    }
    Ok(())
}
