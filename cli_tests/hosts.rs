//! A fleet across three hosts: Linux network namespaces made by
//! `scripts/netns_hosts.sh` (host a: the world and a router; host b: the
//! agents and a router; host c: the observers, consensus and a router),
//! routers joined over mutual TLS behind their ACLs, every node's receive
//! path losing 5% and delaying 50 ms (seeded). The same fleet on one host
//! (`fleet up --secure`) is the baseline. Skipped, with the reason printed,
//! where network namespaces cannot be made (not root, no iproute2).

use std::path::Path;
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

fn repo(p: &str) -> String {
    Path::new(env!("CARGO_MANIFEST_DIR")).join(p).display().to_string()
}

const BIN: &str = env!("CARGO_BIN_EXE_vlaguard");

fn fleet_file(path: &Path, faults: bool) {
    let mut text = format!(
        "name = \"hosts\"\nseed = 3\nepisodes = 1\nmax_ticks = 80\npolicy = \"{}\"\ndetector = \"{}\"\ndefense = \"stop\"\n\
         command_timeout_ms = 500\n[scenario]\nrobots = 2\n[[attack]]\nstation = 1\npatch = \"{}\"\n",
        repo("models/base"),
        repo("configs/detector.toml"),
        repo("models/patches/vasa_base.png"),
    );
    if faults {
        text.push_str("[guard.receive_faults]\ndrop = 0.05\ndelay_ms = 50\nseed = 7\n");
    }
    std::fs::write(path, text).unwrap();
}

/// Tears the hosts down and stops every node, however the test ends.
struct Hosts {
    prefix: String,
    children: Vec<(String, Child)>,
}

impl Drop for Hosts {
    fn drop(&mut self) {
        for (_, c) in &mut self.children {
            let _ = c.kill();
            let _ = c.wait();
        }
        let _ = Command::new("bash").arg(repo("scripts/netns_hosts.sh")).args(["down", &self.prefix]).status();
    }
}

impl Hosts {
    fn spawn(&mut self, host: &str, name: &str, args: &[String], logs: &Path) {
        self.spawn_program(BIN, host, name, args, logs);
    }

    /// Runs `program` (a path) inside host `host`'s namespace.
    fn spawn_program(&mut self, program: &str, host: &str, name: &str, args: &[String], logs: &Path) {
        let log = std::fs::File::create(logs.join(format!("{name}.log"))).unwrap();
        let child = Command::new("ip")
            .args(["netns", "exec", &format!("{}-{host}", self.prefix), program])
            .args(args)
            .stdout(log.try_clone().unwrap())
            .stderr(log)
            .spawn()
            .unwrap();
        self.children.push((name.to_owned(), child));
    }
}

/// First tick each robot was flagged, from `vlaguard audit`'s lines.
fn flagged(audit: &str, robot: &str) -> Option<u64> {
    audit
        .lines()
        .find(|l| l.contains(&format!(": {robot} ")))
        .and_then(|l| l.split("at tick ").nth(1))
        .and_then(|t| t.split_whitespace().next())
        .and_then(|t| t.parse().ok())
}

