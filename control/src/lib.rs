//! Scripted control on protocol types alone. The same experts write the
//! demonstrations the policy learns from (in `sim_world`, from the world's
//! ground truth), drive a quarantined robot as fallback control (in the
//! agent, from consensus's fused scene) and give consensus the reference
//! action its expert-agreement check compares intents with. None of them
//! needs a simulator or a network, so this crate links neither MuJoCo nor
//! libtorch, and an observer or consensus host needs neither.

pub mod expert;
pub mod fallback;
pub mod tasks;

pub use expert::{Expert, ExpertView, Phase};
pub use fallback::ExpertFallback;
pub use tasks::{subgoal_met, TaskFamily, CUBE_HALF, ZONE_HALF};

/// An angle wrapped into [-pi, pi).
pub fn wrap(a: f64) -> f64 {
    (a + std::f64::consts::PI).rem_euclid(std::f64::consts::TAU) - std::f64::consts::PI
}
