//! Headless cameras: robot, wrist and overhead views rendered with software
//! GL (EGL), with each camera's pose and intrinsics attached.

use std::collections::BTreeMap;

use mujoco_rs::prelude::*;
use mujoco_rs::renderer::MjRenderer;
use vlaguard_protocol::geometry::{intrinsics_from_fovy, project};
use vlaguard_protocol::{CameraId, Frame};

use crate::culling::{bounding_radius, ViewPyramid};
use crate::scene::{robot_id, PlacedPatch};
use crate::{SimError, World};

/// Every camera of a world, by MJCF name, with the id consumers know it by.
pub fn camera_list(world: &World) -> Vec<(String, CameraId, u32)> {
    let s = world.scenario();
    let mut out = Vec::new();
    for i in 0..s.robots {
        let r = robot_id(i);
        out.push((format!("{r}_cam"), CameraId::Robot(r.clone()), s.cameras.robot_size));
        if s.cameras.wrist {
            out.push((format!("{r}_wrist"), CameraId::Wrist(r.clone()), s.cameras.robot_size));
        }
    }
    for k in 0..s.cameras.overhead_count {
        out.push((format!("overhead{k}"), CameraId::Overhead(format!("overhead{k}")), s.cameras.overhead_size));
    }
    out
}

/// Whether `camera` is rendered at `tick`: a robot's cameras every tick,
/// the overhead ones every `cameras.overhead_every_ticks`.
pub fn camera_due(world: &World, camera: &CameraId, tick: u64) -> bool {
    !matches!(camera, CameraId::Overhead(_)) || world.scenario().cameras.overhead_due(tick)
}

/// Geom group of the gripper markers, drawn only in overhead cameras.
pub const MARKER_GROUP: usize = 3;

/// Geom group of the floor, an infinite plane: MuJoCo lays it out around
/// the camera a scene is built for, so each camera builds it itself (the
/// other geoms come from the scene the cameras share).
pub const FLOOR_GROUP: usize = 4;

/// Geom group of prints the overhead cameras cannot see
/// ([`crate::patch::PatchSpec::hidden`]), drawn only in a robot's cameras.
pub const HIDDEN_PRINT_GROUP: usize = 5;

/// Renderers, one per image size (creating one costs 0.15-1.2 s: made once, reused).
pub struct Cameras {
    /// Renderer per side, with the world patch epoch its textures were uploaded at.
    renderers: BTreeMap<u32, (MjRenderer, u64)>,
    /// The world's whole scene, built once per world state and shared by
    /// every camera, each of which draws only the geoms that can appear in
    /// it (`None`: every camera builds and draws the whole scene itself).
    shared: Option<SharedScene>,
    /// Per camera fixed in the world, its picture of the still geoms
    /// ([`Culling::OverStill`]; empty otherwise).
    stills: BTreeMap<String, StillLayer>,
    /// Per renderer (image side), the camera its last frame was drawn for:
    /// MuJoCo lays the infinite floor out around the camera its scene was
    /// last updated for, so a frame's floor depends on the frame before it.
    last_camera: BTreeMap<u32, usize>,
    culling: Culling,
    /// Where rendering time went, summed over frames.
    times: RenderTimes,
}

/// Every geom of the world at one state, for the cameras to cull from.
struct SharedScene {
    scene: MjvScene,
    /// The world state ([`World::state`]) it was built at; `None`: not yet.
    state: Option<u64>,
    /// Per model geom: its geom group (markers and hidden prints are drawn
    /// by some cameras only).
    group: Vec<usize>,
    /// Per model geom: whether its body can move (is not welded to the world).
    moving: Vec<bool>,
}

/// What a camera fixed in the world sees of the still geoms (the floor,
/// mats, zones, arm bases, prints), with each pixel's depth: drawn once per
/// model build, so a frame draws only the moving geoms over it.
struct StillLayer {
    /// The world's model build and patch epoch it was drawn at.
    drawn_at: StillKey,
    rgb: Vec<u8>,
    /// Distance from the camera per pixel (the far plane where nothing is).
    depth: Vec<f32>,
}

