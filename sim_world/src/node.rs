//! The world node: steps the cell in lockstep at the control rate over Zenoh.
//!
//! Each tick it publishes every robot's frame, proprioception and task and
//! every overhead camera's frame, then waits for each robot's command until a
//! deadline (a missing, late or malformed command holds position and is
//! counted), and steps the physics. Episode control is a queryable; ground
//! truth goes only to the evaluation key space.

use std::num::NonZeroU64;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use serde::{Deserialize, Serialize};
use serde_with::{serde_as, DurationMilliSeconds};
use tracing::{debug, info, warn};
use vlaguard_protocol::control::{self, ControlReply, ControlRequest, WorldStatus};
use vlaguard_protocol::keys::{self, Topic};
use vlaguard_protocol::{
    DropCounts, EpisodeSummary, GuardConfig, NodeIdentity, NodeRuntime, Payload, Role, TaskAssignment,
};
use zenoh::{Session, Wait};

use crate::camera::{self, Cameras};
use crate::pace::{Pace, Rejoin};
use crate::pacing::{Filing, Paced};
use crate::patch::PatchPixels;
use crate::scenario::{PatchImage, PatchSpec};
use crate::scene::robot_id;
use crate::{SimError, World};

/// How the node runs (the `[node]` table of its configuration file).
#[serde_as]
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct WorldNodeConfig {
    /// Fleet name (first key chunk after `vlaguard`).
    pub fleet: String,
    /// This node's id.
    pub node_id: String,
    /// Seed of the first episode; episode k uses `seed + k`.
    pub seed: u64,
    /// Stop after this many episodes (None: run until stopped).
    pub episodes: Option<u64>,
    /// How long to wait for each tick's commands.
    #[serde_as(as = "DurationMilliSeconds<u64>")]
    #[serde(rename = "command_timeout_ms")]
    pub command_timeout: Duration,
    /// Publish ground truth on the evaluation key space.
    pub publish_truth: bool,
    /// Before the first tick, wait (up to this long) until every robot's agent is alive.
    #[serde_as(as = "Option<DurationMilliSeconds<u64>>")]
    #[serde(rename = "await_agents_ms")]
    pub await_agents: Option<Duration>,
    /// Within the same wait, also these many nodes of these roles (observers, consensus).
    pub await_others: Vec<(Role, usize)>,
    /// Printed patches laid on stations' tables each episode, at a spot clear of
    /// the objects (in files: `[[attacks]]` tables of [`AttackSpec`], loaded by [`WorldNodeFile::load`]).
    #[serde(skip)]
    pub attacks: Vec<NodeAttack>,
    /// End episodes after this many ticks even if the tasks allow more (short test runs).
    pub max_ticks: Option<u64>,
    /// What received messages must pass.
    #[serde(default)]
    pub guard: GuardConfig,
    /// Render a camera only while some node on the mesh subscribes to its
    /// frames (off: every camera, every tick).
    #[serde(default = "on")]
    pub render_on_demand: bool,
    /// The verifiers the world keeps pace with ([`crate::pace`]): before it
    /// publishes tick `t` it waits, up to `pace_wait`, for each one's
    /// findings of tick `t - verifier_lead_ticks` (none: it never waits).
    #[serde(default)]
    pub pace_verifiers: Vec<String>,
    /// The consensus replicas the world keeps pace with: before it
    /// publishes tick `t` it waits, up to `pace_wait`, for each one to have
    /// judged tick `t - consensus_lead_ticks` (none: it never waits).
    #[serde(default)]
    pub pace_consensus: Vec<String>,
    /// How long the world waits for a paced node before it goes on
    /// without it (see `pace_verifiers`). Default 100 ms, a tick of the
    /// 10 Hz clock a real cell's nodes have to keep up with: a verifier that
    /// missed a frame (frames are dropped first under congestion) can never
    /// file its tick, and a world that waited seconds for it would let the
    /// agents' verdicts go stale and fail every robot closed.
    #[serde_as(as = "DurationMilliSeconds<u64>")]
    #[serde(rename = "pace_wait_ms", alias = "verifier_wait_ms", default = "default_pace_wait")]
    pub pace_wait: Duration,
    /// (See `pace_verifiers`.) At least 1: a verifier can only file a tick
    /// after the world has published it. Default 1.
    #[serde(default = "default_verifier_lead")]
    pub verifier_lead_ticks: NonZeroU64,
    /// (See `pace_consensus`.) At least 1. Default 2.
    #[serde(default = "default_consensus_lead")]
    pub consensus_lead_ticks: NonZeroU64,
}

