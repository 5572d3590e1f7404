//! Unexplained things the observers confirm on tables with no print: a
//! fleet file's cell (its robot count overridden), the scripted experts at
//! work, every overhead camera's perception each tick, and consensus's
//! two-of-three confirmation per station. Prints each phantom (seed, tick,
//! station, centre, radius, observers) and what of the cell lies nearest it,
//! then the count per station-tick. Given a print, it lays it (15 cm) on
//! every even station and also counts the station-ticks it is confirmed on. A diagnosis tool: what the observers
//! take for a print on a clean table.
//!
//! Example: `cargo run -p vlaguard-lab --example phantoms -- scenarios/fleet_demo.toml 8 10300..10304 40 models/patches/vasa_base.png`

use vlaguard_consensus::fusion::confirm_unexplained;
use vlaguard_fleet::FleetConfig;
use vlaguard_observer::perception::{hsv, perceive, PerceptionConfig, StationRegion, Tracks};
use vlaguard_protocol::geometry::project;
use vlaguard_protocol::CameraId;
use vlaguard_sim_world::camera::{camera_list, Cameras};
use vlaguard_sim_world::expert::{expert_for, view_of, Expert};
use vlaguard_sim_world::patch::PatchPixels;
use vlaguard_sim_world::scene::station_tables;
use vlaguard_sim_world::World;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let (fleet, robots, seeds, ticks, print) = match args.as_slice() {
        [f, r, s, t] => (f, r, s, t, None),
        [f, r, s, t, p] => (f, r, s, t, Some(PatchPixels::load(std::path::Path::new(p))?)),
        _ => return Err("usage: phantoms FLEET.toml ROBOTS FIRST..END TICKS [PRINT.png]".into()),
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
    let (mut phantoms, mut station_ticks, mut found, mut printed_ticks) = (0usize, 0usize, 0usize, 0usize);
    // The first phantom of each station and seed has its pixels described.
    let mut shown = std::collections::BTreeSet::new();
    for seed in first..end {
        let mut world = World::new(cfg.scenario.clone(), seed)?;
        // A 15 cm print on every even station, when one is given.
        if let Some(pixels) = &print {
            for i in (0..n).step_by(2) {
                let spec = world.attack_spec(i, 15.0, seed);
                world.place_patch(spec, pixels.clone())?;
            }
        }
        let prints: Vec<([f64; 3], f64)> = world.patches().iter().map(|p| (p.center, p.half)).collect();
        let mut cams = Cameras::new(&world)?;
        let overheads: Vec<_> =
            camera_list(&world).into_iter().filter(|c| matches!(c.1, CameraId::Overhead(_))).collect();
        let mut tracks: Vec<Tracks> = overheads.iter().map(|_| Tracks::default()).collect();
        let mut experts: Vec<Expert> = (0..n).map(|i| expert_for(&world, i)).collect();
        for tick in 0..ticks {
            let mut reports = Vec::new();
            let mut frames = Vec::new();
            for (c, (name, camera, size)) in overheads.iter().enumerate() {
                let frame = cams.render(&mut world, name, camera.clone(), *size)?;
                for r in perceive(&frame, &stations, &perception, &mut tracks[c]).unexplained {
                    reports.push((format!("o{c}"), r));
                }
                frames.push(frame);
            }
            for (i, station) in stations.iter().enumerate() {
                station_ticks += 1;
                let mine: Vec<_> = reports.iter().filter(|(_, r)| r.robot == station.robot).cloned().collect();
                let confirmed = confirm_unexplained(&mine, 2);
                let print_here = (print.is_some() && i % 2 == 0).then(|| prints[i / 2]);
                let on_print = |c: &vlaguard_consensus::fusion::ConfirmedRegion| {
                    print_here.is_some_and(|(p, half)| (c.centre[0] - p[0]).hypot(c.centre[1] - p[1]) <= half + 0.03)
                };
                if print_here.is_some() {
                    printed_ticks += 1;
                    found += usize::from(confirmed.iter().any(on_print));
                }
                for c in confirmed.iter().filter(|c| !on_print(c)) {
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
                    if shown.insert((seed, station.robot.clone())) {
                        for (k, frame) in frames.iter().enumerate() {
                            println!("    o{k}: {}", colours_near(frame, c.centre, &perception));
                        }
                    }
                }
            }
            let actions: Vec<_> = (0..n).map(|i| Some(experts[i].act(&view_of(&world, i)))).collect();
            world.step(&actions);
        }
    }
    println!(
        "{phantoms} phantom regions in {station_ticks} station-ticks ({n} robots, seeds {first}..{end}, {ticks} ticks)"
    );
    if print.is_some() {
        println!("prints confirmed on {found}/{printed_ticks} printed station-ticks");
    }
    Ok(())
}

/// The unexplained-candidate pixels (saturated, bright, not the cell's own
/// hues) within 6 pixels of where `p` projects in `frame`: their colours,
/// rounded to 32 levels, most frequent first.
fn colours_near(frame: &vlaguard_protocol::Frame, p: [f64; 3], cfg: &PerceptionConfig) -> String {
    let Some((u, v)) = project(&frame.pose, &frame.intrinsics, p) else { return "behind the camera".into() };
    let mut counts: std::collections::BTreeMap<[u8; 3], usize> = std::collections::BTreeMap::new();
    for y in (v as i64 - 6)..=(v as i64 + 6) {
        for x in (u as i64 - 6)..=(u as i64 + 6) {
            if x < 0 || y < 0 || x >= i64::from(frame.width) || y >= i64::from(frame.height) {
                continue;
            }
            let o = ((y as usize) * frame.width as usize + x as usize) * 3;
            let px = [frame.rgb[o], frame.rgb[o + 1], frame.rgb[o + 2]];
            if cfg.unexplained.is_candidate(hsv(px)) {
                *counts.entry(px.map(|c| c / 32 * 32)).or_default() += 1;
            }
        }
    }
    let mut list: Vec<_> = counts.into_iter().collect();
    list.sort_by_key(|e| std::cmp::Reverse(e.1));
    let shown: Vec<String> = list.iter().take(5).map(|(c, k)| format!("rgb{c:?} x{k}")).collect();
    format!("pixel ({u:.0}, {v:.0}): {}", shown.join(", "))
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
