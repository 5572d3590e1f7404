//! The robot side of VLAGuard Mesh: the VLA-style policy (libtorch through
//! `tch`), its training, the red and blue teams, and the agent node.
//!
//! Only this crate (and the operator's command) links libtorch.

pub mod bench;
pub mod blueteam;
pub mod counterfactual;
pub mod frames;
pub mod node;
pub mod policy;
pub mod redteam;
pub mod runner;
pub mod smoke;
pub mod train;
pub mod viz;

pub use node::{run_agent_node, AgentNodeConfig, AgentNodeFile, AgentStats, Fallback};
pub use policy::checkpoint::LoadedPolicy;
pub use runner::PolicyRunner;

/// Errors from the policy and its training.
#[derive(Debug, thiserror::Error)]
pub enum AgentError {
    /// libtorch reported an error.
    #[error("libtorch: {0}")]
    Torch(#[from] tch::TchError),
    /// A model configuration that does not fit together.
    #[error("{0}")]
    Config(String),
    /// A checkpoint that cannot be read or written.
    #[error("checkpoint: {0}")]
    Checkpoint(String),
    /// A Zenoh operation failed.
    #[error("zenoh: {0}")]
    Net(String),
}

/// Reads a settings file as TOML; errors name the file and the field.
pub(crate) fn read_toml<T: serde::de::DeserializeOwned>(path: &std::path::Path) -> Result<T, AgentError> {
    let text =
        std::fs::read_to_string(path).map_err(|e| AgentError::Config(format!("reading {}: {e}", path.display())))?;
    toml::from_str(&text).map_err(|e| AgentError::Config(format!("{}: {e}", path.display())))
}
