//! The policy: configuration, tokenizer, network, and a checkpoint that
//! bundles them.

pub mod attention;
pub mod checkpoint;
pub mod config;
pub mod model;
pub mod tokenizer;

/// Proprioception features (see `vlaguard_protocol::dataset::proprio_features`).
pub const PROPRIO_DIM: i64 = vlaguard_protocol::dataset::PROPRIO_FEATURES as i64;

pub use config::PolicyConfig;
pub use model::{PolicyOutput, VlaPolicy, VISION_PREFIX};
pub use tokenizer::Tokenizer;
