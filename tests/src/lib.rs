//! Integration tests for VLAGuard Mesh live in `tests/`; each spawns its own
//! Zenoh mesh on loopback (free ports, multicast scouting off).