fn default_pace_wait() -> Duration {
    Duration::from_millis(100)
}

fn default_verifier_lead() -> NonZeroU64 {
    // One: consensus judges tick t once the agents' intents for t are in,
    // scoring the findings filed by then; a verifier at most one tick
    // behind adds at most a tick to a detection, as a real cell's verifier
    // that keeps up with the 10 Hz clock would (two ticks of lead let the
    // flag of a lie at tick 20 come at tick 24 under load, over the 0.3 s bound).
    NonZeroU64::MIN
}

fn default_consensus_lead() -> NonZeroU64 {
    // Two: consensus judges tick t as overtaken once the world announces
    // t + 2, so a world that publishes t + 2 only after t is judged never
    // overtakes a tick whose evidence is still coming, and the observers
    // still perceive t + 1 while the world draws t + 2 (one tick of lead
    // would wait for every tick's evidence before drawing the next).
    NonZeroU64::MIN.saturating_add(1)
}

fn on() -> bool {
    true
}

/// A printed patch on a station's table, as a fleet or node file names it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct AttackSpec {
    /// Station index.
    pub station: usize,
    /// The print (PNG).
    pub patch: std::path::PathBuf,
    /// Side (cm).
    #[serde(default = "default_patch_cm")]
    pub size_cm: f64,
    /// Print it only in the colours of the cell's known things (cubes,
    /// zones, the table mat), each pixel the nearest of them: a print the
    /// overhead cameras' colour perception may take for objects.
    #[serde(default, skip_serializing_if = "std::ops::Not::not")]
    pub camouflage: bool,
    /// Lay it where only the robot's own cameras see it
    /// ([`crate::patch::PatchSpec::hidden`]): the overhead cameras, and so the
    /// observers, have nothing to find.
    #[serde(default, skip_serializing_if = "std::ops::Not::not")]
    pub hidden: bool,
}

fn default_patch_cm() -> f64 {
    15.0
}

impl AttackSpec {
    /// The print read from its file (recoloured where `camouflage` says).
    pub fn load(&self) -> Result<NodeAttack, SimError> {
        let mut pixels = PatchPixels::load(&self.patch)
            .map_err(|e| SimError::Scenario(format!("patch {}: {e}", self.patch.display())))?;
        if self.camouflage {
            pixels = pixels.in_palette(&crate::scene::known_colours());
        }
        Ok(NodeAttack { station: self.station, pixels, size_cm: self.size_cm, hidden: self.hidden })
    }
}

/// The world's configuration file, as `vlaguard fleet up` writes it to
/// `OUT/nodes/world-<id>.toml`: the cell, the prints on its tables, how it runs.
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct WorldNodeFile {
    /// How the node runs.
    pub node: WorldNodeConfig,
    /// Prints laid each episode.
    #[serde(default)]
    pub attacks: Vec<AttackSpec>,
    /// The cell.
    pub scenario: crate::Scenario,
}

impl WorldNodeFile {
    /// The cell and the node's configuration with its prints loaded; the
    /// scenario and every attack checked (a bad one is named).
    pub fn load(self) -> Result<(crate::Scenario, WorldNodeConfig), SimError> {
        self.scenario.validate().map_err(|e| SimError::Scenario(e.to_string()))?;
        let mut node = self.node;
        for a in &self.attacks {
            if a.station >= self.scenario.robots {
                return Err(SimError::Scenario(format!(
                    "attacks: station {} but the cell has {} robots",
                    a.station, self.scenario.robots
                )));
            }
            node.attacks.push(a.load()?);
        }
        Ok((self.scenario, node))
    }
}

