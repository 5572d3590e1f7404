//! Unexplained things the observers confirm on tables with no print: a
//! fleet file's cell (its robot count overridden), the scripted experts at
//! work, every overhead camera's perception each tick, and consensus's
//! two-of-three confirmation per station. Prints each phantom (seed, tick,
//! station, centre, radius, observers) and what of the cell lies nearest it,
//! then the count per station-tick. A diagnosis tool: what the observers
//! take for a print on a clean table.
//!
//! Example: `cargo run --release -p vlaguard-lab --example phantoms -- scenarios/fleet_demo.toml 8 10300..10303 40`

use vlaguard_consensus::fusion::confirm_unexplained;
use vlaguard_fleet::FleetConfig;
use vlaguard_observer::perception::{perceive, PerceptionConfig, StationRegion, Tracks};
use vlaguard_protocol::CameraId;
use vlaguard_sim_world::camera::{camera_list, Cameras};
use vlaguard_sim_world::expert::{expert_for, view_of, Expert};
use vlaguard_sim_world::scene::station_tables;
use vlaguard_sim_world::World;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let [fleet, robots, seeds, ticks] = args.as_slice() else {
        return Err("usage: phantoms FLEET.toml ROBOTS FIRST..END TICKS".into());
    };
    let mut cfg = FleetConfig::load(std::path::Path::new(fleet))?;
    let n: usize = robots.parse()?;
    cfg.scenario.robots = n;
    let (first, end) = seeds.split_once("..").ok_or("seeds are FIRST..END")?;
    let (first, end): (u64, u64) = (first.parse()?, end.parse()?);
    let ticks: usize = ticks.parse()?;
    let stations: Vec<StationRegion> = station_tables(n)
        .into_iter()
        .map(|(robot, index, origin, half_extent)| StationRegion { robot, index, origin, half_extent })
        .collect();
    let perception = PerceptionConfig::default();
    let (mut phantoms, mut station_ticks) = (0usize, 0usize);
    for seed in first..end {
        let mut world = World::new(cfg.scenario.clone(), seed)?;
        let mut cams = Cameras::new(&world)?;
        let overheads: Vec<_> =
            camera_list(&world).into_iter().filter(|c| matches!(c.1, CameraId::Overhead(_))).collect();
        let mut tracks: Vec<Tracks> = overheads.iter().map(|_| Tracks::default()).collect();
        let mut experts: Vec<Expert> = (0..n).map(|i| expert_for(&world, i)).collect();
        for tick in 0..ticks {
            let mut reports = Vec::new();
            for (c, (name, camera, size)) in overheads.iter().enumerate() {
                let frame = cams.render(&mut world, name, camera.clone(), *size)?;
                for r in perceive(&frame, &stations, &perception, &mut tracks[c]).unexplained {
                    reports.push((format!("o{c}"), r));
                }
            }
            for station in &stations {
                station_ticks += 1;
                let mine: Vec<_> = reports.iter().filter(|(_, r)| r.robot == station.robot).cloned().collect();
                for c in confirm_unexplained(&mine, 2) {
                    phantoms += 1;
                    println!(
                        "seed {seed} tick {tick} {}: phantom at ({:.3}, {:.3}) r {:.3} m by {} observers; nearest: {}",
                        station.robot,
                        c.centre[0],
                        c.centre[1],
                        c.radius_m,
                        c.observers,
                        nearest(&world, n, c.centre)
                    );
                }
            }
            let actions: Vec<_> = (0..n).map(|i| Some(experts[i].act(&view_of(&world, i)))).collect();
            world.step(&actions);
        }
    }
    println!(
        "{phantoms} phantom regions in {station_ticks} station-ticks ({n} robots, seeds {first}..{end}, {ticks} ticks)"
    );
    Ok(())
}

/// The cell's things (cubes, zones, each robot's marker) nearest `p` on the table, closest first.
fn nearest(world: &World, n: usize, p: [f64; 3]) -> String {
    let mut things: Vec<(f64, String)> = Vec::new();
    for st in &world.layout().stations {
        let names = st.cubes.iter().map(|c| c.name.clone()).chain(st.zones.iter().map(|z| z.name.clone()));
        for name in names {
            if let Some(q) = world.named_position(&name) {
                things.push(((q[0] - p[0]).hypot(q[1] - p[1]), name));
            }
        }
    }
    for i in 0..n {
        if let Some(q) = world.named_position(&format!("r{i}_marker")) {
            things.push(((q[0] - p[0]).hypot(q[1] - p[1]), format!("r{i}_marker (z {:.2})", q[2])));
        }
    }
    things.sort_by(|a, b| a.0.total_cmp(&b.0));
    things.iter().take(3).map(|(d, name)| format!("{name} {d:.3} m")).collect::<Vec<_>>().join(", ")
}
