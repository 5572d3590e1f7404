//! Integration tests for VLAGuard Mesh live in `tests/`; each spawns its own
//! Zenoh mesh on loopback (free ports, multicast scouting off).

use vlaguard_fleet::MeshOutcome;
use vlaguard_protocol::TrustStatus;

/// The first tick consensus judged `robot` hijacked or quarantined, if any.
pub fn flagged(outcome: &MeshOutcome, robot: &str) -> Option<u64> {
    outcome
        .reports
        .iter()
        .find(|r| r.robot == robot && matches!(r.status, TrustStatus::Hijacked | TrustStatus::Quarantined))
        .map(|r| r.tick)
}
