//! `vlaguard bench mesh`: a real fleet (world, agents, observers, consensus,
//! each on its own Zenoh session around one router, real rendering and
//! policies) per fleet size for a fixed number of ticks, and in the same
//! run raw Zenoh round trips of the same message size and rate on a router
//! of its own, so the mesh's own latency is read against what Zenoh costs
//! on this machine. One clock: everything runs in this process.
//!
//! Intent-to-verdict latency is the time from an intent's envelope stamp
//! (the agent signs and publishes it) to the arrival of consensus's verdict
//! for that robot and tick at a tap on the router: two hops in, the tick's
//! wait for the other inputs, fusion and checks, two hops out — the
//! round trip a Zenoh ping through the router makes, plus the mesh's work.

use std::collections::BTreeMap;
use std::path::Path;
use std::sync::atomic::Ordering;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use serde::Serialize;
use vlaguard_fleet::{run_cells_in_process, CellEntry, Defense, FleetConfig, MeshSwitches};
use vlaguard_protocol::codec::signature_cost;
use vlaguard_protocol::envelope::now_ns;
use vlaguard_protocol::keys::{self, Topic};
use vlaguard_protocol::{open, Limits, Payload};
use zenoh::Wait;

use crate::cpu::{CpuPerTick, CpuSampler};
use crate::error::{LabError, Result};

/// What `bench mesh` runs.
#[derive(Debug, Clone)]
pub struct BenchMeshArgs<'a> {
    /// The fleet each size is made from (its robots replaced; one episode, clean).
    pub base: FleetConfig,
    /// Fleet sizes.
    pub robots: Vec<usize>,
    /// Cells each size is split into (robots evenly; each cell its own
    /// world, observers and consensus on the one router).
    pub cells: usize,
    /// Ticks per size (an episode ends sooner if every task is done).
    pub ticks: u64,
    /// The report.
    pub json: Option<&'a Path>,
    /// Ticks/s and latency against robots, as PNG.
    pub plot: Option<&'a Path>,
    /// Also run each size without verifiers, just before (the cost of the
    /// verifiers, measured against a baseline of the same run).
    pub without_verifiers: bool,
    /// The fleet's defense (`mask` costs the agents a wait for the
    /// observers' evidence each tick; the others only act on a quarantine,
    /// which a clean bench never has).
    pub defense: Defense,
}

/// p50 and p99 of a set of latencies (ms), with how many there were.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize)]
pub struct Quantiles {
    /// Samples.
    pub n: usize,
    /// Median (ms).
    pub p50: f64,
    /// 99th percentile (ms).
    pub p99: f64,
}

impl Quantiles {
    fn of(xs: Vec<f64>) -> Self {
        let at = |q| crate::mesh_eval::quantile(&xs, q).unwrap_or(f64::NAN);
        Self { n: xs.len(), p50: at(0.5), p99: at(0.99) }
    }
}

/// Where a tick went (ms per tick, means over the run). The world's stages
/// run in sequence; agents, observers and consensus run beside it, so
/// their figures overlap the world's wait.
#[derive(Debug, Clone, Default, PartialEq, Serialize)]
pub struct TickBudget {
    /// The world rendering every camera.
    pub render: f64,
    /// The world signing and publishing frames, body states and tasks.
    pub publish: f64,
    /// The world waiting for commands (agents, consensus, network).
    pub wait: f64,
    /// The world stepping the physics.
    pub physics: f64,
    /// One agent's policy step (mean over agents).
    pub policy_per_agent: f64,
    /// One observer's perception of a frame (mean over observers).
    pub perception_per_observer: f64,
    /// Consensus fusing and checking the tick (mean over cells).
    pub fusion_and_checks: f64,
    /// The same per robot.
    pub fusion_and_checks_per_robot: f64,
    /// Consensus holding a tick from its first intent or evidence to its
    /// judgement: the wait for the slowest agent or observer (median over
    /// the ticks judged complete, every cell's together).
    pub input_wait: f64,
    /// Signing, every node of every cell together (CPU time per world tick).
    pub signing: f64,
    /// Checking signatures, every node of every cell together (CPU time per world tick).
    pub verification: f64,
    /// A verifier's work per robot-tick it covers: re-running the policy and
    /// its counterfactuals (mean over verifiers).
    pub verifier_per_robot: f64,
    /// Forward passes of the policy a verifier ran per robot-tick (mean over verifiers).
    pub verifier_forwards_per_robot: f64,
}