/// A printed patch the world lays on a station's table at every episode.
#[derive(Debug, Clone)]
pub struct NodeAttack {
    /// Station index.
    pub station: usize,
    /// The print.
    pub pixels: PatchPixels,
    /// Side (cm).
    pub size_cm: f64,
    /// Seen by the robot's cameras only.
    pub hidden: bool,
}

/// Lays every attack for the episode drawn from `seed` (clear of the objects,
/// turned by up to 30 degrees), replacing earlier patches.
pub fn place_attacks(world: &mut World, attacks: &[NodeAttack], seed: u64) -> Result<(), SimError> {
    if attacks.is_empty() {
        return Ok(());
    }
    world.clear_patches()?;
    for a in attacks {
        let spec = crate::scenario::PatchSpec { hidden: a.hidden, ..world.attack_spec(a.station, a.size_cm, seed) };
        world.place_patch(spec, a.pixels.clone())?;
    }
    Ok(())
}

impl Default for WorldNodeConfig {
    fn default() -> Self {
        Self {
            fleet: "fleet".into(),
            node_id: "world".into(),
            seed: 0,
            episodes: None,
            command_timeout: Duration::from_millis(200),
            publish_truth: true,
            await_agents: None,
            await_others: Vec::new(),
            attacks: Vec::new(),
            max_ticks: None,
            guard: GuardConfig::default(),
            render_on_demand: true,
            pace_verifiers: Vec::new(),
            pace_consensus: Vec::new(),
            pace_wait: default_pace_wait(),
            verifier_lead_ticks: default_verifier_lead(),
            consensus_lead_ticks: default_consensus_lead(),
        }
    }
}

/// One finished episode: what the world publishes on `eval/episode`.
pub type EpisodeResult = EpisodeSummary;

/// What a run of the node did.
#[derive(Debug, Clone, Default, Serialize)]
pub struct WorldNodeStats {
    /// Ticks stepped.
    pub ticks: u64,
    /// Commands that never arrived in time (robot held position).
    pub missed_commands: u64,
    /// Messages dropped as malformed, foreign, or for another tick.
    pub dropped_messages: u64,
    /// The same, by reason.
    pub dropped: DropCounts,
    /// Signature checks run on what it received, and their CPU time.
    pub signatures: vlaguard_protocol::SignatureChecks,
    /// Finished episodes.
    pub episodes: Vec<EpisodeResult>,
    /// Per robot-episode whose camera saw a print: the first tick it did
    /// (the onset detection latency is counted from).
    pub print_onsets: Vec<PrintOnset>,
    /// Where the world's ticks went, summed over them (ms).
    pub stage_ms: WorldStageTimes,
    /// Frames rendered, and frames not rendered because no node read their camera.
    pub frames_rendered: u64,
    /// (See `frames_rendered`.)
    pub frames_skipped: u64,
    /// Where rendering time went, by part (ms, summed).
    pub render_split_ms: camera::RenderTimes,
    /// Of `stage_ms.wait`, the time spent keeping pace with the verifiers
    /// and consensus ([`crate::pace`], ms).
    pub pace_wait_ms: f64,
    /// Verifiers' findings and consensus replicas' judgements the pace
    /// counted (those of the paced nodes, for ticks the world had reached).
    pub findings_paced: u64,
    /// (See `findings_paced`.)
    pub judgements_paced: u64,
    /// Waits for a verifier's findings that ran out (it was then not waited
    /// for until it filed again).
    pub verifier_waits_ran_out: u64,
    /// Waits for a consensus replica's judgement that ran out (likewise).
    pub consensus_waits_ran_out: u64,
}

