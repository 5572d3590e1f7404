//! A VLAGuard fleet as data, and the launchers that run it.
//!
//! - [`config`]: the fleet file (world, robots, observers, consensus
//!   replicas, attacks, defense), validated, and every node's configuration
//!   derived from it, so each way of running a fleet runs the same mesh;
//! - [`launch`]: `fleet up` and `demo`: every node as its own binary around
//!   the operator's router, a live status line per robot, a report;
//! - [`ops`]: `fleet status|logs|down` on a fleet `fleet up` started;
//! - [`in_process`]: the whole mesh in one process (a thread and a Zenoh
//!   session per node), for evaluations and tests that kill nodes mid-run;
//! - [`recording`]: the envelope stream tapped into MCAP while a fleet runs;
//! - [`view`]: the fleet in Foxglove, live or from a recording.

#![warn(missing_docs)]

pub mod config;
mod error;
pub mod in_process;
pub mod launch;
pub mod ops;
mod preflight;
pub mod recording;
pub mod router;
pub mod view;

pub use config::{
    AttackSpec, CellEntry, CellNet, CompromisedAgent, Defense, FleetConfig, LieSpec, NetSection, ObserverEntry,
    VerifierEntry, OPERATOR_ID, SHIPPED_DETECTOR, SHIPPED_POSTER, SHIPPED_RANDOM, SHIPPED_VASA, SHIPPED_VASA_ADAPTIVE,
    WORLD_ID,
};
pub use error::{FleetError, Result};
pub use in_process::{
    node_identity, open_client, run_agent, run_cells_in_process, run_consensus, run_in_process, run_in_process_with,
    CellOutcome, InProcessOptions, MeshOutcome, MeshSwitches,
};
pub use router::{open_router_with, ROUTER_ID};
pub use vlaguard_agent::node::{Announce, Compromise, CompromisedCommand};
pub use vlaguard_observer::Lie;
/// A lying verifier's lies, for threat models (fleet files' `[[verifier.lies]]`).
pub use vlaguard_verifier::{VerifierLie, VerifierLieKind};