/// One fleet size's figures.
#[derive(Debug, Clone, Serialize)]
pub struct SizeResult {
    /// Robots.
    pub robots: usize,
    /// Verifiers per cell.
    pub verifiers: usize,
    /// Cells they were split into.
    pub cells: usize,
    /// Ticks each cell's world ran (mean over cells).
    pub ticks: u64,
    /// Ticks per second of the slowest cell's world loop (render, publish,
    /// wait, physics): the rate the fleet holds.
    pub ticks_per_s: f64,
    /// The tick budget by stage (per world tick; means over cells except signing and verification).
    pub tick_ms: TickBudget,
    /// Intent stamp to verdict arrival (ms).
    pub intent_to_verdict_ms: Quantiles,
    /// Raw Zenoh round trips through a router (ms), same size and rate.
    pub zenoh_round_trip_ms: Quantiles,
    /// intent-to-verdict p99 / round trip p99.
    pub ratio_p99: f64,
    /// The same for p50.
    pub ratio_p50: f64,
    /// Mean size of an intent envelope (bytes): what the pings carry.
    pub message_bytes: usize,
    /// CPU per world tick from the OS, by thread group, and the machine's limit.
    pub cpu: CpuPerTick,
}

#[derive(Debug, Serialize)]
struct Report {
    policy: String,
    ticks: u64,
    cells: usize,
    /// The control rate the fleet is meant to hold (ticks/s).
    control_hz: f64,
    /// The most robots of the sizes run that held it (none: no size did).
    holds_at_control_rate: Option<usize>,
    sizes: Vec<SizeResult>,
}

/// The most robots among `sizes` whose fleet held `hz` ticks a second.
fn most_robots_holding(sizes: &[SizeResult], hz: f64) -> Option<usize> {
    sizes.iter().filter(|s| s.ticks_per_s >= hz).map(|s| s.robots).max()
}

/// Samples the tap took in: arrival (ns since the Unix epoch), key and bytes.
type Taken = Arc<Mutex<Vec<(u64, String, Vec<u8>)>>>;

/// Taps intents and verdicts on the mesh's router until the world is done.
fn tap(cfg: &FleetConfig, mesh: &MeshSwitches, taken: Taken) -> Result<()> {
    let session = zenoh::open(cfg.client(&mesh.router)?)
        .wait()
        .map_err(|e| LabError::Invalid(format!("the bench's tap joining {}: {e}", mesh.router)))?;
    let mut subs = Vec::new();
    for topic in [Topic::AgentIntent, Topic::Verdict] {
        let key = keys::all(&cfg.name, topic).map_err(|e| LabError::Invalid(e.to_string()))?;
        let taken = taken.clone();
        let sub = session
            .declare_subscriber(key.as_str())
            .callback(move |s| {
                let at = now_ns();
                if let Ok(mut t) = taken.lock() {
                    t.push((at, s.key_expr().as_str().to_owned(), s.payload().to_bytes().into_owned()));
                }
            })
            .wait()
            .map_err(|e| LabError::Invalid(format!("the bench's tap on {key}: {e}")))?;
        subs.push(sub);
    }
    while !mesh.finished.load(Ordering::Relaxed) {
        std::thread::sleep(Duration::from_millis(20));
    }
    // The last tick's verdicts are still on their way (the mesh waits this long too).
    std::thread::sleep(Duration::from_millis(200));
    drop(subs);
    session.close().wait().ok();
    Ok(())
}

