//! Cross-verification for VLAGuard Mesh: every robot's announced intent and
//! attention are checked against the observers' robustly fused evidence, and
//! a sequential test turns the checks into verdicts (trusted, suspect,
//! hijacked, quarantined). Depends on `vlaguard-protocol` only.

pub mod checks;
pub mod detector;
pub mod fusion;
pub mod node;
pub mod regions;
pub mod replay;
pub mod schedule;
pub mod verdict_log;

pub use checks::{expert_reference, CheckConfig, CheckScores, ReferenceController, ReferenceFactory};
pub use detector::{
    calibrate, first_flag, CommandRule, Detector, DetectorConfig, ExecutionRule, PrintInViewRule, SilenceRule,
};
pub use fusion::FusionConfig;
pub use node::{run_consensus_node, Consensus, ConsensusConfig, ConsensusOutputs, ConsensusStats, TickReport};
pub use regions::{RegionWatch, UnknownObserver, WatchedTable};
pub use replay::{replay, ReplayReport, ReplicaReplay};
pub use verdict_log::{audit, AuditReport, LogError, LogRecord, VerdictLog};

/// Errors of the consensus service.
#[derive(Debug, thiserror::Error)]
pub enum ConsensusError {
    /// A bad configuration (names the problem).
    #[error("consensus configuration: {0}")]
    Config(String),
    /// A Zenoh operation failed.
    #[error("zenoh: {0}")]
    Net(String),
}
