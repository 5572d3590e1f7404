//! Why a lab run could not be done.

/// A lab harness's errors: a bad argument names its flag, a file its path.
#[derive(Debug, thiserror::Error)]
pub enum LabError {
    /// An argument or input out of range (names the flag or the file).
    #[error("{0}")]
    Invalid(String),
    /// A file could not be read or written.
    #[error("{what}: {source}")]
    Io { what: String, source: std::io::Error },
    /// A policy checkpoint could not be loaded or saved.
    #[error("{what}: {source}")]
    Policy { what: String, source: vlaguard_agent::AgentError },
    /// A step that reports its failure as text (patch files, images, Zenoh).
    #[error("{what}: {message}")]
    Failed { what: String, message: String },
    #[error(transparent)]
    Agent(#[from] vlaguard_agent::AgentError),
    #[error(transparent)]
    World(#[from] vlaguard_sim_world::SimError),
    #[error(transparent)]
    Scenario(#[from] vlaguard_sim_world::scenario::ScenarioError),
    #[error(transparent)]
    Fleet(#[from] vlaguard_fleet::FleetError),
    #[error(transparent)]
    Detector(#[from] vlaguard_consensus::detector::DetectorError),
    #[error(transparent)]
    Record(#[from] vlaguard_record::RecordError),
    #[error(transparent)]
    Consensus(#[from] vlaguard_consensus::ConsensusError),
    #[error(transparent)]
    Launch(#[from] vlaguard_node::LaunchError),
    #[error(transparent)]
    Plot(#[from] vlaguard_plot::PlotError),
    #[error(transparent)]
    Dataset(#[from] vlaguard_protocol::dataset::DatasetError),
    #[error(transparent)]
    Encode(#[from] vlaguard_protocol::EncodeError),
    #[error(transparent)]
    Decode(#[from] vlaguard_protocol::DecodeError),
    #[error(transparent)]
    Key(#[from] vlaguard_protocol::KeyError),
    #[error(transparent)]
    Net(#[from] vlaguard_protocol::NetError),
    #[error("libtorch: {0}")]
    Torch(#[from] tch::TchError),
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
