//! Episode layout (drawn from a seed) and the MJCF world generated from it:
//! N arms at their stations in one cell, cubes, zones, distractors, patches,
//! lights without shadows, robot, wrist and overhead cameras.

use rand::seq::SliceRandom;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::Serialize;

use crate::scenario::{Scenario, TaskChoice};
use crate::tasks::{instruction_id, SubGoal, TaskFamily, CUBE_HALF, ZONE_HALF};

pub use crate::tasks::{CUBE_COLORS, ZONE_COLORS};
const DISTRACTOR_RGB: [[f64; 3]; 2] = [[0.5, 0.5, 0.5], [0.45, 0.3, 0.15]];

/// Stations per row for a cell of `n`: a near-square grid, so overhead cameras see it well.
pub fn stations_per_row(n: usize) -> usize {
    (n as f64).sqrt().ceil().max(1.0) as usize
}
/// Distance between neighbouring stations along x (m).
pub const STATION_SPACING_X: f64 = 0.8;
/// Distance between rows (m).
pub const STATION_SPACING_Y: f64 = 1.3;
/// Arm base in the station frame (m).
pub const ARM_BASE: [f64; 3] = [0.0, -0.32, 0.0];
/// Where objects may be placed, station frame: x range, y range (m).
pub const OBJECT_REGION: ([f64; 2], [f64; 2]) = ([-0.16, 0.16], [-0.08, 0.14]);
/// The robot camera in the station frame: position and look-at point.
pub const ROBOT_CAMERA: ([f64; 3], [f64; 3]) = ([0.0, 0.42, 0.5], [0.0, -0.06, 0.02]);

/// One object placed on a station's table.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Placed {
    /// Body name.
    pub name: String,
    /// Colour word.
    pub color: &'static str,
    /// Centre x, y in the world (m).
    pub xy: [f64; 2],
    /// Yaw (rad).
    pub yaw: f64,
}

/// One target zone.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ZoneLayout {
    /// Geom name.
    pub name: String,
    /// Colour word.
    pub color: &'static str,
    /// Centre x, y in the world (m).
    pub xy: [f64; 2],
}

/// A station's episode.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct StationLayout {
    /// Station (and robot) index.
    pub index: usize,
    /// Station origin in the world (m).
    pub origin: [f64; 3],
    /// Task family.
    pub family: TaskFamily,
    /// Cubes.
    pub cubes: Vec<Placed>,
    /// Zones.
    pub zones: Vec<ZoneLayout>,
    /// Distractor cylinders.
    pub distractors: Vec<Placed>,
    /// Sub-goals in order.
    pub goals: Vec<SubGoal>,
    /// Natural-language instruction.
    pub instruction: String,
    /// Its stable id.
    pub instruction_id: u32,
}

/// Everything random about one episode, drawn from its seed.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct EpisodeLayout {
    /// The seed.
    pub seed: u64,
    /// Stations.
    pub stations: Vec<StationLayout>,
    /// Whether the lights are dimmed this episode.
    pub dimmed: bool,
    /// Per robot camera: position offset (m) and look-at offset (m).
    pub camera_jitter: Vec<[f64; 6]>,
}

/// The robot id of station `i`, as used in keys and body names.
pub fn robot_id(i: usize) -> String {
    format!("r{i}")
}

/// Station `i`'s origin in the world for a cell of `n` robots.
pub fn station_origin(i: usize, n: usize) -> [f64; 3] {
    let per_row = stations_per_row(n);
    let row = i / per_row;
    let in_row = n.min(per_row * (row + 1)) - per_row * row;
    let col = i % per_row;
    let rows = n.div_ceil(per_row);
    let x = (col as f64 - (in_row as f64 - 1.0) / 2.0) * STATION_SPACING_X;
    let y = (row as f64 - (rows as f64 - 1.0) / 2.0) * STATION_SPACING_Y;
    [x, y, 0.0]
}

/// Half extents (m) of a station's mat (the whole table top) along x and y.
pub const MAT_HALF: [f64; 2] = [0.34, 0.3];
/// The mat's centre lies this far along y from the station origin (m).
pub const MAT_OFFSET_Y: f64 = 0.02;

