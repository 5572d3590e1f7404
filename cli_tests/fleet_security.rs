//! A fleet's security as its operator meets it: mutual TLS behind the
//! router's ACL by default, the flags and key folders that are refused, the
//! certificates about to expire that are said at start, and an outsider's
//! process that cannot join.

use std::process::Command;
use std::time::Instant;

#[path = "common/background.rs"]
mod background;
mod common;

use background::fleet_up_in_background;
use common::{tmp, two_robot_fleet, vlaguard};

/// With no flag, a fleet runs over mutual TLS behind the router's ACL, with
/// throwaway keys and certificates; `--secure` with `--insecure` and a key
/// folder of another fleet are refused, naming the flag and the file.
#[test]
fn a_fleet_runs_over_mutual_tls_behind_the_acl_by_default() {
    let dir = tmp("secure");
    let out = dir.join("out");
    let file = two_robot_fleet(&dir, "clisec", "episodes = 1", 12);
    let f = file.display().to_string();
    let (ok, err) = vlaguard(&["fleet", "up", &f, "--secure", "--insecure", "--out", &out.display().to_string()]);
    assert!(!ok && err.contains("--insecure") && err.contains("--secure"), "{err}");
    let (ok, err) = vlaguard(&["demo", "--insecure", "--secure"]);
    assert!(!ok && err.contains("cannot be used with"), "{err}");
    let other = two_robot_fleet(&dir, "cliother", "episodes = 1", 12);
    let other_keys = dir.join("other-keys");
    let (ok, said) =
        vlaguard(&["fleet", "keys", &other.display().to_string(), "--out", &other_keys.display().to_string()]);
    assert!(ok, "{said}");
    let (ok, err) = vlaguard(&[
        "fleet",
        "up",
        &f,
        "--keys",
        &other_keys.display().to_string(),
        "--out",
        &out.display().to_string(),
    ]);
    assert!(!ok && err.contains("trust.toml") && err.contains("cliother"), "another fleet's keys: {err}");
    assert!(!out.join("report.json").exists(), "nothing ran");
    let run = Command::new(env!("CARGO_BIN_EXE_vlaguard"))
        .args(["fleet", "up", &f, "--out", &out.display().to_string()])
        .output()
        .unwrap();
    let text = format!("{}{}", String::from_utf8_lossy(&run.stdout), String::from_utf8_lossy(&run.stderr));
    assert!(run.status.success() && text.contains("router on tls/127.0.0.1:"), "secure fleet up failed:\n{text}");
    assert!(!text.contains("WARNING"), "{text}");
    let report: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("report.json")).unwrap()).unwrap();
    assert_eq!(report["episodes"], 1, "{text}");
    for (node, code) in report["node_exit"].as_object().unwrap() {
        assert_eq!(code, 0, "{node}:\n{text}");
    }
    // The router ran from a plain Zenoh config file: mutual TLS and a default-deny ACL.
    let router: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("router.json5")).unwrap()).unwrap();
    assert_eq!(router["transport"]["link"]["tls"]["enable_mtls"], true);
    assert_eq!(router["access_control"]["default_permission"], "deny");
    assert_eq!(report["security"], "mutual-tls");
    // Judged on (nearly) every tick: the ACL let every node's own traffic through.
    for r in report["robots_report"].as_array().unwrap() {
        let ticks = r["timeline"]["0"].as_array().map_or(0, |t| t.len());
        assert!(ticks >= 9, "{} judged {ticks} of 12 ticks:\n{text}", r["robot"]);
    }
    std::fs::remove_dir_all(&dir).ok();
}

