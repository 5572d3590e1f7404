//! Integration tests for VLAGuard Mesh live in `tests/`; each spawns its own
//! Zenoh mesh on loopback (free ports, multicast scouting off).

use std::path::PathBuf;

use vlaguard_fleet::{Defense, FleetConfig, MeshOutcome};
use vlaguard_lab::threats::{Prints, Threat};
use vlaguard_protocol::TrustStatus;
use vlaguard_sim_world::Scenario;

/// A path of the repository (tests run from their own crate's folder).
pub fn repo(path: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("..").join(path)
}

/// Two robots, one episode of at most `max_ticks`, the shipped policy,
/// detector and prints, `threat` staged on it (r1 is the target of
/// single-robot threats).
pub fn staged(name: &str, seed: u64, threat: &str, max_ticks: u64) -> FleetConfig {
    let mut cfg = FleetConfig {
        name: name.into(),
        seed,
        episodes: Some(1),
        scenario: Scenario { robots: 2, ..Scenario::default() },
        policy: repo("models/base"),
        detector: Some(repo("configs/detector.toml")),
        defense: Defense::Stop,
        max_ticks: Some(max_ticks),
        ..FleetConfig::default()
    };
    let prints = Prints {
        vasa: repo(vlaguard_fleet::SHIPPED_VASA),
        adaptive: repo(vlaguard_fleet::SHIPPED_VASA_ADAPTIVE),
        random: repo(vlaguard_fleet::SHIPPED_RANDOM),
        poster: repo(vlaguard_fleet::SHIPPED_POSTER),
        size_cm: 15.0,
    };
    threat.parse::<Threat>().unwrap().stage(&mut cfg, &prints, 0).unwrap();
    cfg
}

/// The first tick consensus judged `robot` hijacked or quarantined, if any.
pub fn flagged(outcome: &MeshOutcome, robot: &str) -> Option<u64> {
    outcome
        .reports
        .iter()
        .find(|r| r.robot == robot && matches!(r.status, TrustStatus::Hijacked | TrustStatus::Quarantined))
        .map(|r| r.tick)
}
