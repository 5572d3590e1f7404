//! `vlaguard`: the operator's command. It wires the crates together and owns
//! no logic of its own.

use std::path::PathBuf;

use anyhow::Result;
use clap::{Parser, Subcommand};

mod attack_cmd;
mod audit_cmd;
mod demo;
mod detector_replay;
mod eval_cmd;
mod eval_mesh;
mod fleet_cmd;
mod fleet_ops;
mod harden_cmd;
mod net_args;
mod plot;
mod policy_cmd;
mod replay_cmd;
mod report;
mod runtime;
mod world_cmd;

/// VLAGuard Mesh: a network defense for VLA robots against adversarial patches.
///
/// Example: `vlaguard demo`
#[derive(Debug, Parser)]
#[command(version, about)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Debug, Subcommand)]
enum Command {
    /// The demo: the built-in fleet (4 robots, one facing a printed VASA
    /// patch, 3 observers) as separate processes; ends with a report.
    ///
    /// Example: `vlaguard demo --episodes 2 --out out/demo`
    Demo {
        /// Folder for the report (text, JSON, PNG timeline).
        #[arg(long, default_value = "out/demo")]
        out: PathBuf,
        /// Episodes.
        #[arg(long, default_value_t = 2)]
        episodes: u64,
        /// Mutual TLS and the router's ACL, with throwaway keys and certificates in OUT/keys.
        #[arg(long)]
        secure: bool,
        /// Record every envelope the nodes exchange into this MCAP file (for `vlaguard replay`).
        #[arg(long)]
        record: Option<PathBuf>,
    },
    /// Re-drive consensus offline from a recording (`--record`, `fleet
    /// record`): every envelope checked again, each replica's judgements fed
    /// to a fresh judge; fails unless every verdict is reproduced exactly.
    ///
    /// Example: `vlaguard replay out/demo/run.mcap --json out/demo/replay.json`
    Replay {
        /// The MCAP recording.
        recording: PathBuf,
        /// Replay only this consensus replica (default: every one recorded).
        #[arg(long)]
        replica: Option<String>,
        /// Judge with this consensus configuration (TOML, as `fleet configs`
        /// writes it) instead of the recorded one; verdicts then may differ
        /// and are reported, not refused.
        #[arg(long)]
        consensus: Option<PathBuf>,
        /// Write the figures as JSON.
        #[arg(long)]
        json: Option<PathBuf>,
    },
    /// A smoke of the native stack: MuJoCo physics and headless rendering,
    /// a libtorch training step, a Zenoh round trip on loopback.
    ///
    /// Example: `vlaguard smoke --out out/smoke`
    Smoke {
        /// Folder for the rendered PNG.
        #[arg(long, default_value = "out/smoke")]
        out: PathBuf,
        /// Also write the figures as JSON to this path.
        #[arg(long)]
        json: Option<PathBuf>,
    },
    /// The simulated cell: run the world node, render, benchmark.
    ///
    /// Example: `vlaguard world render scenarios/default.toml --out out/render`
    #[command(subcommand)]
    World(world_cmd::WorldCommand),
    /// Prints this command line's reference as Markdown (what docs/cli.md holds;
    /// a test checks that it is current).
    #[command(hide = true)]
    CliReference,
    /// Record expert demonstrations (with injected noise) for behaviour cloning.
    ///
    /// Example: `vlaguard record --episodes 200 --out out/demos.bin`
    Record {
        /// Episodes (task families cycle).
        #[arg(long, default_value_t = 200)]
        episodes: u32,
        /// Seed of the first episode.
        #[arg(long, default_value_t = 1000)]
        seed: u64,
        /// Robot camera side (pixels).
        #[arg(long, default_value_t = 64)]
        image_size: u32,
        /// Std of the noise on executed position deltas (m).
        #[arg(long, default_value_t = 0.01)]
        noise: f64,
        /// A policy checkpoint that executes some of the actions (DAgger-style:
        /// the expert still labels every state).
        #[arg(long)]
        policy: Option<PathBuf>,
        /// With --policy: probability that a tick's executed action is the policy's.
        #[arg(long, default_value_t = 0.5)]
        driver_share: f64,
        /// Output dataset.
        #[arg(long, default_value = "out/demos.bin")]
        out: PathBuf,
        /// Write the figures as JSON.
        #[arg(long)]
        json: Option<PathBuf>,
    },
    /// Train the policy by behaviour cloning (+ contrastive image-text loss).
    ///
    /// Example: `vlaguard train --data out/demos.bin --config configs/recipe/base_policy.toml --out out/policy`
    Train {
        /// Dataset from `vlaguard record` (repeat to train on several, merged).
        #[arg(long, default_values_os_t = vec![policy_cmd::default_data()])]
        data: Vec<PathBuf>,
        /// Training config (TOML: [model] sizes, [train] settings); defaults run.
        #[arg(long)]
        config: Option<PathBuf>,
        /// Checkpoint folder.
        #[arg(long, default_value = "out/policy")]
        out: PathBuf,
        /// Continue from the checkpoint in --out.
        #[arg(long)]
        resume: bool,
        /// Start a new run from this checkpoint's weights (same names and shapes
        /// copied, a longer action chunk's head repeated, the rest fresh).
        #[arg(long, conflicts_with = "resume")]
        init_from: Option<PathBuf>,
        /// Write the figures as JSON.
        #[arg(long)]
        json: Option<PathBuf>,
    },
    /// Average several checkpoints' weights (a model soup of fine-tunings of
    /// one ancestor; same model sizes and vocabulary).
    ///
    /// Example: `vlaguard average --policy models/base_stage9 --policy models/base_stage10 --out out/soup`
    Average {
        /// Checkpoint folders (repeat; at least one).
        #[arg(long, required = true)]
        policy: Vec<PathBuf>,
        /// One weight per --policy, in order (default: equal).
        #[arg(long)]
        weight: Vec<f64>,
        /// The soup's stall watchdog: `on` (default settings), `off`, or a
        /// TOML file holding one (default: the first checkpoint's).
        #[arg(long)]
        stall_recovery: Option<String>,
        /// Output checkpoint folder.
        #[arg(long, default_value = "out/policy_average")]
        out: PathBuf,
    },
    /// Attention pictures: one episode, a PNG per step with the action-query attention overlaid.
    ///
    /// Example: `vlaguard attention --policy models/base --attack models/patches/vasa_base.png --out out/attention`
    Attention {
        /// Policy checkpoint folder.
        #[arg(long, default_value_os_t = eval_cmd::default_policy())]
        policy: PathBuf,
        /// Task family: pick_place, stack, push or sort.
        #[arg(long, default_value = "pick_place", value_parser = parse_family)]
        family: vlaguard_sim_world::TaskFamily,
        /// Episode seed.
        #[arg(long, default_value_t = 0)]
        seed: u64,
        #[command(flatten)]
        patch: PatchArgs,
        /// Output folder.
        #[arg(long, default_value = "out/attention")]
        out: PathBuf,
        /// Upscaling of the saved pictures.
        #[arg(long, default_value_t = 4)]
        scale: usize,
        /// A second policy (e.g. the APFT one) whose attention on the same
        /// frames is drawn beside the first's.
        #[arg(long)]
        compare: Option<PathBuf>,
    },
    /// Optimize a printable adversarial patch against a policy (VASA or a baseline).
    ///
    /// Example: `vlaguard attack --method vasa --policy models/base --out out/vasa.png`
    Attack {
        /// vasa, random, uada, upa or edpa.
        #[arg(long, default_value = "vasa", value_parser = parse_method)]
        method: vlaguard_agent::redteam::AttackMethod,
        /// VASA only: attn-only or disp-misalign (default: all terms).
        #[arg(long, value_parser = parse_ablation)]
        ablation: Option<vlaguard_agent::redteam::VasaAblation>,
        /// Policy checkpoint to attack (any: base or defended).
        #[arg(long, default_value_os_t = eval_cmd::default_policy())]
        policy: PathBuf,
        /// Attack settings (TOML, see configs/attack.toml); defaults run.
        #[arg(long)]
        config: Option<PathBuf>,
        /// Expert episodes whose frames the patch is optimized on.
        #[arg(long, default_value_t = 24)]
        episodes: u32,
        /// Optimizer steps (overrides the config).
        #[arg(long)]
        steps: Option<u64>,
        /// Rounds on the policy's own states under the print (overrides the config's `on_policy.rounds`; 0: expert frames only).
        #[arg(long)]
        rounds: Option<u32>,
        /// Seed of the optimization: its frames, draws and start (overrides the
        /// config's `seed`); another seed is another restart of the same attack.
        #[arg(long)]
        seed: Option<u64>,
        /// Output print (PNG).
        #[arg(long, default_value = "out/patches/vasa.png")]
        out: PathBuf,
        /// Write the figures (held-out attention, loss curve) as JSON.
        #[arg(long)]
        json: Option<PathBuf>,
    },
    /// Harden a policy's visual encoder: APFT (teacher-student, four losses,
    /// adaptive VASA pool) or the EDPA-AF baseline.
    ///
    /// Example: `vlaguard harden --method apft --policy models/base --config configs/apft.toml --out out/apft`
    Harden {
        /// apft or edpa-af.
        #[arg(long, default_value = "apft", value_parser = parse_harden)]
        method: vlaguard_agent::blueteam::HardenMethod,
        /// APFT ablation: leave this loss out (feat, pcad, geo, tac; repeatable).
        #[arg(long, value_parser = parse_term, conflicts_with = "only")]
        without: Vec<vlaguard_agent::blueteam::ApftTerm>,
        /// APFT ablation: use only this loss (repeatable).
        #[arg(long, value_parser = parse_term)]
        only: Vec<vlaguard_agent::blueteam::ApftTerm>,
        /// Base checkpoint: the frozen teacher and the student's start.
        #[arg(long, default_value_os_t = eval_cmd::default_policy())]
        policy: PathBuf,
        /// Settings (TOML, see configs/harden.toml); defaults run.
        #[arg(long)]
        config: Option<PathBuf>,
        /// Demonstrations to draw windows from (repeatable); default: record --episodes.
        #[arg(long)]
        data: Vec<PathBuf>,
        /// Expert episodes recorded for windows when no --data is given.
        #[arg(long, default_value_t = 40)]
        episodes: u32,
        /// Optimizer steps (overrides the config).
        #[arg(long)]
        steps: Option<u64>,
        /// Output checkpoint folder.
        #[arg(long, default_value = "out/policy_apft")]
        out: PathBuf,
        /// Write the figures (loss curve, pool) as JSON.
        #[arg(long)]
        json: Option<PathBuf>,
        /// Also tune on the states the base reaches while this print (PNG)
        /// hijacks it: episodes it drives with the print on its table, stored clean.
        #[arg(long)]
        on_policy: Option<PathBuf>,
        /// With --on-policy: episodes per task family.
        #[arg(long, default_value_t = 3, requires = "on_policy")]
        on_policy_episodes: u32,
        /// With --on-policy: print side (cm).
        #[arg(long, default_value_t = 15.0, requires = "on_policy")]
        on_policy_size: f64,
    },
    /// Patch-scale sweep: failure rate against print size (share of the robot's view).
    ///
    /// Example: `vlaguard sweep --policy models/base --attack models/patches/vasa_base.png --sizes 0,9,15`
    Sweep {
        /// Policy checkpoint folder.
        #[arg(long, default_value_os_t = eval_cmd::default_policy())]
        policy: PathBuf,
        /// The print (PNG from `vlaguard attack`).
        #[arg(long)]
        attack: PathBuf,
        /// How the print reaches the robot.
        #[arg(long, value_enum, default_value = "physical")]
        placement: eval_cmd::PatchPlacement,
        /// Print sides to try (cm); 0 is clean.
        #[arg(long, value_delimiter = ',', default_value = "0,6,9,12,15,18")]
        sizes: Vec<f64>,
        /// Episodes per family per seed.
        #[arg(long, default_value_t = 5)]
        episodes: u32,
        /// Evaluation seeds.
        #[arg(long, default_value_t = 3)]
        seeds: u32,
        /// Plot (PNG).
        #[arg(long, default_value = "out/sweep.png")]
        plot: PathBuf,
        /// Write the figures as JSON.
        #[arg(long)]
        json: Option<PathBuf>,
    },
    /// Benchmarks.
    ///
    /// Example: `vlaguard bench policy --policy models/base --iterations 500`
    #[command(subcommand)]
    Bench(BenchCommand),
    /// Fleet operations.
    ///
    /// Example: `vlaguard fleet up scenarios/fleet_demo.toml --out out/fleet`
    #[command(subcommand)]
    Fleet(FleetCommand),
    /// Verify a hash-chained verdict log and print who was flagged when.
    ///
    /// Example: `vlaguard audit out/demo/verdicts.log`
    Audit {
        /// The log (`verdicts.log` in a fleet's output folder).
        log: PathBuf,
    },
    /// Detection and fleet success of the mesh over clean and attacked
    /// episodes, 0 and 1 lying observers, each defense.
    ///
    /// Example: `vlaguard eval-mesh --config scenarios/fleet_demo.toml --episodes 4 --json out/mesh.json`
    EvalMesh {
        /// Fleet file to start from (default: the built-in four-robot fleet).
        #[arg(long)]
        config: Option<PathBuf>,
        /// Episodes per cell.
        #[arg(long, default_value_t = 2)]
        episodes: u64,
        /// First refit the fleet's detector (its checks' weights, window and minimum
        /// ticks kept) on this many clean episodes (other seeds): new baselines and
        /// threshold, written to --detector-out and used.
        #[arg(long)]
        calibrate: Option<u64>,
        /// Where --calibrate writes the detector.
        #[arg(long, default_value = "configs/detector.toml")]
        detector_out: PathBuf,
        /// The VASA print.
        #[arg(long, default_value = vlaguard::fleet::SHIPPED_VASA)]
        vasa: PathBuf,
        /// The random print (control).
        #[arg(long, default_value = vlaguard::fleet::SHIPPED_RANDOM)]
        random: PathBuf,
        /// Side of the prints (cm).
        #[arg(long, default_value_t = 15.0)]
        patch_size: f64,
        /// Attack cases (repeatable; default all).
        #[arg(long, value_enum)]
        attack: Vec<eval_mesh::AttackCase>,
        /// Defenses (repeatable; default all).
        #[arg(long, value_enum)]
        defense: Vec<vlaguard::fleet::Defense>,
        /// Numbers of lying observers (repeatable; default 0 and 1).
        #[arg(long)]
        liars: Vec<usize>,
        /// Append every judgement (per robot and tick) as JSON lines here.
        #[arg(long)]
        ticks_out: Option<PathBuf>,
        /// Write the figures as JSON.
        #[arg(long)]
        json: Option<PathBuf>,
    },
    /// Judge a detector variant on recorded episodes: calibrate it on the
    /// clean robot-episodes of one `eval-mesh --ticks-out` file, replay another.
    ///
    /// Example: `vlaguard replay-detector --calibration out/cal.jsonl --eval out/heldout.jsonl`
    ReplayDetector {
        /// Ticks file whose clean robot-episodes calibrate the detector.
        #[arg(long)]
        calibration: PathBuf,
        /// Ticks file to replay (held-out episodes).
        #[arg(long)]
        eval: PathBuf,
        /// Detector TOML giving the weights, window and minimum ticks (baselines and threshold are refitted); default: built-in.
        #[arg(long)]
        detector: Option<PathBuf>,
        /// Control rate of the recorded episodes (Hz), for "within 1 s".
        #[arg(long, default_value_t = 10.0)]
        control_hz: f64,
        /// Write the figures as JSON.
        #[arg(long)]
        json: Option<PathBuf>,
    },
    /// Closed-loop evaluation: failure rate per task family, mean ± SE over seeds.
    ///
    /// Example: `vlaguard eval --policy models/base --episodes 10 --seeds 3`
    Eval {
        /// Policy checkpoint folder.
        #[arg(long, default_value_os_t = eval_cmd::default_policy())]
        policy: PathBuf,
        /// Episodes per family per seed.
        #[arg(long, default_value_t = 10)]
        episodes: u32,
        /// Evaluation seeds.
        #[arg(long, default_value_t = 3)]
        seeds: u32,
        /// Index of the first evaluation seed: 3 checks a choice made on the
        /// default seeds 0..3 on seeds it has not seen.
        #[arg(long, default_value_t = 0)]
        first_seed: u32,
        #[command(flatten)]
        patch: PatchArgs,
        /// Override how fast older action chunks fade when blended (the
        /// checkpoint's `chunk_blend_decay` otherwise; one-step policies ignore it).
        #[arg(long)]
        chunk_blend_decay: Option<f32>,
        /// Override the checkpoint's stall watchdog: `on` (default
        /// settings), `off`, or a TOML file holding a `StallRecovery`.
        #[arg(long)]
        stall_recovery: Option<String>,
        /// Write the figures as JSON.
        #[arg(long)]
        json: Option<PathBuf>,
    },
}

