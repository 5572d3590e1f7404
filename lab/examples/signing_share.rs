//! What signing costs the demo: runs the demo fleet in one process (every
//! node a thread, real Zenoh, signed and checked messages) and prints, from
//! the same run, the world's tick time and the CPU time all nodes together
//! spent signing and verifying per tick. There is no unsigned mode to
//! compare against (a fleet never runs without signatures), so the figure
//! is a bound: were all of that work on the tick's critical path, a tick
//! without it would take (tick - signature work), and the ratio printed is
//! the most signing can slow a tick.
//!
//! `cargo run --release -p vlaguard-lab --example signing_share -- [EPISODES]` (default 2).

use std::sync::atomic::Ordering;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use anyhow::{Context, Result};
use vlaguard_fleet::{run_in_process, FleetConfig};
use vlaguard_protocol::codec::signature_cost;

fn main() -> Result<()> {
    let episodes: u64 = std::env::args().nth(1).map(|s| s.parse()).transpose().context("EPISODES")?.unwrap_or(2);
    let cfg = FleetConfig { episodes: Some(episodes), ..FleetConfig::demo() };
    let robots = cfg.robots().len() as u64;
    // The window measured: from the first judged tick to the last one (no
    // start-up, no shutdown), watched from the run's control thread.
    let window = Arc::new(Mutex::new(None));
    let seen = window.clone();
    let outcome = run_in_process(&cfg, move |switches| {
        let judged = || switches.judged.load(Ordering::Relaxed);
        while judged() == 0 {
            std::thread::sleep(Duration::from_millis(1));
        }
        let first = (Instant::now(), judged(), signature_cost());
        let mut last = first;
        // Done once nothing is judged for a second (the world has ended).
        while last.0.elapsed() < Duration::from_secs(1) {
            std::thread::sleep(Duration::from_millis(1));
            if judged() != last.1 {
                last = (Instant::now(), judged(), signature_cost());
            }
        }
        if let Ok(mut w) = seen.lock() {
            *w = Some((first, last));
        }
    })?;
    let Some(((t0, j0, c0), (t1, j1, c1))) = window.lock().ok().and_then(|w| *w) else {
        anyhow::bail!("no tick was judged");
    };
    let ticks = ((j1 - j0) / robots).max(1) as f64;
    let wall_ms = (t1 - t0).as_secs_f64() * 1e3;
    let (signed, verified) = (c1.signed - c0.signed, c1.verified - c0.verified);
    let (sign_ms, verify_ms) = ((c1.sign_ns - c0.sign_ns) as f64 / 1e6, (c1.verify_ns - c0.verify_ns) as f64 / 1e6);
    let tick_ms = wall_ms / ticks;
    let crypto_per_tick = (sign_ms + verify_ms) / ticks;
    println!(
        "demo fleet, {episodes} episodes, {} world ticks; measured over {ticks:.0} judged ticks: {tick_ms:.2} ms a tick (wall)",
        outcome.world.ticks
    );
    println!(
        "signatures: {signed} signed ({:.1} us each), {verified} verified ({:.1} us each), timed inside each call",
        sign_ms * 1e3 / signed.max(1) as f64,
        verify_ms * 1e3 / verified.max(1) as f64,
    );
    println!(
        "per tick: {crypto_per_tick:.2} ms of signature work (all nodes) = {:.1}% of the tick; \
         tick with / without signatures <= {:.3}",
        100.0 * crypto_per_tick / tick_ms,
        tick_ms / (tick_ms - crypto_per_tick).max(1e-9)
    );
    let success: Vec<String> = outcome.world.episodes.iter().map(|e| format!("{:?}", e.success)).collect();
    println!("episode success: {}", success.join(" "));
    Ok(())
}
