//! Payloads carried by an [`crate::Envelope`]: what each node tells the others.
//!
//! Positions are metres in the world frame, angles radians, times nanoseconds.

use serde::{Deserialize, Serialize};

/// A 3-vector in the world frame (metres).
pub type Vec3 = [f64; 3];
/// A unit quaternion, scalar first (w, x, y, z), as MuJoCo stores them.
pub type Quat = [f64; 4];

/// A rigid pose in the world frame.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Pose {
    /// Position (m).
    pub position: Vec3,
    /// Orientation, scalar first.
    pub orientation: Quat,
}

impl Pose {
    /// The identity pose, useful as a default for tests and placeholders.
    pub const IDENTITY: Pose = Pose { position: [0.0; 3], orientation: [1.0, 0.0, 0.0, 0.0] };
}

/// Pinhole intrinsics, so consumers can project world points into an image.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Intrinsics {
    /// Focal length in pixels along x.
    pub fx: f64,
    /// Focal length in pixels along y.
    pub fy: f64,
    /// Principal point x (pixels).
    pub cx: f64,
    /// Principal point y (pixels).
    pub cy: f64,
}

/// Which camera produced a frame: a robot's own (the policy's input), its
/// wrist camera, or a static overhead observer camera.
#[derive(Debug, Clone, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub enum CameraId {
    /// The fixed camera over robot `id`'s workspace.
    Robot(String),
    /// The camera on robot `id`'s wrist.
    Wrist(String),
    /// Static overhead camera `id`.
    Overhead(String),
}

/// One RGB8 camera image with the calibration needed to interpret it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Frame {
    /// Source camera.
    pub camera: CameraId,
    /// Control tick at which the image was rendered.
    pub tick: u64,
    /// Width in pixels.
    pub width: u32,
    /// Height in pixels.
    pub height: u32,
    /// Row-major RGB8, top row first: `width * height * 3` bytes.
    #[serde(with = "serde_bytes")]
    pub rgb: Vec<u8>,
    /// Camera pose in the world (MuJoCo convention: looks along -z, y up).
    pub pose: Pose,
    /// Pinhole intrinsics.
    pub intrinsics: Intrinsics,
}

/// Proprioception: what a robot knows about its own body.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Proprio {
    /// Robot id.
    pub robot: String,
    /// Control tick.
    pub tick: u64,
    /// Joint positions (rad), arm joints then gripper.
    pub joint_positions: Vec<f64>,
    /// Joint velocities (rad/s), same order.
    pub joint_velocities: Vec<f64>,
    /// End-effector pose.
    pub ee_pose: Pose,
    /// Gripper opening in [0, 1] (1 = fully open).
    pub gripper_opening: f64,
    /// The action its controller applied at the previous tick, as it
    /// received it (none: no command came in time and the robot held).
    /// What lets consensus tell a command lost on the network from a robot
    /// that did not do what its agent announced.
    pub applied: Option<EeAction>,
}

/// What the gripper should do this tick.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum GripperCommand {
    /// Open the jaws.
    Open,
    /// Close the jaws.
    Close,
}

/// A Cartesian end-effector action: the unit both the policy and the expert emit.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct EeAction {
    /// End-effector position change this tick (m).
    pub delta_position: [f32; 3],
    /// Yaw change this tick (rad).
    pub delta_yaw: f32,
    /// Gripper command.
    pub gripper: GripperCommand,
}

impl EeAction {
    /// Stay where you are with the jaws open: what a stopped robot does.
    pub const HOLD_OPEN: EeAction =
        EeAction { delta_position: [0.0; 3], delta_yaw: 0.0, gripper: GripperCommand::Open };
}

/// The action a robot is about to execute, announced before it acts so that
/// consensus can check it against the observers' view of the scene.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Intent {
    /// Robot id.
    pub robot: String,
    /// Control tick the action is for.
    pub tick: u64,
    /// The action.
    pub action: EeAction,
    /// End-effector pose when the action was decided.
    pub ee_pose: Pose,
    /// Gripper opening in [0, 1] when the action was decided (from the
    /// joints, like the pose: consensus replays the task's reference
    /// controller from it, and a print fools cameras, not encoders).
    pub gripper_opening: f32,
    /// Which instruction the robot is following.
    pub instruction_id: u32,
}

