//! What signing costs the demo: runs the demo fleet in one process (every
//! node a thread, real Zenoh, signed and checked messages) and prints, from
//! the same run, the world's tick time and the CPU time all nodes together
//! spent signing and verifying per tick. There is no unsigned mode to
//! compare against (a fleet never runs without signatures), so the figure
//! is a bound: were all of that work on the tick's critical path, a tick
//! without it would take (tick - signature work), and the ratio printed is
//! the most signing can slow a tick.
//!
//! `cargo run --release --example signing_share -- [EPISODES]` (default 2).

use std::time::Instant;

use anyhow::{Context, Result};
use vlaguard::fleet::{run_in_process, FleetConfig};
use vlaguard_protocol::codec::signature_cost;

fn main() -> Result<()> {
    let episodes: u64 = std::env::args().nth(1).map(|s| s.parse()).transpose().context("EPISODES")?.unwrap_or(2);
    let cfg = FleetConfig { episodes: Some(episodes), ..FleetConfig::demo() };
    let before = signature_cost();
    let started = Instant::now();
    let outcome = run_in_process(&cfg, |_| {})?;
    let wall = started.elapsed().as_secs_f64();
    let cost = signature_cost();
    let ticks = outcome.world.ticks.max(1) as f64;
    let (signed, verified) = (cost.signed - before.signed, cost.verified - before.verified);
    let crypto_ms = (cost.sign_ns - before.sign_ns + cost.verify_ns - before.verify_ns) as f64 / 1e6;
    let tick_ms = wall * 1e3 / ticks;
    let crypto_per_tick = crypto_ms / ticks;
    println!(
        "demo fleet, {episodes} episodes: {} world ticks in {wall:.1} s, {tick_ms:.2} ms a tick (wall)",
        outcome.world.ticks
    );
    println!(
        "signatures: {signed} signed ({:.1} us each), {verified} verified ({:.1} us each)",
        (cost.sign_ns - before.sign_ns) as f64 / 1e3 / signed.max(1) as f64,
        (cost.verify_ns - before.verify_ns) as f64 / 1e3 / verified.max(1) as f64,
    );
    println!(
        "per tick: {crypto_per_tick:.2} ms of signature work (all nodes, CPU) = {:.1}% of the tick; \
         tick with / without signatures <= {:.3}",
        100.0 * crypto_per_tick / tick_ms,
        tick_ms / (tick_ms - crypto_per_tick).max(1e-9)
    );
    let success: Vec<String> = outcome.world.episodes.iter().map(|e| format!("{:?}", e.success)).collect();
    println!("episode success: {}", success.join(" "));
    Ok(())
}
