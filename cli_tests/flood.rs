//! A keyless flood on a plain-TCP fleet (`fleet up --insecure`), from its
//! own process: `lab red-team --threat world-flood` re-seals the world's
//! proprioception with a key of its own and floods the copies under the
//! world's name at 10,000 a second. The router forwards at most
//! `net.world_key_hz` (200) a second per body-state key from the attacker's
//! link, and the nodes refuse what it forwards before any signature check,
//! so the fleet runs as it does unattacked: the same flags, the same
//! successes. Its own binary: a flood beside other fleets would measure the
//! machine, not the defence.

use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

#[path = "common/background.rs"]
mod background;
mod common;

use background::fleet_up_in_background;
use common::{fleet_file_with, tmp, vlaguard};

fn fleet_file(dir: &Path) -> PathBuf {
    fleet_file_with(dir, "flood.toml", "cliflood", "episodes = 1\nmax_ticks = 50", 2, true, "")
}

fn report(out: &Path) -> serde_json::Value {
    serde_json::from_str(&std::fs::read_to_string(out.join("report.json")).unwrap()).unwrap()
}

/// Per robot: when it was first flagged, and whether it succeeded.
fn outcome(report: &serde_json::Value) -> Vec<(serde_json::Value, serde_json::Value, serde_json::Value)> {
    report["robots_report"]
        .as_array()
        .unwrap()
        .iter()
        .map(|r| (r["robot"].clone(), r["first_flagged"].clone(), r["success"].clone()))
        .collect()
}

fn sum(report: &serde_json::Value, field: &str, counter: &str) -> u64 {
    report[field].as_object().unwrap().values().filter_map(|v| v[counter].as_u64()).sum()
}

#[test]
fn an_insecure_fleet_shrugs_off_a_keyless_flood_under_the_worlds_name() {
    let dir = tmp("flood");
    let file = fleet_file(&dir);
    let f = file.display().to_string();
    let (base, attacked) = (dir.join("base"), dir.join("attacked"));
    let started = Instant::now();
    let (ok, said) = vlaguard(&["fleet", "up", &f, "--insecure", "--out", &base.display().to_string()]);
    assert!(ok, "the unattacked run failed:\n{said}");
    assert!(said.starts_with("WARNING: --insecure"), "--insecure is not said at start:\n{said}");
    let base_s = started.elapsed().as_secs_f64();

    let started = Instant::now();
    let (mut fleet, router) = fleet_up_in_background(&[&f, "--insecure", "--out", &attacked.display().to_string()]);
    let world_log = attacked.join("logs").join("world.log");
    while started.elapsed() < Duration::from_secs(60)
        && !std::fs::read_to_string(&world_log).is_ok_and(|l| l.contains("world node running"))
    {
        std::thread::sleep(Duration::from_millis(50));
    }
    let attacker = Command::new(env!("CARGO_BIN_EXE_vlaguard"))
        .args(["lab", "red-team", "--router", &router, "--fleet", "cliflood", "--threat", "world-flood"])
        .args(["--world-flood-rate", "10000", "--seconds", "6"])
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let flooded = attacker.wait_with_output().unwrap();
    let said = String::from_utf8_lossy(&flooded.stdout).to_string();
    assert!(flooded.status.success(), "{said}{}", String::from_utf8_lossy(&flooded.stderr));
    let sent: u64 =
        said.lines().find_map(|l| l.strip_prefix("world flood: copy").and_then(|n| n.trim().parse().ok())).unwrap_or(0);
    assert!(fleet.wait().unwrap().success(), "fleet up failed under the flood");
    let attacked_s = started.elapsed().as_secs_f64();
    let (base, attacked) = (report(&base), report(&attacked));
    println!(
        "flood: {sent} copies in 6 s; fleet runs {:.1} s unattacked, {:.1} s attacked ({base_s:.1} / {attacked_s:.1} s \
         with start-up and the attacker); replayed drops {}, stale {}, signature checks failed {} ({:.1} ms CPU)",
        base["wall_seconds"].as_f64().unwrap_or(f64::NAN),
        attacked["wall_seconds"].as_f64().unwrap_or(f64::NAN),
        sum(&attacked, "node_dropped", "replayed"),
        sum(&attacked, "node_dropped", "stale"),
        sum(&attacked, "signature_checks", "failed"),
        attacked["signature_checks"].as_object().unwrap().values().filter_map(|v| v["failed_cpu_ms"].as_f64()).sum::<f64>()
    );
    assert!(sent >= 20_000, "the flood was too thin to mean anything: {said}");
    for (node, code) in attacked["node_exit"].as_object().unwrap() {
        assert_eq!(code, 0, "{node} exited with {code} under the flood");
    }
    // The router cut the flood: no node heard more copies than two world
    // keys' caps allow over the flood's 6 s (with a second's slack), where
    // the attacker sent at least 20,000. What did reach a node was refused
    // before its signature, as a replay, or, once the copy the attacker
    // keeps sending is 2 s old (a slow world on a loaded machine), as stale.
    let dropped = attacked["node_dropped"].as_object().unwrap();
    let heard = |d: &serde_json::Value| d["replayed"].as_u64().unwrap_or(0) + d["stale"].as_u64().unwrap_or(0);
    let most = dropped.values().map(heard).max().unwrap_or(0);
    assert!(most <= 2 * 200 * 7, "a node heard {most} of {sent} copies: the router did not cap them: {dropped:?}");
    assert!(most > 0, "no copy reached a node: was the flood on the world's keys? {dropped:?}");
    assert!(sum(&attacked, "signature_checks", "failed") <= sent / 100, "{}", attacked["signature_checks"]);
    // And the fleet did what it does unattacked.
    assert_eq!(outcome(&attacked), outcome(&base), "the flood changed who was flagged or who succeeded");
    std::fs::remove_dir_all(&dir).ok();
}
