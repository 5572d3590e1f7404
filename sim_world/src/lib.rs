//! The shared MuJoCo cell that drives VLAGuard Mesh in simulation: robots at
//! their stations, objects, printed patches, headless cameras, task success,
//! scripted experts, and the world node that serves it all over Zenoh.
//!
//! Only this crate links MuJoCo. MuJoCo aborts the process on some errors, so
//! everything handed to it is validated here first.

pub mod bench;
pub mod camera;
pub mod culling;
pub mod demos;
pub mod expert;
pub mod node;
pub mod pace;
mod pacing;
pub mod patch;
pub mod scenario;
pub mod scene;
pub mod smoke;
pub mod tasks;
pub mod world;

pub use node::{run_world_node, AttackSpec, WorldNodeConfig, WorldNodeFile, WorldNodeStats, WorldStageTimes};
pub use scenario::Scenario;
pub use tasks::TaskFamily;
pub use world::World;

/// Errors from building, stepping or rendering the world.
#[derive(Debug, thiserror::Error)]
pub enum SimError {
    /// The scenario is invalid (names the field).
    #[error("{0}")]
    Scenario(String),
    /// MuJoCo rejected a model.
    #[error("MuJoCo could not load the model: {0}")]
    Model(String),
    /// The offscreen renderer failed.
    #[error("rendering failed: {0}")]
    Render(String),
    /// A body, camera or geom the code expects is not in the model.
    #[error("the model has no {kind} named {name:?}")]
    MissingName { kind: &'static str, name: String },
    /// A Zenoh operation failed.
    #[error("zenoh: {0}")]
    Net(String),
    /// A driver (policy) given to the recorder failed.
    #[error("driver: {0}")]
    Driver(String),
    /// Writing an image failed.
    #[error("writing {path}: {message}")]
    Io { path: String, message: String },
}
