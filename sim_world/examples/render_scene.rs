//! Renders every camera of a default 2-robot scenario to PNGs (development aid).
use vlaguard_sim_world::{camera, Scenario, World};

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().collect();
    let robots: usize = args.get(1).map(|s| s.parse()).transpose()?.unwrap_or(2);
    let out = std::path::PathBuf::from(args.get(2).cloned().unwrap_or("out/scene".into()));
    std::fs::create_dir_all(&out)?;
    let size: u32 = args.get(3).map(|s| s.parse()).transpose()?.unwrap_or(128);
    let mut scenario = match std::env::var("SCENARIO") {
        Ok(path) => Scenario::load(std::path::Path::new(&path))?,
        Err(_) => Scenario { robots, ..Scenario::default() },
    };
    scenario.cameras.robot_size = size;
    scenario.cameras.overhead_size = size * 2;
    let mut world = World::new(scenario, 0)?;
    let mut cams = camera::Cameras::new(&world)?;
    for (name, id, size) in camera::camera_list(&world) {
        let f = cams.render(&mut world, &name, id, size)?;
        image::RgbImage::from_raw(f.width, f.height, f.rgb).ok_or("size")?.save(out.join(format!("{name}.png")))?;
    }
    Ok(())
}
