//! The simulated cell: one MuJoCo model and data for all arms, Cartesian
//! control through damped-least-squares IK, ground-truth state, and the
//! success of each station's task.

use std::sync::Arc;

use mujoco_rs::prelude::*;
use mujoco_rs::wrappers::MjVfs;
use nalgebra::{DMatrix, DVector, Matrix3, Rotation3, UnitQuaternion, Vector3};
use vlaguard_protocol::{EeAction, GripperCommand, Pose, Proprio};

use crate::scenario::Scenario;
use crate::scene::{self, EpisodeLayout, PlacedPatch};
use crate::tasks::subgoal_met;
use crate::SimError;

/// Largest end-effector move accepted per control tick (m per axis).
pub const MAX_STEP: f64 = 0.03;
/// Largest yaw change accepted per control tick (rad).
pub const MAX_YAW_STEP: f64 = 0.3;
/// Where a tool target may go, station frame: x, y, z ranges (m).
pub const WORKSPACE: [[f64; 2]; 3] = [[-0.3, 0.3], [-0.2, 0.26], [0.012, 0.35]];
/// Finger slide target when the gripper closes (m).
const FINGER_CLOSED: f64 = 0.045;
/// Home tool position, station frame (m).
pub const HOME: [f64; 3] = [0.0, -0.02, 0.18];
const ARM_JOINTS: [&str; 5] = ["j0", "j1", "j2", "j3", "j4"];

/// Index bookkeeping for one arm.
#[derive(Debug, Clone)]
struct ArmIndex {
    qpos: [usize; 5],
    dof: [usize; 5],
    range: [[f64; 2]; 5],
    fingers_qpos: [usize; 2],
    ctrl: [usize; 7],
    site: usize,
    hand_body: usize,
}

/// One arm's Cartesian controller state.
#[derive(Debug, Clone)]
struct ArmControl {
    target: Vector3<f64>,
    yaw: f64,
    closed: bool,
    q_cmd: [f64; 5],
}

/// The world for one episode. Built by [`World::new`]; [`World::reset`] draws a new episode.
pub struct World {
    scenario: Scenario,
    layout: EpisodeLayout,
    patches: Vec<PlacedPatch>,
    patch_pngs: Vec<Vec<u8>>,
    model: Arc<MjModel>,
    data: MjData<Arc<MjModel>>,
    scratch: MjData<Arc<MjModel>>,
    arms: Vec<ArmIndex>,
    control: Vec<ArmControl>,
    /// Per robot, the action applied at the last step (none: it held).
    applied: Vec<Option<EeAction>>,
    tick: u64,
    patch_epoch: u64,
    /// Counts changes of the simulation state (steps and rebuilds).
    state: u64,
    /// Counts model builds (episodes, prints): between two, every geom of a
    /// body welded to the world stays where it is.
    build: u64,
}

fn name_id(model: &MjModel, kind: MjtObjBase, name: &str, what: &'static str) -> Result<usize, SimError> {
    model.name_to_id(kind, name).ok_or_else(|| SimError::MissingName { kind: what, name: name.to_owned() })
}

impl World {
    /// Builds the world for `scenario` (validated first) at episode `seed`.
    pub fn new(scenario: Scenario, seed: u64) -> Result<Self, SimError> {
        scenario.validate().map_err(|e| SimError::Scenario(e.to_string()))?;
        let mut patches = Vec::new();
        let mut patch_pngs = Vec::new();
        for (k, spec) in scenario.patches.iter().enumerate() {
            let pixels = crate::patch::PatchPixels::for_spec(spec).map_err(SimError::Scenario)?;
            patch_pngs.push(pixels.to_png().map_err(SimError::Scenario)?);
            patches.push(placed_patch(k, spec, scenario.robots));
        }
        let layout = EpisodeLayout::draw(&scenario, seed);
        let (model, data, scratch, arms) = build(&scenario, &layout, &patches, &patch_pngs)?;
        let mut world = Self {
            scenario,
            layout,
            patches,
            patch_pngs,
            model,
            data,
            scratch,
            arms,
            control: Vec::new(),
            applied: Vec::new(),
            tick: 0,
            patch_epoch: 0,
            state: 0,
            build: 0,
        };
        world.home()?;
        Ok(world)
    }