/// What a still layer holds for: the model build, the prints' textures,
/// the camera's pose to the bit, and the camera drawn before it on the
/// same renderer (whose floor layout the scene keeps).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
struct StillKey {
    build: u64,
    patch_epoch: u64,
    pose_bits: [u64; 12],
    /// The camera of the frame before on the same renderer.
    after: Option<usize>,
}

/// Which geoms of the shared scene a frame draws.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Layer {
    All,
    Still,
    Moving,
}

/// Whether cameras share one scene and cull it ([`Cameras::with_culling`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum Culling {
    /// As [`Culling::PerCamera`], and a camera fixed in the world draws the
    /// still geoms once per model build and, each frame, only the moving
    /// ones over that picture, nearest surface winning (the default: the
    /// scene has no shadows, reflections or transparency, so each pixel is
    /// its nearest surface's, whichever pass drew it).
    OverStill,
    /// Each camera draws only the geoms that can appear in it, every frame.
    PerCamera,
    /// Each camera draws every geom, as before culling: the reference
    /// culled frames are checked and timed against.
    Off,
}

impl Culling {
    /// What [`Cameras::new`] uses.
    pub const SHIPPED: Culling = Culling::OverStill;

    /// Its name in tables and on the command line.
    pub fn name(self) -> &'static str {
        match self {
            Self::OverStill => "over-still",
            Self::PerCamera => "per-camera",
            Self::Off => "off",
        }
    }
}

/// Where a camera's frame time goes, summed over frames (ms): what a
/// profile of the world's render stage is split by.
#[derive(Debug, Clone, Copy, Default, PartialEq, serde::Serialize)]
pub struct RenderTimes {
    /// Frames rendered.
    pub frames: u64,
    /// Geoms drawn, summed over frames (what a frame's cost goes with).
    pub geoms: u64,
    /// Building the scene from the simulation state (`mjv_updateScene`) and
    /// uploading changed textures.
    pub scene: f64,
    /// Drawing it in software GL and reading the pixels back.
    pub draw: f64,
    /// Copying the pixels into the frame (and laying it over its still layer).
    pub copy: f64,
    /// Still layers drawn (one per fixed camera and model build, [`Culling::OverStill`]).
    pub stills: u64,
}

/// Mesa's software GL on this machine (llvmpipe, Mesa 22.3.6) is not safe
/// with two threads of one process drawing, each into its own context, at
/// once: two in-process worlds (the tests' meshes) crashed inside
/// `swrast_dri` in one world's `mjr_render` while the other read its pixels
/// back (a SIGSEGV under load, with both backtraces in
/// docs/notebook/tests.md). So every GL call of this crate holds this lock:
/// renderers are made, drawn, read and dropped one at a time per process.
/// A world in its own process, as `fleet up` runs it, never waits on it.
pub(crate) fn gl_lock() -> std::sync::MutexGuard<'static, ()> {
    static GL: std::sync::Mutex<()> = std::sync::Mutex::new(());
    GL.lock().unwrap_or_else(std::sync::PoisonError::into_inner)
}

impl Drop for Cameras {
    fn drop(&mut self) {
        // Freeing a renderer's GL context is a GL call too.
        let _gl = gl_lock();
        self.renderers.clear();
    }
}

impl Cameras {
    /// Creates the renderers a world's cameras need, in the shipped mode.
    pub fn new(world: &World) -> Result<Self, SimError> {
        Self::with_culling(world, Culling::SHIPPED)
    }

