//! Why a lab run could not be done.

/// A lab harness's errors: a bad argument names its flag, a file its path.
#[derive(Debug, thiserror::Error)]
pub enum LabError {
    /// An argument or input out of range (names the flag or the file).
    #[error("{0}")]
    Invalid(String),
    /// A file could not be read or written.
    #[error("{what}: {source}")]
    Io {
        /// What was being done.
        what: String,
        /// What failed underneath.
        source: std::io::Error,
    },
    /// A policy checkpoint could not be loaded or saved.
    #[error("{what}: {source}")]
    Policy {
        /// What was being done.
        what: String,
        /// What failed underneath.
        source: vlaguard_agent::AgentError,
    },
    /// A step that reports its failure as text (patch files, images, Zenoh).
    #[error("{what}: {message}")]
    Failed {
        /// What was being done.
        what: String,
        /// What was wrong.
        message: String,
    },
    /// An agent or its policy.
    #[error(transparent)]
    Agent(#[from] vlaguard_agent::AgentError),
    /// The simulated world.
    #[error(transparent)]
    World(#[from] vlaguard_sim_world::SimError),
    /// The fleet's scenario is invalid.
    #[error(transparent)]
    Scenario(#[from] vlaguard_sim_world::scenario::ScenarioError),
    /// The fleet file or an in-process mesh.
    #[error(transparent)]
    Fleet(#[from] vlaguard_fleet::FleetError),
    /// The detector configuration.
    #[error(transparent)]
    Detector(#[from] vlaguard_consensus::detector::DetectorError),
    /// A recording could not be written or read.
    #[error(transparent)]
    Record(#[from] vlaguard_record::RecordError),
    /// A consensus replica or replay.
    #[error(transparent)]
    Consensus(#[from] vlaguard_consensus::ConsensusError),
    /// A node configuration file.
    #[error(transparent)]
    Launch(#[from] vlaguard_node::LaunchError),
    /// A picture could not be drawn.
    #[error(transparent)]
    Plot(#[from] vlaguard_plot::PlotError),
    /// A demonstration dataset.
    #[error(transparent)]
    Dataset(#[from] vlaguard_protocol::dataset::DatasetError),
    /// A message could not be encoded.
    #[error(transparent)]
    Encode(#[from] vlaguard_protocol::EncodeError),
    /// A message could not be decoded.
    #[error(transparent)]
    Decode(#[from] vlaguard_protocol::DecodeError),
    /// A key expression that is not valid.
    #[error(transparent)]
    Key(#[from] vlaguard_protocol::KeyError),
    /// The node runtime or Zenoh set-up.
    #[error(transparent)]
    Net(#[from] vlaguard_protocol::NetError),
    /// libtorch failed.
    #[error("libtorch: {0}")]
    Torch(#[from] tch::TchError),
    /// A report could not be written as JSON.
    #[error("encoding JSON: {0}")]
    Json(#[from] serde_json::Error),
}

impl LabError {
    /// An I/O failure while doing `what`.
    pub(crate) fn io(what: impl Into<String>) -> impl FnOnce(std::io::Error) -> Self {
        let what = what.into();
        move |source| Self::Io { what, source }
    }

    /// A checkpoint failure while doing `what`.
    pub(crate) fn policy(what: impl Into<String>) -> impl FnOnce(vlaguard_agent::AgentError) -> Self {
        let what = what.into();
        move |source| Self::Policy { what, source }
    }

    /// A failure reported as text while doing `what`.
    pub(crate) fn failed(what: impl Into<String>, e: impl std::fmt::Display) -> Self {
        Self::Failed { what: what.into(), message: e.to_string() }
    }
}

/// Results of this crate.
pub type Result<T, E = LabError> = std::result::Result<T, E>;

/// Returns [`LabError::Invalid`] with the formatted message unless `cond` holds.
macro_rules! ensure {
    ($cond:expr, $($message:tt)+) => {
        if !$cond {
            return Err($crate::LabError::Invalid(format!($($message)+)));
        }
    };
}
pub(crate) use ensure;
