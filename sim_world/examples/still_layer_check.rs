//! Whole expert-driven episodes, every camera drawn as shipped (the moving
//! geoms over a still layer) and drawing every geom: prints, per seed, the
//! frames compared and the largest difference of any value.
//!
//!     cargo run --release -p vlaguard-sim-world --example still_layer_check -- ROBOTS FIRST_SEED SEEDS TICKS [SCENARIO.toml]
use vlaguard_sim_world::camera::{camera_list, Cameras, Culling};
use vlaguard_sim_world::{Scenario, World};

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let mut args: Vec<String> = std::env::args().skip(1).collect();
    let base =
        if args.len() > 4 { Scenario::load(std::path::Path::new(&args.remove(4)))? } else { Scenario::default() };
    let args: Vec<u64> = args.iter().map(|s| s.parse()).collect::<Result<_, _>>()?;
    let arg = |i: usize, default: u64| args.get(i).copied().unwrap_or(default);
    let (robots, first, seeds, ticks) = (arg(0, 4) as usize, arg(1, 9000), arg(2, 3), arg(3, 150));
    let (mut frames, mut worst, mut changed) = (0u64, 0u8, 0u64);
    for seed in first..first + seeds {
        let mut world = World::new(Scenario { robots, ..base.clone() }, seed)?;
        let mut shipped = Cameras::with_culling(&world, Culling::SHIPPED)?;
        let mut every = Cameras::with_culling(&world, Culling::Off)?;
        let mut experts: Vec<_> = (0..robots).map(|i| vlaguard_sim_world::expert::expert_for(&world, i)).collect();
        let (mut seed_frames, mut seed_worst) = (0u64, 0u8);
        for _ in 0..ticks {
            let tick = world.tick();
            for (name, id, size) in camera_list(&world) {
                if !vlaguard_sim_world::camera::camera_due(&world, &id, tick) {
                    continue;
                }
                let a = shipped.render(&mut world, &name, id.clone(), size)?;
                let b = every.render(&mut world, &name, id, size)?;
                let diff = a.rgb.iter().zip(&b.rgb).map(|(x, y)| x.abs_diff(*y)).max().unwrap_or(0);
                let n = a.rgb.iter().zip(&b.rgb).filter(|(x, y)| x != y).count() as u64;
                if n > 0 {
                    let first = a.rgb.iter().zip(&b.rgb).position(|(x, y)| x != y).unwrap_or(0) / 3;
                    let w = a.width as usize;
                    println!(
                        "  seed {seed} tick {} {name}: {n} values differ by up to {diff}, first at pixel ({}, {}): {:?} against {:?}",
                        world.tick(),
                        first % w,
                        first / w,
                        &a.rgb[3 * first..3 * first + 3],
                        &b.rgb[3 * first..3 * first + 3]
                    );
                }
                changed += n;
                seed_worst = seed_worst.max(diff);
                seed_frames += 1;
            }
            let actions: Vec<_> =
                (0..robots).map(|i| Some(experts[i].act(&vlaguard_sim_world::expert::view_of(&world, i)))).collect();
            world.step(&actions);
        }
        println!("seed {seed}: {seed_frames} frames, largest difference {seed_worst}");
        frames += seed_frames;
        worst = worst.max(seed_worst);
    }
    println!(
        "{robots} robots, seeds {first}..{}: {frames} frames, {changed} values changed, largest difference {worst}",
        first + seeds
    );
    Ok(())
}
