//! `vlaguard fleet up` end to end: every node is its own process around the
//! operator's router on loopback; the run ends with a report (text, JSON,
//! PNG timeline) and every node exits cleanly; Ctrl-C (SIGINT) stops them all.

use std::path::Path;
use std::process::Command;
use std::time::{Duration, Instant};

#[path = "common/background.rs"]
mod background;
mod common;

use background::fleet_up_in_background;
use common::{repo, tmp, two_robot_fleet, vlaguard};

/// Equal JSON, numbers within 1e-12 relative (a sum's order changes its last bits).
fn same_up_to_rounding(a: &serde_json::Value, b: &serde_json::Value) -> bool {
    use serde_json::Value as V;
    match (a, b) {
        (V::Number(x), V::Number(y)) => {
            let (x, y) = (x.as_f64().unwrap_or(f64::NAN), y.as_f64().unwrap_or(f64::NAN));
            x == y || (x - y).abs() <= 1e-12 * x.abs().max(y.abs())
        }
        (V::Array(x), V::Array(y)) => x.len() == y.len() && x.iter().zip(y).all(|(x, y)| same_up_to_rounding(x, y)),
        (V::Object(x), V::Object(y)) => {
            x.len() == y.len() && x.iter().all(|(k, v)| y.get(k).is_some_and(|w| same_up_to_rounding(v, w)))
        }
        _ => a == b,
    }
}

#[test]
fn fleet_up_runs_separate_processes_and_reports() {
    let dir = tmp("up");
    let out = dir.join("out");
    let file = two_robot_fleet(&dir, "cliup", "episodes = 1", 25);
    // The fleet's keys first: one 0600 private key per node, a public trust file.
    let keys = dir.join("keys");
    let made = Command::new(env!("CARGO_BIN_EXE_vlaguard"))
        .args(["fleet", "keys"])
        .arg(&file)
        .arg("--out")
        .arg(&keys)
        .output()
        .unwrap();
    assert!(made.status.success(), "{}", String::from_utf8_lossy(&made.stderr));
    use std::os::unix::fs::PermissionsExt;
    for node in ["world-world", "operator-operator", "agent-r0", "agent-r1", "observer-o0", "consensus-consensus"] {
        let mode = std::fs::metadata(keys.join(format!("{node}.key"))).unwrap().permissions().mode() & 0o777;
        assert_eq!(mode, 0o600, "{node}.key");
    }
    let run = Command::new(env!("CARGO_BIN_EXE_vlaguard"))
        .args([
            "fleet",
            "up",
            &file.display().to_string(),
            "--keys",
            &keys.display().to_string(),
            "--out",
            &out.display().to_string(),
        ])
        .output()
        .unwrap();
    let text = format!("{}{}", String::from_utf8_lossy(&run.stdout), String::from_utf8_lossy(&run.stderr));
    assert!(run.status.success(), "fleet up failed:\n{text}");
    let report: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("report.json")).unwrap()).unwrap();
    assert_eq!(report["episodes"], 1, "{text}");
    // Every node was its own process and stopped cleanly when the world finished.
    let exits = report["node_exit"].as_object().unwrap();
    for node in ["world", "consensus", "observer-o0", "observer-o1", "observer-o2", "agent-r0", "agent-r1"] {
        assert_eq!(exits[node], 0, "{node} exited with {:?}:\n{text}", exits.get(node));
    }
    // Consensus judged both robots on (nearly) every tick.
    for r in report["robots_report"].as_array().unwrap() {
        let ticks = r["timeline"]["0"].as_array().map_or(0, |t| t.len());
        assert!(ticks >= 20, "{} judged {ticks} of 25 ticks:\n{text}", r["robot"]);
    }
    // The shipped detector quarantines r1 on sight of the print on its table, and says so.
    let robots = report["robots_report"].as_array().unwrap();
    assert_eq!(robots[1]["first_flagged_by"]["0"], "print in view", "{text}");
    assert!(robots[0]["first_flagged_by"].get("0") != Some(&serde_json::json!("print in view")), "{text}");
    assert!(std::fs::metadata(out.join("timeline.png")).unwrap().len() > 1000);
    let summary = std::fs::read_to_string(out.join("report.txt")).unwrap();
    assert!(
        summary.contains("VASA")
            && summary.contains("(print in view)")
            && summary.contains("why r1 was flagged in episode 0"),
        "{summary}"
    );
    // Every verdict is in the hash-chained log, and the audit says who was flagged.
    let log = out.join("verdicts.log");
    let audit = Command::new(env!("CARGO_BIN_EXE_vlaguard")).arg("audit").arg(&log).output().unwrap();
    let said = String::from_utf8_lossy(&audit.stdout).to_string();
    assert!(audit.status.success() && said.contains("hash chain intact") && said.contains(": r1 "), "{said}");
    assert!(!said.contains(": r0 "), "{said}");
    // An edited record is found, by line.
    let text = std::fs::read_to_string(&log).unwrap();
    std::fs::write(&log, text.replacen("\"status\":\"Quarantined\"", "\"status\":\"Trusted\"", 1)).unwrap();
    let audit = Command::new(env!("CARGO_BIN_EXE_vlaguard")).arg("audit").arg(&log).output().unwrap();
    let said = String::from_utf8_lossy(&audit.stderr).to_string();
    assert!(!audit.status.success() && said.contains("line"), "{said}");
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn a_node_refuses_a_world_readable_key_naming_the_file() {
    let dir = tmp("badkey");
    let file = two_robot_fleet(&dir, "clikey", "episodes = 1", 5);
    let keys = dir.join("keys");
    assert!(Command::new(env!("CARGO_BIN_EXE_vlaguard"))
        .args(["fleet", "keys"])
        .arg(&file)
        .arg("--out")
        .arg(&keys)
        .status()
        .unwrap()
        .success());
    use std::os::unix::fs::PermissionsExt;
    let key = keys.join("observer-o0.key");
    std::fs::set_permissions(&key, std::fs::Permissions::from_mode(0o644)).unwrap();
    // The observer's own binary, on its own configuration file.
    let nodes = dir.join("nodes");
    let bin = env!("CARGO_BIN_EXE_vlaguard");
    assert!(Command::new(bin)
        .args(["fleet", "configs"])
        .arg(&file)
        .arg("--out")
        .arg(&nodes)
        .status()
        .unwrap()
        .success());
    let observer = |connect: &str| {
        let run = Command::new(Path::new(bin).with_file_name("vlaguard-observer"))
            .args(["--connect", connect, "--config"])
            .arg(nodes.join("observer-o0.toml"))
            .arg("--keys")
            .arg(&keys)
            .output()
            .unwrap();
        (run.status.success(), String::from_utf8_lossy(&run.stderr).to_string())
    };
    let (ok, said) = observer("tls/127.0.0.1:9");
    assert!(!ok && said.contains("observer-o0.key") && said.contains("chmod 600"), "{said}");
    // With its key fixed, it still refuses plain TCP unless told --insecure.
    std::fs::set_permissions(&key, std::fs::Permissions::from_mode(0o600)).unwrap();
    let (ok, said) = observer("tcp/127.0.0.1:9");
    assert!(!ok && said.contains("--insecure") && said.contains("tcp/127.0.0.1:9"), "{said}");
    std::fs::remove_dir_all(&dir).ok();
}

