//! Where a benchmark's CPU goes, from the OS: every thread's user and
//! system time (`/proc/self/task/*/stat`), sampled while the run goes so
//! that threads which end before it are counted, grouped by the thread's
//! name (the in-process mesh names its node threads `world`, `agent-r0`,
//! `observer-o0`, `verifier-v0`, `consensus-...`; threads a node starts,
//! libtorch's among them, inherit its name; Mesa's render workers are
//! `llvmpipe-N`), and the process's own total (`/proc/self/stat`), which
//! also holds the time of threads that ended between two samples.

use std::collections::BTreeMap;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use serde::Serialize;

/// How often the threads are read.
const EVERY: Duration = Duration::from_millis(100);
/// Clock ticks a second in /proc's times (USER_HZ, 100 on Linux).
const TICKS_PER_S: f64 = 100.0;

/// A run's CPU time by thread group, and the machine's limit.
#[derive(Debug, Clone, Default, PartialEq, Serialize)]
pub struct CpuAccount {
    /// CPU time (ms) per group of threads over the run.
    pub by_group_ms: BTreeMap<String, f64>,
    /// The process's CPU time (ms) over the run, every thread included.
    pub total_ms: f64,
    /// Wall time of the run (s).
    pub wall_s: f64,
    /// Cores the machine has.
    pub cores: usize,
}

impl CpuAccount {
    /// The share of the machine the run kept busy (1 = every core all the time).
    pub fn busy_share(&self) -> f64 {
        self.total_ms / 1e3 / (self.wall_s * self.cores.max(1) as f64).max(1e-9)
    }
}

/// CPU time per world tick (from the OS), and what the machine could hold
/// at that cost.
#[derive(Debug, Clone, Default, PartialEq, Serialize)]
pub struct CpuPerTick {
    /// CPU (ms) per tick by thread group.
    pub by_group_ms: BTreeMap<String, f64>,
    /// The whole process's CPU (ms) per tick.
    pub total_ms: f64,
    /// Cores.
    pub cores: usize,
    /// Ticks/s the cores could run at this CPU per tick (cores / CPU per tick).
    pub limit_ticks_per_s: f64,
    /// The ticks/s run as a share of that limit.
    pub share_of_limit: f64,
}

impl CpuPerTick {
    /// The account of `ticks` world ticks (every cell's) of a run that held `ticks_per_s`, per tick.
    pub fn of(account: &CpuAccount, ticks: u64, ticks_per_s: f64) -> Self {
        let ticks = ticks.max(1) as f64;
        let total_ms = account.total_ms / ticks;
        let limit = if total_ms > 0.0 { 1e3 * account.cores as f64 / total_ms } else { 0.0 };
        Self {
            by_group_ms: account.by_group_ms.iter().map(|(g, ms)| (g.clone(), ms / ticks)).collect(),
            total_ms,
            cores: account.cores,
            limit_ticks_per_s: limit,
            share_of_limit: if limit > 0.0 { ticks_per_s / limit } else { 0.0 },
        }
    }
}

/// The group a thread's name puts it in.
pub fn group_of(name: &str) -> &'static str {
    let prefixes = [
        ("world", "world (physics, publish)"),
        ("llvmpipe", "render (llvmpipe)"),
        ("agent-", "agents"),
        ("observer-", "observers"),
        ("verifier-", "verifiers"),
        ("consensus", "consensus"),
    ];
    prefixes.iter().find(|(p, _)| name.starts_with(p)).map_or("zenoh and the rest", |(_, g)| g)
}

/// One thread's name and CPU ticks, from its `stat` line.
fn parse_stat(line: &str) -> Option<(String, u64)> {
    let (open, close) = (line.find('(')?, line.rfind(')')?);
    let name = line.get(open + 1..close)?.to_owned();
    let fields: Vec<&str> = line.get(close + 1..)?.split_whitespace().collect();
    // After the name: state is field 3 of the line, utime 14 and stime 15.
    let utime: u64 = fields.get(11)?.parse().ok()?;
    let stime: u64 = fields.get(12)?.parse().ok()?;
    Some((name, utime + stime))
}

fn read_threads() -> BTreeMap<u64, (String, u64)> {
    let Ok(dir) = std::fs::read_dir("/proc/self/task") else { return BTreeMap::new() };
    dir.filter_map(|e| {
        let e = e.ok()?;
        let tid: u64 = e.file_name().to_str()?.parse().ok()?;
        let line = std::fs::read_to_string(e.path().join("stat")).ok()?;
        Some((tid, parse_stat(&line)?))
    })
    .collect()
}

fn process_ticks() -> u64 {
    std::fs::read_to_string("/proc/self/stat").ok().and_then(|l| parse_stat(&l)).map_or(0, |(_, t)| t)
}

