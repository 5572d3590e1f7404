//! `vlaguard`: the operator's command. It wires the crates together and owns
//! no logic of its own.

use std::path::PathBuf;

use anyhow::Result;
use clap::{Parser, Subcommand};

mod demo;
mod net_args;
mod report;
mod runtime;
mod world_cmd;

/// VLAGuard Mesh: a network defense for VLA robots against adversarial patches.
#[derive(Debug, Parser)]
#[command(version, about, long_about = None)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Debug, Subcommand)]
enum Command {
    /// Run the demo: for now a smoke of the whole native stack (MuJoCo
    /// physics + headless rendering, a libtorch training step, a Zenoh round
    /// trip on loopback).
    Demo {
        /// Folder for the rendered PNG.
        #[arg(long, default_value = "out/demo")]
        out: PathBuf,
        /// Also write the figures as JSON to this path.
        #[arg(long)]
        json: Option<PathBuf>,
    },
    /// The simulated cell: run the world node, render, benchmark.
    #[command(subcommand)]
    World(world_cmd::WorldCommand),
}

fn main() -> Result<()> {
    runtime::ensure_passive_openmp()?;
    runtime::init_tracing();
    let cli = Cli::parse();
    match cli.command {
        Command::Demo { out, json } => demo::run(&out, json.as_deref()),
        Command::World(cmd) => world_cmd::run(cmd),
    }
}