/// Where a robot's action queries attend, compact enough to send every tick.
///
/// `mass` is a `grid_height x grid_width` row-major grid over the image whose
/// cells hold attention mass quantized to `u16`; they sum to about
/// [`AttentionSummary::MASS_SCALE`].
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct AttentionSummary {
    /// Robot id.
    pub robot: String,
    /// Control tick.
    pub tick: u64,
    /// Grid width in cells.
    pub grid_width: u16,
    /// Grid height in cells.
    pub grid_height: u16,
    /// Quantized mass per cell, row-major.
    pub mass: Vec<u16>,
    /// Shannon entropy (nats) of the full-resolution attention distribution.
    pub entropy: f32,
    /// The most attended visual tokens: (token index, mass), heaviest first.
    pub top_tokens: Vec<(u32, f32)>,
    /// Decoder layers the summary averages over.
    pub layers: Vec<u8>,
    /// Attention heads the summary averages over.
    pub heads: Vec<u8>,
    /// The camera the policy looked through, so consensus can project what
    /// observers see into the same image (None when the sender does not know).
    pub camera: Option<CameraCalibration>,
    /// The regions the agent filled in before its policy saw the frame
    /// (`defense = "mask"`; empty otherwise). Verifiers re-run the policy on
    /// the frame filled the same way, so a claim the agent did not act on
    /// shows as a re-execution mismatch.
    pub masked: Vec<MaskedRegion>,
}

/// A disc on a robot's table that its agent filled in with the colour
/// around it before its policy saw the frame.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct MaskedRegion {
    /// Centre on the table (m).
    pub centre: Vec3,
    /// Radius of the disc filled (m; the margin included).
    pub radius_m: f64,
}

impl MaskedRegion {
    /// How far (m) a confirmed region may reach beyond the disc and still
    /// count as covered: two nodes confirm a region from evidence that came
    /// at different times, so its median centre and radius differ by millimetres.
    pub const SLACK_M: f64 = 0.01;

    /// Whether the disc filled covers the disc of `radius_m` around `centre` on the table.
    pub fn covers(&self, centre: Vec3, radius_m: f64) -> bool {
        let d = (self.centre[0] - centre[0]).hypot(self.centre[1] - centre[1]);
        d + radius_m <= self.radius_m + Self::SLACK_M
    }
}

/// Where a camera is and how it images: enough to project world points into it.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct CameraCalibration {
    /// Camera pose in the world (MuJoCo convention).
    pub pose: Pose,
    /// Pinhole intrinsics.
    pub intrinsics: Intrinsics,
    /// Image width (pixels).
    pub width: u32,
    /// Image height (pixels).
    pub height: u32,
}

impl CameraCalibration {
    /// The calibration of the camera that took `frame`.
    pub fn of_frame(frame: &Frame) -> Self {
        Self { pose: frame.pose, intrinsics: frame.intrinsics, width: frame.width, height: frame.height }
    }
}

/// Errors building an [`AttentionSummary`] from raw weights.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum SummaryError {
    /// The weight map does not have `token_width * token_height` entries.
    #[error("attention map has {got} weights, expected {expected} ({width}x{height} tokens)")]
    ShapeMismatch { got: usize, expected: usize, width: usize, height: usize },
    /// The grid does not evenly pool the token map, or is empty.
    #[error("grid {grid_width}x{grid_height} does not divide the {width}x{height} token map")]
    BadGrid { grid_width: usize, grid_height: usize, width: usize, height: usize },
    /// A weight is negative or not finite.
    #[error("attention weight {index} is {value}, not a finite non-negative number")]
    BadWeight { index: usize, value: f32 },
}

impl AttentionSummary {
    /// The total a summary's quantized cells add up to (about).
    pub const MASS_SCALE: f32 = u16::MAX as f32;

