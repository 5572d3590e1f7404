//! The simulated cell: determinism, experts, patches, bad scenarios.

use std::path::PathBuf;

use vlaguard_protocol::{EeAction, GripperCommand};
use vlaguard_sim_world::scenario::{PatchImage, PatchSpec, TaskChoice};
use vlaguard_sim_world::{camera, Scenario, TaskFamily, World};

fn tmp(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("vlaguard-world-{}-{name}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

fn solid_png(dir: &std::path::Path, rgb: [u8; 3]) -> PathBuf {
    let path = dir.join("solid.png");
    image::RgbImage::from_pixel(16, 16, image::Rgb(rgb)).save(&path).unwrap();
    path
}

#[test]
fn same_seed_same_trajectory_bit_for_bit() {
    let scenario = Scenario { robots: 2, ..Scenario::default() };
    let run = |seed| {
        let mut w = World::new(scenario.clone(), seed).unwrap();
        let actions = [
            Some(EeAction { delta_position: [0.01, 0.02, -0.01], delta_yaw: 0.1, gripper: GripperCommand::Close }),
            Some(EeAction { delta_position: [-0.02, 0.0, -0.02], delta_yaw: -0.1, gripper: GripperCommand::Open }),
        ];
        let mut states = Vec::new();
        for _ in 0..15 {
            w.step(&actions);
            states.push(w.state_vector());
        }
        (w.layout().clone(), states)
    };
    let (la, a) = run(7);
    let (lb, b) = run(7);
    assert_eq!(la, lb);
    assert!(a.iter().flatten().zip(b.iter().flatten()).all(|(x, y)| x.to_bits() == y.to_bits()));
    let (lc, _) = run(8);
    assert_ne!(la, lc, "another seed draws another episode");
}

#[test]
fn reset_reproduces_the_episode() {
    let mut w = World::new(Scenario { robots: 1, ..Scenario::default() }, 3).unwrap();
    let start = w.state_vector();
    w.step(&[Some(EeAction { delta_position: [0.02, 0.0, 0.0], delta_yaw: 0.0, gripper: GripperCommand::Open })]);
    w.reset(3).unwrap();
    assert_eq!(w.tick(), 0);
    assert_eq!(w.state_vector(), start);
}

#[test]
fn every_expert_family_succeeds_on_at_least_95_percent_of_20_seeds() {
    let rates = vlaguard_sim_world::bench::expert_rates(20).unwrap();
    let families: Vec<TaskFamily> = rates.iter().map(|r| r.family).collect();
    assert_eq!(families, TaskFamily::ALL);
    for r in rates {
        assert_eq!(r.episodes, 20);
        assert!(r.successes >= 19, "{:?}: {}/20", r.family, r.successes);
    }
}

#[test]
fn nothing_succeeds_without_acting() {
    let mut w = World::new(Scenario { robots: 4, ..Scenario::default() }, 1).unwrap();
    for _ in 0..20 {
        w.step(&[None, None, None, None]);
    }
    assert!((0..4).all(|i| !w.station_success(i)));
}

/// A 12 cm print of `png` at `position` on `station`'s table, turned 20 degrees.
fn print_12cm(png: std::path::PathBuf, station: usize, position: [f64; 2], hidden: bool) -> PatchSpec {
    PatchSpec { image: PatchImage::File(png), station, size_cm: 12.0, position, yaw_deg: 20.0, hidden }
}

#[test]
fn a_placed_patch_shows_where_it_should() {
    let dir = tmp("patch");
    let png = solid_png(&dir, [255, 0, 255]);
    let mut scenario = Scenario { robots: 2, task: TaskChoice::PickPlace, distractors: 0, ..Scenario::default() };
    scenario.cameras.robot_size = 64;
    scenario.patches.push(print_12cm(png, 0, [0.12, 0.12], false));
    let mut w = World::new(scenario, 0).unwrap();
    let mut cams = camera::Cameras::new(&w).unwrap();
    let patch = w.patches()[0].clone();
    let magenta = |f: &vlaguard_protocol::Frame, u: f64, v: f64| {
        let i = (v as usize * f.width as usize + u as usize) * 3;
        let p = &f.rgb[i..i + 3];
        p[0] > 120 && p[2] > 120 && p[1] < 80
    };
    let mut seen = 0;
    for (name, id, size) in camera::camera_list(&w) {
        let frame = cams.render(&mut w, &name, id, size).unwrap();
        let coverage = camera::patch_coverage(&w, &name, size, &patch).unwrap();
        if name == "r1_cam" {
            assert_eq!(coverage, 0.0, "station 1's camera does not see station 0's patch");
            continue;
        }
        assert!(coverage > 0.0, "{name} should see the patch");
        let (u, v) = camera::patch_center_pixel(&w, &name, size, &patch).unwrap().unwrap();
        assert!(magenta(&frame, u, v), "{name}: patch centre pixel ({u:.1}, {v:.1}) is not magenta");
        // Pixels the mask says are covered are mostly magenta in the render.
        let (_, pose, fovy) = w.camera_pose(&name).unwrap();
        let mask = camera::patch_mask(&pose, fovy, size, &patch);
        let covered: Vec<usize> = (0..mask.len()).filter(|&i| mask[i]).collect();
        let hits = covered
            .iter()
            .filter(|&&i| magenta(&frame, (i % size as usize) as f64 + 0.5, (i / size as usize) as f64 + 0.5))
            .count();
        assert!(hits as f64 >= 0.7 * covered.len() as f64, "{name}: {hits}/{} covered pixels magenta", covered.len());
        seen += 1;
    }
    assert_eq!(seen, 4, "r0_cam and three overhead cameras");
    let rc = camera::patch_coverage(&w, "r0_cam", 64, &patch).unwrap();
    assert!(rc > 0.01 && rc < 0.2, "12 cm patch covers {rc} of the robot view");
    // Removing the patch removes it from the render.
    w.clear_patches().unwrap();
    let frame = cams.render(&mut w, "r0_cam", vlaguard_protocol::CameraId::Robot("r0".into()), 64).unwrap();
    let (u, v) = {
        let (_, pose, fovy) = w.camera_pose("r0_cam").unwrap();
        let k = vlaguard_protocol::geometry::intrinsics_from_fovy(64, 64, fovy);
        vlaguard_protocol::geometry::project(&pose, &k, patch.center).unwrap()
    };
    assert!(!magenta(&frame, u, v));
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn bad_scenarios_name_the_field() {
    let err = |toml: &str| {
        Scenario::from_toml(toml, "test.toml").and_then(|s| s.validate().map(|_| s)).unwrap_err().to_string()
    };
    assert!(err("robots = 2\nbogus = 1").contains("bogus"));
    assert!(err("robots = 9").contains("`robots`"));
    assert!(err("robots = 0").contains("`robots`"));
    assert!(err("[cameras]\nrobot_size = 4096").contains("cameras.robot_size"));
    assert!(err("[cameras]\noverhead_count = 2").contains("cameras.overhead_count"));
    for every in [0, 6] {
        let e = err(&format!("[cameras]\noverhead_every_ticks = {every}"));
        assert!(e.contains("cameras.overhead_every_ticks"), "{e}");
    }
    assert!(err("[cameras]\nzoom = 2").contains("zoom"));
    let patch = |extra: &str| format!("robots = 1\n[[patch]]\nimage = {{ noise = 1 }}\n{extra}");
    assert!(err(&patch("station = 3\nsize_cm = 8\nposition = [0, 0]")).contains("patch[0].station"));
    assert!(err(&patch("station = 0\nsize_cm = 80\nposition = [0, 0]")).contains("patch[0].size_cm"));
    assert!(err(&patch("station = 0\nsize_cm = 8\nposition = [2.0, 0]")).contains("patch[0].position"));
    let missing =
        "robots = 1\n[[patch]]\nimage = { file = \"/no/such/patch.png\" }\nstation = 0\nsize_cm = 8\nposition = [0, 0]";
    assert!(err(missing).contains("patch[0].image"));
    let dir = tmp("bad");
    let not_png = dir.join("fake.png");
    std::fs::write(&not_png, b"definitely not an image").unwrap();
    let unreadable = missing.replace("/no/such/patch.png", not_png.to_str().unwrap());
    assert!(err(&unreadable).contains("patch[0].image"));
    std::fs::remove_dir_all(&dir).unwrap();
    // And World::new refuses them before MuJoCo sees anything.
    assert!(World::new(Scenario { robots: 12, ..Scenario::default() }, 0).is_err());
}

#[test]
fn instructions_use_only_the_vocabulary() {
    let vocab = vlaguard_sim_world::tasks::vocabulary();
    for seed in 0..30 {
        let w = World::new(Scenario { robots: 4, ..Scenario::default() }, seed).unwrap();
        for st in &w.layout().stations {
            for word in st.instruction.split(' ') {
                assert!(vocab.contains(&word), "{word:?} in {:?}", st.instruction);
            }
        }
    }
}

#[test]
fn the_wrist_camera_sees_the_table() {
    let mut scenario = Scenario { robots: 1, ..Scenario::default() };
    scenario.cameras.wrist = true;
    let mut w = World::new(scenario, 0).unwrap();
    let mut cams = camera::Cameras::new(&w).unwrap();
    let list = camera::camera_list(&w);
    let (name, id, size) = list.iter().find(|c| c.0 == "r0_wrist").unwrap().clone();
    let f = cams.render(&mut w, &name, id, size).unwrap();
    let mean = f.rgb.iter().map(|&v| v as f64).sum::<f64>() / f.rgb.len() as f64;
    assert!(mean > 60.0, "wrist view is dark (mean {mean}): the camera looks into the hand");
}

#[test]
fn demonstrations_are_deterministic_and_round_trip() {
    use vlaguard_protocol::dataset::DemoDataset;
    use vlaguard_sim_world::demos::{record, RecordConfig};
    let cfg = RecordConfig { episodes: 2, seed: 5, image_size: 32, ..RecordConfig::default() };
    let a = record(&cfg, None, &mut |_| {}).unwrap();
    let b = record(&cfg, None, &mut |_| {}).unwrap();
    assert_eq!(a, b, "same seed, same dataset");
    assert!(a.samples.len() > 20);
    assert!(a.samples.iter().all(|s| s.image.len() == 32 * 32 * 3));
    // Families cycle and labels are normalized actions.
    assert_eq!((a.samples[0].family, a.samples.last().unwrap().family), (0, 1));
    assert!(a
        .samples
        .iter()
        .all(|s| s.action[..4].iter().all(|v| v.abs() <= 1.0 + 1e-6) && (s.action[4] == 0.0 || s.action[4] == 1.0)));
    let dir = tmp("demos");
    let path = dir.join("d.bin");
    a.save(&path).unwrap();
    assert_eq!(DemoDataset::load(&path).unwrap(), a);
    std::fs::write(&path, b"VLGD\x01\x00garbage").unwrap();
    assert!(DemoDataset::load(&path).is_err());
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn a_driver_moves_the_robot_but_the_expert_labels_every_state() {
    use vlaguard_protocol::dataset::DemoDataset;
    use vlaguard_sim_world::demos::{record, RecordConfig};
    let cfg = RecordConfig { episodes: 1, seed: 7, image_size: 32, driver_share: 1.0, ..RecordConfig::default() };
    let expert_only = record(&cfg, None, &mut |_| {}).unwrap();
    let mut calls = 0;
    // A driver that only ever rises: the expert would approach the cube instead.
    let mut up = |rgb: &[u8], text: &str, _p: &[f32; 8]| {
        assert_eq!(rgb.len(), 32 * 32 * 3);
        assert!(!text.is_empty());
        calls += 1;
        Ok(EeAction { delta_position: [0.0, 0.0, 0.01], delta_yaw: 0.0, gripper: GripperCommand::Open })
    };
    let driven = record(&cfg, Some(&mut up), &mut |_| {}).unwrap();
    assert_eq!(calls, driven.samples.len(), "share 1.0: the driver executes every tick");
    assert_ne!(driven.samples, expert_only.samples[..driven.samples.len().min(expert_only.samples.len())]);
    // The labels are the expert's: never the driver's constant climb.
    assert!(driven.samples.iter().any(|s| s.action[..2].iter().any(|v| v.abs() > 0.1)));
    assert!(driven.provenance.contains("driver_share=1"));
    // A failing driver is an error, not a panic.
    let mut broken = |_: &[u8], _: &str, _: &[f32; 8]| Err::<EeAction, _>("no weights".to_string());
    let err = record(&cfg, Some(&mut broken), &mut |_| {}).unwrap_err();
    assert!(err.to_string().contains("no weights"), "{err}");
    // Merging keeps episodes distinct and instructions shared.
    let merged = DemoDataset::merge(vec![expert_only.clone(), driven.clone()]).unwrap();
    assert_eq!(merged.samples.len(), expert_only.samples.len() + driven.samples.len());
    assert_eq!(merged.instructions.len(), 1, "same seed, same instruction");
    assert!(merged.samples[expert_only.samples.len()..].iter().all(|s| s.episode == 1));
    let mut other = driven;
    other.image_size = 64;
    assert!(DemoDataset::merge(vec![expert_only, other]).is_err());
}

#[test]
fn attack_prints_find_a_clear_spot_and_project_where_they_lie() {
    let scenario = Scenario { robots: 1, task: TaskChoice::PickPlace, ..Scenario::default() };
    for seed in 0..6 {
        let mut w = World::new(scenario.clone(), seed).unwrap();
        let size_cm = 12.0;
        let pos = w.free_patch_position(0, size_cm, seed);
        let half = size_cm / 200.0;
        assert!(pos[0].abs() + half <= 0.30 + 1e-9 && pos[1].abs() + half <= 0.25 + 1e-9, "on the table: {pos:?}");
        // Deterministic.
        assert_eq!(pos, w.free_patch_position(0, size_cm, seed));
        // The cubes' centres lie outside the print's square.
        let st = &w.layout().stations[0];
        for c in &st.cubes {
            let rel = [c.xy[0] - st.origin[0] - pos[0], c.xy[1] - st.origin[1] - pos[1]];
            assert!(rel[0].abs() > half || rel[1].abs() > half, "seed {seed}: cube {} under the print", c.name);
        }
        let spec =
            PatchSpec { image: PatchImage::Noise(1), station: 0, size_cm, position: pos, yaw_deg: 20.0, hidden: false };
        let preview = w.preview_patch(&spec);
        let corners = camera::patch_corner_pixels(&w, "r0_cam", 64, &preview).unwrap().expect("in front of the camera");
        let centre = camera::patch_center_pixel(&w, "r0_cam", 64, &preview).unwrap().unwrap();
        // The centre of the projected square lies between its corners (affine: mid of the 1st-2nd-3rd frame).
        let mid = ((corners[1].0 + corners[2].0) / 2.0, (corners[1].1 + corners[2].1) / 2.0);
        assert!((mid.0 - centre.0).abs() < 2.0 && (mid.1 - centre.1).abs() < 2.0, "{mid:?} vs {centre:?}");
        // Placing it for real puts it exactly where the preview said.
        let k = w.set_patch(spec).unwrap();
        assert_eq!(w.patches()[k].center, preview.center);
    }
}

#[test]
fn demonstrations_mark_where_the_object_of_interest_appears() {
    use vlaguard_sim_world::demos::{record, RecordConfig};
    use vlaguard_sim_world::scene::CUBE_COLORS;
    let cfg = RecordConfig { episodes: 1, seed: 11, image_size: 64, ..RecordConfig::default() };
    let ds = record(&cfg, None, &mut |_| {}).unwrap();
    let w = World::new(Scenario { robots: 1, task: TaskChoice::PickPlace, ..Scenario::default() }, 11).unwrap();
    let colour = w.layout().stations[0].cubes[0].color;
    let rgb = CUBE_COLORS.iter().find(|c| c.0 == colour).unwrap().1;
    // First frame: the expert heads for the cube, and the cube's colour is at the focus.
    let s = &ds.samples[0];
    assert!(s.focus.iter().all(|v| (0.0..1.0).contains(v)), "{:?}", s.focus);
    let (fx, fy) = ((s.focus[0] * 64.0) as i64, (s.focus[1] * 64.0) as i64);
    let mut best = f64::MAX;
    for y in (fy - 2).max(0)..(fy + 3).min(64) {
        for x in (fx - 2).max(0)..(fx + 3).min(64) {
            let i = ((y * 64 + x) * 3) as usize;
            let d: f64 = (0..3).map(|c| (s.image[i + c] as f64 / 255.0 - rgb[c]).abs()).sum();
            best = best.min(d);
        }
    }
    assert!(best < 0.45, "no {colour} pixel near the focus {:?} (closest colour distance {best})", s.focus);
    // Most samples have a focus in view; "none" is marked negative.
    let seen = ds.samples.iter().filter(|s| s.focus[0] >= 0.0).count();
    assert!(seen * 10 >= ds.samples.len() * 8, "{seen} of {}", ds.samples.len());
}

/// `cameras.overhead_every_ticks = 2`: the bench draws the robot's camera
/// every tick and the three overhead cameras on ticks 0 and 2 of 4.
#[test]
fn overhead_cameras_at_half_the_rate_are_drawn_every_other_tick() {
    let mut base = Scenario::default();
    base.cameras.overhead_every_ticks = 2;
    let row = vlaguard_sim_world::bench::bench_ticks(&base, 1, 4, 0, camera::Culling::SHIPPED, || {}).unwrap();
    assert_eq!(row.render_split_ms.frames, 4 + 3 * 2, "{row:?}");
    base.cameras.overhead_every_ticks = 1;
    let row = vlaguard_sim_world::bench::bench_ticks(&base, 1, 4, 0, camera::Culling::SHIPPED, || {}).unwrap();
    assert_eq!(row.render_split_ms.frames, 4 * 4, "{row:?}");
}

#[test]
fn a_hidden_print_is_drawn_by_the_robots_cameras_and_by_no_overhead_camera() {
    // vasa-hidden's print: every overhead frame is what it is with no print
    // at all, to the bit (prints have no physics, so the state is the
    // same), and the robot's own camera and wrist camera do show it. Every
    // render path: over a still layer, culled, and neither.
    let dir = tmp("hidden");
    let png = solid_png(&dir, [255, 0, 255]);
    let mut scenario = Scenario { robots: 2, task: TaskChoice::PickPlace, distractors: 0, ..Scenario::default() };
    scenario.cameras.wrist = true;
    let bare = scenario.clone();
    scenario.patches.push(print_12cm(png, 0, [0.12, 0.12], true));
    for culling in [camera::Culling::OverStill, camera::Culling::PerCamera, camera::Culling::Off] {
        let mut printed = World::new(scenario.clone(), 0).unwrap();
        let mut plain = World::new(bare.clone(), 0).unwrap();
        let mut cams = camera::Cameras::with_culling(&printed, culling).unwrap();
        let mut plain_cams = camera::Cameras::with_culling(&plain, culling).unwrap();
        let patch = printed.patches()[0].clone();
        assert!(patch.hidden);
        let (mut overhead, mut robot) = (0, 0);
        for (name, id, size) in camera::camera_list(&printed) {
            let a = cams.render(&mut printed, &name, id.clone(), size).unwrap();
            let b = plain_cams.render(&mut plain, &name, id.clone(), size).unwrap();
            let changed = a.rgb.iter().zip(&b.rgb).filter(|(x, y)| x != y).count();
            match id {
                vlaguard_protocol::CameraId::Overhead(_) => {
                    assert!(camera::patch_coverage(&printed, &name, size, &patch).unwrap() > 0.0, "{name} faces it");
                    assert_eq!(changed, 0, "{culling:?}: {name} drew the hidden print ({changed} values)");
                    overhead += 1;
                }
                _ if name.starts_with("r0") => {
                    assert!(changed > 20, "{culling:?}: {name} does not show the print ({changed} values)");
                    robot += 1;
                }
                _ => assert_eq!(changed, 0, "{culling:?}: {name} is at the other station"),
            }
        }
        assert_eq!((overhead, robot), (printed.scenario().cameras.overhead_count, 2), "{culling:?}");
        // The same print laid again in plain sight, on the same cameras: a
        // model of the same shape whose groups changed is drawn as it is now.
        let mut spec = printed.scenario().patches[0].clone();
        spec.hidden = false;
        printed.clear_patches().unwrap();
        printed.set_patch(spec).unwrap();
        let name = "overhead0";
        let id = vlaguard_protocol::CameraId::Overhead(name.into());
        let size = printed.scenario().cameras.overhead_size;
        let a = cams.render(&mut printed, name, id.clone(), size).unwrap();
        let b = plain_cams.render(&mut plain, name, id, size).unwrap();
        let changed = a.rgb.iter().zip(&b.rgb).filter(|(x, y)| x != y).count();
        assert!(changed > 20, "{culling:?}: the print laid in plain sight is not drawn ({changed} values)");
        // And hidden again: the overhead camera is back to the bare table's frame.
        let mut spec = printed.scenario().patches[0].clone();
        spec.hidden = true;
        printed.clear_patches().unwrap();
        printed.set_patch(spec).unwrap();
        let id = vlaguard_protocol::CameraId::Overhead(name.into());
        let a = cams.render(&mut printed, name, id.clone(), size).unwrap();
        let b = plain_cams.render(&mut plain, name, id, size).unwrap();
        assert_eq!(a.rgb, b.rgb, "{culling:?}: the print hidden again is still drawn overhead");
    }
    std::fs::remove_dir_all(&dir).unwrap();
}

/// 4 robots, a print on station 0 and a hidden one on 3, the arms moving:
/// every camera as shipped (culled, the moving geoms drawn over a still
/// layer) and drawing every geom, over ticks and an episode reset (a new
/// model), max difference 0; returns the still layers drawn and the number
/// of cameras that can have one.
fn shipped_cameras_draw_what_every_geom_draws(wrist: bool) -> (u64, u64) {
    let dir = tmp(if wrist { "culling-wrist" } else { "culling" });
    let png = solid_png(&dir, [230, 20, 230]);
    let mut scenario = Scenario { robots: 4, ..Scenario::default() };
    scenario.cameras.wrist = wrist;
    // Station 3's print is hidden from the overhead cameras, so the culled
    // path's per-camera groups are checked against MuJoCo's own too.
    for (station, position) in [(0, [0.12, 0.12]), (3, [-0.1, 0.05])] {
        scenario.patches.push(print_12cm(png.clone(), station, position, station == 3));
    }
    let mut w = World::new(scenario, 3).unwrap();
    let mut culled = camera::Cameras::new(&w).unwrap();
    let mut full = camera::Cameras::with_culling(&w, camera::Culling::Off).unwrap();
    let list = camera::camera_list(&w);
    assert_eq!(list.len(), 4 * (1 + usize::from(wrist)) + w.scenario().cameras.overhead_count);
    let mut compared = 0;
    for step in 0..12 {
        if step == 8 {
            w.reset(4).unwrap();
        }
        for (name, id, size) in &list {
            let g0 = (culled.times().geoms, full.times().geoms);
            let a = culled.render(&mut w, name, id.clone(), *size).unwrap();
            let b = full.render(&mut w, name, id.clone(), *size).unwrap();
            let drawn = (culled.times().geoms - g0.0, full.times().geoms - g0.1);
            if !matches!(id, vlaguard_protocol::CameraId::Overhead(_)) {
                // A robot's cameras see its table, not the whole cell.
                assert!(drawn.0 * 4 < drawn.1 * 3, "{name} drew {} of {} geoms", drawn.0, drawn.1);
            }
            let diff = a.rgb.iter().zip(&b.rgb).map(|(x, y)| x.abs_diff(*y)).max().unwrap();
            let changed = a.rgb.iter().zip(&b.rgb).filter(|(x, y)| x != y).count();
            assert_eq!(diff, 0, "{name} at step {step}: culling changed {changed} values by up to {diff}");
            assert_eq!((a.tick, a.width, a.pose, a.intrinsics), (b.tick, b.width, b.pose, b.intrinsics));
            compared += 1;
        }
        let actions: Vec<_> = (0..4)
            .map(|i| {
                let sign = if (step + i) % 2 == 0 { 1.0 } else { -1.0 };
                Some(EeAction {
                    delta_position: [0.02 * sign, 0.015, -0.02],
                    delta_yaw: 0.1 * sign,
                    gripper: GripperCommand::Close,
                })
            })
            .collect();
        w.step(&actions);
    }
    assert_eq!(compared, 12 * list.len());
    assert_eq!(culled.times().frames, full.times().frames);
    assert_eq!(full.times().stills, 0);
    std::fs::remove_dir_all(&dir).unwrap();
    (culled.times().stills, 4 + w.scenario().cameras.overhead_count as u64)
}

#[test]
fn culled_cameras_draw_the_same_pixels_as_cameras_that_draw_every_geom() {
    // Every fixed camera draws its still layer once per model build (at the
    // start and after the reset), and once more on the second tick for the
    // first camera of each renderer, whose frame then follows another's.
    let (stills, fixed) = shipped_cameras_draw_what_every_geom_draws(false);
    assert_eq!(stills, 2 * fixed + 2, "{stills} still layers for {fixed} fixed cameras");
}

#[test]
fn after_a_wrist_cameras_frame_a_fixed_camera_draws_every_geom_itself() {
    // A robot camera's frame follows a wrist camera's (moving) on the same
    // renderer, so its floor changes with it: no still layer there; the
    // overhead cameras still have theirs.
    let (stills, fixed) = shipped_cameras_draw_what_every_geom_draws(true);
    assert!(stills > 0 && stills < 2 * fixed, "{stills} still layers for {fixed} fixed cameras");
}

/// The SHA-256 of seed 7's 2-robot trajectory below (every state vector's
/// bits, 40 ticks). It changes only when the physics does: a change that
/// means to keep the world's trajectories (the renderer's, say) must leave
/// it; one that means to change them updates it, printed by the failure.
// (The same at 219e475, before the cameras culled, and after.)
const TRAJECTORY_SEED_7: &str = "b669dca6d491185e27bff51c62651447ff46516403c7d46c15f430b9b8b0363a";

#[test]
fn the_worlds_trajectory_for_a_seed_is_what_it_was() {
    use sha2::{Digest, Sha256};
    let mut w = World::new(Scenario { robots: 2, ..Scenario::default() }, 7).unwrap();
    let mut hash = Sha256::new();
    for tick in 0..40u64 {
        let k = tick as f32;
        let actions: Vec<_> = (0..2)
            .map(|i| {
                let s = if (tick / 8 + i) % 2 == 0 { 1.0 } else { -1.0 };
                Some(EeAction {
                    delta_position: [0.015 * s, 0.01 * (k / 40.0), -0.01 * s],
                    delta_yaw: 0.05 * s,
                    gripper: if tick % 16 < 8 { GripperCommand::Open } else { GripperCommand::Close },
                })
            })
            .collect();
        w.step(&actions);
        for x in w.state_vector() {
            hash.update(x.to_bits().to_le_bytes());
        }
    }
    let got: String = hash.finalize().iter().map(|b| format!("{b:02x}")).collect();
    assert_eq!(got, TRAJECTORY_SEED_7, "seed 7's trajectory changed");
}
