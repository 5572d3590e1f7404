//! Overhead-camera perception for VLAGuard Mesh: an observer turns its own
//! images (never ground truth) into evidence of where each gripper and object
//! is. It depends on `vlaguard-protocol` only and links neither libtorch nor MuJoCo.

pub mod node;
pub mod perception;
pub mod replay;

pub use node::{run_observer_node, Lie, ObserverConfig, ObserverStats, Observing};
pub use perception::{estimate, perceive, Perception, PerceptionConfig, StationRegion, UnexplainedConfig};
pub use replay::{replay_observer, ObserverReplay};

/// Errors of an observer node.
#[derive(Debug, thiserror::Error)]
pub enum ObserverError {
    /// A bad configuration (names the problem).
    #[error("observer configuration: {0}")]
    Config(String),
    /// A Zenoh operation failed.
    #[error("zenoh: {0}")]
    Net(String),
}