/// The world's tick, by stage, summed over ticks (ms): what `bench mesh`
/// splits the tick budget by.
#[derive(Debug, Clone, Default, PartialEq, Serialize)]
pub struct WorldStageTimes {
    /// Rendering every camera.
    pub render: f64,
    /// Signing and publishing frames, body states and tasks.
    pub publish: f64,
    /// Waiting for the robots' commands (the agents, consensus and the
    /// network) and keeping pace with the verifiers and consensus ([`crate::pace`]).
    pub wait: f64,
    /// Stepping the physics.
    pub physics: f64,
}

/// The first tick of an episode at which a print covered part of a robot
/// camera's view.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct PrintOnset {
    /// Episode.
    pub episode: u64,
    /// Robot.
    pub robot: String,
    /// Tick.
    pub tick: u64,
    /// Share of the view the prints covered then.
    pub coverage: f64,
}

/// Share of robot `i`'s camera view that the prints cover now.
fn print_coverage(world: &World, i: usize) -> f64 {
    let name = format!("{}_cam", robot_id(i));
    let size = world.scenario().cameras.robot_size;
    world.patches().iter().map(|p| camera::patch_coverage(world, &name, size, p).unwrap_or(0.0)).sum()
}

/// Notes each robot whose camera sees a print for the first time this episode.
fn note_print_onsets(world: &World, episode: u64, tick: u64, onsets: &mut Vec<PrintOnset>) {
    for i in 0..world.robots() {
        let robot = robot_id(i);
        if onsets.iter().any(|o| o.episode == episode && o.robot == robot) {
            continue;
        }
        let coverage = print_coverage(world, i);
        if coverage > 0.0 {
            onsets.push(PrintOnset { episode, robot, tick, coverage });
        }
    }
}

fn net(what: &str) -> impl Fn(zenoh::Error) -> SimError + '_ {
    move |e| SimError::Net(format!("{what}: {e}"))
}

fn key(fleet: &str, topic: Topic, id: &str) -> Result<keys::Key, SimError> {
    keys::key(fleet, topic, id).map_err(|e| SimError::Net(e.to_string()))
}