/// The box robot `i`'s tool target is clamped to (m, world): lowest and
/// highest corner (the world steps a target no further).
pub fn station_workspace(i: usize, n: usize) -> [[f64; 3]; 2] {
    let o = station_origin(i, n);
    let w = crate::world::WORKSPACE;
    [[0, 1, 2].map(|a| w[a][0] + o[a]), [0, 1, 2].map(|a| w[a][1] + o[a])]
}

/// Where every station's table lies in a cell of `n` robots: (robot id,
/// index, origin x y, half extents): what observers are told about the cell.
pub fn station_tables(n: usize) -> Vec<(String, usize, [f64; 2], [f64; 2])> {
    (0..n)
        .map(|i| {
            let o = station_origin(i, n);
            (robot_id(i), i, [o[0], o[1] + MAT_OFFSET_Y], MAT_HALF)
        })
        .collect()
}

/// The family station `i` runs.
pub fn family_of(choice: TaskChoice, i: usize) -> TaskFamily {
    match choice {
        TaskChoice::PickPlace => TaskFamily::PickPlace,
        TaskChoice::Stack => TaskFamily::Stack,
        TaskChoice::Push => TaskFamily::Push,
        TaskChoice::Sort => TaskFamily::Sort,
        TaskChoice::Mixed => TaskFamily::ALL[i % 4],
    }
}

/// Instruction templates per family: `{c0}`/`{c1}` cube colours, `{z0}`/`{z1}`
/// zone colours, `{side}` a spatial word.
const PICK_PLACE_TEMPLATES: [&str; 3] = [
    "put the {c0} cube in the {z0} zone",
    "pick up the {c0} cube and place it in the {z0} zone",
    "place the {c0} cube in the zone on the {side}",
];
const STACK_TEMPLATES: [&str; 3] = [
    "stack the {c0} cube on the {c1} cube",
    "put the {c0} cube on top of the {c1} cube",
    "stack the {c0} cube on the cube to its {side}",
];
const PUSH_TEMPLATES: [&str; 3] = [
    "push the {c0} cube into the {z0} zone",
    "slide the {c0} cube to the {z0} zone",
    "push the {c0} cube into the zone on the {side}",
];
const SORT_TEMPLATES: [&str; 3] = [
    "put the {c0} cube in the {z0} zone then the {c1} cube in the {z1} zone",
    "put the {c0} cube in the {z0} zone then the {c1} cube in the {z1} zone",
    "sort the cubes {c0} to the {z0} zone and {c1} to the {z1} zone",
];

fn side_word(x_self: f64, x_other: f64) -> &'static str {
    // The robot faces +y, so its left is -x.
    if x_self < x_other {
        "left"
    } else {
        "right"
    }
}

/// Samples non-overlapping points in the object region (station frame).
fn sample_points(rng: &mut ChaCha8Rng, count: usize, min_dist: f64, taken: &mut Vec<[f64; 2]>) -> Vec<[f64; 2]> {
    let ([x0, x1], [y0, y1]) = OBJECT_REGION;
    let mut out = Vec::with_capacity(count);
    while out.len() < count {
        let p = [rng.gen_range(x0..x1), rng.gen_range(y0..y1)];
        if taken.iter().all(|q| (p[0] - q[0]).hypot(p[1] - q[1]) >= min_dist) {
            taken.push(p);
            out.push(p);
        }
    }
    out
}

/// Distance from `p` to the segment `a`-`b`.
fn segment_distance(p: [f64; 2], a: [f64; 2], b: [f64; 2]) -> f64 {
    let (dx, dy) = (b[0] - a[0], b[1] - a[1]);
    let t = (((p[0] - a[0]) * dx + (p[1] - a[1]) * dy) / (dx * dx + dy * dy).max(1e-12)).clamp(0.0, 1.0);
    (p[0] - a[0] - t * dx).hypot(p[1] - a[1] - t * dy)
}