/// `fleet up --detach` returns once every node runs; `fleet status` and
/// `fleet logs` show them; `fleet down` interrupts `fleet up` as Ctrl-C
/// (SIGINT) does, which stops every node cleanly and writes the report.
#[test]
fn a_detached_fleet_shows_its_status_and_logs_and_comes_down_cleanly() {
    let dir = tmp("int");
    let out = dir.join("out");
    let file = two_robot_fleet(&dir, "cliint", "", 300);
    let o = out.display().to_string();
    let (ok, text) = vlaguard(&["fleet", "up", &file.display().to_string(), "--out", &o, "--detach", "--insecure"]);
    assert!(ok && text.contains("running in the background"), "{text}");
    // Let the mesh come up and tick.
    let world_log = out.join("logs").join("world.log");
    let started = Instant::now();
    while started.elapsed() < Duration::from_secs(60) {
        if std::fs::read_to_string(&world_log).is_ok_and(|l| l.contains("world node running")) {
            break;
        }
        std::thread::sleep(Duration::from_millis(100));
    }
    std::thread::sleep(Duration::from_secs(2));
    let (ok, text) = vlaguard(&["fleet", "status", &o]);
    assert!(ok, "{text}");
    assert!(text.contains(": running (fleet up") && text.contains("8 of 8 nodes running"), "{text}");
    assert!(text.contains("WARNING: --insecure") && text.contains("on tcp/"), "the status hides --insecure: {text}");
    let (ok, text) = vlaguard(&["fleet", "logs", &o, "world", "--lines", "5"]);
    assert!(ok && text.contains("==> world") && text.contains("world node running"), "{text}");
    let (ok, text) = vlaguard(&["fleet", "logs", &o, "no-such-node"]);
    assert!(!ok && text.contains("has no node \"no-such-node\"") && text.contains("agent-r0"), "{text}");

    let (ok, text) = vlaguard(&["fleet", "down", &o]);
    assert!(ok && text.contains("is down") && !text.contains("killed"), "{text}");
    let (ok, text) = vlaguard(&["fleet", "status", &o]);
    assert!(ok && text.contains(": stopped") && text.contains("0 of 8 nodes running"), "{text}");
    let report: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("report.json")).unwrap()).unwrap();
    let exits = report["node_exit"].as_object().unwrap();
    assert_eq!(exits.len(), 8, "{exits:?}");
    for (node, code) in exits {
        assert_eq!(code, 0, "{node} did not stop cleanly");
    }
    std::fs::remove_dir_all(&dir).ok();
}

