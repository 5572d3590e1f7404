//! Expert success rate per family over seeds (development aid; the test and
//! `vlaguard world experts` report the same).
use vlaguard_sim_world::{expert, scenario::TaskChoice, Scenario, World};

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().collect();
    let seeds: u64 = args.get(1).map(|s| s.parse()).transpose()?.unwrap_or(10);
    let verbose = args.len() > 2;
    for task in [TaskChoice::PickPlace, TaskChoice::Stack, TaskChoice::Push, TaskChoice::Sort] {
        let scenario = Scenario { robots: 1, task, ..Scenario::default() };
        let mut ok = 0;
        let mut ticks = 0;
        for seed in 0..seeds {
            let mut world = World::new(scenario.clone(), seed)?;
            let out = expert::run_experts(&mut world);
            if verbose && !out[0].success { println!("{task:?} seed {seed} failed: {:?} ", out[0]); }
            ok += out[0].success as u32;
            ticks += out[0].ticks;
        }
        println!("{task:?}: {ok}/{seeds} mean ticks {:.0}", ticks as f64 / seeds as f64);
    }
    Ok(())
}
