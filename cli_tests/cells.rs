//! Fleets of cells end to end: a fleet file's `[[cell]]`s started one at a
//! time or all at once by `vlaguard fleet up`, each its own router and
//! nodes, and cells started apart joined router to router. Its own test
//! binary: two or more meshes at once are the heaviest of these tests, and
//! run beside no other binary's fleets.

use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

#[path = "common/background.rs"]
mod background;
mod common;

use background::fleet_up_in_background;
use common::{fleet_file_with, repo, tmp, vlaguard};

/// A fleet file with cells: every command that starts or serves one cell
/// names it with `--cell` (without one it is refused, naming the cells), and
/// that cell's nodes are configured as their own fleet `<fleet>.<cell>`.
#[test]
fn a_fleet_of_cells_is_started_one_cell_at_a_time() {
    let dir = tmp("cells");
    let file = repo("scenarios/fleet_cells.toml");
    let nodes = dir.join("nodes");
    let n = nodes.display().to_string();
    let (ok, err) = vlaguard(&["fleet", "configs", &file, "--out", &n]);
    assert!(!ok && err.contains("--cell") && err.contains("a, b"), "{err}");
    assert!(!nodes.exists(), "nothing is written for a refused command");
    let (ok, said) = vlaguard(&["fleet", "configs", &file, "--cell", "b", "--out", &n]);
    assert!(ok, "{said}");
    let world = std::fs::read_to_string(nodes.join("world-world.toml")).unwrap();
    assert!(world.contains("fleet = \"cells.b\"") && world.contains("seed = 200"), "{world}");
    // Cell b has two robots and no print.
    assert!(nodes.join("agent-r1.toml").exists() && !nodes.join("agent-r2.toml").exists());
    assert!(!world.contains("[[attacks]]"), "{world}");
    let (ok, err) = vlaguard(&["fleet", "up", &file, "--cell", "c", "--out", &dir.join("up").display().to_string()]);
    assert!(!ok && err.contains("\"c\"") && err.contains("a, b"), "{err}");
    // Commands that run one mesh refuse a fleet of cells, naming them.
    for args in [&["lab", "eval-mesh", "--config", &file][..], &["bench", "mesh", "--config", &file]] {
        let (ok, err) = vlaguard(args);
        assert!(!ok && err.contains("one cell") && err.contains("a, b"), "{args:?}: {err}");
    }
    std::fs::remove_dir_all(&dir).ok();
}

/// `fleet up` on a fleet of cells starts every cell as its own `fleet up
/// --cell` (own router, nodes and report), and ends when all have run.
#[test]
fn fleet_up_starts_every_cell_of_a_fleet_of_cells() {
    let dir = tmp("upcells");
    let out = dir.join("out");
    let file =
        cells_file(&dir, "upcells", 1, 12, 2, "[[cell]]\nname = \"a\"\n[[cell]]\nname = \"b\"\nrobots = 1\nseed = 9\n");
    let (ok, said) = vlaguard(&["fleet", "up", &file.display().to_string(), "--out", &out.display().to_string()]);
    assert!(ok, "fleet up failed:\n{said}");
    for (cell, robots) in [("a", 2), ("b", 1)] {
        let report: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(out.join(cell).join("report.json")).unwrap()).unwrap();
        assert_eq!(report["fleet"], format!("upcells.{cell}"), "{said}");
        assert_eq!((report["robots"].as_u64(), report["episodes"].as_u64()), (Some(robots), Some(1)), "{report}");
        for (node, code) in report["node_exit"].as_object().unwrap() {
            assert_eq!(code, 0, "cell {cell}: {node} exited with {code}");
        }
    }
    // `fleet status OUT` names the cells' own folders.
    let (ok, err) = vlaguard(&["fleet", "status", &out.display().to_string()]);
    assert!(!ok && err.contains("fleet of cells") && err.contains(&cell_dir(&out, "b")), "{err}");
    // --detach starts one cell at a time.
    let (ok, err) = vlaguard(&[
        "fleet",
        "up",
        &file.display().to_string(),
        "--detach",
        "--out",
        &dir.join("d").display().to_string(),
    ]);
    assert!(!ok && err.contains("--cell"), "{err}");
    std::fs::remove_dir_all(&dir).ok();
}