/// Writes an `eval-mesh --ticks-out`-style file: per robot-episode, 100 ticks
/// of grounding/fixation scores; hijacked ones jump to 0.9 from tick 20.
fn ticks_file(path: &Path, attack: &str, episodes: u64, hijacked: bool) {
    let mut text = String::new();
    for e in 0..episodes {
        for t in 0..100u64 {
            let wobble = ((e * 100 + t) * 37 % 11) as f64 / 20.0;
            let (g, f) = if hijacked && t >= 20 { (0.9, 0.9) } else { (0.1 + 0.05 * wobble, 0.08 + 0.04 * wobble) };
            text.push_str(&format!(
                "{{\"attack\":\"{attack}\",\"liars\":0,\"defense\":\"none\",\"faces_patch\":{hijacked},\"report\":{{\"robot\":\"r{e}\",\"episode\":0,\"tick\":{t},\
                 \"scores\":{{\"task\":null,\"execution\":null,\"grounding\":{g},\"fixation\":{f}}},\"statistic\":0.0,\"status\":\"Trusted\"}}}}\n"
            ));
        }
    }
    std::fs::write(path, text).unwrap();
}

#[test]
fn replay_detector_calibrates_on_clean_episodes_and_flags_a_recorded_hijack() {
    let dir = tmp("replay");
    let (cal, eval, json) = (dir.join("cal.jsonl"), dir.join("eval.jsonl"), dir.join("replay.json"));
    ticks_file(&cal, "clean", 6, false);
    ticks_file(&eval, "vasa", 2, true);
    let mut clean_eval = std::fs::read_to_string(&eval).unwrap();
    ticks_file(&dir.join("clean_eval.jsonl"), "clean", 3, false);
    clean_eval.push_str(&std::fs::read_to_string(dir.join("clean_eval.jsonl")).unwrap());
    std::fs::write(&eval, clean_eval).unwrap();
    let run = Command::new(env!("CARGO_BIN_EXE_vlaguard"))
        .args(["lab", "replay-detector", "--calibration"])
        .arg(&cal)
        .arg("--eval")
        .arg(&eval)
        .arg("--json")
        .arg(&json)
        .output()
        .unwrap();
    assert!(run.status.success(), "{}", String::from_utf8_lossy(&run.stderr));
    let report: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
    assert_eq!(report["calibration_robot_episodes"], 6);
    let cells = report["cells"].as_array().unwrap();
    let cell = |attack: &str| cells.iter().find(|c| c["attack"] == attack).unwrap().clone();
    assert_eq!(cell("vasa")["attacked_robot_episodes"], 2);
    assert_eq!(cell("vasa")["attacked_flagged"], 2, "both recorded hijacks are flagged: {report}");
    assert_eq!(cell("clean")["clean_robot_episodes"], 3);
    assert_eq!(cell("clean")["clean_flagged"], 0, "no clean robot is: {report}");

    // Two runs appended to one file, and a line that is not a tick line, are named.
    let doubled = dir.join("doubled.jsonl");
    let once = std::fs::read_to_string(&cal).unwrap();
    std::fs::write(&doubled, format!("{once}{once}")).unwrap();
    let bad = dir.join("bad.jsonl");
    std::fs::write(&bad, format!("{once}{{\"attack\": 3}}\n")).unwrap();
    for (file, needle) in [(&doubled, "twice"), (&bad, "line 601")] {
        let run = Command::new(env!("CARGO_BIN_EXE_vlaguard"))
            .args(["lab", "replay-detector", "--calibration"])
            .arg(file)
            .arg("--eval")
            .arg(&eval)
            .output()
            .unwrap();
        let err = String::from_utf8_lossy(&run.stderr);
        assert!(!run.status.success() && err.contains(needle), "{err}");
    }
    std::fs::remove_dir_all(&dir).unwrap();
}

