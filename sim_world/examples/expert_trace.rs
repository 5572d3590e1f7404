//! Prints an expert's phase, tool and cube positions each tick (development aid).
use vlaguard_sim_world::{scenario::TaskChoice, Scenario, World};

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().collect();
    let seed: u64 = args.get(1).map(|s| s.parse()).transpose()?.unwrap_or(0);
    let scenario = Scenario { robots: 1, task: TaskChoice::Push, ..Scenario::default() };
    let mut world = World::new(scenario, seed)?;
    let mut e = vlaguard_sim_world::expert::expert_for(&world, 0);
    let cube = world.layout().stations[0].cubes[0].name.clone();
    let zone = world.layout().stations[0].zones[0].name.clone();
    println!("zone {:?}", world.named_position(&zone));
    for _ in 0..160 {
        let v = vlaguard_sim_world::expert::view_of(&world, 0);
        let a = e.act(&v);
        let c = world.body_position(&cube).unwrap_or_default();
        println!(
            "t{:3} {:?} tcp [{:.3} {:.3} {:.3}] yaw {:.2} cube [{:.3} {:.3} {:.3}] a {:?}",
            world.tick(),
            e.phase(),
            v.tcp[0],
            v.tcp[1],
            v.tcp[2],
            v.tcp_yaw,
            c[0],
            c[1],
            c[2],
            a.delta_position
        );
        world.step(&[Some(a)]);
        if world.station_success(0) {
            println!("success");
            break;
        }
    }
    Ok(())
}
