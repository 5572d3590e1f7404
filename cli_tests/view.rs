//! The Foxglove view, tested with readers nobody here wrote:
//!
//! - `vlaguard demo --view`: the Foxglove WebSocket protocol's own npm
//!   client (`@foxglove/ws-protocol`, run by node) subscribes to r1's
//!   camera, r1's scores and the log, decodes each message under its
//!   channel's advertised schema, gets an image of the camera's size and
//!   sees r1 turn quarantined; one reading every channel gets the nodes'
//!   log lines; beside them a viewer that never reads and one
//!   that leaves mid-stream change nothing in the fleet (its flags, its
//!   successes and its fail-closed ticks are the unviewed run's);
//! - `vlaguard recording export`: the MCAP project's Python reader finds a
//!   schema on every channel and parses every message under it;
//!   `replay --view` serves the same recording to the npm client (which
//!   pauses it and seeks through the protocol's playback control), and
//!   `replay --snapshot` draws the panels' content to PNG;
//! - bad input: a busy port and a file that is not a recording, named.
//!
//! Skipped, saying why, where node or the readers are not installed
//! (`scripts/bootstrap.sh` installs them).

#[path = "common/background.rs"]
mod background;
mod common;

use background::fleet_up_in_background;

use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::mpsc;
use std::time::Duration;

use common::{fleet_file_with, repo, tmp, vlaguard};

/// Where the npm client lives; none (the skip and its reason printed)
/// where it cannot run.
fn client_dir() -> Option<PathBuf> {
    let dir = PathBuf::from(repo("cli_tests/foxglove"));
    let why = if Command::new("node").arg("--version").output().is_err() {
        "node is not installed (scripts/bootstrap.sh installs it)"
    } else if !dir.join("node_modules/@foxglove/ws-protocol").exists() {
        "cli_tests/foxglove/node_modules is missing (scripts/bootstrap.sh runs npm ci)"
    } else {
        return Some(dir);
    };
    eprintln!("skipped: {why}");
    None
}

/// The npm client in `mode` (see view_client.mjs), started.
fn client(dir: &Path, args: &[&str]) -> Child {
    Command::new("node")
        .current_dir(dir)
        .arg("view_client.mjs")
        .args(args)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap()
}

/// What a client printed (its one JSON line) and whether it exited 0.
fn finished(child: Child) -> (bool, serde_json::Value, String) {
    let out = child.wait_with_output().unwrap();
    let text = String::from_utf8_lossy(&out.stdout).to_string();
    let json = text.lines().last().and_then(|l| serde_json::from_str(l).ok()).unwrap_or(serde_json::Value::Null);
    (out.status.success(), json, format!("{text}{}", String::from_utf8_lossy(&out.stderr)))
}

/// `vlaguard ARGS` started, its stdout lines forwarded and its log (for a
/// demo the operator's, whose process is the fleet's router) written to
/// `log` if given; returns once a line names the view's address (ws://...), with the rest
/// of the lines to come.
fn start_serving(args: &[&str], log: Option<&Path>) -> (Child, String, mpsc::Receiver<String>) {
    let mut child = Command::new(env!("CARGO_BIN_EXE_vlaguard"))
        .current_dir(repo(""))
        .args(args)
        .stdout(Stdio::piped())
        .stderr(log.map_or_else(Stdio::null, |path| std::fs::File::create(path).unwrap().into()))
        .spawn()
        .unwrap();
    let (tx, rx) = mpsc::channel();
    let lines = BufReader::new(child.stdout.take().unwrap()).lines();
    std::thread::spawn(move || {
        // Drained to the end, read or not: a closed pipe would fail the process's prints.
        for l in lines.map_while(Result::ok) {
            tx.send(l).ok();
        }
    });
    let mut seen = Vec::new();
    let url = loop {
        let line = rx.recv_timeout(Duration::from_secs(60)).unwrap_or_else(|_| panic!("no view address in {seen:?}"));
        if let Some(url) =
            line.split("open ").nth(1).and_then(|r| r.split(' ').next()).filter(|u| u.starts_with("ws://"))
        {
            break url.to_owned();
        }
        seen.push(line);
    };
    (child, url, rx)
}