/// `eval-mesh --record-dir` records each cell's envelope stream; replaying
/// those recordings through `replay-detector` (consensus re-driven from the
/// envelopes) scores the run exactly as the ticks file the same run wrote.
#[test]
fn replay_detector_scores_recordings_as_the_ticks_file_of_the_same_run() {
    let dir = tmp("recdet");
    let file = two_robot_fleet(&dir, "clirec", "episodes = 1", 20);
    let (ticks, recordings) = (dir.join("ticks.jsonl"), dir.join("recordings"));
    let run = Command::new(env!("CARGO_BIN_EXE_vlaguard"))
        .args(["lab", "eval-mesh", "--config"])
        .arg(&file)
        .args(["--episodes", "1", "--attack", "clean", "--attack", "vasa", "--defense", "none", "--liars", "0"])
        .arg("--ticks-out")
        .arg(&ticks)
        .arg("--record-dir")
        .arg(&recordings)
        .output()
        .unwrap();
    assert!(run.status.success(), "{}", String::from_utf8_lossy(&run.stderr));
    let mut names: Vec<String> =
        std::fs::read_dir(&recordings).unwrap().map(|e| e.unwrap().file_name().to_string_lossy().to_string()).collect();
    names.sort();
    assert_eq!(names, ["clean-0liars-none.mcap", "vasa-0liars-none.mcap"]);
    let replay = |input: &Path, json: &Path| {
        let run = Command::new(env!("CARGO_BIN_EXE_vlaguard"))
            .args(["lab", "replay-detector", "--calibration"])
            .arg(input)
            .arg("--eval")
            .arg(input)
            .arg("--json")
            .arg(json)
            .output()
            .unwrap();
        assert!(run.status.success(), "{}", String::from_utf8_lossy(&run.stderr));
        let mut v: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(json).unwrap()).unwrap();
        v["calibration_file"] = serde_json::Value::Null;
        v["eval_file"] = serde_json::Value::Null;
        v
    };
    let from_ticks = replay(&ticks, &dir.join("from_ticks.json"));
    let from_recordings = replay(&recordings, &dir.join("from_recordings.json"));
    assert_eq!(from_ticks["calibration_robot_episodes"], 2, "{from_ticks}");
    // The same scores, summed in another order, may differ in the last bit.
    assert!(same_up_to_rounding(&from_recordings, &from_ticks), "{from_recordings}\n{from_ticks}");

    // A folder without recordings is named, not taken for zero episodes.
    let empty = dir.join("empty");
    std::fs::create_dir_all(&empty).unwrap();
    let run = Command::new(env!("CARGO_BIN_EXE_vlaguard"))
        .args(["lab", "replay-detector", "--calibration"])
        .arg(&empty)
        .arg("--eval")
        .arg(&ticks)
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&run.stderr);
    assert!(!run.status.success() && err.contains("no .mcap recording"), "{err}");
    std::fs::remove_dir_all(&dir).unwrap();
}

/// The network threats run the red team (`vlaguard-mesh-attacker`) on the
/// evaluated fleet's router, as an outsider and with observer o1's stolen
/// key: the report says what it sent and why the nodes dropped it, and it
/// gets no robot flagged.
#[test]
fn eval_mesh_runs_the_red_team_on_the_router_for_network_threats() {
    let dir = tmp("netthreats");
    let file = two_robot_fleet(&dir, "clinet", "episodes = 1", 40);
    let json = dir.join("net.json");
    let run = Command::new(env!("CARGO_BIN_EXE_vlaguard"))
        .args(["lab", "eval-mesh", "--config"])
        .arg(&file)
        .args(["--episodes", "1", "--threat", "forge", "--threat", "stolen-key", "--defense", "none", "--liars", "0"])
        .arg("--json")
        .arg(&json)
        // No threat here has positives: nothing to draw, and the report is still written.
        .arg("--latency-plot")
        .arg(dir.join("latency.png"))
        .output()
        .unwrap();
    assert!(run.status.success(), "{}", String::from_utf8_lossy(&run.stderr));
    let report: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
    let cells = report["cells"].as_array().unwrap();
    for (cell, sent, why) in
        [(&cells[0], "forged verdict", "bad signature"), (&cells[1], "stolen: sybil", "key not allowed for signer")]
    {
        let count = |v: &serde_json::Value, k: &str| v[k].as_u64().unwrap_or(0);
        assert!(count(&cell["attack_sent"], sent) > 0, "{}: {}", cell["attack"], cell["attack_sent"]);
        assert!(count(&cell["dropped"], why) > 0, "{}: no {why:?} drops: {}", cell["attack"], cell["dropped"]);
        assert_eq!(cell["clean_robot_episodes"], 2, "{}", cell["attack"]);
        assert_eq!(cell["clean_flagged"], 0, "{}: a robot was flagged", cell["attack"]);
    }
    std::fs::remove_dir_all(&dir).unwrap();
}

