//! VLAGuard Mesh's research harnesses, behind `vlaguard lab ...`: each
//! module is one experiment a researcher runs and prints its progress and
//! figures as it goes (the operator's binary only parses the arguments).
//!
//! - [`training`]: expert demonstrations, behaviour cloning, weight averaging;
//! - [`attack`]: printable patches optimised against a policy (VASA, baselines);
//! - [`harden`]: APFT and the other hardening methods;
//! - [`eval`]: closed-loop policy evaluation, attention pictures, patch-size sweeps;
//! - [`mesh_eval`]: the whole mesh per threat, lying-observer count and defense;
//! - [`mesh_bench`]: the mesh's throughput and intent-to-verdict latency against raw Zenoh;
//! - [`threats`]: the threat catalogue (prints, compromised agents, lying observers, link faults);
//! - [`detector_replay`]: detector variants re-scored from `mesh_eval` tick files;
//! - [`smoke`]: one check of each native layer (MuJoCo, libtorch, Zenoh);
//! - [`metrics`]: rates with their counts and exact 95% intervals, seed ranges.

#![warn(missing_docs)]

mod error;

pub mod attack;
pub mod cpu;
pub mod detector_replay;
pub mod eval;
pub mod harden;
pub mod mesh_bench;
pub mod mesh_eval;
pub mod metrics;
pub mod shards;
pub mod smoke;
pub mod threats;
pub mod training;
pub mod world_bench;

pub use error::{LabError, Result};
