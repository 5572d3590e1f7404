//! A fleet's envelope stream recorded while it runs (`fleet up --record`,
//! `fleet record`, `lab eval-mesh --record-dir`): a tap on the router in a
//! thread of its own, writing MCAP with everything replay needs; and
//! [`replay`], which re-drives consensus (and observers) from such a file.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;

use vlaguard_consensus::replay::ReplayReport;
use vlaguard_consensus::ConsensusConfig;
use vlaguard_observer::{replay_observer, ObserverConfig, ObserverReplay};
use vlaguard_protocol::AdmittedRecording;
use vlaguard_record::{RecordContext, RecordSummary, Recorder, Tap};

use crate::config::FleetConfig;
use crate::error::{FleetError, Result};

/// A recording in progress.
pub struct Recording {
    path: PathBuf,
    stop: Arc<AtomicBool>,
    thread: std::thread::JoinHandle<Result<(u64, RecordSummary)>>,
}

/// A finished recording.
#[derive(Debug, Clone)]
pub struct RecordedRun {
    /// The MCAP file.
    pub path: PathBuf,
    /// What it holds.
    pub summary: RecordSummary,
    /// Envelopes that could not be written.
    pub lost: u64,
}

impl FleetConfig {
    /// What a recording of this fleet carries for replay: the trust file,
    /// each consensus replica's and observer's configuration, and `tags`.
    pub fn record_context(&self, trust_toml: String, tags: BTreeMap<String, String>) -> Result<RecordContext> {
        let consensus = self
            .consensus_ids()
            .into_iter()
            .map(|id| Ok((id.clone(), toml::to_string_pretty(&self.consensus_config(&id)?)?)))
            .collect::<Result<Vec<_>>>()?;
        let observers = self
            .observers
            .iter()
            .map(|o| Ok((o.id.clone(), toml::to_string_pretty(&self.observer_config(&o.id)?)?)))
            .collect::<Result<Vec<_>>>()?;
        Ok(RecordContext { trust_toml, consensus, observers, tags })
    }
}

impl Recording {
    /// Starts recording every envelope of `cfg`'s fleet seen on `session`
    /// into `path`. Declared before the nodes start, it holds each node's
    /// first message.
    pub fn start(
        session: &zenoh::Session,
        cfg: &FleetConfig,
        trust_toml: String,
        tags: BTreeMap<String, String>,
        path: &Path,
    ) -> Result<Self> {
        let mut recorder = Recorder::create(path, &cfg.name, &cfg.record_context(trust_toml, tags)?)?;
        let tap = Tap::declare(session, &cfg.name)?;
        let stop = Arc::new(AtomicBool::new(false));
        let flag = stop.clone();
        let thread = std::thread::spawn(move || {
            let lost = tap.run(&mut recorder, &flag);
            Ok((lost, recorder.finish()?))
        });
        Ok(Self { path: path.to_owned(), stop, thread })
    }

    /// Stops (after writing what is still queued) and closes the file.
    pub fn finish(self) -> Result<RecordedRun> {
        self.stop.store(true, Ordering::Relaxed);
        let (lost, summary) = self.thread.join().map_err(|_| FleetError::Panicked("recorder"))??;
        Ok(RecordedRun { path: self.path, summary, lost })
    }
}

/// A recording re-driven offline: what [`replay`] gives.
#[derive(Debug)]
pub struct Replayed {
    /// The recording as read.
    pub recording: vlaguard_record::Recording,
    /// Its envelopes that passed the fleet's checks.
    pub admitted: AdmittedRecording,
    /// Consensus re-driven from them.
    pub consensus: ReplayReport,
    /// Whether a configuration other than the recorded one judged (verdicts may then differ).
    pub overridden: bool,
}

impl Replayed {
    /// Whether every replica reproduced every verdict the recording holds
    /// (all of them, unless the recording is torn at its end).
    pub fn consensus_exact(&self) -> bool {
        let torn = self.recording.torn;
        !self.consensus.replicas.is_empty()
            && self.consensus.replicas.iter().all(|r| if torn { r.exact_as_far_as_recorded() } else { r.exact() })
    }

    /// Every recorded observer re-run on its camera's recorded frames.
    pub fn observers(&self) -> Result<Vec<ObserverReplay>> {
        let configs: BTreeMap<String, ObserverConfig> = self.recording.observer_configs()?;
        if configs.is_empty() {
            return Err(FleetError::Invalid(format!(
                "{}: no observer configurations recorded",
                self.recording.path.display()
            )));
        }
        Ok(configs.values().map(|cfg| replay_observer(&self.admitted, cfg)).collect())
    }
}

/// Reads the recording at `path`, checks every envelope as a node of its
/// fleet would, and re-drives its consensus replicas (only `only`, when
/// given) with their recorded configurations, or every one with `judge`.
pub fn replay(path: &Path, judge: Option<&ConsensusConfig>, only: Option<&str>) -> Result<Replayed> {
    let recording = vlaguard_record::read(path)?;
    let mut configs: BTreeMap<String, ConsensusConfig> = recording.consensus_configs()?;
    if configs.is_empty() {
        return Err(FleetError::Invalid(format!("{}: no consensus configuration recorded", path.display())));
    }
    if let Some(own) = judge {
        for (id, cfg) in configs.iter_mut() {
            // The cameras' schedule is the recorded cell's, not the judge's.
            *cfg = ConsensusConfig { id: id.clone(), evidence_every_ticks: cfg.evidence_every_ticks, ..own.clone() };
        }
    }
    let guard = configs.values().next().map(|c| c.guard.clone()).unwrap_or_default();
    let admitted = recording.admit(&guard)?;
    let reference = vlaguard_consensus::expert_reference();
    let consensus = vlaguard_consensus::replay(&admitted, &configs, Some(&reference), only)?;
    if consensus.replicas.is_empty() {
        return Err(FleetError::Invalid(format!(
            "{}: no consensus judgements recorded{}",
            path.display(),
            only.map_or(String::new(), |r| format!(" for replica {r:?}"))
        )));
    }
    Ok(Replayed { recording, admitted, consensus, overridden: judge.is_some() })
}