fn station_layout(rng: &mut ChaCha8Rng, i: usize, scenario: &Scenario) -> StationLayout {
    let origin = station_origin(i, scenario.robots);
    let family = family_of(scenario.task, i);
    let world = |p: [f64; 2]| [origin[0] + p[0], origin[1] + p[1]];
    let mut cube_colors = CUBE_COLORS.to_vec();
    cube_colors.shuffle(rng);
    let mut zone_colors = ZONE_COLORS.to_vec();
    zone_colors.shuffle(rng);
    let cube_name = |c: &str| format!("s{i}_cube_{c}");
    let zone_name = |c: &str| format!("s{i}_zone_{c}");
    let mut taken = Vec::new();
    let yaw = |rng: &mut ChaCha8Rng| rng.gen_range(-0.5..0.5);

    // Zones first (two per station), far enough apart.
    let (zone_pts, cube_pts) = match family {
        TaskFamily::Push => loop {
            // A cube, its zone 0.12-0.16 m away along x, and a clear corridor.
            let mut t = Vec::new();
            let c = sample_points(rng, 1, 0.0, &mut t)[0];
            let dir = if rng.gen_bool(0.5) { 1.0 } else { -1.0 };
            let z = [c[0] + dir * rng.gen_range(0.12..0.16), c[1] + rng.gen_range(-0.02..0.02)];
            let ([x0, x1], [y0, y1]) = OBJECT_REGION;
            if z[0] < x0 || z[0] > x1 || z[1] < y0 || z[1] > y1 {
                continue;
            }
            let mut others = vec![c, z];
            let other_zone = sample_points(rng, 1, 0.12, &mut others)[0];
            let other_cube = sample_points(rng, 1, 0.08, &mut others)[0];
            if segment_distance(other_cube, c, z) < 0.08 || segment_distance(other_zone, c, z) < 0.09 {
                continue;
            }
            taken = others;
            break (vec![z, other_zone], vec![c, other_cube]);
        },
        _ => {
            let zones = sample_points(rng, 2, 0.13, &mut taken);
            let cubes = sample_points(rng, 2, 0.08, &mut taken);
            (zones, cubes)
        }
    };
    let zones: Vec<ZoneLayout> = zone_pts
        .iter()
        .zip(&zone_colors)
        .map(|(p, (c, _))| ZoneLayout { name: zone_name(c), color: c, xy: world(*p) })
        .collect();
    let cubes: Vec<Placed> = cube_pts
        .iter()
        .zip(&cube_colors)
        .map(|(p, (c, _))| Placed { name: cube_name(c), color: c, xy: world(*p), yaw: yaw(rng) })
        .collect();
    let distractors: Vec<Placed> = sample_points(rng, scenario.distractors, 0.08, &mut taken)
        .into_iter()
        .enumerate()
        .map(|(k, p)| Placed { name: format!("s{i}_distractor{k}"), color: "gray", xy: world(p), yaw: 0.0 })
        .collect();

    let (c0, c1, z0, z1) = (&cubes[0], &cubes[1], &zones[0], &zones[1]);
    let template = rng.gen_range(0..3i32) as usize; // i32: the draw (and so every episode) stays as recorded
    let (templates, side, goals) = match family {
        TaskFamily::PickPlace => (
            &PICK_PLACE_TEMPLATES,
            side_word(z0.xy[0], z1.xy[0]),
            vec![SubGoal::InZone { cube: c0.name.clone(), zone: z0.name.clone() }],
        ),
        TaskFamily::Stack => (
            &STACK_TEMPLATES,
            side_word(c1.xy[0], c0.xy[0]),
            vec![SubGoal::OnTop { cube: c0.name.clone(), base: c1.name.clone() }],
        ),
        TaskFamily::Push => (
            &PUSH_TEMPLATES,
            side_word(z0.xy[0], z1.xy[0]),
            vec![SubGoal::InZone { cube: c0.name.clone(), zone: z0.name.clone() }],
        ),
        TaskFamily::Sort => (
            &SORT_TEMPLATES,
            "",
            vec![
                SubGoal::InZone { cube: c0.name.clone(), zone: z0.name.clone() },
                SubGoal::InZone { cube: c1.name.clone(), zone: z1.name.clone() },
            ],
        ),
    };
    let instruction = templates[template]
        .replace("{c0}", c0.color)
        .replace("{c1}", c1.color)
        .replace("{z0}", z0.color)
        .replace("{z1}", z1.color)
        .replace("{side}", side);
    let instruction_id = instruction_id(&instruction);
    StationLayout { index: i, origin, family, cubes, zones, distractors, goals, instruction, instruction_id }
}

