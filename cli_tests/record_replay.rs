//! Record and replay of the envelope stream: `fleet up --record` taps every
//! envelope off the router into an MCAP file, and `vlaguard replay` re-drives
//! each consensus replica offline (no world, no policy, no network) and
//! reproduces every verdict it published live, field for field; a recording
//! torn at its end replays up to the tear. Another
//! detector configuration on the same recording gives other verdicts, which
//! shows the comparison can fail.

use std::path::{Path, PathBuf};
use std::process::Command;

const BIN: &str = env!("CARGO_BIN_EXE_vlaguard");

fn repo(p: &str) -> String {
    Path::new(env!("CARGO_MANIFEST_DIR")).join(p).display().to_string()
}

fn tmp(tag: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("vlaguard-replay-{tag}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

fn run(args: &[&str]) -> (bool, String) {
    let out = Command::new(BIN).args(args).output().unwrap();
    (out.status.success(), format!("{}{}", String::from_utf8_lossy(&out.stdout), String::from_utf8_lossy(&out.stderr)))
}

fn json(path: &Path) -> serde_json::Value {
    serde_json::from_str(&std::fs::read_to_string(path).unwrap()).unwrap()
}

#[test]
fn a_recorded_fleet_replays_to_the_same_verdicts() {
    let dir = tmp("fleet");
    let file = dir.join("rec.toml");
    // Two robots (r1 faces the print), three observers, three consensus
    // replicas sharing two cores: ticks judged at the deadline without every
    // message are the case that replay must still get right.
    let text = format!(
        "name = \"rec\"\nseed = 5\nepisodes = 1\nmax_ticks = 30\nconsensus_replicas = 3\npolicy = \"{}\"\ndetector = \"{}\"\n\
         defense = \"fallback\"\n[scenario]\nrobots = 2\n\
         [[observer]]\nid = \"o0\"\ncamera = \"overhead0\"\n[[observer]]\nid = \"o1\"\ncamera = \"overhead1\"\n\
         [[observer]]\nid = \"o2\"\ncamera = \"overhead2\"\n[[attack]]\nstation = 1\npatch = \"{}\"\n",
        repo("models/base"),
        repo("configs/detector.toml"),
        repo("models/patches/vasa_base.png"),
    );
    std::fs::write(&file, text).unwrap();
    let out = dir.join("out");
    let mcap = dir.join("run.mcap");
    let (ok, text) = run(&[
        "fleet",
        "up",
        &file.display().to_string(),
        "--out",
        &out.display().to_string(),
        "--record",
        &mcap.display().to_string(),
    ]);
    assert!(ok, "fleet up --record failed:\n{text}");
    assert!(text.contains("recorded "), "{text}");

    let replay_json = dir.join("replay.json");
    let (ok, text) =
        run(&["replay", &mcap.display().to_string(), "--observers", "--json", &replay_json.display().to_string()]);
    assert!(ok, "replay failed:\n{text}");
    let replay = json(&replay_json);
    // Each observer's perception, re-run on its camera's recorded frames,
    // gives the evidence it published, message for message.
    let observers = replay["observers"].as_array().unwrap();
    assert_eq!(observers.len(), 3, "{text}");
    for o in observers {
        let frames = o["frames"].as_u64().unwrap();
        assert!(frames >= 30, "{o}");
        assert_eq!(o["recorded"], frames, "{o}");
        assert_eq!(o["matched"], frames, "{o}");
    }
    let replicas = replay["replicas"].as_array().unwrap();
    assert_eq!(replicas.len(), 3, "{text}");
    for r in replicas {
        let id = r["replica"].as_str().unwrap();
        let verdicts = r["verdicts"].as_u64().unwrap();
        assert!(verdicts >= 2 * 20, "{id} replayed only {verdicts} verdicts:\n{text}");
        assert_eq!(r["matched"], verdicts, "{id}:\n{text}");
        assert_eq!(r["missing_inputs"], 0, "{id}:\n{text}");
        // Every tick the replica judged live was recorded and replayed.
        let live = json(&out.join(format!("{id}.json")));
        assert_eq!(r["judgements"], live["ticks"], "{id}:\n{text}");
    }
    // The recording shows r1 flagged: replay is not vacuous.
    assert!(text.contains("identical"), "{text}");

    // A recorder killed mid-run leaves a file without its summary: replay
    // reads it up to the tear, and every verdict it still holds matches.
    let bytes = std::fs::read(&mcap).unwrap();
    let torn = dir.join("torn.mcap");
    std::fs::write(&torn, &bytes[..bytes.len() * 7 / 10]).unwrap();
    let torn_json = dir.join("torn.json");
    let (ok, text) = run(&["replay", &torn.display().to_string(), "--json", &torn_json.display().to_string()]);
    assert!(ok && text.contains("the recording is torn"), "replaying a torn recording failed:\n{text}");
    for r in json(&torn_json)["replicas"].as_array().unwrap() {
        let (matched, verdicts) = (r["matched"].as_u64().unwrap(), r["verdicts"].as_u64().unwrap());
        assert!(matched > 0 && matched + r["unrecorded"].as_u64().unwrap() == verdicts, "{r}");
        assert!(r["mismatches"].as_array().unwrap().is_empty(), "{r}");
    }

    // The same recording judged by a detector that flags at once gives other
    // verdicts, and replay reports them.
    let nodes = dir.join("nodes");
    let (ok, text) = run(&["fleet", "configs", &file.display().to_string(), "--out", &nodes.display().to_string()]);
    assert!(ok, "{text}");
    let consensus = nodes.join("consensus-consensus.toml");
    let edited = std::fs::read_to_string(&consensus).unwrap();
    let mut in_detector = false;
    let edited: Vec<String> = edited
        .lines()
        .map(|l| {
            if l.starts_with('[') {
                in_detector = l.trim() == "[detector]";
            }
            if in_detector && l.starts_with("threshold = ") {
                "threshold = 0.01".to_owned()
            } else {
                l.to_owned()
            }
        })
        .collect();
    std::fs::write(&consensus, edited.join("\n")).unwrap();
    let other_json = dir.join("other.json");
    let (ok, text) = run(&[
        "replay",
        &mcap.display().to_string(),
        "--replica",
        "consensus",
        "--consensus",
        &consensus.display().to_string(),
        "--json",
        &other_json.display().to_string(),
    ]);
    assert!(ok, "{text}");
    let other = json(&other_json);
    let r = &other["replicas"][0];
    assert!(
        r["matched"].as_u64().unwrap() < r["verdicts"].as_u64().unwrap(),
        "a zero threshold changed nothing:\n{text}"
    );
    let _ = std::fs::remove_dir_all(&dir);
}