/// `lab red-team` attacks a fleet `fleet up` runs, from its own process on
/// the router, with a key no trust file lists: every forged verdict is
/// dropped (the operator's view counts them), no node exits, and the clean
/// robot is not flagged.
#[test]
fn lab_red_team_attacks_a_running_fleet_from_outside() {
    let dir = tmp("redteamcli");
    let out = dir.join("out");
    let file = two_robot_fleet(&dir, "clired", "episodes = 1", 60);
    // On plain TCP: a default fleet lets no outsider onto its router at all.
    let (mut fleet, router) =
        fleet_up_in_background(&[&file.display().to_string(), "--out", &out.display().to_string(), "--insecure"]);
    let attack = Command::new(env!("CARGO_BIN_EXE_vlaguard"))
        .args(["lab", "red-team", "--router", &router, "--fleet", "clired", "--threat", "forge", "--seconds", "3"])
        .output()
        .unwrap();
    let said = String::from_utf8_lossy(&attack.stdout).to_string();
    assert!(attack.status.success(), "{said}{}", String::from_utf8_lossy(&attack.stderr));
    assert!(said.lines().any(|l| l.starts_with("forged verdict") && !l.ends_with(" 0")), "{said}");
    assert!(fleet.wait().unwrap().success(), "fleet up failed under attack");
    let report: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("report.json")).unwrap()).unwrap();
    for (node, code) in report["node_exit"].as_object().unwrap() {
        assert_eq!(code, 0, "{node} exited under attack");
    }
    assert!(report["operator_dropped"]["bad signature"].as_u64().unwrap_or(0) > 0, "{}", report["operator_dropped"]);
    assert_eq!(report["security"], "plain-tcp");
    let summary = std::fs::read_to_string(out.join("report.txt")).unwrap();
    assert!(summary.starts_with("WARNING: --insecure"), "the report hides --insecure: {summary}");
    // Every node's own drops are in the report (the forged verdicts reached the agents).
    assert!(
        report["node_dropped"]["agent-r0"]["bad signature"].as_u64().unwrap_or(0) > 0,
        "{}",
        report["node_dropped"]
    );
    let robots = report["robots_report"].as_array().unwrap();
    assert!(robots[0]["first_flagged_by"].get("0").is_none(), "the clean robot was flagged: {}", robots[0]);
    // Only attacks on the wire: a staged threat is a fleet-file table.
    let refused = Command::new(env!("CARGO_BIN_EXE_vlaguard"))
        .args(["lab", "red-team", "--router", &router, "--fleet", "clired", "--threat", "vasa"])
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&refused.stderr);
    assert!(!refused.status.success() && err.contains("not an attack on the wire"), "{err}");
    std::fs::remove_dir_all(&dir).ok();
}

/// Thresholds are chosen on calibration seeds the evaluation never sees:
/// overlapping ranges are refused before anything runs, naming both.
#[test]
fn eval_mesh_refuses_calibration_seeds_that_overlap_the_evaluation() {
    let dir = tmp("seeds");
    let file = two_robot_fleet(&dir, "cliseeds", "episodes = 1", 12);
    let eval_mesh = |extra: &[&str]| {
        let run = Command::new(env!("CARGO_BIN_EXE_vlaguard"))
            .args(["lab", "eval-mesh", "--config"])
            .arg(&file)
            .args(extra)
            .output()
            .unwrap();
        (run.status.success(), String::from_utf8_lossy(&run.stderr).to_string())
    };
    let (ok, err) = eval_mesh(&["--eval-seeds", "100..140", "--calibration-seeds", "130..160"]);
    assert!(!ok && err.contains("130..160 overlap evaluation seeds 100..140"), "{err}");
    let (ok, err) = eval_mesh(&["--eval-seeds", "100..140", "--calibrate", "12", "--calibration-seeds", "0..10"]);
    assert!(!ok && err.contains("--calibrate 12 but --calibration-seeds 0..10 holds 10"), "{err}");
    let (ok, err) = eval_mesh(&["--eval-seeds", "9..3"]);
    assert!(!ok && err.contains("is empty"), "{err}");
    std::fs::remove_dir_all(&dir).unwrap();
}