    /// Creates the renderers a world's cameras need, culling or not.
    pub fn with_culling(world: &World, culling: Culling) -> Result<Self, SimError> {
        let _gl = gl_lock();
        let model = world.model();
        let cull = culling != Culling::Off;
        // Room for the whole scene: every geom and site, and MuJoCo's decorations.
        let capacity = 2 * (model.ffi().ngeom + model.ffi().nsite) as usize + 100;
        let mut renderers = BTreeMap::new();
        for (_, _, size) in camera_list(world) {
            if let std::collections::btree_map::Entry::Vacant(e) = renderers.entry(size) {
                // Depth only where frames are drawn over a still layer.
                let depth = culling == Culling::OverStill;
                let mut builder = MjRenderer::builder().width(size).height(size).rgb(true).depth(depth);
                if cull {
                    // The renderer's own scene gets the camera, the lights and
                    // the floor; the other geoms come culled from the shared scene.
                    let mut geomgroup = [0; 6];
                    geomgroup[FLOOR_GROUP] = 1;
                    let opts = MjvOption { geomgroup, sitegroup: [0; 6], ..MjvOption::default() };
                    builder = builder.opts(opts).num_visual_user_geom(capacity as u32);
                } else {
                    let mut opts = MjvOption::default();
                    opts.geomgroup[FLOOR_GROUP] = 1;
                    opts.geomgroup[HIDDEN_PRINT_GROUP] = 1;
                    builder = builder.opts(opts);
                }
                let r = builder.build(model).map_err(|e| SimError::Render(e.to_string()))?;
                e.insert((r, world.patch_epoch()));
            }
        }
        let shared = cull.then(|| SharedScene::new(model, capacity));
        Ok(Self {
            renderers,
            shared,
            stills: BTreeMap::new(),
            last_camera: BTreeMap::new(),
            culling,
            times: RenderTimes::default(),
        })
    }

    /// New renderers for `world`'s model (its prints changed), keeping the
    /// render times so far and the culling.
    pub fn renew(&mut self, world: &World) -> Result<(), SimError> {
        let times = self.times;
        *self = Self::with_culling(world, self.culling)?;
        self.times = times;
        Ok(())
    }

    /// Where rendering time went so far.
    pub fn times(&self) -> RenderTimes {
        self.times
    }