/// Per thread id: its name, its CPU ticks when first seen (0 for a thread
/// born during the run) and when last seen.
type Seen = Arc<Mutex<BTreeMap<u64, (String, u64, u64)>>>;

/// Samples the process's threads until [`CpuSampler::finish`].
pub struct CpuSampler {
    stop: Arc<AtomicBool>,
    thread: Option<JoinHandle<()>>,
    seen: Seen,
    started: Instant,
    process_before: u64,
}

impl CpuSampler {
    /// Starts sampling; the threads' time so far is not counted.
    pub fn start() -> Self {
        let baseline = read_threads();
        let seen: Seen = Arc::new(Mutex::new(
            baseline.into_iter().map(|(tid, (name, t))| (tid, (name, t, t))).collect::<BTreeMap<_, _>>(),
        ));
        let stop = Arc::new(AtomicBool::new(false));
        let (flag, into) = (stop.clone(), seen.clone());
        let thread = std::thread::Builder::new()
            .name("cpu-sampler".into())
            .spawn(move || {
                while !flag.load(Ordering::Relaxed) {
                    sample(&into);
                    std::thread::sleep(EVERY);
                }
            })
            .ok();
        Self { stop, thread, seen, started: Instant::now(), process_before: process_ticks() }
    }

    /// Stops and adds up.
    pub fn finish(mut self) -> CpuAccount {
        self.stop.store(true, Ordering::Relaxed);
        if let Some(t) = self.thread.take() {
            t.join().ok();
        }
        sample(&self.seen);
        let mut by_group_ms: BTreeMap<String, f64> = BTreeMap::new();
        if let Ok(seen) = self.seen.lock() {
            for (name, first, last) in seen.values() {
                let ms = last.saturating_sub(*first) as f64 / TICKS_PER_S * 1e3;
                *by_group_ms.entry(group_of(name).to_owned()).or_default() += ms;
            }
        }
        let total_ms = process_ticks().saturating_sub(self.process_before) as f64 / TICKS_PER_S * 1e3;
        // What threads did between their last sample and their end is only in the total.
        let counted: f64 = by_group_ms.values().sum();
        *by_group_ms.entry("zenoh and the rest".to_owned()).or_default() += (total_ms - counted).max(0.0);
        CpuAccount {
            by_group_ms,
            total_ms,
            wall_s: self.started.elapsed().as_secs_f64(),
            cores: std::thread::available_parallelism().map_or(1, |n| n.get()),
        }
    }
}

fn sample(into: &Mutex<BTreeMap<u64, (String, u64, u64)>>) {
    let now = read_threads();
    if let Ok(mut seen) = into.lock() {
        for (tid, (name, t)) in now {
            let e = seen.entry(tid).or_insert((name.clone(), 0, 0));
            // A tid reused by a new thread starts over from 0.
            if e.0 != name || t < e.2 {
                *e = (name, 0, t);
            }
            e.2 = e.2.max(t);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_stat_line_gives_the_name_and_user_plus_system_ticks() {
        let line = "4242 (agent-r0 (x)) S 1 4242 4242 0 -1 4194368 100 0 0 0 250 31 0 0 20 0 9 0 1000 0 0";
        assert_eq!(parse_stat(line), Some(("agent-r0 (x)".to_owned(), 281)));
        assert_eq!(parse_stat("garbage"), None);
        assert_eq!(group_of("agent-r3"), "agents");
        assert_eq!(group_of("llvmpipe-1"), "render (llvmpipe)");
        assert_eq!(group_of("tokio-runtime-w"), "zenoh and the rest");
    }

    #[test]
    fn a_busy_thread_is_counted_in_its_group() {
        let sampler = CpuSampler::start();
        std::thread::Builder::new()
            .name("agent-test".into())
            .spawn(|| {
                // 300 ms of its own CPU, however loaded the machine; then
                // alive long enough for a sample to see all of it.
                let own = || std::fs::read_to_string("/proc/thread-self/stat").ok().and_then(|l| parse_stat(&l));
                let mut x = 0u64;
                while own().is_some_and(|(_, t)| t < 30) {
                    for _ in 0..100_000 {
                        x = x.wrapping_mul(31).wrapping_add(1);
                    }
                }
                std::hint::black_box(x);
                std::thread::sleep(Duration::from_millis(500));
            })
            .unwrap()
            .join()
            .unwrap();
        let account = sampler.finish();
        let agents = account.by_group_ms.get("agents").copied().unwrap_or(0.0);
        assert!(agents >= 290.0, "{account:?}");
        assert!(account.total_ms >= agents, "{account:?}");
        assert!(account.busy_share() > 0.0, "{account:?}");
    }
}