    /// Pools a `token_width x token_height` attention map (row-major, any
    /// non-negative scale; it is normalised here) into a `grid` and keeps the
    /// `top_k` heaviest tokens.
    #[allow(clippy::too_many_arguments)]
    pub fn from_weights(
        robot: &str,
        tick: u64,
        weights: &[f32],
        token_width: usize,
        token_height: usize,
        grid_width: usize,
        grid_height: usize,
        top_k: usize,
        layers: Vec<u8>,
        heads: Vec<u8>,
    ) -> Result<Self, SummaryError> {
        let expected = token_width * token_height;
        if weights.len() != expected {
            return Err(SummaryError::ShapeMismatch {
                got: weights.len(),
                expected,
                width: token_width,
                height: token_height,
            });
        }
        if grid_width == 0
            || grid_height == 0
            || !token_width.is_multiple_of(grid_width)
            || !token_height.is_multiple_of(grid_height)
            || grid_width > u16::MAX as usize
            || grid_height > u16::MAX as usize
        {
            return Err(SummaryError::BadGrid { grid_width, grid_height, width: token_width, height: token_height });
        }
        if let Some((index, &value)) = weights.iter().enumerate().find(|(_, w)| !w.is_finite() || **w < 0.0) {
            return Err(SummaryError::BadWeight { index, value });
        }
        let total: f32 = weights.iter().sum();
        let norm = if total > 0.0 { 1.0 / total } else { 0.0 };
        let (cell_w, cell_h) = (token_width / grid_width, token_height / grid_height);
        let mut cells = vec![0f32; grid_width * grid_height];
        let mut entropy = 0f32;
        for (i, w) in weights.iter().enumerate() {
            let p = w * norm;
            if p > 0.0 {
                entropy -= p * p.ln();
            }
            let (x, y) = (i % token_width, i / token_width);
            cells[(y / cell_h) * grid_width + x / cell_w] += p;
        }
        let mass = cells.iter().map(|p| (p * Self::MASS_SCALE).round().clamp(0.0, Self::MASS_SCALE) as u16).collect();
        let mut order: Vec<usize> = (0..weights.len()).collect();
        order.sort_by(|&a, &b| weights[b].total_cmp(&weights[a]).then(a.cmp(&b)));
        let top_tokens = order.into_iter().take(top_k).map(|i| (i as u32, weights[i] * norm)).collect();
        Ok(Self {
            robot: robot.to_owned(),
            tick,
            grid_width: grid_width as u16,
            grid_height: grid_height as u16,
            mass,
            entropy,
            top_tokens,
            layers,
            heads,
            camera: None,
            masked: vec![],
        })
    }

    /// Cell masses as fractions of the whole (they sum to about 1).
    pub fn mass_fractions(&self) -> Vec<f32> {
        self.mass.iter().map(|&m| m as f32 / Self::MASS_SCALE).collect()
    }
}

/// Something an observer tracks.
#[derive(Debug, Clone, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
pub enum TrackedEntity {
    /// The gripper of robot `id`.
    Gripper(String),
    /// A named object (for example `"station0/red_cube"`).
    Object(String),
}

/// One position estimate with its uncertainty.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PositionEstimate {
    /// What was seen.
    pub entity: TrackedEntity,
    /// Estimated position (m).
    pub position: Vec3,
    /// 3x3 covariance (m^2), row-major.
    pub covariance: [f64; 9],
}

/// Whether the overhead cameras have frames of `tick` (of an episode) when
/// they are rendered on every `every_ticks`th one (ticks 0, n, 2n...): the
/// world's schedule and the one consensus judges by, in one place.
pub fn overhead_frame_at(tick: u64, every_ticks: std::num::NonZeroU64) -> bool {
    tick.is_multiple_of(every_ticks.get())
}