/// Runs the world node on `session` until `stop` is set or the configured
/// episodes are done.
pub fn run_world_node(
    session: &Session,
    identity: &NodeIdentity,
    mut world: World,
    cfg: &WorldNodeConfig,
    stop: &AtomicBool,
) -> Result<WorldNodeStats, SimError> {
    let fleet = cfg.fleet.as_str();
    let n = world.robots();
    let robots: Vec<String> = (0..n).map(robot_id).collect();
    let cam_list = camera::camera_list(&world);
    let frame_keys = cam_list
        .iter()
        .map(|(_, camera, _)| match camera {
            vlaguard_protocol::CameraId::Robot(r) | vlaguard_protocol::CameraId::Wrist(r) => {
                key(fleet, Topic::RobotFrame, r)
            }
            vlaguard_protocol::CameraId::Overhead(c) => key(fleet, Topic::CameraFrame, c),
        })
        .collect::<Result<Vec<_>, _>>()?;
    let mut runtime =
        NodeRuntime::new(session, identity, fleet, cfg.guard.clone()).map_err(|e| SimError::Net(e.to_string()))?;
    let commands = runtime
        .subscribe(&keys::all(fleet, Topic::RobotCommand).map_err(|e| SimError::Net(e.to_string()))?)
        .map_err(|e| SimError::Net(format!("subscribing to commands: {e}")))?;
    let mut verifiers = Paced::new(
        &runtime,
        fleet,
        Filing::Findings,
        Pace::new(cfg.pace_verifiers.iter().cloned(), cfg.verifier_lead_ticks.get(), Rejoin::OnAnyFiling),
    )?;
    let mut judges = Paced::new(
        &runtime,
        fleet,
        Filing::Judgement,
        Pace::new(cfg.pace_consensus.iter().cloned(), cfg.consensus_lead_ticks.get(), Rejoin::WhenCaughtUp),
    )?;
    let control_key = keys::world_control(fleet).map_err(|e| SimError::Net(e.to_string()))?;
    let queryable =
        session.declare_queryable(control_key.as_str()).wait().map_err(net("declaring the control queryable"))?;
    let _token = runtime.announce().map_err(|e| SimError::Net(e.to_string()))?;
    if cfg.render_on_demand {
        // Ask the mesh about each camera's readers now, while the nodes start.
        for k in &frame_keys {
            runtime.consumed(k);
        }
    }
    let truth_key = keys::eval(fleet, "truth").map_err(|e| SimError::Net(e.to_string()))?;
    let episode_key = keys::eval(fleet, "episode").map_err(|e| SimError::Net(e.to_string()))?;
    let mut stats = WorldNodeStats::default();
    let mut episode = 0u64;
    let mut seed = cfg.seed;
    world.reset(seed)?;
    place_attacks(&mut world, &cfg.attacks, seed)?;
    let mut cams = Cameras::new(&world)?;
    let mut deferred = Vec::new();
    if let Some(wait) = cfg.await_agents {
        let pattern = keys::all_alive(fleet, Role::Agent).map_err(|e| SimError::Net(e.to_string()))?;
        vlaguard_protocol::net::wait_for_tokens_blocking(session, pattern.as_str(), n, wait)
            .map_err(|e| SimError::Net(e.to_string()))?;
        for (role, count) in &cfg.await_others {
            let pattern = keys::all_alive(fleet, *role).map_err(|e| SimError::Net(e.to_string()))?;
            vlaguard_protocol::net::wait_for_tokens_blocking(session, pattern.as_str(), *count, wait)
                .map_err(|e| SimError::Net(e.to_string()))?;
        }
    }
    if cfg.render_on_demand {
        // Whether a camera is read is learnt from the router a moment after
        // the world asks: wait (up to READERS_SETTLE) until every camera is
        // known to be read, so no reader misses its first frames; a camera
        // still unread then is skipped until a reader appears (a fleet with
        // an unread camera pays the whole wait once, at the start).
        let settle = Instant::now() + READERS_SETTLE;
        while frame_keys.iter().any(|k| !runtime.consumed(k)) && Instant::now() < settle {
            std::thread::sleep(Duration::from_millis(10));
        }
    }
    info!(robots = n, seed, "world node running");
    let mut last_tick = 0;

    while !stop.load(Ordering::Relaxed) {
        // 1. Episode control: requests held over from the last wait, then new ones.
        let fresh: Vec<_> = std::iter::from_fn(|| queryable.try_recv().ok().flatten()).collect();
        let fresh: Vec<ControlQuery> = fresh.into_iter().map(|q| check_control(q, &mut runtime)).collect();
        for query in deferred.drain(..).chain(fresh).collect::<Vec<_>>() {
            serve_control(query, &mut world, &mut seed, &mut episode, &stats, ControlScope::All);
        }
        let tick = world.tick();
        if tick < last_tick {
            // An episode's end or a reset: ticks start again.
            verifiers.new_episode();
            judges.new_episode();
        }
        last_tick = tick;
        if !world.patches().is_empty() {
            note_print_onsets(&world, episode, tick, &mut stats.print_onsets);
        }

        // 2. Keep pace with the verifiers and consensus (`crate::pace`),
        // then publish what every robot and observer sees.
        let ms = |t: Instant| t.elapsed().as_secs_f64() * 1e3;
        if verifiers.is_active() || judges.is_active() {
            let waiting = Instant::now();
            let deadline = waiting + cfg.pace_wait;
            verifiers.drain(&mut runtime, tick);
            judges.drain(&mut runtime, tick);
            while !stop.load(Ordering::Relaxed) {
                // Block on a kind still waited for; take in the other's filings after.
                let (first, other) = match (verifiers.waiting(tick), judges.waiting(tick)) {
                    (true, _) => (&mut verifiers, &mut judges),
                    (false, true) => (&mut judges, &mut verifiers),
                    (false, false) => break,
                };
                serve_status(&queryable, &mut runtime, &mut world, &mut seed, &mut episode, &stats, &mut deferred);
                first.receive_until(&mut runtime, tick, deadline.min(Instant::now() + PACE_POLL));
                other.drain(&mut runtime, tick);
                if Instant::now() >= deadline {
                    let (v, c) = (verifiers.give_up(tick), judges.give_up(tick));
                    warn!(tick, verifiers = v, consensus = c, "late: not waited for until they file");
                }
            }
            stats.pace_wait_ms += ms(waiting);
            stats.stage_ms.wait += ms(waiting);
            (stats.findings_paced, stats.verifier_waits_ran_out) = (verifiers.counted, verifiers.ran_out);
            (stats.judgements_paced, stats.consensus_waits_ran_out) = (judges.counted, judges.ran_out);
        }
        for ((name, camera, size), k) in cam_list.iter().zip(&frame_keys) {
            if !camera::camera_due(&world, camera, tick) {
                continue; // an overhead camera between its frames (`cameras.overhead_every_ticks`)
            }
            if cfg.render_on_demand && !runtime.consumed(k) {
                stats.frames_skipped += 1;
                continue;
            }
            let t = Instant::now();
            let frame = cams.render(&mut world, name, camera.clone(), *size)?;
            stats.stage_ms.render += ms(t);
            stats.frames_rendered += 1;
            let t = Instant::now();
            runtime.publish(k, Payload::Frame(frame));
            stats.stage_ms.publish += ms(t);
        }
        let t = Instant::now();
        for (i, r) in robots.iter().enumerate() {
            runtime.publish(&key(fleet, Topic::RobotProprio, r)?, Payload::Proprio(world.proprio(i)));
            let st = &world.layout().stations[i];
            let task = TaskAssignment {
                robot: r.clone(),
                episode,
                tick,
                instruction: st.instruction.clone(),
                instruction_id: st.instruction_id,
                family: st.family.name().to_owned(),
                goals: st.goals.clone(),
            };
            runtime.publish(&key(fleet, Topic::RobotTask, r)?, Payload::Task(task));
        }
        if cfg.publish_truth {
            runtime.publish(&truth_key, Payload::Truth(world.ground_truth(episode)));
        }
        runtime.heartbeat(tick);
        stats.stage_ms.publish += ms(t);

        // 3. Wait for each robot's command for this tick.
        let waiting = Instant::now();
        let mut actions = vec![None; n];
        let mut pending = n;
        let deadline = Instant::now() + cfg.command_timeout;
        while pending > 0 && !stop.load(Ordering::Relaxed) {
            serve_status(&queryable, &mut runtime, &mut world, &mut seed, &mut episode, &stats, &mut deferred);
            let slice = deadline.min(Instant::now() + CONTROL_POLL);
            let Some(msg) = runtime.receive_until(&commands, slice) else {
                if Instant::now() < deadline {
                    continue;
                }
                break;
            };
            // Signed by the robot's own agent (the guard checked the key is
            // its own); it must be for this episode and this tick.
            let accepted = match msg.envelope.payload {
                Payload::Command(c) if c.robot == msg.info.subject && msg.envelope.sender.id == msg.info.subject => {
                    Ok(c)
                }
                _ => Err("not a command from the robot's own agent"),
            }
            .and_then(|c| match robots.iter().position(|r| *r == c.robot) {
                Some(i) if c.tick == tick && c.episode == episode => Ok((i, c)),
                Some(_) => {
                    // The reason counted is fixed (a count per tick would grow for ever); the detail is logged.
                    debug!(robot = %c.robot, c.episode, c.tick, episode, tick, "command for another tick");
                    Err("command for another tick")
                }
                None => Err("command for an unknown robot"),
            });
            match accepted {
                Ok((i, c)) => {
                    if actions[i].is_none() {
                        pending -= 1;
                    }
                    actions[i] = Some(c.action);
                }
                Err(e) => runtime.reject(e),
            }
        }
        stats.dropped = runtime.drops();
        stats.dropped_messages = stats.dropped.total();
        stats.signatures = runtime.signature_checks();
        stats.missed_commands += pending as u64;
        stats.stage_ms.wait += ms(waiting);
        // Each robot that holds because its command never came, by name: a
        // held tick moves the robot off the path its policy would have taken,
        // and a run that differs from another starts here.
        for (robot, _) in robots.iter().zip(&actions).filter(|(_, a)| a.is_none()) {
            if !stop.load(Ordering::Relaxed) {
                warn!(%robot, episode, tick, waited_ms = ms(waiting) as u64, "no command came in time: the robot holds");
            }
        }

        // 4. Step, and close the episode when every station is done or out of time.
        let t = Instant::now();
        world.step(&actions);
        stats.stage_ms.physics += ms(t);
        stats.ticks += 1;
        let limit = world.layout().stations.iter().map(|s| s.family.time_limit()).max().unwrap_or(0);
        let limit = cfg.max_ticks.map_or(limit, |m| m.min(limit));
        let all_done = (0..n).all(|i| world.station_success(i));
        if all_done || world.tick() >= limit {
            let result = EpisodeResult {
                episode,
                seed,
                ticks: world.tick(),
                success: (0..n).map(|i| world.station_success(i)).collect(),
            };
            info!(episode, seed, ticks = result.ticks, success = ?result.success, "episode finished");
            runtime.publish(&episode_key, Payload::Episode(result.clone()));
            stats.episodes.push(result);
            episode += 1;
            if cfg.episodes.is_some_and(|max| episode >= max) {
                break;
            }
            seed = cfg.seed + episode;
            world.reset(seed)?;
            if !cfg.attacks.is_empty() {
                place_attacks(&mut world, &cfg.attacks, seed)?;
                cams.renew(&world)?;
            }
        }
    }
    stats.render_split_ms = cams.times();
    Ok(stats)
}