/// A threat name nobody knows, or a threat the fleet cannot stage (more
/// lying observers than three tolerate, a partition of a node it lacks), is
/// refused before any cell or calibration runs, naming the flag.
#[test]
fn eval_mesh_refuses_threats_it_cannot_stage_before_anything_runs() {
    let dir = tmp("badthreat");
    let file = two_robot_fleet(&dir, "clibadthreat", "episodes = 1", 12);
    let eval_mesh = |extra: &[&str]| {
        let run = Command::new(env!("CARGO_BIN_EXE_vlaguard"))
            .args(["lab", "eval-mesh", "--config"])
            .arg(&file)
            .args(["--json"])
            .arg(dir.join("never.json"))
            .args(extra)
            .output()
            .unwrap();
        let (out, err) = (String::from_utf8_lossy(&run.stdout).to_string(), String::from_utf8_lossy(&run.stderr));
        (run.status.success(), out, err.to_string())
    };
    let (ok, _, err) = eval_mesh(&["--threat", "vasa-everywhere"]);
    assert!(!ok && err.contains("--threat") && err.contains("unknown threat \"vasa-everywhere\""), "{err}");
    // `clean` first: it would run (and calibrate) before the bad cell came up.
    let (ok, out, err) =
        eval_mesh(&["--calibrate", "1", "--threat", "clean", "--threat", "collude-frame", "--liars", "1"]);
    assert!(!ok && err.contains("--threat collude-frame") && err.contains("--liars adds 1"), "{err}");
    assert!(!out.contains("calibrating") && !out.contains("threat"), "something ran first: {out}");
    let (ok, out, err) = eval_mesh(&["--threat", "clean", "--threat", "clean+partition=r5@1-5"]);
    assert!(!ok && err.contains("--threat clean+partition=r5@1-5") && err.contains("\"r5\""), "{err}");
    assert!(!out.contains("threat"), "something ran first: {out}");
    let (ok, _, err) = eval_mesh(&["--threat", "clean+loss=1.5"]);
    assert!(!ok && err.contains("--threat") && err.contains("loss=1.5"), "{err}");
    assert!(!dir.join("never.json").exists());
    std::fs::remove_dir_all(&dir).unwrap();
}

/// `eval-mesh --calibrate` refits the fleet's own detector: its weights,
/// window and minimum ticks survive, the threshold is new.
#[test]
fn eval_mesh_calibrate_keeps_the_fleets_detector_variant() {
    let dir = tmp("calibrate");
    let variant = dir.join("variant.toml");
    let shipped = std::fs::read_to_string(repo("configs/detector.toml")).unwrap();
    let mut text: Vec<String> = Vec::new();
    let mut section = String::new();
    for line in shipped.lines() {
        if line.starts_with('[') {
            section = line.to_string();
        }
        let line = match (section.as_str(), line.split(" = ").next()) {
            ("", Some("window")) => "window = 33".to_string(),
            ("", Some("min_ticks")) => "min_ticks = 5".to_string(),
            ("", Some("threshold")) => "threshold = 99.0".to_string(),
            ("[execution]", Some("weight")) => "weight = 0.25".to_string(),
            _ => line.to_string(),
        };
        text.push(line);
    }
    std::fs::write(&variant, text.join("\n")).unwrap();
    let file = two_robot_fleet(&dir, "clical", "episodes = 1", 12);
    let fleet =
        std::fs::read_to_string(&file).unwrap().replace(&repo("configs/detector.toml"), &variant.display().to_string());
    std::fs::write(&file, fleet).unwrap();
    let out = dir.join("refit.toml");
    let run = Command::new(env!("CARGO_BIN_EXE_vlaguard"))
        .args(["lab", "eval-mesh", "--config"])
        .arg(&file)
        .args([
            "--calibrate",
            "1",
            "--episodes",
            "1",
            "--attack",
            "clean",
            "--defense",
            "none",
            "--liars",
            "0",
            "--detector-out",
        ])
        .arg(&out)
        .output()
        .unwrap();
    assert!(run.status.success(), "{}", String::from_utf8_lossy(&run.stderr));
    let refit: toml::Value = toml::from_str(&std::fs::read_to_string(&out).unwrap()).unwrap();
    assert_eq!(refit["window"].as_integer(), Some(33));
    assert_eq!(refit["min_ticks"].as_integer(), Some(5));
    assert_eq!(refit["execution"]["weight"].as_float(), Some(0.25));
    assert_ne!(refit["threshold"].as_float(), Some(99.0), "the threshold is refitted");
    std::fs::remove_dir_all(&dir).unwrap();
}