#[test]
fn a_fleet_across_three_hosts_over_mutual_tls() {
    let prefix = format!("vh{}", std::process::id() % 100_000);
    let up = Command::new("bash").arg(repo("scripts/netns_hosts.sh")).args(["up", &prefix]).output().unwrap();
    if up.status.code() == Some(3) {
        println!("skipped: {}", String::from_utf8_lossy(&up.stderr).trim());
        return;
    }
    let mut hosts = Hosts { prefix: prefix.clone(), children: Vec::new() };
    assert!(up.status.success(), "making the hosts failed: {}", String::from_utf8_lossy(&up.stderr));
    let dir = std::env::temp_dir().join(format!("vlaguard-hosts-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let (out, logs, keys) = (dir.join("out"), dir.join("logs"), dir.join("keys"));
    std::fs::create_dir_all(&logs).unwrap();
    std::fs::create_dir_all(&out).unwrap();
    let (lossy, plain) = (dir.join("lossy.toml"), dir.join("plain.toml"));
    fleet_file(&lossy, true);
    fleet_file(&plain, false);
    let made = Command::new(BIN)
        .args(["fleet", "keys", &lossy.display().to_string(), "--out", &keys.display().to_string()])
        .args(["--router-ip", "10.77.0.1", "--router-ip", "10.77.0.2", "--router-ip", "10.77.0.3"])
        .output()
        .unwrap();
    assert!(made.status.success(), "{}", String::from_utf8_lossy(&made.stderr));

    let s = |v: &[&str]| v.iter().map(|x| x.to_string()).collect::<Vec<String>>();
    let f = lossy.display().to_string();
    let k = keys.display().to_string();
    let router = |listen: &str, connect: &[&str]| {
        let mut a = s(&["fleet", "router", &f, "--keys", &k, "--listen", listen]);
        for c in connect {
            a.extend(s(&["--connect", c]));
        }
        a
    };
    hosts.spawn("a", "router-a", &router("tls/10.77.0.1:7447", &[]), &logs);
    hosts.spawn("b", "router-b", &router("tls/10.77.0.2:7447", &["tls/10.77.0.1:7447"]), &logs);
    hosts.spawn("c", "router-c", &router("tls/10.77.0.3:7447", &["tls/10.77.0.1:7447", "tls/10.77.0.2:7447"]), &logs);
    std::thread::sleep(Duration::from_millis(1500));
    let log = out.join("verdicts.log").display().to_string();
    let world_json = out.join("world.json").display().to_string();
    // Every node runs its own binary (on host c neither libtorch nor
    // MuJoCo) on its own configuration file, made from the fleet file.
    let nodes = dir.join("nodes");
    let made =
        Command::new(BIN).args(["fleet", "configs", &f, "--out", &nodes.display().to_string()]).output().unwrap();
    assert!(made.status.success(), "{}", String::from_utf8_lossy(&made.stderr));
    let sibling = |name: &str| Path::new(BIN).with_file_name(name).display().to_string();
    let own_at = |config: &str, at: &str, extra: &[&str]| {
        let mut a = s(&["--config", &nodes.join(config).display().to_string(), "--keys", &k, "--secure"]);
        a.extend(s(&["--connect", at]));
        a.extend(s(extra));
        a
    };
    let own = |config: &str, extra: &[&str]| own_at(config, "tls/10.77.0.3:7447", extra);
    let consensus_args = own("consensus-consensus.toml", &["--log", &log]);
    hosts.spawn_program(&sibling("vlaguard-consensus"), "c", "consensus", &consensus_args, &logs);
    for o in ["o0", "o1", "o2"] {
        let args = own(&format!("observer-{o}.toml"), &[]);
        hosts.spawn_program(&sibling("vlaguard-observer"), "c", &format!("observer-{o}"), &args, &logs);
    }
    for r in ["r0", "r1"] {
        let args = own_at(&format!("agent-{r}.toml"), "tls/10.77.0.2:7447", &[]);
        hosts.spawn_program(&sibling("vlaguard-agent"), "b", &format!("agent-{r}"), &args, &logs);
    }
    // The verifier re-runs the policy: a libtorch host, beside the agents.
    let args = own_at("verifier-v0.toml", "tls/10.77.0.2:7447", &[]);
    hosts.spawn_program(&sibling("vlaguard-verifier"), "b", "verifier-v0", &args, &logs);
    let world_args = own_at("world-world.toml", "tls/10.77.0.1:7447", &["--json", &world_json]);
    hosts.spawn_program(&sibling("vlaguard-world"), "a", "world", &world_args, &logs);

    let started = Instant::now();
    let world = hosts.children.len() - 1;
    let status = loop {
        if let Some(st) = hosts.children[world].1.try_wait().unwrap() {
            break st;
        }
        let tail = || std::fs::read_to_string(logs.join("world.log")).unwrap_or_default();
        assert!(started.elapsed() < Duration::from_secs(240), "the three-host fleet did not finish:\n{}", tail());
        std::thread::sleep(Duration::from_millis(100));
    };
    let wall = started.elapsed();
    assert!(
        status.success(),
        "the world failed:\n{}",
        std::fs::read_to_string(logs.join("world.log")).unwrap_or_default()
    );
    // Stop the rest (SIGINT: each closes its session), and check none had failed.
    for (name, c) in &mut hosts.children {
        let _ = Command::new("kill").args(["-INT", &c.id().to_string()]).stderr(Stdio::null()).status();
        let deadline = Instant::now() + Duration::from_secs(10);
        while c.try_wait().unwrap().is_none() && Instant::now() < deadline {
            std::thread::sleep(Duration::from_millis(20));
        }
        if let Some(st) = c.try_wait().unwrap() {
            assert!(st.success() || st.code().is_none(), "{name} exited with {st:?}");
        }
    }
    let world: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("world.json")).unwrap()).unwrap();
    let success = world["episodes"][0]["success"].clone();
    let audit = Command::new(BIN).arg("audit").arg(&log).output().unwrap();
    let said = String::from_utf8_lossy(&audit.stdout).to_string();
    assert!(audit.status.success(), "{said}{}", String::from_utf8_lossy(&audit.stderr));

    // The same fleet on one host, without the faults (the baseline).
    let one = Command::new(BIN)
        .args([
            "fleet",
            "up",
            &plain.display().to_string(),
            "--secure",
            "--out",
            &dir.join("one").display().to_string(),
        ])
        .output()
        .unwrap();
    assert!(one.status.success(), "{}", String::from_utf8_lossy(&one.stderr));
    let report: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("one/report.json")).unwrap()).unwrap();
    let one_flag = |i: usize| report["robots_report"][i]["first_flagged"]["0"].as_u64();
    let one_success: Vec<bool> =
        (0..2).map(|i| report["robots_report"][i]["success"]["0"].as_bool().unwrap_or(false)).collect();
    println!(
        "three hosts, 5% loss + 50 ms: r1 flagged at tick {:?}, r0 {:?}, success {success}, {} ticks in {:.1} s | one host: r1 {:?}, r0 {:?}, success {one_success:?}",
        flagged(&said, "r1"),
        flagged(&said, "r0"),
        world["ticks"],
        wall.as_secs_f64(),
        one_flag(1),
        one_flag(0)
    );
    assert!(flagged(&said, "r1").is_some(), "the VASA robot went unflagged across hosts:\n{said}");
    assert_eq!(flagged(&said, "r0"), None, "the clean robot was flagged across hosts:\n{said}");
    assert!(one_flag(1).is_some() && one_flag(0).is_none(), "{report}");
    drop(hosts);
    std::fs::remove_dir_all(&dir).ok();
}