/// Per robot: its first flag per episode and its successes.
fn outcome(out: &Path) -> Vec<(serde_json::Value, serde_json::Value)> {
    robots(out).iter().map(|r| (r["first_flagged"].clone(), r["success"].clone())).collect()
}

fn robots(out: &Path) -> Vec<serde_json::Value> {
    let report: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("report.json")).unwrap()).unwrap();
    report["robots_report"].as_array().unwrap().clone()
}

#[test]
fn a_foxglove_client_watches_a_demo_fleet_and_viewers_that_stall_or_leave_change_nothing() {
    let Some(dir) = client_dir() else { return };
    let base = tmp("view-base");
    let (ok, text) = vlaguard(&["demo", "--episodes", "2", "--out", &base.display().to_string()]);
    assert!(ok, "the unviewed demo failed:\n{text}");

    let out = tmp("view-live");
    let record = out.join("run.mcap");
    let (demo, url, lines) = start_serving(
        &[
            "demo",
            "--episodes",
            "2",
            "--out",
            &out.display().to_string(),
            "--record",
            &record.display().to_string(),
            "--view",
            "127.0.0.1:0",
        ],
        Some(&out.join("operator.log")),
    );
    assert!(url.starts_with("ws://127.0.0.1:"), "{url}");
    let stalled = client(&dir, &["stall", &url, "30"]);
    let leaving = client(&dir, &["leave", &url]);
    let reading = client(&dir, &["all", &url]);
    let watching = client(&dir, &["watch", &url, "/r1/camera", "64x64", "r1", "120"]);
    let (watched, seen, said) = finished(watching);
    let (left, _, left_said) = finished(leaving);
    let demo = demo.wait_with_output().unwrap();
    let (_, read, read_said) = finished(reading);
    let mut stalled = stalled;
    stalled.kill().ok();
    stalled.wait().ok();
    let printed: Vec<String> = lines.try_iter().collect();
    assert!(demo.status.success(), "the viewed demo failed:\n{}", printed.join("\n"));
    assert!(watched, "the Foxglove client did not see what it waited for:\n{said}");
    assert_eq!(seen["image"]["schema"], "foxglove.RawImage", "{seen}");
    assert_eq!((seen["image"]["width"].as_u64(), seen["image"]["height"].as_u64()), (Some(64), Some(64)), "{seen}");
    assert!(seen["scores"].as_u64().is_some_and(|n| n > 0), "{seen}");
    assert!(seen["quarantined_tick"].is_u64(), "{seen}");
    assert!(seen["log_quarantined"].as_str().is_some_and(|l| l.starts_with("r1: ")), "{seen}");
    assert!(left, "the leaving client never got a message:\n{left_said}");
    // Verdict changes, episode results and the nodes' own log lines (their
    // exit summaries, written after every client joined) reach the log panel.
    let names: Vec<&str> = read["log_names"].as_array().into_iter().flatten().filter_map(|n| n.as_str()).collect();
    for name in ["verdict", "episode", "agent-r0", "world", "consensus"] {
        assert!(names.contains(&name), "no log line from {name}: {read_said}");
    }
    // The view says what it showed, in the report.
    let report = std::fs::read_to_string(out.join("report.txt")).unwrap();
    assert!(report.contains("Foxglove view on ws://127.0.0.1:") && report.contains("dropped: none"), "{report}");
    // Nothing a viewer did reached the fleet: the same flags and successes,
    // and no robot held for want of verdicts (a view that blocked the
    // operator's router would fail robots closed for many ticks; a tick or
    // two at the start is the unviewed run's too).
    let base_report = std::fs::read_to_string(base.join("report.txt")).unwrap_or_default();
    // On a mismatch, each run's warnings too, each under the name of the
    // log it came from: where a robot held for want of a command or a
    // verdict, the world's and agents' logs name the tick; a failed link
    // (Zenoh tells it at debug) is told by both ends, the router's in the
    // operator's log (where Zenoh also says why it closed one).
    let warnings = |dir: &Path| -> String {
        let nodes = std::fs::read_dir(dir.join("logs")).into_iter().flatten().flatten().map(|e| e.path());
        let mut lines: Vec<String> = nodes
            .chain([dir.join("operator.log")])
            .filter_map(|path| {
                Some((path.file_stem()?.to_string_lossy().into_owned(), std::fs::read_to_string(&path).ok()?))
            })
            .flat_map(|(name, text)| {
                text.lines()
                    .filter(|l| [" ERROR ", " WARN ", " DEBUG "].iter().any(|level| l.contains(level)))
                    .map(|l| format!("{name}: {l}"))
                    .collect::<Vec<_>>()
            })
            .collect();
        // In time order: each line starts with its time, after the name.
        lines.sort_by(|a, b| a.split_once(": ").map(|(_, l)| l).cmp(&b.split_once(": ").map(|(_, l)| l)));
        lines.join("\n")
    };
    assert_eq!(
        outcome(&out),
        outcome(&base),
        "viewed and unviewed demos differ:\nviewed: {report}\n{}\nunviewed: {base_report}\n{}",
        warnings(&out),
        warnings(&base)
    );
    for r in robots(&out) {
        let held = r["modes"]["failed closed"].as_u64().unwrap_or(0);
        assert!(held <= 5, "{} failed closed for {held} ticks under the viewers:\n{report}", r["robot"]);
    }

    // The recording of the viewed run, exported and read by the MCAP
    // project's own Python reader.
    let view = out.join("view.mcap");
    let json = out.join("export.json");
    let (ok, text) = vlaguard(&[
        "recording",
        "export",
        &record.display().to_string(),
        "--out",
        &view.display().to_string(),
        "--json",
        &json.display().to_string(),
    ]);
    assert!(ok, "{text}");
    let exported: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
    assert_eq!(exported["admitted"], exported["envelopes"], "{exported}");
    let py_view = repo(".deps/py-view");
    if Path::new(&py_view).join("mcap").exists() {
        let check = Command::new("python3")
            .env("PYTHONPATH", &py_view)
            .arg(repo("cli_tests/foxglove/check_mcap.py"))
            .arg(&view)
            .output()
            .unwrap();
        let said = String::from_utf8_lossy(&check.stdout).to_string();
        assert!(check.status.success(), "the MCAP reader refused the export: {said}");
        let topics: serde_json::Value = serde_json::from_str(said.trim()).unwrap();
        let topics = &topics["topics"];
        for (topic, schema) in [
            ("/r1/camera", "foxglove.RawImage"),
            ("/r1/attention", "foxglove.RawImage"),
            ("/overhead0/camera", "foxglove.RawImage"),
            ("/r1/scores", "vlaguard.RobotScores"),
            ("/cell/scene", "foxglove.SceneUpdate"),
            ("/cell/transforms", "foxglove.FrameTransforms"),
            ("/log", "foxglove.Log"),
        ] {
            assert_eq!(topics[topic]["schema"], schema, "{topic}: {topics}");
            assert!(topics[topic]["messages"].as_u64().is_some_and(|n| n >= 2), "{topic}: {topics}");
        }
    } else {
        eprintln!("the MCAP Python reader is not installed in .deps/py-view: its check skipped");
    }

    // A still of the same panels at tick 30, where Foxglove does not run.
    let still = out.join("still.png");
    let (ok, text) =
        vlaguard(&["replay", &record.display().to_string(), "--snapshot", "30", "--out", &still.display().to_string()]);
    assert!(ok, "{text}");
    let png = image::open(&still).unwrap().to_rgb8();
    assert_eq!(png.dimensions(), (1400, 980));
    let colours: std::collections::HashSet<[u8; 3]> = png.pixels().map(|p| p.0).collect();
    assert!(colours.len() > 500, "a still of {} colours is no picture of four cameras", colours.len());
    let (ok, text) = vlaguard(&[
        "replay",
        &record.display().to_string(),
        "--snapshot",
        "100000",
        "--out",
        &still.display().to_string(),
    ]);
    assert!(!ok && text.contains("--snapshot 100000") && text.contains("no such tick"), "{text}");

    // The recording served at 4x recorded speed from the first
    // subscription: the same client sees r1 turn quarantined again.
    let (replay, url, _) =
        start_serving(&["replay", &record.display().to_string(), "--view", "127.0.0.1:0", "--speed", "4"], None);
    let (watched, seen, said) = finished(client(&dir, &["watch", &url, "/r1/camera", "64x64", "r1", "60"]));
    let replay = replay.wait_with_output().unwrap();
    assert!(replay.status.success(), "replay --view failed");
    assert!(watched && seen["log_quarantined"].is_string(), "{said}");

    // The protocol's playback control: paused, nothing comes; a seek to 60%
    // of the recording brings its messages at once (at recorded speed they
    // would be seconds away).
    let (replay, url, _) = start_serving(&["replay", &record.display().to_string(), "--view", "127.0.0.1:0"], None);
    let (sought, seen, said) = finished(client(&dir, &["seek", &url]));
    let replay = replay.wait_with_output().unwrap();
    assert!(sought, "pause and seek: {said}");
    assert_eq!(seen["paused_messages"], 0, "{seen}");
    assert!(replay.status.success(), "replay --view failed after the seek");

    // Bad input, named: a busy port, a file that is not a recording.
    let busy = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
    let port = busy.local_addr().unwrap().port();
    let (ok, text) = vlaguard(&["replay", &record.display().to_string(), "--view", &format!("127.0.0.1:{port}")]);
    assert!(!ok && text.contains(&format!("--view 127.0.0.1:{port}")), "{text}");
    let (ok, text) =
        vlaguard(&["demo", "--out", &tmp("view-busy").display().to_string(), "--view", &format!("127.0.0.1:{port}")]);
    assert!(!ok && text.contains(&format!("--view 127.0.0.1:{port}")), "{text}");
    let (ok, text) = vlaguard(&["recording", "export", &view.display().to_string(), "--out", "/dev/null"]);
    assert!(!ok && text.contains("not a sealed recording") && text.contains("view.mcap"), "{text}");
    let (ok, text) = vlaguard(&["demo", "--view", "localhost:99999"]);
    assert!(!ok && text.contains("--view"), "{text}");
    drop(busy);
    for d in [base, out] {
        std::fs::remove_dir_all(d).ok();
    }
}