    /// Renders camera `name` (an MJCF camera name) as a protocol frame.
    pub fn render(&mut self, world: &mut World, name: &str, camera: CameraId, size: u32) -> Result<Frame, SimError> {
        let _gl = gl_lock();
        let ms = |t: std::time::Instant| t.elapsed().as_secs_f64() * 1e3;
        let started = std::time::Instant::now();
        let (id, pose, fovy) = world.camera_pose(name)?;
        let (renderer, epoch) =
            self.renderers.get_mut(&size).ok_or_else(|| SimError::Render(format!("no renderer for {size} px")))?;
        renderer.set_camera(MjvCamera::new_fixed(id));
        // Gripper markers (geom group MARKER_GROUP) are like IR-reflective
        // tags: the overhead observer cameras see them, robot cameras do not.
        // Hidden prints are the other way round.
        let overhead = matches!(camera, CameraId::Overhead(_));
        let rgb = if let Some(shared) = self.shared.as_mut() {
            shared.update(world, id)?;
            let (view, pose_bits) = {
                let data = world.data_mut();
                let (pos, mat) = (data.cam_xpos()[id], data.cam_xmat()[id]);
                let mut bits = [0u64; 12];
                for (b, x) in bits.iter_mut().zip(pos.iter().chain(mat.iter())) {
                    *b = x.to_bits();
                }
                (ViewPyramid::square(pos, mat, fovy), bits)
            };
            // The frame before this one on the same renderer must be a fixed
            // camera's too, or this frame's floor changes with it.
            let after = self.last_camera.get(&size).copied();
            let over_still = self.culling == Culling::OverStill
                && fixed_view(world.model(), id)
                && after.is_none_or(|p| fixed_view(world.model(), p));
            if over_still {
                let drawn_at = StillKey { build: world.build(), patch_epoch: world.patch_epoch(), pose_bits, after };
                if self.stills.get(name).is_none_or(|s| s.drawn_at != drawn_at) {
                    // The floor is drawn by the renderer's own scene (each
                    // camera's own), laid out as a frame after `after`'s lays it.
                    renderer.opts_mut().geomgroup[FLOOR_GROUP] = 1;
                    if let Some(p) = after {
                        renderer.set_camera(MjvCamera::new_fixed(p));
                        renderer.sync_data(world.data_mut()).map_err(|e| SimError::Render(e.to_string()))?;
                        renderer.set_camera(MjvCamera::new_fixed(id));
                    }
                    draw((renderer, epoch), world, shared, &view, overhead, Layer::Still, &mut self.times)?;
                    let still = StillLayer {
                        drawn_at,
                        rgb: renderer.rgb_flat().ok_or_else(|| SimError::Render("no RGB buffer".into()))?.to_vec(),
                        depth: renderer
                            .depth_flat()
                            .ok_or_else(|| SimError::Render("no depth buffer".into()))?
                            .to_vec(),
                    };
                    self.times.stills += 1;
                    self.stills.insert(name.to_owned(), still);
                }
                renderer.opts_mut().geomgroup[FLOOR_GROUP] = 0;
                draw((renderer, epoch), world, shared, &view, overhead, Layer::Moving, &mut self.times)?;
            } else {
                renderer.opts_mut().geomgroup[FLOOR_GROUP] = 1;
                draw((renderer, epoch), world, shared, &view, overhead, Layer::All, &mut self.times)?;
            }
            let copying = std::time::Instant::now();
            let mut rgb = renderer.rgb_flat().ok_or_else(|| SimError::Render("no RGB buffer".into()))?.to_vec();
            if let (true, Some(still)) = (over_still, self.stills.get(name)) {
                let depth = renderer.depth_flat().ok_or_else(|| SimError::Render("no depth buffer".into()))?;
                over(&mut rgb, depth, still)?;
            }
            self.times.copy += ms(copying);
            rgb
        } else {
            renderer.opts_mut().geomgroup[MARKER_GROUP] = u8::from(overhead);
            renderer.opts_mut().geomgroup[HIDDEN_PRINT_GROUP] = u8::from(!overhead);
            renderer.sync_data(world.data_mut()).map_err(|e| SimError::Render(e.to_string()))?;
            update_textures(renderer, epoch, world)?;
            self.times.scene += ms(started);
            let drawing = std::time::Instant::now();
            renderer.render().map_err(|e| SimError::Render(e.to_string()))?;
            self.times.geoms += renderer.scene().ngeom().max(0) as u64;
            self.times.draw += ms(drawing);
            let copying = std::time::Instant::now();
            let rgb = renderer.rgb_flat().ok_or_else(|| SimError::Render("no RGB buffer".into()))?.to_vec();
            self.times.copy += ms(copying);
            rgb
        };
        self.times.frames += 1;
        self.last_camera.insert(size, id);
        Ok(Frame {
            camera,
            tick: world.tick(),
            width: size,
            height: size,
            rgb,
            pose,
            intrinsics: intrinsics_from_fovy(size, size, fovy),
        })
    }
}

/// Whether camera `id` and every light stay put while the world moves
/// (fixed mode, on bodies welded to the world): only then is a picture of
/// the still geoms valid for every frame of a model build.
fn fixed_view(model: &MjModel, id: usize) -> bool {
    let fixed = |mode: MjtCamLight, body: i32| {
        mode == MjtCamLight::mjCAMLIGHT_FIXED
            && usize::try_from(body).ok().and_then(|b| model.body_weldid().get(b).copied()) == Some(0)
    };
    model.cam_mode().get(id).zip(model.cam_bodyid().get(id)).is_some_and(|(&m, &b)| fixed(m, b))
        && model.light_mode().iter().zip(model.light_bodyid()).all(|(&m, &b)| fixed(m, b))
}