/// Two cells started as their own `fleet up --cell` processes, cell b's
/// router joined to cell a's by its `net.connect`: an attacker on cell a's
/// router records cell b's traffic there (it can only get there over the
/// link) and replays it, and cell b's operator, on the other router, drops
/// the copies; cell a's, whose key space they are not in, sees none.
#[test]
fn cells_started_apart_share_one_mesh_over_their_routers_link() {
    let dir = tmp("joincells");
    let port = std::net::TcpListener::bind("127.0.0.1:0").unwrap().local_addr().unwrap().port();
    let cells = format!(
        "[[cell]]\nname = \"a\"\nnet = {{ listen = [\"tcp/127.0.0.1:{port}\"] }}\n\
         [[cell]]\nname = \"b\"\nseed = 9\nnet = {{ listen = [\"tcp/127.0.0.1:0\"], connect = [\"tcp/127.0.0.1:{port}\"] }}\n"
    );
    let file = cells_file(&dir, "joincells", 3, 60, 1, &cells);
    let up = |cell: &str| {
        // Plain TCP: cells have a CA each, and the red team must reach the router.
        fleet_up_in_background(&[
            &file.display().to_string(),
            "--cell",
            cell,
            "--out",
            &cell_dir(&dir, cell),
            "--insecure",
        ])
    };
    // Over mutual TLS the link needs one CA for both routers, which cells do not share: refused up front.
    let (ok, err) =
        vlaguard(&["fleet", "up", &file.display().to_string(), "--cell", "b", "--out", &cell_dir(&dir, "b")]);
    assert!(!ok && err.contains("net.connect") && err.contains("--insecure"), "{err}");
    let (mut a, router_a) = up("a");
    let (mut b, _) = up("b");
    // The attacker records its first 1.5 s: attack once cell b's world ticks.
    let world_log = dir.join("b").join("logs").join("world.log");
    let started = Instant::now();
    while started.elapsed() < Duration::from_secs(60)
        && !std::fs::read_to_string(&world_log).is_ok_and(|l| l.contains("world node running"))
    {
        std::thread::sleep(Duration::from_millis(100));
    }
    let red_team = ["lab", "red-team", "--router", &router_a, "--fleet", "joincells.b", "--threat", "replay"];
    let (ok, said) = vlaguard(&[&red_team[..], &["--seconds", "3"]].concat());
    assert!(ok, "{said}");
    assert!(
        said.lines().any(|l| l.starts_with("replayed") && !l.ends_with(" 0")),
        "nothing of cell b reached a's router: {said}"
    );
    for (cell, child) in [("a", &mut a), ("b", &mut b)] {
        assert!(child.wait().unwrap().success(), "cell {cell}'s fleet up failed");
    }
    let report = |cell: &str| -> serde_json::Value {
        serde_json::from_str(&std::fs::read_to_string(dir.join(cell).join("report.json")).unwrap()).unwrap()
    };
    let dropped =
        |counts: &serde_json::Value| -> u64 { counts.as_object().unwrap().values().filter_map(|v| v.as_u64()).sum() };
    // Cell b's nodes and operator, on the far router, drop the copies. (The
    // operator alone reads only verdicts, commands and episodes: what the
    // attacker recorded in its first 1.5 s need not hold any, when cell b's
    // consensus is slow to start on a loaded machine.)
    let dropped_in_b = |r: &serde_json::Value| {
        dropped(&r["operator_dropped"]) + r["node_dropped"].as_object().unwrap().values().map(dropped).sum::<u64>()
    };
    let (ra, rb) = (report("a"), report("b"));
    println!("{said}cell a operator drops {}, cell b nodes {}", ra["operator_dropped"], rb["node_dropped"]);
    assert!(dropped_in_b(&rb) > 0, "cell b's nodes saw none of the copies: {}", rb["node_dropped"]);
    assert_eq!(
        dropped(&ra["operator_dropped"]),
        0,
        "cell a's operator took in cell b's traffic: {}",
        ra["operator_dropped"]
    );
    for r in [&ra, &rb] {
        for (node, code) in r["node_exit"].as_object().unwrap() {
            assert_eq!(code, 0, "{}: {node} exited with {code}", r["fleet"]);
        }
    }
    std::fs::remove_dir_all(&dir).ok();
}

/// A fleet file `name` of `robots` robots a cell, three observers and the
/// `[[cell]]` tables `cells`, at `dir/cells.toml`.
fn cells_file(dir: &Path, name: &str, episodes: u32, max_ticks: u64, robots: u32, cells: &str) -> PathBuf {
    fleet_file_with(
        dir,
        "cells.toml",
        name,
        &format!("episodes = {episodes}\nmax_ticks = {max_ticks}"),
        robots,
        false,
        cells,
    )
}

fn cell_dir(out: &Path, cell: &str) -> String {
    out.join(cell).display().to_string()
}