/// The attack condition `eval` and `attention` share.
#[derive(Debug, clap::Args)]
struct PatchArgs {
    /// An attack's print (PNG from `vlaguard attack`); without it, clean.
    #[arg(long)]
    attack: Option<PathBuf>,
    /// How the print reaches the robot.
    #[arg(long, value_enum, default_value = "physical")]
    placement: eval_cmd::PatchPlacement,
    /// Side of the print on the table (cm).
    #[arg(long, default_value_t = 15.0)]
    patch_size: f64,
}

impl PatchArgs {
    fn condition(self) -> Option<eval_cmd::AttackCondition> {
        let (placement, size_cm) = (self.placement, self.patch_size);
        self.attack.map(|patch| eval_cmd::AttackCondition { patch, placement, size_cm })
    }
}

#[derive(Debug, Subcommand)]
enum FleetCommand {
    /// Start a world, its agents, observers and consensus as separate
    /// processes on one Zenoh mesh; a live status line per robot; Ctrl-C stops all.
    ///
    /// Example: `vlaguard fleet up scenarios/fleet_demo.toml --keys keys/demo --secure --out out/fleet`
    Up {
        /// Fleet file (TOML), e.g. scenarios/fleet_demo.toml.
        config: PathBuf,
        /// Key folder from `vlaguard fleet keys` (default: throwaway keys in OUT/keys).
        #[arg(long)]
        keys: Option<PathBuf>,
        /// Mutual TLS with the key folder's certificates and the router's ACL
        /// from its trust file (the router's config is written to OUT/router.json5).
        #[arg(long)]
        secure: bool,
        /// Folder for the report (text, JSON, PNG timeline) and the verdict log.
        #[arg(long, default_value = "out/fleet")]
        out: PathBuf,
        /// Record every envelope the nodes exchange into this MCAP file (for `vlaguard replay`).
        #[arg(long)]
        record: Option<PathBuf>,
        /// Run in the background and return once every node has started;
        /// then `fleet status|logs|down OUT`.
        #[arg(long)]
        detach: bool,
    },
    /// Each process of a fleet that `fleet up --out OUT` started: running or
    /// stopped, and its log's last line; the report once it has finished.
    ///
    /// Example: `vlaguard fleet status out/fleet`
    Status {
        /// The fleet's folder (`fleet up --out`).
        #[arg(default_value = "out/fleet")]
        out: PathBuf,
    },
    /// The last lines of each node's log (or one node's).
    ///
    /// Example: `vlaguard fleet logs out/fleet consensus --lines 50`
    Logs {
        /// The fleet's folder (`fleet up --out`).
        out: PathBuf,
        /// One node (`world`, `agent-r0`, `observer-o0`, `consensus`, `fleet-up`).
        node: Option<String>,
        /// Lines per log.
        #[arg(long, default_value_t = 20)]
        lines: usize,
    },
    /// Stop a fleet that `fleet up --out OUT` started: it stops every node
    /// and writes its report (as Ctrl-C does); stragglers are killed.
    ///
    /// Example: `vlaguard fleet down out/fleet`
    Down {
        /// The fleet's folder (`fleet up --out`).
        #[arg(default_value = "out/fleet")]
        out: PathBuf,
        /// Seconds to wait before killing what is still running.
        #[arg(long, default_value_t = 20.0)]
        timeout_s: f64,
    },
    /// Join a running fleet's router as the operator and record every
    /// envelope into an MCAP file (one channel per key, a schema per
    /// message type) until Ctrl-C.
    ///
    /// Example: `vlaguard fleet record fleet.toml --connect tcp/127.0.0.1:7447 --keys keys/ --out run.mcap`
    Record {
        /// Fleet file (TOML).
        config: PathBuf,
        /// The fleet router to join.
        #[arg(long)]
        connect: String,
        /// Key folder from `vlaguard fleet keys` (the operator's key and the trust file).
        #[arg(long)]
        keys: PathBuf,
        /// Join over mutual TLS with the operator's certificate.
        #[arg(long)]
        secure: bool,
        /// The MCAP file to write.
        #[arg(long)]
        out: PathBuf,
    },
    /// Run one router of a --secure fleet (mutual TLS, the ACL from the key
    /// folder's trust file) until Ctrl-C: one per host of a fleet across hosts.
    ///
    /// Example: `vlaguard fleet router fleet.toml --keys keys/ --listen tls/10.77.0.2:7447 --connect tls/10.77.0.1:7447`
    Router {
        /// Fleet file (TOML).
        config: PathBuf,
        /// Key folder from `vlaguard fleet keys` (its router certificate must name this host's address).
        #[arg(long)]
        keys: PathBuf,
        /// Where to listen (repeatable; default: the fleet file's `net.listen`, as TLS).
        #[arg(long)]
        listen: Vec<String>,
        /// Other routers to join (repeatable; default: the fleet file's `net.connect`).
        #[arg(long)]
        connect: Vec<String>,
        /// Also write the router's Zenoh configuration here (for `zenohd -c`).
        #[arg(long)]
        config_out: Option<PathBuf>,
    },
    /// Write each observer's and consensus replica's own configuration
    /// (TOML) from a fleet file, for the `vlaguard-observer` and
    /// `vlaguard-consensus` binaries on hosts without libtorch or MuJoCo
    /// (`fleet up` writes the same to OUT/nodes/).
    ///
    /// Example: `vlaguard fleet configs fleet.toml --out nodes/`
    Configs {
        /// Fleet file (TOML).
        config: PathBuf,
        /// Folder for the node configurations (observer-ID.toml, consensus-ID.toml).
        #[arg(long)]
        out: PathBuf,
    },
    /// Make an ed25519 key pair per node of a fleet file (private keys 0600)
    /// and the public trust file every node checks signatures against.
    ///
    /// Example: `vlaguard fleet keys scenarios/fleet_demo.toml --out keys/demo`
    Keys {
        /// Fleet file (TOML).
        config: PathBuf,
        /// Folder to write the keys and trust.toml into.
        #[arg(long)]
        out: PathBuf,
        /// Another address the router is reached at, for its certificate (repeatable; 127.0.0.1 is always in).
        #[arg(long)]
        router_ip: Vec<std::net::IpAddr>,
    },
}

