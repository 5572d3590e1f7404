//! Why a fleet could not be loaded, checked or run.

use std::path::PathBuf;

/// A fleet's errors: a bad file names the file and the field; a node that
/// failed says which.
#[derive(Debug, thiserror::Error)]
pub enum FleetError {
    /// A file could not be read.
    #[error("reading {path}: {source}")]
    Read {
        /// The file or folder.
        path: PathBuf,
        /// What failed underneath.
        source: std::io::Error,
    },
    /// A file or folder could not be written.
    #[error("writing {path}: {source}")]
    Write {
        /// The file or folder.
        path: PathBuf,
        /// What failed underneath.
        source: std::io::Error,
    },
    /// A fleet (or trust) file does not parse or does not fit together.
    #[error("{path}: {message}")]
    File {
        /// The file or folder.
        path: PathBuf,
        /// What was wrong.
        message: String,
    },
    /// The fleet's parts do not fit together.
    #[error("{0}")]
    Invalid(String),
    /// Zenoh refused to open, join or close.
    #[error("{what}: {message}")]
    Zenoh {
        /// What was being done.
        what: String,
        /// What was wrong.
        message: String,
    },
    /// A node process could not be started or watched.
    #[error("{what}: {source}")]
    Process {
        /// What was being done.
        what: String,
        /// What failed underneath.
        source: std::io::Error,
    },
    /// The fleet's policy checkpoint could not be loaded.
    #[error("policy {path}: {source}")]
    Policy {
        /// The file or folder.
        path: PathBuf,
        /// What failed underneath.
        source: vlaguard_agent::AgentError,
    },
    /// A node thread of an in-process run panicked.
    #[error("the {0} thread panicked")]
    Panicked(&'static str),
    /// A key expression that is not valid.
    #[error(transparent)]
    Key(#[from] vlaguard_protocol::keys::KeyError),
    /// Keys, the trust file or certificates.
    #[error(transparent)]
    Identity(#[from] vlaguard_protocol::IdentityError),
    /// The node runtime or Zenoh set-up.
    #[error(transparent)]
    Net(#[from] vlaguard_protocol::NetError),
    /// A node configuration file.
    #[error(transparent)]
    Launch(#[from] vlaguard_node::LaunchError),
    /// A recording could not be written or read.
    #[error(transparent)]
    Record(#[from] vlaguard_record::RecordError),
    /// A picture could not be drawn.
    #[error(transparent)]
    Plot(#[from] vlaguard_plot::PlotError),
    /// The Foxglove view could not be served or written.
    #[error(transparent)]
    View(#[from] vlaguard_view::ViewError),
    /// The fleet's scenario is invalid.
    #[error(transparent)]
    Scenario(#[from] vlaguard_sim_world::scenario::ScenarioError),
    /// The simulated world.
    #[error(transparent)]
    World(#[from] vlaguard_sim_world::SimError),
    /// An agent or its policy.
    #[error(transparent)]
    Agent(#[from] vlaguard_agent::AgentError),
    /// An observer.
    #[error(transparent)]
    Observer(#[from] vlaguard_observer::ObserverError),
    /// A consensus replica or replay.
    #[error(transparent)]
    Consensus(#[from] vlaguard_consensus::ConsensusError),
    /// The verifier failed.
    #[error(transparent)]
    Verifier(#[from] vlaguard_verifier::VerifierError),
    /// The detector configuration.
    #[error(transparent)]
    Detector(#[from] vlaguard_consensus::detector::DetectorError),
    /// The verdict log.
    #[error(transparent)]
    VerdictLog(#[from] vlaguard_consensus::LogError),
    /// A configuration could not be written as TOML.
    #[error("encoding TOML: {0}")]
    Toml(#[from] toml::ser::Error),
    /// A report could not be written as JSON.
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