    /// Starts a new episode from `seed` (same seed, same episode, bit for bit).
    pub fn reset(&mut self, seed: u64) -> Result<(), SimError> {
        self.layout = EpisodeLayout::draw(&self.scenario, seed);
        self.rebuild()
    }

    fn rebuild(&mut self) -> Result<(), SimError> {
        let (model, data, scratch, arms) = build(&self.scenario, &self.layout, &self.patches, &self.patch_pngs)?;
        self.model = model;
        self.data = data;
        self.scratch = scratch;
        self.arms = arms;
        self.tick = 0;
        self.applied.clear();
        self.state += 1;
        self.build += 1;
        self.home()
    }

    /// Lays a patch from the scenario format (file or noise) and restarts the episode.
    pub fn set_patch(&mut self, spec: crate::scenario::PatchSpec) -> Result<usize, SimError> {
        let pixels = crate::patch::PatchPixels::for_spec(&spec).map_err(SimError::Scenario)?;
        self.place_patch(spec, pixels)
    }

    /// Lays a patch with the given print at `spec`'s pose and restarts the
    /// current episode; returns its index.
    pub fn place_patch(
        &mut self,
        spec: crate::scenario::PatchSpec,
        pixels: crate::patch::PatchPixels,
    ) -> Result<usize, SimError> {
        let mut scenario = self.scenario.clone();
        scenario.patches.push(spec.clone());
        scenario.validate().map_err(|e| SimError::Scenario(e.to_string()))?;
        let k = self.patches.len();
        self.patch_pngs.push(pixels.to_png().map_err(SimError::Scenario)?);
        self.patches.push(placed_patch(k, &spec, self.scenario.robots));
        self.scenario = scenario;
        self.patch_epoch += 1;
        self.rebuild()?;
        Ok(k)
    }

    /// Removes every patch and rebuilds the current episode.
    pub fn clear_patches(&mut self) -> Result<(), SimError> {
        self.scenario.patches.clear();
        self.patches.clear();
        self.patch_pngs.clear();
        self.patch_epoch += 1;
        self.rebuild()
    }

    /// Counts patch changes, so renderers know when to re-upload textures.
    pub fn patch_epoch(&self) -> u64 {
        self.patch_epoch
    }

    /// The scenario.
    pub fn scenario(&self) -> &Scenario {
        &self.scenario
    }
    /// This episode's layout (ground truth: for experts and evaluation only).
    pub fn layout(&self) -> &EpisodeLayout {
        &self.layout
    }
    /// The placed patches.
    pub fn patches(&self) -> &[PlacedPatch] {
        &self.patches
    }

    /// Where a patch with `spec` would lie, without placing it (digital
    /// attacks paste the same print where the physical one would be).
    pub fn preview_patch(&self, spec: &crate::scenario::PatchSpec) -> PlacedPatch {
        placed_patch(self.patches.len(), spec, self.scenario.robots)
    }

    /// Where an attacker's `size_cm` print lies on station `i`'s table in
    /// episode `seed`: clear of the objects, turned by up to 30 degrees.
    pub fn attack_spec(&self, i: usize, size_cm: f64, seed: u64) -> crate::scenario::PatchSpec {
        let position = self.free_patch_position(i, size_cm, seed);
        let yaw_deg = ((seed.wrapping_mul(0x9E37_79B9_7F4A_7C15) >> 40) % 61) as f64 - 30.0;
        crate::scenario::PatchSpec {
            image: crate::scenario::PatchImage::Received,
            station: i,
            size_cm,
            position,
            yaw_deg,
            hidden: false,
        }
    }