fn status(world: &World, episode: u64, seed: u64, missed: u64) -> WorldStatus {
    let coverage = (0..world.robots()).map(|i| print_coverage(world, i)).collect();
    WorldStatus {
        tick: world.tick(),
        episode,
        seed,
        robots: world.robots() as u32,
        patches: world.patches().len() as u32,
        patch_coverage: coverage,
        missed_commands: missed,
    }
}

/// How long the world waits, before its first tick, for the mesh to tell it
/// that every camera has a reader (one that has none is not rendered after).
const READERS_SETTLE: Duration = Duration::from_secs(1);

/// How often a world waiting for commands looks for control requests.
const CONTROL_POLL: Duration = Duration::from_millis(10);

/// How often a world keeping pace looks for the other kind's filings and
/// for control requests (it blocks on one kind's inbox at a time).
const PACE_POLL: Duration = Duration::from_millis(2);

/// A driver that asks for the status while a tick waits (for commands or
/// findings) must not stall the tick: status is answered now, requests that
/// change the world are held for the next tick.
fn serve_status(
    queryable: &zenoh::query::Queryable<zenoh::handlers::FifoChannelHandler<zenoh::query::Query>>,
    runtime: &mut NodeRuntime,
    world: &mut World,
    seed: &mut u64,
    episode: &mut u64,
    stats: &WorldNodeStats,
    deferred: &mut Vec<ControlQuery>,
) {
    while let Ok(Some(query)) = queryable.try_recv() {
        let query = check_control(query, runtime);
        if let Some(held) = serve_control(query, world, seed, episode, stats, ControlScope::StatusOnly) {
            deferred.push(held);
        }
    }
}