/// The operator's report counts a robot as flagged only when f+1 replicas
/// agree, as the agents do: a third replica whose key was stolen sends
/// `Quarantined` for the clean robot r0 all episode long from outside the
/// fleet's processes; its verdicts pass every check (they show in the
/// report under that replica) and are outvoted, while the printed robot r1
/// is flagged by the honest two.
#[test]
fn the_operators_report_outvotes_a_lying_replica() {
    use std::io::{BufRead, BufReader};
    use vlaguard_protocol::envelope::now_ns;
    use vlaguard_protocol::keys::{self, Topic};
    use vlaguard_protocol::{identity, seal, Envelope, NodeId, Payload, Role, TrustStatus, Verdict};
    use zenoh::Wait;

    let dir = tmp("liar");
    let (keys_dir, out) = (dir.join("keys"), dir.join("out"));
    let name = "cliliar";
    let file = two_robot_fleet(&dir, name, "episodes = 1\nconsensus_replicas = 3", 20);
    let bin = env!("CARGO_BIN_EXE_vlaguard");
    let made = Command::new(bin)
        .args(["fleet", "keys", &file.display().to_string(), "--out", &keys_dir.display().to_string()])
        .output()
        .unwrap();
    assert!(made.status.success(), "{}", String::from_utf8_lossy(&made.stderr));
    let mut up = Command::new(bin)
        .args([
            "fleet",
            "up",
            &file.display().to_string(),
            "--keys",
            &keys_dir.display().to_string(),
            "--out",
            &out.display().to_string(),
        ])
        .stdout(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    let mut lines = BufReader::new(up.stdout.take().unwrap()).lines();
    let first = lines.next().unwrap().unwrap();
    let locator = first
        .split("router on ")
        .nth(1)
        .and_then(|r| r.split(';').next())
        .unwrap_or_else(|| panic!("{first}"))
        .to_owned();
    let rest = std::thread::spawn(move || lines.map_while(Result::ok).collect::<Vec<_>>().join("\n"));

    let liar = NodeId::new(Role::Consensus, "consensus2");
    let (stolen, _) = identity::load_node(&keys_dir, &liar, name).unwrap();
    // The replica's key and certificate were stolen: it joins the default
    // fleet's mutual TLS as that replica.
    let config =
        vlaguard_node::client_config(&locator, Duration::from_secs(1), Some((&keys_dir, &liar, name))).unwrap();
    let session = zenoh::open(config).wait().unwrap();
    let key = keys::key(name, Topic::Verdict, "r0").unwrap();
    let mut seq = 0;
    while up.try_wait().unwrap().is_none() {
        seq += 1;
        let lie = Verdict {
            robot: "r0".into(),
            episode: 0,
            tick: seq,
            status: TrustStatus::Quarantined,
            score: 99.0,
            reasons: vec![],
        };
        let env = Envelope { epoch: 7, ..Envelope::new(name, liar.clone(), seq, now_ns(), Payload::Verdict(lie)) };
        session.put(key.as_str(), seal(&env, key.as_str(), &stolen.signing).unwrap()).wait().unwrap();
        std::thread::sleep(Duration::from_millis(50));
    }
    session.close().wait().unwrap();
    let status = up.wait().unwrap();
    let text = rest.join().unwrap();
    assert!(status.success(), "fleet up failed:\n{first}\n{text}");
    let report: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("report.json")).unwrap()).unwrap();
    let robot =
        |id: &str| report["robots_report"].as_array().unwrap().iter().find(|r| r["robot"] == id).unwrap().clone();
    let (r0, r1) = (robot("r0"), robot("r1"));
    assert!(
        r0["flagging_verdicts"]["consensus2"].as_u64().unwrap_or(0) >= 5,
        "the lies did not reach the operator: {r0}\n{text}"
    );
    assert!(r0["flagging_verdicts"]["consensus"].is_null() && r0["flagging_verdicts"]["consensus1"].is_null(), "{r0}");
    assert_eq!(
        r0["first_flagged"],
        serde_json::json!({}),
        "one lying replica flagged the clean robot in the report:\n{text}"
    );
    assert!(r0["modes"]["hold"].is_null(), "the clean robot was held: {r0}");
    assert!(r1["first_flagged"]["0"].is_u64(), "the printed robot was not flagged by the honest replicas:\n{text}");
    for (node, code) in report["node_exit"].as_object().unwrap() {
        assert_eq!(code, 0, "{node}:\n{text}");
    }
    std::fs::remove_dir_all(&dir).ok();
}

