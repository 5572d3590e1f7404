//! `vlaguard`: the operator's command. It parses arguments, calls the
//! crates (`vlaguard_fleet` for fleets, `vlaguard_lab` for research runs)
//! and prints; it owns no logic of its own.

use std::path::PathBuf;

use anyhow::{Context, Result};
use clap::{Parser, Subcommand};

mod audit_cmd;
mod fleet_cli;
mod lab_cli;
mod lab_run;
mod replay_cmd;
mod world_cli;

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
        /// Mutual TLS behind the router's ACL with throwaway keys and
        /// certificates in OUT/keys (the default), or --insecure: plain TCP.
        #[command(flatten)]
        security: vlaguard_node::SecurityArgs,
        /// Record every envelope the nodes exchange into this MCAP file (for `vlaguard replay`).
        #[arg(long)]
        record: Option<PathBuf>,
        #[command(flatten)]
        view: fleet_cli::ViewArgs,
    },
    /// Re-drive consensus offline from a recording (`--record`, `fleet
    /// record`): every envelope checked again, each replica's judgements fed
    /// to a fresh judge; fails unless every verdict is reproduced exactly.
    ///
    /// Example: `vlaguard replay out/demo/run.mcap --observers --json out/demo/replay.json`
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
        /// Also re-run every observer's perception on its camera's recorded
        /// frames; fails unless each gives the evidence it published.
        #[arg(long)]
        observers: bool,
        /// Write the figures as JSON.
        #[arg(long)]
        json: Option<PathBuf>,
        /// Instead of re-driving consensus, serve the recording's view over
        /// the Foxglove WebSocket protocol on ADDR (127.0.0.1:8765 when given
        /// without one) at recorded speed from the first viewer's
        /// subscription, every envelope checked again; the viewer may pause,
        /// change the speed and seek. Ends at the recording's end once no
        /// viewer is connected.
        #[arg(long, value_name = "ADDR", num_args = 0..=1, default_missing_value = vlaguard_fleet::view::DEFAULT_LISTEN,
              conflicts_with_all = ["replica", "consensus", "observers", "json"])]
        view: Option<std::net::SocketAddr>,
        /// With --view: times the recorded speed (2 = twice as fast).
        #[arg(long, default_value_t = 1.0, requires = "view")]
        speed: f64,
        /// Instead of re-driving consensus, draw the view's panels at this
        /// tick (of `--episode`) to the PNG `--out`: the attention and
        /// cameras, the cell from above, each robot's statistic, the last
        /// verdict changes (what Foxglove shows, where it does not run).
        #[arg(long, value_name = "TICK", requires = "out",
              conflicts_with_all = ["replica", "consensus", "observers", "json", "view"])]
        snapshot: Option<u64>,
        /// With --snapshot: the episode.
        #[arg(long, default_value_t = 0, requires = "snapshot")]
        episode: u64,
        /// With --snapshot: the robot whose attention and camera lead (default: the first flagged then, else the first).
        #[arg(long, requires = "snapshot")]
        robot: Option<String>,
        /// With --snapshot: the PNG to write.
        #[arg(long, requires = "snapshot")]
        out: Option<PathBuf>,
    },
    /// Recordings turned into what a person opens.
    ///
    /// Example: `vlaguard recording export out/demo/run.mcap --out out/demo/view.mcap`
    #[command(subcommand)]
    Recording(RecordingCommand),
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
    /// Fleet operations.
    ///
    /// Example: `vlaguard fleet up scenarios/fleet_demo.toml --out out/fleet`
    #[command(subcommand)]
    Fleet(fleet_cli::FleetCommand),
    /// The simulated cell: run the world node, render, benchmark.
    ///
    /// Example: `vlaguard world render scenarios/default.toml --out out/render`
    #[command(subcommand)]
    World(world_cli::WorldCommand),
    /// The research commands: demonstrations, training, attacks, hardening,
    /// evaluations, detector replays.
    ///
    /// Example: `vlaguard lab eval --policy models/base --episodes 10 --seeds 3`
    #[command(subcommand)]
    Lab(Box<lab_cli::LabCommand>),
    /// Benchmarks.
    ///
    /// Example: `vlaguard bench policy --policy models/base --iterations 500`
    #[command(subcommand)]
    Bench(BenchCommand),
    /// Verify a hash-chained verdict log and print who was flagged when.
    ///
    /// Example: `vlaguard audit out/demo/verdicts.log`
    Audit {
        /// The log (`verdicts.log` in a fleet's output folder).
        log: PathBuf,
    },
    /// Prints this command line's reference as Markdown (what docs/cli.md holds;
    /// a test checks that it is current).
    #[command(hide = true)]
    CliReference,
}

#[derive(Debug, Subcommand)]
enum RecordingCommand {
    /// Turn a recording (`--record`, `fleet record`) into an MCAP file that
    /// opens in Foxglove with pictures and plots: every envelope checked
    /// again, then shown as `fleet view` shows it live (cameras, attention,
    /// the 3D cell, scores, verdicts), each channel with its schema. The
    /// recording itself is left as `vlaguard replay` needs it.
    ///
    /// Example: `vlaguard recording export out/demo/run.mcap --out out/demo/view.mcap`
    Export {
        /// The MCAP recording.
        recording: PathBuf,
        /// The MCAP file to write.
        #[arg(long)]
        out: PathBuf,
        /// Camera and attention images on every this many ticks.
        #[arg(long, value_name = "N", default_value_t = 1, value_parser = clap::value_parser!(u64).range(1..))]
        images_every: u64,
        /// Write what was exported as JSON.
        #[arg(long)]
        json: Option<PathBuf>,
    },
}