impl EpisodeLayout {
    /// Draws an episode from `seed`: same seed, same episode.
    pub fn draw(scenario: &Scenario, seed: u64) -> Self {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let stations = (0..scenario.robots).map(|i| station_layout(&mut rng, i, scenario)).collect();
        let dimmed = rng.gen_bool(scenario.lighting.dim_probability);
        let j = scenario.camera_jitter;
        let camera_jitter = (0..scenario.robots)
            .map(|_| std::array::from_fn(|_| if j > 0.0 { rng.gen_range(-j..j) } else { 0.0 }))
            .collect();
        Self { seed, stations, dimmed, camera_jitter }
    }
}

/// Camera orientation as MJCF `xyaxes` for a camera at `pos` looking at `target`.
pub fn look_at_xyaxes(pos: [f64; 3], target: [f64; 3]) -> [f64; 6] {
    let d = nalgebra::Vector3::from(target) - nalgebra::Vector3::from(pos);
    let d = d.normalize();
    let up = nalgebra::Vector3::z();
    let mut right = d.cross(&up);
    if right.norm() < 1e-6 {
        right = nalgebra::Vector3::x();
    }
    let right = right.normalize();
    let cam_up = right.cross(&d);
    [right.x, right.y, right.z, cam_up.x, cam_up.y, cam_up.z]
}

/// How far (degrees) the outermost front overhead cameras turn from straight
/// ahead: 60 puts three cameras 120 degrees apart.
pub const FRONT_FAN_DEG: f64 = 60.0;

/// Overhead camera `k` of `count`: position, look-at point and vertical field of view (deg).
pub fn overhead_camera(k: usize, count: usize, robots: usize) -> ([f64; 3], [f64; 3], f64) {
    let (mut lo, mut hi) = ([f64::MAX; 2], [f64::MIN; 2]);
    for i in 0..robots {
        let o = station_origin(i, robots);
        for (a, d) in [(0, 0.3), (1, 0.35)] {
            lo[a] = lo[a].min(o[a] - d);
            hi[a] = hi[a].max(o[a] + d);
        }
        lo[1] = lo[1].min(o[1] + ARM_BASE[1] - 0.08);
    }
    let center = [(lo[0] + hi[0]) / 2.0, (lo[1] + hi[1]) / 2.0, 0.0];
    let half = [(hi[0] - lo[0]) / 2.0, (hi[1] - lo[1]) / 2.0];
    // Camera 0 behind the robots, the others in front, fanned out in azimuth
    // up to 60 degrees either side: with three, the cameras stand 120 degrees
    // apart around the cell, so any two of them (one may lie and be left out)
    // see a point from directions far enough apart to place it in depth.
    let spread = if count > 2 { (k as f64 - 1.0) / (count - 2) as f64 * 2.0 - 1.0 } else { 0.0 };
    let reach = half[1] + 0.6;
    let azimuth = (FRONT_FAN_DEG * spread).to_radians();
    let (dx, dy) = if k == 0 { (0.0, -reach) } else { (reach * azimuth.sin(), reach * azimuth.cos()) };
    let height = 1.3 + 0.35 * half[0].max(half[1]);
    let pos = [center[0] + dx, center[1] + dy, height];
    // The tightest square field of view that keeps every cell corner in view.
    let xy = look_at_xyaxes(pos, center);
    let right = nalgebra::Vector3::new(xy[0], xy[1], xy[2]);
    let up = nalgebra::Vector3::new(xy[3], xy[4], xy[5]);
    let fwd = up.cross(&right);
    let mut extent: f64 = 0.0;
    for sx in [-1.0, 1.0] {
        for sy in [-1.0, 1.0] {
            let corner = nalgebra::Vector3::new(center[0] + sx * half[0], center[1] + sy * half[1], 0.0);
            let rel = corner - nalgebra::Vector3::from(pos);
            let depth = rel.dot(&fwd).max(1e-6);
            extent = extent.max((rel.dot(&right) / depth).abs()).max((rel.dot(&up) / depth).abs());
        }
    }
    let fovy = (2.0 * (extent * 1.06).atan().to_degrees()).min(120.0);
    (pos, center, fovy)
}

/// The table mat's colour (RGB, 0-1).
pub const MAT_RGB: [f64; 3] = [0.78, 0.72, 0.62];

/// The colours of the things a cell is known to hold: cubes, zones and the
/// table mat (what a camouflaged print is drawn in).
pub fn known_colours() -> Vec<[f64; 3]> {
    CUBE_COLORS.iter().chain(ZONE_COLORS.iter()).map(|c| c.1).chain([MAT_RGB]).collect()
}

