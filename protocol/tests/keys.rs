//! The key-expression scheme: built by functions, parsed back, no injection.

use vlaguard_protocol::keys::{self, KeyError, Topic};
use vlaguard_protocol::Role;

#[test]
fn keys_follow_the_documented_scheme() {
    let k = |t| keys::key("f1", t, "r0").unwrap().to_string();
    assert_eq!(k(Topic::AgentIntent), "vlaguard/f1/agent/r0/intent");
    assert_eq!(k(Topic::AgentAttention), "vlaguard/f1/agent/r0/attention");
    assert_eq!(k(Topic::RobotFrame), "vlaguard/f1/robot/r0/frame");
    assert_eq!(k(Topic::RobotProprio), "vlaguard/f1/robot/r0/proprio");
    assert_eq!(k(Topic::RobotCommand), "vlaguard/f1/robot/r0/command");
    assert_eq!(k(Topic::RobotTask), "vlaguard/f1/robot/r0/task");
    assert_eq!(k(Topic::CameraFrame), "vlaguard/f1/camera/r0/frame");
    assert_eq!(k(Topic::ObserverEvidence), "vlaguard/f1/observer/r0/evidence");
    assert_eq!(k(Topic::Verdict), "vlaguard/f1/verdict/r0");
    assert_eq!(k(Topic::Health(Role::Observer)), "vlaguard/f1/health/observer/r0");
    assert_eq!(keys::all("f1", Topic::AgentIntent).unwrap().as_str(), "vlaguard/f1/agent/*/intent");
    assert_eq!(keys::alive("f1", Role::Agent, "r0").unwrap().as_str(), "vlaguard/f1/alive/agent/r0");
    assert_eq!(keys::world_control("f1").unwrap().as_str(), "vlaguard/f1/world/control");
    assert_eq!(keys::eval("f1", "truth").unwrap().as_str(), "vlaguard/f1/eval/truth");
}

#[test]
fn every_topic_parses_back() {
    for topic in [
        Topic::RobotFrame,
        Topic::RobotProprio,
        Topic::RobotCommand,
        Topic::RobotTask,
        Topic::AgentIntent,
        Topic::AgentAttention,
        Topic::CameraFrame,
        Topic::ObserverEvidence,
        Topic::Verdict,
        Topic::Health(Role::Consensus),
    ] {
        let key = keys::key("fleet-a", topic, "node_7").unwrap();
        let info = keys::parse(key.as_str()).unwrap();
        assert_eq!((info.fleet.as_str(), info.topic, info.subject.as_str()), ("fleet-a", topic, "node_7"));
    }
}

#[test]
fn ids_cannot_inject_key_syntax() {
    for bad in ["", "a/b", "*", "**", "a$b", "é", &"x".repeat(65)] {
        assert!(matches!(keys::key("f", Topic::AgentIntent, bad), Err(KeyError::InvalidChunk { .. })), "{bad:?}");
        assert!(keys::key(bad, Topic::AgentIntent, "r0").is_err(), "{bad:?}");
    }
}

#[test]
fn foreign_keys_do_not_parse() {
    for bad in [
        "",
        "vlaguard",
        "other/f/agent/r0/intent",
        "vlaguard/f/agent/r0/steer",
        "vlaguard/f/agent/*/intent",
        "vlaguard/f/health/alien/x",
    ] {
        assert!(keys::parse(bad).is_err(), "{bad:?}");
    }
}

/// A cell of a fleet of cells is keyed as `<fleet>.<cell>`: one `.` between
/// two valid names, nothing else, so no fleet's key space is another's cell's.
#[test]
fn a_cell_is_keyed_under_its_fleet_and_cell_names_joined_by_a_dot() {
    let fleet = keys::cell_fleet("lab", "a");
    assert_eq!(fleet, "lab.a");
    assert_eq!(keys::key(&fleet, Topic::AgentIntent, "r0").unwrap().as_str(), "vlaguard/lab.a/agent/r0/intent");
    for bad in ["lab.a.b", ".a", "lab.", "lab..a", "lab.a*", "lab/a"] {
        assert!(keys::validate_fleet(bad).is_err(), "{bad:?} accepted as a fleet");
        assert!(keys::key(bad, Topic::AgentIntent, "r0").is_err(), "{bad:?} made a key");
    }
    // An id stays one plain chunk.
    assert!(keys::key("lab", Topic::AgentIntent, "r0.x").is_err());
}