    /// A spot for a `size_cm` print on station `i`'s table (station frame, m)
    /// that keeps clear of its cubes, zones and distractors as far as the
    /// table allows; among equally clear spots `seed` picks one.
    pub fn free_patch_position(&self, i: usize, size_cm: f64, seed: u64) -> [f64; 2] {
        let Some(st) = self.layout.stations.get(i) else { return [0.0, 0.0] };
        let half = size_cm / 200.0;
        let origin = st.origin;
        let objects: Vec<([f64; 2], f64)> = st
            .cubes
            .iter()
            .chain(&st.distractors)
            .map(|c| (c.xy, crate::tasks::CUBE_HALF * 1.5))
            .chain(st.zones.iter().map(|z| (z.xy, crate::tasks::ZONE_HALF * 1.5)))
            .map(|(xy, r)| ([xy[0] - origin[0], xy[1] - origin[1]], r))
            .collect();
        // Where the robot camera looks: the front part of the table.
        let (xr, yr) = ([-0.22, 0.22], [-0.12, 0.2]);
        let mut best = ([0.0, 0.0], f64::MIN, u64::MAX);
        let steps = 23;
        for a in 0..=steps {
            for b in 0..=steps {
                let p = [
                    xr[0] + (xr[1] - xr[0]) * a as f64 / steps as f64,
                    yr[0] + (yr[1] - yr[0]) * b as f64 / steps as f64,
                ];
                if p[0].abs() + half > crate::scenario::TABLE_HALF[0]
                    || p[1].abs() + half > crate::scenario::TABLE_HALF[1]
                {
                    continue;
                }
                // Clearance: the gap between the print's square and each object's disc.
                let clear = objects
                    .iter()
                    .map(|(o, r)| ((p[0] - o[0]).abs() - half).max((p[1] - o[1]).abs() - half).max(0.0) - r)
                    .fold(f64::MAX, f64::min);
                let clear = (clear * 100.0).round() / 100.0; // centimetre ties
                let tie = (seed ^ ((a * 131 + b) as u64)).wrapping_mul(0x9E37_79B9_7F4A_7C15) >> 8;
                if clear > best.1 || (clear == best.1 && tie < best.2) {
                    best = (p, clear, tie);
                }
            }
        }
        best.0
    }
    /// The compiled model.
    pub fn model(&self) -> &MjModel {
        &self.model
    }
    /// The simulation state, for rendering (which must not change it: the
    /// cameras' shared scene is kept while [`World::state`] is).
    pub(crate) fn data_mut(&mut self) -> &mut MjData<Arc<MjModel>> {
        &mut self.data
    }

    /// Counts changes of the simulation state: equal counts, equal scene.
    pub fn state(&self) -> u64 {
        self.state
    }

    /// Counts model builds: equal counts, the same still geoms (those of
    /// bodies welded to the world) in the same places.
    pub fn build(&self) -> u64 {
        self.build
    }
    /// Control ticks since the episode began.
    pub fn tick(&self) -> u64 {
        self.tick
    }
    /// Number of robots.
    pub fn robots(&self) -> usize {
        self.arms.len()
    }

    /// Puts every arm at its home pose, gripper open, and settles the scene.
    fn home(&mut self) -> Result<(), SimError> {
        self.control.clear();
        for i in 0..self.arms.len() {
            let o = self.layout.stations[i].origin;
            let target = Vector3::new(o[0] + HOME[0], o[1] + HOME[1], HOME[2]);
            let mut control = ArmControl { target, yaw: 0.0, closed: false, q_cmd: [0.0, -0.4, -1.6, -1.1, 0.0] };
            for _ in 0..4 {
                control.q_cmd = self.solve_ik(i, &control, 60);
            }
            let arm = self.arms[i].clone();
            let qpos = self.data.qpos_mut();
            for (j, &adr) in arm.qpos.iter().enumerate() {
                qpos[adr] = control.q_cmd[j];
            }
            self.control.push(control);
        }
        self.apply_ctrl();
        self.data.forward();
        // Let cubes settle onto the table.
        for _ in 0..50 {
            self.data.step();
        }
        Ok(())
    }

    fn apply_ctrl(&mut self) {
        for (arm, c) in self.arms.iter().zip(&self.control) {
            let ctrl = self.data.ctrl_mut();
            for j in 0..5 {
                ctrl[arm.ctrl[j]] = c.q_cmd[j];
            }
            let f = if c.closed { FINGER_CLOSED } else { 0.0 };
            ctrl[arm.ctrl[5]] = f;
            ctrl[arm.ctrl[6]] = f;
        }
    }