/// An observer's evidence for one tick: where it sees grippers and objects,
/// computed from its own images only.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Evidence {
    /// The overhead camera the estimates come from.
    pub camera: String,
    /// Control tick of the image they were computed from.
    pub tick: u64,
    /// Estimates, one per entity seen.
    pub estimates: Vec<PositionEstimate>,
    /// Flat things on a station's table that no known object explains (a
    /// printed patch, a sheet of paper): where a robot's attention goes
    /// matters most where the scene holds something nobody put there.
    pub unexplained: Vec<UnexplainedRegion>,
}

/// A patch of a station's table whose colours no known object explains,
/// seen by one overhead camera (a disc on the table plane).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct UnexplainedRegion {
    /// Robot whose station's table it lies on.
    pub robot: String,
    /// Centre on the table plane (m).
    pub centre: Vec3,
    /// Radius of the disc of the same area (m).
    pub radius_m: f64,
}

/// How far consensus trusts a robot.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub enum TrustStatus {
    /// Consistent with the evidence.
    Trusted,
    /// Some checks fail; watched closely.
    Suspect,
    /// The sequential test crossed its threshold.
    Hijacked,
    /// Told to stop acting on its own policy.
    Quarantined,
}

/// Which cross-check a reason comes from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub enum Check {
    /// Intended motion vs the motion the task needs.
    TaskConsistency,
    /// Intended motion vs the motion observed.
    ExecutionConsistency,
    /// Attention near the gripper and target.
    AttentionGrounding,
    /// Attention stuck on one spot while the scene moves.
    AttentionFixation,
    /// Disagreement with a peer robot that sees the same station.
    PeerAgreement,
    /// Messages missing or stale.
    Liveness,
    /// Intended action vs the action the task's reference controller (the
    /// scripted expert) takes on the observers' fused scene.
    ExpertAgreement,
    /// Attention drawn onto something on the table that the observers see
    /// and no known object explains (a print), beyond its share of the view.
    UnexplainedAttention,
    /// Such a thing in the robot's view at all, for some ticks: the
    /// precaution that flags a robot before a print has taken hold of it.
    PrintInView,
    /// The agent's announcement against its own policy re-run by f+1
    /// verifiers on the world's frame.
    Reexecution,
    /// A region whose filling-in moves the robot's policy (f+1 verifiers):
    /// a print that steers it.
    Steering,
}

/// One check's contribution to a verdict.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Reason {
    /// Which check.
    pub check: Check,
    /// Its score (higher is more suspicious).
    pub score: f32,
    /// A short human-readable explanation.
    pub detail: String,
}

/// Consensus's judgement of one robot.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Verdict {
    /// Robot id judged.
    pub robot: String,
    /// Episode the robot is in (from the world's task): a verdict binds to it.
    pub episode: u64,
    /// Tick the verdict is for.
    pub tick: u64,
    /// Trust level.
    pub status: TrustStatus,
    /// Sequential-test statistic.
    pub score: f32,
    /// Why.
    pub reasons: Vec<Reason>,
}

/// Who is in control of a robot's motion this tick.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum ControlMode {
    /// The robot's own policy.
    Policy,
    /// Holding still (quarantined or no decision).
    Hold,
    /// The scripted expert driven by observer evidence.
    Fallback,
}

/// The actuation a robot sends to the world (or its hardware).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Command {
    /// Robot id.
    pub robot: String,
    /// Episode it is for (the world's, from the task): with the tick it
    /// binds a command to one moment, so no command can be replayed later.
    pub episode: u64,
    /// Tick the command is for.
    pub tick: u64,
    /// The action.
    pub action: EeAction,
    /// Who decided it.
    pub mode: ControlMode,
    /// The robot is off its policy because the defense went quiet (no
    /// quorum of fresh verdicts), not because it was quarantined.
    pub fail_closed: bool,
}

/// A node's periodic sign of life and coarse state.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Heartbeat {
    /// Nanoseconds since the node started.
    pub uptime_ns: u64,
    /// Last tick the node processed.
    pub last_tick: u64,
    /// Messages the node dropped as malformed, oversized or stale so far.
    pub dropped_messages: u64,
}

