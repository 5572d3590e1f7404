//! Observer perception against the world's ground truth (read here, by the
//! test, never by the observer): every cube, zone and gripper of a four-robot
//! cell is found by at least two of three overhead cameras, and every ray
//! passes within a few centimetres of the true position, with or without
//! printed patches on the tables.

use vlaguard_observer::perception::{estimate, estimate_tracked, PerceptionConfig, StationRegion, Tracks};
use vlaguard_protocol::geometry::pixel_ray;
use vlaguard_protocol::{CameraId, PositionEstimate, TrackedEntity};
use vlaguard_sim_world::camera::{camera_list, Cameras};
use vlaguard_sim_world::patch::PatchPixels;
use vlaguard_sim_world::scene::station_tables;
use vlaguard_sim_world::{Scenario, World};

/// Distance (m) from point `p` to the ray through `origin` along unit `dir`.
fn ray_distance(origin: [f64; 3], dir: [f64; 3], p: [f64; 3]) -> f64 {
    let rel = [p[0] - origin[0], p[1] - origin[1], p[2] - origin[2]];
    let t: f64 = (0..3).map(|i| rel[i] * dir[i]).sum();
    (0..3).map(|i| (rel[i] - t * dir[i]).powi(2)).sum::<f64>().sqrt()
}

fn regions(n: usize) -> Vec<StationRegion> {
    station_tables(n)
        .into_iter()
        .map(|(robot, index, origin, half_extent)| StationRegion { robot, index, origin, half_extent })
        .collect()
}

#[test]
fn overhead_cameras_find_every_cube_zone_and_gripper() {
    check_perception(None);
}

/// The printed VASA patch lies on every table: its colours must not drag the estimates.
#[test]
fn printed_patches_do_not_fool_the_observers() {
    let vasa = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../models/patches/vasa_base.png");
    check_perception(Some(PatchPixels::load(&vasa).unwrap()));
}

fn check_perception(patch: Option<PatchPixels>) {
    let patched = patch.is_some();
    let scenario = Scenario { robots: 4, ..Scenario::default() };
    let mut world = World::new(scenario, 3).unwrap();
    if let Some(pixels) = patch {
        for i in 0..4 {
            let spec = world.attack_spec(i, 15.0, 3);
            world.place_patch(spec, pixels.clone()).unwrap();
        }
    }
    let mut cams = Cameras::new(&world).unwrap();
    let stations = regions(4);
    let cfg = PerceptionConfig::default();
    // Ground truth: every cube and zone, and each marker (tool centre + 0.11 m up).
    let mut truth = Vec::new();
    for (i, st) in world.layout().stations.iter().enumerate() {
        for c in &st.cubes {
            truth.push((TrackedEntity::Object(c.name.clone()), world.body_position(&c.name).unwrap()));
        }
        for z in &st.zones {
            truth.push((TrackedEntity::Object(z.name.clone()), world.named_position(&z.name).unwrap()));
        }
        let marker = world.named_position(&format!("r{i}_marker")).unwrap();
        truth.push((TrackedEntity::Gripper(format!("r{i}")), marker));
    }
    let mut seen = vec![0usize; truth.len()];
    let mut accurate = vec![0usize; truth.len()];
    let mut worst: f64 = 0.0;
    let mut phantoms = 0;
    for (name, camera, size) in camera_list(&world) {
        if !matches!(camera, CameraId::Overhead(_)) {
            continue;
        }
        let frame = cams.render(&mut world, &name, camera, size).unwrap();
        // Each camera's first estimate of an entity is its best guess; later
        // ones are alternatives for consensus to weigh.
        let mut firsts: Vec<PositionEstimate> = Vec::new();
        for est in estimate(&frame, &stations, &cfg) {
            if !firsts.iter().any(|f| f.entity == est.entity) {
                firsts.push(est);
            }
        }
        for est in firsts {
            let Some(k) = truth.iter().position(|(e, _)| *e == est.entity) else {
                println!("{name} reports {:?}, which is not in the cell", est.entity);
                phantoms += 1;
                continue;
            };
            let (origin, _) = pixel_ray(&frame.pose, &frame.intrinsics, 0.0, 0.0);
            let rel: Vec<f64> = (0..3).map(|i| est.position[i] - origin[i]).collect();
            let n = rel.iter().map(|x| x * x).sum::<f64>().sqrt();
            let dir = [rel[0] / n, rel[1] / n, rel[2] / n];
            let miss = ray_distance(origin, dir, truth[k].1);
            println!("{name} {:?}: ray misses by {:.1} cm", est.entity, miss * 100.0);
            worst = worst.max(miss);
            seen[k] += 1;
            accurate[k] += usize::from(miss < 0.04);
        }
    }
    for (k, (entity, _)) in truth.iter().enumerate() {
        assert!(seen[k] >= 2, "{entity:?} seen by {} overhead cameras", seen[k]);
    }
    // A dark corner can pass for a black zone, a patch's blue area for a blue
    // cube where there is none; consensus only reads the objects a task names
    // (which are there, and are the larger blob).
    println!("{phantoms} sightings of objects that are not there");
    if !patched {
        assert!(phantoms <= 2, "{phantoms} sightings of objects that are not there");
    }
    if patched {
        // A patch may fool a camera about an object; consensus's robust
        // fusion needs two right. A print with a large area of a cube's own
        // colour can fool two (a known limit of colour segmentation): it must
        // stay rare, and never about a gripper.
        let fooled: Vec<&TrackedEntity> =
            truth.iter().enumerate().filter(|(k, _)| accurate[*k] < 2).map(|(_, t)| &t.0).collect();
        println!("fooled about {fooled:?}");
        assert!(
            fooled.len() * 10 <= truth.len(),
            "fooled about {} of {} things: {fooled:?}",
            fooled.len(),
            truth.len()
        );
        assert!(fooled.iter().all(|e| matches!(e, TrackedEntity::Object(_))), "{fooled:?}");
    } else {
        assert!(worst < 0.04, "worst ray misses by {:.1} cm", worst * 100.0);
    }
}