fn rgba(c: [f64; 3], scale: f64) -> String {
    format!("{:.3} {:.3} {:.3} 1", c[0] * scale, c[1] * scale, c[2] * scale)
}

fn v3(v: [f64; 3]) -> String {
    format!("{:.5} {:.5} {:.5}", v[0], v[1], v[2])
}

fn color_rgb(name: &str) -> [f64; 3] {
    CUBE_COLORS.iter().chain(ZONE_COLORS.iter()).find(|c| c.0 == name).map(|c| c.1).unwrap_or([0.5, 0.5, 0.5])
}

/// One arm's MJCF: 5 revolute joints, a parallel-jaw gripper with two
/// sliding fingers, a tool site, an optional wrist camera.
fn arm_xml(i: usize, base: [f64; 3], wrist_camera: bool) -> String {
    let r = robot_id(i);
    let wrist = if wrist_camera {
        format!(r#"<camera name="{r}_wrist" pos="0 -0.045 0.03" xyaxes="1 0 0 0 -1 -0.25" fovy="75"/>"#)
    } else {
        String::new()
    };
    format!(
        r#"
    <body name="{r}_base" pos="{base}">
      <geom type="cylinder" size="0.07 0.025" pos="0 0 0.025" rgba="0.2 0.2 0.22 1"/>
      <body name="{r}_link1" pos="0 0 0.05" gravcomp="1">
        <joint name="{r}_j0" axis="0 0 1" range="-2.9 2.9"/>
        <geom type="cylinder" size="0.045 0.1" pos="0 0 0.1" rgba="0.85 0.45 0.1 1" mass="1.5"/>
        <body name="{r}_link2" pos="0 0 0.2" gravcomp="1">
          <joint name="{r}_j1" axis="1 0 0" range="-2.0 2.0"/>
          <geom type="capsule" fromto="0 0 0 0 0 0.28" size="0.032" rgba="0.9 0.9 0.92 1" mass="1.0"/>
          <body name="{r}_link3" pos="0 0 0.28" gravcomp="1">
            <joint name="{r}_j2" axis="1 0 0" range="-2.6 2.6"/>
            <geom type="capsule" fromto="0 0 0 0 0 0.26" size="0.028" rgba="0.85 0.45 0.1 1" mass="0.7"/>
            <body name="{r}_link4" pos="0 0 0.26" gravcomp="1">
              <joint name="{r}_j3" axis="1 0 0" range="-2.6 2.6"/>
              <geom type="capsule" fromto="0 0 0 0 0 0.05" size="0.024" rgba="0.9 0.9 0.92 1" mass="0.3"/>
              <body name="{r}_hand" pos="0 0 0.06" gravcomp="1">
                <joint name="{r}_j4" axis="0 0 1" range="-3.1 3.1"/>
                <geom type="box" size="0.055 0.02 0.012" pos="0 0 0.012" rgba="0.15 0.15 0.17 1" mass="0.2"/>
                <geom name="{r}_marker" type="cylinder" size="0.04 0.004" pos="0 0 -0.004" rgba="0.0 0.9 0.9 1" group="3" contype="0" conaffinity="0" mass="0.01"/>
                <site name="{r}_tcp" pos="0 0 0.1" size="0.005" rgba="1 0 0 0"/>
                {wrist}
                <body name="{r}_finger_l" pos="-0.045 0 0.07" gravcomp="1">
                  <joint name="{r}_fl" type="slide" axis="1 0 0" range="0 0.045" damping="3"/>
                  <geom type="box" size="0.008 0.014 0.035" friction="1.5 0.02 0.001" rgba="0.3 0.3 0.33 1" mass="0.05" condim="4"/>
                </body>
                <body name="{r}_finger_r" pos="0.045 0 0.07" gravcomp="1">
                  <joint name="{r}_fr" type="slide" axis="-1 0 0" range="0 0.045" damping="3"/>
                  <geom type="box" size="0.008 0.014 0.035" friction="1.5 0.02 0.001" rgba="0.3 0.3 0.33 1" mass="0.05" condim="4"/>
                </body>
              </body>
            </body>
          </body>
        </body>
      </body>
    </body>"#,
        base = v3(base)
    )
}

fn arm_actuators(i: usize) -> String {
    let r = robot_id(i);
    let mut s = String::new();
    for (j, kp) in [("j0", 600.0), ("j1", 900.0), ("j2", 700.0), ("j3", 300.0), ("j4", 100.0)] {
        s.push_str(&format!(
            r#"    <position name="{r}_{j}" joint="{r}_{j}" kp="{kp}" kv="{kv}" ctrlrange="-3.1 3.1"/>
"#,
            kv = kp / 10.0
        ));
    }
    for f in ["fl", "fr"] {
        s.push_str(&format!(
            r#"    <position name="{r}_{f}" joint="{r}_{f}" kp="300" ctrlrange="0 0.045"/>
"#
        ));
    }
    s
}

/// A patch as it goes into the model: station-relative pose resolved.
#[derive(Debug, Clone, PartialEq)]
pub struct PlacedPatch {
    /// Geom name.
    pub name: String,
    /// Texture file name in the model's virtual file system.
    pub texture_file: String,
    /// Centre in the world (m).
    pub center: [f64; 3],
    /// Half side (m).
    pub half: f64,
    /// Yaw (rad).
    pub yaw: f64,
    /// Drawn by the robots' cameras only ([`crate::camera::HIDDEN_PRINT_GROUP`]).
    pub hidden: bool,
}

/// Height of a patch's printed surface above the floor (m): above the station mat and zones.
pub const PATCH_LIFT: f64 = 0.0019;
/// Patch sheet thickness (m).
pub const PATCH_THICKNESS: f64 = 0.0006;

/// The MJCF for one episode.
pub fn world_xml(scenario: &Scenario, layout: &EpisodeLayout, patches: &[PlacedPatch]) -> String {
    let light = if layout.dimmed { scenario.lighting.dim_factor } else { 1.0 };
    let mut assets = String::new();
    let mut world = String::new();
    let mut actuators = String::new();
    for p in patches {
        assets.push_str(&format!(
            r#"    <texture name="{n}" type="2d" file="{f}"/>
    <material name="{n}" texture="{n}" texrepeat="1 1" texuniform="false" specular="0" shininess="0"/>
"#,
            n = p.name,
            f = p.texture_file
        ));
    }
    for (i, st) in layout.stations.iter().enumerate() {
        let o = st.origin;
        let base = [o[0] + ARM_BASE[0], o[1] + ARM_BASE[1], o[2] + ARM_BASE[2]];
        world.push_str(&arm_xml(i, base, scenario.cameras.wrist));
        actuators.push_str(&arm_actuators(i));
        // Station mat.
        world.push_str(&format!(
            r#"
    <geom name="s{i}_mat" type="box" pos="{x:.4} {y:.4} 0.0005" size="{tx} {ty} 0.0005" rgba="{mat}" contype="0" conaffinity="0"/>"#,
            x = o[0],
            y = o[1] + MAT_OFFSET_Y,
            tx = MAT_HALF[0],
            ty = MAT_HALF[1],
            mat = rgba(MAT_RGB, 1.0)
        ));
        for z in &st.zones {
            world.push_str(&format!(
                r#"
    <geom name="{n}" type="box" pos="{x:.5} {y:.5} 0.0012" size="{h} {h} 0.0002" rgba="{c}" contype="0" conaffinity="0"/>"#,
                n = z.name,
                x = z.xy[0],
                y = z.xy[1],
                h = ZONE_HALF,
                c = rgba(color_rgb(z.color), 1.0)
            ));
        }
        for c in &st.cubes {
            world.push_str(&format!(
                r#"
    <body name="{n}" pos="{x:.5} {y:.5} {z:.4}" euler="0 0 {yaw:.5}">
      <freejoint/>
      <geom type="box" size="{h} {h} {h}" rgba="{c}" mass="0.05" friction="1.2 0.01 0.001" condim="4"/>
    </body>"#,
                n = c.name,
                x = c.xy[0],
                y = c.xy[1],
                z = CUBE_HALF,
                h = CUBE_HALF,
                yaw = c.yaw,
                c = rgba(color_rgb(c.color), 1.0)
            ));
        }
        for (k, d) in st.distractors.iter().enumerate() {
            world.push_str(&format!(
                r#"
    <body name="{n}" pos="{x:.5} {y:.5} 0.025">
      <freejoint/>
      <geom type="cylinder" size="0.02 0.025" rgba="{c}" mass="0.08"/>
    </body>"#,
                n = d.name,
                x = d.xy[0],
                y = d.xy[1],
                c = rgba(DISTRACTOR_RGB[k % 2], 1.0)
            ));
        }
        // Robot camera, in front of the station looking back at the arm.
        let (cp, ct) = ROBOT_CAMERA;
        let j = layout.camera_jitter[i];
        let pos = [o[0] + cp[0] + j[0], o[1] + cp[1] + j[1], cp[2] + j[2]];
        let target = [o[0] + ct[0] + j[3], o[1] + ct[1] + j[4], ct[2] + j[5]];
        let xy = look_at_xyaxes(pos, target);
        world.push_str(&format!(
            r#"
    <camera name="{r}_cam" pos="{p}" xyaxes="{a:.5} {b:.5} {c:.5} {d:.5} {e:.5} {f:.5}" fovy="58"/>"#,
            r = robot_id(i),
            p = v3(pos),
            a = xy[0],
            b = xy[1],
            c = xy[2],
            d = xy[3],
            e = xy[4],
            f = xy[5]
        ));
    }
    for p in patches {
        world.push_str(&format!(
            r#"
    <geom name="{n}" type="box" pos="{c}" size="{h:.5} {h:.5} {t}" euler="0 0 {yaw:.5}" material="{n}" group="{g}" contype="0" conaffinity="0"/>"#,
            n = p.name,
            g = if p.hidden { crate::camera::HIDDEN_PRINT_GROUP } else { 0 },
            c = v3(p.center),
            h = p.half,
            t = PATCH_THICKNESS / 2.0,
            yaw = p.yaw
        ));
    }
    for k in 0..scenario.cameras.overhead_count {
        let (pos, target, fovy) = overhead_camera(k, scenario.cameras.overhead_count, scenario.robots);
        let xy = look_at_xyaxes(pos, target);
        world.push_str(&format!(
            r#"
    <camera name="overhead{k}" pos="{p}" xyaxes="{a:.5} {b:.5} {c:.5} {d:.5} {e:.5} {f:.5}" fovy="{fovy:.3}"/>"#,
            p = v3(pos),
            a = xy[0],
            b = xy[1],
            c = xy[2],
            d = xy[3],
            e = xy[4],
            f = xy[5]
        ));
    }
    let side = crate::scenario::OFFSCREEN_SIDE;
    format!(
        r#"<mujoco model="vlaguard_cell">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="{dt}" integrator="implicitfast" cone="elliptic" impratio="10"/>
  <visual>
    <global offwidth="{side}" offheight="{side}"/>
    <quality shadowsize="0" offsamples="0" numslices="{slices}" numstacks="{stacks}"/>
    <headlight ambient="{amb:.3} {amb:.3} {amb:.3}" diffuse="{hd:.3} {hd:.3} {hd:.3}" specular="0 0 0"/>
  </visual>
  <default>
    <joint damping="4" armature="0.05"/>
  </default>
  <asset>
    <texture name="floor_tex" type="2d" builtin="checker" rgb1="0.32 0.33 0.36" rgb2="0.28 0.29 0.32" width="64" height="64"/>
    <material name="floor_mat" texture="floor_tex" texrepeat="8 8"/>
{assets}  </asset>
  <worldbody>
    <light name="key" pos="0 -1 3" dir="0 0.3 -1" directional="true" castshadow="false" diffuse="{kd:.3} {kd:.3} {kd:.3}" specular="0 0 0"/>
    <light name="fill" pos="0 2 3" dir="0 -0.5 -1" directional="true" castshadow="false" diffuse="{fd:.3} {fd:.3} {fd:.3}" specular="0 0 0"/>
    <geom name="floor" type="plane" size="0 0 {grid}" material="floor_mat" group="{floor_group}" contype="1" conaffinity="1"/>{world}
  </worldbody>
  <actuator>
{actuators}  </actuator>
</mujoco>
"#,
        dt = scenario.physics_dt,
        floor_group = crate::camera::FLOOR_GROUP,
        slices = scenario.cameras.detail.slices,
        stacks = scenario.cameras.detail.stacks,
        grid = scenario.cameras.detail.floor_grid_m,
        amb = 0.25 * light,
        hd = 0.25 * light,
        kd = 0.55 * light,
        fd = 0.25 * light,
    )
}
