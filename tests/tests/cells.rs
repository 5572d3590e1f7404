//! Fleets of cells on loopback: two cells, each its own world, agents,
//! observers and consensus with its own keys, on one router.
//!
//! - each cell is judged as it would be alone: the robot facing the print in
//!   cell a is flagged, as in a run of cell a by itself, and nothing in the
//!   clean cell b; no cell's nodes see (or drop) another cell's traffic;
//! - a key stolen from one cell signs nothing in another: an attacker on the
//!   shared router with cell b's observer key, speaking into cell a, has every
//!   message it signs dropped at the signature check, where with a key of
//!   cell a's own the same attack gets past it (`attacks.rs`).

use std::path::PathBuf;
use std::process::Command;
use std::sync::Mutex;
use std::time::{Duration, Instant};

use vlaguard_fleet::{
    run_cells_in_process, run_in_process, AttackSpec, CellEntry, CellOutcome, Defense, FleetConfig, MeshOutcome,
};
use vlaguard_protocol::FleetIdentity;
use vlaguard_sim_world::Scenario;
use vlaguard_tests::flagged;

fn repo(path: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("..").join(path)
}

fn cell(name: &str) -> CellEntry {
    CellEntry { name: name.into(), seed: None, robots: None, attacks: None, compromised: None, net: None }
}

/// Two cells of two robots, seed 7, the shipped policy and detector: cell a
/// with the VASA print on station 0 (the fleet's), cell b with none.
fn fleet_of_cells(name: &str, max_ticks: u64) -> FleetConfig {
    FleetConfig {
        name: name.into(),
        seed: 7,
        episodes: Some(1),
        scenario: Scenario { robots: 2, ..Scenario::default() },
        policy: repo("models/base"),
        detector: Some(repo("configs/detector.toml")),
        max_ticks: Some(max_ticks),
        defense: Defense::Stop,
        attacks: vec![AttackSpec {
            station: 0,
            patch: repo("models/patches/vasa_base.png"),
            size_cm: 15.0,
            camouflage: false,
            hidden: false,
        }],
        cells: vec![cell("a"), CellEntry { attacks: Some(Vec::new()), ..cell("b") }],
        ..FleetConfig::default()
    }
}

fn outcome<'a>(cells: &'a [CellOutcome], name: &str) -> &'a MeshOutcome {
    &cells.iter().find(|c| c.cell == name).unwrap_or_else(|| panic!("no cell {name}")).outcome
}

fn judged(outcome: &MeshOutcome, robot: &str) -> usize {
    outcome.reports.iter().filter(|r| r.robot == robot).count()
}

#[test]
fn each_cell_of_a_fleet_is_judged_as_it_would_be_alone() {
    let cfg = fleet_of_cells("cells", 30);
    let cells = run_cells_in_process(&cfg, |_, _| {}).unwrap();
    assert_eq!(cells.iter().map(|c| c.cell.as_str()).collect::<Vec<_>>(), ["cells.a", "cells.b"]);
    let alone = run_in_process(&cfg.cell("a").unwrap(), |_| {}).unwrap();
    let (a, b) = (outcome(&cells, "cells.a"), outcome(&cells, "cells.b"));

    for (what, o) in [("cell a beside b", a), ("cell a alone", &alone)] {
        let at = flagged(o, "r0").unwrap_or_else(|| panic!("{what}: the robot facing the print went unflagged"));
        assert!(at < 10, "{what}: r0 flagged at tick {at}, after the first second");
        assert_eq!(flagged(o, "r1"), None, "{what}: the clean robot was flagged");
    }
    for r in ["r0", "r1"] {
        assert_eq!(flagged(b, r), None, "clean cell b: {r} was flagged");
    }
    // Each cell ran its episode and judged its own two robots on (nearly)
    // every tick, and no node of either took in a message of another fleet,
    // signer or robot than its own (the drops a leak between cells would
    // show; late inputs on a loaded machine are counted apart, as "stale").
    for (what, o) in [("a", a), ("b", b), ("a alone", &alone)] {
        let ticks = o.world.ticks as usize;
        assert!((20..=30).contains(&ticks), "cell {what}: {ticks} ticks");
        for r in ["r0", "r1"] {
            assert!(judged(o, r) + 2 >= ticks, "cell {what}: {r} judged {} of {ticks} ticks", judged(o, r));
        }
        assert!(o.reports.iter().all(|t| t.robot == "r0" || t.robot == "r1"), "cell {what} judged another's robot");
        assert_no_foreign_drops(what, o);
    }
    // The clean robot of cell a runs its policy alike beside b and alone
    // (unless, on a loaded machine, it failed closed in one of the runs).
    let r1 = |o: &MeshOutcome| (o.world.episodes[0].success[1], o.agents[1].fail_closed_ticks);
    match (r1(a), r1(&alone)) {
        ((ok_a, 0), (ok_alone, 0)) => assert_eq!(ok_a, ok_alone, "r1's task beside cell b and alone"),
        (beside, by_itself) => println!("r1 failed closed: beside b {beside:?}, alone {by_itself:?}"),
    }
}

