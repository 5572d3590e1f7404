//! `vlaguard replay RUN.mcap`: consensus re-driven offline from a recording.

use std::collections::BTreeMap;
use std::path::Path;
use std::sync::Arc;

use anyhow::{anyhow, bail, Context, Result};
use vlaguard_consensus::{expert_reference, replay, ConsensusConfig};
use vlaguard_protocol::{TrustFile, TrustStore};

use vlaguard_node::write_json;

pub fn run(recording: &Path, replica: Option<&str>, consensus: Option<&Path>, json: Option<&Path>) -> Result<()> {
    let rec = vlaguard_record::read(recording)?;
    let at = |what: &str| format!("{}: {what}", recording.display());
    let trust_file: TrustFile = toml::from_str(&rec.trust_toml).map_err(|e| anyhow!("{}: {e}", at("trust.toml")))?;
    let trust = TrustStore::from_file(&trust_file, recording, Some(&rec.fleet))?;
    let mut configs: BTreeMap<String, ConsensusConfig> = BTreeMap::new();
    for (id, text) in &rec.consensus {
        let cfg = toml::from_str(text).map_err(|e| anyhow!("{}: {e}", at(&format!("consensus/{id}"))))?;
        configs.insert(id.clone(), cfg);
    }
    // Another configuration judges the same inputs: verdicts may then differ.
    let overridden = consensus.is_some();
    if let Some(path) = consensus {
        let own: ConsensusConfig = vlaguard_node::load_config(path)?;
        for (id, cfg) in configs.iter_mut() {
            *cfg = ConsensusConfig { id: id.clone(), ..own.clone() };
        }
    }
    let reference = expert_reference();
    let report = replay(&rec.messages, &rec.fleet, Arc::new(trust), &configs, Some(&reference), replica)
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
    write_json(json, &report)?;
    if !exact && !overridden {
        bail!("the replay did not reproduce every recorded verdict");
    }
    Ok(())
}