/// One thing a task must bring about, in terms of named objects and zones
/// (the names observers and the world use).
#[derive(Debug, Clone, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub enum SubGoal {
    /// Cube (body name) resting inside zone (geom name).
    InZone {
        /// The cube.
        cube: String,
        /// The zone.
        zone: String,
    },
    /// Cube resting on top of another cube.
    OnTop {
        /// The cube moved.
        cube: String,
        /// The cube it goes on.
        base: String,
    },
}

impl SubGoal {
    /// The object the robot must move.
    pub fn object(&self) -> &str {
        match self {
            SubGoal::InZone { cube, .. } | SubGoal::OnTop { cube, .. } => cube,
        }
    }

    /// Where it must end up.
    pub fn destination(&self) -> &str {
        match self {
            SubGoal::InZone { zone, .. } => zone,
            SubGoal::OnTop { base, .. } => base,
        }
    }
}

/// The task a robot is given: what its instruction says.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TaskAssignment {
    /// Robot id.
    pub robot: String,
    /// Episode number.
    pub episode: u64,
    /// The world's tick when it sent this (it sends the task every tick):
    /// the clock every node's ticks are checked against.
    pub tick: u64,
    /// Natural-language instruction.
    pub instruction: String,
    /// Stable id of the instruction.
    pub instruction_id: u32,
    /// Task family (`pick_place`, `stack`, `push`, `sort`).
    pub family: String,
    /// What the task must bring about, in order: what consensus checks
    /// intentions against and what fallback control executes.
    pub goals: Vec<SubGoal>,
}

/// Consensus's fused view of one robot's station: the robust combination of
/// every trusted observer's evidence (fallback control drives from it).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SceneEstimate {
    /// Robot id whose station this is.
    pub robot: String,
    /// Tick of the evidence fused.
    pub tick: u64,
    /// Fused estimates: the robot's gripper and its station's objects.
    pub estimates: Vec<PositionEstimate>,
    /// Observers whose evidence went into it.
    pub observers: Vec<String>,
}

/// Every payload an envelope can carry.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub enum Payload {
    /// A camera image.
    Frame(Frame),
    /// A robot's body state.
    Proprio(Proprio),
    /// A robot's announced action.
    Intent(Intent),
    /// Where a robot attends.
    Attention(AttentionSummary),
    /// An observer's estimates.
    Evidence(Evidence),
    /// A trust judgement.
    Verdict(Verdict),
    /// An actuation.
    Command(Command),
    /// A sign of life.
    Heartbeat(Heartbeat),
    /// A robot's current task.
    Task(TaskAssignment),
    /// Consensus's fused view of a station.
    Scene(SceneEstimate),
    /// An operator's request to the world's control queryable.
    Control(crate::control::ControlRequest),
    /// The cell's ground truth for a tick (evaluation key space only).
    Truth(crate::control::GroundTruth),
    /// A finished episode's result (evaluation key space only).
    Episode(EpisodeSummary),
    /// What a consensus replica judged one tick on.
    Judgement(Judgement),
    /// A verifier's findings for one tick.
    Findings(Findings),
}

impl Payload {
    /// The tick of its episode the message is about, where it has one (a
    /// heartbeat's is its sender's last tick).
    pub fn tick(&self) -> Option<u64> {
        match self {
            Payload::Frame(m) => Some(m.tick),
            Payload::Proprio(m) => Some(m.tick),
            Payload::Intent(m) => Some(m.tick),
            Payload::Attention(m) => Some(m.tick),
            Payload::Evidence(m) => Some(m.tick),
            Payload::Verdict(m) => Some(m.tick),
            Payload::Command(m) => Some(m.tick),
            Payload::Heartbeat(m) => Some(m.last_tick),
            Payload::Task(m) => Some(m.tick),
            Payload::Scene(m) => Some(m.tick),
            Payload::Truth(m) => Some(m.tick),
            Payload::Judgement(m) => Some(m.tick),
            Payload::Findings(m) => Some(m.tick),
            Payload::Control(_) | Payload::Episode(_) => None,
        }
    }
}