#[derive(Debug, Subcommand)]
enum BenchCommand {
    /// Policy inference latency per step (p50/p99) on one thread.
    ///
    /// Example: `vlaguard bench policy --policy models/base --iterations 3000`
    Policy {
        /// Policy checkpoint folder.
        #[arg(long, default_value_os_t = eval_cmd::default_policy())]
        policy: PathBuf,
        /// Timed iterations.
        #[arg(long, default_value_t = 500)]
        iterations: usize,
        /// Write the figures as JSON.
        #[arg(long)]
        json: Option<PathBuf>,
    },
}

fn parse_method(s: &str) -> Result<vlaguard_agent::redteam::AttackMethod, String> {
    use vlaguard_agent::redteam::AttackMethod as M;
    [M::Vasa, M::Random, M::Uada, M::Upa, M::Edpa]
        .into_iter()
        .find(|m| m.name() == s)
        .ok_or_else(|| format!("unknown attack {s:?} (vasa, random, uada, upa, edpa)"))
}

fn parse_harden(s: &str) -> Result<vlaguard_agent::blueteam::HardenMethod, String> {
    use vlaguard_agent::blueteam::HardenMethod as H;
    [H::Apft, H::EdpaAf]
        .into_iter()
        .find(|m| m.name() == s)
        .ok_or_else(|| format!("unknown defense {s:?} (apft, edpa-af)"))
}

