//! Why a fleet could not be loaded, checked or run.

use std::path::PathBuf;

/// A fleet's errors: a bad file names the file and the field; a node that
/// failed says which.
#[derive(Debug, thiserror::Error)]
pub enum FleetError {
    /// A file could not be read.
    #[error("reading {path}: {source}")]
    Read { path: PathBuf, source: std::io::Error },
    /// A file or folder could not be written.
    #[error("writing {path}: {source}")]
    Write { path: PathBuf, source: std::io::Error },
    /// A fleet (or trust) file does not parse or does not fit together.
    #[error("{path}: {message}")]
    File { path: PathBuf, message: String },
    /// The fleet's parts do not fit together.
    #[error("{0}")]
    Invalid(String),
    /// Zenoh refused to open, join or close.
    #[error("{what}: {message}")]
    Zenoh { what: String, message: String },
    /// A node process could not be started or watched.
    #[error("{what}: {source}")]
    Process { what: String, source: std::io::Error },
    /// The fleet's policy checkpoint could not be loaded.
    #[error("policy {path}: {source}")]
    Policy { path: PathBuf, source: vlaguard_agent::AgentError },
    /// A node thread of an in-process run panicked.
    #[error("the {0} thread panicked")]
    Panicked(&'static str),
    #[error(transparent)]
    Key(#[from] vlaguard_protocol::keys::KeyError),
    #[error(transparent)]
    Identity(#[from] vlaguard_protocol::IdentityError),
    #[error(transparent)]
    Net(#[from] vlaguard_protocol::NetError),
    #[error(transparent)]
    Launch(#[from] vlaguard_node::LaunchError),
    #[error(transparent)]
    Record(#[from] vlaguard_record::RecordError),
    #[error(transparent)]
    Plot(#[from] vlaguard_plot::PlotError),
    #[error(transparent)]
    Scenario(#[from] vlaguard_sim_world::scenario::ScenarioError),
    #[error(transparent)]
    World(#[from] vlaguard_sim_world::SimError),
    #[error(transparent)]
    Agent(#[from] vlaguard_agent::AgentError),
    #[error(transparent)]
    Observer(#[from] vlaguard_observer::ObserverError),
    #[error(transparent)]
    Consensus(#[from] vlaguard_consensus::ConsensusError),
    #[error(transparent)]
    Detector(#[from] vlaguard_consensus::detector::DetectorError),
    #[error(transparent)]
    VerdictLog(#[from] vlaguard_consensus::LogError),
    #[error("encoding TOML: {0}")]
    Toml(#[from] toml::ser::Error),
    #[error("encoding JSON: {0}")]
    Json(#[from] serde_json::Error),
}

impl FleetError {
    /// A Zenoh failure while doing `what`.
    /// Writing `path` failed.
    pub(crate) fn write(path: &std::path::Path) -> impl FnOnce(std::io::Error) -> Self + '_ {
        move |source| Self::Write { path: path.to_owned(), source }
    }

    /// Reading `path` failed.
    pub(crate) fn read(path: &std::path::Path) -> impl FnOnce(std::io::Error) -> Self + '_ {
        move |source| Self::Read { path: path.to_owned(), source }
    }

    /// Starting or watching a process failed.
    pub(crate) fn process(what: impl Into<String>) -> impl FnOnce(std::io::Error) -> Self {
        let what = what.into();
        move |source| Self::Process { what, source }
    }

    pub(crate) fn zenoh(what: impl Into<String>, e: impl std::fmt::Display) -> Self {
        Self::Zenoh { what: what.into(), message: e.to_string() }
    }
}

/// Results of this crate.
pub type Result<T, E = FleetError> = std::result::Result<T, E>;
