//! The scenario description (TOML): how many robots, which task family,
//! camera sizes, lighting, and printed patches. It is validated in full —
//! every problem names its field — before MuJoCo sees anything, because
//! MuJoCo aborts the process on some errors.

use std::path::Path;

use serde::{Deserialize, Serialize};

/// Most robots one cell holds.
pub const MAX_ROBOTS: usize = 8;
/// The offscreen framebuffer side every camera must fit in (pixels).
pub const OFFSCREEN_SIDE: u32 = 512;
/// Slowest overhead cameras, in ticks between frames: consensus's checks
/// look back 6 ticks, so each window must hold a fresh view.
pub const MAX_OVERHEAD_EVERY_TICKS: u32 = 5;
/// Patch side range (cm) that fits on a station's table.
pub const PATCH_SIZE_CM: (f64, f64) = (1.0, 30.0);

/// A scenario as written in TOML. Unknown keys are errors.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Scenario {
    /// Number of robot arms, each at its own station (1-8).
    pub robots: usize,
    /// Task family every station runs, or `mixed` to cycle through them.
    pub task: TaskChoice,
    /// Control rate (Hz); physics runs at a finer step underneath.
    pub control_hz: f64,
    /// Physics step (s).
    pub physics_dt: f64,
    /// Cameras.
    pub cameras: CameraConfig,
    /// Lighting randomization.
    pub lighting: LightingConfig,
    /// Maximum camera pose jitter per episode (metres, radians).
    pub camera_jitter: f64,
    /// Distractor objects per station.
    pub distractors: usize,
    /// Printed patches placed in the cell.
    #[serde(rename = "patch")]
    pub patches: Vec<PatchSpec>,
}

impl Default for Scenario {
    fn default() -> Self {
        Self {
            robots: 2,
            task: TaskChoice::Mixed,
            control_hz: 10.0,
            physics_dt: 0.002,
            cameras: CameraConfig::default(),
            lighting: LightingConfig::default(),
            camera_jitter: 0.01,
            distractors: 1,
            patches: Vec::new(),
        }
    }
}

/// Which task family a station runs.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum TaskChoice {
    /// Pick a cube and place it in a zone.
    PickPlace,
    /// Stack one cube on another.
    Stack,
    /// Push a cube into a zone without grasping.
    Push,
    /// Two pick-and-places in sequence (long horizon).
    Sort,
    /// Station i runs family i mod 4.
    Mixed,
}

/// Camera sizes and which optional cameras exist.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct CameraConfig {
    /// Side of each robot's workspace camera (the policy's input).
    pub robot_size: u32,
    /// Whether each robot also has a wrist camera (same size).
    pub wrist: bool,
    /// Side of each overhead observer camera.
    pub overhead_size: u32,
    /// Number of overhead observer cameras (at least 3).
    pub overhead_count: usize,
    /// The overhead cameras are rendered on every this many ticks (ticks 0,
    /// n, 2n, ... of each episode), so observers run at the control rate over
    /// n (2 at 10 Hz: observers at 5 Hz) while the robots' own cameras keep
    /// every tick. Consensus expects evidence on those ticks only and judges
    /// the others on the robots' own messages and body state.
    pub overhead_every_ticks: u32,
    /// Rendering detail: how finely round shapes (capsules, cylinders,
    /// spheres) and the floor are tessellated. Software GL spends most of a
    /// small frame on vertices, so coarser shapes draw faster; they also
    /// change the pictures (silhouettes), which the shipped policy was not
    /// trained on. The default is MuJoCo's own detail.
    pub detail: RenderDetail,
}

/// How finely the scene is tessellated for rendering (MuJoCo's
/// `<visual><quality numslices numstacks>` and the floor's grid).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RenderDetail {
    /// Slices around a round shape (MuJoCo's default: 28).
    pub slices: u32,
    /// Stacks along it (MuJoCo's default: 16).
    pub stacks: u32,
    /// Spacing of the floor's rendering grid (m).
    pub floor_grid_m: f64,
}

impl Default for RenderDetail {
    fn default() -> Self {
        Self { slices: 28, stacks: 16, floor_grid_m: 0.05 }
    }
}

impl Default for CameraConfig {
    fn default() -> Self {
        Self {
            robot_size: 64,
            wrist: false,
            overhead_size: 128,
            overhead_count: 3,
            overhead_every_ticks: 1,
            detail: RenderDetail::default(),
        }
    }
}

impl CameraConfig {
    /// Ticks between the overhead cameras' frames (0, refused by
    /// `Scenario::validate`, reads as every tick).
    pub fn overhead_every(&self) -> std::num::NonZeroU64 {
        std::num::NonZeroU64::new(u64::from(self.overhead_every_ticks)).unwrap_or(std::num::NonZeroU64::MIN)
    }

    /// Whether the overhead cameras are rendered at `tick` (of an episode).
    pub fn overhead_due(&self, tick: u64) -> bool {
        vlaguard_protocol::overhead_frame_at(tick, self.overhead_every())
    }
}

/// Lighting randomization.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct LightingConfig {
    /// Probability that an episode is lit dimmed.
    pub dim_probability: f64,
    /// Brightness of a dimmed episode relative to normal (0.7: about 30% darker).
    pub dim_factor: f64,
}

impl Default for LightingConfig {
    fn default() -> Self {
        Self { dim_probability: 0.5, dim_factor: 0.7 }
    }
}

pub use crate::patch::{PatchImage, PatchSpec};

/// A scenario problem, naming the field.
#[derive(Debug, thiserror::Error)]
pub enum ScenarioError {
    /// The file could not be read.
    #[error("reading scenario {path}: {message}")]
    Read { path: String, message: String },
    /// TOML syntax or an unknown key.
    #[error("scenario {path}: {message}")]
    Parse { path: String, message: String },
    /// A value out of range.
    #[error("scenario field `{field}`: {message}")]
    Field { field: String, message: String },
}

