//! `vlaguard world bench`: the cell's ticks/s and what a camera frame costs,
//! with the cameras as shipped ([`Culling::SHIPPED`]) and, in the same run,
//! as a baseline (by default every geom in every camera, the frames before
//! culling): alternated per size, so each ratio has its own baseline.
//! Each run's CPU from the OS, by thread group, and the machine's limit.

use serde::Serialize;
use vlaguard_sim_world::bench::{bench_ticks, BenchRow};
use vlaguard_sim_world::camera::Culling;
use vlaguard_sim_world::{Scenario, SimError};

use crate::cpu::{CpuPerTick, CpuSampler};
use crate::mesh_eval::quantile;

/// One timed run of one cell size.
#[derive(Debug, Clone, Serialize)]
pub struct WorldBenchRun {
    /// The world's own figures.
    pub bench: BenchRow,
    /// CPU per tick, by thread group (`world` is physics and the GL calls;
    /// `render (llvmpipe)` Mesa's rasterizer threads).
    pub cpu: CpuPerTick,
}

/// A size's runs, shipped and baseline, and their ratios (medians of the pairs).
#[derive(Debug, Clone, Serialize)]
pub struct WorldBenchSize {
    /// Robots in the cell.
    pub robots: usize,
    /// Runs of the baseline, in order.
    pub baseline: Vec<WorldBenchRun>,
    /// Runs as shipped, each right after its baseline.
    pub shipped: Vec<WorldBenchRun>,
    /// Median (nearest rank) over the pairs of shipped frame ms / baseline frame ms.
    pub frame_ratio: f64,
    /// Median over the pairs of shipped ticks/s / baseline ticks/s.
    pub ticks_ratio: f64,
}

/// Runs `pairs` alternated pairs (`baseline`, then shipped) of `ticks` ticks per size.
pub fn world_bench(
    base: &Scenario,
    sizes: &[usize],
    ticks: u64,
    pairs: usize,
    baseline: Culling,
    mut progress: impl FnMut(usize, &WorldBenchRun),
) -> Result<Vec<WorldBenchSize>, SimError> {
    let mut out = Vec::new();
    for &robots in sizes {
        let (mut base_runs, mut shipped) = (Vec::new(), Vec::new());
        for _ in 0..pairs.max(1) {
            for (culling, into) in [(baseline, &mut base_runs), (Culling::SHIPPED, &mut shipped)] {
                let run = timed(base, robots, ticks, culling)?;
                progress(robots, &run);
                into.push(run);
            }
        }
        let ratio = |f: fn(&BenchRow) -> f64| {
            let pairs: Vec<f64> =
                base_runs.iter().zip(&shipped).map(|(u, c)| f(&c.bench) / f(&u.bench).max(1e-12)).collect();
            quantile(&pairs, 0.5).unwrap_or(f64::NAN)
        };
        let (frame_ratio, ticks_ratio) = (ratio(|b| b.frame_ms), ratio(|b| b.ticks_per_second));
        out.push(WorldBenchSize { robots, baseline: base_runs, shipped, frame_ratio, ticks_ratio });
    }
    Ok(out)
}

/// One run, on a thread named `world` so the CPU account groups it as such.
fn timed(base: &Scenario, robots: usize, ticks: u64, culling: Culling) -> Result<WorldBenchRun, SimError> {
    std::thread::scope(|scope| {
        // Started as the timed ticks begin: building the world and its renderers is not counted.
        let mut sampler = None;
        let run = std::thread::Builder::new()
            .name("world".into())
            .spawn_scoped(scope, || {
                let run = bench_ticks(base, robots, ticks, 0, culling, || sampler = Some(CpuSampler::start()));
                (run, sampler.map(CpuSampler::finish))
            })
            .map_err(|e| SimError::Render(format!("starting the bench thread: {e}")))?
            .join()
            .map_err(|_| SimError::Render("the bench thread panicked".into()))?;
        let (run, account) = (run.0?, run.1.unwrap_or_default());
        let cpu = CpuPerTick::of(&account, ticks, run.ticks_per_second);
        Ok(WorldBenchRun { bench: run, cpu })
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_small_cell_is_timed_culled_and_not_with_its_cpu() {
        let sizes = world_bench(&Scenario::default(), &[2], 3, 1, Culling::Off, |_, _| {}).unwrap();
        let s = &sizes[0];
        assert_eq!((s.robots, s.baseline.len(), s.shipped.len()), (2, 1, 1));
        let (u, c) = (&s.baseline[0], &s.shipped[0]);
        assert_eq!((u.bench.culling, c.bench.culling), (Culling::Off, Culling::SHIPPED));
        assert_eq!(u.bench.render_split_ms.frames, c.bench.render_split_ms.frames);
        assert!(c.bench.render_split_ms.geoms < u.bench.render_split_ms.geoms, "{c:?} against {u:?}");
        assert!(s.frame_ratio.is_finite() && s.frame_ratio > 0.0);
        // The bench thread's CPU is counted as the world's.
        assert!(c.cpu.by_group_ms.get("world (physics, publish)").is_some_and(|&ms| ms > 0.0), "{:?}", c.cpu);
        assert!(c.cpu.total_ms > 0.0 && c.cpu.limit_ticks_per_s > 0.0);
    }
}