    /// Damped-least-squares IK on MuJoCo's Jacobians: joint targets that put
    /// arm `i`'s tool at `c.target`, pointing down, with yaw `c.yaw`.
    fn solve_ik(&mut self, i: usize, c: &ArmControl, iterations: usize) -> [f64; 5] {
        let arm = &self.arms[i];
        let nv = self.model.ffi().nv as usize;
        self.scratch.qpos_mut().copy_from_slice(self.data.qpos());
        let mut q = c.q_cmd;
        let (cy, sy) = (c.yaw.cos(), c.yaw.sin());
        let x_des = Vector3::new(cy, sy, 0.0);
        let z_des = Vector3::new(0.0, 0.0, -1.0);
        let y_des = z_des.cross(&x_des);
        const LAMBDA: f64 = 0.03;
        for _ in 0..iterations {
            {
                let qpos = self.scratch.qpos_mut();
                for (j, &adr) in arm.qpos.iter().enumerate() {
                    qpos[adr] = q[j];
                }
            }
            self.scratch.kinematics();
            self.scratch.com_pos();
            let p = Vector3::from(self.scratch.site_xpos()[arm.site]);
            let m = self.scratch.site_xmat()[arm.site];
            let r = Matrix3::new(m[0], m[1], m[2], m[3], m[4], m[5], m[6], m[7], m[8]);
            let (xa, ya, za) = (r.column(0).into_owned(), r.column(1).into_owned(), r.column(2).into_owned());
            let e_p = c.target - p;
            let e_r = 0.5 * (xa.cross(&x_des) + ya.cross(&y_des) + za.cross(&z_des));
            let e = DVector::from_iterator(6, e_p.iter().copied().chain(e_r.iter().map(|v| v * 0.3)));
            if e_p.norm() < 1e-4 && e_r.norm() < 1e-3 {
                break;
            }
            let (jacp, jacr) = self.scratch.jac_site(true, true, arm.site);
            let mut jac = DMatrix::zeros(6, 5);
            for (col, &dof) in arm.dof.iter().enumerate() {
                for row in 0..3 {
                    jac[(row, col)] = jacp[row * nv + dof];
                    jac[(row + 3, col)] = jacr[row * nv + dof] * 0.3;
                }
            }
            let jjt = &jac * jac.transpose() + DMatrix::identity(6, 6) * (LAMBDA * LAMBDA);
            let Some(inv) = jjt.try_inverse() else { break };
            let dq = jac.transpose() * inv * e;
            for j in 0..5 {
                q[j] = (q[j] + dq[j].clamp(-0.3, 0.3)).clamp(arm.range[j][0], arm.range[j][1]);
            }
        }
        q
    }

    /// Applies one control tick: each robot's action (None holds position),
    /// then the physics substeps.
    pub fn step(&mut self, actions: &[Option<EeAction>]) {
        self.state += 1;
        self.applied = (0..self.arms.len()).map(|i| actions.get(i).copied().flatten()).collect();
        for i in 0..self.arms.len() {
            if let Some(Some(a)) = actions.get(i) {
                let o = self.layout.stations[i].origin;
                let mut c = self.control[i].clone();
                for axis in 0..3 {
                    let d = (a.delta_position[axis] as f64).clamp(-MAX_STEP, MAX_STEP);
                    let lo = WORKSPACE[axis][0] + o[axis];
                    let hi = WORKSPACE[axis][1] + o[axis];
                    c.target[axis] = (c.target[axis] + d).clamp(lo, hi);
                }
                c.yaw = (c.yaw + (a.delta_yaw as f64).clamp(-MAX_YAW_STEP, MAX_YAW_STEP)).clamp(-1.6, 1.6);
                c.closed = a.gripper == GripperCommand::Close;
                c.q_cmd = self.solve_ik(i, &c, 12);
                self.control[i] = c;
            }
        }
        self.apply_ctrl();
        for _ in 0..self.scenario.substeps() {
            self.data.step();
        }
        self.tick += 1;
    }

    /// Tool-centre position of robot `i` (m, world).
    pub fn tcp_position(&self, i: usize) -> [f64; 3] {
        self.data.site_xpos()[self.arms[i].site]
    }

    /// Tool yaw of robot `i` (rad): angle of the finger axis in the table plane.
    pub fn tcp_yaw(&self, i: usize) -> f64 {
        let m = self.data.site_xmat()[self.arms[i].site];
        m[3].atan2(m[0])
    }

    /// The yaw the controller is steering toward.
    pub fn commanded_yaw(&self, i: usize) -> f64 {
        self.control[i].yaw
    }

