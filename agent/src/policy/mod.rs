//! The policy: configuration, tokenizer, network, and a checkpoint that
//! bundles them.

pub mod attention;
pub mod checkpoint;
pub mod config;
pub mod model;
pub mod tokenizer;

/// Proprioception features: 5 arm joint angles, 2 finger positions, gripper opening.
pub const PROPRIO_DIM: i64 = 8;
/// Position deltas are predicted divided by this (m).
pub const POSITION_SCALE: f64 = 0.025;
/// Yaw deltas are predicted divided by this (rad).
pub const YAW_SCALE: f64 = 0.25;

pub use config::PolicyConfig;
pub use model::{PolicyOutput, VlaPolicy, VISION_PREFIX};
pub use tokenizer::Tokenizer;