/// A default fleet (mutual TLS, the router's ACL) as an outsider meets it,
/// from its own process: the keyless world flood cannot even join, over
/// plain TCP, over TLS without a certificate (the fleet's CA is public), or
/// with a certificate of another fleet's CA; the fleet runs on untouched.
#[test]
fn an_outsider_cannot_join_a_default_fleet() {
    let dir = tmp("outsider");
    let out = dir.join("out");
    let file = two_robot_fleet(&dir, "cliout", "episodes = 1", 40);
    let other = two_robot_fleet(&dir, "cliforeign", "episodes = 1", 12);
    let foreign = dir.join("foreign-keys");
    let (ok, said) =
        vlaguard(&["fleet", "keys", &other.display().to_string(), "--out", &foreign.display().to_string()]);
    assert!(ok, "{said}");
    let (mut fleet, router) =
        fleet_up_in_background(&[&file.display().to_string(), "--out", &out.display().to_string()]);
    assert!(router.starts_with("tls/127.0.0.1:"), "{router}");
    let plain = router.replacen("tls/", "tcp/", 1);
    let ca = out.join("keys").join("ca.crt").display().to_string();
    let (cert, key) = (foreign.join("operator-operator.crt"), foreign.join("operator-operator.tls.key"));
    let (cert, key) = (cert.display().to_string(), key.display().to_string());
    let flood = ["lab", "red-team", "--fleet", "cliout", "--threat", "world-flood", "--seconds", "2"];
    for (how, extra) in [
        ("plain TCP", vec!["--router", plain.as_str()]),
        ("TLS without a certificate", vec!["--router", router.as_str(), "--tls-ca", ca.as_str()]),
        (
            "another fleet's certificate",
            vec![
                "--router",
                router.as_str(),
                "--tls-ca",
                ca.as_str(),
                "--tls-cert",
                cert.as_str(),
                "--tls-key",
                key.as_str(),
            ],
        ),
    ] {
        let started = Instant::now();
        let (ok, said) = vlaguard(&[&flood[..], &extra[..]].concat());
        println!("{how}: refused in {:.1} s", started.elapsed().as_secs_f64());
        assert!(!ok && said.contains("joining"), "an outsider joined over {how}:\n{said}");
    }
    assert!(fleet.wait().unwrap().success(), "fleet up failed");
    let report: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("report.json")).unwrap()).unwrap();
    for (node, code) in report["node_exit"].as_object().unwrap() {
        assert_eq!(code, 0, "{node} exited with {code}");
    }
    // Nothing of the outsider's reached a node: no signature was ever refused.
    for (node, checks) in report["signature_checks"].as_object().unwrap() {
        assert_eq!(checks["failed"], 0, "{node}: {checks}");
    }
    let robots = report["robots_report"].as_array().unwrap();
    assert!(robots[0]["first_flagged"].get("0").is_none(), "the clean robot was flagged: {}", robots[0]);
    std::fs::remove_dir_all(&dir).ok();
}

/// Certificates about to expire are said at start, with the file and the
/// date, by `fleet up` before anything runs and by each node in its log, and
/// the fleet still runs on them (a fresh folder says nothing: the default
/// fleet above); `fleet keys --valid-days 0` is refused, naming the flag.
#[test]
fn certificates_about_to_expire_are_said_at_start_with_their_date() {
    let dir = tmp("expiry");
    let file = two_robot_fleet(&dir, "cliexpiry", "episodes = 1", 6);
    let f = file.display().to_string();
    let keys = dir.join("keys");
    let k = keys.display().to_string();
    let (ok, err) = vlaguard(&["fleet", "keys", &f, "--out", &k, "--valid-days", "0"]);
    assert!(!ok && err.contains("--valid-days"), "{err}");
    let (ok, said) = vlaguard(&["fleet", "keys", &f, "--out", &k, "--valid-days", "5"]);
    assert!(ok, "{said}");
    let out = dir.join("out");
    let (ok, text) = vlaguard(&["fleet", "up", &f, "--keys", &k, "--out", &out.display().to_string()]);
    assert!(ok, "a fleet on certificates about to expire still runs:\n{text}");
    let warning = text.find("WARNING: ").unwrap_or_else(|| panic!("no warning:\n{text}"));
    let started = text.find("router on tls/").unwrap_or_else(|| panic!("no router:\n{text}"));
    assert!(warning < started, "the warning comes after the start:\n{text}");
    let line = text[warning..].lines().next().unwrap();
    assert!(
        line.contains(".crt: the certificate expires on") && line.contains("(in 4 days)"),
        "the warning names no file or date: {line}"
    );
    assert!(line.contains("certificates expire within 30 days"), "{line}");
    let world_log = std::fs::read_to_string(out.join("logs").join("world.log")).unwrap();
    assert!(world_log.contains("world-world.crt: the certificate expires on"), "{world_log}");
    std::fs::remove_dir_all(&dir).ok();
}