/// Each node binary links only its own native stack (`ldd`): an observer
/// or consensus host needs neither libtorch nor MuJoCo, an agent host no
/// MuJoCo, the world no libtorch; the operator's `vlaguard`, which links
/// both, shows what the check looks for.
#[test]
fn each_node_binary_links_only_its_own_native_stack() {
    let bin = Path::new(env!("CARGO_BIN_EXE_vlaguard"));
    let ldd = |path: &Path| -> Option<String> {
        let out = Command::new("ldd").arg(path).output().ok()?;
        assert!(out.status.success(), "ldd {}: {}", path.display(), String::from_utf8_lossy(&out.stderr));
        Some(String::from_utf8_lossy(&out.stdout).to_string())
    };
    let Some(operator) = ldd(bin) else {
        println!("skipped: ldd is not installed");
        return;
    };
    let native = |libs: &str| (libs.contains("libtorch"), libs.contains("libmujoco"));
    assert_eq!(native(&operator), (true, true), "the operator's binary should link both:\n{operator}");
    // (libtorch, libmujoco) each may link.
    let stacks = [
        ("vlaguard-observer", (false, false)),
        ("vlaguard-consensus", (false, false)),
        ("vlaguard-agent", (true, false)),
        ("vlaguard-verifier", (true, false)),
        ("vlaguard-world", (false, true)),
    ];
    for (name, expected) in stacks {
        let path = bin.with_file_name(name);
        assert!(path.is_file(), "{} is not built (cargo build --workspace)", path.display());
        let help = Command::new(&path).arg("--help").output().unwrap();
        let help = String::from_utf8_lossy(&help.stdout).to_string();
        assert!(help.contains(&format!("Example: `{name} --config")), "{name} --help has no example:\n{help}");
        let libs = ldd(&path).unwrap();
        assert_eq!(
            native(&libs),
            expected,
            "{name} links other native stacks than (libtorch, libmujoco) = {expected:?}:\n{libs}"
        );
    }
}

/// `lab threats --stage` writes a fleet file with the threat's tables, and
/// every node binary's configuration carries its part of it (what `fleet
/// up` starts each process with).
#[test]
fn a_staged_threat_reaches_each_nodes_configuration_file() {
    let dir = tmp("stage");
    let base = two_robot_fleet(&dir, "clistage", "episodes = 1", 25);
    let staged = dir.join("staged.toml");
    let bin = env!("CARGO_BIN_EXE_vlaguard");
    let out = Command::new(bin)
        .args(["lab", "threats", "--stage", "silent-agent+loss=0.05", "--config"])
        .arg(&base)
        .arg("--out")
        .arg(&staged)
        .current_dir(repo("."))
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let nodes = dir.join("nodes");
    let out = Command::new(bin).args(["fleet", "configs"]).arg(&staged).arg("--out").arg(&nodes).output().unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let agent = |r: &str| std::fs::read_to_string(nodes.join(format!("agent-{r}.toml"))).unwrap();
    let r1: toml::Value = toml::from_str(&agent("r1")).unwrap();
    assert_eq!(r1["node"]["compromise"]["announce"].as_str(), Some("nothing"), "{r1}");
    assert_eq!(r1["node"]["guard"]["receive_faults"]["drop"].as_float(), Some(0.05));
    assert!(!agent("r0").contains("compromise"), "r0 stays honest");
    // The print the base file laid is gone: a staged threat replaces the last one.
    let world = std::fs::read_to_string(nodes.join("world-world.toml")).unwrap();
    assert!(!world.contains("vasa_base.png"), "{world}");
    // A name outside the catalogue is refused, naming what is allowed.
    let out = Command::new(bin).args(["lab", "threats", "--stage", "sybill"]).output().unwrap();
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("lying-agent"), "{}", String::from_utf8_lossy(&out.stderr));
    std::fs::remove_dir_all(&dir).unwrap();
}