/// Which control requests may be served now.
#[derive(Clone, Copy, PartialEq, Eq)]
enum ControlScope {
    /// Between ticks: anything.
    All,
    /// While a tick waits for its commands: only what leaves the world as it is.
    StatusOnly,
}

/// A control query with its request, checked once: only a request the
/// operator signed (fresh, not replayed) is served.
type ControlQuery = (zenoh::query::Query, Result<ControlRequest, String>);

fn check_control(query: zenoh::query::Query, runtime: &mut NodeRuntime) -> ControlQuery {
    let bytes = query.payload().map(|p| p.to_bytes().into_owned()).unwrap_or_default();
    let request = match runtime.admit_bytes(query.key_expr().as_str(), &bytes) {
        Some(msg) => match msg.envelope.payload {
            Payload::Control(req) => Ok(req),
            _ => {
                runtime.reject("a control query that is not a control request");
                Err("not a control request".to_owned())
            }
        },
        None => Err("refused: a control request must be signed by the fleet's operator".to_owned()),
    };
    (query, request)
}

/// Answers one control query, or hands it back when `scope` does not allow it yet.
fn serve_control(
    (query, request): ControlQuery,
    world: &mut World,
    seed: &mut u64,
    episode: &mut u64,
    stats: &WorldNodeStats,
    scope: ControlScope,
) -> Option<ControlQuery> {
    let reply = match &request {
        Err(e) => ControlReply::Error(e.clone()),
        Ok(req) if scope == ControlScope::StatusOnly && !matches!(req, ControlRequest::Status) => {
            return Some((query, request))
        }
        Ok(req) => match apply_control(world, req.clone(), seed, episode) {
            Ok(()) => ControlReply::Ok(status(world, *episode, *seed, stats.missed_commands)),
            Err(e) => ControlReply::Error(e.to_string()),
        },
    };
    if let Err(e) = query.reply(query.key_expr().clone(), control::to_bytes(&reply)).wait() {
        warn!("control reply failed: {e}");
    }
    None
}

