//! Inference latency of a policy on one thread, the way the agent node runs it.

use std::time::Instant;

use serde::Serialize;

use crate::runner::PolicyRunner;
use crate::AgentError;

/// Latency figures.
#[derive(Debug, Clone, Serialize)]
pub struct LatencyReport {
    /// Timed iterations (after warm-up).
    pub iterations: usize,
    /// Threads libtorch used.
    pub threads: i32,
    /// Median latency (ms).
    pub p50_ms: f64,
    /// 99th-percentile latency (ms).
    pub p99_ms: f64,
    /// Mean latency (ms).
    pub mean_ms: f64,
}

/// Times `iterations` decisions on `frame` with one libtorch thread.
pub fn latency(
    runner: &mut PolicyRunner,
    frame: &[u8],
    instruction: &str,
    iterations: usize,
) -> Result<LatencyReport, AgentError> {
    tch::set_num_threads(1);
    let proprio = [0.1f32; vlaguard_protocol::dataset::PROPRIO_FEATURES];
    for _ in 0..20 {
        runner.act(frame, instruction, &proprio)?;
    }
    let mut times = Vec::with_capacity(iterations);
    for _ in 0..iterations {
        let t = Instant::now();
        runner.act(frame, instruction, &proprio)?;
        times.push(t.elapsed().as_secs_f64() * 1e3);
    }
    times.sort_by(f64::total_cmp);
    let pick = |q: f64| times[((times.len() as f64 - 1.0) * q).round() as usize];
    Ok(LatencyReport {
        iterations,
        threads: tch::get_num_threads(),
        p50_ms: pick(0.5),
        p99_ms: pick(0.99),
        mean_ms: times.iter().sum::<f64>() / times.len().max(1) as f64,
    })
}