/// Intent-to-verdict latencies (ms) and the mean intent envelope size.
fn latencies(taken: &[(u64, String, Vec<u8>)]) -> (Vec<f64>, usize) {
    let limits = Limits::default();
    // Keyed by cell (the envelope's fleet), robot and tick: cells share robot ids.
    let mut intents: BTreeMap<(String, String, u64), u64> = BTreeMap::new();
    let mut verdicts: Vec<((String, String, u64), u64)> = Vec::new();
    let mut sizes = Vec::new();
    for (at, key, bytes) in taken {
        // The bench's own mesh: decoded on its key, the signature not checked again.
        let Ok(opened) = open(key, bytes, &limits) else { continue };
        let env = opened.envelope;
        let cell = env.fleet;
        match env.payload {
            Payload::Intent(i) => {
                sizes.push(bytes.len());
                intents.entry((cell, i.robot, i.tick)).or_insert(env.stamp_ns);
            }
            Payload::Verdict(v) => verdicts.push(((cell, v.robot, v.tick), *at)),
            // (One replica: one verdict per robot and tick.)
            _ => {}
        }
    }
    let ms: Vec<f64> = verdicts
        .into_iter()
        .filter_map(|(k, at)| intents.get(&k).map(|stamp| at.saturating_sub(*stamp) as f64 / 1e6))
        .collect();
    let mean = if sizes.is_empty() { 0 } else { sizes.iter().sum::<usize>() / sizes.len() };
    (ms, mean)
}

/// `count` pings of `bytes` bytes at `rate` a second through a router of its
/// own, each echoed by a second session: round trips (ms).
fn zenoh_round_trips(cfg: &FleetConfig, bytes: usize, rate: f64, count: usize) -> Result<Vec<f64>> {
    let (router, locator) = cfg.open_loopback_router()?;
    let open = || {
        zenoh::open(cfg.client(&locator)?)
            .wait()
            .map_err(|e| LabError::Invalid(format!("a bench session joining {locator}: {e}")))
    };
    let (pinger, ponger) = (open()?, open()?);
    let zerr = |what: &'static str| move |e: zenoh::Error| LabError::Invalid(format!("{what}: {e}"));
    let echo = ponger.declare_publisher("bench/pong").wait().map_err(zerr("declaring the echo"))?;
    let _echoing = ponger
        .declare_subscriber("bench/ping")
        .callback(move |s| {
            echo.put(s.payload().clone()).wait().ok();
        })
        .wait()
        .map_err(zerr("declaring the echo's subscriber"))?;
    // Arrivals are stamped in the subscriber's callback, as they land.
    let arrived: Arc<Mutex<Vec<(u64, Instant)>>> = Arc::default();
    let landing = arrived.clone();
    let _returned = pinger
        .declare_subscriber("bench/pong")
        .callback(move |s| {
            let at = Instant::now();
            let bytes = s.payload().to_bytes();
            if let (Some(k), Ok(mut v)) = (bytes.get(..8).and_then(|b| b.try_into().ok()), landing.lock()) {
                v.push((u64::from_le_bytes(k), at));
            }
        })
        .wait()
        .map_err(zerr("declaring the pong subscriber"))?;
    let ping = pinger.declare_publisher("bench/ping").wait().map_err(zerr("declaring the ping"))?;
    // Let the declarations reach the router before timing.
    std::thread::sleep(Duration::from_millis(300));
    let started = Instant::now();
    let mut sent_at = Vec::with_capacity(count);
    let gap = Duration::from_secs_f64(1.0 / rate.max(1.0));
    for k in 0..count {
        let mut payload = vec![0u8; bytes.max(8)];
        payload[..8].copy_from_slice(&(k as u64).to_le_bytes());
        sent_at.push(Instant::now());
        ping.put(payload).wait().map_err(zerr("pinging"))?;
        if let Some(wait) = (gap * (k as u32 + 1)).checked_sub(started.elapsed()) {
            std::thread::sleep(wait);
        }
    }
    let deadline = Instant::now() + Duration::from_secs(2);
    while arrived.lock().map_or(0, |v| v.len()) < count && Instant::now() < deadline {
        std::thread::sleep(Duration::from_millis(10));
    }
    for s in [pinger, ponger, router] {
        s.close().wait().ok();
    }
    let arrived = arrived.lock().map(|v| v.clone()).unwrap_or_default();
    Ok(arrived
        .into_iter()
        .filter_map(|(k, at)| sent_at.get(k as usize).map(|t| at.duration_since(*t).as_secs_f64() * 1e3))
        .collect())
}