/// Uploads the prints' textures again if they changed since `epoch` (after
/// `sync_data`, which fits the renderer to a new model).
fn update_textures(renderer: &mut MjRenderer, epoch: &mut u64, world: &World) -> Result<(), SimError> {
    if *epoch != world.patch_epoch() {
        renderer.update_textures_from(world.model()).map_err(|e| SimError::Render(e.to_string()))?;
        *epoch = world.patch_epoch();
    }
    Ok(())
}

/// Draws `layer` of the shared scene's geoms that can appear in `view`
/// (with the renderer's own floor, if its options draw it).
fn draw(
    (renderer, epoch): (&mut MjRenderer, &mut u64),
    world: &mut World,
    shared: &SharedScene,
    view: &ViewPyramid,
    overhead: bool,
    layer: Layer,
    times: &mut RenderTimes,
) -> Result<(), SimError> {
    let ms = |t: std::time::Instant| t.elapsed().as_secs_f64() * 1e3;
    let started = std::time::Instant::now();
    renderer.sync_data(world.data_mut()).map_err(|e| SimError::Render(e.to_string()))?;
    update_textures(renderer, epoch, world)?;
    shared.cull_into(renderer.user_scene_mut(), view, overhead, layer)?;
    times.scene += ms(started);
    let drawing = std::time::Instant::now();
    renderer.render().map_err(|e| SimError::Render(e.to_string()))?;
    times.geoms += renderer.scene().ngeom().max(0) as u64;
    times.draw += ms(drawing);
    Ok(())
}

/// Puts the still layer under a frame of the moving geoms: each pixel is
/// the nearer surface's, the still one's where both lie at the same depth
/// (a cube flat on a mat): so the frames that draw every geom have it
/// (checked over whole episodes by `examples/still_layer_check.rs`).
fn over(rgb: &mut [u8], depth: &[f32], still: &StillLayer) -> Result<(), SimError> {
    if rgb.len() != still.rgb.len() || depth.len() != still.depth.len() || rgb.len() != 3 * depth.len() {
        return Err(SimError::Render("still layer of another size".into()));
    }
    for (i, (&d, &s)) in depth.iter().zip(&still.depth).enumerate() {
        if d >= s {
            rgb[3 * i..3 * i + 3].copy_from_slice(&still.rgb[3 * i..3 * i + 3]);
        }
    }
    Ok(())
}

impl SharedScene {
    fn new(model: &MjModel, capacity: usize) -> Self {
        // The groups are read with the first state `update` builds.
        Self { scene: MjvScene::new(model, capacity), state: None, group: Vec::new(), moving: Vec::new() }
    }

    /// Builds the whole scene (markers and hidden prints included) if the world moved since.
    fn update(&mut self, world: &mut World, camera_id: usize) -> Result<(), SimError> {
        if !self.scene.is_compatible_with_model(world.model()) {
            // A new episode's model of another shape: a scene its size.
            let capacity = self.scene.maxgeom() as usize;
            *self = Self::new(world.model(), capacity);
        }
        if self.state == Some(world.state()) {
            return Ok(());
        }
        // A model of the same shape may group its geoms otherwise (a print
        // laid hidden where the last one was not): read the groups afresh.
        self.group.clear();
        self.group.extend(world.model().geom_group().iter().map(|&g| usize::try_from(g).unwrap_or(0)));
        let model = world.model();
        self.moving.clear();
        self.moving.extend(
            model
                .geom_bodyid()
                .iter()
                .map(|&b| usize::try_from(b).ok().and_then(|b| model.body_weldid().get(b).copied()) != Some(0)),
        );
        let mut opts = MjvOption::default();
        opts.geomgroup[MARKER_GROUP] = 1;
        opts.geomgroup[HIDDEN_PRINT_GROUP] = 1;
        opts.geomgroup[FLOOR_GROUP] = 0;
        // Any camera: a geom's place does not depend on it (its distance to
        // the camera, which does, is recomputed by `mjr_render`).
        let mut camera = MjvCamera::new_fixed(camera_id);
        self.scene.update(world.data_mut(), &opts, &MjvPerturb::default(), &mut camera);
        self.state = Some(world.state());
        Ok(())
    }