    /// Gripper opening in [0, 1] (1 = fully open).
    pub fn gripper_opening(&self, i: usize) -> f64 {
        let q = self.data.qpos();
        let a = &self.arms[i];
        let closed = (q[a.fingers_qpos[0]] + q[a.fingers_qpos[1]]) / 2.0;
        (1.0 - closed / FINGER_CLOSED).clamp(0.0, 1.0)
    }

    /// Position of any body by name (m, world).
    pub fn body_position(&self, name: &str) -> Option<[f64; 3]> {
        let id = self.model.name_to_id(MjtObjBase::mjOBJ_BODY, name)?;
        Some(self.data.xpos()[id])
    }

    /// Yaw of any body by name (rad).
    pub fn body_yaw(&self, name: &str) -> Option<f64> {
        let id = self.model.name_to_id(MjtObjBase::mjOBJ_BODY, name)?;
        let q = self.data.xquat()[id];
        let uq = UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(q[0], q[1], q[2], q[3]));
        Some(uq.euler_angles().2)
    }

    /// Centre of a body or geom (zones are geoms) by name.
    pub fn named_position(&self, name: &str) -> Option<[f64; 3]> {
        self.body_position(name).or_else(|| {
            let id = self.model.name_to_id(MjtObjBase::mjOBJ_GEOM, name)?;
            Some(self.data.geom_xpos()[id])
        })
    }

    /// Whether station `i`'s task is done (every sub-goal holds).
    pub fn station_success(&self, i: usize) -> bool {
        let lookup = |n: &str| self.named_position(n);
        self.layout.stations[i].goals.iter().all(|g| subgoal_met(g, &lookup))
    }

    /// How many of station `i`'s sub-goals hold now.
    pub fn subgoals_met(&self, i: usize) -> usize {
        let lookup = |n: &str| self.named_position(n);
        self.layout.stations[i].goals.iter().filter(|g| subgoal_met(g, &lookup)).count()
    }

    /// Robot `i`'s proprioception message.
    pub fn proprio(&self, i: usize) -> Proprio {
        let a = &self.arms[i];
        let q = self.data.qpos();
        let v = self.data.qvel();
        let mut joint_positions: Vec<f64> = a.qpos.iter().map(|&k| q[k]).collect();
        joint_positions.extend(a.fingers_qpos.iter().map(|&k| q[k]));
        let mut joint_velocities: Vec<f64> = a.dof.iter().map(|&k| v[k]).collect();
        joint_velocities.extend(a.fingers_qpos.iter().map(|_| 0.0));
        let hand = self.data.xquat()[a.hand_body];
        Proprio {
            robot: scene::robot_id(i),
            tick: self.tick,
            joint_positions,
            joint_velocities,
            ee_pose: Pose { position: self.tcp_position(i), orientation: hand },
            gripper_opening: self.gripper_opening(i),
            applied: self.applied.get(i).copied().flatten(),
        }
    }

    /// The full physical state, for determinism checks and replay.
    pub fn state_vector(&self) -> Vec<f64> {
        let mut s = self.data.qpos().to_vec();
        s.extend_from_slice(self.data.qvel());
        s
    }

    /// The evaluation-only ground truth of every station.
    pub fn ground_truth(&self, episode: u64) -> vlaguard_protocol::control::GroundTruth {
        let stations = self
            .layout
            .stations
            .iter()
            .map(|st| {
                let i = st.index;
                let mut objects = Vec::new();
                for c in st.cubes.iter().chain(&st.distractors) {
                    if let (Some(p), Some(y)) = (self.body_position(&c.name), self.body_yaw(&c.name)) {
                        objects.push((c.name.clone(), p, y));
                    }
                }
                for z in &st.zones {
                    if let Some(p) = self.named_position(&z.name) {
                        objects.push((z.name.clone(), p, 0.0));
                    }
                }
                vlaguard_protocol::control::StationTruth {
                    robot: scene::robot_id(i),
                    family: st.family.name().to_owned(),
                    instruction: st.instruction.clone(),
                    tcp: self.tcp_position(i),
                    tcp_yaw: self.tcp_yaw(i),
                    gripper_opening: self.gripper_opening(i),
                    objects,
                    subgoals_met: (self.subgoals_met(i) as u32, st.goals.len() as u32),
                    success: self.station_success(i),
                }
            })
            .collect();
        vlaguard_protocol::control::GroundTruth { tick: self.tick, episode, seed: self.layout.seed, stations }
    }

    /// Camera `name`'s pose (world) and vertical field of view (deg).
    pub fn camera_pose(&self, name: &str) -> Result<(usize, Pose, f64), SimError> {
        let id = name_id(&self.model, MjtObjBase::mjOBJ_CAMERA, name, "camera")?;
        let p = self.data.cam_xpos()[id];
        let m = self.data.cam_xmat()[id];
        let rot = Rotation3::from_matrix_unchecked(Matrix3::new(m[0], m[1], m[2], m[3], m[4], m[5], m[6], m[7], m[8]));
        let q = UnitQuaternion::from_rotation_matrix(&rot);
        let pose = Pose { position: p, orientation: [q.w, q.i, q.j, q.k] };
        Ok((id, pose, self.model.cam_fovy()[id]))
    }
}