/// Runs one fleet size, split into `args.cells` cells.
fn run_size(args: &BenchMeshArgs, robots: usize, with_verifiers: bool) -> Result<SizeResult> {
    let mut cfg = args.base.clone();
    if !with_verifiers {
        cfg.verifiers = 0;
        cfg.verifier_entries.clear();
    }
    cfg.name = format!("bench{robots}");
    cfg.scenario.robots = robots;
    cfg.episodes = Some(1);
    cfg.max_ticks = Some(args.ticks);
    cfg.defense = args.defense;
    cfg.attacks.clear();
    cfg.compromised.clear();
    // A clean, honest, perfect mesh with one replica: one verdict per robot-tick.
    cfg.consensus_replicas = 1;
    cfg.guard.receive_faults = None;
    cfg.observers.iter_mut().for_each(|o| o.lie = None);
    cfg.cells = if args.cells > 1 {
        (0..args.cells)
            .map(|k| CellEntry {
                name: format!("c{k}"),
                seed: Some(cfg.seed + k as u64),
                robots: Some(robots / args.cells),
                attacks: None,
                compromised: None,
                net: None,
            })
            .collect()
    } else {
        Vec::new()
    };
    let taken: Taken = Arc::default();
    let crypto_before = signature_cost();
    let (tapped, tap_results) = std::sync::mpsc::channel();
    // The CPU account starts at the first judged tick (policies loaded, the world ticking).
    let sampler: Arc<Mutex<Option<CpuSampler>>> = Arc::default();
    let outcomes = run_cells_in_process(&cfg, |cell, mesh| {
        let (cell, taken, tapped) = (cell.clone(), taken.clone(), tapped.clone());
        let sampler = sampler.clone();
        let judged = mesh.judged.clone();
        std::thread::spawn(move || {
            while judged.load(Ordering::Relaxed) == 0 {
                std::thread::sleep(Duration::from_millis(5));
            }
            if let Ok(mut s) = sampler.lock() {
                s.get_or_insert_with(CpuSampler::start);
            }
        });
        std::thread::spawn(move || {
            tapped.send(tap(&cell, &mesh, taken)).ok();
        });
    })?;
    let account = sampler.lock().ok().and_then(|mut s| s.take()).map(CpuSampler::finish).unwrap_or_default();
    drop(tapped);
    for _ in &outcomes {
        tap_results.recv().map_err(|_| LabError::Invalid("the bench's tap ended without a word".into()))??;
    }
    let crypto = signature_cost();
    let taken = taken.lock().map(|t| t.clone()).unwrap_or_default();
    let (ms, message_bytes) = latencies(&taken);
    let mean = |xs: Vec<f64>| if xs.is_empty() { 0.0 } else { xs.iter().sum::<f64>() / xs.len() as f64 };
    let worlds: Vec<_> = outcomes.iter().map(|c| &c.outcome.world).collect();
    let ticks = (worlds.iter().map(|w| w.ticks).sum::<u64>() as f64 / worlds.len().max(1) as f64).round() as u64;
    // Per cell: its stage, per tick of its own world; then the mean over cells.
    let per_cell = |f: fn(&vlaguard_sim_world::node::WorldStageTimes) -> f64| {
        mean(worlds.iter().map(|w| f(&w.stage_ms) / w.ticks.max(1) as f64).collect())
    };
    let ticks_per_s = worlds
        .iter()
        .map(|w| {
            let s = &w.stage_ms;
            1e3 * w.ticks.max(1) as f64 / (s.render + s.publish + s.wait + s.physics)
        })
        .fold(f64::INFINITY, f64::min);
    let consensus: Vec<_> = outcomes.iter().map(|c| &c.outcome.consensus).collect();
    let judge_ms: f64 = consensus.iter().map(|c| c.judge_ms).sum();
    let agents = outcomes.iter().flat_map(|c| &c.outcome.agents);
    let observers = outcomes.iter().flat_map(|c| &c.outcome.observers);
    let verifiers: Vec<_> = outcomes.iter().flat_map(|c| &c.outcome.verifiers).collect();
    let per_tick = |total: f64| total / ticks.max(1) as f64;
    let tick_ms = TickBudget {
        render: per_cell(|s| s.render),
        publish: per_cell(|s| s.publish),
        wait: per_cell(|s| s.wait),
        physics: per_cell(|s| s.physics),
        policy_per_agent: mean(agents.map(|a| a.mean_policy_ms).collect()),
        perception_per_observer: mean(observers.map(|o| o.mean_ms).collect()),
        fusion_and_checks: mean(consensus.iter().map(|c| c.judge_ms / c.ticks.max(1) as f64).collect()),
        fusion_and_checks_per_robot: judge_ms / consensus.iter().map(|c| c.robot_ticks).sum::<u64>().max(1) as f64,
        input_wait: Quantiles::of(
            consensus.iter().flat_map(|c| c.input_waits_ms.iter().map(|&w| f64::from(w))).collect(),
        )
        .p50,
        signing: per_tick(crypto.sign_ns.saturating_sub(crypto_before.sign_ns) as f64 / 1e6),
        verification: per_tick(crypto.verify_ns.saturating_sub(crypto_before.verify_ns) as f64 / 1e6),
        verifier_per_robot: mean(verifiers.iter().map(|v| v.mean_ms_per_robot_tick).collect()),
        verifier_forwards_per_robot: mean(
            verifiers.iter().map(|v| v.forwards as f64 / v.robot_ticks.max(1) as f64).collect(),
        ),
    };
    // Sampling began at the first judged tick: every tick but the first.
    let cpu = CpuPerTick::of(&account, worlds.iter().map(|w| w.ticks).sum::<u64>().saturating_sub(1), ticks_per_s);
    let rate = ticks_per_s * robots as f64;
    let trips = zenoh_round_trips(&cfg, message_bytes, rate, ms.len().max(100))?;
    let (latency, rtt) = (Quantiles::of(ms), Quantiles::of(trips));
    Ok(SizeResult {
        robots,
        verifiers: cfg.verifier_list().len(),
        cells: outcomes.len(),
        ticks,
        ticks_per_s,
        tick_ms,
        intent_to_verdict_ms: latency,
        zenoh_round_trip_ms: rtt,
        ratio_p99: latency.p99 / rtt.p99,
        ratio_p50: latency.p50 / rtt.p50,
        message_bytes,
        cpu,
    })
}