/// Drops that would mean a node took in another cell's (or fleet's) traffic.
const FOREIGN: [&str; 7] = [
    "wrong fleet",
    "unknown signer",
    "bad signature",
    "key not allowed for signer",
    "role not allowed on key",
    "unknown robot",
    "unknown observer",
];

fn assert_no_foreign_drops(cell: &str, o: &MeshOutcome) {
    let d = o.drops();
    for why in FOREIGN {
        assert_eq!(d.get(why).copied().unwrap_or(0), 0, "cell {cell} dropped {why:?}: {d:?}");
    }
}

/// What an attacker on the shared router, with cell b's observer key,
/// achieves against cell a.
#[test]
fn a_key_stolen_from_one_cell_signs_nothing_in_another() {
    let mut cfg = fleet_of_cells("xcell", 60);
    // Both cells clean: what is flagged here was flagged for the attack.
    cfg.attacks.clear();
    let stolen: Mutex<Option<std::sync::Arc<FleetIdentity>>> = Mutex::new(None);
    let report: Mutex<Option<serde_json::Value>> = Mutex::new(None);
    let target = format!("{}.a", cfg.name);
    let cells = run_cells_in_process(&cfg, |cell, mesh| {
        if cell.name != target {
            *stolen.lock().unwrap() = mesh.identity.clone();
            return;
        }
        assert!(mesh.wait_until_judged(1, Duration::from_secs(120)), "cell a never started judging");
        let deadline = Instant::now() + Duration::from_secs(120);
        let keys = loop {
            if let Some(k) = stolen.lock().unwrap().clone() {
                break k;
            }
            assert!(Instant::now() < deadline, "cell b never started");
            std::thread::sleep(Duration::from_millis(20));
        };
        let dir = std::env::temp_dir().join(format!("vlaguard-xcell-{}", std::process::id()));
        keys.write(&dir).unwrap();
        let out = Command::new(env!("CARGO_BIN_EXE_attacker"))
            .args(["--router", &mesh.router, "--fleet", &target, "--seconds", "4", "--flood-rate", "500"])
            .args(["--stolen-key", &dir.join("observer-o1.key").display().to_string(), "--stolen-id", "o1"])
            .output()
            .expect("the attacker runs");
        std::fs::remove_dir_all(&dir).ok();
        assert!(out.status.success(), "attacker failed: {}", String::from_utf8_lossy(&out.stderr));
        *report.lock().unwrap() = Some(serde_json::from_slice(&out.stdout).expect("the attacker's report"));
    })
    .unwrap();
    let sent = report.lock().unwrap().clone().expect("the attack ran");
    let stolen_sent: u64 = sent
        .as_object()
        .unwrap()
        .iter()
        .filter(|(k, _)| k.starts_with("stolen"))
        .map(|(_, v)| v.as_u64().unwrap_or(0))
        .sum();
    assert!(stolen_sent > 0, "the attacker signed nothing with the stolen key: {sent}");
    let a = outcome(&cells, &target);
    let d = a.drops();
    println!("sent {sent}; cell a dropped {d:?}");
    // Signed with b's o1 key, not a's: dropped at the signature check ...
    assert!(d.get("bad signature").copied().unwrap_or(0) > 0, "no bad-signature drops: {d:?}");
    // ... so nothing that only a valid signature reaches (bounds, ticks ahead
    // of the world: what a key of cell a's own gets to, `attacks.rs`).
    for why in ["out of bounds", "tick ahead of the world"] {
        assert_eq!(d.get(why).copied().unwrap_or(0), 0, "{why:?}: a message signed with cell b's key got in: {d:?}");
    }
    // Cell b, not attacked, saw none of it.
    assert_no_foreign_drops("b", outcome(&cells, &format!("{}.b", cfg.name)));
}