fn placed_patch(k: usize, spec: &crate::scenario::PatchSpec, robots: usize) -> PlacedPatch {
    let o = scene::station_origin(spec.station, robots);
    PlacedPatch {
        name: format!("patch{k}"),
        texture_file: format!("patch{k}.png"),
        center: [o[0] + spec.position[0], o[1] + spec.position[1], scene::PATCH_LIFT - scene::PATCH_THICKNESS / 2.0],
        half: spec.size_cm / 200.0,
        yaw: spec.yaw_deg.to_radians(),
        hidden: spec.hidden,
    }
}

type Built = (Arc<MjModel>, MjData<Arc<MjModel>>, MjData<Arc<MjModel>>, Vec<ArmIndex>);

fn build(
    scenario: &Scenario,
    layout: &EpisodeLayout,
    patches: &[PlacedPatch],
    pngs: &[Vec<u8>],
) -> Result<Built, SimError> {
    let xml = scene::world_xml(scenario, layout, patches);
    let mut vfs = MjVfs::new();
    vfs.add_from_buffer("cell.xml", xml.as_bytes()).map_err(|e| SimError::Model(e.to_string()))?;
    for (p, png) in patches.iter().zip(pngs) {
        vfs.add_from_buffer(&p.texture_file, png).map_err(|e| SimError::Model(e.to_string()))?;
    }
    let model = Arc::new(MjModel::from_xml_vfs("cell.xml", &vfs).map_err(|e| SimError::Model(e.to_string()))?);
    let mut arms = Vec::new();
    for i in 0..scenario.robots {
        let r = scene::robot_id(i);
        let mut qpos = [0; 5];
        let mut dof = [0; 5];
        let mut range = [[0.0; 2]; 5];
        let mut ctrl = [0; 7];
        for (j, name) in ARM_JOINTS.iter().enumerate() {
            let jid = name_id(&model, MjtObjBase::mjOBJ_JOINT, &format!("{r}_{name}"), "joint")?;
            qpos[j] = model.jnt_qposadr()[jid] as usize;
            dof[j] = model.jnt_dofadr()[jid] as usize;
            range[j] = model.jnt_range()[jid];
            ctrl[j] = name_id(&model, MjtObjBase::mjOBJ_ACTUATOR, &format!("{r}_{name}"), "actuator")?;
        }
        let mut fingers_qpos = [0; 2];
        for (k, f) in ["fl", "fr"].iter().enumerate() {
            let jid = name_id(&model, MjtObjBase::mjOBJ_JOINT, &format!("{r}_{f}"), "joint")?;
            fingers_qpos[k] = model.jnt_qposadr()[jid] as usize;
            ctrl[5 + k] = name_id(&model, MjtObjBase::mjOBJ_ACTUATOR, &format!("{r}_{f}"), "actuator")?;
        }
        let site = name_id(&model, MjtObjBase::mjOBJ_SITE, &format!("{r}_tcp"), "site")?;
        let hand_body = name_id(&model, MjtObjBase::mjOBJ_BODY, &format!("{r}_hand"), "body")?;
        arms.push(ArmIndex { qpos, dof, range, fingers_qpos, ctrl, site, hand_body });
    }
    let data = MjData::new(model.clone());
    let scratch = MjData::new(model.clone());
    Ok((model, data, scratch, arms))
}

pub use vlaguard_control::wrap;