#[test]
fn fleet_view_joins_a_running_fleet_as_its_operator_and_serves_it() {
    let Some(dir) = client_dir() else { return };
    // Two episodes: r1 turns quarantined at the start of each, so the
    // client sees a turn however late it joined the first.
    let work = tmp("view-join");
    let file = fleet_file_with(&work, "fleet.toml", "viewjoin", "episodes = 2\nmax_ticks = 60", 2, true, "");
    let out = work.join("out");
    let (mut fleet, router) =
        fleet_up_in_background(&[&file.display().to_string(), "--out", &out.display().to_string()]);
    let keys = out.join("keys");
    let (mut view, url, lines) = start_serving(
        &[
            "fleet",
            "view",
            &file.display().to_string(),
            "--connect",
            &router,
            "--keys",
            &keys.display().to_string(),
            "--listen",
            "127.0.0.1:0",
        ],
        None,
    );
    let (watched, seen, said) = finished(client(&dir, &["watch", &url, "/r1/camera", "64x64", "r1", "90"]));
    let fleet_ok = fleet.wait().unwrap().success();
    Command::new("kill").args(["-INT", &view.id().to_string()]).status().unwrap();
    let view_ok = view.wait().unwrap().success();
    let printed: Vec<String> = lines.try_iter().collect();
    assert!(fleet_ok, "fleet up failed");
    assert!(watched, "the Foxglove client did not see what it waited for:\n{said}");
    assert_eq!(seen["image"]["bytes"], 64 * 64 * 3, "{seen}");
    assert!(view_ok, "fleet view did not stop cleanly on Ctrl-C:\n{}", printed.join("\n"));
    assert!(printed.iter().any(|l| l.starts_with("Foxglove view on ") && l.contains("dropped: none")), "{printed:?}");
    std::fs::remove_dir_all(work).ok();
}