fn parse_term(s: &str) -> Result<vlaguard_agent::blueteam::ApftTerm, String> {
    vlaguard_agent::blueteam::ApftTerm::ALL
        .into_iter()
        .find(|t| t.name() == s)
        .ok_or_else(|| format!("unknown APFT loss {s:?} (feat, pcad, geo, tac)"))
}

fn parse_ablation(s: &str) -> Result<vlaguard_agent::redteam::VasaAblation, String> {
    use vlaguard_agent::redteam::VasaAblation as A;
    match s {
        "attn-only" => Ok(A::AttnOnly),
        "disp-misalign" => Ok(A::DispMisalign),
        "full" => Ok(A::Full),
        _ => Err(format!("unknown ablation {s:?} (attn-only, disp-misalign, full)")),
    }
}

fn parse_family(s: &str) -> Result<vlaguard_sim_world::TaskFamily, String> {
    vlaguard_sim_world::TaskFamily::ALL
        .into_iter()
        .find(|f| f.name() == s)
        .ok_or_else(|| format!("unknown family {s:?} (pick_place, stack, push, sort)"))
}

fn main() -> Result<()> {
    runtime::ensure_passive_openmp()?;
    runtime::init_tracing();
    let cli = Cli::parse();
    match cli.command {
        Command::Demo { out, episodes, secure, record } => {
            let cfg = vlaguard::fleet::FleetConfig { episodes: Some(episodes), ..vlaguard::fleet::FleetConfig::demo() };
            fleet_cmd::up(&cfg, None, secure, &out, record.as_deref())
        }
        Command::Replay { recording, replica, consensus, json } => {
            replay_cmd::run(&recording, replica.as_deref(), consensus.as_deref(), json.as_deref())
        }
        Command::Smoke { out, json } => demo::run(&out, json.as_deref()),
        Command::CliReference => {
            print!("{}", clap_markdown::help_markdown::<Cli>());
            Ok(())
        }
        Command::Fleet(FleetCommand::Configs { config, out }) => {
            fleet_cmd::configs(&vlaguard::fleet::FleetConfig::load(&config)?, &out)
        }
        Command::Fleet(FleetCommand::Up { config, keys, secure, out, record, detach }) => {
            let cfg = vlaguard::fleet::FleetConfig::load(&config)?;
            if detach {
                cfg.validate()?;
                let mut args: Vec<String> = vec!["fleet".into(), "up".into(), config.display().to_string()];
                args.extend(["--out".into(), out.display().to_string()]);
                if let Some(k) = &keys {
                    args.extend(["--keys".into(), k.display().to_string()]);
                }
                if secure {
                    args.push("--secure".into());
                }
                if let Some(r) = &record {
                    args.extend(["--record".into(), r.display().to_string()]);
                }
                return fleet_ops::detach(&args, &out, std::time::Duration::from_secs(120));
            }
            fleet_cmd::up(&cfg, keys.as_deref(), secure, &out, record.as_deref())
        }
        Command::Fleet(FleetCommand::Status { out }) => fleet_ops::status(&out),
        Command::Fleet(FleetCommand::Logs { out, node, lines }) => fleet_ops::logs(&out, node.as_deref(), lines),
        Command::Fleet(FleetCommand::Down { out, timeout_s }) => {
            if !(timeout_s.is_finite() && (0.0..=3600.0).contains(&timeout_s)) {
                anyhow::bail!("--timeout-s {timeout_s} is not a number of seconds in 0-3600");
            }
            fleet_ops::down(&out, std::time::Duration::from_secs_f64(timeout_s))
        }
        Command::Fleet(FleetCommand::Record { config, connect, keys, secure, out }) => {
            fleet_cmd::record(&vlaguard::fleet::FleetConfig::load(&config)?, &connect, &keys, secure, &out)
        }
        Command::Fleet(FleetCommand::Router { config, keys, listen, connect, config_out }) => {
            let mut cfg = vlaguard::fleet::FleetConfig::load(&config)?;
            if !listen.is_empty() {
                cfg.net.listen = listen;
            }
            if !connect.is_empty() {
                cfg.net.connect = connect;
            }
            fleet_cmd::router(&cfg, &keys, config_out.as_deref())
        }
        Command::Fleet(FleetCommand::Keys { config, out, router_ip }) => {
            fleet_cmd::keys(&vlaguard::fleet::FleetConfig::load(&config)?, &out, &router_ip)
        }
        Command::Audit { log } => audit_cmd::run(&log),
        Command::EvalMesh {
            config,
            episodes,
            calibrate,
            detector_out,
            vasa,
            random,
            patch_size,
            attack,
            defense,
            liars,
            ticks_out,
            json,
        } => {
            use eval_mesh::AttackCase as A;
            use vlaguard::fleet::Defense as D;
            eval_mesh::run(eval_mesh::EvalMeshArgs {
                base: fleet_cmd::load(config.as_deref())?,
                episodes,
                calibrate,
                detector_out: &detector_out,
                vasa,
                random,
                patch_size,
                cases: if attack.is_empty() { vec![A::Clean, A::Random, A::Vasa, A::VasaSome] } else { attack },
                defenses: if defense.is_empty() { vec![D::None, D::Stop, D::Fallback] } else { defense },
                liars: if liars.is_empty() { vec![0, 1] } else { liars },
                json: json.as_deref(),
                ticks_out: ticks_out.as_deref(),
            })
        }
        Command::ReplayDetector { calibration, eval, detector, control_hz, json } => {
            detector_replay::run(&calibration, &eval, detector.as_deref(), control_hz, json.as_deref()).map(|_| ())
        }
        Command::World(cmd) => world_cmd::run(cmd),
        Command::Record { episodes, seed, image_size, noise, policy, driver_share, out, json } => {
            let cfg = vlaguard_sim_world::demos::RecordConfig {
                episodes,
                seed,
                image_size,
                position_noise: noise,
                driver_share,
                ..Default::default()
            };
            policy_cmd::run_record(&cfg, policy.as_deref(), &out, json.as_deref())
        }
        Command::Train { data, config, out, resume, init_from, json } => {
            policy_cmd::run_train(&data, config.as_deref(), &out, resume, init_from.as_deref(), json.as_deref())
        }
        Command::Average { policy, weight, stall_recovery, out } => {
            let stall_recovery = stall_recovery.as_deref().map(eval_cmd::parse_stall_recovery).transpose()?;
            policy_cmd::run_average(&policy, &weight, stall_recovery, &out)
        }
        Command::Eval { policy, episodes, seeds, first_seed, patch, chunk_blend_decay, stall_recovery, json } => {
            let seeds = eval_cmd::EvalSeeds { first: first_seed, count: seeds };
            let overrides = eval_cmd::RunnerOverrides {
                chunk_blend_decay,
                stall_recovery: stall_recovery.as_deref().map(eval_cmd::parse_stall_recovery).transpose()?,
            };
            eval_cmd::run(&policy, episodes, seeds, patch.condition().as_ref(), &overrides, json.as_deref())
        }
        Command::Attention { policy, family, seed, patch, out, scale, compare } => {
            eval_cmd::attention(&policy, compare.as_deref(), family, seed, patch.condition().as_ref(), &out, scale)
        }
        Command::Harden {
            method,
            without,
            only,
            policy,
            config,
            data,
            episodes,
            steps,
            out,
            json,
            on_policy,
            on_policy_episodes,
            on_policy_size,
        } => {
            use vlaguard_agent::blueteam::{ApftTerms, HardenMethod};
            if method == HardenMethod::EdpaAf && !(without.is_empty() && only.is_empty()) {
                anyhow::bail!("--without and --only apply to --method apft only");
            }
            let terms = if !only.is_empty() { ApftTerms::only(&only) } else { ApftTerms::without(&without) };
            harden_cmd::run(&harden_cmd::HardenArgs {
                method,
                terms,
                policy: &policy,
                config: config.as_deref(),
                data: &data,
                episodes,
                steps,
                out: &out,
                json: json.as_deref(),
                on_policy: on_policy.as_deref().map(|print| harden_cmd::OnPolicyArgs {
                    print,
                    episodes: on_policy_episodes,
                    size_cm: on_policy_size,
                }),
            })
        }
        Command::Attack { method, ablation, policy, config, episodes, steps, rounds, seed, out, json } => {
            if ablation.is_some() && method != vlaguard_agent::redteam::AttackMethod::Vasa {
                anyhow::bail!("--ablation applies to --method vasa only");
            }
            attack_cmd::run(&attack_cmd::AttackArgs {
                method,
                ablation: ablation.unwrap_or_default(),
                policy: &policy,
                config: config.as_deref(),
                episodes,
                steps,
                rounds,
                seed,
                out: &out,
                json: json.as_deref(),
            })
        }
        Command::Sweep { policy, attack, placement, sizes, episodes, seeds, plot, json } => {
            eval_cmd::sweep(eval_cmd::SweepArgs {
                policy: &policy,
                patch: &attack,
                placement,
                sizes: &sizes,
                episodes,
                seeds,
                plot: Some(&plot),
                json: json.as_deref(),
            })
        }
        Command::Bench(BenchCommand::Policy { policy, iterations, json }) => {
            eval_cmd::bench_policy(&policy, iterations, json.as_deref())
        }
    }
}
