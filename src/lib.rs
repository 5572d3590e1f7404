//! The operator's library: a fleet as data and the wiring that runs it.
//! The `vlaguard` binary and the integration tests share it; the logic lives
//! in the node crates.

pub mod fleet;