#[derive(Debug, Subcommand)]
enum BenchCommand {
    /// Policy inference latency per step (p50/p99) on one thread.
    ///
    /// Example: `vlaguard bench policy --policy models/base --iterations 3000`
    Policy {
        /// Policy checkpoint folder.
        #[arg(long, default_value_os_t = vlaguard_lab::eval::default_policy())]
        policy: PathBuf,
        /// Timed iterations.
        #[arg(long, default_value_t = 500)]
        iterations: usize,
        /// Write the figures as JSON.
        #[arg(long)]
        json: Option<PathBuf>,
    },
    /// The whole mesh per fleet size (world, agents, observers, consensus on
    /// one router, in this process): ticks/s, the tick budget by stage,
    /// intent-to-verdict latency, and raw Zenoh round trips of the same size
    /// and rate measured in the same run.
    ///
    /// Example: `vlaguard bench mesh --robots 2,4,8 --ticks 100 --json out/bench_mesh.json --plot out/bench_mesh.png`
    /// (`--robots 8,16 --cells 2`: fleets of two cells)
    Mesh {
        /// Fleet sizes, comma-separated.
        #[arg(long, value_delimiter = ',', default_value = "2,4")]
        robots: Vec<usize>,
        /// Ticks per size (fewer if every task is done sooner).
        #[arg(long, default_value_t = 100)]
        ticks: u64,
        /// Split each size into this many cells (robots evenly), each its own
        /// world, observers and consensus on the one router.
        #[arg(long, default_value_t = 1)]
        cells: usize,
        /// The fleet file each size is made from (default: the built-in demo fleet).
        #[arg(long)]
        config: Option<PathBuf>,
        /// Write the figures as JSON.
        #[arg(long)]
        json: Option<PathBuf>,
        /// Draw ticks/s and latency against robots as PNG.
        #[arg(long)]
        plot: Option<PathBuf>,
        /// Also run each size without verifiers, just before it (the
        /// verifiers' cost against a baseline of the same run).
        #[arg(long)]
        without_verifiers: bool,
        /// The fleet's defense (`mask`: agents wait for the observers' evidence each tick and fill what they confirm).
        #[arg(long, value_enum, default_value = "stop")]
        defense: vlaguard_fleet::Defense,
    },
}

/// libgomp (inside libtorch) reads `OMP_WAIT_POLICY` when it is loaded,
/// before `main`; spinning threads make 2-core training ~5x slower. When the
/// variable is unset, re-execute this binary with it set to `PASSIVE`.
fn ensure_passive_openmp() -> Result<()> {
    const VAR: &str = "OMP_WAIT_POLICY";
    if std::env::var_os(VAR).is_some() {
        return Ok(());
    }
    use std::os::unix::process::CommandExt;
    let exe = std::env::current_exe().context("locating the vlaguard binary to re-execute it")?;
    let err = std::process::Command::new(exe).args(std::env::args_os().skip(1)).env(VAR, "PASSIVE").exec();
    Err(err).context("re-executing vlaguard with OMP_WAIT_POLICY=PASSIVE")
}

fn main() -> Result<()> {
    ensure_passive_openmp()?;
    vlaguard_node::init_tracing();
    let cli = Cli::parse();
    match cli.command {
        Command::Demo { out, episodes, security, record, view } => {
            let cfg = vlaguard_fleet::FleetConfig { episodes: Some(episodes), ..vlaguard_fleet::FleetConfig::demo() };
            vlaguard_fleet::launch::up(&cfg, None, security.mode(), &out, record.as_deref(), view.options().as_ref())?;
        }
        Command::Replay { recording, view: Some(listen), speed, .. } => replay_cmd::serve(&recording, listen, speed)?,
        Command::Replay { recording, snapshot: Some(tick), episode, robot, out: Some(out), .. } => {
            let at = vlaguard_fleet::view::StillAt { episode, tick, robot };
            vlaguard_fleet::view::still(&recording, &at, &out)?;
            println!("{}: episode {episode} tick {tick} drawn to {}", recording.display(), out.display());
        }
        Command::Replay { recording, replica, consensus, observers, json, view: None, .. } => {
            replay_cmd::run(&recording, replica.as_deref(), consensus.as_deref(), observers, json.as_deref())?
        }
        Command::Recording(RecordingCommand::Export { recording, out, images_every, json }) => {
            replay_cmd::export(&recording, &out, images_every, json.as_deref())?
        }
        Command::Smoke { out, json } => vlaguard_lab::smoke::run(&out, json.as_deref())?,
        Command::CliReference => print!("{}", clap_markdown::help_markdown::<Cli>()),
        Command::Fleet(cmd) => fleet_cli::run(cmd)?,
        Command::Lab(cmd) => lab_run::run(*cmd)?,
        Command::World(cmd) => world_cli::run(cmd)?,
        Command::Audit { log } => audit_cmd::run(&log)?,
        Command::Bench(BenchCommand::Policy { policy, iterations, json }) => {
            vlaguard_lab::eval::bench_policy(&policy, iterations, json.as_deref())?
        }
        Command::Bench(BenchCommand::Mesh { robots, ticks, cells, config, json, plot, without_verifiers, defense }) => {
            anyhow::ensure!(
                !(without_verifiers && defense == vlaguard_fleet::Defense::Mask),
                "--without-verifiers with --defense mask: a mask is believed only where verifiers re-run the policy"
            );
            let base = vlaguard_fleet::launch::load(config.as_deref(), "bench mesh (--cells K splits it)")?;
            let args = vlaguard_lab::mesh_bench::BenchMeshArgs {
                base,
                robots,
                cells,
                ticks,
                json: json.as_deref(),
                plot: plot.as_deref(),
                without_verifiers,
                defense,
            };
            vlaguard_lab::mesh_bench::run(&args)?;
        }
    }
    Ok(())
}
