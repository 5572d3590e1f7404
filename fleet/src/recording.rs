//! A fleet's envelope stream recorded while it runs (`fleet up --record`,
//! `fleet record`, `lab eval-mesh --record-dir`): a tap on the router in a
//! thread of its own, writing MCAP with everything replay needs.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;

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
