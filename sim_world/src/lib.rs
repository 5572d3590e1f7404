//! The shared MuJoCo cell that drives VLAGuard Mesh in simulation: physics,
//! headless cameras and (growing with the sim_world issue) robots, tasks,
//! experts and printed patches.
//!
//! Only this crate links MuJoCo. MuJoCo aborts the process on some errors, so
//! everything handed to it is validated here first.

pub mod smoke;

/// Errors from building, stepping or rendering the world.
#[derive(Debug, thiserror::Error)]
pub enum SimError {
    /// MuJoCo rejected a model.
    #[error("MuJoCo could not load the model: {0}")]
    Model(String),
    /// The offscreen renderer failed.
    #[error("rendering failed: {0}")]
    Render(String),
    /// A body, camera or geom the code expects is not in the model.
    #[error("the model has no {kind} named {name:?}")]
    MissingName { kind: &'static str, name: String },
    /// Writing an image failed.
    #[error("writing {path}: {message}")]
    Io { path: String, message: String },
}
