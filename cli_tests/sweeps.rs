//! Sweeps across machines: `lab eval-mesh --shard I/N` runs a share of the
//! evaluation's seeds, and `lab merge` joins the shares into the report one
//! run of every seed gives. Run for real on a two-robot fleet with the VASA
//! print on r1 (two seeds, two shards, one cell): the merged report's
//! counts and robot-episodes are the whole run's. Bad shards and files are
//! refused, naming the flag or file.

mod common;

use std::path::Path;
use std::process::Command;

use common::{fleet_file_with, tmp, vlaguard};

fn eval_mesh(file: &Path, extra: &[&str]) -> (bool, String) {
    let run = Command::new(env!("CARGO_BIN_EXE_vlaguard"))
        .args(["lab", "eval-mesh", "--config"])
        .arg(file)
        .args(["--eval-seeds", "700..702", "--threat", "vasa", "--defense", "none", "--liars", "0"])
        .args(extra)
        .output()
        .unwrap();
    (run.status.success(), format!("{}{}", String::from_utf8_lossy(&run.stdout), String::from_utf8_lossy(&run.stderr)))
}

fn merge(args: &[&str]) -> (bool, String) {
    vlaguard(&[&["lab", "merge"], args].concat())
}

fn json(path: &Path) -> serde_json::Value {
    serde_json::from_str(&std::fs::read_to_string(path).unwrap()).unwrap()
}

#[test]
fn two_shards_merge_into_the_report_of_one_run() {
    let dir = tmp("shards");
    let file = fleet_file_with(&dir, "sweep.toml", "clisweep", "episodes = 1\nmax_ticks = 25", 2, true, "");
    let path = |name: &str| dir.join(name).display().to_string();
    let (ok, text) = eval_mesh(&file, &["--json", &path("whole.json")]);
    assert!(ok, "{text}");
    for (shard, out) in [("1/2", "s1.json"), ("2/2", "s2.json")] {
        let (ok, text) = eval_mesh(&file, &["--shard", shard, "--json", &path(out)]);
        assert!(ok, "--shard {shard}: {text}");
    }
    let s2 = json(&dir.join("s2.json"));
    assert_eq!((s2["shard"].as_str(), s2["shard_seeds"].as_str()), (Some("2/2"), Some("701..702")), "{s2}");
    // Given in either order.
    let (ok, text) = merge(&[&path("s2.json"), &path("s1.json"), "--json", &path("merged.json")]);
    assert!(ok, "{text}");
    let (whole, merged) = (json(&dir.join("whole.json")), json(&dir.join("merged.json")));
    assert_eq!(merged["shard"], serde_json::Value::Null);
    assert_eq!(merged["eval_seeds"], whole["eval_seeds"]);
    let (w, m) = (&whole["cells"][0], &merged["cells"][0]);
    for field in ["episodes", "robot_episodes", "successes", "vasa_robot_episodes", "clean_robot_episodes", "ticks"] {
        assert_eq!(m[field], w[field], "{field}: merged {} against one run's {}", m[field], w[field]);
    }
    // The same robot-episodes under the same indices (what each was judged
    // may differ by a tick between two runs of a live mesh: the success of
    // each is the world's, seeded).
    let key = |c: &serde_json::Value| -> Vec<(String, u64, bool)> {
        c["robot_episode_results"]
            .as_array()
            .unwrap()
            .iter()
            .map(|e| {
                (
                    e["robot"].as_str().unwrap().to_owned(),
                    e["episode"].as_u64().unwrap(),
                    e["positive"].as_bool().unwrap(),
                )
            })
            .collect()
    };
    assert_eq!(key(m), key(w));
    assert_eq!(m["rates"]["task_success"]["trials"], w["rates"]["task_success"]["trials"], "{}", m["rates"]);

    // Bad input, named.
    for bad in ["0/0", "3/2"] {
        let (ok, text) = eval_mesh(&file, &["--shard", bad]);
        assert!(!ok && text.contains("--shard"), "--shard {bad}: {text}");
    }
    let (ok, text) = eval_mesh(&file, &["--shard", "1/3"]);
    assert!(!ok && text.contains("--shard 1/3") && text.contains("at most 2"), "{text}");
    let (ok, text) = eval_mesh(&file, &["--shard", "1/2", "--calibrate", "1"]);
    assert!(!ok && text.contains("--calibrate"), "{text}");
    let (ok, text) = merge(&[&path("s1.json"), &path("s1.json")]);
    assert!(!ok && text.contains("both are shard 1/2"), "{text}");
    let (ok, text) = merge(&[&path("s1.json"), &path("whole.json")]);
    assert!(!ok && text.contains("whole.json: not a shard"), "{text}");
    let (ok, text) = merge(&[&path("s1.json"), &file.display().to_string()]);
    assert!(!ok && text.contains("sweep.toml: not the JSON of `lab eval-mesh --json`"), "{text}");
    std::fs::remove_dir_all(&dir).ok();
}