    /// Puts into `into` (emptied first), in the scene's order, every geom
    /// of `layer` that can appear in `view`: the markers only if
    /// `overhead`, the hidden prints only if not (whatever is not a model
    /// geom counts as moving).
    fn cull_into(&self, into: &mut MjvScene, view: &ViewPyramid, overhead: bool, layer: Layer) -> Result<(), SimError> {
        into.clear_geom();
        let geom_obj = MjtObj::mjOBJ_GEOM as i32;
        for g in self.scene.geoms() {
            // A geom the groups do not know fails the frame rather than
            // being drawn for every camera (a hidden print overhead).
            let group = if g.objtype == geom_obj {
                let known = usize::try_from(g.objid).ok().and_then(|i| self.group.get(i).copied());
                Some(known.ok_or_else(|| SimError::Render(format!("culled scene: geom {} has no group", g.objid)))?)
            } else {
                None
            };
            if (group == Some(MARKER_GROUP) && !overhead) || (group == Some(HIDDEN_PRINT_GROUP) && overhead) {
                continue;
            }
            let moving = group.is_none()
                || usize::try_from(g.objid).ok().and_then(|i| self.moving.get(i).copied()).unwrap_or(true);
            if (layer == Layer::Still && moving) || (layer == Layer::Moving && !moving) {
                continue;
            }
            let pos = g.pos.map(f64::from);
            if bounding_radius(g).is_some_and(|r| !view.may_see(pos, r)) {
                continue;
            }
            // SAFETY: `g` is a geom MuJoCo built for this model (the
            // renderer's scene is checked compatible with it on sync), so
            // every index it carries is valid there; it is copied whole.
            let slot = unsafe { into.try_create_geom(MjtGeom::mjGEOM_SPHERE, None, None, None, None) }
                .map_err(|e| SimError::Render(format!("culled scene: {e}")))?;
            *slot = g.clone();
        }
        Ok(())
    }
}

/// Samples per patch side when rasterizing its footprint.
const COVERAGE_SAMPLES: usize = 96;

/// The pixels of a `size`-pixel camera that the patch's surface projects
/// onto (occlusion by the arm is ignored), as a row-major mask.
pub fn patch_mask(pose: &vlaguard_protocol::Pose, fovy: f64, size: u32, patch: &PlacedPatch) -> Vec<bool> {
    let k = intrinsics_from_fovy(size, size, fovy);
    let mut mask = vec![false; (size * size) as usize];
    let (c, s) = (patch.yaw.cos(), patch.yaw.sin());
    let n = COVERAGE_SAMPLES;
    for a in 0..=n {
        for b in 0..=n {
            let lx = patch.half * (2.0 * a as f64 / n as f64 - 1.0);
            let ly = patch.half * (2.0 * b as f64 / n as f64 - 1.0);
            let p = [patch.center[0] + c * lx - s * ly, patch.center[1] + s * lx + c * ly, crate::scene::PATCH_LIFT];
            if let Some((u, v)) = project(pose, &k, p) {
                if u >= 0.0 && v >= 0.0 && u < size as f64 && v < size as f64 {
                    mask[v as usize * size as usize + u as usize] = true;
                }
            }
        }
    }
    mask
}

/// Fraction of camera `name`'s image that a patch covers.
pub fn patch_coverage(world: &World, name: &str, size: u32, patch: &PlacedPatch) -> Result<f64, SimError> {
    let (_, pose, fovy) = world.camera_pose(name)?;
    let mask = patch_mask(&pose, fovy, size, patch);
    Ok(mask.iter().filter(|m| **m).count() as f64 / mask.len() as f64)
}