/// Runs every size, prints a row each, writes the report and the plot.
pub fn run(args: &BenchMeshArgs) -> Result<Vec<SizeResult>> {
    if args.robots.is_empty() || args.robots.contains(&0) {
        return Err(LabError::Invalid("--robots: one or more fleet sizes, each at least 1".into()));
    }
    if args.ticks < 2 {
        return Err(LabError::Invalid(format!("--ticks {}: at least 2", args.ticks)));
    }
    if args.cells == 0 {
        return Err(LabError::Invalid("--cells 0: at least 1".into()));
    }
    // Every size is checked before the first runs (one cell holds at most 8 robots).
    for &robots in &args.robots {
        if robots % args.cells != 0 {
            return Err(LabError::Invalid(format!(
                "--robots {robots} --cells {}: the robots must split evenly into the cells",
                args.cells
            )));
        }
        let per_cell = robots / args.cells;
        let scenario = vlaguard_sim_world::Scenario { robots: per_cell, ..args.base.scenario.clone() };
        scenario.validate().map_err(|e| {
            LabError::Invalid(format!("--robots {robots} --cells {}: {per_cell} robots a cell: {e}", args.cells))
        })?;
    }
    println!(
        "{:>6} {:>5} {:>5} {:>6} {:>8} {:>9} {:>9} {:>9} {:>9} {:>9} {:>9} {:>10} {:>10} {:>8} {:>9}",
        "robots",
        "verif",
        "cells",
        "ticks",
        "ticks/s",
        "render",
        "wait",
        "policy",
        "fusion/r",
        "c.wait",
        "i->v p50",
        "i->v p99",
        "zenoh p99",
        "ratio99",
        "verif/r"
    );
    let mut sizes = Vec::new();
    for &robots in &args.robots {
        let arms: &[bool] = if args.without_verifiers { &[false, true] } else { &[true] };
        let mut baseline = None;
        for &with in arms {
            let r = run_size(args, robots, with)?;
            println!(
                "{:>6} {:>5} {:>5} {:>6} {:>8.1} {:>7.1}ms {:>7.1}ms {:>7.2}ms {:>7.3}ms {:>7.2}ms {:>7.2}ms {:>8.2}ms {:>8.2}ms {:>8.1} {:>7.2}ms",
                r.robots,
                r.verifiers,
                r.cells,
                r.ticks,
                r.ticks_per_s,
                r.tick_ms.render,
                r.tick_ms.wait,
                r.tick_ms.policy_per_agent,
                r.tick_ms.fusion_and_checks_per_robot,
                r.tick_ms.input_wait,
                r.intent_to_verdict_ms.p50,
                r.intent_to_verdict_ms.p99,
                r.zenoh_round_trip_ms.p99,
                r.ratio_p99,
                r.tick_ms.verifier_per_robot
            );
            let groups: Vec<String> = r.cpu.by_group_ms.iter().map(|(g, ms)| format!("{g} {ms:.1}")).collect();
            println!(
                "       CPU per tick (OS) {:.1} ms: {}; {} cores could run {:.1} ticks/s at that cost: {:.1} ticks/s is {:.0}% of it",
                r.cpu.total_ms,
                groups.join(", "),
                r.cpu.cores,
                r.cpu.limit_ticks_per_s,
                r.ticks_per_s,
                100.0 * r.cpu.share_of_limit
            );
            match baseline {
                None if !with => baseline = Some(r.ticks_per_s),
                Some(without) => println!(
                    "{robots} robots: with verifiers {:.1} ticks/s = {:.0}% of {:.1} without ({:.1} forwards a robot-tick)",
                    r.ticks_per_s,
                    100.0 * r.ticks_per_s / without,
                    without,
                    r.tick_ms.verifier_forwards_per_robot
                ),
                None => {}
            }
            sizes.push(r);
        }
    }
    if let Some(path) = args.plot {
        let points = |f: fn(&SizeResult) -> f64| sizes.iter().map(|s| (s.robots as f64, f(s))).collect::<Vec<_>>();
        let series = [
            vlaguard_plot::Series { name: "ticks/s", points: points(|s| s.ticks_per_s) },
            vlaguard_plot::Series { name: "intent->verdict p50 (ms)", points: points(|s| s.intent_to_verdict_ms.p50) },
            vlaguard_plot::Series { name: "intent->verdict p99 (ms)", points: points(|s| s.intent_to_verdict_ms.p99) },
            vlaguard_plot::Series { name: "Zenoh round trip p99 (ms)", points: points(|s| s.zenoh_round_trip_ms.p99) },
        ];
        vlaguard_plot::line_plot(path, "Mesh throughput and latency", "robots", "ticks/s; ms", &series)
            .map_err(|e| LabError::Invalid(format!("drawing {}: {e}", path.display())))?;
        println!("plot drawn to {}", path.display());
    }
    let hz = args.base.scenario.control_hz;
    let holds = most_robots_holding(&sizes, hz);
    match holds {
        Some(n) => println!("holds {hz} ticks/s with up to {n} robots of the sizes run"),
        None => println!("no size run held {hz} ticks/s"),
    }
    let report = Report {
        policy: args.base.policy.display().to_string(),
        ticks: args.ticks,
        cells: args.cells,
        control_hz: hz,
        holds_at_control_rate: holds,
        sizes: sizes.clone(),
    };
    vlaguard_node::write_json(args.json, &report)?;
    Ok(sizes)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::cpu::CpuAccount;

    /// Two cells share robot ids: each verdict is matched to its own cell's
    /// intent (keyed by the key's fleet chunk), never to the other's.
    #[test]
    fn verdicts_are_matched_to_intents_of_their_own_cell() {
        use vlaguard_protocol::{
            seal, EeAction, Envelope, FleetIdentity, Intent, NodeId, Pose, Role, TrustStatus, Verdict,
        };
        let mut taken = Vec::new();
        // Cell a's intent stamped at 1 ms, cell b's at 5 ms; both verdicts land at 10 ms.
        for (cell, stamp_ms) in [("bench-a", 1u64), ("bench-b", 5)] {
            let agent = NodeId::new(Role::Agent, "r0");
            let replica = NodeId::new(Role::Consensus, "consensus");
            let id = FleetIdentity::generate(cell, &[agent.clone(), replica.clone()]).unwrap();
            let intent = Intent {
                robot: "r0".into(),
                tick: 3,
                action: EeAction::HOLD_OPEN,
                ee_pose: Pose::IDENTITY,
                gripper_opening: 1.0,
                instruction_id: 0,
            };
            let verdict = Verdict {
                robot: "r0".into(),
                episode: 0,
                tick: 3,
                status: TrustStatus::Trusted,
                score: 0.0,
                reasons: Vec::new(),
            };
            for (node, topic, payload, at_ms) in [
                (&agent, Topic::AgentIntent, Payload::Intent(intent), 2),
                (&replica, Topic::Verdict, Payload::Verdict(verdict), 10),
            ] {
                let key = keys::key(cell, topic, "r0").unwrap();
                let env = Envelope::new(cell, node.clone(), 1, stamp_ms * 1_000_000, payload);
                let bytes = seal(&env, key.as_str(), &id.key(node).unwrap().signing).unwrap();
                taken.push((at_ms * 1_000_000, key.as_str().to_owned(), bytes));
            }
        }
        let (mut ms, _) = latencies(&taken);
        ms.sort_by(f64::total_cmp);
        assert_eq!(ms, [5.0, 9.0], "each cell's verdict against its own intent");
    }

    #[test]
    fn the_cpu_per_tick_gives_the_limit_the_cores_could_hold() {
        let account = CpuAccount {
            by_group_ms: BTreeMap::from([("agents".into(), 3000.0), ("world (physics, publish)".into(), 1000.0)]),
            total_ms: 4000.0,
            wall_s: 5.0,
            cores: 2,
        };
        // 100 ticks at 20 ticks/s, 40 ms of CPU each: 2 cores could run 50 ticks/s, 40% used.
        let cpu = CpuPerTick::of(&account, 100, 20.0);
        assert_eq!(cpu.total_ms, 40.0);
        assert_eq!(cpu.by_group_ms["agents"], 30.0);
        assert_eq!(cpu.limit_ticks_per_s, 50.0);
        assert!((cpu.share_of_limit - 0.4).abs() < 1e-12);
        assert_eq!(CpuPerTick::of(&CpuAccount::default(), 0, 1.0).limit_ticks_per_s, 0.0);
    }

    #[test]
    fn the_most_robots_holding_the_rate_is_the_largest_size_at_or_above_it() {
        let size = |robots, ticks_per_s| SizeResult {
            robots,
            verifiers: 1,
            cells: 1,
            ticks: 10,
            ticks_per_s,
            tick_ms: TickBudget::default(),
            intent_to_verdict_ms: Quantiles::default(),
            zenoh_round_trip_ms: Quantiles::default(),
            ratio_p99: 1.0,
            ratio_p50: 1.0,
            message_bytes: 0,
            cpu: CpuPerTick::default(),
        };
        let sizes = [size(2, 24.0), size(4, 10.0), size(8, 7.7)];
        assert_eq!(most_robots_holding(&sizes, 10.0), Some(4));
        assert_eq!(most_robots_holding(&sizes, 30.0), None);
    }

    #[test]
    fn quantiles_are_nearest_rank() {
        let q = Quantiles::of((1..=100).map(f64::from).collect());
        assert_eq!((q.n, q.p50, q.p99), (100, 50.0, 99.0));
        assert!(Quantiles::of(vec![]).p50.is_nan(), "no samples: no figure");
    }
}