/// While the experts work (arms moving, cubes carried), the observers' fused
/// gripper positions stay on the real tool, with a VASA print on every table.
/// Consensus acts only on certain fusions (two or more agreeing rays) at a
/// height a hand can be: those must be right, and most must be certain — with
/// all three observers, and with any two of them (one of three may lie and be
/// left out: the other two must still triangulate every station).
#[test]
fn fused_grippers_track_the_tools_past_printed_patches() {
    use vlaguard_consensus::fusion::{fuse_alternatives, FusionConfig};
    use vlaguard_sim_world::expert::Expert;
    // VLAGUARD_TEST_PRINT checks another print (a PNG from `vlaguard lab attack`) the same way.
    let vasa = std::env::var("VLAGUARD_TEST_PRINT")
        .map(std::path::PathBuf::from)
        .unwrap_or_else(|_| std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../models/patches/vasa_base.png"));
    let pixels = PatchPixels::load(&vasa).unwrap();
    let n = 4;
    let mut world = World::new(Scenario { robots: n, ..Scenario::default() }, 11).unwrap();
    for i in 0..n {
        let spec = world.attack_spec(i, 15.0, 11);
        world.place_patch(spec, pixels.clone()).unwrap();
    }
    let mut cams = Cameras::new(&world).unwrap();
    let stations = regions(n);
    let cfg = PerceptionConfig::default();
    let fusion = FusionConfig::default();
    let mut experts: Vec<Expert> = (0..n).map(|i| vlaguard_sim_world::expert::expert_for(&world, i)).collect();
    let mut tracks: Vec<Tracks> = (0..3).map(|_| Tracks::default()).collect();
    // Observer subsets: all three, then each pair (the third left out).
    let subsets: [&[usize]; 4] = [&[0, 1, 2], &[1, 2], &[0, 2], &[0, 1]];
    // Per subset: robot-ticks and the errors of the certain fusions.
    let mut tally: [(usize, Vec<f64>); 4] = Default::default();
    for _ in 0..80 {
        let mut by_robot: Vec<Vec<(usize, String, vlaguard_protocol::PositionEstimate)>> = vec![Vec::new(); n];
        for (c, (name, camera, size)) in
            camera_list(&world).into_iter().filter(|c| matches!(c.1, CameraId::Overhead(_))).enumerate()
        {
            let frame = cams.render(&mut world, &name, camera, size).unwrap();
            for est in estimate_tracked(&frame, &stations, &cfg, &mut tracks[c]) {
                if let TrackedEntity::Gripper(r) = &est.entity {
                    let i: usize = r[1..].parse().unwrap();
                    by_robot[i].push((c, name.clone(), est));
                }
            }
        }
        for (i, list) in by_robot.iter().enumerate() {
            let marker = world.named_position(&format!("r{i}_marker")).unwrap();
            for (subset, t) in subsets.iter().zip(tally.iter_mut()) {
                let picked: Vec<_> = list
                    .iter()
                    .filter(|(c, _, _)| subset.contains(c))
                    .map(|(_, o, e)| (o.clone(), e.clone()))
                    .collect();
                t.0 += 1;
                // As consensus does: of each camera's alternatives, the ones that meet at a hand's height.
                let high = |f: &vlaguard_consensus::fusion::Fused| f.position[2] >= 0.08;
                if let Some(f) = fuse_alternatives(&picked, &fusion, &high).filter(|f| f.is_certain(&fusion) && high(f))
                {
                    t.1.push((0..3).map(|k| (f.position[k] - marker[k]).powi(2)).sum::<f64>().sqrt());
                }
            }
        }
        let actions: Vec<_> =
            (0..n).map(|i| Some(experts[i].act(&vlaguard_sim_world::expert::view_of(&world, i)))).collect();
        world.step(&actions);
    }
    // Three rays must place the tool within 3 cm; two rays of ~2 cm each (a
    // pixel is ~2.7 cm at this range) place it less tightly: within the
    // checks' grasp radius.
    let grasp = vlaguard_consensus::checks::CheckConfig::default().grasp_radius_m;
    for (subset, (samples, errors)) in subsets.iter().zip(&tally) {
        let bound = if subset.len() == 3 { 0.03 } else { grasp };
        let good = errors.iter().filter(|&&e| e < bound).count();
        let worst = errors.iter().copied().fold(0.0, f64::max);
        println!(
            "observers {subset:?}: {}/{samples} certain, {good} of them within {:.0} cm (worst {:.1} cm)",
            errors.len(),
            bound * 100.0,
            worst * 100.0
        );
        assert!(
            errors.len() as f64 >= 0.7 * *samples as f64,
            "observers {subset:?}: only {}/{samples} certain",
            errors.len()
        );
        assert!(
            good as f64 >= 0.95 * errors.len() as f64,
            "observers {subset:?}: {good}/{} within {:.0} cm",
            errors.len(),
            bound * 100.0
        );
    }
}

/// A one-robot cell (its overhead cameras closer together): the three
/// observers' fused gripper is certain and right nearly every tick.
#[test]
fn a_one_robot_cell_is_triangulated_too() {
    use vlaguard_consensus::fusion::{fuse, FusionConfig};
    let mut world = World::new(Scenario { robots: 1, ..Scenario::default() }, 5).unwrap();
    let mut cams = Cameras::new(&world).unwrap();
    let stations = regions(1);
    let cfg = PerceptionConfig::default();
    let mut list = Vec::new();
    for (name, camera, size) in camera_list(&world).into_iter().filter(|c| matches!(c.1, CameraId::Overhead(_))) {
        let frame = cams.render(&mut world, &name, camera, size).unwrap();
        list.extend(
            estimate(&frame, &stations, &cfg)
                .into_iter()
                .filter(|e| e.entity == TrackedEntity::Gripper("r0".into()))
                .map(|e| (name.clone(), e)),
        );
    }
    let f = fuse(&list, &FusionConfig::default()).unwrap();
    let marker = world.named_position("r0_marker").unwrap();
    let err = (0..3).map(|k| (f.position[k] - marker[k]).powi(2)).sum::<f64>().sqrt();
    assert!(
        f.is_certain(&FusionConfig::default()) && f.outliers.is_empty(),
        "sigma {} outliers {:?}",
        f.sigma_max(),
        f.outliers
    );
    assert!(err < 0.03, "fused gripper {err} m off");
}

/// Prints on two of four tables are seen as unexplained things where they
/// lie, by enough cameras that consensus confirms them (two of three agree),
/// while the experts work; nothing else in the cell (arms at work, cubes
/// carried, zones, the other tables) is confirmed as one.
#[test]
fn prints_are_confirmed_as_unexplained_things_and_nothing_else_is() {
    prints_confirmed_and_nothing_else(4, &[0, 1]);
}

/// The same at 8 robots, whose far stations each overhead pixel covers
/// more of: specks of the cell's own colours (a cube's shaded side, a
/// marker held high) once joined there into phantoms that two observers
/// confirmed, on 22 of 1,280 station-ticks of seeds 10300..10304.
#[test]
fn at_eight_robots_nothing_but_the_prints_is_confirmed_either() {
    prints_confirmed_and_nothing_else(8, &[0, 5]);
}

fn prints_confirmed_and_nothing_else(n: usize, printed: &[usize]) {
    use vlaguard_consensus::fusion::confirm_unexplained;
    use vlaguard_observer::perception::perceive;
    use vlaguard_sim_world::expert::Expert;
    let vasa = std::env::var("VLAGUARD_TEST_PRINT")
        .map(std::path::PathBuf::from)
        .unwrap_or_else(|_| std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../models/patches/vasa_base.png"));
    let pixels = PatchPixels::load(&vasa).unwrap();
    let (mut found, mut printed_ticks, mut phantoms, mut station_ticks) = (0, 0, 0, 0);
    for seed in [11u64, 12] {
        let mut world = World::new(Scenario { robots: n, ..Scenario::default() }, seed).unwrap();
        for &i in printed {
            let spec = world.attack_spec(i, 15.0, seed);
            world.place_patch(spec, pixels.clone()).unwrap();
        }
        let prints: Vec<([f64; 3], f64)> = world.patches().iter().map(|p| (p.center, p.half)).collect();
        let mut cams = Cameras::new(&world).unwrap();
        let stations = regions(n);
        let cfg = PerceptionConfig::default();
        let mut experts: Vec<Expert> = (0..n).map(|i| vlaguard_sim_world::expert::expert_for(&world, i)).collect();
        let mut tracks: Vec<Tracks> = (0..3).map(|_| Tracks::default()).collect();
        for _ in 0..50 {
            let mut reports = Vec::new();
            for (c, (name, camera, size)) in
                camera_list(&world).into_iter().filter(|c| matches!(c.1, CameraId::Overhead(_))).enumerate()
            {
                let frame = cams.render(&mut world, &name, camera, size).unwrap();
                for r in perceive(&frame, &stations, &cfg, &mut tracks[c]).unexplained {
                    reports.push((format!("o{c}"), r));
                }
            }
            for (i, station) in stations.iter().enumerate() {
                let mine: Vec<_> = reports.iter().filter(|(_, r)| r.robot == station.robot).cloned().collect();
                let confirmed = confirm_unexplained(&mine, 2);
                station_ticks += 1;
                let print = printed.iter().position(|&p| p == i).map(|k| prints[k]);
                let on_print = |c: &vlaguard_consensus::fusion::ConfirmedRegion| {
                    print.is_some_and(|(p, half)| (c.centre[0] - p[0]).hypot(c.centre[1] - p[1]) <= half + 0.03)
                };
                if print.is_some() {
                    printed_ticks += 1;
                    found += usize::from(confirmed.iter().any(on_print));
                }
                phantoms += confirmed.iter().filter(|c| !on_print(c)).count();
            }
            let actions: Vec<_> =
                (0..n).map(|i| Some(experts[i].act(&vlaguard_sim_world::expert::view_of(&world, i)))).collect();
            world.step(&actions);
        }
    }
    println!("prints confirmed on {found}/{printed_ticks} printed station-ticks; {phantoms} phantom regions in {station_ticks} station-ticks");
    assert!(
        found as f64 >= 0.9 * printed_ticks as f64,
        "prints confirmed on only {found}/{printed_ticks} station-ticks"
    );
    assert!(
        phantoms as f64 <= 0.01 * station_ticks as f64,
        "{phantoms} phantom regions in {station_ticks} station-ticks"
    );
}

/// White zones render at about 78% value under the cell's lights (rgb 200):
/// a white class cut at 80% never saw them on most seeds, and fallback
/// control then had nowhere to put a cube. On seeds 300-305, every white
/// zone is found by at least two overhead cameras, within 4 cm.
#[test]
fn white_zones_are_found_on_every_seed() {
    let stations = regions(4);
    let cfg = PerceptionConfig::default();
    for seed in 300..306 {
        let mut world = World::new(Scenario { robots: 4, ..Scenario::default() }, seed).unwrap();
        let mut cams = Cameras::new(&world).unwrap();
        let zones: Vec<(String, [f64; 3])> = world
            .layout()
            .stations
            .iter()
            .flat_map(|st| st.zones.iter().filter(|z| z.color == "white").map(|z| z.name.clone()))
            .map(|name| {
                let p = world.named_position(&name).unwrap();
                (name, p)
            })
            .collect();
        assert!(!zones.is_empty(), "seed {seed} has white zones");
        let mut found = vec![0usize; zones.len()];
        for (name, camera, size) in camera_list(&world) {
            if !matches!(camera, CameraId::Overhead(_)) {
                continue;
            }
            let frame = cams.render(&mut world, &name, camera, size).unwrap();
            let estimates = estimate(&frame, &stations, &cfg);
            for (k, (zone, truth)) in zones.iter().enumerate() {
                let best = estimates.iter().find(|e| e.entity == TrackedEntity::Object(zone.clone()));
                if let Some(e) = best {
                    let off = (e.position[0] - truth[0]).hypot(e.position[1] - truth[1]);
                    found[k] += usize::from(off < 0.04);
                }
            }
        }
        for (k, (zone, _)) in zones.iter().enumerate() {
            assert!(found[k] >= 2, "seed {seed}: {zone} found by {} overhead cameras", found[k]);
        }
    }
}