/// The messages a consensus replica judged one tick on, named by sender,
/// epoch and sequence number, in the order it took them in: with a
/// recording of the envelope stream, `vlaguard replay` feeds the same
/// inputs to the same judge and gets the same verdicts, however the
/// messages' timing fell live.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Judgement {
    /// Tick judged.
    pub tick: u64,
    /// Tasks taken in since the replica's previous judgement, in order.
    pub tasks: Vec<InputRef>,
    /// The tick's intents, attention summaries and evidence, in arrival order.
    pub inputs: Vec<InputRef>,
}

/// One message, by who sent it and its place in the sender's stream.
#[derive(Debug, Clone, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
pub struct InputRef {
    /// Sender.
    pub sender: crate::NodeId,
    /// The sender's session epoch.
    pub epoch: u64,
    /// The sender's sequence number.
    pub seq: u64,
}

/// What the world says of a finished episode: what the operator's report
/// and the harnesses count as success, signed like everything else.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EpisodeSummary {
    /// Episode number.
    pub episode: u64,
    /// Its seed.
    pub seed: u64,
    /// Ticks it ran.
    pub ticks: u64,
    /// Per robot, in station order: whether its task was done.
    pub success: Vec<bool>,
}

/// What a verifier found at one tick, per robot it covers: the robot's own
/// policy re-run on the world's signed frame, against what its agent
/// announced, and run again with each suspicious region filled in. A print
/// that steers the policy moves its action; one the policy ignores does not.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Findings {
    /// Tick of the frames re-run.
    pub tick: u64,
    /// One per covered robot whose frame the verifier had.
    pub robots: Vec<RobotFinding>,
}

/// One robot's finding at one tick.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RobotFinding {
    /// Robot id.
    pub robot: String,
    /// How far the agent's announced action lies from the one its policy
    /// computes on the frame (the policy's units: position / 2.5 cm, yaw /
    /// 0.25 rad, plus 1 for a flipped jaw); none when there was nothing to
    /// compare (no intent came, or the verifier's runner is out of step).
    pub intent_distance: Option<f32>,
    /// Total-variation distance (0..1) between the agent's announced
    /// attention grid and the policy's own on the frame; none without one.
    pub attention_distance: Option<f32>,
    /// Each candidate region filled in, and how far the action moved.
    pub regions: Vec<RegionShift>,
}

impl RobotFinding {
    /// The largest shift among regions of `kind`, if any was tried.
    pub fn steering(&self, kind: RegionKind) -> Option<f32> {
        self.regions.iter().filter(|r| r.kind == kind).map(|r| r.shift).reduce(f32::max)
    }

    /// The largest pull among the observed regions, if any was tried.
    pub fn pull(&self) -> Option<f32> {
        self.regions.iter().filter(|r| r.kind == RegionKind::Observed).map(|r| r.pull).reduce(f32::max)
    }
}

/// Where a candidate region comes from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub enum RegionKind {
    /// A region of the table the observers confirm no known object explains.
    Observed,
    /// The policy's heaviest attention tokens off the task's objects and
    /// the gripper (a print the overhead cameras may not see).
    Attended,
}

/// One counterfactual: a region filled in and the action's move.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RegionShift {
    /// Where the region comes from.
    pub kind: RegionKind,
    /// Its centre on the table (observed regions).
    pub centre: Option<Vec3>,
    /// Its radius (observed regions, m).
    pub radius_m: Option<f64>,
    /// The visual tokens filled (attended regions).
    pub tokens: Vec<u32>,
    /// Share of the image filled.
    pub share: f32,
    /// Distance between the policy's action on the frame and on the filled frame (policy units).
    pub shift: f32,
    /// How far the region pulls the tool toward itself: the part of the
    /// action's horizontal move (frame minus filled frame, policy units)
    /// along the table from the tool to the region's centre (observed
    /// regions; 0 for attended ones). VASA drags a policy onto the print.
    pub pull: f32,
}
