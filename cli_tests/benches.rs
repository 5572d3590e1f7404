//! The benchmarks end to end: `bench mesh` (a real fleet per size beside
//! raw Zenoh pings) and `world bench` (the cell culled and not, alternated),
//! each printing its own figures and CPU account. The tests check what the
//! reports hold, never how fast anything ran.

mod common;

use std::process::Command;

use common::tmp;

/// `bench mesh` runs a real fleet per size and raw Zenoh pings in the same
/// run (for correctness only: the figures are the bench's to print, not a
/// test's to time): every size reports intent-to-verdict latencies matched
/// to verdicts, round trips, and a tick budget by stage.
#[test]
fn bench_mesh_reports_latency_against_raw_zenoh_per_fleet_size() {
    let dir = tmp("benchmesh");
    let json = dir.join("bench.json");
    let run = Command::new(env!("CARGO_BIN_EXE_vlaguard"))
        .args(["bench", "mesh", "--robots", "1,2", "--ticks", "12", "--json"])
        .arg(&json)
        .output()
        .unwrap();
    assert!(run.status.success(), "{}", String::from_utf8_lossy(&run.stderr));
    let report: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
    let sizes = report["sizes"].as_array().unwrap();
    assert_eq!(sizes.iter().map(|s| s["robots"].as_u64().unwrap()).collect::<Vec<_>>(), [1, 2]);
    // The most robots that held the control rate, from the sizes' own rates.
    let held = sizes.iter().filter(|s| s["ticks_per_s"].as_f64().unwrap() >= 10.0).map(|s| s["robots"].as_u64());
    assert_eq!(report["holds_at_control_rate"].as_u64(), held.max().flatten(), "{report}");
    for s in sizes {
        let robots = s["robots"].as_u64().unwrap();
        let matched = s["intent_to_verdict_ms"]["n"].as_u64().unwrap();
        assert!(matched >= robots * 5, "{robots} robots: {matched} intents matched to verdicts: {s}");
        assert!(s["zenoh_round_trip_ms"]["n"].as_u64().unwrap() >= 100, "{s}");
        for k in ["ratio_p50", "ratio_p99", "ticks_per_s"] {
            assert!(s[k].as_f64().is_some_and(|x| x.is_finite() && x > 0.0), "{k}: {s}");
        }
        for stage in ["render", "physics", "policy_per_agent", "fusion_and_checks_per_robot", "signing"] {
            assert!(s["tick_ms"][stage].as_f64().is_some_and(|x| x > 0.0), "{stage}: {s}");
        }
        // The OS's CPU account: the world and the agents are seen working
        // in their own threads, and the fleet cannot run more than its cores.
        let cpu = &s["cpu"];
        let group = |g: &str| cpu["by_group_ms"][g].as_f64().unwrap_or(0.0);
        assert!(group("agents") > 0.0 && group("world (physics, publish)") + group("render (llvmpipe)") > 0.0, "{cpu}");
        let share = cpu["share_of_limit"].as_f64().unwrap();
        assert!(cpu["total_ms"].as_f64().unwrap() > 0.0 && share > 0.0 && share <= 1.2, "{cpu}");
    }
    // Split into cells: each cell's intents are matched to its own verdicts
    // (the cells share robot ids, not key spaces).
    let run = Command::new(env!("CARGO_BIN_EXE_vlaguard"))
        .args(["bench", "mesh", "--robots", "2", "--cells", "2", "--ticks", "12", "--json"])
        .arg(&json)
        .output()
        .unwrap();
    assert!(run.status.success(), "{}", String::from_utf8_lossy(&run.stderr));
    let report: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
    let s = &report["sizes"][0];
    assert_eq!((s["robots"].as_u64(), s["cells"].as_u64()), (Some(2), Some(2)), "{s}");
    let matched = s["intent_to_verdict_ms"]["n"].as_u64().unwrap();
    assert!(matched >= 10, "{matched} intents matched to verdicts over two cells: {s}");
    assert!(s["ticks_per_s"].as_f64().is_some_and(|x| x.is_finite() && x > 0.0), "{s}");
    let refused = Command::new(env!("CARGO_BIN_EXE_vlaguard"))
        .args(["bench", "mesh", "--robots", "3", "--cells", "2"])
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&refused.stderr);
    assert!(!refused.status.success() && err.contains("split evenly"), "{err}");
    let refused =
        Command::new(env!("CARGO_BIN_EXE_vlaguard")).args(["bench", "mesh", "--robots", "0"]).output().unwrap();
    let err = String::from_utf8_lossy(&refused.stderr);
    assert!(!refused.status.success() && err.contains("--robots"), "{err}");
    // A mask is believed only where verifiers re-run the policy: no arm without them.
    let refused = Command::new(env!("CARGO_BIN_EXE_vlaguard"))
        .args(["bench", "mesh", "--robots", "2", "--without-verifiers", "--defense", "mask"])
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&refused.stderr);
    assert!(
        !refused.status.success() && err.contains("--without-verifiers") && err.contains("--defense mask"),
        "{err}"
    );
    // A size one cell cannot hold is refused before any size runs.
    let refused = Command::new(env!("CARGO_BIN_EXE_vlaguard"))
        .args(["bench", "mesh", "--robots", "2,16", "--json"])
        .arg(dir.join("never.json"))
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&refused.stderr);
    assert!(!refused.status.success() && err.contains("--robots 16") && err.contains("1 to 8"), "{err}");
    assert!(!dir.join("never.json").exists());
    std::fs::remove_dir_all(&dir).ok();
}