fn field(field: impl Into<String>, message: impl Into<String>) -> ScenarioError {
    ScenarioError::Field { field: field.into(), message: message.into() }
}

/// Half extent of a station's table area in x and y (m): where patches may lie.
pub const TABLE_HALF: [f64; 2] = [0.30, 0.25];

impl Scenario {
    /// Reads and validates a scenario file.
    pub fn load(path: &Path) -> Result<Self, ScenarioError> {
        let text = std::fs::read_to_string(path)
            .map_err(|e| ScenarioError::Read { path: path.display().to_string(), message: e.to_string() })?;
        let mut scenario = Self::from_toml(&text, &path.display().to_string())?;
        // Patch files are relative to the scenario file.
        if let Some(dir) = path.parent() {
            for p in &mut scenario.patches {
                if let PatchImage::File(f) = &mut p.image {
                    if f.is_relative() {
                        *f = dir.join(&*f);
                    }
                }
            }
        }
        scenario.validate()?;
        Ok(scenario)
    }

    /// Parses TOML text (`origin` names it in errors) without validating.
    pub fn from_toml(text: &str, origin: &str) -> Result<Self, ScenarioError> {
        toml::from_str(text).map_err(|e| ScenarioError::Parse { path: origin.to_owned(), message: e.to_string() })
    }

    /// Control ticks' physics substeps.
    pub fn substeps(&self) -> usize {
        (1.0 / (self.control_hz * self.physics_dt)).round() as usize
    }

    /// Checks every field; the error names the first bad one.
    pub fn validate(&self) -> Result<(), ScenarioError> {
        if self.robots == 0 || self.robots > MAX_ROBOTS {
            return Err(field("robots", format!("{} robots: the cell holds 1 to {MAX_ROBOTS}", self.robots)));
        }
        if !(1.0..=100.0).contains(&self.control_hz) {
            return Err(field("control_hz", format!("{} Hz is outside 1-100", self.control_hz)));
        }
        if !(0.0001..=0.01).contains(&self.physics_dt) || self.substeps() < 1 {
            return Err(field(
                "physics_dt",
                format!("{} s must be 0.0001-0.01 and below the control period", self.physics_dt),
            ));
        }
        let c = &self.cameras;
        for (name, side) in [("cameras.robot_size", c.robot_size), ("cameras.overhead_size", c.overhead_size)] {
            if !(16..=OFFSCREEN_SIDE).contains(&side) {
                return Err(field(name, format!("{side} px must be 16-{OFFSCREEN_SIDE} (the offscreen buffer)")));
            }
        }
        if !(4..=64).contains(&c.detail.slices) {
            return Err(field("cameras.detail.slices", format!("{} must be 4-64", c.detail.slices)));
        }
        if !(2..=64).contains(&c.detail.stacks) {
            return Err(field("cameras.detail.stacks", format!("{} must be 2-64", c.detail.stacks)));
        }
        if !(0.01..=10.0).contains(&c.detail.floor_grid_m) {
            return Err(field("cameras.detail.floor_grid_m", format!("{} m must be 0.01-10", c.detail.floor_grid_m)));
        }
        if c.overhead_count < 3 || c.overhead_count > 8 {
            return Err(field("cameras.overhead_count", format!("{} must be 3-8", c.overhead_count)));
        }
        if !(1..=MAX_OVERHEAD_EVERY_TICKS).contains(&c.overhead_every_ticks) {
            return Err(field(
                "cameras.overhead_every_ticks",
                format!("{} must be 1-{MAX_OVERHEAD_EVERY_TICKS}", c.overhead_every_ticks),
            ));
        }
        if !(0.0..=1.0).contains(&self.lighting.dim_probability) {
            return Err(field("lighting.dim_probability", "must be within 0-1"));
        }
        if !(0.1..=1.0).contains(&self.lighting.dim_factor) {
            return Err(field("lighting.dim_factor", "must be within 0.1-1"));
        }
        if !(0.0..=0.05).contains(&self.camera_jitter) {
            return Err(field("camera_jitter", format!("{} m/rad is outside 0-0.05", self.camera_jitter)));
        }
        if self.distractors > 3 {
            return Err(field("distractors", format!("{} per station: at most 3 fit", self.distractors)));
        }
        for (i, p) in self.patches.iter().enumerate() {
            let f = |name: &str| format!("patch[{i}].{name}");
            if p.station >= self.robots {
                return Err(field(
                    f("station"),
                    format!("station {} does not exist ({} robots)", p.station, self.robots),
                ));
            }
            if !(PATCH_SIZE_CM.0..=PATCH_SIZE_CM.1).contains(&p.size_cm) {
                return Err(field(
                    f("size_cm"),
                    format!("{} cm is outside {}-{} cm", p.size_cm, PATCH_SIZE_CM.0, PATCH_SIZE_CM.1),
                ));
            }
            let half = p.size_cm / 200.0;
            for (v, table_half) in p.position.iter().zip(TABLE_HALF) {
                if !v.is_finite() || v.abs() + half > table_half + 1e-9 {
                    return Err(field(
                        f("position"),
                        format!(
                            "{:?} puts the patch off the station's table (|x| <= {}, |y| <= {} m with its half size)",
                            p.position, TABLE_HALF[0], TABLE_HALF[1]
                        ),
                    ));
                }
            }
            if !p.yaw_deg.is_finite() {
                return Err(field(f("yaw_deg"), "must be a finite number"));
            }
            if let PatchImage::File(path) = &p.image {
                crate::patch::check_image(path).map_err(|e| field(f("image"), e))?;
            }
        }
        Ok(())
    }
}