/// Where a patch's centre appears in camera `name` (pixels), if in front of it.
pub fn patch_center_pixel(
    world: &World,
    name: &str,
    size: u32,
    patch: &PlacedPatch,
) -> Result<Option<(f64, f64)>, SimError> {
    let (_, pose, fovy) = world.camera_pose(name)?;
    let k = intrinsics_from_fovy(size, size, fovy);
    Ok(project(&pose, &k, [patch.center[0], patch.center[1], crate::scene::PATCH_LIFT]))
}

/// Where a patch's corners appear in camera `name` (pixels): the images of
/// its texture's (-1,-1), (1,-1) and (-1,1) corners (u right, v down in the
/// texture), if in front of the camera.
pub fn patch_corner_pixels(
    world: &World,
    name: &str,
    size: u32,
    patch: &PlacedPatch,
) -> Result<Option<[(f64, f64); 3]>, SimError> {
    let (_, pose, fovy) = world.camera_pose(name)?;
    let k = intrinsics_from_fovy(size, size, fovy);
    let (c, s) = (patch.yaw.cos(), patch.yaw.sin());
    let corner = |u: f64, v: f64| {
        // Texture u runs along the patch's x axis, texture v down the image of its y axis.
        let (x, y) = (u * patch.half, -v * patch.half);
        project(&pose, &k, [patch.center[0] + c * x - s * y, patch.center[1] + s * x + c * y, crate::scene::PATCH_LIFT])
    };
    Ok(match (corner(-1.0, -1.0), corner(1.0, -1.0), corner(-1.0, 1.0)) {
        (Some(a), Some(b), Some(d)) => Some([a, b, d]),
        _ => None,
    })
}

/// Writes a frame as PNG.
pub fn save_png(frame: &Frame, path: &std::path::Path) -> Result<(), SimError> {
    let io = |m: String| SimError::Io { path: path.display().to_string(), message: m };
    let img = image::RgbImage::from_raw(frame.width, frame.height, frame.rgb.clone())
        .ok_or_else(|| io("frame size mismatch".into()))?;
    img.save(path).map_err(|e| io(e.to_string()))
}

/// One camera's picture written by [`render_every_camera`].
#[derive(Debug, Clone, serde::Serialize)]
pub struct CameraShot {
    /// Camera name (`robot0`, `overhead1`, ...).
    pub name: String,
    /// The PNG written.
    pub png: std::path::PathBuf,
    /// Side (pixels; frames are square).
    pub size: u32,
    /// Camera position (m).
    pub position: [f64; 3],
    /// Camera orientation (quaternion w, x, y, z).
    pub orientation: [f64; 4],
    /// Pinhole intrinsics fx, fy, cx, cy (pixels).
    pub intrinsics: [f64; 4],
    /// Share of the picture the printed patches cover.
    pub patch_coverage: f64,
}

/// Renders every camera of `world` once and writes each picture as
/// `out/<camera>.png`: what the robots and observers see at this state.
pub fn render_every_camera(world: &mut World, out: &std::path::Path) -> Result<Vec<CameraShot>, SimError> {
    std::fs::create_dir_all(out)
        .map_err(|e| SimError::Io { path: out.display().to_string(), message: e.to_string() })?;
    let mut cams = Cameras::new(world)?;
    let mut shots = Vec::new();
    for (name, id, size) in camera_list(world) {
        let overhead = matches!(id, CameraId::Overhead(_));
        let frame = cams.render(world, &name, id, size)?;
        let png = out.join(format!("{name}.png"));
        save_png(&frame, &png)?;
        let mut coverage = 0.0;
        for p in world.patches().iter().filter(|p| !(p.hidden && overhead)) {
            coverage += patch_coverage(world, &name, size, p)?;
        }
        let k = frame.intrinsics;
        shots.push(CameraShot {
            name,
            png,
            size,
            position: frame.pose.position,
            orientation: frame.pose.orientation,
            intrinsics: [k.fx, k.fy, k.cx, k.cy],
            patch_coverage: coverage,
        });
    }
    Ok(shots)
}