/// `world bench` times every size twice, the cameras as shipped and, right
/// before, not culling (the baseline of the same run), and reports each
/// run's CPU from the OS; a shipped cell of 4 robots or more draws fewer
/// geoms than the baseline.
#[test]
fn world_bench_times_each_size_as_shipped_against_unculled_with_its_cpu() {
    let dir = tmp("worldbench");
    let json = dir.join("world.json");
    let run = Command::new(env!("CARGO_BIN_EXE_vlaguard"))
        .args(["world", "bench", "--ticks", "2", "--pairs", "1", "--json"])
        .arg(&json)
        .output()
        .unwrap();
    let out = String::from_utf8_lossy(&run.stdout);
    assert!(run.status.success(), "{}", String::from_utf8_lossy(&run.stderr));
    assert!(out.contains("over-still / off") && out.contains("8 robots: frame ms x"), "{out}");
    let sizes: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
    let sizes = sizes.as_array().unwrap();
    assert_eq!(sizes.iter().map(|s| s["robots"].as_u64().unwrap()).collect::<Vec<_>>(), [1, 2, 4, 8]);
    for s in sizes {
        let (u, c) = (&s["baseline"][0], &s["shipped"][0]);
        assert_eq!(
            (u["bench"]["culling"].as_str(), c["bench"]["culling"].as_str()),
            (Some("off"), Some("over-still")),
            "{s}"
        );
        let geoms = |r: &serde_json::Value| r["bench"]["render_split_ms"]["geoms"].as_u64().unwrap();
        // One robot's camera sees its whole cell; from 4 robots on, a robot camera sees a part.
        let robots = s["robots"].as_u64().unwrap();
        assert!(geoms(c) <= geoms(u) && (robots < 4 || geoms(c) < geoms(u)), "{s}");
        for r in [u, c] {
            assert!(r["cpu"]["total_ms"].as_f64().is_some_and(|x| x > 0.0), "{r}");
            assert!(r["cpu"]["limit_ticks_per_s"].as_f64().is_some_and(|x| x > 0.0), "{r}");
        }
        assert!(s["frame_ratio"].as_f64().is_some_and(|x| x.is_finite() && x > 0.0), "{s}");
    }
    let refused =
        Command::new(env!("CARGO_BIN_EXE_vlaguard")).args(["world", "bench", "--pairs", "0"]).output().unwrap();
    let err = String::from_utf8_lossy(&refused.stderr);
    assert!(!refused.status.success() && err.contains("--pairs"), "{err}");
    let refused =
        Command::new(env!("CARGO_BIN_EXE_vlaguard")).args(["world", "bench", "--baseline", "none"]).output().unwrap();
    let err = String::from_utf8_lossy(&refused.stderr);
    assert!(!refused.status.success() && err.contains("--baseline"), "{err}");
    std::fs::remove_dir_all(&dir).ok();
}