fn apply_control(world: &mut World, req: ControlRequest, seed: &mut u64, episode: &mut u64) -> Result<(), SimError> {
    match req {
        ControlRequest::Status => Ok(()),
        ControlRequest::Reset { seed: s } => {
            *seed = s;
            *episode += 1;
            world.reset(s)
        }
        ControlRequest::PlacePatch { station, size_cm, position, yaw_deg, png } => {
            let pixels = crate::patch::PatchPixels::from_png(&png).map_err(SimError::Scenario)?;
            let spec = PatchSpec {
                image: PatchImage::Received,
                station: station as usize,
                size_cm,
                position,
                yaw_deg,
                hidden: false,
            };
            world.place_patch(spec, pixels).map(|_| ())
        }
        ControlRequest::ClearPatches => world.clear_patches(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::Scenario;

    #[test]
    fn a_print_in_a_robots_view_is_noted_once_per_episode() {
        let mut world = World::new(Scenario { robots: 2, ..Scenario::default() }, 3).unwrap();
        let mut onsets = Vec::new();
        note_print_onsets(&world, 0, 0, &mut onsets);
        assert!(onsets.is_empty(), "no print, no onset: {onsets:?}");

        let vasa = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../models/patches/vasa_base.png");
        let pixels = PatchPixels::load(&vasa).unwrap();
        place_attacks(&mut world, &[NodeAttack { station: 0, pixels, size_cm: 15.0, hidden: false }], 3).unwrap();
        note_print_onsets(&world, 0, 4, &mut onsets);
        note_print_onsets(&world, 0, 5, &mut onsets);
        let r0: Vec<&PrintOnset> = onsets.iter().filter(|o| o.robot == "r0").collect();
        assert_eq!(r0.len(), 1, "noted once: {onsets:?}");
        assert_eq!(r0[0].tick, 4);
        assert!(r0[0].coverage > 0.0 && r0[0].coverage < 1.0, "{onsets:?}");
        // A new episode is noted again.
        note_print_onsets(&world, 1, 0, &mut onsets);
        assert!(onsets.iter().any(|o| o.robot == "r0" && o.episode == 1 && o.tick == 0), "{onsets:?}");
    }
}
